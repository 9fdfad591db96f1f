"""The damping models' cost: a config's scene with its ground damping (dashpots to the world) against
the same scene with relative (hinge strain-rate) damping of the same ratio zeta, and relative damping on
the native backend against the torch path. Measures and returns numbers, prints nothing."""

from __future__ import annotations

import dataclasses

from metarobo.bench.accuracy import differentiable_scene
from metarobo.bench.speed import interleaved
from metarobo.config import load
from metarobo.effects import GroundDamping, RelativeDamping
from metarobo.options import Checks
from metarobo.scene import scene_from_config
from metarobo.simulate import simulate

__all__ = ["damping_models"]


def damping_models(config: str, periods: float = 2.0, repeats: int = 5) -> dict:
    """Wall times (s, medians) and the medians of the per-pair ratios (:func:`interleaved`) of the
    forward run and of value+gradient (the endeffector's mean squared displacement w.r.t. all corners,
    f and A) over ``periods`` drive periods: ground damping vs relative damping (auto backend: native
    where it covers both) and relative damping on the native backend vs the torch path. The scene's
    GroundDamping is replaced by RelativeDamping with its zeta and spacing; ValueError without one."""
    cfg = load(config, "experiment")
    ground = scene_from_config(cfg.data)
    gd = next((e for e in ground.effects if isinstance(e, GroundDamping)), None)
    if gd is None:
        raise ValueError(f"{config} has no ground_damping effect to compare")
    relative = ground.replace(effects=tuple(RelativeDamping(zeta=gd.zeta, spacing=gd.spacing) if e is gd else e for e in ground.effects))
    opts = {**cfg.simulation("simulate").simulate_args(ground), "checks": Checks(energy=False, max_energy_error=None)}
    opts["t_end"] = periods * ground.drive_period

    def forward(scene, backend="auto"):
        return lambda: simulate(scene, **{**opts, "backend": backend})

    def gradient(scene, backend="auto"):
        def run():
            sc, leaves = differentiable_scene(scene)
            (simulate(sc, **{**opts, "backend": backend}).endeffector_path() ** 2).mean().backward()
            return [x.grad for x in leaves]
        return run

    out: dict = {"t_end_s": opts["t_end"], "repeats": repeats}
    for name, scene in (("ground", ground), ("relative", relative)):
        d = simulate(scene, **opts).diagnostics
        out[f"{name}_backend"] = d["backend"]
        out[f"{name}_n_steps"] = d["n_steps"]
    pairs = {
        "relative_over_ground_forward": (forward(ground), forward(relative)),
        "relative_over_ground_gradient": (gradient(ground), gradient(relative)),
        "torch_over_native_relative_forward": (forward(relative, "native"), forward(relative, "torch")),
        "torch_over_native_relative_gradient": (gradient(relative, "native"), gradient(relative, "torch")),
    }
    for key, (a, b) in pairs.items():
        ta, tb, ratio = interleaved(a, b, repeats)
        out[key] = dataclasses.asdict(_Pair(ta, tb, ratio))
    return out


@dataclasses.dataclass
class _Pair:
    """One timed pair: the first and second call's median wall times (s), the median of second / first."""

    first_s: float
    second_s: float
    ratio: float
