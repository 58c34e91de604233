//! Float model I/O: a [`TensorMap`] to and from a safetensors file (the
//! `safetensors` crate's format: an 8-byte little-endian header length, a
//! JSON header of `name -> {dtype, shape, data_offsets}`, then the raw
//! little-endian data), the check of a float model against the network's
//! tensor list, and the generated tensor table of `docs/tensors.md`.
//!
//! # Names and layout
//! Tensor names are the dotted PyTorch-style names the engine's loaders ask
//! for (see [`fourd_core::model`]: `{layer}.weight`, `{layer}.bias`,
//! `{layer}.alpha`, learned embeddings such as `decoder.queries`, the
//! positional-encoding frequencies `decoder.posenc.fourier` / `.depth`), and
//! shapes are the loaders' row-major shapes (linear `[c_out, c_in]`,
//! conv2d `[c_out, kh, kw, c_in]`, sparse conv `[c_out, k^3, c_in]`).
//! Note that conv2d weights are channels-last, not PyTorch's `[c_out,
//! c_in, kh, kw]`: an exporter must permute them.
//!
//! # Metadata
//! [`write_safetensors`] stores in `__metadata__`:
//! - [`FORMAT_KEY`] = [`FORMAT_FLOAT`] (`"fourd-float/1"`), the format tag;
//! - [`CONFIG_KEY`] = the fourd config's name (`"embedded"`, ...).
//!
//! [`read_safetensors`] does not require them (a file exported from PyTorch
//! has none); [`read_safetensors_with_meta`] returns them so a caller can
//! check them ([`SafetensorsMeta::check_config`]).
//!
//! # Element types
//! F32, I8 and I32 are read and written; a round trip is bit-exact (values
//! are moved as their little-endian bit patterns, NaN payloads included),
//! with the same names and shapes. On reading, PyTorch's BatchNorm
//! counters `*.num_batches_tracked` (I64 in a `state_dict`) are skipped and
//! listed in [`SafetensorsMeta::skipped`]; any other tensor of another
//! element type is [`SafetensorsError::UnsupportedDtype`] naming it (convert
//! to F32 before export).
//!
//! # Bad input
//! A truncated, garbage or inconsistent file is a [`SafetensorsError`],
//! never a panic (the crate validates the header, the offsets and that the
//! data covers the file exactly). Missing, extra and mis-shaped tensors are
//! reported all at once, each by name, by [`check_float_model`].

use std::borrow::Cow;
use std::collections::BTreeMap;
use std::fmt;
use std::path::Path;

use fourd_core::config::Config;
use fourd_core::model::{DType, Precision};
use safetensors::tensor::{Dtype, SafeTensorError, SafeTensors, View};

use crate::engine_models::load_f32;
use crate::recorder::{record_wants, Want};
use crate::tensor_map::{Tensor, TensorBuf, TensorMap};

/// `__metadata__` key of the format tag.
pub const FORMAT_KEY: &str = "fourd.format";
/// The format tag of a fourd float model file.
pub const FORMAT_FLOAT: &str = "fourd-float/1";
/// `__metadata__` key of the fourd config name.
pub const CONFIG_KEY: &str = "fourd.config";
/// Suffix of the PyTorch BatchNorm counters skipped on reading.
pub const SKIPPED_SUFFIX: &str = ".num_batches_tracked";

/// What reading or writing a safetensors file can report.
#[derive(Clone, Debug, PartialEq)]
pub enum SafetensorsError {
    /// The file could not be read or written.
    Io {
        /// The path.
        path: String,
        /// The operating system's message.
        message: String,
    },
    /// The bytes are not a valid safetensors file (truncated, garbage,
    /// bad header JSON, offsets that do not cover the data, ...).
    Format {
        /// The `safetensors` crate's message.
        reason: String,
    },
    /// A tensor has an element type fourd does not read.
    UnsupportedDtype {
        /// The tensor.
        name: String,
        /// Its safetensors dtype (`"F16"`, `"I64"`, ...).
        dtype: String,
    },
    /// The file's [`CONFIG_KEY`] names another config than expected.
    ConfigMismatch {
        /// The config the caller expects.
        expected: String,
        /// The config the file names.
        got: String,
    },
    /// Data and shape disagree (or another fourd-quant error).
    Tensor(crate::Error),
}

impl fmt::Display for SafetensorsError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            SafetensorsError::Io { path, message } => write!(f, "{path}: {message}"),
            SafetensorsError::Format { reason } => {
                write!(f, "not a valid safetensors file: {reason}")
            }
            SafetensorsError::UnsupportedDtype { name, dtype } => write!(
                f,
                "tensor {name}: element type {dtype} is not supported (store F32, I8 or I32)"
            ),
            SafetensorsError::ConfigMismatch { expected, got } => write!(
                f,
                "the file is a model of config {got:?}, not {expected:?} (pass --config {got} or re-export)"
            ),
            SafetensorsError::Tensor(e) => write!(f, "{e}"),
        }
    }
}

impl std::error::Error for SafetensorsError {}

impl From<crate::Error> for SafetensorsError {
    fn from(e: crate::Error) -> Self {
        SafetensorsError::Tensor(e)
    }
}

fn format_err(e: SafeTensorError) -> SafetensorsError {
    SafetensorsError::Format {
        reason: e.to_string(),
    }
}

fn io_err(path: &Path, e: impl fmt::Display) -> SafetensorsError {
    SafetensorsError::Io {
        path: path.display().to_string(),
        message: e.to_string(),
    }
}

/// The `__metadata__` of a file, and what reading it skipped.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct SafetensorsMeta {
    /// [`FORMAT_KEY`], if present.
    pub format: Option<String>,
    /// [`CONFIG_KEY`], if present.
    pub config: Option<String>,
    /// Every other `__metadata__` entry.
    pub other: BTreeMap<String, String>,
    /// Tensors skipped on reading (`*.num_batches_tracked`), sorted.
    pub skipped: Vec<String>,
}

impl SafetensorsMeta {
    /// `Ok` when the file names no config or names `cfg`'s;
    /// [`SafetensorsError::ConfigMismatch`] otherwise.
    pub fn check_config(&self, cfg: &Config) -> Result<(), SafetensorsError> {
        match &self.config {
            Some(got) if got != cfg.name => Err(SafetensorsError::ConfigMismatch {
                expected: cfg.name.to_string(),
                got: got.clone(),
            }),
            _ => Ok(()),
        }
    }
}

/// A tensor as the `safetensors` crate serialises it: its data as
/// little-endian bytes, built when the writer asks (one tensor at a time).
struct LeView<'a>(&'a Tensor);

impl View for LeView<'_> {
    fn dtype(&self) -> Dtype {
        match self.0.dtype() {
            DType::F32 => Dtype::F32,
            DType::I8 => Dtype::I8,
            DType::I32 => Dtype::I32,
        }
    }

    fn shape(&self) -> &[usize] {
        self.0.shape()
    }

    fn data(&self) -> Cow<'_, [u8]> {
        Cow::Owned(match self.0.data() {
            TensorBuf::F32(x) => x.iter().flat_map(|v| v.to_le_bytes()).collect(),
            TensorBuf::I8(x) => x.iter().flat_map(|v| v.to_le_bytes()).collect(),
            TensorBuf::I32(x) => x.iter().flat_map(|v| v.to_le_bytes()).collect(),
        })
    }

    fn data_len(&self) -> usize {
        self.0.data().bytes()
    }
}

/// `s` as a JSON string literal (quotes, backslashes and control
/// characters escaped).
fn json_str(s: &str) -> String {
    let mut out = String::with_capacity(s.len() + 2);
    out.push('"');
    for ch in s.chars() {
        match ch {
            '"' => out.push_str("\\\""),
            '\\' => out.push_str("\\\\"),
            c if u32::from(c) < 0x20 => out.push_str(&format!("\\u{:04x}", u32::from(c))),
            c => out.push(c),
        }
    }
    out.push('"');
    out
}

/// `map` as the bytes of a safetensors file, with the metadata of the
/// module docs (config `cfg.name`). Byte-for-byte deterministic: the crate
/// serialises the tensors (data ordered by dtype alignment, then name) with
/// no metadata, and the `__metadata__` object is spliced in front of the
/// tensor entries with its keys sorted (the crate takes metadata as a
/// `HashMap`, whose iteration order varies between runs). The result is
/// re-validated by the crate's own reader.
pub fn to_safetensors_bytes(map: &TensorMap, cfg: &Config) -> Result<Vec<u8>, SafetensorsError> {
    let bad = |reason: &str| SafetensorsError::Format {
        reason: reason.to_string(),
    };
    let raw = safetensors::tensor::serialize(map.iter().map(|(n, t)| (n, LeView(t))), None)
        .map_err(format_err)?;
    let n = raw
        .get(..8)
        .and_then(|b| <[u8; 8]>::try_from(b).ok())
        .map(u64::from_le_bytes)
        .and_then(|n| usize::try_from(n).ok())
        .ok_or_else(|| bad("serialised header length"))?;
    let header = raw
        .get(8..8usize.saturating_add(n))
        .ok_or_else(|| bad("serialised header"))?
        .trim_ascii_end();
    let (Some(b'{'), Some(rest)) = (header.first(), header.get(1..)) else {
        return Err(bad("serialised header is not a JSON object"));
    };
    let meta = format!(
        "\"__metadata__\":{{{}:{},{}:{}}}",
        json_str(CONFIG_KEY),
        json_str(cfg.name),
        json_str(FORMAT_KEY),
        json_str(FORMAT_FLOAT)
    );
    let mut h = Vec::with_capacity(header.len() + meta.len() + 16);
    h.push(b'{');
    h.extend_from_slice(meta.as_bytes());
    if rest.first() != Some(&b'}') {
        h.push(b',');
    }
    h.extend_from_slice(rest);
    // The crate pads the header with spaces to a multiple of 8 bytes.
    h.resize(h.len().next_multiple_of(8), b' ');
    let data = raw.get(8usize.saturating_add(n)..).unwrap_or(&[]);
    let mut out = Vec::with_capacity(8 + h.len() + data.len());
    out.extend_from_slice(&(h.len() as u64).to_le_bytes());
    out.extend_from_slice(&h);
    out.extend_from_slice(data);
    SafeTensors::read_metadata(&out).map_err(format_err)?;
    Ok(out)
}

/// Writes `map` to `path` as a safetensors file ([`to_safetensors_bytes`]).
/// The bytes go to a sibling temporary file that is then renamed over
/// `path`, so an existing `path` is replaced whole or not at all.
pub fn write_safetensors(
    map: &TensorMap,
    cfg: &Config,
    path: impl AsRef<Path>,
) -> Result<(), SafetensorsError> {
    let path = path.as_ref();
    let bytes = to_safetensors_bytes(map, cfg)?;
    let mut tmp_name = path
        .file_name()
        .map(|n| n.to_os_string())
        .ok_or_else(|| io_err(path, "not a file path"))?;
    tmp_name.push(format!(".tmp{}", std::process::id()));
    let tmp = path.with_file_name(tmp_name);
    std::fs::write(&tmp, &bytes).map_err(|e| io_err(&tmp, e))?;
    std::fs::rename(&tmp, path).map_err(|e| {
        let _ = std::fs::remove_file(&tmp);
        io_err(path, e)
    })
}

fn le_chunks<const N: usize>(bytes: &[u8]) -> impl Iterator<Item = [u8; N]> + '_ {
    // `chunks_exact(N)` yields slices of exactly N bytes, so the conversion
    // never fails; the fallback is unreachable.
    bytes
        .chunks_exact(N)
        .map(|c| <[u8; N]>::try_from(c).unwrap_or([0u8; N]))
}

/// The tensors and metadata of the safetensors file `bytes`.
///
/// Errors: [`SafetensorsError::Format`] for anything the crate rejects
/// (too short, header length past the end, invalid JSON, offsets that do
/// not tile the data or do not end at the end of the file, size that does
/// not match shape x dtype); [`SafetensorsError::UnsupportedDtype`] naming
/// the first (by name) tensor of another element type than F32 / I8 / I32
/// (other than a skipped `*.num_batches_tracked`).
pub fn from_safetensors_bytes(
    bytes: &[u8],
) -> Result<(TensorMap, SafetensorsMeta), SafetensorsError> {
    let st = SafeTensors::deserialize(bytes).map_err(format_err)?;
    let mut meta = SafetensorsMeta::default();
    let (_, header) = SafeTensors::read_metadata(bytes).map_err(format_err)?;
    if let Some(m) = header.metadata() {
        for (k, v) in m {
            match k.as_str() {
                FORMAT_KEY => meta.format = Some(v.clone()),
                CONFIG_KEY => meta.config = Some(v.clone()),
                _ => {
                    meta.other.insert(k.clone(), v.clone());
                }
            }
        }
    }
    let mut views: Vec<_> = st.iter().collect();
    views.sort_by(|a, b| a.0.cmp(b.0));
    let mut map = TensorMap::new();
    for (name, view) in views {
        let data = view.data();
        let buf = match view.dtype() {
            Dtype::F32 => TensorBuf::F32(le_chunks::<4>(data).map(f32::from_le_bytes).collect()),
            Dtype::I8 => TensorBuf::I8(le_chunks::<1>(data).map(i8::from_le_bytes).collect()),
            Dtype::I32 => TensorBuf::I32(le_chunks::<4>(data).map(i32::from_le_bytes).collect()),
            _ if name.ends_with(SKIPPED_SUFFIX) => {
                meta.skipped.push(name.to_string());
                continue;
            }
            other => {
                return Err(SafetensorsError::UnsupportedDtype {
                    name: name.to_string(),
                    dtype: format!("{other:?}"),
                })
            }
        };
        map.insert(name, Tensor::new(name, view.shape().to_vec(), buf)?);
    }
    Ok((map, meta))
}

/// Reads the safetensors file at `path` (see [`from_safetensors_bytes`]).
pub fn read_safetensors_with_meta(
    path: impl AsRef<Path>,
) -> Result<(TensorMap, SafetensorsMeta), SafetensorsError> {
    let path = path.as_ref();
    let bytes = std::fs::read(path).map_err(|e| io_err(path, e))?;
    from_safetensors_bytes(&bytes)
}

/// The tensors of the safetensors file at `path` (metadata dropped; see
/// [`read_safetensors_with_meta`]).
pub fn read_safetensors(path: impl AsRef<Path>) -> Result<TensorMap, SafetensorsError> {
    read_safetensors_with_meta(path).map(|(m, _)| m)
}

/// One thing wrong with a float model, by tensor name.
#[derive(Clone, Debug, PartialEq)]
pub enum Problem {
    /// The network needs `name`; the model lacks it.
    Missing {
        /// The tensor.
        name: String,
        /// Wanted element type.
        dtype: DType,
        /// Wanted shape.
        shape: Vec<usize>,
    },
    /// The model has `name`; the network has no such tensor.
    Extra {
        /// The tensor.
        name: String,
        /// Its element type.
        dtype: DType,
        /// Its shape.
        shape: Vec<usize>,
    },
    /// `name` has another shape than the network's (even one with the
    /// same element count: a transposed weight is a problem too).
    WrongShape {
        /// The tensor.
        name: String,
        /// The network's shape.
        expected: Vec<usize>,
        /// The model's.
        got: Vec<usize>,
    },
    /// `name` has another element type than the network's.
    WrongDType {
        /// The tensor.
        name: String,
        /// The network's element type.
        expected: DType,
        /// The model's.
        got: DType,
    },
    /// A float value of `name` is NaN or infinite (first offending element;
    /// the engine would propagate it).
    NonFinite {
        /// The tensor.
        name: String,
        /// Index of the first NaN / infinite element.
        index: usize,
    },
    /// The tensor list itself could not be recorded (the config is invalid
    /// or the loader failed).
    Wants(crate::Error),
}

impl Problem {
    /// The tensor the problem is about (`None` for [`Problem::Wants`]).
    pub fn name(&self) -> Option<&str> {
        match self {
            Problem::Missing { name, .. }
            | Problem::Extra { name, .. }
            | Problem::WrongShape { name, .. }
            | Problem::WrongDType { name, .. }
            | Problem::NonFinite { name, .. } => Some(name),
            Problem::Wants(_) => None,
        }
    }
}

fn dtype_str(d: DType) -> &'static str {
    match d {
        DType::F32 => "F32",
        DType::I8 => "I8",
        DType::I32 => "I32",
    }
}

impl fmt::Display for Problem {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Problem::Missing { name, dtype, shape } => write!(
                f,
                "missing tensor {name}: the network needs {} {shape:?}",
                dtype_str(*dtype)
            ),
            Problem::Extra { name, dtype, shape } => write!(
                f,
                "extra tensor {name} ({} {shape:?}): the network has no such tensor (rename or remove it)",
                dtype_str(*dtype)
            ),
            Problem::WrongShape {
                name,
                expected,
                got,
            } => write!(
                f,
                "tensor {name} has shape {got:?}, the network needs {expected:?}"
            ),
            Problem::WrongDType {
                name,
                expected,
                got,
            } => write!(
                f,
                "tensor {name} is {}, the network needs {}",
                dtype_str(*got),
                dtype_str(*expected)
            ),
            Problem::NonFinite { name, index } => write!(
                f,
                "tensor {name}: element {index} is NaN or infinite"
            ),
            Problem::Wants(e) => write!(f, "cannot list the network's tensors: {e}"),
        }
    }
}

/// The float model's tensor list of `cfg`: every tensor the engine's float
/// loader ([`load_f32`]) asks for, in request order.
pub fn float_model_wants(cfg: &Config) -> crate::Result<Vec<Want>> {
    record_wants(*cfg, Precision::F32, None, load_f32)
}

/// Checks `map` against the float model's tensor list of `cfg`
/// ([`float_model_wants`]) and reports every problem at once: first, in
/// the network's request order, each missing tensor and each present one
/// with a wrong element type and/or shape (both reported when both are
/// wrong) or a NaN / infinite value, then each extra tensor in name order.
pub fn check_float_model(cfg: &Config, map: &TensorMap) -> Result<(), Vec<Problem>> {
    let wants = float_model_wants(cfg).map_err(|e| vec![Problem::Wants(e)])?;
    let mut problems = Vec::new();
    let mut wanted = std::collections::HashSet::with_capacity(wants.len());
    for w in &wants {
        wanted.insert(w.name.as_str());
        match map.get(&w.name) {
            None => problems.push(Problem::Missing {
                name: w.name.clone(),
                dtype: w.dtype,
                shape: w.shape.clone(),
            }),
            Some(t) => {
                if t.dtype() != w.dtype {
                    problems.push(Problem::WrongDType {
                        name: w.name.clone(),
                        expected: w.dtype,
                        got: t.dtype(),
                    });
                }
                if t.shape() != w.shape.as_slice() {
                    problems.push(Problem::WrongShape {
                        name: w.name.clone(),
                        expected: w.shape.clone(),
                        got: t.shape().to_vec(),
                    });
                }
                if let Some(index) = t
                    .as_f32()
                    .and_then(|x| x.iter().position(|v| !v.is_finite()))
                {
                    problems.push(Problem::NonFinite {
                        name: w.name.clone(),
                        index,
                    });
                }
            }
        }
    }
    for (name, t) in map.iter() {
        if !wanted.contains(name) {
            problems.push(Problem::Extra {
                name: name.to_string(),
                dtype: t.dtype(),
                shape: t.shape().to_vec(),
            });
        }
    }
    if problems.is_empty() {
        Ok(())
    } else {
        Err(problems)
    }
}

/// The Markdown of `docs/tensors.md` for `cfg`: every tensor of the float
/// model ([`float_model_wants`], in the loader's request order) with its
/// shape and element count, and the totals. Deterministic (a pure function
/// of the config and the loaders).
pub fn tensor_table_markdown(cfg: &Config) -> crate::Result<String> {
    use std::fmt::Write as _;
    let wants = float_model_wants(cfg)?;
    let total: usize = wants.iter().map(Want::len).sum();
    let mut s = String::new();
    // Writing to a String cannot fail; the results are ignored.
    let _ = writeln!(s, "# Float model tensors: `{}` config\n", cfg.name);
    let _ = writeln!(
        s,
        "Generated by `fourd_quant::tensor_table_markdown` from the engine's own float \
         loader; do not edit by hand. Regenerate with\n\
         `FOURD_UPDATE_DOCS=1 cargo test --test float_model_io docs_tensor_table`.\n"
    );
    let _ = writeln!(
        s,
        "Names are dotted, PyTorch style (see `fourd_core::model`): `{{layer}}.weight` \
         (linear `[c_out, c_in]`, conv2d `[c_out, kh, kw, c_in]` channels-last, sparse conv \
         `[c_out, k^3, c_in]`, LayerNorm gamma `[C]`), `{{layer}}.bias` (`[c_out]`, LayerNorm \
         beta), `{{layer}}.alpha` (`[1]`, soft-mask weight), learned embeddings under their own \
         names, and the positional-encoding frequencies `decoder.posenc.fourier` (`[D/4, 3]`, \
         row-major, cycles per metre) and `decoder.posenc.depth` (`[D/4]`, cycles per metre; \
         both finite with |value| <= 32, kept in f32 in int8 models too). All tensors are F32. A safetensors file written by `fourd_quant::write_safetensors` \
         carries `__metadata__` `{FORMAT_KEY}` = `{FORMAT_FLOAT}` and `{CONFIG_KEY}` = `{}`.\n",
        cfg.name
    );
    let _ = writeln!(
        s,
        "{} tensors, {} parameters ({} bytes as F32).\n",
        wants.len(),
        total,
        total.saturating_mul(4)
    );
    let _ = writeln!(s, "| # | name | shape | elements |");
    let _ = writeln!(s, "|---:|---|---|---:|");
    for (i, w) in wants.iter().enumerate() {
        let _ = writeln!(
            s,
            "| {} | `{}` | {:?} | {} |",
            i + 1,
            w.name,
            w.shape,
            w.len()
        );
    }
    Ok(s)
}
