//! The inputs of a trace from typed options ([`TraceOptions`], what
//! `fourd trace` takes): the config with its class set and score
//! threshold, the sequence (checked against the frames and cameras asked,
//! thinned), the float model; then the trace written to a file.

use std::path::PathBuf;

use fourd_core::config::{ClassSet, Config};

use super::{record_trace, write_trace, TraceInputs, DEFAULT_TRACE_FRAMES};
use crate::data::DriveRead;
use crate::eval::sources::{
    max_cameras, read_nuscenes_with, read_semantickitti_with, sequence_class_set,
    simulate_sequence, Source,
};
use crate::eval::SEEDED_SCORE_THRESHOLD;
use crate::options::class_set_name;

/// What a trace runs, option names already looked up.
#[derive(Clone, Debug)]
pub struct TraceOptions {
    /// The source.
    pub source: Source,
    /// Float model (safetensors). Default: the seeded model of `config`
    /// with `seed`.
    pub model: Option<PathBuf>,
    /// Seed of the seeded model (without `model`).
    pub seed: u64,
    /// The config preset (its class set is replaced by the one traced).
    pub config: Config,
    /// Class set (default: the folder's for SemanticKITTI, else nuScenes).
    pub classes: Option<ClassSet>,
    /// Steps (consecutive frames); default [`DEFAULT_TRACE_FRAMES`] (1 for
    /// nuScenes).
    pub frames: Option<usize>,
    /// Thin every scan evenly to at most this many points (default: the
    /// config's max_points).
    pub max_points: Option<usize>,
    /// Cameras (default: the config's most; for SemanticKITTI, the
    /// folder's up to that).
    pub cameras: Option<usize>,
    /// Panoptic score threshold (default [`SEEDED_SCORE_THRESHOLD`]).
    pub score_threshold: Option<f32>,
    /// Only the step inputs: no engine run, no layers, no outputs.
    pub inputs_only: bool,
    /// Output trace file (safetensors).
    pub out: PathBuf,
}

/// Reads the config, the model and the sequence `args` name.
pub fn trace_inputs(args: &TraceOptions) -> Result<TraceInputs, String> {
    let source = &args.source;
    let classes = match (args.classes, source) {
        (Some(set), _) => set,
        (None, Source::SemanticKitti(dir)) => sequence_class_set(dir)?,
        (None, _) => ClassSet::NuScenes,
    };
    let mut cfg = args.config.with_classes(classes);
    let threshold = args.score_threshold.unwrap_or(SEEDED_SCORE_THRESHOLD);
    if !(0.0..=1.0).contains(&threshold) {
        return Err(format!("--score-threshold {threshold}: must be in [0, 1]"));
    }
    cfg.score_threshold = threshold;
    let cap = cfg.capacities.max_points;
    let max_points = args.max_points.unwrap_or(cap);
    if max_points == 0 || max_points > cap {
        return Err(format!(
            "--max-points {max_points}: the {} config takes 1..={cap} points per scan",
            cfg.name
        ));
    }
    let frames = args.frames.unwrap_or(match source {
        Source::NuScenes(_) => 1,
        _ => DEFAULT_TRACE_FRAMES,
    });
    if frames == 0 {
        return Err("--frames 0: trace at least 1 step".into());
    }
    let max_cams = max_cameras(&cfg, args.cameras)?;
    let cams = args.cameras.unwrap_or(max_cams);
    let (w, h) = cfg.capacities.max_image;
    let image = (w as u32, h as u32);
    let mut seq = match source {
        Source::SemanticKitti(dir) => {
            let what = DriveRead {
                frames: Some(frames),
                image: Some(image),
                max_cameras: cams,
            };
            let seq = read_semantickitti_with(dir, what)?;
            let found = seq.cameras.first().map_or(0, Vec::len);
            if args.cameras.is_some_and(|c| found < c) {
                return Err(format!(
                    "--cameras {cams} with --semantickitti {}: the folder has {found} camera(s)",
                    dir.display(),
                ));
            }
            if seq.scans.len() < frames {
                return Err(format!(
                    "--semantickitti {}: {} frames, fewer than --frames {frames}",
                    dir.display(),
                    seq.scans.len()
                ));
            }
            seq
        }
        Source::NuScenes(dir) => {
            if frames != 1 {
                return Err(format!(
                    "--frames {frames} with --nuscenes {}: the folder holds one sample, give \
                     --frames 1",
                    dir.display()
                ));
            }
            read_nuscenes_with(dir, image, cams, true)?
        }
        Source::Sim(seed) => simulate_sequence(*seed, frames, cams, image)
            .map_err(|e| format!("--sim {seed}: {e}"))?,
    };
    seq.thin_to(max_points);
    seq.validate()?;
    let (model, model_desc) = match &args.model {
        Some(path) => (
            crate::models::read_float_model_for(path, &cfg)?,
            path.display().to_string(),
        ),
        None => (
            fourd_quant::seeded_engine_model(&cfg, args.seed).map_err(|e| e.to_string())?,
            format!(
                "seeded float model (config {}, {} classes, seed {}, not trained)",
                cfg.name,
                class_set_name(cfg.classes),
                args.seed
            ),
        ),
    };
    Ok(TraceInputs {
        config: cfg,
        model,
        model_desc,
        seq,
    })
}

/// What `fourd trace` does: reads the inputs ([`trace_inputs`]), records
/// the trace ([`record_trace`]), writes it to `args.out`
/// ([`write_trace`]); returns the summary line.
pub fn trace_to_file(args: &TraceOptions) -> Result<String, String> {
    let inputs = trace_inputs(args)?;
    let trace = record_trace(&inputs, args.inputs_only)?;
    write_trace(&trace, &args.out)?;
    let bytes = std::fs::metadata(&args.out).map_or(0, |m| m.len());
    let layers: usize = trace.layers.iter().map(Vec::len).sum();
    Ok(format!(
        "wrote {} ({} steps, {} tensors of which {layers} layer outputs, {bytes} bytes); {}; \
         model: {}; config {} ({} classes), score threshold {}{}",
        args.out.display(),
        trace.layers.len(),
        trace.tensors.len(),
        inputs.seq.source,
        inputs.model_desc,
        inputs.config.name,
        class_set_name(inputs.config.classes),
        inputs.config.score_threshold,
        if inputs.seq.notes.is_empty() {
            String::new()
        } else {
            format!("; {}", inputs.seq.notes.join("; "))
        }
    ))
}
