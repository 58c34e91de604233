//! Mask IoU on the frame two consecutive clips share (scan t-1): the
//! previous clip's per-point instance (track) ids vs the current clip's
//! per-point tracklet indices, for the same points in the same order.
//!
//! One pass over the points fills a bounded count table of
//! `(rows + 1) x (cols + 1)` `u32` cells: row `rows` collects points whose
//! previous id is 0 (stuff / no instance) or not one of `row_ids`, column
//! `cols` collects points with no current tracklet ([`NO_TRACKLET`]). Then
//! `area(track) = row sum`, `area(tracklet) = column sum` and
//! `IoU = inter / (area_track + area_tracklet - inter)`, evaluated in f64 and
//! rounded once to f32 (so it is the correctly rounded ratio). A pair with an
//! empty union has IoU 0. The table lives in an [`Arena`] frame of
//! [`mask_iou_scratch_bytes`].

use crate::arena::{Arena, ArenaPlan};
use crate::error::{check_capacity, check_index, check_len, checked_mul, Error, Result};
use crate::track::check_matrix;

/// Current-tracklet label of a point that belongs to no thing tracklet.
pub const NO_TRACKLET: u32 = u32::MAX;

/// The per-point labels of the scan two consecutive clips share, for the
/// same points in the same order.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct SharedScan<'a> {
    /// `prev_ids[p]`: track id of point `p` in the previous clip (0 = none).
    pub prev_ids: &'a [u32],
    /// `cur_tracklets[p]`: tracklet index of point `p` in the current clip,
    /// or [`NO_TRACKLET`].
    pub cur_tracklets: &'a [u32],
}

impl SharedScan<'_> {
    /// The number of points: `ShapeMismatch` `"mask_iou.cur_tracklets"`
    /// unless both labellings have one label per point.
    pub fn points(&self) -> Result<usize> {
        let n = self.prev_ids.len();
        check_len("mask_iou.cur_tracklets", n, self.cur_tracklets.len())?;
        Ok(n)
    }
}

/// Exact scratch bytes of [`mask_iou`] for `n_rows` tracks and `n_cols`
/// tracklets (the count table).
pub const fn mask_iou_scratch_bytes(n_rows: usize, n_cols: usize) -> usize {
    ArenaPlan::new()
        .slice::<u32>((n_rows + 1) * (n_cols + 1))
        .bytes()
}

/// Mask IoU of every (track, tracklet) pair on the shared scan `scan`
/// (whose tracklet indices are `< n_cols` or [`NO_TRACKLET`]).
///
/// - `row_ids`: the track ids of the rows, strictly ascending and nonzero
///   (found by binary search); ids in `prev_ids` not among them count as
///   "no track";
/// - `iou`: output, `row_ids.len() x n_cols` row-major.
///
/// Errors: `ShapeMismatch` (`"mask_iou.cur_tracklets"`, `"mask_iou.iou"`),
/// `CapacityExceeded` (`"mask_iou.points"` above `u32::MAX` points),
/// `InvalidParameter` (`"mask_iou.row_ids"` not strictly ascending or 0),
/// `OutOfRange` (`"mask_iou.cur_tracklets"` index `>= n_cols`),
/// `ArenaTooSmall`. Nothing is written to `iou` on error.
pub fn mask_iou(
    scan: SharedScan<'_>,
    row_ids: &[u32],
    n_cols: usize,
    iou: &mut [f32],
    arena: &mut Arena,
) -> Result<()> {
    let n_pts = scan.points()?;
    check_capacity("mask_iou.points", u32::MAX as usize, n_pts)?;
    let n_rows = row_ids.len();
    check_matrix("mask_iou.iou", (n_rows, n_cols), iou.len())?;
    let mut prev = 0u32;
    for &id in row_ids {
        if id <= prev {
            return Err(Error::InvalidParameter {
                what: "mask_iou.row_ids",
                reason: "track ids must be nonzero and strictly ascending",
            });
        }
        prev = id;
    }
    let stride = n_cols.checked_add(1).ok_or(Error::CapacityExceeded {
        what: "mask_iou.n_cols",
        capacity: usize::MAX - 1,
        requested: n_cols,
    })?;
    let cells = checked_mul("mask_iou.table", n_rows + 1, stride)?;
    let mut frame = arena.frame();
    let table = frame.alloc_zeroed::<u32>(cells)?;
    let labels = scan.prev_ids.iter().zip(scan.cur_tracklets.iter());
    for (p, (&id, &t)) in labels.enumerate() {
        let c = if t == NO_TRACKLET {
            n_cols
        } else {
            check_index("mask_iou.cur_tracklets", p, t as usize, n_cols)?;
            t as usize
        };
        let r = if id == 0 {
            n_rows
        } else {
            row_ids.binary_search(&id).unwrap_or(n_rows)
        };
        // At most u32::MAX points in total, so no cell overflows.
        table[r * stride + c] += 1;
    }
    // Fold every track row into the last row, which then holds the column
    // sums (tracklet areas; <= n_pts <= u32::MAX, no overflow).
    let (tracks, other) = table.split_at_mut(n_rows * stride);
    for trow in tracks.chunks_exact(stride) {
        for (o, &x) in other.iter_mut().zip(trow.iter()) {
            *o += x;
        }
    }
    for (out_row, trow) in iou
        .chunks_exact_mut(n_cols.max(1))
        .zip(tracks.chunks_exact(stride))
    {
        let area_r: u64 = trow.iter().map(|&x| x as u64).sum();
        for ((o, &inter), &area_c) in out_row.iter_mut().zip(trow.iter()).zip(other.iter()) {
            // inter <= min(area_r, area_c), so the union is >= 0.
            let union = area_r + area_c as u64 - inter as u64;
            *o = if union == 0 {
                0.0
            } else {
                (inter as f64 / union as f64) as f32
            };
        }
    }
    Ok(())
}
