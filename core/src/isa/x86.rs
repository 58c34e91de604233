//! x86_64 micro-kernels: AVX2, AVX-VNNI (ymm) and AVX-512 VNNI (zmm), for
//! the packed panels of `mod.rs`. Each public kernel splits its `m <= 8`
//! rows into register blocks (a const-generic row count, so the
//! accumulators are a fixed array the compiler keeps in registers):
//! - AVX-512: one zmm of 16 channels per row, all 8 rows in one block
//!   (8 accumulators of the 32 zmm registers);
//! - AVX-VNNI / AVX2 f32: two ymm per row, blocks of 4 rows (8
//!   accumulators of the 16 ymm registers, the weights loaded once per
//!   block and step);
//! - AVX2 i8: `vpmaddwd` on i16 gives two partial sums per channel, so a
//!   ymm holds 4 channels: blocks of 4 rows x 8 channels.
//!
//! Exactness: i8 partial sums are wrapping i32 additions of exact products
//! (`vpdpbusd` / `vpmaddwd` do not saturate; `vpmaddubsw` / `vpdpbusds`,
//! which do, are never used), so any order gives the oracle's sum. VNNI
//! multiplies u8 x i8: it feeds `x ^ 0x80 = x + 128` and subtracts
//! `128 * colsum[j]` (wrapping) at the end. f32 lanes are output channels
//! and each step is `_mm*_add_ps(acc, _mm*_mul_ps(x, w))` in `c` order:
//! two roundings, as the scalar `acc + x * w` (no FMA).
//!
//! Memory: every read is inside the checked lengths: x rows `r < m` at
//! `r * x_stride + c`, `c < k` (the `k % 4` tail read byte-wise), panel
//! bytes `< round_up(k, 4) * 16` (i8) or `< k * 16` (f32).

use core::arch::x86_64::*;

use super::{NR, PV_TILE, TILE};
use crate::fixedpoint::Requant;

/// Calls `$f::<N>(args)` for the row count `$m` among the listed `N`s (the
/// const-generic register block; other counts do nothing).
macro_rules! by_rows {
    ($m:expr => $f:ident $args:tt; $($n:literal)*) => {
        match $m {
            $($n => $f::<$n> $args,)*
            _ => {}
        }
    };
}

/// The VNNI sign flip of four i8 inputs (`x ^ 0x80` in each byte).
const FLIP: i32 = 0x8080_8080_u32 as i32;

/// Input bytes `x[base + c]`, `c < 4`, as a little-endian u32 (each byte
/// one element; `len < 4` bytes read, the rest 0).
///
/// # Safety
/// `x[base .. base + len]` is in bounds and `len <= 4`.
#[inline(always)]
unsafe fn x4(x: *const i8, base: usize, len: usize) -> i32 {
    if len == 4 {
        // SAFETY: the caller guarantees 4 readable bytes at `base`.
        return unsafe { x.add(base).cast::<i32>().read_unaligned() };
    }
    let mut b = [0u8; 4];
    for (i, v) in b.iter_mut().enumerate().take(len) {
        // SAFETY: i < len, inside the caller's bounds.
        *v = unsafe { *x.add(base + i) } as u8;
    }
    i32::from_le_bytes(b)
}

// ---------------------------------------------------------------------------
// AVX-512 VNNI
// ---------------------------------------------------------------------------

/// i8 GEMM tile with zmm `vpdpbusd` (16 channels = one zmm per row).
///
/// # Safety
/// The CPU has AVX-512 F/BW/VL/VNNI; `m <= 8`, rows `r < m` of `k` at
/// `x_stride` lie inside `x`, `data.len() >= round_up(k, 4) * 16`.
#[target_feature(enable = "avx512f,avx512bw,avx512vl,avx512vnni")]
pub(super) unsafe fn gemm_i8_avx512(
    x: &[i8],
    x_stride: usize,
    m: usize,
    k: usize,
    data: &[i8],
    colsum: &[i32; NR],
    acc: &mut [i32; TILE],
) {
    // SAFETY (every arm): same contract as this function, M == m.
    unsafe { by_rows!(m => i8_512(x, x_stride, k, data, colsum, acc); 1 2 3 4 5 6 7 8) }
}

/// [`gemm_i8_avx512`] for `M` rows.
///
/// # Safety
/// As [`gemm_i8_avx512`] with `m == M`.
#[target_feature(enable = "avx512f,avx512bw,avx512vl,avx512vnni")]
#[inline]
unsafe fn i8_512<const M: usize>(
    x: &[i8],
    x_stride: usize,
    k: usize,
    data: &[i8],
    colsum: &[i32; NR],
    acc: &mut [i32; TILE],
) {
    let (xp, wp) = (x.as_ptr(), data.as_ptr());
    let mut t = [_mm512_setzero_si512(); M];
    let groups = k.div_ceil(4);
    for g in 0..groups {
        let len = (k - g * 4).min(4);
        // SAFETY: g * 64 + 64 <= round_up(k, 4) * 16 <= data.len().
        let w = unsafe { _mm512_loadu_si512(wp.add(g * 64).cast()) };
        for (r, tr) in t.iter_mut().enumerate() {
            // SAFETY: r < m and g * 4 + len <= k: inside row r of x.
            let xv = unsafe { x4(xp, r * x_stride + g * 4, len) } ^ FLIP;
            *tr = _mm512_dpbusd_epi32(*tr, _mm512_set1_epi32(xv), w);
        }
    }
    // sum (x + 128) w - 128 sum w = sum x w, all wrapping.
    // SAFETY: colsum is 16 i32 = 64 bytes.
    let corr = _mm512_slli_epi32::<7>(unsafe { _mm512_loadu_si512(colsum.as_ptr().cast()) });
    let ap = acc.as_mut_ptr();
    for (r, tr) in t.iter().enumerate() {
        // SAFETY: r < 8, so acc[r * 16 .. r * 16 + 16] is inside the tile.
        unsafe {
            let a = _mm512_loadu_si512(ap.add(r * NR).cast());
            let s = _mm512_add_epi32(a, _mm512_sub_epi32(*tr, corr));
            _mm512_storeu_si512(ap.add(r * NR).cast(), s);
        }
    }
}

/// f32 GEMM tile with zmm multiply then add (16 channels = one zmm per row).
///
/// # Safety
/// The CPU has AVX-512 F/BW/VL/VNNI; `m <= 8`, rows `r < m` of `k` at
/// `x_stride` lie inside `x`, `data.len() >= k * 16`.
#[target_feature(enable = "avx512f,avx512bw,avx512vl,avx512vnni")]
pub(super) unsafe fn gemm_f32_avx512(
    x: &[f32],
    x_stride: usize,
    m: usize,
    k: usize,
    data: &[f32],
    acc: &mut [f32; TILE],
) {
    // SAFETY (every arm): same contract as this function, M == m.
    unsafe { by_rows!(m => f32_512(x, x_stride, k, data, acc); 1 2 3 4 5 6 7 8) }
}

/// [`gemm_f32_avx512`] for `M` rows.
///
/// # Safety
/// As [`gemm_f32_avx512`] with `m == M`.
#[target_feature(enable = "avx512f,avx512bw,avx512vl,avx512vnni")]
#[inline]
unsafe fn f32_512<const M: usize>(
    x: &[f32],
    x_stride: usize,
    k: usize,
    data: &[f32],
    acc: &mut [f32; TILE],
) {
    let (xp, wp, ap) = (x.as_ptr(), data.as_ptr(), acc.as_mut_ptr());
    let mut t = [_mm512_setzero_ps(); M];
    for (r, tr) in t.iter_mut().enumerate() {
        // SAFETY: r < 8: inside the tile.
        *tr = unsafe { _mm512_loadu_ps(ap.add(r * NR)) };
    }
    for c in 0..k {
        // SAFETY: c * 16 + 16 <= k * 16 <= data.len().
        let w = unsafe { _mm512_loadu_ps(wp.add(c * NR)) };
        for (r, tr) in t.iter_mut().enumerate() {
            // SAFETY: r < m, c < k: inside row r of x.
            let xv = _mm512_set1_ps(unsafe { *xp.add(r * x_stride + c) });
            *tr = _mm512_add_ps(*tr, _mm512_mul_ps(xv, w));
        }
    }
    for (r, tr) in t.iter().enumerate() {
        // SAFETY: r < 8: inside the tile.
        unsafe { _mm512_storeu_ps(ap.add(r * NR), *tr) };
    }
}

// ---------------------------------------------------------------------------
// AVX-VNNI (ymm)
// ---------------------------------------------------------------------------

/// i8 GEMM tile with ymm `vpdpbusd` (AVX-VNNI): two ymm per row, blocks of
/// up to 4 rows.
///
/// # Safety
/// The CPU has AVX2 and AVX-VNNI; lengths as [`gemm_i8_avx512`].
#[target_feature(enable = "avx2,avxvnni")]
pub(super) unsafe fn gemm_i8_avxvnni(
    x: &[i8],
    x_stride: usize,
    m: usize,
    k: usize,
    data: &[i8],
    colsum: &[i32; NR],
    acc: &mut [i32; TILE],
) {
    let mut r0 = 0;
    while r0 < m {
        let rows = (m - r0).min(4);
        // SAFETY (every arm): rows r0 .. r0 + M <= m, lengths as this
        // function's contract.
        unsafe { by_rows!(rows => i8_vnni256(x, x_stride, r0, k, data, colsum, acc); 1 2 3 4) }
        r0 += rows;
    }
}

/// Rows `r0 .. r0 + M` of [`gemm_i8_avxvnni`].
///
/// # Safety
/// As [`gemm_i8_avxvnni`] with `r0 + M <= m`.
#[target_feature(enable = "avx2,avxvnni")]
#[inline]
unsafe fn i8_vnni256<const M: usize>(
    x: &[i8],
    x_stride: usize,
    r0: usize,
    k: usize,
    data: &[i8],
    colsum: &[i32; NR],
    acc: &mut [i32; TILE],
) {
    let (xp, wp) = (x.as_ptr(), data.as_ptr());
    let mut t = [[_mm256_setzero_si256(); 2]; M];
    let groups = k.div_ceil(4);
    for g in 0..groups {
        let len = (k - g * 4).min(4);
        // SAFETY: g * 64 + 64 <= round_up(k, 4) * 16 <= data.len().
        let (w0, w1) = unsafe {
            (
                _mm256_loadu_si256(wp.add(g * 64).cast()),
                _mm256_loadu_si256(wp.add(g * 64 + 32).cast()),
            )
        };
        for (r, tr) in t.iter_mut().enumerate() {
            // SAFETY: r0 + r < m and g * 4 + len <= k: inside that row of x.
            let xv = unsafe { x4(xp, (r0 + r) * x_stride + g * 4, len) } ^ FLIP;
            let xb = _mm256_set1_epi32(xv);
            tr[0] = _mm256_dpbusd_avx_epi32(tr[0], xb, w0);
            tr[1] = _mm256_dpbusd_avx_epi32(tr[1], xb, w1);
        }
    }
    let cp = colsum.as_ptr();
    // SAFETY: colsum holds 16 i32.
    let corr = unsafe {
        [
            _mm256_slli_epi32::<7>(_mm256_loadu_si256(cp.cast())),
            _mm256_slli_epi32::<7>(_mm256_loadu_si256(cp.add(8).cast())),
        ]
    };
    let ap = acc.as_mut_ptr();
    for (r, tr) in t.iter().enumerate() {
        for h in 0..2 {
            // SAFETY: r0 + r < 8: inside the tile.
            unsafe {
                let p = ap.add((r0 + r) * NR + h * 8);
                let a = _mm256_loadu_si256(p.cast());
                let s = _mm256_add_epi32(a, _mm256_sub_epi32(tr[h], corr[h]));
                _mm256_storeu_si256(p.cast(), s);
            }
        }
    }
}

// ---------------------------------------------------------------------------
// AVX2
// ---------------------------------------------------------------------------

/// i8 GEMM tile with AVX2 `vpmaddwd` on sign-extended i16 (exact, no
/// saturation): blocks of up to 4 rows x 8 channels.
///
/// # Safety
/// The CPU has AVX2; lengths as [`gemm_i8_avx512`].
#[target_feature(enable = "avx2")]
pub(super) unsafe fn gemm_i8_avx2(
    x: &[i8],
    x_stride: usize,
    m: usize,
    k: usize,
    data: &[i8],
    _colsum: &[i32; NR],
    acc: &mut [i32; TILE],
) {
    let mut r0 = 0;
    while r0 < m {
        let rows = (m - r0).min(4);
        for half in 0..2 {
            // SAFETY (every arm): rows r0 .. r0 + M <= m, half < 2, lengths
            // as this function's contract.
            unsafe { by_rows!(rows => i8_avx2(x, x_stride, r0, half, k, data, acc); 1 2 3 4) }
        }
        r0 += rows;
    }
}

/// Rows `r0 .. r0 + M`, channels `half * 8 .. half * 8 + 8` of
/// [`gemm_i8_avx2`]. A group's 4 weights of 4 channels sign-extend into
/// one ymm of i16 (`[j][c % 4]`); the row's 4 inputs, sign-extended and
/// broadcast, `vpmaddwd` into two i32 partial sums per channel, which a
/// horizontal add joins at the end.
///
/// # Safety
/// As [`gemm_i8_avx2`] with `r0 + M <= m`, `half < 2`.
#[target_feature(enable = "avx2")]
#[inline]
unsafe fn i8_avx2<const M: usize>(
    x: &[i8],
    x_stride: usize,
    r0: usize,
    half: usize,
    k: usize,
    data: &[i8],
    acc: &mut [i32; TILE],
) {
    let (xp, wp) = (x.as_ptr(), data.as_ptr());
    let mut t = [[_mm256_setzero_si256(); 2]; M];
    let groups = k.div_ceil(4);
    for g in 0..groups {
        let len = (k - g * 4).min(4);
        let at = g * 64 + half * 32;
        // SAFETY: at + 32 <= round_up(k, 4) * 16 <= data.len().
        let (wa, wb) = unsafe {
            (
                _mm256_cvtepi8_epi16(_mm_loadu_si128(wp.add(at).cast())),
                _mm256_cvtepi8_epi16(_mm_loadu_si128(wp.add(at + 16).cast())),
            )
        };
        for (r, tr) in t.iter_mut().enumerate() {
            // SAFETY: r0 + r < m and g * 4 + len <= k: inside that row of x.
            let xv = unsafe { x4(xp, (r0 + r) * x_stride + g * 4, len) };
            // [x0 x1 x2 x3] as i16 in the low 64 bits, then in every quad.
            let x16 = _mm_cvtepi8_epi16(_mm_cvtsi32_si128(xv));
            let xb = _mm256_broadcastq_epi64(x16);
            tr[0] = _mm256_add_epi32(tr[0], _mm256_madd_epi16(xb, wa));
            tr[1] = _mm256_add_epi32(tr[1], _mm256_madd_epi16(xb, wb));
        }
    }
    let ap = acc.as_mut_ptr();
    for (r, tr) in t.iter().enumerate() {
        // tr[0] = [ch0 ch0 ch1 ch1 | ch2 ch2 ch3 ch3] partials, tr[1] the
        // same for ch4..7; hadd gives [ch0 ch1 ch4 ch5 | ch2 ch3 ch6 ch7],
        // the quad permute (0, 2, 1, 3) restores channel order.
        let s = _mm256_permute4x64_epi64::<0b11_01_10_00>(_mm256_hadd_epi32(tr[0], tr[1]));
        // SAFETY: r0 + r < 8, half < 2: inside the tile.
        unsafe {
            let p = ap.add((r0 + r) * NR + half * 8);
            let a = _mm256_loadu_si256(p.cast());
            _mm256_storeu_si256(p.cast(), _mm256_add_epi32(a, s));
        }
    }
}

/// f32 GEMM tile with ymm multiply then add (AVX2; also AVX-VNNI's f32):
/// two ymm per row, blocks of up to 4 rows.
///
/// # Safety
/// The CPU has AVX2; lengths as [`gemm_f32_avx512`].
#[target_feature(enable = "avx2")]
pub(super) unsafe fn gemm_f32_avx2(
    x: &[f32],
    x_stride: usize,
    m: usize,
    k: usize,
    data: &[f32],
    acc: &mut [f32; TILE],
) {
    let mut r0 = 0;
    while r0 < m {
        let rows = (m - r0).min(4);
        // SAFETY (every arm): rows r0 .. r0 + M <= m, lengths as this
        // function's contract.
        unsafe { by_rows!(rows => f32_avx2(x, x_stride, r0, k, data, acc); 1 2 3 4) }
        r0 += rows;
    }
}

/// Rows `r0 .. r0 + M` of [`gemm_f32_avx2`].
///
/// # Safety
/// As [`gemm_f32_avx2`] with `r0 + M <= m`.
#[target_feature(enable = "avx2")]
#[inline]
unsafe fn f32_avx2<const M: usize>(
    x: &[f32],
    x_stride: usize,
    r0: usize,
    k: usize,
    data: &[f32],
    acc: &mut [f32; TILE],
) {
    let (xp, wp, ap) = (x.as_ptr(), data.as_ptr(), acc.as_mut_ptr());
    let mut t = [[_mm256_setzero_ps(); 2]; M];
    for (r, tr) in t.iter_mut().enumerate() {
        // SAFETY: r0 + r < 8: inside the tile.
        unsafe {
            let p = ap.add((r0 + r) * NR);
            *tr = [_mm256_loadu_ps(p), _mm256_loadu_ps(p.add(8))];
        }
    }
    for c in 0..k {
        // SAFETY: c * 16 + 16 <= k * 16 <= data.len().
        let (w0, w1) = unsafe {
            (
                _mm256_loadu_ps(wp.add(c * NR)),
                _mm256_loadu_ps(wp.add(c * NR + 8)),
            )
        };
        for (r, tr) in t.iter_mut().enumerate() {
            // SAFETY: r0 + r < m, c < k: inside that row of x.
            let xv = _mm256_set1_ps(unsafe { *xp.add((r0 + r) * x_stride + c) });
            tr[0] = _mm256_add_ps(tr[0], _mm256_mul_ps(xv, w0));
            tr[1] = _mm256_add_ps(tr[1], _mm256_mul_ps(xv, w1));
        }
    }
    for (r, tr) in t.iter().enumerate() {
        // SAFETY: r0 + r < 8: inside the tile.
        unsafe {
            let p = ap.add((r0 + r) * NR);
            _mm256_storeu_ps(p, tr[0]);
            _mm256_storeu_ps(p.add(8), tr[1]);
        }
    }
}

/// The int8 output stage without residual, clamp activation, 16 channels
/// per step: `out[j] = clamp(sat_i8(requant(sat_i32(acc[j] + bias[j]),
/// rq[j]) + zp), min, max)`, bit-exact with the scalar `requantize_i8`
/// (see `isa::requant_clamp_i8` for why `sat_i8(x + zp)` in i64 equals
/// the scalar's `sat_i8(sat_i32(x) +sat zp)`).
///
/// # Safety
/// The CPU has AVX-512 F/BW/VL; `acc.len() >= out.len()`, `rq.len() >=
/// out.len()`, and `bias` is empty or `bias.len() >= out.len()`.
#[target_feature(enable = "avx512f,avx512bw,avx512vl")]
pub(super) unsafe fn requant_clamp_i8_avx512(
    acc: &[i32],
    bias: &[i32],
    rq: &[Requant],
    zp: i32,
    min: i8,
    max: i8,
    out: &mut [i8],
) {
    let n = out.len();
    let (vmin, vmax) = (_mm_set1_epi8(min), _mm_set1_epi8(max));
    let mut j = 0;
    while j < n {
        let len = (n - j).min(16);
        let m16 = ((1u32 << len) - 1) as u16;
        // SAFETY: channels j .. j + len <= n of each slice (the contract).
        let (q0, q1) = unsafe {
            (
                requant8(acc, bias, rq, zp, j, len.min(8)),
                requant8(acc, bias, rq, zp, j + 8, len.saturating_sub(8)),
            )
        };
        let q = _mm_min_epi8(_mm_max_epi8(_mm_unpacklo_epi64(q0, q1), vmin), vmax);
        // SAFETY: the mask stores only bytes `j .. j + len <= n` of out.
        unsafe { _mm_mask_storeu_epi8(out.as_mut_ptr().add(j), m16, q) };
        j += 16;
    }
}

/// Channels `at .. at + lanes` (`lanes <= 8`) of [`requant_clamp_i8_avx512`]
/// before the clamp, in the low `lanes` bytes.
///
/// # Safety
/// AVX-512 F/BW/VL; `at + lanes` within `acc`, `rq` and (if non-empty)
/// `bias`.
#[target_feature(enable = "avx512f,avx512bw,avx512vl")]
#[inline]
unsafe fn requant8(
    acc: &[i32],
    bias: &[i32],
    rq: &[Requant],
    zp: i32,
    at: usize,
    lanes: usize,
) -> __m128i {
    if lanes == 0 {
        return _mm_setzero_si128();
    }
    let m8 = ((1u32 << lanes) - 1) as u8;
    // SAFETY: masked loads read only lanes < `lanes`, inside the slices.
    let a = unsafe {
        _mm512_maskz_cvtepi32_epi64(m8, _mm256_maskz_loadu_epi32(m8, acc.as_ptr().add(at)))
    };
    let a = if bias.is_empty() {
        a
    } else {
        // SAFETY: as above (bias is as long as the run when non-empty).
        let b = unsafe {
            _mm512_maskz_cvtepi32_epi64(m8, _mm256_maskz_loadu_epi32(m8, bias.as_ptr().add(at)))
        };
        // acc +sat bias: exact in i64, then clamped to i32.
        let lo = _mm512_set1_epi64(i32::MIN as i64);
        let hi = _mm512_set1_epi64(i32::MAX as i64);
        _mm512_min_epi64(_mm512_max_epi64(_mm512_add_epi64(a, b), lo), hi)
    };
    // (multiplier, shift) pairs: one i64 lane each (Requant is repr(C)).
    let m16 = ((1u32 << (2 * lanes)) - 1) as u16;
    // SAFETY: 2 * lanes i32 of `rq[at..]`, inside rq.
    let p = unsafe { _mm512_maskz_loadu_epi32(m16, rq.as_ptr().add(at).cast::<i32>()) };
    let shift = _mm512_srai_epi64(p, 32);
    // Q0.31 x i32: vpmuldq multiplies the low signed 32 bits of each lane
    // (the multiplier; `a` fits i32), |prod| < 2^62.
    let prod = _mm512_mul_epi32(a, p);
    let one = _mm512_set1_epi64(1);
    let nsh = _mm512_sub_epi64(_mm512_set1_epi64(31), shift);
    let nsh = _mm512_min_epi64(_mm512_max_epi64(nsh, one), _mm512_set1_epi64(62));
    let round = _mm512_sllv_epi64(one, _mm512_sub_epi64(nsh, one));
    let x = _mm512_srav_epi64(_mm512_add_epi64(prod, round), nsh);
    // sat_i8(x + zp): |x| < 2^61, exact in i64; vpmovsqb saturates.
    _mm512_cvtsepi64_epi8(_mm512_add_epi64(x, _mm512_set1_epi64(zp as i64)))
}

// ---------------------------------------------------------------------------
// Attention P.V (lanes = value columns, i64 / f64 accumulators)
// ---------------------------------------------------------------------------
//
// Exactness: int8 lanes hold `v - zv` (|zv| <= 2^16, so it fits the low
// 32 bits `vpmuldq` multiplies) times the broadcast `e_j`, an exact i64
// product, added in wrapping i64 (the oracle's sum in any order). f32
// lanes hold `v` widened to f64 (exact) times the broadcast `p_j` in
// f64 (exact: 24 + 24 bits), then one f64 addition per key in key order,
// as the scalar `acc + p * v`. Columns `>= n` load as 0 (masked loads or
// a zeroed copy) and are never read back by the caller.

/// The `n <= 16` bytes of value row `v[at .. at + n]` in an xmm (0 above).
///
/// # Safety
/// `at + n <= v.len()`, `n <= 16`.
#[inline(always)]
unsafe fn v16_i8(v: &[i8], at: usize, n: usize) -> __m128i {
    if n == 16 {
        // SAFETY: 16 readable bytes at `at` (the caller).
        return unsafe { _mm_loadu_si128(v.as_ptr().add(at).cast()) };
    }
    if n == 8 {
        // SAFETY: 8 readable bytes at `at` (the caller).
        return unsafe { _mm_loadl_epi64(v.as_ptr().add(at).cast()) };
    }
    let mut b = [0i8; 16];
    // SAFETY: `at + n <= v.len()` and `n < 16`: both ranges in bounds.
    unsafe { core::ptr::copy_nonoverlapping(v.as_ptr().add(at), b.as_mut_ptr(), n) };
    // SAFETY: `b` is 16 bytes.
    unsafe { _mm_loadu_si128(b.as_ptr().cast()) }
}

/// int8 P.V on zmm (see `isa::pv_i8`): two zmm of 8 i64 per row.
///
/// # Safety
/// The CPU has AVX-512 F/BW/VL; `rows <= 4`, `n <= 16`, rows `r < rows`
/// of `keys` at `e_stride` inside `e`, rows `j < keys` of `n` at
/// `v_stride` inside `v`, `|zv| <= 2^16`.
#[allow(clippy::too_many_arguments)]
#[target_feature(enable = "avx512f,avx512bw,avx512vl")]
pub(super) unsafe fn pv_i8_avx512(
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
    // SAFETY (every arm): same contract as this function, R == rows.
    unsafe { by_rows!(rows => pv_i8_512(e, e_stride, keys, v, v_stride, n, zv, acc); 1 2 3 4) }
}

/// [`pv_i8_avx512`] for `R` rows.
///
/// # Safety
/// As [`pv_i8_avx512`] with `rows == R`.
#[allow(clippy::too_many_arguments)]
#[target_feature(enable = "avx512f,avx512bw,avx512vl")]
#[inline]
unsafe fn pv_i8_512<const R: usize>(
    e: &[i32],
    e_stride: usize,
    keys: usize,
    v: &[i8],
    v_stride: usize,
    n: usize,
    zv: i32,
    acc: &mut [i64; PV_TILE],
) {
    let (ep, vp) = (e.as_ptr(), v.as_ptr());
    let mask = ((1u32 << n) - 1) as u16;
    let z = _mm512_set1_epi64(zv as i64);
    let mut t = [[_mm512_setzero_si512(); 2]; R];
    for j in 0..keys {
        // SAFETY: the mask reads bytes `j * v_stride + c`, c < n: inside v.
        let x = unsafe { _mm_maskz_loadu_epi8(mask, vp.add(j * v_stride)) };
        let lo = _mm512_sub_epi64(_mm512_cvtepi8_epi64(x), z);
        let hi = _mm512_sub_epi64(_mm512_cvtepi8_epi64(_mm_srli_si128::<8>(x)), z);
        for (r, tr) in t.iter_mut().enumerate() {
            // SAFETY: r < rows, j < keys: inside row r of e.
            let eb = _mm512_set1_epi64(unsafe { *ep.add(r * e_stride + j) } as i64);
            tr[0] = _mm512_add_epi64(tr[0], _mm512_mul_epi32(eb, lo));
            tr[1] = _mm512_add_epi64(tr[1], _mm512_mul_epi32(eb, hi));
        }
    }
    let ap = acc.as_mut_ptr();
    for (r, tr) in t.iter().enumerate() {
        for (h, th) in tr.iter().enumerate() {
            // SAFETY: r < 4, h < 2: inside the 64-entry tile.
            unsafe {
                let p = ap.add(r * NR + h * 8);
                let a = _mm512_loadu_si512(p.cast());
                _mm512_storeu_si512(p.cast(), _mm512_add_epi64(a, *th));
            }
        }
    }
}

/// f32 P.V on zmm (see `isa::pv_f32`): two zmm of 8 f64 per row.
///
/// # Safety
/// The CPU has AVX-512 F/BW/VL; lengths as [`pv_i8_avx512`].
#[allow(clippy::too_many_arguments)]
#[target_feature(enable = "avx512f,avx512bw,avx512vl")]
pub(super) unsafe fn pv_f32_avx512(
    p: &[f32],
    p_stride: usize,
    rows: usize,
    keys: usize,
    v: &[f32],
    v_stride: usize,
    n: usize,
    acc: &mut [f64; PV_TILE],
) {
    // SAFETY (every arm): same contract as this function, R == rows.
    unsafe { by_rows!(rows => pv_f32_512(p, p_stride, keys, v, v_stride, n, acc); 1 2 3 4) }
}

/// [`pv_f32_avx512`] for `R` rows.
///
/// # Safety
/// As [`pv_f32_avx512`] with `rows == R`.
#[allow(clippy::too_many_arguments)]
#[target_feature(enable = "avx512f,avx512bw,avx512vl")]
#[inline]
unsafe fn pv_f32_512<const R: usize>(
    p: &[f32],
    p_stride: usize,
    keys: usize,
    v: &[f32],
    v_stride: usize,
    n: usize,
    acc: &mut [f64; PV_TILE],
) {
    let (pp, vp, ap) = (p.as_ptr(), v.as_ptr(), acc.as_mut_ptr());
    let mask = ((1u32 << n) - 1) as u16;
    let mut t = [[_mm512_setzero_pd(); 2]; R];
    for (r, tr) in t.iter_mut().enumerate() {
        for (h, th) in tr.iter_mut().enumerate() {
            // SAFETY: r < 4, h < 2: inside the tile.
            *th = unsafe { _mm512_loadu_pd(ap.add(r * NR + h * 8)) };
        }
    }
    for j in 0..keys {
        // SAFETY: the mask reads elements `j * v_stride + c`, c < n: inside v.
        let x = unsafe { _mm512_maskz_loadu_ps(mask, vp.add(j * v_stride)) };
        let lo = _mm512_cvtps_pd(_mm512_castps512_ps256(x));
        let hi = _mm512_cvtps_pd(_mm256_castpd_ps(_mm512_extractf64x4_pd::<1>(
            _mm512_castps_pd(x),
        )));
        for (r, tr) in t.iter_mut().enumerate() {
            // SAFETY: r < rows, j < keys: inside row r of p.
            let pb = _mm512_set1_pd(unsafe { *pp.add(r * p_stride + j) } as f64);
            tr[0] = _mm512_add_pd(tr[0], _mm512_mul_pd(pb, lo));
            tr[1] = _mm512_add_pd(tr[1], _mm512_mul_pd(pb, hi));
        }
    }
    for (r, tr) in t.iter().enumerate() {
        for (h, th) in tr.iter().enumerate() {
            // SAFETY: r < 4, h < 2: inside the tile.
            unsafe { _mm512_storeu_pd(ap.add(r * NR + h * 8), *th) };
        }
    }
}

/// int8 P.V on ymm (see `isa::pv_i8`): four ymm of 4 i64 per row, blocks
/// of up to 2 rows.
///
/// # Safety
/// The CPU has AVX2; lengths as [`pv_i8_avx512`].
#[allow(clippy::too_many_arguments)]
#[target_feature(enable = "avx2")]
pub(super) unsafe fn pv_i8_avx2(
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
    let mut r0 = 0;
    while r0 < rows {
        let b = (rows - r0).min(2);
        // SAFETY (every arm): rows r0 .. r0 + R <= rows, lengths as this
        // function's contract.
        unsafe { by_rows!(b => pv_i8_256(e, e_stride, r0, keys, v, v_stride, n, zv, acc); 1 2) }
        r0 += b;
    }
}

/// Rows `r0 .. r0 + R` of [`pv_i8_avx2`].
///
/// # Safety
/// As [`pv_i8_avx2`] with `r0 + R <= rows`.
#[allow(clippy::too_many_arguments)]
#[target_feature(enable = "avx2")]
#[inline]
unsafe fn pv_i8_256<const R: usize>(
    e: &[i32],
    e_stride: usize,
    r0: usize,
    keys: usize,
    v: &[i8],
    v_stride: usize,
    n: usize,
    zv: i32,
    acc: &mut [i64; PV_TILE],
) {
    let ep = e.as_ptr();
    let z = _mm256_set1_epi64x(zv as i64);
    let mut t = [[_mm256_setzero_si256(); 4]; R];
    for j in 0..keys {
        // SAFETY: row j of v holds n <= 16 elements (the contract).
        let x = unsafe { v16_i8(v, j * v_stride, n) };
        let xs = [
            _mm256_sub_epi64(_mm256_cvtepi8_epi64(x), z),
            _mm256_sub_epi64(_mm256_cvtepi8_epi64(_mm_srli_si128::<4>(x)), z),
            _mm256_sub_epi64(_mm256_cvtepi8_epi64(_mm_srli_si128::<8>(x)), z),
            _mm256_sub_epi64(_mm256_cvtepi8_epi64(_mm_srli_si128::<12>(x)), z),
        ];
        for (r, tr) in t.iter_mut().enumerate() {
            // SAFETY: r0 + r < rows, j < keys: inside that row of e.
            let eb = _mm256_set1_epi64x(unsafe { *ep.add((r0 + r) * e_stride + j) } as i64);
            for (tq, xq) in tr.iter_mut().zip(&xs) {
                *tq = _mm256_add_epi64(*tq, _mm256_mul_epi32(eb, *xq));
            }
        }
    }
    let ap = acc.as_mut_ptr();
    for (r, tr) in t.iter().enumerate() {
        for (q, tq) in tr.iter().enumerate() {
            // SAFETY: r0 + r < 4, q < 4: inside the tile.
            unsafe {
                let p = ap.add((r0 + r) * NR + q * 4);
                let a = _mm256_loadu_si256(p.cast());
                _mm256_storeu_si256(p.cast(), _mm256_add_epi64(a, *tq));
            }
        }
    }
}

/// f32 P.V on ymm (see `isa::pv_f32`): four ymm of 4 f64 per row, blocks
/// of up to 2 rows.
///
/// # Safety
/// The CPU has AVX2; lengths as [`pv_i8_avx512`].
#[allow(clippy::too_many_arguments)]
#[target_feature(enable = "avx2")]
pub(super) unsafe fn pv_f32_avx2(
    p: &[f32],
    p_stride: usize,
    rows: usize,
    keys: usize,
    v: &[f32],
    v_stride: usize,
    n: usize,
    acc: &mut [f64; PV_TILE],
) {
    let mut r0 = 0;
    while r0 < rows {
        let b = (rows - r0).min(2);
        // SAFETY (every arm): rows r0 .. r0 + R <= rows, lengths as this
        // function's contract.
        unsafe { by_rows!(b => pv_f32_256(p, p_stride, r0, keys, v, v_stride, n, acc); 1 2) }
        r0 += b;
    }
}

/// The `_mm256_maskload_ps` mask of lanes `c < n` (`n` may exceed 8).
#[target_feature(enable = "avx2")]
#[inline]
fn lanes8(n: usize) -> __m256i {
    let n = n.min(8) as i32;
    _mm256_cmpgt_epi32(
        _mm256_set1_epi32(n),
        _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7),
    )
}

/// Rows `r0 .. r0 + R` of [`pv_f32_avx2`].
///
/// # Safety
/// As [`pv_f32_avx2`] with `r0 + R <= rows`.
#[allow(clippy::too_many_arguments)]
#[target_feature(enable = "avx2")]
#[inline]
unsafe fn pv_f32_256<const R: usize>(
    p: &[f32],
    p_stride: usize,
    r0: usize,
    keys: usize,
    v: &[f32],
    v_stride: usize,
    n: usize,
    acc: &mut [f64; PV_TILE],
) {
    let (pp, vp, ap) = (p.as_ptr(), v.as_ptr(), acc.as_mut_ptr());
    let (m0, m1) = (lanes8(n), lanes8(n.saturating_sub(8)));
    let mut t = [[_mm256_setzero_pd(); 4]; R];
    for (r, tr) in t.iter_mut().enumerate() {
        for (q, tq) in tr.iter_mut().enumerate() {
            // SAFETY: r0 + r < 4, q < 4: inside the tile.
            *tq = unsafe { _mm256_loadu_pd(ap.add((r0 + r) * NR + q * 4)) };
        }
    }
    for j in 0..keys {
        let row = vp.wrapping_add(j * v_stride);
        // SAFETY: the masks read elements `j * v_stride + c`, c < n: inside
        // v (masked-off lanes are not accessed).
        let (x0, x1) = unsafe {
            (
                _mm256_maskload_ps(row, m0),
                _mm256_maskload_ps(row.wrapping_add(8), m1),
            )
        };
        let xs = [
            _mm256_cvtps_pd(_mm256_castps256_ps128(x0)),
            _mm256_cvtps_pd(_mm256_extractf128_ps::<1>(x0)),
            _mm256_cvtps_pd(_mm256_castps256_ps128(x1)),
            _mm256_cvtps_pd(_mm256_extractf128_ps::<1>(x1)),
        ];
        for (r, tr) in t.iter_mut().enumerate() {
            // SAFETY: r0 + r < rows, j < keys: inside that row of p.
            let pb = _mm256_set1_pd(unsafe { *pp.add((r0 + r) * p_stride + j) } as f64);
            for (tq, xq) in tr.iter_mut().zip(&xs) {
                *tq = _mm256_add_pd(*tq, _mm256_mul_pd(pb, *xq));
            }
        }
    }
    for (r, tr) in t.iter().enumerate() {
        for (q, tq) in tr.iter().enumerate() {
            // SAFETY: r0 + r < 4, q < 4: inside the tile.
            unsafe { _mm256_storeu_pd(ap.add((r0 + r) * NR + q * 4), *tq) };
        }
    }
}

/// Channels per step of [`requant_clamp_i8_avx2`].
const RQ_STEP: usize = 16;

/// [`requant_clamp_i8_avx512`] on AVX2 (and AVX-VNNI), 16 channels per
/// step, the same results bit for bit; a tail of fewer than 16 channels
/// runs on zero-padded copies. AVX2 has neither `vpsraq` nor `vpmovsqb`:
/// see [`requant16_avx2`] for the exact replacements.
///
/// # Safety
/// The CPU has AVX2; none on the lengths: channels beyond `acc`, `rq` or
/// a non-empty `bias` leave `out` untouched.
#[target_feature(enable = "avx2")]
pub(super) unsafe fn requant_clamp_i8_avx2(
    acc: &[i32],
    bias: &[i32],
    rq: &[Requant],
    zp: i32,
    min: i8,
    max: i8,
    out: &mut [i8],
) {
    let n = out.len();
    let (Some(acc), Some(rq)) = (acc.get(..n), rq.get(..n)) else {
        return;
    };
    let bias = match bias.get(..n) {
        _ if bias.is_empty() => None,
        Some(b) => Some(b),
        None => return,
    };
    let zpv = _mm256_set1_epi64x(i64::from(zp));
    let (vmin, vmax) = (_mm_set1_epi8(min), _mm_set1_epi8(max));
    let full = n - n % RQ_STEP;
    let mut j = 0;
    while j < full {
        // SAFETY: channels j .. j + 16 <= n of acc, rq and bias (sliced
        // to n above).
        let q = unsafe {
            requant16_avx2(
                acc.as_ptr().add(j),
                bias.map(|b| b.as_ptr().add(j)),
                rq.as_ptr().add(j),
                zpv,
            )
        };
        let q = _mm_min_epi8(_mm_max_epi8(q, vmin), vmax);
        // SAFETY: bytes j .. j + 16 <= n of out.
        unsafe { _mm_storeu_si128(out.as_mut_ptr().add(j).cast(), q) };
        j += RQ_STEP;
    }
    if full < n {
        // The tail on zero-padded copies (the padding lanes are discarded).
        let (mut a, mut b, mut r) = ([0i32; RQ_STEP], [0i32; RQ_STEP], [Requant::ZERO; RQ_STEP]);
        for (d, s) in a.iter_mut().zip(&acc[full..]) {
            *d = *s;
        }
        for (d, s) in r.iter_mut().zip(&rq[full..]) {
            *d = *s;
        }
        if let Some(bias) = bias {
            for (d, s) in b.iter_mut().zip(&bias[full..]) {
                *d = *s;
            }
        }
        let mut o = [0i8; RQ_STEP];
        // SAFETY: 16 elements of each local array.
        unsafe {
            let q = requant16_avx2(a.as_ptr(), Some(b.as_ptr()), r.as_ptr(), zpv);
            let q = _mm_min_epi8(_mm_max_epi8(q, vmin), vmax);
            _mm_storeu_si128(o.as_mut_ptr().cast(), q);
        }
        for (d, s) in out[full..].iter_mut().zip(&o) {
            *d = *s;
        }
    }
}

/// 16 channels of [`requant_clamp_i8_avx2`] before the clamp, one i64
/// lane per channel (4 channels per ymm). Why each step is the scalar's
/// integer math (`Requant::apply`, `requantize_i8`):
/// - `acc +sat bias` in i32: the wrapping sum `s` overflowed iff `acc`
///   and `bias` share a sign that `s` lacks (`!(a ^ b) & (a ^ s)` < 0),
///   and then `i32::saturating_add` gives `i32::MAX` for `a >= 0`,
///   `i32::MIN` for `a < 0`, i.e. `(a >> 31) ^ i32::MAX`.
/// - `vpmuldq` multiplies the signed low halves of each i64 lane, `a`
///   (sign-extended) by `M` (the low half of the `Requant` pair): the
///   exact `a * M`, `|a * M| <= 2^62`.
/// - `n = 31 - clamp(shift, -31, 30)` in [1, 62] (the shift is the high
///   half of the pair; the subtraction is done per i32, then shifted down),
///   the scalar's `(31 - shift).clamp(1, 62)`.
/// - the arithmetic shift `v >> n` of `v = a * M + 2^(n-1)` (`-2^62 < v <=
///   2^62 + 2^61`) without `vpsraq`: `u = v + 2^63` (setting bit 63 of the
///   rounding constant, which is below bit 62, then a wrapping add) is in
///   `(2^62, 2^64)`, so as unsigned it is `v + 2^63` exactly; `vpsrlvq`
///   gives `floor(u / 2^n) = floor(v / 2^n) + 2^(63-n)` (`2^n` divides
///   `2^63`), and subtracting `2^63 >> n` leaves `floor(v / 2^n)`, the
///   scalar's `(prod + (1 << (n - 1))) >> n`.
/// - `+ zp` in i64 is exact (`|x| <= 2^61`, `|zp| <= 128`).
/// - saturation to i32 by `vpcmpgtq` + blend, then `packssdw` (i32 ->
///   i16) and `packsswb` (i16 -> i8), each saturating: nested clamps, so
///   one clamp to [-128, 127], `sat_i8(x + zp)`, which equals the scalar's
///   `sat_i8(sat_i32(x) +sat zp)` for `|zp| <= 128` (see
///   `isa::requant_clamp_i8`).
///
/// # Safety
/// AVX2; `acc`, `rq` and `bias` (when given) point to 16 readable
/// elements.
#[target_feature(enable = "avx2")]
#[inline]
unsafe fn requant16_avx2(
    acc: *const i32,
    bias: Option<*const i32>,
    rq: *const Requant,
    zp: __m256i,
) -> __m128i {
    let one = _mm256_set1_epi64x(1);
    let sign = _mm256_set1_epi64x(i64::MIN);
    let (lo, hi) = (
        _mm256_set1_epi64x(i32::MIN as i64),
        _mm256_set1_epi64x(i32::MAX as i64),
    );
    let mut q = [_mm_setzero_si128(); 4];
    for (g, qg) in q.iter_mut().enumerate() {
        // SAFETY: 4 i32 at 4g + 4 <= 16 (the contract).
        let mut a = unsafe { _mm_loadu_si128(acc.add(4 * g).cast()) };
        if let Some(b) = bias {
            // SAFETY: as above.
            let b = unsafe { _mm_loadu_si128(b.add(4 * g).cast()) };
            let s = _mm_add_epi32(a, b);
            let ovf = _mm_srai_epi32(
                _mm_andnot_si128(_mm_xor_si128(a, b), _mm_xor_si128(a, s)),
                31,
            );
            let sat = _mm_xor_si128(_mm_srai_epi32(a, 31), _mm_set1_epi32(i32::MAX));
            a = _mm_blendv_epi8(s, sat, ovf);
        }
        let a = _mm256_cvtepi32_epi64(a);
        // SAFETY: Requant is repr(C) (multiplier, shift): 4 of them are
        // 32 bytes at 4g + 4 <= 16, one (M, shift) pair per i64 lane.
        let p = unsafe { _mm256_loadu_si256(rq.add(4 * g).cast()) };
        let s = _mm256_min_epi32(
            _mm256_max_epi32(p, _mm256_set1_epi32(-31)),
            _mm256_set1_epi32(30),
        );
        let nsh = _mm256_srli_epi64(_mm256_sub_epi32(_mm256_set1_epi32(31), s), 32);
        let prod = _mm256_mul_epi32(a, p);
        let round = _mm256_sllv_epi64(one, _mm256_sub_epi64(nsh, one));
        let u = _mm256_add_epi64(prod, _mm256_or_si256(round, sign));
        let x = _mm256_sub_epi64(_mm256_srlv_epi64(u, nsh), _mm256_srlv_epi64(sign, nsh));
        let x = _mm256_add_epi64(x, zp);
        let x = _mm256_blendv_epi8(x, hi, _mm256_cmpgt_epi64(x, hi));
        let x = _mm256_blendv_epi8(x, lo, _mm256_cmpgt_epi64(lo, x));
        // The low i32 of each lane (the value, now in i32 range) to the
        // low 128 bits.
        let x = _mm256_permutevar8x32_epi32(x, _mm256_setr_epi32(0, 2, 4, 6, 1, 3, 5, 7));
        *qg = _mm256_castsi256_si128(x);
    }
    _mm_packs_epi16(_mm_packs_epi32(q[0], q[1]), _mm_packs_epi32(q[2], q[3]))
}
