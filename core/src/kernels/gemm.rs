//! The tiled dense product under the dot-product ops: panels of 16 weight
//! rows packed once into a stack buffer, 8-row tiles of the input through
//! the ISA's micro-kernel ([`crate::isa`]), each row run of dot products
//! handed to the caller (which adds bias and finish). Linear's row parts
//! (`DotPolicy::dense` in [`crate::kernels::dot`]) and sparse conv's
//! gathered tiles run through [`for_each_dot_i8`] / [`for_each_dot_f32`].
//!
//! Loop order: blocks of input rows that fit L2; per block, every panel of
//! 16 output channels packed once (4-byte groups: cheap next to the
//! block's products); per panel, 8-row tiles.
//!
//! Results are the per-output loop's (`dot::dense_ref`) bit for bit: an int8
//! dot product is an exact integer in any order, and the f32 micro-kernels
//! keep each output's order (`+0.0`, then `+ x[c] * w[c]` for `c`
//! ascending), after which bias and finish run in the skeleton's order.
//!
//! Depth limit: the packed panel lives on the stack, 16 KiB at most:
//! `k <= 1024` for i8 ([`I8_MAX_K`]), `k <= 256` for f32 ([`F32_MAX_K`]);
//! deeper layers run the per-output loop (still exact, just scalar).

use crate::isa::{self, rows_fit as fits, Isa, MR, NR, TILE};

/// Deepest i8 product the tiled path takes (a 16 KiB packed panel).
pub const I8_MAX_K: usize = 1024;
/// Deepest f32 product the tiled path takes (a 16 KiB packed panel).
pub const F32_MAX_K: usize = 256;

/// A packed panel buffer, cache-line aligned for the micro-kernels' loads.
#[repr(C, align(64))]
struct Panel<T, const N: usize>([T; N]);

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
/// (`w_o = w[o * w_stride ..][..k]`), `dots[j] = sum_c w_{o0+j}[c] *
/// (x_r[c] - zp_in)` in wrapping i32, each output exactly once. The sum is
/// the exact dot product whenever it fits i32 (the ops bound it at load).
/// Order: blocks of rows whose inputs fit L2, in each every panel of 16
/// channels packed once, its 8-row tiles through `isa`'s i8 micro-kernel.
///
/// Returns false, having emitted nothing, when `k > I8_MAX_K` or the rows
/// do not fit `x` / `w`; the caller then runs its per-output loop.
#[allow(clippy::too_many_arguments)]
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
    mut emit: impl FnMut(usize, usize, &[i32]),
) -> bool {
    if k > I8_MAX_K || !fits(rows, x_stride, k, x.len()) || !fits(n, w_stride, k, w.len()) {
        return false;
    }
    let mut panel = Panel([0i8; I8_MAX_K * NR]);
    let mut colsum = [0i32; NR];
    let rb = block_rows(x_stride);
    for b0 in (0..rows).step_by(rb) {
        let b1 = (b0 + rb).min(rows);
        for n0 in (0..n).step_by(NR) {
            let nn = (n - n0).min(NR);
            let wp = w.get(n0 * w_stride..).unwrap_or(&[]);
            if isa::pack_i8(wp, w_stride, nn, k, &mut panel.0, &mut colsum).is_err() {
                return false;
            }
            // sum w (x - zp) = sum w x - zp sum w: the correction per channel.
            let corr: [i32; NR] = core::array::from_fn(|j| zp_in.wrapping_mul(colsum[j]));
            for r0 in (b0..b1).step_by(MR) {
                let m = (b1 - r0).min(MR);
                let xt = x.get(r0 * x_stride..).unwrap_or(&[]);
                let mut acc = [0i32; TILE];
                if isa::gemm_i8(isa, xt, x_stride, m, k, &panel.0, &colsum, &mut acc).is_err() {
                    return false;
                }
                for (r, acc_r) in acc.chunks_exact_mut(NR).take(m).enumerate() {
                    for (a, &c) in acc_r.iter_mut().zip(&corr) {
                        *a = a.wrapping_sub(c);
                    }
                    emit(r0 + r, n0, &acc_r[..nn]);
                }
            }
        }
    }
    true
}

/// Calls `emit(r, o0, &dots)` for every row and run of up to 16 output
/// channels (layout and order as [`for_each_dot_i8`]), `dots[j]` the f32
/// dot product `((+0.0 + x[0] w[0]) + x[1] w[1]) + ...` in channel order,
/// bit-identical to `DotPolicy::dot` of
/// [`F32Dot`](crate::kernels::dot::F32Dot).
///
/// Returns false, having emitted nothing, when `k > F32_MAX_K` or the rows
/// do not fit `x` / `w`.
#[allow(clippy::too_many_arguments)]
pub fn for_each_dot_f32(
    isa: Isa,
    x: &[f32],
    x_stride: usize,
    rows: usize,
    k: usize,
    w: &[f32],
    w_stride: usize,
    n: usize,
    mut emit: impl FnMut(usize, usize, &[f32]),
) -> bool {
    if k > F32_MAX_K || !fits(rows, x_stride, k, x.len()) || !fits(n, w_stride, k, w.len()) {
        return false;
    }
    let mut panel = Panel([0f32; F32_MAX_K * NR]);
    let rb = block_rows(x_stride * 4);
    for b0 in (0..rows).step_by(rb) {
        let b1 = (b0 + rb).min(rows);
        for n0 in (0..n).step_by(NR) {
            let nn = (n - n0).min(NR);
            let wp = w.get(n0 * w_stride..).unwrap_or(&[]);
            if isa::pack_f32(wp, w_stride, nn, k, &mut panel.0).is_err() {
                return false;
            }
            for r0 in (b0..b1).step_by(MR) {
                let m = (b1 - r0).min(MR);
                let xt = x.get(r0 * x_stride..).unwrap_or(&[]);
                // The empty sum is +0.0, as DotPolicy::zero.
                let mut acc = [0f32; TILE];
                if isa::gemm_f32(isa, xt, x_stride, m, k, &panel.0, &mut acc).is_err() {
                    return false;
                }
                for (r, acc_r) in acc.chunks_exact(NR).take(m).enumerate() {
                    emit(r0 + r, n0, &acc_r[..nn]);
                }
            }
        }
    }
    true
}
