//! add (being written).
