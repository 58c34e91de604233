//! Requantisation: an int32 accumulator times a real multiplier `r`, as the
//! integer arithmetic `acc * M * 2^(shift - 31)` with `M` a Q0.31 value in
//! [0.5, 1) (stored as i32 in [2^30, 2^31)).
//!
//! **Rounding rule**: the exact product `acc * M` (an i64, |.| < 2^62) is
//! divided by `2^(31 - shift)` with *one* rounding, half towards +infinity:
//! `(acc * M + 2^(n-1)) >> n`, `n = 31 - shift` (arithmetic shift). This is
//! TFLite's single-rounding mode (TFLITE_SINGLE_ROUNDING) and CMSIS-NN's
//! CMSIS_NN_USE_SINGLE_ROUNDING, not gemmlowp's double rounding. The result
//! saturates to i32. So `apply(acc) = floor(acc * M / 2^n + 1/2)` exactly,
//! which tests check against i128 arithmetic, and it is within
//! `1/2 + |acc| * 2^-32 * 2^shift` of `acc * r` computed in f64 (the second
//! term is the Q0.31 rounding of `r`, at most 2^-32 relative to 2^shift).
//!
//! `M` and `shift` are derived once, at model load, with the `fixed` crate;
//! the hot path never touches floats.

use crate::error::{Error, Result};
use crate::fixedpoint::saturate::{sat_i32, sat_i8};
use fixed::types::I1F31;

/// Smallest supported shift: `n = 31 - shift <= 62` keeps the rounding
/// constant inside i64. Multipliers below `2^(REQUANT_MIN_SHIFT - 1)` (so
/// that `|acc * r| < 1/2` for every i32 `acc`) are stored as exact zero.
pub const REQUANT_MIN_SHIFT: i32 = -31;
/// Largest supported shift: `n >= 1`. Multipliers at or above 2^30 are rejected.
pub const REQUANT_MAX_SHIFT: i32 = 30;

/// A real multiplier as Q0.31 `multiplier` and power-of-two `shift`:
/// `r = multiplier / 2^31 * 2^shift`. `multiplier == 0` encodes `r == 0`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default, bytemuck::Pod, bytemuck::Zeroable)]
#[repr(C)]
pub struct Requant {
    /// Q0.31 mantissa in [2^30, 2^31), or 0.
    pub multiplier: i32,
    /// Power of two applied after the mantissa, in
    /// [REQUANT_MIN_SHIFT, REQUANT_MAX_SHIFT].
    pub shift: i32,
}

impl Requant {
    /// Exact zero.
    pub const ZERO: Requant = Requant {
        multiplier: 0,
        shift: 0,
    };

    /// Derives `M` and `shift` from a real multiplier `r >= 0` (finite and
    /// below 2^30). `M = round_to_nearest(m * 2^31)` with `r = m * 2^shift`,
    /// `m` in [0.5, 1); if `m` rounds up to 1.0 the pair renormalises to
    /// `(2^30, shift + 1)`.
    pub fn from_real(r: f64) -> Result<Self> {
        if !r.is_finite() {
            return Err(Error::InvalidParameter {
                what: "requant multiplier",
                reason: "must be finite",
            });
        }
        if r < 0.0 {
            return Err(Error::InvalidParameter {
                what: "requant multiplier",
                reason: "must be >= 0",
            });
        }
        if r == 0.0 {
            return Ok(Requant::ZERO);
        }
        let (m, shift) = frexp(r);
        if shift < REQUANT_MIN_SHIFT {
            // r < 2^-32: |acc * r| < 1/2 for all i32 acc, so the exact result
            // under the rounding rule is always 0 (even for acc = i32::MIN,
            // since the product is > -1/2).
            return Ok(Requant::ZERO);
        }
        let (multiplier, shift) = match I1F31::checked_from_num(m) {
            Some(q) => (q.to_bits(), shift),
            None => (1 << 30, shift + 1), // m rounded to 1.0
        };
        if shift > REQUANT_MAX_SHIFT {
            return Err(Error::OutOfRange {
                what: "requant shift",
                index: 0,
                value: shift as i64,
                min: REQUANT_MIN_SHIFT as i64,
                max: REQUANT_MAX_SHIFT as i64,
            });
        }
        Ok(Requant { multiplier, shift })
    }

    /// The real multiplier this pair represents (for reports and tests).
    pub fn to_real(self) -> f64 {
        self.multiplier as f64 / 2_147_483_648.0 * pow2(self.shift)
    }

    /// `acc * r` under the rounding rule above, saturated to i32.
    #[inline(always)]
    pub fn apply(self, acc: i32) -> i32 {
        // Q0.31 x int32 -> i64; |prod| <= 2^31 * (2^31 - 1) < 2^62.
        let prod = acc as i64 * self.multiplier as i64;
        // n in [1, 62] because shift in [-31, 30]; clamp guards hand-built values.
        let n = (31 - self.shift).clamp(1, 62) as u32;
        // prod + 2^(n-1) < 2^62 + 2^61 < 2^63: no overflow.
        sat_i32((prod + (1i64 << (n - 1))) >> n)
    }
}

/// int32 accumulator -> int8 output: `sat_i8(apply(acc) + zero_point)`.
#[inline(always)]
pub fn requantize_i8(acc: i32, rq: Requant, zero_point: i32) -> i8 {
    sat_i8(rq.apply(acc).saturating_add(zero_point))
}

/// `(m, e)` with `x = m * 2^e`, `m` in [0.5, 1), for finite `x > 0`
/// (subnormals are normalised first).
fn frexp(x: f64) -> (f64, i32) {
    let (x, bias) = if x < f64::MIN_POSITIVE {
        (x * pow2(64), -64)
    } else {
        (x, 0)
    };
    let bits = x.to_bits();
    let e = ((bits >> 52) & 0x7ff) as i32;
    let m = f64::from_bits((bits & !(0x7ffu64 << 52)) | (1022u64 << 52));
    (m, e - 1022 + bias)
}

fn pow2(e: i32) -> f64 {
    let mut r = 1.0;
    let mut i = 0;
    while i < e.unsigned_abs() {
        r *= 2.0;
        i += 1;
    }
    if e < 0 {
        1.0 / r
    } else {
        r
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frexp_normalises() {
        assert_eq!(frexp(1.0), (0.5, 1));
        assert_eq!(frexp(0.75), (0.75, 0));
        assert_eq!(frexp(3.0), (0.75, 2));
        let (m, e) = frexp(5e-320);
        assert!((0.5..1.0).contains(&m));
        assert!(e < -1000);
    }

    #[test]
    fn unit_multiplier_is_identity() {
        let rq = Requant::from_real(1.0).unwrap();
        for acc in [0, 1, -1, 12345, -12345, i32::MAX, i32::MIN] {
            assert_eq!(rq.apply(acc), acc);
        }
    }

    #[test]
    fn rounds_half_up() {
        let half = Requant::from_real(0.5).unwrap();
        assert_eq!(half.apply(1), 1); // 0.5 -> 1
        assert_eq!(half.apply(-1), 0); // -0.5 -> 0
        assert_eq!(half.apply(3), 2); // 1.5 -> 2
        assert_eq!(half.apply(-3), -1); // -1.5 -> -1
    }
}
