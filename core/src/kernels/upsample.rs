//! upsample (being written).
