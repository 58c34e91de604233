//! Element-wise add of two tensors of the same shape, `out = act(a + b)`
//! with `act` Identity or ReLU, f32 and int8 (K + E in attention, residuals).
//!
//! The tensors are flat slices of equal length (any row-major shape); the
//! elements are split into contiguous parts through the [`Executor`].
//! Element `i` of the output depends only on element `i` of the inputs, so
//! every part count gives identical results. In-place variants
//! (`a += b`) avoid a second buffer for residual streams.
//!
//! # int8 ([`AddI8`], TFLite's ADD in fourd's common add domain)
//! Both inputs are rescaled into output LSBs with
//! [`ADD_FRAC_BITS`](crate::kernels::epilogue::ADD_FRAC_BITS) = 12
//! fractional bits by one [`AddTerm`] each (`t = Requant(s_i/s_out *
//! 2^12)(q_i - zp_i)`, `|t| <= 2^30 + 1`, so `s_i/s_out <= ~1028`, checked at
//! prepare), the sum is rounded once, the output zero point added and the
//! result saturated ([`add2_i8`]); then the activation clamp (`[-128, 127]`,
//! ReLU `[zp_out, 127]`, exact). The same arithmetic as the fused residual
//! of linear / conv2d / sparse conv and the FPN upsample-add (see
//! `kernels/epilogue.rs` for the choice of 12 bits and the saturation
//! argument).
//!
//! **Error** vs the exact `(s_a (a - zp_a) + s_b (b - zp_b)) / s_out + zp_out`
//! (both saturated), in output LSB: `1/2` (final rounding) `+ 2 * 2^-13`
//! (each term rounded to Q.12) `+ 2^-31 * (|a term| + |b term|)` (Q0.31
//! multiplier representation, `2^-31` relative per multiplier). Inputs with
//! the output's scale are added exactly.
//!
//! # f32
//! `out = act(a + b)` (one correctly rounded f32 add). NaN propagates
//! (ReLU of NaN is NaN).

use crate::error::{check_len, Error, Result};
use crate::exec::{for_each_row_part, Executor};
use crate::fixedpoint::{sat_i8, Activation, QuantParams};
use crate::kernels::epilogue::check_quant_params;
use crate::kernels::epilogue::{add2_i8, ActI8, AddTerm};

/// Precomputed int8 add: both input rescalings into Q19.12 output LSBs and
/// the activation clamp. Built once by [`AddI8::prepare`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct AddI8 {
    a: AddTerm,
    b: AddTerm,
    out_zp: i32,
    act: ActI8<'static>,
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
    /// Errors: the parameter errors of `check_quant_params` (`"add.a"`,
    /// `"add.b"`, `"add.out"`), `"add.act"`, and [`AddTerm::new`]'s
    /// `"add.scale_ratio"` when an input scale exceeds ~1028 output scales.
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
        let act = if act == Activation::Relu {
            ActI8::relu(sat_i8(out.zero_point))
        } else {
            ActI8::identity()
        };
        Ok(AddI8 {
            a: AddTerm::new(a, out.scale)?,
            b: AddTerm::new(b, out.scale)?,
            out_zp: out.zero_point,
            act,
        })
    }

    /// One element (the scalar reference).
    #[inline(always)]
    pub fn eval(&self, a: i8, b: i8) -> i8 {
        // Both terms Q19.12 output LSBs, |t| <= 2^30 + 1; one rounding.
        let q = add2_i8(self.a.apply(a), self.b.apply(b), self.out_zp);
        self.act.apply(q)
    }
}

/// The one loop of every precision: `out[i] = f(a[i], b[i])` (all three
/// the same length), elements split into parts through `exec`.
fn add_run<E, T, F>(exec: &E, a: &[T], b: &[T], out: &mut [T], f: F) -> Result<()>
where
    E: Executor,
    T: Copy + Send + Sync,
    F: Fn(T, T) -> T + Sync,
{
    check_len("add.b", a.len(), b.len())?;
    check_len("add.out", a.len(), out.len())?;
    let mut no_scratch: [u8; 0] = [];
    for_each_row_part(exec, a.len(), 1, out, &mut no_scratch, 0, |part| {
        let r = part.rows.clone();
        let (xa, xb) = (a.get(r.clone()).unwrap_or(&[]), b.get(r).unwrap_or(&[]));
        for ((y, &u), &v) in part.out.iter_mut().zip(xa).zip(xb) {
            *y = f(u, v);
        }
    });
    Ok(())
}

/// [`add_run`] in place: `a[i] = f(a[i], b[i])`.
fn add_run_inplace<E, T, F>(exec: &E, a: &mut [T], b: &[T], f: F) -> Result<()>
where
    E: Executor,
    T: Copy + Send + Sync,
    F: Fn(T, T) -> T + Sync,
{
    check_len("add.b", a.len(), b.len())?;
    let mut no_scratch: [u8; 0] = [];
    let n = a.len();
    for_each_row_part(exec, n, 1, a, &mut no_scratch, 0, |part| {
        let xb = b.get(part.rows.clone()).unwrap_or(&[]);
        for (y, &v) in part.out.iter_mut().zip(xb) {
            *y = f(*y, v);
        }
    });
    Ok(())
}

/// Each input's rescaled term for all 256 values (index `q as u8`): the
/// same [`AddTerm::apply`] values as [`AddI8::eval`], looked up instead of
/// multiplied per element (2 KiB on the stack, built per call: 512 terms
/// against the tensor's elements).
struct AddTables {
    a: [i32; 256],
    b: [i32; 256],
    out_zp: i32,
    /// The activation clamp (every [`AddI8`] has one: Identity or ReLU).
    min: i8,
    max: i8,
}

impl AddTables {
    /// `None` for an activation that is not a clamp (not built by
    /// [`AddI8::prepare`]); then callers use [`AddI8::eval`].
    fn new(p: &AddI8) -> Option<Self> {
        let ActI8::Clamp { min, max } = p.act else {
            return None;
        };
        let mut t = AddTables {
            a: [0; 256],
            b: [0; 256],
            out_zp: p.out_zp,
            min,
            max,
        };
        for q in i8::MIN..=i8::MAX {
            t.a[q as u8 as usize] = p.a.apply(q);
            t.b[q as u8 as usize] = p.b.apply(q);
        }
        Some(t)
    }

    /// [`AddI8::eval`] of `(u, v)` by the tables.
    #[inline(always)]
    fn eval(&self, u: i8, v: i8) -> i8 {
        let q = add2_i8(
            self.a[u as u8 as usize],
            self.b[v as u8 as usize],
            self.out_zp,
        );
        q.max(self.min).min(self.max)
    }
}

/// `out[i] = act(a[i] + b[i])` in int8 (all three the same length).
pub fn add_i8<E: Executor>(exec: &E, p: &AddI8, a: &[i8], b: &[i8], out: &mut [i8]) -> Result<()> {
    match AddTables::new(p) {
        Some(t) => add_run(exec, a, b, out, |u, v| t.eval(u, v)),
        None => add_run(exec, a, b, out, |u, v| p.eval(u, v)),
    }
}

/// `a[i] = act(a[i] + b[i])` in int8, in place (`a` takes the output
/// parameters `p` was prepared with).
pub fn add_i8_inplace<E: Executor>(exec: &E, p: &AddI8, a: &mut [i8], b: &[i8]) -> Result<()> {
    match AddTables::new(p) {
        Some(t) => add_run_inplace(exec, a, b, |u, v| t.eval(u, v)),
        None => add_run_inplace(exec, a, b, |u, v| p.eval(u, v)),
    }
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
    // One loop per activation, so the element loop has no branch on it.
    match act {
        Activation::Relu => add_run(exec, a, b, out, |u, v| Activation::Relu.eval(u + v)),
        _ => add_run(exec, a, b, out, |u, v| Activation::Identity.eval(u + v)),
    }
}

/// `a[i] = act(a[i] + b[i])` in f32, in place; `act` Identity or Relu.
pub fn add_f32_inplace<E: Executor>(
    exec: &E,
    a: &mut [f32],
    b: &[f32],
    act: Activation,
) -> Result<()> {
    check_act(act)?;
    match act {
        Activation::Relu => add_run_inplace(exec, a, b, |u, v| Activation::Relu.eval(u + v)),
        _ => add_run_inplace(exec, a, b, |u, v| Activation::Identity.eval(u + v)),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn qp(scale: f32, zero_point: i32) -> QuantParams {
        QuantParams { scale, zero_point }
    }

    /// The tables give [`AddI8::eval`] for every input pair, both
    /// activations, zero points at both ends and scale ratios around 1.
    #[test]
    fn tables_equal_eval_on_every_pair() {
        let cases = [
            (qp(0.1, 0), qp(0.1, 0), qp(0.1, 0)),
            (qp(0.05, -128), qp(0.3, 127), qp(0.07, 3)),
            (qp(0.9, 127), qp(0.011, -128), qp(0.02, -128)),
            (qp(1e-3, 5), qp(2e-3, -7), qp(0.5, 127)),
        ];
        for (a, b, o) in cases {
            for act in [Activation::Identity, Activation::Relu] {
                let p = AddI8::prepare(a, b, o, act).unwrap();
                let t = AddTables::new(&p).unwrap();
                for u in i8::MIN..=i8::MAX {
                    for v in i8::MIN..=i8::MAX {
                        assert_eq!(t.eval(u, v), p.eval(u, v), "{u} {v} {act:?}");
                    }
                }
            }
        }
    }
}
