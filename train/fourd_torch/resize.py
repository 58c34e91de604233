"""Camera image resize to the config's size, as fourd's harness does it.

fourd's engine takes cameras at exactly ``cfg.capacities.max_image``
(``(width, height)``) and leaves resizing to the caller. The harness's
nuScenes reader (``harness/src/data.rs``, ``read_nuscenes_sample``) does
``image::open(..).resize_exact(width, height, FilterType::Triangle)
.to_rgb8()`` with the ``image`` crate 0.25 (``imageops::resize``): no aspect
ratio preservation (the intrinsics are scaled per axis), and

- a separable triangle ("bilinear") filter whose support is widened by the
  scale factor when shrinking (antialiased, as PIL's BILINEAR or
  ``F.interpolate(mode="bilinear", antialias=True, align_corners=False)``):
  for output pixel ``o`` the source centre is ``c = (o + 0.5) * ratio``,
  ``ratio = src / dst`` (f32), ``s = max(ratio, 1)``; taps
  ``i = floor(c - s) .. ceil(c + s) - 1`` clamped to the image, weight
  ``max(0, 1 - |(i - (c - 0.5)) / s|)``, normalised to sum 1 per output
  pixel (edge pixels renormalise: no padding);
- the **vertical pass first**, accumulating into an f32 intermediate that is
  not rounded, then the horizontal pass, both summing taps in ascending
  order in f32 (``t += x * w``, no FMA);
- the result clamped to [0, 255] and rounded half away from zero
  (``f32::round``) to u8.

This module is a numpy transcription of that arithmetic (every operation
in f32, same order), so it reproduces the harness bit for bit when given
the same decoded source image.

Checked against fourd (``.source`` -> ``.rgb`` of the nuScenes traces:
six 1600x900 cameras to 428x240, one to 856x480, one to 64x48): identical,
max difference 0 u8 levels.

Which resize should a PyTorch model trained for fourd use? This one
(:func:`resize_rgb`, or :func:`resize_to_config`) on the decoded u8 image,
before normalisation: it is what the deployed harness feeds the network, so
training and deployment see the same pixels. Measured on the same cameras:
torch's ``F.interpolate(float, mode="bilinear", antialias=True,
align_corners=False)`` + round is the same filter up to f32 summation
order (max 1 level, on 2-11 of 308,160 values per 428x240 camera); torch's
u8 antialias path (PIL-compatible fixed point, torchvision's
``resize(antialias=True)`` on u8 tensors) is off by 1 level on ~9.6 % of
values; non-antialiased bilinear (``antialias=False``, torch's tensor
default) is a different filter when shrinking 3.7x: up to 79 levels, ~70 %
of values differ. Use the first two, never the last.

The JPEG decoder matters about as much: fourd decodes with the image
crate's (zune-jpeg 0.5), PIL with libjpeg-turbo; on the six nuScenes
cameras the two decodes differ by up to 4 levels on ~5.5 % of values, and
after this resize by up to 2 levels on ~7 %. A training pipeline that
decodes with PIL / torchvision and resizes here is within 2 levels of
fourd's input (under 1 % of the normalised range); pixel-exact agreement
needs the decoded ``.source`` image (as the traces carry).

The resize is ``resize_exact``: the aspect ratio is not kept (1600x900 ->
428x240 stretches x by 0.3 %, -> 856x480 by 0.3 % too), and the intrinsics
are scaled per axis (:func:`scale_intrinsic`). The paper resizes keeping
the aspect ratio with the short side at 480 (853.3 x 480).
"""

from __future__ import annotations

import numpy as np
import torch

_F = np.float32


def _triangle(x: np.float32) -> np.float32:
    a = abs(x)
    return _F(1.0) - a if a < _F(1.0) else _F(0.0)


def filter_weights(src: int, dst: int, support: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """``(left [dst] int64, weights [dst, taps] f32)``: output ``o`` reads
    source pixels ``left[o] + j`` with ``weights[o, j]`` (zero-padded to the
    widest window), the image crate's ``Filter`` window and normalisation."""
    if src <= 0 or dst <= 0:
        raise ValueError(f"resize: sizes must be positive, got {src} -> {dst}")
    ratio = _F(src) / _F(dst)
    sratio = ratio if ratio >= _F(1.0) else _F(1.0)
    src_support = _F(support) * sratio
    lefts, rows = [], []
    for o in range(dst):
        c = (_F(o) + _F(0.5)) * ratio
        left = int(np.floor(c - src_support))
        left = min(max(left, 0), src - 1)
        right = int(np.ceil(c + src_support))
        right = min(max(right, left + 1), src)
        c = c - _F(0.5)
        ws = [_triangle((_F(i) - c) / sratio) for i in range(left, right)]
        total = _F(0.0)
        for w in ws:
            total = total + w
        lefts.append(left)
        rows.append([w / total for w in ws])
    taps = max(len(r) for r in rows)
    wm = np.zeros((dst, taps), dtype=_F)
    for o, r in enumerate(rows):
        wm[o, : len(r)] = r
    return np.asarray(lefts, dtype=np.int64), wm


def _pass(x: np.ndarray, axis: int, dst: int) -> np.ndarray:
    """One separable pass over ``axis`` of f32 ``x`` (taps ascending, f32)."""
    x = np.moveaxis(x, axis, 0)
    left, wm = filter_weights(x.shape[0], dst)
    acc = np.zeros((dst,) + x.shape[1:], dtype=_F)
    bshape = (dst,) + (1,) * (x.ndim - 1)
    for j in range(wm.shape[1]):
        idx = np.minimum(left + j, x.shape[0] - 1)  # padded taps have weight 0
        acc = acc + x[idx] * wm[:, j].reshape(bshape)
    return np.moveaxis(acc, 0, axis)


def _round_half_away(x: np.ndarray) -> np.ndarray:
    """``f32::round`` for non-negative f32 (exact: no ``x + 0.5`` rounding)."""
    fl = np.floor(x)
    return fl + (x - fl >= _F(0.5)).astype(_F)


def resize_rgb(img, width: int, height: int):
    """``[H0, W0, C]`` u8 (numpy or torch) -> ``[height, width, C]`` u8, the
    same type, as fourd's harness resizes camera images."""
    is_torch = isinstance(img, torch.Tensor)
    a = img.detach().cpu().numpy() if is_torch else np.asarray(img)
    if a.dtype != np.uint8 or a.ndim != 3:
        raise ValueError(f"resize_rgb: expected [H, W, C] uint8, got {a.dtype} {list(a.shape)}")
    h0, w0 = a.shape[:2]
    if (h0, w0) == (height, width):
        out = a.copy()
    elif h0 == 0 or w0 == 0:
        out = np.zeros((height, width, a.shape[2]), dtype=np.uint8)
    else:
        t = _pass(a.astype(_F), 0, height)  # vertical first
        t = _pass(t, 1, width)
        out = _round_half_away(np.clip(t, _F(0.0), _F(255.0))).astype(np.uint8)
    return torch.from_numpy(out) if is_torch else out


def resize_to_config(img, cfg):
    """:func:`resize_rgb` to ``cfg.capacities.max_image`` (``(width, height)``)."""
    w, h = cfg.capacities.max_image
    return resize_rgb(img, w, h)


def scale_intrinsic(k: torch.Tensor, src_wh: tuple[int, int], dst_wh: tuple[int, int]) -> torch.Tensor:
    """The harness's intrinsic for the resized image: row 0 times
    ``dst_w / src_w``, row 1 times ``dst_h / src_h`` (f64, then f32), row 2 kept."""
    sx = dst_wh[0] / src_wh[0]
    sy = dst_wh[1] / src_wh[1]
    k64 = k.to(torch.float64)
    out = torch.zeros(3, 3, dtype=torch.float64)
    out[0] = k64[0] * sx
    out[1, 1:] = k64[1, 1:] * sy
    out[2, 2] = k64[2, 2]
    return out.to(torch.float32)
