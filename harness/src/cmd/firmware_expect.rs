//! `fourd firmware-expect --blob model.fdm [--config tiny]`: the lines the
//! Cortex-M4F smoke firmware must print for a blob
//! ([`crate::firmware::run_smoke`]).

use std::path::PathBuf;

use crate::firmware::{run_smoke, FIRMWARE_PARTS};
use crate::options::config_by_name;

/// Arguments of `fourd firmware-expect`.
#[derive(clap::Args, Clone, Debug)]
pub struct FirmwareExpectArgs {
    /// The int8 model blob the firmware embeds.
    #[arg(long)]
    pub blob: PathBuf,
    /// Config the firmware is built for (its arena is sized for it).
    #[arg(long, default_value = "tiny")]
    pub config: String,
}

/// `fourd firmware-expect`: the checksum lines for `args.blob`, after a
/// line with the arena bytes.
pub fn run(args: &FirmwareExpectArgs) -> Result<String, String> {
    let cfg = config_by_name(&args.config)?;
    let path = &args.blob;
    let bytes =
        std::fs::read(path).map_err(|e| format!("cannot read blob {}: {e}", path.display()))?;
    let run = run_smoke(&bytes, &cfg, &path.display().to_string())?;
    Ok(format!(
        "fourd-expect: arena {} bytes (config {}, {FIRMWARE_PARTS} part)\n{}",
        run.arena_bytes,
        cfg.name,
        run.checksum_lines()
    ))
}
