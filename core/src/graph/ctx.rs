//! The run context of a graph forward: the executor, the arena and the
//! observer, passed as one argument.
//!
//! Every forward function of the graph (`image_encoder`, `lidar_backbone`,
//! `fusion_block`, the heads, `panoptic_decoder`, the engine's camera and
//! tracking halves) takes `ctx: &mut Ctx<'_, '_, E, O>` first. The three
//! travel together because every layer needs them together: the executor
//! splits the kernel's rows, the arena gives scratch frames, the observer
//! sees the named output. A function that carves a scratch frame builds a
//! context on it:
//!
//! ```ignore
//! let mut frame = ctx.arena.frame();
//! let buf = frame.alloc::<B::Elem>(n)?; // lives as long as the frame
//! let mut ctx = Ctx::new(ctx.exec, &mut frame, &mut *ctx.obs);
//! ```
//!
//! The `run-and-observe` helpers ([`Ctx::linear`], [`Ctx::add`]) are the
//! one place a layer is run and its output handed to the observer, so the
//! graph modules do not each write that pair of calls again.

use crate::arena::Arena;
use crate::error::{check_len, checked_mul, Result};
use crate::exec::Executor;
use crate::graph::backend::{LinearIn, Numerics, Observer, OutParams};

/// The executor, arena and observer of one graph run (see the module docs).
pub struct Ctx<'r, 'a, E, O> {
    /// The executor every kernel splits its rows through.
    pub exec: &'r E,
    /// Scratch: graph functions take frames of it, released on return.
    pub arena: &'r mut Arena<'a>,
    /// Sees every named layer output, in execution order.
    pub obs: &'r mut O,
}

impl<'r, 'a, E: Executor, O: Observer> Ctx<'r, 'a, E, O> {
    /// A context from its three parts.
    pub fn new(exec: &'r E, arena: &'r mut Arena<'a>, obs: &'r mut O) -> Self {
        Ctx { exec, arena, obs }
    }

    /// Shows `data` (shape `shape`, parameters `params`) to the observer as
    /// `name`.
    pub fn observe<B: Numerics>(
        &mut self,
        name: &str,
        params: B::Params,
        data: &[B::Elem],
        shape: &[usize],
    ) {
        self.obs.observe(name, B::view(params, data, shape));
    }

    /// Runs a linear layer on `rows` rows into `out` (nothing to run for
    /// no rows) and observes `out` as `name`, shape `[rows, c_out]`.
    pub fn linear<B: Numerics>(
        &mut self,
        l: &B::Linear<'_>,
        rows: usize,
        (x, residual): (&[B::Elem], Option<&[B::Elem]>),
        out: &mut [B::Elem],
        name: &str,
    ) -> Result<()> {
        if rows > 0 {
            B::linear(self.exec, l, LinearIn { rows, x, residual }, out)?;
        }
        let shape = [rows, B::linear_dims(l).1];
        self.observe::<B>(name, l.out_params(), out, &shape);
        Ok(())
    }

    /// Runs an element-wise add `out = act(a + b)` and observes `out` as
    /// `name` with `shape`.
    pub fn add<B: Numerics>(
        &mut self,
        l: &B::Add<'_>,
        (a, b): (&[B::Elem], &[B::Elem]),
        out: &mut [B::Elem],
        name: &str,
        shape: &[usize],
    ) -> Result<()> {
        B::add(self.exec, l, (a, b), out)?;
        self.observe::<B>(name, l.out_params(), out, shape);
        Ok(())
    }
}

/// Checks that a `rows x cols` tensor named `what` has `len` elements (the
/// product checked for overflow); returns `rows * cols`. The shape check
/// every forward function runs on its inputs and outputs before any work.
pub(crate) fn check_shape(
    what: &'static str,
    rows: usize,
    cols: usize,
    len: usize,
) -> Result<usize> {
    let n = checked_mul(what, rows, cols)?;
    check_len(what, n, len)?;
    Ok(n)
}
