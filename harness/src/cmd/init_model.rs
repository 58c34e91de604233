//! `fourd init-model [--config C] [--seed S] [--classes SET] --out FILE`:
//! the seeded float model of a config as safetensors
//! ([`crate::models::init_model`]).

use std::path::PathBuf;

use crate::options::config_with_classes;

/// Arguments of `fourd init-model`.
#[derive(clap::Args, Clone, Debug)]
pub struct InitModelArgs {
    /// Config preset: paper, embedded, small, tiny.
    #[arg(long, default_value = "embedded")]
    pub config: String,
    /// Seed of the deterministic initialiser.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Class set of the class head: nuscenes (default) or
    /// semantickitti.
    #[arg(long, value_name = "SET")]
    pub classes: Option<String>,
    /// Output file.
    #[arg(long)]
    pub out: PathBuf,
}

/// `fourd init-model`: writes the model; the line to print.
pub fn run(args: &InitModelArgs) -> Result<String, String> {
    let cfg = config_with_classes(&args.config, args.classes.as_deref())?;
    crate::models::init_model(&cfg, args.seed, &args.out)
}
