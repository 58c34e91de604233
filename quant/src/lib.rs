//! fourd-quant: turns a float 4D-Former model into the int8 model that
//! fourd-core loads (std side).
//!
//! The weights pipeline that lets both network paths run before real
//! calibration exists, and that the model-blob / calibration work builds on:
//! - [`TensorMap`]: owned named tensors, a [`TensorSource`](fourd_core::model::TensorSource);
//! - [`record_wants`]: the full tensor list of a network, from its loader;
//! - [`seeded_float_model`]: a deterministic scaled-random float model;
//! - [`MinMax`]: the calibration observer (per-tensor ranges);
//! - [`write_safetensors`] / [`read_safetensors`]: float models as
//!   safetensors files; [`check_float_model`]: every missing, extra and
//!   mis-shaped tensor by name; [`fold_batch_norms`]: BN folding;
//! - [`calibrate`]: histogram / moving-average observers and the range
//!   methods (min/max, percentile, entropy, MSE);
//! - [`quantise_per_tensor`]: the int8 model (weights per channel,
//!   activations per tensor, int32 biases at `s_in * s_w[c]`);
//! - [`write_blob`] / [`read_blob`]: the model blob fourd-core loads
//!   zero-copy (`docs/model-blob.md`).
//!
//! It re-exports the core's int8 spec ([`fixedpoint`]) so tools share one
//! definition.

#![forbid(unsafe_code)]
#![deny(missing_docs)]
#![cfg_attr(
    not(test),
    deny(clippy::unwrap_used, clippy::expect_used, clippy::panic)
)]

pub use fourd_core::fixedpoint;

pub mod blob;
pub mod bn_fold;
pub mod calibrate;
pub mod engine_models;
pub mod engine_run;
pub mod error;
pub mod observe;
pub mod quantise;
pub mod recorder;
pub mod safetensors_io;
pub mod seeded;
pub mod sensitivity;
pub mod tensor_map;

pub use blob::{read_blob, write_blob, AlignedBytes};
pub use bn_fold::{bn_layers, fold_batch_norms, BN_EPS};
pub use calibrate::{
    calibrate_engine_with, ranges, CalibWarning, HistogramObserver, MovingMinMax, RangeMethod,
};
pub use engine_models::{
    calibrate_engine, float_candidates, load_f32, load_i8, quantise_engine_mixed,
    quantise_engine_model, seeded_engine_model,
};
pub use error::{Error, Result};
pub use observe::{MinMax, Range, RangeWarning};
pub use quantise::{
    qparams_tensor, quantise_bias, quantise_mixed, quantise_per_tensor,
    quantise_weights_per_channel, ChannelWeights, ZERO_ROW_WEIGHT_SCALE,
};
pub use recorder::{
    marker_layer, record_mixed, record_wants, record_wants_with, Recorded, Want, DEFAULT_QPARAMS,
};
pub use safetensors_io::{
    check_float_model, float_model_wants, from_safetensors_bytes, read_safetensors,
    read_safetensors_with_meta, tensor_table_markdown, to_safetensors_bytes, write_safetensors,
    Problem, SafetensorsError, SafetensorsMeta,
};
pub use seeded::{seeded_float_model, seeded_tensor, InitRule, SplitMix64};
pub use sensitivity::{sensitivity_sweep, LayerSensitivity, Sensitivity, FINAL_OUTPUTS};
pub use tensor_map::{Tensor, TensorBuf, TensorMap};
