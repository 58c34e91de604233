"""Export: names and shapes are fourd's (docs/tensors.md), BN is folded,
the file round-trips, and a bad checkpoint is refused naming the file."""

import re
from pathlib import Path

import torch
from safetensors import safe_open
from safetensors.torch import load_file

from fourd_torch.config import Config
from fourd_torch.export import expected_shapes, main as export_main, save_checkpoint
from fourd_torch.model import FourDFormer
from fourd_torch.network_parity import randomise_bn
from fourd_torch.weights import from_fourd, load_fourd, to_fourd

DOCS = Path(__file__).resolve().parents[2] / "docs" / "tensors.md"


def docs_table():
    rows = re.findall(r"^\| \d+ \| `([^`]+)` \| \[([0-9, ]+)\] \|", DOCS.read_text(), re.M)
    return {n: tuple(int(x) for x in s.split(",")) for n, s in rows}


def test_export_names_and_shapes_are_docs_tensors_md():
    want = docs_table()
    assert len(want) > 400
    assert expected_shapes(Config.load("embedded")) == want


def test_export_round_trip_and_bn_folding(tmp_path):
    cfg = Config.load("tiny")
    torch.manual_seed(3)
    model = FourDFormer(cfg, bn=True)
    randomise_bn(model, torch.Generator().manual_seed(4))
    model.eval()
    ck, out = tmp_path / "m.pt", tmp_path / "m.safetensors"
    save_checkpoint(model, ck)
    assert export_main([str(ck), "--out", str(out)]) == 0
    with safe_open(str(out), framework="pt") as f:
        meta = f.metadata()
    assert meta == {"fourd.format": "fourd-float/1", "fourd.config": "tiny"}
    tensors = load_file(str(out))
    assert set(tensors) == set(expected_shapes(cfg))
    assert not any(".bn." in k for k in tensors)
    # Folded then unfolded: a BN-free model with the exported weights gives
    # the BN model's layer outputs to f32 rounding.
    plain = FourDFormer(cfg)
    load_fourd(plain, tensors)
    again = to_fourd(plain.state_dict())
    for k, v in tensors.items():
        assert torch.equal(again[k], v), k
    sd = from_fourd(tensors)
    assert all(torch.equal(sd[k], plain.state_dict()[k]) for k in sd)
    x = torch.randn(1, 3, 48, 64)
    a = model.image.features(x)[0]
    b = plain.image.features(x)[0]
    assert torch.linalg.norm(a - b) <= 1e-5 * torch.linalg.norm(a)


def test_export_refuses_a_wrong_checkpoint(tmp_path, capsys):
    cfg = Config.load("tiny")
    sd = FourDFormer(cfg).state_dict()
    sd.pop("decoder.queries")
    sd["lidar.z.weight"] = torch.zeros(3, 3)
    ck = tmp_path / "bad.pt"
    torch.save({"config": "tiny", "state_dict": sd}, ck)
    assert export_main([str(ck), "--out", str(tmp_path / "x.safetensors")]) == 1
    err = capsys.readouterr().err
    assert str(ck) in err and "missing decoder.queries" in err and "lidar.z.weight" in err
    assert not (tmp_path / "x.safetensors").exists()
