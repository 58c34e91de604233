//! softmax (being written).
