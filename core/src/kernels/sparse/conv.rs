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
//! One layer type [`SparseConv`] over what a layer keeps of its precision
//! ([`DotLayer`]: [`SparseConvF32`], [`SparseConvI8`],
//! [`SparseConvDq`](super::conv_dq::SparseConvDq)) and two entries, each
//! running every precision. Skeletons: the kernel ([`sparse_conv`]) splits
//! output rows into parts through the executor; each part walks its rows in
//! blocks of [`TILE_ROWS`] and, for each offset `k` in ascending order,
//! gathers the input rows of the block's outputs that have a neighbour at
//! `k` into a tile (per-part scratch), multiplies the tile by `W_k` and
//! scatter-adds into the block's accumulators. The direct skeleton
//! ([`sparse_conv_ref`], which needs no scratch, and so the float-in-int8
//! layer's [`sparse_conv_dq`](super::conv_dq::sparse_conv_dq)): per output
//! row, per offset (ascending), a dot product. Both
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
//! int8 ([`I8Dot`] with the zero point subtracted per element): `acc` (int32, scale
//! `s_in * s_w[co]`) `= sum W * (x - zp_in)`, from 0:
//! the input zero point is subtracted during the gather, because a missing
//! neighbour is real 0, not `zp_in`, so the usual folding of `zp_in * sum W`
//! into the bias does not apply. Bound: `|W| <= 127`, `|x - zp_in| <= 255`,
//! at most `K * c_in` terms, and `K * c_in * 255 * 127 <= i32::MAX` is
//! checked at prepare time, so no partial sum overflows. Then the shared
//! output stage [`EpilogueI8`](crate::kernels::epilogue::EpilogueI8) on `acc +sat bias[co]`: without a residual
//! `q = requantize_i8(acc, requant[co], zp_out)` (single rounding half up),
//! with one both terms in Q19.12 output LSBs and their sum rounded once
//! (error `<= 1/2 + 2^-12` LSB plus the multipliers' `2^-31` relative, see
//! `kernels/epilogue.rs`), then the [`ActI8`]: ReLU clamps at the output
//! zero point ([`ActI8::relu`], exact), a
//! [`Lut256`](crate::fixedpoint::Lut256) maps `q` to its table entry (whose
//! output parameters are the LUT's). The block accumulates in i32 scratch.
//!
//! [`ActI8`]: crate::kernels::epilogue::ActI8
//! [`ActI8::relu`]: crate::kernels::epilogue::ActI8::relu

use crate::arena::{Arena, ArenaPlan};
use crate::error::{check_len, checked_mul, Error, Result};
use crate::exec::{for_each_row_part, Executor};
use crate::fixedpoint::{Activation, Requant};
use crate::isa::Isa;
use crate::kernels::dot::{DotLayer, DotPolicy, F32Dot, I8Dot};
use crate::kernels::epilogue::{prepare_i8_layer, I8LayerConfig};
use crate::kernels::gemm;
use crate::kernels::sparse::kernel_map::KernelMap;

/// Output rows per gather block (the tile height).
///
/// 256: at a submanifold layer's ~6 neighbours of 27 offsets a block
/// gathers about 57 rows per offset, so each offset's weight panels
/// (packed per block and offset) serve about 7 micro-kernel tiles; at 64
/// rows packing took most of the time.
pub const TILE_ROWS: usize = 256;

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

fn check_io(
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
struct Weights<'a, W> {
    data: &'a [W],
    layout: WeightLayout,
    volume: usize,
    c_in: usize,
    c_out: usize,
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

    /// `W[k]` as the dense product reads it: the slice from `W[k][0]` and
    /// the stride between `W[k][co]` and `W[k][co + 1]` (the layout
    /// resolved once per offset).
    #[inline(always)]
    fn offset(&self, k: usize) -> (&'a [W], usize) {
        let (start, stride) = match self.layout {
            WeightLayout::OffsetMajor => (k * self.c_out * self.c_in, self.c_in),
            WeightLayout::ChannelMajor => (k * self.c_in, self.volume * self.c_in),
        };
        (self.data.get(start..).unwrap_or(&[]), stride)
    }
}

/// One call of a sparse convolution in precision `P`: the policy, the
/// weights and the tensors it reads.
struct Call<'a, P: DotPolicy> {
    policy: P,
    weights: Weights<'a, P::Weight>,
    map: &'a KernelMap<'a>,
    /// `map.n_in() x c_in`.
    input: &'a [P::In],
    /// `map.n_out() x c_out`, added before the activation.
    residual: Option<&'a [P::In]>,
    /// Whether the layer accepts the residual's presence (checked after
    /// the lengths, so a wrong length is reported first).
    residual_ok: Result<()>,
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

/// The direct skeleton: per output row, per offset ascending, a dot
/// product. No scratch.
fn run_direct<P: DotPolicy>(
    call: Call<'_, P>,
    out: &mut [P::Out],
    exec: &impl Executor,
) -> Result<()> {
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
pub trait GatherPolicy: DotPolicy {
    /// A tile element: an input after the conversion the gather applies
    /// once per element (not once per product). Also the scratch element.
    type Tile: bytemuck::Pod + Send;
    /// The accumulators live in the part's output rows (`Acc == Out`, f32),
    /// so the scratch holds only the tile; otherwise the scratch starts
    /// with `TILE_ROWS x c_out` of them.
    const ACC_IN_OUT: bool;
    /// Writes input row `x` (`c_in` values) as gathered row `t` of the
    /// tile, in the form [`GatherPolicy::tile_gemm`] on `isa` reads.
    fn gather_row(&self, isa: Isa, x: &[Self::In], tile: &mut [Self::Tile], t: usize);
    /// The block's product at one offset: `emit(t, co0, ds)` for every
    /// gathered row `t < rows` and run of output channels `co0 ..` (each
    /// channel `co < c_out` exactly once), `ds[j]` the dot product of row
    /// `t` with `W_k[co0 + j]` (`w[co * w_stride ..][..c_in]`) from the
    /// empty sum, `ci` ascending (f32) or exact (int8).
    #[allow(clippy::too_many_arguments)]
    fn tile_gemm(
        &self,
        isa: Isa,
        tile: &[Self::Tile],
        rows: usize,
        c_in: usize,
        w: &[Self::Weight],
        w_stride: usize,
        c_out: usize,
        emit: impl FnMut(usize, usize, &[Self::Acc]),
    );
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
    /// Finishes one output row of a block: its `c_out` accumulators
    /// `acc` and residual run into `out` (the row's outputs; with
    /// `ACC_IN_OUT` the results replace `acc` and `out` is empty), per
    /// channel [`DotPolicy::finish`] (with the bias when the policy adds it
    /// there).
    fn finish_row(
        &self,
        isa: Isa,
        acc: &mut [Self::Acc],
        residual: Option<&[Self::In]>,
        out: &mut [Self::Out],
    );
}

/// The gather-GEMM-scatter skeleton (see the module docs). Scratch:
/// `(TILE_ROWS x c_in [+ TILE_ROWS x c_out]) x parts` tile elements.
fn run_gathered<P: GatherPolicy>(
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
    let isa = exec.isa();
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
                        p.gather_row(isa, call.input_row(i), tile, cnt);
                        local[cnt] = (o - b0) as u16;
                        cnt += 1;
                    }
                }
                // GEMM (cnt x c_in) x W_k^T, scatter-add into the outputs
                // (each accumulator gets one addition per offset).
                let (wk, w_stride) = w.offset(k);
                p.tile_gemm(isa, tile, cnt, c_in, wk, w_stride, c_out, |t, co0, ds| {
                    let lo = local.get(t).copied().unwrap_or(0) as usize;
                    let at = lo * c_out + co0;
                    if let Some(a) = acc.get_mut(at..at + ds.len()) {
                        for (a, &d) in a.iter_mut().zip(ds) {
                            *a = p.add(*a, d);
                        }
                    }
                });
            }
            // Row by row, channels ascending as before.
            for j in 0..b1 - b0 {
                let a = acc.get_mut(j * c_out..(j + 1) * c_out).unwrap_or(&mut []);
                let o = b0 + j;
                let res = call
                    .residual
                    .and_then(|r| r.get(o * c_out..(o + 1) * c_out));
                let at = if P::ACC_IN_OUT {
                    0..0
                } else {
                    (o - r0) * c_out..(o - r0 + 1) * c_out
                };
                p.finish_row(isa, a, res, out.get_mut(at).unwrap_or(&mut []));
            }
            b0 = b1;
        }
    });
    Ok(())
}

// -------------------------------------------------------------- layers ----

/// A prepared sparse convolution: the weights with their shape and what the
/// layer keeps of its precision ([`DotLayer`]). [`SparseConvF32`],
/// [`SparseConvI8`] and [`SparseConvDq`](super::conv_dq::SparseConvDq) are
/// its precisions; [`sparse_conv`] and [`sparse_conv_ref`] run any of them.
#[derive(Clone, Copy, Debug)]
pub struct SparseConv<'a, L: DotLayer> {
    weights: Weights<'a, <L::Dot as DotPolicy>::Weight>,
    layer: L,
}

/// A prepared f32 sparse convolution (borrowed weights `[K][c_out][c_in]`).
pub type SparseConvF32<'a> = SparseConv<'a, F32Dot<'a>>;

/// A prepared int8 sparse convolution: integer-only parameters. Its policy
/// is [`I8Dot`] with the input zero point subtracted per element (products
/// `w * (x - zp_in)`, the accumulator from 0, the bias added saturating in
/// the output stage).
pub type SparseConvI8<'a> = SparseConv<'a, I8Dot<'a>>;

impl<'a, L: DotLayer> SparseConv<'a, L> {
    /// Checks `data.len() == volume * c_out * c_in`.
    pub(crate) fn with_weights(
        volume: usize,
        c_in: usize,
        c_out: usize,
        data: &'a [<L::Dot as DotPolicy>::Weight],
        layout: WeightLayout,
        layer: L,
    ) -> Result<Self> {
        check_len(
            "sparse_conv.weights",
            weights_len(volume, c_in, c_out)?,
            data.len(),
        )?;
        let weights = Weights {
            data,
            layout,
            volume,
            c_in,
            c_out,
        };
        Ok(SparseConv { weights, layer })
    }

    /// Kernel volume K.
    pub fn volume(&self) -> usize {
        self.weights.volume
    }
    /// Input channels.
    pub fn c_in(&self) -> usize {
        self.weights.c_in
    }
    /// Output channels.
    pub fn c_out(&self) -> usize {
        self.weights.c_out
    }
    /// What the layer keeps of its precision.
    pub(crate) fn layer(&self) -> &L {
        &self.layer
    }

    fn call<'c>(
        &'c self,
        map: &'c KernelMap<'c>,
        input: &'c [<L::Dot as DotPolicy>::In],
        residual: Option<&'c [<L::Dot as DotPolicy>::In]>,
    ) -> Call<'c, L::Dot> {
        Call {
            policy: self.layer.policy(),
            weights: self.weights,
            map,
            input,
            residual,
            residual_ok: self
                .layer
                .check_residual("sparse_conv.residual", residual.is_some()),
        }
    }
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
        let f32 = f32_layer(c_out, bias, act)?;
        Self::with_weights(volume, c_in, c_out, weights, WeightLayout::OffsetMajor, f32)
    }
}

/// The f32 policy of a layer with `c_out` outputs (checks the bias length).
pub(crate) fn f32_layer(c_out: usize, bias: &[f32], act: Activation) -> Result<F32Dot<'_>> {
    check_len("sparse_conv.bias", c_out, bias.len())?;
    Ok(F32Dot {
        bias: Some(bias),
        act,
    })
}

/// Float-side description of an int8 sparse convolution, turned into a
/// [`SparseConvI8`] by [`SparseConvI8::prepare`]: its shape and the
/// [`I8LayerConfig`] every int8 dot-product layer carries.
#[derive(Clone, Copy, Debug)]
pub struct SparseConvI8Config<'a> {
    /// Kernel volume K (27 subm k3, 8 k2 s2).
    pub volume: usize,
    /// Input channels.
    pub c_in: usize,
    /// Output channels.
    pub c_out: usize,
    /// Weights `[K][c_out][c_in]` and their quantisation.
    pub layer: I8LayerConfig<'a>,
}

impl<'a> SparseConvI8<'a> {
    /// One-time parameter math: checks shapes, weight range ([-127, 127]),
    /// zero points, the accumulator bound `K * c_in * 255 * 127 <= i32::MAX`
    /// (`CapacityExceeded` "sparse_conv.accumulator_terms" otherwise), and
    /// derives the output stage ([`EpilogueI8::prepare`](crate::kernels::epilogue::EpilogueI8::prepare): per-channel
    /// `s_in * s_w[co] / s_out` into `requant`, `c_out` entries, and the
    /// residual's Q19.12 rescaling).
    pub fn prepare(cfg: &SparseConvI8Config<'a>, requant: &'a mut [Requant]) -> Result<Self> {
        let (vol, c_in, c_out) = (cfg.volume, cfg.c_in, cfg.c_out);
        let n_w = weights_len(vol, c_in, c_out)?;
        let q = &cfg.layer;
        let epi = prepare_i8_layer!("sparse_conv", q, n_w, c_out, requant)?;
        let terms = checked_mul("sparse_conv.accumulator_terms", vol, c_in)?;
        crate::error::check_capacity("sparse_conv.accumulator_terms", MAX_I8_TERMS, terms)?;
        // zp_in subtracted per element: a missing neighbour is real 0.
        let pol = I8Dot::with_zero_point(q.bias.unwrap_or(&[]), epi, q.input.zero_point);
        Self::with_weights(vol, c_in, c_out, q.weights, WeightLayout::OffsetMajor, pol)
    }

    /// [`SparseConvI8::prepare`] with the storage carved from `arena`
    /// (layout: [`sparse_conv_i8_prepare_plan`]).
    pub fn prepare_in(cfg: &SparseConvI8Config<'a>, arena: &mut Arena<'a>) -> Result<Self> {
        let requant = arena.alloc::<Requant>(cfg.c_out)?;
        Self::prepare(cfg, requant)
    }

    /// The per-channel requantisation multipliers.
    pub fn requant(&self) -> &[Requant] {
        self.layer.epilogue.requant()
    }
}

// ------------------------------------------------------------ policies ----

/// The per-output product of [`GatherPolicy::tile_gemm`]: per gathered
/// row, per output channel, `dot(row, W_k[co])` (the scalar reference, and
/// the fallback of the SIMD paths).
#[allow(clippy::too_many_arguments)]
fn tile_gemm_ref<T, W, A>(
    tile: &[T],
    rows: usize,
    c_in: usize,
    w: &[W],
    w_stride: usize,
    c_out: usize,
    mut emit: impl FnMut(usize, usize, &[A]),
    dot: impl Fn(&[T], &[W]) -> A,
) {
    for t in 0..rows {
        let x = tile.get(t * c_in..(t + 1) * c_in).unwrap_or(&[]);
        for co in 0..c_out {
            let wr = w.get(co * w_stride..co * w_stride + c_in).unwrap_or(&[]);
            emit(t, co, &[dot(x, wr)]);
        }
    }
}

/// Copies `x` into row `t` (of `x.len()`) of `tile`.
#[inline(always)]
fn put_row<T: Copy>(tile: &mut [T], t: usize, x: &[T]) {
    let c_in = x.len();
    if let Some(d) = tile.get_mut(t * c_in..(t + 1) * c_in) {
        d.copy_from_slice(x);
    }
}

impl GatherPolicy for F32Dot<'_> {
    type Tile = f32;
    const ACC_IN_OUT: bool = true;
    #[inline(always)]
    fn gather_row(&self, _isa: Isa, x: &[f32], tile: &mut [f32], t: usize) {
        put_row(tile, t, x);
    }
    /// The tiled product ([`gemm::for_each_dot_f32`], each output's
    /// sequential order) on a SIMD `isa`, else the per-output loop.
    fn tile_gemm(
        &self,
        isa: Isa,
        tile: &[f32],
        rows: usize,
        c_in: usize,
        w: &[f32],
        w_stride: usize,
        c_out: usize,
        mut emit: impl FnMut(usize, usize, &[f32]),
    ) {
        if !isa.is_scalar()
            && gemm::for_each_dot_f32(isa, tile, c_in, rows, c_in, w, w_stride, c_out, &mut emit)
        {
            return;
        }
        tile_gemm_ref(tile, rows, c_in, w, w_stride, c_out, emit, |x, w| {
            self.dot(0.0, x, w)
        })
    }
    fn split<'s>(
        out: &'s mut [f32],
        scratch: &'s mut [f32],
        _acc_len: usize,
    ) -> (&'s mut [f32], &'s mut [f32], &'s mut [f32]) {
        (out, scratch, &mut [])
    }
    #[inline(always)]
    fn finish_row(&self, _isa: Isa, acc: &mut [f32], residual: Option<&[f32]>, _out: &mut [f32]) {
        for (co, a) in acc.iter_mut().enumerate() {
            *a = self.finish(co, *a, residual.and_then(|r| r.get(co).copied()));
        }
    }
}

/// Whether the int8 tile is gathered as raw i8 rows for the SIMD product
/// (`sum w x - zp_in sum w`), rather than as `x - zp_in` in i32 for the
/// scalar loop (which then subtracts once per element, not per product).
#[inline(always)]
fn i8_tile_is_raw(isa: Isa, c_in: usize) -> bool {
    !isa.is_scalar() && c_in <= gemm::I8_MAX_K
}

// Every partial sum is a sum of at most K * c_in terms of magnitude
// <= 255 * 127: <= i32::MAX (prepare checks the bound), so the wrapping
// SIMD sums are the exact ones.
impl GatherPolicy for I8Dot<'_> {
    /// `x - zp_in` in [-255, 255] (scalar), or 4 raw i8 inputs per element
    /// (SIMD; the tile's bytes), as `i8_tile_is_raw` chooses.
    type Tile = i32;
    const ACC_IN_OUT: bool = false;
    #[inline(always)]
    fn gather_row(&self, isa: Isa, x: &[i8], tile: &mut [i32], t: usize) {
        if i8_tile_is_raw(isa, x.len()) {
            put_row(bytemuck::cast_slice_mut::<i32, i8>(tile), t, x);
        } else if let Some(d) = tile.get_mut(t * x.len()..(t + 1) * x.len()) {
            for (d, &s) in d.iter_mut().zip(x) {
                *d = s as i32 - self.zp_in;
            }
        }
    }
    fn tile_gemm(
        &self,
        isa: Isa,
        tile: &[i32],
        rows: usize,
        c_in: usize,
        w: &[i8],
        w_stride: usize,
        c_out: usize,
        mut emit: impl FnMut(usize, usize, &[i32]),
    ) {
        if i8_tile_is_raw(isa, c_in) {
            let raw = bytemuck::cast_slice::<i32, i8>(tile);
            let zp = self.zp_in;
            let each = &mut emit;
            if !gemm::for_each_dot_i8(isa, raw, c_in, rows, c_in, w, w_stride, c_out, zp, each) {
                // Not reached for checked shapes; exact all the same.
                tile_gemm_ref(raw, rows, c_in, w, w_stride, c_out, emit, |x, w| {
                    self.dot(0, x, w)
                });
            }
            return;
        }
        tile_gemm_ref(tile, rows, c_in, w, w_stride, c_out, emit, |x, w| {
            let mut d = 0i32;
            for (&a, &b) in w.iter().zip(x) {
                d += a as i32 * b;
            }
            d
        })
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
    /// [`DotPolicy::finish_run`]: the bias and output stage, branch-free.
    fn finish_row(&self, isa: Isa, acc: &mut [i32], residual: Option<&[i8]>, out: &mut [i8]) {
        self.finish_run(isa, 0, acc, residual, out)
    }
}

// ------------------------------------------------------------- entries ----

/// Sparse convolution, gather-GEMM-scatter (see the module doc), f32 or
/// int8. `input`: `map.n_in() x c_in` (int8: at the config's input
/// parameters); `residual` (optional in f32, int8 iff prepared with one):
/// `map.n_out() x c_out`, added before the activation; `out`: `map.n_out()
/// x c_out`. Scratch in a frame of `arena`:
/// [`sparse_conv_f32_scratch_bytes`]`(c_in, parts)` resp.
/// [`sparse_conv_i8_scratch_bytes`]`(c_in, c_out, parts)` bytes with
/// `parts = exec.part_count(n_out)`.
///
/// Errors: `ShapeMismatch` for any length, then `InvalidParameter`
/// (`"sparse_conv.residual"`) when the residual's presence differs from the
/// prepared parameters; the arena's when the scratch does not fit.
pub fn sparse_conv<L>(
    exec: &impl Executor,
    conv: &SparseConv<'_, L>,
    map: &KernelMap<'_>,
    input: &[<L::Dot as DotPolicy>::In],
    residual: Option<&[<L::Dot as DotPolicy>::In]>,
    out: &mut [<L::Dot as DotPolicy>::Out],
    arena: &mut Arena<'_>,
) -> Result<()>
where
    L: DotLayer<Dot: GatherPolicy>,
{
    run_gathered(conv.call(map, input, residual), out, arena, exec)
}

/// Direct reference of every precision: per output row, per offset
/// (ascending), a dot product (int8: of `W_k[co]` with `x - zp_in`). Same
/// arguments and errors as [`sparse_conv`] minus the scratch; bit-exact
/// with it. The float layer of an int8 model
/// ([`SparseConvDq`](super::conv_dq::SparseConvDq)) runs only this one.
pub fn sparse_conv_ref<L: DotLayer>(
    exec: &impl Executor,
    conv: &SparseConv<'_, L>,
    map: &KernelMap<'_>,
    input: &[<L::Dot as DotPolicy>::In],
    residual: Option<&[<L::Dot as DotPolicy>::In]>,
    out: &mut [<L::Dot as DotPolicy>::Out],
) -> Result<()> {
    run_direct(conv.call(map, input, residual), out, exec)
}

/// [`sparse_conv`] under the name the f32 backend calls.
pub use self::sparse_conv as sparse_conv_f32;
/// [`sparse_conv`] under the name the int8 backend calls.
pub use self::sparse_conv as sparse_conv_i8;
/// [`sparse_conv_ref`] of an f32 layer.
pub use self::sparse_conv_ref as sparse_conv_f32_ref;
/// [`sparse_conv_ref`] of an int8 layer.
pub use self::sparse_conv_ref as sparse_conv_i8_ref;
