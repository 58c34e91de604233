//! The whole-clip bench: one `Engine::step` of one clip, timed.
//!
//! The engine is built as `fourd eval` builds it: the int8 engine from a
//! `fourd calibrate` blob, or from a float model (a file, or the config's
//! seeded model) calibrated on the bench clip itself (min/max ranges; the
//! ranges do not change the work a step does); the f32 engine from the
//! float model. The clip is the nuScenes sample (CAM_FRONT as RGB by
//! default), the first two scans of a SemanticKITTI sequence folder (scan
//! 1 with scan 0), or frame 1 of a simulated drive (with frame 0), thinned
//! evenly to the config's points per scan.
//!
//! Every run starts a sequence (`engine.reset()` before the step, not
//! timed), so each does the same work and returns the same bits (checked:
//! `outputs_identical`); the memory bank is empty, so the TAM scores no
//! pair. Warm-up runs first, then the timed runs (`Engine::step`, no
//! observer), then the profiled runs through the observer hook
//! ([`super::profile`]).

use std::path::PathBuf;
use std::time::Instant;

use fourd_core::config::Config;
use fourd_core::engine::checksum::output_checksum;
use fourd_core::engine::{Clip, Engine, NetBackend};
use fourd_core::graph::backend::{F32Backend, I8Backend};
use fourd_core::model::{Model, Precision};
use fourd_quant::{RangeMethod, TensorMap};
use fourd_threads::ThreadPool;
use serde::Serialize;

use super::profile::{build_profile, sparse_geometry, Profile, SparseGeometry, TimingObserver};
use super::{bench_pool, gmacs_per_s, Latency};
use crate::clips::{camera_inputs, CalibData};
use crate::data::DriveRead;
use crate::eval::sources::{
    max_cameras, read_nuscenes, read_semantickitti_with, simulate_sequence,
};
use crate::eval::{seeded_config, Sequence};
use crate::options::bar;

/// Where the model comes from.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum ModelSource {
    /// The config's seeded (untrained) float model with this seed.
    Seeded(u64),
    /// A float model (safetensors); int8 by calibration on the clip.
    Float(PathBuf),
    /// A `fourd calibrate` int8 blob.
    Blob(PathBuf),
}

/// Where the clip comes from.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum ClipSource {
    /// `--data DIR`: a nuScenes sample folder, a SemanticKITTI sequence
    /// folder, or the shared data folder (its `nuscenes/`).
    Data(PathBuf),
    /// `--sim SEED`: frame 1 of a simulated drive.
    Sim(u64),
    /// Neither: the nuScenes sample of [`super::default_data_dir`].
    Default,
}

/// What a whole-clip bench runs, option names looked up.
#[derive(Clone, Debug)]
pub struct ClipOptions {
    /// `--config` (default: the model file's or blob's, else embedded).
    pub config: Option<Config>,
    /// The model.
    pub model: ModelSource,
    /// The clip.
    pub source: ClipSource,
    /// int8 or f32.
    pub precision: Precision,
    /// Threads (executor parts).
    pub threads: usize,
    /// The kernels' instruction set.
    pub isa: fourd_core::isa::Isa,
    /// Timed runs (at least 1).
    pub runs: usize,
    /// Untimed runs before them.
    pub warmup: usize,
    /// Observed runs for the profile (at least 1).
    pub profile_runs: usize,
    /// Cameras (default 1: CAM_FRONT).
    pub cameras: Option<usize>,
}

/// The result of a whole-clip bench (its JSON, without the machine).
#[derive(Clone, Debug, Serialize)]
pub struct ClipBench {
    /// Config name.
    pub config: String,
    /// `int8` or `f32`.
    pub precision: &'static str,
    /// What the model is.
    pub model: String,
    /// What the clip is.
    pub source: String,
    /// Points per scan given to the engine (scan t, scan t-1).
    pub points: [usize; 2],
    /// Points kept by the engine (both scans).
    pub points_kept: usize,
    /// Cameras of the clip.
    pub cameras: usize,
    /// Threads of the executor (and engine parts).
    pub threads: usize,
    /// Untimed runs.
    pub warmup: usize,
    /// Latency of the timed runs, milliseconds.
    pub latency_ms: Latency,
    /// MACs of one step (see [`super::profile`]).
    pub macs_per_step: u64,
    /// GMAC/s at the median latency.
    pub gmacs_per_s: f64,
    /// Exact arena bytes the engine asks for
    /// (`Engine::arena_bytes_for(config, threads)`).
    pub arena_bytes: usize,
    /// Bytes of the model's tensors.
    pub weight_bytes: usize,
    /// Every run (warm-up, timed, profiled) gave the same output bits.
    pub outputs_identical: bool,
    /// FNV-1a checksum of the outputs (`engine::checksum`).
    pub output_checksum: String,
    /// The clip's sparse geometry (voxels, subm k3 pairs per stride).
    pub geometry: SparseGeometry,
    /// The per-layer and per-op profile.
    pub profile: Profile,
    /// Seconds spent reading the data and building the models
    /// (calibration included).
    pub setup_s: f64,
    /// What was done to the data or the model.
    pub notes: Vec<String>,
}

/// The models of a run: config, the tensors the engine loads, the
/// description, notes.
struct Models {
    cfg: Config,
    /// Float model (for f32, and for int8 by calibration).
    float: Option<TensorMap>,
    /// A blob's int8 model.
    int8: Option<TensorMap>,
    what: String,
    notes: Vec<String>,
}

/// `Ok` when the blob's or file's config `found` is the preset `asked`.
fn check_config(asked: Option<&Config>, found: &Config, flag: &str) -> Result<(), String> {
    let Some(want) = asked else {
        return Ok(());
    };
    let want = want.with_classes(found.classes);
    match want.first_difference(found) {
        None => Ok(()),
        Some(field) => Err(format!(
            "--config {}: the {flag} file is for config {} ({field} differs); drop --config to \
             use the model's",
            want.name, found.name
        )),
    }
}

fn read_models(o: &ClipOptions) -> Result<Models, String> {
    match &o.model {
        ModelSource::Blob(path) => {
            if o.precision != Precision::Int8 {
                return Err(format!(
                    "--blob {} with --precision f32: a blob holds the int8 model only; give the \
                     float model with --model FLOAT.safetensors",
                    path.display()
                ));
            }
            let bytes = std::fs::read(path)
                .map_err(|e| format!("--blob {}: cannot read it: {e}", path.display()))?;
            let (cfg, precision, int8) = fourd_quant::read_blob(&bytes).map_err(|e| {
                format!(
                    "--blob {}: not a fourd model blob ({e}); give a `fourd calibrate` output",
                    path.display()
                )
            })?;
            if precision != Precision::Int8 {
                return Err(format!(
                    "--blob {}: a {precision:?} blob; give the int8 blob `fourd calibrate` writes",
                    path.display()
                ));
            }
            check_config(o.config.as_ref(), &cfg, "--blob")?;
            Ok(Models {
                cfg,
                float: None,
                int8: Some(int8),
                what: format!("--blob {} (int8)", path.display()),
                notes: Vec::new(),
            })
        }
        ModelSource::Float(path) => {
            if !path.is_file() {
                return Err(format!("--model {}: no such file", path.display()));
            }
            let (cfg, float) = crate::models::read_float_model(path)?;
            check_config(o.config.as_ref(), &cfg, "--model")?;
            Ok(Models {
                cfg,
                float: Some(float),
                int8: None,
                what: format!("--model {} (float)", path.display()),
                notes: Vec::new(),
            })
        }
        ModelSource::Seeded(seed) => {
            let base = o.config.unwrap_or_else(Config::embedded);
            let (cfg, note) = seeded_config(&base);
            let float = fourd_quant::seeded_engine_model(&cfg, *seed).map_err(|e| e.to_string())?;
            Ok(Models {
                cfg,
                float: Some(float),
                int8: None,
                what: format!(
                    "seeded float model (config {}, seed {seed}, not trained)",
                    cfg.name
                ),
                notes: vec![note],
            })
        }
    }
}

/// The clip's source, resolved (and checked) before any model is built.
enum Folder {
    Sim(u64),
    NuScenes(PathBuf),
    Kitti(PathBuf),
}

/// The folder `--data DIR` names (or the default one).
fn resolve_source(source: &ClipSource) -> Result<Folder, String> {
    let dir = match source {
        ClipSource::Sim(seed) => return Ok(Folder::Sim(*seed)),
        ClipSource::Data(dir) => dir,
        ClipSource::Default => {
            let dir = super::default_data_dir().join("nuscenes");
            if !dir.join("calib.json").is_file() {
                return Err(format!(
                    "no --data or --sim given, and the default nuScenes sample {} is not there: \
                     set FOURD_DATA to the shared data folder, or give --data DIR or --sim SEED",
                    dir.display()
                ));
            }
            return Ok(Folder::NuScenes(dir));
        }
    };
    if !dir.exists() {
        return Err(format!("--data {}: no such file or folder", dir.display()));
    }
    if dir.join("calib.json").is_file() {
        return Ok(Folder::NuScenes(dir.clone()));
    }
    if dir.join("velodyne").is_dir() {
        return Ok(Folder::Kitti(dir.clone()));
    }
    if dir.join("nuscenes").join("calib.json").is_file() {
        return Ok(Folder::NuScenes(dir.join("nuscenes")));
    }
    Err(format!(
        "--data {}: neither a nuScenes sample folder (calib.json, samples/), a SemanticKITTI \
         sequence folder (velodyne/) nor the shared data folder (nuscenes/)",
        dir.display()
    ))
}

/// The sequence the clip comes from (thinned to the config).
fn read_clip_sequence(
    folder: &Folder,
    cameras: Option<usize>,
    cfg: &Config,
) -> Result<Sequence, String> {
    let cams = cameras.unwrap_or(1);
    max_cameras(cfg, Some(cams))?;
    let (w, h) = cfg.capacities.max_image;
    let image = (w as u32, h as u32);
    let mut seq = match folder {
        Folder::Sim(seed) => {
            simulate_sequence(*seed, 2, cams, image).map_err(|e| format!("--sim {seed}: {e}"))?
        }
        Folder::NuScenes(dir) => read_nuscenes(dir, image, cams)?,
        Folder::Kitti(dir) => {
            // The first two scans: the clip is scan 1 with scan 0.
            let what = DriveRead {
                frames: Some(2),
                image: Some(image),
                max_cameras: cams,
            };
            read_semantickitti_with(dir, what)?
        }
    };
    seq.thin_to(cfg.capacities.max_points);
    Ok(seq)
}

/// Timed and profiled runs of the engine `B` on `clip`.
struct Runs {
    latency: Latency,
    steps: Vec<Vec<super::profile::Event>>,
    identical: bool,
    checksum: u32,
    points: [usize; 2],
    kept: usize,
}

fn run_engine<B: NetBackend>(
    cfg: &Config,
    tensors: &TensorMap,
    clip: &Clip<'_>,
    exec: &ThreadPool,
    o: &ClipOptions,
    show: bool,
) -> Result<Runs, String> {
    let what = if B::PRECISION == Precision::Int8 {
        "int8"
    } else {
        "f32"
    };
    let fail = |e: fourd_core::Error| format!("the {what} engine ({} config): {e}", cfg.name);
    let model = Model::new(*cfg, B::PRECISION, tensors).map_err(fail)?;
    let mut buf =
        fourd_quant::engine_models::arena_buffer(Engine::<B>::arena_bytes_for(cfg, o.threads));
    let mut engine = Engine::<B>::with_parts(&model, &mut buf, o.threads).map_err(fail)?;
    let total = o.warmup + o.runs + o.profile_runs;
    let pb = bar(total, &format!("{what} {} step", cfg.name), show);
    let mut sums = Vec::with_capacity(total);
    let mut counts = None;
    for _ in 0..o.warmup {
        engine.reset();
        let out = engine.step(clip, exec).map_err(fail)?;
        sums.push(output_checksum(&out));
        pb.inc(1);
    }
    let mut ms = Vec::with_capacity(o.runs);
    for _ in 0..o.runs {
        engine.reset();
        let t0 = Instant::now();
        let out = engine.step(clip, exec).map_err(fail)?;
        ms.push(t0.elapsed().as_secs_f64() * 1e3);
        sums.push(output_checksum(&out));
        counts = Some(out.points);
        pb.inc(1);
    }
    let mut steps = Vec::with_capacity(o.profile_runs);
    for _ in 0..o.profile_runs {
        engine.reset();
        let mut obs = TimingObserver::start();
        let out = engine.step_observed(clip, exec, &mut obs).map_err(fail)?;
        sums.push(output_checksum(&out));
        steps.push(obs.finish());
        pb.inc(1);
    }
    pb.finish_and_clear();
    let checksum = sums.first().copied().unwrap_or(0);
    let counts = counts.ok_or("no timed runs")?;
    Ok(Runs {
        latency: Latency::of(ms)?,
        steps,
        identical: sums.iter().all(|&s| s == checksum),
        checksum,
        points: counts.input,
        kept: counts.kept[0] + counts.kept[1],
    })
}

/// Runs the whole-clip bench of `o` (progress bars when `show`).
pub fn bench_clip(o: &ClipOptions, show: bool) -> Result<ClipBench, String> {
    if o.runs == 0 {
        return Err("--runs 0: time at least 1 run".into());
    }
    if o.profile_runs == 0 {
        return Err("--profile-runs 0: profile at least 1 run".into());
    }
    let exec = bench_pool(o.threads, o.isa)?;
    let t_setup = Instant::now();
    let folder = resolve_source(&o.source)?;
    let m = read_models(o)?;
    let cfg = m.cfg;
    let mut notes = m.notes;
    let seq = read_clip_sequence(&folder, o.cameras, &cfg)?;
    seq.validate()?;
    notes.extend(seq.notes.iter().cloned());
    let data = CalibData {
        scans: seq.scans.clone(),
        cameras: seq.cameras.clone(),
    };
    let cams: Vec<Vec<_>> = data.cameras.iter().map(|c| camera_inputs(c)).collect();
    let clips = data.clips(&cams);
    let clip = clips
        .last()
        .ok_or_else(|| format!("{}: no frames", seq.source))?;
    let n_cams = clip.cameras.len();
    let source = format!(
        "{}; bench clip: {}{}",
        seq.source,
        if clip.previous.is_some() {
            "the second scan with the first"
        } else {
            "one scan"
        },
        match n_cams {
            0 => ", no camera".to_string(),
            1 => ", 1 camera as RGB".to_string(),
            n => format!(", {n} cameras as RGB"),
        }
    );
    notes.push(
        "every run starts a sequence (engine.reset() before the step, untimed): the memory bank \
         is empty, so the TAM scores no pair"
            .into(),
    );
    let (tensors, what) = match (o.precision, m.int8, m.float) {
        (Precision::Int8, Some(q), _) => (q, m.what),
        (Precision::Int8, None, Some(f)) => {
            let pb = bar(0, "calibrating int8 on the bench clip", show);
            let one = std::slice::from_ref(clip);
            let (ranges, _) =
                fourd_quant::calibrate_engine_with(&cfg, &f, one, &exec, RangeMethod::MinMax)
                    .map_err(|e| format!("calibrating on the bench clip: {e}"))?;
            let (q, _) =
                fourd_quant::quantise_engine_model(&cfg, &f, &ranges).map_err(|e| e.to_string())?;
            pb.finish_and_clear();
            let what = format!("{}, int8 calibrated on the bench clip (min/max)", m.what);
            (q, what)
        }
        (Precision::F32, _, Some(f)) => (f, m.what),
        _ => return Err("no model for the precision asked".into()),
    };
    let geometry = sparse_geometry(&cfg, clip, &exec)?;
    let setup_s = t_setup.elapsed().as_secs_f64();
    let (runs, arena_bytes) = match o.precision {
        Precision::Int8 => (
            run_engine::<I8Backend>(&cfg, &tensors, clip, &exec, o, show)?,
            Engine::<I8Backend>::arena_bytes_for(&cfg, o.threads),
        ),
        Precision::F32 => (
            run_engine::<F32Backend>(&cfg, &tensors, clip, &exec, o, show)?,
            Engine::<F32Backend>::arena_bytes_for(&cfg, o.threads),
        ),
    };
    let profile = build_profile(&runs.steps, &tensors, cfg.d_model, &geometry)?;
    let macs = profile.macs;
    Ok(ClipBench {
        config: cfg.name.to_string(),
        precision: precision_name(o.precision),
        model: what,
        source,
        points: runs.points,
        points_kept: runs.kept,
        cameras: n_cams,
        threads: o.threads,
        warmup: o.warmup,
        gmacs_per_s: gmacs_per_s(macs, runs.latency.p50),
        latency_ms: runs.latency,
        macs_per_step: macs,
        arena_bytes,
        weight_bytes: tensors.total_bytes(),
        outputs_identical: runs.identical,
        output_checksum: format!("{:08x}", runs.checksum),
        geometry,
        profile,
        setup_s,
        notes,
    })
}

/// `int8` / `f32`.
pub const fn precision_name(p: Precision) -> &'static str {
    match p {
        Precision::Int8 => "int8",
        Precision::F32 => "f32",
    }
}

/// `--precision int8|f32`.
pub fn precision_by_name(name: &str) -> Result<Precision, String> {
    match name {
        "int8" => Ok(Precision::Int8),
        "f32" => Ok(Precision::F32),
        _ => Err(format!("--precision {name:?}: use int8 or f32")),
    }
}
