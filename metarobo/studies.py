"""Batched studies around an optimised design: the f-A sensitivity map and manufacturing-error
robustness (thesis Eq. 4). Each map, and each error factor's seeds, is one batched simulation."""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import torch

from metarobo.errors import ConfigError, SimulationError
from metarobo.geometry import Design, DesignError
from metarobo.paths import COSTS, Target, periodicity, simulate_phases
from metarobo.scene import Scene

__all__ = ["SweepResult", "fa_sweep", "sweep_factors", "perturb", "RobustnessResult", "robustness", "PERTURBATION_MODES"]

PERTURBATION_MODES = ("thesis", "block")


@dataclass
class SweepResult:
    """Cost map over frequencies (nf,) Hz x amplitudes (na,) mm: costs (na, nf) mm, last-period
    paths (na, nf, n, 2) mm, periodicity (na, nf) (relative), wall time (s)."""

    frequencies_hz: np.ndarray
    amplitudes_mm: np.ndarray
    costs_mm: np.ndarray
    paths_mm: np.ndarray
    periodicity: np.ndarray
    wall_s: float


def sweep_factors(n: int, step: float) -> np.ndarray:
    """``n`` factors ``1 + step (k - (n - 1)/2)`` centred on 1 (all must stay positive)."""
    if n < 1:
        raise ConfigError(f"the sweep needs at least one point per axis, got {n}")
    fac = 1.0 + step * (np.arange(n) - (n - 1) / 2)
    if not (fac > 0).all():
        raise ConfigError(f"a sweep of {n} points with step {step} reaches non-positive values ({fac.min():.3g} x the optimum)")
    return fac


def _cost(paths: torch.Tensor, target: Target, cost: str, cost_options: dict | None) -> torch.Tensor:
    return COSTS[cost](paths, target.points.to(paths), **(cost_options or {}))


def fa_sweep(
    scene: Scene,
    target: Target,
    frequency_hz: float,
    amplitude_mm: float,
    n: int = 11,
    step: float = 0.1,
    n_periods: int = 10,
    cost: str = "l2",
    cost_options: dict | None = None,
    **simulate_kwargs,
) -> SweepResult:
    """Cost of ``scene`` on an ``n x n`` grid of ``(f, A) = (f_opt, A_opt) x sweep_factors(n, step)``,
    all points in ONE batched simulation."""
    start = time.perf_counter()
    fs = frequency_hz * sweep_factors(n, step)
    amps = amplitude_mm * sweep_factors(n, step)
    A, F = np.meshgrid(amps, fs, indexing="ij")  # (na, nf)
    with torch.no_grad():
        ph = simulate_phases(scene, torch.as_tensor(F.ravel()), torch.as_tensor(A.ravel()), target.n_points, n_periods, **simulate_kwargs)
        last = ph.last.to(torch.float64)
        costs = _cost(last, target, cost, cost_options)
        per = periodicity(ph.samples.to(torch.float64), target.size_mm)
    shape = (n, n)
    return SweepResult(fs, amps, costs.numpy().reshape(shape), last.numpy().reshape(*shape, -1, 2), per.numpy().reshape(shape), time.perf_counter() - start)


def perturb(corners: torch.Tensor, error_factor: float, n_samples: int, seed: int = 0, mode: str = "thesis") -> torch.Tensor:
    """``n_samples`` randomly perturbed copies ``(n_samples, n, 4, 2)`` of ``corners`` (n, 4, 2) mm.

    ``thesis`` (Eq. 4): ``(x, y) (1 + e_f R)``, R ~ U[-1, 1] per coordinate, which scales with the
    distance from the coordinate origin; ``block``: ``(x, y) + e_f R s_b`` with ``s_b = sqrt(area)``
    of the corner's block (mm), the same relative error everywhere in the grid.
    """
    if mode not in PERTURBATION_MODES:
        raise ConfigError(f"perturbation mode must be one of {PERTURBATION_MODES}, got {mode!r}")
    gen = torch.Generator().manual_seed(int(seed))
    c = corners.detach().to(torch.float64)
    r = torch.rand((n_samples, *c.shape), generator=gen, dtype=torch.float64) * 2 - 1
    if mode == "thesis":
        return c * (1 + error_factor * r)
    x, y = c[..., 0], c[..., 1]
    area = 0.5 * (x * torch.roll(y, -1, -1) - torch.roll(x, -1, -1) * y).sum(-1)
    return c + error_factor * r * area.clamp_min(0).sqrt()[:, None, None]


@dataclass
class RobustnessResult:
    """Cost statistics (mm) per error factor over the valid perturbed designs.

    costs_mm[k]: costs of the valid samples of error factor k; n_invalid[k]: designs that failed
    validation (or whose simulation failed); example_corners[k]: first valid perturbed design (or
    None); example_paths[k]: its last-period path (n, 2) mm.
    """

    error_factors: np.ndarray
    mode: str
    costs_mm: list[np.ndarray]
    n_invalid: list[int]
    example_corners: list[np.ndarray | None]
    example_paths: list[np.ndarray | None]
    wall_s: float

    def stats(self) -> list[dict]:
        """Per error factor: mean, std, min, max cost (mm; None without valid samples) and counts."""
        out = []
        for e, c, bad in zip(self.error_factors, self.costs_mm, self.n_invalid):
            some = c.size > 0
            out.append({
                "error_factor": float(e),
                "n_valid": int(c.size),
                "n_invalid": int(bad),
                **{f"{k}_cost_mm": (float(fn(c)) if some else None) for k, fn in (("mean", np.mean), ("std", np.std), ("min", np.min), ("max", np.max))},
            })
        return out


def _valid(design: Design, corners: torch.Tensor) -> list[int]:
    keep = []
    for i in range(corners.shape[0]):
        try:
            design.with_corners(corners[i]).validate()
            keep.append(i)
        except DesignError:
            pass
    return keep


def robustness(
    scene: Scene,
    target: Target,
    frequency_hz: float,
    amplitude_mm: float,
    error_factors: np.ndarray | list[float] = tuple(np.round(np.linspace(0.0, 0.5, 11), 3)),
    n_seeds: int = 5,
    mode: str = "thesis",
    seed: int = 0,
    n_periods: int = 10,
    cost: str = "l2",
    cost_options: dict | None = None,
    **simulate_kwargs,
) -> RobustnessResult:
    """Cost under random manufacturing errors (:func:`perturb`) for each error factor, ``n_seeds``
    samples each; invalid designs are counted and skipped; the valid ones of one factor are
    simulated as one batch."""
    start = time.perf_counter()
    design = scene.design
    if n_seeds < 1:
        raise ConfigError(f"robustness needs at least one seed, got {n_seeds}")
    costs, bad, ex_c, ex_p = [], [], [], []
    for k, e in enumerate(error_factors):
        corners = perturb(design.corners, float(e), n_seeds, seed + 1000 * k, mode)
        keep = _valid(design, corners)
        c, path = np.zeros(0), None
        if keep:
            try:
                with torch.no_grad():
                    ph = simulate_phases(scene.replace(design=design.with_corners(corners[keep])), frequency_hz, amplitude_mm, target.n_points, n_periods, **simulate_kwargs)
                    last = ph.last.to(torch.float64)
                    c = _cost(last, target, cost, cost_options).numpy()
                    path = last[0].numpy()
            except SimulationError:
                keep = []
        finite = np.isfinite(c)
        costs.append(c[finite])
        bad.append(n_seeds - int(finite.sum()))
        ex_c.append(corners[keep[0]].numpy() if keep else None)
        ex_p.append(path)
    return RobustnessResult(np.asarray(error_factors, dtype=float), mode, costs, bad, ex_c, ex_p, time.perf_counter() - start)
