"""Benchmark routines behind ``metarobo bench``: they measure and return numbers, print nothing."""

from __future__ import annotations

import dataclasses
import hashlib
import os
import statistics
import time
from pathlib import Path

import torch

from metarobo.bench.accuracy import differentiable_scene
from metarobo.config import load, load_checked
from metarobo.native import verlet as native_verlet
from metarobo.options import Checks, Solver
from metarobo.scene import scene_from_config
from metarobo.simulate import simulate
from metarobo.system import System

__all__ = ["VERLET_CFL", "effect_costs", "interleaved", "reference_path", "speed", "time_call"]


def time_call(fn, repeats: int = 5, warmup: int = 1) -> list[float]:
    """Wall times (s) of ``repeats`` calls after ``warmup`` untimed ones."""
    for _ in range(warmup):
        fn()
    out = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t0)
    return out


def effect_costs(config: str, batch: int = 1, n_calls: int = 300) -> dict[str, float]:
    """Microseconds per force evaluation of each listed effect, plus kinematics and the whole rhs."""
    scene = scene_from_config(load_checked(config, "experiment"))
    system = System(scene)
    nz = system.dofs.n_z
    g = torch.Generator().manual_seed(0)
    z = (torch.rand(batch, nz, generator=g, dtype=system.dtype) - 0.5) * 0.1
    p = torch.zeros_like(z)
    t = torch.tensor(0.01, dtype=system.dtype)
    ex = system.state_at(t, z, p)
    kin = system.kinematics(t, ex)
    out = torch.zeros_like(kin.q)

    def per_call(fn) -> float:
        return 1e6 * statistics.median(time_call(fn, repeats=5)) / n_calls

    def loop(fn):
        return lambda: [fn() for _ in range(n_calls)]

    rows = {"kinematics": per_call(loop(lambda: system.kinematics(t, ex)))}
    for i, term in enumerate(system.terms):
        rows[term.name] = per_call(loop(lambda i=i: system.term_force(i, kin, out)))
    rows["rhs (total)"] = per_call(loop(lambda: system.rhs(t, z, p, False)))
    return rows


def reference_path(config: str, scene, opts: dict) -> torch.Tensor:
    """Endeffector path (B, n_t, 2) mm of the config's scene solved by float64 dopri8 at
    rtol = atol = 1e-11, cached under ``$XDG_CACHE_HOME/metarobo`` (keyed by the config text and
    the package version) since it takes about a minute."""
    from metarobo import __version__

    text = Path(config).read_text()
    key = hashlib.sha256(f"{__version__}\n{text}\n{opts['t_end']}\n{opts['saveat'].n_out}".encode()).hexdigest()[:16]
    cache = Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "metarobo" / f"reference_{key}.pt"
    if cache.exists():
        return torch.load(cache)
    ref_opts = {**opts, "solver": Solver("dopri8", rtol=1e-11, atol=1e-11), "dtype": torch.float64, "compile": False}
    path = simulate(scene, **ref_opts).endeffector_path().detach()
    cache.parent.mkdir(parents=True, exist_ok=True)
    tmp = cache.with_suffix(".tmp")
    torch.save(path, tmp)
    tmp.replace(cache)
    return path


def interleaved(a, b, repeats: int) -> tuple[float, float, float]:
    """Median wall times (s) of calls ``a`` and ``b`` timed in alternation after one untimed call
    of each, and the median of the per-pair ratios b / a: a slow spell of a shared machine then
    hits both sides of a pair instead of one side of the ratio."""
    a(), b()
    ta, tb = [], []
    for _ in range(repeats):
        ta += time_call(a, repeats=1, warmup=0)
        tb += time_call(b, repeats=1, warmup=0)
    return statistics.median(ta), statistics.median(tb), statistics.median(y / x for x, y in zip(ta, tb))


def _perturbed(scene, n: int, jitter_mm: float = 0.1, seed: int = 0):
    """``n`` designs: the scene's with every corner moved by U[-jitter, jitter] mm."""
    g = torch.Generator().manual_seed(seed)
    c = scene.design.corners
    noise = (torch.rand((n, *c.shape), generator=g, dtype=c.dtype) * 2 - 1) * jitter_mm
    return scene.replace(design=scene.design.with_corners(c.unsqueeze(0) + noise))


#: the comparison every speed run times in alternation with its own solver: Verlet at this dt * omega_max
VERLET_CFL = 1.9


def speed(config: str, repeats: int = 5, compile: bool = True, batch: int = 64, cfl: float | None = None, backend: str = "auto",
          solver: str | None = None) -> dict:
    """Forward and value+gradient wall time (medians of ``repeats`` calls after a first, which is
    reported separately as it pays any compilation) of a config's simulation, timed in alternation
    with the same run by Verlet at cfl :data:`VERLET_CFL` (``verlet_*``; see :func:`interleaved`); the
    gradient is of the endeffector's mean squared displacement w.r.t. all corners, f and A. Also the
    endeffector error (mm) of both against :func:`reference_path`, their steps, the medians of the
    per-pair ratios of Verlet's time to this run's (``verlet_forward_ratio``, ``verlet_gradient_ratio``:
    above 1 where this run is faster), and the cost of
    ``batch`` designs in one call over one design, in float64 and float32 (``batch`` 0 skips them;
    timed in alternation). ``solver`` and ``cfl`` override the config's solver and dt * omega_max
    (ValueError naming the limit for a cfl at or beyond the solver's stability limit). ``backend``
    "torch" times the torch path (compiled unless ``compile`` is False) where the native run and
    adjoint would otherwise run (:func:`metarobo.simulate.simulate`)."""
    cfg = load(config, "experiment")
    scene = scene_from_config(cfg.data)
    opts = {**cfg.simulation("simulate").simulate_args(scene), "checks": Checks(energy=False, max_energy_error=None), "compile": compile,
            "backend": backend}
    run_solver = dataclasses.replace(opts["solver"], **({"name": solver} if solver else {}), **({"cfl": cfl} if cfl is not None else {}))
    limit = run_solver.spec.stable_cfl
    if run_solver.dt is None and limit and not run_solver.cfl < limit:
        raise ValueError(f"cfl {run_solver.cfl:g} is at or beyond {run_solver.name}'s stability limit (dt * omega_max < {limit:g})")
    opts["solver"] = run_solver
    verlet = {**opts, "solver": Solver("verlet", cfl=VERLET_CFL)}

    def forward(sc, dtype=torch.float64, o=opts):
        return lambda: simulate(sc, **{**o, "dtype": dtype})

    def gradient(o=opts):
        def run():
            sc, leaves = differentiable_scene(scene)
            (simulate(sc, **o).endeffector_path() ** 2).mean().backward()
            return [x.grad for x in leaves]
        return run

    first_fwd = time_call(forward(scene), repeats=1, warmup=0)[0]
    fwd, v_fwd, fwd_ratio = interleaved(forward(scene), forward(scene, o=verlet), repeats)
    ref = reference_path(config, scene, opts)
    traj, v_traj = simulate(scene, **opts), simulate(scene, **verlet)
    err, v_err = (float((t.endeffector_path() - ref).norm(dim=-1).max()) for t in (traj, v_traj))
    first_grad = time_call(gradient(), repeats=1, warmup=0)[0]
    grad, v_grad, grad_ratio = interleaved(gradient(), gradient(verlet), repeats)
    ratios = {}
    if batch:
        many = _perturbed(scene, batch)
        system = System(many)
        native = backend != "torch" and native_verlet.applies(system, run_solver.name, False)
        ratios["batch_kernels"] = [f"native {run_solver.name} run"] if native else system.fused_terms()
        for name, dtype in (("", torch.float64), ("_float32", torch.float32)):
            single, batched, ratio = interleaved(forward(scene, dtype), forward(many, dtype), repeats)
            ratios[f"batch{batch}_over_single{name}"] = ratio
            ratios[f"forward{name}_s" if name else "forward_float64_s"] = single
            ratios[f"forward_batch{batch}{name or '_float64'}_s"] = batched
    d = traj.diagnostics
    return {
        "solver": d["solver"],
        "cfl": run_solver.cfl,
        "dt_s": d["dt_s"],
        "omega_max_rad_s": d["omega_max_rad_s"],
        "n_steps": d["n_steps"],
        "n_force_evals": d["n_force_evals"],
        "compile": compile and not d["native"],
        "native": d["native"],
        "forward_s": fwd,
        "gradient_s": grad,
        "error_mm": err,
        "first_call_s": first_fwd,
        "first_call_gradient_s": first_grad,
        "verlet_cfl": VERLET_CFL,
        "verlet_forward_s": v_fwd,
        "verlet_gradient_s": v_grad,
        "verlet_n_steps": v_traj.diagnostics["n_steps"],
        "verlet_n_force_evals": v_traj.diagnostics["n_force_evals"],
        "verlet_error_mm": v_err,
        "verlet_forward_ratio": fwd_ratio,
        "verlet_gradient_ratio": grad_ratio,
        **ratios,
        "repeats": repeats,
        "threads": torch.get_num_threads(),
    }
