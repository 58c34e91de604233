//! The README's main demo, needing no data: a short simulated drive of
//! held-out seed [`DEFAULT_SEED`] (one camera at the config's image size),
//! the trained float model `models/small.safetensors` (or another, or the
//! seeded untrained model of a preset), its int8 model calibrated on
//! another simulated drive (a training seed, MSE ranges), both through
//! [`crate::eval::run_pipeline`], the comparison table, and a report
//! folder (`report.json` in the shape of `fourd eval`'s, the int8
//! `NNNNNN.label` files, and the pictures of [`crate::render::pictures`]).
//! `fourd demo` ([`crate::cmd::demo`]) is [`demo_printout`] on its options.
//!
//! The simulated HDL-32E sweeps (~32k points) are thinned evenly to
//! [`DEFAULT_POINTS`] per scan, [`DEFAULT_FRAMES`] frames.

use std::path::PathBuf;
use std::time::Instant;

use fourd_core::config::{ClassSet, Config};
use fourd_quant::RangeMethod;

use crate::eval::sources::simulate_sequence;
use crate::eval::{
    calibrated_int8, run_pipeline_after, seeded_config, seeded_models, write_outputs, EvalRun,
    PipelineArgs, Sequence,
};
use crate::models::read_float_model;
use crate::options::{bar, check_threads};
use crate::render::pictures::write_pictures;

/// Frames of the default drive.
pub const DEFAULT_FRAMES: usize = 3;
/// Points per scan of the default drive (sweeps thinned evenly).
pub const DEFAULT_POINTS: usize = 16384;
/// Seed of the default drive: held out (the shipped model was trained on
/// seeds 1 to 8 and calibrated on seed 1; see models/README.md).
pub const DEFAULT_SEED: u64 = 1001;
/// Seed of the calibration drive: one of the training drives.
pub const DEFAULT_CALIB_SEED: u64 = 1;
/// Frames of the calibration drive.
pub const DEFAULT_CALIB_FRAMES: usize = 4;

/// The float model of the demo.
#[derive(Clone, Debug)]
pub enum DemoModel {
    /// A trained float model (safetensors); its config is the one its
    /// metadata names.
    Trained(PathBuf),
    /// The seeded, untrained model of this preset (score threshold lowered
    /// so that not every point is void).
    Seeded(Box<Config>),
}

/// What the demo runs (`fourd demo`'s options).
#[derive(Clone, Debug)]
pub struct DemoOptions {
    /// Report folder.
    pub out: PathBuf,
    /// Frames of the simulated drive.
    pub frames: usize,
    /// Seed of the simulated drive.
    pub seed: u64,
    /// The float model.
    pub model: DemoModel,
    /// Seed of the simulated drive the int8 model is calibrated on.
    pub calib_seed: u64,
    /// Frames of the calibration drive.
    pub calib_frames: usize,
    /// Points per scan: sweeps are thinned evenly to at most this many
    /// (and to the config's capacity).
    pub points: usize,
    /// Threads.
    pub threads: usize,
}

/// What the demo produced.
pub struct Demo {
    /// The simulated (thinned) drive.
    pub seq: Sequence,
    /// The comparison.
    pub run: EvalRun,
    /// The report JSON written to `report.json`.
    pub json: serde_json::Value,
    /// Files written.
    pub written: Vec<PathBuf>,
    /// Wall time up to the report, seconds.
    pub wall_s: f64,
}

/// Runs the demo and writes its folder.
pub fn demo(args: &DemoOptions, progress: bool) -> Result<Demo, String> {
    let start = Instant::now();
    if args.frames == 0 {
        return Err("--frames 0: the drive needs at least 1 frame".into());
    }
    check_threads(args.threads)?;
    if args.points == 0 {
        return Err("--points 0: keep at least 1 point per scan".into());
    }
    let (cfg, trained) = match &args.model {
        DemoModel::Seeded(preset) => {
            let (cfg, note) = seeded_config(preset);
            (cfg, Err(note))
        }
        DemoModel::Trained(path) => {
            let (cfg, float) = read_float_model(path)?;
            (cfg, Ok((path, float)))
        }
    };
    if cfg.classes != ClassSet::NuScenes {
        return Err(format!(
            "config {}: the simulator labels nuScenes classes",
            cfg.name
        ));
    }
    if args.calib_frames == 0 {
        return Err("--calib-frames 0: calibrate on at least 1 frame".into());
    }
    let (w, h) = cfg.capacities.max_image;
    let cams = cfg.capacities.max_cameras.min(1);
    let points = args.points.min(cfg.capacities.max_points);
    let pb = bar(0, "simulating the drive", progress);
    let mut seq = simulate_sequence(args.seed, args.frames, cams, (w as u32, h as u32))?;
    pb.finish_and_clear();
    seq.thin_to(points);
    let sim_s = start.elapsed().as_secs_f64();
    let t0 = Instant::now();
    let (float, int8, model) = match trained {
        Err(note) => {
            seq.notes.push(note);
            seeded_models(&cfg, 0, &seq, RangeMethod::Mse, args.threads, progress)?
        }
        Ok((path, float)) => {
            let mut calib = simulate_sequence(
                args.calib_seed,
                args.calib_frames,
                cams,
                (w as u32, h as u32),
            )?;
            calib.thin_to(points);
            let (int8, how) = calibrated_int8(
                &cfg,
                &float,
                &calib,
                RangeMethod::Mse,
                args.threads,
                progress,
            )?;
            let what = format!(
                "trained float model {}, int8 calibrated on simulated drive seed {} ({how})",
                path.display(),
                args.calib_seed
            );
            (float, int8, what)
        }
    };
    let calib_s = t0.elapsed().as_secs_f64();
    let run = run_pipeline_after(
        &seq,
        &PipelineArgs::new(cfg, &float, &int8, model, args.threads, progress),
        [("simulate", sim_s), ("model + calibration", calib_s)],
    )?;
    let wall_s = start.elapsed().as_secs_f64();
    let mut json = run.report.to_json();
    json["wall_s"] = serde_json::json!(wall_s);
    let mut written = write_outputs(&args.out, &run, &json)?;
    written.extend(write_pictures(&args.out, &seq, &run)?);
    Ok(Demo {
        seq,
        run,
        json,
        written,
        wall_s,
    })
}

/// [`demo`], then what `fourd demo` prints: the table and what was written
/// (with progress bars), or with `json` the report JSON alone.
pub fn demo_printout(args: &DemoOptions, json: bool) -> Result<String, String> {
    let d = demo(args, !json)?;
    if json {
        return serde_json::to_string(&d.json).map_err(|e| e.to_string());
    }
    let files: Vec<String> = d
        .written
        .iter()
        .filter_map(|p| p.file_name().map(|n| n.to_string_lossy().into_owned()))
        .collect();
    Ok(format!(
        "{}\nwrote {} to {} ({} files: {})\ndemo wall time {:.1} s",
        d.run.report.table(),
        "the report",
        args.out.display(),
        files.len(),
        files.join(", "),
        d.wall_s
    ))
}
