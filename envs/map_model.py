"""The env's reduced model: the full floor model tabulated once per design and floor as a *gait map*
(:class:`metarobo.walker.GaitMap`), integrated per control period for all sub-envs in one batched
torch call (see :mod:`envs.walker`). The task (observation, reward, termination) is
:class:`envs.task.WalkerTask`'s."""

from __future__ import annotations

import math

import numpy as np
import torch

from envs.task import Measurement, WalkerSettings, WalkerTask, triangle
from metarobo.errors import ConfigError
from metarobo.walker import GaitMap

__all__ = ["WalkerBatch"]


class WalkerBatch(WalkerTask):
    """The gait-map reduced model of B walkers (torch float32, CPU): one call steps all of them."""

    def __init__(self, gmap: GaitMap, settings: WalkerSettings, n: int) -> None:
        super().__init__(settings, n)
        f, u = gmap.frequency_hz, gmap.amp_fraction
        if np.any(np.abs(np.diff(f) - (f[1] - f[0])) > 1e-9) or np.any(np.abs(np.diff(u) - (u[1] - u[0])) > 1e-9):
            raise ConfigError("the gait map needs uniform frequency and amplitude grids")
        self.f0, self.df, self.u0, self.du = float(f[0]), float(f[1] - f[0]), float(u[0]), float(u[1] - u[0])
        self.nf, self.nu = len(f), len(u)
        n_coef = gmap.foot.shape[-1]
        self.n_harm = (n_coef - 1) // 2
        foot = gmap.foot.copy()
        foot[..., 0] -= gmap.foot[..., 0].mean((0, 1))  # the foot's mean offset from the body, removed from the observation
        chans = [gmap.velocity_mm_s[..., None], gmap.tilt_mean_rad[..., None], gmap.tilt_amp_rad[..., None],
                 gmap.fallen[..., None].astype(float), foot.reshape(self.nf, self.nu, -1)]
        self.table = torch.tensor(np.concatenate(chans, -1), dtype=torch.float32)
        self.tau = max(float(gmap.tau_s), 1e-6)
        self.decay = math.exp(-settings.control_period_s / self.tau)
        self.mean_gain = self.tau / settings.control_period_s * (1 - self.decay)
        self.harm = torch.arange(1, self.n_harm + 1, dtype=torch.float32)
        self.v = torch.zeros(n)
        self.phase = torch.zeros(n)
        self.lut = self._sample(torch.zeros(n), torch.zeros(n))

    # --- map lookup
    def _sample(self, f: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        """Bilinear interpolation of the map channels at (f Hz, u) (B,) -> (B, C)."""
        fi = ((f - self.f0) / self.df).clamp(0, self.nf - 1 - 1e-4)
        ui = ((u - self.u0) / self.du).clamp(0, self.nu - 1 - 1e-4)
        i, j = fi.floor().long(), ui.floor().long()
        wf, wu = (fi - i).unsqueeze(-1), (ui - j).unsqueeze(-1)
        t = self.table
        return (t[i, j] * (1 - wf) + t[i + 1, j] * wf) * (1 - wu) + (t[i, j + 1] * (1 - wf) + t[i + 1, j + 1] * wf) * wu

    # --- the model
    def _reset_model(self, idx: torch.Tensor, phase: torch.Tensor) -> None:
        self.v[idx], self.phase[idx] = 0.0, phase
        self.lut = self._sample(self.f_hz, self.u)

    def measure(self) -> Measurement:
        """Velocity: the lagged body velocity at the end of the period; tilt and foot from the map
        at the drive phase; stroke A tri(phase)."""
        lut, ph = self.lut, self.phase
        k = ph.unsqueeze(-1) * self.harm
        basis = torch.cat([torch.ones_like(ph).unsqueeze(-1), torch.cos(k), torch.sin(k)], -1)  # (B, 2K+1)
        foot = (lut[:, 4:].reshape(-1, 2, basis.shape[-1]) * basis.unsqueeze(1)).sum(-1)
        return Measurement(self.v, lut[:, 1] + lut[:, 2] * torch.sin(ph), ph, self.amp_mm * triangle(ph), foot)

    def _advance(self) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """phi += 2 pi f dt; v lags towards the map's steady velocity; x += mean v dt; fallen where
        the map marks the actuation as falling."""
        self.lut = self._sample(self.f_hz, self.u)
        v_ss = self.lut[:, 0]
        v_mean = v_ss + (self.v - v_ss) * self.mean_gain
        self.v = v_ss + (self.v - v_ss) * self.decay
        dt = self.s.control_period_s
        self.x = self.x + v_mean * dt
        self.phase = torch.remainder(self.phase + 2 * math.pi * self.f_hz * dt, 2 * math.pi)
        return v_mean, self.lut[:, 3] > 0.5, torch.isfinite(self.x) & torch.isfinite(self.v)
