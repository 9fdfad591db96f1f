"""The stage model shared by the emulator and the walker env (metarobo/hardware/stage.py), the env's
``actuator="stage"``, ``metarobo replay-policy`` and ``metarobo log compare`` (issue 21)."""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
import pytest
import torch
from mcap.reader import make_reader

from metarobo import cli
from metarobo.errors import ConfigError
from metarobo.hardware.emulator import EmulatedController, PtyEmulator
from metarobo.hardware.limits import XLA_5_55_1250, LimitError
from metarobo.hardware.mcaplog import MEASURED, POLICY_TOPICS, SIM_STAGE, TOPICS, load_actuation, read_log
from metarobo.hardware.protocol import accel_to_acce, mm_to_counts, parse_line, speed_to_sspd
from metarobo.hardware.stage import PHYSICS_STEP_S, StageDynamics, StreamedStage
from metarobo.signals import Sampled, StageStroke

ROOT = Path(__file__).resolve().parents[1]
CHECKPOINT = ROOT / "checkpoints" / "walker_ppo"
MASS_G = 40.0  # the env's moving mass
#: the shipped policy's up-stroke (docs/walker.md): 16.3 Hz, 2.78 mm
F_HZ, A_MM = 16.3, 2.78


def triangle_setpoints(stage: StreamedStage, duration_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Stream ticks (s) and the setpoints sent at them (one tick ahead) of a triangle (F_HZ, A_MM)."""
    ticks = stage.ticks(duration_s)
    stroke = StageStroke(0.0, 1.0, F_HZ, A_MM)
    return ticks, stroke(torch.as_tensor(ticks + 1.0 / stage.rate_hz, dtype=torch.float64)).numpy()


def emulated_response(ticks: np.ndarray, setpoints: np.ndarray, grid: np.ndarray, latency_s: float) -> np.ndarray:
    """The emulated controller's position (mm) at the times ``grid`` (s) when it receives the DPOS
    setpoints ``latency_s`` after the ticks, with SSPD and ACCE/DECE as the driver sets them;
    stepped in simulated time (no threads), so the comparison is exact."""
    ctrl = EmulatedController(moving_mass_g=MASS_G, start_mm=0.0)
    acce = accel_to_acce(ctrl.model.capability_mm_s2)
    ctrl.advance(0.0)
    for line in (f"SSPD={speed_to_sspd(XLA_5_55_1250.max_speed_mm_s)}", f"ACCE={acce}", f"DECE={acce}", "DPOS=0"):
        ctrl.handle(line, 0.0)
    events = iter(zip(ticks + latency_s, setpoints))
    due, target = next(events)
    out = []
    for t in grid:
        while due is not None and due <= t + 1e-12:
            ctrl.advance(due)
            ctrl.handle(f"DPOS={mm_to_counts(target, XLA_5_55_1250.counts_per_mm)}", due)
            due, target = next(events, (None, None))
        ctrl.advance(t)
        out.append(ctrl.model.x_mm)
    return np.array(out)


# -- the shared model -----------------------------------------------------------------------------
def test_emulator_and_env_stage_move_with_the_same_law(monkeypatch):
    calls = {"n": 0}
    law = StageDynamics.move_towards

    def counting(self, *args, **kwargs):
        calls["n"] += 1
        return law(self, *args, **kwargs)

    monkeypatch.setattr(StageDynamics, "move_towards", counting)
    ctrl = EmulatedController(moving_mass_g=MASS_G, start_mm=0.0)
    ctrl.advance(0.0), ctrl.handle("DPOS=800", 0.0), ctrl.advance(0.01)
    emulator_calls = calls["n"]
    stage = StreamedStage(2, StageDynamics(moving_mass_g=MASS_G))
    stage.follow(np.ones((2, 4)), 0.02)
    assert emulator_calls > 50 and calls["n"] - emulator_calls == round(0.02 / PHYSICS_STEP_S)
    assert ctrl.model.dynamics == stage.dynamics  # the same model: limits and moving mass


def test_stage_model_reproduces_the_emulators_response_lag_and_rounded_corners():
    stage = StreamedStage(1, StageDynamics(moving_mass_g=MASS_G))
    duration = 0.2
    ticks, setpoints = triangle_setpoints(stage, duration)
    model = stage.follow(setpoints[None], duration)[0]
    grid = stage.grid(duration)
    emulated = emulated_response(ticks, setpoints, grid, stage.latency_s)
    assert np.abs(model - emulated).max() < 2e-3  # mm: the same law on the same time steps
    ideal = StageStroke(0.0, 1.0, F_HZ, A_MM)(torch.as_tensor(grid)).numpy()
    lags = np.arange(0.0, 0.02, 1e-4)
    rms = [np.sqrt(np.mean((emulated[grid > 0.05] - np.interp(grid[grid > 0.05] - lag, grid, ideal)) ** 2)) for lag in lags]
    lag = lags[int(np.argmin(rms))]
    # setpoints one 5 ms tick ahead make up for most of the stage's own delay: 1.1 ms lag left, and
    # 0.11 mm RMS after it (it brakes into every setpoint); the corners fall 0.12-0.23 mm short
    assert 0.0 < lag < 0.004 and 0.05 < min(rms) < 0.2
    steady = emulated[grid > 0.05]
    assert 0.9 * A_MM < steady.max() < A_MM - 0.05 and -A_MM + 0.05 < steady.min() < -0.9 * A_MM
    assert np.abs(np.diff(steady)).max() / PHYSICS_STEP_S <= XLA_5_55_1250.max_speed_mm_s + 1e-6


def test_stream_needs_whole_ticks_and_a_latency_below_one_tick():
    stage = StreamedStage(1, StageDynamics())
    with pytest.raises(ConfigError, match="whole number"):
        stage.ticks(0.0123)
    with pytest.raises(ConfigError, match="latency_s"):
        StreamedStage(1, StageDynamics(), latency_s=0.01)


def test_batched_sampled_signal_broadcasts_like_batched_parameters():
    t = torch.linspace(0.0, 1.0, 5, dtype=torch.float64)
    rows = torch.stack([torch.sin(3 * t), t**2])
    batch = Sampled(t, rows)
    assert batch.batch_shape == (2,)
    times = torch.tensor([[0.1], [0.55], [2.0]], dtype=torch.float64)
    s, sd, _ = batch.evaluate(times)
    assert s.shape == (3, 2) and batch.evaluate(torch.tensor(0.3, dtype=torch.float64))[0].shape == (2,)
    for i in range(2):
        si, sdi, _ = Sampled(t, rows[i]).evaluate(times[:, 0])
        assert torch.allclose(s[:, i], si) and torch.allclose(sd[:, i], sdi)


def test_check_strokes_names_the_first_segment_that_fails():
    with pytest.raises(LimitError, match=r"segment 2 \(t = 0\.020 s, 16\.30 Hz, 2\.780 mm, triangle\): peak acceleration"):
        XLA_5_55_1250.check_strokes(np.array([0.0, 0.02]), np.array([5.0, F_HZ]), np.array([1.0, A_MM]), moving_mass_g=400.0)


# -- the env's stage actuator ---------------------------------------------------------------------
def test_stage_actuator_gives_the_walker_the_stroke_the_stage_model_makes():
    from envs.vector import WalkerCore

    cores = {act: WalkerCore(2, actuator=act) for act in ("ideal", "stage")}
    grid = torch.as_tensor(StreamedStage.grid(0.02))
    reference = StreamedStage(2, StageDynamics(moving_mass_g=MASS_G))
    seen = {}
    for act, core in cores.items():
        core.reset(np.arange(2), [3, 4])
        strokes = []
        for _ in range(3):
            core.step(np.array([[0.2, 0.9], [-0.4, 0.5]], dtype=np.float32))
            strokes.append([x.numpy() for x in core.batch.strokes(grid)])
        seen[act] = strokes
    for commanded, applied in seen["ideal"]:
        assert np.array_equal(commanded, applied)
    for (c_ideal, _), (commanded, applied) in zip(seen["ideal"], seen["stage"]):
        assert np.allclose(c_ideal, commanded, atol=1e-5)  # the same commanded stroke
        ahead = reference.ticks(0.02) + 1.0 / reference.rate_hz
        expected = reference.follow(np.stack([np.interp(ahead, grid.numpy(), row) for row in commanded]), 0.02)
        assert np.allclose(applied, expected, atol=1e-4)  # float32 strut signal
        assert np.abs(applied - commanded).max() > 0.1  # mm: the stage lags the commanded stroke
    obs = cores["stage"].batch.observe().numpy()
    assert np.allclose(obs[:, 4] * 3.0, cores["stage"].batch.stage.x_mm, atol=1e-5)  # the observed stroke is the stage's


def test_stage_actuator_is_checked():
    from envs.walker import WalkerEnv

    with pytest.raises(ConfigError, match="actuator must be one of"):
        WalkerEnv(actuator="piezo")
    with pytest.raises(ConfigError, match="needs model 'full'"):
        WalkerEnv(model="map", actuator="stage")


# -- replay-policy and log compare ----------------------------------------------------------------
@pytest.fixture(scope="module")
def short_rollout():
    """The shipped policy's first 0.2 s (seed 1000), rolled out once for the module."""
    from training.policy import load_policy, rollout

    policy = load_policy(CHECKPOINT)
    return rollout(lambda obs: policy.model.predict(obs, deterministic=True)[0], policy.env_opts, 1000, 0.2)


@pytest.fixture
def cached_rollout(monkeypatch, short_rollout):
    import training.policy

    monkeypatch.setattr(training.policy, "rollout", lambda *args, **kwargs: short_rollout)
    return short_rollout


def schemas(path: Path) -> dict[str, tuple[str, str, dict]]:
    """topic -> (message encoding, schema encoding, schema) read with the plain mcap reader."""
    with open(path, "rb") as fh:
        summary = make_reader(fh).get_summary()
    return {ch.topic: (ch.message_encoding, summary.schemas[ch.schema_id].encoding, json.loads(summary.schemas[ch.schema_id].data))
            for ch in summary.channels.values()}


def dry_run(log: Path, capsys) -> None:
    """``replay-policy --dry-run`` of the cached 0.2 s rollout into ``log``. The replay runs in real
    time against the emulator's thread: on an overloaded host (load 9 on 2 cores seen) a query can
    miss its 0.5 s answer window, a stage error (exit 1); such a run is retried twice."""
    codes = []
    for _ in range(3):
        codes.append(cli.main(["replay-policy", str(CHECKPOINT), "--dry-run", "--log", str(log), "--duration", "0.2", "--force"]))
        if codes[-1] != 1:
            break
        print(capsys.readouterr().err)
    assert codes[-1] == 0, codes


def test_replay_policy_dry_run_logs_the_whole_experiment(tmp_path, cached_rollout, capsys):
    log = tmp_path / "policy.mcap"
    dry_run(log, capsys)
    out = capsys.readouterr().out
    assert "simulated forward velocity" in out and "log compare" in out
    found = schemas(log)
    assert set(found) == set(TOPICS) | set(POLICY_TOPICS)
    for topic, (message_encoding, schema_encoding, schema) in found.items():
        assert (message_encoding, schema_encoding) == ("json", "jsonschema")
        assert schema == {**TOPICS, **POLICY_TOPICS}[topic]
    for topic in POLICY_TOPICS:  # units on every number of the new topics
        numbers = {k: v for k, v in found[topic][2]["properties"].items() if v.get("type") == "number" and k != "t_s"}
        assert all("unit" in v and f"({v['unit']})" in v["description"] for v in numbers.values()), topic
    contents = read_log(log)
    meta = contents.messages["/policy/metadata"][0]
    assert meta["sha256"] == __import__("hashlib").sha256((CHECKPOINT / "model.zip").read_bytes()).hexdigest()
    assert (meta["env_id"], meta["env_version"], meta["seed"]) == ("metarobo/Walker-v0", 0, 1000)
    assert len(contents.messages["/policy/action"]) == 10 and len(contents.messages["/sim/body"]) == 11
    start = next(r["t_s"] for r in contents.messages["/replay/action"] if r["action"] == "start")
    t_pred, _ = contents.series(SIM_STAGE, "position_mm")
    assert t_pred[0] == pytest.approx(start) and t_pred[-1] == pytest.approx(start + 0.2)
    assert len(contents.messages[MEASURED]) > 20
    assert cli.main(["replay-policy", str(CHECKPOINT), "--dry-run", "--log", str(log), "--duration", "0.2"]) == 2
    assert "already exists; use --force" in capsys.readouterr().err


def test_replay_policy_on_a_pty_stays_within_limits_and_stops(tmp_path, cached_rollout):
    with PtyEmulator(EmulatedController(moving_mass_g=MASS_G)) as emulator:
        code = cli.main(["replay-policy", str(CHECKPOINT), "--port", emulator.port, "--log", str(tmp_path / "pty.mcap"), "--duration", "0.2"])
        deadline = time.monotonic() + 2.0  # the emulator's thread takes in the last lines (later on a loaded host)
        while emulator.controller.received[-1][1] != "INFO=0" and time.monotonic() < deadline:
            time.sleep(0.01)
        lines = [line for _, line in emulator.controller.received]
    assert code == 0
    assert lines[-2:] == ["STOP=0", "INFO=0"]
    sspd = {int(parse_line(line)[1]) for line in lines if line.startswith("SSPD=")}
    assert sspd <= {speed_to_sspd(XLA_5_55_1250.max_speed_mm_s), speed_to_sspd(20.0)}  # streaming and index speeds
    dpos = [int(parse_line(line)[1]) / XLA_5_55_1250.counts_per_mm for line in lines if line.startswith("DPOS=")]
    assert len(dpos) > 20 and max(map(abs, dpos)) <= cached_rollout.amplitude_mm.max() + 1e-3
    t_s, x_mm = load_actuation(tmp_path / "pty.mcap")
    assert t_s.size > 20 and np.ptp(x_mm) > 1.0


def test_replay_policy_refuses_a_stroke_beyond_the_limits_before_the_port_opens(tmp_path, cached_rollout, capsys):
    with PtyEmulator() as emulator:
        argv = ["replay-policy", str(CHECKPOINT), "--port", emulator.port, "--log", str(tmp_path / "heavy.mcap"), "--duration", "0.2",
                "--moving-mass-g", "400"]
        assert cli.main(argv) == 2
        time.sleep(0.02)
        assert emulator.controller.received == []
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("metarobo replay-policy: error: segment ")
    assert "exceeds the stage's" in err and "5 N / 400 g" in err
    assert not (tmp_path / "heavy.mcap").exists()
    capsys.readouterr()
    assert cli.main(["replay-policy", str(CHECKPOINT), "--log", str(tmp_path / "x.mcap")]) == 2
    assert "error: neither --port nor --dry-run was given" in capsys.readouterr().err
    assert cli.main(["replay-policy", str(CHECKPOINT), "--log", str(tmp_path / "x.mcap"), "--dry-run", "--port", "/dev/null"]) == 2
    assert "error: both --port and --dry-run were given" in capsys.readouterr().err


def test_log_compare_resimulates_the_logged_stroke(tmp_path, cached_rollout, capsys, monkeypatch):
    import training.policy

    log = tmp_path / "cmp.mcap"
    dry_run(log, capsys)
    capsys.readouterr()
    seen = []
    real = training.policy.Rollout  # the re-simulations go through rollout() with a prescribed stroke

    def recording(act, env_opts, seed, duration_s, prescribed=None):
        seen.append((seed, duration_s, prescribed is not None))
        actions = [act(None) for _ in range(10)]
        return real(np.arange(11) * 0.02, np.array(actions), np.zeros(10), np.zeros(10), np.linspace(0, 2.0, 11), np.zeros(11),
                    np.zeros(11), np.zeros(2), np.zeros(2), np.zeros(2))

    monkeypatch.setattr(training.policy, "rollout", recording)
    monkeypatch.setattr(training.policy, "constant_sweep", lambda grid, opts, seed, n_seeds, bar: {
        "actions": np.zeros((4, 2), np.float32), "frequency_hz": np.full(4, 12.0), "amplitude_mm": np.full(4, 1.0),
        "velocity_mm_s": np.array([1.0, 3.0, 2.0, 9.0]), "fell": np.array([False, False, False, True])})
    monkeypatch.setattr(training.policy, "_episode_velocities", lambda act, n, opts, seed: (np.array([2.5]), None, None, None))
    assert cli.main(["log", "compare", str(log), "--grid", "2", "--json", "--quiet"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert seen == [(1000, 0.2, True), (1000, 0.2, False)]  # the measured stroke, then the stage model
    assert result["policy_measured_stroke_mm_s"] == pytest.approx(10.0)
    assert result["constant_stage_stroke_mm_s"] == 3.0 and result["constant_ideal_mm_s"] == 2.5  # the fallen one is no baseline
    assert result["policy_simulated_mm_s"] == pytest.approx(cached_rollout.velocity_mm_s)


def test_log_compare_refuses_a_log_without_a_policy(tmp_path, capsys):
    from metarobo.hardware.mcaplog import RunLog

    with RunLog(tmp_path / "plain.mcap") as log:
        log.action(0.0, "start")
    assert cli.main(["log", "compare", str(tmp_path / "plain.mcap")]) == 2
    assert "needs a `metarobo replay-policy` log" in capsys.readouterr().err


def test_log_compare_of_a_dry_run_end_to_end(tmp_path, cached_rollout, capsys):
    """The whole loop, re-simulations and a 2 x 2 sweep included, on the 0.2 s dry run (7 s)."""
    log = tmp_path / "e2e.mcap"
    dry_run(log, capsys)
    capsys.readouterr()
    assert cli.main(["log", "compare", str(log), "--grid", "2", "--quiet"]) == 0
    out = capsys.readouterr().out
    assert "logged measured stroke" in out and "best constant" in out and "% of the simulated velocity" in out
