"""Matplotlib figures (Agg backend) of designs, paths and studies (thesis Fig. 5 style), and a gif of
a structure in motion. Lengths in mm, times in s, frequencies in Hz."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.collections import PolyCollection

__all__ = ["animate", "deformed_corners", "family_label", "plot_design_path", "plot_floor_study", "plot_geometry", "plot_history", "plot_robustness",
           "plot_scan", "plot_sweep", "plot_trajectory"]

_INITIAL, _FINAL, _PATH, _TARGET = "#1f77b4", "#2ca02c", "#1f4fb4", "k"


def _blocks(ax, corners: np.ndarray, color: str, alpha: float = 0.35, outline: bool = False) -> None:
    kw = ({"facecolors": "none", "edgecolors": color, "linewidths": 0.8} if outline
          else {"facecolors": color, "edgecolors": color, "alpha": alpha, "linewidths": 0.5})
    ax.add_collection(PolyCollection(list(corners), **kw))


def _marks(ax, corners: np.ndarray, scene) -> None:
    """Clamped blocks hatched black, driven blocks with a red arrow, the endeffector a blue dot."""
    cen = corners.mean(1)
    span = np.ptp(corners.reshape(-1, 2), axis=0).max()
    for c in scene.clamps:
        ax.add_collection(PolyCollection([corners[c.block]], facecolors="0.2", edgecolors="k", hatch="///", alpha=0.8))
    for d in scene.drives:
        tip, tail = cen[d.block] + 0.06 * span * np.array(d.direction), cen[d.block] - 0.06 * span * np.array(d.direction)
        ax.update_datalim([tip, tail])  # an arrow whose tip lies outside the axes is not drawn
        ax.annotate("", xy=tip, xytext=tail, arrowprops={"arrowstyle": "<->", "color": "r", "lw": 2})
    if scene.endeffector is not None:
        ax.plot(*cen[scene.endeffector], "o", color=_PATH, ms=7, mec="w")


def _frame(ax, title: str) -> None:
    ax.set_aspect("equal")
    ax.autoscale_view()
    ax.set_xlabel("x (mm)")
    ax.set_ylabel("y (mm)")
    ax.set_title(title)


def plot_geometry(path: str | Path, initial: np.ndarray, final: np.ndarray, scene) -> None:
    """Initial (outline) and optimised (filled) geometry (n, 4, 2) mm with clamps, drive and endeffector."""
    fig, ax = plt.subplots(figsize=(7, 4.5))
    _blocks(ax, final, _FINAL)
    _blocks(ax, initial, _INITIAL, outline=True)
    _marks(ax, final, scene)
    _frame(ax, "geometry: initial (outline) and optimised (filled)")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def plot_design_path(path: str | Path, samples: np.ndarray, target: np.ndarray, initial: np.ndarray, final: np.ndarray, scene,
                     title: str) -> None:
    """One figure of a path design: the optimised geometry (filled, the start outlined) with its
    clamps, drive and endeffector, and the endeffector's periods (mm) against the target (mm)."""
    fig, (ax_g, ax_p) = plt.subplots(1, 2, figsize=(12, 4.8), gridspec_kw={"width_ratios": [1.6, 1]})
    _blocks(ax_g, final, _FINAL)
    _blocks(ax_g, initial, _INITIAL, outline=True)
    _marks(ax_g, final, scene)
    _frame(ax_g, "design: start (outline), optimised (filled)")
    _path_axes(ax_p, samples, target, "endeffector path (last period opaque)")
    ax_p.legend(fontsize=8, loc="best")
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _path_axes(ax, samples: np.ndarray, target: np.ndarray, title: str) -> None:
    """Every period of ``samples`` (P, n, 2) with fading alpha (last opaque) against the target points."""
    P = samples.shape[0]
    for k in range(P):
        loop = np.vstack([samples[k], samples[k, :1]]) if k == P - 1 else samples[k]
        ax.plot(loop[:, 0], loop[:, 1], "-", color=_PATH, alpha=0.1 + 0.9 * ((k + 1) / P) ** 2, lw=1.5 if k == P - 1 else 1.0)
    ax.plot(target[:, 0], target[:, 1], "o", color=_TARGET, ms=3, label="target")
    ax.plot(*target[0], "s", color="r", ms=6, label="phase 0")
    ax.set_aspect("equal")
    ax.set_xlabel("u_x (mm)")
    ax.set_ylabel("u_y (mm)")
    ax.set_title(title)


def plot_trajectory(path: str | Path, samples: np.ndarray, target: np.ndarray, title: str = "endeffector path", initial: np.ndarray | None = None) -> None:
    """Endeffector phase samples over all periods (P, n, 2) mm against the target (n, 2) mm;
    optionally the initial design's samples in a second panel."""
    panels = [(samples, title)] + ([(initial, "initial design")] if initial is not None else [])
    fig, axes = plt.subplots(1, len(panels), figsize=(5 * len(panels), 4.5), squeeze=False)
    for ax, (s, t) in zip(axes[0], panels[::-1]):
        _path_axes(ax, s, target, t)
    axes[0, -1].legend(loc="best", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def plot_history(path: str | Path, records: list[dict]) -> None:
    """Cost (mm) and constraint violation per evaluation; failed trial simulations (cost None)
    are marked at the bottom."""
    ev = np.array([r["eval"] for r in records])
    fig, ax = plt.subplots(figsize=(6, 3.5))
    cost = np.array([np.nan if r["cost_mm"] is None else r["cost_mm"] for r in records], dtype=float)
    ax.semilogy(ev, cost, "o-", ms=3, label="cost")
    ax.semilogy(ev, np.fmin.accumulate(cost), "k--", lw=1, label="best so far")
    failed = np.isnan(cost)
    if failed.any():
        ax.semilogy(ev[failed], np.full(failed.sum(), np.nanmin(cost)), "rx", ms=5, label="failed simulation")
    ax.legend(fontsize=8, loc="upper right")
    ax.set_xlabel("evaluation")
    ax.set_ylabel("cost (mm)")
    ax2 = ax.twinx()
    ax2.plot(ev, [r["violation"] for r in records], "r.", ms=3)
    ax2.set_ylabel("constraint violation (relative)", color="r")
    ax.set_title("optimisation history")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _cell(values: np.ndarray) -> float:
    """Grid spacing of sorted, evenly spaced ``values`` (1 for a single value)."""
    return float(values[1] - values[0]) if values.size > 1 else 1.0


def _cost_map(ax, fs: np.ndarray, amps: np.ndarray, cost: np.ndarray, **imshow):
    """Greyscale cost (mm) over the (f Hz, A mm) grid ``cost (n_A, n_f)``, NaN cells (failed
    simulations) hatched red; returns the image for a colour bar."""
    df, da = _cell(fs), _cell(amps)
    im = ax.imshow(cost, origin="lower", cmap="Greys", aspect="auto",
                   extent=(fs[0] - df / 2, fs[-1] + df / 2, amps[0] - da / 2, amps[-1] + da / 2), **imshow)
    for i, j in zip(*np.nonzero(np.isnan(cost))):
        ax.add_patch(plt.Rectangle((fs[j] - df / 2, amps[i] - da / 2), df, da, fill=False, hatch="xx", color="r", lw=0))
    return im


def plot_sweep(path: str | Path, sweep, target: np.ndarray, n_samples: int = 9, seed: int = 0) -> None:
    """Greyscale cost map over (f, A) with the last-period paths of a random selection of points
    drawn in their cells (scaled to fit), the optimum marked; failed points (NaN cost) are hatched
    red and never picked."""
    fs, amps, cost = sweep.frequencies_hz, sweep.amplitudes_mm, sweep.costs_mm
    df, da = _cell(fs), _cell(amps)
    fig, ax = plt.subplots(figsize=(7, 5.5))
    im = _cost_map(ax, fs, amps, cost)
    fig.colorbar(im, ax=ax, label="cost (mm)")
    ok = np.flatnonzero(np.isfinite(cost))
    rng = np.random.default_rng(seed)
    picks = rng.choice(ok, size=min(n_samples, ok.size), replace=False)
    reach = max(np.abs(sweep.paths_mm.reshape(-1, *sweep.paths_mm.shape[2:])[ok]).max(initial=0.0), np.abs(target).max(), 1e-12)
    for flat in picks:
        i, j = np.unravel_index(flat, cost.shape)
        p = sweep.paths_mm[i, j]
        sx, sy = 0.45 * df / reach, 0.45 * da / reach
        ax.plot(fs[j] + sx * target[:, 0], amps[i] + sy * target[:, 1], ".", color="orange", ms=1)
        ax.plot(fs[j] + sx * np.append(p[:, 0], p[0, 0]), amps[i] + sy * np.append(p[:, 1], p[0, 1]), "-", color=_PATH, lw=1)
    c = (cost.shape[0] // 2, cost.shape[1] // 2)
    ax.plot(fs[c[1]], amps[c[0]], "r+", ms=12, mew=2)
    ax.set_xlabel("frequency (Hz)")
    ax.set_ylabel("amplitude (mm)")
    ax.set_title("f-A sensitivity (paths: blue, target: orange)")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def plot_scan(path: str | Path, records: list[dict], starts: list[dict]) -> None:
    """The design search's scan: one panel per start family, the scan cost (mm; the best cyclic
    shift of the target with a free drive phase) over (f Hz, A mm), failed or refused points
    hatched red, the chosen MMA starts circled."""
    families = list(dict.fromkeys(family_label(r["family"]) for r in records))
    fs = np.unique([r["frequency_hz"] for r in records])
    amps = np.unique([r["amplitude_mm"] for r in records])
    ok = [r.get("cost_shifted_mm", r["cost_mm"]) for r in records if r["cost_mm"] is not None]
    vmin, vmax = (min(ok), max(ok)) if ok else (0.0, 1.0)
    n = len(families)
    cols = min(n, 4)
    rows = -(-n // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(3.6 * cols, 3.0 * rows + 0.6), squeeze=False, constrained_layout=True)
    im = None
    for ax, fam in zip(axes.flat, families):
        grid = np.full((amps.size, fs.size), np.nan)
        for r in records:
            if family_label(r["family"]) == fam and r["cost_mm"] is not None:
                grid[np.searchsorted(amps, r["amplitude_mm"]), np.searchsorted(fs, r["frequency_hz"])] = r.get("cost_shifted_mm", r["cost_mm"])
        im = _cost_map(ax, fs, amps, grid, vmin=vmin, vmax=vmax)
        for st in starts:
            if family_label(st["family"]) == fam:
                ax.plot(st["frequency_hz"], st["amplitude_mm"], "o", mfc="none", mec="tab:orange", ms=10, mew=2)
        ax.set_title(fam or "config design", fontsize=9)
        ax.set_xlabel("f (Hz)")
        ax.set_ylabel("A (mm)")
    for ax in list(axes.flat)[n:]:
        ax.axis("off")
    if im is not None:
        fig.colorbar(im, ax=axes.ravel().tolist(), label="scan cost (mm)", shrink=0.8)
    fig.suptitle("design search scan: cost per start family (red: blocks overlap/crush, start refused or beyond the actuator limits;"
                 " orange: MMA starts)", fontsize=10)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def family_label(family: dict) -> str:
    """A start family's parameters as a short label, e.g. ``angle_deg=25, hinge_ratio=0.15``."""
    return ", ".join(f"{k}={v:g}" for k, v in family.items())


def plot_robustness(path: str | Path, result, design: np.ndarray) -> None:
    """Cost vs error factor (mean, min-max band, every sample) and the perturbed geometry of the
    largest error factor with a valid sample over the unperturbed one."""
    stats = result.stats()
    e = np.array([s["error_factor"] for s in stats])
    mean = np.array([np.nan if s["mean_cost_mm"] is None else s["mean_cost_mm"] for s in stats])
    lo = np.array([np.nan if s["min_cost_mm"] is None else s["min_cost_mm"] for s in stats])
    hi = np.array([np.nan if s["max_cost_mm"] is None else s["max_cost_mm"] for s in stats])
    fig, (ax, ax2) = plt.subplots(1, 2, figsize=(11, 4.5))
    ax.fill_between(e, lo, hi, color=_INITIAL, alpha=0.2, label="min-max")
    ax.plot(e, mean, "o-", color=_INITIAL, label="mean")
    for ef, c in zip(result.error_factors, result.costs_mm):
        ax.plot(np.full(c.size, ef), c, ".", color="0.4", ms=3)
    for s in stats:
        if s["n_invalid"]:
            ax.annotate(f"{s['n_invalid']} invalid", (s["error_factor"], ax.get_ylim()[0]), fontsize=7, rotation=90, va="bottom")
    ax.set_xlabel(f"error factor e_f ({result.mode})")
    ax.set_ylabel("cost (mm)")
    ax.legend(fontsize=8)
    ax.set_title("manufacturing-error robustness")
    k = max((i for i, c in enumerate(result.example_corners) if c is not None), default=None)
    _blocks(ax2, design, _INITIAL, outline=True)
    if k is not None:
        _blocks(ax2, result.example_corners[k], _FINAL)
    _frame(ax2, f"perturbed geometry (e_f = {result.error_factors[k]:g})" if k is not None else "no valid perturbed design")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _centroids(corners: np.ndarray) -> np.ndarray:
    """Polygon centroids (n, 2) mm of blocks (n, 4, 2)."""
    x, y = corners[..., 0], corners[..., 1]
    x1, y1 = np.roll(x, -1, -1), np.roll(y, -1, -1)
    cr = x * y1 - x1 * y
    area = 0.5 * cr.sum(-1)
    return np.stack([((x + x1) * cr).sum(-1), ((y + y1) * cr).sum(-1)], -1) / (6 * area[..., None])


def deformed_corners(corners: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Current corners (..., n, 4, 2) mm of reference ``corners`` (n, 4, 2) at DOFs ``q`` (..., n, 3)."""
    cen = _centroids(corners)
    arm = corners - cen[:, None, :]
    c, s = np.cos(q[..., 2])[..., None], np.sin(q[..., 2])[..., None]
    rot = np.stack([c * arm[..., 0] - s * arm[..., 1], s * arm[..., 0] + c * arm[..., 1]], -1)
    return cen[:, None, :] + q[..., None, :2] + rot


def _magnification(corners: np.ndarray, displacement: np.ndarray, visible: float = 0.15) -> float:
    """Factor (>= 1) that makes the largest ``displacement`` (..., 2) mm ``visible`` x the block size."""
    x, y = corners[..., 0], corners[..., 1]
    size = float(np.sqrt(np.abs(0.5 * (x * np.roll(y, -1, -1) - np.roll(x, -1, -1) * y).sum(-1))).mean())
    peak = float(np.abs(displacement).max()) if displacement.size else 0.0
    return max(1.0, visible * size / peak) if peak > 0 else 1.0


def animate(path: str | Path, corners: np.ndarray, q: np.ndarray, scene, trail: np.ndarray | None = None, fps: int = 20) -> None:
    """Gif (PillowWriter) of the structure at the frames ``q`` (n_frames, n, 3), with the
    endeffector's ``trail`` (n_frames, 2) displacement (mm) drawn from its rest position. Small
    motions (of the endeffector, else of any block) are magnified: displacements and rotations
    x k >= 1, shown in the title."""
    from matplotlib.animation import FuncAnimation, PillowWriter

    k_mag = _magnification(corners, q[..., :2] if trail is None else trail)
    q = q * k_mag
    trail = None if trail is None else trail * k_mag
    frames = deformed_corners(corners, q)
    fig, ax = plt.subplots(figsize=(5, 3.4))
    ax.set_title(f"displacements x {k_mag:.3g}" if k_mag > 1 else "", fontsize=8)
    lo, hi = frames.reshape(-1, 2).min(0), frames.reshape(-1, 2).max(0)
    pad = 0.05 * (hi - lo).max()
    ax.set_xlim(lo[0] - pad, hi[0] + pad)
    ax.set_ylim(lo[1] - pad, hi[1] + pad)
    ax.set_aspect("equal")
    ax.set_axis_off()
    colours = np.array([_FINAL] * corners.shape[0], dtype=object)
    colours[[c.block for c in scene.clamps]] = "0.25"
    colours[[d.block for d in scene.drives]] = "r"
    coll = PolyCollection(list(frames[0]), facecolors=list(colours), edgecolors="k", linewidths=0.3, alpha=0.7)
    ax.add_collection(coll)
    ee = scene.endeffector
    rest = _centroids(corners)[ee] if ee is not None else None
    (line,) = ax.plot([], [], "-", color=_PATH, lw=1.2)

    def update(k: int):
        coll.set_verts(list(frames[k]))
        if trail is not None and rest is not None:
            line.set_data(rest[0] + trail[: k + 1, 0], rest[1] + trail[: k + 1, 1])
        return coll, line

    anim = FuncAnimation(fig, update, frames=frames.shape[0], blit=False)
    anim.save(str(path), writer=PillowWriter(fps=fps), dpi=70)
    plt.close(fig)


def plot_floor_study(path: Path, res: dict, forward: float) -> None:
    """The walker's foot path without and with the floor against the target, and its body x on the floor."""
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(10, 4))
    tgt = res["target_mm"]
    ax1.plot(*np.vstack([tgt, tgt[:1]]).T, "k--", label="target ellipse")
    for key, label in (("free", "no floor (optimisation model)"), ("floor", "on the floor")):
        p = res[f"{key}_foot_path_mm"]
        ax1.plot(*np.vstack([p, p[:1]]).T, "o-", ms=2, label=f"{label}, C = {res[f'{key}_cost_mm']:.1f} mm")
    ax1.set_aspect("equal")
    ax1.set_xlabel("foot x relative to body (mm)")
    ax1.set_ylabel("foot y relative to body (mm)")
    ax1.set_title("last drive period")
    ax1.legend(fontsize=7)
    ax2.plot(res["t_s"], res["body_x_mm"], color="C1")
    ax2.set_xlabel("time (s)")
    ax2.set_ylabel("body x (mm)")
    ax2.set_title(f"on the floor: forward ({'-x' if forward < 0 else '+x'}) velocity {res['velocity_mm_s']:.2f} mm/s")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
