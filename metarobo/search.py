"""Global design search before MMA: batched scans over start families, f and A, multi-start MMA
with continuation, and a final refinement (config section ``search:``, docs/optimization.md).

MMA is local, and the cost of a dynamic path has a basin per resonance and per start geometry
(rotating-squares angle, hinge ratio, spacing): the start decides the result. The search

1. **scans**: for every start family (the Cartesian product of the configured rotating-squares
   parameters) it simulates the start design at an ``n_frequencies x n_amplitudes`` grid over the
   optimiser's (f, A) bounds in batched simulations without gradients, and scores each point
   with the Eq. 1 cost (and, with ``free_phase``, its minimum over the target's n cyclic shifts);
   points whose simulation fails (blocks crushed, non-finite) or that break a constraint (e.g. the
   actuator limits) are recorded and skipped;
2. **starts** MMA from the best distinct scan points, each through the configured continuation
   stages (e.g. a phase-free cost first, then Eq. 1; targets grown from small to full size); a
   start whose first evaluation fails is recorded and skipped;
3. **refines** the best start's design with Eq. 1 and the evaluations left.

A problem with several conditions (the multi-gait problem: one design, each condition its own
fixed drive (f, A) and target) is searched the same way over the start families only: its drives
stay fixed (the gaits are defined by them), each family is one batched simulation of every
condition, scored by the weighted sum of the conditions' costs, and with ``free_phase`` each
condition's target gets its own drive phase (a shift is then a list, one per condition).

Every stage writes its own history under ``DIR/search/`` and a state file, so ``--resume``
continues where the run stopped. With ``free_phase`` the target's drive phase (which target point
belongs to drive phase 0, a convention the thesis does not state) is chosen by the search: the
cyclic shift that fits the current best path, re-chosen before every stage.
"""

from __future__ import annotations

import copy
import dataclasses
import difflib
import itertools
import json
import math
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from metarobo.cluster import ClusterSpec, session
from metarobo.config import DEFAULT_DESIGN_TYPE, ConfigFile, RotatingSquaresSection, design_type
from metarobo.errors import ConfigError, SimulationError
from metarobo.geometry import DesignError, rotating_squares
from metarobo.optimize import (
    Condition,
    OptimizationResult,
    PathProblem,
    actuator_peaks,
    load_history,
    optimize,
)
from metarobo.paths import COSTS, Target, shift_costs, signed_area, simulate_phases
from metarobo.scene import Scene
from metarobo.studies import failed_elements

#: a target shift (:func:`shifted_target`): one int for a one-condition problem, one per condition otherwise
Shift = int | list[int]

__all__ = ["SearchResult", "SearchSettings", "Stage", "best_shift", "run_search", "search_from_config", "shifted_target"]

#: the family parameters a search may vary (keys of ``search.families``), rotating-squares designs
FAMILY_KEYS = ("angle_deg", "hinge_ratio", "spacing_mm")
_STATE = "state.json"


class _BadValue(ConfigError):
    """A bad value of the ``search:`` section: ``key`` (under ``section``: ``search`` or ``search.stages``)
    and the ``problem``. :func:`search_from_config` names the file and line of ``search.<key>`` (or
    ``search.stages[i].<key>``) where it has them."""

    def __init__(self, section: str, key: str, problem: str) -> None:
        super().__init__(f"{section}: {key} {problem}" if section == "search.stages" else f"{section}.{key} {problem}")
        self.key, self.problem = key, problem


def _check_periods(section: str, key: str, n: int | None) -> None:
    if n is not None and not (isinstance(n, int) and n >= 2):
        raise _BadValue(section, key, f"must be an integer of at least 2 (periodicity compares the last two) or null, got {n!r}")


@dataclass(frozen=True)
class Stage:
    """One continuation stage of a start: its cost (``l2``, ``phase_free``, ``fourier``), the share
    of the start's evaluations it gets, and the target's scale (1 = full size)."""

    cost: str = "l2"
    share: float = 1.0
    target_scale: float = 1.0
    cost_options: dict = dataclasses.field(default_factory=dict)
    #: drive periods this stage simulates (it scores the last); None: ``simulation.n_periods``. Fewer
    #: make early stages cheaper; the refinement always scores ``simulation.n_periods``
    n_periods: int | None = None
    #: False: a trial design whose blocks overlap does not fail in this stage (MMA may pass through
    #: overlapping designs on its way); the refinement, the starts' final comparison and the
    #: verification keep ``simulation.max_overlap_mm``
    check_overlap: bool = True
    #: the weight of the overlap penalty in this stage's cost (see ``optimizer.overlap_penalty``, which
    #: a search does not use: the refinement and the comparisons score Eq. 1 alone); with
    #: ``check_overlap: false`` it steers MMA away from overlapping trial designs. 0: off
    overlap_penalty: float = 0.0

    def __post_init__(self) -> None:
        at = "search.stages"
        if self.cost not in COSTS:
            raise _BadValue(at, "cost", f"must be one of {sorted(COSTS)}, got {self.cost!r}")
        if not self.share > 0:
            raise _BadValue(at, "share", f"must be positive, got {self.share}")
        if not self.target_scale > 0:
            raise _BadValue(at, "target_scale", f"must be positive, got {self.target_scale}")
        _check_periods(at, "n_periods", self.n_periods)
        if not isinstance(self.check_overlap, bool):
            raise _BadValue(at, "check_overlap", f"must be true or false, got {self.check_overlap!r}")
        if not (isinstance(self.overlap_penalty, (int, float)) and not isinstance(self.overlap_penalty, bool) and self.overlap_penalty >= 0):
            raise _BadValue(at, "overlap_penalty", f"must be a weight >= 0, got {self.overlap_penalty!r}")


_RELAX_KEYS = ("bounds", "actuator")
_BOUND_KEYS = ("frequency_hz", "amplitude_mm")


def _check_relax(relax: object) -> None:
    """``search.relax``: a mapping of ``bounds`` (``frequency_hz``, ``amplitude_mm``: [low, high], both
    above 0) and ``actuator`` (true or false)."""
    if not isinstance(relax, dict) or not relax:
        raise _BadValue("search", "relax", f"must be a mapping with keys {list(_RELAX_KEYS)}, or null, got {relax!r}")
    if unknown := set(relax) - set(_RELAX_KEYS):
        raise _BadValue("search", "relax", f"has unknown keys {sorted(unknown)}; known: {list(_RELAX_KEYS)}")
    bounds = relax.get("bounds", {})
    if not isinstance(bounds, dict) or set(bounds) - set(_BOUND_KEYS):
        raise _BadValue("search", "relax.bounds", f"must be a mapping with keys among {list(_BOUND_KEYS)}, got {bounds!r}")
    for key, pair in bounds.items():
        ok = isinstance(pair, (list, tuple)) and len(pair) == 2 and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in pair)
        if not (ok and 0 < pair[0] < pair[1]):
            raise _BadValue("search", f"relax.bounds.{key}", f"must be a pair [low, high] with 0 < low < high, got {pair!r}")
    if not isinstance(relax.get("actuator", False), bool):
        raise _BadValue("search", "relax.actuator", f"must be true or false, got {relax['actuator']!r}")


def relaxed_problem(problem: PathProblem, relax: dict | None) -> PathProblem:
    """``problem`` under ``search.relax``'s wider drive bounds and actuator switch (``problem`` itself
    when ``relax`` is None); geometry, conditions and simulation stay the same, so a design vector of
    one is a design vector of the other."""
    if not relax:
        return problem
    o, bounds = problem.opt, relax.get("bounds", {})

    def pair(key: str, current: tuple[float, float] | None) -> tuple[float, float] | None:
        return current if key not in bounds else (float(bounds[key][0]), float(bounds[key][1]))

    opt = dataclasses.replace(o, frequency_bounds_hz=pair("frequency_hz", o.frequency_bounds_hz),
                              amplitude_bounds_mm=pair("amplitude_mm", o.amplitude_bounds_mm),
                              constraints=dataclasses.replace(o.constraints, actuator=relax.get("actuator", o.constraints.actuator)))
    return PathProblem(problem.scene, problem.conditions, opt, problem.sim)


@dataclass(frozen=True)
class SearchSettings:
    """The global search (see the module docstring). ``families`` maps rotating-squares parameters
    (``angle_deg`` deg, ``hinge_ratio``, ``spacing_mm`` mm) to lists of values; missing keys keep the
    config's design. ``start_maxeval`` MMA evaluations per start (over its stages); the refinement
    gets the rest of ``optimizer.maxeval``."""

    families: dict = dataclasses.field(default_factory=dict)
    n_frequencies: int = 16
    n_amplitudes: int = 6
    free_phase: bool = False
    starts: int = 3
    #: skip scan points within this many grid cells (in f and in A) of a point of the same family
    #: whose simulation failed: MMA started next to the cliff of overlapping or crushed blocks
    #: spends its evaluations on failed trial steps
    margin_cells: int = 0
    start_maxeval: int = 150
    stages: tuple[Stage, ...] = (Stage("l2"),)
    #: screening: MMA from this many distinct scan points (more than ``starts``), ``screen_maxeval``
    #: evaluations of the first stage's cost each; the ``starts`` best continue from there. The scan
    #: cost of a start design predicts poorly where MMA ends (geometry moves the resonances), a
    #: short MMA run predicts better. The candidates are the best scan point of each (family,
    #: frequency). 0: no screening, the ``starts`` best scan points start.
    screen_starts: int = 0
    screen_maxeval: int = 30
    #: the screening candidates come evenly from this many bands of the amplitude range (the best
    #: of each (family, frequency) within its band): the scan cost favours large amplitudes (a large
    #: wrong path scores better than a small one), basins at small amplitudes need their own share
    screen_amplitude_bands: int = 1
    #: drive periods of the scan's simulations (None: ``simulation.n_periods``)
    scan_periods: int | None = None
    #: False: scan points whose blocks overlap are scored, not skipped (see ``Stage.check_overlap``)
    scan_check_overlap: bool = True
    #: continuation in the rules: the scan, the screening and the starts solve a relaxed problem, a
    #: wider drive band (``bounds: {frequency_hz: [lo, hi], amplitude_mm: [lo, hi]}``) and/or the
    #: actuator's envelope on or off (``actuator: true|false``); each start's design is then projected
    #: into the config's bounds, and the starts' final comparison, the refinement and the result obey
    #: the config's own rules. None: the config's rules throughout
    relax: dict | None = None

    def __post_init__(self) -> None:
        at = "search"
        unknown = set(self.families) - set(FAMILY_KEYS)
        if unknown:
            raise _BadValue(at, "families", f"has unknown keys {sorted(unknown)}; known: {list(FAMILY_KEYS)}")
        for key, values in self.families.items():
            if not isinstance(values, (list, tuple)) or not values:
                raise _BadValue(at, f"families.{key}", f"must be a non-empty list, got {values!r}")
        for key in ("n_frequencies", "n_amplitudes", "starts"):
            if getattr(self, key) < 1:
                raise _BadValue(at, key, f"must be at least 1, got {getattr(self, key)}")
        if self.margin_cells < 0:
            raise _BadValue(at, "margin_cells", f"must be 0 or more, got {self.margin_cells}")
        if not self.stages:
            raise _BadValue(at, "stages", "must list at least one stage")
        if self.start_maxeval < len(self.stages):
            raise _BadValue(at, "start_maxeval", f"must give each of the {len(self.stages)} stages an evaluation, got {self.start_maxeval}")
        if self.screen_starts < 0:
            raise _BadValue(at, "screen_starts", f"must be 0 or more, got {self.screen_starts}")
        if self.screen_starts and self.screen_starts <= self.starts:
            raise _BadValue(at, "screen_starts", f"must exceed starts ({self.starts}) to screen, or be 0, got {self.screen_starts}")
        if self.screen_maxeval < 1:
            raise _BadValue(at, "screen_maxeval", f"must be at least 1, got {self.screen_maxeval}")
        _check_periods(at, "scan_periods", self.scan_periods)
        if not isinstance(self.scan_check_overlap, bool):
            raise _BadValue(at, "scan_check_overlap", f"must be true or false, got {self.scan_check_overlap!r}")
        if not isinstance(self.screen_amplitude_bands, int) or self.screen_amplitude_bands < 1:
            raise _BadValue(at, "screen_amplitude_bands", f"must be an integer of at least 1, got {self.screen_amplitude_bands!r}")
        if self.relax is not None:
            _check_relax(self.relax)

    @property
    def n_candidates(self) -> int:
        """How many distinct scan points start MMA (the screened ones, or the ``starts``)."""
        return max(self.starts, self.screen_starts)

    @property
    def mma_budget(self) -> int:
        """MMA evaluations of the screening and the starts (the refinement gets the rest)."""
        return self.screen_starts * self.screen_maxeval + self.starts * self.start_maxeval

    def family_list(self) -> list[dict]:
        """Every start family: the Cartesian product of the configured values (one empty family
        when none are configured: the config's own design)."""
        keys = [k for k in FAMILY_KEYS if k in self.families]
        return [dict(zip(keys, vals)) for vals in itertools.product(*(self.families[k] for k in keys))]

    def budgets(self) -> list[int]:
        """Evaluations per stage of one start (shares of ``start_maxeval``, each at least 1)."""
        total = sum(s.share for s in self.stages)
        out = [max(1, int(round(self.start_maxeval * s.share / total))) for s in self.stages]
        out[-1] = max(1, self.start_maxeval - sum(out[:-1]))
        return out


def search_from_config(spec: dict | None, source: ConfigFile | None = None) -> SearchSettings | None:
    """The ``search:`` section (None when absent); every key is checked. With the config file it came
    from (``source``, :func:`metarobo.config.load`), a bad value names its file and line like every other
    key: ``path:line: search.stages[1].check_overlap: must be true or false, got 0``."""
    if spec is None:
        return None
    if not isinstance(spec, dict):
        raise ConfigError(f"search must be a mapping, got {type(spec).__name__}")
    spec = dict(spec)
    known = set(SearchSettings.__dataclass_fields__)
    unknown = set(spec) - known
    if unknown:
        hints = [f"{k!r} (did you mean {m[0]!r}?)" if (m := difflib.get_close_matches(k, known, 1)) else repr(k) for k in sorted(unknown)]
        raise ConfigError(f"search: unknown keys {', '.join(hints)}; known: {sorted(known)}")
    stages = []
    for i, st in enumerate(spec.pop("stages", None) or [{"cost": "l2"}]):
        if not isinstance(st, dict) or set(st) - set(Stage.__dataclass_fields__):
            raise ConfigError(f"search.stages[{i}]: expected a mapping with keys {sorted(Stage.__dataclass_fields__)}, got {st!r}")
        try:
            stages.append(Stage(**st))
        except _BadValue as exc:
            if source is None:
                raise
            raise source.error(f"search.stages[{i}].{exc.key}", exc.problem) from None
    try:
        return SearchSettings(**spec, stages=tuple(stages))
    except TypeError as exc:
        raise ConfigError(f"search: {exc}") from exc
    except _BadValue as exc:
        if source is None:
            raise
        raise source.error(f"search.{exc.key}", exc.problem) from None


# ---------------------------------------------------------------------------- targets
def shifted_target(target: Target, shift: int, scale: float = 1.0) -> Target:
    """``target`` with its points rolled by ``shift`` (point ``i`` becomes the old point ``i - shift``:
    the curve starts ``shift`` samples later in drive phase) and scaled by ``scale`` about the rest position."""
    return Target(torch.roll(target.points, int(shift), 0) * float(scale), target.name)


def best_shift(path: torch.Tensor, target: Target) -> tuple[int, float]:
    """The cyclic shift of ``target`` that fits ``path (n, 2)`` best, and its Eq. 1 cost (mm)."""
    costs = shift_costs(path, target.points.to(path))
    k = int(costs.argmin())
    return k, float(costs[k])


# ---------------------------------------------------------------------------- the search
@dataclass
class SearchResult:
    """The winning start's problem (Eq. 1, full-size target at its drive phase) and its result,
    every history record of the search (in order, ``stage`` named), and the search's summary."""

    problem: PathProblem
    result: OptimizationResult
    records: list[dict]
    summary: dict


class _Search:
    """One search run in ``folder`` (``DIR/search``); see :func:`run_search`."""

    def __init__(self, problem: PathProblem, settings: SearchSettings, folder: Path, progress: bool, design_spec: dict,
                 cluster: ClusterSpec | None = None) -> None:
        if len(problem.conditions) > 1 and (problem.opt.optimize_frequency or problem.opt.optimize_amplitude):
            raise ConfigError("search with several conditions keeps each condition's drive (f, A) fixed: set optimizer.optimize_frequency"
                              " and optimizer.optimize_amplitude to false")
        if settings.families and design_type(design_spec) != "rotating_squares":
            raise ConfigError("search.families varies rotating-squares designs: set design.type to rotating_squares")
        o = problem.opt
        if (o.optimize_frequency and o.frequency_bounds_hz is None) or (o.optimize_amplitude and o.amplitude_bounds_mm is None):
            raise ConfigError("search: set optimizer.bounds for every optimised drive parameter (frequency_hz, amplitude_mm): the scan covers them")
        if settings.relax and len(problem.conditions) > 1:
            raise ConfigError("search.relax widens the drive bounds, but a search with several conditions keeps each drive fixed: remove it")
        #: the config's problem (the starts' final comparison, the refinement, the result) and the
        #: problem the scan, the screening and the starts solve (the same without ``search.relax``)
        self.final, self.problem = problem, relaxed_problem(problem, settings.relax)
        self.settings, self.folder, self.progress, self.design_spec = settings, folder, progress, design_spec
        self.cluster = cluster
        self.target = problem.conditions[0].target
        self.multi = len(problem.conditions) > 1
        folder.mkdir(parents=True, exist_ok=True)
        path = folder / _STATE
        self.state: dict = json.loads(path.read_text()) if path.exists() else {}

    def save(self) -> None:
        tmp = self.folder / (_STATE + ".tmp")
        tmp.write_text(json.dumps(self.state, indent=1))
        tmp.replace(self.folder / _STATE)

    # --- designs and problems
    def family_design(self, family: dict):
        base = self.problem.base
        if not family:
            return base
        rs = RotatingSquaresSection.of({**self.design_spec, **family})
        return rotating_squares(base.n_cols, base.n_rows, angle_deg=rs.angle_deg, spacing=rs.spacing_mm, hinge_ratio=rs.hinge_ratio)

    def conditions(self, start: dict, shift: Shift, scale: float = 1.0) -> list[Condition]:
        """The start's conditions with their targets shifted by ``shift`` and scaled by ``scale``: one
        condition at the start's (f, A), or, with several conditions, each at its own fixed drive."""
        if not self.multi:
            return [Condition(start["frequency_hz"], start["amplitude_mm"], shifted_target(self.target, int(shift), scale))]
        shifts = shift if isinstance(shift, list) else [int(shift)] * len(self.problem.conditions)
        return [dataclasses.replace(c, target=shifted_target(c.target, k, scale)) for c, k in zip(self.problem.conditions, shifts)]

    def start_problem(self, start: dict, stage: Stage, shift: Shift, maxeval: int, final: bool = False) -> PathProblem:
        """The MMA problem of ``start`` in ``stage``: the relaxed problem (``search.relax``), or with
        ``final`` the config's own rules."""
        p = self.final if final else self.problem
        design = self.family_design(start["family"])
        opt = dataclasses.replace(p.opt, cost=stage.cost, cost_options=stage.cost_options or p.opt.cost_options,
                                  maxeval=maxeval, frequency_scan=0, scan_starts=1,
                                  overlap_penalty=stage.overlap_penalty)
        sim = dataclasses.replace(p.sim, n_periods=stage.n_periods or p.sim.n_periods,
                                  max_overlap_mm=p.sim.max_overlap_mm if stage.check_overlap else None)
        return PathProblem(p.scene.replace(design=design), self.conditions(start, shift, stage.target_scale), opt, sim)

    # --- 1. scan
    def scan(self) -> list[dict]:
        from tqdm import tqdm

        path = self.folder / "scan.jsonl"
        records = load_history(path)
        done = {json.dumps(r["family"], sort_keys=True) for r in records}
        families = self.settings.family_list()
        todo = [fam for fam in families if json.dumps(fam, sort_keys=True) not in done]
        bar = tqdm(total=len(todo), desc="search: scan", unit="family", disable=not self.progress or not todo, dynamic_ncols=True)
        with session(self.cluster) as runner:  # on a cluster, each family is a task, its records appended as it arrives
            for _, new in runner.map(_scan_family, self, todo):
                with path.open("a") as fh:
                    fh.writelines(json.dumps(r) + "\n" for r in new)
                records += new
                bar.update(1)
        bar.close()
        order = {json.dumps(fam, sort_keys=True): i for i, fam in enumerate(families)}
        return sorted(records, key=lambda r: order.get(json.dumps(r["family"], sort_keys=True), len(order)))  # family order, however they arrived

    def _grid(self) -> tuple[np.ndarray, np.ndarray]:
        p, s = self.problem, self.settings
        i = p.n_geom
        f0, a0 = float(p.f0[0]), float(p.a0[0])
        fs = f0 * np.linspace(p.lower[i], p.upper[i], s.n_frequencies) if p.n_freq else np.array([f0])
        j = i + p.n_freq
        amps = a0 * np.linspace(p.lower[j], p.upper[j], s.n_amplitudes) if p.n_amp else np.array([a0])
        F, A = np.meshgrid(fs, amps, indexing="ij")
        return F.ravel(), A.ravel()

    def scan_family(self, family: dict) -> list[dict]:
        """Scan records of one family: every (f, A) grid point, scored without gradients, one batched
        simulation per frequency (so every period's samples are checked for overlapping blocks, as in
        an MMA evaluation, without the union of all frequencies' output times); with several
        conditions one record (:meth:`scan_conditions`)."""
        F, A = self._grid()
        base = {"family": family}
        try:
            design = self.family_design(family)
            probe = self.start_problem({"family": family, "frequency_hz": float(F[0]), "amplitude_mm": float(A[0])}, Stage(), 0, 1)
            probe.check_feasible_start()
        except (ConfigError, DesignError) as exc:
            return [{**base, "frequency_hz": float(f), "amplitude_mm": float(a), "cost_mm": None, "failed": f"start design refused: {exc}"}
                    for f, a in zip(F, A)]
        start = time.perf_counter()
        sim = self.problem.sim
        scene = self.problem.scene.replace(design=design)
        kwargs = sim.evaluation_args(probe.step(), max_energy_error=None, max_overlap_mm=None)  # judged per element below
        if self.multi:
            return [{**base, "frequency_hz": float(F[0]), "amplitude_mm": float(A[0]), **self.scan_conditions(scene, kwargs),
                     "wall_s": time.perf_counter() - start}]
        failed = np.ones(len(F), dtype=bool)
        shifts = torch.full((len(F), self.target.n_points), math.nan, dtype=torch.float64)
        drift = torch.full((len(F),), math.nan, dtype=torch.float64)
        limits = self._actuator_ok(torch.as_tensor(F), torch.as_tensor(A))
        for f in np.unique(F):
            k = np.flatnonzero((F == f) & limits)  # points beyond the actuator limits are not simulated
            if not k.size:
                continue
            with torch.no_grad():
                try:
                    ph = simulate_phases(scene, float(f), torch.as_tensor(A[k]), self.target.n_points,
                                         self.settings.scan_periods or sim.n_periods, **kwargs)
                except SimulationError:
                    continue  # every element of this frequency stays failed
                failed[k] = failed_elements(scene, ph.own_q, sim.max_overlap_mm if self.settings.scan_check_overlap else None).numpy()
                shifts[k] = shift_costs(ph.last.to(torch.float64), self.target.points.to(torch.float64))
                drift[k] = (ph.samples[:, -1] - ph.samples[:, -2]).norm(dim=-1).amax(-1).to(torch.float64)
        wall = (time.perf_counter() - start) / max(int(limits.sum()), 1)
        out = []
        for k, (f, a) in enumerate(zip(F, A)):
            rec = {**base, "frequency_hz": float(f), "amplitude_mm": float(a), "wall_s": wall if limits[k] else 0.0}
            if not limits[k]:
                rec.update(cost_mm=None, failed="outside the actuator limits (not simulated)")
            elif failed[k]:
                rec.update(cost_mm=None, failed="simulation failed (blocks overlapping or crushed past the contact barrier, or non-finite)")
            else:
                shift = int(shifts[k].argmin()) if self.settings.free_phase else 0
                rec.update(cost_mm=float(shifts[k, 0]), shift=shift, cost_shifted_mm=float(shifts[k, shift]),
                           periodicity_mm=float(drift[k]))
            out.append(rec)
        return out

    def scan_conditions(self, scene: Scene, kwargs: dict) -> dict:
        """The scan record's scores of one start design at every condition of a several-condition
        problem (one batched simulation): ``cost_mm`` the weighted sum of the conditions' Eq. 1 costs
        (mm), ``shift`` the per-condition target shifts (``free_phase``, else zeros) and
        ``cost_shifted_mm`` the weighted sum there, ``costs_shifted_mm`` per condition, the signed
        areas (mm^2, positive = CCW) and the periodicity (mm); or ``cost_mm: None`` and why. (The
        record's ``frequency_hz`` and ``amplitude_mm`` are the first condition's.)"""
        p = self.problem
        if not self._actuator_ok(p.f0, p.a0).all():
            return {"cost_mm": None, "failed": "outside the actuator limits (not simulated)"}
        with torch.no_grad():
            try:
                ph = simulate_phases(scene, p.f0, p.a0, self.target.n_points, self.settings.scan_periods or p.sim.n_periods, **kwargs)
            except SimulationError:
                ph = None
            if ph is None or failed_elements(scene, ph.own_q, p.sim.max_overlap_mm if self.settings.scan_check_overlap else None).any():
                return {"cost_mm": None, "failed": "simulation failed (blocks overlapping or crushed past the contact barrier, or non-finite)"}
        last = ph.last.to(torch.float64)
        costs = torch.stack([shift_costs(last[c], p.targets[c]) for c in range(len(p.conditions))])  # (C, n)
        shift = costs.argmin(1) if self.settings.free_phase else torch.zeros(len(p.conditions), dtype=torch.long)
        best = costs.gather(1, shift[:, None])[:, 0]
        return {"cost_mm": float(p.weights @ costs[:, 0]), "shift": shift.tolist(), "cost_shifted_mm": float(p.weights @ best),
                "costs_shifted_mm": best.tolist(), "signed_area_mm2": signed_area(last).tolist(),
                "periodicity_mm": float((ph.samples[:, -1] - ph.samples[:, -2]).norm(dim=-1).amax())}

    def _actuator_ok(self, f: torch.Tensor, a: torch.Tensor) -> np.ndarray:
        c = self.problem.opt.constraints
        if not c.actuator:
            return np.ones(f.numel(), dtype=bool)
        speed, accel = actuator_peaks(self.problem.signal_type, f, a)
        return ((speed <= c.max_speed_mm_s * (1 + c.tol)) & (accel <= c.max_accel_mm_s2 * (1 + c.tol))).numpy()

    def pick_starts(self, records: list[dict]) -> list[dict]:
        """The best distinct scan points: a point is skipped when an already chosen start of the same
        family lies within one grid cell of it in f and in A; when screening, when one of the same
        family, frequency and amplitude band is chosen (the candidates spread over the resonances,
        the axis along which MMA's outcome changes most), each band giving an equal share."""
        if "starts" in self.state:
            return self.state["starts"]
        F, A = self._grid()
        df = (np.ptp(F) / max(self.settings.n_frequencies - 1, 1)) or 1.0
        da = (np.ptp(A) / max(self.settings.n_amplitudes - 1, 1)) or 1.0
        m = self.settings.margin_cells
        crushed = [r for r in records if r["cost_mm"] is None and r.get("failed", "").startswith("simulation failed")]

        def within(a: dict, b: dict, cells: float) -> bool:
            return (a["family"] == b["family"] and abs(a["frequency_hz"] - b["frequency_hz"]) <= 1.01 * cells * df
                    and abs(a["amplitude_mm"] - b["amplitude_mm"]) <= 1.01 * cells * da)

        ok = sorted((r for r in records if r["cost_mm"] is not None and not (m and any(within(r, c, m) for c in crushed))),
                    key=lambda r: r["cost_shifted_mm"])
        s = self.settings
        bands = s.screen_amplitude_bands if s.screen_starts else 1
        edges = np.linspace(A.min(), A.max(), bands + 1)[1:-1]
        band = {id(r): int(np.searchsorted(edges, r["amplitude_mm"], side="right")) for r in ok}

        def taken(c: dict, r: dict) -> bool:  # screening: one candidate per family, frequency and amplitude band
            if s.screen_starts:
                return (c["family"] == r["family"] and abs(c["frequency_hz"] - r["frequency_hz"]) < 0.5 * df
                        and c["band"] == band[id(r)])
            return within(c, r, 1)

        chosen: list[dict] = []
        for b in range(bands):  # the candidates of each band: an equal share, the remainder to the first bands
            quota = s.n_candidates // bands + (b < s.n_candidates % bands)
            mine: list[dict] = []
            for r in (r for r in ok if band[id(r)] == b):
                if len(mine) == quota:
                    break
                if not any(taken(c, r) for c in chosen + mine):
                    mine.append({**{k: r[k] for k in ("family", "frequency_hz", "amplitude_mm", "shift", "cost_shifted_mm")}, "band": b})
            chosen += mine
        if not chosen:
            raise ConfigError(f"search: every one of the {len(records)} scan points failed or broke a constraint; widen the families or bounds")
        self.state["starts"] = chosen
        self.save()
        return chosen

    # --- 2. starts and 3. refinement
    def run_stage(self, name: str, start: dict, stage: Stage, shift: Shift, maxeval: int, x0: np.ndarray | None,
                  final: bool = False) -> dict:
        """One MMA stage (resumed from its history when it was interrupted); returns its state entry.
        ``final``: under the config's own rules, not the relaxed ones (the refinement)."""
        done = self.state.setdefault("stages", {})
        if name in done and done[name].get("complete"):
            return done[name]
        problem = self.start_problem(start, stage, shift, maxeval, final)
        hist = self.folder / f"{name}.jsonl"
        resume = bool(load_history(hist))
        try:
            res = optimize(problem, hist, resume=resume, progress=self.progress, x0=x0, label=f"search: {name}")
        except SimulationError as exc:  # its first evaluation failed: the start is infeasible
            return self.record_failed(name, str(exc), shift)
        entry = {"complete": not res.stop_reason.startswith("interrupted"), "x": res.x_best.tolist(), "cost_mm": res.cost_best_mm,
                 "stop_reason": res.stop_reason, "shift": shift, "n_evaluations": res.n_evaluations, "cost": stage.cost}
        done[name] = entry
        self.save()
        if not entry["complete"]:
            raise KeyboardInterrupt
        return entry

    def record_failed(self, name: str, why: str, shift: Shift) -> dict:
        """Stage ``name`` ends its start, failed (``why``): its state entry, saved."""
        entry = {"complete": True, "failed": why, "shift": shift}
        self.state.setdefault("stages", {})[name] = entry
        self.save()
        return entry

    def rephase(self, start: dict, x: np.ndarray | None, shift: Shift, final: bool = False) -> Shift:
        """The target shift that fits the start's current best path (``free_phase``), else ``shift``
        (with several conditions, one per condition); ``final``: ``x`` of the config's problem."""
        if not self.settings.free_phase or x is None:
            return shift
        problem = self.start_problem(start, Stage(check_overlap=False), shift, 1, final)  # the phase needs no overlap check
        with torch.no_grad():
            last = problem.evaluate(x, gradient=False).phases.last.to(torch.float64)
        shifts = [best_shift(last[c], cond.target)[0] for c, cond in enumerate(self.problem.conditions)]
        return shifts if self.multi else shifts[0]

    def remote(self, kind: str, jobs: list[tuple[int, dict]]) -> None:
        """On a cluster: each screening run (``kind`` "screen") or start (all its stages, "start") of
        ``jobs`` ((j, start)) as one task; the stages' state entries and histories are written here as
        each task returns, so the loops that follow find them complete. Without a cluster, or when
        nothing is left to run, nothing happens (the loops run them here)."""
        if self.cluster is None:
            return
        done = self.state.get("stages", {})
        todo = [(kind, j, start, self._histories(kind, j)) for j, start in jobs if not self._complete(kind, j, done)]
        if not todo:
            return
        from tqdm import tqdm

        label = {"screen": "screening runs", "start": "starts"}[kind]
        bar = tqdm(total=len(todo), desc=f"search: {label} on the cluster", unit="task", disable=not self.progress, dynamic_ncols=True)
        with session(self.cluster) as runner:
            for _, out in runner.map(_remote_stages, self, todo):
                for name, text in out["histories"].items():
                    tmp = self.folder / f"{name}.jsonl.tmp"
                    tmp.write_text(text)
                    tmp.replace(self.folder / f"{name}.jsonl")
                self.state.setdefault("stages", {}).update(out["stages"])
                ran = self.state.setdefault("cluster_tasks", {})  # the record of what ran on a cluster
                ran[kind] = ran.get(kind, 0) + 1
                self.save()
                bar.update(1)
        bar.close()

    def _stage_names(self, kind: str, j: int) -> list[str]:
        return [f"screen{j}"] if kind == "screen" else [f"start{j}_stage{k}" for k in range(len(self.settings.stages))]

    def _complete(self, kind: str, j: int, done: dict) -> bool:
        """Whether the job's stages are complete (a start that failed in a stage ends there)."""
        for name in self._stage_names(kind, j):
            entry = done.get(name, {})
            if not entry.get("complete"):
                return False
            if "failed" in entry:
                return True
        return True

    def _histories(self, kind: str, j: int) -> dict[str, str]:
        """The histories the job's stages have here (an interrupted stage resumes from its own on the worker)."""
        paths = {name: self.folder / f"{name}.jsonl" for name in self._stage_names(kind, j)}
        return {name: path.read_text() for name, path in paths.items() if path.exists()}

    def screen(self, starts: list[dict]) -> list[int]:
        """Indices of the starts that go on: all without screening, else the ``starts`` whose short
        MMA run of the first stage's cost (``screen{j}``) reached the lowest cost (failed ones last)."""
        s = self.settings
        if not s.screen_starts:
            return list(range(len(starts)))
        if "screened" in self.state:
            return self.state["screened"]
        self.remote("screen", list(enumerate(starts)))
        costs = []
        for j, start in enumerate(starts):
            entry = self.screen_run(j, start)
            costs.append(entry.get("cost_mm", math.inf) if "failed" not in entry else math.inf)
        keep = sorted(np.argsort(costs, kind="stable")[: s.starts].tolist())
        self.state["screened"] = keep
        self.save()
        return keep

    def screen_run(self, j: int, start: dict) -> dict:
        """Screening run ``j``: the first stage's cost for ``screen_maxeval`` evaluations from the start."""
        return self.run_stage(f"screen{j}", start, self.settings.stages[0], start.get("shift", 0), self.settings.screen_maxeval, None)

    def run_start(self, j: int, start: dict) -> dict | None:
        """All stages of start ``j`` (from its screening result when screened); its final Eq. 1
        result on the full-size target (None if it failed)."""
        screened = self.state.get("stages", {}).get(f"screen{j}", {})
        x, shift = (np.asarray(screened["x"]), screened["shift"]) if "x" in screened else (None, start.get("shift", 0))
        for k, (stage, budget) in enumerate(zip(self.settings.stages, self.settings.budgets())):
            name = f"start{j}_stage{k}"
            if not self.state.get("stages", {}).get(name, {}).get("complete"):  # a finished stage keeps the phase it ran with
                try:
                    shift = self.rephase(start, x, shift)
                except SimulationError as exc:  # the last stage's design fails over this stage's periods (e.g. crushed after period 20)
                    self.record_failed(name, f"its start design fails: {exc}", shift)
                    return None
            entry = self.run_stage(name, start, stage, shift, budget, x)
            if "failed" in entry:
                return None
            x, shift = np.asarray(entry["x"]), entry["shift"]
        stage_cost = entry["cost_mm"]
        start, x = self.into_config_bounds(start, x)
        try:
            shift = self.rephase(start, x, shift, final=True)
            problem = self.start_problem(start, Stage(), shift, 1, final=True)
            with torch.no_grad():
                ev = problem.evaluate(x, gradient=False)
        except SimulationError as exc:  # e.g. its blocks overlap, after stages without the check: it cannot win
            self.state.setdefault("final_failed", {})[str(j)] = str(exc)
            self.save()
            return None
        return {"start": j, "x": x.tolist(), "shift": shift, "cost_mm": ev.cost_mm, "violation": problem.violation(x), "stage_cost_mm": stage_cost,
                "final_start": start}

    def into_config_bounds(self, start: dict, x: np.ndarray) -> tuple[dict, np.ndarray]:
        """A start and its design vector ``x`` of the relaxed problem (``search.relax``) as a start of
        the config's problem and its vector there: the drive's f and A clipped into the config's
        bounds (a design at 25.75 Hz goes on from the band's 25 Hz), the vector rescaled to the start's
        clipped (f, A), since the vector holds f and A relative to its start. Unchanged without ``relax``."""
        if self.final is self.problem:
            return start, x
        p, o = self.start_problem(start, Stage(), 0, 1), self.final.opt
        _, f, a = p.unpack(torch.as_tensor(x))
        f_band, a_band = o.frequency_bounds_hz or (-math.inf, math.inf), o.amplitude_bounds_mm or (-math.inf, math.inf)
        moved = {**start, "frequency_hz": float(np.clip(start["frequency_hz"], *f_band)), "amplitude_mm": float(np.clip(start["amplitude_mm"], *a_band))}
        final = self.start_problem(moved, Stage(), 0, 1, final=True)
        y = np.array(x, dtype=float)
        i = p.n_geom
        if p.n_freq:
            y[i] = float(np.clip(float(f[0]), *f_band)) / float(final.f0[0])
            i += 1
        if p.n_amp:
            y[i] = float(np.clip(float(a[0]), *a_band)) / float(final.a0[0])
        return moved, np.clip(y, final.lower, final.upper)


def _scan_family(search: _Search, family: dict) -> list[dict]:
    """One task of the scan: :meth:`_Search.scan_family`."""
    return search.scan_family(family)


def _remote_stages(search: _Search, job: tuple[str, int, dict, dict[str, str]]) -> dict:
    """One task of :meth:`_Search.remote`: screening run or start ``j`` in a scratch folder of the
    worker (seeded with the job's histories); its stages' state entries and histories."""
    kind, j, start, histories = job
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        for name, text in histories.items():
            (folder / f"{name}.jsonl").write_text(text)
        local = copy.copy(search)
        local.folder, local.progress, local.cluster, local.state = folder, False, None, copy.deepcopy(search.state)
        if kind == "screen":
            local.screen_run(j, start)
        else:
            local.run_start(j, start)
        stages = local.state.get("stages", {})
        names = [name for name in local._stage_names(kind, j) if name in stages]
        return {"stages": {name: stages[name] for name in names},
                "histories": {name: (folder / f"{name}.jsonl").read_text() for name in names if (folder / f"{name}.jsonl").exists()}}


def run_search(problem: PathProblem, settings: SearchSettings, folder: str | Path, design_spec: dict | None = None,
               progress: bool = True, cluster: ClusterSpec | None = None) -> SearchResult:
    """Scan, multi-start MMA and refinement of ``problem`` (its ``optimizer.maxeval`` is the total
    of MMA evaluations; scan simulations are counted apart); writes and resumes ``folder``.
    ``design_spec`` is the config's ``design:`` section (the families vary its parameters). On a
    ``cluster`` (:mod:`metarobo.cluster`) each start family's scan, each screening run and each MMA start
    (all its stages) is one task; the refinement runs here."""
    t0 = time.perf_counter()
    s = _Search(problem, settings, Path(folder), progress, design_spec or {"type": DEFAULT_DESIGN_TYPE}, cluster)
    if settings.mma_budget >= problem.opt.maxeval:
        screening = f"{settings.screen_starts} screened x screen_maxeval {settings.screen_maxeval} and " if settings.screen_starts else ""
        raise ConfigError(f"search: {screening}{settings.starts} starts x start_maxeval {settings.start_maxeval} leave nothing of"
                          f" optimizer.maxeval ({problem.opt.maxeval}) for the refinement")
    scan = s.scan()
    starts = s.pick_starts(scan)
    tol = problem.opt.constraints.tol
    kept = s.screen(starts)
    s.remote("start", [(j, starts[j]) for j in kept])
    finals = [r for j in kept if (r := s.run_start(j, starts[j])) is not None]
    if not finals:
        ended = s.state.get("final_failed", {})
        why = "all failed at their first evaluation"
        if ended:
            why = (f"{len(ended)} ended on a design that fails the final check (e.g. blocks overlapping after stages without the"
                   f" overlap check)" + (", the others failed at their first evaluation" if len(ended) < len(kept) else ""))
        raise ConfigError(f"search: no start gave a valid design: of the {len(kept)} starts, {why} (see {folder}/{_STATE})")
    best = min(finals, key=lambda r: (r["violation"] > tol, r["cost_mm"]))
    start = best["final_start"]  # the winning start, its drive inside the config's bounds
    used = sum(e.get("n_evaluations", 0) for e in s.state["stages"].values())
    entry = s.run_stage("refine", start, Stage("l2"), best["shift"], max(1, problem.opt.maxeval - used), np.asarray(best["x"]), final=True)
    final_problem = s.start_problem(start, Stage("l2"), best["shift"], problem.opt.maxeval, final=True)
    records = _all_records(Path(folder), s.state["stages"])
    x_best = np.asarray(entry["x"])
    with torch.no_grad():
        c_best = final_problem.evaluate(x_best, gradient=False).cost_mm
    n_scan = len(scan)
    summary = {
        "n_families": len(settings.family_list()),
        "n_scan_simulations": n_scan,
        "n_scan_failed": sum(r["cost_mm"] is None for r in scan),
        "scan_best_mm": min((r["cost_shifted_mm"] for r in scan if r["cost_mm"] is not None), default=None),
        "starts": [{**st, "screen_mm": s.state["stages"].get(f"screen{j}", {}).get("cost_mm"),
                    "result_mm": next((f["cost_mm"] for f in finals if f["start"] == j), None),
                    **({"relaxed_result_mm": next((f["stage_cost_mm"] for f in finals if f["start"] == j), None)} if settings.relax else {})}
                   for j, st in enumerate(starts)],
        **({"relax": settings.relax} if settings.relax else {}),
        "winner": {"start": best["start"], **starts[best["start"]], "target_shift": best["shift"],
                   "target_phase_shift_rad": _phase_rad(best["shift"], problem.conditions[0].target.n_points)},
        "n_mma_evaluations": len(records),
        "wall_s": time.perf_counter() - t0,
    }
    try:  # the config's own start design at its own (f, A): what the search is measured against
        c_start = problem.evaluate(problem.x0, gradient=False).cost_mm
    except SimulationError as exc:
        c_start = math.nan
        summary["config_start_failed"] = str(exc)
    result = OptimizationResult(x_best, c_start, c_best, len(records),
                                sum(r.get("wall_s", 0.0) for r in scan) + sum(r["wall_s"] for r in records),
                                entry.get("stop_reason", ""), records)
    return SearchResult(final_problem, result, records, summary)


def _phase_rad(shift: Shift, n_points: int) -> float | list[float]:
    """The drive phase (rad) of a target shift of ``n_points`` points (one per condition for a list)."""
    return [2 * math.pi * k / n_points for k in shift] if isinstance(shift, list) else 2 * math.pi * shift / n_points


def _all_records(folder: Path, stages: dict) -> list[dict]:
    """Every MMA record of the search in stage order, numbered through, each naming its stage."""
    out = []
    for name in stages:
        for r in load_history(folder / f"{name}.jsonl"):
            out.append({**r, "eval": len(out), "stage": name})
    return out

