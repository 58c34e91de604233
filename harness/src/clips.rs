//! Owned scans and cameras (what the readers and the simulator produce) and
//! the engine clips that borrow them: clip `k` is (scan `k`, scan `k - 1`)
//! with scan `k`'s cameras, one sequence, as calibrate, eval, golden and
//! trace all build them. A leaf module.

use fourd_core::engine::Clip;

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

/// Calibration data: owned scans (one sequence) and the cameras of each.
pub struct CalibData {
    /// Scans in order.
    pub scans: Vec<OwnedScan>,
    /// Cameras per scan (empty for SemanticKITTI).
    pub cameras: Vec<Vec<OwnedCamera>>,
}

impl CalibData {
    /// The clips: clip k = (scan k, scan k-1) with scan k's cameras.
    pub fn clips<'a>(
        &'a self,
        cams: &'a [Vec<fourd_core::engine::CameraInput<'a>>],
    ) -> Vec<Clip<'a>> {
        (0..self.scans.len())
            .map(|k| Clip {
                current: scan(&self.scans[k]),
                previous: k.checked_sub(1).map(|p| scan(&self.scans[p])),
                cameras: &cams[k],
            })
            .collect()
    }
}

/// The engine scan borrowing `s`.
pub fn scan(s: &OwnedScan) -> fourd_core::engine::Scan<'_> {
    fourd_core::engine::Scan {
        points: &s.points,
        pose: s.pose,
        time: s.time,
    }
}

/// Camera inputs borrowing `cams`.
pub fn camera_inputs(cams: &[OwnedCamera]) -> Vec<fourd_core::engine::CameraInput<'_>> {
    cams.iter()
        .map(|c| fourd_core::engine::CameraInput {
            intrinsic: c.intrinsic,
            lidar_to_camera: c.lidar_to_camera,
            width: c.width,
            height: c.height,
            data: fourd_core::engine::CameraData::Rgb(&c.rgb),
        })
        .collect()
}
