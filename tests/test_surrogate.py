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


# ---------------------------------------------------------------------------- start families, fixed gaits
#: drawn over two hinge ratios and two spacings, every design at both conditions of SCENE (200 and 240 Hz)
FAMILY_DATA = {**DATA, "n_samples": 12, "drive": "conditions", "frequency_hz": [200.0, 240.0], "amplitude_mm": [0.2, 0.2],
               "hinge_ratios": [0.12, 0.15], "spacings_mm": [14.0, 15.0], "max_shift_mm": 0.12, "cfl": 0.5}


@pytest.fixture(scope="module")
def families(tmp_path_factory):
    root = tmp_path_factory.mktemp("families")
    exp = load_experiment(write_configs(root / "cfg", data=FAMILY_DATA))
    generate(exp, root / "data", progress=False, log=lambda m: None)
    return exp, root / "data"


def test_family_samples_pair_designs_with_both_gaits_inside_the_box(families):
    from metarobo.surrogate import family_bases

    exp, data = families
    sb = sample_batch(exp, 0)
    assert sb.frequency_hz.tolist() == [200.0, 240.0, 200.0, 240.0] and (sb.amplitude_mm == 0.2).all()
    assert np.array_equal(sb.corners[0::2], sb.corners[1::2])  # each design at both conditions, consecutive
    bases = {(fam.hinge_ratio, fam.spacing_mm, fam.angle_deg): d for fam, d in family_bases(exp)}
    assert len(bases) == 2 * 2 * 2
    for i in range(len(sb.corners)):
        base = bases[(sb.hinge_ratio[i], sb.spacing_mm[i], sb.angle_deg[i])]
        assert np.abs(sb.corners[i] - base.corners.numpy()).max() <= 0.12 + 1e-12  # the max_shift_mm box of its own family
        assert feasible(base.with_corners(torch.as_tensor(sb.corners[i : i + 1])), base, exp.data.constraints).all()
    manifest, arrays = load_dataset(data, require_complete=True)
    assert manifest["samples_per_design"] == 2 and np.array_equal(arrays["design_index"], np.arange(12) // 2)
    assert set(arrays["spacing_mm"]) <= {14.0, 15.0} and arrays["valid"].all()
    split = split_indices(arrays["design_index"], 0, 0.3, 0.3)
    for idx in split.values():  # a design's two gaits never straddle the split
        assert set(arrays["design_index"][idx]).isdisjoint(set(np.delete(arrays["design_index"], idx)))


def test_dataset_cfl_steps_the_stiffest_family(families):
    from metarobo.simulate import stable_step
    from metarobo.surrogate import family_bases
    from metarobo.system import System
    from training.dataset import dataset_step

    exp, data = families
    steps = [stable_step(System(exp.scene.replace(design=d)), 0.5)[0] for _, d in family_bases(exp)]
    assert dataset_step(exp) == min(steps) < max(steps)  # the 14 mm families are lighter: a smaller step
    assert json.loads((data / "manifest.json").read_text())["dt_s"] == min(steps)


def test_scaled_layout_takes_the_spacing_out_of_the_offsets(families, tmp_path):
    from metarobo.geometry import rotating_squares

    exp, data = families
    lay = expected_layout(exp)
    assert lay.version == 2 and lay.globals_[-1] == "spacing_mm" and lay.spacing_mm == (14.0, 15.0)
    assert FeatureLayout.from_dict(lay.to_dict()) == lay
    module, _ = train(exp, [data], tmp_path / "run", TrainSettings.from_dict(exp.training), progress=False)
    d14 = rotating_squares(4, 3, 15.0, 14.0, 0.15).corners[None].float()
    torch.testing.assert_close(module.scale(d14), torch.tensor([14.0 / 15.0]))  # the reference is the 15 mm design
    assert module.offsets(d14).abs().max() < 1e-4  # a scaled rotating-squares design has no offsets left
    g = module.global_features(torch.tensor([200.0]), torch.tensor([0.2]), d14)
    torch.testing.assert_close(g, torch.tensor([[-1.0, -1.0, -1.0]]))
    export_weights(module, tmp_path / "s.ckpt")
    loaded = load_surrogate(tmp_path / "s.ckpt", lay)
    torch.testing.assert_close(loaded.predict_mm(d14, torch.tensor([240.0]), torch.tensor([0.2])),
                               module.predict_mm(d14, torch.tensor([240.0]), torch.tensor([0.2])))
    with pytest.raises(SurrogateError, match="feature layout"):  # an unscaled (version 1) scene does not take it
        load_surrogate(tmp_path / "s.ckpt", FeatureLayout(4, 3, 8, (200.0, 240.0), (0.2, 0.2)))


@pytest.mark.parametrize(("change", "message"), [
    ({"n_samples": 11}, "must be multiples of 2"),
    ({"frequency_hz": [210.0, 250.0]}, "the condition at 200.0 Hz, 0.2 mm lies outside"),
    ({"drive": "gaits"}, "dataset.drive: must be one of"),
    ({"cfl": 2.0}, "cfl must be in"),
    ({"hinge_ratios": [0.15, 1.2]}, "hinge_ratios must be"),
    ({"max_shift_mm": 0}, "max_shift_mm"),
])
def test_bad_family_settings_are_refused_in_one_line(tmp_path, change, message):
    from metarobo.errors import ConfigError

    with pytest.raises(ConfigError, match=message) as err:
        load_experiment(write_configs(tmp_path, data={**FAMILY_DATA, **change}))
    assert "\n" not in str(err.value)


def test_thesis_surrogate_config_loads():
    from metarobo.multigait import search_settings
    from metarobo.scene import load_config

    root = Path(__file__).resolve().parents[1] / "experiments"
    exp = load_experiment(root / "surrogate_multigait_thesis.yaml")
    lay = expected_layout(exp)
    assert (lay.n_cols, lay.n_rows, lay.n_points, lay.spacing_mm) == (13, 9, 51, (13.0, 15.0))
    assert len(exp.data.families(exp.scene_cfg)) == 18 and exp.data.drive == "conditions"
    _, s = search_settings(load_config(root / "multigait_thesis.yaml"))
    assert s is not None and s.families and s.free_phase and s.n_screen >= 10_000
    assert Path(s.surrogate_config).resolve() == (root / "surrogate_multigait_thesis.yaml").resolve()
