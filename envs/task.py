"""The walker task, written once over interchangeable models of the walker's dynamics.

The task is what the env means, whatever model moves the walker: the action -> (f, A) mapping
inside the stage's envelope (:meth:`WalkerSettings.actuation`), the observation, the reward, the
termination and the truncation (see :mod:`envs.walker` for their definitions). A model
(:class:`WalkerTask` subclass) only advances the walkers one control period under the current
actuation and reports what a user could measure on the robot (:class:`Measurement`):

* :class:`envs.map_model.WalkerBatch`: the gait-map reduced model;
* :class:`envs.full_model.FullWalkerBatch`: the full floor model simulated every control period.

Both keep the batch state ``x`` (body displacement, mm), ``f_hz``, ``u``, ``amp_mm`` (the current
actuation), ``a_prev`` (the previous action) and ``steps`` (control periods since reset), so the
single and vector envs take either.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import gymnasium as gym
import numpy as np
import torch

from metarobo.errors import ConfigError
from metarobo.walker import amplitude_limit_mm

__all__ = ["ACTUATORS", "OBS_BOUND", "OBS_DIM", "Measurement", "WalkerSettings", "WalkerTask", "clip_actions", "make_spaces"]

OBS_DIM = 9
#: observations are clipped to +-OBS_BOUND (a walker 1000 units out has long been terminated)
OBS_BOUND = 1000.0
#: the actuator between the commanded stroke and the walker: "ideal" applies the commanded stroke
#: itself (turns in zero time); "stage" applies what the Xeryon makes of it when it is streamed
#: (metarobo.hardware.stage.StreamedStage: the emulator's motion law, its lag and rounded corners)
ACTUATORS = ("ideal", "stage")


@dataclass(frozen=True)
class WalkerSettings:
    """Env parameters: control period (s), episode length (s), forward direction (-1 left, +1
    right; None: the design's own, its config's ``velocity.forward``, filled in by
    :func:`envs.walker.make_batch`), reward weights (mm/s), action ranges (Hz, mm), the stage's
    moving mass (g) and the actuator (one of :data:`ACTUATORS`)."""

    control_period_s: float = 0.02
    episode_time_s: float = 5.0
    forward: float | None = None
    smoothness_penalty: float = 1.0
    fall_penalty: float = 100.0
    frequency_range_hz: tuple[float, float] = (6.0, 30.0)
    amplitude_min_mm: float = 0.2
    amplitude_cap_mm: float = 3.0
    moving_mass_g: float = 40.0
    actuator: str = "ideal"

    def __post_init__(self) -> None:
        if self.actuator not in ACTUATORS:
            raise ConfigError(f"actuator must be one of {ACTUATORS}, got {self.actuator!r}")
        if not self.control_period_s > 0:
            raise ConfigError(f"control_period_s must be positive, got {self.control_period_s}")
        if not self.episode_time_s >= self.control_period_s:
            raise ConfigError(f"episode_time_s ({self.episode_time_s}) must cover at least one control period ({self.control_period_s})")
        if self.forward not in (-1.0, 1.0, None):
            raise ConfigError(f"forward must be -1 (walk left) or +1 (walk right), got {self.forward}")
        lo, hi = self.frequency_range_hz
        if not 0 < lo < hi:
            raise ConfigError(f"frequency_range_hz must be 0 < low < high, got {self.frequency_range_hz}")

    @property
    def max_steps(self) -> int:
        return round(self.episode_time_s / self.control_period_s)

    def actuation(self, a: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Frequency f (Hz), amplitude fraction u and amplitude A (mm) of actions ``a`` (B, 2) in
        [-1, 1]: f over ``frequency_range_hz``, A = A_min + u (A_lim(f) - A_min) inside the stage's
        envelope for the moving mass."""
        lo, hi = self.frequency_range_hz
        f = lo + 0.5 * (a[:, 0] + 1) * (hi - lo)
        u = 0.5 * (a[:, 1] + 1)
        a_lim = amplitude_limit_mm(f, self.moving_mass_g, self.amplitude_cap_mm)
        return f, u, self.amplitude_min_mm + u * (a_lim - self.amplitude_min_mm)


@dataclass
class Measurement:
    """What a model reports of B walkers for the observation: body velocity along +x (mm/s), body
    tilt (rad), drive phase (rad), actuator stroke (mm) and the foot's displacement from its rest
    offset relative to the body ``(B, 2)`` mm."""

    velocity_mm_s: torch.Tensor
    tilt_rad: torch.Tensor
    phase_rad: torch.Tensor
    stroke_mm: torch.Tensor
    foot_mm: torch.Tensor


class WalkerTask:
    """B walkers under one task; a subclass is the model and implements :meth:`_reset_model`,
    :meth:`_advance` and :meth:`measure`."""

    def __init__(self, settings: WalkerSettings, n: int) -> None:
        if settings.forward is None:
            raise ConfigError("WalkerSettings.forward is None: give -1 or +1, or build the batch with envs.walker.make_batch (the design's direction)")
        self.s, self.n = settings, n
        self.forward: float = settings.forward
        self.x = torch.zeros(n)
        self.a_prev = torch.zeros(n, 2)
        self.steps = torch.zeros(n, dtype=torch.int64)
        self.f_hz, self.amp_mm, self.u = torch.zeros(n), torch.zeros(n), torch.zeros(n)

    # --- the model's part
    def _reset_model(self, idx: torch.Tensor, phase: torch.Tensor) -> None:
        """Put walkers ``idx`` at rest with drive phase ``phase`` (rad) under the current actuation."""
        raise NotImplementedError

    def _advance(self) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Advance all walkers one control period under the current actuation (``f_hz``, ``u``,
        ``amp_mm``), updating ``x``; return (mean body velocity along +x over the period (B,) mm/s,
        fallen (B,) by the model's criterion, finite (B,): the state is still finite)."""
        raise NotImplementedError

    def measure(self) -> Measurement:
        """The walkers' measured quantities now."""
        raise NotImplementedError

    # --- the task
    def _actuation(self, a: torch.Tensor) -> None:
        self.f_hz, self.u, self.amp_mm = self.s.actuation(a)

    def reset(self, idx: torch.Tensor, phase: torch.Tensor, action: torch.Tensor) -> None:
        """Reset walkers ``idx`` at rest with drive phase ``phase`` (rad) and previous action
        ``action`` (what the first step's smoothness penalty compares with; it also sets the
        actuation until the first step)."""
        self.x[idx], self.steps[idx] = 0.0, 0
        self.a_prev[idx] = action
        self._actuation(self.a_prev.clone())
        self._reset_model(idx, phase)

    def observe(self) -> torch.Tensor:
        """Observations ``(B, OBS_DIM)`` (float32, finite, within +-OBS_BOUND)."""
        m = self.measure()
        ph = m.phase_rad
        obs = torch.stack([
            self.forward * m.velocity_mm_s / 10.0, m.tilt_rad / 0.01, torch.sin(ph), torch.cos(ph), m.stroke_mm / self.s.amplitude_cap_mm,
            self.a_prev[:, 0], self.a_prev[:, 1], m.foot_mm[:, 0], m.foot_mm[:, 1],
        ], -1)
        return torch.nan_to_num(obs, nan=0.0).clamp(-OBS_BOUND, OBS_BOUND)

    def step(self, a: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """Advance all walkers one control period under actions ``a`` (B, 2) in [-1, 1]; return
        (reward (B,), forward velocity mm/s (B,), terminated (B,), truncated (B,)). Terminated:
        fallen, or the state went non-finite (then the forward velocity counts 0)."""
        self._actuation(a)
        v_mean, fallen, ok = self._advance()
        self.steps += 1
        fwd = self.forward * v_mean
        fwd = torch.where(ok, fwd, torch.zeros_like(fwd))
        terminated = fallen | ~ok
        reward = fwd - self.s.smoothness_penalty * ((a - self.a_prev) ** 2).sum(-1) - self.s.fall_penalty * terminated.float()
        self.a_prev = a.clone()
        return reward, fwd, terminated, self.steps >= self.s.max_steps


def triangle(phase: torch.Tensor) -> torch.Tensor:
    """The unit triangle wave of the drive at ``phase`` (rad): 0 at phase 0, rising to 1 at pi/2."""
    return 1 - 4 * torch.abs(torch.remainder(phase / (2 * math.pi) + 0.25, 1.0) - 0.5)


def clip_actions(actions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Clip actions to [-1, 1] (non-finite entries become 0); return them (float32) and the number
    of entries changed per row."""
    a = np.asarray(actions, dtype=np.float64)
    bad = ~np.isfinite(a)
    clipped = np.clip(np.where(bad, 0.0, a), -1.0, 1.0)
    changed = (bad | (clipped != a)).reshape(a.shape[0] if a.ndim > 1 else 1, -1).sum(-1)
    return clipped.astype(np.float32), changed


def make_spaces() -> tuple[gym.spaces.Box, gym.spaces.Box]:
    """(observation space, action space) of one walker."""
    return (gym.spaces.Box(-OBS_BOUND, OBS_BOUND, (OBS_DIM,), np.float32), gym.spaces.Box(-1.0, 1.0, (2,), np.float32))
