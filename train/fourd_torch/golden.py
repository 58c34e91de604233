"""Golden float results from PyTorch: ``golden/<case>/torch.json`` and
``golden/<case>/torch.safetensors``.

    python -m fourd_torch.golden --update | --check [--cases a,b] [--golden DIR] [--data DIR]

Each case is fourd's seeded model (``fourd init-model``, weights bit-exact
from fourd's SplitMix64 initialiser, so nothing large is committed, run at
score threshold 0.05) or, for a case with ``model``, a float model committed
to the repository (``models/small.safetensors``, run at its config's own
score threshold), on inputs that ``fourd trace --inputs-only`` regenerates
from ``../shared/data`` or a simulator seed (the same case definitions as
``fourd golden``: harness/src/golden.rs). This package runs them and writes,
per case:

- ``torch.json``: per-layer summaries over the case's frames (elements, mean,
  RMS, min, max, in f64; a name recorded several times per step, the TAM
  layers per pair and the image layers per camera, is one summary, as fourd
  accumulates it), plus what was run;
- ``torch.safetensors``: per frame the current scan's class (I16, -1 void)
  and track id (I32) per input point.

``fourd golden --check`` compares fourd's f32 path against these (the parity
bound) and its int8 path against both; ``--check`` here re-runs PyTorch and
fails, naming each drift, when the committed files no longer match the code.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path

import torch
from safetensors import safe_open
from safetensors.torch import load_file, save_file

from .config import Config
from .model import FourDFormer
from .parity import load_trace, step_clip, trace_steps
from .record import Recorder
from .weights import load_fourd


# The score threshold of the seeded (untrained) model: at the configs' 0.3 it
# would predict void almost everywhere (fourd's SEEDED_SCORE_THRESHOLD).
SEEDED_SCORE_THRESHOLD = 0.05


@dataclass(frozen=True)
class Case:
    name: str
    config: str
    classes: str
    source: list  # fourd trace source arguments
    # A float model (fourd safetensors) relative to the repository root; None:
    # the seeded model of `config` with `seed`.
    model: str | None = None
    # Seed of the seeded model (recorded, and unused, with `model`).
    seed: int = 0

    @property
    def score_threshold(self) -> float:
        """The seeded threshold for the seeded model, the config's own for a trained one."""
        return Config.load(self.config).score_threshold if self.model else SEEDED_SCORE_THRESHOLD


# The cases of harness/src/golden.rs (kept in step by tests/golden.rs on the
# Rust side, which reads the `source` field written here).
CASES = {
    "sim": Case("sim", "embedded", "nuscenes", ["--sim", "7", "--frames", "2", "--cameras", "1", "--max-points", "12288"]),
    "kitti": Case(
        "kitti",
        "embedded",
        "semantickitti",
        ["--semantickitti", "{data}/semantickitti/sequences/00", "--frames", "3", "--max-points", "32768"],
    ),
    "tiny_sim": Case("tiny_sim", "tiny", "nuscenes", ["--sim", "7", "--frames", "2", "--cameras", "1", "--max-points", "4096"]),
    "trained_sim": Case(
        "trained_sim",
        "small",
        "nuscenes",
        ["--sim", "1001", "--frames", "3", "--cameras", "1", "--max-points", "16384"],
        model="models/small.safetensors",
    ),
}

# Largest change of a layer statistic between the committed file and a
# re-run, relative to the layer's RMS: the same code on another machine or
# torch build may reassociate f32 sums (the parity bound's f32 term), so not 0.
LAYER_REL_TOLERANCE = 1e-4
# Largest fraction of per-point classes / track ids that may change.
LABEL_TOLERANCE = 1e-3


def repo_root() -> Path:
    return Path(__file__).resolve().parents[2]


def fourd_bin() -> str:
    b = os.environ.get("FOURD_BIN")
    if b:
        return b
    for p in ("target/debug/fourd", "target/release/fourd"):
        q = repo_root() / p
        if q.exists():
            return str(q)
    raise FileNotFoundError("no fourd binary: set FOURD_BIN or build it (cargo build --profile test -p fourd-harness)")


def data_dir() -> Path:
    return Path(os.environ.get("FOURD_DATA", repo_root().parent / "shared" / "data"))


def run_fourd(*args: str) -> None:
    r = subprocess.run([fourd_bin(), *args], capture_output=True, text=True)
    if r.returncode != 0:
        raise RuntimeError(f"fourd {' '.join(args)} failed:\n{r.stderr.strip()}")


def seeded_weights(case: Case, out: Path) -> None:
    run_fourd("init-model", "--config", case.config, "--classes", case.classes, "--seed", str(case.seed), "--out", str(out))


def case_weights(case: Case, work: Path) -> dict:
    """The case's fourd float tensors: the committed model file (its metadata
    must name the case's config), or the seeded model from ``fourd init-model``."""
    if case.model is None:
        out = work / f"{case.name}.weights.safetensors"
        seeded_weights(case, out)
        return load_file(str(out))
    path = repo_root() / case.model
    with safe_open(str(path), framework="pt") as f:
        named = (f.metadata() or {}).get("fourd.config")
    if named != case.config:
        raise ValueError(f"{path}: a {named!r} model (fourd.config), the case's config is {case.config!r}")
    return load_file(str(path))


def case_inputs(case: Case, out: Path, data: Path) -> None:
    src = [a.replace("{data}", str(data)) for a in case.source]
    run_fourd(
        "trace", "--inputs-only", "--config", case.config, "--classes", case.classes,
        "--score-threshold", str(case.score_threshold), *src, "--out", str(out),
    )


def summarise(steps: list[dict]) -> list[dict]:
    """Per-layer summaries over every step, names without ``#k``, in first-seen order."""
    acc: dict[str, list] = {}
    for layers in steps:
        for key, t in layers.items():
            name = key.split("#", 1)[0]
            x = t.detach().to(torch.float64).reshape(-1)
            a = acc.setdefault(name, [0, 0.0, 0.0, math.inf, -math.inf])
            a[0] += x.numel()
            if x.numel():
                a[1] += float(x.sum())
                a[2] += float((x * x).sum())
                a[3] = min(a[3], float(x.min()))
                a[4] = max(a[4], float(x.max()))
    out = []
    for name, (k, s, s2, lo, hi) in acc.items():
        kf = max(k, 1)
        out.append({"name": name, "elements": k, "mean": s / kf, "rms": math.sqrt(s2 / kf), "min": lo, "max": hi})
    return out


def run_case(case: Case, data: Path, work: Path):
    """(summary json, per-frame outputs) of one case."""
    inputs = work / f"{case.name}.inputs.safetensors"
    weights = case_weights(case, work)
    case_inputs(case, inputs, data)
    cfg = Config.load(case.config).with_classes(case.classes)
    model = FourDFormer(cfg).eval()
    load_fourd(model, weights)
    tensors, meta = load_trace(str(inputs))
    steps, frames = [], {}
    for i in range(trace_steps(meta, tensors)):
        clip = step_clip(tensors, i, cfg)
        rec = Recorder()
        o = model.step(clip, rec, score_threshold=case.score_threshold)
        n = clip.current.points.shape[0]
        frames[f"frame{i}.class"] = o.cls[:n].to(torch.int16).contiguous()
        frames[f"frame{i}.track_id"] = o.track_id[:n].to(torch.int32).contiguous()
        steps.append(rec.layers)
    summary = {
        "case": case.name,
        "config": case.config,
        "classes": case.classes,
        "model": case.model or "seeded",
        "seed": case.seed,
        "score_threshold": case.score_threshold,
        "source": case.source,
        "frames": len(steps),
        "producer": f"fourd_torch (torch {torch.__version__})",
        "layers": summarise(steps),
    }
    return summary, frames


def compare(case: str, want: dict, got: dict, want_out: dict, got_out: dict) -> list[str]:
    """Every drift between a committed case and a re-run, as messages."""
    errs = []
    wl = {l["name"]: l for l in want["layers"]}
    gl = {l["name"]: l for l in got["layers"]}
    if list(wl) != list(gl):
        errs.append(f"{case}: layer list differs ({len(wl)} committed, {len(gl)} now; "
                    f"missing {sorted(set(wl) - set(gl))[:5]}, new {sorted(set(gl) - set(wl))[:5]})")
    for name in wl.keys() & gl.keys():
        w, g = wl[name], gl[name]
        if w["elements"] != g["elements"]:
            errs.append(f"{case}: {name}: {g['elements']} elements, committed {w['elements']}")
            continue
        scale = max(w["rms"], 1e-30)
        for k in ("mean", "rms"):
            if not abs(w[k] - g[k]) <= LAYER_REL_TOLERANCE * scale:
                errs.append(f"{case}: {name}.{k} {g[k]:.9g}, committed {w[k]:.9g} (rms {w['rms']:.3g})")
    for key in sorted(want_out):
        if key not in got_out or want_out[key].shape != got_out[key].shape:
            errs.append(f"{case}: {key}: missing or resized")
            continue
        diff = float((want_out[key].to(torch.int64) != got_out[key].to(torch.int64)).float().mean())
        if diff > LABEL_TOLERANCE:
            errs.append(f"{case}: {key}: {diff:.2%} of points differ (tolerance {LABEL_TOLERANCE:.1%})")
    return errs


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m fourd_torch.golden")
    mode = ap.add_mutually_exclusive_group(required=True)
    mode.add_argument("--update", action="store_true")
    mode.add_argument("--check", action="store_true")
    ap.add_argument("--cases", default=",".join(CASES))
    ap.add_argument("--golden", default=str(repo_root() / "golden"))
    ap.add_argument("--data", default=str(data_dir()))
    a = ap.parse_args(argv)
    errs = []
    with tempfile.TemporaryDirectory() as tmp:
        for name in a.cases.split(","):
            if name not in CASES:
                print(f"error: unknown case {name!r}: use {', '.join(CASES)}", file=sys.stderr)
                return 2
            case = CASES[name]
            d = Path(a.golden) / name
            try:
                summary, frames = run_case(case, Path(a.data), Path(tmp))
            except (RuntimeError, FileNotFoundError, ValueError) as e:
                print(f"error: case {name}: {e}", file=sys.stderr)
                return 1
            if a.update:
                d.mkdir(parents=True, exist_ok=True)
                (d / "torch.json").write_text(json.dumps(summary, indent=1) + "\n")
                save_file(frames, str(d / "torch.safetensors"), metadata={"case": name})
                print(f"{name}: wrote {d}/torch.json ({len(summary['layers'])} layers), torch.safetensors")
            else:
                try:
                    want = json.loads((d / "torch.json").read_text())
                    want_out = load_file(str(d / "torch.safetensors"))
                except (OSError, ValueError) as e:
                    print(f"error: {d}: {e}", file=sys.stderr)
                    return 1
                e = compare(name, want, summary, want_out, frames)
                errs += e
                print(f"{name}: {'ok' if not e else f'{len(e)} drifts'}")
    for e in errs:
        print(f"drift: {e}", file=sys.stderr)
    return 1 if errs else 0


if __name__ == "__main__":
    sys.exit(main())
