//! conv (being written).
