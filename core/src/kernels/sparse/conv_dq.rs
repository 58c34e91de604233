//! A sparse 3D convolution kept in f32 inside an int8 model:
//! `y[o][co] = quantize(act(bias[co] + sum_k W[co][k] . deq(x[in(o,k)])
//! (+ deq(residual[o][co]))))` (see [`crate::kernels::dq`]).
//!
//! Weights stay in the float model's layout `[c_out][K][c_in]` and are read
//! in place (nothing is transposed into the arena at load). It is the
//! direct skeleton of [`super::conv`] over [`DqDot`](crate::kernels::dot::DqDot),
//! so the f32 math per `(o, co)` is the f32 kernels' (`acc = bias; for k
//! ascending with an input: d = 0; for ci ascending: d += w * x; acc += d`,
//! then residual, then activation), and the output equals `quantize` of
//! [`sparse_conv_f32_ref`](super::conv::sparse_conv_f32_ref) on the
//! dequantised input, bit for bit. A missing neighbour contributes nothing
//! (real 0, not the input zero point). Output voxels are split through the
//! executor; no scratch.

use crate::error::Result;
use crate::fixedpoint::Activation;
use crate::kernels::dot::DqLayer;
use crate::kernels::dq::DqIo;
use crate::kernels::sparse::conv::{f32_layer, SparseConv, WeightLayout};

/// A prepared float sparse convolution of an int8 model: the float layer
/// (its weights in the float model's `[c_out][volume][c_in]` layout) and
/// its int8 interface. Run by [`sparse_conv_dq`].
pub type SparseConvDq<'a> = SparseConv<'a, DqLayer<'a>>;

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
        let f32 = f32_layer(c_out, bias, act)?;
        let layer = DqLayer { f32, io };
        Self::with_weights(
            volume,
            c_in,
            c_out,
            weights,
            WeightLayout::ChannelMajor,
            layer,
        )
    }
    /// The int8 interface.
    pub fn io(&self) -> DqIo {
        self.layer().io
    }
}

/// The float sparse convolution on int8 data (see the module docs): the
/// direct skeleton [`sparse_conv_ref`](super::conv::sparse_conv_ref) over
/// [`DqDot`](crate::kernels::dot::DqDot). `input`: `map.n_in() x c_in`;
/// `residual`: `map.n_out() x c_out`; `out`: `map.n_out() x c_out`.
///
/// Errors: `ShapeMismatch` for any length, `InvalidParameter`
/// (`"sparse_conv.residual"`) when the residual's presence differs from the
/// prepared parameters.
pub use super::conv::sparse_conv_ref as sparse_conv_dq;
