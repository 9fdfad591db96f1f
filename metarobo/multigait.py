"""Multi-gait search: one design, two drive conditions, two paths (thesis Outlook, SI sections 7-8).

The problem is the multi-condition :class:`~metarobo.optimize.PathProblem` of a config such as
``experiments/multigait.yaml`` (a CW ellipse at 14 Hz and a CCW ellipse at 18 Hz, A = 2 mm, the
manufacturability constraints of the path tools; only the corners vary). Two searches start from
the same design:

* :func:`simulator_only`: NLopt MMA on the simulator's autograd gradients (``optimize``); with
  ``search.simulator_only.global_search`` (the keys of a path search, :mod:`metarobo.search`) first
  a batched scan of start families, multi-start MMA with continuation and a refinement
  (:func:`metarobo.search.run_search` on the several-condition problem, drives fixed).
* :func:`surrogate_assisted`: (1) screen ``n_screen`` feasible candidates drawn like the surrogate's
  training designs and rank them by the surrogate's multi-gait cost; (2) from the best
  ``n_starts``, run MMA on the surrogate (its gradients, the same constraints) over the amplitudes
  of the smooth corner-offset modes the training designs are drawn from, each within ``trust_mm``
  (so the designs stay in the family the surrogate knows); (3) verify the
  ``n_verify`` best surrogate optima with the simulator (both conditions batched per design); (4) refine the best verified design
  with ``refine_maxeval`` simulator-gradient MMA evaluations (``optimize`` resumed from a history
  that holds the verified design). Costs reported are always the simulator's.

Wall times count everything a search does after its inputs exist; the surrogate's one-off dataset
generation and training are reported apart (they are reused by every later search on this scene).
The surrogate (:mod:`metarobo.surrogate`) is loaded from a checkpoint; training it is ``training/``'s job.
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from metarobo.cluster import ambient_cluster, gather
from metarobo.errors import ConfigError
from metarobo.optimize import PathProblem, append_history, optimize
from metarobo.paths import shift_costs, signed_area, simulate_phases
from metarobo.search import SearchSettings, run_search, search_from_config, shifted_target
from metarobo.surrogate import Family, cosine_modes, draw_family_candidates, expected_layout, feasible, load_experiment, load_surrogate

__all__ = [
    "SearchResult",
    "SurrogateSearchSettings",
    "directions_ok",
    "family_problem",
    "global_search_settings",
    "search_settings",
    "simulate_designs",
    "simulator_only",
    "smooth_basis",
    "surrogate_assisted",
    "surrogate_costs",
    "surrogate_mma",
    "verify",
]


@dataclass
class SearchResult:
    """Outcome of one search: the simulator-verified costs (mm) per condition, signed areas (mm^2,
    positive = CCW), whether every condition's path turns the target's way, the design vector,
    wall and CPU time (s), simulator evaluations, a log of stages, the verified last-period
    paths ``(C, n, 2)`` mm and the problem ``x`` belongs to when it is not the config's (a global
    search's winning start family, its targets at the chosen drive phases)."""

    x: np.ndarray
    costs_mm: list[float]
    signed_area_mm2: list[float]
    direction_ok: bool
    wall_s: float
    cpu_s: float
    n_simulations: int
    stages: list[dict] = field(default_factory=list)
    paths_mm: np.ndarray | None = None
    problem: PathProblem | None = None

    def summary(self, problem: PathProblem) -> dict:
        names = [c.target.name + f"_{'cw' if _target_sign(problem, i) < 0 else 'ccw'}" for i, c in enumerate(problem.conditions)]
        out = {"cost_total_mm": float(np.dot(problem.weights.numpy(), self.costs_mm)), "costs_mm": dict(zip(names, self.costs_mm)),
               "signed_area_mm2": dict(zip(names, self.signed_area_mm2)), "direction_ok": self.direction_ok,
               "wall_s": self.wall_s, "cpu_s": self.cpu_s, "n_simulations": self.n_simulations, "stages": self.stages,
               "constraint_violation": problem.violation(self.x)}
        for i in range(len(self.costs_mm)):
            key = "cost_cw_mm" if _target_sign(problem, i) < 0 else "cost_ccw_mm"
            out.setdefault(key, self.costs_mm[i])
        return out


@dataclass(frozen=True)
class SurrogateSearchSettings:
    """``search.surrogate_assisted`` keys: checkpoint (path), surrogate_config (path), n_screen,
    n_starts, surrogate_maxeval (MMA evaluations per start), trust_mm (bound on each smooth-mode
    amplitude around a start, mm), smooth_modes (modes per grid axis), n_verify, corrections
    (output-corrected surrogate rounds after verification, each verifying one surrogate optimum
    per radius of correction_trust_mm in one simulator batch), correction_modes (modes per grid axis
    the corrected rounds move; 0: every corner coordinate; default smooth_modes), refine_maxeval
    (simulator MMA evaluations after that), seed (of the screened candidates; chunk i of
    screen_batch candidates is drawn with seed + 100000 i), screen_batch (candidates drawn and
    predicted per chunk when screening), families (each candidate is searched in the box
    around its own start family's design, the families of the surrogate config's dataset, as the
    simulator-only global search does; False: every candidate in the box of the config's start
    design), free_phase (each gait's target drive phase is the cyclic shift that fits the path
    best: chosen on the surrogate to screen and before its MMA, on the simulator when verifying;
    corrections and refinement keep the verified best's phases)."""

    checkpoint: str
    surrogate_config: str
    n_screen: int = 2048
    n_starts: int = 4
    surrogate_maxeval: int = 100
    trust_mm: float = 0.4
    n_verify: int = 4
    corrections: int = 0
    correction_trust_mm: tuple[float, ...] = (0.05, 0.1, 0.2)
    refine_maxeval: int = 3
    seed: int = 1
    smooth_modes: int = 3
    correction_modes: int | None = None
    screen_batch: int = 4096
    families: bool = False
    free_phase: bool = False

    def __post_init__(self) -> None:
        object.__setattr__(self, "correction_trust_mm", tuple(float(t) for t in self.correction_trust_mm))
        if self.corrections < 0 or not self.correction_trust_mm or min(self.correction_trust_mm) <= 0:
            raise ConfigError("search.surrogate_assisted: corrections must be >= 0 and correction_trust_mm a list of positive radii (mm)")


def search_settings(cfg: dict) -> tuple[int, SurrogateSearchSettings | None]:
    """(simulator-only MMA evaluations, surrogate-assisted settings) from a config's ``search:``
    (None without a ``search.surrogate_assisted`` section)."""
    spec = dict(cfg.get("search", {}) or {})
    if set(spec) - {"simulator_only", "surrogate_assisted"}:
        raise ConfigError(f"search: unknown keys {sorted(set(spec) - {'simulator_only', 'surrogate_assisted'})}")
    sim = dict(spec.get("simulator_only", {}) or {})
    if spec.get("surrogate_assisted") is None:
        return int(sim.get("maxeval", 10)), None
    sur = dict(spec["surrogate_assisted"])
    if "checkpoint" not in sur or "surrogate_config" not in sur:
        raise ConfigError("search.surrogate_assisted needs 'checkpoint' and 'surrogate_config'")
    base = Path(cfg.get("_base_dir", "."))
    for key in ("checkpoint", "surrogate_config"):
        p = Path(sur[key])
        sur[key] = str(p if p.is_absolute() else base / p)
    unknown = set(sur) - set(SurrogateSearchSettings.__dataclass_fields__)
    if unknown:
        raise ConfigError(f"search.surrogate_assisted: unknown keys {sorted(unknown)}")
    return int(sim.get("maxeval", 10)), SurrogateSearchSettings(**sur)


def global_search_settings(cfg: dict) -> SearchSettings | None:
    """``search.simulator_only.global_search`` of a multi-gait config (None when absent)."""
    sim = (cfg.get("search", {}) or {}).get("simulator_only", {}) or {}
    return search_from_config(sim.get("global_search"))


def _target_sign(problem: PathProblem, i: int) -> float:
    return float(torch.sign(signed_area(problem.targets[i])))


def directions_ok(problem: PathProblem, areas: list[float]) -> bool:
    """Every condition's path turns the way its target does (signed areas, mm^2)."""
    return all(a * _target_sign(problem, i) > 0 for i, a in enumerate(areas))


def verify(problem: PathProblem, xs: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Simulator costs ``(K, C)`` mm, signed areas ``(K, C)`` mm^2 and last-period paths
    ``(K, C, n, 2)`` mm of K design vectors: one simulation of all K x C (design, condition) pairs
    batched (float64, the problem's step; designs checked by :meth:`PathProblem.checked_unpack`).

    Inside :func:`metarobo.cluster.ambient` (``metarobo multigait --cluster``) each design (its C
    conditions) is one task on that cluster when all K designs share their frequencies (the output
    times and steps, and with them the numbers, are then those of the one batch); designs of
    different frequencies stay one task."""
    K = len(xs)
    last = simulate_designs(problem, [problem.checked_unpack(torch.as_tensor(x, dtype=torch.float64)) for x in xs])
    costs = torch.stack([_costs(problem, last[k]) for k in range(K)])
    areas = torch.stack([signed_area(last[k]) for k in range(K)])
    return costs.numpy(), areas.numpy(), last.numpy()


def simulate_designs(problem: PathProblem, designs: list[tuple]) -> torch.Tensor:
    """Last-period paths ``(K, C, n, 2)`` mm of K unpacked designs ``(design, f, A)`` at the
    problem's C conditions, all in one batched simulation with the problem's step (see :func:`verify`)."""
    K, C = len(designs), len(problem.conditions)
    corners, fs, amps = [], [], []
    for design, f, a in designs:
        corners.append(design.corners.expand(C, *design.corners.shape[-3:]))
        fs.append(torch.as_tensor(f, dtype=torch.float64).expand(C))
        amps.append(torch.as_tensor(a, dtype=torch.float64).expand(C))
    cluster = ambient_cluster()
    apart = cluster is not None and all(torch.equal(f, fs[0]) for f in fs)
    groups = [[k] for k in range(K)] if apart else [list(range(K))]
    batches = [(torch.cat([corners[k] for k in g]), torch.cat([fs[k] for k in g]), torch.cat([amps[k] for k in g])) for g in groups]
    n = problem.conditions[0].target.n_points
    problem.step()  # fixed here, once, before the tasks take copies of the problem
    return torch.cat(gather(cluster, _verify_batch, problem, batches)).reshape(K, C, n, 2)


def _verify_batch(problem: PathProblem, batch: tuple[torch.Tensor, torch.Tensor, torch.Tensor]) -> torch.Tensor:
    """One task of :func:`verify`: corners ``(B, n, 4, 2)`` mm at ``(B,)`` Hz and mm in one
    simulation -> last-period paths ``(B, n_points, 2)`` mm (float64)."""
    corners, f, a = batch
    with torch.no_grad():
        ph = simulate_phases(problem.scene.replace(design=problem.base.with_corners(corners)), f, a, problem.conditions[0].target.n_points,
                             problem.sim.n_periods, **problem.sim.evaluation_args(problem.step()))
    return ph.last.to(torch.float64)


def _best_verified(problem: PathProblem, costs: np.ndarray, areas: np.ndarray) -> tuple[np.ndarray, np.ndarray, int]:
    """Weighted totals ``(K,)`` mm, direction checks ``(K,)`` and the index of the best of K
    verified designs (the lowest total among those turning the right way, if any)."""
    totals = costs @ problem.weights.numpy()
    ok = np.array([directions_ok(problem, a.tolist()) for a in areas])
    return totals, ok, int(np.argmin(np.where(ok, totals, totals + 1e6)))


def _costs(problem: PathProblem, last: torch.Tensor) -> torch.Tensor:
    from metarobo.paths import COSTS

    return COSTS[problem.opt.cost](last, problem.targets.to(last), **problem.opt.cost_options)


class _VerifiedLog:
    """``verified.jsonl``: every design a surrogate-assisted search verified with the simulator,
    in the optimiser's record format (eval, cost_mm, costs_mm, violation, x, plus the stage), so
    a dataset can draw from it (``dataset.history``: new training data where the surrogate's
    optima lie). A rerun in the same folder starts the file afresh (it belongs to the search)."""

    def __init__(self, problem: PathProblem, path: Path) -> None:
        self.problem, self.path, self.n = problem, path, 0
        path.write_text("")

    def add(self, stage: str, xs: np.ndarray, costs: np.ndarray, totals: np.ndarray) -> None:
        recs = [{"eval": self.n + i, "cost_mm": float(t), "costs_mm": [float(v) for v in c], "violation": self.problem.violation(x),
                 "stage": stage, "x": np.asarray(x).tolist()} for i, (x, c, t) in enumerate(zip(xs, costs, totals))]
        append_history(self.path, recs)
        self.n += len(recs)


def _clock() -> tuple[float, float]:
    return time.perf_counter(), time.process_time()


def simulator_only(problem: PathProblem, out: Path, progress: bool = True, search: SearchSettings | None = None,
                   design_spec: dict | None = None) -> SearchResult:
    """MMA on simulator gradients from the problem's start, or, with ``search``, the global search
    (:func:`metarobo.search.run_search` in ``out/search``, resumable; ``design_spec`` the config's
    ``design:`` section whose parameters its families vary; inside :func:`metarobo.cluster.ambient`
    its scan, screening runs and starts are tasks on that cluster); the final design re-verified."""
    t0, c0 = _clock()
    if search is None:
        res = optimize(problem, out / "history.jsonl", progress=progress)
        final, n_scan = problem, 0
        stages = [{"stage": "simulator MMA", "evaluations": res.n_evaluations, "stop_reason": res.stop_reason, "wall_s": res.wall_s}]
    else:
        found = run_search(problem, search, out / "search", design_spec=design_spec, progress=progress, cluster=ambient_cluster())
        res, final, n_scan = found.result, found.problem, found.summary["n_scan_simulations"]
        (out / "history.jsonl").write_text("")  # every MMA record of the search, numbered through (rewritten on a rerun)
        append_history(out / "history.jsonl", found.records)
        stages = [{"stage": "global search", **found.summary}]
    costs, areas, paths = verify(final, res.x_best[None])
    t1, c1 = _clock()
    return SearchResult(res.x_best, costs[0].tolist(), areas[0].tolist(), directions_ok(final, areas[0].tolist()), t1 - t0, c1 - c0,
                        res.n_evaluations + n_scan + 1, stages, paths[0], None if final is problem else final)


def surrogate_paths(module, problem: PathProblem, corners: torch.Tensor) -> torch.Tensor:
    """Surrogate last-period paths ``(K, C, n, 2)`` mm of designs ``(K, n, 4, 2)`` at the problem's conditions."""
    K, C = corners.shape[0], len(problem.conditions)
    f = problem.f0.to(torch.float32).repeat(K)
    a = problem.a0.to(torch.float32).repeat(K)
    return module.predict_mm(corners.to(torch.float32).repeat_interleave(C, 0), f, a).reshape(K, C, -1, 2).double()


def surrogate_costs(module, problem: PathProblem, corners: torch.Tensor, offset: torch.Tensor | None = None) -> torch.Tensor:
    """Surrogate costs ``(K, C)`` mm of designs ``(K, n, 4, 2)`` at the problem's conditions;
    ``offset`` ``(C, n, 2)`` mm is added to every predicted path (the output correction of
    :func:`surrogate_assisted`)."""
    pred = surrogate_paths(module, problem, corners)
    return _costs(problem, pred if offset is None else pred + offset)


def _objective(module, problem: PathProblem, corners: torch.Tensor, offset: torch.Tensor | None = None) -> torch.Tensor:
    """Weighted surrogate multi-gait cost ``(K,)`` mm of designs ``(K, n, 4, 2)``."""
    return (problem.weights * surrogate_costs(module, problem, corners, offset)).sum(-1)


def _screen(module, problem: PathProblem, s: SurrogateSearchSettings) -> list[tuple[PathProblem, np.ndarray]]:
    """The ``n_starts`` best of ``n_screen`` candidates (drawn like the surrogate's training designs,
    meeting the constraints, inside the box) by surrogate cost, each as (its problem, its design
    vector). Without ``families`` and ``free_phase`` every problem is ``problem``; with ``families``
    a candidate's problem is its start family's (that design as the start, the box and the
    hinge-length ratio around it), with ``free_phase`` its targets are shifted to the surrogate
    path's best drive phase per gait."""
    exp = load_experiment(s.surrogate_config)
    drawn = [draw_family_candidates(exp, min(s.screen_batch, s.n_screen - i), s.seed + 100_000 * (i // s.screen_batch))
             for i in range(0, s.n_screen, s.screen_batch)]  # in chunks of screen_batch (memory), each chunk its own seed
    corners = torch.as_tensor(np.concatenate([c for c, _ in drawn]))
    fam_idx = np.concatenate([f for _, f in drawn])
    fams = exp.data.families(exp.scene_cfg)
    if not s.families:
        keep = feasible(problem.base.with_corners(corners), problem.base, problem.opt.constraints)
        corners, fam_idx = corners[keep], fam_idx[keep.numpy()]
    chunks = [corners[i : i + s.screen_batch] for i in range(0, len(corners), s.screen_batch)]
    with torch.no_grad():
        if s.free_phase:  # each gait at the cyclic shift of its target that fits the predicted path best
            costs = torch.cat([_shift_costs(problem, surrogate_paths(module, problem, c)) for c in chunks])  # (K, C, n)
            shifts = costs.argmin(-1)
            total = (problem.weights * costs.gather(-1, shifts[..., None])[..., 0]).sum(-1)
        else:  # the problem's own cost at its targets
            total = torch.cat([_objective(module, problem, c) for c in chunks])
    out: list[tuple[PathProblem, np.ndarray]] = []
    for i in torch.argsort(total).tolist():
        if len(out) == s.n_starts:
            break
        own = family_problem(problem, fams[int(fam_idx[i])] if s.families else None, shifts[i].tolist() if s.free_phase else None)
        x = np.concatenate([((corners[i].reshape(-1) - own.theta0) / own.opt.scale_mm).numpy(), own.x0[own.n_geom :]])
        if ((x >= own.lower) & (x <= own.upper)).all() and (not s.families or own.violation(x) <= own.opt.constraints.tol):
            out.append((own, x))
    return out


def _shift_costs(problem: PathProblem, paths: torch.Tensor) -> torch.Tensor:
    """Eq. 1 costs ``(K, C, n)`` mm of paths ``(K, C, n, 2)`` against every cyclic shift of each condition's target (no gradient)."""
    with torch.no_grad():
        return torch.stack([shift_costs(paths[:, c], problem.targets[c].to(paths)) for c in range(len(problem.conditions))], 1)


def family_problem(problem: PathProblem, family: Family | None = None, shifts: list[int] | None = None) -> PathProblem:
    """``problem`` started from a rotating-squares start family's design (None: its own start; the
    box and the hinge-length ratio are then around that design), each condition's target rolled
    by its shift of ``shifts`` (:func:`metarobo.search.shifted_target`; None: as they are)."""
    if family is None and shifts is None:
        return problem
    scene = problem.scene if family is None else problem.scene.replace(design=family.design(problem.base))
    conds = problem.conditions if shifts is None else [dataclasses.replace(c, target=shifted_target(c.target, k)) for c, k in zip(problem.conditions, shifts)]
    return PathProblem(scene, list(conds), problem.opt, problem.sim)


def _verify_mixed(problem: PathProblem, starts: list[tuple[PathProblem, np.ndarray]], free_phase: bool):
    """Verify designs of several problems (start families, target phases) in one batched simulation
    with the smallest of their steps: (costs ``(K, C)`` mm, signed areas ``(K, C)`` mm^2, paths
    ``(K, C, n, 2)`` mm, each design's problem). With ``free_phase`` each gait's target is
    re-shifted to the simulated path's best drive phase (the problem returned carries that)."""
    host = min((p for p, _ in starts), key=lambda p: p.step())
    last = simulate_designs(host, [p.checked_unpack(torch.as_tensor(x, dtype=torch.float64)) for p, x in starts])
    problems = []
    for k, (p, _) in enumerate(starts):
        if free_phase:
            shifts = _shift_costs(problem, last[k : k + 1])[0].argmin(-1).tolist()
            p = PathProblem(p.scene, [dataclasses.replace(c, target=shifted_target(c.target, j)) for c, j in zip(problem.conditions, shifts)],
                            p.opt, p.sim)
        problems.append(p)
    costs = torch.stack([_costs(problems[k], last[k]) for k in range(len(starts))])
    areas = torch.stack([signed_area(last[k]) for k in range(len(starts))])
    return costs.numpy(), areas.numpy(), last.numpy(), problems


def smooth_basis(problem: PathProblem, n_modes: int) -> np.ndarray:
    """``(n_geom, 8 n_modes^2)`` map from smooth-mode amplitudes (mm) to the scaled design vector:
    cosine modes ``cos(pi p x) cos(pi q y)`` (p, q < n_modes) over the grid, one per corner
    coordinate channel, each with peak 1 mm (the modes the training designs are drawn from).
    ``n_modes`` 0: every corner coordinate on its own (the identity, in mm)."""
    if n_modes == 0:
        return np.eye(problem.n_geom) / problem.opt.scale_mm

    modes = cosine_modes(problem.base.n_cols, problem.base.n_rows, n_modes)  # (M, n_blocks)
    return np.einsum("mb,ck->bcmk", modes, np.eye(8)).reshape(problem.base.n_blocks * 8, -1) / problem.opt.scale_mm


def _surrogate_mma(module, problem: PathProblem, x0: np.ndarray, s: SurrogateSearchSettings, offset: torch.Tensor | None = None,
                   trust_mm: float | None = None, n_modes: int | None = None) -> tuple[np.ndarray, float]:
    """MMA on the surrogate objective (paths plus ``offset``, if given) from ``x0`` over the
    smooth-mode amplitudes (``smooth_basis``, each within ``+-trust_mm``, default the settings'),
    so the designs stay in the family the surrogate was trained on; ``n_modes`` overrides the
    settings' ``smooth_modes``; constraints and bounds of the problem as in the simulator search.
    Returns (best x, surrogate cost)."""

    def objective(xt: torch.Tensor) -> torch.Tensor:
        design, _, _ = problem.unpack(xt)
        return _objective(module, problem, design.corners[None], offset)[0]

    basis = smooth_basis(problem, s.smooth_modes if n_modes is None else n_modes)
    return surrogate_mma(problem, x0, objective, basis, s.trust_mm if trust_mm is None else trust_mm, s.surrogate_maxeval)


def surrogate_mma(problem: PathProblem, x0: np.ndarray, objective, basis: np.ndarray, trust_mm: float, maxeval: int,
                  free_tail: bool = False) -> tuple[np.ndarray, float]:
    """NLopt MMA on a differentiable surrogate ``objective`` (a function of the full scaled design
    vector, a tensor, returning a scalar tensor) from ``x0``: the corners move along ``basis``
    (``(n_geom, m)``, e.g. :func:`smooth_basis`) with each amplitude within ``+-trust_mm``; with
    ``free_tail`` the drive entries of the vector (frequency, amplitude factors) vary too, within the
    problem's bounds, else they stay at ``x0``'s. The problem's constraints hold as in the simulator
    search. Returns (the best feasible x inside the bounds, its objective value; ``x0``, inf if none)."""
    import nlopt

    n, m = problem.n_geom, basis.shape[1]
    tail0 = np.asarray(x0[n:], dtype=float)
    best = {"x": np.asarray(x0, dtype=float).copy(), "f": math.inf}

    def full(c: np.ndarray) -> np.ndarray:
        return np.concatenate([x0[:n] + basis @ c[:m], c[m:] if free_tail else tail0])

    def f_obj(c: np.ndarray, grad: np.ndarray) -> float:
        x = full(c)
        xt = torch.tensor(x, requires_grad=True)
        total = objective(xt)
        if grad.size:
            (g,) = torch.autograd.grad(total, xt)
            g = g.numpy()
            grad[:m] = basis.T @ g[:n]
            if free_tail:
                grad[m:] = g[n:]
        value = float(total.detach())
        inside = bool(((x >= problem.lower - 1e-12) & (x <= problem.upper + 1e-12)).all())
        if value < best["f"] and inside and problem.violation(x) <= problem.opt.constraints.tol:
            best.update(x=x.copy(), f=value)
        return value

    def constraints(result: np.ndarray, c: np.ndarray, grad: np.ndarray) -> None:
        g, jac = problem.constraints(full(c), gradient=grad.size > 0)
        result[:] = g
        if grad.size:
            grad[:, :m] = jac[:, :n] @ basis
            if free_tail:
                grad[:, m:] = jac[:, n:]

    lo, hi = np.full(m, -trust_mm), np.full(m, trust_mm)
    c0 = np.zeros(m)
    if free_tail:
        lo, hi, c0 = np.concatenate([lo, problem.lower[n:]]), np.concatenate([hi, problem.upper[n:]]), np.concatenate([c0, tail0])
    opt = nlopt.opt(nlopt.LD_MMA, len(c0))
    opt.set_lower_bounds(lo)
    opt.set_upper_bounds(hi)
    opt.set_maxeval(maxeval)
    opt.set_ftol_rel(1e-8)
    opt.set_min_objective(f_obj)
    if problem.constraint_names:
        opt.add_inequality_mconstraint(constraints, [problem.opt.constraints.tol] * len(problem.constraint_names))
    try:
        opt.optimize(np.clip(c0, lo, hi))
    except (nlopt.RoundoffLimited, RuntimeError):
        pass  # keep the best feasible point found so far
    return best["x"], best["f"]


def _refine(problem: PathProblem, x: np.ndarray, cost: float, violation: float, out: Path, maxeval: int, progress: bool):
    """``refine_maxeval`` new designs from simulator MMA steps from ``x``: ``optimize`` resumed
    from a history whose only record is the verified design (so MMA starts there; its first
    evaluation re-evaluates ``x`` with the gradient, hence ``refine_maxeval + 1`` evaluations)."""
    history = out / "history.jsonl"
    history.write_text("")
    append_history(history, [{"eval": 0, "cost_mm": cost, "costs_mm": [], "violation": violation, "periodicity": [], "wall_s": 0.0,
                              "x": np.asarray(x).tolist()}])
    refine = PathProblem(problem.scene, problem.conditions, dataclasses.replace(problem.opt, maxeval=maxeval + 2), problem.sim)
    refine.dt = problem.step()
    return optimize(refine, history, resume=True, progress=progress)


def surrogate_assisted(problem: PathProblem, s: SurrogateSearchSettings, out: Path, progress: bool = True) -> SearchResult:
    """Screen on the surrogate, optimise on the surrogate, verify in one simulator batch, refine
    with the simulator (see the module docstring). The result's ``problem`` is the best design's
    (its start family and target phases) when that is not ``problem``."""
    t0, c0 = _clock()
    n = problem.conditions[0].target.n_points
    exp = load_experiment(s.surrogate_config)
    expected = dataclasses.replace(expected_layout(exp), n_cols=problem.base.n_cols, n_rows=problem.base.n_rows, n_points=n)
    module = load_surrogate(s.checkpoint, expected)
    stages = []

    def stage(name: str, **info) -> None:
        stages.append({"stage": name, "wall_s": time.perf_counter() - t0, **info})

    screened = _screen(module, problem, s)
    start = problem
    if s.free_phase:  # the config's start at the surrogate's best phases
        with torch.no_grad():
            shifts0 = _shift_costs(problem, surrogate_paths(module, problem, problem.base.corners[None]))[0].argmin(-1).tolist()
        start = family_problem(problem, None, shifts0)
    starts = [(start, problem.x0), *screened]
    stage("screen", candidates=s.n_screen, starts=len(starts))
    optima = sorted(((p, *_surrogate_mma(module, p, x, s)) for p, x in starts), key=lambda r: r[2])
    stage("surrogate MMA", starts=len(starts), surrogate_cost_best_mm=optima[0][2])
    picked = [(p, x) for p, x, _ in optima[: s.n_verify]]
    xs = np.stack([x for _, x in picked])
    if s.families or s.free_phase:
        costs, areas, paths, owns = _verify_mixed(problem, picked, s.free_phase)
    else:
        costs, areas, paths = verify(problem, xs)
        owns = [problem] * len(xs)
    totals, ok, pick = _best_verified(problem, costs, areas)
    log = _VerifiedLog(problem, out / "verified.jsonl")
    log.add("simulator verification", xs, costs, totals)
    stage("simulator verification", designs=len(xs), costs_total_mm=totals.tolist(), directions_ok=ok.tolist())
    n_sims = len(xs)
    best = owns[pick]  # the problem the best design belongs to (start family, target phases)
    x_best, best_costs, best_areas, best_paths = xs[pick], costs[pick], areas[pick], paths[pick]
    best_ok, best_total = bool(ok[pick]), float(totals[pick])
    scale = 1.0
    for r in range(s.corrections):
        # output space mapping: the surrogate plus its error at the best verified design, which
        # makes it exact there; optimise that within a few radii, verify all in one batch
        design, _, _ = best.unpack(torch.as_tensor(x_best, dtype=torch.float64))
        with torch.no_grad():
            offset = torch.as_tensor(best_paths) - surrogate_paths(module, best, design.corners[None])[0]
        cands = np.stack([_surrogate_mma(module, best, x_best, s, offset, scale * t, s.correction_modes)[0] for t in s.correction_trust_mm])
        c_costs, c_areas, c_paths = verify(best, cands)
        n_sims += len(cands)
        c_totals, c_ok, j = _best_verified(best, c_costs, c_areas)
        log.add(f"corrected surrogate {r + 1}", cands, c_costs, c_totals)
        improved = (c_ok[j] and not best_ok) or (c_ok[j] == best_ok and c_totals[j] < best_total)
        if improved:
            x_best, best_costs, best_areas, best_paths = cands[j], c_costs[j], c_areas[j], c_paths[j]
            best_ok, best_total = bool(c_ok[j]), float(c_totals[j])
        else:
            scale *= 0.5  # the corrected model was not trusted that far: look closer
        stage(f"corrected surrogate {r + 1}", designs=len(cands), costs_total_mm=c_totals.tolist(), directions_ok=c_ok.tolist(),
              accepted=bool(improved), trust_scale=scale)
    if s.refine_maxeval > 0:
        res = _refine(best, x_best, best_total, best.violation(x_best), out, s.refine_maxeval, progress)
        n_sims += res.n_evaluations - 1
        if res.cost_best_mm < best_total:
            rc, ra, rp = verify(best, res.x_best[None])
            n_sims += 1
            if directions_ok(best, ra[0].tolist()) or not best_ok:
                x_best, best_costs, best_areas, best_paths = res.x_best, rc[0], ra[0], rp[0]
        stage("simulator refinement", evaluations=res.n_evaluations - 1, stop_reason=res.stop_reason)
    t1, c1 = _clock()
    return SearchResult(x_best, best_costs.tolist(), best_areas.tolist(), directions_ok(best, best_areas.tolist()), t1 - t0, c1 - c0, n_sims,
                        stages, best_paths, None if best is problem else best)
