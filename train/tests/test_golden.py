"""The committed PyTorch golden files (golden/<case>/torch.*) are what this
package computes now, and the comparison that guards them can fail."""

import copy
import json

import pytest
import torch
from safetensors.torch import load_file

from fourd_torch.config import Config
from fourd_torch.golden import CASES, Case, case_weights, compare, repo_root, run_case


@pytest.fixture(scope="module")
def reruns(data_dir, tmp_path_factory):
    work = tmp_path_factory.mktemp("golden")
    out = {}
    for name, case in CASES.items():
        d = repo_root() / "golden" / name
        want = json.loads((d / "torch.json").read_text())
        want_out = load_file(str(d / "torch.safetensors"))
        got, got_out = run_case(case, data_dir, work)
        out[name] = (want, want_out, got, got_out)
    return out


@pytest.mark.parametrize("case", list(CASES))
def test_committed_golden_is_reproduced(reruns, case):
    want, want_out, got, got_out = reruns[case]
    assert got["frames"] == want["frames"] > 0
    assert len(got["layers"]) > 250
    errs = compare(case, want, got, want_out, got_out)
    assert not errs, "\n".join(errs)


def test_tampered_layer_value_is_named(reruns):
    want, want_out, got, got_out = reruns["tiny_sim"]
    bad = copy.deepcopy(want)
    layer = bad["layers"][len(bad["layers"]) // 2]
    layer["mean"] += 1e-3 * max(layer["rms"], 1e-6)
    errs = compare("tiny_sim", bad, got, want_out, got_out)
    assert any(layer["name"] + ".mean" in e for e in errs), errs


def test_tampered_labels_are_named(reruns):
    want, want_out, got, got_out = reruns["tiny_sim"]
    bad = {k: v.clone() for k, v in want_out.items()}
    cls = bad["frame1.class"]
    n = max(1, cls.numel() // 100)  # 1 % of the points, over the 0.1 % tolerance
    cls[:n] = torch.where(cls[:n] == 3, torch.full_like(cls[:n], 4), torch.full_like(cls[:n], 3))
    errs = compare("tiny_sim", want, got, bad, got_out)
    assert any("frame1.class" in e for e in errs), errs


def test_trained_case_is_the_shipped_model(reruns):
    # The trained case runs the committed model at its config's own score
    # threshold, and predicts like a trained model: several classes.
    want, want_out, got, got_out = reruns["trained_sim"]
    assert got["model"] == want["model"] == "models/small.safetensors"
    assert got["score_threshold"] == Config.load("small").score_threshold == 0.3
    assert all(reruns[c][2]["model"] == "seeded" for c in CASES if c != "trained_sim")
    cls = torch.cat([v.to(torch.int64) for k, v in want_out.items() if k.endswith(".class")])
    classes = torch.unique(cls[cls >= 0])
    assert classes.numel() >= 5, classes.tolist()


def test_model_of_another_config_is_refused(tmp_path):
    case = Case("wrong", "tiny", "nuscenes", [], model="models/small.safetensors")
    with pytest.raises(ValueError, match="'small' model"):
        case_weights(case, tmp_path)
