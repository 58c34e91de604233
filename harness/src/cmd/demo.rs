//! `fourd demo [--json] [--out DIR] [--frames N] [--seed S] [--model FILE |
//! --seeded [--config C]] [--calib-seed S] [--calib-frames N] [--points N]
//! [--threads N]`: the options looked up into [`DemoOptions`], then
//! [`crate::demo::demo`] (the README's main command, needing no data).

use std::path::PathBuf;

pub use crate::demo::{
    Demo, DEFAULT_CALIB_FRAMES, DEFAULT_CALIB_SEED, DEFAULT_FRAMES, DEFAULT_POINTS, DEFAULT_SEED,
};
use crate::demo::{DemoModel, DemoOptions};
use crate::models::shipped_model_path;
use crate::options::config_by_name;

/// Arguments of `fourd demo`.
#[derive(clap::Args, Clone, Debug)]
pub struct DemoArgs {
    /// Print the report as one JSON object (nothing else on stdout).
    #[arg(long)]
    pub json: bool,
    /// Report folder.
    #[arg(long, default_value = "out/demo")]
    pub out: PathBuf,
    /// Frames of the simulated drive.
    #[arg(long, default_value_t = DEFAULT_FRAMES)]
    pub frames: usize,
    /// Seed of the simulated drive (default: a seed the shipped model never
    /// saw).
    #[arg(long, default_value_t = DEFAULT_SEED)]
    pub seed: u64,
    /// Float model (safetensors, `python -m fourd_torch.export`); its config
    /// is the one its metadata names. Default: the shipped
    /// models/small.safetensors.
    #[arg(long, conflicts_with = "seeded")]
    pub model: Option<PathBuf>,
    /// Use the seeded, untrained model of --config instead of a trained one
    /// (score threshold lowered so that not every point is void).
    #[arg(long)]
    pub seeded: bool,
    /// Config preset of the seeded model: paper, embedded, small, tiny.
    #[arg(long, requires = "seeded", default_value = "embedded")]
    pub config: String,
    /// Seed of the simulated drive the int8 model is calibrated on.
    #[arg(long, default_value_t = DEFAULT_CALIB_SEED)]
    pub calib_seed: u64,
    /// Frames of the calibration drive.
    #[arg(long, default_value_t = DEFAULT_CALIB_FRAMES)]
    pub calib_frames: usize,
    /// Points per scan: sweeps are thinned evenly to at most this many
    /// (and to the config's capacity).
    #[arg(long, default_value_t = DEFAULT_POINTS)]
    pub points: usize,
    /// Threads.
    #[arg(long, default_value_t = 2)]
    pub threads: usize,
}

impl DemoArgs {
    /// The options with the model looked up (`--seeded --config`, or
    /// `--model`, default the shipped model).
    pub fn options(&self) -> Result<DemoOptions, String> {
        let model = if self.seeded {
            DemoModel::Seeded(Box::new(config_by_name(&self.config)?))
        } else {
            DemoModel::Trained(self.model.clone().unwrap_or_else(shipped_model_path))
        };
        Ok(DemoOptions {
            out: self.out.clone(),
            frames: self.frames,
            seed: self.seed,
            model,
            calib_seed: self.calib_seed,
            calib_frames: self.calib_frames,
            points: self.points,
            threads: self.threads,
        })
    }
}

impl Default for DemoArgs {
    /// The CLI defaults.
    fn default() -> Self {
        DemoArgs {
            json: false,
            out: PathBuf::from("out/demo"),
            frames: DEFAULT_FRAMES,
            seed: DEFAULT_SEED,
            model: None,
            seeded: false,
            config: "embedded".into(),
            calib_seed: DEFAULT_CALIB_SEED,
            calib_frames: DEFAULT_CALIB_FRAMES,
            points: DEFAULT_POINTS,
            threads: 2,
        }
    }
}

/// Runs the demo ([`crate::demo::demo`]) and writes its folder.
pub fn demo(args: &DemoArgs, progress: bool) -> Result<Demo, String> {
    crate::demo::demo(&args.options()?, progress)
}

/// `fourd demo`: the table and what was written (or with `--json` the
/// report JSON alone).
pub fn run(args: &DemoArgs) -> Result<String, String> {
    crate::demo::demo_printout(&args.options()?, args.json)
}

/// Parses `fourd demo`'s arguments (`argv` without the program and
/// subcommand names), with clap's message on an error (what the CLI
/// prints).
pub fn parse(argv: &[&str]) -> Result<DemoArgs, String> {
    super::parse_args("demo", argv)
}
