"""Pictures of a deforming structure: frames, trajectory plots and animations (matplotlib, Agg)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
import torch
from matplotlib.collections import PolyCollection

from metarobo.geometry import mass_properties

__all__ = ["animate", "deformed_corners", "draw_structure", "plot_simulation"]


def deformed_corners(corners: torch.Tensor, q: torch.Tensor) -> np.ndarray:
    """Current corner positions (..., n, 4, 2) mm of reference ``corners`` (n, 4, 2) under DOFs q (..., n, 3)."""
    c = corners.detach().cpu().double()
    q = q.detach().cpu().double()
    centroid = mass_properties(c).centroid
    arm = c - centroid.unsqueeze(-2)
    th = q[..., 2].unsqueeze(-1)
    cs, sn = torch.cos(th), torch.sin(th)
    rot = torch.stack([cs * arm[..., 0] - sn * arm[..., 1], sn * arm[..., 0] + cs * arm[..., 1]], -1)
    return (centroid + q[..., :2]).unsqueeze(-2).add(rot).numpy()


def draw_structure(ax, corners: np.ndarray, scene=None, color: str = "0.75", edge: str = "0.3", alpha: float = 1.0) -> None:
    """Draw blocks (n, 4, 2) and mark clamped, driven and endeffector blocks of ``scene``."""
    facecolors = [color] * corners.shape[0]
    if scene is not None:
        for c in scene.clamps:
            facecolors[c.block] = "tab:blue"
        for d in scene.drives:
            facecolors[d.block] = "tab:orange"
        for s in scene.struts:
            facecolors[s.block_a] = facecolors[s.block_b] = "tab:orange"
        if scene.endeffector is not None:
            facecolors[scene.endeffector] = "tab:red"
    ax.add_collection(PolyCollection(corners, facecolors=facecolors, edgecolors=edge, linewidths=0.5, alpha=alpha))
    ax.set_aspect("equal")
    ax.autoscale_view()


def plot_simulation(traj, scene, path: str | Path) -> None:
    """Figure with the structure at the last frame, the endeffector path and the energy balance."""
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.5))
    corners = scene.design.corners if scene.design.corners.dim() == 3 else scene.design.corners[0]
    draw_structure(axes[0], deformed_corners(corners, traj.q[0, 0]), None, color="0.9", edge="0.8")
    draw_structure(axes[0], deformed_corners(corners, traj.q[0, -1]), scene, alpha=0.9)
    axes[0].set_title(f"t = {float(traj.t[-1]):.3g} s (blue clamped, orange driven, red endeffector)", fontsize=9)
    axes[0].set_xlabel("x (mm)")
    axes[0].set_ylabel("y (mm)")
    t = traj.t.detach().cpu().numpy()
    if scene.endeffector is not None:
        p = traj.endeffector_path()[0].detach().cpu().numpy()
        axes[1].scatter(p[:, 0], p[:, 1], c=t, s=4, cmap="viridis")
        axes[1].plot(p[:, 0], p[:, 1], lw=0.5, color="0.5")
        axes[1].set_aspect("equal")
        axes[1].set_title(f"endeffector (block {scene.endeffector}) displacement, colour = time")
        axes[1].set_xlabel("u_x (mm)")
        axes[1].set_ylabel("u_y (mm)")
    e = {k: v[0].detach().cpu().numpy() for k, v in traj.energies.items()}
    for k in ("kinetic", "stored", "dissipated", "work"):
        axes[2].plot(t, e[k], label=k)
    axes[2].plot(t, e["kinetic"] + e["stored"] + e["dissipated"] - e["work"], "k--", label="balance (should be 0)")
    axes[2].set_xlabel("t (s)")
    axes[2].set_ylabel("energy (mJ)")
    axes[2].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def animate(traj, scene, path: str | Path, n_frames: int = 40, fps: int = 15) -> None:
    """GIF of the deforming structure (every few output samples), with the endeffector trace."""
    from matplotlib.animation import FuncAnimation, PillowWriter

    corners = scene.design.corners if scene.design.corners.dim() == 3 else scene.design.corners[0]
    idx = np.unique(np.linspace(0, traj.t.numel() - 1, n_frames).round().astype(int))
    frames = deformed_corners(corners, traj.q[0, idx])
    fig, ax = plt.subplots(figsize=(6, 4))
    lo, hi = frames.reshape(-1, 2).min(0) - 3, frames.reshape(-1, 2).max(0) + 3
    ee = scene.endeffector
    trace = frames[:, ee].mean(1) if ee is not None else None

    def draw(k: int):
        ax.clear()
        draw_structure(ax, frames[k], scene)
        if trace is not None:
            ax.plot(trace[: k + 1, 0], trace[: k + 1, 1], "r-", lw=1)
        ax.set_xlim(lo[0], hi[0])
        ax.set_ylim(lo[1], hi[1])
        ax.set_title(f"t = {float(traj.t[idx[k]]):.4f} s")
        return []

    anim = FuncAnimation(fig, draw, frames=len(idx), blit=False)
    anim.save(str(path), writer=PillowWriter(fps=fps))
    plt.close(fig)
