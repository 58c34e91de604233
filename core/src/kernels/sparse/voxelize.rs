//! voxelize (being written).
