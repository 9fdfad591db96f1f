"""Benchmark routines behind ``metarobo bench``: they measure and return numbers, print nothing."""

from __future__ import annotations

import statistics
import time

import torch

from metarobo.scene import load_config, scene_from_config
from metarobo.simulate import simulate, simulation_options
from metarobo.system import System

__all__ = ["effect_costs", "speed", "time_call"]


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
    scene = scene_from_config(load_config(config))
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
    for term in system.terms:
        rows[term.name] = per_call(loop(lambda term=term: term.force(kin, out)))
    rows["rhs (total)"] = per_call(loop(lambda: system.rhs(t, z, p, False)))
    return rows


def speed(config: str, repeats: int = 3) -> dict:
    """Forward and value+gradient time (median of ``repeats``) of a config's simulation, gradient of
    the endeffector's mean squared displacement w.r.t. all corners, f and A."""
    cfg = load_config(config)
    scene = scene_from_config(cfg)
    opts = simulation_options(cfg, scene)
    opts["energy"] = False
    first = time.perf_counter()
    ref = simulate(scene, **opts)
    first = time.perf_counter() - first
    fwd = time_call(lambda: simulate(scene, **opts), repeats=repeats, warmup=0)

    def grad_run():
        corners = scene.design.corners.clone().requires_grad_(True)
        sig = scene.drives[0].signal
        f = torch.tensor(float(sig.frequency_hz), dtype=torch.float64, requires_grad=True)
        a = torch.tensor(float(sig.amplitude_mm), dtype=torch.float64, requires_grad=True)
        sc = scene.replace(design=scene.design.with_corners(corners), drives=(scene.drives[0].__class__(scene.drives[0].block, type(sig)(f, a), scene.drives[0].direction_deg),))
        tr = simulate(sc, **opts)
        (tr.endeffector_path() ** 2).mean().backward()
        return corners.grad, f.grad, a.grad

    grad = time_call(grad_run, repeats=repeats, warmup=0)
    d = ref.diagnostics
    return {
        "solver": d["solver"],
        "dt_s": d["dt_s"],
        "n_force_evals": d["n_force_evals"],
        "first_call_s": first,
        "forward_s": statistics.median(fwd),
        "gradient_s": statistics.median(grad),
        "threads": torch.get_num_threads(),
    }
