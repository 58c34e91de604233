//! Voxel-to-point trilinear interpolation (v2p): every point's feature row is
//! the trilinear blend of the feature rows of the 8 voxels whose centres
//! surround it, at one stride.
//!
//! Geometry: voxel size `s` in metres (`0.1 x stride` in the network); voxel
//! `(i, j, k)` has its centre at `((i, j, k) + 0.5) s`. For a point `p`,
//! per axis `u = p / s - 0.5` (f32), `base = floor(u)`, `f = u - base` in
//! [0, 1], 1D weights `(1 - f, f)` for `base + 0` and `base + 1`. Corner
//! `k = dx << 2 | dy << 1 | dz` (`dx, dy, dz` in {0, 1}) is voxel
//! `base + (dx, dy, dz)` with weight `(wx[dx] x wy[dy]) x wz[dz]` (f32, in
//! that order).
//!
//! Missing corners: a corner whose voxel does not exist (the lookup returns
//! `None`), or whose weight is exactly 0 (then it is not looked up), gets
//! index [`NO_VOXEL`] and weight 0; the remaining weights are divided by
//! their f32 sum (in corner order) so they sum to 1. A point with no
//! remaining corner, a non-finite point and a point with `|p / s| >= 2^30`
//! (outside any i32 voxel grid) get no corners and therefore **real 0**
//! (f32 `0.0`, int8 the output zero point). A point that was voxelised at
//! the same grid always keeps its own voxel, whose weight is >= 1/8.
//!
//! Two steps, so that one geometry serves several feature tensors at the
//! same stride (the network does v2p at several stages):
//! 1. [`trilinear_weights`] (f32 or Q0.15 rows) fills a per-point
//!    table of corner indices and weights (f32, or Q0.15 integers summing to
//!    exactly 2^15) into caller storage of [`trilinear_weights_f32_bytes`] /
//!    [`trilinear_weights_q15_bytes`] (`Pod` rows, so an
//!    [`crate::arena::Arena`] can hold them). Voxel lookup goes through
//!    [`VoxelLookup`] (the coordinate hash table implements it; any
//!    `Fn([i32; 3]) -> Option<u32>` does too).
//! 2. [`trilinear_f32`] / [`trilinear_i8`] gather `out[p] = sum_k w_k
//!    x feat[index_k]` over the present corners, in corner order.
//!
//! Both steps split the OUTPUT point rows into parts and compute each row
//! from its own inputs, so any number of parts gives identical results.
//!
//! NaN: non-finite coordinates give real 0 (above). A NaN/inf voxel feature
//! propagates into every point that has that voxel as a present
//! (non-zero-weight) corner, f32 only (int8 has no NaN).

use crate::error::{check_capacity, check_index, check_len, checked_mul, Error, Result};
use crate::exec::{for_each_row_part, Executor, MAX_PARTS};
use crate::fixedpoint::{requantize_i8, QuantParams, Requant, Rescale};
use crate::fmath;

/// Corner index of a missing corner.
pub const NO_VOXEL: u32 = u32::MAX;

/// 1.0 in Q0.15.
pub const Q15_ONE: i32 = 1 << 15;

/// Beyond this `|p / s|` a point is outside any i32 voxel grid (and f32 has
/// no fractional bits left long before): it gets no corners.
const GRID_LIMIT: f32 = 1_073_741_824.0; // 2^30

/// Finds the feature row of the voxel at integer coordinates `c` (at the
/// stride the table is built for), or `None` when no such voxel exists.
pub trait VoxelLookup {
    /// The voxel's row index, `< V` for the feature tensor it indexes.
    fn find(&self, c: [i32; 3]) -> Option<u32>;
}

impl<F: Fn([i32; 3]) -> Option<u32>> VoxelLookup for F {
    #[inline]
    fn find(&self, c: [i32; 3]) -> Option<u32> {
        self(c)
    }
}

/// One point's 8 corners with f32 weights (summing to 1 up to f32 rounding,
/// or all 0 when no corner exists).
#[derive(Clone, Copy, Debug, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
#[repr(C)]
pub struct TrilinearCorners {
    /// Voxel row of corner `k = dx << 2 | dy << 1 | dz`, or [`NO_VOXEL`].
    pub index: [u32; 8],
    /// Renormalised weight of corner `k` (0 for missing corners).
    pub weight: [f32; 8],
}

/// One point's 8 corners with Q0.15 weights summing to exactly 2^15 (or all
/// 0 when no corner exists).
#[derive(Clone, Copy, Debug, PartialEq, Eq, bytemuck::Pod, bytemuck::Zeroable)]
#[repr(C)]
pub struct TrilinearCornersQ15 {
    /// Voxel row of corner `k`, or [`NO_VOXEL`].
    pub index: [u32; 8],
    /// Weight of corner `k` in Q0.15, in [0, 2^15] (`u16` because a single
    /// corner can carry all of 2^15).
    pub weight: [u16; 8],
}

impl TrilinearCorners {
    /// No corner: interpolates to real 0.
    pub const EMPTY: TrilinearCorners = TrilinearCorners {
        index: [NO_VOXEL; 8],
        weight: [0.0; 8],
    };
}

impl From<TrilinearCorners> for TrilinearCornersQ15 {
    fn from(c: TrilinearCorners) -> Self {
        Self::from_f32(&c)
    }
}

impl TrilinearCornersQ15 {
    /// No corner: interpolates to real 0.
    pub const EMPTY: TrilinearCornersQ15 = TrilinearCornersQ15 {
        index: [NO_VOXEL; 8],
        weight: [0; 8],
    };

    /// Quantises renormalised f32 weights to Q0.15: `round(w x 2^15)` (half
    /// away from zero) for every present corner, then the remainder `2^15 -
    /// sum` (a few units) is added to the corner with the largest f32
    /// weight (the first in corner order on ties), so present weights sum to
    /// exactly 2^15. That corner's weight is >= 1/8, so it stays in
    /// [0, 2^15]. Each other weight is within 2^-16 of its f32 weight.
    pub fn from_f32(c: &TrilinearCorners) -> Self {
        let mut out = TrilinearCornersQ15 {
            index: c.index,
            weight: [0; 8],
        };
        let mut sum = 0i32;
        let mut largest: Option<usize> = None;
        for k in 0..8 {
            if c.index[k] == NO_VOXEL {
                continue;
            }
            let w = c.weight[k];
            // w in [0, 1]: w x 2^15 is exact in f32; the clamp only guards
            // hand-built tables.
            let q = (fmath::round(w * Q15_ONE as f32) as i32).clamp(0, Q15_ONE);
            out.weight[k] = q as u16;
            sum += q;
            if largest.is_none_or(|l| w > c.weight[l]) {
                largest = Some(k);
            }
        }
        if let Some(l) = largest {
            let q = (out.weight[l] as i32 + Q15_ONE - sum).clamp(0, Q15_ONE);
            out.weight[l] = q as u16;
        }
        out
    }
}

/// Bytes of the f32 corner table for `n_points` points (`64 n`), equal to
/// `ArenaPlan::new().slice::<TrilinearCorners>(n_points).bytes()`.
/// Saturates instead of overflowing.
pub const fn trilinear_weights_f32_bytes(n_points: usize) -> usize {
    n_points.saturating_mul(core::mem::size_of::<TrilinearCorners>())
}

/// Bytes of the Q0.15 corner table for `n_points` points (`48 n`), equal to
/// `ArenaPlan::new().slice::<TrilinearCornersQ15>(n_points).bytes()`.
/// Saturates instead of overflowing.
pub const fn trilinear_weights_q15_bytes(n_points: usize) -> usize {
    n_points.saturating_mul(core::mem::size_of::<TrilinearCornersQ15>())
}

/// The corners of one point (see the module doc). `Err(value)` when the
/// lookup returned an index `>= n_voxels`.
fn point_corners(
    p: [f32; 3],
    voxel_size: f32,
    n_voxels: usize,
    lookup: &impl VoxelLookup,
) -> core::result::Result<TrilinearCorners, u32> {
    let mut out = TrilinearCorners::EMPTY;
    let mut base = [0i32; 3];
    let mut w1 = [[0.0f32; 2]; 3];
    for a in 0..3 {
        let u = p[a] / voxel_size - 0.5;
        // Catches non-finite p and p / s overflowing to inf, too.
        if u.is_nan() || u.abs() >= GRID_LIMIT {
            return Ok(out);
        }
        let b = fmath::floor(u);
        let f = u - b; // in [0, 1] (1 only by rounding of a tiny negative u)
        base[a] = b as i32; // |b| <= 2^30: exact, and b + 1 cannot overflow
        w1[a] = [1.0 - f, f];
    }
    let mut total = 0.0f32;
    for k in 0..8 {
        let d = [(k >> 2) & 1, (k >> 1) & 1, k & 1];
        let w = w1[0][d[0]] * w1[1][d[1]] * w1[2][d[2]];
        if w > 0.0 {
            let c = [
                base[0] + d[0] as i32,
                base[1] + d[1] as i32,
                base[2] + d[2] as i32,
            ];
            if let Some(i) = lookup.find(c) {
                if i as usize >= n_voxels {
                    return Err(i);
                }
                out.index[k] = i;
                out.weight[k] = w;
                total += w;
            }
        }
    }
    if total > 0.0 {
        for k in 0..8 {
            if out.index[k] != NO_VOXEL {
                out.weight[k] /= total;
            }
        }
    }
    Ok(out)
}

/// Shared checks of the weight functions.
fn check_geometry(
    n_points: usize,
    points: usize,
    point_stride: usize,
    voxel_size: f32,
    n_voxels: usize,
) -> Result<()> {
    if point_stride < 3 {
        return Err(Error::InvalidParameter {
            what: "trilinear.point_stride",
            reason: "must be >= 3 (x, y, z first)",
        });
    }
    if !(voxel_size.is_finite() && voxel_size > 0.0) {
        return Err(Error::InvalidParameter {
            what: "trilinear.voxel_size",
            reason: "must be finite and > 0",
        });
    }
    check_capacity("trilinear.voxels", u32::MAX as usize, n_voxels)?;
    check_len(
        "trilinear.points",
        checked_mul("trilinear.points", n_points, point_stride)?,
        points,
    )
}

/// Builds the corner table of `table.len()` points, f32
/// ([`TrilinearCorners`]) or Q0.15 for the int8 gather
/// ([`TrilinearCornersQ15`]: the f32 weights, bit-identical, quantised by
/// [`TrilinearCornersQ15::from_f32`]). `points` holds `table.len()` rows of
/// `point_stride >= 3` floats with x, y, z first (so a `[x, y, z,
/// remission]` scan is used as is). `voxel_size` is `s` in metres; `lookup`
/// maps voxel coordinates at this stride to rows `< n_voxels`.
///
/// Errors: `InvalidParameter` (stride < 3, voxel size not finite and > 0),
/// `ShapeMismatch` (`"trilinear.points"`), `CapacityExceeded` (`n_voxels >
/// u32::MAX`), `OutOfRange` (`"trilinear.lookup"`, naming the point) when
/// the lookup returns a row `>= n_voxels` (part-invariant: parts are
/// contiguous and each records its first bad point); on that error the
/// table content is unspecified.
pub fn trilinear_weights<T: From<TrilinearCorners> + Send>(
    exec: &impl Executor,
    points: &[f32],
    point_stride: usize,
    voxel_size: f32,
    n_voxels: usize,
    lookup: &(impl VoxelLookup + Sync),
    table: &mut [T],
) -> Result<()> {
    let n = table.len();
    check_geometry(n, points.len(), point_stride, voxel_size, n_voxels)?;
    let mut errors: [Option<(usize, u32)>; MAX_PARTS] = [None; MAX_PARTS];
    for_each_row_part(exec, n, 1, table, &mut errors, 1, |part| {
        for (j, i) in part.rows.clone().enumerate() {
            // i < n and points.len() == n x stride >= (i + 1) x stride.
            let at = i * point_stride;
            let p = [points[at], points[at + 1], points[at + 2]];
            match point_corners(p, voxel_size, n_voxels, lookup) {
                Ok(c) => part.out[j] = T::from(c),
                Err(v) => {
                    if let Some(slot) = part.scratch.first_mut() {
                        *slot = Some((i, v));
                    }
                    return;
                }
            }
        }
    });
    match errors.iter().flatten().next() {
        Some(&(i, v)) => Err(Error::OutOfRange {
            what: "trilinear.lookup",
            index: i,
            value: v as i64,
            min: 0,
            max: n_voxels as i64 - 1,
        }),
        None => Ok(()),
    }
}

/// The Q0.15 table of an f32 table built by [`trilinear_weights`]:
/// `out[i] = TrilinearCornersQ15::from_f32(&table[i])`, which is exactly
/// what [`trilinear_weights_q15`] writes for the same points (it quantises
/// the same f32 corners), without the second round of voxel lookups. Rows
/// split through `exec`. `ShapeMismatch` (`"trilinear.q15_table"`) unless
/// both tables have the same length.
pub fn trilinear_q15_from_f32(
    exec: &impl Executor,
    table: &[TrilinearCorners],
    out: &mut [TrilinearCornersQ15],
) -> Result<()> {
    check_len("trilinear.q15_table", table.len(), out.len())?;
    let n = out.len();
    for_each_row_part(exec, n, 1, out, &mut [] as &mut [u8], 0, |part| {
        let src = table.get(part.rows.clone()).unwrap_or(&[]);
        for (o, c) in part.out.iter_mut().zip(src) {
            *o = TrilinearCornersQ15::from_f32(c);
        }
    });
    Ok(())
}

/// [`trilinear_weights`] of an f32 table.
pub use self::trilinear_weights as trilinear_weights_f32;
/// [`trilinear_weights`] of a Q0.15 table.
pub use self::trilinear_weights as trilinear_weights_q15;

/// Checks the gather's shapes and that every present corner index is `<
/// n_voxels` (before any feature is read).
fn check_gather(
    n_points: usize,
    indices: impl Iterator<Item = [u32; 8]>,
    features: usize,
    n_voxels: usize,
    channels: usize,
    out: usize,
) -> Result<()> {
    check_len(
        "trilinear.voxel_features",
        checked_mul("trilinear.voxel_features", n_voxels, channels)?,
        features,
    )?;
    check_len(
        "trilinear.out",
        checked_mul("trilinear.out", n_points, channels)?,
        out,
    )?;
    for (p, idx) in indices.enumerate() {
        for i in idx {
            if i != NO_VOXEL {
                check_index("trilinear.corners", p, i as usize, n_voxels)?;
            }
        }
    }
    Ok(())
}

/// The element policy of the one gather loop: the corner table it reads
/// and how a point channel accumulates `weight_k x feature` over the
/// present corners (in corner order, from zero) and finishes.
trait GatherPolicy: Sync {
    /// One point's corners (f32 or Q0.15 weights).
    type Corners: Sync;
    /// Feature and output element.
    type T: Copy + Send + Sync;
    /// Accumulator of one point channel.
    type Acc: Copy;
    /// A corner's weight as the multiply takes it.
    type W: Copy;
    /// The corner indices of a row.
    fn index(c: &Self::Corners) -> [u32; 8];
    /// The weight of corner `k` (< 8).
    fn weight(c: &Self::Corners, k: usize) -> Self::W;
    /// The empty sum.
    const ZERO: Self::Acc;
    /// `acc + w x x` for a present corner of weight `w`.
    fn mac(&self, acc: Self::Acc, w: Self::W, x: Self::T) -> Self::Acc;
    /// The output element of a finished sum.
    fn finish(&self, acc: Self::Acc) -> Self::T;
}

/// f32: `acc + w_k x f` in f32 (multiply, then add), output the sum.
struct GatherF32;

impl GatherPolicy for GatherF32 {
    type Corners = TrilinearCorners;
    type T = f32;
    type Acc = f32;
    type W = f32;
    fn index(c: &TrilinearCorners) -> [u32; 8] {
        c.index
    }
    #[inline(always)]
    fn weight(c: &TrilinearCorners, k: usize) -> f32 {
        c.weight.get(k).copied().unwrap_or(0.0)
    }
    const ZERO: f32 = 0.0;
    #[inline(always)]
    fn mac(&self, acc: f32, w: f32, x: f32) -> f32 {
        acc + w * x
    }
    #[inline(always)]
    fn finish(&self, acc: f32) -> f32 {
        acc
    }
}

impl GatherPolicy for TrilinearI8 {
    type Corners = TrilinearCornersQ15;
    type T = i8;
    type Acc = i32;
    type W = i32;
    fn index(c: &TrilinearCornersQ15) -> [u32; 8] {
        c.index
    }
    #[inline(always)]
    fn weight(c: &TrilinearCornersQ15, k: usize) -> i32 {
        c.weight.get(k).map_or(0, |&w| w as i32)
    }
    const ZERO: i32 = 0;
    #[inline(always)]
    fn mac(&self, acc: i32, w: i32, x: i8) -> i32 {
        // Q17.15, |acc| < 8 x 2^16 x 255 < 2^27.
        acc + w * (x as i32 - self.zp_in)
    }
    #[inline(always)]
    fn finish(&self, acc: i32) -> i8 {
        requantize_i8(acc, self.rq, self.zp_out)
    }
}

/// Channels accumulated at once (a stack block of accumulators): each
/// present corner adds its whole feature row slice into them, a
/// vectorisable loop; the per-channel sum order (corners in order, from
/// zero) is the same as one channel at a time.
const GATHER_BLOCK: usize = 64;

/// The one gather loop: output point rows split through `exec`, each
/// channel summing its present corners in corner order.
fn gather<P: GatherPolicy>(
    exec: &impl Executor,
    policy: &P,
    table: &[P::Corners],
    voxel_features: &[P::T],
    n_voxels: usize,
    channels: usize,
    out: &mut [P::T],
) -> Result<()> {
    let n = table.len();
    check_gather(
        n,
        table.iter().map(P::index),
        voxel_features.len(),
        n_voxels,
        channels,
        out.len(),
    )?;
    let c_n = channels;
    if c_n == 0 {
        return Ok(());
    }
    for_each_row_part(exec, n, c_n, out, &mut [] as &mut [u8], 0, |part| {
        let rows = table.get(part.rows.clone()).unwrap_or(&[]);
        for (t, row) in rows.iter().zip(part.out.chunks_exact_mut(c_n)) {
            let index = P::index(t);
            for (cb, ob) in row.chunks_mut(GATHER_BLOCK).enumerate() {
                let c0 = cb * GATHER_BLOCK;
                let mut acc = [P::ZERO; GATHER_BLOCK];
                let acc = &mut acc[..ob.len()];
                for (k, &v) in index.iter().enumerate() {
                    if v == NO_VOXEL {
                        continue;
                    }
                    // v < n_voxels (checked), so the slice is in range.
                    let at = v as usize * c_n + c0;
                    let Some(src) = voxel_features.get(at..at + ob.len()) else {
                        continue;
                    };
                    let w = P::weight(t, k);
                    for (a, &x) in acc.iter_mut().zip(src) {
                        *a = policy.mac(*a, w, x);
                    }
                }
                for (o, &a) in ob.iter_mut().zip(acc.iter()) {
                    *o = policy.finish(a);
                }
            }
        }
    });
    Ok(())
}

/// f32 gather: `out[p][c] = sum over present corners k (in corner order,
/// from 0.0) of weight_k x voxel_features[index_k][c]`. Points without
/// corners get `0.0`. `voxel_features` is `n_voxels x channels`, `out` is
/// `table.len() x channels`; a present index `>= n_voxels` is `OutOfRange`
/// (`"trilinear.corners"`, naming the point), checked before any work.
pub fn trilinear_f32(
    exec: &impl Executor,
    table: &[TrilinearCorners],
    voxel_features: &[f32],
    n_voxels: usize,
    channels: usize,
    out: &mut [f32],
) -> Result<()> {
    gather(
        exec,
        &GatherF32,
        table,
        voxel_features,
        n_voxels,
        channels,
        out,
    )
}

/// Prepared parameters of the int8 gather (one-time float math).
///
/// Per point and channel: `acc = sum_k wq_k x (q_k - zp_in)` over present
/// corners, in i32, Q17.15 (integer features times Q0.15 weights). Bound:
/// each term `<= 2^16 x 255` (u16 weight), 8 terms: `|acc| < 8 x 2^16 x 255
/// < 2^27 < 2^31` for any table contents; with weights summing to 2^15 it is
/// `<= 2^15 x 255 < 2^23`. Output: `requantize_i8(acc, rq, zp_out)` with `rq`
/// the Q0.31 multiplier of `s_in / s_out / 2^15` (one rounding, half towards
/// +infinity). A constant field (all corners `q`, weights summing to 2^15)
/// gives `acc = 2^15 (q - zp_in)` exactly, so the output is the
/// requantisation of `q` alone (`q` itself when input and output parameters
/// are equal).
///
/// Error bound against the exact renormalised trilinear blend of the
/// dequantised corners (the tests derive it in full): `1/2` (rounding) `+
/// r (n - 1) 2^-16 R` (Q0.15 weights: the 7 non-remainder weights are each
/// within 2^-16 of their f32 value, and the weights' errors sum to 0, so
/// `|sum e_k d_k| = |sum_{k != L} e_k (d_k - d_L)|`) `+` the f32 weight error
/// times `r R` `+ 255 r 2^-31` (multiplier rounding), with `r = s_in /
/// s_out`, `n` present corners and `R` the range of their `q`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct TrilinearI8 {
    /// Q0.31 multiplier and shift of `s_in / s_out / 2^15`.
    rq: Requant,
    zp_in: i32,
    zp_out: i32,
}

impl TrilinearI8 {
    /// Derives the multiplier (validating both parameter sets).
    pub fn new(input: QuantParams, output: QuantParams) -> Result<Self> {
        let Rescale { input, output, rq } = Rescale::new(input, output, Q15_ONE as f64)?;
        Ok(TrilinearI8 {
            rq,
            zp_in: input.zero_point,
            zp_out: output.zero_point,
        })
    }

    /// The requantisation multiplier `s_in / s_out / 2^15` in use.
    pub fn requant(&self) -> Requant {
        self.rq
    }
}

/// int8 gather with Q0.15 weights (arithmetic and bound in [`TrilinearI8`]).
/// Points without corners get `zp_out` (real 0). Shapes and errors as
/// [`trilinear_f32`].
pub fn trilinear_i8(
    exec: &impl Executor,
    params: &TrilinearI8,
    table: &[TrilinearCornersQ15],
    voxel_features: &[i8],
    n_voxels: usize,
    channels: usize,
    out: &mut [i8],
) -> Result<()> {
    gather(exec, params, table, voxel_features, n_voxels, channels, out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::arena::ArenaPlan;
    use crate::exec::SingleThread;

    #[test]
    fn table_bytes_match_plan() {
        for n in [0usize, 1, 5, 1000] {
            assert_eq!(
                trilinear_weights_f32_bytes(n),
                ArenaPlan::new().slice::<TrilinearCorners>(n).bytes()
            );
            assert_eq!(
                trilinear_weights_q15_bytes(n),
                ArenaPlan::new().slice::<TrilinearCornersQ15>(n).bytes()
            );
        }
    }

    /// Quantising the f32 table gives the table `trilinear_weights_q15`
    /// builds from the points (missing corners, points on voxel centres
    /// and between them, a point outside the grid).
    #[test]
    fn q15_from_f32_equals_q15_weights() {
        // Voxels: every (i, j, k) in 0..4 with (i + 2 j + k) % 3 != 0.
        let lookup = |c: [i32; 3]| {
            let ok = c.iter().all(|&v| (0..4).contains(&v)) && (c[0] + 2 * c[1] + c[2]) % 3 != 0;
            ok.then_some((c[0] * 16 + c[1] * 4 + c[2]) as u32)
        };
        let mut pts = [0f32; 3 * 40];
        let mut u: u32 = 12345;
        for v in pts.iter_mut() {
            u = u.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
            *v = (u >> 8) as f32 / (1u32 << 24) as f32 * 2.2 - 0.1;
        }
        pts[0..3].copy_from_slice(&[0.25, 0.75, 1.25]);
        pts[3..6].copy_from_slice(&[1e12, 0.0, 0.0]);
        let (n, vs) = (40, 0.5);
        let mut tf = [TrilinearCorners::EMPTY; 40];
        let mut tq = [TrilinearCornersQ15::EMPTY; 40];
        let mut tc = [TrilinearCornersQ15::EMPTY; 40];
        trilinear_weights_f32(&SingleThread, &pts, 3, vs, 64, &lookup, &mut tf).unwrap();
        trilinear_weights_q15(&SingleThread, &pts, 3, vs, 64, &lookup, &mut tq).unwrap();
        trilinear_q15_from_f32(&SingleThread, &tf, &mut tc).unwrap();
        assert_eq!(tc, tq);
        assert!(tq.iter().filter(|c| c.index.contains(&NO_VOXEL)).count() > n / 2);
        assert!(
            tq.iter()
                .filter(|c| c.weight.iter().any(|&w| w > 0))
                .count()
                > n / 2
        );
        assert!(trilinear_q15_from_f32(&SingleThread, &tf, &mut tc[..1]).is_err());
    }

    #[test]
    fn centre_point_takes_its_voxel() {
        let lookup = |c: [i32; 3]| (c == [1, 2, 3]).then_some(0u32);
        let pts = [1.5f32 * 0.5, 2.5 * 0.5, 3.5 * 0.5];
        let mut t = [TrilinearCornersQ15::EMPTY];
        trilinear_weights_q15(&SingleThread, &pts, 3, 0.5, 1, &lookup, &mut t).unwrap();
        assert_eq!(t[0].index[0], 0);
        assert_eq!(t[0].weight[0], 1 << 15);
    }
}
