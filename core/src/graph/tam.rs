//! The Tracklet Association Module's scoring MLP (paper §3.3, supplement
//! A), generic over the backend: 4 fully connected layers on one pair row
//! `[enc64(c_a), enc64(c_b), q_a, q_b, enc64(gap), iou]`
//! ([`crate::track::pair_features`], `P = 192 + 2D + 1` values) giving one
//! association logit; the score is its sigmoid, in `(0, 1)`, which the
//! memory bank thresholds with `config.tam_threshold`.
//!
//! Layers (names stable): `tam.fc1` (`P -> D`, ReLU), `tam.fc2` (`D -> D`,
//! ReLU), `tam.fc3` (`D -> D/2`, ReLU), `tam.fc4` (`D/2 -> 1`, identity).
//! The pair row is the float input `tam.input` (int8: quantised with
//! `tam.input.qparams`). The sigmoid of the logit is computed in f32 from
//! the (dequantised) logit: it is one value per pair, outside the hot path.
//!
//! Rows are scored one at a time (the bank asks per pair); buffers are on
//! the stack, bounded by [`TAM_MAX_ROW`]. The observer is not called per
//! pair (there can be thousands per frame); [`tam_score_observed`] scores
//! one row and reports every layer, which calibration uses.
//!
//! NaN in a pair row: the f32 MLP propagates it (a NaN score, which the
//! bank never matches); the int8 MLP quantises it to the input zero point
//! (real 0, as `QuantParams::quantize` does), so its score stays finite.

use crate::arena::{Arena, ArenaPlan};
use crate::error::{check_capacity, check_len, Result};
use crate::exec::SingleThread;
use crate::fixedpoint::Activation;
use crate::graph::backend::{LinearIn, NoObserver, Numerics, Observer, OutParams, TensorView};
use crate::graph::load::{linear_load_plan, Load};
use crate::model::Model;
use crate::track::pair_feature_len;

/// Longest pair row (and widest layer) the stack buffers hold: `D <= 128`
/// gives `P = 449`.
pub const TAM_MAX_ROW: usize = 512;

/// Layer names in order.
pub const TAM_LAYERS: [&str; 4] = ["tam.fc1", "tam.fc2", "tam.fc3", "tam.fc4"];
/// Name of the pair-row input.
pub const TAM_INPUT: &str = "tam.input";

/// Widths `[P, D, D, D/2, 1]` of the MLP for model width `d`.
pub const fn tam_widths(d: usize) -> [usize; 5] {
    let half = if d / 2 == 0 { 1 } else { d / 2 };
    [pair_feature_len(d), d, d, half, 1]
}

/// The prepared TAM MLP.
pub struct TamWeights<'m, B: Numerics> {
    /// `fc1..fc4`.
    pub layers: [B::Linear<'m>; 4],
    /// Parameters of the pair row input.
    pub input: B::Params,
}

/// Int8 load bytes of the TAM MLP (f32: none).
pub const fn tam_load_plan(plan: ArenaPlan, d: usize, int8: bool) -> ArenaPlan {
    if !int8 {
        return plan;
    }
    let w = tam_widths(d);
    let plan = linear_load_plan(plan, w[1]);
    let plan = linear_load_plan(plan, w[2]);
    let plan = linear_load_plan(plan, w[3]);
    linear_load_plan(plan, w[4])
}

/// Loads `tam.fc1..fc4` (with biases).
pub fn load_tam<'m, B: Load>(m: &Model<'m>, arena: &mut Arena<'m>) -> Result<TamWeights<'m, B>> {
    let w = tam_widths(m.config().d_model);
    check_capacity("tam.row", TAM_MAX_ROW, w[0])?;
    let input = <B as Load>::tensor_params(m, TAM_INPUT)?;
    let acts = [
        Activation::Relu,
        Activation::Relu,
        Activation::Relu,
        Activation::Identity,
    ];
    let mut p = input;
    let mut load = |i: usize, p: &mut B::Params| -> Result<B::Linear<'m>> {
        let l = <B as Load>::linear(
            m,
            arena,
            TAM_LAYERS[i],
            (w[i], w[i + 1]),
            true,
            *p,
            None,
            acts[i],
        )?;
        *p = l.out_params();
        Ok(l)
    };
    let l0 = load(0, &mut p)?;
    let l1 = load(1, &mut p)?;
    let l2 = load(2, &mut p)?;
    let l3 = load(3, &mut p)?;
    Ok(TamWeights {
        layers: [l0, l1, l2, l3],
        input,
    })
}

fn run<B: Numerics, O: Observer>(
    w: &TamWeights<'_, B>,
    row: &[f32],
    obs: Option<&mut O>,
) -> Result<f32> {
    let p = B::linear_dims(&w.layers[0]).0;
    check_len("tam.row", p, row.len())?;
    check_capacity("tam.row", TAM_MAX_ROW, p)?;
    let zero = B::Elem::default();
    let mut a = [zero; TAM_MAX_ROW];
    let mut b = [zero; TAM_MAX_ROW];
    for (q, &x) in a.iter_mut().zip(row) {
        *q = B::from_real(w.input, x);
    }
    let mut obs = obs;
    let mut width = p;
    for (i, l) in w.layers.iter().enumerate() {
        let (ci, co) = B::linear_dims(l);
        check_len(TAM_LAYERS[i], width, ci)?;
        check_capacity(TAM_LAYERS[i], TAM_MAX_ROW, co)?;
        let (x, y) = if i % 2 == 0 {
            (&a[..ci], &mut b[..co])
        } else {
            (&b[..ci], &mut a[..co])
        };
        // One row: a single part, whatever the engine's executor.
        let x = LinearIn {
            rows: 1,
            x,
            residual: None,
        };
        B::linear(&SingleThread, l, x, y)?;
        if let Some(o) = obs.as_deref_mut() {
            o.observe(TAM_LAYERS[i], B::view(l.out_params(), y, &[1, co]));
        }
        width = co;
    }
    check_len("tam.fc4", 1, width)?;
    // After 4 layers the output is in `a` (layers 1 and 3 write `a`).
    let logit = B::to_real(w.layers[3].out_params(), a[0]);
    Ok(crate::fmath::sigmoid(logit))
}

/// The association score `sigmoid(MLP(row))` of one pair row.
pub fn tam_score<B: Numerics>(w: &TamWeights<'_, B>, row: &[f32]) -> Result<f32> {
    run::<B, NoObserver>(w, row, None)
}

/// [`tam_score`], reporting `tam.input` (as f32) and every layer output.
pub fn tam_score_observed<B: Numerics, O: Observer>(
    w: &TamWeights<'_, B>,
    row: &[f32],
    obs: &mut O,
) -> Result<f32> {
    obs.observe(
        TAM_INPUT,
        TensorView::F32 {
            data: row,
            shape: &[1, row.len()],
        },
    );
    run::<B, O>(w, row, Some(obs))
}
