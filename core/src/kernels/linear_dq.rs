//! A fully connected layer kept in f32 inside an int8 model:
//! `y = quantize(act(deq(x) W^T + b [+ deq(residual)]))` (see
//! [`crate::kernels::dq`]).
//!
//! The loop nest is [`linear_f32`](crate::kernels::linear::linear_f32)'s
//! with the [`DqDot`] policy, so the f32 math is [`LinearF32`]'s in its
//! order: the dot product over `c = 0, 1, ...` from 0, then bias, then
//! residual, then the activation, then one quantisation.

use crate::error::Result;
use crate::exec::Executor;
use crate::kernels::dot::DqDot;
use crate::kernels::dq::DqIo;
use crate::kernels::linear::{linear_run, LinearF32};

/// A prepared float linear layer of an int8 model: the float layer (its
/// weights borrowed from the model) and its int8 interface.
#[derive(Clone, Copy, Debug)]
pub struct LinearDq<'a> {
    /// The f32 layer (weights, bias, activation).
    pub layer: LinearF32<'a>,
    /// Input / residual / output parameters.
    pub io: DqIo,
}

/// `out = quantize(act(deq(x) W^T + b [+ deq(residual)]))` for `rows` rows
/// of int8 `x` (`rows x c_in`); `residual` and `out` are `rows x c_out`.
/// Errors: `InvalidParameter` when a residual is given without residual
/// parameters or missing with them, `ShapeMismatch` for any wrong length.
pub fn linear_dq<E: Executor>(
    exec: &E,
    l: &LinearDq<'_>,
    rows: usize,
    x: &[i8],
    residual: Option<&[i8]>,
    out: &mut [i8],
) -> Result<()> {
    l.io.check_residual("linear_dq.residual", residual)?;
    let pol = DqDot::new(l.layer.policy(), l.io);
    let (c_in, c_out, w) = (l.layer.c_in(), l.layer.c_out(), l.layer.weights());
    linear_run(exec, &pol, c_in, c_out, w, rows, x, residual, out)
}
