"""Layer-by-layer comparison with a ``fourd trace`` file (CONTRACT.md).

``compare_layers(trace_layers, mine, prefix)`` is the reusable part: both
dicts map fourd layer names (``lidar.stem.conv1``, ``image.i4#1``, ...) to
tensors in fourd's layout; every trace layer whose name starts with
``prefix`` (a string or a tuple of strings) is compared with the same name
in ``mine`` by the relative RMS error ``||a - b|| / ||b||`` (``b`` = fourd;
``||a||`` when ``||b|| = 0``; ``inf`` when the layer is missing or the
shapes differ).

Also here: reading a trace (:func:`load_trace`, :func:`step_layers`,
:func:`step_clip`), loading fourd's float weights into a module
(:func:`load_weights`), and ``python -m fourd_torch.parity TRACE WEIGHTS``,
which runs the LiDAR backbone on every step and prints the table.
"""

from __future__ import annotations

import json
import math
import sys
from types import SimpleNamespace
from collections.abc import Mapping
from typing import Iterable, Optional, Union

import torch

from .clip import Camera, Clip, Scan
from .config import Config

Prefix = Union[str, tuple]


def rel_rms(a: torch.Tensor, b: torch.Tensor) -> float:
    """``||a - b|| / ||b||`` in f64 (``||a||`` if ``b`` is all zero; ``inf``
    for a shape mismatch; NaN anywhere gives NaN unless both are NaN at
    the same places)."""
    if tuple(a.shape) != tuple(b.shape):
        return math.inf
    a = a.detach().to(torch.float64).reshape(-1)
    b = b.detach().to(torch.float64).reshape(-1)
    both_nan = torch.isnan(a) & torch.isnan(b)
    a = torch.where(both_nan, torch.zeros_like(a), a)
    b = torch.where(both_nan, torch.zeros_like(b), b)
    nb = float(torch.linalg.vector_norm(b))
    diff = float(torch.linalg.vector_norm(a - b))
    if nb == 0.0:
        return diff
    return diff / nb


def compare_layers(
    trace_layers: dict, mine: dict, prefix: Prefix, order: Optional[list] = None
) -> list[tuple[str, float]]:
    """``[(name, rel_rms)]`` for every layer of ``trace_layers`` whose name
    starts with ``prefix``, in ``order`` (the trace's observed order, see
    :func:`layer_order`; default the mapping's key order, which for a
    safetensors file is alphabetical); ``inf`` where ``mine`` lacks the
    layer or its shape differs."""
    out = []
    names = list(trace_layers.keys()) if order is None else [n for n in order if n in trace_layers]
    for name in names:
        if not name.startswith(prefix):
            continue
        a = mine.get(name)
        out.append((name, math.inf if a is None else rel_rms(a, trace_layers[name])))
    return out


def extra_layers(trace_layers: dict, mine: dict, prefix: Prefix) -> list[str]:
    """Names of ``mine`` under ``prefix`` that the trace does not have."""
    return [n for n in mine if n.startswith(prefix) and n not in trace_layers]


def format_table(rows: Iterable[tuple[str, float]], worst: Optional[int] = None) -> str:
    rows = list(rows)
    if worst is not None:
        rows = sorted(rows, key=lambda r: -r[1] if not math.isnan(r[1]) else -math.inf)[:worst]
    w = max((len(n) for n, _ in rows), default=4)
    return "\n".join(f"{n:<{w}}  {r:.3e}" for n, r in rows)


# ------------------------------------------------------------------ trace ----


class LazyTensors(Mapping):
    """A read-only mapping over a safetensors file that reads each tensor
    when it is asked for (traces with cameras are gigabytes)."""

    def __init__(self, path: str, prefix: str = "", keys=None, handle=None):
        from safetensors import safe_open

        self._f = handle if handle is not None else safe_open(path, framework="pt")
        self._path, self._prefix = path, prefix
        all_keys = list(self._f.keys()) if keys is None else keys
        self._keys = [k[len(prefix) :] for k in all_keys if k.startswith(prefix)]
        self._set = set(self._keys)

    def metadata(self) -> dict:
        return dict(self._f.metadata() or {})

    def sub(self, prefix: str) -> "LazyTensors":
        """The tensors under ``prefix`` (stripped), still lazy."""
        full = [self._prefix + k for k in self._keys]
        return LazyTensors(self._path, self._prefix + prefix, keys=full, handle=self._f)

    def __getitem__(self, k):
        if k not in self._set:
            raise KeyError(k)
        return self._f.get_tensor(self._prefix + k)

    def __iter__(self):
        return iter(self._keys)

    def __len__(self):
        return len(self._keys)

    def __contains__(self, k):
        return k in self._set


def load_trace(path: str) -> tuple[LazyTensors, dict]:
    """``(tensors, metadata)`` of a safetensors file (tensors read lazily);
    the JSON metadata values (``fourd.config``, ``fourd.trace``) are
    parsed."""
    tensors = LazyTensors(path)
    meta = tensors.metadata()
    for k, v in list(meta.items()):
        if k in ("fourd.config", "fourd.trace"):
            try:
                meta[k] = json.loads(v)
            except (TypeError, ValueError):
                pass
    return tensors, meta


def config_from_json(d) -> Config:
    """A :class:`Config` from ``fourd config --json`` output (tolerant of
    extra keys); falls back to a namespace with the fields the LiDAR side
    reads when the JSON does not carry the whole config."""
    if isinstance(d, str):
        return Config.load(d)
    try:
        return Config.from_dict({k: v for k, v in d.items() if k in Config.__dataclass_fields__})
    except (KeyError, TypeError):
        c = d.get("capacities", {})
        return SimpleNamespace(
            name=d.get("name"),
            d_model=d["d_model"],
            widths=tuple(d["widths"]),
            voxel_size=d.get("voxel_size", 0.1),
            max_range=d.get("max_range", 80.0),
            capacities=SimpleNamespace(
                max_points=c.get("max_points", 1 << 30), max_image=tuple(c.get("max_image", (0, 0)))
            ),
        )


def trace_steps(meta: dict, tensors: dict) -> int:
    t = meta.get("fourd.trace")
    if isinstance(t, dict) and "steps" in t:
        return int(t["steps"])
    return len({k.split(".", 1)[0] for k in tensors if k.startswith("s")})


def step_layers(tensors: dict, step: int) -> dict:
    """The layer outputs of step ``step``, keyed by fourd layer name."""
    p = f"s{step}.layer."
    if isinstance(tensors, LazyTensors):
        return tensors.sub(p)
    return {k[len(p) :]: v for k, v in tensors.items() if k.startswith(p)}


def layer_order(meta: dict, step: int) -> Optional[list[str]]:
    t = meta.get("fourd.trace")
    if isinstance(t, dict) and "layers" in t:
        return list(t["layers"][step])
    return None


def step_clip(tensors: dict, step: int, cfg=None) -> Clip:
    """The clip of step ``step``; each camera's ``i4`` is the trace's
    ``image.i4`` (``#c`` for camera c > 0), so the LiDAR side can be
    checked on its own."""
    p = f"s{step}."

    def scan(which):
        if f"{p}{which}.points" not in tensors:
            return None
        return Scan(
            points=tensors[f"{p}{which}.points"],
            pose=tensors[f"{p}{which}.pose"],
            time=float(tensors[f"{p}{which}.time"].reshape(-1)[0]),
        )

    layers = step_layers(tensors, step)
    cams = []
    c = 0
    while f"{p}camera{c}.intrinsic" in tensors:
        rgb = tensors.get(f"{p}camera{c}.rgb")
        if rgb is not None:
            h, w = int(rgb.shape[0]), int(rgb.shape[1])
        else:
            w, h = cfg.capacities.max_image
        i4 = layers.get("image.i4" if c == 0 else f"image.i4#{c}")
        i8 = layers.get("image.i8" if c == 0 else f"image.i8#{c}")
        cams.append(
            Camera(
                intrinsic=tensors[f"{p}camera{c}.intrinsic"],
                lidar_to_camera=tensors[f"{p}camera{c}.lidar_to_camera"],
                width=w,
                height=h,
                rgb=rgb,
                i4=i4,
                i8=i8,
            )
        )
        c += 1
    return Clip(current=scan("current"), previous=scan("previous"), cameras=cams)


def load_weights(module: torch.nn.Module, tensors: dict, prefix: str) -> None:
    """Loads fourd float tensors ``{prefix}{name}`` into ``module``
    (strict: every parameter present, no extra ``prefix`` tensor)."""
    sd = {k[len(prefix) :]: tensors[k] for k in tensors.keys() if k.startswith(prefix)}
    module.load_state_dict(sd, strict=True)


# ------------------------------------------------------------------ LiDAR ----


def run_lidar_step(model, tensors: dict, step: int, cfg):
    """Runs points.py + the LiDAR backbone on step ``step`` of a trace;
    returns ``(recorder, features)``."""
    from .points import prepare_points
    from .record import Recorder

    clip = step_clip(tensors, step, cfg)
    pp = prepare_points(clip, cfg)
    rec = Recorder()
    with torch.no_grad():
        out = model(pp.features, cameras=clip.cameras, rec=rec)
    return rec, out


LIDAR_PREFIX = ("input.points", "lidar.")


def trace_model(meta: dict) -> Optional[str]:
    """The float model the trace was made with (``fourd.trace`` "model")."""
    t = meta.get("fourd.trace")
    return t.get("model") if isinstance(t, dict) else None


def lidar_parity(trace_path: str, weights_path: Optional[str] = None, max_steps: Optional[int] = None):
    """``(per-step rows, per-step order problems)`` for one trace (its
    first ``max_steps`` steps, default all); the weights default to the
    trace's own model file."""
    from .lidar import LidarBackbone

    tensors, meta = load_trace(trace_path)
    weights_path = weights_path or trace_model(meta)
    cfg = config_from_json(meta["fourd.config"])
    model = LidarBackbone(cfg).eval()
    load_weights(model, LazyTensors(weights_path), "lidar.")
    rows, orders = [], []
    steps = trace_steps(meta, tensors)
    for i in range(steps if max_steps is None else min(steps, max_steps)):
        rec, _ = run_lidar_step(model, tensors, i, cfg)
        ref = step_layers(tensors, i)
        order = layer_order(meta, i)
        rows.append(compare_layers(ref, rec.layers, LIDAR_PREFIX, order))
        mine = [n for n in rec.order if n.startswith(LIDAR_PREFIX)]
        if order is not None:
            theirs = [n for n in order if n.startswith(LIDAR_PREFIX)]
            orders.append(None if theirs == mine else (theirs, mine))
        else:
            orders.append(None)
    return rows, orders


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if len(argv) not in (1, 2):
        print("usage: python -m fourd_torch.parity TRACE.safetensors [WEIGHTS.safetensors]")
        return 2
    torch.set_num_threads(2)
    rows, orders = lidar_parity(argv[0], argv[1] if len(argv) > 1 else None)
    for i, (r, o) in enumerate(zip(rows, orders)):
        print(f"step {i}: {len(r)} layers, worst:")
        print(format_table(r, worst=8))
        if o is not None:
            print("  layer order differs")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
