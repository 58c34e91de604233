//! The sequences `fourd eval` and `fourd demo` run: a SemanticKITTI
//! sequence folder, real or simulated by `fourd sim` (with its `labels/`
//! ground truth when present, its cameras), a
//! nuScenes sample (no per-point ground truth), or a simulated drive (with
//! ground truth), and the even thinning that fits scans into a config.

use std::path::{Path, PathBuf};

use fourd_core::config::ClassSet;

use crate::data::{
    read_kitti_drive, read_nuscenes_sample_with, read_sim_json, DriveRead, OwnedCamera, OwnedScan,
};
use crate::labels::read_labels_expect;
use crate::sim::{simulate, SimConfig};

/// One sequence in time order, with optional per-point ground truth.
#[derive(Clone, Debug)]
pub struct Sequence {
    /// Scans in time order (frame `k` is `scans[k]`).
    pub scans: Vec<OwnedScan>,
    /// Cameras of each scan (empty lists for LiDAR-only data).
    pub cameras: Vec<Vec<OwnedCamera>>,
    /// Packed ground-truth labels per scan, one per point, in the file
    /// encoding of `set` ([`crate::metrics::classes`]); `None` when the
    /// data has none.
    pub gt: Option<Vec<Vec<u32>>>,
    /// The class set (and file encoding) of the data.
    pub set: ClassSet,
    /// What the sequence is, for reports ("sim seed 1, 4 frames", a path).
    pub source: String,
    /// What was done to the data or is missing from it, for reports.
    pub notes: Vec<String>,
}

impl Sequence {
    /// Checks that cameras and ground truth line up with the scans (one
    /// list per scan, one label per point), naming the first frame that
    /// does not.
    pub fn validate(&self) -> Result<(), String> {
        let bad = |what: String| Err(format!("{}: {what}", self.source));
        let scans = self.scans.len();
        if scans == 0 {
            return bad("no frames".into());
        }
        if self.cameras.len() != scans {
            return bad(format!(
                "{} camera lists for {scans} scans",
                self.cameras.len()
            ));
        }
        if let Some(gt) = &self.gt {
            if gt.len() != scans {
                return bad(format!(
                    "ground truth for {} frames, but {scans} scans",
                    gt.len()
                ));
            }
            for (k, (g, s)) in gt.iter().zip(&self.scans).enumerate() {
                if g.len() != s.points.len() {
                    let n = s.points.len();
                    return bad(format!("frame {k} has {} labels for {n} points", g.len()));
                }
            }
        }
        Ok(())
    }

    /// Thins every scan larger than `max_points` evenly (every `step`-th
    /// point, `step = ceil(len / max_points)`), its ground truth with it,
    /// and notes it.
    pub fn thin_to(&mut self, max_points: usize) {
        let cap = max_points.max(1);
        let mut steps = Vec::new();
        for (k, s) in self.scans.iter_mut().enumerate() {
            let step = s.points.len().div_ceil(cap);
            if step > 1 {
                s.points = s.points.iter().step_by(step).copied().collect();
                if let Some(g) = self.gt.as_mut().and_then(|g| g.get_mut(k)) {
                    *g = g.iter().step_by(step).copied().collect();
                }
                steps.push(step);
            }
        }
        if let (Some(lo), Some(hi)) = (steps.iter().min(), steps.iter().max()) {
            let step = if lo == hi {
                format!("1 point in {lo}")
            } else {
                format!("1 point in {lo} to {hi}")
            };
            self.notes.push(format!(
                "{} of {} scans thinned evenly to {step} to fit {cap} points per scan",
                steps.len(),
                self.scans.len()
            ));
        }
    }
}

/// The class set of sequence folder `dir`'s labels: its `sim.json`'s
/// `classes` for a simulated drive, SemanticKITTI for a real sequence.
pub fn sequence_class_set(dir: &Path) -> Result<ClassSet, String> {
    Ok(read_sim_json(dir)?.map_or(ClassSet::SemanticKitti, |m| m.classes))
}

/// Where a sequence comes from (`--semantickitti`, `--nuscenes`, `--sim`).
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Source {
    /// A SemanticKITTI sequence folder, real or written by `fourd sim`.
    SemanticKitti(PathBuf),
    /// A nuScenes sample folder (one frame).
    NuScenes(PathBuf),
    /// A simulated drive from this seed.
    Sim(u64),
}

impl Source {
    /// The one source of the three options, or the error asking for
    /// exactly one.
    pub fn from_options(
        semantickitti: Option<&Path>,
        nuscenes: Option<&Path>,
        sim: Option<u64>,
    ) -> Result<Source, String> {
        match (semantickitti, nuscenes, sim) {
            (Some(d), None, None) => Ok(Source::SemanticKitti(d.to_path_buf())),
            (None, Some(d), None) => Ok(Source::NuScenes(d.to_path_buf())),
            (None, None, Some(s)) => Ok(Source::Sim(s)),
            _ => Err(
                "give exactly one of --semantickitti SEQ_DIR, --nuscenes DIR, --sim SEED".into(),
            ),
        }
    }
}

/// `cfg`'s most cameras, after checking that `--cameras` (when given) is
/// not more.
pub fn max_cameras(
    cfg: &fourd_core::config::Config,
    asked: Option<usize>,
) -> Result<usize, String> {
    let max = cfg.capacities.max_cameras;
    match asked {
        Some(c) if c > max => Err(format!(
            "--cameras {c}: the {} config takes at most {max}",
            cfg.name
        )),
        _ => Ok(max),
    }
}

/// The first `frames` frames (all when `None`) of the SemanticKITTI
/// sequence folder `dir`, LiDAR only: [`read_semantickitti_with`] without
/// cameras.
pub fn read_semantickitti(dir: &Path, frames: Option<usize>) -> Result<Sequence, String> {
    read_semantickitti_with(dir, DriveRead::lidar(frames))
}

/// The frames of the sequence folder `dir` (real SemanticKITTI, or a
/// simulated drive written by `fourd sim`, whose `sim.json` gives the class
/// set) that `read` asks for, with its cameras (`image_2` ...,
/// [`read_kitti_drive`]) and ground truth from `dir/labels/` when that
/// folder exists (then every frame needs its `NNNNNN.label`, with one
/// label per point).
pub fn read_semantickitti_with(dir: &Path, read: DriveRead) -> Result<Sequence, String> {
    if !dir.join("velodyne").is_dir() {
        return Err(format!(
            "--semantickitti {}: not a SemanticKITTI sequence folder (it has no velodyne/); give \
             a folder like sequences/00 holding velodyne/, calib.txt, poses.txt, times.txt",
            dir.display()
        ));
    }
    let drive = read_kitti_drive(dir, read)?;
    let scans = drive.scans;
    let labels = dir.join("labels");
    let mut notes = Vec::new();
    let gt = if labels.is_dir() {
        let mut gt = Vec::new();
        for (k, s) in scans.iter().enumerate() {
            let of = format!("the scan velodyne/{k:06}.bin");
            gt.push(read_labels_expect(
                &labels.join(format!("{k:06}.label")),
                s.points.len(),
                &of,
            )?);
        }
        Some(gt)
    } else {
        notes.push(format!(
            "{} has no labels/ folder: no ground truth, so no metrics vs ground truth (only \
             int8-vs-float agreement)",
            dir.display()
        ));
        None
    };
    if !drive.cameras_left_out.is_empty() {
        notes.push(format!(
            "cameras beyond {} left out: {}",
            read.max_cameras,
            drive.cameras_left_out.join(", ")
        ));
    }
    let n = scans.len();
    let cams = drive.cameras.first().map_or(0, Vec::len);
    let what = match &drive.sim {
        Some(m) => format!(
            "simulated {} drive, seed {}, {} classes",
            m.lidar,
            m.seed,
            crate::metrics::classes::dataset_name(m.classes)
        ),
        None => "semantickitti".to_string(),
    };
    Ok(Sequence {
        cameras: drive.cameras,
        scans,
        gt,
        set: drive.set,
        source: format!("{what} {} ({n} frames, {cams} camera(s))", dir.display()),
        notes,
    })
}

/// The nuScenes sample folder `dir` (`calib.json` + `samples/`) as a
/// one-frame sequence with up to `max_cameras` cameras resized to `image`
/// (CAM_FRONT first, then the others in name order).
/// nuScenes samples carry no per-point labels: no ground truth.
pub fn read_nuscenes(
    dir: &Path,
    image: (u32, u32),
    max_cameras: usize,
) -> Result<Sequence, String> {
    read_nuscenes_with(dir, image, max_cameras, false)
}

/// [`read_nuscenes`], keeping each camera's decoded image before the resize
/// ([`OwnedCamera::source`]) when `keep_sources` (`fourd trace`).
pub fn read_nuscenes_with(
    dir: &Path,
    image: (u32, u32),
    max_cameras: usize,
    keep_sources: bool,
) -> Result<Sequence, String> {
    if !dir.join("calib.json").is_file() {
        return Err(format!(
            "--nuscenes {}: not a nuScenes sample folder (it has no calib.json); give a folder \
             holding calib.json and samples/ like ../shared/data/nuscenes",
            dir.display()
        ));
    }
    let (scan, mut cams) = read_nuscenes_sample_with(dir, image.0, image.1, keep_sources)?;
    // CAM_FRONT first (as the simulator's rig), the others in name order.
    cams.sort_by_key(|c| c.name != "CAM_FRONT");
    let mut notes = vec![
        "nuScenes samples have no per-point ground truth: no metrics vs ground truth (only \
         int8-vs-float agreement)"
            .to_string(),
    ];
    if cams.len() > max_cameras {
        let dropped: Vec<String> = cams.drain(max_cameras..).map(|c| c.name).collect();
        notes.push(format!(
            "cameras beyond the config's {max_cameras} left out: {}",
            dropped.join(", ")
        ));
    }
    Ok(Sequence {
        scans: vec![scan],
        cameras: vec![cams],
        gt: None,
        set: ClassSet::NuScenes,
        source: format!("nuscenes {} (1 frame)", dir.display()),
        notes,
    })
}

/// A simulated drive of `frames` frames from `seed` with `cameras`
/// cameras of `image` size (nuScenes classes, with ground truth).
pub fn simulate_sequence(
    seed: u64,
    frames: usize,
    cameras: usize,
    image: (u32, u32),
) -> Result<Sequence, String> {
    let cfg = SimConfig {
        seed,
        frames,
        cameras,
        image,
        ..SimConfig::default()
    };
    let drive = simulate(&cfg)?;
    let mut scans = Vec::new();
    let mut cams = Vec::new();
    let mut gt = Vec::new();
    for f in drive.frames {
        scans.push(f.scan);
        cams.push(f.cameras);
        gt.push(f.labels);
    }
    Ok(Sequence {
        scans,
        cameras: cams,
        gt: Some(gt),
        set: ClassSet::NuScenes,
        source: format!(
            "sim seed {seed} ({frames} frames, {cameras} camera(s) at {}x{})",
            image.0, image.1
        ),
        notes: Vec::new(),
    })
}
