//! Sparse 3D convolution: hash, voxelisation, kernel maps and
//! gather-GEMM-scatter convolution (f32 and int8).
//!
//! (a) sparse conv vs a DENSE 3D convolution (f64, zero where inactive) at
//!     the active sites, subm k3 / down k2s2 / up k2s2, f32 and int8;
//! (b) gather-GEMM-scatter == direct reference, bit-exact;
//! (c) partition invariance for 1, 2, 3, 7 parts;
//! (d) bad input;
//! (e) real SemanticKITTI scans: voxel sets and kernel-map sizes at strides
//!     1..16 against an independent brute-force count.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use fourd_core::arena::{Arena, ArenaBuffer, ArenaPlan};
use fourd_core::exec::{Executor, Sequential, WithIsa};
use fourd_core::fixedpoint::{Activation, Lut256, QuantParams, Requant};
use fourd_core::isa::{Isa, IsaKind};
use fourd_core::kernels::epilogue::{ActI8, I8LayerConfig};
use fourd_core::kernels::sparse::conv::*;
use fourd_core::kernels::sparse::hash::*;
use fourd_core::kernels::sparse::kernel_map::*;
use fourd_core::kernels::sparse::voxelize::*;
use fourd_core::Error;
use fourd_testkit::rng::Rng;
use proptest::prelude::*;
use std::collections::{HashMap, HashSet};

const PARTS: [usize; 4] = [1, 2, 3, 7];

/// A sequential executor of `parts` parts on an ISA.
type Exec = WithIsa<Sequential>;

/// `parts` parts on the scalar kernels.
fn seq(parts: usize) -> Exec {
    on(parts, Isa::SCALAR)
}

/// `parts` parts on `isa`'s kernels.
fn on(parts: usize, isa: Isa) -> Exec {
    WithIsa {
        exec: Sequential(parts),
        isa,
    }
}

/// Every ISA this machine has (see tests/isa.rs for the skip report).
fn isas() -> Vec<Isa> {
    IsaKind::ALL
        .iter()
        .filter_map(|&k| Isa::available(k))
        .collect()
}
/// f32 unit roundoff.
const U32: f64 = 1.0 / 16_777_216.0;
/// f64 unit roundoff.
const U64: f64 = 1.0 / 9_007_199_254_740_992.0;

// ------------------------------------------------------------ helpers ----

/// A hash over caller-owned Vecs holding exactly `coords` (index = position).
struct OwnedHash {
    keys: Vec<u64>,
    vals: Vec<u32>,
}

impl OwnedHash {
    fn new(max_voxels: usize) -> Self {
        let s = hash_slots(max_voxels);
        OwnedHash {
            keys: vec![0; s],
            vals: vec![0; s],
        }
    }
    fn table(&mut self, max_voxels: usize) -> CoordHash<'_> {
        CoordHash::from_slices(&mut self.keys, &mut self.vals, max_voxels).unwrap()
    }
}

fn subm_table(coords: &[[i32; 3]], exec: &impl Executor) -> Vec<u32> {
    let mut oh = OwnedHash::new(coords.len());
    let mut h = oh.table(coords.len());
    for (i, c) in coords.iter().enumerate() {
        assert_eq!(h.insert_or_get(*c).unwrap(), (i as u32, true));
    }
    let mut table = vec![0u32; subm3_table_len(coords.len())];
    build_subm3(exec, coords, &h, &mut table).unwrap();
    table
}

struct Down {
    coarse: Vec<[i32; 3]>,
    children: Vec<u32>,
    parent: Vec<u32>,
    offset: Vec<u8>,
    per_offset: Vec<usize>,
}

fn down(fine: &[[i32; 3]]) -> Down {
    let cap = fine.len();
    let mut oh = OwnedHash::new(cap);
    let mut h = oh.table(cap);
    let mut coarse = vec![[0; 3]; cap];
    let mut children = vec![0u32; 8 * cap];
    let mut parent = vec![0u32; cap];
    let mut offset = vec![0u8; cap];
    let dm = build_down2(
        fine,
        &mut h,
        &mut coarse,
        &mut children,
        &mut parent,
        &mut offset,
    )
    .unwrap();
    assert_eq!(h.len(), dm.n_coarse());
    assert_eq!(dm.up().pairs_per_offset(), dm.children_per_offset());
    let (nc, per_offset) = (dm.n_coarse(), dm.children_per_offset().to_vec());
    Down {
        coarse: coarse[..nc].to_vec(),
        children: children[..nc * 8].to_vec(),
        parent,
        offset,
        per_offset,
    }
}

#[derive(Clone, Copy, Debug, PartialEq)]
enum Kind {
    Subm,
    Down,
    Up,
}

/// A conv problem: its map tables and the input/output voxel coordinates.
struct Case {
    kind: Kind,
    in_coords: Vec<[i32; 3]>,
    out_coords: Vec<[i32; 3]>,
    table: Vec<u32>,
    parent: Vec<u32>,
    offset: Vec<u8>,
}

impl Case {
    fn new(kind: Kind, fine: &[[i32; 3]]) -> Case {
        match kind {
            Kind::Subm => Case {
                kind,
                in_coords: fine.to_vec(),
                out_coords: fine.to_vec(),
                table: subm_table(fine, &Sequential(1)),
                parent: vec![],
                offset: vec![],
            },
            Kind::Down | Kind::Up => {
                let d = down(fine);
                let (i, o) = if kind == Kind::Down {
                    (fine.to_vec(), d.coarse.clone())
                } else {
                    (d.coarse.clone(), fine.to_vec())
                };
                Case {
                    kind,
                    in_coords: i,
                    out_coords: o,
                    table: d.children,
                    parent: d.parent,
                    offset: d.offset,
                }
            }
        }
    }
    fn map(&self) -> KernelMap<'_> {
        match self.kind {
            Kind::Subm => {
                KernelMap::from_table(MapKind::Subm3, self.in_coords.len(), &self.table).unwrap()
            }
            Kind::Down => {
                KernelMap::from_table(MapKind::Down2, self.in_coords.len(), &self.table).unwrap()
            }
            Kind::Up => {
                KernelMap::from_parents(self.in_coords.len(), &self.parent, &self.offset).unwrap()
            }
        }
    }
    fn volume(&self) -> usize {
        if self.kind == Kind::Subm {
            27
        } else {
            8
        }
    }
}

/// Distinct random voxels in `[lo, lo + size)^3`, in generation order.
fn random_set(rng: &mut Rng, n: usize, lo: i32, size: i32) -> Vec<[i32; 3]> {
    let mut seen = HashSet::new();
    let mut out = Vec::new();
    for _ in 0..n {
        let mut r = || rng.range_i64(lo as i64, (lo + size - 1) as i64) as i32;
        let c = [r(), r(), r()];
        if seen.insert(c) {
            out.push(c);
        }
    }
    out
}

fn kind_of(k: u8) -> Kind {
    [Kind::Subm, Kind::Down, Kind::Up][k as usize % 3]
}

fn arena_vec(bytes: usize) -> Vec<u8> {
    vec![0u8; bytes + 64]
}

// ---------------------------------------------------- dense reference ----

/// A dense cube `[lo, lo + size)^3` with `c` channels per site.
#[derive(Clone, Copy)]
struct Grid {
    lo: i32,
    size: i32,
}

impl Grid {
    fn sites(&self) -> usize {
        (self.size * self.size * self.size) as usize
    }
    fn index(&self, c: [i32; 3]) -> Option<usize> {
        let r = |v: i32| (v - self.lo >= 0 && v - self.lo < self.size).then_some(v - self.lo);
        Some(((r(c[2])? * self.size + r(c[1])?) * self.size + r(c[0])?) as usize)
    }
    fn coord(&self, s: usize) -> [i32; 3] {
        let s = s as i32;
        let n = self.size;
        [
            s % n + self.lo,
            (s / n) % n + self.lo,
            s / (n * n) + self.lo,
        ]
    }
    fn scatter(&self, coords: &[[i32; 3]], feats: &[f64], c: usize) -> Vec<f64> {
        let mut d = vec![0.0; self.sites() * c];
        for (v, f) in coords.iter().zip(feats.chunks_exact(c)) {
            let s = self.index(*v).unwrap();
            d[s * c..(s + 1) * c].copy_from_slice(f);
        }
        d
    }
}

/// Dense 3D convolution in f64 without bias (zero padding, zero where
/// inactive): subm k3 s1 correlation `Y[s] = sum_d W_d X[s + d]`, down k2 s2
/// `Y[p] = sum_d W_d X[2p + d]`, transposed up k2 s2 `Y[2p + d] += W_d X[p]`,
/// over EVERY site of the grids. `w(k, co, ci)` is the real weight.
#[allow(clippy::too_many_arguments)]
fn dense_conv(
    kind: Kind,
    x: &[f64],
    gin: Grid,
    gout: Grid,
    c_in: usize,
    c_out: usize,
    w: &dyn Fn(usize, usize, usize) -> f64,
) -> Vec<f64> {
    let mut y = vec![0.0; gout.sites() * c_out];
    let mac = |so: usize, si: usize, k: usize, y: &mut [f64]| {
        for co in 0..c_out {
            for ci in 0..c_in {
                y[so * c_out + co] += w(k, co, ci) * x[si * c_in + ci];
            }
        }
    };
    // Walk the outputs (subm, down) or the inputs (up, a scatter) and, per
    // offset k, the site of the other grid it reaches.
    let (walk, other, volume) = match kind {
        Kind::Subm => (gout, gin, 27),
        Kind::Down => (gout, gin, 8),
        Kind::Up => (gin, gout, 8),
    };
    for s in 0..walk.sites() {
        let c = walk.coord(s);
        for k in 0..volume {
            let f = match kind {
                Kind::Subm => {
                    let d = subm3_offset(k);
                    [c[0] + d[0], c[1] + d[1], c[2] + d[2]]
                }
                Kind::Down | Kind::Up => {
                    let d = k2_offset(k);
                    [2 * c[0] + d[0], 2 * c[1] + d[1], 2 * c[2] + d[2]]
                }
            };
            if let Some(t) = other.index(f) {
                let (so, si) = if kind == Kind::Up { (t, s) } else { (s, t) };
                mac(so, si, k, &mut y);
            }
        }
    }
    y
}

/// Fine voxels live in [-4, 4)^3, coarse ones in [-2, 2)^3.
const FINE: Grid = Grid { lo: -4, size: 8 };
const COARSE: Grid = Grid { lo: -2, size: 4 };

fn grids(kind: Kind) -> (Grid, Grid) {
    match kind {
        Kind::Subm => (FINE, FINE),
        Kind::Down => (FINE, COARSE),
        Kind::Up => (COARSE, FINE),
    }
}

/// Checks that the coarse set is `unique(floor(c / 2))` in first-seen
/// order (floor division computed independently with `div_euclid`).
fn check_coarse(fine: &[[i32; 3]], coarse: &[[i32; 3]]) {
    let mut seen = HashSet::new();
    let want: Vec<[i32; 3]> = fine
        .iter()
        .map(|c| c.map(|v| v.div_euclid(2)))
        .filter(|p| seen.insert(*p))
        .collect();
    assert_eq!(coarse, &want[..]);
}

// ------------------------------------------------- (a) dense vs sparse ----

#[allow(clippy::too_many_arguments)]
fn run_f32(
    case: &Case,
    c_in: usize,
    c_out: usize,
    w: &[f32],
    b: &[f32],
    x: &[f32],
    res: Option<&[f32]>,
    act: Activation,
    exec: Exec,
    reference: bool,
) -> Vec<f32> {
    let conv = SparseConvF32::new(case.volume(), c_in, c_out, w, b, act).unwrap();
    let map = case.map();
    let mut out = vec![f32::from_bits(0x7fc0_dead); map.n_out() * c_out];
    if reference {
        sparse_conv_f32_ref(&exec, &conv, &map, x, res, &mut out).unwrap();
    } else {
        let bytes = sparse_conv_f32_scratch_bytes(c_in, exec.part_count(map.n_out()));
        let mut buf = arena_vec(bytes);
        let mut arena = Arena::new(&mut buf);
        sparse_conv_f32(&exec, &conv, &map, x, res, &mut out, &mut arena).unwrap();
    }
    out
}

/// f32 sparse conv vs dense f64 at the active output sites. Bound: every
/// product term `w * x` passes through at most `m = c_in + K + 2` f32
/// roundings (its product, <= c_in additions inside the offset's dot
/// product, <= K additions into the accumulator that starts at the bias,
/// one residual add; ReLU is 1-Lipschitz and exact), so
/// `|y32 - y| <= gamma_m * (|b| + sum |w x| + |res|)`,
/// `gamma_m = m u / (1 - m u)`, `u = 2^-24` (inputs are f32, exact in f64;
/// the f64 reference's own error, <= (K c_in + 2) 2^-53 of the same sum,
/// is added).
fn check_f32_dense(seed: u64, kind: Kind, n: usize, c_in: usize, c_out: usize, with_res: bool) {
    let mut rng = Rng::new(seed);
    let fine = random_set(&mut rng, n, FINE.lo, FINE.size);
    let case = Case::new(kind, &fine);
    if kind != Kind::Subm {
        check_coarse(
            &fine,
            if kind == Kind::Down {
                &case.out_coords
            } else {
                &case.in_coords
            },
        );
    }
    let vol = case.volume();
    let w = rng.vec_f32(vol * c_out * c_in, -1.0, 1.0);
    let b = rng.vec_f32(c_out, -1.0, 1.0);
    let x = rng.vec_f32(case.in_coords.len() * c_in, -2.0, 2.0);
    let res = rng.vec_f32(case.out_coords.len() * c_out, -1.0, 1.0);
    let act = if seed % 2 == 0 {
        Activation::Relu
    } else {
        Activation::Identity
    };
    let resv = with_res.then_some(&res[..]);
    let got = run_f32(&case, c_in, c_out, &w, &b, &x, resv, act, seq(2), false);

    let (gin, gout) = grids(kind);
    let x64: Vec<f64> = x.iter().map(|&v| v as f64).collect();
    let xd = gin.scatter(&case.in_coords, &x64, c_in);
    let xa: Vec<f64> = xd.iter().map(|v| v.abs()).collect();
    let wf = |k: usize, co: usize, ci: usize| w[(k * c_out + co) * c_in + ci] as f64;
    let wa = |k: usize, co: usize, ci: usize| wf(k, co, ci).abs();
    let y = dense_conv(kind, &xd, gin, gout, c_in, c_out, &wf);
    let ya = dense_conv(kind, &xa, gin, gout, c_in, c_out, &wa);
    let m = (c_in + vol + 2) as f64;
    let gamma = m * U32 / (1.0 - m * U32);
    let e64 = (vol * c_in + 2) as f64 * U64;
    for (o, c) in case.out_coords.iter().enumerate() {
        let s = gout.index(*c).unwrap();
        for co in 0..c_out {
            let r = if with_res {
                res[o * c_out + co] as f64
            } else {
                0.0
            };
            let exact = y[s * c_out + co] + b[co] as f64 + r;
            let abs_sum = ya[s * c_out + co] + (b[co] as f64).abs() + r.abs();
            let want = if act == Activation::Relu {
                exact.max(0.0)
            } else {
                exact
            };
            let have = got[o * c_out + co] as f64;
            let bound = (gamma + e64) * abs_sum;
            assert!(
                (have - want).abs() <= bound,
                "{kind:?} o={o} co={co}: got {have}, want {want}, bound {bound}"
            );
        }
    }
}

/// int8 sparse conv vs the f64 dense conv of the dequantised values.
///
/// Let `a = y_real / s_out` (the exact conv + bias in output LSB) and
/// `t = res_real / s_out`. The kernel computes `acc` exactly (integers,
/// no overflow by the K c_in 255 127 bound), then `requant(acc)`, a single
/// half-up rounding of `acc * r_q` where the Q0.31 multiplier has
/// `|r_q - r| <= 2^-31 r`: error `<= 0.5 + |a| 2^-31`. With a residual
/// (the shared epilogue, `kernels/epilogue.rs`) both terms are rounded to
/// Q19.12 output LSBs (`2^-13` each, plus `|a| 2^-31` and `|t| 2^-31` for
/// the two multipliers) and their sum is rounded once (0.5): error
/// `<= 0.5 + 2^-12 + (|a| + |t|) 2^-31` (it was `1 + ...` with the former
/// two roundings). The f64 multiplier `r` and the f64 reference itself add
/// `<= (K c_in + 4) 2^-53 (sum|terms| / s_out + |t|)`. Saturation to
/// [-128, 127] and ReLU (`max(q, zp)`) are 1-Lipschitz clamps applied to
/// both sides. So
/// `|q - clamp(a + t + zp)| <= 0.5 (+ 2^-12) + (|a| + |t|) 2^-31 + e64`.
fn check_i8_dense(seed: u64, kind: Kind, n: usize, c_in: usize, c_out: usize, with_res: bool) {
    let mut rng = Rng::new(seed);
    let fine = random_set(&mut rng, n, FINE.lo, FINE.size);
    let case = Case::new(kind, &fine);
    let vol = case.volume();
    let w: Vec<i8> = (0..vol * c_out * c_in)
        .map(|_| rng.range_i64(-127, 127) as i8)
        .collect();
    let sw: Vec<f32> = (0..c_out).map(|_| rng.uniform(0.002, 0.02)).collect();
    let b: Vec<i32> = (0..c_out)
        .map(|_| rng.range_i64(-30000, 30000) as i32)
        .collect();
    let x = rng.vec_i8(case.in_coords.len() * c_in);
    let res = rng.vec_i8(case.out_coords.len() * c_out);
    let inp = QuantParams::new(rng.uniform(0.01, 0.1), rng.range_i64(-40, 40) as i32).unwrap();
    let resp = QuantParams::new(rng.uniform(0.01, 0.1), rng.range_i64(-40, 40) as i32).unwrap();
    let relu = seed % 2 == 0;

    // f64 dense reference of the dequantised math.
    let (gin, gout) = grids(kind);
    let xr: Vec<f64> = x
        .iter()
        .map(|&q| inp.scale as f64 * (q as i32 - inp.zero_point) as f64)
        .collect();
    let xd = gin.scatter(&case.in_coords, &xr, c_in);
    let xa: Vec<f64> = xd.iter().map(|v| v.abs()).collect();
    let wr =
        |k: usize, co: usize, ci: usize| sw[co] as f64 * w[(k * c_out + co) * c_in + ci] as f64;
    let wa = |k: usize, co: usize, ci: usize| wr(k, co, ci).abs();
    let y = dense_conv(kind, &xd, gin, gout, c_in, c_out, &wr);
    let ya = dense_conv(kind, &xa, gin, gout, c_in, c_out, &wa);
    let yreal = |o: usize, co: usize| {
        let s = gout.index(case.out_coords[o]).unwrap();
        y[s * c_out + co] + inp.scale as f64 * sw[co] as f64 * b[co] as f64
    };
    // Output scale from the data, so outputs use the int8 range.
    let mut maxabs = 0.0f64;
    for o in 0..case.out_coords.len() {
        for co in 0..c_out {
            maxabs = maxabs.max(yreal(o, co).abs());
        }
    }
    let outp = QuantParams::new(
        ((maxabs / 100.0).max(1e-3)) as f32,
        rng.range_i64(-20, 20) as i32,
    )
    .unwrap();

    let mut rq = vec![Requant::ZERO; c_out];
    let spec = SparseConvI8Config {
        volume: vol,
        c_in,
        c_out,
        layer: I8LayerConfig {
            weights: &w,
            weight_scales: &sw,
            bias: Some(&b),
            input: inp,
            output: outp,
            residual: with_res.then_some(resp),
            act: if relu {
                ActI8::relu(outp.zero_point as i8)
            } else {
                ActI8::identity()
            },
        },
    };
    let conv = SparseConvI8::prepare(&spec, &mut rq).unwrap();
    let map = case.map();
    let mut got = vec![0i8; map.n_out() * c_out];
    let exec = Sequential(3);
    let mut buf = arena_vec(sparse_conv_i8_scratch_bytes(
        c_in,
        c_out,
        exec.part_count(map.n_out()),
    ));
    let mut arena = Arena::new(&mut buf);
    let resv = with_res.then_some(&res[..]);
    sparse_conv_i8(&exec, &conv, &map, &x, resv, &mut got, &mut arena).unwrap();

    let so = outp.scale as f64;
    let zp = outp.zero_point as f64;
    for o in 0..case.out_coords.len() {
        let s = gout.index(case.out_coords[o]).unwrap();
        for co in 0..c_out {
            let a = yreal(o, co) / so;
            let t = if with_res {
                resp.scale as f64 * (res[o * c_out + co] as i32 - resp.zero_point) as f64 / so
            } else {
                0.0
            };
            let mut want = (a + t + zp).clamp(-128.0, 127.0);
            if relu {
                want = want.max(zp);
            }
            let abs_terms =
                (ya[s * c_out + co] + (inp.scale as f64 * sw[co] as f64 * b[co] as f64).abs()) / so;
            let e64 = (vol * c_in + 4) as f64 * U64 * (abs_terms + t.abs());
            let rounding = if with_res { 0.5 + 1.0 / 4096.0 } else { 0.5 };
            let bound = rounding + (a.abs() + t.abs()) / 2_147_483_648.0 + e64;
            let q = got[o * c_out + co] as f64;
            assert!(
                (q - want).abs() <= bound,
                "{kind:?} o={o} co={co}: got {q}, want {want}, bound {bound}"
            );
        }
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(96))]

    #[test]
    fn f32_matches_dense_conv(seed in any::<u64>(), kind in 0u8..3, n in 0usize..160,
                              c_in in 1usize..6, c_out in 1usize..6, with_res in any::<bool>()) {
        check_f32_dense(seed, kind_of(kind), n, c_in, c_out, with_res);
    }

    #[test]
    fn i8_matches_dense_conv_f64(seed in any::<u64>(), kind in 0u8..3, n in 0usize..160,
                                 c_in in 1usize..6, c_out in 1usize..6, with_res in any::<bool>()) {
        check_i8_dense(seed, kind_of(kind), n, c_in, c_out, with_res);
    }
}

// ----------------------------------------- (b) gather-GEMM == reference ----

/// A random int8 conv: weights, scales, bias, parameters, LUT and the
/// activation choice (0 identity, 1 ReLU clamp, 2 LUT).
struct I8P {
    w: Vec<i8>,
    sw: Vec<f32>,
    b: Vec<i32>,
    inp: QuantParams,
    outp: QuantParams,
    res: Option<QuantParams>,
    lut: Lut256,
    act: u8,
}

fn i8_problem(
    rng: &mut Rng,
    case: &Case,
    c_in: usize,
    c_out: usize,
    with_res: bool,
    act: u8,
) -> I8P {
    let vol = case.volume();
    let w: Vec<i8> = (0..vol * c_out * c_in)
        .map(|_| rng.range_i64(-127, 127) as i8)
        .collect();
    let sw: Vec<f32> = (0..c_out).map(|_| rng.uniform(0.001, 0.05)).collect();
    let b: Vec<i32> = (0..c_out)
        .map(|_| rng.range_i64(-100_000, 100_000) as i32)
        .collect();
    let inp = QuantParams::new(rng.uniform(0.01, 0.2), rng.range_i64(-128, 127) as i32).unwrap();
    let outp = QuantParams::new(rng.uniform(0.05, 2.0), rng.range_i64(-128, 127) as i32).unwrap();
    let resp = QuantParams::new(rng.uniform(0.01, 0.2), rng.range_i64(-128, 127) as i32).unwrap();
    let lut = Lut256::for_activation(Activation::Gelu, outp, outp);
    I8P {
        w,
        sw,
        b,
        inp,
        outp,
        res: with_res.then_some(resp),
        lut,
        act: act % 3,
    }
}

#[allow(clippy::too_many_arguments)]
fn run_i8(
    case: &Case,
    c_in: usize,
    c_out: usize,
    p: &I8P,
    x: &[i8],
    res: &[i8],
    exec: Exec,
    reference: bool,
) -> Vec<i8> {
    let act = match p.act {
        0 => ActI8::identity(),
        1 => ActI8::relu(p.outp.zero_point as i8),
        _ => ActI8::Lut(&p.lut),
    };
    let spec = SparseConvI8Config {
        volume: case.volume(),
        c_in,
        c_out,
        layer: I8LayerConfig {
            weights: &p.w,
            weight_scales: &p.sw,
            bias: Some(&p.b),
            input: p.inp,
            output: p.outp,
            residual: p.res,
            act,
        },
    };
    let mut rq = vec![Requant::ZERO; c_out];
    let conv = SparseConvI8::prepare(&spec, &mut rq).unwrap();
    let map = case.map();
    let resv = p.res.map(|_| res);
    let mut out = vec![0x55i8; map.n_out() * c_out];
    if reference {
        sparse_conv_i8_ref(&exec, &conv, &map, x, resv, &mut out).unwrap();
    } else {
        let bytes = sparse_conv_i8_scratch_bytes(c_in, c_out, exec.part_count(map.n_out()));
        let mut buf = arena_vec(bytes);
        let mut arena = Arena::new(&mut buf);
        sparse_conv_i8(&exec, &conv, &map, x, resv, &mut out, &mut arena).unwrap();
    }
    out
}

fn bits(v: &[f32]) -> Vec<u32> {
    v.iter().map(|x| x.to_bits()).collect()
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(128))]

    /// Voxel sets up to ~300 (several 64-row tiles), odd channel counts.
    #[test]
    fn gather_gemm_scatter_is_bit_exact_with_direct(
        seed in any::<u64>(), kind in 0u8..3, n in 0usize..320,
        c_in_i in 0usize..14, c_out in 1usize..20, with_res in any::<bool>(),
        act in 0u8..3, parts_i in 0usize..4,
    ) {
        // Depths around the SIMD kernels' 4-, 16- and 64-wide steps.
        let c_in = [1, 2, 3, 4, 5, 7, 9, 15, 16, 17, 31, 63, 64, 65][c_in_i];
        let mut rng = Rng::new(seed);
        let fine = random_set(&mut rng, n, -5, 10);
        let case = Case::new(kind_of(kind), &fine);
        let parts = PARTS[parts_i];
        // f32: wide magnitudes so rounding order matters.
        let vol = case.volume();
        let w: Vec<f32> = (0..vol * c_out * c_in)
            .map(|_| rng.uniform(-1.0, 1.0) * 10f32.powi(rng.range_i64(-3, 3) as i32))
            .collect();
        let b = rng.vec_f32(c_out, -5.0, 5.0);
        let x: Vec<f32> = (0..case.in_coords.len() * c_in)
            .map(|_| rng.uniform(-1.0, 1.0) * 10f32.powi(rng.range_i64(-3, 3) as i32))
            .collect();
        let res = rng.vec_f32(case.out_coords.len() * c_out, -3.0, 3.0);
        let resv = with_res.then_some(&res[..]);
        let f_act = [Activation::Identity, Activation::Relu, Activation::Gelu][act as usize];
        let r = run_f32(&case, c_in, c_out, &w, &b, &x, resv, f_act, seq(parts), true);
        for isa in isas() {
            let g = run_f32(&case, c_in, c_out, &w, &b, &x, resv, f_act, on(parts, isa), false);
            prop_assert_eq!(bits(&g), bits(&r), "{}", isa.name());
        }

        let p = i8_problem(&mut rng, &case, c_in, c_out, with_res, act);
        let xi = rng.vec_i8(case.in_coords.len() * c_in);
        let ri = rng.vec_i8(case.out_coords.len() * c_out);
        let r = run_i8(&case, c_in, c_out, &p, &xi, &ri, seq(parts), true);
        for isa in isas() {
            let g = run_i8(&case, c_in, c_out, &p, &xi, &ri, on(parts, isa), false);
            prop_assert_eq!(&g, &r, "{}", isa.name());
        }
    }
}

// ------------------------------------------- (c) partition invariance ----

#[test]
fn partition_invariance_1_2_3_7() {
    for (seed, kind) in [
        (1u64, Kind::Subm),
        (2, Kind::Down),
        (3, Kind::Up),
        (4, Kind::Subm),
    ] {
        let mut rng = Rng::new(seed);
        let fine = random_set(&mut rng, 900, -8, 16);
        // The subm map build itself is partitioned: same table for any parts.
        let t1 = subm_table(&fine, &Sequential(1));
        for parts in PARTS {
            assert_eq!(subm_table(&fine, &Sequential(parts)), t1);
        }
        let case = Case::new(kind, &fine);
        let (c_in, c_out) = (5, 7);
        let vol = case.volume();
        let w = rng.vec_f32(vol * c_out * c_in, -1.0, 1.0);
        let b = rng.vec_f32(c_out, -1.0, 1.0);
        let x = rng.vec_f32(case.in_coords.len() * c_in, -1.0, 1.0);
        let res = rng.vec_f32(case.out_coords.len() * c_out, -1.0, 1.0);
        let f1 = bits(&run_f32(
            &case,
            c_in,
            c_out,
            &w,
            &b,
            &x,
            Some(&res),
            Activation::Relu,
            seq(1),
            false,
        ));
        let p = i8_problem(&mut rng, &case, c_in, c_out, true, seed as u8);
        let xi = rng.vec_i8(case.in_coords.len() * c_in);
        let ri = rng.vec_i8(case.out_coords.len() * c_out);
        let i1 = run_i8(&case, c_in, c_out, &p, &xi, &ri, seq(1), false);
        for parts in PARTS {
            for reference in [false, true] {
                let f = run_f32(
                    &case,
                    c_in,
                    c_out,
                    &w,
                    &b,
                    &x,
                    Some(&res),
                    Activation::Relu,
                    seq(parts),
                    reference,
                );
                assert_eq!(bits(&f), f1, "{kind:?} f32 parts={parts} ref={reference}");
                let i = run_i8(&case, c_in, c_out, &p, &xi, &ri, seq(parts), reference);
                assert_eq!(i, i1, "{kind:?} i8 parts={parts} ref={reference}");
            }
        }
    }
}

// -------------------------------------------------------- (d) bad input ----

#[test]
fn hash_capacity_range_and_arena() {
    let mut oh = OwnedHash::new(3);
    let mut h = oh.table(3);
    for c in [[0, 0, 0], [1, 0, 0], [0, 1, 0]] {
        h.insert_or_get(c).unwrap();
    }
    assert_eq!(
        h.insert_or_get([0, 0, 1]),
        Err(Error::CapacityExceeded {
            what: "hash.voxels",
            capacity: 3,
            requested: 4
        })
    );
    assert_eq!(h.insert_or_get([1, 0, 0]), Ok((1, false)));
    assert!(matches!(
        h.insert_or_get([0, COORD_MAX + 1, 0]),
        Err(Error::OutOfRange {
            what: "hash.coord.y",
            ..
        })
    ));
    assert!(matches!(
        pack_key([0, 0, i32::MIN]),
        Err(Error::OutOfRange {
            what: "hash.coord.z",
            ..
        })
    ));
    assert_eq!(h.find([i32::MAX, 0, 0]), None);
    assert_eq!(
        unpack_key(pack_key([COORD_MIN, -1, COORD_MAX]).unwrap()),
        [COORD_MIN, -1, COORD_MAX]
    );

    let (mut k, mut v) = (vec![0u64; 6], vec![0u32; 6]);
    assert!(matches!(
        CoordHash::from_slices(&mut k, &mut v, 2),
        Err(Error::InvalidParameter {
            what: "hash.slots",
            ..
        })
    ));
    let (mut k, mut v) = (vec![0u64; 4], vec![0u32; 4]);
    assert!(matches!(
        CoordHash::from_slices(&mut k, &mut v, 3),
        Err(Error::ShapeMismatch {
            what: "hash.slots",
            ..
        })
    ));
    let (mut k, mut v) = (vec![0u64; 4], vec![0u32; 2]);
    assert!(CoordHash::from_slices(&mut k, &mut v, 1).is_err());

    // hash_bytes is exact for the arena layout.
    for n in [0usize, 1, 5, 1000] {
        let bytes = hash_bytes(n);
        let mut raw = vec![0u8; bytes + 128];
        let skip = raw.as_ptr().align_offset(64);
        {
            let mut a = Arena::new(&mut raw[skip..skip + bytes]);
            let h = CoordHash::in_arena(&mut a, n).unwrap();
            assert_eq!(h.capacity(), n);
            assert!(h.slots() >= 2 * n && h.slots().is_power_of_two());
        }
        if bytes > 0 {
            let mut a = Arena::new(&mut raw[skip..skip + bytes - 1]);
            assert!(matches!(
                CoordHash::in_arena(&mut a, n),
                Err(Error::ArenaTooSmall { .. })
            ));
        }
    }
}

#[test]
fn voxelize_drops_nan_and_out_of_range_and_checks_capacity() {
    let grid = VoxelGrid::new(0.5, [-2.0, -2.0, -1.0], [2.0, 2.0, 1.0]).unwrap();
    #[rustfmt::skip]
    let pts = [
        0.1, 0.1, 0.1, 9.0,   // voxel [0,0,0]
        -0.1, 0.2, 0.3, 9.0,  // [-1,0,0]
        f32::NAN, 0.0, 0.0, 9.0,
        0.2, 0.4, 0.0, 9.0,   // [0,0,0] again
        0.0, f32::INFINITY, 0.0, 9.0,
        3.0, 0.0, 0.0, 9.0,   // out of range (x >= 2)
        -2.0, -2.0, -1.0, 0.0, // on the inclusive min: [-4,-4,-2]
        1.9, 1.9, 0.99, 0.0,  // [3,3,1]
        0.0, 0.0, 1.0, 0.0,   // z == max: out (half-open)
    ];
    let mut oh = OwnedHash::new(8);
    let mut h = oh.table(8);
    let mut coords = vec![[0; 3]; 8];
    let mut pv = vec![0u32; 9];
    let st = voxelize(&pts, 4, &grid, &mut h, &mut coords, &mut pv).unwrap();
    assert_eq!(
        st,
        VoxelizeStats {
            voxels: 4,
            non_finite: 2,
            out_of_range: 2
        }
    );
    assert_eq!(st.dropped(), 4);
    assert_eq!(
        &coords[..4],
        &[[0, 0, 0], [-1, 0, 0], [-4, -4, -2], [3, 3, 1]]
    );
    let n = NO_VOXEL;
    assert_eq!(pv, vec![0, 1, n, 0, n, n, 2, 3, n]);
    assert_eq!(h.find([-1, 0, 0]), Some(1));

    // Capacity: 4 voxels into 3 slots of coords -> error, hash big enough.
    let mut small = vec![[0; 3]; 3];
    assert_eq!(
        voxelize(&pts, 4, &grid, &mut h, &mut small, &mut pv),
        Err(Error::CapacityExceeded {
            what: "voxelize.voxels",
            capacity: 3,
            requested: 4
        })
    );
    // ... and the hash capacity counts too.
    let mut oh2 = OwnedHash::new(2);
    let mut h2 = oh2.table(2);
    assert!(matches!(
        voxelize(&pts, 4, &grid, &mut h2, &mut coords, &mut pv),
        Err(Error::CapacityExceeded {
            what: "voxelize.voxels",
            capacity: 2,
            ..
        })
    ));
    // Shapes and parameters.
    assert!(matches!(
        voxelize(&pts, 2, &grid, &mut h, &mut coords, &mut pv),
        Err(Error::InvalidParameter {
            what: "voxelize.row_len",
            ..
        })
    ));
    assert!(matches!(
        voxelize(&pts[..35], 4, &grid, &mut h, &mut coords, &mut pv),
        Err(Error::ShapeMismatch {
            what: "voxelize.points",
            ..
        })
    ));
    assert!(matches!(
        voxelize(&pts, 4, &grid, &mut h, &mut coords, &mut pv[..8]),
        Err(Error::ShapeMismatch {
            what: "voxelize.point_voxel",
            ..
        })
    ));
    assert!(VoxelGrid::new(0.0, [0.0; 3], [1.0; 3]).is_err());
    assert!(VoxelGrid::new(f32::NAN, [0.0; 3], [1.0; 3]).is_err());
    assert!(matches!(
        VoxelGrid::new(0.1, [0.0, f32::NAN, 0.0], [1.0; 3]),
        Err(Error::NonFinite {
            what: "voxelize.grid.min",
            index: 1
        })
    ));
    assert!(VoxelGrid::new(0.1, [1.0; 3], [1.0; 3]).is_err());
    // A range whose voxels are not packable.
    assert!(matches!(
        VoxelGrid::new(0.001, [-2000.0; 3], [1.0; 3]),
        Err(Error::OutOfRange {
            what: "voxelize.grid.min",
            ..
        })
    ));
    // Empty input.
    let st = voxelize(&[], 4, &grid, &mut h, &mut coords, &mut []).unwrap();
    assert_eq!(st, VoxelizeStats::default());
    assert!(h.is_empty());
}

#[test]
fn downsample_floor_division_and_errors() {
    let fine = [[-1, -1, -1], [0, 0, 0], [-2, 1, 3], [1, 1, 1], [-3, -4, 5]];
    let mut oh = OwnedHash::new(5);
    let mut h = oh.table(5);
    let mut coarse = vec![[0; 3]; 5];
    let mut parent = vec![0u32; 5];
    let n = downsample2(&fine, &mut h, &mut coarse, &mut parent).unwrap();
    assert_eq!(
        &coarse[..n],
        &[[-1, -1, -1], [0, 0, 0], [-1, 0, 1], [-2, -2, 2]]
    );
    assert_eq!(parent, vec![0, 1, 2, 1, 3]);
    check_coarse(&fine, &coarse[..n]);
    // The same through the kernel-map builder.
    let d = down(&fine);
    assert_eq!(d.coarse, &coarse[..n]);
    assert_eq!(d.parent, parent);
    assert_eq!(d.per_offset.iter().sum::<usize>(), 5);
    // Capacity and range.
    let mut c3 = vec![[0; 3]; 3];
    assert!(matches!(
        downsample2(&fine, &mut h, &mut c3, &mut parent),
        Err(Error::CapacityExceeded {
            what: "downsample.voxels",
            capacity: 3,
            ..
        })
    ));
    let far = [[i32::MAX, 0, 0]];
    assert!(matches!(
        downsample2(&far, &mut h, &mut coarse, &mut parent[..1]),
        Err(Error::OutOfRange {
            what: "hash.coord.x",
            ..
        })
    ));
    assert!(matches!(
        downsample2(&fine, &mut h, &mut coarse, &mut parent[..4]),
        Err(Error::ShapeMismatch {
            what: "downsample.parent",
            ..
        })
    ));
    assert_eq!(downsample2(&[], &mut h, &mut coarse, &mut []), Ok(0));
}

#[test]
fn kernel_map_errors_and_empty_sets() {
    let coords = [[0, 0, 0], [1, 0, 0], [5, 5, 5]];
    let mut oh = OwnedHash::new(3);
    let mut h = oh.table(3);
    for c in coords {
        h.insert_or_get(c).unwrap();
    }
    let mut t = vec![0u32; 80];
    assert!(matches!(
        build_subm3(&Sequential(2), &coords, &h, &mut t),
        Err(Error::ShapeMismatch {
            what: "kernel_map.subm3.table",
            expected: 81,
            got: 80
        })
    ));
    // A hash that does not index `coords`.
    let other = [[5, 5, 5], [1, 0, 0], [0, 0, 0]];
    let mut t = vec![0u32; 81];
    assert!(matches!(
        build_subm3(&Sequential(2), &other, &h, &mut t),
        Err(Error::InvalidParameter {
            what: "kernel_map.subm3.hash",
            ..
        })
    ));
    assert!(matches!(
        build_subm3(&Sequential(1), &coords[..2], &h, &mut t[..54]),
        Err(Error::ShapeMismatch {
            what: "kernel_map.subm3.hash",
            ..
        })
    ));
    let m = build_subm3(&Sequential(3), &coords, &h, &mut t).unwrap();
    // Pairs: centre for all 3, +x / -x between the first two.
    let mut want = [0usize; 27];
    want[13] = 3;
    want[14] = 1;
    want[12] = 1;
    assert_eq!(m.pairs_per_offset(), &want);
    assert_eq!(m.input(0, 14), Some(1));
    assert_eq!(m.input(0, 99), None);
    assert_eq!(m.input(7, 13), None);
    // Invalid tables.
    let bad = [NONE, 3, NONE, NONE, NONE, NONE, NONE, NONE];
    assert!(matches!(
        KernelMap::from_table(MapKind::Down2, 3, &bad),
        Err(Error::OutOfRange {
            what: "kernel_map.table",
            ..
        })
    ));
    assert!(matches!(
        KernelMap::from_table(MapKind::Down2, 3, &bad[..7]),
        Err(Error::ShapeMismatch { .. })
    ));
    assert!(KernelMap::from_table(MapKind::Up2, 3, &bad).is_err());
    assert!(matches!(
        KernelMap::from_parents(2, &[0, 2], &[0, 1]),
        Err(Error::OutOfRange {
            what: "kernel_map.parent",
            ..
        })
    ));
    assert!(matches!(
        KernelMap::from_parents(2, &[0, 1], &[0, 8]),
        Err(Error::OutOfRange {
            what: "kernel_map.offset",
            ..
        })
    ));
    // Down map: duplicates, capacity, shapes.
    let dup = [[0, 0, 0], [1, 1, 1], [0, 0, 0]];
    let mut oh = OwnedHash::new(4);
    let mut h = oh.table(4);
    let (mut co, mut ch, mut pa, mut of) =
        (vec![[0; 3]; 4], vec![0u32; 32], vec![0u32; 3], vec![0u8; 3]);
    assert!(matches!(
        build_down2(&dup, &mut h, &mut co, &mut ch, &mut pa, &mut of),
        Err(Error::InvalidParameter {
            what: "kernel_map.down2.fine",
            ..
        })
    ));
    let spread = [[0, 0, 0], [2, 0, 0], [4, 0, 0]];
    assert!(matches!(
        build_down2(
            &spread,
            &mut h,
            &mut co[..2],
            &mut ch[..16],
            &mut pa,
            &mut of
        ),
        Err(Error::CapacityExceeded {
            what: "kernel_map.down2.coarse",
            capacity: 2,
            ..
        })
    ));
    assert!(matches!(
        build_down2(&spread, &mut h, &mut co, &mut ch[..31], &mut pa, &mut of),
        Err(Error::ShapeMismatch {
            what: "kernel_map.down2.children",
            ..
        })
    ));
    assert!(matches!(
        build_down2(&spread, &mut h, &mut co, &mut ch, &mut pa, &mut of[..2]),
        Err(Error::ShapeMismatch {
            what: "kernel_map.down2.offset",
            ..
        })
    ));
    // Empty voxel sets.
    let mut oh = OwnedHash::new(0);
    let h0 = oh.table(0);
    let mut t0: [u32; 0] = [];
    let m0 = build_subm3(&Sequential(7), &[], &h0, &mut t0).unwrap();
    assert_eq!((m0.n_in(), m0.n_out(), m0.total_pairs()), (0, 0, 0));
    let d0 = down(&[]);
    assert!(d0.coarse.is_empty() && d0.per_offset.iter().all(|&c| c == 0));
    for kind in [Kind::Subm, Kind::Down, Kind::Up] {
        let case = Case::new(kind, &[]);
        let w = vec![0.5f32; case.volume() * 2 * 3];
        assert!(run_f32(
            &case,
            3,
            2,
            &w,
            &[0.0; 2],
            &[],
            None,
            Activation::Relu,
            seq(7),
            false
        )
        .is_empty());
        let mut rng = Rng::new(9);
        let p = i8_problem(&mut rng, &case, 3, 2, false, 1);
        assert!(run_i8(&case, 3, 2, &p, &[], &[], seq(7), false).is_empty());
    }
    // Memory need of the down map buffers is what they take.
    assert_eq!(
        down2_map_bytes(10, 6),
        ArenaPlan::new()
            .slice::<[i32; 3]>(6)
            .slice::<u32>(48)
            .slice::<u32>(10)
            .slice::<u8>(10)
            .bytes()
    );
    assert_eq!(subm3_map_bytes(10), 1080);
}

#[test]
fn conv_shape_and_parameter_errors() {
    let mut rng = Rng::new(77);
    let fine = random_set(&mut rng, 40, -3, 6);
    let case = Case::new(Kind::Subm, &fine);
    let map = case.map();
    let n = map.n_out();
    let (c_in, c_out) = (4, 3);
    let w = vec![0.1f32; 27 * c_out * c_in];
    let b = vec![0.0f32; c_out];
    assert!(matches!(
        SparseConvF32::new(27, c_in, c_out, &w[1..], &b, Activation::Identity),
        Err(Error::ShapeMismatch {
            what: "sparse_conv.weights",
            ..
        })
    ));
    assert!(matches!(
        SparseConvF32::new(27, c_in, c_out, &w, &b[1..], Activation::Identity),
        Err(Error::ShapeMismatch {
            what: "sparse_conv.bias",
            ..
        })
    ));
    // Weights for a k2 map used with the k3 map.
    let conv8 = SparseConvF32::new(8, c_in, c_out, &w[..8 * 12], &b, Activation::Identity).unwrap();
    let x = vec![0.5f32; n * c_in];
    let mut out = vec![0.0f32; n * c_out];
    let mut buf = arena_vec(sparse_conv_f32_scratch_bytes(c_in, 16));
    let mut arena = Arena::new(&mut buf);
    let exec = Sequential(2);
    assert!(matches!(
        sparse_conv_f32(&exec, &conv8, &map, &x, None, &mut out, &mut arena),
        Err(Error::ShapeMismatch {
            what: "sparse_conv.kernel_volume",
            expected: 8,
            got: 27
        })
    ));
    let conv = SparseConvF32::new(27, c_in, c_out, &w, &b, Activation::Identity).unwrap();
    assert!(matches!(
        sparse_conv_f32(&exec, &conv, &map, &x[1..], None, &mut out, &mut arena),
        Err(Error::ShapeMismatch {
            what: "sparse_conv.input",
            ..
        })
    ));
    assert!(matches!(
        sparse_conv_f32_ref(&exec, &conv, &map, &x, None, &mut out[1..]),
        Err(Error::ShapeMismatch {
            what: "sparse_conv.output",
            ..
        })
    ));
    assert!(matches!(
        sparse_conv_f32(&exec, &conv, &map, &x, Some(&x[..3]), &mut out, &mut arena),
        Err(Error::ShapeMismatch {
            what: "sparse_conv.residual",
            ..
        })
    ));
    // Scratch: exact bytes work, one byte less fails.
    let bytes = sparse_conv_f32_scratch_bytes(c_in, exec.part_count(n));
    let mut raw = vec![0u8; bytes + 128];
    let skip = raw.as_ptr().align_offset(64);
    {
        let mut a = Arena::new(&mut raw[skip..skip + bytes]);
        sparse_conv_f32(&exec, &conv, &map, &x, None, &mut out, &mut a).unwrap();
    }
    let mut a = Arena::new(&mut raw[skip..skip + bytes - 1]);
    assert!(matches!(
        sparse_conv_f32(&exec, &conv, &map, &x, None, &mut out, &mut a),
        Err(Error::ArenaTooSmall { .. })
    ));

    // int8.
    let wi = vec![1i8; 27 * c_out * c_in];
    let sw = vec![0.01f32; c_out];
    let bi = vec![0i32; c_out];
    let q = QuantParams::new(0.1, 3).unwrap();
    let spec = SparseConvI8Config {
        volume: 27,
        c_in,
        c_out,
        layer: I8LayerConfig {
            weights: &wi,
            weight_scales: &sw,
            bias: Some(&bi),
            input: q,
            output: q,
            residual: None,
            act: ActI8::relu(q.zero_point as i8),
        },
    };
    let mut rq = vec![Requant::ZERO; c_out];
    // The error `prepare` gives for `cfg` (with `c_out` multipliers).
    let prepare_err = |cfg: SparseConvI8Config<'_>| {
        SparseConvI8::prepare(&cfg, &mut vec![Requant::ZERO; c_out]).err()
    };
    let shape_cases = [
        (
            SparseConvI8Config {
                layer: I8LayerConfig {
                    weights: &wi[1..],
                    ..spec.layer
                },
                ..spec
            },
            "sparse_conv.weights",
        ),
        (
            SparseConvI8Config {
                layer: I8LayerConfig {
                    weight_scales: &sw[1..],
                    ..spec.layer
                },
                ..spec
            },
            "sparse_conv.weight_scales",
        ),
        (
            SparseConvI8Config {
                layer: I8LayerConfig {
                    bias: Some(&bi[1..]),
                    ..spec.layer
                },
                ..spec
            },
            "sparse_conv.bias",
        ),
    ];
    for (cfg, name) in shape_cases {
        assert!(
            matches!(prepare_err(cfg), Some(Error::ShapeMismatch { what, .. }) if what == name),
            "{name}"
        );
    }
    assert!(matches!(
        SparseConvI8::prepare(&spec, &mut rq[1..]),
        Err(Error::ShapeMismatch {
            what: "sparse_conv.requant",
            ..
        })
    ));
    // prepare_in carves exactly sparse_conv_i8_prepare_plan (from an aligned
    // start); one byte less is too small.
    let np = sparse_conv_i8_prepare_plan(ArenaPlan::new(), c_out).bytes();
    let mut pbuf = ArenaBuffer::<64>::new();
    let pc = SparseConvI8::prepare_in(&spec, &mut Arena::new(&mut pbuf.as_mut_bytes()[..np]));
    assert_eq!(pc.map(|c| c.c_out()).ok(), Some(c_out));
    assert!(matches!(
        SparseConvI8::prepare_in(&spec, &mut Arena::new(&mut pbuf.as_mut_bytes()[..np - 1])),
        Err(Error::ArenaTooSmall { .. })
    ));
    let mut w128 = wi.clone();
    w128[17] = -128;
    let bad_zp = QuantParams {
        scale: 0.1,
        zero_point: 200,
    };
    let range_cases = [
        (
            SparseConvI8Config {
                layer: I8LayerConfig {
                    weights: &w128,
                    ..spec.layer
                },
                ..spec
            },
            "sparse_conv.weights",
            17,
        ),
        (
            SparseConvI8Config {
                layer: I8LayerConfig {
                    input: bad_zp,
                    ..spec.layer
                },
                ..spec
            },
            "sparse_conv.input",
            0,
        ),
    ];
    for (cfg, name, at) in range_cases {
        assert!(
            matches!(prepare_err(cfg), Some(Error::OutOfRange { what, index, .. }) if what == name && index == at),
            "{name}"
        );
    }
    let neg = [0.01, -0.01, 0.01];
    assert!(prepare_err(SparseConvI8Config {
        layer: I8LayerConfig {
            weight_scales: &neg,
            ..spec.layer
        },
        ..spec
    })
    .is_some());
    // Accumulator bound K * c_in * 255 * 127 <= i32::MAX: 27 * 2456 breaks it.
    let big_c_in = MAX_I8_TERMS / 27 + 1;
    let wb = vec![0i8; 27 * c_out * big_c_in];
    let big = SparseConvI8Config {
        c_in: big_c_in,
        layer: I8LayerConfig {
            weights: &wb,
            ..spec.layer
        },
        ..spec
    };
    assert!(matches!(
        prepare_err(big),
        Some(Error::CapacityExceeded {
            what: "sparse_conv.accumulator_terms",
            capacity: MAX_I8_TERMS,
            ..
        })
    ));
    let ok_c_in = MAX_I8_TERMS / 27;
    let wb = vec![0i8; 27 * c_out * ok_c_in];
    assert!(prepare_err(SparseConvI8Config {
        c_in: ok_c_in,
        layer: I8LayerConfig {
            weights: &wb,
            ..spec.layer
        },
        ..spec
    })
    .is_none());
    assert!((27 * ok_c_in * 255 * 127) as u64 <= i32::MAX as u64);

    let conv = SparseConvI8::prepare(&spec, &mut rq).unwrap();
    let xi = vec![1i8; n * c_in];
    let mut oi = vec![0i8; n * c_out];
    let mut buf = arena_vec(sparse_conv_i8_scratch_bytes(c_in, c_out, 16));
    let mut arena = Arena::new(&mut buf);
    assert!(matches!(
        sparse_conv_i8(
            &exec,
            &conv,
            &map,
            &xi,
            Some(&oi.clone()),
            &mut oi,
            &mut arena
        ),
        Err(Error::InvalidParameter {
            what: "sparse_conv.residual",
            ..
        })
    ));
    assert!(matches!(
        sparse_conv_i8_ref(&exec, &conv, &map, &xi[..4], None, &mut oi),
        Err(Error::ShapeMismatch {
            what: "sparse_conv.input",
            ..
        })
    ));
    let mut tiny = arena_vec(0);
    let mut small = Arena::new(&mut tiny[..1]);
    assert!(matches!(
        sparse_conv_i8(&exec, &conv, &map, &xi, None, &mut oi, &mut small),
        Err(Error::ArenaTooSmall { .. })
    ));
}

/// The largest allowed K * c_in (27 x 2455) on a full 3x3x3 block, at the
/// extreme |W (x - zp)| = 127 * 255 per term: the accumulator reaches
/// -2,146,639,725 without overflow (the test profile has overflow checks)
/// and the output equals the requantisation of the exact i64 sum.
#[test]
fn worst_case_accumulator_does_not_overflow() {
    // The largest depth, and the deepest the SIMD kernels take.
    for c_in in [MAX_I8_TERMS / 27, 1024] {
        for isa in isas() {
            worst_case(c_in, on(2, isa));
        }
    }
}

/// All 27 offsets of a subm k3 site at `127 * (-128 - 127)` per term.
fn worst_case(c_in: usize, exec: Exec) {
    let block: Vec<[i32; 3]> = (0..27).map(subm3_offset).collect();
    let case = Case::new(Kind::Subm, &block);
    let map = case.map();
    let w = vec![127i8; 27 * c_in];
    let exact: i64 = 27 * c_in as i64 * 127 * -255;
    assert!(exact >= i32::MIN as i64);
    let sw = [(100.0 / 2.146e9) as f32];
    let inp = QuantParams::new(1.0, 127).unwrap();
    let outp = QuantParams::new(1.0, 5).unwrap();
    let spec = SparseConvI8Config {
        volume: 27,
        c_in,
        c_out: 1,
        layer: I8LayerConfig {
            weights: &w,
            weight_scales: &sw,
            bias: Some(&[0]),
            input: inp,
            output: outp,
            residual: None,
            act: ActI8::identity(),
        },
    };
    let mut rq = [Requant::ZERO];
    let conv = SparseConvI8::prepare(&spec, &mut rq).unwrap();
    let x = vec![-128i8; 27 * c_in];
    let mut out = vec![0i8; 27];
    let mut buf = arena_vec(sparse_conv_i8_scratch_bytes(c_in, 1, 2));
    let mut arena = Arena::new(&mut buf);
    sparse_conv_i8(&exec, &conv, &map, &x, None, &mut out, &mut arena).unwrap();
    let centre = block.iter().position(|c| *c == [0, 0, 0]).unwrap();
    let want = fourd_core::fixedpoint::requantize_i8(exact as i32, conv.requant()[0], 5);
    assert_eq!(out[centre], want);
    assert!((want as f64 - (exact as f64 * conv.requant()[0].to_real() + 5.0)).abs() <= 0.5 + 1e-9);
    assert!(want > -128, "the check should not be hidden by saturation");
    let mut out_ref = vec![0i8; 27];
    sparse_conv_i8_ref(&exec, &conv, &map, &x, None, &mut out_ref).unwrap();
    assert_eq!(out, out_ref);
}

#[test]
fn zero_channels_and_nan_propagation() {
    let mut rng = Rng::new(5);
    let fine = random_set(&mut rng, 60, -3, 6);
    for kind in [Kind::Subm, Kind::Down, Kind::Up] {
        let case = Case::new(kind, &fine);
        let vol = case.volume();
        // c_in = 0: output = act(bias).
        let b = [-1.0f32, 2.0];
        let out = run_f32(
            &case,
            0,
            2,
            &[],
            &b,
            &[],
            None,
            Activation::Relu,
            seq(3),
            false,
        );
        assert!(out.chunks_exact(2).all(|r| r == [0.0, 2.0]));
        // c_out = 0: nothing to do.
        let x = vec![1.0f32; case.in_coords.len() * 3];
        assert!(run_f32(
            &case,
            3,
            0,
            &[],
            &[],
            &x,
            None,
            Activation::Relu,
            seq(3),
            false
        )
        .is_empty());
        // NaN in one input voxel reaches exactly the outputs that use it.
        let map = case.map();
        let mut x = vec![1.0f32; map.n_in() * 3];
        let bad = map.n_in() / 2;
        x[bad * 3 + 1] = f32::NAN;
        let w = vec![0.25f32; vol * 2 * 3];
        for reference in [false, true] {
            let out = run_f32(
                &case,
                3,
                2,
                &w,
                &[0.0, 0.0],
                &x,
                None,
                Activation::Relu,
                seq(2),
                reference,
            );
            for o in 0..map.n_out() {
                let uses = (0..vol).any(|k| map.input(o, k) == Some(bad));
                assert_eq!(out[o * 2].is_nan(), uses, "{kind:?} o={o}");
                assert_eq!(out[o * 2 + 1].is_nan(), uses);
            }
        }
    }
}

#[test]
fn lut_activation_matches_clamp_relu() {
    let mut rng = Rng::new(11);
    let fine = random_set(&mut rng, 200, -4, 8);
    let case = Case::new(Kind::Subm, &fine);
    let (c_in, c_out) = (6, 5);
    let mut p = i8_problem(&mut rng, &case, c_in, c_out, true, 1);
    let x = rng.vec_i8(case.in_coords.len() * c_in);
    let r = rng.vec_i8(case.out_coords.len() * c_out);
    let relu = run_i8(&case, c_in, c_out, &p, &x, &r, seq(2), false);
    p.lut = Lut256::for_activation(Activation::Relu, p.outp, p.outp);
    p.act = 2;
    assert_eq!(run_i8(&case, c_in, c_out, &p, &x, &r, seq(3), false), relu);
    // A GELU table is applied to the identity output.
    p.act = 0;
    let id = run_i8(&case, c_in, c_out, &p, &x, &r, seq(1), false);
    p.lut = Lut256::for_activation(Activation::Gelu, p.outp, p.outp);
    p.act = 2;
    let gelu = run_i8(&case, c_in, c_out, &p, &x, &r, seq(7), false);
    let want: Vec<i8> = id.iter().map(|&q| p.lut.get(q)).collect();
    assert_eq!(gelu, want);
}

// ----------------------------------------------------- (e) real data ----

const KITTI_VS: f32 = 0.1;
const KITTI_CAP: usize = 1 << 17;

/// Independent voxelisation: std `floor` of the f32 quotient, first-seen order.
fn brute_voxels(pts: &[[f32; 4]]) -> (Vec<[i32; 3]>, Vec<u32>) {
    let mut idx: HashMap<[i32; 3], u32> = HashMap::new();
    let mut coords = Vec::new();
    let mut pv = Vec::new();
    for p in pts {
        let c = [0, 1, 2].map(|a| (p[a] / KITTI_VS).floor() as i32);
        let next = coords.len() as u32;
        let i = *idx.entry(c).or_insert_with(|| {
            coords.push(c);
            next
        });
        pv.push(i);
    }
    (coords, pv)
}

#[test]
fn semantickitti_voxels_and_kernel_map_sizes() {
    let grid = VoxelGrid::new(KITTI_VS, [-100.0, -100.0, -20.0], [100.0, 100.0, 20.0]).unwrap();
    for frame in 0..3 {
        let pts = fourd_testkit::data::kitti_scan(frame);
        assert!(pts.len() > 100_000);
        let flat: Vec<f32> = pts.iter().flatten().copied().collect();

        // Our voxelisation, hash and coordinates in one arena.
        let plan = ArenaPlan::new()
            .slice::<u64>(hash_slots(KITTI_CAP))
            .slice::<u32>(hash_slots(KITTI_CAP));
        assert_eq!(plan.bytes(), hash_bytes(KITTI_CAP));
        let mut buf = arena_vec(hash_bytes(KITTI_CAP));
        let mut arena = Arena::new(&mut buf);
        let mut h = CoordHash::in_arena(&mut arena, KITTI_CAP).unwrap();
        let mut coords = vec![[0; 3]; KITTI_CAP];
        let mut pv = vec![0u32; pts.len()];
        let st = voxelize(&flat, 4, &grid, &mut h, &mut coords, &mut pv).unwrap();
        assert_eq!(st.dropped(), 0);
        let (bc, bpv) = brute_voxels(&pts);
        assert_eq!(
            &coords[..st.voxels],
            &bc[..],
            "frame {frame}: voxel set/order"
        );
        assert_eq!(pv, bpv);

        let mut counts = Vec::new();
        check_level(frame, 1, &coords[..st.voxels], &h, &bc, &mut counts);
        let line: Vec<String> = counts
            .iter()
            .map(|(s, n, p)| format!("s{s}: {n} voxels, {p} k3 pairs"))
            .collect();
        eprintln!(
            "kitti frame {frame} ({} points): {}",
            pts.len(),
            line.join("; ")
        );
    }
}

/// Checks the voxel set `level` at `stride` (with the `hash` the pipeline
/// left for it) against the independent stride-1 set `bc`, its subm k3 map
/// entry by entry and its pairs per offset against a brute-force count, and
/// (below stride 16) the down map to the next stride, then recurses.
fn check_level(
    frame: usize,
    stride: i32,
    level: &[[i32; 3]],
    hash: &CoordHash<'_>,
    bc: &[[i32; 3]],
    counts: &mut Vec<(i32, usize, usize)>,
) {
    // Independent set at this stride: floor(c1 / stride), first seen.
    let mut seen = HashSet::new();
    let want: Vec<[i32; 3]> = bc
        .iter()
        .map(|c| c.map(|v| v.div_euclid(stride)))
        .filter(|c| seen.insert(*c))
        .collect();
    assert_eq!(level, &want[..], "frame {frame} stride {stride}: voxel set");
    let set: HashMap<[i32; 3], usize> = want.iter().enumerate().map(|(i, c)| (*c, i)).collect();

    // Submanifold k3 map vs brute force, entry by entry.
    let mut table = vec![0u32; subm3_table_len(level.len())];
    let m = build_subm3(&Sequential(3), level, hash, &mut table).unwrap();
    let mut brute = [0usize; 27];
    for (o, c) in want.iter().enumerate() {
        for (k, b) in brute.iter_mut().enumerate() {
            let d = subm3_offset(k);
            let nb = set.get(&[c[0] + d[0], c[1] + d[1], c[2] + d[2]]).copied();
            assert_eq!(m.input(o, k), nb);
            *b += nb.is_some() as usize;
        }
    }
    assert_eq!(
        m.pairs_per_offset(),
        &brute[..],
        "frame {frame} stride {stride}"
    );
    assert_eq!(brute[SUBM3_CENTER], level.len());
    // Symmetry: offsets d and -d have the same number of pairs.
    for k in 0..27 {
        assert_eq!(brute[k], brute[26 - k]);
    }
    counts.push((stride, level.len(), m.total_pairs()));
    if stride == 16 {
        return;
    }

    // Down k2 s2 map vs brute-force children counts.
    let cap = level.len();
    let mut oh = OwnedHash::new(cap);
    let mut ch = oh.table(cap);
    let mut coarse = vec![[0; 3]; cap];
    let mut children = vec![0u32; 8 * cap];
    let mut parent = vec![0u32; cap];
    let mut offset = vec![0u8; cap];
    let dm = build_down2(
        level,
        &mut ch,
        &mut coarse,
        &mut children,
        &mut parent,
        &mut offset,
    )
    .unwrap();
    let mut brute_children = [0usize; 8];
    let mut seen = HashSet::new();
    for p in level.iter().map(|c| c.map(|v| v.div_euclid(2))) {
        if !seen.insert(p) {
            continue;
        }
        for (k, b) in brute_children.iter_mut().enumerate() {
            let d = k2_offset(k);
            *b += set.contains_key(&[2 * p[0] + d[0], 2 * p[1] + d[1], 2 * p[2] + d[2]]) as usize;
        }
    }
    assert_eq!(
        dm.children_per_offset(),
        &brute_children[..],
        "frame {frame} stride {stride}"
    );
    assert_eq!(dm.down().total_pairs(), level.len());
    assert_eq!(dm.up().total_pairs(), level.len());
    for (f, c) in level.iter().enumerate() {
        let p = dm.parent[f] as usize;
        assert_eq!(dm.coarse[p], c.map(|v| v.div_euclid(2)));
        assert_eq!(dm.children[p * 8 + dm.offset[f] as usize], f as u32);
    }
    check_level(frame, stride * 2, dm.coarse, &ch, bc, counts);
}
