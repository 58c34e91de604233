"""Tracking (paper §3.3): mask IoU on the shared frame, the thresholded
Hungarian assignment, the memory bank over T_hist frames and the per-step
glue that turns panoptic outputs into tracklets and track ids.

Semantics (fourd's, from its README "Tracking" and core/src/track/, written
here independently):

- **Tracklets**: every kept query (panoptic step 1) with a thing class that
  owns at least one point, in ascending query index. Its centroid is the mean
  world position of its scan-t points (of all its points when it has none on
  scan t), summed in float64 and cast to f32; its query is the final Q' row.
- **Bank**: tracks (id, query, centroid, last frame) in ascending id order.
  A track can be matched at frame t iff ``1 <= t - last <= T_hist`` (live).
  Pairs are scored track-major (bank row order, then tracklet order), live
  rows only; the gap is ``t - last``.
- **IoU**: on scan t-1, shared with the previous step when that step was
  frame t-1 and its scan t is this clip's scan t-1 (fourd's test: the
  previous scan has as many points as the last step's current scan): the
  previous step's per-point track ids vs this step's per-point tracklet
  indices; ``inter / (area_track + area_tracklet - inter)`` in float64, 0 for
  an empty union, rows of tracks not last seen at t-1 are 0, 0 everywhere
  without a shared frame.
- **Assignment**: maximise the sum of ``score - threshold`` over matched
  pairs, a pair being matchable iff ``score >= threshold`` (NaN never);
  solved with scipy's ``linear_sum_assignment`` on the R x (C + R) matrix
  with a private "unmatched" column per row costing ``-threshold``.
- **Ids**: matched tracklets take the track's id (the track takes the
  tracklet's query, centroid and frame); tracks with ``t - last >= T_hist``
  are dropped; then each unmatched tracklet, in ascending tracklet index,
  starts a new track with the next id (1, 2, ...; never reused until
  ``reset``).

Exact ties between assignments are broken by scipy's rule, which need not be
fourd's (Jonker-Volgenant, first column of minimal reduced cost).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Optional

import numpy as np
import torch
from scipy.optimize import linear_sum_assignment

from .record import NO_RECORD, Recorder
from .tam import TAM, pair_features

UNMATCHED = -1


# ---------------------------------------------------------------------------
# Assignment
# ---------------------------------------------------------------------------


def assign_max(scores, threshold: float) -> np.ndarray:
    """Thresholded maximum-score assignment of rows to columns.

    ``scores`` [R, C] (NaN = never matched). Returns ``row_to_col`` [R]
    (int64, -1 = unmatched) maximising ``sum(score - threshold)`` over
    matched pairs, each with ``score >= threshold``."""
    s = np.asarray(scores, dtype=np.float64)
    if s.ndim != 2:
        raise ValueError("assign_max: scores must be 2-D")
    r, c = s.shape
    out = np.full(r, UNMATCHED, dtype=np.int64)
    if r == 0:
        return out
    if not np.isfinite(threshold):
        raise ValueError("assign_max: threshold must be finite")
    cost = np.full((r, c + r), np.inf)
    ok = s >= threshold  # NaN compares False
    if np.any(ok & ~np.isfinite(s)):
        raise ValueError("assign_max: +inf score")
    real = cost[:, :c]
    real[ok] = -s[ok]
    cost[np.arange(r), c + np.arange(r)] = -float(threshold)
    rows, cols = linear_sum_assignment(cost)
    for i, j in zip(rows, cols):
        if j < c:
            out[i] = j
    return out


# ---------------------------------------------------------------------------
# Mask IoU
# ---------------------------------------------------------------------------


def mask_iou(prev_ids: torch.Tensor, cur_tracklets: torch.Tensor, row_ids, n_cols: int) -> torch.Tensor:
    """IoU [len(row_ids), n_cols] f32 of the point sets ``prev_ids == row_id``
    and ``cur_tracklets == j`` over the same points (0 = no id / -1 = no
    tracklet are in no set)."""
    prev = torch.as_tensor(prev_ids, dtype=torch.int64)
    cur = torch.as_tensor(cur_tracklets, dtype=torch.int64)
    rid = torch.as_tensor(list(row_ids), dtype=torch.int64)
    if prev.shape != cur.shape:
        raise ValueError("mask_iou: prev_ids and cur_tracklets differ in length")
    a = prev[None, :] == rid[:, None]  # [R, N]
    b = cur[None, :] == torch.arange(n_cols)[:, None]  # [C, N]
    inter = (a.to(torch.float64) @ b.to(torch.float64).t())  # [R, C]
    union = a.sum(1, dtype=torch.float64)[:, None] + b.sum(1, dtype=torch.float64)[None, :] - inter
    iou = torch.where(union > 0, inter / union.clamp(min=1), torch.zeros_like(inter))
    return iou.to(torch.float32)


# ---------------------------------------------------------------------------
# Memory bank
# ---------------------------------------------------------------------------


@dataclass
class Track:
    id: int
    query: torch.Tensor  # [D] f32
    centroid: torch.Tensor  # [3] f32
    last_frame: int


@dataclass
class StepSummary:
    matched: int
    new: int
    expired: int
    tracks: int


class TrackBank:
    def __init__(self, t_hist: int, threshold: float, capacity: Optional[int] = None):
        if t_hist < 1:
            raise ValueError("t_hist must be >= 1")
        self.t_hist = int(t_hist)
        self.threshold = float(threshold)
        self.capacity = capacity
        self.reset()

    def reset(self) -> None:
        self.tracks: list[Track] = []
        self.next_id = 1
        self.last_step: Optional[int] = None

    def __len__(self) -> int:
        return len(self.tracks)

    def is_live(self, i: int, frame: int) -> bool:
        gap = frame - self.tracks[i].last_frame
        return 1 <= gap <= self.t_hist

    def _check_frame(self, frame: int) -> None:
        if self.last_step is not None and frame <= self.last_step:
            raise ValueError("track bank: frame indices must strictly increase")

    def mask_iou(self, frame: int, prev_ids, cur_tracklets, n_tracklets: int) -> torch.Tensor:
        """[len, n] IoU on scan ``frame - 1`` (see the module doc)."""
        self._check_frame(frame)
        out = torch.zeros(len(self.tracks), n_tracklets, dtype=torch.float32)
        if self.last_step is None or self.last_step != frame - 1:
            return out
        rows = [i for i, t in enumerate(self.tracks) if t.last_frame == frame - 1]
        if rows:
            out[rows] = mask_iou(prev_ids, cur_tracklets, [self.tracks[i].id for i in rows], n_tracklets)
        return out

    def score_pairs(
        self,
        frame: int,
        queries: torch.Tensor,
        centroids: torch.Tensor,
        iou: Optional[torch.Tensor],
        tam: TAM,
        rec: Recorder = NO_RECORD,
    ) -> torch.Tensor:
        """[len, n] TAM scores, track-major; NaN for rows not live at ``frame``."""
        self._check_frame(frame)
        n = centroids.shape[0]
        scores = torch.full((len(self.tracks), n), float("nan"), dtype=torch.float32)
        with torch.no_grad():
            self._score_into(scores, frame, queries, centroids, iou, tam, rec)
        return scores

    def _score_into(self, scores, frame, queries, centroids, iou, tam, rec) -> None:
        n = centroids.shape[0]
        for i, tr in enumerate(self.tracks):
            if not self.is_live(i, frame):
                continue
            gap = float(frame - tr.last_frame)
            for j in range(n):
                v = 0.0 if iou is None else float(iou[i, j])
                row = pair_features(tr.centroid, centroids[j], tr.query, queries[j], gap, v)
                scores[i, j] = float(tam.score_observed(row, rec))

    def step(self, frame: int, queries: torch.Tensor, centroids: torch.Tensor, scores) -> tuple[list[int], StepSummary]:
        """Assigns ids to the ``n`` tracklets (see the module doc)."""
        self._check_frame(frame)
        n = centroids.shape[0]
        s = torch.as_tensor(scores, dtype=torch.float32).reshape(len(self.tracks), n).clone()
        for i in range(len(self.tracks)):
            if not self.is_live(i, frame):
                s[i] = float("nan")
        if not torch.isfinite(centroids).all() or not torch.isfinite(queries).all():
            raise ValueError("track bank: non-finite tracklet")
        r2c = assign_max(s.numpy(), self.threshold)
        ids = [0] * n
        matched = 0
        for i, j in enumerate(r2c):
            if j >= 0:
                tr = self.tracks[i]
                tr.query = queries[j].detach().to(torch.float32).clone()
                tr.centroid = centroids[j].detach().to(torch.float32).clone()
                tr.last_frame = frame
                ids[j] = tr.id
                matched += 1
        matched_cols = {int(j) for j in r2c if j >= 0}
        kept = [t for t in self.tracks if frame - t.last_frame < self.t_hist]
        expired = len(self.tracks) - len(kept)
        new = n - matched
        if self.capacity is not None and len(kept) + new > self.capacity:
            raise ValueError(f"track bank: {len(kept) + new} tracks exceed capacity {self.capacity}")
        for j in range(n):
            if j not in matched_cols:
                tid = self.next_id
                self.next_id += 1
                kept.append(Track(tid, queries[j].detach().to(torch.float32).clone(),
                                  centroids[j].detach().to(torch.float32).clone(), frame))
                ids[j] = tid
        self.tracks = kept
        self.last_step = frame
        return ids, StepSummary(matched, new, expired, len(kept))


# ---------------------------------------------------------------------------
# Per-step glue (fourd's engine/tracking.rs + the id bookkeeping of engine/mod.rs)
# ---------------------------------------------------------------------------


@dataclass
class Tracklets:
    query_index: list[int]  # query of each tracklet, ascending
    queries: torch.Tensor  # [n, D] f32
    centroids: torch.Tensor  # [n, 3] f32
    query_to_tracklet: torch.Tensor = field(default_factory=lambda: torch.zeros(0, dtype=torch.int64))  # [T], -1


def make_tracklets(
    queries: torch.Tensor,
    query_class: torch.Tensor,
    point_query: torch.Tensor,
    n_current: int,
    world: torch.Tensor,
    num_things: int,
) -> Tracklets:
    """Thing queries that own points become tracklets (see the module doc)."""
    t, d = queries.shape
    q2t = torch.full((t,), -1, dtype=torch.int64)
    idx, cents = [], []
    w64 = world.to(torch.float32).to(torch.float64)
    pq = point_query.to(torch.int64)
    for q in range(t):
        c = int(query_class[q])
        if c < 0 or c >= num_things:
            continue
        sel = pq[:n_current] == q
        pts = w64[:n_current][sel]
        if pts.shape[0] == 0:
            pts = w64[pq == q]
        if pts.shape[0] == 0:
            continue
        q2t[q] = len(idx)
        idx.append(q)
        cents.append((pts.sum(0) / pts.shape[0]).to(torch.float32))
    tq = queries.detach().to(torch.float32)[idx] if idx else torch.zeros(0, d)
    tc = torch.stack(cents) if cents else torch.zeros(0, 3)
    return Tracklets(idx, tq, tc, q2t)


@dataclass
class TrackStep:
    query_track_id: torch.Tensor  # [T] int64, 0 for queries that are no tracklet
    tracklets: Tracklets
    summary: StepSummary


class Tracker:
    """The tracking state of one sequence: the bank, the frame counter and
    the previous step's per-point ids of its scan t (for the shared-frame
    IoU). ``step`` then ``remember`` once per clip; ``reset`` for a new
    sequence."""

    def __init__(self, cfg):
        self.cfg = cfg
        self.bank = TrackBank(cfg.t_hist, cfg.tam_threshold, cfg.capacities.max_tracks)
        self.reset()

    def reset(self) -> None:
        self.bank.reset()
        self.frame = 0
        self.prev_ids: Optional[torch.Tensor] = None  # per input point of the last scan t
        self.prev_len: Optional[int] = None

    def step(
        self,
        tam: TAM,
        queries: torch.Tensor,
        query_class: torch.Tensor,
        point_query: torch.Tensor,
        n_current: int,
        world: torch.Tensor,
        previous_input_index: Optional[torch.Tensor],
        previous_len: Optional[int],
        rec: Recorder = NO_RECORD,
    ) -> TrackStep:
        """``point_query`` [N] per kept point (scan t's first ``n_current``,
        -1 = void), ``world`` [N, 3] their world positions,
        ``previous_input_index`` [N - n_current] the index of each kept scan
        t-1 point in ``clip.previous.points`` and ``previous_len`` that
        scan's length (None without a previous scan)."""
        tl = make_tracklets(queries, query_class, point_query, n_current, world, self.cfg.num_things)
        n = len(tl.query_index)
        frame = self.frame
        iou = None
        shared_ok = previous_len is not None and self.prev_len is not None and previous_len == self.prev_len
        if shared_ok:
            prev = self.prev_ids[previous_input_index.to(torch.int64)]
            sq = point_query[n_current:].to(torch.int64)
            cur = torch.where(sq >= 0, tl.query_to_tracklet[sq.clamp(min=0)], torch.full_like(sq, -1))
            iou = self.bank.mask_iou(frame, prev, cur, n)
        scores = self.bank.score_pairs(frame, tl.queries, tl.centroids, iou, tam, rec)
        ids, summary = self.bank.step(frame, tl.queries, tl.centroids, scores)
        self.frame += 1
        qid = torch.zeros(queries.shape[0], dtype=torch.int64)
        for j, q in enumerate(tl.query_index):
            qid[q] = ids[j]
        return TrackStep(qid, tl, summary)

    def remember(self, current_point_ids: torch.Tensor, n_input_current: int, current_input_index: torch.Tensor) -> None:
        """Stores this step's track ids of scan t by input index (kept points
        ``current_input_index`` [n_current] get ``current_point_ids``, the
        dropped ones 0) for the next step's shared-frame IoU."""
        ids = torch.zeros(n_input_current, dtype=torch.int64)
        ids[current_input_index.to(torch.int64)] = current_point_ids.to(torch.int64)
        self.prev_ids = ids
        self.prev_len = n_input_current
