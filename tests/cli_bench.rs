//! `fourd bench` as the CLI runs it (the real clap definitions and the
//! library entry point): the whole-clip JSON on a tiny simulated clip and
//! on the nuScenes sample, the `--kernels` JSON at reduced sizes, and bad
//! input naming the flag or file. No timed assertions: only that the
//! figures are there, positive and consistent.

use fourd_core::config::Config;
use fourd_core::engine::Engine;
use fourd_core::graph::backend::{F32Backend, I8Backend};
use fourd_core::graph::image::image_encoder_macs;
use fourd_core::isa::{Isa, IsaKind};
use fourd_harness::cmd::bench::{bench_json, parse};
use fourd_harness::eval::seeded_config;
use fourd_testkit::data::data_dir;
use serde_json::Value;

fn bench(argv: &[&str]) -> Result<Value, String> {
    bench_json(&parse(argv)?, false)
}

fn f(v: &Value, what: &str) -> f64 {
    v.as_f64()
        .unwrap_or_else(|| panic!("{what} is not a number: {v}"))
}

/// The checks every whole-clip JSON passes.
fn check_clip(j: &Value, threads: u64) {
    assert_eq!(j["mode"], "clip");
    let l = &j["latency_ms"];
    let (p50, p90, max) = (
        f(&l["p50"], "p50"),
        f(&l["p90"], "p90"),
        f(&l["max"], "max"),
    );
    assert!(0.0 < p50 && p50 <= p90 && p90 <= max, "{l}");
    assert!(f(&l["min"], "min") <= p50);
    assert!(!l["runs_ms"].as_array().unwrap().is_empty());
    assert!(j["macs_per_step"].as_u64().unwrap() > 0);
    assert!(f(&j["gmacs_per_s"], "gmacs_per_s") > 0.0);
    assert_eq!(j["outputs_identical"], true);
    assert_eq!(j["threads"], threads);
    // The profile: layers with times and MACs that add up.
    let p = &j["profile"];
    let layers = p["layers"].as_array().unwrap();
    assert!(layers.len() > 20, "{} layers", layers.len());
    let sum: f64 = layers.iter().map(|l| f(&l["ms"], "layer ms")).sum();
    let step = f(&p["step_ms"], "step_ms");
    assert!(
        (sum - step).abs() <= 1e-6 * step.max(1.0),
        "{sum} vs {step}"
    );
    let macs: u64 = layers.iter().map(|l| l["macs"].as_u64().unwrap()).sum();
    assert_eq!(Some(macs), j["macs_per_step"].as_u64());
    let ops = p["ops"].as_array().unwrap();
    for want in ["linear", "sparse conv subm k3", "attention"] {
        let op = ops
            .iter()
            .find(|o| o["op"] == want)
            .unwrap_or_else(|| panic!("no op {want} in {p}"));
        assert!(op["macs"].as_u64().unwrap() > 0, "{want} has no MACs");
    }
    // Slowest first.
    let ms: Vec<f64> = layers.iter().map(|l| f(&l["ms"], "ms")).collect();
    assert!(ms.windows(2).all(|w| w[0] >= w[1]));
    let g = &j["geometry"];
    assert!(g["subm3_pairs"][0].as_u64().unwrap() >= g["voxels"][0].as_u64().unwrap());
    // The machine.
    let m = &j["machine"];
    let date = m["date"].as_str().unwrap();
    assert_eq!(date.len(), 10, "{date}");
    assert_eq!(&date[4..5], "-");
    assert_eq!(m["threads"], serde_json::json!([threads]));
    assert!(m["logical_cpus"].as_u64().unwrap() >= 1);
}

#[test]
fn clip_json_on_a_tiny_simulated_clip() {
    let j = bench(&[
        "--config", "tiny", "--sim", "1", "--runs", "2", "--warmup", "1", "--json",
    ])
    .unwrap();
    check_clip(&j, 2);
    assert_eq!(j["precision"], "int8");
    assert_eq!(j["latency_ms"]["runs_ms"].as_array().unwrap().len(), 2);
    assert_eq!(j["profile"]["runs"], 3);
    // The seeded model runs at the seeded score threshold; the arena is
    // what the engine asks for.
    let (cfg, _) = seeded_config(&Config::tiny());
    assert_eq!(
        j["arena_bytes"].as_u64(),
        Some(Engine::<I8Backend>::arena_bytes_for(&cfg, 2) as u64)
    );
    // Two scans (frame 1 with frame 0) and one camera.
    assert!(j["points"][1].as_u64().unwrap() > 0);
    assert_eq!(j["cameras"], 1);

    let jf = bench(&[
        "--config",
        "tiny",
        "--sim",
        "1",
        "--precision",
        "f32",
        "--runs",
        "1",
        "--warmup",
        "0",
        "--profile-runs",
        "1",
        "--threads",
        "1",
    ])
    .unwrap();
    check_clip(&jf, 1);
    assert_eq!(jf["precision"], "f32");
    assert_eq!(
        jf["arena_bytes"].as_u64(),
        Some(Engine::<F32Backend>::arena_bytes_for(&cfg, 1) as u64)
    );
    // The same clip and graph: the same MACs in both precisions.
    assert_eq!(jf["macs_per_step"], j["macs_per_step"]);
}

#[test]
fn clip_json_on_the_nuscenes_sample_with_cam_front() {
    let data = data_dir();
    let j = bench(&[
        "--config",
        "tiny",
        "--data",
        data.to_str().unwrap(),
        "--runs",
        "1",
        "--warmup",
        "0",
        "--profile-runs",
        "1",
        "--json",
    ])
    .unwrap();
    check_clip(&j, 2);
    assert_eq!(j["cameras"], 1);
    assert_eq!(j["points"][1], 0, "one scan");
    assert!(j["source"].as_str().unwrap().contains("nuscenes"));
    // The image encoder ran, and its layers' MACs are what the graph
    // counts for one image (every convolution, padded taps).
    let cfg = Config::tiny();
    let (w, h) = cfg.capacities.max_image;
    let image_macs: u64 = j["profile"]["layers"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|l| l["name"].as_str().unwrap().starts_with("image."))
        .map(|l| l["macs"].as_u64().unwrap())
        .sum();
    assert_eq!(image_macs, image_encoder_macs(&cfg, h, w).unwrap());
}

#[test]
fn kernels_json_at_reduced_sizes() {
    let data = data_dir();
    let j = bench(&[
        "--kernels",
        "--runs",
        "1",
        "--json",
        "--kernel-scale",
        "0.01",
        "--data",
        data.to_str().unwrap(),
    ])
    .unwrap();
    assert_eq!(j["mode"], "kernels");
    let rows = j["kernels"].as_array().unwrap();
    // 2 linear + 4 sparse + 2 conv2d + 2 attention, on 1 and 2 threads.
    assert_eq!(rows.len(), 20);
    for r in rows {
        assert!(r["macs"].as_u64().unwrap() > 0, "{r}");
        assert!(f(&r["gmacs_per_s"], "gmacs_per_s") > 0.0, "{r}");
        assert!(f(&r["median_ms"], "median_ms") >= f(&r["min_ms"], "min_ms"));
    }
    for t in [1, 2] {
        assert_eq!(rows.iter().filter(|r| r["threads"] == t).count(), 10);
    }
    let si = &j["sparse_input"];
    let pairs = si["pairs"].as_u64().unwrap();
    assert!(pairs >= si["voxels"].as_u64().unwrap() && pairs > 0, "{si}");
    for ch in [32u64, 64] {
        let row = rows
            .iter()
            .find(|r| {
                r["kernel"] == "sparse conv subm k3"
                    && r["shape"]
                        .as_str()
                        .unwrap()
                        .ends_with(&format!("{ch} -> {ch}"))
            })
            .unwrap();
        assert_eq!(row["macs"].as_u64(), Some(pairs * ch * ch));
    }
    let lin = rows.iter().find(|r| r["kernel"] == "linear").unwrap();
    assert_eq!(lin["macs"].as_u64(), Some(655 * 128 * 128));
    assert_eq!(j["machine"]["threads"], serde_json::json!([1, 2]));
}

/// Every ISA this machine has gives the scalar kernels' output bits on a
/// whole clip, int8 and f32 (the cross-ISA whole-network check).
#[test]
fn every_isa_gives_the_scalar_outputs() {
    for precision in ["int8", "f32"] {
        let run = |isa: &str| {
            let j = bench(&[
                "--config",
                "tiny",
                "--sim",
                "2",
                "--precision",
                precision,
                "--runs",
                "1",
                "--warmup",
                "0",
                "--profile-runs",
                "1",
                "--isa",
                isa,
                "--json",
            ])
            .unwrap();
            assert_eq!(j["machine"]["isa"], isa);
            j["output_checksum"].as_str().unwrap().to_string()
        };
        let scalar = run("scalar");
        for kind in IsaKind::ALL {
            if Isa::available(kind).is_some() {
                assert_eq!(run(kind.name()), scalar, "{precision} on {kind}");
            }
        }
    }
}

#[test]
fn bad_input_names_the_flag_or_file() {
    let tmp = std::env::temp_dir().join(format!("fourd-cli-bench-{}", std::process::id()));
    std::fs::create_dir_all(&tmp).unwrap();
    let garbage = tmp.join("garbage.bin");
    std::fs::write(&garbage, b"not a model").unwrap();
    let g = garbage.to_str().unwrap();
    let missing = tmp.join("missing");
    let m = missing.to_str().unwrap();
    let cases: Vec<(Vec<&str>, &[&str])> = vec![
        (
            vec!["--config", "huge", "--sim", "1"],
            &["--config", "huge"],
        ),
        (vec!["--model", m, "--sim", "1"], &["--model", "missing"]),
        (
            vec!["--model", g, "--sim", "1"],
            &["--model", "garbage.bin"],
        ),
        (
            vec!["--blob", g, "--sim", "1"],
            &["--blob", "not a fourd model blob"],
        ),
        (
            vec!["--blob", g, "--precision", "f32"],
            &["--blob", "--model"],
        ),
        (vec!["--data", m], &["--data", "no such"]),
        (
            vec!["--data", tmp.to_str().unwrap()],
            &["--data", "neither"],
        ),
        (
            vec!["--precision", "int4", "--sim", "1"],
            &["--precision", "int4"],
        ),
        (
            vec!["--runs", "0", "--sim", "1", "--config", "tiny"],
            &["--runs 0"],
        ),
        (vec!["--threads", "0", "--sim", "1"], &["--threads 0"]),
        (
            vec!["--cameras", "3", "--config", "tiny", "--sim", "1"],
            &["--cameras"],
        ),
        (vec!["--kernels", "--data", m], &["--data", "scan 0"]),
        (
            vec!["--kernels", "--kernel-scale", "2"],
            &["--kernel-scale"],
        ),
        (vec!["--kernels", "--sim", "1"], &["--sim"]),
        (vec!["--model", g, "--blob", g], &["--model", "--blob"]),
        (
            vec!["--isa", "avx1024", "--sim", "1"],
            &["--isa", "avx1024", "native"],
        ),
    ];
    for (argv, want) in cases {
        let e = bench(&argv).expect_err(&format!("{argv:?} should fail"));
        for w in want {
            assert!(e.contains(w), "{argv:?}: {e:?} does not name {w:?}");
        }
    }
    std::fs::remove_dir_all(&tmp).unwrap();
}
