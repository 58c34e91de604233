//! The `Model` view of a network's weights: a config, a precision, and a
//! source of named tensors.
//!
//! The engine's loaders ask a [`TensorSource`] for every tensor by its
//! stable dotted name (PyTorch style, `decoder.block0.ffn1.fc1.weight`),
//! stating the element type and shape they expect ([`TensorWant`]); the
//! [`Model`] wrapper checks what comes back and turns every problem into
//! [`Error::Tensor`] naming the tensor. A model blob (zero-copy over an
//! `include_bytes!`) and a std-side map of vectors are both sources; so is a
//! recorder that lists what a loader asks for (that is how the seeded
//! initialiser and the quantiser learn the full tensor list, from the
//! loader itself).
//!
//! The model blob ([`blob`], `docs/model-blob.md`) is the firmware form:
//! [`Model::from_bytes`] checks it and serves its tensors zero-copy; it
//! also checks each tensor's stored shape against the loader's
//! ([`TensorProblem::WrongShape`]).
//!
//! # Naming
//! Float models (`Precision::F32`):
//! - `{layer}.weight`: linear `[c_out, c_in]`, conv2d `[c_out, kh, kw,
//!   c_in]`, sparse conv `[c_out, k^3, c_in]`; LayerNorm gamma `[C]`;
//! - `{layer}.bias`: `[c_out]` (LayerNorm beta `[C]`);
//! - `{layer}.alpha`: `[1]`, the soft-mask weight of a masked attention;
//! - learned embeddings under their own names (`decoder.queries`);
//! - the positional-encoding frequencies `decoder.posenc.fourier` `[D/4, 3]`
//!   and `decoder.posenc.depth` `[D/4]` (cycles per metre).
//!
//! int8 models (`Precision::Int8`), for every layer with weights:
//! - `{layer}.weight`: int8, same shape, symmetric per output channel in
//!   `[-127, 127]`; `{layer}.weight_scale`: f32 `[c_out]`;
//! - `{layer}.bias`: i32 `[c_out]` at scale `s_in * s_w[c]`, with `s_in` the
//!   scale of the layer's input tensor ([`TensorWant::input_scale`] says
//!   which when the loader asks);
//! - LayerNorm gamma / beta, attention alpha and the positional-encoding
//!   frequencies stay f32 (their integer parameters, if any, are derived at
//!   load);
//! - `{tensor}.qparams`: f32 `[scale, zero_point]` for every named layer
//!   output and every graph input (`input.points`, ...).
//!
//! Mixed precision: a layer (linear, conv2d, sparse conv, attention) of an
//! int8 model is kept in f32 when the model holds `{layer}.float`, f32
//! `[1]` = `1.0` ([`Model::keeps_float`]). Its tensors are then the float
//! model's (`{layer}.weight` and `{layer}.bias` f32, no `weight_scale`),
//! while `{layer}.qparams` stays: the layer reads and writes int8
//! activations like its int8 twin (see [`crate::kernels::dq`]).

pub mod blob;

use core::fmt;

pub use blob::{AlignedBlob, BlobProblem, BlobSource, BlobTensor};
// Defined with the error type (which names them) so that `error` imports
// nothing of the crate but the leaf `dtype`; re-exported where they belong.
pub use crate::dtype::DType;
pub use crate::error::{TensorName, TensorProblem, TENSOR_NAME_MAX};

use crate::config::Config;
use crate::error::{Error, Result};
use crate::fixedpoint::QuantParams;

/// The arithmetic a model runs in.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Precision {
    /// The float reference.
    F32,
    /// int8 weights and activations.
    Int8,
}

/// A borrowed tensor's data.
#[derive(Clone, Copy, Debug)]
pub enum TensorData<'m> {
    /// f32 values.
    F32(&'m [f32]),
    /// int8 values.
    I8(&'m [i8]),
    /// int32 values.
    I32(&'m [i32]),
}

impl TensorData<'_> {
    /// The element type.
    pub fn dtype(&self) -> DType {
        match self {
            TensorData::F32(_) => DType::F32,
            TensorData::I8(_) => DType::I8,
            TensorData::I32(_) => DType::I32,
        }
    }

    /// Number of elements.
    pub fn len(&self) -> usize {
        match self {
            TensorData::F32(x) => x.len(),
            TensorData::I8(x) => x.len(),
            TensorData::I32(x) => x.len(),
        }
    }

    /// Whether it holds no elements.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

/// What a loader asks for: a name, an element type, a shape, and for an
/// int8 bias the scale of the layer input it is quantised against.
#[derive(Clone, Copy, Debug)]
pub struct TensorWant<'a> {
    /// The dotted tensor name.
    pub name: &'a str,
    /// Expected element type.
    pub dtype: DType,
    /// Expected shape (row-major; the element count is its product).
    pub shape: &'a [usize],
    /// int8 biases only: `s_in` of `bias[c] = round(b[c] / (s_in s_w[c]))`
    /// (a quantiser uses it; a blob reader may ignore it).
    pub input_scale: Option<f32>,
}

impl TensorWant<'_> {
    /// `shape`'s element count (saturating).
    pub fn len(&self) -> usize {
        self.shape.iter().fold(1usize, |a, &d| a.saturating_mul(d))
    }

    /// Whether the shape has no elements.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

/// Anything that serves named tensors (a model blob, a std map, a
/// recorder). Returns `None` when it has no tensor of that name; the
/// [`Model`] checks dtype and length of what it returns.
pub trait TensorSource {
    /// The tensor `want.name`.
    fn tensor(&self, want: &TensorWant<'_>) -> Option<TensorData<'_>>;
}

/// An element type a tensor is stored in, and its slice in [`TensorData`].
trait Stored: Sized + 'static {
    /// Its [`DType`].
    const DTYPE: DType;
    /// The slice, when `t` holds this type.
    fn pick(t: TensorData<'_>) -> Option<&[Self]>;
}

macro_rules! stored {
    ($t:ty, $v:ident) => {
        impl Stored for $t {
            const DTYPE: DType = DType::$v;
            fn pick(t: TensorData<'_>) -> Option<&[$t]> {
                match t {
                    TensorData::$v(x) => Some(x),
                    _ => None,
                }
            }
        }
    };
}

stored!(f32, F32);
stored!(i8, I8);
stored!(i32, I32);

/// Where a [`Model`]'s tensors come from.
// The blob variant carries its Config (~300 bytes); without alloc it
// cannot be boxed, and a Model already holds a Config of that size.
#[allow(clippy::large_enum_variant)]
#[derive(Clone, Copy)]
enum Source<'m> {
    /// Any source the caller keeps alive.
    Dyn(&'m dyn TensorSource),
    /// A checked model blob, held by value.
    Blob(BlobSource<'m>),
}

/// A config, a precision and the tensors: what `Engine::new` loads.
#[derive(Clone, Copy)]
pub struct Model<'m> {
    config: Config,
    precision: Precision,
    source: Source<'m>,
}

impl fmt::Debug for Model<'_> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Model")
            .field("config", &self.config.name)
            .field("precision", &self.precision)
            .finish()
    }
}

impl<'m> Model<'m> {
    /// A model over `source`; the config is validated.
    pub fn new(config: Config, precision: Precision, source: &'m dyn TensorSource) -> Result<Self> {
        config.validate()?;
        Ok(Model {
            config,
            precision,
            source: Source::Dyn(source),
        })
    }

    /// The model stored in the blob `bytes` (which must be 16-aligned):
    /// [`BlobSource::parse`] checks it whole, then the model serves its
    /// tensors zero-copy from `bytes`, with the blob's config and
    /// precision. Errors: [`Error::Blob`] for a malformed blob (each
    /// problem its own [`BlobProblem`]), `Misaligned`, and the config's
    /// validation error.
    pub fn from_bytes(bytes: &'m [u8]) -> Result<Self> {
        Self::from_blob(BlobSource::parse(bytes)?)
    }

    /// A model over an already parsed blob (held by value).
    pub fn from_blob(blob: BlobSource<'m>) -> Result<Self> {
        let config = *blob.config();
        config.validate()?;
        Ok(Model {
            config,
            precision: blob.precision(),
            source: Source::Blob(blob),
        })
    }

    /// The blob this model reads, if it was made from one.
    pub fn blob(&self) -> Option<&BlobSource<'m>> {
        match &self.source {
            Source::Blob(b) => Some(b),
            Source::Dyn(_) => None,
        }
    }

    /// The model's config.
    pub fn config(&self) -> &Config {
        &self.config
    }

    /// Its precision.
    pub fn precision(&self) -> Precision {
        self.precision
    }

    fn get(&self, want: &TensorWant<'_>) -> Result<TensorData<'m>> {
        let err = |problem| Error::Tensor {
            name: TensorName::new(want.name),
            problem,
        };
        let (t, stored) = match self.source {
            Source::Dyn(s) => (s.tensor(want), None),
            Source::Blob(b) => match b.find(want.name) {
                Some(t) => (Some(t.data), Some(t)),
                None => (None, None),
            },
        };
        let t = t.ok_or(err(TensorProblem::Missing))?;
        if t.dtype() != want.dtype {
            return Err(err(TensorProblem::WrongDType {
                expected: want.dtype,
                got: t.dtype(),
            }));
        }
        if t.len() != want.len() {
            return Err(err(TensorProblem::WrongLen {
                expected: want.len(),
                got: t.len(),
            }));
        }
        if let Some(stored) = stored {
            if !stored.has_shape(want.shape) {
                return Err(err(TensorProblem::WrongShape));
            }
        }
        Ok(t)
    }

    /// The tensor `name` of `shape` as a slice of `T` (`BadValue` when the
    /// source returned another element type).
    fn typed<T: Stored>(
        &self,
        name: &str,
        shape: &[usize],
        input_scale: Option<f32>,
    ) -> Result<&'m [T]> {
        let want = TensorWant {
            name,
            dtype: T::DTYPE,
            shape,
            input_scale,
        };
        T::pick(self.get(&want)?).ok_or(Error::tensor(name, TensorProblem::BadValue))
    }

    /// The f32 tensor `name` of `shape`.
    pub fn f32(&self, name: &str, shape: &[usize]) -> Result<&'m [f32]> {
        self.typed(name, shape, None)
    }

    /// The int8 tensor `name` of `shape`.
    pub fn i8(&self, name: &str, shape: &[usize]) -> Result<&'m [i8]> {
        self.typed(name, shape, None)
    }

    /// The int32 bias `name` (`[c_out]`) quantised against input scale
    /// `input_scale`.
    pub fn bias_i32(&self, name: &str, c_out: usize, input_scale: f32) -> Result<&'m [i32]> {
        self.typed(name, &[c_out], Some(input_scale))
    }

    /// The activation parameters of tensor `tensor` (stored as
    /// `{tensor}.qparams`, f32 `[scale, zero_point]`); a non-finite or
    /// non-positive scale or a zero point that is not an integer in
    /// `[-128, 127]` is `BadValue`.
    pub fn qparams(&self, tensor: &str) -> Result<QuantParams> {
        let mut name: heapless::String<{ TENSOR_NAME_MAX + 8 }> = heapless::String::new();
        let bad = || Error::tensor(tensor, TensorProblem::BadValue);
        name.push_str(tensor).map_err(|_| bad())?;
        name.push_str(".qparams").map_err(|_| bad())?;
        let v = self.f32(&name, &[2])?;
        let (scale, zp) = match v {
            [s, z] => (*s, *z),
            _ => return Err(bad()),
        };
        if !(zp.is_finite() && zp == (zp as i32) as f32) {
            return Err(bad());
        }
        QuantParams::new(scale, zp as i32).map_err(|_| bad())
    }
}

/// The leaf of the marker tensor that keeps a layer of an int8 model in
/// f32 (`{layer}.float`, f32 `[1]` = `1.0`).
pub const FLOAT_MARKER: &str = "float";

impl Model<'_> {
    /// Whether layer `layer` of this model runs in f32 (int8 models holding
    /// `{layer}.float`; always `false` for f32 models). A marker of another
    /// dtype or length is its `Tensor` error, one whose value is not `1.0`
    /// is `BadValue`.
    pub fn keeps_float(&self, layer: &str) -> Result<bool> {
        if self.precision != Precision::Int8 {
            return Ok(false);
        }
        let name = join(layer, FLOAT_MARKER)?;
        match self.f32(&name, &[1]) {
            Ok([v]) if *v == 1.0 => Ok(true),
            Ok(_) => Err(Error::tensor(&name, TensorProblem::BadValue)),
            Err(Error::Tensor {
                problem: TensorProblem::Missing,
                ..
            }) => Ok(false),
            Err(e) => Err(e),
        }
    }
}

/// `"{prefix}.{leaf}"` in a fixed buffer (names longer than the buffer are
/// an [`Error::Tensor`] `BadValue` naming the prefix).
pub fn join(prefix: &str, leaf: &str) -> Result<heapless::String<{ TENSOR_NAME_MAX + 32 }>> {
    let mut s = heapless::String::new();
    let err = || Error::tensor(prefix, TensorProblem::BadValue);
    s.push_str(prefix).map_err(|_| err())?;
    if !leaf.is_empty() {
        s.push('.').map_err(|_| err())?;
        s.push_str(leaf).map_err(|_| err())?;
    }
    Ok(s)
}
