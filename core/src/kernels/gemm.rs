//! The tiled dense product under the dot-product ops: panels of 16 weight
//! rows packed into a stack buffer, 8-row tiles of the input through the
//! ISA's micro-kernel ([`crate::isa`]), each row run of dot products handed
//! to the caller (which adds bias and finish).
//! - [`for_each_dot_i8`] / [`for_each_dot_f32`]: one product per output,
//!   for linear's row parts (`DotPolicy::dense` in [`crate::kernels::dot`])
//!   and sparse conv's gathered tiles.
//! - [`for_each_tap_dot`]: outputs that sum several taps (conv2d's kernel
//!   rows), the accumulators carried from tap to tap.
//!
//! One loop skeleton per product, generic over [`TileElem`] (the
//! precision's packing and micro-kernel).
//!
//! Results are the per-output loops' bit for bit: an int8 dot product is an
//! exact integer in any order, and the f32 micro-kernels continue each
//! output's sequential chain (`acc + x[c] * w[c]`, `c` ascending) from the
//! accumulator they are given, so splitting a product into taps and depth
//! chunks, carried in order, changes nothing.
//!
//! Depth: the packed panel lives on the stack, 16 KiB at most: `k <= 1024`
//! for i8 ([`I8_MAX_K`]), `k <= 256` for f32 ([`F32_MAX_K`]). The dense
//! product's deeper layers run the per-output loop (still exact, just
//! scalar); the tap product splits a deeper tap into chunks.

use crate::error::Result;
use crate::isa::{self, rows_fit as fits, Isa, MR, NR, TILE};

/// Deepest i8 product the tiled path takes (a 16 KiB packed panel).
pub const I8_MAX_K: usize = 1024;
/// Deepest f32 product the tiled path takes (a 16 KiB packed panel).
pub const F32_MAX_K: usize = 256;

/// A packed panel buffer, cache-line aligned for the micro-kernels' loads.
#[repr(C, align(64))]
struct Panel<T, const N: usize>([T; N]);

/// One precision of the tiled product: its accumulator, its packed panel
/// and its micro-kernel (the [`crate::isa`] functions of that type).
pub trait TileElem: Copy + Sync {
    /// The micro-kernel's accumulator.
    type Acc: Copy + Default;
    /// Deepest product one packed panel holds.
    const MAX_K: usize;
    /// Runs `f` on a zeroed stack panel of `MAX_K * 16` elements.
    fn with_panel<R>(f: impl FnOnce(&mut [Self]) -> R) -> R;
    /// Packs weight rows `j < n` (`w[j * w_stride ..][..k]`) into `panel`,
    /// their sums into `sums` (i8; f32 leaves them 0).
    fn pack(
        w: &[Self],
        w_stride: usize,
        n: usize,
        k: usize,
        panel: &mut [Self],
        sums: &mut [i32; NR],
    ) -> Result<()>;
    /// `acc += x_tile . panel` for `m` rows of depth `k` (see
    /// [`isa::gemm_i8`] / [`isa::gemm_f32`]).
    #[allow(clippy::too_many_arguments)]
    fn gemm(
        isa: Isa,
        x: &[Self],
        x_stride: usize,
        m: usize,
        k: usize,
        panel: &[Self],
        sums: &[i32; NR],
        acc: &mut [Self::Acc; TILE],
    ) -> Result<()>;
    /// Subtracts `corr[j]` (the input zero point's share, `zp * sum w_j`,
    /// wrapping) from a row's accumulators; f32 has no zero point.
    fn correct(acc: &mut [Self::Acc], corr: &[i32; NR]);
}

impl TileElem for i8 {
    type Acc = i32;
    const MAX_K: usize = I8_MAX_K;
    #[inline(always)]
    fn with_panel<R>(f: impl FnOnce(&mut [i8]) -> R) -> R {
        let mut p = Panel([0i8; I8_MAX_K * NR]);
        f(&mut p.0)
    }
    #[inline(always)]
    fn pack(
        w: &[i8],
        ws: usize,
        n: usize,
        k: usize,
        p: &mut [i8],
        s: &mut [i32; NR],
    ) -> Result<()> {
        isa::pack_i8(w, ws, n, k, p, s)
    }
    #[inline(always)]
    fn gemm(
        isa: Isa,
        x: &[i8],
        xs: usize,
        m: usize,
        k: usize,
        p: &[i8],
        s: &[i32; NR],
        acc: &mut [i32; TILE],
    ) -> Result<()> {
        isa::gemm_i8(isa, x, xs, m, k, p, s, acc)
    }
    #[inline(always)]
    fn correct(acc: &mut [i32], corr: &[i32; NR]) {
        for (a, &c) in acc.iter_mut().zip(corr) {
            *a = a.wrapping_sub(c);
        }
    }
}

impl TileElem for f32 {
    type Acc = f32;
    const MAX_K: usize = F32_MAX_K;
    #[inline(always)]
    fn with_panel<R>(f: impl FnOnce(&mut [f32]) -> R) -> R {
        let mut p = Panel([0f32; F32_MAX_K * NR]);
        f(&mut p.0)
    }
    #[inline(always)]
    fn pack(
        w: &[f32],
        ws: usize,
        n: usize,
        k: usize,
        p: &mut [f32],
        _: &mut [i32; NR],
    ) -> Result<()> {
        isa::pack_f32(w, ws, n, k, p)
    }
    #[inline(always)]
    fn gemm(
        isa: Isa,
        x: &[f32],
        xs: usize,
        m: usize,
        k: usize,
        p: &[f32],
        _: &[i32; NR],
        acc: &mut [f32; TILE],
    ) -> Result<()> {
        isa::gemm_f32(isa, x, xs, m, k, p, acc)
    }
    #[inline(always)]
    fn correct(_: &mut [f32], _: &[i32; NR]) {}
}

/// `zp * sums[j]` per channel, wrapping: the zero point's share of a dot.
#[inline(always)]
fn zero_point_share(zp: i32, sums: &[i32; NR]) -> [i32; NR] {
    core::array::from_fn(|j| zp.wrapping_mul(sums[j]))
}

/// `rows` rows of a dense product, as linear's row part sees them: `x` is
/// `rows x k`, `weights` is `[n][k]`, `residual` (if any) and the output
/// `rows x n`, all row-major.
#[derive(Clone, Copy, Debug)]
pub struct Dense<'a, I, W> {
    /// Input rows.
    pub rows: usize,
    /// Input channels (the dot products' depth).
    pub k: usize,
    /// Output channels.
    pub n: usize,
    /// `rows x k` inputs.
    pub x: &'a [I],
    /// `[n][k]` weights.
    pub weights: &'a [W],
    /// `rows x n` residual elements, if the layer adds one.
    pub residual: Option<&'a [I]>,
}

/// Bytes of input rows one block keeps hot in L2 while every panel of
/// the layer passes over them (each panel is packed once per block).
const BLOCK_BYTES: usize = 192 * 1024;

/// Rows per block for rows of `row_bytes`: a multiple of [`MR`], at least
/// one tile.
fn block_rows(row_bytes: usize) -> usize {
    (BLOCK_BYTES / row_bytes.max(1) / MR).max(1) * MR
}

/// Calls `emit(r, o0, &dots)` for every row `r < rows` (`x_r = x[r *
/// x_stride ..][..k]`) and run of up to 16 output channels `o0 ..`
/// (`w_o = w[o * w_stride ..][..k]`), each output exactly once, `dots[j]`
/// the product of `x_r` and `w_{o0+j}` from the empty sum: i8 `sum_c
/// w[c] * (x[c] - zp_in)` in wrapping i32 (the exact dot product whenever
/// it fits i32, which the ops bound at load), f32 `((+0.0 + x[0] w[0]) +
/// x[1] w[1]) + ...` (`zp_in` unused), bit-identical to `DotPolicy::dot`.
/// Order: blocks of rows whose inputs fit L2, in each every panel of 16
/// channels packed once, its 8-row tiles through `isa`'s micro-kernel.
///
/// Returns false, having emitted nothing, when `k > T::MAX_K` or the rows
/// do not fit `x` / `w`; the caller then runs its per-output loop.
/// Never inlined, as [`for_each_tap_dot`] (a 16 KiB stack panel).
#[allow(clippy::too_many_arguments)]
#[inline(never)]
pub fn for_each_dot<T: TileElem>(
    isa: Isa,
    x: &[T],
    x_stride: usize,
    rows: usize,
    k: usize,
    w: &[T],
    w_stride: usize,
    n: usize,
    zp_in: i32,
    mut emit: impl FnMut(usize, usize, &[T::Acc]),
) -> bool {
    if k > T::MAX_K || !fits(rows, x_stride, k, x.len()) || !fits(n, w_stride, k, w.len()) {
        return false;
    }
    T::with_panel(|panel| {
        let mut sums = [0i32; NR];
        let rb = block_rows(x_stride * core::mem::size_of::<T>());
        for b0 in (0..rows).step_by(rb) {
            let b1 = (b0 + rb).min(rows);
            for n0 in (0..n).step_by(NR) {
                let nn = (n - n0).min(NR);
                let wp = w.get(n0 * w_stride..).unwrap_or(&[]);
                if T::pack(wp, w_stride, nn, k, panel, &mut sums).is_err() {
                    return false;
                }
                // sum w (x - zp) = sum w x - zp sum w: the correction per channel.
                let corr = zero_point_share(zp_in, &sums);
                for r0 in (b0..b1).step_by(MR) {
                    let m = (b1 - r0).min(MR);
                    let xt = x.get(r0 * x_stride..).unwrap_or(&[]);
                    // The empty sum (+0.0 for f32, as DotPolicy::zero).
                    let mut acc = [T::Acc::default(); TILE];
                    if T::gemm(isa, xt, x_stride, m, k, panel, &sums, &mut acc).is_err() {
                        return false;
                    }
                    for (r, acc_r) in acc.chunks_exact_mut(NR).take(m).enumerate() {
                        T::correct(acc_r, &corr);
                        emit(r0 + r, n0, &acc_r[..nn]);
                    }
                }
            }
        }
        true
    })
}

/// [`for_each_dot`] of int8 (kept for its callers' signatures).
#[allow(clippy::too_many_arguments)]
#[inline]
pub fn for_each_dot_i8(
    isa: Isa,
    x: &[i8],
    x_stride: usize,
    rows: usize,
    k: usize,
    w: &[i8],
    w_stride: usize,
    n: usize,
    zp_in: i32,
    emit: impl FnMut(usize, usize, &[i32]),
) -> bool {
    for_each_dot(isa, x, x_stride, rows, k, w, w_stride, n, zp_in, emit)
}

/// [`for_each_dot`] of f32 (no zero point).
#[allow(clippy::too_many_arguments)]
#[inline]
pub fn for_each_dot_f32(
    isa: Isa,
    x: &[f32],
    x_stride: usize,
    rows: usize,
    k: usize,
    w: &[f32],
    w_stride: usize,
    n: usize,
    emit: impl FnMut(usize, usize, &[f32]),
) -> bool {
    for_each_dot(isa, x, x_stride, rows, k, w, w_stride, n, 0, emit)
}

// ---------------------------------------------------------------------------
// products summed over taps (conv2d)
// ---------------------------------------------------------------------------

/// Most tiles one [`for_each_tap_dot`] call takes: their accumulators
/// (32 x 8 x 16 = 4096 values, 16 KiB) stay on the stack while the panels
/// of every tap pass over them, so each panel is packed once per 256
/// output pixels (packing is a transposing copy, costlier per element
/// than a multiply-add: at 8 tiles it took about half of a 3x3 layer's
/// time on 512 channels).
pub const MAX_TAP_TILES: usize = 32;

/// A product summed over taps, shared by a set of tiles: output `(r, o)`
/// of a tile whose row 0 starts at `x0` is `init(o) + sum_{t < taps}
/// sum_{c < depth} x[x0 + r * x_stride + t * x_tap + c] * w[o * w_stride +
/// w0 + t * w_tap + c]` (i8: `x - zp_in`), `t` then `c` ascending. For a
/// convolution: a tap is a kernel row, `depth` its valid columns times
/// `c_in`, `x_stride` the stride times `c_in`.
#[derive(Clone, Copy, Debug)]
pub struct TapProduct<'a, I, W> {
    /// The input.
    pub x: &'a [I],
    /// Distance of consecutive rows of a tile in `x`.
    pub x_stride: usize,
    /// Distance of consecutive taps in `x`.
    pub x_tap: usize,
    /// Elements of one tap's contiguous run.
    pub depth: usize,
    /// Taps per output.
    pub taps: usize,
    /// The weights.
    pub w: &'a [W],
    /// Distance of consecutive output channels in `w`.
    pub w_stride: usize,
    /// Offset of tap 0 of channel 0 in `w`.
    pub w0: usize,
    /// Distance of consecutive taps in `w`.
    pub w_tap: usize,
    /// Output channels.
    pub n: usize,
}

/// Up to [`MR`] rows of a [`TapProduct`]: row 0 at `x0` in its input, the
/// caller's id of row 0 (rows are `id, id + step, id + 2 step, ...`).
#[derive(Clone, Copy, Debug, Default)]
pub struct TapTile {
    /// Offset of row 0, tap 0 in the input.
    pub x0: usize,
    /// Rows (at most [`MR`]).
    pub m: usize,
    /// The caller's id of row 0.
    pub id: usize,
    /// Distance of consecutive rows' ids.
    pub step: usize,
}

/// Calls `emit(id, o0, &accs)` for every row of every tile (ids from
/// [`TapTile::id`]) and run of up to 16 channels `o0 ..`, `accs[j]` the
/// output `(row, o0 + j)` of `p` started from `init(o0 + j)` (see
/// [`TapProduct`]; f32 in that order, bit for bit; i8 wrapping). Per panel
/// of 16 channels, per tap, per depth chunk of at most `T::MAX_K`: the
/// panel packed once, then every tile through `isa`'s micro-kernel.
///
/// Returns false, having emitted nothing, when more than
/// [`MAX_TAP_TILES`] tiles or a tile of more than [`MR`] rows are given,
/// or a tile's rows or the weights do not fit.
///
/// Never inlined: its 32 KiB of stack buffers stay out of the frames of
/// callers that run the per-output loop instead (the scalar ECU build).
#[inline(never)]
pub fn for_each_tap_dot<T: TileElem>(
    isa: Isa,
    p: &TapProduct<'_, T, T>,
    tiles: &[TapTile],
    zp_in: i32,
    init: impl Fn(usize) -> T::Acc,
    mut emit: impl FnMut(usize, usize, &[T::Acc]),
) -> bool {
    if tiles.len() > MAX_TAP_TILES || !tap_product_fits(p, tiles) {
        return false;
    }
    T::with_panel(|panel| {
        let mut sums = [0i32; NR];
        let mut accs = [[T::Acc::default(); TILE]; MAX_TAP_TILES];
        for n0 in (0..p.n).step_by(NR) {
            let nn = (p.n - n0).min(NR);
            let start: [T::Acc; NR] = core::array::from_fn(|j| init(n0 + j.min(nn - 1)));
            for acc in accs.iter_mut().take(tiles.len()) {
                for row in acc.chunks_exact_mut(NR) {
                    row.copy_from_slice(&start);
                }
            }
            let mut corr = [0i32; NR];
            for t in 0..p.taps {
                for c0 in (0..p.depth).step_by(T::MAX_K) {
                    let k = (p.depth - c0).min(T::MAX_K);
                    let w_at = n0 * p.w_stride + p.w0 + t * p.w_tap + c0;
                    let wp = p.w.get(w_at..).unwrap_or(&[]);
                    if T::pack(wp, p.w_stride, nn, k, panel, &mut sums).is_err() {
                        return false;
                    }
                    let share = zero_point_share(zp_in, &sums);
                    for (c, s) in corr.iter_mut().zip(share) {
                        *c = c.wrapping_add(s);
                    }
                    for (tile, acc) in tiles.iter().zip(accs.iter_mut()) {
                        let xt = p.x.get(tile.x0 + t * p.x_tap + c0..).unwrap_or(&[]);
                        if T::gemm(isa, xt, p.x_stride, tile.m, k, panel, &sums, acc).is_err() {
                            return false;
                        }
                    }
                }
            }
            for (tile, acc) in tiles.iter().zip(accs.iter_mut()) {
                for (r, acc_r) in acc.chunks_exact_mut(NR).take(tile.m).enumerate() {
                    T::correct(acc_r, &corr);
                    emit(tile.id + r * tile.step, n0, &acc_r[..nn]);
                }
            }
        }
        true
    })
}

/// Whether every tile's rows of every tap, and every channel's taps, lie
/// inside `p.x` and `p.w` (overflow-free), so no micro-kernel call fails.
fn tap_product_fits<I, W>(p: &TapProduct<'_, I, W>, tiles: &[TapTile]) -> bool {
    let last_tap = p.taps.saturating_sub(1);
    let span = |tap: usize| {
        tap.checked_mul(last_tap)
            .and_then(|v| v.checked_add(p.depth))
    };
    let (Some(x_span), Some(w_span)) = (span(p.x_tap), span(p.w_tap)) else {
        return false;
    };
    let x_ok = tiles.iter().all(|t| {
        p.x.len()
            .checked_sub(t.x0)
            .is_some_and(|len| fits(t.m, p.x_stride, x_span, len))
    });
    let w_ok =
        p.w.len()
            .checked_sub(p.w0)
            .is_some_and(|len| fits(p.n, p.w_stride, w_span, len));
    tiles.iter().all(|t| t.m <= MR) && (p.taps == 0 || p.depth == 0 || (x_ok && w_ok))
}
