//! The int8 spec, as in TFLite: `real = scale * (q - zero_point)`.
//!
//! - Weights: int8 symmetric per output channel, zero point 0, range
//!   [-127, 127] (so `-w` is always representable).
//! - Activations: int8 per tensor, asymmetric, with a zero point.
//! - Bias: int32 at scale `s_in * s_w[c]`, zero point 0.
//! - Requantisation ([`Requant`]): int32 x Q0.31 multiplier, arithmetic
//!   shift, **one rounding, half towards +infinity**, then saturation.
//! - Element-wise functions on int8: 256-entry LUTs ([`Lut256`]) built at load.

mod lut;
mod params;
mod requant;
mod saturate;

pub use lut::{Activation, Lut256};
pub use params::{ChannelScales, QuantParams, Rescale};
pub use requant::{requantize_i8, Requant, REQUANT_MAX_SHIFT, REQUANT_MIN_SHIFT};
pub use saturate::{sat_i16, sat_i32, sat_i8, sat_u8};
