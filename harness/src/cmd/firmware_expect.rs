//! `fourd firmware-expect --blob model.fdm [--config tiny] [--isa ISA]`: the
//! lines the Cortex-M4F smoke firmware must print for a blob
//! ([`crate::firmware::run_smoke_on`]). With `--isa` the host kernels run on
//! that instruction set, so CI can compare the lines across ISAs.

use std::path::PathBuf;

use fourd_core::isa::Isa;

use crate::bench::isa_by_name;
use crate::firmware::{run_smoke_on, FIRMWARE_PARTS};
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
    /// The kernels' instruction set: scalar, avx2, avxvnni, avx512, neon,
    /// neon-dot, or native (the best this CPU has). Default: the ISA
    /// enabled at compile time, as the firmware runs. Every ISA prints the
    /// same lines.
    #[arg(long)]
    pub isa: Option<String>,
}

/// `fourd firmware-expect`: the checksum lines for `args.blob`, after a
/// line with the arena bytes.
pub fn run(args: &FirmwareExpectArgs) -> Result<String, String> {
    let cfg = config_by_name(&args.config)?;
    let isa = args
        .isa
        .as_deref()
        .map_or(Ok(Isa::compiled()), isa_by_name)?;
    let path = &args.blob;
    let bytes =
        std::fs::read(path).map_err(|e| format!("cannot read blob {}: {e}", path.display()))?;
    let run = run_smoke_on(&bytes, &cfg, &path.display().to_string(), isa)?;
    Ok(format!(
        "fourd-expect: arena {} bytes (config {}, {FIRMWARE_PARTS} part)\n{}",
        run.arena_bytes,
        cfg.name,
        run.checksum_lines()
    ))
}
