"""ImageEncoder shapes and names, weight conversion, BN folding, resize."""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from fourd_torch import weights
from fourd_torch.config import Config
from fourd_torch.image import ImageEncoder, layer_names, from_torchvision, FPN
from fourd_torch.record import Recorder
from fourd_torch.resize import filter_weights, resize_rgb

torch.set_num_threads(2)

REPO = Path(__file__).resolve().parents[2]

# The image-relevant fields of fourd's presets (core/src/config.rs), used
# when configs/NAME.json (written by `fourd config NAME --json`) is absent.
_PRESETS = {
    "tiny": dict(d_model=16, backbone="resnet18", image_width=8, max_image=(64, 48)),
    "embedded": dict(d_model=64, backbone="resnet18", image_width=64, max_image=(428, 240)),
    "paper": dict(d_model=128, backbone="resnet50", image_width=64, max_image=(856, 480)),
}


def cfg_for(name: str) -> Config:
    try:
        return Config.load(name)
    except (ValueError, FileNotFoundError):
        p = _PRESETS[name]
        return Config.from_dict(
            dict(
                name=name, d_model=p["d_model"], widths=[1] * 9, queries=8, heads=2,
                ffn=32, backbone=p["backbone"], image_width=p["image_width"],
                classes="nuscenes", num_classes=16, num_things=10, t_hist=4,
                voxel_size=0.1, max_range=80.0, score_threshold=0.3, tam_threshold=0.5,
                capacities=dict(max_points=4096, max_voxels=[4096] * 5, max_cameras=1,
                                max_image=list(p["max_image"]), max_projections=8192,
                                max_tracks=32),
            )
        )


def ceil_div(a: int, b: int) -> int:
    return -(-a // b)


def expected_shapes(cfg: Config, h: int, w: int) -> dict[str, tuple[int, int, int]]:
    """fourd's shapes (core/src/graph/image.rs): every stride 2 maps n to ceil(n/2)."""
    exp = 4 if cfg.backbone == "resnet50" else 1
    blocks = (3, 4, 6, 3) if cfg.backbone == "resnet50" else (2, 2, 2, 2)
    d, width = cfg.d_model, cfg.image_width
    out = {"image.input": (h, w, 3)}
    sh, sw = ceil_div(h, 2), ceil_div(w, 2)
    out["image.stem"] = (sh, sw, width)
    sh, sw = ceil_div(sh, 2), ceil_div(sw, 2)
    out["image.pool"] = (sh, sw, width)
    c = width
    sizes = []
    for s, n in enumerate(blocks):
        planes = width << s
        for b in range(n):
            stride = 2 if s > 0 and b == 0 else 1
            ih, iw = sh, sw
            if stride == 2:
                sh, sw = ceil_div(sh, 2), ceil_div(sw, 2)
            pre = f"image.layer{s + 1}.{b}"
            if stride == 2 or c != planes * exp:
                out[f"{pre}.downsample"] = (sh, sw, planes * exp)
            if exp == 1:
                out[f"{pre}.conv1"] = (sh, sw, planes)
                out[f"{pre}.conv2"] = (sh, sw, planes)
            else:
                out[f"{pre}.conv1"] = (ih, iw, planes)
                out[f"{pre}.conv2"] = (sh, sw, planes)
                out[f"{pre}.conv3"] = (sh, sw, planes * exp)
            c = planes * exp
        sizes.append((sh, sw))
    out["image.fpn.lateral5"] = (*sizes[3], d)
    for lvl in (4, 3, 2):  # top-down: lateral, then the upsample-add
        out[f"image.fpn.lateral{lvl}"] = (*sizes[lvl - 2], d)
        out[f"image.fpn.p{lvl}"] = (*sizes[lvl - 2], d)
    out["image.i4"] = (*sizes[0], d)
    out["image.i8"] = (*sizes[1], d)
    return out


@pytest.mark.parametrize("name", ["tiny", "embedded", "paper"])
def test_shapes_and_names(name):
    cfg = cfg_for(name)
    w, h = cfg.capacities.max_image
    # tiny runs for real; the larger ones on the meta device (shapes only).
    dev = "cpu" if name == "tiny" else "meta"
    with torch.device(dev):
        enc = ImageEncoder(cfg).eval()
        rgb = torch.zeros(h, w, 3, dtype=torch.uint8)
    rec = Recorder()
    with torch.no_grad():
        i4, i8 = enc(rgb, rec)
    assert tuple(i4.shape) == (ceil_div(h, 4), ceil_div(w, 4), cfg.d_model)
    assert tuple(i8.shape) == (ceil_div(h, 8), ceil_div(w, 8), cfg.d_model)
    assert rec.order == layer_names(cfg)
    want = expected_shapes(cfg, h, w)
    assert list(want) == rec.order  # fourd's observe order
    for k in rec.order:
        assert tuple(rec.layers[k].shape) == want[k], k
    n_convs = sum(1 for k in rec.order if k not in ("image.input", "image.pool") and ".p" not in k)
    assert n_convs == (26 if cfg.backbone == "resnet18" else 59)
    if dev == "cpu":
        assert torch.equal(rec.layers["image.i4"], i4)


def _docs_image_tensors() -> dict[str, list[int]]:
    text = (REPO / "docs" / "tensors.md").read_text()
    rows = re.findall(r"\| `(image\.[^`]+)` \| \[([0-9, ]+)\] \|", text)
    return {n: [int(x) for x in s.split(",")] for n, s in rows}


def test_names_match_docs_tensors():
    docs = _docs_image_tensors()  # the embedded config
    assert docs, "no image.* rows in docs/tensors.md"
    enc = ImageEncoder(cfg_for("embedded"))
    got = {f"image.{k}": list(v.shape) for k, v in weights.to_fourd(enc.state_dict()).items()}
    assert got == docs
    # fourd's tensor order is the order of its loader = torch's registration order.
    assert list(got) == list(docs)


def test_bn_state_dict_names_and_fold_to_docs():
    enc = ImageEncoder(cfg_for("embedded"), bn=True)
    sd = enc.state_dict()
    bn_layers = {k.rsplit(".bn.", 1)[0] for k in sd if ".bn." in k}
    assert "stem" in bn_layers and "layer2.0.downsample" in bn_layers
    assert not any(k.startswith(("fpn.", "i4.", "i8.")) for k in bn_layers)
    got = {f"image.{k}": list(v.shape) for k, v in weights.to_fourd(sd).items()}
    assert got == _docs_image_tensors()


def _randomise_bn(module, gen):
    for m in module.modules():
        if isinstance(m, torch.nn.BatchNorm2d):
            c = m.num_features
            m.weight.data = torch.rand(c, generator=gen) + 0.5
            m.bias.data = torch.randn(c, generator=gen) * 0.1
            m.running_mean = torch.randn(c, generator=gen) * 0.1
            m.running_var = torch.rand(c, generator=gen) + 0.5
            m.num_batches_tracked.fill_(7)


def test_fold_single_conv_matches_conv_bn():
    gen = torch.Generator().manual_seed(3)
    from fourd_torch.image import Conv

    conv = Conv(5, 7, 3, 2, bn=True).eval()
    _randomise_bn(conv, gen)
    x = torch.randn(1, 5, 11, 9, generator=gen)
    t = weights.to_fourd(conv.state_dict())
    assert sorted(t) == ["bias", "weight"] and t["weight"].shape == (7, 3, 3, 5)
    plain = weights.load_fourd(Conv(5, 7, 3, 2), t)
    with torch.no_grad():
        a = plain(x).double()
        b = conv.double()(x.double())
    assert ((a - b).norm() / b.norm()).item() < 1e-6


def test_fold_affine_false_bn():
    gen = torch.Generator().manual_seed(4)
    conv = torch.nn.Conv2d(3, 4, 3, padding=1, bias=False)
    bn = torch.nn.BatchNorm2d(4, affine=False).eval()
    bn.running_mean = torch.randn(4, generator=gen)
    bn.running_var = torch.rand(4, generator=gen) + 0.5
    sd = {"c.weight": conv.weight.data, **{f"c.bn.{k}": v for k, v in bn.state_dict().items()}}
    t = weights.to_fourd(sd)
    assert sorted(t) == ["c.bias", "c.weight"]
    back = weights.from_fourd(t)
    x = torch.randn(1, 3, 6, 5, generator=gen)
    with torch.no_grad():
        a = F.conv2d(x.double(), back["c.weight"].double(), back["c.bias"].double(), padding=1)
        b = bn.double()(conv.double()(x.double()))
    assert ((a - b).norm() / b.norm()).item() < 1e-6


@pytest.mark.parametrize("backbone", ["resnet18", "resnet50"])
def test_bn_folding_whole_encoder(backbone):
    from dataclasses import replace

    cfg = replace(cfg_for("tiny"), backbone=backbone)
    gen = torch.Generator().manual_seed(1)
    torch.manual_seed(1)
    enc = ImageEncoder(cfg, bn=True).eval()
    _randomise_bn(enc, gen)
    t = weights.to_fourd(enc.state_dict())
    assert not any(".bn" in k for k in t)
    folded = weights.load_fourd(ImageEncoder(cfg, bn=True).eval(), t)
    assert not any(isinstance(m, torch.nn.BatchNorm2d) for m in folded.modules())
    rgb = torch.randint(0, 256, (48, 64, 3), dtype=torch.uint8, generator=gen)
    ra, rb = Recorder(), Recorder()
    with torch.no_grad():
        folded(rgb, ra)
        enc.double()(rgb, rb)  # the unfolded reference in f64
    assert ra.order == rb.order
    for k in ra.order:
        a, b = ra.layers[k].double(), rb.layers[k].double()
        err = ((a - b).norm() / b.norm()).item()
        assert err < 1e-6, (k, err)


def test_weights_round_trip_exact():
    torch.manual_seed(2)
    enc = ImageEncoder(cfg_for("tiny"))
    sd = enc.state_dict()
    extra = {"lin.weight": torch.randn(4, 3), "sp.weight": torch.randn(4, 27, 3), "a.alpha": torch.randn(1)}
    sd = {**sd, **extra}
    t = weights.to_fourd(sd)
    assert t["stem.weight"].shape == (8, 7, 7, 3)
    assert torch.equal(t["stem.weight"], sd["stem.weight"].permute(0, 2, 3, 1))
    assert torch.equal(t["sp.weight"], extra["sp.weight"])
    back = weights.from_fourd(t)
    assert list(back) == list(sd)
    for k in sd:
        assert torch.equal(back[k], sd[k]), k
    again = weights.to_fourd(back)
    for k in t:
        assert torch.equal(again[k], t[k]) and again[k].is_contiguous(), k


def test_load_fourd_prefix_and_strict():
    enc = ImageEncoder(cfg_for("tiny"))
    t = {f"image.{k}": v for k, v in weights.to_fourd(enc.state_dict()).items()}
    t["lidar.z.weight"] = torch.zeros(2, 2)
    other = weights.load_fourd(ImageEncoder(cfg_for("tiny")), t, prefix="image.")
    for k, v in enc.state_dict().items():
        assert torch.equal(other.state_dict()[k], v)
    del t["image.i8.bias"]
    with pytest.raises(RuntimeError):
        weights.load_fourd(ImageEncoder(cfg_for("tiny")), t, prefix="image.")


def test_fpn_upsample_is_floor_half():
    for h, w in [(15, 27), (8, 14), (1, 1), (3, 2), (60, 107)]:
        coarse = torch.randn(1, 2, ceil_div(h, 2), ceil_div(w, 2))
        lat = torch.zeros(1, 2, h, w)
        got = FPN.up_add(coarse, lat)
        ys, xs = torch.arange(h) // 2, torch.arange(w) // 2
        assert torch.equal(got, coarse[:, :, ys][:, :, :, xs])


def _tv_names(backbone: str) -> dict[str, tuple[int, ...]]:
    """torchvision resnet state_dict names (shapes only where needed)."""
    blocks = (2, 2, 2, 2) if backbone == "resnet18" else (3, 4, 6, 3)
    convs = 2 if backbone == "resnet18" else 3
    exp = 1 if backbone == "resnet18" else 4
    bn = ["weight", "bias", "running_mean", "running_var", "num_batches_tracked"]
    names = {"conv1.weight": (64, 3, 7, 7)}
    names.update({f"bn1.{k}": (64,) for k in bn})
    c = 64
    for s, n in enumerate(blocks):
        planes = 64 << s
        for b in range(n):
            p = f"layer{s + 1}.{b}"
            for k in range(1, convs + 1):
                co = planes * exp if k == convs else planes
                names[f"{p}.conv{k}.weight"] = (co, 1, 1, 1)
                names.update({f"{p}.bn{k}.{x}": (co,) for x in bn})
            if b == 0 and (s > 0 or c != planes * exp):
                names[f"{p}.downsample.0.weight"] = (planes * exp, 1, 1, 1)
                names.update({f"{p}.downsample.1.{x}": (planes * exp,) for x in bn})
            c = planes * exp
    names.update({"fc.weight": (1000, c), "fc.bias": (1000,)})
    return names


@pytest.mark.parametrize("backbone", ["resnet18", "resnet50"])
def test_from_torchvision_names(backbone):
    from dataclasses import replace

    cfg = replace(cfg_for("tiny"), backbone=backbone, image_width=64)
    with torch.device("meta"):
        enc = ImageEncoder(cfg, bn=True)
    tv = {k: torch.zeros(s) for k, s in _tv_names(backbone).items()}
    mapped = from_torchvision(tv)
    want = {k for k in enc.state_dict() if not k.startswith(("fpn.", "i4.", "i8."))}
    assert set(mapped) == want


# ---- resize -----------------------------------------------------------------

def test_resize_weights_normalised_and_identity():
    for src, dst in [(1600, 428), (900, 240), (7, 13), (64, 64), (5, 1)]:
        left, wm = filter_weights(src, dst)
        assert wm.dtype == np.float32 and np.all(left >= 0) and np.all(left < src)
        assert np.allclose(wm.sum(1), 1.0, atol=1e-6)
    img = np.random.default_rng(0).integers(0, 256, (9, 11, 3), dtype=np.uint8)
    assert np.array_equal(resize_rgb(img, 11, 9), img)
    const = np.full((90, 160, 3), 77, dtype=np.uint8)
    assert np.all(resize_rgb(const, 43, 24) == 77)


def test_resize_close_to_torch_antialias():
    """The harness filter is antialiased bilinear: within a level or two of
    torch's float ``interpolate(antialias=True)`` (different pass order and
    summation), far from the non-antialiased one when shrinking."""
    rng = np.random.default_rng(1)
    img = rng.integers(0, 256, (90, 160, 3), dtype=np.uint8)
    ours = resize_rgb(img, 43, 24).astype(np.int32)
    x = torch.from_numpy(img).permute(2, 0, 1)[None].float()
    aa = F.interpolate(x, size=(24, 43), mode="bilinear", antialias=True, align_corners=False)
    aa = aa.round().clamp(0, 255)[0].permute(1, 2, 0).numpy().astype(np.int32)
    assert np.abs(ours - aa).max() <= 1
    torch_u8 = resize_rgb(torch.from_numpy(img), 43, 24)
    assert torch_u8.dtype == torch.uint8 and np.array_equal(torch_u8.numpy(), ours.astype(np.uint8))
