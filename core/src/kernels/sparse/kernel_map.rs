//! kernel_map (being written).
