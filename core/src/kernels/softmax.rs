//! Row softmax, f32 and int8 (integer exp, integer reciprocal).
//!
//! # f32
//! `y = exp(x - max) / sum(exp(x - max))` per row with [`fmath::exp`] (f32
//! exponentials), the sum accumulated in f64 in index order, each value
//! divided by the sum in f64 and rounded once to f32.
//! **NaN**: a row containing NaN yields NaN in every element of that row
//! (the NaN's exponential poisons the sum). A row containing `+inf` also
//! yields all NaN (`inf - inf`); `-inf` entries get probability 0 unless the
//! whole row is `-inf` (then NaN, as `-inf - -inf`). Other rows are unaffected.
//!
//! # int8 (gemmlowp / TFLite style, own code)
//! Softmax is shift invariant, so only `diff = x - max(row) <= 0` matters and
//! the input zero point cancels. Logits are either int8 with [`QuantParams`]
//! (`diff` in [-255, 0]) or int32 with a real scale (the attention path,
//! `diff` in [-(2^32 - 1), 0], held in i64). Per element:
//! 1. `diff` -> **Q5.26** (i32, range [-32, 32)) with the prepared
//!    [`Requant`] `r = scale * 2^26`, using Requant's rounding rule (one
//!    rounding, half up) on the i64 `diff`, saturating at `i32::MIN` = -32.0.
//!    The clamp at -32 costs at most `e^-32 < 1.3e-14` per element, below the
//!    Q0.31 resolution: [`exp_q31`] already returns exactly 0 for inputs
//!    below `-32.5 ln2 = -22.53`.
//! 2. [`exp_q31`]: Q5.26 -> **Q0.31** in [0, 2^31 - 1], integer arithmetic
//!    only, max error 3 LSB of Q0.31 (derived at [`exp_q31`], tested against
//!    f64 `exp` over the whole domain).
//! 3. The row sum in u64 (`len * (2^31 - 1) < 2^63` for `len < 2^32`).
//! 4. [`reciprocal`] of the sum: Newton-Raphson in Q2.30, no division,
//!    relative error below 2^-27.
//! 5. Output `P = round_half_up(256 * e / sum)` saturated to 255, stored as
//!    int8 `P - 128`: probabilities at scale 1/256, zero point -128
//!    ([`SOFTMAX_OUTPUT`], TFLite's convention). So `|P/256 - p| <= 0.5/256`
//!    plus the tiny exp/reciprocal terms, except that `p > 255.5/256`
//!    saturates to 255/256 (error up to 1/256 there).
//!
//! The int8 row functions are public so attention can run the same integer
//! softmax on its int32 logits ([`softmax_row_i32`]).

use crate::error::{check_len, Error, Result};
use crate::exec::{for_each_row_part, Executor};
use crate::fixedpoint::{sat_i32, QuantParams, Requant};
use crate::fmath;

/// Output parameters of every int8 softmax: scale 1/256, zero point -128,
/// so int8 `q` means probability `(q + 128) / 256`.
pub const SOFTMAX_OUTPUT: QuantParams = QuantParams {
    scale: 1.0 / 256.0,
    zero_point: -128,
};

/// Largest input scale (exclusive): `scale * 2^26` must stay below
/// `2^30`, Requant's largest multiplier. A logit step of 16 or more makes
/// softmax a hard argmax anyway (`e^-16 < 2^-23`).
pub const SOFTMAX_MAX_INPUT_SCALE: f64 = 16.0;

/// Longest row (exclusive) the u64 exp sum can hold without overflow:
/// `len * (2^31 - 1) < 2^63`.
pub const SOFTMAX_MAX_ROW: u64 = 1 << 32;

/// One-time parameters of the int8 softmax: the multiplier that maps a logit
/// difference (input units) into Q5.26.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct SoftmaxParams {
    /// `r = input_scale * 2^26` as Q0.31 mantissa and shift.
    pub diff_to_q5_26: Requant,
}

impl SoftmaxParams {
    /// Parameters for int8 logits (the zero point cancels in `x - max`).
    pub fn for_i8(input: QuantParams) -> Result<Self> {
        let checked = QuantParams::new(input.scale, input.zero_point)?;
        Self::for_i32(checked.scale as f64)
    }

    /// Parameters for int32 logits of real value `scale * x` (the attention
    /// path). `scale` must be finite, > 0 and < [`SOFTMAX_MAX_INPUT_SCALE`].
    pub fn for_i32(scale: f64) -> Result<Self> {
        if !(scale.is_finite() && scale > 0.0) {
            return Err(Error::InvalidParameter {
                what: "softmax.input_scale",
                reason: "must be finite and > 0",
            });
        }
        if scale >= SOFTMAX_MAX_INPUT_SCALE {
            return Err(Error::InvalidParameter {
                what: "softmax.input_scale",
                reason: "must be < 16 (scale * 2^26 must fit a Requant multiplier)",
            });
        }
        Ok(SoftmaxParams {
            diff_to_q5_26: Requant::from_real(scale * (1u64 << 26) as f64)?,
        })
    }
}

// ---------------------------------------------------------------------------
// Integer exp
// ---------------------------------------------------------------------------

/// `round(2^30 / ln 2)`: 1/ln2 in Q1.30.
const INV_LN2_Q30: i64 = 1_549_082_005;
/// `round(ln 2 * 2^57)`: ln2 in Q.57 (error < 2^-58).
const LN2_Q57: i64 = 99_893_036_290_645_747;
/// `round(2^31 / j!)` for j = 8, 7, ..., 2 (Q0.31 Taylor coefficients).
const EXP_COEF_Q31: [i64; 7] = [
    53_261,        // 1/8!
    426_088,       // 1/7!
    2_982_616,     // 1/6!
    17_895_697,    // 1/5!
    89_478_485,    // 1/4!
    357_913_941,   // 1/3!
    1_073_741_824, // 1/2!
];

/// Q0.31 x Q0.31 -> Q0.31, one rounding half up. Operands are |.| <= 2^31,
/// so the i64 product is below 2^62.
#[inline(always)]
fn mul_q31(a: i64, b: i64) -> i64 {
    (a * b + (1 << 30)) >> 31
}

/// `e^x` for `x <= 0` in **Q5.26** (so x in [-32, 0]), result in **Q0.31**
/// in [0, 2^31 - 1]. Positive inputs are treated as 0. Integer arithmetic
/// only (i64 products of i32-sized operands), no tables.
///
/// Method:
/// - range reduction by ln2: `n = round(-x / ln2)` (x Q5.26 times 1/ln2
///   Q1.30 -> Q.56, `< 2^31 * 2^30.53 < 2^62`), n in [0, 46];
///   `r = x + n ln2` computed in Q.57 (`|x << 31| <= 2^62`,
///   `n * LN2_Q57 < 47 * 2^57 < 2^63`), then rounded to Q0.31; |r| <= 0.3466;
/// - `exp(r) - 1 = r + r^2 q(r)`, `q = sum_{j=2..8} r^(j-2)/j!` by Horner in
///   Q0.31 (every intermediate in [-1, 1));
/// - `e^x = (1 + (exp(r) - 1)) * 2^-n`: Q1.31 value in an i64, shifted right
///   by `n` with rounding half up; for n = 0 saturated to `2^31 - 1`.
///   For n >= 33 (x < -22.53) the result is exactly 0 (`e^x < 2^-32.5`).
///
/// Error bound (LSB = 2^-31), before the final shift: Horner rounding
/// <= 0.86 (0.5 per product and coefficient, damped by |r| <= 0.35 per
/// level), rounding of `r` to Q0.31 <= 0.5 * e^0.35 = 0.71, Taylor
/// truncation `0.3466^9/9! * e^0.35 <= 0.61`: <= 2.2 in total. For n = 0
/// that is the error (plus 1 for the saturation at x = 0, where the other
/// terms vanish); for n >= 1 it halves and the shift adds 0.5. So
/// `|exp_q31(x) - 2^31 e^(x/2^26)| <= 3` LSB for every i32 `x`
/// (tests/softmax.rs checks this against f64 over the whole domain).
pub fn exp_q31(x: i32) -> i32 {
    let x = x.min(0) as i64;
    // n = round(-x / ln2): Q5.26 * Q1.30 = Q.56.
    let n = (-x * INV_LN2_Q30 + (1 << 55)) >> 56;
    // r = x + n ln2 in Q.57, then Q0.31 (round half up).
    let r57 = (x << 31) + n * LN2_Q57;
    let r = (r57 + (1 << 25)) >> 26;
    // Horner: q = 1/2! + r/3! + ... + r^6/8!, Q0.31.
    let mut q = EXP_COEF_Q31[0];
    for &c in &EXP_COEF_Q31[1..] {
        q = c + mul_q31(r, q);
    }
    // exp(r) - 1 = r + r * (r * q), Q0.31 in [-0.3, 0.42].
    let em1 = r + mul_q31(r, mul_q31(r, q));
    // 1 + (exp(r) - 1) in Q1.31 (an i64 in (0.7, 1.42) * 2^31).
    let one_plus = (1i64 << 31) + em1;
    let y = if n == 0 {
        one_plus
    } else {
        // n in [1, 46]: one_plus + 2^(n-1) < 2^32 + 2^45, no overflow.
        (one_plus + (1i64 << (n - 1))) >> n
    };
    y.clamp(0, i32::MAX as i64) as i32
}

// ---------------------------------------------------------------------------
// Integer reciprocal
// ---------------------------------------------------------------------------

/// `1/s ~= mantissa * 2^-shift`, from [`reciprocal`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Reciprocal {
    /// `1/m` in Q2.30 for the normalised `m = s / 2^b` in [0.5, 1): in
    /// [2^30, 2^31] (1.0 to 2.0).
    pub mantissa: u32,
    /// `b + 30`, with `b` the bit length of `s`.
    pub shift: u32,
}

/// `round(48/17 * 2^30)` and `round(32/17 * 2^30)`: the minimax linear start
/// `y0 = 48/17 - 32/17 m` for `1/m` on [0.5, 1] (error <= 1/17), Q2.30.
const RECIP_C48_17: i64 = 3_031_741_621;
const RECIP_C32_17: i64 = 2_021_161_080;

/// Integer reciprocal of `s >= 1` without division (Newton-Raphson).
///
/// `s` is normalised to `m = s / 2^b` in [0.5, 1) as a Q0.32 `u32` (the bits
/// below the top 32 are dropped when `b > 32`: relative error < 2^-31). Then
/// `y ~= 1/m` in Q2.30: `y0 = 48/17 - 32/17 m` (`|1 - m y0| <= 1/17`), and
/// three steps `y <- y (2 - m y)`, each squaring the relative error
/// (1/17 -> 3.5e-3 -> 1.2e-5 -> 1.5e-10) and adding at most ~2^-30 of
/// fixed-point rounding (`m * y` Q0.32 x Q2.30 -> Q2.30 rounded, `< 2^63`;
/// `y * (2 - m y)` Q2.30 x Q2.30 -> Q2.30 rounded, `< 2^62`). Total relative
/// error of `mantissa * 2^-shift` against `1/s`: below 2^-27 (tested).
/// `s == 0` returns mantissa 0 (no reciprocal; softmax sums are never 0).
pub fn reciprocal(s: u64) -> Reciprocal {
    if s == 0 {
        return Reciprocal {
            mantissa: 0,
            shift: 0,
        };
    }
    let b = 64 - s.leading_zeros(); // bit length, 1..=64
                                    // Q0.32 mantissa in [2^31, 2^32).
    let m = (if b > 32 { s >> (b - 32) } else { s << (32 - b) }) as i64;
    // y0 = 48/17 - 32/17 * m: (Q2.30 * Q0.32) >> 32 -> Q2.30; < 2^31 * 2^32.
    let mut y = RECIP_C48_17 - ((RECIP_C32_17 * m + (1 << 31)) >> 32);
    for _ in 0..3 {
        // m * y: Q0.32 * Q2.30 -> Q2.30; m < 2^32, y <= 2^31 + 2: < 2^63.
        let my = (m * y + (1 << 31)) >> 32;
        // 2 - m y in Q2.30 (2.0 = 2^31): m y is in [16/17, 18/17] at the
        // start and within 2^-29 of 1 after, so this is in (0, 2^31).
        let two_minus = ((1i64 << 31) - my).max(0);
        // y * (2 - m y): Q2.30 * Q2.30 -> Q2.30; < 2^31.1 * 2^31 < 2^63.
        y = (y * two_minus + (1 << 29)) >> 30;
    }
    Reciprocal {
        mantissa: y.clamp(0, u32::MAX as i64) as u32,
        shift: b + 30,
    }
}

// ---------------------------------------------------------------------------
// Row functions
// ---------------------------------------------------------------------------

/// `diff` (input units, <= 0, |diff| < 2^32) -> Q5.26 with Requant's rounding
/// rule (`floor(diff * M / 2^n + 1/2)`, n = 31 - shift) widened to an i64
/// input, saturating to i32 (so anything below -32.0 becomes -32.0). For
/// |diff| < 2^31 this equals `Requant::apply` bit for bit.
#[inline(always)]
fn diff_to_q5_26(diff: i64, rq: Requant) -> i32 {
    // |diff| < 2^32, M < 2^31: |prod| < 2^63.
    let prod = diff * rq.multiplier as i64;
    let n = (31 - rq.shift).clamp(1, 62) as u32;
    // prod <= 0, so adding 2^(n-1) <= 2^61 cannot overflow.
    sat_i32((prod + (1i64 << (n - 1))) >> n)
}

/// Q0.31 exponential `e` and the reciprocal of the row sum -> int8
/// probability: `P = round_half_up(256 e / sum)`, saturated to 255, minus 128.
#[inline(always)]
fn prob_i8(e: i32, rc: Reciprocal) -> i8 {
    // 256 e / sum = e * mantissa * 2^(8 - shift); e < 2^31, mantissa
    // <= 2^31 + 2: product < 2^62 + 2^32.
    let prod = e.max(0) as u64 * rc.mantissa as u64;
    let sh = rc.shift.saturating_sub(8);
    let p = if sh == 0 {
        prod
    } else if sh < 64 {
        // prod + 2^(sh-1) < 2^62 + 2^32 + 2^62 < 2^64.
        (prod + (1u64 << (sh - 1))) >> sh
    } else {
        // prod < 2^63 <= 2^(sh-1): rounds to 0.
        0
    };
    (p.min(255) as i32 - 128) as i8
}

fn row_i8(params: &SoftmaxParams, x: &[i8], out: &mut [i8]) {
    let Some(&max) = x.iter().max() else {
        return;
    };
    let rq = params.diff_to_q5_26;
    let exp_of = |v: i8| exp_q31(diff_to_q5_26(v as i64 - max as i64, rq));
    // u64 sum of Q0.31 values: len < 2^32 (checked), each < 2^31.
    let mut sum = 0u64;
    for &v in x {
        sum += exp_of(v) as u64;
    }
    let rc = reciprocal(sum);
    // Second pass recomputes the (deterministic) exp: no scratch needed.
    for (o, &v) in out.iter_mut().zip(x) {
        *o = prob_i8(exp_of(v), rc);
    }
}

/// Replaces a row of int32 logits by their Q0.31 exponentials
/// `exp_q31(Q5.26(x - max))` (the softmax numerators, bit-identical to those
/// of [`softmax_row_i32`]) and returns their u64 sum (`len < 2^32`, each
/// `< 2^31`). Used by attention's deferred normalisation. Empty row: 0.
pub(crate) fn exp_row_i32(params: &SoftmaxParams, logits: &mut [i32]) -> u64 {
    let Some(&max) = logits.iter().max() else {
        return 0;
    };
    let rq = params.diff_to_q5_26;
    let mut sum = 0u64;
    for l in logits.iter_mut() {
        // diff in [-(2^32 - 1), 0] as i64.
        let e = exp_q31(diff_to_q5_26(*l as i64 - max as i64, rq));
        *l = e;
        sum += e as u64;
    }
    sum
}

/// The int32-logit row softmax without length checks (zips `logits` with
/// `out`): used by attention, whose scratch rows match by construction.
pub(crate) fn row_i32(params: &SoftmaxParams, logits: &mut [i32], out: &mut [i8]) {
    if logits.is_empty() {
        return;
    }
    let sum = exp_row_i32(params, logits);
    let rc = reciprocal(sum);
    for (o, &e) in out.iter_mut().zip(logits.iter()) {
        *o = prob_i8(e, rc);
    }
}

fn check_row_len(what: &'static str, len: usize) -> Result<()> {
    if len as u64 >= SOFTMAX_MAX_ROW {
        return Err(Error::CapacityExceeded {
            what,
            capacity: (SOFTMAX_MAX_ROW - 1) as usize,
            requested: len,
        });
    }
    Ok(())
}

/// Softmax of one row of int8 logits into int8 probabilities
/// ([`SOFTMAX_OUTPUT`]). `out.len()` must equal `x.len()`; an empty row is Ok.
pub fn softmax_row_i8(params: &SoftmaxParams, x: &[i8], out: &mut [i8]) -> Result<()> {
    check_len("softmax.out", x.len(), out.len())?;
    check_row_len("softmax.cols", x.len())?;
    row_i8(params, x, out);
    Ok(())
}

/// Softmax of one row of int32 logits (real value `scale * x`, `params` from
/// [`SoftmaxParams::for_i32`]) into int8 probabilities ([`SOFTMAX_OUTPUT`]).
/// `logits` is used as scratch: on return it holds the Q0.31 exponentials
/// `exp_q31(x - max)`. Bit-identical to [`softmax_row_i8`] on int8 logits
/// widened to i32 with the same scale.
pub fn softmax_row_i32(params: &SoftmaxParams, logits: &mut [i32], out: &mut [i8]) -> Result<()> {
    check_len("softmax.out", logits.len(), out.len())?;
    check_row_len("softmax.cols", logits.len())?;
    row_i32(params, logits, out);
    Ok(())
}

/// Checks `x` and `out` against `rows x cols` (`ShapeMismatch` naming
/// `names[0]` / `names[1]`, after `names[0]` for the product); returns
/// `rows * cols`. Shared by the row-wise ops (softmax, LayerNorm).
pub(crate) fn check_rows(
    names: [&'static str; 2],
    rows: usize,
    cols: usize,
    x_len: usize,
    out_len: usize,
) -> Result<usize> {
    let n = crate::error::checked_mul(names[0], rows, cols)?;
    check_len(names[0], n, x_len)?;
    check_len(names[1], n, out_len)?;
    Ok(n)
}

/// `f(x_row, out_row)` for every row of the `rows x cols` tensors `x` and
/// `out` (lengths checked by [`check_rows`]), rows split into parts through
/// `exec`, no scratch. Each output row depends on its input row alone, so
/// any part count gives the same bits.
pub(crate) fn map_rows<E, T, U, F>(exec: &E, rows: usize, cols: usize, x: &[T], out: &mut [U], f: F)
where
    E: Executor,
    T: Sync,
    U: Send,
    F: Fn(&[T], &mut [U]) + Sync,
{
    let mut no_scratch: [u8; 0] = [];
    for_each_row_part(exec, rows, cols, out, &mut no_scratch, 0, |p| {
        for (j, r) in p.rows.clone().enumerate() {
            let xr = x.get(r * cols..(r + 1) * cols).unwrap_or(&[]);
            let or = p.out.get_mut(j * cols..(j + 1) * cols).unwrap_or(&mut []);
            f(xr, or);
        }
    });
}

/// In-place f32 softmax of one row: subtract the row max, [`fmath::exp`]
/// (f32 values), sum them in f64 in index order, then each value is
/// `(e_j as f64 / sum) as f32` (one rounding). NaN: see the module docs (a
/// row with NaN becomes all NaN). An empty row is left as is.
pub fn softmax_row_f32(row: &mut [f32]) {
    let mut max = f32::NEG_INFINITY;
    for &v in row.iter() {
        // NaN never compares greater: it is not chosen as max, and its exp
        // below is NaN, which poisons the sum.
        if v > max {
            max = v;
        }
    }
    // f64 sum: exact-order, and over the 10^4..10^5 keys of an attention
    // row its error (<= n 2^-53 relative) stays far below one f32 ulp; an
    // f32 sum drifts by ~1e-5 relative there.
    let mut sum = 0.0f64;
    for v in row.iter_mut() {
        *v = fmath::exp(*v - max);
        sum += *v as f64;
    }
    for v in row.iter_mut() {
        *v = (*v as f64 / sum) as f32;
    }
}

/// One precision's softmax of one row (lengths checked by [`softmax`]).
pub trait SoftmaxPolicy: Sync {
    /// A logit.
    type In: Sync;
    /// A probability.
    type Out: Send;
    /// `CapacityExceeded` naming `what` when a row of `cols` is too long.
    fn check_cols(&self, what: &'static str, cols: usize) -> Result<()>;
    /// The softmax of row `x` into `out` (same length).
    fn row(&self, x: &[Self::In], out: &mut [Self::Out]);
}

/// f32: [`softmax_row_f32`] on a copy of each input row (NaN: see the
/// module docs); any row length.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct SoftmaxF32;

impl SoftmaxPolicy for SoftmaxF32 {
    type In = f32;
    type Out = f32;
    fn check_cols(&self, _what: &'static str, _cols: usize) -> Result<()> {
        Ok(())
    }
    fn row(&self, x: &[f32], out: &mut [f32]) {
        out.copy_from_slice(x);
        softmax_row_f32(out);
    }
}

/// int8 logits into int8 probabilities at [`SOFTMAX_OUTPUT`]; rows shorter
/// than `SOFTMAX_MAX_ROW`.
impl SoftmaxPolicy for SoftmaxParams {
    type In = i8;
    type Out = i8;
    fn check_cols(&self, what: &'static str, cols: usize) -> Result<()> {
        check_row_len(what, cols)
    }
    fn row(&self, x: &[i8], out: &mut [i8]) {
        row_i8(self, x, out);
    }
}

/// Row softmax of `rows x cols` logits in any precision ([`SoftmaxF32`],
/// or int8 with [`SoftmaxParams`]), output rows split into parts through
/// `exec` (no scratch). Empty inputs (rows or cols 0) are Ok.
///
/// Errors: `ShapeMismatch` (`"softmax.x"`, `"softmax.out"`), then for int8
/// `CapacityExceeded` (`"softmax.cols"`) for a row too long.
pub fn softmax<E: Executor, P: SoftmaxPolicy>(
    exec: &E,
    p: &P,
    x: &[P::In],
    rows: usize,
    cols: usize,
    out: &mut [P::Out],
) -> Result<()> {
    let n = check_rows(["softmax.x", "softmax.out"], rows, cols, x.len(), out.len())?;
    p.check_cols("softmax.cols", cols)?;
    if n != 0 {
        map_rows(exec, rows, cols, x, out, |xr, o| p.row(xr, o));
    }
    Ok(())
}
