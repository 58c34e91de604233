//! `fourd golden (--check | --update) [--dir golden] [--data DIR] [--case
//! NAME] [--threads N] [--exact-int8]`: the f32 / int8 paths against the
//! committed golden results ([`crate::golden::check_or_update`]).

use std::path::PathBuf;

/// Arguments of `fourd golden`.
#[derive(clap::Args, Debug, Clone)]
pub struct GoldenArgs {
    /// Compare the current f32 path with PyTorch's (torch.json,
    /// torch.safetensors) and the int8 path with golden.json.
    #[arg(long, conflicts_with = "update")]
    pub check: bool,
    /// Regenerate golden.json (needs the torch files: run `python -m
    /// fourd_torch.golden --update` first; then review and commit golden/).
    #[arg(long)]
    pub update: bool,
    /// The golden folder.
    #[arg(long, default_value = "golden")]
    pub dir: PathBuf,
    /// The shared data folder (SemanticKITTI frames).
    #[arg(long, default_value = "../shared/data")]
    pub data: PathBuf,
    /// Only this case (sim, kitti, tiny_sim, trained_sim); default all.
    #[arg(long)]
    pub case: Option<String>,
    /// Executor threads (1 or 2).
    #[arg(long, default_value_t = 2)]
    pub threads: usize,
    /// Also require bit-identical int8 outputs (cross-target check).
    #[arg(long)]
    pub exact_int8: bool,
}

/// `fourd golden`: the printed summary, or every drift.
pub fn run(a: &GoldenArgs) -> Result<String, String> {
    if a.check == a.update {
        return Err("give exactly one of --check (compare) or --update (regenerate)".into());
    }
    crate::golden::check_or_update(
        a.case.as_deref(),
        &a.dir,
        &a.data,
        a.threads,
        a.update,
        a.exact_int8,
    )
}
