//! The named values the `fourd` options take (config presets, range
//! methods, class sets, association modes, thread counts), each with the
//! error that lists the accepted names, and the progress bar the commands
//! show. A leaf module: the commands and library modules that read a name
//! share these, so none imports another for them.

use fourd_core::config::{ClassSet, Config};
use fourd_core::track::Association;
use fourd_quant::RangeMethod;

/// A config preset by name, or an error listing the names.
pub fn config_by_name(name: &str) -> Result<Config, String> {
    Config::preset(name)
        .ok_or_else(|| format!("unknown config {name:?}: use one of paper, embedded, small, tiny"))
}

/// The preset `name` with the class set `classes` (`--classes`) when
/// given.
pub fn config_with_classes(name: &str, classes: Option<&str>) -> Result<Config, String> {
    let cfg = config_by_name(name)?;
    Ok(match classes {
        Some(set) => cfg.with_classes(class_set_by_name("--classes", set)?),
        None => cfg,
    })
}

/// A range method by CLI name (`percentile` takes `percentile`).
pub fn method_by_name(name: &str, percentile: f64) -> Result<RangeMethod, String> {
    match name {
        "minmax" => Ok(RangeMethod::MinMax),
        "percentile" => Ok(RangeMethod::Percentile(percentile)),
        "entropy" => Ok(RangeMethod::Entropy),
        "mse" => Ok(RangeMethod::Mse),
        _ => Err(format!(
            "unknown method {name:?}: use one of minmax, percentile, entropy, mse"
        )),
    }
}

/// The name `fourd` and `fourd_torch` give a class set (`nuscenes`,
/// `semantickitti`; the config JSON schema's).
pub const fn class_set_name(set: ClassSet) -> &'static str {
    match set {
        ClassSet::NuScenes => "nuscenes",
        ClassSet::SemanticKitti => "semantickitti",
    }
}

/// A class set by its schema name, or an error listing the names (`what`
/// names the option, e.g. `--classes`).
pub fn class_set_by_name(what: &str, name: &str) -> Result<ClassSet, String> {
    match name {
        "nuscenes" => Ok(ClassSet::NuScenes),
        "semantickitti" => Ok(ClassSet::SemanticKitti),
        _ => Err(format!(
            "{what} {name:?}: unknown class set; use nuscenes or semantickitti"
        )),
    }
}

/// The CLI / report name of an association mode.
pub fn association_name(a: Association) -> &'static str {
    match a {
        Association::Learned => "tam",
        Association::MaskIou => "iou",
    }
}

/// `--association tam|iou`.
pub fn association_by_name(name: &str) -> Result<Association, String> {
    match name {
        "tam" => Ok(Association::Learned),
        "iou" => Ok(Association::MaskIou),
        _ => Err(format!(
            "--association {name}: use tam (the learned TAM) or iou (mask IoU on the shared \
             scan, the paper's ablation baseline)"
        )),
    }
}

/// `Ok` for a thread count the engines take (1..=`exec::MAX_PARTS`).
pub fn check_threads(threads: usize) -> Result<(), String> {
    let max = fourd_core::exec::MAX_PARTS;
    if threads == 0 || threads > max {
        return Err(format!("--threads {threads}: use 1..={max}"));
    }
    Ok(())
}

/// A progress bar of `len` steps (a spinner for 0), hidden unless `show`.
pub fn bar(len: usize, msg: &str, show: bool) -> indicatif::ProgressBar {
    if !show {
        return indicatif::ProgressBar::hidden();
    }
    let pb = if len == 0 {
        let s = indicatif::ProgressBar::new_spinner();
        s.enable_steady_tick(std::time::Duration::from_millis(200));
        s
    } else {
        indicatif::ProgressBar::new(len as u64)
    };
    let template = if len == 0 {
        "{spinner} {msg} {elapsed}"
    } else {
        "{msg} {bar:30} {pos}/{len} {elapsed}"
    };
    if let Ok(style) = indicatif::ProgressStyle::with_template(template) {
        pb.set_style(style);
    }
    pb.set_message(msg.to_string());
    pb
}
