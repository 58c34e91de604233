//! A [`Config`] as JSON: `fourd config NAME --json`, the `fourd.config`
//! metadata of `fourd trace` files, and `train/fourd_torch/configs/*.json`
//! (read by `train/fourd_torch/config.py`; `tests/torch_config.rs` checks
//! the committed files equal the presets, so the two sides cannot drift).
//!
//! Schema (keys in this order):
//! `{"name", "d_model", "widths": [9], "queries", "heads", "ffn",
//! "backbone": "resnet18"|"resnet50", "image_width", "classes":
//! "nuscenes"|"semantickitti", "num_classes", "num_things", "t_hist",
//! "voxel_size", "max_range", "score_threshold", "tam_threshold",
//! "capacities": {"max_points", "max_voxels": [5], "max_cameras",
//! "max_image": [width, height], "max_projections", "max_tracks"}}`.
//!
//! f32 fields are written as the shortest decimal that reads back to the
//! same f32 (`0.1`, not `0.10000000149011612`), so Python reads the value
//! the Rust preset was written with.

use fourd_core::config::{Config, ImageBackbone};
use serde::Serialize;

use crate::options::{class_set_name, config_with_classes};

#[derive(Serialize)]
struct CapacitiesJson {
    max_points: usize,
    max_voxels: [usize; 5],
    max_cameras: usize,
    max_image: [usize; 2],
    max_projections: usize,
    max_tracks: usize,
}

#[derive(Serialize)]
struct ConfigJson<'a> {
    name: &'a str,
    d_model: usize,
    widths: [usize; 9],
    queries: usize,
    heads: usize,
    ffn: usize,
    backbone: &'static str,
    image_width: usize,
    classes: &'static str,
    num_classes: usize,
    num_things: usize,
    t_hist: usize,
    voxel_size: f32,
    max_range: f32,
    score_threshold: f32,
    tam_threshold: f32,
    capacities: CapacitiesJson,
}

/// The schema name of an image backbone (`resnet18`, `resnet50`).
pub const fn backbone_name(b: ImageBackbone) -> &'static str {
    match b {
        ImageBackbone::ResNet18 => "resnet18",
        ImageBackbone::ResNet50 => "resnet50",
    }
}

fn to_json(cfg: &Config) -> ConfigJson<'_> {
    let c = &cfg.capacities;
    ConfigJson {
        name: cfg.name,
        d_model: cfg.d_model,
        widths: cfg.widths,
        queries: cfg.queries,
        heads: cfg.heads,
        ffn: cfg.ffn,
        backbone: backbone_name(cfg.backbone),
        image_width: cfg.image_width,
        classes: class_set_name(cfg.classes),
        num_classes: cfg.classes.classes(),
        num_things: cfg.classes.things(),
        t_hist: cfg.t_hist,
        voxel_size: cfg.voxel_size,
        max_range: cfg.max_range,
        score_threshold: cfg.score_threshold,
        tam_threshold: cfg.tam_threshold,
        capacities: CapacitiesJson {
            max_points: c.max_points,
            max_voxels: c.max_voxels,
            max_cameras: c.max_cameras,
            max_image: [c.max_image.0, c.max_image.1],
            max_projections: c.max_projections,
            max_tracks: c.max_tracks,
        },
    }
}

/// `cfg` as pretty-printed JSON in the schema of the module docs, with a
/// trailing newline (the exact bytes of `train/fourd_torch/configs/*.json`).
pub fn config_json(cfg: &Config) -> Result<String, String> {
    let mut s = serde_json::to_string_pretty(&to_json(cfg))
        .map_err(|e| format!("config {} as JSON: {e}", cfg.name))?;
    s.push('\n');
    Ok(s)
}

/// `fourd config NAME [--classes SET] [--json]`: the JSON, or without
/// `json` one `key: value` line per field in schema order (capacities
/// prefixed `capacities.`).
pub fn run_config(name: &str, classes: Option<&str>, json: bool) -> Result<String, String> {
    let cfg = config_with_classes(name, classes)?;
    if json {
        // The CLI prints with println!, which adds the newline.
        return Ok(config_json(&cfg)?.trim_end().to_string());
    }
    let j = to_json(&cfg);
    let c = &j.capacities;
    let lines = [
        format!("name: {}", j.name),
        format!("d_model: {}", j.d_model),
        format!("widths: {:?}", j.widths),
        format!("queries: {}", j.queries),
        format!("heads: {}", j.heads),
        format!("ffn: {}", j.ffn),
        format!("backbone: {}", j.backbone),
        format!("image_width: {}", j.image_width),
        format!("classes: {}", j.classes),
        format!("num_classes: {}", j.num_classes),
        format!("num_things: {}", j.num_things),
        format!("t_hist: {}", j.t_hist),
        format!("voxel_size: {}", j.voxel_size),
        format!("max_range: {}", j.max_range),
        format!("score_threshold: {}", j.score_threshold),
        format!("tam_threshold: {}", j.tam_threshold),
        format!("capacities.max_points: {}", c.max_points),
        format!("capacities.max_voxels: {:?}", c.max_voxels),
        format!("capacities.max_cameras: {}", c.max_cameras),
        format!("capacities.max_image: {:?}", c.max_image),
        format!("capacities.max_projections: {}", c.max_projections),
        format!("capacities.max_tracks: {}", c.max_tracks),
    ];
    Ok(lines.join("\n"))
}
