//! The `fourd` subcommands, one file each: the subcommand's clap `Args`
//! (every option with its help text) and `run`, which turns the options
//! into a call of the library function doing the work and returns what to
//! print. Errors are `String`s naming the option or file and what is
//! wrong; `bin/fourd.rs` prints them after `fourd: `.
//!
//! Library modules never import `cmd`; `cmd` sits on top of them.

pub mod bench;
pub mod calibrate;
pub mod config;
pub mod demo;
pub mod eval;
pub mod firmware_expect;
pub mod golden;
pub mod init_model;
pub mod metrics;
pub mod sim;
pub mod trace;

use clap::{Parser, Subcommand};

/// fourd: int8 4D-Former inference, calibration and evaluation.
#[derive(Parser, Debug)]
#[command(name = "fourd", version, about)]
pub struct Cli {
    /// The subcommand.
    #[command(subcommand)]
    pub command: Command,
}

/// The subcommands (each's doc line is its `fourd --help` entry).
#[derive(Subcommand, Debug)]
pub enum Command {
    /// Write a seeded float model (safetensors) for a config.
    InitModel(init_model::InitModelArgs),
    /// Print a config preset (paper, embedded, small, tiny); with --json in the
    /// schema train/fourd_torch/config.py reads.
    Config(config::ConfigArgs),
    /// Calibrate a float model into the int8 model blob, with a report.
    Calibrate(calibrate::CalibrateArgs),
    /// The devkit panoptic / tracking metrics of predicted .label files
    /// against ground truth (PQ, SQ, RQ, PQ-dagger, mIoU, PTQ, sPTQ, PAT,
    /// TQ, LSTQ, S_assoc, S_cls, per class).
    Metrics(metrics::MetricsArgs),
    /// One sequence through the f32 reference and the int8 engine: metrics
    /// of each vs ground truth, the int8 drop, int8-vs-float agreement,
    /// per-layer SQNR, latency, arena bytes; int8 .label files and
    /// report.json in --out.
    Eval(eval::EvalArgs),
    /// The main demo, no data or model needed: a simulated drive, the
    /// seeded model in f32 and calibrated int8, the comparison table and a
    /// report folder.
    Demo(demo::DemoArgs),
    /// Check the current f32 / int8 paths against the committed golden
    /// results (--check), or regenerate them (--update).
    Golden(golden::GoldenArgs),
    /// The checksum lines the Cortex-M4F smoke firmware must print for a
    /// blob (the smoke clips on the host int8 engine).
    FirmwareExpect(firmware_expect::FirmwareExpectArgs),
    /// Write a simulated drive as a SemanticKITTI sequence folder
    /// (velodyne/, labels/, poses.txt, calib.txt, times.txt, image_N/,
    /// sim.json) that eval, calibrate and the training read.
    Sim(sim::SimArgs),
    /// Every named layer output of the f32 engine over K steps of one
    /// source, with inputs and outputs, as safetensors (the reference
    /// trace for train/fourd_torch; train/CONTRACT.md).
    Trace(trace::TraceArgs),
    /// Latency (p50 / p90 / max), GMAC/s, a per-layer and per-op profile
    /// and the arena of one whole clip; with --kernels, the standard kernel
    /// shapes on 1 and 2 threads.
    Bench(bench::BenchArgs),
}

/// Parses one subcommand's arguments `A` (`argv` without the program and
/// subcommand names) as `fourd NAME` would, with clap's message on an
/// error (what the CLI prints).
pub fn parse_args<A: clap::Args>(name: &str, argv: &[&str]) -> Result<A, String> {
    #[derive(Parser)]
    struct P<A: clap::Args> {
        #[command(flatten)]
        args: A,
    }
    let bin = format!("fourd {name}");
    P::<A>::try_parse_from(std::iter::once(bin.as_str()).chain(argv.iter().copied()))
        .map(|p| p.args)
        .map_err(|e| e.to_string())
}

/// The data options of `fourd eval` and `fourd trace`: exactly one source.
#[derive(clap::Args, Clone, Debug, Default)]
#[command(group(
    clap::ArgGroup::new("source").required(true).args(["semantickitti", "nuscenes", "sim"])
))]
pub struct SourceArgs {
    /// SemanticKITTI sequence folder (velodyne/, calib.txt, poses.txt,
    /// times.txt; labels/ for ground truth; image_N/ cameras), real or
    /// written by `fourd sim` (its sim.json gives the class set).
    #[arg(long, value_name = "SEQ_DIR")]
    pub semantickitti: Option<std::path::PathBuf>,
    /// nuScenes sample folder (calib.json, samples/): one frame, no
    /// per-point ground truth.
    #[arg(long, value_name = "DIR")]
    pub nuscenes: Option<std::path::PathBuf>,
    /// A simulated drive from this seed (with ground truth).
    #[arg(long, value_name = "SEED")]
    pub sim: Option<u64>,
}

impl SourceArgs {
    /// The source chosen, or the error asking for exactly one.
    pub fn source(&self) -> Result<crate::eval::sources::Source, String> {
        crate::eval::sources::Source::from_options(
            self.semantickitti.as_deref(),
            self.nuscenes.as_deref(),
            self.sim,
        )
    }
}
