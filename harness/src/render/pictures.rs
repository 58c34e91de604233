//! The pictures of a `fourd demo` report folder: per frame a bird's-eye
//! view of ground truth, float and int8 predictions side by side
//! (`bev_NNN.png`), and the per-layer SQNR chart (`sqnr.png`).

use std::path::{Path, PathBuf};

use crate::eval::{EvalReport, EvalRun, Sequence};

/// One bird's-eye-view panel: title, points `[x, y, z, i]`, packed labels
/// (the shape `render::bev_panel_png` takes).
pub type Panel<'a> = (&'static str, &'a [[f32; 4]], &'a [u32]);

/// The bird's-eye-view panels of frame `k`: ground truth (when the drive
/// has it), float and int8 predictions, each the frame's points
/// `[x, y, z, i]` (sensor frame) with packed labels in the file encoding of
/// the config's class set.
pub fn frame_panels<'a>(seq: &'a Sequence, run: &'a EvalRun, k: usize) -> Vec<Panel<'a>> {
    let pts: &[[f32; 4]] = &seq.scans[k].points;
    let mut v = Vec::new();
    if let Some(g) = seq.gt.as_ref().and_then(|g| g.get(k)) {
        v.push(("ground truth", pts, g.as_slice()));
    }
    v.push(("float", pts, run.float_labels[k].as_slice()));
    v.push(("int8", pts, run.int8_labels[k].as_slice()));
    v
}

/// Per layer `(name, SQNR dB)` for the SQNR chart (infinite: identical).
pub fn sqnr_series(report: &EvalReport) -> Vec<(String, f64)> {
    report
        .layers
        .iter()
        .map(|l| (l.name.clone(), l.sqnr_db))
        .collect()
}

/// Metres each side of the sensor in the bird's-eye views.
pub const BEV_EXTENT_M: f32 = 40.0;
/// Pixels per bird's-eye-view panel side.
pub const BEV_PANEL_PX: u32 = 512;
/// The SQNR chart's threshold line (the engine tests' per-layer bound).
pub const SQNR_THRESHOLD_DB: f64 = 10.0;

/// Writes `bev_NNN.png` per frame (ground truth | float | int8) and
/// `sqnr.png` (per-layer SQNR) into `dir`; returns the paths.
pub fn write_pictures(dir: &Path, seq: &Sequence, run: &EvalRun) -> Result<Vec<PathBuf>, String> {
    let set = run.report.config.classes;
    let mut out = Vec::new();
    let mut write = |name: String, png: Vec<u8>| -> Result<(), String> {
        let p = dir.join(name);
        std::fs::write(&p, png).map_err(|e| format!("writing {}: {e}", p.display()))?;
        out.push(p);
        Ok(())
    };
    for k in 0..seq.scans.len() {
        let panels = frame_panels(seq, run, k);
        let png = super::bev_panel_png(&panels, set, BEV_EXTENT_M, BEV_PANEL_PX)
            .map_err(|e| format!("frame {k} picture: {e}"))?;
        write(format!("bev_{k:03}.png"), png)?;
    }
    let series = sqnr_series(&run.report);
    if !series.is_empty() {
        let png = super::sqnr_chart_png(&series, SQNR_THRESHOLD_DB, 1600, 640)
            .map_err(|e| format!("SQNR chart: {e}"))?;
        write("sqnr.png".into(), png)?;
    }
    Ok(out)
}
