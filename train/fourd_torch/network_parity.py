"""fourd's f32 engine against this PyTorch model, layer by layer.

``whole_model_parity(config, source, fourd_bin, data, work)``:

1. builds ``FourDFormer(cfg, bn=True)`` with PyTorch's default init (seeded)
   and random BatchNorm statistics, saves a checkpoint and exports it with
   ``python -m fourd_torch.export`` (BN folded, fourd layouts);
2. ``fourd trace`` runs the exported file in fourd's f32 engine on the
   source (``SOURCES``) and records every named layer and the outputs;
3. this model runs the trace's inputs (the same points, poses, camera
   pixels) with BN unfolded, records the same names, and every layer is
   compared by relative RMS ``||torch - fourd|| / ||fourd||``.

**The bound** (``LAYER_BOUND`` = 1e-4 on every layer). Both sides compute
the same real function in f32; they differ only in summation order (BLAS
blocking vs fourd's fixed loops), in BN folding (one f64 rounding of each
folded weight: 2^-24 relative) and in libm-level functions (erf/exp/sin:
about 1 ulp). A length-K f32 dot product in two orders differs by at most
gamma_K = K u / (1 - K u) (u = 2^-24) of ``sum |w x|``, and by about
sqrt(K) u of it for random-sign rounding errors; with the largest reduction
here (sparse conv 27 x 192 = 5184 terms, conv2d 3 x 3 x 512 = 4608) that is
~4.4e-6 of ``sum |w x|``, and ``sum |w x| / |sum w x|`` is ~2-5 for random
weights, so ~1-2e-5 per layer. Errors inherited from earlier layers add
(the networks have at most ~60 layers on any path, in quadrature ~8x) and
LayerNorm / softmax keep them relative. 1e-4 covers that with a factor ~1.5-5
to spare; a wiring or semantic difference gives 1e-2 or more.

**Outputs.** Per point class (and track id) agree unless the point is a
near-tie on the PyTorch side: its two best query products ``score_q *
sigmoid(Mp[p, q])`` within 1e-5 relative (``panoptic.near_tie_points``),
where f32 rounding may pick either; such points count as agreeing and are
reported separately (``near_ties``).
"""

from __future__ import annotations

import subprocess
import sys
from dataclasses import dataclass, field
from pathlib import Path

import torch

from .config import Config
from .export import main as export_main, save_checkpoint
from .model import FourDFormer
from .parity import compare_layers, load_trace, step_clip, step_layers, trace_steps
from .record import Recorder

LAYER_BOUND = 1e-4

# Trace sources: (fourd trace arguments, class set, score threshold).
SOURCES = {
    "sim": (["--sim", "7", "--frames", "2", "--cameras", "1"], "nuscenes"),
    "kitti": (["--semantickitti", "{data}/semantickitti/sequences/00", "--frames", "2"], "semantickitti"),
    "nusc": (["--nuscenes", "{data}/nuscenes", "--frames", "1"], "nuscenes"),
}
# Points per scan for the parity runs (the test command's time): tiny takes
# its capacity (4096), embedded 16384.
MAX_POINTS = {"tiny": 4096, "embedded": 16384, "paper": 16384}
SCORE_THRESHOLD = 0.05


@dataclass
class ParityResult:
    config: str
    source: str
    bound: float
    rows: list = field(default_factory=list)  # (name, rel_rms) over all steps
    missing: list = field(default_factory=list)  # names only one side recorded
    points: int = 0
    class_agreement: float = 0.0
    track_agreement: float = 0.0
    raw_class_agreement: float = 0.0
    near_ties: int = 0

    def worst(self, k: int = 10):
        return sorted(self.rows, key=lambda r: -r[1])[:k]

    def table(self, k: int = 10) -> str:
        lines = [
            f"{self.config} / {self.source}: {len(self.rows)} layer outputs compared, bound {self.bound:.0e}; "
            f"{self.points} points: class agreement {self.class_agreement:.5f} "
            f"(raw {self.raw_class_agreement:.5f}, {self.near_ties} near-ties), track ids {self.track_agreement:.5f}",
            "worst layers (relative RMS):",
        ]
        lines += [f"  {n:60s} {e:.3e}" for n, e in self.worst(k)]
        return "\n".join(lines)


def randomise_bn(model: torch.nn.Module, gen: torch.Generator) -> None:
    """Eval-mode BN with non-trivial statistics, so the export's folding is exercised."""
    for m in model.modules():
        if isinstance(m, (torch.nn.BatchNorm1d, torch.nn.BatchNorm2d)):
            c = m.num_features
            m.weight.data = 0.8 + 0.4 * torch.rand(c, generator=gen)
            m.bias.data = 0.1 * torch.randn(c, generator=gen)
            m.running_mean.data = 0.1 * torch.randn(c, generator=gen)
            m.running_var.data = 0.8 + 0.4 * torch.rand(c, generator=gen)


def build_model(cfg: Config, seed: int = 1) -> FourDFormer:
    torch.manual_seed(seed)
    model = FourDFormer(cfg, bn=True)
    randomise_bn(model, torch.Generator().manual_seed(seed + 1))
    return model.eval()


def run_fourd(fourd_bin: str, *args: str) -> None:
    r = subprocess.run([fourd_bin, *args], capture_output=True, text=True)
    if r.returncode != 0:
        raise RuntimeError(f"fourd {' '.join(args)} failed ({r.returncode}):\n{r.stderr.strip()}")


def whole_model_parity(config: str, source: str, fourd_bin: str, data: Path, work: Path, seed: int = 1) -> ParityResult:
    args, classes = SOURCES[source]
    cfg = Config.load(config).with_classes(classes)
    model = build_model(cfg, seed)
    ck, exported, trace = work / "model.pt", work / "model.safetensors", work / "trace.safetensors"
    save_checkpoint(model, ck)
    if export_main([str(ck), "--out", str(exported)]) != 0:
        raise RuntimeError("export failed")
    run_fourd(
        fourd_bin, "trace", "--model", str(exported), "--config", config, "--classes", classes,
        "--max-points", str(MAX_POINTS[config]), "--score-threshold", str(SCORE_THRESHOLD),
        *[a.replace("{data}", str(data)) for a in args], "--out", str(trace),
    )
    tensors, meta = load_trace(str(trace))
    res = ParityResult(config, source, LAYER_BOUND)
    agree = raw = tracks = total = ties = 0
    for i in range(trace_steps(meta, tensors)):
        clip = step_clip(tensors, i, cfg)
        rec = Recorder()
        out = model.step(clip, rec, score_threshold=SCORE_THRESHOLD)
        theirs = step_layers(tensors, i)
        res.missing += sorted(set(theirs) ^ set(rec.layers))
        res.rows += compare_layers(theirs, rec.layers, "")
        fc, ft = tensors[f"s{i}.out.class"], tensors[f"s{i}.out.track_id"]
        tie = out.near_tie
        same_c = out.cls == fc
        same_t = out.track_id == ft
        raw += int(same_c.sum())
        agree += int((same_c | tie).sum())
        tracks += int((same_t | tie).sum())
        ties += int(tie.sum())
        total += fc.numel()
    res.points = total
    res.class_agreement = agree / max(total, 1)
    res.raw_class_agreement = raw / max(total, 1)
    res.track_agreement = tracks / max(total, 1)
    res.near_ties = ties
    return res


def main(argv=None) -> int:
    import argparse
    import tempfile

    from .golden import data_dir, fourd_bin

    ap = argparse.ArgumentParser(prog="python -m fourd_torch.network_parity")
    ap.add_argument("--config", default="tiny")
    ap.add_argument("--source", default="sim", choices=list(SOURCES))
    ap.add_argument("--worst", type=int, default=15)
    a = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        r = whole_model_parity(a.config, a.source, fourd_bin(), data_dir(), Path(tmp))
    print(r.table(a.worst))
    return 0 if r.rows and r.worst(1)[0][1] <= r.bound else 1


if __name__ == "__main__":
    sys.exit(main())
