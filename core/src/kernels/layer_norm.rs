//! layer_norm (being written).
