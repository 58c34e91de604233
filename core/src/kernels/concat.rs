//! Channel concatenation of two row-major tensors with the same rows,
//! `out[r] = [a[r], b[r]]` (`rows x (c_a + c_b)`), f32 and int8 (the skip
//! concat of the LiDAR U-Net's up stages).
//!
//! int8 needs one output scale, so [`ConcatI8`] requantises each input into
//! the output parameters: `q_out = requantize_i8(q - zp_x, r_x, zp_out)`
//! with `r_x = s_x / s_out` as a Q0.31 multiplier (one rounding, half
//! towards +infinity, [`crate::fixedpoint::Requant`]). `q - zp_x` is in
//! [-255, 255] (Q8.0), the i64 product of the requantisation is below 2^40.
//! An input whose parameters equal the output's is copied exactly
//! (`r = 1` is represented exactly and `floor(x + 1/2) = x` for integers).
//!
//! **Error** vs the exact `s_x (q - zp_x) / s_out + zp_out` (both
//! saturated), in output LSB: `1/2` (the rounding) `+ 255 r_x 2^-31` (the
//! Q0.31 mantissa of `r_x` is rounded to nearest, `<= 2^-31` relative).
//!
//! f32: exact copies (NaN and infinities are copied as they are).
//!
//! Output rows are split into parts through the [`Executor`]; each row is
//! a copy of its own input rows, so every part count gives identical
//! results. No scratch.

use crate::error::{check_len, checked_mul, Result};
use crate::exec::{for_each_row_part, Executor};
use crate::fixedpoint::{requantize_i8, QuantParams, Requant};
use crate::kernels::epilogue::check_quant_params;

/// Checks `a` (`rows x ca`), `b` (`rows x cb`) and `out` (`rows x (ca +
/// cb)`); returns the output row length.
fn check_shapes(
    rows: usize,
    a: usize,
    ca: usize,
    b: usize,
    cb: usize,
    out: usize,
) -> Result<usize> {
    check_len("concat.a", checked_mul("concat.a", rows, ca)?, a)?;
    check_len("concat.b", checked_mul("concat.b", rows, cb)?, b)?;
    let c = ca
        .checked_add(cb)
        .ok_or(crate::error::Error::CapacityExceeded {
            what: "concat.channels",
            capacity: usize::MAX,
            requested: usize::MAX,
        })?;
    check_len("concat.out", checked_mul("concat.out", rows, c)?, out)?;
    Ok(c)
}

/// The one loop of every precision: `out[r] = [fa(a[r]), fb(b[r])]`
/// elementwise (`a` is `rows x ca`, `b` `rows x cb`), shapes checked, output rows split through `exec`.
fn concat_run<E, T, FA, FB>(
    exec: &E,
    rows: usize,
    (a, ca, fa): (&[T], usize, FA),
    (b, cb, fb): (&[T], usize, FB),
    out: &mut [T],
) -> Result<()>
where
    E: Executor,
    T: Copy + Send + Sync,
    FA: Fn(T) -> T + Sync,
    FB: Fn(T) -> T + Sync,
{
    let c = check_shapes(rows, a.len(), ca, b.len(), cb, out.len())?;
    if rows == 0 || c == 0 {
        return Ok(());
    }
    for_each_row_part(exec, rows, c, out, &mut [] as &mut [u8], 0, |part| {
        for (j, r) in part.rows.clone().enumerate() {
            // r < rows; lengths checked above (`get` only keeps it panic-free).
            let o = part.out.get_mut(j * c..(j + 1) * c).unwrap_or(&mut []);
            let (oa, ob) = o.split_at_mut(ca.min(o.len()));
            let xa = a.get(r * ca..(r + 1) * ca).unwrap_or(&[]);
            let xb = b.get(r * cb..(r + 1) * cb).unwrap_or(&[]);
            for (y, &x) in oa.iter_mut().zip(xa) {
                *y = fa(x);
            }
            for (y, &x) in ob.iter_mut().zip(xb) {
                *y = fb(x);
            }
        }
    });
    Ok(())
}

/// What one precision does to each element of the two inputs on its way
/// into the output.
pub trait ConcatPolicy: Sync {
    /// The element type of the inputs and the output.
    type T: Copy + Send + Sync;
    /// Element `x` of `a` in the output.
    fn map_a(&self, x: Self::T) -> Self::T;
    /// Element `x` of `b` in the output.
    fn map_b(&self, x: Self::T) -> Self::T;
}

/// f32 concat: exact copies (NaN bits included).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ConcatF32;

impl ConcatPolicy for ConcatF32 {
    type T = f32;
    #[inline(always)]
    fn map_a(&self, x: f32) -> f32 {
        x
    }
    #[inline(always)]
    fn map_b(&self, x: f32) -> f32 {
        x
    }
}

/// Prepared int8 concat: the requantisation of each input into the output
/// parameters (see the module doc for the arithmetic and its bound).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ConcatI8 {
    /// Q0.31 `s_a / s_out`.
    rq_a: Requant,
    /// Q0.31 `s_b / s_out`.
    rq_b: Requant,
    zp_a: i32,
    zp_b: i32,
    zp_out: i32,
    /// `map_a` of every input value (index `q as u8`), filled at prepare:
    /// one load per element instead of an i64 requantisation.
    lut_a: [i8; 256],
    /// `map_b`'s table likewise.
    lut_b: [i8; 256],
}

impl ConcatI8 {
    /// One-time parameter math from the inputs' and the output's float
    /// parameters (each checked: scale finite and > 0, zero point in
    /// [-128, 127]; `s_x / s_out` below 2^30).
    pub fn prepare(a: QuantParams, b: QuantParams, out: QuantParams) -> Result<Self> {
        check_quant_params("concat.a", a)?;
        check_quant_params("concat.b", b)?;
        check_quant_params("concat.out", out)?;
        let mut p = ConcatI8 {
            rq_a: Requant::from_real(a.scale as f64 / out.scale as f64)?,
            rq_b: Requant::from_real(b.scale as f64 / out.scale as f64)?,
            zp_a: a.zero_point,
            zp_b: b.zero_point,
            zp_out: out.zero_point,
            lut_a: [0; 256],
            lut_b: [0; 256],
        };
        for q in i8::MIN..=i8::MAX {
            p.lut_a[q as u8 as usize] = p.requant_a(q);
            p.lut_b[q as u8 as usize] = p.requant_b(q);
        }
        Ok(p)
    }

    /// Element `q` of `a` in the output parameters (the tables' source).
    fn requant_a(&self, q: i8) -> i8 {
        // q - zp_a in [-255, 255] (Q8.0).
        requantize_i8(q as i32 - self.zp_a, self.rq_a, self.zp_out)
    }

    /// Element `q` of `b` in the output parameters.
    fn requant_b(&self, q: i8) -> i8 {
        requantize_i8(q as i32 - self.zp_b, self.rq_b, self.zp_out)
    }
}

/// Each input requantised into the output parameters (integer only).
impl ConcatPolicy for ConcatI8 {
    type T = i8;
    #[inline(always)]
    fn map_a(&self, q: i8) -> i8 {
        self.lut_a[q as u8 as usize]
    }
    #[inline(always)]
    fn map_b(&self, q: i8) -> i8 {
        self.lut_b[q as u8 as usize]
    }
}

/// Concat of any precision: `out[r] = [map_a(a[r]), map_b(b[r])]`
/// elementwise ([`ConcatF32`]: exact copies; [`ConcatI8`]: each input
/// requantised into the output parameters). `a` is `rows x ca`, `b` `rows
/// x cb`, `out` `rows x (ca + cb)` (`ShapeMismatch` naming `concat.a`,
/// `concat.b` or `concat.out` otherwise). Empty shapes return Ok.
#[allow(clippy::too_many_arguments)]
pub fn concat<E: Executor, P: ConcatPolicy>(
    exec: &E,
    p: &P,
    rows: usize,
    a: &[P::T],
    ca: usize,
    b: &[P::T],
    cb: usize,
    out: &mut [P::T],
) -> Result<()> {
    let (fa, fb) = (|x| p.map_a(x), |x| p.map_b(x));
    concat_run(exec, rows, (a, ca, fa), (b, cb, fb), out)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The tables hold the requantisation of every input value (zero
    /// points at both ends, equal and unequal scales).
    #[test]
    fn tables_equal_requantisation() {
        let qp = |scale, zero_point| QuantParams { scale, zero_point };
        let cases = [
            (qp(0.1, 0), qp(0.1, 0), qp(0.1, 0)),
            (qp(0.05, -128), qp(0.3, 127), qp(0.07, 3)),
            (qp(0.9, 127), qp(0.011, -128), qp(0.02, -128)),
        ];
        for (a, b, o) in cases {
            let p = ConcatI8::prepare(a, b, o).unwrap();
            for q in i8::MIN..=i8::MAX {
                let wa = requantize_i8(q as i32 - a.zero_point, p.rq_a, o.zero_point);
                let wb = requantize_i8(q as i32 - b.zero_point, p.rq_b, o.zero_point);
                assert_eq!((p.map_a(q), p.map_b(q)), (wa, wb), "{q}");
            }
        }
    }
}
