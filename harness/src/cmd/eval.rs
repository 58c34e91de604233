//! `fourd eval (--semantickitti SEQ_DIR | --nuscenes DIR | --sim SEED)
//! [--model BLOB --float FLOAT] [--config C] [--frames N] [--threads N]
//! --out DIR [--json]`: one sequence through the f32 reference and the
//! int8 engine ([`crate::eval::run_pipeline`]); the int8 predictions go to `DIR` as
//! `NNNNNN.label` files, with `DIR/report.json`.
//!
//! Without `--model` the float model is the seeded one (seed 0, not
//! trained) and the int8 model is calibrated on the same frames (MSE
//! ranges by default); the report says so. With `--model BLOB` (a `fourd
//! calibrate` blob) the float reference must be given too (`--float`), and
//! the blob's config is used.

use std::path::{Path, PathBuf};
use std::time::Instant;

use fourd_core::config::Config;

use super::SourceArgs;
use crate::eval::sources::{
    max_cameras, read_nuscenes, read_semantickitti_with, sequence_class_set, simulate_sequence,
    Source,
};
use crate::eval::{
    run_pipeline_after, seeded_config, seeded_models, write_outputs, EvalRun, PipelineArgs,
    Sequence,
};
use crate::models::read_blob_models;
use crate::options::{association_by_name, check_threads, config_by_name, method_by_name};

/// Frames of a simulated drive when `--frames` is not given.
pub const DEFAULT_SIM_FRAMES: usize = 4;

/// Arguments of `fourd eval`.
#[derive(clap::Args, Clone, Debug)]
pub struct EvalArgs {
    /// The data (exactly one source).
    #[command(flatten)]
    pub source: SourceArgs,
    /// Int8 model blob (`fourd calibrate`); needs --float. Default: the
    /// seeded model, calibrated on the same frames.
    #[arg(long, value_name = "BLOB")]
    pub model: Option<PathBuf>,
    /// The float model (safetensors) the blob was calibrated from.
    #[arg(long, value_name = "FLOAT")]
    pub float: Option<PathBuf>,
    /// Config preset (paper, embedded, small, tiny); default embedded, or the
    /// blob's with --model.
    #[arg(long)]
    pub config: Option<String>,
    /// Frames to run (default: all of a SemanticKITTI sequence, 4
    /// simulated; a nuScenes folder holds one).
    #[arg(long)]
    pub frames: Option<usize>,
    /// Threads of the timed runs (and executor parts).
    #[arg(long, default_value_t = 2)]
    pub threads: usize,
    /// Cameras (default: 1 for --sim, the config's most for --nuscenes and
    /// --semantickitti).
    #[arg(long)]
    pub cameras: Option<usize>,
    /// Range method of the calibration without --model: minmax,
    /// percentile (99.99), entropy, mse.
    #[arg(long, default_value = "mse")]
    pub method: String,
    /// Tracklet association: tam (the learned TAM) or iou (mask IoU on the
    /// shared scan t-1, the paper's ablation baseline).
    #[arg(long, default_value = "tam")]
    pub association: String,
    /// Skip the lockstep run of both engines that gives the per-layer SQNR
    /// (about half the time; metrics, latency and labels are unchanged).
    #[arg(long)]
    pub no_layers: bool,
    /// Output folder: int8 NNNNNN.label files and report.json.
    #[arg(long)]
    pub out: PathBuf,
    /// Print the report as one JSON object instead of the table.
    #[arg(long)]
    pub json: bool,
}

impl EvalArgs {
    /// The CLI defaults with output folder `out` and no data chosen yet.
    pub fn new(out: PathBuf) -> Self {
        EvalArgs {
            source: SourceArgs::default(),
            model: None,
            float: None,
            config: None,
            frames: None,
            threads: 2,
            cameras: None,
            method: "mse".into(),
            association: "tam".into(),
            no_layers: false,
            out,
            json: false,
        }
    }
}

/// Reads the sequence of `source` for `cfg` (not yet thinned).
fn read_sequence(args: &EvalArgs, source: &Source, cfg: &Config) -> Result<Sequence, String> {
    let (w, h) = cfg.capacities.max_image;
    let image = (w as u32, h as u32);
    let max_cams = max_cameras(cfg, args.cameras)?;
    match source {
        Source::SemanticKitti(dir) => {
            let cams = args.cameras.unwrap_or(max_cams);
            read_semantickitti_with(dir, args.frames, Some(image), cams)
        }
        Source::NuScenes(dir) => {
            let mut seq = read_nuscenes(dir, image, args.cameras.unwrap_or(max_cams))?;
            if let Some(n) = args.frames.filter(|&n| n > 1) {
                seq.notes.push(format!(
                    "--frames {n}: the nuScenes folder holds one sample, ran 1 frame"
                ));
            }
            Ok(seq)
        }
        Source::Sim(seed) => {
            let cams = args.cameras.unwrap_or(max_cams.min(1));
            simulate_sequence(
                *seed,
                args.frames.unwrap_or(DEFAULT_SIM_FRAMES),
                cams,
                image,
            )
        }
    }
}

/// Runs `fourd eval` and writes its folder; returns the run, the report
/// JSON and the files written.
pub fn eval(
    args: &EvalArgs,
    progress: bool,
) -> Result<(EvalRun, serde_json::Value, Vec<PathBuf>), String> {
    if args.frames == Some(0) {
        return Err("--frames 0: run at least 1 frame".into());
    }
    check_threads(args.threads)?;
    let association = association_by_name(&args.association)?;
    let source = args.source.source()?;
    // A sequence folder's class set: sim.json's, SemanticKITTI for real.
    let folder_set = match &source {
        Source::SemanticKitti(dir) => Some(sequence_class_set(dir)?),
        _ => None,
    };
    let models = match (&args.model, &args.float) {
        (Some(b), Some(f)) => Some(read_blob_models(b, f)?),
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
    let cfg = match (&models, &args.config) {
        (Some((c, _, _)), Some(name)) => {
            let want = config_by_name(name)?.with_classes(c.classes);
            if let Some(field) = want.first_difference(c) {
                return Err(format!(
                    "--config {name}: the --model blob was built for another config ({field} \
                     differs); drop --config to use the blob's"
                ));
            }
            *c
        }
        (Some((c, _, _)), None) => *c,
        (None, name) => {
            let c = config_by_name(name.as_deref().unwrap_or("embedded"))?;
            match folder_set {
                Some(set) => c.with_classes(set),
                None => c,
            }
        }
    };
    // The seeded model runs at a lower score threshold (said in the notes).
    let (cfg, threshold_note) = match models {
        Some(_) => (cfg, None),
        None => {
            let (c, n) = seeded_config(&cfg);
            (c, Some(n))
        }
    };
    let method = method_by_name(&args.method, 99.99)?;
    let t0 = Instant::now();
    let mut seq = read_sequence(args, &source, &cfg)?;
    seq.thin_to(cfg.capacities.max_points);
    seq.notes.extend(threshold_note);
    let read_s = t0.elapsed().as_secs_f64();
    let t0 = Instant::now();
    let (float, int8, model) = match models {
        Some((_, f, q)) => {
            let what = format!(
                "--model {} (int8) with --float {}",
                args.model.as_deref().unwrap_or(Path::new("")).display(),
                args.float.as_deref().unwrap_or(Path::new("")).display()
            );
            (f, q, what)
        }
        None => seeded_models(&cfg, 0, &seq, method, args.threads, progress)?,
    };
    let calib_s = t0.elapsed().as_secs_f64();
    let run = run_pipeline_after(
        &seq,
        &PipelineArgs {
            association,
            per_layer: !args.no_layers,
            ..PipelineArgs::new(cfg, &float, &int8, model, args.threads, progress)
        },
        [
            ("read data", read_s),
            ("models (seeded + calibration)", calib_s),
        ],
    )?;
    let json = run.report.to_json();
    let written = write_outputs(&args.out, &run, &json)?;
    Ok((run, json, written))
}

/// `fourd eval`: the table (or with `--json` the report JSON) to print.
pub fn run(args: &EvalArgs) -> Result<String, String> {
    let (run, json, written) = eval(args, !args.json)?;
    if args.json {
        return serde_json::to_string_pretty(&json).map_err(|e| e.to_string());
    }
    Ok(format!(
        "{}\nwrote {} int8 .label files and report.json to {}",
        run.report.table(),
        written.len().saturating_sub(1),
        args.out.display()
    ))
}

/// Parses `fourd eval`'s arguments (`argv` without the program and
/// subcommand names), with clap's message on an error (what the CLI
/// prints).
pub fn parse(argv: &[&str]) -> Result<EvalArgs, String> {
    super::parse_args("eval", argv)
}
