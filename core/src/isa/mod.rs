//! The per-ISA layer: packed weight panels, one micro-kernel per ISA for
//! each inner loop, and the safe dispatch that checks every length before
//! calling one. The only `unsafe` of fourd-core lives below this module
//! (SIMD intrinsics), each block with a `// SAFETY:` line.
//!
//! - [`IsaKind`] names an instruction set; [`Isa`] is a *witness* that the
//!   running CPU has one: it can only be obtained from [`Isa::SCALAR`],
//!   [`Isa::compiled`] (features enabled at compile time, for no_std ECU
//!   builds), [`Isa::available`] and, with the `std` feature,
//!   [`Isa::detect`] (runtime detection). Safe code therefore cannot call a
//!   kernel whose instructions the CPU lacks.
//! - Weights are packed into panels of [`NR`] = 16 output channels
//!   ([`pack_i8`], [`pack_f32`]), one layout for every ISA (see the
//!   functions); a call computes up to [`MR`] = 8 input rows against one
//!   panel into a 8 x 16 accumulator tile ([`gemm_i8`], [`gemm_f32`]).
//! - Every ISA's result is the scalar oracle's ([`scalar`]), bit for bit:
//!   i8 sums are exact wrapping i32 (order-free), f32 keeps the per-output
//!   order `acc + x[c] * w[c]`, `c` ascending, a separate multiply and add
//!   (lanes are output channels; never a fused multiply-add).

use crate::error::{Error, Result};

pub mod scalar;
// The AVX-512 intrinsics are stable since Rust 1.89, above the workspace's
// rust-version (1.85): building for x86_64 needs 1.89.
#[cfg(target_arch = "aarch64")]
mod aarch64;
#[cfg(target_arch = "x86_64")]
#[clippy::msrv = "1.89"]
mod x86;

/// Output channels per packed panel (lanes of a micro-kernel call).
pub const NR: usize = 16;
/// Most input rows per micro-kernel call.
pub const MR: usize = 8;
/// Entries of an accumulator tile: `MR` rows of `NR` channels, entry `r * NR + j`.
pub const TILE: usize = MR * NR;

/// An instruction set fourd has micro-kernels for.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum IsaKind {
    /// Portable Rust: the oracle every other ISA must match.
    Scalar,
    /// x86_64 AVX2 (`vpmaddwd` on sign-extended i16, ymm f32).
    Avx2,
    /// x86_64 AVX2 + AVX-VNNI (ymm `vpdpbusd`; f32 as AVX2).
    AvxVnni,
    /// x86_64 AVX-512 F/BW/VL + VNNI (zmm `vpdpbusd`, zmm f32).
    Avx512Vnni,
    /// aarch64 Advanced SIMD.
    Neon,
    /// aarch64 Advanced SIMD with the dot-product extension (`sdot`).
    NeonDot,
}

impl IsaKind {
    /// Every kind, scalar first.
    pub const ALL: [IsaKind; 6] = [
        IsaKind::Scalar,
        IsaKind::Avx2,
        IsaKind::AvxVnni,
        IsaKind::Avx512Vnni,
        IsaKind::Neon,
        IsaKind::NeonDot,
    ];

    /// The name used on command lines and in reports.
    pub fn name(self) -> &'static str {
        match self {
            IsaKind::Scalar => "scalar",
            IsaKind::Avx2 => "avx2",
            IsaKind::AvxVnni => "avxvnni",
            IsaKind::Avx512Vnni => "avx512",
            IsaKind::Neon => "neon",
            IsaKind::NeonDot => "neon-dot",
        }
    }

    /// The kind named `s` (as [`IsaKind::name`] spells it), if any.
    pub fn parse(s: &str) -> Option<IsaKind> {
        IsaKind::ALL.into_iter().find(|k| k.name() == s)
    }
}

impl core::fmt::Display for IsaKind {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str(self.name())
    }
}

/// An instruction set the running CPU has (see the module docs: the only
/// constructors check it, so holding an `Isa` proves its kernels are safe
/// to run).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct Isa(IsaKind);

/// Whether `kind` was enabled at compile time (`-C target-feature` /
/// `target-cpu`): then every CPU the binary may run on has it.
fn compiled_has(kind: IsaKind) -> bool {
    match kind {
        IsaKind::Scalar => true,
        IsaKind::Avx2 => cfg!(all(target_arch = "x86_64", target_feature = "avx2")),
        IsaKind::AvxVnni => cfg!(all(
            target_arch = "x86_64",
            target_feature = "avx2",
            target_feature = "avxvnni"
        )),
        IsaKind::Avx512Vnni => cfg!(all(
            target_arch = "x86_64",
            target_feature = "avx512f",
            target_feature = "avx512bw",
            target_feature = "avx512vl",
            target_feature = "avx512vnni"
        )),
        IsaKind::Neon => cfg!(all(target_arch = "aarch64", target_feature = "neon")),
        IsaKind::NeonDot => cfg!(all(
            target_arch = "aarch64",
            target_feature = "neon",
            target_feature = "dotprod"
        )),
    }
}

/// Whether the running CPU has `kind` (runtime detection).
#[cfg(feature = "std")]
fn runtime_has(kind: IsaKind) -> bool {
    if compiled_has(kind) {
        return true;
    }
    match kind {
        IsaKind::Scalar => true,
        #[cfg(target_arch = "x86_64")]
        IsaKind::Avx2 => std::is_x86_feature_detected!("avx2"),
        #[cfg(target_arch = "x86_64")]
        IsaKind::AvxVnni => {
            std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("avxvnni")
        }
        #[cfg(target_arch = "x86_64")]
        IsaKind::Avx512Vnni => {
            std::is_x86_feature_detected!("avx512f")
                && std::is_x86_feature_detected!("avx512bw")
                && std::is_x86_feature_detected!("avx512vl")
                && std::is_x86_feature_detected!("avx512vnni")
        }
        #[cfg(target_arch = "aarch64")]
        IsaKind::Neon => std::arch::is_aarch64_feature_detected!("neon"),
        #[cfg(target_arch = "aarch64")]
        IsaKind::NeonDot => {
            std::arch::is_aarch64_feature_detected!("neon")
                && std::arch::is_aarch64_feature_detected!("dotprod")
        }
        #[allow(unreachable_patterns)]
        _ => false,
    }
}

/// Preference order, best first.
const BEST_FIRST: [IsaKind; 6] = [
    IsaKind::Avx512Vnni,
    IsaKind::AvxVnni,
    IsaKind::Avx2,
    IsaKind::NeonDot,
    IsaKind::Neon,
    IsaKind::Scalar,
];

impl Isa {
    /// The scalar oracle (always available).
    pub const SCALAR: Isa = Isa(IsaKind::Scalar);

    /// Which instruction set this is.
    pub fn kind(self) -> IsaKind {
        self.0
    }

    /// Its name ([`IsaKind::name`]).
    pub fn name(self) -> &'static str {
        self.0.name()
    }

    /// Whether this is the scalar oracle.
    pub fn is_scalar(self) -> bool {
        self.0 == IsaKind::Scalar
    }

    /// The best ISA enabled at compile time (scalar unless the build enables
    /// e.g. `-C target-feature=+avx2` or `-C target-cpu=native`): what a
    /// no_std build runs.
    pub fn compiled() -> Isa {
        let kind = BEST_FIRST
            .into_iter()
            .find(|&k| compiled_has(k))
            .unwrap_or(IsaKind::Scalar);
        Isa(kind)
    }

    /// The best ISA of the running CPU (runtime detection).
    #[cfg(feature = "std")]
    pub fn detect() -> Isa {
        let kind = BEST_FIRST
            .into_iter()
            .find(|&k| runtime_has(k))
            .unwrap_or(IsaKind::Scalar);
        Isa(kind)
    }

    /// `kind` if the running CPU has it: detected at runtime with the `std`
    /// feature, from the compile-time features without it.
    pub fn available(kind: IsaKind) -> Option<Isa> {
        #[cfg(feature = "std")]
        let has = runtime_has(kind);
        #[cfg(not(feature = "std"))]
        let has = compiled_has(kind);
        has.then_some(Isa(kind))
    }
}

/// `round_up(k, 4)`, the packed i8 depth.
pub const fn k4(k: usize) -> usize {
    k.div_ceil(4) * 4
}

/// Bytes of a packed i8 panel of depth `k`: `round_up(k, 4) * 16`.
pub const fn packed_i8_len(k: usize) -> usize {
    k4(k) * NR
}

/// Elements of a packed f32 panel of depth `k`: `k * 16`.
pub const fn packed_f32_len(k: usize) -> usize {
    k * NR
}

/// Whether `(n - 1) * stride + k <= len` (rows `0..n` of `k` elements at
/// `stride` fit a slice of `len`); true for `n == 0`. Overflow-free.
pub(crate) fn rows_fit(n: usize, stride: usize, k: usize, len: usize) -> bool {
    match n.checked_sub(1) {
        None => true,
        Some(last) => last
            .checked_mul(stride)
            .and_then(|v| v.checked_add(k))
            .is_some_and(|end| end <= len),
    }
}

fn shape(what: &'static str, expected: usize, got: usize) -> Error {
    Error::ShapeMismatch {
        what,
        expected,
        got,
    }
}

/// Checks `n <= 16`, that weight rows `0..n` (`k` long, `w_stride` apart)
/// fit `w`, and that `data` holds `need` elements.
fn check_pack(
    n: usize,
    k: usize,
    w_stride: usize,
    w_len: usize,
    need: usize,
    data: usize,
) -> Result<()> {
    if n > NR {
        return Err(shape("isa.pack.n", NR, n));
    }
    if !rows_fit(n, w_stride, k, w_len) {
        return Err(shape("isa.pack.weights", n.saturating_mul(w_stride), w_len));
    }
    if data < need {
        return Err(shape("isa.pack.data", need, data));
    }
    Ok(())
}

/// Packs weight rows `w_j = w[j * w_stride ..][..k]`, `j < n <= 16`, into
/// the i8 panel layout: `data[(c / 4) * 64 + j * 4 + c % 4] = w_j[c]`, 0
/// for padding (`j >= n` or `c >= k`, up to `round_up(k, 4)`), and
/// `colsum[j] = sum_c w_j[c]` (0 for `j >= n`). `data` must hold at least
/// [`packed_i8_len`]`(k)` bytes (only those are written). Copies 4-byte
/// groups (one `u32` per channel and group).
pub fn pack_i8(
    w: &[i8],
    w_stride: usize,
    n: usize,
    k: usize,
    data: &mut [i8],
    colsum: &mut [i32; NR],
) -> Result<()> {
    let need = packed_i8_len(k);
    check_pack(n, k, w_stride, w.len(), need, data.len())?;
    let data = &mut data[..need];
    *colsum = [0; NR];
    let full = k / 4;
    for (j, cs) in colsum.iter_mut().enumerate() {
        if j >= n {
            // Padding channels: zero weights, so they add nothing.
            for g in data.chunks_exact_mut(4 * NR) {
                g[j * 4..j * 4 + 4].fill(0);
            }
            continue;
        }
        let wj = &w[j * w_stride..j * w_stride + k];
        let mut sum = 0i32;
        for (g, src) in data.chunks_exact_mut(4 * NR).zip(wj.chunks_exact(4)) {
            g[j * 4..j * 4 + 4].copy_from_slice(src);
            sum += src.iter().map(|&v| v as i32).sum::<i32>();
        }
        if let Some(g) = data.chunks_exact_mut(4 * NR).nth(full) {
            // The k % 4 tail, zero-padded to a whole group.
            let tail = &wj[full * 4..];
            let dst = &mut g[j * 4..j * 4 + 4];
            dst.fill(0);
            dst[..tail.len()].copy_from_slice(tail);
            sum += tail.iter().map(|&v| v as i32).sum::<i32>();
        }
        // |sum| <= 127 * k: fits i32 for any k the kernels accept.
        *cs = sum;
    }
    Ok(())
}

/// Packs weight rows `w_j = w[j * w_stride ..][..k]`, `j < n <= 16`, into
/// the f32 panel layout `data[c * 16 + j] = w_j[c]`, 0.0 for `j >= n`.
/// `data` must hold at least [`packed_f32_len`]`(k)` elements (only those
/// are written).
pub fn pack_f32(w: &[f32], w_stride: usize, n: usize, k: usize, data: &mut [f32]) -> Result<()> {
    let need = packed_f32_len(k);
    check_pack(n, k, w_stride, w.len(), need, data.len())?;
    for (c, dst) in data[..need].chunks_exact_mut(NR).enumerate() {
        for (j, d) in dst.iter_mut().enumerate() {
            *d = if j < n { w[j * w_stride + c] } else { 0.0 };
        }
    }
    Ok(())
}

/// Checks a micro-kernel call's lengths: `m <= 8`, input rows `0..m` of
/// `k` at `x_stride` inside `x`, and a panel of `panel` elements.
fn check_gemm(
    m: usize,
    k: usize,
    x_stride: usize,
    x_len: usize,
    panel: usize,
    data: usize,
) -> Result<()> {
    if m > MR {
        return Err(shape("isa.gemm.m", MR, m));
    }
    if !rows_fit(m, x_stride, k, x_len) {
        return Err(shape("isa.gemm.x", m.saturating_mul(x_stride), x_len));
    }
    if data < panel {
        return Err(shape("isa.gemm.data", panel, data));
    }
    Ok(())
}

/// `acc[r * 16 + j] += sum_{c < k} x[r * x_stride + c] * w_j[c]` in
/// wrapping i32 for rows `r < m <= 8`, `w_j` from the packed i8 panel
/// `data` ([`pack_i8`], with its `colsum`); rows `>= m` untouched, padding
/// columns unspecified. Runs `isa`'s kernel; every ISA gives the scalar
/// oracle's result.
///
/// Errors: `ShapeMismatch` (`isa.gemm.m`, `isa.gemm.x`, `isa.gemm.data`)
/// when `m > 8`, the rows do not fit `x` or `data` is shorter than
/// [`packed_i8_len`]`(k)`.
#[allow(clippy::too_many_arguments)]
#[inline]
pub fn gemm_i8(
    isa: Isa,
    x: &[i8],
    x_stride: usize,
    m: usize,
    k: usize,
    data: &[i8],
    colsum: &[i32; NR],
    acc: &mut [i32; TILE],
) -> Result<()> {
    check_gemm(m, k, x_stride, x.len(), packed_i8_len(k), data.len())?;
    if m == 0 {
        return Ok(());
    }
    match isa.kind() {
        #[cfg(target_arch = "x86_64")]
        // SAFETY: `isa` proves the CPU has AVX2 (Isa's constructors check);
        // lengths were checked just above, as the kernel requires.
        IsaKind::Avx2 => unsafe { x86::gemm_i8_avx2(x, x_stride, m, k, data, colsum, acc) },
        #[cfg(target_arch = "x86_64")]
        // SAFETY: `isa` proves AVX2 + AVX-VNNI; lengths checked above.
        IsaKind::AvxVnni => unsafe { x86::gemm_i8_avxvnni(x, x_stride, m, k, data, colsum, acc) },
        #[cfg(target_arch = "x86_64")]
        // SAFETY: `isa` proves AVX-512 F/BW/VL/VNNI; lengths checked above.
        IsaKind::Avx512Vnni => unsafe { x86::gemm_i8_avx512(x, x_stride, m, k, data, colsum, acc) },
        #[cfg(target_arch = "aarch64")]
        // SAFETY: NEON is part of every aarch64 target; lengths checked above.
        IsaKind::Neon => unsafe { aarch64::gemm_i8_neon(x, x_stride, m, k, data, colsum, acc) },
        #[cfg(target_arch = "aarch64")]
        // SAFETY: `isa` proves the dot-product extension; lengths checked above.
        IsaKind::NeonDot => unsafe { aarch64::gemm_i8_dot(x, x_stride, m, k, data, colsum, acc) },
        _ => scalar::gemm_i8(x, x_stride, m, k, data, colsum, acc),
    }
    Ok(())
}

/// `acc[r * 16 + j] = acc[r * 16 + j] + x[r * x_stride + c] * w_j[c]` for
/// `c = 0, 1, ..., k - 1` in order (separate f32 multiply and add), rows
/// `r < m <= 8`, `w_j` from the packed f32 panel `data` ([`pack_f32`]);
/// rows `>= m` untouched, padding columns unspecified. Runs `isa`'s
/// kernel; every ISA gives the scalar oracle's bits (NaN, inf, -0.0
/// included).
///
/// Errors: as [`gemm_i8`], `data` at least [`packed_f32_len`]`(k)`.
#[inline]
pub fn gemm_f32(
    isa: Isa,
    x: &[f32],
    x_stride: usize,
    m: usize,
    k: usize,
    data: &[f32],
    acc: &mut [f32; TILE],
) -> Result<()> {
    check_gemm(m, k, x_stride, x.len(), packed_f32_len(k), data.len())?;
    if m == 0 {
        return Ok(());
    }
    match isa.kind() {
        #[cfg(target_arch = "x86_64")]
        // SAFETY: `isa` proves AVX2 (AVX-VNNI implies it); lengths checked above.
        IsaKind::Avx2 | IsaKind::AvxVnni => unsafe {
            x86::gemm_f32_avx2(x, x_stride, m, k, data, acc)
        },
        #[cfg(target_arch = "x86_64")]
        // SAFETY: `isa` proves AVX-512 F/BW/VL/VNNI; lengths checked above.
        IsaKind::Avx512Vnni => unsafe { x86::gemm_f32_avx512(x, x_stride, m, k, data, acc) },
        #[cfg(target_arch = "aarch64")]
        // SAFETY: NEON is part of every aarch64 target (NeonDot includes it);
        // lengths checked above.
        IsaKind::Neon | IsaKind::NeonDot => unsafe {
            aarch64::gemm_f32_neon(x, x_stride, m, k, data, acc)
        },
        _ => scalar::gemm_f32(x, x_stride, m, k, data, acc),
    }
    Ok(())
}

/// Most probability rows of one P.V call ([`pv_i8`], [`pv_f32`]).
pub const PV_ROWS: usize = 4;
/// Entries of a P.V accumulator tile: `PV_ROWS` rows of `NR` columns,
/// entry `r * NR + c`.
pub const PV_TILE: usize = PV_ROWS * NR;

/// Largest `|zv|` the vector P.V kernels take (`v - zv` then fits the
/// 32-bit multiplier inputs); beyond it [`pv_i8`] runs the scalar oracle.
const PV_MAX_ZV: u32 = 1 << 16;

/// Checks a P.V call's lengths: `rows <= 4`, `n <= 16`, probability rows
/// `0..rows` of `keys` at `p_stride` inside `p`, value rows `0..keys` of
/// `n` at `v_stride` inside `v`.
fn check_pv(
    rows: usize,
    keys: usize,
    n: usize,
    (p_stride, p_len): (usize, usize),
    (v_stride, v_len): (usize, usize),
) -> Result<()> {
    if rows > PV_ROWS {
        return Err(shape("isa.pv.rows", PV_ROWS, rows));
    }
    if n > NR {
        return Err(shape("isa.pv.n", NR, n));
    }
    if !rows_fit(rows, p_stride, keys, p_len) {
        return Err(shape("isa.pv.p", rows.saturating_mul(p_stride), p_len));
    }
    if !rows_fit(keys, v_stride, n, v_len) {
        return Err(shape("isa.pv.v", keys.saturating_mul(v_stride), v_len));
    }
    Ok(())
}

/// Attention's int8 P.V: `acc[r * 16 + c] += sum_{j < keys} e_r[j] *
/// (v[j * v_stride + c] - zv)` in wrapping i64, `e_r = e[r * e_stride ..]`,
/// for rows `r < rows <= 4` and columns `c < n <= 16`, keys in ascending
/// order (every order gives the same wrapping sum; it is exact whenever
/// the true sum fits i64). Rows `>= rows` untouched, columns `>= n`
/// unspecified. Runs `isa`'s kernel (the scalar oracle for `|zv| >
/// 2^16`); every ISA gives the oracle's result.
///
/// Errors: `ShapeMismatch` (`isa.pv.*`) when `rows > 4`, `n > 16` or the
/// rows do not fit `e` / `v`.
#[allow(clippy::too_many_arguments)]
#[inline]
pub fn pv_i8(
    isa: Isa,
    e: &[i32],
    e_stride: usize,
    rows: usize,
    keys: usize,
    v: &[i8],
    v_stride: usize,
    n: usize,
    zv: i32,
    acc: &mut [i64; PV_TILE],
) -> Result<()> {
    check_pv(rows, keys, n, (e_stride, e.len()), (v_stride, v.len()))?;
    if rows == 0 || keys == 0 || n == 0 {
        return Ok(());
    }
    // Read only by the vector arms, which targets without SIMD kernels lack.
    #[cfg_attr(
        not(any(target_arch = "x86_64", target_arch = "aarch64")),
        allow(unused_variables)
    )]
    let vec_ok = zv.unsigned_abs() <= PV_MAX_ZV;
    match isa.kind() {
        #[cfg(target_arch = "x86_64")]
        // SAFETY: `isa` proves AVX2 (AVX-VNNI implies it); lengths and
        // |zv| checked above.
        IsaKind::Avx2 | IsaKind::AvxVnni if vec_ok => unsafe {
            x86::pv_i8_avx2(e, e_stride, rows, keys, v, v_stride, n, zv, acc)
        },
        #[cfg(target_arch = "x86_64")]
        // SAFETY: `isa` proves AVX-512 F/BW/VL; lengths and |zv| checked above.
        IsaKind::Avx512Vnni if vec_ok => unsafe {
            x86::pv_i8_avx512(e, e_stride, rows, keys, v, v_stride, n, zv, acc)
        },
        #[cfg(target_arch = "aarch64")]
        // SAFETY: NEON is part of every aarch64 target; lengths and |zv|
        // checked above.
        IsaKind::Neon | IsaKind::NeonDot if vec_ok => unsafe {
            aarch64::pv_i8_neon(e, e_stride, rows, keys, v, v_stride, n, zv, acc)
        },
        _ => scalar::pv_i8(e, e_stride, rows, keys, v, v_stride, n, zv, acc),
    }
    Ok(())
}

/// Attention's f32 P.V: for `j = 0, 1, ..., keys - 1` in order,
/// `acc[r * 16 + c] = acc[r * 16 + c] + p[r * p_stride + j] as f64 *
/// v[j * v_stride + c] as f64` (the product of two f32 is exact in f64;
/// one rounding per addition), rows `r < rows <= 4`, columns `c < n <=
/// 16`. Rows `>= rows` untouched, columns `>= n` unspecified. Every ISA
/// gives the scalar oracle's bits (lanes are columns: each output keeps
/// its order of additions).
///
/// Errors: as [`pv_i8`].
#[allow(clippy::too_many_arguments)]
#[inline]
pub fn pv_f32(
    isa: Isa,
    p: &[f32],
    p_stride: usize,
    rows: usize,
    keys: usize,
    v: &[f32],
    v_stride: usize,
    n: usize,
    acc: &mut [f64; PV_TILE],
) -> Result<()> {
    check_pv(rows, keys, n, (p_stride, p.len()), (v_stride, v.len()))?;
    if rows == 0 || keys == 0 || n == 0 {
        return Ok(());
    }
    match isa.kind() {
        #[cfg(target_arch = "x86_64")]
        // SAFETY: `isa` proves AVX2 (AVX-VNNI implies it); lengths checked above.
        IsaKind::Avx2 | IsaKind::AvxVnni => unsafe {
            x86::pv_f32_avx2(p, p_stride, rows, keys, v, v_stride, n, acc)
        },
        #[cfg(target_arch = "x86_64")]
        // SAFETY: `isa` proves AVX-512 F/BW/VL; lengths checked above.
        IsaKind::Avx512Vnni => unsafe {
            x86::pv_f32_avx512(p, p_stride, rows, keys, v, v_stride, n, acc)
        },
        #[cfg(target_arch = "aarch64")]
        // SAFETY: NEON is part of every aarch64 target; lengths checked above.
        IsaKind::Neon | IsaKind::NeonDot => unsafe {
            aarch64::pv_f32_neon(p, p_stride, rows, keys, v, v_stride, n, acc)
        },
        _ => scalar::pv_f32(p, p_stride, rows, keys, v, v_stride, n, acc),
    }
    Ok(())
}

/// The int8 output stage of a run of channels without a residual and
/// with a clamp activation, on `isa`'s vector unit: `out[j] =
/// clamp(requantize_i8(acc[j] +sat bias[j], rq[j], zp), min, max)` (an
/// empty `bias` is none), the scalar results bit for bit. Returns false,
/// having written nothing, when `isa` has no vector version or the
/// lengths do not fit; the caller then runs the scalar loop.
///
/// Why the vector form is exact: the scalar stage is `sat_i8(sat_i32(x)
/// +sat zp)` with `x = (acc * M + 2^(n-1)) >> n` in i64; for `|zp| <= 128`
/// that equals `sat_i8(x + zp)` (any `x` beyond i32 saturates to the same
/// end either way), which the vector code computes exactly in i64 lanes
/// and narrows with saturation (AVX-512 `vpmovsqb`; AVX2 a compare-blend
/// to i32 then `packssdw` / `packsswb`; NEON the `sqxtn` chain). AVX2 and
/// NEON shift with rounding by their own exact means (the proofs at
/// `x86::requant16_avx2` and `aarch64::requant16_neon`).
#[allow(clippy::too_many_arguments)]
#[inline]
pub fn requant_clamp_i8(
    isa: Isa,
    acc: &[i32],
    bias: &[i32],
    rq: &[crate::fixedpoint::Requant],
    zp: i32,
    min: i8,
    max: i8,
    out: &mut [i8],
) -> bool {
    let n = out.len();
    let fits = acc.len() >= n && rq.len() >= n && (bias.is_empty() || bias.len() >= n);
    if !fits || !(-128..=128).contains(&zp) {
        return false;
    }
    // Only x86_64 and aarch64 have vector versions.
    #[cfg(not(any(target_arch = "x86_64", target_arch = "aarch64")))]
    let _ = (min, max);
    match isa.kind() {
        #[cfg(target_arch = "x86_64")]
        IsaKind::Avx512Vnni => {
            // SAFETY: `isa` proves AVX-512 F/BW/VL; lengths checked above.
            unsafe { x86::requant_clamp_i8_avx512(acc, bias, rq, zp, min, max, out) };
            true
        }
        #[cfg(target_arch = "x86_64")]
        IsaKind::Avx2 | IsaKind::AvxVnni => {
            // SAFETY: `isa` proves AVX2 (AVX-VNNI implies it); lengths
            // checked above.
            unsafe { x86::requant_clamp_i8_avx2(acc, bias, rq, zp, min, max, out) };
            true
        }
        #[cfg(target_arch = "aarch64")]
        IsaKind::Neon | IsaKind::NeonDot => {
            // SAFETY: NEON is part of every aarch64 target (NeonDot
            // includes it); lengths checked above.
            unsafe { aarch64::requant_clamp_i8_neon(acc, bias, rq, zp, min, max, out) };
            true
        }
        _ => false,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_round_trip() {
        for k in IsaKind::ALL {
            assert_eq!(IsaKind::parse(k.name()), Some(k));
        }
        assert_eq!(IsaKind::parse("avx1024"), None);
    }

    #[test]
    fn scalar_always_available_and_compiled_is() {
        assert_eq!(Isa::available(IsaKind::Scalar), Some(Isa::SCALAR));
        assert_eq!(
            Isa::available(Isa::compiled().kind()),
            Some(Isa::compiled())
        );
    }

    #[test]
    fn pack_i8_layout() {
        // 3 channels of k = 5 at stride 7.
        let w: [i8; 21] = core::array::from_fn(|i| i as i8 - 10);
        let mut data = [99i8; 128];
        let mut cs = [7; NR];
        pack_i8(&w, 7, 3, 5, &mut data, &mut cs).unwrap();
        for c in 0..8 {
            for j in 0..NR {
                let want = if j < 3 && c < 5 { w[j * 7 + c] } else { 0 };
                assert_eq!(data[(c / 4) * 64 + j * 4 + c % 4], want, "c {c} j {j}");
            }
        }
        for j in 0..NR {
            let want: i32 = if j < 3 {
                (0..5).map(|c| w[j * 7 + c] as i32).sum()
            } else {
                0
            };
            assert_eq!(cs[j], want);
        }
        assert!(pack_i8(&w, 7, 4, 5, &mut data, &mut cs).is_err());
        assert!(pack_i8(&w, 7, 3, 5, &mut data[..127], &mut cs).is_err());
        assert!(pack_i8(&w, 7, 17, 0, &mut data, &mut cs).is_err());
    }

    #[test]
    fn gemm_rejects_bad_lengths() {
        let mut acc = [0i32; TILE];
        let data = [0i8; 64];
        let cs = [0; NR];
        let x = [1i8; 9];
        assert!(gemm_i8(Isa::SCALAR, &x, 4, 2, 4, &data, &cs, &mut acc).is_ok());
        assert!(gemm_i8(Isa::SCALAR, &x, 8, 2, 4, &data, &cs, &mut acc).is_err());
        assert!(gemm_i8(Isa::SCALAR, &x, 4, 9, 0, &data, &cs, &mut acc).is_err());
        assert!(gemm_i8(Isa::SCALAR, &x, 4, 1, 5, &data, &cs, &mut acc).is_err());
        assert!(gemm_i8(Isa::SCALAR, &x, usize::MAX, 2, 4, &data, &cs, &mut acc).is_err());
    }
}
