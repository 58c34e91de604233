//! Fully connected layer `y = act(x W^T + b [+ residual])`, f32 and int8.
//!
//! Layouts: `x` is `rows x c_in`, `W` is `[c_out][c_in]`, `y` and the optional
//! residual are `rows x c_out`, all row-major. The residual is added *before*
//! the activation, so one kernel serves ResNet-style `relu(conv + shortcut)`
//! and the transformer's `x + FFN(x)` (activation `Identity`).
//!
//! Output rows are split into parts through the [`Executor`]; every output
//! row depends only on its own input row, in a fixed order, so any part
//! count gives bit-identical results (f32 included).
//!
//! # int8 pipeline ([`LinearI8`])
//! Per output channel `o` (`s_w[o]` its weight scale):
//! 1. `acc = bias'[o] + sum_c x[c] * w[o][c]` in i32, where
//!    `bias'[o] = bias[o] - zp_in * sum_c w[o][c]` is folded once at prepare
//!    (TFLite style), so the hot loop is a pure i8 x i8 -> i32 dot product.
//!    `acc` is an integer at scale `s_in * s_w[o]` (zero point 0).
//!    **Overflow bound**: `|x| <= 128`, `|w| <= 127`, so every partial sum is
//!    at most `c_in * 128 * 127 + |bias'[o]|`; construction rejects any layer
//!    where that exceeds `2^31 - 1` (so `c_in <= 132104` with zero bias).
//! 2. Output stage ([`EpilogueI8`], shared with `conv2d` and `sparse::conv`;
//!    bounds derived in `kernels/epilogue.rs`), into the pre-activation
//!    domain `(s_pre, zp_pre)`:
//!    - no residual: `q_pre = requantize_i8(acc, requant[o], zp_pre)` with
//!      `requant[o] = s_in * s_w[o] / s_pre`, one rounding (half up);
//!    - residual (int8 at `(s_r, zp_r)`): `acc` and `r - zp_r` are both
//!      rescaled into Q19.12 pre-activation LSBs and their sum is rounded
//!      **once** (`requant[o]` then carries the factor `2^12`).
//!
//!    **Error** vs the exact pre-activation `pre/s_pre + zp_pre` (before
//!    saturation, both sides saturated): `<= 1/2 LSB` without residual,
//!    `<= 1/2 + 2^-12 LSB` with it (two Q.12 term roundings of `2^-13`),
//!    plus the Q0.31 multiplier representation error
//!    `(|acc * r_o| + |(r - zp_r) * s_r/s_pre|) * 2^-31`.
//! 3. Activation ([`ActI8`], as in `conv2d` and `sparse::conv`): a clamp
//!    ([`ActI8::identity`] `[-128, 127]`, [`ActI8::relu`]`(zp_out)`
//!    `[zp_out, 127]`) works in the output domain (`s_pre = s_out`,
//!    `zp_pre = zp_out`) - exact, no extra error, and identical to the ReLU
//!    LUT. [`ActI8::Lut`] maps through a [`Lut256`](crate::fixedpoint::Lut256)
//!    from the pre-activation to the output parameters (adds the LUT's own
//!    1/2 LSB output rounding and the activation's Lipschitz constant times
//!    the pre-activation error); [`I8LayerConfig::output`](crate::kernels::epilogue::I8LayerConfig::output) then holds the
//!    pre-activation parameters. The layer never builds a LUT: a model blob
//!    stores it, and a caller starting from an [`Activation`] uses
//!    [`ActI8::for_activation`].
//!
//! The hot-path struct [`LinearI8`] is a plain view of slices (weights,
//! folded bias, multipliers, the activation): [`LinearI8::prepare`] fills
//! caller-provided storage from float scales (or [`LinearI8::prepare_in`]
//! from an [`Arena`]); a model blob holding precomputed values uses
//! [`LinearI8::new`], which validates them.
//!
//! # f32 ([`LinearF32`])
//! `y[o] = act(((sum_c x[c] * w[o][c]) + b[o]) + r[o])`, the dot product
//! accumulated in f32 in channel order `c = 0, 1, ...`, then bias, then
//! residual, then [`Activation::eval`]. NaN in any input propagates to the
//! outputs it reaches (ReLU of NaN is NaN); `inf * 0` gives NaN.
//!
//! [`ActI8`]: crate::kernels::epilogue::ActI8
//! [`ActI8::identity`]: crate::kernels::epilogue::ActI8::identity
//! [`ActI8::relu`]: crate::kernels::epilogue::ActI8::relu
//! [`ActI8::Lut`]: crate::kernels::epilogue::ActI8::Lut
//! [`ActI8::for_activation`]: crate::kernels::epilogue::ActI8::for_activation

use crate::arena::{Arena, ArenaPlan};
use crate::error::{check_len, checked_mul, Error, Result};
use crate::exec::{for_each_row_part, Executor};
use crate::fixedpoint::{Activation, Requant};
use crate::kernels::dot::{DotLayer, DotOp, DotPolicy, F32Dot, I8Dot};
pub use crate::kernels::epilogue::check_quant_params;
use crate::kernels::epilogue::{prepare_i8_layer, EpilogueI8, I8LayerConfig};
use crate::kernels::gemm::Dense;

/// Largest magnitude of an int8 activation (`-128`).
const X_ABS_MAX: i64 = 128;
/// Largest magnitude of an int8 weight (symmetric range `[-127, 127]`).
const W_ABS_MAX: i64 = 127;

/// Row `r` of a row-major `rows x len` slice, or an empty slice when out of
/// range (callers check shapes first, so this never truncates in practice;
/// it only keeps indexing panic-free).
#[inline(always)]
pub(crate) fn row<T>(s: &[T], r: usize, len: usize) -> &[T] {
    s.get(r * len..(r + 1) * len).unwrap_or(&[])
}

// ---------------------------------------------------------------------------
// the layer
// ---------------------------------------------------------------------------

/// A validated fully connected layer in any precision: its `(c_in,
/// c_out)`, a view of its weights (`[c_out][c_in]`) and what the layer
/// keeps of its precision ([`DotLayer`]). [`LinearF32`], [`LinearI8`] and
/// [`LinearDq`](crate::kernels::linear_dq::LinearDq) are its precisions;
/// [`linear`] runs any of them.
pub type Linear<'a, L> = DotOp<'a, (usize, usize), L>;

/// A validated f32 fully connected layer.
pub type LinearF32<'a> = Linear<'a, F32Dot<'a>>;

impl<'a, L: DotLayer> Linear<'a, L> {
    /// Input channels.
    pub fn c_in(&self) -> usize {
        self.geom.0
    }
    /// Output channels.
    pub fn c_out(&self) -> usize {
        self.geom.1
    }
    /// The weights, `[c_out][c_in]`.
    pub fn weights(&self) -> &'a [<L::Dot as DotPolicy>::Weight] {
        self.weights
    }
}

impl<'a> LinearF32<'a> {
    /// Checks `weights.len() == c_out * c_in` and `bias.len() == c_out`.
    /// Any activation is allowed. Float values are not checked (NaN
    /// propagates, see the module docs).
    pub fn new(
        c_in: usize,
        c_out: usize,
        weights: &'a [f32],
        bias: Option<&'a [f32]>,
        act: Activation,
    ) -> Result<Self> {
        check_len(
            "linear.weights",
            checked_mul("linear.weights", c_out, c_in)?,
            weights.len(),
        )?;
        if let Some(b) = bias {
            check_len("linear.bias", c_out, b.len())?;
        }
        Ok(DotOp {
            geom: (c_in, c_out),
            weights,
            layer: F32Dot { bias, act },
        })
    }

    /// The activation.
    pub fn act(&self) -> Activation {
        self.layer.act
    }
    /// The bias, `[c_out]`, if any.
    pub fn bias(&self) -> Option<&'a [f32]> {
        self.layer.bias
    }
}

/// Checks `x`, `residual` and `out` against `rows` and the layer's widths.
fn check_io<T, U>(
    c_in: usize,
    c_out: usize,
    rows: usize,
    x: &[T],
    residual: Option<&[U]>,
    out_len: usize,
) -> Result<()> {
    check_len("linear.x", checked_mul("linear.x", rows, c_in)?, x.len())?;
    let n_out = checked_mul("linear.out", rows, c_out)?;
    check_len("linear.out", n_out, out_len)?;
    if let Some(r) = residual {
        check_len("linear.residual", n_out, r.len())?;
    }
    Ok(())
}

/// The one loop nest of every precision: `x` (`rows x c_in`), `weights`
/// (`[c_out][c_in]`), `residual` and `out` (`rows x c_out`), shapes checked
/// here, output rows split through `exec`. Per output, in this order: the
/// dot product over `c = 0, 1, ...` from [`DotPolicy::zero`], then the
/// bias, then [`DotPolicy::finish`] (residual, activation / output stage).
/// Each part's rows go through the policy's GEMM hook
/// ([`DotPolicy::dense`]) on the executor's [`Executor::isa`].
#[allow(clippy::too_many_arguments)]
pub(crate) fn linear_run<P: DotPolicy, E: Executor>(
    exec: &E,
    pol: &P,
    c_in: usize,
    c_out: usize,
    weights: &[P::Weight],
    rows: usize,
    x: &[P::In],
    residual: Option<&[P::In]>,
    out: &mut [P::Out],
) -> Result<()> {
    check_io(c_in, c_out, rows, x, residual, out.len())?;
    let isa = exec.isa();
    let mut no_scratch: [u8; 0] = [];
    for_each_row_part(exec, rows, c_out, out, &mut no_scratch, 0, |p| {
        let (r0, m) = (p.rows.start, p.rows.len());
        let d = Dense {
            rows: m,
            k: c_in,
            n: c_out,
            x: x.get(r0 * c_in..(r0 + m) * c_in).unwrap_or(&[]),
            weights,
            residual: residual.map(|s| s.get(r0 * c_out..(r0 + m) * c_out).unwrap_or(&[])),
        };
        pol.dense(isa, &d, p.out);
    });
    Ok(())
}

/// `y = act(x W^T + b [+ residual])` for `rows` rows in the layer's
/// precision, split by output rows through `exec`. `x` is `rows x c_in`,
/// `residual` and `out` are `rows x c_out`. An f32 layer takes a residual
/// or not; an int8 layer (and a float layer of an int8 model) requires one
/// exactly when it was prepared with residual parameters.
///
/// Errors: `InvalidParameter` (`"linear.residual"`) for a residual whose
/// presence differs from the prepared parameters, then `ShapeMismatch` for
/// any wrong length.
pub fn linear<E: Executor, L: DotLayer>(
    exec: &E,
    layer: &Linear<'_, L>,
    rows: usize,
    x: &[<L::Dot as DotPolicy>::In],
    residual: Option<&[<L::Dot as DotPolicy>::In]>,
    out: &mut [<L::Dot as DotPolicy>::Out],
) -> Result<()> {
    let l = layer;
    l.layer
        .check_residual("linear.residual", residual.is_some())?;
    // int8: acc i32 at s_in * s_w[o]; `LinearI8::new` bounds it below 2^31.
    let pol = l.layer.policy();
    let (c_in, c_out) = l.geom;
    linear_run(exec, &pol, c_in, c_out, l.weights, rows, x, residual, out)
}

/// [`linear`] under the name the f32 tests call.
pub use self::linear as linear_f32;
/// [`linear`] under the name the int8 tests call.
pub use self::linear as linear_i8;

// ---------------------------------------------------------------------------
// int8
// ---------------------------------------------------------------------------

/// Precomputed int8 parameters, as a model blob stores them, for
/// [`LinearI8::new`].
#[derive(Clone, Copy, Debug)]
pub struct LinearI8Parts<'a> {
    /// Input channels.
    pub c_in: usize,
    /// Output channels.
    pub c_out: usize,
    /// `[c_out][c_in]`, symmetric int8 in `[-127, 127]`.
    pub weights: &'a [i8],
    /// Folded bias `bias - zp_in * sum_c w[o][c]`, i32 at `s_in * s_w[o]`.
    pub bias: &'a [i32],
    /// Output stage: per output channel requantisation into the
    /// pre-activation domain (`c_out` multipliers), optional residual,
    /// activation.
    pub epilogue: EpilogueI8<'a>,
}

/// A validated int8 fully connected layer: a plain view of slices, the hot
/// path uses integers only. See the module docs for the pipeline and bounds.
/// Its policy is [`I8Dot::folded`]: the bias holds the input zero point.
pub type LinearI8<'a> = Linear<'a, I8Dot<'a>>;

/// Float description of an int8 layer, for [`LinearI8::prepare`]: its
/// shape and the [`I8LayerConfig`] every int8 dot-product layer carries.
#[derive(Clone, Copy, Debug)]
pub struct LinearI8Config<'a> {
    /// Input channels.
    pub c_in: usize,
    /// Output channels.
    pub c_out: usize,
    /// Weights `[c_out][c_in]` and their quantisation.
    pub layer: I8LayerConfig<'a>,
}

/// Appends the storage [`LinearI8::prepare_in`] carves (one [`Requant`] per
/// output channel, then the folded bias, `c_out` i32) to `plan`, exactly.
pub const fn linear_i8_prepare_plan(plan: ArenaPlan, c_out: usize) -> ArenaPlan {
    plan.slice::<Requant>(c_out).slice::<i32>(c_out)
}

impl<'a> LinearI8<'a> {
    /// Validates precomputed parameters: lengths (`weights` is
    /// `c_out * c_in`, `bias` and the epilogue's `requant` are `c_out`),
    /// weights in `[-127, 127]` (the epilogue validated itself), and the
    /// accumulator bound `c_in * 128 * 127 + |bias[o]| <= 2^31 - 1` for
    /// every channel (`OutOfRange` naming `linear.c_in` otherwise).
    pub fn new(p: LinearI8Parts<'a>) -> Result<Self> {
        let n_w = checked_mul("linear.weights", p.c_out, p.c_in)?;
        check_len("linear.weights", n_w, p.weights.len())?;
        check_len("linear.bias", p.c_out, p.bias.len())?;
        check_len("linear.requant", p.c_out, p.epilogue.channels())?;
        if let Some(i) = p.weights.iter().position(|&w| w == i8::MIN) {
            return Err(Error::OutOfRange {
                what: "linear.weights",
                index: i,
                value: -128,
                min: -W_ABS_MAX,
                max: W_ABS_MAX,
            });
        }
        // Accumulator bound: c_in * 128 * 127 + |bias'| < 2^31 (i64/i128-free:
        // c_in as i64 is exact for any realistic usize on 32/64-bit targets).
        let max_bias = p.bias.iter().map(|b| (*b as i64).abs()).max().unwrap_or(0);
        let headroom = (i32::MAX as i64 - max_bias) / (X_ABS_MAX * W_ABS_MAX);
        if (p.c_in as u64) > headroom as u64 {
            return Err(Error::OutOfRange {
                what: "linear.c_in",
                index: 0,
                value: p.c_in.min(i64::MAX as usize) as i64,
                min: 0,
                max: headroom,
            });
        }
        Ok(DotOp {
            geom: (p.c_in, p.c_out),
            weights: p.weights,
            layer: I8Dot::folded(p.bias, p.epilogue),
        })
    }

    /// Derives the int8 parameters from float scales into caller storage,
    /// both of length `c_out`: the multipliers into `requant` (as
    /// `Conv2dI8::prepare` and `SparseConvI8::prepare`) and the bias with
    /// `zp_in` folded in (exact, i64) into `folded_bias` - the one extra
    /// argument, because only this kernel folds the zero point (its inputs
    /// have no padding or missing neighbours). Derives the output stage with
    /// [`EpilogueI8::prepare`] (`cfg.output` as the pre-activation domain)
    /// and checks the result with [`LinearI8::new`].
    ///
    /// Errors: `ShapeMismatch` for `"linear.weights"`,
    /// `"linear.weight_scales"`, `"linear.bias"`, `"linear.requant"`,
    /// `"linear.folded_bias"`; `NonFinite` / `InvalidParameter` for bad
    /// weight scales; `InvalidParameter` / `OutOfRange` for bad `input`,
    /// `output` or `residual` parameters; `OutOfRange` (`"linear.bias"`) for
    /// a folded bias outside i32; [`EpilogueI8::prepare`]'s and
    /// [`LinearI8::new`]'s errors.
    pub fn prepare(
        cfg: &LinearI8Config<'a>,
        requant: &'a mut [Requant],
        folded_bias: &'a mut [i32],
    ) -> Result<Self> {
        let (c_in, c_out) = (cfg.c_in, cfg.c_out);
        check_len("linear.folded_bias", c_out, folded_bias.len())?;
        let n_w = checked_mul("linear.weights", c_out, c_in)?;
        let epilogue = prepare_i8_layer!("linear", cfg.layer, n_w, c_out, requant)?;
        let zp_in = cfg.layer.input.zero_point as i64;
        for o in 0..c_out {
            let w = row(cfg.layer.weights, o, c_in);
            let wsum: i64 = w.iter().map(|&v| v as i64).sum();
            let b = cfg.layer.bias.and_then(|b| b.get(o)).copied().unwrap_or(0) as i64;
            // |b| < 2^31, |zp_in * wsum| <= 128 * 127 * c_in: exact in i64.
            let folded = b - zp_in * wsum;
            let folded = i32::try_from(folded).map_err(|_| Error::OutOfRange {
                what: "linear.bias",
                index: o,
                value: folded,
                min: i32::MIN as i64,
                max: i32::MAX as i64,
            })?;
            if let Some(slot) = folded_bias.get_mut(o) {
                *slot = folded;
            }
        }
        LinearI8::new(LinearI8Parts {
            c_in,
            c_out,
            weights: cfg.layer.weights,
            bias: folded_bias,
            epilogue,
        })
    }

    /// [`LinearI8::prepare`] with the storage carved from `arena` (layout:
    /// [`linear_i8_prepare_plan`]).
    pub fn prepare_in(cfg: &LinearI8Config<'a>, arena: &mut Arena<'a>) -> Result<Self> {
        let requant = arena.alloc::<Requant>(cfg.c_out)?;
        let folded_bias = arena.alloc::<i32>(cfg.c_out)?;
        Self::prepare(cfg, requant, folded_bias)
    }

    /// Whether the layer adds a residual (then every call must pass one).
    pub fn has_residual(&self) -> bool {
        self.layer.epilogue.has_residual()
    }
    /// The validated parameters.
    pub fn parts(&self) -> LinearI8Parts<'a> {
        LinearI8Parts {
            c_in: self.c_in(),
            c_out: self.c_out(),
            weights: self.weights,
            bias: self.layer.bias,
            epilogue: self.layer.epilogue,
        }
    }
}
