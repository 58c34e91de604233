//! The tiled dense product under the dot-product ops: panels of 16 weight
//! rows packed once into a stack buffer, 8-row tiles of the input through
//! the ISA's micro-kernel ([`crate::kernels::isa`]), then per output the
//! policy's bias and finish. Linear's row parts run through here
//! ([`DotPolicy::dense`]); conv2d and sparse conv can use
//! [`for_each_dot_i8`] / [`for_each_dot_f32`] the same way.
//!
//! Loop order: blocks of input rows that fit L2; per block, every panel of
//! 16 output channels packed once (4-byte groups: cheap next to the
//! block's products); per panel, 8-row tiles.
//!
//! Results are the per-output loop's ([`dense_ref`]) bit for bit: an int8
//! dot product is an exact integer in any order, and the f32 micro-kernels
//! keep each output's order (`+0.0`, then `+ x[c] * w[c]` for `c`
//! ascending), after which bias and finish run in the skeleton's order.
//!
//! Depth limit: the packed panel lives on the stack, 16 KiB at most:
//! `k <= 1024` for i8 ([`I8_MAX_K`]), `k <= 256` for f32 ([`F32_MAX_K`]);
//! deeper layers run the per-output loop (still exact, just scalar).

use crate::kernels::dot::DotPolicy;
use crate::kernels::isa::{self, rows_fit as fits, Isa, MR, NR, TILE};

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

/// Outputs `(r, o0 + j)` from their dot products `accs[j]`: per output
/// the bias if any, then [`DotPolicy::finish`] with the residual element,
/// stored into `out` (a run of one row, so the row is sliced once).
#[inline(always)]
fn emit<P: DotPolicy>(
    pol: &P,
    d: &Dense<'_, P::In, P::Weight>,
    out: &mut [P::Out],
    r: usize,
    o0: usize,
    accs: &[P::Acc],
) {
    let at = r * d.n + o0;
    let Some(ys) = out.get_mut(at..at + accs.len()) else {
        return;
    };
    let res = d.residual.and_then(|s| s.get(at..at + accs.len()));
    for (j, (y, &acc)) in ys.iter_mut().zip(accs).enumerate() {
        let o = o0 + j;
        let acc = match pol.bias(o) {
            Some(b) => pol.add(acc, b),
            None => acc,
        };
        *y = pol.finish(o, acc, res.and_then(|s| s.get(j).copied()));
    }
}

/// The per-output loop (the reference, and every policy's default
/// [`DotPolicy::dense`]): per row, per output channel `o`, in this order:
/// [`DotPolicy::dot`] over `c = 0, 1, ...` from [`DotPolicy::zero`], the
/// bias, [`DotPolicy::finish`].
pub fn dense_ref<P: DotPolicy>(pol: &P, d: &Dense<'_, P::In, P::Weight>, out: &mut [P::Out]) {
    for r in 0..d.rows {
        let xr = d.x.get(r * d.k..(r + 1) * d.k).unwrap_or(&[]);
        for o in 0..d.n {
            let wr = d.weights.get(o * d.k..(o + 1) * d.k).unwrap_or(&[]);
            let acc = pol.dot(pol.zero(), xr, wr);
            emit(pol, d, out, r, o, &[acc]);
        }
    }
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
/// bit-identical to [`DotPolicy::dot`] of [`crate::kernels::dot::F32Dot`].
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

/// [`DotPolicy::dense`] of an int8 policy on a SIMD `isa`: the tiled
/// product with `zp_in` subtracted per element, then bias and finish.
/// False (nothing written) when the tiled path does not apply.
pub(crate) fn dense_i8<P>(
    pol: &P,
    isa: Isa,
    zp_in: i32,
    d: &Dense<'_, i8, i8>,
    out: &mut [P::Out],
) -> bool
where
    P: DotPolicy<In = i8, Weight = i8, Acc = i32>,
{
    let (k, n) = (d.k, d.n);
    for_each_dot_i8(
        isa,
        d.x,
        k,
        d.rows,
        k,
        d.weights,
        k,
        n,
        zp_in,
        |r, o0, accs| emit(pol, d, out, r, o0, accs),
    )
}

/// [`DotPolicy::dense`] of an f32 policy on a SIMD `isa` (see
/// [`dense_i8`]).
pub(crate) fn dense_f32<P>(pol: &P, isa: Isa, d: &Dense<'_, f32, f32>, out: &mut [P::Out]) -> bool
where
    P: DotPolicy<In = f32, Weight = f32, Acc = f32>,
{
    let (k, n) = (d.k, d.n);
    for_each_dot_f32(isa, d.x, k, d.rows, k, d.weights, k, n, |r, o0, accs| {
        emit(pol, d, out, r, o0, accs)
    })
}
