"""A PyTorch-initialised checkpoint, for trying the export workflow before a
trained model exists (training: issue 12).

    python -m fourd_torch.init --config embedded [--classes SET] [--seed N] --out model.pt
"""

from __future__ import annotations

import argparse
import sys

import torch

from .config import Config
from .export import save_checkpoint
from .model import FourDFormer


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m fourd_torch.init", description=__doc__.split("\n\n")[0])
    ap.add_argument("--config", default="embedded")
    ap.add_argument("--classes", choices=["nuscenes", "semantickitti"], default="nuscenes")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--out", required=True)
    a = ap.parse_args(argv)
    try:
        cfg = Config.load(a.config).with_classes(a.classes)
        torch.manual_seed(a.seed)
        save_checkpoint(FourDFormer(cfg).eval(), a.out)
    except (ValueError, OSError) as e:
        print(f"error: {a.out}: {e}", file=sys.stderr)
        return 1
    print(f"wrote {a.out}: config {cfg.name}, classes {cfg.classes}, PyTorch default init (seed {a.seed})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
