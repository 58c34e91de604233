//! Point-to-voxel scatter-mean (p2v): every voxel's feature row is the mean
//! of the feature rows of the points that fall in it.
//!
//! Inputs: point features `N x C` (row-major), the per-point voxel index
//! `point_voxel: &[u32]` (`N` entries; [`NOT_VOXELISED`] = the point is in no
//! voxel and is skipped) and the voxel count `V`. Output: `V x C`.
//!
//! Structure (partition-invariant and thread-safe without atomics):
//! 1. [`VoxelPoints::build`] inverts `point_voxel` into a CSR "voxel -> its
//!    points" by a stable counting sort (sequential, O(N + V)) into scratch
//!    of [`scatter_mean_scratch_bytes`]; each voxel's points are listed in
//!    ascending point order. Every index is checked `< V` here. The map can
//!    serve several feature tensors over the same points.
//! 2. The kernels split the OUTPUT voxel rows into parts; each voxel sums its
//!    own points in point order and divides, so any number of parts gives
//!    bit-identical results (f32 included).
//!
//! Voxels with no points get real 0 (f32 `0.0`, int8 the output zero point).
//!
//! f32: the sum is taken in f32 in ascending point order, then divided by the
//! count (as f32; exact for counts below 2^24). NaN (or +-inf) in a point's
//! feature propagates into its voxel's value for that channel (inf - inf
//! gives NaN); other voxels are unaffected.
//!
//! int8: see [`ScatterMeanI8`] for the arithmetic, its single rounding and
//! its error bound.

use crate::arena::Arena;
use crate::error::{check_capacity, check_index, check_len, checked_mul, Error, Result};
use crate::exec::{for_each_row_part, Executor};
use crate::fixedpoint::{sat_i32, sat_i8, QuantParams, Requant, Rescale};

/// Marks a point that belongs to no voxel (skipped by the scatter).
pub const NOT_VOXELISED: u32 = u32::MAX;

/// Most points one voxel may hold for the int8 kernel: the i32 sum of
/// `(q - zp_in)`, each in [-255, 255], stays below 2^31 when
/// `count x 255 <= 2^31 - 1`, i.e. `count <= 8_421_504`.
pub const MAX_POINTS_PER_VOXEL_I8: usize = (i32::MAX as usize) / 255;

/// Scratch the CSR of [`VoxelPoints::build`] needs, in bytes, as `u32`s:
/// `V + 1` offsets followed by `N` point indices (`4 (N + V + 1)` bytes). In
/// the [`crate::arena::ArenaPlan`] layout this is
/// `ArenaPlan::new().slice::<u32>(n_voxels + 1).slice::<u32>(n_points)`
/// (no padding: both are `u32`), which is what [`VoxelPoints::build_in`]
/// allocates. Saturates instead of overflowing.
pub const fn scatter_mean_scratch_bytes(n_points: usize, n_voxels: usize) -> usize {
    scatter_mean_scratch_len(n_points, n_voxels).saturating_mul(4)
}

/// The same scratch as a number of `u32` elements: `N + V + 1` (saturating).
pub const fn scatter_mean_scratch_len(n_points: usize, n_voxels: usize) -> usize {
    n_points.saturating_add(n_voxels).saturating_add(1)
}

/// `N + V + 1`, or `CapacityExceeded` when it overflows `usize` (possible on
/// 32-bit targets even with `N, V <= u32::MAX`).
fn scratch_len_checked(n_points: usize, n_voxels: usize) -> Result<usize> {
    n_points
        .checked_add(n_voxels)
        .and_then(|x| x.checked_add(1))
        .ok_or(Error::CapacityExceeded {
            what: "scatter_mean.scratch",
            capacity: usize::MAX,
            requested: usize::MAX,
        })
}

/// The voxel -> points map (CSR) of one voxelisation: voxel `v`'s points are
/// `points[offsets[v] .. offsets[v + 1]]`, in ascending point order.
#[derive(Clone, Copy, Debug)]
pub struct VoxelPoints<'a> {
    /// `V + 1` non-decreasing offsets into `points`, `offsets[0] == 0`.
    offsets: &'a [u32],
    /// The voxelised points grouped by voxel (length `offsets[V]`).
    points: &'a [u32],
    /// `N`: points in the scan, voxelised or not (feature rows).
    n_points: usize,
    /// Largest number of points in one voxel.
    max_count: usize,
}

impl<'a> VoxelPoints<'a> {
    /// Builds the map from `point_voxel` (`N` entries, each `< n_voxels` or
    /// [`NOT_VOXELISED`]) into caller scratch of at least
    /// [`scatter_mean_scratch_len`]`(N, V)` `u32`s (only that prefix is used).
    ///
    /// Errors: `CapacityExceeded` for `N` or `V` above `u32::MAX` or a short
    /// scratch (`"scatter_mean.scratch"`); `OutOfRange` naming the first
    /// point whose index is `>= n_voxels` (and not [`NOT_VOXELISED`]).
    pub fn build(point_voxel: &[u32], n_voxels: usize, scratch: &'a mut [u32]) -> Result<Self> {
        let n = point_voxel.len();
        check_capacity("scatter_mean.points", u32::MAX as usize, n)?;
        check_capacity("scatter_mean.voxels", u32::MAX as usize, n_voxels)?;
        let need = scratch_len_checked(n, n_voxels)?;
        check_capacity("scatter_mean.scratch", scratch.len(), need)?;
        // Validate every index before any is used.
        for (p, &v) in point_voxel.iter().enumerate() {
            if v != NOT_VOXELISED {
                check_index("scatter_mean.point_voxel", p, v as usize, n_voxels)?;
            }
        }
        let (offsets, rest) = scratch[..need].split_at_mut(n_voxels + 1);
        // Counting sort. (1) counts in offsets[v + 1].
        offsets.fill(0);
        for &v in point_voxel {
            if v != NOT_VOXELISED {
                offsets[v as usize + 1] += 1; // total <= N <= u32::MAX
            }
        }
        // (2) exclusive prefix sum: offsets[v] = start of voxel v.
        let mut max_count = 0usize;
        for v in 0..n_voxels {
            max_count = max_count.max(offsets[v + 1] as usize);
            offsets[v + 1] += offsets[v];
        }
        let total = offsets[n_voxels] as usize; // <= N
        let points = &mut rest[..total];
        // (3) stable fill in ascending point order, offsets[v] used as the
        // cursor of voxel v; afterwards offsets[v] = end of v = start of v+1.
        for (p, &v) in point_voxel.iter().enumerate() {
            if v != NOT_VOXELISED {
                let slot = &mut offsets[v as usize];
                points[*slot as usize] = p as u32; // slot < offsets_end(v) <= total
                *slot += 1;
            }
        }
        // (4) shift back so that offsets[v] is the start again.
        for v in (1..=n_voxels).rev() {
            offsets[v] = offsets[v - 1];
        }
        offsets[0] = 0;
        Ok(VoxelPoints {
            offsets,
            points,
            n_points: n,
            max_count,
        })
    }

    /// [`VoxelPoints::build`] with the scratch carved from `arena`
    /// (`ArenaTooSmall` with the exact total when it does not fit).
    pub fn build_in(arena: &mut Arena<'a>, point_voxel: &[u32], n_voxels: usize) -> Result<Self> {
        let n = point_voxel.len();
        check_capacity("scatter_mean.points", u32::MAX as usize, n)?;
        check_capacity("scatter_mean.voxels", u32::MAX as usize, n_voxels)?;
        let scratch = arena.alloc::<u32>(scratch_len_checked(n, n_voxels)?)?;
        Self::build(point_voxel, n_voxels, scratch)
    }

    /// `V`.
    pub fn n_voxels(&self) -> usize {
        self.offsets.len().saturating_sub(1)
    }

    /// `N` (voxelised or not).
    pub fn n_points(&self) -> usize {
        self.n_points
    }

    /// Number of points that fell in a voxel.
    pub fn n_voxelised(&self) -> usize {
        self.points.len()
    }

    /// Largest number of points in one voxel.
    pub fn max_count(&self) -> usize {
        self.max_count
    }

    /// Voxel `v`'s points in ascending order (empty for `v >= V`).
    pub fn points_of(&self, v: usize) -> &'a [u32] {
        match (self.offsets.get(v), self.offsets.get(v + 1)) {
            (Some(&a), Some(&b)) => self.points.get(a as usize..b as usize).unwrap_or(&[]),
            _ => &[],
        }
    }

    fn check_features(&self, features: usize, out: usize, channels: usize) -> Result<()> {
        check_len(
            "scatter_mean.features",
            checked_mul("scatter_mean.features", self.n_points, channels)?,
            features,
        )?;
        check_len(
            "scatter_mean.out",
            checked_mul("scatter_mean.out", self.n_voxels(), channels)?,
            out,
        )
    }
}

/// The element policy of the one scatter-mean loop: how a voxel channel
/// accumulates its points' values (in ascending point order) and turns the
/// sum into the mean. `count == 0` is an empty voxel (real 0).
pub trait MeanPolicy: Sync {
    /// Feature and output element.
    type T: Copy + Send + Sync;
    /// Accumulator of one voxel channel.
    type Acc: Copy;
    /// The empty sum.
    const ZERO: Self::Acc;
    /// `acc + x`.
    fn add(&self, acc: Self::Acc, x: Self::T) -> Self::Acc;
    /// The mean of `count` values summing to `acc`.
    fn mean(&self, acc: Self::Acc, count: usize) -> Self::T;
    /// What the policy needs of the map beyond the shapes.
    fn check(&self, _map: &VoxelPoints<'_>) -> Result<()> {
        Ok(())
    }
}

/// f32 scatter-mean: `out[v][c] = (sum over v's points p, ascending, of
/// features[p][c]) / count(v)`, summed in f32, divided by the count as
/// f32; empty voxels get `0.0`. NaN/inf propagate into their voxel (see
/// the module doc).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ScatterMeanF32;

impl MeanPolicy for ScatterMeanF32 {
    type T = f32;
    type Acc = f32;
    const ZERO: f32 = 0.0;
    #[inline(always)]
    fn add(&self, acc: f32, x: f32) -> f32 {
        acc + x
    }
    #[inline(always)]
    fn mean(&self, acc: f32, count: usize) -> f32 {
        if count == 0 {
            0.0
        } else {
            acc / count as f32
        }
    }
}

impl MeanPolicy for ScatterMeanI8 {
    type T = i8;
    type Acc = i32;
    const ZERO: i32 = 0;
    #[inline(always)]
    fn add(&self, acc: i32, x: i8) -> i32 {
        // Q31.0; |sum| <= count x 255 < 2^31 (see `check`).
        acc + (x as i32 - self.zp_in)
    }
    #[inline(always)]
    fn mean(&self, acc: i32, count: usize) -> i8 {
        // count <= MAX_POINTS_PER_VOXEL_I8 (checked below).
        ScatterMeanI8::mean(self, acc, count as u32)
    }
    fn check(&self, map: &VoxelPoints<'_>) -> Result<()> {
        // Bounds the i32 sum (see ScatterMeanI8), for any channel count.
        check_capacity(
            "scatter_mean.points_per_voxel",
            MAX_POINTS_PER_VOXEL_I8,
            map.max_count(),
        )
    }
}

/// Scatter-mean in any precision ([`ScatterMeanF32`], [`ScatterMeanI8`]:
/// int8 with its arithmetic, empty voxels get `zp_out`, real 0). The one
/// loop: output voxel rows split through `exec`, each voxel channel summing
/// its own points in point order (partition invariant).
///
/// Shapes: `features` is `map.n_points() x channels`, `out` is
/// `map.n_voxels() x channels` (`ShapeMismatch` otherwise). int8:
/// `CapacityExceeded` (`"scatter_mean.points_per_voxel"`) when a voxel
/// holds more than [`MAX_POINTS_PER_VOXEL_I8`] points (checked for any
/// `channels`).
pub fn scatter_mean<P: MeanPolicy>(
    exec: &impl Executor,
    policy: &P,
    map: &VoxelPoints<'_>,
    features: &[P::T],
    channels: usize,
    out: &mut [P::T],
) -> Result<()> {
    map.check_features(features.len(), out.len(), channels)?;
    policy.check(map)?;
    let c_n = channels;
    for_each_row_part(
        exec,
        map.n_voxels(),
        c_n,
        out,
        &mut [] as &mut [u8],
        0,
        |part| {
            if c_n == 0 {
                return;
            }
            for (v, row) in part.rows.clone().zip(part.out.chunks_exact_mut(c_n)) {
                let pts = map.points_of(v);
                for (cb, ob) in row.chunks_mut(MEAN_BLOCK).enumerate() {
                    let c0 = cb * MEAN_BLOCK;
                    let mut acc = [P::ZERO; MEAN_BLOCK];
                    let acc = &mut acc[..ob.len()];
                    for &p in pts {
                        // p < N (built from a length-N index), so in range.
                        let at = p as usize * c_n + c0;
                        let Some(src) = features.get(at..at + ob.len()) else {
                            continue;
                        };
                        for (a, &x) in acc.iter_mut().zip(src) {
                            *a = policy.add(*a, x);
                        }
                    }
                    for (o, &a) in ob.iter_mut().zip(acc.iter()) {
                        *o = policy.mean(a, pts.len());
                    }
                }
            }
        },
    );
    Ok(())
}

/// Channels accumulated at once (a stack block of accumulators): each
/// point adds its whole feature row slice into them, a vectorisable loop;
/// every channel still sums its points in ascending order from zero.
const MEAN_BLOCK: usize = 64;

/// Prepared parameters of the int8 scatter-mean (one-time float math).
///
/// Arithmetic per voxel `v` with `count` points and channel `c`:
/// - `sum = sum over points (q - zp_in)`: i32, integer (Q31.0); each term in
///   [-255, 255], so `|sum| <= count x 255 < 2^31` because the kernel
///   rejects `count > MAX_POINTS_PER_VOXEL_I8` (`CapacityExceeded`).
/// - Division by `count` and rescaling by `r = s_in / s_out` in ONE step,
///   one rounding: with `r' = M x 2^(shift - 31)` the Q0.31 requantisation
///   multiplier of `r` (from [`Requant::from_real`]; `M` in [2^30, 2^31)),
///   `y = floor(sum x r' / count + 1/2)` (round half towards +infinity, the
///   rule of [`crate::fixedpoint::Requant`]), then `q_out = sat_i8(y + zp_out)`.
/// - Evaluation in i64 only, exactly: `a = sum x M` (`|a| < 2^31 x 2^31 =
///   2^62`), `n = 31 - shift` in [1, 62],
///   `y = floor((floor(a / 2^(n-1)) + count) / (2 count))`. This equals
///   `floor((2a + count 2^n) / (2 count 2^n))` = `floor(a / (count 2^n) + 1/2)`
///   because `floor((floor(x) + k) / m) = floor((x + k) / m)` for integer
///   `k` and positive integer `m`. `floor(a / 2^(n-1))` is `a >> (n - 1)`.
///   For `count == 1` it is bit-identical to `Requant::apply(sum)`; for
///   equal input and output parameters (`r' = 1` exactly) it is the mean
///   `sum / count` rounded half up, so no separate "skip" path is needed.
/// - Error bound (before saturation, which only reduces it), in output LSBs
///   against the exact `r x sum / count`: `1/2` (the one rounding) `+
///   |sum / count| x |r' - r| <= 1/2 + 255 x r x 2^-31` (the Q0.31 mantissa
///   is rounded to nearest, so `|r' - r| <= 2^(shift-32) <= r x 2^-31`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ScatterMeanI8 {
    /// Q0.31 multiplier and shift of `s_in / s_out`.
    rq: Requant,
    /// `n - 1 = 30 - shift`, in [0, 61].
    round_shift: u32,
    zp_in: i32,
    zp_out: i32,
}

impl ScatterMeanI8 {
    /// Derives the multiplier `s_in / s_out` (validating both parameter sets).
    pub fn new(input: QuantParams, output: QuantParams) -> Result<Self> {
        let Rescale { input, output, rq } = Rescale::new(input, output, 1.0)?;
        // shift in [-31, 30] so n = 31 - shift in [1, 62]; clamp as
        // Requant::apply does for hand-built values.
        let n = (31 - rq.shift).clamp(1, 62) as u32;
        Ok(ScatterMeanI8 {
            rq,
            round_shift: n - 1,
            zp_in: input.zero_point,
            zp_out: output.zero_point,
        })
    }

    /// The requantisation multiplier `s_in / s_out` in use.
    pub fn requant(&self) -> Requant {
        self.rq
    }

    /// The mean of one voxel channel: `sat_i8(floor(sum r' / count + 1/2) +
    /// zp_out)` for `count >= 1` (integer only). `sum` is the i32 sum of
    /// `q - zp_in`. Public so later SIMD kernels can share the exact rule.
    #[inline(always)]
    pub fn mean(&self, sum: i32, count: u32) -> i8 {
        if count == 0 {
            return sat_i8(self.zp_out);
        }
        // a: |sum| < 2^31, M < 2^31 -> |a| < 2^62 (scale 2^-(31-shift)).
        let a = sum as i64 * self.rq.multiplier as i64;
        // floor(a / 2^(n-1)) + count: |.| < 2^62 + 2^32, no overflow.
        let num = (a >> self.round_shift) + count as i64;
        // Floor division by 2 count > 0 (div_euclid floors for a positive
        // divisor); |y| < 2^62, saturated to i32 then int8.
        let y = num.div_euclid(2 * count as i64);
        sat_i8(sat_i32(y).saturating_add(self.zp_out))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::arena::ArenaPlan;
    use crate::exec::SingleThread;

    #[test]
    fn scratch_bytes_match_plan() {
        for (n, v) in [(0, 0), (1, 0), (7, 3), (1000, 17)] {
            let plan = ArenaPlan::new().slice::<u32>(v + 1).slice::<u32>(n);
            assert_eq!(scatter_mean_scratch_bytes(n, v), plan.bytes());
        }
    }

    #[test]
    fn csr_is_stable() {
        let idx = [2, NOT_VOXELISED, 0, 2, 0, 1];
        let mut s = [0u32; 11];
        let m = VoxelPoints::build(&idx, 4, &mut s).unwrap();
        assert_eq!(m.points_of(0), &[2, 4]);
        assert_eq!(m.points_of(1), &[5]);
        assert_eq!(m.points_of(2), &[0, 3]);
        assert_eq!(m.points_of(3), &[] as &[u32]);
        assert_eq!(m.max_count(), 2);
        let f = [1.0f32, 9.0, 2.0, 3.0, 4.0, 5.0];
        let mut out = [7.0f32; 4];
        scatter_mean(&SingleThread, &ScatterMeanF32, &m, &f, 1, &mut out).unwrap();
        assert_eq!(out, [3.0, 5.0, 2.0, 0.0]);
    }
}
