"""Camera projection and bilinear image sampling (fourd's
``core/src/kernels/projection.rs`` and ``bilinear.rs``).

**Pixels**: ``u`` (column) and ``v`` (row) are continuous pixel coordinates
with the origin at the image's top-left *corner*: pixel ``i`` covers
``[i, i + 1)``, its centre is ``i + 0.5`` (nuScenes' ``0 <= u < W`` test and
``grid_sample(align_corners=False)``).

**Projection**: ``P = (K / K[2][2]) [R | t]`` in f64 from the f32 camera
entries; per point ``a, b, z_c = P [p; 1]`` (f64, each dot product left to
right), ``u = f32(a / z_c)``, ``v = f32(b / z_c)``. Valid iff the point is
finite, ``z_c > min_depth`` (0.1 m, compared in f64 with the f32 0.1) and
``0 <= u < width``, ``0 <= v < height`` on the f32 ``u``, ``v``.

**Sampling**: :func:`bilinear` is ``grid_sample(mode="bilinear",
padding_mode="zeros", align_corners=False)`` written in pixels:
``x = u / stride - 0.5``, ``x0 = floor(x)``, ``ax = x - x0`` (same in y),
corners in the order (y0,x0), (y0,x1), (y1,x0), (y1,x1) with weights
``wy * wx``; a corner outside the map contributes nothing (no
renormalisation); a non-finite position or one with every corner outside
gives 0.
"""

from __future__ import annotations

import torch

DEFAULT_MIN_DEPTH = 0.1


def camera_matrix(intrinsic: torch.Tensor, lidar_to_camera: torch.Tensor) -> torch.Tensor:
    """The f64 ``3 x 4`` projection ``(K / K22) [R | t]``, as fourd builds it
    (row 2 is the extrinsic's row 2: the depth)."""
    k = intrinsic.detach().to(torch.float32).to(torch.float64)
    e = lidar_to_camera.detach().to(torch.float32).to(torch.float64)
    kn = k / k[2, 2]
    p = torch.empty((3, 4), dtype=torch.float64)
    for i in range(2):
        p[i] = (kn[i, 0] * e[0] + kn[i, 1] * e[1]) + kn[i, 2] * e[2]
    p[2] = e[2]
    return p


def project(points_xyz: torch.Tensor, cam, min_depth: float = DEFAULT_MIN_DEPTH):
    """Projects LiDAR points ``[N, 3]`` (current sensor frame, metres) into
    camera ``cam`` (``intrinsic [3, 3]``, ``lidar_to_camera [4, 4]``,
    ``width``, ``height``; e.g. :class:`fourd_torch.clip.Camera`).

    Returns ``(valid [N] bool, u [N] f32, v [N] f32)``; ``u``, ``v`` are NaN
    where the point is non-finite or not in front of the camera, and the
    real (possibly outside-image) value otherwise."""
    p = camera_matrix(cam.intrinsic, cam.lidar_to_camera)
    xyz = points_xyz.detach().to(torch.float32)
    finite = torch.isfinite(xyz).all(dim=1)
    x64 = torch.where(finite[:, None], xyz, torch.zeros_like(xyz)).to(torch.float64)
    x, y, z = x64[:, 0], x64[:, 1], x64[:, 2]

    def dot(r):
        return ((r[0] * x + r[1] * y) + r[2] * z) + r[3]

    a, b, zc = dot(p[0]), dot(p[1]), dot(p[2])
    md = float(torch.tensor(min_depth, dtype=torch.float32))
    front = finite & (zc > md)
    safe = torch.where(front, zc, torch.ones_like(zc))
    nan = torch.full_like(a, float("nan"))
    u = torch.where(front, a / safe, nan).to(torch.float32)
    v = torch.where(front, b / safe, nan).to(torch.float32)
    w, h = float(cam.width), float(cam.height)
    valid = front & (u >= 0) & (u < w) & (v >= 0) & (v < h)
    return valid, u, v


def bilinear(feature_map: torch.Tensor, u: torch.Tensor, v: torch.Tensor, stride: int) -> torch.Tensor:
    """Samples ``feature_map [h, w, C]`` (HWC) at image pixels ``(u, v)``
    (``[N]`` each; map pixel = image pixel / ``stride``) with
    ``grid_sample(align_corners=False, padding_mode="zeros")`` semantics.
    Returns ``[N, C]``; differentiable in ``feature_map``."""
    h, w, c = feature_map.shape
    n = u.shape[0]
    u = u.detach().to(torch.float32)
    v = v.detach().to(torch.float32)
    s = torch.full_like(u, float(stride))
    x = u / s - 0.5
    y = v / s - 0.5
    some = torch.isfinite(x) & torch.isfinite(y) & (x > -1) & (x < w) & (y > -1) & (y < h)
    if h == 0 or w == 0:
        some = torch.zeros_like(some)
    x = torch.where(some, x, torch.zeros_like(x))
    y = torch.where(some, y, torch.zeros_like(y))
    fx0, fy0 = torch.floor(x), torch.floor(y)
    ax, ay = x - fx0, y - fy0
    x0, y0 = fx0.to(torch.int64), fy0.to(torch.int64)
    wx = (1.0 - ax, ax)
    wy = (1.0 - ay, ay)
    flat = feature_map.reshape(h * w, c)
    out = feature_map.new_zeros((n, c))
    for i, j in ((0, 0), (0, 1), (1, 0), (1, 1)):
        cy, cx = y0 + i, x0 + j
        ok = some & (cy >= 0) & (cy < h) & (cx >= 0) & (cx < w)
        pix = torch.where(ok, cy * w + cx, torch.zeros_like(cy))
        g = flat.index_select(0, pix) if h * w else flat.new_zeros((n, c))
        wt = (wy[i] * wx[j]).to(feature_map.dtype)
        out = torch.where(ok[:, None], out + wt[:, None] * g, out)
    return out
