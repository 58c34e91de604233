//! Tracking logic of 4D-Former's Tracklet Association Module (paper §3.3,
//! supplement A; DESIGN.md §1): the 64-D encodings and pair-feature row of
//! the TAM input ([`encode`]), mask IoU on the shared frame ([`iou`]), a
//! bounded thresholded Hungarian assignment ([`hungarian`]) and the memory
//! bank over `T_hist` frames that turns association scores into track ids
//! ([`bank`]).
//!
//! The TAM MLP itself is not here: [`bank::TrackBank::score_pairs`] takes
//! the pair scorer as a closure (the f32 or int8 MLP of the graph), and
//! [`bank::TrackBank::step`] takes the score matrix, so the association logic
//! is tested with given scores.
//!
//! Per frame, the graph does:
//! 1. `bank.mask_iou(frame, prev_ids_on_scan_t-1, cur_tracklets_on_scan_t-1,
//!    n, &mut iou, arena)`;
//! 2. `bank.score_pairs(frame, &tracklets, Some(&iou), mlp, &mut scores,
//!    arena)` (or batch [`bank::TrackBank::pair_row`] rows itself);
//! 3. `bank.step(frame, &tracklets, &scores, &mut ids, arena)`.
//!
//! No allocation, no panics, fixed capacities, deterministic (sequential:
//! these are small, `O(tracks x tracklets)` loops outside the hot path).

pub mod bank;
pub mod encode;
pub mod hungarian;
pub mod iou;

use crate::error::{check_len, checked_mul, Result};

/// `ShapeMismatch` `what` unless `len` is `rows * cols` (`CapacityExceeded`
/// when that overflows): the length check of every row-major matrix here.
fn check_matrix(what: &'static str, (rows, cols): (usize, usize), len: usize) -> Result<()> {
    check_len(what, checked_mul(what, rows, cols)?, len)
}

/// How a step's tracklets are scored against the bank's tracks.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Association {
    /// The learned TAM (paper §3.3): every live (track, tracklet) pair gets
    /// the MLP's score.
    #[default]
    Learned,
    /// The paper's ablation baseline (Tab. 6, "Mask IoU"): a pair's score
    /// is its mask IoU on the shared scan t-1, so only tracks seen on the
    /// previous frame can continue. Same threshold and assignment as the
    /// TAM's.
    MaskIou,
}

pub use bank::{StepSummary, TrackBank, TrackBankConfig, TrackView, Tracklets};
pub use encode::{enc64_centroid, enc64_gap, pair_feature_len, pair_features, PairSide, ENC_DIM};
pub use hungarian::{assign_max, assign_max_by, assign_scratch_bytes, UNMATCHED};
pub use iou::{mask_iou, mask_iou_scratch_bytes, SharedScan, NO_TRACKLET};
