"""Panoptic inference (paper §3.2, DESIGN.md §1), as fourd's outputs define it.

1. Per query: the class is the argmax of the C + 1 class logits (ties: the
   lower index, so a class tying with no-object wins); its score is that
   class's softmax probability (so "best non-void class probability" for a
   query that is not no-object). A query is **dropped** when its argmax is
   the no-object column, its score is below the threshold (a score equal to
   the threshold is kept), or its row holds a NaN.
2. Per point: argmax over kept queries of ``score_q * sigmoid(Mp[p, q])``
   (ties: the lower query index; a product must be > 0 to win, NaN never
   wins). The point takes the query's class; its instance is the query's
   track id for a thing class (``class < num_things``), else 0; its
   confidence is the product. A point with no winner is **void**: class -1,
   instance 0, confidence 0, query -1.

Numerics: the scores and products are evaluated in float64 from the f32
logits (a float64 reference; fourd evaluates them in f32 with f64 exp), so
decisions can differ from fourd's only at near-ties: a query score within
~1e-6 relative of the threshold, or two products within ~1e-6 relative.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

VOID = -1


@dataclass
class QueryInference:
    query_class: torch.Tensor  # [T] int64, -1 = dropped
    query_score: torch.Tensor  # [T] float64, 0 when dropped


@dataclass
class PointInference:
    point_class: torch.Tensor  # [N] int64, -1 = void
    point_query: torch.Tensor  # [N] int64, -1 = void
    confidence: torch.Tensor  # [N] float32 (0 for void)
    products: torch.Tensor  # [N, T] float64, score * sigmoid(Mp), 0 for dropped queries


def panoptic_queries(class_logits: torch.Tensor, threshold: float) -> QueryInference:
    """Step 1 on ``class_logits`` [T, C + 1] (last column = no-object)."""
    logits = class_logits.detach().to(torch.float64)
    c = logits.shape[1] - 1
    nan_row = torch.isnan(logits).any(dim=1)
    safe = torch.where(nan_row[:, None], torch.zeros_like(logits), logits)
    best = torch.argmax(safe, dim=1)  # first maximal value: lower index on ties
    score = torch.softmax(safe, dim=1).gather(1, best[:, None])[:, 0]
    keep = (~nan_row) & (best < c) & (score >= threshold)
    qc = torch.where(keep, best, torch.full_like(best, VOID))
    qs = torch.where(keep, score, torch.zeros_like(score))
    return QueryInference(query_class=qc, query_score=qs)


def panoptic_points(mask_logits: torch.Tensor, queries: QueryInference) -> PointInference:
    """Step 2 on ``mask_logits`` [N, T]."""
    m = mask_logits.detach().to(torch.float64)
    kept = queries.query_class >= 0
    prod = queries.query_score[None, :] * torch.sigmoid(m)
    prod = torch.where(kept[None, :] & ~torch.isnan(prod), prod, torch.zeros_like(prod))
    n = m.shape[0]
    if prod.shape[1] == 0:
        none = torch.full((n,), VOID, dtype=torch.int64)
        return PointInference(none, none.clone(), torch.zeros(n), prod)
    best_v = prod.max(dim=1).values
    # The first maximal value (lower query index on exact ties), explicitly.
    best = torch.argmax((prod == best_v[:, None]).to(torch.int8), dim=1)
    void = best_v <= 0
    pq = torch.where(void, torch.full_like(best, VOID), best)
    pc = torch.where(void, torch.full_like(best, VOID), queries.query_class[best])
    conf = torch.where(void, torch.zeros_like(best_v), best_v).to(torch.float32)
    return PointInference(point_class=pc, point_query=pq, confidence=conf, products=prod)


def point_instances(
    point_query: torch.Tensor, query_class: torch.Tensor, query_track_id: torch.Tensor, num_things: int
) -> torch.Tensor:
    """Instance per point: the query's track id for thing classes, else 0."""
    q = point_query.clamp(min=0)
    cls = query_class[q]
    ids = query_track_id.to(torch.int64)[q]
    thing = (point_query >= 0) & (cls >= 0) & (cls < num_things)
    return torch.where(thing, ids, torch.zeros_like(ids))


def near_tie_points(products: torch.Tensor, rel: float = 1e-5) -> torch.Tensor:
    """Points whose best two products (``PointInference.products``) are
    within ``rel`` of each other, relative to the best: their argmax is not
    decided at f32 precision. [N] bool."""
    if products.shape[1] < 2:
        return torch.zeros(products.shape[0], dtype=torch.bool)
    top2 = torch.topk(products, 2, dim=1).values
    return (top2[:, 0] > 0) & ((top2[:, 0] - top2[:, 1]) <= rel * top2[:, 0])


def scatter_to_inputs(values: torch.Tensor, src: torch.Tensor, total: int, fill) -> torch.Tensor:
    """Per kept point ``values`` -> per input point (``src`` = input index of
    each kept point; dropped input points get ``fill``)."""
    out = torch.full((total,), fill, dtype=values.dtype)
    out[src.to(torch.int64)] = values
    return out
