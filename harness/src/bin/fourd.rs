//! The `fourd` command line.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Parser, Subcommand};
use fourd_harness::config_json::{class_set_by_name, run_config};
use fourd_harness::demo_cmd::{run_demo, DemoArgs};
use fourd_harness::eval_cmd::{run_eval, EvalArgs};
use fourd_harness::firmware_cmd::{firmware_expect, FirmwareExpectArgs};
use fourd_harness::golden::{run_golden, GoldenArgs};
use fourd_harness::metrics_cmd::{run_metrics, MetricsArgs};
use fourd_harness::quantise_cmd::{
    calibrate, config_by_name, init_model, method_by_name, CalibrateArgs,
};
use fourd_harness::sim_cmd::{run_sim, SimArgs};
use fourd_harness::trace::{run_trace, TraceArgs};

/// fourd: int8 4D-Former inference, calibration and evaluation.
#[derive(Parser)]
#[command(version, about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Write a seeded float model (safetensors) for a config.
    InitModel {
        /// Config preset: paper, embedded, small, tiny.
        #[arg(long, default_value = "embedded")]
        config: String,
        /// Seed of the deterministic initialiser.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Class set of the class head: nuscenes (default) or
        /// semantickitti.
        #[arg(long, value_name = "SET")]
        classes: Option<String>,
        /// Output file.
        #[arg(long)]
        out: PathBuf,
    },
    /// Print a config preset (paper, embedded, small, tiny); with --json in the
    /// schema train/fourd_torch/config.py reads.
    Config {
        /// Config preset: paper, embedded, small, tiny.
        name: String,
        /// Class set: nuscenes (the presets' default) or semantickitti.
        #[arg(long, value_name = "SET")]
        classes: Option<String>,
        /// Print JSON (the train/fourd_torch/configs/NAME.json schema).
        #[arg(long)]
        json: bool,
    },
    /// Calibrate a float model into the int8 model blob, with a report.
    Calibrate {
        /// Float model (safetensors, `fourd init-model` or an exporter).
        #[arg(long)]
        model: PathBuf,
        /// Config preset the model was built for.
        #[arg(long, default_value = "embedded")]
        config: String,
        /// Calibration data: a SemanticKITTI sequence folder or a nuScenes
        /// sample folder.
        #[arg(long)]
        data: PathBuf,
        /// Range method: minmax, percentile, entropy, mse.
        #[arg(long, default_value = "entropy")]
        method: String,
        /// Percentile for `--method percentile`.
        #[arg(long, default_value_t = 99.99)]
        percentile: f64,
        /// Clips (consecutive frames) to calibrate on.
        #[arg(long, default_value_t = 32)]
        clips: usize,
        /// Output blob.
        #[arg(long)]
        out: PathBuf,
        /// JSON report path.
        #[arg(long)]
        report: Option<PathBuf>,
        /// Keep the N most sensitive layers (by the sweep) in f32.
        #[arg(long)]
        keep_float: Option<usize>,
        /// Keep these layers in f32 (comma separated).
        #[arg(long, value_delimiter = ',')]
        keep_float_layers: Vec<String>,
        /// Points of the sensitivity sweep's clip (the first scan,
        /// thinned); 0 skips the sweep.
        #[arg(long, default_value_t = 4096)]
        sweep_points: usize,
        /// Include the first clip's cameras in the sweep (slower).
        #[arg(long)]
        sweep_cameras: bool,
    },
    /// The devkit panoptic / tracking metrics of predicted .label files
    /// against ground truth (PQ, SQ, RQ, PQ-dagger, mIoU, PTQ, sPTQ, PAT,
    /// TQ, LSTQ, S_assoc, S_cls, per class).
    Metrics(MetricsArgs),
    /// One sequence through the f32 reference and the int8 engine: metrics
    /// of each vs ground truth, the int8 drop, int8-vs-float agreement,
    /// per-layer SQNR, latency, arena bytes; int8 .label files and
    /// report.json in --out.
    Eval(EvalArgs),
    /// The main demo, no data or model needed: a simulated drive, the
    /// seeded model in f32 and calibrated int8, the comparison table and a
    /// report folder.
    Demo(DemoArgs),
    /// Check the current f32 / int8 paths against the committed golden
    /// results (--check), or regenerate them (--update).
    Golden(GoldenArgs),
    /// The checksum lines the Cortex-M4F smoke firmware must print for a
    /// blob (the smoke clips on the host int8 engine).
    FirmwareExpect(FirmwareExpectArgs),
    /// Write a simulated drive as a SemanticKITTI sequence folder
    /// (velodyne/, labels/, poses.txt, calib.txt, times.txt, image_N/,
    /// sim.json) that eval, calibrate and the training read.
    Sim(SimArgs),
    /// Every named layer output of the f32 engine over K steps of one
    /// source, with inputs and outputs, as safetensors (the reference
    /// trace for train/fourd_torch; train/CONTRACT.md).
    Trace(TraceArgs),
}

fn run(cli: Cli) -> Result<String, String> {
    match cli.command {
        Command::Metrics(args) => run_metrics(&args),
        Command::Eval(args) => run_eval(&args),
        Command::Demo(args) => run_demo(&args),
        Command::Golden(args) => run_golden(&args),
        Command::FirmwareExpect(args) => firmware_expect(&args),
        Command::Trace(args) => run_trace(&args),
        Command::Sim(args) => run_sim(&args, true),
        Command::InitModel {
            config,
            seed,
            classes,
            out,
        } => {
            let mut cfg = config_by_name(&config)?;
            if let Some(set) = classes {
                cfg = cfg.with_classes(class_set_by_name("--classes", &set)?);
            }
            init_model(&cfg, seed, &out)
        }
        Command::Config {
            name,
            classes,
            json,
        } => run_config(&name, classes.as_deref(), json),
        Command::Calibrate {
            model,
            config,
            data,
            method,
            percentile,
            clips,
            out,
            report,
            keep_float,
            keep_float_layers,
            sweep_points,
            sweep_cameras,
        } => {
            if clips == 0 {
                return Err("--clips must be at least 1".into());
            }
            calibrate(&CalibrateArgs {
                model: &model,
                config: config_by_name(&config)?,
                data: &data,
                method: method_by_name(&method, percentile)?,
                clips,
                out: &out,
                report,
                progress: true,
                keep_float,
                keep_float_layers,
                sweep_points,
                sweep_cameras,
            })
        }
    }
}

fn main() -> ExitCode {
    match run(Cli::parse()) {
        Ok(msg) => {
            println!("{msg}");
            ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("fourd: {e}");
            ExitCode::FAILURE
        }
    }
}
