"""The LiDAR backbone: names and shapes as fourd's, and layer-by-layer
parity with fourd's f32 traces (skipped until /work/traces/READY exists;
``FOURD_TRACES=DIR`` points elsewhere, ``FOURD_PARITY_FULL=1`` runs every
step of the embedded traces too)."""

import math
import os
import re
from pathlib import Path

import pytest
import torch

from fourd_torch.clip import Camera
from fourd_torch.config import Capacities, Config
from fourd_torch.lidar import LidarBackbone
from fourd_torch.parity import compare_layers, format_table, lidar_parity, rel_rms
from fourd_torch.record import Recorder

torch.set_num_threads(2)

ROOT = Path(__file__).resolve().parents[2]
TRACES = Path(os.environ.get("FOURD_TRACES", "/work/traces"))
# f32 summation-order differences are ~1e-6; anything structural is >> 1e-3.
TOLERANCE = 1e-4


def preset(name):
    """fourd's presets (core/src/config.rs), for tests that run before the
    configs/*.json files exist."""
    try:
        return Config.load(name)
    except (ValueError, FileNotFoundError):
        pass
    if name == "tiny":
        return Config(
            name="tiny", d_model=16, widths=(4, 4, 8, 16, 32, 32, 16, 12, 12), queries=8, heads=2,
            ffn=32, backbone="resnet18", image_width=8, classes="nuscenes", num_classes=16,
            num_things=10, t_hist=4, voxel_size=0.1, max_range=80.0, score_threshold=0.3,
            tam_threshold=0.5, capacities=Capacities(4096, (8192,) * 5, 1, (64, 48), 8192, 32),
        )
    return Config(
        name="embedded", d_model=64, widths=(16, 16, 32, 64, 128, 128, 64, 48, 48), queries=32,
        heads=4, ffn=256, backbone="resnet18", image_width=64, classes="nuscenes", num_classes=16,
        num_things=10, t_hist=4, voxel_size=0.1, max_range=80.0, score_threshold=0.3,
        tam_threshold=0.5,
        capacities=Capacities(131072, (131072, 65536, 32768, 16384, 8192), 6, (428, 240), 262144, 128),
    )


def test_state_dict_is_docs_tensors_md():
    doc = {}
    for line in (ROOT / "docs" / "tensors.md").read_text().splitlines():
        m = re.match(r"\| \d+ \| `lidar\.([^`]+)` \| \[([^\]]*)\]", line)
        if m:
            doc[m.group(1)] = [int(x) for x in m.group(2).split(",")]
    sd = {k: list(v.shape) for k, v in LidarBackbone(preset("embedded")).state_dict().items()}
    assert doc and sd == doc
    # with BatchNorm only `.bn.` entries are added
    bn = LidarBackbone(preset("embedded"), bn=True).state_dict()
    assert {k for k in bn if ".bn." not in k} == set(doc)


def expected_names(cams: bool):
    """fourd's observed order (core/src/graph/lidar/mod.rs)."""
    names = ["input.points", "lidar.point_stem.fc1", "lidar.point_stem.fc2", "lidar.p2v.s1",
             "lidar.stem.conv1", "lidar.stem.conv2"]

    def point(k):
        f = f"lidar.fusion{k}"
        out = [f"lidar.point{k}.v2p", f"lidar.point{k}.mlp", f"lidar.point{k}", f"{f}.image"]
        out += [f"{f}.mlp_fusion.{x}" for x in ("fc1_point", "fc1_image", "fc2", "fc3")]
        out += [f"{f}.mlp_pseudo.fc{i}" for i in (1, 2, 3)] + [f]
        return out + ([f"lidar.point{k}.p2v"] if k < 4 else [])

    res = [f"res{r}.conv{c}" for r in (1, 2) for c in (1, 2)]
    names += point(1)
    for s in range(1, 5):
        names += [f"lidar.down{s}.conv"] + [f"lidar.down{s}.{x}" for x in res]
    names += point(2)
    for u in range(1, 5):
        p = f"lidar.up{u}"
        names += [f"{p}.deconv", f"{p}.concat", f"{p}.res1.conv1", f"{p}.res1.shortcut",
                  f"{p}.res1.conv2", f"{p}.res2.conv1", f"{p}.res2.conv2", f"lidar.v{8 >> (u - 1)}"]
        if u == 2:
            names += point(3)
    return names + point(4) + ["lidar.z"]


def synthetic(n=1500, seed=0):
    g = torch.Generator().manual_seed(seed)
    xyz = torch.randn(n, 3, generator=g) * torch.tensor([6.0, 6.0, 0.8])
    p8 = torch.zeros(n, 8)
    p8[:, :3] = xyz
    p8[:, 4] = torch.rand(n, generator=g)
    k = torch.tensor([[30.0, 0, 32], [0, 30, 24], [0, 0, 1]])
    e = torch.tensor([[0.0, -1, 0, 0], [0, 0, -1, 0], [1, 0, 0, 0], [0, 0, 0, 1]])
    cam = Camera(intrinsic=k, lidar_to_camera=e, width=64, height=48)
    return p8, cam, torch.randn(12, 16, 16, generator=g)


def test_layer_names_shapes_and_fusion_split():
    cfg = preset("tiny")
    m = LidarBackbone(cfg).eval()
    p8, cam, i4 = synthetic()
    rec = Recorder()
    with torch.no_grad():
        out = m(p8, image_maps_i4=[i4], cameras=[cam], rec=rec)
    assert rec.order == expected_names(True)
    n, d = p8.shape[0], cfg.d_model
    nplus = out.pixels.plus.numel()
    assert 0 < nplus < n and out.pixels.minus.numel() == n - nplus
    nv = out.geometry.n_voxels()
    assert rec.layers["lidar.fusion2.image"].shape == (nplus, d)
    assert rec.layers["lidar.fusion2.mlp_pseudo.fc1"].shape == (n - nplus, cfg.widths[4])
    assert rec.layers["lidar.point2.p2v"].shape == (nv[4], cfg.widths[4])
    assert rec.layers["lidar.point3.p2v"].shape == (nv[2], cfg.widths[6])
    assert out.v8.shape == (nv[3], d) and out.v1.shape == (nv[0], d) and out.z.shape == (n, d)
    # fusion merges the two MLPs back in point order
    f = rec.layers["lidar.fusion3"]
    assert torch.equal(f[out.pixels.plus], rec.layers["lidar.fusion3.mlp_fusion.fc3"])
    assert torch.equal(f[out.pixels.minus], rec.layers["lidar.fusion3.mlp_pseudo.fc3"])
    # without cameras every point takes MLP_pseudo
    rec2 = Recorder()
    with torch.no_grad():
        m(p8, rec=rec2)
    assert rec2.layers["lidar.fusion1.image"].shape == (0, d)
    assert rec2.layers["lidar.fusion1.mlp_pseudo.fc3"].shape == (n, cfg.widths[0])


def test_backbone_trains():
    cfg = preset("tiny")
    m = LidarBackbone(cfg, bn=True).train()
    p8, cam, i4 = synthetic(400, seed=1)
    i4.requires_grad_(True)
    out = m(p8, image_maps_i4=[i4], cameras=[cam])
    (out.z.square().mean() + out.v8.square().mean()).backward()
    assert m.down4.res2.conv2.weight.grad is not None and i4.grad is not None
    assert m.fusion1.mlp_fusion.fc1_image.weight.grad.abs().sum() > 0


def test_compare_layers():
    a = {"lidar.x": torch.ones(3), "lidar.y": torch.zeros(2), "image.i4": torch.ones(1)}
    b = {"lidar.x": torch.ones(3, dtype=torch.float64) * (1 + 1e-6), "lidar.y": torch.zeros(2)}
    rows = dict(compare_layers(a, b, "lidar."))
    assert set(rows) == {"lidar.x", "lidar.y"}
    assert abs(rows["lidar.x"] - 1e-6) < 1e-9 and rows["lidar.y"] == 0.0
    assert compare_layers(a, {}, "lidar.")[0][1] == math.inf
    assert [n for n, _ in compare_layers(a, b, "lidar.", ["lidar.y", "image.i4", "lidar.x"])] == ["lidar.y", "lidar.x"]
    assert rel_rms(torch.ones(2), torch.ones(3)) == math.inf


def traces():
    if not (TRACES / "READY").exists():
        return []
    return sorted(p for p in TRACES.glob("*_*.safetensors") if "_seeded" not in p.stem)


def trace_weights(trace: Path) -> Path:
    """The trace's own model file, else ``{config}_seeded[_kitti]`` beside it."""
    from fourd_torch.parity import load_trace, trace_model

    _, meta = load_trace(str(trace))
    m = trace_model(meta)
    if m and Path(m).exists():
        return Path(m)
    cfg, source = trace.stem.split("_")[:2]
    return TRACES / (f"{cfg}_seeded_kitti.safetensors" if source == "kitti" else f"{cfg}_seeded.safetensors")


@pytest.mark.skipif(not (TRACES / "READY").exists(), reason=f"no {TRACES}/READY")
@pytest.mark.parametrize("trace", traces(), ids=lambda p: p.stem)
def test_lidar_matches_fourd_trace(trace, capsys):
    weights = trace_weights(trace)
    if not weights.exists():
        pytest.skip(f"no {weights}")
    # Every step of the tiny traces; the embedded ones (32k-65k points, six
    # cameras) only on step 0 unless FOURD_PARITY_FULL=1: step 1 adds the
    # previous scan, which the tiny traces already cover.
    full = os.environ.get("FOURD_PARITY_FULL") == "1" or trace.stem.startswith("tiny")
    rows, orders = lidar_parity(str(trace), str(weights), max_steps=None if full else 1)
    bad = []
    for i, (r, o) in enumerate(zip(rows, orders)):
        with capsys.disabled():
            print(f"\n{trace.stem} step {i}: {len(r)} layers, worst:\n{format_table(r, worst=5)}")
        assert r, f"step {i}: no lidar layers in the trace"
        assert o is None, f"step {i}: layer order differs"
        bad += [(i, n, e) for n, e in r if not e <= TOLERANCE]
    assert not bad, f"layers over {TOLERANCE}: {bad[:20]}"
