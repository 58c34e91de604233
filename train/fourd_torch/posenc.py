"""Positional encoding E of voxel centres (paper §3.2, "Positional Encodings").

For a centre p = (x, y, z) in metres (frame t's sensor frame) and D channels
(D % 4 == 0, R = D / 4):

    E[0R:1R] = sin(2 pi B p)      Fourier features of xyz (Tancik et al.), B: [R, 3]
    E[1R:2R] = cos(2 pi B p)
    E[2R:3R] = sin(2 pi f |p|)    depth features, f: [R]
    E[3R:4R] = cos(2 pi f |p|)

so each component has D/2 channels, as the paper says. ``fourier`` (B) and
``depth`` (f) are in cycles per metre and are model tensors
(``decoder.posenc.fourier`` / ``decoder.posenc.depth``); they are buffers
here (fixed, as Tancik's B), saved in and loaded from the state dict.

Numerics: the phase ``2 pi (B0 x + B1 y + B2 z)`` and ``2 pi f r`` with
``r = sqrt(x^2 + y^2 + z^2)`` are formed in float64 from the float32 inputs,
sin/cos are taken in float64 and the result is cast once to float32. An
all-f32 phase would lose ~2e-4 rad at a phase of 3000 (a 0.2 m wavelength
80 m away), far more than the parity tolerance. fourd does the same
(core/src/kernels/posenc.rs); this is written from the formula, not ported.

Default frequencies: the deterministic default of fourd
(``posenc_default_params``), so that a seeded fourd model whose file has no
posenc tensors is reproduced: with L = ceil(R / 3) levels,
``freq(j, L) = 800 ** (j / (L - 1)) / 160`` cycles/m (wavelengths log-spaced
from 160 m down to 0.2 m; L = 1: only 1/160); Fourier row k has its only
non-zero entry ``freq(k // 3, L)`` on axis ``k % 3``; depth ``f_i = freq(i, R)``.
"""

from __future__ import annotations

import math

import torch
from torch import nn

MIN_WAVELENGTH_M = 0.2
MAX_WAVELENGTH_M = 160.0


def _freq(j: int, levels: int) -> float:
    t = 0.0 if levels <= 1 else j / (levels - 1)
    return math.exp(math.log(MAX_WAVELENGTH_M / MIN_WAVELENGTH_M) * t) / MAX_WAVELENGTH_M


def default_params(d_model: int) -> tuple[torch.Tensor, torch.Tensor]:
    """(fourier [D/4, 3], depth [D/4]) f32, cycles per metre (see module doc)."""
    if d_model <= 0 or d_model % 4:
        raise ValueError(f"posenc: D = {d_model} is not a positive multiple of 4")
    r = d_model // 4
    levels = -(-r // 3)
    fourier = torch.zeros(r, 3, dtype=torch.float64)
    for k in range(r):
        fourier[k, k % 3] = _freq(k // 3, levels)
    depth = torch.tensor([_freq(i, r) for i in range(r)], dtype=torch.float64)
    return fourier.float(), depth.float()


def posenc(centres: torch.Tensor, fourier: torch.Tensor, depth: torch.Tensor) -> torch.Tensor:
    """E of ``centres`` [n, 3] (f32 metres) as f32 [n, D]; phase in float64."""
    p = centres.to(torch.float32).to(torch.float64)
    b = fourier.to(torch.float32).to(torch.float64)
    f = depth.to(torch.float32).to(torch.float64)
    x, y, z = p[:, 0:1], p[:, 1:2], p[:, 2:3]
    tau = 2.0 * math.pi
    # [n, R]; products of two f32 are exact in f64.
    phase = tau * ((x * b[:, 0] + y * b[:, 1]) + z * b[:, 2])
    r = torch.sqrt((x * x + y * y) + z * z)
    dphase = tau * (r * f)
    e = torch.cat([torch.sin(phase), torch.cos(phase), torch.sin(dphase), torch.cos(dphase)], dim=1)
    return e.to(torch.float32)


class PosEnc(nn.Module):
    """``PosEnc(cfg)`` (or ``PosEnc(d_model)``): buffers ``fourier`` [D/4, 3]
    and ``depth`` [D/4], initialised to fourd's default."""

    def __init__(self, cfg):
        super().__init__()
        d = cfg if isinstance(cfg, int) else cfg.d_model
        fourier, depth = default_params(d)
        self.d_model = d
        self.register_buffer("fourier", fourier)
        self.register_buffer("depth", depth)

    def forward(self, centres: torch.Tensor) -> torch.Tensor:
        return posenc(centres, self.fourier, self.depth)
