"""Map between the integrated coordinates z (free DOFs and strut coordinates) and the full block
DOFs q (B, n, 3), with prescribed DOFs substituted as functions of time.

Integration works on (z, p) with p = m_z(t) zdot, so the strut's time-varying mass stays canonical:
zdot = p / m_z(t), pdot = J^T Q. Strut pairs use, per strut, the centre c = w_a x_a + w_b x_b and the
strut angle psi, with x_b - x_a = L(t) R(psi) e0; w = (m_b, m_a)/M (free pair, diagonal kinetic
energy) or (1/2, 1/2) with c fixed (pinned midpoint).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from metarobo.actuation import Clamp, PrescribedMotion, Strut
from metarobo.errors import ConfigError
from metarobo.signals import Signal

__all__ = ["DofMap", "Expanded"]

FREE, CLAMPED, PRESCRIBED, STRUT = 0, 1, 2, 3
ROLE_NAMES = {FREE: "free", CLAMPED: "clamped", PRESCRIBED: "driven", STRUT: "strut-driven"}


@dataclass
class Expanded:
    """Full DOFs and what the energy balance needs from the actuators at one time."""

    q: torch.Tensor  # (B, n, 3)
    qd: torch.Tensor  # (B, n, 3)
    presc_acc: torch.Tensor | None  # (B, n_p) accelerations of prescribed DOFs
    presc_vel: torch.Tensor | None
    strut: dict | None


class DofMap:
    """Coordinate map of a scene's boundary conditions. ``mass_full`` (Bd, n, 3) holds m, m, I."""

    def __init__(
        self,
        n_blocks: int,
        clamps: list[Clamp],
        drives: list[PrescribedMotion],
        struts: list[Strut],
        centroids: torch.Tensor,
        mass_full: torch.Tensor,
    ) -> None:
        dtype, device = centroids.dtype, centroids.device
        n = n_blocks
        role = torch.full((n, 3), FREE, dtype=torch.int64)
        owner: dict[tuple[int, int], str] = {}

        def claim(block: int, dof: int, r: int, who: str) -> None:
            if not 0 <= block < n:
                raise ConfigError(f"{who}: unknown block id {block}; the grid has ids 0..{n - 1}")
            if (block, dof) in owner:
                raise ConfigError(f"{who}: DOF {dof} of block {block} is already constrained by {owner[block, dof]}")
            owner[block, dof] = who
            role[block, dof] = r

        for cl in clamps:
            for d in cl.dof_indices:
                claim(cl.block, d, CLAMPED, f"clamp on block {cl.block}")
        self.signals: list[Signal] = []
        p_idx, p_coef, p_sig = [], [], []
        for dr in drives:
            self.signals.append(dr.signal)
            for d, coef in dr.prescribed():
                claim(dr.block, d, PRESCRIBED, f"drive on block {dr.block}")
                p_idx.append(dr.block * 3 + d)
                p_coef.append(coef)
                p_sig.append(len(self.signals) - 1)
        for st in struts:
            for blk in (st.block_a, st.block_b):
                for d in (0, 1):
                    claim(blk, d, STRUT, f"strut {st.block_a}-{st.block_b}")
        self.role = role
        flat = role.reshape(-1)
        self.n_blocks = n
        self.free_idx = (flat == FREE).nonzero().squeeze(-1).to(device)
        self.n_free = int(self.free_idx.numel())
        self.p_idx = torch.tensor(p_idx, dtype=torch.int64, device=device)
        self.p_coef = torch.tensor(p_coef, dtype=dtype, device=device)
        self.p_sig = p_sig
        self.damped_mask = ((role == FREE) | (role == STRUT)).to(dtype=dtype, device=device)
        self.mass_full = mass_full
        self.struts = struts
        self._init_struts(struts, centroids, mass_full, dtype, device)
        self.n_z = self.n_free + self.n_strut_coords
        self.m_free = mass_full.reshape(mass_full.shape[0], -1)[:, self.free_idx]
        self._plan = self._segments()

    def _segments(self) -> list[tuple[int, int, int, int]]:
        """Where each full DOF (flat index of (n, 3)) comes from, as runs (source, first column,
        length, first full index): source 0 free coordinates of z, 1 prescribed values, 2 strut-driven
        displacements, -1 zero (clamped). The full vector is then a concatenation of a few slices
        (contiguous copies) instead of index scatters."""
        src = [(-1, 0)] * (self.n_blocks * 3)
        for kind, idx in ((0, self.free_idx), (1, self.p_idx), (2, self.strut_idx)):
            if idx is not None:
                for col, d in enumerate(idx.tolist()):
                    src[d] = (kind, col)
        runs: list[list[int]] = []
        for d, (kind, col) in enumerate(src):
            last = runs[-1] if runs else None
            if last is not None and last[0] == kind and (kind < 0 or last[1] + last[2] == col):
                last[2] += 1
            else:
                runs.append([kind, col, 1, d])
        return [tuple(r) for r in runs]

    def _assemble(self, parts: tuple[torch.Tensor | None, ...], B: int, like: torch.Tensor) -> torch.Tensor:
        """Full flat DOF vector (B, n*3) from the sources of :meth:`_segments` (each (B or 1, k))."""
        pieces = [like.new_zeros(B, length) if kind < 0 else parts[kind][:, col : col + length].expand(B, -1)
                  for kind, col, length, _ in self._plan]
        return torch.cat(pieces, -1)

    # ------------------------------------------------------------------ struts
    def _init_struts(self, struts, centroids, mass_full, dtype, device) -> None:
        self.n_strut_coords = 0
        self.strut_idx: torch.Tensor | None = None  # flat full DOFs the struts drive (x, y of both blocks)
        if not struts:
            return
        self.s_a = torch.tensor([s.block_a for s in struts], device=device)
        self.s_b = torch.tensor([s.block_b for s in struts], device=device)
        self.s_pinned = [s.pinned_midpoint for s in struts]
        for s in struts:
            self.signals.append(s.signal)
        self.s_sig = list(range(len(self.signals) - len(struts), len(self.signals)))
        xa, xb = centroids[:, self.s_a], centroids[:, self.s_b]  # (Bd, S, 2)
        ma, mb = mass_full[:, self.s_a, 0], mass_full[:, self.s_b, 0]
        pinned = torch.tensor(self.s_pinned, device=device)
        half = torch.full_like(ma, 0.5)
        self.s_wa = torch.where(pinned, half, mb / (ma + mb))
        self.s_wb = 1.0 - self.s_wa
        self.s_L0 = (xb - xa).norm(dim=-1)
        self.s_e0 = (xb - xa) / self.s_L0.unsqueeze(-1)
        self.s_xa, self.s_xb = xa, xb
        self.s_mr = ma * self.s_wa**2 + mb * self.s_wb**2
        self.s_M = ma + mb
        # z layout per strut: [psi] if pinned else [cx, cy, psi]
        offs, n = [], self.n_free
        for p in self.s_pinned:
            offs.append(n)
            n += 1 if p else 3
        self.s_off = offs
        self.n_strut_coords = n - self.n_free
        self.strut_idx = torch.stack([self.s_a * 3, self.s_a * 3 + 1, self.s_b * 3, self.s_b * 3 + 1], -1).reshape(-1)

    def native_params(self) -> dict:
        """The native backend's strut slots (csrc/strut.h): ``strut_index`` (S, 4) int64 (block a,
        block b, pinned, first state row after the 3n block rows) and the rows of the stacked ``strut``
        slot, each (1 or B, S): weights wa, wb, rest length l0 (mm), direction e0 (2), reference
        centroids xa, xb (2 each, mm), reduced mass mr (Mg) and total mass mt (Mg); {} without struts."""
        if not self.struts:
            return {}
        n3 = self.mass_full.shape[1] * 3
        rows = [n3 + off - self.n_free for off in self.s_off]
        index = torch.stack([self.s_a.cpu(), self.s_b.cpu(), torch.tensor(self.s_pinned, dtype=torch.int64), torch.tensor(rows)], -1)
        (e0x, e0y), (xax, xay), (xbx, xby) = self.s_e0.unbind(-1), self.s_xa.unbind(-1), self.s_xb.unbind(-1)
        rows = {"wa": self.s_wa, "wb": self.s_wb, "l0": self.s_L0, "e0x": e0x, "e0y": e0y, "xax": xax, "xay": xay, "xbx": xbx,
                "xby": xby, "mr": self.s_mr, "mt": self.s_M}
        return {"strut_index": index.contiguous(), **{f"strut.{k}": v for k, v in rows.items()}}

    def _strut_coords(self, z: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Centre displacement (B, S, 2) and angle psi (B, S) from z (or zdot)."""
        cs, psis = [], []
        for off, pinned in zip(self.s_off, self.s_pinned):
            if pinned:
                cs.append(torch.zeros_like(z[:, off : off + 2]))
                psis.append(z[:, off])
            else:
                cs.append(z[:, off : off + 2])
                psis.append(z[:, off + 2])
        return torch.stack(cs, 1), torch.stack(psis, 1)

    # ------------------------------------------------------------------ public
    def signal_values(self, t: torch.Tensor, batch: int) -> list[tuple[torch.Tensor, torch.Tensor, torch.Tensor]]:
        out = []
        for sig in self.signals:
            s, v, a = sig.evaluate(t)
            out.append(tuple(x.expand(batch) if x.dim() == 0 else x for x in (s, v, a)))
        return out

    def mass_z(self, sv) -> torch.Tensor:
        """Masses of the integrated coordinates (B or Bd, n_z): Mg and Mg mm^2."""
        if not self.struts:
            return self.m_free
        parts = [self.m_free]
        for k, (off, pinned) in enumerate(zip(self.s_off, self.s_pinned)):
            L = self.s_L0[:, k] + sv[self.s_sig[k]][0]
            if not pinned:
                parts += [self.s_M[:, k : k + 1].expand(L.shape[0], 2)]
            parts.append((self.s_mr[:, k] * L * L).unsqueeze(-1))
        b = max(p.shape[0] for p in parts)
        return torch.cat([p.expand(b, -1) for p in parts], dim=-1)

    def expand(self, z: torch.Tensor, zd: torch.Tensor, sv) -> Expanded:
        """Full (q, qd) (B, n, 3) from z, zdot and the signal values at this time."""
        B = z.shape[0]
        s = presc_vel = presc_acc = None
        if self.p_idx.numel():
            s = torch.stack([sv[k][0] for k in self.p_sig], -1) * self.p_coef
            presc_vel = torch.stack([sv[k][1] for k in self.p_sig], -1) * self.p_coef
            presc_acc = torch.stack([sv[k][2] for k in self.p_sig], -1) * self.p_coef
        strut = u = ud = None
        if self.struts:
            c, psi = self._strut_coords(z)
            cd, psid = self._strut_coords(zd)
            ls, sd, sdd = (torch.stack([sv[k][i] for k in self.s_sig], -1) for i in range(3))
            L, Ld = self.s_L0 + ls, sd
            cp, sp = torch.cos(psi), torch.sin(psi)
            e0x, e0y = self.s_e0[..., 0], self.s_e0[..., 1]
            e = torch.stack([cp * e0x - sp * e0y, sp * e0x + cp * e0y], -1)
            ep = torch.stack([-e[..., 1], e[..., 0]], -1)
            rel = L.unsqueeze(-1) * e
            reld = Ld.unsqueeze(-1) * e + (L * psid).unsqueeze(-1) * ep
            wa, wb = self.s_wa.unsqueeze(-1), self.s_wb.unsqueeze(-1)
            centre0 = wa * self.s_xa + wb * self.s_xb
            ua = centre0 + c - wa * rel - self.s_xa
            ub = centre0 + c + wb * rel - self.s_xb
            uad, ubd = cd - wa * reld, cd + wb * reld
            u, ud = torch.stack([ua, ub], 2).reshape(B, -1), torch.stack([uad, ubd], 2).reshape(B, -1)
            strut = {"L": L, "Ld": Ld, "Ldd": sdd, "e": e, "ep": ep, "psid": psid}
        q = self._assemble((z, s, u), B, z)
        qd = self._assemble((zd, presc_vel, ud), B, z)
        return Expanded(q.reshape(B, -1, 3), qd.reshape(B, -1, 3), presc_acc, presc_vel, strut)

    def reduce(self, Q: torch.Tensor, ex: Expanded) -> torch.Tensor:
        """Generalised forces on z (B, n_z) from full forces Q (B, n, 3)."""
        B = Q.shape[0]
        Qf = Q.reshape(B, -1)
        free = [Qf[:, d : d + length] for kind, _, length, d in self._plan if kind == 0]
        out = torch.cat(free, -1) if free else Qf[:, :0]
        if not self.struts:
            return out
        fa, fb = Q[:, self.s_a, :2], Q[:, self.s_b, :2]
        st = ex.strut
        wa, wb = self.s_wa.unsqueeze(-1), self.s_wb.unsqueeze(-1)
        rel_f = wb * fb - wa * fa
        q_psi = st["L"] * (st["ep"] * rel_f).sum(-1)
        parts = [out]
        for k, pinned in enumerate(self.s_pinned):
            if not pinned:
                parts.append(fa[:, k] + fb[:, k])
            parts.append(q_psi[:, k : k + 1])
        return torch.cat(parts, dim=-1)

    def actuator_power(self, Q: torch.Tensor, ex: Expanded) -> torch.Tensor:
        """Power (N mm/s = mW) the actuators put into the structure (B,), Q the full forces."""
        B = Q.shape[0]
        power = Q.new_zeros(B)
        if self.p_idx.numel():
            m = self.mass_full.reshape(self.mass_full.shape[0], -1)[:, self.p_idx]
            react = m * ex.presc_acc - Q.reshape(B, -1)[:, self.p_idx]
            power = power + (react * ex.presc_vel).sum(-1)
        if self.struts:
            st = ex.strut
            fa, fb = Q[:, self.s_a, :2], Q[:, self.s_b, :2]
            q_l = (st["e"] * (self.s_wb.unsqueeze(-1) * fb - self.s_wa.unsqueeze(-1) * fa)).sum(-1)
            react = self.s_mr * (st["Ldd"] - st["L"] * st["psid"] ** 2) - q_l
            power = power + (react * st["Ld"]).sum(-1)
        return power

    def block_of_z(self, k: int) -> tuple[int, str]:
        """Block id and coordinate name of integrated coordinate k (for error messages)."""
        if k < self.n_free:
            flat = int(self.free_idx[k])
            return flat // 3, ("u_x", "u_y", "theta")[flat % 3]
        for j, off in enumerate(self.s_off):
            if k >= off:
                strut = j
        return int(self.s_a[strut]), f"strut {int(self.s_a[strut])}-{int(self.s_b[strut])} coordinate"
