//! `fourd sim --seed S --frames N --out DIR [--lidar hdl32|hdl64]
//! [--cameras K] [--image WxH] [--threads T]`: a simulated drive written
//! as a SemanticKITTI sequence folder ([`crate::sim::files`] has the
//! layout, [`files::write_drive_printout`] writes it with a progress bar).

use std::path::PathBuf;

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

/// `fourd sim`: writes the drive with a progress bar
/// ([`files::write_drive_printout`]); the line to print.
pub fn run(args: &SimArgs) -> Result<String, String> {
    files::write_drive_printout(&sim_config(args)?, &args.out, args.threads)
}
