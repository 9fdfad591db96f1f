"""The walker-velocity surrogate (issue 20): generate (batched, sharded, resumable) -> train ->
eval -> surrogate-assisted ``optimize-velocity``, end to end at tiny sizes (3 periods, a few
designs), and the one-line errors of a wrong surrogate config."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import yaml

from metarobo.cli import main

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def configs(tmp_path_factory) -> dict:
    """A 3-period velocity config (1 period scored) and its tiny surrogate config."""
    tmp = tmp_path_factory.mktemp("walker_surrogate")
    scene = yaml.safe_load((ROOT / "experiments" / "walker_velocity.yaml").read_text())
    scene["design"]["path"] = str(ROOT / "envs" / "data" / "walker_path_design.npy")
    scene["simulation"]["n_periods"] = 3
    scene["velocity"]["n_cycles"] = 1
    scene["surrogate"] = "surrogate.yaml"  # optimize-velocity's default: the assisted search with this surrogate config
    (tmp / "velocity.yaml").write_text(yaml.safe_dump(scene))
    sur = yaml.safe_load((ROOT / "experiments" / "surrogate_walker_velocity.yaml").read_text())
    sur["scene_config"] = "velocity.yaml"
    sur["dataset"].update(n_samples=24, batch_size=6, n_periods=3)
    sur["training"].update(max_epochs=3, batch_size=8, val_fraction=0.25, test_fraction=0.25, channels=8, hidden=32)
    sur["search"] = {"checkpoint": "run/surrogate.ckpt", "n_screen": 64, "n_starts": 1, "surrogate_maxeval": 5, "n_verify": 2, "refine_maxeval": 2}
    (tmp / "surrogate.yaml").write_text(yaml.safe_dump(sur))
    return {"dir": tmp, "scene": tmp / "velocity.yaml", "surrogate": tmp / "surrogate.yaml", "data": tmp / "data"}


def test_generate_is_resumable_and_records_the_velocity(configs):
    from training.dataset import load_dataset

    sur, data = str(configs["surrogate"]), configs["data"]
    for i in range(2):  # two shards
        assert main(["surrogate", "generate", sur, "--out", str(data), "--shard", f"{i}/2", "--quiet"]) == 0
    man, arrays = load_dataset(data, require_complete=True)
    ok = arrays["valid"]  # some designs push blocks through the contact barrier (as some MMA trial points do): NaN, not valid
    assert man["dataset"]["quantity"] == "walker_velocity" and len(ok) == 24 and ok.mean() > 0.5
    assert np.isnan(arrays["velocity_mm_s"][~ok]).all() and np.isfinite(arrays["velocity_mm_s"][ok]).all()
    assert (arrays["overlap_mm"][ok] >= 0).all() and arrays["velocity_mm_s"][ok].std() > 0
    # within the search's box of the start design and one frequency per batch inside [10, 30] Hz
    start = np.load(ROOT / "envs" / "data" / "walker_path_design.npy").reshape(-1, 4, 2)
    assert np.abs(arrays["corners"] - start).max() <= 1.0 + 1e-6
    f = arrays["frequency_hz"].reshape(4, 6)
    assert (f == f[:, :1]).all() and ((f >= 10) & (f <= 30)).all()
    # a stored value is close to what a single run of that design gives (one frequency per batch, the problem's step)
    import torch

    from metarobo.surrogate import load_experiment
    from metarobo.walker import velocity_batch
    from training.dataset import walker_problem

    exp = load_experiment(sur)
    problem = walker_problem(exp, man["dt_s"])
    i = int(np.flatnonzero(ok)[0])
    x = np.concatenate([(arrays["corners"][i].reshape(-1) - problem.theta0.numpy()), [arrays["frequency_hz"][i] / float(problem.f0[0])]])
    alone = velocity_batch(problem, torch.as_tensor(arrays["corners"][i : i + 1], dtype=torch.float64), torch.as_tensor(arrays["frequency_hz"][i : i + 1]))
    # (the stored corners are float32 and the unpacked vector rounds differently: on the floor 1e-16 mm grows to about 1e-5 mm/s here)
    assert -problem.evaluate(x, gradient=False).costs_mm[0] == pytest.approx(float(alone["velocity_mm_s"][0]), abs=1e-3)
    # the batch has a single run's output times and step; its rounding differs (batch composition), which grows on the floor to
    # tenths of a mm/s (the noise floor that 'surrogate eval' measures)
    assert float(alone["velocity_mm_s"][0]) == pytest.approx(float(arrays["velocity_mm_s"][i]), abs=1.0)
    # interrupted generation resumes: a lost batch is simulated again, the others are kept
    lost = sorted(data.glob("shard-000-of-002/batch-*.npz"))[0]
    before = np.load(lost)["velocity_mm_s"]
    lost.unlink()
    assert main(["surrogate", "generate", sur, "--out", str(data), "--shard", "0/2", "--quiet"]) == 0
    np.testing.assert_array_equal(np.load(lost)["velocity_mm_s"], before)


def test_train_eval_and_assisted_search(configs):
    sur, tmp = str(configs["surrogate"]), configs["dir"]
    if not (configs["data"] / "manifest.json").exists():
        assert main(["surrogate", "generate", sur, "--out", str(configs["data"]), "--quiet"]) == 0
    assert main(["surrogate", "train", sur, "--data", str(configs["data"]), "--out", str(tmp / "run"), "--quiet"]) == 0
    train = json.loads((tmp / "run" / "train.json").read_text())
    assert "val_rmse_velocity_mm_s" in train["metrics"] and np.isfinite(train["metrics"]["val_rmse_velocity_mm_s"])
    assert main(["surrogate", "eval", str(tmp / "run" / "surrogate.ckpt"), "--out", str(tmp / "eval"), "--noise-designs", "2"]) == 0
    ev = json.loads((tmp / "eval" / "result.json").read_text())
    assert ev["n_test"] > 0 and ev["velocity_mm_s"]["rmse"] >= 0 and ev["noise_floor"]["smaller_step"]["n"] == 2
    assert ev["noise_floor"]["alone"]["rms_mm_s"] < 1e-6 or ev["noise_floor"]["alone"]["n"] == 2  # alone: another batch composition
    out = tmp / "search"
    assert main(["optimize-velocity", str(configs["scene"]), "--out", str(out), "--quiet"]) == 0  # the config's surrogate: the default
    res = json.loads((out / "result.json").read_text())
    names = [s["stage"] for s in res["stages"]]
    assert names == ["screen", "surrogate MMA", "simulator verification", "simulator refinement"]
    assert res["stages"][2]["designs"] == 2 and res["n_simulator_runs"] == res["stages"][3]["evaluations"] + 1
    history = [json.loads(line) for line in (out / "history.jsonl").read_text().splitlines()]
    assert res["velocity_verified_mm_s"] == pytest.approx(-history[0]["costs_mm"][0])
    assert res["velocity_final_mm_s"] >= res["velocity_verified_mm_s"] - 1e-9 or history[0]["overlap_penalty_mm"] > 0
    assert 10.0 <= res["frequency_hz"] <= 30.0 and (out / "design.npy").exists()
    assert main(["optimize-velocity", str(configs["scene"]), "--out", str(tmp / "sim"), "--simulator-only", "--maxeval", "2", "--quiet"]) == 0
    sim = json.loads((tmp / "sim" / "result.json").read_text())
    assert "stages" not in sim and sim["n_evaluations"] == 2


def test_a_wrong_surrogate_config_is_one_line(configs, capsys, tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text((ROOT / "experiments" / "surrogate_multigait.yaml").read_text().replace("scene_config: multigait.yaml",
                                                                                           f"scene_config: {ROOT / 'experiments' / 'multigait.yaml'}"))
    assert main(["optimize-velocity", str(configs["scene"]), "--out", str(tmp_path / "o"), "--surrogate", str(bad), "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "walker_velocity" in err[0]
    other = yaml.safe_load(configs["scene"].read_text())
    other["optimizer"]["max_shift_mm"] = 0.5  # not the box the surrogate was drawn in
    (tmp_path / "other.yaml").write_text(yaml.safe_dump(other))
    spec = yaml.safe_load(configs["surrogate"].read_text())
    spec["search"]["checkpoint"] = str(configs["dir"] / "run" / "surrogate.ckpt")
    (tmp_path / "sur.yaml").write_text(yaml.safe_dump({**spec, "scene_config": str(configs["scene"])}))
    assert main(["optimize-velocity", str(tmp_path / "other.yaml"), "--out", str(tmp_path / "o2"), "--surrogate", str(tmp_path / "sur.yaml"),
                 "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "max_shift_mm" in err[0]


def test_compare_timeline_takes_the_best_feasible_single_run(tmp_path):
    from metarobo.optimize import append_history
    from training.walker_compare import reach_time, timeline, velocity_at

    recs = [{"eval": 0, "cost_mm": -10.0, "costs_mm": [-10.0], "violation": 0.0}, {"eval": 1, "cost_mm": None, "costs_mm": None, "violation": 0.0},
            {"eval": 2, "cost_mm": -30.0, "costs_mm": [-30.0], "violation": 0.5},  # infeasible: not counted
            {"eval": 3, "cost_mm": -18.0, "costs_mm": [-20.0], "violation": 0.0}]  # penalised cost -18, velocity 20
    append_history(tmp_path / "h.jsonl", recs)
    line = timeline(tmp_path / "h.jsonl", {0: 1.0, 2: 3.0, 3: 4.0}, tol=1e-6, offset_s=0.5)
    assert line == [(1.5, 10.0), (3.5, 10.0), (4.5, 20.0)]
    assert velocity_at(line, 4.0) == 10.0 and np.isnan(velocity_at(line, 1.0))
    assert reach_time(line, 15.0) == 4.5 and reach_time(line, 25.0) is None
