//! The scalar micro-kernels: the oracle every ISA must match bit for bit,
//! and the kernel of CPUs without SIMD (and of aarch64 until its kernels
//! are merged). Safe code; the caller ([`super::gemm_i8`] /
//! [`super::gemm_f32`]) has checked the lengths, and short slices only
//! shorten the loops here (never a panic).

use super::{NR, PV_TILE, TILE};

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

/// Attention's int8 P.V (see [`super::pv_i8`]): `acc[r * 16 + c] += sum_j
/// e[r][j] * (v[j][c] - zv)` in wrapping i64, keys ascending.
#[allow(clippy::too_many_arguments)]
pub fn pv_i8(
    e: &[i32],
    e_stride: usize,
    rows: usize,
    keys: usize,
    v: &[i8],
    v_stride: usize,
    n: usize,
    zv: i32,
    acc: &mut [i64; PV_TILE],
) {
    for (r, acc_r) in acc.chunks_exact_mut(NR).take(rows).enumerate() {
        let er = x_row(e, r, e_stride, keys);
        for (j, &ej) in er.iter().enumerate() {
            let vr = x_row(v, j, v_stride, n);
            for (a, &vv) in acc_r.iter_mut().zip(vr) {
                // |v - zv| <= 2^31 + 127: the product fits i64.
                *a = a.wrapping_add((ej as i64).wrapping_mul(vv as i64 - zv as i64));
            }
        }
    }
}

/// Attention's f32 P.V (see [`super::pv_f32`]): `acc[r * 16 + c] =
/// acc[r * 16 + c] + p[r][j] as f64 * v[j][c] as f64`, keys ascending.
#[allow(clippy::too_many_arguments)]
pub fn pv_f32(
    p: &[f32],
    p_stride: usize,
    rows: usize,
    keys: usize,
    v: &[f32],
    v_stride: usize,
    n: usize,
    acc: &mut [f64; PV_TILE],
) {
    for (r, acc_r) in acc.chunks_exact_mut(NR).take(rows).enumerate() {
        let pr = x_row(p, r, p_stride, keys);
        for (j, &pj) in pr.iter().enumerate() {
            let vr = x_row(v, j, v_stride, n);
            for (a, &vv) in acc_r.iter_mut().zip(vr) {
                *a += pj as f64 * vv as f64;
            }
        }
    }
}
