"""The outputs of ``metarobo simulate``: ``trajectory.npz``, ``result.json`` (timings, solver, energy
check, contact and overlap diagnostics, endeffector range), ``simulation.png`` and
``animation.gif``, and the line announcing a run."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from metarobo.outputs import write_json
from metarobo.simulate import backend_summary

__all__ = ["start_line", "write_simulation_outputs"]


def write_simulation_outputs(out: Path, traj, scene, opts: dict, animation: bool = True) -> dict:
    """Write a simulation's files into ``out`` (``opts``: the :meth:`metarobo.config.SimulationSection.simulate_args`
    it ran with); returns ``result.json``'s content."""
    from metarobo.render import animate, plot_simulation

    d = traj.diagnostics
    np.savez(
        out / "trajectory.npz",
        t=traj.t.cpu().numpy(),
        q=traj.q[0].cpu().numpy(),
        qdot=traj.qdot[0].cpu().numpy(),
        **{f"energy_{k}": v[0].cpu().numpy() for k, v in traj.energies.items()},
    )
    result = {k: d[k] for k in ("wall_s", "n_force_evals", "n_steps", "solver", "dtype", "dt_s", "dt_taken_s", "omega_max_rad_s") if k in d}
    result.update(backend_summary(d))
    result["energy_check"] = d["energy_check"]
    if d["energy_balance_checked"]:  # a number for an unchecked balance would read as if it had passed
        result["energy_balance_rel_error"] = d["energy_balance_rel_error"]
    result["t_end_s"] = opts["t_end"]
    result["n_blocks"] = scene.design.n_blocks
    for key in ("max_contact_violation_deg", "max_block_overlap_mm", "block_overlap_time_s", "block_overlap_blocks", "block_overlap_rest_gap_mm"):
        if key in d:
            result[key] = d[key]
    if scene.endeffector is not None:
        p = traj.endeffector_path()[0]
        result["endeffector"] = scene.endeffector
        result["endeffector_range_mm"] = (p.amax(0) - p.amin(0)).tolist()
    write_json(out / "result.json", result)
    plot_simulation(traj, scene, out / "simulation.png")
    if animation:
        animate(traj, scene, out / "animation.gif")
    return result


def start_line(scene, opts: dict) -> str:
    """What the run is about to do: simulated time (s), solver and, for fixed steps, about how many
    steps (the native run is one call without progress reports; ``simulate`` reuses the cached
    omega_max computed here)."""
    from metarobo.integrate import chunk_plan
    from metarobo.system import System

    solver = opts["solver"]
    head = f"simulating {opts['t_end']:.4g} s with {solver.name}"
    if solver.dt is None and not solver.spec.symplectic:
        return f"{head} (adaptive steps) ..."
    dt = solver.dt or solver.cfl / System(scene, dtype=opts["dtype"], device=opts["device"]).omega_max()
    intervals = max(opts["saveat"].n_out - 1, 1)
    chunks, per_chunk = chunk_plan(math.ceil(opts["t_end"] / intervals / dt))  # each output interval in equal steps
    return f"{head}: about {intervals * chunks * per_chunk:,} steps of at most {dt:.3g} s ..."
