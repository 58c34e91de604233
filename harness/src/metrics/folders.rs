//! The metrics of a folder of predicted `.label` files against a folder of
//! ground-truth ones, frame by frame in name order, as one sequence (what
//! `fourd metrics` prints).

use std::path::Path;

use fourd_core::config::ClassSet;

use super::{Evaluator, MetricsReport};
use crate::labels::{pair_label_dirs, read_labels, read_labels_expect};

/// Evaluates the label folders `gt` and `pred` (the same `NNNNNN.label`
/// names) of class set `set` into a report; `progress` shows a bar.
pub fn evaluate_dirs(
    gt: &Path,
    pred: &Path,
    set: ClassSet,
    min_points: usize,
    progress: bool,
) -> Result<MetricsReport, String> {
    let pairs = pair_label_dirs(gt, pred)?;
    let bar = crate::options::bar(pairs.len(), "metrics (frames)", progress);
    let mut ev = Evaluator::new(set, min_points);
    for (g, p) in &pairs {
        let gt = read_labels(g)?;
        let of = format!("the ground truth {}", g.display());
        let pred = read_labels_expect(p, gt.len(), &of)?;
        ev.add_frame_named(
            &gt,
            &g.display().to_string(),
            &pred,
            &p.display().to_string(),
        )?;
        bar.inc(1);
    }
    bar.finish_and_clear();
    Ok(ev.report())
}
