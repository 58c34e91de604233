//! Readers for drives: SemanticKITTI sequence folders (velodyne `.bin`,
//! `poses.txt`, `calib.txt`, `times.txt`, camera folders `image_N`; real,
//! or simulated ones with their `sim.json`, [`crate::sim::files`]) and
//! nuScenes samples
//! (`.pcd.bin`, the camera JPEGs, a `calib.json` shaped like the shared
//! sample's), as owned scans and cameras that borrow into engine clips.
//!
//! Errors are `String`s saying which file and what is wrong (the CLI prints
//! them as they are).

use std::path::Path;

use fourd_core::config::ClassSet;
use fourd_core::engine::clip::{invert_rigid as inv_rigid, mul4 as mul};

pub use crate::clips::{OwnedCamera, OwnedScan, SourceImage};

fn parse_row(line: &str) -> Result<Vec<f64>, String> {
    line.split_whitespace()
        .map(|t| t.parse::<f64>().map_err(|e| format!("{t:?}: {e}")))
        .collect()
}

fn read(path: &Path) -> Result<Vec<u8>, String> {
    std::fs::read(path).map_err(|e| format!("reading {}: {e}", path.display()))
}

fn read_text(path: &Path) -> Result<String, String> {
    std::fs::read_to_string(path).map_err(|e| format!("reading {}: {e}", path.display()))
}

fn f32s(bytes: &[u8], per: usize, path: &Path) -> Result<Vec<Vec<f32>>, String> {
    if bytes.len() % (4 * per) != 0 {
        return Err(format!(
            "{}: {} bytes is not a whole number of {per}-float points",
            path.display(),
            bytes.len()
        ));
    }
    Ok(bytes
        .chunks_exact(4 * per)
        .map(|c| {
            c.chunks_exact(4)
                .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
                .collect()
        })
        .collect())
}

/// A SemanticKITTI / KITTI velodyne scan: `[x, y, z, remission]` per point.
pub fn read_kitti_bin(path: &Path) -> Result<Vec<[f32; 4]>, String> {
    Ok(f32s(&read(path)?, 4, path)?
        .into_iter()
        .map(|p| [p[0], p[1], p[2], p[3]])
        .collect())
}

/// A nuScenes `.pcd.bin`: `[x, y, z, intensity / 255]` per point (the
/// ring index is dropped).
pub fn read_nuscenes_bin(path: &Path) -> Result<Vec<[f32; 4]>, String> {
    Ok(f32s(&read(path)?, 5, path)?
        .into_iter()
        .map(|p| [p[0], p[1], p[2], p[3] / 255.0])
        .collect())
}

fn to4(m: &[f64]) -> [[f64; 4]; 4] {
    let mut r = [[0.0; 4]; 4];
    for i in 0..3 {
        for j in 0..4 {
            r[i][j] = m[i * 4 + j];
        }
    }
    r[3][3] = 1.0;
    r
}

fn f32m(m: &[[f64; 4]; 4]) -> [[f32; 4]; 4] {
    m.map(|r| r.map(|x| x as f32))
}

/// The first `frames` frames (all when `None`) of the SemanticKITTI
/// sequence folder `dir`, with velodyne-to-world poses (`Tr^-1 P_cam Tr`,
/// the KITTI odometry convention) and times; no cameras
/// ([`read_kitti_drive`] reads those too).
pub fn read_kitti_sequence(dir: &Path, frames: Option<usize>) -> Result<Vec<OwnedScan>, String> {
    Ok(read_kitti_drive(dir, DriveRead::lidar(frames))?.scans)
}

/// A simulated drive's `sim.json` ([`crate::sim::files`]).
#[derive(Clone, Debug, PartialEq)]
pub struct SimMeta {
    /// Seed.
    pub seed: u64,
    /// Frames written.
    pub frames: usize,
    /// `hdl32` or `hdl64`.
    pub lidar: String,
    /// The class set of `labels/`.
    pub classes: ClassSet,
    /// Cameras written (`image_2` ...).
    pub cameras: usize,
    /// Image `(width, height)`.
    pub image: (u32, u32),
    /// Seconds between frames.
    pub frame_dt: f64,
}

/// The `sim.json` of sequence folder `dir`, `None` when it has none (a
/// real SemanticKITTI sequence).
pub fn read_sim_json(dir: &Path) -> Result<Option<SimMeta>, String> {
    let path = dir.join("sim.json");
    if !path.exists() {
        return Ok(None);
    }
    let text = read_text(&path)?;
    let v: serde_json::Value =
        serde_json::from_str(&text).map_err(|e| format!("{}: {e}", path.display()))?;
    let bad = |what: &str| format!("{}: {what}", path.display());
    let format = v["format"].as_str().unwrap_or("");
    if format != crate::sim::files::FORMAT {
        return Err(bad(&format!(
            "format {:?}, this reader takes {:?}",
            v["format"],
            crate::sim::files::FORMAT
        )));
    }
    let uint = |key: &str| {
        v[key]
            .as_u64()
            .ok_or_else(|| bad(&format!("{key} is not a non-negative integer")))
    };
    let classes = v["classes"]
        .as_str()
        .ok_or_else(|| bad("classes is not a string"))?;
    let classes = crate::metrics::classes::dataset_by_name(classes).map_err(|e| bad(&e))?;
    let lidar = v["lidar"]
        .as_str()
        .ok_or_else(|| bad("lidar is not a string"))?;
    crate::sim::LidarModel::by_name(lidar).map_err(|e| bad(&e))?;
    let side = |key: &str| -> Result<u32, String> {
        u32::try_from(uint(key)?).map_err(|_| bad(&format!("{key} is too large")))
    };
    let cameras = uint("cameras")? as usize;
    if cameras > CAMERA_SLOTS {
        return Err(bad(&format!("cameras = {cameras}, at most {CAMERA_SLOTS}")));
    }
    Ok(Some(SimMeta {
        seed: uint("seed")?,
        frames: uint("frames")? as usize,
        lidar: lidar.to_string(),
        classes,
        cameras,
        image: (side("image_width")?, side("image_height")?),
        frame_dt: v["frame_dt"]
            .as_f64()
            .ok_or_else(|| bad("frame_dt is not a number"))?,
    }))
}

/// Camera folders a sequence may have: `image_2` ... `image_7`.
pub const CAMERA_SLOTS: usize = 6;

/// One camera's intrinsic (3x3) and LiDAR-to-camera (4x4), f64.
pub type CameraCalib = ([[f64; 3]; 3], [[f64; 4]; 4]);

/// The calibration of a sequence folder (`calib.txt`).
#[derive(Clone, Debug, PartialEq)]
pub struct KittiCalib {
    /// `Tr`: LiDAR -> camera 0.
    pub tr: [[f64; 4]; 4],
    /// Every `KEY: 12 numbers` line, by key (`P0`, `P2`, `Tr2`, ...).
    pub rows: Vec<(String, [f64; 12])>,
}

impl KittiCalib {
    /// The 12 values of line `key`.
    pub fn row(&self, key: &str) -> Option<&[f64; 12]> {
        self.rows.iter().find(|(k, _)| k == key).map(|(_, v)| v)
    }

    /// Intrinsic and LiDAR-to-camera of camera folder `image_{n}`:
    /// intrinsic = `P{n}[:, :3]`, lidar_to_camera = `[I | K^-1 P{n}[:, 3]]
    /// (Tr{n} if present, else Tr)` (real KITTI: `P2 = K [I | t]`, no
    /// `Tr2`; simulated drives: `P{n} = K [I | 0]` and `Tr{n}`). `None`
    /// when there is no `P{n}`; an error when `K` is singular.
    pub fn camera(&self, n: usize) -> Result<Option<CameraCalib>, String> {
        let Some(p) = self.row(&format!("P{n}")) else {
            return Ok(None);
        };
        let k = [0, 1, 2].map(|i| [p[4 * i], p[4 * i + 1], p[4 * i + 2]]);
        let t = [p[3], p[7], p[11]];
        let kinv = invert3(&k).ok_or_else(|| format!("P{n}: its 3x3 part is singular"))?;
        let mut l2c = match self.row(&format!("Tr{n}")) {
            Some(tr) => to4(tr),
            None => self.tr,
        };
        // [I | K^-1 t] * l2c: row i gains (K^-1 t)_i * (0, 0, 0, 1).
        for (i, row) in l2c.iter_mut().take(3).enumerate() {
            row[3] += (0..3).map(|j| kinv[i][j] * t[j]).sum::<f64>();
        }
        Ok(Some((k, l2c)))
    }
}

fn invert3(m: &[[f64; 3]; 3]) -> Option<[[f64; 3]; 3]> {
    let c = |i: usize, j: usize| {
        let (a, b) = ((i + 1) % 3, (i + 2) % 3);
        let (x, y) = ((j + 1) % 3, (j + 2) % 3);
        m[a][x] * m[b][y] - m[a][y] * m[b][x]
    };
    let det: f64 = (0..3).map(|j| m[0][j] * c(0, j)).sum();
    if !(det.is_finite() && det.abs() > 1e-300) {
        return None;
    }
    // inverse[i][j] = cofactor(j, i) / det.
    Some([0, 1, 2].map(|i| [0, 1, 2].map(|j| c(j, i) / det)))
}

/// Reads `calib.txt` (every `KEY: 12 numbers` line; `Tr` required).
pub fn read_kitti_calib(path: &Path) -> Result<KittiCalib, String> {
    let text = read_text(path)?;
    let mut rows = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let Some((key, vals)) = line.split_once(':') else {
            if line.trim().is_empty() {
                continue;
            }
            return Err(format!(
                "{} line {}: not `KEY: values`",
                path.display(),
                i + 1
            ));
        };
        let vals =
            parse_row(vals).map_err(|e| format!("{} line {}: {e}", path.display(), i + 1))?;
        let v: [f64; 12] = vals.as_slice().try_into().map_err(|_| {
            format!(
                "{} line {}: {} has {} values, not 12",
                path.display(),
                i + 1,
                key.trim(),
                vals.len()
            )
        })?;
        if v.iter().any(|x| !x.is_finite()) {
            return Err(format!(
                "{} line {}: {} has a non-finite value",
                path.display(),
                i + 1,
                key.trim()
            ));
        }
        rows.push((key.trim().to_string(), v));
    }
    let tr = rows
        .iter()
        .find(|(k, _)| k == "Tr")
        .map(|(_, v)| to4(v))
        .ok_or_else(|| format!("{}: no Tr line", path.display()))?;
    Ok(KittiCalib { tr, rows })
}

/// A sequence folder: scans, cameras per scan, the class set of its
/// labels, and its `sim.json` when simulated.
#[derive(Clone, Debug)]
pub struct KittiDrive {
    /// Scans with LiDAR-to-world poses (`Tr^-1 P Tr`) and times.
    pub scans: Vec<OwnedScan>,
    /// Per scan, its cameras (`image_2`, `image_3`, ... in folder order).
    pub cameras: Vec<Vec<OwnedCamera>>,
    /// The class set of `labels/`: `sim.json`'s `classes`, SemanticKITTI
    /// without one.
    pub set: ClassSet,
    /// `sim.json`, for simulated drives.
    pub sim: Option<SimMeta>,
    /// Camera folders present but not read (beyond `max_cameras`).
    pub cameras_left_out: Vec<String>,
}

/// What to read of a sequence folder ([`read_kitti_drive`]): how many
/// frames, and how many cameras at what image size.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct DriveRead {
    /// The first `frames` frames (all when `None`).
    pub frames: Option<usize>,
    /// Camera images resized to `(width, height)` when given and different.
    pub image: Option<(u32, u32)>,
    /// Cameras to read at most (0: LiDAR only).
    pub max_cameras: usize,
}

impl DriveRead {
    /// The first `frames` frames (all when `None`), LiDAR only.
    pub fn lidar(frames: Option<usize>) -> Self {
        DriveRead {
            frames,
            ..Self::default()
        }
    }
}

/// The first `frames` frames (all when `None`) of sequence folder `dir`
/// (real SemanticKITTI or a simulated drive, [`crate::sim::files`]) with
/// up to `max_cameras` cameras: the folders `image_2` ... `image_7` that
/// exist (a simulated drive: exactly the `sim.json` cameras), each frame's
/// `NNNNNN.png`, resized to `image` when given and different (intrinsics
/// scaled per axis, as the nuScenes reader does), calibration by
/// [`KittiCalib::camera`]; `frames`, `image`, `max_cameras` from `read`.
pub fn read_kitti_drive(dir: &Path, read: DriveRead) -> Result<KittiDrive, String> {
    let DriveRead {
        frames,
        image,
        max_cameras,
    } = read;
    let sim = read_sim_json(dir)?;
    let calib_path = dir.join("calib.txt");
    let calib = read_kitti_calib(&calib_path)?;
    let tr_inv = inv_rigid(&calib.tr);
    let poses_path = dir.join("poses.txt");
    let times_path = dir.join("times.txt");
    let poses = read_text(&poses_path)?;
    let times = read_text(&times_path)?;
    // Camera folders.
    let mut cams = Vec::new();
    let mut left_out = Vec::new();
    for slot in 0..CAMERA_SLOTS {
        let n = slot + 2;
        let folder = dir.join(format!("image_{n}"));
        let expected = sim.as_ref().map(|m| slot < m.cameras);
        if !folder.is_dir() {
            if expected == Some(true) {
                return Err(format!(
                    "{}: missing (sim.json says {} cameras)",
                    folder.display(),
                    sim.as_ref().map_or(0, |m| m.cameras)
                ));
            }
            continue;
        }
        if expected == Some(false) {
            continue;
        }
        if cams.len() >= max_cameras {
            left_out.push(format!("image_{n}"));
            continue;
        }
        let (k, l2c) = calib.camera(n)?.ok_or_else(|| {
            format!(
                "{}: no P{n} line for the camera folder image_{n}",
                calib_path.display()
            )
        })?;
        let name = match &sim {
            Some(_) => crate::sim::camera::RIG
                .get(slot)
                .map_or(format!("image_{n}"), |c| c.name.to_string()),
            None => format!("image_{n}"),
        };
        cams.push((folder, name, k, l2c));
    }
    let n = frames.unwrap_or(usize::MAX);
    let want = sim.as_ref().map_or(n, |m| m.frames.min(n));
    let (mut scans, mut cameras) = (Vec::new(), Vec::new());
    let mut pose_lines = poses.lines();
    let mut time_lines = times.lines();
    for i in 0..n {
        let bin = dir.join(format!("velodyne/{i:06}.bin"));
        if !bin.exists() {
            if sim.is_some() && i < want {
                return Err(format!(
                    "{}: missing (sim.json says {} frames)",
                    bin.display(),
                    want
                ));
            }
            break;
        }
        let (Some(p), Some(t)) = (pose_lines.next(), time_lines.next()) else {
            if sim.is_some() && i < want {
                return Err(format!(
                    "{} / {}: fewer lines than the {want} frames of sim.json",
                    poses_path.display(),
                    times_path.display()
                ));
            }
            break;
        };
        let row =
            parse_row(p).map_err(|e| format!("{} line {}: {e}", poses_path.display(), i + 1))?;
        if row.len() != 12 {
            return Err(format!(
                "{} line {}: {} values, not 12",
                poses_path.display(),
                i + 1,
                row.len()
            ));
        }
        let time = t
            .trim()
            .parse()
            .map_err(|e| format!("{} line {}: {e}", times_path.display(), i + 1))?;
        scans.push(OwnedScan {
            points: read_kitti_bin(&bin)?,
            pose: f32m(&mul(&mul(&tr_inv, &to4(&row)), &calib.tr)),
            time,
        });
        let mut frame_cams = Vec::new();
        for (folder, name, k, l2c) in &cams {
            frame_cams.push(read_camera(
                &folder.join(format!("{i:06}.png")),
                name,
                k,
                l2c,
                image,
            )?);
        }
        cameras.push(frame_cams);
    }
    if scans.is_empty() {
        return Err(format!("{}: no frames", dir.display()));
    }
    Ok(KittiDrive {
        scans,
        cameras,
        set: sim.as_ref().map_or(ClassSet::SemanticKitti, |m| m.classes),
        sim,
        cameras_left_out: left_out,
    })
}

fn read_camera(
    path: &Path,
    name: &str,
    k: &[[f64; 3]; 3],
    l2c: &[[f64; 4]; 4],
    image: Option<(u32, u32)>,
) -> Result<OwnedCamera, String> {
    let decoded = image::open(path).map_err(|e| format!("{}: {e}", path.display()))?;
    let (w0, h0) = (decoded.width(), decoded.height());
    let (w, h) = image.unwrap_or((w0, h0));
    if w == 0 || h == 0 {
        return Err(format!("{}: resize to {w}x{h}", path.display()));
    }
    let (sx, sy) = (w as f64 / w0 as f64, h as f64 / h0 as f64);
    let (intrinsic, rgb) = if (w, h) == (w0, h0) {
        (k.map(|r| r.map(|x| x as f32)), decoded.to_rgb8().into_raw())
    } else {
        let scaled = [
            [k[0][0] * sx, k[0][1] * sx, k[0][2] * sx],
            [k[1][0] * sy, k[1][1] * sy, k[1][2] * sy],
            k[2],
        ];
        let img = decoded
            .resize_exact(w, h, image::imageops::FilterType::Triangle)
            .to_rgb8();
        (scaled.map(|r| r.map(|x| x as f32)), img.into_raw())
    };
    Ok(OwnedCamera {
        name: name.to_string(),
        intrinsic,
        lidar_to_camera: f32m(l2c),
        width: w,
        height: h,
        rgb,
        source: None,
    })
}

fn json_mat<const R: usize, const C: usize>(
    v: &serde_json::Value,
    what: &str,
) -> Result<[[f64; C]; R], String> {
    let mut m = [[0.0; C]; R];
    for (i, row) in m.iter_mut().enumerate() {
        for (j, x) in row.iter_mut().enumerate() {
            *x = v[i][j]
                .as_f64()
                .ok_or_else(|| format!("calib.json: {what}[{i}][{j}] is not a number"))?;
        }
    }
    Ok(m)
}

/// The nuScenes sample in `dir` (`calib.json` + `samples/`): LiDAR points
/// (`intensity / 255`), the LiDAR-to-world pose (`ego2global lidar2ego`),
/// and the cameras in calib.json order (sorted by name) resized to `width x
/// height` (intrinsics scaled).
pub fn read_nuscenes_sample(
    dir: &Path,
    width: u32,
    height: u32,
) -> Result<(OwnedScan, Vec<OwnedCamera>), String> {
    read_nuscenes_sample_with(dir, width, height, false)
}

/// [`read_nuscenes_sample`], keeping each camera's decoded image before
/// the resize in [`OwnedCamera::source`] when `keep_source`.
pub fn read_nuscenes_sample_with(
    dir: &Path,
    width: u32,
    height: u32,
    keep_source: bool,
) -> Result<(OwnedScan, Vec<OwnedCamera>), String> {
    // calib.json writes unknown box velocities as bare NaN (not JSON).
    let text = read_text(&dir.join("calib.json"))?.replace("NaN", "null");
    let calib: serde_json::Value =
        serde_json::from_str(&text).map_err(|e| format!("calib.json: {e}"))?;
    let l2e: [[f64; 4]; 4] = json_mat(&calib["lidar"]["lidar2ego"], "lidar.lidar2ego")?;
    let e2g: [[f64; 4]; 4] = json_mat(&calib["ego2global"], "ego2global")?;
    let pts = calib["lidar"]["points"]
        .as_str()
        .ok_or("calib.json: lidar.points is not a path")?;
    let scan = OwnedScan {
        points: read_nuscenes_bin(&dir.join(pts))?,
        pose: f32m(&mul(&e2g, &l2e)),
        time: calib["timestamp"]
            .as_f64()
            .ok_or("calib.json: timestamp is not a number")?,
    };
    let mut cams = Vec::new();
    let cmap = calib["cameras"]
        .as_object()
        .ok_or("calib.json: cameras is not an object")?;
    for (name, c) in cmap {
        let k: [[f64; 3]; 3] = json_mat(&c["cam2img"], "cam2img")?;
        let l2c: [[f64; 4]; 4] = json_mat(&c["lidar2cam"], "lidar2cam")?;
        let w0 = c["width"].as_f64().ok_or("calib.json: camera width")?;
        let h0 = c["height"].as_f64().ok_or("calib.json: camera height")?;
        let (sx, sy) = (width as f64 / w0, height as f64 / h0);
        let intrinsic = [
            [
                (k[0][0] * sx) as f32,
                (k[0][1] * sx) as f32,
                (k[0][2] * sx) as f32,
            ],
            [0.0, (k[1][1] * sy) as f32, (k[1][2] * sy) as f32],
            [0.0, 0.0, k[2][2] as f32],
        ];
        let file = c["image"].as_str().ok_or("calib.json: camera image")?;
        let decoded = image::open(dir.join(file))
            .map_err(|e| format!("{}: {e}", dir.join(file).display()))?;
        let source = keep_source.then(|| {
            let rgb = decoded.to_rgb8();
            SourceImage {
                width: rgb.width(),
                height: rgb.height(),
                rgb: rgb.into_raw(),
            }
        });
        let img = decoded
            .resize_exact(width, height, image::imageops::FilterType::Triangle)
            .to_rgb8();
        cams.push(OwnedCamera {
            name: name.clone(),
            intrinsic,
            lidar_to_camera: f32m(&l2c),
            width,
            height,
            rgb: img.into_raw(),
            source,
        });
    }
    Ok((scan, cams))
}
