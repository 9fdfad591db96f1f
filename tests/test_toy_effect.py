"""A new native effect is its header plus one registry entry, and the parity test picks it up.

The test copies ``metarobo/csrc`` to a temporary directory, adds a toy effect there - a linear spring of
every block to its reference position, E = 1/2 k |u|^2 (u: the block's x, y displacement), in its own
header ``toy_spring.h`` - plus its ``#include`` and its entry in the registry ``effects.h``, and builds
that copy (``METAROBO_CSRC``, its own cache key). In a fresh interpreter (the operators register once per
process) it registers the torch twin ``ToySpring`` in ``EFFECTS`` and runs ``tests/test_native_parity.py``
on it: forces, energy gradient, Hessian-vector products, trajectories and gradients, and the layout
checks (every C++ slot and effect has its torch declaration). Nothing else changes: no edit to
``layout.h``, ``verlet_adjoint.cpp`` or ``metarobo/native``. About a minute (one compile): ``slow``.
"""

import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

TOY_HEADER = r'''// A toy effect (tests/test_toy_effect.py): a linear spring of every block to its reference position,
// E = 1/2 k |u|^2 over the x, y rows, F = -k u; k (n, B) N/mm.
#pragma once

#include <cstdint>

#include "dual.h"
#include "effect.h"

#define METAROBO_TOY_SPRING_SLOTS(P, W, R, C) P(toy_k)

namespace metarobo_toy_spring {

template <typename S>
METAROBO_INLINE S force(S k, S u) {
  return -(k * u);
}

struct Effect : metarobo_effect::Base {
  static constexpr const char* name = "toy_spring";
  template <typename T>
  struct Data {
    bool on = false;
  };

  template <typename In, typename D>
  static void bind(In& in, D& d) {
    d.on = in.p.toy_k.numel() > 0;
    if (d.on) in.check(in.p.toy_k, "toy spring stiffness", {in.M.n, in.M.B});
  }

  template <typename M, typename D, typename T>
  static void forces(const M& m, const D& d, const T* q, const T*, const T*, T* Q) {
    if (!d.on) return;
    const int64_t B = m.B;
    for (int64_t i = 0; i < m.n; ++i)
      for (int c = 0; c < 2; ++c) {
        const T *k = m.prm.toy_k + i * B, *u = q + (i * 3 + c) * B;
        T* o = Q + (i * 3 + c) * B;
#pragma omp simd
        for (int64_t b = 0; b < B; ++b) o[b] += force(k[b], u[b]);
      }
  }

  // the law on duals, seeded once per input: dF/du^T w into gq, dF/dk^T w into the stiffness's cotangent
  template <typename M, typename D, typename T, typename G>
  static void forces_vjp(const M& m, const D& d, const T* q, const T*, const T*, const T* w, const G& gr) {
    if (!d.on) return;
    using DT = metarobo_dual::Dual<T>;
    const int64_t B = m.B;
    for (int64_t i = 0; i < m.n; ++i)
      for (int c = 0; c < 2; ++c) {
        const int64_t r = i * 3 + c;
        if (!m.seeded[r]) continue;
        for (int64_t b = 0; b < B; ++b) {
          const T k = m.prm.toy_k[i * B + b], u = q[r * B + b], wr = w[r * B + b];
          gr.gq[r * B + b] += wr * force(DT{k, T(0)}, DT{u, T(1)}).e;
          gr.p.toy_k[i * B + b] += wr * force(DT{k, T(1)}, DT{u, T(0)}).e;
        }
      }
  }
};

}  // namespace metarobo_toy_spring
'''

TOY_TORCH = r'''
from dataclasses import dataclass

import pytest

from metarobo.effects import EFFECTS
from metarobo.effects.base import Effect, Term, as_param


@dataclass
class ToySpring(Effect):
    """A linear spring of every block to its reference position: E = 1/2 k |u|^2 (k in N/mm)."""

    k: float = 0.8
    name = "toy_spring"

    def bind(self, system):
        return ToySpringTerm(self, system)


class ToySpringTerm(Term):
    name = "toy_spring"

    def __init__(self, effect, system):
        self.k = as_param(effect.k, system, system.n_blocks, "toy spring k (N/mm)").expand(-1, system.n_blocks)

    def force(self, kin, out):
        out[..., :2] -= self.k.unsqueeze(-1) * kin.q[..., :2]

    def energy(self, kin):
        return 0.5 * (self.k * (kin.q[..., :2] ** 2).sum(-1)).sum(-1)

    def native_params(self, system):
        return {"toy_k": self.k}


EFFECTS[ToySpring.name] = ToySpring  # the torch registry's one line (metarobo/effects/__init__.py)
import sys
sys.exit(pytest.main(["-v", "-p", "no:cacheprovider", "-o", "addopts=", sys.argv[1], "-k", "toy_spring or layout or cpp_effect or registered"]))
'''


@pytest.mark.slow
def test_a_toy_effect_is_its_header_plus_one_registry_entry(tmp_path):
    csrc = tmp_path / "csrc"
    shutil.copytree(ROOT / "metarobo" / "csrc", csrc)
    (csrc / "toy_spring.h").write_text(TOY_HEADER)
    registry = csrc / "effects.h"
    text = registry.read_text()
    entries = re.findall(r"^  E\(\w+, [\w:]+, X\)\n", text, re.M)  # the registry's last entry ends without a backslash
    assert len(entries) == 1 and '#include "system_slots.h"\n' in text, entries
    last = entries[0]
    text = text.replace('#include "system_slots.h"\n', '#include "system_slots.h"\n#include "toy_spring.h"\n')
    text = text.replace(last, last.rstrip("\n") + " \\\n  E(TOY_SPRING, metarobo_toy_spring::Effect, X)\n")
    registry.write_text(text)
    script = tmp_path / "run_parity.py"
    script.write_text(TOY_TORCH)
    env = {**os.environ, "METAROBO_CSRC": str(csrc), "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
    res = subprocess.run([sys.executable, str(script), str(ROOT / "tests" / "test_native_parity.py")], cwd=ROOT / "tests", env=env,
                         capture_output=True, text=True, timeout=900)
    out = res.stdout + res.stderr
    assert res.returncode == 0, out[-4000:]
    # the toy effect was covered (forces and energy gradient, its pair-kernel check, 1 and 40 steps) and the
    # layout checks ran, with the toy among the registered C++ effects
    for test in ("test_forces_and_energy_gradient[toy_spring]", "test_batched_pair_kernels_where_there_are_some[toy_spring]",
                 "test_hessian_vector_products_trajectories_and_gradients[toy_spring-1]",
                 "test_hessian_vector_products_trajectories_and_gradients[toy_spring-40]", "test_the_effects_fill_the_whole_cpp_layout",
                 "test_every_cpp_effect_has_its_torch_declarations", "test_the_cpp_effects_live_in_their_headers"):
        assert f"{test} PASSED" in out, (test, out[-3000:])
