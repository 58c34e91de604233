//! The one error type of fourd-core. Every variant names what was wrong and,
//! where it applies, by how much (expected vs got, capacity vs requested).

use core::fmt;

use crate::dtype::DType;

/// Result alias used throughout fourd-core.
pub type Result<T> = core::result::Result<T, Error>;

/// Every failure fourd-core can report. `Copy` and allocation-free, so it can
/// be returned from any depth and logged over a serial line.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Error {
    /// A tensor, slice or dimension has the wrong size.
    ShapeMismatch {
        /// What was checked, e.g. `"linear.weights"`.
        what: &'static str,
        /// The size the operation needs.
        expected: usize,
        /// The size it was given.
        got: usize,
    },
    /// A fixed capacity (points, voxels, hash slots, parts...) would be exceeded.
    CapacityExceeded {
        /// Which capacity.
        what: &'static str,
        /// The configured capacity.
        capacity: usize,
        /// How many were requested.
        requested: usize,
    },
    /// The arena cannot hold what was asked of it.
    ArenaTooSmall {
        /// Bytes the allocation needs in total (from the arena's aligned start).
        needed: usize,
        /// Bytes the arena has (after aligning its start).
        available: usize,
    },
    /// A buffer is not aligned as required.
    Misaligned {
        /// Which buffer.
        what: &'static str,
        /// Required alignment in bytes.
        align: usize,
        /// The address (or offset) that was given.
        addr: usize,
    },
    /// A parameter is outside its valid domain (negative scale, zero stride...).
    InvalidParameter {
        /// Which parameter.
        what: &'static str,
        /// Why it is invalid.
        reason: &'static str,
    },
    /// A float input that must be finite is NaN or infinite.
    NonFinite {
        /// Which input.
        what: &'static str,
        /// Index of the first offending element.
        index: usize,
    },
    /// An integer value (index, coordinate, shift) is outside its allowed range.
    OutOfRange {
        /// Which value.
        what: &'static str,
        /// Index of the offending element (0 for scalars).
        index: usize,
        /// The value that was given.
        value: i64,
        /// Smallest allowed value.
        min: i64,
        /// Largest allowed value.
        max: i64,
    },
    /// A matrix that must be invertible (camera intrinsics, pose) is singular.
    Singular {
        /// Which matrix.
        what: &'static str,
    },
    /// A model tensor is missing or does not fit what the loader expects.
    Tensor {
        /// The tensor's dotted name.
        name: TensorName,
        /// What is wrong with it.
        problem: TensorProblem,
    },
    /// A model was built for another configuration than the engine's.
    ConfigMismatch {
        /// The first config field that differs.
        field: &'static str,
    },
    /// A model blob is malformed ([`crate::model::blob`]).
    Blob {
        /// What is wrong.
        problem: BlobProblem,
        /// Byte offset in the blob of the offending field (of the table
        /// entry for a tensor problem).
        at: usize,
        /// The tensor it is about, when its name could be read.
        tensor: Option<TensorName>,
    },
}

/// Longest tensor name an [`Error::Tensor`] keeps (longer ones are cut).
pub const TENSOR_NAME_MAX: usize = 64;

/// A tensor name kept inside an error (`Copy`, no allocation).
#[derive(Clone, Copy, PartialEq, Eq)]
pub struct TensorName {
    bytes: [u8; TENSOR_NAME_MAX],
    len: u8,
}

impl TensorName {
    /// `name`, cut to [`TENSOR_NAME_MAX`] bytes at a char boundary.
    pub fn new(name: &str) -> Self {
        let mut len = name.len().min(TENSOR_NAME_MAX);
        while !name.is_char_boundary(len) {
            len -= 1;
        }
        let mut bytes = [0u8; TENSOR_NAME_MAX];
        bytes[..len].copy_from_slice(&name.as_bytes()[..len]);
        TensorName {
            bytes,
            len: len as u8,
        }
    }

    /// The name.
    pub fn as_str(&self) -> &str {
        // Built from a &str cut at a char boundary: always valid UTF-8.
        core::str::from_utf8(&self.bytes[..self.len as usize]).unwrap_or("")
    }
}

impl fmt::Debug for TensorName {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{:?}", self.as_str())
    }
}

impl fmt::Display for TensorName {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// What was wrong with a tensor ([`Error::Tensor`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum TensorProblem {
    /// The source has no tensor of that name.
    Missing,
    /// It has another element type.
    WrongDType {
        /// Expected.
        expected: DType,
        /// Stored.
        got: DType,
    },
    /// It has another element count.
    WrongLen {
        /// Expected.
        expected: usize,
        /// Stored.
        got: usize,
    },
    /// Its values are not valid for its role (non-finite scale, zero point
    /// out of range, ...).
    BadValue,
    /// It has the expected element count but another shape (only sources
    /// that store shapes, i.e. a model blob, can tell).
    WrongShape,
}

/// What is wrong with a model blob ([`Error::Blob`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum BlobProblem {
    /// The first 8 bytes are not `b"FOURDMDL"`.
    BadMagic,
    /// The endianness marker reads as a big-endian blob's (or the host is
    /// big-endian and cannot read the payload in place).
    WrongEndianness,
    /// Another format version than [`crate::model::blob::layout::VERSION`].
    UnsupportedVersion {
        /// The stored version.
        got: u32,
    },
    /// The blob ends before a region its header declares.
    Truncated {
        /// Bytes the blob needs.
        needed: usize,
        /// Bytes it has.
        got: usize,
    },
    /// A header field is invalid (header size, precision code, reserved
    /// bytes, region offsets, unknown endianness marker).
    BadHeader,
    /// The payload's CRC32 differs from the stored one.
    ChecksumMismatch {
        /// Stored in the header.
        expected: u32,
        /// Computed over the payload.
        got: u32,
    },
    /// The CRC32 of the header, table and names differs from the stored one.
    MetaChecksumMismatch {
        /// Stored in the header.
        expected: u32,
        /// Computed.
        got: u32,
    },
    /// A config field holds an unknown code (backbone, class set), a value
    /// that does not fit `usize`, or a preset name that is not UTF-8.
    BadConfig,
    /// A table entry has an unknown dtype code, a rank above
    /// [`crate::model::blob::layout::MAX_RANK`], a nonzero dimension past its rank, or a shape
    /// whose byte size overflows.
    BadTensorEntry,
    /// A table entry's byte length is not its shape's element count times
    /// the dtype size.
    TensorLenMismatch {
        /// Bytes the shape and dtype need.
        expected: usize,
        /// Bytes the entry declares.
        got: usize,
    },
    /// A name lies outside the names region, is empty, is not UTF-8 or
    /// does not hash to the entry's hash.
    BadName,
    /// A tensor's data lies (partly) outside the payload.
    TensorOutOfBounds,
    /// A tensor's data is not 16-byte aligned.
    TensorMisaligned,
    /// A tensor's data starts before the previous entry's ends.
    TensorOverlap,
    /// The table is not sorted by (hash, name).
    UnsortedTable,
    /// Two entries have the same name.
    DuplicateTensor,
}

impl Error {
    /// `Error::Tensor` naming `name` (cut to [`TENSOR_NAME_MAX`] bytes).
    pub fn tensor(name: &str, problem: TensorProblem) -> Error {
        Error::Tensor {
            name: TensorName::new(name),
            problem,
        }
    }
}

impl fmt::Display for Error {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            Error::ShapeMismatch {
                what,
                expected,
                got,
            } => {
                write!(f, "{what}: expected size {expected}, got {got}")
            }
            Error::CapacityExceeded {
                what,
                capacity,
                requested,
            } => write!(
                f,
                "{what}: capacity {capacity} exceeded by {} (requested {requested})",
                requested.saturating_sub(capacity)
            ),
            Error::ArenaTooSmall { needed, available } => write!(
                f,
                "arena too small: needs {needed} bytes, has {available} ({} short)",
                needed.saturating_sub(available)
            ),
            Error::Misaligned { what, align, addr } => {
                write!(f, "{what}: address {addr:#x} is not {align}-byte aligned")
            }
            Error::InvalidParameter { what, reason } => write!(f, "{what}: {reason}"),
            Error::NonFinite { what, index } => {
                write!(f, "{what}: element {index} is NaN or infinite")
            }
            Error::OutOfRange {
                what,
                index,
                value,
                min,
                max,
            } => write!(f, "{what}[{index}] = {value} is outside [{min}, {max}]"),
            Error::Singular { what } => write!(f, "{what} is singular or degenerate"),
            Error::Tensor { name, problem } => write!(f, "model tensor {name}: {problem:?}"),
            Error::ConfigMismatch { field } => {
                write!(f, "model config differs from the engine's in {field}")
            }
            Error::Blob {
                problem,
                at,
                tensor,
            } => {
                write!(f, "model blob, byte {at}: {problem:?}")?;
                match tensor {
                    Some(name) => write!(f, " (tensor {name})"),
                    None => Ok(()),
                }
            }
        }
    }
}

/// Returns `ShapeMismatch` unless `got == expected`.
#[inline]
pub fn check_len(what: &'static str, expected: usize, got: usize) -> Result<()> {
    if expected == got {
        Ok(())
    } else {
        Err(Error::ShapeMismatch {
            what,
            expected,
            got,
        })
    }
}

/// Returns `CapacityExceeded` when `requested > capacity`.
#[inline]
pub fn check_capacity(what: &'static str, capacity: usize, requested: usize) -> Result<()> {
    if requested <= capacity {
        Ok(())
    } else {
        Err(Error::CapacityExceeded {
            what,
            capacity,
            requested,
        })
    }
}

/// `InvalidParameter` ("must be >= 1") naming `what` when `n` is 0 (a
/// stride, a kernel size, a head count).
pub fn check_nonzero(what: &'static str, n: usize) -> Result<()> {
    if n == 0 {
        Err(Error::InvalidParameter {
            what,
            reason: "must be >= 1",
        })
    } else {
        Ok(())
    }
}

/// `NonFinite` naming `what` unless `x` is finite, then `InvalidParameter`
/// unless `x >= 0` (an epsilon, a minimum depth).
pub fn check_non_negative(what: &'static str, x: f32) -> Result<()> {
    if !x.is_finite() {
        return Err(Error::NonFinite { what, index: 0 });
    }
    if x < 0.0 {
        return Err(Error::InvalidParameter {
            what,
            reason: "must be >= 0",
        });
    }
    Ok(())
}

/// The `CapacityExceeded` error of a store of `capacity` entries asked for
/// one more (`requested = capacity + 1`, saturating).
pub fn capacity_full(what: &'static str, capacity: usize) -> Error {
    Error::CapacityExceeded {
        what,
        capacity,
        requested: capacity.saturating_add(1),
    }
}

/// `OutOfRange` naming element `index` unless `value < len`: `value`
/// indexes something of `len` elements (`[0, len - 1]`).
#[inline]
pub fn check_index(what: &'static str, index: usize, value: usize, len: usize) -> Result<()> {
    if value < len {
        Ok(())
    } else {
        Err(Error::OutOfRange {
            what,
            index,
            value: value as i64,
            min: 0,
            max: len as i64 - 1,
        })
    }
}

/// `a * b`, or `CapacityExceeded` naming `what` when it overflows `usize`.
#[inline]
pub fn checked_mul(what: &'static str, a: usize, b: usize) -> Result<usize> {
    a.checked_mul(b).ok_or(Error::CapacityExceeded {
        what,
        capacity: usize::MAX,
        requested: usize::MAX,
    })
}
