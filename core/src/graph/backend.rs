//! The backend trait the whole network is generic over, its f32 and int8
//! implementations, and the observer hook.
//!
//! A graph function (for example [`image_encoder`](crate::graph::image::image_encoder))
//! is written once against [`Backend`]: it allocates activations of
//! [`Backend::Elem`] from the arena, calls one backend method per layer with
//! that layer's prepared parameters ([`Backend::Conv2d`], ...) and hands every
//! named output to an [`Observer`] as a [`TensorView`]. [`F32Backend`] runs
//! the f32 reference kernels, [`I8Backend`] the int8 kernels; both only
//! delegate (no arithmetic here), so both paths share the kernels'
//! partition-invariance and error bounds.
//!
//! Prepared layers carry a lifetime `'m` (the model blob / weight storage
//! they borrow) and are `Sync` so a weight view can be shared by executor
//! threads. int8 layers also carry their output [`QuantParams`], which is how
//! the graph turns an int8 buffer into a dequantisable [`TensorView`]
//! ([`Backend::view`]). Later components add methods the same way (linear,
//! sparse conv, attention, layer norm).

use crate::error::Result;
use crate::exec::Executor;
use crate::kernels::conv2d::{Conv2dDims, Conv2dF32, Conv2dI8};
use crate::kernels::pool::{max_pool2d_f32, max_pool2d_i8, MaxPool2dShape};
use crate::kernels::upsample::{upsample2x_add_f32, Upsample2xAddI8, Upsample2xShape};
use crate::quant::QuantParams;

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

/// The operations a network graph is written against.
pub trait Backend {
    /// Activation element (`f32` or `i8`).
    type Elem: bytemuck::Pod + Default + Send + Sync;
    /// What a layer output needs besides its data to be viewed (`()` for
    /// f32, [`QuantParams`] for int8).
    type Params: Copy;
    /// A prepared 2D convolution (weights, bias, fused residual and
    /// activation), bound to its input size.
    type Conv2d<'m>: Sync;
    /// A prepared FPN upsample-2x-add.
    type UpsampleAdd<'m>: Sync;

    /// Sizes of a prepared convolution (the graph checks them against the
    /// shape it expects before running).
    fn conv2d_dims(layer: &Self::Conv2d<'_>) -> Conv2dDims;
    /// Output parameters of a convolution.
    fn conv2d_params(layer: &Self::Conv2d<'_>) -> Self::Params;
    /// Output parameters of an upsample-add.
    fn upsample_params(layer: &Self::UpsampleAdd<'_>) -> Self::Params;
    /// A view of a tensor with the given output parameters.
    fn view<'t>(params: Self::Params, data: &'t [Self::Elem], shape: &'t [usize])
        -> TensorView<'t>;

    /// `out = act(conv(input) + bias [+ residual])`; errors of the kernel.
    fn conv2d(
        &self,
        layer: &Self::Conv2d<'_>,
        input: &[Self::Elem],
        residual: Option<&[Self::Elem]>,
        out: &mut [Self::Elem],
    ) -> Result<()>;
    /// Max-pool (int8: output parameters = input parameters).
    fn max_pool(
        &self,
        shape: &MaxPool2dShape,
        input: &[Self::Elem],
        out: &mut [Self::Elem],
    ) -> Result<()>;
    /// `out = lateral + upsample2x(coarse)`.
    fn upsample2x_add(
        &self,
        layer: &Self::UpsampleAdd<'_>,
        shape: &Upsample2xShape,
        coarse: &[Self::Elem],
        lateral: &[Self::Elem],
        out: &mut [Self::Elem],
    ) -> Result<()>;
}

/// The f32 reference backend over an executor.
#[derive(Clone, Copy, Debug)]
pub struct F32Backend<'e, E: Executor> {
    /// The executor every kernel splits its rows through.
    pub exec: &'e E,
}

impl<'e, E: Executor> F32Backend<'e, E> {
    /// A backend running on `exec`.
    pub fn new(exec: &'e E) -> Self {
        F32Backend { exec }
    }
}

/// The f32 upsample-add has no parameters.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct UpsampleAddF32;

impl<'e, E: Executor> Backend for F32Backend<'e, E> {
    type Elem = f32;
    type Params = ();
    type Conv2d<'m> = Conv2dF32<'m>;
    type UpsampleAdd<'m> = UpsampleAddF32;

    fn conv2d_dims(layer: &Conv2dF32<'_>) -> Conv2dDims {
        layer.dims()
    }
    fn conv2d_params(_layer: &Conv2dF32<'_>) {}
    fn upsample_params(_layer: &UpsampleAddF32) {}
    fn view<'t>(_params: (), data: &'t [f32], shape: &'t [usize]) -> TensorView<'t> {
        TensorView::F32 { data, shape }
    }

    fn conv2d(
        &self,
        layer: &Conv2dF32<'_>,
        input: &[f32],
        residual: Option<&[f32]>,
        out: &mut [f32],
    ) -> Result<()> {
        layer.run(self.exec, input, residual, out)
    }
    fn max_pool(&self, shape: &MaxPool2dShape, input: &[f32], out: &mut [f32]) -> Result<()> {
        max_pool2d_f32(self.exec, shape, input, out)
    }
    fn upsample2x_add(
        &self,
        _layer: &UpsampleAddF32,
        shape: &Upsample2xShape,
        coarse: &[f32],
        lateral: &[f32],
        out: &mut [f32],
    ) -> Result<()> {
        upsample2x_add_f32(self.exec, shape, coarse, lateral, out)
    }
}

/// The int8 backend over an executor.
#[derive(Clone, Copy, Debug)]
pub struct I8Backend<'e, E: Executor> {
    /// The executor every kernel splits its rows through.
    pub exec: &'e E,
}

impl<'e, E: Executor> I8Backend<'e, E> {
    /// A backend running on `exec`.
    pub fn new(exec: &'e E) -> Self {
        I8Backend { exec }
    }
}

/// A prepared int8 convolution with its output parameters (the `output`
/// given to [`Conv2dI8::prepare`]).
#[derive(Clone, Copy, Debug)]
pub struct Conv2dI8Layer<'m> {
    /// The prepared kernel.
    pub kernel: Conv2dI8<'m>,
    /// Its output parameters.
    pub output: QuantParams,
}

/// A prepared int8 upsample-add with its output parameters.
#[derive(Clone, Copy, Debug)]
pub struct UpsampleAddI8Layer {
    /// The prepared kernel.
    pub kernel: Upsample2xAddI8,
    /// Its output parameters.
    pub output: QuantParams,
}

impl<'e, E: Executor> Backend for I8Backend<'e, E> {
    type Elem = i8;
    type Params = QuantParams;
    type Conv2d<'m> = Conv2dI8Layer<'m>;
    type UpsampleAdd<'m> = UpsampleAddI8Layer;

    fn conv2d_dims(layer: &Conv2dI8Layer<'_>) -> Conv2dDims {
        layer.kernel.dims()
    }
    fn conv2d_params(layer: &Conv2dI8Layer<'_>) -> QuantParams {
        layer.output
    }
    fn upsample_params(layer: &UpsampleAddI8Layer) -> QuantParams {
        layer.output
    }
    fn view<'t>(params: QuantParams, data: &'t [i8], shape: &'t [usize]) -> TensorView<'t> {
        TensorView::I8 {
            data,
            params,
            shape,
        }
    }

    fn conv2d(
        &self,
        layer: &Conv2dI8Layer<'_>,
        input: &[i8],
        residual: Option<&[i8]>,
        out: &mut [i8],
    ) -> Result<()> {
        layer.kernel.run(self.exec, input, residual, out)
    }
    fn max_pool(&self, shape: &MaxPool2dShape, input: &[i8], out: &mut [i8]) -> Result<()> {
        max_pool2d_i8(self.exec, shape, input, out)
    }
    fn upsample2x_add(
        &self,
        layer: &UpsampleAddI8Layer,
        shape: &Upsample2xShape,
        coarse: &[i8],
        lateral: &[i8],
        out: &mut [i8],
    ) -> Result<()> {
        layer.kernel.run(self.exec, shape, coarse, lateral, out)
    }
}
