//! A 2D convolution kept in f32 inside an int8 model:
//! `out = quantize(act(bias + conv(deq(input)) + deq(residual)))` (see
//! [`crate::kernels::dq`]).
//!
//! The loop nest is [`Conv2dF32`]'s with the [`DqDot`] policy, so the f32
//! math is its, in its order (per output element: bias, then kernel rows
//! `ky` ascending, each a dot over the contiguous valid columns and
//! channels, then the residual, then the activation), then one
//! quantisation; padding taps are skipped.

use crate::error::Result;
use crate::exec::Executor;
use crate::kernels::conv2d::{conv2d_run, Conv2dF32};
use crate::kernels::dot::DqDot;
use crate::kernels::dq::DqIo;

/// A prepared float convolution of an int8 model: the float layer (weights
/// borrowed from the model, bound to its input size) and its int8 interface.
#[derive(Clone, Copy, Debug)]
pub struct Conv2dDq<'a> {
    /// The f32 convolution.
    pub layer: Conv2dF32<'a>,
    /// Input / residual / output parameters.
    pub io: DqIo,
}

impl Conv2dDq<'_> {
    /// `out = quantize(act(bias + conv(deq(input)) + deq(residual)))`, NHWC.
    ///
    /// Errors: `InvalidParameter` when the residual's presence differs from
    /// the prepared parameters; `ShapeMismatch` for `"conv2d.input"`,
    /// `"conv2d.residual"`, `"conv2d.output"`.
    pub fn run<E: Executor>(
        &self,
        exec: &E,
        input: &[i8],
        residual: Option<&[i8]>,
        out: &mut [i8],
    ) -> Result<()> {
        self.io.check_residual("conv2d_dq.residual", residual)?;
        let l = &self.layer;
        let pol = DqDot::new(l.policy(), self.io);
        conv2d_run(
            exec,
            &pol,
            (&l.shape, &l.dims),
            l.weights,
            input,
            residual,
            out,
        )
    }
}
