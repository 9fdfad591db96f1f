"""Fit the hinge model to measurements (thesis SI section 4).

* **Static**: a 4 x 4 specimen gripped at its bottom row (fixed) and top row (moved by d along a
  direction, rotation held), as in the Instron tests: tension (up), compression (down) and shear
  (sideways). For each displacement the free blocks settle where the stored energy is stationary
  (Newton's method with the exact Hessian by autograd, in load steps from the unloaded state);
  the grip force is dE/dd there. k_stretch, k_shear and k_rot are fitted by Levenberg-Marquardt on
  log k to force-displacement data (N vs mm).
* **Dynamic**: a scene shaken by its drive; marker positions (mm) on chosen blocks, e.g. tracked
  from video, are matched by the simulated block centroids. Stiffnesses and the ground-damping
  ratio zeta are fitted through the simulator, either by Levenberg-Marquardt (``gauss_newton``:
  Jacobian by forward differences in one batched simulation per iteration) or by L-BFGS on autograd
  gradients through :func:`~metarobo.simulate.simulate` (``lbfgs``). A constant offset per marker
  and axis (camera origin, marker placement) is eliminated from the residuals.

Both report the fitted values, their standard errors from the Gauss-Newton covariance
s^2 (J^T J)^-1 (J the Jacobian of the residuals in log k, so errors are relative), the correlation
matrix and the condition number of J^T J: a parameter whose relative standard error is large is
not identifiable from that data, whatever value the fit returns.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from scipy.optimize import least_squares
from tqdm import tqdm

from metarobo.actuation import Clamp, PrescribedMotion
from metarobo.effects import GroundDamping, Hinges
from metarobo.errors import ConfigError
from metarobo.geometry import mass_properties, rotating_squares
from metarobo.options import DEFAULT_CFL, Checks, SaveAt, Solver
from metarobo.scene import Scene
from metarobo.signals import Sampled
from metarobo.simulate import simulate
from metarobo.system import System

__all__ = [
    "DYNAMIC_PARAMETERS",
    "STATIC_PARAMETERS",
    "Fit",
    "StaticSpecimen",
    "fit_dynamic",
    "fit_static",
    "marker_positions",
    "plot_dynamic",
    "plot_static",
    "pulse",
    "read_static_csv",
    "run_dynamic",
    "run_static",
    "shaken_scene",
    "synthetic_static_data",
    "synthetic_tracks",
    "with_parameters",
]

#: parameters of the static fit (N/mm, N/mm, N mm/rad)
STATIC_PARAMETERS = ("k_stretch", "k_shear", "k_rot")
#: parameters of the dynamic fit (zeta: ground-damping ratio)
DYNAMIC_PARAMETERS = ("k_stretch", "k_shear", "k_rot", "zeta")
UNITS = {"k_stretch": "N/mm", "k_shear": "N/mm", "k_rot": "N mm/rad", "zeta": "1"}
#: relative standard error above which a parameter is reported as not identifiable
IDENTIFIABLE_REL_STD = 0.05
_FD_STEP = 1e-6  # forward-difference step in log parameters
_LOG_RANGE = math.log(100.0)  # fits stay within a factor 100 of the initial values
CONTINUATION_STEPS = 4  # load steps from the unloaded specimen to each test point


@dataclass
class Fit:
    """Result of a calibration: ``values`` and ``initial`` (by parameter name, in UNITS),
    ``rel_std`` (relative standard errors), ``correlation`` (p x p), ``cond`` (condition number of
    J^T J), ``rms`` (residual RMS, N or mm), ``n_data``, ``n_evaluations`` and solver ``info``."""

    names: list[str]
    values: dict[str, float]
    initial: dict[str, float]
    rel_std: dict[str, float]
    correlation: np.ndarray
    cond: float
    rms: float
    n_data: int
    n_evaluations: int
    info: dict = field(default_factory=dict)

    def report(self, truth: dict[str, float] | None = None) -> dict:
        """Plain-data report: per parameter value, unit, initial, standard error (absolute and
        relative), identifiable or not, and the error against ``truth`` when known."""
        params = {}
        for n in self.names:
            entry = {
                "value": self.values[n], "unit": UNITS[n], "initial": self.initial[n],
                "std": self.values[n] * self.rel_std[n], "rel_std": self.rel_std[n],
                "identifiable": bool(self.rel_std[n] < IDENTIFIABLE_REL_STD),
            }
            if truth is not None and n in truth:
                entry["true"] = truth[n]
                entry["rel_error"] = self.values[n] / truth[n] - 1.0
            params[n] = entry
        return {
            "parameters": params, "correlation": self.correlation.tolist(), "condition_number_JTJ": self.cond,
            "residual_rms": self.rms, "n_data": self.n_data, "n_evaluations": self.n_evaluations, **self.info,
        }


def _covariance(jac: np.ndarray, resid: np.ndarray, n_params: int) -> tuple[np.ndarray, np.ndarray, float]:
    """(relative standard errors, correlation, cond(J^T J)) from the Jacobian in log parameters."""
    jtj = jac.T @ jac
    dof = max(resid.size - n_params, 1)
    s2 = float(resid @ resid) / dof
    cond = float(np.linalg.cond(jtj))
    if not cond < 1e14:  # a direction the data do not constrain at all
        return np.full(n_params, np.inf), np.full((n_params, n_params), np.nan), cond
    cov = s2 * np.linalg.inv(jtj)
    std = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    return np.expm1(std), cov / np.outer(std, std).clip(1e-300), cond


def _levenberg_marquardt(
    residuals_and_jacobian: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]], x0: np.ndarray, desc: str, max_evals: int = 60
) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    """Minimise |r(x)|^2 (scipy's trust-region least squares, a bounded Levenberg-Marquardt;
    log-parameters kept within a factor 100 of the start) where one call gives r and its Jacobian
    together; return (x, r, J at x, number of calls)."""
    cache: dict[bytes, tuple[np.ndarray, np.ndarray]] = {}
    bar = tqdm(desc=desc, unit="eval", leave=False)

    def both(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        key = np.asarray(x, float).tobytes()
        if key not in cache:
            cache.clear()
            cache[key] = residuals_and_jacobian(np.asarray(x, float))
            bar.update(1)
            bar.set_postfix(rms=f"{np.sqrt(np.mean(cache[key][0] ** 2)):.4g}")
        return cache[key]

    try:
        sol = least_squares(
            lambda x: both(x)[0], x0, jac=lambda x: both(x)[1], method="trf", x_scale=1.0, bounds=(x0 - _LOG_RANGE, x0 + _LOG_RANGE),
            max_nfev=max_evals, xtol=1e-10, ftol=1e-12,
        )
    finally:
        bar.close()
    r, jac = both(sol.x)
    return sol.x, r, jac, bar.n


# ---------------------------------------------------------------------------- static
@dataclass(frozen=True)
class StaticSpecimen:
    """A rotating-squares specimen (default 4 x 4, 15 degrees, 15 mm spacing, hinge ratio 0.15)
    gripped at the bottom row (fixed) and the top row (moved, rotation held)."""

    n_cols: int = 4
    n_rows: int = 4
    angle_deg: float = 15.0
    spacing_mm: float = 15.0
    hinge_ratio: float = 0.15

    def __post_init__(self) -> None:
        if self.n_rows < 3:
            raise ConfigError(f"a static specimen needs at least 3 rows (free blocks between the grips), got {self.n_rows}")

    def scene(self, k: torch.Tensor) -> Scene:
        """Scene with hinge stiffness ``k`` (B, 3) = (k_stretch, k_shear, k_rot) per batch element."""
        design = rotating_squares(self.n_cols, self.n_rows, self.angle_deg, self.spacing_mm, self.hinge_ratio)
        return Scene(design, (Hinges(k[:, :1], k[:, 1:2], k[:, 2:3]),))

    @property
    def grips(self) -> tuple[list[int], list[int]]:
        """(fixed bottom-row blocks, moving top-row blocks)."""
        n = self.n_cols
        return list(range(n)), list(range((self.n_rows - 1) * n, self.n_rows * n))

    def forces(
        self, k: torch.Tensor, directions_deg: np.ndarray, displacements_mm: np.ndarray, start: torch.Tensor | None = None,
        tol_n: float = 1e-9, max_iter: int = 40,
    ) -> tuple[np.ndarray, torch.Tensor]:
        """Grip force (N) along the drive direction for every batch element's stiffness ``k``
        (B, 3) and every test point: ``directions_deg`` and ``displacements_mm`` (P,) describe the
        points. Returns the forces (B, P) and the equilibria (B * P, n_free_dofs). Without
        ``start`` every point is reached by continuation in equal steps of its displacement; with
        ``start`` (equilibria of a nearby stiffness) Newton starts from there."""
        k = torch.as_tensor(k, dtype=torch.float64).reshape(-1, 3)
        n_k, n_p = k.shape[0], len(displacements_mm)
        system = System(self.scene(k.repeat_interleave(n_p, 0)))
        n = system.n_blocks
        fixed, moving = self.grips
        free = torch.tensor([b * 3 + j for b in range(n) if b not in fixed and b not in moving for j in range(3)])
        move_idx = torch.tensor([b * 3 + j for b in moving for j in range(2)])
        ang = np.radians(np.asarray(directions_deg, float))
        u = torch.as_tensor(np.stack([np.cos(ang), np.sin(ang)], -1), dtype=torch.float64)  # (P, 2)
        d = torch.as_tensor(np.asarray(displacements_mm, float), dtype=torch.float64)
        grip = (d[:, None] * u).repeat(1, len(moving)).repeat(n_k, 1)  # (B*P, 2 * n_moving)

        def energy(x: torch.Tensor, g: torch.Tensor) -> torch.Tensor:
            q = torch.zeros(x.shape[0], n * 3, dtype=x.dtype).index_copy(1, free, x).index_copy(1, move_idx, g)
            return system.potential(q.reshape(-1, n, 3))

        if start is not None and start.shape == (n_k * n_p, free.numel()):
            x = _newton(lambda x_: energy(x_, grip), start, tol_n, max_iter)
        else:  # continuation: every point's grip displacement in CONTINUATION_STEPS equal steps
            x = torch.zeros(n_k * n_p, free.numel(), dtype=torch.float64)
            for frac in np.linspace(0.0, 1.0, CONTINUATION_STEPS + 1)[1:]:
                x = _newton(lambda x_, s=float(frac): energy(x_, grip * s), x, tol_n, max_iter)
        g = grip.clone().requires_grad_(True)
        (dE,) = torch.autograd.grad(energy(x, g).sum(), g)
        force = (dE.reshape(n_k * n_p, len(moving), 2) * u.repeat(n_k, 1)[:, None]).sum((-1, -2))
        return force.reshape(n_k, n_p).numpy(), x


def _newton(energy: Callable[[torch.Tensor], torch.Tensor], x: torch.Tensor, tol: float, max_iter: int) -> torch.Tensor:
    """Batched Newton's method for stationary energy (B,) over x (B, m), exact Hessian by
    autograd, step halved (per element) while the energy rises. Raises when it does not converge."""
    m = x.shape[1]
    eye = torch.eye(m, dtype=x.dtype).unsqueeze(1).expand(m, x.shape[0], m)
    for _ in range(max_iter):
        x = x.detach().requires_grad_(True)
        e = energy(x)
        (g,) = torch.autograd.grad(e.sum(), x, create_graph=True)
        if float(g.detach().abs().max()) < tol:
            return x.detach()
        (h,) = torch.autograd.grad(g, x, grad_outputs=eye, is_grads_batched=True)
        step = torch.linalg.solve(h.permute(1, 0, 2), -g.detach())
        with torch.no_grad():
            alpha = torch.ones(x.shape[0], 1, dtype=x.dtype)
            for _ in range(8):
                worse = energy(x + alpha * step) > e + 1e-12 * e.abs()
                if not bool(worse.any()):
                    break
                alpha = torch.where(worse[:, None], 0.5 * alpha, alpha)
            x = x + alpha * step
    raise ConfigError(f"static equilibrium not found in {max_iter} Newton steps (residual force {float(g.detach().abs().max()):.3g} N):"
                      " the displacement is too large for a stable state")


def fit_static(
    specimen: StaticSpecimen,
    directions_deg: np.ndarray,
    displacements_mm: np.ndarray,
    forces_n: np.ndarray,
    initial: dict[str, float],
    parameters: tuple[str, ...] = STATIC_PARAMETERS,
) -> Fit:
    """Fit ``parameters`` (a subset of k_stretch, k_shear, k_rot; the others stay at ``initial``)
    to measured grip forces (N) at the given directions (deg) and displacements (mm)."""
    unknown = set(parameters) - set(STATIC_PARAMETERS)
    if unknown or not parameters:
        raise ConfigError(f"static fit: unknown parameters {sorted(unknown)}; choose from {list(STATIC_PARAMETERS)}")
    missing = set(STATIC_PARAMETERS) - set(initial)
    if missing:
        raise ConfigError(f"static fit: initial values missing for {sorted(missing)}")
    forces_n = np.asarray(forces_n, float)
    idx = [STATIC_PARAMETERS.index(p) for p in parameters]
    base = np.log([initial[p] for p in STATIC_PARAMETERS])

    def stiffness(logs: np.ndarray) -> np.ndarray:
        full = base.copy()
        full[idx] = logs
        return np.exp(full)

    last: dict[str, torch.Tensor] = {}

    def both(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        rows = [stiffness(x)] + [stiffness(x + _FD_STEP * np.eye(len(idx))[j]) for j in range(len(idx))]
        f, last["x"] = specimen.forces(torch.tensor(np.array(rows)), directions_deg, displacements_mm, start=last.get("x"))
        return f[0] - forces_n, ((f[1:] - f[0]) / _FD_STEP).T

    x, r, jac, n_eval = _levenberg_marquardt(both, base[idx], "static fit")
    rel_std, corr, cond = _covariance(jac, r, len(idx))
    values = dict(zip(STATIC_PARAMETERS, stiffness(x).tolist()))
    return Fit(
        list(parameters), {p: values[p] for p in parameters}, {p: float(initial[p]) for p in parameters},
        dict(zip(parameters, rel_std.tolist())), corr, cond, float(np.sqrt(np.mean(r**2))), int(r.size), n_eval,
        {"fixed": {p: float(initial[p]) for p in STATIC_PARAMETERS if p not in parameters}},
    )


# ---------------------------------------------------------------------------- dynamic
def with_parameters(scene: Scene, values: dict[str, torch.Tensor | float]) -> Scene:
    """``scene`` with hinge stiffnesses and/or the ground-damping ratio replaced (tensors of shape
    (B, 1) give a batch; tensors may carry gradients). The scene must list hinges and ground_damping."""
    hinges, damping = scene.effect("hinges"), scene.effect("ground_damping")
    if hinges is None or damping is None:
        raise ConfigError("dynamic calibration needs a scene with 'hinges' and 'ground_damping' effects")
    if "zeta" in values and (damping.c_xy is not None or damping.c_theta is not None):
        raise ConfigError("ground_damping gives c_xy/c_theta directly: fit zeta only when damping follows from zeta")
    new_h = Hinges(**{k: values.get(k, getattr(hinges, k)) for k in ("k_stretch", "k_shear", "k_rot")})
    new_d = GroundDamping(zeta=values.get("zeta", damping.zeta), spacing=damping.spacing, c_xy=damping.c_xy, c_theta=damping.c_theta)
    swap = {"hinges": new_h, "ground_damping": new_d}
    return scene.replace(effects=tuple(swap.get(e.name, e) for e in scene.effects))


def marker_positions(traj, scene: Scene, blocks: list[int]) -> torch.Tensor:
    """Absolute centroid positions (B, n_t, n_markers, 2) mm of ``blocks`` along ``traj``."""
    corners = scene.design.corners if scene.design.corners.dim() == 3 else scene.design.corners[0]
    centroid = mass_properties(corners.to(traj.q.dtype)).centroid[blocks]
    return centroid + traj.q[:, :, blocks, :2]


def _offset_free(diff: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Residuals (B, n_t, m, 2) with each marker's and axis's mean over its seen frames removed
    (``mask`` (n_t, m, 1): True where the marker was seen)."""
    w = mask.to(diff.dtype).unsqueeze(0)
    mean = (diff * w).sum(1, keepdim=True) / w.sum(1, keepdim=True).clamp_min(1)
    return (diff - mean) * w


def fit_dynamic(
    scene: Scene,
    t_s: np.ndarray,
    xy_mm: np.ndarray,
    blocks: list[int],
    initial: dict[str, float],
    parameters: tuple[str, ...] = ("k_shear", "k_rot", "zeta"),
    method: str = "gauss_newton",
    cfl: float = DEFAULT_CFL,
    max_evals: int = 40,
) -> Fit:
    """Fit ``parameters`` (of k_stretch, k_shear, k_rot, zeta) so that the simulated centroids of
    ``blocks`` follow the measured marker positions ``xy_mm`` (n_t, n_markers, 2) mm (NaN where
    lost) at times ``t_s`` (s from the start of the drive). Parameters not fitted keep the scene's
    values. ``cfl``: step of the fit's simulations (dt * omega_max; Verlet is stable below 2;
    larger is faster but adds integration error to the model).
    ``method``: ``gauss_newton`` or ``lbfgs`` (see the module docstring)."""
    unknown = set(parameters) - set(DYNAMIC_PARAMETERS)
    if unknown or not parameters:
        raise ConfigError(f"dynamic fit: unknown parameters {sorted(unknown)}; choose from {list(DYNAMIC_PARAMETERS)}")
    if method not in ("gauss_newton", "lbfgs"):
        raise ConfigError(f"dynamic fit: unknown method {method!r}; use gauss_newton or lbfgs")
    missing = set(parameters) - set(initial)
    if missing:
        raise ConfigError(f"dynamic fit: initial values missing for {sorted(missing)}")
    xy = torch.as_tensor(np.asarray(xy_mm, float))
    if xy.shape != (len(t_s), len(blocks), 2):
        raise ConfigError(f"dynamic fit: positions of shape {tuple(xy.shape)} do not match {len(t_s)} times x {len(blocks)} markers x 2")
    mask = torch.isfinite(xy).all(-1, keepdim=True)
    target = torch.nan_to_num(xy)
    t_out = torch.as_tensor(np.asarray(t_s, float))
    t_end = float(t_out[-1])
    names = list(parameters)

    def residuals(logs: torch.Tensor) -> torch.Tensor:
        """Offset-free residuals (B, n_t, m, 2) mm for log-parameters (B, p)."""
        sc = with_parameters(scene, {n: torch.exp(logs[:, j : j + 1]) for j, n in enumerate(names)})
        traj = simulate(sc, t_end, saveat=SaveAt(t_out=t_out), solver=Solver(cfl=cfl), checks=Checks(energy=False, max_energy_error=None))
        return _offset_free(marker_positions(traj, sc, blocks) - target, mask)

    x0 = np.log([initial[n] for n in names])
    n_data = int(mask.sum()) * 2

    def both(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        logs = torch.as_tensor(np.vstack([x, x + _FD_STEP * np.eye(len(x))]))
        with torch.no_grad():
            r = residuals(logs).reshape(len(x) + 1, -1)[:, mask.expand_as(target).reshape(-1)].numpy()
        return r[0], ((r[1:] - r[0]) / _FD_STEP).T

    if method == "gauss_newton":
        x, r, jac, n_eval = _levenberg_marquardt(both, x0, "dynamic fit", max_evals)
    else:
        x, n_eval = _lbfgs(lambda logs: 0.5 * residuals(logs).pow(2).sum(), x0, max_evals)
        r, jac = both(x)
    rel_std, corr, cond = _covariance(jac, r, len(x))
    values = dict(zip(names, np.exp(x).tolist()))
    return Fit(
        names, values, {n: float(initial[n]) for n in names}, dict(zip(names, rel_std.tolist())), corr, cond,
        float(np.sqrt(np.mean(r**2))), n_data, n_eval, {"method": method, "cfl": cfl},
    )


def _lbfgs(loss: Callable[[torch.Tensor], torch.Tensor], x0: np.ndarray, max_evals: int) -> tuple[np.ndarray, int]:
    """Minimise ``loss`` of log-parameters (1, p) with L-BFGS (strong Wolfe line search) on
    autograd gradients through the simulator; return (x, number of loss evaluations)."""
    x = torch.tensor(x0[None], dtype=torch.float64, requires_grad=True)
    opt = torch.optim.LBFGS([x], lr=1.0, max_iter=max_evals, max_eval=max_evals, tolerance_grad=1e-12, tolerance_change=1e-14, line_search_fn="strong_wolfe")
    bar = tqdm(desc="dynamic fit (L-BFGS)", unit="eval", leave=False)

    def closure() -> torch.Tensor:
        opt.zero_grad()
        value = loss(x)
        value.backward()
        bar.update(1)
        bar.set_postfix(loss=f"{float(value.detach()):.4g}")
        return value

    try:
        opt.step(closure)
    finally:
        bar.close()
    return x.detach().numpy()[0], bar.n


def pulse(amplitude_mm: float, rise_s: float, hold_until_s: float) -> Sampled:
    """A triangular displacement pulse: 0 -> ``amplitude_mm`` in ``rise_s``, back to 0 in another
    ``rise_s``, then held at 0 until ``hold_until_s`` (s): excites the low modes, then rings down."""
    if not (rise_s > 0 and hold_until_s > 2 * rise_s):
        raise ConfigError(f"pulse needs rise_s > 0 and hold_until_s > 2 rise_s, got {rise_s}, {hold_until_s}")
    return Sampled([0.0, rise_s, 2 * rise_s, hold_until_s], [0.0, amplitude_mm, 0.0, 0.0])


def shaken_scene(n_cols: int, n_rows: int, signal, stiffness: tuple[float, float, float], zeta: float, angle_deg: float = 15.0) -> Scene:
    """Rotating squares with the bottom corner blocks clamped and the bottom-middle block driven
    vertically by ``signal`` (the thesis's clamped set-up), hinges and ground damping only."""
    design = rotating_squares(n_cols, n_rows, angle_deg)
    return Scene(
        design, (Hinges(*stiffness), GroundDamping(zeta=zeta)), clamps=(Clamp(0), Clamp(n_cols - 1)),
        drives=(PrescribedMotion(n_cols // 2, signal),), endeffector=n_cols * n_rows - 1,
    )


# ---------------------------------------------------------------------------- plots
def plot_static(path: str | Path, tests: dict[str, tuple[float, np.ndarray, np.ndarray]], model: dict[str, tuple[np.ndarray, np.ndarray]], title: str) -> None:
    """Force-displacement overlay: per test name, data (direction, d mm, F N) as points and the
    fitted model (d mm, F N) as a line."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(tests), figsize=(4.2 * len(tests), 3.8), squeeze=False)
    for ax, (name, (_, d, f)) in zip(axes[0], tests.items()):
        ax.plot(d, f, "o", ms=4, label="data")
        ax.plot(*model[name], "-", label="fitted model")
        ax.set_title(name)
        ax.set_xlabel("grip displacement (mm)")
        ax.set_ylabel("grip force (N)")
        ax.grid(alpha=0.3)
    axes[0][0].legend(fontsize=8)
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def plot_dynamic(path: str | Path, t_s: np.ndarray, data: np.ndarray, model: np.ndarray, names: list[str], title: str) -> None:
    """Displacement (from each marker's mean) vs time per marker and axis: data points and the
    fitted model; ``data`` and ``model`` (n_t, m, 2) mm, NaN where lost."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    m = data.shape[1]
    fig, axes = plt.subplots(m, 2, figsize=(10, 1.9 * m + 0.6), squeeze=False, sharex=True)
    for k in range(m):
        for j, axis in enumerate("xy"):
            ax = axes[k][j]
            offset = np.nanmean(data[:, k, j] - model[:, k, j])
            ax.plot(t_s, data[:, k, j] - np.nanmean(data[:, k, j]), ".", ms=3, label="data")
            ax.plot(t_s, model[:, k, j] + offset - np.nanmean(data[:, k, j]), "-", lw=1, label="fitted model")
            ax.set_ylabel(f"{names[k]} {axis} (mm)", fontsize=8)
            ax.grid(alpha=0.3)
    axes[-1][0].set_xlabel("t (s)")
    axes[-1][1].set_xlabel("t (s)")
    axes[0][0].legend(fontsize=7)
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


# ---------------------------------------------------------------------------- configs and runs
def synthetic_static_data(
    specimen: StaticSpecimen, tests: dict[str, float], displacements_mm: np.ndarray, truth: dict[str, float], noise_n: float, seed: int = 0
) -> list[tuple[str, float, float]]:
    """Rows (test, displacement mm, force N) of every test (name -> grip direction, deg) at
    ``displacements_mm``, from stiffness ``truth`` plus Gaussian force noise ``noise_n`` (N)."""
    names = [n for n in tests for _ in displacements_mm]
    dirs = np.array([tests[n] for n in names])
    d = np.tile(np.asarray(displacements_mm, float), len(tests))
    f, _ = specimen.forces(torch.tensor([[truth[p] for p in STATIC_PARAMETERS]]), dirs, d)
    f = f[0] + np.random.default_rng(seed).normal(0.0, noise_n, f.shape[1])
    return list(zip(names, d.tolist(), f.tolist()))


def read_static_csv(path: str | Path) -> list[tuple[str, float, float]]:
    """Rows (test, displacement_mm, force_N) of a CSV with that header ('#' lines are comments)."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"static test data {path} does not exist")
    lines = [ln for ln in path.read_text().splitlines() if ln.strip() and not ln.startswith("#")]
    if not lines or [c.strip() for c in lines[0].split(",")] != ["test", "displacement_mm", "force_N"]:
        raise ConfigError(f"{path}: expected the header test,displacement_mm,force_N")
    rows = []
    for i, ln in enumerate(lines[1:], start=2):
        parts = [c.strip() for c in ln.split(",")]
        try:
            rows.append((parts[0], float(parts[1]), float(parts[2])))
        except (IndexError, ValueError):
            raise ConfigError(f"{path}: data line {i} is not test,displacement_mm,force_N: {ln!r}") from None
    return rows


def _initial(cfg: dict, names: tuple[str, ...], where: str) -> dict[str, float]:
    init = cfg.get("initial", {})
    missing = [n for n in names if n not in init]
    if missing:
        raise ConfigError(f"{where}.initial: give starting values for {missing}")
    return {n: float(init[n]) for n in names}


def run_static(cfg: dict, out: Path) -> dict:
    """``metarobo calibrate static``: fit the config's static tests, write result.json and
    fit.png into ``out``; return the report. Keys: specimen, tests (name -> direction deg), data
    (CSV), fit (parameters), initial (all three stiffnesses), truth (optional)."""
    from metarobo.outputs import write_json

    spec = StaticSpecimen(**cfg.get("specimen", {}))
    tests = {str(k): float(v) for k, v in cfg.get("tests", {"tension": 90, "compression": -90, "shear": 0}).items()}
    if "data" not in cfg:
        raise ConfigError("static calibration: give data: a CSV with test,displacement_mm,force_N")
    data_path = Path(cfg.get("_base_dir", ".")) / cfg["data"]
    rows = read_static_csv(data_path)
    unknown = sorted({r[0] for r in rows} - set(tests))
    if unknown:
        raise ConfigError(f"{data_path}: tests {unknown} have no direction in the config's tests: {sorted(tests)}")
    names = tuple(cfg.get("fit", STATIC_PARAMETERS))
    initial = _initial(cfg, STATIC_PARAMETERS, "static calibration")
    dirs = np.array([tests[r[0]] for r in rows])
    d = np.array([r[1] for r in rows])
    f = np.array([r[2] for r in rows])
    fit = fit_static(spec, dirs, d, f, initial, names)
    report = fit.report(cfg.get("truth"))
    k = {**initial, **fit.values}
    k_row = torch.tensor([[k[p] for p in STATIC_PARAMETERS]])
    report["sensitivity_rel_force_per_rel_k"] = _static_sensitivity(spec, tests, float(np.abs(d).max()), k)
    curves, measured = {}, {}
    for name, direction in tests.items():
        sel = np.array([r[0] == name for r in rows])
        measured[name] = (direction, d[sel], f[sel])
        dd = np.linspace(0.0, float(np.abs(d[sel]).max()), 9)
        curves[name] = (dd, spec.forces(k_row, np.full(dd.size, direction), dd)[0][0])
    report.update({"data": str(data_path), "tests_direction_deg": tests, "specimen": vars(spec)})
    plot_static(out / "fit.png", measured, curves, _title(fit))
    write_json(out / "result.json", report)
    return report


def _static_sensitivity(spec: StaticSpecimen, tests: dict[str, float], d_max: float, k: dict[str, float]) -> dict[str, dict[str, float]]:
    """d ln F / d ln k of each test's force at the largest displacement, per parameter: what each
    test can tell about each stiffness (near 0: nothing)."""
    rows = [[k[p] * (1.0 + 1e-4 * (p == q)) for p in STATIC_PARAMETERS] for q in (None, *STATIC_PARAMETERS)]
    f, _ = spec.forces(torch.tensor(rows), np.array(list(tests.values())), np.full(len(tests), d_max))
    return {q: {t: float((f[j + 1, i] - f[0, i]) / f[0, i] / 1e-4) for i, t in enumerate(tests)} for j, q in enumerate(STATIC_PARAMETERS)}


def _title(fit: Fit) -> str:
    parts = [
        f"{n} = {fit.values[n]:.4g} {UNITS[n]} " + (f"(+/- {100 * fit.rel_std[n]:.2g} %)" if fit.rel_std[n] < IDENTIFIABLE_REL_STD else "(not identifiable)")
        for n in fit.names
    ]
    return "fitted: " + ", ".join(parts) + f"; residual RMS {fit.rms:.3g}"


def run_dynamic(cfg: dict, out: Path) -> dict:
    """``metarobo calibrate dynamic``: fit the scene's stiffness/damping to tracked markers,
    write result.json, fit.png and fit.npz into ``out``; return the report. Keys: the scene (as in
    any experiment config), markers (blocks carrying m0, m1, ... in tracks.csv order), data
    (tracks: a tracks.csv) or synthetic (render the scene with known values, track, fit), fit
    (parameters, initial, method, cfl, max_evals)."""
    from metarobo.outputs import write_json
    from metarobo.scene import grid_block, scene_from_config
    from metarobo.tracking import read_tracks_csv

    scene = scene_from_config(cfg)
    d = scene.design
    blocks = [grid_block(b, d.n_cols, d.n_rows) for b in cfg.get("markers", [])]
    if not blocks:
        raise ConfigError("dynamic calibration: list markers: the blocks carrying m0, m1, ... (ids or [col, row])")
    fit_cfg = dict(cfg.get("fit", {}))
    names = tuple(fit_cfg.get("parameters", ("k_shear", "k_rot", "zeta")))
    initial = _initial(fit_cfg, names, "fit")
    truth = None
    if "synthetic" in cfg:
        syn = cfg["synthetic"]
        truth = {k: float(v) for k, v in syn.get("truth", {}).items()}
        t_s, xy, source = synthetic_tracks(with_parameters(scene, truth), blocks, out, syn)
    elif "tracks" in cfg.get("data", {}):
        source = Path(cfg.get("_base_dir", ".")) / cfg["data"]["tracks"]
        t_s, marker_names, xy = read_tracks_csv(source)
        if len(marker_names) != len(blocks):
            raise ConfigError(f"{source} holds {len(marker_names)} markers {marker_names} but the config lists {len(blocks)} marker blocks")
        t_s = t_s - t_s[0] + float(cfg["data"].get("t0_s", 0.0))
    else:
        raise ConfigError("dynamic calibration: give data: {tracks: tracks.csv} or a synthetic: section")
    fit = fit_dynamic(
        with_parameters(scene, initial), t_s, xy, blocks, initial, names, method=fit_cfg.get("method", "gauss_newton"),
        cfl=float(fit_cfg.get("cfl", DEFAULT_CFL)), max_evals=int(fit_cfg.get("max_evals", 40)),
    )
    fitted = with_parameters(scene, fit.values)
    traj = simulate(fitted, float(t_s[-1]), saveat=SaveAt(t_out=torch.as_tensor(t_s)), solver=Solver(cfl=fit.info["cfl"]),
                    checks=Checks(energy=False, max_energy_error=None))
    model = marker_positions(traj, fitted, blocks)[0].numpy()
    np.savez(out / "fit.npz", t_s=t_s, data_xy_mm=xy, model_xy_mm=model, blocks=np.array(blocks))
    plot_dynamic(out / "fit.png", t_s, xy, model, [f"m{k} (block {b})" for k, b in enumerate(blocks)], _title(fit))
    report = {**fit.report(truth), "data": str(source), "marker_blocks": blocks, "n_frames": len(t_s)}
    write_json(out / "result.json", report)
    return report


def synthetic_tracks(scene: Scene, blocks: list[int], out: Path, syn: dict) -> tuple[np.ndarray, np.ndarray, str]:
    """Simulate ``scene`` (the true values), render it to ``out/synthetic.avi`` with a disc on
    each block, track the video into ``out/tracks.csv``: return (t_s, xy_mm in the scene's frame,
    NaN where lost, and the video's path). Keys of ``syn``: t_end_s, fps, mm_per_px,
    marker_size_mm, noise_dn (8-bit counts), seed, cfl (of the simulation that makes the data)."""
    from metarobo.synthetic_video import render_trajectory
    from metarobo.tracking import track_video, write_tracks

    t_end, fps = float(syn.get("t_end_s", 0.08)), float(syn.get("fps", 1000.0))
    n = round(t_end * fps) + 1
    traj = simulate(scene, (n - 1) / fps, saveat=SaveAt(n_out=n), solver=Solver(cfl=float(syn.get("cfl", DEFAULT_CFL))))
    video = out / "synthetic.avi"
    camera, _ = render_trajectory(
        video, traj, scene, blocks, mm_per_px=float(syn.get("mm_per_px", 0.1)), fps=fps,
        marker_size_mm=float(syn.get("marker_size_mm", 3.0)), noise_dn=float(syn.get("noise_dn", 2.0)), seed=int(syn.get("seed", 0)),
    )
    tracks = track_video(video, mm_per_px=camera.mm_per_px, overlay=out / "overlay.mp4")
    write_tracks(tracks, out)
    if len(tracks.names) != len(blocks):
        raise ConfigError(f"tracking found {len(tracks.names)} markers in {video}, expected {len(blocks)}")
    return tracks.t_s, tracks.xy_mm + np.array(camera.origin_mm), str(video)
