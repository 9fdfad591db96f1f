"""``metarobo simulate CONFIG --out DIR``: one simulation with result.json, trajectory.npz, plot, animation."""

from __future__ import annotations

import argparse
import shutil
import sys
from pathlib import Path

from metarobo.outputs import FORCE_HELP, prepare_out_dir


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
    import dataclasses

    from metarobo.config import load
    from metarobo.scene import scene_from_config
    from metarobo.simulate import simulate
    from metarobo.simulation_outputs import start_line, write_simulation_outputs

    config = load(args.config, "experiment")
    overrides = {k: v for k, v in (("solver", args.solver), ("dtype", args.dtype)) if v}
    sim = dataclasses.replace(config.simulation("simulate"), **overrides)
    scene = scene_from_config(config.data)
    opts = sim.simulate_args(scene)
    out = prepare_out_dir(args.out, force=args.force)
    shutil.copy(args.config, out / ("config" + Path(args.config).suffix))
    print(start_line(scene, opts), file=sys.stderr, flush=True)
    traj = simulate(scene, **opts)
    write_simulation_outputs(out, traj, scene, opts, animation=not args.no_animation)
    d = traj.diagnostics
    print(f"simulated {opts['t_end']:.4g} s with {d['solver']} in {d['wall_s']:.2f} s ({d['n_force_evals']} force evaluations;"
          f" energy balance {d['energy_check']}); outputs in {out}")
    return 0
