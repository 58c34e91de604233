//! `fourd demo` and `fourd eval` as the CLI runs them (library entry
//! points and the real clap definitions): small settings write the report
//! folder whose JSON has the keys; a blob + float pair evaluates; bad
//! input says what to fix.

use fourd_core::config::Config;
use fourd_core::model::Precision;
use fourd_harness::cmd::demo::{demo, parse as parse_demo_args, run as run_demo};
use fourd_harness::cmd::eval::{eval, parse as parse_eval_args, run as run_eval};
use fourd_harness::eval::sources::simulate_sequence;
use fourd_harness::eval::{seeded_config, seeded_models};
use fourd_harness::labels::read_labels;
use fourd_quant::RangeMethod;
use fourd_testkit::data::data_dir;
use serde_json::Value;

fn tmp(name: &str) -> std::path::PathBuf {
    std::env::temp_dir().join(format!("fourd-cli-demo-{}-{name}", std::process::id()))
}

#[test]
fn demo_with_small_settings_writes_the_report_folder() {
    let out = tmp("demo");
    let out_s = out.to_str().unwrap();
    let args = parse_demo_args(&[
        "--seeded", "--config", "tiny", "--frames", "2", "--out", out_s, "--json",
    ])
    .unwrap();
    let printed = run_demo(&args).unwrap();
    // --json prints one JSON object and nothing else.
    let j: Value = serde_json::from_str(&printed).unwrap();
    let file: Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("report.json")).unwrap()).unwrap();
    assert_eq!(j, file);
    for k in ["float", "int8", "agreement"] {
        assert!(j["metrics"][k]["PQ"].is_number(), "metrics.{k}.PQ");
        assert!(j["metrics"][k]["per_class"].is_object(), "metrics.{k}");
    }
    for k in [
        "config",
        "frames",
        "layers",
        "drop",
        "arena_bytes",
        "wall_s",
    ] {
        assert!(!j[k].is_null(), "{k}");
    }
    assert!(j["latency_ms"]["float"]["mean"].as_f64().unwrap() > 0.0);
    assert!(j["latency_ms"]["int8"]["mean"].as_f64().unwrap() > 0.0);
    assert_eq!(j["frames"], 2);
    assert!(j["layers"][0]["sqnr_db"].is_number() || j["layers"][0]["sqnr_db"].is_null());
    for k in 0..2 {
        let l = read_labels(&out.join(format!("{k:06}.label"))).unwrap();
        assert_eq!(Some(l.len() as u64), j["per_frame"][k]["points"].as_u64());
    }
    assert!(j["notes"].to_string().contains("score_threshold"));
    std::fs::remove_dir_all(&out).unwrap();
}

#[test]
fn eval_runs_a_blob_with_its_float_model_on_a_simulated_drive() {
    let dir = tmp("blob");
    std::fs::create_dir_all(&dir).unwrap();
    let (cfg, _) = seeded_config(&Config::tiny());
    let mut seq = simulate_sequence(7, 2, 1, (64, 48)).unwrap();
    seq.thin_to(4096);
    let (float, int8, _) = seeded_models(&cfg, 0, &seq, RangeMethod::Mse, 2, false).unwrap();
    let (fp, bp) = (dir.join("float.safetensors"), dir.join("model.fdm"));
    fourd_quant::write_safetensors(&float, &cfg, &fp).unwrap();
    let blob = fourd_quant::write_blob(&cfg, Precision::Int8, &int8).unwrap();
    std::fs::write(&bp, blob).unwrap();
    let out = dir.join("out");
    let args = parse_eval_args(&[
        "--sim",
        "7",
        "--frames",
        "2",
        "--model",
        bp.to_str().unwrap(),
        "--float",
        fp.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ])
    .unwrap();
    let (run, j, written) = eval(&args, false).unwrap();
    assert_eq!(written.len(), 3, "{written:?}");
    assert_eq!(j["config"]["name"], "tiny", "the blob's config");
    assert!(j["model"].as_str().unwrap().contains("model.fdm"));
    assert_eq!(run.int8_labels.len(), 2);
    // The same drive and models as the seeded default run: same output.
    let args2 = parse_eval_args(&[
        "--sim",
        "7",
        "--frames",
        "2",
        "--config",
        "tiny",
        "--out",
        out.to_str().unwrap(),
        "--json",
    ])
    .unwrap();
    let printed = run_eval(&args2).unwrap();
    let j2: Value = serde_json::from_str(&printed).unwrap();
    assert_eq!(j2["metrics"], j["metrics"]);
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn bad_input_says_what_to_fix() {
    let out = tmp("bad");
    let o = out.to_str().unwrap();
    let e = |argv: &[&str]| {
        let a = parse_eval_args(argv).unwrap();
        eval(&a, false).expect_err("an error")
    };
    // Demo.
    let d = parse_demo_args(&["--frames", "0", "--out", o]).unwrap();
    let err = demo(&d, false).err().unwrap();
    assert!(err.contains("--frames 0"), "{err}");
    let d = parse_demo_args(&["--seeded", "--config", "huge", "--out", o]).unwrap();
    let err = demo(&d, false).err().unwrap();
    assert!(
        err.contains("unknown config") && err.contains("tiny"),
        "{err}"
    );
    // --config picks the seeded model's preset; a trained model names its own.
    let err = parse_demo_args(&["--config", "tiny", "--out", o]).unwrap_err();
    assert!(err.contains("--seeded"), "{err}");
    let err = parse_demo_args(&["--seeded", "--model", "m.safetensors"]).unwrap_err();
    assert!(err.contains("cannot be used with"), "{err}");
    let missing = out.join("no-such-model.safetensors");
    let d = parse_demo_args(&["--model", missing.to_str().unwrap(), "--out", o]).unwrap();
    let err = demo(&d, false).err().unwrap();
    assert!(err.contains("no-such-model.safetensors"), "{err}");
    // Eval: clap's own messages name the missing argument.
    let err = parse_eval_args(&["--sim", "1"]).unwrap_err();
    assert!(err.contains("--out"), "{err}");
    let err = parse_eval_args(&["--out", o]).unwrap_err();
    assert!(
        err.contains("--semantickitti") && err.contains("--sim"),
        "{err}"
    );
    let err = parse_eval_args(&["--sim", "1", "--nuscenes", "x", "--out", o]).unwrap_err();
    assert!(err.contains("cannot be used with"), "{err}");
    let err = e(&["--sim", "1", "--frames", "0", "--out", o]);
    assert!(err.contains("--frames 0"), "{err}");
    let err = e(&["--sim", "1", "--model", "m.fdm", "--out", o]);
    assert!(err.contains("--float"), "{err}");
    let err = e(&["--sim", "1", "--association", "hungarian", "--out", o]);
    assert!(
        err.contains("--association hungarian") && err.contains("iou"),
        "{err}"
    );
    let err = e(&["--sim", "1", "--config", "nope", "--out", o]);
    assert!(err.contains("unknown config"), "{err}");
    // Folders that are not the dataset given.
    let nus = data_dir().join("nuscenes");
    let err = e(&["--semantickitti", nus.to_str().unwrap(), "--out", o]);
    assert!(
        err.contains("velodyne/") && err.contains("not a SemanticKITTI"),
        "{err}"
    );
    let kitti = data_dir().join("semantickitti/sequences/00");
    let err = e(&["--nuscenes", kitti.to_str().unwrap(), "--out", o]);
    assert!(err.contains("calib.json"), "{err}");
    // A blob that is not one.
    std::fs::create_dir_all(&out).unwrap();
    let junk = out.join("junk.fdm");
    std::fs::write(&junk, b"not a blob").unwrap();
    let j = junk.to_str().unwrap();
    let err = e(&["--sim", "1", "--model", j, "--float", j, "--out", o]);
    assert!(
        err.contains("junk.fdm") && err.contains("fourd calibrate"),
        "{err}"
    );
    let err = e(&[
        "--sim",
        "1",
        "--threads",
        "0",
        "--config",
        "tiny",
        "--frames",
        "1",
        "--out",
        o,
    ]);
    assert!(err.contains("--threads 0"), "{err}");
    std::fs::remove_dir_all(&out).unwrap();
}

#[test]
fn eval_on_the_nuscenes_sample_has_no_ground_truth_metrics_and_says_so() {
    let out = tmp("nus");
    let nus = data_dir().join("nuscenes");
    let args = parse_eval_args(&[
        "--nuscenes",
        nus.to_str().unwrap(),
        "--config",
        "tiny",
        "--out",
        out.to_str().unwrap(),
    ])
    .unwrap();
    let (run, j, _) = eval(&args, false).unwrap();
    assert_eq!(j["ground_truth"], false);
    assert!(j["metrics"]["float"].is_null() && j["metrics"]["int8"].is_null());
    assert!(j["drop"].is_null());
    assert!(j["metrics"]["agreement"]["mIoU"].is_number());
    let notes = j["notes"].to_string();
    assert!(notes.contains("no per-point ground truth"), "{notes}");
    // tiny takes one camera: CAM_FRONT, the five others are listed.
    assert!(notes.contains("left out: CAM_BACK,"), "{notes}");
    assert!(!notes.contains("CAM_FRONT,"), "{notes}");
    assert!(notes.contains("thinned"), "{notes}");
    let l = read_labels(&out.join("000000.label")).unwrap();
    assert_eq!(l.len(), run.report.frames[0].points);
    assert!(l.len() <= 4096);
    std::fs::remove_dir_all(&out).unwrap();
}
