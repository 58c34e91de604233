//! The f32-vs-int8 comparison behind `fourd eval` and `fourd demo`: the
//! same sequence through the float reference and the int8 engine, the
//! devkit metrics of each against ground truth (where there is ground
//! truth), the int8-minus-float drop per metric and per class, the
//! int8-vs-float agreement (float predictions taken as ground truth),
//! per-layer SQNR and cosine, latency per clip and arena bytes.
//!
//! - [`sources`]: the sequences (SemanticKITTI, nuScenes, simulated) and
//!   the even thinning that fits scans into a config;
//! - [`pipeline`]: [`run_pipeline`], predictions as packed labels
//!   ([`to_labels`]);
//! - [`report`]: [`EvalReport`], its JSON and table;
//! - [`mod@run`]: the `fourd eval` run ([`eval()`] on [`EvalOptions`]).
//!
//! How things are measured:
//! - clip `k` is (scan `k`, scan `k - 1`) with scan `k`'s cameras, one
//!   sequence (as `fourd calibrate` builds them); the prediction of frame
//!   `k` is the engine's output for scan `k`'s points (the step's outputs
//!   list them first, in input order);
//! - latency: each engine runs all clips on its own, one after the other,
//!   on a `fourd_threads::ThreadPool` of `threads` and no observer, `Instant` around each
//!   `step` (the lockstep run interleaves the two engines, so its step
//!   times say nothing);
//! - per-layer error: [`crate::compare::lockstep_tensors`] (same clips,
//!   both engines side by side), energies summed over the clips;
//! - the lockstep outputs are compared with the timed runs'
//!   (`repeat_identical`): both must be the same bits.
//!
//! Report JSON keys: `config`, `source`, `model`, `threads`, `notes`,
//! `frames` (count), `per_frame`, `ground_truth`, `metrics.float`,
//! `metrics.int8` (both `null` without ground truth), `metrics.agreement`
//! (each the 12 metric keys plus `per_class`, as
//! [`crate::metrics::MetricsReport::to_json`]), `drop` (per key and
//! `per_class`, `null` without ground truth), `ids_kept` (`float`, `int8`:
//! `kept`, `pairs`, `fraction`, [`crate::metrics::id_keeping()`]; `null`
//! without ground truth), `layers` (`name`,
//! `elements`, `sqnr_db`, `cosine`), `latency_ms.float` / `.int8`
//! (`per_clip`, `mean`), `arena_bytes` (`float`, `int8`, `parts`),
//! `repeat_identical`, `stages_s`.

pub mod pipeline;
pub mod report;
pub mod run;
pub mod sources;

use std::path::{Path, PathBuf};

use fourd_core::config::Config;
use fourd_quant::{RangeMethod, TensorMap};

pub use pipeline::{run_pipeline, to_labels, EvalRun, PipelineArgs};
pub use report::{EvalReport, FrameRow, LayerRow, TruthMetrics};
pub use run::{eval, eval_printout, EvalOptions, DEFAULT_SIM_FRAMES};
pub use sources::Sequence;

use crate::clips::{camera_inputs, CalibData};
use crate::options::bar;
use fourd_threads::ThreadPool;

/// [`run_pipeline`] on `seq`, with the times of the two stages before it
/// (reading or simulating the data, the models) first in the report's
/// stages.
pub fn run_pipeline_after(
    seq: &Sequence,
    args: &PipelineArgs<'_>,
    before: [(&str, f64); 2],
) -> Result<EvalRun, String> {
    let mut run = run_pipeline(seq, args)?;
    for (k, (name, s)) in before.into_iter().enumerate() {
        run.report.stages.insert(k, (name.to_string(), s));
    }
    Ok(run)
}

/// Score threshold used with the seeded (untrained) model: its class
/// logits are random, so almost no query reaches the deployed 0.3 and every
/// point would be void; the engine tests use the same 0.05.
pub const SEEDED_SCORE_THRESHOLD: f32 = 0.05;

/// `cfg` with [`SEEDED_SCORE_THRESHOLD`], and the note saying so.
pub fn seeded_config(cfg: &Config) -> (Config, String) {
    let note = format!(
        "score_threshold {} instead of the config's {} (the seeded model is untrained: at {} \
         almost every point would be void)",
        SEEDED_SCORE_THRESHOLD, cfg.score_threshold, cfg.score_threshold
    );
    (
        Config {
            score_threshold: SEEDED_SCORE_THRESHOLD,
            ..*cfg
        },
        note,
    )
}

/// The seeded float model of `cfg` (seed `seed`) and its int8 model
/// calibrated on `seq` (all frames, `method`), with a description for the
/// report.
pub fn seeded_models(
    cfg: &Config,
    seed: u64,
    seq: &Sequence,
    method: RangeMethod,
    threads: usize,
    progress: bool,
) -> Result<(TensorMap, TensorMap, String), String> {
    let float = fourd_quant::seeded_engine_model(cfg, seed).map_err(|e| e.to_string())?;
    let (int8, how) = calibrated_int8(cfg, &float, seq, method, threads, progress)?;
    let what =
        format!("seeded float model (seed {seed}, not trained), int8 calibrated on the same {how}");
    Ok((float, int8, what))
}

/// The int8 model of `float` calibrated on every frame of `seq` with
/// `method`, and how (for the report: "N frames (Mse ranges, ...)").
pub fn calibrated_int8(
    cfg: &Config,
    float: &TensorMap,
    seq: &Sequence,
    method: RangeMethod,
    threads: usize,
    progress: bool,
) -> Result<(TensorMap, String), String> {
    let data = CalibData {
        scans: seq.scans.clone(),
        cameras: seq.cameras.clone(),
    };
    let cams: Vec<Vec<_>> = data.cameras.iter().map(|c| camera_inputs(c)).collect();
    let clips = data.clips(&cams);
    let pb = bar(0, "calibrating int8 (f32 engine over the frames)", progress);
    // The calibration engine is planned for DEFAULT_PARTS executor parts.
    let exec = ThreadPool::new(threads.clamp(1, fourd_core::engine::DEFAULT_PARTS))
        .map_err(|e| e.to_string())?;
    let (ranges, _warnings) = fourd_quant::calibrate_engine_with(cfg, float, &clips, &exec, method)
        .map_err(|e| format!("calibrating on {}: {e}", seq.source))?;
    let (int8, fallback) =
        fourd_quant::quantise_engine_model(cfg, float, &ranges).map_err(|e| e.to_string())?;
    pb.finish_and_clear();
    let mut how = format!(
        "{} frames ({method:?} ranges, per-tensor activations, per-channel weights)",
        seq.scans.len()
    );
    if !fallback.is_empty() {
        how += &format!(
            "; {} tensors never reached by the frames got the fallback range",
            fallback.len()
        );
    }
    Ok((int8, how))
}

/// Writes the int8 predictions as `dir/NNNNNN.label` and the report as
/// `dir/report.json`; returns the paths written.
pub fn write_outputs(
    dir: &Path,
    run: &EvalRun,
    report: &serde_json::Value,
) -> Result<Vec<PathBuf>, String> {
    std::fs::create_dir_all(dir).map_err(|e| format!("creating {}: {e}", dir.display()))?;
    let mut written = Vec::new();
    for (k, labels) in run.int8_labels.iter().enumerate() {
        let p = dir.join(format!("{k:06}.label"));
        crate::labels::write_labels(&p, labels)?;
        written.push(p);
    }
    let p = dir.join("report.json");
    let text = serde_json::to_string_pretty(report).map_err(|e| e.to_string())?;
    std::fs::write(&p, text).map_err(|e| format!("writing {}: {e}", p.display()))?;
    written.push(p);
    Ok(written)
}
