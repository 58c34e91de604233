//! The decoder heads (core/src/graph/heads.rs) at the embedded sizes (D 64,
//! T 32, C + 1 = 17, N 3000 points into 700 stride-2 voxels): f32 vs a
//! direct f64 evaluation, int8 mask logits vs the f64 evaluation of the
//! dequantised math within a derived bound, per-layer int8 vs f32 SQNR after
//! min/max calibration (tests/support/calib.rs), 1 vs 3 executor parts,
//! exact arena and bad shapes.
//!
//! Data: point features and queries N(0, 1) (LayerNorm-like), class weights
//! N(0, 1/D), biases U(-0.05, 0.05); 5 % of the points in no voxel.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use fourd_core::arena::{Arena, ARENA_ALIGN};
use fourd_core::exec::Sequential;
use fourd_core::fixedpoint::{Activation, QuantParams};
use fourd_core::graph::backend::{
    F32Backend, I8Backend, LinearI8Layer, NoObserver, NoParams, Numerics, Observer,
};
use fourd_core::graph::heads::{
    class_logits, mask_logits, mask_logits_i8_scratch_bytes, mask_pool, mask_pool_scratch_bytes,
    MaskHeadF32, MaskHeadI8, MaskHeadI8Config, MaskPoolI8, MASK_HEAD_I8_MAX_D,
};
use fourd_core::graph::Ctx;
use fourd_core::kernels::epilogue::{ActI8, I8LayerConfig};
use fourd_core::kernels::linear::{LinearF32, LinearI8, LinearI8Config};
use fourd_core::kernels::scatter_mean::{scatter_mean_scratch_len, VoxelPoints, NOT_VOXELISED};
use fourd_core::Error;
use fourd_testkit::calib::{
    layer_sqnr_db, quantise_bias, quantise_weights_per_channel, Ranges, Record,
};
use fourd_testkit::rng::Rng;

const D: usize = 64;
const T: usize = 32;
const C1: usize = 17;
const N: usize = 3000;
const NV: usize = 700;
const STRIDE: u32 = 2;
/// Name prefix of the heads under test.
const P: &str = "decoder";
const POOL: &str = "decoder.mask_pool.s2";
const NAMES: [&str; 3] = ["decoder.mask_logits", "decoder.class_logits", POOL];

type Fb = F32Backend;
type Ib = I8Backend;
static SEQ: [Sequential; 2] = [Sequential(1), Sequential(3)];

struct Inputs<E> {
    z: Vec<E>,
    q: Vec<E>,
}

fn inputs(seed: u64) -> Inputs<f32> {
    let mut r = Rng::new(seed);
    let mut g = |n: usize| (0..n).map(|_| r.normal() as f32).collect::<Vec<_>>();
    Inputs {
        z: g(N * D),
        q: g(T * D),
    }
}

struct ClassParams {
    w: Vec<f32>,
    b: Vec<f32>,
}

fn class_params(seed: u64) -> ClassParams {
    let mut r = Rng::new(seed);
    let s = 1.0 / (D as f64).sqrt();
    ClassParams {
        w: (0..C1 * D).map(|_| (r.normal() * s) as f32).collect(),
        b: r.vec_f32(C1, -0.05, 0.05),
    }
}

fn point_voxel(seed: u64) -> Vec<u32> {
    let mut r = Rng::new(seed);
    (0..N)
        .map(|_| {
            if r.unit() < 0.05 {
                NOT_VOXELISED
            } else {
                r.range_i64(0, NV as i64 - 1) as u32
            }
        })
        .collect()
}

fn map(pv: &[u32], nv: usize) -> VoxelPoints<'static> {
    let s = Box::leak(vec![0u32; scatter_mean_scratch_len(pv.len(), nv)].into_boxed_slice());
    VoxelPoints::build(pv, nv, s).unwrap()
}

struct Heads<'m, B: Numerics> {
    mask: B::MaskHead<'m>,
    class: B::Linear<'m>,
    pool: B::ScatterMean<'m>,
}

fn scratch<B: Numerics>() -> usize {
    B::mask_logits_scratch_bytes(T, D).max(mask_pool_scratch_bytes::<B::Elem>(NV, T))
}

struct Out<E> {
    mp: Vec<E>,
    cls: Vec<E>,
    mv: Vec<E>,
}

fn run<B: Numerics, O: Observer>(
    be: &Sequential,
    w: &Heads<'_, B>,
    x: &Inputs<B::Elem>,
    vp: &VoxelPoints<'_>,
    obs: &mut O,
) -> Out<B::Elem> {
    let bytes = scratch::<B>();
    let mut buf = vec![0u8; bytes + ARENA_ALIGN];
    let mut arena = Arena::new(&mut buf);
    let mut o = Out {
        mp: vec![B::Elem::default(); N * T],
        cls: vec![B::Elem::default(); T * C1],
        mv: vec![B::Elem::default(); T * NV],
    };
    mask_logits::<B, _, _>(
        &mut Ctx::new(be, &mut arena, obs),
        (P, &w.mask),
        N,
        (&x.z, &x.q),
        &mut o.mp,
    )
    .unwrap();
    class_logits::<B, _, _>(
        &mut Ctx::new(be, &mut Arena::new(&mut []), obs),
        (P, &w.class),
        T,
        &x.q,
        &mut o.cls,
    )
    .unwrap();
    mask_pool::<B, _, _>(
        &mut Ctx::new(be, &mut arena, obs),
        (P, &w.pool),
        (STRIDE, vp),
        T,
        &o.mp,
        &mut o.mv,
    )
    .unwrap();
    assert_eq!(arena.used(), 0);
    o
}

fn f32_heads(p: &ClassParams) -> Heads<'_, Fb> {
    Heads {
        mask: MaskHeadF32 { d: D, t: T },
        class: LinearF32::new(D, C1, &p.w, Some(&p.b), Activation::Identity).unwrap(),
        pool: NoParams,
    }
}

fn i8_heads(p: &ClassParams, r: &Ranges) -> Heads<'static, Ib> {
    let mut arena = Arena::new(Box::leak(vec![0u8; 1 << 16].into_boxed_slice()));
    let (zp, qp) = (r.params("points"), r.params("queries"));
    let mp = r.params("decoder.mask_logits");
    let mask = MaskHeadI8::prepare_in(
        &MaskHeadI8Config {
            d: D,
            t: T,
            points: zp,
            queries: qp,
            output: mp,
        },
        &mut arena,
    )
    .unwrap();
    let qw = quantise_weights_per_channel(&p.w, C1);
    let bias: &'static [i32] = Box::leak(quantise_bias(&p.b, qp.scale, &qw.scales).into());
    let (wq, ws): (&'static [i8], &'static [f32]) =
        (Box::leak(qw.q.into()), Box::leak(qw.scales.into()));
    let out = r.params("decoder.class_logits");
    let class = LinearI8Layer::int8(
        LinearI8::prepare_in(
            &LinearI8Config {
                c_in: D,
                c_out: C1,
                layer: I8LayerConfig {
                    weights: wq,
                    weight_scales: ws,
                    bias: Some(bias),
                    input: qp,
                    output: out,
                    residual: None,
                    act: ActI8::identity(),
                },
            },
            &mut arena,
        )
        .unwrap(),
        out,
    );
    Heads {
        mask,
        class,
        pool: MaskPoolI8::new(mp, r.params(POOL)).unwrap(),
    }
}

fn quantise(x: &Inputs<f32>, r: &Ranges) -> Inputs<i8> {
    let q = |name: &str, v: &[f32]| -> Vec<i8> {
        let p = r.params(name);
        v.iter().map(|&x| p.quantize(x)).collect()
    };
    Inputs {
        z: q("points", &x.z),
        q: q("queries", &x.q),
    }
}

/// `gamma_k = k u / (1 - k u)`, `u = 2^-24`: the bound of a k-term f32
/// recursive sum relative to the sum of the magnitudes.
fn gamma(k: usize) -> f64 {
    let ku = k as f64 * 2f64.powi(-24);
    ku / (1.0 - ku)
}

#[test]
fn f32_heads_match_f64() {
    let p = class_params(11);
    let x = inputs(12);
    let pv = point_voxel(13);
    let vp = map(&pv, NV);
    let o = run(&SEQ[0], &f32_heads(&p), &x, &vp, &mut NoObserver);
    // Mask logits: D products (each exact in f64, rounded once in f32) and
    // D - 1 additions: |err| <= gamma_D * sum_c |z_c q_c|.
    let mut worst = 0.0f64;
    for i in 0..N {
        for t in 0..T {
            let (mut e, mut a) = (0.0f64, 0.0f64);
            for c in 0..D {
                let pr = x.z[i * D + c] as f64 * x.q[t * D + c] as f64;
                e += pr;
                a += pr.abs();
            }
            let err = (o.mp[i * T + t] as f64 - e).abs();
            assert!(err <= gamma(D) * a, "mp[{i},{t}] err {err} vs {a}");
            worst = worst.max(err / a);
        }
    }
    println!("mask logits: worst |err| / sum|z q| = {worst:.2e}");
    // Class logits: D products, D - 1 additions, + bias: gamma_{D+1}.
    for t in 0..T {
        for k in 0..C1 {
            let (mut e, mut a) = (p.b[k] as f64, p.b[k].abs() as f64);
            for c in 0..D {
                let pr = x.q[t * D + c] as f64 * p.w[k * D + c] as f64;
                e += pr;
                a += pr.abs();
            }
            let err = (o.cls[t * C1 + k] as f64 - e).abs();
            assert!(err <= gamma(D + 1) * a, "cls[{t},{k}] err {err}");
        }
    }
    // Mask pool of the f32 logits: k - 1 additions then one division:
    // |err| <= gamma_{k-1} sum|x| / k + u |mean| (+ tiny second order),
    // bounded by gamma_k * sum|x| / k. Transposed layout: out[t * NV + v].
    let mut counts = vec![0usize; NV];
    for &v in &pv {
        if v != NOT_VOXELISED {
            counts[v as usize] += 1;
        }
    }
    for (v, &count) in counts.iter().enumerate() {
        let pts: Vec<usize> = (0..N).filter(|&i| pv[i] == v as u32).collect();
        assert_eq!(pts.len(), count);
        for t in 0..T {
            let got = o.mv[t * NV + v] as f64;
            if pts.is_empty() {
                assert_eq!(got, 0.0);
                continue;
            }
            let k = pts.len();
            let s: f64 = pts.iter().map(|&i| o.mp[i * T + t] as f64).sum();
            let a: f64 = pts.iter().map(|&i| (o.mp[i * T + t] as f64).abs()).sum();
            let err = (got - s / k as f64).abs();
            assert!(err <= gamma(k) * a / k as f64, "mv[{t},{v}] err {err}");
        }
    }
    assert!(counts.contains(&0), "some empty voxel is exercised");
}

fn calibrate(p: &ClassParams, vp: &VoxelPoints<'_>) -> Ranges {
    let mut r = Ranges::default();
    for s in 100..103 {
        let x = inputs(s);
        r.add("points", x.z.iter().copied());
        r.add("queries", x.q.iter().copied());
        run(&SEQ[0], &f32_heads(p), &x, vp, &mut r);
    }
    r
}

/// Measured (class seed 21, inputs seed 5, calibrated on seeds 100..102):
/// mask_logits 34.1 dB, class_logits 37.9 dB, mask_pool.s2 32.3 dB (worst);
/// bound 30 dB = measured worst minus a 2.3 dB margin.
const SQNR_BOUND_DB: f64 = 30.0;

#[test]
fn int8_sqnr_bound_and_partitions() {
    let p: &'static ClassParams = Box::leak(Box::new(class_params(21)));
    let pv = point_voxel(22);
    let vp = map(&pv, NV);
    let ranges = calibrate(p, &vp);
    let fw = f32_heads(p);
    let iw = i8_heads(p, &ranges);
    let x = inputs(5);
    let xq = quantise(&x, &ranges);
    let mut rf = Record::default();
    let of = run(&SEQ[0], &fw, &x, &vp, &mut rf);
    let mut ri = Record::default();
    let oi = run(&SEQ[0], &iw, &xq, &vp, &mut ri);
    assert_eq!(rf.order, NAMES);
    assert_eq!(ri.order, NAMES);
    assert_eq!(rf.shape[NAMES[0]], [N, T]);
    assert_eq!(rf.shape[NAMES[1]], [T, C1]);
    assert_eq!(rf.shape[POOL], [T, NV]);
    let mut worst = f64::INFINITY;
    for name in NAMES {
        assert_eq!(rf.shape[name], ri.shape[name]);
        let s = layer_sqnr_db(&rf, &ri, name);
        println!("  {name:<28} {s:6.1} dB");
        worst = worst.min(s);
        assert!(s >= SQNR_BOUND_DB, "{name}: {s:.1} dB");
    }
    println!("  worst {worst:.1} dB");

    // int8 mask logits vs the f64 evaluation of the dequantised math:
    // |q_out - (exact / s_out + zp_out)| <= 1/2 (output rounding)
    //   + sum_c |z_c| * s_w (1/2 + 255 2^-31) / s_out   (query requantisation
    //     to the symmetric scale s_w = s_q m / 127, one rounding each)
    //   + |exact / s_out| * 2^-30                       (Q0.31 multipliers)
    // both sides saturated to [-128, 127] (saturation only shrinks it).
    let (zp, qp, op) = (
        ranges.params("points"),
        ranges.params("queries"),
        ranges.params("decoder.mask_logits"),
    );
    let m = (128 + qp.zero_point).max(127 - qp.zero_point) as f64;
    let s_w = qp.scale as f64 * m / 127.0;
    let mut worst_lsb = 0.0f64;
    for i in 0..N {
        for t in 0..T {
            let (mut e, mut za) = (0.0f64, 0.0f64);
            for c in 0..D {
                let zr = zp.scale as f64 * (xq.z[i * D + c] as i32 - zp.zero_point) as f64;
                let qr = qp.scale as f64 * (xq.q[t * D + c] as i32 - qp.zero_point) as f64;
                e += zr * qr;
                za += zr.abs();
            }
            let ideal = e / op.scale as f64;
            let bound = 0.5
                + za * s_w * (0.5 + 255.0 * 2f64.powi(-31)) / op.scale as f64
                + ideal.abs() * 2f64.powi(-30);
            let want = (ideal + op.zero_point as f64).clamp(-128.0, 127.0);
            let err = (oi.mp[i * T + t] as f64 - want).abs();
            assert!(err <= bound, "mp[{i},{t}] {err} > {bound}");
            worst_lsb = worst_lsb.max(err);
        }
    }
    println!("  int8 mask logits vs f64: worst {worst_lsb:.2} LSB");

    // 1 vs 3 parts: bit-identical, int8 and f32.
    let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
    for ex in &SEQ {
        let mut r2 = Record::default();
        let o2 = run(ex, &iw, &xq, &vp, &mut r2);
        assert_eq!((&o2.mp, &o2.cls, &o2.mv), (&oi.mp, &oi.cls, &oi.mv));
        assert_eq!(r2.raw, ri.raw, "{ex:?}");
        let o3 = run(ex, &fw, &x, &vp, &mut NoObserver);
        assert_eq!(bits(&o3.mp), bits(&of.mp));
        assert_eq!(bits(&o3.cls), bits(&of.cls));
        assert_eq!(bits(&o3.mv), bits(&of.mv));
    }
}

#[test]
fn arena_and_bad_shapes() {
    let p = class_params(3);
    let x = inputs(4);
    let pv = point_voxel(6);
    let vp = map(&pv, NV);
    let w = f32_heads(&p);
    let be = &SEQ[1];
    let obs = &mut NoObserver;
    // Exact scratch (int8 mask logits, either pool): one byte less fails.
    assert_eq!(Fb::mask_logits_scratch_bytes(T, D), 0);
    assert_eq!(
        Ib::mask_logits_scratch_bytes(T, D),
        mask_logits_i8_scratch_bytes(T, D)
    );
    assert_eq!(mask_logits_i8_scratch_bytes(T, D), T * D + 4 * T);
    let bytes = mask_pool_scratch_bytes::<f32>(NV, T);
    assert_eq!(bytes, 4 * NV * T);
    let mut buf = vec![0u8; bytes + ARENA_ALIGN];
    let start = buf.as_ptr().align_offset(ARENA_ALIGN);
    let mut mp = vec![0.0f32; N * T];
    let mut mv = vec![0.0f32; T * NV];
    mask_logits::<Fb, _, _>(
        &mut Ctx::new(be, &mut Arena::new(&mut []), obs),
        (P, &w.mask),
        N,
        (&x.z, &x.q),
        &mut mp,
    )
    .unwrap();
    {
        let mut a = Arena::new(&mut buf[start..start + bytes - 1]);
        let e = mask_pool::<Fb, _, _>(
            &mut Ctx::new(be, &mut a, obs),
            (P, &w.pool),
            (STRIDE, &vp),
            T,
            &mp,
            &mut mv,
        );
        assert!(matches!(e, Err(Error::ArenaTooSmall { .. })), "{e:?}");
    }
    let mut a = Arena::new(&mut buf[start..start + bytes]);
    mask_pool::<Fb, _, _>(
        &mut Ctx::new(be, &mut a, obs),
        (P, &w.pool),
        (STRIDE, &vp),
        T,
        &mp,
        &mut mv,
    )
    .unwrap();

    // int8: exact mask-logit scratch.
    let mut ranges = Ranges::default();
    ranges.add("points", x.z.iter().copied());
    ranges.add("queries", x.q.iter().copied());
    run(be, &w, &x, &vp, &mut ranges);
    let iw = i8_heads(&p, &ranges);
    let xq = quantise(&x, &ranges);
    let ib = &SEQ[1];
    let ib_bytes = mask_logits_i8_scratch_bytes(T, D);
    let mut ibuf = vec![0u8; ib_bytes + ARENA_ALIGN];
    let istart = ibuf.as_ptr().align_offset(ARENA_ALIGN);
    let mut mpq = vec![0i8; N * T];
    {
        let mut a = Arena::new(&mut ibuf[istart..istart + ib_bytes - 1]);
        let e = mask_logits::<Ib, _, _>(
            &mut Ctx::new(ib, &mut a, obs),
            (P, &iw.mask),
            N,
            (&xq.z, &xq.q),
            &mut mpq,
        );
        assert!(matches!(e, Err(Error::ArenaTooSmall { .. })), "{e:?}");
    }
    let mut a = Arena::new(&mut ibuf[istart..istart + ib_bytes]);
    mask_logits::<Ib, _, _>(
        &mut Ctx::new(ib, &mut a, obs),
        (P, &iw.mask),
        N,
        (&xq.z, &xq.q),
        &mut mpq,
    )
    .unwrap();

    // Shapes, checked before anything is observed.
    let shape_err = |e: Result<(), Error>, what: &str| match e {
        Err(Error::ShapeMismatch { what: w, .. }) => assert_eq!(w, what),
        other => panic!("{what}: {other:?}"),
    };
    let mut big = vec![0u8; 1 << 20];
    let mut r = Record::default();
    let mut ar = Arena::new(&mut big);
    shape_err(
        mask_logits::<Fb, _, _>(
            &mut Ctx::new(be, &mut ar, &mut r),
            (P, &w.mask),
            N,
            (&x.z[1..], &x.q),
            &mut mp,
        ),
        "decoder.mask_logits.points",
    );
    shape_err(
        mask_logits::<Fb, _, _>(
            &mut Ctx::new(be, &mut ar, &mut r),
            (P, &w.mask),
            N,
            (&x.z, &x.q[1..]),
            &mut mp,
        ),
        "decoder.mask_logits.queries",
    );
    shape_err(
        mask_logits::<Fb, _, _>(
            &mut Ctx::new(be, &mut ar, &mut r),
            (P, &w.mask),
            N,
            (&x.z, &x.q),
            &mut mp[1..],
        ),
        "decoder.mask_logits.out",
    );
    shape_err(
        mask_logits::<Fb, _, _>(
            &mut Ctx::new(be, &mut ar, &mut r),
            (P, &w.mask),
            N + 1,
            (&x.z, &x.q),
            &mut mp,
        ),
        "decoder.mask_logits.points",
    );
    let mut cls = vec![0.0f32; T * C1];
    shape_err(
        class_logits::<Fb, _, _>(
            &mut Ctx::new(be, &mut Arena::new(&mut []), &mut r),
            (P, &w.class),
            T,
            &x.q[1..],
            &mut cls,
        ),
        "decoder.class_logits.queries",
    );
    shape_err(
        class_logits::<Fb, _, _>(
            &mut Ctx::new(be, &mut Arena::new(&mut []), &mut r),
            (P, &w.class),
            T,
            &x.q,
            &mut cls[1..],
        ),
        "decoder.class_logits.out",
    );
    shape_err(
        mask_pool::<Fb, _, _>(
            &mut Ctx::new(be, &mut ar, &mut r),
            (P, &w.pool),
            (STRIDE, &vp),
            T,
            &mp[1..],
            &mut mv,
        ),
        "decoder.mask_pool.logits",
    );
    shape_err(
        mask_pool::<Fb, _, _>(
            &mut Ctx::new(be, &mut ar, &mut r),
            (P, &w.pool),
            (STRIDE, &vp),
            T,
            &mp,
            &mut mv[1..],
        ),
        "decoder.mask_pool.out",
    );
    shape_err(
        mask_logits::<Ib, _, _>(
            &mut Ctx::new(ib, &mut ar, &mut r),
            (P, &iw.mask),
            N,
            (&xq.z, &xq.q[1..]),
            &mut mpq,
        ),
        "decoder.mask_logits.queries",
    );
    assert!(r.order.is_empty(), "nothing observed before the checks");

    // Bad int8 parameters.
    let cfg = MaskHeadI8Config {
        d: MASK_HEAD_I8_MAX_D + 1,
        t: 1,
        points: QuantParams::new(0.1, 0).unwrap(),
        queries: QuantParams::new(0.1, 3).unwrap(),
        output: QuantParams::new(1.0, 0).unwrap(),
    };
    let mut rq = [Default::default(); 1];
    let e = MaskHeadI8::prepare(&cfg, &mut rq).map(|_| ());
    assert!(
        matches!(
            e,
            Err(Error::OutOfRange {
                what: "mask_head.d",
                ..
            })
        ),
        "{e:?}"
    );
    let e = MaskHeadI8::prepare(&MaskHeadI8Config { d: D, t: 2, ..cfg }, &mut rq).map(|_| ());
    shape_err(e, "mask_head.requant");
    let bad = QuantParams {
        scale: f32::NAN,
        zero_point: 0,
    };
    let e = MaskHeadI8::prepare(
        &MaskHeadI8Config {
            d: D,
            output: bad,
            ..cfg
        },
        &mut rq,
    );
    assert!(matches!(e, Err(Error::InvalidParameter { .. })), "{e:?}");

    // Empty: no points, no voxels, no queries.
    let empty_map = map(&[], 0);
    let mut none: Vec<f32> = vec![];
    mask_logits::<Fb, _, _>(
        &mut Ctx::new(be, &mut ar, &mut r),
        (P, &w.mask),
        0,
        (&[], &x.q),
        &mut none,
    )
    .unwrap();
    mask_pool::<Fb, _, _>(
        &mut Ctx::new(be, &mut ar, &mut r),
        (P, &w.pool),
        (1, &empty_map),
        T,
        &[],
        &mut none,
    )
    .unwrap();
    let w0 = Heads::<Fb> {
        mask: MaskHeadF32 { d: D, t: 0 },
        ..f32_heads(&p)
    };
    let mut r0 = Record::default();
    mask_logits::<Fb, _, _>(
        &mut Ctx::new(be, &mut ar, &mut r0),
        (P, &w0.mask),
        N,
        (&x.z, &[]),
        &mut none,
    )
    .unwrap();
    assert_eq!(r0.shape["decoder.mask_logits"], [N, 0]);
    class_logits::<Fb, _, _>(
        &mut Ctx::new(be, &mut Arena::new(&mut []), &mut r),
        (P, &w0.class),
        0,
        &[],
        &mut none,
    )
    .unwrap();
    assert_eq!(r.shape["decoder.mask_pool.s1"], [T, 0]);
    assert_eq!(ar.used(), 0);
}

#[test]
fn f32_nan_propagates_to_its_rows_only() {
    let p = class_params(31);
    let mut x = inputs(32);
    let pv = point_voxel(33);
    let vp = map(&pv, NV);
    let i = (0..N).find(|&i| pv[i] != NOT_VOXELISED).unwrap();
    x.z[i * D + 5] = f32::NAN;
    let o = run(&SEQ[1], &f32_heads(&p), &x, &vp, &mut NoObserver);
    for r in 0..N {
        let row = &o.mp[r * T..(r + 1) * T];
        assert!(row.iter().all(|v| v.is_nan() == (r == i)), "row {r}");
    }
    let v = pv[i] as usize;
    for t in 0..T {
        for u in 0..NV {
            assert_eq!(o.mv[t * NV + u].is_nan(), u == v, "mv[{t},{u}]");
        }
    }
    assert!(o.cls.iter().all(|c| c.is_finite()));
}
