// The forward run's and the adjoint's world: the state the struts (strut.h) keep and the block
// velocities the velocity-dependent forces read (floor friction, damped strut rows, relative damping), batch-last
// (..., B) like verlet_adjoint.cpp: the block velocities, the reverse sweep's velocity cotangents, and
// the struts' members (defined in strut.h, which includes this header after its row enum).
#pragma once

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <vector>

#include "vector_math.h"

namespace metarobo_world {

// per-step strut signal values (steps, S, 3, B): s(t + h), sd(t + h) (mm, mm/s), s(t + h/2) (mm)
enum StrutSignal { S_END, SD_END, S_MID };

template <typename T>
struct World {
  int64_t n = 0, B = 0, S = 0;
  const int64_t* sidx = nullptr;  // (S, 4): block a, block b, pinned (0/1), first state row
  const T* sdamp = nullptr;       // (S, 4, B): ground damping of the derived rows xa, ya, xb, yb
  const T* sprm = nullptr;        // (S, kRows, B)
  const T* sig = nullptr;         // (steps, S, 3, B) strut signals
  bool on = false, velocities = false;  // on: a world was passed (struts, gravity or floor)
  mutable std::vector<T> V;           // block velocities (3n, B)
  mutable std::vector<T> last_F, Vk;  // the derived rows' forces (before their damping) and velocities of the last evaluation (S, 4, B)
  // the reverse sweep's per-step cotangents of psi from the reduction (S, B) and of the block velocities
  // the world's forces read (3n, B)
  mutable std::vector<T> g_e, g_V;

  bool any() const { return on; }
  const T* prm(int64_t k, int i) const { return sprm + (k * metarobo_strut::kRows + i) * B; }

  // ---------------------------------------------------------------- struts (strut.h)
  void drift(const T* ph, const T* sig, T h, T* q) const;
  void place(const T* sig, const T* pp, T* q) const;
  void strut_forces(const T* q, const T* sig, T* Q) const;
  void derived_velocities(T* out) const;
  void reduce_vjp(const T* q, const T* sig, const T* F, const T* Vd, const T* w, T* ws, T* gprm, T* gdamp, T* gsig) const;
  void place_vjp(const T* q, const T* pp, const T* sig, T* gq, T* gpp, T* gprm, T* gsig) const;
  void drift_vjp(const T* ph, const T* sig, T h, const T* gz, T* gp, T* gf, T* gprm, T* gsig, T* gh) const;

  // the free rows' velocities p_pred / m into V (before place(), which writes the strut rows)
  void free_velocities(const T* pp, const T* inv_m, const int64_t* free_idx, int64_t nz) const {
    for (int64_t i = 0; i < nz; ++i) {
      const int64_t r = free_idx[i];
      if (r >= 3 * n) continue;
      const T *src = pp + r * B, *im = inv_m + r * B;
      T* dst = V.data() + r * B;
#pragma omp simd
      for (int64_t b = 0; b < B; ++b) dst[b] = src[b] * im[b];
    }
  }

  // the driven rows' prescribed velocities pv (np, B; mm/s, rad/s, at the step's end) into V (nothing
  // without them: pv null)
  void driven_velocities(const T* pv, const int64_t* p_idx, int64_t np) const {
    if (!pv) return;
    for (int64_t j = 0; j < np; ++j)
      if (p_idx[j] < 3 * n) std::copy(pv + j * B, pv + (j + 1) * B, V.begin() + p_idx[j] * B);
  }

  // Start of a step's reverse: zero the velocity cotangents and rebuild the step's block velocities V
  // (free rows from p_pred, driven rows from their prescribed velocities pv (np, B) where given,
  // strut-derived rows from their recording Vd (S, 4, B)).
  void begin_vjp(const T* pp, const T* inv_m, const int64_t* free_idx, int64_t nz, const T* pv, const int64_t* p_idx, int64_t np,
                 const T* Vd) const {
    std::fill(g_V.begin(), g_V.end(), T(0));
    if (!velocities) return;
    std::fill(V.begin(), V.end(), T(0));
    free_velocities(pp, inv_m, free_idx, nz);
    driven_velocities(pv, p_idx, np);
    for (int64_t k = 0; k < S; ++k) {
      const int64_t a = sidx[4 * k], bb = sidx[4 * k + 1];
      for (int d = 0; d < 2; ++d) {
        std::copy(Vd + (k * 4 + d) * B, Vd + (k * 4 + d + 1) * B, V.begin() + (a * 3 + d) * B);
        std::copy(Vd + (k * 4 + 2 + d) * B, Vd + (k * 4 + 3 + d) * B, V.begin() + (bb * 3 + d) * B);
      }
    }
  }

  // The driven rows' velocity cotangents g_V into those of their prescribed velocities gpv (np, B).
  void driven_velocity_vjp(const int64_t* p_idx, int64_t np, T* gpv) const {
    for (int64_t j = 0; j < np; ++j)
      if (p_idx[j] < 3 * n)
        for (int64_t b = 0; b < B; ++b) gpv[j * B + b] += g_V[p_idx[j] * B + b];
  }

  // The free rows' velocity cotangents g_V (v = p_pred / m) into gpp and the mass cotangents gm (full layout).
  void velocity_vjp(const T* pp, const T* inv_m, const int64_t* free_idx, int64_t nz, T* gpp, T* gm) const {
    for (int64_t i = 0; i < nz; ++i) {
      const int64_t r = free_idx[i];
      if (r >= 3 * n) continue;
      for (int64_t b = 0; b < B; ++b) {
        const int64_t o = r * B + b;
        const T g = g_V[o];
        gpp[o] += g * inv_m[o];
        gm[o] -= g * pp[o] * inv_m[o] * inv_m[o];
      }
    }
  }
};

}  // namespace metarobo_world
