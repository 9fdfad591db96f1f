"""``metarobo simulate CONFIG --out DIR``: one simulation with result.json, trajectory.npz, plot, animation."""

from __future__ import annotations

import argparse
import math
import shutil
import sys
from pathlib import Path

import numpy as np

from metarobo.outputs import FORCE_HELP, prepare_out_dir, write_json


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("simulate", help="simulate a scene config and write trajectory, metrics and plots")
    p.add_argument("config", help="experiment config (YAML/TOML)")
    p.add_argument("--out", required=True, help="output folder (refused if it exists, unless --force)")
    p.add_argument("--force", action="store_true", help=FORCE_HELP)
    p.add_argument("--solver", help="override simulation.solver (verlet, euler, dopri5, rk4, ...)")
    p.add_argument("--dtype", choices=["float64", "float32"], help="override simulation.dtype")
    p.add_argument("--no-animation", action="store_true", help="skip the GIF (saves a few seconds)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from metarobo.render import animate, plot_simulation
    from metarobo.config_keys import load_checked
    from metarobo.scene import scene_from_config
    from metarobo.simulate import backend_summary, simulate, simulation_options

    cfg = load_checked(args.config, "experiment")
    if args.solver:
        cfg.setdefault("simulation", {})["solver"] = args.solver
    if args.dtype:
        cfg.setdefault("simulation", {})["dtype"] = args.dtype
    scene = scene_from_config(cfg)
    opts = simulation_options(cfg, scene)
    out = prepare_out_dir(args.out, force=args.force)
    shutil.copy(args.config, out / ("config" + Path(args.config).suffix))
    print(_start_line(scene, opts), file=sys.stderr, flush=True)
    traj = simulate(scene, **opts)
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
    if not args.no_animation:
        animate(traj, scene, out / "animation.gif")
    print(f"simulated {opts['t_end']:.4g} s with {d['solver']} in {d['wall_s']:.2f} s ({d['n_force_evals']} force evaluations;"
          f" energy balance {d['energy_check']}); outputs in {out}")
    return 0


def _start_line(scene, opts: dict) -> str:
    """What the run is about to do: simulated time (s), solver and, for fixed steps, about how many
    steps (the native run is one call without progress reports; ``simulate`` reuses the cached
    omega_max computed here)."""
    from metarobo.integrate import chunk_plan, is_symplectic
    from metarobo.system import System

    head = f"simulating {opts['t_end']:.4g} s with {opts['solver']}"
    if opts["dt"] is None and not is_symplectic(opts["solver"]):
        return f"{head} (adaptive steps) ..."
    dt = opts["dt"] or opts["cfl"] / System(scene, dtype=opts["dtype"], device=opts["device"]).omega_max()
    intervals = max(opts["n_out"] - 1, 1)
    chunks, per_chunk = chunk_plan(math.ceil(opts["t_end"] / intervals / dt))  # each output interval in equal steps
    return f"{head}: about {intervals * chunks * per_chunk:,} steps of at most {dt:.3g} s ..."
