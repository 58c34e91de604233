//! [`quantise_per_tensor`]: the int8 model of a float model, with
//! activation parameters from calibration ranges (per tensor) and weights
//! symmetric per output channel, in the layout of [`fourd_core::model`].
//!
//! The tensor list comes from the network's int8 loader, recorded with
//! `{tensor}.qparams` answered from the same parameters the quantised model
//! gets, so the input scale every int32 bias is asked with
//! ([`Want::input_scale`]) is the real one. Each wanted tensor is built by
//! name and dtype:
//! - int8 `X.weight`: symmetric per output channel (rows of the first dim),
//!   `s[c] = max|w_c| / 127` (f32), `q = round(w / s[c])` (half away from
//!   zero) clamped to `[-127, 127]`; an all-zero row gets
//!   [`ZERO_ROW_WEIGHT_SCALE`];
//! - f32 `X.weight_scale`: those `s[c]`;
//! - int32 `X.bias`: `round(b[c] / (s_in * s[c]))` in f64, saturated to
//!   i32, with `s_in` the want's input scale ([`Error::MissingInputScale`]
//!   without one);
//! - f32 `T.qparams`: `[scale, zero_point]` of `T`. For a learned int8
//!   tensor `T` (below) from the min/max of its float values, otherwise
//!   `QuantParams::from_range` of the observed range ([`Error::MissingRange`]
//!   if `T` was never observed; degenerate ranges get the documented
//!   fallback and are listed by [`MinMax::warnings`]);
//! - the mixed-precision marker `X.float` of a layer kept in f32: `[1.0]`
//!   (the layer's f32 `X.weight` / `X.bias` are then copied like any other
//!   f32 tensor);
//! - any other f32 tensor (LayerNorm gamma / beta, alpha, the
//!   positional-encoding frequencies `decoder.posenc.fourier` / `.depth`):
//!   copied;
//! - any other int8 tensor `X` (learned activation-like tensors such as
//!   `decoder.queries`): quantised per tensor with `QuantParams::quantize`
//!   under `X.qparams` = `from_range(min, max)` of the float tensor `X`.
//!
//! Every tensor that cannot be built is an error naming it.

use std::collections::hash_map::Entry;
use std::collections::{BTreeMap, BTreeSet, HashMap};

use fourd_core::config::Config;
use fourd_core::fixedpoint::QuantParams;
use fourd_core::graph::panoptic_decoder::{POSENC_DEPTH, POSENC_FOURIER};
use fourd_core::model::{DType, Model, Precision};

use crate::error::{Error, Result};
use crate::observe::MinMax;
use crate::recorder::{marker_layer, record_mixed, Want};
use crate::tensor_map::{Tensor, TensorMap};

/// Scale of an all-zero weight row: `1/127`, as if `max|w| = 1` (the
/// fallback of `QuantParams::symmetric`). Any positive value represents the
/// zeros exactly; an ordinary-sized one keeps the row's int32 bias
/// `b / (s_in * s)` as precise as other rows' and far from saturation (a
/// tiny epsilon would overflow it).
pub const ZERO_ROW_WEIGHT_SCALE: f32 = 1.0 / 127.0;

/// Per-output-channel symmetric int8 weights of one float tensor.
#[derive(Clone, Debug, PartialEq)]
pub struct ChannelWeights {
    /// The values, same layout as the float tensor, in `[-127, 127]`.
    pub q: Vec<i8>,
    /// One scale per output channel (row of the first dim).
    pub scales: Vec<f32>,
}

/// Quantises `w` (rows of `per` values, `w.len() / per` output channels;
/// `per = 0` only for an empty `w`) symmetrically per output channel (see
/// the module docs). `name` names the tensor in [`Error::NonFinite`].
pub fn quantise_weights_per_channel(name: &str, w: &[f32], c_out: usize) -> Result<ChannelWeights> {
    if let Some(i) = w.iter().position(|x| !x.is_finite()) {
        return Err(Error::NonFinite {
            name: name.to_string(),
            index: i,
        });
    }
    let per = w.len().checked_div(c_out).unwrap_or(0);
    if per.checked_mul(c_out) != Some(w.len()) {
        return Err(Error::ShapeData {
            name: name.to_string(),
            shape_len: per.saturating_mul(c_out),
            data_len: w.len(),
        });
    }
    let mut out = ChannelWeights {
        q: Vec::with_capacity(w.len()),
        scales: Vec::with_capacity(c_out),
    };
    for c in 0..c_out {
        let row = w.get(c * per..(c + 1) * per).unwrap_or(&[]);
        let amax = row.iter().fold(0.0f32, |m, x| m.max(x.abs()));
        let s = if amax > 0.0 {
            amax / 127.0
        } else {
            ZERO_ROW_WEIGHT_SCALE
        };
        // amax / 127 can underflow to 0 for subnormal rows: keep s > 0.
        let s = if s > 0.0 { s } else { f32::MIN_POSITIVE };
        out.scales.push(s);
        out.q.extend(
            row.iter()
                .map(|&x| (x as f64 / s as f64).round().clamp(-127.0, 127.0) as i8),
        );
    }
    Ok(out)
}

/// `round(b[c] / (s_in * s_w[c]))` in f64, saturated to i32. `name` names
/// the bias in errors (non-finite values or scales).
pub fn quantise_bias(
    name: &str,
    b: &[f32],
    input_scale: f32,
    weight_scales: &[f32],
) -> Result<Vec<i32>> {
    if !(input_scale.is_finite() && input_scale > 0.0) {
        return Err(Error::Unsupported {
            name: name.to_string(),
            reason: "input scale must be finite and > 0",
        });
    }
    if b.len() != weight_scales.len() {
        return Err(Error::ShapeData {
            name: name.to_string(),
            shape_len: weight_scales.len(),
            data_len: b.len(),
        });
    }
    b.iter()
        .zip(weight_scales)
        .enumerate()
        .map(|(i, (&b, &s))| {
            let q = b as f64 / (input_scale as f64 * s as f64);
            if !q.is_finite() {
                return Err(Error::NonFinite {
                    name: name.to_string(),
                    index: i,
                });
            }
            // `as` saturates f64 -> i32.
            Ok(q.round() as i32)
        })
        .collect()
}

/// `{tensor}.qparams` as stored: f32 `[scale, zero_point]`.
pub fn qparams_tensor(p: QuantParams) -> [f32; 2] {
    [p.scale, p.zero_point as f32]
}

fn mismatch(name: &str, t: &Tensor, shape: &[usize]) -> Error {
    Error::FloatMismatch {
        name: name.to_string(),
        expected: (DType::F32, shape.to_vec()),
        got: (t.dtype(), t.shape().to_vec()),
    }
}

/// The float tensor `float` of `shape` (`None` = any shape), needed by
/// wanted tensor `want`.
fn float_tensor<'a>(
    map: &'a TensorMap,
    want: &str,
    float: &str,
    shape: Option<&[usize]>,
) -> Result<(&'a [f32], &'a [usize])> {
    let t = map.get(float).ok_or_else(|| Error::MissingFloat {
        name: want.to_string(),
        float: float.to_string(),
    })?;
    let data = t
        .as_f32()
        .ok_or_else(|| mismatch(float, t, shape.unwrap_or(t.shape())))?;
    if let Some(s) = shape {
        if t.shape() != s {
            return Err(mismatch(float, t, s));
        }
    }
    Ok((data, t.shape()))
}

/// Min/max parameters of a float tensor (learned activation-like tensors).
fn tensor_params(name: &str, x: &[f32]) -> Result<QuantParams> {
    if let Some(i) = x.iter().position(|v| !v.is_finite()) {
        return Err(Error::NonFinite {
            name: name.to_string(),
            index: i,
        });
    }
    let lo = x.iter().copied().fold(f32::INFINITY, f32::min);
    let hi = x.iter().copied().fold(f32::NEG_INFINITY, f32::max);
    Ok(QuantParams::from_range(lo, hi))
}

fn is_parameter(name: &str) -> bool {
    [".weight", ".bias", ".alpha", ".weight_scale", ".qparams"]
        .iter()
        .any(|s| name.ends_with(s))
        || name == POSENC_FOURIER
        || name == POSENC_DEPTH
}

struct Builder<'a> {
    float: &'a TensorMap,
    table: BTreeMap<String, QuantParams>,
    learned: BTreeMap<String, QuantParams>,
    weights: HashMap<String, ChannelWeights>,
}

impl Builder<'_> {
    /// Per-channel weights of float tensor `float` (of `shape` when given;
    /// quantised once, then cached), for wanted tensor `want`.
    fn weights(
        &mut self,
        want: &str,
        float: &str,
        shape: Option<&[usize]>,
    ) -> Result<&ChannelWeights> {
        let (w, s) = float_tensor(self.float, want, float, shape)?;
        Ok(match self.weights.entry(float.to_string()) {
            Entry::Occupied(e) => e.into_mut(),
            Entry::Vacant(v) => {
                let c_out = s.first().copied().unwrap_or(0);
                v.insert(quantise_weights_per_channel(float, w, c_out)?)
            }
        })
    }

    fn build(&mut self, w: &Want, out: &mut TensorMap) -> Result<()> {
        let name = w.name.as_str();
        match w.dtype {
            DType::I8 => {
                if name.ends_with(".weight") {
                    let q = self.weights(name, name, Some(&w.shape))?.q.clone();
                    out.insert_i8(name, &w.shape, q)
                } else {
                    let (x, _) = float_tensor(self.float, name, name, Some(&w.shape))?;
                    let p = match self.learned.get(name) {
                        Some(p) => *p,
                        None => tensor_params(name, x)?,
                    };
                    out.insert_i8(name, &w.shape, x.iter().map(|&v| p.quantize(v)).collect())
                }
            }
            DType::I32 => {
                let Some(base) = name.strip_suffix(".bias") else {
                    return Err(Error::Unsupported {
                        name: name.to_string(),
                        reason: "the only int32 tensors are `.bias`",
                    });
                };
                let s_in = w.input_scale.ok_or_else(|| Error::MissingInputScale {
                    name: name.to_string(),
                })?;
                let (b, _) = float_tensor(self.float, name, name, Some(&w.shape))?;
                let wname = format!("{base}.weight");
                let scales = &self.weights(name, &wname, None)?.scales;
                if scales.len() != b.len() {
                    return Err(Error::ShapeData {
                        name: name.to_string(),
                        shape_len: scales.len(),
                        data_len: b.len(),
                    });
                }
                let q = quantise_bias(name, b, s_in, scales)?;
                out.insert_i32(name, &w.shape, q)
            }
            DType::F32 => {
                if let Some(base) = name.strip_suffix(".weight_scale") {
                    let wname = format!("{base}.weight");
                    let s = self.weights(name, &wname, None)?.scales.clone();
                    out.insert_f32(name, &w.shape, s)
                } else if marker_layer(name).is_some() {
                    out.insert_f32(name, &w.shape, vec![1.0])
                } else if let Some(t) = name.strip_suffix(".qparams") {
                    let p = *self.table.get(t).ok_or_else(|| Error::MissingRange {
                        name: t.to_string(),
                    })?;
                    out.insert_f32(name, &w.shape, qparams_tensor(p).to_vec())
                } else {
                    let (x, _) = float_tensor(self.float, name, name, Some(&w.shape))?;
                    out.insert_f32(name, &w.shape, x.to_vec())
                }
            }
        }
    }
}

/// The int8 model of float model `float`: records the int8 wants of
/// `loader` (for a model of `config`) with `{tensor}.qparams` answered
/// from `ranges` and from the learned float tensors, then builds every
/// wanted tensor as the module docs say. The keys of the result are
/// exactly the recorded wants.
///
/// Errors, naming the tensor: a missing or mis-shaped float tensor
/// ([`Error::MissingFloat`], [`Error::FloatMismatch`]), a missing range
/// ([`Error::MissingRange`]), a bias without input scale
/// ([`Error::MissingInputScale`]), non-finite floats ([`Error::NonFinite`]),
/// a want no rule builds ([`Error::Unsupported`]), and those of
/// [`record_mixed`].
pub fn quantise_per_tensor<F>(
    config: Config,
    float: &TensorMap,
    ranges: &MinMax,
    loader: F,
) -> Result<TensorMap>
where
    F: FnOnce(&Model<'_>) -> fourd_core::Result<()>,
{
    quantise_mixed(config, float, ranges, &BTreeSet::new(), loader)
}

/// [`quantise_per_tensor`] with the layers of `keep_float` kept in f32
/// (mixed precision: their markers and float tensors instead of int8
/// weights; see [`fourd_core::model`]). A name that is no layer the loader
/// can keep in f32 is [`Error::Unsupported`].
pub fn quantise_mixed<F>(
    config: Config,
    float: &TensorMap,
    ranges: &MinMax,
    keep_float: &BTreeSet<String>,
    loader: F,
) -> Result<TensorMap>
where
    F: FnOnce(&Model<'_>) -> fourd_core::Result<()>,
{
    // Learned tensors: every float tensor without a parameter suffix gets
    // min/max parameters of its own values (they win over any range).
    let mut learned = BTreeMap::new();
    for (name, t) in float.iter() {
        if let (false, Some(x)) = (is_parameter(name), t.as_f32()) {
            if x.iter().all(|v| v.is_finite()) {
                learned.insert(name.to_string(), tensor_params(name, x)?);
            }
        }
    }
    let mut table = ranges.table();
    table.extend(learned.iter().map(|(k, v)| (k.clone(), *v)));
    let wants = record_mixed(config, Precision::Int8, &table, keep_float, loader)?.wants;
    let mut b = Builder {
        float,
        table,
        learned,
        weights: HashMap::new(),
    };
    let mut out = TensorMap::new();
    for w in &wants {
        b.build(w, &mut out)?;
    }
    Ok(out)
}
