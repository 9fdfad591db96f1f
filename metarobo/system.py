"""A scene compiled to tensors: the right-hand side of the equations of motion.

``System`` is built once per simulate call from an immutable :class:`~metarobo.scene.Scene`; it
holds reference geometry, masses, the DOF map and the bound effect terms, and evaluates generalised
forces for a batch of states in one call (no Python loops over blocks or hinges).
"""

from __future__ import annotations

import dataclasses
import hashlib
import math

import torch

from metarobo.dofs import DofMap, Expanded
from metarobo.effects.base import Term
from metarobo.effects.hinges import HingeTerm
from metarobo.errors import overflow_error
from metarobo.geometry import mass_properties
from metarobo.kinematics import Kinematics, compute_kinematics
from metarobo.native import pair as native_pair

__all__ = ["System"]

_compiled_rhs = None  # System._rhs under torch.compile, built on first use
#: above this many moving DOFs omega_max uses Lanczos on Hessian-vector products instead of the
#: dense Hessian (whose cost grows as n^3 and memory as n^2: minutes and GBs at 30 x 30)
DENSE_HESSIAN_MAX = 600
#: omega_max results kept by content (see ``System._fingerprint``), oldest dropped first
OMEGA_CACHE_SIZE = 64
_OMEGA_CACHE: dict[bytes, float] = {}


class System:
    """Tensors of one scene (batch B) on one dtype/device."""

    def __init__(self, scene, dtype: torch.dtype = torch.float64, device: torch.device | str = "cpu") -> None:
        self.scene = scene
        self.dtype, self.device = dtype, torch.device(device)
        design = scene.design
        corners = design.corners.to(dtype=dtype, device=self.device)
        self.corners = corners if corners.dim() == 4 else corners.unsqueeze(0)
        self.n_blocks = design.n_blocks
        self.areal_density = torch.as_tensor(scene.areal_density, dtype=dtype, device=self.device)
        mp = mass_properties(self.corners, self.areal_density)
        self.area = mp.area
        self.centroids = mp.centroid
        self.arms0 = self.corners - mp.centroid.unsqueeze(-2)
        mass, inertia = mp.mass, mp.inertia
        extra = torch.zeros(self.n_blocks, dtype=dtype, device=self.device)
        for blk, m in scene.added_mass.items():
            extra[int(blk)] += m
        for st in scene.struts:
            extra[st.block_a] += 0.5 * st.actuator_mass
            extra[st.block_b] += 0.5 * st.actuator_mass
        mass = mass + extra
        self.mass_full = torch.stack([mass, mass, inertia], dim=-1)
        self.hinges = design.hinges.to(self.device)
        h = self.hinges
        self.v0 = self.corners[:, h[:, 2], h[:, 3]] - self.corners[:, h[:, 0], h[:, 1]]
        self.l0 = self.v0.norm(dim=-1)
        conv = lambda a: dataclasses.replace(a, signal=a.signal.to(dtype, self.device))
        self.dofs = DofMap(
            self.n_blocks,
            list(scene.clamps),
            [conv(d) for d in scene.drives],
            [conv(s) for s in scene.struts],
            self.centroids,
            self.mass_full,
        )
        # Hinges bind first (damping and contact read their stiffness); evaluation keeps scene order.
        self._hinge_term: HingeTerm | None = None
        bound: dict[int, Term] = {}
        order = sorted(range(len(scene.effects)), key=lambda i: scene.effects[i].name != "hinges")
        for i in order:
            term = scene.effects[i].bind(self)
            if isinstance(term, HingeTerm):
                self._hinge_term = term
            bound[i] = term
        self.terms: list[Term] = [bound[i] for i in range(len(scene.effects))]
        self.need_velocities = any(t.needs_velocities for t in self.terms)
        #: forces read velocities (damping, friction): the integrator then predicts them
        self.velocity_dependent = any(t.needs_velocities or t.dissipative for t in self.terms)
        self.batch_size = self._infer_batch()
        #: per term, its batched native kernel for the torch backend's force evaluations (or None)
        self._pair = native_pair.prepare(self)
        self._rhs_impl = self._rhs

    def hinge_term(self) -> HingeTerm | None:
        return self._hinge_term

    def fused_terms(self) -> list[str]:
        """Names of the terms that compute their forces with a batched native kernel
        (:mod:`metarobo.native.pair`) in runs that record no gradient."""
        return [t.name for t, k in zip(self.terms, self._pair) if k is not None]

    def term_force(self, i: int, kin: Kinematics, out: torch.Tensor) -> None:
        """Add term ``i``'s generalised forces into ``out`` (B, n, 3): its batched native kernel where
        it applies (:mod:`metarobo.native.pair`), else its torch definition."""
        kernel = self._pair[i]
        if kernel is not None and kernel.applies(kin.q, out):
            kernel(kin.q, out)
        else:
            self.terms[i].force(kin, out)

    def _infer_batch(self) -> int:
        sizes = {self.corners.shape[0], *self._term_batch_sizes()}
        for sig in self.dofs.signals:
            sizes.add(int(torch.Size(sig.batch_shape).numel()) if sig.batch_shape else 1)
        sizes.discard(1)
        if len(sizes) > 1:
            raise ValueError(f"inconsistent batch sizes in the scene: {sorted(sizes)} (each batched quantity needs the same B)")
        return sizes.pop() if sizes else 1

    def grad_slots(self) -> list[list[tuple[object, str, torch.Tensor]]]:
        """Every tensor the right-hand side reads that carries a gradient, as groups of
        (owner, attribute, tensor) sharing one tensor (the adjoint's parameters)."""
        groups: dict[int, list] = {}
        owners = [self, self.dofs, *self.terms, *self.dofs.signals]
        for obj in owners:
            for name, v in vars(obj).items():
                if isinstance(v, torch.Tensor) and v.requires_grad:
                    groups.setdefault(id(v), []).append((obj, name, v))
        return list(groups.values())

    # ------------------------------------------------------------------ evaluation
    def kinematics(self, t: torch.Tensor, ex: Expanded) -> Kinematics:
        return compute_kinematics(t, ex.q, ex.qd, self.centroids, self.arms0, self.need_velocities)

    def compile(self) -> None:
        """Evaluate the right-hand side through ``torch.compile`` (used by the torchdiffeq solvers;
        the fixed-step solvers compile whole runs of steps instead, see
        :func:`metarobo.integrate.compiled_steps`). The system is an argument of the compiled
        function, so every system of the same shapes reuses one graph."""
        global _compiled_rhs
        if _compiled_rhs is None:
            _compiled_rhs = torch.compile(System._rhs, dynamic=False)
        fn = _compiled_rhs
        self._rhs_impl = lambda t, z, p, powers=False: fn(self, t, z, p, powers)

    def rhs(self, t: torch.Tensor, z: torch.Tensor, p: torch.Tensor, powers: bool = False):
        """Return (zdot, pdot, mass_z, (dissipated power, actuator power) or None)."""
        return self._rhs_impl(t, z, p, powers)

    def _rhs(self, t: torch.Tensor, z: torch.Tensor, p: torch.Tensor, powers: bool = False):
        sv = self.dofs.signal_values(t, z.shape[0])
        m = self.dofs.mass_z(sv)
        zd = p / m
        ex = self.dofs.expand(z, zd, sv)
        kin = self.kinematics(t, ex)
        Q = z.new_zeros(z.shape[0], self.n_blocks, 3)
        if powers:
            Qd = z.new_zeros(z.shape[0], self.n_blocks, 3)
            for i, term in enumerate(self.terms):
                self.term_force(i, kin, Qd if term.dissipative else Q)
            p_diss = -(Qd * kin.qd).sum((-1, -2))
            Q = Q + Qd
            return zd, self.dofs.reduce(Q, ex), m, (p_diss, self.dofs.actuator_power(Q, ex))
        for i in range(len(self.terms)):
            self.term_force(i, kin, Q)
        return zd, self.dofs.reduce(Q, ex), m, None

    def state_at(self, t: torch.Tensor, z: torch.Tensor, p: torch.Tensor) -> Expanded:
        sv = self.dofs.signal_values(t, z.shape[0])
        return self.dofs.expand(z, p / self.dofs.mass_z(sv), sv)

    def energies(self, t: torch.Tensor, z: torch.Tensor, p: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, Expanded]:
        """Kinetic and stored energy (mJ = N mm), each (B,), and the expanded state."""
        ex = self.state_at(t, z, p)
        kin = self.kinematics(t, ex)
        kinetic = 0.5 * (self.mass_full * ex.qd * ex.qd).sum((-1, -2))
        return kinetic, self.stored_energy(kin).expand_as(kinetic), ex

    def stored_energy(self, kin: Kinematics) -> torch.Tensor:
        """Sum of the conservative terms' energies (mJ), (B,) or (Bd,)."""
        total = kin.q.new_zeros(1)
        for term in self.terms:
            e = term.energy(kin)
            if e is not None:
                total = total + e
        return total

    def potential(self, q: torch.Tensor, t: torch.Tensor | None = None) -> torch.Tensor:
        """Stored energy (B,) of full DOFs q (B, n, 3) (mm, rad)."""
        t = torch.zeros((), dtype=self.dtype, device=self.device) if t is None else t
        kin = compute_kinematics(t, q, torch.zeros_like(q), self.centroids, self.arms0, False)
        return self.stored_energy(kin).expand(q.shape[0])

    def omega_max(self) -> float:
        """Largest angular eigenfrequency (rad/s) of the linearised free system at rest, over the
        batch: sqrt of the top eigenvalue of M^-1/2 K M^-1/2, K the Hessian of the stored energy over
        the DOFs that move (free and strut-driven), lever-arm terms included, plus the squares of the
        frequencies terms slack at rest add once engaged (:meth:`Term.stiffening_omega`: block contact).
        One vectorised Hessian for all designs (the designs are independent, so each basis vector
        probes all)."""
        key = self._fingerprint()
        if key is not None and key in _OMEGA_CACHE:
            return _OMEGA_CACHE[key]
        lam = self._modal_eigenvalues(1, largest=True)
        top = float(lam.max().clamp_min(0)) if lam.numel() else 0.0
        omega = math.sqrt(top + sum(t.stiffening_omega() ** 2 for t in self.terms))
        if key is not None:
            if len(_OMEGA_CACHE) >= OMEGA_CACHE_SIZE:
                _OMEGA_CACHE.pop(next(iter(_OMEGA_CACHE)))
            _OMEGA_CACHE[key] = omega
        return omega

    def _fingerprint(self) -> bytes | None:
        """Digest of everything the linearised system at rest depends on (reference geometry,
        masses, which DOFs move, every term's tensors and numbers), or None when a term holds
        something else (then nothing is cached). Repeated simulations of one scene (benchmarks,
        sweeps, a user's loop) then pay the Hessian once."""
        h = hashlib.blake2b(f"{self.dtype}|{self.device}".encode(), digest_size=20)

        def add(name: str, v: object) -> bool:
            h.update(name.encode())
            if isinstance(v, torch.Tensor):
                h.update(f"{tuple(v.shape)}{v.dtype}".encode())
                h.update(v.detach().cpu().contiguous().numpy().tobytes())
            elif isinstance(v, (bool, int, float, str, type(None))):
                h.update(repr(v).encode())
            elif isinstance(v, Term):
                # private attributes are derived from the public ones (e.g. the fused kernel's copies)
                return all(add(f"{name}.{k}", x) for k, x in sorted(vars(v).items()) if not k.startswith("_"))
            else:
                return False
            return True

        state = {"mass": self.mass_full, "centroids": self.centroids, "arms": self.arms0, "moving": self.dofs.damped_mask}
        if not all(add(k, v) for k, v in state.items()):
            return None
        if not all(add(type(term).__name__, term) for term in self.terms):
            return None
        return h.digest()

    def natural_frequencies_hz(self, k: int = 6) -> torch.Tensor:
        """The ``k`` lowest natural frequencies (Hz) of the linearised system at rest with its
        clamps and drives held (B, k), ascending; rigid-body modes of an unclamped scene are 0
        (a strut's length constraint and pinned midpoint are not imposed: its blocks move freely).
        A drive frequency near one of them is where the response is dynamic rather than
        quasi-static. Dense eigensolver up to ``DENSE_HESSIAN_MAX`` moving DOFs, else Lanczos."""
        return self._modal_eigenvalues(k, largest=False).clamp_min(0).sqrt() / (2 * math.pi)

    #: the velocity-dependent terms whose forces are linear in the velocities at rest (-C qdot)
    LINEAR_VISCOUS = ("ground_damping", "relative_damping")

    def modal_damping_ratios(self, k: int = 6) -> tuple[torch.Tensor, torch.Tensor]:
        """The ``k`` lowest natural frequencies (Hz) and their modal damping ratios (dimensionless),
        each (B, k): zeta_i = phi_i^T (M^-1/2 C M^-1/2) phi_i / (2 omega_i), phi_i the mass-scaled
        mode shapes of the undamped linearised system and C = -dF/dqdot at rest of the viscous terms
        (:attr:`LINEAR_VISCOUS`: dashpots to ground, N s/mm and N mm s/rad, and the hinges' relative
        damping). It is the damping mode i would have if the damping did not couple the modes (it
        couples them a little where C is not proportional to M and K). NaN for a rigid-body mode
        (0 Hz), 0 without damping. ValueError for a scene with another velocity-dependent effect (the
        floor: not linear) or more than ``DENSE_HESSIAN_MAX`` moving DOFs (the mode shapes come from
        the dense eigensolver)."""
        other = [t.name for t in self.terms if (t.dissipative or t.needs_velocities) and t.name not in self.LINEAR_VISCOUS]
        if other:
            raise ValueError(f"modal damping ratios are defined here for viscous damping ({', '.join(self.LINEAR_VISCOUS)}) only;"
                             f" the scene also has {other[0]!r}")
        op = self._modal_operator()
        if op is None:
            empty = torch.zeros(self._param_batch(), 0, dtype=self.dtype)
            return empty, empty
        matvec, B, nm = op
        if B > 1:
            raise ValueError(f"modal damping ratios take one design at a time, got a batch of {B}")
        if nm > DENSE_HESSIAN_MAX:
            raise ValueError(f"modal damping ratios need the dense eigensolver: {nm} moving DOFs > {DENSE_HESSIAN_MAX}")
        lam, phi = torch.linalg.eigh(self._dense_modal_matrix(matvec, B, nm).cpu())
        k = min(k, nm)
        lam, phi = lam[:, :k], phi[:, :, :k]
        damping = self._modal_damping_matrix(nm).cpu().unsqueeze(0)  # M^-1/2 C M^-1/2 (1/s)
        omega = lam.clamp_min(0).sqrt()
        zeta = torch.einsum("bik,bij,bjk->bk", phi, damping, phi) / (2 * omega)
        zeta = torch.where(omega > 1e-6 * omega.max().clamp_min(1.0), zeta, torch.full_like(zeta, math.nan))
        return omega / (2 * math.pi), zeta

    def _modal_damping_matrix(self, nm: int) -> torch.Tensor:
        """M^-1/2 C M^-1/2 (nm, nm) of a single design over the moving DOFs (1/s): the viscous terms'
        forces at rest for each mass-scaled unit velocity, all in one batch (they are linear in it)."""
        moving = self._moving_dofs()
        s = self.mass_full.reshape(1, -1)[:, moving].rsqrt()
        qd = torch.zeros(nm, self.n_blocks * 3, dtype=self.dtype, device=self.device).index_copy(1, moving, torch.diag(s[0]))
        qd = qd.reshape(nm, -1, 3)
        kin = compute_kinematics(torch.zeros((), dtype=self.dtype, device=self.device), torch.zeros_like(qd), qd, self.centroids, self.arms0, True)
        out = torch.zeros_like(qd)
        for term in self.terms:
            if term.name in self.LINEAR_VISCOUS:
                term.force(kin, out)
        return -(s * out.reshape(nm, -1)[:, moving]).T

    def _moving_dofs(self) -> torch.Tensor:
        """Indices into the flat (n_blocks * 3) DOFs of those that move (free or strut-driven)."""
        return (self.dofs.damped_mask.reshape(-1) > 0).nonzero().squeeze(-1)

    def _modal_eigenvalues(self, k: int, largest: bool) -> torch.Tensor:
        """The ``k`` largest or smallest eigenvalues (B, k), ascending, on the CPU, of
        M^-1/2 K M^-1/2 ((rad/s)^2): dense up to ``DENSE_HESSIAN_MAX`` moving DOFs, else Lanczos.
        (B, 0) when nothing moves."""
        op = self._modal_operator()
        if op is None:
            return torch.zeros(self._param_batch(), 0, dtype=self.dtype)
        matvec, B, nm = op
        k = min(k, nm)
        if nm > DENSE_HESSIAN_MAX:
            lam = _lanczos_eigs(matvec, B, nm, k, "LA" if largest else "SA", self.dtype, self.device)
        else:
            dense = self._dense_modal_matrix(matvec, B, nm)
            # eigvalsh fails to converge on a matrix with infinite entries
            lam = torch.linalg.eigvalsh(dense).cpu() if bool(torch.isfinite(dense).all()) else torch.full((B, nm), math.inf, dtype=self.dtype)
            lam = lam[:, -k:] if largest else lam[:, :k]
        if not bool(torch.isfinite(lam).all()):
            raise overflow_error("the linearised stiffness M^-1/2 K M^-1/2 ((rad/s)^2)", str(self.dtype).replace("torch.", ""))
        return lam

    def _modal_operator(self):
        """(matvec, B, n_moving): x (B, n) -> M^-1/2 K M^-1/2 x over the moving DOFs at rest, K the
        stored energy's Hessian (no autograd graph kept); None when nothing moves."""
        n3 = self.n_blocks * 3
        moving = self._moving_dofs()
        nm = moving.numel()
        if nm == 0:
            return None
        B = self._param_batch()
        t = torch.zeros((), dtype=self.dtype, device=self.device)

        def energy(x: torch.Tensor) -> torch.Tensor:
            q = x.new_zeros(B, n3).index_copy(1, moving, x).reshape(B, -1, 3)
            kin = compute_kinematics(t, q, torch.zeros_like(q), self.centroids, self.arms0, False)
            return self.stored_energy(kin).sum()

        with torch.no_grad():
            _, hvp = torch.func.vjp(torch.func.grad(energy), torch.zeros(B, nm, dtype=self.dtype, device=self.device))
            m = self.mass_full.reshape(self.mass_full.shape[0], -1)[:, moving].expand(B, nm)
        s = m.rsqrt()

        def matvec(v: torch.Tensor) -> torch.Tensor:
            with torch.no_grad():
                return s * hvp(s * v)[0]

        return matvec, B, nm

    def _dense_modal_matrix(self, matvec, B: int, nm: int) -> torch.Tensor:
        """M^-1/2 K M^-1/2 as (B, n, n), every column in one vectorised call."""
        basis = torch.eye(nm, dtype=self.dtype, device=self.device).unsqueeze(1).expand(nm, B, nm)
        with torch.no_grad():
            return torch.func.vmap(matvec)(basis).transpose(0, 1)

    def _param_batch(self) -> int:
        """Number of distinct designs/materials in the batch (batched drive signals excluded)."""
        return max({self.corners.shape[0], self.mass_full.shape[0], *self._term_batch_sizes()})

    def _term_batch_sizes(self) -> set[int]:
        """Leading sizes of the effect terms' per-design tensors (2-D and up, floating point)."""
        return {
            v.shape[0]
            for term in self.terms
            for v in vars(term).values()
            if isinstance(v, torch.Tensor) and v.dim() >= 2 and v.is_floating_point()
        }


def _lanczos_eigs(matvec, B: int, n: int, k: int, which: str, dtype, device) -> torch.Tensor:
    """``k`` extreme eigenvalues (B, k), ascending, of the batch of symmetric operators ``matvec``
    ((B, n) -> (B, n)), by scipy's ARPACK Lanczos one design at a time (relative tolerance
    1e-6; tens to hundreds of operator calls). ``which``: "LA" largest, "SA" smallest."""
    import numpy as np
    from scipy.sparse.linalg import LinearOperator, eigsh

    out = []
    for b in range(B):
        def mv(v, b=b):
            x = torch.zeros(B, n, dtype=dtype, device=device)
            x[b] = torch.as_tensor(np.asarray(v).reshape(-1), dtype=dtype, device=device)
            return matvec(x)[b].cpu().numpy()

        op = LinearOperator((n, n), matvec=mv, dtype=np.float64)
        lam = eigsh(op, k=k, which=which, tol=1e-6, ncv=max(40, 2 * k + 1), return_eigenvectors=False)
        out.append(np.sort(lam))
    return torch.as_tensor(np.stack(out), dtype=dtype)
