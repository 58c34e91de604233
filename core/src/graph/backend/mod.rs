//! The numerics the whole network graph is generic over ([`Numerics`]),
//! its f32 and int8 implementations ([`F32Backend`], [`I8Backend`]), and
//! the observer hook.
//!
//! A graph function (for example
//! [`image_encoder`](crate::graph::image::image_encoder)) is written once
//! against [`Numerics`]: it allocates activations of [`Numerics::Elem`] from
//! the arena, calls one op per layer with that layer's prepared parameters
//! ([`Numerics::Conv2d`], ...) and hands every named output to an
//! [`Observer`] as a [`TensorView`]. [`F32Backend`] runs the f32 reference
//! kernels, [`I8Backend`] the int8 kernels (and, for layers a mixed model
//! keeps in float, the dequantising [`crate::kernels::dq`] ones); both only
//! delegate (no arithmetic here beyond the int8 mask head's weight
//! requantisation), so both paths share the kernels' partition-invariance
//! and error bounds.
//!
//! # Two traits, two phases
//! - [`Numerics`] (this module): what a *run* needs. The element type, what
//!   an output needs besides its data to be read ([`Numerics::Params`]:
//!   `()` or [`QuantParams`]), one prepared-layer type per op, and the op
//!   calls. Graph forward functions are bounded by it alone.
//! - [`Load`](crate::graph::load::Load): what *building* the layers needs
//!   (TFLite Micro's Prepare): reading a [`Model`](crate::model::Model)'s
//!   tensors and deriving every multiplier once. Kept apart because the
//!   forward never loads and a caller may prepare layers by hand (the
//!   tests do), and because the loader alone depends on the model format.
//!
//! Backends are stateless type-level markers; every op takes the executor
//! (`exec: &E`) the kernel splits its rows through, so the types of
//! prepared weights (`FusionBlockWeights<'m, I8Backend>`) do not mention
//! the executor, and one loaded engine runs on whatever executor a call
//! passes. Where the backend cannot be inferred from a weights argument,
//! call graph functions as `mask_logits::<I8Backend, _, _>(..)`.
//!
//! Prepared layers carry a lifetime `'m` (the model blob / weight storage
//! they borrow) and are `Sync` so a weight view can be shared by executor
//! threads. Every prepared layer reports the parameters of its output
//! ([`OutParams`]), which is how the graph turns an int8 buffer into a
//! dequantisable [`TensorView`] ([`Numerics::view`]) and how a loader
//! feeds a layer's output parameters to its consumers.

mod f32;
mod inputs;
mod int8;

pub use self::f32::{AddF32, MaskHeadF32, NoParams, UpsampleAddF32};
pub use self::inputs::{
    ClassLogitsIn, ConcatIn, Conv2dIn, LinearIn, MaskLogitsIn, PosEncIn, RowsIn, SampleIn,
    ScatterMeanIn, SparseConvIn, UpsampleIn, VoxelToPointIn,
};
pub use self::int8::{
    mask_head_i8_prepare_plan, mask_logits_i8_scratch_bytes, AddI8Layer, AttentionI8Layer,
    Conv2dI8Layer, I8Kernel, I8Op, LayerNormI8Layer, LinearI8Layer, MaskHeadI8, MaskHeadI8Config,
    MaskPoolI8, SparseConvI8Layer, UpsampleAddI8Layer, MASK_HEAD_I8_MAX_D,
};

use crate::arena::Arena;
use crate::error::Result;
use crate::exec::Executor;
use crate::fixedpoint::QuantParams;
use crate::kernels::attention::{AttentionConfig, AttentionInputs};
use crate::kernels::conv2d::Conv2dDims;
use crate::kernels::panoptic::PanopticPoints;
pub use crate::kernels::panoptic::PanopticPointsIn;
use crate::kernels::pool::MaxPool2dShape;
use crate::kernels::posenc::PosEnc;

/// A borrowed view of one named layer output, as the observer sees it.
/// `shape` is the logical shape, row-major (images: `[h, w, c]`).
#[derive(Clone, Copy, Debug)]
pub enum TensorView<'a> {
    /// An f32 tensor.
    F32 {
        /// The values, `shape.iter().product()` of them.
        data: &'a [f32],
        /// Logical shape.
        shape: &'a [usize],
    },
    /// An int8 tensor with its per-tensor parameters
    /// (`real = params.scale * (q - params.zero_point)`).
    I8 {
        /// The values.
        data: &'a [i8],
        /// Quantisation parameters.
        params: QuantParams,
        /// Logical shape.
        shape: &'a [usize],
    },
}

impl<'a> TensorView<'a> {
    /// The logical shape.
    pub fn shape(&self) -> &'a [usize] {
        match *self {
            TensorView::F32 { shape, .. } | TensorView::I8 { shape, .. } => shape,
        }
    }

    /// Number of elements of the data slice.
    pub fn len(&self) -> usize {
        match *self {
            TensorView::F32 { data, .. } => data.len(),
            TensorView::I8 { data, .. } => data.len(),
        }
    }

    /// Whether the tensor holds no elements.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Element `i` as a real value (int8 dequantised); `None` past the end.
    pub fn real(&self, i: usize) -> Option<f32> {
        match *self {
            TensorView::F32 { data, .. } => data.get(i).copied(),
            TensorView::I8 { data, params, .. } => data.get(i).map(|&q| params.dequantize(q)),
        }
    }
}

/// Sees every named layer output of a graph run, in execution order
/// (calibration records ranges through it, the harness compares layers).
pub trait Observer {
    /// Called once per named output; `t` is only valid during the call.
    fn observe(&mut self, name: &str, t: TensorView<'_>);
}

/// The observer that ignores everything.
#[derive(Clone, Copy, Debug, Default)]
pub struct NoObserver;

impl Observer for NoObserver {
    #[inline(always)]
    fn observe(&mut self, _name: &str, _t: TensorView<'_>) {}
}

impl<O: Observer + ?Sized> Observer for &mut O {
    fn observe(&mut self, name: &str, t: TensorView<'_>) {
        (**self).observe(name, t)
    }
}

/// The parameters of a prepared layer's output (`()` for f32, the
/// [`QuantParams`] an int8 layer writes at): one accessor for every layer
/// type, so loaders chain `producer.out_params()` into their consumers.
pub trait OutParams<P> {
    /// The output's parameters.
    fn out_params(&self) -> P;
}

/// Sizes of a sparse convolution: kernel volume (27 subm k3, 8 k2 s2 /
/// transposed), input and output channels.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct SparseConvDims {
    /// Kernel volume K.
    pub volume: usize,
    /// Input channels.
    pub c_in: usize,
    /// Output channels.
    pub c_out: usize,
}

/// The f32 reference backend: a type-level marker (no state).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct F32Backend;

/// The int8 backend: a type-level marker (no state).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct I8Backend;

/// The op set of one precision: element type, output parameters, one
/// prepared-layer type per op and the op calls (see the module docs for
/// why loading is a separate trait). Every op checks its shapes and
/// returns the kernel's errors; none panics.
pub trait Numerics {
    /// Whether this is the int8 backend (element sizes of the scratch plans,
    /// which trilinear corner tables the LiDAR backbone reads).
    const INT8: bool;
    /// Activation element (`f32` or `i8`).
    type Elem: bytemuck::Pod + Default + Send + Sync;
    /// What a layer output needs besides its data to be viewed (`()` for
    /// f32, [`QuantParams`] for int8).
    type Params: Copy;
    /// A prepared 2D convolution (weights, bias, fused residual and
    /// activation), bound to its input size.
    type Conv2d<'m>: Sync + OutParams<Self::Params>;
    /// A prepared FPN upsample-2x-add.
    type UpsampleAdd<'m>: Sync + OutParams<Self::Params>;
    /// A prepared fully connected layer (weights, bias, optional fused
    /// residual, activation).
    type Linear<'m>: Sync + OutParams<Self::Params>;
    /// A prepared element-wise add (`act(a + b)`, Identity or ReLU).
    type Add<'m>: Sync + OutParams<Self::Params>;
    /// A prepared LayerNorm over the channels of each row.
    type LayerNorm<'m>: Sync + OutParams<Self::Params>;
    /// A prepared multi-head attention on projected inputs (optional soft
    /// mask term with its alpha).
    type Attention<'m>: Sync + OutParams<Self::Params>;
    /// A prepared mask head `Z Q'^T` (`D`, `T`; int8: the parameters of
    /// `Z`, `Q'` and the logits).
    type MaskHead<'m>: Sync + OutParams<Self::Params>;
    /// A prepared scatter-mean of rows into voxels (the LiDAR p2v and the
    /// decoder's mask pooling).
    type ScatterMean<'m>: Sync + OutParams<Self::Params>;
    /// A prepared sparse convolution (weights in kernel layout, bias,
    /// optional fused residual, Identity / ReLU).
    type SparseConv<'m>: Sync + OutParams<Self::Params>;
    /// A prepared voxel-to-point trilinear gather.
    type VoxelToPoint<'m>: Sync + OutParams<Self::Params>;
    /// A prepared bilinear sampling of a camera feature map.
    type Sample<'m>: Sync + OutParams<Self::Params>;
    /// A prepared channel concat of two tensors.
    type Concat<'m>: Sync + OutParams<Self::Params>;
    /// Prepared panoptic inference (f32: the threshold; int8:
    /// [`PanopticI8`](crate::kernels::panoptic::PanopticI8)).
    type Panoptic: Copy + Sync;
    /// Per-query score and per-point confidence (f32; int8: u16 fixed
    /// point, see [`Numerics::confidence_real`]).
    type Score: Copy + Default + Send + Sync + bytemuck::Pod;

    /// Sizes of a prepared convolution (the graph checks them against the
    /// shape it expects before running).
    fn conv2d_dims(layer: &Self::Conv2d<'_>) -> Conv2dDims;
    /// `(c_in, c_out)` of a linear layer.
    fn linear_dims(layer: &Self::Linear<'_>) -> (usize, usize);
    /// Channels of a LayerNorm.
    fn layer_norm_channels(layer: &Self::LayerNorm<'_>) -> usize;
    /// The configuration (`d_model`, heads, alpha) of an attention layer.
    fn attention_config(layer: &Self::Attention<'_>) -> AttentionConfig;
    /// Whether an attention layer expects a mask: `Some(true/false)` when
    /// fixed at preparation (int8), `None` when either works (f32).
    fn attention_mask(layer: &Self::Attention<'_>) -> Option<bool>;
    /// `(D, T)` of a mask head.
    fn mask_head_dims(layer: &Self::MaskHead<'_>) -> (usize, usize);
    /// Sizes of a sparse conv.
    fn sparse_conv_dims(layer: &Self::SparseConv<'_>) -> SparseConvDims;

    /// Exact scratch bytes [`Numerics::attention`] takes from its arena
    /// frame for `nk` keys and `parts` executor parts.
    fn attention_scratch_bytes(nk: usize, parts: usize) -> usize;
    /// Exact scratch bytes [`Numerics::mask_logits`] takes from its arena
    /// frame for `t` queries of width `d`.
    fn mask_logits_scratch_bytes(t: usize, d: usize) -> usize;
    /// Exact scratch bytes [`Numerics::sparse_conv`] takes from its arena
    /// frame with `parts` parts.
    fn sparse_conv_scratch_bytes(c_in: usize, c_out: usize, parts: usize) -> usize;

    /// A real value as an element with parameters `params` (f32: itself;
    /// int8: `QuantParams::quantize`, round half away, saturating). Used
    /// where float data (coordinates, pair features, camera maps computed
    /// elsewhere) enters the graph, never in a kernel's hot path.
    fn from_real(params: Self::Params, x: f32) -> Self::Elem;
    /// An element as a real value (f32: itself; int8: dequantised).
    fn to_real(params: Self::Params, q: Self::Elem) -> f32;
    /// A per-point confidence as a real in `[0, 1]`.
    fn confidence_real(c: Self::Score) -> f32;
    /// A view of a tensor with the given output parameters.
    fn view<'t>(params: Self::Params, data: &'t [Self::Elem], shape: &'t [usize])
        -> TensorView<'t>;

    /// `out = act(conv(input) + bias [+ residual])`.
    fn conv2d<E: Executor>(
        exec: &E,
        layer: &Self::Conv2d<'_>,
        x: Conv2dIn<'_, Self::Elem>,
        out: &mut [Self::Elem],
    ) -> Result<()>;
    /// Max-pool (int8: output parameters = input parameters).
    fn max_pool<E: Executor>(
        exec: &E,
        shape: &MaxPool2dShape,
        input: &[Self::Elem],
        out: &mut [Self::Elem],
    ) -> Result<()>;
    /// `out = lateral + upsample2x(coarse)`.
    fn upsample2x_add<E: Executor>(
        exec: &E,
        layer: &Self::UpsampleAdd<'_>,
        x: UpsampleIn<'_, Self::Elem>,
        out: &mut [Self::Elem],
    ) -> Result<()>;
    /// `out = act(x W^T + b [+ residual])` for `x.rows` rows.
    fn linear<E: Executor>(
        exec: &E,
        layer: &Self::Linear<'_>,
        x: LinearIn<'_, Self::Elem>,
        out: &mut [Self::Elem],
    ) -> Result<()>;
    /// `out = act(a + b)` element-wise (equal lengths).
    fn add<E: Executor>(
        exec: &E,
        layer: &Self::Add<'_>,
        ab: (&[Self::Elem], &[Self::Elem]),
        out: &mut [Self::Elem],
    ) -> Result<()>;
    /// LayerNorm of `x.rows` rows.
    fn layer_norm<E: Executor>(
        exec: &E,
        layer: &Self::LayerNorm<'_>,
        x: RowsIn<'_, Self::Elem>,
        out: &mut [Self::Elem],
    ) -> Result<()>;
    /// Multi-head attention `softmax((Q (K+E)^T + alpha M) / sqrt(d)) V`
    /// with K+E precomputed; scratch from a frame of `arena`
    /// ([`Numerics::attention_scratch_bytes`]), released on return.
    fn attention<E: Executor>(
        exec: &E,
        layer: &Self::Attention<'_>,
        x: &AttentionInputs<'_, Self::Elem>,
        out: &mut [Self::Elem],
        arena: &mut Arena<'_>,
    ) -> Result<()>;
    /// `out = z q^T` (`n x T`) for `z` `n x D`, `q` `T x D`; scratch from a
    /// frame of `arena`, released on return.
    fn mask_logits<E: Executor>(
        exec: &E,
        layer: &Self::MaskHead<'_>,
        x: MaskLogitsIn<'_, Self::Elem>,
        out: &mut [Self::Elem],
        arena: &mut Arena<'_>,
    ) -> Result<()>;
    /// Scatter-mean of `x.x` (`map.n_points() x channels`) into `out`
    /// (`map.n_voxels() x channels`).
    fn scatter_mean<E: Executor>(
        exec: &E,
        layer: &Self::ScatterMean<'_>,
        x: ScatterMeanIn<'_, Self::Elem>,
        out: &mut [Self::Elem],
    ) -> Result<()>;
    /// `out = act(conv(input) + bias [+ residual])` over the kernel map;
    /// scratch from a frame of `arena`.
    fn sparse_conv<E: Executor>(
        exec: &E,
        layer: &Self::SparseConv<'_>,
        x: SparseConvIn<'_, Self::Elem>,
        out: &mut [Self::Elem],
        arena: &mut Arena<'_>,
    ) -> Result<()>;
    /// Trilinear gather of voxel rows into points.
    fn v2p<E: Executor>(
        exec: &E,
        layer: &Self::VoxelToPoint<'_>,
        x: VoxelToPointIn<'_, Self::Elem>,
        out: &mut [Self::Elem],
    ) -> Result<()>;
    /// Bilinear samples of a camera map at pixel positions.
    fn sample<E: Executor>(
        exec: &E,
        layer: &Self::Sample<'_>,
        x: SampleIn<'_, Self::Elem>,
        out: &mut [Self::Elem],
    ) -> Result<()>;
    /// `out[r] = [a[r], b[r]]`.
    fn concat<E: Executor>(
        exec: &E,
        layer: &Self::Concat<'_>,
        x: ConcatIn<'_, Self::Elem>,
        out: &mut [Self::Elem],
    ) -> Result<()>;
    /// Positional encodings of `x.n` centres into `out` (`n x D`).
    fn posenc<E: Executor>(
        exec: &E,
        pe: &PosEnc<'_>,
        x: PosEncIn<'_, Self::Params>,
        out: &mut [Self::Elem],
    ) -> Result<()>;
    /// Panoptic inference, per query: class and score from the class
    /// logits into `(query_class, query_score)`; returns the kept count.
    fn panoptic_queries(
        p: &Self::Panoptic,
        x: ClassLogitsIn<'_, Self::Elem>,
        out: (&mut [u16], &mut [Self::Score]),
    ) -> Result<usize>;
    /// Panoptic inference, per point: the winning query of the mask logits.
    fn panoptic_points<E: Executor>(
        exec: &E,
        p: &Self::Panoptic,
        x: PanopticPointsIn<'_, Self::Elem, Self::Score>,
        out: PanopticPoints<'_, Self::Score>,
    ) -> Result<()>;
}
