"""Tracklet Association Module (paper §3.3, supplement A): the 64-D
sine / cosine encodings, the pair-feature row and the 4-layer scoring MLP.

Pair row of a (memory-bank track a, current tracklet b) pair, P = 192 + 2D + 1:

    [enc64(centroid_a), enc64(centroid_b), query_a, query_b, enc64(gap), iou]

- ``enc64_gap`` (frames): 32 wavelengths ``lambda_k = 2 * 32 ** (k / 31)``
  (2 to 64 frames); ``out[k] = sin(2 pi g / lambda_k)``, ``out[32 + k] = cos(...)``.
- ``enc64_centroid`` (metres, world frame): per axis wavelengths
  ``0.5 * 2 ** k`` m, 11 for x, 11 for y, 10 for z; axis a at offset
  0 / 22 / 44 holds its K_a sines then its K_a cosines.
- every argument is formed and evaluated in float64, then cast to f32.

These frequency choices are fourd's (core/src/track/encode.rs): the paper
only says "sine and cosine activations at various frequencies, similar to the
depth encodings", so they are a convention, not something to check.

MLP (names without the ``tam.`` prefix): fc1 P -> D, fc2 D -> D, fc3 D -> D/2
(ReLU after each), fc4 D/2 -> 1; association score = sigmoid(fc4).
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from .record import NO_RECORD, Recorder

ENC_DIM = 64
GAP_FREQS = 32
CENTROID_FREQS = (11, 11, 10)


def pair_feature_len(d: int) -> int:
    return 3 * ENC_DIM + 2 * d + 1


def _gap_omegas() -> torch.Tensor:
    k = torch.arange(GAP_FREQS, dtype=torch.float64)
    lam = 2.0 * torch.exp(k * (5.0 * math.log(2.0) / (GAP_FREQS - 1)))  # 2 * 32^(k/31)
    return 2.0 * math.pi / lam


def enc64_gap(gap: torch.Tensor) -> torch.Tensor:
    """[...] frame gaps -> [..., 64] f32."""
    g = torch.as_tensor(gap).to(torch.float32).to(torch.float64)[..., None]
    a = g * _gap_omegas()
    return torch.cat([torch.sin(a), torch.cos(a)], dim=-1).to(torch.float32)


def enc64_centroid(c: torch.Tensor) -> torch.Tensor:
    """[..., 3] metres -> [..., 64] f32."""
    x = torch.as_tensor(c).to(torch.float32).to(torch.float64)
    parts = []
    for axis, kf in enumerate(CENTROID_FREQS):
        omega = 2.0 * math.pi / (0.5 * 2.0 ** torch.arange(kf, dtype=torch.float64))
        a = x[..., axis : axis + 1] * omega
        parts += [torch.sin(a), torch.cos(a)]
    return torch.cat(parts, dim=-1).to(torch.float32)


def pair_features(
    centroid_a: torch.Tensor,
    centroid_b: torch.Tensor,
    query_a: torch.Tensor,
    query_b: torch.Tensor,
    gap,
    iou,
) -> torch.Tensor:
    """Pair rows; inputs broadcast over leading dims: centroids [..., 3],
    queries [..., D], gap / iou [...] -> [..., P] f32."""
    gap = torch.as_tensor(gap, dtype=torch.float32)
    iou = torch.as_tensor(iou, dtype=torch.float32)
    return torch.cat(
        [
            enc64_centroid(centroid_a),
            enc64_centroid(centroid_b),
            query_a.to(torch.float32),
            query_b.to(torch.float32),
            enc64_gap(gap),
            iou[..., None],
        ],
        dim=-1,
    )


class TAM(nn.Module):
    """``TAM(cfg)``: fc1..fc4; ``forward(rows [n, P]) -> logits [n]``."""

    def __init__(self, cfg):
        super().__init__()
        d = cfg if isinstance(cfg, int) else cfg.d_model
        half = max(d // 2, 1)
        self.fc1 = nn.Linear(pair_feature_len(d), d)
        self.fc2 = nn.Linear(d, d)
        self.fc3 = nn.Linear(d, half)
        self.fc4 = nn.Linear(half, 1)

    def forward(self, rows: torch.Tensor) -> torch.Tensor:
        h = F.relu(self.fc1(rows))
        h = F.relu(self.fc2(h))
        h = F.relu(self.fc3(h))
        return self.fc4(h)[..., 0]

    def score_observed(self, row: torch.Tensor, rec: Recorder = NO_RECORD) -> torch.Tensor:
        """One pair row [P]: records ``tam.input`` [1, P] and ``tam.fc1..fc4``
        [1, width] (post-activation) as fourd does per scored pair; returns
        the score sigmoid(logit) (0-d tensor)."""
        x = row.reshape(1, -1).to(torch.float32)
        rec("tam.input", x)
        h = x
        for i, fc in enumerate((self.fc1, self.fc2, self.fc3, self.fc4)):
            h = fc(h)
            if i < 3:
                h = F.relu(h)
            rec(f"tam.fc{i + 1}", h)
        return torch.sigmoid(h[0, 0])
