//! The one int8 output stage of the accumulating kernels (`linear`,
//! `conv2d`, `sparse::conv`) and the one fixed-point add of int8 terms
//! (`add`, `upsample`, and the fused residual of the three kernels).
//!
//! # Pipeline ([`EpilogueI8`])
//! Per output channel `c`, from an i32 accumulator `acc` at scale
//! `s_acc[c] = s_in * s_w[c]` (zero point 0), an optional int8 residual `r`
//! at `(s_r, zp_r)` and the *pre-activation* parameters `(s_pre, zp_pre)`
//! (the output parameters for clamp activations, the LUT's input parameters
//! otherwise):
//! - **No residual**: `q = requantize_i8(acc, rq[c], zp_pre)` with
//!   `rq[c] = s_acc[c] / s_pre`: exactly one rounding (half up), the direct
//!   TFLite requantisation.
//! - **Residual**: both terms are rescaled into the common add domain, *pre-
//!   activation LSBs with [`ADD_FRAC_BITS`] = 12 fractional bits* (Q19.12 in
//!   an i32): `t_acc = Requant(s_acc[c] / s_pre * 2^12)(acc)` and
//!   `t_r = Requant(s_r / s_pre * 2^12)(r - zp_r)` ([`AddTerm`]), then the sum
//!   is rounded **once**: `q = sat_i8(floor((t_acc + t_r) / 2^12 + 1/2) +
//!   zp_pre)` ([`round_q12_i8`]).
//! - Activation ([`ActI8`]): a clamp (Identity `[-128, 127]`, ReLU
//!   `[zp_out, 127]`: exact, because quantisation is monotone and maps real 0
//!   to `zp_out`, so clamping the rounded value equals rounding the ReLU) or
//!   a [`Lut256`] from the pre-activation to the output parameters.
//!
//! The multipliers are derived once at prepare ([`EpilogueI8::prepare`],
//! [`AddTerm::new`]) from float scales; the hot path ([`EpilogueI8::apply`])
//! is integer only (TFLite Micro's prepare / eval split).
//!
//! # Why 12 fractional bits (headroom vs precision)
//! An int8 term has `|q - zp| <= 255`. With `F` fractional bits it needs
//! `255 * (s_i / s_pre) * 2^F <= 2^30` so that one int8 term fills at most
//! half of the i32 range and the other half is left to the (saturating)
//! accumulator term or the second input (see *Saturation*). So `F` trades
//! the largest allowed scale ratio `s_i / s_pre <= 2^(30 - F) / 255` against
//! the rounding of each term, `2^-(F+1)` LSB:
//! - `F = 12`: ratios up to ~1028 (an input whose range is 1000x the
//!   output's: far beyond any calibrated residual or FPN add), each term
//!   rounded within `2^-13` LSB, i.e. `2^-12` LSB for two terms, 1/2048 of
//!   the unavoidable final 1/2 LSB.
//! - `F = 20` (TFLite's ADD left shift) would allow ratios of only ~4 in
//!   this output-LSB domain; the precision gained (`2^-21` per term) is
//!   invisible next to the final 1/2 LSB rounding.
//!
//! So every int8 add in fourd uses Q19.12 pre-activation (output) LSBs.
//!
//! # Error bound (in pre-activation LSB, before saturation)
//! With `x_acc = acc * s_acc / s_pre` and `x_r = (r - zp_r) * s_r / s_pre`
//! the exact terms, `|q - (x_acc + x_r + zp_pre)| <=`
//! - no residual: `1/2 + 2^-31 |x_acc|`;
//! - residual: `1/2 + 2 * 2^-13 + 2^-31 (|x_acc| + |x_r|)`.
//!
//! (`1/2`: the final rounding; `2^-13`: each term's rounding to Q.12;
//! `2^-31` relative: the Q0.31 representation of each multiplier,
//! `Requant::from_real` rounds `m` in [0.5, 1) to the nearest `2^-32`.)
//! Saturation to int8 and the clamp activations are 1-Lipschitz and apply to
//! both sides, so the bound holds for the outputs too. A pure add of two
//! int8 tensors ([`add2_i8`]) has the residual bound with `x_acc` replaced by
//! the first input's term.
//!
//! # Saturation (never wrap)
//! `Requant::apply` saturates to i32 and the Q.12 sum uses
//! `i32::saturating_add`. This still gives the correctly saturated int8
//! output: an int8 term is bounded by `2^30 + 1` (prepare check above, plus
//! the multiplier and rounding excess), so
//! - if the accumulator term saturates (exact `|t_acc| >= 2^31 - 1`), the
//!   computed and the exact sum both have the sign of `t_acc` and magnitude
//!   `>= 2^31 - 1 - (2^30 + 1) = 2^30 - 2`, i.e. `>= 2^18 - 1` LSB, far past
//!   the `255` LSB that saturate any zero point: both give -128 resp. 127;
//! - if only the sum saturates, the computed sum keeps the exact sum's sign
//!   and has magnitude `>= 2^31 - 1` (`>= 2^19 - 1` LSB): saturated alike.
//!
//! The same argument covers two int8 terms (`|sum| <= 2^31 + 2`).

use crate::error::{check_len, Error, Result};
use crate::fixedpoint::{requantize_i8, Activation, ChannelScales, Lut256, QuantParams, Requant};
use crate::isa::{self, Isa};

/// Fractional bits of the common add domain: pre-activation (output) LSBs in
/// Q19.12 (see the module docs for the headroom / precision argument).
pub const ADD_FRAC_BITS: u32 = 12;

/// Largest `|t|` an int8 [`AddTerm`] is allowed to reach in Q19.12 before
/// the multiplier's rounding (`255 * ratio * 2^12 <= 2^30`).
const ADD_TERM_LIMIT: f64 = (1u32 << 30) as f64;

/// `InvalidParameter` naming `what` unless a residual is `given` exactly
/// when the layer was `prepared` with residual parameters (every op with a
/// fused residual, int8 and float-in-int8).
pub(crate) fn check_residual_presence(
    what: &'static str,
    prepared: bool,
    given: bool,
) -> Result<()> {
    match (prepared, given) {
        (true, false) => Err(Error::InvalidParameter {
            what,
            reason: "prepared with a residual; none given",
        }),
        (false, true) => Err(Error::InvalidParameter {
            what,
            reason: "given a residual; prepared without residual parameters",
        }),
        _ => Ok(()),
    }
}

/// `OutOfRange` naming `what` unless `zp` is a valid int8 zero point
/// (`[-128, 127]`). Shared by the int8 kernels.
pub fn check_zero_point(what: &'static str, zp: i32) -> Result<()> {
    if (-128..=127).contains(&zp) {
        Ok(())
    } else {
        Err(Error::OutOfRange {
            what,
            index: 0,
            value: zp as i64,
            min: -128,
            max: 127,
        })
    }
}

/// Checks that a per-tensor quantisation parameter set is valid: scale finite
/// and `> 0`, zero point in `[-128, 127]`. `what` names the tensor (shared
/// by every int8 kernel's prepare).
pub fn check_quant_params(what: &'static str, p: QuantParams) -> Result<()> {
    if !(p.scale.is_finite() && p.scale > 0.0) {
        return Err(Error::InvalidParameter {
            what,
            reason: "scale must be finite and > 0",
        });
    }
    check_zero_point(what, p.zero_point)
}

/// The error names of one int8 dot-product layer's config checks
/// ([`I8LayerConfig::prepare`]), built from the op's name by
/// `prepare_i8_layer!`.
#[derive(Clone, Copy, Debug)]
pub(crate) struct I8LayerNames {
    pub weights: &'static str,
    pub weight_scales: &'static str,
    pub bias: &'static str,
    pub requant: &'static str,
    pub input: &'static str,
    pub output: &'static str,
    pub residual: &'static str,
}

/// [`I8LayerConfig::prepare`] of the quantisation `$cfg` (an
/// [`I8LayerConfig`]) of the op `$op`, its errors named `"$op.weights"`,
/// `"$op.input"`, ...
macro_rules! prepare_i8_layer {
    ($op:literal, $cfg:expr, $weights_len:expr, $c_out:expr, $requant:expr) => {
        $cfg.prepare(
            &$crate::kernels::epilogue::I8LayerNames {
                weights: concat!($op, ".weights"),
                weight_scales: concat!($op, ".weight_scales"),
                bias: concat!($op, ".bias"),
                requant: concat!($op, ".requant"),
                input: concat!($op, ".input"),
                output: concat!($op, ".output"),
                residual: concat!($op, ".residual"),
            },
            $weights_len,
            $c_out,
            $requant,
        )
    };
}
pub(crate) use prepare_i8_layer;

/// The float-side description every int8 dot-product layer config
/// (`LinearI8Config`, `Conv2dI8Config`, `SparseConvI8Config`) carries
/// beside its shape: the int8 tensors and their quantisation.
#[derive(Clone, Copy, Debug)]
pub struct I8LayerConfig<'a> {
    /// The weights in the op's layout, symmetric per output channel, in
    /// [-127, 127].
    pub weights: &'a [i8],
    /// Per-output-channel weight scales `s_w[c]` (`c_out`, finite, `> 0`),
    /// zero point 0.
    pub weight_scales: &'a [f32],
    /// Optional int32 bias at scale `s_in * s_w[c]` (`c_out`, unfolded).
    pub bias: Option<&'a [i32]>,
    /// Input activation parameters `(s_in, zp_in)`.
    pub input: QuantParams,
    /// Output parameters (with [`ActI8::Lut`]: the pre-activation params,
    /// i.e. the LUT's input params; with a clamp such as
    /// [`ActI8::relu`]`(zp_out)` the clamp is in this domain).
    pub output: QuantParams,
    /// Parameters of the residual tensor, when the layer adds one.
    pub residual: Option<QuantParams>,
    /// Activation.
    pub act: ActI8<'a>,
}

impl<'a> I8LayerConfig<'a> {
    /// The one prepare-time check of an int8 dot-product layer (linear,
    /// conv2d, sparse conv) whose shape implies `weights_len` weights and
    /// `c_out` output channels, then its output stage
    /// ([`EpilogueI8::prepare`] into `requant`). Checks, in order:
    /// `ShapeMismatch` for the lengths of weights, weight scales, bias and
    /// `requant`; `OutOfRange` for a weight of -128 (symmetric weights keep
    /// `|w| <= 127`, which the accumulator bounds assume);
    /// [`check_quant_params`] of input, output and residual; weight scales
    /// finite and `> 0`. Each error names the `names` entry.
    pub(crate) fn prepare(
        &self,
        names: &I8LayerNames,
        weights_len: usize,
        c_out: usize,
        requant: &'a mut [Requant],
    ) -> Result<EpilogueI8<'a>> {
        let l = self;
        check_len(names.weights, weights_len, l.weights.len())?;
        check_len(names.weight_scales, c_out, l.weight_scales.len())?;
        if let Some(b) = l.bias {
            check_len(names.bias, c_out, b.len())?;
        }
        check_len(names.requant, c_out, requant.len())?;
        if let Some(i) = l.weights.iter().position(|&w| w == i8::MIN) {
            return Err(Error::OutOfRange {
                what: names.weights,
                index: i,
                value: -128,
                min: -127,
                max: 127,
            });
        }
        check_quant_params(names.input, l.input)?;
        check_quant_params(names.output, l.output)?;
        if let Some(r) = l.residual {
            check_quant_params(names.residual, r)?;
        }
        ChannelScales::named(names.weight_scales, l.weight_scales)?;
        EpilogueI8::prepare(
            l.input.scale,
            l.weight_scales,
            l.output,
            l.residual,
            l.act,
            requant,
        )
    }
}

// ---------------------------------------------------------------------------
// Activation
// ---------------------------------------------------------------------------

/// The int8 activation applied to the saturated pre-activation value.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ActI8<'a> {
    /// Clamp to `[min, max]` (pre-activation domain == output domain):
    /// [`ActI8::identity`] is `[-128, 127]`, [`ActI8::relu`] `[zp_out, 127]`.
    Clamp {
        /// Lower bound (ReLU: the output zero point).
        min: i8,
        /// Upper bound.
        max: i8,
    },
    /// A 256-entry table from the pre-activation to the output parameters.
    Lut(&'a Lut256),
}

impl<'a> ActI8<'a> {
    /// No activation: the clamp `[-128, 127]` (a no-op on int8).
    pub const fn identity() -> Self {
        ActI8::Clamp {
            min: i8::MIN,
            max: i8::MAX,
        }
    }

    /// ReLU as the exact clamp `[zp_out, 127]` (`zp_out` the output zero
    /// point, which is also the pre-activation zero point).
    pub const fn relu(zp_out: i8) -> Self {
        ActI8::Clamp {
            min: zp_out,
            max: i8::MAX,
        }
    }

    /// The stage for a standard activation: Identity and ReLU become the
    /// exact clamps in the `out` domain (the caller must then requantise into
    /// `out`, `pre` is not used); every other activation fills `lut` with the
    /// table from `pre` to `out` and refers to it.
    pub fn for_activation(
        act: Activation,
        pre: QuantParams,
        out: QuantParams,
        lut: &'a mut Lut256,
    ) -> Self {
        match act {
            Activation::Identity => Self::identity(),
            Activation::Relu => Self::relu(crate::fixedpoint::sat_i8(out.zero_point)),
            _ => {
                *lut = Lut256::for_activation(act, pre, out);
                ActI8::Lut(lut)
            }
        }
    }

    /// `InvalidParameter` (`"epilogue.act"`) for a clamp with `min > max`.
    pub fn check(&self) -> Result<()> {
        match self {
            ActI8::Clamp { min, max } if min > max => Err(Error::InvalidParameter {
                what: "epilogue.act",
                reason: "clamp min must not exceed max",
            }),
            _ => Ok(()),
        }
    }

    /// Applies the stage to one value.
    #[inline(always)]
    pub fn apply(&self, q: i8) -> i8 {
        match self {
            ActI8::Clamp { min, max } => q.max(*min).min(*max),
            ActI8::Lut(l) => l.get(q),
        }
    }
}

// ---------------------------------------------------------------------------
// Fixed-point add of int8 terms
// ---------------------------------------------------------------------------

/// One int8 input of an add, rescaled into the common domain: target LSBs
/// in Q19.12 ([`ADD_FRAC_BITS`]), `t = Requant(s_i / s_target * 2^12)(q -
/// zp_i)`, `|t| <= 2^30 + 1`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct AddTerm {
    rq: Requant,
    zp: i32,
}

impl AddTerm {
    /// Derives the multiplier `s_in / target_scale * 2^12` from float scales.
    ///
    /// Errors: `InvalidParameter` (`"add.scale_ratio"`) when
    /// `255 * s_in / target_scale * 2^12 > 2^30` (ratio above ~1028: the
    /// headroom argument of the module docs would fail); the scale and zero
    /// point errors of `QuantParams::new`.
    pub fn new(input: QuantParams, target_scale: f32) -> Result<Self> {
        let input = QuantParams::new(input.scale, input.zero_point)?;
        QuantParams::new(target_scale, 0)?;
        let r = input.scale as f64 / target_scale as f64 * (1u32 << ADD_FRAC_BITS) as f64;
        check_term_multiplier(r)?;
        Ok(AddTerm {
            rq: Requant::from_real(r)?,
            zp: input.zero_point,
        })
    }

    /// A precomputed term (model blob): the same checks as [`AddTerm::new`]
    /// on the represented multiplier and the zero point.
    pub fn from_parts(rq: Requant, zero_point: i32) -> Result<Self> {
        check_zero_point("add.zero_point", zero_point)?;
        // Allow the Q0.31 rounding of a multiplier that passed `new`.
        check_term_multiplier(rq.to_real() / (1.0 + 1.0 / 2_147_483_648.0))?;
        Ok(AddTerm { rq, zp: zero_point })
    }

    /// The multiplier `s_in / s_target * 2^12`.
    pub fn requant(&self) -> Requant {
        self.rq
    }

    /// The input zero point.
    pub fn zero_point(&self) -> i32 {
        self.zp
    }

    /// `q - zp` (in [-255, 255]) in Q19.12 target LSBs; `|result| <= 2^30 + 1`.
    #[inline(always)]
    pub fn apply(&self, q: i8) -> i32 {
        self.rq.apply(q as i32 - self.zp)
    }
}

/// `InvalidParameter` (`"add.scale_ratio"`) when the term multiplier `r`
/// (`s_in / s_target * 2^12`) lets `255 * r` exceed 2^30.
fn check_term_multiplier(r: f64) -> Result<()> {
    if r * 255.0 > ADD_TERM_LIMIT {
        Err(Error::InvalidParameter {
            what: "add.scale_ratio",
            reason: "input scale / output scale must be <= 2^30 / (255 * 2^12) (~1028)",
        })
    } else {
        Ok(())
    }
}

/// Rounds a Q19.12 sum once to an integer (half towards +infinity, the
/// requant rule), adds the zero point and saturates to int8.
///
/// `((sum >> 11) + 1) >> 1 == floor(sum / 2^12 + 1/2)` (nested floors of
/// divisions by powers of two), and `|sum >> 11| <= 2^20`, so nothing
/// overflows for any i32 `sum`.
#[inline(always)]
pub fn round_q12_i8(sum: i32, zero_point: i32) -> i8 {
    let q = ((sum >> (ADD_FRAC_BITS - 1)) + 1) >> 1; // |q| <= 2^19
    crate::fixedpoint::sat_i8(q.saturating_add(zero_point))
}

/// `sat_i8(round((t1 + t2) / 2^12) + zp)`: the int8 add of two Q19.12
/// terms, one rounding. The sum saturates (see the module docs for why the
/// int8 result is still the correctly saturated one).
#[inline(always)]
pub fn add2_i8(t1: i32, t2: i32, zero_point: i32) -> i8 {
    round_q12_i8(t1.saturating_add(t2), zero_point)
}

// ---------------------------------------------------------------------------
// The output stage
// ---------------------------------------------------------------------------

/// The int8 output stage of an accumulating kernel: per-channel
/// requantisation, optional residual, activation (see the module docs).
///
/// Invariant: `requant` is `s_acc / s_pre` without a residual and
/// `s_acc / s_pre * 2^12` with one ([`EpilogueI8::prepare`] derives it so;
/// a model blob must store it so).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct EpilogueI8<'a> {
    requant: &'a [Requant],
    zero_point: i32,
    residual: Option<AddTerm>,
    act: ActI8<'a>,
}

impl<'a> EpilogueI8<'a> {
    /// Validates precomputed parameters: `zero_point` (the pre-activation
    /// one) in int8 range (`OutOfRange` `"epilogue.zero_point"`), the
    /// activation ([`ActI8::check`]).
    pub fn new(
        requant: &'a [Requant],
        zero_point: i32,
        residual: Option<AddTerm>,
        act: ActI8<'a>,
    ) -> Result<Self> {
        check_zero_point("epilogue.zero_point", zero_point)?;
        act.check()?;
        Ok(EpilogueI8 {
            requant,
            zero_point,
            residual,
            act,
        })
    }

    /// Derives the stage from float scales into `requant_out` (one entry per
    /// weight scale): `rq[c] = input_scale * weight_scales[c] / pre.scale`,
    /// times `2^12` when `residual` is given (whose [`AddTerm`] targets
    /// `pre.scale`). `pre` is the domain the sum is requantised into: the
    /// output parameters for clamp activations, the LUT's input parameters
    /// otherwise.
    ///
    /// Errors: `ShapeMismatch` (`"epilogue.requant"`) when the lengths
    /// differ; scale / zero point errors of `QuantParams::new` and
    /// `ChannelScales::new`; [`AddTerm::new`]'s; `Requant::from_real`'s
    /// (a multiplier at or above 2^30); [`EpilogueI8::new`]'s.
    pub fn prepare(
        input_scale: f32,
        weight_scales: &[f32],
        pre: QuantParams,
        residual: Option<QuantParams>,
        act: ActI8<'a>,
        requant_out: &'a mut [Requant],
    ) -> Result<Self> {
        check_len("epilogue.requant", weight_scales.len(), requant_out.len())?;
        let s_in = QuantParams::new(input_scale, 0)?.scale as f64;
        let pre = QuantParams::new(pre.scale, pre.zero_point)?;
        let scales = ChannelScales::new(weight_scales)?;
        let residual = match residual {
            Some(r) => Some(AddTerm::new(r, pre.scale)?),
            None => None,
        };
        // Exact power-of-two factor: the Q.12 domain of the residual sum.
        let frac = if residual.is_some() {
            (1u32 << ADD_FRAC_BITS) as f64
        } else {
            1.0
        };
        for (rq, &sw) in requant_out.iter_mut().zip(scales.scales) {
            *rq = Requant::from_real(s_in * sw as f64 / pre.scale as f64 * frac)?;
        }
        Self::new(requant_out, pre.zero_point, residual, act)
    }

    /// The same stage with another activation (validated).
    pub fn with_act(self, act: ActI8<'a>) -> Result<Self> {
        Self::new(self.requant, self.zero_point, self.residual, act)
    }

    /// Number of output channels (`requant.len()`).
    pub fn channels(&self) -> usize {
        self.requant.len()
    }
    /// The per-channel multipliers.
    pub fn requant(&self) -> &'a [Requant] {
        self.requant
    }
    /// The pre-activation zero point.
    pub fn zero_point(&self) -> i32 {
        self.zero_point
    }
    /// The residual's rescaling, when the stage adds one.
    pub fn residual(&self) -> Option<AddTerm> {
        self.residual
    }
    /// Whether the stage adds a residual (then every call must pass one).
    pub fn has_residual(&self) -> bool {
        self.residual.is_some()
    }
    /// The activation.
    pub fn act(&self) -> ActI8<'a> {
        self.act
    }

    /// `InvalidParameter` naming `what` unless a residual is `given` exactly
    /// when the stage was prepared with one.
    pub fn check_residual(&self, what: &'static str, given: bool) -> Result<()> {
        check_residual_presence(what, self.has_residual(), given)
    }

    /// The output of channel `c` from its i32 accumulator (at
    /// `s_in * s_w[c]`) and residual value. Integer only. A channel outside
    /// `requant` uses the multiplier 0 (callers check shapes, so this only
    /// keeps indexing panic-free); a residual missing although prepared
    /// counts as real 0, one given although not prepared is ignored (kernels
    /// reject both with [`EpilogueI8::check_residual`]).
    #[inline(always)]
    pub fn apply(&self, c: usize, acc: i32, residual: Option<i8>) -> i8 {
        let rq = self.requant.get(c).copied().unwrap_or(Requant::ZERO);
        let q = match self.residual {
            Some(term) => {
                // t_acc: Q19.12 pre-activation LSBs, saturated to i32;
                // t_r: Q19.12, |t_r| <= 2^30 + 1. One rounding of the sum.
                let t_acc = rq.apply(acc);
                let t_r = residual.map_or(0, |r| term.apply(r));
                add2_i8(t_acc, t_r, self.zero_point)
            }
            // One direct requantisation (single rounding).
            None => requantize_i8(acc, rq, self.zero_point),
        };
        self.act.apply(q)
    }

    /// [`EpilogueI8::apply`] of channels `c0, c0 + 1, ...` with `bias[c]`
    /// added first (saturating; an empty `bias` is none), for `acc` and
    /// the matching `residual` run, into `out`: the same results, with the
    /// choices (residual, activation) and the bounds checks made once per
    /// run instead of once per output, so the loop is branch-free. On an
    /// `isa` with a vector output stage ([`isa::requant_clamp_i8`]) the
    /// no-residual clamp case runs there, with the same results.
    #[inline]
    pub fn apply_run(
        &self,
        isa: Isa,
        c0: usize,
        acc: &[i32],
        bias: &[i32],
        residual: Option<&[i8]>,
        out: &mut [i8],
    ) {
        let n = acc.len().min(out.len());
        let (acc, out) = (&acc[..n], &mut out[..n]);
        let rq = self.requant.get(c0..c0 + n);
        let b = bias.get(c0..c0 + n).or(bias.is_empty().then_some(&[][..]));
        let r = residual.map(|r| r.get(..n));
        let (Some(rq), Some(b), None | Some(Some(_))) = (rq, b, r) else {
            // Out-of-range channels or a short run: the per-output path.
            for (j, (y, &a)) in out.iter_mut().zip(acc).enumerate() {
                let bj = bias.get(c0 + j).copied().unwrap_or(0);
                *y = self.apply(
                    c0 + j,
                    a.saturating_add(bj),
                    residual.and_then(|r| r.get(j).copied()),
                );
            }
            return;
        };
        let r = r.flatten();
        let zp = self.zero_point;
        let bias_at = |j: usize| b.get(j).copied().unwrap_or(0);
        match (self.residual, self.act) {
            (None, ActI8::Clamp { min, max }) => {
                if !isa::requant_clamp_i8(isa, acc, b, rq, zp, min, max, out) {
                    run(out, |j| {
                        let a = acc[j].saturating_add(bias_at(j));
                        requantize_i8(a, rq[j], zp).max(min).min(max)
                    })
                }
            }
            (None, ActI8::Lut(l)) => run(out, |j| {
                let a = acc[j].saturating_add(bias_at(j));
                l.get(requantize_i8(a, rq[j], zp))
            }),
            (Some(term), act) => {
                let t_r = |j: usize| r.and_then(|r| r.get(j)).map_or(0, |&v| term.apply(v));
                let pre = |j: usize| {
                    let a = acc[j].saturating_add(bias_at(j));
                    add2_i8(rq[j].apply(a), t_r(j), zp)
                };
                match act {
                    ActI8::Clamp { min, max } => run(out, |j| pre(j).max(min).min(max)),
                    ActI8::Lut(l) => run(out, |j| l.get(pre(j))),
                }
            }
        }
    }
}

/// `out[j] = f(j)` for every `j` (one loop per specialisation of `f`).
#[inline(always)]
fn run(out: &mut [i8], f: impl Fn(usize) -> i8) {
    for (j, y) in out.iter_mut().enumerate() {
        *y = f(j);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn qp(scale: f32, zp: i32) -> QuantParams {
        QuantParams::new(scale, zp).unwrap()
    }

    /// `apply_run` is `apply` with the bias added saturating, output by
    /// output, over every branch: residual prepared or not and given or
    /// not, clamp and LUT activations, an empty / full bias, channels out
    /// of range (the per-output fallback), accumulators at the i32 ends.
    #[test]
    fn apply_run_matches_apply() {
        let mut state = 0x9e37_79b9_7f4a_7c15u64;
        let mut next = move || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            state
        };
        let rq: [Requant; 40] =
            core::array::from_fn(|i| Requant::from_real(1e-4 * (i as f64 + 1.0)).unwrap());
        let lut = Lut256::for_activation(Activation::Gelu, qp(0.1, 3), qp(0.05, -7));
        let term = AddTerm::new(qp(0.02, 9), 0.1).unwrap();
        let bias: [i32; 40] = core::array::from_fn(|_| next() as i32 >> 8);
        for round in 0..64 {
            let acc: [i32; 24] = core::array::from_fn(|j| match (round + j) % 7 {
                0 => i32::MAX,
                1 => i32::MIN,
                _ => next() as i32 >> (next() % 24),
            });
            let res: [i8; 24] = core::array::from_fn(|_| next() as i8);
            let act = match round % 3 {
                0 => ActI8::identity(),
                1 => ActI8::relu(-5),
                _ => ActI8::Lut(&lut),
            };
            let residual = (round % 2 == 1).then_some(term);
            let e = EpilogueI8::new(&rq, (round as i32 % 11) - 5, residual, act).unwrap();
            let b: &[i32] = if round % 4 < 2 { &bias } else { &[] };
            let r = (round % 8 < 5).then_some(&res[..]);
            // c0 = 30 runs past the 40 channels: the fallback path.
            for c0 in [0usize, 5, 16, 30] {
                let mut got = [0i8; 24];
                e.apply_run(Isa::SCALAR, c0, &acc, b, r, &mut got);
                for j in 0..24 {
                    let bj = b.get(c0 + j).copied().unwrap_or(0);
                    let want = e.apply(c0 + j, acc[j].saturating_add(bj), r.map(|r| r[j]));
                    assert_eq!(got[j], want, "round {round} c0 {c0} j {j}");
                }
            }
        }
    }

    #[test]
    fn rounds_half_up_and_saturates() {
        let one = 1 << ADD_FRAC_BITS;
        assert_eq!(round_q12_i8(one / 2, 0), 1);
        assert_eq!(round_q12_i8(-one / 2, 0), 0);
        assert_eq!(round_q12_i8(one / 2 - 1, 0), 0);
        assert_eq!(round_q12_i8(-one / 2 - 1, 0), -1);
        assert_eq!(add2_i8(3 * one, -one, 5), 7);
        assert_eq!(add2_i8(i32::MAX, i32::MAX, 0), 127);
        assert_eq!(add2_i8(i32::MIN, i32::MIN, 0), -128);
        assert_eq!(round_q12_i8(i32::MAX, -128), 127);
        assert_eq!(round_q12_i8(i32::MIN, 127), -128);
        for s in [-5 * one - 1, -one / 2, -1, 0, 1, one / 2 + 7, 77 * one] {
            let want = ((s as f64) / one as f64 + 0.5).floor() as i32;
            assert_eq!(round_q12_i8(s, 0) as i32, want.clamp(-128, 127));
        }
    }

    #[test]
    fn same_scale_add_is_exact() {
        let p = qp(0.05, 3);
        let t = AddTerm::new(p, 0.05).unwrap();
        for a in [-128i8, -1, 0, 3, 60, 127] {
            for b in [-128i8, 0, 3, 50, 127] {
                let want = (a as i32 - 3) + (b as i32 - 3) - 7;
                assert_eq!(
                    add2_i8(t.apply(a), t.apply(b), -7),
                    want.clamp(-128, 127) as i8
                );
            }
        }
    }

    #[test]
    fn scale_ratio_limit() {
        assert!(AddTerm::new(qp(1000.0, 0), 1.0).is_ok());
        assert!(matches!(
            AddTerm::new(qp(1030.0, 0), 1.0),
            Err(Error::InvalidParameter {
                what: "add.scale_ratio",
                ..
            })
        ));
        let t = AddTerm::new(qp(1028.0, -128), 1.0).unwrap();
        assert!(t.apply(127) <= (1 << 30) + 1);
        assert_eq!(AddTerm::from_parts(t.requant(), t.zero_point()), Ok(t));
        let big = Requant::from_real(1e7).unwrap();
        assert!(AddTerm::from_parts(big, 0).is_err());
        assert!(AddTerm::from_parts(t.requant(), 128).is_err());
    }

    #[test]
    fn saturated_accumulator_term_gives_saturated_output() {
        // acc * 2^12 saturates i32; the residual pulls the other way at full
        // strength: the result must still be the saturated int8.
        let mut rq = [Requant::ZERO; 1];
        let e = EpilogueI8::prepare(
            1.0,
            &[1.0],
            qp(1.0, 0),
            Some(qp(1000.0, 0)),
            ActI8::identity(),
            &mut rq,
        )
        .unwrap();
        assert_eq!(e.apply(0, i32::MAX, Some(-128)), 127);
        assert_eq!(e.apply(0, i32::MIN, Some(127)), -128);
        assert_eq!(e.apply(0, 5, Some(0)), 5);
        // Without a residual: exactly requantize_i8.
        let mut rq2 = [Requant::ZERO; 1];
        let d =
            EpilogueI8::prepare(0.5, &[0.25], qp(0.1, 3), None, ActI8::relu(3), &mut rq2).unwrap();
        for acc in [-1000, -3, -1, 0, 1, 7, 100, 1 << 20] {
            assert_eq!(
                d.apply(0, acc, None),
                requantize_i8(acc, d.requant()[0], 3).max(3)
            );
        }
    }

    #[test]
    fn bad_parameters() {
        let act = ActI8::Clamp { min: 5, max: 4 };
        assert!(matches!(
            EpilogueI8::new(&[], 0, None, act),
            Err(Error::InvalidParameter {
                what: "epilogue.act",
                ..
            })
        ));
        assert!(matches!(
            EpilogueI8::new(&[], 128, None, ActI8::identity()),
            Err(Error::OutOfRange {
                what: "epilogue.zero_point",
                ..
            })
        ));
        let mut rq = [Requant::ZERO; 2];
        assert!(matches!(
            EpilogueI8::prepare(1.0, &[1.0], qp(1.0, 0), None, ActI8::identity(), &mut rq),
            Err(Error::ShapeMismatch {
                what: "epilogue.requant",
                ..
            })
        ));
    }
}
