//! The scalar micro-kernels: the oracle every ISA must match bit for bit,
//! and the kernel of CPUs without SIMD (and of aarch64 until its kernels
//! are merged). Safe code; the caller ([`super::gemm_i8`] /
//! [`super::gemm_f32`]) has checked the lengths, and short slices only
//! shorten the loops here (never a panic).

use super::{NR, TILE};

/// Input row `r` (`k` elements at `x_stride`), empty when out of range.
#[inline(always)]
fn x_row<T>(x: &[T], r: usize, x_stride: usize, k: usize) -> &[T] {
    x.get(r * x_stride..r * x_stride + k).unwrap_or(&[])
}

/// `acc[r * 16 + j] += sum_{c < k} x[r][c] * w_j[c]` in wrapping i32 (see
/// [`super::gemm_i8`]); `colsum` is not needed (signed x signed).
pub fn gemm_i8(
    x: &[i8],
    x_stride: usize,
    m: usize,
    k: usize,
    data: &[i8],
    _colsum: &[i32; NR],
    acc: &mut [i32; TILE],
) {
    for (r, acc_r) in acc.chunks_exact_mut(NR).take(m).enumerate() {
        let xr = x_row(x, r, x_stride, k);
        for (j, a) in acc_r.iter_mut().enumerate() {
            let mut s = *a;
            for (c, &xv) in xr.iter().enumerate() {
                let w = data.get((c / 4) * 64 + j * 4 + c % 4).copied().unwrap_or(0);
                s = s.wrapping_add(xv as i32 * w as i32);
            }
            *a = s;
        }
    }
}

/// `acc[r * 16 + j] = acc[r * 16 + j] + x[r][c] * w_j[c]`, `c` ascending,
/// a separate multiply and add (see [`super::gemm_f32`]).
pub fn gemm_f32(
    x: &[f32],
    x_stride: usize,
    m: usize,
    k: usize,
    data: &[f32],
    acc: &mut [f32; TILE],
) {
    for (r, acc_r) in acc.chunks_exact_mut(NR).take(m).enumerate() {
        let xr = x_row(x, r, x_stride, k);
        for (j, a) in acc_r.iter_mut().enumerate() {
            let mut s = *a;
            for (c, &xv) in xr.iter().enumerate() {
                let w = data.get(c * NR + j).copied().unwrap_or(0.0);
                s += xv * w;
            }
            *a = s;
        }
    }
}
