//! The network graph: one definition of every network component, generic
//! over the backend's [`Numerics`](backend::Numerics), so the f32 reference
//! and the int8 path run the same code and cannot drift apart.
//!
//! A backend ([`backend::F32Backend`], [`backend::I8Backend`]) is two
//! traits, one per phase: [`backend::Numerics`] (run: element type,
//! prepared-layer types, one op per kernel) and [`load::Load`] (prepare:
//! the layers from a `Model`). Forward functions are bounded by `Numerics`
//! only, loaders by `Load`.
//!
//! - [`backend`]: the `Numerics` trait, its f32 and int8 implementations
//!   with their prepared-layer types, and the [`backend::Observer`] hook
//!   that sees every named layer output.
//! - [`ctx`]: [`Ctx`], the run context (executor, arena, observer) every
//!   forward function takes as one argument.
//! - [`image`]: the camera network (ResNet-18/50 + FPN giving I4 and I8).
//! - [`lidar`]: the SPVCNN-style LiDAR backbone with its point branch and
//!   point-level image fusion, and the clip's voxel geometry.
//! - [`decoder`]: one fusion block of the panoptic decoder.
//! - [`heads`]: mask and class heads and the mask pooling into voxels.
//! - [`panoptic_decoder`]: the whole decoder (heads, 4 fusion blocks,
//!   positional encodings, image features).
//! - [`load`]: the `Load` trait, building prepared layers of either
//!   backend from a `Model`, and the exact arena plans of the loads.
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
