//! scatter_mean (being written).
