//! Calibration range methods: histograms of every activation over the
//! calibration set, and the per-tensor `(lo, hi)` chosen from them by
//! min / max, percentile, entropy (KL divergence) or MSE, as a
//! [`MinMax`](crate::MinMax) that `quantise_per_tensor` /
//! `quantise_engine_model` take unchanged
//! (`QuantParams::from_range(lo, hi)`, asymmetric, widened to cover 0).
//!
//! - [`HistogramObserver`]: per tensor two one-sided 2048-bin histograms
//!   (values `>= 0`; magnitudes of values `< 0`) with power-of-two bin
//!   widths that double and merge pairwise as the range grows, so the
//!   result is exactly independent of chunk order (rule in
//!   [`histogram`]); exact min / max, counts, zeros, NaN / inf skipped and
//!   counted.
//! - [`MovingMinMax`]: ONNX Runtime's moving-average min / max
//!   (`min += c (batch_min - min)`).
//! - [`RangeMethod`] and [`ranges`]:
//!   - `MinMax`: the exact observed min / max;
//!   - `Percentile(p)`: two-sided, per side: `hi` = the `p`-th percentile
//!     of the values `>= 0`, `lo` = minus the `p`-th percentile of the
//!     magnitudes of the values `< 0` (each side clips `(100 - p) %` of its
//!     own values; for one-signed data it is the ordinary percentile;
//!     exact zeros are a point mass at 0, interpolation is within a bin);
//!   - `Entropy`: TensorRT's KL-divergence threshold (reference
//!     distribution clipped at bin `i` with the outliers folded into its
//!     last bin, versus its 128-level quantised expansion, `i` in
//!     `128..=n`, first minimum) computed on each side's histogram
//!     independently: `hi` from the positive side, `lo` from the negative
//!     one. Each side uses 128 levels, as TensorRT's symmetric int8 does
//!     per sign; the asymmetric grid has 255 steps over `[lo, hi]`, so a
//!     balanced tensor gets about 128 per side and a one-signed (ReLU)
//!     tensor's threshold is conservative (its grid is twice as fine as
//!     the 128 levels the search assumed), as with TensorRT. One
//!     deviation: exact zeros are taken out of bin 0 first (0 is exact on
//!     every grid; a ReLU spike of zeros would otherwise pin the threshold
//!     near 128 bins). Graph inputs keep min / max in
//!     [`calibrate_engine_with`] ([`GRAPH_INPUTS`]);
//!   - `Mse`: the `(lo, hi)` over bin edges minimising the expected
//!     squared rounding (`s^2 / 12` per kept non-zero value, `s = (hi -
//!     lo) / 255`) plus clipping error ([`methods::mse_range`]).
//!
//! # Degenerate tensors
//! [`tensor_range`] never divides by zero and applies, in order:
//! - no finite value seen ([`CalibWarning::Empty`]) or every value exactly
//!   0 ([`CalibWarning::AllZero`]): `(0, 0)`, which `from_range` turns into
//!   its fallback, scale 1/128 around zero point 0;
//! - one distinct value `v` ([`CalibWarning::Constant`]): `(min(v, 0),
//!   max(v, 0))` for every method (a histogram of one value has no tail to
//!   clip; `v` is then exactly on the grid);
//! - a method whose range is empty on data that is not (e.g. the 99th
//!   percentile of a tensor that is 99.9 % zeros): the min / max range and
//!   [`CalibWarning::MethodFallback`].
//!
//! NaN / infinities are skipped and reported ([`CalibWarning::NonFinite`]).
//! [`calibrate_engine_with`] adds [`CalibWarning::NeverSeen`] for the
//! int8 model's activation tensors that no clip reached (they get the same
//! 1/128 fallback in `quantise_engine_model`).

pub mod engine;
pub mod histogram;
pub mod methods;
pub mod moving;

pub use engine::{calibrate_engine_with, network_ranges, observe_engine, observed, GRAPH_INPUTS};
pub use histogram::{HistogramObserver, SideHistogram, TensorHistogram, HIST_BINS, MIN_BIN_EXP};
pub use methods::{
    entropy_threshold, method_range, mse_range, percentile_threshold, ranges, tensor_range,
    RangeMethod, ENTROPY_LEVELS,
};
pub use moving::{MovingMinMax, MovingRange, DEFAULT_AVERAGING_CONSTANT};

/// Something a calibration report should show about one tensor.
#[derive(Clone, Debug, PartialEq)]
pub enum CalibWarning {
    /// Registered but no finite value seen: fallback scale 1/128, zp 0.
    Empty {
        /// The tensor.
        name: String,
    },
    /// Every value exactly 0: fallback scale 1/128, zp 0.
    AllZero {
        /// The tensor.
        name: String,
        /// Values seen.
        count: u64,
    },
    /// One distinct non-zero value: range `[min(v, 0), max(v, 0)]`.
    Constant {
        /// The tensor.
        name: String,
        /// The value.
        value: f32,
        /// Values seen.
        count: u64,
    },
    /// NaN / infinite values were seen (skipped).
    NonFinite {
        /// The tensor.
        name: String,
        /// How many.
        count: u64,
    },
    /// The method's range was empty on non-degenerate data: min / max used.
    MethodFallback {
        /// The tensor.
        name: String,
        /// The method that failed.
        method: RangeMethod,
    },
    /// An activation of the int8 model that calibration never observed:
    /// `quantise_engine_model` gives it the 1/128 fallback.
    NeverSeen {
        /// The tensor.
        name: String,
    },
}

impl CalibWarning {
    /// The tensor it is about.
    pub fn name(&self) -> &str {
        match self {
            CalibWarning::Empty { name }
            | CalibWarning::AllZero { name, .. }
            | CalibWarning::Constant { name, .. }
            | CalibWarning::NonFinite { name, .. }
            | CalibWarning::MethodFallback { name, .. }
            | CalibWarning::NeverSeen { name } => name,
        }
    }
}
