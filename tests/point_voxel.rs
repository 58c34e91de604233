//! Point <-> voxel kernels: scatter-mean (p2v, `kernels::scatter_mean`) and
//! trilinear interpolation (v2p, `kernels::trilinear`), f32 and int8.
//!
//! Notation used in the bounds: `u = 2^-24` (f32 unit roundoff), `gamma(k) =
//! k u / (1 - k u)`, `r = s_in / s_out`, `d = q - zp_in` (in [-255, 255]).
//!
//! Trilinear geometry in the proptests is chosen so that the f32 coordinate
//! pipeline is exact: voxel sizes are powers of two and coordinates are
//! `s x m / 256` with small integer `m`, so `p / s - 0.5`, its floor, the
//! fraction `f` and `1 - f` are exact in f32 and the kernel's corner set
//! equals the f64 reference's. The kernels' f32 weights then differ from the
//! exact ones only by the rounding of the weight arithmetic; the real-data
//! test covers arbitrary coordinates (0.1 m voxels) with its own bounds.

use fourd_core::arena::Arena;
use fourd_core::exec::{Executor, Sequential, SingleThread};
use fourd_core::fixedpoint::{requantize_i8, QuantParams, Requant};
use fourd_core::kernels::scatter_mean::{
    scatter_mean, scatter_mean_scratch_bytes, scatter_mean_scratch_len, ScatterMeanF32,
    ScatterMeanI8, VoxelPoints, MAX_POINTS_PER_VOXEL_I8, NOT_VOXELISED,
};
use fourd_core::kernels::trilinear::{
    trilinear_f32, trilinear_i8, trilinear_weights_f32, trilinear_weights_q15, TrilinearCorners,
    TrilinearCornersQ15, TrilinearI8, VoxelLookup, NO_VOXEL,
};
use fourd_core::Error;
use fourd_testkit::rng::Rng;
use proptest::prelude::*;
use std::collections::HashMap;

/// f32 unit roundoff.
const U: f64 = 1.0 / 16_777_216.0;
/// 2^-31 and 2^-16.
const P31: f64 = 1.0 / 2_147_483_648.0;
const P16: f64 = 1.0 / 65_536.0;
/// Slack for the f64 reference's own rounding: every reference value here
/// is a sum of at most a few hundred f64 terms of magnitude <= 2^9, so its
/// error is below 300 x 2^9 x 2^-52 < 1e-10; 1e-9 covers it.
const F64_SLACK: f64 = 1e-9;

fn gamma(k: usize) -> f64 {
    let k = k as f64 * U;
    k / (1.0 - k)
}

// ---------------------------------------------------------------------------
// Scatter-mean helpers
// ---------------------------------------------------------------------------

/// Random voxel indices (about 10% not voxelised).
fn random_index(rng: &mut Rng, n: usize, v: usize) -> Vec<u32> {
    (0..n)
        .map(|_| {
            if v == 0 || rng.unit() < 0.1 {
                NOT_VOXELISED
            } else {
                rng.range_i64(0, v as i64 - 1) as u32
            }
        })
        .collect()
}

/// Voxel -> points, ascending (the reference grouping).
fn groups(idx: &[u32], v: usize) -> Vec<Vec<usize>> {
    let mut g = vec![Vec::new(); v];
    for (p, &i) in idx.iter().enumerate() {
        if i != NOT_VOXELISED {
            g[i as usize].push(p);
        }
    }
    g
}

/// The documented int8 mean `sat_i8(floor(sum M 2^(shift-31) / count + 1/2)
/// + zp)`, evaluated directly in i128 (the oracle for the i64 shortcut).
fn p2v_oracle(rq: Requant, sum: i64, count: i64, zp_out: i32) -> i8 {
    let n = 31 - rq.shift;
    let num = 2 * sum as i128 * rq.multiplier as i128 + ((count as i128) << n);
    let den = (2 * count as i128) << n;
    let y = num
        .div_euclid(den)
        .clamp(i32::MIN as i128, i32::MAX as i128) as i32;
    y.saturating_add(zp_out).clamp(-128, 127) as i8
}

fn qparams(scale: f32, zp: i32) -> QuantParams {
    QuantParams::new(scale, zp).unwrap()
}

fn run_p2v_i8(
    exec: &impl Executor,
    prm: &ScatterMeanI8,
    idx: &[u32],
    v: usize,
    feats: &[i8],
    c: usize,
) -> Vec<i8> {
    let mut scratch = vec![0u32; scatter_mean_scratch_len(idx.len(), v)];
    let map = VoxelPoints::build(idx, v, &mut scratch).unwrap();
    let mut out = vec![0i8; v * c];
    scatter_mean(exec, prm, &map, feats, c, &mut out).unwrap();
    out
}

fn run_p2v_f32(exec: &impl Executor, idx: &[u32], v: usize, feats: &[f32], c: usize) -> Vec<f32> {
    let mut scratch = vec![0u32; scatter_mean_scratch_len(idx.len(), v)];
    let map = VoxelPoints::build(idx, v, &mut scratch).unwrap();
    let mut out = vec![0f32; v * c];
    scatter_mean(exec, &ScatterMeanF32, &map, feats, c, &mut out).unwrap();
    out
}

/// Checks int8 p2v outputs against f64 and the i128 oracle.
///
/// Bound (output LSBs): the kernel computes `floor(sum r' / count + 1/2)`
/// with one rounding (<= 1/2) and `r'` the Q0.31 value of `r`, `|r' - r| <=
/// r 2^-31` (mantissa in [1/2, 1) rounded to nearest 2^-31: error <= 2^-32 x
/// 2^shift <= r 2^-31), times `|sum / count| <= 255`. Saturation to int8 is
/// 1-Lipschitz, so clamping the reference keeps the bound:
/// `0.5 + 255 r 2^-31` (+ F64_SLACK).
#[allow(clippy::too_many_arguments)]
fn check_p2v_i8(
    out: &[i8],
    prm: &ScatterMeanI8,
    pin: QuantParams,
    pout: QuantParams,
    idx: &[u32],
    v: usize,
    feats: &[i8],
    c: usize,
) {
    let r = pin.scale as f64 / pout.scale as f64;
    let bound = 0.5 + 255.0 * r * P31 + F64_SLACK;
    let g = groups(idx, v);
    for (vv, pts) in g.iter().enumerate() {
        for cc in 0..c {
            let got = out[vv * c + cc];
            if pts.is_empty() {
                assert_eq!(got as i32, pout.zero_point, "empty voxel {vv}");
                continue;
            }
            let sum: i64 = pts
                .iter()
                .map(|&p| feats[p * c + cc] as i64 - pin.zero_point as i64)
                .sum();
            let count = pts.len() as i64;
            let want =
                (pout.zero_point as f64 + r * sum as f64 / count as f64).clamp(-128.0, 127.0);
            assert!(
                (got as f64 - want).abs() <= bound,
                "voxel {vv} ch {cc}: got {got}, f64 {want}, bound {bound}"
            );
            assert_eq!(
                got,
                p2v_oracle(prm.requant(), sum, count, pout.zero_point),
                "voxel {vv} ch {cc}: single-rounding rule"
            );
            if count == 1 {
                // One point: identical to plain requantisation of d.
                assert_eq!(
                    got,
                    requantize_i8(sum as i32, prm.requant(), pout.zero_point)
                );
            }
            if pin == pout {
                // Equal parameters: the mean rounded half up, no rescale.
                let m = (2 * sum + count).div_euclid(2 * count) + pout.zero_point as i64;
                assert_eq!(got as i64, m.clamp(-128, 127));
            }
        }
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(128))]

    /// int8 p2v vs f64 dequantised mean (bound in `check_p2v_i8`).
    #[test]
    fn p2v_i8_vs_f64(
        seed: u64,
        n in 0usize..300,
        v in 1usize..40,
        c in 0usize..5,
        s_in in 0.005f32..0.5,
        ratio in 0.25f32..4.0,
        zi in -128i32..=127,
        zo in -128i32..=127,
        same in any::<bool>(),
    ) {
        let mut rng = Rng::new(seed);
        let idx = random_index(&mut rng, n, v);
        let feats = rng.vec_i8(n * c);
        let pin = qparams(s_in, zi);
        let pout = if same { pin } else { qparams(s_in * ratio, zo) };
        let prm = ScatterMeanI8::new(pin, pout).unwrap();
        let out = run_p2v_i8(&SingleThread, &prm, &idx, v, &feats, c);
        check_p2v_i8(&out, &prm, pin, pout, &idx, v, &feats, c);
    }

    /// f32 p2v vs f64 mean. Bound: the f32 recursive sum of `n` terms is
    /// within `gamma(n - 1) A` of the exact sum (`A = sum |x|`), the division
    /// adds one rounding: `|out - mean| <= (gamma(n-1)(1+u) + u) A / n <=
    /// gamma(n) A / n`. Empty voxels are exactly 0.
    #[test]
    fn p2v_f32_vs_f64(seed: u64, n in 0usize..300, v in 1usize..40, c in 0usize..5) {
        let mut rng = Rng::new(seed);
        let idx = random_index(&mut rng, n, v);
        let feats = rng.vec_f32(n * c, -100.0, 100.0);
        let out = run_p2v_f32(&SingleThread, &idx, v, &feats, c);
        for (vv, pts) in groups(&idx, v).iter().enumerate() {
            for cc in 0..c {
                let got = out[vv * c + cc] as f64;
                if pts.is_empty() {
                    prop_assert_eq!(got, 0.0);
                    continue;
                }
                let xs: Vec<f64> = pts.iter().map(|&p| feats[p * c + cc] as f64).collect();
                let k = xs.len() as f64;
                let mean = xs.iter().sum::<f64>() / k;
                let a = xs.iter().map(|x| x.abs()).sum::<f64>();
                let bound = gamma(xs.len()) * a / k + F64_SLACK * 1e-3;
                prop_assert!((got - mean).abs() <= bound, "voxel {} ch {}: {} vs {}", vv, cc, got, mean);
            }
        }
    }

    /// 1, 2, 3, 7 parts give bit-identical p2v outputs (int8 and f32).
    #[test]
    fn p2v_partition_invariance(seed: u64, n in 0usize..400, v in 0usize..50, c in 0usize..4) {
        let mut rng = Rng::new(seed);
        let idx = random_index(&mut rng, n, v);
        let fi = rng.vec_i8(n * c);
        let ff = rng.vec_f32(n * c, -3.0, 3.0);
        let prm = ScatterMeanI8::new(qparams(0.05, 3), qparams(0.07, -9)).unwrap();
        let ri = run_p2v_i8(&Sequential(1), &prm, &idx, v, &fi, c);
        let rf = run_p2v_f32(&Sequential(1), &idx, v, &ff, c);
        for parts in [2, 3, 7] {
            prop_assert_eq!(&ri, &run_p2v_i8(&Sequential(parts), &prm, &idx, v, &fi, c));
            let gf = run_p2v_f32(&Sequential(parts), &idx, v, &ff, c);
            prop_assert!(rf.iter().zip(&gf).all(|(a, b)| a.to_bits() == b.to_bits()));
        }
    }
}

#[test]
fn p2v_large_count_within_bound() {
    // 100k points in 3 voxels, extreme values: the i32 sum reaches
    // ~33k x 255 and the one-step division must stay within the bound.
    let mut rng = Rng::new(7);
    let n = 100_000;
    let v = 3;
    let idx = random_index(&mut rng, n, v);
    let feats: Vec<i8> = (0..n)
        .map(|i| if i % 3 == 0 { rng.i8() } else { 127 })
        .collect();
    for (pin, pout) in [
        (qparams(0.02, -128), qparams(0.02, -128)),
        (qparams(0.02, -128), qparams(0.05, 17)),
        (qparams(0.3, 100), qparams(0.011, -5)),
    ] {
        let prm = ScatterMeanI8::new(pin, pout).unwrap();
        let out = run_p2v_i8(&SingleThread, &prm, &idx, v, &feats, 1);
        check_p2v_i8(&out, &prm, pin, pout, &idx, v, &feats, 1);
    }
}

#[test]
fn p2v_i8_points_per_voxel_limit() {
    // Exactly MAX_POINTS_PER_VOXEL_I8 points with d = 255 each: the i32 sum
    // is 8_421_504 x 255 = 2_147_483_520 <= i32::MAX (overflow checks are on
    // in the test profile, so an overflow would fail here).
    let n = MAX_POINTS_PER_VOXEL_I8;
    let mut idx = vec![0u32; n + 1];
    let feats = vec![127i8; n + 1];
    let pin = qparams(1.0, -128);
    let prm = ScatterMeanI8::new(pin, pin).unwrap();
    let mut scratch = vec![0u32; scatter_mean_scratch_len(n + 1, 1)];
    idx[n] = NOT_VOXELISED;
    {
        let map = VoxelPoints::build(&idx, 1, &mut scratch).unwrap();
        assert_eq!(map.max_count(), n);
        let mut out = [0i8; 1];
        scatter_mean(&SingleThread, &prm, &map, &feats, 1, &mut out).unwrap();
        assert_eq!(out, [127]);
    }
    // One more point in the voxel: rejected before any work, for any C.
    idx[n] = 0;
    let map = VoxelPoints::build(&idx, 1, &mut scratch).unwrap();
    for c in [0usize, 1] {
        let mut out = vec![0i8; c];
        let err = scatter_mean(
            &SingleThread,
            &prm,
            &map,
            &feats[..(n + 1) * c],
            c,
            &mut out,
        );
        assert_eq!(
            err,
            Err(Error::CapacityExceeded {
                what: "scatter_mean.points_per_voxel",
                capacity: n,
                requested: n + 1
            })
        );
    }
    // f32 has no such limit.
    let ff = vec![1.0f32; n + 1];
    let mut out = [0f32; 1];
    scatter_mean(&SingleThread, &ScatterMeanF32, &map, &ff, 1, &mut out).unwrap();
    assert_eq!(out, [1.0]);
}

#[test]
fn p2v_bad_inputs() {
    let idx = [0u32, 2, NOT_VOXELISED, 3, 1];
    let mut scratch = vec![0u32; 16];
    // Index >= V names the first offending point.
    assert_eq!(
        VoxelPoints::build(&idx, 3, &mut scratch).unwrap_err(),
        Error::OutOfRange {
            what: "scatter_mean.point_voxel",
            index: 3,
            value: 3,
            min: 0,
            max: 2
        }
    );
    assert!(matches!(
        VoxelPoints::build(&idx, 0, &mut scratch),
        Err(Error::OutOfRange {
            index: 0,
            value: 0,
            max: -1,
            ..
        })
    ));
    // Short scratch.
    let mut short = vec![0u32; scatter_mean_scratch_len(5, 4) - 1];
    assert_eq!(
        VoxelPoints::build(&idx, 4, &mut short).unwrap_err(),
        Error::CapacityExceeded {
            what: "scatter_mean.scratch",
            capacity: 9,
            requested: 10
        }
    );
    // Too many voxels for u32 indices.
    if usize::BITS > 32 {
        assert!(matches!(
            VoxelPoints::build(&idx, u32::MAX as usize + 1, &mut scratch),
            Err(Error::CapacityExceeded {
                what: "scatter_mean.voxels",
                ..
            })
        ));
    }
    let map = VoxelPoints::build(&idx, 4, &mut scratch).unwrap();
    // Wrong feature / output lengths.
    let mut out = vec![0f32; 8];
    assert_eq!(
        scatter_mean(&SingleThread, &ScatterMeanF32, &map, &[0.0; 9], 2, &mut out),
        Err(Error::ShapeMismatch {
            what: "scatter_mean.features",
            expected: 10,
            got: 9
        })
    );
    let mut out7 = vec![0f32; 7];
    assert_eq!(
        scatter_mean(
            &SingleThread,
            &ScatterMeanF32,
            &map,
            &[0.0; 10],
            2,
            &mut out7
        ),
        Err(Error::ShapeMismatch {
            what: "scatter_mean.out",
            expected: 8,
            got: 7
        })
    );
    let prm = ScatterMeanI8::new(qparams(0.1, 0), qparams(0.1, 0)).unwrap();
    let mut oi = vec![0i8; 8];
    assert!(matches!(
        scatter_mean(&SingleThread, &prm, &map, &[0; 11], 2, &mut oi),
        Err(Error::ShapeMismatch {
            what: "scatter_mean.features",
            ..
        })
    ));
    // Invalid quantisation parameters are rejected at prepare.
    let bad = QuantParams {
        scale: 0.0,
        zero_point: 0,
    };
    assert!(matches!(
        ScatterMeanI8::new(bad, qparams(0.1, 0)),
        Err(Error::InvalidParameter {
            what: "quant.scale",
            ..
        })
    ));
    let bad_zp = QuantParams {
        scale: 0.1,
        zero_point: 300,
    };
    assert!(matches!(
        ScatterMeanI8::new(qparams(0.1, 0), bad_zp),
        Err(Error::OutOfRange {
            what: "quant.zero_point",
            ..
        })
    ));
}

#[test]
fn p2v_arena_exact_size() {
    let idx = [1u32, 0, 1, NOT_VOXELISED, 2];
    let need = scatter_mean_scratch_bytes(idx.len(), 3);
    assert_eq!(need, 4 * (5 + 3 + 1));
    let mut buf = vec![0u8; need + 64];
    let skip = buf.as_ptr().align_offset(64);
    {
        let mut arena = Arena::new(&mut buf[skip..skip + need]);
        let map = VoxelPoints::build_in(&mut arena, &idx, 3).unwrap();
        assert_eq!(map.points_of(1), &[0, 2]);
    }
    let mut arena = Arena::new(&mut buf[skip..skip + need - 1]);
    assert_eq!(
        VoxelPoints::build_in(&mut arena, &idx, 3).unwrap_err(),
        Error::ArenaTooSmall {
            needed: need,
            available: need - 1
        }
    );
}

#[test]
fn p2v_empty_inputs() {
    let prm = ScatterMeanI8::new(qparams(0.1, 5), qparams(0.2, -7)).unwrap();
    // N = 0, V = 0.
    assert!(run_p2v_i8(&Sequential(3), &prm, &[], 0, &[], 4).is_empty());
    // N = 0, V = 3: every voxel is empty -> real 0.
    assert_eq!(
        run_p2v_i8(&Sequential(3), &prm, &[], 3, &[], 2),
        vec![-7; 6]
    );
    assert_eq!(run_p2v_f32(&Sequential(3), &[], 3, &[], 2), vec![0.0; 6]);
    // No point voxelised.
    let idx = [NOT_VOXELISED; 4];
    assert_eq!(
        run_p2v_f32(&SingleThread, &idx, 2, &[1.0; 4], 1),
        vec![0.0; 2]
    );
    // C = 0.
    assert!(run_p2v_f32(&SingleThread, &[0, 1], 2, &[], 0).is_empty());
}

#[test]
fn p2v_nan_propagates_into_its_voxel_only() {
    let idx = [0u32, 1, 0, 2, 2];
    let f = [1.0f32, 2.0, f32::NAN, f32::INFINITY, f32::NEG_INFINITY];
    let out = run_p2v_f32(&SingleThread, &idx, 4, &f, 1);
    assert!(out[0].is_nan());
    assert_eq!(out[1], 2.0);
    assert!(out[2].is_nan()); // inf + -inf
    assert_eq!(out[3], 0.0);
}

// ---------------------------------------------------------------------------
// Trilinear helpers
// ---------------------------------------------------------------------------

/// A set of voxels at one stride, keyed by integer coordinates.
struct Grid {
    cells: HashMap<[i32; 3], u32>,
}

impl Grid {
    fn n_voxels(&self) -> usize {
        self.cells.len()
    }
    fn lookup(&self) -> impl Fn([i32; 3]) -> Option<u32> + Sync + '_ {
        move |c| self.cells.get(&c).copied()
    }
}

/// Cells of `[-r, r]^3`, each present with probability `prob`, with
/// shuffled row indices.
fn random_grid(rng: &mut Rng, r: i32, prob: f64) -> Grid {
    let mut coords = Vec::new();
    for i in -r..=r {
        for j in -r..=r {
            for k in -r..=r {
                if rng.unit() < prob {
                    coords.push([i, j, k]);
                }
            }
        }
    }
    for i in (1..coords.len()).rev() {
        let j = rng.range_i64(0, i as i64) as usize;
        coords.swap(i, j);
    }
    let cells = coords
        .into_iter()
        .enumerate()
        .map(|(i, c)| (c, i as u32))
        .collect();
    Grid { cells }
}

/// `n` points (x, y, z) in `[-r s, r s]^3` with coordinates `s m / 256`
/// (exact in f32 for power-of-two `s`); 30% of coordinates are snapped to
/// multiples of `s / 2` (voxel centres and cell boundaries).
fn exact_points(rng: &mut Rng, n: usize, s: f32, r: i64) -> Vec<f32> {
    (0..3 * n)
        .map(|_| {
            let m = if rng.unit() < 0.3 {
                rng.range_i64(-2 * r, 2 * r) * 128
            } else {
                rng.range_i64(-256 * r, 256 * r)
            };
            s * (m as f32 / 256.0)
        })
        .collect()
}

/// Exact renormalised trilinear weights in f64: present corners (voxel
/// exists and weight > 0) as (corner k, row, weight).
fn ref_corners(p: [f32; 3], s: f32, grid: &Grid) -> Vec<(usize, u32, f64)> {
    if !p.iter().all(|x| x.is_finite()) {
        return Vec::new();
    }
    let mut base = [0i32; 3];
    let mut f = [0f64; 3];
    for a in 0..3 {
        let u = p[a] as f64 / s as f64 - 0.5;
        base[a] = u.floor() as i32;
        f[a] = u - u.floor();
    }
    let mut out = Vec::new();
    for k in 0..8 {
        let d = [(k >> 2) & 1, (k >> 1) & 1, k & 1];
        let mut w = 1.0;
        for a in 0..3 {
            w *= if d[a] == 1 { f[a] } else { 1.0 - f[a] };
        }
        let c = [base[0] + d[0], base[1] + d[1], base[2] + d[2]];
        if w > 0.0 {
            if let Some(&i) = grid.cells.get(&c) {
                out.push((k as usize, i, w));
            }
        }
    }
    let total: f64 = out.iter().map(|x| x.2).sum();
    for x in &mut out {
        x.2 /= total;
    }
    out
}

fn point(points: &[f32], stride: usize, i: usize) -> [f32; 3] {
    [
        points[i * stride],
        points[i * stride + 1],
        points[i * stride + 2],
    ]
}

/// `fn $name(exec, points, stride, s, grid) -> Vec<$ty>`: the corner table
/// of every point by `$fill` (f32 or Q0.15), unwrapped.
macro_rules! corner_table {
    ($name:ident, $ty:ty, $fill:ident) => {
        fn $name(
            exec: &impl Executor,
            points: &[f32],
            stride: usize,
            s: f32,
            grid: &Grid,
        ) -> Vec<$ty> {
            let mut t = vec![<$ty>::EMPTY; points.len() / stride];
            let lookup = grid.lookup();
            $fill(exec, points, stride, s, grid.n_voxels(), &lookup, &mut t).unwrap();
            t
        }
    };
}

corner_table!(table_f32, TrilinearCorners, trilinear_weights_f32);
corner_table!(table_q15, TrilinearCornersQ15, trilinear_weights_q15);

fn gather_f32(
    exec: &impl Executor,
    t: &[TrilinearCorners],
    f: &[f32],
    v: usize,
    c: usize,
) -> Vec<f32> {
    let mut out = vec![0f32; t.len() * c];
    trilinear_f32(exec, t, f, v, c, &mut out).unwrap();
    out
}

fn gather_i8(
    exec: &impl Executor,
    prm: &TrilinearI8,
    t: &[TrilinearCornersQ15],
    f: &[i8],
    v: usize,
    c: usize,
) -> Vec<i8> {
    let mut out = vec![0i8; t.len() * c];
    trilinear_i8(exec, prm, t, f, v, c, &mut out).unwrap();
    out
}

fn present(idx: &[u32; 8]) -> Vec<usize> {
    (0..8).filter(|&k| idx[k] != NO_VOXEL).collect()
}

/// Power-of-two voxel size 2^e.
fn pow2(e: i32) -> f32 {
    2f32.powi(e)
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(128))]

    /// int8 v2p vs the f64 trilinear blend of the dequantised corners with
    /// exact renormalised weights `w_k`.
    ///
    /// Bound (output LSBs), `n` present corners, `R = max q - min q` over
    /// them, `L` the corner that took the Q0.15 remainder:
    /// - one output rounding: 1/2;
    /// - weights: `e_k = wq_k / 2^15 - w_k` sums to 0 (both sum to 1), so
    ///   `sum e_k d_k = sum_{k != L} e_k (d_k - d_L)`, with `|d_k - d_L| <= R`
    ///   and `|e_k| <= 2^-16` (rounding to Q0.15) `+ |w^_k - w_k|` (f32
    ///   weight error, `<= 19 u w_k`: up to 3 roundings of `1 - f`, 2
    ///   products and the division in the numerator, `gamma(12)` in the
    ///   renormalising sum; `(gamma(6) + gamma(12)) / (1 - gamma(12)) < 19 u`),
    ///   giving `r ((n - 1) 2^-16 + 19 u) R`;
    /// - the Q0.31 multiplier of `r / 2^15`: `|acc| x (r / 2^15) 2^-31 <= 255
    ///   r 2^-31` since `|acc| <= 2^15 x 255`;
    /// - saturation is 1-Lipschitz (the reference is clamped too).
    #[test]
    fn v2p_i8_vs_f64(
        seed: u64,
        n in 0usize..120,
        c in 0usize..5,
        e in -3i32..=1,
        prob in 0.2f64..1.0,
        s_in in 0.005f32..0.5,
        ratio in 0.25f32..4.0,
        zi in -128i32..=127,
        zo in -128i32..=127,
    ) {
        let mut rng = Rng::new(seed);
        let s = pow2(e);
        let grid = random_grid(&mut rng, 3, prob);
        let v = grid.n_voxels();
        let pts = exact_points(&mut rng, n, s, 3);
        let feats = rng.vec_i8(v * c);
        let pin = qparams(s_in, zi);
        let pout = qparams(s_in * ratio, zo);
        let prm = TrilinearI8::new(pin, pout).unwrap();
        let t = table_q15(&SingleThread, &pts, 3, s, &grid);
        let out = gather_i8(&SingleThread, &prm, &t, &feats, v, c);
        let r = pin.scale as f64 / pout.scale as f64;
        for i in 0..n {
            let rc = ref_corners(point(&pts, 3, i), s, &grid);
            // Same corner set as the exact reference.
            let ks: Vec<usize> = rc.iter().map(|x| x.0).collect();
            prop_assert_eq!(&present(&t[i].index), &ks);
            for &(k, row, _) in &rc {
                prop_assert_eq!(t[i].index[k], row);
            }
            if !rc.is_empty() {
                prop_assert_eq!(t[i].weight.iter().map(|&w| w as i32).sum::<i32>(), 1 << 15);
            }
            for cc in 0..c {
                let got = out[i * c + cc];
                if rc.is_empty() {
                    prop_assert_eq!(got as i32, zo);
                    continue;
                }
                let qs: Vec<i32> = rc.iter().map(|x| feats[x.1 as usize * c + cc] as i32).collect();
                let blend: f64 = rc.iter().zip(&qs).map(|(x, &q)| x.2 * (q - zi) as f64).sum();
                let want = (zo as f64 + r * blend).clamp(-128.0, 127.0);
                let range = (qs.iter().max().unwrap() - qs.iter().min().unwrap()) as f64;
                let bound = 0.5
                    + r * (((rc.len() - 1) as f64 * P16 + 19.0 * U) * range + 255.0 * P31)
                    + F64_SLACK;
                prop_assert!(
                    (got as f64 - want).abs() <= bound,
                    "point {} ch {}: got {}, f64 {}, bound {}", i, cc, got, want, bound
                );
            }
        }
    }

    /// f32 v2p vs f64 with exact weights. Bound: `sum |w^_k - w_k| |f_k|
    /// <= 19 u A` (weight error as in `v2p_i8_vs_f64`) plus the 8-term f32
    /// dot product `gamma(8) sum w^_k |f_k| <= gamma(8) (1 + 19 u) A`, with
    /// `A = sum w_k |f_k|`: total `< 27.1 u A`; we use 28 u A, the margin
    /// covering the f64 reference (< 2^-49 A).
    #[test]
    fn v2p_f32_vs_f64(seed: u64, n in 0usize..120, c in 0usize..5, e in -3i32..=1, prob in 0.2f64..1.0) {
        let mut rng = Rng::new(seed);
        let s = pow2(e);
        let grid = random_grid(&mut rng, 3, prob);
        let v = grid.n_voxels();
        let pts = exact_points(&mut rng, n, s, 3);
        let feats = rng.vec_f32(v * c, -10.0, 10.0);
        let t = table_f32(&SingleThread, &pts, 3, s, &grid);
        let out = gather_f32(&SingleThread, &t, &feats, v, c);
        for i in 0..n {
            let rc = ref_corners(point(&pts, 3, i), s, &grid);
            prop_assert_eq!(present(&t[i].index).len(), rc.len());
            for &(k, _, w) in &rc {
                prop_assert!((t[i].weight[k] as f64 - w).abs() <= 19.0 * U * w);
            }
            for cc in 0..c {
                let got = out[i * c + cc] as f64;
                let fs: Vec<f64> = rc.iter().map(|x| feats[x.1 as usize * c + cc] as f64).collect();
                let want: f64 = rc.iter().zip(&fs).map(|(x, f)| x.2 * f).sum();
                let a: f64 = rc.iter().zip(&fs).map(|(x, f)| x.2 * f.abs()).sum();
                prop_assert!((got - want).abs() <= 28.0 * U * a, "point {} ch {}: {} vs {}", i, cc, got, want);
            }
        }
    }

    /// Weight tables on arbitrary (non-exact) coordinates and voxel sizes
    /// `0.1 x stride`: f32 weights are >= 0 and sum to 1 within `9 u`
    /// (`sum w^ = sum w~_k (1 + d_k) / fl(sum w~)`, `fl(sum w~) = sum w~_k (1 +
    /// t_k)`, `|t_k| <= gamma(7)`, `|d_k| <= u`, so `|sum w^ - 1| <= (u +
    /// gamma(7)) / (1 - gamma(7)) < 8.01 u`); Q0.15 weights are the rounded
    /// f32 weights (within 1/2, the remainder corner excepted) and sum to
    /// exactly 2^15; both tables have the same corners. Missing corners
    /// carry weight 0.
    #[test]
    fn v2p_weights_sum_to_one(seed: u64, n in 0usize..200, stride in 1u32..=8, prob in 0.1f64..1.0) {
        let mut rng = Rng::new(seed);
        let s = 0.1f32 * stride as f32;
        let grid = random_grid(&mut rng, 4, prob);
        let pts = rng.vec_f32(3 * n, -4.0 * s, 4.0 * s);
        let tf = table_f32(&SingleThread, &pts, 3, s, &grid);
        let tq = table_q15(&SingleThread, &pts, 3, s, &grid);
        for i in 0..n {
            prop_assert_eq!(tf[i].index, tq[i].index);
            let ks = present(&tf[i].index);
            for k in 0..8 {
                if !ks.contains(&k) {
                    prop_assert_eq!(tf[i].weight[k], 0.0);
                    prop_assert_eq!(tq[i].weight[k], 0);
                }
            }
            if ks.is_empty() {
                continue;
            }
            let sum: f64 = tf[i].weight.iter().map(|&w| w as f64).sum();
            prop_assert!((sum - 1.0).abs() <= 9.0 * U, "sum {}", sum);
            prop_assert!(tf[i].weight.iter().all(|&w| w >= 0.0));
            prop_assert_eq!(tq[i].weight.iter().map(|&w| w as i32).sum::<i32>(), 1 << 15);
            prop_assert_eq!(tq[i], TrilinearCornersQ15::from_f32(&tf[i]));
            let off: Vec<f64> = ks
                .iter()
                .map(|&k| (tq[i].weight[k] as f64 - tf[i].weight[k] as f64 * 32768.0).abs())
                .collect();
            // All but (at most) one corner are plain roundings.
            prop_assert!(off.iter().filter(|&&d| d > 0.5).count() <= 1);
        }
    }

    /// 1, 2, 3, 7 parts give identical tables and gathers (int8 and f32).
    #[test]
    fn v2p_partition_invariance(seed: u64, n in 0usize..300, c in 0usize..4, prob in 0.1f64..1.0) {
        let mut rng = Rng::new(seed);
        let s = 0.2f32;
        let grid = random_grid(&mut rng, 4, prob);
        let v = grid.n_voxels();
        let mut pts = rng.vec_f32(4 * n, -4.0 * s, 4.0 * s); // stride 4
        if n > 3 {
            pts[5] = f32::NAN;
        }
        let fi = rng.vec_i8(v * c);
        let ff = rng.vec_f32(v * c, -5.0, 5.0);
        let prm = TrilinearI8::new(qparams(0.03, 1), qparams(0.05, -2)).unwrap();
        let tf = table_f32(&Sequential(1), &pts, 4, s, &grid);
        let tq = table_q15(&Sequential(1), &pts, 4, s, &grid);
        let of = gather_f32(&Sequential(1), &tf, &ff, v, c);
        let oi = gather_i8(&Sequential(1), &prm, &tq, &fi, v, c);
        for parts in [2, 3, 7] {
            let e = Sequential(parts);
            let tf2 = table_f32(&e, &pts, 4, s, &grid);
            prop_assert!(tf.iter().zip(&tf2).all(|(a, b)| a.index == b.index
                && a.weight.iter().zip(&b.weight).all(|(x, y)| x.to_bits() == y.to_bits())));
            prop_assert_eq!(&tq, &table_q15(&e, &pts, 4, s, &grid));
            let of2 = gather_f32(&e, &tf, &ff, v, c);
            prop_assert!(of.iter().zip(&of2).all(|(a, b)| a.to_bits() == b.to_bits()));
            prop_assert_eq!(&oi, &gather_i8(&e, &prm, &tq, &fi, v, c));
        }
    }

    /// A constant voxel field interpolates to that constant: int8 exactly
    /// (`acc = 2^15 d`, and `r / 2^15` has the same Q0.31 mantissa as `r`,
    /// so the output is `requantize_i8(d, Requant(r))`; `q` itself for equal
    /// parameters), f32 within `17 u |c|` (`|sum w^ - 1| < 8.01 u` as in
    /// `v2p_weights_sum_to_one`, plus the dot product `gamma(8)(1 + 8.01 u)`).
    #[test]
    fn v2p_constant_field(
        seed: u64,
        n in 1usize..100,
        q in -128i32..=127,
        cf in -1.0e3f32..1.0e3,
        prob in 0.1f64..1.0,
        s_in in 0.005f32..0.5,
        ratio in 0.25f32..4.0,
        zi in -128i32..=127,
        zo in -128i32..=127,
    ) {
        let mut rng = Rng::new(seed);
        let s = 0.1f32;
        let grid = random_grid(&mut rng, 4, prob);
        let v = grid.n_voxels();
        let pts = rng.vec_f32(3 * n, -4.0 * s, 4.0 * s);
        let tq = table_q15(&SingleThread, &pts, 3, s, &grid);
        let tf = table_f32(&SingleThread, &pts, 3, s, &grid);
        let pin = qparams(s_in, zi);
        let pout = qparams(s_in * ratio, zo);
        let fi = vec![q as i8; v];
        let oi = gather_i8(&SingleThread, &TrilinearI8::new(pin, pout).unwrap(), &tq, &fi, v, 1);
        let oe = gather_i8(&SingleThread, &TrilinearI8::new(pin, pin).unwrap(), &tq, &fi, v, 1);
        let rq = Requant::from_real(s_in as f64 / pout.scale as f64).unwrap();
        let of = gather_f32(&SingleThread, &tf, &vec![cf; v], v, 1);
        for i in 0..n {
            if present(&tq[i].index).is_empty() {
                prop_assert_eq!(oi[i] as i32, zo);
                prop_assert_eq!(oe[i] as i32, zi);
                prop_assert_eq!(of[i], 0.0);
                continue;
            }
            prop_assert_eq!(oi[i], requantize_i8(q - zi, rq, zo));
            prop_assert_eq!(oe[i] as i32, q);
            prop_assert!((of[i] as f64 - cf as f64).abs() <= 17.0 * U * (cf as f64).abs());
        }
    }
}

#[test]
fn v2p_point_at_voxel_centre_takes_its_value() {
    // All 8 corners around each centre exist (full grid); a point exactly at
    // a voxel centre (power-of-two s) has f = 0: one corner, weight 1.
    let mut rng = Rng::new(11);
    let grid = random_grid(&mut rng, 3, 1.0);
    let v = grid.n_voxels();
    let c = 3;
    let fi = rng.vec_i8(v * c);
    let ff = rng.vec_f32(v * c, -7.0, 7.0);
    for e in [-2, 0, 1] {
        let s = pow2(e);
        let mut pts = Vec::new();
        let mut rows = Vec::new();
        for (cell, &row) in &grid.cells {
            if cell.iter().all(|&x| (-2..=2).contains(&x)) {
                pts.extend(cell.iter().map(|&x| (x as f32 + 0.5) * s));
                rows.push(row as usize);
            }
        }
        let tq = table_q15(&SingleThread, &pts, 3, s, &grid);
        let tf = table_f32(&SingleThread, &pts, 3, s, &grid);
        let p = qparams(0.04, -3);
        let oi = gather_i8(
            &SingleThread,
            &TrilinearI8::new(p, p).unwrap(),
            &tq,
            &fi,
            v,
            c,
        );
        let of = gather_f32(&SingleThread, &tf, &ff, v, c);
        for (i, &row) in rows.iter().enumerate() {
            assert_eq!(present(&tf[i].index), vec![0]);
            assert_eq!(tf[i].weight[0], 1.0);
            assert_eq!(tq[i].weight[0], 1 << 15);
            assert_eq!(&oi[i * c..(i + 1) * c], &fi[row * c..(row + 1) * c]);
            assert_eq!(&of[i * c..(i + 1) * c], &ff[row * c..(row + 1) * c]);
        }
    }
}

#[test]
fn v2p_missing_corners_renormalise() {
    // s = 1, p = (0.75, 0.75, 0.75): f = 1/4 per axis; corner k has weight
    // (3/4)^(3 - b) (1/4)^b with b = popcount(k).
    let w_full =
        |k: usize| 0.75f64.powi(3 - k.count_ones() as i32) * 0.25f64.powi(k.count_ones() as i32);
    let coord = |k: usize| [(k >> 2) as i32 & 1, (k >> 1) as i32 & 1, k as i32 & 1];
    let p = [0.75f32; 3];
    let c = 2;
    for drop in [
        vec![],
        vec![0],
        vec![0, 7],
        vec![1, 2, 4],
        vec![0, 1, 2, 3, 4, 5, 6],
    ] {
        let cells: HashMap<[i32; 3], u32> = (0..8)
            .filter(|k| !drop.contains(k))
            .enumerate()
            .map(|(row, k)| (coord(k), row as u32))
            .collect();
        let grid = Grid { cells };
        let v = grid.n_voxels();
        let tf = table_f32(&SingleThread, &p, 3, 1.0, &grid);
        let tq = table_q15(&SingleThread, &p, 3, 1.0, &grid);
        let total: f64 = (0..8).filter(|k| !drop.contains(k)).map(w_full).sum();
        for k in 0..8 {
            if drop.contains(&k) {
                assert_eq!(tf[0].index[k], NO_VOXEL);
                assert_eq!(tf[0].weight[k], 0.0);
            } else {
                // Exact products (multiples of 2^-6) and one division: u.
                let w = w_full(k) / total;
                assert!((tf[0].weight[k] as f64 - w).abs() <= U * w, "k {k}");
            }
        }
        assert_eq!(tq[0].weight.iter().map(|&w| w as i32).sum::<i32>(), 1 << 15);
        // Interpolating the corner coordinates gives the renormalised
        // centroid of the present corner centres.
        let feats: Vec<f32> = (0..8)
            .filter(|k| !drop.contains(k))
            .flat_map(|k| [coord(k)[0] as f32, k as f32])
            .collect();
        let out = gather_f32(&SingleThread, &tf, &feats, v, c);
        let want: f64 = (0..8)
            .filter(|k| !drop.contains(k))
            .map(|k| w_full(k) / total * coord(k)[0] as f64)
            .sum();
        assert!((out[0] as f64 - want).abs() <= 28.0 * U);
    }
}

#[test]
fn v2p_non_finite_points_get_zero() {
    let mut rng = Rng::new(3);
    let grid = random_grid(&mut rng, 2, 1.0);
    let v = grid.n_voxels();
    let pts = [
        f32::NAN,
        0.0,
        0.0, //
        0.0,
        f32::INFINITY,
        0.0, //
        0.0,
        0.0,
        f32::NEG_INFINITY, //
        1.0e30,
        0.0,
        0.0, // |p / s| >= 2^30
        0.05,
        0.05,
        0.05, // a normal point
    ];
    let tf = table_f32(&SingleThread, &pts, 3, 0.1, &grid);
    let tq = table_q15(&SingleThread, &pts, 3, 0.1, &grid);
    for i in 0..4 {
        assert_eq!(tf[i], TrilinearCorners::EMPTY);
        assert_eq!(tq[i], TrilinearCornersQ15::EMPTY);
    }
    assert!(!present(&tf[4].index).is_empty());
    let ff = vec![2.5f32; v];
    let of = gather_f32(&SingleThread, &tf, &ff, v, 1);
    assert_eq!(&of[..4], &[0.0; 4]);
    let prm = TrilinearI8::new(qparams(0.1, 4), qparams(0.1, -11)).unwrap();
    let oi = gather_i8(&SingleThread, &prm, &tq, &vec![50i8; v], v, 1);
    assert_eq!(&oi[..4], &[-11; 4]);
    // A NaN voxel feature reaches exactly the points that use that voxel.
    let mut fnan = vec![1.0f32; v];
    let bad = grid.cells[&[0, 0, 0]];
    fnan[bad as usize] = f32::NAN;
    let mut rng = Rng::new(4);
    let more = rng.vec_f32(300, -0.25, 0.25);
    let tm = table_f32(&SingleThread, &more, 3, 0.1, &grid);
    let om = gather_f32(&SingleThread, &tm, &fnan, v, 1);
    for (t, o) in tm.iter().zip(&om) {
        assert_eq!(o.is_nan(), t.index.contains(&bad), "{t:?}");
    }
}

#[test]
fn v2p_bad_inputs() {
    let grid = Grid {
        cells: [([0, 0, 0], 0u32), ([1, 0, 0], 1)].into_iter().collect(),
    };
    let look = grid.lookup();
    let pts = [0.05f32, 0.05, 0.05, 0.15, 0.05, 0.05];
    let mut t = vec![TrilinearCorners::EMPTY; 2];
    let e = &SingleThread;
    assert!(matches!(
        trilinear_weights_f32(e, &pts, 2, 0.1, 2, &look, &mut t),
        Err(Error::InvalidParameter {
            what: "trilinear.point_stride",
            ..
        })
    ));
    for s in [0.0f32, -0.1, f32::NAN, f32::INFINITY] {
        assert!(matches!(
            trilinear_weights_f32(e, &pts, 3, s, 2, &look, &mut t),
            Err(Error::InvalidParameter {
                what: "trilinear.voxel_size",
                ..
            })
        ));
    }
    assert_eq!(
        trilinear_weights_f32(e, &pts[..5], 3, 0.1, 2, &look, &mut t),
        Err(Error::ShapeMismatch {
            what: "trilinear.points",
            expected: 6,
            got: 5
        })
    );
    if usize::BITS > 32 {
        assert!(matches!(
            trilinear_weights_f32(e, &pts, 3, 0.1, u32::MAX as usize + 1, &look, &mut t),
            Err(Error::CapacityExceeded {
                what: "trilinear.voxels",
                ..
            })
        ));
    }
    // Lookup returning a row >= V: OutOfRange naming the first such point,
    // whatever the number of parts.
    let mut rng = Rng::new(5);
    let many = rng.vec_f32(3 * 50, 0.0, 0.3);
    let bad_at = [7usize, 31];
    let cells: HashMap<[i32; 3], u32> = (0..4)
        .flat_map(|i| (0..4).flat_map(move |j| (0..4).map(move |k| [i - 1, j - 1, k - 1])))
        .enumerate()
        .map(|(r, c)| (c, r as u32))
        .collect();
    let v = cells.len();
    // Points 7 and 31 are moved to x = 100 m (voxel x >= 999), where the
    // lookup returns a row >= V.
    let mut many = many;
    for &b in &bad_at {
        many[3 * b] = 100.0;
    }
    let rogue = |c: [i32; 3]| {
        if c[0] >= 900 {
            Some(v as u32 + 3)
        } else {
            cells.get(&c).copied()
        }
    };
    for parts in [1, 2, 3, 7] {
        let mut tq = vec![TrilinearCornersQ15::EMPTY; 50];
        assert_eq!(
            trilinear_weights_q15(&Sequential(parts), &many, 3, 0.1, v, &rogue, &mut tq),
            Err(Error::OutOfRange {
                what: "trilinear.lookup",
                index: 7,
                value: v as i64 + 3,
                min: 0,
                max: v as i64 - 1
            })
        );
    }
    // Gather: corner index >= V, wrong feature / output lengths.
    trilinear_weights_f32(e, &pts, 3, 0.1, 2, &look, &mut t).unwrap();
    let mut out = vec![0f32; 4];
    assert!(matches!(
        trilinear_f32(e, &t, &[0.0; 4], 1, 2, &mut out),
        Err(Error::ShapeMismatch { .. }) // 1 x 2 features expected
    ));
    let mut tbad = t.clone();
    tbad[1].index[4] = 2;
    assert_eq!(
        trilinear_f32(e, &tbad, &[0.0; 4], 2, 2, &mut out),
        Err(Error::OutOfRange {
            what: "trilinear.corners",
            index: 1,
            value: 2,
            min: 0,
            max: 1
        })
    );
    assert_eq!(
        trilinear_f32(e, &t, &[0.0; 3], 2, 2, &mut out),
        Err(Error::ShapeMismatch {
            what: "trilinear.voxel_features",
            expected: 4,
            got: 3
        })
    );
    assert_eq!(
        trilinear_f32(e, &t, &[0.0; 4], 2, 2, &mut out[..3]),
        Err(Error::ShapeMismatch {
            what: "trilinear.out",
            expected: 4,
            got: 3
        })
    );
    let mut tq = vec![TrilinearCornersQ15::EMPTY; 2];
    trilinear_weights_q15(e, &pts, 3, 0.1, 2, &look, &mut tq).unwrap();
    tq[0].index[0] = 9;
    let prm = TrilinearI8::new(qparams(0.1, 0), qparams(0.1, 0)).unwrap();
    let mut oi = vec![0i8; 4];
    assert!(matches!(
        trilinear_i8(e, &prm, &tq, &[0; 4], 2, 2, &mut oi),
        Err(Error::OutOfRange {
            what: "trilinear.corners",
            index: 0,
            value: 9,
            ..
        })
    ));
    assert!(matches!(
        TrilinearI8::new(
            QuantParams {
                scale: f32::NAN,
                zero_point: 0
            },
            qparams(0.1, 0)
        ),
        Err(Error::InvalidParameter {
            what: "quant.scale",
            ..
        })
    ));
}

#[test]
fn v2p_empty_inputs() {
    let grid = Grid {
        cells: HashMap::new(),
    };
    let e = Sequential(3);
    // N = 0.
    assert!(table_f32(&e, &[], 3, 0.1, &grid).is_empty());
    assert!(gather_f32(&e, &[], &[], 0, 4).is_empty());
    let prm = TrilinearI8::new(qparams(0.1, 0), qparams(0.1, 6)).unwrap();
    assert!(gather_i8(&e, &prm, &[], &[], 0, 4).is_empty());
    // V = 0: no corner anywhere -> real 0.
    let pts = [0.1f32, 0.2, 0.3, -1.0, 2.0, 0.5];
    let tq = table_q15(&e, &pts, 3, 0.1, &grid);
    assert_eq!(gather_i8(&e, &prm, &tq, &[], 0, 2), vec![6; 4]);
    let tf = table_f32(&e, &pts, 3, 0.1, &grid);
    assert_eq!(gather_f32(&e, &tf, &[], 0, 2), vec![0.0; 4]);
    // C = 0.
    assert!(gather_f32(&e, &tf, &[], 0, 0).is_empty());
}

/// A hash-table stand-in implementing the trait directly (as the voxel hash
/// table will), not through a closure.
struct SortedLookup(Vec<([i32; 3], u32)>);

impl VoxelLookup for SortedLookup {
    fn find(&self, c: [i32; 3]) -> Option<u32> {
        self.0
            .binary_search_by(|x| x.0.cmp(&c))
            .ok()
            .map(|i| self.0[i].1)
    }
}

#[test]
fn v2p_lookup_trait_matches_closure() {
    let mut rng = Rng::new(21);
    let grid = random_grid(&mut rng, 4, 0.5);
    let mut sorted: Vec<_> = grid.cells.iter().map(|(&c, &r)| (c, r)).collect();
    sorted.sort();
    let sorted = SortedLookup(sorted);
    let pts = rng.vec_f32(3 * 200, -0.4, 0.4);
    let a = table_q15(&SingleThread, &pts, 3, 0.1, &grid);
    let mut b = vec![TrilinearCornersQ15::EMPTY; 200];
    trilinear_weights_q15(
        &SingleThread,
        &pts,
        3,
        0.1,
        grid.n_voxels(),
        &sorted,
        &mut b,
    )
    .unwrap();
    assert_eq!(a, b);
}

// ---------------------------------------------------------------------------
// Real data: one SemanticKITTI scan
// ---------------------------------------------------------------------------

/// Voxelises at voxel size `s` (coordinates `floor(p / s)` in f32, the same
/// `p / s` as the trilinear kernel), rows in order of first appearance.
fn voxelise(scan: &[[f32; 4]], s: f32) -> (Vec<u32>, Grid) {
    let mut cells = HashMap::new();
    let idx = scan
        .iter()
        .map(|p| {
            let c = [
                (p[0] / s).floor() as i32,
                (p[1] / s).floor() as i32,
                (p[2] / s).floor() as i32,
            ];
            let next = cells.len() as u32;
            *cells.entry(c).or_insert(next)
        })
        .collect();
    (idx, Grid { cells })
}

/// p2v then v2p of an affine field `g(p) = a . p + b` on a real scan, at
/// strides 1 and 2 (s = 0.1 m, 0.2 m). What is exact, and tested with
/// derived tolerances:
/// (i)   trilinear reproduces affine functions where all 8 corners exist:
///       v2p of the voxel-centre values `g(centre)` gives `g(p)`;
/// (ii)  p2v averages points, so voxel `v` holds `g(centroid_v)`; hence
///       `v2p(p2v(g)) = g(v2p(p2v(xyz)))` at EVERY point, whatever corners
///       are missing (both sides use the same weights, which sum to 1);
/// (iii) each centroid is within `s / 2` of its voxel centre per axis, so
///       where all 8 corners exist `p^ = v2p(p2v(xyz))` is within `s / 2`
///       of `p` per axis and `|v2p(p2v(g))(p) - g(p)| <= |a|_1 s / 2` (plus
///       rounding terms); with missing corners the present centres still
///       lie within `s` of `p`, so `|p^ - p| <= 1.5 s` per axis.
/// Every voxelised point also keeps its own voxel as a corner.
///
/// The rounding terms (u = 2^-24; n = most points in one of the corner
/// voxels; X = |p|_inf + 2 s bounds every coordinate in those voxels; G =
/// the largest |g| there, <= |a|_1 X + |b|):
/// - kernel fraction vs exact: `fl(fl(p/s) - 1/2) - base` is within
///   `(2 |p/s| + 1.5) u` cells of `p/s - 1/2 - base`, so the kernel's
///   weights are exact trilinear weights of a point `p'` with `|p' - p| <=
///   (2 |p| + 1.5 s) u` per axis; with 8 corners its blend of centres is
///   exactly `p'`;
/// - f32 weights: relative error < 19 u (see `v2p_i8_vs_f64`), sum within
///   8.01 u of 1 (see `v2p_weights_sum_to_one`);
/// - f32 mean of `k` values: within `gamma(k) max|x|`; 8-term gather:
///   `gamma(8) sum w^ |x|`; features rounded to f32: `u |g|`.
///
/// Tolerances:
/// - (i): `|a|_1 (2 |p| + 1.5 s) u + (19 u + gamma(8)(1 + 19 u) + u) G`;
/// - (ii): `8.01 u |b| + (1 + 8.01 u)((u + gamma(n)) G + gamma(n) |a|_1 X)
///   + gamma(8)(1 + 8.01 u)(G + |a|_1 X)`;
/// - (iii): per axis `|p^ - p| <= (1 + 8.01 u)(s/2 + X u + gamma(n) X) +
///   19 u s + 8.01 u (|p| + s) + (2 |p| + 1.5 s) u + gamma(8)(1 + 8.01 u)
///   X` (centroid offset incl. points assigned across a boundary by the
///   rounding of p/s, weight errors, p' - p, gather), and `|g^ - g(p)| <=
///   |a|_1 max_axis |p^ - p| + (ii)`.
#[test]
fn kitti_p2v_then_v2p_reproduces_linear_field() {
    let scan = fourd_testkit::data::kitti_scan(0);
    let n = scan.len();
    assert!(n > 100_000);
    let a = [1.5f64, -0.7, 2.0];
    let b = 3.0f64;
    let a1: f64 = a.iter().map(|x| x.abs()).sum();
    let g = |p: [f64; 3]| a[0] * p[0] + a[1] * p[1] + a[2] * p[2] + b;
    let flat: Vec<f32> = scan.iter().flatten().copied().collect(); // stride 4
    for stride in [1u32, 2] {
        let s = 0.1f32 * stride as f32;
        let sd = s as f64;
        let (idx, grid) = voxelise(&scan, s);
        let v = grid.n_voxels();
        // Point features [x, y, z, g(p)].
        let feats: Vec<f32> = scan
            .iter()
            .flat_map(|p| {
                [
                    p[0],
                    p[1],
                    p[2],
                    g([p[0] as f64, p[1] as f64, p[2] as f64]) as f32,
                ]
            })
            .collect();
        let mut scratch = vec![0u32; scatter_mean_scratch_len(n, v)];
        let map = VoxelPoints::build(&idx, v, &mut scratch).unwrap();
        let mut vf = vec![0f32; v * 4];
        scatter_mean(&Sequential(2), &ScatterMeanF32, &map, &feats, 4, &mut vf).unwrap();
        let table = table_f32(&Sequential(2), &flat, 4, s, &grid);
        assert_eq!(
            table
                .iter()
                .zip(&table_f32(&Sequential(7), &flat, 4, s, &grid))
                .filter(|(x, y)| x != y)
                .count(),
            0
        );
        let out = gather_f32(&Sequential(3), &table, &vf, v, 4);
        // Voxel-centre values of g.
        let mut centre_g = vec![0f32; v];
        for (c, &row) in &grid.cells {
            let centre = [0, 1, 2].map(|k| (c[k] as f64 + 0.5) * sd);
            centre_g[row as usize] = g(centre) as f32;
        }
        let out_c = gather_f32(&SingleThread, &table, &centre_g, v, 1);

        let mut full = 0usize;
        let mut worst = 0f64;
        for i in 0..n {
            let t = &table[i];
            let p = [scan[i][0] as f64, scan[i][1] as f64, scan[i][2] as f64];
            // The point's own voxel is always a corner, weight >= 1/8 (less
            // rounding: each 1D weight >= 1/2 - 2u, the weight error < 19 u).
            let own = idx[i];
            let k_own = (0..8)
                .find(|&k| t.index[k] == own)
                .expect("own voxel is a corner");
            assert!(
                t.weight[k_own] as f64 >= 0.125 * (1.0 - 32.0 * U),
                "point {i}"
            );
            let is_full = present(&t.index).len() == 8;
            full += is_full as usize;
            let pinf = p.iter().fold(0f64, |m, x| m.max(x.abs()));
            let x_max = pinf + 2.0 * sd;
            let g_max = a1 * x_max + b.abs();
            let cnt = t
                .index
                .iter()
                .filter(|&&r| r != NO_VOXEL)
                .map(|&r| map.points_of(r as usize).len())
                .max()
                .unwrap();
            let gn = gamma(cnt);
            let g8 = gamma(8);
            let sw = 1.0 + 8.01 * U;
            // (ii), any set of corners (renormalised weights sum to 1).
            let o = &out[i * 4..i * 4 + 4];
            let p_hat = [o[0] as f64, o[1] as f64, o[2] as f64];
            let tol_ii = 8.01 * U * b.abs()
                + sw * ((U + gn) * g_max + gn * a1 * x_max)
                + g8 * sw * (g_max + a1 * x_max);
            let err_ii = (o[3] as f64 - g(p_hat)).abs();
            assert!(
                err_ii <= tol_ii,
                "stride {stride} point {i}: (ii) {err_ii} > {tol_ii}"
            );
            // Rounding part of the per-axis displacement bound.
            let round_p = sw * (x_max * U + gn * x_max)
                + 19.0 * U * sd
                + 8.01 * U * (pinf + sd)
                + (2.0 * pinf + 1.5 * sd) * U
                + g8 * sw * x_max;
            if !is_full {
                // Any set of corners: the blend of present centres stays in
                // the 2x2x2 centre cell around p (within s of p per axis) and
                // centroids are within s/2 of centres: |p^ - p| <= 1.5 s.
                for k in 0..3 {
                    let d = (p_hat[k] - p[k]).abs();
                    assert!(
                        d <= sw * 1.5 * sd + round_p,
                        "stride {stride} point {i} axis {k}: {d}"
                    );
                }
                continue;
            }
            // (i)
            let tol_i =
                a1 * (2.0 * pinf + 1.5 * sd) * U + (19.0 * U + g8 * (1.0 + 19.0 * U) + U) * g_max;
            let err_i = (out_c[i] as f64 - g(p)).abs();
            assert!(
                err_i <= tol_i,
                "stride {stride} point {i}: (i) {err_i} > {tol_i}"
            );
            // (iii)
            let tol_p = sw * sd / 2.0 + round_p;
            for k in 0..3 {
                let d = (p_hat[k] - p[k]).abs();
                assert!(
                    d <= tol_p,
                    "stride {stride} point {i} axis {k}: {d} > {tol_p}"
                );
            }
            let tol_g = a1 * tol_p + tol_ii;
            let err_g = (o[3] as f64 - g(p)).abs();
            worst = worst.max(err_g / (a1 * sd / 2.0));
            assert!(
                err_g <= tol_g,
                "stride {stride} point {i}: {err_g} > {tol_g}"
            );
        }
        eprintln!(
            "stride {stride}: {n} points, {v} voxels, {full} points with all 8 corners; \
             worst |v2p(p2v(g)) - g| = {worst:.3} x |a|_1 s/2"
        );
        // Not vacuous: LiDAR returns lie on surfaces about one voxel thick,
        // so a full 2x2x2 occupied neighbourhood is rare (1713 points of scan
        // 0 at 0.1 m); require at least 1000.
        assert!(full >= 1000, "only {full} of {n} points have 8 corners");
    }
}

/// The int8 pipeline on the same scan: quantised [x, y, z, g] features,
/// int8 p2v (bound of `check_p2v_i8`, here with equal in/out parameters)
/// and int8 v2p against the f64 blend of the int8 voxel values with the
/// kernel's own f32 weights `w^` (arbitrary coordinates, so those are the
/// reference weights). Bound (LSBs, r = 1): `e_k = wq_k/2^15 - w^_k` sums to
/// `1 - sum w^` (|.| < 8.01 u), so `|sum e_k d_k| <= (n - 1) 2^-16 R + 8.01 u
/// x 255`; plus 1/2 rounding (the multiplier 2^-15 is exact here).
#[test]
fn kitti_int8_pipeline_within_bounds() {
    let scan = fourd_testkit::data::kitti_scan(0);
    let n = scan.len();
    let s = 0.1f32;
    let (idx, grid) = voxelise(&scan, s);
    let v = grid.n_voxels();
    let ff: Vec<f32> = scan
        .iter()
        .flat_map(|p| [p[0], p[1], p[2], 0.5 * p[0] - p[1] + 3.0 * p[2]])
        .collect();
    let lo = ff.iter().copied().fold(f32::INFINITY, f32::min);
    let hi = ff.iter().copied().fold(f32::NEG_INFINITY, f32::max);
    let qp = QuantParams::from_range(lo, hi);
    let fi: Vec<i8> = ff.iter().map(|&x| qp.quantize(x)).collect();
    let prm = ScatterMeanI8::new(qp, qp).unwrap();
    let vq = run_p2v_i8(&Sequential(2), &prm, &idx, v, &fi, 4);
    check_p2v_i8(&vq, &prm, qp, qp, &idx, v, &fi, 4);

    let flat: Vec<f32> = scan.iter().flatten().copied().collect();
    let tf = table_f32(&SingleThread, &flat, 4, s, &grid);
    let tq = table_q15(&Sequential(3), &flat, 4, s, &grid);
    let tprm = TrilinearI8::new(qp, qp).unwrap();
    let out = gather_i8(&Sequential(2), &tprm, &tq, &vq, v, 4);
    let zp = qp.zero_point;
    for i in 0..n {
        assert_eq!(tq[i], TrilinearCornersQ15::from_f32(&tf[i]));
        let ks = present(&tf[i].index);
        assert!(!ks.is_empty(), "point {i} lost its own voxel");
        for c in 0..4 {
            let qs: Vec<i32> = ks
                .iter()
                .map(|&k| vq[tf[i].index[k] as usize * 4 + c] as i32)
                .collect();
            let blend: f64 = ks
                .iter()
                .zip(&qs)
                .map(|(&k, &q)| tf[i].weight[k] as f64 * (q - zp) as f64)
                .sum();
            let want = (zp as f64 + blend).clamp(-128.0, 127.0);
            let range = (qs.iter().max().unwrap() - qs.iter().min().unwrap()) as f64;
            let bound = 0.5
                + (ks.len() - 1) as f64 * P16 * range
                + 8.01 * U * 255.0
                + 255.0 * P31
                + F64_SLACK;
            let got = out[i * 4 + c] as f64;
            assert!(
                (got - want).abs() <= bound,
                "point {i} ch {c}: {got} vs {want} (bound {bound})"
            );
        }
    }
}
