//! 4D-Former panoptic inference (paper §3.2, DESIGN.md §1), f32 and int8.
//!
//! Inputs: class logits `T x (C+1)` (last column = no-object), mask logits
//! `Mp` `N x T` (row-major, as the mask head `Z . Q'^T` produces them),
//! per-class thing flags, a score threshold and per-query track ids.
//!
//! Two steps:
//! 1. **Per query** (tiny, sequential): [`panoptic_queries_f32`] /
//!    [`panoptic_queries_i8`]. The query's class is the argmax
//!    ([`crate::kernels::argmax`]) of its C+1 logits (ties: lower index, so
//!    a class tying with no-object wins); its score is that class's softmax probability. A query is **dropped**
//!    when its argmax is no-object or its score is `< threshold` (a score
//!    equal to the threshold is kept). Dropped queries get class
//!    [`PANOPTIC_VOID`] and score 0.
//! 2. **Per point** (partitioned by points through the [`Executor`]):
//!    [`panoptic_points_f32`] / [`panoptic_points_i8`]. Each point takes the
//!    argmax over kept queries of `score_q * sigmoid(Mp[p, q])` (ties: lower
//!    query index). Its class is the query's class, its instance the query's
//!    track id if the class is a thing, else 0; its confidence the product;
//!    its query the winning query index. A point with no kept query, or
//!    whose products are all 0 (or NaN), is **void**: class
//!    [`PANOPTIC_VOID`] (`u16::MAX`), instance 0, confidence 0, query
//!    [`PANOPTIC_NO_QUERY`].
//!
//! Instance ids are the caller's (the tracker assigns them per query). When
//! they are only known after the point step (TAM needs the per-point query
//! assignment first), run the point step with any ids and then
//! [`panoptic_instances`], which maps the per-point query to the instance.
//! Thing track ids should be >= 1 (0 means stuff/void); they are not checked.
//!
//! # f32
//! `score = 1 / sum_j exp(l_j - max)` (the argmax class has `exp(0) = 1`):
//! bit-identical to [`crate::kernels::softmax::softmax_row_f32`] at that
//! class ([`fmath::exp`], f64 sum in index order, one rounding). Product
//! `score * fmath::sigmoid(m)` in f32. Relative errors against f64
//! (derived in `tests/panoptic.rs`): score `(C + 3) 2^-24`, product
//! `(C + 5) 2^-24`, so decisions agree with f64 except near-ties within
//! those relative margins.
//! **NaN**: a class row containing NaN (or +inf, or only -inf: the softmax
//! is NaN there) drops that query. A NaN mask logit gives a NaN product,
//! which never wins (it never compares greater); +inf gives sigmoid 1.
//!
//! # int8
//! Class logits int8 with [`QuantParams`], mask logits int8 with
//! [`QuantParams`]; all real values dequantised in f64 (`scale * (q - zp)`).
//! Prepared once ([`PanopticI8::prepare`]): the softmax multiplier
//! ([`SoftmaxParams`]), the threshold in Q1.15 and a 256-entry sigmoid
//! table in Q1.15. Hot path integer only:
//! - class = int8 argmax (exact: dequantisation is strictly monotone);
//! - score in **Q1.15** (u16, 1.0 = 32768): `e_j = exp_q31(Q5.26(l_j -
//!   max))` (Q0.31, softmax.rs), `sum` in u64, [`reciprocal`] (Q2.30
//!   mantissa + shift), `score = round_half_up(2^15 * e_best / sum)`
//!   saturated to 32768. Error (derivation at [`PanopticI8`]):
//!   `|score - 2^15 s| <= 1/2 + 2^-6` LSB for C + 1 <= 256;
//! - keep iff `score >= thr`, `thr = round(2^15 t)` (0 for t <= 0, 32769 for
//!   t > 1): agrees with f64's `s >= t` unless `|s - t| <= (1 + 2^-6) 2^-15`;
//! - sigmoid of a mask logit: table entry, **Q1.15** (u16),
//!   `round(2^15 sigmoid(x))` from f64, error <= 1/2 LSB;
//! - product `score * sigmoid` in **Q2.30** (u32, exact: `<= 2^15 * 2^15 =
//!   2^30`; even caller-made scores up to 65535 give `< 2^31`), compared
//!   exactly, ties to the lower query. Its error against `s * sigmoid`:
//!   `E_P = (1 + 2^-6) 2^-15`, so the chosen query's f64 product is within
//!   `2 E_P` of the f64 best, and a void point has an f64 best `<= E_P`;
//! - confidence **u16 Q0.16**: `min(65535, round_half_up(prod / 2^14))`
//!   (within `E_P + 2^-16` of the f64 product).

use crate::error::{check_capacity, check_index, check_len, checked_mul, Error, Result};
use crate::exec::{split_range, Executor, MAX_PARTS};
use crate::fixedpoint::QuantParams;
use crate::fmath;
use crate::kernels::argmax::{argmax_f32, argmax_i8};
use crate::kernels::softmax::{exp_q31, reciprocal, SoftmaxParams};
use core::ops::Range;

/// Class of a dropped query and of a void point.
pub const PANOPTIC_VOID: u16 = u16::MAX;
/// Query index of a void point.
pub const PANOPTIC_NO_QUERY: u16 = u16::MAX;
/// Most semantic classes C (C + 1 <= 256 keeps the int8 score bound and
/// leaves [`PANOPTIC_VOID`] free).
pub const PANOPTIC_MAX_CLASSES: usize = 255;
/// Most queries T (indices fit in u16 below [`PANOPTIC_NO_QUERY`]).
pub const PANOPTIC_MAX_QUERIES: usize = u16::MAX as usize;
/// 1.0 in the Q1.15 score and sigmoid formats.
pub const PANOPTIC_ONE_Q15: u32 = 1 << 15;

fn check_classes(classes: usize) -> Result<()> {
    check_capacity("panoptic.classes", PANOPTIC_MAX_CLASSES, classes)
}

fn check_queries(queries: usize) -> Result<()> {
    check_capacity("panoptic.queries", PANOPTIC_MAX_QUERIES, queries)
}

/// Shapes of the per-query step; returns T.
fn check_query_step(
    logits_len: usize,
    classes: usize,
    class_len: usize,
    score_len: usize,
) -> Result<usize> {
    check_classes(classes)?;
    let t = class_len;
    check_queries(t)?;
    check_len("panoptic.query_score", t, score_len)?;
    check_len(
        "panoptic.class_logits",
        checked_mul("panoptic.class_logits", t, classes + 1)?,
        logits_len,
    )?;
    Ok(t)
}

// ---------------------------------------------------------------------------
// Per-query step
// ---------------------------------------------------------------------------

/// The element policy of the one per-query loop: which class rows can
/// hold a query, the score of the argmax class, and whether it passes the
/// threshold.
trait QueryPolicy {
    /// Class-logit element.
    type Logit: Copy;
    /// Query score (f32, or Q1.15 in u16).
    type Score: Copy;
    /// The score of a dropped query: 0.
    const DROPPED: Self::Score;
    /// Argmax (index, value) of a non-empty row, lower index on ties.
    fn argmax(row: &[Self::Logit]) -> Result<(usize, Self::Logit)>;
    /// Whether the row can hold a query at all (f32: no NaN).
    fn valid(_row: &[Self::Logit]) -> bool {
        true
    }
    /// The softmax probability of the argmax class, whose logit is `max`,
    /// or `None` when it does not pass the threshold.
    fn kept_score(&self, row: &[Self::Logit], max: Self::Logit) -> Option<Self::Score>;
}

/// f32: scores as `softmax_row_f32`, kept iff `score >= threshold`.
struct QueriesF32 {
    threshold: f32,
}

impl QueryPolicy for QueriesF32 {
    type Logit = f32;
    type Score = f32;
    const DROPPED: f32 = 0.0;
    fn argmax(row: &[f32]) -> Result<(usize, f32)> {
        argmax_f32(row)
    }
    fn valid(row: &[f32]) -> bool {
        !row.iter().any(|v| v.is_nan())
    }
    fn kept_score(&self, row: &[f32], max: f32) -> Option<f32> {
        // As softmax_row_f32: f64 sum of the f32 exp(v - max) in index
        // order; the best class's exp is exp(0) = 1, divided in f64 and
        // rounded once. +inf in the row makes it NaN.
        let mut sum = 0.0f64;
        for &v in row {
            sum += fmath::exp(v - max) as f64;
        }
        let score = (1.0 / sum) as f32;
        // NaN never passes.
        (score >= self.threshold).then_some(score)
    }
}

/// The one per-query loop; returns the number of kept queries.
fn panoptic_queries<P: QueryPolicy>(
    policy: &P,
    class_logits: &[P::Logit],
    classes: usize,
    query_class: &mut [u16],
    query_score: &mut [P::Score],
) -> Result<usize> {
    let t = check_query_step(
        class_logits.len(),
        classes,
        query_class.len(),
        query_score.len(),
    )?;
    if t == 0 {
        return Ok(0);
    }
    let cols = classes + 1;
    let mut kept = 0;
    for ((row, qc), qs) in class_logits
        .chunks_exact(cols)
        .zip(query_class.iter_mut())
        .zip(query_score.iter_mut())
    {
        *qc = PANOPTIC_VOID;
        *qs = P::DROPPED;
        if !P::valid(row) {
            continue;
        }
        // cols >= 1: the row is never empty.
        let (best, max) = P::argmax(row)?;
        if best >= classes {
            continue; // no-object (or an all -inf f32 row, whose score is NaN)
        }
        if let Some(score) = policy.kept_score(row, max) {
            *qc = best as u16; // best < classes <= 255
            *qs = score;
            kept += 1;
        }
    }
    Ok(kept)
}

/// f32 per-query step. `class_logits`: `T x (classes + 1)`, T =
/// `query_class.len()`. Writes each query's class (or [`PANOPTIC_VOID`])
/// and score (0 when dropped); returns the number of kept queries.
///
/// Errors: `InvalidParameter("panoptic.threshold")` for a non-finite
/// threshold; `CapacityExceeded("panoptic.classes" | "panoptic.queries")`;
/// `ShapeMismatch("panoptic.query_score" | "panoptic.class_logits")`.
/// NaN logits: see the module docs (the query is dropped).
pub fn panoptic_queries_f32(
    class_logits: &[f32],
    classes: usize,
    threshold: f32,
    query_class: &mut [u16],
    query_score: &mut [f32],
) -> Result<usize> {
    if !threshold.is_finite() {
        return Err(Error::InvalidParameter {
            what: "panoptic.threshold",
            reason: "must be finite",
        });
    }
    panoptic_queries(
        &QueriesF32 { threshold },
        class_logits,
        classes,
        query_class,
        query_score,
    )
}

/// One-time parameters of the int8 panoptic inference.
///
/// Score error (LSB = 2^-15), for C + 1 <= 256 logits with differences
/// `x_j = scale (q_j - max) <= 0`:
/// - Q5.26 conversion of `x_j` (Requant, one rounding + Q0.31 multiplier):
///   `|dx| <= 2^-27 + 2^-31 |x_j| <= 3 * 2^-27` for |x_j| <= 32 (larger
///   differences saturate at -32, whose exp is < 3e-5 LSB of Q0.31), so
///   each `e_j` is off by a relative `2.3e-8`;
/// - exp_q31: <= 3 LSB of Q0.31 absolute (+3e-5 for the clamp), so the
///   sum (>= 1.0, since the argmax term is `exp(0)`) is off by a relative
///   `2.3e-8 + 256 * 3.01 * 2^-31 < 3.9e-7`;
/// - reciprocal: 2^-27 relative; `e_best = 2^31 - 1`: 2^-31 relative;
/// - so `2^15 e_best / sum` is within `2^15 * 4e-7 = 0.013 < 2^-6` LSB of
///   `2^15 s` before the final rounding (1/2 LSB); saturation at 32768 only
///   moves towards `2^15 s <= 2^15`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct PanopticI8 {
    /// Class-logit difference -> Q5.26 (softmax.rs).
    pub softmax: SoftmaxParams,
    /// Threshold in Q1.15: keep iff `score_q15 >= threshold_q15`.
    pub threshold_q15: u32,
    /// `sigmoid_q15[q + 128] = round(2^15 sigmoid(mask_scale (q - zp)))`.
    pub sigmoid_q15: [u16; 256],
}

impl PanopticI8 {
    /// Prepares the integer parameters from the class-logit and mask-logit
    /// quantisation and the score threshold (finite; `<= 0` keeps every
    /// non-no-object query, `> 1` drops all).
    ///
    /// Errors: `InvalidParameter("panoptic.threshold")`; bad [`QuantParams`]
    /// (`QuantParams::new`); a class-logit scale >= 16 (`softmax.input_scale`).
    pub fn prepare(class_q: QuantParams, mask_q: QuantParams, threshold: f32) -> Result<Self> {
        if !threshold.is_finite() {
            return Err(Error::InvalidParameter {
                what: "panoptic.threshold",
                reason: "must be finite",
            });
        }
        let softmax = SoftmaxParams::for_i8(class_q)?;
        let mq = QuantParams::new(mask_q.scale, mask_q.zero_point)?;
        let one = PANOPTIC_ONE_Q15 as f64;
        let t = threshold as f64;
        let threshold_q15 = if t <= 0.0 {
            0
        } else if t > 1.0 {
            PANOPTIC_ONE_Q15 + 1
        } else {
            // t * 2^15 + 1/2 in [0.5, 32768.5]: floor is round half up.
            ((t * one + 0.5) as u32).min(PANOPTIC_ONE_Q15)
        };
        let mut sigmoid_q15 = [0u16; 256];
        for (i, s) in sigmoid_q15.iter_mut().enumerate() {
            let x = mq.scale as f64 * (i as f64 - 128.0 - mq.zero_point as f64);
            let sig = 1.0 / (1.0 + fmath::exp64(-x));
            // sig in [0, 1]: sig * 2^15 + 1/2 in [0.5, 32768.5].
            *s = ((sig * one + 0.5) as u32).min(PANOPTIC_ONE_Q15) as u16;
        }
        Ok(PanopticI8 {
            softmax,
            threshold_q15,
            sigmoid_q15,
        })
    }
}

/// int8 per-query step (see the module docs): class logits `T x (classes +
/// 1)` at the `class_q` given to [`PanopticI8::prepare`]; scores in Q1.15
/// (0 when dropped). Returns the number of kept queries. Errors as
/// [`panoptic_queries_f32`] (without the threshold check, done at prepare).
pub fn panoptic_queries_i8(
    params: &PanopticI8,
    class_logits: &[i8],
    classes: usize,
    query_class: &mut [u16],
    query_score: &mut [u16],
) -> Result<usize> {
    panoptic_queries(params, class_logits, classes, query_class, query_score)
}

impl QueryPolicy for PanopticI8 {
    type Logit = i8;
    type Score = u16;
    const DROPPED: u16 = 0;
    fn argmax(row: &[i8]) -> Result<(usize, i8)> {
        argmax_i8(row)
    }
    fn kept_score(&self, row: &[i8], max: i8) -> Option<u16> {
        let rq = self.softmax.diff_to_q5_26;
        // diff in [-255, 0]: Requant::apply equals softmax.rs's conversion
        // (|diff| < 2^31), result Q5.26. Sum of <= 256 Q0.31 values < 2^39.
        let mut sum = 0u64;
        for &v in row {
            sum += exp_q31(rq.apply(v as i32 - max as i32)) as u64;
        }
        // sum >= exp_q31(0) = 2^31 - 1, so the reciprocal exists and its
        // shift = bitlen(sum) + 30 >= 61.
        let rc = reciprocal(sum);
        // e_best = exp_q31(0) = 2^31 - 1 (Q0.31); times the Q2.30 mantissa
        // (<= 2^31 + 2): < 2^62 + 2^32.
        let e_best = exp_q31(0) as u64;
        let prod = e_best * rc.mantissa as u64;
        // 2^15 e / sum = prod * 2^(15 - shift); sh >= 46.
        // sh = shift - 15 in [46, 55] (sum in [2^31 - 1, 2^39)); the clamp
        // only guards the shift amount. prod + 2^(sh-1) < 2^63 + 2^62.
        let sh = rc.shift.saturating_sub(15).clamp(1, 63);
        let score = (prod + (1u64 << (sh - 1))) >> sh;
        let score = score.min(PANOPTIC_ONE_Q15 as u64) as u32;
        // score <= 32768 fits u16.
        (score >= self.threshold_q15).then_some(score as u16)
    }
}

// ---------------------------------------------------------------------------
// Per-point step
// ---------------------------------------------------------------------------

/// Per-point outputs (each `N` long): class ([`PANOPTIC_VOID`] for void),
/// instance (0 for stuff and void), confidence (f32 product, or u16 Q0.16
/// for int8) and the winning query ([`PANOPTIC_NO_QUERY`] for void).
pub struct PanopticPoints<'a, C> {
    /// Semantic class per point.
    pub class: &'a mut [u16],
    /// Instance (track id) per point, 0 for stuff and void.
    pub instance: &'a mut [u32],
    /// Confidence per point.
    pub confidence: &'a mut [C],
    /// Winning query per point.
    pub query: &'a mut [u16],
}

/// The per-point step's inputs: the mask logits (`points x T`), each
/// query's class and score (from the per-query step), which classes are
/// things, and each query's track id.
#[derive(Clone, Copy, Debug)]
pub struct PanopticPointsIn<'a, T, S> {
    /// Mask logits.
    pub mask_logits: &'a [T],
    /// Number of points.
    pub points: usize,
    /// Class per query.
    pub query_class: &'a [u16],
    /// Score per query.
    pub query_score: &'a [S],
    /// Per class: whether it is a thing.
    pub is_thing: &'a [bool],
    /// Track id per query.
    pub track_ids: &'a [u32],
}

struct PointPart<'a, C> {
    rows: Range<usize>,
    class: &'a mut [u16],
    instance: &'a mut [u32],
    confidence: &'a mut [C],
    query: &'a mut [u16],
}

fn split_off<'a, T>(rest: &mut &'a mut [T], n: usize) -> &'a mut [T] {
    let take = n.min(rest.len());
    let (a, b) = core::mem::take(rest).split_at_mut(take);
    *rest = b;
    a
}

/// Splits the four outputs by points into parts and runs `task` on each.
fn run_point_parts<E, C, F>(exec: &E, n: usize, out: PanopticPoints<'_, C>, task: F)
where
    E: Executor,
    C: Send,
    F: Fn(&mut PointPart<'_, C>) + Sync,
{
    let parts = exec.part_count(n);
    let mut list: heapless::Vec<PointPart<'_, C>, MAX_PARTS> = heapless::Vec::new();
    let (mut c, mut i, mut f, mut q) = (out.class, out.instance, out.confidence, out.query);
    for k in 0..parts {
        let r = split_range(n, parts, k);
        let len = r.len();
        // parts <= MAX_PARTS: the push cannot fail.
        let _ = list.push(PointPart {
            rows: r,
            class: split_off(&mut c, len),
            instance: split_off(&mut i, len),
            confidence: split_off(&mut f, len),
            query: split_off(&mut q, len),
        });
    }
    exec.run(&mut list, task);
}

/// Shapes and query-table contents of the point step; returns T.
#[allow(clippy::too_many_arguments)]
fn check_point_step<C>(
    mask_len: usize,
    points: usize,
    query_class: &[u16],
    score_len: usize,
    is_thing: &[bool],
    track_len: usize,
    out: &PanopticPoints<'_, C>,
) -> Result<usize> {
    let t = query_class.len();
    check_queries(t)?;
    check_classes(is_thing.len())?;
    check_len("panoptic.query_score", t, score_len)?;
    check_len("panoptic.track_ids", t, track_len)?;
    check_len(
        "panoptic.mask_logits",
        checked_mul("panoptic.mask_logits", points, t)?,
        mask_len,
    )?;
    check_len("panoptic.out.class", points, out.class.len())?;
    check_len("panoptic.out.instance", points, out.instance.len())?;
    check_len("panoptic.out.confidence", points, out.confidence.len())?;
    check_len("panoptic.out.query", points, out.query.len())?;
    check_query_classes(query_class, is_thing.len())?;
    Ok(t)
}

fn check_query_classes(query_class: &[u16], classes: usize) -> Result<()> {
    for (q, &c) in query_class.iter().enumerate() {
        if c != PANOPTIC_VOID {
            check_index("panoptic.query_class", q, c as usize, classes)?;
        }
    }
    Ok(())
}

/// Instance of a point won by query `q` with class `c` (both checked).
#[inline(always)]
fn instance_of(c: u16, q: usize, is_thing: &[bool], track_ids: &[u32]) -> u32 {
    if is_thing.get(c as usize).copied().unwrap_or(false) {
        track_ids.get(q).copied().unwrap_or(0)
    } else {
        0
    }
}

/// The element policy of the one point loop: a kept query's product for
/// a point (`score x sigmoid(mask logit)`), compared strictly (ties keep
/// the lower query; 0, and in f32 NaN, never win), and the confidence the
/// winner's product gives.
trait PointPolicy: Sync {
    /// Mask-logit element.
    type Mask: Copy + Sync;
    /// Query score.
    type Score: Copy + Sync;
    /// Product (f32, or Q2.30 in u32).
    type Product: Copy + PartialOrd;
    /// Confidence output.
    type Conf: Copy + Send;
    /// The product a query must beat: 0.
    const ZERO: Self::Product;
    /// The confidence of a void point: 0.
    const VOID: Self::Conf;
    /// `score x sigmoid(m)`.
    fn product(&self, m: Self::Mask, score: Self::Score) -> Self::Product;
    /// The winning product as a confidence.
    fn confidence(&self, best: Self::Product) -> Self::Conf;
}

/// f32: `s * fmath::sigmoid(m)` in f32, the confidence is the product.
struct PointsF32;

impl PointPolicy for PointsF32 {
    type Mask = f32;
    type Score = f32;
    type Product = f32;
    type Conf = f32;
    const ZERO: f32 = 0.0;
    const VOID: f32 = 0.0;
    #[inline(always)]
    fn product(&self, m: f32, score: f32) -> f32 {
        score * fmath::sigmoid(m)
    }
    #[inline(always)]
    fn confidence(&self, best: f32) -> f32 {
        best
    }
}

impl PointPolicy for PanopticI8 {
    type Mask = i8;
    type Score = u16;
    type Product = u32;
    type Conf = u16;
    const ZERO: u32 = 0;
    const VOID: u16 = 0;
    #[inline(always)]
    fn product(&self, m: i8, score: u16) -> u32 {
        // Q2.30; <= 65535 * 32768 < 2^31 for any u16 score.
        score as u32 * self.sigmoid_q15[(m as i32 + 128) as usize] as u32
    }
    #[inline(always)]
    fn confidence(&self, best: u32) -> u16 {
        // Q2.30 -> Q0.16, round half up, saturate (best < 2^31).
        ((best + (1 << 13)) >> 14).min(u16::MAX as u32) as u16
    }
}

/// The one point loop: points split through `exec`, each taking the
/// strict argmax of its kept queries' products.
fn panoptic_points<E: Executor, P: PointPolicy>(
    exec: &E,
    policy: &P,
    x: PanopticPointsIn<'_, P::Mask, P::Score>,
    out: PanopticPoints<'_, P::Conf>,
) -> Result<()> {
    let PanopticPointsIn {
        mask_logits,
        points,
        query_class,
        query_score,
        is_thing,
        track_ids,
    } = x;
    let t = check_point_step(
        mask_logits.len(),
        points,
        query_class,
        query_score.len(),
        is_thing,
        track_ids.len(),
        &out,
    )?;
    if points == 0 {
        return Ok(());
    }
    run_point_parts(exec, points, out, |part| {
        for (j, p) in part.rows.clone().enumerate() {
            // p < points and mask_logits.len() == points * t.
            let row = &mask_logits[p * t..(p + 1) * t];
            let mut best = usize::MAX;
            let mut best_v = P::ZERO;
            for (q, ((&m, &c), &s)) in row.iter().zip(query_class).zip(query_score).enumerate() {
                if c == PANOPTIC_VOID {
                    continue;
                }
                let v = policy.product(m, s);
                // Strict: ties keep the lower query; NaN and 0 never win.
                if v > best_v {
                    best = q;
                    best_v = v;
                }
            }
            let (cls, inst, conf, qi) = match query_class.get(best) {
                Some(&c) => (
                    c,
                    instance_of(c, best, is_thing, track_ids),
                    policy.confidence(best_v),
                    best as u16,
                ),
                None => (PANOPTIC_VOID, 0, P::VOID, PANOPTIC_NO_QUERY),
            };
            part.class[j] = cls;
            part.instance[j] = inst;
            part.confidence[j] = conf;
            part.query[j] = qi;
        }
    });
    Ok(())
}

/// f32 per-point step (see the module docs). `x.mask_logits`: `points x T`
/// with T = `query_class.len()`; `query_class` / `query_score` from
/// [`panoptic_queries_f32`]; `is_thing`: one flag per class (its length is
/// C); `track_ids`: one per query. Points are split through `exec`.
///
/// Errors: `CapacityExceeded("panoptic.queries" | "panoptic.classes")`;
/// `ShapeMismatch` naming `panoptic.query_score`, `panoptic.track_ids`,
/// `panoptic.mask_logits` or `panoptic.out.*`;
/// `OutOfRange("panoptic.query_class")` for a query class that is neither
/// void nor `< C`. `points == 0` is Ok. NaN: never wins.
pub fn panoptic_points_f32<E: Executor>(
    exec: &E,
    x: PanopticPointsIn<'_, f32, f32>,
    out: PanopticPoints<'_, f32>,
) -> Result<()> {
    panoptic_points(exec, &PointsF32, x, out)
}

/// int8 per-point step (see the module docs): `mask_logits` int8 at the
/// `mask_q` given to [`PanopticI8::prepare`], scores Q1.15 from
/// [`panoptic_queries_i8`], confidence u16 Q0.16. Errors as
/// [`panoptic_points_f32`].
pub fn panoptic_points_i8<E: Executor>(
    exec: &E,
    params: &PanopticI8,
    x: PanopticPointsIn<'_, i8, u16>,
    out: PanopticPoints<'_, u16>,
) -> Result<()> {
    panoptic_points(exec, params, x, out)
}

/// Maps each point's winning query to its instance: `track_ids[q]` if the
/// query's class is a thing, else 0 (and 0 for [`PANOPTIC_NO_QUERY`]). For
/// ids known only after tracking. Points split through `exec`.
///
/// Errors: `ShapeMismatch("panoptic.track_ids" | "panoptic.out.instance")`;
/// `OutOfRange("panoptic.query_class")` as in the point step;
/// `OutOfRange("panoptic.point_query")` for a query index `>= T` that is
/// not [`PANOPTIC_NO_QUERY`].
pub fn panoptic_instances<E: Executor>(
    exec: &E,
    point_query: &[u16],
    query_class: &[u16],
    is_thing: &[bool],
    track_ids: &[u32],
    instance: &mut [u32],
) -> Result<()> {
    let t = query_class.len();
    check_queries(t)?;
    check_classes(is_thing.len())?;
    check_len("panoptic.track_ids", t, track_ids.len())?;
    check_len("panoptic.out.instance", point_query.len(), instance.len())?;
    check_query_classes(query_class, is_thing.len())?;
    for (i, &q) in point_query.iter().enumerate() {
        if q != PANOPTIC_NO_QUERY {
            check_index("panoptic.point_query", i, q as usize, t)?;
        }
    }
    let n = point_query.len();
    if n == 0 {
        return Ok(());
    }
    let mut no_scratch: [u8; 0] = [];
    crate::exec::for_each_row_part(exec, n, 1, instance, &mut no_scratch, 0, |part| {
        for (o, p) in part.out.iter_mut().zip(part.rows.clone()) {
            let q = point_query[p] as usize;
            *o = match query_class.get(q) {
                Some(&c) if c != PANOPTIC_VOID => instance_of(c, q, is_thing, track_ids),
                _ => 0,
            };
        }
    });
    Ok(())
}
