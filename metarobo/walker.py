"""The walking robot on a floor (issue 5): floor scenes, body state, and the mean forward velocity
as a differentiable objective for design optimisation.

Model: one of the two identical metamaterials in the plane, upright, with in-plane gravity, the
penalty floor with regularised Coulomb friction (``metarobo.effects.floor``) and the body-mounted
actuator as a strut between two block centroids (its midpoint free, not pinned, on the floor).
Each metamaterial carries half of the actuator's mass, split equally over its two actuated blocks
(``Strut.actuator_mass`` is that per-metamaterial share, Mg).

The *body* is the actuator: its position is the midpoint of the two actuated blocks' centroids
(mm), its tilt the rotation of the line through them from the reference (rad, CCW positive).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from metarobo.config import SIMULATION_DEFAULTS, VELOCITY_DEFAULTS, SimulationSection, VelocitySection, simulation_section
from metarobo.effects import Floor, FloorFriction, Gravity
from metarobo.errors import ConfigError, SimulationError
from metarobo.hardware.limits import XLA_5_55_1250, StageLimits
from metarobo.optimize import PathProblem, problem_from_config
from metarobo.options import Checks, SaveAt, Solver
from metarobo.overlap import MAX_OVERLAP_MM, block_overlap, overlap_penalty
from metarobo.paths import (
    PhaseSamples,
    Target,
    l2_cost,
    simulate_phases,
    with_actuation,
)
from metarobo.scene import Scene
from metarobo.simulate import Trajectory, simulate

__all__ = [
    "DEFAULT_FLOOR",
    "STAND_TILT_LIMIT_RAD",
    "VelocityProblem",
    "body_state",
    "floor_params",
    "floor_scene",
    "floor_study",
    "forward_velocity",
    "free_scene",
    "velocity_batch",
    "velocity_problem_from_config",
]

#: default floor: 20 N/mm per corner, 0.01 mm smoothing, mu 0.4 (PLA on a smooth floor, assumed),
#: slip velocity scale 10 mm/s, normal damping 3e-3 N s/mm per corner
DEFAULT_FLOOR = {"stiffness_n_mm": 20.0, "delta_mm": 0.01, "mu": 0.4, "slip_velocity_mm_s": 10.0, "damping_n_s_mm": 3.0e-3}

#: a body tilted by more than this (rad, 60 degrees) has fallen over
STAND_TILT_LIMIT_RAD = math.radians(60.0)

_FLOOR_KEYS = {"floor": ("stiffness_n_mm", "delta_mm", "height_mm"), "floor_friction": ("mu", "slip_velocity_mm_s", "damping_n_s_mm")}


def floor_params(scene: Scene) -> dict:
    """Floor parameters listed in ``scene`` (its ``floor`` and ``floor_friction`` effects), over
    :data:`DEFAULT_FLOOR`."""
    out = dict(DEFAULT_FLOOR)
    for name, keys in _FLOOR_KEYS.items():
        eff = scene.effect(name)
        if eff is not None:
            out.update({k: getattr(eff, k) for k in keys if getattr(eff, k) is not None})
    return out


def floor_scene(scene: Scene, floor: dict | None = None, gravity_mm_s2: float = 9806.65) -> Scene:
    """The walker ``scene`` put on the floor: struts unpinned (the robot moves freely), in-plane
    gravity (mm/s^2) and the floor effects with ``floor`` overriding :data:`DEFAULT_FLOOR`
    (keys: stiffness_n_mm, delta_mm, height_mm, mu, slip_velocity_mm_s, damping_n_s_mm)."""
    spec = {**DEFAULT_FLOOR, **(floor or {})}
    unknown = set(spec) - {k for keys in _FLOOR_KEYS.values() for k in keys}
    if unknown:
        raise ConfigError(f"floor: unknown keys {sorted(unknown)}; known: {sorted(k for v in _FLOOR_KEYS.values() for k in v)}")
    if not scene.struts:
        raise ConfigError("the walker scene has no strut (body-mounted actuator)")
    keep = tuple(e for e in scene.effects if e.name not in ("gravity", "floor", "floor_friction"))
    effects = (
        *keep,
        Gravity(g_mm_s2=gravity_mm_s2),
        Floor(**{k: spec[k] for k in _FLOOR_KEYS["floor"] if k in spec}),
        FloorFriction(**{k: spec[k] for k in _FLOOR_KEYS["floor_friction"]}),
    )
    struts = tuple(dataclasses.replace(s, pinned_midpoint=False) for s in scene.struts)
    return scene.replace(effects=effects, struts=struts)


def body_state(scene: Scene, q: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Body position (..., 2) mm (displacement of the actuator midpoint) and tilt (...,) rad of full
    DOFs ``q`` (..., n, 3), for the scene's first strut."""
    st = scene.struts[0]
    pos = 0.5 * (q[..., st.block_a, :2] + q[..., st.block_b, :2])
    corners = scene.design.corners.to(q)
    ref = corners[..., st.block_b, :, :].mean(-2) - corners[..., st.block_a, :, :].mean(-2)
    cur = ref + q[..., st.block_b, :2] - q[..., st.block_a, :2]
    tilt = torch.atan2(cur[..., 1], cur[..., 0]) - torch.atan2(ref[..., 1], ref[..., 0])
    return pos, torch.remainder(tilt + math.pi, 2 * math.pi) - math.pi


def forward_velocity(
    scene: Scene, traj: Trajectory, frequency_hz: torch.Tensor | float, n_cycles: int | torch.Tensor, forward: float = VELOCITY_DEFAULTS.forward
) -> torch.Tensor:
    """Mean forward body velocity (B,) in mm/s over the last ``n_cycles`` drive periods of ``traj``
    (an int or one per batch element): forward * (x(t_end) - x(t_end - n_cycles / f)) f / n_cycles,
    the body x interpolated linearly in time. ``forward`` = -1 walks to the left, +1 to the right."""
    t = traj.t
    window = torch.as_tensor(n_cycles, dtype=t.dtype).reshape(-1) / torch.as_tensor(frequency_hz, dtype=t.dtype).reshape(-1)
    x = body_state(scene, traj.q)[0][..., 0]  # (B, n_t)
    t0 = (t[-1] - window).expand(x.shape[0])
    if bool((t0 < t[0]).any()):
        raise ConfigError(f"the trajectory ({float(t[-1] - t[0]):.3g} s) is shorter than {n_cycles} drive periods")
    i = torch.searchsorted(t, t0.detach().contiguous()).clamp(1, t.numel() - 1)
    lo, hi = x.gather(1, (i - 1).unsqueeze(-1))[:, 0], x.gather(1, i.unsqueeze(-1))[:, 0]
    x0 = lo + (t0 - t[i - 1]) / (t[i] - t[i - 1]) * (hi - lo)
    return forward * (x[:, -1] - x0) / window


class VelocityProblem(PathProblem):
    """Design (and frequency) optimisation for walking speed: the same design vector, bounds,
    manufacturability constraints and MMA driver as :class:`PathProblem`, with the cost replaced by
    minus the mean forward body velocity (mm/s) over the last ``n_cycles`` simulated periods (the
    scene must be on the floor; the history's ``cost_mm`` entries are then in mm/s)."""

    def __init__(self, problem: PathProblem, n_cycles: int, forward: float) -> None:
        if problem.scene.effect("floor") is None:
            raise ConfigError("a velocity objective needs the walker on the floor: list the 'floor' effect (and gravity, floor_friction)")
        if not 1 <= n_cycles < problem.sim.n_periods:
            raise ConfigError(f"velocity.n_cycles must be between 1 and simulation.n_periods - 1 ({problem.sim.n_periods - 1}), got {n_cycles}")
        if forward not in (-1.0, 1.0):
            raise ConfigError(f"velocity.forward must be -1 (left) or +1 (right), got {forward}")
        self.__dict__.update(problem.__dict__)
        self.n_cycles, self.forward = int(n_cycles), float(forward)

    @property
    def periods_scored(self) -> int:  # type: ignore[override]
        return self.n_cycles + 1

    def costs(self, phases: PhaseSamples) -> torch.Tensor:
        """Minus the forward velocity (C,) mm/s. A differentiable frequency moves the output times
        and the steps (:func:`~metarobo.paths.simulate_phases`); as for the endeffector samples, a
        sample time that another element's stands for adds the first-order shift."""
        traj, idx = phases.trajectory, phases.index
        st = self.scene.struts[0]
        x = 0.5 * (traj.q[:, :, st.block_a, 0] + traj.q[:, :, st.block_b, 0])
        v = 0.5 * (traj.qdot[:, :, st.block_a, 0] + traj.qdot[:, :, st.block_b, 0])
        n = self.conditions[0].target.n_points
        end, start = idx[:, -1:], idx[:, -1 - self.n_cycles * n : -self.n_cycles * n]
        gap = phases.times - traj.t.to(phases.times)[idx]
        shift = gap - gap.detach()
        x_end = x.gather(1, end)[:, 0] + v.gather(1, end)[:, 0].detach() * shift[:, -1]
        x_start = x.gather(1, start)[:, 0] + v.gather(1, start)[:, 0].detach() * shift[:, -1 - self.n_cycles * n]
        duration = phases.times[:, -1] - phases.times[:, -1 - self.n_cycles * n]
        return -self.forward * (x_end - x_start) / duration


def velocity_problem_from_config(cfg: dict, maxeval: int | None = None) -> VelocityProblem:
    """The walker-velocity problem of a config: a path-optimisation config (scene on the floor,
    ``target`` only sets the samples per period) plus ``velocity: {n_cycles, forward}``."""
    vel = VelocitySection.of(cfg)
    return VelocityProblem(problem_from_config(cfg, maxeval), vel.n_cycles, vel.forward)


def velocity_batch(problem: VelocityProblem, corners: torch.Tensor, frequency_hz: torch.Tensor, amplitude_mm: torch.Tensor | None = None,
                   robust: bool = True) -> dict[str, np.ndarray]:
    """Simulate K walker designs ``(K, n_blocks, 4, 2)`` mm at drives ``(K,)`` Hz (and mm; default
    the problem's amplitude) in one batched run with the problem's step, horizon and precision
    (no gradient) and return per design: ``velocity_mm_s`` (K,) the mean forward body velocity over
    the last ``n_cycles`` periods (what the problem's cost is minus), ``overlap_mm`` (K,) the
    penetration measure :func:`~metarobo.overlap.overlap_penalty` the cost weights by
    ``optimizer.overlap_penalty`` (mm), ``foot_mm`` (K, 2, n, 2) the foot relative to the body at
    the drive phases of the last two periods (mm) and ``valid`` (K,). Designs of one frequency give
    a single run's numbers; several frequencies share the union of their output times, which on a
    chaotic design moves the velocity (docs/walker.md). With ``robust`` a failed batch is redone
    design by design (a failed design: NaN, valid False); else the SimulationError is raised."""
    K, n = len(corners), problem.conditions[0].target.n_points
    f = torch.as_tensor(frequency_hz, dtype=torch.float64).reshape(K)
    a = problem.a0.expand(K) if amplitude_mm is None else torch.as_tensor(amplitude_mm, dtype=torch.float64).reshape(K)
    corners = torch.as_tensor(corners, dtype=torch.float64)
    out = {"velocity_mm_s": np.full(K, np.nan), "overlap_mm": np.full(K, np.nan), "foot_mm": np.full((K, 2, n, 2), np.nan), "valid": np.zeros(K, bool)}
    groups = [list(range(K))]
    while groups:
        idx = groups.pop(0)
        try:
            with torch.no_grad():
                ph = simulate_phases(problem.scene.replace(design=problem.base.with_corners(corners[idx])), f[idx], a[idx], n, problem.sim.n_periods,
                                     **problem.sim.evaluation_args(problem.step()))
                traj = ph.trajectory
                body = body_state(problem.scene, ph.own_q[:, -2 * n :])[0]  # (k, 2n, 2)
                out["velocity_mm_s"][idx] = (-problem.costs(ph)).numpy()
                out["overlap_mm"][idx] = [float(overlap_penalty(corners[i], traj.q[j : j + 1])) for j, i in enumerate(idx)]
                out["foot_mm"][idx] = (ph.samples[:, -2:].reshape(len(idx), 2 * n, 2).double() - body.double()).reshape(len(idx), 2, n, 2).numpy()
                out["valid"][idx] = True
        except SimulationError:
            if not robust:
                raise
            if len(idx) > 1:
                groups += [[i] for i in idx]
    return out


# ---------------------------------------------------------------------------- actuator envelope
def amplitude_limit_mm(frequency_hz, moving_mass_g: float, amplitude_cap_mm: float, limits: StageLimits = XLA_5_55_1250):
    """Largest triangle-wave amplitude (mm) the stage can run at ``frequency_hz`` (Hz; float,
    NumPy array or torch tensor, returned in kind): min(cap, half travel, v_max / (2 pi f),
    a_max / (f^2 4^2 / (2 turn_fraction))). The speed bound is the sine-equivalent
    2 pi f A <= v_max (stricter than the triangle's 4 A f); the acceleration bound is the
    triangle's corner rounding (hardware/limits.py) at the force-limited acceleration of
    ``moving_mass_g``."""
    accel = limits.accel_limit_mm_s2(moving_mass_g)
    corner = 16.0 / (2.0 * limits.triangle_turn_fraction)  # peak accel = corner * A * f^2
    f = frequency_hz if isinstance(frequency_hz, torch.Tensor) else np.asarray(frequency_hz, dtype=float)
    cap = min(amplitude_cap_mm, limits.half_travel_mm)
    lim = (limits.max_speed_mm_s / (2 * math.pi * f)).clip(max=cap)
    if isinstance(f, np.ndarray):
        return lim.clip(max=accel / corner / (f * f))
    return torch.minimum(torch.as_tensor(lim), accel / corner / (f * f))


# ---------------------------------------------------------------------------- standing check
def check_stands(scene: Scene, floor: dict | None = None, t_settle_s: float = 0.3, max_tilt_deg: float = 5.0, max_drop_mm: float = 5.0) -> dict:
    """Settle the walker on the floor with the actuator idle for ``t_settle_s`` and raise
    :class:`ConfigError` if it falls (body tilt above ``max_tilt_deg`` or body drop above
    ``max_drop_mm``); return the settled tilt (deg) and drop (mm)."""
    fs = with_actuation(floor_scene(scene, floor), 10.0, 0.0)
    traj = simulate(fs, t_settle_s, saveat=SaveAt(n_out=31), solver=Solver(cfl=1.0), checks=Checks(energy=False, max_energy_error=None),
                    dtype=torch.float32)
    pos, tilt = body_state(fs, traj.q[0])
    worst_tilt = math.degrees(float(tilt.abs().max()))
    drop = float(-pos[:, 1].min())
    if not worst_tilt <= max_tilt_deg or not drop <= max_drop_mm:
        raise ConfigError(
            f"the walker design cannot stand: idle on the floor it tilts {worst_tilt:.3g} deg (limit {max_tilt_deg:g}) and its body"
            f" drops {drop:.3g} mm (limit {max_drop_mm:g}) within {t_settle_s:g} s; widen its base or lower its centre of mass"
        )
    return {"tilt_deg": worst_tilt, "drop_mm": drop}


# ---------------------------------------------------------------------------- gait map (reduced model)
@dataclass
class GaitMap:
    """Steady gait of the full floor model on a grid of actuations (the env's reduced model).

    frequency_hz (n_f,) Hz; amp_fraction (n_u,) in [0, 1] of the envelope; amplitude_mm (n_f, n_u);
    velocity_mm_s (n_f, n_u): mean body x-velocity (+x right); tilt_mean_rad, tilt_amp_rad (n_f, n_u);
    foot (n_f, n_u, 2, 2K+1): Fourier coefficients [c0, cos 1..K, sin 1..K] of the foot's displacement
    relative to the body (mm) over the drive phase; fallen (n_f, n_u); tau_s: velocity lag (s) fitted
    to the spin-ups; meta: how it was built (design hash, floor, limits, settings).
    """

    frequency_hz: np.ndarray
    amp_fraction: np.ndarray
    amplitude_mm: np.ndarray
    velocity_mm_s: np.ndarray
    tilt_mean_rad: np.ndarray
    tilt_amp_rad: np.ndarray
    foot: np.ndarray
    fallen: np.ndarray
    tau_s: float
    meta: dict

    def save(self, path: str | Path) -> None:
        arrays = {k: v for k, v in vars(self).items() if isinstance(v, np.ndarray)}
        np.savez_compressed(path, tau_s=np.asarray(self.tau_s), meta=np.asarray(json.dumps(self.meta)), **arrays)  # type: ignore[arg-type]  # numpy stub

    @classmethod
    def load(cls, path: str | Path) -> GaitMap:
        path = Path(path)
        if not path.exists():
            raise ConfigError(f"gait map {path} does not exist")
        with np.load(path, allow_pickle=False) as data:
            kw = {k: data[k] for k in data.files if k not in ("tau_s", "meta")}
            return cls(tau_s=float(data["tau_s"]), meta=json.loads(str(data["meta"])), **kw)


def design_hash(scene: Scene, floor: dict | None) -> str:
    """Short hash of what a gait map depends on: corners, masses, struts, effects, floor."""
    h = hashlib.sha256(scene.design.corners.detach().cpu().numpy().astype(np.float64).tobytes())
    st = [(s.block_a, s.block_b, s.actuator_mass) for s in scene.struts]
    effects = [e.config() for e in scene.effects if e.name not in ("gravity", "floor", "floor_friction")]
    h.update(json.dumps([st, scene.endeffector, scene.areal_density, {**DEFAULT_FLOOR, **(floor or {})}, effects], default=str, sort_keys=True).encode())
    return h.hexdigest()[:16]


def build_gait_map(
    scene: Scene,
    frequencies_hz: np.ndarray,
    amp_fractions: np.ndarray,
    amplitude_min_mm: float,
    amplitude_cap_mm: float,
    moving_mass_g: float,
    floor: dict | None = None,
    t_end_s: float = 1.0,
    window_s: float = 0.4,
    n_harmonics: int = 3,
    n_out: int = 1001,
) -> GaitMap:
    """Simulate the full floor model (float32, Verlet at cfl 1) for every (f, u) of the grid in one
    batched call, from rest to ``t_end_s``, and tabulate the steady gait over the last ``window_s``
    (whole drive periods). Amplitudes: A = A_min + u (A_lim(f) - A_min), A_lim the envelope. The
    model has no block-to-block contact: how deep blocks press into each other at each grid point
    is reported (``meta["max_block_overlap_mm"]``, mm), not refused, as the env's steps do not check it."""
    check_stands(scene, floor)
    fs = floor_scene(scene, floor)
    f_grid, u_grid = np.asarray(frequencies_hz, float), np.asarray(amp_fractions, float)
    a_lim = amplitude_limit_mm(f_grid, moving_mass_g, amplitude_cap_mm)
    amp = amplitude_min_mm + u_grid[None, :] * (a_lim[:, None] - amplitude_min_mm)
    F, A = np.broadcast_to(f_grid[:, None], amp.shape).reshape(-1), amp.reshape(-1)
    f_t = torch.tensor(F, dtype=torch.float32)
    traj = simulate(with_actuation(fs, f_t, torch.tensor(A, dtype=torch.float32)), t_end_s, saveat=SaveAt(n_out=n_out), solver=Solver(cfl=1.0),
                    checks=Checks(energy=False, max_energy_error=None, max_overlap_mm=None), dtype=torch.float32)
    with torch.no_grad():
        overlap = block_overlap(fs.design.corners, traj.q).depth_mm  # (B,) mm: reported per grid point in the map's meta
        t = traj.t.double()
        pos, tilt = body_state(fs, traj.q.double())
        n_cyc = torch.clamp(torch.round(window_s * f_t.double()), min=1)
        vel = forward_velocity(fs, traj, f_t.double(), n_cyc, forward=1.0).double()
        win = t.unsqueeze(0) >= (t[-1] - n_cyc / f_t.double()).unsqueeze(-1)  # (B, n_t)
        tilt_w = torch.where(win, tilt, torch.nan)
        tilt_mean = tilt_w.nanmean(-1)
        tilt_amp = 0.5 * (torch.where(win, tilt, -math.inf).amax(-1) - torch.where(win, tilt, math.inf).amin(-1))
        foot_rel = traj.q[:, :, fs.endeffector, :2].double() - pos  # (B, n_t, 2)
        phase = 2 * math.pi * f_t.double().unsqueeze(-1) * t  # (B, n_t)
        k = torch.arange(1, n_harmonics + 1, dtype=torch.float64)
        basis = torch.cat([torch.ones_like(phase).unsqueeze(-1), torch.cos(phase.unsqueeze(-1) * k), torch.sin(phase.unsqueeze(-1) * k)], -1)
        coef = []
        for b in range(basis.shape[0]):  # one small least-squares fit per grid point, once per map
            sol = torch.linalg.lstsq(basis[b][win[b]], foot_rel[b][win[b]]).solution  # (2K+1, 2)
            coef.append(sol.T)
        fallen = (tilt.abs().amax(-1) > STAND_TILT_LIMIT_RAD) | ~torch.isfinite(pos).all(-1).all(-1)
        tau = _fit_lag(t, pos[..., 0], vel)
    shape = amp.shape
    return GaitMap(
        frequency_hz=f_grid, amp_fraction=u_grid, amplitude_mm=amp, velocity_mm_s=vel.numpy().reshape(shape),
        tilt_mean_rad=tilt_mean.numpy().reshape(shape), tilt_amp_rad=tilt_amp.numpy().reshape(shape),
        foot=torch.stack(coef).numpy().reshape(*shape, 2, -1), fallen=fallen.numpy().reshape(shape), tau_s=tau,
        meta={"design_hash": design_hash(scene, floor), "floor": {**DEFAULT_FLOOR, **(floor or {})}, "moving_mass_g": moving_mass_g,
              "amplitude_min_mm": amplitude_min_mm, "amplitude_cap_mm": amplitude_cap_mm, "t_end_s": t_end_s, "window_s": window_s,
              "dt_s": traj.diagnostics["dt_s"], "wall_s": traj.diagnostics["wall_s"], "model": "full floor model, float32 Verlet, cfl 1",
              "max_block_overlap_mm": overlap.double().numpy().reshape(shape).tolist()},
    )


def _fit_lag(t: torch.Tensor, x: torch.Tensor, v: torch.Tensor) -> float:
    """Time constant tau (s) of the first-order spin-up x(t) = v (t - tau (1 - exp(-t/tau))) that
    best fits the body paths ``x`` (B, n_t) of the walking grid points (|v| above 20 % of the largest)."""
    keep = v.abs() > 0.2 * v.abs().max()
    taus = torch.logspace(-3, 0, 61, dtype=torch.float64)
    model = v[keep, None, None] * (t - taus[:, None] * (1 - torch.exp(-t / taus[:, None])))  # (K, n_tau, n_t)
    err = ((model - x[keep, None, :]) ** 2).sum((0, -1))
    return float(taus[int(err.argmin())])


# ---------------------------------------------------------------------------- floor vs no floor
def free_scene(scene: Scene) -> Scene:
    """The thesis's optimisation model of a walker scene: no gravity or floor, strut midpoint pinned."""
    effects = tuple(e for e in scene.effects if e.name not in ("gravity", "floor", "floor_friction"))
    return scene.replace(effects=effects, struts=tuple(dataclasses.replace(s, pinned_midpoint=True) for s in scene.struts))


def floor_study(scene: Scene, target: Target, frequency_hz: float, amplitude_mm: float, n_periods: int, n_cycles: int,
                forward: float = VELOCITY_DEFAULTS.forward, floor: dict | None = None, max_overlap_mm: float | None = MAX_OVERLAP_MM,
                sim: SimulationSection = SIMULATION_DEFAULTS["walker_floor"]) -> dict:
    """Simulate the walker without floor (pinned strut, the optimisation model) and on the floor
    (gravity, contact, friction; free strut) for ``n_periods`` drive periods (``sim``'s solver, step
    and dtype: by default Verlet at cfl 1 in float32) and compare: the foot path of the last period relative to the body (mm, at the target's drive
    phases), its l2 cost against ``target`` (mm, thesis Eq. 1) and span, and the mean forward body
    velocity over the last ``n_cycles`` periods on the floor (mm/s), and the deepest penetration
    of two blocks in each run (mm; beyond ``max_overlap_mm`` a run is refused, None only reports).
    Returns plain arrays/floats."""
    kw: dict[str, Any] = {"solver": Solver(sim.solver, dt=sim.dt_s, cfl=sim.cfl), "dtype": sim.torch_dtype,
                          "checks": Checks(energy=False, max_energy_error=None, max_overlap_mm=max_overlap_mm)}
    n = target.n_points
    out: dict = {"frequency_hz": frequency_hz, "amplitude_mm": amplitude_mm, "n_periods": n_periods}
    for name, sc in (("free", free_scene(scene)), ("floor", floor_scene(scene, floor))):
        ph = simulate_phases(sc, frequency_hz, amplitude_mm, n, n_periods, **kw)
        body = body_state(sc, ph.trajectory.q[0])[0]  # (n_t, 2)
        body_s = body[ph.index[0]].reshape(n_periods, n, 2)
        rel = (ph.samples[0] - body_s).double()  # foot relative to the body, (n_periods, n, 2)
        last = rel[-1]
        out[f"{name}_foot_path_mm"] = last.numpy()
        out[f"{name}_cost_mm"] = float(l2_cost(last[None], target.points.double()[None])[0])
        out[f"{name}_span_x_mm"] = float(last[:, 0].max() - last[:, 0].min())
        out[f"{name}_span_y_mm"] = float(last[:, 1].max() - last[:, 1].min())
        out[f"{name}_wall_s"] = ph.trajectory.diagnostics["wall_s"]
        out[f"{name}_max_block_overlap_mm"] = ph.trajectory.diagnostics["max_block_overlap_mm"]
        if name == "floor":
            traj = ph.trajectory
            out["velocity_mm_s"] = float(forward_velocity(sc, traj, frequency_hz, n_cycles, forward)[0])
            out["t_s"] = traj.t.double().numpy()
            out["body_x_mm"] = body[:, 0].double().numpy()
            out["body_tilt_deg"] = np.degrees(body_state(sc, traj.q[0].double())[1].numpy())
    out["target_mm"] = target.points.double().numpy()
    return out


# ---------------------------------------------------------------------------- studies of a walker config
def drive_settings(cfg: dict) -> tuple[float, float, int, int, float]:
    """(f Hz, A mm, n_periods, n_cycles, forward) of a walker config's strut signal, simulation and velocity keys."""
    try:
        sig = cfg["struts"][0]["signal"]
        f, a = float(sig["frequency_hz"]), float(sig["amplitude_mm"])
    except (KeyError, IndexError, TypeError) as exc:
        raise ConfigError(f"the walker config needs struts[0].signal with frequency_hz and amplitude_mm ({exc})") from exc
    vel, sim = VelocitySection.of(cfg), simulation_section(cfg, "walker_floor")
    return f, a, int(sim.n_periods), vel.n_cycles, vel.forward


def overlap_tolerance(cfg: dict) -> float | None:
    """``simulation.max_overlap_mm`` of a walker config (mm; None only reports), default the simulator's."""
    return simulation_section(cfg, "walker_floor").max_overlap_mm


def run_floor_study(cfg: dict, out: Path) -> dict:
    """:func:`floor_study` of a walker config (its strut signal, simulation and velocity keys) into
    ``out``: ``floor_study.npz`` (the arrays), ``floor_study.png`` and ``result.json`` (the
    scalars, with the forward direction and the velocity along x). Returns the scalars."""
    from metarobo.outputs import write_json
    from metarobo.paths import target_from_config
    from metarobo.plot import plot_floor_study
    from metarobo.scene import scene_from_config

    scene = scene_from_config(cfg)
    f, a, n_periods, n_cycles, forward = drive_settings(cfg)
    target = target_from_config(cfg.get("target", {}), cfg.get("_base_dir", "."))
    res = floor_study(scene, target, f, a, n_periods, n_cycles, forward, floor_params(scene), overlap_tolerance(cfg),
                      simulation_section(cfg, "walker_floor"))
    arrays = {k: v for k, v in res.items() if hasattr(v, "shape")}
    np.savez(out / "floor_study.npz", **arrays)
    plot_floor_study(out / "floor_study.png", res, forward)
    scalars = {k: v for k, v in res.items() if k not in arrays}
    scalars["forward"] = forward
    scalars["velocity_x_mm_s"] = forward * res["velocity_mm_s"]
    write_json(out / "result.json", scalars)
    return scalars


def run_velocity_optimisation(cfg: dict, out: Path, maxeval: int | None = None, progress: bool = True) -> dict:
    """MMA on a velocity config (:func:`velocity_problem_from_config`) into ``out``:
    ``history.jsonl``, ``design.npy`` and ``result.json`` (start and final velocity mm/s, f, A,
    evaluations, wall time, stop reason). Returns the result."""
    from metarobo.optimize import best_record, optimize
    from metarobo.outputs import write_json

    problem = velocity_problem_from_config(cfg, maxeval)
    res = optimize(problem, out / "history.jsonl", progress=progress)
    design, f, a = problem.unpack(torch.as_tensor(res.x_best))
    design.save(out / "design.npy")
    first, best = res.history[0], best_record(res.history, problem.opt.constraints.tol)  # the record res.cost_best_mm came from
    # the velocity is the cost without optimizer.overlap_penalty's term (a penalised cost is not a velocity); None: the start failed
    result = {"velocity_start_mm_s": None if first["cost_mm"] is None else -first["costs_mm"][0], "velocity_final_mm_s": -best["costs_mm"][0],
              "n_evaluations": res.n_evaluations,
              "frequency_hz": float(f[0]), "amplitude_mm": float(a[0]), "wall_s": res.wall_s, "stop_reason": res.stop_reason,
              "forward": problem.forward, "n_cycles": problem.n_cycles}
    if problem.opt.overlap_penalty:
        result |= {"overlap_penalty_start_mm": first.get("overlap_penalty_mm", 0.0), "overlap_penalty_final_mm": best.get("overlap_penalty_mm", 0.0)}
    write_json(out / "result.json", result)
    return result
