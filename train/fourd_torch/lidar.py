"""The SPVCNN-style LiDAR backbone with point-level image fusion (paper
§3.1, ../shared/DESIGN.md §1), written from the paper and fourd's docs.

Widths ``w = cfg.widths`` (stem, down1..4, up1..4), ``D = cfg.d_model``,
strides 1, 2, 4, 8, 16 (stride index 0..4). State-dict names are fourd's
``lidar.*`` tensor names without the ``lidar.`` prefix (the parent model
holds this module as ``self.lidar``), plus optional ``{layer}.bn.*``
BatchNorm submodules (``bn=True``) that fourd folds into the layer.

Forward (layer names as fourd observes them, all rows x channels):

1. ``input.points`` ``[N, 8]``; point stem ``point_stem.fc1`` (8 -> w0,
   ReLU), ``point_stem.fc2`` (w0 -> w0, ReLU) = Z0;
2. ``p2v.s1`` (scatter-mean of Z0 into the stride-1 voxels), voxel stem
   ``stem.conv1``, ``stem.conv2`` (subm k3, ReLU);
3. point stage 1 on the stem output (stride 1), ``point1.p2v`` (stride 1)
   is the input of down1;
4. down stages ``s = 1..4``: ``down{s}.conv`` (k2 s2, w[s-1] -> w[s], ReLU)
   and two residual blocks ``res{r}``: ``relu(conv2(relu(conv1(x))) + x)``;
5. point stage 2 on down4's output (stride 16), ``point2.p2v`` (stride 16)
   is the input of up1;
6. up stages ``u = 1..4`` (strides 16->8, 8->4, 4->2, 2->1):
   ``up{u}.deconv`` (transposed k2 s2 over the down map, ReLU),
   ``up{u}.concat`` = ``[deconv, skip]`` (skip: down3, down2, down1, stem
   outputs), ``res1`` with a linear ``shortcut`` (concat -> w[4+u]), ``res2``,
   then the projection to D: ``v8``, ``v4``, ``v2``, ``v1`` (linear, no
   activation). Point stage 3 runs after up2 (stride 4; ``point3.p2v`` is
   the input of up3), point stage 4 after up4 (stride 1);
7. ``z`` (linear w8 -> D) of the fused stage-4 points.

Point stage ``k`` (``c_prev -> c``: (w0, w0), (w0, w4), (w4, w6), (w6, w8)):
``point{k}.v2p`` (trilinear at the stage's stride), ``point{k}.mlp``
(relu(linear(Z_{k-1}))), ``point{k}`` = their sum (SPVCNN), then the image
fusion ``fusion{k}``: the N+ points with a camera projection (the first
camera whose projection is valid) take ``MLP_fusion([Z+, bilinear(I4)])``
(fc1 split into ``fc1_point`` (bias) + ``fc1_image`` (no bias), ReLU; fc2
ReLU; fc3 linear), the N- others ``MLP_pseudo(Z-)`` (fc1, fc2 ReLU; fc3
linear); ``fusion{k}`` merges them back in point order. The N+ rows
(``fusion{k}.image``, ``fusion{k}.mlp_fusion.*``) are grouped by camera,
ascending point order within a camera; the N- rows (``mlp_pseudo.*``) are
in ascending point order.

Conventions taken from fourd where the paper / DESIGN.md leave them open
(``core/src/graph/lidar/{mod,weights,forward}.rs``): where the channel
width changes (the k2 s2 conv of a down stage, w[s-1] -> w[s]; the first
up residual block via its linear shortcut), which layers have a ReLU
(every conv, point_stem fc1/fc2, point{k}.mlp, fusion fc1/fc2, pseudo
fc1/fc2; not shortcut, fc3, v*, z), the residual added before the ReLU,
the skip concat order ``[deconv, skip]``, the point-stage strides
(1, 16, 4, 1) and widths, a point mlp at stage 1 too, V_i taken from the up
stage outputs (not the re-voxelised points), the fusion's camera choice
(first camera with a valid projection) and row grouping. Voxel order,
offsets and the trilinear / p2v arithmetic: see :mod:`fourd_torch.sparse`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional, Sequence

import torch
from torch import nn

from . import sparse as sp
from .projection import bilinear, project
from .record import NO_RECORD

N_STRIDES = 5
#: Stride index of the voxels point stage k = 1..4 reads (and re-voxelises into).
POINT_STAGE_STRIDE = (0, 4, 2, 0)
#: Stride indices with trilinear corner tables.
V2P_STRIDES = (0, 2, 4)
I4_STRIDE = 4


def point_stage_widths(w: Sequence[int]) -> list[tuple[int, int]]:
    return [(w[0], w[0]), (w[0], w[4]), (w[4], w[6]), (w[6], w[8])]


# -------------------------------------------------------------- geometry ----


@dataclass
class StrideGeometry:
    """The voxels of one stride."""

    stride: int  # 1, 2, 4, 8, 16
    voxel_size: float  # metres (f32 value: 0.1 * stride)
    coords: torch.Tensor  # [V, 3] int64, units of this stride's voxel edge
    centres: torch.Tensor  # [V, 3] f32, (c + 0.5) * voxel_size
    point_voxel: torch.Tensor  # [N] int64, each point's voxel (-1: none)
    subm3: sp.KernelMap  # submanifold k3 map
    index: sp.CoordIndex  # coordinate lookup

    @property
    def n_voxels(self) -> int:
        return int(self.coords.shape[0])


@dataclass
class LidarGeometry:
    """Everything the backbone and the decoder need about a clip's points:
    ``strides[i]`` (stride ``2^i``), ``down[i]`` (k2 s2 map from stride
    index ``i`` to ``i + 1``, whose ``up`` the transposed convs use) and the
    trilinear corners at the v2p strides (``corners[i]``, i in 0, 2, 4)."""

    n_points: int
    strides: list[StrideGeometry]
    down: list[sp.DownMap]
    corners: dict[int, sp.TrilinearCorners]

    def at(self, stride: int) -> StrideGeometry:
        """The geometry of stride 1, 2, 4, 8 or 16."""
        return self.strides[stride.bit_length() - 1]

    def n_voxels(self) -> list[int]:
        return [s.n_voxels for s in self.strides]


def build_geometry(xyz: torch.Tensor, cfg) -> LidarGeometry:
    """The clip geometry of points ``[N, 3]`` (scan t's frame, f32) as
    fourd's ``LidarGeometry::build``: stride 1 by :func:`sparse.voxelize` on
    ``[-max_range, max_range)^3``, strides 2..16 by :func:`sparse.downsample2`,
    each point's voxel by composing the parents."""
    xyz = xyz.detach().to(torch.float32)
    coords, pv = sp.voxelize(xyz, cfg.voxel_size, cfg.max_range)
    vs0 = torch.tensor(cfg.voxel_size, dtype=torch.float32)
    strides: list[StrideGeometry] = []
    downs: list[sp.DownMap] = []
    corners: dict[int, sp.TrilinearCorners] = {}
    for i in range(N_STRIDES):
        if i > 0:
            dm = sp.downsample2(coords)
            downs.append(dm)
            pv = torch.where(pv >= 0, dm.parent[pv.clamp(min=0)], pv) if dm.parent.numel() else pv
            coords = dm.coarse
        vs = float(vs0 * (1 << i))  # f32 product, as fourd
        index = sp.CoordIndex(coords)
        centres = (coords.to(torch.float32) + 0.5) * torch.tensor(vs, dtype=torch.float32)
        strides.append(
            StrideGeometry(1 << i, vs, coords, centres, pv, sp.subm3_map(coords, index), index)
        )
        if i in V2P_STRIDES:
            corners[i] = sp.trilinear_corners(xyz, vs, index)
    return LidarGeometry(int(xyz.shape[0]), strides, downs, corners)


# ---------------------------------------------------------------- layers ----


class Linear(nn.Module):
    """``x W^T + b`` with fourd's names (``weight [c_out, c_in]``, ``bias``)
    and an optional eval-mode BatchNorm (``bn``) after it."""

    def __init__(self, c_in: int, c_out: int, bias: bool = True, bn: bool = False):
        super().__init__()
        self.weight = nn.Parameter(torch.empty(c_out, c_in))
        self.bias = nn.Parameter(torch.empty(c_out)) if bias else None
        self.bn = nn.BatchNorm1d(c_out) if bn else None
        bound = (1.0 / c_in) ** 0.5 if c_in else 0.0
        nn.init.uniform_(self.weight, -bound, bound)
        if self.bias is not None:
            nn.init.uniform_(self.bias, -bound, bound)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = x @ self.weight.t()
        if self.bias is not None:
            y = y + self.bias
        if self.bn is not None:
            y = self.bn(y)
        return y


class PointStem(nn.Module):
    def __init__(self, c: int, bn: bool):
        super().__init__()
        self.fc1 = Linear(8, c, bn=bn)
        self.fc2 = Linear(c, c, bn=bn)


class Stem(nn.Module):
    def __init__(self, c: int, bn: bool):
        super().__init__()
        self.conv1 = sp.SparseConv(c, c, sp.SUBM3_VOLUME, bn=bn)
        self.conv2 = sp.SparseConv(c, c, sp.SUBM3_VOLUME, bn=bn)


class ResBlock(nn.Module):
    """``relu(conv2(relu(conv1(x))) + shortcut(x))``; the shortcut is the
    identity when ``c_in == c`` and a linear projection otherwise."""

    def __init__(self, c_in: int, c: int, bn: bool):
        super().__init__()
        self.conv1 = sp.SparseConv(c_in, c, sp.SUBM3_VOLUME, bn=bn)
        self.shortcut = Linear(c_in, c, bn=bn) if c_in != c else None
        self.conv2 = sp.SparseConv(c, c, sp.SUBM3_VOLUME, bn=bn)

    def forward(self, x, kmap, rec, prefix):
        t = torch.relu(self.conv1(x, kmap))
        rec(f"{prefix}.conv1", t)
        if self.shortcut is not None:
            s = self.shortcut(x)
            rec(f"{prefix}.shortcut", s)
        else:
            s = x
        y = torch.relu(self.conv2(t, kmap) + s)
        rec(f"{prefix}.conv2", y)
        return y


class DownStage(nn.Module):
    def __init__(self, c_in: int, c: int, bn: bool):
        super().__init__()
        self.conv = sp.SparseConv(c_in, c, sp.K2_VOLUME, bn=bn)
        self.res1 = ResBlock(c, c, bn)
        self.res2 = ResBlock(c, c, bn)


class UpStage(nn.Module):
    def __init__(self, c_in: int, c_skip: int, c: int, bn: bool):
        super().__init__()
        self.deconv = sp.SparseConv(c_in, c, sp.K2_VOLUME, bn=bn)
        self.res1 = ResBlock(c + c_skip, c, bn)
        self.res2 = ResBlock(c, c, bn)


class PointStage(nn.Module):
    """``point{k}``: the mlp of ``v2p + relu(mlp(Z_{k-1}))``."""

    def __init__(self, c_prev: int, c: int, bn: bool):
        super().__init__()
        self.mlp = Linear(c_prev, c, bn=bn)


class MlpFusion(nn.Module):
    """MLP_fusion with fc1 of ``[Z+, image]`` split into ``fc1_point`` and
    ``fc1_image`` (no bias): ``fc1([z, i]) = fc1_point(z) + fc1_image(i)``.
    fc1 has no BatchNorm: a BN after the sum could not be folded into the
    two halves by fourd's one-layer fold."""

    def __init__(self, c: int, d: int, bn: bool):
        super().__init__()
        self.fc1_point = Linear(c, c)
        self.fc1_image = Linear(d, c, bias=False)
        self.fc2 = Linear(c, c, bn=bn)
        self.fc3 = Linear(c, c)


class MlpPseudo(nn.Module):
    def __init__(self, c: int, bn: bool):
        super().__init__()
        self.fc1 = Linear(c, c, bn=bn)
        self.fc2 = Linear(c, c, bn=bn)
        self.fc3 = Linear(c, c)


class Fusion(nn.Module):
    def __init__(self, c: int, d: int, bn: bool):
        super().__init__()
        self.mlp_fusion = MlpFusion(c, d, bn)
        self.mlp_pseudo = MlpPseudo(c, bn)


# --------------------------------------------------------------- outputs ----


@dataclass
class PointPixels:
    """Each point's projection for the fusion: ``camera [N]`` (index into
    the cameras, -1 = none; the first camera with a valid projection),
    ``u``, ``v`` ``[N]`` image pixels (0 where none), and the fusion order:
    ``plus`` (N+ point rows grouped by camera, ascending within a camera),
    ``minus`` (N- point rows, ascending), ``counts`` (N+ per camera)."""

    camera: torch.Tensor
    u: torch.Tensor
    v: torch.Tensor
    plus: torch.Tensor
    minus: torch.Tensor
    counts: list[int]


@dataclass
class LidarFeatures:
    """What the backbone gives the decoder.

    - ``z`` ``[N, D]``: final point features Z (rows = the kept points of
      :func:`fourd_torch.points.prepare_points`, scan t first);
    - ``v8``, ``v4``, ``v2``, ``v1`` ``[N_s, D]``: voxel features per stride,
      rows in the order of ``geometry.at(s).coords``;
    - ``geometry``: :class:`LidarGeometry`; ``geometry.at(s).centres``
      ``[N_s, 3]`` are the voxel centres (metres) and
      ``geometry.at(s).point_voxel`` ``[N]`` the point -> voxel map (-1 only
      for points outside the grid, which prepare_points never keeps);
    - ``pixels``: :class:`PointPixels` (the fusion's projections).
    """

    z: torch.Tensor
    v8: torch.Tensor
    v4: torch.Tensor
    v2: torch.Tensor
    v1: torch.Tensor
    geometry: LidarGeometry
    pixels: PointPixels

    def voxels(self, stride: int) -> torch.Tensor:
        return {8: self.v8, 4: self.v4, 2: self.v2, 1: self.v1}[stride]


def point_pixels(xyz: torch.Tensor, cameras: Sequence) -> PointPixels:
    """Per point the first camera with a valid projection (fourd's engine)."""
    n = xyz.shape[0]
    cam = torch.full((n,), -1, dtype=torch.int64)
    u = torch.zeros(n, dtype=torch.float32)
    v = torch.zeros(n, dtype=torch.float32)
    for k, c in enumerate(cameras):
        valid, cu, cv = project(xyz, c)
        take = valid & (cam < 0)
        cam = torch.where(take, torch.full_like(cam, k), cam)
        u = torch.where(take, cu, u)
        v = torch.where(take, cv, v)
    key = torch.where(cam >= 0, cam, torch.full_like(cam, len(cameras)))
    order = torch.sort(key, stable=True).indices
    n_plus = int((cam >= 0).sum())
    counts = [int((cam == k).sum()) for k in range(len(cameras))]
    return PointPixels(cam, u, v, order[:n_plus], order[n_plus:], counts)


# -------------------------------------------------------------- backbone ----


class LidarBackbone(nn.Module):
    """The LiDAR backbone (see the module doc). ``bn=True`` adds eval-mode
    BatchNorm submodules after the convs / linears that are followed by a
    ReLU (or a residual + ReLU), as SPVCNN; fourd folds them."""

    def __init__(self, cfg, bn: bool = False):
        super().__init__()
        w = list(cfg.widths)
        if len(w) != 9:
            raise ValueError(f"expected 9 widths, got {len(w)}")
        d = cfg.d_model
        self.cfg = cfg
        self.widths, self.d_model = w, d
        self.point_stem = PointStem(w[0], bn)
        self.stem = Stem(w[0], bn)
        pw = point_stage_widths(w)
        for k in range(1, 5):
            setattr(self, f"point{k}", PointStage(pw[k - 1][0], pw[k - 1][1], bn))
            setattr(self, f"fusion{k}", Fusion(pw[k - 1][1], d, bn))
        for s in range(1, 5):
            setattr(self, f"down{s}", DownStage(w[s - 1], w[s], bn))
        for u in range(1, 5):
            setattr(self, f"up{u}", UpStage(w[3 + u], w[4 - u], w[4 + u], bn))
        self.v8 = Linear(w[5], d)
        self.v4 = Linear(w[6], d)
        self.v2 = Linear(w[7], d)
        self.v1 = Linear(w[8], d)
        self.z = Linear(w[8], d)

    # -- pieces --------------------------------------------------------------

    def _fusion(self, k: int, z: torch.Tensor, px: PointPixels, maps, rec) -> torch.Tensor:
        f: Fusion = getattr(self, f"fusion{k}")
        pre = f"lidar.fusion{k}"
        n, c = z.shape
        d = self.d_model
        zp = z.index_select(0, px.plus)
        imgs = []
        for ci, cnt in enumerate(px.counts):
            if cnt == 0:
                continue
            rows = px.plus[px.camera[px.plus] == ci]
            imgs.append(bilinear(maps[ci], px.u[rows], px.v[rows], I4_STRIDE))
        img = torch.cat(imgs) if imgs else z.new_zeros((0, d))
        rec(f"{pre}.image", img)
        mf = f.mlp_fusion
        h = mf.fc1_point(zp)
        rec(f"{pre}.mlp_fusion.fc1_point", h)
        t = torch.relu(h + mf.fc1_image(img))
        rec(f"{pre}.mlp_fusion.fc1_image", t)
        t = torch.relu(mf.fc2(t))
        rec(f"{pre}.mlp_fusion.fc2", t)
        yp = mf.fc3(t)
        rec(f"{pre}.mlp_fusion.fc3", yp)
        mp = f.mlp_pseudo
        zm = z.index_select(0, px.minus)
        t = torch.relu(mp.fc1(zm))
        rec(f"{pre}.mlp_pseudo.fc1", t)
        t = torch.relu(mp.fc2(t))
        rec(f"{pre}.mlp_pseudo.fc2", t)
        ym = mp.fc3(t)
        rec(f"{pre}.mlp_pseudo.fc3", ym)
        out = z.new_zeros((n, c)).index_copy(0, px.plus, yp).index_copy(0, px.minus, ym)
        rec(pre, out)
        return out

    def _point_stage(self, k, geom: LidarGeometry, vox, z_prev, px, maps, rec) -> torch.Tensor:
        ps: PointStage = getattr(self, f"point{k}")
        si = POINT_STAGE_STRIDE[k - 1]
        v = sp.trilinear(geom.corners[si], vox)
        rec(f"lidar.point{k}.v2p", v)
        m = torch.relu(ps.mlp(z_prev))
        rec(f"lidar.point{k}.mlp", m)
        zk = v + m
        rec(f"lidar.point{k}", zk)
        return self._fusion(k, zk, px, maps, rec)

    def _revoxelise(self, k, geom: LidarGeometry, z, rec) -> torch.Tensor:
        sg = geom.strides[POINT_STAGE_STRIDE[k - 1]]
        x = sp.scatter_mean(z, sg.point_voxel, sg.n_voxels)
        rec(f"lidar.point{k}.p2v", x)
        return x

    def _down(self, s, geom: LidarGeometry, x, rec) -> torch.Tensor:
        st: DownStage = getattr(self, f"down{s}")
        pre = f"lidar.down{s}"
        x = torch.relu(st.conv(x, geom.down[s - 1].down))
        rec(f"{pre}.conv", x)
        sub = geom.strides[s].subm3
        x = st.res1(x, sub, rec, f"{pre}.res1")
        return st.res2(x, sub, rec, f"{pre}.res2")

    def _up(self, u, geom: LidarGeometry, x, skip, rec) -> tuple[torch.Tensor, torch.Tensor]:
        st: UpStage = getattr(self, f"up{u}")
        pre = f"lidar.up{u}"
        fine = 4 - u
        y = torch.relu(st.deconv(x, geom.down[fine].up))
        rec(f"{pre}.deconv", y)
        cat = torch.cat([y, skip], dim=1)
        rec(f"{pre}.concat", cat)
        sub = geom.strides[fine].subm3
        y = st.res1(cat, sub, rec, f"{pre}.res1")
        y = st.res2(y, sub, rec, f"{pre}.res2")
        name = ("v8", "v4", "v2", "v1")[u - 1]
        head = getattr(self, name)(y)
        rec(f"lidar.{name}", head)
        return y, head

    # -- forward -------------------------------------------------------------

    def forward(
        self,
        points8: torch.Tensor,
        geometry: Optional[LidarGeometry] = None,
        image_maps_i4: Optional[Sequence[torch.Tensor]] = None,
        cameras: Sequence = (),
        rec=NO_RECORD,
    ) -> LidarFeatures:
        """Runs the backbone on the 8-D points ``[N, 8]`` (from
        :func:`fourd_torch.points.prepare_points`; ``input.points`` is
        recorded here). ``geometry`` defaults to
        ``build_geometry(points8[:, :3], cfg)``; ``cameras`` are the clip's
        cameras (intrinsic, lidar_to_camera, width, height) and
        ``image_maps_i4`` their I4 maps ``[h4, w4, D]`` (default: each
        camera's ``.i4``)."""
        cfg = self.cfg
        if points8.dim() != 2 or points8.shape[1] != 8:
            raise ValueError(f"points8 must be [N, 8], got {tuple(points8.shape)}")
        xyz = points8[:, :3].detach()
        geom = geometry if geometry is not None else build_geometry(xyz, cfg)
        if geom.n_points != points8.shape[0]:
            raise ValueError("geometry was built for another point set")
        cameras = list(cameras)
        maps = list(image_maps_i4) if image_maps_i4 is not None else [c.i4 for c in cameras]
        if len(maps) != len(cameras):
            raise ValueError(f"{len(maps)} I4 maps for {len(cameras)} cameras")
        for m in maps:
            if m.dim() != 3 or m.shape[2] != self.d_model:
                raise ValueError(f"I4 map must be [h, w, {self.d_model}], got {tuple(m.shape)}")
        px = point_pixels(xyz, cameras)
        rec("input.points", points8)

        h = torch.relu(self.point_stem.fc1(points8))
        rec("lidar.point_stem.fc1", h)
        z = torch.relu(self.point_stem.fc2(h))
        rec("lidar.point_stem.fc2", z)
        g0 = geom.strides[0]
        x = sp.scatter_mean(z, g0.point_voxel, g0.n_voxels)
        rec("lidar.p2v.s1", x)
        x = torch.relu(self.stem.conv1(x, g0.subm3))
        rec("lidar.stem.conv1", x)
        s0 = torch.relu(self.stem.conv2(x, g0.subm3))
        rec("lidar.stem.conv2", s0)

        z = self._point_stage(1, geom, s0, z, px, maps, rec)
        x = self._revoxelise(1, geom, z, rec)
        skips = [s0]
        for s in range(1, 5):
            x = self._down(s, geom, x, rec)
            skips.append(x)
        z = self._point_stage(2, geom, x, z, px, maps, rec)
        x = self._revoxelise(2, geom, z, rec)
        heads = {}
        for u in range(1, 5):
            x, heads[u] = self._up(u, geom, x, skips[4 - u], rec)
            if u == 2:
                z = self._point_stage(3, geom, x, z, px, maps, rec)
                x = self._revoxelise(3, geom, z, rec)
        z = self._point_stage(4, geom, x, z, px, maps, rec)
        out = self.z(z)
        rec("lidar.z", out)
        return LidarFeatures(out, heads[1], heads[2], heads[3], heads[4], geom, px)
