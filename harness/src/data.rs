//! Readers for real drives: SemanticKITTI sequence folders (velodyne
//! `.bin`, `poses.txt`, `calib.txt`, `times.txt`) and nuScenes samples
//! (`.pcd.bin`, the camera JPEGs, a `calib.json` shaped like the shared
//! sample's), as owned scans and cameras that borrow into engine clips.
//!
//! Errors are `String`s saying which file and what is wrong (the CLI prints
//! them as they are).

use std::path::Path;

use fourd_core::engine::clip::{invert_rigid as inv_rigid, mul4 as mul};

/// One owned scan: points, sensor-to-world pose, time.
#[derive(Clone, Debug)]
pub struct OwnedScan {
    /// `[x, y, z, intensity]`.
    pub points: Vec<[f32; 4]>,
    /// Sensor-to-world pose.
    pub pose: [[f32; 4]; 4],
    /// Seconds.
    pub time: f64,
}

/// One owned camera: intrinsics for the resized image, extrinsic, RGB.
#[derive(Clone, Debug)]
pub struct OwnedCamera {
    /// Name (`CAM_FRONT`, ...).
    pub name: String,
    /// Intrinsic matrix of the resized image.
    pub intrinsic: [[f32; 3]; 3],
    /// LiDAR-to-camera.
    pub lidar_to_camera: [[f32; 4]; 4],
    /// Width.
    pub width: u32,
    /// Height.
    pub height: u32,
    /// RGB bytes, `height x width x 3`.
    pub rgb: Vec<u8>,
    /// The decoded image before the resize to `width x height`, when the
    /// reader was asked to keep it (`fourd trace`); `None` otherwise and
    /// for rendered (simulated) cameras.
    pub source: Option<SourceImage>,
}

/// A decoded camera image at its file's size.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct SourceImage {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// RGB bytes, `height x width x 3`.
    pub rgb: Vec<u8>,
}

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
/// the KITTI odometry convention) and times.
pub fn read_kitti_sequence(dir: &Path, frames: Option<usize>) -> Result<Vec<OwnedScan>, String> {
    let calib = read_text(&dir.join("calib.txt"))?;
    let tr = calib
        .lines()
        .find_map(|l| l.strip_prefix("Tr:"))
        .ok_or_else(|| format!("{}: no Tr line", dir.join("calib.txt").display()))?;
    let tr = parse_row(tr)?;
    if tr.len() != 12 {
        return Err(format!("calib.txt: Tr has {} values, not 12", tr.len()));
    }
    let tr = to4(&tr);
    let tr_inv = inv_rigid(&tr);
    let poses = read_text(&dir.join("poses.txt"))?;
    let times = read_text(&dir.join("times.txt"))?;
    let n = frames.unwrap_or(usize::MAX);
    let mut out = Vec::new();
    for (i, (p, t)) in poses.lines().zip(times.lines()).take(n).enumerate() {
        let bin = dir.join(format!("velodyne/{i:06}.bin"));
        if !bin.exists() {
            break;
        }
        let row = parse_row(p)?;
        if row.len() != 12 {
            return Err(format!(
                "poses.txt line {}: {} values, not 12",
                i + 1,
                row.len()
            ));
        }
        out.push(OwnedScan {
            points: read_kitti_bin(&bin)?,
            pose: f32m(&mul(&mul(&tr_inv, &to4(&row)), &tr)),
            time: t
                .trim()
                .parse()
                .map_err(|e| format!("times.txt line {}: {e}", i + 1))?,
        });
    }
    if out.is_empty() {
        return Err(format!("{}: no frames", dir.display()));
    }
    Ok(out)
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
