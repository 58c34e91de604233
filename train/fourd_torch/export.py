"""Export a PyTorch 4D-Former to fourd's float safetensors.

    python -m fourd_torch.export CHECKPOINT --out model.safetensors [--config NAME] [--classes SET]

``CHECKPOINT`` is a ``torch.save`` file holding either ``{"config": NAME or
config dict, "state_dict": ...}`` (what ``save_checkpoint`` writes) or a bare
state_dict (then ``--config`` is required). BatchNorm groups are folded (f64,
one rounding), conv2d weights go channels-last, and the result holds exactly
the tensors fourd's loader asks for (docs/tensors.md), checked here by name
and shape against a freshly built model of the same config; the metadata
``fourd.format`` / ``fourd.config`` is what ``fourd calibrate`` / ``fourd eval``
read.
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import asdict
from pathlib import Path

import torch
from safetensors.torch import save_file

from .config import Config
from .model import FourDFormer
from .weights import to_fourd

FORMAT = "fourd-float/1"


def save_checkpoint(model: FourDFormer, path: str | Path) -> None:
    """A checkpoint ``export`` reads: the config and the state_dict."""
    torch.save({"config": asdict(model.cfg), "state_dict": model.state_dict()}, path)


def expected_shapes(cfg: Config) -> dict[str, tuple[int, ...]]:
    """fourd name -> shape, from a model built for ``cfg`` (no BN)."""
    return {k: tuple(v.shape) for k, v in to_fourd(FourDFormer(cfg).state_dict()).items()}


def fourd_tensors(state_dict, cfg: Config) -> dict[str, torch.Tensor]:
    """The fourd tensors of ``state_dict``, checked against ``cfg``: raises
    ``ValueError`` listing every missing, extra, mis-shaped or non-finite
    tensor."""
    out = {k: v.detach().to(torch.float32).contiguous() for k, v in to_fourd(state_dict).items()}
    want = expected_shapes(cfg)
    problems = []
    for k in sorted(set(want) - set(out)):
        problems.append(f"missing {k} {list(want[k])}")
    for k in sorted(set(out) - set(want)):
        problems.append(f"unexpected {k} {list(out[k].shape)}")
    for k in sorted(set(out) & set(want)):
        if tuple(out[k].shape) != want[k]:
            problems.append(f"{k}: shape {list(out[k].shape)}, config {cfg.name} needs {list(want[k])}")
        elif not torch.isfinite(out[k]).all():
            problems.append(f"{k}: {int((~torch.isfinite(out[k])).sum())} non-finite values")
    if problems:
        raise ValueError("; ".join(problems))
    return out


def export(state_dict, cfg: Config, out: str | Path) -> int:
    """Writes the fourd file; returns the tensor count."""
    tensors = fourd_tensors(state_dict, cfg)
    save_file(tensors, str(out), metadata={"fourd.format": FORMAT, "fourd.config": cfg.name})
    return len(tensors)


def load_checkpoint(path: str | Path, config: str | None, classes: str | None):
    ck = torch.load(path, map_location="cpu", weights_only=True)
    if isinstance(ck, dict) and "state_dict" in ck:
        sd, c = ck["state_dict"], ck.get("config")
        cfg = Config.from_dict(c) if isinstance(c, dict) else Config.load(c or config)
    else:
        if config is None:
            raise ValueError("a bare state_dict needs --config")
        sd, cfg = ck, Config.load(config)
    if config is not None and cfg.name != config:
        raise ValueError(f"the checkpoint is for config {cfg.name!r}, not {config!r}")
    if classes is not None:
        cfg = cfg.with_classes(classes)
    return sd, cfg


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m fourd_torch.export", description=__doc__.split("\n\n")[0])
    ap.add_argument("checkpoint")
    ap.add_argument("--out", required=True)
    ap.add_argument("--config", help="tiny, small, embedded, paper or a config JSON (needed for a bare state_dict)")
    ap.add_argument("--classes", choices=["nuscenes", "semantickitti"])
    a = ap.parse_args(argv)
    try:
        sd, cfg = load_checkpoint(a.checkpoint, a.config, a.classes)
        n = export(sd, cfg, a.out)
    except (ValueError, OSError, RuntimeError) as e:
        print(f"error: {a.checkpoint}: {e}", file=sys.stderr)
        return 1
    print(f"wrote {a.out}: {n} tensors, config {cfg.name}, classes {cfg.classes}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
