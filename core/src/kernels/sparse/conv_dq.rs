//! A sparse 3D convolution kept in f32 inside an int8 model:
//! `y[o][co] = quantize(act(bias[co] + sum_k W[co][k] . deq(x[in(o,k)])
//! (+ deq(residual[o][co]))))` (see [`crate::kernels::dq`]).
//!
//! Weights stay in the float model's layout `[c_out][K][c_in]` and are read
//! in place (nothing is transposed into the arena at load). It is the
//! direct skeleton of [`super::conv`] over [`DqDot`], so the f32 math per
//! `(o, co)` is the f32 kernels' (`acc = bias; for k ascending with an
//! input: d = 0; for ci ascending: d += w * x; acc += d`, then residual,
//! then activation), and the output equals `quantize` of
//! [`sparse_conv_f32_ref`](super::conv::sparse_conv_f32_ref) on the
//! dequantised input, bit for bit. A missing neighbour contributes nothing
//! (real 0, not the input zero point). Output voxels are split through the
//! executor; no scratch.

use crate::error::Result;
use crate::exec::Executor;
use crate::fixedpoint::Activation;
use crate::kernels::dot::DqDot;
use crate::kernels::dq::DqIo;
use crate::kernels::sparse::conv::{run_direct, Call, SparseConvF32, WeightLayout};
use crate::kernels::sparse::kernel_map::KernelMap;

/// A prepared float sparse convolution of an int8 model: the float layer
/// (its weights in the float model's `[c_out][volume][c_in]` layout) and
/// its int8 interface.
#[derive(Clone, Copy, Debug)]
pub struct SparseConvDq<'a> {
    conv: SparseConvF32<'a>,
    io: DqIo,
}

impl<'a> SparseConvDq<'a> {
    /// Checks `weights` (`c_out * volume * c_in`, layout `[c_out][K][c_in]`)
    /// and `bias` (`c_out`) lengths.
    pub fn new(
        volume: usize,
        c_in: usize,
        c_out: usize,
        weights: &'a [f32],
        bias: &'a [f32],
        act: Activation,
        io: DqIo,
    ) -> Result<Self> {
        let conv = SparseConvF32::new(volume, c_in, c_out, weights, bias, act)?;
        Ok(SparseConvDq { conv, io })
    }
    /// Kernel volume K.
    pub fn volume(&self) -> usize {
        self.conv.volume()
    }
    /// Input channels.
    pub fn c_in(&self) -> usize {
        self.conv.c_in()
    }
    /// Output channels.
    pub fn c_out(&self) -> usize {
        self.conv.c_out()
    }
    /// The int8 interface.
    pub fn io(&self) -> DqIo {
        self.io
    }
}

/// The float sparse convolution on int8 data (see the module docs): the
/// direct skeleton of [`super::conv`] over [`DqDot`].
/// `input`: `map.n_in() x c_in`; `residual`: `map.n_out() x c_out`;
/// `out`: `map.n_out() x c_out`.
///
/// Errors: `ShapeMismatch` for any length, `InvalidParameter` when the
/// residual's presence differs from the prepared parameters.
pub fn sparse_conv_dq(
    exec: &impl Executor,
    conv: &SparseConvDq<'_>,
    map: &KernelMap<'_>,
    input: &[i8],
    residual: Option<&[i8]>,
    out: &mut [i8],
) -> Result<()> {
    let (f32, weights) = conv.conv.parts(WeightLayout::ChannelMajor);
    let call = Call {
        policy: DqDot::new(f32, conv.io),
        weights,
        map,
        input,
        residual,
        residual_ok: conv.io.check_residual("sparse_conv_dq.residual", residual),
    };
    run_direct(call, out, exec)
}
