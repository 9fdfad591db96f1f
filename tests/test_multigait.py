"""Multi-gait searches on the tiny 4 x 3 scene of test_surrogate (settings, directions, both searches,
the command's outputs)."""

from __future__ import annotations

import copy
import json

import numpy as np
import pytest
import torch
import yaml
from test_surrogate import FAMILY_DATA, SCENE, write_configs

from metarobo.cli import main
from metarobo.errors import ConfigError
from metarobo.multigait import (
    SurrogateSearchSettings,
    directions_ok,
    search_settings,
    simulator_only,
    surrogate_assisted,
    verify,
)
from metarobo.optimize import problem_from_config
from training.dataset import generate, load_experiment
from training.surrogate import TrainSettings, export_weights, train

SEARCH = {"simulator_only": {"maxeval": 1},
          "surrogate_assisted": {"checkpoint": "surrogate.ckpt", "surrogate_config": "surrogate.yaml", "n_screen": 16, "n_starts": 1,
                                 "surrogate_maxeval": 5, "trust_mm": 0.1, "n_verify": 2, "corrections": 1,
                                 "correction_trust_mm": [0.05, 0.1], "refine_maxeval": 1}}


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    """Tiny scene with a search section, a dataset and a 2-epoch surrogate next to it."""
    root = tmp_path_factory.mktemp("multigait")
    scene = {**copy.deepcopy(SCENE), "search": SEARCH}
    cfg_path = write_configs(root, scene=scene)
    exp = load_experiment(cfg_path)
    generate(exp, root / "data", progress=False, log=lambda m: None)
    module, _ = train(exp, [root / "data"], root / "run", TrainSettings.from_dict(exp.training, max_epochs=2), progress=False)
    export_weights(module, root / "surrogate.ckpt")
    return root


def test_search_settings(tmp_path):
    maxeval, s = search_settings({"search": SEARCH, "_base_dir": str(tmp_path)})
    assert maxeval == 1 and s.n_starts == 1 and s.checkpoint == str(tmp_path / "surrogate.ckpt")
    with pytest.raises(ConfigError, match="checkpoint"):
        search_settings({"search": {"surrogate_assisted": {"surrogate_config": "x.yaml"}}})
    with pytest.raises(ConfigError, match="unknown keys"):
        search_settings({"search": {**SEARCH, "genetic": {}}})
    with pytest.raises(ConfigError, match="correction_trust_mm"):
        search_settings({"search": {**SEARCH, "surrogate_assisted": {**SEARCH["surrogate_assisted"], "correction_trust_mm": [0.1, -0.2]}}})
    assert s.corrections == 1 and s.correction_trust_mm == (0.05, 0.1)


def test_directions_follow_the_targets(setup):
    problem = problem_from_config(yaml.safe_load((setup / "scene.yaml").read_text()))
    # condition 0 is a CW target, condition 1 a CCW one
    assert directions_ok(problem, [-1.0, 2.0])
    assert not directions_ok(problem, [-1.0, -2.0]) and not directions_ok(problem, [1.0, 2.0])


def test_batched_verification_equals_one_simulation_per_design(setup):
    problem = problem_from_config(yaml.safe_load((setup / "scene.yaml").read_text()))
    g = np.random.default_rng(0)
    xs = np.stack([problem.x0, problem.x0 + 0.02 * g.standard_normal(problem.x0.shape)])
    costs, areas, paths = verify(problem, xs)
    assert costs.shape == areas.shape == (2, len(problem.conditions))
    for k, x in enumerate(xs):
        with torch.no_grad():
            phases = problem.simulate(torch.as_tensor(x, dtype=torch.float64))
        np.testing.assert_allclose(paths[k], phases.last.to(torch.float64).numpy(), rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(costs[k], problem.costs(phases).numpy(), rtol=1e-9)


def test_both_searches_report_simulator_costs(setup, tmp_path):
    cfg = yaml.safe_load((setup / "scene.yaml").read_text())
    problem = problem_from_config(cfg, maxeval=1)
    a = simulator_only(problem, tmp_path, progress=False)
    s = SurrogateSearchSettings(**{**SEARCH["surrogate_assisted"], "checkpoint": str(setup / "surrogate.ckpt"),
                                   "surrogate_config": str(setup / "surrogate.yaml")})
    b = surrogate_assisted(problem, s, tmp_path, progress=False)
    for res in (a, b):
        costs, areas, _ = verify(problem, res.x[None])
        np.testing.assert_allclose(res.costs_mm, costs[0], rtol=1e-9)  # what is reported is the simulator's cost of the returned design
        assert res.direction_ok == directions_ok(problem, areas[0].tolist())
        assert problem.violation(res.x) <= problem.opt.constraints.tol and res.wall_s > 0
    assert b.n_simulations >= SEARCH['surrogate_assisted']['n_verify'] and a.n_simulations == 2  # 1 MMA evaluation + the final check
    assert [st["stage"] for st in b.stages] == ["screen", "surrogate MMA", "simulator verification", "corrected surrogate 1", "simulator refinement"]
    verified = b.stages[2]
    ok_totals = [c for c, ok in zip(verified["costs_total_mm"], verified["directions_ok"]) if ok]
    total = float(np.dot(problem.weights.numpy(), b.costs_mm))
    if ok_totals:  # corrected rounds and refinement only ever accept a better verified design
        assert total <= min(ok_totals) + 1e-12


def test_verified_designs_are_logged_for_new_training_data(setup, tmp_path):
    """verified.jsonl records every simulator-verified design with its simulator cost, and the
    dataset's history loader reads it; correction_modes 0 moves every corner coordinate."""
    from training.dataset import history_designs

    cfg = yaml.safe_load((setup / "scene.yaml").read_text())
    problem = problem_from_config(cfg)
    s = SurrogateSearchSettings(**{**SEARCH["surrogate_assisted"], "checkpoint": str(setup / "surrogate.ckpt"),
                                   "surrogate_config": str(setup / "surrogate.yaml"), "refine_maxeval": 0, "correction_modes": 0})
    res = surrogate_assisted(problem, s, tmp_path, progress=False)
    records = [json.loads(line) for line in (tmp_path / "verified.jsonl").read_text().splitlines()]
    assert len(records) == res.n_simulations == s.n_verify + len(s.correction_trust_mm)
    assert [r["stage"] for r in records] == ["simulator verification"] * 2 + ["corrected surrogate 1"] * 2
    costs, _, _ = verify(problem, np.array([records[0]["x"]]))
    assert records[0]["costs_mm"] == pytest.approx(costs[0].tolist(), rel=1e-9)
    assert records[0]["cost_mm"] == pytest.approx(float(costs[0] @ problem.weights.numpy()), rel=1e-9)
    assert history_designs((str(tmp_path / "verified.jsonl"),), cfg).shape == (4, *problem.base.corners.shape[-3:])


def test_surrogate_for_another_grid_is_refused(setup, tmp_path):
    cfg = yaml.safe_load((setup / "scene.yaml").read_text())
    cfg["grid"] = {"n_cols": 5, "n_rows": 3}
    problem = problem_from_config(cfg)
    s = SurrogateSearchSettings(checkpoint=str(setup / "surrogate.ckpt"), surrogate_config=str(setup / "surrogate.yaml"))
    with pytest.raises(ConfigError, match="4 x 3 grid, the scene is 5 x 3"):
        surrogate_assisted(problem, s, tmp_path, progress=False)


@pytest.mark.slow
def test_multigait_command_writes_both_searches(setup, tmp_path):
    out = tmp_path / "out"
    assert main(["multigait", str(setup / "scene.yaml"), "--out", str(out), "--quiet", "--map-n", "3"]) == 0
    res = json.loads((out / "result.json").read_text())
    for name in ("simulator_only", "surrogate_assisted"):
        assert {"cost_cw_mm", "cost_ccw_mm", "direction_ok", "wall_s"} <= set(res[name])
    assert (out / "fa_map.png").exists() and (out / "paths.png").exists() and (out / "result.md").exists()
    assert main(["multigait", str(setup / "scene.yaml"), "--out", str(out), "--quiet", "--map-n", "3"]) == 0  # finished searches are kept
    assert json.loads((out / "result.json").read_text())["simulator_only"]["wall_s"] == res["simulator_only"]["wall_s"]
    with pytest.raises(SystemExit):
        main(["multigait", str(setup / "scene.yaml"), "--out", str(out), "--only", "bogus"])


def test_simulator_only_global_search_without_a_surrogate(tmp_path):
    """search.simulator_only.global_search runs the family search on both gaits; without a
    surrogate_assisted section only --only simulator_only runs; the design saved is the winning
    family's, its costs the simulator's, and the result carries the limit-cycle verification."""
    from test_search import gaits_config

    cfg = gaits_config()
    cfg["search"] = {"simulator_only": {"maxeval": 10, "global_search": {**cfg["search"], "starts": 1}}}
    path = tmp_path / "gaits.yaml"
    path.write_text(yaml.safe_dump(cfg))
    out = tmp_path / "out"
    assert main(["multigait", str(path), "--out", str(out), "--quiet"]) == 2  # no surrogate section: refused in one line
    assert main(["multigait", str(path), "--out", str(out), "--quiet", "--only", "simulator_only"]) == 0
    res = json.loads((out / "result.json").read_text())["simulator_only"]
    assert {"cost_cw_mm", "cost_ccw_mm", "direction_ok", "wall_s"} <= set(res) and "surrogate_assisted" not in res
    assert res["stages"][0]["stage"] == "global search" and len(res["stages"][0]["winner"]["target_shift"]) == 2
    assert res["verification"]["periods_simulated"] >= 2 * cfg["simulation"]["n_periods"]
    assert (out / "simulator_only" / "search" / "state.json").exists()


def test_family_search_with_free_phases_reports_its_own_problem(tmp_path):
    """families + free_phase: candidates over the surrogate config's start families, each in its own
    family's box, each gait at its best drive phase; the result's problem is the winner's family
    and phases, and its costs are the simulator's there (one batched verification of all families)."""
    from metarobo.paths import shift_costs
    from metarobo.surrogate import family_bases

    exp = load_experiment(write_configs(tmp_path, data=FAMILY_DATA))
    generate(exp, tmp_path / "data", progress=False, log=lambda m: None)
    module, _ = train(exp, [tmp_path / "data"], tmp_path / "run", TrainSettings.from_dict(exp.training), progress=False)
    export_weights(module, tmp_path / "surrogate.ckpt")
    problem = problem_from_config(yaml.safe_load((tmp_path / "scene.yaml").read_text()))
    s = SurrogateSearchSettings(**{**SEARCH["surrogate_assisted"], "checkpoint": str(tmp_path / "surrogate.ckpt"),
                                   "surrogate_config": str(tmp_path / "surrogate.yaml"), "families": True, "free_phase": True, "n_starts": 3,
                                   "n_verify": 3, "screen_batch": 8, "corrections": 0, "refine_maxeval": 0})
    out = tmp_path / "out"
    out.mkdir()
    res = surrogate_assisted(problem, s, out, progress=False)
    own = res.problem or problem
    assert any(torch.equal(own.base.corners, d.corners) for _, d in family_bases(exp)) or own.base is problem.base
    costs, areas, paths = verify(own, res.x[None])
    np.testing.assert_allclose(res.costs_mm, costs[0], rtol=1e-6)
    assert res.direction_ok == directions_ok(own, areas[0].tolist()) and own.violation(res.x) <= own.opt.constraints.tol
    assert res.stages[2]["stage"] == "simulator verification" and res.stages[2]["designs"] == 3 and res.n_simulations == 3
    for c in range(len(problem.conditions)):  # the verified phases: no other cyclic shift of a gait's target fits the path better
        assert float(shift_costs(torch.as_tensor(paths[0, c]), problem.targets[c]).min()) == pytest.approx(res.costs_mm[c], rel=1e-6)
