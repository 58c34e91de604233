//! The comparison report: JSON (the shape `fourd eval` writes and `fourd
//! demo --json` prints) and the printed comparison table.

use fourd_core::config::Config;
use serde_json::{json, Map, Value};

use crate::metrics::{
    dataset_name, ClassMetrics, IdKeeping, MetricsReport, CLASS_KEYS, METRIC_KEYS,
};

/// One layer's int8-vs-float error over all clips (energies summed over
/// the clips before the ratio, as `fourd calibrate` reports it).
#[derive(Clone, Debug, PartialEq)]
pub struct LayerRow {
    /// Layer name.
    pub name: String,
    /// Elements observed over all clips.
    pub elements: usize,
    /// SQNR in dB (infinite when int8 equals float exactly).
    pub sqnr_db: f64,
    /// Cosine similarity of int8 and float.
    pub cosine: f64,
}

/// Point counts of one frame's clip.
#[derive(Clone, Debug, PartialEq)]
pub struct FrameRow {
    /// Frame index (also the `.label` file name).
    pub index: usize,
    /// Points of the current scan (one prediction each).
    pub points: usize,
    /// Points of the previous scan in the clip (0 on the first frame).
    pub previous_points: usize,
    /// Points kept by the float engine `[current, previous]`.
    pub kept: [usize; 2],
    /// Points dropped (non-finite or out of range), both scans.
    pub dropped: usize,
    /// Fraction of the current scan's points whose int8 class equals the
    /// float class.
    pub class_agreement: f64,
}

/// Both engines' predictions against the sequence's ground truth.
#[derive(Clone, Debug)]
pub struct TruthMetrics {
    /// Float predictions vs ground truth.
    pub float: MetricsReport,
    /// Int8 predictions vs ground truth.
    pub int8: MetricsReport,
    /// Ids kept from frame to frame (`[float, int8]`, [`crate::metrics::id_keeping()`]
    /// at the evaluator's minimum points).
    pub ids_kept: [IdKeeping; 2],
}

/// Everything one f32-vs-int8 comparison measured.
#[derive(Clone, Debug)]
pub struct EvalReport {
    /// The config both engines ran.
    pub config: Config,
    /// What data ran ([`super::Sequence::source`]).
    pub source: String,
    /// Where the two models came from.
    pub model: String,
    /// Tracklet association of both engines: "tam" or "iou" (see
    /// [`crate::options::association_name`]).
    pub association: &'static str,
    /// Threads of the timed runs (`fourd_threads::ThreadPool`) and executor parts.
    pub threads: usize,
    /// Notes: thinning, missing ground truth, ...
    pub notes: Vec<String>,
    /// Per frame.
    pub frames: Vec<FrameRow>,
    /// Both engines vs ground truth (`None` without ground truth).
    pub truth: Option<TruthMetrics>,
    /// Int8 predictions vs the float ones taken as ground truth.
    pub agreement: MetricsReport,
    /// Per layer, in the order the engines produce them.
    pub layers: Vec<LayerRow>,
    /// Float step latency per clip, milliseconds.
    pub latency_float_ms: Vec<f64>,
    /// Int8 step latency per clip, milliseconds.
    pub latency_int8_ms: Vec<f64>,
    /// Float engine arena bytes (`Engine::arena_bytes_for(cfg, threads)`).
    pub arena_float: usize,
    /// Int8 engine arena bytes.
    pub arena_int8: usize,
    /// Whether the lockstep comparison's outputs equal the timed runs'
    /// (the same engines on the same clips must give the same bits);
    /// `None` when no lockstep run was asked for.
    pub repeat_identical: Option<bool>,
    /// Wall time of each stage, seconds, in order.
    pub stages: Vec<(String, f64)>,
}

/// The mean of `v` (NaN for none).
pub fn mean(v: &[f64]) -> f64 {
    v.iter().sum::<f64>() / v.len() as f64
}

/// `b - a`, NaN when either is NaN (serialised as `null`).
fn diff(a: f64, b: f64) -> f64 {
    b - a
}

/// A finite number, or `null`.
fn num(x: f64) -> Value {
    if x.is_finite() {
        json!(x)
    } else {
        Value::Null
    }
}

fn latency_json(v: &[f64]) -> Value {
    json!({ "per_clip": v, "mean": num(mean(v)) })
}

impl EvalReport {
    /// The int8-minus-float drop per metric key and per class (`None`
    /// without ground truth).
    pub fn drop_json(&self) -> Option<Value> {
        let TruthMetrics {
            float: f, int8: q, ..
        } = self.truth.as_ref()?;
        let mut o = Map::new();
        for k in METRIC_KEYS {
            let (a, b) = (f.get(k).unwrap_or(f64::NAN), q.get(k).unwrap_or(f64::NAN));
            o.insert(k.into(), num(diff(a, b)));
        }
        let mut pc = Map::new();
        for (a, b) in f.per_class.iter().zip(&q.per_class) {
            let row: Map<String, Value> = CLASS_KEYS
                .iter()
                .map(|k| {
                    let (x, y) = (a.get(k).unwrap_or(f64::NAN), b.get(k).unwrap_or(f64::NAN));
                    (k.to_string(), num(diff(x, y)))
                })
                .collect();
            pc.insert(a.name.clone(), Value::Object(row));
        }
        o.insert("per_class".into(), Value::Object(pc));
        Some(Value::Object(o))
    }

    /// The JSON object (see the module docs of [`super`] for the keys).
    pub fn to_json(&self) -> Value {
        let c = &self.config;
        let (w, h) = c.capacities.max_image;
        let frames: Vec<Value> = self
            .frames
            .iter()
            .map(|f| {
                json!({
                    "index": f.index, "points": f.points, "previous_points": f.previous_points,
                    "kept": f.kept, "dropped": f.dropped, "class_agreement": num(f.class_agreement),
                })
            })
            .collect();
        let layers: Vec<Value> = self
            .layers
            .iter()
            .map(|l| {
                json!({
                    "name": l.name, "elements": l.elements,
                    "sqnr_db": num(l.sqnr_db), "cosine": num(l.cosine),
                })
            })
            .collect();
        let json = |m: Option<&MetricsReport>| m.map_or(Value::Null, MetricsReport::to_json);
        let truth = self.truth.as_ref();
        json!({
            "config": {
                "name": c.name, "classes": dataset_name(c.classes), "d_model": c.d_model,
                "queries": c.queries, "max_points": c.capacities.max_points,
                "max_cameras": c.capacities.max_cameras, "image": [w, h],
            },
            "source": self.source,
            "model": self.model,
            "association": self.association,
            "threads": self.threads,
            "notes": self.notes,
            "frames": self.frames.len(),
            "per_frame": frames,
            "ground_truth": self.truth.is_some(),
            "metrics": {
                "float": json(truth.map(|t| &t.float)),
                "int8": json(truth.map(|t| &t.int8)),
                "agreement": self.agreement.to_json(),
            },
            "drop": self.drop_json().unwrap_or(Value::Null),
            "ids_kept": truth.map_or(Value::Null, |t| {
                let k = t.ids_kept;
                let one = |k: IdKeeping| json!({
                    "kept": k.kept, "pairs": k.pairs, "fraction": num(k.fraction().unwrap_or(f64::NAN)),
                });
                json!({"float": one(k[0]), "int8": one(k[1])})
            }),
            "layers": layers,
            "layers_note": "int8 engine vs f32 engine on the same clips, error accumulated from \
                the model input, energies summed over all clips; sqnr_db null: identical outputs \
                (no noise); TAM layers are not compared (each path scores its own tracklets)",
            "latency_ms": {
                "float": latency_json(&self.latency_float_ms),
                "int8": latency_json(&self.latency_int8_ms),
                "how": format!(
                    "Engine::step wall time per clip (std::time::Instant), separate runs of \
                     each engine one after the other, a persistent pool of {} threads, no observer",
                    self.threads
                ),
            },
            "arena_bytes": {
                "float": self.arena_float, "int8": self.arena_int8, "parts": self.threads,
            },
            "repeat_identical": self.repeat_identical,
            "stages_s": self.stages.iter().map(|(n, s)| json!({"stage": n, "seconds": s}))
                .collect::<Vec<_>>(),
        })
    }

    /// The printed comparison: metrics (float, int8, drop, agreement),
    /// per class IoU and PQ, the worst layers, latency and memory.
    pub fn table(&self) -> String {
        let pct = |x: Option<f64>| match x {
            Some(x) if x.is_finite() => format!("{:>8.2}", 100.0 * x),
            _ => format!("{:>8}", "-"),
        };
        let float = self.truth.as_ref().map(|t| &t.float);
        let int8 = self.truth.as_ref().map(|t| &t.int8);
        let get = |m: Option<&MetricsReport>, k: &str| m.and_then(|m| m.get(k));
        let mut s = format!(
            "{} | config {} | {} frames | model: {}\n",
            self.source,
            self.config.name,
            self.frames.len(),
            self.model
        );
        for n in &self.notes {
            s += &format!("note: {n}\n");
        }
        s += &format!(
            "\n{:<10}{:>8}{:>8}{:>8}{:>8}   (values in %; agree = int8 vs float as ground truth)\n",
            "metric", "float", "int8", "drop", "agree"
        );
        for k in METRIC_KEYS {
            let (f, q) = (get(float, k), get(int8, k));
            let d = f.zip(q).map(|(a, b)| diff(a, b));
            s += &format!(
                "{k:<10}{}{}{}{}\n",
                pct(f),
                pct(q),
                pct(d),
                pct(self.agreement.get(k))
            );
        }
        s += &format!(
            "\n{:<22}{:>8}{:>8}{:>8}{:>8}{:>8}{:>8}{:>10}\n",
            "class", "IoU f32", "int8", "drop", "PQ f32", "int8", "drop", "agree IoU"
        );
        for (i, a) in self.agreement.per_class.iter().enumerate() {
            let f = float.and_then(|m| m.per_class.get(i));
            let q = int8.and_then(|m| m.per_class.get(i));
            let cell = |m: Option<&ClassMetrics>, k: &str| m.and_then(|c| c.get(k));
            let d = |k: &str| cell(f, k).zip(cell(q, k)).map(|(x, y)| diff(x, y));
            s += &format!(
                "{:<22}{}{}{}{}{}{}  {}\n",
                format!("{}{}", a.name, if a.thing { " *" } else { "" }),
                pct(cell(f, "IoU")),
                pct(cell(q, "IoU")),
                pct(d("IoU")),
                pct(cell(f, "PQ")),
                pct(cell(q, "PQ")),
                pct(d("PQ")),
                pct(Some(a.iou))
            );
        }
        s += "* thing class (tracked)\n";
        if let Some(k) = self.truth.as_ref().map(|t| t.ids_kept) {
            let one = |k: IdKeeping| {
                let f = k
                    .fraction()
                    .map_or("-".to_string(), |f| format!("{:.1} %", 100.0 * f));
                format!("{f} ({} of {})", k.kept, k.pairs)
            };
            s += &format!(
                "\nids kept ({} association; matched instances, consecutive frames): f32 {}, int8 {}\n",
                self.association,
                one(k[0]),
                one(k[1])
            );
        }
        let mut worst: Vec<&LayerRow> = self.layers.iter().collect();
        worst.sort_by(|a, b| a.sqnr_db.total_cmp(&b.sqnr_db));
        if self.repeat_identical.is_none() {
            s += "\nper-layer comparison not run (--no-layers)\n";
        } else {
            s += &format!(
                "\n{} layers compared; lowest SQNR (int8 vs f32, accumulated):\n",
                self.layers.len()
            );
        }
        for l in worst.iter().take(8) {
            s += &format!(
                "  {:<48}{:>8.1} dB  cosine {:.4}\n",
                l.name, l.sqnr_db, l.cosine
            );
        }
        s += &format!(
            "\nlatency per clip (mean, {} threads): f32 {:.1} ms, int8 {:.1} ms\n",
            self.threads,
            mean(&self.latency_float_ms),
            mean(&self.latency_int8_ms)
        );
        s += &format!(
            "arena: f32 {:.1} MB, int8 {:.1} MB\n",
            self.arena_float as f64 / 1e6,
            self.arena_int8 as f64 / 1e6
        );
        if self.repeat_identical == Some(false) {
            s += "WARNING: the lockstep run's outputs differ from the timed runs' (same engines, \
                  same clips): nondeterminism\n";
        }
        s
    }
}
