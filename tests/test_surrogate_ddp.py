"""``metarobo surrogate train --strategy ddp``: 2 CPU processes (gloo) train for one epoch to the
validation loss of one process on the same global batch, and the checkpoint loads in one process.

Each run is a ``metarobo`` process of its own: Lightning's DDP launcher reruns the command line
for the second process, which must not be pytest's."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch
import yaml
from test_cluster import DATA
from test_surrogate import SCENE

from training.dataset import generate, load_experiment
from training.surrogate import SurrogateModule, load_surrogate

ROOT = Path(__file__).resolve().parents[1]
#: 16 samples split 8 / 4 / 4 (seed 0): one step of the whole training set per epoch, 2 validation samples per process
TRAIN = {"seed": 0, "max_epochs": 1, "batch_size": 8, "channels": 8, "n_conv": 2, "head_channels": 2, "hidden": 16, "val_fraction": 0.25,
         "test_fraction": 0.25}


def _train(cfg: Path, data: Path, out: Path, *extra: str) -> dict:
    env = {**os.environ, "PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": "1"}
    cmd = [sys.executable, "-m", "metarobo.cli", "surrogate", "train", str(cfg), "--data", str(data), "--out", str(out), "--quiet", *extra]
    done = subprocess.run(cmd, cwd=out.parent, env=env, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-3000:]
    return json.loads((out / "train.json").read_text())


@pytest.mark.slow
def test_two_ddp_processes_match_one(tmp_path):
    (tmp_path / "scene.yaml").write_text(yaml.safe_dump(SCENE))
    cfg = tmp_path / "surrogate.yaml"
    cfg.write_text(yaml.safe_dump({"scene_config": "scene.yaml", "dataset": DATA, "training": TRAIN}))
    data = tmp_path / "data"
    generate(load_experiment(cfg), data, progress=False, log=lambda m: None)
    one = _train(cfg, data, tmp_path / "one")
    two = _train(cfg, data, tmp_path / "two", "--devices", "2", "--strategy", "ddp")
    assert one["epochs"] == two["epochs"] == 1
    assert two["metrics"]["val_loss"] == pytest.approx(one["metrics"]["val_loss"], rel=1e-4)  # an MSE: the mean of the processes' means
    # an RMSE per batch, averaged: 2 batches of 2 samples are not 1 of 4 (the non-linear metric, not the training, differs)
    assert two["metrics"]["val_rmse_mm"] == pytest.approx(one["metrics"]["val_rmse_mm"], rel=0.1)
    assert two["metrics"]["val_loss"] != pytest.approx(_train(cfg, data, tmp_path / "longer", "--max-epochs", "3")["metrics"]["val_loss"], rel=1e-3)
    # the checkpoints of the 2-process run load in this one process, with both APIs
    small = load_surrogate(tmp_path / "two" / "surrogate.ckpt")
    best = SurrogateModule.load_from_checkpoint(two["best_checkpoint"], map_location="cpu")
    for name, value in small.state_dict().items():
        torch.testing.assert_close(best.state_dict()[name], value)


def test_the_global_batch_must_divide_over_the_processes(tmp_path, monkeypatch):
    import pytorch_lightning as pl

    from metarobo.errors import ConfigError
    from training import surrogate

    monkeypatch.setattr(pl.Trainer, "world_size", property(lambda self: 3))
    (tmp_path / "scene.yaml").write_text(yaml.safe_dump(SCENE))
    cfg = tmp_path / "surrogate.yaml"
    cfg.write_text(yaml.safe_dump({"scene_config": "scene.yaml", "dataset": {**DATA, "n_samples": 8}, "training": TRAIN}))
    exp = load_experiment(cfg)
    generate(exp, tmp_path / "data", progress=False, log=lambda m: None)
    with pytest.raises(ConfigError, match="batch_size 8 is the global batch; it must be a multiple of the 3 processes"):
        surrogate.train(exp, [tmp_path / "data"], tmp_path / "run", surrogate.TrainSettings.from_dict(TRAIN), progress=False)
