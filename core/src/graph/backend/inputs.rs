//! What each [`Numerics`](super::Numerics) op reads besides its prepared
//! layer: one small struct per op, so every op has the one call shape
//! `B::op(exec, layer, inputs, out)` (plus the arena frame for the ops with
//! scratch), as TFLite Micro's `Invoke(context, node)` reads a node's input
//! list. The fields are borrowed slices; shapes are checked by the kernels.
//! Attention's and the panoptic point step's inputs are the kernels' own
//! [`AttentionInputs`](crate::kernels::attention::AttentionInputs) and
//! [`PanopticPointsIn`](crate::kernels::panoptic::PanopticPointsIn).

use crate::kernels::bilinear::MapGeometry;
use crate::kernels::scatter_mean::VoxelPoints;
use crate::kernels::sparse::kernel_map::KernelMap;
use crate::kernels::trilinear::{TrilinearCorners, TrilinearCornersQ15};
use crate::kernels::upsample::Upsample2xShape;

/// A conv2d's input (`h x w x c_in`, the size the layer was prepared for)
/// and the optional residual added before the activation (`out`'s shape).
#[derive(Clone, Copy, Debug)]
pub struct Conv2dIn<'a, T> {
    /// The input image.
    pub input: &'a [T],
    /// Added before the activation, iff the layer was prepared with one.
    pub residual: Option<&'a [T]>,
}

/// The two inputs of an FPN upsample-2x-add and their shape.
#[derive(Clone, Copy, Debug)]
pub struct UpsampleIn<'a, T> {
    /// Sizes of `coarse` (the output is twice as high and wide).
    pub shape: &'a Upsample2xShape,
    /// The coarse map, upsampled by nearest neighbour.
    pub coarse: &'a [T],
    /// The lateral map at the output size.
    pub lateral: &'a [T],
}

/// `rows` rows of a linear layer's input (`rows x c_in`) and the optional
/// residual (`rows x c_out`).
#[derive(Clone, Copy, Debug)]
pub struct LinearIn<'a, T> {
    /// Number of rows.
    pub rows: usize,
    /// The input rows.
    pub x: &'a [T],
    /// Added before the activation, iff the layer was prepared with one.
    pub residual: Option<&'a [T]>,
}

/// `rows` rows of `channels` values (LayerNorm's input).
#[derive(Clone, Copy, Debug)]
pub struct RowsIn<'a, T> {
    /// Number of rows.
    pub rows: usize,
    /// The rows, `rows x channels`.
    pub x: &'a [T],
}

/// The mask head's inputs: `n` mask features `z` (`n x D`) and the `T`
/// queries `q` (`T x D`).
#[derive(Clone, Copy, Debug)]
pub struct MaskLogitsIn<'a, T> {
    /// Number of feature rows.
    pub n: usize,
    /// Mask features.
    pub z: &'a [T],
    /// Queries.
    pub q: &'a [T],
}

/// Rows to scatter-mean into voxels: `map.n_points() x channels`.
#[derive(Clone, Copy, Debug)]
pub struct ScatterMeanIn<'a, T> {
    /// Which voxel each row belongs to.
    pub map: &'a VoxelPoints<'a>,
    /// The rows.
    pub x: &'a [T],
    /// Channels per row.
    pub channels: usize,
}

/// A sparse convolution's kernel map, input (`map.n_in() x c_in`) and
/// optional residual (`map.n_out() x c_out`).
#[derive(Clone, Copy, Debug)]
pub struct SparseConvIn<'a, T> {
    /// Input / output pairs per kernel offset.
    pub map: &'a KernelMap<'a>,
    /// The input voxels' features.
    pub input: &'a [T],
    /// Added before the activation, iff the layer was prepared with one.
    pub residual: Option<&'a [T]>,
}

/// Voxel rows to gather into points by trilinear weights. Both corner
/// tables describe the same corners: f32 reads `f32_corners`, int8
/// `q15_corners`.
#[derive(Clone, Copy, Debug)]
pub struct VoxelToPointIn<'a, T> {
    /// Corners and f32 weights per point.
    pub f32_corners: &'a [TrilinearCorners],
    /// Corners and Q15 weights per point.
    pub q15_corners: &'a [TrilinearCornersQ15],
    /// The voxel rows, `n_voxels x channels`.
    pub voxels: &'a [T],
    /// Number of voxel rows.
    pub n_voxels: usize,
    /// Channels per row.
    pub channels: usize,
}

/// A camera feature map and the pixel positions to sample it at.
#[derive(Clone, Copy, Debug)]
pub struct SampleIn<'a, T> {
    /// The map, `h x w x c`.
    pub map: &'a [T],
    /// Its size.
    pub geom: &'a MapGeometry,
    /// Pixel positions `(u, v)`.
    pub positions: &'a [[f32; 2]],
}

/// Two row-major tensors of `rows` rows, `ca` and `cb` wide, to concatenate
/// row by row.
#[derive(Clone, Copy, Debug)]
pub struct ConcatIn<'a, T> {
    /// Number of rows.
    pub rows: usize,
    /// The left part, `rows x ca`.
    pub a: &'a [T],
    /// Its width.
    pub ca: usize,
    /// The right part, `rows x cb`.
    pub b: &'a [T],
    /// Its width.
    pub cb: usize,
}

/// `n` centres (`3 n` floats) to encode, and the parameters to write the
/// encodings at (`()` for f32).
#[derive(Clone, Copy, Debug)]
pub struct PosEncIn<'a, P> {
    /// Output parameters.
    pub params: P,
    /// Centres `x, y, z`.
    pub centres: &'a [f32],
    /// Number of centres.
    pub n: usize,
}

/// The class logits of every query (`T x classes`), for the per-query
/// step of panoptic inference.
#[derive(Clone, Copy, Debug)]
pub struct ClassLogitsIn<'a, T> {
    /// The logits.
    pub logits: &'a [T],
    /// Classes per query (the last is "no object").
    pub classes: usize,
}
