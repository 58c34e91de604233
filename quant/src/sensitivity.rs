//! Per-layer sensitivity and own error: quantise one layer at a time.
//!
//! Mixed precision keeps a layer's arithmetic in f32 while its input and
//! output stay int8 activations at their calibrated parameters
//! ([`fourd_core::kernels::dq`]). So the question "what does making this
//! layer int8 cost?" is asked against the **all-float-layers** model `F`:
//! the int8 model with every candidate layer (linear, conv2d, sparse conv,
//! attention) kept in f32, where only the activation roundings remain. For
//! each candidate `L` the sweep runs `F_L`, the same model with `L` alone
//! in int8, on the sweep clips, and measures against `F`:
//!
//! - **own error** of `L`: SQNR and cosine of `L`'s output in `F_L` vs in
//!   `F`. Every layer upstream of `L` is the same f32 layer in both runs,
//!   so `L` sees bit-identical inputs: the float model's activations
//!   (rounded to `L`'s int8 input grid) feed the quantised layer, and the
//!   difference is `L`'s own int8 arithmetic (weights, multipliers, LUTs,
//!   fixed-point softmax) and nothing else. (ORT's qdq_loss_debug calls
//!   the analogous number the QDQ error of a tensor.)
//! - **sensitivity** of `L`: the mean SQNR (dB) over the final outputs
//!   ([`FINAL_OUTPUTS`]: the last head's mask and class logits and, when
//!   the bank holds tracks, the TAM score) of `F_L` vs `F`: how much `L`
//!   alone in int8 degrades what the network outputs. The lowest values
//!   are the layers `--keep-float N` keeps.
//!
//! Cost: one engine run per candidate (about 250 for `embedded`), each
//! about as slow as the f32 engine, so sweep clips are small (the CLI
//! thins one clip).

use std::collections::{BTreeMap, BTreeSet, HashMap};

use fourd_core::config::Config;
use fourd_core::engine::{Clip, Engine};
use fourd_core::exec::Executor;
use fourd_core::graph::backend::{I8Backend, Observer, TensorView};
use fourd_core::model::{Model, Precision, TensorData, TensorSource, TensorWant};

use crate::engine_models::{float_candidates, quantise_engine_mixed};
use crate::engine_run::{arena_buffer, observe_tam_pairs};
use crate::{MinMax, Result, TensorMap};

/// The tensors whose degradation ranks layers (those that exist in a run:
/// the TAM score only when the bank holds tracks).
pub const FINAL_OUTPUTS: [&str; 3] = [
    "decoder.head4.mask_logits",
    "decoder.head4.class_logits",
    "tam.fc4",
];

/// One candidate layer's numbers.
#[derive(Clone, Debug, PartialEq)]
pub struct LayerSensitivity {
    /// The layer.
    pub name: String,
    /// Own error: SQNR (dB) of its output, int8 vs f32 layer on the same
    /// input; `None` when the sweep clips never ran it (for example image
    /// layers without cameras, TAM without tracks).
    pub own_sqnr_db: Option<f64>,
    /// Cosine of the same two outputs.
    pub own_cosine: Option<f64>,
    /// Mean SQNR (dB) of the final outputs with only this layer in int8;
    /// infinite when they are bit-identical to the all-float-layers run.
    pub final_sqnr_db: f64,
}

/// The sweep's result.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Sensitivity {
    /// Every candidate, in load order.
    pub layers: Vec<LayerSensitivity>,
}

impl Sensitivity {
    /// The `n` most sensitive layers (lowest final SQNR first; ties by
    /// name), never-run layers excluded.
    pub fn worst(&self, n: usize) -> Vec<String> {
        let mut v: Vec<&LayerSensitivity> = self
            .layers
            .iter()
            .filter(|l| l.final_sqnr_db.is_finite() || l.own_sqnr_db.is_some())
            .collect();
        v.sort_by(|a, b| {
            a.final_sqnr_db
                .total_cmp(&b.final_sqnr_db)
                .then_with(|| a.name.cmp(&b.name))
        });
        v.into_iter().take(n).map(|l| l.name.clone()).collect()
    }

    /// The entry of layer `name`.
    pub fn get(&self, name: &str) -> Option<&LayerSensitivity> {
        self.layers.iter().find(|l| l.name == name)
    }
}

/// Serves `{layer}.*` from `int8` and everything else from `base` (the
/// all-float-layers model with one layer swapped back to int8).
struct OneLayer<'a> {
    base: &'a TensorMap,
    int8: &'a TensorMap,
    prefix: String,
}

impl TensorSource for OneLayer<'_> {
    fn tensor(&self, want: &TensorWant<'_>) -> Option<TensorData<'_>> {
        if want.name.starts_with(&self.prefix) {
            self.int8.tensor(want)
        } else {
            self.base.tensor(want)
        }
    }
}

/// Observed int8 tensors of one run, keyed by (name, occurrence), as
/// dequantised values (only the names the sweep compares).
#[derive(Default)]
struct Capture {
    keep: BTreeSet<String>,
    seen: HashMap<String, usize>,
    values: BTreeMap<(String, usize), Vec<f32>>,
}

impl Observer for Capture {
    fn observe(&mut self, name: &str, t: TensorView<'_>) {
        if !self.keep.contains(name) {
            return;
        }
        let k = self.seen.entry(name.to_string()).or_insert(0);
        let v = (0..t.len()).filter_map(|i| t.real(i)).collect();
        self.values.insert((name.to_string(), *k), v);
        *k += 1;
    }
}

/// Runs `clips` through the int8 engine of `map`, capturing `keep`; the
/// TAM layers also see every pair of the bank's tracks after each step
/// (as calibration does), so TAM is compared even when no pair is scored.
fn run<E: Executor>(
    cfg: &Config,
    map: &dyn TensorSource,
    clips: &[Clip<'_>],
    exec: &E,
    keep: &BTreeSet<String>,
    buf: &mut [u8],
) -> Result<Capture> {
    let model = Model::new(*cfg, Precision::Int8, map)?;
    let mut engine = Engine::<I8Backend>::new(&model, buf)?;
    let mut cap = Capture {
        keep: keep.clone(),
        ..Capture::default()
    };
    for clip in clips {
        engine.step_observed(clip, exec, &mut cap)?;
        observe_tam_pairs(&engine, cfg.d_model, &mut cap)?;
    }
    Ok(cap)
}

/// Signal energy, noise energy and dot product of `b` against `a`.
fn energies(a: &[f32], b: &[f32]) -> (f64, f64, f64, f64) {
    let (mut e, mut n, mut d, mut eb) = (0.0, 0.0, 0.0, 0.0);
    for (&x, &y) in a.iter().zip(b) {
        let (x, y) = (x as f64, y as f64);
        e += x * x;
        n += (x - y) * (x - y);
        d += x * y;
        eb += y * y;
    }
    (e, n, d, eb)
}

fn sqnr_db(e: f64, n: f64) -> f64 {
    if n == 0.0 {
        f64::INFINITY
    } else {
        10.0 * (e / n).log10()
    }
}

/// SQNR and cosine of every capture of `name` in `got` vs `want`.
fn compare(want: &Capture, got: &Capture, name: &str) -> Option<(f64, f64)> {
    let (mut e, mut n, mut d, mut eb, mut any) = (0.0, 0.0, 0.0, 0.0, false);
    for ((k, i), a) in want.values.range((name.to_string(), 0)..) {
        if k != name {
            break;
        }
        let b = got.values.get(&(k.clone(), *i))?;
        let s = energies(a, b);
        (e, n, d, eb) = (e + s.0, n + s.1, d + s.2, eb + s.3);
        any = true;
    }
    if !any {
        return None;
    }
    let cos = if e * eb == 0.0 {
        if n == 0.0 {
            1.0
        } else {
            0.0
        }
    } else {
        d / (e * eb).sqrt()
    };
    Some((sqnr_db(e, n), cos))
}

/// The sweep (see the module docs) over `clips` for float model `float`
/// calibrated at `ranges`; `progress(done, total)` after each layer.
///
/// Errors: quantisation or engine errors (the models are built here from
/// the same float model and ranges as the blob).
pub fn sensitivity_sweep<E: Executor>(
    cfg: &Config,
    float: &TensorMap,
    ranges: &MinMax,
    clips: &[Clip<'_>],
    exec: &E,
    mut progress: impl FnMut(usize, usize),
) -> Result<Sensitivity> {
    let candidates = float_candidates(cfg)?;
    let all: BTreeSet<String> = candidates.iter().cloned().collect();
    let (base, _) = quantise_engine_mixed(cfg, float, ranges, &all)?;
    let (int8, _) = quantise_engine_mixed(cfg, float, ranges, &BTreeSet::new())?;
    let mut keep: BTreeSet<String> = FINAL_OUTPUTS.iter().map(|s| s.to_string()).collect();
    keep.extend(candidates.iter().cloned());
    let mut buf = arena_buffer(Engine::<I8Backend>::arena_bytes(cfg));
    let reference = run(cfg, &base, clips, exec, &keep, &mut buf)?;
    let mut out = Sensitivity::default();
    for (i, name) in candidates.iter().enumerate() {
        let src = OneLayer {
            base: &base,
            int8: &int8,
            prefix: format!("{name}."),
        };
        let mut keep_l: BTreeSet<String> = FINAL_OUTPUTS.iter().map(|s| s.to_string()).collect();
        keep_l.insert(name.clone());
        let got = run(cfg, &src, clips, exec, &keep_l, &mut buf)?;
        let own = compare(&reference, &got, name);
        let finals: Vec<f64> = FINAL_OUTPUTS
            .iter()
            .filter_map(|f| compare(&reference, &got, f).map(|(s, _)| s))
            .collect();
        // Mean in dB; an output that is bit-identical counts as 200 dB
        // unless all are (then the layer changed nothing: infinite).
        let final_sqnr_db = if finals.iter().all(|s| s.is_infinite()) {
            f64::INFINITY
        } else {
            let fin: Vec<f64> = finals.iter().map(|s| s.min(200.0)).collect();
            fin.iter().sum::<f64>() / fin.len().max(1) as f64
        };
        out.layers.push(LayerSensitivity {
            name: name.clone(),
            own_sqnr_db: own.map(|o| o.0),
            own_cosine: own.map(|o| o.1),
            final_sqnr_db,
        });
        progress(i + 1, candidates.len());
    }
    Ok(out)
}
