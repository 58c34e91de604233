//! The LiDAR backbone (`graph::lidar`) on real SemanticKITTI scans, f32 and
//! int8, through `Model` / `load_lidar` / `lidar_backbone`.
//!
//! Data: scans 000000 (t-1, moved into frame 1's sensor frame with the
//! ground-truth poses and Tr from calib.txt, rel time -0.1 s) and 000001
//! (t), cropped to `|x|, |y| < CROP` m (every point inside kept). Camera:
//! KITTI's real P2 / Tr geometry (1241 x 376 image) with a SYNTHETIC
//! seeded I4 map (the samples have no images), so points in front of the
//! camera take MLP_fusion and the others MLP_pseudo.
//!
//! Weights (seeded, SplitMix64): every `.weight` uniform in `[-a, a]`,
//! `a = sqrt(6 / fan_in)` (He-uniform: uniform scaled by `1/sqrt(fan_in)`
//! with gain sqrt(6); `fan_in` = product of the dims after `c_out`, i.e.
//! `c_in` for linear and `K c_in` for sparse conv), every `.bias` uniform in
//! `[-0.1, 0.1]`. The tensor list comes from the loader itself: a
//! recording `TensorSource` answers every `TensorWant` with ones / zeros of
//! the requested shape and notes it. int8: the f32 forward runs with a
//! `Ranges` observer (plus the ranges of `input.points` and `image.i4`);
//! the int8 loader is recorded against a source that answers `.qparams`
//! from those ranges (so the bias `input_scale` hints are the real ones);
//! then weights are quantised per output channel and biases at
//! `s_in * s_w[c]` (tests/support/calib.rs).
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::cell::RefCell;
use std::collections::HashMap;
use std::sync::OnceLock;

use fourd_core::arena::Arena;
use fourd_core::config::Config;
use fourd_core::exec::{Executor, Sequential};
use fourd_core::fixedpoint::QuantParams;
use fourd_core::graph::backend::{F32Backend, I8Backend, NoObserver, Observer, TensorView};
use fourd_core::graph::lidar::{
    lidar_backbone, lidar_geometry_bytes, lidar_geometry_bytes_with, lidar_load_bytes,
    lidar_scratch_bytes, load_lidar, CameraFeatures, CornerTables, LidarGeometry, LidarInputs,
    LidarOutputs, LidarWeights, PointPixel,
};
use fourd_core::graph::load::Load;
use fourd_core::graph::Ctx;
use fourd_core::kernels::bilinear::MapGeometry;
use fourd_core::kernels::concat::{concat, ConcatF32, ConcatI8, ConcatPolicy};
use fourd_core::model::{
    DType, Model, Precision, TensorData, TensorProblem, TensorSource, TensorWant,
};
use fourd_core::Error;
use fourd_testkit::calib::{quantise_bias, quantise_weights_per_channel, Ranges};
use fourd_testkit::data::{data_dir, kitti_scan};
use fourd_testkit::rng::Rng;
use proptest::prelude::*;

/// Crop half-width in metres.
const CROP: f32 = 12.0;
/// Keep every SUBSAMPLE-th point of the crop (memory and time of the
/// per-layer records).
const SUBSAMPLE: usize = 12;
const SEED: u64 = 0x11da_4f00;
const IMG_W: f32 = 1241.0;
const IMG_H: f32 = 376.0;

// ----------------------------------------------------------------- data --

type M4 = [[f64; 4]; 4];

fn m34(v: &[f64]) -> M4 {
    let mut m = [[0.0; 4]; 4];
    for r in 0..3 {
        for c in 0..4 {
            m[r][c] = v[r * 4 + c];
        }
    }
    m[3][3] = 1.0;
    m
}

fn mul(a: &M4, b: &M4) -> M4 {
    let mut m = [[0.0; 4]; 4];
    for r in 0..4 {
        for c in 0..4 {
            m[r][c] = (0..4).map(|k| a[r][k] * b[k][c]).sum();
        }
    }
    m
}

fn rigid_inv(a: &M4) -> M4 {
    let mut m = [[0.0; 4]; 4];
    for r in 0..3 {
        for c in 0..3 {
            m[r][c] = a[c][r];
        }
        m[r][3] = -(0..3).map(|k| a[k][r] * a[k][3]).sum::<f64>();
    }
    m[3][3] = 1.0;
    m
}

fn apply(m: &M4, p: [f64; 3]) -> [f64; 3] {
    let mut o = [0.0; 3];
    for (r, v) in o.iter_mut().enumerate() {
        *v = m[r][0] * p[0] + m[r][1] * p[1] + m[r][2] * p[2] + m[r][3];
    }
    o
}

fn kitti_file(name: &str) -> String {
    std::fs::read_to_string(data_dir().join("semantickitti/sequences/00").join(name)).unwrap()
}

fn calib(key: &str) -> Vec<f64> {
    kitti_file("calib.txt")
        .lines()
        .find(|l| l.starts_with(&format!("{key}:")))
        .unwrap()
        .split_whitespace()
        .skip(1)
        .map(|x| x.parse().unwrap())
        .collect()
}

fn pose(i: usize) -> M4 {
    let line = kitti_file("poses.txt").lines().nth(i).unwrap().to_string();
    let v: Vec<f64> = line
        .split_whitespace()
        .map(|x| x.parse().unwrap())
        .collect();
    m34(&v)
}

/// The clip: xyz, the f32 point features `N x 8`, the pixels in camera 0.
struct Clip {
    xyz: Vec<[f32; 3]>,
    feats: Vec<f32>,
    pixels: Vec<PointPixel>,
}

fn clip(vs: f32) -> Clip {
    let tr = m34(&calib("Tr"));
    let p2 = calib("P2");
    // velo_{t-1} -> velo_t = Tr^-1 P_t^-1 P_{t-1} Tr.
    let prev_to_cur = mul(
        &rigid_inv(&tr),
        &mul(&rigid_inv(&pose(1)), &mul(&pose(0), &tr)),
    );
    let mut c = Clip {
        xyz: vec![],
        feats: vec![],
        pixels: vec![],
    };
    for (frame, t) in [(1usize, 0.0f32), (0, -0.1)] {
        for p in kitti_scan(frame).into_iter().step_by(SUBSAMPLE) {
            let mut q = [p[0] as f64, p[1] as f64, p[2] as f64];
            if frame == 0 {
                q = apply(&prev_to_cur, q);
            }
            let x = [q[0] as f32, q[1] as f32, q[2] as f32];
            if !(x[0].abs() < CROP && x[1].abs() < CROP) {
                continue;
            }
            let d: Vec<f32> = (0..3)
                .map(|a| x[a] - ((x[a] / vs).floor() + 0.5) * vs)
                .collect();
            c.feats
                .extend_from_slice(&[x[0], x[1], x[2], t, p[3], d[0], d[1], d[2]]);
            // Camera 2: pixel = P2 Tr [x; 1].
            let cam = apply(&tr, q);
            let px = (0..3)
                .map(|r| (0..3).map(|k| p2[r * 4 + k] * cam[k]).sum::<f64>() + p2[r * 4 + 3])
                .collect::<Vec<_>>();
            let pix = if px[2] > 0.5 {
                let (u, v) = ((px[0] / px[2]) as f32, (px[1] / px[2]) as f32);
                if (0.0..IMG_W).contains(&u) && (0.0..IMG_H).contains(&v) {
                    PointPixel { camera: 0, u, v }
                } else {
                    PointPixel::NONE
                }
            } else {
                PointPixel::NONE
            };
            c.pixels.push(pix);
            c.xyz.push(x);
        }
    }
    c
}

fn i4_geom(d: usize) -> MapGeometry {
    MapGeometry {
        height: (IMG_H as usize).div_ceil(4),
        width: (IMG_W as usize).div_ceil(4),
        channels: d,
        stride: 4,
    }
}

// -------------------------------------------------------------- sources --

#[derive(Clone, Debug)]
struct Want {
    name: String,
    dtype: DType,
    shape: Vec<usize>,
    input_scale: Option<f32>,
}

/// Answers every want with ones (f32, i8) / zeros (i32) of its shape, and
/// `.qparams` from `qparams` when given; records every want.
struct Recorder {
    wants: RefCell<Vec<Want>>,
    ones_f32: Vec<f32>,
    ones_i8: Vec<i8>,
    zeros_i32: Vec<i32>,
    qparams: HashMap<String, Vec<f32>>,
}

impl Recorder {
    fn new(qparams: HashMap<String, Vec<f32>>) -> Self {
        Recorder {
            wants: RefCell::new(vec![]),
            ones_f32: vec![1.0; 1 << 21],
            ones_i8: vec![1; 1 << 21],
            zeros_i32: vec![0; 1 << 16],
            qparams,
        }
    }
}

impl TensorSource for Recorder {
    fn tensor(&self, w: &TensorWant<'_>) -> Option<TensorData<'_>> {
        // Mixed-precision markers are absent: every layer stays int8.
        if fourd_quant::marker_layer(w.name).is_some() {
            return None;
        }
        self.wants.borrow_mut().push(Want {
            name: w.name.to_string(),
            dtype: w.dtype,
            shape: w.shape.to_vec(),
            input_scale: w.input_scale,
        });
        let n = w.len();
        match w.dtype {
            DType::F32 if w.name.ends_with(".qparams") => {
                self.qparams.get(w.name).map(|v| TensorData::F32(v))
            }
            DType::F32 => Some(TensorData::F32(&self.ones_f32[..n])),
            DType::I8 => Some(TensorData::I8(&self.ones_i8[..n])),
            DType::I32 => Some(TensorData::I32(&self.zeros_i32[..n])),
        }
    }
}

#[derive(Default)]
struct MapSource {
    f: HashMap<String, Vec<f32>>,
    q: HashMap<String, Vec<i8>>,
    b: HashMap<String, Vec<i32>>,
}

impl TensorSource for MapSource {
    fn tensor(&self, w: &TensorWant<'_>) -> Option<TensorData<'_>> {
        match w.dtype {
            DType::F32 => self.f.get(w.name).map(|v| TensorData::F32(v)),
            DType::I8 => self.q.get(w.name).map(|v| TensorData::I8(v)),
            DType::I32 => self.b.get(w.name).map(|v| TensorData::I32(v)),
        }
    }
}

/// A source without one tensor.
struct Without<'a> {
    inner: &'a dyn TensorSource,
    name: &'a str,
}

impl TensorSource for Without<'_> {
    fn tensor(&self, w: &TensorWant<'_>) -> Option<TensorData<'_>> {
        if w.name == self.name {
            None
        } else {
            self.inner.tensor(w)
        }
    }
}

fn record_wants<B: Load>(cfg: Config, prec: Precision, rec: &Recorder) -> Vec<Want> {
    let m = Model::new(cfg, prec, rec).unwrap();
    let mut buf = aligned(lidar_load_bytes(&cfg, prec == Precision::Int8));
    let mut arena = Arena::new(&mut buf.0[buf.1..]);
    load_lidar::<B>(&m, &mut arena).map(|_| ()).unwrap();
    rec.wants.borrow().clone()
}

fn seeded_f32(wants: &[Want]) -> MapSource {
    let mut rng = Rng::new(SEED);
    let mut s = MapSource::default();
    for w in wants {
        assert_eq!(w.dtype, DType::F32, "{}", w.name);
        let n: usize = w.shape.iter().product();
        let v = if w.name.ends_with(".weight") {
            let fan_in: usize = w.shape[1..].iter().product();
            let a = (6.0 / fan_in as f32).sqrt();
            rng.vec_f32(n, -a, a)
        } else if w.name.ends_with(".bias") {
            rng.vec_f32(n, -0.1, 0.1)
        } else {
            panic!("unexpected f32 tensor {}", w.name)
        };
        assert!(s.f.insert(w.name.clone(), v).is_none(), "{} twice", w.name);
    }
    s
}

fn qparams_of(r: &Ranges) -> HashMap<String, Vec<f32>> {
    r.0.keys()
        .map(|k| {
            let p = r.params(k);
            (format!("{k}.qparams"), vec![p.scale, p.zero_point as f32])
        })
        .collect()
}

fn int8_model(f: &MapSource, wants: &[Want], qp: &HashMap<String, Vec<f32>>) -> MapSource {
    let mut s = MapSource::default();
    let mut scales: HashMap<String, Vec<f32>> = HashMap::new();
    let mut quant = |prefix: &str, c_out: usize, s: &mut MapSource| -> Vec<f32> {
        scales
            .entry(prefix.to_string())
            .or_insert_with(|| {
                let qw = quantise_weights_per_channel(&f.f[&format!("{prefix}.weight")], c_out);
                s.q.insert(format!("{prefix}.weight"), qw.q);
                qw.scales
            })
            .clone()
    };
    for w in wants {
        let n = &w.name;
        match w.dtype {
            DType::I8 => {
                let prefix = n.strip_suffix(".weight").unwrap();
                quant(prefix, w.shape[0], &mut s);
            }
            DType::F32 if n.ends_with(".qparams") => {
                s.f.insert(n.clone(), qp[n].clone());
            }
            DType::F32 => {
                let prefix = n.strip_suffix(".weight_scale").unwrap();
                let sc = quant(prefix, w.shape[0], &mut s);
                s.f.insert(n.clone(), sc);
            }
            DType::I32 => {
                let prefix = n.strip_suffix(".bias").unwrap();
                let sc = quant(prefix, w.shape[0], &mut s);
                let b = quantise_bias(&f.f[n], w.input_scale.unwrap(), &sc);
                s.b.insert(n.clone(), b);
            }
        }
    }
    s
}

/// A zeroed buffer with an offset at which `bytes` bytes start 64-aligned.
fn aligned(bytes: usize) -> (Vec<u8>, usize) {
    let v = vec![0u8; bytes + 64];
    let off = v.as_ptr().align_offset(64);
    let mut v = v;
    v.truncate(off + bytes);
    (v, off)
}

fn leak(bytes: usize) -> &'static mut [u8] {
    let (v, off) = aligned(bytes);
    &mut Box::leak(v.into_boxed_slice())[off..]
}

// ---------------------------------------------------------------- setup --

struct Setup {
    cfg: Config,
    clip: Clip,
    i4: Vec<f32>,
    geom: LidarGeometry<'static>,
    f32_model: &'static MapSource,
    i8_model: &'static MapSource,
    ranges: Ranges,
    f32_wants: Vec<Want>,
    i8_wants: Vec<Want>,
}

fn outputs_len(geom: &LidarGeometry<'_>, d: usize) -> [usize; 5] {
    let nv = geom.n_voxels();
    [
        geom.n_points() * d,
        nv[3] * d,
        nv[2] * d,
        nv[1] * d,
        nv[0] * d,
    ]
}

struct Out<T> {
    bufs: [Vec<T>; 5],
}

/// Runs the backbone with scratch of exactly the planned size.
fn run<B: Load, E: Executor, O: Observer>(
    exec: &E,
    cfg: &Config,
    w: &LidarWeights<'_, B>,
    geom: &LidarGeometry<'_>,
    x: &LidarInputs<'_, B::Elem>,
    obs: &mut O,
) -> Result<Out<B::Elem>, Error> {
    let int8 = core::mem::size_of::<B::Elem>() == 1;
    let bytes = lidar_scratch_bytes(cfg, geom.n_points(), &geom.n_voxels(), exec.parts(), int8);
    let (mut buf, off) = aligned(bytes);
    let mut arena = Arena::new(&mut buf[off..]);
    let lens = outputs_len(geom, cfg.d_model);
    let mut o: [Vec<B::Elem>; 5] = lens.map(|n| vec![B::Elem::default(); n]);
    {
        let [z, v8, v4, v2, v1] = &mut o;
        lidar_backbone::<B, _, _>(
            &mut Ctx::new(exec, &mut arena, obs),
            w,
            geom,
            x,
            LidarOutputs { z, v8, v4, v2, v1 },
        )?;
    }
    Ok(Out { bufs: o })
}

fn inputs_f32<'a>(c: &'a Clip, cams: &'a [CameraFeatures<'a, f32>]) -> LidarInputs<'a, f32> {
    LidarInputs {
        points: &c.feats,
        pixels: if cams.is_empty() { &[] } else { &c.pixels },
        cameras: cams,
    }
}

fn load<B: Load>(
    cfg: Config,
    prec: Precision,
    src: &'static MapSource,
) -> LidarWeights<'static, B> {
    let m: &'static Model<'static> = Box::leak(Box::new(Model::new(cfg, prec, src).unwrap()));
    let mut arena = Arena::new(leak(lidar_load_bytes(&cfg, prec == Precision::Int8)));
    load_lidar::<B>(m, &mut arena).unwrap()
}

fn setup() -> &'static Setup {
    static S: OnceLock<Setup> = OnceLock::new();
    S.get_or_init(|| {
        let cfg = Config::embedded();
        let clip = clip(cfg.voxel_size);
        let d = cfg.d_model;
        let g = i4_geom(d);
        let i4 = Rng::new(SEED ^ 4).vec_f32(g.height * g.width * d, -1.0, 1.0);
        let geom = LidarGeometry::build(
            &Sequential(2),
            &cfg,
            &clip.xyz,
            &mut Arena::new(leak(lidar_geometry_bytes(&cfg, clip.xyz.len()))),
        )
        .unwrap();
        let f32_wants =
            record_wants::<F32Backend>(cfg, Precision::F32, &Recorder::new(HashMap::new()));
        let f32_model: &'static MapSource = Box::leak(Box::new(seeded_f32(&f32_wants)));
        let wf = load::<F32Backend>(cfg, Precision::F32, f32_model);
        let cams = [CameraFeatures {
            map: &i4[..],
            geom: g,
        }];
        let mut ranges = Ranges::default();
        run::<F32Backend, _, _>(
            &Sequential(1),
            &cfg,
            &wf,
            &geom,
            &inputs_f32(&clip, &cams),
            &mut ranges,
        )
        .unwrap();
        ranges.add("input.points", clip.feats.iter().copied());
        ranges.add("image.i4", i4.iter().copied());
        let qp = qparams_of(&ranges);
        let i8_wants = record_wants::<I8Backend>(cfg, Precision::Int8, &Recorder::new(qp.clone()));
        let i8_model: &'static MapSource =
            Box::leak(Box::new(int8_model(f32_model, &i8_wants, &qp)));
        Setup {
            cfg,
            clip,
            i4,
            geom,
            f32_model,
            i8_model,
            ranges,
            f32_wants,
            i8_wants,
        }
    })
}

/// Output parameters of output `o` (Z, V8, V4, V2, V1) of int8 weights.
fn wi_params(w: &LidarWeights<'_, I8Backend>, o: usize) -> QuantParams {
    if o == 0 {
        w.z.output
    } else {
        w.up[o - 1].head.output
    }
}

fn quantise(x: &[f32], p: QuantParams) -> Vec<i8> {
    x.iter().map(|&v| p.quantize(v)).collect()
}

/// Every layer name, in observation order (the module docs' list).
fn expected_names() -> Vec<String> {
    let mut v: Vec<String> = vec![];
    let mut push = |s: String| v.push(s);
    let point = |k: usize, push: &mut dyn FnMut(String)| {
        push(format!("lidar.point{k}.v2p"));
        push(format!("lidar.point{k}.mlp"));
        push(format!("lidar.point{k}"));
        for l in [
            "image",
            "mlp_fusion.fc1_point",
            "mlp_fusion.fc1_image",
            "mlp_fusion.fc2",
            "mlp_fusion.fc3",
            "mlp_pseudo.fc1",
            "mlp_pseudo.fc2",
            "mlp_pseudo.fc3",
        ] {
            push(format!("lidar.fusion{k}.{l}"));
        }
        push(format!("lidar.fusion{k}"));
        if k < 4 {
            push(format!("lidar.point{k}.p2v"));
        }
    };
    for s in [
        "lidar.point_stem.fc1",
        "lidar.point_stem.fc2",
        "lidar.p2v.s1",
        "lidar.stem.conv1",
        "lidar.stem.conv2",
    ] {
        push(s.to_string());
    }
    point(1, &mut push);
    for s in 1..=4 {
        push(format!("lidar.down{s}.conv"));
        for r in 1..=2 {
            push(format!("lidar.down{s}.res{r}.conv1"));
            push(format!("lidar.down{s}.res{r}.conv2"));
        }
    }
    point(2, &mut push);
    for u in 1..=4 {
        push(format!("lidar.up{u}.deconv"));
        push(format!("lidar.up{u}.concat"));
        push(format!("lidar.up{u}.res1.conv1"));
        push(format!("lidar.up{u}.res1.shortcut"));
        push(format!("lidar.up{u}.res1.conv2"));
        push(format!("lidar.up{u}.res2.conv1"));
        push(format!("lidar.up{u}.res2.conv2"));
        push(["lidar.v8", "lidar.v4", "lidar.v2", "lidar.v1"][u - 1].to_string());
        if u == 2 {
            point(3, &mut push);
        }
    }
    point(4, &mut push);
    push("lidar.z".to_string());
    v
}

/// The SQNR bound of a layer (dB), int8 end to end vs f32 (errors
/// accumulate through the ~110 layers; per-tensor min/max ranges of this
/// same clip). Empirical, stated with ~2.5 dB margin under the values
/// measured on this clip (printed by the test): >= 30.1 dB up to the
/// bottleneck (point stem .. down4), >= 25.6 dB after it (worst:
/// `lidar.fusion4.mlp_fusion.fc2`, `lidar.v1` 26.0, `lidar.z` 25.9).
/// Layers before point stage 2 must stay >= 27.5 dB, all others >= 23 dB.
fn sqnr_bound(name: &str, before_bottleneck: bool) -> f64 {
    let _ = name;
    if before_bottleneck {
        27.5
    } else {
        23.0
    }
}

/// A light recorder: per layer its shape, a digest of the raw bits and
/// (optionally) the real values as f32.
#[derive(Default)]
struct Lite {
    keep_real: bool,
    order: Vec<String>,
    shape: HashMap<String, Vec<usize>>,
    digest: HashMap<String, u64>,
    real: HashMap<String, Vec<f32>>,
}

impl Lite {
    fn real() -> Self {
        Lite {
            keep_real: true,
            ..Lite::default()
        }
    }
}

impl Observer for Lite {
    fn observe(&mut self, name: &str, t: TensorView<'_>) {
        assert!(!self.shape.contains_key(name), "{name} observed twice");
        assert_eq!(t.len(), t.shape().iter().product::<usize>(), "{name}");
        let mut h = Rng::new(0x5eed);
        let mut acc = 0u64;
        let mut mix = |b: u64| {
            h.0 ^= b;
            acc = acc.rotate_left(5) ^ h.next_u64();
        };
        match t {
            TensorView::F32 { data, .. } => data.iter().for_each(|x| mix(x.to_bits() as u64)),
            TensorView::I8 { data, .. } => data.iter().for_each(|&x| mix(x as u8 as u64)),
        }
        self.order.push(name.to_string());
        self.shape.insert(name.to_string(), t.shape().to_vec());
        self.digest.insert(name.to_string(), acc);
        if self.keep_real {
            self.real.insert(
                name.to_string(),
                (0..t.len()).map(|i| t.real(i).unwrap()).collect(),
            );
        }
    }
}

fn sqnr(a: &Lite, b: &Lite, name: &str) -> f64 {
    let r: Vec<f64> = a.real[name].iter().map(|&x| x as f64).collect();
    let t: Vec<f64> = b.real[name].iter().map(|&x| x as f64).collect();
    assert_eq!(r.len(), t.len(), "{name}");
    fourd_testkit::sqnr_db(&r, &t)
}

// ---------------------------------------------------------------- tests --

#[test]
fn every_layer_int8_vs_f32_sqnr_and_partitions() {
    let s = setup();
    let cfg = s.cfg;
    let t0 = std::time::Instant::now();
    let wf = load::<F32Backend>(cfg, Precision::F32, s.f32_model);
    let wi = load::<I8Backend>(cfg, Precision::Int8, s.i8_model);
    let g = i4_geom(cfg.d_model);
    let cams_f = [CameraFeatures {
        map: &s.i4[..],
        geom: g,
    }];
    let pin = s.ranges.params("input.points");
    let pi4 = s.ranges.params("image.i4");
    let feats_q = quantise(&s.clip.feats, pin);
    let i4_q = quantise(&s.i4, pi4);
    let cams_q = [CameraFeatures {
        map: &i4_q[..],
        geom: g,
    }];
    let xq = LidarInputs {
        points: &feats_q[..],
        pixels: &s.clip.pixels[..],
        cameras: &cams_q[..],
    };
    let xf = inputs_f32(&s.clip, &cams_f);
    let n_plus = s.clip.pixels.iter().filter(|p| p.is_some()).count();
    let nv = s.geom.n_voxels();
    eprintln!(
        "clip: {} points ({n_plus} with a pixel), voxels per stride {nv:?}",
        s.clip.xyz.len()
    );
    assert!(n_plus > 100 && n_plus < s.clip.xyz.len() - 100);

    let mut rf: Vec<Lite> = vec![];
    let mut ri: Vec<Lite> = vec![];
    let mut outs_f = vec![];
    let mut outs_i = vec![];
    for parts in [1, 2, 3] {
        let mut r = if parts == 1 {
            Lite::real()
        } else {
            Lite::default()
        };
        outs_f.push(
            run::<F32Backend, _, _>(&Sequential(parts), &cfg, &wf, &s.geom, &xf, &mut r).unwrap(),
        );
        rf.push(r);
        let mut r = if parts == 1 {
            Lite::real()
        } else {
            Lite::default()
        };
        outs_i.push(
            run::<I8Backend, _, _>(&Sequential(parts), &cfg, &wi, &s.geom, &xq, &mut r).unwrap(),
        );
        ri.push(r);
    }
    eprintln!("6 forwards: {:?}", t0.elapsed());
    // Names: exactly the documented list, in order, in both paths.
    let names = expected_names();
    assert_eq!(rf[0].order, names);
    assert_eq!(ri[0].order, names);
    // Partition invariance: bit-identical every layer and output.
    for p in 1..3 {
        assert!(
            rf[p].digest == rf[0].digest,
            "f32 differs with {} parts",
            p + 1
        );
        assert!(
            ri[p].digest == ri[0].digest,
            "int8 differs with {} parts",
            p + 1
        );
        for o in 0..5 {
            let a: Vec<u32> = outs_f[0].bufs[o].iter().map(|x| x.to_bits()).collect();
            let b: Vec<u32> = outs_f[p].bufs[o].iter().map(|x| x.to_bits()).collect();
            assert!(a == b, "f32 output {o}");
            assert!(outs_i[0].bufs[o] == outs_i[p].bufs[o], "int8 output {o}");
        }
    }
    // The outputs are the observed tensors.
    for (o, nm) in ["lidar.z", "lidar.v8", "lidar.v4", "lidar.v2", "lidar.v1"]
        .iter()
        .enumerate()
    {
        let p = wi_params(&wi, o);
        let got: Vec<f32> = outs_i[0].bufs[o].iter().map(|&x| p.dequantize(x)).collect();
        assert_eq!(got, ri[0].real[*nm], "{nm}");
    }
    // Per-layer SQNR.
    let mut worst = (f64::INFINITY, String::new());
    let mut report = String::new();
    for nm in &names {
        let sq = sqnr(&rf[0], &ri[0], nm);
        report.push_str(&format!("{nm:44} {sq:6.1} dB {:?}\n", rf[0].shape[nm]));
        if sq < worst.0 {
            worst = (sq, nm.clone());
        }
    }
    eprintln!("{report}worst {:.1} dB at {}", worst.0, worst.1);
    let mut before = true;
    for nm in &names {
        if nm == "lidar.point2.v2p" {
            before = false;
        }
        let sq = sqnr(&rf[0], &ri[0], nm);
        let bound = sqnr_bound(nm, before);
        assert!(sq >= bound, "{nm}: {sq:.1} dB < {bound} dB");
    }
}

/// f64 sparse conv straight from the MODEL tensor layout `[c_out, K,
/// c_in]` and the kernel map, `relu(b + sum W x [+ res])`: checks the
/// loader's transposition (both paths share it, so SQNR cannot).
fn conv_ref(
    m: &fourd_core::kernels::sparse::kernel_map::KernelMap<'_>,
    w: &[f32],
    b: &[f32],
    x: &[f32],
    (k, ci, co): (usize, usize, usize),
) -> Vec<f64> {
    let mut y = vec![0f64; m.n_out() * co];
    for o in 0..m.n_out() {
        for c in 0..co {
            let mut acc = b[c] as f64;
            for kk in 0..k {
                if let Some(i) = m.input(o, kk) {
                    for j in 0..ci {
                        acc += w[(c * k + kk) * ci + j] as f64 * x[i * ci + j] as f64;
                    }
                }
            }
            y[o * co + c] = acc.max(0.0);
        }
    }
    y
}

fn assert_close(name: &str, got: &[f32], want: &[f64]) {
    assert_eq!(got.len(), want.len(), "{name}");
    let scale = want.iter().fold(0f64, |a, &v| a.max(v.abs())).max(1e-6);
    for (i, (&g, &w)) in got.iter().zip(want).enumerate() {
        assert!(
            (g as f64 - w).abs() <= 1e-4 * scale,
            "{name}[{i}]: {g} vs {w}"
        );
    }
}

#[test]
fn f32_layers_match_references_and_geometry_is_consistent() {
    let s = setup();
    let cfg = s.cfg;
    let w = cfg.widths;
    let g = &s.geom;
    // Geometry: voxel of each point per stride = its stride-1 voxel >> i,
    // centres, voxel -> points lists, maps.
    let g0 = g.stride(0).unwrap();
    let n = g.n_points();
    assert_eq!(g.dropped(), 0);
    for i in 0..5 {
        let gi = g.stride(i).unwrap();
        assert_eq!(gi.n_voxels(), g.n_voxels()[i]);
        for p in 0..n {
            let c0 = g0.coords()[g0.point_voxel()[p] as usize];
            let ci = gi.coords()[gi.point_voxel()[p] as usize];
            assert_eq!(ci, [c0[0] >> i, c0[1] >> i, c0[2] >> i]);
        }
        let vs = cfg.voxel_size * (1 << i) as f32;
        for (c, m) in gi.coords().iter().zip(gi.centres()) {
            for a in 0..3 {
                assert_eq!(m[a], (c[a] as f32 + 0.5) * vs);
            }
        }
        let vp = gi.voxel_points();
        assert_eq!(vp.n_voxelised(), n);
        for v in (0..gi.n_voxels()).step_by(97) {
            for &p in vp.points_of(v) {
                assert_eq!(gi.point_voxel()[p as usize] as usize, v);
            }
        }
        assert_eq!(gi.subm3().n_out(), gi.n_voxels());
        if i < 4 {
            let d = g.down(i).unwrap();
            assert_eq!(d.down().n_in(), gi.n_voxels());
            assert_eq!(d.n_coarse(), g.n_voxels()[i + 1]);
            assert_eq!(d.up().n_out(), gi.n_voxels());
        }
        assert_eq!(g.corners_f32(i).is_some(), [0, 2, 4].contains(&i));
    }
    // Layers straight from the model tensors.
    let wf = load::<F32Backend>(cfg, Precision::F32, s.f32_model);
    let cams = [CameraFeatures {
        map: &s.i4[..],
        geom: i4_geom(cfg.d_model),
    }];
    let mut r = Lite::real();
    run::<F32Backend, _, _>(
        &Sequential(1),
        &cfg,
        &wf,
        g,
        &inputs_f32(&s.clip, &cams),
        &mut r,
    )
    .unwrap();
    let t = |n: &str| &s.f32_model.f[n];
    let y = conv_ref(
        g0.subm3(),
        t("lidar.stem.conv1.weight"),
        t("lidar.stem.conv1.bias"),
        &r.real["lidar.p2v.s1"],
        (27, w[0], w[0]),
    );
    assert_close("lidar.stem.conv1", &r.real["lidar.stem.conv1"], &y);
    let y = conv_ref(
        &g.down(0).unwrap().down(),
        t("lidar.down1.conv.weight"),
        t("lidar.down1.conv.bias"),
        &r.real["lidar.point1.p2v"],
        (8, w[0], w[1]),
    );
    assert_close("lidar.down1.conv", &r.real["lidar.down1.conv"], &y);
    let y = conv_ref(
        &g.down(0).unwrap().up(),
        t("lidar.up4.deconv.weight"),
        t("lidar.up4.deconv.bias"),
        &r.real["lidar.up3.res2.conv2"],
        (8, w[7], w[8]),
    );
    assert_close("lidar.up4.deconv", &r.real["lidar.up4.deconv"], &y);
    // Fusion order: point p with a pixel is row j of mlp_fusion.fc3 (j its
    // rank among such points, camera 0 only here); the others are rows of
    // mlp_pseudo.fc3 in ascending order; lidar.fusion1 merges them.
    let c = w[0];
    let fused = &r.real["lidar.fusion1"];
    let plus = &r.real["lidar.fusion1.mlp_fusion.fc3"];
    let minus = &r.real["lidar.fusion1.mlp_pseudo.fc3"];
    let (mut jp, mut jm) = (0, 0);
    for (p, px) in s.clip.pixels.iter().enumerate() {
        let row = &fused[p * c..(p + 1) * c];
        if px.is_some() {
            assert_eq!(row, &plus[jp * c..(jp + 1) * c], "point {p}");
            jp += 1;
        } else {
            assert_eq!(row, &minus[jm * c..(jm + 1) * c], "point {p}");
            jm += 1;
        }
    }
    // lidar.point1 = v2p + mlp (f32 add, exact).
    let sum: Vec<f32> = r.real["lidar.point1.v2p"]
        .iter()
        .zip(&r.real["lidar.point1.mlp"])
        .map(|(a, b)| a + b)
        .collect();
    assert_eq!(sum, r.real["lidar.point1"]);
}

#[test]
fn no_cameras_all_points_take_mlp_pseudo() {
    let s = setup();
    let cfg = s.cfg;
    let wf = load::<F32Backend>(cfg, Precision::F32, s.f32_model);
    let wi = load::<I8Backend>(cfg, Precision::Int8, s.i8_model);
    let feats_q = quantise(&s.clip.feats, s.ranges.params("input.points"));
    let xf = inputs_f32(&s.clip, &[]);
    let xq = LidarInputs {
        points: &feats_q[..],
        pixels: &[],
        cameras: &[],
    };
    let mut rf = Lite::real();
    let mut ri = Lite::real();
    let mut ri3 = Lite::default();
    run::<F32Backend, _, _>(&Sequential(1), &cfg, &wf, &s.geom, &xf, &mut rf).unwrap();
    run::<I8Backend, _, _>(&Sequential(1), &cfg, &wi, &s.geom, &xq, &mut ri).unwrap();
    run::<I8Backend, _, _>(&Sequential(3), &cfg, &wi, &s.geom, &xq, &mut ri3).unwrap();
    assert!(ri.digest == ri3.digest);
    let n = s.clip.xyz.len();
    for k in 1..=4 {
        assert_eq!(rf.shape[&format!("lidar.fusion{k}.image")][0], 0);
        assert_eq!(rf.shape[&format!("lidar.fusion{k}.mlp_pseudo.fc3")][0], n);
        // Every row of the stage output is MLP_pseudo's (same order).
        let a = &rf.digest[&format!("lidar.fusion{k}")];
        let b = &rf.digest[&format!("lidar.fusion{k}.mlp_pseudo.fc3")];
        assert_eq!(a, b);
    }
    // Calibrated with the camera run: still close on Z.
    let sq = sqnr(&rf, &ri, "lidar.z");
    eprintln!("no cameras: lidar.z int8 vs f32 {sq:.1} dB");
    assert!(sq >= 15.0, "{sq}");
}

/// An aligned arena of exactly `bytes` bytes.
fn exact(bytes: usize) -> (Vec<u8>, usize) {
    aligned(bytes)
}

#[test]
fn arena_plans_are_exact() {
    let s = setup();
    let cfg = s.cfg;
    // Figures at full embedded capacity (reported, not asserted).
    let nmax = 2 * cfg.capacities.max_points;
    let cap = cfg.capacities.max_voxels;
    eprintln!(
        "embedded at capacity: geometry {} B (Q15 only {} B), scratch int8 {} B / f32 {} B (2 parts)",
        lidar_geometry_bytes(&cfg, nmax),
        lidar_geometry_bytes_with(&cfg, nmax, CornerTables::Q15),
        lidar_scratch_bytes(&cfg, nmax, &cap, 2, true),
        lidar_scratch_bytes(&cfg, nmax, &cap, 2, false)
    );
    // Geometry.
    let gb = lidar_geometry_bytes(&cfg, s.clip.xyz.len());
    for (bytes, ok) in [(gb, true), (gb - 1, false)] {
        let (mut b, off) = exact(bytes);
        let mut a = Arena::new(&mut b[off..]);
        let r = LidarGeometry::build(&Sequential(1), &cfg, &s.clip.xyz, &mut a);
        if ok {
            let g = r.unwrap();
            assert_eq!(g.n_voxels(), s.geom.n_voxels());
            // The hash frame (the peak) is released; the rest stays.
            assert!(a.used() < gb);
        } else {
            assert!(
                matches!(r, Err(Error::ArenaTooSmall { .. })),
                "{:?}",
                r.map(|_| ())
            );
        }
    }
    // Geometry with one corner table only: exact too; the int8 backbone
    // on the Q15-only geometry gives the same outputs, the f32 one refuses it.
    let mut q15_geom = None;
    for t in [CornerTables::F32, CornerTables::Q15] {
        let gb = lidar_geometry_bytes_with(&cfg, s.clip.xyz.len(), t);
        assert!(gb < lidar_geometry_bytes(&cfg, s.clip.xyz.len()));
        let (mut buf, off) = exact(gb - 1);
        let r = LidarGeometry::build_with(
            &Sequential(1),
            &cfg,
            &s.clip.xyz,
            t,
            &mut Arena::new(&mut buf[off..]),
        );
        assert!(
            matches!(r, Err(Error::ArenaTooSmall { .. })),
            "{:?}",
            r.map(|_| ())
        );
        let g = LidarGeometry::build_with(
            &Sequential(1),
            &cfg,
            &s.clip.xyz,
            t,
            &mut Arena::new(leak(gb)),
        )
        .unwrap();
        assert_eq!(g.tables(), t);
        // Built with 1 part, the same tables as the setup's 2-part build.
        for i in [0, 2, 4] {
            match t {
                CornerTables::Q15 => assert!(g.corners_q15(i) == s.geom.corners_q15(i)),
                _ => assert!(g.corners_f32(i) == s.geom.corners_f32(i)),
            }
        }
        if t == CornerTables::Q15 {
            q15_geom = Some(g);
        }
    }
    // Loading: used() == plan; one byte short fails.
    for (prec, src) in [(Precision::F32, s.f32_model), (Precision::Int8, s.i8_model)] {
        let int8 = prec == Precision::Int8;
        let lb = lidar_load_bytes(&cfg, int8);
        let m = Model::new(cfg, prec, src).unwrap();
        let (mut b, off) = exact(lb);
        let mut a = Arena::new(&mut b[off..]);
        if int8 {
            load_lidar::<I8Backend>(&m, &mut a).map(|_| ()).unwrap();
        } else {
            load_lidar::<F32Backend>(&m, &mut a).map(|_| ()).unwrap();
        }
        assert_eq!(a.used(), lb, "{prec:?}");
        let (mut b, off) = exact(lb - 1);
        let mut a = Arena::new(&mut b[off..]);
        let r = if int8 {
            load_lidar::<I8Backend>(&m, &mut a).map(|_| ())
        } else {
            load_lidar::<F32Backend>(&m, &mut a).map(|_| ())
        };
        assert!(
            matches!(r, Err(Error::ArenaTooSmall { .. })),
            "{prec:?} {r:?}"
        );
        eprintln!("load {prec:?}: {lb} bytes");
    }
    // Forward scratch, f32 and int8, 1 and 3 parts: exact works, one short fails.
    let wf = load::<F32Backend>(cfg, Precision::F32, s.f32_model);
    let wi = load::<I8Backend>(cfg, Precision::Int8, s.i8_model);
    let feats_q = quantise(&s.clip.feats, s.ranges.params("input.points"));
    let xf = inputs_f32(&s.clip, &[]);
    let xq = LidarInputs {
        points: &feats_q[..],
        pixels: &[],
        cameras: &[],
    };
    let q15 = q15_geom.unwrap();
    let a = run::<I8Backend, _, _>(&Sequential(2), &cfg, &wi, &q15, &xq, &mut NoObserver).unwrap();
    let b =
        run::<I8Backend, _, _>(&Sequential(2), &cfg, &wi, &s.geom, &xq, &mut NoObserver).unwrap();
    assert!(a.bufs == b.bufs);
    let r = run::<F32Backend, _, _>(&Sequential(2), &cfg, &wf, &q15, &xf, &mut NoObserver);
    assert!(
        matches!(
            r,
            Err(Error::InvalidParameter {
                what: "lidar.geometry",
                ..
            })
        ),
        "{:?}",
        r.map(|_| ())
    );
    let n = s.geom.n_points();
    let nv = s.geom.n_voxels();
    for (parts, int8) in [(1, false), (3, true)] {
        {
            let sb = lidar_scratch_bytes(&cfg, n, &nv, parts, int8);
            eprintln!("scratch int8={int8} parts={parts}: {sb} bytes");
            for (bytes, ok) in [(sb, true), (sb - 1, false)] {
                let (mut b, off) = exact(bytes);
                let mut a = Arena::new(&mut b[off..]);
                let lens = outputs_len(&s.geom, cfg.d_model);
                let r = if int8 {
                    let mut o: [Vec<i8>; 5] = lens.map(|n| vec![0; n]);
                    let [z, v8, v4, v2, v1] = &mut o;
                    lidar_backbone::<I8Backend, _, _>(
                        &mut Ctx::new(&Sequential(parts), &mut a, &mut NoObserver),
                        &wi,
                        &s.geom,
                        &xq,
                        LidarOutputs { z, v8, v4, v2, v1 },
                    )
                } else {
                    let mut o: [Vec<f32>; 5] = lens.map(|n| vec![0.0; n]);
                    let [z, v8, v4, v2, v1] = &mut o;
                    lidar_backbone::<F32Backend, _, _>(
                        &mut Ctx::new(&Sequential(parts), &mut a, &mut NoObserver),
                        &wf,
                        &s.geom,
                        &xf,
                        LidarOutputs { z, v8, v4, v2, v1 },
                    )
                };
                if ok {
                    r.unwrap();
                    assert_eq!(a.used(), 0, "the frame is released");
                } else {
                    assert!(matches!(r, Err(Error::ArenaTooSmall { .. })), "{r:?}");
                }
            }
        }
    }
}

#[test]
fn capacity_errors_name_the_stride() {
    let s = setup();
    let nv = s.geom.n_voxels();
    for (i, what) in [
        "voxels.s1",
        "voxels.s2",
        "voxels.s4",
        "voxels.s8",
        "voxels.s16",
    ]
    .iter()
    .enumerate()
    {
        let mut cfg = s.cfg;
        // Stride i one voxel short (finer strides as needed, coarser ones
        // at most as large, so the config stays valid).
        let mut caps = cfg.capacities.max_voxels;
        caps[i] = nv[i] - 1;
        for j in i + 1..5 {
            caps[j] = caps[j].min(caps[i]);
        }
        cfg.capacities.max_voxels = caps;
        cfg.validate().unwrap();
        let mut a = Arena::new(leak(lidar_geometry_bytes(&cfg, s.clip.xyz.len())));
        match LidarGeometry::build(&Sequential(1), &cfg, &s.clip.xyz, &mut a) {
            Err(Error::CapacityExceeded {
                what: w,
                capacity,
                requested,
            }) => {
                assert_eq!(w, *what);
                assert_eq!(capacity, nv[i] - 1);
                assert_eq!(requested, nv[i]);
            }
            other => panic!("{what}: {:?}", other.map(|_| ())),
        }
    }
    // Too many points.
    let mut cfg = s.cfg;
    cfg.capacities.max_points = s.clip.xyz.len() / 2 - 1;
    cfg.capacities.max_voxels = [cfg.capacities.max_points; 5];
    let mut a = Arena::new(leak(lidar_geometry_bytes(&cfg, s.clip.xyz.len())));
    let r = LidarGeometry::build(&Sequential(1), &cfg, &s.clip.xyz, &mut a);
    assert!(
        matches!(
            r,
            Err(Error::CapacityExceeded {
                what: "lidar.points",
                ..
            })
        ),
        "{:?}",
        r.map(|_| ())
    );
    // A NaN coordinate is named.
    let mut xyz = s.clip.xyz[..100].to_vec();
    xyz[7][1] = f32::NAN;
    let mut a = Arena::new(leak(lidar_geometry_bytes(&s.cfg, 100)));
    let r = LidarGeometry::build(&Sequential(1), &s.cfg, &xyz, &mut a);
    assert!(
        matches!(
            r,
            Err(Error::NonFinite {
                what: "lidar.xyz",
                index: 7
            })
        ),
        "{:?}",
        r.map(|_| ())
    );
}

#[test]
fn missing_tensors_are_named() {
    let s = setup();
    let cfg = s.cfg;
    // Every tensor the loaders ask for is distinct; drop a few of each kind.
    for (prec, src, wants) in [
        (Precision::F32, s.f32_model, &s.f32_wants),
        (Precision::Int8, s.i8_model, &s.i8_wants),
    ] {
        let mut names: Vec<&str> = wants.iter().map(|w| w.name.as_str()).collect();
        names.sort();
        let mut twice: Vec<&str> = names
            .windows(2)
            .filter(|p| p[0] == p[1])
            .map(|p| p[0])
            .collect();
        twice.dedup();
        names.dedup();
        // Only the merged fusion outputs are asked twice (both fc3 layers
        // write lidar.fusion{k} at its parameters).
        let expect: Vec<String> = if prec == Precision::Int8 {
            (1..=4)
                .map(|k| format!("lidar.fusion{k}.qparams"))
                .collect()
        } else {
            vec![]
        };
        assert_eq!(twice, expect, "{prec:?}");
        for name in [
            "lidar.up3.res1.shortcut.weight",
            "lidar.down2.res2.conv1.bias",
            "lidar.fusion4.mlp_fusion.fc1_image.weight",
            "lidar.z.weight",
            "lidar.fusion2.qparams",
            "input.points.qparams",
            "lidar.up1.concat.qparams",
        ] {
            if prec == Precision::F32 && name.ends_with(".qparams") {
                continue;
            }
            assert!(names.contains(&name), "{prec:?} never asks for {name}");
            let w = Without { inner: src, name };
            let m = Model::new(cfg, prec, &w).unwrap();
            let mut a = Arena::new(leak(lidar_load_bytes(&cfg, prec == Precision::Int8)));
            let r = if prec == Precision::Int8 {
                load_lidar::<I8Backend>(&m, &mut a).map(|_| ())
            } else {
                load_lidar::<F32Backend>(&m, &mut a).map(|_| ())
            };
            match r {
                Err(Error::Tensor { name: got, problem }) => {
                    assert_eq!(got.as_str(), name);
                    assert_eq!(problem, TensorProblem::Missing);
                }
                other => panic!("{name}: {other:?}"),
            }
        }
    }
}

#[test]
fn bad_inputs_are_rejected() {
    let s = setup();
    let cfg = s.cfg;
    let wf = load::<F32Backend>(cfg, Precision::F32, s.f32_model);
    let g = i4_geom(cfg.d_model);
    let cams = [CameraFeatures {
        map: &s.i4[..],
        geom: g,
    }];
    let base = inputs_f32(&s.clip, &cams);
    let go = |x: &LidarInputs<'_, f32>, lens: [usize; 5]| {
        let (mut b, off) = aligned(1 << 12);
        let mut a = Arena::new(&mut b[off..]);
        let mut o: [Vec<f32>; 5] = lens.map(|n| vec![0.0; n]);
        let [z, v8, v4, v2, v1] = &mut o;
        lidar_backbone::<F32Backend, _, _>(
            &mut Ctx::new(&Sequential(1), &mut a, &mut NoObserver),
            &wf,
            &s.geom,
            x,
            LidarOutputs { z, v8, v4, v2, v1 },
        )
    };
    let lens = outputs_len(&s.geom, cfg.d_model);
    let what = |r: Result<(), Error>| match r {
        Err(Error::ShapeMismatch { what, .. })
        | Err(Error::OutOfRange { what, .. })
        | Err(Error::CapacityExceeded { what, .. }) => what,
        other => panic!("{other:?}"),
    };
    let short = &s.clip.feats[..s.clip.feats.len() - 1];
    assert_eq!(
        what(go(
            &LidarInputs {
                points: short,
                ..base
            },
            lens
        )),
        "lidar.points"
    );
    let px = &s.clip.pixels[1..];
    assert_eq!(
        what(go(&LidarInputs { pixels: px, ..base }, lens)),
        "lidar.pixels"
    );
    let mut bad_px = s.clip.pixels.clone();
    bad_px[3] = PointPixel {
        camera: 1,
        u: 1.0,
        v: 1.0,
    };
    assert_eq!(
        what(go(
            &LidarInputs {
                pixels: &bad_px,
                ..base
            },
            lens
        )),
        "lidar.pixels.camera"
    );
    let bad_cam = [CameraFeatures {
        map: &s.i4[1..],
        geom: g,
    }];
    assert_eq!(
        what(go(
            &LidarInputs {
                cameras: &bad_cam,
                ..base
            },
            lens
        )),
        "lidar.camera.map"
    );
    let many = [cams[0]; 7];
    assert_eq!(
        what(go(
            &LidarInputs {
                cameras: &many,
                ..base
            },
            lens
        )),
        "lidar.cameras"
    );
    for (i, nm) in [
        "lidar.out.z",
        "lidar.out.v8",
        "lidar.out.v4",
        "lidar.out.v2",
        "lidar.out.v1",
    ]
    .iter()
    .enumerate()
    {
        let mut l = lens;
        l[i] += 1;
        assert_eq!(what(go(&base, l)), *nm);
    }
    // Valid inputs with a too small arena: ArenaTooSmall, not a panic.
    assert!(matches!(go(&base, lens), Err(Error::ArenaTooSmall { .. })));
    // f32 NaN in one point's features propagates (no panic, NaN in Z).
    let mut feats = s.clip.feats.clone();
    feats[8 * 5] = f32::NAN;
    let x = LidarInputs {
        points: &feats,
        ..base
    };
    let out =
        run::<F32Backend, _, _>(&Sequential(1), &cfg, &wf, &s.geom, &x, &mut NoObserver).unwrap();
    assert!(out.bufs[0].iter().any(|v| v.is_nan()));
    // An empty clip works.
    let cfg0 = cfg;
    let mut a = Arena::new(leak(lidar_geometry_bytes(&cfg0, 0)));
    let g0 = LidarGeometry::build(&Sequential(1), &cfg0, &[], &mut a).unwrap();
    assert_eq!(g0.n_voxels(), [0; 5]);
    let x0 = LidarInputs::<f32> {
        points: &[],
        pixels: &[],
        cameras: &[],
    };
    let out =
        run::<F32Backend, _, _>(&Sequential(2), &cfg0, &wf, &g0, &x0, &mut NoObserver).unwrap();
    assert!(out.bufs.iter().all(|b| b.is_empty()));
}

// --------------------------------------------------------- concat kernel --

fn qp() -> impl Strategy<Value = QuantParams> {
    (1e-3f32..1.0, -128i32..=127).prop_map(|(s, z)| QuantParams::new(s, z).unwrap())
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(128))]

    /// int8 concat vs the f64 evaluation of the dequantised inputs. Bound
    /// (per element, in output LSB, before saturation which only reduces
    /// it): 1/2 (the single rounding) + 255 r 2^-31 (the Q0.31 mantissa of
    /// r = s_x / s_out, rounded to nearest) + 1e-9 (f64 slack).
    #[test]
    fn concat_i8_within_derived_bound(
        rows in 0usize..20, ca in 0usize..6, cb in 0usize..6,
        pa in qp(), pb in qp(), po in qp(), seed in any::<u64>(),
    ) {
        let mut rng = Rng::new(seed);
        let a = rng.vec_i8(rows * ca);
        let b = rng.vec_i8(rows * cb);
        let p = ConcatI8::prepare(pa, pb, po).unwrap();
        let c = ca + cb;
        let mut out = vec![0i8; rows * c];
        concat(&Sequential(1), &p, rows, &a, ca, &b, cb, &mut out).unwrap();
        for parts in [2, 3, 7] {
            let mut o2 = vec![0i8; rows * c];
            concat(&Sequential(parts), &p, rows, &a, ca, &b, cb, &mut o2).unwrap();
            prop_assert_eq!(&o2, &out);
        }
        for r in 0..rows {
            for j in 0..c {
                let (q, pin) = if j < ca { (a[r * ca + j], pa) } else { (b[r * cb + j - ca], pb) };
                let real = pin.scale as f64 * (q as i32 - pin.zero_point) as f64;
                let exact = (real / po.scale as f64 + po.zero_point as f64).clamp(-128.0, 127.0);
                let ratio = pin.scale as f64 / po.scale as f64;
                let bound = 0.5 + 255.0 * ratio * 2f64.powi(-31) + 1e-9;
                let got = out[r * c + j] as f64;
                prop_assert!((got - exact).abs() <= bound, "{got} vs {exact} (bound {bound})");
            }
        }
    }

    /// f32 concat is an exact copy (NaN bits included), for any part count.
    #[test]
    fn concat_f32_exact(rows in 0usize..20, ca in 0usize..6, cb in 0usize..6, seed in any::<u64>()) {
        let mut rng = Rng::new(seed);
        let mut a = rng.vec_f32(rows * ca, -5.0, 5.0);
        let b = rng.vec_f32(rows * cb, -5.0, 5.0);
        if !a.is_empty() {
            a[0] = f32::NAN;
        }
        let c = ca + cb;
        for parts in [1, 2, 3, 7] {
            let mut out = vec![0f32; rows * c];
            concat(&Sequential(parts), &ConcatF32, rows, &a, ca, &b, cb, &mut out).unwrap();
            for r in 0..rows {
                for j in 0..c {
                    let want = if j < ca { a[r * ca + j] } else { b[r * cb + j - ca] };
                    prop_assert_eq!(out[r * c + j].to_bits(), want.to_bits());
                }
            }
        }
    }
}

#[test]
fn concat_shapes_and_params() {
    let p = QuantParams::new(0.1, 3).unwrap();
    let c = ConcatI8::prepare(p, p, p).unwrap();
    // Equal parameters: exact copies.
    for q in i8::MIN..=i8::MAX {
        assert_eq!(c.map_a(q), q);
    }
    let mut out = vec![0i8; 6];
    let e = concat(&Sequential(1), &c, 2, &[1, 2, 3], 2, &[1, 2], 1, &mut out);
    assert!(matches!(
        e,
        Err(Error::ShapeMismatch {
            what: "concat.a",
            ..
        })
    ));
    let e = concat(&Sequential(1), &c, 2, &[1, 2, 3, 4], 2, &[1], 1, &mut out);
    assert!(matches!(
        e,
        Err(Error::ShapeMismatch {
            what: "concat.b",
            ..
        })
    ));
    let e = concat(
        &Sequential(1),
        &ConcatF32,
        2,
        &[0.0; 4],
        2,
        &[0.0; 2],
        1,
        &mut [0.0; 5],
    );
    assert!(matches!(
        e,
        Err(Error::ShapeMismatch {
            what: "concat.out",
            ..
        })
    ));
    concat(&Sequential(3), &ConcatF32, 0, &[], 4, &[], 2, &mut []).unwrap();
    let bad = QuantParams {
        scale: f32::NAN,
        zero_point: 0,
    };
    assert!(matches!(
        ConcatI8::prepare(bad, p, p),
        Err(Error::InvalidParameter {
            what: "concat.a",
            ..
        })
    ));
}
