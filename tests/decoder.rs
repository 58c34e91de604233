//! One panoptic-decoder fusion block through the `Numerics` trait at the
//! embedded sizes (D 64, 4 heads, T 32, FFN 256, N 2000 voxels, M 1000
//! image features): per-layer SQNR of int8 vs f32 after a per-tensor
//! min/max calibration (tests/support/calib.rs), determinism, 1 vs 3
//! executor parts, arena sizing and bad shapes.
//!
//! Weights: seeded, linear `N(0, 1/c_in)` weights and U(-0.05, 0.05)
//! biases (per-channel symmetric int8, int32 bias at `s_in s_w`), LayerNorm
//! gamma 1 + U(-0.1, 0.1), beta U(-0.1, 0.1); alpha 1 for both masks (the
//! voxel mask `T x N` and the image mask `T x M`, gathered from it: image
//! row `j` takes the mask column of a random voxel `v(j)`, as the decoder
//! does, so int8 quantises it with the voxel mask's parameters).
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::collections::HashMap;

use fourd_core::arena::{Arena, ARENA_ALIGN};
use fourd_core::exec::{Executor, Sequential};
use fourd_core::fixedpoint::Activation;
use fourd_core::graph::backend::{
    AddF32, AddI8Layer, AttentionI8Layer, F32Backend, I8Backend, LayerNormI8Layer, LinearI8Layer,
    NoObserver, Numerics, Observer,
};
use fourd_core::graph::decoder::{
    fusion_block, fusion_block_scratch_bytes, AttentionWeights, FfnWeights, FusionBlockInputs,
    FusionBlockWeights, HalfBlockWeights,
};
use fourd_core::graph::Ctx;
use fourd_core::kernels::add::AddI8;
use fourd_core::kernels::attention::{AttentionConfig, AttentionQuant};
use fourd_core::kernels::epilogue::{ActI8, I8LayerConfig};
use fourd_core::kernels::layer_norm::{LayerNormChannelI8, LayerNormF32, LayerNormI8};
use fourd_core::kernels::linear::{LinearF32, LinearI8, LinearI8Config};
use fourd_core::Error;
use fourd_testkit::calib::{
    layer_sqnr_db, quantise_bias, quantise_weights_per_channel, Ranges, Record,
};
use fourd_testkit::rng::Rng;

const D: usize = 64;
const HEADS: usize = 4;
const T: usize = 32;
const FFN: usize = 256;
const N: usize = 2000;
const M: usize = 1000;
const EPS: f32 = 1e-5;
const B: usize = 0;

type Fb = F32Backend;
type Ib = I8Backend;
static SEQ: [Sequential; 2] = [Sequential(1), Sequential(3)];

const ATTNS: [&str; 4] = ["xattn_voxel", "sattn1", "xattn_image", "sattn2"];
const FFNS: [&str; 2] = ["ffn1", "ffn2"];
/// Stream input name of each sub-layer, in order.
const STREAM_IN: [(&str, &str); 6] = [
    ("xattn_voxel", "queries"),
    ("sattn1", "norm1"),
    ("ffn1", "norm2"),
    ("xattn_image", "norm3"),
    ("sattn2", "norm4"),
    ("ffn2", "norm5"),
];

fn n(sub: &str, leaf: &str) -> String {
    if leaf.is_empty() {
        format!("decoder.block{B}.{sub}")
    } else {
        format!("decoder.block{B}.{sub}.{leaf}")
    }
}
fn stream_in(sub: &str) -> String {
    let s = STREAM_IN.iter().find(|(a, _)| *a == sub).unwrap().1;
    if s == "queries" {
        s.to_string()
    } else {
        n(s, "")
    }
}

struct F32Params {
    lin: HashMap<String, (usize, usize, Vec<f32>, Vec<f32>)>,
    ln: HashMap<String, (Vec<f32>, Vec<f32>)>,
}

fn init(seed: u64) -> F32Params {
    let mut rng = Rng::new(seed);
    let mut p = F32Params {
        lin: HashMap::new(),
        ln: HashMap::new(),
    };
    let mut lin = |name: String, ci: usize, co: usize, rng: &mut Rng| {
        let std = (1.0 / ci as f64).sqrt();
        let w = (0..ci * co).map(|_| (rng.normal() * std) as f32).collect();
        let b = rng.vec_f32(co, -0.05, 0.05);
        p.lin.insert(name, (ci, co, w, b));
    };
    for a in ATTNS {
        for l in ["q", "k", "v", "out"] {
            lin(n(a, l), D, D, &mut rng);
        }
    }
    for f in FFNS {
        lin(n(f, "fc1"), D, FFN, &mut rng);
        lin(n(f, "fc2"), FFN, D, &mut rng);
    }
    for i in 1..=6 {
        let g = rng.vec_f32(D, 0.9, 1.1);
        let b = rng.vec_f32(D, -0.1, 0.1);
        p.ln.insert(n(&format!("norm{i}"), ""), (g, b));
    }
    p
}

struct Inputs<T> {
    queries: Vec<T>,
    query_pos: Vec<T>,
    voxels: Vec<T>,
    voxel_pos: Vec<T>,
    mask: Vec<T>,
    image: Vec<T>,
    image_pos: Vec<T>,
    image_mask: Vec<T>,
}

const INPUTS: [&str; 7] = [
    "queries",
    "query_pos",
    "voxels",
    "voxel_pos",
    "mask",
    "image",
    "image_pos",
];

fn inputs(seed: u64) -> Inputs<f32> {
    let mut r = Rng::new(seed);
    let normal =
        |k: usize, r: &mut Rng| -> Vec<f32> { (0..k).map(|_| r.normal() as f32).collect() };
    let pos = |rows: usize, r: &mut Rng| -> Vec<f32> {
        let ph = r.vec_f32(rows, 0.0, 6.3);
        (0..rows * D)
            .map(|i| ((i % D) as f32 * 0.37 + ph[i / D]).sin())
            .collect()
    };
    let queries = normal(T * D, &mut r);
    let query_pos = normal(T * D, &mut r).iter().map(|x| x * 0.5).collect();
    let voxels = normal(N * D, &mut r);
    let voxel_pos = pos(N, &mut r);
    let mask = r.vec_f32(T * N, -4.0, 4.0);
    let image = normal(M * D, &mut r);
    let image_pos = pos(M, &mut r);
    let vj: Vec<usize> = (0..M)
        .map(|_| r.range_i64(0, N as i64 - 1) as usize)
        .collect();
    let image_mask = (0..T * M).map(|k| mask[(k / M) * N + vj[k % M]]).collect();
    Inputs {
        queries,
        query_pos,
        voxels,
        voxel_pos,
        mask,
        image,
        image_pos,
        image_mask,
    }
}

fn as_inputs<T>(x: &Inputs<T>, mask: bool) -> FusionBlockInputs<'_, T> {
    FusionBlockInputs {
        t: T,
        n: N,
        m: M,
        queries: &x.queries,
        query_pos: Some(&x.query_pos),
        voxels: &x.voxels,
        voxel_pos: &x.voxel_pos,
        mask: if mask { Some(&x.mask) } else { None },
        image: &x.image,
        image_pos: &x.image_pos,
        image_mask: if mask { Some(&x.image_mask) } else { None },
    }
}

fn acfg(alpha: f32) -> AttentionConfig {
    AttentionConfig {
        d_model: D,
        heads: HEADS,
        alpha,
    }
}

fn f32_weights(p: &F32Params) -> FusionBlockWeights<'_, Fb> {
    let lin = |name: String, act: Activation| {
        let (ci, co, w, b) = &p.lin[&name];
        LinearF32::new(*ci, *co, w, Some(b), act).unwrap()
    };
    let ln = |i: usize| {
        let (g, b) = &p.ln[&n(&format!("norm{i}"), "")];
        LayerNormF32::new(g, b, EPS).unwrap()
    };
    let add = AddF32 {
        act: Activation::Identity,
    };
    let att = |a: &str, cross: bool, alpha: f32| AttentionWeights::<Fb> {
        qpos: Some(add),
        q: lin(n(a, "q"), Activation::Identity),
        k: lin(n(a, "k"), Activation::Identity),
        ke: if cross { Some(add) } else { None },
        v: lin(n(a, "v"), Activation::Identity),
        attn: acfg(alpha),
        out: lin(n(a, "out"), Activation::Identity),
    };
    let ffn = |f: &str| FfnWeights::<Fb> {
        fc1: lin(n(f, "fc1"), Activation::Relu),
        fc2: lin(n(f, "fc2"), Activation::Identity),
    };
    FusionBlockWeights {
        voxel: HalfBlockWeights {
            xattn: att("xattn_voxel", true, 1.0),
            norm_xattn: ln(1),
            sattn: att("sattn1", false, 0.0),
            norm_sattn: ln(2),
            ffn: ffn("ffn1"),
            norm_ffn: ln(3),
        },
        image: HalfBlockWeights {
            xattn: att("xattn_image", true, 1.0),
            norm_xattn: ln(4),
            sattn: att("sattn2", false, 0.0),
            norm_sattn: ln(5),
            ffn: ffn("ffn2"),
            norm_ffn: ln(6),
        },
    }
}

fn leak_arena() -> Arena<'static> {
    Arena::new(Box::leak(vec![0u8; 1 << 20].into_boxed_slice()))
}

/// int8 layers from the f32 parameters and the calibrated ranges (leaked
/// storage: test only).
fn i8_weights(p: &'static F32Params, r: &Ranges, mask: bool) -> FusionBlockWeights<'static, Ib> {
    let mut arena = leak_arena();
    let mut lin = |name: String, input: String, residual: Option<String>, relu: bool| {
        let (ci, co, w, b) = &p.lin[&name];
        let ip = r.params(&input);
        let qw = quantise_weights_per_channel(w, *co);
        let bias = quantise_bias(b, ip.scale, &qw.scales);
        let (qw, bias): (&'static QW, &'static [i32]) = (
            Box::leak(Box::new(QW(qw.q, qw.scales))),
            Box::leak(bias.into_boxed_slice()),
        );
        let output = r.params(&name);
        let cfg = LinearI8Config {
            c_in: *ci,
            c_out: *co,
            layer: I8LayerConfig {
                weights: &qw.0,
                weight_scales: &qw.1,
                bias: Some(bias),
                input: ip,
                output,
                residual: residual.map(|x| r.params(&x)),
                act: if relu {
                    ActI8::relu(output.zero_point as i8)
                } else {
                    ActI8::identity()
                },
            },
        };
        let kernel = LinearI8::prepare_in(&cfg, &mut arena).unwrap();
        LinearI8Layer::int8(kernel, output)
    };
    let add = |a: String, b: &str, out: String| {
        let output = r.params(&out);
        AddI8Layer {
            kernel: AddI8::prepare(r.params(&a), r.params(b), output, Activation::Identity)
                .unwrap(),
            output,
        }
    };
    let ln = |i: usize| {
        let name = n(&format!("norm{i}"), "");
        let input = match i {
            1 => n("xattn_voxel", "out"),
            2 => n("sattn1", "out"),
            3 => n("ffn1", "fc2"),
            4 => n("xattn_image", "out"),
            5 => n("sattn2", "out"),
            _ => n("ffn2", "fc2"),
        };
        let (g, b) = &p.ln[&name];
        let output = r.params(&name);
        let st: &'static mut [LayerNormChannelI8] =
            Box::leak(vec![LayerNormChannelI8::default(); D].into_boxed_slice());
        LayerNormI8Layer {
            kernel: LayerNormI8::prepare(g, b, EPS, r.params(&input), output, st).unwrap(),
            output,
        }
    };
    let mut att = |a: &str, mem: Option<(&str, &str)>, alpha: f32, with_mask: bool| {
        let x = stream_in(a);
        let qin = n(a, "qpos");
        let (kin, vin) = match mem {
            Some((f, _)) => (f.to_string(), f.to_string()),
            None => (qin.clone(), x.clone()),
        };
        AttentionWeights::<Ib> {
            qpos: Some(add(x.clone(), "query_pos", qin.clone())),
            q: lin(n(a, "q"), qin.clone(), None, false),
            k: lin(n(a, "k"), kin, None, false),
            ke: mem.map(|(_, e)| add(n(a, "k"), e, n(a, "ke"))),
            v: lin(n(a, "v"), vin, None, false),
            attn: AttentionI8Layer::new(
                acfg(alpha),
                &AttentionQuant {
                    q: r.params(&n(a, "q")),
                    ke: r.params(&if mem.is_some() { n(a, "ke") } else { n(a, "k") }),
                    v: r.params(&n(a, "v")),
                    mask: if with_mask {
                        Some(r.params("mask"))
                    } else {
                        None
                    },
                    out: r.params(&n(a, "attn")),
                },
            )
            .unwrap(),
            out: lin(n(a, "out"), n(a, "attn"), Some(x), false),
        }
    };
    let xv = att("xattn_voxel", Some(("voxels", "voxel_pos")), 1.0, mask);
    let s1 = att("sattn1", None, 0.0, false);
    let xi = att("xattn_image", Some(("image", "image_pos")), 1.0, mask);
    let s2 = att("sattn2", None, 0.0, false);
    let mut ffn = |f: &str| {
        let x = stream_in(f);
        FfnWeights::<Ib> {
            fc1: lin(n(f, "fc1"), x.clone(), None, true),
            fc2: lin(n(f, "fc2"), n(f, "fc1"), Some(x), false),
        }
    };
    let f1 = ffn("ffn1");
    let f2 = ffn("ffn2");
    FusionBlockWeights {
        voxel: HalfBlockWeights {
            xattn: xv,
            norm_xattn: ln(1),
            sattn: s1,
            norm_sattn: ln(2),
            ffn: f1,
            norm_ffn: ln(3),
        },
        image: HalfBlockWeights {
            xattn: xi,
            norm_xattn: ln(4),
            sattn: s2,
            norm_sattn: ln(5),
            ffn: f2,
            norm_ffn: ln(6),
        },
    }
}

struct QW(Vec<i8>, Vec<f32>);

fn run<Bk: Numerics, O: Observer>(
    be: &Sequential,
    w: &FusionBlockWeights<'_, Bk>,
    x: &FusionBlockInputs<'_, Bk::Elem>,
    obs: &mut O,
) -> Result<Vec<Bk::Elem>, Error> {
    let bytes = fusion_block_scratch_bytes::<Bk::Elem>(D, T, FFN, N, M, be.part_count(T));
    let mut buf = vec![0u8; bytes + ARENA_ALIGN];
    let mut arena = Arena::new(&mut buf);
    let mut out = vec![Bk::Elem::default(); T * D];
    fusion_block::<Bk, _, _>(&mut Ctx::new(be, &mut arena, obs), B, w, x, &mut out)?;
    assert_eq!(arena.used(), 0);
    Ok(out)
}

fn quantise_inputs(x: &Inputs<f32>, r: &Ranges) -> Inputs<i8> {
    let q = |name: &str, v: &[f32]| -> Vec<i8> {
        let p = r.params(name);
        v.iter().map(|&x| p.quantize(x)).collect()
    };
    Inputs {
        queries: q("queries", &x.queries),
        query_pos: q("query_pos", &x.query_pos),
        voxels: q("voxels", &x.voxels),
        voxel_pos: q("voxel_pos", &x.voxel_pos),
        mask: q("mask", &x.mask),
        image: q("image", &x.image),
        image_pos: q("image_pos", &x.image_pos),
        // A copy of mask values: the mask's parameters.
        image_mask: q("mask", &x.image_mask),
    }
}

fn add_input_ranges(r: &mut Ranges, x: &Inputs<f32>) {
    let all = [
        &x.queries,
        &x.query_pos,
        &x.voxels,
        &x.voxel_pos,
        &x.mask,
        &x.image,
        &x.image_pos,
    ];
    for (name, v) in INPUTS.iter().zip(all) {
        r.add(name, v.iter().copied());
    }
}

/// Measured (seed 7 weights, seed 5 inputs, calibrated on seeds 100..103,
/// both masks): worst 28.3 dB (`sattn2.attn`; the masked
/// `xattn_image.attn` 28.4 dB), layers 28.3..38.5 dB, SQNR falling slowly
/// along the block; bound 24 dB = measured minus 4.3 dB margin.
const SQNR_BOUND_DB: f64 = 24.0;

#[test]
fn int8_per_layer_sqnr_determinism_and_partitions() {
    let p: &'static F32Params = Box::leak(Box::new(init(7)));
    let fw = f32_weights(p);
    let mut ranges = Ranges::default();
    for s in 100..104 {
        let x = inputs(s);
        add_input_ranges(&mut ranges, &x);
        run(&SEQ[0], &fw, &as_inputs(&x, true), &mut ranges).unwrap();
    }
    let iw = i8_weights(p, &ranges, true);
    let x = inputs(5);
    let xq = quantise_inputs(&x, &ranges);
    let mut rf = Record::default();
    let of = run(&SEQ[0], &fw, &as_inputs(&x, true), &mut rf).unwrap();
    let mut ri = Record::default();
    let oi = run(&SEQ[0], &iw, &as_inputs(&xq, true), &mut ri).unwrap();
    assert_eq!(rf.order, ri.order);
    assert_eq!(rf.order.len(), 4 * 6 + 2 + 2 * 2 + 6);
    assert_eq!(rf.order.last().unwrap(), &n("norm6", ""));
    let mut worst = f64::INFINITY;
    println!("per-layer SQNR int8 vs f32 (dB)");
    for name in &rf.order {
        assert_eq!(rf.shape[name], ri.shape[name]);
        let s = layer_sqnr_db(&rf, &ri, name);
        println!("  {name:<36} {s:6.1}");
        worst = worst.min(s);
        assert!(s >= SQNR_BOUND_DB, "{name}: {s:.1} dB");
    }
    println!("  worst {worst:.1} dB");

    for ex in &SEQ {
        let mut r2 = Record::default();
        let o2 = run(ex, &iw, &as_inputs(&xq, true), &mut r2).unwrap();
        assert_eq!(o2, oi, "{ex:?}");
        assert_eq!(r2.raw, ri.raw, "{ex:?}");
        let mut f2 = Record::default();
        let o2 = run(ex, &fw, &as_inputs(&x, true), &mut f2).unwrap();
        assert_eq!(
            o2.iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
            of.iter().map(|v| v.to_bits()).collect::<Vec<_>>()
        );
        assert_eq!(f2.raw, rf.raw, "{ex:?}");
    }
}

#[test]
fn arena_and_bad_shapes() {
    let p: &'static F32Params = Box::leak(Box::new(init(3)));
    let fw = f32_weights(p);
    let x = inputs(1);
    let be = &SEQ[1];
    let obs = &mut NoObserver;
    // Exact scratch: one byte less fails.
    let bytes = fusion_block_scratch_bytes::<f32>(D, T, FFN, N, M, be.part_count(T));
    let mut buf = vec![0u8; bytes + ARENA_ALIGN];
    let start = buf.as_ptr().align_offset(ARENA_ALIGN);
    let mut out = vec![0.0f32; T * D];
    {
        let mut a = Arena::new(&mut buf[start..start + bytes - 1]);
        let e = fusion_block(
            &mut Ctx::new(&be, &mut a, obs),
            B,
            &fw,
            &as_inputs(&x, true),
            &mut out,
        );
        assert!(matches!(e, Err(Error::ArenaTooSmall { .. })), "{e:?}");
    }
    let mut a = Arena::new(&mut buf[start..start + bytes]);
    let mut rec = Record::default();
    fusion_block(
        &mut Ctx::new(&be, &mut a, &mut rec),
        B,
        &fw,
        &as_inputs(&x, true),
        &mut out,
    )
    .unwrap();

    let check = |xi: FusionBlockInputs<'_, f32>, out_len: usize| {
        let mut buf = vec![0u8; bytes + ARENA_ALIGN];
        let mut a = Arena::new(&mut buf);
        let mut out = vec![0.0f32; out_len];
        let mut r = Record::default();
        let e = fusion_block(&mut Ctx::new(&be, &mut a, &mut r), B, &fw, &xi, &mut out);
        assert!(r.order.is_empty(), "no layer runs before the checks");
        e
    };
    let ok = as_inputs(&x, true);
    let short = &x.voxels[..N * D - 1];
    for bad in [
        FusionBlockInputs {
            voxels: short,
            ..ok
        },
        FusionBlockInputs {
            voxel_pos: short,
            ..ok
        },
        FusionBlockInputs {
            queries: &x.queries[1..],
            ..ok
        },
        FusionBlockInputs {
            query_pos: Some(&x.query_pos[1..]),
            ..ok
        },
        FusionBlockInputs {
            mask: Some(&x.mask[1..]),
            ..ok
        },
        FusionBlockInputs {
            image: &x.image[1..],
            ..ok
        },
        FusionBlockInputs {
            image_pos: &x.image_pos[1..],
            ..ok
        },
        FusionBlockInputs {
            image_mask: Some(&x.image_mask[1..]),
            ..ok
        },
        FusionBlockInputs { n: N + 1, ..ok },
        FusionBlockInputs { m: M - 1, ..ok },
    ] {
        let e = check(bad, T * D);
        assert!(matches!(e, Err(Error::ShapeMismatch { .. })), "{e:?}");
    }
    let e = check(ok, T * D - 1);
    assert!(
        matches!(
            e,
            Err(Error::ShapeMismatch {
                what: "decoder.out",
                ..
            })
        ),
        "{e:?}"
    );
    // A linear of the wrong width.
    let (_, _, w, b) = &p.lin[&n("ffn1", "fc1")];
    let mut bad_w = f32_weights(p);
    bad_w.voxel.sattn.q = LinearF32::new(FFN, D, w, Some(&b[..D]), Activation::Identity).unwrap();
    let mut buf2 = vec![0u8; bytes + ARENA_ALIGN];
    let e = fusion_block(
        &mut Ctx::new(&be, &mut Arena::new(&mut buf2), obs),
        B,
        &bad_w,
        &ok,
        &mut out,
    );
    assert!(matches!(e, Err(Error::ShapeMismatch { .. })), "{e:?}");
    // A self-attention without its qpos add while query_pos is given.
    let mut no_qpos = f32_weights(p);
    no_qpos.image.sattn.qpos = None;
    let e = fusion_block(
        &mut Ctx::new(&be, &mut Arena::new(&mut buf2), obs),
        B,
        &no_qpos,
        &ok,
        &mut out,
    );
    assert!(matches!(e, Err(Error::InvalidParameter { .. })), "{e:?}");
    // Without query_pos and mask the f32 block runs.
    let plain = FusionBlockInputs {
        query_pos: None,
        mask: None,
        image_mask: None,
        ..ok
    };
    fusion_block(
        &mut Ctx::new(&be, &mut Arena::new(&mut buf2), obs),
        B,
        &fw,
        &plain,
        &mut out,
    )
    .unwrap();
    // Zero queries: nothing to do.
    let empty = FusionBlockInputs {
        t: 0,
        queries: &[],
        query_pos: Some(&[]),
        mask: Some(&[]),
        image_mask: Some(&[]),
        ..ok
    };
    let mut none: Vec<f32> = vec![];
    fusion_block(
        &mut Ctx::new(&be, &mut Arena::new(&mut buf2), obs),
        B,
        &fw,
        &empty,
        &mut none,
    )
    .unwrap();
}

#[test]
fn image_mask_enters_the_image_attention() {
    let p: &'static F32Params = Box::leak(Box::new(init(3)));
    let fw = f32_weights(p);
    let x = inputs(2);
    let be = &SEQ[0];
    let attn = n("xattn_image", "attn");
    let mut with = Record::default();
    let o_with = run(be, &fw, &as_inputs(&x, true), &mut with).unwrap();
    // An all-zero mask adds `alpha * 0 = 0` to every logit: bit-identical
    // to no mask term at all.
    let zeros = vec![0.0f32; T * M];
    let mut zero = Record::default();
    let o_zero = run(
        be,
        &fw,
        &FusionBlockInputs {
            image_mask: Some(&zeros),
            ..as_inputs(&x, true)
        },
        &mut zero,
    )
    .unwrap();
    let mut none = Record::default();
    let o_none = run(
        be,
        &fw,
        &FusionBlockInputs {
            image_mask: None,
            ..as_inputs(&x, true)
        },
        &mut none,
    )
    .unwrap();
    assert_eq!(zero.raw, none.raw);
    assert_eq!(bits(&o_zero), bits(&o_none));
    // The mask term changes the image attention (and the block output), and
    // nothing before it.
    let before = with.order.iter().position(|l| *l == attn).unwrap();
    for l in &with.order[..before] {
        assert_eq!(with.raw[l], none.raw[l], "{l}");
    }
    let diff = with.real[&attn]
        .iter()
        .zip(&none.real[&attn])
        .map(|(a, b)| (a - b).abs())
        .fold(0.0, f64::max);
    assert!(diff > 1e-3, "mask term moved {attn} by only {diff}");
    assert_ne!(bits(&o_with), bits(&o_none));

    // int8: a layer prepared with the mask parameters refuses a missing
    // image mask (and the f32 weights' check is the shapes only).
    let mut ranges = Ranges::default();
    add_input_ranges(&mut ranges, &x);
    run(be, &fw, &as_inputs(&x, true), &mut ranges).unwrap();
    let iw = i8_weights(p, &ranges, true);
    let xq = quantise_inputs(&x, &ranges);
    let e = run(
        be,
        &iw,
        &FusionBlockInputs {
            image_mask: None,
            ..as_inputs(&xq, true)
        },
        &mut NoObserver,
    );
    assert_eq!(
        e,
        Err(Error::InvalidParameter {
            what: "decoder.xattn_image",
            reason: "mask presence differs from the prepared attention",
        })
    );
    run(be, &iw, &as_inputs(&xq, true), &mut NoObserver).unwrap();
}

fn bits(x: &[f32]) -> Vec<u32> {
    x.iter().map(|v| v.to_bits()).collect()
}
