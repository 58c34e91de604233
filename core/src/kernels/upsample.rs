//! FPN top-down step: nearest-neighbour upsample by 2 of a coarse map, added
//! to the lateral map: `out[y][x][c] = lateral[y][x][c] + coarse[y/2][x/2][c]`.
//!
//! # Shapes
//! The fine (lateral, output) map is `h x w x c`; the coarse map must be
//! `ceil(h/2) x ceil(w/2) x c`, which is what a stride-2 layer with
//! `k = 3, pad = 1` (or `k = 1, pad = 0`) produces from `h x w`. The output
//! size is the fine map's, the source row is `y / 2` (floor) and the source
//! column `x / 2`; for odd `h` the last coarse row feeds only one fine row.
//! This equals PyTorch's `interpolate(coarse, size=(h, w), mode="nearest")`
//! for this coarse size (`floor(y * ceil(h/2) / h) == y / 2`).
//!
//! # int8 (TFLite ADD style, fourd's common add domain)
//! Both inputs are rescaled into output LSBs with
//! [`ADD_FRAC_BITS`](crate::kernels::epilogue::ADD_FRAC_BITS) = 12
//! fractional bits (Q19.12) by one [`AddTerm`] each:
//! `t = Requant(s_i/s_out * 2^12)(q_i - zp_i)`, `|t| <= 2^30 + 1`
//! (`s_i/s_out <= ~1028`, checked at prepare). The sum is rounded once to an
//! integer (half up, as the requant rule), the output zero point added, then
//! saturated ([`add2_i8`]; the same arithmetic as `add` and the fused
//! residuals, see `kernels/epilogue.rs`).
//!
//! Error bound, in output LSB, before saturation (saturation only reduces
//! it): `1/2` (final rounding) `+ 2 * 2^-13` (rounding of each term to Q.12)
//! `+ 2^-31 * (|y_lateral| + |y_coarse|) / s_out` (Q0.31 rounding of the two
//! multipliers, relative 2^-31 each), where `y_i = s_i (q_i - zp_i)`.
//!
//! # f32
//! One IEEE addition per element (0.5 ulp); NaN in either input gives NaN in
//! that output (a NaN coarse value reaches its up to four fine pixels).
//!
//! # Parallelism
//! Output rows `y` are split into parts; each output element depends only on
//! its two inputs, so any part count gives identical results. No scratch.

use crate::error::{check_len, Result};
use crate::exec::{for_each_row_part, Executor, RowPart};
use crate::fixedpoint::QuantParams;
use crate::kernels::conv2d::len3;
use crate::kernels::epilogue::{add2_i8, AddTerm};

/// The fine map's size (`h x w x c`); the coarse map is
/// `ceil(h/2) x ceil(w/2) x c`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Upsample2xShape {
    /// Fine (lateral, output) height.
    pub h: usize,
    /// Fine width.
    pub w: usize,
    /// Channels.
    pub c: usize,
}

impl Upsample2xShape {
    /// `(h * w * c, ceil(h/2) * ceil(w/2) * c)`, or `CapacityExceeded` on
    /// overflow.
    pub fn lens(&self) -> Result<(usize, usize)> {
        let fine = len3("upsample2x_add.lateral", self.h, self.w, self.c)?;
        let ch = self.h / 2 + self.h % 2;
        let cw = self.w / 2 + self.w % 2;
        let coarse = len3("upsample2x_add.coarse", ch, cw, self.c)?;
        Ok((fine, coarse))
    }

    fn check<A, B, C>(&self, coarse: &[A], lateral: &[B], out: &[C]) -> Result<()> {
        let (fine, coarse_len) = self.lens()?;
        check_len("upsample2x_add.coarse", coarse_len, coarse.len())?;
        check_len("upsample2x_add.lateral", fine, lateral.len())?;
        check_len("upsample2x_add.output", fine, out.len())
    }
}

/// The one loop nest of both precisions: checks the lengths, then
/// `out[y][x][c] = f(lateral[y][x][c], coarse[y/2][x/2][c])` with the
/// output rows split through `exec`.
fn upsample_run<E, T, A, B, F>(
    exec: &E,
    shape: &Upsample2xShape,
    coarse: &[A],
    lateral: &[B],
    out: &mut [T],
    f: F,
) -> Result<()>
where
    E: Executor,
    T: Send,
    A: Copy + Sync,
    B: Copy + Sync,
    F: Fn(B, A) -> T + Sync,
{
    shape.check(coarse, lateral, out)?;
    let c = shape.c;
    let row = shape.w * c;
    let cw = shape.w / 2 + shape.w % 2;
    let crow = cw * c;
    let mut no_scratch: [u8; 0] = [];
    for_each_row_part(
        exec,
        shape.h,
        row,
        out,
        &mut no_scratch,
        0,
        |p: &mut RowPart<'_, T>| {
            for (j, y) in p.rows.clone().enumerate() {
                let o = &mut p.out[j * row..][..row];
                let l = &lateral[y * row..][..row];
                let cr = &coarse[(y / 2) * crow..][..crow];
                for x in 0..shape.w {
                    let src = &cr[(x / 2) * c..][..c];
                    let (oo, ll) = (&mut o[x * c..][..c], &l[x * c..][..c]);
                    for ((o, &l), &s) in oo.iter_mut().zip(ll).zip(src) {
                        *o = f(l, s);
                    }
                }
            }
        },
    );
    Ok(())
}

/// What one precision does with a lateral element and its coarse source.
pub trait UpsampleAddPolicy: Sync {
    /// The element type of the maps.
    type T: Copy + Send + Sync;
    /// `lateral + coarse` in this precision.
    fn add(&self, lateral: Self::T, coarse: Self::T) -> Self::T;
}

/// f32: `lateral + coarse` (NaN propagates).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Upsample2xAddF32;

impl UpsampleAddPolicy for Upsample2xAddF32 {
    type T = f32;
    #[inline(always)]
    fn add(&self, l: f32, s: f32) -> f32 {
        l + s
    }
}

/// `out = lateral + upsample2x(coarse)` in any precision (see module
/// docs): [`Upsample2xAddF32`] or a prepared [`Upsample2xAddI8`].
/// Errors: `ShapeMismatch` for `"upsample2x_add.coarse"`, `".lateral"`,
/// `".output"`; `CapacityExceeded` on size overflow.
pub fn upsample2x_add<E: Executor, P: UpsampleAddPolicy>(
    exec: &E,
    p: &P,
    shape: &Upsample2xShape,
    coarse: &[P::T],
    lateral: &[P::T],
    out: &mut [P::T],
) -> Result<()> {
    upsample_run(exec, shape, coarse, lateral, out, |l, s| p.add(l, s))
}

/// A prepared int8 upsample-add (integer-only hot path).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Upsample2xAddI8 {
    coarse: AddTerm,
    lateral: AddTerm,
    out_zp: i32,
}

impl Upsample2xAddI8 {
    /// Derives the two multipliers (see [`AddTerm::new`] for the errors).
    pub fn prepare(coarse: QuantParams, lateral: QuantParams, output: QuantParams) -> Result<Self> {
        let output = QuantParams::new(output.scale, output.zero_point)?;
        Ok(Upsample2xAddI8 {
            coarse: AddTerm::new(coarse, output.scale)?,
            lateral: AddTerm::new(lateral, output.scale)?,
            out_zp: output.zero_point,
        })
    }
}

/// Both terms Q19.12 output LSBs, `|t| <= 2^30 + 1`, summed and rounded
/// once ([`add2_i8`]).
impl UpsampleAddPolicy for Upsample2xAddI8 {
    type T = i8;
    #[inline(always)]
    fn add(&self, l: i8, s: i8) -> i8 {
        add2_i8(self.lateral.apply(l), self.coarse.apply(s), self.out_zp)
    }
}
