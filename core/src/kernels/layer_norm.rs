//! LayerNorm over the channel dimension, `y = gamma * (x - mean) /
//! sqrt(var + eps) + beta` per row (biased variance, as PyTorch), f32 and
//! int8 in and out. Rows are `rows x channels`, split through the
//! [`Executor`]; each row is computed from itself alone.
//!
//! # int8 ([`LayerNormI8`])
//! With `x = s_in (q - zp_in)`, the normalised value is
//! `n = (q - mean_q) / sqrt(var_q + eps / s_in^2)`: the input zero point
//! cancels and the input scale cancels except through epsilon, which is
//! converted into the integer variance domain once, at prepare. Per row of
//! `C` channels (formats of every intermediate):
//! - `S1 = sum q` (i32, `|S1| <= 128 C <= 2^20`), `S2 = sum q^2` (i64).
//! - `d_i = C q_i - S1` (i64, exact integer `C (q_i - mean_q)`,
//!   `|d_i| <= 255 C < 2^21`).
//! - `V = C S2 - S1^2` (i64, exact integer `C^2 var_q`, `0 <= V < 2^40`).
//! - `E = round(C^2 eps / s_in^2 * 2^20)` (u64 Q.20 in units of `V`,
//!   precomputed, at most `2^62`), `VT = (V << 20) + E` (u64 Q.20 of
//!   `C^2 (var_q + eps / s_in^2) = (C sigma_q)^2`, `< 2^63`).
//! - Normalise: `k = leading_zeros(VT) / 2`, `VN = VT << 2k` in
//!   `[2^62, 2^64)`; `R = isqrt(VN)` in `[2^31, 2^32)` is `C sigma_q` in
//!   Q.(10 + k) (floor: relative error `< 2^-31`).
//! - `INV = round(2^63 / R)` (u64 in `[2^31, 2^32]`, `2^(53-k) / (C sigma_q)`,
//!   relative error `<= 2^-32`), one division per row.
//! - `N_i = round(d_i * INV / 2^(29-k))` (i32 Q7.24 of `n_i`; `|n_i| <=
//!   sqrt(C - 1) < 2^6.5`, so `|N_i| < 2^30.5`; `d_i * INV < 2^53`; when
//!   `V > 0`, `VT >= 2^20` so the shift `29 - k` is in `[8, 29]`).
//!   `V == 0` (all values equal) gives `N_i = 0`, output `beta`: no division
//!   by zero, whatever `eps`.
//! - `F_i = rq_i(+-N_i)`, `rq_i = |gamma_i| / s_out * 2^(12-24)` (i32, the
//!   output in LSB as Q.12; the sign of gamma applied to `N_i` first).
//! - `B_i = round(beta_i / s_out * 2^12) + zp_out * 2^12` (i32 Q.12).
//! - `y_i = sat_i8((F_i + B_i + 2^11) >> 12)` (i64 sum, one rounding half up).
//!
//! Prepare rejects `|gamma_i| / s_out * (sqrt(C) + 1) >= 2^19` and
//! `|beta_i / s_out| > 2^18` (`InvalidParameter`), so `F_i` never saturates
//! and the Q.12 sum is exact.
//!
//! **Error** vs the f64 LayerNorm of the dequantised input, in output LSB,
//! with `g = |gamma_i| / s_out`: `1/2` (final rounding) `+ 2^-12` (rounding
//! of `F` and of `B` in Q.12) `+ g 2^-25` (rounding of `N`) `+ g |n| 2^-21`
//! (relative error of `1/sigma`: `E` rounded to Q.20 with `VT >= 2^20`
//! gives `2^-22`, `R` and `INV` `2^-31 + 2^-32`, the Q0.31 multiplier
//! `2^-31`).
//!
//! # f32 ([`LayerNormF32`])
//! Mean and (two-pass) variance in f64, `1 / sqrt(var + eps)` in f64, each
//! output `(x_i - mean) * inv * gamma_i + beta_i` evaluated in f64 and
//! rounded once to f32. When `var + eps == 0` (a constant row with
//! `eps == 0`) `inv` is 0 and the row outputs `beta`, never dividing by
//! zero. A NaN or infinite element makes its whole row NaN.

use crate::error::{check_capacity, check_len, check_non_negative, Error, Result};
use crate::exec::Executor;
use crate::fixedpoint::{sat_i32, sat_i8, QuantParams, Requant};
use crate::fmath;
use crate::kernels::epilogue::check_quant_params;
use crate::kernels::softmax::{check_rows, map_rows};

/// Most channels an int8 LayerNorm supports (keeps `V << 20` below 2^60 and
/// `N` inside Q7.24).
pub const LAYER_NORM_MAX_CHANNELS: usize = 8192;
/// Fractional bits of the variance domain (`E` and `VT`, Q.20).
const VAR_FRAC: u32 = 20;
/// Fractional bits of the normalised value `N` (Q7.24).
const N_FRAC: i32 = 24;
/// Fractional bits of the output domain (`F`, `B`: output LSB as Q.12).
const OUT_FRAC: u32 = 12;
/// Largest precomputed epsilon term `E`.
const EPS_FX_MAX: u64 = 1 << 62;

/// `floor(sqrt(n))`, exact for every `u64` (bit-by-bit, 32 steps, no
/// floats; `u64::isqrt` in std gives the same).
pub const fn isqrt_u64(n: u64) -> u64 {
    let mut rem = n;
    let mut root = 0u64;
    let mut bit = 1u64 << 62;
    while bit > n {
        bit >>= 2;
    }
    // Invariant: root < 2^63 and root + bit < 2^64 at every step.
    while bit != 0 {
        if rem >= root + bit {
            rem -= root + bit;
            root = (root >> 1) + bit;
        } else {
            root >>= 1;
        }
        bit >>= 2;
    }
    root
}

/// Rounds half away from zero to i64; `|x|` must be below 2^62 (checked by
/// callers).
fn round_i64(x: f64) -> i64 {
    let t = x as i64;
    let d = x - t as f64;
    if d >= 0.5 {
        t + 1
    } else if d <= -0.5 {
        t - 1
    } else {
        t
    }
}

/// Per-channel int8 parameters (16 bytes, `Pod` so a model blob can hold
/// them).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default, bytemuck::Pod, bytemuck::Zeroable)]
#[repr(C)]
pub struct LayerNormChannelI8 {
    /// `|gamma| / s_out * 2^-12`: Q7.24 normalised value -> output Q.12.
    pub gamma: Requant,
    /// Nonzero when gamma is negative (the normalised value is negated).
    pub negate: i32,
    /// `round(beta / s_out * 2^12) + zp_out * 2^12`, output Q.12.
    pub beta: i32,
}

/// A validated int8 LayerNorm: a view of its per-channel parameters and the
/// epsilon term. See the module docs for the arithmetic.
#[derive(Clone, Copy, Debug)]
pub struct LayerNormI8<'a> {
    ch: &'a [LayerNormChannelI8],
    eps_fx: u64,
}

impl<'a> LayerNormI8<'a> {
    /// Validates precomputed parameters: at most
    /// [`LAYER_NORM_MAX_CHANNELS`] channels, `eps_fx <= 2^62`.
    pub fn new(channels: &'a [LayerNormChannelI8], eps_fx: u64) -> Result<Self> {
        check_capacity(
            "layer_norm.channels",
            LAYER_NORM_MAX_CHANNELS,
            channels.len(),
        )?;
        if eps_fx > EPS_FX_MAX {
            return Err(Error::InvalidParameter {
                what: "layer_norm.eps",
                reason: "epsilon term exceeds 2^62",
            });
        }
        Ok(LayerNormI8 {
            ch: channels,
            eps_fx,
        })
    }

    /// Derives the parameters from floats into `storage` (one entry per
    /// channel): `gamma`, `beta` of length `C = storage.len()`, `eps >= 0`,
    /// input and output quantisation. Errors: lengths (`ShapeMismatch`),
    /// `C > LAYER_NORM_MAX_CHANNELS` (`CapacityExceeded`), non-finite values
    /// (`NonFinite`), `eps / s_in^2 * C^2 * 2^20 > 2^62` or gamma / beta too
    /// large for the output scale (`InvalidParameter`, see module docs).
    pub fn prepare(
        gamma: &[f32],
        beta: &[f32],
        eps: f32,
        input: QuantParams,
        output: QuantParams,
        storage: &'a mut [LayerNormChannelI8],
    ) -> Result<Self> {
        let c = storage.len();
        check_capacity("layer_norm.channels", LAYER_NORM_MAX_CHANNELS, c)?;
        check_len("layer_norm.gamma", c, gamma.len())?;
        check_len("layer_norm.beta", c, beta.len())?;
        check_quant_params("layer_norm.input", input)?;
        check_quant_params("layer_norm.output", output)?;
        check_non_negative("layer_norm.eps", eps)?;
        check_finite("layer_norm.gamma", gamma)?;
        check_finite("layer_norm.beta", beta)?;
        let s_in = input.scale as f64;
        let s_out = output.scale as f64;
        let c64 = c as f64;
        // E: Q.20 in units of V = C^2 var_q.
        let e = c64 * c64 * (eps as f64) / (s_in * s_in) * (1u64 << VAR_FRAC) as f64;
        if e.is_nan() || e > EPS_FX_MAX as f64 {
            return Err(Error::InvalidParameter {
                what: "layer_norm.eps",
                reason: "eps / s_in^2 * C^2 * 2^20 exceeds 2^62",
            });
        }
        let eps_fx = round_i64(e) as u64;
        let gamma_limit = (1u64 << (31 - OUT_FRAC)) as f64 / (fmath::sqrt64(c64) + 1.0);
        let beta_limit = (1u64 << (30 - OUT_FRAC)) as f64;
        let out_scale = (1u64 << OUT_FRAC) as f64;
        for (i, slot) in storage.iter_mut().enumerate() {
            let g = gamma.get(i).copied().unwrap_or(0.0) as f64 / s_out;
            let b = beta.get(i).copied().unwrap_or(0.0) as f64 / s_out;
            if g.abs() >= gamma_limit {
                return Err(Error::InvalidParameter {
                    what: "layer_norm.gamma",
                    reason: "|gamma| / s_out * (sqrt(C) + 1) must be below 2^19",
                });
            }
            if b.abs() > beta_limit {
                return Err(Error::InvalidParameter {
                    what: "layer_norm.beta",
                    reason: "|beta| / s_out must be at most 2^18",
                });
            }
            // |B| <= 2^30 + 128 * 2^12 < 2^31.
            let beta_fx = round_i64(b * out_scale) + (output.zero_point as i64) * out_scale as i64;
            *slot = LayerNormChannelI8 {
                gamma: Requant::from_real(g.abs() * out_scale / (1u64 << N_FRAC) as f64)?,
                negate: (g < 0.0) as i32,
                beta: sat_i32(beta_fx),
            };
        }
        LayerNormI8::new(storage, eps_fx)
    }

    /// Channels per row.
    pub fn channels(&self) -> usize {
        self.ch.len()
    }
    /// The per-channel parameters.
    pub fn channel_params(&self) -> &'a [LayerNormChannelI8] {
        self.ch
    }
    /// The epsilon term `E` (Q.20, units of `C^2 var_q`).
    pub fn eps_fx(&self) -> u64 {
        self.eps_fx
    }
}

fn check_finite(what: &'static str, v: &[f32]) -> Result<()> {
    match v.iter().position(|x| !x.is_finite()) {
        Some(index) => Err(Error::NonFinite { what, index }),
        None => Ok(()),
    }
}

/// A prepared LayerNorm of some precision ([`LayerNormF32`],
/// [`LayerNormI8`]): what [`layer_norm`] runs.
pub trait LayerNormLayer: Sync {
    /// Input and output element.
    type T: Sync + Send;
    /// Channels per row.
    fn channels(&self) -> usize;
    /// One row `x` into `y` (both `channels()` long).
    fn row(&self, x: &[Self::T], y: &mut [Self::T]);
}

/// LayerNorm of `rows` rows of `ln.channels()` values, int8 or f32: `x`
/// and `out` are `rows x C`, output rows split through `exec`.
pub fn layer_norm<E: Executor, L: LayerNormLayer>(
    exec: &E,
    ln: &L,
    rows: usize,
    x: &[L::T],
    out: &mut [L::T],
) -> Result<()> {
    let c = ln.channels();
    check_rows(NAMES, rows, c, x.len(), out.len())?;
    map_rows(exec, rows, c, x, out, |x, y| ln.row(x, y));
    Ok(())
}

/// [`layer_norm`] of an int8 layer.
pub use self::layer_norm as layer_norm_i8;
/// [`layer_norm`] of an f32 layer.
pub use self::layer_norm as layer_norm_f32;

/// The names of the shape errors.
const NAMES: [&str; 2] = ["layer_norm.x", "layer_norm.out"];

impl LayerNormLayer for LayerNormI8<'_> {
    type T = i8;
    fn channels(&self) -> usize {
        LayerNormI8::channels(self)
    }
    /// One row, the int8 scalar reference (formats in the module docs).
    fn row(&self, x: &[i8], y: &mut [i8]) {
        let c = self.ch.len() as i64;
        // S1: i32, |S1| <= 128 * 8192 = 2^20. S2: i64.
        let s1: i32 = x.iter().map(|&q| q as i32).sum();
        let s2: i64 = x.iter().map(|&q| q as i64 * q as i64).sum();
        let s1 = s1 as i64;
        // V = C^2 var_q, exact, in [0, 2^40).
        let v = c * s2 - s1 * s1;
        // (INV, shift) with N = round(d * INV / 2^shift); V == 0 -> N = 0.
        let (inv, shift) = if v > 0 {
            // VT: Q.20, < 2^60 + 2^62.
            let vt = ((v as u64) << VAR_FRAC) + self.eps_fx;
            let k = vt.leading_zeros() / 2;
            // R in [2^31, 2^32).
            let r = isqrt_u64(vt << (2 * k));
            // INV = round(2^63 / R) in [2^31, 2^32].
            let inv = ((1u64 << 63) + (r >> 1)) / r.max(1);
            // VT >= 2^20 -> k <= 21 -> shift >= 8; k >= 0 -> shift <= 29.
            (inv as i64, (29 - k as i32).clamp(1, 62) as u32)
        } else {
            (0, 1)
        };
        let half = 1i64 << (shift - 1);
        let out_half = 1i64 << (OUT_FRAC - 1);
        for ((yo, &q), ch) in y.iter_mut().zip(x).zip(self.ch) {
            // d: C (q - mean_q), |d| < 2^21; d * INV < 2^53.
            let d = c * q as i64 - s1;
            // N: Q7.24 of the normalised value.
            let n = sat_i32((d * inv + half) >> shift);
            let n = if ch.negate != 0 {
                n.saturating_neg()
            } else {
                n
            };
            // F + B: output LSB in Q.12 (i64, exact).
            let t = ch.gamma.apply(n) as i64 + ch.beta as i64;
            *yo = sat_i8(sat_i32((t + out_half) >> OUT_FRAC));
        }
    }
}

/// A validated f32 LayerNorm (a view of gamma and beta).
#[derive(Clone, Copy, Debug)]
pub struct LayerNormF32<'a> {
    gamma: &'a [f32],
    beta: &'a [f32],
    eps: f32,
}

impl<'a> LayerNormF32<'a> {
    /// `gamma` and `beta` of equal length (the channel count), `eps` finite
    /// and `>= 0`. Non-finite gamma or beta propagate to their channel.
    pub fn new(gamma: &'a [f32], beta: &'a [f32], eps: f32) -> Result<Self> {
        check_len("layer_norm.beta", gamma.len(), beta.len())?;
        check_non_negative("layer_norm.eps", eps)?;
        Ok(LayerNormF32 { gamma, beta, eps })
    }
    /// Channels per row.
    pub fn channels(&self) -> usize {
        self.gamma.len()
    }
}

impl LayerNormLayer for LayerNormF32<'_> {
    type T = f32;
    fn channels(&self) -> usize {
        LayerNormF32::channels(self)
    }
    /// One row, the f32 reference (f64 statistics, see module docs).
    fn row(&self, x: &[f32], y: &mut [f32]) {
        if x.is_empty() {
            return;
        }
        let c = x.len() as f64;
        let mean = x.iter().map(|&v| v as f64).sum::<f64>() / c;
        let var = x
            .iter()
            .map(|&v| {
                let d = v as f64 - mean;
                d * d
            })
            .sum::<f64>()
            / c;
        let denom = var + self.eps as f64;
        // NaN denom (non-finite input) fails `> 0`: inv = 0, and (x - mean) is
        // NaN, so the row is NaN; a zero denom (constant row, eps 0) gives beta.
        let inv = if denom > 0.0 {
            1.0 / fmath::sqrt64(denom)
        } else {
            0.0
        };
        for (((yo, &v), &g), &b) in y.iter_mut().zip(x).zip(self.gamma).zip(self.beta) {
            *yo = ((v as f64 - mean) * inv * g as f64 + b as f64) as f32;
        }
    }
}
