//! Pinhole cameras in nuScenes' six-camera layout, rendered by casting one
//! ray through each pixel centre: class-dependent colours with per-object
//! tints and simple textures (facade windows, foliage, asphalt grain, lane
//! markings, paving), Lambert shading from a fixed sun, distance haze and a
//! sky gradient. Alongside the RGB image each render gives the packed
//! ground-truth label of every pixel (0 for sky).

use fourd_core::config::ClassSet;

use super::classes::{DRIVEABLE_SURFACE, OTHER_FLAT, SIDEWALK};
use super::rng::hash01;
use super::scene::{Scene, SceneHit, Surface};
use super::shapes::{add, dot, normalize, scale, sub, to_local, Shape, V3};
use super::world::{Prim, Tex};

/// One camera of the rig, in the ego frame (x forward, y left, z up).
#[derive(Clone, Copy, Debug)]
pub struct CameraSpec {
    /// nuScenes channel name.
    pub name: &'static str,
    /// Optical centre in the ego frame, metres.
    pub position: V3,
    /// Viewing direction, degrees counter-clockwise from ego x (level).
    pub yaw_deg: f64,
    /// Focal length in pixels of the 1600 x 900 original.
    pub focal: f64,
}

impl CameraSpec {
    /// The camera `name` at `position` looking `yaw_deg` with focal length
    /// `focal` (the fields in order, so the rig reads as a table).
    pub const fn new(name: &'static str, position: V3, yaw_deg: f64, focal: f64) -> Self {
        CameraSpec {
            name,
            position,
            yaw_deg,
            focal,
        }
    }
}

/// The rig, idealised from `../shared/data/nuscenes/calib.json` (positions
/// and focal lengths rounded, optical axes level), in the order cameras
/// are taken: `cameras = n` uses the first `n`.
pub const RIG: [CameraSpec; 6] = [
    CameraSpec::new("CAM_FRONT", [1.70, 0.02, 1.51], 0.0, 1266.4),
    CameraSpec::new("CAM_FRONT_LEFT", [1.52, 0.49, 1.51], 55.2, 1272.6),
    CameraSpec::new("CAM_FRONT_RIGHT", [1.55, -0.49, 1.50], -56.4, 1260.8),
    CameraSpec::new("CAM_BACK_LEFT", [1.04, 0.48, 1.59], 108.6, 1256.7),
    CameraSpec::new("CAM_BACK_RIGHT", [1.02, -0.48, 1.56], -110.8, 1259.5),
    CameraSpec::new("CAM_BACK", [0.03, 0.0, 1.58], 180.0, 809.2),
];

/// Farthest surface a camera renders; beyond it, haze.
pub const RENDER_DISTANCE: f64 = 250.0;

impl CameraSpec {
    /// Camera-to-ego (camera frame x right, y down, z along the optical
    /// axis, as nuScenes and OpenCV).
    pub fn cam_to_ego(&self) -> [[f64; 4]; 4] {
        let (s, c) = self.yaw_deg.to_radians().sin_cos();
        let p = self.position;
        // Columns: x_cam = (s, -c, 0), y_cam = (0, 0, -1), z_cam = (c, s, 0).
        [
            [s, 0.0, c, p[0]],
            [-c, 0.0, s, p[1]],
            [0.0, -1.0, 0.0, p[2]],
            [0.0, 0.0, 0.0, 1.0],
        ]
    }

    /// Intrinsics for a `width x height` image: the 1600 x 900 focal
    /// length scaled per axis (as the nuScenes reader resizes), principal
    /// point at the image centre.
    pub fn intrinsic(&self, width: u32, height: u32) -> [[f64; 3]; 3] {
        let (w, h) = (width as f64, height as f64);
        [
            [self.focal * w / 1600.0, 0.0, w / 2.0],
            [0.0, self.focal * h / 900.0, h / 2.0],
            [0.0, 0.0, 1.0],
        ]
    }
}

const SUN: V3 = [0.44, 0.3, 0.85];
const HORIZON: [f64; 3] = [0.8, 0.86, 0.92];
const ZENITH: [f64; 3] = [0.32, 0.5, 0.82];

/// Renders one image from `scene` (built at the camera's origin) with
/// camera-to-world rotation `rot` (rows) and intrinsics `k`: RGB bytes and
/// per-pixel packed labels in class set `set`, both row-major.
pub fn render(
    scene: &Scene<'_>,
    rot: &[[f64; 3]; 3],
    k: &[[f64; 3]; 3],
    (width, height): (u32, u32),
    set: ClassSet,
) -> (Vec<u8>, Vec<u32>) {
    let n = width as usize * height as usize;
    let (mut rgb, mut labels) = (Vec::with_capacity(3 * n), Vec::with_capacity(n));
    let sun = normalize(SUN);
    for j in 0..height {
        for i in 0..width {
            let dc = [
                (i as f64 + 0.5 - k[0][2]) / k[0][0],
                (j as f64 + 0.5 - k[1][2]) / k[1][1],
                1.0,
            ];
            let dc = normalize(dc);
            let dw = [dot(rot[0], dc), dot(rot[1], dc), dot(rot[2], dc)];
            let (colour, label) = match scene.cast(dw, RENDER_DISTANCE) {
                Some(hit) => {
                    let base = albedo(scene, &hit, dw);
                    let light = 0.55 + 0.45 * dot(hit.normal, sun).max(0.0);
                    let haze = 1.0 - (-hit.t / 260.0).exp();
                    let c = [0, 1, 2].map(|a| base[a] * light * (1.0 - haze) + HORIZON[a] * haze);
                    (c, scene.label(&hit, set))
                }
                None => (sky(dw), 0),
            };
            rgb.extend(colour.map(|x| (x.clamp(0.0, 1.0) * 255.0).round() as u8));
            labels.push(label);
        }
    }
    (rgb, labels)
}

fn sky(d: V3) -> [f64; 3] {
    let a = d[2].clamp(0.0, 1.0).sqrt();
    [0, 1, 2].map(|i| HORIZON[i] * (1.0 - a) + ZENITH[i] * a)
}

/// A value in `[lo, hi)` fixed per `cell` sized cell of `p` (texture noise).
fn cell_noise(p: [f64; 2], cell: f64, salt: u64, lo: f64, hi: f64) -> f64 {
    let (x, y) = ((p[0] / cell).floor() as i64, (p[1] / cell).floor() as i64);
    lo + (hi - lo) * hash01(&[x as u64, y as u64, salt])
}

fn albedo(scene: &Scene<'_>, hit: &SceneHit, d: V3) -> [f64; 3] {
    let p = add(scene.origin(), scale(d, hit.t));
    match hit.surface {
        Surface::Ground { class, s, d: off } => ground_albedo(scene, class, s, off),
        Surface::Prim(i) => prim_albedo(&scene.prims()[i], p, hit.normal),
    }
}

fn ground_albedo(scene: &Scene<'_>, class: u8, s: f64, d: f64) -> [f64; 3] {
    let road = scene.road();
    match class {
        DRIVEABLE_SURFACE if road.marking(s, d) => [0.86, 0.86, 0.82],
        DRIVEABLE_SURFACE => {
            let g = cell_noise([s, d], 0.2, 1, 0.94, 1.06);
            [0.3 * g, 0.3 * g, 0.32 * g]
        }
        SIDEWALK => {
            if d.abs() - road.half_width < 0.25 {
                return [0.74, 0.74, 0.71]; // curb stones
            }
            let tile = |x: f64| (x / 1.2).rem_euclid(1.0) < 0.05;
            let k = if tile(s) || tile(d) {
                0.8
            } else {
                cell_noise([s, d], 1.2, 2, 0.95, 1.05)
            };
            [0.62 * k, 0.6 * k, 0.56 * k]
        }
        OTHER_FLAT => {
            // Cobbles: small cells of varied grey-brown.
            let k = cell_noise([s, d], 0.3, 6, 0.8, 1.1);
            [0.5 * k, 0.46 * k, 0.42 * k]
        }
        _ => {
            let g = cell_noise([s, d], 0.5, 3, 0.75, 1.2);
            let soil = cell_noise([s, d], 2.0, 4, 0.0, 0.35);
            [(0.33 + 0.1 * soil) * g, (0.47 - 0.1 * soil) * g, 0.2 * g]
        }
    }
}

fn prim_albedo(prim: &Prim, p: V3, n: V3) -> [f64; 3] {
    let a = prim.look.albedo.map(f64::from);
    match prim.look.tex {
        Tex::Plain => a,
        Tex::TwoTone { split, lower } => {
            if p[2] < split as f64 {
                lower.map(f64::from)
            } else {
                a
            }
        }
        Tex::Foliage => {
            let cell = p.map(|x| (x / 0.35).floor() as i64 as u64);
            let k = 0.7 + 0.55 * hash01(&[cell[0], cell[1], cell[2], 5]);
            a.map(|x| x * k)
        }
        Tex::Windows => match prim.shape {
            Shape::Box { c, half, yaw } => facade(a, p, n, c, half, yaw),
            _ => a,
        },
    }
}

/// Windows on the sides of a building box: 3.2 m storeys from 1 m up, a
/// window every 2.6 m along the facade.
fn facade(a: [f64; 3], p: V3, n: V3, c: V3, half: V3, yaw: f64) -> [f64; 3] {
    let cs = (yaw.cos(), yaw.sin());
    let (lp, ln) = (to_local(sub(p, c), cs), to_local(n, cs));
    if ln[2].abs() > 0.5 {
        return a.map(|x| x * 0.7); // roof
    }
    let u = if ln[0].abs() > 0.5 { lp[1] } else { lp[0] };
    let v = lp[2] + half[2];
    let storey = v.rem_euclid(3.2);
    let bay = (u + 1000.0).rem_euclid(2.6);
    if v > 1.0
        && v < 2.0 * half[2] - 0.6
        && (1.0..2.3).contains(&storey)
        && (0.6..1.9).contains(&bay)
    {
        [0.16, 0.2, 0.27]
    } else {
        a
    }
}
