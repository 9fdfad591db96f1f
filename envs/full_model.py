"""The env's full model: every sub-env is the walker on the floor (metarobo.walker.floor_scene: 11 x 5
blocks, hinges, contact, ground damping, gravity, penalty floor, regularised friction, free strut),
all of them advanced over each control period in one batched native Verlet run
(metarobo.native.verlet, ``csrc/strut.h``, ``csrc/floor.h``; the torch path where the native library is unavailable).

The commanded stroke follows the stage's own motion (:class:`metarobo.signals.StageStroke`): at each
control period the commanded (f, A) take effect from the stroke's current position and direction, so
the strut length stays continuous when a policy changes the actuation mid-stroke. With
``actuator="ideal"`` (default) the strut makes that stroke exactly, turning in zero time; with
``actuator="stage"`` it makes what the Xeryon makes of it when ``metarobo replay-policy`` streams it
(:class:`metarobo.hardware.stage.StreamedStage`, the emulator's motion law: setpoints one 5 ms tick
ahead, acceleration-limited for the moving mass, braking into every setpoint), sampled every 0.1 ms
(:class:`metarobo.signals.Sampled`, one row per walker). A walker starts each
episode from the design settled on the floor with the actuator idle at mid-stroke, given a small
horizontal push as it is put down; its seed draws the first direction of travel and the push.

:class:`FullWalkerBatch` is a model of :class:`envs.task.WalkerTask` (which holds the observation,
reward and termination), as the gait map's :class:`envs.map_model.WalkerBatch`, so the envs take
either model.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import torch

from envs.task import Measurement, WalkerSettings, WalkerTask
from metarobo.config import SIMULATION_DEFAULTS
from metarobo.errors import ConfigError
from metarobo.hardware.stage import StageDynamics, StreamedStage
from metarobo.integrate import DIVERGENCE_BOUND, integrate
from metarobo.native import verlet as native
from metarobo.options import Solver
from metarobo.scene import Scene
from metarobo.signals import Sampled, StageStroke
from metarobo.system import System
from metarobo.walker import (
    STAND_TILT_LIMIT_RAD,
    body_state,
    check_stands,
    floor_scene,
)

__all__ = ["PUSH_MM_S", "SETTLE_S", "FullWalkerBatch"]

#: the floor model's step and dtype (the walker configs' settings)
_FLOOR = SIMULATION_DEFAULTS["walker_floor"]
#: seconds the design settles on the floor (actuator idle) before the first episode
SETTLE_S = 0.3
#: largest horizontal body velocity (mm/s) of the placement push a walker gets at reset
PUSH_MM_S = 5.0


class FullWalkerBatch(WalkerTask):
    """B walkers of the full floor model (float32 by default, Verlet at ``cfl``), batched.

    Args:
        scene: the walker scene (design, effects, strut) as loaded from its config.
        settings: the env's :class:`envs.task.WalkerSettings`.
        n: number of walkers.
        floor: floor parameters over the config's (metarobo.walker.floor_scene).
        cfl: dt * omega_max of the Verlet steps (1.0: the walker configs' setting).
    """

    def __init__(self, scene: Scene, settings: WalkerSettings, n: int, floor: dict | None = None, cfl: float = _FLOOR.cfl,
                 dtype: torch.dtype = _FLOOR.torch_dtype) -> None:
        super().__init__(settings, n)
        check_stands(scene, floor)  # a design that falls over at rest is refused by name
        fs = floor_scene(scene, floor)
        if len(fs.struts) != 1:
            raise ConfigError(f"the walker needs exactly one strut (the body-mounted actuator), got {len(fs.struts)}")
        zeros = torch.zeros(n, dtype=dtype)
        T = settings.control_period_s
        #: the commanded stroke of the current control period
        self.stroke = StageStroke(zeros.clone(), zeros + 1, zeros + 10.0, zeros + settings.amplitude_min_mm)
        #: the stage's response to it (actuator "stage"), else None
        self.stage = StreamedStage(n, StageDynamics(moving_mass_g=settings.moving_mass_g)) if settings.actuator == "stage" else None
        if self.stage is None:
            signal: StageStroke | Sampled = self.stroke
        else:
            self.stage.ticks(T)  # refuses a control period that is not a whole number of stream ticks
            grid = self.stage.grid(T)
            signal = Sampled(grid, np.zeros((n, grid.size)))
        self.scene = fs.replace(struts=(dataclasses.replace(fs.struts[0], signal=signal),))
        self.system = System(self.scene, dtype=dtype)
        #: the stroke the strut makes (the system's own copy of the signal, updated in place)
        self.applied = self.system.dofs.signals[self.system.dofs.s_sig[0]]
        self.prescribed: tuple[np.ndarray, np.ndarray] | None = None  # see prescribe()
        self.dt = cfl / self.system.omega_max()
        self.n_sub = max(1, math.ceil(T / self.dt))
        self.t_out = torch.tensor([0.0, T], dtype=dtype)
        self.hs = torch.tensor([T / self.n_sub], dtype=torch.float64)
        self.foot_block = fs.endeffector
        if self.foot_block is None:
            raise ConfigError("the walker config needs an endeffector (the foot block)")
        self.z_rest, self.p_rest = self._settle(dtype)
        self.z = self.z_rest.expand(n, -1).clone()
        self.p = self.p_rest.expand(n, -1).clone()
        body_rest, _, foot_rest = self._body(self.z, self.p)
        self.body_rest, self.foot_rest = body_rest[0], foot_rest[0]
        self.y = torch.zeros(n)  # body height from its settled rest (mm)
        self.v = torch.zeros(n)
        self.tilt = torch.zeros(n)
        self.foot = torch.zeros(n, 2)
        self.s_pos, self.s_dir = zeros.clone(), zeros + 1  # stroke position (mm) and direction

    # --- the model
    def _settle(self, dtype) -> tuple[torch.Tensor, torch.Tensor]:
        """(z, p) (1, nz) of the design after SETTLE_S on the floor with the actuator idle."""
        idle = StageStroke(0.0, 1.0, 10.0, 0.0)
        sc = self.scene.replace(struts=(dataclasses.replace(self.scene.struts[0], signal=idle),))
        system = System(sc, dtype=dtype)
        z0 = torch.zeros(1, system.dofs.n_z, dtype=dtype)
        t_out = torch.tensor([0.0, SETTLE_S], dtype=dtype)
        res = integrate(system, z0, torch.zeros_like(z0), t_out, Solver(dt=self.dt), powers=False)
        return res.z[-1], res.p[-1]

    def _body(self, z: torch.Tensor, p: torch.Tensor):
        """Body position (B, 2) mm, tilt (rad) and foot displacement relative to the body (B, 2) mm."""
        t = self.t_out[-1]
        ex = self.system.state_at(t, z, p)
        pos, tilt = body_state(self.scene, ex.q)
        return pos, tilt, ex.q[:, self.foot_block, :2] - pos

    def _run(self) -> tuple[torch.Tensor, torch.Tensor]:
        """One control period from (z, p) under the stroke's current segment: the end state, with
        walkers whose state went non-finite left NaN (the others are unaffected)."""
        system = self.system
        with torch.no_grad():
            if native.applies(system, "verlet", False):
                zs, ps, _, _ = native.run(system, self.z, self.p, self.t_out, [self.n_sub], self.hs, DIVERGENCE_BOUND)
            else:  # no native library: the torch path (slow; raises on a non-finite state)
                res = integrate(system, self.z, self.p, self.t_out, Solver(dt=float(self.hs[0])), powers=False)
                zs, ps = res.z, res.p
        return zs[-1], ps[-1]

    # --- the drive
    def phase(self) -> torch.Tensor:
        """Drive phase (rad) of the stroke: position s = A tri(phase), rising for phase in
        (-pi/2, pi/2), as :class:`metarobo.signals.Triangle`."""
        r = (self.s_pos.to(self.amp_mm) / self.amp_mm.clamp_min(1e-9)).clamp(-1, 1)
        return torch.where(self.s_dir > 0, 0.5 * math.pi * r, math.pi - 0.5 * math.pi * r)

    # --- the model
    def _reset_model(self, idx: torch.Tensor, phase: torch.Tensor) -> None:
        """Walkers ``idx`` to the settled design with the actuator at mid-stroke: its first
        direction of travel is up for a drawn ``phase`` (rad, uniform in [0, 2 pi)) below pi, else
        down, and the body starts with the horizontal velocity PUSH_MM_S cos(phase) (mm/s)."""
        self.z[idx], self.p[idx] = self.z_rest.to(self.z), self.p_rest.to(self.p)
        dofs = self.system.dofs
        push = PUSH_MM_S * torch.cos(phase).to(self.p)
        self.p[idx, dofs.s_off[0]] += dofs.s_M[:, 0].to(self.p) * push  # the free strut's centre, x
        self.s_pos[idx] = 0.0
        self.s_dir[idx] = torch.where(torch.remainder(phase, 2 * math.pi) < math.pi, 1.0, -1.0).to(self.s_dir)
        self.v[idx], self.tilt[idx], self.y[idx] = 0.0, 0.0, 0.0
        self.foot[idx] = 0.0
        if self.stage is not None:
            self.stage.reset(idx.numpy())

    def measure(self) -> Measurement:
        """Velocity: the mean over the last control period; tilt and foot at its end; phase of the
        commanded stroke; the stroke the strut makes (actuator "stage": the stage's position)."""
        stroke = self.s_pos.float() if self.stage is None else torch.from_numpy(self.stage.x_mm).float()
        return Measurement(self.v, self.tilt, self.phase(), stroke, self.foot)

    def strokes(self, t_s: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The commanded stroke and the stroke the strut made (mm, each (B, M)) during the last
        control period, at the times ``t_s`` (M,) s from its start (the same with actuator "ideal")."""
        t = t_s.to(self.t_out).unsqueeze(-1)
        return self.stroke.evaluate(t)[0].T, self.applied.evaluate(t)[0].T

    def prescribe(self, t_s: np.ndarray, stroke_mm: np.ndarray) -> None:
        """Drive every strut with the stroke ``stroke_mm`` (mm) sampled at ``t_s`` (s from the
        episode's start; held at its ends) instead of the stage model, e.g. a run log's measured
        stroke (``metarobo log compare``); the actions still set the commanded stroke and the
        observation. Actuator "stage" only (its strut is sampled)."""
        if self.stage is None:
            raise ConfigError("a prescribed stroke needs actuator 'stage' (the sampled strut)")
        self.prescribed = (np.asarray(t_s, float), np.asarray(stroke_mm, float))

    def _follow_stage(self) -> None:
        """Actuator "stage": the stroke of the coming control period into the strut's sampled
        signal: the stages under the commanded stroke streamed one tick ahead, or the prescribed
        stroke."""
        T = self.s.control_period_s
        if self.prescribed is not None:
            t = self.steps.double().numpy()[:, None] * T + self.stage.grid(T)
            positions = np.interp(t.ravel(), *self.prescribed).reshape(t.shape)
            self.stage.x_mm = positions[:, -1].copy()
        else:
            ahead = torch.as_tensor(self.stage.ticks(T) + 1.0 / self.stage.rate_hz, dtype=self.t_out.dtype).unsqueeze(-1)
            positions = self.stage.follow(self.stroke.evaluate(ahead)[0].T.double().numpy(), T)
        self.applied.positions_mm.copy_(torch.from_numpy(positions))

    def _advance(self) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Simulate one control period for all walkers; fallen: tilted past STAND_TILT_LIMIT_RAD."""
        st = self.stroke
        st.start_mm.copy_(self.s_pos)
        st.direction.copy_(self.s_dir)
        st.frequency_hz.copy_(self.f_hz)
        st.amplitude_mm.copy_(self.amp_mm)
        if self.stage is not None:
            self._follow_stage()
        x_start = self.x.clone()
        self.z, self.p = self._run()
        self.s_pos, self.s_dir = (v.clone() for v in st.end_state(self.t_out[-1]))
        body, tilt, foot = self._body(self.z, self.p)
        self.x, self.y = ((body - self.body_rest).float()).unbind(-1)
        self.v = (self.x - x_start) / self.s.control_period_s
        self.tilt = tilt.float()
        self.foot = (foot - self.foot_rest).float()
        ok = torch.isfinite(self.z).all(-1) & torch.isfinite(self.p).all(-1)
        return self.v, self.tilt.abs() > STAND_TILT_LIMIT_RAD, ok
