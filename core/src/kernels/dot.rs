//! The element policies of the dot-product ops (linear, conv2d, sparse
//! conv): one loop skeleton per op, written once over [`DotPolicy`], runs
//! every precision.
//!
//! A skeleton owns the loop nest and the order of operations (which taps,
//! which channels, where the bias enters); a policy owns what one element
//! is and how an output channel's accumulator starts, grows and finishes:
//! - [`F32Dot`]: the f32 reference. `f32` inputs, weights and accumulator,
//!   the bias, residual and activation in f32.
//! - [`I8Dot`]: int8. `i8 x i8 -> i32` products (with the input zero point
//!   folded into the bias at load, or subtracted per element where padding
//!   or missing neighbours forbid the fold), the bias added (saturating) in
//!   the [`EpilogueI8`] output stage. Integer addition is exact within the
//!   bounds each op checks at load, so the skeleton's order does not change
//!   an int8 result.
//! - [`DqDot`]: a layer kept in f32 inside an int8 model (`--keep-float`):
//!   int8 inputs dequantised through a 256-entry table as they are read,
//!   f32 weights, the f32 policy's math, one quantisation of the output
//!   (see [`crate::kernels::dq`]). Its f32 operations are [`F32Dot`]'s in
//!   the same order, so it is bit-identical to
//!   `quantize(f32 op(dequantize(x)))`.
//!
//! [`DotPolicy::dot`] is the inner product of one contiguous run of input
//! channels against one weight row. [`DotPolicy::dense`] is the GEMM hook:
//! every output of a block of dense rows (linear's row part). Its default
//! is the per-output loop over `dot`; [`I8Dot`] and [`F32Dot`] override it
//! to run the tiled product of [`crate::kernels::gemm`] on the executor's
//! SIMD [`Isa`] (f32 keeping the sequential order per output, i32 exact in
//! any order), with the same bias and finish per output. [`DqDot`] keeps
//! the per-output loop.

use crate::error::Result;
use crate::fixedpoint::Activation;
use crate::isa::Isa;
use crate::kernels::dq::{dequant_table, lookup, DqIo};
use crate::kernels::epilogue::EpilogueI8;
use crate::kernels::gemm::{self, Dense, TapProduct, TapTile};

/// What one precision does inside a dot-product op. See the module docs.
/// `Sync` / `Send` because the skeletons run output parts on the
/// executor's threads, all reading the policy, inputs and weights.
pub trait DotPolicy: Sync {
    /// An input (and residual) element.
    type In: Copy + Sync;
    /// A weight element.
    type Weight: Copy + Sync + core::fmt::Debug;
    /// The accumulator (`Default` is the empty sum: `+0.0`, `0`).
    type Acc: Copy + Default + core::ops::Add<Output = Self::Acc>;
    /// An output element.
    type Out: Copy + Send;

    /// The empty sum.
    #[inline(always)]
    fn zero(&self) -> Self::Acc {
        Self::Acc::default()
    }
    /// `acc + x * w`, in this precision's arithmetic.
    fn mac(&self, acc: Self::Acc, x: Self::In, w: Self::Weight) -> Self::Acc;
    /// `acc + sum_i x[i] * w[i]`, `i` ascending (the shorter slice bounds it).
    #[inline(always)]
    fn dot(&self, acc: Self::Acc, x: &[Self::In], w: &[Self::Weight]) -> Self::Acc {
        x.iter().zip(w).fold(acc, |a, (&x, &w)| self.mac(a, x, w))
    }
    /// `a + b`.
    #[inline(always)]
    fn add(&self, a: Self::Acc, b: Self::Acc) -> Self::Acc {
        a + b
    }
    /// Output channel `o`'s bias as an accumulator value, if the layer has one.
    fn bias(&self, o: usize) -> Option<Self::Acc>;
    /// Output channel `o` from its accumulator and the residual element.
    fn finish(&self, o: usize, acc: Self::Acc, residual: Option<Self::In>) -> Self::Out;
    /// Outputs `o0, o0 + 1, ...` of one row from their dot products `dots`
    /// (no bias yet) and the row's residual run: per output the bias, then
    /// [`DotPolicy::finish`]. That loop is the default; a policy may run the
    /// whole run at once if the results are identical.
    #[inline]
    fn finish_run(
        &self,
        isa: Isa,
        o0: usize,
        dots: &[Self::Acc],
        residual: Option<&[Self::In]>,
        out: &mut [Self::Out],
    ) {
        let _ = isa;
        for (j, (y, &acc)) in out.iter_mut().zip(dots).enumerate() {
            let o = o0 + j;
            let acc = match self.bias(o) {
                Some(b) => self.add(acc, b),
                None => acc,
            };
            *y = self.finish(o, acc, residual.and_then(|s| s.get(j).copied()));
        }
    }
    /// Every output of the dense rows `d` into `out` (`d.rows x d.n`):
    /// per output, in this order, [`DotPolicy::dot`] from
    /// [`DotPolicy::zero`], the bias, [`DotPolicy::finish`]. `isa` is the
    /// executor's; the default ignores it and runs that loop
    /// ([`dense_ref`]); a policy may override it with a SIMD product that
    /// gives the same bits.
    #[inline]
    fn dense(&self, isa: Isa, d: &Dense<'_, Self::In, Self::Weight>, out: &mut [Self::Out])
    where
        Self: Sized,
    {
        let _ = isa;
        dense_ref(self, d, out)
    }
    /// Outputs `o0, o0 + 1, ...` of one row from accumulators that already
    /// hold the bias (started from [`DotPolicy::bias`], or
    /// [`DotPolicy::zero`] without one, as conv2d's loop starts them) and
    /// the row's residual run: per output [`DotPolicy::finish`]. That loop
    /// is the default; a policy may run the whole run at once if the
    /// results are identical.
    #[inline]
    fn finish_started_run(
        &self,
        isa: Isa,
        o0: usize,
        accs: &[Self::Acc],
        residual: Option<&[Self::In]>,
        out: &mut [Self::Out],
    ) {
        let _ = isa;
        for (j, (y, &acc)) in out.iter_mut().zip(accs).enumerate() {
            *y = self.finish(o0 + j, acc, residual.and_then(|s| s.get(j).copied()));
        }
    }
    /// The tap product `p` of `tiles` on a SIMD `isa`
    /// ([`gemm::for_each_tap_dot`]), each accumulator started from the
    /// bias as [`DotPolicy::finish_started_run`] expects; `emit(row, o0,
    /// accs)` per row and run of channels. Returns false, having emitted
    /// nothing, when this policy or `isa` has no tiled product (the
    /// default; the caller then runs its per-output loop).
    #[inline]
    fn tap_dots(
        &self,
        isa: Isa,
        p: &TapProduct<'_, Self::In, Self::Weight>,
        tiles: &[TapTile],
        emit: impl FnMut(usize, usize, &[Self::Acc]),
    ) -> bool
    where
        Self: Sized,
    {
        let _ = (isa, p, tiles, emit);
        false
    }
}

/// The f32 reference: `act(acc [+ residual])`.
#[derive(Clone, Copy, Debug)]
pub struct F32Dot<'a> {
    /// Bias per output channel, if any.
    pub bias: Option<&'a [f32]>,
    /// Activation.
    pub act: Activation,
}

impl DotPolicy for F32Dot<'_> {
    type In = f32;
    type Weight = f32;
    type Acc = f32;
    type Out = f32;
    #[inline(always)]
    fn mac(&self, acc: f32, x: f32, w: f32) -> f32 {
        acc + x * w
    }
    #[inline(always)]
    fn bias(&self, o: usize) -> Option<f32> {
        self.bias.map(|b| b.get(o).copied().unwrap_or(0.0))
    }
    #[inline(always)]
    fn finish(&self, _o: usize, acc: f32, residual: Option<f32>) -> f32 {
        let acc = match residual {
            Some(r) => acc + r,
            None => acc,
        };
        self.act.eval(acc)
    }
    /// The loop with the activation's choice made once per run (ReLU and
    /// identity inlined): the same operations per output.
    #[inline]
    fn finish_run(
        &self,
        _isa: Isa,
        o0: usize,
        dots: &[f32],
        residual: Option<&[f32]>,
        out: &mut [f32],
    ) {
        let bias = self.bias.map(|b| b.get(o0..).unwrap_or(&[]));
        match self.act {
            Activation::Identity => f32_run(dots, bias, residual, out, |x| x),
            Activation::Relu => f32_run(dots, bias, residual, out, |x| Activation::Relu.eval(x)),
            act => f32_run(dots, bias, residual, out, |x| act.eval(x)),
        }
    }
    /// The tiled product on a SIMD `isa` (depth up to
    /// [`gemm::F32_MAX_K`]), else the per-output loop; identical bits.
    fn dense(&self, isa: Isa, d: &Dense<'_, f32, f32>, out: &mut [f32]) {
        if isa.is_scalar() || !dense_f32(self, isa, d, out) {
            dense_ref(self, d, out)
        }
    }
    /// [`gemm::for_each_tap_dot`] from the bias (or `+0.0`) on a SIMD `isa`.
    fn tap_dots(
        &self,
        isa: Isa,
        p: &TapProduct<'_, f32, f32>,
        tiles: &[TapTile],
        emit: impl FnMut(usize, usize, &[f32]),
    ) -> bool {
        let start = |o| self.bias(o).unwrap_or(0.0);
        !isa.is_scalar() && gemm::for_each_tap_dot(isa, p, tiles, 0, start, emit)
    }
}

/// [`F32Dot::finish_run`] for one activation: per output `d (+ bias[j],
/// 0.0 past the bias's end as `bias()`) (+ residual[j])`, then `act`.
#[inline(always)]
fn f32_run(
    dots: &[f32],
    bias: Option<&[f32]>,
    residual: Option<&[f32]>,
    out: &mut [f32],
    act: impl Fn(f32) -> f32,
) {
    for (j, (y, &d)) in out.iter_mut().zip(dots).enumerate() {
        let mut a = d;
        if let Some(b) = bias {
            a += b.get(j).copied().unwrap_or(0.0);
        }
        if let Some(&r) = residual.and_then(|r| r.get(j)) {
            a += r;
        }
        *y = act(a);
    }
}

/// int8: i32 accumulators at `s_in * s_w[o]` from 0, then `acc +sat
/// bias[o]` into the [`EpilogueI8`] output stage. Each product is
/// `w * (x - zp_in)`: with [`I8Dot::folded`] (linear) `zp_in` is 0 because
/// the bias already holds `-zp_in * sum w`; with [`I8Dot::with_zero_point`]
/// (conv2d and sparse conv, whose skipped padding taps or missing
/// neighbours make that fold wrong) it is subtracted per element. The bias
/// enters last and saturating because sparse conv bounds only the sum of
/// products (linear and conv2d bound the sum with the bias, so for them
/// the saturation never acts and the order is exact).
#[derive(Clone, Copy, Debug)]
pub struct I8Dot<'a> {
    /// Bias per output channel (`c_out` entries; empty means none).
    pub bias: &'a [i32],
    /// Requantisation, residual and activation.
    pub epilogue: EpilogueI8<'a>,
    /// The input zero point subtracted from every input element.
    pub zp_in: i32,
}

impl<'a> I8Dot<'a> {
    /// A layer whose bias holds the folded zero point (`bias - zp_in * sum w`).
    pub fn folded(bias: &'a [i32], epilogue: EpilogueI8<'a>) -> Self {
        Self::with_zero_point(bias, epilogue, 0)
    }
    /// A layer that subtracts `zp_in` from each input element.
    pub fn with_zero_point(bias: &'a [i32], epilogue: EpilogueI8<'a>, zp_in: i32) -> Self {
        I8Dot {
            bias,
            epilogue,
            zp_in,
        }
    }
}

impl DotPolicy for I8Dot<'_> {
    type In = i8;
    type Weight = i8;
    type Acc = i32;
    type Out = i8;
    // Overflow: each op bounds `taps * 127 * max|x - zp_in| + |bias|` below
    // 2^31 at load, so no partial sum wraps.
    #[inline(always)]
    fn mac(&self, acc: i32, x: i8, w: i8) -> i32 {
        acc + w as i32 * (x as i32 - self.zp_in)
    }
    #[inline(always)]
    fn dot(&self, acc: i32, x: &[i8], w: &[i8]) -> i32 {
        if self.zp_in == 0 {
            // The pure i8 x i8 -> i32 dot product (exact in any order).
            acc + x
                .iter()
                .zip(w)
                .map(|(&x, &w)| x as i32 * w as i32)
                .sum::<i32>()
        } else {
            x.iter().zip(w).fold(acc, |a, (&x, &w)| self.mac(a, x, w))
        }
    }
    /// None: [`DotPolicy::finish`] adds the bias, saturating.
    #[inline(always)]
    fn bias(&self, _o: usize) -> Option<i32> {
        None
    }
    #[inline(always)]
    fn finish(&self, o: usize, acc: i32, residual: Option<i8>) -> i8 {
        let bias = self.bias.get(o).copied().unwrap_or(0);
        self.epilogue.apply(o, acc.saturating_add(bias), residual)
    }
    /// [`EpilogueI8::apply_run`]: the loop's results, branch-free.
    #[inline]
    fn finish_run(
        &self,
        isa: Isa,
        o0: usize,
        dots: &[i32],
        residual: Option<&[i8]>,
        out: &mut [i8],
    ) {
        self.epilogue
            .apply_run(isa, o0, dots, self.bias, residual, out)
    }
    /// The tiled product on a SIMD `isa` (depth up to
    /// [`gemm::I8_MAX_K`]), `sum w x - zp_in sum w` in wrapping i32 (the
    /// true value is bounded at load, so it is the exact sum), else the
    /// per-output loop; identical results.
    fn dense(&self, isa: Isa, d: &Dense<'_, i8, i8>, out: &mut [i8]) {
        if isa.is_scalar() || !dense_i8(self, isa, self.zp_in, d, out) {
            dense_ref(self, d, out)
        }
    }
    /// [`EpilogueI8::apply_run`]: [`DotPolicy::bias`] is none, so the
    /// started accumulators are the dot products `finish_run` takes.
    #[inline]
    fn finish_started_run(
        &self,
        isa: Isa,
        o0: usize,
        accs: &[i32],
        residual: Option<&[i8]>,
        out: &mut [i8],
    ) {
        self.finish_run(isa, o0, accs, residual, out)
    }
    /// [`gemm::for_each_tap_dot`] from 0 with `zp_in` subtracted per
    /// element, on a SIMD `isa`.
    fn tap_dots(
        &self,
        isa: Isa,
        p: &TapProduct<'_, i8, i8>,
        tiles: &[TapTile],
        emit: impl FnMut(usize, usize, &[i32]),
    ) -> bool {
        !isa.is_scalar() && gemm::for_each_tap_dot(isa, p, tiles, self.zp_in, |_| 0, emit)
    }
}

/// A float layer inside an int8 model: [`F32Dot`]'s math on dequantised
/// inputs, the output quantised once.
#[derive(Clone, Copy, Debug)]
pub struct DqDot<'a> {
    /// The float layer's bias and activation.
    pub f32: F32Dot<'a>,
    /// Input / residual / output parameters.
    pub io: DqIo,
    /// `dequantize(q)` for every input `q` (built per call: 1 KiB).
    pub table: [f32; 256],
}

impl<'a> DqDot<'a> {
    /// The policy for one call: builds the input's dequantisation table.
    pub fn new(f32: F32Dot<'a>, io: DqIo) -> Self {
        DqDot {
            f32,
            io,
            table: dequant_table(io.input),
        }
    }
}

impl DotPolicy for DqDot<'_> {
    type In = i8;
    type Weight = f32;
    type Acc = f32;
    type Out = i8;
    #[inline(always)]
    fn mac(&self, acc: f32, x: i8, w: f32) -> f32 {
        acc + lookup(&self.table, x) * w
    }
    #[inline(always)]
    fn bias(&self, o: usize) -> Option<f32> {
        self.f32.bias(o)
    }
    #[inline(always)]
    fn finish(&self, o: usize, acc: f32, residual: Option<i8>) -> i8 {
        let r = match (residual, self.io.residual) {
            (Some(r), Some(rp)) => Some(rp.dequantize(r)),
            _ => None,
        };
        self.io.output.quantize(self.f32.finish(o, acc, r))
    }
}

/// What a prepared layer keeps of its precision, from which each call
/// builds its [`DotPolicy`]: [`F32Dot`] and [`I8Dot`] are their own; a float
/// layer of an int8 model keeps a [`DqLayer`] and builds the dequantisation
/// table per call (so the layer stays small).
pub trait DotLayer: Copy + Sync {
    /// The policy of one call.
    type Dot: DotPolicy;
    /// The policy of one call.
    fn policy(&self) -> Self::Dot;
    /// `InvalidParameter` naming `what` unless a residual is `given` exactly
    /// when the layer adds one (an f32 layer takes either).
    fn check_residual(&self, what: &'static str, given: bool) -> Result<()>;
}

impl<'a> DotLayer for F32Dot<'a> {
    type Dot = F32Dot<'a>;
    fn policy(&self) -> F32Dot<'a> {
        *self
    }
    fn check_residual(&self, _what: &'static str, _given: bool) -> Result<()> {
        Ok(())
    }
}

impl<'a> DotLayer for I8Dot<'a> {
    type Dot = I8Dot<'a>;
    fn policy(&self) -> I8Dot<'a> {
        *self
    }
    fn check_residual(&self, what: &'static str, given: bool) -> Result<()> {
        self.epilogue.check_residual(what, given)
    }
}

/// A float layer of an int8 model: the f32 layer's bias and activation and
/// its int8 interface; each call's policy is a [`DqDot`].
#[derive(Clone, Copy, Debug)]
pub struct DqLayer<'a> {
    /// The float layer's bias and activation.
    pub f32: F32Dot<'a>,
    /// Input / residual / output parameters.
    pub io: DqIo,
}

impl<'a> DotLayer for DqLayer<'a> {
    type Dot = DqDot<'a>;
    fn policy(&self) -> DqDot<'a> {
        DqDot::new(self.f32, self.io)
    }
    fn check_residual(&self, what: &'static str, given: bool) -> Result<()> {
        crate::kernels::epilogue::check_residual_presence(what, self.io.residual.is_some(), given)
    }
}

/// A prepared dot-product op (linear, conv2d): its geometry `G` (checked
/// against the weights by the op's constructor), its weights, and what it
/// keeps of its precision ([`DotLayer`]). `Linear` and `Conv2d` name it.
#[derive(Clone, Copy, Debug)]
pub struct DotOp<'a, G, L: DotLayer> {
    pub(crate) geom: G,
    pub(crate) weights: &'a [<L::Dot as DotPolicy>::Weight],
    pub(crate) layer: L,
}

impl<'a, G: Copy> DotOp<'a, G, F32Dot<'a>> {
    /// This f32 op as a float layer of an int8 model (`--keep-float`): the
    /// same geometry and weights, reading and writing int8 at `io`.
    pub fn keep_float(&self, io: DqIo) -> DotOp<'a, G, DqLayer<'a>> {
        let layer = DqLayer {
            f32: self.layer,
            io,
        };
        DotOp {
            geom: self.geom,
            weights: self.weights,
            layer,
        }
    }
}

impl<G> DotOp<'_, G, DqLayer<'_>> {
    /// The int8 interface of a float layer of an int8 model.
    pub fn io(&self) -> DqIo {
        self.layer.io
    }
}

// ---------------------------------------------------------------------------
// the dense product of linear's row parts ([`DotPolicy::dense`])
// ---------------------------------------------------------------------------

/// Outputs `(r, o0 + j)` from their dot products `accs[j]`: per output
/// the bias if any, then [`DotPolicy::finish`] with the residual element,
/// stored into `out` (a run of one row, so the row is sliced once).
#[inline(always)]
fn emit<P: DotPolicy>(
    pol: &P,
    isa: Isa,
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
    pol.finish_run(isa, o0, accs, res, ys);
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
            emit(pol, Isa::SCALAR, d, out, r, o, &[acc]);
        }
    }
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
    gemm::for_each_dot_i8(
        isa,
        d.x,
        k,
        d.rows,
        k,
        d.weights,
        k,
        n,
        zp_in,
        |r, o0, accs| emit(pol, isa, d, out, r, o0, accs),
    )
}

/// [`DotPolicy::dense`] of an f32 policy on a SIMD `isa` (see
/// [`dense_i8`]).
pub(crate) fn dense_f32<P>(pol: &P, isa: Isa, d: &Dense<'_, f32, f32>, out: &mut [P::Out]) -> bool
where
    P: DotPolicy<In = f32, Weight = f32, Acc = f32>,
{
    let (k, n) = (d.k, d.n);
    gemm::for_each_dot_f32(isa, d.x, k, d.rows, k, d.weights, k, n, |r, o0, accs| {
        emit(pol, isa, d, out, r, o0, accs)
    })
}
