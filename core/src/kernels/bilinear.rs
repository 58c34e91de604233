//! bilinear (being written).
