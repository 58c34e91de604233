"""Stage 2 (paper §3.4): TAM pairs from two clips ``g`` frames apart.

With the rest of the network frozen, each clip's tracklets are its final
queries Hungarian-matched to ground-truth thing instances (so every
tracklet has a known identity, even early in training); a tracklet's points
are those whose panoptic argmax (``score * sigmoid(mask)``, as inference)
picks its query, its centroid the mean world position of its scan-t points
(all its points when none are on scan t; the ground-truth mask when it owns
none), as ``track.make_tracklets``. Every (tracklet of the earlier clip,
tracklet of the later clip) pair becomes a TAM row
``[enc(c_a), enc(c_b), q_a, q_b, enc(g), IoU]``; the IoU is the mask IoU on
the shared scan when ``g == 1`` (the earlier clip's scan t is the later
clip's scan t-1, as the engine's), 0 otherwise. Label: same instance.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from .losses import Segments, hungarian, match_cost
from .panoptic import panoptic_points, panoptic_queries
from .tam import pair_features


@dataclass
class ClipTracklets:
    inst: torch.Tensor  # [n] GT instance id
    queries: torch.Tensor  # [n, D]
    centroids: torch.Tensor  # [n, 3] world
    points_cur: list[torch.Tensor]  # per tracklet: input indices (scan t) of its points
    points_prev: list[torch.Tensor]  # per tracklet: input indices into scan t-1


def clip_tracklets(out, seg: Segments, num_things: int, score_threshold: float, n_cur_in: int) -> ClipTracklets:
    """Tracklets of one clip (``out``: a no-grad ``TrainOutput``)."""
    cl, ml = out.class_logits[-1], out.mask_logits[-1]
    thing = seg.cls < num_things
    m = ml[seg.valid].t()
    tgt = seg.masks[:, seg.valid].to(m.dtype)
    qi, si = hungarian(match_cost(cl, m, seg.cls, tgt))
    keep = thing[si]
    qi, si = qi[keep], si[keep]
    qinf = panoptic_queries(cl, score_threshold)
    # matched queries compete for points even when inference would drop them
    qinf.query_class[qi] = seg.cls[si]
    prob = cl.detach().softmax(-1).to(torch.float64)
    qinf.query_score[qi] = prob[qi, seg.cls[si]]
    pq = panoptic_points(ml, qinf).point_query
    prep = out.prep
    on_cur = prep.scan == 0
    world = prep.world.to(torch.float64)
    cents, cur_pts, prev_pts = [], [], []
    for q, s in zip(qi.tolist(), si.tolist()):
        own = pq == q
        sel = own & on_cur
        if not sel.any():
            sel = own if own.any() else seg.masks[s]
        cents.append(world[sel].mean(0).to(torch.float32))
        cur_pts.append(prep.src[own & on_cur])
        prev_pts.append(prep.src[own & ~on_cur] - n_cur_in)
    d = out.queries.shape[1]
    return ClipTracklets(
        seg.inst[si],
        out.queries.detach()[qi] if len(qi) else torch.zeros(0, d),
        torch.stack(cents) if cents else torch.zeros(0, 3),
        cur_pts,
        prev_pts,
    )


def _iou(a: torch.Tensor, b: torch.Tensor) -> float:
    if a.numel() == 0 and b.numel() == 0:
        return 0.0
    inter = int(torch.isin(a, b).sum())
    return inter / (a.numel() + b.numel() - inter)


def shared_scan_iou(early: ClipTracklets, late: ClipTracklets) -> torch.Tensor:
    """[na, nb] mask IoU on the shared scan of two consecutive clips (the
    earlier clip's scan t is the later clip's scan t-1)."""
    na, nb = early.inst.numel(), late.inst.numel()
    iou = torch.zeros(na, nb)
    for i in range(na):
        for j in range(nb):
            iou[i, j] = _iou(early.points_cur[i], late.points_prev[j])
    return iou


def pair_rows(
    early: ClipTracklets, late: ClipTracklets, gap: int, iou: torch.Tensor | None = None
) -> tuple[torch.Tensor, torch.Tensor]:
    """(rows [na * nb, P], same-instance labels [na * nb]), early-major.
    ``iou``: the ``shared_scan_iou`` when ``gap == 1`` (computed here when
    not given); ignored otherwise (0, as the engine's)."""
    na, nb = early.inst.numel(), late.inst.numel()
    if na == 0 or nb == 0:
        return torch.zeros(0, 0), torch.zeros(0)
    if gap == 1:
        iou = shared_scan_iou(early, late) if iou is None else iou
    else:
        iou = torch.zeros(na, nb)
    ca = early.centroids[:, None].expand(na, nb, 3)
    cb = late.centroids[None].expand(na, nb, 3)
    qa = early.queries[:, None].expand(na, nb, -1)
    qb = late.queries[None].expand(na, nb, -1)
    rows = pair_features(ca, cb, qa, qb, torch.full((na, nb), float(gap)), iou)
    same = early.inst[:, None] == late.inst[None, :]
    return rows.reshape(na * nb, -1), same.reshape(-1).to(torch.float32)
