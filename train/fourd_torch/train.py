"""Train 4D-Former on drives in the SemanticKITTI layout (paper §3.4).

    python -m fourd_torch.train --config tiny --data DIR [DIR ...] --out OUT [--stage 1|2]
        [--steps N] [--batch B] [--resume] [--init CKPT]
    python -m torch.distributed.run --nproc_per_node 2 -m fourd_torch.train ...   # DDP

Stage 1 trains everything but the TAM on single clips with the losses of
Eq. 5; stage 2 trains only the TAM (the rest frozen, ``--init`` a stage-1
checkpoint or the exported model) on tracklets cached once per clip
(``tam_fit``), ``--batch`` clip pairs per step, validated on ``--val-data``
at every checkpoint (``best.pt``: the lowest validation BCE). AdamW with
two groups (``--lr-lidar`` for the LiDAR extractor, ``--lr`` for the
rest), a linear warm-up and the paper's step decay (x0.1 at 30/80 and 60/80 of the steps). ``OUT`` gets
``ckpt_NNNNNN.pt`` every ``--ckpt-every`` steps and ``last.pt`` (loadable by
``python -m fourd_torch.export``), and ``log.jsonl`` (one JSON object per
step). ``--resume`` continues from ``OUT/last.pt`` bit-identically: every
step's clips and augmentation are drawn from a generator seeded by
``(seed, step, rank, clip)``, nothing else is random.

Under torchrun (``WORLD_SIZE`` > 1) it is PyTorch DDP: gloo on CPU, nccl
with GPUs; each rank draws its own clips, gradients are averaged. Stage 2
runs in one process.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np
import torch
import torch.distributed as dist
from torch import nn

from .augment import NO_AUGMENT, AugmentConfig, augment
from .config import Config
from .data import open_drive
from .forward import train_forward
from .losses import segments, stage1_loss
from .model import FourDFormer
from . import tam_fit
from .weights import load_fourd

PARTS = ("cls", "ce", "dice", "pf")
#: The evaluators' ``min_inst_points`` (harness/src/metrics/classes.rs).
MIN_INSTANCE_POINTS = {"nuscenes": 15, "semantickitti": 50}


class Sampler:
    """Clip ``j`` of step ``step`` on ``rank``: a pure function of the seed."""

    def __init__(self, drives, cfg, seed: int, aug: AugmentConfig, cameras: bool, max_points: int):
        self.drives, self.cfg, self.seed, self.aug = drives, cfg, seed, aug
        self.cameras, self.max_points = cameras, max_points
        self.weights = np.array([max(len(d) - 1, 1) for d in drives], dtype=np.float64)
        self.weights /= self.weights.sum()

    def _rng(self, step, rank, j):
        return np.random.default_rng([self.seed, step, rank, j])

    def _clip(self, d, i):
        wh = self.cfg.capacities.max_image if self.cameras and d.n_cameras else None
        return d.clip(i, wh)

    def stage1(self, step: int, rank: int, j: int):
        rng = self._rng(step, rank, j)
        d = self.drives[int(rng.choice(len(self.drives), p=self.weights))]
        i = int(rng.integers(1, len(d))) if len(d) > 1 else 0
        clip, lab = self._clip(d, i)
        return augment(clip, lab, self.max_points, self.aug, rng)


class Stage1(nn.Module):
    """Mean Eq. 5 loss over a list of (clip, labels); the DDP unit."""

    def __init__(self, model: FourDFormer, min_points: int = 1):
        super().__init__()
        self.model, self.min_points = model, min_points

    def forward(self, batch):
        cfg = self.model.cfg
        total, parts = 0.0, dict.fromkeys(PARTS, 0.0)
        for clip, lab in batch:
            out = train_forward(self.model, clip)
            src = out.prep.src
            seg = segments(lab.cls[src], lab.inst[src], cfg.num_things, self.min_points)
            loss, p = stage1_loss(out, seg, cfg.num_classes)
            total = total + loss / len(batch)
            for k in PARTS:
                parts[k] += p[k] / len(batch)
        return total, parts


def lr_factor(step: int, steps: int, warmup: int, decay_at=(0.375, 0.75)) -> float:
    """Linear warm-up, then x0.1 at each fraction of ``decay_at`` (paper:
    epochs 30 and 60 of 80)."""
    f = min(1.0, (step + 1) / warmup) if warmup > 0 else 1.0
    for d in decay_at:
        if step >= d * steps:
            f *= 0.1
    return f


def param_groups(model: FourDFormer, stage: int, lr_lidar: float, lr: float):
    if stage == 2:
        for n, p in model.named_parameters():
            p.requires_grad_(n.startswith("tam."))
        return [{"params": list(model.tam.parameters()), "lr": lr, "name": "tam"}]
    for n, p in model.named_parameters():
        p.requires_grad_(not n.startswith("tam."))
    lidar = [p for n, p in model.named_parameters() if n.startswith("lidar.")]
    rest = [p for n, p in model.named_parameters() if not n.startswith(("lidar.", "tam."))]
    return [{"params": lidar, "lr": lr_lidar, "name": "lidar"}, {"params": rest, "lr": lr, "name": "rest"}]


def save(path: Path, model, opt, sched, step: int, args, **extra) -> None:
    ck = {
        **extra,
        "config": asdict(model.cfg),
        "state_dict": model.state_dict(),
        "optimizer": opt.state_dict(),
        "scheduler": sched.state_dict(),
        "step": step,
        "args": {k: (list(v) if isinstance(v, (list, tuple)) else v) for k, v in vars(args).items()},
    }
    tmp = path.with_suffix(".tmp")
    torch.save(ck, tmp)
    os.replace(tmp, path)


def parse_args(argv):
    ap = argparse.ArgumentParser(prog="python -m fourd_torch.train", description=__doc__.split("\n\n")[0])
    ap.add_argument("--config", default="tiny", help="tiny, small, embedded, paper or a config JSON")
    ap.add_argument("--classes", choices=["nuscenes", "semantickitti"], help="default: the drives' class set")
    ap.add_argument("--data", nargs="+", required=True, help="drive directories (SemanticKITTI layout)")
    ap.add_argument("--out", required=True)
    ap.add_argument("--stage", type=int, choices=[1, 2], default=1)
    ap.add_argument("--init", help="start from this checkpoint's weights or a fourd float .safetensors "
                    "(stage 2: the stage-1 model)")
    ap.add_argument("--resume", action="store_true", help="continue from OUT/last.pt")
    ap.add_argument("--steps", type=int, default=2000)
    ap.add_argument("--batch", type=int, default=1, help="clips (stage 2: clip pairs) per step and rank")
    ap.add_argument("--val-data", nargs="+", default=[],
                    help="stage 2: drives scored at every checkpoint; best.pt keeps the lowest BCE")
    ap.add_argument("--pair-frames", type=int, help="stage 2: cache the first N frames of each drive (default all)")
    ap.add_argument("--lr-lidar", type=float, default=3e-3)
    ap.add_argument("--lr", type=float, default=1e-4)
    ap.add_argument("--weight-decay", type=float, default=0.05)
    ap.add_argument("--warmup", type=int, default=None, help="warm-up steps (default steps / 20, at most 100)")
    ap.add_argument("--clip-grad", type=float, default=1.0)
    ap.add_argument("--ckpt-every", type=int, default=200)
    ap.add_argument("--max-points", type=int, help="points per scan (default: the config's max_points)")
    ap.add_argument("--no-cameras", action="store_true", help="ignore the drives' images")
    ap.add_argument("--no-augment", action="store_true")
    ap.add_argument("--min-instance-points", type=int,
                    help="thing instances with fewer points in a clip are no target "
                    "(default: the evaluator's, nuScenes 15, SemanticKITTI 50)")
    ap.add_argument("--decay-at", type=float, nargs="+", default=[0.375, 0.75],
                    help="fractions of --steps where the learning rate drops x0.1 (paper: 30/80, 60/80)")
    ap.add_argument("--bn", action="store_true",
                    help="BatchNorm after the LiDAR and image convs / MLP layers (export folds it); "
                    "needs at least 2 voxels at every stride")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--threads", type=int, default=2, help="torch threads per process")
    ap.add_argument("--no-progress", action="store_true")
    return ap.parse_args(argv)


def main(argv=None) -> int:
    a = parse_args(argv)
    torch.set_num_threads(a.threads)
    world = int(os.environ.get("WORLD_SIZE", "1"))
    ddp = world > 1
    if ddp:
        dist.init_process_group("nccl" if torch.cuda.is_available() else "gloo")
    rank = dist.get_rank() if ddp else 0
    out = Path(a.out)
    if rank == 0:
        out.mkdir(parents=True, exist_ok=True)
    try:
        drives = [open_drive(str(Path(p).resolve())) for p in a.data]
        classes = a.classes or drives[0].classes
        for d in drives:
            if d.classes != classes:
                raise ValueError(f"{d.path}: class set {d.classes}, not {classes}")
        cfg = Config.load(a.config).with_classes(classes)
        torch.manual_seed(a.seed)
        model = FourDFormer(cfg, bn=a.bn)
        if a.init and a.init.endswith(".safetensors"):
            from safetensors.torch import load_file

            load_fourd(model, load_file(a.init))  # folded: any BatchNorm becomes identity
        elif a.init:
            ck = torch.load(a.init, map_location="cpu", weights_only=True)
            model.load_state_dict(ck["state_dict"])
        groups = param_groups(model, a.stage, a.lr_lidar, a.lr)
        opt = torch.optim.AdamW(groups, weight_decay=a.weight_decay)
        warmup = a.warmup if a.warmup is not None else min(100, a.steps // 20)
        sched = torch.optim.lr_scheduler.LambdaLR(opt, lambda s: lr_factor(s, a.steps, warmup, a.decay_at))
        start = 0
        last = out / "last.pt"
        if a.resume and last.exists():
            ck = torch.load(last, map_location="cpu", weights_only=True)
            model.load_state_dict(ck["state_dict"])
            opt.load_state_dict(ck["optimizer"])
            sched.load_state_dict(ck["scheduler"])
            start = int(ck["step"])
        min_points = a.min_instance_points
        if min_points is None:
            min_points = MIN_INSTANCE_POINTS[classes]
        max_points = a.max_points or cfg.capacities.max_points
        if a.stage == 2:
            if ddp:
                raise ValueError("stage 2 runs in one process (its cost is one forward per clip, cached)")
            model.eval()
            _stage2(a, model, opt, sched, start, out, min_points, max_points, drives)
            return 0
        unit = Stage1(model, min_points)
        net = nn.parallel.DistributedDataParallel(unit, find_unused_parameters=True) if ddp else unit
        aug = NO_AUGMENT if a.no_augment else AugmentConfig()
        sampler = Sampler(drives, cfg, a.seed, aug, not a.no_cameras, max_points)
        _loop(a, net, model, opt, sched, sampler, start, rank, world, out)
    except (ValueError, OSError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    finally:
        if ddp:
            dist.destroy_process_group()
    return 0


def _stage2(a, model, opt, sched, start, out, min_points, max_points, drives):
    """Caches every drive's tracklets once (``tam_fit``), then fits the TAM."""
    from tqdm import tqdm

    def cache(ds):
        bar = tqdm(ds, disable=a.no_progress, unit="drive", desc="tracklets")
        return [tam_fit.cache_drive(model, d, not a.no_cameras, max_points, a.seed, min_points, a.pair_frames)
                for d in bar]

    fingerprint = {"data": [str(Path(p).resolve()) for p in a.data], "val": [str(Path(p).resolve()) for p in a.val_data],
                   "init": a.init, "max_points": max_points, "min_points": min_points, "seed": a.seed,
                   "frames": a.pair_frames, "cameras": not a.no_cameras}
    val_drives = [open_drive(str(Path(p).resolve())) for p in a.val_data]
    train_cache, val_cache = tam_fit.load_cache(out / "tracklets.pt", fingerprint,
                                                lambda: (cache(drives), cache(val_drives)))
    tam_fit.fit(a, model, opt, sched, train_cache, val_cache, start, out, save)


def _loop(a, net, model, opt, sched, sampler, start, rank, world, out):
    from tqdm import tqdm

    trainable = [p for g in opt.param_groups for p in g["params"]]
    log = open(out / "log.jsonl", "a") if rank == 0 else None
    bar = tqdm(total=a.steps, initial=start, disable=rank != 0 or a.no_progress, dynamic_ncols=True, unit="step")
    t_start = time.time()
    clips_done = 0
    for step in range(start, a.steps):
        t0 = time.time()
        batch = [sampler.stage1(step, rank, j) for j in range(a.batch)]
        loss, parts = net(batch)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        if a.clip_grad > 0:
            torch.nn.utils.clip_grad_norm_(trainable, a.clip_grad)
        opt.step()
        sched.step()
        dt = time.time() - t0
        n_clips = a.batch * world
        clips_done += n_clips
        rec = {"step": step + 1, "stage": a.stage, "loss": float(loss.detach()), **parts,
               "lr": [g["lr"] for g in opt.param_groups], "clips_per_s": n_clips / dt,
               "elapsed_s": time.time() - t_start}
        if rank == 0:
            log.write(json.dumps(rec) + "\n")
            log.flush()
            show = {k: f"{v:.3g}" for k, v in rec.items() if k in ("loss", "cls", "ce", "dice", "pf", "tam")}
            show["clips/s"] = f"{clips_done / (time.time() - t_start):.2f}"
            bar.set_postfix(show)
            bar.update(1)
            if (step + 1) % a.ckpt_every == 0 or step + 1 == a.steps:
                save(out / f"ckpt_{step + 1:06d}.pt", model, opt, sched, step + 1, a)
                save(out / "last.pt", model, opt, sched, step + 1, a)
        if world > 1:
            dist.barrier()
    bar.close()
    if log:
        log.close()


if __name__ == "__main__":
    sys.exit(main())
