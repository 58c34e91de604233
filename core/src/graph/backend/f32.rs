//! [`Numerics`] for [`F32Backend`]: the f32 reference kernels, and the f32
//! layer types that need no kernel of their own.

use super::{
    ClassLogitsIn, ConcatIn, Conv2dIn, F32Backend, LinearIn, MaskLogitsIn, Numerics, OutParams,
    PosEncIn, RowsIn, SampleIn, ScatterMeanIn, SparseConvDims, SparseConvIn, TensorView,
    UpsampleIn, VoxelToPointIn,
};
use crate::arena::Arena;
use crate::error::Result;
use crate::exec::Executor;
use crate::fixedpoint::Activation;
use crate::kernels::add::add_f32;
use crate::kernels::attention::{
    attention, attention_f32_scratch_bytes, AttentionConfig, AttentionInputs,
};
use crate::kernels::bilinear::{bilinear_sample, BilinearF32};
use crate::kernels::concat::{concat, ConcatF32};
use crate::kernels::conv2d::{Conv2dDims, Conv2dF32};
use crate::kernels::layer_norm::{layer_norm_f32, LayerNormF32};
use crate::kernels::linear::{linear, LinearF32};
use crate::kernels::panoptic::{
    panoptic_points_f32, panoptic_queries_f32, PanopticPoints, PanopticPointsIn,
};
use crate::kernels::pool::{max_pool2d_f32, MaxPool2dShape};
use crate::kernels::posenc::{posenc_f32, PosEnc};
use crate::kernels::scatter_mean::{scatter_mean, ScatterMeanF32};
use crate::kernels::sparse::conv::{sparse_conv_f32, sparse_conv_f32_scratch_bytes, SparseConvF32};
use crate::kernels::trilinear::trilinear_f32;
use crate::kernels::upsample::{upsample2x_add, Upsample2xAddF32};

/// The f32 upsample-add has no parameters.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct UpsampleAddF32;

/// An f32 operation without parameters (scatter-mean, v2p, sampling,
/// concat).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct NoParams;

/// A prepared f32 add: only its activation (Identity or ReLU, checked by
/// the kernel).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct AddF32 {
    /// The activation applied to the sum.
    pub act: Activation,
}

/// The f32 mask head: only its sizes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct MaskHeadF32 {
    /// Feature width `D`.
    pub d: usize,
    /// Queries `T`.
    pub t: usize,
}

/// f32 outputs need nothing besides their data.
macro_rules! no_out_params {
    ($($t:ty),*) => {
        $(impl OutParams<()> for $t {
            fn out_params(&self) {}
        })*
    };
}
no_out_params!(
    Conv2dF32<'_>,
    UpsampleAddF32,
    LinearF32<'_>,
    AddF32,
    LayerNormF32<'_>,
    AttentionConfig,
    MaskHeadF32,
    NoParams,
    SparseConvF32<'_>
);

impl Numerics for F32Backend {
    const INT8: bool = false;
    type Elem = f32;
    type Params = ();
    type Conv2d<'m> = Conv2dF32<'m>;
    type UpsampleAdd<'m> = UpsampleAddF32;
    type Linear<'m> = LinearF32<'m>;
    type Add<'m> = AddF32;
    type LayerNorm<'m> = LayerNormF32<'m>;
    type Attention<'m> = AttentionConfig;
    type MaskHead<'m> = MaskHeadF32;
    type ScatterMean<'m> = NoParams;
    type SparseConv<'m> = SparseConvF32<'m>;
    type VoxelToPoint<'m> = NoParams;
    type Sample<'m> = NoParams;
    type Concat<'m> = NoParams;
    type Panoptic = f32;
    type Score = f32;

    fn conv2d_dims(layer: &Conv2dF32<'_>) -> Conv2dDims {
        layer.dims()
    }
    fn linear_dims(layer: &LinearF32<'_>) -> (usize, usize) {
        (layer.c_in(), layer.c_out())
    }
    fn layer_norm_channels(layer: &LayerNormF32<'_>) -> usize {
        layer.channels()
    }
    fn attention_config(layer: &AttentionConfig) -> AttentionConfig {
        *layer
    }
    fn attention_mask(_layer: &AttentionConfig) -> Option<bool> {
        None
    }
    fn mask_head_dims(layer: &MaskHeadF32) -> (usize, usize) {
        (layer.d, layer.t)
    }
    fn sparse_conv_dims(l: &SparseConvF32<'_>) -> SparseConvDims {
        SparseConvDims {
            volume: l.volume(),
            c_in: l.c_in(),
            c_out: l.c_out(),
        }
    }

    fn attention_scratch_bytes(nk: usize, parts: usize) -> usize {
        attention_f32_scratch_bytes(nk, parts)
    }
    fn mask_logits_scratch_bytes(_t: usize, _d: usize) -> usize {
        0
    }
    fn sparse_conv_scratch_bytes(c_in: usize, _c_out: usize, parts: usize) -> usize {
        sparse_conv_f32_scratch_bytes(c_in, parts)
    }

    fn from_real(_params: (), x: f32) -> f32 {
        x
    }
    fn to_real(_params: (), q: f32) -> f32 {
        q
    }
    fn confidence_real(c: f32) -> f32 {
        c
    }
    fn view<'t>(_params: (), data: &'t [f32], shape: &'t [usize]) -> TensorView<'t> {
        TensorView::F32 { data, shape }
    }

    fn conv2d<E: Executor>(
        exec: &E,
        layer: &Conv2dF32<'_>,
        x: Conv2dIn<'_, f32>,
        out: &mut [f32],
    ) -> Result<()> {
        layer.run(exec, x.input, x.residual, out)
    }
    fn max_pool<E: Executor>(
        exec: &E,
        shape: &MaxPool2dShape,
        input: &[f32],
        out: &mut [f32],
    ) -> Result<()> {
        max_pool2d_f32(exec, shape, input, out)
    }
    fn upsample2x_add<E: Executor>(
        exec: &E,
        _layer: &UpsampleAddF32,
        x: UpsampleIn<'_, f32>,
        out: &mut [f32],
    ) -> Result<()> {
        upsample2x_add(exec, &Upsample2xAddF32, x.shape, x.coarse, x.lateral, out)
    }
    fn linear<E: Executor>(
        exec: &E,
        layer: &LinearF32<'_>,
        x: LinearIn<'_, f32>,
        out: &mut [f32],
    ) -> Result<()> {
        linear(exec, layer, x.rows, x.x, x.residual, out)
    }
    fn add<E: Executor>(
        exec: &E,
        layer: &AddF32,
        (a, b): (&[f32], &[f32]),
        out: &mut [f32],
    ) -> Result<()> {
        add_f32(exec, a, b, out, layer.act)
    }
    fn layer_norm<E: Executor>(
        exec: &E,
        layer: &LayerNormF32<'_>,
        x: RowsIn<'_, f32>,
        out: &mut [f32],
    ) -> Result<()> {
        layer_norm_f32(exec, layer, x.rows, x.x, out)
    }
    fn attention<E: Executor>(
        exec: &E,
        layer: &AttentionConfig,
        x: &AttentionInputs<'_, f32>,
        out: &mut [f32],
        arena: &mut Arena<'_>,
    ) -> Result<()> {
        attention(exec, layer, x, out, arena)
    }
    /// [`linear`] with `q` as the `[T][D]` weights: each logit is the dot
    /// product in channel order `c = 0, 1, ...` (NaN propagates).
    fn mask_logits<E: Executor>(
        exec: &E,
        layer: &MaskHeadF32,
        x: MaskLogitsIn<'_, f32>,
        out: &mut [f32],
        _arena: &mut Arena<'_>,
    ) -> Result<()> {
        let lin = LinearF32::new(layer.d, layer.t, x.q, None, Activation::Identity)?;
        linear(exec, &lin, x.n, x.z, None, out)
    }
    fn scatter_mean<E: Executor>(
        exec: &E,
        _layer: &NoParams,
        x: ScatterMeanIn<'_, f32>,
        out: &mut [f32],
    ) -> Result<()> {
        scatter_mean(exec, &ScatterMeanF32, x.map, x.x, x.channels, out)
    }
    fn sparse_conv<E: Executor>(
        exec: &E,
        layer: &SparseConvF32<'_>,
        x: SparseConvIn<'_, f32>,
        out: &mut [f32],
        arena: &mut Arena<'_>,
    ) -> Result<()> {
        sparse_conv_f32(exec, layer, x.map, x.input, x.residual, out, arena)
    }
    fn v2p<E: Executor>(
        exec: &E,
        _layer: &NoParams,
        x: VoxelToPointIn<'_, f32>,
        out: &mut [f32],
    ) -> Result<()> {
        trilinear_f32(exec, x.f32_corners, x.voxels, x.n_voxels, x.channels, out)
    }
    fn sample<E: Executor>(
        exec: &E,
        _layer: &NoParams,
        x: SampleIn<'_, f32>,
        out: &mut [f32],
    ) -> Result<()> {
        bilinear_sample(exec, &BilinearF32, x.map, x.geom, x.positions, out)
    }
    fn concat<E: Executor>(
        exec: &E,
        _layer: &NoParams,
        x: ConcatIn<'_, f32>,
        out: &mut [f32],
    ) -> Result<()> {
        concat(exec, &ConcatF32, x.rows, x.a, x.ca, x.b, x.cb, out)
    }
    fn posenc<E: Executor>(
        exec: &E,
        pe: &PosEnc<'_>,
        x: PosEncIn<'_, ()>,
        out: &mut [f32],
    ) -> Result<()> {
        posenc_f32(exec, pe, x.centres, x.n, out)
    }
    fn panoptic_queries(
        p: &f32,
        x: ClassLogitsIn<'_, f32>,
        (class, score): (&mut [u16], &mut [f32]),
    ) -> Result<usize> {
        panoptic_queries_f32(x.logits, x.classes, *p, class, score)
    }
    fn panoptic_points<E: Executor>(
        exec: &E,
        _p: &f32,
        x: PanopticPointsIn<'_, f32, f32>,
        out: PanopticPoints<'_, f32>,
    ) -> Result<()> {
        panoptic_points_f32(exec, x, out)
    }
}
