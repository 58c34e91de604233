//! The tiled dense product under the dot-product ops: panels of 16 weight
//! rows packed once into a stack buffer, 8-row tiles of the input through
//! the ISA's micro-kernel ([`crate::kernels::isa`]), then per output the
//! policy's bias and finish. Linear's row parts run through here
//! ([`DotPolicy::dense`]); conv2d and sparse conv can use
//! [`for_each_dot_i8`] / [`for_each_dot_f32`] the same way.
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

/// Output `(r, o)` from its dot product `acc`: the bias if any, then
/// [`DotPolicy::finish`] with the residual element, stored into `out`.
#[inline(always)]
fn emit<P: DotPolicy>(
    pol: &P,
    d: &Dense<'_, P::In, P::Weight>,
    out: &mut [P::Out],
    r: usize,
    o: usize,
    mut acc: P::Acc,
) {
    if let Some(b) = pol.bias(o) {
        acc = pol.add(acc, b);
    }
    let at = r * d.n + o;
    let res = d.residual.and_then(|s| s.get(at).copied());
    if let Some(y) = out.get_mut(at) {
        *y = pol.finish(o, acc, res);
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
            emit(pol, d, out, r, o, acc);
        }
    }
}

/// Calls `emit(r, o, sum_c w_o[c] * (x_r[c] - zp_in))` (wrapping i32) once
/// for every row `r < rows` (`x_r = x[r * x_stride ..][..k]`) and output
/// channel `o < n` (`w_o = w[o * w_stride ..][..k]`), panel by panel of 16
/// channels, 8-row tiles through `isa`'s i8 micro-kernel. The sum is the
/// exact dot product whenever that fits i32 (the ops bound it at load).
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
    mut emit: impl FnMut(usize, usize, i32),
) -> bool {
    if k > I8_MAX_K || !fits(rows, x_stride, k, x.len()) || !fits(n, w_stride, k, w.len()) {
        return false;
    }
    let mut panel = Panel([0i8; I8_MAX_K * NR]);
    let mut colsum = [0i32; NR];
    for n0 in (0..n).step_by(NR) {
        let nn = (n - n0).min(NR);
        let wp = w.get(n0 * w_stride..).unwrap_or(&[]);
        if isa::pack_i8(wp, w_stride, nn, k, &mut panel.0, &mut colsum).is_err() {
            return false;
        }
        // sum w (x - zp) = sum w x - zp sum w: the correction per channel.
        let corr: [i32; NR] = core::array::from_fn(|j| zp_in.wrapping_mul(colsum[j]));
        for r0 in (0..rows).step_by(MR) {
            let m = (rows - r0).min(MR);
            let xt = x.get(r0 * x_stride..).unwrap_or(&[]);
            let mut acc = [0i32; TILE];
            if isa::gemm_i8(isa, xt, x_stride, m, k, &panel.0, &colsum, &mut acc).is_err() {
                return false;
            }
            for (r, acc_r) in acc.chunks_exact(NR).take(m).enumerate() {
                for (j, (&a, &c)) in acc_r.iter().zip(&corr).take(nn).enumerate() {
                    emit(r0 + r, n0 + j, a.wrapping_sub(c));
                }
            }
        }
    }
    true
}

/// Calls `emit(r, o, dot)` once for every row `r < rows` and output channel
/// `o < n` (layout as [`for_each_dot_i8`]), `dot` the f32 dot product
/// `((+0.0 + x[0] w[0]) + x[1] w[1]) + ...` in channel order, bit-identical
/// to [`DotPolicy::dot`] of [`crate::kernels::dot::F32Dot`].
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
    mut emit: impl FnMut(usize, usize, f32),
) -> bool {
    if k > F32_MAX_K || !fits(rows, x_stride, k, x.len()) || !fits(n, w_stride, k, w.len()) {
        return false;
    }
    let mut panel = Panel([0f32; F32_MAX_K * NR]);
    for n0 in (0..n).step_by(NR) {
        let nn = (n - n0).min(NR);
        let wp = w.get(n0 * w_stride..).unwrap_or(&[]);
        if isa::pack_f32(wp, w_stride, nn, k, &mut panel.0).is_err() {
            return false;
        }
        for r0 in (0..rows).step_by(MR) {
            let m = (rows - r0).min(MR);
            let xt = x.get(r0 * x_stride..).unwrap_or(&[]);
            // The empty sum is +0.0, as DotPolicy::zero.
            let mut acc = [0f32; TILE];
            if isa::gemm_f32(isa, xt, x_stride, m, k, &panel.0, &mut acc).is_err() {
                return false;
            }
            for (r, acc_r) in acc.chunks_exact(NR).take(m).enumerate() {
                for (j, &a) in acc_r.iter().take(nn).enumerate() {
                    emit(r0 + r, n0 + j, a);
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
        |r, o, acc| emit(pol, d, out, r, o, acc),
    )
}

/// [`DotPolicy::dense`] of an f32 policy on a SIMD `isa` (see
/// [`dense_i8`]).
pub(crate) fn dense_f32<P>(pol: &P, isa: Isa, d: &Dense<'_, f32, f32>, out: &mut [P::Out]) -> bool
where
    P: DotPolicy<In = f32, Weight = f32, Acc = f32>,
{
    let (k, n) = (d.k, d.n);
    for_each_dot_f32(isa, d.x, k, d.rows, k, d.weights, k, n, |r, o, acc| {
        emit(pol, d, out, r, o, acc)
    })
}
