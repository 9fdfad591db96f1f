"""Target paths, drive-phase sampling of the endeffector, and path costs (DESIGN.md section 6).

Conventions
-----------
* A target is ``n`` points (mm) relative to the endeffector's rest position: target point ``i``
  belongs to drive phase ``2 pi i / n`` of the last simulated period, i.e. to the time
  ``t_i = (n_periods - 1) / f + i / (n f)`` (s). The drive phase of every signal in
  :mod:`metarobo.signals` is ``2 pi f t`` (the raised cosine is at rest at phase 0).
* Curves are given by a parameter ``theta``; target point ``i`` sits at
  ``theta_i = phase0 + s 2 pi i / n`` with ``s = +1`` for ``direction="ccw"`` (the parameter order
  unmodified, as in the thesis) and ``s = -1`` for ``"cw"`` (the order reversed). ``phase0`` (rad)
  shifts which curve point is expected at drive phase 0.
* Costs take paths ``(..., n, 2)`` (mm) and return ``(...)``; all are differentiable.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from metarobo.errors import ConfigError
from metarobo.options import SaveAt
from metarobo.scene import Scene
from metarobo.simulate import Trajectory, simulate

__all__ = [
    "COSTS",
    "PhaseSamples",
    "Target",
    "curve_parameters",
    "ellipse",
    "figure_eight",
    "fourier_cost",
    "from_file",
    "l2_cost",
    "parametric",
    "periodicity",
    "phase_free_cost",
    "resample_closed",
    "sample_times",
    "shift_costs",
    "signed_area",
    "simulate_phases",
    "target_from_config",
    "with_actuation",
]

MIN_POINTS = 3
#: tiny floor (mm^2) under square roots so gradients stay finite at a zero cost
_SQRT_FLOOR = 1e-24


@dataclass(frozen=True)
class Target:
    """Target points ``(n, 2)`` in mm relative to the endeffector's rest position, in drive-phase order."""

    points: torch.Tensor
    name: str = "target"

    def __post_init__(self) -> None:
        p = torch.as_tensor(self.points, dtype=torch.float64)
        if p.dim() != 2 or p.shape[-1] != 2:
            raise ConfigError(f"target points must have shape (n, 2), got {tuple(p.shape)}")
        if p.shape[0] < MIN_POINTS:
            raise ConfigError(f"a target needs at least {MIN_POINTS} points, got {p.shape[0]}")
        if not bool(torch.isfinite(p).all()):
            raise ConfigError("target points contain NaN or inf")
        object.__setattr__(self, "points", p)

    @property
    def n_points(self) -> int:
        return int(self.points.shape[0])

    @property
    def size_mm(self) -> float:
        """RMS distance of the points from their mean (mm): the path size used for relative measures."""
        p = self.points
        return float((p - p.mean(0)).pow(2).sum(-1).mean().sqrt())


def curve_parameters(n_points: int, direction: str = "ccw", phase0: float = 0.0) -> torch.Tensor:
    """Curve parameters ``theta_i = phase0 + s 2 pi i / n`` (rad), ``s = +1`` (ccw) or ``-1`` (cw)."""
    if int(n_points) < MIN_POINTS:
        raise ConfigError(f"a target needs at least {MIN_POINTS} points, got {n_points}")
    if direction not in ("ccw", "cw"):
        raise ConfigError(f"target direction must be 'ccw' or 'cw', got {direction!r}")
    sign = 1.0 if direction == "ccw" else -1.0
    return phase0 + sign * 2 * math.pi * torch.arange(int(n_points), dtype=torch.float64) / int(n_points)


def parametric(
    curve: Callable[[torch.Tensor], tuple[torch.Tensor, torch.Tensor]],
    n_points: int = 51,
    direction: str = "ccw",
    phase0: float = 0.0,
    name: str = "parametric",
) -> Target:
    """Target from any closed curve ``theta -> (x, y)`` in mm (2 pi periodic in theta, rad)."""
    x, y = curve(curve_parameters(n_points, direction, phase0))
    return Target(torch.stack([torch.as_tensor(x), torch.as_tensor(y)], -1), name)


def figure_eight(ra_mm: float = 10.0, rb_mm: float = 5.0, n_points: int = 51, direction: str = "ccw", phase0: float = 0.0) -> Target:
    """Thesis Eq. 3: ``x = ra cos t, y = rb sin t cos t`` (mm)."""
    return parametric(lambda t: (ra_mm * torch.cos(t), rb_mm * torch.sin(t) * torch.cos(t)), n_points, direction, phase0, "figure8")


def ellipse(ra_mm: float = 10.0, rb_mm: float = 5.0, n_points: int = 51, direction: str = "ccw", phase0: float = 0.0) -> Target:
    """Thesis Eq. 5: ``x = ra cos t, y = rb sin t`` (mm); ra > rb is horizontal, ra < rb vertical."""
    return parametric(lambda t: (ra_mm * torch.cos(t), rb_mm * torch.sin(t)), n_points, direction, phase0, "ellipse")


def resample_closed(points: np.ndarray, n_points: int) -> np.ndarray:
    """Resample a closed polyline ``(m, 2)`` to ``n_points`` points equally spaced in arc length,
    starting at its first point and keeping its order."""
    pts = np.asarray(points, dtype=float)
    if pts.ndim != 2 or pts.shape[1] != 2 or pts.shape[0] < MIN_POINTS:
        raise ConfigError(f"a sampled curve needs at least {MIN_POINTS} (x, y) points, got shape {pts.shape}")
    if np.allclose(pts[0], pts[-1]):
        pts = pts[:-1]
    loop = np.vstack([pts, pts[:1]])
    seg = np.linalg.norm(np.diff(loop, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    if not s[-1] > 0:
        raise ConfigError("a sampled curve has zero length")
    si = np.arange(n_points) * s[-1] / n_points
    return np.stack([np.interp(si, s, loop[:, 0]), np.interp(si, s, loop[:, 1])], -1)


def from_file(path: str | Path, n_points: int = 51, direction: str = "ccw", center: bool = True) -> Target:
    """Target from a sampled closed curve in a ``.csv`` (two columns x, y in mm; a header line is
    skipped) or ``.npy`` file ((m, 2) mm), resampled by arc length. As for the parametric curves,
    ``ccw`` keeps the file's point order and ``cw`` reverses it. ``center`` subtracts the mean of the resampled points so the curve
    is centred on the endeffector's rest position."""
    path = Path(path)
    if not path.exists():
        raise ConfigError(f"target file {path} does not exist")
    try:
        if path.suffix == ".npy":
            pts = np.load(path, allow_pickle=False)
        elif path.suffix == ".csv":
            pts = np.genfromtxt(path, delimiter=",", skip_header=0)
            pts = pts[~np.isnan(pts).any(axis=1)] if pts.ndim == 2 else pts
        else:
            raise ConfigError(f"unknown target file type {path.suffix!r} (use .csv or .npy)")
    except ConfigError:
        raise
    except Exception as exc:
        raise ConfigError(f"could not read target file {path}: {exc}") from exc
    curve = resample_closed(pts, int(n_points))
    if direction == "cw":
        curve = np.concatenate([curve[:1], curve[:0:-1]])
    elif direction != "ccw":
        raise ConfigError(f"target direction must be 'ccw' or 'cw', got {direction!r}")
    if center:
        curve = curve - curve.mean(0)
    return Target(torch.as_tensor(curve), path.stem)


def target_from_config(spec: dict, base_dir: str | Path = ".") -> Target:
    """Build a target from ``{type: figure8|ellipse|file, ra_mm, rb_mm, direction, n_points, phase0[, path]}``."""
    spec = dict(spec)
    kind = spec.pop("type", "figure8")
    n = int(spec.pop("n_points", 51))
    direction = str(spec.pop("direction", "ccw")).lower()
    if kind in ("figure8", "ellipse"):
        fn = figure_eight if kind == "figure8" else ellipse
        known = {"ra_mm", "rb_mm", "phase0"}
        if set(spec) - known:
            raise ConfigError(f"target: unknown keys {sorted(set(spec) - known)} for type {kind!r}")
        return fn(float(spec.get("ra_mm", 10.0)), float(spec.get("rb_mm", 5.0)), n, direction, float(spec.get("phase0", 0.0)))
    if kind == "file":
        if "path" not in spec:
            raise ConfigError("target: type 'file' needs a 'path'")
        p = Path(spec["path"])
        return from_file(p if p.is_absolute() else Path(base_dir) / p, n, direction, bool(spec.get("center", True)))
    raise ConfigError(f"unknown target type {kind!r} (use figure8, ellipse or file)")


# ---------------------------------------------------------------------------- sampling
def sample_times(frequency_hz: torch.Tensor | float, n_points: int, n_periods: int) -> torch.Tensor:
    """Drive-phase sample times ``k / (n f)`` (s), ``k = 0 .. n n_periods - 1``, shape ``(..., n n_periods)``;
    the last ``n`` are the last period's phases ``2 pi i / n``. Differentiable in ``frequency_hz``."""
    if int(n_periods) < 1:
        raise ConfigError(f"n_periods must be at least 1, got {n_periods}")
    f = torch.as_tensor(frequency_hz, dtype=torch.float64) if not isinstance(frequency_hz, torch.Tensor) else frequency_hz
    k = torch.arange(int(n_points) * int(n_periods), dtype=f.dtype, device=f.device)
    return k / (int(n_points) * f.unsqueeze(-1))


def _as_batch(value: torch.Tensor | float) -> torch.Tensor:
    v = value if isinstance(value, torch.Tensor) else torch.tensor(float(value), dtype=torch.float64)
    return v.reshape(-1)


def with_actuation(scene: Scene, frequency_hz: torch.Tensor | float, amplitude_mm: torch.Tensor | float) -> Scene:
    """The scene with every periodic drive and strut signal set to ``(frequency_hz, amplitude_mm)``
    (Hz, mm; scalars or batches ``(B,)``), keeping each signal's type."""

    def swap(actuator):
        sig = actuator.signal
        if not hasattr(sig, "frequency_hz"):
            raise ConfigError(f"the actuator on block(s) {_blocks(actuator)} has a non-periodic signal: set its frequency and amplitude in the config")
        return dataclasses.replace(actuator, signal=type(sig)(frequency_hz, amplitude_mm))

    if not scene.drives and not scene.struts:
        raise ConfigError("the scene has no drive or strut: nothing shakes the structure")
    return scene.replace(drives=tuple(swap(d) for d in scene.drives), struts=tuple(swap(s) for s in scene.struts))


def _blocks(actuator) -> str:
    return str(actuator.block) if hasattr(actuator, "block") else f"{actuator.block_a}-{actuator.block_b}"


@dataclass
class PhaseSamples:
    """Endeffector displacement (mm) at the drive-phase sample times of every period.

    samples: ``(B, n_kept_periods, n, 2)`` mm (the last periods of the simulation); times:
    ``(B, n_kept_periods * n)`` s; trajectory: the simulation (its output times are the union of
    all batch elements' kept sample times and the skipped periods' on the finest grid); index:
    ``(B, n_kept_periods * n)`` positions of each element's sample times in ``trajectory.t``.
    """

    samples: torch.Tensor
    times: torch.Tensor
    trajectory: Trajectory
    index: torch.Tensor

    @property
    def last(self) -> torch.Tensor:
        """The last period's ``n`` phase samples ``(B, n, 2)`` mm (target point order)."""
        return self.samples[:, -1]

    @property
    def own_q(self) -> torch.Tensor:
        """Every block's DOFs at each element's own sample times ``(B, n_kept_periods * n, n_blocks, 3)``."""
        q = self.trajectory.q
        return torch.gather(q, 1, self.index[..., None, None].expand(-1, -1, *q.shape[2:]))


def simulate_phases(
    scene: Scene,
    frequency_hz: torch.Tensor | float,
    amplitude_mm: torch.Tensor | float,
    n_points: int,
    n_periods: int,
    n_keep: int | None = None,
    **simulate_kwargs,
) -> PhaseSamples:
    """Simulate ``n_periods`` drive periods and sample the endeffector at the phases ``2 pi i / n``.

    ``n_keep`` (default: all) samples only the last ``n_keep`` periods, which is all a cost and its
    periodicity need (fewer output times: cheaper, above all for batches of several frequencies,
    whose output times are the union of all of theirs). The periods before them are still stepped
    on the sample grid of the batch's highest frequency: for one frequency these are the steps of
    a run sampling every period, so a study (sweep, robustness: one frequency per batch) reproduces
    the optimiser's numbers. With several frequencies only the fastest element's skipped periods
    are covered; later gaps between the other elements' samples may take up to the full ``cfl``
    step. (One long output interval would take that step, and a design found at the optimiser's
    quantised step may not be stable there.)

    ``frequency_hz``/``amplitude_mm`` (Hz, mm) are scalars or batches ``(B,)`` (with or without a
    batch of designs in ``scene``). The output times passed to :func:`simulate` are exactly the
    sample times ``k / (n f_b)`` of every batch element (their union when frequencies differ), so
    no interpolation happens. When the sample times carry a gradient (a differentiable frequency),
    so do the output times, and with them the fixed steps that split each output interval: the
    gradient is that of the discrete solution at its own sample times. A sample time equal to
    another element's (the union holds it once, from the first) adds ``p_dot`` times the difference
    of the two times' derivatives. ``simulate_kwargs``: :func:`simulate`'s keywords but the output
    times (``solver``, ``gradient``, ``checks``, ``dtype``, ``compile``, ...).
    """
    if scene.endeffector is None:
        raise ConfigError("the scene has no endeffector: set 'endeffector' in the config")
    f, a = _as_batch(frequency_hz), _as_batch(amplitude_mm)
    n_keep = int(n_periods) if n_keep is None else int(n_keep)
    if not 1 <= n_keep <= int(n_periods):
        raise ConfigError(f"n_keep must be in 1 .. n_periods = {n_periods}, got {n_keep}")
    every = sample_times(f, n_points, n_periods)  # (Bf, n_periods n)
    n_skip = (int(n_periods) - n_keep) * int(n_points)
    times = every[..., n_skip:]  # (Bf, n_keep n)
    prefix = every[int(torch.argmax(f.detach())), :n_skip]  # the skipped periods on the finest sample grid: the steps a full run takes
    candidates = torch.cat([times.new_zeros(1), prefix, times.reshape(-1)])
    host = times.detach().cpu().numpy()
    union, first = np.unique(candidates.detach().cpu().numpy(), return_index=True)  # the simulation starts at the first output time
    own = torch.as_tensor(np.searchsorted(union, host))  # (Bf, n_keep n): each element's own output frames
    t_out = torch.as_tensor(union)
    if times.requires_grad:  # differentiable output times: each taken from its first sample time
        t_out = candidates[torch.as_tensor(first)].to(torch.float64)
    traj = simulate(with_actuation(scene, f if f.numel() > 1 else f[0], a if a.numel() > 1 else a[0]), float(union[-1]),
                    saveat=SaveAt(t_out=t_out, overlap_frames=own), **simulate_kwargs)
    B = traj.q.shape[0]
    idx = own.expand(B, -1)
    ee = scene.endeffector
    pos = torch.gather(traj.q[:, :, ee, :2], 1, idx.unsqueeze(-1).expand(-1, -1, 2))
    if times.requires_grad:  # zero, with the gradient of a sample time that another element's stands for
        vel = torch.gather(traj.qdot[:, :, ee, :2], 1, idx.unsqueeze(-1).expand(-1, -1, 2)).detach()
        gap = times - traj.t.to(times)[own]
        shift = (gap - gap.detach()).to(pos).expand(B, -1)
        pos = pos + vel * shift.unsqueeze(-1)
    return PhaseSamples(pos.reshape(B, n_keep, int(n_points), 2), times.expand(B, -1), traj, idx)


# ---------------------------------------------------------------------------- costs
def _norm(sq: torch.Tensor) -> torch.Tensor:
    return torch.sqrt(sq.clamp_min(_SQRT_FLOOR))


def l2_cost(path: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Thesis Eq. 1: ``C = sqrt(sum_i |p_i - t_i|^2)`` (mm) over the ``n`` points, ``(..., n, 2) -> (...)``."""
    return _norm((path - target).pow(2).sum((-1, -2)))


def phase_free_cost(path: torch.Tensor, target: torch.Tensor, temperature_mm: float = 0.1) -> torch.Tensor:
    """Soft minimum of the Eq. 1 cost over the ``n`` cyclic shifts of the target (mm).

    ``C_soft = -tau log((1/n) sum_k exp(-C_k / tau))`` with ``tau = temperature_mm``; it lies in
    ``[min_k C_k, min_k C_k + tau log n]`` and tends to the exact minimum as ``tau -> 0``.
    Directions are kept: a path traced the wrong way round is not a cyclic shift of the target.
    """
    if not temperature_mm > 0:
        raise ConfigError(f"phase-free cost: temperature_mm must be positive, got {temperature_mm}")
    costs = shift_costs(path, target)
    return -temperature_mm * (torch.logsumexp(-costs / temperature_mm, -1) - math.log(target.shape[-2]))


def shift_costs(path: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Eq. 1 cost (mm) of paths ``(..., n, 2)`` against every cyclic shift ``k`` of the target
    points ``(..., n, 2)`` (``torch.roll(target, k)``: the curve starts ``k`` samples later),
    ``(..., n)``."""
    n = target.shape[-2]
    shifted = torch.stack([torch.roll(target, k, dims=-2) for k in range(n)], -3)  # (..., n_shift, n, 2)
    return l2_cost(path.unsqueeze(-3), shifted)


def _fourier(path: torch.Tensor, n_modes: int) -> torch.Tensor:
    """|Z_k| (mm) for k = -K..-1, 1..K of the centred path as complex ``z = x + i y``,
    ``Z_k = (1/n) sum_j z_j exp(-2 pi i k j / n)``."""
    n = path.shape[-2]
    z = torch.complex(path[..., 0], path[..., 1])
    z = z - z.mean(-1, keepdim=True)
    Z = torch.fft.fft(z, dim=-1) / n
    ks = [k % n for k in (*range(-n_modes, 0), *range(1, n_modes + 1))]
    sel = Z[..., ks]
    return _norm(sel.real.pow(2) + sel.imag.pow(2))


def fourier_cost(path: torch.Tensor, target: torch.Tensor, n_modes: int = 4) -> torch.Tensor:
    """Fourier shape-descriptor cost (mm): ``sqrt(sum_k (|Z_k(p)| - |Z_k(t)|)^2)`` over the modes
    ``k = +-1 .. +-n_modes`` of the centred paths (see :func:`_fourier`). Invariant to position,
    start phase and rotation of the path; sensitive to size, shape and direction (a CCW ellipse
    lives in k = +1, a CW one in k = -1). Needs ``n > 2 n_modes``."""
    n = target.shape[-2]
    if not 1 <= n_modes < n / 2:
        raise ConfigError(f"fourier cost: n_modes must be in 1 .. {(n - 1) // 2} for {n} points, got {n_modes}")
    return _norm((_fourier(path, n_modes) - _fourier(target, n_modes)).pow(2).sum(-1))


def signed_area(path: torch.Tensor) -> torch.Tensor:
    """Shoelace signed area (mm^2) of the closed path ``(..., n, 2)``: positive = counter-clockwise."""
    x, y = path[..., 0], path[..., 1]
    return 0.5 * (x * torch.roll(y, -1, -1) - torch.roll(x, -1, -1) * y).sum(-1)


def periodicity(samples: torch.Tensor, size_mm: float) -> torch.Tensor:
    """RMS difference (relative to ``size_mm``) between the last and second-to-last periods of
    phase samples ``(..., n_periods, n, 2)``; 0 on a converged limit cycle."""
    if samples.shape[-3] < 2:
        raise ConfigError("periodicity needs at least 2 simulated periods")
    d = samples[..., -1, :, :] - samples[..., -2, :, :]
    return d.pow(2).sum(-1).mean(-1).sqrt() / size_mm


#: cost name -> function(path, target, **options)
COSTS: dict[str, Callable[..., torch.Tensor]] = {"l2": l2_cost, "phase_free": phase_free_cost, "fourier": fourier_cost}
