//! [`record_wants`]: the full tensor list of a network, learned from its
//! loader. The loader runs once against a recording [`TensorSource`] that
//! answers every request with valid stand-in data and logs the request.
//!
//! Answers (chosen so that loaders succeed):
//! - f32 tensors: ones (valid weight scales, LayerNorm gammas, alphas);
//! - `{tensor}.qparams`: the parameters of `tensor` from the given table or
//!   ranges when it has them, else [`DEFAULT_QPARAMS`] `[1.0, 0.0]`. With
//!   real ranges the int8 loaders pass real input scales, so the recorded
//!   [`Want::input_scale`] of every int32 bias is the one to quantise with;
//! - int8 and int32 tensors: zeros;
//! - the mixed-precision marker `{layer}.float`
//!   ([`fourd_core::model::FLOAT_MARKER`]): `[1.0]` for the layers of the
//!   keep-float set ([`record_mixed`]), none for the others. Every probe is
//!   logged as a candidate, which is how the quantiser learns which layers
//!   can be kept in f32 ([`Recorded::float_candidates`]).
//!
//! The stand-in buffers are append-only chains of `OnceCell`s that only grow
//! (a new, at least twice as long buffer when a request exceeds the longest
//! so far), so the slices handed to the loader stay borrowed from the source
//! for its whole lifetime without `unsafe` or a dependency.

use std::cell::{OnceCell, RefCell};
use std::collections::{BTreeMap, HashMap};

use fourd_core::config::Config;
use std::collections::BTreeSet;

use fourd_core::fixedpoint::QuantParams;
use fourd_core::model::{
    DType, Model, Precision, TensorData, TensorSource, TensorWant, FLOAT_MARKER,
};

use crate::error::{Error, Result};
use crate::observe::MinMax;

/// The answer to `{tensor}.qparams` when no parameters of `tensor` are known.
pub const DEFAULT_QPARAMS: [f32; 2] = [1.0, 0.0];

/// Longest tensor (elements) the recorder serves; a longer request is an
/// [`Error::Unsupported`] naming it (it would not fit a model anyway).
pub const MAX_RECORDED_ELEMENTS: usize = 1 << 30;

/// An owned [`TensorWant`]: what a loader asked for.
#[derive(Clone, Debug, PartialEq)]
pub struct Want {
    /// The dotted tensor name.
    pub name: String,
    /// Element type.
    pub dtype: DType,
    /// Shape (row-major).
    pub shape: Vec<usize>,
    /// int32 biases: the input scale the loader passed.
    pub input_scale: Option<f32>,
}

impl Want {
    fn from_want(w: &TensorWant<'_>) -> Self {
        Want {
            name: w.name.to_string(),
            dtype: w.dtype,
            shape: w.shape.to_vec(),
            input_scale: w.input_scale,
        }
    }

    fn same_as(&self, w: &TensorWant<'_>) -> bool {
        self.dtype == w.dtype
            && self.shape == w.shape
            && self.input_scale.map(f32::to_bits) == w.input_scale.map(f32::to_bits)
    }

    /// The borrowed [`TensorWant`] (to replay a request against another
    /// source, e.g. when writing a blob in request order).
    pub fn as_want(&self) -> TensorWant<'_> {
        TensorWant {
            name: &self.name,
            dtype: self.dtype,
            shape: &self.shape,
            input_scale: self.input_scale,
        }
    }

    /// Element count of the shape (saturating).
    pub fn len(&self) -> usize {
        self.shape.iter().fold(1usize, |a, &d| a.saturating_mul(d))
    }

    /// Whether the shape has no elements.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

/// A grow-only pool of buffers filled with one value: `get(n)` returns the
/// first `n` values of a buffer at least `n` long, borrowed for the pool's
/// lifetime.
struct Pool<T: Copy> {
    fill: T,
    head: OnceCell<Box<Link<T>>>,
}

struct Link<T> {
    buf: Box<[T]>,
    next: OnceCell<Box<Link<T>>>,
}

impl<T: Copy> Pool<T> {
    fn new(fill: T) -> Self {
        Pool {
            fill,
            head: OnceCell::new(),
        }
    }

    fn get(&self, len: usize) -> &[T] {
        let mut cell = &self.head;
        let mut longest = 0usize;
        while let Some(link) = cell.get() {
            if let Some(s) = link.buf.get(..len) {
                return s;
            }
            longest = link.buf.len();
            cell = &link.next;
        }
        let cap = len.max(longest.saturating_mul(2)).max(256);
        let link = cell.get_or_init(|| {
            Box::new(Link {
                buf: vec![self.fill; cap].into_boxed_slice(),
                next: OnceCell::new(),
            })
        });
        link.buf.get(..len).unwrap_or(&[])
    }
}

#[derive(Default)]
struct Log {
    wants: Vec<Want>,
    index: HashMap<String, usize>,
    candidates: Vec<String>,
    problem: Option<Error>,
}

/// The marker's value.
const FLOAT_ON: [f32; 1] = [1.0];

/// The recording source.
struct Recorder {
    ones: Pool<f32>,
    zeros_i8: Pool<i8>,
    zeros_i32: Pool<i32>,
    qparams: HashMap<String, [f32; 2]>,
    keep_float: BTreeSet<String>,
    log: RefCell<Log>,
}

impl Recorder {
    fn new(qparams: &BTreeMap<String, QuantParams>, keep_float: &BTreeSet<String>) -> Self {
        Recorder {
            keep_float: keep_float.clone(),
            ones: Pool::new(1.0),
            zeros_i8: Pool::new(0),
            zeros_i32: Pool::new(0),
            qparams: qparams
                .iter()
                .map(|(k, p)| (format!("{k}.qparams"), [p.scale, p.zero_point as f32]))
                .collect(),
            log: RefCell::new(Log::default()),
        }
    }

    fn log(&self, want: &TensorWant<'_>) {
        let mut log = self.log.borrow_mut();
        let log = &mut *log;
        if log.problem.is_none() && want.len() > MAX_RECORDED_ELEMENTS {
            log.problem = Some(Error::Unsupported {
                name: want.name.to_string(),
                reason: "more elements than MAX_RECORDED_ELEMENTS",
            });
        }
        match log.index.get(want.name) {
            Some(&i) => {
                let same = log.wants.get(i).is_some_and(|w| w.same_as(want));
                if !same && log.problem.is_none() {
                    log.problem = Some(Error::ConflictingWant {
                        name: want.name.to_string(),
                    });
                }
            }
            None => {
                log.index.insert(want.name.to_string(), log.wants.len());
                log.wants.push(Want::from_want(want));
            }
        }
    }
}

impl TensorSource for Recorder {
    fn tensor(&self, want: &TensorWant<'_>) -> Option<TensorData<'_>> {
        if let Some(layer) = marker_layer(want.name) {
            let keep = self.keep_float.contains(layer);
            let mut log = self.log.borrow_mut();
            if !log.candidates.iter().any(|c| c == layer) {
                log.candidates.push(layer.to_string());
            }
            drop(log);
            if !keep {
                return None;
            }
            self.log(want);
            return Some(TensorData::F32(&FLOAT_ON));
        }
        self.log(want);
        let n = want.len();
        if n > MAX_RECORDED_ELEMENTS {
            return None;
        }
        Some(match want.dtype {
            DType::F32 => match self.qparams.get(want.name) {
                Some(p) => TensorData::F32(p),
                None if want.name.ends_with(".qparams") => TensorData::F32(&DEFAULT_QPARAMS),
                None => TensorData::F32(self.ones.get(n)),
            },
            DType::I8 => TensorData::I8(self.zeros_i8.get(n)),
            DType::I32 => TensorData::I32(self.zeros_i32.get(n)),
        })
    }
}

/// The layer of a mixed-precision marker name `{layer}.float`.
pub fn marker_layer(name: &str) -> Option<&str> {
    name.strip_suffix(FLOAT_MARKER)?.strip_suffix('.')
}

/// What a recorded load asked for.
#[derive(Clone, Debug, Default)]
pub struct Recorded {
    /// Every tensor, in first-request order, each name once.
    pub wants: Vec<Want>,
    /// Every layer the loader can keep in f32 (it probed the layer's
    /// marker), in load order.
    pub float_candidates: Vec<String>,
}

/// [`record_wants_with`] for a mixed-precision int8 model: the layers of
/// `keep_float` are answered as kept in f32 (so their float tensors are
/// recorded instead of the int8 ones). Also returns the candidates. A
/// name in `keep_float` that is no candidate is [`Error::Unsupported`].
pub fn record_mixed<F>(
    config: Config,
    precision: Precision,
    qparams: &BTreeMap<String, QuantParams>,
    keep_float: &BTreeSet<String>,
    loader: F,
) -> Result<Recorded>
where
    F: FnOnce(&Model<'_>) -> fourd_core::Result<()>,
{
    let rec = Recorder::new(qparams, keep_float);
    let model = Model::new(config, precision, &rec)?;
    let run = loader(&model);
    let log = rec.log.into_inner();
    if let Some(e) = log.problem {
        return Err(e);
    }
    run?;
    if let Some(bad) = keep_float.iter().find(|k| !log.candidates.contains(k)) {
        return Err(Error::Unsupported {
            name: bad.clone(),
            reason: "not a layer that can be kept in f32 (linear, conv2d, sparse conv, attention)",
        });
    }
    Ok(Recorded {
        wants: log.wants,
        float_candidates: log.candidates,
    })
}

/// Runs `loader` once on a model of `config` and `precision` over a
/// recording source and returns every tensor it asked for, in first-request
/// order, each name once. `{tensor}.qparams` is answered from `ranges`
/// ([`MinMax::table`]: every observed tensor) when given, else (and for
/// tensors `ranges` never saw) with [`DEFAULT_QPARAMS`].
///
/// Errors: the loader's own error ([`Error::Core`]); a name asked for twice
/// with another dtype, shape or input scale ([`Error::ConflictingWant`]);
/// an oversized request ([`Error::Unsupported`]).
pub fn record_wants<F>(
    config: Config,
    precision: Precision,
    ranges: Option<&MinMax>,
    loader: F,
) -> Result<Vec<Want>>
where
    F: FnOnce(&Model<'_>) -> fourd_core::Result<()>,
{
    let table = ranges.map(MinMax::table).unwrap_or_default();
    record_wants_with(config, precision, &table, loader)
}

/// [`record_wants`] with `{tensor}.qparams` answered from `qparams`
/// (keyed by `tensor`, without the `.qparams` suffix); tensors it lacks get
/// [`DEFAULT_QPARAMS`].
pub fn record_wants_with<F>(
    config: Config,
    precision: Precision,
    qparams: &BTreeMap<String, QuantParams>,
    loader: F,
) -> Result<Vec<Want>>
where
    F: FnOnce(&Model<'_>) -> fourd_core::Result<()>,
{
    Ok(record_mixed(config, precision, qparams, &BTreeSet::new(), loader)?.wants)
}
