//! `fourd calibrate --model FLOAT --data DIR --out BLOB [...]`: a float
//! model calibrated into the int8 model blob, with a report
//! ([`crate::calibrate::calibrate`]).

use std::path::PathBuf;

use crate::calibrate::{calibrate, CalibrateOptions};
use crate::options::{config_by_name, method_by_name};

/// Arguments of `fourd calibrate`.
#[derive(clap::Args, Clone, Debug)]
pub struct CalibrateArgs {
    /// Float model (safetensors, `fourd init-model` or an exporter).
    #[arg(long)]
    pub model: PathBuf,
    /// Config preset the model was built for.
    #[arg(long, default_value = "embedded")]
    pub config: String,
    /// Calibration data: a SemanticKITTI sequence folder, a nuScenes
    /// sample folder, or `sim` for a simulated drive.
    #[arg(long)]
    pub data: PathBuf,
    /// Range method: minmax, percentile, entropy, mse.
    #[arg(long, default_value = "entropy")]
    pub method: String,
    /// Percentile for `--method percentile`.
    #[arg(long, default_value_t = 99.99)]
    pub percentile: f64,
    /// Clips (consecutive frames) to calibrate on.
    #[arg(long, default_value_t = 32)]
    pub clips: usize,
    /// Output blob.
    #[arg(long)]
    pub out: PathBuf,
    /// JSON report path.
    #[arg(long)]
    pub report: Option<PathBuf>,
    /// Keep the N most sensitive layers (by the sweep) in f32.
    #[arg(long)]
    pub keep_float: Option<usize>,
    /// Keep these layers in f32 (comma separated).
    #[arg(long, value_delimiter = ',')]
    pub keep_float_layers: Vec<String>,
    /// Points of the sensitivity sweep's clip (the first scan,
    /// thinned); 0 skips the sweep.
    #[arg(long, default_value_t = 4096)]
    pub sweep_points: usize,
    /// Include the first clip's cameras in the sweep (slower).
    #[arg(long)]
    pub sweep_cameras: bool,
}

/// `fourd calibrate`: calibrates with a progress bar; the table and
/// summary to print.
pub fn run(args: &CalibrateArgs) -> Result<String, String> {
    if args.clips == 0 {
        return Err("--clips must be at least 1".into());
    }
    calibrate(&CalibrateOptions {
        model: &args.model,
        config: config_by_name(&args.config)?,
        data: &args.data,
        method: method_by_name(&args.method, args.percentile)?,
        clips: args.clips,
        out: &args.out,
        report: args.report.clone(),
        progress: true,
        keep_float: args.keep_float,
        keep_float_layers: args.keep_float_layers.clone(),
        sweep_points: args.sweep_points,
        sweep_cameras: args.sweep_cameras,
    })
}
