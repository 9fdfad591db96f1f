"""Every hand-derived force equals minus the autograd derivative of its effect's energy (or
dissipation function), at random large-deformation states."""

import pytest
import torch
from conftest import (
    Contact,
    GroundDamping,
    Hinges,
    RelativeDamping,
    random_state,
    small_scene,
)

from metarobo.kinematics import compute_kinematics
from metarobo.system import System


def _kin(system, q, qd):
    t = torch.zeros((), dtype=torch.float64)
    return compute_kinematics(t, q, qd, system.centroids, system.arms0, True)


def _force(term, kin):
    out = torch.zeros_like(kin.q)
    term.force(kin, out)
    return out


@pytest.mark.parametrize("scale", [0.05, 0.6])
def test_hinge_force_is_energy_gradient(scale):
    sys_ = System(small_scene(effects=(Hinges(19.48, 3.683, 2.64),)))
    q, qd = random_state(sys_.n_blocks, batch=2, scale=scale)
    q.requires_grad_(True)
    term = sys_.terms[0]
    kin = _kin(sys_, q, qd)
    (grad,) = torch.autograd.grad(term.energy(kin).sum(), q)
    assert torch.allclose(_force(term, kin), -grad, rtol=1e-10, atol=1e-10)


def test_contact_force_is_energy_gradient():
    sys_ = System(small_scene(effects=(Hinges(), Contact(min_angle_deg=-15, cutoff_angle_deg=50))))
    q, qd = random_state(sys_.n_blocks, batch=2, scale=1.2, seed=3)
    q.requires_grad_(True)
    term = sys_.terms[1]
    kin = _kin(sys_, q, qd)
    energy = term.energy(kin).sum()
    assert energy > 0  # the barrier is active somewhere
    (grad,) = torch.autograd.grad(energy, q)
    assert torch.allclose(_force(term, kin), -grad, rtol=1e-9, atol=1e-9)


def test_contact_is_zero_at_rest_and_blocks_closing():
    sys_ = System(small_scene(effects=(Hinges(), Contact())))
    term = sys_.terms[1]
    q = torch.zeros(1, sys_.n_blocks, 3, dtype=torch.float64)
    assert float(term.energy(_kin(sys_, q, q))) == 0.0
    a1, a2 = term.angles(_kin(sys_, q, q))
    assert torch.allclose(a1.min(), torch.deg2rad(torch.tensor(60.0, dtype=torch.float64)), atol=1e-9)
    assert torch.allclose(a2.max(), torch.deg2rad(torch.tensor(120.0, dtype=torch.float64)), atol=1e-9)


def test_relative_damping_is_dissipation_gradient():
    sys_ = System(small_scene(effects=(Hinges(), RelativeDamping(c_axial=0.3, c_shear=0.2, c_rot=0.1))))
    q, qd = random_state(sys_.n_blocks, batch=2, scale=0.5, seed=1)
    qd.requires_grad_(True)
    term = sys_.terms[1]
    kin = _kin(sys_, q, qd)
    _, _, ax, sh, rot = term.rates(kin)
    R = 0.5 * (term.c_ax * ax**2 + term.c_sh * sh**2 + term.c_rot * rot**2).sum()
    (grad,) = torch.autograd.grad(R, qd)
    assert torch.allclose(_force(term, kin), -grad, rtol=1e-10, atol=1e-10)


def test_relative_damping_ignores_rigid_motion():
    sys_ = System(small_scene(effects=(Hinges(), RelativeDamping(c_axial=0.3, c_shear=0.2, c_rot=0.1)), drive=False, clamps=False))
    n = sys_.n_blocks
    q = torch.zeros(1, n, 3, dtype=torch.float64)
    # rigid rotation rate w about the origin: u_dot = w x X, theta_dot = w
    w = 3.0
    X = sys_.centroids[0]
    qd = torch.stack([-w * X[:, 1], w * X[:, 0], torch.full((n,), w, dtype=torch.float64)], -1).unsqueeze(0)
    f = _force(sys_.terms[1], _kin(sys_, q, qd))
    assert f.abs().max() < 1e-10


def test_ground_damping_spares_driven_and_clamped():
    sc = small_scene(effects=(Hinges(), GroundDamping()))
    sys_ = System(sc)
    q, qd = random_state(sys_.n_blocks)
    f = _force(sys_.terms[1], _kin(sys_, q, qd))
    for blk in (0, 3):  # clamped
        assert f[0, blk].abs().max() == 0
    assert f[0, 2, :2].abs().max() == 0  # driven x, y
    assert f[0, 2, 2] != 0  # driven block rotates freely and is damped
    c = sys_.terms[1].c
    assert torch.allclose(f[0, 5], -c[0, 5] * qd[0, 5])


def test_nonpositive_stiffness_is_refused():
    with pytest.raises(ValueError, match="k_shear .* must be positive"):
        System(small_scene(effects=(Hinges(19.48, -1.0, 2.64),)))
