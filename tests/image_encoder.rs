//! The camera network (ResNet-18/50 + FPN) through the graph's `Numerics`
//! trait: the f32 path against the kernels composed by hand (bit-exact),
//! output shapes, the int8 path's per-layer SQNR against f32 after a
//! min/max calibration, determinism, partition invariance, arena exactness
//! and bad inputs.
//!
//! Weights come from a seeded He initialiser (BN folded, so a conv has
//! weights and a bias); the int8 model quantises them per output channel
//! (symmetric, [-127, 127]) and the biases to int32 at `s_in * s_w[c]`;
//! activation ranges are the per-tensor min/max seen by the f32 path on
//! four synthetic calibration images, test image not among them.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::collections::HashMap;

use fourd_core::arena::{Arena, ARENA_ALIGN};
use fourd_core::config::{Config, ImageBackbone};
use fourd_core::exec::{Sequential, SingleThread};
use fourd_core::fixedpoint::Activation;
use fourd_core::graph::backend::{
    Conv2dI8Layer, F32Backend, I8Backend, NoObserver, Numerics, Observer, UpsampleAddF32,
    UpsampleAddI8Layer,
};
use fourd_core::graph::image::{
    image_conv_count, image_encoder, image_encoder_macs, image_encoder_scratch_bytes, image_graph,
    ImageGraph, ImageInput, ImageOutputs, ImageWeights, IMAGE_INPUT,
};
use fourd_core::graph::Ctx;
use fourd_core::kernels::conv2d::{Conv2dF32, Conv2dI8, Conv2dI8Config};
use fourd_core::kernels::epilogue::{ActI8, I8LayerConfig};
use fourd_core::kernels::pool::{max_pool2d_f32, MaxPool2dShape};
use fourd_core::kernels::upsample::{upsample2x_add, Upsample2xAddF32, Upsample2xAddI8};
use fourd_core::Error;
use fourd_testkit::calib::{
    layer_sqnr_db, quantise_bias, quantise_weights_per_channel, Ranges, Record,
};
use fourd_testkit::rng::Rng;

const H: usize = 64;
const W: usize = 96;

static SEQ: [Sequential; 4] = [Sequential(1), Sequential(2), Sequential(3), Sequential(7)];

type Fb = F32Backend;
type Ib = I8Backend;

/// The tiny widths (stem 8, D 16) with room for a 96 x 64 image.
fn config(bb: ImageBackbone) -> Config {
    let mut c = Config::tiny();
    c.backbone = bb;
    c.capacities.max_image = (W, H);
    c.validate().unwrap();
    c
}

// ---------------------------------------------------------------------------
// Seeded f32 weights and synthetic images
// ---------------------------------------------------------------------------

/// f32 weights and biases per conv, in graph order.
struct F32Params {
    w: Vec<Vec<f32>>,
    b: Vec<Vec<f32>>,
}

/// He-scaled normal weights (`std = sqrt(2 / (k*k*c_in))`; halved for the
/// residual convs so the residual stream grows slowly, as BN's learned
/// gammas do) and biases uniform in [-0.1, 0.1].
fn init_f32(g: &ImageGraph, seed: u64) -> F32Params {
    let mut rng = Rng::new(seed);
    let mut p = F32Params {
        w: vec![],
        b: vec![],
    };
    for c in &g.convs {
        let s = c.shape;
        let fan_in = (s.k * s.k * s.c_in) as f64;
        let gain = if c.residual.is_some() { 0.5 } else { 1.0 };
        let std = gain * (2.0 / fan_in).sqrt();
        let n = s.c_out * s.k * s.k * s.c_in;
        p.w.push((0..n).map(|_| (rng.normal() * std) as f32).collect());
        p.b.push(rng.vec_f32(s.c_out, -0.1, 0.1));
    }
    p
}

/// A synthetic normalised RGB image: a few random plane waves per channel
/// plus uniform noise, roughly in [-2, 2].
fn image(seed: u64, h: usize, w: usize) -> Vec<f32> {
    let mut rng = Rng::new(seed);
    let mut waves = vec![];
    for _ in 0..3 * 3 {
        waves.push((
            rng.uniform(-0.3, 0.3),
            rng.uniform(-0.3, 0.3),
            rng.uniform(0.0, 6.3),
            rng.uniform(0.2, 0.6),
        ));
    }
    let mut img = vec![0.0f32; h * w * 3];
    for y in 0..h {
        for x in 0..w {
            for c in 0..3 {
                let mut v = rng.uniform(-0.3, 0.3);
                for &(fy, fx, ph, a) in &waves[c * 3..c * 3 + 3] {
                    v += a * (fy * y as f32 + fx * x as f32 + ph).sin();
                }
                img[(y * w + x) * 3 + c] = v;
            }
        }
    }
    img
}

fn f32_weights<'m>(g: &ImageGraph, p: &'m F32Params) -> ImageWeights<'m, Fb> {
    let mut wv = ImageWeights::<Fb>::new();
    for (i, c) in g.convs.iter().enumerate() {
        let layer = Conv2dF32::new(c.shape, &p.w[i], Some(&p.b[i]), c.act).unwrap();
        assert!(wv.convs.push(layer).is_ok());
    }
    for _ in 0..3 {
        assert!(wv.upsamples.push(UpsampleAddF32).is_ok());
    }
    wv
}

// ---------------------------------------------------------------------------
// Runs
// ---------------------------------------------------------------------------

struct Out<T> {
    i4: Vec<T>,
    i8: Vec<T>,
}

fn run<B: Numerics, O: Observer>(
    be: &Sequential,
    cfg: &Config,
    wv: &ImageWeights<'_, B>,
    img: &[B::Elem],
    (h, w): (usize, usize),
    obs: &mut O,
) -> Result<Out<B::Elem>, Error> {
    let d = cfg.d_model;
    let zero = B::Elem::default();
    let mut i4 = vec![zero; h.div_ceil(4) * w.div_ceil(4) * d];
    let mut i8 = vec![zero; h.div_ceil(8) * w.div_ceil(8) * d];
    let bytes = image_encoder_scratch_bytes::<B::Elem>(cfg, h, w);
    let mut buf = vec![0u8; bytes + ARENA_ALIGN];
    let mut arena = Arena::new(&mut buf);
    image_encoder(
        &mut Ctx::new(be, &mut arena, obs),
        cfg,
        wv,
        ImageInput { data: img, h, w },
        ImageOutputs {
            i4: &mut i4,
            i8: &mut i8,
        },
    )?;
    assert_eq!(arena.used(), 0, "the scratch frame is released");
    Ok(Out { i4, i8 })
}

/// The f32 network composed directly from the kernels, by tensor name
/// (graph order; the pool after the stem, the upsample-adds before the
/// output convs).
fn hand_f32(g: &ImageGraph, p: &F32Params, img: &[f32]) -> HashMap<String, Vec<f32>> {
    let ex = SingleThread;
    let mut t: HashMap<String, Vec<f32>> = HashMap::new();
    t.insert(IMAGE_INPUT.to_string(), img.to_vec());
    for (i, c) in g.convs.iter().enumerate() {
        if c.name == "image.i4" {
            for u in &g.upsamples {
                let mut out = vec![0.0; u.shape.h * u.shape.w * u.shape.c];
                upsample2x_add(
                    &ex,
                    &Upsample2xAddF32,
                    &u.shape,
                    &t[u.coarse],
                    &t[u.lateral],
                    &mut out,
                )
                .unwrap();
                t.insert(u.name.to_string(), out);
            }
        }
        let k = Conv2dF32::new(c.shape, &p.w[i], Some(&p.b[i]), c.act).unwrap();
        let d = k.dims();
        let mut out = vec![0.0; d.output_len];
        let res = c.residual.map(|r| t[r].as_slice());
        k.run(&ex, &t[c.input], res, &mut out).unwrap();
        if c.name == "image.stem" {
            let ps = MaxPool2dShape::resnet_stem(d.out_h, d.out_w, c.shape.c_out);
            let (ph, pw, _, _) = ps.validate().unwrap();
            let mut pool = vec![0.0; ph * pw * c.shape.c_out];
            max_pool2d_f32(&ex, &ps, &out, &mut pool).unwrap();
            t.insert("image.pool".to_string(), pool);
        }
        t.insert(c.name.to_string(), out);
    }
    t
}

// ---------------------------------------------------------------------------
// int8 model
// ---------------------------------------------------------------------------

struct I8Params {
    w: Vec<Vec<i8>>,
    s: Vec<Vec<f32>>,
    b: Vec<Vec<i32>>,
    ranges: Ranges,
}

/// Per-channel symmetric weights, int32 biases at `s_in * s_w[c]`.
fn quantise(g: &ImageGraph, p: &F32Params, ranges: Ranges) -> I8Params {
    let mut q = I8Params {
        w: vec![],
        s: vec![],
        b: vec![],
        ranges,
    };
    for (i, c) in g.convs.iter().enumerate() {
        let s_in = q.ranges.params(c.input).scale;
        let qw = quantise_weights_per_channel(&p.w[i], c.shape.c_out);
        q.b.push(quantise_bias(&p.b[i], s_in, &qw.scales));
        q.w.push(qw.q);
        q.s.push(qw.scales);
    }
    q
}

fn i8_weights<'m>(g: &ImageGraph, q: &'m I8Params, arena: &mut Arena<'m>) -> ImageWeights<'m, Ib> {
    let mut wv = ImageWeights::<Ib>::new();
    for (i, c) in g.convs.iter().enumerate() {
        let output = q.ranges.params(c.name);
        let act = match c.act {
            Activation::Relu => ActI8::relu(output.zero_point as i8),
            _ => ActI8::identity(),
        };
        let cfg = Conv2dI8Config {
            shape: c.shape,
            layer: I8LayerConfig {
                weights: &q.w[i],
                weight_scales: &q.s[i],
                bias: Some(&q.b[i]),
                input: q.ranges.params(c.input),
                output,
                residual: c.residual.map(|r| q.ranges.params(r)),
                act,
            },
        };
        let kernel = Conv2dI8::prepare_in(&cfg, arena).unwrap();
        assert!(wv.convs.push(Conv2dI8Layer::int8(kernel, output)).is_ok());
    }
    for u in &g.upsamples {
        let output = q.ranges.params(u.name);
        let kernel = Upsample2xAddI8::prepare(
            q.ranges.params(u.coarse),
            q.ranges.params(u.lateral),
            output,
        )
        .unwrap();
        assert!(wv
            .upsamples
            .push(UpsampleAddI8Layer { kernel, output })
            .is_ok());
    }
    wv
}

/// Calibrates on four images (seeds 100..104) through the f32 path.
fn calibrate(cfg: &Config, wv: &ImageWeights<'_, Fb>) -> Ranges {
    let be = &SEQ[0];
    let mut r = Ranges::default();
    for seed in 100..104 {
        let img = image(seed, H, W);
        r.add(IMAGE_INPUT, img.iter().copied());
        run(be, cfg, wv, &img, (H, W), &mut r).unwrap();
    }
    r
}

// ---------------------------------------------------------------------------
// Tests
// ---------------------------------------------------------------------------

#[test]
fn graph_structure_and_shapes() {
    for (bb, convs, channels) in [
        (ImageBackbone::ResNet18, 26, [8, 16, 32, 64]),
        (ImageBackbone::ResNet50, 59, [32, 64, 128, 256]),
    ] {
        let cfg = config(bb);
        let g = image_graph(&cfg, H, W).unwrap();
        assert_eq!(g.convs.len(), convs);
        assert_eq!(image_conv_count(bb), convs);
        let dims: Vec<_> = g.dims.stages.iter().map(|s| (s.0, s.1)).collect();
        assert_eq!(dims, [(16, 24), (8, 12), (4, 6), (2, 3)]);
        assert_eq!(g.dims.stages.map(|s| s.2), channels);
        assert_eq!(g.dims.i4, (16, 24, 16));
        assert_eq!(g.dims.i8, (8, 12, 16));
        let by = |n: &str| g.convs.iter().find(|c| c.name == n).copied();
        let stem = by("image.stem").unwrap().shape;
        assert_eq!((stem.k, stem.stride, stem.pad, stem.c_in), (7, 2, 3, 3));
        // Stage 2's first block: stride 2 with a 1x1 s2 projection.
        let ds = by("image.layer2.0.downsample").unwrap().shape;
        assert_eq!((ds.k, ds.stride, ds.h, ds.c_in), (1, 2, 16, channels[0]));
        assert!(by("image.layer2.1.downsample").is_none());
        // ResNet-50's layer1.0 widens W -> 4W: stride-1 projection.
        assert_eq!(
            by("image.layer1.0.downsample").is_some(),
            bb == ImageBackbone::ResNet50
        );
        let i4 = by("image.i4").unwrap();
        assert_eq!(
            (i4.input, i4.shape.k, i4.shape.c_out),
            ("image.fpn.p2", 3, 16)
        );
        assert_eq!(g.upsamples[2].coarse, "image.fpn.p3");
        let last = if bb == ImageBackbone::ResNet18 {
            "image.layer4.1.conv2"
        } else {
            "image.layer4.2.conv3"
        };
        assert_eq!(by("image.fpn.lateral5").unwrap().input, last);
        let prev = if bb == ImageBackbone::ResNet18 {
            "image.layer4.0.conv2"
        } else {
            "image.layer4.1.conv3"
        };
        assert_eq!(by(last).unwrap().residual, Some(prev));
        assert_eq!(by("image.layer4.0.conv1").unwrap().residual, None);
    }
    // MACs: the sum over the graph's convs; the stem alone is
    // 32*48 outputs x 8 channels x 7*7*3 taps.
    let cfg = config(ImageBackbone::ResNet18);
    let g = image_graph(&cfg, H, W).unwrap();
    let macs = image_encoder_macs(&cfg, H, W).unwrap();
    assert_eq!(macs, g.convs.iter().map(|c| c.shape.macs()).sum::<u64>());
    assert_eq!(g.convs[0].shape.macs(), 32 * 48 * 8 * 147);
    for (c, h, w) in [(Config::embedded(), 240, 428), (Config::paper(), 480, 856)] {
        let m = image_encoder_macs(&c, h, w).unwrap();
        println!(
            "{} image encoder {w}x{h}: {:.2} GMAC",
            c.name,
            m as f64 * 1e-9
        );
    }
    // The paper's ResNet-50 at its camera size.
    let p = Config::paper();
    let g = image_graph(&p, 480, 856).unwrap();
    assert_eq!(g.dims.i4, (120, 214, 128));
    assert_eq!(g.dims.i8, (60, 107, 128));
    assert_eq!(g.dims.stages[3], (15, 27, 2048));
}

#[test]
fn f32_matches_hand_composed_kernels() {
    let cfg = config(ImageBackbone::ResNet18);
    let g = image_graph(&cfg, H, W).unwrap();
    let p = init_f32(&g, 7);
    let wv = f32_weights(&g, &p);
    let img = image(1, H, W);
    let mut rec = Record::default();
    let out = run(&SEQ[0], &cfg, &wv, &img, (H, W), &mut rec).unwrap();
    let hand = hand_f32(&g, &p, &img);
    // Every named layer, in the documented order, bit for bit.
    assert_eq!(rec.order.len(), g.convs.len() + 1 + 3);
    assert_eq!(rec.order[0], "image.stem");
    assert_eq!(rec.order[1], "image.pool");
    assert_eq!(rec.order.last().unwrap(), "image.i8");
    for name in &rec.order {
        let want: Vec<i64> = hand[name].iter().map(|x| x.to_bits() as i64).collect();
        assert_eq!(rec.raw[name], want, "{name}");
    }
    assert_eq!(out.i4, hand["image.i4"]);
    assert_eq!(out.i8, hand["image.i8"]);
    assert!(out.i4.iter().all(|x| x.is_finite()));
    assert!(out.i4.iter().any(|&x| x != 0.0));
}

#[test]
fn output_shapes_resnet18_and_50() {
    for (cfg, bb) in [
        (config(ImageBackbone::ResNet18), ImageBackbone::ResNet18),
        (config(ImageBackbone::ResNet50), ImageBackbone::ResNet50),
        (Config::embedded(), ImageBackbone::ResNet18),
    ] {
        assert_eq!(cfg.backbone, bb);
        let g = image_graph(&cfg, H, W).unwrap();
        let p = init_f32(&g, 3);
        let wv = f32_weights(&g, &p);
        let mut rec = Record::default();
        let out = run(&SEQ[1], &cfg, &wv, &image(2, H, W), (H, W), &mut rec).unwrap();
        let d = cfg.d_model;
        assert_eq!(rec.shape["image.i4"], [16, 24, d]);
        assert_eq!(rec.shape["image.i8"], [8, 12, d]);
        assert_eq!(rec.shape["image.stem"], [32, 48, cfg.image_width]);
        assert_eq!(rec.shape["image.pool"], [16, 24, cfg.image_width]);
        assert_eq!(rec.shape["image.fpn.lateral5"], [2, 3, d]);
        assert_eq!(rec.order.len(), g.convs.len() + 4);
        assert_eq!(out.i4.len(), 16 * 24 * d);
        assert!(out.i4.iter().chain(&out.i8).all(|x| x.is_finite()));
    }
}

/// Per-layer SQNR bounds (dB) of the whole int8 path vs f32 (errors
/// accumulate from the stem on), per model on the 96 x 64 test image: the
/// worst layer measured (printed table) minus a ~5 dB margin. Measured
/// worst: tiny ResNet-18 27.1 (image.fpn.lateral3), tiny ResNet-50 22.0
/// (image.layer4.1.conv2), embedded ResNet-18 27.3 (image.fpn.lateral5).
const SQNR_BOUNDS_DB: [(&str, f64); 3] = [
    ("tiny-r18", 22.0),
    ("tiny-r50", 17.0),
    ("embedded-r18", 22.0),
];

#[test]
fn int8_per_layer_sqnr_determinism_and_partitions() {
    let models = [
        config(ImageBackbone::ResNet18),
        config(ImageBackbone::ResNet50),
        Config::embedded(),
    ];
    for (cfg, (bb, bound)) in models.iter().zip(SQNR_BOUNDS_DB) {
        let cfg = *cfg;
        let g = image_graph(&cfg, H, W).unwrap();
        let p = init_f32(&g, 11);
        let fw = f32_weights(&g, &p);
        let ranges = calibrate(&cfg, &fw);
        let q = quantise(&g, &p, ranges);
        let mut rq_buf = vec![0u8; 1 << 16];
        let mut rq_arena = Arena::new(&mut rq_buf);
        let iw = i8_weights(&g, &q, &mut rq_arena);

        let img = image(5, H, W);
        let in_p = q.ranges.params(IMAGE_INPUT);
        let img_q: Vec<i8> = img.iter().map(|&x| in_p.quantize(x)).collect();
        let mut rf = Record::default();
        run(&SEQ[0], &cfg, &fw, &img, (H, W), &mut rf).unwrap();
        let mut ri = Record::default();
        let oi = run(&SEQ[0], &cfg, &iw, &img_q, (H, W), &mut ri).unwrap();
        assert_eq!(rf.order, ri.order);
        println!("{bb}: per-layer SQNR int8 vs f32 (dB)");
        let mut worst = f64::INFINITY;
        for name in &rf.order {
            let s = layer_sqnr_db(&rf, &ri, name);
            println!("  {name:<28} {s:6.1}");
            worst = worst.min(s);
            assert!(s >= bound, "{bb} {name}: {s:.1} dB < {bound}");
        }
        println!("  worst {worst:.1} dB");

        // Determinism and partition invariance (int8 and f32).
        for ex in &SEQ {
            let mut r2 = Record::default();
            let o2 = run(ex, &cfg, &iw, &img_q, (H, W), &mut r2).unwrap();
            assert_eq!(o2.i4, oi.i4, "{ex:?}");
            assert_eq!(o2.i8, oi.i8, "{ex:?}");
            assert_eq!(r2.raw, ri.raw, "{ex:?}");
            let mut f2 = Record::default();
            run(ex, &cfg, &fw, &img, (H, W), &mut f2).unwrap();
            assert_eq!(f2.raw, rf.raw, "{ex:?}");
        }
    }
}

#[test]
fn arena_is_exact() {
    let cfg = config(ImageBackbone::ResNet18);
    let g = image_graph(&cfg, H, W).unwrap();
    let p = init_f32(&g, 1);
    let wv = f32_weights(&g, &p);
    let img = image(3, H, W);
    let be = &SEQ[0];
    let bytes = image_encoder_scratch_bytes::<f32>(&cfg, H, W);
    let d = g.dims;
    let elems = d.stage_lens.iter().sum::<usize>() + 5 * d.work;
    // f32 slices are 4-aligned and follow each other without padding.
    assert_eq!(bytes, elems * 4);
    assert_eq!(image_encoder_scratch_bytes::<i8>(&cfg, H, W), elems);
    let mut buf = vec![0u8; bytes + ARENA_ALIGN];
    let skip = buf.as_ptr().align_offset(ARENA_ALIGN);
    let (mut i4, mut i8) = (vec![0.0; 16 * 24 * 16], vec![0.0; 8 * 12 * 16]);
    for (len, ok) in [(bytes, true), (bytes - 1, false)] {
        let mut arena = Arena::new(&mut buf[..skip + len]);
        assert_eq!(arena.capacity(), len);
        let r = image_encoder(
            &mut Ctx::new(&be, &mut arena, &mut NoObserver),
            &cfg,
            &wv,
            ImageInput {
                data: &img,
                h: H,
                w: W,
            },
            ImageOutputs {
                i4: &mut i4,
                i8: &mut i8,
            },
        );
        if ok {
            r.unwrap();
        } else {
            assert_eq!(
                r,
                Err(Error::ArenaTooSmall {
                    needed: bytes,
                    available: bytes - 1
                })
            );
        }
    }
}

#[test]
fn bad_inputs() {
    let cfg = config(ImageBackbone::ResNet18);
    let g = image_graph(&cfg, H, W).unwrap();
    let p = init_f32(&g, 1);
    let wv = f32_weights(&g, &p);
    let be = &SEQ[0];
    let img = image(3, H, W);
    let mut o = NoObserver;
    // Too large for the config.
    let big = image(3, H + 1, W);
    assert!(matches!(
        run(be, &cfg, &wv, &big, (H + 1, W), &mut o),
        Err(Error::CapacityExceeded {
            what: "image.height",
            capacity: H,
            requested: 65
        })
    ));
    assert!(matches!(
        image_graph(&cfg, H, W + 1),
        Err(Error::CapacityExceeded {
            what: "image.width",
            ..
        })
    ));
    // Wrong image length.
    assert!(matches!(
        run(be, &cfg, &wv, &img[1..], (H, W), &mut o),
        Err(Error::ShapeMismatch {
            what: "image.input",
            ..
        })
    ));
    // Wrong output lengths.
    let mut arena_buf = vec![0u8; image_encoder_scratch_bytes::<f32>(&cfg, H, W) + 64];
    let mut arena = Arena::new(&mut arena_buf);
    let (mut i4, mut i8) = (vec![0.0; 16 * 24 * 16 - 1], vec![0.0; 8 * 12 * 16]);
    let r = image_encoder(
        &mut Ctx::new(&be, &mut arena, &mut o),
        &cfg,
        &wv,
        ImageInput {
            data: &img,
            h: H,
            w: W,
        },
        ImageOutputs {
            i4: &mut i4,
            i8: &mut i8,
        },
    );
    assert!(matches!(
        r,
        Err(Error::ShapeMismatch {
            what: "image.i4",
            ..
        })
    ));
    // A missing layer.
    let mut short = f32_weights(&g, &p);
    short.convs.pop();
    assert!(matches!(
        run(be, &cfg, &short, &img, (H, W), &mut o),
        Err(Error::ShapeMismatch {
            what: "image.weights.convs",
            expected: 26,
            got: 25
        })
    ));
    // A wrong layer deep in the list is found before any work is done.
    let mut swapped = f32_weights(&g, &p);
    let n = swapped.convs.len();
    swapped.convs.swap(n - 2, n - 1);
    let mut rec = Record::default();
    assert!(matches!(
        run(be, &cfg, &swapped, &img, (H, W), &mut rec),
        Err(Error::ShapeMismatch {
            what: "image.i4",
            ..
        })
    ));
    assert!(rec.order.is_empty());
    // Layers prepared for another image size: named after the first layer.
    let g_small = image_graph(&cfg, 32, 48).unwrap();
    let wv_small = f32_weights(&g_small, &p);
    assert!(matches!(
        run(be, &cfg, &wv_small, &img, (H, W), &mut o),
        Err(Error::ShapeMismatch {
            what: "image.stem",
            ..
        })
    ));
    // Another backbone's weights.
    let cfg50 = config(ImageBackbone::ResNet50);
    assert!(matches!(
        run(be, &cfg50, &wv, &img, (H, W), &mut o),
        Err(Error::ShapeMismatch {
            what: "image.weights.convs",
            ..
        })
    ));
    // An empty image runs and produces empty maps.
    let g0 = image_graph(&cfg, 0, 0).unwrap();
    let p0 = init_f32(&g0, 1);
    let w0 = f32_weights(&g0, &p0);
    let out = run(be, &cfg, &w0, &[], (0, 0), &mut o).unwrap();
    assert!(out.i4.is_empty() && out.i8.is_empty());
    // NaN in the image propagates to (some of) the outputs, never panics.
    let mut nan = img.clone();
    nan[0] = f32::NAN;
    let out = run(be, &cfg, &wv, &nan, (H, W), &mut o).unwrap();
    assert!(out.i4.iter().any(|x| x.is_nan()));
}
