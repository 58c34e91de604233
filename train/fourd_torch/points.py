"""Clip point preparation, as fourd's ``core/src/engine/points.rs``.

For scan t and (if present) scan t-1, in that order, every input point in
input order is

1. dropped (counted ``non_finite``) when x, y, z or the intensity is NaN or
   infinite;
2. moved into scan t's sensor frame: ``to_t = inv(pose_t) @ pose_{t-1}``
   (identity for scan t), ``q = M[:3, :3] p + M[:3, 3]``, evaluated in f64
   left to right and rounded once to f32 (dropped as ``non_finite`` if that
   overflows);
3. dropped (counted ``out_of_range``) when ``|q|^2 >= max_range^2`` (f64
   from the f32 ``q``): the range filter is in scan t's frame and strict, so
   every kept point lies in the voxel grid ``[-r, r)^3``;
4. kept, with the 8-D feature ``[q_x, q_y, q_z, rel_time, intensity, dx,
   dy, dz]``: ``rel_time = f32(t_{t-1} - t_t)`` (0 for scan t) and
   ``d = q - (floor(q / vs) + 0.5) vs`` the offset to its stride-1 voxel
   centre (f32, the voxeliser's floor rule).

Kept points are scan t's then scan t-1's, each in input order; ``src`` is
each kept point's index in the concatenated input (scan t first), which is
how per-point outputs go back to the input.

fourd's ``Scan.pose`` is ``[[f32; 4]; 4]`` widened to f64; poses given here
in f64 are rounded to f32 first for the same reason.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from .clip import Clip

POINT_FEATURES = 8
POSE_TOLERANCE = 1e-3


@dataclass
class PointCounts:
    """What happened to the points (index 0: scan t, 1: scan t-1)."""

    input: tuple[int, int]
    kept: tuple[int, int]
    non_finite: tuple[int, int]
    out_of_range: tuple[int, int]

    def dropped(self) -> int:
        return sum(self.non_finite) + sum(self.out_of_range)


@dataclass
class PreparedPoints:
    """The kept points of a clip (scan t first)."""

    features: torch.Tensor  # [N, 8] f32 (``input.points``)
    xyz: torch.Tensor  # [N, 3] f32, scan t's sensor frame
    world: torch.Tensor  # [N, 3] f32, world frame (track centroids)
    src: torch.Tensor  # [N] int64, index in the concatenated input
    scan: torch.Tensor  # [N] int64, 0 = scan t, 1 = scan t-1
    counts: PointCounts


def _pose64(what: str, pose: torch.Tensor) -> list[list[float]]:
    m = pose.detach().to(torch.float32).to(torch.float64)
    if m.shape != (4, 4):
        raise ValueError(f"{what}: shape {tuple(m.shape)} is not 4x4")
    if not torch.isfinite(m).all():
        raise ValueError(f"{what}: not finite")
    r = m[:3, :3]
    dev = max(
        float((r @ r.t() - torch.eye(3, dtype=torch.float64)).abs().max()),
        float((m[3] - torch.tensor([0.0, 0.0, 0.0, 1.0], dtype=torch.float64)).abs().max()),
    )
    if dev > POSE_TOLERANCE or float(torch.linalg.det(r)) <= 0.0:
        raise ValueError(f"{what}: not a rigid transform")
    return m.tolist()


def _mul4(a, b):
    """fourd's ``mul4``: f64 sums left to right."""
    c = [[0.0] * 4 for _ in range(4)]
    for i in range(4):
        for j in range(4):
            s = 0.0
            for k in range(4):
                s += a[i][k] * b[k][j]
            c[i][j] = s
    return c


def _invert_rigid(m):
    """fourd's ``invert_rigid``: ``[R^T | -R^T t]``."""
    r = [[0.0] * 4 for _ in range(4)]
    for i in range(3):
        for j in range(3):
            r[i][j] = m[j][i]
        s = 0.0
        for k in range(3):
            s += m[k][i] * m[k][3]
        r[i][3] = -s
    r[3][3] = 1.0
    return r


def _transform(m, p: torch.Tensor) -> torch.Tensor:
    """``[m[r][0] x + m[r][1] y + m[r][2] z + m[r][3]]`` in f64, left to
    right, rounded once to f32."""
    x, y, z = p[:, 0], p[:, 1], p[:, 2]
    rows = [((m[r][0] * x + m[r][1] * y) + m[r][2] * z) + m[r][3] for r in range(3)]
    return torch.stack(rows, dim=1).to(torch.float32)


def voxel_offsets(q: torch.Tensor, voxel_size: float) -> torch.Tensor:
    """``q - (floor(q / vs) + 0.5) vs`` in f32 (offset to the voxel centre)."""
    vs = torch.full_like(q, float(voxel_size))
    return q - (torch.floor(q / vs) + 0.5) * vs


def prepare_points(clip: Clip, cfg) -> PreparedPoints:
    """The 8-D point input of a clip (see the module doc). ``cfg`` needs
    ``voxel_size``, ``max_range`` and ``capacities.max_points``."""
    cap = cfg.capacities.max_points
    scans = [("clip.current", clip.current)]
    if clip.previous is not None:
        scans.append(("clip.previous", clip.previous))
    for what, s in scans:
        if s.points.shape[0] > cap:
            raise ValueError(f"{what}.points: {s.points.shape[0]} points exceed max_points {cap}")
    pose_t = _pose64("clip.current.pose", clip.current.pose)
    inv_t = _invert_rigid(pose_t)
    ident = [[1.0 if i == j else 0.0 for j in range(4)] for i in range(4)]
    preps = [(clip.current.points, ident, pose_t, 0.0)]
    if clip.previous is not None:
        pose_p = _pose64("clip.previous.pose", clip.previous.pose)
        dt = float(clip.previous.time) - float(clip.current.time)
        if dt != dt or dt in (float("inf"), float("-inf")):
            raise ValueError("clip.previous.time: time gap to the current scan is not finite")
        preps.append((clip.previous.points, _mul4(inv_t, pose_p), pose_p, dt))

    r2 = float(cfg.max_range) * float(cfg.max_range)
    feats, xyzs, worlds, srcs, scan_ids = [], [], [], [], []
    c_in, c_kept, c_nf, c_oor = [0, 0], [0, 0], [0, 0], [0, 0]
    base = 0
    for s, (pts, to_t, to_w, rel_t) in enumerate(preps):
        pts = pts.detach().to(torch.float32).reshape(-1, 4)
        n = pts.shape[0]
        c_in[s] = n
        finite = torch.isfinite(pts).all(dim=1)
        p64 = torch.where(finite[:, None], pts, torch.zeros_like(pts)).to(torch.float64)
        q = _transform(to_t, p64)
        q_ok = torch.isfinite(q).all(dim=1)
        nf = ~finite | ~q_ok
        q64 = q.to(torch.float64)
        d2 = (q64[:, 0] * q64[:, 0] + q64[:, 1] * q64[:, 1]) + q64[:, 2] * q64[:, 2]
        oor = ~nf & (d2 >= r2)
        keep = ~nf & ~oor
        c_nf[s] = int(nf.sum())
        c_oor[s] = int(oor.sum())
        idx = torch.nonzero(keep).squeeze(1)
        c_kept[s] = int(idx.numel())
        qk = q[idx]
        f = torch.empty((idx.numel(), POINT_FEATURES), dtype=torch.float32)
        f[:, 0:3] = qk
        f[:, 3] = torch.tensor(rel_t, dtype=torch.float64).to(torch.float32)
        f[:, 4] = pts[idx, 3]
        f[:, 5:8] = voxel_offsets(qk, cfg.voxel_size)
        feats.append(f)
        xyzs.append(qk)
        worlds.append(_transform(to_w, p64[idx]))
        srcs.append(idx + base)
        scan_ids.append(torch.full((idx.numel(),), s, dtype=torch.int64))
        base += n
    counts = PointCounts(tuple(c_in), tuple(c_kept), tuple(c_nf), tuple(c_oor))
    return PreparedPoints(
        features=torch.cat(feats),
        xyz=torch.cat(xyzs),
        world=torch.cat(worlds),
        src=torch.cat(srcs),
        scan=torch.cat(scan_ids),
        counts=counts,
    )
