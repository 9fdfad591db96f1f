"""Build and load the native CPU library (``metarobo/csrc``): the batched pair kernels
(:mod:`metarobo.native.pair`), the Verlet run and its discrete adjoint (:mod:`metarobo.native.verlet`)
and the parameter layout they share (:mod:`metarobo.native.layout`).

The library is compiled once per machine and torch build with the system's C++ compiler (``$CXX``,
else ``c++``; about 25 s) into ``$XDG_CACHE_HOME/metarobo/kernels``, keyed by a hash of every source
and header, and registered as torch operators (``metarobo::hinge_forces``, ``metarobo::contact_torques``,
``metarobo::verlet_run``, ``metarobo::verlet_adjoint``, ``metarobo::layout``). Loading checks the C++
layout against what the Python side relies on (:func:`metarobo.native.layout.check`). Where there is
no compiler or no libmvec (glibc's vector math library), the torch backend runs and a warning says
why, once; :func:`failure` gives the reason.

``METAROBO_FUSED=0`` in the environment (or :func:`set_enabled`) turns the native backend off.
``METAROBO_CSRC=<dir>`` builds from another copy of ``csrc`` (cached under its own hash), as the toy-effect
test does (tests/test_toy_effect.py) to check that a new effect needs only its header and a registry line.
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

__all__ = ["MIN_BATCH", "available", "eligible", "enabled", "enabled_and_available", "failure", "set_enabled"]

#: smallest batch for which the kernels are used. Bench scene, compiled forward, one thread
#: (docs/performance.md): from 4 designs clearly faster (0.16 vs 0.54 s at 4, 0.29 vs 0.77 s at 8,
#: 0.42 vs 1.34 s at 16), at 2 no slower; at 1 inconclusive on this VM, so single runs keep the
#: torch path that their gradients use
MIN_BATCH = 2

_CSRC = Path(os.environ.get("METAROBO_CSRC") or Path(__file__).resolve().parents[1] / "csrc")
#: the native library: the pair kernels and the Verlet runs with their adjoint; every header in csrc/
#: (one per effect, the layout, dual numbers) enters the cache key
_SOURCES = [_CSRC / name for name in ("pair_forces.cpp", "verlet_adjoint.cpp")]
_HEADERS = sorted(_CSRC.glob("*.h"))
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
            from metarobo.native import layout

            layout.check()
            _loaded = True
        except (RuntimeError, OSError) as exc:
            _failure = str(exc)
            warnings.warn(f"metarobo: the native library is unavailable, runs use the torch backend ({_failure})",
                          RuntimeWarning, stacklevel=2)
    return _loaded


def failure() -> str | None:
    """Why the library could not build or load (None: it did, or was not tried yet)."""
    return _failure


def enabled() -> bool:
    """Whether the native backend is allowed (:func:`set_enabled`, ``METAROBO_FUSED``)."""
    return _enabled


def enabled_and_available() -> bool:
    """Whether the native kernels are allowed (:func:`set_enabled`, ``METAROBO_FUSED``) and built."""
    return _enabled and available()


def _no_result(*args) -> None:
    """Fake (meta) implementation of the in-place operators for torch.compile's tracing (no output)."""


def eligible(device: torch.device, dtype: torch.dtype, batch: int) -> bool:
    """Whether a system of this device, dtype and batch size should use the kernels (builds them
    on the first eligible call)."""
    return device.type == "cpu" and dtype in (torch.float32, torch.float64) and batch >= MIN_BATCH and enabled_and_available()
