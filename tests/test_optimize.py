"""Design optimisation and batched studies on a tiny, short problem (float64)."""

from __future__ import annotations

import argparse
import json

import numpy as np
import pytest
import torch

from metarobo.commands import optimize as cmd
from metarobo.effects.contact import Contact
from metarobo.errors import ConfigError, SimulationError
from metarobo.geometry import DesignError
from metarobo.optimize import Evaluation, load_history, optimize, problem_from_config
from metarobo.overlap import overlap_penalty
from metarobo.paths import l2_cost, simulate_phases
from metarobo.studies import fa_sweep, failed_elements, perturb, robustness


def tiny_config(**changes) -> dict:
    """4 x 3 grid at 80 Hz: two periods are ~700 steps."""
    cfg = {
        "grid": {"n_cols": 4, "n_rows": 3},
        "design": {"type": "rotating_squares", "angle_deg": 15},
        "effects": ["hinges", {"type": "ground_damping", "zeta": 0.1}],
        "clamps": ["top_right"],
        "drives": [{"block": "top_left", "signal": {"type": "raised_cosine", "frequency_hz": 80.0, "amplitude_mm": 2.0}}],
        "endeffector": "lower_right",
        "target": {"type": "ellipse", "ra_mm": 0.5, "rb_mm": 0.25, "n_points": 11},
        "simulation": {"n_periods": 2, "cfl": 0.5},
        "optimizer": {"maxeval": 3, "max_shift_mm": 1.0},
    }
    for key, value in changes.items():
        cfg[key] = {**cfg[key], **value} if isinstance(value, dict) and isinstance(cfg.get(key), dict) else value
    return cfg


@pytest.fixture(scope="module")
def problem():
    return problem_from_config(tiny_config())


def _costs(problem, corners=None, f=None, a=None) -> np.ndarray:
    """Cost (mm) of a batch of corners and/or amplitudes at the problem's fixed step."""
    design, f0, a0 = problem.unpack(torch.as_tensor(problem.x0))
    scene = problem.scene.replace(design=design if corners is None else design.with_corners(corners))
    ph = simulate_phases(scene, f0 if f is None else f, a0 if a is None else a, 11, problem.sim.n_periods, **problem.sim.evaluation_args(problem.step()))
    return l2_cost(ph.last, problem.targets[0]).numpy()


def test_gradient_matches_finite_differences(problem):
    ev = problem.evaluate(problem.x0)
    g = ev.grad
    h = 1e-5  # scaled units: 1e-5 mm with max_shift 1 mm
    comps = [5, 40, 77]
    corners = problem.base.corners.reshape(-1).repeat(2 * len(comps), 1)
    for k, i in enumerate(comps):
        corners[2 * k, i] += h * problem.opt.scale_mm
        corners[2 * k + 1, i] -= h * problem.opt.scale_mm
    c = _costs(problem, corners=corners.reshape(-1, problem.base.n_blocks, 4, 2))
    for k, i in enumerate(comps):
        fd = (c[2 * k] - c[2 * k + 1]) / (2 * h)
        assert g[i] == pytest.approx(fd, rel=1e-4), f"corner component {i}"
    ia = problem.n_geom + problem.n_freq
    ca = _costs(problem, a=problem.a0 * torch.tensor([1 + h, 1 - h], dtype=torch.float64))
    assert g[ia] == pytest.approx((ca[0] - ca[1]) / (2 * h), rel=1e-4)
    # frequency: the sample times k / (n f) are the output times, and the fixed steps that split
    # them are differentiated too, so the gradient is that of the discrete solution
    i_f = problem.n_geom
    cf = [_costs(problem, f=problem.f0 * (1 + s * h))[0] for s in (1, -1)]
    assert g[i_f] == pytest.approx((cf[0] - cf[1]) / (2 * h), rel=1e-4)


def test_constraint_values_and_gradients(problem):
    x = problem.x0 + np.random.default_rng(0).uniform(-0.3, 0.3, problem.size)
    g, jac = problem.constraints(x)
    assert g.shape == (len(problem.constraint_names),) and jac.shape == (g.size, problem.size)
    h = 1e-6
    rng = np.random.default_rng(1)
    for i in rng.choice(problem.size, 6, replace=False):
        xp, xm = x.copy(), x.copy()
        xp[i] += h
        xm[i] -= h
        fd = (problem.constraints(xp, False)[0] - problem.constraints(xm, False)[0]) / (2 * h)
        assert np.allclose(jac[:, i], fd, rtol=1e-5, atol=1e-7)
    m = problem.measures(problem.x0)
    assert m["min_corner_angle_deg"] == pytest.approx(90.0)
    assert m["min_gap_angle_deg"] == pytest.approx(60.0)
    assert m["min_separation_mm"] > 0
    assert g.size == 6 and (problem.constraints(problem.x0, False)[0] < 0).all()


def _push_together(problem, shift_mm: float) -> np.ndarray:
    """Design vector moving block (1, 1) right and block (2, 1) left by ``shift_mm`` each (whole blocks)."""
    d = problem.base
    x = problem.x0.copy()
    theta = x[: problem.n_geom].reshape(d.n_blocks, 4, 2)
    a = d.block_id(1, 1)
    theta[a, :, 0] += shift_mm / problem.opt.scale_mm
    theta[a + 1, :, 0] -= shift_mm / problem.opt.scale_mm
    return x


def test_separation_constraint_catches_overlap_the_gap_angles_miss():
    # translating whole blocks leaves every edge direction, hence every gap angle, unchanged
    pb = problem_from_config(tiny_config(optimizer={"max_shift_mm": 2.0, "constraints": {"hinge_length_ratio": [0.1, 3.0]}}))
    x = _push_together(pb, 1.5)
    design, _, _ = pb.unpack(torch.as_tensor(x))
    with pytest.raises(DesignError, match="overlaps its neighbour"):
        design.validate()
    g = dict(zip(pb.constraint_names, pb.constraints(x, False)[0]))
    assert g["gap_angle"] < 0 and g["corner_angle"] < 0 and g["edge_length"] < 0 and g["hinge_short"] < 0
    assert g["separation"] > 0.5, "the overlap must violate the separation constraint"
    # an MMA trial point beyond the constraints is simulated and refused for its overlapping blocks
    # (a SimulationError, which optimize() records as a failed trial, not a stop)
    with pytest.raises(SimulationError, match=r"blocks overlap: at t = 0 s, blocks 5 \(col 1, row 1\) and 6 \(col 2, row 1\)"):
        pb.evaluate(x, gradient=False)
    pb_off = problem_from_config(tiny_config(optimizer={"max_shift_mm": 2.0, "constraints": {"hinge_length_ratio": [0.1, 3.0], "min_separation_mm": None}}))
    with pytest.raises(DesignError, match="overlaps"):
        pb_off.evaluate(x, gradient=False)


def test_short_run_keeps_constraints_and_resume_counts(tmp_path):
    cfg = tiny_config(optimizer={"maxeval": 2, "max_shift_mm": 1.0, "constraints": {"hinge_length_ratio": [0.9, 1.1], "actuator": True}})
    hist = tmp_path / "history.jsonl"
    first = optimize(problem_from_config(cfg), hist, progress=False)
    assert first.n_evaluations == 2
    pb = problem_from_config(cfg, maxeval=3)
    second = optimize(pb, hist, resume=True, progress=False)
    records = load_history(hist)
    assert [r["eval"] for r in records] == [0, 1, 2] and second.n_evaluations == 3
    assert second.cost_initial_mm == records[0]["cost_mm"]
    assert pb.violation(second.x_best) <= pb.opt.constraints.tol


def _fake_eval(problem, cost=1.0):
    return Evaluation(cost, [cost], [0.0], np.zeros(problem.size), None, 0.0)


def test_objective_exception_reaches_user(problem, tmp_path, monkeypatch):
    def boom(x, gradient=True):
        raise ValueError("hinge table exploded at evaluation 0")

    monkeypatch.setattr(problem, "evaluate", boom)
    with pytest.raises(ValueError, match="hinge table exploded"):
        optimize(problem, tmp_path / "h.jsonl", progress=False)


def test_ctrl_c_stops_cleanly_with_best_design(problem, tmp_path, monkeypatch):
    calls = []

    def interrupt_second(x, gradient=True):
        calls.append(1)
        if len(calls) > 1:
            raise KeyboardInterrupt
        return _fake_eval(problem)

    monkeypatch.setattr(problem, "evaluate", interrupt_second)
    res = optimize(problem, tmp_path / "h.jsonl", progress=False)
    assert res.stop_reason.startswith("interrupted") and res.n_evaluations == 1
    assert np.allclose(res.x_best, problem.x0)


def test_invalid_proposed_design_stops_cleanly(problem, tmp_path, monkeypatch):
    calls = []

    def invalid_second(x, gradient=True):
        calls.append(1)
        if len(calls) > 1:
            raise DesignError("block 5 overlaps its neighbour block 6")
        return _fake_eval(problem)

    monkeypatch.setattr(problem, "evaluate", invalid_second)
    res = optimize(problem, tmp_path / "h.jsonl", progress=False)
    assert "invalid design" in res.stop_reason and "block 5 overlaps" in res.stop_reason
    assert res.n_evaluations == 1


def test_failed_trial_simulation_is_rejected_not_fatal(problem, tmp_path, monkeypatch):
    calls = []

    def fail_second(x, gradient=True):
        calls.append(1)
        if len(calls) == 2:
            raise SimulationError("blocks were pushed 165 degrees past the contact barrier")
        slope = np.full(problem.size, 0.01)  # a linear cost 1 + 0.01 sum(x - x0)
        return Evaluation(1.0 + float(slope @ (x - problem.x0)), [0.0], [0.0], slope, None, 0.0)

    monkeypatch.setattr(problem, "evaluate", fail_second)
    res = optimize(problem, tmp_path / "h.jsonl", progress=False)
    records = load_history(tmp_path / "h.jsonl")
    assert res.n_evaluations == problem.opt.maxeval == len(records) == 3
    assert records[1]["cost_mm"] is None and "contact barrier" in records[1]["failed"]
    assert res.cost_best_mm == min(r["cost_mm"] for r in records if r["cost_mm"] is not None)
    cmd.plot.plot_history(tmp_path / "history.png", records)


def test_trial_with_overlapping_blocks_is_recorded_failed(tmp_path, monkeypatch):
    """The real evaluation of a trial whose blocks overlap raises SimulationError (the simulator's
    overlap check); optimize() records that trial as failed and goes on."""
    pb = problem_from_config(tiny_config(optimizer={"max_shift_mm": 2.0, "constraints": {"hinge_length_ratio": [0.1, 3.0]}}))
    crushed = _push_together(pb, 1.5)
    real, calls = pb.evaluate, []

    def second_overlaps(x, gradient=True):
        calls.append(1)
        return real(crushed if len(calls) == 2 else x, gradient)

    monkeypatch.setattr(pb, "evaluate", second_overlaps)
    res = optimize(pb, tmp_path / "h.jsonl", progress=False)
    records = load_history(tmp_path / "h.jsonl")
    assert len(records) == 3 and records[1]["cost_mm"] is None and "blocks overlap" in records[1]["failed"]
    assert "-0.65 mm apart at rest" in records[1]["failed"] and "(nearly) touch at rest" in records[1]["failed"]
    assert records[0]["cost_mm"] is not None and res.cost_best_mm == min(r["cost_mm"] for r in records if r["cost_mm"] is not None)


def test_overlap_penalty_adds_to_the_cost_and_to_its_gradient():
    """With the overlap check off and ``optimizer.overlap_penalty: w``, a design whose blocks overlap
    scores Eq. 1 plus w x the penalty of its trajectory (recorded apart), its gradient matches central
    differences, and a design without overlap scores Eq. 1 alone."""
    cfg = tiny_config(optimizer={"max_shift_mm": 2.0, "constraints": {"hinge_length_ratio": [0.1, 3.0]}, "overlap_penalty": 10.0},
                      simulation={"max_overlap_mm": None})
    pb = problem_from_config(cfg)
    plain = problem_from_config({**cfg, "optimizer": {**cfg["optimizer"], "overlap_penalty": 0.0}})
    rng = np.random.default_rng(0)
    x = _push_together(pb, 1.5) + 0.01 * rng.standard_normal(pb.x0.size)  # a generic pose: SAT's maximum has kinks where axes tie
    ev, ev0 = pb.evaluate(x), plain.evaluate(x)
    design = pb.unpack(torch.as_tensor(x))[0]
    expected = 10.0 * float(overlap_penalty(design.corners.detach(), ev0.phases.trajectory.q.detach()))
    assert expected > 1.0 and ev.overlap_penalty_mm == pytest.approx(expected, rel=1e-12)
    assert ev.cost_mm == pytest.approx(ev0.cost_mm + expected, rel=1e-12)
    d = rng.standard_normal(x.size)
    h = 1e-6
    fd = (pb.evaluate(x + h * d, gradient=False).cost_mm - pb.evaluate(x - h * d, gradient=False).cost_mm) / (2 * h)
    assert float(ev.grad @ d) == pytest.approx(fd, rel=1e-5)
    assert pb.evaluate(pb.x0, gradient=False).cost_mm == pytest.approx(plain.evaluate(pb.x0, gradient=False).cost_mm, abs=1e-9)
    with pytest.raises(ConfigError, match="overlap_penalty must be a weight >= 0"):
        problem_from_config(tiny_config(optimizer={"overlap_penalty": -1.0}))


def test_frequency_scan_starts_mma_from_the_best_frequency(tmp_path):
    """A fresh run scores the start design at evenly spread frequencies in one batch (recorded, and
    counted in maxeval), and MMA's first evaluation is at the best of them."""
    cfg = tiny_config(optimizer={"maxeval": 6, "max_shift_mm": 1.0, "frequency_scan": 4, "bounds": {"frequency_hz": [40.0, 120.0]}})
    pb = problem_from_config(cfg)
    hist = tmp_path / "history.jsonl"
    res = optimize(pb, hist, progress=False)
    records = load_history(hist)
    scan = [r for r in records if r.get("scan")]
    assert len(scan) == 5 and res.n_evaluations == 6 and len(records) == 6
    f_scan = [pb.unpack(torch.tensor(r["x"]))[1].item() for r in scan]
    assert f_scan == pytest.approx([80.0, 40.0, 200.0 / 3, 280.0 / 3, 120.0])  # the start point first
    assert res.cost_initial_mm == scan[0]["cost_mm"]
    best = min(scan, key=lambda r: r["cost_mm"])
    assert records[5]["x"] == pytest.approx(best["x"])  # MMA starts there
    # several starts: MMA from the two best scan points in turn, each with its share of the budget
    cfg["optimizer"] = {**cfg["optimizer"], "maxeval": 11, "scan_starts": 2}
    res2 = optimize(problem_from_config(cfg), tmp_path / "two.jsonl", progress=False)
    recs2 = load_history(tmp_path / "two.jsonl")
    ranked = sorted(scan[1:], key=lambda r: r["cost_mm"])
    firsts = [next(r for r in recs2 if r.get("start") == j) for j in (0, 1)]
    assert [f["x"] for f in firsts] == [pytest.approx(ranked[0]["x"]), pytest.approx(ranked[1]["x"])]
    assert res2.n_evaluations <= 11 and res2.cost_best_mm == min(r["cost_mm"] for r in recs2 if r["violation"] <= pb.opt.constraints.tol)
    # the batched scan equals a single run at that frequency, to the time discretisation (a batch's
    # output times are the union of all its frequencies' sample times, which splits the steps differently)
    single = _costs(pb, f=f_scan[3])
    assert scan[3]["cost_mm"] == pytest.approx(float(single[0]), rel=1e-4)


@pytest.mark.parametrize(
    "changes, message",
    [
        ({"clamps": [99]}, "unknown block id 99"),
        ({"endeffector": "top_right"}, "is clamped"),
        ({"endeffector": "top_left"}, "driven block"),
        ({"target": {"n_points": 2}}, "at least 3 points"),
        ({"optimizer": {"bounds": {"frequency_hz": [90.0, 120.0]}}}, "exclude"),
        ({"optimizer": {"bounds": {"amplitude_mm": [0.1, 1.0]}}}, "exclude"),
        ({"optimizer": {"maxeval": 0}}, "maxeval"),
        ({"simulation": {"n_periods": 1}}, "n_periods"),
        ({"optimizer": {"colour": "red"}}, "unknown keys"),
        ({"optimizer": {"frequency_scan": 1}}, "at least 2 frequencies"),
        ({"optimizer": {"frequency_scan": 2}}, "leaves no evaluations"),
        ({"optimizer": {"frequency_scan": 2, "maxeval": 9, "scan_starts": 3}}, "scan_starts"),
        ({"optimizer": {"frequency_scan": 2, "maxeval": 5, "optimize_frequency": False}}, "needs optimize_frequency"),
    ],
)
def test_bad_input_clear_errors(changes, message):
    with pytest.raises(ConfigError, match=message):
        problem_from_config(tiny_config(**changes))


@pytest.mark.parametrize(
    "constraints, message",
    [
        ({"min_edge_mm": 50.0}, "edge_length"),
        ({"min_corner_angle_deg": 95.0}, "corner_angle"),
        ({"min_separation_mm": 5.0}, "separation"),
        ({"actuator": True, "max_speed_mm_s": 10.0}, "actuator_speed"),
    ],
)
def test_infeasible_constraints_reported_before_start(tmp_path, constraints, message):
    pb = problem_from_config(tiny_config(optimizer={"constraints": constraints}))
    pb.evaluate = lambda *a, **k: pytest.fail("simulated despite infeasible constraints")
    with pytest.raises(ConfigError, match=message):
        optimize(pb, tmp_path / "h.jsonl", progress=False)


def test_batched_sweep_equals_single_runs(problem):
    sc = problem.scene
    tgt = problem.conditions[0].target
    kw = problem.sim.evaluation_args(None)
    sw = fa_sweep(sc, tgt, 80.0, 2.0, n=11, step=0.1, n_periods=2, **kw)
    assert sw.costs_mm.shape == (11, 11) and sw.paths_mm.shape == (11, 11, 11, 2)
    assert np.allclose(sw.frequencies_hz[[0, 5, 10]], [40.0, 80.0, 120.0])
    for i, j in [(5, 5), (0, 10), (9, 2)]:
        ph = simulate_phases(sc, sw.frequencies_hz[j], sw.amplitudes_mm[i], 11, 2, **kw)
        single = float(l2_cost(ph.last, tgt.points))
        assert sw.costs_mm[i, j] == pytest.approx(single, rel=1e-9, abs=1e-9)  # one frequency per batch: the single run's steps


def test_kept_periods_are_stepped_as_a_full_run(problem):
    """Sampling only the last periods (the studies' n_keep) steps the earlier ones on the sample grid
    as a run sampling every period does: for one frequency the same numbers (a study reproduces the
    optimiser's), for a batch of frequencies no step longer than the finest grid's. Session 16: with
    one long output interval instead, a 13 x 7 design found at the quantised step diverged."""
    sc = problem.scene
    kw = problem.sim.evaluation_args(None)
    full = simulate_phases(sc, 80.0, 2.0, 11, 4, **kw)
    kept = simulate_phases(sc, 80.0, 2.0, 11, 4, n_keep=1, **kw)
    assert torch.equal(kept.last, full.last)
    assert kept.trajectory.t.numel() == full.trajectory.t.numel()  # 0 and every sample time: the same output intervals
    both = simulate_phases(sc, torch.tensor([60.0, 80.0]), 2.0, 11, 4, n_keep=1, **kw)
    steps = torch.diff(both.trajectory.t)
    assert float(steps[: 3 * 11].max()) == pytest.approx(1.0 / (11 * 80.0), rel=1e-5)  # output intervals of the skipped periods: the 80 Hz grid


def test_failed_elements_flags_crushed_and_non_finite_runs(problem):
    sc = problem.scene.replace(effects=(*problem.scene.effects, Contact()))
    q = torch.zeros(3, 4, sc.design.n_blocks, 3, dtype=torch.float64)
    a, _, b, _ = sc.design.hinges[0].tolist()
    q[1, 2, a, 2] = -1.5  # block a turned by -86 degrees: the void of 60 deg at rest at hinge 0 closes to -26 < -15 deg
    q[2, 3, b, 0] = float("nan")
    assert failed_elements(sc, q).tolist() == [False, True, True]
    assert failed_elements(problem.scene, q).tolist() == [False, False, True]  # no contact effect: only non-finite


def test_robustness_counts_invalid_designs(problem):
    sc = problem.scene
    tgt = problem.conditions[0].target
    res = robustness(sc, tgt, 80.0, 2.0, error_factors=[0.0, 3.0], n_seeds=2, mode="thesis", n_periods=2, **problem.sim.evaluation_args(None))
    stats = res.stats()
    assert stats[0]["n_valid"] == 2 and stats[0]["std_cost_mm"] == pytest.approx(0.0, abs=1e-9)
    assert stats[1]["n_invalid"] == 2 and stats[1]["mean_cost_mm"] is None
    block = perturb(sc.design.corners, 0.1, 3, mode="block")
    assert (block - sc.design.corners).abs().max() <= 0.1 * 12.0


def _cli(*argv: str) -> int:
    parser = argparse.ArgumentParser()
    cmd.register(parser.add_subparsers())
    args = parser.parse_args(list(argv))
    return args.func(args)


def test_cli_end_to_end(tmp_path):
    import yaml

    cfg_path = tmp_path / "tiny.yaml"
    cfg_path.write_text(yaml.safe_dump(tiny_config()))
    out = tmp_path / "run"
    assert _cli("optimize", str(cfg_path), "--out", str(out), "--maxeval", "1", "--quiet") == 0
    result = json.loads((out / "result.json").read_text())
    for key in ("cost_initial_mm", "cost_final_mm", "n_points", "frequency_hz", "amplitude_mm", "n_evaluations", "wall_s",
                "constraint_violation_max", "periodicity"):
        assert key in result
    for name in ("config.yaml", "design.npy", "design_optimized.yaml", "history.jsonl", "geometry.png", "trajectory.png", "history.png", "animation.gif"):
        assert (out / name).exists(), name
    assert np.load(out / "design.npy").shape == (3, 4, 4, 2)
    with pytest.raises(FileExistsError):
        _cli("optimize", str(cfg_path), "--out", str(out), "--maxeval", "1", "--quiet")
    assert _cli("sweep", str(out), "--n", "3") == 0
    assert (out / "sweep" / "sweep.png").exists()
    # the map's centre is the optimised design at the optimisation's own step: its cost, to the last digits
    sweep = json.loads((out / "sweep" / "sweep.json").read_text())
    assert sweep["cost_at_optimum_mm"] == pytest.approx(result["cost_final_mm"], rel=1e-9)
    with pytest.raises(FileExistsError):
        _cli("sweep", str(out), "--n", "3")
    assert _cli("robustness", str(out), "--seeds", "2", "--n-errors", "2", "--max-error", "0.05", "--mode", "block") == 0
    assert (out / "robustness" / "robustness.png").exists()


def test_verify_follows_the_run_to_its_limit_cycle(problem):
    """A damped, stable design settles: verify finds the period from which the periodicity stays below
    the tolerance, and the cost there equals the last simulated period's (the limit cycle); the scored
    period's numbers are those of an ordinary evaluation."""
    v = problem.verify(problem.x0, tol_mm=1e-4, max_periods_factor=15)
    assert v["periods_simulated"] in (2 * problem.sim.n_periods, 4 * problem.sim.n_periods, 15 * problem.sim.n_periods)
    assert v["limit_cycle_period"] is not None and v["limit_cycle_period"] <= v["periods_simulated"]
    assert v["periodicity_last_mm"] < 1e-4
    assert v["cost_limit_cycle_mm"] == pytest.approx(v["cost_last_period_mm"], abs=11 * 1e-4 * 15)
    assert v["cost_change_to_limit_cycle_mm"] == pytest.approx(v["cost_limit_cycle_mm"] - v["cost_mm"])
    assert v["cost_mm"] == pytest.approx(problem.evaluate(problem.x0, gradient=False).cost_mm, rel=1e-9)
    # a tolerance no run meets: no limit-cycle period, the last periodicity still reported
    w = problem.verify(problem.x0, tol_mm=0.0, max_periods_factor=3)
    assert w["limit_cycle_period"] is None and w["cost_limit_cycle_mm"] is None and w["periodicity_last_mm"] >= 0
    assert w["periods_simulated"] == 3 * problem.sim.n_periods  # ran to the longest, never settled
