//! A 2D convolution kept in f32 inside an int8 model:
//! `out = quantize(act(bias + conv(deq(input)) + deq(residual)))` (see
//! [`crate::kernels::dq`]).
//!
//! It is [`Conv2d`] over [`DqLayer`], so [`Conv2d::run`] runs
//! [`Conv2dF32`]'s loop nest with the [`DqDot`](crate::kernels::dot::DqDot)
//! policy and the f32 math is its, in its order (per output element: bias,
//! then kernel rows `ky` ascending, each a dot over the contiguous valid
//! columns and channels, then the residual, then the activation), then one
//! quantisation; padding taps are skipped.

use crate::kernels::conv2d::Conv2d;
#[cfg(doc)]
use crate::kernels::conv2d::Conv2dF32;
use crate::kernels::dot::DqLayer;

/// A prepared float convolution of an int8 model: the float layer (weights
/// borrowed from the model, bound to its input size) and its int8
/// interface, made by [`Conv2dF32::keep_float`](crate::kernels::dot::DotOp::keep_float).
pub type Conv2dDq<'a> = Conv2d<'a, DqLayer<'a>>;
