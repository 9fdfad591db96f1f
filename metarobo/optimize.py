"""Path-generating design optimisation: design vector <-> design, NLopt MMA driver, constraints.

The design vector ``x`` is scaled so every entry is O(1):

* geometry: ``(theta - theta_0) / length_scale_mm`` where ``theta`` is the parametrisation's vector
  in mm (:class:`~metarobo.geometry.FreeCorners`: every corner coordinate; or
  :class:`~metarobo.geometry.BondShifts`), bounded by ``+-max_shift_mm / length_scale_mm``;
* per condition, optionally ``f / f_0`` and ``A / A_0`` (start values), bounded by the configured ranges.

The objective is the weighted sum over the conditions ``(f, A, target, weight)`` of the path cost
(mm) of the last simulated period; all conditions are simulated in one batched call and the
gradient comes from autograd through the simulation. Manufacturability constraints act on the
undeformed design, each group as one MMA inequality ``g <= 0`` (the exact maximum over the group,
normalised by its limit). See docs/optimization.md.
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from metarobo.config import DTYPES, SIMULATION_DEFAULTS, SimulationSection, simulation_section
from metarobo.effects.contact import void_angles_ref
from metarobo.errors import ConfigError, SimulationError
from metarobo.geometry import (
    BondShifts,
    Design,
    DesignError,
    FreeCorners,
    _neighbour_pairs,
    convex_separation,
)
from metarobo.hardware.limits import XLA_5_55_1250
from metarobo.overlap import overlap_penalty
from metarobo.paths import (
    COSTS,
    PhaseSamples,
    Target,
    periodicity,
    simulate_phases,
    target_from_config,
)
from metarobo.scene import Scene
from metarobo.signals import RaisedCosine, Sine
from metarobo.simulate import backend_summary, stable_step
from metarobo.system import System

__all__ = [
    "Condition",
    "ConstraintSettings",
    "Evaluation",
    "OptimizationResult",
    "OptimizerSettings",
    "OptimizerSimulation",
    "best_record",
    "PathProblem",
        "actuator_peaks",
    "load_history",
    "optimize",
    "problem_from_config",
]

PARAMETRISATIONS: dict[str, type[FreeCorners] | type[BondShifts]] = {"free_corners": FreeCorners, "bond_shifts": BondShifts}
#: the optimiser's simulation defaults (metarobo.config: n_periods 10, the rest as a plain simulation)
#: simulation keys of the ``simulate`` command that the optimiser does not use (it sets its own output times)
_SIMULATE_ONLY = {"n_out"}
#: the ``simulation:`` keys an optimisation honours: the horizon in drive periods, a fixed-step solver and
#: its step, precision, gradient checkpointing, compilation and the overlap depth (mm) that fails a trial
OPTIMIZER_SIMULATION_KEYS = frozenset({"n_periods", "solver", "cfl", "dt_s", "dtype", "checkpoint", "compile", "max_overlap_mm"})
#: a failed trial simulation reports this factor times the largest recorded cost
_FAILED_COST_FACTOR = 10.0
#: constraint scale for angles whose limit may be 0 (degrees)
_ANGLE_SCALE_DEG = 30.0
#: constraint scale for the block separation, whose limit may be 0 (mm)
_SEPARATION_SCALE_MM = 1.0
#: a period is on the limit cycle when no sample moved more than this (mm) from one period earlier
LIMIT_CYCLE_TOL_MM = 1.0e-3


@dataclass(frozen=True)
class Condition:
    """One actuation condition with its own target: drive frequency (Hz), amplitude (mm), weight."""

    frequency_hz: float
    amplitude_mm: float
    target: Target
    weight: float = 1.0


@dataclass(frozen=True)
class ConstraintSettings:
    """Manufacturability limits on the undeformed design (None switches a group off) and the
    optional actuator limits (default the Xeryon XLA-5's rated ones, :data:`~metarobo.hardware.limits.XLA_5_55_1250`:
    400 mm/s, 840 m/s^2). ``min_separation_mm`` keeps
    neighbouring blocks (hinged and diagonal) apart: the gap angles alone do not, since they depend
    only on edge directions and stay unchanged when a block is moved into its neighbour."""

    min_corner_angle_deg: float | None = 30.0
    min_gap_angle_deg: float | None = 0.0
    min_separation_mm: float | None = 0.0
    min_edge_mm: float | None = 3.0
    hinge_length_ratio: tuple[float, float] | None = (0.5, 2.0)
    actuator: bool = False
    max_speed_mm_s: float = XLA_5_55_1250.max_speed_mm_s
    max_accel_mm_s2: float = 1e3 * XLA_5_55_1250.max_accel_m_s2
    tol: float = 1e-6


@dataclass(frozen=True)
class OptimizerSettings:
    """NLopt LD_MMA settings, variables and bounds (mm, Hz)."""

    maxeval: int = 100
    ftol_rel: float = 1e-6
    xtol_rel: float = 1e-6
    parametrisation: str = "free_corners"
    max_shift_mm: float = 3.0
    length_scale_mm: float | None = None
    optimize_frequency: bool = True
    optimize_amplitude: bool = True
    frequency_bounds_hz: tuple[float, float] | None = None
    amplitude_bounds_mm: tuple[float, float] | None = None
    cost: str = "l2"
    cost_options: dict = field(default_factory=dict)
    #: weight w >= 0 of the overlap penalty added to the cost: ``w * sqrt(sum of squared penetration
    #: depths)`` (mm) of blocks over every sampled frame (:func:`~metarobo.overlap.overlap_penalty`).
    #: With ``simulation.max_overlap_mm: null`` (or a search stage's ``check_overlap: false``) MMA is
    #: steered away from overlapping designs instead of failing on them; 0: off
    overlap_penalty: float = 0.0
    constraints: ConstraintSettings = ConstraintSettings()
    #: 0, or the number of drive frequencies (evenly over the frequency bounds) at which a fresh run
    #: first scores the start design (besides its start frequency), in one batched simulation; MMA
    #: then starts from the best of them. MMA is local, and the cost of a dynamic path has a basin per
    #: resonance: the scan picks the basin. Its n + 1 evaluations count towards maxeval and are in
    #: the history (``"scan": true``; the first is the start point). The batch's values equal single
    #: runs' to the time discretisation (its output times are the union of all frequencies' sample
    #: times): 1e-6 relative for path costs, but not for chaotic objectives such as the walker's
    #: velocity on the floor.
    frequency_scan: int = 0
    #: with ``frequency_scan``: MMA runs from this many of the scan's best points in turn (fresh
    #: asymptotes each), each with an equal share of the evaluations left (a run that stops early
    #: leaves the rest of its share to the next); the result is the best design of all of them
    scan_starts: int = 1

    def __post_init__(self) -> None:
        if self.maxeval < 1:
            raise ConfigError(f"optimizer.maxeval must be at least 1, got {self.maxeval}")
        if self.frequency_scan < 0 or self.frequency_scan == 1:
            raise ConfigError(f"optimizer.frequency_scan must be 0 (off) or at least 2 frequencies, got {self.frequency_scan}")
        if self.frequency_scan and not self.optimize_frequency:
            raise ConfigError("optimizer.frequency_scan needs optimize_frequency: true (the scan chooses MMA's start frequency)")
        if self.scan_starts < 1 or (self.scan_starts > 1 and self.scan_starts > self.frequency_scan):
            raise ConfigError(f"optimizer.scan_starts must be at least 1 and, above 1, at most frequency_scan ({self.frequency_scan}),"
                              f" got {self.scan_starts}")
        if self.frequency_scan and self.frequency_scan + 1 >= self.maxeval:
            raise ConfigError(f"optimizer.frequency_scan ({self.frequency_scan}) leaves no evaluations of maxeval ({self.maxeval}) for MMA")
        if self.parametrisation not in PARAMETRISATIONS:
            raise ConfigError(f"optimizer.parametrisation must be one of {sorted(PARAMETRISATIONS)}, got {self.parametrisation!r}")
        if not self.max_shift_mm > 0:
            raise ConfigError(f"optimizer.max_shift_mm must be positive, got {self.max_shift_mm}")
        if self.cost not in COSTS:
            raise ConfigError(f"optimizer.cost must be one of {sorted(COSTS)}, got {self.cost!r}")
        if not (isinstance(self.overlap_penalty, (int, float)) and self.overlap_penalty >= 0):
            raise ConfigError(f"optimizer.overlap_penalty must be a weight >= 0, got {self.overlap_penalty!r}")

    @property
    def scale_mm(self) -> float:
        return float(self.length_scale_mm or self.max_shift_mm)


def actuator_peaks(signal_type: type, frequency_hz: torch.Tensor, amplitude_mm: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Peak speed (mm/s) and acceleration (mm/s^2) of a drive: raised cosine (A peak-to-peak)
    ``pi f A`` and ``2 pi^2 f^2 A``; sine (A = half travel) ``2 pi f A`` and ``4 pi^2 f^2 A``."""
    if signal_type not in (RaisedCosine, Sine):
        raise ConfigError(f"the actuator constraint knows raised_cosine and sine drives, not {signal_type.__name__}")
    w = 2 * math.pi * frequency_hz
    k = 0.5 if signal_type is RaisedCosine else 1.0
    return k * w * amplitude_mm.abs(), k * w * w * amplitude_mm.abs()


# ---------------------------------------------------------------------------- geometry measures
def corner_angles_deg(corners: torch.Tensor) -> torch.Tensor:
    """Interior angle (degrees) at every corner of CCW blocks ``(..., n, 4, 2) -> (..., n, 4)``."""
    to_next = torch.roll(corners, -1, -2) - corners
    to_prev = torch.roll(corners, 1, -2) - corners
    cross = to_next[..., 0] * to_prev[..., 1] - to_next[..., 1] * to_prev[..., 0]
    return torch.rad2deg(torch.atan2(cross, (to_next * to_prev).sum(-1)))


def edge_lengths(corners: torch.Tensor) -> torch.Tensor:
    """Block edge lengths (mm) ``(..., n, 4)``, edge k from corner k to corner k + 1."""
    return (torch.roll(corners, -1, -2) - corners).norm(dim=-1)


def separations_mm(design: Design) -> torch.Tensor:
    """Signed separation (mm) of every pair of neighbouring blocks (hinged and diagonal, as checked
    by :meth:`Design.validate`), ``(..., n_pairs)``: the largest gap between the two convex blocks'
    projections over the edge normals of both (separating-axis theorem); positive iff the blocks are
    disjoint (then a lower bound on their distance), negative when they overlap."""
    pairs = _neighbour_pairs(design.n_cols, design.n_rows).to(design.corners.device)
    return convex_separation(design.corners[..., pairs[:, 0], :, :], design.corners[..., pairs[:, 1], :, :])


def gap_angles_deg(design: Design) -> torch.Tensor:
    """Both void angles (degrees) at every hinge ``(..., 2 n_hinges)`` (see effects/contact.py)."""
    v1, v2 = void_angles_ref(design.corners, design.hinges.to(design.corners.device))
    return torch.rad2deg(torch.cat([v1, v2], -1))


# ---------------------------------------------------------------------------- the problem
@dataclass
class Evaluation:
    """One objective evaluation: total cost (mm), per-condition costs (mm), periodicity, samples."""

    cost_mm: float
    costs_mm: list[float]
    periodicity: list[float]
    grad: np.ndarray | None
    phases: PhaseSamples
    wall_s: float
    #: the weighted overlap penalty in ``cost_mm`` (mm; 0 without ``optimizer.overlap_penalty``)
    overlap_penalty_mm: float = 0.0


class PathProblem:
    """A scene, its conditions and the settings, with the scaled design vector and its bounds."""

    def __init__(self, scene: Scene, conditions: list[Condition], opt: OptimizerSettings, sim: OptimizerSimulation) -> None:
        if not conditions:
            raise ConfigError("no optimisation condition (f, A, target) given")
        if len({c.target.n_points for c in conditions}) != 1:
            raise ConfigError("all conditions need targets with the same number of points")
        if scene.endeffector is None:
            raise ConfigError("the scene has no endeffector: set 'endeffector' in the config")
        self.scene, self.conditions, self.opt, self.sim = scene, list(conditions), opt, sim
        #: the backend of the last gradient evaluation (:func:`metarobo.simulate.backend_summary`; {} before one)
        self.gradient_backend: dict = {}
        self.base = scene.design.to(dtype=torch.float64)
        self.param = PARAMETRISATIONS[opt.parametrisation](self.base)
        self.theta0 = self.param.to_vector().detach().reshape(-1).clone()
        self.f0 = torch.tensor([c.frequency_hz for c in conditions], dtype=torch.float64)
        self.a0 = torch.tensor([c.amplitude_mm for c in conditions], dtype=torch.float64)
        self.targets = torch.stack([c.target.points for c in conditions])
        self.weights = torch.tensor([c.weight for c in conditions], dtype=torch.float64)
        self.signal_type = type((scene.drives or scene.struts)[0].signal) if (scene.drives or scene.struts) else None
        self.hinge_l0 = self.base.hinge_vectors().norm(dim=-1).detach()
        self.lower, self.upper = self._bounds()
        self.x0 = np.concatenate([np.zeros(self.theta0.numel()), np.ones(self.n_freq + self.n_amp)])
        self.dt = sim.dt_s
        self.constraint_names = self._constraint_names()

    # --- vector layout
    @property
    def n_geom(self) -> int:
        return self.theta0.numel()

    @property
    def n_freq(self) -> int:
        return len(self.conditions) if self.opt.optimize_frequency else 0

    @property
    def n_amp(self) -> int:
        return len(self.conditions) if self.opt.optimize_amplitude else 0

    @property
    def size(self) -> int:
        return self.n_geom + self.n_freq + self.n_amp

    def _range(self, bounds: tuple[float, float] | None, start: torch.Tensor, name: str, unit: str) -> tuple[np.ndarray, np.ndarray]:
        lo_f, hi_f = (0.5, 2.0) if bounds is None else (bounds[0] / start, bounds[1] / start)
        lo, hi = np.broadcast_to(np.asarray(lo_f, dtype=float), start.shape), np.broadcast_to(np.asarray(hi_f, dtype=float), start.shape)
        for s, l, h in zip(start.tolist(), lo, hi):
            if not (l <= 1.0 <= h) or not l > 0:
                raise ConfigError(f"optimizer bounds for {name} [{l * s:g}, {h * s:g}] {unit} exclude (or are not above 0 at) the start value {s:g} {unit}")
        return lo.copy(), hi.copy()

    def _bounds(self) -> tuple[np.ndarray, np.ndarray]:
        g = self.opt.max_shift_mm / self.opt.scale_mm
        lo, hi = [np.full(self.n_geom, -g)], [np.full(self.n_geom, g)]
        if self.opt.optimize_frequency:
            l, h = self._range(self.opt.frequency_bounds_hz, self.f0, "frequency_hz", "Hz")
            lo.append(l)
            hi.append(h)
        if self.opt.optimize_amplitude:
            l, h = self._range(self.opt.amplitude_bounds_mm, self.a0, "amplitude_mm", "mm")
            lo.append(l)
            hi.append(h)
        return np.concatenate(lo), np.concatenate(hi)

    def unpack(self, x: torch.Tensor) -> tuple[Design, torch.Tensor, torch.Tensor]:
        """Design, frequencies (C,) Hz and amplitudes (C,) mm of a scaled vector ``x``."""
        theta = self.theta0 + x[: self.n_geom] * self.opt.scale_mm
        design = self.param.to_design(theta)
        i = self.n_geom
        f = self.f0 * x[i : i + self.n_freq] if self.n_freq else self.f0
        i += self.n_freq
        a = self.a0 * x[i : i + self.n_amp] if self.n_amp else self.a0
        return design, f, a

    def step(self) -> float:
        """The fixed simulation step (s), set once from the start design."""
        if self.dt is None:
            self.dt = stable_step(System(self.scene, dtype=DTYPES[self.sim.dtype]), self.sim.cfl)[0]
        return self.dt

    # --- objective
    def checked_unpack(self, x: torch.Tensor) -> tuple[Design, torch.Tensor, torch.Tensor]:
        """:meth:`unpack`, where a design within the constraints must pass :meth:`Design.validate`
        (else :class:`DesignError`: a constraint group that would cover the defect is switched
        off); one outside them is returned as it is, since MMA evaluates trial points beyond the
        constraints and rejects them on the constraint values."""
        design, f, a = self.unpack(x)
        if self.violation(x.detach().numpy()) <= self.opt.constraints.tol:
            design.validate()
        return design, f, a

    def simulate(self, x: torch.Tensor) -> PhaseSamples:
        """Phase samples of ``x`` (its design checked by :meth:`checked_unpack`)."""
        design, f, a = self.checked_unpack(x)
        n = self.conditions[0].target.n_points
        return simulate_phases(self.scene.replace(design=design), f, a, n, self.sim.n_periods, **self.sim.evaluation_args(self.step()))

    #: the last periods the cost reads (a frequency scan outputs only those)
    periods_scored: int = 1

    def costs(self, phases: PhaseSamples) -> torch.Tensor:
        """Per-condition cost (C,) in mm of the last period (or one per batch element of a
        single-condition scan)."""
        last = phases.last.to(torch.float64)
        return COSTS[self.opt.cost](last, self.targets, **self.opt.cost_options)

    def evaluate(self, x: np.ndarray, gradient: bool = True) -> Evaluation:
        """Cost (mm) and, if asked, its gradient w.r.t. the scaled vector."""
        start = time.perf_counter()
        xt = torch.tensor(np.asarray(x, dtype=float)).requires_grad_(gradient)
        with torch.set_grad_enabled(gradient):
            phases = self.simulate(xt)
            costs = self.costs(phases)
            total = (self.weights * costs).sum()
            penalty = total.new_zeros(())
            if self.opt.overlap_penalty:
                penalty = self.opt.overlap_penalty * overlap_penalty(self.unpack(xt)[0].corners, phases.trajectory.q)
                total = total + penalty
        grad = None
        if gradient:
            self.gradient_backend = backend_summary(phases.trajectory.diagnostics)
            (g,) = torch.autograd.grad(total, xt)
            grad = g.numpy().copy()
            if not np.isfinite(grad).all():
                raise FloatingPointError("the cost gradient is not finite (NaN or inf): check the design and the simulation settings")
        per = [float(periodicity(phases.samples[c].detach(), c_.target.size_mm)) for c, c_ in enumerate(self.conditions)]
        return Evaluation(float(total.detach()), costs.detach().tolist(), per, grad, phases, time.perf_counter() - start, float(penalty.detach()))

    def frequency_scan(self, n: int) -> list[dict]:
        """History records of the start design's cost (:meth:`costs`: mm, or minus mm/s for the
        walker's velocity) at its start frequency (simulated on its own, as a run without the scan
        starts) and at ``n`` frequencies evenly over the frequency bounds (in one batch), without
        gradients: n + 1 records, the start first (one condition only)."""
        if len(self.conditions) != 1:
            raise ConfigError("optimizer.frequency_scan works with one condition (the multi-gait search has its own start)")
        first = self.evaluate(self.x0, gradient=False)  # the start point on its own: what a run without the scan reports
        start = time.perf_counter()
        i = self.n_geom
        xf = np.linspace(self.lower[i], self.upper[i], n)
        with torch.no_grad():
            design, _, a = self.checked_unpack(torch.tensor(self.x0))
            f = self.f0[0] * torch.tensor(xf)
            ph = simulate_phases(self.scene.replace(design=design), f, a[0], self.conditions[0].target.n_points, self.sim.n_periods,
                                 n_keep=self.periods_scored, **self.sim.evaluation_args(self.step()))
            costs = self.costs(ph)
        wall = (time.perf_counter() - start) / n
        out = [{"eval": 0, "cost_mm": first.cost_mm, "costs_mm": first.costs_mm, "violation": self.violation(self.x0),
                "periodicity": first.periodicity, "wall_s": first.wall_s, "x": self.x0.tolist(), "scan": True}]
        for k in range(n):
            x = self.x0.copy()
            x[i] = xf[k]
            out.append({"eval": k + 1, "cost_mm": float(costs[k]), "costs_mm": [float(costs[k])], "violation": self.violation(x),
                        "periodicity": None, "wall_s": wall, "x": x.tolist(), "scan": True})
        return out

    def verify(self, x: np.ndarray, tol_mm: float = LIMIT_CYCLE_TOL_MM, max_periods_factor: int = 10) -> dict:
        """Checks of a result ``x`` that the optimisation itself does not make, from a simulation
        run on past the scored period ``n_periods`` (P): 2 P periods, then 4 P, up to
        ``max_periods_factor x P``, until the periodicity has stayed below ``tol_mm`` for at least
        P periods; then the same run at half the step. Reported:

        - the scored period: its cost at both steps, its periodicity (largest distance, mm,
          between a sample and the same phase one period earlier);
        - the limit cycle: the first period from which on the periodicity stays below ``tol_mm``
          and the cost (mm) there, at both steps (``None`` when no period of the run gets there;
          the periodicity of its last period is reported);
        - the deepest penetration of two blocks (mm, over every period's samples, at both steps:
          reported here, never refused) and the lowest natural frequency (Hz) of the design at
          rest with its clamps and drives held.
        Failures (e.g. blocks crushed at the other step) are reported, never raised."""
        scored = self.sim.n_periods
        factors = [k for k in (2, 4) if k < max_periods_factor] + [max(int(max_periods_factor), 1)]
        with torch.no_grad():
            design, f, a = self.unpack(torch.as_tensor(np.asarray(x, dtype=float)))
            scene = self.scene.replace(design=design)
            out: dict = {"dt_s": self.step(), "limit_cycle_tol_mm": tol_mm}
            for factor in factors:
                out.update(self._verify_run(scene, f, a, scored * factor, self.step(), "", tol_mm))
                period = out.get("limit_cycle_period")
                if "failed" in out or (period is not None and period <= scored * (factor - 1)):
                    break
            out["periods_simulated"] = scored * factor
            out.update(self._verify_run(scene, f, a, scored * factor, self.step() / 2, "_half_step", tol_mm))
            for a_, b_, key in (("cost_half_step_mm", "cost_mm", "cost_change_half_step_mm"),
                                ("cost_limit_cycle_half_step_mm", "cost_limit_cycle_mm", "cost_change_limit_cycle_half_step_mm"),
                                ("cost_limit_cycle_mm", "cost_mm", "cost_change_to_limit_cycle_mm")):
                if out.get(a_) is not None and out.get(b_) is not None:
                    out[key] = out[a_] - out[b_]
            out["first_natural_frequency_hz"] = float(System(scene, dtype=torch.float64).natural_frequencies_hz(1)[0, 0])
        return out

    def _verify_run(self, scene: Scene, f: torch.Tensor, a: torch.Tensor, periods: int, dt: float, key: str, tol_mm: float) -> dict:
        """One verification simulation of ``periods`` periods at step ``dt`` (s); see :meth:`verify`."""
        scored = self.sim.n_periods
        try:
            ph = simulate_phases(scene, f, a, self.conditions[0].target.n_points, periods, **self.sim.evaluation_args(dt, max_overlap_mm=None))
        except SimulationError as exc:
            return {f"cost{key}_mm": None, f"failed{key}": str(exc)}
        samples = ph.samples.to(torch.float64)  # (C, periods, n, 2)
        cost = [float((self.weights * COSTS[self.opt.cost](samples[:, k], self.targets, **self.opt.cost_options)).sum())
                for k in range(periods)]
        drift = (samples[:, 1:] - samples[:, :-1]).norm(dim=-1).amax((0, 2))  # period k+2 against period k+1 (1-based)
        settled = torch.flip(torch.cumprod(torch.flip(drift < tol_mm, [0]).int(), 0), [0])  # this and every later period
        periodic = torch.nonzero(settled).flatten()
        out = {f"cost{key}_mm": cost[scored - 1],
               f"max_block_overlap{key}_mm": ph.trajectory.diagnostics["max_block_overlap_mm"],
               f"limit_cycle_period{key}": int(periodic[0]) + 2 if periodic.numel() else None,
               f"cost_limit_cycle{key}_mm": cost[int(periodic[0]) + 1] if periodic.numel() else None}
        if not key:
            out.update(periodicity_max_mm=float(drift[scored - 2]), periodicity_last_mm=float(drift[-1]), cost_last_period_mm=cost[-1])
        return out

    # --- constraints
    def _constraint_names(self) -> list[str]:
        c = self.opt.constraints
        names = []
        if c.min_corner_angle_deg is not None:
            names.append("corner_angle")
        if c.min_gap_angle_deg is not None:
            names.append("gap_angle")
        if c.min_separation_mm is not None:
            names.append("separation")
        if c.min_edge_mm is not None:
            names.append("edge_length")
        if c.hinge_length_ratio is not None:
            names += ["hinge_short", "hinge_long"]
        if c.actuator:
            names += ["actuator_speed", "actuator_accel"]
        return names

    def constraint_values(self, x: torch.Tensor) -> torch.Tensor:
        """Normalised constraint values ``g (m,)``, feasible where ``g <= 0`` (see :attr:`constraint_names`)."""
        c = self.opt.constraints
        design, f, a = self.unpack(x)
        out = []
        if c.min_corner_angle_deg is not None:
            out.append(((c.min_corner_angle_deg - corner_angles_deg(design.corners)) / c.min_corner_angle_deg).max())
        if c.min_gap_angle_deg is not None:
            out.append(((c.min_gap_angle_deg - gap_angles_deg(design)) / _ANGLE_SCALE_DEG).max())
        if c.min_separation_mm is not None:
            out.append(((c.min_separation_mm - separations_mm(design)) / _SEPARATION_SCALE_MM).max())
        if c.min_edge_mm is not None:
            out.append(((c.min_edge_mm - edge_lengths(design.corners)) / c.min_edge_mm).max())
        if c.hinge_length_ratio is not None:
            lo, hi = c.hinge_length_ratio
            ratio = design.hinge_vectors().norm(dim=-1) / self.hinge_l0
            out += [((lo - ratio) / lo).max(), ((ratio - hi) / hi).max()]
        if c.actuator:
            speed, accel = actuator_peaks(self.signal_type, f, a)  # type: ignore[arg-type]  # a scene with the actuator constraint has a signal
            out += [(speed / c.max_speed_mm_s - 1).max(), (accel / c.max_accel_mm_s2 - 1).max()]
        return torch.stack(out) if out else torch.zeros(0, dtype=torch.float64)

    def constraints(self, x: np.ndarray, gradient: bool = True) -> tuple[np.ndarray, np.ndarray | None]:
        """Constraint values (m,) and Jacobian (m, n) w.r.t. the scaled vector."""
        xt = torch.tensor(np.asarray(x, dtype=float))
        g = self.constraint_values(xt).detach().numpy()
        jac = torch.autograd.functional.jacobian(self.constraint_values, xt).numpy() if gradient and g.size else None
        return g, jac

    def measures(self, x: np.ndarray) -> dict:
        """Raw manufacturability and actuator measures of ``x`` (degrees, mm, mm/s, mm/s^2)."""
        design, f, a = self.unpack(torch.as_tensor(np.asarray(x, dtype=float)))
        with torch.no_grad():
            ratio = design.hinge_vectors().norm(dim=-1) / self.hinge_l0
            speed, accel = actuator_peaks(self.signal_type, f, a) if self.signal_type in (RaisedCosine, Sine) else (f * math.nan, f * math.nan)
            return {
                "min_corner_angle_deg": float(corner_angles_deg(design.corners).min()),
                "min_gap_angle_deg": float(gap_angles_deg(design).min()),
                "min_separation_mm": float(separations_mm(design).min()),
                "min_edge_mm": float(edge_lengths(design.corners).min()),
                "hinge_length_ratio_min": float(ratio.min()),
                "hinge_length_ratio_max": float(ratio.max()),
                "peak_speed_mm_s": speed.tolist(),
                "peak_accel_mm_s2": accel.tolist(),
            }

    def check_feasible_start(self) -> None:
        """Refuse, before any simulation, constraints the start (or, for the actuator limits, the
        whole f-A box) cannot meet."""
        g, _ = self.constraints(self.x0, gradient=False)
        tol = self.opt.constraints.tol
        for name, value in zip(self.constraint_names, g):
            if name.startswith("actuator"):
                continue
            if value > tol:
                raise ConfigError(f"constraint {name} is violated by the start design ({self._explain(name)});"
                                  " relax optimizer.constraints or change the design")
        if self.opt.constraints.actuator:
            corner = self.lower.copy()
            corner[: self.n_geom] = 0.0
            ga, _ = self.constraints(corner, gradient=False)
            for name, value in zip(self.constraint_names, ga):
                if name.startswith("actuator") and value > tol:
                    raise ConfigError(f"constraint {name} cannot be met anywhere in the f-A bounds ({self._explain(name, corner)});"
                                      " lower the bounds or raise the limit")

    def _explain(self, name: str, x: np.ndarray | None = None) -> str:
        m = self.measures(self.x0 if x is None else x)
        c = self.opt.constraints
        return {
            "corner_angle": f"smallest corner angle {m['min_corner_angle_deg']:.3g} deg < {c.min_corner_angle_deg} deg",
            "gap_angle": f"smallest gap angle {m['min_gap_angle_deg']:.3g} deg < {c.min_gap_angle_deg} deg",
            "separation": f"neighbouring blocks overlap or are closer than allowed (separation {m['min_separation_mm']:.3g} mm < {c.min_separation_mm} mm)",
            "edge_length": f"shortest block edge {m['min_edge_mm']:.3g} mm < {c.min_edge_mm} mm",
            "hinge_short": f"hinge length ratio {m['hinge_length_ratio_min']:.3g} < {c.hinge_length_ratio and c.hinge_length_ratio[0]}",
            "hinge_long": f"hinge length ratio {m['hinge_length_ratio_max']:.3g} > {c.hinge_length_ratio and c.hinge_length_ratio[1]}",
            "actuator_speed": f"peak speed {max(m['peak_speed_mm_s']):.4g} mm/s > {c.max_speed_mm_s} mm/s",
            "actuator_accel": f"peak acceleration {max(m['peak_accel_mm_s2']):.4g} mm/s^2 > {c.max_accel_mm_s2} mm/s^2",
        }[name]

    def violation(self, x: np.ndarray) -> float:
        """Largest normalised constraint violation (0 if feasible)."""
        g, _ = self.constraints(x, gradient=False)
        return float(max(0.0, g.max())) if g.size else 0.0


# ---------------------------------------------------------------------------- history
def append_history(path: str | Path, records: list[dict]) -> None:
    """Append evaluation records to a history file (one JSON line each, the format
    :func:`load_history` reads)."""
    with Path(path).open("a") as fh:
        fh.writelines(json.dumps(rec) + "\n" for rec in records)


def load_history(path: str | Path) -> list[dict]:
    """Evaluation records of a history file (JSON lines); a torn last line (crash) is dropped."""
    path = Path(path)
    if not path.exists():
        return []
    records = []
    for line in path.read_text().splitlines():
        try:
            records.append(json.loads(line))
        except json.JSONDecodeError:
            break
    return records


def best_record(records: list[dict], tol: float) -> dict:
    """Feasible record of lowest cost, else the least infeasible one; failed simulations never count."""
    records = [r for r in records if r["cost_mm"] is not None]
    feasible = [r for r in records if r["violation"] <= tol]
    if feasible:
        return min(feasible, key=lambda r: r["cost_mm"])
    return min(records, key=lambda r: (r["violation"], r["cost_mm"]))


@dataclass
class OptimizationResult:
    """Best design vector, its cost and the run's bookkeeping."""

    x_best: np.ndarray
    cost_initial_mm: float
    cost_best_mm: float
    n_evaluations: int
    wall_s: float
    stop_reason: str
    history: list[dict]


def optimize(
    problem: PathProblem,
    history_path: str | Path,
    resume: bool = False,
    progress: bool = True,
    callback: Callable[[int, Evaluation], None] | None = None,
    x0: np.ndarray | None = None,
    label: str = "optimize",
) -> OptimizationResult:
    """Run NLopt LD_MMA on ``problem`` until ``maxeval`` evaluations (counted over resumed runs),
    ``ftol_rel`` or ``xtol_rel``. Every evaluation is appended to ``history_path`` (JSON lines);
    ``resume`` continues from the best recorded design. Ctrl-C stops cleanly (the best design so
    far is returned), and so does an invalid design proposed by MMA within the constraints (a
    DesignError, named in ``stop_reason``). A trial point whose simulation fails (SimulationError,
    after a successful first evaluation) is recorded with ``cost_mm: null`` and its message and
    reported to MMA as ``_FAILED_COST_FACTOR`` x the largest recorded cost, which makes MMA
    shorten the step; any other exception raised in an evaluation reaches the caller unchanged.
    ``x0`` (scaled vector) replaces the problem's start point of a fresh run; ``label`` names the
    progress bar."""
    import nlopt
    from tqdm import tqdm

    problem.check_feasible_start()
    history_path = Path(history_path)
    records = load_history(history_path) if resume else []
    if not resume:
        history_path.write_text("")
    tol = problem.opt.constraints.tol
    fresh = problem.x0.copy() if x0 is None else np.asarray(x0, dtype=float).copy()
    x_start = np.asarray(best_record(records, tol)["x"], dtype=float) if records else fresh
    if x_start.size != problem.size:
        raise ConfigError(f"{history_path}: recorded design vectors have {x_start.size} entries but this problem has {problem.size}")
    starts = [x_start]
    if not records and problem.opt.frequency_scan:
        records = problem.frequency_scan(problem.opt.frequency_scan)
        append_history(history_path, records)
        ranked = sorted((r for r in records[1:] if r["violation"] <= tol), key=lambda r: r["cost_mm"])
        starts = [np.asarray(r["x"], dtype=float) for r in ranked[: problem.opt.scan_starts]] or [np.asarray(best_record(records, tol)["x"])]
    starts = [np.clip(x, problem.lower, problem.upper) for x in starts]
    remaining = problem.opt.maxeval - len(records)
    state: dict = {"error": None, "wall": sum(r["wall_s"] for r in records)}
    if remaining <= 0:
        return _result(records, state["wall"], "maxeval reached (resumed run had nothing left to do)", problem)

    bar = tqdm(total=remaining, desc=label, unit="eval", disable=not progress, dynamic_ncols=True)
    opt: Any = None  # the MMA run in progress (an nlopt.opt)

    def record(rec: dict) -> None:
        records.append(rec)
        append_history(history_path, [rec])
        state["wall"] += rec["wall_s"]
        bar.update(1)

    def stop(exc: BaseException) -> float:
        """Keep ``exc`` for after NLopt returns and make NLopt stop."""
        state["error"] = exc
        opt.force_stop()
        return math.inf

    def objective(x: np.ndarray, grad: np.ndarray) -> float:
        if state["error"] is not None:
            return math.inf
        start = time.perf_counter()
        try:
            ev = problem.evaluate(x, gradient=grad.size > 0)
        except SimulationError as exc:
            if not any(r["cost_mm"] is not None for r in records):
                return stop(exc)
            # a trial step into a physically invalid region (e.g. blocks pushed through the contact
            # barrier at a large amplitude): report a cost above every recorded one, so MMA's
            # conservative inner iteration rejects the point and shortens the step
            if grad.size:
                grad[:] = 0.0
            record({"eval": len(records), "cost_mm": None, "costs_mm": None, "violation": problem.violation(x), "periodicity": None,
                    "wall_s": time.perf_counter() - start, "x": x.tolist(), "failed": str(exc)})
            return _FAILED_COST_FACTOR * max(r["cost_mm"] for r in records if r["cost_mm"] is not None)
        except BaseException as exc:  # noqa: BLE001 -- NLopt would turn it into a generic failure: keep it
            return stop(exc)
        try:
            if grad.size:
                grad[:] = ev.grad
            viol = problem.violation(x)
            rec = {"eval": len(records), "cost_mm": ev.cost_mm, "costs_mm": ev.costs_mm, "violation": viol,
                   "periodicity": ev.periodicity, "wall_s": ev.wall_s, "x": x.tolist()}
            if len(starts) > 1:
                rec["start"] = state["start"]
            if problem.opt.overlap_penalty:
                rec["overlap_penalty_mm"] = ev.overlap_penalty_mm
            record(rec)
            bar.set_postfix(cost_mm=f"{ev.cost_mm:.4g}", viol=f"{viol:.2g}", s_per_eval=f"{ev.wall_s:.2f}")
            if callback is not None:
                callback(rec["eval"], ev)
            return ev.cost_mm
        except BaseException as exc:  # noqa: BLE001 -- NLopt would turn it into a generic failure: keep it
            return stop(exc)

    def constraints(result: np.ndarray, x: np.ndarray, grad: np.ndarray) -> None:
        g, jac = problem.constraints(x, gradient=grad.size > 0)
        result[:] = g
        if grad.size:
            grad[:] = jac

    def run_mma(x0: np.ndarray, budget: int) -> str:
        nonlocal opt
        opt = nlopt.opt(nlopt.LD_MMA, problem.size)
        opt.set_lower_bounds(problem.lower)
        opt.set_upper_bounds(problem.upper)
        opt.set_maxeval(budget)
        opt.set_ftol_rel(problem.opt.ftol_rel)
        opt.set_xtol_rel(problem.opt.xtol_rel)
        opt.set_min_objective(objective)
        if problem.constraint_names:
            opt.add_inequality_mconstraint(constraints, [tol] * len(problem.constraint_names))
        try:
            opt.optimize(x0)
            return _REASONS.get(opt.last_optimize_result(), str(opt.last_optimize_result()))
        except nlopt.ForcedStop:
            return "forced stop"
        except KeyboardInterrupt as exc:  # Ctrl-C outside the objective (in NLopt or a constraint)
            state["error"] = state["error"] or exc
        except Exception:
            if state["error"] is None:
                raise
        return "forced stop"

    reasons = []
    try:
        for j, x0 in enumerate(starts):
            state["start"] = j
            budget = (problem.opt.maxeval - len(records)) // (len(starts) - j)
            if budget < 1 or state["error"] is not None:
                break
            reasons.append(run_mma(x0, budget))
            if isinstance(state["error"], DesignError) and j + 1 < len(starts) and records:
                # an invalid proposed design ends this start only; the next one begins afresh
                reasons[-1] = f"stopped: MMA proposed an invalid design ({state['error']})"
                state["error"] = None
    finally:
        bar.close()
    if not reasons:
        reason = "forced stop"
    elif len(reasons) == 1:
        reason = reasons[0]
    else:
        reason = f"{len(reasons)} MMA starts: " + ", ".join(reasons)
    err = state["error"]
    if isinstance(err, KeyboardInterrupt):
        reason = "interrupted (Ctrl-C)"
    elif isinstance(err, DesignError) and records:
        reason = f"stopped: MMA proposed an invalid design ({err})"
    elif err is not None:
        raise err
    if not records:
        raise RuntimeError(f"NLopt stopped before any evaluation ({reason})")
    return _result(records, state["wall"], reason, problem)


_REASONS = {1: "success", 2: "stopval reached", 3: "ftol_rel reached", 4: "xtol_rel reached", 5: "maxeval reached", 6: "maxtime reached"}


def _result(records: list[dict], wall: float, reason: str, problem: PathProblem) -> OptimizationResult:
    best = best_record(records, problem.opt.constraints.tol)
    return OptimizationResult(np.asarray(best["x"]), records[0]["cost_mm"], best["cost_mm"], len(records), wall, reason, records)


# ---------------------------------------------------------------------------- configs
def _pair(value, key: str) -> tuple[float, float] | None:
    if value is None:
        return None
    try:
        lo, hi = (float(v) for v in value)
    except (TypeError, ValueError):
        raise ConfigError(f"{key} must be a pair [low, high], got {value!r}") from None
    if not lo <= hi:
        raise ConfigError(f"{key}: low {lo} is above high {hi}")
    return lo, hi


def _settings(cls, spec: dict, key: str, **extra):
    known = set(cls.__dataclass_fields__)
    unknown = set(spec) - known
    if unknown:
        raise ConfigError(f"{key}: unknown keys {sorted(unknown)}; known: {sorted(known)}")
    try:
        return cls(**{**spec, **extra})
    except TypeError as exc:
        raise ConfigError(f"{key}: {exc}") from exc


def _constraints_from_config(spec: dict) -> ConstraintSettings:
    spec = dict(spec or {})
    if "hinge_length_ratio" in spec:
        spec["hinge_length_ratio"] = _pair(spec["hinge_length_ratio"], "optimizer.constraints.hinge_length_ratio")
    return _settings(ConstraintSettings, spec, "optimizer.constraints")


def _optimizer_from_config(spec: dict, maxeval: int | None) -> OptimizerSettings:
    spec = dict(spec or {})
    bounds = spec.pop("bounds", {}) or {}
    unknown = set(bounds) - {"frequency_hz", "amplitude_mm"}
    if unknown:
        raise ConfigError(f"optimizer.bounds: unknown keys {sorted(unknown)} (use frequency_hz, amplitude_mm)")
    constraints = _constraints_from_config(spec.pop("constraints", {}))
    if maxeval is not None:
        spec["maxeval"] = int(maxeval)
    return _settings(
        OptimizerSettings, spec, "optimizer",
        frequency_bounds_hz=_pair(bounds.get("frequency_hz"), "optimizer.bounds.frequency_hz"),
        amplitude_bounds_mm=_pair(bounds.get("amplitude_mm"), "optimizer.bounds.amplitude_mm"),
        constraints=constraints,
    )


def conditions_from_config(cfg: dict) -> list[Condition]:
    """``conditions: [{frequency_hz, amplitude_mm, target: {...}, weight}]``, or one condition from
    the first drive's signal and the top-level ``target``."""
    base_dir = cfg.get("_base_dir", ".")
    if "conditions" in cfg:
        out = []
        for i, c in enumerate(cfg["conditions"]):
            try:
                target = target_from_config(c.get("target", cfg.get("target", {})), base_dir)
                out.append(Condition(float(c["frequency_hz"]), float(c["amplitude_mm"]), target, float(c.get("weight", 1.0))))
            except KeyError as exc:
                raise ConfigError(f"conditions[{i}]: missing key {exc}") from exc
        return out
    actuators = cfg.get("drives") or cfg.get("struts") or []
    if not actuators:
        raise ConfigError("the config has no drives (or struts): nothing shakes the structure")
    sig = actuators[0].get("signal", {})
    if "frequency_hz" not in sig or "amplitude_mm" not in sig:
        raise ConfigError("the first drive's signal needs frequency_hz and amplitude_mm (or give 'conditions')")
    if "target" not in cfg:
        raise ConfigError("the config has no 'target' (type figure8|ellipse|file, ra_mm, rb_mm, direction, n_points)")
    return [Condition(float(sig["frequency_hz"]), float(sig["amplitude_mm"]), target_from_config(cfg["target"], base_dir))]


def problem_from_config(cfg: dict, maxeval: int | None = None) -> PathProblem:
    """Build the optimisation problem of an experiment config (keys: see docs/optimization.md)."""
    from metarobo.scene import scene_from_config

    scene = scene_from_config(cfg)
    return PathProblem(scene, conditions_from_config(cfg), _optimizer_from_config(cfg.get("optimizer", {}), maxeval), sim_settings(cfg))


@dataclass(frozen=True)
class OptimizerSimulation(SimulationSection):
    """The ``simulation:`` section of an optimisation: a whole number of drive periods (at least 2, the
    periodicity compares the last two), of which the cost reads the last; the rest as :class:`SimulationSection`."""

    n_periods: int = int(SIMULATION_DEFAULTS["optimise"].n_periods)


def sim_settings(cfg: dict) -> OptimizerSimulation:
    """The optimiser's ``simulation:`` section of a config (its defaults:
    ``metarobo.config.SIMULATION_DEFAULTS["optimise"]``), validated; keys of a plain simulation the optimiser
    cannot honour (``t_end_s``, ``adjoint``, ...) are refused, ``n_out`` is ignored (it sets its own
    output times)."""
    given = set(cfg.get("simulation") or {}) - _SIMULATE_ONLY
    if given - OPTIMIZER_SIMULATION_KEYS:
        raise ConfigError(f"simulation: unknown keys {sorted(given - OPTIMIZER_SIMULATION_KEYS)}; known: {sorted(OPTIMIZER_SIMULATION_KEYS)}")
    section = simulation_section(cfg, "optimise")
    if section.n_periods < 2 or section.n_periods != int(section.n_periods):
        raise ConfigError(f"simulation.n_periods must be a whole number >= 2 (periodicity compares the last two), got {section.n_periods}")
    section.evaluation_args(section.dt_s)  # a bad solver, step, dtype or overlap depth is refused now, not at the first evaluation
    return OptimizerSimulation(**{**dataclasses.asdict(section), "n_periods": int(section.n_periods)})
