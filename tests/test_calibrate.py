"""Calibration recovers known stiffness and damping from synthetic data."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import yaml

from metarobo.calibrate import (
    STATIC_PARAMETERS,
    StaticSpecimen,
    fit_dynamic,
    fit_static,
    synthetic_static_data,
)
from metarobo.cli import main
from metarobo.errors import ConfigError

ROOT = Path(__file__).resolve().parents[1]
STATIC_TRUTH = {"k_stretch": 19.48, "k_shear": 1.417, "k_rot": 0.1760}  # thesis SI Table 1


def test_static_fit_recovers_stretch_and_shear_with_rotation_known():
    """Tension, compression and shear of the 4 x 4 specimen with 0.03 N noise (about 0.2 % of the
    largest force), k_rot held at its true value: k_stretch and k_shear within 2 %, and the errors
    inside four standard errors."""
    spec = StaticSpecimen()
    tests = {"tension": 90.0, "compression": -90.0, "shear": 0.0}
    rows = synthetic_static_data(spec, tests, np.linspace(0.2, 1.0, 5), STATIC_TRUTH, noise_n=0.03, seed=1)
    dirs = np.array([tests[r[0]] for r in rows])
    start = {"k_stretch": 15.0, "k_shear": 2.0, "k_rot": STATIC_TRUTH["k_rot"]}
    fit = fit_static(spec, dirs, np.array([r[1] for r in rows]), np.array([r[2] for r in rows]), start, ("k_stretch", "k_shear"))
    report = fit.report(STATIC_TRUTH)["parameters"]
    print({n: (round(p["rel_error"], 5), p["rel_std"]) for n, p in report.items()})
    for name in ("k_stretch", "k_shear"):
        assert abs(report[name]["rel_error"]) < 0.02 and report[name]["identifiable"]
        assert abs(report[name]["rel_error"]) < 4 * report[name]["rel_std"]  # the error bars are honest


def test_static_cli_on_the_shipped_config(tmp_path, capsys):
    """All three stiffnesses free: k_stretch and k_shear within 2 %, k_rot (0.18 N mm/rad against
    k_shear l0^2 = 7.2 N mm/rad) reported as not identifiable, and the sensitivities say why."""
    out = tmp_path / "static"
    assert main(["calibrate", "static", str(ROOT / "experiments" / "calibrate_static.yaml"), "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "k_rot" in text and "NOT identifiable" in text
    res = json.loads((out / "result.json").read_text())
    for name in ("k_stretch", "k_shear"):
        assert abs(res["parameters"][name]["rel_error"]) < 0.02
    # a 1 % change of k_rot moves no test's force by even 0.01 %
    assert max(abs(v) for v in res["sensitivity_rel_force_per_rel_k"]["k_rot"].values()) < 1e-2
    assert res["sensitivity_rel_force_per_rel_k"]["k_stretch"]["tension"] > 0.5
    assert (out / "fit.png").stat().st_size > 10_000 and (out / "config.yaml").exists()


def dynamic_cli(tmp_path: Path, name: str, **changes) -> dict:
    """Run ``metarobo calibrate dynamic`` on the shipped config with ``changes`` to its synthetic
    and fit sections: the scene with the thesis dynamic values (k_shear, k_rot, zeta) is
    simulated, rendered with 2-count pixel noise, tracked, and fitted from +20 %/-20 %/+30 %."""
    cfg = yaml.safe_load((ROOT / "experiments" / "calibrate_dynamic.yaml").read_text())
    for section, values in changes.items():
        cfg[section].update(values)
    path = tmp_path / f"{name}.yaml"
    path.write_text(yaml.safe_dump(cfg))
    out = tmp_path / name
    assert main(["calibrate", "dynamic", str(path), "--out", str(out)]) == 0
    res = json.loads((out / "result.json").read_text())
    print(name, {n: (round(v["rel_error"], 5), round(v["rel_std"], 5)) for n, v in res["parameters"].items()}, res["n_evaluations"], "evaluations")
    for file in ("synthetic.avi", "tracks.csv", "overlay.mp4", "fit.png", "fit.npz"):
        assert (out / file).exists(), file
    return res


def assert_recovered(res: dict) -> None:
    p = res["parameters"]
    assert abs(p["k_shear"]["rel_error"]) < 0.02 and abs(p["k_rot"]["rel_error"]) < 0.02
    assert abs(p["zeta"]["rel_error"]) < 0.05
    assert all(v["identifiable"] for v in p.values())
    assert res["residual_rms"] < 0.005  # mm per coordinate


def test_dynamic_fit_from_rendered_and_tracked_video_recovers_stiffness_and_damping(tmp_path):
    """A 40 ms record (the shipped config has 80 ms), data and fit simulated at cfl 1.0 (the
    shipped config: 0.5) to keep the default suite fast: within 2 % (stiffness) and 5 % (damping)."""
    assert_recovered(dynamic_cli(tmp_path, "short", synthetic={"t_end_s": 0.04, "cfl": 1.0}, fit={"cfl": 1.0}))


@pytest.mark.slow
@pytest.mark.parametrize("method", ["gauss_newton", "lbfgs"])
def test_dynamic_fit_shipped_config(tmp_path, method):
    """The shipped config as it is, fitted by Levenberg-Marquardt or by L-BFGS on autograd
    gradients through simulate()."""
    assert_recovered(dynamic_cli(tmp_path, method, fit={"method": method}))


def test_calibration_errors_name_the_problem(tmp_path, capsys):
    spec = StaticSpecimen()
    with pytest.raises(ConfigError, match="unknown parameters"):
        fit_static(spec, np.zeros(1), np.ones(1), np.ones(1), dict.fromkeys(STATIC_PARAMETERS, 1.0), ("k_bend",))
    with pytest.raises(ConfigError, match="at least 3 rows"):
        StaticSpecimen(n_rows=2)
    from metarobo.calibrate import pulse, shaken_scene

    scene = shaken_scene(3, 2, pulse(1.0, 0.01, 0.1), (19.48, 3.683, 2.64), 0.0186)
    with pytest.raises(ConfigError, match="do not match"):
        fit_dynamic(scene, np.arange(3) * 1e-3, np.zeros((3, 2, 2)), [3], {"zeta": 0.02}, ("zeta",))
    with pytest.raises(ConfigError, match="unknown method"):
        fit_dynamic(scene, np.arange(3) * 1e-3, np.zeros((3, 1, 2)), [3], {"zeta": 0.02}, ("zeta",), method="newton")
    bad = tmp_path / "bad.yaml"
    bad.write_text("specimen: {n_cols: 4, n_rows: 4}\ndata: missing.csv\ninitial: {k_stretch: 1, k_shear: 1, k_rot: 1}\n")
    assert main(["calibrate", "static", str(bad), "--out", str(tmp_path / "o")]) == 2
    assert "missing.csv does not exist" in capsys.readouterr().err
    bad.write_text("grid: {n_cols: 3, n_rows: 2}\nclamps: [bottom_left]\nmarkers: [4]\nfit: {parameters: [zeta], initial: {zeta: 0.02}}\n")
    assert main(["calibrate", "dynamic", str(bad), "--out", str(tmp_path / "o2")]) == 2
    assert "give data" in capsys.readouterr().err
