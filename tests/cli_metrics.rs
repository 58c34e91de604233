//! `fourd metrics` as the CLI runs it (`run_metrics`): label folders in
//! temp dirs give a JSON report with every key in [0, 1] and a table; each
//! bad input gives an error naming the file and the problem.

use std::path::{Path, PathBuf};

use fourd_harness::cmd::metrics::{run as run_metrics, MetricsArgs};
use fourd_harness::labels::{pack, read_labels, write_labels};
use fourd_harness::metrics::METRIC_KEYS;
use fourd_testkit::data::data_dir;

fn kitti_labels_dir() -> PathBuf {
    data_dir().join("semantickitti/sequences/00/labels")
}

fn temp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("fourd-cli-metrics-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn args(gt: &Path, pred: &Path, dataset: &str, json: bool) -> MetricsArgs {
    MetricsArgs {
        gt: gt.to_path_buf(),
        pred: pred.to_path_buf(),
        dataset: dataset.into(),
        min_points: None,
        json,
    }
}

/// The real labels with every 9th point relabelled road, in `dir`.
fn corrupted_copy(dir: &Path) {
    for i in 0..3 {
        let name = format!("{i:06}.label");
        let mut l = read_labels(&kitti_labels_dir().join(&name)).unwrap();
        l.iter_mut().step_by(9).for_each(|x| *x = pack(40, 0));
        write_labels(&dir.join(name), &l).unwrap();
    }
}

fn check_json(out: &str, classes: usize) -> serde_json::Value {
    let v: serde_json::Value = serde_json::from_str(out).unwrap();
    for k in METRIC_KEYS {
        let x = v[k]
            .as_f64()
            .unwrap_or_else(|| panic!("{k} missing in {out}"));
        assert!((0.0..=1.0).contains(&x), "{k} = {x}");
    }
    assert_eq!(v["per_class"].as_object().unwrap().len(), classes);
    v
}

#[test]
fn semantickitti_folders_give_a_json_report_and_a_table() {
    let pred = temp("kitti-pred");
    corrupted_copy(&pred);
    let out = run_metrics(&args(&kitti_labels_dir(), &pred, "semantickitti", true)).unwrap();
    let v = check_json(&out, 19);
    assert_eq!(v["frames"], 3);
    assert_eq!(v["min_points"], 50);
    assert!(v["PQ"].as_f64().unwrap() < 12.0 / 19.0);
    let road = &v["per_class"]["road"];
    assert!(road["IoU"].as_f64().unwrap() < 1.0 && road["PQ"].as_f64().unwrap() > 0.5);
    let table = run_metrics(&args(&kitti_labels_dir(), &pred, "semantickitti", false)).unwrap();
    assert!(
        table.contains("3 frames") && table.contains("traffic-sign"),
        "{table}"
    );
    // --min-points changes the thresholds.
    let mut a = args(&kitti_labels_dir(), &pred, "semantickitti", true);
    a.min_points = Some(5);
    let v5: serde_json::Value = serde_json::from_str(&run_metrics(&a).unwrap()).unwrap();
    assert_eq!(v5["min_points"], 5);
}

#[test]
fn nuscenes_folders_use_class_ids_directly() {
    let (gt, pred) = (temp("nu-gt"), temp("nu-pred"));
    for f in 0..2u16 {
        // 30 car points (instance 1), 40 road, 20 vegetation; the prediction
        // misses 5 car points and switches the car's id in frame 1.
        let mut g = vec![pack(4, 1); 30];
        g.extend([pack(11, 0); 40]);
        g.extend([pack(16, 0); 20]);
        let mut p = g.clone();
        p[..30].fill(pack(4, 1 + f));
        p[..5].fill(pack(11, 0));
        write_labels(&gt.join(format!("{f:06}.label")), &g).unwrap();
        write_labels(&pred.join(format!("{f:06}.label")), &p).unwrap();
    }
    let v = check_json(
        &run_metrics(&args(&gt, &pred, "nuscenes", true)).unwrap(),
        16,
    );
    assert_eq!(v["min_points"], 15);
    assert_eq!(v["per_class"]["car"]["IDS"], 1);
    assert!(v["per_class"]["car"]["PTQ"].as_f64() < v["per_class"]["car"]["PQ"].as_f64());
}

fn err(gt: &Path, pred: &Path) -> String {
    run_metrics(&args(gt, pred, "semantickitti", true)).unwrap_err()
}

#[test]
fn bad_inputs_name_the_file_and_the_problem() {
    let gt = kitti_labels_dir();
    // Truncated prediction.
    let pred = temp("truncated");
    corrupted_copy(&pred);
    let f1 = pred.join("000001.label");
    let bytes = std::fs::read(&f1).unwrap();
    std::fs::write(&f1, &bytes[..bytes.len() - 2]).unwrap();
    let e = err(&gt, &pred);
    assert!(e.contains("000001.label") && e.contains("truncated"), "{e}");

    // Point count differs from the ground truth's.
    std::fs::write(&f1, &bytes[..bytes.len() - 8]).unwrap();
    let e = err(&gt, &pred);
    let n = bytes.len() / 4;
    assert!(e.contains("000001.label"), "{e}");
    assert!(
        e.contains(&format!("{} labels", n - 2)) && e.contains(&n.to_string()),
        "{e}"
    );

    // A frame missing from the prediction.
    std::fs::remove_file(&f1).unwrap();
    let e = err(&gt, &pred);
    assert!(
        e.contains("3 frames") && e.contains("2") && e.contains("no 000001.label"),
        "{e}"
    );

    // Same count, different names.
    std::fs::copy(pred.join("000002.label"), pred.join("000003.label")).unwrap();
    let e = err(&gt, &pred);
    assert!(e.contains("no 000001.label"), "{e}");

    // Missing folder, a non-frame .label name, an unknown raw id, a bad
    // dataset name.
    let e = err(&gt, Path::new("/nonexistent/fourd/pred"));
    assert!(
        e.contains("/nonexistent/fourd/pred") && e.contains("no such folder"),
        "{e}"
    );
    let odd = temp("odd-name");
    corrupted_copy(&odd);
    std::fs::write(odd.join("scan.label"), [0u8; 4]).unwrap();
    let e = err(&gt, &odd);
    assert!(e.contains("scan.label") && e.contains("six digits"), "{e}");
    let bad = temp("bad-id");
    corrupted_copy(&bad);
    let mut l = read_labels(&bad.join("000002.label")).unwrap();
    l[17] = pack(7, 0);
    write_labels(&bad.join("000002.label"), &l).unwrap();
    let e = err(&gt, &bad);
    assert!(
        e.contains("000002.label") && e.contains("point 17") && e.contains("7"),
        "{e}"
    );
    let e = run_metrics(&args(&gt, &bad, "waymo", true)).unwrap_err();
    assert!(e.contains("waymo") && e.contains("nuscenes"), "{e}");
    // An empty folder.
    let empty = temp("empty");
    let e = err(&gt, &empty);
    assert!(e.contains("no NNNNNN.label files"), "{e}");
}
