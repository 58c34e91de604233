//! The backbone's forward pass ([`lidar_backbone`]) and its exact scratch
//! plan ([`lidar_scratch_plan`]).

use crate::arena::ArenaPlan;
use crate::config::{Config, MAX_CAMERAS};
use crate::error::{check_capacity, check_len, checked_mul, Error, Result};
use crate::exec::{Executor, MAX_PARTS};
use crate::graph::backend::{
    ConcatIn, Numerics, Observer, OutParams, SampleIn, ScatterMeanIn, SparseConvIn, VoxelToPointIn,
};
use crate::graph::ctx::{check_shape, Ctx};
use crate::graph::lidar::geometry::{LidarGeometry, StrideGeometry, N_STRIDES};
use crate::graph::lidar::weights::{
    name, point_stage_widths, DownStageWeights, FusionWeights, LidarWeights, PointStageWeights,
    ResBlockWeights, UpStageWeights, POINT_FEATURES, POINT_STAGE_STRIDE,
};
use crate::kernels::bilinear::MapGeometry;
use crate::kernels::sparse::conv::{sparse_conv_f32_scratch_bytes, sparse_conv_i8_scratch_bytes};
use crate::kernels::sparse::kernel_map::KernelMap;

/// A point's projection into a camera: the camera index and the pixel
/// position `(u, v)` in that camera's input-image pixels (the convention
/// of [`crate::kernels::bilinear`]: pixel `i` covers `[i, i + 1)`).
/// `camera == NO_CAMERA` marks a point without a projection (the type is
/// plain data so the engine can carve per-point tables from its arena).
#[derive(Clone, Copy, Debug, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
#[repr(C)]
pub struct PointPixel {
    /// Index into [`LidarInputs::cameras`], or [`NO_CAMERA`].
    pub camera: u32,
    /// Column, image pixels.
    pub u: f32,
    /// Row, image pixels.
    pub v: f32,
}

/// The camera index of a point with no projection.
pub const NO_CAMERA: u32 = u32::MAX;

impl PointPixel {
    /// No projection.
    pub const NONE: PointPixel = PointPixel {
        camera: NO_CAMERA,
        u: 0.0,
        v: 0.0,
    };

    /// Whether the point has a projection.
    pub fn is_some(&self) -> bool {
        self.camera != NO_CAMERA
    }
}

/// One camera's I4 map (`h4 x w4 x D`, NHWC) and its geometry
/// (`channels == D`; the stride relates map pixels to image pixels).
#[derive(Clone, Copy, Debug)]
pub struct CameraFeatures<'a, T> {
    /// The map, `geom.height * geom.width * D` values (int8: at the
    /// parameters of `image.i4`).
    pub map: &'a [T],
    /// Its shape and stride.
    pub geom: MapGeometry,
}

/// The backbone's per-clip inputs.
#[derive(Clone, Copy, Debug)]
pub struct LidarInputs<'a, T> {
    /// Point features `N x 8` (x, y, z, rel time, intensity, dx, dy, dz),
    /// int8 at the parameters of `input.points`.
    pub points: &'a [T],
    /// Per point its projection or `None` (`N` entries), or empty: no point
    /// has a projection.
    pub pixels: &'a [PointPixel],
    /// The cameras the projections refer to (at most 6).
    pub cameras: &'a [CameraFeatures<'a, T>],
}

/// Where the backbone writes its outputs.
#[derive(Debug)]
pub struct LidarOutputs<'a, T> {
    /// Z, `N x D`.
    pub z: &'a mut [T],
    /// V8, `n_voxels(stride 8) x D`.
    pub v8: &'a mut [T],
    /// V4, `n_voxels(stride 4) x D`.
    pub v4: &'a mut [T],
    /// V2, `n_voxels(stride 2) x D`.
    pub v2: &'a mut [T],
    /// V1, `n_voxels(stride 1) x D`.
    pub v1: &'a mut [T],
}

/// Buffer sizes (elements) of one forward pass.
#[derive(Clone, Copy, Debug)]
struct Sizes {
    /// Each of the four voxel temporaries.
    vx: usize,
    /// The concat buffer.
    vcat: usize,
    /// Point feature width of the three point buffers.
    wz: usize,
}

const fn max(a: usize, b: usize) -> usize {
    if a > b {
        a
    } else {
        b
    }
}

const fn sizes(w: &[usize; 9], nv: &[usize; N_STRIDES]) -> Sizes {
    // Widths of the voxel tensors living at each stride index.
    let at = [
        max(w[0], w[8]),
        max(w[1], w[7]),
        max(w[2], w[6]),
        max(w[3], w[5]),
        w[4],
    ];
    let mut vx = 0;
    let mut i = 0;
    while i < N_STRIDES {
        vx = max(vx, nv[i] * at[i]);
        i += 1;
    }
    let mut vcat = 0;
    let mut u = 1;
    while u <= 4 {
        vcat = max(vcat, nv[4 - u] * (w[4 + u] + w[4 - u]));
        u += 1;
    }
    Sizes {
        vx,
        vcat,
        wz: max(max(w[0], w[4]), max(w[6], w[8])),
    }
}

const fn part_count(parts: usize, rows: usize) -> usize {
    let p = if parts < 1 {
        1
    } else if parts > MAX_PARTS {
        MAX_PARTS
    } else {
        parts
    };
    let r = if rows < 1 { 1 } else { rows };
    if p < r {
        p
    } else {
        r
    }
}

/// Exact scratch bytes of one sparse conv run (frame from its start) with
/// `parts` parts, f32 or int8.
const fn sparse_conv_scratch(c_in: usize, c_out: usize, parts: usize, int8: bool) -> usize {
    if int8 {
        sparse_conv_i8_scratch_bytes(c_in, c_out, parts)
    } else {
        sparse_conv_f32_scratch_bytes(c_in, parts)
    }
}

const fn conv_scratch(c_in: usize, c_out: usize, rows: usize, parts: usize, int8: bool) -> usize {
    if rows == 0 {
        return 0;
    }
    sparse_conv_scratch(c_in, c_out, part_count(parts, rows), int8)
}

/// The largest scratch frame any sparse conv of the pass takes.
const fn max_conv_scratch(
    w: &[usize; 9],
    nv: &[usize; N_STRIDES],
    parts: usize,
    int8: bool,
) -> usize {
    let mut m = conv_scratch(w[0], w[0], nv[0], parts, int8);
    let mut s = 1;
    while s <= 4 {
        m = max(m, conv_scratch(w[s - 1], w[s], nv[s], parts, int8));
        m = max(m, conv_scratch(w[s], w[s], nv[s], parts, int8));
        s += 1;
    }
    let mut u = 1;
    while u <= 4 {
        let (c, rows) = (w[4 + u], nv[4 - u]);
        m = max(m, conv_scratch(w[3 + u], c, rows, parts, int8));
        m = max(m, conv_scratch(c + w[4 - u], c, rows, parts, int8));
        m = max(m, conv_scratch(c, c, rows, parts, int8));
        u += 1;
    }
    m
}

const fn plan_t<T>(
    plan: ArenaPlan,
    cfg: &Config,
    n: usize,
    nv: &[usize; N_STRIDES],
    parts: usize,
    int8: bool,
) -> ArenaPlan {
    let w = cfg.widths;
    let d = cfg.d_model;
    let s = sizes(&w, nv);
    let inner = ArenaPlan::new()
        .slice::<T>(nv[0] * w[0])
        .slice::<T>(nv[1] * w[1])
        .slice::<T>(nv[2] * w[2])
        .slice::<T>(nv[3] * w[3])
        .slice::<T>(s.vx)
        .slice::<T>(s.vx)
        .slice::<T>(s.vx)
        .slice::<T>(s.vx)
        .slice::<T>(s.vcat)
        .slice::<T>(n * s.wz)
        .slice::<T>(n * s.wz)
        .slice::<T>(n * s.wz)
        .slice::<T>(n * d)
        .slice::<u32>(n)
        .slice::<[f32; 2]>(n)
        .frame_bytes(max_conv_scratch(&w, nv, parts, int8));
    plan.frame(inner)
}

/// Appends the exact scratch of [`lidar_backbone`] (one frame, released
/// on return) to `plan`: `n_points` points, `n_voxels` voxels per stride
/// index (as [`LidarGeometry::n_voxels`]), an executor with `parts` parts,
/// int8 (`true`) or f32 elements. Layout: the skips (stem, down1..3
/// outputs), four voxel temporaries of `max_i n_voxels[i] * width_i`, the
/// concat buffer, three point buffers `N x max(w0, w4, w6, w8)`, the
/// sampled image features `N x D`, the fusion order (`N` u32) and pixel
/// positions (`N` `[f32; 2]`), then the largest sparse conv scratch frame.
pub const fn lidar_scratch_plan(
    plan: ArenaPlan,
    cfg: &Config,
    n_points: usize,
    n_voxels: &[usize; N_STRIDES],
    parts: usize,
    int8: bool,
) -> ArenaPlan {
    if int8 {
        plan_t::<i8>(plan, cfg, n_points, n_voxels, parts, int8)
    } else {
        plan_t::<f32>(plan, cfg, n_points, n_voxels, parts, int8)
    }
}

/// Exact bytes of [`lidar_scratch_plan`] from an aligned start.
pub const fn lidar_scratch_bytes(
    cfg: &Config,
    n_points: usize,
    n_voxels: &[usize; N_STRIDES],
    parts: usize,
    int8: bool,
) -> usize {
    lidar_scratch_plan(ArenaPlan::new(), cfg, n_points, n_voxels, parts, int8).bytes()
}

fn short() -> Error {
    Error::InvalidParameter {
        what: "lidar.scratch",
        reason: "internal: buffer shorter than planned",
    }
}

/// `b[..len]` (an error, never a panic, if the buffer is short).
fn pre<T>(b: &mut [T], len: usize) -> Result<&mut [T]> {
    b.get_mut(..len).ok_or_else(short)
}

fn pre_ref<T>(b: &[T], len: usize) -> Result<&[T]> {
    b.get(..len).ok_or_else(short)
}

fn stride<'g, 'a>(g: &'g LidarGeometry<'a>, i: usize) -> Result<&'g StrideGeometry<'a>> {
    g.stride(i).ok_or(Error::InvalidParameter {
        what: "lidar.geometry",
        reason: "stride missing",
    })
}

/// Runs a sparse conv over `map` into the prefix of `out` and observes it.
fn conv_obs<B: Numerics, E: Executor, O: Observer>(
    ctx: &mut Ctx<'_, '_, E, O>,
    l: &B::SparseConv<'_>,
    map: &KernelMap<'_>,
    (input, residual): (&[B::Elem], Option<&[B::Elem]>),
    out: &mut [B::Elem],
    nm: &str,
) -> Result<()> {
    let dims = B::sparse_conv_dims(l);
    let rows = map.n_out();
    let o = pre(out, checked_mul("lidar.conv", rows, dims.c_out)?)?;
    let x = pre_ref(input, checked_mul("lidar.conv", map.n_in(), dims.c_in)?)?;
    let r = match residual {
        Some(r) => Some(pre_ref(r, rows * dims.c_out)?),
        None => None,
    };
    let x = SparseConvIn {
        map,
        input: x,
        residual: r,
    };
    B::sparse_conv(ctx.exec, l, x, o, ctx.arena)?;
    let shape = [rows, dims.c_out];
    ctx.observe::<B>(nm, l.out_params(), o, &shape);
    Ok(())
}

/// Copies `c`-wide rows between `src` and `dst` by `idx`: gather
/// (`dst[k] = src[idx[k]]`) or, with `scatter`, `dst[idx[k]] = src[k]`.
/// Rows out of range are skipped (lengths are checked by the caller).
fn permute_rows<T: Copy>(src: &[T], dst: &mut [T], c: usize, idx: &[u32], scatter: bool) {
    for (k, &p) in idx.iter().enumerate() {
        let p = p as usize;
        let (s, d) = if scatter { (k, p) } else { (p, k) };
        if let (Some(a), Some(b)) = (src.get(s * c..(s + 1) * c), dst.get_mut(d * c..(d + 1) * c)) {
            b.copy_from_slice(a);
        }
    }
}

/// Points grouped for the fusion: `order[..n_plus]` the points with a
/// projection, grouped by camera (ascending point order within a camera),
/// `order[n_plus..]` the others (ascending); `pos[i]` the pixel of
/// `order[i]`; `counts[c]` the points of camera `c`.
struct FusionIndex<'a> {
    order: &'a [u32],
    pos: &'a [[f32; 2]],
    n_plus: usize,
    counts: [usize; MAX_CAMERAS],
}

fn build_index<'a>(
    pixels: &[PointPixel],
    n: usize,
    n_cams: usize,
    order: &'a mut [u32],
    pos: &'a mut [[f32; 2]],
) -> Result<FusionIndex<'a>> {
    let mut counts = [0usize; MAX_CAMERAS];
    let mut k = 0usize;
    for (cam, count) in counts.iter_mut().enumerate().take(n_cams) {
        for (p, px) in pixels.iter().enumerate() {
            if px.is_some() && px.camera as usize == cam {
                if let (Some(o), Some(q)) = (order.get_mut(k), pos.get_mut(k)) {
                    *o = p as u32;
                    *q = [px.u, px.v];
                }
                k += 1;
                *count += 1;
            }
        }
    }
    let n_plus = k;
    for p in 0..n {
        if pixels.get(p).is_none_or(|px| !px.is_some()) {
            if let Some(o) = order.get_mut(k) {
                *o = p as u32;
            }
            k += 1;
        }
    }
    check_len("lidar.fusion.order", n, k)?;
    Ok(FusionIndex {
        order,
        pos,
        n_plus,
        counts,
    })
}

/// What every stage of one run reads: the clip's geometry, the points
/// grouped for the fusion, the cameras and `D`.
struct Run<'g, T> {
    geom: &'g LidarGeometry<'g>,
    fx: &'g FusionIndex<'g>,
    cams: &'g [CameraFeatures<'g, T>],
    d: usize,
}

/// Scratch point buffers of a point stage.
struct PointBufs<'s, T> {
    b1: &'s mut [T],
    b2: &'s mut [T],
    img: &'s mut [T],
}

/// Point-level image fusion of stage `k` on `z` (`n x c`, the stage's
/// `Z_k`), in place: `z` holds the fused features on return. `bufs.b1`,
/// `bufs.b2`: point temporaries; `bufs.img`: the sampled image features.
///
/// Buffers: `b1 = z[order]` (all points grouped: `N+` then `N-`), then `z`
/// is free and serves as the third temporary; each MLP writes its fc3
/// output over its own input rows of `b1`; finally `z[order[i]] = b1[i]`.
fn fusion<B: Numerics, E: Executor, O: Observer>(
    ctx: &mut Ctx<'_, '_, E, O>,
    run: &Run<'_, B::Elem>,
    (k, fw): (usize, &FusionWeights<'_, B>),
    c: usize,
    z: &mut [B::Elem],
    bufs: &mut PointBufs<'_, B::Elem>,
) -> Result<()> {
    let (fx, d) = (run.fx, run.d);
    let n = run.geom.n_points();
    let np = fx.n_plus;
    let nm = n.checked_sub(np).ok_or_else(short)?;
    let fname = |leaf: &str| name(format_args!("lidar.fusion{k}.{leaf}"));
    let order = fx.order.get(..n).ok_or_else(short)?;
    let z = pre(z, n * c)?;
    let grouped = pre(bufs.b1, n * c)?;
    permute_rows(z, grouped, c, order, false);
    let (plus, minus) = grouped.split_at_mut(np * c);
    // Z+ <- MLP_fusion([Z+, bilinear(I4)]), fc1 split into point + image.
    let im = pre(bufs.img, np * d)?;
    let mut off = 0usize;
    for (ci, cam) in run.cams.iter().enumerate() {
        let cnt = fx.counts.get(ci).copied().unwrap_or(0);
        if cnt > 0 {
            let p = fx.pos.get(off..off + cnt).ok_or_else(short)?;
            let o = im.get_mut(off * d..(off + cnt) * d).ok_or_else(short)?;
            let x = SampleIn {
                map: cam.map,
                geom: &cam.geom,
                positions: p,
            };
            B::sample(ctx.exec, &fw.image, x, o)?;
        }
        off += cnt;
    }
    ctx.observe::<B>(&fname("image"), fw.image.out_params(), im, &[np, d]);
    let h = pre(bufs.b2, np * c)?;
    let f1 = &fname("mlp_fusion.fc1_point");
    ctx.linear::<B>(&fw.fc1_point, np, (plus, None), h, f1)?;
    let t = pre(z, np * c)?;
    let f1 = &fname("mlp_fusion.fc1_image");
    ctx.linear::<B>(&fw.fc1_image, np, (im, Some(h)), t, f1)?;
    let h = pre(bufs.b2, np * c)?;
    let f2 = &fname("mlp_fusion.fc2");
    ctx.linear::<B>(&fw.fusion[0], np, (t, None), h, f2)?;
    let f3 = &fname("mlp_fusion.fc3");
    ctx.linear::<B>(&fw.fusion[1], np, (h, None), plus, f3)?;
    // Z- <- MLP_pseudo(Z-).
    let h = pre(bufs.b2, nm * c)?;
    let p1 = &fname("mlp_pseudo.fc1");
    ctx.linear::<B>(&fw.pseudo[0], nm, (minus, None), h, p1)?;
    let t = pre(z, nm * c)?;
    let p2 = &fname("mlp_pseudo.fc2");
    ctx.linear::<B>(&fw.pseudo[1], nm, (h, None), t, p2)?;
    let p3 = &fname("mlp_pseudo.fc3");
    ctx.linear::<B>(&fw.pseudo[2], nm, (t, None), minus, p3)?;
    // Back to the original point order.
    permute_rows(grouped, z, c, order, true);
    let fused = fw.pseudo[2].out_params();
    ctx.observe::<B>(&name(format_args!("lidar.fusion{k}")), fused, z, &[n, c]);
    Ok(())
}

/// Point stage `k`: `Z_k = v2p(vox) + relu(mlp(Z_{k-1}))`, then the fusion;
/// `z` holds `Z_{k-1}` (`n x c_prev`) on entry and the fused `n x c` on
/// return (`Z_k` is written over `Z_{k-1}` once the mlp has read it).
/// With `revox`, the fused points are then re-voxelised into it (p2v at
/// the stage's stride, `n_voxels x c`).
#[allow(clippy::too_many_arguments)]
fn point_stage<B: Numerics, E: Executor, O: Observer>(
    ctx: &mut Ctx<'_, '_, E, O>,
    run: &Run<'_, B::Elem>,
    (k, ps): (usize, &PointStageWeights<'_, B>),
    (c_prev, c): (usize, usize),
    vox: &[B::Elem],
    z: &mut [B::Elem],
    bufs: &mut PointBufs<'_, B::Elem>,
    revox: Option<&mut [B::Elem]>,
) -> Result<()> {
    let geom = run.geom;
    let n = geom.n_points();
    let si = POINT_STAGE_STRIDE.get(k - 1).copied().unwrap_or(0);
    let sg = stride(geom, si)?;
    let nv = sg.n_voxels();
    // Each backend reads its own table (checked up front in lidar_backbone).
    let cf = geom.corners_f32(si).unwrap_or(&[]);
    let cq = geom.corners_q15(si).unwrap_or(&[]);
    let nc = checked_mul("lidar.points", n, c)?;
    let v = pre(bufs.b1, nc)?;
    let x = VoxelToPointIn {
        f32_corners: cf,
        q15_corners: cq,
        voxels: pre_ref(vox, nv * c)?,
        n_voxels: nv,
        channels: c,
    };
    B::v2p(ctx.exec, &ps.v2p, x, v)?;
    let v2p = name(format_args!("lidar.point{k}.v2p"));
    ctx.observe::<B>(&v2p, ps.v2p.out_params(), v, &[n, c]);
    let mo = pre(bufs.b2, nc)?;
    let mlp = name(format_args!("lidar.point{k}.mlp"));
    ctx.linear::<B>(&ps.mlp, n, (pre_ref(z, n * c_prev)?, None), mo, &mlp)?;
    let zk = pre(z, nc)?;
    let pk = name(format_args!("lidar.point{k}"));
    ctx.add::<B>(&ps.add, (v, mo), zk, &pk, &[n, c])?;
    fusion::<B, _, _>(ctx, run, (k, &ps.fusion), c, zk, bufs)?;
    let Some(out) = revox else {
        return Ok(());
    };
    let l = ps.p2v.as_ref().ok_or(Error::InvalidParameter {
        what: "lidar.weights",
        reason: "point stage without p2v",
    })?;
    let o = pre(out, nv * c)?;
    let x = ScatterMeanIn {
        map: sg.voxel_points(),
        x: pre_ref(z, nc)?,
        channels: c,
    };
    B::scatter_mean(ctx.exec, l, x, o)?;
    let p2v = name(format_args!("lidar.point{k}.p2v"));
    ctx.observe::<B>(&p2v, l.out_params(), o, &[nv, c]);
    Ok(())
}

/// One residual block on `x` (`n x c_in`) into `out`; `t` holds conv1's
/// output, `s` the shortcut projection (when the block has one).
fn res_block<B: Numerics, E: Executor, O: Observer>(
    ctx: &mut Ctx<'_, '_, E, O>,
    (prefix, r, rb): (&str, usize, &ResBlockWeights<'_, B>),
    map: &KernelMap<'_>,
    x: &[B::Elem],
    (t, s): (&mut [B::Elem], &mut [B::Elem]),
    out: &mut [B::Elem],
) -> Result<()> {
    let rows = map.n_out();
    let c1 = name(format_args!("{prefix}.res{r}.conv1"));
    conv_obs::<B, _, _>(ctx, &rb.conv1, map, (x, None), t, &c1)?;
    let c = B::sparse_conv_dims(&rb.conv1).c_out;
    let res: &[B::Elem] = match &rb.shortcut {
        Some(l) => {
            let ci = B::linear_dims(l).0;
            let so = pre(s, rows * c)?;
            let sc = name(format_args!("{prefix}.res{r}.shortcut"));
            ctx.linear::<B>(l, rows, (pre_ref(x, rows * ci)?, None), so, &sc)?;
            so
        }
        None => x,
    };
    let c2 = name(format_args!("{prefix}.res{r}.conv2"));
    conv_obs::<B, _, _>(ctx, &rb.conv2, map, (t, Some(res)), out, &c2)
}

/// Down stage `s` (1..4): `input` at stride index `s - 1`, output at `s`
/// into `dest`; `t1..t3` temporaries.
fn down_stage<B: Numerics, E: Executor, O: Observer>(
    ctx: &mut Ctx<'_, '_, E, O>,
    geom: &LidarGeometry<'_>,
    (s, dw): (usize, &DownStageWeights<'_, B>),
    input: &[B::Elem],
    [t1, t2, t3]: [&mut [B::Elem]; 3],
    dest: &mut [B::Elem],
) -> Result<()> {
    let prefix = name(format_args!("lidar.down{s}"));
    let dm = geom.down(s - 1).ok_or_else(short)?;
    let sub = stride(geom, s)?.subm3();
    let conv = name(format_args!("{prefix}.conv"));
    conv_obs::<B, _, _>(ctx, &dw.conv, &dm.down(), (input, None), t1, &conv)?;
    let mut none: [B::Elem; 0] = [];
    res_block(ctx, (&prefix, 1, &dw.res[0]), sub, t1, (t2, &mut none), t3)?;
    res_block(
        ctx,
        (&prefix, 2, &dw.res[1]),
        sub,
        t3,
        (t2, &mut none),
        dest,
    )
}

/// Up stage `u` (1..4): input in `a` (stride index `5 - u`, clobbered),
/// output (stride index `4 - u`) in `t1`, and its projection to D in
/// `head_out`.
fn up_stage<B: Numerics, E: Executor, O: Observer>(
    ctx: &mut Ctx<'_, '_, E, O>,
    geom: &LidarGeometry<'_>,
    (u, uw): (usize, &UpStageWeights<'_, B>),
    (a, skip): (&mut [B::Elem], &[B::Elem]),
    [t1, t2, cat]: [&mut [B::Elem]; 3],
    head_out: &mut [B::Elem],
) -> Result<()> {
    let prefix = name(format_args!("lidar.up{u}"));
    let fine = 4 - u;
    let dm = geom.down(fine).ok_or_else(short)?;
    let up = dm.up();
    let sub = stride(geom, fine)?.subm3();
    let nf = up.n_out();
    let c = B::sparse_conv_dims(&uw.deconv).c_out;
    let cc = B::sparse_conv_dims(&uw.res[0].conv1).c_in;
    let cs = cc.checked_sub(c).ok_or(Error::ShapeMismatch {
        what: "lidar.up.concat",
        expected: c,
        got: cc,
    })?;
    let deconv = name(format_args!("{prefix}.deconv"));
    conv_obs::<B, _, _>(ctx, &uw.deconv, &up, (a, None), t1, &deconv)?;
    let dv = pre_ref(t1, nf * c)?;
    let ct = pre(cat, nf * cc)?;
    let sk = pre_ref(skip, nf * cs)?;
    let x = ConcatIn {
        rows: nf,
        a: dv,
        ca: c,
        b: sk,
        cb: cs,
    };
    B::concat(ctx.exec, &uw.concat, x, ct)?;
    let concat = name(format_args!("{prefix}.concat"));
    ctx.observe::<B>(&concat, uw.concat.out_params(), ct, &[nf, cc]);
    res_block(ctx, (&prefix, 1, &uw.res[0]), sub, ct, (t2, t1), a)?;
    let mut none: [B::Elem; 0] = [];
    let x = pre_ref(a, nf * c)?;
    res_block(ctx, (&prefix, 2, &uw.res[1]), sub, x, (t2, &mut none), t1)?;
    let heads = ["lidar.v8", "lidar.v4", "lidar.v2", "lidar.v1"];
    let head = heads.get(u - 1).copied().unwrap_or("lidar.v");
    ctx.linear::<B>(&uw.head, nf, (pre_ref(t1, nf * c)?, None), head_out, head)
}

/// Runs the LiDAR backbone (layer names and order: see
/// [`crate::graph::lidar`]) on one clip's geometry and inputs, writing Z
/// and V8, V4, V2, V1 into `out`; every named layer output goes to
/// `ctx.obs`. Scratch: one frame of `ctx.arena`
/// ([`lidar_scratch_plan`] with `parts = exec.parts()`), released on
/// return.
///
/// Errors (checked before any work): `ShapeMismatch` for the point
/// features (`"lidar.points"`, `N x 8`), the pixels (`"lidar.pixels"`,
/// `N` or empty), a camera map (`"lidar.camera.map"`, `".channels"`: `D`)
/// or an output (`"lidar.out.z"`, `".v8"`, `".v4"`, `".v2"`, `".v1"`);
/// `CapacityExceeded` (`"lidar.cameras"`, at most 6); `OutOfRange`
/// (`"lidar.pixels.camera"`) for a projection into a camera that is not
/// given; `InvalidParameter` (`"lidar.geometry"`) for a geometry built
/// without the backend's corner tables (f32 or Q0.15, [`Numerics::INT8`]); the
/// camera maps' geometry errors; then `ArenaTooSmall` and the kernels'
/// errors. After an error the outputs are unspecified.
pub fn lidar_backbone<B: Numerics, E: Executor, O: Observer>(
    ctx: &mut Ctx<'_, '_, E, O>,
    w: &LidarWeights<'_, B>,
    geom: &LidarGeometry<'_>,
    x: &LidarInputs<'_, B::Elem>,
    out: LidarOutputs<'_, B::Elem>,
) -> Result<()> {
    let wd = w.widths;
    let d = w.d_model;
    let n = geom.n_points();
    let nv = geom.n_voxels();
    check_shape("lidar.points", n, POINT_FEATURES, x.points.len())?;
    if !x.pixels.is_empty() {
        check_len("lidar.pixels", n, x.pixels.len())?;
    }
    check_capacity("lidar.cameras", MAX_CAMERAS, x.cameras.len())?;
    for cam in x.cameras {
        let len = cam.geom.check()?;
        check_len("lidar.camera.map", len, cam.map.len())?;
        check_len("lidar.camera.channels", d, cam.geom.channels)?;
    }
    if let Some((i, px)) = x
        .pixels
        .iter()
        .enumerate()
        .find(|(_, p)| p.is_some() && p.camera as usize >= x.cameras.len())
    {
        return Err(Error::OutOfRange {
            what: "lidar.pixels.camera",
            index: i,
            value: px.camera as i64,
            min: 0,
            max: x.cameras.len() as i64 - 1,
        });
    }
    let t = geom.tables();
    // f32 reads the f32 corner tables, int8 the Q0.15 ones.
    if !(if B::INT8 { t.q15() } else { t.f32() }) {
        return Err(Error::InvalidParameter {
            what: "lidar.geometry",
            reason: "built without this backend's trilinear corner tables",
        });
    }
    let nd = |what, rows: usize| checked_mul(what, rows, d);
    check_len("lidar.out.z", nd("lidar.out.z", n)?, out.z.len())?;
    check_len("lidar.out.v8", nd("lidar.out.v8", nv[3])?, out.v8.len())?;
    check_len("lidar.out.v4", nd("lidar.out.v4", nv[2])?, out.v4.len())?;
    check_len("lidar.out.v2", nd("lidar.out.v2", nv[1])?, out.v2.len())?;
    check_len("lidar.out.v1", nd("lidar.out.v1", nv[0])?, out.v1.len())?;
    // Buffer sizes: absurd counts or widths fail here, not in an overflow.
    let wsum = wd
        .iter()
        .fold(d, |a, &c| a.saturating_add(c))
        .saturating_mul(2);
    for &v in nv.iter() {
        checked_mul("lidar.voxels", v, wsum)?;
    }
    checked_mul("lidar.points", n, wsum)?;
    let sz = sizes(&wd, &nv);
    let pw = point_stage_widths(&wd);

    let mut f = ctx.arena.frame();
    let s0 = f.alloc::<B::Elem>(nv[0] * wd[0])?;
    let d1 = f.alloc::<B::Elem>(nv[1] * wd[1])?;
    let d2 = f.alloc::<B::Elem>(nv[2] * wd[2])?;
    let d3 = f.alloc::<B::Elem>(nv[3] * wd[3])?;
    let xa = f.alloc::<B::Elem>(sz.vx)?;
    let xb = f.alloc::<B::Elem>(sz.vx)?;
    let xc = f.alloc::<B::Elem>(sz.vx)?;
    let xd = f.alloc::<B::Elem>(sz.vx)?;
    let cat = f.alloc::<B::Elem>(sz.vcat)?;
    let za = f.alloc::<B::Elem>(n * sz.wz)?;
    let mut pb = PointBufs {
        b1: f.alloc::<B::Elem>(n * sz.wz)?,
        b2: f.alloc::<B::Elem>(n * sz.wz)?,
        img: f.alloc::<B::Elem>(n * d)?,
    };
    let order = f.alloc::<u32>(n)?;
    let pos = f.alloc::<[f32; 2]>(n)?;
    let fx = build_index(x.pixels, n, x.cameras.len(), order, pos)?;
    let ctx = &mut Ctx::new(ctx.exec, &mut f, &mut *ctx.obs);
    let run = Run {
        geom,
        fx: &fx,
        cams: x.cameras,
        d,
    };

    // Point stem and p2v into stride 1.
    let g0 = stride(geom, 0)?;
    let h = pre(pb.b1, n * wd[0])?;
    let stem = &w.point_stem;
    ctx.linear::<B>(&stem[0], n, (x.points, None), h, "lidar.point_stem.fc1")?;
    let z0 = pre(za, n * wd[0])?;
    ctx.linear::<B>(&stem[1], n, (h, None), z0, "lidar.point_stem.fc2")?;
    let xv = pre(xa, nv[0] * wd[0])?;
    let x = ScatterMeanIn {
        map: g0.voxel_points(),
        x: z0,
        channels: wd[0],
    };
    B::scatter_mean(ctx.exec, &w.p2v, x, xv)?;
    let p2v = w.p2v.out_params();
    ctx.observe::<B>("lidar.p2v.s1", p2v, xv, &[nv[0], wd[0]]);
    // Voxel stem.
    let sub = g0.subm3();
    conv_obs::<B, _, _>(ctx, &w.stem[0], sub, (xv, None), xb, "lidar.stem.conv1")?;
    conv_obs::<B, _, _>(ctx, &w.stem[1], sub, (xb, None), s0, "lidar.stem.conv2")?;
    // Point stage 1 on the stem output, re-voxelised at stride 1.
    let ps = &w.points;
    point_stage(ctx, &run, (1, &ps[0]), pw[0], s0, za, &mut pb, Some(xa))?;
    // Down stages.
    down_stage(ctx, geom, (1, &w.down[0]), xa, [xb, xc, xd], d1)?;
    down_stage(ctx, geom, (2, &w.down[1]), d1, [xa, xb, xc], d2)?;
    down_stage(ctx, geom, (3, &w.down[2]), d2, [xa, xb, xc], d3)?;
    down_stage(ctx, geom, (4, &w.down[3]), d3, [xa, xb, xc], xd)?;
    // Point stage 2 at the bottleneck, re-voxelised at stride 16.
    point_stage(ctx, &run, (2, &ps[1]), pw[1], xd, za, &mut pb, Some(xa))?;
    // Up stages 1, 2 (outputs in xb, then xa).
    up_stage(ctx, geom, (1, &w.up[0]), (xa, d3), [xb, xc, cat], out.v8)?;
    up_stage(ctx, geom, (2, &w.up[1]), (xb, d2), [xa, xc, cat], out.v4)?;
    // Point stage 3 on up2's output, re-voxelised at stride 4 into xb.
    point_stage(ctx, &run, (3, &ps[2]), pw[2], xa, za, &mut pb, Some(xb))?;
    // Up stages 3, 4 (outputs in xa, then xb).
    up_stage(ctx, geom, (3, &w.up[2]), (xb, d1), [xa, xc, cat], out.v2)?;
    up_stage(ctx, geom, (4, &w.up[3]), (xa, s0), [xb, xc, cat], out.v1)?;
    // Point stage 4 on up4's output, then Z.
    point_stage(ctx, &run, (4, &ps[3]), pw[3], xb, za, &mut pb, None)?;
    let zf = pre_ref(za, n * pw[3].1)?;
    ctx.linear::<B>(&w.z, n, (zf, None), out.z, "lidar.z")
}
