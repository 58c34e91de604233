//! The per-layer and per-op profile of a whole step, and its MAC count.
//!
//! Time: the engine shows every named layer output to its observer
//! (`Engine::step_observed`, the std-side hook the trace and the
//! calibration use) in execution order, right after the layer ran.
//! [`TimingObserver`] takes `Instant::now()` at each, so a layer's time is
//! the time since the previous named output: the layer itself plus any
//! unnamed work between (the first segment holds point preparation and
//! the LiDAR geometry: voxelisation, hashing, kernel maps; `input.points`
//! holds the projection of points to pixels; the tail after the last
//! named output is panoptic inference and tracking). Attributed times sum
//! to the observed step exactly.
//!
//! MACs, counted from the observed output shapes, the model's weight
//! shapes and the clip's kernel maps (as `benches/engine.rs` counts them):
//! linear layers `rows x c_in x c_out`; conv2d `out_h x out_w x c_out x
//! k^2 x c_in` (padded taps included); sparse convs `pairs x c_in x c_out`
//! with the clip's real pairs (subm k3: the stride's kernel map; k2 s2
//! down: one pair per voxel of the finer stride; transposed: one per output
//! voxel); mask logits `N x T x D`; attention `2 x queries x keys x D`
//! (Q.K and P.V). Interpolation (trilinear, bilinear), pooling,
//! scatter-mean, LayerNorm, softmax and element-wise adds count no MACs.

use std::collections::HashMap;
use std::time::Instant;

use fourd_core::arena::Arena;
use fourd_core::config::Config;
use fourd_core::engine::points::prepare_points;
use fourd_core::engine::{Clip, POINT_FEATURES};
use fourd_core::graph::backend::{Observer, TensorView};
use fourd_core::graph::lidar::{lidar_geometry_bytes, LidarGeometry};
use fourd_quant::TensorMap;
use serde::Serialize;

/// Name of the segment after the last named output of a step.
pub const TAIL: &str = "(after the last layer: panoptic inference, tracking)";

/// One named output seen during a step.
#[derive(Clone, Debug)]
pub struct Event {
    /// The layer (tensor) name.
    pub name: String,
    /// Seconds since the previous named output (or the step's start).
    pub seconds: f64,
    /// The output's shape.
    pub shape: Vec<usize>,
}

/// Records the time between named outputs (see the module docs).
#[derive(Debug)]
pub struct TimingObserver {
    last: Instant,
    /// The outputs of the step, in order.
    pub events: Vec<Event>,
}

impl TimingObserver {
    /// An observer whose first segment starts now.
    pub fn start() -> Self {
        TimingObserver {
            last: Instant::now(),
            events: Vec::with_capacity(1024),
        }
    }

    /// Closes the step: the tail since the last output, as [`TAIL`].
    pub fn finish(mut self) -> Vec<Event> {
        let seconds = self.last.elapsed().as_secs_f64();
        self.events.push(Event {
            name: TAIL.to_string(),
            seconds,
            shape: Vec::new(),
        });
        self.events
    }
}

impl Observer for TimingObserver {
    fn observe(&mut self, name: &str, t: TensorView<'_>) {
        let now = Instant::now();
        let seconds = now.duration_since(self.last).as_secs_f64();
        self.events.push(Event {
            name: name.to_string(),
            seconds,
            shape: t.shape().to_vec(),
        });
        // Restart after the bookkeeping, so it is not charged to the next
        // layer.
        self.last = Instant::now();
    }
}

/// The clip's sparse-conv geometry as the engine builds it: voxels per
/// stride and the subm k3 pairs of each stride's kernel map.
#[derive(Clone, Debug, Serialize)]
pub struct SparseGeometry {
    /// Points kept (both scans, in scan t's frame).
    pub points: usize,
    /// Voxels at strides 1, 2, 4, 8, 16.
    pub voxels: Vec<usize>,
    /// Subm k3 kernel-map pairs at each stride.
    pub subm3_pairs: Vec<usize>,
}

/// The engine's own point preparation and LiDAR geometry of `clip`
/// (`prepare_points`, then `LidarGeometry::build`, on `exec`).
pub fn sparse_geometry<E: fourd_core::exec::Executor>(
    cfg: &Config,
    clip: &Clip<'_>,
    exec: &E,
) -> Result<SparseGeometry, String> {
    let fail = |e: fourd_core::Error| format!("the clip's LiDAR geometry: {e}");
    let cap2 = 2 * cfg.capacities.max_points;
    let mut xyz = vec![[0f32; 3]; cap2];
    let mut world = vec![[0f32; 3]; cap2];
    let mut feats = vec![0f32; cap2 * POINT_FEATURES];
    let mut src = vec![0u32; cap2];
    let (n, _) =
        prepare_points(cfg, clip, &mut xyz, &mut world, &mut feats, &mut src).map_err(fail)?;
    let pts = xyz
        .get(..n)
        .ok_or("point preparation kept more points than it holds")?;
    let mut buf = fourd_quant::engine_models::arena_buffer(lidar_geometry_bytes(cfg, n));
    let mut arena = Arena::new(&mut buf);
    let g = LidarGeometry::build(exec, cfg, pts, &mut arena).map_err(fail)?;
    let voxels = g.n_voxels().to_vec();
    let subm3_pairs = (0..voxels.len())
        .map(|i| g.stride(i).map_or(0, |s| s.subm3().total_pairs()))
        .collect();
    Ok(SparseGeometry {
        points: n,
        voxels,
        subm3_pairs,
    })
}

/// What a layer is, from its name and its weight's shape.
pub fn op_kind(name: &str, weights: &TensorMap) -> String {
    if name == TAIL {
        return "panoptic inference + tracking (unnamed tail)".into();
    }
    if let Some(w) = weights.get(&format!("{name}.weight")) {
        match *w.shape() {
            [_, 27, _] => return "sparse conv subm k3".into(),
            [_, _, _] if name.ends_with(".deconv") => return "sparse deconv k2".into(),
            [_, _, _] => return "sparse conv k2 s2".into(),
            [_, k, _, _] => return format!("conv2d {k}x{k}"),
            [_, _] => return "linear".into(),
            _ => {}
        }
    }
    let last = name.rsplit('.').next().unwrap_or(name);
    let kind = match last {
        "attn" => "attention",
        "mask_logits" => "mask logits",
        "v2p" => "trilinear (voxel to point)",
        "p2v" => "scatter-mean (point to voxel)",
        "image" if name.contains("fusion") => "bilinear (image features at points)",
        "concat" => "concat",
        "pool" => "max pool",
        "qpos" => "add (query + position)",
        "ke" => "add (key + position)",
        "points" => "points in, projection to pixels",
        "input" if name.starts_with("image") => "LiDAR geometry + image input",
        "queries" | "query_pos" => "query setup",
        _ if last.starts_with("norm") => "layer norm",
        _ if name.contains(".mask_pool.") => "mask pool (points to voxels)",
        _ if name.starts_with("decoder.pos.") => "positional encoding",
        _ if name.starts_with("decoder.image.") => "image tokens (bilinear)",
        _ if name.starts_with("lidar.p2v.") => "scatter-mean (point to voxel)",
        _ if name.starts_with("image.fpn.p") => "FPN upsample + add",
        _ if name.starts_with("lidar.point") || name.starts_with("lidar.fusion") => {
            "point branch combine"
        }
        _ => return format!("other ({last})"),
    };
    kind.into()
}

/// MACs of one output `name` of shape `shape` (see the module docs);
/// `rows` gives the first dimension of another output of the same step
/// (for attention's queries and keys).
pub fn layer_macs(
    name: &str,
    shape: &[usize],
    weights: &TensorMap,
    d_model: usize,
    geom: &SparseGeometry,
    rows: &dyn Fn(&str) -> usize,
) -> u64 {
    let u = |x: usize| x as u64;
    let first = shape.first().copied().unwrap_or(0);
    if let Some(w) = weights.get(&format!("{name}.weight")) {
        let ws = w.shape();
        match *ws {
            [c_out, k, c_in] => {
                let pairs = if k == 27 {
                    // The stride whose voxel count is this layer's rows.
                    geom.voxels
                        .iter()
                        .position(|&v| v == first)
                        .and_then(|i| geom.subm3_pairs.get(i).copied())
                        .unwrap_or(0)
                } else if name.ends_with(".deconv") {
                    first
                } else {
                    // lidar.down{s}.conv: one pair per voxel of stride s - 1.
                    name.strip_prefix("lidar.down")
                        .and_then(|r| r.split('.').next())
                        .and_then(|s| s.parse::<usize>().ok())
                        .and_then(|s| geom.voxels.get(s.wrapping_sub(1)).copied())
                        .unwrap_or(0)
                };
                return u(pairs) * u(c_out) * u(c_in);
            }
            [_, _] | [_, _, _, _] => {
                // Linear [c_out, c_in] on [rows, c_out]; conv2d [c_out, k,
                // k, c_in] on [h, w, c_out].
                let out_rows: u64 = shape.iter().rev().skip(1).map(|&x| u(x)).product();
                return out_rows * u(w.len());
            }
            _ => {}
        }
    }
    if name.ends_with(".mask_logits") {
        return u(first) * u(shape.get(1).copied().unwrap_or(0)) * u(d_model);
    }
    if let Some(p) = name.strip_suffix(".attn") {
        let q = rows(&format!("{p}.q"));
        let k = rows(&format!("{p}.k"));
        return 2 * u(q) * u(k) * u(d_model);
    }
    0
}

/// One layer of the profile: per step, averaged over the profiled runs.
#[derive(Clone, Debug, Serialize)]
pub struct LayerTime {
    /// Layer (output tensor) name.
    pub name: String,
    /// What it is ([`op_kind`]).
    pub op: String,
    /// Times it ran per step (image layers once per camera, TAM layers
    /// once per scored pair).
    pub calls: usize,
    /// Output shape (first call).
    pub shape: Vec<usize>,
    /// Milliseconds per step.
    pub ms: f64,
    /// Share of the observed step, percent.
    pub percent: f64,
    /// MACs per step.
    pub macs: u64,
    /// GMAC/s of the layer (0 without MACs).
    pub gmacs_per_s: f64,
}

/// One op kind of the profile: its layers summed.
#[derive(Clone, Debug, Serialize)]
pub struct OpTime {
    /// The op ([`op_kind`]).
    pub op: String,
    /// Layers of that kind.
    pub layers: usize,
    /// Milliseconds per step.
    pub ms: f64,
    /// Share of the observed step, percent.
    pub percent: f64,
    /// MACs per step.
    pub macs: u64,
    /// GMAC/s (0 without MACs).
    pub gmacs_per_s: f64,
}

/// The profile of the observed runs.
#[derive(Clone, Debug, Serialize)]
pub struct Profile {
    /// Observed runs averaged.
    pub runs: usize,
    /// Mean observed step, milliseconds (the sum of every layer's time).
    pub step_ms: f64,
    /// Every layer, slowest first.
    pub layers: Vec<LayerTime>,
    /// Every op kind, slowest first.
    pub ops: Vec<OpTime>,
    /// MACs per step (the sum over layers).
    pub macs: u64,
}

/// The profile of `steps` (the events of each observed step; all runs of
/// the same clip, so the same layers), MACs from the first step's shapes.
pub fn build_profile(
    steps: &[Vec<Event>],
    weights: &TensorMap,
    d_model: usize,
    geom: &SparseGeometry,
) -> Result<Profile, String> {
    let runs = steps.len();
    let first = steps.first().ok_or("no profiled runs")?;
    let mut first_rows: HashMap<&str, usize> = HashMap::new();
    for e in first {
        first_rows
            .entry(e.name.as_str())
            .or_insert(e.shape.first().copied().unwrap_or(0));
    }
    let rows = |n: &str| first_rows.get(n).copied().unwrap_or(0);
    // Per name: index in `layers`, so the order of first appearance is kept.
    let mut index: HashMap<String, usize> = HashMap::new();
    let mut layers: Vec<LayerTime> = Vec::new();
    for (r, step) in steps.iter().enumerate() {
        for e in step {
            let i = *index.entry(e.name.clone()).or_insert_with(|| {
                layers.push(LayerTime {
                    name: e.name.clone(),
                    op: op_kind(&e.name, weights),
                    calls: 0,
                    shape: e.shape.clone(),
                    ms: 0.0,
                    percent: 0.0,
                    macs: 0,
                    gmacs_per_s: 0.0,
                });
                layers.len() - 1
            });
            let Some(l) = layers.get_mut(i) else {
                continue;
            };
            l.ms += e.seconds * 1e3 / runs as f64;
            if r == 0 {
                l.calls += 1;
                l.macs += layer_macs(&e.name, &e.shape, weights, d_model, geom, &rows);
            }
        }
    }
    let step_ms: f64 = layers.iter().map(|l| l.ms).sum();
    let pct = |ms: f64| {
        if step_ms > 0.0 {
            100.0 * ms / step_ms
        } else {
            0.0
        }
    };
    let mut ops: Vec<OpTime> = Vec::new();
    for l in &mut layers {
        l.percent = pct(l.ms);
        l.gmacs_per_s = super::gmacs_per_s(l.macs, l.ms);
        match ops.iter_mut().find(|o| o.op == l.op) {
            Some(o) => {
                o.layers += 1;
                o.ms += l.ms;
                o.macs += l.macs;
            }
            None => ops.push(OpTime {
                op: l.op.clone(),
                layers: 1,
                ms: l.ms,
                percent: 0.0,
                macs: l.macs,
                gmacs_per_s: 0.0,
            }),
        }
    }
    for o in &mut ops {
        o.percent = pct(o.ms);
        o.gmacs_per_s = super::gmacs_per_s(o.macs, o.ms);
    }
    let macs = layers.iter().map(|l| l.macs).sum();
    layers.sort_by(|a, b| b.ms.total_cmp(&a.ms));
    ops.sort_by(|a, b| b.ms.total_cmp(&a.ms));
    Ok(Profile {
        runs,
        step_ms,
        layers,
        ops,
        macs,
    })
}
