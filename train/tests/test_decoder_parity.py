"""fourd's f32 decoder / panoptic / tracking (``fourd trace`` files) vs
fourd_torch's PanopticDecoder, panoptic inference, TAM and Tracker.

Traces are read from ``$FOURD_TRACES`` (default ``/work/traces``) once
``READY`` exists (train/CONTRACT.md): ``{config}_seeded.safetensors`` holds
fourd-format weights, ``{config}_{source}.safetensors`` the inputs, every
observed layer ``s{i}.layer.{name}`` and the outputs ``s{i}.out.*``.

Three checks per trace, each on its own so a disagreement is located:

A. **decoder**: the trace's own ``lidar.z``, ``lidar.v{8,4,2,1}``,
   ``image.i4`` / ``image.i8`` (camera k: suffix ``#k``) and the voxel
   geometry rebuilt from ``input.points`` go into PanopticDecoder; every
   ``decoder.*`` layer is compared (relative RMS ``||ours - fourd|| / ||fourd||``).
B. **panoptic + tracking, isolated**: fourd's own final queries
   (``decoder.block3.norm6``), mask and class logits go into panoptic
   inference and the Tracker (state carried over the trace's steps); every
   ``tam.*`` layer and the per-point outputs ``out.class`` /
   ``out.track_id`` / ``out.confidence`` are compared. Same inputs, so the
   class / id outputs must agree exactly except at near-ties.
C. **end to end from the LiDAR outputs**: our decoder's logits through our
   panoptic inference and Tracker; agreement fractions of class and id.

**Near-ties** (counted separately, not as disagreements): a kept point whose
two best products ``score_q * sigmoid(Mp)`` are within a relative 1e-5 of
each other, or whose winning query (on either side) is a near-tie query: a
query whose score is within a relative 1e-5 of the threshold or whose two
best class logits are within 1e-5 (relative to max(1, |logit|)). Near-ties
are computed from our float64 evaluation of the logits used in that check.

Run as a script for the tables::

    PYTHONPATH=train python train/tests/test_decoder_parity.py [TRACE_DIR]
"""

from __future__ import annotations

import json
import math
import os
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional

import numpy as np
import pytest
import torch
from safetensors import safe_open
from safetensors.torch import load_file

from fourd_torch.clip import Camera
from fourd_torch.config import Config
from fourd_torch.decoder import BLOCK_STRIDES, DecoderLidar, PanopticDecoder, voxel_centres
from fourd_torch.panoptic import (
    QueryInference,
    near_tie_points,
    panoptic_points,
    panoptic_queries,
    point_instances,
)
from fourd_torch.record import Recorder
from fourd_torch.tam import TAM
from fourd_torch.track import Tracker

torch.set_num_threads(2)

try:  # projection.py is another developer's; until it lands, the tests' stand-in
    from fourd_torch import projection as _projection  # noqa: F401
except ImportError:
    import fourd_torch
    from test_decoder import _standin_projection

    fourd_torch.projection = sys.modules["fourd_torch.projection"] = _standin_projection()

TRACES = Path(os.environ.get("FOURD_TRACES", "/work/traces"))
# f32 summation-order noise through the decoder; a wrong convention gives 1e-2 .. 1.
REL_TOL = 1e-4
NEAR_TIE = 1e-5


# ---------------------------------------------------------------------------
# Reusable trace access and comparison
# ---------------------------------------------------------------------------


def rel_rms(a: torch.Tensor, b: torch.Tensor) -> float:
    """``||a - b|| / ||b||`` in f64 (0 when both are 0 or empty)."""
    a, b = a.double(), b.double()
    nb, nd = b.norm().item(), (a - b).norm().item()
    return nd / nb if nb > 0 else (0.0 if nd == 0 else float("inf"))


@dataclass
class LayerDiff:
    step: int
    name: str
    shape: tuple
    rel: float
    max_abs: float
    note: str = ""


class Trace:
    """One ``fourd trace`` file: ``cfg``, ``info`` (the ``fourd.trace`` JSON),
    ``tensors``; ``layer(i, name)``, ``layers(i)``, ``has(i, key)``."""

    def __init__(self, path: Path):
        self.path = Path(path)
        with safe_open(str(path), "pt") as f:
            meta = f.metadata() or {}
        self.info = json.loads(meta["fourd.trace"])
        self.cfg = Config.from_dict(json.loads(meta["fourd.config"]))
        self.tensors = load_file(str(path))
        self.steps = int(self.info["steps"])
        self.score_threshold = float(self.info.get("score_threshold", self.cfg.score_threshold))

    def has(self, i: int, key: str) -> bool:
        return f"s{i}.{key}" in self.tensors

    def get(self, i: int, key: str) -> torch.Tensor:
        return self.tensors[f"s{i}.{key}"]

    def layer(self, i: int, name: str) -> torch.Tensor:
        return self.tensors[f"s{i}.layer.{name}"]

    def layers(self, i: int, prefix: str = "") -> dict[str, torch.Tensor]:
        p = f"s{i}.layer."
        return {k[len(p):]: v for k, v in self.tensors.items() if k.startswith(p + prefix)}

    def observed(self, i: int) -> list[str]:
        return list(self.info["layers"][i])

    def n_cameras(self, i: int) -> int:
        cams = self.info.get("cameras")
        if cams is not None:
            return int(cams[i])
        k = 0
        while self.has(i, f"camera{k}.intrinsic"):
            k += 1
        return k


def compare_recorded(
    step: int, ours: Recorder, theirs: dict[str, torch.Tensor], prefix: str
) -> list[LayerDiff]:
    """Every fourd layer under ``prefix`` against ours (missing / extra /
    mis-shaped layers are reported with rel = inf)."""
    out = []
    names = [n for n in theirs if n.startswith(prefix)]
    for n in names:
        b = theirs[n]
        if n not in ours.layers:
            out.append(LayerDiff(step, n, tuple(b.shape), math.inf, math.inf, "missing in ours"))
            continue
        a = ours.layers[n]
        if tuple(a.shape) != tuple(b.shape):
            if a.numel() == b.numel():
                a = a.reshape(b.shape)
                note = f"reshaped from {tuple(ours.layers[n].shape)}"
            else:
                out.append(LayerDiff(step, n, tuple(b.shape), math.inf, math.inf, f"ours {tuple(a.shape)}"))
                continue
        else:
            note = ""
        ma = (a.double() - b.double()).abs().max().item() if b.numel() else 0.0
        out.append(LayerDiff(step, n, tuple(b.shape), rel_rms(a, b), ma, note))
    for n in ours.order:
        if n.startswith(prefix) and n not in theirs:
            out.append(LayerDiff(step, n, tuple(ours.layers[n].shape), math.inf, math.inf, "not in the trace"))
    return out


def load_weights(cfg_name: str) -> Optional[dict[str, torch.Tensor]]:
    p = TRACES / f"{cfg_name}_seeded.safetensors"
    return load_file(str(p)) if p.exists() else None


def sub_state(weights: dict[str, torch.Tensor], prefix: str) -> dict[str, torch.Tensor]:
    return {k[len(prefix):]: v for k, v in weights.items() if k.startswith(prefix)}


def build_decoder(cfg: Config, weights: dict[str, torch.Tensor]) -> PanopticDecoder:
    dec = PanopticDecoder(cfg)
    sd = sub_state(weights, "decoder.")
    res = dec.load_state_dict(sd, strict=False)
    missing = [k for k in res.missing_keys if not k.startswith("posenc.")]
    if missing or res.unexpected_keys:
        raise KeyError(f"decoder weights: missing {missing}, unexpected {res.unexpected_keys}")
    return dec.eval()


def build_tam(cfg: Config, weights: dict[str, torch.Tensor]) -> TAM:
    tam = TAM(cfg)
    tam.load_state_dict(sub_state(weights, "tam."))
    return tam.eval()


# ---------------------------------------------------------------------------
# The clip's points and geometry, rebuilt from the trace's inputs
# ---------------------------------------------------------------------------


@dataclass
class Points:
    xyz: torch.Tensor  # [N, 3] f32, frame t (kept points, scan t first)
    world: torch.Tensor  # [N, 3] f32
    src: torch.Tensor  # [N] input index (scan t's points first)
    n_current: int  # kept points of scan t
    n_input: tuple[int, int]  # input points of scan t, scan t-1


def _rigid_inverse(m: np.ndarray) -> np.ndarray:
    r = np.eye(4)
    r[:3, :3] = m[:3, :3].T
    r[:3, 3] = -m[:3, :3].T @ m[:3, 3]
    return r


def prepare_points(tr: Trace, i: int, cfg: Config) -> Points:
    """fourd's clip point preparation (engine/points.rs) as far as the
    decoder and tracker need it: NaN drop, scan t-1 into frame t, strict
    range filter, world positions, input indices. (The pose is taken as the
    f32 matrix the engine's Clip holds.)"""
    pose_t = tr.get(i, "current.pose").to(torch.float32).double().numpy()
    scans = [(tr.get(i, "current.points"), np.eye(4), pose_t)]
    if tr.has(i, "previous.points"):
        pose_p = tr.get(i, "previous.pose").to(torch.float32).double().numpy()
        scans.append((tr.get(i, "previous.points"), _rigid_inverse(pose_t) @ pose_p, pose_p))
    r2 = float(np.float32(cfg.max_range)) ** 2
    xyz, world, src, counts = [], [], [], []
    base = 0
    for pts, to_t, to_w in scans:
        p = pts.to(torch.float32).numpy()
        fin = np.isfinite(p).all(axis=1)
        h = np.concatenate([p[:, :3].astype(np.float64), np.ones((len(p), 1))], axis=1)
        q = (h @ to_t[:3].T).astype(np.float32)
        w = (h @ to_w[:3].T).astype(np.float32)
        d2 = (q.astype(np.float64) ** 2).sum(axis=1)
        keep = fin & np.isfinite(q).all(axis=1) & (d2 < r2)
        idx = np.nonzero(keep)[0]
        xyz.append(q[idx])
        world.append(w[idx])
        src.append(idx + base)
        counts.append(len(idx))
        base += len(p)
    n_prev_in = len(scans[1][0]) if len(scans) > 1 else 0
    return Points(
        torch.from_numpy(np.concatenate(xyz)),
        torch.from_numpy(np.concatenate(world)),
        torch.from_numpy(np.concatenate(src)).to(torch.int64),
        counts[0],
        (len(scans[0][0]), n_prev_in),
    )


def _first_seen_unique(keys: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(unique rows in first-seen order, index of each row's unique)."""
    uniq, first, inv = np.unique(keys, axis=0, return_index=True, return_inverse=True)
    order = np.argsort(first, kind="stable")
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    return uniq[order], rank[inv.reshape(-1)]


def decoder_geometry(xyz: torch.Tensor, cfg: Config):
    """Per stride 1, 2, 4, 8: voxel centres and point -> voxel, as fourd's
    LidarGeometry (floor(p / vs) in f32, first-seen order; coarser strides
    floor(c / 2) in first-seen order of the finer voxels)."""
    vs = np.float32(cfg.voxel_size)
    c = np.floor(xyz.numpy().astype(np.float32) / vs).astype(np.int64)
    lim = np.floor(np.float32(cfg.max_range) / vs)
    inside = ((c >= -lim) & (c < lim)).all(axis=1)
    if not inside.all():
        raise ValueError("a kept point is outside the voxel grid")
    coords, pv = _first_seen_unique(c)
    centres, point_voxel = {}, {}
    for k in range(4):
        s = 1 << k
        if k:
            coarse, parent = _first_seen_unique(np.floor_divide(coords, 2))
            pv = parent[pv]
            coords = coarse
        centres[s] = voxel_centres(torch.from_numpy(coords), s, cfg.voxel_size)
        point_voxel[s] = torch.from_numpy(pv).to(torch.int64)
    return centres, point_voxel


def trace_cameras(tr: Trace, i: int) -> tuple[list[Camera], list[tuple[torch.Tensor, torch.Tensor]]]:
    cams, maps = [], []
    w, h = tr.cfg.capacities.max_image
    for k in range(tr.n_cameras(i)):
        if tr.has(i, f"camera{k}.rgb"):
            h, w = tr.get(i, f"camera{k}.rgb").shape[:2]
        cams.append(Camera(tr.get(i, f"camera{k}.intrinsic").float(), tr.get(i, f"camera{k}.lidar_to_camera").float(),
                           int(w), int(h)))
        sfx = "" if k == 0 else f"#{k}"
        i4, i8 = tr.layer(i, "image.i4" + sfx), tr.layer(i, "image.i8" + sfx)
        if i4.dim() == 4:  # [1, h, w, D]
            i4, i8 = i4[0], i8[0]
        maps.append((i4.float(), i8.float()))
    return cams, maps


def trace_lidar(tr: Trace, i: int, pts: Points) -> DecoderLidar:
    xyz_fourd = tr.layer(i, "input.points")[:, :3]
    centres, pv = decoder_geometry(xyz_fourd, tr.cfg)
    vox = {s: tr.layer(i, f"lidar.v{s}") for s in BLOCK_STRIDES}
    return DecoderLidar(z=tr.layer(i, "lidar.z"), voxels=vox, centres=centres, point_voxel=pv)


# ---------------------------------------------------------------------------
# Panoptic + tracking over a trace's steps
# ---------------------------------------------------------------------------


@dataclass
class OutputAgreement:
    points: int = 0  # input points compared
    near_tie: int = 0
    class_agree: int = 0
    class_agree_decided: int = 0  # among non-near-tie points
    decided: int = 0
    id_agree: int = 0
    id_agree_decided: int = 0
    conf_rel: float = 0.0  # worst relative RMS of the confidences
    disagreements: list = field(default_factory=list)  # (step, input index, ours, fourd) for decided points

    def add(self, other: "OutputAgreement") -> None:
        for f in ("points", "near_tie", "class_agree", "class_agree_decided", "decided", "id_agree", "id_agree_decided"):
            setattr(self, f, getattr(self, f) + getattr(other, f))
        self.conf_rel = max(self.conf_rel, other.conf_rel)
        self.disagreements += other.disagreements


def near_tie_queries(class_logits: torch.Tensor, threshold: float, rel: float = NEAR_TIE) -> torch.Tensor:
    """[T] bool: the two best class logits (no-object included) within
    ``rel`` (relative to max(1, |best|)), or the best probability within
    ``rel`` of the threshold."""
    lg = class_logits.double()
    top2 = torch.topk(lg, 2, dim=1).values
    close_class = (top2[:, 0] - top2[:, 1]) <= rel * top2[:, 0].abs().clamp(min=1.0)
    sc = torch.softmax(lg, dim=1).max(dim=1).values
    close_thr = (sc - threshold).abs() <= rel * max(abs(threshold), 1e-30)
    return close_class | close_thr


def run_outputs(
    tr: Trace,
    i: int,
    pts: Points,
    tam: TAM,
    tracker: Tracker,
    queries: torch.Tensor,
    mask_logits: torch.Tensor,
    class_logits: torch.Tensor,
    rec: Recorder,
) -> tuple[OutputAgreement, dict]:
    """Our panoptic inference + tracking of one step; compared with the
    trace's ``out.*``."""
    cfg = tr.cfg
    qi = panoptic_queries(class_logits, tr.score_threshold)
    pi = panoptic_points(mask_logits, qi)
    prev_index = None
    prev_len = None
    if tr.has(i, "previous.points"):
        prev_len = pts.n_input[1]
        prev_index = pts.src[pts.n_current:] - pts.n_input[0]
    st = tracker.step(tam, queries, qi.query_class, pi.point_query, pts.n_current, pts.world, prev_index, prev_len, rec)
    inst = point_instances(pi.point_query, qi.query_class, st.query_track_id, cfg.num_things)
    tracker.remember(inst[: pts.n_current], pts.n_input[0], pts.src[: pts.n_current])
    total = pts.n_input[0] + pts.n_input[1]
    cls = torch.full((total,), -1, dtype=torch.int64)
    ids = torch.zeros(total, dtype=torch.int64)
    conf = torch.zeros(total, dtype=torch.float32)
    cls[pts.src] = pi.point_class
    ids[pts.src] = inst
    conf[pts.src] = pi.confidence
    # near-ties, per input point
    tie = near_tie_points(pi.products, NEAR_TIE)
    ntq = near_tie_queries(class_logits, tr.score_threshold)
    if ntq.any():
        # A near-tie query (kept or not) whose product, at its unthresholded
        # score, comes within NEAR_TIE of the point's best: either side may
        # have given the point to it.
        lg = class_logits.double()
        alt_score = torch.softmax(lg, dim=1)[:, :-1].max(dim=1).values
        alt = alt_score[ntq][None, :] * torch.sigmoid(mask_logits.double()[:, ntq])
        best = pi.products.max(dim=1).values if pi.products.shape[1] else torch.zeros(len(alt))
        tie = tie | (alt >= (1 - NEAR_TIE) * best[:, None]).any(dim=1)
    near = torch.zeros(total, dtype=torch.bool)
    near[pts.src] = tie
    f_cls = tr.get(i, "out.class").to(torch.int64)
    f_ids = tr.get(i, "out.track_id").to(torch.int64)
    f_conf = tr.get(i, "out.confidence").float()
    ag = OutputAgreement(points=total)
    ag.near_tie = int(near.sum())
    ag.class_agree = int((cls == f_cls).sum())
    ag.id_agree = int((ids == f_ids).sum())
    dec = ~near
    ag.decided = int(dec.sum())
    ag.class_agree_decided = int(((cls == f_cls) & dec).sum())
    ag.id_agree_decided = int(((ids == f_ids) & dec).sum())
    ag.conf_rel = rel_rms(conf, f_conf)
    bad = torch.nonzero(dec & ((cls != f_cls) | (ids != f_ids))).flatten()
    ag.disagreements = [(i, int(p), (int(cls[p]), int(ids[p])), (int(f_cls[p]), int(f_ids[p]))) for p in bad[:20]]
    info = {"summary": st.summary, "kept_queries": int((qi.query_class >= 0).sum()),
            "tracklets": len(st.tracklets.query_index), "class": cls, "track_id": ids, "confidence": conf}
    return ag, info


# ---------------------------------------------------------------------------
# The three checks
# ---------------------------------------------------------------------------


@dataclass
class TraceReport:
    name: str
    decoder: list[LayerDiff] = field(default_factory=list)
    tam: list[LayerDiff] = field(default_factory=list)
    isolated: OutputAgreement = field(default_factory=OutputAgreement)
    end_to_end: OutputAgreement = field(default_factory=OutputAgreement)
    notes: list[str] = field(default_factory=list)


def check_trace(path: Path, weights: dict[str, torch.Tensor], end_to_end: bool = True) -> TraceReport:
    tr = Trace(path)
    cfg = tr.cfg
    rep = TraceReport(path.stem)
    dec = build_decoder(cfg, weights)
    if not any(k.startswith("decoder.posenc.") for k in weights):
        rep.notes.append("weights have no decoder.posenc.*: default frequencies used")
    tam = build_tam(cfg, weights)
    tr_iso, tr_e2e = Tracker(cfg), Tracker(cfg)
    for i in range(tr.steps):
        if i > 0 and not tr.has(i, "previous.points"):
            tr_iso.reset()
            tr_e2e.reset()
        pts = prepare_points(tr, i, cfg)
        xyz_fourd = tr.layer(i, "input.points")[:, :3]
        if xyz_fourd.shape != pts.xyz.shape or not torch.equal(xyz_fourd, pts.xyz):
            d = (xyz_fourd - pts.xyz).abs().max().item() if xyz_fourd.shape == pts.xyz.shape else float("inf")
            rep.notes.append(f"s{i}: rebuilt xyz differs from input.points (max {d:g})")
        lid = trace_lidar(tr, i, pts)
        cams, maps = trace_cameras(tr, i)
        # A: decoder
        rec = Recorder()
        with torch.no_grad():
            out = dec(lid, maps, cams, rec)
        theirs = tr.layers(i)
        rep.decoder += compare_recorded(i, rec, theirs, "decoder.")
        # B: panoptic + tracking on fourd's own decoder outputs
        rec_b = Recorder()
        ag, info = run_outputs(
            tr, i, pts, tam, tr_iso,
            tr.layer(i, "decoder.block3.norm6"), tr.layer(i, "decoder.head4.mask_logits"),
            tr.layer(i, "decoder.head4.class_logits"), rec_b,
        )
        rep.isolated.add(ag)
        rep.tam += compare_recorded(i, rec_b, theirs, "tam.")
        rep.notes.append(f"s{i}: N={pts.xyz.shape[0]} cams={len(cams)} kept queries={info['kept_queries']} "
                         f"tracklets={info['tracklets']} {info['summary']}")
        # C: end to end from our decoder
        if end_to_end:
            ag_c, _ = run_outputs(tr, i, pts, tam, tr_e2e, out.queries, out.mask_logits, out.class_logits, Recorder(False))
            rep.end_to_end.add(ag_c)
    return rep


def trace_files() -> list[Path]:
    if not (TRACES / "READY").exists():
        return []
    return sorted(p for p in TRACES.glob("*.safetensors") if not p.stem.endswith("_seeded"))


def _weights_for(path: Path) -> Optional[dict]:
    return load_weights(path.stem.split("_")[0])


ready = pytest.mark.skipif(not (TRACES / "READY").exists(), reason=f"no fourd traces in {TRACES} (READY missing)")


def worst(diffs: list[LayerDiff], k: int = 5) -> list[LayerDiff]:
    return sorted(diffs, key=lambda d: -d.rel)[:k]


_CACHE: dict[str, TraceReport] = {}


def _report(path: Path) -> TraceReport:
    if path.stem not in _CACHE:
        w = _weights_for(path)
        if w is None:
            pytest.skip(f"no weights for {path.name}")
        _CACHE[path.stem] = check_trace(path, w)
    return _CACHE[path.stem]


@ready
@pytest.mark.parametrize("path", trace_files(), ids=lambda p: p.stem)
def test_decoder_layers(path):
    rep = _report(path)
    bad = [d for d in rep.decoder if not d.rel <= REL_TOL]
    assert rep.decoder and not bad, "\n".join(f"s{d.step} {d.name} {d.shape} rel {d.rel:.3g} {d.note}" for d in worst(bad, 20))


@ready
@pytest.mark.parametrize("path", trace_files(), ids=lambda p: p.stem)
def test_tam_layers_and_outputs(path):
    rep = _report(path)
    bad = [d for d in rep.tam if not d.rel <= REL_TOL]
    assert not bad, "\n".join(f"s{d.step} {d.name} rel {d.rel:.3g} {d.note}" for d in worst(bad, 20))
    iso = rep.isolated
    assert iso.class_agree_decided == iso.decided, iso.disagreements
    assert iso.id_agree_decided == iso.decided, iso.disagreements


def main(argv: list[str]) -> None:
    global TRACES
    if argv:
        TRACES = Path(argv[0])
    files = trace_files()
    if not files:
        print(f"no traces in {TRACES}")
        return
    for p in files:
        w = _weights_for(p)
        if w is None:
            print(f"{p.name}: no weights")
            continue
        rep = check_trace(p, w)
        print(f"== {rep.name}")
        for n in rep.notes:
            print("  ", n)
        print(f"  decoder layers: {len(rep.decoder)}, worst:")
        for d in worst(rep.decoder):
            print(f"    s{d.step} {d.name:42s} {str(d.shape):14s} rel {d.rel:.3e} max|d| {d.max_abs:.3e} {d.note}")
        print(f"  tam layers: {len(rep.tam)}, worst:")
        for d in worst(rep.tam, 3):
            print(f"    s{d.step} {d.name:42s} {str(d.shape):14s} rel {d.rel:.3e} {d.note}")
        for label, ag in (("isolated", rep.isolated), ("end-to-end", rep.end_to_end)):
            if ag.points:
                print(f"  {label}: points {ag.points}, near-ties {ag.near_tie}; class {ag.class_agree / ag.points:.6f} "
                      f"(decided {ag.class_agree_decided}/{ag.decided}); id {ag.id_agree / ag.points:.6f} "
                      f"(decided {ag.id_agree_decided}/{ag.decided}); confidence rel {ag.conf_rel:.2e}")
                for d in ag.disagreements[:5]:
                    print("     disagreement (step, input, ours (class, id), fourd):", d)


if __name__ == "__main__":
    main(sys.argv[1:])
