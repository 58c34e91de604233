//! The whole network's models for the engine: the seeded float model, its
//! min/max calibration over clips through the engine's observer hook, and
//! the per-tensor int8 model, all from the engine's own loader
//! ([`fourd_core::engine::load_network`]), so the tensor lists cannot drift
//! from the graph.

use fourd_core::arena::Arena;
use fourd_core::config::Config;
use fourd_core::engine::{load_network, network_load_bytes, Clip};
use fourd_core::exec::Executor;
use fourd_core::graph::backend::{F32Backend, I8Backend, Observer};
use fourd_core::model::{Model, Precision};

use std::collections::{BTreeMap, BTreeSet};

pub use crate::engine_run::arena_buffer;
use crate::engine_run::observed;
use crate::quantise::quantise_mixed;
use crate::recorder::record_mixed;
use crate::{seeded_float_model, MinMax, Result, TensorMap};

/// The engine's float loader ([`load_network`] on the f32 backend into a
/// scratch arena): the loader whose requests define the float model's
/// tensor list (used by [`seeded_engine_model`], `record_wants` and
/// `check_float_model`).
pub fn load_f32(m: &Model<'_>) -> fourd_core::Result<()> {
    let mut buf = arena_buffer(network_load_bytes(m.config(), false));
    let mut a = Arena::new(&mut buf);
    load_network::<F32Backend>(m, &mut a).map(|_| ())
}

/// The engine's int8 loader ([`load_network`] on the int8 backend into a
/// scratch arena): the loader whose requests define the int8 model's
/// tensor list.
pub fn load_i8(m: &Model<'_>) -> fourd_core::Result<()> {
    let mut buf = arena_buffer(network_load_bytes(m.config(), true));
    let mut a = Arena::new(&mut buf);
    load_network::<I8Backend>(m, &mut a).map(|_| ())
}

/// The seeded float model of the whole network for `cfg`.
pub fn seeded_engine_model(cfg: &Config, seed: u64) -> Result<TensorMap> {
    seeded_float_model(*cfg, seed, load_f32)
}

/// Min/max ranges of every named layer over `clips` (one sequence, in
/// order) run through the f32 engine of `float`, plus the TAM layers on
/// pairs of the bank's tracks after every step (so TAM is calibrated even
/// when a clip scores no pair).
pub fn calibrate_engine<E: Executor>(
    cfg: &Config,
    float: &TensorMap,
    clips: &[Clip<'_>],
    exec: &E,
) -> Result<MinMax> {
    observed(cfg, float, clips, exec)
}

/// The per-tensor int8 model of `float` at `ranges`, and the tensors whose
/// range was never observed (for example every image layer when the
/// calibration clips have no RGB camera): they get the documented
/// fallback of [`fourd_core::fixedpoint::QuantParams::from_range`] on an empty
/// range (scale 1/128 around 0), and are listed so a report can warn.
pub fn quantise_engine_model(
    cfg: &Config,
    float: &TensorMap,
    ranges: &MinMax,
) -> Result<(TensorMap, Vec<String>)> {
    quantise_engine_mixed(cfg, float, ranges, &BTreeSet::new())
}

/// Every layer of the network that can be kept in f32 inside the int8
/// model (linear, conv2d, sparse conv and attention layers), in load order.
pub fn float_candidates(cfg: &Config) -> Result<Vec<String>> {
    let r = record_mixed(
        *cfg,
        Precision::Int8,
        &BTreeMap::new(),
        &BTreeSet::new(),
        load_i8,
    )?;
    Ok(r.float_candidates)
}

/// [`quantise_engine_model`] with the layers of `keep_float` kept in f32
/// (mixed precision, see [`fourd_core::kernels::dq`]).
pub fn quantise_engine_mixed(
    cfg: &Config,
    float: &TensorMap,
    ranges: &MinMax,
    keep_float: &BTreeSet<String>,
) -> Result<(TensorMap, Vec<String>)> {
    let wants = record_mixed(*cfg, Precision::Int8, &BTreeMap::new(), keep_float, load_i8)?.wants;
    let mut filled = MinMax::default();
    filled.merge(ranges);
    let mut fallback = Vec::new();
    for w in &wants {
        if let Some(t) = w.name.strip_suffix(".qparams") {
            if !filled.contains(t) && float.get(t).is_none() {
                filled.add(t, &[0.0]);
                fallback.push(t.to_string());
            }
        }
    }
    Ok((
        quantise_mixed(*cfg, float, &filled, keep_float, load_i8)?,
        fallback,
    ))
}

/// Observer adaptor that forwards to two observers.
pub struct Both<'a, A: Observer, B: Observer>(pub &'a mut A, pub &'a mut B);

impl<A: Observer, B: Observer> Observer for Both<'_, A, B> {
    fn observe(&mut self, name: &str, t: fourd_core::graph::backend::TensorView<'_>) {
        self.0.observe(name, t);
        self.1.observe(name, t);
    }
}
