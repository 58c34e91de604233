"""The camera network (paper §3.1): ResNet-18 / ResNet-50 + FPN -> I4, I8.

``ImageEncoder(cfg)`` is held by the full model as ``self.image``, so its
``state_dict`` names are fourd's ``image.*`` tensor names (docs/tensors.md)
without the ``image.`` prefix, in torch layouts (``nn.Conv2d`` weights
``[c_out, c_in, kh, kw]``; ``weights.to_fourd`` permutes them to fourd's
``[c_out, kh, kw, c_in]``).

Structure (torchvision ResNet v1.5 + torchvision-style FPN):

- input: ``x = (rgb / 255 - mean) / std`` (ImageNet mean / std), f32;
- stem: conv 7x7 s2 p3 (3 -> W = ``cfg.image_width``) + ReLU, max-pool 3x3 s2 p1;
- stages 1-4, ``planes = W * [1, 2, 4, 8]``, blocks [2, 2, 2, 2] (basic,
  ResNet-18) or [3, 4, 6, 3] (bottleneck, expansion 4, ResNet-50); the
  first block of stages 2-4 has stride 2 (basic: conv1; bottleneck: the
  3x3 conv2, "v1.5"); a block whose stride is 2 or whose width changes has
  a 1x1 projection shortcut ``downsample`` (stride = the block's);
- FPN on C2..C5: 1x1 laterals to D, ``P5 = lateral5``,
  ``P_l = lateral_l + nearest_upsample(P_{l+1}, size of lateral_l)``;
  ``I4 = conv3x3(P2)``, ``I8 = conv3x3(P3)``, no activation.

Every conv has a bias (fourd's folded form). With ``bn=True`` the backbone
convs (stem, block convs, downsample) carry a ``BatchNorm2d`` named
``{conv}.bn`` applied after the conv (train the model like that;
``weights.to_fourd`` folds it); the FPN convs have none, as in torchvision's
FPN.

Recorded layers (``rec(name, [H, W, C])``, fourd's observe order and NHWC
layout, batch element 0): ``image.input`` (the normalised image), ``image.stem``
(after ReLU), ``image.pool``, per block ``downsample`` (when present, first),
``conv1``, ``conv2``, ``conv3`` (bottleneck) - each after its activation; the
block's last conv is recorded after the residual add and ReLU (fourd fuses
them into that conv) - then ``image.fpn.lateral5``, ``lateral4``, ``p4``,
``lateral3``, ``p3``, ``lateral2``, ``p2``, ``image.i4``, ``image.i8``.
"""

from __future__ import annotations

from typing import Optional

import torch
import torch.nn.functional as F
from torch import nn

from .config import Config
from .record import NO_RECORD, Recorder

RGB_MEAN = (0.485, 0.456, 0.406)
RGB_STD = (0.229, 0.224, 0.225)

STAGE_BLOCKS = {"resnet18": (2, 2, 2, 2), "resnet50": (3, 4, 6, 3)}
EXPANSION = {"resnet18": 1, "resnet50": 4}


class Conv(nn.Conv2d):
    """Square conv with ``padding = k // 2``, a bias and an optional BN.

    ``self.bn`` is a ``BatchNorm2d`` (state names ``{conv}.bn.*``) or None;
    ``weights.load_fourd`` replaces it with ``nn.Identity`` for folded weights.
    """

    def __init__(self, c_in: int, c_out: int, k: int, stride: int = 1, bn: bool = False):
        super().__init__(c_in, c_out, k, stride=stride, padding=k // 2, bias=True)
        self.bn: Optional[nn.Module] = nn.BatchNorm2d(c_out) if bn else None

    def forward(self, x: torch.Tensor) -> torch.Tensor:  # noqa: D102
        y = super().forward(x)
        if self.bn is not None:
            y = self.bn(y)
        return y


def _rec(rec: Recorder, name: str, x: torch.Tensor) -> None:
    """Records batch element 0 of an NCHW map as fourd's [H, W, C]."""
    if rec.enabled:
        rec(name, x[0].permute(1, 2, 0))


class BasicBlock(nn.Module):
    """``relu(conv1 3x3, stride)``, ``relu(conv2 3x3 + shortcut)``."""

    expansion = 1

    def __init__(self, c_in: int, planes: int, stride: int, bn: bool):
        super().__init__()
        c_out = planes * self.expansion
        # Registered first: state_dict order = fourd's loader order (docs/tensors.md).
        self.downsample = (
            Conv(c_in, c_out, 1, stride, bn) if stride != 1 or c_in != c_out else None
        )
        self.conv1 = Conv(c_in, planes, 3, stride, bn)
        self.conv2 = Conv(planes, c_out, 3, 1, bn)

    def forward(self, x: torch.Tensor, rec: Recorder = NO_RECORD, name: str = "") -> torch.Tensor:
        if self.downsample is not None:
            sc = self.downsample(x)
            _rec(rec, f"{name}.downsample", sc)
        else:
            sc = x
        y = F.relu(self.conv1(x))
        _rec(rec, f"{name}.conv1", y)
        y = F.relu(self.conv2(y) + sc)
        _rec(rec, f"{name}.conv2", y)
        return y


class Bottleneck(nn.Module):
    """``relu(conv1 1x1)``, ``relu(conv2 3x3, stride)``, ``relu(conv3 1x1 + shortcut)``."""

    expansion = 4

    def __init__(self, c_in: int, planes: int, stride: int, bn: bool):
        super().__init__()
        c_out = planes * self.expansion
        self.downsample = (
            Conv(c_in, c_out, 1, stride, bn) if stride != 1 or c_in != c_out else None
        )
        self.conv1 = Conv(c_in, planes, 1, 1, bn)
        self.conv2 = Conv(planes, planes, 3, stride, bn)
        self.conv3 = Conv(planes, c_out, 1, 1, bn)

    def forward(self, x: torch.Tensor, rec: Recorder = NO_RECORD, name: str = "") -> torch.Tensor:
        if self.downsample is not None:
            sc = self.downsample(x)
            _rec(rec, f"{name}.downsample", sc)
        else:
            sc = x
        y = F.relu(self.conv1(x))
        _rec(rec, f"{name}.conv1", y)
        y = F.relu(self.conv2(y))
        _rec(rec, f"{name}.conv2", y)
        y = F.relu(self.conv3(y) + sc)
        _rec(rec, f"{name}.conv3", y)
        return y


class FPN(nn.Module):
    """Laterals on C2..C5 and the top-down nearest-upsample + add."""

    def __init__(self, in_channels: tuple[int, int, int, int], d: int):
        super().__init__()
        c2, c3, c4, c5 = in_channels
        self.lateral5 = Conv(c5, d, 1)
        self.lateral4 = Conv(c4, d, 1)
        self.lateral3 = Conv(c3, d, 1)
        self.lateral2 = Conv(c2, d, 1)

    @staticmethod
    def up_add(coarse: torch.Tensor, lateral: torch.Tensor) -> torch.Tensor:
        # torchvision's FPN: nearest to the lateral's size. For the coarse
        # size ceil(n / 2) this reads coarse row floor(y / 2) (tested).
        return lateral + F.interpolate(coarse, size=lateral.shape[-2:], mode="nearest")

    def forward(self, c2, c3, c4, c5, rec: Recorder = NO_RECORD):
        p5 = self.lateral5(c5)
        _rec(rec, "image.fpn.lateral5", p5)
        l4 = self.lateral4(c4)
        _rec(rec, "image.fpn.lateral4", l4)
        p4 = self.up_add(p5, l4)
        _rec(rec, "image.fpn.p4", p4)
        l3 = self.lateral3(c3)
        _rec(rec, "image.fpn.lateral3", l3)
        p3 = self.up_add(p4, l3)
        _rec(rec, "image.fpn.p3", p3)
        l2 = self.lateral2(c2)
        _rec(rec, "image.fpn.lateral2", l2)
        p2 = self.up_add(p3, l2)
        _rec(rec, "image.fpn.p2", p2)
        return p2, p3


class ImageEncoder(nn.Module):
    """ResNet-18/50 + FPN of ``cfg`` (``backbone``, ``image_width``, ``d_model``).

    ``forward(rgb_u8 [H, W, 3], rec)`` -> ``(i4 [ceil(H/4), ceil(W/4), D],
    i8 [ceil(H/8), ceil(W/8), D])`` in fourd's layout; ``features(x)`` is the
    batched NCHW path for training (``x`` already normalised, see
    ``normalize``).
    """

    def __init__(self, cfg: Config, bn: bool = False):
        super().__init__()
        if cfg.backbone not in STAGE_BLOCKS:
            raise ValueError(f"unknown image backbone {cfg.backbone!r}")
        self.backbone = cfg.backbone
        width, d = cfg.image_width, cfg.d_model
        block = BasicBlock if cfg.backbone == "resnet18" else Bottleneck
        self.stem = Conv(3, width, 7, 2, bn)
        c_in = width
        stage_out = []
        for s, n in enumerate(STAGE_BLOCKS[cfg.backbone]):
            planes = width << s
            blocks = []
            for b in range(n):
                stride = 2 if s > 0 and b == 0 else 1
                blocks.append(block(c_in, planes, stride, bn))
                c_in = planes * block.expansion
            setattr(self, f"layer{s + 1}", nn.ModuleList(blocks))
            stage_out.append(c_in)
        self.fpn = FPN(tuple(stage_out), d)
        self.i4 = Conv(d, d, 3)
        self.i8 = Conv(d, d, 3)
        self.register_buffer("rgb_mean", torch.tensor(RGB_MEAN, dtype=torch.float32), persistent=False)
        self.register_buffer("rgb_std", torch.tensor(RGB_STD, dtype=torch.float32), persistent=False)

    def normalize(self, rgb_u8: torch.Tensor) -> torch.Tensor:
        """``[..., 3]`` u8 RGB -> f32 ``(x / 255 - mean) / std`` (channels last)."""
        return (rgb_u8.to(torch.float32) / 255.0 - self.rgb_mean) / self.rgb_std

    def features(self, x: torch.Tensor, rec: Recorder = NO_RECORD):
        """Normalised images ``[B, 3, H, W]`` -> ``(I4, I8)`` as ``[B, D, h, w]``."""
        _rec(rec, "image.input", x)
        y = F.relu(self.stem(x))
        _rec(rec, "image.stem", y)
        y = F.max_pool2d(y, kernel_size=3, stride=2, padding=1)
        _rec(rec, "image.pool", y)
        cs = []
        for s in range(1, 5):
            for b, blk in enumerate(getattr(self, f"layer{s}")):
                y = blk(y, rec, f"image.layer{s}.{b}")
            cs.append(y)
        p2, p3 = self.fpn(*cs, rec=rec)
        i4 = self.i4(p2)
        _rec(rec, "image.i4", i4)
        i8 = self.i8(p3)
        _rec(rec, "image.i8", i8)
        return i4, i8

    def forward(self, rgb_u8: torch.Tensor, rec: Recorder = NO_RECORD):
        """One camera image ``[H, W, 3]`` u8 -> ``(i4, i8)`` as ``[h, w, D]``."""
        if rgb_u8.dim() != 3 or rgb_u8.shape[-1] != 3:
            raise ValueError(f"image.input: expected [H, W, 3], got {list(rgb_u8.shape)}")
        x = self.normalize(rgb_u8).permute(2, 0, 1).unsqueeze(0)
        i4, i8 = self.features(x, rec)
        return i4[0].permute(1, 2, 0), i8[0].permute(1, 2, 0)


def layer_names(cfg: Config) -> list[str]:
    """Every ``image.*`` name fourd observes for one RGB camera, in order."""
    names = ["image.input", "image.stem", "image.pool"]
    exp = EXPANSION[cfg.backbone]
    c_in = cfg.image_width
    for s, n in enumerate(STAGE_BLOCKS[cfg.backbone]):
        c_out = (cfg.image_width << s) * exp
        for b in range(n):
            pre = f"image.layer{s + 1}.{b}"
            if (s > 0 and b == 0) or c_in != c_out:
                names.append(f"{pre}.downsample")
            names += [f"{pre}.conv1", f"{pre}.conv2"]
            if exp == 4:
                names.append(f"{pre}.conv3")
            c_in = c_out
    names += [f"image.fpn.{n}" for n in ("lateral5", "lateral4", "p4", "lateral3", "p3", "lateral2", "p2")]
    return names + ["image.i4", "image.i8"]


def from_torchvision(tv_state: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """A torchvision ``resnet18`` / ``resnet50`` state_dict (e.g. ImageNet
    weights) as this encoder's backbone names (``bn=True`` model): ``conv1`` /
    ``bn1`` -> ``stem`` / ``stem.bn``, ``layerS.B.convK`` / ``bnK`` ->
    ``layerS.B.convK`` / ``.bn``, ``downsample.0`` / ``.1`` -> ``downsample`` /
    ``downsample.bn``; conv biases 0 (torchvision's convs have none); ``fc``
    dropped. Load with ``strict=False`` (the FPN and I4 / I8 stay initialised).
    """
    out: dict[str, torch.Tensor] = {}
    for k, v in tv_state.items():
        if k.startswith("fc."):
            continue
        parts = k.split(".")
        if parts[0] in ("conv1", "bn1"):
            base, rest = "stem", parts[1:]
            is_bn = parts[0] == "bn1"
        elif parts[0].startswith("layer"):
            pre = ".".join(parts[:2])
            if parts[2] == "downsample":
                base = f"{pre}.downsample"
                is_bn = parts[3] == "1"
                rest = parts[4:]
            else:
                m = parts[2]
                is_bn = m.startswith("bn")
                base = f"{pre}.conv{m[2:]}" if is_bn else f"{pre}.{m}"
                rest = parts[3:]
        else:
            continue
        name = f"{base}.bn.{'.'.join(rest)}" if is_bn else f"{base}.{'.'.join(rest)}"
        out[name] = v
        if not is_bn and rest == ["weight"]:
            out[f"{base}.bias"] = torch.zeros(v.shape[0], dtype=v.dtype)
    return out
