//! The `fourd eval` run on typed options ([`EvalOptions`]): the sequence
//! read for the config, the models (a calibrated blob with its float
//! reference, or the seeded model calibrated on the same frames), then
//! [`super::run_pipeline`] and the outputs folder.
//!
//! Without a blob the float model is the seeded one (seed 0, not trained)
//! and the int8 model is calibrated on the same frames; the report says so.
//! With a blob (a `fourd calibrate` file) the float reference must be
//! given too, and the blob's config is used.

use std::path::PathBuf;
use std::time::Instant;

use fourd_core::config::Config;
use fourd_core::track::Association;
use fourd_quant::RangeMethod;

use super::sources::{
    max_cameras, read_nuscenes, read_semantickitti_with, sequence_class_set, simulate_sequence,
    Source,
};
use super::{
    run_pipeline_after, seeded_config, seeded_models, write_outputs, EvalRun, PipelineArgs,
    Sequence,
};
use crate::data::DriveRead;
use crate::models::read_blob_models;
use crate::options::check_threads;

/// Frames of a simulated drive when `--frames` is not given.
pub const DEFAULT_SIM_FRAMES: usize = 4;

/// What `fourd eval` runs, its option names already looked up.
#[derive(Clone, Debug)]
pub struct EvalOptions {
    /// The data.
    pub source: Source,
    /// `--model BLOB`: the int8 blob (`fourd calibrate`). Default: the
    /// seeded model, calibrated on the same frames.
    pub model: Option<PathBuf>,
    /// `--float FLOAT`: the float model the blob was calibrated from.
    pub float: Option<PathBuf>,
    /// `--config`: the preset; default embedded, or the blob's.
    pub config: Option<Config>,
    /// Frames to run (default: all of a SemanticKITTI sequence,
    /// [`DEFAULT_SIM_FRAMES`] simulated; a nuScenes folder holds one).
    pub frames: Option<usize>,
    /// Threads of the timed runs (and executor parts).
    pub threads: usize,
    /// Cameras (default: 1 simulated, the config's most otherwise).
    pub cameras: Option<usize>,
    /// Range method of the calibration without a blob.
    pub method: RangeMethod,
    /// Tracklet association.
    pub association: Association,
    /// Run the lockstep of both engines for the per-layer SQNR.
    pub per_layer: bool,
    /// Output folder: int8 NNNNNN.label files and report.json.
    pub out: PathBuf,
}

/// Reads the sequence of `source` for `cfg` (not yet thinned).
fn read_sequence(o: &EvalOptions, cfg: &Config) -> Result<Sequence, String> {
    let (w, h) = cfg.capacities.max_image;
    let image = (w as u32, h as u32);
    let max_cams = max_cameras(cfg, o.cameras)?;
    match &o.source {
        Source::SemanticKitti(dir) => {
            let what = DriveRead {
                frames: o.frames,
                image: Some(image),
                max_cameras: o.cameras.unwrap_or(max_cams),
            };
            read_semantickitti_with(dir, what)
        }
        Source::NuScenes(dir) => {
            let mut seq = read_nuscenes(dir, image, o.cameras.unwrap_or(max_cams))?;
            if let Some(n) = o.frames.filter(|&n| n > 1) {
                seq.notes.push(format!(
                    "--frames {n}: the nuScenes folder holds one sample, ran 1 frame"
                ));
            }
            Ok(seq)
        }
        Source::Sim(seed) => {
            let cams = o.cameras.unwrap_or(max_cams.min(1));
            simulate_sequence(*seed, o.frames.unwrap_or(DEFAULT_SIM_FRAMES), cams, image)
        }
    }
}

/// The config the run uses: the blob's (which `--config` must match), or
/// the preset (default embedded) with the sequence folder's class set.
fn run_config(
    o: &EvalOptions,
    blob: Option<&Config>,
    folder_set: Option<fourd_core::config::ClassSet>,
) -> Result<Config, String> {
    Ok(match (blob, &o.config) {
        (Some(c), Some(preset)) => {
            let want = preset.with_classes(c.classes);
            if let Some(field) = want.first_difference(c) {
                return Err(format!(
                    "--config {}: the --model blob was built for another config ({field} \
                     differs); drop --config to use the blob's",
                    preset.name
                ));
            }
            *c
        }
        (Some(c), None) => *c,
        (None, preset) => {
            let c = preset.unwrap_or_else(Config::embedded);
            match folder_set {
                Some(set) => c.with_classes(set),
                None => c,
            }
        }
    })
}

/// Runs `fourd eval` and writes its folder; returns the run, the report
/// JSON and the files written.
pub fn eval(
    o: &EvalOptions,
    progress: bool,
) -> Result<(EvalRun, serde_json::Value, Vec<PathBuf>), String> {
    if o.frames == Some(0) {
        return Err("--frames 0: run at least 1 frame".into());
    }
    check_threads(o.threads)?;
    // A sequence folder's class set: sim.json's, SemanticKITTI for real.
    let folder_set = match &o.source {
        Source::SemanticKitti(dir) => Some(sequence_class_set(dir)?),
        _ => None,
    };
    let models = match (&o.model, &o.float) {
        (Some(b), Some(f)) => Some((read_blob_models(b, f)?, b, f)),
        (Some(_), None) => {
            return Err(
                "--model BLOB holds only the int8 model: give the float reference it was \
                 calibrated from too, --float float.safetensors"
                    .into(),
            )
        }
        (None, Some(_)) => {
            return Err(
                "--float needs --model BLOB (without both, the seeded model is used)".into(),
            )
        }
        (None, None) => None,
    };
    let cfg = run_config(o, models.as_ref().map(|((c, _, _), _, _)| c), folder_set)?;
    // The seeded model runs at a lower score threshold (said in the notes).
    let (cfg, threshold_note) = match models {
        Some(_) => (cfg, None),
        None => {
            let (c, n) = seeded_config(&cfg);
            (c, Some(n))
        }
    };
    let t0 = Instant::now();
    let mut seq = read_sequence(o, &cfg)?;
    seq.thin_to(cfg.capacities.max_points);
    seq.notes.extend(threshold_note);
    let read_s = t0.elapsed().as_secs_f64();
    let t0 = Instant::now();
    let (float, int8, model) = match models {
        Some(((_, f, q), b, fp)) => {
            let what = format!(
                "--model {} (int8) with --float {}",
                b.display(),
                fp.display()
            );
            (f, q, what)
        }
        None => seeded_models(&cfg, 0, &seq, o.method, o.threads, progress)?,
    };
    let calib_s = t0.elapsed().as_secs_f64();
    let run = run_pipeline_after(
        &seq,
        &PipelineArgs {
            association: o.association,
            per_layer: o.per_layer,
            ..PipelineArgs::new(cfg, &float, &int8, model, o.threads, progress)
        },
        [
            ("read data", read_s),
            ("models (seeded + calibration)", calib_s),
        ],
    )?;
    let json = run.report.to_json();
    let written = write_outputs(&o.out, &run, &json)?;
    Ok((run, json, written))
}

/// [`eval`], then what `fourd eval` prints: the table and what was
/// written (with a progress bar), or with `json` the report JSON alone.
pub fn eval_printout(o: &EvalOptions, json: bool) -> Result<String, String> {
    let (run, report, written) = eval(o, !json)?;
    if json {
        return serde_json::to_string_pretty(&report).map_err(|e| e.to_string());
    }
    Ok(format!(
        "{}\nwrote {} int8 .label files and report.json to {}",
        run.report.table(),
        written.len().saturating_sub(1),
        o.out.display()
    ))
}
