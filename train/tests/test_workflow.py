"""The README's workflow: a PyTorch checkpoint -> export -> fourd calibrate
-> fourd eval, on the tiny config (a simulated drive)."""

import json
import os
import subprocess
import sys
from pathlib import Path

TRAIN = str(Path(__file__).resolve().parents[1])


def run(cmd, cwd):
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([TRAIN, os.environ.get("PYTHONPATH", "")]))
    r = subprocess.run(cmd, cwd=cwd, capture_output=True, text=True, env=env)
    assert r.returncode == 0, f"{' '.join(map(str, cmd))}:\n{r.stdout}\n{r.stderr}"
    return r.stdout


def test_checkpoint_export_calibrate_eval(fourd_bin, tmp_path):
    py = [sys.executable, "-m"]
    run(py + ["fourd_torch.init", "--config", "tiny", "--seed", "2", "--out", "model.pt"], tmp_path)
    run(py + ["fourd_torch.export", "model.pt", "--out", "model.safetensors"], tmp_path)
    run([fourd_bin, "calibrate", "--model", "model.safetensors", "--config", "tiny", "--data", "sim",
         "--method", "minmax", "--clips", "1", "--sweep-points", "0", "--out", "model.fdm",
         "--report", "report.json"], tmp_path)
    run([fourd_bin, "eval", "--model", "model.fdm", "--float", "model.safetensors", "--config", "tiny",
         "--sim", "3", "--frames", "2", "--out", "out"], tmp_path)
    report = json.loads((tmp_path / "out" / "report.json").read_text())
    assert report, "empty eval report"
    assert len(list((tmp_path / "out").glob("*.label"))) == 2
