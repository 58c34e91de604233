//! Std-side calibration helpers shared by the graph tests: observers that
//! record layer outputs or their min/max ranges, SQNR between two recorded
//! runs, and the int8 weight/bias quantisation of the seeded models.
//!
//! These mirror what fourd-quant will do for real blobs: per-tensor
//! activation parameters from the min/max seen by the f32 path
//! ([`Ranges`]), weights symmetric per output channel in [-127, 127]
//! ([`quantise_weights_per_channel`]) and biases to int32 at
//! `s_in * s_w[c]` ([`quantise_bias`]).

use std::collections::HashMap;

use fourd_core::fixedpoint::QuantParams;
use fourd_core::graph::backend::{Observer, TensorView};

/// Records every observed layer output: execution order, shape, raw bits
/// (f32 bit patterns or int8 values, for bit-exactness checks) and real
/// (dequantised) values. Panics if a name is observed twice or a view's
/// data length disagrees with its shape.
#[derive(Default, Debug, Clone)]
pub struct Record {
    /// Layer names in the order they were observed.
    pub order: Vec<String>,
    /// Logical shape per layer.
    pub shape: HashMap<String, Vec<usize>>,
    /// Raw values per layer (`f32::to_bits` or the int8 value).
    pub raw: HashMap<String, Vec<i64>>,
    /// Real values per layer (int8 dequantised).
    pub real: HashMap<String, Vec<f64>>,
}

impl Observer for Record {
    fn observe(&mut self, name: &str, t: TensorView<'_>) {
        let raw: Vec<i64> = match t {
            TensorView::F32 { data, .. } => data.iter().map(|x| x.to_bits() as i64).collect(),
            TensorView::I8 { data, .. } => data.iter().map(|&x| x as i64).collect(),
        };
        assert_eq!(raw.len(), t.shape().iter().product::<usize>(), "{name}");
        let real = (0..t.len()).map(|i| t.real(i).unwrap() as f64).collect();
        assert!(!self.raw.contains_key(name), "{name} observed twice");
        self.order.push(name.to_string());
        self.shape.insert(name.to_string(), t.shape().to_vec());
        self.raw.insert(name.to_string(), raw);
        self.real.insert(name.to_string(), real);
    }
}

/// Per-tensor min/max of every observed layer, accumulated over any number
/// of runs (the calibration set).
#[derive(Default, Debug, Clone)]
pub struct Ranges(pub HashMap<String, (f32, f32)>);

impl Ranges {
    /// Widens the range of `name` by the values `xs` (e.g. for an input
    /// that is not a layer output).
    pub fn add(&mut self, name: &str, xs: impl Iterator<Item = f32>) {
        let e = self
            .0
            .entry(name.to_string())
            .or_insert((f32::INFINITY, f32::NEG_INFINITY));
        for x in xs {
            e.0 = e.0.min(x);
            e.1 = e.1.max(x);
        }
    }

    /// Asymmetric int8 parameters covering the recorded range of `name`
    /// (`QuantParams::from_range`). Panics if `name` was never recorded.
    pub fn params(&self, name: &str) -> QuantParams {
        let (lo, hi) = *self
            .0
            .get(name)
            .unwrap_or_else(|| panic!("no range for {name}"));
        QuantParams::from_range(lo, hi)
    }
}

impl Observer for Ranges {
    fn observe(&mut self, name: &str, t: TensorView<'_>) {
        self.add(name, (0..t.len()).map(|i| t.real(i).unwrap()));
    }
}

/// SQNR in dB of the real values of layer `name` in `test` against
/// `reference` (two [`Record`]s of the same graph). Panics if either lacks
/// the layer or the lengths differ.
pub fn layer_sqnr_db(reference: &Record, test: &Record, name: &str) -> f64 {
    let r = &reference.real[name];
    let t = &test.real[name];
    assert_eq!(r.len(), t.len(), "{name}: lengths");
    crate::sqnr_db(r, t)
}

/// SQNR in dB of `test` against `reference`, both as real values.
pub fn view_sqnr_db(reference: &TensorView<'_>, test: &TensorView<'_>) -> f64 {
    assert_eq!(reference.len(), test.len(), "view lengths");
    let r: Vec<f64> = (0..reference.len())
        .map(|i| reference.real(i).unwrap() as f64)
        .collect();
    let t: Vec<f64> = (0..test.len())
        .map(|i| test.real(i).unwrap() as f64)
        .collect();
    crate::sqnr_db(&r, &t)
}

/// Int8 weights of one layer, symmetric per output channel.
#[derive(Debug, Clone, Default)]
pub struct QuantWeights {
    /// `[c_out][per]` values in [-127, 127].
    pub q: Vec<i8>,
    /// One scale per output channel (`real = scale[c] * q`).
    pub scales: Vec<f32>,
}

/// Quantises `w` (laid out `[c_out][per]`, `per = w.len() / c_out`)
/// symmetrically per output channel: `s[c] = max|w_c| / 127` (via
/// `QuantParams::symmetric`), `q = round(w / s[c])` clamped to [-127, 127].
pub fn quantise_weights_per_channel(w: &[f32], c_out: usize) -> QuantWeights {
    assert!(
        c_out > 0 && w.len() % c_out == 0,
        "weights not [c_out][per]"
    );
    let per = w.len() / c_out;
    let mut out = QuantWeights::default();
    for co in 0..c_out {
        let ws = &w[co * per..(co + 1) * per];
        let amax = ws.iter().fold(0.0f32, |m, w| m.max(w.abs()));
        let s = QuantParams::symmetric(amax).scale;
        out.scales.push(s);
        out.q.extend(
            ws.iter()
                .map(|&w| (w as f64 / s as f64).round().clamp(-127.0, 127.0) as i8),
        );
    }
    out
}

/// Bias to int32 at scale `s_in * s_w[c]`: `round(b[c] / (s_in * s_w[c]))`.
pub fn quantise_bias(b: &[f32], s_in: f32, weight_scales: &[f32]) -> Vec<i32> {
    assert_eq!(b.len(), weight_scales.len(), "bias vs weight scales");
    b.iter()
        .zip(weight_scales)
        .map(|(&b, &s)| (b as f64 / (s_in as f64 * s as f64)).round() as i32)
        .collect()
}
