"""Surrogate-assisted velocity search of the floor walker (issue 20; docs/surrogate.md 'Walker velocity').

The problem is :class:`metarobo.walker.VelocityProblem` of a velocity config
(``experiments/walker_velocity.yaml``: corners within ``max_shift_mm`` of the start design, f within
the config's bounds, A fixed, the manufacturability constraints, cost minus the mean forward
velocity plus ``optimizer.overlap_penalty`` times the overlap penetration). The surrogate
(``dataset.quantity: walker_velocity``, layout :data:`~metarobo.surrogate.model.WALKER_OUTPUTS`)
predicts the velocity (mm/s) and the penetration (mm) of (corners, f). The search:

1. screen ``n_screen`` designs drawn like the training designs (inside the box, meeting the
   constraints), each at a uniform f within the bounds, by the surrogate's cost;
2. MMA on the surrogate from the ``n_starts`` best and the config's start (corners along
   :func:`metarobo.multigait.smooth_basis` within ``trust_mm``, f free; the problem's constraints);
3. verify the ``n_verify`` best surrogate optima with the simulator in one batch
   (:func:`metarobo.walker.velocity_batch`) and keep the best by the simulator's cost;
4. refine it with ``refine_maxeval`` evaluations of simulator MMA (:func:`metarobo.optimize.optimize`
   from that design; its first evaluation is the verified design as a single run, so every
   velocity reported is a single run's, comparable with ``metarobo optimize-velocity``).

A constant offset (the multi-gait search's output correction) does not move the optimum of a
scalar objective; the correction here is the simulator's: choosing by verified cost and refining on
simulator gradients. Wall times count everything after the checkpoint exists; generating the data
and training are the surrogate's one-off cost, reported apart.
"""

from __future__ import annotations

import copy
import dataclasses
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from metarobo.errors import ConfigError
from metarobo.multigait import smooth_basis, surrogate_mma
from metarobo.optimize import best_record, optimize
from metarobo.surrogate import draw_candidates, expected_layout, load_experiment, load_surrogate
from metarobo.walker import VelocityProblem, velocity_batch

__all__ = ["WalkerSurrogateSettings", "surrogate_velocity_search", "walker_search_settings"]


@dataclass(frozen=True)
class WalkerSurrogateSettings:
    """``search:`` of a walker-velocity surrogate config: checkpoint (path, relative to that config),
    n_screen (candidates screened on the surrogate), n_starts (surrogate MMA starts besides the
    config's start), surrogate_maxeval (MMA evaluations per start), trust_mm (bound on each
    smooth-mode amplitude around a start, mm), smooth_modes (cosine modes per grid axis; 0: every
    corner coordinate), n_verify (surrogate optima simulated in one batch), refine_maxeval
    (simulator MMA evaluations from the best verified design), seed (of the screened designs and
    their frequencies), screen_batch (candidates per surrogate call)."""

    checkpoint: str
    n_screen: int = 4096
    n_starts: int = 4
    surrogate_maxeval: int = 60
    trust_mm: float = 0.3
    smooth_modes: int = 3
    n_verify: int = 6
    refine_maxeval: int = 40
    seed: int = 1
    screen_batch: int = 2048

    def __post_init__(self) -> None:
        counts = {k: getattr(self, k) for k in ("n_screen", "n_starts", "surrogate_maxeval", "n_verify", "screen_batch")}
        if min(counts.values()) < 1 or self.refine_maxeval < 0 or not self.trust_mm > 0 or self.smooth_modes < 0:
            raise ConfigError(f"search: need n_screen, n_starts, surrogate_maxeval, n_verify, screen_batch >= 1, refine_maxeval >= 0,"
                              f" trust_mm > 0 (mm), smooth_modes >= 0; got {counts}, refine_maxeval {self.refine_maxeval},"
                              f" trust_mm {self.trust_mm}, smooth_modes {self.smooth_modes}")


def walker_search_settings(surrogate_config: str | Path) -> tuple[object, WalkerSurrogateSettings]:
    """(the experiment, its ``search:`` settings) of a walker-velocity surrogate config; the checkpoint
    path resolved against the config's folder."""
    from metarobo.config import load_checked

    exp = load_experiment(surrogate_config)
    if exp.data.quantity != "walker_velocity":
        raise ConfigError(f"{surrogate_config}: a surrogate-assisted velocity search needs a 'dataset.quantity: walker_velocity' surrogate config")
    cfg = load_checked(surrogate_config, "surrogate")
    spec = dict(cfg.get("search") or {})
    if "checkpoint" not in spec:
        raise ConfigError(f"{surrogate_config}: 'search.checkpoint' (the trained surrogate) is missing")
    p = Path(spec["checkpoint"])
    spec["checkpoint"] = str(p if p.is_absolute() else Path(cfg["_base_dir"]) / p)
    return exp, WalkerSurrogateSettings(**spec)


def _check_same_problem(exp, problem: VelocityProblem) -> None:
    """The surrogate's scene config must be the search's problem: same start design, box, frequency
    range, horizon, samples per period and overlap weight."""
    d = exp.data
    f_lo, f_hi = float(problem.f0[0] * problem.lower[-1]), float(problem.f0[0] * problem.upper[-1])
    same = (torch.allclose(exp.reference.corners, problem.base.corners), d.max_shift_mm == problem.opt.max_shift_mm,
            abs(d.frequency_hz[0] - f_lo) < 1e-6 and abs(d.frequency_hz[1] - f_hi) < 1e-6, d.n_periods == problem.sim.n_periods,
            d.n_points == problem.conditions[0].target.n_points, problem.n_freq == 1 and problem.n_amp == 0)
    if not all(same):
        raise ConfigError("the surrogate config's dataset does not describe this velocity problem (start design, max_shift_mm, frequency"
                          f" bounds [{f_lo:g}, {f_hi:g}] Hz, n_periods, n_points, f optimised and A fixed must agree; checks {same})")


def surrogate_cost(module, problem: VelocityProblem, corners: torch.Tensor, frequency_hz: torch.Tensor) -> torch.Tensor:
    """The problem's cost ``(K,)`` on the surrogate for designs ``(K, n, 4, 2)`` mm at ``(K,)`` Hz:
    minus the predicted velocity (mm/s) plus ``overlap_penalty`` times the predicted penetration (mm, clamped at 0)."""
    k = len(corners)
    out = module.predict_outputs(corners.to(torch.float32), frequency_hz.to(torch.float32).reshape(k),
                                 problem.a0.to(torch.float32).expand(k)).double()
    return -out[:, 0] + problem.opt.overlap_penalty * out[:, 1].clamp_min(0.0)


def _vector(problem: VelocityProblem, corners: torch.Tensor, frequency_hz: float) -> np.ndarray:
    return np.concatenate([((corners.reshape(-1).double() - problem.theta0) / problem.opt.scale_mm).numpy(), [frequency_hz / float(problem.f0[0])]])


def surrogate_velocity_search(problem: VelocityProblem, exp, s: WalkerSurrogateSettings, out: Path, progress: bool = True,
                              callback: Callable[[int, object], None] | None = None) -> dict:
    """Screen, optimise on the surrogate, verify in one batch, refine on the simulator (module
    docstring). Writes ``out/history.jsonl`` (the refinement's single runs) and returns the result:
    start / final velocity (mm/s, the final one the best feasible single run by penalised cost), f
    (Hz), the stages with their wall times (s), simulator evaluations (batched designs counted one
    each), wall time (s). ``callback`` is passed to :func:`~metarobo.optimize.optimize`."""
    t0 = time.perf_counter()
    _check_same_problem(exp, problem)
    module = load_surrogate(s.checkpoint, expected_layout(exp))
    stages: list[dict] = []

    def stage(name: str, **info) -> None:
        stages.append({"stage": name, "wall_s": time.perf_counter() - t0, **info})

    # 1. screen
    rng = np.random.default_rng([s.seed, 20])
    f_lo, f_hi = float(problem.f0[0] * problem.lower[-1]), float(problem.f0[0] * problem.upper[-1])
    corners = torch.as_tensor(np.concatenate([draw_candidates(exp, min(s.screen_batch, s.n_screen - i), s.seed + 100_000 * (i // s.screen_batch))
                                              for i in range(0, s.n_screen, s.screen_batch)]))
    freqs = torch.as_tensor(rng.uniform(f_lo, f_hi, size=len(corners)))
    with torch.no_grad():
        cost = torch.cat([surrogate_cost(module, problem, corners[i : i + s.screen_batch], freqs[i : i + s.screen_batch])
                          for i in range(0, len(corners), s.screen_batch)])
    starts = [problem.x0]
    for i in torch.argsort(cost).tolist():
        if len(starts) > s.n_starts:
            break
        x = _vector(problem, corners[i], float(freqs[i]))
        if ((x >= problem.lower) & (x <= problem.upper)).all() and problem.violation(x) <= problem.opt.constraints.tol:
            starts.append(x)
    stage("screen", candidates=len(corners), starts=len(starts), surrogate_cost_best=float(cost.min()))

    # 2. surrogate MMA from every start (corners along the smooth modes, f free)
    basis = smooth_basis(problem, s.smooth_modes)

    def objective(xt: torch.Tensor) -> torch.Tensor:
        design, f, _ = problem.unpack(xt)
        return surrogate_cost(module, problem, design.corners[None], f)[0]

    optima = sorted((surrogate_mma(problem, x, objective, basis, s.trust_mm, s.surrogate_maxeval, free_tail=True) for x in starts),
                    key=lambda r: r[1])
    optima = [(x, c) for x, c in optima if np.isfinite(c)][: s.n_verify] or [(problem.x0, float("nan"))]
    stage("surrogate MMA", starts=len(starts), surrogate_costs=[c for _, c in optima])

    # 3. verify in one simulator batch
    xs = np.stack([x for x, _ in optima])
    unpacked = [problem.unpack(torch.as_tensor(x)) for x in xs]
    ver = velocity_batch(problem, torch.cat([d.corners.reshape(1, *d.corners.shape[-3:]) for d, _, _ in unpacked]),
                         torch.cat([f.reshape(1) for _, f, _ in unpacked]))
    sim_cost = np.where(ver["valid"], -ver["velocity_mm_s"] + problem.opt.overlap_penalty * ver["overlap_mm"], np.inf)
    pick = int(np.argmin(sim_cost))
    stage("simulator verification", designs=len(xs), velocity_mm_s=ver["velocity_mm_s"].tolist(), overlap_mm=ver["overlap_mm"].tolist(),
          surrogate_velocity_mm_s=[float(-c) for _, c in optima], picked=pick)

    # 4. refine on the simulator from the best verified design (its first evaluation: that design, a single run)
    refine = copy.copy(problem)  # the same problem (step, scene) with the refinement's budget
    refine.opt = dataclasses.replace(problem.opt, maxeval=max(s.refine_maxeval, 1))
    res = optimize(refine, out / "history.jsonl", progress=progress, x0=xs[pick], label="refine", callback=callback)
    best = best_record(res.history, problem.opt.constraints.tol)
    stage("simulator refinement", evaluations=res.n_evaluations, stop_reason=res.stop_reason)
    _, f, a = problem.unpack(torch.as_tensor(res.x_best))
    return {"velocity_verified_mm_s": None if res.history[0]["cost_mm"] is None else -res.history[0]["costs_mm"][0],
            "velocity_final_mm_s": -best["costs_mm"][0], "overlap_penalty_final_mm": best.get("overlap_penalty_mm", 0.0),
            "frequency_hz": float(f[0]), "amplitude_mm": float(a[0]), "n_evaluations": res.n_evaluations + len(xs),
            "n_simulator_runs": res.n_evaluations + 1, "stop_reason": res.stop_reason, "wall_s": time.perf_counter() - t0, "stages": stages,
            "x_best": res.x_best}
