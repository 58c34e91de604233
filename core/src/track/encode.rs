//! The 64-D sine/cosine encodings of the TAM input and the TAM pair-feature
//! row (paper §3.3, supplement A).
//!
//! All arguments are formed and evaluated in f64 ([`crate::fmath::sin_cos64`]) and
//! rounded once to f32, so every output is the correctly-rounded-or-1-ulp f32
//! of the exact value, in `[-1, 1]`, the same on every target.
//!
//! **Frame gap** ([`enc64_gap`]): 32 geometric wavelengths
//! `lambda_k = 2 * 32^(k/31)` frames (k = 0..31, 2 to 64 frames),
//! `omega_k = 2 pi / lambda_k = pi * 32^(-k/31)`;
//! `out[k] = sin(omega_k g)`, `out[32 + k] = cos(omega_k g)`.
//! 2 frames is the shortest wavelength integer gaps can resolve (Nyquist);
//! 64 frames is the longest so that gaps in `[0, 32]` (any `T_hist <= 32`,
//! the default is 4) lie within half its period: the encoding is injective on
//! `[-32, 32)` and monotone in its last cosine on `[0, 32]`.
//!
//! **Centroid** ([`enc64_centroid`], metres, world frame): per axis
//! `lambda_k = 0.5 m * 2^k`, 11 frequencies for x and y (0.5 m to 512 m), 10
//! for z (0.5 m to 256 m): `2 * (11 + 11 + 10) = 64` dims, none wasted (z
//! varies far less than x/y, so it gives up the longest wavelength). Axis `a`
//! with `K_a` frequencies starts at offset `o_a` = 0, 22, 44:
//! `out[o_a + k] = sin(omega_k x_a)`, `out[o_a + K_a + k] = cos(omega_k x_a)`.
//! 0.5 m resolves the frame-to-frame motion of a pedestrian; the encoding is
//! periodic with 512 m in x/y (256 m in z) and injective on
//! `[-256, 256) x [-256, 256) x [-128, 128)`. The period matters only for
//! two centroids compared with each other, which are never more than two
//! sensor ranges plus `T_hist` frames of ego motion apart (< 256 m), so the
//! wrap of an absolute world position far from the origin is harmless.
//!
//! NaN or infinite inputs give NaN in the affected dims (propagate).

use crate::error::{check_len, Result};
use crate::fmath::{exp64, sin_cos64};

/// Width of every encoding.
pub const ENC_DIM: usize = 64;
/// Frequencies of the frame-gap encoding.
pub const GAP_FREQS: usize = 32;
/// Shortest gap wavelength, frames.
pub const GAP_LAMBDA_MIN: f64 = 2.0;
/// Longest gap wavelength, frames (`GAP_LAMBDA_MIN * 32`).
pub const GAP_LAMBDA_MAX: f64 = 64.0;
/// Frequencies per centroid axis (x, y, z).
pub const CENTROID_FREQS: [usize; 3] = [11, 11, 10];
/// Shortest centroid wavelength, metres; wavelength `k` is `0.5 * 2^k`.
pub const CENTROID_LAMBDA_MIN: f64 = 0.5;

/// Angular frequency `omega_k` of the gap encoding, radians per frame
/// (`pi * 32^(-k/31)`).
pub fn gap_omega(k: usize) -> f64 {
    // 32^(-k/31) = exp(-k * 5 ln2 / 31).
    let e = -(k as f64) * 5.0 * core::f64::consts::LN_2 / (GAP_FREQS as f64 - 1.0);
    2.0 * core::f64::consts::PI / GAP_LAMBDA_MIN * exp64(e)
}

/// Angular frequency `omega_k` of a centroid axis, radians per metre
/// (`2 pi / (0.5 * 2^k)`; exact scaling by powers of two).
pub fn centroid_omega(k: usize) -> f64 {
    let mut w = 2.0 * core::f64::consts::PI / CENTROID_LAMBDA_MIN;
    let mut i = 0;
    while i < k {
        w *= 0.5;
        i += 1;
    }
    w
}

/// 64-D encoding of a frame gap (or any scalar in frames), see module doc.
pub fn enc64_gap(gap: f32, out: &mut [f32; ENC_DIM]) {
    let g = gap as f64;
    let (lo, hi) = out.split_at_mut(GAP_FREQS);
    for (k, (s, c)) in lo.iter_mut().zip(hi.iter_mut()).enumerate() {
        let (sv, cv) = sin_cos64(gap_omega(k) * g);
        *s = sv as f32;
        *c = cv as f32;
    }
}

// The centroid split fills the 64 dims exactly.
const _: () = assert!(2 * (CENTROID_FREQS[0] + CENTROID_FREQS[1] + CENTROID_FREQS[2]) == ENC_DIM);

/// 64-D encoding of a mask centroid `[x, y, z]` in metres, see module doc.
pub fn enc64_centroid(c: [f32; 3], out: &mut [f32; ENC_DIM]) {
    let mut o = 0;
    for (&x, &kf) in c.iter().zip(CENTROID_FREQS.iter()) {
        // o + 2 kf <= 64 by the const assertion above.
        for k in 0..kf {
            let (sv, cv) = sin_cos64(centroid_omega(k) * x as f64);
            out[o + k] = sv as f32;
            out[o + kf + k] = cv as f32;
        }
        o += 2 * kf;
    }
}

/// Length of a TAM pair-feature row for query width `d`:
/// `64 + 64 + d + d + 64 + 1`.
pub const fn pair_feature_len(d: usize) -> usize {
    3 * ENC_DIM + 2 * d + 1
}

/// One side of a TAM pair: a track's (or tracklet's) mask centroid and
/// query.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PairSide<'q> {
    /// Mask centroid, metres, world frame.
    pub centroid: [f32; 3],
    /// Query (`D` values).
    pub query: &'q [f32],
}

/// Writes the TAM input row of one (track `a`, tracklet `b`) pair, `[a, b]
/// = sides`:
/// `[enc64(a.centroid), enc64(b.centroid), a.query, b.query, enc64(gap), iou]`
/// at offsets `0, 64, 128, 128 + d, 128 + 2d, 192 + 2d` (`d =
/// a.query.len()`). `a` is the memory-bank track, `b` the current tracklet,
/// `gap` the frame gap between them (frames), `iou` their mask IoU on the
/// shared frame (0 when they share none).
///
/// Errors: `ShapeMismatch` for `"tam.query_b"` (length differs from
/// `a.query`) or `"tam.pair_row"` (length is not [`pair_feature_len`]).
/// NaN inputs propagate into the row.
pub fn pair_features(sides: [PairSide<'_>; 2], gap: f32, iou: f32, row: &mut [f32]) -> Result<()> {
    let [a, b] = sides;
    let d = a.query.len();
    check_len("tam.query_b", d, b.query.len())?;
    check_len("tam.pair_row", pair_feature_len(d), row.len())?;
    let mut enc = [0.0f32; ENC_DIM];
    let o = 2 * ENC_DIM;
    for (k, side) in sides.iter().enumerate() {
        enc64_centroid(side.centroid, &mut enc);
        row[k * ENC_DIM..(k + 1) * ENC_DIM].copy_from_slice(&enc);
        row[o + k * d..o + (k + 1) * d].copy_from_slice(side.query);
    }
    enc64_gap(gap, &mut enc);
    row[o + 2 * d..o + 2 * d + ENC_DIM].copy_from_slice(&enc);
    row[o + 2 * d + ENC_DIM] = iou;
    Ok(())
}
