//! [`seeded_float_model`]: a deterministic float model with scaled random
//! parameters, so both network paths run before trained weights exist.
//!
//! The tensor list comes from the network's own loader ([`record_wants`]);
//! each tensor is filled from its own SplitMix64 stream seeded with
//! `mix64(seed) ^ fnv1a64(name)`, so a tensor's values depend only on the
//! seed and its name (not on the order or presence of other tensors), and
//! every value is an IEEE-exact function of integers (one f32 multiply by a
//! correctly rounded bound): bit-identical on every platform.
//!
//! Fill rules by name and rank ([`InitRule::for_tensor`]):
//! - `*.weight` of rank >= 2 (linear `[c_out, c_in]`, conv `[c_out, k, k,
//!   c_in]`, sparse conv `[c_out, k^3, c_in]`): `U(+-sqrt(3 / fan_in)) *
//!   WEIGHT_GAIN`, fan_in = product of the dims after the first (unit
//!   variance in, unit variance out for a linear layer). The gain is one
//!   constant, [`WEIGHT_GAIN`] = 1.0, for every layer: whether a layer is
//!   followed by a ReLU (He gain sqrt(2)) is not knowable from its name;
//!   with gain 1 activations shrink by at most ~sqrt(2) per ReLU layer,
//!   and the LayerNorms of the network renormalise them;
//! - `*.weight` of rank 1 (LayerNorm gamma): `1 + U(+-0.1)`;
//! - `*.bias`: `U(+-0.1)`;
//! - `*.alpha` (soft-mask weight): exactly 1.0;
//! - the positional-encoding frequencies `decoder.posenc.fourier` `[D/4, 3]`
//!   and `decoder.posenc.depth` `[D/4]`: the deterministic defaults of
//!   [`posenc_default_params`] (no randomness; what the engine computed at
//!   load before they became model tensors);
//! - anything else (learned queries, embeddings): `U(+-sqrt(3))`, unit
//!   variance.

use fourd_core::config::Config;
use fourd_core::graph::panoptic_decoder::{POSENC_DEPTH, POSENC_FOURIER};
use fourd_core::kernels::posenc::posenc_default_params;
use fourd_core::model::{DType, Model, Precision};

use crate::error::{Error, Result};
use crate::recorder::record_wants;
use crate::tensor_map::TensorMap;

/// The one gain of every seeded `.weight` of rank >= 2 (see module docs).
pub const WEIGHT_GAIN: f64 = 1.0;
/// Half-width of the uniform spread of LayerNorm gammas around 1.
pub const GAMMA_SPREAD: f32 = 0.1;
/// Half-width of the uniform distribution of biases.
pub const BIAS_SPREAD: f32 = 0.1;

/// SplitMix64 (Steele, Lea, Flood 2014): a 64-bit counter through a
/// bijective mixer; portable and exact.
#[derive(Clone, Debug)]
pub struct SplitMix64 {
    state: u64,
}

/// SplitMix64's output mixer (a bijection of u64).
pub const fn mix64(mut z: u64) -> u64 {
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// FNV-1a, 64 bit, of `bytes` (the blob's name hash, shared).
pub use fourd_core::model::blob::fnv1a64;

impl SplitMix64 {
    /// A generator starting at `state`.
    pub const fn new(state: u64) -> Self {
        SplitMix64 { state }
    }

    /// The stream of tensor `name` under `seed`: `mix64(seed) ^
    /// fnv1a64(name)`.
    pub fn for_tensor(seed: u64, name: &str) -> Self {
        SplitMix64::new(mix64(seed) ^ fnv1a64(name.as_bytes()))
    }

    /// Next 64 random bits.
    pub fn next_u64(&mut self) -> u64 {
        self.state = self.state.wrapping_add(0x9E37_79B9_7F4A_7C15);
        mix64(self.state)
    }

    /// Uniform in `[-1, 1)` on a grid of `2^-23` (the top 24 bits; exact in
    /// f32).
    pub fn symmetric(&mut self) -> f32 {
        let k = (self.next_u64() >> 40) as i32; // [0, 2^24)
        (k - (1 << 23)) as f32 / (1 << 23) as f32
    }
}

/// How a seeded tensor is filled (see the module docs).
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum InitRule {
    /// `U(+-bound)` with `bound = sqrt(3 / fan_in) * WEIGHT_GAIN`.
    Weight {
        /// The half-width.
        bound: f32,
    },
    /// `1 + U(+-GAMMA_SPREAD)`.
    Gamma,
    /// `U(+-BIAS_SPREAD)`.
    Bias,
    /// Exactly 1.
    Alpha,
    /// The default Fourier matrix `B` (`R x 3`, `R` = rows) of
    /// [`posenc_default_params`].
    PosEncFourier,
    /// The default depth frequencies `f` (`R`) of [`posenc_default_params`].
    PosEncDepth,
    /// `U(+-sqrt(3))` (unit variance).
    Unit,
}

impl InitRule {
    /// The rule of tensor `name` with `shape`.
    pub fn for_tensor(name: &str, shape: &[usize]) -> Self {
        if name == POSENC_FOURIER {
            InitRule::PosEncFourier
        } else if name == POSENC_DEPTH {
            InitRule::PosEncDepth
        } else if name.ends_with(".weight") {
            if shape.len() >= 2 {
                let fan_in = shape[1..]
                    .iter()
                    .fold(1usize, |a, &d| a.saturating_mul(d))
                    .max(1);
                let bound = ((3.0 / fan_in as f64).sqrt() * WEIGHT_GAIN) as f32;
                InitRule::Weight { bound }
            } else {
                InitRule::Gamma
            }
        } else if name.ends_with(".bias") {
            InitRule::Bias
        } else if name.ends_with(".alpha") {
            InitRule::Alpha
        } else {
            InitRule::Unit
        }
    }

    /// `n` values of this rule from `rng` (the posenc rules use no
    /// randomness: `n` is `3 R` for the Fourier matrix, `R` for the depth
    /// frequencies; an `n` that is no such size gives zeros).
    pub fn fill(self, rng: &mut SplitMix64, n: usize) -> Vec<f32> {
        let sqrt3 = 3.0f64.sqrt() as f32;
        match self {
            InitRule::PosEncFourier => return posenc_defaults(n / 3, true, n),
            InitRule::PosEncDepth => return posenc_defaults(n, false, n),
            _ => {}
        }
        (0..n)
            .map(|_| match self {
                InitRule::Weight { bound } => rng.symmetric() * bound,
                InitRule::Gamma => 1.0 + rng.symmetric() * GAMMA_SPREAD,
                InitRule::Bias => rng.symmetric() * BIAS_SPREAD,
                InitRule::Alpha => 1.0,
                InitRule::Unit => rng.symmetric() * sqrt3,
                InitRule::PosEncFourier | InitRule::PosEncDepth => 0.0,
            })
            .collect()
    }
}

/// [`posenc_default_params`] for `R = r` rows: `B` (`fourier`) or `f`,
/// or `n` zeros when that is not `n` values long (or `4 r` is no valid
/// dimension).
fn posenc_defaults(r: usize, fourier: bool, n: usize) -> Vec<f32> {
    let (mut b, mut f) = (vec![0.0f32; 3 * r], vec![0.0f32; r]);
    let v = match posenc_default_params(4 * r, &mut b, &mut f) {
        Ok(()) if fourier => b,
        Ok(()) => f,
        Err(_) => Vec::new(),
    };
    if v.len() == n {
        v
    } else {
        vec![0.0; n]
    }
}

/// The seeded values of tensor `name` with `shape` under `seed`.
pub fn seeded_tensor(seed: u64, name: &str, shape: &[usize]) -> Vec<f32> {
    let n = shape.iter().fold(1usize, |a, &d| a.saturating_mul(d));
    InitRule::for_tensor(name, shape).fill(&mut SplitMix64::for_tensor(seed, name), n)
}

/// Every f32 tensor `loader` asks for in a float model of `config`, filled
/// by [`seeded_tensor`]. Same seed, same map (bit for bit); the keys are
/// exactly the recorded wants.
///
/// Errors: those of [`record_wants`]; a non-f32 want
/// ([`Error::Unsupported`] naming it: a float loader asks only for f32).
pub fn seeded_float_model<F>(config: Config, seed: u64, loader: F) -> Result<TensorMap>
where
    F: FnOnce(&Model<'_>) -> fourd_core::Result<()>,
{
    let wants = record_wants(config, Precision::F32, None, loader)?;
    let mut map = TensorMap::new();
    for w in &wants {
        if w.dtype != DType::F32 {
            return Err(Error::Unsupported {
                name: w.name.clone(),
                reason: "a float model's loader asked for a non-f32 tensor",
            });
        }
        map.insert_f32(&w.name, &w.shape, seeded_tensor(seed, &w.name, &w.shape))?;
    }
    Ok(map)
}
