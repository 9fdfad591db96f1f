"""The strain measures and the contact barrier follow the public DifFlexMM model (Bordiga et al.,
Nature Materials 2024, `difflexmm/energy.py`), written out here independently in numpy from the
model's definitions, not from our kinematics:

- nodes: x = X + u_c + (R(theta) - I)(X - c), per block (centroid c, corner X);
- ligament p -> q with reference bond v0 = X_q - X_p and current bond v = x_q - x_p:
  axial strain |v|/|v0| - 1; shear strain = wrap(angle(v) - angle(R((theta_p + theta_q)/2) v0)) with
  the angles taken separately by arctan2 and wrapped by mod 2 pi; rotation theta_q - theta_p;
  E = k_s (axial l0)^2/2 + k_sh (shear l0)^2/2 + k_r rot^2/2;
- contact: the void angles measured on the current edge directions (no rigid-edge shortcut), with
  E = k_c/4 (c - m)^2 (1/(x+1) - 1/(x-1) - 2), x = (a - c)/(c - m), for m <= a < c.

A scene built the same way must then give the same energies, hence the same forces and trajectory.
"""

import math

import numpy as np
import torch
from conftest import Contact, Hinges, random_state, small_scene

from metarobo.kinematics import compute_kinematics
from metarobo.system import System

K = (19.48, 3.683, 2.64)


def _nodes(corners: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Current corner positions (n, 4, 2) from reference corners (n, 4, 2) and block DOFs (n, 3)."""
    c = corners.mean(axis=1, keepdims=True)  # squares: vertex mean = polygon centroid
    r = corners - c
    th = q[:, 2][:, None]
    rot = np.stack([np.cos(th) * r[..., 0] - np.sin(th) * r[..., 1], np.sin(th) * r[..., 0] + np.cos(th) * r[..., 1]], -1)
    return c + q[:, None, :2] + rot


def _angle(v: np.ndarray) -> np.ndarray:
    return np.arctan2(v[..., 1], v[..., 0])


def _ligament_energy(corners, hinges, q, k_s, k_sh, k_r) -> float:
    x = _nodes(corners, q)
    a, p, b, qq = hinges.T
    v0 = corners[b, qq] - corners[a, p]
    v = x[b, qq] - x[a, p]
    l0 = np.linalg.norm(v0, axis=-1)
    mean = 0.5 * (q[a, 2] + q[b, 2])
    pushed = np.stack([np.cos(mean) * v0[:, 0] - np.sin(mean) * v0[:, 1], np.sin(mean) * v0[:, 0] + np.cos(mean) * v0[:, 1]], -1)
    axial = np.linalg.norm(v, axis=-1) / l0 - 1
    shear = np.mod(_angle(v) - _angle(pushed) + np.pi, 2 * np.pi) - np.pi
    rot = q[b, 2] - q[a, 2]
    return float(np.sum(k_s * (axial * l0) ** 2 / 2 + k_sh * (shear * l0) ** 2 / 2 + k_r * rot**2 / 2))


def _signed(u: np.ndarray, w: np.ndarray) -> np.ndarray:
    return np.arctan2(u[..., 0] * w[..., 1] - u[..., 1] * w[..., 0], np.sum(u * w, -1))


def _contact_energy(corners, hinges, q, k_c, m_deg, c_deg) -> tuple[float, float]:
    """Barrier energy and the smallest closing void angle (rad). A measured angle below -90 degrees
    is a void opened past 180 degrees (atan2 wraps it), not one closed: no contact there."""
    x = _nodes(corners, q)
    a, p, b, qq = hinges.T
    nxt, prv = (lambda i: (i + 1) % 4), (lambda i: (i + 3) % 4)
    void1 = _signed(x[b, prv(qq)] - x[b, qq], x[a, nxt(p)] - x[a, p])
    void2 = _signed(x[a, prv(p)] - x[a, p], x[b, nxt(qq)] - x[b, qq])
    ang = np.concatenate([void1, void2])
    m, c = math.radians(m_deg), math.radians(c_deg)
    xx = (ang - c) / (c - m)
    e = np.where((ang >= m) & (ang < c), k_c / 4 * (c - m) ** 2 * (1 / (xx + 1) - 1 / (xx - 1) - 2), 0.0)
    return float(e.sum()), float(ang[ang > -np.pi / 2].min())


def _energy_ours(effects: tuple, which: int, q: torch.Tensor) -> tuple[System, float]:
    system = System(small_scene(n_cols=4, n_rows=3, effects=effects, drive=False, clamps=False))
    kin = compute_kinematics(torch.zeros((), dtype=torch.float64), q, torch.zeros_like(q), system.centroids, system.arms0, False)
    return system, float(system.terms[which].energy(kin)[0])


def test_ligament_energy_matches_the_difflexmm_definition_at_large_deformation():
    for scale in (0.05, 0.6, 2.5):  # up to theta of +-1.25 rad: exercises the 2 pi wrap of the shear angle
        q, _ = random_state(12, batch=1, scale=scale, seed=3)
        system, ours = _energy_ours((Hinges(*K),), 0, q)
        ref = _ligament_energy(system.corners[0].numpy(), system.hinges.numpy(), q[0].numpy(), *K)
        assert ours > 0 and math.isclose(ours, ref, rel_tol=1e-12), (scale, ours, ref)


def _checkerboard(n_cols: int, n_rows: int, angle: float, noise: float, seed: int) -> torch.Tensor:
    """Alternating block rotations +-angle (rad): the mechanism mode that closes the voids."""
    g = torch.Generator().manual_seed(seed)
    sign = torch.tensor([(-1.0) ** (i + j) for j in range(n_rows) for i in range(n_cols)], dtype=torch.float64)
    q = torch.zeros(1, n_cols * n_rows, 3, dtype=torch.float64)
    q[0, :, 2] = -sign * angle + noise * (torch.rand(n_cols * n_rows, generator=g, dtype=torch.float64) - 0.5)
    q[0, :, :2] = 0.2 * (torch.rand(n_cols * n_rows, 2, generator=g, dtype=torch.float64) - 0.5)
    return q


def test_contact_energy_matches_the_difflexmm_barrier_on_measured_void_angles():
    """Relative rotations of 55-75 degrees: the 60-degree voids close into the barrier while their
    120-degree partners open past 180 degrees (which must stay contact-free, as in DifFlexMM)."""
    contact = Contact()  # paper values: k_c = k_rot, m = -15 deg, c = -10 deg
    floor = math.radians(contact.min_angle_deg)
    hits = 0
    for seed in range(12):
        q = _checkerboard(4, 3, math.radians(27.5 + 10 * seed / 11), math.radians(3.0), seed)
        system, ours = _energy_ours((Hinges(*K), contact), 1, q)
        ref, smallest = _contact_energy(system.corners[0].numpy(), system.hinges.numpy(), q[0].numpy(), K[2], contact.min_angle_deg, contact.cutoff_angle_deg)
        if smallest < floor:  # past the minimum angle DifFlexMM's barrier is undefined (ours goes on linearly)
            continue
        assert math.isclose(ours, ref, rel_tol=1e-10, abs_tol=1e-14), (seed, ours, ref)
        hits += ref > 0
    assert hits >= 3, hits  # enough states close voids into the barrier's range
