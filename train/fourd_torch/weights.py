"""fourd float safetensors <-> torch state_dict, for the whole model.

Rule by rank (names are the same on both sides, docs/tensors.md):

- 4-D tensors are conv2d weights: torch ``[c_out, c_in, kh, kw]`` <-> fourd
  ``[c_out, kh, kw, c_in]`` (``permute(0, 2, 3, 1)`` / ``permute(0, 3, 1, 2)``);
- every other rank is copied unchanged (linear ``[c_out, c_in]``, sparse conv
  ``[c_out, K, c_in]``, biases, LayerNorm, embeddings, ``alpha``);
- BatchNorm groups ``{layer}.bn.{weight, bias, running_mean, running_var,
  num_batches_tracked}`` are folded into ``{layer}.weight`` / ``{layer}.bias``
  (eval-mode BN: ``s = gamma / sqrt(var + eps)`` per output channel = dim 0,
  ``w' = w * s``, ``b' = (b - mean) * s + beta``, ``b = 0`` when the layer has
  no bias; gamma 1 / beta 0 for ``affine=False``), in f64 with one rounding
  to f32, so the fourd file holds exactly the docs/tensors.md names. This is
  fourd-quant's ``fold_batch_norms`` (quant/src/bn_fold.rs) except that eps
  is the f64 ``1e-5`` torch's BatchNorm uses, where fourd widens the f32
  ``1e-5`` (a 2.5e-14 difference in ``var + eps``: at most 1 ulp, rarely).

``from_fourd`` gives a state_dict without any ``bn`` entry; ``load_fourd``
loads it into a module after replacing every ``*.bn`` BatchNorm submodule
with ``nn.Identity`` (exact: no eps, no rounding).
"""

from __future__ import annotations

from typing import Mapping

import torch
from torch import nn

BN_EPS = 1e-5
BN_KEYS = ("weight", "bias", "running_mean", "running_var", "num_batches_tracked")


def _is_bn(key: str) -> bool:
    return key.startswith("bn.") or ".bn." in key


def _join(layer: str, leaf: str) -> str:
    return f"{layer}.{leaf}" if layer else leaf


def _bn_groups(sd: Mapping[str, torch.Tensor]) -> dict[str, dict[str, torch.Tensor]]:
    """``{layer: {bn leaf: tensor}}`` (``layer`` "" for a module's own ``bn``)."""
    groups: dict[str, dict[str, torch.Tensor]] = {}
    for k, v in sd.items():
        if not _is_bn(k):
            continue
        head, _, leaf = k.rpartition(".")
        if (head == "bn" or head.endswith(".bn")) and leaf in BN_KEYS:
            groups.setdefault(head[: -len("bn")].rstrip("."), {})[leaf] = v
        else:
            raise ValueError(f"unexpected BatchNorm entry {k!r}")
    return groups


def fold_bn(
    weight: torch.Tensor,
    bias: torch.Tensor | None,
    bn: Mapping[str, torch.Tensor],
    eps: float = BN_EPS,
) -> tuple[torch.Tensor, torch.Tensor]:
    """``(w', b')`` of a layer followed by eval-mode BN (output channels on dim 0),
    computed in f64 and rounded once to f32."""
    for k in ("running_mean", "running_var"):
        if k not in bn:
            raise ValueError(f"BatchNorm group without {k!r}")
    c = weight.shape[0]
    w = weight.detach().to(torch.float64)
    b = torch.zeros(c, dtype=torch.float64) if bias is None else bias.detach().to(torch.float64)
    # affine=False BatchNorm: gamma 1, beta 0 (as fourd-quant's fold).
    gamma = bn["weight"].detach().to(torch.float64) if "weight" in bn else torch.ones(c, dtype=torch.float64)
    beta = bn["bias"].detach().to(torch.float64) if "bias" in bn else torch.zeros(c, dtype=torch.float64)
    mean = bn["running_mean"].detach().to(torch.float64)
    var = bn["running_var"].detach().to(torch.float64)
    for name, t in (("weight", gamma), ("bias", beta), ("running_mean", mean), ("running_var", var)):
        if t.shape != (c,):
            raise ValueError(f"bn.{name} has shape {list(t.shape)}, layer has {c} output channels")
    s = gamma / torch.sqrt(var + eps)
    w2 = w * s.reshape((c,) + (1,) * (w.dim() - 1))
    b2 = (b - mean) * s + beta
    return w2.to(torch.float32), b2.to(torch.float32)


def to_fourd(state_dict: Mapping[str, torch.Tensor], eps: float = BN_EPS) -> dict[str, torch.Tensor]:
    """A torch state_dict (possibly with ``{layer}.bn.*``) -> fourd's tensors
    (f32, contiguous, fourd layouts, BN folded)."""
    groups = _bn_groups(state_dict)
    out: dict[str, torch.Tensor] = {}
    for k, v in state_dict.items():
        if _is_bn(k):
            continue
        out[k] = v.detach().to(torch.float32)
    for layer, bn in groups.items():
        wk, bk = _join(layer, "weight"), _join(layer, "bias")
        if wk not in state_dict:
            raise ValueError(f"BatchNorm {_join(layer, 'bn')} has no layer weight {wk!r}")
        out[wk], out[bk] = fold_bn(state_dict[wk], state_dict.get(bk), bn, eps)
    for k, v in out.items():
        if v.dim() == 4:
            v = v.permute(0, 2, 3, 1)
        out[k] = v.contiguous().clone()
    return out


def from_fourd(tensors: Mapping[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """fourd's tensors -> a torch state_dict (no ``bn`` entries)."""
    out: dict[str, torch.Tensor] = {}
    for k, v in tensors.items():
        if v.dim() == 4:
            v = v.permute(0, 3, 1, 2)
        out[k] = v.contiguous().clone()
    return out


def strip_bn(module: nn.Module) -> nn.Module:
    """Replaces every BatchNorm submodule named ``bn`` with ``nn.Identity``
    (in place; the weights are then the folded ones)."""
    targets = [
        name
        for name, m in module.named_modules()
        if name.rpartition(".")[2] == "bn" and isinstance(m, nn.modules.batchnorm._BatchNorm)
    ]
    for name in targets:
        parent_name, _, leaf = name.rpartition(".")
        parent = module.get_submodule(parent_name) if parent_name else module
        setattr(parent, leaf, nn.Identity())
    return module


def load_fourd(module: nn.Module, tensors: Mapping[str, torch.Tensor], prefix: str = "") -> nn.Module:
    """Loads fourd tensors (names with ``prefix``, e.g. ``"image."``, which is
    removed; names without it are ignored) into ``module``, BN set to identity.
    Strict: every parameter of ``module`` must be given and nothing else."""
    sd = from_fourd({k[len(prefix):]: v for k, v in tensors.items() if k.startswith(prefix)})
    strip_bn(module)
    module.load_state_dict(sd, strict=True)
    return module
