//! Sparse 3D convolution over a [`KernelMap`] (submanifold k3, strided down
//! k2 s2, transposed up k2 s2), gather-GEMM-scatter, every precision one
//! policy ([`DotPolicy`]) of two skeletons written once here.
//!
//! Math (every precision): for output voxel `o` and output channel `co`,
//! `y[o][co] = act(bias[co] + sum_k sum_ci W[k][co][ci] * x[in(o,k)][ci]
//! (+ residual[o][co]))`, the sum over the offsets `k` where the map has an
//! input `in(o,k)` (missing neighbours contribute exactly 0). Weight layout
//! `[K][c_out][c_in]` (the float-in-int8 layer reads the float model's
//! `[c_out][K][c_in]` in place), offsets in kernel-map
//! order; activations row-major `voxels x channels`.
//!
//! Skeletons: the kernel ([`sparse_conv_f32`], [`sparse_conv_i8`]) splits
//! output rows into parts through the executor; each part walks its rows in
//! blocks of [`TILE_ROWS`] and, for each offset `k` in ascending order,
//! gathers the input rows of the block's outputs that have a neighbour at
//! `k` into a tile (per-part scratch), multiplies the tile by `W_k` and
//! scatter-adds into the block's accumulators. The direct skeleton
//! ([`sparse_conv_f32_ref`], [`sparse_conv_i8_ref`], and
//! [`sparse_conv_dq`](super::conv_dq::sparse_conv_dq), which needs no
//! scratch): per output row, per offset (ascending), a dot product. Both
//! compute, for every `(o, co)`, the same operations in the same order:
//! `acc = init; for k ascending with an input: d = 0; for ci ascending:
//! d += w * x; acc += d`, then the policy's finish, so they agree
//! BIT-EXACTLY, f32 included, for any number of parts (tests check it).
//!
//! f32 ([`F32Dot`]): `init = bias[co]`; then `y = acc (+ residual)`, then
//! the [`Activation`]. NaN or infinite inputs propagate (through IEEE
//! arithmetic) to exactly the outputs whose map reaches them; a missing
//! neighbour never touches the accumulator, so it cannot turn 0 * NaN into
//! NaN. ReLU of NaN is NaN. The block accumulates in the output rows.
//!
//! int8 ([`SparseConvI8`] is its own policy): `acc` (int32, scale
//! `s_in * s_w[co]`) `= sum W * (x - zp_in)`, from 0:
//! the input zero point is subtracted during the gather, because a missing
//! neighbour is real 0, not `zp_in`, so the usual folding of `zp_in * sum W`
//! into the bias does not apply. Bound: `|W| <= 127`, `|x - zp_in| <= 255`,
//! at most `K * c_in` terms, and `K * c_in * 255 * 127 <= i32::MAX` is
//! checked at prepare time, so no partial sum overflows. Then the shared
//! output stage [`EpilogueI8`] on `acc +sat bias[co]`: without a residual
//! `q = requantize_i8(acc, requant[co], zp_out)` (single rounding half up),
//! with one both terms in Q19.12 output LSBs and their sum rounded once
//! (error `<= 1/2 + 2^-12` LSB plus the multipliers' `2^-31` relative, see
//! `kernels/epilogue.rs`), then the [`ActI8`]: ReLU clamps at the output
//! zero point ([`ActI8::relu`], exact), a
//! [`Lut256`](crate::fixedpoint::Lut256) maps `q` to its table entry (whose
//! output parameters are the LUT's). The block accumulates in i32 scratch.

use crate::arena::{Arena, ArenaPlan};
use crate::error::{check_len, checked_mul, Error, Result};
use crate::exec::{for_each_row_part, Executor};
use crate::fixedpoint::{Activation, QuantParams, Requant};
use crate::kernels::dot::{DotPolicy, F32Dot};
use crate::kernels::epilogue::{prepare_i8_layer, ActI8, EpilogueI8};
use crate::kernels::sparse::kernel_map::KernelMap;

/// Output rows per gather block (the tile height).
pub const TILE_ROWS: usize = 64;

/// Largest `K * c_in` for which `K * c_in * 255 * 127 <= i32::MAX`.
pub const MAX_I8_TERMS: usize = (i32::MAX as usize) / (255 * 127);

/// Exact scratch bytes (ArenaPlan layout, from the frame start) of
/// [`sparse_conv_f32`] run with `parts` parts (`exec.part_count(n_out)`,
/// at most `MAX_PARTS`): one f32 tile of `TILE_ROWS x c_in` per part.
/// Saturates at `usize::MAX` for absurd sizes.
pub const fn sparse_conv_f32_scratch_bytes(c_in: usize, parts: usize) -> usize {
    let per_part = TILE_ROWS.saturating_mul(c_in);
    let n = per_part.saturating_mul(parts);
    if n > usize::MAX / 8 {
        return usize::MAX;
    }
    ArenaPlan::new().slice::<f32>(n).bytes()
}

/// Exact scratch bytes (ArenaPlan layout, from the frame start) of
/// [`sparse_conv_i8`] run with `parts` parts: per part an i32 accumulator
/// block `TILE_ROWS x c_out` followed by an i32 tile `TILE_ROWS x c_in`
/// (holding `x - zp_in`). Saturates at `usize::MAX` for absurd sizes.
pub const fn sparse_conv_i8_scratch_bytes(c_in: usize, c_out: usize, parts: usize) -> usize {
    let per_part = TILE_ROWS.saturating_mul(c_in.saturating_add(c_out));
    let n = per_part.saturating_mul(parts);
    if n > usize::MAX / 8 {
        return usize::MAX;
    }
    ArenaPlan::new().slice::<i32>(n).bytes()
}

/// Appends the storage [`SparseConvI8::prepare_in`] carves (one
/// [`Requant`] per output channel) to `plan`, exactly.
pub const fn sparse_conv_i8_prepare_plan(plan: ArenaPlan, c_out: usize) -> ArenaPlan {
    plan.slice::<Requant>(c_out)
}

/// `volume * c_out * c_in`, the weights' length.
fn weights_len(volume: usize, c_in: usize, c_out: usize) -> Result<usize> {
    let n = checked_mul("sparse_conv.weights", volume, c_out)?;
    checked_mul("sparse_conv.weights", n, c_in)
}

pub(crate) fn check_io(
    map: &KernelMap<'_>,
    volume: usize,
    c_in: usize,
    c_out: usize,
    input: usize,
    residual: Option<usize>,
    out: usize,
) -> Result<()> {
    check_len("sparse_conv.kernel_volume", volume, map.volume())?;
    let n_in = checked_mul("sparse_conv.input", map.n_in(), c_in)?;
    check_len("sparse_conv.input", n_in, input)?;
    let n_out = checked_mul("sparse_conv.output", map.n_out(), c_out)?;
    check_len("sparse_conv.output", n_out, out)?;
    if let Some(r) = residual {
        check_len("sparse_conv.residual", n_out, r)?;
    }
    Ok(())
}

// ----------------------------------------------------------- skeletons ----

/// Which `c_in`-long run of a layer's weights holds `W[k][co]`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum WeightLayout {
    /// `[K][c_out][c_in]`: the int8 and f32 layers' layout (a GEMM per
    /// offset reads `W_k` contiguously).
    OffsetMajor,
    /// `[c_out][K][c_in]`: the float model's layout, read in place by the
    /// float layer of an int8 model (nothing transposed at load).
    ChannelMajor,
}

/// The weights of one layer with their shape (checked by the layer's
/// constructor: `data.len() == volume * c_out * c_in`).
#[derive(Clone, Copy, Debug)]
pub(crate) struct Weights<'a, W> {
    pub(crate) data: &'a [W],
    pub(crate) layout: WeightLayout,
    pub(crate) volume: usize,
    pub(crate) c_in: usize,
    pub(crate) c_out: usize,
}

impl<'a, W> Weights<'a, W> {
    /// `W[k][co][..]`, `c_in` values (empty if out of range, which the
    /// checked shape rules out).
    #[inline(always)]
    fn row(&self, k: usize, co: usize) -> &'a [W] {
        let r = match self.layout {
            WeightLayout::OffsetMajor => k * self.c_out + co,
            WeightLayout::ChannelMajor => co * self.volume + k,
        };
        let at = r * self.c_in;
        self.data.get(at..at + self.c_in).unwrap_or(&[])
    }
}

/// One call of a sparse convolution in precision `P`: the policy, the
/// weights and the tensors it reads.
pub(crate) struct Call<'a, P: DotPolicy> {
    pub(crate) policy: P,
    pub(crate) weights: Weights<'a, P::Weight>,
    pub(crate) map: &'a KernelMap<'a>,
    /// `map.n_in() x c_in`.
    pub(crate) input: &'a [P::In],
    /// `map.n_out() x c_out`, added before the activation.
    pub(crate) residual: Option<&'a [P::In]>,
    /// Whether the layer accepts the residual's presence (checked after
    /// the lengths, so a wrong length is reported first).
    pub(crate) residual_ok: Result<()>,
}

impl<P: DotPolicy> Call<'_, P> {
    /// Checks every length; `false` when there is nothing to compute.
    fn check(&self, out_len: usize) -> Result<bool> {
        let w = &self.weights;
        check_io(
            self.map,
            w.volume,
            w.c_in,
            w.c_out,
            self.input.len(),
            self.residual.map(|r| r.len()),
            out_len,
        )?;
        self.residual_ok?;
        Ok(self.map.n_out() != 0 && w.c_out != 0)
    }

    /// Input row `i` (`c_in` values; every map index is `< n_in`, checked).
    #[inline(always)]
    fn input_row(&self, i: usize) -> &[P::In] {
        let c_in = self.weights.c_in;
        self.input.get(i * c_in..(i + 1) * c_in).unwrap_or(&[])
    }

    /// The residual element of `(o, co)`, if the call has a residual.
    #[inline(always)]
    fn residual_at(&self, o: usize, co: usize) -> Option<P::In> {
        let r = self.residual?;
        r.get(o * self.weights.c_out + co).copied()
    }

    /// The accumulator's start: the bias, or the empty sum.
    #[inline(always)]
    fn init(&self, co: usize) -> P::Acc {
        self.policy.bias(co).unwrap_or_else(|| self.policy.zero())
    }
}

/// A policy whose calls can be split across executor parts (shared
/// policy and inputs, outputs sent to the parts).
pub(crate) trait PartPolicy: DotPolicy<In: Sync, Weight: Sync, Out: Send> + Sync {}

impl<P: DotPolicy<In: Sync, Weight: Sync, Out: Send> + Sync> PartPolicy for P {}

/// The direct skeleton: per output row, per offset ascending, a dot
/// product. No scratch.
pub(crate) fn run_direct<P>(
    call: Call<'_, P>,
    out: &mut [P::Out],
    exec: &impl Executor,
) -> Result<()>
where
    P: DotPolicy + Sync,
    P::In: Sync,
    P::Weight: Sync,
    P::Out: Send,
{
    if !call.check(out.len())? {
        return Ok(());
    }
    let (p, w) = (&call.policy, &call.weights);
    let mut none: [u8; 0] = [];
    for_each_row_part(exec, call.map.n_out(), w.c_out, out, &mut none, 0, |part| {
        for (j, row) in part.out.chunks_exact_mut(w.c_out).enumerate() {
            let o = part.rows.start + j;
            for (co, y) in row.iter_mut().enumerate() {
                let mut acc = call.init(co);
                for k in 0..w.volume {
                    if let Some(i) = call.map.input(o, k) {
                        let d = p.dot(p.zero(), call.input_row(i), w.row(k, co));
                        acc = p.add(acc, d);
                    }
                }
                *y = p.finish(co, acc, call.residual_at(o, co));
            }
        }
    });
    Ok(())
}

/// What the gather-GEMM-scatter skeleton needs of a precision beyond
/// [`DotPolicy`]: what the gather writes into the tile and where a block's
/// accumulators live.
pub(crate) trait GatherPolicy: DotPolicy {
    /// A tile element: an input after the conversion the gather applies
    /// once per element (not once per product). Also the scratch element.
    type Tile: bytemuck::Pod + Send;
    /// The accumulators live in the part's output rows (`Acc == Out`, f32),
    /// so the scratch holds only the tile; otherwise the scratch starts
    /// with `TILE_ROWS x c_out` of them.
    const ACC_IN_OUT: bool;
    /// The tile element of input `x`.
    fn gather(&self, x: Self::In) -> Self::Tile;
    /// `sum_ci x[ci] * w[ci]`, `ci` ascending, from the empty sum.
    fn tile_dot(&self, x: &[Self::Tile], w: &[Self::Weight]) -> Self::Acc;
    /// A part's buffers: (accumulators, tile, output). With `ACC_IN_OUT`
    /// the accumulators are `out` itself and the returned output is empty.
    #[allow(clippy::type_complexity)]
    fn split<'s>(
        out: &'s mut [Self::Out],
        scratch: &'s mut [Self::Tile],
        acc_len: usize,
    ) -> (
        &'s mut [Self::Acc],
        &'s mut [Self::Tile],
        &'s mut [Self::Out],
    );
    /// Stores output `y` of block element `b` (index `at` of the part's
    /// output): into `acc[b]` with `ACC_IN_OUT`, else into `out[at]`.
    fn store(acc: &mut [Self::Acc], out: &mut [Self::Out], b: usize, at: usize, y: Self::Out);
}

/// The gather-GEMM-scatter skeleton (see the module docs). Scratch:
/// `(TILE_ROWS x c_in [+ TILE_ROWS x c_out]) x parts` tile elements.
pub(crate) fn run_gathered<P: GatherPolicy + PartPolicy>(
    call: Call<'_, P>,
    out: &mut [P::Out],
    arena: &mut Arena<'_>,
    exec: &impl Executor,
) -> Result<()> {
    if !call.check(out.len())? {
        return Ok(());
    }
    let (p, w) = (&call.policy, &call.weights);
    let (vol, c_in, c_out) = (w.volume, w.c_in, w.c_out);
    let n_out = call.map.n_out();
    let parts = exec.part_count(n_out);
    let acc_len = checked_mul("sparse_conv.scratch", TILE_ROWS, c_out)?;
    let tile_len = checked_mul("sparse_conv.scratch", TILE_ROWS, c_in)?;
    let per_part = if P::ACC_IN_OUT {
        tile_len
    } else {
        acc_len
            .checked_add(tile_len)
            .ok_or(Error::CapacityExceeded {
                what: "sparse_conv.scratch",
                capacity: usize::MAX,
                requested: usize::MAX,
            })?
    };
    let mut frame = arena.frame();
    let scratch = frame.alloc::<P::Tile>(checked_mul("sparse_conv.scratch", per_part, parts)?)?;
    for_each_row_part(exec, n_out, c_out, out, scratch, per_part, |part| {
        // Lengths (checked above / by construction): part.out is
        // rows.len() * c_out, part.scratch per_part, input n_in * c_in with
        // every map index < n_in.
        let (acc_all, tile, out) = P::split(part.out, part.scratch, acc_len);
        let mut local = [0u16; TILE_ROWS];
        let r0 = part.rows.start;
        let mut b0 = r0;
        while b0 < part.rows.end {
            let b1 = (b0 + TILE_ROWS).min(part.rows.end);
            let at = if P::ACC_IN_OUT { (b0 - r0) * c_out } else { 0 };
            let acc = &mut acc_all[at..at + (b1 - b0) * c_out];
            for row in acc.chunks_exact_mut(c_out) {
                for (co, a) in row.iter_mut().enumerate() {
                    *a = call.init(co);
                }
            }
            for k in 0..vol {
                // Gather the inputs of the block's outputs active at k.
                let mut cnt = 0usize;
                for o in b0..b1 {
                    if let Some(i) = call.map.input(o, k) {
                        let dst = &mut tile[cnt * c_in..(cnt + 1) * c_in];
                        for (d, &s) in dst.iter_mut().zip(call.input_row(i)) {
                            *d = p.gather(s);
                        }
                        local[cnt] = (o - b0) as u16;
                        cnt += 1;
                    }
                }
                // GEMM (cnt x c_in) x W_k^T, scatter-add into the outputs.
                for (t, &lo) in local[..cnt].iter().enumerate() {
                    let x = &tile[t * c_in..(t + 1) * c_in];
                    let a = &mut acc[lo as usize * c_out..(lo as usize + 1) * c_out];
                    for (co, av) in a.iter_mut().enumerate() {
                        *av = p.add(*av, p.tile_dot(x, w.row(k, co)));
                    }
                }
            }
            for b in 0..acc.len() {
                let (j, co) = (b / c_out, b % c_out);
                let y = p.finish(co, acc[b], call.residual_at(b0 + j, co));
                P::store(acc, out, b, (b0 - r0) * c_out + b, y);
            }
            b0 = b1;
        }
    });
    Ok(())
}

// ---------------------------------------------------------------- f32 ----

impl GatherPolicy for F32Dot<'_> {
    type Tile = f32;
    const ACC_IN_OUT: bool = true;
    #[inline(always)]
    fn gather(&self, x: f32) -> f32 {
        x
    }
    #[inline(always)]
    fn tile_dot(&self, x: &[f32], w: &[f32]) -> f32 {
        self.dot(0.0, x, w)
    }
    fn split<'s>(
        out: &'s mut [f32],
        scratch: &'s mut [f32],
        _acc_len: usize,
    ) -> (&'s mut [f32], &'s mut [f32], &'s mut [f32]) {
        (out, scratch, &mut [])
    }
    #[inline(always)]
    fn store(acc: &mut [f32], _out: &mut [f32], b: usize, _at: usize, y: f32) {
        acc[b] = y;
    }
}

/// A prepared f32 sparse convolution (borrowed weights).
#[derive(Clone, Copy, Debug)]
pub struct SparseConvF32<'a> {
    volume: usize,
    c_in: usize,
    c_out: usize,
    weights: &'a [f32],
    bias: &'a [f32],
    act: Activation,
}

impl<'a> SparseConvF32<'a> {
    /// Checks shapes: `weights` `[volume][c_out][c_in]`, `bias` `[c_out]`.
    /// `volume` is the kernel-map volume (27 for subm k3, 8 for k2 s2).
    pub fn new(
        volume: usize,
        c_in: usize,
        c_out: usize,
        weights: &'a [f32],
        bias: &'a [f32],
        act: Activation,
    ) -> Result<Self> {
        check_len(
            "sparse_conv.weights",
            weights_len(volume, c_in, c_out)?,
            weights.len(),
        )?;
        check_len("sparse_conv.bias", c_out, bias.len())?;
        Ok(SparseConvF32 {
            volume,
            c_in,
            c_out,
            weights,
            bias,
            act,
        })
    }
    /// Kernel volume K.
    pub fn volume(&self) -> usize {
        self.volume
    }
    /// Input channels.
    pub fn c_in(&self) -> usize {
        self.c_in
    }
    /// Output channels.
    pub fn c_out(&self) -> usize {
        self.c_out
    }

    /// The f32 policy and the weights, read in `layout`.
    pub(crate) fn parts(&self, layout: WeightLayout) -> (F32Dot<'a>, Weights<'a, f32>) {
        let policy = F32Dot {
            bias: Some(self.bias),
            act: self.act,
        };
        let weights = Weights {
            data: self.weights,
            layout,
            volume: self.volume,
            c_in: self.c_in,
            c_out: self.c_out,
        };
        (policy, weights)
    }

    fn call<'c>(
        &'c self,
        map: &'c KernelMap<'c>,
        input: &'c [f32],
        residual: Option<&'c [f32]>,
    ) -> Call<'c, F32Dot<'c>> {
        let (policy, weights) = self.parts(WeightLayout::OffsetMajor);
        Call {
            policy,
            weights,
            map,
            input,
            residual,
            residual_ok: Ok(()),
        }
    }
}

/// f32 sparse convolution, gather-GEMM-scatter (see the module doc).
/// `input`: `map.n_in() x c_in`; `residual` (optional): `map.n_out() x
/// c_out`, added before the activation; `out`: `map.n_out() x c_out`.
/// Scratch: [`sparse_conv_f32_scratch_bytes`]`(c_in, exec.part_count(n_out))`
/// bytes in a frame of `arena`.
pub fn sparse_conv_f32(
    exec: &impl Executor,
    conv: &SparseConvF32<'_>,
    map: &KernelMap<'_>,
    input: &[f32],
    residual: Option<&[f32]>,
    out: &mut [f32],
    arena: &mut Arena<'_>,
) -> Result<()> {
    run_gathered(conv.call(map, input, residual), out, arena, exec)
}

/// f32 direct reference: per output row, per offset (ascending), a dot
/// product. Same arguments as [`sparse_conv_f32`] minus the scratch;
/// bit-exact with it.
pub fn sparse_conv_f32_ref(
    exec: &impl Executor,
    conv: &SparseConvF32<'_>,
    map: &KernelMap<'_>,
    input: &[f32],
    residual: Option<&[f32]>,
    out: &mut [f32],
) -> Result<()> {
    run_direct(conv.call(map, input, residual), out, exec)
}

// --------------------------------------------------------------- int8 ----

/// Float-side description of an int8 sparse convolution, turned into a
/// [`SparseConvI8`] by [`SparseConvI8::prepare`]. The fields mean what the
/// same fields of `LinearI8Config` and `Conv2dI8Config` mean.
#[derive(Clone, Copy, Debug)]
pub struct SparseConvI8Config<'a> {
    /// Kernel volume K (27 subm k3, 8 k2 s2).
    pub volume: usize,
    /// Input channels.
    pub c_in: usize,
    /// Output channels.
    pub c_out: usize,
    /// `[K][c_out][c_in]`, symmetric per output channel, in [-127, 127].
    pub weights: &'a [i8],
    /// Per-output-channel weight scales `s_w[co]` (`c_out`).
    pub weight_scales: &'a [f32],
    /// Optional int32 bias at scale `s_in * s_w[co]` (`c_out`).
    pub bias: Option<&'a [i32]>,
    /// Input activation parameters.
    pub input: QuantParams,
    /// Output parameters (with [`ActI8::Lut`]: the pre-activation params,
    /// i.e. the LUT's input params; with a clamp such as
    /// [`ActI8::relu`]`(zp_out)` the clamp is in this domain).
    pub output: QuantParams,
    /// Parameters of the residual tensor, if one is added.
    pub residual: Option<QuantParams>,
    /// Activation.
    pub act: ActI8<'a>,
}

/// A prepared int8 sparse convolution: integer-only parameters. It is its
/// own [`DotPolicy`]: products `w * (x - zp_in)`, the accumulator from 0,
/// the bias added (saturating) in the output stage.
#[derive(Clone, Copy, Debug)]
pub struct SparseConvI8<'a> {
    volume: usize,
    c_in: usize,
    c_out: usize,
    weights: &'a [i8],
    bias: Option<&'a [i32]>,
    in_zp: i32,
    /// `s_in * s_w[co] / s_out` per channel (times 2^12 with a residual),
    /// residual, activation.
    epi: EpilogueI8<'a>,
}

impl<'a> SparseConvI8<'a> {
    /// One-time parameter math: checks shapes, weight range ([-127, 127]),
    /// zero points, the accumulator bound `K * c_in * 255 * 127 <= i32::MAX`
    /// (`CapacityExceeded` "sparse_conv.accumulator_terms" otherwise), and
    /// derives the output stage ([`EpilogueI8::prepare`]: per-channel
    /// `s_in * s_w[co] / s_out` into `requant`, `c_out` entries, and the
    /// residual's Q19.12 rescaling).
    pub fn prepare(cfg: &SparseConvI8Config<'a>, requant: &'a mut [Requant]) -> Result<Self> {
        let (vol, c_in, c_out) = (cfg.volume, cfg.c_in, cfg.c_out);
        let n_w = weights_len(vol, c_in, c_out)?;
        let epi = prepare_i8_layer!("sparse_conv", cfg, n_w, c_out, requant)?;
        let terms = checked_mul("sparse_conv.accumulator_terms", vol, c_in)?;
        crate::error::check_capacity("sparse_conv.accumulator_terms", MAX_I8_TERMS, terms)?;
        Ok(SparseConvI8 {
            volume: vol,
            c_in,
            c_out,
            weights: cfg.weights,
            bias: cfg.bias,
            in_zp: cfg.input.zero_point,
            epi,
        })
    }

    /// [`SparseConvI8::prepare`] with the storage carved from `arena`
    /// (layout: [`sparse_conv_i8_prepare_plan`]).
    pub fn prepare_in(cfg: &SparseConvI8Config<'a>, arena: &mut Arena<'a>) -> Result<Self> {
        let requant = arena.alloc::<Requant>(cfg.c_out)?;
        Self::prepare(cfg, requant)
    }

    /// Kernel volume K.
    pub fn volume(&self) -> usize {
        self.volume
    }
    /// Input channels.
    pub fn c_in(&self) -> usize {
        self.c_in
    }
    /// Output channels.
    pub fn c_out(&self) -> usize {
        self.c_out
    }
    /// The per-channel requantisation multipliers.
    pub fn requant(&self) -> &[Requant] {
        self.epi.requant()
    }

    fn call<'c>(
        &'c self,
        map: &'c KernelMap<'c>,
        input: &'c [i8],
        residual: Option<&'c [i8]>,
    ) -> Call<'c, SparseConvI8<'c>> {
        Call {
            policy: *self,
            weights: Weights {
                data: self.weights,
                layout: WeightLayout::OffsetMajor,
                volume: self.volume,
                c_in: self.c_in,
                c_out: self.c_out,
            },
            map,
            input,
            residual,
            residual_ok: self
                .epi
                .check_residual("sparse_conv.residual", residual.is_some()),
        }
    }
}

// Every partial sum is a sum of at most K * c_in terms of magnitude
// <= 255 * 127: <= i32::MAX (prepare checks the bound).
impl DotPolicy for SparseConvI8<'_> {
    type In = i8;
    type Weight = i8;
    type Acc = i32;
    type Out = i8;
    #[inline(always)]
    fn zero(&self) -> i32 {
        0
    }
    #[inline(always)]
    fn mac(&self, acc: i32, x: i8, w: i8) -> i32 {
        acc + w as i32 * (x as i32 - self.in_zp)
    }
    #[inline(always)]
    fn add(&self, a: i32, b: i32) -> i32 {
        a + b
    }
    /// None: a missing neighbour is real 0, so the bias cannot start the
    /// sum folded with `zp_in`; [`DotPolicy::finish`] adds it, saturating.
    #[inline(always)]
    fn bias(&self, _o: usize) -> Option<i32> {
        None
    }
    #[inline(always)]
    fn finish(&self, o: usize, acc: i32, residual: Option<i8>) -> i8 {
        let bias = self.bias.and_then(|b| b.get(o)).copied().unwrap_or(0);
        self.epi.apply(o, acc.saturating_add(bias), residual)
    }
}

impl GatherPolicy for SparseConvI8<'_> {
    /// `x - zp_in`, in [-255, 255].
    type Tile = i32;
    const ACC_IN_OUT: bool = false;
    #[inline(always)]
    fn gather(&self, x: i8) -> i32 {
        x as i32 - self.in_zp
    }
    #[inline(always)]
    fn tile_dot(&self, x: &[i32], w: &[i8]) -> i32 {
        let mut d = 0i32;
        for (&a, &b) in w.iter().zip(x) {
            d += a as i32 * b;
        }
        d
    }
    fn split<'s>(
        out: &'s mut [i8],
        scratch: &'s mut [i32],
        acc_len: usize,
    ) -> (&'s mut [i32], &'s mut [i32], &'s mut [i8]) {
        let (acc, tile) = scratch.split_at_mut(acc_len.min(scratch.len()));
        (acc, tile, out)
    }
    #[inline(always)]
    fn store(_acc: &mut [i32], out: &mut [i8], _b: usize, at: usize, y: i8) {
        out[at] = y;
    }
}

/// int8 sparse convolution, gather-GEMM-scatter (see the module doc).
/// `input`: `map.n_in() x c_in` at the config's input parameters; `residual`
/// (iff prepared with one): `map.n_out() x c_out`; `out`: `map.n_out() x
/// c_out`. Scratch: [`sparse_conv_i8_scratch_bytes`]`(c_in, c_out,
/// exec.part_count(n_out))` bytes in a frame of `arena`.
pub fn sparse_conv_i8(
    exec: &impl Executor,
    conv: &SparseConvI8<'_>,
    map: &KernelMap<'_>,
    input: &[i8],
    residual: Option<&[i8]>,
    out: &mut [i8],
    arena: &mut Arena<'_>,
) -> Result<()> {
    run_gathered(conv.call(map, input, residual), out, arena, exec)
}

/// int8 direct reference: per output row, per offset (ascending), a dot
/// product of `W_k[co]` with `x - zp_in`. Same arguments as
/// [`sparse_conv_i8`] minus the scratch; bit-exact with it.
pub fn sparse_conv_i8_ref(
    exec: &impl Executor,
    conv: &SparseConvI8<'_>,
    map: &KernelMap<'_>,
    input: &[i8],
    residual: Option<&[i8]>,
    out: &mut [i8],
) -> Result<()> {
    run_direct(conv.call(map, input, residual), out, exec)
}
