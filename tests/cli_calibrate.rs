//! `fourd init-model` + `fourd calibrate` as the CLI runs them (library
//! entry points): a seeded `tiny` float model written as safetensors, then
//! calibrated on the real SemanticKITTI frames into a model blob that
//! fourd-core loads zero-copy and runs; the report has every layer; bad
//! arguments say what to fix.

use fourd_core::config::{ClassSet, Config};
use fourd_core::engine::Engine;
use fourd_core::exec::Sequential;
use fourd_core::graph::backend::I8Backend;
use fourd_core::model::Model;
use fourd_harness::calibrate::{calibrate, read_calib_data, CalibrateOptions};
use fourd_harness::models::init_model;
use fourd_harness::options::{config_by_name, method_by_name};
use fourd_quant::{AlignedBytes, RangeMethod};
use fourd_testkit::data::data_dir;

#[test]
fn init_model_then_calibrate_gives_a_loadable_blob_and_a_report() {
    let dir = std::env::temp_dir().join(format!("fourd-cli-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let cfg = Config::tiny();
    let float = dir.join("float.safetensors");
    let msg = init_model(&cfg, 3, &float).unwrap();
    assert!(msg.contains("448 tensors"), "{msg}");
    let kitti = data_dir().join("semantickitti/sequences/00");
    let (blob, report) = (dir.join("model.fdm"), dir.join("report.json"));
    let out = calibrate(&CalibrateOptions {
        model: &float,
        config: cfg,
        data: &kitti,
        method: RangeMethod::Mse,
        clips: 3,
        out: &blob,
        report: Some(report.clone()),
        progress: false,
        keep_float: Some(2),
        keep_float_layers: vec!["decoder.block0.ffn1.fc1".into()],
        sweep_points: 512,
        sweep_cameras: false,
    })
    .unwrap();
    assert!(out.contains("3 clips"), "{out}");
    assert!(out.contains("3 layers kept in f32"), "{out}");

    // The blob loads zero-copy and runs.
    let bytes = AlignedBytes::new(&std::fs::read(&blob).unwrap());
    let model = Model::from_bytes(bytes.as_slice()).unwrap();
    assert_eq!(model.config().first_difference(&cfg), None);
    let mut arena = vec![0u8; Engine::<I8Backend>::arena_bytes(&cfg) + 64];
    let mut engine = Engine::<I8Backend>::new(&model, &mut arena).unwrap();
    let (data, note) = read_calib_data(&cfg, &kitti, 3).unwrap();
    assert!(note.contains("thinned"), "{note}");
    let cams: Vec<Vec<_>> = data.cameras.iter().map(|_| Vec::new()).collect();
    for clip in data.clips(&cams) {
        let o = engine.step(&clip, &Sequential(2)).unwrap();
        assert_eq!(
            o.class.len(),
            clip.current.points.len() + clip.previous.map_or(0, |p| p.points.len())
        );
    }

    // The report lists every observed layer with its parameters and error.
    let r: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&report).unwrap()).unwrap();
    let layers = r["layers"].as_array().unwrap();
    assert!(layers.len() > 200, "{} layers", layers.len());
    for l in layers {
        let name = l["name"].as_str().unwrap();
        assert!(l["scale"].as_f64().unwrap() > 0.0, "{name}");
        if let Some(s) = l["sqnr_db"].as_f64() {
            assert!(s > 10.0, "{name}: {s} dB");
        }
    }
    // The sweep's columns: own error for every LiDAR layer it can keep,
    // none for the image layers (no cameras); the kept layers are listed.
    let kept: Vec<&str> = r["kept_float"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_str().unwrap())
        .collect();
    assert_eq!(kept.len(), 3, "{kept:?}");
    assert!(kept.contains(&"decoder.block0.ffn1.fc1"));
    let by_name = |n: &str| layers.iter().find(|l| l["name"] == n);
    let stem = by_name("lidar.point_stem.fc1").unwrap();
    assert!(stem["own_sqnr_db"].as_f64().unwrap() > 10.0);
    // (Image layers never ran: no rows for them.)
    assert!(by_name("image.stem").is_none());
    for k in &kept {
        if let Some(l) = by_name(k) {
            assert_eq!(l["kept_float"], true, "{k}");
        }
    }
    // LiDAR-only calibration: image layers fall back, and say so.
    assert!(r["fallback_ranges"]
        .as_array()
        .unwrap()
        .iter()
        .any(|n| n == "image.stem"));
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn bad_arguments_say_what_to_fix() {
    assert!(config_by_name("huge")
        .unwrap_err()
        .contains("paper, embedded, small, tiny"));
    assert!(method_by_name("kl", 99.0)
        .unwrap_err()
        .contains("minmax, percentile, entropy, mse"));
    let cfg = Config::tiny();
    // `sim` is a simulated drive with the config's camera.
    let (sim, _) = read_calib_data(&cfg, std::path::Path::new("sim"), 2).unwrap();
    assert_eq!(sim.scans.len(), 2);
    assert_eq!(sim.cameras[0].len(), 1);
    assert_eq!(
        (sim.cameras[0][0].width, sim.cameras[0][0].height),
        (64, 48)
    );
    let e = read_calib_data(&cfg, &std::env::temp_dir(), 1)
        .err()
        .unwrap();
    assert!(e.contains("neither a SemanticKITTI"), "{e}");
    // A float model for another class set is rejected with every problem
    // named.
    let dir = std::env::temp_dir().join(format!("fourd-cli-bad-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let float = dir.join("kitti.safetensors");
    init_model(&cfg.with_classes(ClassSet::SemanticKitti), 1, &float).unwrap();
    let e = calibrate(&CalibrateOptions {
        model: &float,
        config: cfg,
        data: &data_dir().join("semantickitti/sequences/00"),
        method: RangeMethod::MinMax,
        clips: 1,
        out: &dir.join("m.fdm"),
        report: None,
        progress: false,
        keep_float: None,
        keep_float_layers: vec![],
        sweep_points: 0,
        sweep_cameras: false,
    })
    .err()
    .unwrap();
    assert!(
        e.contains("decoder.head4.class_logits") || e.contains("config"),
        "{e}"
    );
    // Keep-float names that are no layer, and --keep-float without a sweep.
    let good = dir.join("tiny.safetensors");
    init_model(&cfg, 1, &good).unwrap();
    let kitti = data_dir().join("semantickitti/sequences/00");
    let out_blob = dir.join("m.fdm");
    let args = |keep_float, layers: Vec<String>, sweep_points| CalibrateOptions {
        model: &good,
        config: cfg,
        data: &kitti,
        method: RangeMethod::MinMax,
        clips: 1,
        out: &out_blob,
        report: None,
        progress: false,
        keep_float,
        keep_float_layers: layers,
        sweep_points,
        sweep_cameras: false,
    };
    let e = calibrate(&args(None, vec!["lidar.nope".into()], 0))
        .err()
        .unwrap();
    assert!(e.contains("\"lidar.nope\" is not a layer"), "{e}");
    let e = calibrate(&args(Some(3), vec![], 0)).err().unwrap();
    assert!(e.contains("--sweep-points"), "{e}");
    std::fs::remove_dir_all(&dir).ok();
}
