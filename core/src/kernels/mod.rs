//! Every operation of the network, each in its own file, each in f32 and
//! int8. Conventions shared by all kernels:
//! - tensors are row-major `rows x channels` slices; shapes are checked
//!   before any work and mismatches return [`crate::Error::ShapeMismatch`];
//! - output rows are split into parts through an [`crate::exec::Executor`],
//!   every row computed in a fixed order, so any part count gives identical
//!   results (f32 included);
//! - kernels that need scratch expose `*_scratch_bytes()` and take the
//!   scratch from an [`crate::arena::Arena`] frame.

pub mod add;
pub mod argmax;
pub mod attention;
pub mod attention_dq;
pub mod bilinear;
pub mod concat;
pub mod conv2d;
pub mod conv2d_dq;
pub mod dot;
pub mod dq;
pub mod epilogue;
pub mod gemm;
pub mod layer_norm;
pub mod linear;
pub mod linear_dq;
pub mod panoptic;
pub mod pool;
pub mod posenc;
pub mod projection;
pub mod scatter_mean;
pub mod softmax;
pub mod sparse;
pub mod trilinear;
pub mod upsample;
