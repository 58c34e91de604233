//! Golden results: `fourd golden --check` / `--update`.
//!
//! The f32 reference is PyTorch's (`train/fourd_torch`), not fourd's own:
//! fourd's f32 path is checked against what the PyTorch model computes on
//! the same inputs, and the int8 path against both.
//!
//! # Cases
//! [`CASES`], the one case table (`train/fourd_torch/golden.py`'s `CASES`
//! must describe the same inputs; the check compares the `source`, config,
//! classes, model, seed and score threshold recorded in `torch.json` with
//! it). A case's float weights ([`CaseWeights`]) are the seeded, untrained
//! model of its config (seed [`MODEL_SEED`], score threshold
//! [`crate::eval::SEEDED_SCORE_THRESHOLD`]), or a trained model committed to
//! the repository (run at its config's own score threshold; the file's
//! config must be the case's); either way its int8 model is calibrated on
//! the same frames (MSE ranges):
//! - `sim`: `embedded`, the simulated drive of seed 7, 2 frames, 1 camera
//!   at the config's image size, scans thinned to 12288 points (nuScenes
//!   classes);
//! - `kitti`: `embedded` with SemanticKITTI classes, frames 0-2 of
//!   `<data>/semantickitti/sequences/00`, thinned evenly to 32768 points
//!   per scan;
//! - `tiny_sim`: `tiny`, the seed-7 drive, 2 frames, 1 camera, thinned to
//!   4096 points (nuScenes classes);
//! - `trained_sim`: the shipped trained model `models/small.safetensors`
//!   (`small`, nuScenes classes, score threshold 0.3), the simulated drive
//!   of held-out seed 1001, 3 frames, 1 camera at the config's image size,
//!   scans thinned to 16384 points (the config's max_points; the scans have
//!   fewer). The only case with real metrics vs ground truth, so the only
//!   one whose labels, metrics and int8 drop carry signal; its TQ and PAT
//!   drops are not bounded ([`GoldenCase::int8_drop_exempt`]: with 12
//!   tracks over 3 frames one differently associated track moves TQ by
//!   more than the budget).
//!
//! # Files of `golden/<case>/`
//! - `torch.json` (written by `python -m fourd_torch.golden --update`):
//!   what was run (`model`: `seeded` or the model file's repository-relative
//!   path; `seed`: [`MODEL_SEED`], recorded and unused for a model file) and
//!   PyTorch's per-layer f32 summaries over the frames
//!   (`elements`, `mean`, `rms`, `min`, `max`; a name recorded several times
//!   per step is one summary), in first-seen order ([`TorchSummary`]);
//! - `torch.safetensors` (the same writer): per frame `i`,
//!   `frame{i}.class` I16 (model class, -1 void) and `frame{i}.track_id`
//!   I32 per input point of the frame's current scan
//!   ([`read_torch_outputs`]);
//! - `golden.json` (written by `fourd golden --update`): what fourd's int8
//!   path gives (metrics vs ground truth, agreement with f32, the FNV-1a 64
//!   checksum of the int8 labels), `metrics_torch` (the devkit metrics of
//!   PyTorch's predictions vs ground truth: fourd's metrics code, a
//!   transcription of the devkit, on `torch.safetensors`) and the
//!   tolerances.
//!
//! # The check
//! `--check` runs both paths and fails, naming every drift, when:
//! - `torch.json` describes other inputs than the case table;
//! - fourd's f32 layer list (names, order) differs from `torch.json`'s, or
//!   a layer's element count does;
//! - a layer's f32 mean or RMS differs from PyTorch's by more than
//!   [`PARITY_REL`] of PyTorch's RMS;
//! - more than [`LABEL_TOLERANCE`] of the f32 classes, or of the track ids,
//!   differ from `torch.safetensors` (per case, over all frames);
//! - an f32 metric vs ground truth differs from `metrics_torch` by more
//!   than [`METRIC_TOLERANCE`];
//! - `metrics_torch` is not what `torch.safetensors` gives (stale or
//!   edited `golden.json`);
//! - the int8 path loses more than [`MAX_INT8_DROP`] of any metric vs
//!   ground truth relative to f32 (but the case's
//!   [`GoldenCase::int8_drop_exempt`] keys, whose drops are printed), or
//!   its agreement with f32 (PQ, mIoU, LSTQ) falls more than
//!   [`MAX_AGREEMENT_FALL`] below `golden.json`'s;
//! - an int8 metric differs from `golden.json`'s: at all (beyond
//!   [`RECOMPUTE_TOLERANCE`]) when the int8 labels are identical (same
//!   checksum: the same labels give the same metrics), else by more than
//!   [`MAX_INT8_DROP`];
//! - with `exact_int8` (the cross-target check), the int8 checksum differs.

use std::collections::{HashMap, HashSet};
use std::path::{Path, PathBuf};

use fourd_core::config::{ClassSet, Config};
use fourd_core::engine::{Clip, Engine, NetBackend};
use fourd_core::graph::backend::{F32Backend, I8Backend, Observer, TensorView};
use fourd_core::kernels::panoptic::PANOPTIC_VOID;
use fourd_core::model::Model;
use fourd_quant::{RangeMethod, TensorMap};
use safetensors::tensor::{Dtype, SafeTensors};
use serde_json::{json, Value};

use crate::clips::{camera_inputs, CalibData};
use crate::eval::pipeline::{evaluate_sequence, to_labels};
use crate::eval::sources::{read_semantickitti, simulate_sequence};
use crate::eval::{calibrated_int8, seeded_config, Sequence};
use crate::metrics::MetricsReport;
use crate::options::class_set_name;
use fourd_threads::ThreadPool;

/// The parity bound: largest difference of a layer's f32 mean or RMS from
/// PyTorch's, relative to PyTorch's RMS. Derived in
/// `train/fourd_torch/network_parity.py`'s docstring: both sides compute
/// the same function in f32 and differ only in summation order and
/// libm-level rounding, which keeps every layer's relative RMS error
/// `||fourd - torch|| / ||torch||` <= 1e-4; that bounds both the mean and
/// the RMS difference by 1e-4 of the RMS (|mean(e)| <= rms(e), and
/// |rms(a) - rms(b)| <= rms(a - b)).
pub const PARITY_REL: f64 = 1e-4;
/// Largest fraction of f32 classes (and, separately, track ids) that may
/// differ from PyTorch's: points whose two best query scores are within
/// f32 rounding of each other may go either way
/// (`network_parity.py`, "Outputs").
pub const LABEL_TOLERANCE: f64 = 1e-3;
/// Largest difference of an f32 metric vs ground truth from PyTorch's
/// (`metrics_torch`). Not ~0 because up to [`LABEL_TOLERANCE`] of the labels
/// may differ, and a 0.1 % label change can move a segment-level metric by
/// about 0.01: 0.1 % of a case's points is one small segment, and one
/// segment crossing the IoU 0.5 match threshold moves its class's RQ / PQ
/// by ~1 / (TP + FP/2 + FN/2), i.e. by tenths for the few segments per
/// class here, and the class mean by that over the ~16-19 classes.
pub const METRIC_TOLERANCE: f64 = 0.01;
/// Largest int8-minus-f32 loss of any metric vs ground truth (fractions).
pub const MAX_INT8_DROP: f64 = 0.05;
/// Largest fall of the int8-vs-f32 agreement below the golden value.
pub const MAX_AGREEMENT_FALL: f64 = 0.05;
/// Largest difference between a metric stored in `golden.json` and the
/// same metric recomputed from the same labels (the JSON round trip of an
/// f64 is exact; this only absorbs printing).
pub const RECOMPUTE_TOLERANCE: f64 = 1e-9;
/// The metric keys compared (the report's).
pub const KEYS: [&str; 12] = crate::metrics::METRIC_KEYS;
/// Seed of every case's seeded model.
pub const MODEL_SEED: u64 = 0;
/// The command that writes `torch.json` / `torch.safetensors`.
pub const TORCH_UPDATE: &str = "python -m fourd_torch.golden --update";
/// `torch.json`'s `model` for a [`CaseWeights::Seeded`] case.
pub const SEEDED_MODEL: &str = "seeded";

/// Where a case's float weights come from.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum CaseWeights {
    /// The seeded, untrained model of the case's config (seed
    /// [`MODEL_SEED`]), run at [`crate::eval::SEEDED_SCORE_THRESHOLD`].
    Seeded,
    /// A float model committed to the repository (this path, relative to
    /// the repository root; its metadata must name the case's config), run
    /// at the config's own score threshold.
    Shipped(&'static str),
}

impl CaseWeights {
    /// What `torch.json`'s `model` says: [`SEEDED_MODEL`] or the
    /// repository-relative path.
    pub fn model_name(&self) -> &'static str {
        match self {
            CaseWeights::Seeded => SEEDED_MODEL,
            CaseWeights::Shipped(p) => p,
        }
    }
}

/// Where a case's scans come from.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum CaseSource {
    /// A simulated drive at the config's image size.
    Sim {
        /// Simulator seed.
        seed: u64,
        /// Frames.
        frames: usize,
        /// Cameras.
        cameras: usize,
    },
    /// The first frames of a SemanticKITTI sequence of the data folder
    /// (`<data>/semantickitti/sequences/<sequence>`).
    SemanticKitti {
        /// The sequence folder's name.
        sequence: &'static str,
        /// Frames.
        frames: usize,
    },
}

/// One golden case.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GoldenCase {
    /// The case (its folder under `golden/`).
    pub name: &'static str,
    /// The config preset with the case's class set (for a seeded model the
    /// score threshold is set to [`crate::eval::SEEDED_SCORE_THRESHOLD`] when run:
    /// [`GoldenCase::engine_config`]).
    pub config: Config,
    /// The float weights.
    pub weights: CaseWeights,
    /// The scans.
    pub source: CaseSource,
    /// Every scan is thinned evenly to at most this many points.
    pub max_points: usize,
    /// Metric keys whose int8-minus-f32 loss is not bounded by
    /// [`MAX_INT8_DROP`] for this case (still reported, and still compared
    /// with `golden.json`'s int8 metrics); empty for most cases.
    pub int8_drop_exempt: &'static [&'static str],
}

/// The golden cases: the one case table.
pub static CASES: [GoldenCase; 4] = [
    GoldenCase {
        name: "sim",
        config: Config::embedded().with_classes(ClassSet::NuScenes),
        weights: CaseWeights::Seeded,
        source: CaseSource::Sim {
            seed: 7,
            frames: 2,
            cameras: 1,
        },
        max_points: 12288,
        int8_drop_exempt: &[],
    },
    GoldenCase {
        name: "kitti",
        config: Config::embedded().with_classes(ClassSet::SemanticKitti),
        weights: CaseWeights::Seeded,
        source: CaseSource::SemanticKitti {
            sequence: "00",
            frames: 3,
        },
        max_points: 32768,
        int8_drop_exempt: &[],
    },
    GoldenCase {
        name: "tiny_sim",
        config: Config::tiny().with_classes(ClassSet::NuScenes),
        weights: CaseWeights::Seeded,
        source: CaseSource::Sim {
            seed: 7,
            frames: 2,
            cameras: 1,
        },
        max_points: 4096,
        int8_drop_exempt: &[],
    },
    GoldenCase {
        name: "trained_sim",
        config: Config::small().with_classes(ClassSet::NuScenes),
        weights: CaseWeights::Shipped(crate::models::SHIPPED_MODEL),
        source: CaseSource::Sim {
            seed: 1001,
            frames: 3,
            cameras: 1,
        },
        max_points: 16384,
        // 12 ground-truth tracks over 3 frames: one track associated
        // differently moves TQ by about 1/12, more than the budget, and PAT
        // follows TQ (measured: TQ 0.333 -> 0.240, PAT 0.329 -> 0.268). The
        // int8 cost of tracking is measured on 20-frame held-out drives
        // (models/README.md), not here.
        int8_drop_exempt: &["TQ", "PAT"],
    },
];

/// The names of [`CASES`].
pub fn case_names() -> Vec<&'static str> {
    CASES.iter().map(|c| c.name).collect()
}

/// The case called `name`.
pub fn case_by_name(name: &str) -> Result<&'static GoldenCase, String> {
    CASES.iter().find(|c| c.name == name).ok_or_else(|| {
        format!(
            "unknown golden case {name:?}: use one of {:?}",
            case_names()
        )
    })
}

impl GoldenCase {
    /// The config the engines run: the seeded score threshold for a seeded
    /// model, the config's own for a shipped one.
    pub fn engine_config(&self) -> Config {
        match self.weights {
            CaseWeights::Seeded => seeded_config(&self.config).0,
            CaseWeights::Shipped(_) => self.config,
        }
    }

    /// The case's float model and what it is (for the run's `source`): the
    /// seeded model, or the shipped file, whose config must be the case's.
    pub fn float_model(&self) -> Result<(TensorMap, String), String> {
        match self.weights {
            CaseWeights::Seeded => {
                let float = fourd_quant::seeded_engine_model(&self.engine_config(), MODEL_SEED)
                    .map_err(|e| e.to_string())?;
                Ok((
                    float,
                    format!("seeded float model (seed {MODEL_SEED}, not trained)"),
                ))
            }
            CaseWeights::Shipped(rel) => {
                let path = crate::models::repo_file(rel);
                let (cfg, float) = crate::models::read_float_model(&path)?;
                let differs = if cfg.name != self.config.name {
                    Some("the config preset")
                } else {
                    self.config.first_difference(&cfg)
                };
                if let Some(what) = differs {
                    return Err(format!(
                        "golden case {}: {} is a {} model, the case's config is {} ({what} \
                         differs)",
                        self.name,
                        path.display(),
                        cfg.name,
                        self.config.name
                    ));
                }
                Ok((float, format!("float model {rel}")))
            }
        }
    }

    /// The case's inputs as `fourd trace` arguments, `{data}` standing for
    /// the data folder: what `torch.json`'s `source` must be.
    pub fn trace_args(&self) -> Vec<String> {
        let mut a: Vec<String> = match self.source {
            CaseSource::Sim {
                seed,
                frames,
                cameras,
            } => vec![
                "--sim".into(),
                seed.to_string(),
                "--frames".into(),
                frames.to_string(),
                "--cameras".into(),
                cameras.to_string(),
            ],
            CaseSource::SemanticKitti { sequence, frames } => vec![
                "--semantickitti".into(),
                format!("{{data}}/semantickitti/sequences/{sequence}"),
                "--frames".into(),
                frames.to_string(),
            ],
        };
        a.extend(["--max-points".into(), self.max_points.to_string()]);
        a
    }

    /// The case's frames (`data`: the shared data folder), thinned.
    pub fn sequence(&self, data: &Path) -> Result<Sequence, String> {
        let mut seq = match self.source {
            CaseSource::Sim {
                seed,
                frames,
                cameras,
            } => {
                let (w, h) = self.config.capacities.max_image;
                simulate_sequence(seed, frames, cameras, (w as u32, h as u32))
                    .map_err(|e| format!("golden case {}: sim seed {seed}: {e}", self.name))?
            }
            CaseSource::SemanticKitti { sequence, frames } => {
                let dir = data.join("semantickitti/sequences").join(sequence);
                let seq = read_semantickitti(&dir, Some(frames))?;
                if seq.scans.len() < frames {
                    return Err(format!(
                        "golden case {}: {} has {} frames, the case needs {frames}",
                        self.name,
                        dir.display(),
                        seq.scans.len()
                    ));
                }
                seq
            }
        };
        if seq.set != self.config.classes {
            return Err(format!(
                "golden case {}: the data's labels are {} classes, the case's config has {}",
                self.name,
                class_set_name(seq.set),
                class_set_name(self.config.classes)
            ));
        }
        seq.thin_to(self.max_points);
        Ok(seq)
    }
}

/// One layer's f32 summary over a case's frames.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct LayerSummary {
    /// The layer.
    pub name: String,
    /// Elements observed.
    pub elements: u64,
    /// Mean.
    pub mean: f64,
    /// Root mean square.
    pub rms: f64,
    /// Minimum (`+inf` without elements; NaN when not recorded).
    pub min: f64,
    /// Maximum (`-inf` without elements; NaN when not recorded).
    pub max: f64,
}

/// One frame's outputs for its current scan: per input point the model
/// class ([`PANOPTIC_VOID`] = void) and the track id.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct FrameOut {
    /// Model class per point.
    pub class: Vec<u16>,
    /// Track id per point (0 for stuff and void).
    pub track_id: Vec<u32>,
}

/// Everything a case run produces.
#[derive(Clone, Debug)]
pub struct CaseResult {
    /// The case.
    pub spec: &'static GoldenCase,
    /// What was run.
    pub source: String,
    /// Ground truth per frame (the case's class encoding), if any.
    pub gt: Option<Vec<Vec<u32>>>,
    /// f32 outputs per frame.
    pub float_out: Vec<FrameOut>,
    /// f32 predictions per frame (packed labels).
    pub float_labels: Vec<Vec<u32>>,
    /// int8 predictions per frame (packed labels).
    pub int8_labels: Vec<Vec<u32>>,
    /// f32 layer summaries, first-seen order.
    pub layers: Vec<LayerSummary>,
    /// f32 vs ground truth.
    pub float_metrics: Option<MetricsReport>,
    /// int8 vs ground truth.
    pub int8_metrics: Option<MetricsReport>,
    /// int8 vs f32.
    pub agreement: MetricsReport,
    /// FNV-1a 64 of the int8 labels (little-endian bytes, frame order).
    pub int8_checksum: u64,
}

type Acc = (u64, f64, f64, f64, f64);

/// Per-layer f32 summaries: a name observed several times (per camera, per
/// TAM pair, per step) is accumulated into one, in first-seen order.
#[derive(Default)]
struct Summaries {
    order: Vec<String>,
    acc: HashMap<String, Acc>,
}

impl Observer for Summaries {
    fn observe(&mut self, name: &str, t: TensorView<'_>) {
        let e = self.acc.entry(name.to_string()).or_insert_with(|| {
            self.order.push(name.to_string());
            (0, 0.0, 0.0, f64::INFINITY, f64::NEG_INFINITY)
        });
        for i in 0..t.len() {
            let v = t.real(i).unwrap_or(f32::NAN) as f64;
            e.0 += 1;
            e.1 += v;
            e.2 += v * v;
            e.3 = e.3.min(v);
            e.4 = e.4.max(v);
        }
    }
}

impl Summaries {
    fn into_layers(self) -> Vec<LayerSummary> {
        self.order
            .iter()
            .filter_map(|n| {
                let &(k, s, s2, lo, hi) = self.acc.get(n)?;
                let kf = k.max(1) as f64;
                Some(LayerSummary {
                    name: n.clone(),
                    elements: k,
                    mean: s / kf,
                    rms: (s2 / kf).sqrt(),
                    min: lo,
                    max: hi,
                })
            })
            .collect()
    }
}

fn run_engine<B: NetBackend, O: Observer>(
    cfg: &Config,
    map: &TensorMap,
    clips: &[Clip<'_>],
    threads: usize,
    obs: &mut O,
) -> Result<Vec<FrameOut>, String> {
    let model = Model::new(*cfg, B::PRECISION, map).map_err(|e| e.to_string())?;
    let mut buf = fourd_quant::engine_models::arena_buffer(Engine::<B>::arena_bytes(cfg));
    let mut engine = Engine::<B>::new(&model, &mut buf).map_err(|e| e.to_string())?;
    let exec = ThreadPool::new(threads.clamp(1, fourd_core::engine::DEFAULT_PARTS))
        .map_err(|e| e.to_string())?;
    clips
        .iter()
        .map(|c| {
            let o = engine
                .step_observed(c, &exec, obs)
                .map_err(|e| e.to_string())?;
            let n = c.current.points.len();
            let (Some(class), Some(track)) = (o.class.get(..n), o.track_id.get(..n)) else {
                return Err(format!("the engine returned fewer than {n} outputs"));
            };
            Ok(FrameOut {
                class: class.to_vec(),
                track_id: track.to_vec(),
            })
        })
        .collect()
}

fn fnv1a64(labels: &[Vec<u32>]) -> u64 {
    let bytes: Vec<u8> = labels
        .iter()
        .flatten()
        .flat_map(|l| l.to_le_bytes())
        .collect();
    fourd_core::model::blob::fnv1a64(&bytes)
}

/// Runs golden case `case` (data from `data`, the shared data folder).
pub fn run_case(case: &str, data: &Path, threads: usize) -> Result<CaseResult, String> {
    run_golden_case(case_by_name(case)?, data, threads)
}

/// Runs golden case `spec`: both paths over its frames.
pub fn run_golden_case(
    spec: &'static GoldenCase,
    data: &Path,
    threads: usize,
) -> Result<CaseResult, String> {
    let cfg = spec.engine_config();
    let seq = spec.sequence(data)?;
    let (float, what) = spec.float_model()?;
    let (int8, how) = calibrated_int8(&cfg, &float, &seq, RangeMethod::Mse, threads, false)?;
    let model = format!("{what}, int8 calibrated on the same {how}");
    let calib = CalibData {
        scans: seq.scans.clone(),
        cameras: seq.cameras.clone(),
    };
    let cams: Vec<Vec<_>> = calib.cameras.iter().map(|c| camera_inputs(c)).collect();
    let clips = calib.clips(&cams);
    let mut sums = Summaries::default();
    let fo = run_engine::<F32Backend, _>(&cfg, &float, &clips, threads, &mut sums)?;
    let qo = run_engine::<I8Backend, _>(
        &cfg,
        &int8,
        &clips,
        threads,
        &mut fourd_core::graph::backend::NoObserver,
    )?;
    case_result(
        spec,
        format!("{}; {model}", seq.source),
        seq.gt,
        fo,
        &qo,
        sums.into_layers(),
    )
}

/// Labels, metrics, agreement and checksum of both paths' outputs (what
/// [`run_golden_case`] returns; public so the check can be tried on
/// hand-made outputs).
pub fn case_result(
    spec: &'static GoldenCase,
    source: String,
    gt: Option<Vec<Vec<u32>>>,
    float_out: Vec<FrameOut>,
    int8_out: &[FrameOut],
    layers: Vec<LayerSummary>,
) -> Result<CaseResult, String> {
    let set = spec.config.classes;
    let lab = |o: &[FrameOut], what: &str| -> Result<Vec<Vec<u32>>, String> {
        o.iter()
            .enumerate()
            .map(|(k, f)| {
                to_labels(set, &f.class, &f.track_id).map_err(|e| format!("{what} frame {k}: {e}"))
            })
            .collect()
    };
    let (fl, ql) = (lab(&float_out, "f32")?, lab(int8_out, "int8")?);
    let (float_metrics, int8_metrics) = match &gt {
        Some(g) => (
            Some(evaluate_sequence(set, g, &fl, "ground truth", "f32")?),
            Some(evaluate_sequence(set, g, &ql, "ground truth", "int8")?),
        ),
        None => (None, None),
    };
    let agreement = evaluate_sequence(set, &fl, &ql, "f32", "int8")?;
    Ok(CaseResult {
        spec,
        source,
        gt,
        int8_checksum: fnv1a64(&ql),
        float_out,
        float_labels: fl,
        int8_labels: ql,
        layers,
        float_metrics,
        int8_metrics,
        agreement,
    })
}

// ---------------------------------------------------------------- torch files

/// `torch.json`: what PyTorch ran and its per-layer f32 summaries.
#[derive(Clone, Debug, PartialEq)]
pub struct TorchSummary {
    /// The case.
    pub case: String,
    /// Config preset name (`embedded`, `tiny`).
    pub config: String,
    /// Class set name (`nuscenes`, `semantickitti`).
    pub classes: String,
    /// The float model: [`SEEDED_MODEL`] or a repository-relative path
    /// ([`CaseWeights::model_name`]).
    pub model: String,
    /// Seed of the seeded model ([`MODEL_SEED`]; recorded, and unused, for
    /// a shipped model too).
    pub seed: u64,
    /// Panoptic score threshold.
    pub score_threshold: f64,
    /// The inputs, as `fourd trace` arguments (`{data}` for the data folder).
    pub source: Vec<String>,
    /// Frames (steps) run.
    pub frames: usize,
    /// Who wrote it.
    pub producer: String,
    /// Per-layer summaries, first-seen order.
    pub layers: Vec<LayerSummary>,
}

/// Replaces the bare `NaN`, `Infinity` and `-Infinity` Python's `json`
/// writes (for the min / max of a layer without elements) by `null`,
/// leaving strings alone.
fn python_json_to_json(text: &str) -> String {
    let mut out = String::with_capacity(text.len());
    let (mut in_str, mut esc) = (false, false);
    let mut i = 0;
    while let Some(c) = text.get(i..).and_then(|s| s.chars().next()) {
        if in_str {
            if esc {
                esc = false;
            } else if c == '\\' {
                esc = true;
            } else if c == '"' {
                in_str = false;
            }
        } else if c == '"' {
            in_str = true;
        } else if let Some(tok) = ["-Infinity", "Infinity", "NaN"]
            .into_iter()
            .find(|t| text.get(i..).is_some_and(|s| s.starts_with(t)))
        {
            out.push_str("null");
            i += tok.len();
            continue;
        }
        out.push(c);
        i += c.len_utf8();
    }
    out
}

fn field<'a>(v: &'a Value, key: &str, what: &str) -> Result<&'a Value, String> {
    v.get(key)
        .ok_or_else(|| format!("{what}: field {key:?} is missing"))
}

fn str_field(v: &Value, key: &str, what: &str) -> Result<String, String> {
    field(v, key, what)?
        .as_str()
        .map(str::to_string)
        .ok_or_else(|| format!("{what}: field {key:?} is not a string"))
}

fn u64_field(v: &Value, key: &str, what: &str) -> Result<u64, String> {
    field(v, key, what)?
        .as_u64()
        .ok_or_else(|| format!("{what}: field {key:?} is not a non-negative integer"))
}

fn f64_field(v: &Value, key: &str, what: &str) -> Result<f64, String> {
    field(v, key, what)?
        .as_f64()
        .ok_or_else(|| format!("{what}: field {key:?} is not a number"))
}

/// A number or `null` (NaN).
fn opt_f64_field(v: &Value, key: &str, what: &str) -> Result<f64, String> {
    match field(v, key, what)? {
        Value::Null => Ok(f64::NAN),
        x => x
            .as_f64()
            .ok_or_else(|| format!("{what}: field {key:?} is not a number")),
    }
}

fn num(v: f64) -> Value {
    if v.is_finite() {
        json!(v)
    } else {
        Value::Null
    }
}

impl LayerSummary {
    fn to_json(&self) -> Value {
        json!({
            "name": self.name, "elements": self.elements, "mean": num(self.mean),
            "rms": num(self.rms), "min": num(self.min), "max": num(self.max),
        })
    }
}

impl TorchSummary {
    /// What `torch.json` must say for case `spec` (with PyTorch's `frames`,
    /// `layers` and `producer`).
    pub fn for_case(
        spec: &GoldenCase,
        frames: usize,
        layers: Vec<LayerSummary>,
        producer: &str,
    ) -> Self {
        TorchSummary {
            case: spec.name.to_string(),
            config: spec.config.name.to_string(),
            classes: class_set_name(spec.config.classes).to_string(),
            model: spec.weights.model_name().to_string(),
            seed: MODEL_SEED,
            score_threshold: f64::from(spec.engine_config().score_threshold),
            source: spec.trace_args(),
            frames,
            producer: producer.to_string(),
            layers,
        }
    }

    /// The JSON object (golden.py's layout; non-finite numbers as `null`).
    pub fn to_json(&self) -> Value {
        json!({
            "case": self.case, "config": self.config, "classes": self.classes,
            "model": self.model, "seed": self.seed, "score_threshold": self.score_threshold,
            "source": self.source, "frames": self.frames, "producer": self.producer,
            "layers": self.layers.iter().map(LayerSummary::to_json).collect::<Vec<_>>(),
        })
    }

    /// Parses `torch.json`'s text; `what` (the path) names it in errors.
    /// Python's bare `NaN` / `Infinity` are read as NaN.
    pub fn parse(text: &str, what: &str) -> Result<Self, String> {
        let v: Value = serde_json::from_str(&python_json_to_json(text))
            .map_err(|e| format!("{what}: not valid JSON: {e}"))?;
        if !v.is_object() {
            return Err(format!("{what}: not a JSON object"));
        }
        let source = field(&v, "source", what)?
            .as_array()
            .and_then(|a| {
                a.iter()
                    .map(|s| s.as_str().map(str::to_string))
                    .collect::<Option<Vec<_>>>()
            })
            .ok_or_else(|| format!("{what}: field \"source\" is not a list of strings"))?;
        let layers = field(&v, "layers", what)?
            .as_array()
            .ok_or_else(|| format!("{what}: field \"layers\" is not a list"))?
            .iter()
            .enumerate()
            .map(|(i, l)| {
                let w = format!("{what}: layers[{i}]");
                Ok(LayerSummary {
                    name: str_field(l, "name", &w)?,
                    elements: u64_field(l, "elements", &w)?,
                    mean: f64_field(l, "mean", &w)?,
                    rms: f64_field(l, "rms", &w)?,
                    min: opt_f64_field(l, "min", &w)?,
                    max: opt_f64_field(l, "max", &w)?,
                })
            })
            .collect::<Result<Vec<_>, String>>()?;
        let mut seen = HashSet::new();
        if let Some(l) = layers.iter().find(|l| !seen.insert(l.name.as_str())) {
            return Err(format!("{what}: layer {:?} is listed twice", l.name));
        }
        Ok(TorchSummary {
            case: str_field(&v, "case", what)?,
            config: str_field(&v, "config", what)?,
            classes: str_field(&v, "classes", what)?,
            model: str_field(&v, "model", what)?,
            seed: u64_field(&v, "seed", what)?,
            score_threshold: f64_field(&v, "score_threshold", what)?,
            source,
            frames: usize::try_from(u64_field(&v, "frames", what)?)
                .map_err(|_| format!("{what}: field \"frames\" is too large"))?,
            producer: str_field(&v, "producer", what)?,
            layers,
        })
    }
}

/// Reads `torch.json` at `path`.
pub fn read_torch_json(path: &Path) -> Result<TorchSummary, String> {
    let text =
        std::fs::read_to_string(path).map_err(|e| format!("reading {}: {e}", path.display()))?;
    TorchSummary::parse(&text, &path.display().to_string())
}

/// Writes `t` as `torch.json` at `path` (as golden.py would).
pub fn write_torch_json(path: &Path, t: &TorchSummary) -> Result<(), String> {
    let text = serde_json::to_string_pretty(&t.to_json()).map_err(|e| e.to_string())?;
    std::fs::write(path, text + "\n").map_err(|e| format!("writing {}: {e}", path.display()))
}

/// The per-frame outputs in the safetensors bytes `bytes` (`frame{i}.class`
/// I16, -1 void; `frame{i}.track_id` I32; both 1-D, one per point, frames
/// 0, 1, ... with no gap); `what` (the path) names it in errors.
pub fn parse_torch_outputs(bytes: &[u8], what: &str) -> Result<Vec<FrameOut>, String> {
    let st = SafeTensors::deserialize(bytes)
        .map_err(|e| format!("{what}: not a valid safetensors file: {e}"))?;
    let mut names: HashSet<String> = st.names().into_iter().map(str::to_string).collect();
    let tensor = |name: &str, dtype: Dtype| -> Result<Option<Vec<u8>>, String> {
        let v = match st.tensor(name) {
            Ok(v) => v,
            Err(_) => return Ok(None),
        };
        if v.dtype() != dtype {
            return Err(format!(
                "{what}: tensor {name}: element type {:?}, expected {dtype:?}",
                v.dtype()
            ));
        }
        if v.shape().len() != 1 {
            return Err(format!(
                "{what}: tensor {name}: shape {:?}, expected one value per point ([N])",
                v.shape()
            ));
        }
        Ok(Some(v.data().to_vec()))
    };
    let mut frames = Vec::new();
    loop {
        let k = frames.len();
        let (cn, tn) = (format!("frame{k}.class"), format!("frame{k}.track_id"));
        let (c, t) = match (tensor(&cn, Dtype::I16)?, tensor(&tn, Dtype::I32)?) {
            (Some(c), Some(t)) => (c, t),
            (None, None) => break,
            (Some(_), None) => return Err(format!("{what}: {cn} without {tn}")),
            (None, Some(_)) => return Err(format!("{what}: {tn} without {cn}")),
        };
        names.remove(&cn);
        names.remove(&tn);
        let class = c
            .chunks_exact(2)
            .enumerate()
            .map(|(i, b)| match i16::from_le_bytes([b[0], b[1]]) {
                -1 => Ok(PANOPTIC_VOID),
                x => u16::try_from(x)
                    .map_err(|_| format!("{what}: {cn}[{i}] = {x}: not a class (-1 is void)")),
            })
            .collect::<Result<Vec<_>, String>>()?;
        let track_id = t
            .chunks_exact(4)
            .enumerate()
            .map(|(i, b)| {
                let x = i32::from_le_bytes([b[0], b[1], b[2], b[3]]);
                u32::try_from(x).map_err(|_| format!("{what}: {tn}[{i}] = {x}: negative track id"))
            })
            .collect::<Result<Vec<_>, String>>()?;
        if class.len() != track_id.len() {
            return Err(format!(
                "{what}: {cn} has {} points, {tn} {}",
                class.len(),
                track_id.len()
            ));
        }
        frames.push(FrameOut { class, track_id });
    }
    if !names.is_empty() {
        let mut extra: Vec<_> = names.into_iter().collect();
        extra.sort();
        return Err(format!(
            "{what}: unexpected tensors {extra:?} (expected frame0.class, frame0.track_id, \
             frame1.class, ... with no gap)"
        ));
    }
    if frames.is_empty() {
        return Err(format!("{what}: no frame0.class / frame0.track_id"));
    }
    Ok(frames)
}

/// Reads `torch.safetensors` at `path` ([`parse_torch_outputs`]).
pub fn read_torch_outputs(path: &Path) -> Result<Vec<FrameOut>, String> {
    let bytes = std::fs::read(path).map_err(|e| format!("reading {}: {e}", path.display()))?;
    parse_torch_outputs(&bytes, &path.display().to_string())
}

/// Writes `frames` as `torch.safetensors` at `path` (golden.py's layout,
/// metadata `{"case": case}`).
pub fn write_torch_outputs(path: &Path, case: &str, frames: &[FrameOut]) -> Result<(), String> {
    let what = path.display();
    let mut data: Vec<(String, Dtype, usize, Vec<u8>)> = Vec::new();
    for (k, f) in frames.iter().enumerate() {
        let class = f
            .class
            .iter()
            .map(|&c| match c {
                PANOPTIC_VOID => Ok(-1i16),
                c => i16::try_from(c).map_err(|_| format!("{what}: frame {k}: class {c} > I16")),
            })
            .collect::<Result<Vec<_>, String>>()?;
        let track = f
            .track_id
            .iter()
            .map(|&t| {
                i32::try_from(t).map_err(|_| format!("{what}: frame {k}: track id {t} > I32"))
            })
            .collect::<Result<Vec<_>, String>>()?;
        let cb = class.iter().flat_map(|x| x.to_le_bytes()).collect();
        let tb = track.iter().flat_map(|x| x.to_le_bytes()).collect();
        data.push((format!("frame{k}.class"), Dtype::I16, class.len(), cb));
        data.push((format!("frame{k}.track_id"), Dtype::I32, track.len(), tb));
    }
    let shapes: Vec<[usize; 1]> = data.iter().map(|d| [d.2]).collect();
    let views = data
        .iter()
        .zip(&shapes)
        .map(|((n, dt, _, b), s)| {
            safetensors::tensor::TensorView::new(*dt, s.to_vec(), b)
                .map(|v| (n.clone(), v))
                .map_err(|e| format!("{what}: {n}: {e}"))
        })
        .collect::<Result<Vec<_>, String>>()?;
    let meta = HashMap::from([("case".to_string(), case.to_string())]);
    let bytes = safetensors::tensor::serialize(views, Some(meta))
        .map_err(|e| format!("{what}: serialising: {e}"))?;
    std::fs::write(path, bytes).map_err(|e| format!("writing {what}: {e}"))
}

// ---------------------------------------------------------------- comparison

/// The golden files of one case, read.
#[derive(Clone, Debug)]
pub struct GoldenFiles {
    /// `golden/<case>/`.
    pub dir: PathBuf,
    /// `torch.json`.
    pub torch: TorchSummary,
    /// `torch.safetensors`.
    pub torch_out: Vec<FrameOut>,
    /// `golden.json` (absent when only the torch files were read).
    pub golden: Option<Value>,
}

/// Reads `dir/<case>/`'s torch files, and its `golden.json` too when
/// `with_golden_json`; a missing file says which command writes it.
pub fn load_files(dir: &Path, case: &str, with_golden_json: bool) -> Result<GoldenFiles, String> {
    let d = dir.join(case);
    let need = |name: &str, how: &str| -> Result<PathBuf, String> {
        let p = d.join(name);
        if p.is_file() {
            Ok(p)
        } else {
            Err(format!("{}: missing (run {how} first)", p.display()))
        }
    };
    let torch_how = format!("`{TORCH_UPDATE}` (in train/)");
    let torch = read_torch_json(&need("torch.json", &torch_how)?)?;
    let torch_out = read_torch_outputs(&need("torch.safetensors", &torch_how)?)?;
    let golden = if with_golden_json {
        let p = need("golden.json", "`fourd golden --update`")?;
        let text =
            std::fs::read_to_string(&p).map_err(|e| format!("reading {}: {e}", p.display()))?;
        let v: Value = serde_json::from_str(&text)
            .map_err(|e| format!("{}: not valid JSON: {e}", p.display()))?;
        if !v.is_object() {
            return Err(format!("{}: not a JSON object", p.display()));
        }
        Some(v)
    } else {
        None
    };
    Ok(GoldenFiles {
        dir: d,
        torch,
        torch_out,
        golden,
    })
}

/// fourd's f32 path against PyTorch's, measured.
#[derive(Clone, Debug, Default)]
pub struct Parity {
    /// The torch files are not of the case's inputs (other source, config,
    /// frames or points, or outputs that are not labels of the class set).
    pub inputs: Vec<String>,
    /// fourd's f32 path drifted from PyTorch's (layers, labels).
    pub drift: Vec<String>,
    /// Layers compared (in both lists, same element count).
    pub layers: usize,
    /// Largest |mean difference| / PyTorch RMS, and its layer.
    pub worst_mean: (String, f64),
    /// Largest |RMS difference| / PyTorch RMS, and its layer.
    pub worst_rms: (String, f64),
    /// Points compared.
    pub points: usize,
    /// Points whose class differs.
    pub class_diff: usize,
    /// Points whose track id differs.
    pub track_diff: usize,
    /// PyTorch's predictions vs ground truth (when they fit the frames).
    pub torch_metrics: Option<MetricsReport>,
}

fn rel(a: f64, b: f64, scale: f64) -> f64 {
    let d = (a - b).abs();
    if d == 0.0 {
        0.0
    } else if scale > 0.0 {
        d / scale
    } else {
        f64::INFINITY
    }
}

fn names_preview(v: &[&str]) -> String {
    let mut s = v.iter().take(5).copied().collect::<Vec<_>>().join(", ");
    if v.len() > 5 {
        s += &format!(", ... ({} in all)", v.len());
    }
    s
}

/// Compares the f32 side of `r` with PyTorch's files `f`.
pub fn compare_torch(r: &CaseResult, f: &GoldenFiles) -> Parity {
    let mut p = Parity::default();
    let tj = f.dir.join("torch.json").display().to_string();
    let ts = f.dir.join("torch.safetensors").display().to_string();
    // What was run.
    let want = TorchSummary::for_case(r.spec, r.float_out.len(), Vec::new(), "");
    let t = &f.torch;
    let meta = [
        ("case", t.case.clone(), want.case.clone()),
        ("config", t.config.clone(), want.config.clone()),
        ("classes", t.classes.clone(), want.classes.clone()),
        ("model", t.model.clone(), want.model.clone()),
        ("seed", t.seed.to_string(), want.seed.to_string()),
        (
            "source",
            format!("{:?}", t.source),
            format!("{:?}", want.source),
        ),
        ("frames", t.frames.to_string(), want.frames.to_string()),
    ];
    for (k, theirs, ours) in meta {
        if theirs != ours {
            p.inputs.push(format!(
                "{tj}: {k} {theirs} but the case runs {ours} (golden.py's CASES and \
                 harness/src/golden.rs's CASES disagree, or the file is stale)"
            ));
        }
    }
    if (t.score_threshold - want.score_threshold).abs() > 1e-6 {
        p.inputs.push(format!(
            "{tj}: score_threshold {} but the case runs {}",
            t.score_threshold, want.score_threshold
        ));
    }
    // Layer list.
    let tn: Vec<&str> = t.layers.iter().map(|l| l.name.as_str()).collect();
    let fnm: Vec<&str> = r.layers.iter().map(|l| l.name.as_str()).collect();
    let (ts_set, fs_set): (HashSet<&str>, HashSet<&str>) =
        (tn.iter().copied().collect(), fnm.iter().copied().collect());
    let missing: Vec<&str> = tn.iter().copied().filter(|n| !fs_set.contains(n)).collect();
    let extra: Vec<&str> = fnm
        .iter()
        .copied()
        .filter(|n| !ts_set.contains(n))
        .collect();
    if !missing.is_empty() {
        p.drift.push(format!(
            "layer list: {} layers of {tj} are not observed by fourd: {}",
            missing.len(),
            names_preview(&missing)
        ));
    }
    if !extra.is_empty() {
        p.drift.push(format!(
            "layer list: fourd observes {} layers {tj} lacks: {}",
            extra.len(),
            names_preview(&extra)
        ));
    }
    let tc: Vec<&str> = tn.iter().copied().filter(|n| fs_set.contains(n)).collect();
    let fc: Vec<&str> = fnm.iter().copied().filter(|n| ts_set.contains(n)).collect();
    if let Some(i) = tc.iter().zip(&fc).position(|(a, b)| a != b) {
        p.drift.push(format!(
            "layer order: the {i}-th common layer is {} in {tj}, {} in fourd",
            tc.get(i).copied().unwrap_or(""),
            fc.get(i).copied().unwrap_or("")
        ));
    }
    // Layer statistics.
    let ours: HashMap<&str, &LayerSummary> =
        r.layers.iter().map(|l| (l.name.as_str(), l)).collect();
    for tl in &t.layers {
        let Some(fl) = ours.get(tl.name.as_str()) else {
            continue;
        };
        if fl.elements != tl.elements {
            p.drift.push(format!(
                "layer {}: {} f32 elements in fourd, {} in {tj}",
                tl.name, fl.elements, tl.elements
            ));
            continue;
        }
        p.layers += 1;
        for (k, now, theirs, worst) in [
            ("mean", fl.mean, tl.mean, &mut p.worst_mean),
            ("rms", fl.rms, tl.rms, &mut p.worst_rms),
        ] {
            let e = rel(now, theirs, tl.rms);
            // NaN (fourd produced a NaN) counts as drift.
            if e.is_nan() || e > PARITY_REL {
                p.drift.push(format!(
                    "layer {}: f32 {k} {now:e} vs torch {theirs:e}: differs by {e:.2e} of \
                     torch's RMS {:e} (parity bound {PARITY_REL:e})",
                    tl.name, tl.rms
                ));
            }
            if e.is_nan() || e > worst.1 {
                *worst = (tl.name.clone(), e);
            }
        }
    }
    // Per-point outputs.
    let (tf, ff) = (f.torch_out.len(), r.float_out.len());
    if tf != ff {
        p.inputs.push(format!("{ts}: {tf} frames, fourd ran {ff}"));
    }
    let (mut cls_frames, mut trk_frames) = (Vec::new(), Vec::new());
    for (k, (o, w)) in r.float_out.iter().zip(&f.torch_out).enumerate() {
        if o.class.len() != w.class.len() {
            p.inputs.push(format!(
                "{ts}: frame{k}.class has {} points, the case's scan {k} has {}",
                w.class.len(),
                o.class.len()
            ));
            continue;
        }
        let c = o.class.iter().zip(&w.class).filter(|(a, b)| a != b).count();
        let d = o
            .track_id
            .iter()
            .zip(&w.track_id)
            .filter(|(a, b)| a != b)
            .count();
        cls_frames.push(format!("frame{k}.class {c}"));
        trk_frames.push(format!("frame{k}.track_id {d}"));
        p.class_diff += c;
        p.track_diff += d;
        p.points += o.class.len();
    }
    for (what, diff, frames) in [
        ("classes", p.class_diff, &cls_frames),
        ("track ids", p.track_diff, &trk_frames),
    ] {
        if diff as f64 > LABEL_TOLERANCE * p.points as f64 {
            p.drift.push(format!(
                "f32 {what}: {diff} of {} points ({:.3} %) differ from {ts} (bound {} %; {})",
                p.points,
                100.0 * diff as f64 / p.points.max(1) as f64,
                100.0 * LABEL_TOLERANCE,
                frames.join(", ")
            ));
        }
    }
    // PyTorch's predictions vs ground truth.
    if let (true, Some(gt)) = (p.inputs.is_empty(), &r.gt) {
        let set = r.spec.config.classes;
        let labels: Result<Vec<_>, String> = f
            .torch_out
            .iter()
            .enumerate()
            .map(|(k, o)| {
                to_labels(set, &o.class, &o.track_id).map_err(|e| format!("{ts}: frame {k}: {e}"))
            })
            .collect();
        match labels.and_then(|l| evaluate_sequence(set, gt, &l, "ground truth", &ts)) {
            Ok(m) => p.torch_metrics = Some(m),
            Err(e) => p.inputs.push(e),
        }
    }
    p
}

fn metric(v: &Value, key: &str) -> Option<f64> {
    v.get(key).and_then(Value::as_f64)
}

/// A metric key, its two values and `|a - b|`.
type MetricDiff = (&'static str, Option<f64>, Option<f64>, Option<f64>);

/// Per metric key, `|a - b|` (None when one side is undefined and the
/// other is not; 0 when both are undefined).
fn metric_diffs(a: &Value, b: &Value) -> Vec<MetricDiff> {
    KEYS.iter()
        .map(|&k| {
            let (x, y) = (metric(a, k), metric(b, k));
            let d = match (x, y) {
                (Some(x), Some(y)) => Some((x - y).abs()),
                (None, None) => Some(0.0),
                _ => None,
            };
            (k, x, y, d)
        })
        .collect()
}

fn fmt_opt(v: Option<f64>) -> String {
    v.map_or("undefined".into(), |x| format!("{x:.6}"))
}

fn worst_metric(a: &Value, b: &Value) -> (String, f64) {
    metric_diffs(a, b)
        .into_iter()
        .map(|(k, _, _, d)| (k.to_string(), d.unwrap_or(f64::INFINITY)))
        .fold((String::new(), 0.0), |w, x| if x.1 > w.1 { x } else { w })
}

impl Parity {
    /// The measured differences, one line.
    pub fn summary(&self, float_metrics: Option<&MetricsReport>) -> String {
        let pct = |d: usize| 100.0 * (1.0 - d as f64 / self.points.max(1) as f64);
        let mut s = format!(
            "f32 vs torch: {} layers, worst mean {:.2e} ({}), worst RMS {:.2e} ({}) of torch's \
             RMS; classes agree {:.3} %, track ids {:.3} % ({} points)",
            self.layers,
            self.worst_mean.1,
            self.worst_mean.0,
            self.worst_rms.1,
            self.worst_rms.0,
            pct(self.class_diff),
            pct(self.track_diff),
            self.points
        );
        if let (Some(f), Some(t)) = (float_metrics, &self.torch_metrics) {
            let (k, d) = worst_metric(&f.to_json(), &t.to_json());
            if k.is_empty() {
                s += &format!("; all {} metrics equal torch's", KEYS.len());
            } else {
                s += &format!("; worst metric difference {d:.2e} ({k})");
            }
        }
        s
    }
}

fn tolerances(spec: &GoldenCase) -> Value {
    json!({
        "parity_rel": PARITY_REL, "labels": LABEL_TOLERANCE,
        "metric_vs_torch": METRIC_TOLERANCE, "max_int8_drop": MAX_INT8_DROP,
        "int8_drop_exempt": spec.int8_drop_exempt,
        "max_agreement_fall": MAX_AGREEMENT_FALL,
        "int8_metric_moved": MAX_INT8_DROP, "recompute": RECOMPUTE_TOLERANCE,
    })
}

fn golden_json(r: &CaseResult, torch_metrics: Option<&MetricsReport>) -> Value {
    let m = |x: Option<&MetricsReport>| x.map_or(Value::Null, MetricsReport::to_json);
    json!({
        "case": r.spec.name,
        "config": r.spec.config.name,
        "classes": class_set_name(r.spec.config.classes),
        "source": r.source,
        "frames": r.int8_labels.len(),
        "points": r.int8_labels.iter().map(Vec::len).collect::<Vec<_>>(),
        "int8_checksum": format!("{:016x}", r.int8_checksum),
        "metrics_int8": m(r.int8_metrics.as_ref()),
        "agreement": r.agreement.to_json(),
        "metrics_torch": m(torch_metrics),
        "tolerances": tolerances(r.spec),
    })
}

/// Writes `dir/<case>/golden.json` for case result `r` (reading the case's
/// torch files for `metrics_torch`); returns a summary line.
pub fn update(r: &CaseResult, dir: &Path) -> Result<String, String> {
    update_files(r, &load_files(dir, r.spec.name, false)?)
}

/// [`update`] with the torch files already read.
pub fn update_files(r: &CaseResult, f: &GoldenFiles) -> Result<String, String> {
    let p = compare_torch(r, f);
    if !p.inputs.is_empty() {
        return Err(format!(
            "golden {}: the torch files in {} are not of this case's inputs (run `{TORCH_UPDATE}` \
             again, or fix golden.py's CASES):\n  {}",
            r.spec.name,
            f.dir.display(),
            p.inputs.join("\n  ")
        ));
    }
    let out = f.dir.join("golden.json");
    let text = serde_json::to_string_pretty(&golden_json(r, p.torch_metrics.as_ref()))
        .map_err(|e| e.to_string())?;
    std::fs::write(&out, text + "\n").map_err(|e| format!("writing {}: {e}", out.display()))?;
    let mut line = format!(
        "golden {}: wrote {}; {}",
        r.spec.name,
        out.display(),
        p.summary(r.float_metrics.as_ref())
    );
    if !p.drift.is_empty() {
        line += &format!(
            " ({} f32-vs-torch drifts: `fourd golden --check` lists them)",
            p.drift.len()
        );
    }
    Ok(line)
}

/// Checks case result `r` against `dir/<case>/`; returns a summary line, or
/// every drift found.
pub fn check(r: &CaseResult, dir: &Path, exact_int8: bool) -> Result<String, String> {
    check_files(r, &load_files(dir, r.spec.name, true)?, exact_int8)
}

/// [`check`] with the files already read.
pub fn check_files(r: &CaseResult, f: &GoldenFiles, exact_int8: bool) -> Result<String, String> {
    let gpath = f.dir.join("golden.json").display().to_string();
    let null = Value::Null;
    let g = f.golden.as_ref().unwrap_or(&null);
    let p = compare_torch(r, f);
    let mut drift = p.inputs.clone();
    drift.extend(p.drift.iter().cloned());
    // golden.json's own inputs.
    let points: Vec<usize> = r.int8_labels.iter().map(Vec::len).collect();
    if g.get("case").and_then(Value::as_str) != Some(r.spec.name) {
        drift.push(format!(
            "{gpath}: case {} is not {:?}",
            g["case"], r.spec.name
        ));
    }
    if g.get("points") != Some(&json!(points)) {
        drift.push(format!(
            "{gpath}: points per frame {} but the case now has {points:?} (stale: run `fourd \
             golden --update`)",
            g["points"]
        ));
    }
    // f32 metrics vs PyTorch's.
    let now_f = r.float_metrics.as_ref().map(MetricsReport::to_json);
    let torch_g = g.get("metrics_torch").filter(|v| !v.is_null());
    match (&now_f, torch_g) {
        (Some(now), Some(was)) => {
            for (k, a, b, d) in metric_diffs(now, was) {
                if !d.is_some_and(|d| d <= METRIC_TOLERANCE) {
                    drift.push(format!(
                        "f32 metric {k}: {} vs torch {} ({gpath} metrics_torch; bound \
                         {METRIC_TOLERANCE})",
                        fmt_opt(a),
                        fmt_opt(b)
                    ));
                }
            }
        }
        (None, None) => {}
        (Some(_), None) => drift.push(format!("{gpath}: metrics_torch is missing")),
        (None, Some(_)) => drift.push(format!(
            "{gpath}: metrics_torch given but the case has no ground truth"
        )),
    }
    // metrics_torch is what torch.safetensors gives.
    if let (Some(was), Some(fresh)) = (torch_g, &p.torch_metrics) {
        for (k, a, b, d) in metric_diffs(was, &fresh.to_json()) {
            if !d.is_some_and(|d| d <= RECOMPUTE_TOLERANCE) {
                drift.push(format!(
                    "{gpath}: metrics_torch {k} {} but torch.safetensors gives {} (stale or \
                     edited: run `fourd golden --update`)",
                    fmt_opt(a),
                    fmt_opt(b)
                ));
            }
        }
    }
    // int8 drops vs f32 (vs ground truth).
    let mut unbounded = Vec::new();
    if let (Some(fm), Some(qm)) = (&r.float_metrics, &r.int8_metrics) {
        let (fm, qm) = (fm.to_json(), qm.to_json());
        for k in KEYS {
            if let (Some(a), Some(b)) = (metric(&fm, k), metric(&qm, k)) {
                if b - a >= -MAX_INT8_DROP {
                    continue;
                }
                let line = format!(
                    "int8 {k} {b:.4} is {:.4} below f32 {a:.4} (bound {MAX_INT8_DROP})",
                    a - b
                );
                if r.spec.int8_drop_exempt.contains(&k) {
                    unbounded.push(line);
                } else {
                    drift.push(line);
                }
            }
        }
    }
    // int8 metrics vs golden.json's.
    let sum = format!("{:016x}", r.int8_checksum);
    let same_int8 = g.get("int8_checksum").and_then(Value::as_str) == Some(sum.as_str());
    let now_q = r.int8_metrics.as_ref().map(MetricsReport::to_json);
    let int8_g = g.get("metrics_int8").filter(|v| !v.is_null());
    match (&now_q, int8_g) {
        (Some(now), Some(was)) => {
            let (tol, why) = if same_int8 {
                (
                    RECOMPUTE_TOLERANCE,
                    "identical int8 labels: golden.json is stale or edited",
                )
            } else {
                (MAX_INT8_DROP, "int8 labels changed")
            };
            for (k, a, b, d) in metric_diffs(now, was) {
                if !d.is_some_and(|d| d <= tol) {
                    drift.push(format!(
                        "int8 metric {k}: {} now, {} in {gpath} ({why}; bound {tol})",
                        fmt_opt(a),
                        fmt_opt(b)
                    ));
                }
            }
        }
        (None, None) => {}
        _ => drift.push(format!(
            "{gpath}: metrics_int8 {} but the case {} ground truth",
            if int8_g.is_some() { "given" } else { "missing" },
            if now_q.is_some() { "has" } else { "has no" }
        )),
    }
    // Agreement with f32.
    let agree = r.agreement.to_json();
    for k in ["PQ", "mIoU", "LSTQ"] {
        let was = g.get("agreement").and_then(|a| metric(a, k));
        let now = metric(&agree, k);
        match (was, now) {
            (Some(was), Some(now)) if now < was - MAX_AGREEMENT_FALL => drift.push(format!(
                "int8-vs-f32 agreement {k}: {was:.4} in {gpath}, {now:.4} now (bound \
                 {MAX_AGREEMENT_FALL})"
            )),
            (None, Some(_)) => drift.push(format!("{gpath}: agreement {k} is missing")),
            _ => {}
        }
    }
    if exact_int8 && !same_int8 {
        drift.push(format!(
            "int8 checksum {} in {gpath}, {sum} now",
            g.get("int8_checksum").unwrap_or(&null)
        ));
    }
    if drift.is_empty() {
        let mut line = format!(
            "golden {}: ok ({} frames, {}; int8 checksum {sum} {})",
            r.spec.name,
            r.float_out.len(),
            p.summary(r.float_metrics.as_ref()),
            if same_int8 {
                "identical"
            } else {
                "differs (allowed without --exact-int8)"
            }
        );
        if !unbounded.is_empty() {
            line += &format!("; not bounded for this case: {}", unbounded.join("; "));
        }
        Ok(line)
    } else {
        Err(format!(
            "golden {} DRIFTED ({} problems; if intended, regenerate: `{TORCH_UPDATE}` for the \
             torch files, `fourd golden --update` for golden.json, and commit golden/):\n  {}",
            r.spec.name,
            drift.len(),
            drift.join("\n  ")
        ))
    }
}

/// Checks (`update` false) or regenerates the golden results of `cases`
/// (all when `None`) in folder `dir`, running them on the frames under
/// `data` with `threads` executor threads; the summary lines, or every
/// drift.
pub fn check_or_update(
    cases: Option<&str>,
    dir: &Path,
    data: &Path,
    threads: usize,
    update: bool,
    exact_int8: bool,
) -> Result<String, String> {
    let cases: Vec<&'static GoldenCase> = match cases {
        Some(c) => vec![case_by_name(c)?],
        None => CASES.iter().collect(),
    };
    // Read every case's files first: a missing one fails before any run.
    let files = cases
        .iter()
        .map(|c| load_files(dir, c.name, !update))
        .collect::<Result<Vec<_>, String>>()?;
    let mut lines = Vec::new();
    let mut failed = Vec::new();
    for (c, f) in cases.into_iter().zip(&files) {
        let r = run_golden_case(c, data, threads)?;
        if update {
            lines.push(update_files(&r, f)?);
        } else {
            match check_files(&r, f, exact_int8) {
                Ok(l) => lines.push(l),
                Err(e) => failed.push(e),
            }
        }
    }
    if failed.is_empty() {
        Ok(lines.join("\n"))
    } else {
        Err(failed.join("\n"))
    }
}
