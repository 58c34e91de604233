//! The panoptic decoder's heads (paper §3.2, DESIGN.md §1), generic over a
//! [`HeadBackend`]: mask logits, class logits and the pooling of the mask
//! logits into voxels that the next block's soft-masked cross-attention
//! uses.
//!
//! - [`mask_logits`]: `Mp = Z Q'^T` (`N x T`) from point features `Z`
//!   (`N x D`) and the current queries `Q'` (`T x D`): a linear layer whose
//!   weights are the queries (no bias, no activation).
//! - [`class_logits`]: `Linear(Q')`, `T x (C + 1)` (C classes + no-object),
//!   an ordinary prepared [`Backend::Linear`].
//! - [`mask_pool`]: `M_v` at one stride = mean of `Mp` over each voxel's
//!   points ([`VoxelPoints`] of that stride; a voxel without points gets
//!   real 0), written **transposed, `T x N_v` row-major** (`out[t * N_v +
//!   v]`), which is the `tq x nk` mask layout of
//!   [`AttentionInputs::mask`](crate::kernels::attention::AttentionInputs).
//!
//! # int8 mask logits ([`MaskHeadI8`])
//! `Q'` is an int8 activation at its calibrated per-tensor parameters
//! `(s_q, zp_q)`; the linear kernel wants symmetric weights (zero point 0,
//! `[-127, 127]`) with one scale per output channel. So at every run the
//! queries are requantised, integer only, into symmetric weights with ONE
//! scale for the whole tensor, fixed at prepare from `(s_q, zp_q)`:
//! `s_w = s_q * m / 127`, `m = max(128 + zp_q, 127 - zp_q)` (the largest
//! `|q - zp_q|`, in `[128, 255]`), so the whole calibrated range of `Q'`
//! maps into `[-127, 127]`:
//! `w = clamp(requantize_i8(q - zp_q, s_q / s_w, 0), -127, 127)`
//! (one rounding, half up: `<= 1/2` LSB of `s_w` per weight, i.e.
//! `<= s_q * m / 254` real; the Q0.31 multiplier error adds
//! `<= 255 * 2^-31` LSB). The folded bias is `-zp_z * sum_c w[t][c]`
//! (exact, `|.| <= 128 * 127 * D`), and the pair is handed to the existing
//! [`linear_i8`] kernel ([`LinearI8::new`] validates it, including the
//! accumulator bound `D * 128 * 127 + |bias'| < 2^31`, i.e. `D <= 66051`,
//! which [`MaskHeadI8::prepare`] checks up front). Its epilogue (one
//! multiplier `s_z * s_w / s_out`, repeated for the `T` channels) is derived
//! once at prepare. The output error vs the exact `Z Q'^T` of the
//! dequantised inputs is therefore the linear kernel's `1/2` LSB output
//! rounding plus the weight rounding term `sum_c |z_c| * s_q m / 254 /
//! s_out`.
//!
//! # Layer names (stable)
//! Every graph function takes a name prefix (the panoptic decoder passes
//! `decoder.head{h}`, one per head, so the five heads do not collide):
//! `{prefix}.mask_logits` (`[N, T]`), `{prefix}.class_logits`
//! (`[T, C + 1]`), `{prefix}.mask_pool.s{stride}` (`[T, N_v]`). A prefix
//! longer than [`HEAD_PREFIX_MAX`] bytes is `InvalidParameter`
//! (`"decoder.head.prefix"`), checked before any work.
//!
//! # Loading ([`HeadLoad`])
//! The mask head and the mask pooling are built from a [`Model`] like the
//! [`Load`] layers: f32 needs no tensors; int8 reads `{name}.qparams` of
//! its output (the mask logits `{prefix}.mask_logits`, the pooled mask
//! `{prefix}.mask_pool.s{stride}`) and takes the parameters of its inputs
//! from their producers. Arena bytes: the int8 mask head carves `T`
//! [`Requant`]s ([`mask_head_load_plan`]); the pooling and the f32 head
//! nothing. The class head is an ordinary [`Load::linear`].
//!
//! # Memory
//! [`mask_logits`] takes one frame of `T x D` i8 weights and `T` i32 folded
//! biases (int8 only; f32 needs none): [`mask_logits_i8_scratch_bytes`].
//! [`mask_pool`] takes one frame of `N_v x T` elements (the voxel-major
//! scatter-mean result before the transpose): [`mask_pool_scratch_bytes`].
//! [`class_logits`] needs no scratch.
//!
//! f32 NaN: propagates (as in `linear_f32` / `scatter_mean_f32`): a NaN in
//! point `i`'s features makes row `i` of the mask logits NaN and, pooled,
//! the column of `i`'s voxel; a NaN in a query makes that query's column /
//! row NaN.
//!
//! Partitioning: the linear kernel splits the `N` point rows, the
//! scatter-mean the `N_v` voxel rows; the query requantisation and the
//! transpose are sequential element copies. Any part count gives
//! bit-identical outputs (f32 included).

use core::fmt::Write;

use crate::arena::{Arena, ArenaPlan};
use crate::error::{check_len, checked_mul, Error, Result};
use crate::exec::Executor;
use crate::graph::backend::{Backend, F32Backend, I8Backend, Observer};
use crate::graph::ctx::Ctx;
use crate::graph::load::Load;
use crate::kernels::epilogue::{ActI8, EpilogueI8};
use crate::kernels::linear::{
    check_quant_params, linear_f32, linear_i8, LinearF32, LinearI8, LinearI8Parts,
};
use crate::kernels::scatter_mean::{scatter_mean_f32, scatter_mean_i8, ScatterMeanI8, VoxelPoints};
use crate::model::Model;
use crate::quant::{requantize_i8, Activation, QuantParams, Requant};

/// Largest `D` of the int8 mask head: the accumulator bound
/// `D * 128 * 127 + 128 * 127 * D <= 2^31 - 1` (folded bias included).
pub const MASK_HEAD_I8_MAX_D: usize = (i32::MAX as usize) / (2 * 128 * 127);

/// The head operations a backend adds to [`Backend`] (implemented here for
/// [`F32Backend`] and [`I8Backend`], so `backend.rs` stays unchanged).
pub trait HeadBackend: Backend {
    /// A prepared mask head (`D`, `T`, and for int8 the parameters of `Z`,
    /// `Q'` and the logits).
    type MaskHead<'m>: Sync;
    /// A prepared mask pooling (int8: scatter-mean multiplier and output
    /// parameters).
    type MaskPool<'m>: Sync;

    /// `(D, T)` of a mask head.
    fn mask_head_dims(layer: &Self::MaskHead<'_>) -> (usize, usize);
    /// Output parameters of the mask logits.
    fn mask_head_params(layer: &Self::MaskHead<'_>) -> Self::Params;
    /// Exact scratch bytes [`HeadBackend::mask_logits`] takes from its
    /// arena frame for `t` queries of width `d`.
    fn mask_logits_scratch_bytes(t: usize, d: usize) -> usize;
    /// Output parameters of a mask pooling.
    fn mask_pool_params(layer: &Self::MaskPool<'_>) -> Self::Params;

    /// `out = z q^T` (`n x T`) for `z` `n x D`, `q` `T x D`; scratch from a
    /// frame of `arena`, released on return.
    fn mask_logits<E: Executor>(
        exec: &E,
        layer: &Self::MaskHead<'_>,
        n: usize,
        z: &[Self::Elem],
        q: &[Self::Elem],
        out: &mut [Self::Elem],
        arena: &mut Arena<'_>,
    ) -> Result<()>;

    /// Scatter-mean of `x` (`map.n_points() x channels`) into `out`
    /// (`map.n_voxels() x channels`).
    fn scatter_mean<E: Executor>(
        exec: &E,
        layer: &Self::MaskPool<'_>,
        map: &VoxelPoints<'_>,
        x: &[Self::Elem],
        channels: usize,
        out: &mut [Self::Elem],
    ) -> Result<()>;
}

// ---------------------------------------------------------------------------
// f32
// ---------------------------------------------------------------------------

/// The f32 mask head: only its sizes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct MaskHeadF32 {
    /// Feature width `D`.
    pub d: usize,
    /// Queries `T`.
    pub t: usize,
}

/// The f32 mask pooling has no parameters.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct MaskPoolF32;

impl HeadBackend for F32Backend {
    type MaskHead<'m> = MaskHeadF32;
    type MaskPool<'m> = MaskPoolF32;

    fn mask_head_dims(layer: &MaskHeadF32) -> (usize, usize) {
        (layer.d, layer.t)
    }
    fn mask_head_params(_layer: &MaskHeadF32) {}
    fn mask_logits_scratch_bytes(_t: usize, _d: usize) -> usize {
        0
    }
    fn mask_pool_params(_layer: &MaskPoolF32) {}

    /// `linear_f32` with `q` as the `[T][D]` weights: each logit is the dot
    /// product in channel order `c = 0, 1, ...` (NaN propagates).
    fn mask_logits<E: Executor>(
        exec: &E,
        layer: &MaskHeadF32,
        n: usize,
        z: &[f32],
        q: &[f32],
        out: &mut [f32],
        _arena: &mut Arena<'_>,
    ) -> Result<()> {
        let lin = LinearF32::new(layer.d, layer.t, q, None, Activation::Identity)?;
        linear_f32(exec, &lin, n, z, None, out)
    }

    fn scatter_mean<E: Executor>(
        exec: &E,
        _layer: &MaskPoolF32,
        map: &VoxelPoints<'_>,
        x: &[f32],
        channels: usize,
        out: &mut [f32],
    ) -> Result<()> {
        scatter_mean_f32(exec, map, x, channels, out)
    }
}

// ---------------------------------------------------------------------------
// int8
// ---------------------------------------------------------------------------

/// Float description of the int8 mask head, for [`MaskHeadI8::prepare`].
#[derive(Clone, Copy, Debug)]
pub struct MaskHeadI8Config {
    /// Feature width `D` (`<=` [`MASK_HEAD_I8_MAX_D`]).
    pub d: usize,
    /// Queries `T`.
    pub t: usize,
    /// Parameters of the point features `Z`.
    pub points: QuantParams,
    /// Calibrated parameters of the queries `Q'` (the last decoder
    /// LayerNorm's output).
    pub queries: QuantParams,
    /// Parameters of the mask logits.
    pub output: QuantParams,
}

/// Appends the storage [`MaskHeadI8::prepare_in`] carves (`t` [`Requant`]s)
/// to `plan`, exactly.
pub const fn mask_head_i8_prepare_plan(plan: ArenaPlan, t: usize) -> ArenaPlan {
    plan.slice::<Requant>(t)
}

/// Exact scratch of the int8 [`mask_logits`]: one frame of `t x d` i8
/// weights followed by `t` i32 folded biases.
pub const fn mask_logits_i8_scratch_bytes(t: usize, d: usize) -> usize {
    ArenaPlan::new()
        .frame(ArenaPlan::new().slice::<i8>(t * d).slice::<i32>(t))
        .bytes()
}

/// A prepared int8 mask head (see the module docs for the arithmetic).
#[derive(Clone, Copy, Debug)]
pub struct MaskHeadI8<'m> {
    d: usize,
    t: usize,
    /// `zp_z`, folded into the bias at run time.
    zp_z: i32,
    /// `zp_q`, subtracted before the weight requantisation.
    zp_q: i32,
    /// Q0.31 `s_q / s_w = 127 / m`, in `[127/255, 127/128]`.
    rq_w: Requant,
    /// `t` copies of `s_z * s_w / s_out`, identity clamp.
    epilogue: EpilogueI8<'m>,
    output: QuantParams,
}

impl<'m> MaskHeadI8<'m> {
    /// One-time parameter math into `requant` (`t` entries).
    ///
    /// Errors: `OutOfRange` (`"mask_head.d"`) for `d >`
    /// [`MASK_HEAD_I8_MAX_D`]; `ShapeMismatch` (`"mask_head.requant"`);
    /// `InvalidParameter` / `OutOfRange` for bad parameters
    /// (`"mask_head.points"`, `".queries"`, `".output"`); the epilogue's.
    pub fn prepare(cfg: &MaskHeadI8Config, requant: &'m mut [Requant]) -> Result<Self> {
        if cfg.d > MASK_HEAD_I8_MAX_D {
            return Err(Error::OutOfRange {
                what: "mask_head.d",
                index: 0,
                value: cfg.d.min(i64::MAX as usize) as i64,
                min: 0,
                max: MASK_HEAD_I8_MAX_D as i64,
            });
        }
        check_len("mask_head.requant", cfg.t, requant.len())?;
        check_quant_params("mask_head.points", cfg.points)?;
        check_quant_params("mask_head.queries", cfg.queries)?;
        check_quant_params("mask_head.output", cfg.output)?;
        let zp_q = cfg.queries.zero_point;
        // m = max |q - zp_q| over q in [-128, 127]: in [128, 255].
        let m = (128 + zp_q).max(127 - zp_q);
        let s_w = cfg.queries.scale as f64 * m as f64 / 127.0;
        let rq_w = Requant::from_real(127.0 / m as f64)?;
        // One multiplier s_z * s_w / s_out for every query channel.
        let rq = Requant::from_real(cfg.points.scale as f64 * s_w / cfg.output.scale as f64)?;
        requant.fill(rq);
        let epilogue = EpilogueI8::new(requant, cfg.output.zero_point, None, ActI8::identity())?;
        Ok(MaskHeadI8 {
            d: cfg.d,
            t: cfg.t,
            zp_z: cfg.points.zero_point,
            zp_q,
            rq_w,
            epilogue,
            output: cfg.output,
        })
    }

    /// [`MaskHeadI8::prepare`] with the storage carved from `arena`
    /// ([`mask_head_i8_prepare_plan`]).
    pub fn prepare_in(cfg: &MaskHeadI8Config, arena: &mut Arena<'m>) -> Result<Self> {
        let requant = arena.alloc::<Requant>(cfg.t)?;
        Self::prepare(cfg, requant)
    }

    /// `(D, T)`.
    pub fn dims(&self) -> (usize, usize) {
        (self.d, self.t)
    }

    /// Output parameters of the logits.
    pub fn output(&self) -> QuantParams {
        self.output
    }

    /// The symmetric int8 weight of one query value (integer only):
    /// `clamp(requantize_i8(q - zp_q, 127 / m, 0), -127, 127)`.
    #[inline(always)]
    pub fn query_weight(&self, q: i8) -> i8 {
        // q - zp_q in [-255, 255] (Q.0); the result is at s_w.
        requantize_i8(q as i32 - self.zp_q, self.rq_w, 0).max(-127)
    }
}

/// The int8 mask pooling: scatter-mean parameters (input = the mask
/// logits' parameters) and its output parameters.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MaskPoolI8 {
    /// The prepared scatter-mean.
    pub kernel: ScatterMeanI8,
    /// Its output parameters.
    pub output: QuantParams,
}

impl MaskPoolI8 {
    /// Prepares the scatter-mean from the logits' and the pooled mask's
    /// parameters.
    pub fn new(input: QuantParams, output: QuantParams) -> Result<Self> {
        Ok(MaskPoolI8 {
            kernel: ScatterMeanI8::new(input, output)?,
            output,
        })
    }
}

impl HeadBackend for I8Backend {
    type MaskHead<'m> = MaskHeadI8<'m>;
    type MaskPool<'m> = MaskPoolI8;

    fn mask_head_dims(layer: &MaskHeadI8<'_>) -> (usize, usize) {
        layer.dims()
    }
    fn mask_head_params(layer: &MaskHeadI8<'_>) -> QuantParams {
        layer.output
    }
    fn mask_logits_scratch_bytes(t: usize, d: usize) -> usize {
        mask_logits_i8_scratch_bytes(t, d)
    }
    fn mask_pool_params(layer: &MaskPoolI8) -> QuantParams {
        layer.output
    }

    fn mask_logits<E: Executor>(
        exec: &E,
        layer: &MaskHeadI8<'_>,
        n: usize,
        z: &[i8],
        q: &[i8],
        out: &mut [i8],
        arena: &mut Arena<'_>,
    ) -> Result<()> {
        let (d, t) = (layer.d, layer.t);
        let td = checked_mul("mask_head.queries", t, d)?;
        check_len("mask_head.queries", td, q.len())?;
        check_len("linear.x", checked_mul("linear.x", n, d)?, z.len())?;
        check_len("linear.out", checked_mul("linear.out", n, t)?, out.len())?;
        let mut frame = arena.frame();
        let w = frame.alloc::<i8>(td)?;
        let bias = frame.alloc::<i32>(t)?;
        for (wv, &qv) in w.iter_mut().zip(q) {
            *wv = layer.query_weight(qv);
        }
        for (r, b) in bias.iter_mut().enumerate() {
            let row = w.get(r * d..(r + 1) * d).unwrap_or(&[]);
            // |sum| <= 127 D, |zp_z| <= 128: |b| <= 128 * 127 * D < 2^31
            // (D <= MASK_HEAD_I8_MAX_D, checked at prepare).
            let sum: i32 = row.iter().map(|&v| v as i32).sum();
            *b = -layer.zp_z * sum;
        }
        let lin = LinearI8::new(LinearI8Parts {
            c_in: d,
            c_out: t,
            weights: w,
            bias,
            epilogue: layer.epilogue,
        })?;
        linear_i8(exec, &lin, n, z, None, out)
    }

    fn scatter_mean<E: Executor>(
        exec: &E,
        layer: &MaskPoolI8,
        map: &VoxelPoints<'_>,
        x: &[i8],
        channels: usize,
        out: &mut [i8],
    ) -> Result<()> {
        scatter_mean_i8(exec, &layer.kernel, map, x, channels, out)
    }
}

// ---------------------------------------------------------------------------
// Loading
// ---------------------------------------------------------------------------

/// Appends the arena bytes [`HeadLoad::mask_head`] takes to `plan`
/// (`int8`: `t` [`Requant`]s; f32: nothing), exactly.
pub const fn mask_head_load_plan(plan: ArenaPlan, t: usize, int8: bool) -> ArenaPlan {
    if int8 {
        mask_head_i8_prepare_plan(plan, t)
    } else {
        plan
    }
}

/// Loading the head layers of one backend from a [`Model`] (the
/// extension of [`Load`] for [`HeadBackend`]).
pub trait HeadLoad: HeadBackend + Load {
    /// Mask head with output `name` (the mask logits, int8:
    /// `{name}.qparams`) for `(d, t)`, fed by point features with `points`
    /// parameters and queries with `queries` parameters.
    fn mask_head<'m>(
        m: &Model<'m>,
        arena: &mut Arena<'m>,
        name: &str,
        dims: (usize, usize),
        points: Self::Params,
        queries: Self::Params,
    ) -> Result<Self::MaskHead<'m>>;

    /// Mask pooling with output `name` (int8: `{name}.qparams`) of mask
    /// logits with `input` parameters.
    fn mask_pool<'m>(m: &Model<'m>, name: &str, input: Self::Params) -> Result<Self::MaskPool<'m>>;
}

impl HeadLoad for F32Backend {
    fn mask_head<'m>(
        _m: &Model<'m>,
        _arena: &mut Arena<'m>,
        _name: &str,
        (d, t): (usize, usize),
        _points: (),
        _queries: (),
    ) -> Result<MaskHeadF32> {
        Ok(MaskHeadF32 { d, t })
    }

    fn mask_pool<'m>(_m: &Model<'m>, _name: &str, _input: ()) -> Result<MaskPoolF32> {
        Ok(MaskPoolF32)
    }
}

impl HeadLoad for I8Backend {
    fn mask_head<'m>(
        m: &Model<'m>,
        arena: &mut Arena<'m>,
        name: &str,
        (d, t): (usize, usize),
        points: QuantParams,
        queries: QuantParams,
    ) -> Result<MaskHeadI8<'m>> {
        let cfg = MaskHeadI8Config {
            d,
            t,
            points,
            queries,
            output: m.qparams(name)?,
        };
        MaskHeadI8::prepare_in(&cfg, arena)
    }

    fn mask_pool<'m>(m: &Model<'m>, name: &str, input: QuantParams) -> Result<MaskPoolI8> {
        MaskPoolI8::new(input, m.qparams(name)?)
    }
}

// ---------------------------------------------------------------------------
// Graph functions
// ---------------------------------------------------------------------------

/// Longest name prefix the head graph functions accept (bytes).
pub const HEAD_PREFIX_MAX: usize = 100;

/// A layer name buffer (`{prefix}.{leaf}`, prefix <= [`HEAD_PREFIX_MAX`]).
type Name = heapless::String<128>;

fn check_prefix(prefix: &str) -> Result<()> {
    if prefix.len() > HEAD_PREFIX_MAX {
        return Err(Error::InvalidParameter {
            what: "decoder.head.prefix",
            reason: "longer than HEAD_PREFIX_MAX (100) bytes",
        });
    }
    Ok(())
}

/// `{prefix}.{leaf}{stride}` (stride only when given); the prefix was
/// checked, so the 128-byte buffer holds it: cannot fail.
fn head_name(prefix: &str, leaf: &str, stride: Option<u32>) -> Name {
    let mut s = Name::new();
    let _ = match stride {
        Some(st) => write!(s, "{prefix}.{leaf}{st}"),
        None => write!(s, "{prefix}.{leaf}"),
    };
    s
}

/// Runs the mask head: `out = z q^T` (`n x T`, named
/// `{prefix}.mask_logits`, shape `[n, T]`). `z` is `n x D`, `q` (the
/// queries `Q'`) `T x D`; shapes checked before any work. Scratch:
/// `B::mask_logits_scratch_bytes(T, D)` from a frame of `ctx.arena`.
///
/// Errors: `InvalidParameter("decoder.head.prefix")`, `ShapeMismatch`
/// (`"decoder.mask_logits.points"`, `".queries"`, `".out"`),
/// `ArenaTooSmall`, the kernels'. `n == 0` or `T == 0` returns
/// Ok (and observes the empty tensor).
pub fn mask_logits<B: HeadBackend, E: Executor, O: Observer>(
    ctx: &mut Ctx<'_, '_, E, O>,
    (prefix, layer): (&str, &B::MaskHead<'_>),
    n: usize,
    (z, q): (&[B::Elem], &[B::Elem]),
    out: &mut [B::Elem],
) -> Result<()> {
    check_prefix(prefix)?;
    let (d, t) = B::mask_head_dims(layer);
    check_len(
        "decoder.mask_logits.points",
        checked_mul("decoder.mask_logits.points", n, d)?,
        z.len(),
    )?;
    check_len(
        "decoder.mask_logits.queries",
        checked_mul("decoder.mask_logits.queries", t, d)?,
        q.len(),
    )?;
    let nt = checked_mul("decoder.mask_logits.out", n, t)?;
    check_len("decoder.mask_logits.out", nt, out.len())?;
    if nt > 0 {
        B::mask_logits(ctx.exec, layer, n, z, q, out, ctx.arena)?;
    }
    let name = head_name(prefix, "mask_logits", None);
    ctx.observe::<B>(&name, B::mask_head_params(layer), out, &[n, t]);
    Ok(())
}

/// Runs the class head on the queries `q` (`T x D`): `out = q W^T + b`
/// (`T x (C + 1)`, named `{prefix}.class_logits`). `layer` is a prepared
/// linear layer `D -> C + 1` (identity activation expected, not enforced).
///
/// Errors: `InvalidParameter("decoder.head.prefix")`, `ShapeMismatch`
/// (`"decoder.class_logits.queries"`, `".out"`), the kernel's. `T == 0`
/// returns Ok.
pub fn class_logits<B: Backend, E: Executor, O: Observer>(
    ctx: &mut Ctx<'_, '_, E, O>,
    (prefix, layer): (&str, &B::Linear<'_>),
    t: usize,
    q: &[B::Elem],
    out: &mut [B::Elem],
) -> Result<()> {
    check_prefix(prefix)?;
    let (d, c1) = B::linear_dims(layer);
    check_len(
        "decoder.class_logits.queries",
        checked_mul("decoder.class_logits.queries", t, d)?,
        q.len(),
    )?;
    check_len(
        "decoder.class_logits.out",
        checked_mul("decoder.class_logits.out", t, c1)?,
        out.len(),
    )?;
    let name = head_name(prefix, "class_logits", None);
    if c1 == 0 {
        ctx.observe::<B>(&name, B::linear_params(layer), out, &[t, c1]);
        return Ok(());
    }
    ctx.linear::<B>(layer, t, (q, None), out, &name)
}

/// Exact scratch bytes of [`mask_pool`] for element type `T`: one frame of
/// `n_voxels x t` elements.
pub const fn mask_pool_scratch_bytes<T>(n_voxels: usize, t: usize) -> usize {
    mask_pool_plan::<T>(ArenaPlan::new(), n_voxels, t).bytes()
}

/// Appends [`mask_pool`]'s frame to `plan`.
pub const fn mask_pool_plan<T>(plan: ArenaPlan, n_voxels: usize, t: usize) -> ArenaPlan {
    plan.frame(ArenaPlan::new().slice::<T>(n_voxels * t))
}

/// Pools the mask logits `mp` (`map.n_points() x t`, from [`mask_logits`])
/// into the voxels of `map` (one stride) by scatter-mean and writes them
/// transposed, `t x map.n_voxels()` row-major (the attention mask layout),
/// named `{prefix}.mask_pool.s{stride}` (shape `[t, N_v]`). Empty voxels get
/// real 0. Scratch: [`mask_pool_scratch_bytes`] from a frame of `ctx.arena`.
///
/// Errors: `InvalidParameter("decoder.head.prefix")`, `ShapeMismatch`
/// (`"decoder.mask_pool.logits"`, `".out"`),
/// `ArenaTooSmall`, the scatter-mean's (`CapacityExceeded` for an int8
/// voxel above its point bound).
pub fn mask_pool<B: HeadBackend, E: Executor, O: Observer>(
    ctx: &mut Ctx<'_, '_, E, O>,
    (prefix, layer): (&str, &B::MaskPool<'_>),
    (stride, map): (u32, &VoxelPoints<'_>),
    t: usize,
    mp: &[B::Elem],
    out: &mut [B::Elem],
) -> Result<()> {
    check_prefix(prefix)?;
    let nv = map.n_voxels();
    check_len(
        "decoder.mask_pool.logits",
        checked_mul("decoder.mask_pool.logits", map.n_points(), t)?,
        mp.len(),
    )?;
    let vt = checked_mul("decoder.mask_pool.out", nv, t)?;
    check_len("decoder.mask_pool.out", vt, out.len())?;
    if vt > 0 {
        let mut frame = ctx.arena.frame();
        let pooled = frame.alloc::<B::Elem>(vt)?;
        B::scatter_mean(ctx.exec, layer, map, mp, t, pooled)?;
        // Transpose N_v x T -> T x N_v (exact copies, sequential).
        for (v, row) in pooled.chunks_exact(t).enumerate() {
            for (q, &x) in row.iter().enumerate() {
                if let Some(o) = out.get_mut(q * nv + v) {
                    *o = x;
                }
            }
        }
    }
    let name = head_name(prefix, "mask_pool.s", Some(stride));
    ctx.observe::<B>(&name, B::mask_pool_params(layer), out, &[t, nv]);
    Ok(())
}
