"""How many drive periods the thesis multi-gait scene needs to settle, and what a coarser step or
float32 adds: the figures behind ``experiments/surrogate_multigait_thesis.yaml``'s ``n_periods`` and
``cfl`` (docs/surrogate.md, 'Surrogate at this size')::

    OMP_NUM_THREADS=1 python -m training.settling experiments/multigait_thesis.yaml --periods 10

Four start-family designs (rotating squares; angle deg, hinge ratio, spacing mm) with a 0.15 mm RMS
smooth corner perturbation, both gaits (14 and 18 Hz, A = 2 mm), are run for ``--reference`` periods
from rest in float64 at cfl 1.0 of the stiffest family; printed: the RMS path change (mm) of every
period against the last, then for cfl 1.6 / 1.0 in float32 / float64 at ``--periods`` periods the
error against that reference (mm) and the time per design (s, both gaits)."""

from __future__ import annotations

import argparse
import math
import time

import numpy as np
import torch

from metarobo.config import load_checked
from metarobo.geometry import rotating_squares
from metarobo.options import Checks, Solver
from metarobo.paths import l2_cost, simulate_phases
from metarobo.scene import scene_from_config
from metarobo.simulate import stable_step
from metarobo.surrogate.sampling import smooth_field
from metarobo.system import System

FAMILIES = ((32.5, 0.15, 15.0), (30.0, 0.1, 13.0), (35.0, 0.2, 15.0), (30.0, 0.2, 13.0))
N_POINTS = 51


def _rms(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """RMS distance (mm) of two batches of paths (..., n_points, 2) over their points: Eq. 1 / sqrt(n)."""
    return l2_cost(a, b) / math.sqrt(a.shape[-2])


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("config", help="the multi-gait config (experiments/multigait_thesis.yaml)")
    ap.add_argument("--periods", type=int, default=10, help="periods of the coarser runs (default 10)")
    ap.add_argument("--reference", type=int, default=30, help="periods of the reference run (default 30)")
    args = ap.parse_args(argv)
    if not 2 <= args.periods <= args.reference:
        ap.error(f"--periods must be between 2 and --reference ({args.reference}), got {args.periods}")
    scene = scene_from_config(load_checked(args.config, "multigait"))
    base = scene.design
    rng = np.random.default_rng(5)
    designs = [rotating_squares(base.n_cols, base.n_rows, a, s, r) for a, r, s in FAMILIES]
    dt1 = min(stable_step(System(scene.replace(design=d)), 1.0)[0] for d in designs)
    corners = torch.stack([d.corners + torch.as_tensor(0.15 * smooth_field(rng, base.n_cols, base.n_rows, 3)) for d in designs])
    n = len(designs)
    batch = scene.replace(design=base.with_corners(corners.repeat(2, 1, 1, 1)))
    f = torch.tensor([14.0] * n + [18.0] * n, dtype=torch.float64)
    a = torch.full((2 * n,), 2.0, dtype=torch.float64)

    def run(cfl: float, dtype: torch.dtype, periods: int, keep: int | None = None) -> tuple[torch.Tensor, float]:
        t0 = time.perf_counter()
        with torch.no_grad():
            ph = simulate_phases(batch, f, a, N_POINTS, periods, n_keep=keep, solver=Solver("verlet", dt=dt1 * cfl),
                                 checks=Checks(energy=False), dtype=dtype)
        return ph.samples.to(torch.float64), time.perf_counter() - t0

    ref, wall = run(1.0, torch.float64, args.reference)
    print(f"reference: cfl 1.0, float64, {args.reference} periods, {2 * n} paths in {wall:.1f} s")
    last = ref[:, -1]
    for p in range(3, args.reference):
        d = _rms(ref[:, p - 1], last)
        print(f"period {p}: RMS change against period {args.reference}: max {d.max():.2e} mm, mean {d.mean():.2e} mm")
    print("path RMS radius (mm):", np.round(_rms(last, last.mean(1, keepdim=True)).numpy(), 3))
    for cfl, dtype in ((1.6, torch.float32), (1.6, torch.float64), (1.0, torch.float32), (1.0, torch.float64)):
        s, wall = run(cfl, dtype, args.periods, 2)
        same = _rms(s[:, -1], ref[:, args.periods - 1]).max()
        print(f"cfl {cfl}, {str(dtype).replace('torch.', '')}, {args.periods} periods: {wall / n:.2f} s per design (both gaits);"
              f" against the reference at period {args.periods}: max {same:.2e} mm; at period {args.reference}: max {_rms(s[:, -1], last).max():.2e} mm")


if __name__ == "__main__":
    main()
