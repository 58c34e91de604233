//! Dense 2D convolution for the image encoder (ResNet-18/50 stem and blocks,
//! FPN lateral and output convs), f32 and int8, with fused bias, optional
//! residual add (the ResNet shortcut) and activation.
//!
//! # Layout and shape
//! - Input: one NHWC image without the batch dim, `h x w x c_in` row-major
//!   (`input[(y * w + x) * c_in + ci]`).
//! - Weights: `[c_out][k][k][c_in]`; bias `[c_out]`.
//! - Output (and residual): `out_h x out_w x c_out`.
//! - Square kernels of any **odd** size `k >= 1` (1, 3 and 7 are the ones the
//!   network uses); even `k` is rejected, so "same" padding is always
//!   `pad = k / 2`. `stride >= 1`, symmetric zero padding `pad >= 0`.
//! - Output size (floor, as PyTorch): `out = (in + 2 * pad - k) / stride + 1`,
//!   for each of h and w (see [`conv_out_dim`]). An empty input dimension
//!   (`in == 0`) gives an empty output dimension; a kernel larger than the
//!   padded input (`in + 2 * pad < k`, `in > 0`) is an error.
//!
//! # Padding
//! Padded taps are *skipped* (they contribute real 0). In f32 a NaN/inf
//! weight therefore never meets padding (no `0 * inf`). In int8 real 0 is the
//! input zero point, so a padded tap would contribute `w * (zp_in - zp_in) =
//! 0`; skipping it is the same thing.
//!
//! # int8 zero-point handling (the choice)
//! The accumulator is `acc = bias[c] + sum_taps w * (x - zp_in)`, the zero
//! point subtracted **inside the loop** (TFLite's reference kernel and
//! CMSIS-NN's im2col both add the input offset per element). The TFLite
//! optimisation of folding `-zp_in * sum(w)` into the bias is only valid for
//! output pixels whose window touches no padding; doing it here would need a
//! separate border path. The in-loop form is correct everywhere and is the
//! oracle later SIMD kernels (which may fold in the interior and correct the
//! borders) must match bit for bit.
//!
//! # Accumulator bound
//! `|w| <= 127` (checked at prepare: -128 is rejected) and
//! `|x - zp_in| <= X = max(127 - zp_in, 128 + zp_in)` (X = 128 for zp_in = 0,
//! 255 at most), so every partial sum satisfies
//! `|acc| <= max|bias| + k*k*c_in * 127 * X`, which [`Conv2dI8::prepare`]
//! checks is `< 2^31` (for symmetric inputs this is the usual
//! `k*k*c_in*128*127 < 2^31`, i.e. `k*k*c_in <= 132104`).
//!
//! # int8 output stage
//! The shared [`EpilogueI8`](crate::kernels::epilogue::EpilogueI8) (bounds derived in `kernels/epilogue.rs`):
//! - No residual: `q = sat_i8(Requant(s_in*s_w[c]/s_out)(acc) + zp_out)`: one
//!   rounding, `|q - y/s_out - zp_out| <= 1/2 + 2^-31 |y|/s_out` LSB before
//!   saturation (y the exact real output).
//! - Residual `r` (params `s_r, zp_r`): both terms are brought into the
//!   common fixed-point domain, output LSBs with
//!   [`ADD_FRAC_BITS`](crate::kernels::epilogue::ADD_FRAC_BITS) = 12
//!   fractional bits (Q19.12): `t1 = Requant(s_in*s_w[c]/s_out*2^12)(acc)`,
//!   `t2 = Requant(s_r/s_out*2^12)(r - zp_r)`, then
//!   `q = sat_i8(floor((t1 + t2) / 2^12 + 1/2) + zp_out)`.
//!   Error: `1/2 + 2 * 2^-13 + 2^-31 (|y_conv| + |y_res|)/s_out` LSB.
//! - Activation ([`ActI8`]): [`ActI8::relu`]`(zp_out)` clamps at `zp_out`
//!   (exact: quantisation is monotone and maps real 0 to `zp_out`, so no
//!   extra rounding); `Lut` maps the requantised value through a
//!   [`Lut256`](crate::fixedpoint::Lut256)
//!   whose input parameters must be the `output` parameters given to
//!   prepare (adds the LUT's own rounding).
//!
//! # Parallelism
//! Output image rows `y` are split into parts through the executor; each
//! output value is computed from its inputs alone in the fixed order bias,
//! taps `ky, kx, ci` ascending, residual, activation. Any part count gives
//! bit-identical results, f32 included. No scratch is needed.
//!
//! [`ActI8`]: crate::kernels::epilogue::ActI8
//! [`ActI8::relu`]: crate::kernels::epilogue::ActI8::relu

use crate::arena::{Arena, ArenaPlan};
use crate::error::{check_len, check_nonzero, checked_mul, Error, Result};
use crate::exec::{for_each_row_part, Executor};
use crate::fixedpoint::{Activation, Requant};
use crate::isa::MR;
use crate::kernels::dot::{DotLayer, DotOp, DotPolicy, F32Dot, I8Dot};
use crate::kernels::epilogue::{prepare_i8_layer, I8LayerConfig};
use crate::kernels::gemm::{TapProduct, TapTile, MAX_TAP_TILES};
use heapless::Vec;

/// Output size of a convolution or pooling window along one dimension:
/// `(input + 2 * pad - k) / stride + 1` (floor), `Some(0)` for `input == 0`,
/// `None` when `stride == 0`, `k == 0`, `input + 2 * pad` overflows or the
/// window is larger than the padded input. Shared with `pool`.
pub const fn conv_out_dim(input: usize, k: usize, stride: usize, pad: usize) -> Option<usize> {
    if stride == 0 || k == 0 {
        return None;
    }
    if input == 0 {
        return Some(0);
    }
    let padded = match pad.checked_mul(2) {
        Some(p2) => match input.checked_add(p2) {
            Some(v) => v,
            None => return None,
        },
        None => return None,
    };
    if padded < k {
        None
    } else {
        Some((padded - k) / stride + 1)
    }
}

/// Output height and width of a window of size `k` ([`conv_out_dim`] per
/// dimension); `InvalidParameter` naming `what` (the window size) when the
/// window is larger than the padded input. Shared with `pool`.
pub(crate) fn window_out_hw(
    what: &'static str,
    h: usize,
    w: usize,
    k: usize,
    stride: usize,
    pad: usize,
) -> Result<(usize, usize)> {
    let too_big = Error::InvalidParameter {
        what,
        reason: "window larger than the padded input",
    };
    let out_h = conv_out_dim(h, k, stride, pad).ok_or(too_big)?;
    let out_w = conv_out_dim(w, k, stride, pad).ok_or(too_big)?;
    Ok((out_h, out_w))
}

/// `a * b * c`, the length of an `a x b x c` tensor (`CapacityExceeded`
/// naming `what` on overflow). Shared with `pool` and `upsample`.
pub(crate) fn len3(what: &'static str, a: usize, b: usize, c: usize) -> Result<usize> {
    checked_mul(what, checked_mul(what, a, b)?, c)
}

/// Geometry of one convolution.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Conv2dShape {
    /// Input height (rows).
    pub h: usize,
    /// Input width.
    pub w: usize,
    /// Input channels.
    pub c_in: usize,
    /// Output channels.
    pub c_out: usize,
    /// Kernel size (odd, >= 1).
    pub k: usize,
    /// Stride (>= 1), the same along h and w.
    pub stride: usize,
    /// Zero padding on each side, the same along h and w.
    pub pad: usize,
}

/// Derived sizes of a validated [`Conv2dShape`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Conv2dDims {
    /// Output height.
    pub out_h: usize,
    /// Output width.
    pub out_w: usize,
    /// `h * w * c_in`.
    pub input_len: usize,
    /// `c_out * k * k * c_in`.
    pub weights_len: usize,
    /// `out_h * out_w * c_out` (also the residual length).
    pub output_len: usize,
}

impl Conv2dShape {
    /// Checks the parameters and computes the output size and slice lengths.
    ///
    /// Errors: `InvalidParameter` for `stride == 0` (`"conv2d.stride"`), even
    /// or zero `k` (`"conv2d.k"`), a kernel larger than the padded input
    /// (`"conv2d.k"`); `CapacityExceeded` when a size overflows `usize`.
    pub fn validate(&self) -> Result<Conv2dDims> {
        check_nonzero("conv2d.stride", self.stride)?;
        if self.k % 2 == 0 {
            return Err(Error::InvalidParameter {
                what: "conv2d.k",
                reason: "kernel size must be odd (1, 3, 5, 7, ...)",
            });
        }
        checked_mul("conv2d.pad", self.pad, 2)?
            .checked_add(self.h.max(self.w))
            .ok_or(Error::CapacityExceeded {
                what: "conv2d.pad",
                capacity: usize::MAX,
                requested: usize::MAX,
            })?;
        let (out_h, out_w) =
            window_out_hw("conv2d.k", self.h, self.w, self.k, self.stride, self.pad)?;
        let input_len = len3("conv2d.input", self.h, self.w, self.c_in)?;
        let kk = checked_mul("conv2d.weights", self.k, self.k)?;
        let weights_len = len3("conv2d.weights", self.c_out, kk, self.c_in)?;
        let output_len = len3("conv2d.output", out_h, out_w, self.c_out)?;
        Ok(Conv2dDims {
            out_h,
            out_w,
            input_len,
            weights_len,
            output_len,
        })
    }

    /// Multiply-accumulates of one full evaluation counting padded taps
    /// (`out_h * out_w * c_out * k * k * c_in`), for throughput reports;
    /// 0 when the shape is invalid or the count overflows.
    pub fn macs(&self) -> u64 {
        match self.validate() {
            Ok(d) => (d.out_h as u64)
                .saturating_mul(d.out_w as u64)
                .saturating_mul(d.weights_len as u64),
            Err(_) => 0,
        }
    }
}

/// Valid kernel taps along one dimension for the output coordinate `o`:
/// `t` in `lo..hi` has input coordinate `o * stride + t - pad` in `0..len`.
/// `lo <= hi <= k`; the range is empty for outputs whose window lies
/// entirely in the padding. `len + pad` must not overflow (validated).
#[inline(always)]
pub(crate) fn tap_range(
    o: usize,
    stride: usize,
    pad: usize,
    k: usize,
    len: usize,
) -> (usize, usize) {
    let base = o * stride;
    let lo = pad.saturating_sub(base).min(k);
    let hi = k.min((len + pad).saturating_sub(base));
    (lo, hi.max(lo))
}

// ---------------------------------------------------------------------------
// the layer
// ---------------------------------------------------------------------------

/// A convolution in any precision: the validated shape and sizes, the
/// weights (`[c_out][k][k][c_in]`) and what the layer keeps of its
/// precision ([`DotLayer`]). [`Conv2dF32`], [`Conv2dI8`] and
/// [`Conv2dDq`](crate::kernels::conv2d_dq::Conv2dDq) are its precisions;
/// [`Conv2d::run`] runs any of them.
pub type Conv2d<'a, L> = DotOp<'a, (Conv2dShape, Conv2dDims), L>;

/// The f32 convolution: weights, bias and activation bound to a shape.
pub type Conv2dF32<'a> = Conv2d<'a, F32Dot<'a>>;

impl<L: DotLayer> Conv2d<'_, L> {
    /// The validated sizes.
    pub fn dims(&self) -> Conv2dDims {
        self.geom.1
    }

    /// `out = act(bias + conv(input) [+ residual])` in the layer's
    /// precision (int8: `act(requant(bias + conv(input - zp_in)) [+
    /// residual])`; a float layer of an int8 model: `quantize` of the f32
    /// result on the dequantised input and residual).
    ///
    /// NaN (f32): a NaN (or inf) input value reaches every output whose
    /// window covers it (ReLU keeps NaN: [`Activation::eval`]); outputs
    /// whose window does not cover it are unaffected (padding taps are
    /// skipped, not multiplied). NaN weights/bias/residual propagate
    /// likewise.
    ///
    /// `residual` is optional for an f32 layer and required exactly when an
    /// int8 layer was prepared with residual parameters. Errors:
    /// `InvalidParameter` (`"conv2d.residual"`) for a residual missing
    /// although prepared, or given although not prepared
    /// ([`DotLayer::check_residual`]); `ShapeMismatch` for
    /// `"conv2d.input"`, `"conv2d.residual"`, `"conv2d.output"`.
    pub fn run<E: Executor>(
        &self,
        exec: &E,
        input: &[<L::Dot as DotPolicy>::In],
        residual: Option<&[<L::Dot as DotPolicy>::In]>,
        out: &mut [<L::Dot as DotPolicy>::Out],
    ) -> Result<()> {
        self.layer
            .check_residual("conv2d.residual", residual.is_some())?;
        // int8: int32 accumulator, integer units of s_in*s_w[co];
        // |acc| <= max|bias| + k*k*c_in*127*X < 2^31 (prepare).
        let g = (&self.geom.0, &self.geom.1);
        let pol = self.layer.policy();
        conv2d_run(exec, &pol, g, self.weights, input, residual, out)
    }
}

impl<'a> Conv2dF32<'a> {
    /// Checks the shape (see [`Conv2dShape::validate`]), the weight length
    /// (`"conv2d.weights"`) and the bias length (`"conv2d.bias"`, `c_out`).
    pub fn new(
        shape: Conv2dShape,
        weights: &'a [f32],
        bias: Option<&'a [f32]>,
        act: Activation,
    ) -> Result<Self> {
        let dims = shape.validate()?;
        check_len("conv2d.weights", dims.weights_len, weights.len())?;
        if let Some(b) = bias {
            check_len("conv2d.bias", shape.c_out, b.len())?;
        }
        Ok(DotOp {
            geom: (shape, dims),
            weights,
            layer: F32Dot { bias, act },
        })
    }
}

/// The one loop nest of every precision: checks the input, residual and
/// output lengths against the validated geometry, splits the output image
/// rows through `exec`, and computes each output from
/// [`DotPolicy::bias`] (or [`DotPolicy::zero`]), then kernel rows `ky`
/// ascending, each one [`DotPolicy::dot`] over the contiguous valid columns
/// and channels (padding taps skipped), then [`DotPolicy::finish`].
///
/// On a SIMD ISA every pixel with a non-empty window runs that same order
/// as a tap product ([`DotPolicy::tap_dots`]: a tap is a kernel row's
/// valid columns): 8 pixels of one output row a tile where the window is
/// whole along x, 8 rows of one border column a tile elsewhere, up to
/// [`MAX_TAP_TILES`] tiles of one [`TapKey`] per call. Pixels with empty
/// windows, every pixel on the scalar ISA, and every pixel where the policy
/// has no tiled product run the per-output loop ([`conv2d_pixel`]).
fn conv2d_run<P: DotPolicy, E: Executor>(
    exec: &E,
    pol: &P,
    (s, d): (&Conv2dShape, &Conv2dDims),
    weights: &[P::Weight],
    input: &[P::In],
    residual: Option<&[P::In]>,
    out: &mut [P::Out],
) -> Result<()> {
    check_len("conv2d.input", d.input_len, input.len())?;
    if let Some(r) = residual {
        check_len("conv2d.residual", d.output_len, r.len())?;
    }
    check_len("conv2d.output", d.output_len, out.len())?;
    let isa = exec.isa();
    let (c_out, out_w) = (s.c_out, d.out_w);
    let cols = interior_columns(s, out_w);
    let mut no_scratch: [u8; 0] = [];
    for_each_row_part(exec, d.out_h, out_w * c_out, out, &mut no_scratch, 0, |p| {
        let out = &mut *p.out;
        let (first, rows) = (p.rows.start, p.rows.len());
        let pixel = |out: &mut [P::Out], id: usize| {
            let (oy, ox) = (first + id / out_w, id % out_w);
            conv2d_pixel(pol, (s, d), weights, input, residual, oy, ox, out, id);
        };
        if isa.is_scalar() {
            (0..rows * out_w).for_each(|id| pixel(out, id));
            return;
        }
        let flush = |pend: &mut Pending, out: &mut [P::Out]| {
            if pend.tiles.is_empty() {
                return;
            }
            let tp = tap_product(s, input, weights, pend.key);
            let r0 = first * out_w * c_out;
            let done = pol.tap_dots(isa, &tp, &pend.tiles, |id, o0, accs| {
                let (at, n) = (id * c_out + o0, accs.len());
                let res = residual.and_then(|r| r.get(r0 + at..r0 + at + n));
                if let Some(ys) = out.get_mut(at..at + n) {
                    pol.finish_started_run(isa, o0, accs, res, ys);
                }
            });
            if !done {
                for t in pend.tiles.iter() {
                    (0..t.m).for_each(|r| pixel(out, t.id + r * t.step));
                }
            }
            pend.tiles.clear();
        };
        let mut pend = Pending {
            key: TapKey::default(),
            tiles: Vec::new(),
        };
        let push = |pend: &mut Pending, out: &mut [P::Out], key: TapKey, tile: TapTile| {
            if key != pend.key || pend.tiles.is_full() {
                flush(pend, out);
                pend.key = key;
            }
            let _ = pend.tiles.push(tile);
        };
        // Whole windows along x: tiles along each output row.
        for j in 0..rows {
            let ky = tap_range(first + j, s.stride, s.pad, s.k, s.h);
            if ky.0 == ky.1 {
                continue;
            }
            let key = TapKey {
                ky,
                kx: (0, s.k),
                vertical: false,
            };
            for ox0 in cols.clone().step_by(MR) {
                let m = (cols.end - ox0).min(MR);
                let (x0, id) = (tap_x0(s, first + j, ox0, key), j * out_w + ox0);
                push(&mut pend, out, key, TapTile { x0, m, id, step: 1 });
            }
        }
        // Border columns: tiles down each column, over rows sharing `ky`.
        for ox in (0..out_w).filter(|ox| !cols.contains(ox)) {
            let kx = tap_range(ox, s.stride, s.pad, s.k, s.w);
            let mut j = 0;
            while j < rows {
                let ky = tap_range(first + j, s.stride, s.pad, s.k, s.h);
                let mut m = 1;
                while m < MR
                    && j + m < rows
                    && tap_range(first + j + m, s.stride, s.pad, s.k, s.h) == ky
                {
                    m += 1;
                }
                if ky.0 < ky.1 && kx.0 < kx.1 {
                    let key = TapKey {
                        ky,
                        kx,
                        vertical: true,
                    };
                    let (x0, id) = (tap_x0(s, first + j, ox, key), j * out_w + ox);
                    push(
                        &mut pend,
                        out,
                        key,
                        TapTile {
                            x0,
                            m,
                            id,
                            step: out_w,
                        },
                    );
                }
                j += m;
            }
        }
        flush(&mut pend, out);
        // Empty windows (outputs wholly in the padding): bias and finish.
        for j in 0..rows {
            let ky = tap_range(first + j, s.stride, s.pad, s.k, s.h);
            for ox in 0..out_w {
                let kx = tap_range(ox, s.stride, s.pad, s.k, s.w);
                if ky.0 == ky.1 || kx.0 == kx.1 {
                    pixel(out, j * out_w + ox);
                }
            }
        }
    });
    Ok(())
}

/// What the pixels of one tap product share: their valid kernel rows and
/// columns, and whether a tile runs along an output row or down a column.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
struct TapKey {
    ky: (usize, usize),
    kx: (usize, usize),
    vertical: bool,
}

/// Tiles waiting for one tap product.
struct Pending {
    key: TapKey,
    tiles: Vec<TapTile, MAX_TAP_TILES>,
}

/// Output columns whose window lies inside the input along x (no padded
/// column): `ox * stride >= pad` and `ox * stride - pad + k <= w`.
fn interior_columns(s: &Conv2dShape, out_w: usize) -> core::ops::Range<usize> {
    let lo = s.pad.div_ceil(s.stride);
    let hi = match (s.w + s.pad).checked_sub(s.k) {
        Some(last) => (last / s.stride + 1).min(out_w),
        None => 0,
    };
    lo..hi.max(lo)
}

/// Offset in the input of pixel `(oy, ox)`'s first valid tap under `key`
/// (kernel row `ky.0`, column `kx.0`, channel 0). The key's ranges are the
/// pixel's own valid taps, so both coordinates are inside the input.
fn tap_x0(s: &Conv2dShape, oy: usize, ox: usize, key: TapKey) -> usize {
    let iy = oy * s.stride + key.ky.0 - s.pad;
    let ix = ox * s.stride + key.kx.0 - s.pad;
    (iy * s.w + ix) * s.c_in
}

/// The tap product of the pixels of `key`: a tap is one kernel row's valid
/// columns, `(kx.1 - kx.0) * c_in` inputs contiguous in the input and in
/// each output channel's weights; tiles step by the stride along an output
/// row, or by `stride` input rows down a column.
fn tap_product<'a, I, W>(
    s: &Conv2dShape,
    x: &'a [I],
    w: &'a [W],
    key: TapKey,
) -> TapProduct<'a, I, W> {
    let row = s.k * s.c_in;
    let x_stride = if key.vertical {
        s.stride * s.w * s.c_in
    } else {
        s.stride * s.c_in
    };
    TapProduct {
        x,
        x_stride,
        x_tap: s.w * s.c_in,
        depth: (key.kx.1 - key.kx.0) * s.c_in,
        taps: key.ky.1 - key.ky.0,
        w,
        w_stride: s.k * row,
        w0: key.ky.0 * row + key.kx.0 * s.c_in,
        w_tap: row,
        n: s.c_out,
    }
}

/// Output pixel `(oy, ox)` (at `px * c_out` in the part's `out`) by the
/// per-output loop: per channel the bias, each valid kernel row's
/// [`DotPolicy::dot`] over its contiguous valid columns, finish.
#[allow(clippy::too_many_arguments)]
#[inline]
fn conv2d_pixel<P: DotPolicy>(
    pol: &P,
    (s, d): (&Conv2dShape, &Conv2dDims),
    weights: &[P::Weight],
    input: &[P::In],
    residual: Option<&[P::In]>,
    oy: usize,
    ox: usize,
    out: &mut [P::Out],
    px: usize,
) {
    let (k, c_in, c_out) = (s.k, s.c_in, s.c_out);
    let (ky_lo, ky_hi) = tap_range(oy, s.stride, s.pad, k, s.h);
    let (kx_lo, kx_hi) = tap_range(ox, s.stride, s.pad, k, s.w);
    // Input columns kx_lo..kx_hi of one kernel row are contiguous, and so
    // are the matching weights: one dot of `span` values.
    let span = (kx_hi - kx_lo) * c_in;
    let r_at = (oy * d.out_w + ox) * c_out;
    let ys = out.get_mut(px * c_out..).unwrap_or(&mut []);
    for (co, y) in ys.iter_mut().take(c_out).enumerate() {
        let mut acc = pol.bias(co).unwrap_or(pol.zero());
        if span > 0 {
            // span > 0: kx_lo < k and ox*stride + kx_lo >= pad.
            let ix0 = ox * s.stride + kx_lo - s.pad;
            for ky in ky_lo..ky_hi {
                let iy = oy * s.stride + ky - s.pad;
                let xs = window(input, (iy * s.w + ix0) * c_in, span);
                let ws = window(weights, ((co * k + ky) * k + kx_lo) * c_in, span);
                acc = pol.dot(acc, xs, ws);
            }
        }
        let res = residual.and_then(|r| r.get(r_at + co).copied());
        *y = pol.finish(co, acc, res);
    }
}

/// `s[at..at + len]`, empty when out of range (lengths are checked before
/// the loops, so this only keeps indexing panic-free).
#[inline(always)]
fn window<T>(s: &[T], at: usize, len: usize) -> &[T] {
    s.get(at..at + len).unwrap_or(&[])
}

// ---------------------------------------------------------------------------
// int8
// ---------------------------------------------------------------------------

/// One-time parameters of an int8 convolution (float scales, read once),
/// for [`Conv2dI8::prepare`]: the geometry and the [`I8LayerConfig`]
/// every int8 dot-product layer carries.
#[derive(Clone, Copy, Debug)]
pub struct Conv2dI8Config<'a> {
    /// Geometry.
    pub shape: Conv2dShape,
    /// Weights `[c_out][k][k][c_in]` and their quantisation.
    pub layer: I8LayerConfig<'a>,
}

/// Appends the storage [`Conv2dI8::prepare_in`] carves (one [`Requant`]
/// per output channel) to `plan`, exactly.
pub const fn conv2d_i8_prepare_plan(plan: ArenaPlan, c_out: usize) -> ArenaPlan {
    plan.slice::<Requant>(c_out)
}

/// A prepared int8 convolution: integer-only hot path. Its policy is
/// [`I8Dot::with_zero_point`]: the bias (empty for none), the input zero
/// point subtracted per element, and the output stage (per channel
/// `s_in*s_w[c]/s_out`, times 2^12 with a residual; residual; activation).
pub type Conv2dI8<'a> = Conv2d<'a, I8Dot<'a>>;

impl<'a> Conv2dI8<'a> {
    /// Validates everything and derives the multipliers into `requant`
    /// (`c_out` entries; [`Conv2dI8::prepare_in`] carves them from an arena).
    ///
    /// Errors: shape errors of [`Conv2dShape::validate`]; `ShapeMismatch`
    /// for `"conv2d.weights"`, `"conv2d.weight_scales"`, `"conv2d.bias"`,
    /// `"conv2d.requant"`; `OutOfRange` for a weight of -128
    /// (`"conv2d.weights"`); `InvalidParameter`/`OutOfRange`/`NonFinite` for
    /// bad quantisation parameters or multipliers (`Requant::from_real`);
    /// `CapacityExceeded` (`"conv2d.accumulator"`, capacity `i32::MAX`) when
    /// `max|bias| + k*k*c_in*127*X` does not fit an i32 (module docs).
    pub fn prepare(cfg: &Conv2dI8Config<'a>, requant: &'a mut [Requant]) -> Result<Self> {
        let (shape, q) = (cfg.shape, &cfg.layer);
        let (weights, bias, input) = (q.weights, q.bias, q.input);
        let dims = shape.validate()?;
        let epilogue = prepare_i8_layer!("conv2d", q, dims.weights_len, shape.c_out, requant)?;
        // Accumulator bound (u64, exact): max|bias| + k*k*c_in * 127 * X.
        let x_max = (127 - input.zero_point).max(128 + input.zero_point) as u64;
        let taps = (shape.k as u64)
            .saturating_mul(shape.k as u64)
            .saturating_mul(shape.c_in as u64);
        let b_max = bias
            .map(|b| b.iter().map(|v| v.unsigned_abs() as u64).max().unwrap_or(0))
            .unwrap_or(0);
        let bound = taps.saturating_mul(127 * x_max).saturating_add(b_max);
        if bound > i32::MAX as u64 {
            return Err(Error::CapacityExceeded {
                what: "conv2d.accumulator",
                capacity: i32::MAX as usize,
                requested: usize::try_from(bound).unwrap_or(usize::MAX),
            });
        }
        Ok(DotOp {
            geom: (shape, dims),
            weights,
            layer: I8Dot::with_zero_point(bias.unwrap_or(&[]), epilogue, input.zero_point),
        })
    }

    /// [`Conv2dI8::prepare`] with the storage carved from `arena` (layout:
    /// [`conv2d_i8_prepare_plan`]).
    pub fn prepare_in(cfg: &Conv2dI8Config<'a>, arena: &mut Arena<'a>) -> Result<Self> {
        let requant = arena.alloc::<Requant>(cfg.shape.c_out)?;
        Self::prepare(cfg, requant)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn out_dim_formula() {
        assert_eq!(conv_out_dim(224, 7, 2, 3), Some(112));
        assert_eq!(conv_out_dim(112, 3, 2, 1), Some(56));
        assert_eq!(conv_out_dim(5, 3, 1, 1), Some(5));
        assert_eq!(conv_out_dim(0, 3, 1, 1), Some(0));
        assert_eq!(conv_out_dim(1, 7, 1, 0), None);
        assert_eq!(conv_out_dim(3, 3, 0, 1), None);
        assert_eq!(conv_out_dim(usize::MAX, 3, 1, 1), None);
    }

    #[test]
    fn tap_range_clips_borders() {
        // k=3, pad=1, len=4, stride 1.
        assert_eq!(tap_range(0, 1, 1, 3, 4), (1, 3));
        assert_eq!(tap_range(1, 1, 1, 3, 4), (0, 3));
        assert_eq!(tap_range(3, 1, 1, 3, 4), (0, 2));
        // k=1, pad=3: outputs entirely in the padding have no taps.
        assert_eq!(tap_range(0, 1, 3, 1, 2), (1, 1));
        assert_eq!(tap_range(3, 1, 3, 1, 2), (0, 1));
    }
}
