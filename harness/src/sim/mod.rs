//! The drive simulator: an ego car on a seeded street (road with parking
//! strips, sidewalks, terrain with paved patches, buildings, trees, hedges,
//! poles and signs, parked and moving cars, trucks, buses, motorcycles,
//! trailers, a road-works zone with a construction vehicle, barriers and
//! traffic cones, pedestrians, cyclists), a LiDAR ([`lidar::LidarModel`]:
//! HDL-32E-like or HDL-64E-like) and up to six pinhole cameras in
//! nuScenes' layout, all ray cast against the same primitives, with
//! per-point panoptic ground truth. [`files`] writes a drive as a
//! SemanticKITTI sequence folder (`fourd sim`).
//!
//! Cost: one 34,688-ray HDL-32E sweep of a ~400-primitive street takes
//! about 5 ms (azimuth-bin culling; ~150 ms without), six 428 x 240
//! cameras 100-200 ms (tests profile, opt-level 2, one core);
//! `docs/harness.md` has the measured `fourd sim` times.
//!
//! Everything is a pure function of [`SimConfig`]: one seed gives
//! bit-identical scans, labels and images (seeded SplitMix64 streams, no
//! global RNG; frames are independent functions of the seed and their
//! index, so generating them on several threads changes nothing).
//!
//! Conventions. With the default [`lidar::LidarModel::Hdl32`], chosen to
//! match the nuScenes reader ([`crate::data::read_nuscenes_sample`]) so
//! the engine takes a simulated scan exactly like a real one:
//! - LiDAR frame = nuScenes LIDAR_TOP: x right, y forward, z up; points
//!   `[x, y, z, intensity]` with intensity in `0..=1`; `scan.pose` is
//!   LiDAR-to-world.
//! - Frames are 0.05 s apart by default (`frame_dt`): nuScenes' 20 Hz LiDAR
//!   sweep rate, at which the HDL-32E fires about 1084 times per
//!   revolution. `scan.time` is seconds since the drive's start.
//! - Labels: [`classes::pack`]: nuScenes id in the low 16 bits, instance
//!   id (things only, stable over the drive) in the high 16. Every one of
//!   the 16 classes occurs near the start of every drive (the layout
//!   places one of each there). Id 0 (ignore) is exactly the ego body's
//!   returns (the devkit's `vehicle.ego`): the LiDAR sees the ego car's
//!   roof, as real sweeps do. Pixel labels use 0 for sky (cameras do not
//!   see the ego body).
//!
//! With [`lidar::LidarModel::Hdl64`]: 64 beams from -24.9 to +2 degrees,
//! 120 m, 2083 firings per revolution, 10 Hz; the LiDAR frame is KITTI's
//! velodyne frame (x forward, y left, z up, 1.73 m above the ground); the
//! labels hold raw SemanticKITTI ids ([`classes::kitti`] has the mapping
//! table; traffic cones become `other-object`, which the learning map
//! ignores), instance ids on KITTI things only.
//!
//! Cameras (both modes): frame x right, y down, z forward; `intrinsic` for
//! the requested image size; `lidar_to_camera` from the rig alone, since
//! every camera exposes at the sweep's time (real nuScenes cameras fire
//! up to ~40 ms off the sweep, and the sample's `lidar2cam` then also
//! holds that ego motion).

pub mod camera;
pub mod classes;
pub mod files;
pub mod layout;
pub mod lidar;
mod models;
pub mod rng;
pub mod road;
pub mod scene;
pub mod shapes;
pub mod world;

use fourd_core::engine::clip::{invert_rigid, mul4};

use crate::clips::{OwnedCamera, OwnedScan};
pub use lidar::LidarModel;
pub use scene::Scene;
use world::World;

/// Most frames one drive may have (the world grows with the drive).
pub const MAX_FRAMES: usize = 10_000;
/// Largest image side, pixels.
pub const MAX_IMAGE_SIDE: u32 = 4096;

/// What to simulate.
#[derive(Clone, Debug, PartialEq)]
pub struct SimConfig {
    /// Seed of the world, the traffic and the sensor noise.
    pub seed: u64,
    /// The LiDAR, its frame and the class set of the labels.
    pub lidar: LidarModel,
    /// Frames (LiDAR sweeps, each with its camera images).
    pub frames: usize,
    /// Cameras, 0..=6, taken in [`camera::RIG`] order (front first).
    pub cameras: usize,
    /// Image `(width, height)`, pixels (checked even with no cameras).
    pub image: (u32, u32),
    /// Seconds between frames.
    pub frame_dt: f64,
    /// LiDAR firings per revolution.
    pub azimuth_steps: usize,
    /// Farthest LiDAR return, metres.
    pub max_range: f64,
    /// LiDAR range noise standard deviation, metres (HDL-32E: 2 cm).
    pub range_noise: f64,
}

impl Default for SimConfig {
    /// A short nuScenes-like drive: 10 sweeps at 20 Hz, six 428 x 240
    /// cameras (the embedded preset's image size), 1084 azimuth steps,
    /// 70 m range, 2 cm noise.
    fn default() -> Self {
        SimConfig {
            seed: 1,
            lidar: LidarModel::Hdl32,
            frames: 10,
            cameras: 6,
            image: (428, 240),
            frame_dt: 0.05,
            azimuth_steps: 1084,
            max_range: 70.0,
            range_noise: 0.02,
        }
    }
}

impl SimConfig {
    /// The defaults with LiDAR `lidar` and its own firing count, range and
    /// frame rate ([`LidarModel::azimuth_steps`], `max_range`, `frame_dt`).
    pub fn with_lidar(lidar: LidarModel) -> Self {
        SimConfig {
            lidar,
            azimuth_steps: lidar.azimuth_steps(),
            max_range: lidar.max_range(),
            frame_dt: lidar.frame_dt(),
            ..SimConfig::default()
        }
    }

    /// Checks every field, naming the one to fix.
    pub fn validate(&self) -> Result<(), String> {
        let bad = |what: &str| Err(format!("sim config: {what}"));
        if self.frames == 0 || self.frames > MAX_FRAMES {
            return bad(&format!(
                "frames = {}, must be 1..={MAX_FRAMES}",
                self.frames
            ));
        }
        if self.cameras > camera::RIG.len() {
            return bad(&format!(
                "cameras = {}, at most {} (the nuScenes rig)",
                self.cameras,
                camera::RIG.len()
            ));
        }
        let (w, h) = self.image;
        if w == 0 || h == 0 || w > MAX_IMAGE_SIDE || h > MAX_IMAGE_SIDE {
            return bad(&format!(
                "image = {w}x{h}, each side must be 1..={MAX_IMAGE_SIDE}"
            ));
        }
        if !(self.frame_dt.is_finite() && self.frame_dt > 0.0 && self.frame_dt <= 1.0) {
            return bad(&format!(
                "frame_dt = {}, must be in (0, 1] seconds",
                self.frame_dt
            ));
        }
        if self.azimuth_steps == 0 || self.azimuth_steps > 100_000 {
            return bad(&format!(
                "azimuth_steps = {}, must be 1..=100000",
                self.azimuth_steps
            ));
        }
        if !(self.max_range.is_finite() && self.max_range > 0.0 && self.max_range <= 200.0) {
            return bad(&format!(
                "max_range = {}, must be in (0, 200] m",
                self.max_range
            ));
        }
        if !(self.range_noise.is_finite() && (0.0..=1.0).contains(&self.range_noise)) {
            return bad(&format!(
                "range_noise = {}, must be in [0, 1] m",
                self.range_noise
            ));
        }
        Ok(())
    }
}

/// One simulated frame.
#[derive(Clone, Debug)]
pub struct SimFrame {
    /// The sweep, its LiDAR-to-world pose and time.
    pub scan: OwnedScan,
    /// Per-point packed ground truth in the LiDAR's class set
    /// ([`classes::pack`] for nuScenes, raw SemanticKITTI ids for
    /// [`LidarModel::Hdl64`]).
    pub labels: Vec<u32>,
    /// The cameras of this frame.
    pub cameras: Vec<OwnedCamera>,
    /// Per camera, the packed ground truth of every pixel (row-major; 0 =
    /// sky; the LiDAR's class set): what each pixel shows.
    pub pixel_labels: Vec<Vec<u32>>,
}

/// A whole simulated drive.
#[derive(Clone, Debug)]
pub struct SimDrive {
    /// The world it was simulated in (for checks and pictures).
    pub world: World,
    /// Frames in time order.
    pub frames: Vec<SimFrame>,
}

/// A frame-by-frame simulator (for progress bars on long drives).
#[derive(Clone, Debug)]
pub struct Simulator {
    cfg: SimConfig,
    world: World,
}

fn f32m<const R: usize, const C: usize>(m: &[[f64; C]; R]) -> [[f32; C]; R] {
    m.map(|r| r.map(|x| x as f32))
}

fn rotation(m: &[[f64; 4]; 4]) -> [[f64; 3]; 3] {
    [0, 1, 2].map(|i| [m[i][0], m[i][1], m[i][2]])
}

impl Simulator {
    /// Validates `cfg` and lays out its world.
    pub fn new(cfg: &SimConfig) -> Result<Self, String> {
        cfg.validate()?;
        let duration = cfg.frame_dt * cfg.frames as f64;
        Ok(Simulator {
            cfg: cfg.clone(),
            world: layout::generate(cfg.seed, duration)?,
        })
    }

    /// The world.
    pub fn world(&self) -> &World {
        &self.world
    }

    /// The config.
    pub fn config(&self) -> &SimConfig {
        &self.cfg
    }

    /// LiDAR-to-world of frame `k` (f64; [`SimFrame::scan`] holds it as
    /// f32).
    pub fn lidar_pose(&self, k: usize) -> [[f64; 4]; 4] {
        self.world
            .sensor_pose(self.time(k), &self.cfg.lidar.to_ego())
    }

    /// LiDAR-to-camera of rig camera `index` ([`camera::RIG`]) in f64.
    pub fn lidar_to_camera(&self, index: usize) -> Option<[[f64; 4]; 4]> {
        let spec = camera::RIG.get(index)?;
        Some(mul4(
            &invert_rigid(&spec.cam_to_ego()),
            &self.cfg.lidar.to_ego(),
        ))
    }

    /// Intrinsics of rig camera `index` at the config's image size (f64).
    pub fn intrinsic(&self, index: usize) -> Option<[[f64; 3]; 3]> {
        let (w, h) = self.cfg.image;
        camera::RIG.get(index).map(|c| c.intrinsic(w, h))
    }

    /// Time of frame `k`, seconds.
    pub fn time(&self, k: usize) -> f64 {
        k as f64 * self.cfg.frame_dt
    }

    /// Frame `k` (`k < frames`).
    pub fn frame(&self, k: usize) -> Result<SimFrame, String> {
        if k >= self.cfg.frames {
            return Err(format!(
                "sim: frame {k} of a {}-frame drive",
                self.cfg.frames
            ));
        }
        let t = self.time(k);
        let prims = self.world.prims_at(t);
        let pose = self.lidar_pose(k);
        let origin = [pose[0][3], pose[1][3], pose[2][3]];
        // The LiDAR also sees the ego body; the cameras (inside it) do not.
        let mut lidar_prims = prims.clone();
        lidar_prims.extend(self.world.ego_prims(t, &self.cfg.lidar.ego_body()));
        let scene = Scene::new(&self.world.road, &lidar_prims, origin, self.cfg.max_range);
        let set = self.cfg.lidar.class_set();
        let spec = lidar::LidarSpec {
            model: self.cfg.lidar,
            azimuth_steps: self.cfg.azimuth_steps,
            max_range: self.cfg.max_range,
            range_noise: self.cfg.range_noise,
        };
        let mut noise = rng::SplitMix64::new(rng::hash(&[self.cfg.seed, k as u64, 0x11DA]));
        let (points, labels) = lidar::sweep(&scene, &rotation(&pose), &spec, &mut noise);
        let ego = self.world.ego_pose(t);
        let (w, h) = self.cfg.image;
        let mut cameras = Vec::new();
        let mut pixel_labels = Vec::new();
        for (index, spec) in camera::RIG[..self.cfg.cameras].iter().enumerate() {
            let c2e = spec.cam_to_ego();
            let c2w = mul4(&ego, &c2e);
            let origin = [c2w[0][3], c2w[1][3], c2w[2][3]];
            let scene = Scene::new(&self.world.road, &prims, origin, camera::RENDER_DISTANCE);
            let k = spec.intrinsic(w, h);
            let (rgb, px) = camera::render(&scene, &rotation(&c2w), &k, (w, h), set);
            let l2c = mul4(&invert_rigid(&c2e), &self.cfg.lidar.to_ego());
            debug_assert_eq!(self.lidar_to_camera(index), Some(l2c));
            cameras.push(OwnedCamera {
                name: spec.name.to_string(),
                intrinsic: f32m(&k),
                lidar_to_camera: f32m(&l2c),
                width: w,
                height: h,
                rgb,
                source: None,
            });
            pixel_labels.push(px);
        }
        Ok(SimFrame {
            scan: OwnedScan {
                points,
                pose: f32m(&pose),
                time: t,
            },
            labels,
            cameras,
            pixel_labels,
        })
    }
}

/// Simulates the whole drive of `cfg`.
pub fn simulate(cfg: &SimConfig) -> Result<SimDrive, String> {
    let sim = Simulator::new(cfg)?;
    let frames = (0..cfg.frames)
        .map(|k| sim.frame(k))
        .collect::<Result<_, _>>()?;
    Ok(SimDrive {
        world: sim.world,
        frames,
    })
}
