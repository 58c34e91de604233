"""Whole-network parity: fourd's f32 path against this PyTorch model.

A model initialised here (PyTorch's default init, seeded) is exported with
``python -m fourd_torch.export``; ``fourd trace`` runs it in fourd's f32
engine on real and simulated inputs and records every named layer; this
model runs the same inputs and every layer is compared (relative RMS, the
bound in ``fourd_torch.network_parity.LAYER_BOUND``), then the per-point classes
and track ids (>= 99.9 % agreement, near-ties counted as agreeing, see
``whole_model_parity``).

The embedded simulated drive is left to the golden check (`golden/sim`,
fourd's f32 path against PyTorch's outputs on every `cargo test`) to keep
the test command's time; `python -m fourd_torch.network_parity --config
embedded --source sim` runs it here.
"""

import pytest

from fourd_torch.network_parity import whole_model_parity

CASES = [
    ("tiny", "sim"),
    ("tiny", "kitti"),
    ("tiny", "nusc"),
    ("embedded", "kitti"),
    ("embedded", "nusc"),
]


@pytest.mark.parametrize("config,source", CASES)
def test_whole_model_parity(config, source, fourd_bin, data_dir, tmp_path):
    r = whole_model_parity(config, source, fourd_bin, data_dir, tmp_path)
    print(r.table())
    assert not r.missing, f"layers only one side has: {r.missing[:10]}"
    worst = r.worst(1)[0]
    assert worst[1] <= r.bound, f"{worst[0]}: relative RMS {worst[1]:.3g} > bound {r.bound:.1g}\n{r.table()}"
    assert r.class_agreement >= 0.999, r.table()
    assert r.track_agreement >= 0.999, r.table()
