//! Multi-head scaled dot-product attention with 4D-Former's soft mask term,
//! on already-projected inputs, f32 and int8:
//!
//! `out_h = softmax((Q_h (K+E)_h^T + alpha * M) / sqrt(d)) V_h` per head `h`,
//!
//! with `Q` `Tq x D`, `K+E` and `V` `Nk x D`, `M` (optional) `Tq x Nk` mask
//! logits shared by all heads, `alpha` a learned scalar, `H` heads of
//! `d = D / H` columns (head `h` uses columns `h*d .. (h+1)*d` of Q, K+E, V
//! and writes them in `out`, `Tq x D`). The in/out projections are plain
//! linear layers the network graph runs around this kernel.
//! Cross-attention (Tq queries over Nk keys) and self-attention (Q, K+E, V
//! from the same rows, Nk = Tq) are the same call.
//!
//! **K + E**: the caller passes `K+E` precomputed (one tensor `ke`). The add
//! is one element-wise op per call (`Nk x D`, cheap next to the
//! `Tq x Nk x D` products), done by the graph with the add kernel so that its
//! int8 output has calibrated quant params of its own; self-attention and
//! image cross-attention without a positional term simply pass `K`. This
//! keeps the kernel free of an `Nk x D` scratch tensor.
//!
//! **Partitioning**: output (query) rows are split into parts through the
//! executor; each part has its own scratch row of `Nk` logits (and `Nk` int8
//! probabilities) and computes every head of its rows in a fixed order, so any
//! part count gives bit-identical output. Scratch comes from an
//! [`Arena`] frame sized by [`attention_scratch_bytes`] /
//! [`attention_f32_scratch_bytes`] for `exec.part_count(Tq)` parts (at most
//! [`MAX_PARTS`](crate::exec::MAX_PARTS)).
//!
//! # int8
//! Inputs int8 per tensor with zero points (`QuantParams`); `M` int8 too.
//! - `acc = sum_c (q_c - zq)(ke_c - zke)`: i32, `|acc| <= d * 255 * 255 < 2^31`
//!   for `d <= 33025` ([`ATTENTION_MAX_HEAD_DIM`]).
//! - Logit domain: int32 at scale `s_L = B / 2^29`, `B` the largest possible
//!   `|term|` of either term (`d * 255^2 * s_q s_ke / sqrt(d)` and
//!   `255 |alpha| s_m / sqrt(d)`), fixed at prepare. Two [`Requant`]s bring
//!   both terms there: `r_qk = s_q s_ke / (sqrt(d) s_L)` and
//!   `r_m = |alpha| s_m / (sqrt(d) s_L)` (the sign of alpha is applied to
//!   `m - zm` before the requant). Each term is `<= 2^29 + 1` in magnitude, so
//!   their i32 sum cannot overflow; each is rounded once (0.5 `s_L`).
//! - Integer exponentials of the logit row (the softmax numerator,
//!   [`softmax::exp_q31`] of the Q5.26 difference to the row max): `e_j` in
//!   Q0.31, row sum `S` in u64.
//! - **Deferred normalisation**: `acc = sum_j e_j (v_j - zv)` in i64
//!   (`|acc| < Nk * 2^31 * 255 < 2^61` for `Nk <= 2^22`,
//!   [`ATTENTION_MAX_KEYS`]), then `n = round(acc * 2^16 / S)` (exact i128
//!   division, once per output element) is the attention-weighted mean of
//!   `v - zv` in Q8.16, and `requantize_i8(n, s_v / (2^16 s_out), zp_out)`.
//!   Rounding each probability to int8 (TFLite's 1/256 softmax output)
//!   first would be useless here: over 10^4+ voxel keys typical
//!   probabilities are below 1/512 and would all round to 0.
//!
//! # f32
//! Same structure: `logit_j = (sum_c q_c ke_c + alpha m_j) * (1/sqrt(d))`
//! (dot in index order, f32), [`softmax::softmax_row_f32`] in place (its
//! exp sum in f64), then `out_c = sum_j p_j v_jc` in index order with the
//! exact products `p_j v_jc` accumulated in f64 and rounded once to f32.
//! The two long sums (over `Nk` keys) are the ones whose f32 rounding
//! grows with `Nk`: with f32 sums the output's relative RMS error against
//! f64 was 1.2e-6 at 4k keys and 4.2e-6 at 34.6k on random inputs (1.4e-6
//! and 4.6e-5 on real decoder inputs); with f64 sums it stays at the f32
//! rounding of the logits and probabilities, 2.3e-8 at 4k to 68.6k keys
//! (`tests/attention.rs`, `f32_long_key_set_vs_f64`). The f64 work is `Nk x D` additions per query,
//! next to the `Nk x D` f32 multiply-adds of Q.K. **NaN** propagates: NaN in a
//! query's head slice of Q, in any key's head slice of K+E, or in its M row
//! makes that query's whole head slice of `out` NaN (the softmax row turns
//! NaN); NaN in `V[j][c]` makes column `c` NaN for every query (`0 * NaN` is
//! NaN). `alpha` must be finite (checked).
//!
//! **Nk = 0** (no keys): the empty sum, i.e. real 0 (`zp_out` in int8, 0.0 in
//! f32). **Tq = 0** or **D = 0**: nothing to compute, Ok.

use crate::arena::{Arena, ArenaPlan};
use crate::error::{check_capacity, check_len, check_nonzero, checked_mul, Error, Result};
use crate::exec::{for_each_row_part, Executor};
use crate::fixedpoint::{requantize_i8, sat_i32, QuantParams, Requant};
use crate::fmath;
use crate::kernels::softmax::{self, SoftmaxParams};

/// Most keys of one int8 call: `Nk * 2^31 * 255 < 2^63` bounds the i64 P.V
/// accumulator (and the u64 exponential sum).
pub const ATTENTION_MAX_KEYS: usize = 1 << 22;
/// Largest head dimension of the int8 kernel: `d * 255 * 255 < 2^31` bounds
/// the i32 Q.K accumulator.
pub const ATTENTION_MAX_HEAD_DIM: usize = 33_025;

/// Output channels accumulated together in the P.V loop (a stack block).
pub(crate) const PV_BLOCK: usize = 16;

/// Exact scratch bytes of [`attention_i8`] for `nk` keys and `parts` parts
/// (from an aligned arena frame): `parts * nk` i32 logits, which the
/// Q0.31 exponentials overwrite in place. Size the arena frame with
/// `parts = exec.part_count(tq)` (or [`MAX_PARTS`](crate::exec::MAX_PARTS)).
pub const fn attention_scratch_bytes(nk: usize, parts: usize) -> usize {
    ArenaPlan::new().slice::<i32>(nk * parts).bytes()
}

/// Exact scratch bytes of [`attention_f32`]: `parts * nk` f32 logits (the
/// probabilities overwrite them in place).
pub const fn attention_f32_scratch_bytes(nk: usize, parts: usize) -> usize {
    ArenaPlan::new().slice::<f32>(nk * parts).bytes()
}

/// Shape and mask weight of an attention layer.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AttentionConfig {
    /// Model width `D` (columns of Q, K+E, V and out).
    pub d_model: usize,
    /// Number of heads `H`; must divide `d_model`.
    pub heads: usize,
    /// Learned weight of the mask logits (finite; unused without a mask).
    pub alpha: f32,
}

impl AttentionConfig {
    /// `d = D / H`, checking `H >= 1`, `D % H == 0` and a finite `alpha`.
    pub fn head_dim(&self) -> Result<usize> {
        check_nonzero("attention.heads", self.heads)?;
        check_len("attention.d_model % heads", 0, self.d_model % self.heads)?;
        if !self.alpha.is_finite() {
            return Err(Error::NonFinite {
                what: "attention.alpha",
                index: 0,
            });
        }
        Ok(self.d_model / self.heads)
    }

    /// The layer's [`Heads`] ([`AttentionConfig::head_dim`] checked) with
    /// what a call must match.
    pub(crate) fn shape(&self, mask_prepared: Option<bool>, max_keys: usize) -> Result<Heads> {
        Ok(Heads {
            d_model: self.d_model,
            heads: self.heads,
            head_dim: self.head_dim()?,
            mask_prepared,
            max_keys,
        })
    }
}

/// The tensors of one call (row-major). `q`: `tq x D`; `ke` (K+E) and `v`:
/// `nk x D`; `mask`: `tq x nk` or `None`. Self-attention passes slices of the
/// same rows with `nk == tq`.
#[derive(Clone, Copy, Debug)]
pub struct AttentionInputs<'a, T> {
    /// Number of queries `Tq`.
    pub tq: usize,
    /// Number of keys `Nk`.
    pub nk: usize,
    /// Queries, `tq x D`.
    pub q: &'a [T],
    /// Keys plus key positional encodings, `nk x D`.
    pub ke: &'a [T],
    /// Values, `nk x D`.
    pub v: &'a [T],
    /// Mask logits `M`, `tq x nk`, shared by all heads.
    pub mask: Option<&'a [T]>,
}

/// Quantisation parameters of the int8 tensors of an attention layer.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AttentionQuant {
    /// Q.
    pub q: QuantParams,
    /// K+E.
    pub ke: QuantParams,
    /// V.
    pub v: QuantParams,
    /// M, or `None` for a layer without mask term.
    pub mask: Option<QuantParams>,
    /// The output.
    pub out: QuantParams,
}

/// Prepared int8 attention: zero points and every multiplier, derived once.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AttentionI8 {
    shape: Heads,
    zq: i32,
    zke: i32,
    zv: i32,
    zm: i32,
    zo: i32,
    /// Q.K accumulator -> logit domain.
    qk_rq: Requant,
    /// `sign(alpha) (m - zm)` -> logit domain; `None` without mask.
    mask_rq: Option<Requant>,
    /// -1 when alpha < 0, else 1.
    mask_sign: i32,
    softmax: SoftmaxParams,
    /// Normalised P.V in Q8.16 (scale `s_v / 2^16`) -> output.
    out_rq: Requant,
    logit_scale: f64,
}

fn checked_params(p: QuantParams) -> Result<QuantParams> {
    QuantParams::new(p.scale, p.zero_point)
}

impl AttentionI8 {
    /// Derives every multiplier (floats here only). Fails on bad shapes
    /// (`heads`, `d_model % heads`), `d > 33025`, invalid quant params,
    /// non-finite alpha or a multiplier out of Requant's range.
    pub fn new(cfg: &AttentionConfig, quant: &AttentionQuant) -> Result<Self> {
        let shape = cfg.shape(Some(quant.mask.is_some()), ATTENTION_MAX_KEYS)?;
        let d = shape.head_dim;
        check_capacity("attention.head_dim", ATTENTION_MAX_HEAD_DIM, d)?;
        let q = checked_params(quant.q)?;
        let ke = checked_params(quant.ke)?;
        let v = checked_params(quant.v)?;
        let out = checked_params(quant.out)?;
        let mask = match quant.mask {
            Some(m) => Some(checked_params(m)?),
            None => None,
        };
        let sqrt_d = fmath::sqrt64(d.max(1) as f64);
        // Largest |real| of each logit term: |q - zq|, |ke - zke|, |m - zm| <= 255.
        let qk_unit = q.scale as f64 * ke.scale as f64 / sqrt_d;
        let b_qk = d.max(1) as f64 * 255.0 * 255.0 * qk_unit;
        let alpha = cfg.alpha as f64;
        let m_unit = mask.map_or(0.0, |m| alpha.abs() * m.scale as f64 / sqrt_d);
        let b_m = 255.0 * m_unit;
        let b = if b_qk > b_m { b_qk } else { b_m };
        // Logit scale: each term at most 2^29 (+1 rounding) in magnitude.
        let logit_scale = b / (1u64 << 29) as f64;
        let qk_rq = Requant::from_real(qk_unit / logit_scale)?;
        let mask_rq = match mask {
            Some(_) => Some(Requant::from_real(m_unit / logit_scale)?),
            None => None,
        };
        let softmax = SoftmaxParams::for_i32(logit_scale)?;
        let out_rq = Requant::from_real(v.scale as f64 / (65536.0 * out.scale as f64))?;
        Ok(AttentionI8 {
            shape,
            zq: q.zero_point,
            zke: ke.zero_point,
            zv: v.zero_point,
            zm: mask.map_or(0, |m| m.zero_point),
            zo: out.zero_point,
            qk_rq,
            mask_rq,
            mask_sign: if cfg.alpha < 0.0 { -1 } else { 1 },
            softmax,
            out_rq,
            logit_scale,
        })
    }

    /// Real value of one unit of the int32 logits (`s_L`).
    pub fn logit_scale(&self) -> f64 {
        self.logit_scale
    }

    /// Head dimension `d`.
    pub fn head_dim(&self) -> usize {
        self.shape.head_dim
    }
}

/// Checks every input length against the shapes; returns `tq * D`.
pub(crate) fn check_inputs<T>(
    d_model: usize,
    x: &AttentionInputs<'_, T>,
    out_len: usize,
    mask_prepared: Option<bool>,
) -> Result<usize> {
    let q_len = checked_mul("attention.q", x.tq, d_model)?;
    let kv_len = checked_mul("attention.ke", x.nk, d_model)?;
    check_len("attention.q", q_len, x.q.len())?;
    check_len("attention.ke", kv_len, x.ke.len())?;
    check_len("attention.v", kv_len, x.v.len())?;
    check_len("attention.out", q_len, out_len)?;
    match (x.mask, mask_prepared) {
        (Some(_), Some(false)) => {
            return Err(Error::InvalidParameter {
                what: "attention.mask",
                reason: "given, but the layer was prepared without mask params",
            })
        }
        (None, Some(true)) => {
            return Err(Error::InvalidParameter {
                what: "attention.mask",
                reason: "missing, but the layer was prepared with mask params",
            })
        }
        _ => {}
    }
    if let Some(m) = x.mask {
        let m_len = checked_mul("attention.mask", x.tq, x.nk)?;
        check_len("attention.mask", m_len, m.len())?;
    }
    Ok(q_len)
}

// ------------------------------------------------------------ skeleton ----

/// What one precision does inside attention: the logit of a query / key
/// pair, the softmax of a logit row (in place), and the P.V accumulation
/// and its output. The skeleton (`run_attention`, behind [`attention`]) owns the loops and the
/// order: per query row, per head, logits of every key in index order,
/// the softmax, then the output columns in blocks of `PV_BLOCK` with the
/// keys summed in index order. Each prepared layer builds its policy per
/// call ([`AttentionLayer`]).
pub trait AttentionPolicy: Sync {
    /// An element of Q, K+E, V and M.
    type In: Copy + Sync;
    /// An output element.
    type Out: Copy + Send;
    /// A logit, replaced in place by its softmax numerator or probability
    /// (the per-part scratch element).
    type Logit: bytemuck::Pod + Send;
    /// The P.V accumulator.
    type PvAcc: Copy;
    /// What the softmax leaves for the output stage (int8: the exp sum of
    /// the deferred normalisation).
    type Norm: Copy;
    /// The logit of query head slice `q` against key head slice `ke`, with
    /// the mask logit `m` of the pair if the call has a mask.
    fn logit(&self, q: &[Self::In], ke: &[Self::In], m: Option<Self::In>) -> Self::Logit;
    /// The softmax of one row of logits, in place.
    fn softmax(&self, row: &mut [Self::Logit]) -> Self::Norm;
    /// The empty P.V sum.
    fn pv_zero(&self) -> Self::PvAcc;
    /// `acc + p * v`.
    fn pv(&self, acc: Self::PvAcc, p: Self::Logit, v: Self::In) -> Self::PvAcc;
    /// An output element from its P.V sum.
    fn out(&self, acc: Self::PvAcc, norm: Self::Norm) -> Self::Out;
    /// The output of a call without keys (the empty sum, real 0).
    fn empty(&self) -> Self::Out;
}

/// Shape of an attention layer: `d_model`, heads and the head dimension,
/// and what a call must match: whether the layer was prepared with mask
/// parameters (`None`: either) and the most keys of one call.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Heads {
    pub(crate) d_model: usize,
    pub(crate) heads: usize,
    pub(crate) head_dim: usize,
    pub(crate) mask_prepared: Option<bool>,
    pub(crate) max_keys: usize,
}

/// A prepared attention layer of any precision ([`AttentionConfig`] in
/// f32, [`AttentionI8`], [`AttentionDq`](super::attention_dq::AttentionDq)):
/// what [`attention`] needs to run it.
pub trait AttentionLayer {
    /// The policy of one call.
    type Policy: AttentionPolicy;
    /// The policy of one call and the layer's shape (checked).
    fn policy(&self) -> Result<(Self::Policy, Heads)>;
}

/// Multi-head attention of any precision (see the module docs; f32 NaN
/// propagates as documented there). `out` is `tq x D` (int8: at the
/// layer's output parameters); scratch ([`attention_scratch_bytes`] for
/// int8, [`attention_f32_scratch_bytes`] for f32 and a float layer of an
/// int8 model) comes from a frame of `arena`, released on return.
///
/// Errors: f32: `InvalidParameter` / `ShapeMismatch` for bad heads or
/// `d_model % heads != 0`, `NonFinite` for a non-finite alpha; then
/// `ShapeMismatch` for any wrong length, `InvalidParameter` when the
/// mask's presence differs from a prepared int8 layer, `CapacityExceeded`
/// for int8 `nk > ATTENTION_MAX_KEYS`, `ArenaTooSmall` when the scratch
/// does not fit.
pub fn attention<E: Executor, L: AttentionLayer>(
    exec: &E,
    layer: &L,
    x: &AttentionInputs<'_, <L::Policy as AttentionPolicy>::In>,
    out: &mut [<L::Policy as AttentionPolicy>::Out],
    arena: &mut Arena<'_>,
) -> Result<()> {
    let (p, shape) = layer.policy()?;
    run_attention(exec, &p, shape, x, out, arena)
}

/// [`attention`] of an f32 layer ([`AttentionConfig`]).
pub use self::attention as attention_f32;
/// [`attention`] of an int8 layer ([`AttentionI8`]).
pub use self::attention as attention_i8;

/// The attention skeleton (see [`AttentionPolicy`] and the module docs):
/// checks lengths, then splits the query rows into parts, each with a
/// scratch row of `nk` logits from a frame of `arena`.
pub(crate) fn run_attention<P: AttentionPolicy, E: Executor>(
    exec: &E,
    p: &P,
    shape: Heads,
    x: &AttentionInputs<'_, P::In>,
    out: &mut [P::Out],
    arena: &mut Arena<'_>,
) -> Result<()> {
    let dm = shape.d_model;
    check_inputs(dm, x, out.len(), shape.mask_prepared)?;
    check_capacity("attention.keys", shape.max_keys, x.nk)?;
    if x.tq == 0 || dm == 0 {
        return Ok(());
    }
    if x.nk == 0 {
        out.fill(p.empty());
        return Ok(());
    }
    let n = exec.part_count(x.tq);
    let per = checked_mul("attention.scratch", n, x.nk)?;
    let mut frame = arena.frame();
    let logits = frame.alloc::<P::Logit>(per)?;
    let (d, nk) = (shape.head_dim, x.nk);
    // Lengths checked by check_inputs: q tq x D, ke / v nk x D, mask
    // tq x nk, out tq x D; each part has `nk` logits of scratch.
    for_each_row_part(exec, x.tq, dm, out, logits, nk, |part| {
        for (i, out_row) in part.rows.clone().zip(part.out.chunks_exact_mut(dm)) {
            let q_row = &x.q[i * dm..(i + 1) * dm];
            let m_row = x.mask.map(|m| &m[i * nk..(i + 1) * nk]);
            for h in 0..shape.heads {
                let c0 = h * d;
                let qh = &q_row[c0..c0 + d];
                for (j, l) in part.scratch.iter_mut().enumerate() {
                    let kh = &x.ke[j * dm + c0..j * dm + c0 + d];
                    *l = p.logit(qh, kh, m_row.map(|m| m[j]));
                }
                let norm = p.softmax(part.scratch);
                let out_h = &mut out_row[c0..c0 + d];
                for (blk, ob) in out_h.chunks_mut(PV_BLOCK).enumerate() {
                    let cs = c0 + blk * PV_BLOCK;
                    let mut acc = [p.pv_zero(); PV_BLOCK];
                    for (j, &e) in part.scratch.iter().enumerate() {
                        let vr = &x.v[j * dm + cs..j * dm + cs + ob.len()];
                        for (a, &vv) in acc.iter_mut().zip(vr) {
                            *a = p.pv(*a, e, vv);
                        }
                    }
                    for (o, &a) in ob.iter_mut().zip(&acc) {
                        *o = p.out(a, norm);
                    }
                }
            }
        }
    });
    Ok(())
}

// ---------------------------------------------------------------- int8 ----

/// The prepared int8 layer is its own policy.
impl AttentionPolicy for AttentionI8 {
    type In = i8;
    type Out = i8;
    /// The int32 logit at `s_L`, then its Q0.31 exponential.
    type Logit = i32;
    type PvAcc = i64;
    /// The u64 exp sum of the row.
    type Norm = u64;
    #[inline(always)]
    fn logit(&self, q: &[i8], ke: &[i8], m: Option<i8>) -> i32 {
        // |acc| <= d * 255 * 255 < 2^31 (d <= 33025).
        let mut acc = 0i32;
        for (&a, &b) in q.iter().zip(ke) {
            acc += (a as i32 - self.zq) * (b as i32 - self.zke);
        }
        let mut logit = self.qk_rq.apply(acc);
        if let (Some(m), Some(rq)) = (m, self.mask_rq) {
            // Both terms <= 2^29 + 1: the sum fits i32.
            logit += rq.apply(self.mask_sign * (m as i32 - self.zm));
        }
        logit
    }
    /// Q5.26 -> Q0.31 exps in place; sum in u64 (Nk < 2^22, each < 2^31).
    /// The max key has e = exp(0), so sum >= 2^31 - 4 > 0.
    #[inline(always)]
    fn softmax(&self, row: &mut [i32]) -> u64 {
        softmax::exp_row_i32(&self.softmax, row)
    }
    #[inline(always)]
    fn pv_zero(&self) -> i64 {
        0
    }
    /// Deferred normalisation (no per-key probability rounding):
    /// `acc_c = sum_j e_j (v_jc - zv)` in i64, `|acc| < Nk * 2^31 * 255 < 2^61`.
    #[inline(always)]
    fn pv(&self, acc: i64, e: i32, v: i8) -> i64 {
        acc + e as i64 * (v as i64 - self.zv as i64)
    }
    /// `n_c = round(acc_c * 2^16 / sum)`: the attention-weighted mean of
    /// `v - zv` in Q8.16 (`|n| <= 255 * 2^16`), requantised to the output.
    #[inline(always)]
    fn out(&self, acc: i64, sum: u64) -> i8 {
        requantize_i8(normalise_q16(acc, sum), self.out_rq, self.zo)
    }
    fn empty(&self) -> i8 {
        self.zo.clamp(-128, 127) as i8
    }
}

/// The prepared int8 layer is its own policy.
impl AttentionLayer for AttentionI8 {
    type Policy = AttentionI8;
    fn policy(&self) -> Result<(AttentionI8, Heads)> {
        Ok((*self, self.shape))
    }
}

/// `round(acc * 2^16 / sum)` (ties up, exact i128 arithmetic): the
/// weighted mean in Q8.16. `|acc| <= 255 * sum`, so the result is within
/// `255 * 2^16 < 2^24`. `sum == 0` cannot happen (see the caller) and gives 0.
#[inline]
fn normalise_q16(acc: i64, sum: u64) -> i32 {
    if sum == 0 {
        return 0;
    }
    let s = sum as i128;
    let num = ((acc as i128) << 16) + s / 2;
    sat_i32(num.div_euclid(s).clamp(i64::MIN as i128, i64::MAX as i128) as i64)
}

// ----------------------------------------------------------------- f32 ----

/// How the float policy reads its inputs and writes its outputs: f32
/// tensors as they are ([`F32Io`]), or int8 tensors dequantised and the
/// output quantised once (the float layer of an int8 model,
/// `attention_dq`).
pub trait FloatIo: Sync {
    /// An element of Q, K+E, V and M.
    type In: Copy + Sync;
    /// An output element.
    type Out: Copy + Send;
    /// A Q element's value.
    fn q(&self, x: Self::In) -> f32;
    /// A K+E element's value.
    fn ke(&self, x: Self::In) -> f32;
    /// A V element's value.
    fn v(&self, x: Self::In) -> f32;
    /// An M element's value (`None` without mask parameters).
    fn m(&self, x: Self::In) -> Option<f32>;
    /// The output element of `y`.
    fn out(&self, y: f32) -> Self::Out;
}

/// f32 tensors in and out.
#[derive(Clone, Copy, Debug)]
pub struct F32Io;

impl FloatIo for F32Io {
    type In = f32;
    type Out = f32;
    #[inline(always)]
    fn q(&self, x: f32) -> f32 {
        x
    }
    #[inline(always)]
    fn ke(&self, x: f32) -> f32 {
        x
    }
    #[inline(always)]
    fn v(&self, x: f32) -> f32 {
        x
    }
    #[inline(always)]
    fn m(&self, x: f32) -> Option<f32> {
        Some(x)
    }
    #[inline(always)]
    fn out(&self, y: f32) -> f32 {
        y
    }
}

/// The f32 policy: `logit_j = (sum_c q_c ke_jc + alpha m_j) * (1/sqrt(d))`
/// (dot in index order, f32), [`softmax::softmax_row_f32`] in place, P.V
/// products exact in f64 (24 + 24 bits), summed in f64 in index order and
/// rounded once to f32.
#[derive(Clone, Copy, Debug)]
pub struct FloatAttention<X> {
    pub(crate) alpha: f32,
    pub(crate) inv_sqrt_d: f32,
    pub(crate) io: X,
}

impl<X> FloatAttention<X> {
    /// The policy of a layer with head dimension `d`.
    pub(crate) fn new(alpha: f32, d: usize, io: X) -> Self {
        FloatAttention {
            alpha,
            inv_sqrt_d: (1.0 / fmath::sqrt64(d as f64)) as f32,
            io,
        }
    }
}

impl<X: FloatIo> AttentionPolicy for FloatAttention<X> {
    type In = X::In;
    type Out = X::Out;
    type Logit = f32;
    type PvAcc = f64;
    type Norm = ();
    #[inline(always)]
    fn logit(&self, q: &[X::In], ke: &[X::In], m: Option<X::In>) -> f32 {
        let mut dot = 0.0f32;
        for (&a, &b) in q.iter().zip(ke) {
            dot += self.io.q(a) * self.io.ke(b);
        }
        if let Some(m) = m.and_then(|m| self.io.m(m)) {
            dot += self.alpha * m;
        }
        dot * self.inv_sqrt_d
    }
    #[inline(always)]
    fn softmax(&self, row: &mut [f32]) {
        softmax::softmax_row_f32(row);
    }
    #[inline(always)]
    fn pv_zero(&self) -> f64 {
        0.0
    }
    #[inline(always)]
    fn pv(&self, acc: f64, p: f32, v: X::In) -> f64 {
        acc + p as f64 * self.io.v(v) as f64
    }
    #[inline(always)]
    fn out(&self, acc: f64, _norm: ()) -> X::Out {
        self.io.out(acc as f32)
    }
    fn empty(&self) -> X::Out {
        self.io.out(0.0)
    }
}

/// An f32 layer: its configuration.
impl AttentionLayer for AttentionConfig {
    type Policy = FloatAttention<F32Io>;
    fn policy(&self) -> Result<(FloatAttention<F32Io>, Heads)> {
        let shape = self.shape(None, usize::MAX)?;
        let p = FloatAttention::new(self.alpha, shape.head_dim, F32Io);
        Ok((p, shape))
    }
}
