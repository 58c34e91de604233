//! One fusion block of the panoptic decoder (paper §3.2, DESIGN.md §1),
//! generic over [`Numerics`], on given inputs.
//!
//! For queries `X` (`T x D`, optional query positional embedding `P`), voxel
//! features `V` (`N x D`) with positional encodings `E_v`, optional mask
//! logits `M` (`T x N`, weighted by the voxel attention's alpha) and image
//! features `F` (`M x D`) with their voxels' encodings `E_f` and optional
//! mask logits `M_f` (`T x M`, weighted by the image attention's own
//! alpha), the block computes, in DETR post-norm order:
//!
//! ```text
//! X = LN1(X + XAttn(X, V, E_v, M))      soft-masked cross-attention to V
//! X = LN2(X + SelfAttn(X))
//! X = LN3(X + FFN1(X))
//! X = LN4(X + XAttn(X, F, E_f, M_f))    soft-masked cross-attention to F
//! X = LN5(X + SelfAttn(X))
//! X = LN6(X + FFN2(X))
//! ```
//!
//! Both cross-attentions are the paper's Eq. 3 (the `alpha M_v` term
//! "amplifies the correspondence between queries and voxel/image
//! features"). Image feature row `j` comes from voxel `v(j)` (the one whose
//! encoding `E_f` row `j` is), so its mask column is the voxel's:
//! `M_f[:, j] = M[:, v(j)]`; the panoptic decoder gathers it
//! ([`crate::graph::panoptic_decoder`]). int8: the gathered values keep
//! the mask's parameters (an exact copy), so the image attention is
//! prepared with the same mask parameters as the voxel one.
//!
//! An attention with projections `q, k, v, out` (linear layers, `D -> D`)
//! runs `Q = q(X [+ P])`; cross: `K+E = k(mem) + E`, `V' = v(mem)`; self:
//! `K = k(X [+ P])` (no `E`), `V' = v(X)`; then the attention kernel and
//! `out(attn) + X` (the residual fused into the out projection). The FFN is
//! `fc2(act(fc1(X))) + X` (`D -> ffn -> D`, activation of `fc1` as prepared:
//! ReLU or a GELU LUT), residual fused into `fc2`.
//!
//! # Layer names (stable; observed in this order)
//! With `p = decoder.block{b}`:
//! - `p.xattn_voxel.qpos` (only with a query positional embedding),
//!   `p.xattn_voxel.q`, `.k`, `.ke`, `.v`, `.attn`, `.out` (`out` includes
//!   the residual), then `p.norm1`;
//! - `p.sattn1.qpos` (optional), `.q`, `.k`, `.v`, `.attn`, `.out`, `p.norm2`;
//! - `p.ffn1.fc1`, `p.ffn1.fc2` (with residual), `p.norm3`;
//! - `p.xattn_image.qpos` (optional), `.q`, `.k`, `.ke`, `.v`, `.attn`,
//!   `.out`, `p.norm4`;
//! - `p.sattn2.*` as `sattn1`, `p.norm5`;
//! - `p.ffn2.fc1`, `p.ffn2.fc2`, `p.norm6` (the block output).
//!
//! Shapes are `[rows, channels]`. Every weight and input shape is checked
//! before any work ([`fusion_block`] errors leave `out` untouched).
//!
//! # No image features (`M = 0`)
//! A clip without cameras (or with no voxel projecting into any camera)
//! gives `M = 0`. The image cross-attention then has no keys: its `k`,
//! `ke`, `v` layers see (and are observed as) `0 x D` tensors, its mask is
//! `T x 0`, and the attention kernel returns its empty sum, real 0 (int8: the output zero
//! point). So no image information enters the queries and the sub-layer
//! reduces to `X = LN4(X + b_out)` (`b_out` the output projection's bias,
//! the residual stream itself is unchanged). This runs the same layers
//! with the same calibrated parameters in f32 and int8; a literal skip of
//! the sub-layer and its LayerNorm would need an extra requantisation of
//! `X` into `norm4`'s parameters in int8. `N = 0` (no voxels) behaves the
//! same for the voxel cross-attention.
//!
//! # Loading
//! [`load_fusion_block`] builds the weights of block `b` from a [`Model`]
//! with the [`Load`] trait, under the layer names above (`{layer}.weight`,
//! `.bias`, `.qparams`; the masked attentions' alphas, f32 `[1]`, are
//! `decoder.block{b}.xattn_voxel.attn.alpha` and
//! `decoder.block{b}.xattn_image.attn.alpha`, each loaded when its
//! source's mask parameters are given). Every linear layer has a
//! bias; `fc1` has a ReLU. [`fusion_block_load_plan`] replays its int8
//! arena bytes (f32 takes none).
//!
//! # Memory
//! One arena frame (released on return): `4 x T x D` (q-in, Q, attention
//! output, residual-stream pre-norm), `T x ffn`, `3 x Nk x D` (K, K+E, V',
//! `Nk = max(N, M, T)`), then the attention kernel's scratch frame.
//! [`fusion_block_scratch_bytes`] replays this exactly.

use core::fmt::Write;

use crate::arena::{Arena, ArenaPlan};
use crate::error::{check_len, checked_mul, Error, Result};
use crate::exec::Executor;
use crate::fixedpoint::Activation;
use crate::graph::backend::{Numerics, Observer, OutParams, RowsIn};
use crate::graph::ctx::{check_shape, Ctx};
use crate::graph::load::{layer_norm_load_plan, linear_load_plan, Load};
use crate::kernels::attention::{attention_scratch_bytes, AttentionInputs};
use crate::model::Model;

/// The prepared layers of one attention sub-layer.
pub struct AttentionWeights<'m, B: Numerics> {
    /// `Q + P` (needed exactly when a query positional embedding is given).
    pub qpos: Option<B::Add<'m>>,
    /// Query projection `D -> D`.
    pub q: B::Linear<'m>,
    /// Key projection `D -> D`.
    pub k: B::Linear<'m>,
    /// `K + E` (cross-attention only; `None` for self-attention).
    pub ke: Option<B::Add<'m>>,
    /// Value projection `D -> D`.
    pub v: B::Linear<'m>,
    /// The attention kernel (mask term only for the cross-attentions).
    pub attn: B::Attention<'m>,
    /// Output projection `D -> D` with the residual fused (prepared with
    /// residual parameters for int8).
    pub out: B::Linear<'m>,
}

/// The prepared layers of one FFN.
pub struct FfnWeights<'m, B: Numerics> {
    /// `D -> ffn` with the activation.
    pub fc1: B::Linear<'m>,
    /// `ffn -> D` with the residual fused.
    pub fc2: B::Linear<'m>,
}

/// One half of a fusion block: cross-attention to one memory (the voxels,
/// then the image features), self-attention and an FFN, each followed by
/// its LayerNorm. The two halves have the same layers; only the memory and
/// the tensor names ([`HALF_NAMES`]) differ.
pub struct HalfBlockWeights<'m, B: Numerics> {
    /// Soft-masked cross-attention to the half's memory.
    pub xattn: AttentionWeights<'m, B>,
    /// LayerNorm after it.
    pub norm_xattn: B::LayerNorm<'m>,
    /// Self-attention.
    pub sattn: AttentionWeights<'m, B>,
    /// LayerNorm after it.
    pub norm_sattn: B::LayerNorm<'m>,
    /// FFN.
    pub ffn: FfnWeights<'m, B>,
    /// LayerNorm after it (the half's output).
    pub norm_ffn: B::LayerNorm<'m>,
}

/// The model's names of each half's six sub-layers, in order (cross-attention,
/// its norm, self-attention, its norm, FFN, its norm): the voxel half, then
/// the image half.
pub const HALF_NAMES: [[&str; 6]; 2] = [
    ["xattn_voxel", "norm1", "sattn1", "norm2", "ffn1", "norm3"],
    ["xattn_image", "norm4", "sattn2", "norm5", "ffn2", "norm6"],
];

/// A view of one fusion block's weights: the voxel half, then the image
/// half.
pub struct FusionBlockWeights<'m, B: Numerics> {
    /// Cross-attention to the voxel features, then self-attention and FFN.
    pub voxel: HalfBlockWeights<'m, B>,
    /// Cross-attention to the image features, then self-attention and FFN.
    pub image: HalfBlockWeights<'m, B>,
}

impl<'m, B: Numerics> FusionBlockWeights<'m, B> {
    /// The block's halves in run order.
    fn halves(&self) -> [&HalfBlockWeights<'m, B>; 2] {
        [&self.voxel, &self.image]
    }
}

impl<B: Numerics> OutParams<B::Params> for FusionBlockWeights<'_, B> {
    /// The block output's parameters (the image half's last LayerNorm).
    fn out_params(&self) -> B::Params {
        self.image.norm_ffn.out_params()
    }
}

/// The inputs of one fusion block (element type of the backend).
#[derive(Clone, Copy, Debug)]
pub struct FusionBlockInputs<'a, T> {
    /// Queries `T`.
    pub t: usize,
    /// Voxels `N`.
    pub n: usize,
    /// Image features `M`.
    pub m: usize,
    /// Queries, `t x D`.
    pub queries: &'a [T],
    /// Query positional embedding, `t x D`.
    pub query_pos: Option<&'a [T]>,
    /// Voxel features, `n x D`.
    pub voxels: &'a [T],
    /// Voxel positional encodings, `n x D`.
    pub voxel_pos: &'a [T],
    /// Mask logits, `t x n` (voxel cross-attention).
    pub mask: Option<&'a [T]>,
    /// Image features, `m x D`.
    pub image: &'a [T],
    /// Their voxels' positional encodings, `m x D`.
    pub image_pos: &'a [T],
    /// Their voxels' mask logits, `t x m` (`[i, j]` = `mask[i, v(j)]`;
    /// image cross-attention).
    pub image_mask: Option<&'a [T]>,
}

/// Exact scratch bytes of [`fusion_block`] for element type `T` (`f32` or
/// `i8`), from an aligned frame start, for model width `d`, `t` queries,
/// FFN width `ffn`, `n` voxels, `m` image features and `parts` = the
/// executor's `part_count(t)`. (The f32 and int8 attention kernels need the
/// same scratch: `Nk x parts` 4-byte values.)
pub const fn fusion_block_scratch_bytes<T>(
    d: usize,
    t: usize,
    ffn: usize,
    n: usize,
    m: usize,
    parts: usize,
) -> usize {
    fusion_block_plan::<T>(ArenaPlan::new(), d, t, ffn, n, m, parts).bytes()
}

/// Appends [`fusion_block`]'s frame to `plan`.
pub const fn fusion_block_plan<T>(
    plan: ArenaPlan,
    d: usize,
    t: usize,
    ffn: usize,
    n: usize,
    m: usize,
    parts: usize,
) -> ArenaPlan {
    let nk = max_keys(t, n, m);
    let inner = ArenaPlan::new()
        .slice::<T>(t * d)
        .slice::<T>(t * d)
        .slice::<T>(t * d)
        .slice::<T>(t * d)
        .slice::<T>(t * ffn)
        .slice::<T>(nk * d)
        .slice::<T>(nk * d)
        .slice::<T>(nk * d)
        .frame_bytes(attention_scratch_bytes(nk, parts));
    plan.frame(inner)
}

const fn max_keys(t: usize, n: usize, m: usize) -> usize {
    let a = if n > m { n } else { m };
    if a > t {
        a
    } else {
        t
    }
}

/// A layer name buffer (`decoder.block{b}.{suffix}`).
type Name = heapless::String<80>;

fn name(b: usize, sub: &str, leaf: &str) -> Name {
    let mut s = Name::new();
    // Capacity 80 holds the longest name (20-digit b): cannot fail.
    let _ = if leaf.is_empty() {
        write!(s, "decoder.block{b}.{sub}")
    } else {
        write!(s, "decoder.block{b}.{sub}.{leaf}")
    };
    s
}

fn check_linear<B: Numerics>(
    what: &'static str,
    l: &B::Linear<'_>,
    c_in: usize,
    c_out: usize,
) -> Result<()> {
    let (i, o) = B::linear_dims(l);
    check_len(what, c_in, i)?;
    check_len(what, c_out, o)
}

fn check_attention<B: Numerics>(
    what: &'static str,
    a: &AttentionWeights<'_, B>,
    d: usize,
    qpos: bool,
    cross: bool,
    mask: bool,
) -> Result<()> {
    check_linear::<B>(what, &a.q, d, d)?;
    check_linear::<B>(what, &a.k, d, d)?;
    check_linear::<B>(what, &a.v, d, d)?;
    check_linear::<B>(what, &a.out, d, d)?;
    let cfg = B::attention_config(&a.attn);
    cfg.head_dim()?;
    check_len(what, d, cfg.d_model)?;
    if qpos && a.qpos.is_none() {
        return Err(Error::InvalidParameter {
            what,
            reason: "query_pos given but the layer has no qpos add",
        });
    }
    if cross && a.ke.is_none() {
        return Err(Error::InvalidParameter {
            what,
            reason: "cross-attention needs its K + E add",
        });
    }
    if let Some(expected) = B::attention_mask(&a.attn) {
        if expected != mask {
            return Err(Error::InvalidParameter {
                what,
                reason: "mask presence differs from the prepared attention",
            });
        }
    }
    Ok(())
}

/// Checks every weight and input shape of a block; returns `D`.
fn check_block<B: Numerics>(
    w: &FusionBlockWeights<'_, B>,
    x: &FusionBlockInputs<'_, B::Elem>,
) -> Result<usize> {
    let d = B::layer_norm_channels(&w.voxel.norm_xattn);
    let ffn = B::linear_dims(&w.voxel.ffn.fc1).1;
    let qp = x.query_pos.is_some();
    let td = check_shape("decoder.queries", x.t, d, x.queries.len())?;
    if let Some(p) = x.query_pos {
        check_len("decoder.query_pos", td, p.len())?;
    }
    // The names in errors, per half: its attentions, then its memory's
    // features, positional encodings and mask.
    let whats = [
        ["decoder.xattn_voxel", "decoder.sattn1"],
        ["decoder.xattn_image", "decoder.sattn2"],
    ];
    let mem_whats = [
        ["decoder.voxels", "decoder.voxel_pos", "decoder.mask"],
        ["decoder.image", "decoder.image_pos", "decoder.image_mask"],
    ];
    let halves = w.halves().into_iter().zip(memories(x));
    for ((h, mem), (what, mem_what)) in halves.zip(whats.into_iter().zip(mem_whats)) {
        for ln in [&h.norm_xattn, &h.norm_sattn, &h.norm_ffn] {
            check_len("decoder.norm", d, B::layer_norm_channels(ln))?;
        }
        let [xattn, sattn] = what;
        check_attention::<B>(xattn, &h.xattn, d, qp, true, mem.mask.is_some())?;
        check_attention::<B>(sattn, &h.sattn, d, qp, false, false)?;
        check_linear::<B>("decoder.ffn.fc1", &h.ffn.fc1, d, ffn)?;
        check_linear::<B>("decoder.ffn.fc2", &h.ffn.fc2, ffn, d)?;
        let [feats, pos, mask] = mem_what;
        let nd = check_shape(feats, mem.rows, d, mem.feats.len())?;
        check_len(pos, nd, mem.pos.len())?;
        if let Some(m) = mem.mask {
            check_shape(mask, x.t, mem.rows, m.len())?;
        }
    }
    Ok(d)
}

/// The key sides of a block's two halves: the voxels, then the image
/// features.
fn memories<'a, T>(x: &FusionBlockInputs<'a, T>) -> [Memory<'a, T>; 2] {
    [
        Memory {
            rows: x.n,
            feats: x.voxels,
            pos: x.voxel_pos,
            mask: x.mask,
        },
        Memory {
            rows: x.m,
            feats: x.image,
            pos: x.image_pos,
            mask: x.image_mask,
        },
    ]
}

/// Scratch buffers of one block run.
struct Bufs<'a, T> {
    qin: &'a mut [T],
    q: &'a mut [T],
    attn: &'a mut [T],
    res: &'a mut [T],
    hid: &'a mut [T],
    k: &'a mut [T],
    ke: &'a mut [T],
    v: &'a mut [T],
}

/// Key side of an attention: `None` = self-attention.
struct Memory<'a, T> {
    rows: usize,
    feats: &'a [T],
    pos: &'a [T],
    mask: Option<&'a [T]>,
}

/// Attention sub-layer `sub` of block `b`: `res = out(attn(q(x [+ P]),
/// K+E, V')) + x` into `bufs.res`.
fn attention_sub<B: Numerics, E: Executor, O: Observer>(
    ctx: &mut Ctx<'_, '_, E, O>,
    (b, sub, w): (usize, &str, &AttentionWeights<'_, B>),
    (t, d): (usize, usize),
    (x, qpos): (&[B::Elem], Option<&[B::Elem]>),
    mem: Option<Memory<'_, B::Elem>>,
    bufs: &mut Bufs<'_, B::Elem>,
) -> Result<()> {
    let td = t * d;
    let shape_t = [t, d];
    // Q input: X + P.
    let qin: &[B::Elem] = match (qpos, &w.qpos) {
        (Some(p), Some(add)) => {
            let buf = bufs.qin.get_mut(..td).unwrap_or(&mut []);
            ctx.add::<B>(add, (x, p), buf, &name(b, sub, "qpos"), &shape_t)?;
            buf
        }
        _ => x,
    };
    let q = bufs.q.get_mut(..td).unwrap_or(&mut []);
    ctx.linear::<B>(&w.q, t, (qin, None), q, &name(b, sub, "q"))?;
    let (nk, kin, vin, pos, mask) = match &mem {
        Some(m) => (m.rows, m.feats, m.feats, Some(m.pos), m.mask),
        None => (t, qin, x, None, None),
    };
    let nkd = nk * d;
    let k = bufs.k.get_mut(..nkd).unwrap_or(&mut []);
    ctx.linear::<B>(&w.k, nk, (kin, None), k, &name(b, sub, "k"))?;
    let ke: &[B::Elem] = match (pos, &w.ke) {
        (Some(e), Some(add)) => {
            let buf = bufs.ke.get_mut(..nkd).unwrap_or(&mut []);
            ctx.add::<B>(add, (k, e), buf, &name(b, sub, "ke"), &[nk, d])?;
            buf
        }
        _ => k,
    };
    let v = bufs.v.get_mut(..nkd).unwrap_or(&mut []);
    ctx.linear::<B>(&w.v, nk, (vin, None), v, &name(b, sub, "v"))?;
    let attn = bufs.attn.get_mut(..td).unwrap_or(&mut []);
    let inputs = AttentionInputs {
        tq: t,
        nk,
        q,
        ke,
        v,
        mask,
    };
    B::attention(ctx.exec, &w.attn, &inputs, attn, ctx.arena)?;
    let params = w.attn.out_params();
    ctx.observe::<B>(&name(b, sub, "attn"), params, attn, &shape_t);
    let res = bufs.res.get_mut(..td).unwrap_or(&mut []);
    ctx.linear::<B>(&w.out, t, (attn, Some(x)), res, &name(b, sub, "out"))
}

/// FFN sub-layer `sub` of block `b`: `res = fc2(fc1(x)) + x` into
/// `bufs.res`.
fn ffn_sub<B: Numerics, E: Executor, O: Observer>(
    ctx: &mut Ctx<'_, '_, E, O>,
    (b, sub, w): (usize, &str, &FfnWeights<'_, B>),
    (t, d, ffn): (usize, usize, usize),
    x: &[B::Elem],
    bufs: &mut Bufs<'_, B::Elem>,
) -> Result<()> {
    let hid = bufs.hid.get_mut(..t * ffn).unwrap_or(&mut []);
    ctx.linear::<B>(&w.fc1, t, (x, None), hid, &name(b, sub, "fc1"))?;
    let res = bufs.res.get_mut(..t * d).unwrap_or(&mut []);
    ctx.linear::<B>(&w.fc2, t, (hid, Some(x)), res, &name(b, sub, "fc2"))
}

/// LayerNorm `norm` of block `b` of the pre-norm sum `res` into `out`.
fn norm_sub<B: Numerics, E: Executor, O: Observer>(
    ctx: &mut Ctx<'_, '_, E, O>,
    (b, norm, ln): (usize, &str, &B::LayerNorm<'_>),
    (t, d): (usize, usize),
    res: &[B::Elem],
    out: &mut [B::Elem],
) -> Result<()> {
    let x = res.get(..t * d).unwrap_or(&[]);
    B::layer_norm(ctx.exec, ln, RowsIn { rows: t, x }, out)?;
    ctx.observe::<B>(&name(b, norm, ""), ln.out_params(), out, &[t, d]);
    Ok(())
}

/// Runs fusion block `b` (used in the layer names) on `x`, writing the
/// block output (`t x D`, the `norm6` output) to `out`. Every layer output
/// goes to `ctx.obs` (names in the module docs). Scratch: one frame of
/// `ctx.arena` ([`fusion_block_scratch_bytes`] with `parts =
/// exec.part_count(t)`), released on return.
///
/// Errors: `ShapeMismatch` for any weight or input shape (checked before
/// any work), `InvalidParameter` for a missing qpos / K+E add or a mask
/// (voxel or image) whose presence differs from the prepared attention,
/// `ArenaTooSmall`, and the kernels' errors. `t == 0` returns Ok.
pub fn fusion_block<B: Numerics, E: Executor, O: Observer>(
    ctx: &mut Ctx<'_, '_, E, O>,
    b: usize,
    w: &FusionBlockWeights<'_, B>,
    x: &FusionBlockInputs<'_, B::Elem>,
    out: &mut [B::Elem],
) -> Result<()> {
    let d = check_block::<B>(w, x)?;
    let ffn = B::linear_dims(&w.voxel.ffn.fc1).1;
    let t = x.t;
    check_len("decoder.out", t * d, out.len())?;
    if t == 0 || d == 0 {
        return Ok(());
    }
    let nk = max_keys(t, x.n, x.m);
    let nkd = checked_mul("decoder.keys", nk, d)?;
    let tf = checked_mul("decoder.ffn", t, ffn)?;
    let mut frame = ctx.arena.frame();
    let mut bufs = Bufs {
        qin: frame.alloc::<B::Elem>(t * d)?,
        q: frame.alloc::<B::Elem>(t * d)?,
        attn: frame.alloc::<B::Elem>(t * d)?,
        res: frame.alloc::<B::Elem>(t * d)?,
        hid: frame.alloc::<B::Elem>(tf)?,
        k: frame.alloc::<B::Elem>(nkd)?,
        ke: frame.alloc::<B::Elem>(nkd)?,
        v: frame.alloc::<B::Elem>(nkd)?,
    };
    let ctx = &mut Ctx::new(ctx.exec, &mut frame, &mut *ctx.obs);
    let td = (t, d);
    let qp = x.query_pos;
    let bufs = &mut bufs;
    // The residual stream lives in `out`.
    out.copy_from_slice(x.queries);
    let halves = w.halves().into_iter().zip(&HALF_NAMES);
    for ((h, names), memory) in halves.zip(memories(x)) {
        let [xattn, norm_x, sattn, norm_s, ffn_name, norm_f] = *names;
        attention_sub(ctx, (b, xattn, &h.xattn), td, (out, qp), Some(memory), bufs)?;
        norm_sub::<B, _, _>(ctx, (b, norm_x, &h.norm_xattn), td, bufs.res, out)?;
        attention_sub(ctx, (b, sattn, &h.sattn), td, (out, qp), None, bufs)?;
        norm_sub::<B, _, _>(ctx, (b, norm_s, &h.norm_sattn), td, bufs.res, out)?;
        ffn_sub(ctx, (b, ffn_name, &h.ffn), (t, d, ffn), out, bufs)?;
        norm_sub::<B, _, _>(ctx, (b, norm_f, &h.norm_ffn), td, bufs.res, out)?;
    }
    Ok(())
}

// ---------------------------------------------------------------------------
// Loading
// ---------------------------------------------------------------------------

/// Sizes of one fusion block.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct FusionBlockDims {
    /// Model width `D`.
    pub d: usize,
    /// Attention heads `H` (divides `D`).
    pub heads: usize,
    /// FFN hidden width.
    pub ffn: usize,
}

/// Output parameters of the tensors feeding a block (f32: `()`; int8:
/// their producers' [`QuantParams`](crate::fixedpoint::QuantParams)).
#[derive(Clone, Copy, Debug)]
pub struct FusionBlockSources<P> {
    /// The queries entering the block.
    pub queries: P,
    /// The query positional embedding (`None`: the block has no `qpos`
    /// adds).
    pub query_pos: Option<P>,
    /// Voxel features.
    pub voxels: P,
    /// Voxel positional encodings.
    pub voxel_pos: P,
    /// Pooled mask logits (`None`: the voxel attention has no mask term
    /// and no alpha).
    pub mask: Option<P>,
    /// Image features.
    pub image: P,
    /// Their positional encodings.
    pub image_pos: P,
    /// Their gathered mask logits (`None`: the image attention has no mask
    /// term and no alpha).
    pub image_mask: Option<P>,
}

/// Appends the int8 arena bytes of [`load_fusion_block`] to `plan`, in its
/// load order: per attention `q, k, v, out` (`D` outputs each), per FFN
/// `fc1` (`ffn`), `fc2` (`D`), and each LayerNorm (`D`). `int8 == false`
/// (f32) adds nothing.
pub const fn fusion_block_load_plan(
    plan: ArenaPlan,
    d: usize,
    ffn: usize,
    int8: bool,
) -> ArenaPlan {
    if !int8 {
        return plan;
    }
    let mut p = plan;
    let mut sub = 0;
    // Sub-layers in order: attention, attention, FFN, attention, attention,
    // FFN; each followed by its LayerNorm.
    while sub < 6 {
        if sub == 2 || sub == 5 {
            p = linear_load_plan(p, ffn);
            p = linear_load_plan(p, d);
        } else {
            let mut i = 0;
            while i < 4 {
                p = linear_load_plan(p, d);
                i += 1;
            }
        }
        p = layer_norm_load_plan(p, d);
        sub += 1;
    }
    p
}

/// The parameters of an attention's memory: features, positional
/// encodings, mask (if the attention is soft-masked).
type MemoryParams<P> = (P, P, Option<P>);

/// Loads one half of block `b` (its six sub-layer `names`) fed by `x`,
/// attending to `memory` (features, positional encodings, mask parameters).
fn load_half<'m, B: Load>(
    m: &Model<'m>,
    arena: &mut Arena<'m>,
    (b, names): (usize, &[&str; 6]),
    dims: FusionBlockDims,
    x: B::Params,
    qp: Option<B::Params>,
    (feats, pos, mask): MemoryParams<B::Params>,
) -> Result<HalfBlockWeights<'m, B>> {
    let [xattn, norm_x, sattn, norm_s, ffn, norm_f] = *names;
    let d = dims.d;
    let memory = Some((feats, pos, mask));
    let xattn = load_attention::<B>(m, arena, (b, xattn), dims, (x, qp), memory)?;
    let norm_xattn = load_norm::<B>(m, arena, b, norm_x, d, &xattn.out)?;
    let x1 = norm_xattn.out_params();
    let sattn = load_attention::<B>(m, arena, (b, sattn), dims, (x1, qp), None)?;
    let norm_sattn = load_norm::<B>(m, arena, b, norm_s, d, &sattn.out)?;
    let x2 = norm_sattn.out_params();
    let ffn = load_ffn::<B>(m, arena, (b, ffn), dims, x2)?;
    let norm_ffn = load_norm::<B>(m, arena, b, norm_f, d, &ffn.fc2)?;
    Ok(HalfBlockWeights {
        xattn,
        norm_xattn,
        sattn,
        norm_sattn,
        ffn,
        norm_ffn,
    })
}

/// Attention sub-layer `sub` of block `b` on an input with parameters `x`
/// (and the query positional embedding's), attending to `memory`
/// (features, positional encodings, mask) or, without one, to itself.
fn load_attention<'m, B: Load>(
    m: &Model<'m>,
    arena: &mut Arena<'m>,
    (b, sub): (usize, &str),
    dims: FusionBlockDims,
    (x, query_pos): (B::Params, Option<B::Params>),
    memory: Option<MemoryParams<B::Params>>,
) -> Result<AttentionWeights<'m, B>> {
    let (d, id) = (dims.d, Activation::Identity);
    let qpos = match query_pos {
        Some(p) => Some(<B as Load>::add(m, &name(b, sub, "qpos"), x, p, id)?),
        None => None,
    };
    let qin = match &qpos {
        Some(a) => a.out_params(),
        None => x,
    };
    let q = load_linear::<B>(m, arena, (b, sub, "q"), (d, d), (qin, None), id)?;
    let (kin, vin, mask) = match memory {
        Some((f, _, mask)) => (f, f, mask),
        None => (qin, x, None),
    };
    let k = load_linear::<B>(m, arena, (b, sub, "k"), (d, d), (kin, None), id)?;
    let ke = match memory {
        Some((_, e, _)) => Some(<B as Load>::add(
            m,
            &name(b, sub, "ke"),
            k.out_params(),
            e,
            id,
        )?),
        None => None,
    };
    let v = load_linear::<B>(m, arena, (b, sub, "v"), (d, d), (vin, None), id)?;
    let ke_params = match &ke {
        Some(a) => a.out_params(),
        None => k.out_params(),
    };
    let attn = <B as Load>::attention(
        m,
        &name(b, sub, "attn"),
        (d, dims.heads),
        q.out_params(),
        ke_params,
        v.out_params(),
        mask,
    )?;
    let out_in = (attn.out_params(), Some(x));
    let out = load_linear::<B>(m, arena, (b, sub, "out"), (d, d), out_in, id)?;
    Ok(AttentionWeights {
        qpos,
        q,
        k,
        ke,
        v,
        attn,
        out,
    })
}

/// Linear `decoder.block{b}.{sub}.{leaf}` (`c_in -> c_out`, with bias) on
/// an input with parameters `x`, the residual's `residual` fused.
fn load_linear<'m, B: Load>(
    m: &Model<'m>,
    arena: &mut Arena<'m>,
    (b, sub, leaf): (usize, &str, &str),
    c_in_out: (usize, usize),
    (x, residual): (B::Params, Option<B::Params>),
    act: Activation,
) -> Result<B::Linear<'m>> {
    let name = name(b, sub, leaf);
    <B as Load>::linear(m, arena, &name, c_in_out, true, x, residual, act)
}

fn load_ffn<'m, B: Load>(
    m: &Model<'m>,
    arena: &mut Arena<'m>,
    (b, sub): (usize, &str),
    dims: FusionBlockDims,
    x: B::Params,
) -> Result<FfnWeights<'m, B>> {
    let (d, f) = (dims.d, dims.ffn);
    let fc1 = load_linear::<B>(
        m,
        arena,
        (b, sub, "fc1"),
        (d, f),
        (x, None),
        Activation::Relu,
    )?;
    let fc2_in = (fc1.out_params(), Some(x));
    let id = Activation::Identity;
    let fc2 = load_linear::<B>(m, arena, (b, sub, "fc2"), (f, d), fc2_in, id)?;
    Ok(FfnWeights { fc1, fc2 })
}

/// LayerNorm `decoder.block{b}.{norm}` after the sub-layer whose output
/// projection is `after`.
fn load_norm<'m, B: Load>(
    m: &Model<'m>,
    arena: &mut Arena<'m>,
    b: usize,
    norm: &str,
    d: usize,
    after: &B::Linear<'m>,
) -> Result<B::LayerNorm<'m>> {
    <B as Load>::layer_norm(m, arena, &name(b, norm, ""), d, after.out_params())
}

/// Loads fusion block `b` (names in the module docs) for `dims`, fed by
/// tensors with the parameters `src`. int8 arena bytes:
/// [`fusion_block_load_plan`]. Errors: the [`Load`] methods' (a missing
/// or mis-shaped tensor is [`Error::Tensor`] naming it).
pub fn load_fusion_block<'m, B: Load>(
    m: &Model<'m>,
    arena: &mut Arena<'m>,
    b: usize,
    dims: FusionBlockDims,
    src: &FusionBlockSources<B::Params>,
) -> Result<FusionBlockWeights<'m, B>> {
    let qp = src.query_pos;
    let voxel = (src.voxels, src.voxel_pos, src.mask);
    let voxel = load_half::<B>(m, arena, (b, &HALF_NAMES[0]), dims, src.queries, qp, voxel)?;
    let x = voxel.norm_ffn.out_params();
    let image = (src.image, src.image_pos, src.image_mask);
    let image = load_half::<B>(m, arena, (b, &HALF_NAMES[1]), dims, x, qp, image)?;
    Ok(FusionBlockWeights { voxel, image })
}
