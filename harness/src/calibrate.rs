//! Calibration of a float model into the int8 model blob, with a report
//! (what `fourd calibrate` runs): the calibration data, the ranges, the
//! optional sensitivity sweep and layers kept in f32, the blob, and the
//! layer-by-layer comparison of the int8 engine with the f32 one.

use std::path::{Path, PathBuf};

use fourd_core::config::Config;
use fourd_core::engine::Clip;
use fourd_core::exec::Sequential;
use fourd_core::model::Precision;
use fourd_quant::RangeMethod;

use crate::clips::{camera_inputs, scan, CalibData, OwnedCamera, OwnedScan};
use crate::compare::lockstep_tensors;
use crate::data::{read_kitti_drive, read_nuscenes_sample, DriveRead};

/// Reads up to `clips` scans from `data`: a SemanticKITTI sequence folder
/// (has `velodyne/`) or a nuScenes sample folder (has `calib.json`).
/// Scans larger than the config's capacity are thinned evenly (said in the
/// returned note) so small configs can calibrate on real drives.
pub fn read_calib_data(
    cfg: &Config,
    data: &Path,
    clips: usize,
) -> Result<(CalibData, String), String> {
    let (mut scans, cameras) = if data.as_os_str() == "sim" {
        // A simulated drive (seed 0) with the config's cameras and image size.
        let (w, h) = cfg.capacities.max_image;
        let sim = crate::sim::SimConfig {
            frames: clips,
            cameras: cfg.capacities.max_cameras.min(6),
            image: (w as u32, h as u32),
            ..crate::sim::SimConfig::default()
        };
        let drive = crate::sim::simulate(&sim).map_err(|e| format!("--data sim: {e}"))?;
        drive
            .frames
            .into_iter()
            .map(|f| (f.scan, f.cameras))
            .unzip()
    } else if data.join("velodyne").is_dir() {
        // A SemanticKITTI sequence folder, real or `fourd sim`, with its
        // cameras.
        let (w, h) = cfg.capacities.max_image;
        let what = DriveRead {
            frames: Some(clips),
            image: Some((w as u32, h as u32)),
            max_cameras: cfg.capacities.max_cameras,
        };
        let d = read_kitti_drive(data, what)?;
        (d.scans, d.cameras)
    } else if data.join("calib.json").is_file() {
        let (w, h) = cfg.capacities.max_image;
        let (s, c) = read_nuscenes_sample(data, w as u32, h as u32)?;
        let c: Vec<OwnedCamera> = c.into_iter().take(cfg.capacities.max_cameras).collect();
        (vec![s], vec![c])
    } else {
        return Err(format!(
            "{}: neither a SemanticKITTI sequence folder (velodyne/) nor a nuScenes folder \
             (calib.json); or pass `sim` for a simulated drive",
            data.display()
        ));
    };
    let cap = cfg.capacities.max_points;
    let mut note = String::new();
    for s in &mut scans {
        if s.points.len() > cap {
            let step = s.points.len().div_ceil(cap);
            s.points = s.points.iter().step_by(step).copied().collect();
            note = format!("scans thinned to 1 point in {step} to fit max_points {cap}");
        }
    }
    Ok((CalibData { scans, cameras }, note))
}

/// What [`calibrate`] calibrates, on what, and where it writes.
pub struct CalibrateOptions<'a> {
    /// The float model (safetensors).
    pub model: &'a Path,
    /// Config.
    pub config: Config,
    /// Calibration data folder.
    pub data: &'a Path,
    /// Range method.
    pub method: RangeMethod,
    /// Clips to use.
    pub clips: usize,
    /// Output blob.
    pub out: &'a Path,
    /// Report path.
    pub report: Option<PathBuf>,
    /// Show a progress bar.
    pub progress: bool,
    /// Keep the N most sensitive layers in f32 (needs the sweep).
    pub keep_float: Option<usize>,
    /// Keep these layers in f32.
    pub keep_float_layers: Vec<String>,
    /// Points per scan of the sensitivity sweep's clip (the first clip,
    /// thinned evenly, without cameras unless `sweep_cameras`); 0 skips
    /// the sweep (no own-error or sensitivity columns).
    pub sweep_points: usize,
    /// Keep the first clip's cameras in the sweep (image layers then get
    /// own errors too; each sweep run then includes the image encoder).
    pub sweep_cameras: bool,
}

/// The sweep's clip: the first clip's current scan thinned to at most
/// `points`, no previous scan, its cameras when `cameras`.
fn sweep_clip<'a>(
    data: &'a CalibData,
    thinned: &'a mut Vec<OwnedScan>,
    cams: &'a [Vec<fourd_core::engine::CameraInput<'a>>],
    points: usize,
    cameras: bool,
) -> Vec<Clip<'a>> {
    let Some(first) = data.scans.first() else {
        return Vec::new();
    };
    let step = first.points.len().div_ceil(points.max(1)).max(1);
    thinned.push(OwnedScan {
        points: first.points.iter().step_by(step).copied().collect(),
        pose: first.pose,
        time: first.time,
    });
    let cams: &[fourd_core::engine::CameraInput<'a>] = match (cameras, cams.first()) {
        (true, Some(c)) => c,
        _ => &[],
    };
    thinned
        .first()
        .map(|s| Clip {
            current: scan(s),
            previous: None,
            cameras: cams,
        })
        .into_iter()
        .collect()
}

/// Calibrates, writes the blob (and the JSON report when asked); returns
/// the per-layer table and summary `fourd calibrate` prints.
pub fn calibrate(a: &CalibrateOptions<'_>) -> Result<String, String> {
    let cfg = a.config;
    let (float, meta) =
        fourd_quant::read_safetensors_with_meta(a.model).map_err(|e| e.to_string())?;
    meta.check_config(&cfg).map_err(|e| e.to_string())?;
    if let Err(problems) = fourd_quant::check_float_model(&cfg, &float) {
        let list: Vec<String> = problems.iter().map(|p| format!("  {p}")).collect();
        return Err(format!(
            "{} does not match the {} network ({} problems):\n{}",
            a.model.display(),
            cfg.name,
            problems.len(),
            list.join("\n")
        ));
    }
    let (data, note) = read_calib_data(&cfg, a.data, a.clips)?;
    let cams: Vec<Vec<_>> = data.cameras.iter().map(|c| camera_inputs(c)).collect();
    let clips = data.clips(&cams);
    let bar = if a.progress {
        indicatif::ProgressBar::new(3)
    } else {
        indicatif::ProgressBar::hidden()
    };
    bar.set_message("calibrating (f32 engine over the clips)");
    let exec = Sequential(2);
    let (ranges, warnings) =
        fourd_quant::calibrate_engine_with(&cfg, &float, &clips, &exec, a.method)
            .map_err(|e| e.to_string())?;
    bar.inc(1);
    let candidates = fourd_quant::float_candidates(&cfg).map_err(|e| e.to_string())?;
    for l in &a.keep_float_layers {
        if !candidates.contains(l) {
            let like: Vec<&String> = candidates
                .iter()
                .filter(|c| c.split('.').next() == l.split('.').next())
                .take(4)
                .collect();
            return Err(format!(
                "--keep-float-layers: {l:?} is not a layer that can be kept in f32 (linear, \
                 conv2d, sparse conv and attention layers can; the report lists them all), \
                 e.g. {like:?}"
            ));
        }
    }
    if a.keep_float.is_some() && a.sweep_points == 0 {
        return Err(
            "--keep-float N ranks layers by the sensitivity sweep: give --sweep-points > 0".into(),
        );
    }
    let sweep = if a.sweep_points > 0 {
        let mut thinned = Vec::new();
        let sweep_clips = sweep_clip(&data, &mut thinned, &cams, a.sweep_points, a.sweep_cameras);
        let sbar = if a.progress {
            indicatif::ProgressBar::new(candidates.len() as u64)
        } else {
            indicatif::ProgressBar::hidden()
        };
        sbar.set_message("sensitivity sweep (one int8 layer at a time)");
        let s =
            fourd_quant::sensitivity_sweep(&cfg, &float, &ranges, &sweep_clips, &exec, |d, _| {
                sbar.set_position(d as u64)
            })
            .map_err(|e| e.to_string())?;
        sbar.finish_and_clear();
        Some(s)
    } else {
        None
    };
    let mut keep: std::collections::BTreeSet<String> =
        a.keep_float_layers.iter().cloned().collect();
    if let (Some(n), Some(s)) = (a.keep_float, &sweep) {
        keep.extend(s.worst(n));
    }
    bar.set_message("quantising");
    let (int8, fallback) = fourd_quant::quantise_engine_mixed(&cfg, &float, &ranges, &keep)
        .map_err(|e| e.to_string())?;
    let blob = fourd_quant::write_blob(&cfg, Precision::Int8, &int8).map_err(|e| e.to_string())?;
    std::fs::write(a.out, &blob).map_err(|e| format!("writing {}: {e}", a.out.display()))?;
    bar.inc(1);
    bar.set_message("comparing int8 with f32 layer by layer");
    let (fo, qo, stats) = lockstep_tensors(&cfg, &float, &int8, &clips, 2);
    bar.inc(1);
    bar.finish_and_clear();
    // Per layer over all clips: accumulated error from the model input.
    let layers = crate::eval::pipeline::aggregate_layers(&stats);
    let mut rows = Vec::new();
    let mut table = String::from("layer                                          min        max      scale   zp   SQNR dB  cosine  own dB  final dB  f32\n");
    for l in &layers {
        let (name, len, sqnr, cos) = (&l.name, l.elements, l.sqnr_db, l.cosine);
        let (lo, hi) = ranges.range(name).map_or((0.0, 0.0), |r| (r.min, r.max));
        let p = ranges.params(name);
        let sens = sweep.as_ref().and_then(|s| s.get(name));
        let own = sens.and_then(|l| l.own_sqnr_db);
        let fin = sens.map(|l| l.final_sqnr_db);
        let kept = keep.contains(name.as_str());
        let opt = |v: Option<f64>| v.map_or(format!("{:>7}", "-"), |v| format!("{v:>7.1}"));
        table.push_str(&format!(
            "{name:<44} {lo:>10.4} {hi:>10.4} {:>10.3e} {:>4} {:>8.1} {cos:>7.4} {} {}  {}\n",
            p.scale,
            p.zero_point,
            sqnr,
            opt(own),
            opt(fin).replace("inf", " inf"),
            if kept { "yes" } else { "" }
        ));
        let num = |v: Option<f64>| match v {
            Some(v) if v.is_finite() => serde_json::json!(v),
            _ => serde_json::json!(null),
        };
        rows.push(serde_json::json!({
            "name": name, "min": lo, "max": hi, "scale": p.scale,
            "zero_point": p.zero_point, "elements": len,
            "sqnr_db": num(Some(sqnr)),
            "cosine": cos,
            "own_sqnr_db": num(own),
            "own_cosine": num(sens.and_then(|l| l.own_cosine)),
            "sensitivity_final_sqnr_db": num(fin),
            "kept_float": kept,
        }));
    }
    let agree: f64 = fo
        .iter()
        .zip(&qo)
        .map(|(f, q)| {
            f.class.iter().zip(&q.class).filter(|(a, b)| a == b).count() as f64
                / f.class.len().max(1) as f64
        })
        .sum::<f64>()
        / fo.len().max(1) as f64;
    let report = serde_json::json!({
        "config": cfg.name,
        "model": a.model.display().to_string(),
        "method": format!("{:?}", a.method),
        "clips": clips.len(),
        "data_note": note,
        "blob_bytes": blob.len(),
        "tensors": int8.len(),
        "class_agreement": agree,
        "fallback_ranges": fallback,
        "warnings": warnings.iter().map(|w| format!("{w:?}")).collect::<Vec<_>>(),
        "error_kind": "sqnr_db / cosine: accumulated from the model input (int8 engine vs f32 engine on the calibration clips); own_sqnr_db / own_cosine: the layer alone (int8 layer vs the same layer in f32 on identical inputs, every other layer in f32, on the sweep clip; null for layers without an f32 variant: element-wise adds, LayerNorm, pooling, LUT ops, or layers the sweep clip never ran); sensitivity_final_sqnr_db: mean SQNR of the final outputs with only this layer in int8 (null: never ran, or no effect)",
        "kept_float": keep.iter().collect::<Vec<_>>(),
        "sweep": if a.sweep_points > 0 { serde_json::json!({"points_per_scan": a.sweep_points, "cameras": a.sweep_cameras, "candidates": candidates.len()}) } else { serde_json::json!(null) },
        "layers": rows,
    });
    if let Some(path) = &a.report {
        let text = serde_json::to_string_pretty(&report).map_err(|e| e.to_string())?;
        std::fs::write(path, text).map_err(|e| format!("writing {}: {e}", path.display()))?;
    }
    Ok(format!(
        "{table}\nwrote {} ({} bytes, {} tensors, {} layers kept in f32); {} clips, method {:?}, per-point class agreement {:.3}{}{}",
        a.out.display(),
        blob.len(),
        int8.len(),
        keep.len(),
        clips.len(),
        a.method,
        agree,
        if fallback.is_empty() { String::new() } else { format!("; {} tensors never observed got the fallback range", fallback.len()) },
        if note.is_empty() { String::new() } else { format!("; {note}") },
    ))
}
