"""Gradients (autograd through Verlet, continuous adjoint) against central finite differences."""

import pytest
import torch
from conftest import Contact, GroundDamping, Hinges, small_scene

from metarobo.actuation import PrescribedMotion
from metarobo.options import Checks, Gradient, SaveAt, Solver
from metarobo.signals import RaisedCosine
from metarobo.simulate import simulate

T_END = 0.012


def _cost(corners, f, a, k_shear, solver="verlet", adjoint=False, dt=None, t_end=T_END):
    base = small_scene(n_cols=3, n_rows=2)
    design = base.design.with_corners(corners)
    sc = base.replace(
        design=design,
        effects=(Hinges(19.48, k_shear, 2.64), GroundDamping(), Contact()),
        drives=(PrescribedMotion(1, RaisedCosine(f, a)),),
    )
    step = Solver(solver, dt=dt) if solver == "verlet" else Solver(solver, rtol=1e-8, atol=1e-10)
    tr = simulate(sc, t_end, saveat=SaveAt(n_out=7), solver=step, gradient=Gradient("adjoint" if adjoint else "discrete"), checks=Checks(energy=False))
    p = tr.endeffector_path()
    return (p**2).sum() + tr.q[..., 2].sum()


def _params():
    base = small_scene(n_cols=3, n_rows=2)
    f64 = torch.float64
    return [base.design.corners.clone(), torch.tensor(40.0, dtype=f64), torch.tensor(2.0, dtype=f64), torch.tensor(3.683, dtype=f64)]


def _fd(fun, params, which, index, h):
    plus = [p.clone() for p in params]
    minus = [p.clone() for p in params]
    plus[which].view(-1)[index] += h
    minus[which].view(-1)[index] -= h
    return (fun(*plus) - fun(*minus)) / (2 * h)


def test_verlet_gradients_match_finite_differences():
    dt = 2e-5
    fun = lambda *p: _cost(*p, dt=dt)
    params = [p.requires_grad_(True) for p in _params()]
    fun(*params).backward()
    grads = [p.grad.clone() for p in params]
    params = [p.detach() for p in params]
    for which, idx, h in [(0, 3 * 8 + 1, 1e-4), (0, 5 * 8 + 6, 1e-4), (1, 0, 1e-3), (2, 0, 1e-4), (3, 0, 1e-4)]:
        fd = _fd(fun, params, which, idx, h)
        g = grads[which].view(-1)[idx]
        assert torch.allclose(g, fd, rtol=1e-5, atol=1e-9), (which, idx, float(g), float(fd))


def test_batch_equals_single_runs():
    base = small_scene(n_cols=3, n_rows=2)
    freqs = torch.tensor([20.0, 35.0, 50.0], dtype=torch.float64)
    g = torch.Generator().manual_seed(0)
    corners = base.design.corners + 0.2 * (torch.rand(3, 6, 4, 2, generator=g, dtype=torch.float64) - 0.5)
    batched = base.replace(design=base.design.with_corners(corners), drives=(PrescribedMotion(1, RaisedCosine(freqs, 2.0)),))
    tb = simulate(batched, 0.01, saveat=SaveAt(n_out=6), solver=Solver(dt=2e-5))
    assert tb.q.shape[0] == 3
    for i in range(3):
        single = base.replace(design=base.design.with_corners(corners[i]), drives=(PrescribedMotion(1, RaisedCosine(float(freqs[i]), 2.0)),))
        ts = simulate(single, 0.01, saveat=SaveAt(n_out=6), solver=Solver(dt=2e-5))
        assert torch.allclose(tb.q[i], ts.q[0], atol=1e-12)


def _adjoint_fun(*p, adjoint=False, t_end=T_END / 2):
    return _cost(*p, solver="dopri5", adjoint=adjoint, t_end=t_end)


def _adjoint_and_autograd(t_end):
    grads = {}
    for adjoint in (False, True):
        params = [p.requires_grad_(True) for p in _params()]
        _adjoint_fun(*params, adjoint=adjoint, t_end=t_end).backward()
        grads[adjoint] = [p.grad.clone() for p in params]
    flat = {k: torch.cat([g.reshape(-1) for g in v]) for k, v in grads.items()}
    assert torch.allclose(flat[True], flat[False], rtol=1e-4, atol=1e-5 * flat[False].abs().max())
    return grads[True]


def _check_adjoint_fd(grads, entries, t_end):
    params = [p.detach() for p in _params()]
    for which, idx, h in entries:
        fd = _fd(lambda *p: _adjoint_fun(*p, t_end=t_end), params, which, idx, h)
        g = grads[which].view(-1)[idx]
        assert torch.allclose(g, fd, rtol=1e-4, atol=1e-7), (which, idx, float(g), float(fd))


def test_adjoint_matches_autograd_and_finite_differences():
    """The continuous adjoint against autograd through the same adaptive solver (every entry) and
    against central differences for a corner (tight tolerances, so the differences see the ODE's
    sensitivity, not the step-size controller), over an eighth of the Verlet test's horizon (the
    adjoint's backward solve costs about 50 s over half of it: the slow test below)."""
    t_end = T_END / 8
    _check_adjoint_fd(_adjoint_and_autograd(t_end), [(0, 3 * 8 + 1, 1e-3)], t_end)


@pytest.mark.slow
def test_adjoint_matches_autograd_and_finite_differences_over_half_the_horizon():
    t_end = T_END / 2
    _check_adjoint_fd(_adjoint_and_autograd(t_end), [(0, 3 * 8 + 1, 1e-3), (1, 0, 1e-2), (2, 0, 1e-3), (3, 0, 1e-3)], t_end)
