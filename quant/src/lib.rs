//! fourd-quant: turns a float 4D-Former model into the int8 model blob that
//! fourd-core loads. Filled by the calibration issue; for now it re-exports
//! the core's int8 spec so tools share one definition.

pub use fourd_core::quant;
