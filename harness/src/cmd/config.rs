//! `fourd config NAME [--classes SET] [--json]`: a config preset, as
//! `key: value` lines or in the JSON schema of [`mod@crate::config_json`]
//! ([`crate::config_json::run_config`]).

/// Arguments of `fourd config`.
#[derive(clap::Args, Clone, Debug)]
pub struct ConfigArgs {
    /// Config preset: paper, embedded, small, tiny.
    pub name: String,
    /// Class set: nuscenes (the presets' default) or semantickitti.
    #[arg(long, value_name = "SET")]
    pub classes: Option<String>,
    /// Print JSON (the train/fourd_torch/configs/NAME.json schema).
    #[arg(long)]
    pub json: bool,
}

/// `fourd config`: the text to print.
pub fn run(args: &ConfigArgs) -> Result<String, String> {
    crate::config_json::run_config(&args.name, args.classes.as_deref(), args.json)
}
