//! Weights, loader and exact arena plans of the panoptic decoder.

use super::{IMAGE_NAMES, POS_NAMES};
use crate::arena::{Arena, ArenaPlan};
use crate::config::Config;
use crate::error::Result;
use crate::fixedpoint::Activation;
use crate::graph::backend::{mask_logits_i8_scratch_bytes, Numerics, OutParams};
use crate::graph::decoder::{
    fusion_block_load_plan, fusion_block_plan, load_fusion_block, FusionBlockDims,
    FusionBlockSources, FusionBlockWeights,
};
use crate::graph::heads::mask_pool_plan;
use crate::graph::load::{linear_load_plan, mask_head_load_plan, Load};
use crate::kernels::posenc::{PosEnc, POSENC_MAX_ABS_FREQ};
use crate::model::{Model, TensorName, TensorProblem};

/// The Fourier matrix `B` of the positional encoding: f32 `[D/4, 3]`,
/// row-major, cycles per metre (both precisions).
pub const POSENC_FOURIER: &str = "decoder.posenc.fourier";
/// The depth frequencies `f` of the positional encoding: f32 `[D/4]`,
/// cycles per metre (both precisions).
pub const POSENC_DEPTH: &str = "decoder.posenc.depth";

/// The f32 tensor `name` of `shape`, every value finite with `|v| <=`
/// [`POSENC_MAX_ABS_FREQ`]; otherwise `Tensor { name, BadValue }`.
fn posenc_tensor<'m>(m: &Model<'m>, name: &str, shape: &[usize]) -> Result<&'m [f32]> {
    let v = m.f32(name, shape)?;
    if v.iter()
        .any(|x| !(x.is_finite() && x.abs() <= POSENC_MAX_ABS_FREQ))
    {
        return Err(crate::Error::Tensor {
            name: TensorName::new(name),
            problem: TensorProblem::BadValue,
        });
    }
    Ok(v)
}

const MASK_NAMES: [&str; 5] = [
    "decoder.head0.mask_logits",
    "decoder.head1.mask_logits",
    "decoder.head2.mask_logits",
    "decoder.head3.mask_logits",
    "decoder.head4.mask_logits",
];
const POOL_NAMES: [&str; 4] = [
    "decoder.head0.mask_pool.s8",
    "decoder.head1.mask_pool.s4",
    "decoder.head2.mask_pool.s2",
    "decoder.head3.mask_pool.s1",
];
const CLASS_NAME: &str = "decoder.head4.class_logits";

/// The capacities the decoder enforces, per block (from the model's
/// [`Config`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct DecoderLimits {
    /// Points of a clip (two scans): `2 x max_points`.
    pub max_points: usize,
    /// Voxels per block stride (8, 4, 2, 1).
    pub max_voxels: [usize; 4],
    /// Cameras.
    pub max_cameras: usize,
    /// Image feature rows `M_s` per stride (all cameras, both maps).
    pub max_projections: usize,
}

impl DecoderLimits {
    /// The limits of `cfg` (`max_voxels` of strides 8, 4, 2, 1 from
    /// [`STRIDES`](crate::config::STRIDES) `[1, 2, 4, 8, 16]`).
    pub const fn from_config(cfg: &Config) -> Self {
        let c = &cfg.capacities;
        DecoderLimits {
            max_points: c.max_points.saturating_mul(2),
            max_voxels: [
                c.max_voxels[3],
                c.max_voxels[2],
                c.max_voxels[1],
                c.max_voxels[0],
            ],
            max_cameras: c.max_cameras,
            max_projections: c.max_projections,
        }
    }
}

/// Output parameters of the decoder's inputs' producers (f32: `()`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PanopticDecoderInputParams<P> {
    /// Point features `Z`.
    pub points: P,
    /// Voxel features `V_8, V_4, V_2, V_1`.
    pub voxels: [P; 4],
    /// Every camera's I4 map.
    pub i4: P,
    /// Every camera's I8 map.
    pub i8: P,
}

impl<P: Copy> PanopticDecoderInputParams<P> {
    /// Every input with parameters `p` (f32: `uniform(())`).
    pub fn uniform(p: P) -> Self {
        PanopticDecoderInputParams {
            points: p,
            voxels: [p; 4],
            i4: p,
            i8: p,
        }
    }
}

/// Parameters of the decoder's outputs.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PanopticDecoderParams<P> {
    /// Final queries (`decoder.block3.norm6`).
    pub queries: P,
    /// Final mask logits (`decoder.head4.mask_logits`).
    pub mask_logits: P,
    /// Class logits (`decoder.head4.class_logits`).
    pub class_logits: P,
}

/// The prepared decoder (borrowing the model's tensors and the load
/// arena for `'m`).
pub struct PanopticDecoderWeights<'m, B: Numerics> {
    /// The model's config (sizes of the scratch plan).
    pub config: Config,
    /// `D`.
    pub d: usize,
    /// `T`.
    pub t: usize,
    /// `C + 1` class logits per query.
    pub classes1: usize,
    /// Capacities.
    pub limits: DecoderLimits,
    /// Positional encoding (`decoder.posenc.fourier` / `.depth`, borrowed
    /// from the model).
    pub posenc: PosEnc<'m>,
    /// Learned queries `T x D`.
    pub queries: &'m [B::Elem],
    /// Their parameters.
    pub queries_params: B::Params,
    /// Learned query positional embedding `T x D`.
    pub query_pos: &'m [B::Elem],
    /// Its parameters.
    pub query_pos_params: B::Params,
    /// Parameters of `decoder.pos.s{s}` per block.
    pub pos_params: [B::Params; 4],
    /// Samplers of I4 and I8 per block (output `decoder.image.s{s}`).
    pub image: [[B::Sample<'m>; 2]; 4],
    /// Mask heads 0..=4.
    pub mask_heads: [B::MaskHead<'m>; 5],
    /// Mask poolings of heads 0..=3 (into the block strides).
    pub mask_pools: [B::ScatterMean<'m>; 4],
    /// Fusion blocks 0..=3.
    pub blocks: [FusionBlockWeights<'m, B>; 4],
    /// Class head `D -> C + 1`.
    pub class_head: B::Linear<'m>,
}

impl<B: Numerics> PanopticDecoderWeights<'_, B> {
    /// Parameters of the three outputs.
    pub fn output_params(&self) -> PanopticDecoderParams<B::Params> {
        PanopticDecoderParams {
            queries: self.blocks[3].out_params(),
            mask_logits: self.mask_heads[4].out_params(),
            class_logits: self.class_head.out_params(),
        }
    }
}

/// What one block stage loads.
struct Stage<'m, B: Numerics> {
    head: B::MaskHead<'m>,
    pool: B::ScatterMean<'m>,
    pos: B::Params,
    image: [B::Sample<'m>; 2],
    block: FusionBlockWeights<'m, B>,
}

#[allow(clippy::too_many_arguments)]
fn load_stage<'m, B: Load>(
    m: &Model<'m>,
    arena: &mut Arena<'m>,
    b: usize,
    dims: FusionBlockDims,
    t: usize,
    queries: B::Params,
    query_pos: B::Params,
    input: &PanopticDecoderInputParams<B::Params>,
) -> Result<Stage<'m, B>> {
    let head = <B as Load>::mask_head(m, arena, MASK_NAMES[b], (dims.d, t), input.points, queries)?;
    let pool = <B as Load>::scatter_mean(m, POOL_NAMES[b], head.out_params())?;
    let pos = B::tensor_params(m, POS_NAMES[b])?;
    let image = [
        <B as Load>::sample(m, IMAGE_NAMES[b], input.i4)?,
        <B as Load>::sample(m, IMAGE_NAMES[b], input.i8)?,
    ];
    let src = FusionBlockSources {
        queries,
        query_pos: Some(query_pos),
        voxels: input.voxels[b],
        voxel_pos: pos,
        mask: Some(pool.out_params()),
        image: image[0].out_params(),
        image_pos: pos,
        image_mask: Some(pool.out_params()),
    };
    let block = load_fusion_block::<B>(m, arena, b, dims, &src)?;
    Ok(Stage {
        head,
        pool,
        pos,
        image,
        block,
    })
}

/// Loads the decoder of `m` (sizes from its config): every tensor through
/// [`Model`] under the names of the module docs (the fusion blocks':
/// [`crate::graph::decoder`]), first the positional-encoding frequencies
/// [`POSENC_FOURIER`] and [`POSENC_DEPTH`] (f32 in both precisions,
/// borrowed from the model). `input` are the parameters of the inputs'
/// producers. Arena bytes (kept for `'m`): exactly
/// [`panoptic_decoder_load_plan`].
///
/// Errors: [`Error::Tensor`](crate::Error::Tensor) naming a missing or
/// mis-shaped tensor (or bad `.qparams`, or a posenc frequency that is not
/// finite or exceeds [`POSENC_MAX_ABS_FREQ`]: `BadValue`),
/// `ArenaTooSmall`, and the preparation errors of the layers (bad
/// parameters).
pub fn load_panoptic_decoder<'m, B: Load>(
    m: &Model<'m>,
    arena: &mut Arena<'m>,
    input: &PanopticDecoderInputParams<B::Params>,
) -> Result<PanopticDecoderWeights<'m, B>> {
    let cfg = *m.config();
    let (d, t) = (cfg.d_model, cfg.queries);
    let classes1 = cfg.classes.classes() + 1;
    let r = d / 4;
    let bfreq = posenc_tensor(m, POSENC_FOURIER, &[r, 3])?;
    let ffreq = posenc_tensor(m, POSENC_DEPTH, &[r])?;
    let posenc = PosEnc::new(d, bfreq, ffreq)?;
    let (queries, queries_params) = B::embedding(m, "decoder.queries", t, d)?;
    let (query_pos, query_pos_params) = B::embedding(m, "decoder.query_pos", t, d)?;
    let dims = FusionBlockDims {
        d,
        heads: cfg.heads,
        ffn: cfg.ffn,
    };
    let qp = query_pos_params;
    let s0 = load_stage::<B>(m, arena, 0, dims, t, queries_params, qp, input)?;
    let q1 = s0.block.out_params();
    let s1 = load_stage::<B>(m, arena, 1, dims, t, q1, qp, input)?;
    let q2 = s1.block.out_params();
    let s2 = load_stage::<B>(m, arena, 2, dims, t, q2, qp, input)?;
    let q3 = s2.block.out_params();
    let s3 = load_stage::<B>(m, arena, 3, dims, t, q3, qp, input)?;
    let q4 = s3.block.out_params();
    let head4 = <B as Load>::mask_head(m, arena, MASK_NAMES[4], (d, t), input.points, q4)?;
    let class_head = <B as Load>::linear(
        m,
        arena,
        CLASS_NAME,
        (d, classes1),
        true,
        q4,
        None,
        Activation::Identity,
    )?;
    Ok(PanopticDecoderWeights {
        config: cfg,
        d,
        t,
        classes1,
        limits: DecoderLimits::from_config(&cfg),
        posenc,
        queries,
        queries_params,
        query_pos,
        query_pos_params,
        pos_params: [s0.pos, s1.pos, s2.pos, s3.pos],
        image: [s0.image, s1.image, s2.image, s3.image],
        mask_heads: [s0.head, s1.head, s2.head, s3.head, head4],
        mask_pools: [s0.pool, s1.pool, s2.pool, s3.pool],
        blocks: [s0.block, s1.block, s2.block, s3.block],
        class_head,
    })
}

/// Appends the arena bytes [`load_panoptic_decoder`] keeps to `plan`,
/// exactly, in its load order (the posenc frequencies are read in place
/// from the model, no arena); int8 only: per block the mask head (`T`
/// Requants) and the fusion block ([`fusion_block_load_plan`]), the final
/// mask head and the class head (a linear layer of `C + 1` outputs).
pub const fn panoptic_decoder_load_plan(plan: ArenaPlan, cfg: &Config, int8: bool) -> ArenaPlan {
    let (d, t, ffn) = (cfg.d_model, cfg.queries, cfg.ffn);
    let mut p = plan;
    let mut b = 0;
    while b < 4 {
        p = mask_head_load_plan(p, t, int8);
        p = fusion_block_load_plan(p, d, ffn, int8);
        b += 1;
    }
    p = mask_head_load_plan(p, t, int8);
    if int8 {
        p = linear_load_plan(p, cfg.classes.classes() + 1);
    }
    p
}

const fn elems(plan: ArenaPlan, n: usize, int8: bool) -> ArenaPlan {
    if int8 {
        plan.slice::<i8>(n)
    } else {
        plan.slice::<f32>(n)
    }
}

const fn mask_logits_frame(
    plan: ArenaPlan,
    n_points: usize,
    t: usize,
    d: usize,
    int8: bool,
) -> ArenaPlan {
    if int8 && n_points > 0 {
        plan.frame_bytes(mask_logits_i8_scratch_bytes(t, d))
    } else {
        plan
    }
}

/// Appends the forward's scratch frame ([`super::panoptic_decoder`]) to
/// `plan`, exactly, for `n_points` points, `n_voxels[b]` voxels and
/// `n_proj[b]` image feature rows (`M_s`) per block (strides 8, 4, 2, 1),
/// `parts = exec.part_count(T)` and the backend (`int8`). Layout: `T x D`
/// queries; per block one frame of {mask-head scratch, `T x n_s` mask,
/// mask-pool scratch, `n_s x D` encodings, `2 x M_s x D` image features
/// and encodings, the `T x M_s` gathered image mask, a frame of `n_s`
/// pixel positions and indices, the fusion block's frame}; the final mask
/// head's scratch. Monotone in every size,
/// so the plan at the capacities bounds every run
/// ([`panoptic_decoder_capacity_plan`]).
pub const fn panoptic_decoder_scratch_plan(
    plan: ArenaPlan,
    cfg: &Config,
    n_points: usize,
    n_voxels: [usize; 4],
    n_proj: [usize; 4],
    parts: usize,
    int8: bool,
) -> ArenaPlan {
    let (d, t, ffn) = (cfg.d_model, cfg.queries, cfg.ffn);
    let mut inner = elems(ArenaPlan::new(), t * d, int8);
    let mut b = 0;
    while b < 4 {
        let (nv, mr) = (n_voxels[b], n_proj[b]);
        let mut f = mask_logits_frame(ArenaPlan::new(), n_points, t, d, int8);
        f = elems(f, t * nv, int8);
        f = if int8 {
            mask_pool_plan::<i8>(f, nv, t)
        } else {
            mask_pool_plan::<f32>(f, nv, t)
        };
        f = elems(f, nv * d, int8);
        f = elems(f, mr * d, int8);
        f = elems(f, mr * d, int8);
        f = elems(f, t * mr, int8);
        f = f.frame(ArenaPlan::new().slice::<[f32; 2]>(nv).slice::<u32>(nv));
        f = if int8 {
            fusion_block_plan::<i8>(f, d, t, ffn, nv, mr, parts)
        } else {
            fusion_block_plan::<f32>(f, d, t, ffn, nv, mr, parts)
        };
        inner = inner.frame(f);
        b += 1;
    }
    inner = mask_logits_frame(inner, n_points, t, d, int8);
    plan.frame(inner)
}

/// [`panoptic_decoder_scratch_plan`] at the capacities of `cfg`: a clip of
/// `2 x max_points` points, `max_voxels` per stride and `M_s =
/// min(max_projections, 2 x max_cameras x n_s)`: the scratch bound of any
/// run the capacity checks admit.
pub const fn panoptic_decoder_capacity_plan(
    plan: ArenaPlan,
    cfg: &Config,
    parts: usize,
    int8: bool,
) -> ArenaPlan {
    let lim = DecoderLimits::from_config(cfg);
    let mut n_proj = [0usize; 4];
    let mut b = 0;
    while b < 4 {
        let all = lim.max_voxels[b]
            .saturating_mul(2)
            .saturating_mul(lim.max_cameras);
        n_proj[b] = if all < lim.max_projections {
            all
        } else {
            lim.max_projections
        };
        b += 1;
    }
    panoptic_decoder_scratch_plan(
        plan,
        cfg,
        lim.max_points,
        lim.max_voxels,
        n_proj,
        parts,
        int8,
    )
}
