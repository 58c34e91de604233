//! A simulated drive written as a SemanticKITTI sequence folder, the
//! on-disk contract `fourd sim` writes and [`crate::data::read_kitti_drive`]
//! (and the Python training reader) read:
//!
//! - `velodyne/NNNNNN.bin`: f32 little-endian `x, y, z, intensity` per
//!   point (intensity 0..1), in the sensor frame (nuScenes LIDAR_TOP for
//!   `hdl32`, KITTI velodyne for `hdl64`).
//! - `labels/NNNNNN.label`: u32 per point, semantic in the low 16 bits,
//!   instance in the high 16 ([`crate::labels`]): nuScenes ids 0..=16 for
//!   `hdl32`, raw SemanticKITTI ids for `hdl64` ([`super::classes::kitti`]).
//! - `poses.txt`: per frame the 3x4 camera-0 pose, row-major, relative to
//!   frame 0 (`P_0 = I`), so that LiDAR-to-world is `Tr^-1 P Tr` (the
//!   KITTI odometry convention; "world" = the LiDAR frame of frame 0).
//! - `times.txt`: seconds since the first frame.
//! - `calib.txt`: `Tr:` (3x4, LiDAR -> camera 0, the reference camera:
//!   the rig's CAM_FRONT, written whether or not images are), and per
//!   written camera `k` (0-based) `P{k+2}:` (3x4, `K_k [I | 0]`) and
//!   `Tr{k+2}:` (3x4, LiDAR -> camera k).
//! - `image_{k+2}/NNNNNN.png`: camera `k`'s RGB image ([`super::camera::RIG`]
//!   order, CAM_FRONT first).
//! - `sim.json`: `{"format": "fourd-sim/1", "seed", "frames", "lidar",
//!   "classes", "cameras", "image_width", "image_height", "frame_dt"}`.
//!
//! Numbers in the text files are written as the shortest decimal that
//! parses back to the same f64 (Rust's `{:e}`), so a reader gets `P`,
//! `Tr`, the intrinsics and the times bit-exactly; the LiDAR poses it
//! derives (`Tr^-1 P Tr` in f64) match the simulator's relative poses to
//! f64 rounding (~1e-15 relative) before any f32 cast.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Mutex;
use std::time::Instant;

use fourd_core::config::ClassSet;
use fourd_core::engine::clip::{invert_rigid, mul4};

use super::{SimConfig, Simulator};
use crate::options::{bar, check_threads};

/// `sim.json`'s `format`.
pub const FORMAT: &str = "fourd-sim/1";

/// What [`write_drive`] wrote.
#[derive(Clone, Debug, PartialEq)]
pub struct DriveSummary {
    /// Frames written.
    pub frames: usize,
    /// Points over all frames.
    pub points: usize,
    /// Points labelled 0 (ego body) over all frames.
    pub ego_points: usize,
    /// Files written.
    pub files: usize,
}

/// The `sim.json` of `cfg`.
pub fn sim_json(cfg: &SimConfig) -> serde_json::Value {
    serde_json::json!({
        "format": FORMAT,
        "seed": cfg.seed,
        "frames": cfg.frames,
        "lidar": cfg.lidar.name(),
        "classes": crate::metrics::classes::dataset_name(cfg.lidar.class_set()),
        "cameras": cfg.cameras,
        "image_width": cfg.image.0,
        "image_height": cfg.image.1,
        "frame_dt": cfg.frame_dt,
    })
}

/// One `calib.txt` / `poses.txt` row: the top 3 rows of `m`, row-major,
/// shortest round-trip decimals.
fn row3x4(m: &[[f64; 4]; 4]) -> String {
    let v: Vec<String> = m[..3]
        .iter()
        .flat_map(|r| r.iter().map(|x| format!("{x:e}")))
        .collect();
    v.join(" ")
}

/// `K [I | 0]` as a 4x4 (last row unused).
fn projection(k: &[[f64; 3]; 3]) -> [[f64; 4]; 4] {
    let mut p = [[0.0; 4]; 4];
    for i in 0..3 {
        p[i][..3].copy_from_slice(&k[i]);
    }
    p[3][3] = 1.0;
    p
}

/// The text of `calib.txt` for the drive of `sim`.
pub fn calib_txt(sim: &Simulator) -> Result<String, String> {
    let tr = reference_tr(sim)?;
    let mut out = format!("Tr: {}\n", row3x4(&tr));
    for k in 0..sim.config().cameras {
        let (Some(intr), Some(l2c)) = (sim.intrinsic(k), sim.lidar_to_camera(k)) else {
            return Err(format!("sim: no rig camera {k}"));
        };
        out.push_str(&format!("P{}: {}\n", k + 2, row3x4(&projection(&intr))));
        out.push_str(&format!("Tr{}: {}\n", k + 2, row3x4(&l2c)));
    }
    Ok(out)
}

/// `Tr`: LiDAR -> the reference camera 0 (the rig's CAM_FRONT).
fn reference_tr(sim: &Simulator) -> Result<[[f64; 4]; 4], String> {
    sim.lidar_to_camera(0)
        .ok_or_else(|| "sim: the rig has no camera 0".to_string())
}

/// LiDAR pose of frame `k` relative to frame 0 (LiDAR-to-world with
/// world = frame 0's LiDAR frame), f64: what a reader of the written
/// drive gets as `Tr^-1 P Tr`.
pub fn relative_lidar_pose(sim: &Simulator, k: usize) -> [[f64; 4]; 4] {
    mul4(&invert_rigid(&sim.lidar_pose(0)), &sim.lidar_pose(k))
}

/// The text of `poses.txt`: camera-0 poses `P_k = Tr L_k Tr^-1` of the
/// relative LiDAR poses `L_k`.
pub fn poses_txt(sim: &Simulator) -> Result<String, String> {
    let tr = reference_tr(sim)?;
    let tr_inv = invert_rigid(&tr);
    let mut out = String::new();
    for k in 0..sim.config().frames {
        let p = mul4(&mul4(&tr, &relative_lidar_pose(sim, k)), &tr_inv);
        out.push_str(&row3x4(&p));
        out.push('\n');
    }
    Ok(out)
}

/// The text of `times.txt`.
pub fn times_txt(sim: &Simulator) -> String {
    (0..sim.config().frames)
        .map(|k| format!("{:e}\n", sim.time(k)))
        .collect()
}

fn write(path: &Path, bytes: &[u8]) -> Result<(), String> {
    std::fs::write(path, bytes).map_err(|e| format!("writing {}: {e}", path.display()))
}

fn mkdir(path: &Path) -> Result<(), String> {
    std::fs::create_dir_all(path).map_err(|e| format!("creating {}: {e}", path.display()))
}

/// Writes the drive of `cfg` to `dir` (which must not exist or be empty)
/// with `threads` worker threads (frames are independent, so the files do
/// not depend on it); `progress` is stepped once per frame.
pub fn write_drive(
    cfg: &SimConfig,
    dir: &Path,
    threads: usize,
    progress: &indicatif::ProgressBar,
) -> Result<DriveSummary, String> {
    if threads == 0 {
        return Err("sim: threads must be at least 1".into());
    }
    let sim = Simulator::new(cfg)?;
    if dir.exists() {
        let mut entries =
            std::fs::read_dir(dir).map_err(|e| format!("reading {}: {e}", dir.display()))?;
        if !dir.is_dir() || entries.next().is_some() {
            return Err(format!(
                "--out {}: exists and is not an empty folder; give a new folder (a drive is \
                 never written over another)",
                dir.display()
            ));
        }
    }
    let cam_dirs: Vec<PathBuf> = (0..cfg.cameras)
        .map(|k| dir.join(format!("image_{}", k + 2)))
        .collect();
    for d in [dir.join("velodyne"), dir.join("labels")]
        .iter()
        .chain(&cam_dirs)
    {
        mkdir(d)?;
    }
    let json = serde_json::to_string_pretty(&sim_json(cfg)).map_err(|e| e.to_string())?;
    write(&dir.join("sim.json"), format!("{json}\n").as_bytes())?;
    write(&dir.join("calib.txt"), calib_txt(&sim)?.as_bytes())?;
    write(&dir.join("poses.txt"), poses_txt(&sim)?.as_bytes())?;
    write(&dir.join("times.txt"), times_txt(&sim).as_bytes())?;
    let next = AtomicUsize::new(0);
    let totals = Mutex::new((0usize, 0usize, None::<(usize, String)>));
    let ego = ego_label(cfg.lidar.class_set());
    let work = || loop {
        let k = next.fetch_add(1, Ordering::Relaxed);
        if k >= cfg.frames {
            return;
        }
        let res = write_frame(&sim, k, dir, &cam_dirs);
        let mut t = totals.lock().unwrap_or_else(|e| e.into_inner());
        match res {
            Ok((points, labels)) => {
                t.0 += points;
                t.1 += labels.iter().filter(|&&l| l == ego).count();
            }
            Err(e) => {
                // Keep the error of the lowest frame; stop handing out work.
                if t.2.as_ref().is_none_or(|(f, _)| k < *f) {
                    t.2 = Some((k, e));
                }
                next.store(cfg.frames, Ordering::Relaxed);
            }
        }
        progress.inc(1);
    };
    std::thread::scope(|s| {
        for _ in 1..threads.min(cfg.frames) {
            s.spawn(work);
        }
        work();
    });
    let (points, ego_points, err) = totals.into_inner().unwrap_or_else(|e| e.into_inner());
    if let Some((_, e)) = err {
        return Err(e);
    }
    Ok(DriveSummary {
        frames: cfg.frames,
        points,
        ego_points,
        files: 4 + cfg.frames * (2 + cfg.cameras),
    })
}

/// The packed label of an ego-body point (0 in both class sets).
const fn ego_label(_set: ClassSet) -> u32 {
    crate::labels::pack(super::classes::IGNORE as u16, 0)
}

/// Simulates and writes frame `k`: scan, labels, images. Returns the point
/// count and the labels.
fn write_frame(
    sim: &Simulator,
    k: usize,
    dir: &Path,
    cam_dirs: &[PathBuf],
) -> Result<(usize, Vec<u32>), String> {
    let f = sim.frame(k)?;
    let bin: Vec<u8> = f
        .scan
        .points
        .iter()
        .flat_map(|p| p.iter().flat_map(|x| x.to_le_bytes()))
        .collect();
    write(&dir.join(format!("velodyne/{k:06}.bin")), &bin)?;
    crate::labels::write_labels(&dir.join(format!("labels/{k:06}.label")), &f.labels)?;
    for (cam, cdir) in f.cameras.iter().zip(cam_dirs) {
        let path = cdir.join(format!("{k:06}.png"));
        image::save_buffer(
            &path,
            &cam.rgb,
            cam.width,
            cam.height,
            image::ExtendedColorType::Rgb8,
        )
        .map_err(|e| format!("writing {}: {e}", path.display()))?;
    }
    Ok((f.scan.points.len(), f.labels))
}

/// What `fourd sim` does: [`write_drive`] with a progress bar, after
/// checking `threads`; returns the line to print (what was written, how
/// many points, how long it took).
pub fn write_drive_printout(cfg: &SimConfig, dir: &Path, threads: usize) -> Result<String, String> {
    check_threads(threads)?;
    let bar = bar(cfg.frames, "sim", true);
    let t0 = Instant::now();
    let summary = write_drive(cfg, dir, threads, &bar)?;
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
        dir.display(),
        summary.points,
        100.0 * summary.ego_points as f64 / summary.points.max(1) as f64,
        summary.files
    ))
}
