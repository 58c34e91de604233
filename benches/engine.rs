//! Whole-clip benches of the engine (scalar kernels, one executor part),
//! on the seeded model and its per-tensor int8 quantisation:
//!
//! - `clip_embedded_nuscenes_1cam/{f32,int8}`: the `embedded` config on
//!   the nuScenes sample (34,688 points) with CAM_FRONT as RGB (the image
//!   encoder runs);
//! - `clip_paper_nuscenes_6cam_maps/{f32,int8}`: the `paper` config on the
//!   same scan with six cameras' precomputed I4 / I8 maps (deterministic
//!   pseudo-random maps: only their sizes matter for time);
//!   `.../{f32,int8}_2threads`: the same on two std threads (`fourd_threads::ThreadPool`);
//! - `image_encoder_embedded_1cam/{f32,int8}`: the camera network alone on
//!   one 428 x 240 image.
//!
//! Throughput is MACs (criterion's elem/s = MAC/s), counted from the
//! config and the clip's voxel counts: linear layers `rows x c_in x c_out`,
//! conv2d `out_h x out_w x c_out x k^2 x c_in` (padded taps), sparse convs
//! `pairs x c_in x c_out` with the clip's real kernel-map pairs (subm k3:
//! the map's pairs; k2 down / transposed: one pair per fine voxel), mask
//! logits `N x T x D`, attention `2 x queries x keys x D`. The MAC count and
//! the arena bytes are printed before each group.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::collections::HashMap;
use std::hint::black_box;

use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use fourd_core::config::Config;
use fourd_core::engine::{CameraData, CameraInput, Clip, Engine, NetBackend};
use fourd_core::exec::SingleThread;
use fourd_core::graph::backend::{F32Backend, I8Backend, Observer, TensorView};
use fourd_core::graph::image::{image_encoder, image_encoder_macs, ImageInput, ImageOutputs};
use fourd_core::graph::Ctx;
use fourd_core::model::{Model, Precision};
use fourd_quant::TensorMap;
use fourd_testkit::clips::nuscenes_sample;
use fourd_testkit::engine::{self as tk, Models};
use fourd_testkit::rng::Rng;

/// Output shape of every observed layer (first occurrence; repeated
/// layers, e.g. per camera, counted `n` times).
#[derive(Default)]
struct Shapes(HashMap<String, (Vec<usize>, usize)>);

impl Observer for Shapes {
    fn observe(&mut self, name: &str, t: TensorView<'_>) {
        let e = self
            .0
            .entry(name.to_string())
            .or_insert((t.shape().to_vec(), 0));
        e.1 += 1;
    }
}

/// Subm k3 pairs per stride-voxel count, and voxel counts, of the clip's
/// geometry (scan t only: the benches use single-scan clips).
fn sparse_pairs(cfg: &Config, clip: &Clip<'_>) -> (HashMap<usize, usize>, [usize; 5]) {
    use fourd_core::arena::Arena;
    use fourd_core::graph::lidar::{lidar_geometry_bytes, LidarGeometry};
    let r2 = (cfg.max_range as f64).powi(2);
    let xyz: Vec<[f32; 3]> = clip
        .current
        .points
        .iter()
        .filter(|p| p.iter().all(|x| x.is_finite()))
        .map(|p| [p[0], p[1], p[2]])
        .filter(|q| q.iter().map(|&v| (v as f64).powi(2)).sum::<f64>() < r2)
        .collect();
    let mut buf = vec![0u8; lidar_geometry_bytes(cfg, xyz.len()) + 64];
    let mut arena = Arena::new(&mut buf);
    let g = LidarGeometry::build(&SingleThread, cfg, &xyz, &mut arena).unwrap();
    let nv = g.n_voxels();
    let mut pairs = HashMap::new();
    for (i, &n) in nv.iter().enumerate() {
        pairs.insert(n, g.stride(i).unwrap().subm3().total_pairs());
    }
    (pairs, nv)
}

/// MACs of one clip (see the module docs) from the observed shapes, the
/// model's weight shapes and the clip's kernel maps.
fn clip_macs(
    shapes: &Shapes,
    float: &TensorMap,
    d: usize,
    pairs: &(HashMap<usize, usize>, [usize; 5]),
) -> u64 {
    let rows = |name: &str| shapes.0.get(name).map_or(0, |(s, _)| s[0] as u64);
    let mut macs = 0u64;
    for (name, (shape, count)) in &shapes.0 {
        let n = *count as u64;
        if let Some(w) = float.get(&format!("{name}.weight")) {
            let ws = w.shape();
            if ws.len() == 3 {
                // Sparse conv [c_out, K, c_in].
                let cc = (ws[0] * ws[2]) as u64;
                let p = if ws[1] == 27 {
                    *pairs
                        .0
                        .get(&shape[0])
                        .expect("subm conv rows match a stride") as u64
                } else if name.ends_with(".deconv") {
                    shape[0] as u64
                } else {
                    // down{s}.conv: one pair per voxel of the finer stride.
                    let s: usize = name["lidar.down".len()..][..1].parse().unwrap();
                    pairs.1[s - 1] as u64
                };
                macs += n * p * cc;
            } else if ws.len() >= 2 {
                // Linear [c_out, c_in] on [rows, c]; conv2d on [h, w, c].
                let out_rows: u64 = shape[..shape.len() - 1].iter().map(|&x| x as u64).product();
                macs += n * out_rows * w.len() as u64;
            }
        } else if name.ends_with(".mask_logits") {
            macs += n * shape[0] as u64 * shape[1] as u64 * d as u64;
        } else if let Some(p) = name.strip_suffix(".attn") {
            let q = rows(&format!("{p}.q"));
            let k = rows(&format!("{p}.k"));
            macs += n * 2 * q * k * d as u64;
        }
    }
    macs
}

fn engine_case<B: NetBackend>(
    c: &mut Criterion,
    group: &str,
    label: &str,
    cfg: &Config,
    tensors: &TensorMap,
    clip: &Clip<'_>,
    macs: u64,
) {
    engine_case_threads::<B>(c, group, label, cfg, tensors, clip, macs, 1)
}

/// [`engine_case`] on a `fourd_threads::ThreadPool` of `threads` threads.
#[allow(clippy::too_many_arguments)]
fn engine_case_threads<B: NetBackend>(
    c: &mut Criterion,
    group: &str,
    label: &str,
    cfg: &Config,
    tensors: &TensorMap,
    clip: &Clip<'_>,
    macs: u64,
    threads: usize,
) {
    let precision = if B::PRECISION == Precision::Int8 {
        Precision::Int8
    } else {
        Precision::F32
    };
    let model = Model::new(*cfg, precision, tensors).unwrap();
    let bytes = Engine::<B>::arena_bytes_for(cfg, threads);
    println!("{group}/{label}: arena {bytes} bytes, {macs} MAC per clip");
    let mut buf = vec![0u8; bytes + 64];
    let mut engine = Engine::<B>::with_parts(&model, &mut buf, threads).unwrap();
    let exec = fourd_threads::ThreadPool::new(threads).unwrap();
    let mut g = c.benchmark_group(group);
    g.throughput(Throughput::Elements(macs));
    g.sample_size(10);
    g.bench_function(label, |b| {
        b.iter(|| {
            engine.reset();
            black_box(engine.step(clip, &exec).unwrap().class.len())
        })
    });
    g.finish();
}

fn shapes_of(m: &Models, clip: &Clip<'_>) -> Shapes {
    let model = Model::new(m.cfg, Precision::F32, &m.float).unwrap();
    let mut buf = vec![0u8; Engine::<F32Backend>::arena_bytes_for(&m.cfg, 1) + 64];
    let mut engine = Engine::<F32Backend>::with_parts(&model, &mut buf, 1).unwrap();
    let mut s = Shapes::default();
    engine.step_observed(clip, &SingleThread, &mut s).unwrap();
    s
}

fn embedded_one_camera(c: &mut Criterion) {
    let cfg = Config::embedded();
    let (w, h) = cfg.capacities.max_image;
    let (scan, cams) = nuscenes_sample(w as u32, h as u32);
    let front: Vec<_> = cams.into_iter().filter(|c| c.name == "CAM_FRONT").collect();
    let cam_inputs = tk::cameras(&front);
    let clip = Clip {
        current: tk::scan(&scan),
        previous: None,
        cameras: &cam_inputs,
    };
    let m = tk::models(&cfg, 1, std::slice::from_ref(&clip));
    let macs = clip_macs(
        &shapes_of(&m, &clip),
        &m.float,
        cfg.d_model,
        &sparse_pairs(&cfg, &clip),
    );
    let group = "clip_embedded_nuscenes_1cam";
    engine_case::<F32Backend>(c, group, "f32", &cfg, &m.float, &clip, macs);
    engine_case::<I8Backend>(c, group, "int8", &cfg, &m.int8, &clip, macs);
    engine_case_threads::<F32Backend>(c, group, "f32_2threads", &cfg, &m.float, &clip, macs, 2);
    engine_case_threads::<I8Backend>(c, group, "int8_2threads", &cfg, &m.int8, &clip, macs, 2);

    // The camera network alone, from the same loaded weights.
    let img_macs = image_encoder_macs(&cfg, h, w).unwrap();
    println!("image_encoder_embedded_1cam: {img_macs} MAC per camera");
    let mut g = c.benchmark_group("image_encoder_embedded_1cam");
    g.throughput(Throughput::Elements(img_macs));
    g.sample_size(10);
    macro_rules! encoder {
        ($b:ty, $tensors:expr, $prec:expr, $label:literal) => {{
            let model = Model::new(cfg, $prec, $tensors).unwrap();
            let mut buf = vec![0u8; Engine::<$b>::arena_bytes_for(&cfg, 1) + 64];
            let engine = Engine::<$b>::with_parts(&model, &mut buf, 1).unwrap();
            let net = engine.network();
            let (l4, l8) = fourd_core::engine::cameras::map_lens(&cfg);
            let mut i4 = vec![Default::default(); l4];
            let mut i8 = vec![Default::default(); l8];
            let bytes = fourd_core::graph::image::image_encoder_scratch_bytes::<
                <$b as fourd_core::graph::backend::Numerics>::Elem,
            >(&cfg, h, w);
            let mut scratch = vec![0u8; bytes + 64];
            let img = vec![Default::default(); w * h * 3];
            g.bench_function($label, |bch| {
                bch.iter(|| {
                    let mut arena = fourd_core::arena::Arena::new(&mut scratch);
                    image_encoder::<$b, _, _>(
                        &mut Ctx::new(
                            &SingleThread,
                            &mut arena,
                            &mut fourd_core::graph::backend::NoObserver,
                        ),
                        &cfg,
                        &net.image,
                        ImageInput { data: &img, h, w },
                        ImageOutputs {
                            i4: &mut i4,
                            i8: &mut i8,
                        },
                    )
                    .unwrap();
                })
            });
        }};
    }
    encoder!(F32Backend, &m.float, Precision::F32, "f32");
    encoder!(I8Backend, &m.int8, Precision::Int8, "int8");
    g.finish();
}

fn paper_six_camera_maps(c: &mut Criterion) {
    let cfg = Config::paper();
    let (w, h) = cfg.capacities.max_image;
    let (scan, cams) = nuscenes_sample(w as u32, h as u32);
    let (l4, l8) = fourd_core::engine::cameras::map_lens(&cfg);
    let mut rng = Rng::new(5);
    let maps: Vec<(Vec<f32>, Vec<f32>)> = cams
        .iter()
        .map(|_| {
            (
                (0..l4).map(|_| rng.normal() as f32).collect(),
                (0..l8).map(|_| rng.normal() as f32).collect(),
            )
        })
        .collect();
    let cam_inputs: Vec<CameraInput<'_>> = cams
        .iter()
        .zip(&maps)
        .map(|(c, (i4, i8))| CameraInput {
            intrinsic: c.intrinsic,
            lidar_to_camera: c.lidar_to_camera,
            width: c.width,
            height: c.height,
            data: CameraData::Features { i4, i8 },
        })
        .collect();
    let clip = Clip {
        current: tk::scan(&scan),
        previous: None,
        cameras: &cam_inputs,
    };
    let m = tk::models(&cfg, 2, std::slice::from_ref(&clip));
    let macs = clip_macs(
        &shapes_of(&m, &clip),
        &m.float,
        cfg.d_model,
        &sparse_pairs(&cfg, &clip),
    );
    let group = "clip_paper_nuscenes_6cam_maps";
    engine_case::<F32Backend>(c, group, "f32", &cfg, &m.float, &clip, macs);
    engine_case::<I8Backend>(c, group, "int8", &cfg, &m.int8, &clip, macs);
}

criterion_group!(benches, embedded_one_camera, paper_six_camera_maps);
criterion_main!(benches);
