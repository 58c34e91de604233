"""Training: the training forward agrees with inference, a few steps
reduce the loss, --resume is bit-identical, checkpoints export, stage 2
trains only the TAM, and two DDP processes run under torchrun."""

import json
import os
import socket
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from fourd_torch import export, train
from fourd_torch.config import Config
from fourd_torch.data import Drive
from fourd_torch.forward import train_forward
from fourd_torch.model import FourDFormer
from fourd_torch.record import Recorder

from synth_drive import write_drive

TRAIN = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def drive(tmp_path_factory):
    return write_drive(tmp_path_factory.mktemp("drive") / "d", frames=4, points=250)


@pytest.fixture(scope="module")
def camera_drive(tmp_path_factory):
    return write_drive(tmp_path_factory.mktemp("drive") / "c", frames=3, points=250, cameras=1)


def _log(out):
    return [json.loads(x) for x in (out / "log.jsonl").read_text().splitlines()]


def _run(drive, out, *extra):
    args = ["--config", "tiny", "--data", str(drive), "--out", str(out), "--no-progress", "--lr", "1e-3", *extra]
    assert train.main(args) == 0


def test_train_forward_matches_inference(camera_drive):
    torch.manual_seed(0)
    cfg = Config.load("tiny")
    m = FourDFormer(cfg).eval()
    clip, _ = Drive(camera_drive).clip(2, cfg.capacities.max_image)
    before = m.step(clip)
    rec = Recorder()
    m.reset()
    m.step(clip, rec)
    out = train_forward(m, clip)
    assert out.mask_logits[-1].requires_grad

    # The training forward's sparse convs sum in another order (im2col), so
    # it equals inference to f32 rounding: relative RMS far below the
    # parity bound (1e-4), not bit for bit.
    def close(a, b):
        a, b = a.detach().double(), b.double()
        assert a.shape == b.shape and (a - b).norm() <= 1e-5 * b.norm() + 1e-12

    close(out.mask_logits[-1], rec.layers["decoder.head4.mask_logits"])
    close(out.mask_logits[0], rec.layers["decoder.head1.mask_logits"])
    close(out.class_logits[-1], rec.layers["decoder.head4.class_logits"])
    close(out.fused[0], rec.layers["lidar.fusion1.mlp_fusion.fc3"])
    assert out.fused[0].shape == out.pseudo[0].shape and out.fused[0].shape[0] > 0
    m.reset()
    after = m.step(clip)
    assert torch.equal(before.cls, after.cls) and torch.equal(before.confidence, after.confidence)


def test_few_steps_reduce_the_loss(drive, tmp_path):
    out = tmp_path / "run"
    _run(drive, out, "--steps", "5", "--no-augment", "--ckpt-every", "100", "--warmup", "0")
    log = _log(out)
    assert len(log) == 5 and all(r["clips_per_s"] > 0 for r in log)
    last = sum(r["loss"] for r in log[-2:]) / 2
    assert last < log[0]["loss"] * 0.9, [r["loss"] for r in log]


def test_resume_is_bit_identical_and_exports(drive, tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    _run(drive, a, "--steps", "3", "--ckpt-every", "2", "--max-points", "200")
    b.mkdir()
    (b / "last.pt").write_bytes((a / "ckpt_000002.pt").read_bytes())
    _run(drive, b, "--steps", "3", "--ckpt-every", "2", "--max-points", "200", "--resume")
    sa = torch.load(a / "last.pt", weights_only=True)
    sb = torch.load(b / "last.pt", weights_only=True)
    assert sa["step"] == sb["step"] == 3
    for k, v in sa["state_dict"].items():
        assert torch.equal(v, sb["state_dict"][k]), k
    assert [r["loss"] for r in _log(a)][2:] == [r["loss"] for r in _log(b)]
    assert export.main([str(b / "last.pt"), "--out", str(tmp_path / "m.safetensors")]) == 0
    assert (tmp_path / "m.safetensors").stat().st_size > 10_000


def test_batch_norm_training_exports_folded(drive, tmp_path):
    out = tmp_path / "bn"
    _run(drive, out, "--steps", "2", "--bn", "--ckpt-every", "100")
    sd = torch.load(out / "last.pt", weights_only=True)["state_dict"]
    assert any(".bn.running_mean" in k for k in sd)
    f = tmp_path / "bn.safetensors"
    assert export.main([str(out / "last.pt"), "--out", str(f)]) == 0
    from safetensors.torch import load_file

    assert not any(".bn." in k for k in load_file(f))


def test_stage2_trains_only_the_tam(drive, tmp_path):
    torch.manual_seed(2)
    init = tmp_path / "init.pt"
    export.save_checkpoint(FourDFormer(Config.load("tiny")), init)
    s2 = tmp_path / "s2"
    _run(drive, s2, "--stage", "2", "--init", str(init), "--steps", "2", "--batch", "2", "--max-points", "200",
         "--val-data", str(drive))
    log = _log(s2)
    assert all(r["pairs"] > 0 and 0 < r["pos"] < r["pairs"] for r in log)
    # validation at the last step scores every pair of the validation drive
    assert log[-1]["val_pairs"] > 0 and 0 <= log[-1]["val_recall"] <= 1
    assert (s2 / "best.pt").exists() and (s2 / "tracklets.pt").exists()
    a = torch.load(init, weights_only=True)["state_dict"]
    b = torch.load(s2 / "last.pt", weights_only=True)["state_dict"]
    changed = {k for k in a if not torch.equal(a[k], b[k])}
    assert changed and all(k.startswith("tam.") for k in changed)


def test_stage2_cache_is_reused_only_when_its_inputs_match(drive, tmp_path):
    torch.manual_seed(3)
    init = tmp_path / "init.pt"
    export.save_checkpoint(FourDFormer(Config.load("tiny")), init)
    s2 = tmp_path / "s2"
    args = ("--stage", "2", "--init", str(init), "--steps", "1", "--max-points", "200")
    _run(drive, s2, *args)
    cache = s2 / "tracklets.pt"
    first = cache.stat().st_mtime_ns
    _run(drive, s2, *args[:-2], "--steps", "2", "--resume", "--max-points", "200")
    assert cache.stat().st_mtime_ns == first  # same data, init and capacities: reused
    _run(drive, s2, *args[:-1], "150")
    assert cache.stat().st_mtime_ns != first  # other capacities: rebuilt


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_ddp_two_processes(drive, tmp_path):
    out = tmp_path / "ddp"
    env = dict(os.environ, PYTHONPATH=str(TRAIN), OMP_NUM_THREADS="1")
    cmd = [sys.executable, "-m", "torch.distributed.run", "--nproc_per_node", "2", "--master_port",
           str(_free_port()), "-m", "fourd_torch.train", "--config", "tiny", "--data", str(drive),
           "--out", str(out), "--steps", "2", "--threads", "1", "--max-points", "150", "--no-progress"]
    r = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=240)
    assert r.returncode == 0, r.stderr[-3000:]
    log = _log(out)
    assert [x["step"] for x in log] == [1, 2]
    assert log[0]["clips_per_s"] > 0
    ck = torch.load(out / "last.pt", weights_only=True)
    assert ck["step"] == 2
