//! The element type of a stored tensor: a leaf module, so that both the
//! model view ([`crate::model`]) and the error type ([`crate::error`])
//! can name it without importing each other.

/// Element type of a stored tensor.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum DType {
    /// IEEE f32.
    F32,
    /// int8.
    I8,
    /// int32.
    I32,
}
