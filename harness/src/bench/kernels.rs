//! `fourd bench --kernels`: the standard shapes through fourd-core's
//! public kernel APIs, int8 and f32, each on every thread count asked
//! (default 1 and 2), random weights and inputs from fixed seeds:
//!
//! - linear 65536 rows x 128 -> 128, ReLU;
//! - subm k3 sparse conv on SemanticKITTI scan 0 voxelised as the engine
//!   does (the `embedded` config's point preparation and LiDAR geometry:
//!   0.1 m voxels within 80 m), 32 -> 32 and 64 -> 64; MACs = the kernel
//!   map's real pairs x c_in x c_out;
//! - conv2d 3x3 s1 p1, 120 x 214 x 64 -> 64 (padded taps counted);
//! - attention, 100 queries x 16384 keys, D and heads of the `embedded`
//!   config, with the soft mask term; MACs = 2 x queries x keys x D.
//!
//! Per shape and thread count: warm-up calls, then the timed calls; the
//! median and GMAC/s at the median. The hidden `--kernel-scale F` shrinks
//! every shape (rows, image rows, keys, scan points) for the tests.

use std::path::{Path, PathBuf};
use std::time::Instant;

use fourd_core::arena::Arena;
use fourd_core::config::Config;
use fourd_core::engine::points::prepare_points;
use fourd_core::engine::{Clip, Scan, POINT_FEATURES};
use fourd_core::fixedpoint::{Activation, QuantParams, Requant};
use fourd_core::graph::lidar::{lidar_geometry_bytes, LidarGeometry};
use fourd_core::kernels::attention::{
    attention_f32, attention_f32_scratch_bytes, attention_i8, attention_scratch_bytes,
    AttentionConfig, AttentionI8, AttentionInputs, AttentionQuant,
};
use fourd_core::kernels::conv2d::{Conv2dF32, Conv2dI8, Conv2dI8Config, Conv2dShape};
use fourd_core::kernels::epilogue::{ActI8, I8LayerConfig};
use fourd_core::kernels::linear::{linear_f32, linear_i8, LinearF32, LinearI8, LinearI8Config};
use fourd_core::kernels::sparse::conv::{
    sparse_conv_f32, sparse_conv_f32_scratch_bytes, sparse_conv_i8, sparse_conv_i8_scratch_bytes,
    SparseConvF32, SparseConvI8, SparseConvI8Config,
};
use fourd_threads::ThreadPool;
use serde::Serialize;

use super::{bench_pool, gmacs_per_s, Latency};
use crate::options::bar;
use crate::sim::rng::SplitMix64;

/// What `--kernels` runs.
#[derive(Clone, Debug)]
pub struct KernelOptions {
    /// Thread counts (default 1 and 2).
    pub threads: Vec<usize>,
    /// The kernels' instruction set.
    pub isa: fourd_core::isa::Isa,
    /// Timed calls per shape and thread count (at least 1).
    pub runs: usize,
    /// Untimed calls before them.
    pub warmup: usize,
    /// Shape scale in (0, 1] (1: the standard shapes).
    pub scale: f64,
    /// `--data`: the SemanticKITTI scan 0 file, its sequence folder or the
    /// shared data folder (default [`super::default_data_dir`]).
    pub data: Option<PathBuf>,
}

/// One shape on one thread count.
#[derive(Clone, Debug, Serialize)]
pub struct KernelRow {
    /// `linear`, `sparse conv subm k3`, `conv2d 3x3`, `attention`.
    pub kernel: &'static str,
    /// `int8` or `f32`.
    pub precision: &'static str,
    /// The shape, readable.
    pub shape: String,
    /// Threads of the executor.
    pub threads: usize,
    /// MACs of one call.
    pub macs: u64,
    /// Median call, milliseconds.
    pub median_ms: f64,
    /// Fastest call, milliseconds.
    pub min_ms: f64,
    /// GMAC/s at the median.
    pub gmacs_per_s: f64,
    /// Every timed call, milliseconds.
    pub runs_ms: Vec<f64>,
}

/// The sparse conv's input, as the engine voxelises it.
#[derive(Clone, Debug, Serialize)]
pub struct SparseInput {
    /// The scan file.
    pub file: String,
    /// Points read (after the scale's thinning).
    pub points: usize,
    /// Points the engine keeps (finite, within range).
    pub points_kept: usize,
    /// Voxels at stride 1.
    pub voxels: usize,
    /// Subm k3 kernel-map pairs.
    pub pairs: usize,
}

/// The result of `--kernels` (its JSON, without the machine).
#[derive(Clone, Debug, Serialize)]
pub struct KernelBench {
    /// Timed calls per row.
    pub runs: usize,
    /// Untimed calls per row.
    pub warmup: usize,
    /// Shape scale (1: the standard shapes).
    pub scale: f64,
    /// Every shape on every thread count.
    pub kernels: Vec<KernelRow>,
    /// The sparse conv's voxel set.
    pub sparse_input: SparseInput,
}

/// Times `f` on a pool of each thread count; one row per count.
struct Timer<'a> {
    o: &'a KernelOptions,
    pools: Vec<ThreadPool>,
    pb: indicatif::ProgressBar,
    rows: Vec<KernelRow>,
}

impl Timer<'_> {
    fn time(
        &mut self,
        kernel: &'static str,
        precision: &'static str,
        shape: &str,
        macs: u64,
        mut f: impl FnMut(&ThreadPool) -> Result<(), String>,
    ) -> Result<(), String> {
        for pool in &self.pools {
            self.pb.set_message(format!(
                "{kernel} {precision} {shape}, {} thr",
                pool.threads()
            ));
            for _ in 0..self.o.warmup {
                f(pool)?;
            }
            let mut ms = Vec::with_capacity(self.o.runs);
            for _ in 0..self.o.runs {
                let t0 = Instant::now();
                f(pool)?;
                ms.push(t0.elapsed().as_secs_f64() * 1e3);
            }
            let l = Latency::of(ms)?;
            self.rows.push(KernelRow {
                kernel,
                precision,
                shape: shape.to_string(),
                threads: pool.threads(),
                macs,
                median_ms: l.p50,
                min_ms: l.min,
                gmacs_per_s: gmacs_per_s(macs, l.p50),
                runs_ms: l.runs_ms,
            });
            self.pb.inc(1);
        }
        Ok(())
    }
}

/// Seeded random tensors.
struct Rand(SplitMix64);

impl Rand {
    fn i8s(&mut self, n: usize, lo: i64, hi: i64) -> Vec<i8> {
        let span = (hi - lo + 1) as usize;
        (0..n)
            .map(|_| (lo + self.0.index(span) as i64) as i8)
            .collect()
    }
    fn i32s(&mut self, n: usize, lo: i64, hi: i64) -> Vec<i32> {
        let span = (hi - lo + 1) as usize;
        (0..n)
            .map(|_| (lo + self.0.index(span) as i64) as i32)
            .collect()
    }
    fn f32s(&mut self, n: usize, lo: f64, hi: f64) -> Vec<f32> {
        (0..n).map(|_| self.0.range(lo, hi) as f32).collect()
    }
}

fn qp(scale: f32, zero: i32) -> Result<QuantParams, String> {
    QuantParams::new(scale, zero).map_err(|e| e.to_string())
}

fn err(what: &str) -> impl Fn(fourd_core::Error) -> String + '_ {
    move |e| format!("{what}: {e}")
}

/// Scales `n` by `s` (at least 1).
fn scaled(n: usize, s: f64) -> usize {
    ((n as f64 * s).round() as usize).max(1)
}

fn linear_cases(t: &mut Timer<'_>, rng: &mut Rand) -> Result<(), String> {
    let (rows, c_in, c_out) = (scaled(65536, t.o.scale), 128, 128);
    let shape = format!("{rows} x {c_in} -> {c_out}, ReLU");
    let macs = (rows * c_in * c_out) as u64;
    let w = rng.i8s(c_in * c_out, -127, 127);
    let ws = vec![0.01f32; c_out];
    let bias = rng.i32s(c_out, -5000, 5000);
    let cfg = LinearI8Config {
        c_in,
        c_out,
        layer: I8LayerConfig {
            weights: &w,
            weight_scales: &ws,
            bias: Some(&bias),
            input: qp(0.05, -3)?,
            output: qp(0.5, 10)?,
            residual: None,
            act: ActI8::relu(10),
        },
    };
    let (mut rq, mut b) = (vec![Requant::ZERO; c_out], vec![0i32; c_out]);
    let layer = LinearI8::prepare(&cfg, &mut rq, &mut b).map_err(err("linear int8"))?;
    let x = rng.i8s(rows * c_in, -128, 127);
    let mut y = vec![0i8; rows * c_out];
    t.time("linear", "int8", &shape, macs, |e| {
        linear_i8(e, &layer, rows, &x, None, &mut y).map_err(err("linear int8"))
    })?;
    let wf = rng.f32s(c_in * c_out, -0.1, 0.1);
    let bf = rng.f32s(c_out, -0.1, 0.1);
    let lf =
        LinearF32::new(c_in, c_out, &wf, Some(&bf), Activation::Relu).map_err(err("linear f32"))?;
    let xf = rng.f32s(rows * c_in, -1.0, 1.0);
    let mut yf = vec![0f32; rows * c_out];
    t.time("linear", "f32", &shape, macs, |e| {
        linear_f32(e, &lf, rows, &xf, None, &mut yf).map_err(err("linear f32"))
    })
}

/// SemanticKITTI scan 0: the file `--data` names or the default.
fn kitti_scan_path(data: Option<&Path>) -> Result<PathBuf, String> {
    let rel = Path::new("semantickitti/sequences/00/velodyne/000000.bin");
    let (flag, base) = match data {
        Some(p) => ("--data", p.to_path_buf()),
        None => ("the default data folder", super::default_data_dir()),
    };
    let candidates = [
        base.clone(),
        base.join("velodyne/000000.bin"),
        base.join("sequences/00/velodyne/000000.bin"),
        base.join(rel),
    ];
    candidates.into_iter().find(|p| p.is_file()).ok_or_else(|| {
        format!(
            "{flag} {}: no SemanticKITTI scan 0 there (give the .bin file, its sequence \
                 folder, or the shared data folder holding {}; or set FOURD_DATA)",
            base.display(),
            rel.display()
        )
    })
}

fn sparse_cases(
    t: &mut Timer<'_>,
    rng: &mut Rand,
    path: &Path,
    all: &[[f32; 4]],
) -> Result<SparseInput, String> {
    let step = (1.0 / t.o.scale).ceil().max(1.0) as usize;
    let points: Vec<[f32; 4]> = all.iter().step_by(step).copied().collect();
    // Voxelised as the engine does: its point preparation, then its
    // geometry (the embedded config: 0.1 m voxels within 80 m).
    let cfg = Config::embedded();
    let eye = [
        [1.0, 0.0, 0.0, 0.0],
        [0.0, 1.0, 0.0, 0.0],
        [0.0, 0.0, 1.0, 0.0],
        [0.0, 0.0, 0.0, 1.0],
    ];
    let clip = Clip {
        current: Scan {
            points: &points,
            pose: eye,
            time: 0.0,
        },
        previous: None,
        cameras: &[],
    };
    let fail = |e: fourd_core::Error| format!("{}: voxelising: {e}", path.display());
    let cap2 = 2 * cfg.capacities.max_points;
    let (mut xyz, mut world) = (vec![[0f32; 3]; cap2], vec![[0f32; 3]; cap2]);
    let (mut feats, mut src) = (vec![0f32; cap2 * POINT_FEATURES], vec![0u32; cap2]);
    let (n, _) =
        prepare_points(&cfg, &clip, &mut xyz, &mut world, &mut feats, &mut src).map_err(fail)?;
    let kept = xyz
        .get(..n)
        .ok_or("point preparation kept more points than it holds")?;
    let mut gbuf = fourd_quant::engine_models::arena_buffer(lidar_geometry_bytes(&cfg, n));
    let mut garena = Arena::new(&mut gbuf);
    // Voxels and kernel maps only: no ISA kernel runs here.
    let one = bench_pool(1, fourd_core::isa::Isa::SCALAR)?;
    let geom = LidarGeometry::build(&one, &cfg, kept, &mut garena).map_err(fail)?;
    let map = geom
        .stride(0)
        .ok_or("the LiDAR geometry has no stride 1")?
        .subm3();
    let pairs = map.total_pairs();
    let input = SparseInput {
        file: path.display().to_string(),
        points: points.len(),
        points_kept: n,
        voxels: map.n_out(),
        pairs,
    };
    let max_threads = t.pools.iter().map(ThreadPool::threads).max().unwrap_or(1);
    for ch in [32usize, 64] {
        let macs = (pairs * ch * ch) as u64;
        let shape = format!("{} voxels, {pairs} pairs, {ch} -> {ch}", map.n_out());
        let parts = max_threads;
        let wi = rng.i8s(27 * ch * ch, -127, 127);
        let sw = vec![0.002f32; ch];
        let bi = rng.i32s(ch, -1000, 1000);
        let xi = rng.i8s(map.n_in() * ch, -128, 127);
        let mut oi = vec![0i8; map.n_out() * ch];
        let mut rq = vec![Requant::ZERO; ch];
        let spec = SparseConvI8Config {
            volume: 27,
            c_in: ch,
            c_out: ch,
            layer: I8LayerConfig {
                weights: &wi,
                weight_scales: &sw,
                bias: Some(&bi),
                input: qp(0.05, -3)?,
                output: qp(0.1, -20)?,
                residual: None,
                act: ActI8::relu(-20),
            },
        };
        let conv = SparseConvI8::prepare(&spec, &mut rq).map_err(err("sparse conv int8"))?;
        let mut buf =
            fourd_quant::engine_models::arena_buffer(sparse_conv_i8_scratch_bytes(ch, ch, parts));
        t.time("sparse conv subm k3", "int8", &shape, macs, |e| {
            let mut arena = Arena::new(&mut buf);
            sparse_conv_i8(e, &conv, map, &xi, None, &mut oi, &mut arena)
                .map_err(err("sparse conv int8"))
        })?;
        let w = rng.f32s(27 * ch * ch, -0.1, 0.1);
        let bias = rng.f32s(ch, -0.1, 0.1);
        let x = rng.f32s(map.n_in() * ch, -1.0, 1.0);
        let mut out = vec![0f32; map.n_out() * ch];
        let conv = SparseConvF32::new(27, ch, ch, &w, &bias, Activation::Relu)
            .map_err(err("sparse conv f32"))?;
        let mut buf =
            fourd_quant::engine_models::arena_buffer(sparse_conv_f32_scratch_bytes(ch, parts));
        t.time("sparse conv subm k3", "f32", &shape, macs, |e| {
            let mut arena = Arena::new(&mut buf);
            sparse_conv_f32(e, &conv, map, &x, None, &mut out, &mut arena)
                .map_err(err("sparse conv f32"))
        })?;
    }
    Ok(input)
}

fn conv2d_cases(t: &mut Timer<'_>, rng: &mut Rand) -> Result<(), String> {
    let s = Conv2dShape {
        h: scaled(120, t.o.scale),
        w: 214,
        c_in: 64,
        c_out: 64,
        k: 3,
        stride: 1,
        pad: 1,
    };
    let d = s.validate().map_err(err("conv2d"))?;
    let shape = format!("3x3 s1 p1, {} x {} x 64 -> 64", s.h, s.w);
    let macs = s.macs();
    let x = rng.i8s(d.input_len, -128, 127);
    let w = rng.i8s(d.weights_len, -127, 127);
    let b = rng.i32s(s.c_out, -5000, 5000);
    let ws = vec![0.005f32; s.c_out];
    let cfg = Conv2dI8Config {
        shape: s,
        layer: I8LayerConfig {
            weights: &w,
            weight_scales: &ws,
            bias: Some(&b),
            input: qp(0.05, -10)?,
            output: qp(0.5, -128)?,
            residual: None,
            act: ActI8::relu(-128),
        },
    };
    let mut rq = vec![Requant::ZERO; s.c_out];
    let conv = Conv2dI8::prepare(&cfg, &mut rq).map_err(err("conv2d int8"))?;
    let mut out = vec![0i8; d.output_len];
    t.time("conv2d 3x3", "int8", &shape, macs, |e| {
        conv.run(e, &x, None, &mut out).map_err(err("conv2d int8"))
    })?;
    let xf = rng.f32s(d.input_len, -1.0, 1.0);
    let wf = rng.f32s(d.weights_len, -0.1, 0.1);
    let bf = rng.f32s(s.c_out, -0.1, 0.1);
    let conv = Conv2dF32::new(s, &wf, Some(&bf), Activation::Relu).map_err(err("conv2d f32"))?;
    let mut outf = vec![0f32; d.output_len];
    t.time("conv2d 3x3", "f32", &shape, macs, |e| {
        conv.run(e, &xf, None, &mut outf).map_err(err("conv2d f32"))
    })
}

fn attention_cases(t: &mut Timer<'_>, rng: &mut Rand) -> Result<(), String> {
    let emb = Config::embedded();
    let (tq, nk, d) = (100, scaled(16384, t.o.scale), emb.d_model);
    let cfg = AttentionConfig {
        d_model: d,
        heads: emb.heads,
        alpha: 0.8,
    };
    let shape = format!("{tq} queries x {nk} keys, D {d}, {} heads, mask", emb.heads);
    let macs = (2 * tq * nk * d) as u64;
    let parts = t.pools.iter().map(ThreadPool::threads).max().unwrap_or(1);
    let bytes = attention_scratch_bytes(nk, parts).max(attention_f32_scratch_bytes(nk, parts));
    let mut buf = fourd_quant::engine_models::arena_buffer(bytes);
    let quant = AttentionQuant {
        q: qp(0.02, 1)?,
        ke: qp(0.02, -3)?,
        v: qp(0.05, 0)?,
        mask: Some(qp(0.05, 0)?),
        out: qp(0.02, 0)?,
    };
    let params = AttentionI8::new(&cfg, &quant).map_err(err("attention int8"))?;
    let (q8, ke8) = (rng.i8s(tq * d, -128, 127), rng.i8s(nk * d, -128, 127));
    let (v8, m8) = (rng.i8s(nk * d, -128, 127), rng.i8s(tq * nk, -128, 127));
    let x8 = AttentionInputs {
        tq,
        nk,
        q: &q8,
        ke: &ke8,
        v: &v8,
        mask: Some(&m8[..]),
    };
    let mut out8 = vec![0i8; tq * d];
    t.time("attention", "int8", &shape, macs, |e| {
        let mut arena = Arena::new(&mut buf);
        attention_i8(e, &params, &x8, &mut out8, &mut arena).map_err(err("attention int8"))
    })?;
    let (qf, kef) = (rng.f32s(tq * d, -1.0, 1.0), rng.f32s(nk * d, -1.0, 1.0));
    let (vf, mf) = (rng.f32s(nk * d, -1.0, 1.0), rng.f32s(tq * nk, -4.0, 4.0));
    let xf = AttentionInputs {
        tq,
        nk,
        q: &qf,
        ke: &kef,
        v: &vf,
        mask: Some(&mf[..]),
    };
    let mut outf = vec![0f32; tq * d];
    t.time("attention", "f32", &shape, macs, |e| {
        let mut arena = Arena::new(&mut buf);
        attention_f32(e, &cfg, &xf, &mut outf, &mut arena).map_err(err("attention f32"))
    })
}

/// Runs `--kernels` (a progress bar when `show`).
pub fn bench_kernels(o: &KernelOptions, show: bool) -> Result<KernelBench, String> {
    if o.runs == 0 {
        return Err("--runs 0: time at least 1 call".into());
    }
    if !(o.scale > 0.0 && o.scale <= 1.0) {
        return Err(format!("--kernel-scale {}: must be in (0, 1]", o.scale));
    }
    if o.threads.is_empty() {
        return Err("no thread counts to run".into());
    }
    // The scan first: a bad --data fails before anything runs.
    let path = kitti_scan_path(o.data.as_deref())?;
    let scan = crate::data::read_kitti_bin(&path)?;
    let pools = o
        .threads
        .iter()
        .map(|&n| bench_pool(n, o.isa))
        .collect::<Result<Vec<_>, _>>()?;
    // 4 shapes groups: 2 linear, 4 sparse, 2 conv2d, 2 attention rows.
    let rows = 10 * pools.len();
    let mut t = Timer {
        o,
        pools,
        pb: bar(rows, "kernels", show),
        rows: Vec::with_capacity(rows),
    };
    let mut rng = Rand(SplitMix64::new(14));
    linear_cases(&mut t, &mut rng)?;
    let sparse_input = sparse_cases(&mut t, &mut rng, &path, &scan)?;
    conv2d_cases(&mut t, &mut rng)?;
    attention_cases(&mut t, &mut rng)?;
    t.pb.finish_and_clear();
    Ok(KernelBench {
        runs: o.runs,
        warmup: o.warmup,
        scale: o.scale,
        kernels: t.rows,
        sparse_input,
    })
}
