//! The camera network loaded through `load_image_encoder` from the std-side
//! weights pipeline (fourd-quant): a seeded float model
//! (`seeded_float_model`), calibrated with the `MinMax` observer on real
//! nuScenes camera images (five cameras and their mirror images) through
//! the f32 encoder, quantised per tensor
//! (`quantise_per_tensor`) and loaded as int8 through the same loader.
//!
//! Checked, for tiny and embedded widths with ResNet-18 and ResNet-50:
//! - the loaded layers are wired as the graph says: bit-exact against
//!   layers prepared by hand from the same tensors (f32 and int8);
//! - per-layer SQNR of the int8 path vs f32 on a calibration camera and a
//!   held-out one, for every observed layer;
//! - `image_load_plan` is exact: the int8 load uses exactly its bytes, one
//!   byte less is `ArenaTooSmall`; the f32 load carves nothing;
//! - missing / mis-sized / mis-typed tensors are errors naming the tensor.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::collections::BTreeMap;
use std::sync::OnceLock;

use fourd_core::arena::{Arena, ArenaPlan, ARENA_ALIGN};
use fourd_core::config::{Config, ImageBackbone};
use fourd_core::exec::Sequential;
use fourd_core::fixedpoint::{Activation, QuantParams, Requant};
use fourd_core::graph::backend::{
    Conv2dI8Layer, F32Backend, I8Backend, Numerics, Observer, UpsampleAddF32, UpsampleAddI8Layer,
};
use fourd_core::graph::image::{
    image_encoder, image_encoder_scratch_bytes, image_graph, image_load_plan, load_image_encoder,
    ImageInput, ImageOutputs, ImageWeights, IMAGE_INPUT,
};
use fourd_core::graph::load::Load;
use fourd_core::graph::Ctx;
use fourd_core::kernels::conv2d::{Conv2dF32, Conv2dI8, Conv2dI8Config};
use fourd_core::kernels::epilogue::{ActI8, I8LayerConfig};
use fourd_core::kernels::upsample::Upsample2xAddI8;
use fourd_core::model::{DType, Model, Precision, TensorProblem};
use fourd_core::Error;
use fourd_quant::{quantise_per_tensor, seeded_float_model, MinMax, TensorMap};
use fourd_testkit::calib::{layer_sqnr_db, Record};
use fourd_testkit::data::data_dir;

const SEED: u64 = 0x1A6E_5EED;

/// ImageNet normalisation `(x / 255 - mean) / std` (the values of the
/// engine's camera preparation, `engine::cameras::RGB_MEAN` / `RGB_STD`,
/// which is not yet exported).
const RGB_MEAN: [f32; 3] = [0.485, 0.456, 0.406];
const RGB_STD: [f32; 3] = [0.229, 0.224, 0.225];

/// Cameras 0..5 of the nuScenes sample (sorted by name; 5 is CAM_FRONT)
/// and their mirror images calibrate; camera 5 is held out.
const CALIB_CAMS: usize = 5;
const TEST_CAM: usize = 5;

#[derive(Clone, Copy)]
struct Case {
    label: &'static str,
    cfg: Config,
    h: usize,
    w: usize,
}

/// tiny at its own 64 x 48 camera; embedded (stem width 64, D 64) with
/// `max_image` cut to 96 x 64 to keep the test fast (prepared convs are
/// bound to the image size, so the size is part of the model).
fn cases() -> [Case; 4] {
    let tiny = |bb| {
        let mut c = Config::tiny();
        c.backbone = bb;
        c.validate().unwrap();
        c
    };
    let emb = |bb| {
        let mut c = Config::embedded();
        c.backbone = bb;
        c.capacities.max_image = (96, 64);
        c.validate().unwrap();
        c
    };
    [
        Case {
            label: "tiny-r18",
            cfg: tiny(ImageBackbone::ResNet18),
            h: 48,
            w: 64,
        },
        Case {
            label: "tiny-r50",
            cfg: tiny(ImageBackbone::ResNet50),
            h: 48,
            w: 64,
        },
        Case {
            label: "embedded-r18",
            cfg: emb(ImageBackbone::ResNet18),
            h: 64,
            w: 96,
        },
        Case {
            label: "embedded-r50",
            cfg: emb(ImageBackbone::ResNet50),
            h: 64,
            w: 96,
        },
    ]
}

/// The six nuScenes cameras (sorted by file name) resized to `w x h`
/// (triangle filter), normalised, NHWC. Read directly rather than through
/// `fourd_testkit::clips::nuscenes_sample`, which fails on this data set:
/// its `calib.json` holds bare `NaN` velocities that serde_json rejects.
fn cameras(w: usize, h: usize) -> Vec<Vec<f32>> {
    let dir = data_dir().join("nuscenes").join("samples");
    let mut files: Vec<_> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| {
            let n = p.file_name().unwrap().to_string_lossy().to_string();
            n.contains("__CAM_") && n.ends_with(".jpg")
        })
        .collect();
    files.sort();
    assert_eq!(files.len(), 6);
    files
        .iter()
        .map(|f| {
            let rgb = image::open(f)
                .unwrap()
                .resize_exact(w as u32, h as u32, image::imageops::FilterType::Triangle)
                .to_rgb8()
                .into_raw();
            assert_eq!(rgb.len(), h * w * 3);
            rgb.iter()
                .enumerate()
                .map(|(i, &p)| (p as f32 / 255.0 - RGB_MEAN[i % 3]) / RGB_STD[i % 3])
                .collect()
        })
        .collect()
}

/// `img` mirrored left-right.
fn hflip(img: &[f32], h: usize, w: usize) -> Vec<f32> {
    let mut out = vec![0.0; img.len()];
    for y in 0..h {
        for x in 0..w {
            let (s, d) = ((y * w + x) * 3, (y * w + (w - 1 - x)) * 3);
            out[d..d + 3].copy_from_slice(&img[s..s + 3]);
        }
    }
    out
}

/// The loader the pipeline records (its own arena, dropped after).
fn loader<B: Load>(h: usize, w: usize) -> impl FnOnce(&Model<'_>) -> fourd_core::Result<()> {
    move |m| {
        let bytes = image_load_plan(ArenaPlan::new(), m.config(), h, w, true).bytes_unaligned();
        let mut buf = vec![0u8; bytes];
        let mut arena = Arena::new(&mut buf);
        load_image_encoder::<B>(m, &mut arena, h, w).map(|_| ())
    }
}

struct Out<T> {
    i4: Vec<T>,
    i8: Vec<T>,
}

fn run<B: Numerics, O: Observer>(
    case: &Case,
    wv: &ImageWeights<'_, B>,
    img: &[B::Elem],
    obs: &mut O,
) -> Result<Out<B::Elem>, Error> {
    let (cfg, h, w) = (&case.cfg, case.h, case.w);
    let d = cfg.d_model;
    let zero = B::Elem::default();
    let mut i4 = vec![zero; h.div_ceil(4) * w.div_ceil(4) * d];
    let mut i8 = vec![zero; h.div_ceil(8) * w.div_ceil(8) * d];
    let mut buf = vec![0u8; image_encoder_scratch_bytes::<B::Elem>(cfg, h, w) + ARENA_ALIGN];
    let mut arena = Arena::new(&mut buf);
    image_encoder(
        &mut Ctx::new(&Sequential(1), &mut arena, obs),
        cfg,
        wv,
        ImageInput { data: img, h, w },
        ImageOutputs {
            i4: &mut i4,
            i8: &mut i8,
        },
    )?;
    Ok(Out { i4, i8 })
}

/// What the pipeline produced for one case (no `MinMax` here: it holds a
/// `RefCell` and the cache is shared between test threads).
struct Pipeline {
    float: TensorMap,
    quant: TensorMap,
    images: Vec<Vec<f32>>,
}

fn build(case: &Case) -> Pipeline {
    let (cfg, h, w) = (case.cfg, case.h, case.w);
    let float = seeded_float_model(cfg, SEED, loader::<F32Backend>(h, w)).unwrap();
    let images = cameras(w, h);
    let mut ranges = MinMax::new();
    {
        let fm = Model::new(cfg, Precision::F32, &float).unwrap();
        let fw = f32_weights(&fm, case);
        for img in &images[..CALIB_CAMS] {
            for v in [img.clone(), hflip(img, h, w)] {
                ranges.add(IMAGE_INPUT, &v);
                run(case, &fw, &v, &mut ranges).unwrap();
            }
        }
    }
    assert!(
        ranges.warnings().is_empty(),
        "{}: {:?}",
        case.label,
        ranges.warnings()
    );
    let quant = quantise_per_tensor(cfg, &float, &ranges, loader::<I8Backend>(h, w)).unwrap();
    Pipeline {
        float,
        quant,
        images,
    }
}

/// The pipelines of [`cases`], built once per test binary.
fn pipelines() -> &'static [Pipeline] {
    static P: OnceLock<Vec<Pipeline>> = OnceLock::new();
    P.get_or_init(|| cases().iter().map(build).collect())
}

fn f32_weights<'m>(m: &Model<'m>, case: &Case) -> ImageWeights<'m, F32Backend> {
    let mut arena = Arena::new(&mut []);
    let wv = load_image_encoder::<F32Backend>(m, &mut arena, case.h, case.w).unwrap();
    assert_eq!(arena.used(), 0);
    wv
}

// ---------------------------------------------------------------------------
// Wiring: the loaded layers equal layers prepared by hand from the tensors
// ---------------------------------------------------------------------------

fn f32_of<'m>(map: &'m TensorMap, name: &str) -> &'m [f32] {
    map.get(name)
        .unwrap_or_else(|| panic!("{name}"))
        .as_f32()
        .unwrap()
}

/// `{tensor}.qparams` of the int8 map; the max-pool keeps the stem's.
fn qp(map: &TensorMap, tensor: &str) -> QuantParams {
    let t = if tensor == "image.pool" {
        "image.stem"
    } else {
        tensor
    };
    let v = f32_of(map, &format!("{t}.qparams"));
    QuantParams::new(v[0], v[1] as i32).unwrap()
}

fn hand_f32<'m>(case: &Case, map: &'m TensorMap) -> ImageWeights<'m, F32Backend> {
    let g = image_graph(&case.cfg, case.h, case.w).unwrap();
    let mut wv = ImageWeights::<F32Backend>::new();
    for c in &g.convs {
        let w = f32_of(map, &format!("{}.weight", c.name));
        let b = f32_of(map, &format!("{}.bias", c.name));
        let layer = Conv2dF32::new(c.shape, w, Some(b), c.act).unwrap();
        assert!(wv.convs.push(layer).is_ok());
    }
    for _ in &g.upsamples {
        assert!(wv.upsamples.push(UpsampleAddF32).is_ok());
    }
    wv
}

fn hand_i8<'m>(
    case: &Case,
    map: &'m TensorMap,
    arena: &mut Arena<'m>,
) -> ImageWeights<'m, I8Backend> {
    let g = image_graph(&case.cfg, case.h, case.w).unwrap();
    let mut wv = ImageWeights::<I8Backend>::new();
    for c in &g.convs {
        let output = qp(map, c.name);
        let act = match c.act {
            Activation::Relu => ActI8::relu(output.zero_point as i8),
            _ => ActI8::identity(),
        };
        let cfg = Conv2dI8Config {
            shape: c.shape,
            layer: I8LayerConfig {
                weights: map
                    .get(&format!("{}.weight", c.name))
                    .unwrap()
                    .as_i8()
                    .unwrap(),
                weight_scales: f32_of(map, &format!("{}.weight_scale", c.name)),
                bias: Some(
                    map.get(&format!("{}.bias", c.name))
                        .unwrap()
                        .as_i32()
                        .unwrap(),
                ),
                input: qp(map, c.input),
                output,
                residual: c.residual.map(|r| qp(map, r)),
                act,
            },
        };
        let kernel = Conv2dI8::prepare_in(&cfg, arena).unwrap();
        assert!(wv.convs.push(Conv2dI8Layer::int8(kernel, output)).is_ok());
    }
    for u in &g.upsamples {
        let output = qp(map, u.name);
        let kernel =
            Upsample2xAddI8::prepare(qp(map, u.coarse), qp(map, u.lateral), output).unwrap();
        assert!(wv
            .upsamples
            .push(UpsampleAddI8Layer { kernel, output })
            .is_ok());
    }
    wv
}

/// The int8 tensors represent the float ones, for every conv of every case:
/// weights within half a step of their channel scale, biases within half a
/// step of `s_in s_w[c]` with `s_in` the scale of the conv's real input
/// (the max-pool's is the stem's), so the loader asked for each bias with
/// the right input scale (the hand-prepared comparison below uses the
/// stored biases and would not see a wrong one).
#[test]
fn int8_tensors_match_the_float_model() {
    for (case, p) in cases().iter().zip(pipelines()) {
        let g = image_graph(&case.cfg, case.h, case.w).unwrap();
        for c in &g.convs {
            let w = f32_of(&p.float, &format!("{}.weight", c.name));
            let b = f32_of(&p.float, &format!("{}.bias", c.name));
            let q = p.quant.get(&format!("{}.weight", c.name)).unwrap();
            let q = q.as_i8().unwrap();
            let s = f32_of(&p.quant, &format!("{}.weight_scale", c.name));
            let bi = p.quant.get(&format!("{}.bias", c.name)).unwrap();
            let bi = bi.as_i32().unwrap();
            let per = w.len() / c.shape.c_out;
            assert_eq!(
                (q.len(), s.len(), bi.len()),
                (w.len(), c.shape.c_out, c.shape.c_out)
            );
            for (k, (&wf, &wi)) in w.iter().zip(q).enumerate() {
                let sw = s[k / per] as f64;
                assert!(
                    (wi as f64 * sw - wf as f64).abs() <= sw * (0.5 + 1e-6),
                    "{} {}.weight[{k}]",
                    case.label,
                    c.name
                );
            }
            let s_in = qp(&p.quant, c.input).scale as f64;
            for (k, (&bf, &b32)) in b.iter().zip(bi).enumerate() {
                let step = s_in * s[k] as f64;
                assert!(
                    (b32 as f64 * step - bf as f64).abs() <= step * (0.5 + 1e-6),
                    "{} {}.bias[{k}]",
                    case.label,
                    c.name
                );
            }
        }
    }
}

/// Both tiny backbones (R18: the pool feeds `layer1.0` directly, as input
/// and residual; R50: `layer1.0` has a stride-1 projection): every layer
/// bit for bit, f32 and int8.
#[test]
fn loaded_layers_match_hand_prepared_ones() {
    for (case, p) in cases().iter().zip(pipelines()).take(2) {
        let fm = Model::new(case.cfg, Precision::F32, &p.float).unwrap();
        let loaded = f32_weights(&fm, case);
        let hand = hand_f32(case, &p.float);
        let img = &p.images[TEST_CAM];
        let (mut rl, mut rh) = (Record::default(), Record::default());
        run(case, &loaded, img, &mut rl).unwrap();
        run(case, &hand, img, &mut rh).unwrap();
        assert_eq!(rl.order, rh.order, "{}", case.label);
        assert_eq!(rl.raw, rh.raw, "{} f32", case.label);

        let qm = Model::new(case.cfg, Precision::Int8, &p.quant).unwrap();
        let bytes = image_load_plan(ArenaPlan::new(), &case.cfg, case.h, case.w, true);
        let mut b1 = vec![0u8; bytes.bytes_unaligned()];
        let mut a1 = Arena::new(&mut b1);
        let loaded = load_image_encoder::<I8Backend>(&qm, &mut a1, case.h, case.w).unwrap();
        let mut b2 = vec![0u8; bytes.bytes_unaligned()];
        let mut a2 = Arena::new(&mut b2);
        let hand = hand_i8(case, &p.quant, &mut a2);
        let in_p = qm.qparams(IMAGE_INPUT).unwrap();
        let q: Vec<i8> = img.iter().map(|&x| in_p.quantize(x)).collect();
        let (mut rl, mut rh) = (Record::default(), Record::default());
        let ol = run(case, &loaded, &q, &mut rl).unwrap();
        let oh = run(case, &hand, &q, &mut rh).unwrap();
        assert_eq!(rl.order, rh.order, "{}", case.label);
        assert_eq!(rl.raw, rh.raw, "{} int8", case.label);
        assert_eq!((ol.i4, ol.i8), (oh.i4, oh.i8));
    }
}

// ---------------------------------------------------------------------------
// int8 vs f32
// ---------------------------------------------------------------------------

/// Per-layer SQNR floors (dB) of the int8 path vs f32, for every observed
/// layer: `(label, calibration camera, held-out camera)`.
///
/// On a calibration camera no value leaves its calibrated range (asserted),
/// so the error is rounding only: each layer output rounds once (uniform
/// noise of `Delta^2 / 12`, `Delta = range / 255`: 40-49 dB alone for
/// these maps) and the weights round per channel (step `max|w| / 127`:
/// ~48 dB for the uniform seeded weights). The noise of every earlier
/// layer on the path propagates and adds in power (amplified where the
/// residual adds and ReLUs let it through), so `n` layers of ~40-45 dB
/// sources give roughly `10 log10(n)` dB less: ~27-32 dB at the depth of
/// ResNet-18's layer4 and the FPN (n ~ 20), ~23-28 dB for ResNet-50
/// (n ~ 50). Measured worst: 26.0-28.4 (R18), 25.8-27.2 (R50). The floors
/// are the measured worst minus ~4 dB.
///
/// The held-out camera (CAM_FRONT) also saturates in the tiny models: their
/// deep maps have few values (layer4 is 2 x 2 x 64 at 64 x 48), so the
/// calibrated ranges are narrow and a few held-out values (0.1-0.3 % of a
/// group, counted in the report) fall outside; one saturated outlier costs
/// more than all the rounding of a small map, so these floors are lower
/// (measured worst minus 4 dB). Calibrating on the five cameras without
/// their mirror images gave 14.6 dB (tiny-r18 layer4.0.downsample): the
/// mirrors are there to widen the ranges. Measured worst (calibration /
/// held-out): tiny-r18 26.0 / 22.6, tiny-r50 27.2 / 22.1, embedded-r18
/// 28.4 / 29.5, embedded-r50 25.8 / 27.5 (the per-group table is printed).
const SQNR_FLOORS_DB: [(&str, f64, f64); 4] = [
    ("tiny-r18", 22.0, 18.0),
    ("tiny-r50", 23.0, 18.0),
    ("embedded-r18", 24.0, 25.0),
    ("embedded-r50", 21.0, 23.0),
];

/// Layer group of a name, for the report.
fn group(name: &str) -> &'static str {
    if name == "image.stem" || name == "image.pool" {
        "stem+pool"
    } else if name.starts_with("image.layer1") {
        "layer1"
    } else if name.starts_with("image.layer2") {
        "layer2"
    } else if name.starts_with("image.layer3") {
        "layer3"
    } else if name.starts_with("image.layer4") {
        "layer4"
    } else if name.starts_with("image.fpn") {
        "fpn"
    } else {
        "i4/i8"
    }
}

/// Per group: layers, min SQNR on the calibration camera, min on the
/// held-out camera, held-out values outside their range / all values.
type GroupRow = (usize, f64, f64, usize, usize);

#[test]
fn int8_per_layer_sqnr_calibration_and_held_out_camera() {
    for ((case, p), (label, floor_cal, floor_held)) in
        cases().iter().zip(pipelines()).zip(SQNR_FLOORS_DB)
    {
        assert_eq!(case.label, label);
        let fm = Model::new(case.cfg, Precision::F32, &p.float).unwrap();
        let fw = f32_weights(&fm, case);
        let qm = Model::new(case.cfg, Precision::Int8, &p.quant).unwrap();
        let plan = image_load_plan(ArenaPlan::new(), &case.cfg, case.h, case.w, true);
        let mut buf = vec![0u8; plan.bytes_unaligned()];
        let mut arena = Arena::new(&mut buf);
        let iw = load_image_encoder::<I8Backend>(&qm, &mut arena, case.h, case.w).unwrap();
        let in_p = qm.qparams(IMAGE_INPUT).unwrap();
        let g = image_graph(&case.cfg, case.h, case.w).unwrap();

        let mut groups: BTreeMap<&str, GroupRow> = BTreeMap::new();
        let mut worst = [
            (f64::INFINITY, String::new()),
            (f64::INFINITY, String::new()),
        ];
        for (k, (cam, floor)) in [(0, floor_cal), (TEST_CAM, floor_held)]
            .into_iter()
            .enumerate()
        {
            let img = &p.images[cam];
            let q: Vec<i8> = img.iter().map(|&x| in_p.quantize(x)).collect();
            let (mut rf, mut ri) = (Record::default(), Record::default());
            run(case, &fw, img, &mut rf).unwrap();
            run(case, &iw, &q, &mut ri).unwrap();
            assert_eq!(rf.order, ri.order);
            assert_eq!(rf.order.len(), g.convs.len() + 1 + 3, "every layer");
            for name in &rf.order {
                let s = layer_sqnr_db(&rf, &ri, name);
                let t = if name == "image.pool" {
                    "image.stem"
                } else {
                    name
                };
                let qp = qm.qparams(t).unwrap();
                // Saturated: more than half a step beyond the int8 grid (the
                // rounded zero point may leave the range's ends up to half
                // a step outside, which is ordinary rounding).
                let half = 0.5 * qp.scale as f64;
                let lo = qp.dequantize(-128) as f64 - half;
                let hi = qp.dequantize(127) as f64 + half;
                let out = rf.real[name].iter().filter(|&&x| x < lo || x > hi).count();
                let e =
                    groups
                        .entry(group(name))
                        .or_insert((0, f64::INFINITY, f64::INFINITY, 0, 0));
                if k == 0 {
                    e.0 += 1;
                    e.1 = e.1.min(s);
                    assert_eq!(out, 0, "{label} {name}: a calibration image clips");
                } else {
                    e.2 = e.2.min(s);
                    e.3 += out;
                    e.4 += rf.real[name].len();
                }
                if s < worst[k].0 {
                    worst[k] = (s, name.clone());
                }
                assert!(s >= floor, "{label} cam {cam} {name}: {s:.1} dB < {floor}");
            }
        }
        println!(
            "{label} ({}x{}): per-layer SQNR int8 vs f32, min per group (dB)",
            case.w, case.h
        );
        println!("  group      layers  calib-cam  held-out  held-out clipped");
        for (gname, (n, c, h, out, all)) in &groups {
            println!("  {gname:<10} {n:>5}  {c:9.1}  {h:8.1}  {out:>5} / {all}");
        }
        println!(
            "  worst: calib {:.1} ({}), held-out {:.1} ({}); floors {floor_cal} / {floor_held}",
            worst[0].0, worst[0].1, worst[1].0, worst[1].1
        );
    }
}

// ---------------------------------------------------------------------------
// Arena
// ---------------------------------------------------------------------------

#[test]
fn load_plan_is_exact() {
    for (case, p) in cases().iter().zip(pipelines()) {
        let (cfg, h, w) = (&case.cfg, case.h, case.w);
        assert_eq!(
            image_load_plan(ArenaPlan::new(), cfg, h, w, false).bytes(),
            0
        );
        let fm = Model::new(*cfg, Precision::F32, &p.float).unwrap();
        f32_weights(&fm, case);

        let qm = Model::new(*cfg, Precision::Int8, &p.quant).unwrap();
        let bytes = image_load_plan(ArenaPlan::new(), cfg, h, w, true).bytes();
        assert!(bytes > 0);
        // Appended to a plan: the Requant slices start at its next
        // Requant-aligned offset and follow each other without padding.
        let after = image_load_plan(ArenaPlan::new().slice::<u8>(3), cfg, h, w, true).bytes();
        assert_eq!(
            after,
            3usize.next_multiple_of(align_of::<Requant>()) + bytes
        );
        let mut buf = vec![0u8; bytes + ARENA_ALIGN];
        let skip = buf.as_ptr().align_offset(ARENA_ALIGN);
        {
            let mut arena = Arena::new(&mut buf[skip..skip + bytes]);
            assert_eq!(arena.capacity(), bytes);
            load_image_encoder::<I8Backend>(&qm, &mut arena, h, w).unwrap();
            assert_eq!(arena.used(), bytes, "{}", case.label);
        }
        let mut arena = Arena::new(&mut buf[skip..skip + bytes - 1]);
        assert_eq!(
            load_image_encoder::<I8Backend>(&qm, &mut arena, h, w).err(),
            Some(Error::ArenaTooSmall {
                needed: bytes,
                available: bytes - 1
            }),
            "{}",
            case.label
        );
    }
}

// ---------------------------------------------------------------------------
// Errors
// ---------------------------------------------------------------------------

fn tensor_err(name: &str, problem: TensorProblem) -> Option<Error> {
    Some(Error::Tensor {
        name: fourd_core::model::TensorName::new(name),
        problem,
    })
}

fn load_err<B: Load>(case: &Case, precision: Precision, map: &TensorMap) -> Option<Error> {
    let m = Model::new(case.cfg, precision, map).unwrap();
    let plan = image_load_plan(ArenaPlan::new(), &case.cfg, case.h, case.w, true);
    let mut buf = vec![0u8; plan.bytes_unaligned()];
    let mut arena = Arena::new(&mut buf);
    load_image_encoder::<B>(&m, &mut arena, case.h, case.w).err()
}

#[test]
fn tensor_errors_name_the_tensor() {
    let cases = cases();
    let (case, p) = (&cases[1], &pipelines()[1]); // tiny ResNet-50
    let fl = |map: &TensorMap| load_err::<F32Backend>(case, Precision::F32, map);
    let il = |map: &TensorMap| load_err::<I8Backend>(case, Precision::Int8, map);
    assert_eq!(fl(&p.float), None);
    assert_eq!(il(&p.quant), None);

    // f32: a missing weight deep in the graph, a bias one too long, an
    // int8 tensor where f32 is expected.
    let mut m = p.float.clone();
    m.remove("image.layer3.4.conv2.weight").unwrap();
    assert_eq!(
        fl(&m),
        tensor_err("image.layer3.4.conv2.weight", TensorProblem::Missing)
    );
    let mut m = p.float.clone();
    m.insert_f32("image.stem.bias", &[9], vec![0.0; 9]).unwrap();
    assert_eq!(
        fl(&m),
        tensor_err(
            "image.stem.bias",
            TensorProblem::WrongLen {
                expected: 8,
                got: 9
            }
        )
    );
    let mut m = p.float.clone();
    m.insert_i8("image.fpn.lateral3.weight", &[16, 1, 1, 64], vec![0; 1024])
        .unwrap();
    assert_eq!(
        fl(&m),
        tensor_err(
            "image.fpn.lateral3.weight",
            TensorProblem::WrongDType {
                expected: DType::F32,
                got: DType::I8
            }
        )
    );

    // int8: the image input's and an upsample-add's parameters missing, a
    // weight-scale vector one short, a bias that is still f32.
    for name in ["image.input.qparams", "image.fpn.p3.qparams"] {
        let mut m = p.quant.clone();
        m.remove(name).unwrap();
        assert_eq!(il(&m), tensor_err(name, TensorProblem::Missing));
    }
    let mut m = p.quant.clone();
    m.insert_f32("image.i8.weight_scale", &[15], vec![0.01; 15])
        .unwrap();
    assert_eq!(
        il(&m),
        tensor_err(
            "image.i8.weight_scale",
            TensorProblem::WrongLen {
                expected: 16,
                got: 15
            }
        )
    );
    let mut m = p.quant.clone();
    m.insert_f32("image.layer1.0.downsample.bias", &[32], vec![0.0; 32])
        .unwrap();
    assert_eq!(
        il(&m),
        tensor_err(
            "image.layer1.0.downsample.bias",
            TensorProblem::WrongDType {
                expected: DType::I32,
                got: DType::F32
            }
        )
    );
    // A non-finite qparams scale is BadValue, named after the tensor.
    let mut m = p.quant.clone();
    m.insert_f32("image.layer2.0.conv1.qparams", &[2], vec![f32::NAN, 0.0])
        .unwrap();
    assert_eq!(
        il(&m),
        tensor_err("image.layer2.0.conv1", TensorProblem::BadValue)
    );

    // An image beyond the config's camera size.
    let fm = Model::new(case.cfg, Precision::F32, &p.float).unwrap();
    let mut none: [u8; 0] = [];
    let mut arena = Arena::new(&mut none);
    assert!(matches!(
        load_image_encoder::<F32Backend>(&fm, &mut arena, case.h, case.w + 1),
        Err(Error::CapacityExceeded {
            what: "image.width",
            ..
        })
    ));
}

/// The tensors do not depend on the image size (only the prepared convs
/// do): the same maps load for a smaller image and for an empty one, and
/// the loaded encoders run; the int8 plan does not depend on the size.
#[test]
fn same_tensors_load_for_other_image_sizes() {
    let cases = cases();
    for (case, p) in cases.iter().zip(pipelines()).take(2) {
        for (h, w) in [(32, 40), (0, 0)] {
            let small = Case { h, w, ..*case };
            let fm = Model::new(case.cfg, Precision::F32, &p.float).unwrap();
            let fw = f32_weights(&fm, &small);
            let img = vec![0.25f32; h * w * 3];
            let of = run(&small, &fw, &img, &mut Record::default()).unwrap();
            assert_eq!(
                of.i4.len(),
                h.div_ceil(4) * w.div_ceil(4) * case.cfg.d_model
            );

            let qm = Model::new(case.cfg, Precision::Int8, &p.quant).unwrap();
            let plan = image_load_plan(ArenaPlan::new(), &case.cfg, h, w, true);
            assert_eq!(
                plan,
                image_load_plan(ArenaPlan::new(), &case.cfg, case.h, case.w, true)
            );
            let mut buf = vec![0u8; plan.bytes_unaligned()];
            let mut arena = Arena::new(&mut buf);
            let iw = load_image_encoder::<I8Backend>(&qm, &mut arena, h, w).unwrap();
            assert_eq!(arena.used(), plan.bytes());
            let in_p = qm.qparams(IMAGE_INPUT).unwrap();
            let q: Vec<i8> = img.iter().map(|&x| in_p.quantize(x)).collect();
            let oi = run(&small, &iw, &q, &mut Record::default()).unwrap();
            assert_eq!((oi.i4.len(), oi.i8.len()), (of.i4.len(), of.i8.len()));
        }
    }
}
