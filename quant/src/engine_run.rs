//! Running the f32 engine of a float model over clips with an observer:
//! the arena buffer, the observed run, and the TAM scored on every pair of
//! the bank's tracks. A leaf module under the calibration, the
//! per-tensor models ([`crate::engine_models`]) and the sensitivity sweep,
//! which all observe the engine this way.

use fourd_core::arena::ARENA_ALIGN;
use fourd_core::config::Config;
use fourd_core::engine::{Clip, Engine, NetBackend};
use fourd_core::exec::Executor;
use fourd_core::graph::backend::{F32Backend, Observer};
use fourd_core::graph::tam::tam_score_observed;
use fourd_core::model::{Model, Precision};
use fourd_core::track::{pair_feature_len, pair_features, PairSide};

use crate::{Result, TensorMap};

/// A zeroed buffer of `bytes` usable as an arena of that many aligned bytes.
pub fn arena_buffer(bytes: usize) -> Vec<u8> {
    vec![0u8; bytes + ARENA_ALIGN]
}

/// Runs `clips` (one sequence, in order) through the f32 engine of
/// `float`, every named layer into `obs`, plus the TAM layers on all
/// ordered pairs of the bank's tracks after every step (so TAM is
/// observed even when a clip scores no pair): exactly what
/// [`calibrate_engine`](crate::calibrate_engine) observes.
pub fn observe_engine<E: Executor, O: Observer>(
    cfg: &Config,
    float: &TensorMap,
    clips: &[Clip<'_>],
    exec: &E,
    obs: &mut O,
) -> Result<()> {
    let model = Model::new(*cfg, Precision::F32, float)?;
    let mut buf = arena_buffer(Engine::<F32Backend>::arena_bytes(cfg));
    let mut engine = Engine::<F32Backend>::new(&model, &mut buf)?;
    for clip in clips {
        engine.step_observed(clip, exec, obs)?;
        observe_tam_pairs(&engine, cfg.d_model, obs)?;
    }
    Ok(())
}

/// [`observe_engine`] into a fresh observer `O`, returned.
pub fn observed<O: Observer + Default, E: Executor>(
    cfg: &Config,
    float: &TensorMap,
    clips: &[Clip<'_>],
    exec: &E,
) -> Result<O> {
    let mut obs = O::default();
    observe_engine(cfg, float, clips, exec, &mut obs)?;
    Ok(obs)
}

/// Scores every ordered pair of the bank's tracks with the TAM (IoU 1 for
/// a track with itself, else 0; time gap 1), observed by `obs`.
pub fn observe_tam_pairs<B: NetBackend, O: Observer>(
    engine: &Engine<'_, B>,
    d_model: usize,
    obs: &mut O,
) -> Result<()> {
    let tracks: Vec<(Vec<f32>, [f32; 3])> = engine
        .tracks()
        .map(|t| (t.query.to_vec(), t.centroid))
        .collect();
    let mut row = vec![0.0f32; pair_feature_len(d_model)];
    for (i, a) in tracks.iter().enumerate() {
        for (j, b) in tracks.iter().enumerate() {
            let iou = if i == j { 1.0 } else { 0.0 };
            let sides = [a, b].map(|(query, centroid)| PairSide {
                centroid: *centroid,
                query,
            });
            pair_features(sides, 1.0, iou, &mut row)?;
            tam_score_observed(&engine.network().tam, &row, obs)?;
        }
    }
    Ok(())
}
