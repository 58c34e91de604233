//! Element-wise add of two tensors of the same shape, `out = act(a + b)`
//! with `act` Identity or ReLU, f32 and int8 (K + E in attention, residuals).
//!
//! The tensors are flat slices of equal length (any row-major shape); the
//! elements are split into contiguous parts through the [`Executor`].
//! Element `i` of the output depends only on element `i` of the inputs, so
//! every part count gives identical results. In-place variants
//! (`a += b`) avoid a second buffer for residual streams.
//!
//! # int8 ([`AddI8`], TFLite's ADD)
//! With `m = 2 * max(s_a, s_b)` and [`ADD_LEFT_SHIFT`] `= 20`:
//! 1. `A = (a - zp_a) << 20`: `a - zp_a` as Q8.20 (an integer at
//!    `s_a / 2^20`), |A| <= 255 * 2^20 < 2^28.
//! 2. `A' = rq_a(A)`, `rq_a = s_a / m <= 1/2`, so |A'| <= 2^27; likewise `B'`.
//!    Both now share the common fixed-point domain: integers at `m / 2^20`.
//! 3. `S = A' + B'`: |S| <= 2^28, no overflow in i32.
//! 4. `out = clamp(rq_out(S) + zp_out)`, `rq_out = m / (2^20 * s_out)`, then
//!    the activation clamp (`[-128, 127]`, ReLU `[zp_out, 127]`).
//!
//! **Error** vs the exact `(s_a (a - zp_a) + s_b (b - zp_b)) / s_out + zp_out`
//! (both saturated), in output LSB: `1/2` (final rounding) `+ rq_out`
//! (two roundings of 1/2 in the `m / 2^20` domain, carried to the output)
//! `+ 2^-30 * (|a term| + |b term| + 1)` (Q0.31 multiplier representation,
//! `2^-31` relative per multiplier, two in series). With input and output
//! scales of similar size `rq_out ~ 2^-19`, so the bound is `0.5 + ~2e-6`.
//!
//! # f32
//! `out = act(a + b)` (one correctly rounded f32 add). NaN propagates
//! (ReLU of NaN is NaN).

use crate::error::{check_len, Error, Result};
use crate::exec::{for_each_row_part, Executor};
use crate::kernels::linear::check_quant_params;
use crate::quant::{sat_i8, Activation, QuantParams, Requant};

/// Left shift that moves `a - zp` into the common domain (TFLite int8 ADD).
pub const ADD_LEFT_SHIFT: u32 = 20;

/// Precomputed int8 add: both input rescalings, the output multiplier and
/// the activation clamp. Built once by [`AddI8::prepare`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct AddI8 {
    a: Requant,
    a_zp: i32,
    b: Requant,
    b_zp: i32,
    out: Requant,
    out_zp: i32,
    min: i8,
    max: i8,
}

/// Only Identity and ReLU are fused into add (as an output clamp).
fn check_act(act: Activation) -> Result<()> {
    match act {
        Activation::Identity | Activation::Relu => Ok(()),
        _ => Err(Error::InvalidParameter {
            what: "add.act",
            reason: "only Identity and Relu are fused into add",
        }),
    }
}

impl AddI8 {
    /// Derives the multipliers from the float scales of `a`, `b` and the
    /// output. `act` must be `Identity` or `Relu` (a clamp at `zp_out`).
    pub fn prepare(
        a: QuantParams,
        b: QuantParams,
        out: QuantParams,
        act: Activation,
    ) -> Result<Self> {
        check_quant_params("add.a", a)?;
        check_quant_params("add.b", b)?;
        check_quant_params("add.out", out)?;
        check_act(act)?;
        let m = 2.0 * (a.scale.max(b.scale) as f64);
        let shifted = (1u64 << ADD_LEFT_SHIFT) as f64;
        let min = if act == Activation::Relu {
            out.zero_point as i8
        } else {
            i8::MIN
        };
        Ok(AddI8 {
            a: Requant::from_real(a.scale as f64 / m)?,
            a_zp: a.zero_point,
            b: Requant::from_real(b.scale as f64 / m)?,
            b_zp: b.zero_point,
            out: Requant::from_real(m / (shifted * out.scale as f64))?,
            out_zp: out.zero_point,
            min,
            max: i8::MAX,
        })
    }

    /// One element (the scalar reference).
    #[inline(always)]
    pub fn eval(&self, a: i8, b: i8) -> i8 {
        // (q - zp) in [-255, 255]; << 20 keeps |.| < 2^28.
        let sa = self.a.apply((a as i32 - self.a_zp) << ADD_LEFT_SHIFT);
        let sb = self.b.apply((b as i32 - self.b_zp) << ADD_LEFT_SHIFT);
        // sa, sb: integers at m / 2^20, |.| <= 2^27; the sum fits i32.
        let s = sa + sb;
        let q = sat_i8(self.out.apply(s).saturating_add(self.out_zp));
        q.clamp(self.min, self.max)
    }
}

/// `out[i] = act(a[i] + b[i])` in int8 (all three the same length).
pub fn add_i8<E: Executor>(exec: &E, p: &AddI8, a: &[i8], b: &[i8], out: &mut [i8]) -> Result<()> {
    check_len("add.b", a.len(), b.len())?;
    check_len("add.out", a.len(), out.len())?;
    let mut no_scratch: [u8; 0] = [];
    for_each_row_part(exec, a.len(), 1, out, &mut no_scratch, 0, |part| {
        let r = part.rows.clone();
        let (xa, xb) = (a.get(r.clone()).unwrap_or(&[]), b.get(r).unwrap_or(&[]));
        for ((y, &u), &v) in part.out.iter_mut().zip(xa).zip(xb) {
            *y = p.eval(u, v);
        }
    });
    Ok(())
}

/// `a[i] = act(a[i] + b[i])` in int8, in place (`a` takes the output
/// parameters `p` was prepared with).
pub fn add_i8_inplace<E: Executor>(exec: &E, p: &AddI8, a: &mut [i8], b: &[i8]) -> Result<()> {
    check_len("add.b", a.len(), b.len())?;
    let mut no_scratch: [u8; 0] = [];
    let n = a.len();
    for_each_row_part(exec, n, 1, a, &mut no_scratch, 0, |part| {
        let xb = b.get(part.rows.clone()).unwrap_or(&[]);
        for (y, &v) in part.out.iter_mut().zip(xb) {
            *y = p.eval(*y, v);
        }
    });
    Ok(())
}

/// `out[i] = act(a[i] + b[i])` in f32; `act` Identity or Relu.
pub fn add_f32<E: Executor>(
    exec: &E,
    a: &[f32],
    b: &[f32],
    out: &mut [f32],
    act: Activation,
) -> Result<()> {
    check_act(act)?;
    check_len("add.b", a.len(), b.len())?;
    check_len("add.out", a.len(), out.len())?;
    let mut no_scratch: [u8; 0] = [];
    for_each_row_part(exec, a.len(), 1, out, &mut no_scratch, 0, |part| {
        let r = part.rows.clone();
        let (xa, xb) = (a.get(r.clone()).unwrap_or(&[]), b.get(r).unwrap_or(&[]));
        for ((y, &u), &v) in part.out.iter_mut().zip(xa).zip(xb) {
            *y = act.eval(u + v);
        }
    });
    Ok(())
}

/// `a[i] = act(a[i] + b[i])` in f32, in place; `act` Identity or Relu.
pub fn add_f32_inplace<E: Executor>(
    exec: &E,
    a: &mut [f32],
    b: &[f32],
    act: Activation,
) -> Result<()> {
    check_act(act)?;
    check_len("add.b", a.len(), b.len())?;
    let mut no_scratch: [u8; 0] = [];
    let n = a.len();
    for_each_row_part(exec, n, 1, a, &mut no_scratch, 0, |part| {
        let xb = b.get(part.rows.clone()).unwrap_or(&[]);
        for (y, &v) in part.out.iter_mut().zip(xb) {
            *y = act.eval(*y + v);
        }
    });
    Ok(())
}
