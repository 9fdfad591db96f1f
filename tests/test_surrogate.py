"""Surrogate dataset (shards, manifest, resume, corruption), model, training and checkpoint checks
on a tiny 4 x 3 scene (a few seconds of simulation in all)."""

from __future__ import annotations

import dataclasses
import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml

from training.dataset import (
    DatasetError,
    feasible,
    generate,
    load_dataset,
    load_datasets,
    load_experiment,
    parse_shard,
    sample_batch,
)
from training.surrogate import (
    FeatureLayout,
    SurrogateError,
    TrainSettings,
    expected_layout,
    export_weights,
    load_surrogate,
    split_indices,
    train,
)

SCENE = {
    "grid": {"n_cols": 4, "n_rows": 3},
    "design": {"type": "rotating_squares", "angle_deg": 15, "spacing_mm": 15, "hinge_ratio": 0.15},
    "material": {"stiffness": "dynamic"},
    "effects": ["hinges", {"type": "ground_damping", "zeta": 0.2}],
    "clamps": ["bottom_left", "bottom_right"],
    "drives": [{"block": "top_left", "direction_deg": 90, "signal": {"type": "raised_cosine", "frequency_hz": 200.0, "amplitude_mm": 0.2}}],
    "endeffector": "top_right",
    "conditions": [
        {"frequency_hz": 200.0, "amplitude_mm": 0.2, "target": {"type": "ellipse", "ra_mm": 0.02, "rb_mm": 0.01, "direction": "cw", "n_points": 8}},
        {"frequency_hz": 240.0, "amplitude_mm": 0.2, "target": {"type": "ellipse", "ra_mm": 0.02, "rb_mm": 0.01, "direction": "ccw", "n_points": 8}},
    ],
    "simulation": {"n_periods": 2, "solver": "verlet", "cfl": 0.5},
    "optimizer": {"maxeval": 2, "parametrisation": "free_corners", "max_shift_mm": 0.5, "optimize_frequency": False, "optimize_amplitude": False,
                  "constraints": {"min_corner_angle_deg": 30.0, "min_gap_angle_deg": 0.0, "min_edge_mm": 3.0, "hinge_length_ratio": [0.7, 1.5]}},
}
DATA = {"n_samples": 10, "batch_size": 4, "seed": 3, "frequency_hz": [190.0, 250.0], "amplitude_mm": [0.15, 0.25], "angles_deg": [14.0, 15.0],
        "max_perturbation_mm": 0.1, "n_periods": 2, "n_points": 8, "dtype": "float32"}
TRAIN = {"seed": 0, "max_epochs": 1, "batch_size": 4, "channels": 8, "n_conv": 2, "head_channels": 2, "hidden": 16, "val_fraction": 0.3, "test_fraction": 0.3}


def write_configs(folder: Path, scene: dict = SCENE, data: dict = DATA) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "scene.yaml").write_text(yaml.safe_dump(scene))
    (folder / "surrogate.yaml").write_text(yaml.safe_dump({"scene_config": "scene.yaml", "dataset": data, "training": TRAIN}))
    return folder / "surrogate.yaml"


class Interrupt(Exception):
    pass


def interrupt_after(n: int):
    seen = []

    def log(msg: str) -> None:
        seen.append(msg)
        if len(seen) >= n:
            raise Interrupt

    return log


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    """A complete tiny dataset, generated in two shards with an interruption in between."""
    root = tmp_path_factory.mktemp("surrogate")
    exp = load_experiment(write_configs(root / "cfg"))
    data = root / "data"
    with pytest.raises(Interrupt):
        generate(exp, data, (0, 2), progress=False, log=interrupt_after(1))
    first = sorted(p.name for p in data.rglob("batch-*.npz"))
    generate(exp, data, (0, 2), progress=False, log=lambda m: None)
    generate(exp, data, (1, 2), progress=False, log=lambda m: None)
    return exp, data, first


def test_resume_keeps_every_sample_once(tiny):
    exp, data, first = tiny
    assert first == ["batch-000000.npz"]  # the interrupted run kept its finished batch
    manifest, arrays = load_dataset(data, require_complete=True)
    assert sorted(arrays["sample_index"].tolist()) == list(range(exp.data.n_samples))
    assert manifest["n_batches"] == 3 and manifest["seed"] == 3
    assert np.array_equal(arrays["corners"][:4], sample_batch(exp, 0).corners.astype(np.float32))  # deterministic per batch
    assert arrays["valid"].all() and np.isfinite(arrays["trajectory"]).all()
    assert (arrays["periodicity_mm"] >= 0).all() and arrays["costs_mm"].shape == (10, 2)
    res = generate(exp, data, (1, 2), progress=False, log=lambda m: None)
    assert res["simulated"] == 0 and res["skipped"] == 1


def test_sampled_designs_are_manufacturable(tiny):
    exp, _, _ = tiny
    sb = sample_batch(exp, 1)
    design = exp.reference.with_corners(torch.as_tensor(sb.corners))
    assert feasible(design, exp.reference, exp.data.constraints).all()
    assert (sb.scale_mm <= exp.data.max_perturbation_mm).all()


def test_corrupt_and_mismatched_batches_are_reported(tiny, tmp_path):
    exp, data, _ = tiny
    copy = tmp_path / "data"
    shutil.copytree(data, copy)
    victim = next(copy.glob("shard-001-of-002/batch-*.npz"))
    victim.write_bytes(victim.read_bytes()[:200])
    with pytest.raises(DatasetError, match="corrupt batch file"):
        load_dataset(copy)
    with pytest.raises(DatasetError, match="corrupt batch file"):
        generate(exp, copy, (1, 2), progress=False, log=lambda m: None)

    other = load_experiment(write_configs(tmp_path / "other", data={**DATA, "seed": 4}))
    with pytest.raises(DatasetError, match="config_hash"):
        generate(other, data, (0, 2), progress=False, log=lambda m: None)
    foreign = tmp_path / "foreign"
    generate(dataclasses.replace(other, data=dataclasses.replace(other.data, n_samples=4)), foreign, progress=False, log=lambda m: None)
    shutil.copy(next(foreign.glob("shard-*/batch-000000.npz")), victim)
    with pytest.raises(DatasetError, match="mismatched batch file"):
        load_dataset(copy)


def test_batches_of_two_shard_layouts_are_not_mixed(tiny, tmp_path):
    _, data, _ = tiny
    copy = tmp_path / "data"
    shutil.copytree(data, copy)
    (copy / "shard-000-of-001").mkdir()
    shutil.copy(copy / "shard-000-of-002" / "batch-000000.npz", copy / "shard-000-of-001" / "batch-000000.npz")
    with pytest.raises(DatasetError, match="stored twice"):
        load_dataset(copy)


def test_datasets_of_different_scenes_are_not_combined(tiny, tmp_path):
    _, data, _ = tiny
    _, one = load_datasets([data])
    _, both = load_datasets([data, data])
    assert len(both["valid"]) == 2 * len(one["valid"]) and set(both["part"]) == {0, 1}
    copy = tmp_path / "data"
    shutil.copytree(data, copy)
    man = json.loads((copy / "manifest.json").read_text())
    (copy / "manifest.json").write_text(json.dumps({**man, "n_periods": 3}))
    with pytest.raises(DatasetError, match="n_periods differ"):
        load_datasets([data, copy])


def test_parse_shard():
    assert parse_shard("1/4") == (1, 4) and parse_shard(None) == (0, 1)
    for bad in ("4/4", "x", "1/0"):
        with pytest.raises(Exception, match="shard"):
            parse_shard(bad)


def test_split_is_stable_when_the_dataset_grows():
    small = split_indices(np.arange(50), 0, 0.1, 0.2)
    big = split_indices(np.arange(200), 0, 0.1, 0.2)
    for name in small:
        assert set(small[name]) == set(big[name][big[name] < 50])


def test_train_resume_checkpoint_and_layout_checks(tiny, tmp_path):
    exp, data, _ = tiny
    settings = TrainSettings.from_dict(exp.training)
    module, trainer = train(exp, [data], tmp_path / "run", settings, progress=False)
    assert trainer.current_epoch == 1 and "val_rmse_mm" in trainer.callback_metrics
    _, trainer2 = train(exp, [data], tmp_path / "run", TrainSettings.from_dict(exp.training, max_epochs=2), resume=True, progress=False)
    assert trainer2.current_epoch == 2
    assert (tmp_path / "run" / "logs").exists() and (tmp_path / "run" / "tensorboard").exists()

    small = tmp_path / "surrogate.ckpt"
    export_weights(module, small)
    loaded = load_surrogate(small, expected_layout(exp))
    corners = exp.reference.corners[None].float().repeat(2, 1, 1, 1).requires_grad_(True)
    f, a = torch.tensor([200.0, 220.0]), torch.tensor([0.2, 0.2])
    path = loaded.predict_mm(corners, f, a)
    assert path.shape == (2, 8, 2)
    torch.testing.assert_close(path, module.predict_mm(corners, f, a))
    (g,) = torch.autograd.grad(path.pow(2).sum(), corners)
    assert torch.isfinite(g).all() and g.abs().sum() > 0  # differentiable: gradients can drive an optimiser

    lay = expected_layout(exp)
    with pytest.raises(SurrogateError, match=r"trained for a 4 x 3 grid, the scene is 5 x 3"):
        load_surrogate(small, dataclasses.replace(lay, n_cols=5))
    with pytest.raises(SurrogateError, match="feature layout"):
        load_surrogate(small, dataclasses.replace(lay, version=lay.version + 1))
    with pytest.raises(SurrogateError, match="phase samples"):
        load_surrogate(small, dataclasses.replace(lay, n_points=12))
    bogus = tmp_path / "bogus.ckpt"
    torch.save({"state_dict": {}}, bogus)
    with pytest.raises(SurrogateError, match="not a metarobo surrogate checkpoint"):
        load_surrogate(bogus)


def test_feature_layout_roundtrip():
    lay = FeatureLayout(13, 9, 24, (12.0, 20.0), (1.5, 2.5))
    assert FeatureLayout.from_dict(lay.to_dict()) == lay
