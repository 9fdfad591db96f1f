"""The native Verlet run and its discrete adjoint (metarobo.native.verlet) give the torch
path's trajectories and autograd's gradients, run only where they cover the scene, and fail loudly."""

from pathlib import Path
from types import SimpleNamespace

import pytest
import torch
from conftest import Contact, GroundDamping, Hinges, RelativeDamping, small_scene

from metarobo.actuation import PrescribedMotion, Strut
from metarobo.effects import Floor, FloorFriction, Gravity
from metarobo.errors import SimulationError
from metarobo.native import build as fused
from metarobo.native import layout
from metarobo.native import verlet as adjoint
from metarobo.options import Checks, Gradient, SaveAt, Solver
from metarobo.scene import load_config, scene_from_config
from metarobo.signals import RaisedCosine, Sampled
from metarobo.simulate import simulate
from metarobo.system import System

pytestmark = pytest.mark.skipif(not fused.available(), reason="no C++ compiler / libmvec: the native library cannot build here")

T_END = 0.01


def _leaves(batch=1, effects=None, amp=2.0, signal=None, seed=0, contact=None):
    """A small scene whose corners, f, A and hinge stiffness are gradient leaves."""
    base = small_scene(n_cols=4, n_rows=3)
    g = torch.Generator().manual_seed(seed)
    c = base.design.corners
    corners = c.unsqueeze(0) + (torch.rand((batch, *c.shape), generator=g, dtype=c.dtype) * 2 - 1) * 0.1 if batch > 1 else c.clone()
    f = torch.full((batch,), 40.0, dtype=torch.float64) if batch > 1 else torch.tensor(40.0, dtype=torch.float64)
    a = torch.tensor(amp, dtype=torch.float64)
    nh = base.design.hinges.shape[0]
    k_shear = 3.683 * (1 + 0.1 * torch.rand(nh, generator=g, dtype=torch.float64))
    leaves = [x.requires_grad_(True) for x in (corners, f, a, k_shear)]

    def scene():
        eff = effects if effects is not None else (Hinges(19.48, leaves[3], 2.64), GroundDamping(), contact or Contact())
        sig = signal if signal is not None else RaisedCosine(leaves[1], leaves[2])
        return base.replace(design=base.design.with_corners(leaves[0]), effects=eff, drives=(PrescribedMotion(base.design.n_cols // 2, sig),))

    return scene, leaves


def _value_and_grads(scene_fn, leaves, native, t_end=T_END, t_out_fn=None, checks=Checks(energy=False), **kw):
    for x in leaves:
        x.grad = None
    tr = simulate(scene_fn(), t_end, saveat=SaveAt(n_out=9, t_out=None if t_out_fn is None else t_out_fn()), checks=checks,
                  backend="native" if native else "torch", **kw)
    loss = (tr.endeffector_path() ** 2).sum() + tr.q[..., 2].square().sum()
    loss.backward()
    return tr, [None if x.grad is None else x.grad.clone() for x in leaves]


def _compare(scene_fn, leaves, rtol=1e-9, **kw):
    tn, gn = _value_and_grads(scene_fn, leaves, True, **kw)
    tt, gt = _value_and_grads(scene_fn, leaves, False, **kw)
    assert tn.diagnostics["native"] and not tt.diagnostics["native"]
    assert torch.allclose(tn.q, tt.q, rtol=0, atol=1e-11)
    for a, b in zip(gn, gt):
        if b is None:
            assert a is None or not a.any()
            continue
        scale = float(b.abs().max())
        assert scale > 0
        assert float((a - b).abs().max()) <= rtol * scale, (float((a - b).abs().max()), scale)


def test_gradients_equal_autograd_with_every_covered_effect():
    scene_fn, leaves = _leaves()
    _compare(scene_fn, leaves)


def test_gradients_equal_autograd_with_contact_engaged():
    # a cutoff above the voids' opening (30 degrees) puts every pair inside the barrier from the start
    scene_fn, leaves = _leaves(amp=4.0, contact=Contact(k_contact=0.5, min_angle_deg=5.0, cutoff_angle_deg=40.0))
    system = System(scene_fn())
    tr = simulate(scene_fn(), T_END, saveat=SaveAt(n_out=9), checks=Checks(energy=False))
    a1, a2 = system.terms[2].angles(SimpleNamespace(q=tr.q))
    assert float(torch.minimum(a1, a2).min().detach()) < system.terms[2].c  # the barrier is engaged
    _compare(scene_fn, leaves)


def test_gradients_equal_autograd_without_damping_or_contact():
    for effects in ((Hinges(19.48, 3.683, 2.64),), (Hinges(19.48, 3.683, 2.64), Contact())):
        scene_fn, leaves = _leaves(effects=effects)
        _compare(scene_fn, leaves[:3])


def test_batched_gradients_equal_autograd_per_design():
    scene_fn, leaves = _leaves(batch=3)
    _compare(scene_fn, leaves)


def test_sampled_drive_and_float32():
    t = torch.linspace(0, T_END, 50, dtype=torch.float64)
    sig = Sampled(t, 1.5 * torch.sin(2 * torch.pi * 60 * t) ** 2)
    scene_fn, leaves = _leaves(signal=sig)
    _compare(scene_fn, [leaves[0], leaves[3]])
    tn, _ = _value_and_grads(scene_fn, [leaves[0]], True, dtype=torch.float32)
    tt, _ = _value_and_grads(scene_fn, [leaves[0]], False, dtype=torch.float32)
    assert tn.q.dtype == torch.float32 and torch.allclose(tn.q, tt.q, rtol=0, atol=1e-4)


def test_native_gradient_matches_finite_differences_in_the_amplitude():
    scene_fn, leaves = _leaves()
    _, g = _value_and_grads(scene_fn, leaves, True)

    def loss(a):
        base_scene = scene_fn()
        sc = base_scene.replace(drives=(PrescribedMotion(base_scene.drives[0].block, RaisedCosine(leaves[1].detach(), a)),))
        tr = simulate(sc, T_END, saveat=SaveAt(n_out=9), checks=Checks(energy=False))
        return float((tr.endeffector_path() ** 2).sum() + tr.q[..., 2].square().sum())

    h = 1e-5
    fd = (loss(2.0 + h) - loss(2.0 - h)) / (2 * h)
    assert float(g[2]) == pytest.approx(fd, rel=1e-6)


def test_scenes_it_does_not_cover_keep_the_torch_path():
    sc = small_scene()
    assert adjoint.applies(System(sc), "verlet", False)
    assert adjoint.applies(System(sc), "verlet", True)  # energy books without a gradient
    assert not adjoint.applies(System(sc), "verlet", True, needs_grad=True)
    assert not adjoint.applies(System(sc), "euler", False)
    # the world (gravity, floor, struts) with and without a gradient, never with the energy books
    heavy = System(sc.replace(effects=(*sc.effects, Gravity())))
    assert adjoint.applies(heavy, "verlet", False) and not adjoint.applies(heavy, "verlet", True)
    assert adjoint.applies(heavy, "verlet", False, needs_grad=True)
    strut = System(sc.replace(struts=(Strut(5, 6, RaisedCosine(20.0, 0.5)),), drives=()))
    assert adjoint.applies(strut, "verlet", False) and adjoint.applies(strut, "verlet", False, needs_grad=True)
    assert not adjoint.applies(strut, "verlet", True)  # no books with struts
    # friction reads every block's velocity, and driven DOFs' rates are not in the world
    rubbing = System(sc.replace(effects=(*sc.effects, Gravity(), Floor(), FloorFriction())))
    assert not adjoint.applies(rubbing, "verlet", False)
    assert simulate(sc, 0.002, saveat=SaveAt(n_out=3)).diagnostics["native"]  # energy books on by default, no gradient
    scene_fn, leaves = _leaves()
    assert not simulate(scene_fn(), 0.002, saveat=SaveAt(n_out=3)).diagnostics["native"]  # energy books and a gradient
    assert simulate(sc, 0.002, saveat=SaveAt(n_out=3), checks=Checks(energy=False)).diagnostics["native"]
    assert not simulate(sc, 0.002, saveat=SaveAt(n_out=3), gradient=Gradient("checkpoint"), checks=Checks(energy=False)).diagnostics["native"]
    fused.set_enabled(False)
    try:
        assert not simulate(sc, 0.002, saveat=SaveAt(n_out=3), checks=Checks(energy=False)).diagnostics["native"]
    finally:
        fused.set_enabled(True)


def test_a_diverging_native_run_names_the_time():
    sc = small_scene()
    with pytest.raises(SimulationError, match="non-finite or diverging state at t ="):
        simulate(sc, 0.02, saveat=SaveAt(n_out=5), solver=Solver(dt=2.5 / System(sc).omega_max(), allow_unstable=True), checks=Checks(energy=False))


def test_the_operator_rejects_inconsistent_inputs():
    sc = small_scene()
    system = System(sc)
    B, nz = 1, system.dofs.n_free
    inputs = layout.assemble(system, B)
    params = inputs.params
    z = torch.zeros(nz, B, dtype=torch.float64)
    steps, hs, one = torch.tensor([2]), torch.tensor([1e-5], dtype=torch.float64), torch.ones(1, dtype=torch.float64)
    presc = torch.zeros(2, system.dofs.p_idx.numel(), B, dtype=torch.float64)
    args = (system.hinges, params, system.dofs.free_idx, system.dofs.p_idx, inputs.consts, True, 1e6, [], [])
    torch.ops.metarobo.verlet_run(z, z, z, steps, hs, one, presc, *args)  # consistent: runs
    with pytest.raises(RuntimeError, match="prescribed values must be a contiguous CPU"):
        torch.ops.metarobo.verlet_run(z, z, z, steps, hs, one, presc[:1], *args)
    with pytest.raises(RuntimeError, match="masses must be"):
        i = layout.names()["params"].index("m")
        bad = [*params[:i], params[i][:-1], *params[i + 1:]]
        torch.ops.metarobo.verlet_run(z, z, z, steps, hs, one, presc, system.hinges, bad, *args[2:])
    with pytest.raises(RuntimeError, match="positive whole number of steps of 1 substeps"):
        torch.ops.metarobo.verlet_run(z, z, z, torch.tensor([0]), hs, one, presc[:0], *args)
    with pytest.raises(RuntimeError, match="positive whole number of steps of 5 substeps"):
        torch.ops.metarobo.verlet_run(z, z, z, steps, hs, torch.full((5,), 0.2, dtype=torch.float64), presc, *args)


def test_threads_split_a_batch_without_changing_results():
    scene_fn, leaves = _leaves(batch=3)
    threads = torch.get_num_threads()
    try:
        torch.set_num_threads(1)
        t1, g1 = _value_and_grads(scene_fn, leaves, True)
        torch.set_num_threads(2)
        t2, g2 = _value_and_grads(scene_fn, leaves, True)
        sc = scene_fn()
        with pytest.raises(SimulationError, match="non-finite or diverging state at t ="):
            simulate(sc, 0.02, saveat=SaveAt(n_out=5), solver=Solver(dt=2.5 / System(sc).omega_max(), allow_unstable=True), checks=Checks(energy=False))
    finally:
        torch.set_num_threads(threads)
    assert torch.allclose(t1.q, t2.q, rtol=0, atol=1e-12)
    for a, b in zip(g1, g2):
        assert torch.allclose(a, b, rtol=1e-11, atol=1e-14)


@pytest.mark.parametrize("batch", [1, 3])
def test_energy_books_equal_the_torch_path(batch):
    scene_fn, _ = _leaves(batch=batch, amp=4.0, contact=Contact(k_contact=0.5, min_angle_deg=5.0, cutoff_angle_deg=40.0))
    threads = torch.get_num_threads()
    torch.set_num_threads(2)  # a batch runs in two groups
    try:
        with torch.no_grad():
            sc = scene_fn()
            a = simulate(sc, T_END, saveat=SaveAt(n_out=9))
            b = simulate(sc, T_END, saveat=SaveAt(n_out=9), backend="torch")
    finally:
        torch.set_num_threads(threads)
    assert a.diagnostics["native"] and not b.diagnostics["native"]
    for key in ("kinetic", "stored", "dissipated", "work"):
        assert torch.allclose(a.energies[key], b.energies[key], rtol=1e-9, atol=1e-12), key
    assert float(a.energies["work"][..., -1].abs().max()) > 0 and float(a.energies["dissipated"][..., -1].max()) > 0
    assert a.diagnostics["energy_balance_rel_error"] == pytest.approx(b.diagnostics["energy_balance_rel_error"], abs=1e-9)


def _walker(pinned: bool, batch: int = 1):
    """The walker on the floor (free strut) or in the optimisation model (pinned strut, no floor),
    with per-walker drive frequencies."""
    from metarobo.paths import with_actuation
    from metarobo.walker import floor_scene, free_scene

    sc = scene_from_config(load_config(Path(__file__).resolve().parents[1] / "experiments" / "walker_floor.yaml"))
    sc = free_scene(sc) if pinned else floor_scene(sc)
    f = torch.linspace(20.0, 26.0, batch, dtype=torch.float64) if batch > 1 else 25.0
    return with_actuation(sc, f, 2.0)


@pytest.mark.parametrize("pinned", [False, True])
def test_the_walker_world_equals_the_torch_path(pinned):
    """Struts (pinned and free), gravity, floor and friction in the native run: the torch path's
    trajectory to rounding, on the floor with corners in contact and sliding; over two threads."""
    sc = _walker(pinned, batch=3)
    kw = {"saveat": SaveAt(n_out=6), "solver": Solver(cfl=1.0), "checks": Checks(energy=False, max_energy_error=None)}
    threads = torch.get_num_threads()
    try:
        torch.set_num_threads(2)
        native = simulate(sc, 0.03, backend="native", **kw)
    finally:
        torch.set_num_threads(threads)
    torch_path = simulate(sc, 0.03, backend="torch", **kw)
    assert native.diagnostics["native"] and not torch_path.diagnostics["native"]
    moved = float((torch_path.q[:, -1] - torch_path.q[:, 0]).abs().max())
    assert moved > 0.1  # the scene really moves (mm, rad)
    assert torch.allclose(native.q, torch_path.q, rtol=0, atol=1e-9)
    assert torch.allclose(native.qdot, torch_path.qdot, rtol=1e-9, atol=1e-6)


@pytest.mark.parametrize("pinned", [True, False])
def test_strut_gradients_equal_autograd(pinned):
    """The struts' reverse sweep (csrc/world.h): gradients w.r.t. corners, f and A through a strut
    (time-varying angle mass, damped derived rows) equal autograd's, pinned and free."""
    import dataclasses

    from metarobo.paths import with_actuation

    base = scene_from_config(load_config(Path(__file__).resolve().parents[1] / "experiments" / "walker.yaml"))
    base = base.replace(struts=tuple(dataclasses.replace(st, pinned_midpoint=pinned) for st in base.struts))
    corners = base.design.corners.clone().requires_grad_(True)
    f = torch.tensor([14.0, 17.0, 21.0], dtype=torch.float64, requires_grad=True)  # a batch: split over two threads
    a = torch.tensor(2.0, dtype=torch.float64, requires_grad=True)
    leaves = [corners, f, a]
    scene_fn = lambda: with_actuation(base.replace(design=base.design.with_corners(corners)), f, a)
    threads = torch.get_num_threads()
    try:
        torch.set_num_threads(2)
        _compare(scene_fn, leaves, solver=Solver(cfl=1.0), checks=Checks(energy=False, max_energy_error=None))
    finally:
        torch.set_num_threads(threads)


def test_floor_gradients_equal_autograd():
    """The floor's reverse sweep (csrc/world.h: penalty force, normal damping, regularised friction,
    gravity): gradients w.r.t. corners, f and A of the walker on the floor, corners in contact and
    sliding, equal autograd's; batch of 2 over two threads."""
    from metarobo.paths import with_actuation
    from metarobo.walker import floor_scene

    base = floor_scene(scene_from_config(load_config(Path(__file__).resolve().parents[1] / "experiments" / "walker_floor.yaml")))
    corners = base.design.corners.clone().requires_grad_(True)
    f = torch.tensor([22.0, 25.0], dtype=torch.float64, requires_grad=True)
    a = torch.tensor(2.0, dtype=torch.float64, requires_grad=True)
    scene_fn = lambda: with_actuation(base.replace(design=base.design.with_corners(corners)), f, a)
    threads = torch.get_num_threads()
    try:
        torch.set_num_threads(2)
        _compare(scene_fn, [corners, f, a], solver=Solver(cfl=1.0), checks=Checks(energy=False, max_energy_error=None), t_end=0.03)
    finally:
        torch.set_num_threads(threads)


def _times_of(f, span_s, n=8):
    """Output times ``k span f_ref / (n f)``: the phase sample times' dependence on the frequency
    (``f`` a leaf; its first element for a batch), spanning ``span_s`` at the leaf's value."""
    f0 = f.reshape(-1)[0]
    return torch.arange(n + 1, dtype=torch.float64) * (span_s * float(f0.detach()) / n) / f0


@pytest.mark.parametrize("case", ["drive", "walker_floor"])
def test_step_size_gradients_equal_autograd(case):
    """Output times that depend on f stretch every step: the native reverse sweep's cotangents of the
    step sizes (each step's partial derivative w.r.t. its length, csrc/verlet_adjoint.cpp) and the
    prescribed values at the moved step times give autograd's gradients (torch path, differentiable
    step sizes), with a drive and on the floor with a free strut (batch of 2 over two threads)."""
    if case == "drive":
        scene_fn, leaves = _leaves()
        kw = {"t_end": T_END}
    else:
        from metarobo.paths import with_actuation
        from metarobo.walker import floor_scene

        base = floor_scene(scene_from_config(load_config(Path(__file__).resolve().parents[1] / "experiments" / "walker_floor.yaml")))
        corners = base.design.corners.clone().requires_grad_(True)
        f = torch.tensor([22.0, 25.0], dtype=torch.float64, requires_grad=True)
        a = torch.tensor(2.0, dtype=torch.float64, requires_grad=True)
        leaves = [corners, f, a]
        scene_fn = lambda: with_actuation(base.replace(design=base.design.with_corners(corners)), f, a)
        kw = {"t_end": 0.03, "solver": Solver(cfl=1.0), "checks": Checks(energy=False, max_energy_error=None)}
    threads = torch.get_num_threads()
    try:
        torch.set_num_threads(2)
        _compare(scene_fn, leaves, t_out_fn=lambda: _times_of(leaves[1], kw["t_end"]), **kw)
    finally:
        torch.set_num_threads(threads)


def test_native_gradient_matches_finite_differences_in_the_frequency_with_moving_output_times():
    """The frequency gradient of a loss at output times k / (n f) (steps stretched with 1/f) equals
    central differences of the discrete solution."""
    scene_fn, leaves = _leaves()
    base = scene_fn()

    def loss(f):
        sc = base.replace(drives=(PrescribedMotion(base.drives[0].block, RaisedCosine(f, 2.0)),))
        tr = simulate(sc, T_END, saveat=SaveAt(t_out=torch.arange(9, dtype=torch.float64) * (T_END * 40.0 / 8) / f), checks=Checks(energy=False))
        assert tr.diagnostics["native"]
        return (tr.endeffector_path() ** 2).sum() + tr.q[..., 2].square().sum()

    f = torch.tensor(40.0, dtype=torch.float64, requires_grad=True)
    (g,) = torch.autograd.grad(loss(f), f)
    h = 1e-4  # the loss hardly depends on f at its own phases: larger steps see the curvature
    with torch.no_grad():
        fd = (float(loss(torch.tensor(40.0 + h, dtype=torch.float64))) - float(loss(torch.tensor(40.0 - h, dtype=torch.float64)))) / (2 * h)
    assert float(g) == pytest.approx(fd, rel=1e-6)


def _relative_damping_leaves(scale=5.0, batch=1):
    """_leaves' driven small scene (A = 4 mm) with relative damping instead of ground damping and
    engaged contact; its per-hinge damping coefficients (``scale`` times the zeta = 1.86 % default,
    N s/mm and N mm s/rad; at 10 times the step is near Verlet's limit for the damping) are gradient
    leaves after the corners, f, A and k_shear (``batch`` > 1: per-design corners and f)."""
    probe, leaves = _leaves(batch=batch, amp=4.0)
    base = probe()
    default = System(base.replace(effects=(Hinges(19.48, 3.683, 2.64), RelativeDamping()))).terms[1]
    nh = base.design.hinges.shape[0]
    g = torch.Generator().manual_seed(5)
    coef = [(scale * c.detach().expand(-1, nh)[0] * (1 + 0.2 * torch.rand(nh, generator=g, dtype=torch.float64))).requires_grad_(True)
            for c in (default.c_ax, default.c_sh, default.c_rot)]

    def scene():
        damping = RelativeDamping(c_axial=coef[0], c_shear=coef[1], c_rot=coef[2])
        engaged = Contact(k_contact=0.5, min_angle_deg=5.0, cutoff_angle_deg=40.0)
        return base.replace(design=base.design.with_corners(leaves[0]), effects=(Hinges(19.48, leaves[3], 2.64), damping, engaged),
                            drives=(PrescribedMotion(base.drives[0].block, RaisedCosine(leaves[1], leaves[2])),))

    return scene, [*leaves, *coef]


@pytest.mark.parametrize("batch", [1, 3])
def test_relative_damping_in_a_driven_run_with_contact_equals_the_torch_path(batch):
    """Trajectories (to 1e-11 mm), and the gradients w.r.t. the corners, f, A, k_shear and the three
    damping coefficients; the driven block's prescribed velocity enters the damping of its hinges. A
    batch runs in two thread groups (the prescribed velocities cut with it)."""
    scene_fn, leaves = _relative_damping_leaves(batch=batch)
    system = System(scene_fn())
    assert [t.name for t in system.terms] == ["hinges", "relative_damping", "contact"] and system.dofs.p_idx.numel()
    tr = simulate(scene_fn(), T_END, saveat=SaveAt(n_out=9), checks=Checks(energy=False))
    a1, a2 = system.terms[2].angles(SimpleNamespace(q=tr.q))
    assert float(torch.minimum(a1, a2).min().detach()) < system.terms[2].c  # the barrier is engaged
    threads = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        _compare(scene_fn, leaves)
    finally:
        torch.set_num_threads(threads)


def test_relative_damping_energy_books_equal_the_torch_path():
    scene_fn, _ = _relative_damping_leaves()
    with torch.no_grad():
        tn = simulate(scene_fn(), T_END, saveat=SaveAt(n_out=9), backend="native")
        tt = simulate(scene_fn(), T_END, saveat=SaveAt(n_out=9), backend="torch")
    assert tn.diagnostics["native"] and not tt.diagnostics["native"]
    assert torch.allclose(tn.q, tt.q, rtol=0, atol=1e-11)
    for key in ("dissipated", "work"):
        scale = float(tt.energies[key].abs().max())
        assert scale > 0, key
        assert float((tn.energies[key] - tt.energies[key]).abs().max()) <= 1e-10 * scale, key
    assert tn.diagnostics["energy_check"].startswith("passed"), tn.diagnostics["energy_check"]


def test_relative_damping_torch_gradients_match_finite_differences():
    """The torch path's gradient w.r.t. A, a damping coefficient and a corner coordinate against central
    differences (the native one equals it: above)."""
    scene_fn, leaves = _relative_damping_leaves()
    _, g = _value_and_grads(scene_fn, leaves, False)

    def loss():
        with torch.no_grad():
            tr = simulate(scene_fn(), T_END, saveat=SaveAt(n_out=9), checks=Checks(energy=False), backend="torch")
            return float((tr.endeffector_path() ** 2).sum() + tr.q[..., 2].square().sum())

    for i, index, h in ((2, (), 1e-5), (5, (1,), 1e-3 * float(leaves[5][1].detach())), (0, (3, 1, 0), 1e-5)):
        x = leaves[i]
        x0 = float(x[index])
        with torch.no_grad():
            x[index] = x0 + h
        up = loss()
        with torch.no_grad():
            x[index] = x0 - h
        down = loss()
        with torch.no_grad():
            x[index] = x0
        assert float(g[i][index]) == pytest.approx((up - down) / (2 * h), rel=1e-5), (i, index)


def test_relative_damping_of_strut_driven_blocks_equals_the_torch_path():
    """The strut-derived rows' velocities (the world's) enter the damping of the strut blocks' hinges."""
    zeta = torch.tensor(0.05, dtype=torch.float64, requires_grad=True)
    base = small_scene(drive=False).replace(struts=(Strut(5, 6, RaisedCosine(40.0, 0.3)),))
    out = {}
    for backend in ("native", "torch"):
        corners = base.design.corners.clone().requires_grad_(True)
        sc = base.replace(design=base.design.with_corners(corners), effects=(Hinges(19.48, 3.683, 2.64), RelativeDamping(zeta=zeta)))
        tr = simulate(sc, T_END, saveat=SaveAt(n_out=9), checks=Checks(energy=False), backend=backend)
        assert tr.diagnostics["native"] == (backend == "native")
        out[backend] = (tr.q.detach(), *torch.autograd.grad((tr.q**2).sum(), (corners, zeta)))
    for a, b in zip(out["native"], out["torch"]):
        assert float(b.abs().max()) > 0
        assert float((a - b).abs().max()) <= 1e-10 * float(b.abs().max())
