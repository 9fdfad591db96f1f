import json

import numpy as np

from metarobo.cli import main

CONFIG = """
grid: {n_cols: 3, n_rows: 2}
design: {type: rotating_squares, angle_deg: 15}
material: {stiffness: dynamic}
effects: [hinges, ground_damping, contact]
clamps: [bottom_left, bottom_right]
drives:
  - block: bottom_middle
    signal: {type: raised_cosine, frequency_hz: 40.0, amplitude_mm: 1.0}
endeffector: top_right
simulation: {n_periods: 1, n_out: 30}
"""


def test_simulate_writes_outputs_and_protects_them(tmp_path, capsys):
    cfg = tmp_path / "scene.yaml"
    cfg.write_text(CONFIG)
    out = tmp_path / "out"
    assert main(["simulate", str(cfg), "--out", str(out), "--no-animation"]) == 0
    res = json.loads((out / "result.json").read_text())
    for key in ("wall_s", "n_force_evals", "n_steps", "energy_balance_rel_error"):
        assert key in res
    assert res["max_block_overlap_mm"] == 0.0 and "block_overlap_blocks" not in res
    data = np.load(out / "trajectory.npz")
    assert data["q"].shape == (30, 6, 3) and data["t"].shape == (30,) and data["qdot"].shape == (30, 6, 3)
    assert (out / "simulation.png").stat().st_size > 1000
    before = (out / "result.json").read_text()
    assert main(["simulate", str(cfg), "--out", str(out)]) == 2
    assert "already exists" in capsys.readouterr().err
    assert (out / "result.json").read_text() == before


def test_bad_config_is_one_clear_line(tmp_path, capsys):
    cfg = tmp_path / "bad.yaml"
    cfg.write_text(CONFIG.replace("endeffector: top_right", "endeffector: 99"))
    assert main(["simulate", str(cfg), "--out", str(tmp_path / "o")]) == 2
    assert "unknown block id 99" in capsys.readouterr().err
    assert main(["simulate", str(tmp_path / "missing.yaml"), "--out", str(tmp_path / "o2")]) == 2


def test_modes_reports_natural_frequencies_beside_the_drive(tmp_path, capsys):
    cfg = tmp_path / "scene.yaml"
    cfg.write_text(CONFIG)
    assert main(["modes", str(cfg), "-n", "3", "--json"]) == 0
    res = json.loads(capsys.readouterr().out)
    hz = res["natural_frequencies_hz"]
    assert len(hz) == 3 and 0 < hz[0] <= hz[1] <= hz[2] and res["n_rigid_body_modes"] == 0
    assert res["drive_frequencies_hz"] == [40.0] and res["drive_over_first_elastic"][0] == 40.0 / hz[0]
    assert len(res["modal_damping_ratios"]) == 3 and all(0 < z < 1 for z in res["modal_damping_ratios"])
    assert main(["modes", str(cfg)]) == 0
    out = capsys.readouterr().out
    assert "x the first elastic mode" in out and "modal damping ratios: " in out
    assert main(["modes", str(cfg), "-n", "0"]) == 2
    assert "--n-modes must be at least 1" in capsys.readouterr().err
