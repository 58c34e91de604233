//! The PyTorch reference's configs (`train/fourd_torch/configs/*.json`,
//! read by `train/fourd_torch/config.py`) are exactly `fourd config NAME
//! --json` of the Rust presets (nuScenes classes), so the two
//! implementations cannot drift apart on a size. Regenerate with
//! `FOURD_UPDATE_DOCS=1 cargo test --test torch_config` (or
//! `fourd config NAME --json > train/fourd_torch/configs/NAME.json`).
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::path::PathBuf;

use fourd_core::config::{ClassSet, Config};
use fourd_harness::config_json::{config_json, run_config};

fn configs_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("train/fourd_torch/configs")
}

/// The schema's keys, in order (train/fourd_torch/config.py's fields).
const KEYS: [&str; 17] = [
    "name",
    "d_model",
    "widths",
    "queries",
    "heads",
    "ffn",
    "backbone",
    "image_width",
    "classes",
    "num_classes",
    "num_things",
    "t_hist",
    "voxel_size",
    "max_range",
    "score_threshold",
    "tam_threshold",
    "capacities",
];
const CAPACITY_KEYS: [&str; 6] = [
    "max_points",
    "max_voxels",
    "max_cameras",
    "max_image",
    "max_projections",
    "max_tracks",
];

/// The top-level keys of a pretty-printed object, in text order.
fn keys_in_order(text: &str, indent: &str) -> Vec<String> {
    text.lines()
        .filter_map(|l| l.strip_prefix(indent))
        .filter(|l| l.starts_with('"'))
        .filter_map(|l| l.split('"').nth(1).map(str::to_string))
        .collect()
}

#[test]
fn committed_configs_equal_the_presets() {
    let update = std::env::var("FOURD_UPDATE_DOCS").is_ok_and(|v| v == "1");
    for cfg in [
        Config::tiny(),
        Config::small(),
        Config::embedded(),
        Config::paper(),
    ] {
        let want = config_json(&cfg).unwrap();
        let path = configs_dir().join(format!("{}.json", cfg.name));
        if update {
            std::fs::write(&path, &want).unwrap();
        }
        let got =
            std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        assert!(
            got == want,
            "{} differs from `fourd config {} --json`; regenerate with \
             FOURD_UPDATE_DOCS=1 cargo test --test torch_config\n--- committed\n{got}\n--- preset\n{want}",
            path.display(),
            cfg.name
        );
    }
}

#[test]
fn schema_keys_values_and_f32_spelling() {
    let cfg = Config::embedded();
    let text = config_json(&cfg).unwrap();
    assert!(text.ends_with("}\n"));
    assert_eq!(keys_in_order(&text, "  "), KEYS);
    assert_eq!(keys_in_order(&text, "    "), CAPACITY_KEYS);
    // f32 fields as the shortest decimal of the f32 (what Python reads).
    assert!(text.contains("\"voxel_size\": 0.1,"), "{text}");
    assert!(text.contains("\"score_threshold\": 0.3,"), "{text}");
    let v: serde_json::Value = serde_json::from_str(&text).unwrap();
    assert_eq!(v["name"], "embedded");
    assert_eq!(v["d_model"], 64);
    assert_eq!(
        v["widths"],
        serde_json::json!([16, 16, 32, 64, 128, 128, 64, 48, 48])
    );
    assert_eq!(v["backbone"], "resnet18");
    assert_eq!(v["classes"], "nuscenes");
    assert_eq!(
        (v["num_classes"].as_u64(), v["num_things"].as_u64()),
        (Some(16), Some(10))
    );
    assert_eq!(v["capacities"]["max_image"], serde_json::json!([428, 240]));
    assert_eq!(
        v["capacities"]["max_voxels"],
        serde_json::json!(cfg.capacities.max_voxels)
    );
    let p: serde_json::Value =
        serde_json::from_str(&config_json(&Config::paper()).unwrap()).unwrap();
    assert_eq!(p["backbone"], "resnet50");
    assert_eq!(p["capacities"]["max_tracks"], 400);
}

#[test]
fn cli_classes_option_and_bad_names() {
    let k: serde_json::Value =
        serde_json::from_str(&run_config("tiny", Some("semantickitti"), true).unwrap()).unwrap();
    assert_eq!(k["classes"], "semantickitti");
    assert_eq!(
        (k["num_classes"].as_u64(), k["num_things"].as_u64()),
        (Some(19), Some(8))
    );
    let want = config_json(&Config::tiny().with_classes(ClassSet::SemanticKitti)).unwrap();
    assert_eq!(
        run_config("tiny", Some("semantickitti"), true).unwrap(),
        want.trim_end()
    );
    // The table form lists every field, capacities prefixed.
    let table = run_config("tiny", None, false).unwrap();
    assert!(table.contains("d_model: 16"), "{table}");
    assert!(table.contains("capacities.max_points: 4096"), "{table}");
    let e = run_config("huge", None, true).unwrap_err();
    assert!(e.contains("huge") && e.contains("tiny"), "{e}");
    let e = run_config("tiny", Some("kitti"), true).unwrap_err();
    assert!(
        e.contains("--classes") && e.contains("semantickitti"),
        "{e}"
    );
}
