"""Clip point preparation, projection and bilinear sampling."""

import math

import torch
import torch.nn.functional as F

from fourd_torch.clip import Camera, Clip, Scan
from fourd_torch.points import prepare_points
from fourd_torch.projection import bilinear, project
from fourd_torch.sparse import voxelize

torch.set_num_threads(2)


class _Caps:
    max_points = 4096


class _Cfg:
    voxel_size = 0.1
    max_range = 20.0
    capacities = _Caps()


def pose(yaw, t):
    c, s = math.cos(yaw), math.sin(yaw)
    m = torch.eye(4, dtype=torch.float64)
    m[:2, :2] = torch.tensor([[c, -s], [s, c]], dtype=torch.float64)
    m[:3, 3] = torch.tensor(t, dtype=torch.float64)
    return m.to(torch.float32).to(torch.float64)  # fourd's poses are f32


def scan(n, seed, spread=12.0):
    g = torch.Generator().manual_seed(seed)
    p = torch.empty(n, 4)
    p[:, :3] = (torch.rand(n, 3, generator=g) - 0.5) * 2 * spread
    p[:, 3] = torch.rand(n, generator=g)
    return p


def test_current_only_order_drops_and_features():
    cfg = _Cfg()
    pts = scan(500, 0)
    pts[3, 0] = float("nan")
    pts[4, 3] = float("inf")  # a non-finite intensity drops the point too
    pts[5, :3] = torch.tensor([20.0, 0.0, 0.0])  # at max_range: dropped (strict)
    pts[6, :3] = torch.tensor([19.99, 0.0, 0.0])  # kept
    pp = prepare_points(Clip(Scan(pts, pose(0.3, [5.0, 1.0, 0.0]), 10.0)), cfg)
    far = (pts[:, :3].double().pow(2).sum(1) >= 400.0) & torch.isfinite(pts).all(1)
    keep = torch.isfinite(pts).all(1) & ~far
    assert pp.counts.input == (500, 0)
    assert pp.counts.non_finite == (2, 0)
    assert pp.counts.out_of_range[0] == int(far.sum()) and bool(far[5])
    assert pp.counts.kept[0] == int(keep.sum()) == pp.features.shape[0]
    assert torch.equal(pp.src, torch.nonzero(keep).squeeze(1))
    f = pp.features
    assert torch.equal(f[:, :3], pts[keep, :3])  # scan t: the identity, exactly
    assert (f[:, 3] == 0).all()
    assert torch.equal(f[:, 4], pts[keep, 3])
    # offsets in (-vs/2, vs/2] around the centre of the voxel the voxeliser picks
    assert (f[:, 5:].abs() <= 0.05 + 1e-6).all()
    coords, pv = voxelize(pp.xyz, 0.1, 20.0)
    centre = (coords[pv].float() + 0.5) * 0.1
    assert torch.allclose(f[:, :3] - f[:, 5:], centre, atol=1e-5)
    assert (pv >= 0).all()  # every kept point lies in the grid


def test_previous_scan_moved_into_frame_t():
    cfg = _Cfg()
    pt, pp_ = pose(0.2, [10.0, -3.0, 0.5]), pose(0.15, [8.5, -3.2, 0.45])
    cur, prev = scan(300, 1), scan(400, 2, spread=15.0)
    clip = Clip(Scan(cur, pt, 100.05), Scan(prev, pp_, 100.0))
    out = prepare_points(clip, cfg)
    # reference: inv(pose_t) pose_t-1 p in f64
    m = torch.linalg.inv(pt) @ pp_
    q = (prev[:, :3].double() @ m[:3, :3].t() + m[:3, 3]).float()
    kept_prev = q.double().pow(2).sum(1) < 400.0
    kept_cur = cur[:, :3].double().pow(2).sum(1) < 400.0
    assert out.counts.kept == (int(kept_cur.sum()), int(kept_prev.sum()))
    n0 = out.counts.kept[0]
    # scan t first, then scan t-1, both in input order
    assert torch.equal(out.src[:n0], torch.nonzero(kept_cur).squeeze(1))
    assert torch.equal(out.src[n0:], 300 + torch.nonzero(kept_prev).squeeze(1))
    assert torch.equal(out.scan, torch.cat([torch.zeros(n0), torch.ones(out.src.numel() - n0)]).long())
    f = out.features[n0:]
    assert torch.allclose(f[:, :3], q[kept_prev], atol=1e-5)
    assert torch.allclose(f[:, 3], torch.tensor(-0.05), atol=1e-7)
    assert torch.equal(f[:, 4], prev[kept_prev, 3])
    # world coordinates agree between the scans' frames
    w = (prev[:, :3].double() @ pp_[:3, :3].t() + pp_[:3, 3]).float()
    assert torch.allclose(out.world[n0:], w[kept_prev], atol=1e-4)
    # the range filter is applied after the motion: some t-1 points inside
    # 20 m of their own sensor are outside 20 m of sensor t (and vice versa)
    own = prev[:, :3].double().pow(2).sum(1) < 400.0
    assert bool((own & ~kept_prev).any()) and bool((~own & kept_prev).any())


def test_non_rigid_pose_and_capacity():
    cfg = _Cfg()
    bad = torch.eye(4, dtype=torch.float64)
    bad[0, 0] = 2.0
    for p, n in ((bad, 10), (torch.eye(4, dtype=torch.float64), 5000)):
        try:
            prepare_points(Clip(Scan(scan(n, 3), p, 0.0)), cfg)
        except ValueError:
            continue
        raise AssertionError("expected ValueError")


def cam(w=64, h=48):
    # camera looking along LiDAR +x: x_c = -y, y_c = -z, z_c = x
    e = torch.tensor([[0.0, -1, 0, 0.1], [0, 0, -1, 0.2], [1, 0, 0, 0.3], [0, 0, 0, 1]])
    k = torch.tensor([[40.0, 0, 32], [0, 40, 24], [0, 0, 1]])
    return Camera(intrinsic=k, lidar_to_camera=e, width=w, height=h)


def test_project_pinhole_and_validity():
    c = cam()
    pts = torch.tensor(
        [
            [5.0, 0.1, 0.2],  # in view
            [-5.0, 0.0, 0.0],  # behind
            [-0.29, 0.0, 0.0],  # depth 0.01 < 0.1
            [5.0, 20.0, 0.0],  # left of the image
            [float("nan"), 0.0, 0.0],
        ]
    )
    valid, u, v = project(pts, c)
    xc, yc, zc = -0.1 + 0.1, -0.2 + 0.2, 5.3
    assert valid.tolist() == [True, False, False, False, False]
    assert abs(u[0].item() - (40 * xc / zc + 32)) < 1e-5 and abs(v[0].item() - (40 * yc / zc + 24)) < 1e-5
    assert math.isnan(u[1]) and math.isnan(u[4]) and not math.isnan(u[3])
    # the image edge: u = W is outside, u just below W inside
    x = 5.3
    edge = torch.tensor([[5.0, 0.1 - (64 - 32) * x / 40, 0.2], [5.0, 0.1 - (63.99 - 32) * x / 40, 0.2]])
    valid, u, _ = project(edge, c)
    assert abs(u[0].item() - 64) < 1e-3 and bool(valid[0]) == (u[0].item() < 64)
    assert bool(valid[1]) and abs(u[1].item() - 63.99) < 1e-3


def test_bilinear_is_grid_sample():
    g = torch.Generator().manual_seed(7)
    h, w, ch, stride = 6, 9, 5, 4
    fmap = torch.randn(h, w, ch, generator=g, dtype=torch.float64)
    W, H = w * stride, h * stride
    u = (torch.rand(400, generator=g, dtype=torch.float64) * 1.4 - 0.2) * W
    v = (torch.rand(400, generator=g, dtype=torch.float64) * 1.4 - 0.2) * H
    u[:4] = torch.tensor([0.0, W - 1e-3, -stride / 2, W + stride / 2 - 1e-3], dtype=torch.float64)
    mine = bilinear(fmap, u.float().double(), v.float().double(), stride)
    grid = torch.stack([2 * u.float().double() / W - 1, 2 * v.float().double() / H - 1], 1)
    ref = F.grid_sample(
        fmap.permute(2, 0, 1)[None], grid[None, None], mode="bilinear", padding_mode="zeros", align_corners=False
    )[0, :, 0].t()
    assert torch.allclose(mine, ref, atol=1e-6)
    nanpos = bilinear(fmap, torch.tensor([float("nan")]), torch.tensor([1.0]), stride)
    assert (nanpos == 0).all()
