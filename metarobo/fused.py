"""Hand-vectorised hinge and contact kernels for batches of designs on the CPU (``csrc/pair_forces.cpp``).

The torch implementations (:mod:`metarobo.effects.hinges` with :mod:`metarobo.kinematics`, and
:mod:`metarobo.effects.contact`) keep the batch as the leading dimension, and inductor's generated
loops over hinges then stay scalar: one libm ``atan2`` per hinge and design, strided gathers and
interleaved x/y stores (docs/performance.md, "Why batches did not scale"). These kernels compute the
same forces with the designs as the innermost, contiguous dimension, so every loop runs on whole
SIMD vectors of designs and the trigonometry comes from glibc's vector math library (libmvec).

It is used only where it pays and cannot change a result that matters:

* CPU tensors of float32 or float64, a batch of at least :data:`MIN_BATCH` designs;
* nothing that enters the hinge forces requires a gradient (the kernel has no backward; gradient
  runs keep the torch path, which autograd and the adjoint differentiate);
* the library builds: it is compiled once per machine and torch build with the system's C++
  compiler (``$CXX``, else ``c++``; about 25 s with the Verlet operators) into ``$XDG_CACHE_HOME/metarobo/kernels`` and
  registered as the torch operators ``metarobo::hinge_forces`` and ``metarobo::contact_torques``
  (native operators: a compiled graph calls them without Python). Where there is no compiler or no
  libmvec (glibc's vector math library), the torch path runs and a warning says why, once.

The same library holds the native Verlet run and its discrete adjoint (``csrc/verlet_adjoint.cpp``,
:mod:`metarobo.adjoint`), built with it in about 25 s.

``METAROBO_FUSED=0`` in the environment (or :func:`set_enabled`) turns the kernels off. They agree
with the torch path to rounding (tests/test_fused.py). Measured effect: docs/performance.md.
"""

from __future__ import annotations

import hashlib
import os
import platform
import subprocess
import sys
import warnings
from pathlib import Path

import torch

__all__ = ["MIN_BATCH", "applies", "available", "contact_torques", "eligible", "enabled_and_available", "hinge_forces", "set_enabled"]

#: smallest batch for which the kernels are used. Bench scene, compiled forward, one thread
#: (docs/performance.md): from 4 designs clearly faster (0.16 vs 0.54 s at 4, 0.29 vs 0.77 s at 8,
#: 0.42 vs 1.34 s at 16), at 2 no slower; at 1 inconclusive on this VM, so single runs keep the
#: torch path that their gradients use
MIN_BATCH = 2

#: the native library: these pair kernels and the Verlet runs with their adjoint (:mod:`metarobo.adjoint`)
_SOURCES = [Path(__file__).with_name("csrc") / name for name in ("pair_forces.cpp", "verlet_adjoint.cpp")]
_HEADERS = [Path(__file__).with_name("csrc") / name for name in ("vector_math.h", "contact_barrier.h", "world.h")]
_FLAGS = ["-O3", "-std=c++17", "-march=native", "-fopenmp-simd", "-fno-math-errno", "-fno-builtin-sin", "-fno-builtin-cos",
          "-fno-builtin-sinf", "-fno-builtin-cosf", "-pthread", "-fPIC", "-shared", "-w"]

_loaded = False
_failure: str | None = None
_enabled = os.environ.get("METAROBO_FUSED", "1") != "0"


def set_enabled(on: bool) -> None:
    """Allow (True) or forbid (False) the kernels for systems built from now on."""
    global _enabled
    _enabled = bool(on)


def _cpu_signature() -> str:
    """What ``-march=native`` depends on: the CPU's feature flags where Linux lists them."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("flags"):
                return line
    except OSError:
        pass
    return platform.processor() or platform.machine()


def _build() -> Path:
    """Compile the operator library against the running torch (cached per source, compiler,
    torch build and CPU; about 25 s once) and return its path."""
    from torch.utils import cpp_extension

    cxx = os.environ.get("CXX", "c++")
    includes = [f"-I{p}" for p in cpp_extension.include_paths()]
    libdirs = cpp_extension.library_paths()
    abi = f"-D_GLIBCXX_USE_CXX11_ABI={int(torch._C._GLIBCXX_USE_CXX11_ABI)}"
    libs = [*(f"-L{d}" for d in libdirs), *(f"-Wl,-rpath,{d}" for d in libdirs), "-lc10", "-ltorch_cpu", "-lmvec", "-lm"]
    key = hashlib.sha256("\n".join([*(src.read_text() for src in (*_SOURCES, *_HEADERS)), cxx, *_FLAGS, abi, *libs, torch.__version__, torch.__file__,
                                    platform.machine(), _cpu_signature()]).encode())
    cache = Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "metarobo" / "kernels"
    so = cache / f"pair_forces-{key.hexdigest()[:16]}.so"
    if so.exists():
        return so
    cache.mkdir(parents=True, exist_ok=True)
    print(f"metarobo: compiling the native kernels once for this machine and torch build (about 25 s; cached in {cache})",
          file=sys.stderr, flush=True)
    tmp = so.with_suffix(f".{os.getpid()}.tmp")
    cmd = [cxx, *_FLAGS, abi, *includes, *map(str, _SOURCES), "-o", str(tmp), *libs]
    try:
        res = subprocess.run(cmd, check=False, capture_output=True, text=True, timeout=300)
    except (OSError, subprocess.TimeoutExpired) as exc:
        raise RuntimeError(f"could not run the C++ compiler {cxx!r}: {exc}") from exc
    if res.returncode != 0:
        tmp.unlink(missing_ok=True)
        raise RuntimeError(f"{cxx} failed (exit {res.returncode}):\n{res.stderr.strip()[-2000:]}")
    tmp.replace(so)
    return so


def available() -> bool:
    """True if the operators are built and registered (builds them on the first call; warns once
    and returns False where they cannot build)."""
    global _loaded, _failure
    if not _loaded and _failure is None:
        try:
            torch.ops.load_library(str(_build()))
            torch.library.register_fake("metarobo::hinge_forces")(_no_result)
            torch.library.register_fake("metarobo::contact_torques")(_no_result)
            _loaded = True
        except (RuntimeError, OSError) as exc:
            _failure = str(exc)
            warnings.warn(f"metarobo: the vectorised pair-force kernels are unavailable, batches use the torch path ({_failure})",
                          RuntimeWarning, stacklevel=2)
    return _loaded


def enabled_and_available() -> bool:
    """Whether the native kernels are allowed (:func:`set_enabled`, ``METAROBO_FUSED``) and built."""
    return _enabled and available()


def _no_result(*args) -> None:
    """Fake (meta) implementation of the in-place operators for torch.compile's tracing (no output)."""


def eligible(device: torch.device, dtype: torch.dtype, batch: int) -> bool:
    """Whether a system of this device, dtype and batch size should use the kernels (builds them
    on the first eligible call)."""
    return device.type == "cpu" and dtype in (torch.float32, torch.float64) and batch >= MIN_BATCH and enabled_and_available()


def applies(prepared: tuple[torch.Tensor, ...] | None, x: torch.Tensor, out: torch.Tensor) -> bool:
    """Whether a term's kernel inputs ``prepared`` (None if the term has none; the last is
    batch-last, (..., B)) may add the forces of state ``x`` (B, n, 3) to ``out``: the same batch, a
    contiguous ``out`` and no gradient recorded through ``x`` or the inputs (the kernels have no backward)."""
    if prepared is None or x.shape[0] != prepared[-1].shape[-1] or not out.is_contiguous():
        return False
    return not (torch.is_grad_enabled() and (x.requires_grad or any(p.requires_grad for p in prepared)))


def hinge_forces(q: torch.Tensor, centroids: torch.Tensor, arms0: torch.Tensor, hinges: torch.Tensor, v0: torch.Tensor,
                 l0: torch.Tensor, ks: torch.Tensor, kshl2: torch.Tensor, kr: torch.Tensor, out: torch.Tensor) -> None:
    """Add the generalised hinge forces (N, N, N mm) of full DOFs ``q`` (B, n, 3) (mm, rad) to
    ``out`` (B, n, 3, contiguous; adding in place spares an allocation per step).

    Batch-last inputs, each expanded to B and contiguous: ``centroids`` (n, 2, B) mm, ``arms0``
    (n, 4, 2, B) mm, ``v0`` (H, 2, B) mm, ``l0`` (H, B) mm, ``ks`` (H, B) N/mm, ``kshl2`` = k_shear l0^2
    (H, B) N mm, ``kr`` (H, B) N mm/rad; ``hinges`` (H, 4) int64 rows (block a, corner p, block b, corner q).
    """
    torch.ops.metarobo.hinge_forces(q, centroids, arms0, hinges, v0, l0, ks, kshl2, kr, out)


def contact_torques(q: torch.Tensor, pairs: torch.Tensor, k: torch.Tensor, void1: torch.Tensor, void2: torch.Tensor,
                    cutoff: float, width: float, x_min: float, out: torch.Tensor) -> None:
    """Add the contact torques (N mm) of full DOFs ``q`` (B, n, 3) (mm, rad) to ``out`` (B, n, 3,
    contiguous): the angle barrier of :mod:`metarobo.effects.contact` with cutoff angle
    ``cutoff`` (rad), ``width`` = cutoff - minimum angle (rad) and linear continuation below
    ``x_min``. Batch-last inputs expanded to B and contiguous: ``k`` (H, B) N mm/rad, reference void
    angles ``void1``, ``void2`` (H, B) rad; ``pairs`` (H, 4) int64 hinge rows (a, p, b, q)."""
    torch.ops.metarobo.contact_torques(q, pairs, k, void1, void2, cutoff, width, x_min, out)


def batch_last(x: torch.Tensor, batch: int, *shape: int) -> torch.Tensor:
    """``x`` (1 or batch, *shape) broadcast to ``batch`` and laid out as (*shape, batch), contiguous."""
    return x.expand(batch, *shape).movedim(0, -1).contiguous()
