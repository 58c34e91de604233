//! Whole-network calibration with any observer and range method, next to
//! the min / max [`calibrate_engine`](crate::calibrate_engine).

use std::collections::BTreeSet;

use fourd_core::config::Config;
use fourd_core::engine::Clip;
use fourd_core::exec::Executor;
use fourd_core::model::Precision;

use super::histogram::HistogramObserver;
use fourd_core::graph::image::IMAGE_INPUT;
use fourd_core::graph::lidar::POINTS_INPUT;
use fourd_core::graph::tam::TAM_INPUT;

use super::methods::{ranges, tensor_range, RangeMethod};
use super::CalibWarning;
pub use crate::engine_run::observe_engine;
pub use crate::engine_run::observed;
use crate::{record_wants, MinMax, Result, TensorMap};

/// The network's graph inputs: calibrated by min / max whatever the
/// method. Each packs several physical quantities into one per-tensor
/// scale (point coordinates in metres next to intensities and times; the
/// TAM pair features; normalised pixels), so a distribution-shaped method
/// clips the widest channel: entropy measured `input.points` at
/// [-9.7, 15.7] m for a [-74, 76] m scan, which no later layer recovers.
pub const GRAPH_INPUTS: [&str; 3] = [POINTS_INPUT, IMAGE_INPUT, TAM_INPUT];

/// [`ranges`] of the network's histograms by `method`, except that the
/// [`GRAPH_INPUTS`] keep their exact min / max (with their warnings).
pub fn network_ranges(
    h: &HistogramObserver,
    method: RangeMethod,
) -> Result<(MinMax, Vec<CalibWarning>)> {
    let (mut m, warnings) = ranges(h, method)?;
    for t in GRAPH_INPUTS {
        if let Some(g) = h.get(t) {
            if g.count() > 0 {
                let (lo, hi, _) = tensor_range(t, g, RangeMethod::MinMax)?;
                m.remove(t);
                m.add(t, &[lo, hi]);
            }
        }
    }
    let warnings = warnings
        .into_iter()
        .filter(|w| {
            !(matches!(w, CalibWarning::MethodFallback { .. }) && GRAPH_INPUTS.contains(&w.name()))
        })
        .collect();
    Ok((m, warnings))
}

/// Calibrates every activation of the network over `clips` by `method`:
/// the ranges as a [`MinMax`] for
/// [`quantise_engine_model`](crate::quantise_engine_model) (see
/// [`network_ranges`]: graph inputs keep min / max), and the warnings:
/// those of [`ranges`] (name order), then
/// [`CalibWarning::NeverSeen`] for each activation the int8 model needs
/// (`T.qparams`, `T` not a learned float tensor) that no clip reached
/// (ascending).
pub fn calibrate_engine_with<E: Executor>(
    cfg: &Config,
    float: &TensorMap,
    clips: &[Clip<'_>],
    exec: &E,
    method: RangeMethod,
) -> Result<(MinMax, Vec<CalibWarning>)> {
    let h: HistogramObserver = observed(cfg, float, clips, exec)?;
    let (m, mut warnings) = network_ranges(&h, method)?;
    let wants = record_wants(*cfg, Precision::Int8, None, crate::load_i8)?;
    let never: BTreeSet<&str> = wants
        .iter()
        .filter_map(|w| w.name.strip_suffix(".qparams"))
        .filter(|t| !h.contains(t) && float.get(t).is_none())
        .collect();
    warnings.extend(never.into_iter().map(|t| CalibWarning::NeverSeen {
        name: t.to_string(),
    }));
    Ok((m, warnings))
}
