"""Actuation signals s(t) in mm with analytic first and second derivatives.

Every signal maps a time tensor ``t`` (s) to position (mm), velocity (mm/s) and acceleration
(mm/s^2). Frequency and amplitude may be tensors with a batch shape ``(B,)`` (and carry gradients),
so one call drives a batch of actuation values.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

import numpy as np
import torch

__all__ = ["SIGNALS", "RaisedCosine", "Sampled", "Signal", "Sine", "StageStroke", "Triangle", "make_signal"]

Tensorish = float | torch.Tensor


def _t(x: Tensorish, like: torch.Tensor | None = None) -> torch.Tensor:
    if isinstance(x, torch.Tensor):
        return x
    if like is not None:
        return torch.as_tensor(x, dtype=like.dtype, device=like.device)
    return torch.as_tensor(x, dtype=torch.float64)


class Signal:
    """Base class: subclasses implement :meth:`evaluate` returning (s, s_dot, s_ddot)."""

    #: drive period in s, or None for non-periodic signals
    period: Tensorish | None = None
    #: False for signals whose velocity jumps (their acceleration is a delta the integrator cannot
    #: see, so the actuator work, and with it the energy balance, is not exact)
    smooth: ClassVar[bool] = True

    def evaluate(self, t: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        raise NotImplementedError

    def __call__(self, t: torch.Tensor) -> torch.Tensor:
        return self.evaluate(t)[0]

    def parameters(self) -> dict[str, torch.Tensor]:
        """Tensors of this signal (for batching, dtype moves and adjoint parameters)."""
        return {}

    def to(self, dtype: torch.dtype, device: torch.device | str | None = None) -> Signal:
        return self

    @property
    def batch_shape(self) -> tuple[int, ...]:
        shapes = [tuple(v.shape) for v in self.parameters().values() if isinstance(v, torch.Tensor)]
        return tuple(torch.broadcast_shapes(*shapes)) if shapes else ()


@dataclass
class _Periodic(Signal):
    """Periodic signal with frequency (Hz) and amplitude (mm)."""

    frequency_hz: Tensorish
    amplitude_mm: Tensorish

    def __post_init__(self) -> None:
        f = self.frequency_hz
        if not isinstance(f, torch.Tensor) and not (f > 0 and math.isfinite(f)):
            raise ValueError(f"frequency_hz must be positive and finite, got {f}")
        if not isinstance(self.amplitude_mm, torch.Tensor) and not math.isfinite(self.amplitude_mm):
            raise ValueError(f"amplitude_mm must be finite, got {self.amplitude_mm}")

    @property
    def period(self) -> Tensorish:  # type: ignore[override]
        return 1.0 / self.frequency_hz

    def parameters(self) -> dict[str, torch.Tensor]:
        return {k: v for k, v in (("frequency_hz", self.frequency_hz), ("amplitude_mm", self.amplitude_mm)) if isinstance(v, torch.Tensor)}

    def to(self, dtype: torch.dtype, device: torch.device | str | None = None) -> _Periodic:
        conv = lambda v: v.to(dtype=dtype, device=device) if isinstance(v, torch.Tensor) else v
        return type(self)(conv(self.frequency_hz), conv(self.amplitude_mm))

    def _fa(self, t: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return _t(self.frequency_hz, t), _t(self.amplitude_mm, t)


class RaisedCosine(_Periodic):
    """s = A/2 (1 - cos 2 pi f t): starts at rest and moves between 0 and A (thesis/DifFlexMM drive)."""

    def evaluate(self, t):
        f, a = self._fa(t)
        w = 2 * math.pi * f
        c, s = torch.cos(w * t), torch.sin(w * t)
        return 0.5 * a * (1 - c), 0.5 * a * w * s, 0.5 * a * w * w * c


class Sine(_Periodic):
    """Zero-mean sine s = A sin 2 pi f t."""

    def evaluate(self, t):
        f, a = self._fa(t)
        w = 2 * math.pi * f
        c, s = torch.cos(w * t), torch.sin(w * t)
        return a * s, a * w * c, -a * w * w * s


class Triangle(_Periodic):
    """Zero-mean triangle between -A and +A starting at 0 upwards, speed 4 A f: what the Xeryon stage
    produces when alternately sent to +/-A at constant speed (corners have unbounded acceleration)."""

    smooth = False

    def evaluate(self, t):
        f, a = self._fa(t)
        u = f * t + 0.25
        w = u - torch.floor(u) - 0.5
        slope = -4.0 * torch.sign(w)
        return a * (1 - 4 * w.abs()), a * f * slope, torch.zeros_like(w * a)


@dataclass
class StageStroke(Signal):
    """One command segment of the stage's stroke: from ``start_mm`` (mm) moving in ``direction``
    (+1 up, -1 down) towards +-``amplitude_mm`` at the constant speed 4 f A (mm/s), turning at each
    target, so that once the first target is reached it is :class:`Triangle`'s wave of frequency
    ``frequency_hz``. This is how the Xeryon moves when it is alternately sent to +-A and (f, A)
    change mid-stroke (a schedule, a policy): the position stays continuous, the speed changes at
    the command. A start beyond the target in the direction of travel turns at once. Parameters are
    scalars or (B,) tensors; t (s) counts from the segment's start."""

    start_mm: Tensorish
    direction: Tensorish
    frequency_hz: Tensorish
    amplitude_mm: Tensorish
    smooth = False

    def parameters(self) -> dict[str, torch.Tensor]:
        names = ("start_mm", "direction", "frequency_hz", "amplitude_mm")
        return {k: getattr(self, k) for k in names if isinstance(getattr(self, k), torch.Tensor)}

    def _legs(self, t: torch.Tensor):
        s0, d0, f, a = (_t(getattr(self, k), t) for k in ("start_mm", "direction", "frequency_hz", "amplitude_mm"))
        d = torch.where(d0 * s0 >= a, -d0, d0)
        v = (4.0 * f * a).clamp_min(1e-12)
        t1 = (a - d * s0) / v  # reaches its first target
        w = torch.remainder((t - t1).clamp_min(0.0) * f, 1.0)
        first = t < t1
        s = torch.where(first, s0 + d * v * t, d * a * (1 - 4 * torch.minimum(w, 1 - w)))
        sd = torch.where(first, d * v, torch.where(w < 0.5, -d * v, d * v))
        return s, sd

    def evaluate(self, t):
        s, sd = self._legs(t)
        return s, sd, torch.zeros_like(s)

    def end_state(self, t: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Position (mm) and direction of travel (+-1) at ``t``: the next segment's start."""
        s, sd = self._legs(t)
        return s, torch.where(sd >= 0, 1.0, -1.0).to(s)


@dataclass
class Sampled(Signal):
    """Piecewise-linear interpolation of sampled positions (mm) at times (s), e.g. from a stage log
    or tracked video. Held constant outside the sampled range. ``positions_mm`` is (N,) for one
    signal or (B, N) for a batch of B (each walker of a batched env its own stroke); a batch
    broadcasts like the (B,) parameters of the other signals: ``t`` of shape () or (M, 1) gives
    (B,) or (M, B)."""

    times_s: torch.Tensor
    positions_mm: torch.Tensor
    smooth = False

    def __post_init__(self) -> None:
        self.times_s = torch.as_tensor(np.asarray(self.times_s) if not isinstance(self.times_s, torch.Tensor) else self.times_s, dtype=torch.float64)
        pos = self.positions_mm
        self.positions_mm = torch.as_tensor(np.asarray(pos) if not isinstance(pos, torch.Tensor) else pos, dtype=self.times_s.dtype)
        if self.times_s.dim() != 1 or self.times_s.numel() < 2:
            raise ValueError("Sampled signal needs at least two sample times")
        if self.positions_mm.dim() not in (1, 2) or self.positions_mm.shape[-1] != self.times_s.numel():
            raise ValueError(f"Sampled signal: {self.times_s.numel()} times but positions of shape {tuple(self.positions_mm.shape)}")
        if not bool((torch.diff(self.times_s) > 0).all()):
            raise ValueError("Sampled signal: times must be strictly increasing")
        if not bool(torch.isfinite(self.positions_mm).all()):
            raise ValueError("Sampled signal: positions contain NaN or inf")

    @property
    def batch_shape(self) -> tuple[int, ...]:
        return tuple(self.positions_mm.shape[:-1])

    def parameters(self) -> dict[str, torch.Tensor]:
        return {}

    def to(self, dtype: torch.dtype, device: torch.device | str | None = None) -> Sampled:
        return Sampled(self.times_s.to(dtype=dtype, device=device), self.positions_mm.to(dtype=dtype, device=device))

    def evaluate(self, t):
        ts, xs = self.times_s.to(t), self.positions_mm.to(t)
        tc = t.clamp(ts[0], ts[-1])
        flat = tc.reshape(-1)
        i = torch.searchsorted(ts, flat.detach().contiguous(), right=True).clamp(1, ts.numel() - 1)
        t0, t1 = ts[i - 1], ts[i]
        x0, x1 = xs[..., i - 1], xs[..., i]  # (K,) or (B, K)
        slope = (x1 - x0) / (t1 - t0)
        inside = ((t >= ts[0]) & (t <= ts[-1])).to(t.dtype).reshape(-1)
        s, sd = x0 + slope * (flat - t0), slope * inside
        if xs.dim() == 1:
            return s.reshape(tc.shape), sd.reshape(tc.shape), torch.zeros_like(tc)
        shape = (*tc.shape[:-1], xs.shape[0])
        return s.T.reshape(shape), sd.T.reshape(shape), t.new_zeros(shape)


SIGNALS: dict[str, type[Signal]] = {"raised_cosine": RaisedCosine, "sine": Sine, "triangle": Triangle, "sampled": Sampled}


def make_signal(spec: dict) -> Signal:
    """Build a signal from a config mapping ``{type: raised_cosine|sine|triangle, frequency_hz, amplitude_mm}``
    or ``{type: sampled, times_s: [...], positions_mm: [...]}`` / ``{type: sampled, file: x.npz}``."""
    spec = dict(spec)
    kind = spec.pop("type", "raised_cosine")
    if kind not in SIGNALS:
        raise ValueError(f"unknown signal type {kind!r}; choose one of {sorted(SIGNALS)}")
    if kind == "sampled" and "file" in spec:
        data = np.load(spec.pop("file"))
        spec = {"times_s": data["t_s"], "positions_mm": data["position_mm"]}
    try:
        return SIGNALS[kind](**spec)
    except TypeError as exc:
        raise ValueError(f"signal {kind!r}: {exc}") from exc
