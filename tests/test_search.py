"""The global design search (metarobo.search): scan, multi-start MMA, refinement, resume, refusals."""

from __future__ import annotations

import argparse
import json
import math

import numpy as np
import pytest
import torch
import yaml

from metarobo.commands import optimize as cmd
from metarobo.config import load
from metarobo.errors import ConfigError
from metarobo.optimize import problem_from_config
from metarobo.paths import ellipse, l2_cost
from metarobo.search import SearchSettings, Stage, _Search, best_shift, relaxed_problem, run_search, search_from_config, shifted_target
from tests.test_optimize import tiny_config

SEARCH = {"families": {"angle_deg": [10.0, 15.0]}, "n_frequencies": 3, "n_amplitudes": 2, "free_phase": True,
          "starts": 2, "start_maxeval": 4, "stages": [{"cost": "phase_free", "share": 0.5}, {"cost": "l2", "share": 0.5}]}


def search_config(**search) -> dict:
    return tiny_config(optimizer={"maxeval": 10, "max_shift_mm": 1.0, "bounds": {"frequency_hz": [60.0, 100.0], "amplitude_mm": [1.0, 3.0]}},
                       search={**SEARCH, **search})


def test_best_shift_recovers_a_rolled_target():
    target = ellipse(3.0, 1.0, n_points=17)
    path = torch.roll(target.points, 5, 0)
    k, cost = best_shift(path, target)
    assert k == 5 and cost < 1e-9
    assert l2_cost(path, shifted_target(target, k).points) < 1e-9
    assert torch.allclose(shifted_target(target, 0, 0.5).points, 0.5 * target.points)


def test_settings_budgets_and_families():
    s = search_from_config(SEARCH)
    assert s.family_list() == [{"angle_deg": 10.0}, {"angle_deg": 15.0}]
    assert s.budgets() == [2, 2]
    assert SearchSettings(start_maxeval=10, stages=(Stage("l2", 1), Stage("l2", 3))).budgets() == [2, 8]


@pytest.mark.parametrize("spec, message", [
    ({"familes": {}}, "unknown keys"),
    ({"families": {"angle": [10]}}, "search.families has unknown keys"),
    ({"families": {"angle_deg": []}}, "non-empty list"),
    ({"stages": [{"cost": "l3"}]}, "cost must be one of"),
    ({"stages": [{"cost": "l2", "weight": 1}]}, "search.stages[0]"),
    ({"starts": 0}, "starts must be at least 1"),
    ({"starts": 3, "screen_starts": 3}, "must exceed starts"),
    ({"screen_starts": 4, "screen_maxeval": 0}, "screen_maxeval must be at least 1"),
    ({"stages": [{"cost": "l2", "n_periods": 1}]}, "n_periods must be an integer of at least 2"),
    ({"scan_periods": 2.5}, "scan_periods must be an integer"),
    ({"screen_amplitude_bands": 0}, "screen_amplitude_bands must be an integer of at least 1"),
    ({"scan_check_overlap": "no"}, "scan_check_overlap must be true or false"),
    ({"stages": [{"cost": "l2", "check_overlap": 0}]}, "check_overlap must be true or false"),
    ({"stages": [{"cost": "l2", "overlap_penalty": -1}]}, "overlap_penalty must be a weight >= 0"),
    ({"relax": {"band": [10, 40]}}, "search.relax has unknown keys ['band']"),
    ({"relax": {}}, "search.relax must be a mapping"),
    ({"relax": {"bounds": {"frequency": [10, 40]}}}, "search.relax.bounds must be a mapping with keys among"),
    ({"relax": {"bounds": {"frequency_hz": [40, 10]}}}, "search.relax.bounds.frequency_hz must be a pair [low, high] with 0 < low < high"),
    ({"relax": {"bounds": {"amplitude_mm": [0, 16]}}}, "search.relax.bounds.amplitude_mm must be a pair"),
    ({"relax": {"actuator": "yes"}}, "search.relax.actuator must be true or false"),
])
def test_bad_search_sections_are_refused(spec, message):
    with pytest.raises(ConfigError, match=message.replace("[", r"\[").replace("]", r"\]")):
        search_from_config(spec)


def test_search_needs_bounds_and_budget(tmp_path):
    cfg = search_config()
    problem = problem_from_config({**cfg, "optimizer": {"maxeval": 10, "max_shift_mm": 1.0}})
    with pytest.raises(ConfigError, match="set optimizer.bounds"):
        run_search(problem, search_from_config(cfg["search"]), tmp_path / "a", design_spec=cfg["design"], progress=False)
    problem = problem_from_config(cfg, maxeval=8)
    with pytest.raises(ConfigError, match="nothing of"):
        run_search(problem, search_from_config(cfg["search"]), tmp_path / "b", design_spec=cfg["design"], progress=False)


def test_search_runs_resumes_and_writes_outputs(tmp_path):
    cfg = search_config()
    path = tmp_path / "search.yaml"
    path.write_text(yaml.safe_dump(cfg))
    out = tmp_path / "out"
    args = argparse.Namespace(config=str(path), out=str(out), force=False, resume=False, maxeval=None, quiet=True, cluster=None)
    assert cmd.run_optimize(args) == 0
    result = json.loads((out / "result.json").read_text())
    search = result["search"]
    assert search["n_families"] == 2 and search["n_scan_simulations"] == 12
    assert len(search["starts"]) == 2
    assert search["n_mma_evaluations"] == result["n_evaluations"] <= 10
    assert result["cost_final_mm"] <= min(s["result_mm"] for s in search["starts"] if s["result_mm"] is not None) + 1e-9
    v = result["verification"]
    assert v["first_natural_frequency_hz"] > 0 and math.isfinite(v["cost_half_step_mm"]) and v["periodicity_max_mm"] >= 0
    assert 0 <= v["max_block_overlap_mm"] <= 0.05 and v["max_block_overlap_half_step_mm"] >= 0
    # the optimised config scores the design on the target at the chosen drive phase, with Eq. 1
    opt_cfg = yaml.safe_load((out / cmd.OPTIMIZED).read_text())
    assert "search" not in opt_cfg and opt_cfg["optimizer"]["cost"] == "l2"
    shift = search["winner"]["target_shift"]
    assert opt_cfg["target"]["phase0"] == pytest.approx(-2 * math.pi * shift / 11)
    reread = problem_from_config({**opt_cfg, "_base_dir": str(out)})
    # at the step the search scored it with (pinned in the optimised config), to the last digits
    assert opt_cfg["simulation"]["dt_s"] == result["dt_s"] and reread.step() == result["dt_s"]
    assert reread.evaluate(reread.x0, gradient=False).cost_mm == pytest.approx(result["cost_final_mm"], rel=1e-12)
    history = [json.loads(line) for line in (out / cmd.HISTORY).read_text().splitlines()]
    assert [r["eval"] for r in history] == list(range(len(history)))
    assert history[-1]["stage"] == "refine"
    # a resumed finished search re-runs nothing and gives the same result
    state = (out / "search" / "state.json").read_text()
    assert cmd.run_optimize(argparse.Namespace(**{**vars(args), "resume": True})) == 0
    assert (out / "search" / "state.json").read_text() == state
    assert json.loads((out / "result.json").read_text())["cost_final_mm"] == pytest.approx(result["cost_final_mm"])


def test_search_survives_a_start_family_that_is_refused(tmp_path):
    # a 44-degree rotating-squares start breaks the 30-degree corner-angle constraint? no: its corner
    # angles stay 90; a hinge ratio this small makes hinges shorter than the edge constraint allows
    cfg = search_config(families={"angle_deg": [15.0], "hinge_ratio": [0.15, 0.9]}, starts=1)
    cfg["optimizer"]["constraints"] = {"min_edge_mm": 3.0}
    problem = problem_from_config(cfg)
    found = run_search(problem, search_from_config(cfg["search"]), tmp_path / "s", design_spec=cfg["design"], progress=False)
    scan = [json.loads(line) for line in (tmp_path / "s" / "scan.jsonl").read_text().splitlines()]
    refused = [r for r in scan if r["family"]["hinge_ratio"] == 0.9]
    assert refused and all(r["cost_mm"] is None and "refused" in r["failed"] for r in refused)
    assert found.summary["winner"]["family"]["hinge_ratio"] == 0.15
    assert np.isfinite(found.result.cost_best_mm)


def test_resume_refuses_a_changed_problem_and_allows_more_evaluations(tmp_path):
    cfg = tiny_config(optimizer={"maxeval": 2, "max_shift_mm": 1.0})
    path = tmp_path / "run.yaml"
    path.write_text(yaml.safe_dump(cfg))
    out = tmp_path / "out"
    args = argparse.Namespace(config=str(path), out=str(out), force=False, resume=False, maxeval=None, quiet=True, cluster=None)
    assert cmd.run_optimize(args) == 0
    changed = {**cfg, "target": {**cfg["target"], "ra_mm": 0.7}}
    path.write_text(yaml.safe_dump(changed))
    with pytest.raises(ConfigError, match=r"target\.ra_mm was 0\.5, now 0\.7.*only optimizer\.ftol_rel, optimizer\.maxeval"):
        cmd.run_optimize(argparse.Namespace(**{**vars(args), "resume": True}))
    path.write_text(yaml.safe_dump({**cfg, "optimizer": {**cfg["optimizer"], "maxeval": 3}}))
    assert cmd.run_optimize(argparse.Namespace(**{**vars(args), "resume": True})) == 0
    assert json.loads((out / "result.json").read_text())["n_evaluations"] == 3


def test_scan_skips_points_beyond_the_actuator_limits(tmp_path):
    # raised cosine: peak speed pi f A; 80 Hz x 2 mm = 503 mm/s is beyond a 400 mm/s limit, 60 Hz x 1 mm is not
    cfg = search_config(families={"angle_deg": [15.0]}, starts=1)
    cfg["optimizer"]["constraints"] = {"actuator": True, "max_speed_mm_s": 400.0}
    cfg["drives"][0]["signal"].update(frequency_hz=60.0, amplitude_mm=1.0)
    problem = problem_from_config(cfg)
    found = run_search(problem, search_from_config(cfg["search"]), tmp_path / "s", design_spec=cfg["design"], progress=False)
    scan = [json.loads(line) for line in (tmp_path / "s" / "scan.jsonl").read_text().splitlines()]
    beyond = [r for r in scan if math.pi * r["frequency_hz"] * r["amplitude_mm"] > 400.0]
    assert beyond and all(r["cost_mm"] is None and "actuator" in r["failed"] for r in beyond)
    assert all(r["cost_mm"] is not None for r in scan if r not in beyond)
    f, a = found.problem.unpack(torch.as_tensor(found.result.x_best))[1:]
    assert math.pi * float(f[0]) * float(a[0]) <= 400.0 * (1 + 1e-6)


def test_relaxed_search_scans_wider_and_ends_inside_the_config_rules(tmp_path):
    """search.relax: the scan and the starts run with the wider band and the actuator envelope; each
    start's design is projected into the config's bounds, and the refinement and the result obey the
    config's own rules (here no envelope, f at most 80 Hz)."""
    relax = {"bounds": {"frequency_hz": [60.0, 140.0]}, "actuator": True}
    cfg = search_config(families={"angle_deg": [15.0]}, starts=1, relax=relax)
    cfg["optimizer"]["bounds"]["frequency_hz"] = [60.0, 80.0]
    cfg["optimizer"]["constraints"] = {"max_speed_mm_s": 700.0}
    problem = problem_from_config(cfg)
    wide = relaxed_problem(problem, relax)
    assert wide.opt.frequency_bounds_hz == (60.0, 140.0) and wide.opt.amplitude_bounds_mm == problem.opt.amplitude_bounds_mm
    assert wide.opt.constraints.actuator and not problem.opt.constraints.actuator and wide.size == problem.size
    assert relaxed_problem(problem, None) is problem
    found = run_search(problem, search_from_config(cfg["search"]), tmp_path / "s", design_spec=cfg["design"], progress=False)
    scan = [json.loads(line) for line in (tmp_path / "s" / "scan.jsonl").read_text().splitlines()]
    assert sorted({r["frequency_hz"] for r in scan}) == [60.0, 100.0, 140.0]  # the relaxed band's grid
    beyond = [r for r in scan if math.pi * r["frequency_hz"] * r["amplitude_mm"] > 700.0]
    assert beyond and all(r["cost_mm"] is None and "actuator" in r["failed"] for r in beyond)
    assert found.summary["relax"] == relax and "relaxed_result_mm" in found.summary["starts"][0]
    assert found.summary["winner"]["frequency_hz"] > 80.0  # a start beyond the config's band, projected into it
    final = found.problem
    assert final.opt.frequency_bounds_hz == (60.0, 80.0) and not final.opt.constraints.actuator
    x = np.asarray(found.result.x_best)
    assert np.all(x >= final.lower - 1e-12) and np.all(x <= final.upper + 1e-12)
    f = float(final.unpack(torch.as_tensor(x))[1][0])
    assert 60.0 <= f <= 80.0 * (1 + 1e-9)
    with torch.no_grad():
        assert final.evaluate(x, gradient=False).cost_mm == pytest.approx(found.result.cost_best_mm, rel=1e-9)


@pytest.mark.parametrize("f_start, f_design, f_expected", [(70.0, 75.0, 75.0), (70.0, 90.0, 80.0), (100.0, 90.0, 80.0), (100.0, 70.0, 70.0)])
def test_a_relaxed_design_keeps_its_geometry_and_drive_clipped_into_the_config_bounds(tmp_path, f_start, f_design, f_expected):
    """into_config_bounds: the same corners, f clipped into the config's band and A kept, whatever
    the start's (f, A) the vector is relative to (the config's own start is 100 Hz here)."""
    cfg = search_config(families={"angle_deg": [15.0]}, starts=1, relax={"bounds": {"frequency_hz": [60.0, 140.0]}})
    cfg["optimizer"]["bounds"]["frequency_hz"] = [60.0, 80.0]
    cfg["drives"][0]["signal"].update(frequency_hz=70.0)
    search = _Search(problem_from_config(cfg), search_from_config(cfg["search"]), tmp_path / "p", False, cfg["design"])
    start = {"family": {"angle_deg": 15.0}, "frequency_hz": f_start, "amplitude_mm": 2.0}
    relaxed = search.start_problem(start, Stage(), 0, 1)
    x = np.full(relaxed.size, 0.1)
    x[relaxed.n_geom:] = [f_design / f_start, 1.5]
    moved, y = search.into_config_bounds(start, x)
    final = search.start_problem(moved, Stage(), 0, 1, final=True)
    d0, f0, a0 = relaxed.unpack(torch.as_tensor(x))
    d1, f1, a1 = final.unpack(torch.as_tensor(y))
    assert torch.allclose(d0.corners, d1.corners, atol=1e-12)
    assert float(f1[0]) == pytest.approx(f_expected) and float(a1[0]) == pytest.approx(float(a0[0])) == pytest.approx(3.0)
    assert moved["frequency_hz"] == min(f_start, 80.0)


def test_margin_skips_starts_next_to_failed_points(tmp_path):
    cfg = search_config(families={"angle_deg": [15.0]}, starts=3)
    problem = problem_from_config(cfg)
    s = search_from_config({**cfg["search"], "margin_cells": 1})
    from metarobo.search import _Search

    search = _Search(problem, s, tmp_path / "m", False, cfg["design"])
    fs, amps = search._grid()
    records = [{"family": {"angle_deg": 15.0}, "frequency_hz": float(f), "amplitude_mm": float(a), "cost_mm": 1.0,
                "cost_shifted_mm": 10.0 - float(a), "shift": 0} for f, a in zip(fs, amps)]
    records[-1].update(cost_mm=None, failed="simulation failed (blocks overlapping ...)")  # highest f, highest A
    starts = search.pick_starts(records)
    # grid f 60/80/100 Hz x A 1/3 mm; (100, 3) failed: its neighbours within one cell are skipped, and
    # (60, 1) lies within a cell of the chosen (60, 3)
    assert [(st["frequency_hz"], st["amplitude_mm"]) for st in starts] == [(60.0, 3.0)]


@pytest.mark.parametrize("bands, expected", [
    (1, [(60.0, 3.0), (80.0, 3.0), (100.0, 3.0)]),  # one per frequency, at its best amplitude: three of the four asked
    (2, [(60.0, 1.0), (80.0, 1.0), (60.0, 3.0), (80.0, 3.0)]),  # two per band: the small amplitudes get their share
])
def test_screening_candidates_spread_over_frequencies_and_amplitude_bands(tmp_path, bands, expected):
    cfg = search_config(families={"angle_deg": [15.0]}, starts=1, screen_starts=4, screen_amplitude_bands=bands)
    search = _Search(problem_from_config(cfg), search_from_config(cfg["search"]), tmp_path / "b", False, cfg["design"])
    fs, amps = search._grid()  # f 60/80/100 Hz x A 1/3 mm
    records = [{"family": {"angle_deg": 15.0}, "frequency_hz": float(f), "amplitude_mm": float(a), "cost_mm": 1.0,
                "cost_shifted_mm": 10.0 - float(a) + 0.01 * float(f), "shift": 0} for f, a in zip(fs, amps)]
    starts = search.pick_starts(records)
    assert [(st["frequency_hz"], st["amplitude_mm"]) for st in starts] == expected


def test_screening_keeps_the_best_short_runs(tmp_path):
    """Three scan points each get a short MMA run of the first stage's cost; the best one goes on,
    from the screen's result, and the budget counts the screening."""
    cfg = search_config(starts=1, screen_starts=3, screen_maxeval=2, scan_periods=3, scan_check_overlap=False,
                        stages=[{"cost": "phase_free", "share": 0.5, "n_periods": 3, "check_overlap": False}, {"cost": "l2", "share": 0.5}])
    problem = problem_from_config(cfg, maxeval=12)
    settings = search_from_config(cfg["search"])
    assert settings.n_candidates == 3 and settings.mma_budget == 3 * 2 + 4
    res = run_search(problem, settings, tmp_path / "s", design_spec=cfg["design"], progress=False)
    state = json.loads((tmp_path / "s" / "state.json").read_text())
    screens = [state["stages"][f"screen{j}"] for j in range(3)]
    assert all(e["n_evaluations"] <= 2 for e in screens if "failed" not in e)
    costs = [e.get("cost_mm", math.inf) for e in screens]
    assert state["screened"] == [int(np.argmin(costs))]
    kept = state["screened"][0]
    assert f"start{kept}_stage0" in state["stages"] and not any(f"start{j}_stage0" in state["stages"] for j in range(3) if j != kept)
    assert [s_["screen_mm"] for s_ in res.summary["starts"]] == pytest.approx(costs)
    assert res.result.n_evaluations <= 12
    # the early stage scores its own period count, the refinement the config's
    n_periods = problem.sim.n_periods
    assert n_periods != 3 and res.problem.sim.n_periods == n_periods
    search = _Search(problem, settings, tmp_path / "u", False, cfg["design"])
    start = {"family": {}, "frequency_hz": 80.0, "amplitude_mm": 2.0}
    assert search.start_problem(start, settings.stages[0], 0, 1).sim.n_periods == 3
    # a stage without the overlap check only reports overlapping blocks; the others keep the config's tolerance
    assert search.start_problem(start, Stage(check_overlap=False), 0, 1).sim.max_overlap_mm is None
    assert search.start_problem(start, Stage(), 0, 1).sim.max_overlap_mm == problem.sim.max_overlap_mm is not None
    with pytest.raises(ConfigError, match="3 screened x screen_maxeval 2"):
        run_search(problem_from_config(cfg, maxeval=10), settings, tmp_path / "t", design_spec=cfg["design"], progress=False)


def test_a_start_whose_design_fails_between_stages_is_skipped(tmp_path, monkeypatch):
    """A stage's best design can fail over the next stage's longer run (crushed after the periods the
    stage scored): that start ends there, recorded, and the search goes on with the others."""
    from metarobo.errors import SimulationError

    cfg = search_config(starts=2)
    calls = {"n": 0}
    original = _Search.rephase

    def failing(self, start, x, shift, final=False):
        if x is not None and not final and calls["n"] == 0:
            calls["n"] += 1
            raise SimulationError("blocks were pushed past the contact barrier")
        return original(self, start, x, shift, final)

    monkeypatch.setattr(_Search, "rephase", failing)
    found = run_search(problem_from_config(cfg), search_from_config(cfg["search"]), tmp_path / "f", design_spec=cfg["design"], progress=False)
    state = json.loads((tmp_path / "f" / "state.json").read_text())
    assert "contact barrier" in state["stages"]["start0_stage1"]["failed"]
    assert found.summary["winner"]["start"] == 1 and found.summary["starts"][0]["result_mm"] is None
    assert np.isfinite(found.result.cost_best_mm)


def test_no_valid_start_is_refused_naming_why(tmp_path, monkeypatch):
    """Every start ended on a design that fails the final check: one line that says so."""
    cfg = search_config(starts=2)

    def overlapping(self, j, start):
        self.state.setdefault("final_failed", {})[str(j)] = "blocks overlap"
        return None

    monkeypatch.setattr(_Search, "run_start", overlapping)
    with pytest.raises(ConfigError, match=r"of the 2 starts, 2 ended on a design that fails the final check \(e\.g\. [^)]*\) \(see"):
        run_search(problem_from_config(cfg), search_from_config(cfg["search"]), tmp_path / "n", design_spec=cfg["design"], progress=False)


@pytest.mark.parametrize("text, where, message", [
    ("search:\n  starts: 2\n  stages:\n    - {cost: l2}\n    - cost: l2\n      check_overlap: 0\n", 6,
     "search.stages[1].check_overlap: must be true or false, got 0"),
    ("search:\n  families: {angle_deg: [10]}\n  starts: 0\n", 3, "search.starts: must be at least 1, got 0"),
    ("search:\n  stages:\n    - {cost: l3}\n", 3, "search.stages[0].cost: must be one of"),
])
def test_bad_search_values_name_file_and_line(tmp_path, text, where, message):
    """Like every other key (metarobo.config): ``file:line: key: problem``."""
    path = tmp_path / "opt.yaml"
    path.write_text(text)
    with pytest.raises(ConfigError) as err:
        source = load(path, "optimisation")
        search_from_config(source.data["search"], source)
    assert str(err.value).startswith(f"{path}:{where}: {message}"), str(err.value)


def gaits_config(**search) -> dict:
    """The tiny scene with two conditions (a CW and a CCW ellipse at their own fixed drives)."""
    cfg = search_config(**search)
    del cfg["target"]
    cfg["optimizer"] = {"maxeval": 10, "max_shift_mm": 1.0, "optimize_frequency": False, "optimize_amplitude": False}
    cfg["conditions"] = [
        {"frequency_hz": 80.0, "amplitude_mm": 2.0, "target": {"type": "ellipse", "ra_mm": 0.5, "rb_mm": 0.25, "n_points": 11, "direction": "cw"}},
        {"frequency_hz": 90.0, "amplitude_mm": 2.0, "target": {"type": "ellipse", "ra_mm": 0.5, "rb_mm": 0.25, "n_points": 11, "direction": "ccw"}}]
    return cfg


def test_several_conditions_are_searched_over_families_with_a_phase_each(tmp_path):
    cfg = gaits_config()
    problem = problem_from_config(cfg)
    found = run_search(problem, search_from_config(cfg["search"]), tmp_path / "s", design_spec=cfg["design"], progress=False)
    scan = [json.loads(line) for line in (tmp_path / "s" / "scan.jsonl").read_text().splitlines()]
    assert len(scan) == 2 and all(len(r["shift"]) == 2 and len(r["costs_shifted_mm"]) == 2 for r in scan)
    assert all(r["cost_shifted_mm"] == pytest.approx(sum(r["costs_shifted_mm"])) for r in scan)
    shifts = found.summary["winner"]["target_shift"]
    assert isinstance(shifts, list) and len(shifts) == 2 and len(found.summary["winner"]["target_phase_shift_rad"]) == 2
    # the winner's problem keeps both fixed drives, its targets rolled by its shifts
    final = found.problem
    assert final.f0.tolist() == [80.0, 90.0] and final.n_freq == final.n_amp == 0
    for c, k in enumerate(shifts):
        assert torch.equal(final.targets[c], torch.roll(problem.targets[c], k, 0))
    with torch.no_grad():
        assert final.evaluate(found.result.x_best, gradient=False).cost_mm == pytest.approx(found.result.cost_best_mm, rel=1e-9)
    assert found.summary["n_mma_evaluations"] <= 10


def test_several_conditions_need_fixed_drives(tmp_path):
    cfg = gaits_config()
    cfg["optimizer"] = {**cfg["optimizer"], "optimize_frequency": True, "bounds": {"frequency_hz": [60.0, 100.0]}}
    with pytest.raises(ConfigError, match="keeps each condition's drive"):
        run_search(problem_from_config(cfg), search_from_config(cfg["search"]), tmp_path / "s", design_spec=cfg["design"], progress=False)
