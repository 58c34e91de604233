//! Float layers inside an int8 model: the mixed-precision path.
//!
//! A layer kept in f32 (`fourd calibrate --keep-float`) reads int8
//! activations like its int8 twin and writes int8 activations at its
//! calibrated output parameters, so the rest of the int8 graph, its buffers
//! and the arena plan are unchanged; only the arithmetic inside the layer
//! is f32, with the float model's own weights. Each element is
//! dequantised as it is read (`s * (q - zp)`, exactly
//! [`QuantParams::dequantize`]), the f32 math runs in the same order as
//! the f32 reference kernel, and each output is quantised once
//! ([`QuantParams::quantize`]: round half away from zero, saturating, NaN
//! to the zero point, so a NaN cannot leave the layer).
//!
//! **Property** (tested for every `*_dq` kernel): the output is
//! bit-identical to `quantize(f32_kernel(dequantize(inputs)))` with the
//! f32 reference kernel, for any number of executor parts. So the only
//! error a kept layer adds to the float model is the rounding of its input
//! and output activations; weight quantisation and the integer pipeline
//! (multipliers, LUTs, fixed-point softmax) are gone.
//!
//! No kernel here needs scratch beyond its int8 twin's: linear, conv2d and
//! sparse conv dequantise in registers (no buffers; sparse conv reads the
//! float model's `[c_out][K][c_in]` weights in place, so nothing is
//! transposed at load), and attention's per-part row of `Nk` f32 logits
//! has the size of the int8 kernel's `Nk` i32 logits. A mixed model
//! therefore fits the arena [`Engine::arena_bytes`](crate::engine::Engine::arena_bytes)
//! computes for the all-int8 model (an upper bound for it; load carves
//! less, since float layers derive no multipliers).

use crate::error::Result;
use crate::fixedpoint::QuantParams;
use crate::kernels::epilogue::check_quant_params;
use crate::kernels::epilogue::check_residual_presence;

/// The int8 interface of a float layer: parameters of its input, of its
/// optional fused residual, and of its output.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DqIo {
    /// Input activation parameters.
    pub input: QuantParams,
    /// Residual parameters, when the layer fuses one.
    pub residual: Option<QuantParams>,
    /// Output parameters (the calibrated ones of the layer's output).
    pub output: QuantParams,
}

impl DqIo {
    /// Checks every parameter set (scale finite and `> 0`, zero point in
    /// `[-128, 127]`).
    pub fn new(
        input: QuantParams,
        residual: Option<QuantParams>,
        output: QuantParams,
    ) -> Result<Self> {
        check_quant_params("dq.input", input)?;
        if let Some(r) = residual {
            check_quant_params("dq.residual", r)?;
        }
        check_quant_params("dq.output", output)?;
        Ok(DqIo {
            input,
            residual,
            output,
        })
    }

    /// `InvalidParameter` unless a residual is passed exactly when the
    /// layer was prepared with residual parameters.
    pub fn check_residual<T>(&self, what: &'static str, residual: Option<&[T]>) -> Result<()> {
        check_residual_presence(what, self.residual.is_some(), residual.is_some())
    }
}

/// `table[q as u8] = p.dequantize(q)` for every int8 `q`: the same values
/// [`QuantParams::dequantize`] gives, built once per call so the hot loops
/// look values up instead of converting and scaling each element.
#[inline]
pub fn dequant_table(p: QuantParams) -> [f32; 256] {
    let mut t = [0.0f32; 256];
    for (i, v) in t.iter_mut().enumerate() {
        *v = p.dequantize(i as u8 as i8);
    }
    t
}

/// The entry of `q` in a [`dequant_table`].
#[inline(always)]
pub fn lookup(t: &[f32; 256], q: i8) -> f32 {
    t[q as u8 as usize]
}
