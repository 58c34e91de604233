"""Stage 2 (paper §3.4) on cached tracklets: the TAM alone, the rest frozen.

The frozen network gives every clip the same tracklets whichever pair it
is drawn into, so each clip runs through it once: ``cache_drive`` keeps its
tracklets (``tam_train.clip_tracklets``) and the shared-scan IoU with the
next clip. A step then draws ``batch`` clip pairs ``g`` frames apart
(``g`` in 1..T_hist, as the track bank's history) from the cache and takes
one AdamW step on the TAM's BCE over all their tracklet pairs. Stepping on
fresh forwards instead (about 0.5 s per clip for ``small``) left the TAM at
the base rate after 200 steps: about 5 % of the pairs are positives, and
the few steps an hour of forwards allows never got past predicting "new
track" for all of them.

Drives given as ``val`` are cached too and score every checkpoint (BCE,
recall and false-positive rate at the engine's 0.5 threshold, over all
their pairs); ``best.pt`` keeps the lowest validation BCE, as early
stopping. The cache is saved (``OUT/tracklets.pt``, with what it was built
from) and reused by ``--resume`` when nothing it depends on changed.
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

import numpy as np
import torch

from .augment import cap_points
from .forward import train_forward
from .losses import segments, tam_loss
from .tam_train import ClipTracklets, clip_tracklets, pair_rows, shared_scan_iou

THRESHOLD = 0.5  # the engine's association threshold (sigmoid score)


def cache_drive(model, drive, cameras: bool, max_points: int, seed: int, min_points: int, frames: int | None):
    """[(tracklets of clip i, IoU with clip i + 1 or None)] for clips
    i = 1 .. min(len, frames) - 1 of ``drive`` (clip i = scans i-1, i)."""
    cfg = model.cfg
    wh = cfg.capacities.max_image if cameras and drive.n_cameras else None
    n = len(drive) if frames is None else min(len(drive), frames)
    tracklets: list[ClipTracklets] = []
    for i in range(1, n):
        clip, lab = cap_points(*drive.clip(i, wh), max_points, seed)
        with torch.no_grad():
            out = train_forward(model, clip)
        src = out.prep.src
        seg = segments(lab.cls[src], lab.inst[src], cfg.num_things, min_points)
        tracklets.append(clip_tracklets(out, seg, cfg.num_things, cfg.score_threshold, clip.current.points.shape[0]))
    ious = [shared_scan_iou(a, b) for a, b in zip(tracklets, tracklets[1:])] + [None]
    return [(t.inst, t.queries, t.centroids, iou) for t, iou in zip(tracklets, ious)]


def _tracklets(entry) -> ClipTracklets:
    inst, queries, centroids, _ = entry
    return ClipTracklets(inst, queries, centroids, [], [])


def pairs_of(cache: list, t_hist: int) -> list[tuple[int, int, int]]:
    """Every (drive, clip, gap) whose later clip exists."""
    return [(d, i, g) for d, clips in enumerate(cache) for i in range(len(clips))
            for g in range(1, t_hist + 1) if i + g < len(clips)]


def rows_of(cache: list, picks) -> tuple[torch.Tensor, torch.Tensor]:
    rows, same = [], []
    for d, i, g in picks:
        early, late = cache[d][i], cache[d][i + g]
        r, s = pair_rows(_tracklets(early), _tracklets(late), g, early[3] if g == 1 else None)
        if r.numel():
            rows.append(r)
            same.append(s)
    if not rows:
        return torch.zeros(0, 0), torch.zeros(0)
    return torch.cat(rows), torch.cat(same)


@torch.no_grad()
def validate(tam, cache: list, t_hist: int) -> dict:
    """BCE, recall and false-positive rate at ``THRESHOLD`` over every pair."""
    r, s = rows_of(cache, pairs_of(cache, t_hist))
    if not s.numel():
        return {}
    logit = tam(r)
    hit = torch.sigmoid(logit) >= THRESHOLD
    pos = s > 0.5
    return {"val_tam": float(tam_loss(logit, s)), "val_pairs": int(s.numel()), "val_pos": int(pos.sum()),
            "val_recall": float(hit[pos].float().mean()) if pos.any() else 0.0,
            "val_fp": float(hit[~pos].float().mean()) if (~pos).any() else 0.0}


def load_cache(path: Path, fingerprint: dict, build):
    """The saved cache when ``fingerprint`` matches, else ``build()`` saved."""
    if path.exists():
        saved = torch.load(path, map_location="cpu", weights_only=True)
        if saved.get("fingerprint") == json.dumps(fingerprint, sort_keys=True):
            return saved["train"], saved["val"]
    train, val = build()
    tmp = path.with_suffix(".tmp")
    torch.save({"fingerprint": json.dumps(fingerprint, sort_keys=True), "train": train, "val": val}, tmp)
    os.replace(tmp, path)
    return train, val


def fit(a, model, opt, sched, train_cache, val_cache, start: int, out: Path, save) -> None:
    """``a.steps`` AdamW steps of ``a.batch`` clip pairs each; checkpoints
    (``last.pt``, ``best.pt``, ``ckpt_NNNNNN.pt``) and validation every
    ``a.ckpt_every`` steps; one JSON line per step in ``OUT/log.jsonl``."""
    from tqdm import tqdm

    tam, t_hist = model.tam, model.cfg.t_hist
    pairs = pairs_of(train_cache, t_hist)
    if not pairs:
        raise ValueError("stage 2: no clip pairs (drives need at least 3 frames)")
    best_path = out / "best.pt"
    best = torch.load(best_path, weights_only=True)["val_tam"] if best_path.exists() and start else float("inf")
    bar = tqdm(total=a.steps, initial=start, disable=a.no_progress, dynamic_ncols=True, unit="step")
    t_start = time.time()
    with open(out / "log.jsonl", "a") as log:
        for step in range(start, a.steps):
            rng = np.random.default_rng([a.seed, step])
            picks = [pairs[int(k)] for k in rng.choice(len(pairs), size=min(a.batch, len(pairs)), replace=False)]
            r, s = rows_of(train_cache, picks)
            loss = tam_loss(tam(r), s) if s.numel() else sum(p.sum() for p in tam.parameters()) * 0.0
            opt.zero_grad(set_to_none=True)
            loss.backward()
            if a.clip_grad > 0:
                torch.nn.utils.clip_grad_norm_(tam.parameters(), a.clip_grad)
            opt.step()
            sched.step()
            rec = {"step": step + 1, "stage": 2, "loss": float(loss.detach()), "tam": float(loss.detach()),
                   "pairs": int(s.numel()), "pos": int(s.sum()), "lr": [g["lr"] for g in opt.param_groups],
                   "elapsed_s": time.time() - t_start}
            last_step = step + 1 == a.steps
            if (step + 1) % a.ckpt_every == 0 or last_step:
                v = validate(tam, val_cache, t_hist) if val_cache else {}
                rec.update(v)
                save(out / f"ckpt_{step + 1:06d}.pt", model, opt, sched, step + 1, a)
                save(out / "last.pt", model, opt, sched, step + 1, a)
                if not v or v["val_tam"] < best:  # without validation the latest is the best
                    best = v.get("val_tam", float("inf"))
                    save(best_path, model, opt, sched, step + 1, a, val_tam=best)
            log.write(json.dumps(rec) + "\n")
            log.flush()
            show = {"tam": f"{rec['tam']:.3g}"}
            if "val_recall" in rec:
                show.update(val_recall=f"{rec['val_recall']:.3f}", val_fp=f"{rec['val_fp']:.4f}")
            bar.set_postfix(show)
            bar.update(1)
    bar.close()
