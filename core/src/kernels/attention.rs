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
//! executor; each part has its own scratch of [`QK_ROWS`] rows of `Nk`
//! logits (exponentials / probabilities in place) and computes each output
//! with the per-query arithmetic below, whatever the grouping, so any part
//! count gives bit-identical output. Scratch comes from an
//! [`Arena`] frame sized by [`attention_scratch_bytes`] /
//! [`attention_f32_scratch_bytes`] for `exec.part_count(Tq)` parts (at most
//! [`MAX_PARTS`](crate::exec::MAX_PARTS)).
//!
//! **Vector path** (`exec.isa()`, every ISA bit-identical): a part takes
//! its queries in groups of up to 16; per head, the group's query slices
//! are one packed panel of the ISA's gemm ([`isa::pack_i8`] /
//! [`isa::gemm_i8`], f32 likewise) and the keys stream through it as
//! 8-row tiles, unpacked (int8 zero points by `sum (q - zq)(k - zke) =
//! sum qk - zq sum k - zke sum q + d zq zke`, exact in wrapping i32; f32
//! dots keep the index order from +0.0). P.V runs [`isa::pv_i8`] /
//! [`isa::pv_f32`] on 4 probability rows x 16 value columns (lanes =
//! columns, keys in order). The exponentials (integer `exp_q31`, f32
//! `fmath::exp`) are still per element and now take most of the time.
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
use crate::isa::{self, Isa, MR, NR, PV_ROWS, PV_TILE, TILE};
use crate::kernels::softmax::{self, SoftmaxParams};

/// Most keys of one int8 call: `Nk * 2^31 * 255 < 2^63` bounds the i64 P.V
/// accumulator (and the u64 exponential sum).
pub const ATTENTION_MAX_KEYS: usize = 1 << 22;
/// Largest head dimension of the int8 kernel: `d * 255 * 255 < 2^31` bounds
/// the i32 Q.K accumulator.
pub const ATTENTION_MAX_HEAD_DIM: usize = 33_025;

/// Query rows whose logits one part keeps at a time (its scratch is
/// `QK_ROWS x Nk` logits): the queries of one packed panel of the Q.K
/// micro-kernel, so each key is read once per 16 queries.
pub const QK_ROWS: usize = NR;

/// Exact scratch bytes of [`attention_i8`] for `nk` keys and `parts` parts
/// (from an aligned arena frame): `parts * QK_ROWS * nk` i32 logits, which
/// the Q0.31 exponentials overwrite in place. Size the arena frame with
/// `parts = exec.part_count(tq)` (or [`MAX_PARTS`](crate::exec::MAX_PARTS)).
pub const fn attention_scratch_bytes(nk: usize, parts: usize) -> usize {
    ArenaPlan::new().slice::<i32>(QK_ROWS * nk * parts).bytes()
}

/// Exact scratch bytes of [`attention_f32`]: `parts * QK_ROWS * nk` f32
/// logits (the probabilities overwrite them in place).
pub const fn attention_f32_scratch_bytes(nk: usize, parts: usize) -> usize {
    ArenaPlan::new().slice::<f32>(QK_ROWS * nk * parts).bytes()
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
    /// The mask term of every int8 mask logit ([`AttentionI8::mask_term`]
    /// by `m as u8`; all 0 without mask).
    mask_tab: [i32; 256],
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
        let mut layer = AttentionI8 {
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
            mask_tab: [0; 256],
        };
        layer.mask_tab = core::array::from_fn(|i| layer.mask_term(i as u8 as i8));
        Ok(layer)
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

/// One head of a group of query rows against every key, as a policy's
/// [`AttentionPolicy::logits`] sees it (row-major slices starting at the
/// head's first column; rows `dm` apart).
#[derive(Clone, Copy, Debug)]
pub struct QkHead<'a, T> {
    /// Query `r` (`r < rows`) is `q[r * dm ..][..d]`.
    pub q: &'a [T],
    /// Query rows of the group (`<= QK_ROWS`).
    pub rows: usize,
    /// Key `j` (`j < nk`) is `ke[j * dm ..][..d]`.
    pub ke: &'a [T],
    /// Keys.
    pub nk: usize,
    /// Row stride of Q and K+E (`d_model`).
    pub dm: usize,
    /// Head dimension.
    pub d: usize,
    /// Mask logit of query `r`, key `j`: `mask[r * nk + j]`.
    pub mask: Option<&'a [T]>,
}

/// A block of up to 16 value columns of one head for
/// [`AttentionPolicy::pv`]: key `j`'s columns are `v[j * dm ..][..n]`.
#[derive(Clone, Copy, Debug)]
pub struct VBlock<'a, T> {
    /// The values from the block's first column.
    pub v: &'a [T],
    /// Keys.
    pub nk: usize,
    /// Row stride (`d_model`).
    pub dm: usize,
    /// Columns of the block (`<= 16`).
    pub n: usize,
}

/// What one precision does inside attention: the logits of a group of
/// queries of one head, the softmax of a logit row (in place), and the P.V
/// sums of up to [`PV_ROWS`] probability rows over a block of value
/// columns, and their outputs. The skeleton (`run_attention`, behind
/// [`attention`]) owns the loops and the order: per group of up to
/// [`QK_ROWS`] query rows, per head, every logit of the group, the softmax
/// of each row, then the output columns in blocks of 16 with the keys
/// summed in index order. Each output's arithmetic is the per-query
/// reference's (`logit`, then the softmax, then `sum_j p_j v_jc` in key
/// order), whatever the grouping. Each prepared layer builds its policy per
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
    type Norm: Copy + Default;
    /// The logits of the group's query rows against every key of one head:
    /// query `r`'s row is `logits[r * nk ..][..nk]`.
    fn logits(&self, isa: Isa, qk: &QkHead<'_, Self::In>, logits: &mut [Self::Logit]);
    /// The softmax of one row of logits, in place.
    fn softmax(&self, row: &mut [Self::Logit]) -> Self::Norm;
    /// The empty P.V sum.
    fn pv_zero(&self) -> Self::PvAcc;
    /// `acc[r * 16 + c] += sum_j p_r[j] * v_j[c]` for `rows <= PV_ROWS`
    /// probability rows `p_r = p[r * p_stride ..][..nk]`, keys in index order.
    fn pv(
        &self,
        isa: Isa,
        p: &[Self::Logit],
        p_stride: usize,
        rows: usize,
        v: &VBlock<'_, Self::In>,
        acc: &mut [Self::PvAcc; PV_TILE],
    );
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
/// int8 model) comes from a frame of `arena`, released on return. The
/// products run on `exec.isa()`'s micro-kernels; every ISA gives the same
/// bits.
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

/// `s[at..]`, empty when out of range.
#[inline(always)]
fn from<T>(s: &[T], at: usize) -> &[T] {
    s.get(at..).unwrap_or(&[])
}

/// The attention skeleton (see [`AttentionPolicy`] and the module docs):
/// checks lengths, then splits the query rows into parts, each with a
/// scratch of `QK_ROWS x nk` logits from a frame of `arena`.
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
    let rows_nk = checked_mul("attention.scratch", QK_ROWS, x.nk)?;
    let per = checked_mul("attention.scratch", n, rows_nk)?;
    let mut frame = arena.frame();
    let logits = frame.alloc::<P::Logit>(per)?;
    let (d, nk, isa) = (shape.head_dim, x.nk, exec.isa());
    // Lengths checked by check_inputs: q tq x D, ke / v nk x D, mask
    // tq x nk, out tq x D; each part has `QK_ROWS * nk` logits of scratch.
    for_each_row_part(exec, x.tq, dm, out, logits, rows_nk, |part| {
        let first = part.rows.start;
        for (grp, out_g) in part.out.chunks_mut(QK_ROWS * dm).enumerate() {
            let g0 = first + grp * QK_ROWS;
            let g = out_g.len() / dm;
            let lg = part.scratch.get_mut(..g * nk).unwrap_or(&mut []);
            for h in 0..shape.heads {
                let c0 = h * d;
                let qk = QkHead {
                    q: from(x.q, g0 * dm + c0),
                    rows: g,
                    ke: from(x.ke, c0),
                    nk,
                    dm,
                    d,
                    mask: x.mask.map(|m| from(m, g0 * nk)),
                };
                p.logits(isa, &qk, lg);
                let mut norms = [P::Norm::default(); QK_ROWS];
                for (nr, row) in norms.iter_mut().zip(lg.chunks_exact_mut(nk)) {
                    *nr = p.softmax(row);
                }
                for cb in (0..d).step_by(NR) {
                    let cs = c0 + cb;
                    let vb = VBlock {
                        v: from(x.v, cs),
                        nk,
                        dm,
                        n: (d - cb).min(NR),
                    };
                    for r0 in (0..g).step_by(PV_ROWS) {
                        let rows = (g - r0).min(PV_ROWS);
                        let mut acc = [p.pv_zero(); PV_TILE];
                        p.pv(isa, from(lg, r0 * nk), nk, rows, &vb, &mut acc);
                        for (r, acc_r) in acc.chunks_exact(NR).take(rows).enumerate() {
                            let o = from_mut(out_g, (r0 + r) * dm + cs);
                            let nr = norms.get(r0 + r).copied().unwrap_or_default();
                            for (o, &a) in o.iter_mut().zip(acc_r).take(vb.n) {
                                *o = p.out(a, nr);
                            }
                        }
                    }
                }
            }
        }
    });
    Ok(())
}

/// `s[at..]`, empty when out of range.
#[inline(always)]
fn from_mut<T>(s: &mut [T], at: usize) -> &mut [T] {
    s.get_mut(at..).unwrap_or(&mut [])
}

/// A packed panel buffer, cache-line aligned for the micro-kernels' loads.
#[repr(C, align(64))]
struct Panel<T, const N: usize>([T; N]);

// ---------------------------------------------------------------- int8 ----

impl AttentionI8 {
    /// The int32 logit of one query / key pair (the definition; the tiled
    /// path below gives the same value): `|acc| <= d * 255 * 255 < 2^31`
    /// (d <= 33025).
    #[inline(always)]
    fn logit_ref(&self, q: &[i8], ke: &[i8], m: Option<i8>) -> i32 {
        let mut acc = 0i32;
        for (&a, &b) in q.iter().zip(ke) {
            acc += (a as i32 - self.zq) * (b as i32 - self.zke);
        }
        self.qk_rq.apply(acc) + m.map_or(0, |m| self.mask_term(m))
    }

    /// The mask term of mask logit `m` in the logit domain (0 without mask
    /// parameters): both terms are `<= 2^29 + 1`, so their sum fits i32.
    #[inline(always)]
    fn mask_term(&self, m: i8) -> i32 {
        match self.mask_rq {
            Some(rq) => rq.apply(self.mask_sign * (m as i32 - self.zm)),
            None => 0,
        }
    }

    /// Every logit of the group, one query / key pair at a time.
    fn logits_ref(&self, qk: &QkHead<'_, i8>, logits: &mut [i32]) {
        let (d, dm, nk) = (qk.d, qk.dm, qk.nk);
        for (r, row) in logits.chunks_exact_mut(nk).take(qk.rows).enumerate() {
            let q = from(qk.q, r * dm).get(..d).unwrap_or(&[]);
            for (j, l) in row.iter_mut().enumerate() {
                let ke = from(qk.ke, j * dm).get(..d).unwrap_or(&[]);
                let m = qk.mask.and_then(|m| m.get(r * nk + j).copied());
                *l = self.logit_ref(q, ke, m);
            }
        }
    }

    /// The group's logits through the ISA's i8 micro-kernel: the queries
    /// are one packed panel (up to 16 channels, packed once per head), the
    /// keys stream through as 8-row tiles (no packing). With raw dots
    /// `s = sum_c q_c k_c`, `Q = sum_c q_c` (the panel's colsum) and
    /// `K = sum_c k_c`, `sum_c (q_c - zq)(k_c - zke) = s - zq K - zke Q +
    /// d zq zke`, exact in wrapping i32 because the true value fits.
    /// Returns false, having written nothing meaningful, when `d` exceeds
    /// the stack panel or a length does not fit (the caller then runs the
    /// reference loop, which overwrites every logit).
    fn logits_tiled(&self, isa: Isa, qk: &QkHead<'_, i8>, logits: &mut [i32]) -> bool {
        let (d, dm, nk, g) = (qk.d, qk.dm, qk.nk, qk.rows);
        if d > QK_I8_MAX_D || g > NR || logits.len() < g * nk {
            return false;
        }
        if qk.mask.is_some_and(|m| m.len() < g * nk) {
            return false;
        }
        let mut panel = Panel([0i8; QK_I8_MAX_D * NR]);
        let mut qsum = [0i32; NR];
        if isa::pack_i8(qk.q, dm, g, d, &mut panel.0, &mut qsum).is_err() {
            return false;
        }
        let dzz = (d as i32).wrapping_mul(self.zq).wrapping_mul(self.zke);
        let base: [i32; NR] =
            core::array::from_fn(|j| dzz.wrapping_sub(self.zke.wrapping_mul(qsum[j])));
        for k0 in (0..nk).step_by(MR) {
            let m = (nk - k0).min(MR);
            let xt = from(qk.ke, k0 * dm);
            let mut acc = [0i32; TILE];
            if isa::gemm_i8(isa, xt, dm, m, d, &panel.0, &qsum, &mut acc).is_err() {
                return false;
            }
            for (r, acc_r) in acc.chunks_exact(NR).take(m).enumerate() {
                let key = k0 + r;
                let ks = from(xt, r * dm).get(..d).unwrap_or(&[]);
                let kc = self
                    .zq
                    .wrapping_mul(ks.iter().map(|&v| v as i32).sum::<i32>());
                for (j, (&a, &b)) in acc_r.iter().zip(&base).take(g).enumerate() {
                    let mut l = self.qk_rq.apply(a.wrapping_add(b).wrapping_sub(kc));
                    if let Some(mk) = qk.mask {
                        let mv = mk.get(j * nk + key).copied().unwrap_or(0);
                        l += self.mask_tab[mv as u8 as usize];
                    }
                    if let Some(o) = logits.get_mut(j * nk + key) {
                        *o = l;
                    }
                }
            }
        }
        true
    }
}

/// Deepest head of the tiled int8 Q.K (a 16 KiB stack panel); deeper heads
/// run the reference loop.
const QK_I8_MAX_D: usize = 1024;
/// Deepest head of the tiled f32 Q.K (a 16 KiB stack panel).
const QK_F32_MAX_D: usize = 256;

/// The prepared int8 layer is its own policy.
impl AttentionPolicy for AttentionI8 {
    type In = i8;
    type Out = i8;
    /// The int32 logit at `s_L`, then its Q0.31 exponential.
    type Logit = i32;
    type PvAcc = i64;
    /// The u64 exp sum of the row.
    type Norm = u64;
    fn logits(&self, isa: Isa, qk: &QkHead<'_, i8>, logits: &mut [i32]) {
        if !self.logits_tiled(isa, qk, logits) {
            self.logits_ref(qk, logits);
        }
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
    /// `acc_c = sum_j e_j (v_jc - zv)` in i64, `|acc| < Nk * 2^31 * 255 < 2^61`
    /// ([`isa::pv_i8`]).
    fn pv(
        &self,
        isa: Isa,
        e: &[i32],
        e_stride: usize,
        rows: usize,
        v: &VBlock<'_, i8>,
        acc: &mut [i64; PV_TILE],
    ) {
        let (k, s, n, zv) = (v.nk, v.dm, v.n, self.zv);
        if isa::pv_i8(isa, e, e_stride, rows, k, v.v, s, n, zv, acc).is_err() {
            // Lengths are checked by the skeleton; the oracle never panics.
            isa::scalar::pv_i8(e, e_stride, rows, k, v.v, s, n, zv, acc);
        }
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
    /// Whether [`FloatIo::ke_rows`] / [`FloatIo::v_rows`] copy into the
    /// buffer (so callers pass bounded blocks) rather than borrow.
    const COPIES: bool;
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
    /// Rows `r < rows` of `len` K+E elements at `stride` (`x[r * stride
    /// ..][..len]`) as f32 values and their stride: the input itself when
    /// it is f32, else dequantised into `buf` (stride `len`). `None` when
    /// they do not fit.
    fn ke_rows<'a>(
        &self,
        x: &'a [Self::In],
        stride: usize,
        rows: usize,
        len: usize,
        buf: &'a mut [f32],
    ) -> Option<(&'a [f32], usize)> {
        convert_rows(x, (stride, rows, len), buf, |v| self.ke(v))
    }
    /// As [`FloatIo::ke_rows`], for V.
    fn v_rows<'a>(
        &self,
        x: &'a [Self::In],
        stride: usize,
        rows: usize,
        len: usize,
        buf: &'a mut [f32],
    ) -> Option<(&'a [f32], usize)> {
        convert_rows(x, (stride, rows, len), buf, |v| self.v(v))
    }
}

/// `buf[r * len + c] = f(x[r * stride + c])` for `r < rows`, `c < len`;
/// `None` when `buf` or `x` is too short.
fn convert_rows<'a, T: Copy>(
    x: &[T],
    (stride, rows, len): (usize, usize, usize),
    buf: &'a mut [f32],
    f: impl Fn(T) -> f32,
) -> Option<(&'a [f32], usize)> {
    let dst = buf.get_mut(..rows.checked_mul(len)?)?;
    if !isa::rows_fit(rows, stride, len, x.len()) {
        return None;
    }
    for (r, d) in dst.chunks_exact_mut(len.max(1)).enumerate() {
        for (o, &v) in d.iter_mut().zip(from(x, r * stride)) {
            *o = f(v);
        }
    }
    Some((dst, len))
}

/// f32 tensors in and out.
#[derive(Clone, Copy, Debug)]
pub struct F32Io;

impl FloatIo for F32Io {
    type In = f32;
    type Out = f32;
    const COPIES: bool = false;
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
    fn ke_rows<'a>(
        &self,
        x: &'a [f32],
        stride: usize,
        _rows: usize,
        _len: usize,
        _buf: &'a mut [f32],
    ) -> Option<(&'a [f32], usize)> {
        Some((x, stride))
    }
    fn v_rows<'a>(
        &self,
        x: &'a [f32],
        stride: usize,
        _rows: usize,
        _len: usize,
        _buf: &'a mut [f32],
    ) -> Option<(&'a [f32], usize)> {
        Some((x, stride))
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

/// Keys per dequantised V block of [`FloatAttention::pv`] (an 8 KiB stack
/// buffer) when the inputs are not f32.
const PV_COPY_KEYS: usize = 128;

impl<X: FloatIo> FloatAttention<X> {
    /// The logit from its dot product: `(dot + alpha m) * (1/sqrt(d))`.
    #[inline(always)]
    fn finish_logit(&self, mut dot: f32, m: Option<X::In>) -> f32 {
        if let Some(m) = m.and_then(|m| self.io.m(m)) {
            dot += self.alpha * m;
        }
        dot * self.inv_sqrt_d
    }

    /// Every logit of the group, one pair at a time: the dot from +0.0 in
    /// index order (the definition).
    fn logits_ref(&self, qk: &QkHead<'_, X::In>, logits: &mut [f32]) {
        let (d, dm, nk) = (qk.d, qk.dm, qk.nk);
        for (r, row) in logits.chunks_exact_mut(nk).take(qk.rows).enumerate() {
            let q = from(qk.q, r * dm).get(..d).unwrap_or(&[]);
            for (j, l) in row.iter_mut().enumerate() {
                let ke = from(qk.ke, j * dm).get(..d).unwrap_or(&[]);
                let mut dot = 0.0f32;
                for (&a, &b) in q.iter().zip(ke) {
                    dot += self.io.q(a) * self.io.ke(b);
                }
                let m = qk.mask.and_then(|m| m.get(r * nk + j).copied());
                *l = self.finish_logit(dot, m);
            }
        }
    }

    /// The group's logits through the ISA's f32 micro-kernel (queries one
    /// panel, keys streamed in 8-row tiles): each dot is
    /// `((+0.0 + k_0 q_0) + k_1 q_1) + ...`, the reference's order
    /// (products commute exactly). Returns false when `d` exceeds the stack panel or a length
    /// does not fit (the caller then runs the reference loop).
    fn logits_tiled(&self, isa: Isa, qk: &QkHead<'_, X::In>, logits: &mut [f32]) -> bool {
        let (d, dm, nk, g) = (qk.d, qk.dm, qk.nk, qk.rows);
        if d > QK_F32_MAX_D || g > NR || logits.len() < g * nk {
            return false;
        }
        if qk.mask.is_some_and(|m| m.len() < g * nk) {
            return false;
        }
        if !isa::rows_fit(g, dm, d, qk.q.len()) {
            return false;
        }
        let mut panel = Panel([0f32; QK_F32_MAX_D * NR]);
        for (c, dst) in panel.0.chunks_exact_mut(NR).take(d).enumerate() {
            for (j, o) in dst.iter_mut().enumerate() {
                *o = match qk.q.get(j * dm + c) {
                    Some(&v) if j < g => self.io.q(v),
                    _ => 0.0,
                };
            }
        }
        let mut tile = [0f32; MR * QK_F32_MAX_D];
        for k0 in (0..nk).step_by(MR) {
            let m = (nk - k0).min(MR);
            let Some((xt, xs)) = self.io.ke_rows(from(qk.ke, k0 * dm), dm, m, d, &mut tile) else {
                return false;
            };
            // The empty sum is +0.0, as the reference's.
            let mut acc = [0f32; TILE];
            if isa::gemm_f32(isa, xt, xs, m, d, &panel.0, &mut acc).is_err() {
                return false;
            }
            for (r, acc_r) in acc.chunks_exact(NR).take(m).enumerate() {
                let key = k0 + r;
                for (j, &dot) in acc_r.iter().take(g).enumerate() {
                    let mv = qk.mask.and_then(|mk| mk.get(j * nk + key).copied());
                    if let Some(o) = logits.get_mut(j * nk + key) {
                        *o = self.finish_logit(dot, mv);
                    }
                }
            }
        }
        true
    }
}

impl<X: FloatIo> AttentionPolicy for FloatAttention<X> {
    type In = X::In;
    type Out = X::Out;
    type Logit = f32;
    type PvAcc = f64;
    type Norm = ();
    fn logits(&self, isa: Isa, qk: &QkHead<'_, X::In>, logits: &mut [f32]) {
        if !self.logits_tiled(isa, qk, logits) {
            self.logits_ref(qk, logits);
        }
    }
    #[inline(always)]
    fn softmax(&self, row: &mut [f32]) {
        softmax::softmax_row_f32(row);
    }
    #[inline(always)]
    fn pv_zero(&self) -> f64 {
        0.0
    }
    /// `acc + p_j as f64 * v_jc as f64`, keys in index order
    /// ([`isa::pv_f32`]); non-f32 values dequantised in blocks of keys.
    fn pv(
        &self,
        isa: Isa,
        p: &[f32],
        p_stride: usize,
        rows: usize,
        v: &VBlock<'_, X::In>,
        acc: &mut [f64; PV_TILE],
    ) {
        let step = if X::COPIES { PV_COPY_KEYS } else { v.nk.max(1) };
        let mut buf = [0f32; PV_COPY_KEYS * NR];
        let buf = if X::COPIES {
            &mut buf[..]
        } else {
            &mut buf[..0]
        };
        for j0 in (0..v.nk).step_by(step) {
            let kb = (v.nk - j0).min(step);
            let vj = from(v.v, j0 * v.dm);
            let pj = from(p, j0);
            match self.io.v_rows(vj, v.dm, kb, v.n, buf) {
                Some((vs, s)) => {
                    if isa::pv_f32(isa, pj, p_stride, rows, kb, vs, s, v.n, acc).is_err() {
                        // Lengths are checked by the skeleton; the oracle never panics.
                        isa::scalar::pv_f32(pj, p_stride, rows, kb, vs, s, v.n, acc);
                    }
                }
                None => {
                    // Unreachable after the skeleton's checks: the
                    // reference sum on whatever fits.
                    for (r, acc_r) in acc.chunks_exact_mut(NR).take(rows).enumerate() {
                        let pr = from(pj, r * p_stride).get(..kb).unwrap_or(&[]);
                        for (j, &pv) in pr.iter().enumerate() {
                            let vr = from(vj, j * v.dm).get(..v.n).unwrap_or(&[]);
                            for (a, &x) in acc_r.iter_mut().zip(vr) {
                                *a += pv as f64 * self.io.v(x) as f64;
                            }
                        }
                    }
                }
            }
        }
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

#[cfg(test)]
mod tests {
    //! The tiled path (queries as packed panels, P.V micro-kernels) against
    //! the per-query loop it replaced, bit for bit, on every ISA here.
    extern crate std;
    use super::*;
    use crate::exec::{Sequential, WithIsa};
    use crate::isa::IsaKind;
    use std::vec;
    use std::vec::Vec;

    fn rng(s: &mut u64) -> u64 {
        *s ^= *s << 13;
        *s ^= *s >> 7;
        *s ^= *s << 17;
        *s
    }

    /// The per-query loop: logits one pair at a time, the softmax, then
    /// each output's P.V in key order.
    fn ref_i8(l: &AttentionI8, x: &AttentionInputs<'_, i8>) -> Vec<i8> {
        let (dm, d, nk) = (l.shape.d_model, l.shape.head_dim, x.nk);
        let mut out = vec![0i8; x.tq * dm];
        let mut row = vec![0i32; nk];
        for i in 0..x.tq {
            for c0 in (0..dm).step_by(d) {
                let qk = QkHead {
                    q: &x.q[i * dm + c0..],
                    rows: 1,
                    ke: &x.ke[c0..],
                    nk,
                    dm,
                    d,
                    mask: x.mask.map(|m| &m[i * nk..]),
                };
                l.logits_ref(&qk, &mut row);
                let s = l.softmax(&mut row);
                for c in c0..c0 + d {
                    let mut a = 0i64;
                    for (j, &e) in row.iter().enumerate() {
                        a += e as i64 * (x.v[j * dm + c] as i64 - l.zv as i64);
                    }
                    out[i * dm + c] = l.out(a, s);
                }
            }
        }
        out
    }

    fn ref_f32(cfg: &AttentionConfig, x: &AttentionInputs<'_, f32>) -> Vec<f32> {
        let (p, sh) = cfg.policy().unwrap();
        let (dm, d, nk) = (sh.d_model, sh.head_dim, x.nk);
        let mut out = vec![0f32; x.tq * dm];
        let mut row = vec![0f32; nk];
        for i in 0..x.tq {
            for c0 in (0..dm).step_by(d) {
                let qk = QkHead {
                    q: &x.q[i * dm + c0..],
                    rows: 1,
                    ke: &x.ke[c0..],
                    nk,
                    dm,
                    d,
                    mask: x.mask.map(|m| &m[i * nk..]),
                };
                p.logits_ref(&qk, &mut row);
                p.softmax(&mut row);
                for c in c0..c0 + d {
                    let mut a = 0f64;
                    for (j, &pj) in row.iter().enumerate() {
                        a += pj as f64 * x.v[j * dm + c] as f64;
                    }
                    out[i * dm + c] = a as f32;
                }
            }
        }
        out
    }

    #[test]
    fn tiled_equals_the_per_query_loop() {
        let shapes = [
            (37, 45, 64, 4),
            (5, 300, 34, 2),
            (20, 9, 8, 1),
            (3, 1, 3, 3),
        ];
        let mut s = 0x1234_5678_9abc_def1u64;
        for (tq, nk, dm, heads) in shapes {
            let i8s = |n: usize, s: &mut u64| (0..n).map(|_| rng(s) as i8).collect::<Vec<_>>();
            let f32s = |n: usize, s: &mut u64| {
                (0..n)
                    .map(|_| match rng(s) % 50 {
                        0 => -0.0,
                        1 => 0.0,
                        2 => 1e-40,
                        _ => (rng(s) % 4001) as f32 / 1000.0 - 2.0,
                    })
                    .collect::<Vec<_>>()
            };
            let (q, ke, v, m) = (
                i8s(tq * dm, &mut s),
                i8s(nk * dm, &mut s),
                i8s(nk * dm, &mut s),
                i8s(tq * nk, &mut s),
            );
            let cfg = AttentionConfig {
                d_model: dm,
                heads,
                alpha: -0.9,
            };
            let qp = |sc: f32, z: i32| QuantParams::new(sc, z).unwrap();
            let quant = AttentionQuant {
                q: qp(0.03, -7),
                ke: qp(0.02, 127),
                v: qp(0.05, -128),
                mask: Some(qp(0.04, 5)),
                out: qp(0.02, 3),
            };
            let l = AttentionI8::new(&cfg, &quant).unwrap();
            let x = AttentionInputs {
                tq,
                nk,
                q: &q,
                ke: &ke,
                v: &v,
                mask: Some(&m[..]),
            };
            let want = ref_i8(&l, &x);
            let (qf, kef, vf, mf) = (
                f32s(tq * dm, &mut s),
                f32s(nk * dm, &mut s),
                f32s(nk * dm, &mut s),
                f32s(tq * nk, &mut s),
            );
            let xf = AttentionInputs {
                tq,
                nk,
                q: &qf,
                ke: &kef,
                v: &vf,
                mask: Some(&mf[..]),
            };
            let wantf = ref_f32(&cfg, &xf);
            for kind in IsaKind::ALL {
                let Some(isa) = Isa::available(kind) else {
                    continue;
                };
                for parts in [1, 3] {
                    let ex = WithIsa {
                        exec: Sequential(parts),
                        isa,
                    };
                    let bytes = attention_scratch_bytes(nk, ex.part_count(tq));
                    let mut buf = vec![0u32; bytes / 4 + 64];
                    let bytes_buf: &mut [u8] = bytemuck::cast_slice_mut(&mut buf[..]);
                    let mut got = vec![0i8; tq * dm];
                    attention(&ex, &l, &x, &mut got, &mut Arena::new(bytes_buf)).unwrap();
                    assert_eq!(
                        got, want,
                        "int8 {kind} parts {parts} shape {tq} {nk} {dm} {heads}"
                    );
                    let mut gotf = vec![0f32; tq * dm];
                    attention(&ex, &cfg, &xf, &mut gotf, &mut Arena::new(bytes_buf)).unwrap();
                    let gb: Vec<u32> = gotf.iter().map(|v| v.to_bits()).collect();
                    let wb: Vec<u32> = wantf.iter().map(|v| v.to_bits()).collect();
                    assert_eq!(
                        gb, wb,
                        "f32 {kind} parts {parts} shape {tq} {nk} {dm} {heads}"
                    );
                }
            }
        }
    }
}
