//! `fourd trace (--sim SEED | --semantickitti SEQ_DIR | --nuscenes DIR)
//! [--model FLOAT.safetensors | --seed S] [--config NAME] [--classes SET]
//! [--frames K] [--max-points N] [--cameras C] [--score-threshold X]
//! [--inputs-only] --out T.safetensors`: the reference trace of the f32
//! engine ([`crate::trace`] has the file's layout): the options read into
//! [`TraceInputs`], then [`record_trace`] and [`write_trace`].

use std::path::PathBuf;

use fourd_core::config::ClassSet;

use super::SourceArgs;
use crate::eval::sources::{
    max_cameras, read_nuscenes_with, read_semantickitti_with, sequence_class_set,
    simulate_sequence, Source,
};
use crate::eval::SEEDED_SCORE_THRESHOLD;
use crate::options::{class_set_by_name, class_set_name, config_by_name};
use crate::trace::{record_trace, write_trace, TraceInputs, DEFAULT_TRACE_FRAMES};

/// Arguments of `fourd trace`.
#[derive(clap::Args, Clone, Debug)]
pub struct TraceArgs {
    /// The source (exactly one).
    #[command(flatten)]
    pub source: SourceArgs,
    /// Float model (safetensors). Default: the seeded model of --config
    /// with --seed.
    #[arg(long, value_name = "FILE")]
    pub model: Option<PathBuf>,
    /// Seed of the seeded model (without --model).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Config preset: paper, embedded, small, tiny.
    #[arg(long, default_value = "embedded")]
    pub config: String,
    /// Class set: nuscenes or semantickitti (default: semantickitti for
    /// --semantickitti, else nuscenes).
    #[arg(long, value_name = "SET")]
    pub classes: Option<String>,
    /// Steps (consecutive frames); default 2 (1 for --nuscenes).
    #[arg(long, value_name = "K")]
    pub frames: Option<usize>,
    /// Thin every scan evenly to at most this many points (default: the
    /// config's max_points).
    #[arg(long, value_name = "N")]
    pub max_points: Option<usize>,
    /// Cameras (default: the config's most; for --semantickitti, the
    /// folder's image_N cameras up to that).
    #[arg(long, value_name = "C")]
    pub cameras: Option<usize>,
    /// Panoptic score threshold (default 0.05, what eval uses for the
    /// seeded model: an untrained model would predict void everywhere at
    /// the configs' 0.3; give 0.3 for a trained model).
    #[arg(long, value_name = "X")]
    pub score_threshold: Option<f32>,
    /// Write only the step inputs (points, poses, times, cameras): no
    /// engine run, no layers, no outputs (golden inputs for PyTorch).
    #[arg(long)]
    pub inputs_only: bool,
    /// Output trace file (safetensors).
    #[arg(long, value_name = "FILE")]
    pub out: PathBuf,
}

impl TraceArgs {
    /// The CLI defaults with output `out` and no source chosen yet.
    pub fn new(out: PathBuf) -> Self {
        TraceArgs {
            source: SourceArgs::default(),
            model: None,
            seed: 0,
            config: "embedded".into(),
            classes: None,
            frames: None,
            max_points: None,
            cameras: None,
            score_threshold: None,
            inputs_only: false,
            out,
        }
    }
}

/// Reads the config, the model and the sequence `args` name.
pub fn trace_inputs(args: &TraceArgs) -> Result<TraceInputs, String> {
    let source = args.source.source()?;
    let mut cfg = config_by_name(&args.config)?;
    let classes = match (&args.classes, &source) {
        (Some(name), _) => class_set_by_name("--classes", name)?,
        (None, Source::SemanticKitti(dir)) => sequence_class_set(dir)?,
        (None, _) => ClassSet::NuScenes,
    };
    cfg = cfg.with_classes(classes);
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
    let mut seq = match &source {
        Source::SemanticKitti(dir) => {
            let seq = read_semantickitti_with(dir, Some(frames), Some(image), cams)?;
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

/// `fourd trace`: reads the inputs, records the trace, writes `--out`;
/// returns the summary line.
pub fn run(args: &TraceArgs) -> Result<String, String> {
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

/// Parses `fourd trace`'s arguments (`argv` without the program and
/// subcommand names), with clap's message on an error (what the CLI
/// prints).
pub fn parse(argv: &[&str]) -> Result<TraceArgs, String> {
    super::parse_args("trace", argv)
}
