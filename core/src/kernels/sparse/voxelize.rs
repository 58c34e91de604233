//! Voxelisation of a point cloud and the stride-2 downsample of a voxel set.
//!
//! - [`voxelize`]: point `p` (f32 x, y, z) -> voxel `floor(p / voxel_size)`
//!   per axis (division in f32, then [`crate::fmath::floor`]), unique voxels
//!   in first-seen order, and the voxel index of every point. Points with a
//!   non-finite coordinate, or outside the grid's half-open range
//!   `[min, max)` on some axis, are not voxelised: their index is
//!   [`NO_VOXEL`] and they are counted in [`VoxelizeStats`].
//! - [`downsample2`]: voxel set at stride `s` -> voxel set at stride `2s`,
//!   `unique(floor(c / 2))` (floor division, also for negative coordinates:
//!   `floor(-1 / 2) = -1`), in first-seen order, with each fine voxel's
//!   parent index.
//!
//! Both are sequential by design: first-seen order is defined by the input
//! order, and building it in one pass keeps it deterministic.

use crate::error::{capacity_full, check_len, Error, Result};
use crate::fmath;
use crate::kernels::sparse::hash::{CoordHash, COORD_MAX, COORD_MIN};

/// Voxel index of a point that was not voxelised (non-finite or out of range).
pub const NO_VOXEL: u32 = u32::MAX;

/// The voxel grid: cell size and the half-open range of points kept.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct VoxelGrid {
    /// Edge length of a voxel (finite, > 0), e.g. 0.1 m.
    pub voxel_size: f32,
    /// Smallest kept coordinate per axis (inclusive).
    pub min: [f32; 3],
    /// Bound per axis (exclusive); `min < max`.
    pub max: [f32; 3],
}

impl VoxelGrid {
    /// A checked grid (see [`VoxelGrid::validate`]).
    pub fn new(voxel_size: f32, min: [f32; 3], max: [f32; 3]) -> Result<Self> {
        let g = VoxelGrid {
            voxel_size,
            min,
            max,
        };
        g.validate()?;
        Ok(g)
    }

    /// Checks that the voxel size is finite and > 0, that `min < max` are
    /// finite on every axis and that every kept point's voxel coordinate is
    /// packable (`floor(min / voxel_size)` and `floor(max / voxel_size)` in
    /// [`COORD_MIN`, `COORD_MAX`]; division is monotone, so every point in
    /// range then maps inside).
    pub fn validate(&self) -> Result<()> {
        if !(self.voxel_size.is_finite() && self.voxel_size > 0.0) {
            return Err(Error::InvalidParameter {
                what: "voxelize.voxel_size",
                reason: "must be finite and > 0",
            });
        }
        for axis in 0..3 {
            let (lo, hi) = (self.min[axis], self.max[axis]);
            if !lo.is_finite() {
                return Err(Error::NonFinite {
                    what: "voxelize.grid.min",
                    index: axis,
                });
            }
            if !hi.is_finite() {
                return Err(Error::NonFinite {
                    what: "voxelize.grid.max",
                    index: axis,
                });
            }
            if lo >= hi {
                return Err(Error::InvalidParameter {
                    what: "voxelize.grid",
                    reason: "min must be < max on every axis",
                });
            }
            for (what, v) in [("voxelize.grid.min", lo), ("voxelize.grid.max", hi)] {
                let c = fmath::floor(v / self.voxel_size);
                if !(c >= COORD_MIN as f32 && c <= COORD_MAX as f32) {
                    return Err(Error::OutOfRange {
                        what,
                        index: axis,
                        // c is finite here only if in i64 range; clamp for the report.
                        value: if c.is_finite() { c as i64 } else { i64::MAX },
                        min: COORD_MIN as i64,
                        max: COORD_MAX as i64,
                    });
                }
            }
        }
        Ok(())
    }
}

/// What [`voxelize`] did.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct VoxelizeStats {
    /// Unique voxels written (a prefix of the coordinate buffer).
    pub voxels: usize,
    /// Points dropped because a coordinate was NaN or infinite.
    pub non_finite: usize,
    /// Finite points dropped because they lie outside the grid range.
    pub out_of_range: usize,
}

impl VoxelizeStats {
    /// All dropped points (their index is [`NO_VOXEL`]).
    pub fn dropped(&self) -> usize {
        self.non_finite + self.out_of_range
    }
}

/// The voxel of a point already known to be finite and inside `grid`.
#[inline]
fn voxel_of(p: [f32; 3], vs: f32) -> [i32; 3] {
    // Inside the validated range: floor(p / vs) is an integer-valued float in
    // [COORD_MIN, COORD_MAX] (|.| < 2^23, so fmath::floor is exact) and the
    // cast is exact.
    [
        fmath::floor(p[0] / vs) as i32,
        fmath::floor(p[1] / vs) as i32,
        fmath::floor(p[2] / vs) as i32,
    ]
}

/// Voxelises `points` (`row_len` floats per point, x y z first, e.g. 4 for
/// KITTI's x y z remission) on `grid`.
///
/// Writes the unique voxels in first-seen order to the prefix
/// `coords[..stats.voxels]`, the voxel index (or [`NO_VOXEL`]) of every
/// point to `point_voxel` (one per point), and leaves `hash` mapping each
/// voxel coordinate to its index (it is cleared first). The voxel capacity
/// is `min(coords.len(), hash.capacity())`; more voxels give
/// `CapacityExceeded` ("voxelize.voxels").
pub fn voxelize(
    points: &[f32],
    row_len: usize,
    grid: &VoxelGrid,
    hash: &mut CoordHash<'_>,
    coords: &mut [[i32; 3]],
    point_voxel: &mut [u32],
) -> Result<VoxelizeStats> {
    grid.validate()?;
    if row_len < 3 {
        return Err(Error::InvalidParameter {
            what: "voxelize.row_len",
            reason: "points need at least x, y, z",
        });
    }
    let n = points.len() / row_len;
    check_len("voxelize.points", n * row_len, points.len())?;
    check_len("voxelize.point_voxel", n, point_voxel.len())?;
    hash.clear();
    let cap = coords.len().min(hash.capacity());
    let mut stats = VoxelizeStats::default();
    for (row, pv) in points.chunks_exact(row_len).zip(point_voxel.iter_mut()) {
        let p = [row[0], row[1], row[2]];
        *pv = NO_VOXEL;
        if !(p[0].is_finite() && p[1].is_finite() && p[2].is_finite()) {
            stats.non_finite += 1;
            continue;
        }
        let inside = (0..3).all(|a| p[a] >= grid.min[a] && p[a] < grid.max[a]);
        if !inside {
            stats.out_of_range += 1;
            continue;
        }
        let c = voxel_of(p, grid.voxel_size);
        let full = capacity_full("voxelize.voxels", cap);
        let (idx, inserted) = match hash.insert_or_get(c) {
            Ok(r) => r,
            Err(Error::CapacityExceeded { .. }) => return Err(full),
            Err(e) => return Err(e),
        };
        if inserted {
            let slot = coords.get_mut(idx as usize).ok_or(full)?;
            *slot = c;
            stats.voxels += 1;
        }
        *pv = idx;
    }
    Ok(stats)
}

/// `floor(c / 2)` per axis (arithmetic shift: floor division, so
/// `-1 -> -1`, `-2 -> -1`, `-3 -> -2`).
#[inline]
pub fn parent_coord(c: [i32; 3]) -> [i32; 3] {
    [c[0] >> 1, c[1] >> 1, c[2] >> 1]
}

/// Offset id of `c` inside its parent's 2x2x2 block, `c - 2 * floor(c / 2)`
/// in `{0,1}^3`, z-major: `id = 4 * dz + 2 * dy + dx` (same order as the
/// k2 kernel offsets of `kernel_map`).
#[inline]
pub fn child_offset(c: [i32; 3]) -> u8 {
    (((c[2] & 1) << 2) | ((c[1] & 1) << 1) | (c[0] & 1)) as u8
}

/// Stride-2 downsample: writes `unique(floor(c / 2))` of `fine` in
/// first-seen order to the prefix of `coarse` (count returned), each fine
/// voxel's coarse index to `parent` (one per fine voxel), and leaves `hash`
/// (cleared first) mapping coarse coordinates to coarse indices. Capacity is
/// `min(coarse.len(), hash.capacity())` ("downsample.voxels").
pub fn downsample2(
    fine: &[[i32; 3]],
    hash: &mut CoordHash<'_>,
    coarse: &mut [[i32; 3]],
    parent: &mut [u32],
) -> Result<usize> {
    check_len("downsample.parent", fine.len(), parent.len())?;
    hash.clear();
    let cap = coarse.len().min(hash.capacity());
    let full = capacity_full("downsample.voxels", cap);
    let mut n = 0;
    for (c, p) in fine.iter().zip(parent.iter_mut()) {
        let pc = parent_coord(*c);
        let (idx, inserted) = match hash.insert_or_get(pc) {
            Ok(r) => r,
            Err(Error::CapacityExceeded { .. }) => return Err(full),
            Err(e) => return Err(e),
        };
        if inserted {
            *coarse.get_mut(idx as usize).ok_or(full)? = pc;
            n += 1;
        }
        *p = idx;
    }
    Ok(n)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn floor_division_for_negatives() {
        assert_eq!(parent_coord([-1, -2, -3]), [-1, -1, -2]);
        assert_eq!(parent_coord([0, 1, 2]), [0, 0, 1]);
        assert_eq!(child_offset([-1, 0, 1]), 0b101);
        assert_eq!(child_offset([1, 1, 0]), 0b011);
    }
}
