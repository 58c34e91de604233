//! A fully connected layer kept in f32 inside an int8 model:
//! `y = quantize(act(deq(x) W^T + b [+ deq(residual)]))` (see
//! [`crate::kernels::dq`]).
//!
//! It is [`Linear`] over [`DqLayer`], so [`linear`](crate::kernels::linear::linear)
//! runs its loop nest with the [`DqDot`](crate::kernels::dot::DqDot) policy
//! and the f32 math is [`LinearF32`]'s in its order: the dot product over
//! `c = 0, 1, ...` from 0, then bias, then residual, then the activation,
//! then one quantisation.

use crate::kernels::dot::DqLayer;
use crate::kernels::linear::Linear;
#[cfg(doc)]
use crate::kernels::linear::LinearF32;

/// A prepared float linear layer of an int8 model: the float layer (its
/// weights borrowed from the model) and its int8 interface, made by
/// [`LinearF32::keep_float`](crate::kernels::dot::DotOp::keep_float).
pub type LinearDq<'a> = Linear<'a, DqLayer<'a>>;

/// `out = quantize(act(deq(x) W^T + b [+ deq(residual)]))` for `rows` rows
/// of int8 `x` (`rows x c_in`); `residual` and `out` are `rows x c_out`.
/// Errors: `InvalidParameter` when a residual is given without residual
/// parameters or missing with them, `ShapeMismatch` for any wrong length.
pub use crate::kernels::linear::linear as linear_dq;
