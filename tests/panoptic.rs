//! Panoptic inference: f32 and int8 against an f64 reference (decisions
//! exact except within derived margins), thing/stuff instances, dropped
//! queries, void points, ties, NaN, partition invariance, bad input.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use fourd_core::exec::Sequential;
use fourd_core::fixedpoint::QuantParams;
use fourd_core::kernels::panoptic::{
    panoptic_instances, panoptic_points_f32, panoptic_points_i8, panoptic_queries_f32,
    panoptic_queries_i8, PanopticI8, PanopticPoints, PanopticPointsIn, PANOPTIC_NO_QUERY,
    PANOPTIC_VOID,
};
use fourd_core::kernels::softmax::softmax_row_f32;
use fourd_core::Error;
use fourd_testkit::rng::Rng;
use proptest::prelude::*;

const Q15: f64 = 32768.0;

// ---------------------------------------------------------------------------
// Bounds (derivations in core/src/kernels/panoptic.rs)
// ---------------------------------------------------------------------------

/// f32 score relative error: exp rounding (2^-24 of the sum), the f32
/// rounding of each `l - max` (`sum_j e_j |x_j| 2^-24 <= (C+1)/e 2^-24 <=
/// (C+1) 2^-24`), the f64 sum of C+1 terms (`C 2^-53`, inside the slack),
/// the f64 division rounded once to f32 (2^-24): `(C + 3) 2^-24` (first
/// order; the 1e-12 slack covers second order and the f64 sum).
fn eps_score_f32(c: usize) -> f64 {
    (c + 3) as f64 * 2f64.powi(-24) + 1e-12
}
/// f32 product relative error: score + sigmoid rounding + product rounding.
fn eps_prod_f32(c: usize) -> f64 {
    (c + 5) as f64 * 2f64.powi(-24) + 1e-12
}
/// int8 score error against f64 (units of 1): 1/2 LSB rounding + < 2^-6 LSB.
const I8_SCORE_ERR: f64 = (0.5 + 1.0 / 64.0) / Q15;
/// int8 keep decision margin: score error + 1/2 LSB threshold rounding.
const I8_KEEP_MARGIN: f64 = (1.0 + 1.0 / 64.0) / Q15;
/// int8 product error `E_P`: score error + 1/2 LSB sigmoid table rounding.
const I8_PROD_ERR: f64 = (1.0 + 1.0 / 64.0) / Q15 + 1e-12;

// ---------------------------------------------------------------------------
// f64 reference
// ---------------------------------------------------------------------------

/// Per query: argmax of the C+1 logits (lower index on ties) and the
/// softmax probability of that argmax.
fn ref_queries(logits: &[f64], t: usize, c: usize) -> Vec<(usize, f64)> {
    (0..t)
        .map(|q| {
            let row = &logits[q * (c + 1)..(q + 1) * (c + 1)];
            let mut best = 0;
            for j in 1..row.len() {
                if row[j] > row[best] {
                    best = j;
                }
            }
            let m = row[best];
            let sum: f64 = row.iter().map(|v| (v - m).exp()).sum();
            (best, 1.0 / sum)
        })
        .collect()
}

fn sigmoid64(x: f64) -> f64 {
    1.0 / (1.0 + (-x).exp())
}

struct Case {
    t: usize,
    c: usize,
    n: usize,
    is_thing: Vec<bool>,
    track: Vec<u32>,
}

fn random_case(rng: &mut Rng, t: usize, c: usize, n: usize) -> Case {
    Case {
        t,
        c,
        n,
        is_thing: (0..c).map(|_| rng.next_u64() & 1 == 1).collect(),
        track: (0..t as u32).map(|q| 100 + q).collect(),
    }
}

/// Checks the per-query step against the reference; returns nothing, the
/// kernel's kept set is `qclass != VOID`.
fn check_queries(
    refq: &[(usize, f64)],
    c: usize,
    thr: f64,
    qclass: &[u16],
    qscore: &[f64],
    margin: f64,
    score_err: impl Fn(f64) -> f64,
) -> Result<(), TestCaseError> {
    for (q, &(arg, s)) in refq.iter().enumerate() {
        let want_keep = arg < c && s >= thr;
        let kept = qclass[q] != PANOPTIC_VOID;
        if kept != want_keep {
            // Only near the threshold (the class argmax itself is exact).
            prop_assert!(arg < c, "q {}: no-object query kept", q);
            prop_assert!(
                (s - thr).abs() <= margin,
                "q {}: keep {} vs f64 {} (score {}, thr {})",
                q,
                kept,
                want_keep,
                s,
                thr
            );
        }
        if kept {
            prop_assert_eq!(qclass[q] as usize, arg);
            prop_assert!(
                (qscore[q] - s).abs() <= score_err(s),
                "q {}: score {} vs {}",
                q,
                qscore[q],
                s
            );
        } else {
            prop_assert_eq!(qscore[q], 0.0);
        }
    }
    Ok(())
}

/// Checks the per-point outputs: the winner's f64 product is within
/// `choose_margin(best)` of the best f64 product over the kernel's kept
/// queries; void only if that best is `<= void_max`; class / instance from
/// the winner; confidence within `conf_err(P)` of the winner's f64 product.
#[allow(clippy::too_many_arguments)]
fn check_points(
    case: &Case,
    prod64: &dyn Fn(usize, usize) -> f64,
    qclass: &[u16],
    cls: &[u16],
    inst: &[u32],
    conf: &[f64],
    qry: &[u16],
    choose_margin: &dyn Fn(f64) -> f64,
    void_max: f64,
    conf_err: &dyn Fn(f64) -> f64,
) -> Result<(), TestCaseError> {
    for p in 0..case.n {
        let kept: Vec<usize> = (0..case.t)
            .filter(|&q| qclass[q] != PANOPTIC_VOID)
            .collect();
        let best = kept.iter().map(|&q| prod64(p, q)).fold(0.0f64, f64::max);
        if qry[p] == PANOPTIC_NO_QUERY {
            prop_assert!(best <= void_max, "p {}: void but best {}", p, best);
            prop_assert_eq!(cls[p], PANOPTIC_VOID);
            prop_assert_eq!(inst[p], 0);
            prop_assert_eq!(conf[p], 0.0);
        } else {
            let q = qry[p] as usize;
            prop_assert!(q < case.t && qclass[q] != PANOPTIC_VOID);
            let pq = prod64(p, q);
            prop_assert!(
                pq >= best - choose_margin(best),
                "p {}: chose q {} ({}) but best {}",
                p,
                q,
                pq,
                best
            );
            prop_assert_eq!(cls[p], qclass[q]);
            let want_inst = if case.is_thing[qclass[q] as usize] {
                case.track[q]
            } else {
                0
            };
            prop_assert_eq!(inst[p], want_inst);
            prop_assert!(
                (conf[p] - pq).abs() <= conf_err(pq),
                "p {}: conf {} vs {}",
                p,
                conf[p],
                pq
            );
        }
    }
    Ok(())
}

struct OutBufs<C> {
    class: Vec<u16>,
    instance: Vec<u32>,
    confidence: Vec<C>,
    query: Vec<u16>,
}

impl<C: Clone + Default> OutBufs<C> {
    fn new(n: usize) -> Self {
        OutBufs {
            class: vec![7; n],
            instance: vec![7; n],
            confidence: vec![C::default(); n],
            query: vec![7; n],
        }
    }
    fn view(&mut self) -> PanopticPoints<'_, C> {
        PanopticPoints {
            class: &mut self.class,
            instance: &mut self.instance,
            confidence: &mut self.confidence,
            query: &mut self.query,
        }
    }
}

#[derive(Debug, PartialEq)]
struct Snapshot<C>(Vec<u16>, Vec<u32>, Vec<C>, Vec<u16>);

/// The point step's inputs from the per-query step's `(class, score)`.
fn inputs<'a, T, S>(
    mask_logits: &'a [T],
    points: usize,
    (query_class, query_score): (&'a [u16], &'a [S]),
    is_thing: &'a [bool],
    track_ids: &'a [u32],
) -> PanopticPointsIn<'a, T, S> {
    PanopticPointsIn {
        mask_logits,
        points,
        query_class,
        query_score,
        is_thing,
        track_ids,
    }
}

fn run_f32(
    ex: usize,
    case: &Case,
    logits: &[f32],
    masks: &[f32],
    thr: f32,
) -> (Vec<u16>, Vec<f32>, OutBufs<f32>) {
    let mut qc = vec![0u16; case.t];
    let mut qs = vec![0f32; case.t];
    panoptic_queries_f32(logits, case.c, thr, &mut qc, &mut qs).unwrap();
    let mut out = OutBufs::<f32>::new(case.n);
    let x = inputs(masks, case.n, (&qc, &qs), &case.is_thing, &case.track);
    panoptic_points_f32(&Sequential(ex), x, out.view()).unwrap();
    (qc, qs, out)
}

#[allow(clippy::too_many_arguments)]
fn run_i8(
    ex: usize,
    case: &Case,
    params: &PanopticI8,
    logits: &[i8],
    masks: &[i8],
) -> (Vec<u16>, Vec<u16>, OutBufs<u16>) {
    let mut qc = vec![0u16; case.t];
    let mut qs = vec![0u16; case.t];
    panoptic_queries_i8(params, logits, case.c, &mut qc, &mut qs).unwrap();
    let mut out = OutBufs::<u16>::new(case.n);
    let x = inputs(masks, case.n, (&qc, &qs), &case.is_thing, &case.track);
    panoptic_points_i8(&Sequential(ex), params, x, out.view()).unwrap();
    (qc, qs, out)
}

fn deq(q: QuantParams, v: i8) -> f64 {
    q.scale as f64 * (v as i32 - q.zero_point) as f64
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(160))]

    #[test]
    fn f32_matches_f64(seed in any::<u64>(), t in 1usize..12, c in 1usize..10, n in 0usize..60,
                       thr in 0.0f32..0.6, parts in 1usize..5) {
        let mut rng = Rng::new(seed);
        let case = random_case(&mut rng, t, c, n);
        let logits = rng.vec_f32(t * (c + 1), -3.0, 3.0);
        let masks = rng.vec_f32(n * t, -8.0, 8.0);
        let (qc, qs, out) = run_f32(parts, &case, &logits, &masks, thr);
        let l64: Vec<f64> = logits.iter().map(|&v| v as f64).collect();
        let refq = ref_queries(&l64, t, c);
        let qs64: Vec<f64> = qs.iter().map(|&v| v as f64).collect();
        let es = eps_score_f32(c);
        check_queries(&refq, c, thr as f64, &qc, &qs64, es, |s| es * s)?;
        let ep = eps_prod_f32(c);
        let prod = |p: usize, q: usize| refq[q].1 * sigmoid64(masks[p * t + q] as f64);
        let conf: Vec<f64> = out.confidence.iter().map(|&v| v as f64).collect();
        // Masks in [-8, 8]: no f32 product underflows, so void iff no
        // query is kept (void_max = 0).
        check_points(&case, &prod, &qc, &out.class, &out.instance, &conf, &out.query,
                     &|b| 2.0 * ep * b, 0.0, &|pq| ep * pq)?;
    }

    #[test]
    fn i8_matches_f64(seed in any::<u64>(), t in 1usize..12, c in 1usize..10, n in 0usize..60,
                      cs in 0.02f32..0.4, czp in -30i32..30, ms in 0.02f32..0.25,
                      mzp in -30i32..30, thr in 0.0f32..0.6, parts in 1usize..5) {
        let mut rng = Rng::new(seed);
        let case = random_case(&mut rng, t, c, n);
        let cq = QuantParams::new(cs, czp).unwrap();
        let mq = QuantParams::new(ms, mzp).unwrap();
        let params = PanopticI8::prepare(cq, mq, thr).unwrap();
        let logits = rng.vec_i8(t * (c + 1));
        let masks = rng.vec_i8(n * t);
        let (qc, qs, out) = run_i8(parts, &case, &params, &logits, &masks);
        let l64: Vec<f64> = logits.iter().map(|&v| deq(cq, v)).collect();
        let refq = ref_queries(&l64, t, c);
        let qs64: Vec<f64> = qs.iter().map(|&v| v as f64 / Q15).collect();
        check_queries(&refq, c, thr as f64, &qc, &qs64, I8_KEEP_MARGIN, |_| I8_SCORE_ERR)?;
        let prod = |p: usize, q: usize| refq[q].1 * sigmoid64(deq(mq, masks[p * t + q]));
        let conf: Vec<f64> = out.confidence.iter().map(|&v| v as f64 / 65536.0).collect();
        check_points(&case, &prod, &qc, &out.class, &out.instance, &conf, &out.query,
                     &|_| 2.0 * I8_PROD_ERR, I8_PROD_ERR,
                     &|_| I8_PROD_ERR + 1.0 / 65536.0)?;
    }
}

#[test]
fn f32_score_is_softmax_row() {
    let mut rng = Rng::new(3);
    for c in [1usize, 5, 16, 19] {
        let t = 20;
        let logits = rng.vec_f32(t * (c + 1), -6.0, 6.0);
        let mut qc = vec![0u16; t];
        let mut qs = vec![0f32; t];
        panoptic_queries_f32(&logits, c, -1.0, &mut qc, &mut qs).unwrap();
        for q in 0..t {
            if qc[q] != PANOPTIC_VOID {
                let mut row = logits[q * (c + 1)..(q + 1) * (c + 1)].to_vec();
                softmax_row_f32(&mut row);
                assert_eq!(qs[q].to_bits(), row[qc[q] as usize].to_bits());
            }
        }
    }
}

#[test]
fn sigmoid_table_and_threshold() {
    for (s, zp) in [(0.05f32, 0i32), (0.2, -40), (1.0, 127), (0.01, -128)] {
        let mq = QuantParams::new(s, zp).unwrap();
        let p = PanopticI8::prepare(QuantParams::new(0.1, 0).unwrap(), mq, 0.3).unwrap();
        for q in -128..=127i32 {
            let want = sigmoid64(deq(mq, q as i8)) * Q15;
            let got = p.sigmoid_q15[(q + 128) as usize] as f64;
            assert!((got - want).abs() <= 0.5, "s {s} q {q}: {got} vs {want}");
        }
        assert_eq!(p.threshold_q15, (0.3f64 * Q15).round() as u32);
    }
    let cq = QuantParams::new(0.1, 0).unwrap();
    assert_eq!(PanopticI8::prepare(cq, cq, -0.5).unwrap().threshold_q15, 0);
    assert_eq!(
        PanopticI8::prepare(cq, cq, 1.0).unwrap().threshold_q15,
        32768
    );
    assert_eq!(
        PanopticI8::prepare(cq, cq, 1.5).unwrap().threshold_q15,
        32769
    );
}

#[test]
fn i8_score_bound_with_many_classes() {
    // C + 1 = 256 (the largest allowed), flat and peaked rows, all scales.
    let c = 255;
    let mut rng = Rng::new(9);
    for &s in &[0.005f32, 0.05, 0.5, 4.0, 15.9] {
        let cq = QuantParams::new(s, 3).unwrap();
        let p = PanopticI8::prepare(cq, cq, 0.0).unwrap();
        for k in 0..8 {
            let mut logits = rng.vec_i8(c + 1);
            if k == 0 {
                logits.fill(-5); // flat: class 0 wins the tie, score 1/256
            }
            logits[c] = -128; // no-object never the argmax
            let mut qc = [0u16; 1];
            let mut qs = [0u16; 1];
            panoptic_queries_i8(&p, &logits, c, &mut qc, &mut qs).unwrap();
            let l64: Vec<f64> = logits.iter().map(|&v| deq(cq, v)).collect();
            let (arg, sc) = ref_queries(&l64, 1, c)[0];
            assert_eq!(qc[0] as usize, arg);
            let err = (qs[0] as f64 / Q15 - sc).abs();
            assert!(err <= I8_SCORE_ERR, "scale {s} k {k}: {} vs {sc}", qs[0]);
        }
    }
}

/// C = 3: class 0 thing, class 1 stuff, class 2 thing. T = 5.
fn handmade() -> (Case, Vec<f32>, Vec<f32>) {
    let case = Case {
        t: 5,
        c: 3,
        n: 5,
        is_thing: vec![true, false, true],
        track: vec![11, 12, 13, 14, 15],
    };
    #[rustfmt::skip]
    let logits = vec![
        5.0, 0.0, 0.0, 0.0, // q0: class 0 (thing), score 0.98
        0.0, 5.0, 0.0, 0.0, // q1: class 1 (stuff)
        0.0, 0.0, 0.0, 5.0, // q2: no-object -> dropped
        0.0, 0.0, 0.1, 0.0, // q3: class 2, score 0.27 < 0.4 -> dropped
        0.0, 0.0, 4.0, 4.0, // q4: class 2 ties no-object: class wins, score 0.49
    ];
    let n = -200.0; // sigmoid(-200) = 0 in f32
    #[rustfmt::skip]
    let masks = vec![
        6.0, 1.0, 9.0, 9.0, 0.0, // p0 -> q0 (q2, q3 dropped)
        1.0, 6.0, 0.0, 0.0, 0.0, // p1 -> q1
        n,   n,   9.0, 9.0, n,   // p2 -> only dropped queries -> void
        0.0, 0.0, 0.0, 0.0, 8.0, // p3 -> q4
        n,   n,   n,   n,   n,   // p4 -> all products 0 -> void
    ];
    (case, logits, masks)
}

#[test]
fn thing_stuff_dropped_and_void_f32() {
    let (case, logits, masks) = handmade();
    let (qc, qs, out) = run_f32(1, &case, &logits, &masks, 0.4);
    assert_eq!(qc, vec![0, 1, PANOPTIC_VOID, PANOPTIC_VOID, 2]);
    assert_eq!((qs[2], qs[3]), (0.0, 0.0));
    assert!(qs[4] > 0.4 && qs[4] < 0.5);
    let v = PANOPTIC_VOID;
    assert_eq!(out.class, vec![0, 1, v, 2, v]);
    assert_eq!(out.instance, vec![11, 0, 0, 15, 0]);
    assert_eq!(
        out.query,
        vec![0, 1, PANOPTIC_NO_QUERY, 4, PANOPTIC_NO_QUERY]
    );
    assert_eq!(out.confidence[2], 0.0);
    assert_eq!(out.confidence[4], 0.0);
    assert!((out.confidence[0] - qs[0] * (1.0 / (1.0 + (-6.0f32).exp()))).abs() < 1e-6);
}

#[test]
fn thing_stuff_dropped_and_void_i8() {
    let (case, logits, masks) = handmade();
    let cq = QuantParams::new(0.05, 0).unwrap();
    let mq = QuantParams::new(0.1, 0).unwrap();
    let li: Vec<i8> = logits.iter().map(|&v| cq.quantize(v)).collect();
    // -200 saturates to -128 = -12.8: sigmoid 2.8e-6 < 2^-16 -> 0 in Q1.15.
    let mi: Vec<i8> = masks.iter().map(|&v| mq.quantize(v)).collect();
    let p = PanopticI8::prepare(cq, mq, 0.4).unwrap();
    assert_eq!(p.sigmoid_q15[0], 0);
    let (qc, qs, out) = run_i8(1, &case, &p, &li, &mi);
    assert_eq!(qc, vec![0, 1, PANOPTIC_VOID, PANOPTIC_VOID, 2]);
    assert_eq!((qs[2], qs[3]), (0, 0));
    let v = PANOPTIC_VOID;
    assert_eq!(out.class, vec![0, 1, v, 2, v]);
    assert_eq!(out.instance, vec![11, 0, 0, 15, 0]);
    assert_eq!(
        out.query,
        vec![0, 1, PANOPTIC_NO_QUERY, 4, PANOPTIC_NO_QUERY]
    );
    assert_eq!((out.confidence[2], out.confidence[4]), (0, 0));
    // p0: 0.98 * sigmoid(6) = 0.9776 -> Q0.16.
    let s0 = 1.0 / (1.0 + 3.0 * (-5.0f64).exp());
    let want = s0 * sigmoid64(6.0) * 65536.0;
    assert!((out.confidence[0] as f64 - want).abs() <= 65536.0 * I8_PROD_ERR + 1.0);
}

#[test]
fn all_queries_dropped() {
    let (mut case, _, masks) = handmade();
    case.n = 5;
    // Every query's argmax is no-object.
    let logits: Vec<f32> = (0..20)
        .map(|i| if i % 4 == 3 { 2.0 } else { 0.0 })
        .collect();
    let (qc, _, out) = run_f32(2, &case, &logits, &masks, 0.0);
    assert!(qc.iter().all(|&c| c == PANOPTIC_VOID));
    assert!(out.class.iter().all(|&c| c == PANOPTIC_VOID));
    assert!(out.instance.iter().all(|&i| i == 0));
    assert!(out.confidence.iter().all(|&c| c == 0.0));
    assert!(out.query.iter().all(|&q| q == PANOPTIC_NO_QUERY));
    // Threshold above every score: also all dropped (f32 and int8).
    let (_, l2, _) = handmade();
    let (qc, _, out) = run_f32(3, &case, &l2, &masks, 0.999);
    assert!(qc.iter().all(|&c| c == PANOPTIC_VOID));
    assert!(out.class.iter().all(|&c| c == PANOPTIC_VOID));
    let cq = QuantParams::new(0.05, 0).unwrap();
    let p = PanopticI8::prepare(cq, cq, 1.5).unwrap();
    let li: Vec<i8> = l2.iter().map(|&v| cq.quantize(v)).collect();
    let mi: Vec<i8> = masks.iter().map(|&v| cq.quantize(v)).collect();
    let (qc, _, out) = run_i8(2, &case, &p, &li, &mi);
    assert!(qc.iter().all(|&c| c == PANOPTIC_VOID));
    assert!(out.query.iter().all(|&q| q == PANOPTIC_NO_QUERY));
    assert!(out.confidence.iter().all(|&c| c == 0));
}

#[test]
fn threshold_equality_keeps_and_ties_go_low() {
    let case = Case {
        t: 3,
        c: 2,
        n: 2,
        is_thing: vec![true, true],
        track: vec![1, 2, 3],
    };
    // Identical queries 0 and 1; query 2 differs.
    let logits = vec![1.0f32, 0.5, 0.0, 1.0, 0.5, 0.0, 0.0, 1.0, 0.0];
    let masks = vec![2.0f32, 2.0, -1.0, 0.0, 0.0, -5.0];
    let mut qc = [0u16; 3];
    let mut qs = [0f32; 3];
    panoptic_queries_f32(&logits, 2, 0.0, &mut qc, &mut qs).unwrap();
    let s = qs[0];
    let (qc2, _, out) = run_f32(1, &case, &logits, &masks, s);
    assert_eq!(qc2, vec![0, 0, 1], "score == threshold is kept");
    assert_eq!(out.query, vec![0, 0]); // ties -> lower query
    let (qc3, _, _) = run_f32(1, &case, &logits, &masks, f32::from_bits(s.to_bits() + 1));
    assert_eq!(qc3[0], PANOPTIC_VOID);
    assert_eq!(qc3[1], PANOPTIC_VOID);
    // int8 ties, too.
    let cq = QuantParams::new(0.1, 0).unwrap();
    let p = PanopticI8::prepare(cq, cq, 0.0).unwrap();
    let li: Vec<i8> = logits.iter().map(|&v| cq.quantize(v)).collect();
    let mi: Vec<i8> = masks.iter().map(|&v| cq.quantize(v)).collect();
    let (_, qs8, out) = run_i8(1, &case, &p, &li, &mi);
    assert_eq!(out.query, vec![0, 0]);
    let p_eq = PanopticI8 {
        threshold_q15: qs8[0] as u32,
        ..p
    };
    let (qc8, _, _) = run_i8(1, &case, &p_eq, &li, &mi);
    assert_eq!(qc8[0], 0);
    let p_gt = PanopticI8 {
        threshold_q15: qs8[0] as u32 + 1,
        ..p
    };
    let (qc8, _, _) = run_i8(1, &case, &p_gt, &li, &mi);
    assert_eq!(qc8[0], PANOPTIC_VOID);
}

#[test]
fn nan_class_rows_drop_and_nan_masks_never_win() {
    let case = Case {
        t: 5,
        c: 2,
        n: 3,
        is_thing: vec![true, false],
        track: vec![1, 2, 3, 4, 5],
    };
    let (nan, inf, ninf) = (f32::NAN, f32::INFINITY, f32::NEG_INFINITY);
    #[rustfmt::skip]
    let logits = vec![
        3.0, nan, 0.0,   // NaN anywhere -> dropped
        inf, 0.0, 0.0,   // +inf -> softmax NaN -> dropped
        ninf, ninf, ninf, // all -inf -> dropped
        ninf, 2.0, 0.0,  // -inf alone is fine: class 1 kept
        2.0, 0.0, 0.0,   // class 0 kept
    ];
    #[rustfmt::skip]
    let masks = vec![
        9.0, 9.0, 9.0, nan, 1.0, // p0: q3 NaN never wins -> q4
        0.0, 0.0, 0.0, nan, nan, // p1: all kept NaN -> void
        0.0, 0.0, 0.0, inf, 0.0, // p2: +inf mask -> sigmoid 1 -> q3
    ];
    let (qc, qs, out) = run_f32(2, &case, &logits, &masks, 0.1);
    assert_eq!(qc, vec![PANOPTIC_VOID, PANOPTIC_VOID, PANOPTIC_VOID, 1, 0]);
    assert!(qs[..3].iter().all(|&s| s == 0.0));
    assert_eq!(out.query, vec![4, PANOPTIC_NO_QUERY, 3]);
    assert_eq!(out.class, vec![0, PANOPTIC_VOID, 1]);
    assert_eq!(out.instance, vec![5, 0, 0]);
    assert_eq!(out.confidence[2], qs[3]);
}

#[test]
fn partition_invariance() {
    let mut rng = Rng::new(77);
    let (t, c, n) = (9, 6, 101);
    let case = random_case(&mut rng, t, c, n);
    let logits = rng.vec_f32(t * (c + 1), -3.0, 3.0);
    let masks = rng.vec_f32(n * t, -8.0, 8.0);
    let cq = QuantParams::new(0.05, -3).unwrap();
    let mq = QuantParams::new(0.06, 5).unwrap();
    let p = PanopticI8::prepare(cq, mq, 0.2).unwrap();
    let li = rng.vec_i8(t * (c + 1));
    let mi = rng.vec_i8(n * t);
    let snap_f = |parts| {
        let (_, _, o) = run_f32(parts, &case, &logits, &masks, 0.2);
        let bits: Vec<u32> = o.confidence.iter().map(|v| v.to_bits()).collect();
        Snapshot(o.class, o.instance, bits, o.query)
    };
    let snap_q = |parts| {
        let (_, _, o) = run_i8(parts, &case, &p, &li, &mi);
        Snapshot(o.class, o.instance, o.confidence, o.query)
    };
    let (wf, wq) = (snap_f(1), snap_q(1));
    // Non-trivial: some points kept, more than one query wins.
    assert!(wf.3.iter().filter(|&&q| q != PANOPTIC_NO_QUERY).count() > n / 2);
    assert!(wq.3.iter().filter(|&&q| q != PANOPTIC_NO_QUERY).count() > n / 2);
    for parts in [2, 3, 7] {
        assert_eq!(snap_f(parts), wf, "f32 parts {parts}");
        assert_eq!(snap_q(parts), wq, "int8 parts {parts}");
    }
    // panoptic_instances reproduces the point step's instances.
    let (qc, _, o) = run_i8(1, &case, &p, &li, &mi);
    for parts in [1, 2, 3, 7] {
        let mut inst = vec![9u32; n];
        panoptic_instances(
            &Sequential(parts),
            &o.query,
            &qc,
            &case.is_thing,
            &case.track,
            &mut inst,
        )
        .unwrap();
        assert_eq!(inst, o.instance);
    }
}

#[test]
fn instances_after_tracking() {
    let qc = [0u16, 1, PANOPTIC_VOID];
    let thing = [true, false];
    let ids = [40u32, 41, 42];
    let pq = [0u16, 1, PANOPTIC_NO_QUERY, 2, 0];
    let mut inst = [9u32; 5];
    panoptic_instances(&Sequential(2), &pq, &qc, &thing, &ids, &mut inst).unwrap();
    // Query 2 is dropped: a point claiming it gets 0.
    assert_eq!(inst, [40, 0, 0, 0, 40]);
    assert_eq!(
        panoptic_instances(&Sequential(1), &[3u16], &qc, &thing, &ids, &mut inst[..1]),
        Err(Error::OutOfRange {
            what: "panoptic.point_query",
            index: 0,
            value: 3,
            min: 0,
            max: 2
        })
    );
    assert!(matches!(
        panoptic_instances(&Sequential(1), &pq, &qc, &thing, &ids[..2], &mut inst),
        Err(Error::ShapeMismatch {
            what: "panoptic.track_ids",
            ..
        })
    ));
    assert!(matches!(
        panoptic_instances(&Sequential(1), &pq, &qc, &thing, &ids, &mut inst[..4]),
        Err(Error::ShapeMismatch {
            what: "panoptic.out.instance",
            ..
        })
    ));
    panoptic_instances(&Sequential(1), &[], &qc, &thing, &ids, &mut []).unwrap();
}

#[test]
fn bad_shapes_and_params() {
    let mut qc = [0u16; 2];
    let mut qs = [0f32; 2];
    let logits = [0.0f32; 8]; // T = 2, C = 3
    assert_eq!(
        panoptic_queries_f32(&logits[..7], 3, 0.1, &mut qc, &mut qs),
        Err(Error::ShapeMismatch {
            what: "panoptic.class_logits",
            expected: 8,
            got: 7
        })
    );
    assert_eq!(
        panoptic_queries_f32(&logits, 3, 0.1, &mut qc, &mut qs[..1]),
        Err(Error::ShapeMismatch {
            what: "panoptic.query_score",
            expected: 2,
            got: 1
        })
    );
    assert!(matches!(
        panoptic_queries_f32(&logits, 3, f32::NAN, &mut qc, &mut qs),
        Err(Error::InvalidParameter {
            what: "panoptic.threshold",
            ..
        })
    ));
    let big = vec![0.0f32; 2 * 257];
    assert_eq!(
        panoptic_queries_f32(&big, 256, 0.1, &mut qc, &mut qs),
        Err(Error::CapacityExceeded {
            what: "panoptic.classes",
            capacity: 255,
            requested: 256
        })
    );
    // Empty: no queries, C = 0 (only no-object: everything dropped).
    assert_eq!(panoptic_queries_f32(&[], 3, 0.1, &mut [], &mut []), Ok(0));
    assert_eq!(
        panoptic_queries_f32(&[1.0, 2.0], 0, 0.1, &mut qc, &mut qs),
        Ok(0)
    );

    let cq = QuantParams::new(0.1, 0).unwrap();
    let p = PanopticI8::prepare(cq, cq, 0.1).unwrap();
    let mut qs8 = [0u16; 2];
    assert_eq!(
        panoptic_queries_i8(&p, &[0i8; 9], 3, &mut qc, &mut qs8),
        Err(Error::ShapeMismatch {
            what: "panoptic.class_logits",
            expected: 8,
            got: 9
        })
    );
    assert!(matches!(
        PanopticI8::prepare(cq, cq, f32::INFINITY),
        Err(Error::InvalidParameter {
            what: "panoptic.threshold",
            ..
        })
    ));
    assert!(PanopticI8::prepare(
        QuantParams {
            scale: -1.0,
            zero_point: 0
        },
        cq,
        0.1
    )
    .is_err());
    assert!(PanopticI8::prepare(
        cq,
        QuantParams {
            scale: 0.1,
            zero_point: 300
        },
        0.1
    )
    .is_err());
    assert!(matches!(
        PanopticI8::prepare(QuantParams::new(16.0, 0).unwrap(), cq, 0.1),
        Err(Error::InvalidParameter {
            what: "softmax.input_scale",
            ..
        })
    ));

    // Point step: T = 2, C = 2, N = 3.
    let qc = [0u16, 1];
    let qsf = [0.5f32, 0.5];
    let thing = [true, false];
    let ids = [1u32, 2];
    let masks = [0.0f32; 6];
    let ex = Sequential(2);
    let mut o = OutBufs::<f32>::new(3);
    let call = |m: &[f32],
                n: usize,
                qc: &[u16],
                qs: &[f32],
                th: &[bool],
                id: &[u32],
                o: &mut OutBufs<f32>| {
        panoptic_points_f32(&ex, inputs(m, n, (qc, qs), th, id), o.view())
    };
    let sm = |what, expected, got| {
        Err(Error::ShapeMismatch {
            what,
            expected,
            got,
        })
    };
    assert_eq!(
        call(&masks[..5], 3, &qc, &qsf, &thing, &ids, &mut o),
        sm("panoptic.mask_logits", 6, 5)
    );
    assert_eq!(
        call(&masks, 3, &qc, &qsf[..1], &thing, &ids, &mut o),
        sm("panoptic.query_score", 2, 1)
    );
    assert_eq!(
        call(&masks, 3, &qc, &qsf, &thing, &ids[..1], &mut o),
        sm("panoptic.track_ids", 2, 1)
    );
    assert_eq!(
        call(&masks, 3, &[0, 2], &qsf, &thing, &ids, &mut o),
        Err(Error::OutOfRange {
            what: "panoptic.query_class",
            index: 1,
            value: 2,
            min: 0,
            max: 1
        })
    );
    // Each output one short.
    type Cut = fn(&mut OutBufs<f32>);
    let cuts: [(&str, Cut); 4] = [
        ("panoptic.out.instance", |o| o.instance.truncate(2)),
        ("panoptic.out.confidence", |o| o.confidence.truncate(2)),
        ("panoptic.out.query", |o| o.query.truncate(2)),
        ("panoptic.out.class", |o| o.class.truncate(2)),
    ];
    for (what, cut) in cuts {
        let mut short = OutBufs::<f32>::new(3);
        cut(&mut short);
        assert_eq!(
            call(&masks, 3, &qc, &qsf, &thing, &ids, &mut short),
            sm(what, 3, 2)
        );
    }
    let mut empty = OutBufs::<f32>::new(0);
    assert_eq!(call(&[], 0, &qc, &qsf, &thing, &ids, &mut empty), Ok(()));

    let mut o8 = OutBufs::<u16>::new(3);
    assert_eq!(
        panoptic_points_i8(
            &ex,
            &p,
            inputs(&[0i8; 7], 3, (&qc, &[1, 1]), &thing, &ids),
            o8.view()
        ),
        sm("panoptic.mask_logits", 6, 7)
    );
    assert_eq!(
        panoptic_points_i8(
            &ex,
            &p,
            inputs(&[0i8; 6], 3, (&[PANOPTIC_VOID, 5], &[1, 1]), &thing, &ids),
            o8.view()
        ),
        Err(Error::OutOfRange {
            what: "panoptic.query_class",
            index: 1,
            value: 5,
            min: 0,
            max: 1
        })
    );
    let mut e8 = OutBufs::<u16>::new(0);
    assert_eq!(
        panoptic_points_i8(
            &ex,
            &p,
            inputs(&[], 0, (&qc, &[1, 1]), &thing, &ids),
            e8.view()
        ),
        Ok(())
    );
}
