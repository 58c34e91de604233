//! The f32 reference and the int8 engine side by side: both run the same
//! clips in two threads and every named layer is compared as it is
//! produced (nothing but two layers is held), giving per layer SQNR and
//! cosine of int8 vs float (the error accumulated from the model input).

use fourd_core::config::Config;
use fourd_core::engine::{Clip, Engine, NetBackend, StepOutput};
use fourd_core::exec::Sequential;
use fourd_core::graph::backend::{F32Backend, I8Backend, Observer, TensorView};
use fourd_core::model::{Model, Precision};
use fourd_core::track::Association;
use fourd_quant::TensorMap;

/// Owned copy of one step's per-point outputs.
#[derive(Clone, Debug, PartialEq)]
pub struct Out {
    /// Class per input point.
    pub class: Vec<u16>,
    /// Track id per input point.
    pub id: Vec<u32>,
    /// Confidence bits per input point.
    pub conf_bits: Vec<u32>,
    /// Kept points per scan.
    pub kept: [usize; 2],
    /// Dropped points.
    pub dropped: usize,
}

impl Out {
    /// Copies a step's outputs.
    pub fn of(o: &StepOutput<'_>) -> Self {
        Out {
            class: o.class.to_vec(),
            id: o.track_id.to_vec(),
            conf_bits: o.confidence.iter().map(|c| c.to_bits()).collect(),
            kept: o.points.kept,
            dropped: o.points.dropped(),
        }
    }
}

/// int8 vs f32 error of one layer output of one step.
#[derive(Clone, Debug)]
pub struct LayerStat {
    /// Layer name.
    pub name: String,
    /// Elements.
    pub len: usize,
    /// Energy of the float layer (sum of squares).
    pub energy: f64,
    /// Energy of the difference.
    pub noise: f64,
    /// Dot product of the two.
    pub dot: f64,
    /// Energy of the int8 layer.
    pub energy_q: f64,
    /// SQNR in dB (infinite when equal).
    pub sqnr_db: f64,
}

impl LayerStat {
    /// Cosine similarity of int8 and float (1 when both are zero).
    pub fn cosine(&self) -> f64 {
        let d = (self.energy * self.energy_q).sqrt();
        if d == 0.0 {
            1.0
        } else {
            self.dot / d
        }
    }
}

/// SQNR in dB from signal and noise energies.
pub fn sqnr_from(energy: f64, noise: f64) -> f64 {
    if noise == 0.0 {
        f64::INFINITY
    } else {
        10.0 * (energy / noise).log10()
    }
}

enum Msg {
    Layer(String, Vec<f32>),
    End(Out),
    Failed(String),
}

struct Forward {
    tx: std::sync::mpsc::SyncSender<Msg>,
}

impl Observer for Forward {
    fn observe(&mut self, name: &str, t: TensorView<'_>) {
        // TAM rows depend on each path's own tracklets: not comparable.
        if name.starts_with("tam.") {
            return;
        }
        let v = (0..t.len())
            .map(|i| t.real(i).unwrap_or(f32::NAN))
            .collect();
        let _ = self.tx.send(Msg::Layer(name.to_string(), v));
    }
}

fn drive<B: NetBackend>(
    cfg: &Config,
    tensors: &TensorMap,
    clips: &[Clip<'_>],
    parts: usize,
    association: Association,
    tx: std::sync::mpsc::SyncSender<Msg>,
) {
    let precision = if B::PRECISION == Precision::Int8 {
        Precision::Int8
    } else {
        Precision::F32
    };
    let run = || -> fourd_core::Result<()> {
        let model = Model::new(*cfg, precision, tensors)?;
        let mut buf = vec![0u8; Engine::<B>::arena_bytes_for(cfg, parts) + 64];
        let mut engine = Engine::<B>::with_parts(&model, &mut buf, parts)?;
        engine.set_association(association);
        let exec = Sequential(parts);
        let mut obs = Forward { tx: tx.clone() };
        for clip in clips {
            let o = engine.step_observed(clip, &exec, &mut obs)?;
            let _ = tx.send(Msg::End(Out::of(&o)));
        }
        Ok(())
    };
    if let Err(e) = run() {
        let _ = tx.send(Msg::Failed(e.to_string()));
    }
}

/// Runs `clips` through the f32 engine of `float` and the int8 engine of
/// `int8` side by side, returning both outputs and every layer's error per
/// step. Panics if the two paths observe different layer sequences or an
/// engine fails (callers pass models that load).
pub fn lockstep_tensors(
    cfg: &Config,
    float: &TensorMap,
    int8: &TensorMap,
    clips: &[Clip<'_>],
    parts: usize,
) -> (Vec<Out>, Vec<Out>, Vec<Vec<LayerStat>>) {
    lockstep_tensors_with(cfg, float, int8, clips, parts, Association::Learned)
}

/// [`lockstep_tensors`] with both engines associating tracklets by
/// `association`.
pub fn lockstep_tensors_with(
    cfg: &Config,
    float: &TensorMap,
    int8: &TensorMap,
    clips: &[Clip<'_>],
    parts: usize,
    association: Association,
) -> (Vec<Out>, Vec<Out>, Vec<Vec<LayerStat>>) {
    let (tf, rf) = std::sync::mpsc::sync_channel::<Msg>(1);
    let (tq, rq) = std::sync::mpsc::sync_channel::<Msg>(1);
    let cfg = *cfg;
    std::thread::scope(|s| {
        s.spawn(move || drive::<F32Backend>(&cfg, float, clips, parts, association, tf));
        s.spawn(move || drive::<I8Backend>(&cfg, int8, clips, parts, association, tq));
        let (mut fo, mut qo, mut stats) = (Vec::new(), Vec::new(), Vec::new());
        let mut step = Vec::new();
        while fo.len() < clips.len() {
            match (rf.recv(), rq.recv()) {
                (Ok(Msg::Layer(a, x)), Ok(Msg::Layer(b, y))) => {
                    assert_eq!(a, b, "the two paths observe the same layers in order");
                    assert_eq!(x.len(), y.len(), "{a}: lengths");
                    let (mut e, mut n, mut d, mut eq) = (0.0, 0.0, 0.0, 0.0);
                    for (&u, &v) in x.iter().zip(&y) {
                        let (u, v) = (u as f64, v as f64);
                        e += u * u;
                        n += (u - v) * (u - v);
                        d += u * v;
                        eq += v * v;
                    }
                    step.push(LayerStat {
                        len: x.len(),
                        energy: e,
                        noise: n,
                        dot: d,
                        energy_q: eq,
                        sqnr_db: sqnr_from(e, n),
                        name: a,
                    });
                }
                (Ok(Msg::End(a)), Ok(Msg::End(b))) => {
                    fo.push(a);
                    qo.push(b);
                    stats.push(std::mem::take(&mut step));
                }
                (Ok(Msg::Failed(e)), _) | (_, Ok(Msg::Failed(e))) => panic!("engine failed: {e}"),
                _ => panic!("the two paths observe different layer sequences"),
            }
        }
        (fo, qo, stats)
    })
}
