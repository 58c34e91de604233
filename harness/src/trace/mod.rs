//! `fourd trace`: every named layer output of fourd's f32 engine over `K`
//! consecutive steps of one source, with the step inputs and outputs, as a
//! safetensors file: the reference trace the PyTorch implementation
//! (`train/fourd_torch`) is compared against layer by layer
//! (`train/CONTRACT.md`, "fourd trace file").
//!
//! ```text
//! fourd trace (--sim SEED | --semantickitti SEQ_DIR | --nuscenes DIR)
//!     [--model FLOAT.safetensors | --seed S] [--config NAME] [--classes SET]
//!     [--frames K] [--max-points N] [--cameras C] [--score-threshold X]
//!     --out T.safetensors
//! ```
//!
//! Sources are the ones `fourd eval` runs ([`crate::eval::sources`]): a
//! simulated drive with the config's cameras (`--cameras` fewer), the
//! first `K` frames of a SemanticKITTI sequence, or the nuScenes sample (one
//! step; up to the config's cameras, `CAM_FRONT` first, each also kept as
//! decoded before the resize). Every scan is thinned evenly to
//! `--max-points` (default the config's capacity) with
//! [`Sequence::thin_to`]. Clip `k` is (scan `k`, scan `k - 1`) with scan
//! `k`'s cameras, built as `fourd calibrate` / eval / golden build them
//! ([`CalibData::clips`]); [`trace_inputs`] reads them into
//! [`TraceInputs`] from the options ([`TraceOptions`]). The model is `--model` (float safetensors,
//! checked against the network) or the seeded model of the config
//! (`--seed`, default 0). The score threshold defaults to what eval uses
//! for the seeded model, [`crate::eval::SEEDED_SCORE_THRESHOLD`] (0.05), with or without
//! `--model` (traces are mostly of untrained models; pass 0.3 for a trained
//! one); the value used is in the metadata.
//!
//! # The file
//! `__metadata__`: `fourd.format` = [`TRACE_FORMAT`]; `fourd.config` = the
//! config run, as [`crate::config_json()`] writes it (with the score
//! threshold used); `fourd.trace` = JSON `{"steps", "source", "model",
//! "score_threshold", "cameras": [per step], "points": [[N_t, N_t-1] per
//! step], "dropped": [[non-finite, out-of-range] of both scans per step],
//! "notes": [...], "layers": [[tensor names in observed order] per step]}`.
//! Each `layers` entry is the `{name}` of tensor `s{i}.layer.{name}`: the
//! layer name, with `#1`, `#2`, ... appended when the same name is observed
//! again in that step (image layers per camera, TAM layers per scored
//! pair).
//!
//! Tensors, per step `i` (0-based):
//! - `s{i}.current.points` F32 `[N, 4]` (x, y, z, intensity as given to
//!   the engine), `s{i}.current.pose` F64 `[4, 4]` (sensor to world),
//!   `s{i}.current.time` F64 `[1]` (seconds); `s{i}.previous.*` the same
//!   for scan t-1 (absent on step 0, the first of the sequence);
//! - per camera `c`: `s{i}.camera{c}.intrinsic` F32 `[3, 3]`,
//!   `.lidar_to_camera` F32 `[4, 4]`, `.rgb` U8 `[H, W, 3]` (the engine's
//!   input, after fourd's resize), `.source` U8 `[H0, W0, 3]` (the decoded
//!   file before the resize; only for cameras read from files);
//! - `s{i}.layer.{name}` F32, the observed `TensorView`'s shape;
//! - `s{i}.out.class` I64 `[N_t + N_t-1]` (model class, -1 = void or
//!   dropped), `s{i}.out.track_id` I64 (0 for stuff and void),
//!   `s{i}.out.confidence` F32: per input point, scan t first.

use std::collections::{BTreeMap, HashMap};
use std::path::Path;

use fourd_core::config::Config;
use fourd_core::engine::{Engine, StepOutput, DEFAULT_PARTS};
use fourd_core::graph::backend::{F32Backend, Observer, TensorView};
use fourd_core::model::{Model, Precision};
use fourd_quant::TensorMap;
use safetensors::tensor::Dtype;
use serde::Serialize;

use crate::clips::{camera_inputs, CalibData};
use crate::config_json::config_json;
use crate::eval::Sequence;
use fourd_threads::ThreadPool;

pub mod inputs;

pub use inputs::{trace_inputs, trace_to_file, TraceOptions};

/// `fourd.format` of a trace file.
pub const TRACE_FORMAT: &str = "fourd-trace/1";
/// Steps when `--frames` is not given (the nuScenes folder holds one).
pub const DEFAULT_TRACE_FRAMES: usize = 2;

/// Everything a trace runs: the config (with the score threshold used),
/// the float model and the sequence (thinned, `K` frames).
pub struct TraceInputs {
    /// The config the engine runs.
    pub config: Config,
    /// The float model.
    pub model: TensorMap,
    /// What the model is, for the metadata.
    pub model_desc: String,
    /// The frames, in order.
    pub seq: Sequence,
}

/// One tensor of a trace: safetensors dtype, shape, little-endian bytes.
#[derive(Clone, Debug, PartialEq)]
pub struct TraceTensor {
    /// Element type.
    pub dtype: Dtype,
    /// Shape (row-major).
    pub shape: Vec<usize>,
    /// The data, little-endian.
    pub data: Vec<u8>,
}

impl TraceTensor {
    fn f32(shape: Vec<usize>, v: impl IntoIterator<Item = f32>) -> Self {
        TraceTensor {
            dtype: Dtype::F32,
            shape,
            data: v.into_iter().flat_map(f32::to_le_bytes).collect(),
        }
    }

    fn f64(shape: Vec<usize>, v: impl IntoIterator<Item = f64>) -> Self {
        TraceTensor {
            dtype: Dtype::F64,
            shape,
            data: v.into_iter().flat_map(f64::to_le_bytes).collect(),
        }
    }

    fn i64(shape: Vec<usize>, v: impl IntoIterator<Item = i64>) -> Self {
        TraceTensor {
            dtype: Dtype::I64,
            shape,
            data: v.into_iter().flat_map(i64::to_le_bytes).collect(),
        }
    }

    fn u8(shape: Vec<usize>, v: &[u8]) -> Self {
        TraceTensor {
            dtype: Dtype::U8,
            shape,
            data: v.to_vec(),
        }
    }
}

/// A recorded trace: its tensors by name and its `__metadata__`.
#[derive(Clone, Debug, Default)]
pub struct Trace {
    /// Every tensor, by name.
    pub tensors: BTreeMap<String, TraceTensor>,
    /// `__metadata__` (`fourd.format`, `fourd.config`, `fourd.trace`).
    pub metadata: BTreeMap<String, String>,
    /// Per step, the `s{i}.layer.` names in observed order.
    pub layers: Vec<Vec<String>>,
}

/// Copies every observed layer of one step as f32 with its shape.
struct LayerCopier<'t> {
    step: usize,
    seen: HashMap<String, usize>,
    names: Vec<String>,
    tensors: &'t mut BTreeMap<String, TraceTensor>,
    problem: Option<String>,
}

impl Observer for LayerCopier<'_> {
    fn observe(&mut self, name: &str, t: TensorView<'_>) {
        let n = self.seen.entry(name.to_string()).or_insert(0);
        let key = if *n == 0 {
            name.to_string()
        } else {
            format!("{name}#{n}")
        };
        *n += 1;
        let shape = t.shape().to_vec();
        let elems = shape.iter().product::<usize>();
        if elems != t.len() && self.problem.is_none() {
            self.problem = Some(format!(
                "step {}: layer {key} has shape {shape:?} ({elems} elements) but {} values",
                self.step,
                t.len()
            ));
        }
        let values = (0..t.len()).map(|i| t.real(i).unwrap_or(f32::NAN));
        self.tensors.insert(
            format!("s{}.layer.{key}", self.step),
            TraceTensor::f32(shape, values),
        );
        self.names.push(key);
    }
}

fn put_scan(
    tensors: &mut BTreeMap<String, TraceTensor>,
    prefix: &str,
    s: &fourd_core::engine::Scan<'_>,
) {
    tensors.insert(
        format!("{prefix}.points"),
        TraceTensor::f32(vec![s.points.len(), 4], s.points.iter().flatten().copied()),
    );
    tensors.insert(
        format!("{prefix}.pose"),
        TraceTensor::f64(vec![4, 4], s.pose.iter().flatten().map(|&x| f64::from(x))),
    );
    tensors.insert(
        format!("{prefix}.time"),
        TraceTensor::f64(vec![1], [s.time]),
    );
}

fn put_outputs(tensors: &mut BTreeMap<String, TraceTensor>, i: usize, o: &StepOutput<'_>) {
    let n = o.class.len();
    tensors.insert(
        format!("s{i}.out.class"),
        TraceTensor::i64(
            vec![n],
            o.class
                .iter()
                .map(|&c| if c == u16::MAX { -1 } else { i64::from(c) }),
        ),
    );
    tensors.insert(
        format!("s{i}.out.track_id"),
        TraceTensor::i64(vec![n], o.track_id.iter().map(|&t| i64::from(t))),
    );
    tensors.insert(
        format!("s{i}.out.confidence"),
        TraceTensor::f32(vec![n], o.confidence.iter().copied()),
    );
}

#[derive(Serialize)]
struct TraceMeta<'a> {
    steps: usize,
    source: &'a str,
    model: &'a str,
    score_threshold: f32,
    cameras: Vec<usize>,
    points: Vec<[usize; 2]>,
    dropped: Vec<[usize; 2]>,
    notes: &'a [String],
    layers: &'a [Vec<String>],
}

/// Runs the f32 engine over every frame of `inputs` (one sequence) and
/// records the trace of the module docs; with `inputs_only`, records the
/// step inputs alone (no engine run: empty layer lists, no outputs).
pub fn record_trace(inputs: &TraceInputs, inputs_only: bool) -> Result<Trace, String> {
    let cfg = inputs.config;
    let seq = &inputs.seq;
    let data = CalibData {
        scans: seq.scans.clone(),
        cameras: seq.cameras.clone(),
    };
    let cams: Vec<Vec<_>> = data.cameras.iter().map(|c| camera_inputs(c)).collect();
    let clips = data.clips(&cams);
    let model = Model::new(cfg, Precision::F32, &inputs.model).map_err(|e| e.to_string())?;
    let mut buf = fourd_quant::engine_models::arena_buffer(Engine::<F32Backend>::arena_bytes(&cfg));
    let mut engine = Engine::<F32Backend>::new(&model, &mut buf).map_err(|e| e.to_string())?;
    let exec = ThreadPool::new(DEFAULT_PARTS).map_err(|e| e.to_string())?;
    let mut trace = Trace::default();
    let (mut n_cams, mut points, mut dropped) = (Vec::new(), Vec::new(), Vec::new());
    for (i, clip) in clips.iter().enumerate() {
        put_scan(&mut trace.tensors, &format!("s{i}.current"), &clip.current);
        if let Some(p) = &clip.previous {
            put_scan(&mut trace.tensors, &format!("s{i}.previous"), p);
        }
        let owned = data.cameras.get(i).map(Vec::as_slice).unwrap_or(&[]);
        for (c, cam) in owned.iter().enumerate() {
            let p = format!("s{i}.camera{c}");
            trace.tensors.insert(
                format!("{p}.intrinsic"),
                TraceTensor::f32(vec![3, 3], cam.intrinsic.iter().flatten().copied()),
            );
            trace.tensors.insert(
                format!("{p}.lidar_to_camera"),
                TraceTensor::f32(vec![4, 4], cam.lidar_to_camera.iter().flatten().copied()),
            );
            let (w, h) = (cam.width as usize, cam.height as usize);
            trace
                .tensors
                .insert(format!("{p}.rgb"), TraceTensor::u8(vec![h, w, 3], &cam.rgb));
            if let Some(src) = &cam.source {
                let (w0, h0) = (src.width as usize, src.height as usize);
                trace.tensors.insert(
                    format!("{p}.source"),
                    TraceTensor::u8(vec![h0, w0, 3], &src.rgb),
                );
            }
        }
        if inputs_only {
            n_cams.push(clip.cameras.len());
            points.push([
                clip.current.points.len(),
                clip.previous.map_or(0, |p| p.points.len()),
            ]);
            dropped.push([0, 0]);
            trace.layers.push(Vec::new());
            continue;
        }
        let mut obs = LayerCopier {
            step: i,
            seen: HashMap::new(),
            names: Vec::new(),
            tensors: &mut trace.tensors,
            problem: None,
        };
        let out = engine
            .step_observed(clip, &exec, &mut obs)
            .map_err(|e| format!("{}: step {i}: {e}", seq.source))?;
        if let Some(p) = obs.problem {
            return Err(format!("{}: {p}", seq.source));
        }
        let names = std::mem::take(&mut obs.names);
        put_outputs(&mut trace.tensors, i, &out);
        let pc = out.points;
        n_cams.push(clip.cameras.len());
        points.push(pc.input);
        dropped.push([
            pc.non_finite[0] + pc.non_finite[1],
            pc.out_of_range[0] + pc.out_of_range[1],
        ]);
        trace.layers.push(names);
    }
    let meta = TraceMeta {
        steps: clips.len(),
        source: &seq.source,
        model: &inputs.model_desc,
        score_threshold: cfg.score_threshold,
        cameras: n_cams,
        points,
        dropped,
        notes: &seq.notes,
        layers: &trace.layers,
    };
    let meta = serde_json::to_string(&meta).map_err(|e| format!("trace metadata: {e}"))?;
    trace
        .metadata
        .insert("fourd.format".into(), TRACE_FORMAT.into());
    trace
        .metadata
        .insert("fourd.config".into(), config_json(&cfg)?);
    trace.metadata.insert("fourd.trace".into(), meta);
    Ok(trace)
}

/// Writes `trace` to `path` as safetensors. The `safetensors` crate
/// writes a sibling temporary file and renames it over `path` (so an
/// existing `path` is replaced whole or not at all); the result is made
/// readable by everyone (0644 on unix: traces are for sharing; the crate's
/// temporary file is 0600).
pub fn write_trace(trace: &Trace, path: &Path) -> Result<(), String> {
    let mut views = Vec::with_capacity(trace.tensors.len());
    for (name, t) in &trace.tensors {
        let v = safetensors::tensor::TensorView::new(t.dtype, t.shape.clone(), &t.data)
            .map_err(|e| format!("trace tensor {name}: {e}"))?;
        views.push((name.as_str(), v));
    }
    let meta: HashMap<String, String> = trace
        .metadata
        .iter()
        .map(|(k, v)| (k.clone(), v.clone()))
        .collect();
    if path.file_name().is_none() {
        return Err(format!("--out {}: not a file path", path.display()));
    }
    safetensors::tensor::serialize_to_file(views, Some(meta), path)
        .map_err(|e| format!("writing {}: {e}", path.display()))?;
    sort_metadata_in_place(path, &trace.metadata)?;
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        std::fs::set_permissions(path, std::fs::Permissions::from_mode(0o644))
            .map_err(|e| format!("{}: setting permissions: {e}", path.display()))?;
    }
    Ok(())
}

/// Rewrites the `__metadata__` object of the safetensors file at `path`
/// with its keys sorted, so equal traces are equal bytes (the crate takes
/// metadata as a `HashMap` and writes it in that map's varying order).
/// The sorted object has the same length (same keys and values, the same
/// serde_json escaping), so only those header bytes change; if the
/// header's object is not exactly `meta` in that form the file is left as
/// the crate wrote it (valid, keys unsorted).
fn sort_metadata_in_place(path: &Path, meta: &BTreeMap<String, String>) -> Result<(), String> {
    use std::io::{Read, Seek, SeekFrom, Write};
    let io = |e: std::io::Error| format!("{}: {e}", path.display());
    let sorted = serde_json::to_string(meta).map_err(|e| format!("trace metadata: {e}"))?;
    let mut f = std::fs::OpenOptions::new()
        .read(true)
        .write(true)
        .open(path)
        .map_err(io)?;
    let mut len = [0u8; 8];
    f.read_exact(&mut len).map_err(io)?;
    let n = usize::try_from(u64::from_le_bytes(len)).map_err(|e| format!("{e}"))?;
    let mut header = vec![0u8; n];
    f.read_exact(&mut header).map_err(io)?;
    let key = b"\"__metadata__\":";
    let Some(at) = header
        .windows(key.len())
        .position(|w| w == key)
        .map(|p| p + key.len())
    else {
        return Ok(());
    };
    let same = header
        .get(at..at + sorted.len())
        .and_then(|b| serde_json::from_slice::<BTreeMap<String, String>>(b).ok())
        .is_some_and(|m| m == *meta);
    if same {
        f.seek(SeekFrom::Start(8 + at as u64)).map_err(io)?;
        f.write_all(sorted.as_bytes()).map_err(io)?;
    }
    Ok(())
}
