//! [`Numerics`] for [`I8Backend`]: the int8 kernels (and the float ones on
//! dequantised inputs for the layers a mixed-precision model keeps in f32),
//! and the int8 layer types: a prepared kernel with its output parameters.

use super::{
    ClassLogitsIn, ConcatIn, Conv2dIn, I8Backend, LinearIn, MaskLogitsIn, Numerics, OutParams,
    PosEncIn, RowsIn, SampleIn, ScatterMeanIn, SparseConvDims, SparseConvIn, TensorView,
    UpsampleIn, VoxelToPointIn,
};
use crate::arena::{Arena, ArenaPlan};
use crate::error::{check_len, checked_mul, Error, Result};
use crate::exec::Executor;
use crate::fixedpoint::{requantize_i8, QuantParams, Requant};
use crate::kernels::add::{add_i8, AddI8};
use crate::kernels::attention::{
    attention, attention_scratch_bytes, AttentionConfig, AttentionI8, AttentionInputs,
    AttentionQuant,
};
use crate::kernels::attention_dq::AttentionDq;
use crate::kernels::bilinear::{bilinear_sample, BilinearQ8};
use crate::kernels::concat::{concat, ConcatI8};
use crate::kernels::conv2d::{Conv2dDims, Conv2dI8};
use crate::kernels::conv2d_dq::Conv2dDq;
use crate::kernels::epilogue::{ActI8, EpilogueI8};
use crate::kernels::layer_norm::{layer_norm_i8, LayerNormI8};
use crate::kernels::linear::{check_quant_params, linear, LinearI8, LinearI8Parts};
use crate::kernels::linear_dq::LinearDq;
use crate::kernels::panoptic::{
    panoptic_points_i8, panoptic_queries_i8, PanopticI8, PanopticPoints, PanopticPointsIn,
};
use crate::kernels::pool::{max_pool2d_i8, MaxPool2dShape};
use crate::kernels::posenc::{posenc_i8, PosEnc};
use crate::kernels::scatter_mean::{scatter_mean, ScatterMeanI8};
use crate::kernels::sparse::conv::{sparse_conv_i8, sparse_conv_i8_scratch_bytes, SparseConvI8};
use crate::kernels::sparse::conv_dq::{sparse_conv_dq, SparseConvDq};
use crate::kernels::trilinear::{trilinear_i8, TrilinearI8};
use crate::kernels::upsample::{upsample2x_add, Upsample2xAddI8};

/// How a layer of an int8 model computes: the int8 kernel, or the float
/// layer kept in f32 by mixed precision ([`crate::kernels::dq`]: int8 in
/// and out, f32 inside).
#[derive(Clone, Copy, Debug)]
pub enum I8Kernel<I, F> {
    /// The int8 kernel.
    Int8(I),
    /// The f32 layer on dequantised inputs.
    Float(F),
}

impl<I, F> I8Kernel<I, F> {
    /// Whether the layer is kept in f32.
    pub fn is_float(&self) -> bool {
        matches!(self, I8Kernel::Float(_))
    }
}

/// An int8 layer: its prepared kernel parameters and the parameters of its
/// output (the post-activation parameters: with a LUT activation, the
/// LUT's output).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct I8Op<K> {
    /// The prepared kernel.
    pub kernel: K,
    /// Its output parameters.
    pub output: QuantParams,
}

impl<K> OutParams<QuantParams> for I8Op<K> {
    fn out_params(&self) -> QuantParams {
        self.output
    }
}

/// A prepared int8 convolution ([`Conv2dI8::prepare`]'s `output`, or the
/// float layer's).
pub type Conv2dI8Layer<'m> = I8Op<I8Kernel<Conv2dI8<'m>, Conv2dDq<'m>>>;
/// A prepared int8 upsample-add.
pub type UpsampleAddI8Layer = I8Op<Upsample2xAddI8>;
/// A prepared int8 linear layer.
pub type LinearI8Layer<'m> = I8Op<I8Kernel<LinearI8<'m>, LinearDq<'m>>>;
/// A prepared int8 add ([`AddI8::prepare`]'s `out`).
pub type AddI8Layer = I8Op<AddI8>;
/// A prepared int8 LayerNorm.
pub type LayerNormI8Layer<'m> = I8Op<LayerNormI8<'m>>;
/// A prepared int8 scatter-mean (the LiDAR p2v, the decoder's mask
/// pooling: input = the pooled tensor's parameters).
pub type MaskPoolI8 = I8Op<ScatterMeanI8>;
/// A prepared int8 sparse conv (int8: weights in kernel layout, in the
/// arena; kept in f32: the float model's weights, read in place).
pub type SparseConvI8Layer<'m> = I8Op<I8Kernel<SparseConvI8<'m>, SparseConvDq<'m>>>;

impl<'m> Conv2dI8Layer<'m> {
    /// An int8 layer.
    pub fn int8(kernel: Conv2dI8<'m>, output: QuantParams) -> Self {
        I8Op {
            kernel: I8Kernel::Int8(kernel),
            output,
        }
    }
    /// The validated sizes.
    pub fn dims(&self) -> Conv2dDims {
        match &self.kernel {
            I8Kernel::Int8(k) => k.dims(),
            I8Kernel::Float(f) => f.dims(),
        }
    }
}

impl<'m> LinearI8Layer<'m> {
    /// An int8 layer.
    pub fn int8(kernel: LinearI8<'m>, output: QuantParams) -> Self {
        I8Op {
            kernel: I8Kernel::Int8(kernel),
            output,
        }
    }
    /// `(c_in, c_out)`.
    pub fn dims(&self) -> (usize, usize) {
        match &self.kernel {
            I8Kernel::Int8(k) => (k.c_in(), k.c_out()),
            I8Kernel::Float(f) => (f.c_in(), f.c_out()),
        }
    }
}

impl MaskPoolI8 {
    /// Prepares the scatter-mean from the input's and the output's
    /// parameters.
    pub fn new(input: QuantParams, output: QuantParams) -> Result<Self> {
        Ok(I8Op {
            kernel: ScatterMeanI8::new(input, output)?,
            output,
        })
    }
}

/// A prepared int8 attention with the configuration and quant parameters
/// it was built from ([`AttentionI8::new`]`(&config, &quant)`; keep them
/// consistent: [`AttentionI8Layer::new`] does).
#[derive(Clone, Copy, Debug)]
pub struct AttentionI8Layer {
    /// The prepared kernel.
    pub kernel: I8Kernel<AttentionI8, AttentionDq>,
    /// `d_model`, heads, alpha.
    pub config: AttentionConfig,
    /// Whether it was prepared with mask parameters.
    pub has_mask: bool,
    /// Its output parameters.
    pub output: QuantParams,
}

impl AttentionI8Layer {
    /// Prepares the kernel and records its configuration.
    pub fn new(config: AttentionConfig, quant: &AttentionQuant) -> Result<Self> {
        let kernel = I8Kernel::Int8(AttentionI8::new(&config, quant)?);
        Ok(Self::with(kernel, config, quant))
    }

    /// The layer kept in f32 ([`AttentionDq`]).
    pub fn float(config: AttentionConfig, quant: &AttentionQuant) -> Result<Self> {
        let kernel = I8Kernel::Float(AttentionDq::new(config, *quant)?);
        Ok(Self::with(kernel, config, quant))
    }

    fn with(
        kernel: I8Kernel<AttentionI8, AttentionDq>,
        config: AttentionConfig,
        quant: &AttentionQuant,
    ) -> Self {
        AttentionI8Layer {
            kernel,
            config,
            has_mask: quant.mask.is_some(),
            output: quant.out,
        }
    }
}

impl OutParams<QuantParams> for AttentionI8Layer {
    fn out_params(&self) -> QuantParams {
        self.output
    }
}

/// Largest `D` of the int8 mask head: the accumulator bound
/// `D * 128 * 127 + 128 * 127 * D <= 2^31 - 1` (folded bias included).
pub const MASK_HEAD_I8_MAX_D: usize = (i32::MAX as usize) / (2 * 128 * 127);

/// Float description of the int8 mask head, for [`MaskHeadI8::prepare`].
#[derive(Clone, Copy, Debug)]
pub struct MaskHeadI8Config {
    /// Feature width `D` (`<=` [`MASK_HEAD_I8_MAX_D`]).
    pub d: usize,
    /// Queries `T`.
    pub t: usize,
    /// Parameters of the point features `Z`.
    pub points: QuantParams,
    /// Calibrated parameters of the queries `Q'` (the last decoder
    /// LayerNorm's output).
    pub queries: QuantParams,
    /// Parameters of the mask logits.
    pub output: QuantParams,
}

/// Appends the storage [`MaskHeadI8::prepare_in`] carves (`t` [`Requant`]s)
/// to `plan`, exactly.
pub const fn mask_head_i8_prepare_plan(plan: ArenaPlan, t: usize) -> ArenaPlan {
    plan.slice::<Requant>(t)
}

/// Exact scratch of the int8 [`Numerics::mask_logits`]: one frame of `t x d` i8
/// weights followed by `t` i32 folded biases.
pub const fn mask_logits_i8_scratch_bytes(t: usize, d: usize) -> usize {
    ArenaPlan::new()
        .frame(ArenaPlan::new().slice::<i8>(t * d).slice::<i32>(t))
        .bytes()
}

/// A prepared int8 mask head (the arithmetic: [`crate::graph::heads`]).
#[derive(Clone, Copy, Debug)]
pub struct MaskHeadI8<'m> {
    d: usize,
    t: usize,
    /// `zp_z`, folded into the bias at run time.
    zp_z: i32,
    /// `zp_q`, subtracted before the weight requantisation.
    zp_q: i32,
    /// Q0.31 `s_q / s_w = 127 / m`, in `[127/255, 127/128]`.
    rq_w: Requant,
    /// `t` copies of `s_z * s_w / s_out`, identity clamp.
    epilogue: EpilogueI8<'m>,
    output: QuantParams,
}

impl<'m> MaskHeadI8<'m> {
    /// One-time parameter math into `requant` (`t` entries).
    ///
    /// Errors: `OutOfRange` (`"mask_head.d"`) for `d >`
    /// [`MASK_HEAD_I8_MAX_D`]; `ShapeMismatch` (`"mask_head.requant"`);
    /// `InvalidParameter` / `OutOfRange` for bad parameters
    /// (`"mask_head.points"`, `".queries"`, `".output"`); the epilogue's.
    pub fn prepare(cfg: &MaskHeadI8Config, requant: &'m mut [Requant]) -> Result<Self> {
        if cfg.d > MASK_HEAD_I8_MAX_D {
            return Err(Error::OutOfRange {
                what: "mask_head.d",
                index: 0,
                value: cfg.d.min(i64::MAX as usize) as i64,
                min: 0,
                max: MASK_HEAD_I8_MAX_D as i64,
            });
        }
        check_len("mask_head.requant", cfg.t, requant.len())?;
        check_quant_params("mask_head.points", cfg.points)?;
        check_quant_params("mask_head.queries", cfg.queries)?;
        check_quant_params("mask_head.output", cfg.output)?;
        let zp_q = cfg.queries.zero_point;
        // m = max |q - zp_q| over q in [-128, 127]: in [128, 255].
        let m = (128 + zp_q).max(127 - zp_q);
        let s_w = cfg.queries.scale as f64 * m as f64 / 127.0;
        let rq_w = Requant::from_real(127.0 / m as f64)?;
        // One multiplier s_z * s_w / s_out for every query channel.
        let rq = Requant::from_real(cfg.points.scale as f64 * s_w / cfg.output.scale as f64)?;
        requant.fill(rq);
        let epilogue = EpilogueI8::new(requant, cfg.output.zero_point, None, ActI8::identity())?;
        Ok(MaskHeadI8 {
            d: cfg.d,
            t: cfg.t,
            zp_z: cfg.points.zero_point,
            zp_q,
            rq_w,
            epilogue,
            output: cfg.output,
        })
    }

    /// [`MaskHeadI8::prepare`] with the storage carved from `arena`
    /// ([`mask_head_i8_prepare_plan`]).
    pub fn prepare_in(cfg: &MaskHeadI8Config, arena: &mut Arena<'m>) -> Result<Self> {
        let requant = arena.alloc::<Requant>(cfg.t)?;
        Self::prepare(cfg, requant)
    }

    /// `(D, T)`.
    pub fn dims(&self) -> (usize, usize) {
        (self.d, self.t)
    }

    /// Output parameters of the logits.
    pub fn output(&self) -> QuantParams {
        self.output
    }

    /// The symmetric int8 weight of one query value (integer only):
    /// `clamp(requantize_i8(q - zp_q, 127 / m, 0), -127, 127)`.
    #[inline(always)]
    pub fn query_weight(&self, q: i8) -> i8 {
        // q - zp_q in [-255, 255] (Q.0); the result is at s_w.
        requantize_i8(q as i32 - self.zp_q, self.rq_w, 0).max(-127)
    }
}

impl OutParams<QuantParams> for MaskHeadI8<'_> {
    fn out_params(&self) -> QuantParams {
        self.output
    }
}

impl Numerics for I8Backend {
    const INT8: bool = true;
    type Elem = i8;
    type Params = QuantParams;
    type Conv2d<'m> = Conv2dI8Layer<'m>;
    type UpsampleAdd<'m> = UpsampleAddI8Layer;
    type Linear<'m> = LinearI8Layer<'m>;
    type Add<'m> = AddI8Layer;
    type LayerNorm<'m> = LayerNormI8Layer<'m>;
    type Attention<'m> = AttentionI8Layer;
    type MaskHead<'m> = MaskHeadI8<'m>;
    type ScatterMean<'m> = MaskPoolI8;
    type SparseConv<'m> = SparseConvI8Layer<'m>;
    type VoxelToPoint<'m> = I8Op<TrilinearI8>;
    type Sample<'m> = I8Op<BilinearQ8>;
    type Concat<'m> = I8Op<ConcatI8>;
    type Panoptic = PanopticI8;
    type Score = u16;

    fn conv2d_dims(layer: &Conv2dI8Layer<'_>) -> Conv2dDims {
        layer.dims()
    }
    fn linear_dims(layer: &LinearI8Layer<'_>) -> (usize, usize) {
        layer.dims()
    }
    fn layer_norm_channels(layer: &LayerNormI8Layer<'_>) -> usize {
        layer.kernel.channels()
    }
    fn attention_config(layer: &AttentionI8Layer) -> AttentionConfig {
        layer.config
    }
    fn attention_mask(layer: &AttentionI8Layer) -> Option<bool> {
        Some(layer.has_mask)
    }
    fn mask_head_dims(layer: &MaskHeadI8<'_>) -> (usize, usize) {
        layer.dims()
    }
    fn sparse_conv_dims(l: &SparseConvI8Layer<'_>) -> SparseConvDims {
        let (volume, c_in, c_out) = match &l.kernel {
            I8Kernel::Int8(k) => (k.volume(), k.c_in(), k.c_out()),
            I8Kernel::Float(f) => (f.volume(), f.c_in(), f.c_out()),
        };
        SparseConvDims {
            volume,
            c_in,
            c_out,
        }
    }

    fn attention_scratch_bytes(nk: usize, parts: usize) -> usize {
        attention_scratch_bytes(nk, parts)
    }
    fn mask_logits_scratch_bytes(t: usize, d: usize) -> usize {
        mask_logits_i8_scratch_bytes(t, d)
    }
    fn sparse_conv_scratch_bytes(c_in: usize, c_out: usize, parts: usize) -> usize {
        sparse_conv_i8_scratch_bytes(c_in, c_out, parts)
    }

    fn from_real(params: QuantParams, x: f32) -> i8 {
        params.quantize(x)
    }
    fn to_real(params: QuantParams, q: i8) -> f32 {
        params.dequantize(q)
    }
    /// int8 confidences are Q0.16 (`65535` ~ 1).
    fn confidence_real(c: u16) -> f32 {
        c as f32 / 65536.0
    }
    fn view<'t>(params: QuantParams, data: &'t [i8], shape: &'t [usize]) -> TensorView<'t> {
        TensorView::I8 {
            data,
            params,
            shape,
        }
    }

    fn conv2d<E: Executor>(
        exec: &E,
        layer: &Conv2dI8Layer<'_>,
        x: Conv2dIn<'_, i8>,
        out: &mut [i8],
    ) -> Result<()> {
        match &layer.kernel {
            I8Kernel::Int8(k) => k.run(exec, x.input, x.residual, out),
            I8Kernel::Float(f) => f.run(exec, x.input, x.residual, out),
        }
    }
    fn max_pool<E: Executor>(
        exec: &E,
        shape: &MaxPool2dShape,
        input: &[i8],
        out: &mut [i8],
    ) -> Result<()> {
        max_pool2d_i8(exec, shape, input, out)
    }
    fn upsample2x_add<E: Executor>(
        exec: &E,
        layer: &UpsampleAddI8Layer,
        x: UpsampleIn<'_, i8>,
        out: &mut [i8],
    ) -> Result<()> {
        upsample2x_add(exec, &layer.kernel, x.shape, x.coarse, x.lateral, out)
    }
    fn linear<E: Executor>(
        exec: &E,
        layer: &LinearI8Layer<'_>,
        x: LinearIn<'_, i8>,
        out: &mut [i8],
    ) -> Result<()> {
        match &layer.kernel {
            I8Kernel::Int8(k) => linear(exec, k, x.rows, x.x, x.residual, out),
            I8Kernel::Float(f) => linear(exec, f, x.rows, x.x, x.residual, out),
        }
    }
    fn add<E: Executor>(
        exec: &E,
        layer: &AddI8Layer,
        (a, b): (&[i8], &[i8]),
        out: &mut [i8],
    ) -> Result<()> {
        add_i8(exec, &layer.kernel, a, b, out)
    }
    fn layer_norm<E: Executor>(
        exec: &E,
        layer: &LayerNormI8Layer<'_>,
        x: RowsIn<'_, i8>,
        out: &mut [i8],
    ) -> Result<()> {
        layer_norm_i8(exec, &layer.kernel, x.rows, x.x, out)
    }
    fn attention<E: Executor>(
        exec: &E,
        layer: &AttentionI8Layer,
        x: &AttentionInputs<'_, i8>,
        out: &mut [i8],
        arena: &mut Arena<'_>,
    ) -> Result<()> {
        match &layer.kernel {
            I8Kernel::Int8(k) => attention(exec, k, x, out, arena),
            I8Kernel::Float(f) => attention(exec, f, x, out, arena),
        }
    }
    fn mask_logits<E: Executor>(
        exec: &E,
        layer: &MaskHeadI8<'_>,
        x: MaskLogitsIn<'_, i8>,
        out: &mut [i8],
        arena: &mut Arena<'_>,
    ) -> Result<()> {
        let (d, t, n) = (layer.d, layer.t, x.n);
        let (z, q) = (x.z, x.q);
        let td = checked_mul("mask_head.queries", t, d)?;
        check_len("mask_head.queries", td, q.len())?;
        check_len("linear.x", checked_mul("linear.x", n, d)?, z.len())?;
        check_len("linear.out", checked_mul("linear.out", n, t)?, out.len())?;
        let mut frame = arena.frame();
        let w = frame.alloc::<i8>(td)?;
        let bias = frame.alloc::<i32>(t)?;
        for (wv, &qv) in w.iter_mut().zip(q) {
            *wv = layer.query_weight(qv);
        }
        for (r, b) in bias.iter_mut().enumerate() {
            let row = w.get(r * d..(r + 1) * d).unwrap_or(&[]);
            // |sum| <= 127 D, |zp_z| <= 128: |b| <= 128 * 127 * D < 2^31
            // (D <= MASK_HEAD_I8_MAX_D, checked at prepare).
            let sum: i32 = row.iter().map(|&v| v as i32).sum();
            *b = -layer.zp_z * sum;
        }
        let lin = LinearI8::new(LinearI8Parts {
            c_in: d,
            c_out: t,
            weights: w,
            bias,
            epilogue: layer.epilogue,
        })?;
        linear(exec, &lin, n, z, None, out)
    }

    fn scatter_mean<E: Executor>(
        exec: &E,
        layer: &MaskPoolI8,
        x: ScatterMeanIn<'_, i8>,
        out: &mut [i8],
    ) -> Result<()> {
        scatter_mean(exec, &layer.kernel, x.map, x.x, x.channels, out)
    }
    fn sparse_conv<E: Executor>(
        exec: &E,
        layer: &SparseConvI8Layer<'_>,
        x: SparseConvIn<'_, i8>,
        out: &mut [i8],
        arena: &mut Arena<'_>,
    ) -> Result<()> {
        let (map, input, residual) = (x.map, x.input, x.residual);
        match &layer.kernel {
            I8Kernel::Int8(k) => sparse_conv_i8(exec, k, map, input, residual, out, arena),
            I8Kernel::Float(f) => sparse_conv_dq(exec, f, map, input, residual, out),
        }
    }
    fn v2p<E: Executor>(
        exec: &E,
        layer: &I8Op<TrilinearI8>,
        x: VoxelToPointIn<'_, i8>,
        out: &mut [i8],
    ) -> Result<()> {
        let (k, corners) = (&layer.kernel, x.q15_corners);
        trilinear_i8(exec, k, corners, x.voxels, x.n_voxels, x.channels, out)
    }
    fn sample<E: Executor>(
        exec: &E,
        layer: &I8Op<BilinearQ8>,
        x: SampleIn<'_, i8>,
        out: &mut [i8],
    ) -> Result<()> {
        bilinear_sample(exec, &layer.kernel, x.map, x.geom, x.positions, out)
    }
    fn concat<E: Executor>(
        exec: &E,
        layer: &I8Op<ConcatI8>,
        x: ConcatIn<'_, i8>,
        out: &mut [i8],
    ) -> Result<()> {
        concat(exec, &layer.kernel, x.rows, x.a, x.ca, x.b, x.cb, out)
    }
    fn posenc<E: Executor>(
        exec: &E,
        pe: &PosEnc<'_>,
        x: PosEncIn<'_, QuantParams>,
        out: &mut [i8],
    ) -> Result<()> {
        posenc_i8(exec, pe, x.centres, x.n, x.params, out)
    }
    fn panoptic_queries(
        p: &PanopticI8,
        x: ClassLogitsIn<'_, i8>,
        (class, score): (&mut [u16], &mut [u16]),
    ) -> Result<usize> {
        panoptic_queries_i8(p, x.logits, x.classes, class, score)
    }
    fn panoptic_points<E: Executor>(
        exec: &E,
        p: &PanopticI8,
        x: PanopticPointsIn<'_, i8, u16>,
        out: PanopticPoints<'_, u16>,
    ) -> Result<()> {
        panoptic_points_i8(exec, p, x, out)
    }
}
