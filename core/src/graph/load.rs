//! Building prepared layers from a [`Model`], generic over the backend, so a
//! graph's loader is written once for f32 and int8 (as its forward is).
//!
//! [`Load`] is the loading half of a backend (the run half is
//! [`Numerics`]): kept apart because only building layers reads the model
//! format, and a forward never loads.
//!
//! A graph module's loader calls one [`Load`] method per layer with the
//! layer's name, sizes and the output parameters of the tensors feeding it
//! (`Self::Params`: `()` for f32, [`QuantParams`] for int8, taken from the
//! producer's prepared layer). The f32 loader only borrows the model's
//! tensors; the int8 loader borrows the int8 weights and derives every
//! multiplier once, into the arena.
//!
//! # Arena bytes of the int8 loaders (exact; the `*_load_plan` functions
//! of the graph modules replay them)
//! - linear: [`linear_i8_prepare_plan`] (`c_out` [`Requant`](crate::fixedpoint::Requant) + `c_out` i32);
//! - conv2d: [`conv2d_i8_prepare_plan`] (`c_out` [`Requant`](crate::fixedpoint::Requant));
//! - LayerNorm: `C` [`LayerNormChannelI8`];
//! - mask head: `T` [`Requant`](crate::fixedpoint::Requant)s ([`mask_head_load_plan`]);
//! - sparse conv: the transposed weights, then for int8 the kernel's
//!   requant ([`sparse_conv_load_plan`]);
//! - add, upsample-add, attention, scatter-mean, v2p, sampling, concat:
//!   nothing (their parameters are by value).
//!
//! f32 loaders take no arena bytes. Tensor names follow [`crate::model`].

use crate::arena::{Arena, ArenaPlan};
use crate::error::{checked_mul, Error, Result};
use crate::fixedpoint::{sat_i8, Activation, QuantParams};
use crate::graph::backend::{
    mask_head_i8_prepare_plan, AddF32, AttentionI8Layer, Conv2dI8Layer, F32Backend, I8Backend,
    I8Kernel, I8Op, LinearI8Layer, MaskHeadF32, MaskHeadI8, MaskHeadI8Config, MaskPoolI8, NoParams,
    Numerics, SparseConvDims, SparseConvI8Layer, UpsampleAddF32,
};
use crate::kernels::add::AddI8;
use crate::kernels::attention::{AttentionConfig, AttentionQuant};
use crate::kernels::bilinear::BilinearQ8;
use crate::kernels::concat::ConcatI8;
use crate::kernels::conv2d::{
    conv2d_i8_prepare_plan, Conv2dF32, Conv2dI8, Conv2dI8Config, Conv2dShape,
};
use crate::kernels::dq::DqIo;
use crate::kernels::epilogue::{ActI8, I8LayerConfig};
use crate::kernels::layer_norm::{LayerNormChannelI8, LayerNormF32, LayerNormI8};
use crate::kernels::linear::{linear_i8_prepare_plan, LinearF32, LinearI8, LinearI8Config};
use crate::kernels::panoptic::PanopticI8;
use crate::kernels::sparse::conv::{
    sparse_conv_i8_prepare_plan, SparseConvF32, SparseConvI8, SparseConvI8Config,
};
use crate::kernels::sparse::conv_dq::SparseConvDq;
use crate::kernels::trilinear::TrilinearI8;
use crate::kernels::upsample::Upsample2xAddI8;
use crate::model::{join, Model, Precision};

/// LayerNorm epsilon of every LayerNorm of the network (PyTorch's default).
pub const LAYER_NORM_EPS: f32 = 1e-5;

/// Appends the int8 arena bytes of one linear layer's load to `plan`.
pub const fn linear_load_plan(plan: ArenaPlan, c_out: usize) -> ArenaPlan {
    linear_i8_prepare_plan(plan, c_out)
}

/// Appends the int8 arena bytes of one conv2d layer's load to `plan`.
pub const fn conv2d_load_plan(plan: ArenaPlan, c_out: usize) -> ArenaPlan {
    conv2d_i8_prepare_plan(plan, c_out)
}

/// Appends the int8 arena bytes of one LayerNorm's load to `plan`.
pub const fn layer_norm_load_plan(plan: ArenaPlan, channels: usize) -> ArenaPlan {
    plan.slice::<LayerNormChannelI8>(channels)
}

/// The clamp for Identity / ReLU (the only activations fused into linear
/// and conv layers of this network; GELU / sigmoid run as LUT kernels
/// elsewhere): `InvalidParameter` for any other.
pub fn clamp_act(what: &'static str, act: Activation, out: QuantParams) -> Result<ActI8<'static>> {
    match act {
        Activation::Identity => Ok(ActI8::identity()),
        Activation::Relu => Ok(ActI8::relu(sat_i8(out.zero_point))),
        _ => Err(Error::InvalidParameter {
            what,
            reason: "only identity and relu are fused into loaded layers",
        }),
    }
}

/// Appends the arena bytes [`Load::mask_head`] takes to `plan`
/// (`int8`: `t` [`Requant`](crate::fixedpoint::Requant)s; f32: nothing), exactly.
pub const fn mask_head_load_plan(plan: ArenaPlan, t: usize, int8: bool) -> ArenaPlan {
    if int8 {
        mask_head_i8_prepare_plan(plan, t)
    } else {
        plan
    }
}

/// Appends the arena bytes of one sparse conv load to `plan`: the
/// transposed weights (f32 or i8), then for int8 the kernel's requant.
pub const fn sparse_conv_load_plan(plan: ArenaPlan, d: SparseConvDims, int8: bool) -> ArenaPlan {
    let n = d.volume * d.c_out * d.c_in;
    if int8 {
        sparse_conv_i8_prepare_plan(plan.slice::<i8>(n), d.c_out)
    } else {
        plan.slice::<f32>(n)
    }
}

/// Building prepared layers of one backend from a [`Model`] (and the
/// other one-time preparation, e.g. panoptic inference's): the Prepare
/// half of a backend, whose Eval half is [`Numerics`].
pub trait Load: Numerics {
    /// The model precision this backend loads.
    const PRECISION: Precision;

    /// Parameters of graph input / free tensor `tensor` (f32: `()`; int8:
    /// `{tensor}.qparams`).
    fn tensor_params(m: &Model<'_>, tensor: &str) -> Result<Self::Params>;

    /// Linear layer with weights `{name}.*` (`{name}.weight` `[c_out,
    /// c_in]`, `{name}.bias` when `bias`) whose output is the tensor
    /// `out_name` (int8: output parameters `{out_name}.qparams`), so two
    /// layers can write one tensor at one scale (both halves of the LiDAR
    /// fusion merge); fed by a tensor with `input` parameters, optionally
    /// fusing a residual with `residual` parameters.
    #[allow(clippy::too_many_arguments)]
    fn linear_as<'m>(
        m: &Model<'m>,
        arena: &mut Arena<'m>,
        name: &str,
        out_name: &str,
        dims: (usize, usize),
        bias: bool,
        input: Self::Params,
        residual: Option<Self::Params>,
        act: Activation,
    ) -> Result<Self::Linear<'m>>;

    /// [`Load::linear_as`] writing its own tensor `name`.
    #[allow(clippy::too_many_arguments)]
    fn linear<'m>(
        m: &Model<'m>,
        arena: &mut Arena<'m>,
        name: &str,
        dims: (usize, usize),
        bias: bool,
        input: Self::Params,
        residual: Option<Self::Params>,
        act: Activation,
    ) -> Result<Self::Linear<'m>> {
        Self::linear_as(m, arena, name, name, dims, bias, input, residual, act)
    }

    /// 2D convolution `name` with `shape` (`{name}.weight` `[c_out, k, k,
    /// c_in]`, `{name}.bias`).
    fn conv2d<'m>(
        m: &Model<'m>,
        arena: &mut Arena<'m>,
        name: &str,
        shape: Conv2dShape,
        input: Self::Params,
        residual: Option<Self::Params>,
        act: Activation,
    ) -> Result<Self::Conv2d<'m>>;

    /// FPN upsample-add with output `name`.
    fn upsample_add<'m>(
        m: &Model<'m>,
        name: &str,
        coarse: Self::Params,
        lateral: Self::Params,
    ) -> Result<Self::UpsampleAdd<'m>>;

    /// Element-wise add with output `name` (no tensors besides int8
    /// `{name}.qparams`).
    fn add<'m>(
        m: &Model<'m>,
        name: &str,
        a: Self::Params,
        b: Self::Params,
        act: Activation,
    ) -> Result<Self::Add<'m>>;

    /// LayerNorm `name` over `channels` (`{name}.weight`, `{name}.bias`).
    fn layer_norm<'m>(
        m: &Model<'m>,
        arena: &mut Arena<'m>,
        name: &str,
        channels: usize,
        input: Self::Params,
    ) -> Result<Self::LayerNorm<'m>>;

    /// Attention with output `name`; with `mask`, the soft-mask term with
    /// its learned `{name}.alpha`.
    #[allow(clippy::too_many_arguments)]
    fn attention<'m>(
        m: &Model<'m>,
        name: &str,
        dims: (usize, usize),
        q: Self::Params,
        ke: Self::Params,
        v: Self::Params,
        mask: Option<Self::Params>,
    ) -> Result<Self::Attention<'m>>;

    /// Mask head with output `name` (the mask logits, int8:
    /// `{name}.qparams`) for `(d, t)`, fed by point features with `points`
    /// parameters and queries with `queries` parameters.
    fn mask_head<'m>(
        m: &Model<'m>,
        arena: &mut Arena<'m>,
        name: &str,
        dims: (usize, usize),
        points: Self::Params,
        queries: Self::Params,
    ) -> Result<Self::MaskHead<'m>>;

    /// Scatter-mean (p2v, mask pooling) with output `name` of rows with
    /// `input` parameters.
    fn scatter_mean<'m>(
        m: &Model<'m>,
        name: &str,
        input: Self::Params,
    ) -> Result<Self::ScatterMean<'m>>;

    /// Sparse conv `name` (`{name}.weight` `[c_out, K, c_in]`,
    /// `{name}.bias` `[c_out]`; int8 also `{name}.weight_scale` and the
    /// output `{name}.qparams`), transposed into the arena
    /// ([`sparse_conv_load_plan`]; the layouts: [`crate::graph::lidar`]).
    fn sparse_conv<'m>(
        m: &Model<'m>,
        arena: &mut Arena<'m>,
        name: &str,
        dims: SparseConvDims,
        input: Self::Params,
        residual: Option<Self::Params>,
        act: Activation,
    ) -> Result<Self::SparseConv<'m>>;

    /// v2p with output `name`.
    fn v2p<'m>(m: &Model<'m>, name: &str, input: Self::Params) -> Result<Self::VoxelToPoint<'m>>;

    /// Bilinear sampling writing tensor `name` from a map with `input`
    /// parameters.
    fn sample<'m>(m: &Model<'m>, name: &str, input: Self::Params) -> Result<Self::Sample<'m>>;

    /// Concat with output `name`.
    fn concat<'m>(
        m: &Model<'m>,
        name: &str,
        a: Self::Params,
        b: Self::Params,
    ) -> Result<Self::Concat<'m>>;

    /// The learned `rows x cols` tensor `name` with its parameters (f32:
    /// f32 `[rows, cols]`; int8: int8 `[rows, cols]` and `{name}.qparams`).
    fn embedding<'m>(
        m: &Model<'m>,
        name: &str,
        rows: usize,
        cols: usize,
    ) -> Result<(&'m [Self::Elem], Self::Params)>;

    /// Panoptic inference from the class / mask logit parameters and the
    /// score threshold.
    fn panoptic(class: Self::Params, mask: Self::Params, threshold: f32) -> Result<Self::Panoptic>;
}

fn alpha(m: &Model<'_>, name: &str, masked: bool) -> Result<f32> {
    if !masked {
        return Ok(0.0);
    }
    let a = m.f32(&join(name, "alpha")?, &[1])?;
    Ok(a.first().copied().unwrap_or(0.0))
}

/// Transposes a sparse conv's stored `[c_out][K][c_in]` into the kernel's
/// `[K][c_out][c_in]` (lengths checked by the caller: both `K * c_out *
/// c_in`).
fn transpose_sparse<T: Copy>(src: &[T], dst: &mut [T], d: SparseConvDims) {
    let (k, ci, co) = (d.volume, d.c_in, d.c_out);
    for o in 0..co {
        for kk in 0..k {
            let s = (o * k + kk) * ci;
            let t = (kk * co + o) * ci;
            if let (Some(a), Some(b)) = (src.get(s..s + ci), dst.get_mut(t..t + ci)) {
                b.copy_from_slice(a);
            }
        }
    }
}

fn sparse_len(d: SparseConvDims) -> Result<usize> {
    let what = "sparse_conv.weights";
    checked_mul(what, checked_mul(what, d.volume, d.c_out)?, d.c_in)
}

/// The f32 tensors `{name}.weight` of `shape` and `{name}.bias` `[c_out]`.
fn weight_bias<'m>(
    m: &Model<'m>,
    name: &str,
    shape: &[usize],
    c_out: usize,
) -> Result<(&'m [f32], &'m [f32])> {
    Ok((
        m.f32(&join(name, "weight")?, shape)?,
        m.f32(&join(name, "bias")?, &[c_out])?,
    ))
}

impl Load for F32Backend {
    const PRECISION: Precision = Precision::F32;

    fn tensor_params(_m: &Model<'_>, _tensor: &str) -> Result<()> {
        Ok(())
    }

    fn linear_as<'m>(
        m: &Model<'m>,
        _arena: &mut Arena<'m>,
        name: &str,
        _out_name: &str,
        (c_in, c_out): (usize, usize),
        bias: bool,
        _input: (),
        _residual: Option<()>,
        act: Activation,
    ) -> Result<LinearF32<'m>> {
        let w = m.f32(&join(name, "weight")?, &[c_out, c_in])?;
        let b = if bias {
            Some(m.f32(&join(name, "bias")?, &[c_out])?)
        } else {
            None
        };
        LinearF32::new(c_in, c_out, w, b, act)
    }

    fn conv2d<'m>(
        m: &Model<'m>,
        _arena: &mut Arena<'m>,
        name: &str,
        shape: Conv2dShape,
        _input: (),
        _residual: Option<()>,
        act: Activation,
    ) -> Result<Conv2dF32<'m>> {
        let (k, ci, co) = (shape.k, shape.c_in, shape.c_out);
        let (w, b) = weight_bias(m, name, &[co, k, k, ci], co)?;
        Conv2dF32::new(shape, w, Some(b), act)
    }

    fn upsample_add<'m>(_m: &Model<'m>, _name: &str, _c: (), _l: ()) -> Result<UpsampleAddF32> {
        Ok(UpsampleAddF32)
    }

    fn add<'m>(_m: &Model<'m>, _name: &str, _a: (), _b: (), act: Activation) -> Result<AddF32> {
        Ok(AddF32 { act })
    }

    fn layer_norm<'m>(
        m: &Model<'m>,
        _arena: &mut Arena<'m>,
        name: &str,
        channels: usize,
        _input: (),
    ) -> Result<LayerNormF32<'m>> {
        let (g, b) = weight_bias(m, name, &[channels], channels)?;
        LayerNormF32::new(g, b, LAYER_NORM_EPS)
    }

    fn attention<'m>(
        m: &Model<'m>,
        name: &str,
        (d_model, heads): (usize, usize),
        _q: (),
        _ke: (),
        _v: (),
        mask: Option<()>,
    ) -> Result<AttentionConfig> {
        let cfg = AttentionConfig {
            d_model,
            heads,
            alpha: alpha(m, name, mask.is_some())?,
        };
        cfg.head_dim()?;
        Ok(cfg)
    }

    fn mask_head<'m>(
        _m: &Model<'m>,
        _arena: &mut Arena<'m>,
        _name: &str,
        (d, t): (usize, usize),
        _points: (),
        _queries: (),
    ) -> Result<MaskHeadF32> {
        Ok(MaskHeadF32 { d, t })
    }

    fn scatter_mean<'m>(_m: &Model<'m>, _name: &str, _input: ()) -> Result<NoParams> {
        Ok(NoParams)
    }

    fn sparse_conv<'m>(
        m: &Model<'m>,
        arena: &mut Arena<'m>,
        name: &str,
        d: SparseConvDims,
        _input: (),
        _residual: Option<()>,
        act: Activation,
    ) -> Result<SparseConvF32<'m>> {
        let (w, b) = weight_bias(m, name, &[d.c_out, d.volume, d.c_in], d.c_out)?;
        let t = arena.alloc::<f32>(sparse_len(d)?)?;
        transpose_sparse(w, t, d);
        SparseConvF32::new(d.volume, d.c_in, d.c_out, t, b, act)
    }

    fn v2p<'m>(_m: &Model<'m>, _name: &str, _input: ()) -> Result<NoParams> {
        Ok(NoParams)
    }

    fn sample<'m>(_m: &Model<'m>, _name: &str, _input: ()) -> Result<NoParams> {
        Ok(NoParams)
    }

    fn concat<'m>(_m: &Model<'m>, _name: &str, _a: (), _b: ()) -> Result<NoParams> {
        Ok(NoParams)
    }

    fn embedding<'m>(
        m: &Model<'m>,
        name: &str,
        rows: usize,
        cols: usize,
    ) -> Result<(&'m [f32], ())> {
        Ok((m.f32(name, &[rows, cols])?, ()))
    }

    fn panoptic(_class: (), _mask: (), threshold: f32) -> Result<f32> {
        Ok(threshold)
    }
}

/// An int8 layer prepared by value from its output `{name}.qparams`.
fn i8_op<K>(
    m: &Model<'_>,
    name: &str,
    prepare: impl FnOnce(QuantParams) -> Result<K>,
) -> Result<I8Op<K>> {
    let output = m.qparams(name)?;
    Ok(I8Op {
        kernel: prepare(output)?,
        output,
    })
}

impl Load for I8Backend {
    const PRECISION: Precision = Precision::Int8;

    fn tensor_params(m: &Model<'_>, tensor: &str) -> Result<QuantParams> {
        m.qparams(tensor)
    }

    fn linear_as<'m>(
        m: &Model<'m>,
        arena: &mut Arena<'m>,
        name: &str,
        out_name: &str,
        (c_in, c_out): (usize, usize),
        bias: bool,
        input: QuantParams,
        residual: Option<QuantParams>,
        act: Activation,
    ) -> Result<LinearI8Layer<'m>> {
        if m.keeps_float(name)? {
            let output = m.qparams(out_name)?;
            let layer = <F32Backend as Load>::linear(
                m,
                arena,
                name,
                (c_in, c_out),
                bias,
                (),
                residual.map(|_| ()),
                act,
            )?;
            let io = DqIo::new(input, residual, output)?;
            return Ok(I8Op {
                kernel: I8Kernel::Float(layer.keep_float(io)),
                output,
            });
        }
        let weights = m.i8(&join(name, "weight")?, &[c_out, c_in])?;
        let weight_scales = m.f32(&join(name, "weight_scale")?, &[c_out])?;
        let bias = if bias {
            Some(m.bias_i32(&join(name, "bias")?, c_out, input.scale)?)
        } else {
            None
        };
        let output = m.qparams(out_name)?;
        let cfg = LinearI8Config {
            c_in,
            c_out,
            layer: I8LayerConfig {
                weights,
                weight_scales,
                bias,
                input,
                output,
                residual,
                act: clamp_act("linear.act", act, output)?,
            },
        };
        Ok(LinearI8Layer::int8(
            LinearI8::prepare_in(&cfg, arena)?,
            output,
        ))
    }

    fn conv2d<'m>(
        m: &Model<'m>,
        arena: &mut Arena<'m>,
        name: &str,
        shape: Conv2dShape,
        input: QuantParams,
        residual: Option<QuantParams>,
        act: Activation,
    ) -> Result<Conv2dI8Layer<'m>> {
        if m.keeps_float(name)? {
            let output = m.qparams(name)?;
            let layer =
                <F32Backend as Load>::conv2d(m, arena, name, shape, (), residual.map(|_| ()), act)?;
            let io = DqIo::new(input, residual, output)?;
            return Ok(I8Op {
                kernel: I8Kernel::Float(layer.keep_float(io)),
                output,
            });
        }
        let (k, ci, co) = (shape.k, shape.c_in, shape.c_out);
        let weights = m.i8(&join(name, "weight")?, &[co, k, k, ci])?;
        let weight_scales = m.f32(&join(name, "weight_scale")?, &[co])?;
        let bias = m.bias_i32(&join(name, "bias")?, co, input.scale)?;
        let output = m.qparams(name)?;
        let cfg = Conv2dI8Config {
            shape,
            layer: I8LayerConfig {
                weights,
                weight_scales,
                bias: Some(bias),
                input,
                output,
                residual,
                act: clamp_act("conv2d.act", act, output)?,
            },
        };
        Ok(Conv2dI8Layer::int8(
            Conv2dI8::prepare_in(&cfg, arena)?,
            output,
        ))
    }

    fn upsample_add<'m>(
        m: &Model<'m>,
        name: &str,
        coarse: QuantParams,
        lateral: QuantParams,
    ) -> Result<I8Op<Upsample2xAddI8>> {
        i8_op(m, name, |out| {
            Upsample2xAddI8::prepare(coarse, lateral, out)
        })
    }

    fn add<'m>(
        m: &Model<'m>,
        name: &str,
        a: QuantParams,
        b: QuantParams,
        act: Activation,
    ) -> Result<I8Op<AddI8>> {
        i8_op(m, name, |out| AddI8::prepare(a, b, out, act))
    }

    fn layer_norm<'m>(
        m: &Model<'m>,
        arena: &mut Arena<'m>,
        name: &str,
        channels: usize,
        input: QuantParams,
    ) -> Result<I8Op<LayerNormI8<'m>>> {
        let (g, b) = weight_bias(m, name, &[channels], channels)?;
        let output = m.qparams(name)?;
        let storage = arena.alloc::<LayerNormChannelI8>(channels)?;
        let kernel = LayerNormI8::prepare(g, b, LAYER_NORM_EPS, input, output, storage)?;
        Ok(I8Op { kernel, output })
    }

    fn attention<'m>(
        m: &Model<'m>,
        name: &str,
        (d_model, heads): (usize, usize),
        q: QuantParams,
        ke: QuantParams,
        v: QuantParams,
        mask: Option<QuantParams>,
    ) -> Result<AttentionI8Layer> {
        let config = AttentionConfig {
            d_model,
            heads,
            alpha: alpha(m, name, mask.is_some())?,
        };
        let quant = AttentionQuant {
            q,
            ke,
            v,
            mask,
            out: m.qparams(name)?,
        };
        if m.keeps_float(name)? {
            AttentionI8Layer::float(config, &quant)
        } else {
            AttentionI8Layer::new(config, &quant)
        }
    }

    fn mask_head<'m>(
        m: &Model<'m>,
        arena: &mut Arena<'m>,
        name: &str,
        (d, t): (usize, usize),
        points: QuantParams,
        queries: QuantParams,
    ) -> Result<MaskHeadI8<'m>> {
        let cfg = MaskHeadI8Config {
            d,
            t,
            points,
            queries,
            output: m.qparams(name)?,
        };
        MaskHeadI8::prepare_in(&cfg, arena)
    }

    fn scatter_mean<'m>(m: &Model<'m>, name: &str, input: QuantParams) -> Result<MaskPoolI8> {
        MaskPoolI8::new(input, m.qparams(name)?)
    }

    fn sparse_conv<'m>(
        m: &Model<'m>,
        arena: &mut Arena<'m>,
        name: &str,
        d: SparseConvDims,
        input: QuantParams,
        residual: Option<QuantParams>,
        act: Activation,
    ) -> Result<SparseConvI8Layer<'m>> {
        let shape = [d.c_out, d.volume, d.c_in];
        if m.keeps_float(name)? {
            let output = m.qparams(name)?;
            let (w, b) = weight_bias(m, name, &shape, d.c_out)?;
            let io = DqIo::new(input, residual, output)?;
            let f = SparseConvDq::new(d.volume, d.c_in, d.c_out, w, b, act, io)?;
            return Ok(I8Op {
                kernel: I8Kernel::Float(f),
                output,
            });
        }
        let w = m.i8(&join(name, "weight")?, &shape)?;
        let weight_scales = m.f32(&join(name, "weight_scale")?, &[d.c_out])?;
        let bias = m.bias_i32(&join(name, "bias")?, d.c_out, input.scale)?;
        let output = m.qparams(name)?;
        let t = arena.alloc::<i8>(sparse_len(d)?)?;
        transpose_sparse(w, t, d);
        let weights: &'m [i8] = t;
        let cfg = SparseConvI8Config {
            volume: d.volume,
            c_in: d.c_in,
            c_out: d.c_out,
            layer: I8LayerConfig {
                weights,
                weight_scales,
                bias: Some(bias),
                input,
                output,
                residual,
                act: clamp_act("lidar.act", act, output)?,
            },
        };
        Ok(I8Op {
            kernel: I8Kernel::Int8(SparseConvI8::prepare_in(&cfg, arena)?),
            output,
        })
    }

    fn v2p<'m>(m: &Model<'m>, name: &str, input: QuantParams) -> Result<I8Op<TrilinearI8>> {
        i8_op(m, name, |out| TrilinearI8::new(input, out))
    }

    fn sample<'m>(m: &Model<'m>, name: &str, input: QuantParams) -> Result<I8Op<BilinearQ8>> {
        i8_op(m, name, |out| BilinearQ8::new(input, out))
    }

    fn concat<'m>(
        m: &Model<'m>,
        name: &str,
        a: QuantParams,
        b: QuantParams,
    ) -> Result<I8Op<ConcatI8>> {
        i8_op(m, name, |out| ConcatI8::prepare(a, b, out))
    }

    fn embedding<'m>(
        m: &Model<'m>,
        name: &str,
        rows: usize,
        cols: usize,
    ) -> Result<(&'m [i8], QuantParams)> {
        Ok((m.i8(name, &[rows, cols])?, m.qparams(name)?))
    }

    fn panoptic(class: QuantParams, mask: QuantParams, threshold: f32) -> Result<PanopticI8> {
        PanopticI8::prepare(class, mask, threshold)
    }
}
