//! The panoptic decoder's heads (paper §3.2, DESIGN.md §1), generic over a
//! [`Numerics`]: mask logits, class logits and the pooling of the mask
//! logits into voxels that the next block's soft-masked cross-attention
//! uses.
//!
//! - [`mask_logits`]: `Mp = Z Q'^T` (`N x T`) from point features `Z`
//!   (`N x D`) and the current queries `Q'` (`T x D`): a linear layer whose
//!   weights are the queries (no bias, no activation).
//! - [`class_logits`]: `Linear(Q')`, `T x (C + 1)` (C classes + no-object),
//!   an ordinary prepared [`Numerics::Linear`].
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
//! [`linear_i8`](crate::kernels::linear::linear_i8) kernel
//! ([`LinearI8::new`](crate::kernels::linear::LinearI8::new) validates it, including the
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
//! # Loading
//! The mask head and the mask pooling are built from a
//! [`Model`](crate::model::Model) like the
//! other layers ([`Load::mask_head`](crate::graph::load::Load::mask_head),
//! [`Load::scatter_mean`](crate::graph::load::Load::scatter_mean)): f32 needs no tensors; int8 reads `{name}.qparams` of
//! its output (the mask logits `{prefix}.mask_logits`, the pooled mask
//! `{prefix}.mask_pool.s{stride}`) and takes the parameters of its inputs
//! from their producers. Arena bytes: the int8 mask head carves `T`
//! [`Requant`](crate::fixedpoint::Requant)s ([`mask_head_load_plan`]); the pooling and the f32 head
//! nothing. The class head is an ordinary linear layer.
//!
//! # Memory
//! [`mask_logits`] takes one frame of `T x D` i8 weights and `T` i32 folded
//! biases (int8 only; f32 needs none): [`mask_logits_i8_scratch_bytes`].
//! [`mask_pool`] takes one frame of `N_v x T` elements (the voxel-major
//! scatter-mean result before the transpose): [`mask_pool_scratch_bytes`].
//! [`class_logits`] needs no scratch.
//!
//! f32 NaN: propagates (as in the f32 linear and scatter-mean): a NaN in
//! point `i`'s features makes row `i` of the mask logits NaN and, pooled,
//! the column of `i`'s voxel; a NaN in a query makes that query's column /
//! row NaN.
//!
//! Partitioning: the linear kernel splits the `N` point rows, the
//! scatter-mean the `N_v` voxel rows; the query requantisation and the
//! transpose are sequential element copies. Any part count gives
//! bit-identical outputs (f32 included).

use core::fmt::Write;

use crate::arena::ArenaPlan;
use crate::error::{check_len, checked_mul, Error, Result};
use crate::exec::Executor;
use crate::graph::backend::{MaskLogitsIn, Numerics, Observer, OutParams, ScatterMeanIn};
use crate::graph::ctx::{check_shape, Ctx};
use crate::kernels::scatter_mean::VoxelPoints;

// The prepared head layers live with the other layer types (the backend
// implements their ops); re-exported here, where the heads are documented.
pub use crate::graph::backend::{
    mask_head_i8_prepare_plan, mask_logits_i8_scratch_bytes, MaskHeadF32, MaskHeadI8,
    MaskHeadI8Config, MaskPoolI8, MASK_HEAD_I8_MAX_D,
};
pub use crate::graph::load::mask_head_load_plan;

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
pub fn mask_logits<B: Numerics, E: Executor, O: Observer>(
    ctx: &mut Ctx<'_, '_, E, O>,
    (prefix, layer): (&str, &B::MaskHead<'_>),
    n: usize,
    (z, q): (&[B::Elem], &[B::Elem]),
    out: &mut [B::Elem],
) -> Result<()> {
    check_prefix(prefix)?;
    let (d, t) = B::mask_head_dims(layer);
    check_shape("decoder.mask_logits.points", n, d, z.len())?;
    check_shape("decoder.mask_logits.queries", t, d, q.len())?;
    let nt = checked_mul("decoder.mask_logits.out", n, t)?;
    check_len("decoder.mask_logits.out", nt, out.len())?;
    if nt > 0 {
        B::mask_logits(ctx.exec, layer, MaskLogitsIn { n, z, q }, out, ctx.arena)?;
    }
    let name = head_name(prefix, "mask_logits", None);
    ctx.observe::<B>(&name, layer.out_params(), out, &[n, t]);
    Ok(())
}

/// Runs the class head on the queries `q` (`T x D`): `out = q W^T + b`
/// (`T x (C + 1)`, named `{prefix}.class_logits`). `layer` is a prepared
/// linear layer `D -> C + 1` (identity activation expected, not enforced).
///
/// Errors: `InvalidParameter("decoder.head.prefix")`, `ShapeMismatch`
/// (`"decoder.class_logits.queries"`, `".out"`), the kernel's. `T == 0`
/// returns Ok.
pub fn class_logits<B: Numerics, E: Executor, O: Observer>(
    ctx: &mut Ctx<'_, '_, E, O>,
    (prefix, layer): (&str, &B::Linear<'_>),
    t: usize,
    q: &[B::Elem],
    out: &mut [B::Elem],
) -> Result<()> {
    check_prefix(prefix)?;
    let (d, c1) = B::linear_dims(layer);
    check_shape("decoder.class_logits.queries", t, d, q.len())?;
    check_shape("decoder.class_logits.out", t, c1, out.len())?;
    let name = head_name(prefix, "class_logits", None);
    if c1 == 0 {
        ctx.observe::<B>(&name, layer.out_params(), out, &[t, c1]);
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
pub fn mask_pool<B: Numerics, E: Executor, O: Observer>(
    ctx: &mut Ctx<'_, '_, E, O>,
    (prefix, layer): (&str, &B::ScatterMean<'_>),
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
        let x = ScatterMeanIn {
            map,
            x: mp,
            channels: t,
        };
        B::scatter_mean(ctx.exec, layer, x, pooled)?;
        // Transpose N_v x T -> T x N_v (exact copies, sequential), in
        // blocks of voxels so both sides stay in cache.
        const BLOCK: usize = 64;
        for (b, rows) in pooled.chunks(BLOCK * t).enumerate() {
            let v0 = b * BLOCK;
            let nb = rows.len() / t;
            for (q, orow) in out.chunks_exact_mut(nv).enumerate() {
                let Some(o) = orow.get_mut(v0..v0 + nb) else {
                    continue;
                };
                for (y, row) in o.iter_mut().zip(rows.chunks_exact(t)) {
                    if let Some(&x) = row.get(q) {
                        *y = x;
                    }
                }
            }
        }
    }
    let name = head_name(prefix, "mask_pool.s", Some(stride));
    ctx.observe::<B>(&name, layer.out_params(), out, &[t, nv]);
    Ok(())
}
