//! The whole panoptic decoder (paper §3.2, DESIGN.md §1) as one graph,
//! generic over [`Numerics`] (loading: [`Load`](crate::graph::load::Load)):
//! positional encodings, image
//! features, the five mask heads with their soft masks, the four fusion
//! blocks and the class head.
//!
//! # What it computes
//! Inputs (from the engine, element type of the backend): point features
//! `Z` (`N x D`, both scans), per fusion stride `s` in [`BLOCK_STRIDES`]
//! (8, 4, 2, 1) the voxel features `V_s` (`n_s x D`), their centres
//! (metres, frame t's sensor frame) and the [`VoxelPoints`] map point ->
//! stride-`s` voxel; `0..K` cameras, each a [`PinholeCamera`] with its I4
//! and I8 maps (`h x w x D`, [`MapGeometry`]).
//!
//! ```text
//! Q_0 = decoder.queries (learned), P = decoder.query_pos (learned)
//! for h in 0..=4:
//!   Mp_h = Z Q_h^T                               decoder.head{h}.mask_logits
//!   if h == 4: break
//!   s = BLOCK_STRIDES[h]
//!   M_h = mean of Mp_h over each stride-s voxel  decoder.head{h}.mask_pool.s{s}  (T x n_s)
//!   E_s = posenc(centres_s)                      decoder.pos.s{s}                (n_s x D)
//!   F_s = bilinear(I4), bilinear(I8) at every valid projection of a centre
//!                                                decoder.image.s{s}              (M_s x D)
//!   v(j) = the voxel of F_s row j
//!   Q_{h+1} = fusion_block_h(Q_h, P, V_s, E_s, M_h, F_s, E_s[v(j)], M_h[:, v(j)])
//! class logits = Linear(Q_4)                     decoder.head4.class_logits     (T x (C+1))
//! ```
//!
//! - **Heads**: `Mp = Z . Q^T` directly on the current queries, with no
//!   LayerNorm or MLP in front (the paper's Eq. 1 and DESIGN.md; every
//!   fusion block already ends in a LayerNorm, and head 0 runs on the
//!   learned queries). Class logits only for the final head (`h = 4`):
//!   only the final queries are classified (panoptic inference and TAM
//!   use `Q_4`, `Mp_4` and the class logits).
//! - **Soft mask**: block `b` uses head `b`'s mask logits pooled into
//!   stride `BLOCK_STRIDES[b]` (the paper's `M_v`, computed from the
//!   queries entering the block) in both cross-attentions (Eq. 3): as is
//!   in the voxel cross-attention, with the learned
//!   `decoder.block{b}.xattn_voxel.attn.alpha`; in the image
//!   cross-attention each image feature row `j` takes the mask column of
//!   its voxel, `M_h[:, v(j)]` (gathered into a `T x M_s` buffer; int8: the
//!   int8 values, exact, with the pool's parameters), with its own learned
//!   `decoder.block{b}.xattn_image.attn.alpha`. Nothing new is observed or
//!   calibrated: the gathered mask is a copy of `decoder.head{b}.mask_pool.s{s}`.
//! - **Positional encodings** ([`crate::kernels::posenc`]): `D/2` Fourier
//!   features of xyz and `D/2` of the depth, with the frequencies of the
//!   model tensors [`POSENC_FOURIER`] (`decoder.posenc.fourier`, f32
//!   `[D/4, 3]` row-major, cycles per metre) and [`POSENC_DEPTH`]
//!   (`decoder.posenc.depth`, f32 `[D/4]`), f32 in float and int8 models
//!   alike, read in place (checked at load: finite, `|v| <=`
//!   [`POSENC_MAX_ABS_FREQ`](crate::kernels::posenc::POSENC_MAX_ABS_FREQ)).
//!   The seeded model stores the deterministic defaults of
//!   [`posenc_default_params`](crate::kernels::posenc::posenc_default_params).
//!   int8: quantised directly into `decoder.pos.s{s}.qparams`.
//! - **Image features**: for camera `k = 0..K` in order, for every voxel
//!   centre (in voxel order) with a valid projection (`PinholeCamera::project`),
//!   one row sampled from I4, and one from I8, at the projected pixel. Row
//!   layout: camera 0's I4 rows, camera 0's I8 rows, camera 1's I4 rows, ...
//!   `image_pos` holds the same rows of `decoder.pos.s{s}` (the encoding of
//!   each feature's voxel) and `image_mask` the same columns of the pooled
//!   mask (`T x M_s`, row-major). int8: both maps are sampled into
//!   `decoder.image.s{s}.qparams`; `image_pos` keeps the parameters of
//!   `decoder.pos.s{s}` (an exact gather). `M_s <= 2 n_s K` rows, at most
//!   `cfg.capacities.max_projections` (else `CapacityExceeded` naming
//!   `decoder.image.s{s}`). `M_s = 0` (no cameras): the image
//!   cross-attention attends to nothing (see [`crate::graph::decoder`],
//!   "No image features").
//!
//! # Learned queries
//! `decoder.queries` and `decoder.query_pos`, `[T, D]`: f32 models store
//! them as f32; int8 models as **int8 `[T, D]` activations** (per tensor,
//! with a zero point) plus `{name}.qparams` (f32 `[scale, zero_point]`),
//! i.e. exactly what a calibrated int8 layer output would hold. Both are
//! shown to the observer first, as `decoder.queries` / `decoder.query_pos`
//! (so calibration sees their ranges).
//!
//! # Layer names (stable; observed in this order)
//! `decoder.queries`, `decoder.query_pos`; then for `b = 0..4` with
//! `s = BLOCK_STRIDES[b]`: `decoder.head{b}.mask_logits` `[N, T]`,
//! `decoder.head{b}.mask_pool.s{s}` `[T, n_s]`, `decoder.pos.s{s}`
//! `[n_s, D]`, `decoder.image.s{s}` `[M_s, D]`, the block's
//! `decoder.block{b}.*` (see [`crate::graph::decoder`]); finally
//! `decoder.head4.mask_logits` `[N, T]` and `decoder.head4.class_logits`
//! `[T, C + 1]`.
//!
//! # Inputs' parameters
//! The int8 loader needs the parameters of the decoder's inputs (`Z`,
//! `V_s`, I4, I8): the engine passes the output parameters of their
//! producers ([`PanopticDecoderInputParams`]), so nothing is stored twice.
//! Every camera's I4 (resp. I8) map has the same parameters (one image
//! network).
//!
//! # Memory
//! Weights: [`panoptic_decoder_load_plan`] (the int8 multipliers; the
//! posenc frequencies and f32 weights are read in place). Forward:
//! [`panoptic_decoder_scratch_plan`], one frame released on return. The
//! mask logits of heads 0..3 are computed into the caller's mask-logits
//! buffer (head 4 overwrites them), so no `N x T` scratch is needed.
//!
//! # Errors, NaN
//! All shapes, capacities (points, voxels per stride, cameras,
//! projections, the attention key bound, the int8 scatter-mean's points
//! per voxel), the voxel centres (finite, `|.| <= 1024 m`) and the arena
//! (the exact scratch plan) are checked before any output is written or
//! any layer observed; every kernel's own conditions are implied by these
//! and by the load-time checks, so a run that passes them completes.
//! Never panics.
//!
//! f32 NaN (or infinity) in the inputs propagates as in the kernels, and
//! the attention spreads it: a NaN in point `i`'s features makes row `i`
//! of every head's mask logits NaN and, pooled, the mask column of `i`'s
//! voxel at every stride; that column enters every query's softmax in the
//! voxel cross-attention (and in the image cross-attention for the image
//! rows of that voxel), so all queries, and then all mask and class
//! logits, become NaN. A NaN in `V_s` or in a sampled map pixel likewise
//! reaches every query (through K+E or V). The engine drops non-finite
//! points before the backbone, so this is a defect signal, not a mode of
//! operation.
//!
//! # Partitioning
//! Every kernel splits its output rows through the executor; projection
//! and the row gathers are sequential. Any part count gives bit-identical
//! outputs (f32 included).

mod load;

pub use load::{
    load_panoptic_decoder, panoptic_decoder_capacity_plan, panoptic_decoder_load_plan,
    panoptic_decoder_scratch_plan, DecoderLimits, PanopticDecoderInputParams,
    PanopticDecoderParams, PanopticDecoderWeights, POSENC_DEPTH, POSENC_FOURIER,
};

use crate::arena::Arena;
use crate::error::{check_capacity, check_len, checked_mul, Error, Result};
use crate::exec::Executor;
use crate::graph::backend::{Numerics, Observer, OutParams, PosEncIn, SampleIn};
use crate::graph::ctx::{check_shape, Ctx};
use crate::graph::decoder::{fusion_block, FusionBlockInputs};
use crate::graph::heads::{class_logits, mask_logits, mask_pool};
use crate::kernels::attention::ATTENTION_MAX_KEYS;
use crate::kernels::bilinear::MapGeometry;
use crate::kernels::posenc::POSENC_MAX_ABS_COORD_M;
use crate::kernels::projection::PinholeCamera;
use crate::kernels::scatter_mean::{VoxelPoints, MAX_POINTS_PER_VOXEL_I8};

/// Voxel stride of each fusion block, coarse to fine.
pub const BLOCK_STRIDES: [u32; 4] = [8, 4, 2, 1];

/// `{prefix}.s8`, `.s4`, `.s2`, `.s1`: one name per block, in
/// [`BLOCK_STRIDES`] order.
macro_rules! per_stride {
    ($prefix:literal) => {
        [
            concat!($prefix, ".s8"),
            concat!($prefix, ".s4"),
            concat!($prefix, ".s2"),
            concat!($prefix, ".s1"),
        ]
    };
}

const POS_NAMES: [&str; 4] = per_stride!("decoder.pos");
const IMAGE_NAMES: [&str; 4] = per_stride!("decoder.image");
const HEAD_PREFIXES: [&str; 5] = [
    "decoder.head0",
    "decoder.head1",
    "decoder.head2",
    "decoder.head3",
    "decoder.head4",
];
const VOXELS_WHAT: [&str; 4] = per_stride!("decoder.voxels");
const CENTRES_WHAT: [&str; 4] = per_stride!("decoder.centres");
const MAP_WHAT: [&str; 4] = per_stride!("decoder.voxel_points");

/// One fusion stride's inputs.
#[derive(Clone, Copy, Debug)]
pub struct DecoderStride<'a, T> {
    /// Voxel features `V_s`, `n_s x D` (`n_s = map.n_voxels()`).
    pub voxels: &'a [T],
    /// Voxel centres (x, y, z metres), `n_s`.
    pub centres: &'a [[f32; 3]],
    /// Point -> voxel of this stride (over the decoder's `N` points).
    pub map: VoxelPoints<'a>,
}

/// One camera's inputs.
#[derive(Clone, Copy, Debug)]
pub struct DecoderCamera<'a, T> {
    /// The checked camera (frame t's sensor frame to pixels).
    pub camera: &'a PinholeCamera,
    /// The stride-4 map, `h x w x D`.
    pub i4: &'a [T],
    /// Its geometry (`channels == D`).
    pub i4_geom: MapGeometry,
    /// The stride-8 map.
    pub i8: &'a [T],
    /// Its geometry.
    pub i8_geom: MapGeometry,
}

/// The decoder's inputs.
#[derive(Clone, Copy, Debug)]
pub struct PanopticDecoderInputs<'a, T> {
    /// Points `N` (both scans).
    pub n_points: usize,
    /// Point features `Z`, `N x D`.
    pub points: &'a [T],
    /// Strides 8, 4, 2, 1 (block order, [`BLOCK_STRIDES`]).
    pub strides: [DecoderStride<'a, T>; 4],
    /// `0..=max_cameras` cameras.
    pub cameras: &'a [DecoderCamera<'a, T>],
}

/// Caller buffers the decoder writes; their parameters are
/// [`PanopticDecoderWeights::output_params`].
#[derive(Debug)]
pub struct PanopticDecoderOutputs<'a, T> {
    /// Final queries `Q'`, `T x D`.
    pub queries: &'a mut [T],
    /// Final mask logits `Mp = Z Q'^T`, `N x T` (also the scratch of the
    /// earlier heads).
    pub mask_logits: &'a mut [T],
    /// Class logits, `T x (C + 1)`.
    pub class_logits: &'a mut [T],
}

fn check_map(what: &'static str, geom: &MapGeometry, len: usize, d: usize) -> Result<()> {
    let need = geom.check()?;
    check_len(what, d, geom.channels)?;
    check_len(what, need, len)
}

/// Checks every shape, capacity and centre; returns `M_s` per block.
fn check_inputs<B: Numerics>(
    w: &PanopticDecoderWeights<'_, B>,
    x: &PanopticDecoderInputs<'_, B::Elem>,
    o: &PanopticDecoderOutputs<'_, B::Elem>,
) -> Result<[usize; 4]> {
    let (d, t, c1) = (w.d, w.t, w.classes1);
    let lim = &w.limits;
    let n = x.n_points;
    check_capacity("decoder.points", lim.max_points, n)?;
    check_shape("decoder.points", n, d, x.points.len())?;
    check_len("decoder.out.queries", t * d, o.queries.len())?;
    check_shape("decoder.out.mask_logits", n, t, o.mask_logits.len())?;
    check_len("decoder.out.class_logits", t * c1, o.class_logits.len())?;
    check_capacity("decoder.cameras", lim.max_cameras, x.cameras.len())?;
    for cam in x.cameras {
        check_map("decoder.camera.i4", &cam.i4_geom, cam.i4.len(), d)?;
        check_map("decoder.camera.i8", &cam.i8_geom, cam.i8.len(), d)?;
    }
    let mut m_rows = [0usize; 4];
    for (b, st) in x.strides.iter().enumerate() {
        let nv = st.map.n_voxels();
        check_capacity(VOXELS_WHAT[b], lim.max_voxels[b], nv)?;
        check_len(MAP_WHAT[b], n, st.map.n_points())?;
        check_capacity(MAP_WHAT[b], MAX_POINTS_PER_VOXEL_I8, st.map.max_count())?;
        check_len(
            VOXELS_WHAT[b],
            checked_mul(VOXELS_WHAT[b], nv, d)?,
            st.voxels.len(),
        )?;
        check_len(CENTRES_WHAT[b], nv, st.centres.len())?;
        for (i, &v) in st.centres.iter().flatten().enumerate() {
            if !v.is_finite() {
                return Err(Error::NonFinite {
                    what: CENTRES_WHAT[b],
                    index: i,
                });
            }
            if v.abs() > POSENC_MAX_ABS_COORD_M {
                return Err(Error::OutOfRange {
                    what: CENTRES_WHAT[b],
                    index: i,
                    value: v as i64,
                    min: -(POSENC_MAX_ABS_COORD_M as i64),
                    max: POSENC_MAX_ABS_COORD_M as i64,
                });
            }
        }
        let mut rows = 0usize;
        for cam in x.cameras {
            let valid = st
                .centres
                .iter()
                .filter(|c| cam.camera.project(**c).is_valid())
                .count();
            rows = rows.saturating_add(valid.saturating_mul(2));
        }
        check_capacity(IMAGE_NAMES[b], lim.max_projections, rows)?;
        // The attention kernels' key bound (int8 accumulators), for both
        // backends so that f32 and int8 accept the same inputs.
        check_capacity("decoder.keys", ATTENTION_MAX_KEYS, nv.max(rows))?;
        m_rows[b] = rows;
    }
    Ok(m_rows)
}

/// What [`image_features`] writes: the sampled rows, their voxels'
/// encodings and the gathered mask columns.
struct ImageRows<'a, T> {
    feats: &'a mut [T],
    pos: &'a mut [T],
    mask: &'a mut [T],
}

/// Samples stride `b`'s image features and gathers their encodings and
/// mask columns. `image` and `image_pos` hold exactly the `M_s` rows
/// [`check_inputs`] counted (`mr`), `image_mask` the `T x M_s` gathered
/// mask (from `mask`, `T x n_s`); scratch: one frame of `n_s` positions and `n_s`
/// voxel indices.
fn image_features<B: Numerics, E: Executor>(
    (exec, arena): (&E, &mut Arena<'_>),
    (samplers, cameras): (&[B::Sample<'_>; 2], &[DecoderCamera<'_, B::Elem>]),
    centres: &[[f32; 3]],
    (pos, mask): (&[B::Elem], &[B::Elem]),
    (d, mr): (usize, usize),
    out: ImageRows<'_, B::Elem>,
) -> Result<()> {
    let ImageRows {
        feats: image,
        pos: image_pos,
        mask: image_mask,
    } = out;
    let nv = centres.len();
    let mut frame = arena.frame();
    let uv = frame.alloc::<[f32; 2]>(nv)?;
    let idx = frame.alloc::<u32>(nv)?;
    // Unreachable after check_inputs (same projections, same count); kept
    // so a mismatch is an error, never a panic.
    let got = image.len();
    let short = || Error::ShapeMismatch {
        what: "decoder.image",
        expected: 0,
        got,
    };
    let mut row = 0usize;
    for cam in cameras {
        let mut k = 0usize;
        for (v, c) in centres.iter().enumerate() {
            let p = cam.camera.project(*c);
            if p.is_valid() {
                if let (Some(s), Some(i)) = (uv.get_mut(k), idx.get_mut(k)) {
                    *s = [p.u, p.v];
                    // v < n_s <= max_voxels <= 2^25: fits u32.
                    *i = v as u32;
                }
                k += 1;
            }
        }
        let pos_k = uv.get(..k).ok_or_else(short)?;
        let (a, b, c) = (row * d, (row + k) * d, (row + 2 * k) * d);
        let out4 = image.get_mut(a..b).ok_or_else(short)?;
        let at = |map, geom| SampleIn {
            map,
            geom,
            positions: pos_k,
        };
        B::sample(exec, &samplers[0], at(cam.i4, &cam.i4_geom), out4)?;
        let out8 = image.get_mut(b..c).ok_or_else(short)?;
        B::sample(exec, &samplers[1], at(cam.i8, &cam.i8_geom), out8)?;
        let (p4, p8) = image_pos
            .get_mut(a..c)
            .ok_or_else(short)?
            .split_at_mut(b - a);
        for ((&v, r4), r8) in idx
            .get(..k)
            .unwrap_or(&[])
            .iter()
            .zip(p4.chunks_exact_mut(d))
            .zip(p8.chunks_exact_mut(d))
        {
            let v = v as usize;
            let src = pos.get(v * d..(v + 1) * d).ok_or_else(short)?;
            r4.copy_from_slice(src);
            r8.copy_from_slice(src);
        }
        // Mask columns: for every query, I4 row `row + i` and I8 row
        // `row + k + i` take column idx[i] of the pooled mask.
        if nv > 0 && mr > 0 {
            let idx_k = idx.get(..k).unwrap_or(&[]);
            for (m_row, g_row) in mask.chunks_exact(nv).zip(image_mask.chunks_exact_mut(mr)) {
                let (g4, g8) = g_row
                    .get_mut(row..row + 2 * k)
                    .ok_or_else(short)?
                    .split_at_mut(k);
                for ((&v, a), c) in idx_k.iter().zip(g4).zip(g8) {
                    let val = *m_row.get(v as usize).ok_or_else(short)?;
                    *a = val;
                    *c = val;
                }
            }
        }
        row += 2 * k;
    }
    Ok(())
}

/// Runs the whole decoder (see the module docs) on `x`, writing the final
/// queries, mask logits and class logits to `out`. Every named layer goes
/// to `ctx.obs`. Scratch: one frame of `ctx.arena`
/// ([`panoptic_decoder_scratch_plan`] with `parts = exec.part_count(T)`),
/// released on return.
///
/// Errors (shapes and capacities before any work): `CapacityExceeded`
/// (`"decoder.points"`, `"decoder.cameras"`, `"decoder.voxels.s{s}"`,
/// `"decoder.voxel_points.s{s}"`, `"decoder.image.s{s}"`), `ShapeMismatch`
/// (`"decoder.points"`, `"decoder.voxels.s{s}"`, `"decoder.centres.s{s}"`,
/// `"decoder.voxel_points.s{s}"` (a map over another point count),
/// `"decoder.camera.i4"` / `".i8"` (length or channels), `"decoder.out.*"`),
/// the map geometry's `InvalidParameter`, `NonFinite` / `OutOfRange`
/// (`"decoder.centres.s{s}"`); then `ArenaTooSmall` and the kernels'.
pub fn panoptic_decoder<B: Numerics, E: Executor, O: Observer>(
    ctx: &mut Ctx<'_, '_, E, O>,
    w: &PanopticDecoderWeights<'_, B>,
    x: &PanopticDecoderInputs<'_, B::Elem>,
    out: &mut PanopticDecoderOutputs<'_, B::Elem>,
) -> Result<()> {
    let m_rows = check_inputs(w, x, out)?;
    let (d, t, n) = (w.d, w.t, x.n_points);
    // The whole scratch up front (an `ArenaTooSmall` with the root totals
    // before any work).
    let mut n_voxels = [0usize; 4];
    for (nv, st) in n_voxels.iter_mut().zip(&x.strides) {
        *nv = st.map.n_voxels();
    }
    let need = panoptic_decoder_scratch_plan(
        crate::arena::ArenaPlan::new(),
        &w.config,
        n,
        n_voxels,
        m_rows,
        ctx.exec.part_count(t),
        B::INT8,
    )
    .bytes();
    {
        let mut probe = ctx.arena.frame();
        probe.alloc::<u8>(need)?;
    }
    let td = [t, d];
    ctx.observe::<B>("decoder.queries", w.queries_params, w.queries, &td);
    ctx.observe::<B>("decoder.query_pos", w.query_pos_params, w.query_pos, &td);
    let mut frame = ctx.arena.frame();
    let qa = frame.alloc::<B::Elem>(t * d)?;
    let ctx = &mut Ctx::new(ctx.exec, &mut frame, &mut *ctx.obs);
    for b in 0..4 {
        let st = &x.strides[b];
        let nv = st.map.n_voxels();
        let mr = m_rows[b];
        // Queries entering block b and the block's output buffer
        // (ping-pong between `qa` and the caller's `out.queries`, so
        // block 3 ends in `out.queries`).
        let (src, dst): (&[B::Elem], &mut [B::Elem]) = match b {
            0 => (w.queries, &mut *qa),
            1 => (&*qa, &mut *out.queries),
            2 => (&*out.queries, &mut *qa),
            _ => (&*qa, &mut *out.queries),
        };
        let mut f = ctx.arena.frame();
        let ctx = &mut Ctx::new(ctx.exec, &mut f, &mut *ctx.obs);
        let head = (HEAD_PREFIXES[b], &w.mask_heads[b]);
        mask_logits::<B, _, _>(ctx, head, n, (x.points, src), out.mask_logits)?;
        let mask = ctx.arena.alloc::<B::Elem>(t * nv)?;
        let pool = (HEAD_PREFIXES[b], &w.mask_pools[b]);
        let map = (BLOCK_STRIDES[b], &st.map);
        mask_pool::<B, _, _>(ctx, pool, map, t, out.mask_logits, mask)?;
        let pos = ctx.arena.alloc::<B::Elem>(nv * d)?;
        let centres: &[f32] = bytemuck::cast_slice(st.centres);
        let at = PosEncIn {
            params: w.pos_params[b],
            centres,
            n: nv,
        };
        B::posenc(ctx.exec, &w.posenc, at, pos)?;
        ctx.observe::<B>(POS_NAMES[b], w.pos_params[b], pos, &[nv, d]);
        let image = ctx.arena.alloc::<B::Elem>(mr * d)?;
        let image_pos = ctx.arena.alloc::<B::Elem>(mr * d)?;
        let image_mask = ctx.arena.alloc::<B::Elem>(t * mr)?;
        image_features::<B, E>(
            (ctx.exec, &mut *ctx.arena),
            (&w.image[b], x.cameras),
            st.centres,
            (pos, mask),
            (d, mr),
            ImageRows {
                feats: &mut *image,
                pos: &mut *image_pos,
                mask: &mut *image_mask,
            },
        )?;
        let sampled = w.image[b][0].out_params();
        ctx.observe::<B>(IMAGE_NAMES[b], sampled, image, &[mr, d]);
        let inputs = FusionBlockInputs {
            t,
            n: nv,
            m: mr,
            queries: src,
            query_pos: Some(w.query_pos),
            voxels: st.voxels,
            voxel_pos: pos,
            mask: Some(mask),
            image,
            image_pos,
            image_mask: Some(image_mask),
        };
        fusion_block::<B, _, _>(ctx, b, &w.blocks[b], &inputs, dst)?;
    }
    let head = (HEAD_PREFIXES[4], &w.mask_heads[4]);
    mask_logits::<B, _, _>(ctx, head, n, (x.points, out.queries), out.mask_logits)?;
    let class = (HEAD_PREFIXES[4], &w.class_head);
    class_logits::<B, _, _>(ctx, class, t, out.queries, out.class_logits)
}
