//! The whole panoptic decoder (graph/panoptic_decoder) at the embedded
//! sizes (D 64, T 32, 4 heads, FFN 256, 16 classes) on a synthetic clip of
//! 2000 points with 120 / 250 / 500 / 1000 voxels at strides 8 / 4 / 2 / 1
//! in a 50 m scene and 0-2 pinhole cameras (I4 / I8 maps): per-layer int8
//! vs f32 SQNR for every named layer, the 0-camera case, 1/2/3-part
//! bit-identity, exact load and scratch plans, capacity, shape and
//! missing-tensor errors.
//!
//! Models come from the loader itself (a local stand-in for the std side
//! of fourd-quant): a recording [`TensorSource`] answers every request
//! with ones / zeros of the requested shape and lists the requests; the
//! f32 model fills them seeded (linear weights `U(-a, a)` with `a =
//! sqrt(3 / fan_in)`, i.e. variance `1 / fan_in`; biases `U(-0.05, 0.05)`;
//! LayerNorm gamma `1 + U(-0.1, 0.1)`, beta `U(-0.1, 0.1)`; alpha
//! `U(0.8, 1.2)`; learned queries `U(-1.5, 1.5)`, query_pos `U(-0.5,
//! 0.5)`). int8: the f32 forward runs with [`Ranges`] as its observer over
//! calibration clips (plus the inputs' ranges), a second recording pass
//! answers `X.qparams` from those ranges (so every `TensorWant::input_scale`
//! of a bias is the real one), then weights are quantised per channel and
//! biases at `s_in s_w` with `fourd_testkit::calib`.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::cell::RefCell;
use std::collections::HashMap;

use fourd_core::arena::{Arena, ArenaPlan, ARENA_ALIGN};
use fourd_core::config::Config;
use fourd_core::exec::{Executor, Sequential};
use fourd_core::fixedpoint::QuantParams;
use fourd_core::graph::backend::{F32Backend, I8Backend, NoObserver, Observer};
use fourd_core::graph::decoder::{fusion_block, fusion_block_scratch_bytes, FusionBlockInputs};
use fourd_core::graph::load::Load;
use fourd_core::graph::panoptic_decoder::{
    load_panoptic_decoder, panoptic_decoder, panoptic_decoder_capacity_plan,
    panoptic_decoder_load_plan, panoptic_decoder_scratch_plan, DecoderCamera, DecoderStride,
    PanopticDecoderInputParams, PanopticDecoderInputs, PanopticDecoderOutputs,
    PanopticDecoderWeights, BLOCK_STRIDES, POSENC_DEPTH, POSENC_FOURIER,
};
use fourd_core::graph::Ctx;
use fourd_core::kernels::bilinear::MapGeometry;
use fourd_core::kernels::posenc::posenc_default_params;
use fourd_core::kernels::projection::PinholeCamera;
use fourd_core::kernels::scatter_mean::VoxelPoints;
use fourd_core::model::{
    DType, Model, Precision, TensorData, TensorProblem, TensorSource, TensorWant,
};
use fourd_core::Error;
use fourd_testkit::calib::{
    layer_sqnr_db, quantise_bias, quantise_weights_per_channel, Ranges, Record,
};
use fourd_testkit::rng::Rng;

const N: usize = 2000;
/// Voxels of strides 8, 4, 2, 1 (block order).
const NV: [usize; 4] = [120, 250, 500, 1000];
const IMG_W: u32 = 416;
const IMG_H: u32 = 240;

fn cfg() -> Config {
    Config::embedded()
}

// ---------------------------------------------------------------------------
// Tensor sources
// ---------------------------------------------------------------------------

#[derive(Clone, Debug)]
enum Tensor {
    F32(Vec<f32>),
    I8(Vec<i8>),
    I32(Vec<i32>),
}

/// A `HashMap`-backed model.
#[derive(Clone, Debug, Default)]
struct MapSource(HashMap<String, Tensor>);

impl TensorSource for MapSource {
    fn tensor(&self, want: &TensorWant<'_>) -> Option<TensorData<'_>> {
        self.0.get(want.name).map(|t| match t {
            Tensor::F32(v) => TensorData::F32(v),
            Tensor::I8(v) => TensorData::I8(v),
            Tensor::I32(v) => TensorData::I32(v),
        })
    }
}

#[derive(Clone, Debug)]
struct Want {
    name: String,
    dtype: DType,
    shape: Vec<usize>,
    input_scale: Option<f32>,
}

/// Answers every request with ones (f32) / zeros (int) of its shape, and
/// `X.qparams` from `qparams` (int8 pass); records every request.
struct Recorder {
    wants: RefCell<Vec<Want>>,
    qparams: HashMap<String, Vec<f32>>,
    ones: Vec<f32>,
    zi8: Vec<i8>,
    zi32: Vec<i32>,
}

impl Recorder {
    fn new(qparams: HashMap<String, Vec<f32>>) -> Self {
        Recorder {
            wants: RefCell::new(Vec::new()),
            qparams,
            ones: vec![1.0; 1 << 16],
            zi8: vec![0; 1 << 16],
            zi32: vec![0; 1 << 16],
        }
    }
}

impl TensorSource for Recorder {
    fn tensor(&self, want: &TensorWant<'_>) -> Option<TensorData<'_>> {
        // Mixed-precision markers are absent: every layer stays int8.
        if fourd_quant::marker_layer(want.name).is_some() {
            return None;
        }
        self.wants.borrow_mut().push(Want {
            name: want.name.to_string(),
            dtype: want.dtype,
            shape: want.shape.to_vec(),
            input_scale: want.input_scale,
        });
        if want.name.ends_with(".qparams") {
            return self.qparams.get(want.name).map(|v| TensorData::F32(v));
        }
        let n = want.len();
        Some(match want.dtype {
            DType::F32 => TensorData::F32(&self.ones[..n]),
            DType::I8 => TensorData::I8(&self.zi8[..n]),
            DType::I32 => TensorData::I32(&self.zi32[..n]),
        })
    }
}

fn leak<T>(x: T) -> &'static T {
    Box::leak(Box::new(x))
}

/// An arena of exactly `bytes` bytes from an aligned start.
fn exact_arena(bytes: usize) -> Arena<'static> {
    let buf: &'static mut [u8] = Box::leak(vec![0u8; bytes + ARENA_ALIGN].into_boxed_slice());
    let off = buf.as_ptr().align_offset(ARENA_ALIGN);
    Arena::new(&mut buf[off..off + bytes])
}

fn big_arena() -> Arena<'static> {
    exact_arena(64 << 20)
}

/// The requests of the loader for `precision` (int8: with `qparams`).
fn record_wants(
    config: Config,
    precision: Precision,
    qparams: HashMap<String, Vec<f32>>,
    input_q: &PanopticDecoderInputParams<QuantParams>,
) -> Vec<Want> {
    let rec = Recorder::new(qparams);
    {
        let m = Model::new(config, precision, &rec).unwrap();
        let mut arena = big_arena();
        match precision {
            Precision::F32 => {
                load_panoptic_decoder::<F32Backend>(
                    &m,
                    &mut arena,
                    &PanopticDecoderInputParams::uniform(()),
                )
                .map(|_| ())
                .unwrap();
            }
            Precision::Int8 => {
                load_panoptic_decoder::<I8Backend>(&m, &mut arena, input_q)
                    .map(|_| ())
                    .unwrap();
            }
        }
    }
    rec.wants.into_inner()
}

fn f32_model(wants: &[Want], seed: u64) -> MapSource {
    let mut rng = Rng::new(seed);
    let mut src = MapSource::default();
    for w in wants {
        assert_eq!(w.dtype, DType::F32, "{}", w.name);
        let n: usize = w.shape.iter().product();
        let name = w.name.as_str();
        let v: Vec<f32> = if name == POSENC_FOURIER || name == POSENC_DEPTH {
            // The deterministic defaults (what the seeded model stores).
            let r = cfg().d_model / 4;
            let (mut b, mut f) = (vec![0.0; 3 * r], vec![0.0; r]);
            posenc_default_params(4 * r, &mut b, &mut f).unwrap();
            if name == POSENC_FOURIER {
                b
            } else {
                f
            }
        } else if name == "decoder.queries" {
            rng.vec_f32(n, -1.5, 1.5)
        } else if name == "decoder.query_pos" {
            rng.vec_f32(n, -0.5, 0.5)
        } else if name.ends_with(".alpha") {
            rng.vec_f32(n, 0.8, 1.2)
        } else if name.ends_with(".weight") && w.shape.len() == 2 {
            let a = (3.0 / w.shape[1] as f32).sqrt();
            rng.vec_f32(n, -a, a)
        } else if name.ends_with(".weight") {
            rng.vec_f32(n, 0.9, 1.1)
        } else if name.contains(".norm") && name.ends_with(".bias") {
            rng.vec_f32(n, -0.1, 0.1)
        } else if name.ends_with(".bias") {
            rng.vec_f32(n, -0.05, 0.05)
        } else {
            panic!("unexpected tensor {name}");
        };
        assert!(
            src.0.insert(w.name.clone(), Tensor::F32(v)).is_none(),
            "{name} twice"
        );
    }
    src
}

fn f32_of<'a>(src: &'a MapSource, name: &str) -> &'a [f32] {
    match &src.0[name] {
        Tensor::F32(v) => v,
        _ => panic!("{name} not f32"),
    }
}

fn qp_vec(p: QuantParams) -> Vec<f32> {
    vec![p.scale, p.zero_point as f32]
}

/// Every range as a `.qparams` answer.
fn qparams_of(r: &Ranges) -> HashMap<String, Vec<f32>> {
    r.0.keys()
        .map(|k| (format!("{k}.qparams"), qp_vec(r.params(k))))
        .collect()
}

fn input_params(r: &Ranges) -> PanopticDecoderInputParams<QuantParams> {
    PanopticDecoderInputParams {
        points: r.params("input.points"),
        voxels: [0, 1, 2, 3].map(|b| r.params(&format!("input.voxels.s{}", BLOCK_STRIDES[b]))),
        i4: r.params("input.i4"),
        i8: r.params("input.i8"),
    }
}

fn i8_model(f: &MapSource, r: &Ranges) -> MapSource {
    let input_q = input_params(r);
    let wants = record_wants(cfg(), Precision::Int8, qparams_of(r), &input_q);
    let mut src = MapSource::default();
    for w in &wants {
        let name = w.name.as_str();
        let t = if let Some(base) = name.strip_suffix(".qparams") {
            Tensor::F32(qp_vec(r.params(base)))
        } else if let Some(layer) = name.strip_suffix(".weight_scale") {
            let wf = f32_of(f, &format!("{layer}.weight"));
            Tensor::F32(quantise_weights_per_channel(wf, w.shape[0]).scales)
        } else if w.dtype == DType::I8 && name.ends_with(".weight") {
            Tensor::I8(quantise_weights_per_channel(f32_of(f, name), w.shape[0]).q)
        } else if w.dtype == DType::I8 {
            // Learned activation-like tensors (queries, query_pos).
            let p = r.params(name);
            Tensor::I8(f32_of(f, name).iter().map(|&x| p.quantize(x)).collect())
        } else if w.dtype == DType::I32 {
            let layer = name.strip_suffix(".bias").unwrap();
            let wf = f32_of(f, &format!("{layer}.weight"));
            let scales = quantise_weights_per_channel(wf, w.shape[0]).scales;
            Tensor::I32(quantise_bias(
                f32_of(f, name),
                w.input_scale.unwrap(),
                &scales,
            ))
        } else {
            // LayerNorm gamma / beta, alpha: f32 as in the float model.
            Tensor::F32(f32_of(f, name).to_vec())
        };
        src.0.insert(w.name.clone(), t);
    }
    src
}

// ---------------------------------------------------------------------------
// Synthetic clip
// ---------------------------------------------------------------------------

struct StrideData<T> {
    voxels: Vec<T>,
    centres: Vec<[f32; 3]>,
    point_voxel: Vec<u32>,
}

struct CamData<T> {
    cam: PinholeCamera,
    i4: Vec<T>,
    g4: MapGeometry,
    i8: Vec<T>,
    g8: MapGeometry,
}

struct Clip<T> {
    z: Vec<T>,
    strides: Vec<StrideData<T>>,
    cams: Vec<CamData<T>>,
}

fn normal(r: &mut Rng, n: usize) -> Vec<f32> {
    (0..n).map(|_| r.normal() as f32).collect()
}

/// LiDAR (x fwd, y left, z up) -> camera (x right, y down, z fwd); `back`
/// looks backwards. Camera 0.3 m above the sensor.
fn camera(back: bool) -> PinholeCamera {
    let s = if back { -1.0 } else { 1.0 };
    let k = [[150.0, 0.0, 208.0], [0.0, 150.0, 120.0], [0.0, 0.0, 1.0]];
    let e = [
        [0.0, -s, 0.0, 0.0],
        [0.0, 0.0, -1.0, 0.3],
        [s, 0.0, 0.0, 0.0],
        [0.0, 0.0, 0.0, 1.0],
    ];
    PinholeCamera::new(k, e, IMG_W, IMG_H).unwrap()
}

fn clip(seed: u64, cameras: usize) -> Clip<f32> {
    let d = cfg().d_model;
    let mut r = Rng::new(seed);
    let z = normal(&mut r, N * d);
    let strides = NV
        .iter()
        .map(|&nv| {
            let centres = (0..nv)
                .map(|_| {
                    [
                        r.uniform(-25.0, 25.0),
                        r.uniform(-25.0, 25.0),
                        r.uniform(-2.0, 3.0),
                    ]
                })
                .collect();
            // Every point in a voxel, a few voxels left empty.
            let point_voxel = (0..N)
                .map(|_| r.range_i64(0, nv as i64 - 1 - (nv as i64 / 50)) as u32)
                .collect();
            StrideData {
                voxels: normal(&mut r, nv * d),
                centres,
                point_voxel,
            }
        })
        .collect();
    let geom = |stride: u32| MapGeometry {
        height: (IMG_H / stride) as usize,
        width: (IMG_W / stride) as usize,
        channels: d,
        stride,
    };
    let cams = (0..cameras)
        .map(|k| {
            let (g4, g8) = (geom(4), geom(8));
            CamData {
                cam: camera(k == 1),
                i4: normal(&mut r, g4.height * g4.width * d),
                g4,
                i8: normal(&mut r, g8.height * g8.width * d),
                g8,
            }
        })
        .collect();
    Clip { z, strides, cams }
}

fn add_input_ranges(r: &mut Ranges, c: &Clip<f32>) {
    r.add("input.points", c.z.iter().copied());
    for (b, s) in c.strides.iter().enumerate() {
        r.add(
            &format!("input.voxels.s{}", BLOCK_STRIDES[b]),
            s.voxels.iter().copied(),
        );
    }
    for cam in &c.cams {
        r.add("input.i4", cam.i4.iter().copied());
        r.add("input.i8", cam.i8.iter().copied());
    }
}

fn quantise_clip(c: &Clip<f32>, ip: &PanopticDecoderInputParams<QuantParams>) -> Clip<i8> {
    let q = |p: QuantParams, v: &[f32]| v.iter().map(|&x| p.quantize(x)).collect::<Vec<i8>>();
    Clip {
        z: q(ip.points, &c.z),
        strides: c
            .strides
            .iter()
            .enumerate()
            .map(|(b, s)| StrideData {
                voxels: q(ip.voxels[b], &s.voxels),
                centres: s.centres.clone(),
                point_voxel: s.point_voxel.clone(),
            })
            .collect(),
        cams: c
            .cams
            .iter()
            .map(|k| CamData {
                cam: k.cam,
                i4: q(ip.i4, &k.i4),
                g4: k.g4,
                i8: q(ip.i8, &k.i8),
                g8: k.g8,
            })
            .collect(),
    }
}

// ---------------------------------------------------------------------------
// Running
// ---------------------------------------------------------------------------

#[derive(Debug)]
struct Out<T> {
    queries: Vec<T>,
    mask: Vec<T>,
    class: Vec<T>,
}

/// Image rows `M_s` per block (2 per valid projection per camera).
fn proj_rows<T>(c: &Clip<T>) -> [usize; 4] {
    let mut m = [0; 4];
    for (b, s) in c.strides.iter().enumerate() {
        for k in &c.cams {
            m[b] += 2 * s
                .centres
                .iter()
                .filter(|p| k.cam.project(**p).is_valid())
                .count();
        }
    }
    m
}

fn scratch_bytes<B: Load>(c: &Clip<B::Elem>, parts: usize) -> usize {
    panoptic_decoder_scratch_plan(
        ArenaPlan::new(),
        &cfg(),
        N,
        NV,
        proj_rows(c),
        parts,
        B::INT8,
    )
    .bytes()
}

/// Runs the decoder with an arena of `bytes` (default: the exact plan).
fn run<B: Load, O: Observer>(
    exec: &Sequential,
    w: &PanopticDecoderWeights<'_, B>,
    c: &Clip<B::Elem>,
    obs: &mut O,
    bytes: Option<usize>,
) -> Result<Out<B::Elem>, Error> {
    let config = cfg();
    let (d, t) = (config.d_model, config.queries);
    let c1 = config.classes.classes() + 1;
    let maps: Vec<VoxelPoints<'_>> = c
        .strides
        .iter()
        .zip(NV)
        .map(|(s, nv)| {
            let scratch = Box::leak(vec![0u32; N + nv + 1].into_boxed_slice());
            VoxelPoints::build(&s.point_voxel, nv, scratch).unwrap()
        })
        .collect();
    let strides = [0, 1, 2, 3].map(|b| DecoderStride {
        voxels: &c.strides[b].voxels[..],
        centres: &c.strides[b].centres[..],
        map: maps[b],
    });
    let cams: Vec<DecoderCamera<'_, B::Elem>> = c
        .cams
        .iter()
        .map(|k| DecoderCamera {
            camera: &k.cam,
            i4: &k.i4,
            i4_geom: k.g4,
            i8: &k.i8,
            i8_geom: k.g8,
        })
        .collect();
    let x = PanopticDecoderInputs {
        n_points: N,
        points: &c.z,
        strides,
        cameras: &cams,
    };
    let mut o = Out {
        queries: vec![B::Elem::default(); t * d],
        mask: vec![B::Elem::default(); N * t],
        class: vec![B::Elem::default(); t * c1],
    };
    let plan = scratch_bytes::<B>(c, exec.part_count(t));
    let mut arena = exact_arena(bytes.unwrap_or(plan));
    let mut outs = PanopticDecoderOutputs {
        queries: &mut o.queries,
        mask_logits: &mut o.mask,
        class_logits: &mut o.class,
    };
    panoptic_decoder::<B, _, _>(&mut Ctx::new(exec, &mut arena, obs), w, &x, &mut outs)?;
    assert_eq!(arena.used(), 0);
    Ok(o)
}

struct Models {
    f32_src: &'static MapSource,
    i8_src: &'static MapSource,
    input_q: PanopticDecoderInputParams<QuantParams>,
}

/// The seeded f32 model and its int8 version calibrated on clips 100..102
/// (two cameras) and 103 (none).
fn models() -> Models {
    let wants = record_wants(
        cfg(),
        Precision::F32,
        HashMap::new(),
        &PanopticDecoderInputParams::uniform(QuantParams::symmetric(1.0)),
    );
    let f32_src: &'static MapSource = leak(f32_model(&wants, 7));
    let fw = load_f32(f32_src, cfg());
    let mut ranges = Ranges::default();
    for (seed, cams) in [(100, 2), (101, 2), (102, 1), (103, 0)] {
        let c = clip(seed, cams);
        add_input_ranges(&mut ranges, &c);
        run::<F32Backend, _>(&Sequential(1), &fw, &c, &mut ranges, None).unwrap();
    }
    let input_q = input_params(&ranges);
    let i8_src: &'static MapSource = leak(i8_model(f32_src, &ranges));
    Models {
        f32_src,
        i8_src,
        input_q,
    }
}

fn load_f32(
    src: &'static MapSource,
    config: Config,
) -> PanopticDecoderWeights<'static, F32Backend> {
    let m = leak(Model::new(config, Precision::F32, src).unwrap());
    let mut arena = big_arena();
    load_panoptic_decoder::<F32Backend>(m, &mut arena, &PanopticDecoderInputParams::uniform(()))
        .unwrap()
}

fn load_i8(
    src: &'static MapSource,
    input_q: &PanopticDecoderInputParams<QuantParams>,
) -> PanopticDecoderWeights<'static, I8Backend> {
    let m = leak(Model::new(cfg(), Precision::Int8, src).unwrap());
    let mut arena = big_arena();
    load_panoptic_decoder::<I8Backend>(m, &mut arena, input_q).unwrap()
}

/// Per-layer SQNR bound (dB) for every named layer of the decoder except
/// the soft-masked attention outputs (seed-7 weights, calibrated on clips
/// 100..103, test clip 5, two cameras). Measured: embeddings 48 dB,
/// positional encodings 49.7 dB, image features 36 dB, block 0 31..44 dB,
/// falling along the chain to 19.1 dB at `block3.norm6` / `head4.mask_logits`;
/// worst 18.7 dB at `block2.xattn_image.out` (28.6 dB without cameras).
/// Bound = worst measured minus 2.7 dB.
const SQNR_BOUND_DB: f64 = 16.0;
/// Bound for the outputs of the soft-masked attentions
/// (`decoder.block{b}.xattn_voxel.attn` / `.xattn_image.attn`). Their
/// softmax rows are peaked by the mask term (pooled mask logits up to ~28
/// here, `alpha ~ 1`, so up to ~7 logit units over 10^2..10^3 keys), so the
/// int8 error of the mask itself (the pool's 20..35 dB, inherited from Z
/// and Q) and of Q / K+E moves weight between the leading keys. Measured
/// on clips 5..8 (two cameras): 8.4..32 dB, worst 8.4 dB at
/// `block2.xattn_image.attn` of clip 5 (output max 2.18 at rms 0.28: a few
/// keys carry the row); without cameras 21.6 dB. The layers after them
/// stay within [`SQNR_BOUND_DB`]. Bound = worst measured minus 2.4 dB.
const MASKED_ATTN_BOUND_DB: f64 = 6.0;

fn sqnr_bound(name: &str) -> f64 {
    if name.ends_with(".xattn_voxel.attn") || name.ends_with(".xattn_image.attn") {
        MASKED_ATTN_BOUND_DB
    } else {
        SQNR_BOUND_DB
    }
}

fn check_sqnr(fr: &Record, ir: &Record, what: &str) -> f64 {
    assert_eq!(fr.order, ir.order, "{what}: same layers in the same order");
    let mut worst = (f64::INFINITY, String::new());
    let mut worst_other = (f64::INFINITY, String::new());
    for name in &fr.order {
        assert_eq!(fr.shape[name], ir.shape[name], "{name}");
        if fr.real[name].is_empty() || fr.real[name].iter().all(|&x| x == 0.0) {
            continue;
        }
        let s = layer_sqnr_db(fr, ir, name);
        if s < worst.0 {
            worst = (s, name.clone());
        }
        let bound = sqnr_bound(name);
        if bound == SQNR_BOUND_DB && s < worst_other.0 {
            worst_other = (s, name.clone());
        }
        assert!(s >= bound, "{what}: {name}: {s:.1} dB < {bound}");
    }
    eprintln!(
        "{what}: {} layers, worst {:.1} dB ({}), worst outside the masked attentions {:.1} dB ({})",
        fr.order.len(),
        worst.0,
        worst.1,
        worst_other.0,
        worst_other.1
    );
    worst.0
}

fn sqnr_report(fr: &Record, ir: &Record) {
    for name in &fr.order {
        if fr.real[name].is_empty() {
            continue;
        }
        eprintln!("  {name:45} {:6.1} dB", layer_sqnr_db(fr, ir, name));
    }
}

#[test]
fn int8_sqnr_every_layer_zero_cameras_and_partitions() {
    let md = models();
    let fw = load_f32(md.f32_src, cfg());
    let iw = load_i8(md.i8_src, &md.input_q);
    for cams in [2usize, 0] {
        let c = clip(5, cams);
        let cq = quantise_clip(&c, &md.input_q);
        let mut fr = Record::default();
        let fo = run::<F32Backend, _>(&Sequential(1), &fw, &c, &mut fr, None).unwrap();
        let mut ir = Record::default();
        let io = run::<I8Backend, _>(&Sequential(1), &iw, &cq, &mut ir, None).unwrap();
        if cams == 2 {
            sqnr_report(&fr, &ir);
        }
        check_sqnr(&fr, &ir, &format!("{cams} cameras"));
        // Layer list: 2 embeddings + 4 x (2 head + pos + image + block) + 2.
        let block = fr
            .order
            .iter()
            .filter(|n| n.starts_with("decoder.block0."))
            .count();
        assert_eq!(fr.order.len(), 2 + 4 * (4 + block) + 2);
        assert_eq!(fr.order[0], "decoder.queries");
        assert_eq!(fr.order.last().unwrap(), "decoder.head4.class_logits");
        // The outputs are the last layers' values.
        let raw_f: Vec<i64> = fo.mask.iter().map(|x| x.to_bits() as i64).collect();
        assert_eq!(fr.raw["decoder.head4.mask_logits"], raw_f);
        let raw_q: Vec<i64> = fo.queries.iter().map(|x| x.to_bits() as i64).collect();
        assert_eq!(fr.raw["decoder.block3.norm6"], raw_q);
        let raw_c: Vec<i64> = io.class.iter().map(|&x| x as i64).collect();
        assert_eq!(ir.raw["decoder.head4.class_logits"], raw_c);
        let p = iw.output_params();
        assert_eq!(p.mask_logits, md.blob_qparams("decoder.head4.mask_logits"));
        assert_eq!(
            p.class_logits,
            md.blob_qparams("decoder.head4.class_logits")
        );
        assert_eq!(p.queries, md.blob_qparams("decoder.block3.norm6"));
        let m_rows = proj_rows(&c);
        for b in 0..4 {
            let s = BLOCK_STRIDES[b];
            assert_eq!(fr.shape[&format!("decoder.image.s{s}")], [m_rows[b], 64]);
            assert_eq!(
                fr.shape[&format!("decoder.head{b}.mask_pool.s{s}")],
                [32, NV[b]]
            );
            let attn = format!("decoder.block{b}.xattn_image.attn");
            if cams == 0 {
                assert_eq!(m_rows[b], 0);
                // No keys: the attention term is real 0 in both paths, so
                // the sub-layer output is the residual plus the output
                // projection's bias (f32: exactly, up to the one rounding
                // of the sum).
                assert!(fr.real[&attn].iter().all(|&x| x == 0.0), "{attn}");
                assert!(ir.real[&attn].iter().all(|&x| x == 0.0), "{attn}");
                let bias = f32_of(
                    md.f32_src,
                    &format!("decoder.block{b}.xattn_image.out.bias"),
                );
                let x3 = &fr.real[&format!("decoder.block{b}.norm3")];
                let o = &fr.real[&format!("decoder.block{b}.xattn_image.out")];
                for (i, (&o, &x)) in o.iter().zip(x3).enumerate() {
                    let want = (x as f32 + bias[i % 64]) as f64;
                    assert!(
                        (o - want).abs() <= 1e-6 * (1.0 + want.abs()),
                        "{i}: {o} vs {want}"
                    );
                }
            } else {
                // About half of the voxels project into one of the two cameras.
                let frac = m_rows[b] as f64 / (2 * NV[b]) as f64;
                assert!((0.3..0.7).contains(&frac), "block {b}: {frac}");
            }
        }
        // Partition invariance, f32 and int8, bit for bit.
        let parts_list: &[usize] = if cams == 2 { &[2, 3, 7] } else { &[3] };
        for &parts in parts_list {
            let mut fr2 = Record::default();
            let fo2 = run::<F32Backend, _>(&Sequential(parts), &fw, &c, &mut fr2, None).unwrap();
            assert_eq!(fr.raw, fr2.raw, "f32, {parts} parts");
            assert_eq!(bits(&fo.class), bits(&fo2.class));
            let mut ir2 = Record::default();
            let io2 = run::<I8Backend, _>(&Sequential(parts), &iw, &cq, &mut ir2, None).unwrap();
            assert_eq!(ir.raw, ir2.raw, "int8, {parts} parts");
            assert_eq!(
                (&io.queries, &io.mask, &io.class),
                (&io2.queries, &io2.mask, &io2.class)
            );
        }
    }
}

fn bits(x: &[f32]) -> Vec<u32> {
    x.iter().map(|v| v.to_bits()).collect()
}

impl Models {
    /// The calibrated parameters of tensor `name` in the int8 model.
    fn blob_qparams(&self, name: &str) -> QuantParams {
        match &self.i8_src.0[&format!("{name}.qparams")] {
            Tensor::F32(v) => QuantParams::new(v[0], v[1] as i32).unwrap(),
            _ => panic!(),
        }
    }
}

#[test]
fn plans_are_exact() {
    let md = models();
    let config = cfg();
    // Load: exactly the plan; one byte less fails.
    for int8 in [false, true] {
        let need = panoptic_decoder_load_plan(ArenaPlan::new(), &config, int8).bytes();
        let (src, prec) = if int8 {
            (md.i8_src, Precision::Int8)
        } else {
            (md.f32_src, Precision::F32)
        };
        let m = leak(Model::new(config, prec, src).unwrap());
        let load = |arena: &mut Arena<'static>| -> Result<(), Error> {
            if int8 {
                load_panoptic_decoder::<I8Backend>(m, arena, &md.input_q).map(|_| ())
            } else {
                load_panoptic_decoder::<F32Backend>(
                    m,
                    arena,
                    &PanopticDecoderInputParams::uniform(()),
                )
                .map(|_| ())
            }
        };
        let mut a = exact_arena(need);
        load(&mut a).unwrap();
        assert_eq!(a.used(), need, "int8 {int8}");
        // The f32 decoder reads every tensor in place: no load bytes.
        assert_eq!(need == 0, !int8, "int8 {int8}: {need} load bytes");
        if need > 0 {
            let mut a = exact_arena(need - 1);
            assert!(
                matches!(load(&mut a), Err(Error::ArenaTooSmall { .. })),
                "int8 {int8}"
            );
        }
    }
    // Forward scratch: the exact plan runs (run() uses it), one byte less
    // fails, for 1 and 3 parts.
    let fw = load_f32(md.f32_src, config);
    let iw = load_i8(md.i8_src, &md.input_q);
    let c = clip(9, 2);
    let cq = quantise_clip(&c, &md.input_q);
    for parts in [1, 3] {
        let ex = Sequential(parts);
        let pc = ex.part_count(config.queries);
        let fb = scratch_bytes::<F32Backend>(&c, pc);
        let ib = scratch_bytes::<I8Backend>(&cq, pc);
        assert!(fb > ib);
        run::<F32Backend, _>(&ex, &fw, &c, &mut NoObserver, Some(fb)).unwrap();
        // Checked up front: nothing observed, the exact total reported.
        let mut r = Record::default();
        let e = run::<F32Backend, _>(&ex, &fw, &c, &mut r, Some(fb - 1));
        assert!(
            matches!(e, Err(Error::ArenaTooSmall { needed, available }) if needed == fb && available == fb - 1),
            "{e:?}"
        );
        assert!(r.order.is_empty());
        run::<I8Backend, _>(&ex, &iw, &cq, &mut NoObserver, Some(ib)).unwrap();
        let e = run::<I8Backend, _>(&ex, &iw, &cq, &mut NoObserver, Some(ib - 1));
        assert!(matches!(e, Err(Error::ArenaTooSmall { .. })), "{e:?}");
    }
    // The capacity plan bounds the runs.
    let cap = panoptic_decoder_capacity_plan(ArenaPlan::new(), &config, 1, true).bytes();
    assert!(cap >= scratch_bytes::<I8Backend>(&cq, 1));
    eprintln!(
        "load plan f32 {} B, int8 {} B; scratch (this clip) f32 {} B, int8 {} B; int8 at capacity {} B",
        panoptic_decoder_load_plan(ArenaPlan::new(), &config, false).bytes(),
        panoptic_decoder_load_plan(ArenaPlan::new(), &config, true).bytes(),
        scratch_bytes::<F32Backend>(&c, 1),
        scratch_bytes::<I8Backend>(&cq, 1),
        cap
    );
}

fn tensor_error(e: Result<(), Error>) -> (String, TensorProblem) {
    match e {
        Err(Error::Tensor { name, problem }) => (name.as_str().to_string(), problem),
        other => panic!("expected a tensor error, got {other:?}"),
    }
}

#[test]
fn errors_capacity_shapes_missing_tensors() {
    let md = models();
    // Missing tensors are named (f32 and int8).
    for (int8, missing) in [
        (false, "decoder.block2.xattn_voxel.attn.alpha"),
        (false, "decoder.block0.xattn_image.attn.alpha"),
        (true, "decoder.block3.xattn_image.attn.alpha"),
        (false, "decoder.query_pos"),
        (true, "decoder.head3.mask_pool.s1.qparams"),
        (true, "decoder.block1.ffn2.fc1.bias"),
    ] {
        let mut src = if int8 {
            md.i8_src.clone()
        } else {
            md.f32_src.clone()
        };
        assert!(src.0.remove(missing).is_some(), "{missing}");
        let src = leak(src);
        let prec = if int8 {
            Precision::Int8
        } else {
            Precision::F32
        };
        let m = leak(Model::new(cfg(), prec, src).unwrap());
        let mut arena = big_arena();
        let e = if int8 {
            load_panoptic_decoder::<I8Backend>(m, &mut arena, &md.input_q).map(|_| ())
        } else {
            load_panoptic_decoder::<F32Backend>(
                m,
                &mut arena,
                &PanopticDecoderInputParams::uniform(()),
            )
            .map(|_| ())
        };
        let (name, problem) = tensor_error(e);
        assert_eq!(name, missing);
        assert_eq!(problem, TensorProblem::Missing);
    }
    // A wrong shape is named too.
    let mut src = md.f32_src.clone();
    src.0
        .insert("decoder.queries".into(), Tensor::F32(vec![0.0; 5]));
    let m = leak(Model::new(cfg(), Precision::F32, leak(src)).unwrap());
    let e = load_panoptic_decoder::<F32Backend>(
        m,
        &mut big_arena(),
        &PanopticDecoderInputParams::uniform(()),
    );
    let (name, problem) = tensor_error(e.map(|_| ()));
    assert_eq!(name, "decoder.queries");
    assert!(matches!(
        problem,
        TensorProblem::WrongLen {
            expected: 2048,
            got: 5
        }
    ));

    // Positional-encoding frequencies: checked at load (finite, |v| <= 32
    // cycles/m), in both precisions; the shape too.
    let r = cfg().d_model / 4;
    for (int8, name, bad) in [
        (false, POSENC_FOURIER, vec![32.5; 3 * r]),
        (false, POSENC_DEPTH, vec![f32::NAN; r]),
        (true, POSENC_FOURIER, vec![f32::INFINITY; 3 * r]),
        (true, POSENC_DEPTH, vec![-33.0; r]),
        (false, POSENC_DEPTH, vec![0.5; r + 1]),
    ] {
        let mut src = if int8 {
            md.i8_src.clone()
        } else {
            md.f32_src.clone()
        };
        let wrong_len = bad.len() != r && name == POSENC_DEPTH;
        assert!(src.0.insert(name.into(), Tensor::F32(bad)).is_some());
        let prec = if int8 {
            Precision::Int8
        } else {
            Precision::F32
        };
        let m = leak(Model::new(cfg(), prec, leak(src)).unwrap());
        let e = if int8 {
            load_panoptic_decoder::<I8Backend>(m, &mut big_arena(), &md.input_q).map(|_| ())
        } else {
            load_panoptic_decoder::<F32Backend>(
                m,
                &mut big_arena(),
                &PanopticDecoderInputParams::uniform(()),
            )
            .map(|_| ())
        };
        let (got, problem) = tensor_error(e);
        assert_eq!(got, name);
        if wrong_len {
            assert!(
                matches!(problem, TensorProblem::WrongLen { .. }),
                "{problem:?}"
            );
        } else {
            assert_eq!(problem, TensorProblem::BadValue, "{name} int8 {int8}");
        }
    }
    // Any finite frequencies within the bound load and change the
    // encodings (they are model parameters, not constants).
    let mut src = md.f32_src.clone();
    src.0
        .insert(POSENC_DEPTH.into(), Tensor::F32(vec![32.0; r]));
    let m = leak(Model::new(cfg(), Precision::F32, leak(src)).unwrap());
    let w = load_panoptic_decoder::<F32Backend>(
        m,
        &mut big_arena(),
        &PanopticDecoderInputParams::uniform(()),
    )
    .unwrap();
    assert_eq!(w.posenc.dim(), cfg().d_model);

    // Projection capacity: 2 cameras project far more than 100 rows.
    let mut small = cfg();
    small.capacities.max_projections = 100;
    let fw = load_f32(md.f32_src, small);
    let c = clip(11, 2);
    let e = run::<F32Backend, _>(&Sequential(1), &fw, &c, &mut NoObserver, Some(64 << 20));
    match e {
        Err(Error::CapacityExceeded {
            what,
            capacity,
            requested,
        }) => {
            assert_eq!((what, capacity), ("decoder.image.s8", 100));
            assert_eq!(requested, proj_rows(&c)[0]);
        }
        other => panic!("{other:?}"),
    }
    // Nothing observed before the error.
    let mut r = Record::default();
    let _ = run::<F32Backend, _>(&Sequential(1), &fw, &c, &mut r, Some(64 << 20));
    assert!(r.order.is_empty());

    // Shapes and bad centres, before any work.
    let fw = load_f32(md.f32_src, cfg());
    let mut c = clip(12, 1);
    c.z.pop();
    let e = run::<F32Backend, _>(&Sequential(1), &fw, &c, &mut NoObserver, Some(64 << 20));
    assert!(
        matches!(
            e,
            Err(Error::ShapeMismatch {
                what: "decoder.points",
                ..
            })
        ),
        "{e:?}"
    );
    let mut c = clip(12, 1);
    c.strides[1].centres[3][1] = f32::NAN;
    let e = run::<F32Backend, _>(&Sequential(1), &fw, &c, &mut NoObserver, Some(64 << 20));
    assert!(
        matches!(
            e,
            Err(Error::NonFinite {
                what: "decoder.centres.s4",
                index: 10
            })
        ),
        "{e:?}"
    );
    let mut c = clip(12, 1);
    c.strides[2].voxels.push(0.0);
    let e = run::<F32Backend, _>(&Sequential(1), &fw, &c, &mut NoObserver, Some(64 << 20));
    assert!(
        matches!(
            e,
            Err(Error::ShapeMismatch {
                what: "decoder.voxels.s2",
                ..
            })
        ),
        "{e:?}"
    );
    let mut c = clip(12, 1);
    c.cams[0].i8.pop();
    let e = run::<F32Backend, _>(&Sequential(1), &fw, &c, &mut NoObserver, Some(64 << 20));
    assert!(
        matches!(
            e,
            Err(Error::ShapeMismatch {
                what: "decoder.camera.i8",
                ..
            })
        ),
        "{e:?}"
    );
    let mut few = cfg();
    few.capacities.max_cameras = 1;
    let fw1 = load_f32(md.f32_src, few);
    let e = run::<F32Backend, _>(
        &Sequential(1),
        &fw1,
        &clip(12, 2),
        &mut NoObserver,
        Some(64 << 20),
    );
    assert!(
        matches!(
            e,
            Err(Error::CapacityExceeded {
                what: "decoder.cameras",
                ..
            })
        ),
        "{e:?}"
    );
    let mut fewv = cfg();
    fewv.capacities.max_voxels = [1000, 500, 249, 120, 60];
    let fwv = load_f32(md.f32_src, fewv);
    let e = run::<F32Backend, _>(
        &Sequential(1),
        &fwv,
        &clip(12, 0),
        &mut NoObserver,
        Some(64 << 20),
    );
    assert!(
        matches!(
            e,
            Err(Error::CapacityExceeded {
                what: "decoder.voxels.s4",
                capacity: 249,
                requested: 250
            })
        ),
        "{e:?}"
    );
}

#[test]
fn f32_nan_point_reaches_every_query() {
    let md = models();
    let fw = load_f32(md.f32_src, cfg());
    let mut c = clip(13, 1);
    c.z[17 * 64 + 5] = f32::NAN;
    let mut r = Record::default();
    let o = run::<F32Backend, _>(&Sequential(1), &fw, &c, &mut r, None).unwrap();
    // Head 0 (learned queries): only point 17's row is NaN.
    let m0 = &r.real["decoder.head0.mask_logits"];
    for (i, v) in m0.iter().enumerate() {
        assert_eq!(v.is_nan(), i / 32 == 17, "{i}");
    }
    // Its voxel's mask column is NaN, and the voxel attention spreads it
    // to every query, so every output is NaN.
    assert!(o.queries.iter().all(|x| x.is_nan()));
    assert!(o.class.iter().all(|x| x.is_nan()));
    assert!(o.mask.iter().all(|x| x.is_nan()));
}

/// `v(j)` of every image feature row of block `b`: per camera the voxels
/// with a valid projection in voxel order, once for the I4 rows and once
/// for the I8 rows.
fn image_voxels<T>(c: &Clip<T>, b: usize) -> Vec<usize> {
    let mut v = vec![];
    for k in &c.cams {
        let valid: Vec<usize> = (0..NV[b])
            .filter(|&i| k.cam.project(c.strides[b].centres[i]).is_valid())
            .collect();
        v.extend(&valid);
        v.extend(&valid);
    }
    v
}

/// Runs fusion block `b` alone on the inputs the decoder run `rec`
/// observed, with the image encodings and mask columns gathered here from
/// `v(j)` (`shift` takes the mask column of voxel `v(j) + shift` instead:
/// a wrong gather), and returns the block's layers.
fn rerun_block<B: Load>(
    w: &PanopticDecoderWeights<'_, B>,
    c: &Clip<B::Elem>,
    rec: &Record,
    b: usize,
    elem: fn(i64) -> B::Elem,
    shift: usize,
) -> Record {
    let config = cfg();
    let (d, t, nv) = (config.d_model, config.queries, NV[b]);
    let s = BLOCK_STRIDES[b];
    let get = |name: &str| -> Vec<B::Elem> { rec.raw[name].iter().map(|&r| elem(r)).collect() };
    let queries = if b == 0 {
        get("decoder.queries")
    } else {
        get(&format!("decoder.block{}.norm6", b - 1))
    };
    let query_pos = get("decoder.query_pos");
    let pos = get(&format!("decoder.pos.s{s}"));
    let mask = get(&format!("decoder.head{b}.mask_pool.s{s}"));
    let image = get(&format!("decoder.image.s{s}"));
    let vj = image_voxels(c, b);
    let m = vj.len();
    let image_pos: Vec<B::Elem> = vj
        .iter()
        .flat_map(|&v| pos[v * d..(v + 1) * d].to_vec())
        .collect();
    let image_mask: Vec<B::Elem> = (0..t * m)
        .map(|k| mask[(k / m) * nv + (vj[k % m] + shift) % nv])
        .collect();
    let x = FusionBlockInputs {
        t,
        n: nv,
        m,
        queries: &queries,
        query_pos: Some(&query_pos),
        voxels: &c.strides[b].voxels,
        voxel_pos: &pos,
        mask: Some(&mask),
        image: &image,
        image_pos: &image_pos,
        image_mask: Some(&image_mask),
    };
    let mut arena = exact_arena(fusion_block_scratch_bytes::<B::Elem>(
        d, t, config.ffn, nv, m, 1,
    ));
    let mut r = Record::default();
    let mut out = vec![B::Elem::default(); t * d];
    fusion_block::<B, _, _>(
        &mut Ctx::new(&Sequential(1), &mut arena, &mut r),
        b,
        &w.blocks[b],
        &x,
        &mut out,
    )
    .unwrap();
    r
}

#[test]
fn image_attention_takes_the_mask_column_of_each_features_voxel() {
    // Eq. 3 for the image features: row j (from voxel v(j)) gets the mask
    // column M[:, v(j)] of the block's pooled mask. The decoder's block
    // layers equal, bit for bit, the block run on an independently gathered
    // mask (f32 and int8), and a wrong gather changes them.
    let md = models();
    let fw = load_f32(md.f32_src, cfg());
    let iw = load_i8(md.i8_src, &md.input_q);
    let c = clip(21, 2);
    let cq = quantise_clip(&c, &md.input_q);
    let mut fr = Record::default();
    run::<F32Backend, _>(&Sequential(1), &fw, &c, &mut fr, None).unwrap();
    let mut ir = Record::default();
    run::<I8Backend, _>(&Sequential(1), &iw, &cq, &mut ir, None).unwrap();
    for b in 0..4 {
        assert!(!image_voxels(&c, b).is_empty(), "block {b}: no image rows");
        let r = rerun_block(&fw, &c, &fr, b, |x| f32::from_bits(x as u32), 0);
        let ri = rerun_block(&iw, &cq, &ir, b, |x| x as i8, 0);
        assert_eq!(r.order.len(), 36);
        for l in &r.order {
            assert_eq!(r.raw[l], fr.raw[l], "f32 {l}");
            assert_eq!(ri.raw[l], ir.raw[l], "int8 {l}");
        }
        let bad = rerun_block(&fw, &c, &fr, b, |x| f32::from_bits(x as u32), 1);
        let attn = format!("decoder.block{b}.xattn_image.attn");
        assert_ne!(bad.raw[&attn], fr.raw[&attn], "{attn}");
    }
}
