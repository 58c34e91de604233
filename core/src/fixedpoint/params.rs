//! Quantisation parameters: per tensor (activations) and per channel (weights).

use crate::error::{Error, Result};
use crate::fixedpoint::requant::Requant;
use crate::fmath;

/// Per-tensor affine int8 parameters: `real = scale * (q - zero_point)`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct QuantParams {
    /// Positive, finite step between adjacent int8 values.
    pub scale: f32,
    /// The int8 value that represents real 0, in [-128, 127].
    pub zero_point: i32,
}

impl QuantParams {
    /// Checked constructor: scale finite and > 0, zero point in int8 range.
    pub fn new(scale: f32, zero_point: i32) -> Result<Self> {
        if !(scale.is_finite() && scale > 0.0) {
            return Err(Error::InvalidParameter {
                what: "quant.scale",
                reason: "must be finite and > 0",
            });
        }
        if !(-128..=127).contains(&zero_point) {
            return Err(Error::OutOfRange {
                what: "quant.zero_point",
                index: 0,
                value: zero_point as i64,
                min: -128,
                max: 127,
            });
        }
        Ok(QuantParams { scale, zero_point })
    }

    /// Asymmetric parameters covering `[min, max]` widened to include 0 (so 0
    /// is exact, as padding and ReLU need). A degenerate range (min == max ==
    /// 0, or non-finite bounds) falls back to scale 1/128 around 0.
    pub fn from_range(min: f32, max: f32) -> Self {
        let lo = if min.is_finite() { min.min(0.0) } else { 0.0 };
        let hi = if max.is_finite() { max.max(0.0) } else { 0.0 };
        let span = (hi as f64) - (lo as f64);
        if span <= 0.0 || !span.is_finite() {
            return QuantParams {
                scale: 1.0 / 128.0,
                zero_point: 0,
            };
        }
        let scale = span / 255.0;
        // zero point = -128 - lo/scale, rounded and clamped into int8.
        let zp = fmath::round((-128.0 - lo as f64 / scale) as f32) as i32;
        QuantParams {
            scale: scale as f32,
            zero_point: zp.clamp(-128, 127),
        }
    }

    /// Symmetric parameters (zero point 0) for values in `[-absmax, absmax]`,
    /// range [-127, 127].
    pub fn symmetric(absmax: f32) -> Self {
        let a = absmax.abs();
        if !(a.is_finite() && a > 0.0) {
            return QuantParams {
                scale: 1.0 / 127.0,
                zero_point: 0,
            };
        }
        QuantParams {
            scale: a / 127.0,
            zero_point: 0,
        }
    }

    /// Nearest int8 (ties away from zero), saturating; NaN maps to the zero
    /// point (real 0).
    pub fn quantize(&self, x: f32) -> i8 {
        if x.is_nan() {
            return self.zero_point as i8;
        }
        let q = fmath::round(x / self.scale) as f64 + self.zero_point as f64;
        q.clamp(-128.0, 127.0) as i8
    }

    /// The real value of `q`.
    pub fn dequantize(&self, q: i8) -> f32 {
        self.scale * (q as i32 - self.zero_point) as f32
    }
}

/// Two validated parameter sets and the multiplier from the first to the
/// second, `s_in / s_out / divisor` (the `divisor` names the accumulator's
/// extra fixed-point unit, e.g. 2^15 for Q0.15 weights; 1 for none): the
/// one-time part shared by the int8 resampling kernels' constructors.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Rescale {
    /// Input parameters (checked).
    pub input: QuantParams,
    /// Output parameters (checked).
    pub output: QuantParams,
    /// `s_in / s_out / divisor` as a Q0.31 multiplier and shift.
    pub rq: Requant,
}

impl Rescale {
    /// Checks both parameter sets ([`QuantParams::new`]) and derives the
    /// multiplier ([`Requant::from_real`]'s errors).
    pub fn new(input: QuantParams, output: QuantParams, divisor: f64) -> Result<Self> {
        let input = QuantParams::new(input.scale, input.zero_point)?;
        let output = QuantParams::new(output.scale, output.zero_point)?;
        let rq = Requant::from_real(input.scale as f64 / output.scale as f64 / divisor)?;
        Ok(Rescale { input, output, rq })
    }
}

/// Per-output-channel symmetric weight scales (zero point 0).
#[derive(Clone, Copy, Debug)]
pub struct ChannelScales<'a> {
    /// One positive scale per output channel.
    pub scales: &'a [f32],
}

impl<'a> ChannelScales<'a> {
    /// Checked view: every scale finite and > 0.
    pub fn new(scales: &'a [f32]) -> Result<Self> {
        Self::named("weight scale", scales)
    }

    /// [`ChannelScales::new`] with the errors naming `what`.
    pub fn named(what: &'static str, scales: &'a [f32]) -> Result<Self> {
        for (i, s) in scales.iter().enumerate() {
            if !s.is_finite() {
                return Err(Error::NonFinite { what, index: i });
            }
            if *s <= 0.0 {
                return Err(Error::InvalidParameter {
                    what,
                    reason: "must be > 0",
                });
            }
        }
        Ok(ChannelScales { scales })
    }

    /// Quantises one weight of channel `c` to [-127, 127].
    pub fn quantize(&self, c: usize, w: f32) -> i8 {
        let s = self.scales.get(c).copied().unwrap_or(1.0);
        if w.is_nan() {
            return 0;
        }
        fmath::round(w / s).clamp(-127.0, 127.0) as i8
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn range_includes_zero_exactly() {
        let q = QuantParams::from_range(-1.0, 3.0);
        assert_eq!(q.dequantize(q.zero_point as i8), 0.0);
        assert!((q.dequantize(-128) + 1.0).abs() <= q.scale);
        assert!((q.dequantize(127) - 3.0).abs() <= q.scale);
        let r = QuantParams::from_range(0.5, 2.0);
        assert_eq!(r.zero_point, -128);
    }

    #[test]
    fn rejects_bad_params() {
        assert!(QuantParams::new(0.0, 0).is_err());
        assert!(QuantParams::new(f32::NAN, 0).is_err());
        assert!(QuantParams::new(1.0, 128).is_err());
        assert!(ChannelScales::new(&[1.0, -1.0]).is_err());
    }

    #[test]
    fn degenerate_range_falls_back() {
        let q = QuantParams::from_range(0.0, 0.0);
        assert_eq!(q.zero_point, 0);
        assert!(q.scale > 0.0);
        assert_eq!(q.quantize(f32::NAN), 0);
    }
}
