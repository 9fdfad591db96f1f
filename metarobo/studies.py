"""Batched studies around an optimised design: the f-A sensitivity map and manufacturing-error
robustness (thesis Eq. 4). Each row of the map (one amplitude, every frequency), and each error
factor's seeds, is one task: one batched simulation, run in this process or on a Ray cluster
(:mod:`metarobo.cluster`), its result written as it returns when the study keeps task files
(:mod:`metarobo.shards`), so a stopped study resumes with the rest."""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass

import numpy as np
import torch

from metarobo.cluster import ClusterSpec
from metarobo.effects.contact import void_angles, void_angles_ref
from metarobo.errors import ConfigError
from metarobo.geometry import Design, DesignError
from metarobo.options import Checks
from metarobo.overlap import MAX_OVERLAP_MM, block_overlap
from metarobo.paths import COSTS, PhaseSamples, Target, periodicity, simulate_phases
from metarobo.scene import Scene
from metarobo.shards import TaskFiles, run_tasks

__all__ = ["DEFAULT_ERROR_FACTORS", "PERTURBATION_MODES", "RobustnessResult", "SweepResult", "drive_frequencies_hz", "fa_sweep", "failed_elements",
           "modes_summary", "perturb", "robustness",
           "sweep_factors"]

PERTURBATION_MODES = ("thesis", "block")
#: error factors e_f of :func:`robustness` by default (the thesis's Fig. 5 D range)
DEFAULT_ERROR_FACTORS = tuple(float(e) for e in np.round(np.linspace(0.0, 0.5, 11), 3))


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


def failed_elements(scene: Scene, q: torch.Tensor, max_overlap_mm: float | None = MAX_OVERLAP_MM) -> torch.Tensor:
    """Batch elements ``(B,)`` whose trajectory ``q (B, n_t, n, 3)`` is non-finite or, at some output
    time, has blocks pushed past the contact barrier's minimum angle or two blocks more than
    ``max_overlap_mm`` (mm) inside each other (the checks ``simulate`` makes for the whole batch,
    here per element; e.g. a drive amplitude that crushes its neighbours). The overlap is measured
    only for the elements that pass the cheaper checks (a crushed element's blocks fly apart, and
    its reach would make every block pair a candidate for all elements); ``max_overlap_mm`` None
    skips it."""
    bad = ~torch.isfinite(q).flatten(1).all(1)
    contact = scene.effect("contact")
    if contact is not None:
        h = scene.design.hinges.to(q.device)
        v1, v2 = void_angles_ref(scene.design.corners.to(q), h)  # (H,) or (B, H)
        dth = q[:, :, h[:, 0], 2] - q[:, :, h[:, 2], 2]  # (B, n_t, H)
        lowest = torch.minimum(*void_angles(v1.unsqueeze(-2), v2.unsqueeze(-2), dth))
        bad |= (lowest < math.radians(contact.min_angle_deg)).flatten(1).any(1)  # type: ignore[attr-defined]  # the contact effect
    ok = (~bad).nonzero().squeeze(-1)
    if ok.numel() and max_overlap_mm is not None:
        corners = scene.design.corners
        corners = corners[ok] if corners.dim() == 4 else corners
        bad[ok] |= block_overlap(corners, q[ok]).depth_mm > max_overlap_mm
    return bad


def _simulate_costs(scene: Scene, target: Target, f, a, n_periods: int, cost: str, cost_options: dict | None,
                    simulate_kwargs: dict) -> tuple[PhaseSamples, torch.Tensor, torch.Tensor]:
    """One batched simulation keeping the last two periods: phase samples, cost (B,) mm (NaN for
    :func:`failed_elements`) and periodicity (B,) (NaN likewise)."""
    checks = simulate_kwargs.get("checks", Checks())
    kwargs = {**simulate_kwargs, "checks": dataclasses.replace(checks, max_energy_error=None, max_overlap_mm=None)}  # failures are judged per element below
    max_overlap = checks.max_overlap_mm
    with torch.no_grad():
        ph = simulate_phases(scene, f, a, target.n_points, n_periods, n_keep=2, **kwargs)
        last = ph.last.to(torch.float64)
        failed = failed_elements(scene, ph.own_q, max_overlap)
        costs = _cost(last, target, cost, cost_options).masked_fill(failed, math.nan)
        per = periodicity(ph.samples.to(torch.float64), target.size_mm).masked_fill(failed, math.nan)
    return ph, costs, per


@dataclass(frozen=True)
class _Study:
    """What every task of a study shares: the scene, the target and the simulation settings."""

    scene: Scene
    target: Target
    n_periods: int
    cost: str
    cost_options: dict | None
    simulate_kwargs: dict


def _sweep_points(study: _Study, points: tuple[np.ndarray, np.ndarray]) -> dict[str, np.ndarray]:
    """One task of :func:`fa_sweep`: the points ``(F, A)`` (Hz, mm) in one batched simulation ->
    ``costs_mm`` (m,) mm, ``paths_mm`` (m, n, 2) mm (last period), ``periodicity`` (m,)."""
    f, a = points
    ph, costs, per = _simulate_costs(study.scene, study.target, torch.as_tensor(f), torch.as_tensor(a), study.n_periods, study.cost,
                                     study.cost_options, study.simulate_kwargs)
    return {"costs_mm": costs.numpy(), "paths_mm": ph.last.to(torch.float64).numpy(), "periodicity": per.numpy()}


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
    cluster: ClusterSpec | None = None,
    tasks: TaskFiles | None = None,
    progress: bool = False,
    **simulate_kwargs,
) -> SweepResult:
    """Cost of ``scene`` on an ``n x n`` grid of ``(f, A) = (f_opt, A_opt) x sweep_factors(n, step)``,
    ``n_periods`` periods of each point's own frequency. Points whose simulation fails
    (:func:`failed_elements`) get a NaN cost and periodicity.

    Each frequency's column of ``n`` amplitudes is one task (one batched simulation), in this
    process or on a ``cluster`` (:mod:`metarobo.cluster`); one frequency per batch, so every point
    is simulated at the output times and steps of a single run at its (f, A), the optimiser's
    evaluation included: the centre reproduces the optimum. (Rows of several frequencies would step
    each element between other frequencies' sample times, up to the full ``cfl`` step, and a design
    found at the optimiser's finer step can diverge there: session 16's horizontal ellipse.) With
    ``tasks`` (:class:`~metarobo.shards.TaskFiles`) each column is written there as it returns and
    the columns already there are read instead of simulated. ``progress``: a bar over the columns."""
    start = time.perf_counter()
    fs = frequency_hz * sweep_factors(n, step)
    amps = amplitude_mm * sweep_factors(n, step)
    A, F = np.meshgrid(amps, fs, indexing="ij")  # (na, nf)
    study = _Study(scene, target, n_periods, cost, cost_options, simulate_kwargs)
    parts = run_tasks(tasks, cluster, _sweep_points, study, list(zip(F.T, A.T)), progress, "sweep columns")
    costs, last, per = (np.stack([p[k] for p in parts], axis=1) for k in ("costs_mm", "paths_mm", "periodicity"))  # (na, nf, ...)
    return SweepResult(fs, amps, costs, last, per, time.perf_counter() - start)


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


def _robustness_factor(study: _Study, job: tuple[float, int, int, str, float, float]) -> dict[str, np.ndarray]:
    """One task of :func:`robustness`: error factor ``e`` with ``n_seeds`` samples drawn from
    ``seed``, at (f Hz, A mm) -> ``costs_mm`` of the valid samples (mm), ``n_invalid`` and, if some
    sample is valid, the first valid design ``example_corners`` (n, 4, 2) mm and its last-period
    path ``example_path_mm`` (n_points, 2) mm."""
    e, n_seeds, seed, mode, frequency_hz, amplitude_mm = job
    design = study.scene.design
    corners = perturb(design.corners, e, n_seeds, seed, mode)
    keep = _valid(design, corners)
    c, first = np.zeros(0), None
    if keep:
        ph, ct, _ = _simulate_costs(study.scene.replace(design=design.with_corners(corners[keep])), study.target, frequency_hz, amplitude_mm,
                                    study.n_periods, study.cost, study.cost_options, study.simulate_kwargs)
        c = ct.numpy()
        ok = np.flatnonzero(np.isfinite(c))
        first = int(ok[0]) if ok.size else None
    finite = np.isfinite(c)
    out = {"costs_mm": c[finite], "n_invalid": np.array(n_seeds - int(finite.sum()))}
    if first is None:
        return out
    return {**out, "example_corners": corners[keep[first]].numpy(), "example_path_mm": ph.last[first].to(torch.float64).numpy()}


def robustness(
    scene: Scene,
    target: Target,
    frequency_hz: float,
    amplitude_mm: float,
    error_factors: np.ndarray | list[float] | tuple[float, ...] = DEFAULT_ERROR_FACTORS,
    n_seeds: int = 5,
    mode: str = "thesis",
    seed: int = 0,
    n_periods: int = 10,
    cost: str = "l2",
    cost_options: dict | None = None,
    cluster: ClusterSpec | None = None,
    tasks: TaskFiles | None = None,
    progress: bool = False,
    **simulate_kwargs,
) -> RobustnessResult:
    """Cost under random manufacturing errors (:func:`perturb`) for each error factor, ``n_seeds``
    samples each; invalid designs (failing validation, or whose simulation fails:
    :func:`failed_elements`) are counted and skipped; the valid ones of one factor are simulated as
    one batch, which is one task, in this process or on a ``cluster`` (:mod:`metarobo.cluster`;
    the same seeds, so the same numbers). With ``tasks`` (:class:`~metarobo.shards.TaskFiles`)
    each factor is written there as it returns and the factors already there are read instead of
    simulated. ``progress``: a bar over the factors."""
    start = time.perf_counter()
    if n_seeds < 1:
        raise ConfigError(f"robustness needs at least one seed, got {n_seeds}")
    study = _Study(scene, target, n_periods, cost, cost_options, simulate_kwargs)
    jobs = [(float(e), n_seeds, seed + 1000 * k, mode, frequency_hz, amplitude_mm) for k, e in enumerate(error_factors)]
    parts = run_tasks(tasks, cluster, _robustness_factor, study, jobs, progress, "error factors")
    return RobustnessResult(np.asarray(error_factors, dtype=float), mode, [p["costs_mm"] for p in parts], [int(p["n_invalid"]) for p in parts],
                            [p.get("example_corners") for p in parts], [p.get("example_path_mm") for p in parts], time.perf_counter() - start)


# ---------------------------------------------------------------------------- natural frequencies
def drive_frequencies_hz(scene) -> list[float]:
    """Frequencies (Hz) of the scene's periodic drive and strut signals, in config order."""
    out = []
    for actuator in (*scene.drives, *scene.struts):
        f = getattr(actuator.signal, "frequency_hz", None)
        if f is not None:
            out.append(float(f))
    return out


def modes_summary(scene: Scene, n_modes: int = 6) -> dict:
    """The ``n_modes`` lowest natural frequencies (Hz) of a scene with its clamps and drives held,
    how many of them are rigid-body modes (0 Hz), its drive frequencies (Hz) and their ratio to
    the first elastic mode, and the modes' damping ratios (:meth:`System.modal_damping_ratios`;
    None for a rigid-body mode; ``modal_damping_ratios: None`` and ``modal_damping_note`` why, where
    they are not defined)."""
    from metarobo.system import System

    system = System(scene)
    damping: dict = {}
    try:
        hz_t, zeta = system.modal_damping_ratios(n_modes)
        hz = hz_t[0].tolist()
        damping["modal_damping_ratios"] = [None if z != z else z for z in zeta[0].tolist()]
    except ValueError as exc:
        hz = system.natural_frequencies_hz(n_modes)[0].tolist()
        damping = {"modal_damping_ratios": None, "modal_damping_note": str(exc)}
    drives = drive_frequencies_hz(scene)
    elastic = [f for f in hz if f > 1e-6 * max(hz[-1], 1.0)]
    return {
        "natural_frequencies_hz": hz,
        "n_rigid_body_modes": len(hz) - len(elastic),
        "drive_frequencies_hz": drives,
        "drive_over_first_elastic": [d / elastic[0] for d in drives] if elastic else [],
        "n_blocks": scene.design.n_blocks,
        **damping,
    }
