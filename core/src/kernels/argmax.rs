//! argmax (being written).
