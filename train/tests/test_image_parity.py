"""fourd's f32 image layers (``fourd trace`` files) vs fourd_torch's ImageEncoder.

Traces are read from ``$FOURD_TRACES`` (default ``/work/traces``, used once
``READY`` exists): ``{config}_seeded.safetensors`` holds the weights in
fourd's format, ``{config}_{source}.safetensors`` the camera inputs and
every observed layer (train/CONTRACT.md). The k-th RGB camera of a step
(camera order) is observed as ``image.*`` with the suffix ``""``, ``#1``,
``#2``, ... (the Recorder / trace rule for repeated names).

Run as a script for the full table::

    PYTHONPATH=train python train/tests/test_image_parity.py [TRACE_DIR]
"""

from __future__ import annotations

import json
import os
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
import torch
from safetensors import safe_open
from safetensors.torch import load_file, save_file

from fourd_torch import weights
from fourd_torch.config import Config
from fourd_torch.image import ImageEncoder, layer_names
from fourd_torch.record import Recorder
from fourd_torch.resize import resize_to_config

torch.set_num_threads(2)

TRACES = Path(os.environ.get("FOURD_TRACES", "/work/traces"))
# f32 summation-order noise through up to 60 convs; a wrong convention
# (padding, alignment, normalisation, layout) gives 1e-2 .. 1.
REL_TOL = 1e-4


@dataclass
class LayerDiff:
    step: int
    camera: int
    name: str
    shape: tuple[int, ...]
    rel: float  # ||ours - fourd|| / ||fourd||
    max_abs: float


def rel_rms(a: torch.Tensor, b: torch.Tensor) -> float:
    """``||a - b|| / ||b||`` in f64 (0 when both are 0)."""
    a, b = a.double(), b.double()
    nb = b.norm().item()
    nd = (a - b).norm().item()
    return nd / nb if nb > 0 else (0.0 if nd == 0 else float("inf"))


def suffix(k: int) -> str:
    return "" if k == 0 else f"#{k}"


class Trace:
    """A trace file read lazily (the embedded ones are up to 2 GB)."""

    def __init__(self, path: Path):
        self.path = Path(path)
        self._f = safe_open(str(path), "pt")
        meta = self._f.metadata() or {}
        self.cfg = Config.from_dict(json.loads(meta["fourd.config"]))
        self.info = json.loads(meta.get("fourd.trace", "{}"))
        self.keys = set(self._f.keys())

    def __contains__(self, k: str) -> bool:
        return k in self.keys

    def __iter__(self):
        return iter(self.keys)

    def __getitem__(self, k: str) -> torch.Tensor:
        return self._f.get_tensor(k)

    def model_path(self) -> Path:
        """The weights the trace ran (its ``model`` entry, relative to the
        trace's folder when the recorded path does not exist)."""
        m = Path(self.info["model"])
        return m if m.exists() else self.path.parent / m.name


def read_meta(path: Path) -> tuple[Config, dict]:
    t = Trace(path)
    return t.cfg, t.info


def camera_layers(t: dict, step: int, names: list[str]) -> list[tuple[int, bool, dict[str, str]]]:
    """Per camera of step ``step`` in camera order: ``(index, has rgb,
    {layer name: trace key})``. An RGB camera observes every ``image.*``
    layer, one with precomputed maps only ``image.i4`` / ``image.i8``; a
    repeated name gets ``#k`` (k = earlier observations in the step)."""
    seen: dict[str, int] = {}
    out = []
    c = 0
    while any(k.startswith(f"s{step}.camera{c}.") for k in t):
        rgb = f"s{step}.camera{c}.rgb" in t
        keys = {}
        for n in names if rgb else ["image.i4", "image.i8"]:
            keys[n] = f"s{step}.layer.{n}{suffix(seen.get(n, 0))}"
            seen[n] = seen.get(n, 0) + 1
        out.append((c, rgb, keys))
        c += 1
    return out


def compare_trace(
    trace: Path, model: Path | None = None, steps: int | None = None, cameras: int | None = None
) -> list[LayerDiff]:
    """Every ``image.*`` layer of the RGB cameras of a trace, ours vs fourd's
    (``model``: the fourd weights, default the trace's ``model`` entry;
    ``steps`` / ``cameras``: only the first so many, default all). The
    observed name order is checked for every camera of the compared steps."""
    t = Trace(trace)
    cfg, info = t.cfg, t.info
    model = t.model_path() if model is None else model
    enc = weights.load_fourd(ImageEncoder(cfg), load_file(str(model)), prefix="image.").eval()
    names = layer_names(cfg)
    n_steps = info.get("steps") or 1 + max(int(k[1:].split(".")[0]) for k in t)
    rows: list[LayerDiff] = []
    for i in range(n_steps if steps is None else min(steps, n_steps)):
        cams = camera_layers(t, i, names)
        if "layers" in info:
            # The list may hold raw names or trace keys (``#k``): compare raw.
            observed = [n.split("#")[0] for n in info["layers"][i] if n.split("#")[0] in set(names)]
            want = [n for _, _, keys in cams for n in keys]
            assert observed == want, f"step {i}: observed image layers differ from the expected order"
        for c, rgb, keys in cams[:cameras]:
            if not rgb:
                continue
            rec = Recorder()
            with torch.no_grad():
                enc(t[f"s{i}.camera{c}.rgb"], rec)
            for n in names:
                ref = t[keys[n]]
                ours = rec.layers[n]
                assert tuple(ours.shape) == tuple(ref.shape), (n, ours.shape, ref.shape)
                rows.append(
                    LayerDiff(i, c, n, tuple(ref.shape), rel_rms(ours, ref),
                              (ours.double() - ref.double()).abs().max().item())
                )
    return rows


def resize_diffs(trace: Path) -> list[tuple[int, int, int, float]]:
    """``(step, camera, max |ours - fourd| in u8 levels, fraction of differing
    values)`` for every camera with a ``.source`` image."""
    t = Trace(trace)
    cfg = t.cfg
    out = []
    for k in sorted(t):
        if k.endswith(".source"):
            step, cam = k.split(".")[:2]
            ours = resize_to_config(t[k], cfg).to(torch.int32)
            ref = t[k[: -len("source")] + "rgb"].to(torch.int32)
            d = (ours - ref).abs()
            out.append((int(step[1:]), int(cam[len("camera"):]), int(d.max()), float((d > 0).float().mean())))
    return out


def _traces(root: Path) -> list[Path]:
    """Trace files (``fourd.format`` = ``fourd-trace/1``) under ``root``."""
    out = []
    for p in sorted(root.glob("*.safetensors")):
        with safe_open(str(p), "pt") as f:
            if (f.metadata() or {}).get("fourd.format", "").startswith("fourd-trace"):
                out.append(p)
    return out


def _ready() -> bool:
    return (TRACES / "READY").exists()


# ---- the comparison itself, on a synthetic trace (always runs) ----------------

def test_compare_trace_on_own_trace(tmp_path):
    """The comparison machinery on a trace written by this encoder: two
    cameras (names ``#1``), 0 error; a tampered layer is found."""
    from test_image import cfg_for  # noqa: E402  (same directory)

    cfg = cfg_for("tiny")
    torch.manual_seed(0)
    enc = ImageEncoder(cfg).eval()
    w, h = cfg.capacities.max_image
    gen = torch.Generator().manual_seed(0)
    t, observed = {}, []
    rec = Recorder()
    for c in range(2):
        rgb = torch.randint(0, 256, (h, w, 3), dtype=torch.uint8, generator=gen)
        t[f"s0.camera{c}.rgb"] = rgb
        with torch.no_grad():
            enc(rgb, rec)
    for k in rec.order:
        t[f"s0.layer.{k}"] = rec.layers[k]
    cfg_json = json.dumps({**{f: getattr(cfg, f) for f in cfg.__dataclass_fields__ if f != "capacities"},
                           "capacities": cfg.capacities.__dict__})
    meta = {"fourd.config": cfg_json,
            "fourd.trace": json.dumps({"steps": 1, "cameras": [2], "layers": [["input.points"] + rec.order]})}
    save_file(t, str(tmp_path / "tiny_sim.safetensors"), metadata=meta)
    model = {f"image.{k}": v for k, v in weights.to_fourd(enc.state_dict()).items()}
    save_file(model, str(tmp_path / "tiny_seeded.safetensors"))
    rows = compare_trace(tmp_path / "tiny_sim.safetensors", tmp_path / "tiny_seeded.safetensors")
    assert len(rows) == 2 * len(layer_names(cfg))
    assert max(r.rel for r in rows) < 1e-6
    t["s0.layer.image.fpn.p3#1"] = t["s0.layer.image.fpn.p3#1"] * 1.01
    save_file(t, str(tmp_path / "tiny_sim.safetensors"), metadata=meta)
    rows = compare_trace(tmp_path / "tiny_sim.safetensors", tmp_path / "tiny_seeded.safetensors")
    bad = [(r.camera, r.name) for r in rows if r.rel > REL_TOL]
    assert bad == [(1, "image.fpn.p3")]


# ---- fourd's traces ---------------------------------------------------------

TRACE_FILES = _traces(TRACES) if _ready() else []


@pytest.mark.skipif(not _ready(), reason=f"no fourd traces ({TRACES}/READY missing)")
@pytest.mark.parametrize("trace", TRACE_FILES, ids=[p.stem for p in TRACE_FILES])
def test_image_layers_match_fourd(trace):
    # Step 0, camera 0 only unless FOURD_PARITY_ALL=1 (the encoder has no
    # state; every camera is the same code; the script runs everything).
    full = bool(os.environ.get("FOURD_PARITY_ALL"))
    rows = compare_trace(trace, steps=None if full else 1, cameras=None if full else 1)
    if not rows:
        pytest.skip(f"{trace.name}: no RGB cameras")
    worst = max(rows, key=lambda r: r.rel)
    bad = [(r.step, r.camera, r.name, f"{r.rel:.2e}") for r in rows if not r.rel < REL_TOL]
    assert not bad, f"worst {worst}; over {REL_TOL}: {bad[:20]}"


@pytest.mark.skipif(not _ready(), reason=f"no fourd traces ({TRACES}/READY missing)")
@pytest.mark.parametrize("trace", TRACE_FILES, ids=[p.stem for p in TRACE_FILES])
def test_resize_matches_fourd(trace):
    d = resize_diffs(trace)
    if not d:
        pytest.skip(f"{trace.name}: no .source images")
    assert max(x[2] for x in d) == 0, d


def main(root: Path) -> None:
    for trace in _traces(root):
        rows = compare_trace(trace)
        print(f"\n== {trace.name} ({len(rows)} layer comparisons)")
        if not rows:
            print("   no RGB cameras")
        per = {}
        for r in rows:
            if r.name not in per or r.rel > per[r.name].rel:
                per[r.name] = r
        for r in sorted(per.values(), key=lambda r: -r.rel):
            print(f"   {r.name:32s} {str(list(r.shape)):16s} rel {r.rel:.3e}  max|d| {r.max_abs:.3e}"
                  f"  (step {r.step} camera {r.camera})")
        for s, c, m, frac in resize_diffs(trace):
            print(f"   resize s{s}.camera{c}: max |d| = {m} levels, {100 * frac:.3f} % of values differ")


if __name__ == "__main__":
    main(Path(sys.argv[1]) if len(sys.argv) > 1 else TRACES)
