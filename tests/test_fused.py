"""The batched pair-force kernels (metarobo.native.pair) give the torch path's forces, are used
only where they may be (CPU batches without gradients), and fall back cleanly when they cannot build."""

import warnings

import pytest
import torch
from conftest import small_scene

from metarobo.kinematics import compute_kinematics
from metarobo.native import build as fused
from metarobo.options import SaveAt
from metarobo.simulate import simulate
from metarobo.system import System

B = fused.MIN_BATCH

pytestmark = pytest.mark.skipif(not fused.available(), reason="no C++ compiler / libmvec: the kernels cannot build here")


def _batch_scene(batch=B, seed=0, per_hinge_stiffness=False):
    sc = small_scene(n_cols=5, n_rows=4)
    g = torch.Generator().manual_seed(seed)
    c = sc.design.corners
    corners = c.unsqueeze(0) + (torch.rand((batch, *c.shape), generator=g, dtype=c.dtype) * 2 - 1) * 0.2
    sc = sc.replace(design=sc.design.with_corners(corners))
    if per_hinge_stiffness:
        from metarobo.effects import Contact, GroundDamping, Hinges

        nh = sc.design.hinges.shape[0]
        ks = 19.48 * (1 + 0.2 * torch.rand(batch, nh, generator=g, dtype=torch.float64))
        sc = sc.replace(effects=(Hinges(ks, 3.683, torch.full((batch, 1), 2.64, dtype=torch.float64)), GroundDamping(), Contact()))
    return sc


def _systems(sc, dtype=torch.float64):
    on = System(sc, dtype=dtype)
    fused.set_enabled(False)
    try:
        off = System(sc, dtype=dtype)
    finally:
        fused.set_enabled(True)
    return on, off


def _state(system, batch, rot=1.0, seed=1):
    """States with rotations up to ``rot`` rad of alternating sign (voids close: contact engages)."""
    g = torch.Generator().manual_seed(seed)
    n = system.n_blocks
    q = (torch.rand(batch, n, 3, generator=g, dtype=torch.float64) - 0.5) * 2
    sign = torch.tensor([(-1.0) ** (i + i // 5) for i in range(n)], dtype=torch.float64)
    q[..., 2] = rot * torch.rand(batch, 1, generator=g, dtype=torch.float64) * sign
    return q.to(system.dtype)


def _term_forces(system, q):
    kin = compute_kinematics(torch.tensor(0.0), q, torch.zeros_like(q), system.centroids, system.arms0, False)
    outs = {}
    for i, term in enumerate(system.terms):
        out = torch.zeros_like(q)
        system.term_force(i, kin, out)
        outs[term.name] = out
    return outs


@pytest.mark.parametrize("per_hinge", [False, True])
def test_kernels_match_the_torch_forces_in_float64(per_hinge):
    sc = _batch_scene(per_hinge_stiffness=per_hinge)
    on, off = _systems(sc)
    assert on._pair[0] is not None and on._pair[2] is not None
    assert off._pair[0] is None
    q = _state(on, B)
    a, b = _term_forces(on, q), _term_forces(off, q)
    assert b["contact"].abs().max() > 1.0  # the barrier is engaged in some pairs
    for name in ("hinges", "contact"):
        scale = b[name].abs().max()
        assert (a[name] - b[name]).abs().max() <= 1e-12 * scale, name


def test_kernels_match_in_float32():
    sc = _batch_scene()
    on, off = _systems(sc, torch.float32)
    q = _state(on, B, rot=0.3)
    a, b = _term_forces(on, q), _term_forces(off, q)
    ref = _term_forces(System(sc), q.double())
    for name in ("hinges", "contact"):
        scale = ref[name].abs().max()
        # the kernel is as close to the float64 forces as the float32 torch path is
        assert (a[name].double() - ref[name]).abs().max() <= 3 * max((b[name].double() - ref[name]).abs().max(), 1e-6 * scale)


def test_batched_simulation_is_the_torch_one():
    sc = _batch_scene()
    a = simulate(sc, 0.01, saveat=SaveAt(n_out=5))
    fused.set_enabled(False)
    try:
        b = simulate(sc, 0.01, saveat=SaveAt(n_out=5))
    finally:
        fused.set_enabled(True)
    assert torch.allclose(a.q, b.q, rtol=0, atol=1e-10)
    assert a.diagnostics["energy_balance_rel_error"] == pytest.approx(b.diagnostics["energy_balance_rel_error"], abs=1e-9)


def test_small_batches_and_autograd_keep_the_torch_path():
    sc = _batch_scene(batch=B - 1)
    assert System(sc)._pair[0] is None  # below MIN_BATCH
    sc = _batch_scene()
    corners = sc.design.corners.clone().requires_grad_(True)
    sc = sc.replace(design=sc.design.with_corners(corners))
    system = System(sc)
    assert system._pair[0] is not None
    x = torch.zeros(B, system.n_blocks, 3)
    assert not system._pair[0].applies(x, torch.zeros_like(x))  # the geometry carries a gradient
    # gradient runs with the energy books: autograd through the torch path, bit-identical with the kernels off
    simulate(sc, 0.004, saveat=SaveAt(n_out=3)).endeffector_path().square().sum().backward()
    g = corners.grad.clone()
    corners.grad = None
    fused.set_enabled(False)
    try:
        simulate(sc, 0.004, saveat=SaveAt(n_out=3)).endeffector_path().square().sum().backward()
    finally:
        fused.set_enabled(True)
    assert torch.equal(g, corners.grad)


def test_a_failed_build_warns_once_and_falls_back(monkeypatch, tmp_path):
    monkeypatch.setattr(fused, "_loaded", False)
    monkeypatch.setattr(fused, "_failure", None)
    monkeypatch.setenv("CXX", str(tmp_path / "no-such-compiler"))
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    with pytest.warns(RuntimeWarning, match="unavailable.*no-such-compiler"):
        assert not fused.available()
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert not fused.available()  # no second warning, no second try
    sc = _batch_scene()
    assert System(sc)._pair[0] is None
    assert torch.isfinite(simulate(sc, 0.002, saveat=SaveAt(n_out=2)).q).all()
