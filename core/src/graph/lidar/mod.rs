//! The SPVCNN-style LiDAR backbone (paper §3.1, DESIGN.md §1) as one graph
//! generic over the backend ([`Numerics`](crate::graph::backend::Numerics)
//! to run, [`Load`](crate::graph::load::Load) to load), so the f32
//! reference and the int8 path run the same code.
//!
//! - [`geometry`]: [`LidarGeometry`], the backend-independent voxel sets,
//!   kernel maps, voxel -> points lists and trilinear corners of a clip,
//!   built once per clip ([`lidar_geometry_plan`] exact).
//! - [`weights`]: [`LidarWeights`], [`load_lidar`] and the exact
//!   [`lidar_load_plan`].
//! - [`forward`]: [`lidar_backbone`] and the exact [`lidar_scratch_plan`].
//!
//! # Network
//! Widths `w = cfg.widths` (stem, down1..4, up1..4), `D = cfg.d_model`,
//! strides 1, 2, 4, 8, 16 (stride index 0..4). Inputs: point features
//! `N x 8` (x, y, z, rel time, intensity, dx, dy, dz; int8 at the
//! parameters of `input.points`), optional per-point camera pixels and per
//! camera its I4 map (`h4 x w4 x D`, int8 at the parameters of `image.i4`).
//!
//! Layer names (stable; observed in this order; shapes `[rows, channels]`):
//! 1. `lidar.point_stem.fc1` (8 -> w0, ReLU), `lidar.point_stem.fc2`
//!    (w0 -> w0, ReLU) = `Z0` `[N, w0]`;
//! 2. `lidar.p2v.s1` (scatter-mean of Z0 into stride 1), `lidar.stem.conv1`,
//!    `lidar.stem.conv2` (subm k3, ReLU) `[V1, w0]`;
//! 3. point stage 1 (on the stem output, stride 1), then `lidar.point1.p2v`
//!    (re-voxelisation of the fused points at stride 1, the input of down1);
//! 4. down stages `s = 1..4`: `lidar.down{s}.conv` (k2 s2, ReLU),
//!    `lidar.down{s}.res1.conv1` (subm k3, ReLU), `lidar.down{s}.res1.conv2`
//!    (subm k3, shortcut fused as residual, ReLU), `res2.conv1`, `res2.conv2`;
//! 5. point stage 2 (on down4's output, stride 16), `lidar.point2.p2v`
//!    (stride 16, the input of up1);
//! 6. up stages `u = 1, 2` then point stage 3 (on up2's output, stride 4) and
//!    `lidar.point3.p2v` (stride 4, the input of up3), then up stages 3, 4,
//!    then point stage 4 (on up4's output, stride 1). Up stage `u` (strides
//!    16 -> 8, 8 -> 4, 4 -> 2, 2 -> 1): `lidar.up{u}.deconv` (transposed k2
//!    reusing the down map, ReLU, `w[3+u] -> w[4+u]`), `lidar.up{u}.concat`
//!    (`[deconv, skip]`, the skip being down3, down2, down1 or the voxel stem
//!    output), `lidar.up{u}.res1.conv1`, `lidar.up{u}.res1.shortcut` (linear
//!    projection concat -> `w[4+u]`, identity), `lidar.up{u}.res1.conv2`
//!    (shortcut fused), `res2.conv1`, `res2.conv2`, and its projection to D:
//!    `lidar.v8`, `lidar.v4`, `lidar.v2`, `lidar.v1` (linear, identity);
//! 7. `lidar.z` (linear `w8 -> D`, identity) of the fused stage-4 points.
//!
//! Point stage `k` (widths `c_prev -> c`: `(w0, w0)`, `(w0, w4)`,
//! `(w4, w6)`, `(w6, w8)`): `lidar.point{k}.v2p` (trilinear, `[N, c]`),
//! `lidar.point{k}.mlp` (linear of `Z_{k-1}`, ReLU), `lidar.point{k}`
//! (their identity add, as SPVCNN: `v2p + relu(mlp)`), then the image
//! fusion: `lidar.fusion{k}.image` (bilinear I4 at the pixels, `[N+, D]`),
//! `lidar.fusion{k}.mlp_fusion.fc1_point` (`c -> c`, identity),
//! `lidar.fusion{k}.mlp_fusion.fc1_image` (`D -> c`, no bias, fc1_point
//! fused as residual, ReLU: together the fc1 of `[Z+, image]`, split so that
//! the two inputs keep their own int8 scales), `mlp_fusion.fc2` (ReLU),
//! `mlp_fusion.fc3` (identity) on the `N+` points with a projection, and
//! `lidar.fusion{k}.mlp_pseudo.fc1`, `fc2` (ReLU), `fc3` (identity) on the
//! `N-` others; `lidar.fusion{k}` (`[N, c]`, original point order) merges
//! them. Both fc3 layers write at the parameters of `lidar.fusion{k}` (int8
//! loads them with [`Load::linear_as`](crate::graph::load::Load::linear_as)), so the merge is an
//! exact row copy. With no cameras every point takes MLP_pseudo. `N+`
//! points are grouped by camera (ascending point order within a camera).
//!
//! # Tensors
//! Each layer with weights `L` reads `L.weight` and `L.bias` (fc1_image has
//! no bias) as in [`crate::model`]: linear `[c_out, c_in]`; sparse conv
//! `[c_out, K, c_in]` with `K = 27` (subm k3) or 8 (k2 s2 and the transposed
//! up conv), which the loader transposes to the kernel's `[K][c_out][c_in]`
//! ([`sparse_conv_load_plan`]). int8 models add `L.weight_scale`, `L.qparams` of every
//! named output (except the fc3 layers, which use `lidar.fusion{k}.qparams`),
//! and `input.points.qparams`, `image.i4.qparams`.
//!
//! # int8 concat
//! The up stages' skip concat is a requantising kernel
//! ([`crate::kernels::concat`]: each input requantised into the concat's
//! parameters, `<= 1/2 + 255 r 2^-31` LSB); the fusion's `[Z+, image]`
//! concat is avoided by splitting fc1 (above).
//!
//! # Memory
//! Geometry: [`lidar_geometry_plan`] (buffers at capacity). Loading:
//! [`lidar_load_plan`] (int8: per linear `c_out` Requant + `c_out` i32, per
//! sparse conv the transposed i8 weights + `c_out` Requant; f32: the
//! transposed f32 sparse conv weights only). Forward: [`lidar_scratch_plan`]
//! (one frame sized by the actual voxel counts, released on return).
//!
//! f32 NaN: a NaN point feature propagates through the kernels (linear,
//! scatter-mean, sparse conv, trilinear) to the rows and voxels it reaches.

pub mod forward;
pub mod geometry;
pub mod weights;

pub use crate::graph::backend::SparseConvDims;
pub use crate::graph::load::sparse_conv_load_plan;
pub use forward::{
    lidar_backbone, lidar_scratch_bytes, lidar_scratch_plan, CameraFeatures, LidarInputs,
    LidarOutputs, PointPixel, NO_CAMERA,
};
pub use geometry::{
    lidar_geometry_bytes, lidar_geometry_bytes_with, lidar_geometry_plan, lidar_geometry_plan_with,
    CornerTables, LidarGeometry, StrideGeometry,
};
pub use weights::{
    lidar_load_bytes, lidar_load_plan, load_lidar, LidarWeights, IMAGE_I4, POINTS_INPUT,
};
