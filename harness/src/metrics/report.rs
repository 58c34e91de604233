//! The metrics report: JSON (fractions; an undefined mean, the devkit's
//! NaN, is `null`) and a printed table (percent).

use serde_json::{json, Map, Value};

/// Declares a metrics struct whose `f64` metrics are listed once, each
/// with its JSON key, in print order. Gives the struct (the other fields
/// before and after the metrics, as written), `$keys` (the keys), `get`
/// (a metric by key) and `read_metrics` (the metrics of a JSON object,
/// `null` as NaN, the other fields at their defaults), so a metric cannot
/// be missing from one of them.
macro_rules! keyed_metrics {
    (
        $(#[$attr:meta])*
        pub struct $name:ident {
            $($(#[$head_attr:meta])* pub $head:ident: $head_ty:ty,)*
            metrics {
                $($(#[$field_attr:meta])* $field:ident = $key:literal,)*
            }
            $($(#[$tail_attr:meta])* pub $tail:ident: $tail_ty:ty,)*
        }
        $(#[$keys_attr:meta])*
        pub const $keys:ident;
    ) => {
        $(#[$keys_attr])*
        pub const $keys: [&str; [$($key),*].len()] = [$($key),*];

        $(#[$attr])*
        pub struct $name {
            $($(#[$head_attr])* pub $head: $head_ty,)*
            $($(#[$field_attr])* pub $field: f64,)*
            $($(#[$tail_attr])* pub $tail: $tail_ty,)*
        }

        impl $name {
            /// A metric by its JSON key.
            pub fn get(&self, key: &str) -> Option<f64> {
                match key {
                    $($key => Some(self.$field),)*
                    _ => None,
                }
            }

            /// The metrics of the JSON object `v` (`null` is NaN; `what`
            /// names it in errors), the other fields at their defaults.
            fn read_metrics(v: &Value, what: &str) -> Result<Self, String> {
                Ok(Self {
                    $($field: num(v, $key, what)?,)*
                    ..Self::default()
                })
            }
        }
    };
}

keyed_metrics! {
    /// One class's results.
    #[derive(Clone, Debug, Default, PartialEq)]
    pub struct ClassMetrics {
        /// Devkit class name.
        pub name: String,
        /// Thing (tracked) or stuff.
        pub thing: bool,
        metrics {
            /// PQ.
            pq = "PQ",
            /// SQ.
            sq = "SQ",
            /// RQ.
            rq = "RQ",
            /// Semantic IoU.
            iou = "IoU",
            /// PTQ (equals PQ for stuff).
            ptq = "PTQ",
            /// Soft PTQ.
            sptq = "sPTQ",
        }
        /// True positive segments.
        pub tp: u64,
        /// False positive segments.
        pub fp: u64,
        /// False negative segments.
        pub fn_: u64,
        /// ID switches.
        pub id_switches: u64,
    }
    /// The per-class metric keys of the JSON report (the fractions of
    /// `per_class`), in print order.
    pub const CLASS_KEYS;
}

keyed_metrics! {
    /// Every metric of an evaluation, as fractions (devkit NaN where a mean
    /// has no terms).
    #[derive(Clone, Debug, Default, PartialEq)]
    pub struct MetricsReport {
        /// `semantickitti` or `nuscenes`.
        pub dataset: String,
        /// Minimum points of a counted segment.
        pub min_points: usize,
        /// Frames evaluated.
        pub frames: u64,
        /// Sequences evaluated.
        pub sequences: u64,
        metrics {
            /// Panoptic quality.
            pq = "PQ",
            /// Segmentation quality.
            sq = "SQ",
            /// Recognition quality.
            rq = "RQ",
            /// PQ for things, IoU for stuff.
            pq_dagger = "PQ_dagger",
            /// Mean IoU.
            miou = "mIoU",
            /// Panoptic tracking quality.
            ptq = "PTQ",
            /// Soft PTQ.
            sptq = "sPTQ",
            /// Panoptic tracking (harmonic mean of PQ and TQ).
            pat = "PAT",
            /// Tracking quality.
            tq = "TQ",
            /// LiDAR segmentation and tracking quality.
            lstq = "LSTQ",
            /// Association score.
            s_assoc = "S_assoc",
            /// Classification score (mIoU).
            s_cls = "S_cls",
        }
        /// Per class, in class-id order.
        pub per_class: Vec<ClassMetrics>,
    }
    /// The overall metric keys of the JSON report, in print order.
    pub const METRIC_KEYS;
}

fn num(v: &Value, key: &str, what: &str) -> Result<f64, String> {
    match &v[key] {
        Value::Null => Ok(f64::NAN),
        x => x
            .as_f64()
            .ok_or_else(|| format!("{what}: {key} is not a number")),
    }
}

fn count(v: &Value, key: &str, what: &str) -> Result<u64, String> {
    v[key]
        .as_u64()
        .ok_or_else(|| format!("{what}: {key} is not a count"))
}

impl MetricsReport {
    /// The JSON object: the [`METRIC_KEYS`], `per_class` (name -> PQ, SQ,
    /// RQ, IoU, PTQ, sPTQ, TP, FP, FN, IDS), `dataset`, `min_points`,
    /// `frames`, `sequences`.
    pub fn to_json(&self) -> Value {
        let mut o = Map::new();
        for k in METRIC_KEYS {
            o.insert(k.into(), json!(self.get(k)));
        }
        let mut pc = Map::new();
        for c in &self.per_class {
            pc.insert(
                c.name.clone(),
                json!({
                    "thing": c.thing, "PQ": c.pq, "SQ": c.sq, "RQ": c.rq, "IoU": c.iou,
                    "PTQ": c.ptq, "sPTQ": c.sptq, "TP": c.tp, "FP": c.fp, "FN": c.fn_,
                    "IDS": c.id_switches,
                }),
            );
        }
        o.insert("per_class".into(), Value::Object(pc));
        o.insert("dataset".into(), json!(self.dataset));
        o.insert("min_points".into(), json!(self.min_points));
        o.insert("frames".into(), json!(self.frames));
        o.insert("sequences".into(), json!(self.sequences));
        Value::Object(o)
    }

    /// Reads [`MetricsReport::to_json`]'s object back (`null` is NaN);
    /// `what` names the source in errors. Classes come back in name order.
    pub fn from_json(v: &Value, what: &str) -> Result<Self, String> {
        let per_class = v["per_class"]
            .as_object()
            .ok_or_else(|| format!("{what}: per_class is not an object"))?
            .iter()
            .map(|(name, c)| {
                let w = format!("{what}: per_class.{name}");
                let metrics = ClassMetrics::read_metrics(c, &w)?;
                Ok(ClassMetrics {
                    name: name.clone(),
                    thing: c["thing"].as_bool().unwrap_or(false),
                    tp: count(c, "TP", &w)?,
                    fp: count(c, "FP", &w)?,
                    fn_: count(c, "FN", &w)?,
                    id_switches: count(c, "IDS", &w)?,
                    ..metrics
                })
            })
            .collect::<Result<Vec<_>, String>>()?;
        Ok(MetricsReport {
            dataset: v["dataset"]
                .as_str()
                .ok_or_else(|| format!("{what}: dataset is not a string"))?
                .to_string(),
            min_points: count(v, "min_points", what)? as usize,
            frames: count(v, "frames", what)?,
            sequences: count(v, "sequences", what)?,
            per_class,
            ..MetricsReport::read_metrics(v, what)?
        })
    }

    /// The report as a table, in percent.
    pub fn table(&self) -> String {
        let pct = |x: f64| {
            if x.is_nan() {
                "     -".to_string()
            } else {
                format!("{:6.2}", 100.0 * x)
            }
        };
        let mut s = format!(
            "{} frames in {} sequence(s), {}, min points {} (values in %)\n",
            self.frames, self.sequences, self.dataset, self.min_points
        );
        for row in METRIC_KEYS.chunks(6) {
            s += &row
                .iter()
                .map(|k| format!("{k:>10} {}", pct(self.get(k).unwrap_or(f64::NAN))))
                .collect::<String>();
            s.push('\n');
        }
        s += &format!(
            "\n{:<22}{:>7}{:>7}{:>7}{:>7}{:>7}{:>7}{:>6}{:>6}{:>6}{:>5}\n",
            "class", "PQ", "SQ", "RQ", "IoU", "PTQ", "sPTQ", "TP", "FP", "FN", "IDS"
        );
        for c in &self.per_class {
            let name = format!("{}{}", c.name, if c.thing { " *" } else { "" });
            s += &format!(
                "{name:<22}{:>7}{:>7}{:>7}{:>7}{:>7}{:>7}{:>6}{:>6}{:>6}{:>5}\n",
                pct(c.pq),
                pct(c.sq),
                pct(c.rq),
                pct(c.iou),
                pct(c.ptq),
                pct(c.sptq),
                c.tp,
                c.fp,
                c.fn_,
                c.id_switches
            );
        }
        s += "* thing class (tracked)";
        s
    }
}
