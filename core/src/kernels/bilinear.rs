//! Bilinear sampling of an image feature map at continuous pixel positions
//! (the image features of projected LiDAR points), f32 and int8.
//!
//! **Semantics**: PyTorch `grid_sample(mode="bilinear",
//! padding_mode="zeros", align_corners=False)`, written in pixel
//! coordinates. The map is one `H x W x C` NHWC image (N = 1). A position
//! `(u, v)` is given in *input-image* pixels (the convention of
//! [`crate::kernels::projection`]: pixel `i` covers `[i, i+1)`) and mapped
//! to the map by the stride: `u_f = u / stride`, `v_f = v / stride`. Then
//! `x = u_f - 0.5`, `x0 = floor(x)`, `ax = x - x0` (same for y), and the
//! output is
//! `(1-ay)(1-ax) f[y0][x0] + (1-ay) ax f[y0][x0+1] +`
//! `ay (1-ax) f[y0+1][x0] + ay ax f[y0+1][x0+1]`, where a corner outside the map contributes 0 and
//! the remaining weights are **not** renormalised (zero padding). This is
//! grid_sample's `ix = ((x_n + 1) W - 1) / 2` with `x_n = 2 u_f / W - 1`.
//!
//! **Bad positions**: a NaN or infinite coordinate, or a position whose four
//! corners are all outside the map, yields an all-zero feature (real 0:
//! 0.0 in f32, the output zero point in int8). No error.
//!
//! **NaN features (f32)**: a NaN / infinity at an in-map corner propagates
//! to that sample's channel even when its weight is 0 (as in PyTorch).
//!
//! **Exactness**: the stride is a power of two, so `u / stride` is exact,
//! and map sides are at most [`MAX_MAP_SIDE`] = 2^20, so for every position
//! that is not fully outside `x`, `x0` and `ax` are exact f32 values. The
//! f32 weights `1 - ax` and the four products carry at most 2^-23 absolute
//! error each.
//!
//! Output rows (one per sample point, `C` values) are partitioned through
//! the [`Executor`]; each row depends only on its position and the map, in a
//! fixed corner order (y0x0, y0x1, y1x0, y1x1), so any part count gives
//! bit-identical results. No scratch.

use crate::error::{check_len, checked_mul, Error, Result};
use crate::exec::{for_each_row_part, Executor};
use crate::fixedpoint::{requantize_i8, QuantParams, Requant, Rescale};
use crate::fmath;

/// Largest feature-map height / width: 2^20, which keeps sample coordinates
/// and their fractional parts exact in f32.
pub const MAX_MAP_SIDE: usize = 1 << 20;

/// Largest accepted stride (a power of two).
pub const MAX_STRIDE: u32 = 1 << 10;

/// One Q0.15 unit: the int8 corner weights sum to this.
pub const Q15_ONE: i32 = 1 << 15;

/// Shape of the sampled feature map and its stride relative to the image.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct MapGeometry {
    /// Rows of the map.
    pub height: usize,
    /// Columns of the map.
    pub width: usize,
    /// Channels per pixel (NHWC, innermost).
    pub channels: usize,
    /// Image pixels per map pixel: a power of two in `1..=MAX_STRIDE`
    /// (4 and 8 for the image FPN levels).
    pub stride: u32,
}

impl MapGeometry {
    /// Checks the geometry and returns the map length `H * W * C`.
    /// `InvalidParameter("bilinear.stride")` unless the stride is a power of
    /// two in `1..=MAX_STRIDE` (so 0 is rejected);
    /// `InvalidParameter("bilinear.map")` when a side exceeds
    /// [`MAX_MAP_SIDE`]; `CapacityExceeded` if `H * W * C` overflows. Zero
    /// sides are allowed (every sample is then zero).
    pub fn check(&self) -> Result<usize> {
        if !(self.stride.is_power_of_two() && self.stride <= MAX_STRIDE) {
            return Err(Error::InvalidParameter {
                what: "bilinear.stride",
                reason: "must be a power of two in 1..=1024",
            });
        }
        if self.height > MAX_MAP_SIDE || self.width > MAX_MAP_SIDE {
            return Err(Error::InvalidParameter {
                what: "bilinear.map",
                reason: "height and width must be <= 2^20",
            });
        }
        let hw = checked_mul("bilinear.map", self.height, self.width)?;
        checked_mul("bilinear.map", hw, self.channels)
    }
}

/// The four taps of one sample: pixel indices (`y * W + x`) of the corners
/// in the order y0x0, y0x1, y1x0, y1x1, whether each is inside the map, and
/// the f32 weights (all four, inside or not; they sum to 1 up to 2^-21).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Taps {
    /// Pixel index of each corner (meaningful only where `inside`).
    pub pixel: [usize; 4],
    /// Whether each corner lies in the map.
    pub inside: [bool; 4],
    /// f32 bilinear weight of each corner.
    pub weight: [f32; 4],
}

/// The taps of position `(u, v)` (image pixels) on `geom`, or `None` when
/// the sample is all-zero: a non-finite coordinate or every corner outside.
/// `geom` must have passed [`MapGeometry::check`].
pub fn taps(geom: &MapGeometry, u: f32, v: f32) -> Option<Taps> {
    let s = geom.stride as f32; // power of two <= 2^10: exact
    let x = u / s - 0.5;
    let y = v / s - 0.5;
    // For W, H >= 1, some corner is inside iff -1 < x < W and -1 < y < H
    // (x = -1 gives x0 = -1 and weight 0 on the only in-map column
    // x0 + 1 = 0, so it is all-zero too). NaN compares false; W, H <= 2^20
    // are exact in f32. An empty map has no corner at all.
    if geom.width == 0
        || geom.height == 0
        || !(x > -1.0 && x < geom.width as f32 && y > -1.0 && y < geom.height as f32)
    {
        return None;
    }
    let fx0 = fmath::floor(x);
    let fy0 = fmath::floor(y);
    let ax = x - fx0; // exact: |x| < 2^20 + 1
    let ay = y - fy0;
    // fx0 in [-1, W - 1], fy0 in [-1, H - 1]: exact small integers.
    let x0 = fx0 as i64;
    let y0 = fy0 as i64;
    let (w, h) = (geom.width as i64, geom.height as i64);
    let xs = [x0, x0 + 1];
    let ys = [y0, y0 + 1];
    let wx = [1.0 - ax, ax];
    let wy = [1.0 - ay, ay];
    let mut t = Taps {
        pixel: [0; 4],
        inside: [false; 4],
        weight: [0.0; 4],
    };
    for (k, (i, j)) in [(0, 0), (0, 1), (1, 0), (1, 1)].into_iter().enumerate() {
        let (cy, cx) = (ys[i], xs[j]);
        let ok = (0..h).contains(&cy) && (0..w).contains(&cx);
        t.inside[k] = ok;
        // ok: 0 <= cy < H, 0 <= cx < W, so this is < H * W (saturating
        // only matters for an unchecked geometry, where it avoids a panic).
        t.pixel[k] = if ok {
            (cy as usize)
                .saturating_mul(geom.width)
                .saturating_add(cx as usize)
        } else {
            0
        };
        t.weight[k] = wy[i] * wx[j];
    }
    // Guaranteed by the range test above; kept so callers can rely on
    // `Some` meaning at least one in-map corner.
    if !t.inside.iter().any(|&b| b) {
        return None;
    }
    Some(t)
}

/// Quantises four bilinear weights (each in [0, 1], summing to ~1, as
/// [`taps`] makes them) to Q0.15 integers in `[0, 2^15]` that sum to exactly
/// `2^15`: each is rounded half up (`floor(w * 2^15 + 1/2)`), then the
/// residual `r = 2^15 - sum` (|r| <= 2) is added to the largest one (first
/// on ties; it is >= 2^13 - 1, so it stays in range). Other inputs never
/// panic: each is clamped to [0, 1] first (NaN counts as 0) and the result
/// still sums to 2^15, but the largest entry may then leave `[0, 2^15]`.
///
/// Error (derived for the test bound): with `w_k` the exact weights,
/// `e_k = q_k / 2^15 - w_k`; before the fix-up `|e_k| <= 2^-16 + 2^-23`
/// (rounding + f32 weight error); after it `sum |e_k| <= 2 * 3 * (2^-16 +
/// 2^-23)` because the largest one's error becomes minus the sum of the
/// other three. So `sum |e_k| <= 6.05 * 2^-16`.
pub fn q15_weights(weight: &[f32; 4]) -> [i32; 4] {
    let mut q = [0i32; 4];
    let mut sum = 0;
    let mut largest = 0;
    for k in 0..4 {
        // w in [0, 1]: w * 2^15 is exact, + 0.5 exact, truncation = floor
        // (NaN: clamp keeps it, the saturating cast gives 0).
        let w = weight[k].clamp(0.0, 1.0);
        q[k] = (w * Q15_ONE as f32 + 0.5) as i32;
        sum += q[k];
        if q[k] > q[largest] {
            largest = k;
        }
    }
    q[largest] += Q15_ONE - sum;
    q
}

/// One-time parameters of the int8 sampler.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BilinearQ8 {
    /// Feature-map quantisation.
    pub input: QuantParams,
    /// Output quantisation.
    pub output: QuantParams,
    /// `s_in / s_out / 2^15` as a Q0.31 multiplier and shift.
    pub rq: Requant,
}

impl BilinearQ8 {
    /// Checks both parameter sets (`QuantParams::new` rules) and derives the
    /// requantisation `s_in / s_out / 2^15` (the accumulator is in units of
    /// `s_in * 2^-15`).
    pub fn new(input: QuantParams, output: QuantParams) -> Result<Self> {
        let Rescale { input, output, rq } = Rescale::new(input, output, Q15_ONE as f64)?;
        Ok(BilinearQ8 { input, output, rq })
    }
}

/// Checks map, positions and output lengths; returns nothing to do when
/// there are no samples or no channels.
fn check_shapes(geom: &MapGeometry, map_len: usize, n: usize, out_len: usize) -> Result<()> {
    let len = geom.check()?;
    check_len("bilinear.map", len, map_len)?;
    check_len(
        "bilinear.out",
        checked_mul("bilinear.out", n, geom.channels)?,
        out_len,
    )
}

/// The element policy of the one sampling loop: the weight a corner gets
/// and how a channel accumulates `W_k x feature` over the in-map corners
/// (in corner order, from zero) and finishes.
pub trait SamplePolicy: Sync {
    /// Map and output element.
    type T: Copy + Send + Sync;
    /// Corner weight.
    type W: Copy;
    /// Accumulator of one output channel.
    type Acc: Copy;
    /// The output of an all-zero sample (real 0).
    fn zero_out(&self) -> Self::T;
    /// The weights of a sample's four corners.
    fn weights(&self, t: &Taps) -> [Self::W; 4];
    /// The empty sum.
    const ZERO: Self::Acc;
    /// `acc + w x x`.
    fn mac(&self, acc: Self::Acc, w: Self::W, x: Self::T) -> Self::Acc;
    /// The output element of a finished sum.
    fn finish(&self, acc: Self::Acc) -> Self::T;
}

/// f32 bilinear sampling: per channel the in-map corners are accumulated
/// in the fixed order y0x0, y0x1, y1x0, y1x1 as `acc = 0; acc += w_k * f_k`
/// (f32 multiply then add), the output is the sum. Error vs the exact
/// value with exact weights: at most `(2^-23 + gamma_4) * sum_k |f_k|`,
/// `gamma_4 = 4 u / (1 - 4 u)`, `u = 2^-24` (weight error + four rounded
/// operations).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct BilinearF32;

impl SamplePolicy for BilinearF32 {
    type T = f32;
    type W = f32;
    type Acc = f32;
    fn zero_out(&self) -> f32 {
        0.0
    }
    fn weights(&self, t: &Taps) -> [f32; 4] {
        t.weight
    }
    const ZERO: f32 = 0.0;
    #[inline(always)]
    fn mac(&self, acc: f32, w: f32, x: f32) -> f32 {
        acc + w * x
    }
    fn finish(&self, acc: f32) -> f32 {
        acc
    }
}

/// int8 bilinear sampling: per sample the f32 weights are quantised to
/// Q0.15 by [`q15_weights`] (sum exactly 2^15; out-of-map corners then get
/// weight 0, no renormalisation). Per channel the accumulator
/// `acc = sum_k W_k (q_k - zp_in)` is an i32 in units of `s_in * 2^-15`
/// (Q8.15 in input LSBs); `|acc| <= 2^15 * 255 < 2^23`, far below 2^31.
/// The output is `requantize_i8(acc, s_in / s_out / 2^15, zp_out)`: one
/// rounding, half up. An all-zero sample (see module doc) gives `zp_out`.
impl SamplePolicy for BilinearQ8 {
    type T = i8;
    type W = i32;
    type Acc = i32;
    fn zero_out(&self) -> i8 {
        requantize_i8(0, self.rq, self.output.zero_point)
    }
    fn weights(&self, t: &Taps) -> [i32; 4] {
        // Out-of-map corners keep their Q0.15 weight here but are skipped
        // by the loop (no renormalisation), as zero padding does.
        q15_weights(&t.weight)
    }
    const ZERO: i32 = 0;
    #[inline(always)]
    fn mac(&self, acc: i32, w: i32, x: i8) -> i32 {
        // W in [0, 2^15], |q - zp| <= 255; the weights sum to 2^15, so
        // |acc| <= 2^15 * 255 = 8_355_840 < 2^23.
        acc + w * (x as i32 - self.input.zero_point)
    }
    fn finish(&self, acc: i32) -> i8 {
        requantize_i8(acc, self.rq, self.output.zero_point)
    }
}

/// Bilinear sampling in any precision ([`BilinearF32`], [`BilinearQ8`]):
/// `out[i][c]` is the map sampled at `positions[i]` (`[u, v]` in image
/// pixels), `out.len() == positions.len() * C`. The one sampling loop:
/// output rows split through `exec`; each channel sums the in-map corners
/// in the order y0x0, y0x1, y1x0, y1x1.
///
/// Errors: the [`MapGeometry::check`] errors; `ShapeMismatch("bilinear.map")`
/// when `map.len() != H * W * C`; `ShapeMismatch("bilinear.out")`.
pub fn bilinear_sample<P: SamplePolicy>(
    exec: &impl Executor,
    policy: &P,
    map: &[P::T],
    geom: &MapGeometry,
    positions: &[[f32; 2]],
    out: &mut [P::T],
) -> Result<()> {
    check_shapes(geom, map.len(), positions.len(), out.len())?;
    let c = geom.channels;
    if c == 0 {
        return Ok(());
    }
    let zero_out = policy.zero_out();
    let mut no_scratch: [u8; 0] = [];
    for_each_row_part(exec, positions.len(), c, out, &mut no_scratch, 0, |part| {
        for (row, i) in part.out.chunks_exact_mut(c).zip(part.rows.clone()) {
            let [u, v] = positions[i];
            let Some(t) = taps(geom, u, v) else {
                row.fill(zero_out);
                continue;
            };
            let w = policy.weights(&t);
            // The in-map corners, in corner order: inside means pixel <
            // H * W, so each row lies in the map (len H * W * C).
            let mut present: [(P::W, &[P::T]); 4] = [(w[0], &[]); 4];
            let mut n = 0;
            for ((&wk, &inside), &pixel) in w.iter().zip(&t.inside).zip(&t.pixel) {
                if inside {
                    let base = pixel * c;
                    present[n] = (wk, &map[base..base + c]);
                    n += 1;
                }
            }
            let present = &present[..n];
            for (ch, o) in row.iter_mut().enumerate() {
                let mut acc = P::ZERO;
                for &(wk, r) in present {
                    acc = policy.mac(acc, wk, r[ch]);
                }
                *o = policy.finish(acc);
            }
        }
    });
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::exec::SingleThread;

    #[test]
    fn q15_weights_sum_exactly() {
        for w in [
            [0.25f32, 0.25, 0.25, 0.25],
            [1.0, 0.0, 0.0, 0.0],
            [0.1 * 0.3, 0.1 * 0.7, 0.9 * 0.3, 0.9 * 0.7],
            [1.0 / 3.0, 1.0 / 3.0, 1.0 / 6.0, 1.0 / 6.0],
        ] {
            let q = q15_weights(&w);
            assert_eq!(q.iter().sum::<i32>(), Q15_ONE);
            assert!(q.iter().all(|&x| (0..=Q15_ONE).contains(&x)));
        }
    }

    #[test]
    fn pixel_centre_hits_pixel() {
        // 2x2 map, stride 1: centre of pixel (1, 0) is (u, v) = (1.5, 0.5).
        let map = [1.0f32, 2.0, 3.0, 4.0];
        let g = MapGeometry {
            height: 2,
            width: 2,
            channels: 1,
            stride: 1,
        };
        let mut out = [0.0f32; 3];
        let pos = [[1.5, 0.5], [1.0, 1.0], [0.25, 0.5]];
        bilinear_sample(&SingleThread, &BilinearF32, &map, &g, &pos, &mut out).unwrap();
        // Centre; middle of all four; (0.25, 0.5): x = -0.25, only x0+1 = 0
        // inside with weight 0.75 (no renormalisation).
        assert_eq!(out, [2.0, 2.5, 0.75]);
    }
}
