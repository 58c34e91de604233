//! `fourd metrics --gt DIR --pred DIR [--dataset semantickitti|nuscenes]
//! [--min-points N] [--json]`: the devkit metrics of a folder of predicted
//! `.label` files against a folder of ground-truth ones
//! ([`crate::metrics::evaluate_dirs`]).

use std::path::PathBuf;

use crate::metrics::{dataset_by_name, default_min_points, evaluate_dirs};

/// Arguments of `fourd metrics`.
#[derive(clap::Args, Clone, Debug)]
pub struct MetricsArgs {
    /// Ground-truth folder of NNNNNN.label files (e.g. a sequence's labels/).
    #[arg(long)]
    pub gt: PathBuf,
    /// Prediction folder with the same NNNNNN.label names.
    #[arg(long)]
    pub pred: PathBuf,
    /// Class set: semantickitti (raw ids, learning map applied to both
    /// sides) or nuscenes (class ids 0..=16 in the low 16 bits).
    #[arg(long, default_value = "semantickitti")]
    pub dataset: String,
    /// Minimum points of a segment (default: the devkit's, 50 for
    /// SemanticKITTI, 15 for nuScenes).
    #[arg(long)]
    pub min_points: Option<usize>,
    /// Print the report as one JSON object instead of a table.
    #[arg(long)]
    pub json: bool,
}

/// `fourd metrics`: the table, or the JSON object with `--json`.
pub fn run(args: &MetricsArgs) -> Result<String, String> {
    let set = dataset_by_name(&args.dataset)?;
    let min_points = args.min_points.unwrap_or(default_min_points(set));
    let report = evaluate_dirs(&args.gt, &args.pred, set, min_points, !args.json)?;
    Ok(if args.json {
        serde_json::to_string_pretty(&report.to_json()).map_err(|e| e.to_string())?
    } else {
        report.table()
    })
}
