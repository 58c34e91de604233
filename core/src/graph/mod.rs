//! The network graph: one definition of every network component, generic
//! over a [`backend::Backend`], so the f32 reference and the int8 path run the
//! same code and cannot drift apart.
//!
//! - [`backend`]: the `Backend` trait (element type, prepared-layer types,
//!   one method per kernel), its f32 and int8 implementations, and the
//!   [`backend::Observer`] hook that sees every named layer output.
//! - [`ctx`]: [`Ctx`], the run context (executor, arena, observer) every
//!   forward function takes as one argument.
//! - [`image`]: the camera network (ResNet-18/50 + FPN giving I4 and I8).
//! - [`lidar`]: the SPVCNN-style LiDAR backbone with its point branch and
//!   point-level image fusion, and the clip's voxel geometry.
//! - [`decoder`]: one fusion block of the panoptic decoder.
//! - [`heads`]: mask and class heads and the mask pooling into voxels.
//! - [`panoptic_decoder`]: the whole decoder (heads, 4 fusion blocks,
//!   positional encodings, image features).
//! - [`load`]: building prepared layers of either backend from a `Model`.
//! - [`tam`]: the Tracklet Association Module's scoring MLP.

pub mod backend;
pub mod ctx;
pub mod decoder;
pub mod heads;
pub mod image;
pub mod lidar;
pub mod load;
pub mod panoptic_decoder;
pub mod tam;

pub use ctx::Ctx;
