//! 2D max-pooling (the ResNet stem: `k = 3, stride = 2, pad = 1`; any
//! `k >= 1`, `stride >= 1`, `pad <= k / 2`), f32 and int8, NHWC single image
//! `h x w x c` -> `out_h x out_w x c` with
//! `out = (in + 2 * pad - k) / stride + 1` per dimension (floor, as PyTorch;
//! [`conv_out_dim`](crate::kernels::conv2d::conv_out_dim)). An empty input
//! dimension gives an empty output. The window taps are conv2d's
//! (`tap_range`); `pad <= k / 2` keeps every window non-empty.
//!
//! # Padding
//! Padded taps are skipped, i.e. padding is `-inf` (PyTorch, TFLite): it
//! never wins. `pad <= k / 2` (PyTorch's rule, checked) guarantees every
//! window holds at least one real pixel, so no output is padding-only.
//!
//! # int8
//! Output parameters are the input parameters (TFLite's requirement for
//! MAX_POOL_2D). Dequantisation `s (q - zp)` with `s > 0` is strictly
//! increasing, so the int8 max is exactly the quantised real max: zero
//! error, no requantisation, nothing to prepare. In particular padding does
//! not act as the zero point (which could win over negative values): it is
//! skipped.
//!
//! # f32 NaN
//! NaN propagates: a window holding a NaN yields NaN (as PyTorch's
//! `max_pool2d`). Otherwise the result is the exact maximum; among equal
//! values (`-0.0 == +0.0`) the first in scan order (ky, kx ascending) is
//! kept.
//!
//! # Parallelism
//! Output rows are split into parts; every output depends on its window
//! only, so any part count gives identical results. No scratch.

use crate::error::{check_len, check_nonzero, Error, Result};
use crate::exec::{for_each_row_part, Executor, RowPart};
use crate::kernels::conv2d::{len3, tap_range, window_out_hw};

/// Geometry of a max-pool.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct MaxPool2dShape {
    /// Input height.
    pub h: usize,
    /// Input width.
    pub w: usize,
    /// Channels (in = out).
    pub c: usize,
    /// Window size (>= 1).
    pub k: usize,
    /// Stride (>= 1).
    pub stride: usize,
    /// Padding on each side (<= k / 2).
    pub pad: usize,
}

impl MaxPool2dShape {
    /// The ResNet stem pool (`3 x 3`, stride 2, pad 1) on an `h x w x c` map.
    pub const fn resnet_stem(h: usize, w: usize, c: usize) -> Self {
        MaxPool2dShape {
            h,
            w,
            c,
            k: 3,
            stride: 2,
            pad: 1,
        }
    }

    /// `(out_h, out_w, input_len, output_len)`.
    ///
    /// Errors: `InvalidParameter` for `"max_pool2d.stride"` (0),
    /// `"max_pool2d.k"` (0, or larger than the padded input),
    /// `"max_pool2d.pad"` (> k / 2); `CapacityExceeded` on size overflow.
    pub fn validate(&self) -> Result<(usize, usize, usize, usize)> {
        check_nonzero("max_pool2d.stride", self.stride)?;
        check_nonzero("max_pool2d.k", self.k)?;
        if self.pad > self.k / 2 {
            return Err(Error::InvalidParameter {
                what: "max_pool2d.pad",
                reason: "must be <= k / 2 (no padding-only windows)",
            });
        }
        // pad <= k/2, so in + 2*pad overflows only if in + k does: checked here.
        self.h
            .max(self.w)
            .checked_add(self.k)
            .ok_or(Error::CapacityExceeded {
                what: "max_pool2d.input",
                capacity: usize::MAX,
                requested: usize::MAX,
            })?;
        let (out_h, out_w) = window_out_hw(
            "max_pool2d.k",
            self.h,
            self.w,
            self.k,
            self.stride,
            self.pad,
        )?;
        let input_len = len3("max_pool2d.input", self.h, self.w, self.c)?;
        let output_len = len3("max_pool2d.output", out_h, out_w, self.c)?;
        Ok((out_h, out_w, input_len, output_len))
    }
}

/// An element [`max_pool2d`] takes maxima of.
pub trait PoolElement: Copy + Send + Sync {
    /// The running maximum `m` after the value `v`.
    fn max_step(m: Self, v: Self) -> Self;
}

/// int8: exact (the output parameters are the input's).
impl PoolElement for i8 {
    #[inline(always)]
    fn max_step(m: i8, v: i8) -> i8 {
        m.max(v)
    }
}

/// f32: NaN propagates (see the module docs).
impl PoolElement for f32 {
    #[inline(always)]
    fn max_step(m: f32, v: f32) -> f32 {
        if v > m || v.is_nan() {
            v
        } else {
            m
        }
    }
}

/// Max-pool, int8 (output params = input params; exact) or f32 (NaN
/// propagates; see module docs): `out[c]` is the maximum of the window's
/// valid taps, padding never wins. Errors: those of
/// [`MaxPool2dShape::validate`], `ShapeMismatch` for `"max_pool2d.input"`
/// and `"max_pool2d.output"`.
pub fn max_pool2d<E: Executor, T: PoolElement>(
    exec: &E,
    s: &MaxPool2dShape,
    input: &[T],
    out: &mut [T],
) -> Result<()> {
    let (out_h, out_w, input_len, output_len) = s.validate()?;
    check_len("max_pool2d.input", input_len, input.len())?;
    check_len("max_pool2d.output", output_len, out.len())?;
    let c = s.c;
    let mut no_scratch: [u8; 0] = [];
    for_each_row_part(
        exec,
        out_h,
        out_w * c,
        out,
        &mut no_scratch,
        0,
        |p: &mut RowPart<'_, T>| {
            for (j, oy) in p.rows.clone().enumerate() {
                let (ky_lo, ky_hi) = tap_range(oy, s.stride, s.pad, s.k, s.h);
                for ox in 0..out_w {
                    let (kx_lo, kx_hi) = tap_range(ox, s.stride, s.pad, s.k, s.w);
                    let o = &mut p.out[(j * out_w + ox) * c..][..c];
                    let mut first = true;
                    for ky in ky_lo..ky_hi {
                        let iy = oy * s.stride + ky - s.pad;
                        for kx in kx_lo..kx_hi {
                            let ix = ox * s.stride + kx - s.pad;
                            let px = &input[(iy * s.w + ix) * c..][..c];
                            if first {
                                o.copy_from_slice(px);
                                first = false;
                            } else {
                                for (m, &v) in o.iter_mut().zip(px) {
                                    *m = T::max_step(*m, v);
                                }
                            }
                        }
                    }
                }
            }
        },
    );
    Ok(())
}

/// [`max_pool2d`] of int8 values.
pub use self::max_pool2d as max_pool2d_i8;
/// [`max_pool2d`] of f32 values.
pub use self::max_pool2d as max_pool2d_f32;

#[cfg(test)]
mod tests {
    use super::*;
    use crate::exec::SingleThread;

    #[test]
    fn stem_pool_sizes() {
        let s = MaxPool2dShape::resnet_stem(240, 428, 1);
        assert_eq!(s.validate().unwrap().0, 120);
        assert_eq!(s.validate().unwrap().1, 214);
    }

    #[test]
    fn padding_never_wins() {
        let s = MaxPool2dShape::resnet_stem(2, 2, 1);
        let input = [-100i8, -90, -80, -70];
        let mut out = [0i8; 1];
        max_pool2d_i8(&SingleThread, &s, &input, &mut out).unwrap();
        assert_eq!(out, [-70]);
    }
}
