//! `fourd trace (--sim SEED | --semantickitti SEQ_DIR | --nuscenes DIR)
//! [--model FLOAT.safetensors | --seed S] [--config NAME] [--classes SET]
//! [--frames K] [--max-points N] [--cameras C] [--score-threshold X]
//! [--inputs-only] --out T.safetensors`: the reference trace of the f32
//! engine ([`crate::trace`] has the file's layout): the options looked up
//! into [`TraceOptions`], then [`crate::trace::trace_to_file`].

use std::path::PathBuf;

use super::SourceArgs;
use crate::options::{class_set_by_name, config_by_name};
use crate::trace::{TraceInputs, TraceOptions};

/// Arguments of `fourd trace`.
#[derive(clap::Args, Clone, Debug)]
pub struct TraceArgs {
    /// The source (exactly one).
    #[command(flatten)]
    pub source: SourceArgs,
    /// Float model (safetensors). Default: the seeded model of --config
    /// with --seed.
    #[arg(long, value_name = "FILE")]
    pub model: Option<PathBuf>,
    /// Seed of the seeded model (without --model).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Config preset: paper, embedded, small, tiny.
    #[arg(long, default_value = "embedded")]
    pub config: String,
    /// Class set: nuscenes or semantickitti (default: semantickitti for
    /// --semantickitti, else nuscenes).
    #[arg(long, value_name = "SET")]
    pub classes: Option<String>,
    /// Steps (consecutive frames); default 2 (1 for --nuscenes).
    #[arg(long, value_name = "K")]
    pub frames: Option<usize>,
    /// Thin every scan evenly to at most this many points (default: the
    /// config's max_points).
    #[arg(long, value_name = "N")]
    pub max_points: Option<usize>,
    /// Cameras (default: the config's most; for --semantickitti, the
    /// folder's image_N cameras up to that).
    #[arg(long, value_name = "C")]
    pub cameras: Option<usize>,
    /// Panoptic score threshold (default 0.05, what eval uses for the
    /// seeded model: an untrained model would predict void everywhere at
    /// the configs' 0.3; give 0.3 for a trained model).
    #[arg(long, value_name = "X")]
    pub score_threshold: Option<f32>,
    /// Write only the step inputs (points, poses, times, cameras): no
    /// engine run, no layers, no outputs (golden inputs for PyTorch).
    #[arg(long)]
    pub inputs_only: bool,
    /// Output trace file (safetensors).
    #[arg(long, value_name = "FILE")]
    pub out: PathBuf,
}

impl TraceArgs {
    /// The CLI defaults with output `out` and no source chosen yet.
    pub fn new(out: PathBuf) -> Self {
        TraceArgs {
            source: SourceArgs::default(),
            model: None,
            seed: 0,
            config: "embedded".into(),
            classes: None,
            frames: None,
            max_points: None,
            cameras: None,
            score_threshold: None,
            inputs_only: false,
            out,
        }
    }

    /// The options with their names looked up (the source, `--config`,
    /// `--classes`).
    pub fn options(&self) -> Result<TraceOptions, String> {
        Ok(TraceOptions {
            source: self.source.source()?,
            config: config_by_name(&self.config)?,
            classes: self
                .classes
                .as_deref()
                .map(|name| class_set_by_name("--classes", name))
                .transpose()?,
            model: self.model.clone(),
            seed: self.seed,
            frames: self.frames,
            max_points: self.max_points,
            cameras: self.cameras,
            score_threshold: self.score_threshold,
            inputs_only: self.inputs_only,
            out: self.out.clone(),
        })
    }
}

/// Reads the config, the model and the sequence `args` name
/// ([`crate::trace::trace_inputs`]).
pub fn trace_inputs(args: &TraceArgs) -> Result<TraceInputs, String> {
    crate::trace::trace_inputs(&args.options()?)
}

/// `fourd trace`: reads the inputs, records the trace, writes `--out`;
/// returns the summary line.
pub fn run(args: &TraceArgs) -> Result<String, String> {
    crate::trace::trace_to_file(&args.options()?)
}

/// Parses `fourd trace`'s arguments (`argv` without the program and
/// subcommand names), with clap's message on an error (what the CLI
/// prints).
pub fn parse(argv: &[&str]) -> Result<TraceArgs, String> {
    super::parse_args("trace", argv)
}
