"""Batched pair kernels for the torch backend's force evaluations on the CPU (``csrc/pair_forces.cpp``).

The torch implementations (:mod:`metarobo.effects.hinges` with :mod:`metarobo.kinematics`, and
:mod:`metarobo.effects.contact`) keep the batch as the leading dimension, and inductor's generated
loops over hinges then stay scalar: one libm ``atan2`` per hinge and design, strided gathers and
interleaved x/y stores (docs/performance.md, "Why batches did not scale"). These kernels compute the
same forces, from the same C++ physics as the native Verlet run (``csrc/hinge.h``,
``csrc/contact_barrier.h``), with the designs as the innermost, contiguous dimension, so every loop
runs on whole SIMD vectors of designs and the trigonometry comes from libmvec.

:func:`prepare` gives a system one kernel per term that has one (:data:`KERNELS`), used only where it
pays and cannot change a result that matters: CPU tensors of float32 or float64, a batch of at least
:data:`~metarobo.native.build.MIN_BATCH` designs, and nothing that enters the forces requiring a
gradient (the kernels have no backward; gradient runs keep the torch path). They agree with the torch
path to rounding (tests/test_fused.py, tests/test_native_parity.py).
"""

from __future__ import annotations

from collections.abc import Callable

import torch

from metarobo.native import build, layout

__all__ = ["KERNELS", "PairKernel", "prepare"]


class PairKernel:
    """A term's batched kernel: ``kernel(q, out)`` adds the term's forces of full DOFs ``q``
    (B, n, 3) to ``out`` (B, n, 3, contiguous) from its batch-last ``inputs``."""

    def __init__(self, inputs: tuple[torch.Tensor, ...], call: Callable[[torch.Tensor, torch.Tensor], None]) -> None:
        self.inputs, self._call = inputs, call

    def applies(self, x: torch.Tensor, out: torch.Tensor) -> bool:
        """The same batch, a contiguous ``out`` and no gradient recorded through ``x`` or the inputs."""
        if x.shape[0] != self.inputs[-1].shape[-1] or not out.is_contiguous():
            return False
        return not (torch.is_grad_enabled() and (x.requires_grad or any(p.requires_grad for p in self.inputs)))

    def __call__(self, q: torch.Tensor, out: torch.Tensor) -> None:
        self._call(q, out)


def _hinges(system, decl: dict, B: int) -> PairKernel:
    last = lambda name: layout.batch_last(decl[name], B)
    inputs = (last("centroids"), last("arms0"), system.hinges.contiguous(), *(last(n) for n in ("v0", "l0", "ks", "kg", "kr")))
    return PairKernel(inputs, lambda q, out: torch.ops.metarobo.hinge_forces(q, *inputs, out))


def _contact(system, decl: dict, B: int) -> PairKernel:
    inputs = (system.hinges.contiguous(), *(layout.batch_last(decl[n], B) for n in ("ck", "void1", "void2")))
    c, w, x_min = (float(decl[n]) for n in ("cutoff", "width", "x_min"))
    return PairKernel(inputs, lambda q, out: torch.ops.metarobo.contact_torques(q, *inputs, c, w, x_min, out))


#: term name -> builder of its pair kernel from the system and its native declarations
KERNELS: dict[str, Callable[..., PairKernel]] = {"hinges": _hinges, "contact": _contact}


def prepare(system) -> list[PairKernel | None]:
    """One entry per term of ``system``: its pair kernel where it has one and the system's device,
    dtype and batch size are eligible (builds the library on the first eligible call), else None."""
    kernels: list[PairKernel | None] = [None] * len(system.terms)
    if not any(t.name in KERNELS for t in system.terms):
        return kernels
    if not build.eligible(system.device, system.dtype, system.batch_size):
        return kernels
    base = {"centroids": system.centroids, "arms0": system.arms0}
    for i, term in enumerate(system.terms):
        if term.name in KERNELS and layout.has_native_params(term):
            kernels[i] = KERNELS[term.name](system, {**base, **term.native_params(system)}, system.batch_size)
    return kernels
