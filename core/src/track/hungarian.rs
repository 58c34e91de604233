//! Bounded rectangular assignment maximising the total score, with a
//! threshold (Kuhn-Munkres in the shortest-augmenting-path form of
//! Jonker-Volgenant: one Dijkstra-like search per row, dual potentials,
//! `O(R^2 (C + R))` time for `R` rows and `C` columns, f32 arithmetic).
//!
//! **Semantics.** Rows (tracks) and columns (tracklets) are matched at most
//! once each. A pair may be matched only if its score `s >= threshold`; NaN
//! scores (and `-inf`) are below every threshold and never matched. Among all
//! such matchings the result maximises `sum over matched pairs of
//! (s - threshold)`, i.e. the total score when every unmatched row counts
//! `threshold`. This is solved exactly as a full assignment of the `R` rows
//! to `C + R` columns: real column `j` costs `-s[i][j]` (or is forbidden),
//! and row `i` alone may take its private "unmatched" column `C + i` at cost
//! `-threshold`. Forbidden cells are `+inf`; the private columns keep every
//! augmenting search finite, so a full assignment always exists. Rounding:
//! the potentials are f32 sums, so the total is optimal up to a few f32 ulps
//! of `R * max |s|` (exactly optimal when all sums are exact, e.g. scores on
//! a grid of multiples of 2^-k).
//!
//! **Ties (deterministic).** Rows are inserted in ascending index order; each
//! search scans columns in ascending index order and takes the **first**
//! column of minimal reduced cost (strict `<`), and real columns come before
//! the private "unmatched" columns. So on exact ties lower column indices
//! win, a tie between a pair at exactly `threshold` and staying unmatched is
//! resolved by that order, and the result is a fixed function of the input
//! bits (no FMA contraction, no platform-dependent operations): the same
//! assignment on every run, target and thread count.
//!
//! **Range.** `threshold` must be finite with `|threshold| <= MAX_ABS_SCORE`,
//! and every matchable score (`s >= threshold`) must be `<= MAX_ABS_SCORE`
//! (`+inf` included in the check), so that potentials stay far from f32
//! overflow (`(R + C) * 4 * 1e18 << 3.4e38`). Scores below the threshold may
//! be anything.

use crate::arena::{Arena, ArenaPlan};
use crate::error::{check_capacity, check_len, Error, Result};
use crate::track::check_matrix;

/// A row left unmatched in `row_to_col`.
pub const UNMATCHED: u32 = u32::MAX;

/// Largest allowed magnitude of the threshold and of any matchable score.
pub const MAX_ABS_SCORE: f32 = 1e18;

/// Exact scratch bytes of [`assign_max`] / [`assign_max_by`] (taken from an
/// [`Arena`] frame): potentials `u` (R+1), `v`, `minv` (C+R+1) as f32, the
/// column match `p` and the path `way` (C+R+1) as u32, the `used` flags
/// (C+R+1) as u8.
pub const fn assign_scratch_bytes(n_rows: usize, n_cols: usize) -> usize {
    let m1 = n_cols + n_rows + 1;
    ArenaPlan::new()
        .slice::<f32>(n_rows + 1)
        .slice::<f32>(m1)
        .slice::<f32>(m1)
        .slice::<u32>(m1)
        .slice::<u32>(m1)
        .slice::<u8>(m1)
        .bytes()
}

/// [`assign_max_by`] on a row-major `n_rows x n_cols` score matrix.
///
/// Errors: `ShapeMismatch` `"assign.scores"` (length is not
/// `n_rows * n_cols`), and those of [`assign_max_by`].
pub fn assign_max(
    scores: &[f32],
    (n_rows, n_cols): (usize, usize),
    threshold: f32,
    row_to_col: &mut [u32],
    arena: &mut Arena,
) -> Result<usize> {
    check_matrix("assign.scores", (n_rows, n_cols), scores.len())?;
    let score = |i: usize, j: usize| scores[i * n_cols + j];
    assign_max_by((n_rows, n_cols), threshold, score, row_to_col, arena)
}

/// Thresholded maximum-score assignment (see the module doc) of `n_rows`
/// rows to `n_cols` columns on the scores `score(i, j)`, `i < n_rows`,
/// `j < n_cols` (called only with such indices, possibly several times per
/// cell: it must be a pure function).
///
/// Writes `row_to_col[i]` = matched column or [`UNMATCHED`] and returns the
/// number of matched pairs. Empty dims are fine (everything unmatched).
///
/// Errors: `ShapeMismatch` `"assign.row_to_col"`; `CapacityExceeded`
/// `"assign.size"` when `n_rows + n_cols + 1 > u32::MAX`; `InvalidParameter`
/// `"assign.threshold"` / `"assign.scores"` for values outside the range of
/// the module doc; `ArenaTooSmall` (needs [`assign_scratch_bytes`]).
/// `row_to_col` is untouched on error.
pub fn assign_max_by<F: Fn(usize, usize) -> f32>(
    (n_rows, n_cols): (usize, usize),
    threshold: f32,
    score: F,
    row_to_col: &mut [u32],
    arena: &mut Arena,
) -> Result<usize> {
    check_len("assign.row_to_col", n_rows, row_to_col.len())?;
    let m = n_cols
        .checked_add(n_rows)
        .and_then(|m| m.checked_add(1))
        .ok_or(Error::CapacityExceeded {
            what: "assign.size",
            capacity: u32::MAX as usize,
            requested: usize::MAX,
        })?;
    check_capacity("assign.size", u32::MAX as usize, m)?;
    if !threshold.is_finite() || threshold.abs() > MAX_ABS_SCORE {
        return Err(Error::InvalidParameter {
            what: "assign.threshold",
            reason: "must be finite with magnitude <= 1e18",
        });
    }
    for i in 0..n_rows {
        for j in 0..n_cols {
            let s = score(i, j);
            // NaN compares false: never matchable, never an error.
            if s >= threshold && s > MAX_ABS_SCORE {
                return Err(Error::InvalidParameter {
                    what: "assign.scores",
                    reason: "a score >= threshold is above 1e18 (or +inf)",
                });
            }
        }
    }
    if n_rows == 0 {
        return Ok(0);
    }
    // m = number of columns + 1 (index 0 is the virtual start column).
    let mut f = arena.frame();
    let u = f.alloc_fill::<f32>(n_rows + 1, 0.0)?;
    let v = f.alloc_fill::<f32>(m, 0.0)?;
    let minv = f.alloc_fill::<f32>(m, f32::INFINITY)?;
    let p = f.alloc_fill::<u32>(m, 0)?;
    let way = f.alloc_fill::<u32>(m, 0)?;
    let used = f.alloc_fill::<u8>(m, 0)?;

    // Cost of (1-based row i, 1-based column j); +inf = forbidden.
    let cost = |i: usize, j: usize| -> f32 {
        let (r, c) = (i - 1, j - 1);
        if c < n_cols {
            let s = score(r, c);
            if s >= threshold {
                -s
            } else {
                f32::INFINITY
            }
        } else if c - n_cols == r {
            -threshold
        } else {
            f32::INFINITY
        }
    };

    for i in 1..=n_rows {
        p[0] = i as u32;
        let mut j0 = 0usize;
        minv.fill(f32::INFINITY);
        used.fill(0);
        loop {
            used[j0] = 1;
            let i0 = p[j0] as usize;
            let mut delta = f32::INFINITY;
            let mut j1 = 0usize;
            for j in 1..m {
                if used[j] == 0 {
                    let cur = cost(i0, j) - u[i0] - v[j];
                    if cur < minv[j] {
                        minv[j] = cur;
                        way[j] = j0 as u32;
                    }
                    if minv[j] < delta {
                        delta = minv[j];
                        j1 = j;
                    }
                }
            }
            if j1 == 0 {
                // Unreachable: an unvisited private column of a visited row
                // is always finite. Kept as an error, never a hang.
                return Err(Error::InvalidParameter {
                    what: "assign.scores",
                    reason: "no finite augmenting path",
                });
            }
            for j in 0..m {
                if used[j] != 0 {
                    u[p[j] as usize] += delta;
                    v[j] -= delta;
                } else {
                    minv[j] -= delta;
                }
            }
            j0 = j1;
            if p[j0] == 0 {
                break;
            }
        }
        // Augment along the path back to the virtual column 0.
        while j0 != 0 {
            let j1 = way[j0] as usize;
            p[j0] = p[j1];
            j0 = j1;
        }
    }

    row_to_col.fill(UNMATCHED);
    let mut matched = 0;
    for (j, &r) in p.iter().enumerate().take(n_cols + 1).skip(1) {
        if r != 0 {
            row_to_col[r as usize - 1] = (j - 1) as u32;
            matched += 1;
        }
    }
    Ok(matched)
}
