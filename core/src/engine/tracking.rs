//! The tracking half of a step: thing queries that own points become
//! tracklets, TAM scores them against the memory bank, the bank assigns
//! ids (new ids for unmatched tracklets), and every point of a tracklet
//! takes its id.

use crate::arena::ArenaPlan;
use crate::config::{ClassSet, Config};
use crate::error::{check_len, Result};
use crate::exec::Executor;
use crate::graph::backend::{Numerics, Observer};
use crate::graph::ctx::Ctx;
use crate::graph::tam::{tam_score_observed, TamWeights};
use crate::kernels::panoptic::{PANOPTIC_NO_QUERY, PANOPTIC_VOID};
use crate::track::{Association, StepSummary, TrackBank, TrackBankConfig, Tracklets, NO_TRACKLET};

/// The bank configuration of an engine.
pub const fn bank_config(cfg: &Config) -> TrackBankConfig {
    TrackBankConfig {
        capacity: cfg.capacities.max_tracks,
        max_tracklets: cfg.queries,
        d: cfg.d_model,
        t_hist: cfg.t_hist as u32,
        threshold: cfg.tam_threshold,
    }
}

/// Exact scratch of [`track_step`] (one frame).
pub const fn track_step_plan(plan: ArenaPlan, cfg: &Config, n_points: usize) -> ArenaPlan {
    let t = cfg.queries;
    let d = cfg.d_model;
    let b = bank_config(cfg);
    let cells = b.capacity * t;
    plan.frame(
        ArenaPlan::new()
            .slice::<u32>(t) // query -> tracklet
            .slice::<f32>(t * d) // tracklet queries
            .slice::<[f32; 3]>(t) // centroids
            .slice::<u32>(n_points) // tracklet per shared-frame point
            .slice::<f32>(cells) // iou
            .slice::<f32>(cells) // scores
            .slice::<u32>(t) // ids
            .frame_bytes(b.scratch_bytes()),
    )
}

/// One step's tracking inputs.
pub struct TrackInputs<'a> {
    /// Frame index (strictly increasing within a sequence).
    pub frame: u64,
    /// Final queries as reals, `T x D`.
    pub queries: &'a [f32],
    /// Per-query class from panoptic inference ([`PANOPTIC_VOID`] = dropped).
    pub query_class: &'a [u16],
    /// Winning query per kept point (scan t points first, then scan t-1).
    pub point_query: &'a [u16],
    /// Kept points of scan t (the first `n_current` of `point_query`).
    pub n_current: usize,
    /// World coordinates per kept point.
    pub world: &'a [[f32; 3]],
    /// The previous step's track ids of the points of scan t-1, when the
    /// previous step's scan t is this clip's scan t-1 (same kept points).
    pub shared_prev_ids: Option<&'a [u32]>,
}

/// Runs TAM (or, with [`Association::MaskIou`], the mask IoU alone) and the
/// bank; writes each query's track id into `track_ids` (`T`, 0 for queries
/// that are no tracklet). Every scored pair's TAM layers go to `obs` (the
/// same names once per pair; none in IoU mode).
pub fn track_step<B: Numerics, E: Executor, O: Observer>(
    ctx: &mut Ctx<'_, '_, E, O>,
    (cfg, association): (&Config, Association),
    (bank, tam): (&mut TrackBank<'_>, &TamWeights<'_, B>),
    x: &TrackInputs<'_>,
    track_ids: &mut [u32],
) -> Result<StepSummary> {
    let t = cfg.queries;
    let d = cfg.d_model;
    let classes: ClassSet = cfg.classes;
    check_len("engine.track.queries", t * d, x.queries.len())?;
    check_len("engine.track.query_class", t, x.query_class.len())?;
    check_len("engine.track.track_ids", t, track_ids.len())?;
    check_len("engine.track.world", x.point_query.len(), x.world.len())?;
    let n_pts = x.point_query.len();
    let n_cur = x.n_current.min(n_pts);
    let mut f = ctx.arena.frame();
    let obs = &mut *ctx.obs;
    let q2t = f.alloc_fill::<u32>(t, NO_TRACKLET)?;
    // Point counts and coordinate sums per query (scan t; all points as a
    // fallback for a thing whose points are only on scan t-1).
    let mut n_tracklets = 0usize;
    let tq = f.alloc_fill::<f32>(t * d, 0.0)?;
    let centroids = f.alloc_fill::<[f32; 3]>(t, [0.0; 3])?;
    for (q, &c) in x.query_class.iter().enumerate() {
        if c == PANOPTIC_VOID || !classes.is_thing(c as usize) {
            continue;
        }
        let mut sum = [0.0f64; 3];
        let mut cnt = 0usize;
        for pass in 0..2 {
            let range = if pass == 0 { 0..n_cur } else { 0..n_pts };
            for p in range {
                if x.point_query[p] as usize == q {
                    for (s, &w) in sum.iter_mut().zip(&x.world[p]) {
                        *s += w as f64;
                    }
                    cnt += 1;
                }
            }
            if cnt > 0 {
                break;
            }
        }
        if cnt == 0 {
            continue; // No empty masks go to the bank.
        }
        let j = n_tracklets;
        q2t[q] = j as u32;
        centroids[j] = sum.map(|s| (s / cnt as f64) as f32);
        tq[j * d..(j + 1) * d].copy_from_slice(&x.queries[q * d..(q + 1) * d]);
        n_tracklets += 1;
    }
    let tracklets = Tracklets {
        queries: &tq[..n_tracklets * d],
        centroids: &centroids[..n_tracklets],
    };
    // Tracklet of every shared-frame (scan t-1) point.
    let shared = &x.point_query[n_cur..];
    let cur = f.alloc::<u32>(shared.len())?;
    for (c, &q) in cur.iter_mut().zip(shared) {
        *c = if q == PANOPTIC_NO_QUERY {
            NO_TRACKLET
        } else {
            q2t.get(q as usize).copied().unwrap_or(NO_TRACKLET)
        };
    }
    let cells = bank.len() * n_tracklets;
    let iou = f.alloc_fill::<f32>(cells, 0.0)?;
    if let Some(prev) = x.shared_prev_ids {
        if prev.len() == cur.len() {
            bank.mask_iou(x.frame, prev, cur, n_tracklets, iou, &mut f)?;
        }
    }
    let scores = f.alloc_fill::<f32>(cells, 0.0)?;
    match association {
        Association::Learned => bank.score_pairs(
            x.frame,
            &tracklets,
            Some(iou),
            |row| tam_score_observed(tam, row, obs),
            scores,
            &mut f,
        )?,
        Association::MaskIou => {
            // score_pairs marks the pairs that may never match (NaN); the
            // others take their IoU.
            bank.score_pairs(x.frame, &tracklets, Some(iou), |_| Ok(0.0), scores, &mut f)?;
            for (s, &v) in scores.iter_mut().zip(iou.iter()) {
                if !s.is_nan() {
                    *s = v;
                }
            }
        }
    }
    let ids = f.alloc_fill::<u32>(n_tracklets, 0)?;
    let summary = bank.step(x.frame, &tracklets, scores, ids, &mut f)?;
    for (q, id) in track_ids.iter_mut().enumerate() {
        *id = match q2t[q] {
            NO_TRACKLET => 0,
            j => ids.get(j as usize).copied().unwrap_or(0),
        };
    }
    Ok(summary)
}
