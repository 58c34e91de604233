//! `fourd sim --seed S --frames N --out DIR [--lidar hdl32|hdl64]
//! [--cameras K] [--image WxH] [--threads T]`: a simulated drive written
//! as a SemanticKITTI sequence folder ([`crate::sim::files`] has the
//! layout, [`files::write_drive`] writes it), with a progress bar.

use std::path::PathBuf;
use std::time::Instant;

use crate::options::{bar, check_threads};
use crate::sim::{files, LidarModel, SimConfig};

/// Arguments of `fourd sim`.
#[derive(clap::Args, Clone, Debug)]
pub struct SimArgs {
    /// Seed of the world, the traffic and the sensor noise.
    #[arg(long)]
    pub seed: u64,
    /// Frames (LiDAR sweeps, each with its camera images).
    #[arg(long)]
    pub frames: usize,
    /// Output folder (new or empty): velodyne/, labels/, poses.txt,
    /// calib.txt, times.txt, image_N/, sim.json.
    #[arg(long)]
    pub out: PathBuf,
    /// LiDAR: hdl32 (32 beams, 70 m, 20 Hz, nuScenes frame and classes) or
    /// hdl64 (64 beams +2 to -24.9 degrees, 120 m, 10 Hz, KITTI velodyne
    /// frame, raw SemanticKITTI classes).
    #[arg(long, default_value = "hdl32")]
    pub lidar: String,
    /// Cameras, 0..=6 (nuScenes rig order, CAM_FRONT first).
    #[arg(long, default_value_t = 0)]
    pub cameras: usize,
    /// Image size WIDTHxHEIGHT (the embedded preset's by default).
    #[arg(long, default_value = "428x240")]
    pub image: String,
    /// Worker threads (frames are independent; the files do not depend on
    /// it).
    #[arg(long, default_value_t = 2)]
    pub threads: usize,
}

fn parse_image(s: &str) -> Result<(u32, u32), String> {
    let bad = || format!("--image {s:?}: give WIDTHxHEIGHT, e.g. 428x240");
    let (w, h) = s.split_once(['x', 'X']).ok_or_else(bad)?;
    Ok((
        w.trim().parse().map_err(|_| bad())?,
        h.trim().parse().map_err(|_| bad())?,
    ))
}

/// The simulator config of `args`.
pub fn sim_config(args: &SimArgs) -> Result<SimConfig, String> {
    let lidar = LidarModel::by_name(&args.lidar).map_err(|e| format!("--lidar: {e}"))?;
    let cfg = SimConfig {
        seed: args.seed,
        frames: args.frames,
        cameras: args.cameras,
        image: parse_image(&args.image)?,
        ..SimConfig::with_lidar(lidar)
    };
    cfg.validate()?;
    Ok(cfg)
}

/// `fourd sim`: writes the drive with a progress bar; the line to print.
pub fn run(args: &SimArgs) -> Result<String, String> {
    let cfg = sim_config(args)?;
    check_threads(args.threads)?;
    let bar = bar(cfg.frames, "sim", true);
    let t0 = Instant::now();
    let summary = files::write_drive(&cfg, &args.out, args.threads, &bar)?;
    bar.finish_and_clear();
    let secs = t0.elapsed().as_secs_f64();
    Ok(format!(
        "wrote a {} drive (seed {}, {} frames, {} camera(s), {} classes) to {} in {secs:.1} s: \
         {} points ({:.1} % ego-body returns, label 0), {} files",
        cfg.lidar.name(),
        cfg.seed,
        summary.frames,
        cfg.cameras,
        crate::metrics::classes::dataset_name(cfg.lidar.class_set()),
        args.out.display(),
        summary.points,
        100.0 * summary.ego_points as f64 / summary.points.max(1) as f64,
        summary.files
    ))
}
