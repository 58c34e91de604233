//! trilinear (being written).
