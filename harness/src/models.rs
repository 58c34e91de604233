//! Model files: the seeded float model written as safetensors (`fourd
//! init-model`), float models read and checked against a config's network
//! (`--model`, `--float`), int8 blobs with their float reference, and the
//! shipped trained model. Errors name the option, the file and what is
//! wrong with it.

use std::path::{Path, PathBuf};

use fourd_core::config::Config;
use fourd_core::model::Precision;
use fourd_quant::TensorMap;

use crate::options::{class_set_name, config_by_name};

/// The shipped model, relative to the repository root.
pub const SHIPPED_MODEL: &str = "models/small.safetensors";

/// The shipped model: `models/small.safetensors` under the current
/// directory if it is there, else under the repository this binary was
/// built from.
pub fn shipped_model_path() -> PathBuf {
    repo_file(SHIPPED_MODEL)
}

/// The file `rel` (a path relative to the repository root): under the
/// current directory if it is there, else under the repository this binary
/// was built from.
pub fn repo_file(rel: &str) -> PathBuf {
    let here = PathBuf::from(rel);
    if here.exists() {
        return here;
    }
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..").join(rel)
}

/// Writes the seeded float model of `cfg` to `out`.
pub fn init_model(cfg: &Config, seed: u64, out: &Path) -> Result<String, String> {
    let map = fourd_quant::seeded_engine_model(cfg, seed).map_err(|e| e.to_string())?;
    fourd_quant::write_safetensors(&map, cfg, out).map_err(|e| e.to_string())?;
    Ok(format!(
        "wrote {} ({} tensors, {} bytes of weights, config {}, {} classes, seed {seed})",
        out.display(),
        map.len(),
        map.total_bytes(),
        cfg.name,
        class_set_name(cfg.classes)
    ))
}

/// `Ok` when `float` holds exactly the tensors of `cfg`'s network, else
/// "`what` does not match `whose` NAME network" with the first problems.
pub fn check_float_network(
    cfg: &Config,
    float: &TensorMap,
    what: &str,
    whose: &str,
) -> Result<(), String> {
    fourd_quant::check_float_model(cfg, float).map_err(|problems| {
        let list: Vec<String> = problems.iter().take(8).map(|p| format!("  {p}")).collect();
        format!(
            "{what} does not match {whose} {} network ({} problems, first ones):\n{}",
            cfg.name,
            problems.len(),
            list.join("\n")
        )
    })
}

/// The float model of `path` and the preset its metadata names; errors
/// name the file and what is wrong with it.
pub fn read_float_model(path: &Path) -> Result<(Config, TensorMap), String> {
    let (float, meta) = fourd_quant::read_safetensors_with_meta(path)
        .map_err(|e| format!("--model {}: {e}", path.display()))?;
    let name = meta.config.as_deref().ok_or_else(|| {
        format!(
            "--model {}: no fourd.config in the metadata (export it with python -m \
             fourd_torch.export)",
            path.display()
        )
    })?;
    let cfg = config_by_name(name).map_err(|e| format!("--model {}: {e}", path.display()))?;
    check_float_network(&cfg, &float, &format!("--model {}", path.display()), "the")?;
    Ok((cfg, float))
}

/// The float model at `path` (`--model`), checked against the network of
/// `cfg` (its class set named in the error).
pub fn read_float_model_for(path: &Path, cfg: &Config) -> Result<TensorMap, String> {
    let (map, meta) = fourd_quant::read_safetensors_with_meta(path)
        .map_err(|e| format!("--model {}: {e}", path.display()))?;
    meta.check_config(cfg)
        .map_err(|e| format!("--model {}: {e}", path.display()))?;
    if let Err(problems) = fourd_quant::check_float_model(cfg, &map) {
        let list: Vec<String> = problems.iter().take(8).map(|p| format!("  {p}")).collect();
        let hint = if list.iter().any(|p| p.contains("class_logits")) {
            " (a class head of another size: check --classes)"
        } else {
            ""
        };
        return Err(format!(
            "--model {} does not match the {} network with {} classes ({} problems{hint}, first \
             ones):\n{}",
            path.display(),
            cfg.name,
            class_set_name(cfg.classes),
            problems.len(),
            list.join("\n")
        ));
    }
    Ok(map)
}

/// The blob's config, the float model and the int8 model of `--model BLOB
/// --float FLOAT`; errors name the option, the file and what is wrong.
pub fn read_blob_models(
    blob: &Path,
    float: &Path,
) -> Result<(Config, TensorMap, TensorMap), String> {
    let bytes =
        std::fs::read(blob).map_err(|e| format!("reading --model {}: {e}", blob.display()))?;
    let (cfg, precision, int8) = fourd_quant::read_blob(&bytes).map_err(|e| {
        format!(
            "--model {}: not a fourd model blob ({e}); give a `fourd calibrate` output",
            blob.display()
        )
    })?;
    if precision != Precision::Int8 {
        return Err(format!(
            "--model {}: a {precision:?} blob; give the int8 blob `fourd calibrate` writes",
            blob.display()
        ));
    }
    let (f, meta) = fourd_quant::read_safetensors_with_meta(float)
        .map_err(|e| format!("--float {}: {e}", float.display()))?;
    meta.check_config(&cfg).map_err(|e| {
        format!(
            "--float {}: {e} (the blob is for config {})",
            float.display(),
            cfg.name
        )
    })?;
    check_float_network(
        &cfg,
        &f,
        &format!("--float {}", float.display()),
        "the blob's",
    )?;
    Ok((cfg, f, int8))
}
