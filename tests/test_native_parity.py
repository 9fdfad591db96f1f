"""Every registered effect's native code against its torch definition, found automatically.

For each effect in :data:`metarobo.effects.EFFECTS` (and the struts, the native actuator) the test
builds a small scene of hinges and that effect and compares the native backend with the torch one:
forces at a state (and, for conservative effects, against the gradient of the torch energy), the
batched pair kernel where the effect has one, Hessian-vector products (the adjoint of one Verlet step:
(dF/dq)^T w is -H w for conservative forces), trajectories over several steps and the gradients of a
loss of them w.r.t. the corners (every geometric parameter), the initial state and its momenta. An
effect without a native implementation must be named by the fallback reason of ``backend="auto"``
and by the error of ``backend="native"``. A new effect is covered the moment it is registered; it
passes once its ``native_params`` and its ``csrc`` header agree with its torch definition.
"""

import pytest
import torch
from conftest import small_scene

from metarobo.actuation import Strut
from metarobo.effects import EFFECTS, Contact, Effect, Floor, Hinges, Term
from metarobo.errors import BackendError
from metarobo.integrate import integrate
from metarobo.kinematics import compute_kinematics
from metarobo.native import build, layout
from metarobo.native import verlet as native_verlet
from metarobo.options import Checks, SaveAt, Solver
from metarobo.signals import RaisedCosine
from metarobo.simulate import simulate
from metarobo.system import System

pytestmark = pytest.mark.skipif(not build.available(), reason="no C++ compiler / libmvec: the native library cannot build here")

#: parameters that engage an effect in a short run from a perturbed state (default: the class's defaults)
#: (the voids of the test scene open 50-68 degrees; its perturbed state pushes corners below the floor)
ENGAGED = {"contact": lambda: Contact(k_contact=0.5, min_angle_deg=40.0, cutoff_angle_deg=65.0)}
#: the perturbation (mm, rad) of the test state for effects it must be larger to engage (default 0.2): block
#: contact needs a corner pushed into a neighbouring block (hinged corners are 2.25 mm apart at rest; 3: one corner 0.15 mm deep)
ENGAGED_SCALE = {"block_contact": 3.0}
#: effects another effect needs in the scene (bind refuses it alone)
COMPANIONS = {"floor_friction": ("floor",)}
#: the native actuator, which is part of the scene's actuation rather than an effect
STRUT = "strut"


def _effects(name: str) -> tuple:
    if name == STRUT:
        return (Hinges(), EFFECTS["ground_damping"]())
    make = lambda n: ENGAGED.get(n, EFFECTS[n])()
    extra = tuple(make(n) for n in (*COMPANIONS.get(name, ()), name) if n != "hinges")
    return (Hinges(), *extra)


def _scene(name: str, corners=None):
    sc = small_scene(effects=_effects(name), drive=False)
    if name == STRUT:
        sc = sc.replace(struts=(Strut(5, 6, RaisedCosine(40.0, 0.3)),))
    if corners is not None:
        sc = sc.replace(design=sc.design.with_corners(corners))
    return sc


def _bound_term(name: str):
    system = System(_scene(name))
    return next(t for t in system.terms if t.name == name)


NATIVE = [n for n in EFFECTS if layout.has_native_params(_bound_term(n))] + [STRUT]
TORCH_ONLY = [n for n in EFFECTS if n not in NATIVE]


def _state(system, seed=0):
    """A perturbed state (z0, p0) (1, nz): displacements and rotations of +-scale (mm, rad), every
    block lowered by scale / 2 (mm); scale 0.2 or the largest of the scene's effects in ENGAGED_SCALE."""
    scale = max(ENGAGED_SCALE.get(t.name, 0.2) for t in system.terms)
    g = torch.Generator().manual_seed(seed)
    nz, nf = system.dofs.n_z, system.dofs.n_free
    z = (torch.rand(1, nz, generator=g, dtype=torch.float64) - 0.5) * 2 * scale
    z[:, :nf] -= 0.5 * scale * (system.dofs.free_idx % 3 == 1).to(z)
    m = system.dofs.mass_z(system.dofs.signal_values(torch.zeros((), dtype=torch.float64), 1))
    v = (torch.rand(1, nz, generator=g, dtype=torch.float64) - 0.5) * 200 * scale
    return z, m * v


def _native_force(system, z0, p0, h=1e-9):
    """One native Verlet step from (z0, p0) with a zero initial force: the step's end state z1 and the
    native force f1 = F(z1, p0) there (p_pred = p0), straight from the operator."""
    B = z0.shape[0]
    inputs = layout.assemble(system, B)
    t = torch.tensor([h], dtype=torch.float64)
    world = inputs.world
    if world:
        world[layout.names()["world"].index("strut_signals")] = native_verlet._strut_signals(system, B, t, t / 2)
    presc = native_verlet._prescribed(system, t, B)[0]
    zero = torch.zeros_like(z0.T).contiguous()
    zs, _, fs, bad, _ = torch.ops.metarobo.verlet_run(
        z0.T.contiguous(), p0.T.contiguous(), zero, torch.tensor([1]), torch.tensor([h], dtype=torch.float64),
        torch.ones(1, dtype=torch.float64), presc,
        system.hinges.contiguous(), inputs.params, native_verlet._native_rows(system), system.dofs.p_idx.contiguous(), inputs.consts,
        bool(system.velocity_dependent), 1e6, [], world)
    assert bad < 0
    return zs[1].T, fs[1].T


@pytest.mark.parametrize("name", NATIVE)
def test_forces_and_energy_gradient(name):
    system = System(_scene(name))
    z0, p0 = _state(system)
    for p in (torch.zeros_like(p0), p0):  # at rest (conservative forces alone) and moving (damping, friction)
        z1, f_native = _native_force(system, z0, p)
        t = torch.tensor(1e-9, dtype=torch.float64)
        f_torch = system.rhs(t, z1, p)[1]
        scale = float(f_torch.abs().max())
        assert scale > 0
        assert float((f_native - f_torch).abs().max()) <= 1e-10 * scale, name
    # the state engages every effect: each term's own force is nonzero there (moving: damping, friction)
    kin = system.kinematics(t, system.state_at(t, z1, p0))
    for term in system.terms:
        own = torch.zeros(1, system.n_blocks, 3, dtype=torch.float64)
        term.force(kin, own)
        assert float(own.abs().max()) > 0, (name, term.name)
    conservative = all(t.energy(compute_kinematics(torch.tensor(0.0), *(torch.zeros(1, system.n_blocks, 3, dtype=torch.float64),) * 2,
                                                   system.centroids, system.arms0, False)) is not None for t in system.terms)
    if conservative and not system.dofs.struts:
        # the native forces are minus the gradient of the torch energy over the free DOFs
        z1, f_native = _native_force(system, z0, torch.zeros_like(p0))
        q = torch.zeros(1, system.n_blocks * 3, dtype=torch.float64)
        q[:, system.dofs.free_idx] = z1
        q.requires_grad_(True)
        (g,) = torch.autograd.grad(system.potential(q.reshape(1, -1, 3)).sum(), q)
        expected = -g[:, system.dofs.free_idx]
        assert float((f_native - expected).abs().max()) <= 1e-9 * float(expected.abs().max()), name


@pytest.mark.parametrize("name", [n for n in NATIVE if n != STRUT])
def test_batched_pair_kernels_where_there_are_some(name):
    """A batch of perturbed designs: each term's batched kernel (where it has one) gives its torch forces."""
    base = _scene(name)
    g = torch.Generator().manual_seed(3)
    c = base.design.corners
    corners = c.unsqueeze(0) + (torch.rand((build.MIN_BATCH, *c.shape), generator=g, dtype=c.dtype) * 2 - 1) * 0.1
    system = System(_scene(name, corners))
    q = (torch.rand(build.MIN_BATCH, system.n_blocks, 3, generator=g, dtype=torch.float64) - 0.5) * 0.4
    qd = (torch.rand(build.MIN_BATCH, system.n_blocks, 3, generator=g, dtype=torch.float64) - 0.5) * 40
    kin = compute_kinematics(torch.tensor(0.0), q, qd, system.centroids, system.arms0, True)
    for i, term in enumerate(system.terms):
        a, b = torch.zeros_like(q), torch.zeros_like(q)
        system.term_force(i, kin, a)
        term.force(kin, b)
        assert float((a - b).abs().max()) <= 1e-12 * max(float(b.abs().max()), 1e-300), term.name


def _run(name, backend, n_steps, seed=0):
    """Leaves (corners, z0, p0) and the states of ``n_steps`` Verlet steps from (z0, p0) on ``backend``."""
    corners = _scene(name).design.corners.clone().requires_grad_(True)
    system = System(_scene(name, corners))
    z0, p0 = (x.requires_grad_(True) for x in _state(system, seed))
    dt = 0.5 / system.omega_max()
    t_out = torch.tensor([0.0, n_steps * dt], dtype=torch.float64)
    res = integrate(system, z0, p0, t_out, Solver(dt=dt), powers=False, backend=backend)
    assert res.extra["backend"] == backend
    return (corners, z0, p0), res


@pytest.mark.parametrize("n_steps", [1, 40])
@pytest.mark.parametrize("name", NATIVE)
def test_hessian_vector_products_trajectories_and_gradients(name, n_steps):
    """One step: the cotangents of (z0, p0) are Hessian-vector products of the energy (and the force
    Jacobians of the dissipative terms); many steps: trajectories and gradients."""
    w = None
    out = {}
    for backend in ("native", "torch"):
        leaves, res = _run(name, backend, n_steps)
        if w is None:
            g = torch.Generator().manual_seed(7)
            w = [torch.randn(res.z.shape, generator=g, dtype=torch.float64) for _ in range(2)]
        loss = (w[0] * res.z).sum() + (w[1] * res.p).sum() * 1e3
        out[backend] = (res.z.detach(), res.p.detach(), torch.autograd.grad(loss, leaves))
    (zn, pn, gn), (zt, pt, gt) = out["native"], out["torch"]
    assert torch.allclose(zn, zt, rtol=0, atol=1e-11 * max(float(zt.abs().max()), 1.0)), name
    assert torch.allclose(pn, pt, rtol=0, atol=1e-10 * float(pt.abs().max())), name
    for what, a, b in zip(("corners", "z0", "p0"), gn, gt):
        scale = float(b.abs().max())
        assert scale > 0, (name, what)
        assert float((a - b).abs().max()) <= 1e-8 * scale, (name, what, float((a - b).abs().max()), scale)


class _Tether(Effect):
    """A torch-only effect of the test alone (every registered effect is native): a linear spring of
    k = 1e-3 N/mm (N mm/rad) holding every DOF at rest."""

    name = "tether_test_only"

    def bind(self, system):
        return _TetherTerm()


class _TetherTerm(Term):
    name = "tether_test_only"

    def force(self, kin, out):
        out.sub_(1e-3 * kin.q)

    def energy(self, kin):
        return 0.5e-3 * kin.q.square().sum((-1, -2))


@pytest.mark.parametrize("name", [*TORCH_ONLY, _Tether.name])
def test_effects_without_native_code_are_named_by_the_fallback(name):
    sc = _scene(name) if name in EFFECTS else small_scene(effects=(Hinges(), _Tether()), drive=False)
    tr = simulate(sc, 0.002, saveat=SaveAt(n_out=3), checks=Checks(energy=False))
    assert tr.diagnostics["backend"] == "torch" and repr(name) in tr.diagnostics["backend_fallback"]
    with pytest.raises(BackendError, match=repr(name)):
        simulate(sc, 0.002, saveat=SaveAt(n_out=3), checks=Checks(energy=False), backend="native")


def test_the_effects_fill_the_whole_cpp_layout():
    """Every slot of the C++ layout is declared by some native effect, the struts or the system (or
    filled at run time), so neither side can gain a slot the other lacks."""
    names = layout.names()
    declared = set()
    for name in NATIVE:
        declared |= set(layout.declarations(System(_scene(name))))
    expected = set(names["params"]) | set(names["consts"]) | {f"{s}.{r}" for s in ("strut", "floor") for r in names[s]}
    expected |= set(names["world"]) - {"strut", "floor", "strut_signals"}
    assert declared == expected, (sorted(declared - expected), sorted(expected - declared))


def test_every_cpp_effect_has_its_torch_declarations():
    """The C++ registry (csrc/effects.h, exported by metarobo::layout()) and the torch effects agree effect
    by effect: every slot a registered C++ effect declares is declared on the Python side by the torch
    effect of the same name (or by one of the effects it needs, COMPANIONS) - the system's and the
    struts' by the system - and every native torch effect declares slots of exactly one C++ effect, its
    own name's or its companion's."""
    cpp = layout.effects()
    assert set(cpp) <= set(NATIVE) | {"system"}, sorted(set(cpp) - set(NATIVE) - {"system"})
    by_provider: dict[str, set] = {}
    for name in NATIVE:
        for slot, (who, _) in layout.declarations(System(_scene(name))).items():
            by_provider.setdefault("system" if who == "system" else who.split("'")[1], set()).add(slot)
    run_time = {"strut_signals", *layout.stacked()}  # filled at run time; declared through their rows
    for effect, slots in cpp.items():
        providers = {"system"} if effect in ("system", STRUT) else {effect}
        providers |= {n for n, needs in COMPANIONS.items() if effect in needs}
        declared = set().union(*(by_provider.get(p, set()) for p in providers))
        assert set(slots) - run_time <= declared, (effect, sorted(set(slots) - run_time - declared))
    for provider, slots in by_provider.items():
        if provider == "system":
            continue
        owners = [e for e, s in cpp.items() if slots & set(s)]
        assert len(owners) == 1 and slots <= set(cpp[owners[0]]), (provider, owners)
        assert owners[0] in (provider, *COMPANIONS.get(provider, ())), (provider, owners)
    assert set(NATIVE) - {n for n in COMPANIONS} <= set(cpp), sorted(set(NATIVE) - set(COMPANIONS) - set(cpp))


def test_the_cpp_effects_live_in_their_headers():
    """Each registered C++ effect's slots are declared once, by one header's METAROBO_<ID>_SLOTS, and the
    operators' source names none of them but the system's and the struts' (which it integrates itself);
    tests/test_toy_effect.py (slow) builds a new effect from its header and registry entry alone."""
    import re

    csrc = build._CSRC  # the sources the library was built from (METAROBO_CSRC: the toy-effect test's copy)
    registry = (csrc / "effects.h").read_text()
    ids = re.findall(r"^\s*E\((\w+), ", registry, re.M)
    assert len(ids) == len(layout.effects())
    headers = {h.name: h.read_text() for h in csrc.glob("*.h")}
    for effect_id in ids:
        owners = [n for n, text in headers.items() if re.search(rf"#define METAROBO_{effect_id}_SLOTS\(", text)]
        assert len(owners) == 1, (effect_id, owners)
    operators = (csrc / "verlet_adjoint.cpp").read_text()
    special = {"system", STRUT}
    # ground damping's strut_damping is applied by the struts' reduction, whose reverse the operators call
    coupled = {"strut_damping"}
    for effect, slots in layout.effects().items():
        if effect in special:
            continue
        for slot in set(slots) - coupled:
            name = slot.split(".")[-1]
            assert not re.search(rf"(\.|\bP_|\bW_){name}\b", operators), (effect, slot)


def test_every_registered_effect_is_checked():
    assert set(NATIVE) | set(TORCH_ONLY) == set(EFFECTS) | {STRUT}
    assert {"hinges", "contact", "ground_damping", "gravity", "floor", "floor_friction"} <= set(NATIVE)
    assert Floor.name in NATIVE
