//! Tracking logic of the TAM: enc64 encodings vs f64 references, mask IoU vs
//! a HashMap count, the thresholded Hungarian vs brute force, and the memory
//! bank (association, new ids, expiry, capacity, a hand-built sequence).
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use fourd_core::arena::{Arena, ARENA_ALIGN};
use fourd_core::track::encode::{centroid_omega, gap_omega, CENTROID_FREQS};
use fourd_core::track::{
    assign_max, assign_scratch_bytes, enc64_centroid, enc64_gap, mask_iou, mask_iou_scratch_bytes,
    pair_feature_len, pair_features, PairSide, SharedScan, TrackBank, TrackBankConfig, Tracklets,
    ENC_DIM, NO_TRACKLET, UNMATCHED,
};
use fourd_core::Error;
use fourd_testkit::rng::Rng;
use proptest::prelude::*;
use std::collections::HashMap;
use std::f64::consts::PI;

/// A buffer whose slice `[pad..pad + n]` starts ARENA_ALIGN-aligned, so an
/// arena over it has exactly `n` bytes.
struct Buf(Vec<u8>, usize, usize);
impl Buf {
    fn new(n: usize) -> Self {
        let v = vec![0u8; n + ARENA_ALIGN];
        let pad = v.as_ptr().align_offset(ARENA_ALIGN);
        Buf(v, pad, n)
    }
    fn arena(&mut self) -> Arena<'_> {
        let (p, n) = (self.1, self.2);
        Arena::new(&mut self.0[p..p + n])
    }
}

/// The two sides of a TAM pair.
fn sides<'q>(ca: [f32; 3], cb: [f32; 3], qa: &'q [f32], qb: &'q [f32]) -> [PairSide<'q>; 2] {
    [
        PairSide {
            centroid: ca,
            query: qa,
        },
        PairSide {
            centroid: cb,
            query: qb,
        },
    ]
}

/// The shared scan of `prev_ids` and `cur_tracklets`.
fn scan<'a>(prev_ids: &'a [u32], cur_tracklets: &'a [u32]) -> SharedScan<'a> {
    SharedScan {
        prev_ids,
        cur_tracklets,
    }
}

// ---------------------------------------------------------------- enc64

/// Bound vs the f64 reference: one f32 rounding of a value in [-1, 1]
/// (<= 2^-25) plus sin_cos64's error (~1e-15) and the omega difference
/// (exp64 vs powf, ~1e-15 relative, times |arg| <= 1e4) -> 1e-10 covers it.
const ENC_TOL: f64 = 1.0 / (1u64 << 25) as f64 + 1e-10;

fn gap_ref(g: f64) -> Vec<f64> {
    let mut out = vec![0.0; 64];
    for k in 0..32 {
        let w = PI * 32f64.powf(-(k as f64) / 31.0);
        out[k] = (w * g).sin();
        out[32 + k] = (w * g).cos();
    }
    out
}

fn centroid_ref(c: [f32; 3]) -> Vec<f64> {
    let mut out = vec![0.0; 64];
    let mut o = 0;
    for (a, &kf) in [11usize, 11, 10].iter().enumerate() {
        for k in 0..kf {
            let w = 2.0 * PI / (0.5 * 2f64.powi(k as i32));
            out[o + k] = (w * c[a] as f64).sin();
            out[o + kf + k] = (w * c[a] as f64).cos();
        }
        o += 2 * kf;
    }
    out
}

#[test]
fn enc_frequencies_are_the_documented_ones() {
    assert_eq!(CENTROID_FREQS, [11, 11, 10]);
    assert!((gap_omega(0) - PI).abs() < 1e-15);
    assert!((gap_omega(31) - PI / 32.0).abs() < 1e-15);
    assert_eq!(centroid_omega(0), 4.0 * PI);
    assert_eq!(centroid_omega(10), 4.0 * PI / 1024.0);
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(256))]

    #[test]
    fn enc_gap_matches_f64_reference(g in prop_oneof![(0u32..=40).prop_map(|x| x as f32), -1e4f32..1e4]) {
        let mut e = [0.0f32; ENC_DIM];
        enc64_gap(g, &mut e);
        let r = gap_ref(g as f64);
        for k in 0..64 {
            prop_assert!((-1.0..=1.0).contains(&e[k]));
            prop_assert!((e[k] as f64 - r[k]).abs() <= ENC_TOL, "dim {} {} vs {}", k, e[k], r[k]);
        }
    }

    #[test]
    fn enc_centroid_matches_f64_reference(c in prop::array::uniform3(-1000f32..1000.0)) {
        let mut e = [0.0f32; ENC_DIM];
        enc64_centroid(c, &mut e);
        let r = centroid_ref(c);
        for k in 0..64 {
            prop_assert!((-1.0..=1.0).contains(&e[k]));
            prop_assert!((e[k] as f64 - r[k]).abs() <= ENC_TOL, "dim {} {} vs {}", k, e[k], r[k]);
        }
    }

    /// Distinct centroids in the injective range, differing by >= 1e-3 m on
    /// some axis, have encodings whose L-inf distance is at least
    /// chord/sqrt2 - 2 roundings at that axis's longest wavelength L (512 or
    /// 256 m): (sin, cos) lie on the unit circle an arc 2 pi delta / L apart,
    /// chord = 2 sin(pi delta / L) >= 2 sin(pi 1e-3 / 512) = 1.227e-5 for
    /// 1e-3 <= delta <= L - 2 (inputs kept 1 m inside [-L/2, L/2)); L-inf >=
    /// chord / sqrt 2 = 8.68e-6, minus 2 x 2^-25 -> 8.6e-6.
    #[test]
    fn enc_centroid_distinct_inputs_distinct_encodings(
        a in (-255f32..255.0, -255f32..255.0, -127f32..127.0),
        b in (-255f32..255.0, -255f32..255.0, -127f32..127.0),
        axis in 0usize..3,
        near in any::<bool>(),
    ) {
        let a = [a.0, a.1, a.2];
        let mut b = [b.0, b.1, b.2];
        if near {
            // Also probe tiny separations: b = a + 1e-3 on one axis.
            b = a;
            b[axis] = a[axis] + 1e-3 * if a[axis] > 0.0 { -1.0 } else { 1.0 };
        }
        let (mut ea, mut eb) = ([0.0f32; 64], [0.0f32; 64]);
        enc64_centroid(a, &mut ea);
        enc64_centroid(b, &mut eb);
        let offs = [0usize, 22, 44];
        for ax in 0..3 {
            if ((a[ax] as f64) - (b[ax] as f64)).abs() >= 0.999e-3 {
                let o = offs[ax];
                let w = 2 * CENTROID_FREQS[ax];
                let linf = (o..o + w).map(|k| (ea[k] - eb[k]).abs()).fold(0.0f32, f32::max);
                prop_assert!(linf >= 8.6e-6, "axis {} linf {}", ax, linf);
            }
        }
    }
}

/// Integer gaps 0..=32 are pairwise distinct: at the 64-frame wavelength the
/// chord is >= 2 sin(pi / 64) = 0.098, so L-inf >= 0.0694.
#[test]
fn enc_gap_distinct_gaps_distinct_encodings() {
    let enc: Vec<[f32; 64]> = (0..=32)
        .map(|g| {
            let mut e = [0.0f32; 64];
            enc64_gap(g as f32, &mut e);
            e
        })
        .collect();
    for a in 0..enc.len() {
        for b in 0..a {
            let linf = (0..64)
                .map(|k| (enc[a][k] - enc[b][k]).abs())
                .fold(0.0f32, f32::max);
            assert!(linf >= 0.0694, "gaps {a} {b}: {linf}");
        }
    }
}

#[test]
fn enc_nan_propagates() {
    let mut e = [0.0f32; 64];
    enc64_gap(f32::NAN, &mut e);
    assert!(e.iter().all(|x| x.is_nan()));
    enc64_centroid([0.0, f32::INFINITY, 0.0], &mut e);
    assert!(e[..22].iter().all(|x| !x.is_nan()));
    assert!(e[22..44].iter().all(|x| x.is_nan()));
    assert!(e[44..].iter().all(|x| !x.is_nan()));
}

#[test]
fn pair_features_layout_and_errors() {
    let d = 5;
    assert_eq!(pair_feature_len(d), 64 + 64 + 5 + 5 + 64 + 1);
    let qa: Vec<f32> = (0..d).map(|i| i as f32).collect();
    let qb: Vec<f32> = (0..d).map(|i| 10.0 + i as f32).collect();
    let (ca, cb) = ([1.0, -2.0, 0.5], [3.0, 4.0, -1.0]);
    let mut row = vec![f32::NAN; pair_feature_len(d)];
    pair_features(sides(ca, cb, &qa, &qb), 3.0, 0.25, &mut row).unwrap();
    let mut e = [0.0f32; 64];
    enc64_centroid(ca, &mut e);
    assert_eq!(&row[..64], &e);
    enc64_centroid(cb, &mut e);
    assert_eq!(&row[64..128], &e);
    assert_eq!(&row[128..133], &qa[..]);
    assert_eq!(&row[133..138], &qb[..]);
    enc64_gap(3.0, &mut e);
    assert_eq!(&row[138..202], &e);
    assert_eq!(row[202], 0.25);
    assert_eq!(
        pair_features(sides(ca, cb, &qa, &qb[..4]), 1.0, 0.0, &mut row),
        Err(Error::ShapeMismatch {
            what: "tam.query_b",
            expected: 5,
            got: 4
        })
    );
    assert_eq!(
        pair_features(sides(ca, cb, &qa, &qb), 1.0, 0.0, &mut row[..202]),
        Err(Error::ShapeMismatch {
            what: "tam.pair_row",
            expected: 203,
            got: 202
        })
    );
    // d = 0 works.
    let mut row0 = vec![0.0; pair_feature_len(0)];
    pair_features(sides(ca, cb, &[], &[]), 1.0, 1.0, &mut row0).unwrap();
    assert_eq!(row0[192], 1.0);
}

// ---------------------------------------------------------------- IoU

fn iou_ref(prev: &[u32], cur: &[u32], rows: &[u32], n_cols: usize) -> Vec<f32> {
    let mut inter: HashMap<(u32, u32), u64> = HashMap::new();
    let mut area_t: HashMap<u32, u64> = HashMap::new();
    let mut area_c: HashMap<u32, u64> = HashMap::new();
    for (&a, &b) in prev.iter().zip(cur) {
        *inter.entry((a, b)).or_default() += 1;
        *area_t.entry(a).or_default() += 1;
        *area_c.entry(b).or_default() += 1;
    }
    let mut out = vec![0.0; rows.len() * n_cols];
    for (i, &r) in rows.iter().enumerate() {
        for c in 0..n_cols {
            let it = *inter.get(&(r, c as u32)).unwrap_or(&0);
            let u = area_t.get(&r).unwrap_or(&0) + area_c.get(&(c as u32)).unwrap_or(&0) - it;
            out[i * n_cols + c] = if u == 0 {
                0.0
            } else {
                (it as f64 / u as f64) as f32
            };
        }
    }
    out
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(128))]

    #[test]
    fn mask_iou_matches_hashmap(seed in any::<u64>(), n_pts in 0usize..3000, n_cols in 0usize..12, n_ids in 0u32..20) {
        let mut rng = Rng::new(seed);
        // Rows: a random ascending subset of 1..=n_ids.
        let rows: Vec<u32> = (1..=n_ids).filter(|_| rng.unit() < 0.6).collect();
        let prev: Vec<u32> = (0..n_pts).map(|_| rng.range_i64(0, n_ids as i64 + 3) as u32).collect();
        let cur: Vec<u32> = (0..n_pts)
            .map(|_| {
                let t = rng.range_i64(0, n_cols as i64) as u32;
                if t as usize == n_cols { NO_TRACKLET } else { t }
            })
            .collect();
        let mut buf = Buf::new(mask_iou_scratch_bytes(rows.len(), n_cols));
        let mut out = vec![f32::NAN; rows.len() * n_cols];
        mask_iou(scan(&prev, &cur), &rows, n_cols, &mut out, &mut buf.arena()).unwrap();
        prop_assert_eq!(out, iou_ref(&prev, &cur, &rows, n_cols));
    }
}

#[test]
fn mask_iou_bad_input_and_scratch() {
    let prev = [1u32, 1, 2, 0];
    let cur = [0u32, 1, 1, NO_TRACKLET];
    let rows = [1u32, 2];
    let need = mask_iou_scratch_bytes(2, 2);
    assert_eq!(need, 3 * 3 * 4);
    let mut out = [0.0f32; 4];
    let mut ok = Buf::new(need);
    mask_iou(scan(&prev, &cur), &rows, 2, &mut out, &mut ok.arena()).unwrap();
    // track 1 = {0,1}, track 2 = {2}; tracklet 0 = {0}, tracklet 1 = {1,2}.
    assert_eq!(out, [0.5, 1.0 / 3.0, 0.0, 0.5]);
    let mut small = Buf::new(need - 1);
    assert!(matches!(
        mask_iou(scan(&prev, &cur), &rows, 2, &mut out, &mut small.arena()),
        Err(Error::ArenaTooSmall { .. })
    ));
    let mut a = ok.arena();
    assert_eq!(
        mask_iou(scan(&prev, &cur[..3]), &rows, 2, &mut out, &mut a),
        Err(Error::ShapeMismatch {
            what: "mask_iou.cur_tracklets",
            expected: 4,
            got: 3
        })
    );
    assert_eq!(
        mask_iou(scan(&prev, &cur), &rows, 2, &mut out[..3], &mut a),
        Err(Error::ShapeMismatch {
            what: "mask_iou.iou",
            expected: 4,
            got: 3
        })
    );
    assert_eq!(
        mask_iou(scan(&prev, &[0, 2, 0, 0]), &rows, 2, &mut out, &mut a),
        Err(Error::OutOfRange {
            what: "mask_iou.cur_tracklets",
            index: 1,
            value: 2,
            min: 0,
            max: 1
        })
    );
    for bad in [[2u32, 1], [0, 1], [1, 1]] {
        assert!(matches!(
            mask_iou(scan(&prev, &cur), &bad, 2, &mut out, &mut a),
            Err(Error::InvalidParameter {
                what: "mask_iou.row_ids",
                ..
            })
        ));
    }
    // Empty points / rows / columns.
    mask_iou(scan(&[], &[]), &rows, 2, &mut out, &mut a).unwrap();
    assert_eq!(out, [0.0; 4]);
    mask_iou(scan(&prev, &[NO_TRACKLET; 4]), &rows, 0, &mut [], &mut a).unwrap();
    mask_iou(scan(&prev, &cur), &[], 2, &mut [], &mut a).unwrap();
}

// ---------------------------------------------------------------- Hungarian

/// Best total gain sum (s - thr) over partial matchings using only pairs
/// with s >= thr (NaN excluded), by enumeration.
fn brute(s: &[f32], r: usize, c: usize, thr: f32) -> f64 {
    fn rec(s: &[f32], r: usize, c: usize, thr: f32, i: usize, used: &mut Vec<bool>) -> f64 {
        if i == r {
            return 0.0;
        }
        let mut best = rec(s, r, c, thr, i + 1, used);
        for j in 0..c {
            let v = s[i * c + j];
            if !used[j] && v >= thr {
                used[j] = true;
                best = best.max(v as f64 - thr as f64 + rec(s, r, c, thr, i + 1, used));
                used[j] = false;
            }
        }
        best
    }
    rec(s, r, c, thr, 0, &mut vec![false; c])
}

/// Checks validity (columns used once, only pairs >= thr) and returns the
/// gain of the assignment in f64.
fn gain(s: &[f32], r: usize, c: usize, thr: f32, a: &[u32], matched: usize) -> f64 {
    let mut used = vec![false; c];
    let mut g = 0.0;
    let mut m = 0;
    for i in 0..r {
        if a[i] == UNMATCHED {
            continue;
        }
        let j = a[i] as usize;
        assert!(j < c && !used[j], "column {j} reused or out of range");
        used[j] = true;
        let v = s[i * c + j];
        assert!(v >= thr, "matched a pair below threshold: {v} < {thr}");
        g += v as f64 - thr as f64;
        m += 1;
    }
    assert_eq!(m, matched);
    g
}

fn run_assign(s: &[f32], r: usize, c: usize, thr: f32) -> (Vec<u32>, usize) {
    let mut buf = Buf::new(assign_scratch_bytes(r, c));
    let mut a = vec![7u32; r];
    let m = assign_max(s, (r, c), thr, &mut a, &mut buf.arena()).unwrap();
    (a, m)
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(256))]

    /// Tolerance: potentials are f32 sums bounded by (R + C) max|cost| <= 12;
    /// each of the <= R (C + R + 1) R <= 468 updates on a path rounds by
    /// <= 12 x 2^-24, so the found gain is optimal within 468 x 7.2e-7 =
    /// 3.4e-4 at worst; 1e-3 leaves no room for a wrong (suboptimal by a
    /// whole pair) answer with scores this spread.
    #[test]
    fn hungarian_matches_brute_force(seed in any::<u64>(), r in 0usize..=6, c in 0usize..=6, nan in any::<bool>()) {
        let mut rng = Rng::new(seed);
        let thr = rng.uniform(-0.5, 0.5);
        let mut s = rng.vec_f32(r * c, -1.0, 1.0);
        if nan && !s.is_empty() {
            for _ in 0..2 {
                let k = rng.range_i64(0, s.len() as i64 - 1) as usize;
                s[k] = f32::NAN;
            }
        }
        let (a, m) = run_assign(&s, r, c, thr);
        let g = gain(&s, r, c, thr, &a, m);
        let best = brute(&s, r, c, thr);
        prop_assert!(g >= best - 1e-3 && g <= best + 1e-9, "gain {} best {}", g, best);
    }

    /// Scores on the grid {0, 0.25, ..., 1} with threshold 0.5: every sum the
    /// algorithm forms is exact in f32, so the gain equals the brute-force
    /// optimum exactly despite many ties, and two runs agree.
    #[test]
    fn hungarian_ties_exact_and_deterministic(seed in any::<u64>(), r in 0usize..=6, c in 0usize..=6) {
        let mut rng = Rng::new(seed);
        let s: Vec<f32> = (0..r * c).map(|_| rng.range_i64(0, 4) as f32 * 0.25).collect();
        let (a, m) = run_assign(&s, r, c, 0.5);
        prop_assert_eq!(gain(&s, r, c, 0.5, &a, m), brute(&s, r, c, 0.5));
        prop_assert_eq!(run_assign(&s, r, c, 0.5), (a, m));
    }
}

#[test]
fn hungarian_tie_rule_lower_columns_first() {
    // All equal: rows take columns in index order (documented tie rule).
    let s = vec![1.0f32; 3 * 4];
    assert_eq!(run_assign(&s, 3, 4, 0.0), (vec![0, 1, 2], 3));
    // Two equal choices for row 0: the lower column.
    assert_eq!(run_assign(&[0.9, 0.9], 1, 2, 0.5), (vec![0], 1));
    // Exactly at the threshold is matchable.
    assert_eq!(run_assign(&[0.5], 1, 1, 0.5), (vec![0], 1));
}

#[test]
fn hungarian_special_cases() {
    // Global optimum differs from greedy: greedy takes 0.9 and gets 0.9 + 0.1.
    assert_eq!(
        run_assign(&[0.9, 0.8, 0.8, 0.1], 2, 2, 0.0),
        (vec![1, 0], 2)
    );
    // All below the threshold.
    assert_eq!(
        run_assign(&[0.1, 0.2, 0.3, 0.4], 2, 2, 0.5),
        (vec![UNMATCHED; 2], 0)
    );
    // Threshold makes leaving a row unmatched better than a weak pair:
    // [0.9 0.6; 0.85 0.2], thr 0.5 -> (0,1)+(1,0) = 0.1 + 0.35 = 0.45 > 0.4.
    assert_eq!(
        run_assign(&[0.9, 0.6, 0.85, 0.2], 2, 2, 0.5),
        (vec![1, 0], 2)
    );
    // ... and with thr 0.65 row 0 -> 0 alone (0.25) beats (0,1) infeasible.
    assert_eq!(
        run_assign(&[0.9, 0.6, 0.85, 0.2], 2, 2, 0.65),
        (vec![0, UNMATCHED], 1)
    );
    // NaN is never matched, even when it is the only option.
    assert_eq!(
        run_assign(&[f32::NAN, 0.7], 2, 1, 0.0),
        (vec![UNMATCHED, 0], 1)
    );
    // -inf scores are fine (never matched).
    assert_eq!(
        run_assign(&[f32::NEG_INFINITY, 1.0], 1, 2, 0.0),
        (vec![1], 1)
    );
    // Empty both ways and rectangular both ways.
    assert_eq!(run_assign(&[], 0, 5, 0.0), (vec![], 0));
    assert_eq!(run_assign(&[], 3, 0, 0.0), (vec![UNMATCHED; 3], 0));
    assert_eq!(run_assign(&[], 0, 0, 0.0), (vec![], 0));
    assert_eq!(
        run_assign(&[0.1, 0.9, 0.5, 0.3, 0.2, 0.8], 3, 2, 0.0),
        (vec![1, 0, UNMATCHED], 2)
    );
    assert_eq!(
        run_assign(&[0.1, 0.9, 0.5, 0.3, 0.2, 0.8], 2, 3, 0.0),
        (vec![1, 2], 2)
    );
}

#[test]
fn hungarian_errors_and_exact_scratch() {
    let need = assign_scratch_bytes(2, 3);
    let s = [0.5f32; 6];
    let mut a = [0u32; 2];
    let mut ok = Buf::new(need);
    assert_eq!(assign_max(&s, (2, 3), 0.0, &mut a, &mut ok.arena()), Ok(2));
    let mut small = Buf::new(need - 1);
    let mut untouched = [9u32; 2];
    assert!(matches!(
        assign_max(&s, (2, 3), 0.0, &mut untouched, &mut small.arena()),
        Err(Error::ArenaTooSmall { .. })
    ));
    assert_eq!(untouched, [9, 9]);
    let mut ar = ok.arena();
    assert_eq!(
        assign_max(&s[..5], (2, 3), 0.0, &mut a, &mut ar),
        Err(Error::ShapeMismatch {
            what: "assign.scores",
            expected: 6,
            got: 5
        })
    );
    assert_eq!(
        assign_max(&s, (2, 3), 0.0, &mut a[..1], &mut ar),
        Err(Error::ShapeMismatch {
            what: "assign.row_to_col",
            expected: 2,
            got: 1
        })
    );
    for thr in [f32::NAN, f32::INFINITY, 2e18] {
        assert!(matches!(
            assign_max(&s, (2, 3), thr, &mut a, &mut ar),
            Err(Error::InvalidParameter {
                what: "assign.threshold",
                ..
            })
        ));
    }
    for big in [f32::INFINITY, 2e18] {
        assert!(matches!(
            assign_max(&[0.0, big], (1, 2), 0.0, &mut a[..1], &mut ar),
            Err(Error::InvalidParameter {
                what: "assign.scores",
                ..
            })
        ));
    }
    // A huge score below the threshold is not matchable, so not an error
    // (and large negative ones never are).
    assert_eq!(
        assign_max(&[-3e38, 0.5], (1, 2), 0.0, &mut a[..1], &mut ar),
        Ok(1)
    );
}

/// Full size (128 tracks x 512 tracklets): valid, at least as good as
/// greedy, deterministic.
#[test]
fn hungarian_large_beats_greedy() {
    let (r, c) = (128, 512);
    let mut rng = Rng::new(11);
    let s = rng.vec_f32(r * c, 0.0, 1.0);
    let thr = 0.9;
    let (a, m) = run_assign(&s, r, c, thr);
    let g = gain(&s, r, c, thr, &a, m);
    // Greedy: pairs by descending score.
    let mut pairs: Vec<(f32, usize, usize)> = (0..r * c)
        .filter(|&k| s[k] >= thr)
        .map(|k| (s[k], k / c, k % c))
        .collect();
    pairs.sort_by(|x, y| y.0.partial_cmp(&x.0).unwrap());
    let (mut ur, mut uc, mut gg) = (vec![false; r], vec![false; c], 0.0f64);
    for (v, i, j) in pairs {
        if !ur[i] && !uc[j] {
            ur[i] = true;
            uc[j] = true;
            gg += v as f64 - thr as f64;
        }
    }
    assert!(g >= gg - 1e-3, "hungarian {g} < greedy {gg}");
    assert_eq!(run_assign(&s, r, c, thr), (a, m));
}

// ---------------------------------------------------------------- bank

const D: usize = 4;

fn cfg(capacity: usize, max_tracklets: usize) -> TrackBankConfig {
    TrackBankConfig {
        capacity,
        max_tracklets,
        d: D,
        t_hist: 4,
        threshold: 0.5,
    }
}

/// One buffer for the bank storage and one for the per-call scratch.
struct Mem {
    store: Buf,
    scratch: Buf,
}
fn mem(c: &TrackBankConfig) -> Mem {
    Mem {
        store: Buf::new(c.storage_bytes()),
        scratch: Buf::new(c.scratch_bytes()),
    }
}

/// A fresh bank of config `$c` in its own storage (`$bank`) and the
/// per-call scratch arena (`$sc`).
macro_rules! bank {
    ($c:expr => $bank:ident, $sc:ident) => {
        let mut m = mem(&$c);
        let mut st = m.store.arena();
        let mut $bank = TrackBank::new(&mut st, $c).unwrap();
        let mut $sc = m.scratch.arena();
    };
}

fn tl<'a>(queries: &'a [f32], centroids: &'a [[f32; 3]]) -> Tracklets<'a> {
    Tracklets { queries, centroids }
}

fn tracklets_of(q: &[f32], c: &[[f32; 3]]) -> (Vec<f32>, Vec<[f32; 3]>) {
    (q.to_vec(), c.to_vec())
}

/// `n` tracklets whose query j is e_{j mod D} * (j + 1) and centroid (j, 0, 0).
fn simple(n: usize) -> (Vec<f32>, Vec<[f32; 3]>) {
    let mut q = vec![0.0; n * D];
    for j in 0..n {
        q[j * D + j % D] = j as f32 + 1.0;
    }
    tracklets_of(
        &q,
        &(0..n).map(|j| [j as f32, 0.0, 0.0]).collect::<Vec<_>>(),
    )
}

#[test]
fn bank_association_new_ids_and_updates() {
    let c = cfg(8, 4);
    bank!(c => bank, sc);
    let (q, ce) = simple(3);
    let t = tl(&q, &ce);
    let mut ids = [0u32; 3];
    let sum = bank.step(0, &t, &[], &mut ids, &mut sc).unwrap();
    assert_eq!(ids, [1, 2, 3]);
    assert_eq!(
        (sum.matched, sum.new, sum.expired, sum.tracks),
        (0, 3, 0, 3)
    );
    // Frame 1: tracklet 0 <- track 3, 1 <- track 1, 2 unmatched (below
    // threshold everywhere), 3 <- track 2.
    let (q1, c1) = simple(4);
    let t1 = tl(&q1, &c1);
    #[rustfmt::skip]
    let s = [
        0.1, 0.9, 0.4, 0.2,
        0.3, 0.2, 0.1, 0.8,
        0.7, 0.6, 0.45, 0.1,
    ];
    let mut ids = [0u32; 4];
    let sum = bank.step(1, &t1, &s, &mut ids, &mut sc).unwrap();
    assert_eq!(ids, [3, 1, 4, 2]);
    assert_eq!(
        (sum.matched, sum.new, sum.expired, sum.tracks),
        (3, 1, 0, 4)
    );
    let tr: Vec<_> = bank
        .tracks()
        .map(|t| (t.id, t.centroid[0], t.last_frame))
        .collect();
    assert_eq!(tr, [(1, 1.0, 1), (2, 3.0, 1), (3, 0.0, 1), (4, 2.0, 1)]);
    assert_eq!(bank.track(0).unwrap().query, &q1[D..2 * D]);
    assert!(bank.track(4).is_none());
    assert_eq!(bank.next_id(), 5);
}

#[test]
fn bank_expiry_after_t_hist_and_ids_never_reused() {
    let c = cfg(8, 2);
    bank!(c => bank, sc);
    let (q, ce) = simple(1);
    let one = tl(&q, &ce);
    let none = tl(&[], &[]);
    let mut id = [0u32; 1];
    bank.step(10, &one, &[], &mut id, &mut sc).unwrap();
    assert_eq!(id, [1]);
    // Absent at 11, 12, 13: kept (gap 1..3 < 4).
    for f in 11..=13 {
        let s = bank.step(f, &none, &[], &mut [], &mut sc).unwrap();
        assert_eq!((s.tracks, s.expired), (1, 0));
        assert!(bank.is_live(0, f + 1));
    }
    // At 14 (gap 4 = T_hist) it is still matchable (checked on the twin
    // below) ...
    assert!(bank.is_live(0, 14) && !bank.is_live(0, 15));
    let mut bank2_ids = [0u32; 1];
    let s = bank.step(14, &none, &[], &mut [], &mut sc).unwrap();
    // ... but unmatched at 14 it can never match again: dropped.
    assert_eq!((s.tracks, s.expired), (0, 1));
    bank.step(15, &one, &[], &mut bank2_ids, &mut sc).unwrap();
    assert_eq!(bank2_ids, [2], "ids are never reused");

    // Twin: coming back exactly at gap T_hist keeps the id; a gap of
    // T_hist + 1 (frames skipped) makes the row non-live.
    bank.reset();
    bank.step(0, &one, &[], &mut id, &mut sc).unwrap();
    assert_eq!(id, [1], "reset restarts ids at 1");
    bank.step(4, &one, &[0.9], &mut id, &mut sc).unwrap();
    assert_eq!(id, [1]);
    let s = bank.step(9, &one, &[0.99], &mut id, &mut sc).unwrap();
    assert_eq!(id, [2], "gap 5 > T_hist: not live, new id");
    assert_eq!((s.matched, s.new, s.expired, s.tracks), (0, 1, 1, 1));
}

#[test]
fn bank_capacity_errors_leave_bank_unchanged() {
    let c = cfg(2, 3);
    bank!(c => bank, sc);
    let (q, ce) = simple(3);
    let three = tl(&q, &ce);
    let mut ids = [0u32; 3];
    assert_eq!(
        bank.step(0, &three, &[], &mut ids, &mut sc),
        Err(Error::CapacityExceeded {
            what: "track_bank.tracks",
            capacity: 2,
            requested: 3
        })
    );
    assert_eq!(
        (bank.len(), bank.next_id(), bank.last_step_frame()),
        (0, 1, None)
    );
    let two = tl(&q[..2 * D], &ce[..2]);
    bank.step(0, &two, &[], &mut ids[..2], &mut sc).unwrap();
    assert_eq!(&ids[..2], &[1, 2]);
    // 2 matched + 1 new = 3 > 2.
    let s = [0.9, 0.0, 0.0, 0.0, 0.9, 0.0];
    let before: Vec<_> = bank.tracks().map(|t| (t.id, t.last_frame)).collect();
    assert_eq!(
        bank.step(1, &three, &s, &mut ids, &mut sc),
        Err(Error::CapacityExceeded {
            what: "track_bank.tracks",
            capacity: 2,
            requested: 3
        })
    );
    assert_eq!(
        bank.tracks()
            .map(|t| (t.id, t.last_frame))
            .collect::<Vec<_>>(),
        before
    );
    assert_eq!(bank.last_step_frame(), Some(0));
    // The same frame works with two tracklets, both matched.
    bank.step(1, &two, &[0.9, 0.0, 0.0, 0.9], &mut ids[..2], &mut sc)
        .unwrap();
    assert_eq!(&ids[..2], &[1, 2]);
    // Too many tracklets for max_tracklets.
    let (q4, c4) = simple(4);
    let four = tl(&q4, &c4);
    assert_eq!(
        bank.step(2, &four, &[0.0; 8], &mut [0; 4], &mut sc),
        Err(Error::CapacityExceeded {
            what: "track_bank.tracklets",
            capacity: 3,
            requested: 4
        })
    );
    // safe_capacity = T_hist x max_tracklets never overflows: 3 new
    // tracklets per frame, never matched, for 20 frames.
    let cs = cfg(TrackBankConfig::safe_capacity(3, 4), 3);
    assert_eq!(cs.capacity, 12);
    let mut m2 = mem(&cs);
    let mut st2 = m2.store.arena();
    let mut b2 = TrackBank::new(&mut st2, cs).unwrap();
    let mut sc2 = m2.scratch.arena();
    for f in 0..20u64 {
        let s = vec![0.0; b2.len() * 3];
        b2.step(f, &three, &s, &mut ids, &mut sc2).unwrap();
        assert_eq!(ids, [1 + 3 * f as u32, 2 + 3 * f as u32, 3 + 3 * f as u32]);
        assert!(b2.len() <= 12);
    }
    assert_eq!(b2.len(), 12);
}

#[test]
fn bank_bad_input() {
    let c = cfg(4, 2);
    bank!(c => bank, sc);
    let (q, ce) = simple(2);
    let t = tl(&q, &ce);
    let mut ids = [0u32; 2];
    bank.step(5, &t, &[], &mut ids, &mut sc).unwrap();
    for f in [4, 5] {
        assert!(matches!(
            bank.step(f, &t, &[0.0; 4], &mut ids, &mut sc),
            Err(Error::InvalidParameter {
                what: "track_bank.frame",
                ..
            })
        ));
    }
    assert_eq!(
        bank.step(6, &t, &[0.0; 3], &mut ids, &mut sc),
        Err(Error::ShapeMismatch {
            what: "track_bank.scores",
            expected: 4,
            got: 3
        })
    );
    assert_eq!(
        bank.step(6, &t, &[0.0; 4], &mut ids[..1], &mut sc),
        Err(Error::ShapeMismatch {
            what: "track_bank.ids",
            expected: 2,
            got: 1
        })
    );
    let bad_q = tl(&q[..7], &ce);
    assert_eq!(
        bank.step(6, &bad_q, &[0.0; 4], &mut ids, &mut sc),
        Err(Error::ShapeMismatch {
            what: "track_bank.tracklet_queries",
            expected: 8,
            got: 7
        })
    );
    let nan_c = [[0.0, 0.0, 0.0], [f32::NAN, 0.0, 0.0]];
    assert_eq!(
        bank.step(6, &tl(&q, &nan_c), &[0.0; 4], &mut ids, &mut sc),
        Err(Error::NonFinite {
            what: "track_bank.tracklet_centroids",
            index: 1
        })
    );
    let mut q_inf = q.clone();
    q_inf[5] = f32::INFINITY;
    assert_eq!(
        bank.step(6, &tl(&q_inf, &ce), &[0.0; 4], &mut ids, &mut sc),
        Err(Error::NonFinite {
            what: "track_bank.tracklet_queries",
            index: 5
        })
    );
    assert!(matches!(
        bank.step(6, &t, &[f32::INFINITY, 0.0, 0.0, 0.0], &mut ids, &mut sc),
        Err(Error::InvalidParameter {
            what: "assign.scores",
            ..
        })
    ));
    // NaN scores are just never matched.
    bank.step(6, &t, &[f32::NAN, 0.0, 0.0, 0.9], &mut ids, &mut sc)
        .unwrap();
    assert_eq!(ids, [3, 2]);
    // Config errors and exact storage / scratch sizes.
    let mut tiny = Buf::new(64);
    for bad in [
        TrackBankConfig { t_hist: 0, ..c },
        TrackBankConfig {
            threshold: f32::NAN,
            ..c
        },
    ] {
        assert!(matches!(
            TrackBank::new(&mut tiny.arena(), bad),
            Err(Error::InvalidParameter { .. })
        ));
    }
    let mut exact = Buf::new(c.storage_bytes());
    assert!(TrackBank::new(&mut exact.arena(), c).is_ok());
    let mut short = Buf::new(c.storage_bytes() - 1);
    assert!(matches!(
        TrackBank::new(&mut short.arena(), c),
        Err(Error::ArenaTooSmall { .. })
    ));
    // Exact step scratch at full size (len = capacity, n = max_tracklets).
    let mut m2 = mem(&c);
    let mut st2 = m2.store.arena();
    let mut full = TrackBank::new(&mut st2, c).unwrap();
    let mut sc2 = m2.scratch.arena();
    full.step(0, &t, &[], &mut ids, &mut sc2).unwrap();
    full.step(1, &t, &[0.0; 4], &mut ids, &mut sc2).unwrap();
    assert_eq!(full.len(), 4);
    let s = [0.9, 0.0, 0.0, 0.9, 0.0, 0.0, 0.0, 0.0];
    let mut s_short = Buf::new(c.step_scratch_bytes() - 1);
    assert!(matches!(
        full.step(2, &t, &s, &mut ids, &mut s_short.arena()),
        Err(Error::ArenaTooSmall { .. })
    ));
    assert_eq!(full.last_step_frame(), Some(1));
    let mut s_ok = Buf::new(c.step_scratch_bytes());
    full.step(2, &t, &s, &mut ids, &mut s_ok.arena()).unwrap();
    assert_eq!(ids, [1, 2]);
}

#[test]
fn bank_mask_iou_shared_frame_only() {
    let c = cfg(8, 3);
    bank!(c => bank, sc);
    let (q, ce) = simple(2);
    let t = tl(&q, &ce);
    let mut ids = [0u32; 2];
    bank.step(0, &t, &[], &mut ids, &mut sc).unwrap(); // tracks 1, 2 at frame 0
    bank.step(1, &t, &[0.9, 0.0, 0.0, 0.0], &mut ids, &mut sc)
        .unwrap(); // 1 at frame 1, 3 new
    assert_eq!(ids, [1, 3]);
    // Scan 1 as labelled by the step at frame 1: points 0-2 -> 1, 3-4 -> 3, 5 stuff.
    let prev = [1, 1, 1, 3, 3, 0];
    let cur = [0, 0, NO_TRACKLET, 1, 0, 1];
    let mut iou = vec![f32::NAN; 3 * 2];
    bank.mask_iou(2, &prev, &cur, 2, &mut iou, &mut sc).unwrap();
    // Rows: track 1 (frame 1), track 2 (frame 0: no shared frame -> 0),
    // track 3 (frame 1). Tracklet 0 = {0,1,4}, 1 = {3,5}.
    let expect = [2.0 / 4.0, 0.0, 0.0, 0.0, 1.0 / 4.0, 1.0 / 3.0];
    for (a, b) in iou.iter().zip(expect) {
        assert_eq!(*a, b as f32);
    }
    // Frame 3 does not follow the last step (1): no shared scan, all 0.
    bank.mask_iou(3, &prev, &cur, 2, &mut iou, &mut sc).unwrap();
    assert_eq!(iou, vec![0.0; 6]);
    assert!(matches!(
        bank.mask_iou(1, &prev, &cur, 2, &mut iou, &mut sc),
        Err(Error::InvalidParameter {
            what: "track_bank.frame",
            ..
        })
    ));
    assert_eq!(
        bank.mask_iou(2, &prev, &cur, 2, &mut iou[..5], &mut sc),
        Err(Error::ShapeMismatch {
            what: "track_bank.iou",
            expected: 6,
            got: 5
        })
    );
}

#[test]
fn bank_score_pairs_skips_non_live_rows() {
    let c = cfg(8, 2);
    bank!(c => bank, sc);
    let (q, ce) = simple(2);
    let t = tl(&q, &ce);
    let mut ids = [0u32; 2];
    bank.step(0, &t, &[], &mut ids, &mut sc).unwrap();
    bank.step(3, &t, &[0.9, 0.0, 0.0, 0.0], &mut ids, &mut sc)
        .unwrap(); // 1@3, 2@0, 3@3
    let mut calls = Vec::new();
    let mut scores = vec![0.0; 6];
    // At frame 5 track 2 (gap 5) is not live.
    bank.score_pairs(
        5,
        &t,
        None,
        |row| {
            calls.push((row[pair_feature_len(D) - 1], row[128], row[128 + D]));
            Ok(1.0)
        },
        &mut scores,
        &mut sc,
    )
    .unwrap();
    assert_eq!(calls.len(), 4);
    assert_eq!(&scores[..2], &[1.0, 1.0]);
    assert!(scores[2].is_nan() && scores[3].is_nan());
    assert_eq!(&scores[4..], &[1.0, 1.0]);
    // The row carries the right gap (frame 5 - last 3 = 2).
    let mut row = vec![0.0; pair_feature_len(D)];
    bank.pair_row(5, 0, &t, 1, 0.5, &mut row).unwrap();
    let mut e = [0.0f32; 64];
    enc64_gap(2.0, &mut e);
    assert_eq!(&row[128 + 2 * D..192 + 2 * D], &e);
    assert!(matches!(
        bank.pair_row(5, 3, &t, 0, 0.0, &mut row),
        Err(Error::OutOfRange { .. })
    ));
    // Scorer errors propagate.
    let err = Error::InvalidParameter {
        what: "mlp",
        reason: "x",
    };
    assert_eq!(
        bank.score_pairs(5, &t, None, |_| Err(err), &mut scores, &mut sc),
        Err(err)
    );
}

/// A hand-built sequence through the whole per-frame flow (mask_iou ->
/// score_pairs -> step): object A is seen at frames 0-3, occluded at 4-5,
/// back at 6-7 (gap 3 <= T_hist: same id), then gone 8-12 and back at 13
/// (gap 6 > T_hist: new id); B is seen at every frame; C appears at 5.
/// The scorer reads only the pair row: 0.8 x cosine similarity of the two
/// queries (each object's query is a fixed random vector plus +-0.05 noise
/// per frame) + 0.5 x the IoU; threshold 0.5. Tracklet order alternates per
/// frame, so ids cannot follow tracklet indices by accident.
#[test]
fn bank_sequence_keeps_ids_through_occlusion() {
    let c = TrackBankConfig {
        capacity: 16,
        max_tracklets: 4,
        d: 8,
        t_hist: 4,
        threshold: 0.5,
    };
    let d = c.d;
    let run = || {
        bank!(c => bank, sc);
        let mut rng = Rng::new(5);
        let base: Vec<Vec<f32>> = (0..3).map(|_| rng.vec_f32(d, -1.0, 1.0)).collect();
        let visible = |o: usize, f: u64| match o {
            0 => f <= 3 || (6..=7).contains(&f) || f >= 13,
            1 => true,
            _ => f >= 5,
        };
        // Points of each scan: object o owns points 10o..10o+10; 30..40 stuff.
        let owner = |p: usize| if p < 30 { Some(p / 10) } else { None };
        let mut history: Vec<[Option<u32>; 3]> = Vec::new();
        let mut prev_point_ids = vec![0u32; 40];
        for f in 0..16u64 {
            // Current tracklets, in a frame-dependent order.
            let mut objs: Vec<usize> = (0..3).filter(|&o| visible(o, f)).collect();
            if f % 2 == 1 {
                objs.reverse();
            }
            let mut q = Vec::new();
            let mut ce = Vec::new();
            for &o in &objs {
                q.extend(base[o].iter().map(|x| x + rng.uniform(-0.05, 0.05)));
                ce.push([10.0 * o as f32 + f as f32, 0.0, 0.0]);
            }
            let t = tl(&q, &ce);
            // Current clip's tracklet labels on scan f-1 (object visible then).
            let cur: Vec<u32> = (0..40)
                .map(|p| match owner(p) {
                    Some(o) if f > 0 && visible(o, f - 1) => objs
                        .iter()
                        .position(|&x| x == o)
                        .map_or(NO_TRACKLET, |j| j as u32),
                    _ => NO_TRACKLET,
                })
                .collect();
            let n = objs.len();
            let mut iou = vec![0.0; bank.len() * n];
            bank.mask_iou(f, &prev_point_ids, &cur, n, &mut iou, &mut sc)
                .unwrap();
            let mut scores = vec![0.0; bank.len() * n];
            bank.score_pairs(
                f,
                &t,
                Some(&iou),
                |row| {
                    let (a, b) = (&row[128..128 + d], &row[128 + d..128 + 2 * d]);
                    let dot: f32 = a.iter().zip(b).map(|(x, y)| x * y).sum();
                    let na: f32 = a.iter().map(|x| x * x).sum::<f32>().sqrt();
                    let nb: f32 = b.iter().map(|x| x * x).sum::<f32>().sqrt();
                    Ok(dot / (na * nb) * 0.8 + 0.5 * row[192 + 2 * d])
                },
                &mut scores,
                &mut sc,
            )
            .unwrap();
            let mut ids = vec![0u32; n];
            bank.step(f, &t, &scores, &mut ids, &mut sc).unwrap();
            let mut h = [None; 3];
            for (j, &o) in objs.iter().enumerate() {
                h[o] = Some(ids[j]);
            }
            // This step's labels of scan f, for the next step's IoU.
            prev_point_ids = (0..40)
                .map(|p| owner(p).and_then(|o| h[o]).unwrap_or(0))
                .collect();
            history.push(h);
        }
        history
    };
    let h = run();
    let a0 = h[0][0].unwrap();
    let b0 = h[0][1].unwrap();
    assert_ne!(a0, b0);
    for f in [0, 1, 2, 3, 6, 7] {
        assert_eq!(h[f][0], Some(a0), "A keeps its id at frame {f}");
    }
    for f in [4, 5, 8, 9, 10, 11, 12] {
        assert_eq!(h[f][0], None);
    }
    let a_new = h[13][0].unwrap();
    assert!(a_new > a0 && a_new != b0 && Some(a_new) != h[5][2]);
    for hf in &h[13..] {
        assert_eq!(hf[0], Some(a_new));
    }
    for hf in &h {
        assert_eq!(hf[1], Some(b0), "B keeps its id");
    }
    let c0 = h[5][2].unwrap();
    assert!(c0 > b0.max(a0));
    for hf in &h[5..] {
        assert_eq!(hf[2], Some(c0));
    }
    // Deterministic: a second run gives the same ids.
    assert_eq!(run(), h);
}
