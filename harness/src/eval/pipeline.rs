//! The comparison itself: timed runs of each engine, the lockstep run for
//! per-layer error, predictions as packed labels, and the metrics.

use std::time::Instant;

use fourd_core::config::{ClassSet, Config};
use fourd_core::engine::{Engine, NetBackend};
use fourd_core::graph::backend::{F32Backend, I8Backend};
use fourd_core::kernels::panoptic::PANOPTIC_VOID;
use fourd_core::model::Model;
use fourd_core::track::Association;
use fourd_quant::TensorMap;

use super::report::{EvalReport, FrameRow, LayerRow, TruthMetrics};
use super::Sequence;
use crate::clips::{camera_inputs, CalibData};
use crate::compare::{lockstep_tensors_with, sqnr_from, LayerStat, Out};
use crate::metrics::{classes, Evaluator, MetricsReport};
use crate::options::{association_name, bar, check_threads};
use fourd_threads::ThreadPool;

/// A comparison's report and the per-frame predictions (packed labels of
/// the current scan's points, in the file encoding of the config's class
/// set).
#[derive(Clone, Debug)]
pub struct EvalRun {
    /// The report.
    pub report: EvalReport,
    /// Float predictions per frame.
    pub float_labels: Vec<Vec<u32>>,
    /// Int8 predictions per frame.
    pub int8_labels: Vec<Vec<u32>>,
}

/// The packed labels of one scan's outputs: model class `c` is devkit id
/// `c + 1` written in `set`'s file encoding ([`classes::file_label`]),
/// void (`PANOPTIC_VOID`) is id 0; the instance is the track id (0 for
/// stuff and void). Errors for a class outside the set or a track id
/// beyond the 16 bits of the `.label` format.
pub fn to_labels(set: ClassSet, class: &[u16], track: &[u32]) -> Result<Vec<u32>, String> {
    class
        .iter()
        .zip(track)
        .enumerate()
        .map(|(i, (&c, &t))| {
            let id = if c == PANOPTIC_VOID {
                0
            } else {
                c.saturating_add(1)
            };
            let inst = u16::try_from(t).map_err(|_| {
                format!(
                    "point {i}: track id {t} does not fit the 16 instance bits of a .label file \
                     (evaluate shorter sequences)"
                )
            })?;
            classes::file_label(set, id, inst)
                .ok_or_else(|| format!("point {i}: model class {c} is not a class of the set"))
        })
        .collect()
}

/// Runs the engine `B` over `clips` one after the other with
/// a `ThreadPool` of `threads` (started before the first step), timing each step; returns the outputs and the
/// milliseconds per clip.
fn timed<B: NetBackend>(
    cfg: &Config,
    tensors: &TensorMap,
    clips: &[fourd_core::engine::Clip<'_>],
    threads: usize,
    association: Association,
    show: bool,
) -> Result<(Vec<Out>, Vec<f64>), String> {
    let what = if B::PRECISION == fourd_core::model::Precision::Int8 {
        "int8"
    } else {
        "f32"
    };
    let fail = |e: fourd_core::Error| format!("the {what} engine ({} config): {e}", cfg.name);
    let model = Model::new(*cfg, B::PRECISION, tensors).map_err(fail)?;
    let mut buf =
        fourd_quant::engine_models::arena_buffer(Engine::<B>::arena_bytes_for(cfg, threads));
    let mut engine = Engine::<B>::with_parts(&model, &mut buf, threads).map_err(fail)?;
    engine.set_association(association);
    let exec = ThreadPool::new(threads).map_err(|e| e.to_string())?;
    let pb = bar(clips.len(), &format!("{what} engine (timed)"), show);
    let (mut outs, mut ms) = (Vec::new(), Vec::new());
    for (k, clip) in clips.iter().enumerate() {
        let t0 = Instant::now();
        let o = engine
            .step(clip, &exec)
            .map_err(|e| format!("frame {k}: {}", fail(e)))?;
        ms.push(t0.elapsed().as_secs_f64() * 1e3);
        outs.push(Out::of(&o));
        pb.inc(1);
    }
    pb.finish_and_clear();
    Ok((outs, ms))
}

/// Per layer over all clips: energies summed, then SQNR and cosine.
pub fn aggregate_layers(stats: &[Vec<LayerStat>]) -> Vec<LayerRow> {
    // (name, energy, noise, dot, energy_q, len)
    let mut acc: Vec<(String, f64, f64, f64, f64, usize)> = Vec::new();
    for l in stats.iter().flatten() {
        match acc.iter_mut().find(|x| x.0 == l.name) {
            Some(x) => {
                x.1 += l.energy;
                x.2 += l.noise;
                x.3 += l.dot;
                x.4 += l.energy_q;
                x.5 += l.len;
            }
            None => acc.push((l.name.clone(), l.energy, l.noise, l.dot, l.energy_q, l.len)),
        }
    }
    acc.into_iter()
        .map(|(name, e, n, d, eq, len)| LayerRow {
            name,
            elements: len,
            sqnr_db: sqnr_from(e, n),
            cosine: if e * eq == 0.0 {
                1.0
            } else {
                d / (e * eq).sqrt()
            },
        })
        .collect()
}

/// Evaluates `pred` against `gt` frame by frame as one sequence.
pub fn evaluate_sequence(
    set: ClassSet,
    gt: &[Vec<u32>],
    pred: &[Vec<u32>],
    gt_name: &str,
    pred_name: &str,
) -> Result<MetricsReport, String> {
    let all: Vec<u16> = (1..=set.classes() as u16).collect();
    evaluate_sequence_over(set, &all, gt, pred, gt_name, pred_name)
}

/// [`evaluate_sequence`] with the class means over class ids `evaluated`
/// only ([`Evaluator::evaluate_only`]).
pub fn evaluate_sequence_over(
    set: ClassSet,
    evaluated: &[u16],
    gt: &[Vec<u32>],
    pred: &[Vec<u32>],
    gt_name: &str,
    pred_name: &str,
) -> Result<MetricsReport, String> {
    let mut ev = Evaluator::with_default_min_points(set).evaluate_only(evaluated);
    for (k, (g, p)) in gt.iter().zip(pred).enumerate() {
        ev.add_frame_named(
            g,
            &format!("{gt_name} frame {k}"),
            p,
            &format!("{pred_name} frame {k}"),
        )?;
    }
    Ok(ev.report())
}

/// Everything the comparison needs besides the data.
pub struct PipelineArgs<'a> {
    /// Config of both models.
    pub config: Config,
    /// The float model.
    pub float: &'a TensorMap,
    /// The int8 model.
    pub int8: &'a TensorMap,
    /// Where the models came from (for the report).
    pub model: String,
    /// Threads (and executor parts), 1..=16.
    pub threads: usize,
    /// How both engines associate tracklets (the TAM by default).
    pub association: Association,
    /// Run both engines again in lockstep for the per-layer error (and
    /// check they repeat the timed runs' bits); `false` halves the time and
    /// leaves `layers` empty and `repeat_identical` unchecked.
    pub per_layer: bool,
    /// Show progress bars.
    pub progress: bool,
}

impl<'a> PipelineArgs<'a> {
    /// The comparison of `float` with `int8` (`model` says where they came
    /// from) on `threads` threads: the learned TAM association, per-layer
    /// errors included.
    pub fn new(
        config: Config,
        float: &'a TensorMap,
        int8: &'a TensorMap,
        model: String,
        threads: usize,
        progress: bool,
    ) -> Self {
        PipelineArgs {
            config,
            float,
            int8,
            model,
            threads,
            association: Association::Learned,
            per_layer: true,
            progress,
        }
    }
}

/// Runs the comparison on `seq` (clip k = scan k with scan k-1, one
/// sequence). Scans must fit the config ([`Sequence::thin_to`]).
pub fn run_pipeline(seq: &Sequence, a: &PipelineArgs<'_>) -> Result<EvalRun, String> {
    let cfg = a.config;
    seq.validate()?;
    check_threads(a.threads)?;
    let cap = cfg.capacities.max_points;
    if let Some((k, s)) = seq
        .scans
        .iter()
        .enumerate()
        .find(|(_, s)| s.points.len() > cap)
    {
        return Err(format!(
            "frame {k}: {} points, more than the {} config's {cap} per scan (thin the scans)",
            s.points.len(),
            cfg.name
        ));
    }
    let mut notes = seq.notes.clone();
    let mut stages = Vec::new();
    let data = CalibData {
        scans: seq.scans.clone(),
        cameras: seq.cameras.clone(),
    };
    let cams: Vec<Vec<_>> = data.cameras.iter().map(|c| camera_inputs(c)).collect();
    let clips = data.clips(&cams);

    // Timed runs first: they return engine errors (the lockstep panics).
    let t0 = Instant::now();
    let (fo, f_ms) =
        timed::<F32Backend>(&cfg, a.float, &clips, a.threads, a.association, a.progress)?;
    stages.push(("f32 engine (timed)".to_string(), t0.elapsed().as_secs_f64()));
    let t0 = Instant::now();
    let (qo, q_ms) =
        timed::<I8Backend>(&cfg, a.int8, &clips, a.threads, a.association, a.progress)?;
    stages.push((
        "int8 engine (timed)".to_string(),
        t0.elapsed().as_secs_f64(),
    ));
    let same = |x: &[Out], y: &[Out]| {
        x.iter()
            .zip(y)
            .all(|(a, b)| a.class == b.class && a.id == b.id)
    };
    let (layers, repeat_identical) = if a.per_layer {
        let t0 = Instant::now();
        let spin = bar(0, "f32 and int8 in lockstep (per-layer error)", a.progress);
        let (lf, lq, stats) =
            lockstep_tensors_with(&cfg, a.float, a.int8, &clips, a.threads, a.association);
        spin.finish_and_clear();
        stages.push((
            "lockstep comparison".to_string(),
            t0.elapsed().as_secs_f64(),
        ));
        let repeat = lf.len() == fo.len() && same(&lf, &fo) && same(&lq, &qo);
        (aggregate_layers(&stats), Some(repeat))
    } else {
        (Vec::new(), None)
    };

    let t0 = Instant::now();
    let set = cfg.classes;
    let (mut float_labels, mut int8_labels, mut frames) = (Vec::new(), Vec::new(), Vec::new());
    for (k, ((f, q), s)) in fo.iter().zip(&qo).zip(&seq.scans).enumerate() {
        // Outputs list scan t's points first, in input order.
        let n = s.points.len();
        let frame_err = |e: String| format!("frame {k}: {e}");
        let fl = to_labels(set, &f.class[..n], &f.id[..n]).map_err(frame_err)?;
        let ql = to_labels(set, &q.class[..n], &q.id[..n]).map_err(frame_err)?;
        let agree = f.class[..n]
            .iter()
            .zip(&q.class[..n])
            .filter(|(x, y)| x == y)
            .count();
        frames.push(FrameRow {
            index: k,
            points: n,
            previous_points: f.class.len() - n,
            kept: f.kept,
            dropped: f.dropped,
            class_agreement: agree as f64 / n.max(1) as f64,
        });
        float_labels.push(fl);
        int8_labels.push(ql);
    }
    // Ground truth of another dataset is mapped into the model's classes
    // where fourd has a map (SemanticKITTI -> nuScenes); the means then run
    // over the classes the map reaches.
    let gt = match (&seq.gt, classes::reachable(seq.set, set)) {
        (Some(gt), Some(reach)) => {
            let mapped = gt
                .iter()
                .enumerate()
                .map(|(k, g)| {
                    classes::map_labels(seq.set, set, g, &format!("ground truth frame {k}"))
                })
                .collect::<Result<Vec<_>, _>>()?;
            if seq.set != set {
                let names: Vec<_> = (1..=set.classes() as u16)
                    .filter(|c| !reach.contains(c))
                    .map(|c| classes::class_name(set, c))
                    .collect();
                notes.push(format!(
                    "{} ground truth mapped to {} classes (docs/harness.md); means over the {} \
                     classes the map reaches, without {}",
                    classes::dataset_name(seq.set),
                    classes::dataset_name(set),
                    reach.len(),
                    names.join(", ")
                ));
            }
            Some((mapped, reach))
        }
        (Some(_), None) => {
            notes.push(format!(
                "the model predicts {} classes but the ground truth is {}, and fourd has no map \
                 between them: no metrics vs ground truth (only int8-vs-float agreement)",
                classes::dataset_name(set),
                classes::dataset_name(seq.set)
            ));
            None
        }
        (None, _) => None,
    };
    let truth = match &gt {
        Some((gt, reach)) => {
            let mp = crate::metrics::default_min_points(set);
            Some(TruthMetrics {
                float: evaluate_sequence_over(
                    set,
                    reach,
                    gt,
                    &float_labels,
                    "ground truth",
                    "f32 prediction",
                )?,
                int8: evaluate_sequence_over(
                    set,
                    reach,
                    gt,
                    &int8_labels,
                    "ground truth",
                    "int8 prediction",
                )?,
                ids_kept: [
                    crate::metrics::id_keeping(set, gt, &float_labels, mp)?,
                    crate::metrics::id_keeping(set, gt, &int8_labels, mp)?,
                ],
            })
        }
        None => None,
    };
    let agreement = evaluate_sequence(
        set,
        &float_labels,
        &int8_labels,
        "f32 prediction",
        "int8 prediction",
    )?;
    stages.push(("metrics".to_string(), t0.elapsed().as_secs_f64()));
    let report = EvalReport {
        config: cfg,
        source: seq.source.clone(),
        model: a.model.clone(),
        association: association_name(a.association),
        threads: a.threads,
        notes,
        frames,
        truth,
        agreement,
        layers,
        latency_float_ms: f_ms,
        latency_int8_ms: q_ms,
        arena_float: Engine::<F32Backend>::arena_bytes_for(&cfg, a.threads),
        arena_int8: Engine::<I8Backend>::arena_bytes_for(&cfg, a.threads),
        repeat_identical,
        stages,
    };
    Ok(EvalRun {
        report,
        float_labels,
        int8_labels,
    })
}
