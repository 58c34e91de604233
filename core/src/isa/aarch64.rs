//! aarch64 micro-kernels: plain NEON (int8 and f32) and the dot-product
//! extension (`sdot`, int8), on the packed panels of `isa/mod.rs`.
//!
//! Every kernel keeps the scalar oracle's results exactly: the int8 ones
//! accumulate in wrapping i32 with no saturating instruction; the f32 one
//! does a separate `fmul` then `fadd` per `c`, in ascending `c`, one output
//! channel per lane (never `fmla`, which rounds once).
//!
//! Rows are taken in blocks (const `R`) so each weight load is shared by
//! several rows while every accumulator stays in a register (32 q-registers:
//! int8 NEON 2 rows x 8, `sdot` 4 rows x 4, f32 4 rows x 4).

use core::arch::aarch64::{
    float32x4_t, float64x2_t, int32x4_t, int64x2_t, int8x16_t, vaddq_f32, vaddq_f64, vaddq_s32,
    vcvt_f64_f32, vcvt_high_f64_f32, vdupq_n_f32, vdupq_n_f64, vdupq_n_s32, vdupq_n_s64,
    vget_low_f32, vget_low_s16, vget_low_s32, vget_low_s8, vld1q_f32, vld1q_f64, vld1q_s32,
    vld1q_s64, vld1q_s8, vmlal_high_s32, vmlal_s32, vmovl_high_s16, vmovl_high_s8, vmovl_s16,
    vmovl_s8, vmovq_n_s32, vmull_high_s8, vmull_s8, vmulq_f32, vmulq_f64, vpadalq_s16, vpaddq_s32,
    vreinterpretq_s8_s32, vst1q_f32, vst1q_f64, vst1q_s32, vst1q_s64, vsubq_s32,
};

use super::PV_TILE;
use core::arch::asm;

/// Output channels per panel.
const NR: usize = 16;
/// Most rows per call.
const MR_MAX: usize = 8;

/// Whether the slices hold what the contract promises (`m <= 8`, rows in
/// range, `data_len` >= the panel's length). Rows may overlap (`x_stride
/// < k`: conv2d's pixels along a row share inputs); the kernels only read
/// `x`. The caller checks this already; the kernels check again so that no
/// pointer below can leave its slice, and do nothing when it fails.
fn shapes_ok(
    x_len: usize,
    x_stride: usize,
    m: usize,
    k: usize,
    data_len: usize,
    panel_len: Option<usize>,
) -> bool {
    let rows_ok = match m.checked_sub(1) {
        None => true,
        Some(last) => last
            .checked_mul(x_stride)
            .and_then(|o| o.checked_add(k))
            .is_some_and(|end| end <= x_len),
    };
    m <= MR_MAX && rows_ok && panel_len.is_some_and(|p| data_len >= p)
}

/// Bytes of an i8 panel of depth `k`: `round_up(k, 4) * 16`.
fn i8_panel_len(k: usize) -> Option<usize> {
    k.div_ceil(4).checked_mul(64)
}

/// Runs the rows `0 .. m` in blocks of the listed sizes, largest first
/// (e.g. 7 = 4 + 2 + 1), calling the block function with `R` and the first
/// row `r`. The caller's `// SAFETY:` covers the call: shapes checked,
/// features present, and the loop guarantees `r + R <= m`.
macro_rules! row_blocks {
    ($m:expr, $r:ident, [$($n:literal),+], |R| $f:ident::<R> $args:tt) => {{
        let mut $r = 0;
        $(
            while $m - $r >= $n {
                // SAFETY: as the caller states; `r + R <= m` here.
                unsafe { $f::<$n> $args };
                $r += $n;
            }
        )+
    }};
}

/// The 4 bytes `x[off .. off + 4]` as one little-endian i32, every lane of a
/// q-register (4 copies of `x[c .. c + 4]`).
///
/// # Safety
/// `off + 4 <= x.len()`.
#[inline(always)]
unsafe fn x4_dup(x: &[i8], off: usize) -> int8x16_t {
    // SAFETY: `off + 4 <= x.len()` (caller); `[i8; 4]` has alignment 1.
    let b = unsafe { x.as_ptr().add(off).cast::<[i8; 4]>().read() };
    // SAFETY: NEON is baseline on every aarch64 target.
    unsafe { vreinterpretq_s8_s32(vdupq_n_s32(i32::from_le_bytes(b.map(|v| v as u8)))) }
}

/// The last `k % 4` bytes of a row (at `x[off ..]`), zero-padded to 4 and
/// broadcast: a copy, so nothing past the row's end is read.
#[inline(always)]
fn x_tail_dup(x: &[i8], off: usize, len: usize) -> int8x16_t {
    let mut b = [0u8; 4];
    for (d, s) in b.iter_mut().zip(x.iter().skip(off).take(len)) {
        *d = *s as u8;
    }
    // SAFETY: NEON is baseline on every aarch64 target.
    unsafe { vreinterpretq_s8_s32(vdupq_n_s32(i32::from_le_bytes(b))) }
}

/// The 4 q-registers of panel group `g` (channels `4q .. 4q + 4`, 4 k each).
///
/// # Safety
/// `(g + 1) * 64 <= data.len()`.
#[inline(always)]
unsafe fn panel_group(data: &[i8], g: usize) -> [int8x16_t; 4] {
    let p = data.as_ptr();
    // SAFETY: bytes `g * 64 .. g * 64 + 64` are inside `data` (caller).
    unsafe {
        [
            vld1q_s8(p.add(g * 64)),
            vld1q_s8(p.add(g * 64 + 16)),
            vld1q_s8(p.add(g * 64 + 32)),
            vld1q_s8(p.add(g * 64 + 48)),
        ]
    }
}

/// Adds the 4 i32 lanes `s` to `acc[o .. o + 4]` (wrapping).
///
/// # Safety
/// `o + 4 <= 128`.
#[inline(always)]
unsafe fn add_i32x4(acc: &mut [i32; 128], o: usize, s: int32x4_t) {
    let p = acc.as_mut_ptr();
    // SAFETY: `o + 4 <= 128` (caller); NEON is baseline on aarch64.
    unsafe { vst1q_s32(p.add(o), vaddq_s32(vld1q_s32(p.add(o)), s)) }
}

/// One panel group of plain NEON for one row: `smull` of i8 pairs into i16
/// (exact, |product| <= 16384), then `sadalp` adds pairs of them into i32
/// lanes (exact, no saturation). Lane pair `(2j', 2j'+1)` of `a[2q + h]`
/// holds channel `4q + 2h + j'`.
#[inline(always)]
fn group_neon(a: &mut [int32x4_t; 8], w: &[int8x16_t; 4], xd: int8x16_t) {
    // SAFETY: NEON is baseline on every aarch64 target.
    unsafe {
        let xl = vget_low_s8(xd);
        for (q, wq) in w.iter().enumerate() {
            a[2 * q] = vpadalq_s16(a[2 * q], vmull_s8(vget_low_s8(*wq), xl));
            a[2 * q + 1] = vpadalq_s16(a[2 * q + 1], vmull_high_s8(*wq, xd));
        }
    }
}

/// `R` rows from row `r0`, plain NEON.
///
/// # Safety
/// Shapes checked by [`shapes_ok`] and `r0 + R <= m`.
#[target_feature(enable = "neon")]
#[inline]
unsafe fn rows_i8_neon<const R: usize>(
    x: &[i8],
    x_stride: usize,
    r0: usize,
    k: usize,
    data: &[i8],
    acc: &mut [i32; 128],
) {
    let mut a = [[vmovq_n_s32(0); 8]; R];
    let full = k / 4;
    for g in 0..full {
        // SAFETY: `g < k4 / 4`, so the group is inside `data` (checked).
        let w = unsafe { panel_group(data, g) };
        for (i, ai) in a.iter_mut().enumerate() {
            // SAFETY: `4g + 4 <= k` and row `r0 + i < m` lies in `x`.
            let xd = unsafe { x4_dup(x, (r0 + i) * x_stride + g * 4) };
            group_neon(ai, &w, xd);
        }
    }
    if k % 4 != 0 {
        // SAFETY: the padded last group is inside `data` (checked).
        let w = unsafe { panel_group(data, full) };
        for (i, ai) in a.iter_mut().enumerate() {
            let xd = x_tail_dup(x, (r0 + i) * x_stride + full * 4, k % 4);
            group_neon(ai, &w, xd);
        }
    }
    for (i, ai) in a.iter().enumerate() {
        for q in 0..4 {
            // `addp` of the two halves gives channels 4q .. 4q + 4 in order.
            let s = vpaddq_s32(ai[2 * q], ai[2 * q + 1]);
            // SAFETY: `(r0 + i) * 16 + 4q + 4 <= 8 * 16`.
            unsafe { add_i32x4(acc, (r0 + i) * NR + 4 * q, s) };
        }
    }
}

/// int8 panel GEMM, plain NEON (`smull` + `sadalp`). `colsum` is unused
/// (signed x signed).
///
/// # Safety
/// NEON is present (every aarch64 target has it); the caller checked the
/// lengths of the contract (`m <= 8`, the `m` rows of `k` at `x_stride` inside
/// `x`, `data.len() == round_up(k, 4) * 16`). The kernel re-checks them and
/// leaves `acc` untouched if they fail.
#[target_feature(enable = "neon")]
pub(super) unsafe fn gemm_i8_neon(
    x: &[i8],
    x_stride: usize,
    m: usize,
    k: usize,
    data: &[i8],
    _colsum: &[i32; 16],
    acc: &mut [i32; 128],
) {
    if shapes_ok(x.len(), x_stride, m, k, data.len(), i8_panel_len(k)) {
        // SAFETY: shapes checked; NEON is baseline.
        row_blocks!(m, r, [2, 1], |R| rows_i8_neon::<R>(
            x, x_stride, r, k, data, acc
        ));
    }
}

/// `acc += sum_t w.b[4l + t] * x.b[4 * LANE + t]` per 32-bit lane `l`
/// (`sdot` by element, signed x signed, wrapping i32: exact).
macro_rules! sdot_lane {
    ($acc:expr, $w:expr, $x:expr, $lane:literal) => {
        // SAFETY: `sdot` only reads and writes the named registers; the
        // enclosing function enables `dotprod`.
        unsafe {
            asm!(
                concat!("sdot {a:v}.4s, {w:v}.16b, {x:v}.4b[", $lane, "]"),
                a = inout(vreg) $acc,
                w = in(vreg) $w,
                x = in(vreg) $x,
                options(pure, nomem, nostack, preserves_flags)
            )
        }
    };
}

/// One panel group for every row of the block: 4 `sdot`s per row, x taken
/// from 32-bit lane `$lane` of each row's register.
macro_rules! dot_group {
    ($a:expr, $w:expr, $xs:expr, $lane:literal) => {
        for (ai, xi) in $a.iter_mut().zip($xs.iter()) {
            for (aq, wq) in ai.iter_mut().zip($w.iter()) {
                sdot_lane!(*aq, *wq, *xi, $lane);
            }
        }
    };
}

/// `R` rows from row `r0`, `sdot`.
///
/// # Safety
/// `dotprod` present; shapes checked by [`shapes_ok`]; `r0 + R <= m`.
#[target_feature(enable = "dotprod")]
#[inline]
unsafe fn rows_i8_dot<const R: usize>(
    x: &[i8],
    x_stride: usize,
    r0: usize,
    k: usize,
    data: &[i8],
    acc: &mut [i32; 128],
) {
    let mut a = [[vmovq_n_s32(0); 4]; R];
    let xp = x.as_ptr();
    // 16 k (4 groups) per x load: one 16-byte load per row, lanes 0..4.
    let mut g = 0;
    while (g + 4) * 4 <= k {
        let mut xs = [vreinterpretq_s8_s32(vmovq_n_s32(0)); R];
        for (i, xi) in xs.iter_mut().enumerate() {
            // SAFETY: `4g + 16 <= k`, row `r0 + i < m` lies in `x`.
            *xi = unsafe { vld1q_s8(xp.add((r0 + i) * x_stride + g * 4)) };
        }
        // SAFETY: groups `g .. g + 4 <= k / 4` are inside `data` (checked).
        let w = unsafe { panel_group(data, g) };
        dot_group!(a, w, xs, "0");
        // SAFETY: as above.
        let w = unsafe { panel_group(data, g + 1) };
        dot_group!(a, w, xs, "1");
        // SAFETY: as above.
        let w = unsafe { panel_group(data, g + 2) };
        dot_group!(a, w, xs, "2");
        // SAFETY: as above.
        let w = unsafe { panel_group(data, g + 3) };
        dot_group!(a, w, xs, "3");
        g += 4;
    }
    // The remaining whole groups, then the zero-padded tail.
    while g < k.div_ceil(4) {
        let mut xs = [vreinterpretq_s8_s32(vmovq_n_s32(0)); R];
        for (i, xi) in xs.iter_mut().enumerate() {
            let off = (r0 + i) * x_stride + g * 4;
            *xi = if (g + 1) * 4 <= k {
                // SAFETY: `4g + 4 <= k`, row `r0 + i < m` lies in `x`.
                unsafe { x4_dup(x, off) }
            } else {
                x_tail_dup(x, off, k % 4)
            };
        }
        // SAFETY: `g < k4 / 4`, so the group is inside `data`.
        let w = unsafe { panel_group(data, g) };
        dot_group!(a, w, xs, "0");
        g += 1;
    }
    for (i, ai) in a.iter().enumerate() {
        for (q, aq) in ai.iter().enumerate() {
            // SAFETY: `(r0 + i) * 16 + 4q + 4 <= 8 * 16`.
            unsafe { add_i32x4(acc, (r0 + i) * NR + 4 * q, *aq) };
        }
    }
}

/// int8 panel GEMM with the dot-product extension (`sdot`, signed x signed:
/// `colsum` is unused).
///
/// # Safety
/// The CPU has `dotprod`; the caller checked the lengths of the contract
/// (see [`gemm_i8_neon`]). The kernel re-checks them and leaves `acc`
/// untouched if they fail.
#[target_feature(enable = "neon,dotprod")]
pub(super) unsafe fn gemm_i8_dot(
    x: &[i8],
    x_stride: usize,
    m: usize,
    k: usize,
    data: &[i8],
    _colsum: &[i32; 16],
    acc: &mut [i32; 128],
) {
    if shapes_ok(x.len(), x_stride, m, k, data.len(), i8_panel_len(k)) {
        // SAFETY: `dotprod` present (caller); shapes checked.
        row_blocks!(m, r, [4, 2, 1], |R| rows_i8_dot::<R>(
            x, x_stride, r, k, data, acc
        ));
    }
}

/// `R` f32 rows from row `r0`: per `c`, `acc + x * w` as `fmul` then
/// `fadd`, lanes = channels.
///
/// # Safety
/// Shapes checked by [`shapes_ok`]; `r0 + R <= m`.
#[target_feature(enable = "neon")]
#[inline]
unsafe fn rows_f32<const R: usize>(
    x: &[f32],
    x_stride: usize,
    r0: usize,
    k: usize,
    data: &[f32],
    acc: &mut [f32; 128],
) {
    let ap = acc.as_mut_ptr();
    let mut a: [[float32x4_t; 4]; R] = [[vdupq_n_f32(0.0); 4]; R];
    for (i, ai) in a.iter_mut().enumerate() {
        for (q, aq) in ai.iter_mut().enumerate() {
            // SAFETY: `(r0 + i) * 16 + 4q + 4 <= 8 * 16`.
            *aq = unsafe { vld1q_f32(ap.add((r0 + i) * NR + 4 * q)) };
        }
    }
    let dp = data.as_ptr();
    let xp = x.as_ptr();
    for c in 0..k {
        // SAFETY: `c * 16 + 16 <= k * 16 <= data.len()` (checked).
        let w = unsafe {
            [
                vld1q_f32(dp.add(c * NR)),
                vld1q_f32(dp.add(c * NR + 4)),
                vld1q_f32(dp.add(c * NR + 8)),
                vld1q_f32(dp.add(c * NR + 12)),
            ]
        };
        for (i, ai) in a.iter_mut().enumerate() {
            // SAFETY: `c < k`, row `r0 + i < m` lies in `x` (checked).
            let xv = vdupq_n_f32(unsafe { *xp.add((r0 + i) * x_stride + c) });
            for (aq, wq) in ai.iter_mut().zip(w.iter()) {
                // Separate multiply and add, as the scalar `acc + x * w`.
                *aq = vaddq_f32(*aq, vmulq_f32(xv, *wq));
            }
        }
    }
    for (i, ai) in a.iter().enumerate() {
        for (q, aq) in ai.iter().enumerate() {
            // SAFETY: `(r0 + i) * 16 + 4q + 4 <= 8 * 16`.
            unsafe { vst1q_f32(ap.add((r0 + i) * NR + 4 * q), *aq) };
        }
    }
}

/// f32 panel GEMM, NEON, bit-identical with the scalar oracle.
///
/// # Safety
/// NEON is present (every aarch64 target has it); the caller checked the
/// lengths of the contract (`m <= 8`, the `m` rows of `k` at `x_stride` inside
/// `x`, `data.len() == k * 16`). The kernel re-checks them and leaves `acc`
/// untouched if they fail.
#[target_feature(enable = "neon")]
pub(super) unsafe fn gemm_f32_neon(
    x: &[f32],
    x_stride: usize,
    m: usize,
    k: usize,
    data: &[f32],
    acc: &mut [f32; 128],
) {
    if shapes_ok(x.len(), x_stride, m, k, data.len(), k.checked_mul(NR)) {
        // SAFETY: shapes checked; NEON is baseline.
        row_blocks!(m, r, [4, 2, 1], |R| rows_f32::<R>(
            x, x_stride, r, k, data, acc
        ));
    }
}

// ---------------------------------------------------------------------------
// Attention P.V (lanes = value columns, i64 / f64 accumulators)
// ---------------------------------------------------------------------------
//
// Exactness: int8 `v - zv` in i32 lanes (|zv| <= 2^16) times the
// broadcast `e_j` with `smlal` (signed 32 x 32 -> 64 multiply-accumulate,
// wrapping, never the saturating `sqdmlal`): exact products, wrapping i64
// sums. f32: `v` widened to f64 (exact), `fmul` by the broadcast `p_j` in
// f64 (exact: 24 + 24 bits), then `fadd`, one addition per key in key
// order, as the scalar `acc + p * v`. Rows in blocks of 2 (16 + 4 or 16 + 8
// q-registers).

/// Whether a P.V call's slices hold what the contract promises (checked
/// again so no pointer below can leave its slice).
fn pv_shapes_ok(
    rows: usize,
    keys: usize,
    n: usize,
    (p_stride, p_len): (usize, usize),
    (v_stride, v_len): (usize, usize),
) -> bool {
    let fit = |cnt: usize, stride: usize, len: usize, total: usize| match cnt.checked_sub(1) {
        None => true,
        Some(last) => last
            .checked_mul(stride)
            .and_then(|o| o.checked_add(len))
            .is_some_and(|end| end <= total),
    };
    rows <= 4 && n <= NR && fit(rows, p_stride, keys, p_len) && fit(keys, v_stride, n, v_len)
}

/// Value row `v[at .. at + n]`, `n <= 16`, as 16 bytes (0 above `n`).
///
/// # Safety
/// `at + n <= v.len()`, `n <= 16`.
#[inline(always)]
unsafe fn v16_i8(v: &[i8], at: usize, n: usize) -> int8x16_t {
    if n == 16 {
        // SAFETY: 16 readable bytes at `at` (caller); NEON is baseline.
        return unsafe { vld1q_s8(v.as_ptr().add(at)) };
    }
    let mut b = [0i8; 16];
    // SAFETY: `at + n <= v.len()`, `n < 16`: both ranges in bounds.
    unsafe { core::ptr::copy_nonoverlapping(v.as_ptr().add(at), b.as_mut_ptr(), n) };
    // SAFETY: `b` is 16 bytes.
    unsafe { vld1q_s8(b.as_ptr()) }
}

/// Value row `v[at .. at + n]`, `n <= 16`, as 4 q-registers (0.0 above `n`).
///
/// # Safety
/// `at + n <= v.len()`, `n <= 16`.
#[inline(always)]
unsafe fn v16_f32(v: &[f32], at: usize, n: usize) -> [float32x4_t; 4] {
    let mut b = [0f32; 16];
    let src = if n == 16 {
        v.as_ptr().wrapping_add(at)
    } else {
        // SAFETY: `at + n <= v.len()`, `n < 16`: both ranges in bounds.
        unsafe { core::ptr::copy_nonoverlapping(v.as_ptr().add(at), b.as_mut_ptr(), n) };
        b.as_ptr()
    };
    // SAFETY: `src` has 16 readable f32 (the row when n == 16, else `b`).
    unsafe {
        [
            vld1q_f32(src),
            vld1q_f32(src.add(4)),
            vld1q_f32(src.add(8)),
            vld1q_f32(src.add(12)),
        ]
    }
}

/// Rows `r0 .. r0 + R` of [`pv_i8_neon`].
///
/// # Safety
/// Shapes checked by [`pv_shapes_ok`]; `r0 + R <= rows`, `|zv| <= 2^16`.
#[allow(clippy::too_many_arguments)]
#[target_feature(enable = "neon")]
#[inline]
unsafe fn pv_i8_rows<const R: usize>(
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
    let z = vdupq_n_s32(zv);
    let mut t: [[int64x2_t; 8]; R] = [[vdupq_n_s64(0); 8]; R];
    for j in 0..keys {
        // SAFETY: row j of v holds n <= 16 elements (checked).
        let x = unsafe { v16_i8(v, j * v_stride, n) };
        let (lo, hi) = (vmovl_s8(vget_low_s8(x)), vmovl_high_s8(x));
        let xs: [int32x4_t; 4] = [
            vsubq_s32(vmovl_s16(vget_low_s16(lo)), z),
            vsubq_s32(vmovl_high_s16(lo), z),
            vsubq_s32(vmovl_s16(vget_low_s16(hi)), z),
            vsubq_s32(vmovl_high_s16(hi), z),
        ];
        for (r, tr) in t.iter_mut().enumerate() {
            // SAFETY: r0 + r < rows, j < keys: inside that row of e.
            let ed = vdupq_n_s32(unsafe { *ep.add((r0 + r) * e_stride + j) });
            for (q, xq) in xs.iter().enumerate() {
                tr[2 * q] = vmlal_s32(tr[2 * q], vget_low_s32(*xq), vget_low_s32(ed));
                tr[2 * q + 1] = vmlal_high_s32(tr[2 * q + 1], *xq, ed);
            }
        }
    }
    let ap = acc.as_mut_ptr();
    for (r, tr) in t.iter().enumerate() {
        for (q, tq) in tr.iter().enumerate() {
            // SAFETY: (r0 + r) * 16 + 2q + 2 <= 64: inside the tile.
            unsafe {
                let p = ap.add((r0 + r) * NR + 2 * q);
                vst1q_s64(p, core::arch::aarch64::vaddq_s64(vld1q_s64(p), *tq));
            }
        }
    }
}

/// int8 P.V, NEON (see `isa::pv_i8`), bit-identical with the scalar oracle.
///
/// # Safety
/// NEON is present; the caller checked the lengths of `isa::pv_i8` and
/// `|zv| <= 2^16`. The kernel re-checks the lengths and leaves `acc`
/// untouched if they fail.
#[allow(clippy::too_many_arguments)]
#[target_feature(enable = "neon")]
pub(super) unsafe fn pv_i8_neon(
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
    if pv_shapes_ok(rows, keys, n, (e_stride, e.len()), (v_stride, v.len())) {
        // SAFETY: shapes checked; NEON is baseline; |zv| by the caller.
        row_blocks!(rows, r, [2, 1], |R| pv_i8_rows::<R>(
            e, e_stride, r, keys, v, v_stride, n, zv, acc
        ));
    }
}

/// Rows `r0 .. r0 + R` of [`pv_f32_neon`].
///
/// # Safety
/// Shapes checked by [`pv_shapes_ok`]; `r0 + R <= rows`.
#[allow(clippy::too_many_arguments)]
#[target_feature(enable = "neon")]
#[inline]
unsafe fn pv_f32_rows<const R: usize>(
    p: &[f32],
    p_stride: usize,
    r0: usize,
    keys: usize,
    v: &[f32],
    v_stride: usize,
    n: usize,
    acc: &mut [f64; PV_TILE],
) {
    let (pp, ap) = (p.as_ptr(), acc.as_mut_ptr());
    let mut t: [[float64x2_t; 8]; R] = [[vdupq_n_f64(0.0); 8]; R];
    for (r, tr) in t.iter_mut().enumerate() {
        for (q, tq) in tr.iter_mut().enumerate() {
            // SAFETY: (r0 + r) * 16 + 2q + 2 <= 64: inside the tile.
            *tq = unsafe { vld1q_f64(ap.add((r0 + r) * NR + 2 * q)) };
        }
    }
    for j in 0..keys {
        // SAFETY: row j of v holds n <= 16 elements (checked).
        let x = unsafe { v16_f32(v, j * v_stride, n) };
        let xs: [float64x2_t; 8] = core::array::from_fn(|i| {
            let q = x[i / 2];
            if i % 2 == 0 {
                vcvt_f64_f32(vget_low_f32(q))
            } else {
                vcvt_high_f64_f32(q)
            }
        });
        for (r, tr) in t.iter_mut().enumerate() {
            // SAFETY: r0 + r < rows, j < keys: inside that row of p.
            let pd = vdupq_n_f64(unsafe { *pp.add((r0 + r) * p_stride + j) } as f64);
            for (tq, xq) in tr.iter_mut().zip(&xs) {
                // Separate multiply and add, as the scalar `acc + p * v`.
                *tq = vaddq_f64(*tq, vmulq_f64(pd, *xq));
            }
        }
    }
    for (r, tr) in t.iter().enumerate() {
        for (q, tq) in tr.iter().enumerate() {
            // SAFETY: (r0 + r) * 16 + 2q + 2 <= 64: inside the tile.
            unsafe { vst1q_f64(ap.add((r0 + r) * NR + 2 * q), *tq) };
        }
    }
}

/// f32 P.V, NEON (see `isa::pv_f32`), bit-identical with the scalar oracle.
///
/// # Safety
/// NEON is present; the caller checked the lengths of `isa::pv_f32`. The
/// kernel re-checks them and leaves `acc` untouched if they fail.
#[allow(clippy::too_many_arguments)]
#[target_feature(enable = "neon")]
pub(super) unsafe fn pv_f32_neon(
    p: &[f32],
    p_stride: usize,
    rows: usize,
    keys: usize,
    v: &[f32],
    v_stride: usize,
    n: usize,
    acc: &mut [f64; PV_TILE],
) {
    if pv_shapes_ok(rows, keys, n, (p_stride, p.len()), (v_stride, v.len())) {
        // SAFETY: shapes checked; NEON is baseline.
        row_blocks!(rows, r, [2, 1], |R| pv_f32_rows::<R>(
            p, p_stride, r, keys, v, v_stride, n, acc
        ));
    }
}

/// Channels per step of [`requant_clamp_i8_neon`].
const RQ_STEP: usize = 16;

/// The int8 output stage without residual, clamp activation, 16 channels
/// per step: `out[j] = clamp(sat_i8(x + zp), min, max)`, `x = (a * M +
/// 2^(n-1)) >> n`, `a = acc[j] +sat bias[j]` (an empty `bias` is none),
/// bit-exact with the scalar `requantize_i8` then `.max(min).min(max)`.
/// A tail of fewer than 16 channels runs on zero-padded copies. Each step
/// equals the scalar integer math (see [`requant16_neon`]).
///
/// # Safety
/// NEON (every aarch64 target); none on the lengths: channels beyond
/// `acc`, `rq` or a non-empty `bias` leave `out` untouched.
#[target_feature(enable = "neon")]
pub(super) unsafe fn requant_clamp_i8_neon(
    acc: &[i32],
    bias: &[i32],
    rq: &[crate::fixedpoint::Requant],
    zp: i32,
    min: i8,
    max: i8,
    out: &mut [i8],
) {
    use crate::fixedpoint::Requant;
    use core::arch::aarch64::{vdupq_n_s64, vdupq_n_s8, vmaxq_s8, vminq_s8, vst1q_s8};
    let n = out.len();
    let (Some(acc), Some(rq)) = (acc.get(..n), rq.get(..n)) else {
        return;
    };
    let bias = match bias.get(..n) {
        _ if bias.is_empty() => None,
        Some(b) => Some(b),
        None => return,
    };
    let zpv = vdupq_n_s64(i64::from(zp));
    let (vmin, vmax) = (vdupq_n_s8(min), vdupq_n_s8(max));
    let full = n - n % RQ_STEP;
    let mut j = 0;
    while j < full {
        // SAFETY: channels j .. j + 16 <= n of acc, rq and bias (sliced
        // to n above).
        let q = unsafe {
            requant16_neon(
                acc.as_ptr().add(j),
                bias.map(|b| b.as_ptr().add(j)),
                rq.as_ptr().add(j),
                zpv,
            )
        };
        // SAFETY: bytes j .. j + 16 <= n of out.
        unsafe { vst1q_s8(out.as_mut_ptr().add(j), vminq_s8(vmaxq_s8(q, vmin), vmax)) };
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
            let q = requant16_neon(a.as_ptr(), Some(b.as_ptr()), r.as_ptr(), zpv);
            vst1q_s8(o.as_mut_ptr(), vminq_s8(vmaxq_s8(q, vmin), vmax));
        }
        for (d, s) in out[full..].iter_mut().zip(&o) {
            *d = *s;
        }
    }
}

/// 16 channels of [`requant_clamp_i8_neon`] before the clamp. Why each
/// step is the scalar's integer math (`Requant::apply`, `requantize_i8`):
/// - `vqaddq_s32` (SQADD) adds with signed saturation to i32: exactly
///   `i32::saturating_add`.
/// - `vmull_s32` / `vmull_high_s32` (SMULL): the full i64 product `a * M`
///   (`|a * M| <= 2^62`), as the scalar `acc as i64 * M as i64`.
/// - `n = 31 - clamp(shift, -31, 30)`, in [1, 62]: the scalar's
///   `(31 - shift).clamp(1, 62)` (for every shift where `31 - shift`
///   does not overflow i32).
/// - `vrshlq_s64(p, -n)` (SRSHL, a negative count shifts right with
///   rounding): the Arm ARM defines it as `(p + 2^(n-1)) >> n` computed on
///   unbounded integers, then truncated to 64 bits; the result (`|.| <=
///   2^61`) fits, so it is the scalar's `(prod + (1 << (n - 1))) >> n`
///   (arithmetic: floor, half towards +infinity), which does not overflow
///   either. The count is the low signed byte of each i64 lane: -62..=-1
///   fits. (Not `vqrdmulh`, which doubles and rounds the high half, nor
///   `vrshr` by an immediate.)
/// - `+ zp` in i64 is exact (`|x| <= 2^61`, `|zp| <= 128`).
/// - `vqmovn` i64 -> i32 -> i16 -> i8 (SQXTN): each step clamps to a
///   narrower interval nested in the previous one, so the chain is one
///   clamp to [-128, 127]: `sat_i8(x + zp)`, which equals the scalar's
///   `sat_i8(sat_i32(x) +sat zp)` for `|zp| <= 128` (see
///   `isa::requant_clamp_i8`).
///
/// # Safety
/// NEON; `acc`, `rq` and `bias` (when given) point to 16 readable
/// elements.
#[target_feature(enable = "neon")]
#[inline]
unsafe fn requant16_neon(
    acc: *const i32,
    bias: Option<*const i32>,
    rq: *const crate::fixedpoint::Requant,
    zp: core::arch::aarch64::int64x2_t,
) -> int8x16_t {
    use core::arch::aarch64::{
        vaddq_s64, vget_low_s32, vld2q_s32, vmaxq_s32, vminq_s32, vmovl_high_s32, vmovl_s32,
        vmull_high_s32, vmull_s32, vqaddq_s32, vqmovn_high_s16, vqmovn_high_s32, vqmovn_high_s64,
        vqmovn_s16, vqmovn_s32, vqmovn_s64, vrshlq_s64, vsubq_s32,
    };
    let mut q32 = [vdupq_n_s32(0); 4];
    for (g, q) in q32.iter_mut().enumerate() {
        // SAFETY: 4 i32 at 4g + 4 <= 16 (the contract).
        let mut a = unsafe { vld1q_s32(acc.add(4 * g)) };
        if let Some(b) = bias {
            // SAFETY: as above.
            a = vqaddq_s32(a, unsafe { vld1q_s32(b.add(4 * g)) });
        }
        // SAFETY: Requant is repr(C) (multiplier, shift), two i32: 4 of
        // them are 8 i32 at 4g + 4 <= 16; LD2 splits them into the 4
        // multipliers (.0) and the 4 shifts (.1).
        let p = unsafe { vld2q_s32(rq.add(4 * g).cast::<i32>()) };
        let s = vminq_s32(vmaxq_s32(p.1, vdupq_n_s32(-31)), vdupq_n_s32(30));
        let neg_n = vsubq_s32(s, vdupq_n_s32(31));
        let lo = vmull_s32(vget_low_s32(a), vget_low_s32(p.0));
        let hi = vmull_high_s32(a, p.0);
        let lo = vrshlq_s64(lo, vmovl_s32(vget_low_s32(neg_n)));
        let hi = vrshlq_s64(hi, vmovl_high_s32(neg_n));
        *q = vqmovn_high_s64(vqmovn_s64(vaddq_s64(lo, zp)), vaddq_s64(hi, zp));
    }
    let h0 = vqmovn_high_s32(vqmovn_s32(q32[0]), q32[1]);
    let h1 = vqmovn_high_s32(vqmovn_s32(q32[2]), q32[3]);
    vqmovn_high_s16(vqmovn_s16(h0), h1)
}

#[cfg(test)]
mod tests {
    //! Bit-exact checks of the three kernels against a local scalar oracle
    //! and the ISA_SPEC packing (the shared oracle lives in `isa/mod.rs`).
    extern crate std;
    use super::*;
    use std::vec;
    use std::vec::Vec;

    const KS: [usize; 16] = [
        0, 1, 3, 4, 5, 15, 16, 17, 63, 64, 65, 255, 256, 257, 1024, 1025,
    ];

    /// xorshift64*: deterministic test data without dependencies.
    struct Rng(u64);
    impl Rng {
        fn next(&mut self) -> u64 {
            self.0 ^= self.0 >> 12;
            self.0 ^= self.0 << 25;
            self.0 ^= self.0 >> 27;
            self.0.wrapping_mul(0x2545_f491_4f6c_dd1d)
        }
        fn below(&mut self, n: usize) -> usize {
            (self.next() >> 33) as usize % n
        }
    }

    /// i8 values: 0 uniform, 1 the edges, 2 all -128, 3 +-127 / -128 mixed.
    fn gen_i8(rng: &mut Rng, mode: usize) -> i8 {
        const EDGE: [i8; 6] = [-128, -127, 127, -1, 0, 1];
        match mode {
            0 => rng.next() as i8,
            1 => EDGE[rng.below(EDGE.len())],
            2 => -128,
            _ => [-128, 127, -127][rng.below(3)],
        }
    }

    /// f32 values: 0 finite with varied exponents, 1 with NaN / inf / -0.0 /
    /// subnormals / MAX sprinkled in, 2 only +-0.0.
    fn gen_f32(rng: &mut Rng, mode: usize) -> f32 {
        const SPECIAL: [f32; 9] = [
            f32::NAN,
            f32::INFINITY,
            f32::NEG_INFINITY,
            -0.0,
            0.0,
            1.0e-40,
            -1.0e-45,
            f32::MAX,
            f32::MIN,
        ];
        let finite = |rng: &mut Rng| {
            let mant = (rng.next() >> 40) as u32 & 0x7f_ffff;
            let exp = 112 + rng.below(32) as u32; // about 2^-15 .. 2^16
            let sign = (rng.next() >> 63) as u32;
            f32::from_bits(sign << 31 | exp << 23 | mant)
        };
        match mode {
            0 => finite(rng),
            1 if rng.below(6) == 0 => SPECIAL[rng.below(SPECIAL.len())],
            1 => finite(rng),
            _ => [0.0, -0.0][rng.below(2)],
        }
    }

    /// ISA_SPEC i8 panel: `data[(c / 4) * 64 + j * 4 + c % 4] = w_j[c]`.
    fn pack_i8(w: &[i8], n: usize, k: usize) -> (Vec<i8>, [i32; 16]) {
        let mut data = vec![0i8; k.div_ceil(4) * 4 * 16];
        let mut colsum = [0i32; 16];
        for j in 0..n {
            for c in 0..k {
                let v = w[j * k + c];
                data[(c / 4) * 64 + j * 4 + c % 4] = v;
                colsum[j] += i32::from(v);
            }
        }
        (data, colsum)
    }

    /// ISA_SPEC f32 panel: `data[c * 16 + j] = w_j[c]`.
    fn pack_f32(w: &[f32], n: usize, k: usize) -> Vec<f32> {
        let mut data = vec![0.0f32; k * 16];
        for j in 0..n {
            for c in 0..k {
                data[c * 16 + j] = w[j * k + c];
            }
        }
        data
    }

    fn oracle_i8(x: &[i8], s: usize, m: usize, k: usize, w: &[i8], n: usize, acc: &mut [i32; 128]) {
        for r in 0..m {
            for j in 0..n {
                let mut sum = 0i32;
                for c in 0..k {
                    sum = sum.wrapping_add(i32::from(x[r * s + c]) * i32::from(w[j * k + c]));
                }
                acc[r * 16 + j] = acc[r * 16 + j].wrapping_add(sum);
            }
        }
    }

    fn oracle_f32(
        x: &[f32],
        s: usize,
        m: usize,
        k: usize,
        w: &[f32],
        n: usize,
        acc: &mut [f32; 128],
    ) {
        for r in 0..m {
            for j in 0..n {
                let mut a = acc[r * 16 + j];
                for c in 0..k {
                    a += x[r * s + c] * w[j * k + c];
                }
                acc[r * 16 + j] = a;
            }
        }
    }

    /// One case's input rows: `m` rows of `k` at stride `s`, starting at an
    /// odd offset `off` of a buffer whose bytes around the slice are junk.
    struct Case {
        m: usize,
        n: usize,
        k: usize,
        s: usize,
        off: usize,
        len: usize,
    }

    fn cases(rng: &mut Rng, mut f: impl FnMut(&Case, &mut Rng)) {
        for &k in &KS {
            for m in 0..=8 {
                for n in 1..=16 {
                    let s = k + [0, 1, 3, 17][rng.below(4)];
                    let len = if m == 0 { 0 } else { (m - 1) * s + k };
                    let off = rng.below(4);
                    f(
                        &Case {
                            m,
                            n,
                            k,
                            s,
                            off,
                            len,
                        },
                        rng,
                    );
                }
            }
        }
    }

    type I8Kernel = unsafe fn(&[i8], usize, usize, usize, &[i8], &[i32; 16], &mut [i32; 128]);

    fn check_i8(name: &str, kernel: I8Kernel) {
        let mut rng = Rng(0x9e37_79b9_7f4a_7c15);
        let mut count = 0usize;
        for mode in 0..4 {
            cases(&mut rng, |cs, rng| {
                let buf: Vec<i8> = (0..cs.off + cs.len + 8)
                    .map(|_| gen_i8(rng, mode))
                    .collect();
                let x = &buf[cs.off..cs.off + cs.len];
                let w: Vec<i8> = (0..cs.n * cs.k).map(|_| gen_i8(rng, mode)).collect();
                let (data, colsum) = pack_i8(&w, cs.n, cs.k);
                // Unaligned panel too: copy it one byte into a buffer.
                let mut dbuf = vec![0i8; data.len() + 1];
                dbuf[1..].copy_from_slice(&data);
                let data = &dbuf[1..];
                let mut want = [0i32; 128];
                for a in want.iter_mut() {
                    *a = match rng.below(4) {
                        0 => i32::MAX - rng.below(3) as i32,
                        1 => i32::MIN + rng.below(3) as i32,
                        _ => rng.next() as i32,
                    };
                }
                let mut got = want;
                oracle_i8(x, cs.s, cs.m, cs.k, &w, cs.n, &mut want);
                // SAFETY: lengths as the contract requires; the caller of
                // `check_i8` checked the kernel's CPU feature.
                unsafe { kernel(x, cs.s, cs.m, cs.k, data, &colsum, &mut got) };
                for i in 0..128 {
                    if i / 16 < cs.m && i % 16 >= cs.n {
                        continue; // padding columns may hold anything
                    }
                    assert_eq!(
                        got[i], want[i],
                        "{name} mode {mode} m {} n {} k {} stride {} off {}: entry {i}",
                        cs.m, cs.n, cs.k, cs.s, cs.off
                    );
                }
                count += 1;
            });
        }
        assert_eq!(count, 4 * KS.len() * 9 * 16);
    }

    #[test]
    fn isa_neon_i8_matches_oracle() {
        check_i8("neon", gemm_i8_neon);
    }

    #[test]
    fn isa_neon_dot_i8_matches_oracle() {
        if !std::arch::is_aarch64_feature_detected!("dotprod") {
            std::eprintln!("skipped neon-dot");
            return;
        }
        check_i8("neon-dot", gemm_i8_dot);
    }

    #[test]
    fn isa_neon_f32_matches_oracle() {
        let mut rng = Rng(0x0123_4567_89ab_cdef);
        for mode in 0..3 {
            cases(&mut rng, |cs, rng| {
                let buf: Vec<f32> = (0..cs.off + cs.len + 4)
                    .map(|_| gen_f32(rng, mode))
                    .collect();
                let x = &buf[cs.off..cs.off + cs.len];
                let w: Vec<f32> = (0..cs.n * cs.k).map(|_| gen_f32(rng, mode)).collect();
                let data = pack_f32(&w, cs.n, cs.k);
                let mut want = [0.0f32; 128];
                for a in want.iter_mut() {
                    *a = gen_f32(rng, mode);
                }
                let mut got = want;
                oracle_f32(x, cs.s, cs.m, cs.k, &w, cs.n, &mut want);
                // SAFETY: NEON is baseline on aarch64; lengths as required.
                unsafe { gemm_f32_neon(x, cs.s, cs.m, cs.k, &data, &mut got) };
                for i in 0..128 {
                    if i / 16 < cs.m && i % 16 >= cs.n {
                        continue;
                    }
                    assert_eq!(
                        got[i].to_bits(),
                        want[i].to_bits(),
                        "f32 mode {mode} m {} n {} k {} stride {}: entry {i}: {} vs {}",
                        cs.m,
                        cs.n,
                        cs.k,
                        cs.s,
                        got[i],
                        want[i]
                    );
                }
            });
        }
    }

    #[test]
    fn isa_neon_bad_shapes_leave_acc_untouched() {
        let x = [1i8; 64];
        let data = [1i8; 16 * 16];
        let xf = [1.0f32; 64];
        let dataf = [1.0f32; 16 * 16];
        let colsum = [0i32; 16];
        let dot = std::arch::is_aarch64_feature_detected!("dotprod");
        // (m, k, stride): too many rows, stride < k, rows past x, short panel.
        for (m, k, s) in [(9, 4, 4), (2, 8, 4), (2, 40, 40), (1, 17, 17)] {
            let mut acc = [7i32; 128];
            // SAFETY: the kernels check shapes themselves (the case here).
            unsafe { gemm_i8_neon(&x, s, m, k, &data, &colsum, &mut acc) };
            assert_eq!(acc, [7i32; 128]);
            if dot {
                // SAFETY: `dotprod` detected; shapes checked by the kernel.
                unsafe { gemm_i8_dot(&x, s, m, k, &data, &colsum, &mut acc) };
                assert_eq!(acc, [7i32; 128]);
            }
            let mut accf = [7.0f32; 128];
            // SAFETY: as above.
            unsafe { gemm_f32_neon(&xf, s, m, k, &dataf, &mut accf) };
            assert_eq!(accf, [7.0f32; 128]);
        }
    }

    /// Instruction-count micro-benchmark: `BENCH_CALLS` calls of one kernel
    /// on an 8 x 16 x 256 tile (`which`: "setup" runs none, to subtract).
    /// Run one at a time under `tools/qemu-insns.sh` (see the report there).
    fn insn_bench(which: &str) {
        const BENCH_CALLS: usize = 1000;
        let (m, n, k) = (8, 16, 256);
        let mut rng = Rng(7);
        let x: Vec<i8> = (0..m * k).map(|_| gen_i8(&mut rng, 0)).collect();
        let w: Vec<i8> = (0..n * k).map(|_| gen_i8(&mut rng, 0)).collect();
        let (data, colsum) = pack_i8(&w, n, k);
        let xf: Vec<f32> = (0..m * k).map(|_| gen_f32(&mut rng, 0)).collect();
        let wf: Vec<f32> = (0..n * k).map(|_| gen_f32(&mut rng, 0)).collect();
        let dataf = pack_f32(&wf, n, k);
        let mut acc = [0i32; 128];
        let mut accf = [0.0f32; 128];
        let dot = std::arch::is_aarch64_feature_detected!("dotprod");
        for _ in 0..BENCH_CALLS {
            let (x, xf) = (std::hint::black_box(&x[..]), std::hint::black_box(&xf[..]));
            match which {
                "i8_scalar" => oracle_i8(x, k, m, k, &w, n, &mut acc),
                // SAFETY: NEON is baseline; lengths as the contract requires.
                "i8_neon" => unsafe { gemm_i8_neon(x, k, m, k, &data, &colsum, &mut acc) },
                // SAFETY: `dotprod` detected; lengths as required.
                "i8_dot" if dot => unsafe { gemm_i8_dot(x, k, m, k, &data, &colsum, &mut acc) },
                "f32_scalar" => oracle_f32(xf, k, m, k, &wf, n, &mut accf),
                // SAFETY: NEON is baseline; lengths as required.
                "f32_neon" => unsafe { gemm_f32_neon(xf, k, m, k, &dataf, &mut accf) },
                "setup" => {}
                _ => panic!("insn_bench {which}: unknown or unavailable"),
            }
            std::hint::black_box((&mut acc, &mut accf));
        }
    }

    #[test]
    #[ignore = "instruction-count benchmark, run under tools/qemu-insns.sh"]
    fn isa_insns_setup() {
        insn_bench("setup");
    }

    #[test]
    #[ignore = "instruction-count benchmark, run under tools/qemu-insns.sh"]
    fn isa_insns_i8_scalar() {
        insn_bench("i8_scalar");
    }

    #[test]
    #[ignore = "instruction-count benchmark, run under tools/qemu-insns.sh"]
    fn isa_insns_i8_neon() {
        insn_bench("i8_neon");
    }

    #[test]
    #[ignore = "instruction-count benchmark, run under tools/qemu-insns.sh"]
    fn isa_insns_i8_dot() {
        insn_bench("i8_dot");
    }

    #[test]
    #[ignore = "instruction-count benchmark, run under tools/qemu-insns.sh"]
    fn isa_insns_f32_scalar() {
        insn_bench("f32_scalar");
    }

    #[test]
    #[ignore = "instruction-count benchmark, run under tools/qemu-insns.sh"]
    fn isa_insns_f32_neon() {
        insn_bench("f32_neon");
    }
}
