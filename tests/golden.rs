//! The golden check (`fourd golden --check`): fourd's f32 path against
//! PyTorch's committed results (`golden/<case>/torch.json`,
//! `torch.safetensors`), the int8 path against `golden.json`, and proof that
//! the check fails loudly, naming the drift, on tampered copies.
//!
//! The first tests run the check on small hand-made cases (no network):
//! every drift kind, each bound just inside and just outside, and the
//! readers' errors. The last ones run the real cases on the committed
//! files.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::path::{Path, PathBuf};

use fourd_core::config::ClassSet;
use fourd_core::kernels::panoptic::PANOPTIC_VOID;
use fourd_harness::eval::to_labels;
use fourd_harness::golden::{
    case_by_name, case_result, check, load_files, read_torch_json, read_torch_outputs, run_case,
    update, write_torch_json, write_torch_outputs, CaseResult, CaseWeights, FrameOut, GoldenCase,
    LayerSummary, TorchSummary, CASES, PARITY_REL, TORCH_UPDATE,
};
use fourd_testkit::data::data_dir;
use serde_json::{json, Value};

fn golden_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("golden")
}

/// An empty scratch folder for test `tag`.
fn scratch(tag: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("fourd-golden-{}-{tag}", std::process::id()));
    std::fs::remove_dir_all(&d).ok();
    std::fs::create_dir_all(&d).unwrap();
    d
}

const FILES: [&str; 3] = ["torch.json", "torch.safetensors", "golden.json"];

/// Copies the committed files of `case` into `to/<case>/`.
fn copy_case(case: &str, to: &Path) {
    std::fs::create_dir_all(to.join(case)).unwrap();
    for f in FILES {
        std::fs::copy(golden_dir().join(case).join(f), to.join(case).join(f))
            .unwrap_or_else(|e| panic!("golden/{case}/{f}: {e}"));
    }
}

fn edit_torch_json(dir: &Path, case: &str, f: impl FnOnce(&mut TorchSummary)) {
    let p = dir.join(case).join("torch.json");
    let mut t = read_torch_json(&p).unwrap();
    f(&mut t);
    write_torch_json(&p, &t).unwrap();
}

fn edit_torch_out(dir: &Path, case: &str, f: impl FnOnce(&mut Vec<FrameOut>)) {
    let p = dir.join(case).join("torch.safetensors");
    let mut o = read_torch_outputs(&p).unwrap();
    f(&mut o);
    write_torch_outputs(&p, case, &o).unwrap();
}

fn edit_golden(dir: &Path, case: &str, f: impl FnOnce(&mut Value)) {
    let p = dir.join(case).join("golden.json");
    let mut g: Value = serde_json::from_str(&std::fs::read_to_string(&p).unwrap()).unwrap();
    f(&mut g);
    std::fs::write(&p, serde_json::to_string(&g).unwrap()).unwrap();
}

/// Another valid model class than `c` (void becomes class 0).
fn other_class(c: u16, set: ClassSet) -> u16 {
    if c == PANOPTIC_VOID {
        0
    } else {
        (c + 1) % set.classes() as u16
    }
}

// ------------------------------------------------------------ hand-made cases

const N: usize = 2000;

/// Frame `k` of the hand-made truth: blocks of 100 points, class `b % 16`,
/// things (classes 0-9) tracked as `b + 1`.
fn truth(k: usize) -> FrameOut {
    let mut f = FrameOut::default();
    for i in 0..N {
        let b = (i + 37 * k) / 100;
        let c = (b % 16) as u16;
        f.class.push(c);
        f.track_id.push(if c < 10 { b as u32 + 1 } else { 0 });
    }
    f
}

fn layers() -> Vec<LayerSummary> {
    let l = |name: &str, elements, mean, rms, min, max| LayerSummary {
        name: name.into(),
        elements,
        mean,
        rms,
        min,
        max,
    };
    vec![
        l("lidar.stem", 4096, 0.25, 1.5, -3.0, 4.0),
        l("decoder.layer0.attn", 2048, -0.125, 0.5, -2.0, 1.0),
        l("tam.score", 0, 0.0, 0.0, f64::INFINITY, f64::NEG_INFINITY),
        l("panoptic.mask", 8192, 1e-3, 0.02, -0.1, 0.1),
    ]
}

/// The hand-made result: f32 = truth with a block misclassified, int8 =
/// f32 with another block changed.
fn fake() -> CaseResult {
    let spec = case_by_name("sim").unwrap();
    let set = spec.config.classes;
    let gt: Vec<Vec<u32>> = (0..2)
        .map(|k| {
            let t = truth(k);
            to_labels(set, &t.class, &t.track_id).unwrap()
        })
        .collect();
    let mut fo: Vec<FrameOut> = (0..2).map(truth).collect();
    for i in 0..150 {
        fo[0].class[i] = 15;
        fo[0].track_id[i] = 0;
    }
    let mut qo = fo.clone();
    for i in 1000..1060 {
        qo[1].class[i] = 14;
        qo[1].track_id[i] = 0;
    }
    case_result(spec, "hand-made".into(), Some(gt), fo, &qo, layers()).unwrap()
}

/// Writes the torch files (PyTorch agreeing with `r` exactly) and
/// golden.json for `r` under `dir/sim/`.
fn write_case(r: &CaseResult, dir: &Path) {
    let d = dir.join("sim");
    std::fs::create_dir_all(&d).unwrap();
    let t = TorchSummary::for_case(r.spec, r.float_out.len(), r.layers.clone(), "hand-made");
    write_torch_json(&d.join("torch.json"), &t).unwrap();
    write_torch_outputs(&d.join("torch.safetensors"), "sim", &r.float_out).unwrap();
    let line = update(r, dir).unwrap();
    assert!(line.contains("golden.json"), "{line}");
}

#[test]
fn case_table_matches_golden_py() {
    // train/fourd_torch/golden.py's CASES must describe the table's inputs:
    // each case's `Case(name, config, classes, [source...]` (whitespace
    // ignored) and, for a shipped model, `model="path"`; the default seed
    // 0, and the seeded threshold 0.05 (a shipped model runs at its
    // config's own, which golden.py reads from the config too).
    let py = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("train/fourd_torch/golden.py");
    let text: String = std::fs::read_to_string(&py)
        .unwrap()
        .chars()
        .filter(|c| !c.is_whitespace())
        .collect();
    assert!(text.contains("seed:int=0") && text.contains("SEEDED_SCORE_THRESHOLD=0.05"));
    assert!(text.contains("model:str|None=None"));
    assert_eq!(
        text.matches("Case(\"").count(),
        CASES.len(),
        "{}",
        py.display()
    );
    for c in &CASES {
        let t = TorchSummary::for_case(c, 0, Vec::new(), "");
        let want_threshold = match c.weights {
            CaseWeights::Seeded => 0.05,
            CaseWeights::Shipped(_) => c.config.score_threshold,
        };
        assert_eq!(
            (t.seed, t.score_threshold as f32),
            (0, want_threshold),
            "{}",
            c.name
        );
        let model = match c.weights {
            CaseWeights::Seeded => String::new(),
            CaseWeights::Shipped(p) => format!(",model=\"{p}\""),
        };
        let entry = format!(
            "\"{0}\":Case(\"{0}\",\"{1}\",\"{2}\",{3:?}{model}",
            t.case, t.config, t.classes, t.source
        )
        .replace(' ', "");
        assert!(text.contains(&entry), "{} lacks {entry}", py.display());
    }
    assert!(case_by_name("nope").unwrap_err().contains("tiny_sim"));
}

#[test]
fn handmade_check_passes_then_layer_drift_is_named() {
    let r = fake();
    let dir = scratch("layers");
    write_case(&r, &dir);
    let ok = check(&r, &dir, true).unwrap();
    assert!(
        ok.contains("ok") && ok.contains("classes agree 100.000 %"),
        "{ok}"
    );
    // Mean just inside the bound passes, just outside fails.
    let rms = 1.5;
    edit_torch_json(&dir, "sim", |t| t.layers[0].mean += 0.9 * PARITY_REL * rms);
    check(&r, &dir, true).unwrap();
    edit_torch_json(&dir, "sim", |t| t.layers[0].mean += 0.2 * PARITY_REL * rms);
    let e = check(&r, &dir, true).unwrap_err();
    assert!(e.contains("layer lidar.stem: f32 mean"), "{e}");
    assert!(!e.contains("f32 rms"), "{e}");
    // RMS (relative to PyTorch's RMS).
    write_case(&r, &dir);
    edit_torch_json(&dir, "sim", |t| t.layers[3].rms *= 1.0 + 2.0 * PARITY_REL);
    let e = check(&r, &dir, true).unwrap_err();
    assert!(e.contains("layer panoptic.mask: f32 rms"), "{e}");
    // Element count.
    write_case(&r, &dir);
    edit_torch_json(&dir, "sim", |t| t.layers[1].elements += 1);
    let e = check(&r, &dir, true).unwrap_err();
    assert!(
        e.contains("layer decoder.layer0.attn: 2048 f32 elements in fourd, 2049"),
        "{e}"
    );
    // Missing, extra and reordered layers.
    write_case(&r, &dir);
    edit_torch_json(&dir, "sim", |t| {
        t.layers.remove(2);
        t.layers[0].name = "lidar.renamed".into();
    });
    let e = check(&r, &dir, true).unwrap_err();
    assert!(e.contains("not observed by fourd: lidar.renamed"), "{e}");
    assert!(e.contains("lacks: lidar.stem, tam.score"), "{e}");
    write_case(&r, &dir);
    edit_torch_json(&dir, "sim", |t| t.layers.swap(0, 1));
    let e = check(&r, &dir, true).unwrap_err();
    assert!(e.contains("layer order"), "{e}");
    // A NaN in fourd's layers is drift.
    let mut bad = r.clone();
    bad.layers[0].mean = f64::NAN;
    write_case(&r, &dir);
    let e = check(&bad, &dir, true).unwrap_err();
    assert!(e.contains("layer lidar.stem: f32 mean NaN"), "{e}");
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn handmade_label_and_metric_drift_is_named() {
    let r = fake();
    let dir = scratch("labels");
    let total = 2 * N;
    let bound = total / 1000; // 0.1 %
    let set = r.spec.config.classes;
    // Exactly 0.1 % of the classes differ (golden.json regenerated so
    // metrics_torch is consistent): passes.
    write_case(&r, &dir);
    edit_torch_out(&dir, "sim", |o| {
        for i in 500..500 + bound {
            o[1].class[i] = other_class(o[1].class[i], set);
        }
    });
    update(&r, &dir).unwrap();
    let ok = check(&r, &dir, true).unwrap();
    assert!(ok.contains("classes agree 99.900 %"), "{ok}");
    // One more: fails, naming the file and the frame.
    edit_torch_out(&dir, "sim", |o| {
        o[0].class[7] = other_class(o[0].class[7], set)
    });
    update(&r, &dir).unwrap();
    let e = check(&r, &dir, true).unwrap_err();
    assert!(
        e.contains(&format!("f32 classes: {} of {total} points", bound + 1)),
        "{e}"
    );
    assert!(e.contains("sim/torch.safetensors"), "{e}");
    assert!(e.contains("frame0.class 1, frame1.class 4"), "{e}");
    assert!(!e.contains("track ids"), "{e}");
    // Track ids, separately.
    write_case(&r, &dir);
    edit_torch_out(&dir, "sim", |o| {
        for i in 0..=bound {
            o[1].track_id[200 + i] += 1000;
        }
    });
    update(&r, &dir).unwrap();
    let e = check(&r, &dir, true).unwrap_err();
    assert!(
        e.contains(&format!("f32 track ids: {} of", bound + 1)),
        "{e}"
    );
    // Without regenerating golden.json, its metrics_torch is stale.
    write_case(&r, &dir);
    edit_torch_out(&dir, "sim", |o| {
        for i in 0..bound {
            o[1].class[i] = other_class(o[1].class[i], set);
        }
    });
    let e = check(&r, &dir, true).unwrap_err();
    assert!(e.contains("metrics_torch") && e.contains("stale"), "{e}");
    assert!(!e.contains("f32 classes"), "{e}");
    // An f32 metric more than 0.01 from metrics_torch.
    write_case(&r, &dir);
    edit_golden(&dir, "sim", |g| {
        let pq = g["metrics_torch"]["PQ"].as_f64().unwrap();
        g["metrics_torch"]["PQ"] = json!(pq + 0.011);
    });
    let e = check(&r, &dir, true).unwrap_err();
    assert!(e.contains("f32 metric PQ:"), "{e}");
    assert!(e.contains("metrics_torch PQ"), "{e}");
    assert!(!e.contains("f32 metric SQ:"), "{e}");
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn handmade_int8_drift_is_named() {
    let r = fake();
    let dir = scratch("int8");
    write_case(&r, &dir);
    // One int8 metric: identical int8 labels, so any change is named.
    edit_golden(&dir, "sim", |g| {
        let v = g["metrics_int8"]["mIoU"].as_f64().unwrap();
        g["metrics_int8"]["mIoU"] = json!(v + 1e-6);
    });
    let e = check(&r, &dir, false).unwrap_err();
    assert!(e.contains("int8 metric mIoU:"), "{e}");
    assert!(e.contains("stale or edited"), "{e}");
    // Another checksum: allowed unless exact; then int8 metrics may move
    // up to MAX_INT8_DROP.
    write_case(&r, &dir);
    edit_golden(&dir, "sim", |g| {
        g["int8_checksum"] = json!("0000000000000000");
        let v = g["metrics_int8"]["PQ"].as_f64().unwrap();
        g["metrics_int8"]["PQ"] = json!(v + 0.04);
    });
    assert!(check(&r, &dir, false).unwrap().contains("differs"));
    let e = check(&r, &dir, true).unwrap_err();
    assert!(e.contains("int8 checksum \"0000000000000000\""), "{e}");
    edit_golden(&dir, "sim", |g| {
        let v = g["metrics_int8"]["PQ"].as_f64().unwrap();
        g["metrics_int8"]["PQ"] = json!(v + 0.02);
    });
    let e = check(&r, &dir, false).unwrap_err();
    assert!(
        e.contains("int8 metric PQ:") && e.contains("int8 labels changed"),
        "{e}"
    );
    // Agreement falling more than 0.05 below golden.json's.
    write_case(&r, &dir);
    edit_golden(&dir, "sim", |g| {
        let v = g["agreement"]["LSTQ"].as_f64().unwrap();
        g["agreement"]["LSTQ"] = json!(v + 0.051);
    });
    let e = check(&r, &dir, false).unwrap_err();
    assert!(e.contains("int8-vs-f32 agreement LSTQ"), "{e}");
    // An int8 path much worse than f32 vs ground truth.
    let spec = r.spec;
    let mut qo = r.float_out.clone();
    for f in &mut qo {
        for c in f.class.iter_mut().take(N / 2) {
            *c = PANOPTIC_VOID;
        }
    }
    let worse = case_result(
        spec,
        r.source.clone(),
        r.gt.clone(),
        r.float_out.clone(),
        &qo,
        layers(),
    )
    .unwrap();
    write_case(&worse, &dir);
    let e = check(&worse, &dir, false).unwrap_err();
    assert!(e.contains("int8 mIoU") && e.contains("below f32"), "{e}");
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn handmade_files_and_their_errors() {
    let r = fake();
    let dir = scratch("files");
    // Missing torch files: --update says what to run.
    let e = update(&r, &dir).unwrap_err();
    assert!(
        e.contains("sim/torch.json: missing") && e.contains(TORCH_UPDATE),
        "{e}"
    );
    write_case(&r, &dir);
    std::fs::remove_file(dir.join("sim/torch.safetensors")).unwrap();
    let e = update(&r, &dir).unwrap_err();
    assert!(
        e.contains("sim/torch.safetensors: missing") && e.contains(TORCH_UPDATE),
        "{e}"
    );
    // Missing golden.json: --check says what to run.
    write_case(&r, &dir);
    std::fs::remove_file(dir.join("sim/golden.json")).unwrap();
    let e = check(&r, &dir, false).unwrap_err();
    assert!(
        e.contains("golden.json: missing") && e.contains("fourd golden --update"),
        "{e}"
    );
    // Torch files of other inputs: --update refuses, --check names them.
    write_case(&r, &dir);
    edit_torch_json(&dir, "sim", |t| {
        t.source[7] = "4096".into();
        t.config = "tiny".into();
    });
    let e = update(&r, &dir).unwrap_err();
    assert!(
        e.contains("torch.json: source") && e.contains("torch.json: config tiny"),
        "{e}"
    );
    let e = check(&r, &dir, false).unwrap_err();
    assert!(e.contains("golden.py's CASES"), "{e}");
    write_case(&r, &dir);
    edit_torch_out(&dir, "sim", |o| {
        o.pop();
    });
    let e = update(&r, &dir).unwrap_err();
    assert!(
        e.contains("torch.safetensors: 1 frames, fourd ran 2"),
        "{e}"
    );
    write_case(&r, &dir);
    edit_torch_out(&dir, "sim", |o| {
        o[1].class.pop();
        o[1].track_id.pop();
    });
    let e = check(&r, &dir, false).unwrap_err();
    assert!(e.contains("frame1.class has 1999 points"), "{e}");
    // torch.json as Python writes it: bare Infinity / NaN for an empty
    // layer's min / max; strings untouched.
    write_case(&r, &dir);
    let p = dir.join("sim/torch.json");
    let text = std::fs::read_to_string(&p).unwrap();
    let py = text
        .replacen("\"min\": null", "\"min\": Infinity", 1)
        .replacen("\"max\": null", "\"max\": -Infinity", 1)
        .replace("hand-made", "NaN Infinity");
    assert_ne!(py, text);
    std::fs::write(&p, &py).unwrap();
    let t = read_torch_json(&p).unwrap();
    assert_eq!(t.producer, "NaN Infinity");
    assert!(t.layers[2].min.is_nan() && t.layers[2].max.is_nan());
    update(&r, &dir).unwrap();
    check(&r, &dir, true).unwrap();
    // Bad torch.json fields name the file and the field.
    std::fs::write(&p, py.replacen("\"rms\": 1.5", "\"rms\": \"x\"", 1)).unwrap();
    let e = load_files(&dir, "sim", false).unwrap_err();
    assert!(
        e.contains("sim/torch.json: layers[0]: field \"rms\" is not a number"),
        "{e}"
    );
    std::fs::write(&p, "{").unwrap();
    let e = load_files(&dir, "sim", false).unwrap_err();
    assert!(e.contains("sim/torch.json: not valid JSON"), "{e}");
    // Bad torch.safetensors.
    write_case(&r, &dir);
    let s = dir.join("sim/torch.safetensors");
    let bad = |tensors: &[(&str, &str, Vec<usize>, Vec<u8>)]| -> String {
        std::fs::write(&s, raw_safetensors(tensors)).unwrap();
        load_files(&dir, "sim", false).unwrap_err()
    };
    let i16s = |v: &[i16]| v.iter().flat_map(|x| x.to_le_bytes()).collect::<Vec<_>>();
    let i32s = |v: &[i32]| v.iter().flat_map(|x| x.to_le_bytes()).collect::<Vec<_>>();
    let e = bad(&[
        ("frame0.class", "I32", vec![2], i32s(&[1, 2])),
        ("frame0.track_id", "I32", vec![2], i32s(&[0, 0])),
    ]);
    assert!(
        e.contains("tensor frame0.class: element type I32, expected I16"),
        "{e}"
    );
    let e = bad(&[("frame0.class", "I16", vec![2], i16s(&[1, 2]))]);
    assert!(e.contains("frame0.class without frame0.track_id"), "{e}");
    let e = bad(&[
        ("frame0.class", "I16", vec![2], i16s(&[1, -2])),
        ("frame0.track_id", "I32", vec![2], i32s(&[0, 0])),
    ]);
    assert!(e.contains("frame0.class[1] = -2: not a class"), "{e}");
    let e = bad(&[
        ("frame0.class", "I16", vec![1, 2], i16s(&[1, 2])),
        ("frame0.track_id", "I32", vec![2], i32s(&[0, 0])),
    ]);
    assert!(e.contains("frame0.class: shape [1, 2]"), "{e}");
    let e = bad(&[
        ("frame0.class", "I16", vec![2], i16s(&[1, 2])),
        ("frame0.track_id", "I32", vec![2], i32s(&[0, -1])),
        ("frame2.class", "I16", vec![1], i16s(&[1])),
    ]);
    assert!(
        e.contains("frame0.track_id[1] = -1: negative track id"),
        "{e}"
    );
    let e = bad(&[
        ("frame0.class", "I16", vec![2], i16s(&[1, -1])),
        ("frame0.track_id", "I32", vec![2], i32s(&[0, 0])),
        ("frame2.class", "I16", vec![1], i16s(&[1])),
    ]);
    assert!(e.contains("unexpected tensors [\"frame2.class\"]"), "{e}");
    std::fs::write(&s, b"garbage!garbage!").unwrap();
    let e = load_files(&dir, "sim", false).unwrap_err();
    assert!(
        e.contains("sim/torch.safetensors: not a valid safetensors file"),
        "{e}"
    );
    std::fs::remove_dir_all(&dir).ok();
}

/// A safetensors file of `(name, dtype, shape, little-endian bytes)`.
fn raw_safetensors(tensors: &[(&str, &str, Vec<usize>, Vec<u8>)]) -> Vec<u8> {
    let mut header = serde_json::Map::new();
    let mut data = Vec::new();
    for (name, dtype, shape, bytes) in tensors {
        let start = data.len();
        data.extend_from_slice(bytes);
        header.insert(
            name.to_string(),
            json!({"dtype": dtype, "shape": shape, "data_offsets": [start, data.len()]}),
        );
    }
    let mut h = serde_json::to_vec(&Value::Object(header)).unwrap();
    h.resize(h.len().next_multiple_of(8), b' ');
    let mut out = (h.len() as u64).to_le_bytes().to_vec();
    out.extend(h);
    out.extend(data);
    out
}

// ------------------------------------------------------- the committed cases

/// Runs `case`, checks it against the committed files, then shows that a
/// tampered copy of each file fails the check, naming what was changed.
fn committed_case(case: &str, exact_int8: bool) -> CaseResult {
    let t0 = std::time::Instant::now();
    let r = run_case(case, &data_dir(), 2).unwrap();
    println!(
        "{} ({:.1} s)",
        check(&r, &golden_dir(), exact_int8).unwrap_or_else(|e| panic!("{e}")),
        t0.elapsed().as_secs_f64()
    );
    let tmp = scratch(case);
    // 1. One layer mean in torch.json, 10x the parity bound off.
    copy_case(case, &tmp);
    let mut name = String::new();
    edit_torch_json(&tmp, case, |t| {
        let l = t.layers.iter_mut().filter(|l| l.rms > 0.0).nth(5).unwrap();
        l.mean += 10.0 * PARITY_REL * l.rms;
        name = l.name.clone();
    });
    let e = check(&r, &tmp, exact_int8).unwrap_err();
    assert!(e.contains(&format!("layer {name}: f32 mean")), "{e}");
    // 2. One class in torch.safetensors, on 0.2 % of the points.
    copy_case(case, &tmp);
    let set = r.spec.config.classes;
    let points: usize = r.float_out.iter().map(|f| f.class.len()).sum();
    edit_torch_out(&tmp, case, |o| {
        for c in o[0].class.iter_mut().take(points / 500 + 1) {
            *c = other_class(*c, set);
        }
    });
    let e = check(&r, &tmp, exact_int8).unwrap_err();
    assert!(
        e.contains("f32 classes:") && e.contains(&format!("{case}/torch.safetensors")),
        "{e}"
    );
    // 3. One int8 metric in golden.json, beyond MAX_INT8_DROP.
    copy_case(case, &tmp);
    edit_golden(&tmp, case, |g| {
        let v = g["metrics_int8"]["PQ"].as_f64().unwrap();
        g["metrics_int8"]["PQ"] = json!(v + 0.1);
    });
    let e = check(&r, &tmp, exact_int8).unwrap_err();
    assert!(e.contains("int8 metric PQ:"), "{e}");
    // 4. Another int8 checksum: allowed, unless the check is exact.
    copy_case(case, &tmp);
    edit_golden(&tmp, case, |g| {
        g["int8_checksum"] = json!("0000000000000000")
    });
    assert!(check(&r, &tmp, false).unwrap().contains("differs"));
    let e = check(&r, &tmp, true).unwrap_err();
    assert!(e.contains("int8 checksum"), "{e}");
    // 5. A missing golden folder says how to make one.
    let e = check(&r, &tmp.join("nowhere"), false).unwrap_err();
    assert!(e.contains(TORCH_UPDATE), "{e}");
    // 6. torch.json of another model.
    copy_case(case, &tmp);
    edit_torch_json(&tmp, case, |t| t.model = "models/other.safetensors".into());
    let e = check(&r, &tmp, exact_int8).unwrap_err();
    assert!(
        e.contains("torch.json: model models/other.safetensors"),
        "{e}"
    );
    std::fs::remove_dir_all(&tmp).ok();
    r
}

#[test]
fn sim_matches_golden_and_tampering_fails() {
    committed_case("sim", true);
}

#[test]
fn tiny_sim_matches_golden_and_tampering_fails() {
    committed_case("tiny_sim", true);
}

#[test]
fn kitti_matches_golden_and_tampering_fails() {
    committed_case("kitti", false);
}

/// The trained case: fourd matches PyTorch on the shipped model, and that
/// model's predictions are a trained model's (several classes, mIoU well
/// above an untrained model's ~0), so its labels and metrics carry signal.
#[test]
fn trained_sim_matches_golden_and_tampering_fails() {
    let spec = case_by_name("trained_sim").unwrap();
    assert!(matches!(spec.weights, CaseWeights::Shipped(_)));
    assert_eq!(
        spec.engine_config().score_threshold,
        spec.config.score_threshold
    );
    let r = committed_case("trained_sim", true);
    let torch = read_torch_outputs(&golden_dir().join("trained_sim/torch.safetensors")).unwrap();
    let mut classes: Vec<u16> = torch
        .iter()
        .flat_map(|f| f.class.iter().copied())
        .filter(|&c| c != PANOPTIC_VOID)
        .collect();
    classes.sort_unstable();
    classes.dedup();
    assert!(
        classes.len() >= 5,
        "PyTorch predicts only classes {classes:?}"
    );
    let g: Value = serde_json::from_str(
        &std::fs::read_to_string(golden_dir().join("trained_sim/golden.json")).unwrap(),
    )
    .unwrap();
    let miou = g["metrics_torch"]["mIoU"].as_f64().unwrap();
    assert!(miou > 0.2, "metrics_torch mIoU {miou}");
    let f32_miou = r.float_metrics.as_ref().unwrap().to_json()["mIoU"]
        .as_f64()
        .unwrap();
    assert!(f32_miou > 0.2, "fourd f32 mIoU {f32_miou}");
    // The exemption hides nothing but its own keys' int8 drops: with it
    // removed, the check passes or names only those.
    let mut strict = r.clone();
    strict.spec = Box::leak(Box::new(GoldenCase {
        int8_drop_exempt: &[],
        ..*spec
    }));
    if let Err(e) = check(&strict, &golden_dir(), true) {
        let problems: Vec<&str> = e.lines().skip(1).map(str::trim).collect();
        assert!(!problems.is_empty(), "{e}");
        for l in problems {
            assert!(
                spec.int8_drop_exempt
                    .iter()
                    .any(|k| l.starts_with(&format!("int8 {k} ")) && l.contains("below f32")),
                "{e}"
            );
        }
    }
}

#[test]
fn shipped_model_of_another_config_is_refused() {
    static WRONG: GoldenCase = GoldenCase {
        name: "wrong",
        config: fourd_core::config::Config::tiny().with_classes(ClassSet::NuScenes),
        weights: CaseWeights::Shipped("models/small.safetensors"),
        source: fourd_harness::golden::CaseSource::Sim {
            seed: 1,
            frames: 1,
            cameras: 1,
        },
        max_points: 1024,
        int8_drop_exempt: &[],
    };
    let e = WRONG.float_model().unwrap_err();
    assert!(
        e.contains("a small model, the case's config is tiny"),
        "{e}"
    );
    let e = GoldenCase {
        weights: CaseWeights::Shipped("models/missing.safetensors"),
        ..WRONG
    }
    .float_model()
    .unwrap_err();
    assert!(e.contains("models/missing.safetensors"), "{e}");
}
