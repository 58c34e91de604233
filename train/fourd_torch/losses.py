"""The paper's losses (§3.4, Eq. 4 and 5).

Stage 1, per clip and per fusion block ``b``: the ``T`` query predictions
are matched to the ground-truth segments (every thing instance, and every
stuff class present as one segment: "each stuff class present in the scene
is treated as an object track") by Hungarian matching on Mask2Former's
cost ``2 * (-p_class) + 5 * BCE + 5 * dice``; matched queries take their
segment's class and mask, the others the no-object class (weight 0.1 in
the class cross-entropy, as DETR / Mask2Former). Then

    L_total = L_pf + sum_b (5 L_ce^b + 2 L_dice^b + 2 L_cls^b)       (Eq. 5)

with ``L_ce`` the mean per-point mask BCE and ``L_dice`` the mean dice loss
over matched segments, ``L_cls`` the weighted class cross-entropy, and
``L_pf`` (Eq. 4) the squared error between ``MLP_fusion([Z+, Z_img])`` and
``MLP_pseudo(Z+)`` on projectable points (mean over rows and channels,
averaged over the four fusion stages; the fusion output is the target, so
it is detached: the pseudo branch learns to resemble the fused features,
not the reverse).

Mask losses are over the clip's valid points (class known; thing points
without an instance id are left out, they belong to no segment).

Stage 2: the TAM's association logits against same-instance labels, binary
cross-entropy (:func:`tam_loss`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F
from scipy.optimize import linear_sum_assignment

COST_CLASS, COST_MASK, COST_DICE = 2.0, 5.0, 5.0
W_CE, W_DICE, W_CLS = 5.0, 2.0, 2.0
NO_OBJECT_WEIGHT = 0.1


@dataclass
class Segments:
    """Ground truth of one clip over its prepared points."""

    cls: torch.Tensor  # [S] int64 model class
    inst: torch.Tensor  # [S] int64 instance id (0 for stuff)
    masks: torch.Tensor  # [S, N] bool
    valid: torch.Tensor  # [N] bool, points the mask losses see


def segments(point_cls: torch.Tensor, point_inst: torch.Tensor, num_things: int, min_points: int = 1) -> Segments:
    """Thing instances first (ascending (class, id)), then stuff classes.

    Thing instances with fewer than ``min_points`` points are no target:
    their points leave ``valid`` as unlabelled thing points do. Training
    passes the evaluator's ``min_inst_points`` (nuScenes 15, SemanticKITTI
    50), so the queries are not spent on segments PQ ignores."""
    thing = (point_cls >= 0) & (point_cls < num_things)
    valid = (point_cls >= 0) & ~(thing & (point_inst <= 0))
    cls, inst, masks = [], [], []
    if thing.any():
        key, counts = torch.unique(
            torch.stack([point_cls[thing & valid], point_inst[thing & valid]], 1), dim=0, return_counts=True
        )
        for (c, i), n in zip(key.tolist(), counts.tolist()):
            m = (point_cls == c) & (point_inst == i)
            if n < min_points:
                valid = valid & ~m
                continue
            cls.append(c)
            inst.append(i)
            masks.append(m)
    for c in torch.unique(point_cls[valid & ~thing]).tolist():
        cls.append(c)
        inst.append(0)
        masks.append(point_cls == c)
    n = point_cls.shape[0]
    return Segments(
        torch.tensor(cls, dtype=torch.int64),
        torch.tensor(inst, dtype=torch.int64),
        torch.stack(masks) if masks else torch.zeros(0, n, dtype=torch.bool),
        valid,
    )


def bce_cost(logits: torch.Tensor, targets: torch.Tensor) -> torch.Tensor:
    """Mean per-point BCE of every (query, segment) pair: logits [T, N],
    targets [S, N] float -> [T, S]."""
    n = max(logits.shape[1], 1)
    pos = F.softplus(-logits)  # -log sigmoid(x)
    neg = F.softplus(logits)  # -log(1 - sigmoid(x))
    return (pos @ targets.t() + neg @ (1.0 - targets).t()) / n


def dice_cost(logits: torch.Tensor, targets: torch.Tensor) -> torch.Tensor:
    """``1 - (2 |p t| + 1) / (|p| + |t| + 1)`` for every pair -> [T, S]."""
    p = logits.sigmoid()
    num = 2.0 * p @ targets.t()
    den = p.sum(1)[:, None] + targets.sum(1)[None, :]
    return 1.0 - (num + 1.0) / (den + 1.0)


def match_cost(class_logits, mask_logits, seg_cls, seg_masks) -> torch.Tensor:
    """Mask2Former's matching cost [T, S] (class_logits [T, C+1],
    mask_logits [T, N] over valid points, seg_masks [S, N] float)."""
    prob = class_logits.softmax(-1)
    c_cls = -prob[:, seg_cls]
    return COST_CLASS * c_cls + COST_MASK * bce_cost(mask_logits, seg_masks) + COST_DICE * dice_cost(mask_logits, seg_masks)


def hungarian(cost: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """(query index, segment index) pairs minimising the total cost; every
    segment is matched when S <= T."""
    c = cost.detach().to(torch.float64).cpu().numpy()
    if c.size == 0:
        e = torch.zeros(0, dtype=torch.int64)
        return e, e.clone()
    rows, cols = linear_sum_assignment(np.nan_to_num(c, nan=1e9, posinf=1e9))
    return torch.as_tensor(rows, dtype=torch.int64), torch.as_tensor(cols, dtype=torch.int64)


def head_losses(class_logits, mask_logits, seg: Segments, num_classes: int) -> dict[str, torch.Tensor]:
    """L_cls, L_ce, L_dice of one head: class_logits [T, C+1], mask_logits
    [N, T] over all prepared points (the model's layout)."""
    t = class_logits.shape[0]
    m = mask_logits[seg.valid].t()  # [T, Nv]
    tgt = seg.masks[:, seg.valid].to(m.dtype)  # [S, Nv]
    with torch.no_grad():
        qi, si = hungarian(match_cost(class_logits, m, seg.cls, tgt))
    target_cls = torch.full((t,), num_classes, dtype=torch.int64)
    target_cls[qi] = seg.cls[si]
    w = torch.ones(num_classes + 1, dtype=class_logits.dtype)
    w[num_classes] = NO_OBJECT_WEIGHT
    l_cls = F.cross_entropy(class_logits, target_cls, weight=w)
    if qi.numel() == 0 or m.shape[1] == 0:
        zero = mask_logits.sum() * 0.0
        return {"cls": l_cls, "ce": zero, "dice": zero}
    mm, tt = m[qi], tgt[si]
    l_ce = F.binary_cross_entropy_with_logits(mm, tt, reduction="none").mean(1).mean()
    p = mm.sigmoid()
    l_dice = (1.0 - (2.0 * (p * tt).sum(1) + 1.0) / (p.sum(1) + tt.sum(1) + 1.0)).mean()
    return {"cls": l_cls, "ce": l_ce, "dice": l_dice}


def pseudo_feature_loss(fused: list[torch.Tensor], pseudo: list[torch.Tensor]) -> torch.Tensor | None:
    """Eq. 4, averaged over the fusion stages; None without projectable points."""
    parts = [F.mse_loss(p, f.detach()) for f, p in zip(fused, pseudo) if f.shape[0]]
    return torch.stack(parts).mean() if parts else None


def stage1_loss(out, seg: Segments, num_classes: int) -> tuple[torch.Tensor, dict[str, float]]:
    """Eq. 5 for one clip (``out``: :class:`fourd_torch.forward.TrainOutput`).
    Returns the total and its parts (summed over blocks) as floats."""
    total = out.mask_logits[0].sum() * 0.0
    parts = {"cls": 0.0, "ce": 0.0, "dice": 0.0, "pf": 0.0}
    for cl, ml in zip(out.class_logits, out.mask_logits):
        h = head_losses(cl, ml, seg, num_classes)
        total = total + W_CE * h["ce"] + W_DICE * h["dice"] + W_CLS * h["cls"]
        for k in ("cls", "ce", "dice"):
            parts[k] += float(h[k].detach())
    pf = pseudo_feature_loss(out.fused, out.pseudo)
    if pf is not None:
        total = total + pf
        parts["pf"] = float(pf.detach())
    return total, parts


def tam_loss(logits: torch.Tensor, same: torch.Tensor) -> torch.Tensor:
    """Stage 2: BCE of association logits [P] against same-instance labels [P]."""
    return F.binary_cross_entropy_with_logits(logits, same.to(logits.dtype))
