//! The backbone's prepared layers ([`LidarWeights`]), their loader
//! ([`load_lidar`], generic over the backend) and its exact arena plan
//! ([`lidar_load_plan`]). Layer and tensor names: see the module docs of
//! [`crate::graph::lidar`].

use core::fmt::Write;
use core::marker::PhantomData;

use crate::arena::{Arena, ArenaPlan};
use crate::error::{Error, Result};
use crate::fixedpoint::Activation;
use crate::graph::backend::{Numerics, OutParams, SparseConvDims};
use crate::graph::load::{linear_load_plan, sparse_conv_load_plan, Load};
use crate::kernels::sparse::kernel_map::{K2_VOLUME, SUBM3_VOLUME};
use crate::model::Model;

/// The graph input holding the quantised point features (`N x 8`).
pub const POINTS_INPUT: &str = "input.points";
/// The tensor whose parameters the camera maps I4 have (the image
/// encoder's output; precomputed maps must use the same parameters).
pub const IMAGE_I4: &str = "image.i4";
/// Point feature channels (x, y, z, rel time, intensity, dx, dy, dz).
pub const POINT_FEATURES: usize = 8;
/// Stride index of the voxels each point stage `k = 1..4` reads.
pub const POINT_STAGE_STRIDE: [usize; 4] = [0, 4, 2, 0];

/// `(c_prev, c)` of point stage `k = 1..4` (index `k - 1`): the width of
/// the point features it starts from and the width it produces.
pub const fn point_stage_widths(w: &[usize; 9]) -> [(usize, usize); 4] {
    [(w[0], w[0]), (w[0], w[4]), (w[4], w[6]), (w[6], w[8])]
}

/// The channels of the skip concatenated in up stage `u = 1..4` (index
/// `u - 1`): down3, down2, down1, the voxel stem.
pub const fn up_skip_width(w: &[usize; 9], u: usize) -> usize {
    w[4 - u]
}

/// A layer name buffer.
pub(crate) type Name = heapless::String<64>;

/// `format!` into a [`Name`] (names are at most ~45 bytes: cannot fail).
pub(crate) fn name(args: core::fmt::Arguments<'_>) -> Name {
    let mut s = Name::new();
    let _ = s.write_fmt(args);
    s
}

/// A residual block: `relu(conv2(relu(conv1(x))) + shortcut(x))`, the
/// shortcut the identity or a linear projection.
pub struct ResBlockWeights<'m, B: Numerics> {
    /// subm k3, ReLU.
    pub conv1: B::SparseConv<'m>,
    /// subm k3, shortcut fused as residual, ReLU.
    pub conv2: B::SparseConv<'m>,
    /// Linear projection of the block input (up stages' first block).
    pub shortcut: Option<B::Linear<'m>>,
}

/// A down stage: `conv` (k2 s2, ReLU), two residual blocks.
pub struct DownStageWeights<'m, B: Numerics> {
    /// The strided conv.
    pub conv: B::SparseConv<'m>,
    /// The residual blocks.
    pub res: [ResBlockWeights<'m, B>; 2],
}

/// An up stage: `deconv` (transposed k2, ReLU), concat with the skip, two
/// residual blocks (the first with a shortcut projection), and the linear
/// projection of its output to `D` (V8, V4, V2, V1).
pub struct UpStageWeights<'m, B: Numerics> {
    /// The transposed conv.
    pub deconv: B::SparseConv<'m>,
    /// `[deconv, skip]`.
    pub concat: B::Concat<'m>,
    /// The residual blocks.
    pub res: [ResBlockWeights<'m, B>; 2],
    /// `lidar.v8` / `v4` / `v2` / `v1`.
    pub head: B::Linear<'m>,
}

/// Point-level image fusion after a point stage.
pub struct FusionWeights<'m, B: Numerics> {
    /// Bilinear sampling of I4 (`lidar.fusion{k}.image`).
    pub image: B::Sample<'m>,
    /// `mlp_fusion.fc1_point` (`c -> c`, bias, identity).
    pub fc1_point: B::Linear<'m>,
    /// `mlp_fusion.fc1_image` (`D -> c`, no bias, `fc1_point` fused as
    /// residual, ReLU): fc1 of `[Z+, image]` split in two.
    pub fc1_image: B::Linear<'m>,
    /// `mlp_fusion.fc2` (ReLU), `mlp_fusion.fc3` (identity, output at the
    /// parameters of `lidar.fusion{k}`).
    pub fusion: [B::Linear<'m>; 2],
    /// `mlp_pseudo.fc1`, `fc2` (ReLU), `fc3` (identity, output at the
    /// parameters of `lidar.fusion{k}`).
    pub pseudo: [B::Linear<'m>; 3],
}

/// One point stage `k`: `Z_k = v2p(voxels) + relu(mlp(Z_{k-1}))`, the
/// image fusion, and (stages 1..3) the re-voxelisation of the fused points.
pub struct PointStageWeights<'m, B: Numerics> {
    /// `lidar.point{k}.v2p`.
    pub v2p: B::VoxelToPoint<'m>,
    /// `lidar.point{k}.mlp` (ReLU).
    pub mlp: B::Linear<'m>,
    /// `lidar.point{k}` (identity add).
    pub add: B::Add<'m>,
    /// `lidar.fusion{k}.*`.
    pub fusion: FusionWeights<'m, B>,
    /// `lidar.point{k}.p2v` (stages 1..3).
    pub p2v: Option<B::ScatterMean<'m>>,
}

/// Every prepared layer of the LiDAR backbone.
pub struct LidarWeights<'m, B: Numerics> {
    /// `D`.
    pub d_model: usize,
    /// The nine channel widths.
    pub widths: [usize; 9],
    /// `lidar.point_stem.fc1`, `fc2` (ReLU).
    pub point_stem: [B::Linear<'m>; 2],
    /// `lidar.p2v.s1`.
    pub p2v: B::ScatterMean<'m>,
    /// `lidar.stem.conv1`, `conv2` (subm k3, ReLU).
    pub stem: [B::SparseConv<'m>; 2],
    /// Point stages 1..4.
    pub points: [PointStageWeights<'m, B>; 4],
    /// Down stages 1..4.
    pub down: [DownStageWeights<'m, B>; 4],
    /// Up stages 1..4.
    pub up: [UpStageWeights<'m, B>; 4],
    /// `lidar.z` (`w8 -> D`, identity).
    pub z: B::Linear<'m>,
}

const RELU: Activation = Activation::Relu;
const IDENT: Activation = Activation::Identity;

const fn subm(c_in: usize, c_out: usize) -> SparseConvDims {
    SparseConvDims {
        volume: SUBM3_VOLUME,
        c_in,
        c_out,
    }
}

const fn k2(c_in: usize, c_out: usize) -> SparseConvDims {
    SparseConvDims {
        volume: K2_VOLUME,
        c_in,
        c_out,
    }
}

fn incomplete() -> Error {
    Error::InvalidParameter {
        what: "lidar.weights",
        reason: "internal: stage list incomplete",
    }
}

/// The model and arena the branch's layers load from, and the two layer
/// shapes most of them have (a biased linear layer without residual, a ReLU
/// sparse conv).
struct Loader<'a, 'm, B> {
    m: &'a Model<'m>,
    arena: &'a mut Arena<'m>,
    backend: PhantomData<B>,
}

impl<'m, B: Load> Loader<'_, 'm, B> {
    /// Linear layer `name` with bias, no residual.
    fn dense(
        &mut self,
        name: &str,
        dims: (usize, usize),
        input: B::Params,
        act: Activation,
    ) -> Result<B::Linear<'m>> {
        <B as Load>::linear(self.m, self.arena, name, dims, true, input, None, act)
    }

    /// Sparse conv `name` with ReLU.
    fn conv(
        &mut self,
        name: &str,
        dims: SparseConvDims,
        input: B::Params,
        residual: Option<B::Params>,
    ) -> Result<B::SparseConv<'m>> {
        <B as Load>::sparse_conv(self.m, self.arena, name, dims, input, residual, RELU)
    }
}

/// Two residual blocks at width `c` whose input has parameters `input`
/// and `c_in` channels (`c_in != c` adds the shortcut projection of the
/// first block). Returns the blocks and the output parameters.
fn load_res<'m, B: Load>(
    ld: &mut Loader<'_, 'm, B>,
    prefix: &str,
    (c_in, c): (usize, usize),
    input: B::Params,
) -> Result<([ResBlockWeights<'m, B>; 2], B::Params)> {
    let mut blocks: heapless::Vec<ResBlockWeights<'m, B>, 2> = heapless::Vec::new();
    let mut x = input;
    for r in 1..=2 {
        let ci = if r == 1 { c_in } else { c };
        let layer = |leaf: &str| name(format_args!("{prefix}.res{r}.{leaf}"));
        let conv1 = ld.conv(&layer("conv1"), subm(ci, c), x, None)?;
        let shortcut = if ci != c {
            Some(ld.dense(&layer("shortcut"), (ci, c), x, IDENT)?)
        } else {
            None
        };
        let res = match &shortcut {
            Some(s) => s.out_params(),
            None => x,
        };
        let conv2 = ld.conv(&layer("conv2"), subm(c, c), conv1.out_params(), Some(res))?;
        x = conv2.out_params();
        let _ = blocks.push(ResBlockWeights {
            conv1,
            conv2,
            shortcut,
        });
    }
    Ok((blocks.into_array().map_err(|_| incomplete())?, x))
}

const fn res_plan(plan: ArenaPlan, c_in: usize, c: usize, int8: bool) -> ArenaPlan {
    let mut p = plan;
    let mut r = 1;
    while r <= 2 {
        let ci = if r == 1 { c_in } else { c };
        p = sparse_conv_load_plan(p, subm(ci, c), int8);
        if ci != c && int8 {
            p = linear_load_plan(p, c);
        }
        p = sparse_conv_load_plan(p, subm(c, c), int8);
        r += 1;
    }
    p
}

/// The parameters of the tensors a point stage reads: the voxel features
/// (v2p), `Z_{k-1}` and the camera map I4.
#[derive(Clone, Copy)]
struct StageInputs<P> {
    voxels: P,
    z: P,
    image: P,
}

/// Loads point stage `k` (1..4) of widths `(c_prev, c)` and query width
/// `d` on `inputs`.
fn load_point_stage<'m, B: Load>(
    ld: &mut Loader<'_, 'm, B>,
    k: usize,
    (c_prev, c): (usize, usize),
    d: usize,
    inputs: StageInputs<B::Params>,
) -> Result<PointStageWeights<'m, B>> {
    let m = ld.m;
    let v2p = <B as Load>::v2p(m, &name(format_args!("lidar.point{k}.v2p")), inputs.voxels)?;
    let mlp = ld.dense(
        &name(format_args!("lidar.point{k}.mlp")),
        (c_prev, c),
        inputs.z,
        RELU,
    )?;
    let (v, p) = (v2p.out_params(), mlp.out_params());
    let add = <B as Load>::add(m, &name(format_args!("lidar.point{k}")), v, p, IDENT)?;
    let zk = add.out_params();
    let out = name(format_args!("lidar.fusion{k}"));
    let fname = |leaf: &str| name(format_args!("lidar.fusion{k}.{leaf}"));
    let sample = <B as Load>::sample(m, &fname("image"), inputs.image)?;
    let fc1_point = ld.dense(&fname("mlp_fusion.fc1_point"), (c, c), zk, IDENT)?;
    // fc1 of [Z+, image] split in two: the image half, no bias, adds the
    // point half as its residual.
    let fc1_image = <B as Load>::linear(
        m,
        ld.arena,
        &fname("mlp_fusion.fc1_image"),
        (d, c),
        false,
        sample.out_params(),
        Some(fc1_point.out_params()),
        RELU,
    )?;
    let f2 = ld.dense(
        &fname("mlp_fusion.fc2"),
        (c, c),
        fc1_image.out_params(),
        RELU,
    )?;
    // Both fc3 write `lidar.fusion{k}` at one scale (see the module doc).
    let (f3_name, p3_name) = (fname("mlp_fusion.fc3"), fname("mlp_pseudo.fc3"));
    let x = f2.out_params();
    let f3 = B::linear_as(m, ld.arena, &f3_name, &out, (c, c), true, x, None, IDENT)?;
    let p1 = ld.dense(&fname("mlp_pseudo.fc1"), (c, c), zk, RELU)?;
    let p2 = ld.dense(&fname("mlp_pseudo.fc2"), (c, c), p1.out_params(), RELU)?;
    let x = p2.out_params();
    let p3 = B::linear_as(m, ld.arena, &p3_name, &out, (c, c), true, x, None, IDENT)?;
    let fused = p3.out_params();
    let p2v = if k < 4 {
        Some(<B as Load>::scatter_mean(
            m,
            &name(format_args!("lidar.point{k}.p2v")),
            fused,
        )?)
    } else {
        None
    };
    Ok(PointStageWeights {
        v2p,
        mlp,
        add,
        fusion: FusionWeights {
            image: sample,
            fc1_point,
            fc1_image,
            fusion: [f2, f3],
            pseudo: [p1, p2, p3],
        },
        p2v,
    })
}

/// Arena bytes of [`load_point_stage`] for stage width `c`.
const fn point_stage_plan(plan: ArenaPlan, c: usize, int8: bool) -> ArenaPlan {
    if !int8 {
        return plan;
    }
    // mlp, fc1_point, fc1_image, fc2, fc3, pseudo fc1..fc3: all c_out = c.
    let mut p = plan;
    let mut i = 0;
    while i < 8 {
        p = linear_load_plan(p, c);
        i += 1;
    }
    p
}

/// Output parameters of a point stage (those of `lidar.fusion{k}`).
fn fused_params<B: Numerics>(s: &PointStageWeights<'_, B>) -> B::Params {
    s.fusion.pseudo[2].out_params()
}

/// Loads every layer of the backbone from `m` (config `m.config()`),
/// in the order documented in [`crate::graph::lidar`]; int8 multipliers
/// and the transposed sparse conv weights go into `arena`
/// ([`lidar_load_plan`] bytes exactly).
///
/// Errors: `Error::Tensor` naming the first missing / mismatched tensor,
/// `ArenaTooSmall`, the kernels' parameter errors.
pub fn load_lidar<'m, B: Load>(
    m: &Model<'m>,
    arena: &mut Arena<'m>,
) -> Result<LidarWeights<'m, B>> {
    let cfg = *m.config();
    let w = cfg.widths;
    let d = cfg.d_model;
    let pw = point_stage_widths(&w);
    let input = B::tensor_params(m, POINTS_INPUT)?;
    let image = B::tensor_params(m, IMAGE_I4)?;
    let ld = &mut Loader::<B> {
        m,
        arena,
        backend: PhantomData,
    };
    let fc1 = ld.dense("lidar.point_stem.fc1", (POINT_FEATURES, w[0]), input, RELU)?;
    let fc2 = ld.dense("lidar.point_stem.fc2", (w[0], w[0]), fc1.out_params(), RELU)?;
    let z0 = fc2.out_params();
    let p2v = <B as Load>::scatter_mean(m, "lidar.p2v.s1", z0)?;
    let conv1 = ld.conv("lidar.stem.conv1", subm(w[0], w[0]), p2v.out_params(), None)?;
    let conv2 = ld.conv(
        "lidar.stem.conv2",
        subm(w[0], w[0]),
        conv1.out_params(),
        None,
    )?;
    let stem_out = conv2.out_params();

    let mut points: heapless::Vec<PointStageWeights<'m, B>, 4> = heapless::Vec::new();
    let mut downs: heapless::Vec<DownStageWeights<'m, B>, 4> = heapless::Vec::new();
    let mut ups: heapless::Vec<UpStageWeights<'m, B>, 4> = heapless::Vec::new();
    let mut skips: [B::Params; 4] = [stem_out; 4];

    let inputs = |voxels, z| StageInputs { voxels, z, image };
    let s1 = load_point_stage(ld, 1, pw[0], d, inputs(stem_out, z0))?;
    let mut x = match &s1.p2v {
        Some(p) => p.out_params(),
        None => return Err(incomplete()),
    };
    let mut z = fused_params(&s1);
    let _ = points.push(s1);
    for s in 1..=4 {
        let prefix = name(format_args!("lidar.down{s}"));
        let conv_name = name(format_args!("{prefix}.conv"));
        let conv = ld.conv(&conv_name, k2(w[s - 1], w[s]), x, None)?;
        let (res, out) = load_res(ld, &prefix, (w[s], w[s]), conv.out_params())?;
        x = out;
        if s < 4 {
            skips[s] = out;
        }
        let _ = downs.push(DownStageWeights { conv, res });
    }
    let s2 = load_point_stage(ld, 2, pw[1], d, inputs(x, z))?;
    x = match &s2.p2v {
        Some(p) => p.out_params(),
        None => return Err(incomplete()),
    };
    z = fused_params(&s2);
    let _ = points.push(s2);
    for u in 1..=4 {
        let prefix = name(format_args!("lidar.up{u}"));
        let c = w[4 + u];
        let cs = up_skip_width(&w, u);
        let deconv_name = name(format_args!("{prefix}.deconv"));
        let deconv = ld.conv(&deconv_name, k2(w[3 + u], c), x, None)?;
        let concat_name = name(format_args!("{prefix}.concat"));
        let concat = <B as Load>::concat(m, &concat_name, deconv.out_params(), skips[4 - u])?;
        let (res, out) = load_res(ld, &prefix, (c + cs, c), concat.out_params())?;
        let heads = ["v8", "v4", "v2", "v1"];
        let head = ld.dense(
            &name(format_args!("lidar.{}", heads[u - 1])),
            (c, d),
            out,
            IDENT,
        )?;
        x = out;
        let _ = ups.push(UpStageWeights {
            deconv,
            concat,
            res,
            head,
        });
        if u == 2 || u == 4 {
            let k = if u == 2 { 3 } else { 4 };
            let st = load_point_stage(ld, k, pw[k - 1], d, inputs(x, z))?;
            if let Some(p) = &st.p2v {
                x = p.out_params();
            }
            z = fused_params(&st);
            let _ = points.push(st);
        }
    }
    let zl = ld.dense("lidar.z", (w[8], d), z, IDENT)?;
    Ok(LidarWeights {
        d_model: d,
        widths: w,
        point_stem: [fc1, fc2],
        p2v,
        stem: [conv1, conv2],
        points: points.into_array().map_err(|_| incomplete())?,
        down: downs.into_array().map_err(|_| incomplete())?,
        up: ups.into_array().map_err(|_| incomplete())?,
        z: zl,
    })
}

const fn lin(p: ArenaPlan, c_out: usize, int8: bool) -> ArenaPlan {
    if int8 {
        linear_load_plan(p, c_out)
    } else {
        p
    }
}

/// Appends the exact arena bytes of [`load_lidar`] for `cfg` to `plan`
/// (`int8`: the int8 loader; otherwise the f32 one, which carves only the
/// transposed sparse conv weights).
pub const fn lidar_load_plan(
    plan: ArenaPlan,
    cfg: &crate::config::Config,
    int8: bool,
) -> ArenaPlan {
    let w = cfg.widths;
    let d = cfg.d_model;
    let pw = point_stage_widths(&w);
    let mut p = lin(lin(plan, w[0], int8), w[0], int8);
    p = sparse_conv_load_plan(p, subm(w[0], w[0]), int8);
    p = sparse_conv_load_plan(p, subm(w[0], w[0]), int8);
    p = point_stage_plan(p, pw[0].1, int8);
    let mut s = 1;
    while s <= 4 {
        p = sparse_conv_load_plan(p, k2(w[s - 1], w[s]), int8);
        p = res_plan(p, w[s], w[s], int8);
        s += 1;
    }
    p = point_stage_plan(p, pw[1].1, int8);
    let mut u = 1;
    while u <= 4 {
        let c = w[4 + u];
        p = sparse_conv_load_plan(p, k2(w[3 + u], c), int8);
        p = res_plan(p, c + up_skip_width(&w, u), c, int8);
        p = lin(p, d, int8);
        if u == 2 {
            p = point_stage_plan(p, pw[2].1, int8);
        } else if u == 4 {
            p = point_stage_plan(p, pw[3].1, int8);
        }
        u += 1;
    }
    lin(p, d, int8)
}

/// Exact arena bytes of [`load_lidar`] from an aligned start.
pub const fn lidar_load_bytes(cfg: &crate::config::Config, int8: bool) -> usize {
    lidar_load_plan(ArenaPlan::new(), cfg, int8).bytes()
}
