//! 256-entry lookup tables for int8 element-wise functions, built once at
//! model load (TFLite Micro's approach for GELU/sigmoid/tanh/exp on int8).
//! Entry `q + 128` holds `quantize_out(f(dequantize_in(q)))`.

use crate::fixedpoint::params::QuantParams;
use crate::fmath;

/// Element-wise activations used by the network (f32 reference and LUTs).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Activation {
    /// `x`.
    Identity,
    /// `max(x, 0)`.
    Relu,
    /// Exact (erf) GELU.
    Gelu,
    /// Logistic sigmoid.
    Sigmoid,
    /// Hyperbolic tangent.
    Tanh,
    /// `e^x`.
    Exp,
}

impl Activation {
    /// The f32 value. NaN propagates (ReLU of NaN is NaN, unlike `max`).
    #[inline]
    pub fn eval(self, x: f32) -> f32 {
        match self {
            Activation::Identity => x,
            Activation::Relu => {
                if x < 0.0 {
                    0.0
                } else {
                    x
                }
            }
            Activation::Gelu => fmath::gelu(x),
            Activation::Sigmoid => fmath::sigmoid(x),
            Activation::Tanh => fmath::tanh(x),
            Activation::Exp => fmath::exp(x),
        }
    }
}

/// A 256-entry int8 -> int8 table.
#[derive(Clone, Copy, Debug, PartialEq, Eq, bytemuck::Pod, bytemuck::Zeroable)]
#[repr(C)]
pub struct Lut256 {
    /// `table[q + 128]` is the output for input `q`.
    pub table: [i8; 256],
}

impl Lut256 {
    /// Builds the table of any function `f` from input to output parameters.
    /// Non-finite `f` values saturate (+inf -> 127, -inf -> -128, NaN -> zp).
    pub fn build(input: QuantParams, output: QuantParams, f: impl Fn(f32) -> f32) -> Self {
        let mut table = [0i8; 256];
        for (i, t) in table.iter_mut().enumerate() {
            let q = i as i32 - 128;
            let y = f(input.dequantize(q as i8));
            *t = if y == f32::INFINITY {
                127
            } else if y == f32::NEG_INFINITY {
                -128
            } else {
                output.quantize(y)
            };
        }
        Lut256 { table }
    }

    /// The table of a standard activation.
    pub fn for_activation(act: Activation, input: QuantParams, output: QuantParams) -> Self {
        Self::build(input, output, |x| act.eval(x))
    }

    /// The identity table (input == output parameters).
    pub fn identity() -> Self {
        let mut table = [0i8; 256];
        for (i, t) in table.iter_mut().enumerate() {
            *t = (i as i32 - 128) as i8;
        }
        Lut256 { table }
    }

    /// Looks up one value.
    #[inline(always)]
    pub fn get(&self, q: i8) -> i8 {
        self.table[(q as i32 + 128) as usize]
    }

    /// Applies the table in place.
    pub fn apply(&self, xs: &mut [i8]) {
        for x in xs {
            *x = self.get(*x);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn relu_table_clamps_at_zero_point() {
        let p = QuantParams {
            scale: 0.1,
            zero_point: -20,
        };
        let lut = Lut256::for_activation(Activation::Relu, p, p);
        for q in -128..=127i32 {
            let want = q.max(-20) as i8;
            assert_eq!(lut.get(q as i8), want);
        }
    }

    #[test]
    fn identity_is_identity() {
        let l = Lut256::identity();
        for q in -128..=127i32 {
            assert_eq!(l.get(q as i8), q as i8);
        }
    }
}
