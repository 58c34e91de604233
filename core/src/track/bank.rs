//! The TAM memory bank: the tracks seen in the last `T_hist` frames, each
//! with its id, query, mask centroid and last frame, and the per-frame
//! association step (paper §3.3: "each tracklet in the current clip is
//! either associated with a previous track ID, or is used to start a new
//! track ID").
//!
//! **Storage.** Fixed capacity, carved once from an [`Arena`]
//! ([`TrackBankConfig::storage_bytes`]). Queries are stored as f32 (the
//! int8 path dequantises its tracklet queries before they enter the bank; the
//! TAM pair row is f32 in both paths and the int8 TAM MLP quantises it).
//! Tracks are kept compact and in ascending id order (survivors keep their
//! order, new tracks are appended), which is the row order of every score /
//! IoU matrix: row `i` is [`TrackBank::track`]`(i)`.
//!
//! **Ids.** `u32`, starting at 1 after [`TrackBank::new`] / [`TrackBank::reset`],
//! incremented per new track and never reused within a sequence (0 means
//! stuff / no instance). New tracks get ids in ascending tracklet index.
//!
//! **Frames and expiry.** `step` takes strictly increasing frame indices
//! (gaps allowed). A track last seen at frame `f` can be matched at frame `t`
//! iff `1 <= t - f <= T_hist`. After the step at frame `t` the bank keeps
//! exactly the tracks with `t - f < T_hist` (the others could never match
//! again), so it holds at most `T_hist x max_tracklets` tracks
//! ([`TrackBankConfig::safe_capacity`]); with that capacity
//! `CapacityExceeded` cannot happen.
//!
//! **Errors leave the bank unchanged**: every check (shapes, finiteness,
//! frame order, capacity, id space, scratch) happens before the first write,
//! so the next frame works.

use crate::arena::{Arena, ArenaPlan};
use crate::error::{check_capacity, check_index, check_len, checked_mul, Error, Result};
use crate::track::check_matrix;
use crate::track::encode::{pair_feature_len, pair_features, PairSide};
use crate::track::hungarian::{assign_max_by, assign_scratch_bytes, MAX_ABS_SCORE, UNMATCHED};
use crate::track::iou::{mask_iou, mask_iou_scratch_bytes, SharedScan};

/// Sizes and parameters of a [`TrackBank`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TrackBankConfig {
    /// Most tracks the bank holds.
    pub capacity: usize,
    /// Most thing tracklets per frame.
    pub max_tracklets: usize,
    /// Query width `D`.
    pub d: usize,
    /// Frames of history (`T_hist`, >= 1; the paper uses 4).
    pub t_hist: u32,
    /// Association threshold on the TAM score: pairs scoring below it are
    /// never matched (see [`crate::track::hungarian`]).
    pub threshold: f32,
}

const fn max(a: usize, b: usize) -> usize {
    if a > b {
        a
    } else {
        b
    }
}

const fn min(a: usize, b: usize) -> usize {
    if a < b {
        a
    } else {
        b
    }
}

impl TrackBankConfig {
    /// Default history length of the paper.
    pub const T_HIST_DEFAULT: u32 = 4;

    /// Capacity at which the bank can never overflow:
    /// `t_hist x max_tracklets` (see the module doc).
    pub const fn safe_capacity(max_tracklets: usize, t_hist: u32) -> usize {
        max_tracklets.saturating_mul(t_hist as usize)
    }

    /// Exact bytes [`TrackBank::new`] carves (ids, last frames, centroids,
    /// queries), from an aligned arena start.
    pub const fn storage_bytes(&self) -> usize {
        let c = self.capacity;
        ArenaPlan::new()
            .slice::<u32>(c)
            .slice::<u64>(c)
            .slice::<[f32; 3]>(c)
            .slice::<f32>(c.saturating_mul(self.d))
            .bytes()
    }

    /// Scratch of [`TrackBank::step`] (taken from a frame of its arena).
    pub const fn step_scratch_bytes(&self) -> usize {
        ArenaPlan::new()
            .slice::<u32>(self.capacity)
            .slice::<u32>(self.max_tracklets)
            .frame_bytes(assign_scratch_bytes(self.capacity, self.max_tracklets))
            .bytes()
    }

    /// Scratch of [`TrackBank::mask_iou`]: at most `min(capacity,
    /// max_tracklets)` tracks can have been seen on the previous frame.
    pub const fn iou_scratch_bytes(&self) -> usize {
        let r = min(self.capacity, self.max_tracklets);
        ArenaPlan::new()
            .slice::<u32>(r)
            .slice::<f32>(r.saturating_mul(self.max_tracklets))
            .frame_bytes(mask_iou_scratch_bytes(r, self.max_tracklets))
            .bytes()
    }

    /// Scratch of [`TrackBank::score_pairs`] (one pair row).
    pub const fn score_scratch_bytes(&self) -> usize {
        ArenaPlan::new()
            .slice::<f32>(pair_feature_len(self.d))
            .bytes()
    }

    /// Scratch enough for any one of `step`, `mask_iou`, `score_pairs`
    /// (each takes it from a frame, so they can share it).
    pub const fn scratch_bytes(&self) -> usize {
        max(
            self.step_scratch_bytes(),
            max(self.iou_scratch_bytes(), self.score_scratch_bytes()),
        )
    }
}

/// The current frame's thing tracklets: `n = centroids.len()` tracklets,
/// `queries` row-major `n x D`, centroids in metres in the common world
/// frame (computed by the caller from each tracklet's mask).
#[derive(Clone, Copy, Debug)]
pub struct Tracklets<'t> {
    /// `n x D` queries.
    pub queries: &'t [f32],
    /// `n` mask centroids.
    pub centroids: &'t [[f32; 3]],
}

impl Tracklets<'_> {
    /// Number of tracklets.
    pub fn len(&self) -> usize {
        self.centroids.len()
    }

    /// Whether there are none.
    pub fn is_empty(&self) -> bool {
        self.centroids.is_empty()
    }
}

/// A read-only view of one track.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TrackView<'b> {
    /// Track id (>= 1).
    pub id: u32,
    /// Query of its most recent occurrence (`D` values).
    pub query: &'b [f32],
    /// Mask centroid of its most recent occurrence.
    pub centroid: [f32; 3],
    /// Frame of its most recent occurrence.
    pub last_frame: u64,
}

/// What a [`TrackBank::step`] did.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct StepSummary {
    /// Tracklets associated with an existing track.
    pub matched: usize,
    /// Tracklets that started a new track.
    pub new: usize,
    /// Tracks dropped from the bank by expiry.
    pub expired: usize,
    /// Tracks in the bank after the step.
    pub tracks: usize,
}

/// The memory bank (see the module doc).
#[derive(Debug)]
pub struct TrackBank<'a> {
    cfg: TrackBankConfig,
    ids: &'a mut [u32],
    last: &'a mut [u64],
    centroids: &'a mut [[f32; 3]],
    queries: &'a mut [f32],
    len: usize,
    next_id: u32,
    last_step: Option<u64>,
}

impl<'a> TrackBank<'a> {
    /// An empty bank whose storage ([`TrackBankConfig::storage_bytes`]) is
    /// carved from `arena`.
    ///
    /// Errors: `InvalidParameter` `"track_bank.t_hist"` (0) or
    /// `"track_bank.threshold"` (non-finite or above 1e18 in magnitude);
    /// `CapacityExceeded` when `capacity x d` overflows; `ArenaTooSmall`.
    pub fn new(arena: &mut Arena<'a>, cfg: TrackBankConfig) -> Result<Self> {
        if cfg.t_hist == 0 {
            return Err(Error::InvalidParameter {
                what: "track_bank.t_hist",
                reason: "must be at least 1",
            });
        }
        if !cfg.threshold.is_finite() || cfg.threshold.abs() > MAX_ABS_SCORE {
            return Err(Error::InvalidParameter {
                what: "track_bank.threshold",
                reason: "must be finite with magnitude <= 1e18",
            });
        }
        let qn = checked_mul("track_bank.queries", cfg.capacity, cfg.d)?;
        let ids = arena.alloc_fill::<u32>(cfg.capacity, 0)?;
        let last = arena.alloc_fill::<u64>(cfg.capacity, 0)?;
        let centroids = arena.alloc_fill::<[f32; 3]>(cfg.capacity, [0.0; 3])?;
        let queries = arena.alloc_fill::<f32>(qn, 0.0)?;
        Ok(TrackBank {
            cfg,
            ids,
            last,
            centroids,
            queries,
            len: 0,
            next_id: 1,
            last_step: None,
        })
    }

    /// Starts a new sequence: no tracks, ids restart at 1, any frame index
    /// is accepted next.
    pub fn reset(&mut self) {
        self.len = 0;
        self.next_id = 1;
        self.last_step = None;
    }

    /// The configuration.
    pub fn config(&self) -> &TrackBankConfig {
        &self.cfg
    }

    /// Tracks currently held (rows of the score / IoU matrices).
    pub fn len(&self) -> usize {
        self.len
    }

    /// Whether the bank holds no track.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// The frame of the last successful `step` since `new` / `reset`.
    pub fn last_step_frame(&self) -> Option<u64> {
        self.last_step
    }

    /// The id the next new track will get.
    pub fn next_id(&self) -> u32 {
        self.next_id
    }

    /// Track `i` (`i < len()`), in ascending id order.
    pub fn track(&self, i: usize) -> Option<TrackView<'_>> {
        if i >= self.len {
            return None;
        }
        let d = self.cfg.d;
        Some(TrackView {
            id: self.ids[i],
            query: &self.queries[i * d..(i + 1) * d],
            centroid: self.centroids[i],
            last_frame: self.last[i],
        })
    }

    /// All tracks, in row order.
    pub fn tracks(&self) -> impl Iterator<Item = TrackView<'_>> + '_ {
        (0..self.len).filter_map(move |i| self.track(i))
    }

    /// Whether track `i` can be matched at `frame` (`1 <= frame - last <=
    /// T_hist`).
    pub fn is_live(&self, i: usize, frame: u64) -> bool {
        i < self.len && {
            let l = self.last[i];
            frame > l && frame - l <= self.cfg.t_hist as u64
        }
    }

    fn check_frame(&self, frame: u64) -> Result<()> {
        match self.last_step {
            Some(l) if frame <= l => Err(Error::InvalidParameter {
                what: "track_bank.frame",
                reason: "frame indices must strictly increase within a sequence",
            }),
            _ => Ok(()),
        }
    }

    fn check_tracklets(&self, t: &Tracklets) -> Result<usize> {
        let n = t.len();
        check_capacity("track_bank.tracklets", self.cfg.max_tracklets, n)?;
        check_matrix(
            "track_bank.tracklet_queries",
            (n, self.cfg.d),
            t.queries.len(),
        )?;
        Ok(n)
    }

    /// Mask IoU (rows = tracks, cols = the `n_tracklets` current tracklets)
    /// on the shared scan `frame - 1`, from the previous step's per-point
    /// track ids on that scan (`prev_ids`, 0 = none) and the current clip's
    /// per-point tracklet indices on it (`cur_tracklets`,
    /// [`crate::track::iou::NO_TRACKLET`] = none). Rows of tracks not seen at
    /// `frame - 1`, and every row when the last step was not at `frame - 1`
    /// (no shared scan), are 0.
    ///
    /// Errors: those of [`crate::track::iou::mask_iou`], `"track_bank.iou"`
    /// shape, `"track_bank.tracklets"` capacity, `"track_bank.frame"` order.
    pub fn mask_iou(
        &self,
        frame: u64,
        prev_ids: &[u32],
        cur_tracklets: &[u32],
        n_tracklets: usize,
        iou: &mut [f32],
        arena: &mut Arena,
    ) -> Result<()> {
        self.check_frame(frame)?;
        check_capacity("track_bank.tracklets", self.cfg.max_tracklets, n_tracklets)?;
        let scan = SharedScan {
            prev_ids,
            cur_tracklets,
        };
        scan.points()?;
        check_len("track_bank.iou", self.len * n_tracklets, iou.len())?;
        let shared = match (self.last_step, frame.checked_sub(1)) {
            (Some(l), Some(p)) if l == p => Some(p),
            _ => None,
        };
        let Some(prev_frame) = shared else {
            iou.fill(0.0);
            return Ok(());
        };
        let tracks = &self.last[..self.len];
        let r = tracks.iter().filter(|&&l| l == prev_frame).count();
        let mut f = arena.frame();
        let row_ids = f.alloc::<u32>(r)?;
        let compact = f.alloc::<f32>(r * n_tracklets)?;
        for (dst, (_, &id)) in row_ids.iter_mut().zip(
            tracks
                .iter()
                .zip(self.ids.iter())
                .filter(|(&l, _)| l == prev_frame),
        ) {
            *dst = id;
        }
        mask_iou(scan, row_ids, n_tracklets, compact, &mut f)?;
        let mut k = 0;
        for (out_row, &l) in iou.chunks_exact_mut(n_tracklets.max(1)).zip(tracks.iter()) {
            if l == prev_frame {
                out_row.copy_from_slice(&compact[k * n_tracklets..(k + 1) * n_tracklets]);
                k += 1;
            } else {
                out_row.fill(0.0);
            }
        }
        Ok(())
    }

    /// Writes the TAM pair row (see [`pair_features`]) of track `i` and
    /// tracklet `j` at `frame` with the given IoU, for a caller that batches
    /// rows through its TAM MLP. Errors: `OutOfRange` `"track_bank.track"` /
    /// `"track_bank.tracklet"`, `"track_bank.frame"` order, row / query
    /// shapes.
    pub fn pair_row(
        &self,
        frame: u64,
        i: usize,
        tracklets: &Tracklets,
        j: usize,
        iou: f32,
        row: &mut [f32],
    ) -> Result<()> {
        self.check_frame(frame)?;
        let n = self.check_tracklets(tracklets)?;
        check_index("track_bank.track", 0, i, self.len)?;
        check_index("track_bank.tracklet", 0, j, n)?;
        pair_features(
            self.pair_sides(i, tracklets, j),
            self.gap(frame, i),
            iou,
            row,
        )
    }

    /// Track `i` and tracklet `j` (indices checked by the caller) as the
    /// two sides of their TAM pair.
    fn pair_sides<'s>(&'s self, i: usize, t: &Tracklets<'s>, j: usize) -> [PairSide<'s>; 2] {
        let d = self.cfg.d;
        let track = PairSide {
            centroid: self.centroids[i],
            query: &self.queries[i * d..(i + 1) * d],
        };
        let tracklet = PairSide {
            centroid: t.centroids[j],
            query: &t.queries[j * d..(j + 1) * d],
        };
        [track, tracklet]
    }

    /// Frames from track `i`'s last occurrence to `frame`.
    fn gap(&self, frame: u64, i: usize) -> f32 {
        // frame > last_step >= last[i]: the gap is >= 1.
        frame.saturating_sub(self.last[i]) as f32
    }

    /// Scores every (track, tracklet) pair with `scorer` applied to its pair
    /// row (the f32 or int8 TAM MLP), row-major into `scores` (`len() x n`),
    /// in a fixed order (track-major). Rows of tracks not live at `frame`
    /// get NaN (never matched) without calling `scorer`. `iou`: the
    /// [`TrackBank::mask_iou`] matrix, or `None` for all-zero IoU. The
    /// scorer's error aborts and is returned.
    pub fn score_pairs<S: FnMut(&[f32]) -> Result<f32>>(
        &self,
        frame: u64,
        tracklets: &Tracklets,
        iou: Option<&[f32]>,
        mut scorer: S,
        scores: &mut [f32],
        arena: &mut Arena,
    ) -> Result<()> {
        self.check_frame(frame)?;
        let n = self.check_tracklets(tracklets)?;
        let cells = self.len * n;
        check_len("track_bank.scores", cells, scores.len())?;
        if let Some(m) = iou {
            check_len("track_bank.iou", cells, m.len())?;
        }
        let mut f = arena.frame();
        let row = f.alloc::<f32>(pair_feature_len(self.cfg.d))?;
        for i in 0..self.len {
            let live = self.is_live(i, frame);
            for j in 0..n {
                let k = i * n + j;
                scores[k] = if live {
                    let v = iou.map_or(0.0, |m| m[k]);
                    let sides = self.pair_sides(i, tracklets, j);
                    pair_features(sides, self.gap(frame, i), v, row)?;
                    scorer(row)?
                } else {
                    f32::NAN
                };
            }
        }
        Ok(())
    }

    /// One association step at `frame` (see the module doc): thresholded
    /// maximum-score assignment of the live tracks (rows of `scores`,
    /// `len() x n` row-major, rows of non-live tracks ignored) to the
    /// tracklets; matched tracks take the tracklet's query, centroid and
    /// `frame`; unmatched tracklets start new tracks; expired tracks are
    /// dropped. Writes each tracklet's track id to `ids` (`n`).
    ///
    /// Errors (bank unchanged): `"track_bank.frame"` order;
    /// `CapacityExceeded` `"track_bank.tracklets"` (`n > max_tracklets`),
    /// `"track_bank.tracks"` (the kept plus new tracks exceed `capacity`),
    /// `"track_bank.ids"` (the u32 id space is exhausted); `ShapeMismatch`
    /// `"track_bank.tracklet_queries"`, `"track_bank.scores"`,
    /// `"track_bank.ids"`; `NonFinite` `"track_bank.tracklet_centroids"` /
    /// `"track_bank.tracklet_queries"`; those of
    /// [`crate::track::hungarian::assign_max_by`] for the scores;
    /// `ArenaTooSmall` (needs [`TrackBankConfig::step_scratch_bytes`]).
    pub fn step(
        &mut self,
        frame: u64,
        tracklets: &Tracklets,
        scores: &[f32],
        ids: &mut [u32],
        arena: &mut Arena,
    ) -> Result<StepSummary> {
        self.check_frame(frame)?;
        let n = self.check_tracklets(tracklets)?;
        check_len("track_bank.scores", self.len * n, scores.len())?;
        check_len("track_bank.ids", n, ids.len())?;
        if let Some(k) = tracklets
            .centroids
            .iter()
            .position(|c| c.iter().any(|x| !x.is_finite()))
        {
            return Err(Error::NonFinite {
                what: "track_bank.tracklet_centroids",
                index: k,
            });
        }
        if let Some(k) = tracklets.queries.iter().position(|x| !x.is_finite()) {
            return Err(Error::NonFinite {
                what: "track_bank.tracklet_queries",
                index: k,
            });
        }
        let len = self.len;
        let mut f = arena.frame();
        let r2c = f.alloc::<u32>(len)?;
        let c2r = f.alloc_fill::<u32>(n, UNMATCHED)?;
        let matched = {
            let this = &*self;
            assign_max_by(
                (len, n),
                self.cfg.threshold,
                |i, j| {
                    if this.is_live(i, frame) {
                        scores[i * n + j]
                    } else {
                        f32::NAN
                    }
                },
                r2c,
                &mut f,
            )?
        };
        for (i, &c) in r2c.iter().enumerate() {
            if let Some(slot) = c2r.get_mut(c as usize) {
                *slot = i as u32;
            }
        }
        let new = n - matched;
        let t_hist = self.cfg.t_hist as u64;
        let kept = (0..len)
            .filter(|&i| r2c[i] != UNMATCHED || frame - self.last[i] < t_hist)
            .count();
        check_capacity("track_bank.tracks", self.cfg.capacity, kept + new)?;
        let last_new = self.next_id as u64 + new as u64;
        // Ids next_id .. next_id + new - 1 must fit in u32.
        if last_new > u32::MAX as u64 + 1 {
            return Err(Error::CapacityExceeded {
                what: "track_bank.ids",
                capacity: u32::MAX as usize,
                requested: usize::try_from(last_new - 1).unwrap_or(usize::MAX),
            });
        }

        // --- No error is possible from here on: mutate. ---
        let d = self.cfg.d;
        for (i, &c) in r2c.iter().enumerate() {
            let j = c as usize;
            if j < n {
                self.queries[i * d..(i + 1) * d]
                    .copy_from_slice(&tracklets.queries[j * d..(j + 1) * d]);
                self.centroids[i] = tracklets.centroids[j];
                self.last[i] = frame;
                ids[j] = self.ids[i];
            }
        }
        let mut w = 0;
        for i in 0..len {
            // Matched tracks have gap 0 < t_hist (t_hist >= 1).
            if frame - self.last[i] < t_hist {
                if w != i {
                    self.ids[w] = self.ids[i];
                    self.last[w] = self.last[i];
                    self.centroids[w] = self.centroids[i];
                    self.queries.copy_within(i * d..(i + 1) * d, w * d);
                }
                w += 1;
            }
        }
        let expired = len - w;
        for (j, &r) in c2r.iter().enumerate() {
            if r == UNMATCHED {
                let id = self.next_id;
                // Checked above: the last new id is <= u32::MAX.
                self.next_id = self.next_id.wrapping_add(1);
                self.ids[w] = id;
                self.last[w] = frame;
                self.centroids[w] = tracklets.centroids[j];
                self.queries[w * d..(w + 1) * d]
                    .copy_from_slice(&tracklets.queries[j * d..(j + 1) * d]);
                ids[j] = id;
                w += 1;
            }
        }
        self.len = w;
        self.last_step = Some(frame);
        Ok(StepSummary {
            matched,
            new,
            expired,
            tracks: w,
        })
    }
}
