//! Positional encoding `E` (paper §3.2) of voxel centres, f32 and int8.
//!
//! For a voxel centre `p = (x, y, z)` (metres, sensor frame) and `D`
//! dimensions (`D % 4 == 0`, `R = D / 4`) the encoding is, in this order:
//!
//! ```text
//! E[0   .. R ]  = sin(2 pi B p)     Fourier features (Tancik et al.), B: R x 3
//! E[R   .. 2R]  = cos(2 pi B p)
//! E[2R  .. 3R]  = sin(2 pi f r)     depth features, r = |p|, f: R
//! E[3R  .. 4R]  = cos(2 pi f r)
//! ```
//!
//! `B` (row-major `R x 3`, cycles per metre) and `f` (`R`, cycles per metre)
//! are model parameters passed as slices ([`PosEnc::new`]), so a trained
//! model's matrices load from the blob; [`posenc_default_params`] fills a
//! deterministic default.
//!
//! # Numerics
//! The phase `2 pi (b0 x + b1 y + b2 z)` (resp. `2 pi f r`, `r` by
//! [`fmath::sqrt64`]) is evaluated in **f64** from the f32 inputs (the
//! products of two f32 are exact in f64; each of the <= 4 further operations
//! rounds by at most 2^-53 relative), then [`fmath::sin_cos64`]. So the f32
//! argument rounding that an all-f32 evaluation would suffer
//! (`2 pi |B| |p| 2^-24`, 2e-4 rad at a phase of 3000) does not occur; the
//! f32 output is within
//! `2^-25 + 2^-50 |phase| + 2^-50` of the exact value for the f32 inputs
//! (half an ulp of a value in [-1, 1]; the phase's f64 rounding; sin_cos64's
//! own error, ~1e-15 for |phase| < 1e6), which `tests/posenc.rs` checks.
//! Positional encodings are allowed f32/f64 (DESIGN.md §2): they are not in
//! the int8 hot path and depend only on voxel coordinates.
//!
//! **int8**: the same f64 value `v` is quantised once with the caller's
//! [`QuantParams`]: `q = sat_i8(round_half_away(v / scale) + zp)` (the
//! division in f64), i.e. within `1/2 LSB + 1e-9 LSB` of the exact
//! `v / scale + zp` before saturation (saturation only moves towards the
//! representable range). Choose e.g. `QuantParams::symmetric(1.0)`.
//!
//! # Domain and bad input
//! - `|x|, |y|, |z| <= POSENC_MAX_ABS_COORD_M` (1024 m) and every frequency
//!   `|B_ij|, |f_i| <= POSENC_MAX_ABS_FREQ` (32 cycles/m, a 3 cm
//!   wavelength): then `|phase| <= 2 pi 32 * 3 * 1024 < 6.2e5`, inside
//!   sin_cos64's accurate range.
//! - **Non-finite coordinates are an error** (`NonFinite("posenc.centres")`
//!   with the element index), not a zero encoding: voxel centres come from
//!   integer voxel coordinates, so a NaN here is a bug upstream that must not
//!   be hidden. Coordinates beyond 1024 m give `OutOfRange("posenc.centres")`.
//!   Every centre is checked before any output is written.
//!
//! Output rows (one per centre) are split into parts through the
//! [`Executor`]; each row depends only on its centre, so any part count gives
//! bit-identical results. No scratch.

use crate::error::{check_len, checked_mul, Error, Result};
use crate::exec::{for_each_row_part, Executor};
use crate::fixedpoint::QuantParams;
use crate::fmath;

/// Shortest default wavelength (m): two 0.1 m voxels, the finest period a
/// 0.1 m grid can represent (Nyquist).
pub const POSENC_MIN_WAVELENGTH_M: f64 = 0.2;
/// Longest default wavelength (m): longer than the 140 m span of a 70 m
/// range sensor's `[-70, 70]`, so the coarsest sin/cos pair is injective
/// over the whole scene.
pub const POSENC_MAX_WAVELENGTH_M: f64 = 160.0;
/// `ln(POSENC_MAX_WAVELENGTH_M / POSENC_MIN_WAVELENGTH_M) = ln 800`
/// (no `ln` in no_std; `tests/posenc.rs` checks it against std).
pub const POSENC_LN_WAVELENGTH_RATIO: f64 = 6.684_611_727_667_927;
/// Largest accepted |coordinate| in metres.
pub const POSENC_MAX_ABS_COORD_M: f32 = 1024.0;
/// Largest accepted |frequency| in cycles per metre.
pub const POSENC_MAX_ABS_FREQ: f32 = 32.0;

const TAU: f64 = core::f64::consts::TAU;

/// The parameters of the encoding: dimension `D` and views of `B`
/// (`D/4 x 3`, row-major) and `f` (`D/4`), both in cycles per metre.
#[derive(Clone, Copy, Debug)]
pub struct PosEnc<'a> {
    dim: usize,
    b: &'a [f32],
    f: &'a [f32],
}

fn check_freqs(what: &'static str, v: &[f32]) -> Result<()> {
    for (i, &x) in v.iter().enumerate() {
        if !x.is_finite() {
            return Err(Error::NonFinite { what, index: i });
        }
        if x.abs() > POSENC_MAX_ABS_FREQ {
            return Err(Error::InvalidParameter {
                what,
                reason: "|frequency| must be <= 32 cycles/m",
            });
        }
    }
    Ok(())
}

fn check_dim(dim: usize) -> Result<()> {
    if dim == 0 || dim % 4 != 0 {
        return Err(Error::InvalidParameter {
            what: "posenc.dim",
            reason: "must be a positive multiple of 4",
        });
    }
    Ok(())
}

impl<'a> PosEnc<'a> {
    /// Checked view. Errors: `InvalidParameter("posenc.dim")` unless `dim`
    /// is a positive multiple of 4; `ShapeMismatch("posenc.b")` unless
    /// `b.len() == 3 * dim / 4`; `ShapeMismatch("posenc.f")` unless
    /// `f.len() == dim / 4`; `NonFinite` / `InvalidParameter` for a
    /// frequency that is not finite or exceeds [`POSENC_MAX_ABS_FREQ`].
    pub fn new(dim: usize, b: &'a [f32], f: &'a [f32]) -> Result<Self> {
        check_dim(dim)?;
        let r = dim / 4;
        check_len("posenc.b", 3 * r, b.len())?;
        check_len("posenc.f", r, f.len())?;
        check_freqs("posenc.b", b)?;
        check_freqs("posenc.f", f)?;
        Ok(PosEnc { dim, b, f })
    }

    /// The encoding dimension `D`.
    pub fn dim(&self) -> usize {
        self.dim
    }

    /// Evaluates one centre, calling `put(i, v)` with runs `v` of at most
    /// [`LANES`] consecutive values `E[i..i + v.len()]` (in f64, |.| <= 1)
    /// that together cover `0..D` once. `p` must hold 3 finite, in-range
    /// coordinates.
    ///
    /// The `D/2` phases (Fourier rows, then depth frequencies) go through
    /// [`sin_cos_lanes`] [`LANES`] at a time: the same operations as
    /// [`fmath::sin_cos64`] on each, independent lanes the compiler
    /// vectorises (its divisions dominate the cost).
    #[inline]
    fn encode(&self, p: &[f32], mut put: impl FnMut(usize, &[f64])) {
        let r4 = self.dim / 4;
        let (x, y, z) = match p {
            [x, y, z] => (*x as f64, *y as f64, *z as f64),
            _ => return,
        };
        let r = fmath::sqrt64(x * x + y * y + z * z);
        // Phase j < r4: Fourier row j (outputs j, r4 + j); j >= r4: depth
        // frequency j - r4 (outputs r4 + j, 2 r4 + j). A run never crosses
        // r4, so its sines and its cosines are each contiguous.
        let phase = |j: usize| -> f64 {
            if j < r4 {
                match self.b.get(3 * j..3 * j + 3) {
                    // f32 x f32 products are exact in f64.
                    Some(&[b0, b1, b2]) => TAU * (b0 as f64 * x + b1 as f64 * y + b2 as f64 * z),
                    _ => 0.0,
                }
            } else {
                let fk = self.f.get(j - r4).copied().unwrap_or(0.0);
                TAU * (fk as f64 * r)
            }
        };
        let n = 2 * r4;
        let mut j0 = 0;
        while j0 < n {
            let end = if j0 < r4 { r4 } else { n };
            let m = LANES.min(end - j0);
            let mut ph = [0.0f64; LANES];
            for (l, v) in ph.iter_mut().take(m).enumerate() {
                *v = phase(j0 + l);
            }
            let (sv, cv) = sin_cos_lanes(&ph);
            let (si, ci) = if j0 < r4 {
                (j0, r4 + j0)
            } else {
                (r4 + j0, 2 * r4 + j0)
            };
            put(si, &sv[..m]);
            put(ci, &cv[..m]);
            j0 += m;
        }
    }
}

/// [`fmath::round64`] (half away from zero) for `|q| < 2^31`, through `i32`
/// (which vectorises; `round64` truncates through `i64`, equal here).
#[inline(always)]
fn round_small(q: f64) -> f64 {
    let t = (q as i32) as f64;
    let d = q - t;
    let up = if d >= 0.5 { t + 1.0 } else { t };
    if d <= -0.5 {
        t - 1.0
    } else {
        up
    }
}

/// Phases evaluated together by [`sin_cos_lanes`].
const LANES: usize = 8;

/// Largest |phase| the lane path takes: below it `|x / (pi/2)| < 2^31`, so
/// the truncation through `i32` equals [`fmath::round64`]'s through `i64`.
/// Phases inside the module's domain (`< 6.2e5`) are far below.
const LANE_LIMIT: f64 = 1_000_000_000.0;

/// [`fmath::sin_cos64`] of every lane, bit-identical: the same reduction
/// (`k = round_half_away(x / (pi/2))`, the two-part pi/2), the same 10-step
/// Horner recurrences with the same divisors, the same quadrant selection,
/// each lane on its own, so the loops vectorise. The rounding goes through
/// `i32` (equal to `round64`'s `i64` for `|x / (pi/2)| < 2^31`); a lane
/// outside [`LANE_LIMIT`] or non-finite is recomputed by `sin_cos64`
/// itself.
#[inline]
fn sin_cos_lanes(x: &[f64; LANES]) -> ([f64; LANES], [f64; LANES]) {
    const PIO2_HI: f64 = f64::from_bits(0x3ff9_21fb_5440_0000);
    const PIO2_LO: f64 = f64::from_bits(0x3dd0_b461_1a62_6331);
    let mut k = [0.0f64; LANES];
    let mut r = [0.0f64; LANES];
    let mut r2 = [0.0f64; LANES];
    for l in 0..LANES {
        // |q| < 2^31 here; larger lanes are recomputed below.
        k[l] = round_small(x[l] / core::f64::consts::FRAC_PI_2);
        r[l] = (x[l] - k[l] * PIO2_HI) - k[l] * PIO2_LO;
        r2[l] = r[l] * r[l];
    }
    let mut s = [0.0f64; LANES];
    let mut c = [0.0f64; LANES];
    let mut i = 10;
    while i > 0 {
        let n = i as f64;
        let ds = (2.0 * n) * (2.0 * n + 1.0);
        let dc = (2.0 * n - 1.0) * (2.0 * n);
        for l in 0..LANES {
            s[l] = 1.0 - s[l] * r2[l] / ds;
            c[l] = 1.0 - c[l] * r2[l] / dc;
        }
        i -= 1;
    }
    let mut so = [0.0f64; LANES];
    let mut co = [0.0f64; LANES];
    for l in 0..LANES {
        let sl = s[l] * r[l];
        let cl = c[l];
        // (k as i64).rem_euclid(4) == (k as i32) & 3 for |k| < 2^31.
        (so[l], co[l]) = match (k[l] as i32) & 3 {
            0 => (sl, cl),
            1 => (cl, -sl),
            2 => (-sl, -cl),
            _ => (-cl, sl),
        };
    }
    for l in 0..LANES {
        // NaN fails `<`: non-finite lanes go to sin_cos64 too.
        if x[l].abs().partial_cmp(&LANE_LIMIT) != Some(core::cmp::Ordering::Less) {
            (so[l], co[l]) = fmath::sin_cos64(x[l]);
        }
    }
    (so, co)
}

/// Fills the deterministic default `B` (`3 * dim / 4`) and `f` (`dim / 4`).
///
/// Axis-aligned, log-spaced frequencies (NeRF style; no RNG, so identical
/// on every target): with `R = dim / 4` Fourier rows and `L = ceil(R / 3)`
/// levels, row `k` has its only non-zero entry on axis `k % 3` with the
/// frequency of level `j = k / 3`:
/// `freq(j, L) = (1 / 160 m) * 800^(j / (L - 1))` cycles/m, i.e. wavelengths
/// log-spaced from [`POSENC_MAX_WAVELENGTH_M`] down to
/// [`POSENC_MIN_WAVELENGTH_M`] (`L = 1`: only the 160 m wavelength). When
/// `R` is not a multiple of 3 the finest level lacks the last axes.
/// The depth frequencies are `f_i = freq(i, R)`.
///
/// Errors: as [`PosEnc::new`] for `dim`, `b.len()` and `f.len()`.
pub fn posenc_default_params(dim: usize, b: &mut [f32], f: &mut [f32]) -> Result<()> {
    check_dim(dim)?;
    let r = dim / 4;
    check_len("posenc.b", 3 * r, b.len())?;
    check_len("posenc.f", r, f.len())?;
    let freq = |j: usize, levels: usize| -> f32 {
        let t = if levels <= 1 {
            0.0
        } else {
            j as f64 / (levels - 1) as f64
        };
        (fmath::exp64(POSENC_LN_WAVELENGTH_RATIO * t) / POSENC_MAX_WAVELENGTH_M) as f32
    };
    let levels = r.div_ceil(3);
    for (k, row) in b.chunks_exact_mut(3).enumerate() {
        row.fill(0.0);
        row[k % 3] = freq(k / 3, levels);
    }
    for (i, fi) in f.iter_mut().enumerate() {
        *fi = freq(i, r);
    }
    Ok(())
}

/// Checks shapes and every coordinate before any output is written.
fn check_centres(dim: usize, centres: &[f32], n: usize, out_len: usize) -> Result<()> {
    check_len(
        "posenc.centres",
        checked_mul("posenc.centres", n, 3)?,
        centres.len(),
    )?;
    check_len("posenc.out", checked_mul("posenc.out", n, dim)?, out_len)?;
    for (i, &v) in centres.iter().enumerate() {
        if !v.is_finite() {
            return Err(Error::NonFinite {
                what: "posenc.centres",
                index: i,
            });
        }
        if v.abs() > POSENC_MAX_ABS_COORD_M {
            return Err(Error::OutOfRange {
                what: "posenc.centres",
                index: i,
                value: v as i64,
                min: -(POSENC_MAX_ABS_COORD_M as i64),
                max: POSENC_MAX_ABS_COORD_M as i64,
            });
        }
    }
    Ok(())
}

/// f32 positional encodings of `n` centres (`centres`: `n x 3`, metres)
/// into `out` (`n x D`, layout in the module docs), rows split through
/// `exec`. `n == 0` is Ok.
///
/// Errors: `ShapeMismatch("posenc.centres" | "posenc.out")`;
/// `NonFinite("posenc.centres")` / `OutOfRange("posenc.centres")` with the
/// element index (see the module docs). On error `out` is untouched.
pub fn posenc_f32<E: Executor>(
    exec: &E,
    pe: &PosEnc<'_>,
    centres: &[f32],
    n: usize,
    out: &mut [f32],
) -> Result<()> {
    let dim = pe.dim;
    check_centres(dim, centres, n, out.len())?;
    if n == 0 {
        return Ok(());
    }
    let mut no_scratch: [u8; 0] = [];
    for_each_row_part(exec, n, dim, out, &mut no_scratch, 0, |part| {
        for (o, r) in part.out.chunks_exact_mut(dim).zip(part.rows.clone()) {
            // r < n and centres.len() == 3 n.
            pe.encode(&centres[3 * r..3 * r + 3], |i, v| {
                if let Some(o) = o.get_mut(i..i + v.len()) {
                    for (y, &e) in o.iter_mut().zip(v) {
                        *y = e as f32;
                    }
                }
            });
        }
    });
    Ok(())
}

/// int8 positional encodings: the f64 value of [`posenc_f32`] quantised
/// once with `out_q` (`sat_i8(round_half_away(v / scale) + zp)`, see the
/// module docs). Errors: as [`posenc_f32`], plus `InvalidParameter` /
/// `OutOfRange` from [`QuantParams::new`] for bad `out_q`.
pub fn posenc_i8<E: Executor>(
    exec: &E,
    pe: &PosEnc<'_>,
    centres: &[f32],
    n: usize,
    out_q: QuantParams,
    out: &mut [i8],
) -> Result<()> {
    let q = QuantParams::new(out_q.scale, out_q.zero_point)?;
    let dim = pe.dim;
    check_centres(dim, centres, n, out.len())?;
    if n == 0 {
        return Ok(());
    }
    let scale = q.scale as f64;
    let zp = q.zero_point as f64;
    let mut no_scratch: [u8; 0] = [];
    for_each_row_part(exec, n, dim, out, &mut no_scratch, 0, |part| {
        for (o, r) in part.out.chunks_exact_mut(dim).zip(part.rows.clone()) {
            pe.encode(&centres[3 * r..3 * r + 3], |i, v| {
                if let Some(o) = o.get_mut(i..i + v.len()) {
                    for (y, &e) in o.iter_mut().zip(v) {
                        // |e| <= 1 and scale >= 2^-149, so |e / scale| <
                        // 2^150: clamp before rounding keeps the cast in
                        // range (and round_small equal to round64).
                        let t = (e / scale).clamp(-512.0, 512.0);
                        *y = (round_small(t) + zp).clamp(-128.0, 127.0) as i8;
                    }
                }
            });
        }
    });
    Ok(())
}

#[cfg(test)]
mod tests {
    extern crate std;
    use super::*;
    use std::vec;

    fn same(a: f64, b: f64) -> bool {
        a.to_bits() == b.to_bits() || (a.is_nan() && b.is_nan())
    }

    /// `round_small` is `round64` on halves, near-halves, signed zeros and
    /// the ends of its range.
    #[test]
    fn round_small_equals_round64() {
        let mut xs = vec![0.0, -0.0, 512.0, -512.0, 2147483647.0, -2147483647.0];
        for k in -600..=600 {
            let h = k as f64 * 0.5;
            xs.extend([h, h + 1e-12, h - 1e-12, h.next_up(), h.next_down()]);
        }
        for x in xs {
            assert!(same(round_small(x), fmath::round64(x)), "x = {x:e}");
        }
    }

    /// Every lane equals `fmath::sin_cos64` bit for bit: quadrant and
    /// rounding boundaries, signed zeros, the domain's ends, beyond the
    /// lane limit, non-finite values, and a deterministic sweep.
    #[test]
    fn lanes_equal_sin_cos64() {
        let h = core::f64::consts::FRAC_PI_2;
        let mut xs = vec![
            0.0,
            -0.0,
            1e-300,
            -1e-300,
            h,
            -h,
            0.5 * h,
            -0.5 * h,
            1.5 * h,
            -1.5 * h,
            2.5 * h,
            -2.5 * h,
            6.2e5,
            -6.2e5,
            LANE_LIMIT,
            -LANE_LIMIT,
            2.0 * LANE_LIMIT,
            1e300,
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::NAN,
        ];
        for k in -20..=20 {
            for e in [-1e-9, 0.0, 1e-9] {
                xs.push((k as f64 + 0.5) * h * (1.0 + e));
                xs.push(k as f64 * h * (1.0 + e));
            }
        }
        let mut u: u64 = 0x9e37_79b9_7f4a_7c15;
        for _ in 0..20_000 {
            u ^= u << 13;
            u ^= u >> 7;
            u ^= u << 17;
            let t = (u >> 11) as f64 / (1u64 << 53) as f64;
            xs.push((t - 0.5) * 2.0 * 6.2e5 * t * t);
        }
        while xs.len() % LANES != 0 {
            xs.push(1.0);
        }
        for chunk in xs.chunks_exact(LANES) {
            let mut a = [0.0; LANES];
            a.copy_from_slice(chunk);
            let (s, c) = sin_cos_lanes(&a);
            for l in 0..LANES {
                let (ws, wc) = fmath::sin_cos64(a[l]);
                assert!(same(s[l], ws) && same(c[l], wc), "x = {:e}", a[l]);
            }
        }
    }
}
