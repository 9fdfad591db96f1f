"""The measurement harnesses behind ``metarobo bench accuracy|scaling|memory`` on a tiny scene."""

from __future__ import annotations

import csv
import json
import math

import pytest
import yaml

from metarobo.bench import accuracy as bench_accuracy
from metarobo.bench.accuracy import Case, work_precision
from metarobo.bench.memory import recommendation
from metarobo.cli import main
from metarobo.options import Solver
from metarobo.outputs import OutputExistsError

TINY = {
    "grid": {"n_cols": 4, "n_rows": 4},
    "design": {"type": "rotating_squares", "angle_deg": 15, "spacing_mm": 15, "hinge_ratio": 0.15},
    "material": {"stiffness": {"k_stretch": 120.0, "k_shear": 1.19, "k_rot": 1.5}, "areal_density": 6.18e-9},
    "effects": ["hinges", {"type": "ground_damping", "zeta": 0.0186}, "contact"],
    "clamps": ["bottom_left", "bottom_right"],
    "drives": [{"block": "bottom_middle", "direction_deg": 90, "signal": {"type": "raised_cosine", "frequency_hz": 30.0, "amplitude_mm": 3.75}}],
    "endeffector": "top_right",
    "simulation": {"t_end_s": 0.001, "n_out": 3},
}
#: cheaper than the real reference (dopri8 1e-11 adjoint) and check (Verlet cfl 0.1), still far
#: tighter than the rows
CHEAP_REFERENCE = {"solver": Solver("dopri5", rtol=1e-10, atol=1e-12)}
CHEAP_CHECK = {"full": Case("verlet", 0.2), "quick": Case("verlet", 0.2)}


def _read(path):
    with open(path) as fh:
        return list(csv.DictReader(line for line in fh if not line.startswith("#")))


@pytest.fixture
def tiny(tmp_path, monkeypatch):
    monkeypatch.setattr(bench_accuracy, "REFERENCE", CHEAP_REFERENCE)
    monkeypatch.setattr(bench_accuracy, "REFERENCE_CHECK", CHEAP_CHECK)
    path = tmp_path / "tiny.yaml"
    path.write_text(yaml.safe_dump(TINY))
    return path


def test_work_precision_errors_shrink_with_the_step(tiny, tmp_path):
    out = tmp_path / "wp"
    out.mkdir()
    cases = [Case("verlet", 1.6), Case("verlet", 0.4), Case("euler", 1.6), Case("euler", 0.4)]
    rows, summary = work_precision(tiny, out, cases=cases, isolate=False)
    table = _read(out / "work_precision.csv")
    assert set(bench_accuracy.CSV_COLUMNS) <= set(table[0])
    assert (out / "work_precision.png").stat().st_size > 0 and (out / "reference.npz").exists()
    by = {(r["solver"], r["setting"]): r for r in rows}
    for solver in ("verlet", "euler"):
        coarse, fine = by[(solver, 1.6)], by[(solver, 0.4)]
        assert fine["error_mm"] < 0.5 * coarse["error_mm"], solver
        assert fine["grad_rel_error"] < 0.5 * coarse["grad_rel_error"], solver
        assert fine["n_force_evals"] > coarse["n_force_evals"]
    # Verlet is second order: 4x smaller steps, about 16x smaller error (first-order Euler: about 4x)
    assert by[("verlet", 0.4)]["error_mm"] < by[("verlet", 1.6)]["error_mm"] / 8
    # the fine-step check agrees with the reference far better than any row
    assert summary["reference_check"]["grad_rel_error"] < by[("verlet", 0.4)]["grad_rel_error"]


def test_reference_is_reused_and_checked(tiny, tmp_path):
    first, second, other = (tmp_path / n for n in ("a", "b", "c"))
    for d in (first, second, other):
        d.mkdir()
    cases = [Case("verlet", 1.0)]
    rows_a, _ = work_precision(tiny, first, cases=cases, isolate=False)
    rows_b, _ = work_precision(tiny, second, cases=cases, reference=first / "reference.npz", isolate=False)
    assert rows_a[0]["error_mm"] == pytest.approx(rows_b[0]["error_mm"], rel=1e-9)
    with pytest.raises(bench_accuracy.ConfigError, match="computed for"):
        work_precision(tiny, other, cases=cases, t_end=0.0008, reference=first / "reference.npz", isolate=False)


def test_shipped_reference_is_used_only_while_its_check_still_reproduces(tiny, tmp_path):
    """A shipped reference is reused for its own scene only, and only while the check case rerun
    now gives what is stored with it (else the simulator changed and it is computed again)."""
    import numpy as np

    cfg = yaml.safe_load(tiny.read_text())
    check = CHEAP_CHECK["quick"]
    ship, runs = tmp_path / "ship", [tmp_path / f"r{i}" for i in range(4)]
    for d in (ship, *runs):
        d.mkdir()
    ref = lambda c, out, shipped: bench_accuracy._reference(c, 0.001, 3, check, out, None, 1, False, shipped)
    first = ref(cfg, ship, None)
    assert first["source"] == "computed"
    shipped = ship / "reference.npz"
    again = ref(cfg, runs[0], shipped)
    assert again["source"].startswith(str(shipped)) and np.array_equal(again["path"], first["path"])
    softer = {**cfg, "material": {**cfg["material"], "stiffness": {"k_stretch": 120.0, "k_shear": 1.0, "k_rot": 1.5}}}
    assert ref(softer, runs[1], shipped)["source"] == "computed"  # same block count, another scene
    with pytest.raises(bench_accuracy.ConfigError, match="computed for"):
        bench_accuracy._reference(softer, 0.001, 3, check, runs[2], shipped, 1, False)
    stale = dict(np.load(shipped))
    stale["check_path"] = stale["check_path"] + 1e-6  # as if the physics had moved since it was made
    np.savez(shipped, **stale)
    assert ref(cfg, runs[3], shipped)["source"] == "computed"


def test_cli_accuracy_end_to_end_and_refuses_a_full_folder(tiny, tmp_path, capsys):
    out = tmp_path / "acc"
    argv = ["bench", "accuracy", "--config", str(tiny), "--out", str(out), "--quick", "--t-end", "0.0008", "--n-out", "3", "--solvers", "verlet",
            "--in-process"]
    assert main(argv) == 0
    rows = _read(out / "work_precision.csv")
    assert {r["dtype"] for r in rows} == {"float64", "float32"} and any(r["note"] == "default" for r in rows)
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["quick"] and metrics["default"]["solver"] == "verlet"
    assert main(argv) == 2
    assert "already exists" in capsys.readouterr().err
    assert main([*argv, "--force"]) == 0


def test_cli_scaling_tiny(tmp_path):
    out = tmp_path / "scaling"
    assert main(["bench", "scaling", "--out", str(out), "--grids", "4x4", "--batches", "2", "--periods", "0.01"]) == 0
    rows = _read(out / "scaling.csv")
    assert [r["series"] for r in rows] == ["grid", "batch"]
    assert all(float(r["force_eval_us"]) > 0 and float(r["us_per_block_eval"]) > 0 for r in rows)
    # without a 13 x 7 batch-1 row there is nothing to compare the per-block cost with
    assert json.loads((out / "metrics.json").read_text())["worst_ratio_to_13x7"] is None
    with pytest.raises(OutputExistsError):
        from metarobo.outputs import prepare_out_dir

        prepare_out_dir(out)


def test_memory_recommendation_from_rows():
    rows = [
        {"mode": "autograd", "periods": 1, "wall_s": 1.0, "peak_mem_mb": 100.0, "mb_per_period": 100.0},
        {"mode": "native", "periods": 1, "wall_s": 0.2, "peak_mem_mb": 3.0, "mb_per_period": 3.0},
        {"mode": "checkpoint", "periods": 1, "wall_s": 2.0, "peak_mem_mb": 10.0, "mb_per_period": 10.0},
        {"mode": "adjoint", "periods": 1, "wall_s": 5.0, "peak_mem_mb": 1.0, "mb_per_period": 1.0},
        {"mode": "autograd", "periods": 10, "wall_s": math.nan, "peak_mem_mb": math.nan, "note": "skipped"},
    ]
    line = recommendation(rows)
    assert "at 1 periods" in line and "100 MB per period" in line and "2x the time" in line and "5x the time" in line
    assert "native adjoint (verlet) 0.2 s and 3 MB" in line
    assert "checkpoint=True beyond that" in line
    rows[2]["peak_mem_mb"] = 95.0  # a checkpoint that saves nothing is not recommended
    assert "checkpoint=True did not even halve the memory" in recommendation(rows)
    assert recommendation(rows[:1]).startswith("no horizon")


@pytest.mark.slow
def test_memory_bench_tiny(tmp_path):
    from metarobo.bench.memory import gradient_memory

    out = tmp_path / "mem"
    out.mkdir()
    rows, summary = gradient_memory(out, TINY, periods=(0.02, 0.04), max_case_s=1e-3)
    assert [r["mode"] for r in rows] == ["autograd", "native", "checkpoint", "adjoint"] * 2
    assert all(r["note"].startswith("skipped") for r in rows[4:])
    assert rows[1]["grad_rel_diff_vs_autograd"] < 1e-8 and rows[2]["grad_rel_diff_vs_autograd"] < 1e-8
    assert "at 0.02 periods" in summary["recommendation"]


def test_bench_walker_reports_native_times():
    """``metarobo bench walker`` without the torch-path comparison (which takes minutes)."""
    from metarobo.bench.walker import walker_speed
    from metarobo.native import build as native_build

    if not native_build.available():
        pytest.skip("no C++ compiler / libmvec: the native library cannot build here")
    res = walker_speed(repeats=1, torch_path=False, floor_time_s=0.01)
    assert res["path_evaluation_native_s"] > 0 and res["floor_forward_native_s"] > 0
    assert res["floor_forward_steps"] > 100 and "path_evaluation_torch_s" not in res


def test_bench_speed_reports_steps_and_verlet_timed_beside_it(tmp_path, monkeypatch, capsys):
    """``metarobo bench speed --solver verlet4``: its steps and, timed in alternation, Verlet at cfl 1.9
    (their steps differ: verlet4 at cfl 2.6 takes fewer steps of five force evaluations); a cfl beyond
    the solver's stability limit is one line."""
    from metarobo.native import build as native_build

    if not native_build.available():
        pytest.skip("no C++ compiler / libmvec: the native library cannot build here")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))  # the dopri8 reference of the tiny scene
    path = tmp_path / "tiny.yaml"
    path.write_text(yaml.safe_dump(TINY))
    assert main(["bench", "speed", "--config", str(path), "--solver", "verlet4", "--cfl", "2.6", "--batch", "0", "--repeats", "1", "--json"]) == 0
    res = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert res["solver"] == "verlet4" and res["native"] and res["verlet_cfl"] == 1.9
    assert res["n_force_evals"] == 5 * res["n_steps"] + 1 and res["verlet_n_force_evals"] == res["verlet_n_steps"] + 1
    assert res["n_steps"] < res["verlet_n_steps"]
    assert res["verlet_forward_s"] > 0 and res["verlet_gradient_s"] > 0 and res["error_mm"] < res["verlet_error_mm"]
    with pytest.raises(SystemExit, match="cfl 2.8 is at or beyond verlet4's stability limit"):
        main(["bench", "speed", "--config", str(path), "--solver", "verlet4", "--cfl", "2.8", "--batch", "0"])


def test_bench_damping_times_both_models_and_refuses_a_scene_without_ground_damping(tmp_path, capsys):
    """``metarobo bench damping`` on the tiny scene: both damping models on the native backend, the four
    pairs timed; a scene without ground damping (nothing to compare) is one line."""
    from metarobo.native import build as native_build

    if not native_build.available():
        pytest.skip("no C++ compiler / libmvec: the native library cannot build here")
    path = tmp_path / "tiny.yaml"
    path.write_text(yaml.safe_dump(TINY))
    assert main(["bench", "damping", "--config", str(path), "--periods", "0.5", "--repeats", "1", "--json"]) == 0
    res = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert res["ground_backend"] == res["relative_backend"] == "native"
    for key in ("relative_over_ground_forward", "relative_over_ground_gradient", "torch_over_native_relative_forward",
                "torch_over_native_relative_gradient"):
        assert res[key]["first_s"] > 0 and res[key]["second_s"] > 0 and res[key]["ratio"] > 0
    no_damping = {**TINY, "effects": [e for e in TINY["effects"] if "ground_damping" not in str(e)]}
    path.write_text(yaml.safe_dump(no_damping))
    with pytest.raises(SystemExit, match="has no ground_damping effect to compare"):
        main(["bench", "damping", "--config", str(path), "--periods", "0.5"])
