//! `fourd bench`: what TFLite's `benchmark_model` is for TFLite. Two modes:
//!
//! - whole clip ([`clip`]): one `Engine::step` of a clip (the nuScenes
//!   sample with CAM_FRONT, a SemanticKITTI pair of scans, or a simulated
//!   clip), warm-up runs, then timed runs: p50 / p90 / max latency, GMAC/s
//!   from the step's counted MACs ([`profile`]), a per-layer and per-op time
//!   profile from the engine's observer hook, the arena bytes;
//! - kernels ([`kernels`]): the standard shapes through fourd-core's public
//!   kernel APIs on 1 and 2 threads, median time and GMAC/s per shape.
//!
//! Every executor of a bench is built by [`bench_pool`], so the kernels
//! the bench runs are chosen in one place. [`report`] renders the table;
//! the JSON is what the two modes return, with [`machine_info`] added.

pub mod clip;
pub mod kernels;
pub mod profile;
pub mod report;

use fourd_core::isa::{Isa, IsaKind};
use fourd_threads::ThreadPool;
use serde::Serialize;

pub use clip::{bench_clip, ClipBench, ClipOptions, ClipSource, ModelSource};
pub use kernels::{bench_kernels, KernelBench, KernelOptions};

/// The ISA named on the command line (`--isa`): a kernel set by its
/// [`IsaKind::name`], or `native` for the best this CPU has.
///
/// Errors name the flag: an unknown name (listing the known ones) or an
/// ISA this CPU lacks.
pub fn isa_by_name(name: &str) -> Result<Isa, String> {
    if name == "native" {
        return Ok(Isa::detect());
    }
    let known: Vec<&str> = IsaKind::ALL.iter().map(|k| k.name()).collect();
    let kind = IsaKind::parse(name).ok_or_else(|| {
        format!(
            "--isa: unknown ISA {name:?} (known: {}, native)",
            known.join(", ")
        )
    })?;
    Isa::available(kind).ok_or_else(|| format!("--isa: this CPU has no {name}"))
}

/// The executor of every bench run: the shared persistent pool of
/// `threads` threads (the caller and `threads - 1` workers) whose kernels
/// run on `isa`.
pub fn bench_pool(threads: usize, isa: Isa) -> Result<ThreadPool, String> {
    crate::options::check_threads(threads)?;
    Ok(ThreadPool::new(threads)
        .map_err(|e| e.to_string())?
        .with_isa(isa))
}

/// Sorted-sample statistics of run times in milliseconds (nearest-rank
/// percentiles, so `p50 <= p90 <= max` always holds).
#[derive(Clone, Debug, Serialize)]
pub struct Latency {
    /// Every timed run in order.
    pub runs_ms: Vec<f64>,
    /// Fastest run.
    pub min: f64,
    /// Median (nearest rank).
    pub p50: f64,
    /// 90th percentile (nearest rank).
    pub p90: f64,
    /// Slowest run.
    pub max: f64,
    /// Mean.
    pub mean: f64,
}

impl Latency {
    /// The statistics of `runs_ms` (at least one run).
    pub fn of(runs_ms: Vec<f64>) -> Result<Self, String> {
        let mut s = runs_ms.clone();
        s.sort_by(f64::total_cmp);
        let rank = |p: f64| {
            // Nearest rank: the smallest value with at least p of the runs
            // at or below it.
            let k = (p * s.len() as f64).ceil() as usize;
            s.get(k.saturating_sub(1)).copied()
        };
        let (Some(&min), Some(&max), Some(p50), Some(p90)) =
            (s.first(), s.last(), rank(0.5), rank(0.9))
        else {
            return Err("no timed runs".into());
        };
        let mean = s.iter().sum::<f64>() / s.len() as f64;
        Ok(Latency {
            runs_ms,
            min,
            p50,
            p90,
            max,
            mean,
        })
    }
}

/// GMAC/s of `macs` multiply-accumulates in `ms` milliseconds (0 for no
/// time).
pub fn gmacs_per_s(macs: u64, ms: f64) -> f64 {
    if ms > 0.0 {
        macs as f64 / (ms * 1e6)
    } else {
        0.0
    }
}

/// The machine a bench ran on, for the JSON.
#[derive(Clone, Debug, Serialize)]
pub struct MachineInfo {
    /// `model name` of /proc/cpuinfo (`null` where there is none).
    pub cpu: Option<String>,
    /// Logical CPUs the OS reports.
    pub logical_cpus: usize,
    /// The SIMD features of interest /proc/cpuinfo lists (avx2,
    /// avx512f, avx512_vnni, avx_vnni, amx_int8, asimddp, ...).
    pub cpu_features: Vec<String>,
    /// The kernels' instruction set (`--isa`, [`IsaKind::name`]).
    pub isa: &'static str,
    /// Threads of the bench's executors.
    pub threads: Vec<usize>,
    /// Target architecture of this build.
    pub arch: &'static str,
    /// UTC date of the run, `YYYY-MM-DD`.
    pub date: String,
    /// UTC time of the run, seconds since the Unix epoch.
    pub unix_time: u64,
}

/// The machine's CPU, features and the date, with the bench's `threads`
/// and `isa`.
pub fn machine_info(threads: Vec<usize>, isa: Isa) -> MachineInfo {
    let cpuinfo = std::fs::read_to_string("/proc/cpuinfo").unwrap_or_default();
    let field = |key: &str| {
        cpuinfo.lines().find_map(|l| {
            let (k, v) = l.split_once(':')?;
            (k.trim() == key).then(|| v.trim().to_string())
        })
    };
    let flags = field("flags").or_else(|| field("Features"));
    let wanted = [
        "avx2",
        "fma",
        "avx512f",
        "avx512bw",
        "avx512_vnni",
        "avx_vnni",
        "amx_int8",
        "amx_tile",
        "asimd",
        "asimddp",
        "i8mm",
    ];
    let cpu_features = flags
        .map(|f| {
            f.split_whitespace()
                .filter(|x| wanted.contains(x))
                .map(String::from)
                .collect()
        })
        .unwrap_or_default();
    let unix_time = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_secs());
    MachineInfo {
        cpu: field("model name"),
        logical_cpus: std::thread::available_parallelism().map_or(1, usize::from),
        cpu_features,
        isa: isa.name(),
        threads,
        arch: std::env::consts::ARCH,
        date: civil_date(unix_time),
        unix_time,
    }
}

/// `YYYY-MM-DD` (UTC) of `unix` seconds (Howard Hinnant's days-to-civil).
pub fn civil_date(unix: u64) -> String {
    let z = (unix / 86_400) as i64 + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let m = if mp < 10 { mp + 3 } else { mp - 9 };
    let y = yoe + era * 400 + i64::from(m <= 2);
    format!("{y:04}-{m:02}-{d:02}")
}

/// The shared data folder the bench reads by default: `$FOURD_DATA`, else
/// `../shared/data` beside the repository this binary was built from.
pub fn default_data_dir() -> std::path::PathBuf {
    match std::env::var_os("FOURD_DATA") {
        Some(p) => std::path::PathBuf::from(p),
        None => crate::models::repo_file("../shared/data"),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn percentiles_are_nearest_rank() {
        let l = Latency::of((1..=10).rev().map(f64::from).collect()).unwrap();
        assert_eq!((l.min, l.p50, l.p90, l.max), (1.0, 5.0, 9.0, 10.0));
        let one = Latency::of(vec![3.0]).unwrap();
        assert_eq!((one.p50, one.p90, one.max), (3.0, 3.0, 3.0));
        assert!(Latency::of(Vec::new()).is_err());
    }

    #[test]
    fn civil_dates() {
        assert_eq!(civil_date(0), "1970-01-01");
        assert_eq!(civil_date(951_782_400), "2000-02-29");
        assert_eq!(civil_date(1_798_156_800), "2026-12-25");
    }
}
