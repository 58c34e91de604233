//! A chain of fully connected layers (the network's point MLPs,
//! MLP_fusion / MLP_pseudo with 3 layers, the FFNs 64 -> 256 -> 64), f32 and
//! int8, built on [`crate::kernels::linear`].
//!
//! Output rows are split into parts through the [`Executor`]; each part
//! pushes tiles of at most `tile_rows` rows through *all* layers using its
//! own two ping-pong buffers of `tile_rows x max_width` elements, so no
//! full-size intermediate tensor is ever needed. `max_width` is the widest
//! intermediate (the `c_out` of every layer but the last; 0 for a single
//! layer, which then needs no scratch). Each row goes through exactly the
//! arithmetic of calling [`linear_i8`](crate::kernels::linear::linear_i8) /
//! [`linear_f32`](crate::kernels::linear::linear_f32) layer by layer, so the
//! result is bit-identical to that, for any part count and any `tile_rows`.
//!
//! Only the last layer may add a residual (e.g. `x + FFN(x)`: pass the MLP
//! input as `residual`); the residual is `rows x c_out` of the last layer.

use crate::arena::Arena;
use crate::error::{check_len, checked_mul, Error, Result};
use crate::exec::{for_each_row_part, Executor};
use crate::kernels::linear::{
    check_residual_presence, linear_f32_rows, linear_i8_rows, LinearF32, LinearI8,
};
use core::mem::size_of;

/// Exact scratch bytes of an MLP over elements of type `T` (`i8` or `f32`):
/// `parts` parts x 2 ping-pong buffers x `tile_rows x max_width` elements, in
/// one arena allocation from a frame start (the layout of `ArenaPlan`; use
/// it with `ArenaPlan::frame_bytes`). `parts` is the executor's part count
/// (`exec.part_count(rows)`, at most [`crate::exec::MAX_PARTS`]). Saturates
/// at `usize::MAX` instead of overflowing. An empty input (`rows == 0`)
/// needs no scratch.
pub const fn mlp_scratch_bytes<T>(parts: usize, tile_rows: usize, max_width: usize) -> usize {
    parts
        .saturating_mul(2)
        .saturating_mul(tile_rows)
        .saturating_mul(max_width)
        .saturating_mul(size_of::<T>())
}

/// Common shape of an MLP layer for the chain checks.
trait Layer {
    fn c_in(&self) -> usize;
    fn c_out(&self) -> usize;
}
impl Layer for LinearI8<'_> {
    fn c_in(&self) -> usize {
        LinearI8::c_in(self)
    }
    fn c_out(&self) -> usize {
        LinearI8::c_out(self)
    }
}
impl Layer for LinearF32<'_> {
    fn c_in(&self) -> usize {
        LinearF32::c_in(self)
    }
    fn c_out(&self) -> usize {
        LinearF32::c_out(self)
    }
}

/// The widest intermediate activation of a chain: the largest `c_out` of all
/// layers but the last (0 for zero or one layer).
fn max_width<L: Layer>(layers: &[L]) -> usize {
    let n = layers.len().saturating_sub(1);
    layers.iter().take(n).map(|l| l.c_out()).max().unwrap_or(0)
}

/// The widest intermediate of an int8 chain (largest `c_out` of all layers
/// but the last; 0 for one layer), to size its scratch.
pub fn mlp_i8_max_width(layers: &[LinearI8<'_>]) -> usize {
    max_width(layers)
}

/// The widest intermediate of an f32 chain (as [`mlp_i8_max_width`]).
pub fn mlp_f32_max_width(layers: &[LinearF32<'_>]) -> usize {
    max_width(layers)
}

/// Validated geometry of one MLP call.
struct Geometry {
    c_in: usize,
    c_out: usize,
    /// Scratch elements per part (`2 * tile_rows * max_width`).
    per_part: usize,
    /// Scratch elements in total (`parts * per_part`).
    total: usize,
}

/// Checks the chain, the tile size and the input/output/residual shapes.
fn check<L: Layer, E: Executor>(
    exec: &E,
    layers: &[L],
    rows: usize,
    tile_rows: usize,
    x_len: usize,
    residual_len: Option<usize>,
    out_len: usize,
) -> Result<Geometry> {
    let (first, last) = match (layers.first(), layers.last()) {
        (Some(f), Some(l)) => (f, l),
        _ => {
            return Err(Error::InvalidParameter {
                what: "mlp.layers",
                reason: "needs at least one layer",
            })
        }
    };
    if tile_rows == 0 {
        return Err(Error::InvalidParameter {
            what: "mlp.tile_rows",
            reason: "must be >= 1",
        });
    }
    for pair in layers.windows(2) {
        if let [a, b] = pair {
            check_len("mlp.layers.c_in", a.c_out(), b.c_in())?;
        }
    }
    let (c_in, c_out) = (first.c_in(), last.c_out());
    check_len("mlp.x", checked_mul("mlp.x", rows, c_in)?, x_len)?;
    let n_out = checked_mul("mlp.out", rows, c_out)?;
    check_len("mlp.out", n_out, out_len)?;
    if let Some(r) = residual_len {
        check_len("mlp.residual", n_out, r)?;
    }
    // Empty input needs no scratch (nothing runs).
    let width = if rows == 0 { 0 } else { max_width(layers) };
    let half = checked_mul("mlp.scratch", tile_rows, width)?;
    let per_part = checked_mul("mlp.scratch", 2, half)?;
    let total = checked_mul("mlp.scratch", exec.part_count(rows), per_part)?;
    Ok(Geometry {
        c_in,
        c_out,
        per_part,
        total,
    })
}

/// Pushes the rows of one part through the chain, `tile_rows` at a time.
/// `run(layer, n, src, residual, dst)` computes one layer for `n` rows.
#[allow(clippy::too_many_arguments)]
fn run_part<L: Layer, T: Copy>(
    layers: &[L],
    rows: core::ops::Range<usize>,
    tile_rows: usize,
    c_in: usize,
    c_out: usize,
    x: &[T],
    residual: Option<&[T]>,
    out: &mut [T],
    scratch: &mut [T],
    run: &impl Fn(&L, usize, &[T], Option<&[T]>, &mut [T]),
) {
    let half = scratch.len() / 2;
    let (mut a, mut b) = scratch.split_at_mut(half);
    let last = layers.len().saturating_sub(1);
    let mut t = rows.start;
    while t < rows.end {
        let n = tile_rows.min(rows.end - t);
        let xs = x.get(t * c_in..(t + n) * c_in).unwrap_or(&[]);
        let rs = residual.map(|r| r.get(t * c_out..(t + n) * c_out).unwrap_or(&[]));
        let o0 = (t - rows.start) * c_out;
        let ys = out.get_mut(o0..o0 + n * c_out).unwrap_or(&mut []);
        for (k, layer) in layers.iter().enumerate() {
            // Layer k reads the tile input (k == 0) or buffer `a`, and writes
            // the output chunk (last layer) or buffer `b`; then a and b swap.
            let src: &[T] = if k == 0 {
                xs
            } else {
                a.get(..n * layer.c_in()).unwrap_or(&[])
            };
            if k == last {
                run(layer, n, src, rs, &mut *ys);
            } else {
                let dst = b.get_mut(..n * layer.c_out()).unwrap_or(&mut []);
                run(layer, n, src, None, dst);
                core::mem::swap(&mut a, &mut b);
            }
        }
        t += n;
    }
}

/// An int8 MLP for `rows` rows with scratch from a caller slice of at least
/// `exec.part_count(rows) * 2 * tile_rows * max_width` elements
/// (`CapacityExceeded` naming `mlp.scratch` otherwise). `x` is
/// `rows x c_in` of the first layer, `residual` (for the last layer, which
/// must then have residual parameters; no other layer may) and `out` are
/// `rows x c_out` of the last layer.
#[allow(clippy::too_many_arguments)]
pub fn mlp_i8_with_scratch<E: Executor>(
    exec: &E,
    layers: &[LinearI8<'_>],
    rows: usize,
    x: &[i8],
    residual: Option<&[i8]>,
    out: &mut [i8],
    tile_rows: usize,
    scratch: &mut [i8],
) -> Result<()> {
    let g = check(
        exec,
        layers,
        rows,
        tile_rows,
        x.len(),
        residual.map(|r| r.len()),
        out.len(),
    )?;
    check_i8_residuals(layers, residual.is_some())?;
    crate::error::check_capacity("mlp.scratch", scratch.len(), g.total)?;
    let scratch = scratch.get_mut(..g.total).unwrap_or(&mut []);
    let run = |l: &LinearI8<'_>, n: usize, s: &[i8], r: Option<&[i8]>, d: &mut [i8]| {
        linear_i8_rows(l, n, s, r, d)
    };
    for_each_row_part(exec, rows, g.c_out, out, scratch, g.per_part, |p| {
        run_part(
            layers,
            p.rows.clone(),
            tile_rows,
            g.c_in,
            g.c_out,
            x,
            residual,
            p.out,
            p.scratch,
            &run,
        );
    });
    Ok(())
}

/// Only the last layer may have residual parameters, and it must have them
/// exactly when a residual is given.
fn check_i8_residuals(layers: &[LinearI8<'_>], given: bool) -> Result<()> {
    let n = layers.len().saturating_sub(1);
    if layers.iter().take(n).any(|l| l.has_residual()) {
        return Err(Error::InvalidParameter {
            what: "mlp.layers",
            reason: "only the last layer may add a residual",
        });
    }
    match layers.last() {
        Some(l) => check_residual_presence(l, given),
        None => Ok(()),
    }
}

/// [`mlp_i8_with_scratch`] with the scratch carved from a frame of `arena`
/// (exactly [`mlp_scratch_bytes::<i8>`](mlp_scratch_bytes) of
/// `(exec.part_count(rows), tile_rows, mlp_i8_max_width(layers))`;
/// `ArenaTooSmall` otherwise). The frame is released on return.
#[allow(clippy::too_many_arguments)]
pub fn mlp_i8<E: Executor>(
    exec: &E,
    layers: &[LinearI8<'_>],
    rows: usize,
    x: &[i8],
    residual: Option<&[i8]>,
    out: &mut [i8],
    tile_rows: usize,
    arena: &mut Arena<'_>,
) -> Result<()> {
    let g = check(
        exec,
        layers,
        rows,
        tile_rows,
        x.len(),
        residual.map(|r| r.len()),
        out.len(),
    )?;
    check_i8_residuals(layers, residual.is_some())?;
    let mut frame = arena.frame();
    let scratch = frame.alloc::<i8>(g.total)?;
    mlp_i8_with_scratch(exec, layers, rows, x, residual, out, tile_rows, scratch)
}

/// An f32 MLP; as [`mlp_i8_with_scratch`] (the residual, if given, is added
/// by the last layer before its activation).
#[allow(clippy::too_many_arguments)]
pub fn mlp_f32_with_scratch<E: Executor>(
    exec: &E,
    layers: &[LinearF32<'_>],
    rows: usize,
    x: &[f32],
    residual: Option<&[f32]>,
    out: &mut [f32],
    tile_rows: usize,
    scratch: &mut [f32],
) -> Result<()> {
    let g = check(
        exec,
        layers,
        rows,
        tile_rows,
        x.len(),
        residual.map(|r| r.len()),
        out.len(),
    )?;
    crate::error::check_capacity("mlp.scratch", scratch.len(), g.total)?;
    let scratch = scratch.get_mut(..g.total).unwrap_or(&mut []);
    let run = |l: &LinearF32<'_>, n: usize, s: &[f32], r: Option<&[f32]>, d: &mut [f32]| {
        linear_f32_rows(l, n, s, r, d)
    };
    for_each_row_part(exec, rows, g.c_out, out, scratch, g.per_part, |p| {
        run_part(
            layers,
            p.rows.clone(),
            tile_rows,
            g.c_in,
            g.c_out,
            x,
            residual,
            p.out,
            p.scratch,
            &run,
        );
    });
    Ok(())
}

/// [`mlp_f32_with_scratch`] with the scratch from a frame of `arena`
/// (exactly [`mlp_scratch_bytes::<f32>`](mlp_scratch_bytes) of
/// `(exec.part_count(rows), tile_rows, mlp_f32_max_width(layers))`).
#[allow(clippy::too_many_arguments)]
pub fn mlp_f32<E: Executor>(
    exec: &E,
    layers: &[LinearF32<'_>],
    rows: usize,
    x: &[f32],
    residual: Option<&[f32]>,
    out: &mut [f32],
    tile_rows: usize,
    arena: &mut Arena<'_>,
) -> Result<()> {
    let g = check(
        exec,
        layers,
        rows,
        tile_rows,
        x.len(),
        residual.map(|r| r.len()),
        out.len(),
    )?;
    let mut frame = arena.frame();
    let scratch = frame.alloc::<f32>(g.total)?;
    mlp_f32_with_scratch(exec, layers, rows, x, residual, out, tile_rows, scratch)
}
