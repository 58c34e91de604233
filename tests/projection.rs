//! Pinhole projection and bilinear feature sampling: f64 references, the
//! real nuScenes calibration, partition invariance and bad input.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use fourd_core::exec::{Sequential, SingleThread};
use fourd_core::fixedpoint::QuantParams;
use fourd_core::kernels::bilinear::{
    bilinear_sample, q15_weights, taps, BilinearF32, BilinearQ8, MapGeometry, Q15_ONE,
};
use fourd_core::kernels::projection::{project_points, PinholeCamera, Projected};
use fourd_core::Error;
use fourd_testkit::data::{data_dir, nuscenes_lidar};
use fourd_testkit::rng::Rng;
use proptest::prelude::*;

// ---------------------------------------------------------------------------
// A tiny reader for the few numbers needed from nuScenes calib.json (no
// serde_json in the root package's dev-dependencies).

/// The text of the first balanced `[...]` after `key` (searched from `from`).
fn array_after(text: &str, from: usize, key: &str) -> (usize, Vec<f64>) {
    let at = from
        + text[from..]
            .find(key)
            .unwrap_or_else(|| panic!("{key} not found"));
    let start = at + text[at..].find('[').unwrap();
    let mut depth = 0;
    let mut end = start;
    for (i, ch) in text[start..].char_indices() {
        match ch {
            '[' => depth += 1,
            ']' => {
                depth -= 1;
                if depth == 0 {
                    end = start + i;
                    break;
                }
            }
            _ => {}
        }
    }
    let nums = text[start..end]
        .split(|c: char| c == '[' || c == ']' || c == ',' || c.is_whitespace())
        .filter(|s| !s.is_empty())
        .map(|s| s.parse::<f64>().unwrap())
        .collect();
    (end, nums)
}

fn number_after(text: &str, from: usize, key: &str) -> f64 {
    let at = from + text[from..].find(key).unwrap() + key.len();
    let rest = text[at..].trim_start_matches([':', ' ']);
    let end = rest.find([',', '\n', '}']).unwrap();
    rest[..end].trim().parse().unwrap()
}

/// One camera of calib.json: `cam2img`, `lidar2cam` (as f64), width, height.
struct NuCam {
    k: [[f64; 3]; 3],
    e: [[f64; 4]; 4],
    width: u32,
    height: u32,
}

fn nuscenes_camera(name: &str) -> NuCam {
    let text = std::fs::read_to_string(data_dir().join("nuscenes/calib.json")).unwrap();
    let cams = text.find("\"cameras\"").unwrap();
    let at = cams + text[cams..].find(&format!("\"{name}\"")).unwrap();
    let width = number_after(&text, at, "\"width\"") as u32;
    let height = number_after(&text, at, "\"height\"") as u32;
    let (_, k) = array_after(&text, at, "\"cam2img\"");
    let (_, e) = array_after(&text, at, "\"lidar2cam\"");
    assert_eq!((k.len(), e.len()), (9, 16));
    NuCam {
        k: core::array::from_fn(|i| core::array::from_fn(|j| k[i * 3 + j])),
        e: core::array::from_fn(|i| core::array::from_fn(|j| e[i * 4 + j])),
        width,
        height,
    }
}

impl NuCam {
    fn camera(&self) -> PinholeCamera {
        let k = self.k.map(|r| r.map(|x| x as f32));
        let e = self.e.map(|r| r.map(|x| x as f32));
        PinholeCamera::new(k, e, self.width, self.height).unwrap()
    }
}

const CAMERAS: [&str; 6] = [
    "CAM_FRONT",
    "CAM_FRONT_RIGHT",
    "CAM_FRONT_LEFT",
    "CAM_BACK",
    "CAM_BACK_LEFT",
    "CAM_BACK_RIGHT",
];

fn flat_points(pts: &[[f32; 5]]) -> Vec<f32> {
    pts.iter().flatten().copied().collect()
}

/// f64 reference: camera-frame point from the f32 camera entries, then
/// `u = (K x_c)_0 / z`, as a textbook would write it.
fn project_ref(cam: &PinholeCamera, p: [f32; 3]) -> (f64, f64, f64) {
    let e = cam.extrinsic();
    let k = cam.intrinsic();
    let xc: [f64; 3] = core::array::from_fn(|r| {
        (0..3).map(|j| e[r][j] as f64 * p[j] as f64).sum::<f64>() + e[r][3] as f64
    });
    let w = k[2][2] as f64 * xc[2];
    let a = k[0][0] as f64 * xc[0] + k[0][1] as f64 * xc[1] + k[0][2] as f64 * xc[2];
    let b = k[1][1] as f64 * xc[1] + k[1][2] as f64 * xc[2];
    (a / w, b / w, xc[2])
}

#[test]
fn nuscenes_projection_rates_and_reference() {
    let pts = nuscenes_lidar();
    let n = pts.len();
    assert_eq!(n, 34_688);
    let flat = flat_points(&pts);
    let mut seen = vec![0u8; n];
    let mut out = vec![Projected::default(); n];
    for name in CAMERAS {
        let nc = nuscenes_camera(name);
        let cam = nc.camera();
        project_points(&SingleThread, &cam, &flat, 5, &mut out).unwrap();
        let mut valid = 0;
        for (i, (o, p)) in out.iter().zip(&pts).enumerate() {
            let (ur, vr, zr) = project_ref(&cam, [p[0], p[1], p[2]]);
            // Depth: one f32 rounding of an f64 value (2^-24 relative) plus
            // f64 evaluation differences (< 1e-12 m at |p| < 200 m).
            assert!((o.depth as f64 - zr).abs() <= zr.abs() * 2f64.powi(-24) + 1e-9);
            if zr > 0.1 + 1e-6 {
                // Kernel: exact projection rounded once to f32 (half ulp <=
                // 2^-24 |u|); the two f64 evaluation orders differ by far
                // less than 1e-9 (1 + |u|) at depth >= 0.1 m.
                let bu = ur.abs() * 2f64.powi(-24) + 1e-9 * (1.0 + ur.abs());
                let bv = vr.abs() * 2f64.powi(-24) + 1e-9 * (1.0 + vr.abs());
                assert!(
                    (o.u as f64 - ur).abs() <= bu,
                    "{name} point {i}: {} vs {ur}",
                    o.u
                );
                assert!(
                    (o.v as f64 - vr).abs() <= bv,
                    "{name} point {i}: {} vs {vr}",
                    o.v
                );
                let inside_ref =
                    ur >= 0.0 && ur < nc.width as f64 && vr >= 0.0 && vr < nc.height as f64;
                let near_edge = ur.abs() < 1e-3
                    || (ur - nc.width as f64).abs() < 1e-3
                    || vr.abs() < 1e-3
                    || (vr - nc.height as f64).abs() < 1e-3;
                if !near_edge {
                    assert_eq!(o.is_valid(), inside_ref, "{name} point {i}");
                }
            } else if zr < 0.1 - 1e-6 {
                assert!(!o.is_valid() && o.u.is_nan() && o.v.is_nan());
            }
            if o.is_valid() {
                valid += 1;
                seen[i] += 1;
            }
        }
        let rate = valid as f64 / n as f64;
        // Each camera's horizontal FOV is ~65 deg (2 atan(800 / 1266) for the
        // front one), 18% of the azimuth, but its ~39 deg vertical FOV misses
        // the near ground hit by the lower rings of the 32-beam LiDAR, so a
        // camera sees less than 1/6 of the scan. Observed 8.8% (CAM_FRONT)
        // to 13.9% (CAM_BACK); assert each in [5%, 20%].
        assert!(
            (0.05..=0.20).contains(&rate),
            "{name}: {valid} of {n} valid ({rate})"
        );
        if name == "CAM_FRONT" {
            // LIDAR_TOP frame: x right, y forward. Every point the front
            // camera sees is ahead, within half its FOV (32.3 deg) plus 3 deg
            // for the ~0.4 m camera-LiDAR offset.
            let half_fov = (nc.width as f64 / 2.0 / nc.k[0][0]).atan().to_degrees();
            for (o, p) in out.iter().zip(&pts) {
                if o.is_valid() {
                    assert!(p[1] > 0.0);
                    let az = (p[0] as f64).atan2(p[1] as f64).to_degrees();
                    assert!(az.abs() <= half_fov + 3.0, "azimuth {az}");
                }
            }
        }
    }
    // The six cameras together: observed 58.3% of the points in some image,
    // 5.6% in two (overlaps). Assert [45%, 75%] and overlaps below 15%.
    let any = seen.iter().filter(|&&s| s > 0).count() as f64 / n as f64;
    let two = seen.iter().filter(|&&s| s > 1).count() as f64 / n as f64;
    assert!((0.45..=0.75).contains(&any), "union {any}");
    assert!(two < 0.15, "overlap {two}");
}

#[test]
fn nuscenes_projection_partition_invariant() {
    let pts = nuscenes_lidar();
    let flat = flat_points(&pts);
    let cam = nuscenes_camera("CAM_FRONT").camera();
    let mut want = vec![Projected::default(); pts.len()];
    project_points(&Sequential(1), &cam, &flat, 5, &mut want).unwrap();
    for parts in [2, 3, 7] {
        let mut got = vec![Projected::default(); pts.len()];
        project_points(&Sequential(parts), &cam, &flat, 5, &mut got).unwrap();
        let bits = |v: &[Projected]| -> Vec<[u32; 4]> {
            v.iter()
                .map(|p| [p.u.to_bits(), p.v.to_bits(), p.depth.to_bits(), p.valid])
                .collect()
        };
        assert_eq!(bits(&got), bits(&want), "{parts} parts");
    }
}

/// A random rigid extrinsic (unit quaternion, translation up to 2 m) and
/// intrinsic, as f32, plus the image size.
fn random_camera(rng: &mut Rng) -> ([[f32; 3]; 3], [[f32; 4]; 4], u32, u32) {
    let q: [f64; 4] = core::array::from_fn(|_| rng.normal());
    let nq = q.iter().map(|x| x * x).sum::<f64>().sqrt();
    let [w, x, y, z] = q.map(|c| c / nq);
    let r = [
        [
            1.0 - 2.0 * (y * y + z * z),
            2.0 * (x * y - w * z),
            2.0 * (x * z + w * y),
        ],
        [
            2.0 * (x * y + w * z),
            1.0 - 2.0 * (x * x + z * z),
            2.0 * (y * z - w * x),
        ],
        [
            2.0 * (x * z - w * y),
            2.0 * (y * z + w * x),
            1.0 - 2.0 * (x * x + y * y),
        ],
    ];
    let mut e = [[0.0f32; 4]; 4];
    for i in 0..3 {
        for j in 0..3 {
            e[i][j] = r[i][j] as f32;
        }
        e[i][3] = rng.uniform(-2.0, 2.0);
    }
    e[3][3] = 1.0;
    let width = rng.range_i64(64, 2000) as u32;
    let height = rng.range_i64(64, 1200) as u32;
    let fx = rng.uniform(100.0, 2000.0);
    let k = [
        [
            fx,
            rng.uniform(-2.0, 2.0),
            rng.uniform(0.3, 0.7) * width as f32,
        ],
        [
            0.0,
            fx * rng.uniform(0.9, 1.1),
            rng.uniform(0.3, 0.7) * height as f32,
        ],
        [0.0, 0.0, 1.0],
    ];
    (k, e, width, height)
}

fn inverse3(m: [[f64; 3]; 3]) -> [[f64; 3]; 3] {
    let c = |i: usize, j: usize| {
        let (a, b) = ((i + 1) % 3, (i + 2) % 3);
        let (p, q) = ((j + 1) % 3, (j + 2) % 3);
        m[a][p] * m[b][q] - m[a][q] * m[b][p]
    };
    let det = m[0][0] * c(0, 0) + m[0][1] * c(0, 1) + m[0][2] * c(0, 2);
    // inverse = adjugate / det; adj[j][i] = cofactor(i, j).
    core::array::from_fn(|i| core::array::from_fn(|j| c(j, i) / det))
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(128))]

    /// Back-project random pixels at random depths through a random camera
    /// (exactly, in f64, through the f32 camera entries: K^-1, then the
    /// exact inverse of the f32 rotation), round the LiDAR point to f32 and
    /// project it again: the pixel comes back.
    ///
    /// Bound: the only perturbations are the f32 rounding of the point,
    /// `dp = p32 - p64` (known exactly), and the output rounding. With
    /// `dx = R dp`, `|dx| <= 1.001 |dp|` (R orthonormal to 1e-6 here), and
    /// `u = (fx x + s y) / z + cx`, to first order
    /// `|du| <= (fx + |s| + |u - cx|) |dx| / z` (x 1.01 for the second-order
    /// terms, `|dz| / z < 1e-4`), plus 2^-24 |u| output rounding, plus 1e-9
    /// for the f64 evaluations. Same for v with `fy`, `cy`.
    #[test]
    fn backprojected_pixels_round_trip(seed in any::<u64>()) {
        let mut rng = Rng::new(seed);
        let (k, e, width, height) = random_camera(&mut rng);
        let cam = PinholeCamera::new(k, e, width, height).unwrap();
        let k64 = k.map(|r| r.map(|x| x as f64));
        let r64: [[f64; 3]; 3] = core::array::from_fn(|i| core::array::from_fn(|j| e[i][j] as f64));
        let t64: [f64; 3] = core::array::from_fn(|i| e[i][3] as f64);
        let kinv = inverse3(k64);
        let rinv = inverse3(r64);
        let n = 64;
        let mut pix = Vec::new();
        let mut flat = Vec::new();
        for _ in 0..n {
            let u0 = rng.unit() * width as f64;
            let v0 = rng.unit() * height as f64;
            let d = 0.2 + rng.unit() * 80.0;
            let h = [u0 * d, v0 * d, d];
            let xc: [f64; 3] = core::array::from_fn(|i| (0..3).map(|j| kinv[i][j] * h[j]).sum());
            let p: [f64; 3] =
                core::array::from_fn(|i| (0..3).map(|j| rinv[i][j] * (xc[j] - t64[j])).sum());
            pix.push((u0, v0, d, p));
            flat.extend(p.map(|c| c as f32));
            flat.push(7.0); // a 4th column, as KITTI [x, y, z, r]
        }
        let mut out = vec![Projected::default(); n];
        project_points(&Sequential(3), &cam, &flat, 4, &mut out).unwrap();
        for (i, (o, &(u0, v0, d, p))) in out.iter().zip(&pix).enumerate() {
            let dp = (0..3)
                .map(|j| (flat[i * 4 + j] as f64 - p[j]).powi(2))
                .sum::<f64>()
                .sqrt();
            let dx = 1.001 * dp;
            let bu = 1.01 * (k64[0][0] + k64[0][1].abs() + (u0 - k64[0][2]).abs()) * dx / d
                + u0.abs() * 2f64.powi(-24)
                + 1e-9;
            let bv = 1.01 * (k64[1][1] + (v0 - k64[1][2]).abs()) * dx / d
                + v0.abs() * 2f64.powi(-24)
                + 1e-9;
            prop_assert!((o.u as f64 - u0).abs() <= bu, "u {} vs {u0} (bound {bu})", o.u);
            prop_assert!((o.v as f64 - v0).abs() <= bv, "v {} vs {v0} (bound {bv})", o.v);
            prop_assert!((o.depth as f64 - d).abs() <= dx + d * 2f64.powi(-24) + 1e-9);
            // Validity is decided on the stored f32 u, v: it must be true
            // wherever the bound keeps them clear of the image border.
            let clear = u0 >= bu && u0 + bu < width as f64 && v0 >= bv && v0 + bv < height as f64;
            if clear {
                prop_assert!(o.is_valid());
            }
            prop_assert_eq!(
                o.is_valid(),
                o.u >= 0.0 && o.u < width as f32 && o.v >= 0.0 && o.v < height as f32
            );
        }
    }
}

const K0: [[f32; 3]; 3] = [[512.0, 0.0, 320.0], [0.0, 512.0, 240.0], [0.0, 0.0, 1.0]];
const E0: [[f32; 4]; 4] = [
    [1.0, 0.0, 0.0, 0.0],
    [0.0, 1.0, 0.0, 0.0],
    [0.0, 0.0, 1.0, 0.0],
    [0.0, 0.0, 0.0, 1.0],
];

fn invalid(what: &str) -> impl Fn(Error) -> bool + '_ {
    move |e| matches!(e, Error::InvalidParameter { what: w, .. } if w == what)
}

#[test]
fn bad_cameras_are_rejected() {
    let new = |k, e| PinholeCamera::new(k, e, 640, 480);
    assert!(new(K0, E0).is_ok());

    let mut k = K0;
    k[1][2] = f32::NAN;
    assert_eq!(
        new(k, E0),
        Err(Error::NonFinite {
            what: "camera.intrinsic",
            index: 5
        })
    );
    let mut e = E0;
    e[2][3] = f32::INFINITY;
    assert_eq!(
        new(K0, e),
        Err(Error::NonFinite {
            what: "camera.extrinsic",
            index: 11
        })
    );

    // K0 with one entry changed, and the parameter it must name.
    let bad_k = |(r, c, v): (usize, usize, f32), what: &str| {
        let mut k = K0;
        k[r][c] = v;
        assert!(new(k, E0).is_err_and(invalid(what)), "K[{r}][{c}] = {v}");
    };
    bad_k((0, 0, 0.0), "camera.intrinsic.fx");
    bad_k((1, 1, -500.0), "camera.intrinsic.fy");
    bad_k((2, 1, 0.5), "camera.intrinsic");
    // Singular K: last row zero (fx, fy > 0, but det = fx fy K22 = 0).
    let mut k = K0;
    k[2][2] = 0.0;
    assert_eq!(
        new(k, E0),
        Err(Error::Singular {
            what: "camera.intrinsic"
        })
    );
    bad_k((2, 2, -1.0), "camera.intrinsic");

    // Non-rigid: a 1% scale, a shear, a reflection, a projective last row.
    let mut e = E0;
    for (i, row) in e.iter_mut().take(3).enumerate() {
        row[i] = 1.01;
    }
    assert!(new(K0, e).is_err_and(invalid("camera.extrinsic.rotation")));
    let bad_e = |(r, c, v): (usize, usize, f32), what: &str| {
        let mut e = E0;
        e[r][c] = v;
        assert!(new(K0, e).is_err_and(invalid(what)), "E[{r}][{c}] = {v}");
    };
    bad_e((0, 1, 0.01), "camera.extrinsic.rotation");
    bad_e((2, 2, -1.0), "camera.extrinsic.rotation");
    bad_e((3, 2, 1e-3), "camera.extrinsic");
    // Just inside the tolerance (|R R^T - I| = 2 * 4e-4 + tiny < 1e-3).
    let mut e = E0;
    e[0][0] = 1.0004;
    assert!(new(K0, e).is_ok());

    assert!(PinholeCamera::new(K0, E0, 0, 480).is_err_and(invalid("camera.width")));
    assert!(PinholeCamera::new(K0, E0, 640, 0).is_err_and(invalid("camera.height")));
    let cam = new(K0, E0).unwrap();
    assert!(cam
        .with_min_depth(-1.0)
        .is_err_and(invalid("camera.min_depth")));
    assert!(matches!(
        cam.with_min_depth(f32::NAN),
        Err(Error::NonFinite {
            what: "camera.min_depth",
            ..
        })
    ));
}

#[test]
fn validity_rules_and_bad_points() {
    let cam = PinholeCamera::new(K0, E0, 640, 480).unwrap();
    // u = 512 x / z + 320, v = 512 y / z + 240; at z = 4 the borders are
    // hit exactly (all values exact in f32).
    let pts: Vec<f32> = [
        [0.0, 0.0, 4.0],           // centre: (320, 240)
        [-2.5, -1.875, 4.0],       // u = v = 0: first pixel's corner, valid
        [2.5, 0.0, 4.0],           // u = 640 = width: invalid
        [0.0, 1.875, 4.0],         // v = 480 = height: invalid
        [0.0, 0.0, 0.1],           // depth = min depth: invalid (strict)
        [0.0, 0.0, 0.05],          // depth 0.05
        [0.0, 0.0, -4.0],          // behind
        [f32::NAN, 0.0, 4.0],      // NaN
        [0.0, f32::INFINITY, 4.0], // inf
    ]
    .concat();
    let mut out = vec![Projected::default(); 9];
    project_points(&SingleThread, &cam, &pts, 3, &mut out).unwrap();
    let valid: Vec<bool> = out.iter().map(|o| o.is_valid()).collect();
    assert_eq!(
        valid,
        [true, true, false, false, false, false, false, false, false]
    );
    assert_eq!((out[0].u, out[0].v, out[0].depth), (320.0, 240.0, 4.0));
    assert_eq!((out[1].u, out[1].v), (0.0, 0.0));
    assert_eq!((out[2].u, out[3].v), (640.0, 480.0)); // real values kept
    assert!(out[4].u.is_nan() && out[6].u.is_nan() && out[6].depth == -4.0);
    for o in &out[7..] {
        assert!(o.u.is_nan() && o.v.is_nan() && o.depth.is_nan());
        assert_eq!(o.position().map(f32::is_nan), [true, true]);
    }
    assert_eq!(out[0].position(), [320.0, 240.0]);
    assert_eq!(out[2].position().map(f32::is_nan), [true, true]);

    // Configurable min depth: 0 accepts the 0.05 m and 0.1 m points.
    let near = cam.with_min_depth(0.0).unwrap();
    project_points(&SingleThread, &near, &pts, 3, &mut out).unwrap();
    assert!(out[4].is_valid() && out[5].is_valid() && !out[6].is_valid());

    // Shapes.
    let mut two = [Projected::default(); 2];
    assert!(
        project_points(&SingleThread, &cam, &pts[..4], 2, &mut two[..2])
            .is_err_and(invalid("projection.point_dim"))
    );
    assert_eq!(
        project_points(&SingleThread, &cam, &pts[..5], 3, &mut two),
        Err(Error::ShapeMismatch {
            what: "projection.points",
            expected: 6,
            got: 5
        })
    );
    let mut none: [Projected; 0] = [];
    assert_eq!(
        project_points(&Sequential(7), &cam, &[], 3, &mut none),
        Ok(())
    );
}

// ---------------------------------------------------------------------------
// Bilinear sampling.

/// f64 PyTorch grid_sample(bilinear, zeros, align_corners=False) of channel
/// `c` at image position (u, v), written from the normalised-coordinate
/// formula: `x_n = 2 u_f / W - 1`, `ix = ((x_n + 1) W - 1) / 2`.
/// Returns the value and `sum |f_k|` over the in-map corners.
fn grid_sample_ref(map: &[f64], g: &MapGeometry, u: f32, v: f32, c: usize) -> (f64, f64, f64) {
    let (h, w, ch) = (g.height as f64, g.width as f64, g.channels);
    if !(u.is_finite() && v.is_finite()) || g.height == 0 || g.width == 0 {
        return (0.0, 0.0, 0.0);
    }
    let uf = u as f64 / g.stride as f64;
    let vf = v as f64 / g.stride as f64;
    let xn = 2.0 * uf / w - 1.0;
    let yn = 2.0 * vf / h - 1.0;
    let ix = ((xn + 1.0) * w - 1.0) / 2.0;
    let iy = ((yn + 1.0) * h - 1.0) / 2.0;
    let (x0, y0) = (ix.floor(), iy.floor());
    let (ax, ay) = (ix - x0, iy - y0);
    let mut val = 0.0;
    let mut abs = 0.0;
    let mut maxabs: f64 = 0.0;
    for (dy, wy) in [(0.0, 1.0 - ay), (1.0, ay)] {
        for (dx, wx) in [(0.0, 1.0 - ax), (1.0, ax)] {
            let (yy, xx) = (y0 + dy, x0 + dx);
            if yy >= 0.0 && yy < h && xx >= 0.0 && xx < w {
                let f = map[(yy as usize * g.width + xx as usize) * ch + c];
                val += wy * wx * f;
                abs += f.abs();
                maxabs = maxabs.max(f.abs());
            }
        }
    }
    (val, abs, maxabs)
}

fn geometry() -> impl Strategy<Value = MapGeometry> {
    (
        0usize..=9,
        0usize..=9,
        1usize..=5,
        prop::sample::select(vec![1u32, 2, 4, 8]),
    )
        .prop_map(|(height, width, channels, stride)| MapGeometry {
            height,
            width,
            channels,
            stride,
        })
}

/// Positions over the map and a margin of 2 map pixels around it, plus
/// exact pixel centres, corners and NaN / infinities.
fn positions(g: &MapGeometry, rng: &mut Rng, n: usize) -> Vec<[f32; 2]> {
    let s = g.stride as f32;
    let (w, h) = (g.width as f32 * s, g.height as f32 * s);
    (0..n)
        .map(|i| match i % 10 {
            0 => [
                (rng.range_i64(0, g.width as i64) as f32 + 0.5) * s,
                (rng.range_i64(0, g.height as i64) as f32 + 0.5) * s,
            ],
            1 => [
                rng.range_i64(-1, g.width as i64 + 1) as f32 * s,
                rng.range_i64(-1, g.height as i64 + 1) as f32 * s,
            ],
            2 => [f32::NAN, rng.uniform(0.0, h)],
            3 => [
                [f32::INFINITY, f32::NEG_INFINITY, 1e30][i % 3],
                rng.uniform(0.0, h),
            ],
            _ => [
                rng.uniform(-2.0 * s, w + 2.0 * s),
                rng.uniform(-2.0 * s, h + 2.0 * s),
            ],
        })
        .collect()
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(192))]

    /// int8 vs the f64 grid_sample of the dequantised map.
    ///
    /// Bound, in output LSBs, with `d_k = q_k - zp_in` (so `|d_k| <= 255`)
    /// and `r = s_in / s_out`:
    /// - weight quantisation: `sum_k |e_k| <= 6.05 * 2^-16` (see
    ///   `q15_weights`: rounding to Q0.15 plus f32 weights, doubled by the
    ///   exact-sum fix-up), giving `r * max|d_k| * 6.05 * 2^-16`;
    /// - requant multiplier: `|acc| * |r_q - r| / 2^15` per unit of the
    ///   Q0.15 accumulator, with `|acc| <= 2^15 max|d_k|` and `r_q` the
    ///   stored Q0.31 value (`Requant::to_real`);
    /// - 0.5 output rounding; saturation is 1-Lipschitz and applied to the
    ///   reference too;
    /// - 1e-9 for the f64 reference.
    #[test]
    fn bilinear_i8_matches_f64(g in geometry(), seed in any::<u64>(),
                               s_in in 0.001f32..1.0, s_out in 0.001f32..1.0,
                               zp_in in -128i32..=127, zp_out in -128i32..=127) {
        let mut rng = Rng::new(seed);
        let map = rng.vec_i8(g.height * g.width * g.channels);
        let pin = QuantParams::new(s_in, zp_in).unwrap();
        let pout = QuantParams::new(s_out, zp_out).unwrap();
        let params = BilinearQ8::new(pin, pout).unwrap();
        let pos = positions(&g, &mut rng, 40);
        let mut out = vec![0i8; pos.len() * g.channels];
        bilinear_sample(&Sequential(2), &params, &map, &g, &pos, &mut out).unwrap();
        let deq: Vec<f64> = map.iter().map(|&q| s_in as f64 * (q as i32 - zp_in) as f64).collect();
        let r = s_in as f64 / s_out as f64;
        let rq_err = (params.rq.to_real() - r / Q15_ONE as f64).abs();
        for (i, p) in pos.iter().enumerate() {
            for c in 0..g.channels {
                let (val, _, maxabs) = grid_sample_ref(&deq, &g, p[0], p[1], c);
                let maxd = maxabs / s_in as f64; // max |q - zp| over in-map corners
                let want = (val / s_out as f64 + zp_out as f64).clamp(-128.0, 127.0);
                let bound = 0.5
                    + r * maxd * 6.05 * 2f64.powi(-16)
                    + Q15_ONE as f64 * maxd * rq_err
                    + 1e-9;
                let got = out[i * g.channels + c] as f64;
                prop_assert!((got - want).abs() <= bound,
                    "point {i} {p:?} ch {c}: got {got}, want {want}, bound {bound}");
            }
        }
    }

    /// f32 vs f64 grid_sample: `|err| <= (2^-23 + gamma_4) * sum_k |f_k|`
    /// over in-map corners (f32 weight error 2^-23 each; one multiply and
    /// at most three adds per term, `gamma_4 = 4u / (1 - 4u)`, `u = 2^-24`).
    #[test]
    fn bilinear_f32_matches_f64(g in geometry(), seed in any::<u64>()) {
        let mut rng = Rng::new(seed);
        let map = rng.vec_f32(g.height * g.width * g.channels, -50.0, 50.0);
        let pos = positions(&g, &mut rng, 40);
        let mut out = vec![f32::NAN; pos.len() * g.channels];
        bilinear_sample(&Sequential(3), &BilinearF32, &map, &g, &pos, &mut out).unwrap();
        let map64: Vec<f64> = map.iter().map(|&x| x as f64).collect();
        let u = 2f64.powi(-24);
        let gamma4 = 4.0 * u / (1.0 - 4.0 * u);
        for (i, p) in pos.iter().enumerate() {
            for c in 0..g.channels {
                let (val, abs, _) = grid_sample_ref(&map64, &g, p[0], p[1], c);
                let got = out[i * g.channels + c] as f64;
                let bound = (2f64.powi(-23) + gamma4) * abs;
                prop_assert!((got - val).abs() <= bound,
                    "point {i} {p:?} ch {c}: got {got}, want {val}, bound {bound}");
            }
        }
    }

    /// The Q0.15 weights of every sample sum to exactly 2^15, lie in
    /// [0, 2^15], and are within the derived `sum |e_k| <= 6.05 * 2^-16` of
    /// the exact (f64) bilinear weights.
    #[test]
    fn q15_weights_sum_and_error(seed in any::<u64>()) {
        let g = MapGeometry { height: 5, width: 7, channels: 1, stride: 4 };
        let mut rng = Rng::new(seed);
        for _ in 0..64 {
            let (u, v) = (rng.uniform(-3.0, 31.0), rng.uniform(-3.0, 23.0));
            let Some(t) = taps(&g, u, v) else { continue };
            let q = q15_weights(&t.weight);
            prop_assert_eq!(q.iter().sum::<i32>(), Q15_ONE);
            prop_assert!(q.iter().all(|&w| (0..=Q15_ONE).contains(&w)));
            let x = u as f64 / 4.0 - 0.5;
            let y = v as f64 / 4.0 - 0.5;
            let (ax, ay) = (x - x.floor(), y - y.floor());
            let exact = [(1.0 - ay) * (1.0 - ax), (1.0 - ay) * ax, ay * (1.0 - ax), ay * ax];
            let err: f64 = (0..4).map(|k| (q[k] as f64 / Q15_ONE as f64 - exact[k]).abs()).sum();
            prop_assert!(err <= 6.05 * 2f64.powi(-16), "err {err} at ({u}, {v})");
        }
    }
}

/// A stride-4 feature map of the 1600 x 900 nuScenes image (400 x 225 x 8)
/// sampled at the projected CAM_FRONT points: 1, 2, 3, 7 parts agree bit for
/// bit (f32 and int8), and invalid projections get all-zero features.
#[test]
fn bilinear_partition_invariant_on_projected_points() {
    let pts = nuscenes_lidar();
    let flat = flat_points(&pts);
    let cam = nuscenes_camera("CAM_FRONT").camera();
    let mut proj = vec![Projected::default(); pts.len()];
    project_points(&SingleThread, &cam, &flat, 5, &mut proj).unwrap();
    let pos: Vec<[f32; 2]> = proj.iter().map(Projected::position).collect();
    let g = MapGeometry {
        height: 225,
        width: 400,
        channels: 8,
        stride: 4,
    };
    let mut rng = Rng::new(7);
    let mapf = rng.vec_f32(g.height * g.width * g.channels, -4.0, 4.0);
    let mapq = rng.vec_i8(mapf.len());
    let params = BilinearQ8::new(
        QuantParams::new(0.03, -5).unwrap(),
        QuantParams::new(0.02, 3).unwrap(),
    )
    .unwrap();
    let n = pos.len() * g.channels;
    let mut want_f = vec![0f32; n];
    let mut want_q = vec![0i8; n];
    bilinear_sample(&Sequential(1), &BilinearF32, &mapf, &g, &pos, &mut want_f).unwrap();
    bilinear_sample(&Sequential(1), &params, &mapq, &g, &pos, &mut want_q).unwrap();
    for parts in [2, 3, 7] {
        let mut f = vec![f32::NAN; n];
        let mut q = vec![0i8; n];
        bilinear_sample(&Sequential(parts), &BilinearF32, &mapf, &g, &pos, &mut f).unwrap();
        bilinear_sample(&Sequential(parts), &params, &mapq, &g, &pos, &mut q).unwrap();
        let bits = |v: &[f32]| -> Vec<u32> { v.iter().map(|x| x.to_bits()).collect() };
        assert_eq!(bits(&f), bits(&want_f), "f32, {parts} parts");
        assert_eq!(q, want_q, "int8, {parts} parts");
    }
    let mut nonzero_valid = 0;
    for (i, p) in proj.iter().enumerate() {
        let rf = &want_f[i * 8..(i + 1) * 8];
        let rq = &want_q[i * 8..(i + 1) * 8];
        if p.is_valid() {
            nonzero_valid += rf.iter().any(|&x| x != 0.0) as usize;
        } else {
            assert!(rf.iter().all(|&x| x == 0.0) && rq.iter().all(|&x| x == 3));
        }
    }
    assert!(nonzero_valid > 3000, "{nonzero_valid}");
}

#[test]
fn bilinear_hand_computed_and_bad_input() {
    // 2 x 3 map, 2 channels, stride 2: channel 0 = 10 * row + col,
    // channel 1 = -(channel 0).
    let g = MapGeometry {
        height: 2,
        width: 3,
        channels: 2,
        stride: 2,
    };
    let map: Vec<f32> = (0..2)
        .flat_map(|r| (0..3).flat_map(move |c| [(10 * r + c) as f32, -((10 * r + c) as f32)]))
        .collect();
    let pos = [
        [3.0, 1.0],  // map (1.5, 0.5): centre of pixel (0, 1) -> 1
        [4.0, 2.0],  // map (2.0, 1.0): x = 1.5, y = 0.5 -> mean of 4 = 6.5
        [0.5, 3.0],  // map (0.25, 1.5): x = -0.25, only col 0 of row 1, weight 0.75 -> 7.5
        [5.5, 3.5],  // map (2.75, 1.75): x = 2.25, y = 1.25: only (1, 2), weight 0.75 * 0.75
        [-2.0, 1.0], // map x = -1.5: every corner outside -> 0
        [f32::NAN, 1.0],
        [1.0, f32::INFINITY],
    ];
    let mut out = vec![f32::NAN; pos.len() * 2];
    bilinear_sample(&SingleThread, &BilinearF32, &map, &g, &pos, &mut out).unwrap();
    let want = [
        1.0, -1.0, 6.5, -6.5, 7.5, -7.5, 6.75, -6.75, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
    ];
    assert_eq!(out, want);
    // NaN features propagate (to the samples that touch them).
    let mut nan_map = map.clone();
    nan_map[2] = f32::NAN; // pixel (0, 1), channel 0
    bilinear_sample(
        &SingleThread,
        &BilinearF32,
        &nan_map,
        &g,
        &pos[..2],
        &mut out[..4],
    )
    .unwrap();
    assert!(out[0].is_nan() && out[2].is_nan() && out[1] == -1.0);

    // int8: same geometry, identity-like params; NaN / outside -> zp_out.
    let p = BilinearQ8::new(
        QuantParams::new(0.5, 4).unwrap(),
        QuantParams::new(0.5, -7).unwrap(),
    )
    .unwrap();
    let mapq: Vec<i8> = map.iter().map(|&x| (x as i32 + 4) as i8).collect();
    let mut outq = vec![0i8; pos.len() * 2];
    bilinear_sample(&Sequential(3), &p, &mapq, &g, &pos, &mut outq).unwrap();
    // Map reals are x / 2, outputs x_sample - 7 with x_sample rounded half
    // up: 1 -> -6, -1 -> -8, 6.5 -> 0, -6.5 -> -13, 7.5 -> 1, -7.5 -> -14,
    // 6.75 -> 0, -6.75 -> -14, zero samples -> -7.
    assert_eq!(
        outq,
        [-6, -8, 0, -13, 1, -14, 0, -14, -7, -7, -7, -7, -7, -7]
    );
    // Exact weight sum: a constant map with d = q - zp = +1 / -1 and
    // s_in / s_out = 1/2 gives exactly +-0.5 before rounding at every
    // interior position (all four corners inside), so half-up rounding
    // yields 1 and 0; a weight sum of 2^15 - 1 would give 0 for the first,
    // 2^15 + 1 would give -1 for the second.
    let cg = MapGeometry {
        height: 4,
        width: 4,
        channels: 2,
        stride: 8,
    };
    let cmap: Vec<i8> = (0..16).flat_map(|_| [11i8, 9]).collect();
    let pc = BilinearQ8::new(
        QuantParams::new(0.25, 10).unwrap(),
        QuantParams::new(0.5, 0).unwrap(),
    )
    .unwrap();
    let mut rng = Rng::new(3);
    let cpos: Vec<[f32; 2]> = (0..2000)
        .map(|_| [rng.uniform(4.0, 28.0), rng.uniform(4.0, 28.0)])
        .collect();
    let mut cout = vec![0i8; 4000];
    bilinear_sample(&SingleThread, &pc, &cmap, &cg, &cpos, &mut cout).unwrap();
    for (i, pair) in cout.chunks_exact(2).enumerate() {
        assert_eq!(pair, [1, 0], "position {:?}", cpos[i]);
    }

    // Bad input.
    let mut o2 = vec![0f32; 2];
    assert_eq!(
        bilinear_sample(
            &SingleThread,
            &BilinearF32,
            &map[..11],
            &g,
            &pos[..1],
            &mut o2
        ),
        Err(Error::ShapeMismatch {
            what: "bilinear.map",
            expected: 12,
            got: 11
        })
    );
    assert_eq!(
        bilinear_sample(&SingleThread, &BilinearF32, &map, &g, &pos[..2], &mut o2),
        Err(Error::ShapeMismatch {
            what: "bilinear.out",
            expected: 4,
            got: 2
        })
    );
    for stride in [0, 3, 2048] {
        let bad = MapGeometry { stride, ..g };
        assert!(
            bilinear_sample(&SingleThread, &BilinearF32, &map, &bad, &pos[..1], &mut o2)
                .is_err_and(invalid("bilinear.stride"))
        );
        assert!(
            bilinear_sample(&SingleThread, &p, &mapq, &bad, &pos[..1], &mut outq[..2])
                .is_err_and(invalid("bilinear.stride"))
        );
    }
    let huge = MapGeometry {
        height: 1,
        width: (1 << 20) + 1,
        channels: 0,
        stride: 1,
    };
    assert!(
        bilinear_sample(&SingleThread, &BilinearF32, &[], &huge, &[], &mut [])
            .is_err_and(invalid("bilinear.map"))
    );
    assert!(BilinearQ8::new(
        QuantParams {
            scale: 0.0,
            zero_point: 0
        },
        QuantParams::new(1.0, 0).unwrap()
    )
    .is_err());
    // Empty: no positions, zero channels, zero-size map (all samples 0).
    assert_eq!(
        bilinear_sample(&Sequential(7), &BilinearF32, &map, &g, &[], &mut []),
        Ok(())
    );
    let c0 = MapGeometry { channels: 0, ..g };
    assert_eq!(
        bilinear_sample(&Sequential(7), &p, &[], &c0, &pos, &mut []),
        Ok(())
    );
    let empty_map = MapGeometry {
        height: 0,
        width: 5,
        channels: 2,
        stride: 4,
    };
    let mut oz = vec![1i8; 4];
    bilinear_sample(&SingleThread, &p, &[], &empty_map, &pos[..2], &mut oz).unwrap();
    assert_eq!(oz, [-7; 4]);
}
