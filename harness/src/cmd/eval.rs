//! `fourd eval (--semantickitti SEQ_DIR | --nuscenes DIR | --sim SEED)
//! [--model BLOB --float FLOAT] [--config C] [--frames N] [--threads N]
//! --out DIR [--json]`: the options looked up into
//! [`crate::eval::EvalOptions`], then [`crate::eval::eval`] (one sequence
//! through the f32 reference and the int8 engine; the int8 predictions go
//! to `DIR` as `NNNNNN.label` files, with `DIR/report.json`).

use std::path::PathBuf;

use super::SourceArgs;
pub use crate::eval::DEFAULT_SIM_FRAMES;
use crate::eval::{EvalOptions, EvalRun};
use crate::options::{association_by_name, config_by_name, method_by_name};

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

    /// The options with their names looked up (`--association`, the
    /// source, `--config`, `--method`).
    pub fn options(&self) -> Result<EvalOptions, String> {
        Ok(EvalOptions {
            association: association_by_name(&self.association)?,
            source: self.source.source()?,
            model: self.model.clone(),
            float: self.float.clone(),
            config: self.config.as_deref().map(config_by_name).transpose()?,
            frames: self.frames,
            threads: self.threads,
            cameras: self.cameras,
            method: method_by_name(&self.method, 99.99)?,
            per_layer: !self.no_layers,
            out: self.out.clone(),
        })
    }
}

/// Runs `fourd eval` ([`crate::eval::eval`]) and writes its folder;
/// returns the run, the report JSON and the files written.
pub fn eval(
    args: &EvalArgs,
    progress: bool,
) -> Result<(EvalRun, serde_json::Value, Vec<PathBuf>), String> {
    crate::eval::eval(&args.options()?, progress)
}

/// `fourd eval`: the table (or with `--json` the report JSON) to print.
pub fn run(args: &EvalArgs) -> Result<String, String> {
    crate::eval::eval_printout(&args.options()?, args.json)
}

/// Parses `fourd eval`'s arguments (`argv` without the program and
/// subcommand names), with clap's message on an error (what the CLI
/// prints).
pub fn parse(argv: &[&str]) -> Result<EvalArgs, String> {
    super::parse_args("eval", argv)
}
