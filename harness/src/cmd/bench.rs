//! `fourd bench [--config C] [--model FLOAT | --blob BLOB] [--data DIR |
//! --sim SEED] [--precision int8|f32] [--threads N] [--runs R] [--warmup W]
//! [--json] [--kernels]`: the options looked up into
//! [`crate::bench::ClipOptions`] or [`crate::bench::KernelOptions`], then
//! [`crate::bench::bench_clip`] or [`crate::bench::bench_kernels`], printed
//! as a table or one JSON object ([`crate::bench::report`]).

use std::path::PathBuf;

use crate::bench::{
    bench_clip, bench_kernels, clip::precision_by_name, isa_by_name, machine_info, report,
    ClipOptions, ClipSource, KernelOptions, ModelSource,
};
use crate::options::config_by_name;

/// Arguments of `fourd bench`.
#[derive(clap::Args, Clone, Debug)]
pub struct BenchArgs {
    /// Config preset: paper, embedded, small, tiny (default: the model
    /// file's or blob's, else embedded).
    #[arg(long)]
    pub config: Option<String>,
    /// Float model (safetensors); int8 runs it calibrated on the bench
    /// clip. Default: the config's seeded model (--seed).
    #[arg(long, value_name = "FLOAT", conflicts_with = "blob")]
    pub model: Option<PathBuf>,
    /// Int8 model blob (`fourd calibrate`) for --precision int8.
    #[arg(long, value_name = "BLOB")]
    pub blob: Option<PathBuf>,
    /// Seed of the seeded model (without --model or --blob).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// The clip: a nuScenes sample folder (calib.json), a SemanticKITTI
    /// sequence folder (its first two scans) or the shared data folder (its
    /// nuscenes/); with --kernels, where SemanticKITTI scan 0 is. Default:
    /// $FOURD_DATA or ../shared/data.
    #[arg(long, value_name = "DIR", conflicts_with = "sim")]
    pub data: Option<PathBuf>,
    /// The clip: frame 1 (with frame 0) of a simulated drive from this
    /// seed.
    #[arg(long, value_name = "SEED")]
    pub sim: Option<u64>,
    /// Engine precision: int8 or f32.
    #[arg(long, default_value = "int8")]
    pub precision: String,
    /// Cameras of the clip, as RGB (default 1: CAM_FRONT).
    #[arg(long, value_name = "C")]
    pub cameras: Option<usize>,
    /// Threads of the persistent pool (default 2; with --kernels, each
    /// shape on 1 and on 2).
    #[arg(long, value_name = "N")]
    pub threads: Option<usize>,
    /// The kernels' instruction set: scalar, avx2, avxvnni, avx512, neon,
    /// neon-dot, or native (the best this CPU has).
    #[arg(long, default_value = "native")]
    pub isa: String,
    /// Timed runs (kernel calls with --kernels).
    #[arg(long, value_name = "R", default_value_t = 10)]
    pub runs: usize,
    /// Untimed runs before the timed ones.
    #[arg(long, value_name = "W", default_value_t = 1)]
    pub warmup: usize,
    /// Observed runs of the per-layer profile (after the timed runs).
    #[arg(long, value_name = "P", default_value_t = 3)]
    pub profile_runs: usize,
    /// Time the standard kernel shapes instead of a clip: linear
    /// 65536x128x128, subm k3 on SemanticKITTI scan 0 at 32 and 64
    /// channels, conv2d 3x3 64->64 at 120x214, attention 100 x 16384 keys;
    /// int8 and f32.
    #[arg(long, conflicts_with_all = ["model", "blob", "sim", "config", "cameras"])]
    pub kernels: bool,
    /// Scale of the --kernels shapes in (0, 1] (for tests).
    #[arg(long, value_name = "F", default_value_t = 1.0, hide = true)]
    pub kernel_scale: f64,
    /// Print one JSON object (every figure, the machine) instead of the
    /// table.
    #[arg(long)]
    pub json: bool,
}

impl BenchArgs {
    /// The whole-clip options, names looked up.
    pub fn clip_options(&self) -> Result<ClipOptions, String> {
        let model = match (&self.model, &self.blob) {
            (Some(m), _) => ModelSource::Float(m.clone()),
            (None, Some(b)) => ModelSource::Blob(b.clone()),
            (None, None) => ModelSource::Seeded(self.seed),
        };
        let source = match (&self.data, self.sim) {
            (Some(d), _) => ClipSource::Data(d.clone()),
            (None, Some(s)) => ClipSource::Sim(s),
            (None, None) => ClipSource::Default,
        };
        Ok(ClipOptions {
            config: self
                .config
                .as_deref()
                .map(|c| config_by_name(c).map_err(|e| format!("--config: {e}")))
                .transpose()?,
            model,
            source,
            precision: precision_by_name(&self.precision)?,
            threads: self.threads.unwrap_or(2),
            isa: isa_by_name(&self.isa)?,
            runs: self.runs,
            warmup: self.warmup,
            profile_runs: self.profile_runs,
            cameras: self.cameras,
        })
    }

    /// The `--kernels` options.
    pub fn kernel_options(&self) -> Result<KernelOptions, String> {
        Ok(KernelOptions {
            threads: self.threads.map_or(vec![1, 2], |n| vec![n]),
            isa: isa_by_name(&self.isa)?,
            runs: self.runs,
            warmup: self.warmup,
            scale: self.kernel_scale,
            data: self.data.clone(),
        })
    }
}

/// `fourd bench`: the JSON object with `--json`, else the table (with
/// progress bars while it runs).
pub fn bench_json(args: &BenchArgs, progress: bool) -> Result<serde_json::Value, String> {
    Ok(bench_printout(args, progress)?.0)
}

/// The JSON and the table of a run.
fn bench_printout(args: &BenchArgs, progress: bool) -> Result<(serde_json::Value, String), String> {
    if args.kernels {
        let o = args.kernel_options()?;
        let r = bench_kernels(&o, progress)?;
        let m = machine_info(o.threads.clone(), o.isa);
        Ok((
            report::to_json("kernels", &r, &m)?,
            report::kernel_table(&r, &m),
        ))
    } else {
        let o = args.clip_options()?;
        let r = bench_clip(&o, progress)?;
        let m = machine_info(vec![o.threads], o.isa);
        Ok((report::to_json("clip", &r, &m)?, report::clip_table(&r, &m)))
    }
}

/// `fourd bench`: what to print.
pub fn run(args: &BenchArgs) -> Result<String, String> {
    let (json, table) = bench_printout(args, !args.json)?;
    if args.json {
        serde_json::to_string_pretty(&json).map_err(|e| e.to_string())
    } else {
        Ok(table)
    }
}

/// Parses `fourd bench`'s arguments (`argv` without the program and
/// subcommand names), with clap's message on an error (what the CLI
/// prints).
pub fn parse(argv: &[&str]) -> Result<BenchArgs, String> {
    super::parse_args("bench", argv)
}
