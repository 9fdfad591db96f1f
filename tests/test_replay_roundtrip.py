"""Round trip of a constant triangle schedule: replay through the emulated Xeryon controller ->
MCAP log -> ``load_actuation`` -> sampled strut signal -> simulation, compared with the simulation
driven by the ideal triangle wave (the thesis's "simulation with experiment signal" vs "perfect
simulation", SI Fig. 18)."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
import torch

from metarobo.actuation import Strut
from metarobo.effects import GroundDamping, Hinges
from metarobo.geometry import rotating_squares
from metarobo.hardware import load_actuation
from metarobo.hardware.emulator import EmulatedController, LoopbackEmulator
from metarobo.hardware.replay import Schedule, run_replay
from metarobo.options import Checks, SaveAt, Solver
from metarobo.scene import Scene, load_config, scene_from_config
from metarobo.signals import Sampled, Triangle
from metarobo.simulate import simulate

ROOT = Path(__file__).resolve().parents[1]
MOVING_MASS_G = 10.0  # actuator moving parts (the walker config carries 5 g per metamaterial, two metamaterials)
#: a log whose encoder samples (every 5 ms) are further apart than this shows a stalled host
MAX_SAMPLE_GAP_S = 0.025


def stage_lag_s(t_s: np.ndarray, x_mm: np.ndarray, signal: Triangle, max_lag_s: float = 0.03) -> tuple[float, float]:
    """Delay (s) of the logged position behind the reference that minimises their RMS difference
    (0.1 ms grid), and that RMS (mm): the alignment uses the actuation alone, never the foot path."""
    lags = np.arange(0.0, max_lag_s, 1e-4)
    rms = [float(np.sqrt(np.mean((x_mm - signal(torch.as_tensor(t_s - lag)).numpy()) ** 2))) for lag in lags]
    best = int(np.argmin(rms))
    return float(lags[best]), rms[best]


def roundtrip(
    scene: Scene, frequency_hz: float, amplitude_mm: float, n_periods: float, log: Path, cfl: float = 0.5, poll_ms: int = 5
) -> dict:
    """Replay (f, A) as a triangle schedule on the emulator, drive the scene's strut with the
    logged positions (shifted by the stage lag) and with the ideal triangle; return the figures."""
    duration = n_periods / frequency_hz
    schedule = Schedule.constant(frequency_hz, amplitude_mm, duration, MOVING_MASS_G, "triangle")
    gaps = []
    for attempt in range(3):  # the replay runs in real time: a host busy elsewhere stalls its threads
        with LoopbackEmulator(EmulatedController(moving_mass_g=MOVING_MASS_G)) as emulator:
            run_replay(schedule, emulator.serial, log, force=True, poll_ms=poll_ms)
        t_s, x_mm = load_actuation(log)
        gaps.append(float(np.diff(t_s).max()))
        if gaps[-1] <= MAX_SAMPLE_GAP_S:
            break
    else:
        pytest.fail(f"every replay stalled: largest encoder-sample gaps {[round(1e3 * g, 1) for g in gaps]} ms")
    ideal = Triangle(frequency_hz, amplitude_mm)
    lag, act_rms = stage_lag_s(t_s, x_mm, ideal)
    t_out = torch.linspace(0.0, duration, int(40 * n_periods) + 1, dtype=torch.float64)

    energy_errors = []

    def foot(signal) -> np.ndarray:
        # a piecewise-linear signal's velocity jumps at every sample: the energy balance books no
        # work for those impulses, so it is reported, not enforced
        sc = scene.replace(struts=(dataclasses.replace(scene.struts[0], signal=signal),))
        traj = simulate(sc, duration, saveat=SaveAt(t_out=t_out), solver=Solver(cfl=cfl), checks=Checks(max_energy_error=None))
        energy_errors.append(traj.diagnostics["energy_balance_rel_error"])
        return traj.endeffector_path()[0].numpy()

    ideal_path = foot(ideal)
    aligned = foot(Sampled(t_s - lag, x_mm))
    # the ideal wave seen only at the log's sample times: what 200 Hz sampling alone costs
    sampled_ideal = foot(Sampled(t_s - lag, ideal(torch.as_tensor(t_s - lag)).numpy()))
    rms = lambda a: float(np.sqrt(np.mean(np.sum(a**2, -1))))
    return {
        "lag_ms": 1e3 * lag, "actuation_rms_mm": act_rms, "foot_rms_mm": rms(aligned - ideal_path),
        "sampling_only_foot_rms_mm": rms(sampled_ideal - ideal_path),
        "foot_range_mm": np.ptp(ideal_path, axis=0).tolist(), "n_log_samples": int(t_s.size),
        "log_dt_ms": 1e3 * float(np.median(np.diff(t_s))), "replay_attempts": len(gaps), "max_gap_ms": 1e3 * gaps[-1],
        "energy_balance_rel_error": energy_errors,
    }


def test_small_strut_scene_roundtrip(tmp_path):
    """A 5 x 3 scene with a strut (pinned midpoint) at the walker's (15.35 Hz, 2 mm), 1.5 periods
    at cfl 1.5 (Verlet is stable below 2) to stay fast.
    The replay runs in real time, so both the log's sample spacing (5 ms on an idle host, 9 ms
    median seen on an overloaded one) and the stage's turns (late targets when the host stalls)
    depend on the host: the default suite holds the sampling alone to 0.3 mm and the whole round
    trip to 0.6 mm (the figures are printed); the walker test below holds the issue's 0.2 mm."""
    design = rotating_squares(5, 3, 15.0)
    strut = Strut(2, 12, Triangle(15.35, 2.0), pinned_midpoint=True, actuator_mass=5e-6)
    scene = Scene(design, (Hinges(), GroundDamping()), struts=(strut,), endeffector=4)
    res = roundtrip(scene, 15.35, 2.0, 1.5, tmp_path / "small.mcap", cfl=1.5)
    print(f"small strut scene round trip: {res}")
    assert max(res["foot_range_mm"]) > 0.5  # the foot really moves
    assert 0.0 < res["lag_ms"] < 20.0
    assert res["sampling_only_foot_rms_mm"] < 0.3
    assert res["foot_rms_mm"] < 0.6


@pytest.mark.slow
def test_walker_best_constant_schedule_roundtrip_within_0p2_mm(tmp_path):
    """experiments/walker.yaml (its solver step and number of periods) driven by a constant
    schedule replayed through the emulated stage (5 ms encoder stream)."""
    cfg = load_config(ROOT / "experiments" / "walker.yaml")
    scene = scene_from_config(cfg)
    n_periods = float(cfg["simulation"]["n_periods"])
    # the best constant schedule found by `metarobo eval-policy` (checkpoints/walker_ppo/MODEL_CARD.md)
    res = roundtrip(scene, 24.0, 0.778, n_periods, tmp_path / "walker.mcap", cfl=float(cfg["simulation"]["cfl"]))
    print(f"walker round trip: {res}")
    assert res["foot_rms_mm"] < 0.2
