//! Pinhole projection of LiDAR points into a camera image.
//!
//! A point `p` (LiDAR frame, metres) goes to the camera frame through the
//! rigid 4x4 extrinsic `E = [R | t; 0 0 0 1]` (`x_c = R p + t`), then to
//! pixels through the upper-triangular 3x3 intrinsic `K`:
//! `[a, b, w] = K x_c`, `u = a / w`, `v = b / w`, `depth = z_c`.
//!
//! **Pixel convention**: `u` (column) and `v` (row) are continuous pixel
//! coordinates whose origin is the top-left *corner* of the image: integer
//! pixel `i` covers `[i, i + 1)` and its centre is at `i + 0.5`. This is the
//! convention of nuScenes / mmdet3d's `0 <= u < W` validity test and of
//! PyTorch `grid_sample(align_corners=False)`, which the bilinear sampler
//! ([`crate::kernels::bilinear`]) follows, so a projected `(u, v)` can be
//! fed to it directly. (OpenCV documents pixel centres at integers; a `K`
//! calibrated in that convention differs by half a pixel in `cx`, `cy`.)
//!
//! **Validity**: a point is valid iff its three coordinates are finite,
//! `depth > min_depth` (default [`DEFAULT_MIN_DEPTH`] = 0.1 m, configurable
//! with [`PinholeCamera::with_min_depth`]) and the *stored* f32 `u`, `v`
//! satisfy `0 <= u < width`, `0 <= v < height`.
//!
//! **Arithmetic**: coordinates are f32 in and out. The 3x4 product
//! `P = (K / K[2][2]) [R | t]` is formed once in f64 by the constructor; per
//! point the three dot products `P p~` and the divisions are evaluated in
//! f64 and each output is rounded once to f32. So `u`, `v`, `depth` are the
//! exact projection of the f32 inputs (through the f32 camera entries) to
//! within half an f32 ulp plus ~1e-15 relative, independent of summation
//! order. (On an FPU without f64, e.g. Cortex-M4F, this is soft-float: ~15
//! f64 operations per point; projection is not in the int8 hot path.)
//!
//! The kernel partitions its output rows (one per point) through the
//! [`Executor`]; each row depends only on its point, so any part count gives
//! bit-identical results.

use crate::error::{check_len, check_non_negative, checked_mul, Error, Result};
use crate::exec::{for_each_row_part, Executor};

/// Default minimum depth (metres, camera z) for a valid projection.
pub const DEFAULT_MIN_DEPTH: f32 = 0.1;

/// Tolerance of the extrinsic rotation check: every entry of `R R^T - I`
/// (computed in f64) must be below this in magnitude.
pub const ROTATION_TOLERANCE: f64 = 1e-3;

/// Largest accepted image width / height: `2^24`, so every pixel bound is an
/// exact f32.
pub const MAX_IMAGE_SIDE: u32 = 1 << 24;

/// One projected point (16 bytes, `Pod`, so it can live in the arena).
#[derive(Clone, Copy, Debug, Default, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
#[repr(C)]
pub struct Projected {
    /// Column in continuous pixel coordinates (pixel `i` covers `[i, i+1)`).
    /// NaN when the point is non-finite or not in front of the camera
    /// (`depth <= min_depth`); the real value otherwise, even when outside
    /// the image.
    pub u: f32,
    /// Row in continuous pixel coordinates; NaN exactly when `u` is.
    pub v: f32,
    /// Camera-frame z in metres (NaN for a non-finite point).
    pub depth: f32,
    /// 1 when valid (finite, `depth > min_depth`, inside the image), else 0.
    pub valid: u32,
}

impl Projected {
    /// Whether the projection is valid.
    #[inline]
    pub fn is_valid(&self) -> bool {
        self.valid != 0
    }

    /// `[u, v]` for a valid projection, `[NaN, NaN]` otherwise: the position
    /// to hand to the bilinear sampler, which yields an all-zero feature for
    /// a NaN position (so invalid points get no image feature).
    #[inline]
    pub fn position(&self) -> [f32; 2] {
        if self.is_valid() {
            [self.u, self.v]
        } else {
            [f32::NAN, f32::NAN]
        }
    }
}

/// A checked pinhole camera: intrinsic, rigid LiDAR-to-camera extrinsic,
/// image size and minimum depth, plus the f64 3x4 projection derived once.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PinholeCamera {
    intrinsic: [[f32; 3]; 3],
    extrinsic: [[f32; 4]; 4],
    width: u32,
    height: u32,
    min_depth: f32,
    /// `(K / K[2][2]) [R | t]` in f64; row 2 is `[R | t]` row 2 (depth).
    p: [[f64; 4]; 3],
}

impl PinholeCamera {
    /// Checks and builds a camera. Checks, in this order:
    /// - every entry of `intrinsic`, then `extrinsic`, finite, else
    ///   `NonFinite { what: "camera.intrinsic" | "camera.extrinsic", index }`
    ///   (row-major index of the first bad entry);
    /// - `1 <= width, height <= 2^24`, else `InvalidParameter`
    ///   (`"camera.width"`, `"camera.height"`);
    /// - `K` upper-triangular (`K[1][0] = K[2][0] = K[2][1] = 0` exactly),
    ///   else `InvalidParameter("camera.intrinsic")`;
    /// - `fx = K[0][0] > 0`, `fy = K[1][1] > 0`, else `InvalidParameter`
    ///   (`"camera.intrinsic.fx"`, `"camera.intrinsic.fy"`);
    /// - `det K = fx fy K[2][2] != 0` (f64), else `Singular("camera.intrinsic")`;
    ///   then `K[2][2] > 0` (a negative one mirrors the image), else
    ///   `InvalidParameter("camera.intrinsic")`;
    /// - extrinsic last row exactly `[0, 0, 0, 1]`, else
    ///   `InvalidParameter("camera.extrinsic")`;
    /// - rotation orthonormal: `max |R R^T - I| < ROTATION_TOLERANCE` (1e-3,
    ///   f64), and `det R > 0` (i.e. +1, not a reflection), else
    ///   `InvalidParameter("camera.extrinsic.rotation")`.
    ///
    /// The skew `K[0][1]` may be any finite value. `min_depth` starts at
    /// [`DEFAULT_MIN_DEPTH`].
    pub fn new(
        intrinsic: [[f32; 3]; 3],
        extrinsic: [[f32; 4]; 4],
        width: u32,
        height: u32,
    ) -> Result<Self> {
        for (i, x) in intrinsic.iter().flatten().enumerate() {
            if !x.is_finite() {
                return Err(Error::NonFinite {
                    what: "camera.intrinsic",
                    index: i,
                });
            }
        }
        for (i, x) in extrinsic.iter().flatten().enumerate() {
            if !x.is_finite() {
                return Err(Error::NonFinite {
                    what: "camera.extrinsic",
                    index: i,
                });
            }
        }
        if !(1..=MAX_IMAGE_SIDE).contains(&width) {
            return Err(Error::InvalidParameter {
                what: "camera.width",
                reason: "must be in 1..=2^24",
            });
        }
        if !(1..=MAX_IMAGE_SIDE).contains(&height) {
            return Err(Error::InvalidParameter {
                what: "camera.height",
                reason: "must be in 1..=2^24",
            });
        }
        let k = intrinsic;
        if k[1][0] != 0.0 || k[2][0] != 0.0 || k[2][1] != 0.0 {
            return Err(Error::InvalidParameter {
                what: "camera.intrinsic",
                reason: "must be upper-triangular (K[1][0] = K[2][0] = K[2][1] = 0)",
            });
        }
        if k[0][0] <= 0.0 {
            return Err(Error::InvalidParameter {
                what: "camera.intrinsic.fx",
                reason: "must be > 0",
            });
        }
        if k[1][1] <= 0.0 {
            return Err(Error::InvalidParameter {
                what: "camera.intrinsic.fy",
                reason: "must be > 0",
            });
        }
        // Exact for f32 factors: a product of three normal or subnormal f32
        // magnitudes cannot underflow f64, so det == 0 iff K[2][2] == 0.
        let det = k[0][0] as f64 * k[1][1] as f64 * k[2][2] as f64;
        if det == 0.0 {
            return Err(Error::Singular {
                what: "camera.intrinsic",
            });
        }
        if k[2][2] < 0.0 {
            return Err(Error::InvalidParameter {
                what: "camera.intrinsic",
                reason: "K[2][2] must be > 0",
            });
        }
        let e = extrinsic;
        if e[3] != [0.0, 0.0, 0.0, 1.0] {
            return Err(Error::InvalidParameter {
                what: "camera.extrinsic",
                reason: "last row must be exactly [0, 0, 0, 1]",
            });
        }
        let r = |i: usize, j: usize| e[i][j] as f64;
        for i in 0..3 {
            for j in 0..3 {
                let dot = r(i, 0) * r(j, 0) + r(i, 1) * r(j, 1) + r(i, 2) * r(j, 2);
                let want = if i == j { 1.0 } else { 0.0 };
                let dev = dot - want;
                if dev.abs() >= ROTATION_TOLERANCE {
                    return Err(Error::InvalidParameter {
                        what: "camera.extrinsic.rotation",
                        reason: "not orthonormal: max |R R^T - I| >= 1e-3",
                    });
                }
            }
        }
        let det_r = r(0, 0) * (r(1, 1) * r(2, 2) - r(1, 2) * r(2, 1))
            - r(0, 1) * (r(1, 0) * r(2, 2) - r(1, 2) * r(2, 0))
            + r(0, 2) * (r(1, 0) * r(2, 1) - r(1, 1) * r(2, 0));
        if det_r <= 0.0 {
            return Err(Error::InvalidParameter {
                what: "camera.extrinsic.rotation",
                reason: "det R must be +1 (got a reflection)",
            });
        }
        // Entries are finite f32, so every f64 product and sum below is finite.
        // P = (K / K22) [R | t], in f64.
        let k22 = k[2][2] as f64;
        let kn = |i: usize, j: usize| k[i][j] as f64 / k22;
        let mut p = [[0.0f64; 4]; 3];
        for (i, prow) in p.iter_mut().enumerate() {
            for (j, pij) in prow.iter_mut().enumerate() {
                *pij = if i == 2 {
                    e[2][j] as f64
                } else {
                    kn(i, 0) * e[0][j] as f64
                        + kn(i, 1) * e[1][j] as f64
                        + kn(i, 2) * e[2][j] as f64
                };
            }
        }
        Ok(PinholeCamera {
            intrinsic,
            extrinsic,
            width,
            height,
            min_depth: DEFAULT_MIN_DEPTH,
            p,
        })
    }

    /// The same camera with another minimum depth (metres): finite, else
    /// `NonFinite("camera.min_depth")`, and `>= 0`, else
    /// `InvalidParameter("camera.min_depth")`.
    pub fn with_min_depth(mut self, min_depth: f32) -> Result<Self> {
        check_non_negative("camera.min_depth", min_depth)?;
        self.min_depth = min_depth;
        Ok(self)
    }

    /// The intrinsic `K` as given.
    pub fn intrinsic(&self) -> [[f32; 3]; 3] {
        self.intrinsic
    }
    /// The LiDAR-to-camera extrinsic as given.
    pub fn extrinsic(&self) -> [[f32; 4]; 4] {
        self.extrinsic
    }
    /// Image width in pixels.
    pub fn width(&self) -> u32 {
        self.width
    }
    /// Image height in pixels.
    pub fn height(&self) -> u32 {
        self.height
    }
    /// Minimum depth for a valid projection (metres).
    pub fn min_depth(&self) -> f32 {
        self.min_depth
    }

    /// Projects one LiDAR point (see the module doc for the arithmetic and
    /// the validity rule).
    pub fn project(&self, point: [f32; 3]) -> Projected {
        if !(point[0].is_finite() && point[1].is_finite() && point[2].is_finite()) {
            return Projected {
                u: f32::NAN,
                v: f32::NAN,
                depth: f32::NAN,
                valid: 0,
            };
        }
        let (x, y, z) = (point[0] as f64, point[1] as f64, point[2] as f64);
        let dot = |r: &[f64; 4]| r[0] * x + r[1] * y + r[2] * z + r[3];
        let a = dot(&self.p[0]);
        let b = dot(&self.p[1]);
        let zc = dot(&self.p[2]);
        // Finite point and finite P: a, b, zc are finite.
        let depth = zc as f32;
        if zc <= self.min_depth as f64 {
            return Projected {
                u: f32::NAN,
                v: f32::NAN,
                depth,
                valid: 0,
            };
        }
        let u = (a / zc) as f32;
        let v = (b / zc) as f32;
        // width, height <= 2^24: exact in f32.
        let inside = u >= 0.0 && u < self.width as f32 && v >= 0.0 && v < self.height as f32;
        Projected {
            u,
            v,
            depth,
            valid: inside as u32,
        }
    }
}

/// Projects `out.len()` points through `camera`. `points` holds them
/// row-major with `point_dim >= 3` floats each (x, y, z first; e.g. 4 for
/// KITTI `[x, y, z, r]`, 5 for nuScenes `[x, y, z, i, ring]`), so
/// `points.len()` must be `out.len() * point_dim`.
///
/// Errors: `InvalidParameter("projection.point_dim")` when `point_dim < 3`;
/// `ShapeMismatch("projection.points")` on a length mismatch. NaN or
/// infinite coordinates are not an error: that point is invalid with
/// `u = v = depth = NaN`. Empty input is Ok. No scratch.
pub fn project_points(
    exec: &impl Executor,
    camera: &PinholeCamera,
    points: &[f32],
    point_dim: usize,
    out: &mut [Projected],
) -> Result<()> {
    if point_dim < 3 {
        return Err(Error::InvalidParameter {
            what: "projection.point_dim",
            reason: "must be >= 3 (x, y, z first)",
        });
    }
    let n = out.len();
    check_len(
        "projection.points",
        checked_mul("projection.points", n, point_dim)?,
        points.len(),
    )?;
    let mut no_scratch: [u8; 0] = [];
    for_each_row_part(exec, n, 1, out, &mut no_scratch, 0, |part| {
        for (o, i) in part.out.iter_mut().zip(part.rows.clone()) {
            // i < n and points.len() == n * point_dim, point_dim >= 3.
            let at = i * point_dim;
            *o = camera.project([points[at], points[at + 1], points[at + 2]]);
        }
    });
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::exec::SingleThread;

    const K: [[f32; 3]; 3] = [[100.0, 0.0, 50.0], [0.0, 100.0, 40.0], [0.0, 0.0, 1.0]];
    const I4: [[f32; 4]; 4] = [
        [1.0, 0.0, 0.0, 0.0],
        [0.0, 1.0, 0.0, 0.0],
        [0.0, 0.0, 1.0, 0.0],
        [0.0, 0.0, 0.0, 1.0],
    ];

    #[test]
    fn principal_point_on_axis() {
        let cam = PinholeCamera::new(K, I4, 100, 80).unwrap();
        let p = cam.project([0.0, 0.0, 5.0]);
        assert_eq!((p.u, p.v, p.depth, p.valid), (50.0, 40.0, 5.0, 1));
        let q = cam.project([0.0, 0.0, -5.0]);
        assert!(!q.is_valid() && q.u.is_nan() && q.depth == -5.0);
        let mut out = [Projected::default(); 2];
        project_points(
            &SingleThread,
            &cam,
            &[0.0, 0.0, 5.0, 1.0, 1.0, 2.0],
            3,
            &mut out,
        )
        .unwrap();
        assert_eq!(out[0], p);
        assert_eq!((out[1].u, out[1].v), (100.0, 90.0));
        assert!(!out[1].is_valid());
    }
}
