//! The f32-vs-int8 comparison pipeline (`fourd eval` / `fourd demo`): on a
//! small simulated drive with the `tiny` config and on the real
//! SemanticKITTI frames (thinned), the report has every key with sane
//! values, predictions cover exactly the current scan's points, the float
//! predictions agree with themselves as the devkit scores perfect
//! predictions (derived below), `.label` files round-trip, and the
//! pipeline is deterministic.

use std::collections::{BTreeSet, HashMap};

use fourd_core::config::{ClassSet, Config};
use fourd_core::engine::Engine;
use fourd_core::graph::backend::{F32Backend, I8Backend};
use fourd_core::kernels::panoptic::PANOPTIC_VOID;
use fourd_harness::eval::pipeline::evaluate_sequence;
use fourd_harness::eval::sources::{read_semantickitti, simulate_sequence};
use fourd_harness::eval::{
    run_pipeline, seeded_config, seeded_models, to_labels, write_outputs, EvalRun, PipelineArgs,
    Sequence,
};
use fourd_harness::labels::{instance, pack, read_labels, semantic};
use fourd_harness::metrics::{classes, default_min_points, METRIC_KEYS};
use fourd_quant::RangeMethod;
use fourd_testkit::data::data_dir;
use serde_json::Value;

fn run(seq: &Sequence, cfg: &Config) -> EvalRun {
    let (float, int8, model) = seeded_models(cfg, 0, seq, RangeMethod::Mse, 2, false).unwrap();
    run_pipeline(
        seq,
        &PipelineArgs {
            config: *cfg,
            float: &float,
            int8: &int8,
            model,
            threads: 2,
            association: fourd_core::track::Association::Learned,
            per_layer: true,
            progress: false,
        },
    )
    .unwrap()
}

fn sim_drive() -> (Sequence, Config) {
    let (cfg, note) = seeded_config(&Config::tiny());
    let mut seq = simulate_sequence(4, 3, 1, (64, 48)).unwrap();
    seq.thin_to(cfg.capacities.max_points);
    seq.notes.push(note);
    (seq, cfg)
}

/// Every metric value of a `MetricsReport::to_json` object is a fraction
/// or null.
fn check_metrics(m: &Value, what: &str) {
    for k in METRIC_KEYS {
        let v = &m[k];
        assert!(
            v.is_null() || (0.0..=1.0).contains(&v.as_f64().unwrap()),
            "{what}.{k} = {v}"
        );
    }
    let pc = m["per_class"].as_object().unwrap();
    assert_eq!(pc.len(), 16, "{what}: nuScenes classes");
    for (name, c) in pc {
        for k in ["PQ", "SQ", "RQ", "IoU", "PTQ", "sPTQ"] {
            let v = c[k].as_f64().unwrap();
            assert!((0.0..=1.0).contains(&v), "{what}.{name}.{k} = {v}");
        }
    }
}

#[test]
fn to_labels_maps_model_classes_to_file_ids_and_rejects_wide_track_ids() {
    let v = PANOPTIC_VOID;
    // nuScenes: model class c is id c + 1 directly; void is 0.
    let l = to_labels(ClassSet::NuScenes, &[0, 9, 10, 15, v], &[5, 7, 0, 0, 0]).unwrap();
    assert_eq!(
        l,
        vec![pack(1, 5), pack(10, 7), pack(11, 0), pack(16, 0), 0]
    );
    // SemanticKITTI: learning id c + 1 back to raw ids (car 10, road 40,
    // vegetation 70, traffic-sign 81), void to raw 0 (unlabeled).
    let l = to_labels(
        ClassSet::SemanticKitti,
        &[0, 8, 14, 18, v],
        &[3, 0, 0, 0, 0],
    )
    .unwrap();
    assert_eq!(l, vec![pack(10, 3), 40, 70, 81, 0]);
    let e = to_labels(ClassSet::NuScenes, &[0], &[70_000]).unwrap_err();
    assert!(e.contains("16 instance bits"), "{e}");
    let e = to_labels(ClassSet::NuScenes, &[16], &[0]).unwrap_err();
    assert!(e.contains("not a class"), "{e}");
}

/// What the devkit gives for predictions equal to the ground truth, from
/// the labels alone: every segment is a TP with IoU 1, so each class with
/// any point has PQ = SQ = RQ = IoU = 1 and every other class 0 (means over
/// all C classes); PTQ / sPTQ average over the classes with ground truth
/// (all 1, no ID switch); each thing tube and track is matched to itself
/// in every frame (S_assoc = TQ = 1; NaN without tubes).
fn perfect_expectation(set: ClassSet, frames: &[Vec<u32>]) -> HashMap<&'static str, f64> {
    let min = default_min_points(set) as u64;
    let mut present = BTreeSet::new();
    let mut tubes = false;
    for f in frames {
        let mut seg: HashMap<u32, u64> = HashMap::new();
        for &l in f {
            let id = classes::class_id(set, semantic(l)).unwrap();
            if id != 0 {
                present.insert(id);
                if classes::is_thing(set, id) {
                    *seg.entry(pack(id, instance(l))).or_default() += 1;
                }
            }
        }
        tubes |= seg.values().any(|&n| n > min);
    }
    let c = set.classes() as f64;
    let frac = present.len() as f64 / c;
    let one_if = |b: bool| if b { 1.0 } else { f64::NAN };
    let s_assoc = one_if(tubes);
    HashMap::from([
        ("PQ", frac),
        ("SQ", frac),
        ("RQ", frac),
        ("PQ_dagger", frac),
        ("mIoU", frac),
        ("S_cls", frac),
        ("PTQ", one_if(!present.is_empty())),
        ("sPTQ", one_if(!present.is_empty())),
        ("S_assoc", s_assoc),
        ("TQ", s_assoc),
        ("LSTQ", (s_assoc * frac).sqrt()),
        ("PAT", 2.0 * frac * s_assoc / (frac + s_assoc)),
    ])
}

fn same(a: f64, b: f64) -> bool {
    (a.is_nan() && b.is_nan()) || (a - b).abs() < 1e-12
}

#[test]
fn a_simulated_drive_gives_a_complete_consistent_deterministic_report() {
    let (seq, cfg) = sim_drive();
    let r = run(&seq, &cfg);
    let j = r.report.to_json();
    for k in [
        "config",
        "frames",
        "metrics",
        "drop",
        "layers",
        "latency_ms",
        "arena_bytes",
        "notes",
    ] {
        assert!(j.get(k).is_some(), "missing {k}");
    }
    assert_eq!(j["frames"], 3);
    assert_eq!(j["config"]["name"], "tiny");
    assert_eq!(j["ground_truth"], true);
    assert_eq!(
        j["repeat_identical"], true,
        "lockstep outputs = timed outputs"
    );
    for m in ["float", "int8", "agreement"] {
        check_metrics(&j["metrics"][m], m);
    }
    // The drop is int8 minus float, key by key and class by class.
    for k in METRIC_KEYS {
        let (f, q) = (&j["metrics"]["float"][k], &j["metrics"]["int8"][k]);
        match (f.as_f64(), q.as_f64()) {
            (Some(f), Some(q)) => assert!(same(j["drop"][k].as_f64().unwrap(), q - f), "{k}"),
            _ => assert!(j["drop"][k].is_null(), "{k}"),
        }
    }
    let car = |m: &str| j["metrics"][m]["per_class"]["car"]["IoU"].as_f64().unwrap();
    let d = j["drop"]["per_class"]["car"]["IoU"].as_f64().unwrap();
    assert!(same(d, car("int8") - car("float")));
    // Ids kept: the report's figure is the metric's on the same labels.
    let gt = seq.gt.as_ref().unwrap();
    for (m, labels) in [("float", &r.float_labels), ("int8", &r.int8_labels)] {
        let k = fourd_harness::metrics::id_keeping(
            cfg.classes,
            gt,
            labels,
            fourd_harness::metrics::default_min_points(cfg.classes),
        )
        .unwrap();
        assert_eq!(j["ids_kept"][m]["kept"], k.kept, "{m}");
        assert_eq!(j["ids_kept"][m]["pairs"], k.pairs, "{m}");
    }
    // Layers, latency, arena.
    let layers = j["layers"].as_array().unwrap();
    assert!(layers.len() > 100, "{} layers", layers.len());
    for l in layers {
        assert!(
            l["name"].is_string() && l["cosine"].as_f64().is_some(),
            "{l}"
        );
    }
    for p in ["float", "int8"] {
        let per = j["latency_ms"][p]["per_clip"].as_array().unwrap();
        assert_eq!(per.len(), 3);
        assert!(per.iter().all(|x| x.as_f64().unwrap() > 0.0));
        assert!(j["latency_ms"][p]["mean"].as_f64().unwrap() > 0.0);
    }
    assert_eq!(
        j["arena_bytes"]["float"],
        Engine::<F32Backend>::arena_bytes_for(&cfg, 2)
    );
    assert_eq!(
        j["arena_bytes"]["int8"],
        Engine::<I8Backend>::arena_bytes_for(&cfg, 2)
    );
    // Predictions: one per current-scan point, in the nuScenes encoding.
    for (k, s) in seq.scans.iter().enumerate() {
        assert!(s.points.len() <= 4096);
        assert_eq!(r.float_labels[k].len(), s.points.len());
        assert_eq!(r.int8_labels[k].len(), s.points.len());
        assert_eq!(j["per_frame"][k]["points"], s.points.len());
        let agree = r.float_labels[k]
            .iter()
            .zip(&r.int8_labels[k])
            .filter(|(a, b)| semantic(**a) == semantic(**b))
            .count() as f64
            / s.points.len() as f64;
        assert!(same(agree, r.report.frames[k].class_agreement), "frame {k}");
    }
    assert_eq!(j["per_frame"][0]["previous_points"], 0);
    assert_eq!(
        j["per_frame"][1]["previous_points"],
        seq.scans[0].points.len()
    );

    // The float predictions scored against themselves: the devkit's
    // perfect-prediction values.
    let set = ClassSet::NuScenes;
    let fl = &r.float_labels;
    let nonvoid = fl.iter().flatten().filter(|&&l| semantic(l) != 0).count();
    assert!(nonvoid > 0, "the seeded model predicts some classes");
    let selfm = evaluate_sequence(set, fl, fl, "f32", "f32").unwrap();
    let want = perfect_expectation(set, fl);
    for k in METRIC_KEYS {
        let got = selfm.get(k).unwrap();
        assert!(same(got, want[k]), "{k}: {got} vs {}", want[k]);
    }

    // The same derivation on the simulated ground truth, which has cars
    // with stable instance ids (so tubes and tracks: S_assoc = TQ = 1).
    let gt = seq.gt.as_ref().unwrap();
    let want = perfect_expectation(set, gt);
    assert_eq!(want["S_assoc"], 1.0, "the drive has thing tubes");
    assert!(want["PQ"] > 2.0 / 16.0, "several classes present");
    let gtm = evaluate_sequence(set, gt, gt, "gt", "gt").unwrap();
    for k in METRIC_KEYS {
        let got = gtm.get(k).unwrap();
        assert!(same(got, want[k]), "gt {k}: {got} vs {}", want[k]);
    }

    // The drop is int8 minus float also where they differ: with the
    // perfect ground-truth scores standing in for int8.
    let mut rep = r.report.clone();
    rep.truth.as_mut().unwrap().int8 = gtm.clone();
    let dj = rep.drop_json().unwrap();
    let fm = &r.report.truth.as_ref().unwrap().float;
    let mut nonzero = 0;
    for k in METRIC_KEYS {
        let (f, q) = (fm.get(k).unwrap(), gtm.get(k).unwrap());
        if f.is_finite() && q.is_finite() {
            let d = dj[k].as_f64().unwrap();
            assert!(same(d, q - f), "{k}: {d} vs {}", q - f);
            nonzero += usize::from(d != 0.0);
        } else {
            assert!(dj[k].is_null(), "{k}");
        }
    }
    assert!(nonzero > 3, "the perfect scores differ from the float ones");
    let ci = |m: &fourd_harness::metrics::MetricsReport| m.per_class[3].iou;
    let d = dj["per_class"]["car"]["IoU"].as_f64().unwrap();
    assert!(same(d, ci(&gtm) - ci(fm)) && d > 0.0, "car IoU drop {d}");

    // .label files round-trip.
    let dir = std::env::temp_dir().join(format!("fourd-eval-{}", std::process::id()));
    let written = write_outputs(&dir, &r, &j).unwrap();
    assert_eq!(written.len(), 4);
    for (k, labels) in r.int8_labels.iter().enumerate() {
        let back = read_labels(&dir.join(format!("{k:06}.label"))).unwrap();
        assert_eq!(&back, labels);
    }
    let back: Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("report.json")).unwrap()).unwrap();
    assert_eq!(back["metrics"], j["metrics"]);
    std::fs::remove_dir_all(&dir).unwrap();

    // Deterministic: the same drive again gives the same predictions and
    // metrics (latency aside).
    let r2 = run(&seq, &cfg);
    assert_eq!(r2.float_labels, r.float_labels);
    assert_eq!(r2.int8_labels, r.int8_labels);
    let j2 = r2.report.to_json();
    assert_eq!(j2["metrics"], j["metrics"]);
    assert_eq!(j2["layers"], j["layers"]);
}

#[test]
fn real_semantickitti_frames_give_metrics_against_their_ground_truth() {
    let dir = data_dir().join("semantickitti/sequences/00");
    let (cfg, _) = seeded_config(&Config::tiny().with_classes(ClassSet::SemanticKitti));
    let mut seq = read_semantickitti(&dir, Some(2)).unwrap();
    let full = seq.scans[0].points.len();
    assert!(full > 100_000);
    seq.thin_to(cfg.capacities.max_points);
    assert!(
        seq.notes.iter().any(|n| n.contains("thinned")),
        "{:?}",
        seq.notes
    );
    // The ground truth is thinned with the points.
    let step = full.div_ceil(4096);
    let raw = read_labels(&dir.join("labels/000000.label")).unwrap();
    let want: Vec<u32> = raw.iter().step_by(step).copied().collect();
    assert_eq!(seq.gt.as_ref().unwrap()[0], want);
    let r = run(&seq, &cfg);
    let j = r.report.to_json();
    assert_eq!(j["ground_truth"], true);
    assert_eq!(j["config"]["classes"], "semantickitti");
    for m in ["float", "int8", "agreement"] {
        let v = &j["metrics"][m];
        assert_eq!(v["dataset"], "semantickitti", "{m}");
        assert_eq!(v["per_class"].as_object().unwrap().len(), 19, "{m}");
        for k in METRIC_KEYS {
            let x = &v[k];
            assert!(
                x.is_null() || (0.0..=1.0).contains(&x.as_f64().unwrap()),
                "{m}.{k}"
            );
        }
    }
    // Ground truth has road, cars, buildings: the metrics ran on it.
    let float = &r.report.truth.as_ref().unwrap().float;
    assert_eq!(float.frames, 2);
    let gt_segments: u64 = float.per_class.iter().map(|c| c.tp + c.fn_).sum();
    assert!(gt_segments > 0, "ground-truth segments were counted");
    assert!(j["drop"]["mIoU"].is_number());
    // Predictions are raw SemanticKITTI ids (as the official evaluators
    // read), one per thinned point.
    for (k, l) in r.int8_labels.iter().enumerate() {
        assert_eq!(l.len(), seq.scans[k].points.len());
        for &x in l {
            assert!(
                classes::class_id(ClassSet::SemanticKitti, semantic(x)).is_some(),
                "raw id {}",
                semantic(x)
            );
        }
    }
}
