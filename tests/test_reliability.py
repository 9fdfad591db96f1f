"""What metarobo promises (README "What metarobo promises"): what is refused, what --force touches,
what is kept after a crash, one clear line instead of a traceback, and the fixes of issue 18."""

from __future__ import annotations

import argparse
import json
import math
import shutil
import signal
from pathlib import Path

import gymnasium
import numpy as np
import pytest
import torch
import yaml
from test_cli import CONFIG  # 3 x 2 scene, raised-cosine drive at 40 Hz, one period

import envs
from envs.walker import WalkerSettings
from metarobo.cli import build_parser, main
from metarobo.errors import ConfigError, SimulationError

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture
def config(tmp_path) -> Path:
    path = tmp_path / "scene.yaml"
    path.write_text(CONFIG)
    return path


def one_line_error(capsys, *words: str) -> str:
    """The verb's stderr: one line (no traceback) holding every one of ``words``."""
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "Traceback" not in err, err
    for w in words:
        assert w in err, err
    return err


def simulate(config: Path, out: Path, *extra: str) -> int:
    return main(["simulate", str(config), "--out", str(out), "--no-animation", *extra])


# ---------------------------------------------------------------------------- 1: --force and refused folders
def test_force_moves_the_old_folder_aside_and_deletes_nothing(config, tmp_path, capsys):
    out = tmp_path / "out"
    assert simulate(config, out) == 0
    capsys.readouterr()
    (out / "notes.txt").write_text("my own notes")
    old_result = (out / "result.json").read_text()
    assert simulate(config, out) == 2
    one_line_error(capsys, "already exists", "--force")
    assert simulate(config, out, "--force") == 0
    assert "moved the old" in capsys.readouterr().err
    (aside,) = tmp_path.glob("out.old-*")
    assert (aside / "notes.txt").read_text() == "my own notes" and (aside / "result.json").read_text() == old_result
    assert (out / "result.json").exists() and not (out / "notes.txt").exists()


@pytest.mark.parametrize("case", ["cwd", "parent_of_cwd", "holds_config", "home", "git_repo", "holds_git_repo"])
def test_out_that_is_or_holds_input_cwd_home_or_repository_is_refused(case, config, tmp_path, monkeypatch, capsys):
    work = tmp_path / "work"
    work.mkdir()
    (work / "data.txt").write_text("keep me")
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    (tmp_path / "home").mkdir()
    if case == "cwd":
        monkeypatch.chdir(work)
        out, what = Path("."), "is the current working directory"
    elif case == "parent_of_cwd":
        (work / "inner").mkdir()
        monkeypatch.chdir(work / "inner")
        out, what = work, "contains the current working directory"
    elif case == "holds_config":
        shutil.copy(config, work / "scene.yaml")
        config, out, what = work / "scene.yaml", work, "contains the input"
    elif case == "home":
        out, what = tmp_path / "home", "is the home directory"
    elif case == "git_repo":
        (work / ".git").mkdir()
        out, what = work, "is a git repository"
    else:
        (work / "repo" / ".git").mkdir(parents=True)
        out, what = work, "contains the git repository"
    before = sorted(p.name for p in work.rglob("*"))
    assert simulate(config, out, "--force") == 2
    one_line_error(capsys, what)
    assert sorted(p.name for p in work.rglob("*")) == before and (work / "data.txt").read_text() == "keep me"
    assert not list(tmp_path.rglob("*.old-*"))


def _force_helps(parser: argparse.ArgumentParser, verb: tuple[str, ...] = ()):
    """(verb path, --force help) of every verb of ``parser`` that has --force."""
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                yield from _force_helps(sub, (*verb, name))
        elif "--force" in action.option_strings:
            yield verb, action.help


def test_every_force_option_moves_aside():
    """Every verb's --force has the one meaning (prepare_out_dir moves the old folder aside) and
    no verb deletes a folder itself; replay's --force replaces only an old MCAP log (below)."""
    from metarobo.outputs import FORCE_HELP

    helps = dict(_force_helps(build_parser()))
    assert {("simulate",), ("optimize",), ("export",), ("eval-policy",), ("surrogate", "generate"), ("track",), ("replay",)} <= set(helps)
    for verb, text in helps.items():
        if verb[0] not in ("replay", "replay-policy", "optimize", "sweep", "robustness"):  # the last three: commands/optimize.py's own wording
            assert text == FORCE_HELP, verb
    assert helps[("replay-policy",)] == helps[("replay",)]  # both replace only an old MCAP log
    assert not [p.name for p in (ROOT / "metarobo" / "commands").glob("*.py") if "rmtree" in p.read_text()]


def test_replay_force_replaces_only_an_mcap_log(tmp_path, capsys):
    schedule = tmp_path / "s.yaml"
    schedule.write_text("moving_mass_g: 20\nsegments:\n  - {frequency_hz: 14, amplitude_mm: 1.0, duration_s: 0.05, waveform: sine}\n")
    notes = tmp_path / "notes.txt"
    notes.write_text("not a log")
    for target in (notes, schedule):
        before = target.read_text()
        assert main(["replay", str(schedule), "--dry-run", "--log", str(target), "--force"]) == 2
        one_line_error(capsys, "--force replaces only an old MCAP log", "not an MCAP log")
        assert target.read_text() == before


# ---------------------------------------------------------------------------- 2: MCAP logs
def test_log_inspect_refuses_what_is_not_mcap(tmp_path, capsys):
    assert main(["log", "inspect", str(ROOT / "README.md")]) == 2
    one_line_error(capsys, "README.md is not an MCAP log")
    assert main(["log", "inspect", str(tmp_path)]) == 2
    one_line_error(capsys, "is not a file")
    (tmp_path / "empty.mcap").write_bytes(b"")
    assert main(["log", "inspect", str(tmp_path / "empty.mcap")]) == 2
    one_line_error(capsys, "is empty")


def test_load_actuation_refuses_random_bytes(tmp_path):
    from metarobo.hardware import load_actuation

    junk = tmp_path / "junk.mcap"
    junk.write_bytes(np.random.default_rng(0).bytes(4096))
    with pytest.raises(ConfigError, match="not an MCAP log"):
        load_actuation(junk)


# ---------------------------------------------------------------------------- 3: one line, nothing left behind
@pytest.mark.parametrize("kind", ["binary", "folder"])
def test_config_that_is_no_text_file_is_one_line(kind, tmp_path, capsys):
    bad = tmp_path / "bad.yaml"
    if kind == "binary":
        bad.write_bytes(bytes(range(256)) * 4)
    else:
        bad.mkdir()
    assert simulate(bad, tmp_path / "out") == 2
    one_line_error(capsys, "bad.yaml is not a", "file")
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize(("stiffness", "message"), [
    ("{k_stretch: -1.0, k_shear: 3.0, k_rot: 2.0}", "scene.yaml:4: material.stiffness.k_stretch: must be a positive finite number (N/mm), got -1.0"),
    ("{k_stretch: 19.0, k_shear: .nan, k_rot: 2.0}", "scene.yaml:4: material.stiffness.k_shear: must be a positive finite number (N/mm), got nan"),
    ("{k_stretch: 19.0, k_shear: 3.0}", "material.stiffness: missing k_rot"),
    ("{k_stretch: 19.0, k_shear: 3.0, k_rot: 2.0, k_bend: 1.0}", "k_bend"),
])
def test_bad_stiffness_mapping_is_one_line(stiffness, message, tmp_path, capsys):
    cfg = tmp_path / "scene.yaml"
    cfg.write_text(CONFIG.replace("stiffness: dynamic", f"stiffness: {stiffness}"))
    assert simulate(cfg, tmp_path / "out") == 2
    one_line_error(capsys, message)
    assert not (tmp_path / "out").exists()


def _corrupt_copies(src: Path, folder: Path) -> list[Path]:
    """Random bytes and the first half of ``src``, under ``src``'s name and suffix."""
    folder.mkdir()
    data = src.read_bytes()
    (folder / "random").mkdir()
    (folder / "random" / src.name).write_bytes(np.random.default_rng(1).bytes(4096))
    (folder / "half").mkdir()
    (folder / "half" / src.name).write_bytes(data[: len(data) // 2])
    return [folder / "random" / src.name, folder / "half" / src.name]


def test_corrupt_policy_checkpoint_is_one_line_and_leaves_no_folder(tmp_path, capsys):
    for bad in _corrupt_copies(ROOT / "checkpoints" / "walker_ppo" / "model.zip", tmp_path / "bad"):
        out = tmp_path / f"eval_{bad.parent.name}"
        assert main(["eval-policy", str(bad), "--out", str(out)]) == 2
        one_line_error(capsys, "is not a readable PPO policy")
        assert not out.exists()


def test_corrupt_surrogate_checkpoint_is_one_line(tmp_path, capsys):
    for bad in _corrupt_copies(ROOT / "checkpoints" / "surrogate_multigait" / "surrogate.ckpt", tmp_path / "bad"):
        out = tmp_path / f"eval_{bad.parent.name}"
        assert main(["surrogate", "eval", str(bad), "--out", str(out)]) == 2
        one_line_error(capsys, "is not a metarobo surrogate checkpoint")
        assert not out.exists()


def test_ctrl_c_before_the_first_evaluation_is_one_line_and_leaves_no_folder(tmp_path, monkeypatch, capsys):
    """NLopt turns the KeyboardInterrupt into "stopped before any evaluation"; the CLI knows a
    Ctrl-C came and says so; the folder (config copy, empty history) is removed again."""
    from test_optimize import tiny_config

    from metarobo.optimize import PathProblem

    cfg = tmp_path / "tiny.yaml"
    cfg.write_text(yaml.safe_dump(tiny_config()))
    monkeypatch.setattr(PathProblem, "evaluate", lambda self, x, gradient=True: signal.raise_signal(signal.SIGINT))
    out = tmp_path / "out"
    # Python's own Ctrl-C handling, as in a terminal (a library an earlier test ran, e.g. Lightning, may have left its own)
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        assert main(["optimize", str(cfg), "--out", str(out), "--quiet"]) == 130
        assert signal.getsignal(signal.SIGINT) is signal.default_int_handler
    finally:
        signal.signal(signal.SIGINT, previous)
    one_line_error(capsys, "metarobo optimize: interrupted (Ctrl-C)")
    assert not out.exists()


def test_ctrl_c_after_evaluations_keeps_the_history_for_resume(tmp_path, monkeypatch, capsys):
    from test_optimize import tiny_config

    from metarobo.commands import optimize as cmd

    cfg = tmp_path / "tiny.yaml"
    cfg.write_text(yaml.safe_dump(tiny_config()))
    out = tmp_path / "out"
    real = cmd.write_optimize_outputs

    def ctrl_c(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(cmd, "write_optimize_outputs", ctrl_c)
    assert main(["optimize", str(cfg), "--out", str(out), "--quiet", "--maxeval", "1"]) == 130
    one_line_error(capsys, "interrupted (Ctrl-C)")
    assert len((out / "history.jsonl").read_text().splitlines()) == 1
    monkeypatch.setattr(cmd, "write_optimize_outputs", real)
    assert main(["optimize", str(cfg), "--out", str(out), "--quiet", "--maxeval", "1", "--resume"]) == 0
    assert json.loads((out / "result.json").read_text())["n_evaluations"] == 1


def test_failure_before_a_result_leaves_no_folder_and_restores_the_forced_one(config, tmp_path, monkeypatch, capsys):
    import metarobo.simulate

    def unstable(*args, **kwargs):  # fails after the folder and its config copy were made
        raise SimulationError("non-finite state at t = 0.01 s")

    out = tmp_path / "out"
    assert simulate(config, out) == 0
    before = (out / "result.json").read_text()
    monkeypatch.setattr(metarobo.simulate, "simulate", unstable)
    assert simulate(config, out, "--force") == 2
    assert "moved the old" in capsys.readouterr().err
    assert (out / "result.json").read_text() == before and not list(tmp_path.glob("out.old-*"))
    assert simulate(config, tmp_path / "new") == 2
    assert not (tmp_path / "new").exists()


def test_crash_after_results_keeps_them(config, tmp_path, monkeypatch):
    import metarobo.render

    def broken_plot(*args, **kwargs):
        raise RuntimeError("plotting backend crashed")

    monkeypatch.setattr(metarobo.render, "plot_simulation", broken_plot)
    out = tmp_path / "out"
    with pytest.raises(RuntimeError, match="plotting backend crashed"):  # not a user error: its traceback is shown
        simulate(config, out)
    assert (out / "trajectory.npz").exists() and (out / "result.json").exists()


# ---------------------------------------------------------------------------- 4: energy balance
def test_energy_balance_not_checked_for_triangle_drives_says_so(config, tmp_path, capsys):
    cfg = tmp_path / "triangle.yaml"
    cfg.write_text(CONFIG.replace("type: raised_cosine", "type: triangle"))
    assert simulate(cfg, tmp_path / "tri") == 0
    line = capsys.readouterr().out
    res = json.loads((tmp_path / "tri" / "result.json").read_text())
    why = "not checked: the Triangle drive has velocity jumps, whose impulsive actuator work is not in the energy books"
    assert res["energy_check"] == why and "energy_balance_rel_error" not in res
    assert f"energy balance {why}" in line and "error" not in line.split("energy balance")[1]
    assert f'"energy balance {why}"' in " ".join((ROOT / "docs" / "walker.md").read_text().split())
    assert simulate(config, tmp_path / "smooth") == 0
    res = json.loads((tmp_path / "smooth" / "result.json").read_text())
    assert res["energy_check"].startswith("passed: relative error") and res["energy_balance_rel_error"] < 0.05


# ---------------------------------------------------------------------------- 5: ecosystem details
def test_walker_registration_truncates_where_the_env_does():
    assert gymnasium.spec(envs.WALKER_ID).max_episode_steps == WalkerSettings().max_steps == 250
    env = gymnasium.make(envs.WALKER_ID, episode_time_s=0.1, max_episode_steps=5)
    env.reset(seed=0)
    flags = [env.step(np.zeros(2, np.float32))[2:4] for _ in range(5)]
    assert [trunc for _, trunc in flags] == [False] * 4 + [True]
    bare = env.unwrapped  # the env alone truncates on the same step
    bare.reset(seed=0)
    assert [bare.step(np.zeros(2, np.float32))[3] for _ in range(5)] == [False] * 4 + [True]
    with pytest.raises(ConfigError, match="max_episode_steps = 250 but the walkers truncate after .* 5 control periods"):
        gymnasium.make_vec(envs.WALKER_ID, num_envs=2, vectorization_mode="vector_entry_point", episode_time_s=0.1)
    vec = gymnasium.make_vec(envs.WALKER_ID, num_envs=2, vectorization_mode="vector_entry_point", episode_time_s=0.1, max_episode_steps=5)
    vec.reset(seed=0)


def test_shipped_surrogate_loads_with_lightning_itself(tmp_path):
    from training.surrogate import SurrogateModule, export_weights, load_surrogate

    path = ROOT / "checkpoints" / "surrogate_multigait" / "surrogate.ckpt"
    lightning = SurrogateModule.load_from_checkpoint(path, map_location="cpu").eval()
    ours = load_surrogate(path)
    n = ours.layout.n_cols * ours.layout.n_rows
    corners = ours.reference.double()[None].expand(2, n, 4, 2)
    f, a = torch.tensor([14.0, 18.0]), torch.tensor([2.0, 2.2])
    with torch.no_grad():
        assert torch.equal(lightning.predict_mm(corners, f, a), ours.predict_mm(corners, f, a))
    export_weights(ours, tmp_path / "again.ckpt")  # the writer writes what Lightning reads
    SurrogateModule.load_from_checkpoint(tmp_path / "again.ckpt", map_location="cpu")
    assert path.stat().st_size < 3e6


def test_float32_overflow_is_blamed_on_the_precision(tmp_path, capsys):
    from metarobo.integrate import _check_finite
    from metarobo.options import SaveAt
    from metarobo.scene import scene_from_config
    from metarobo.simulate import simulate as run
    from metarobo.system import System

    cfg = tmp_path / "huge.yaml"
    cfg.write_text(CONFIG.replace("stiffness: dynamic", "stiffness: {k_stretch: 1.0e31, k_shear: 1.0e31, k_rot: 1.0e31}"))
    assert simulate(cfg, tmp_path / "out", "--dtype", "float32") == 2
    err = one_line_error(capsys, "overflowed float32's range", "run in float64")
    assert "step" not in err
    raw = yaml.safe_load(CONFIG)  # a stiffness float32 holds, whose energy books (force x velocity) it does not
    raw["material"]["stiffness"] = {"k_stretch": 1e28, "k_shear": 1e28, "k_rot": 1e28}
    raw["effects"] = ["hinges", "ground_damping"]
    scene = scene_from_config(raw)
    system = System(scene, dtype=torch.float32)
    q0 = torch.zeros(6, 3)
    q0[:, 0] = torch.linspace(0.0, 0.01, 6)
    with pytest.raises(SimulationError, match="energy books .* overflowed float32's range"):
        run(scene, t_end=100 / system.omega_max(), saveat=SaveAt(n_out=5), dtype=torch.float32, q0=q0)
    z = torch.zeros(3, 1, system.dofs.n_z, dtype=torch.float32)
    z[2, 0, 1] = math.inf
    with pytest.raises(SimulationError, match="the state at t = 0.002 s .* overflowed float32's range"):
        _check_finite(system, z, torch.zeros_like(z), [0.0, 0.001, 0.002], 0)
    with pytest.raises(SimulationError, match="likely cause: a step too large"):  # float64: the old diagnosis
        _check_finite(System(scene), z.double(), torch.zeros_like(z).double(), [0.0, 0.001, 0.002], 0)


def test_simulate_announces_its_steps(config, tmp_path, capsys):
    assert simulate(config, tmp_path / "out") == 0
    err = capsys.readouterr().err
    steps = json.loads((tmp_path / "out" / "result.json").read_text())["n_steps"]
    assert f"simulating 0.025 s with verlet: about {steps:,} steps of at most" in err


def test_eval_policy_shows_progress_unless_quiet(tmp_path, capsys):
    ckpt = tmp_path / "policy"
    shutil.copytree(ROOT / "checkpoints" / "walker_ppo", ckpt)
    train = json.loads((ckpt / "train.json").read_text())
    train["env"]["episode_time_s"] = 0.1  # 5 control periods per episode
    (ckpt / "train.json").write_text(json.dumps(train))
    assert main(["eval-policy", str(ckpt), "--out", str(tmp_path / "e1"), "--episodes", "1", "--grid", "2"]) == 0
    assert "eval-policy: 100%" in capsys.readouterr().err  # 5 x (1 + 2 x 2 x 4 + 1) env steps
    assert main(["eval-policy", str(ckpt), "--out", str(tmp_path / "e2"), "--episodes", "1", "--grid", "2", "--quiet"]) == 0
    assert "eval-policy:" not in capsys.readouterr().err


# ---------------------------------------------------------------------------- 6: fast colour markers
FPS, MM_PER_PX = 500.0, 0.1


def figure_eight(n: int, phase: float = 0.0, centre=(15.0, 15.0)) -> np.ndarray:
    """(n, 2) mm: a 20 x 10 mm figure-eight at 12 Hz sampled at 500 fps (21 px per frame at the crossing)."""
    w = 2 * np.pi * 12.0
    t = np.arange(n) / FPS
    return np.stack([10 * np.sin(w * t + phase), 5 * np.sin(2 * (w * t + phase))], -1) + np.asarray(centre)


def _track(tmp_path, pts: np.ndarray, visible: np.ndarray, n_markers: int):
    from metarobo.synthetic_video import render_video
    from metarobo.tracking import Camera, track_video

    camera = Camera.framing(pts, MM_PER_PX, 3.0)
    video = render_video(tmp_path / "fast.avi", pts, camera, FPS, 2.0, visible=visible, noise_dn=1.0)
    tracks = track_video(video, mm_per_px=MM_PER_PX, n_markers=n_markers, progress=False)
    return tracks, tracks.xy_mm + np.asarray(camera.origin_mm)


def test_fast_single_marker_is_never_lost_while_visible(tmp_path):
    pts = figure_eight(300)[:, None]
    assert np.linalg.norm(np.diff(pts[:, 0], axis=0), axis=-1).max() / MM_PER_PX > 20  # px per frame at the crossing
    visible = np.ones((300, 1), bool)
    visible[[60, 61, 62, 200], 0] = False
    tracks, xy = _track(tmp_path, pts, visible, 1)
    assert tracks.lost_frames() == {"m0": [60, 61, 62, 200]}
    assert np.nanmax(np.abs(xy - pts)) < 0.05


def test_fast_markers_keep_their_identity_and_hidden_frames_are_lost(tmp_path):
    pts = np.stack([figure_eight(300, 1.3), figure_eight(300, 2.5, centre=(15.0, 32.0))], 1)
    visible = np.ones((300, 2), bool)
    visible[100:104, 0] = False
    visible[150:153, 1] = False
    tracks, xy = _track(tmp_path, pts, visible, 2)
    assert tracks.lost_frames() == {"m0": [100, 101, 102, 103], "m1": [150, 151, 152]}
    assert np.nanmax(np.abs(xy - pts)) < 0.05
