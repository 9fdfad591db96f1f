// Ground (absolute) viscous damping (metarobo/effects/ground_damping.py), written once: the force of one
// DOF, F = -c v, templated on the scalar; its reverse (force_vjp) evaluates the same law on dual numbers.
// The Verlet step applies it to the free rows with v = p_pred / m, the struts to their derived rows.
#pragma once

#include <algorithm>
#include <vector>

#include "dual.h"
#include "effect.h"

// slots: cz (nz, B), the damping of the integrated coordinates (0 on strut rows); strut_damping (S, 4, B),
// that of the strut-derived rows xa, ya, xb, yb (applied by the struts' reduction, strut.h)
#define METAROBO_GROUND_DAMPING_SLOTS(P, W, R, C) P(cz) W(strut_damping)

namespace metarobo_damping {

template <typename S>
METAROBO_INLINE S force(S c, S v) {
  return -(c * v);
}

// cotangents of c and v from the cotangent w of the force
template <typename T>
struct Vjp {
  T c, v;
};
template <typename T>
METAROBO_INLINE Vjp<T> force_vjp(T c, T v, T w) {
  using D = metarobo_dual::Dual<T>;
  return {w * force(D{c, T(1)}, D{v, T(0)}).e, w * force(D{c, T(0)}, D{v, T(1)}).e};
}

// body(o) for the offset o = r * B of every free row r of the model
template <typename M, typename F>
METAROBO_INLINE void free_rows(const M& m, F&& body) {
  for (int64_t r = 0; r < m.R; ++r)
    if (m.free_row[r]) body(r * m.B);
}

// The effect (effect.h): F -= cz p_pred / m on the free rows (cz scattered to the full layout, 0 off
// them); the strut-derived rows' damping is the struts' (it only binds it here).
struct Effect : metarobo_effect::Base {
  static constexpr const char* name = "ground_damping";
  template <typename T>
  struct Data {
    bool on = false, struts = false;
    std::vector<T> cz;              // (R, B)
    mutable std::vector<T> g_full;  // the adjoint's cz cotangents in the full layout, gathered at its end
  };

  template <typename In, typename D>
  static void bind(In& in, D& d) {
    using T = typename decltype(d.cz)::value_type;
    auto& M = in.M;
    d.on = in.p.cz.numel() > 0;
    d.cz.assign(M.R * M.B, T(0));
    if (d.on) {
      in.check(in.p.cz, "damping", {M.nz, M.B});
      M.scatter(in.p.cz.template data_ptr<T>(), d.cz.data());
    }
    auto& W = M.world;
    if (W.S && in.w.strut_damping.numel()) {
      in.check(in.w.strut_damping, "strut damping", {W.S, 4, M.B});
      W.sdamp = in.w.strut_damping.template data_ptr<T>();
      d.struts = true;
    }
  }
  template <typename D>
  static bool velocities(const D& d) { return d.struts; }

  template <typename M, typename D, typename T>
  static void forces(const M& m, const D& d, const T*, const T*, const T* pp, T* Q) {
    if (!d.on) return;
    const int64_t B = m.B;
    const T *inv_m = m.inv_m.data(), *cz = d.cz.data();
    free_rows(m, [&](int64_t o) {
#pragma omp simd
      for (int64_t b = 0; b < B; ++b) Q[o + b] += force(cz[o + b], pp[o + b] * inv_m[o + b]);
    });
  }

  // dissipated power sum cz (p_pred / m)^2 over the free rows
  template <typename M, typename D, typename T>
  static void power(const M& m, const D& d, const T*, const T*, const T* pp, T* pd) {
    if (!d.on) return;
    const int64_t B = m.B;
    const T *inv_m = m.inv_m.data(), *cz = d.cz.data();
    free_rows(m, [&](int64_t o) {
      for (int64_t b = 0; b < B; ++b) {
        const T v = pp[o + b] * inv_m[o + b];
        pd[b] -= force(cz[o + b], v) * v;
      }
    });
  }

  template <typename M, typename D, typename G>
  static void begin_adjoint(const M& m, const D& d, G& gr) {
    if (!d.on) return;
    d.g_full.assign(m.R * m.B, typename decltype(d.g_full)::value_type(0));
    gr.p.cz = d.g_full.data();
  }
  template <typename M, typename D, typename G>
  static void end_adjoint(const M& m, const D& d, const G& out) {
    if (d.on) m.gather(d.g_full.data(), out.p.cz);
  }

  template <typename M, typename D, typename T, typename G>
  static void forces_vjp(const M& m, const D& d, const T*, const T*, const T* pp, const T* w, const G& gr) {
    if (!d.on) return;
    const int64_t B = m.B;
    const T *inv_m = m.inv_m.data(), *cz = d.cz.data();
    free_rows(m, [&](int64_t o) {
      for (int64_t b = 0; b < B; ++b) {
        const T v = pp[o + b] * inv_m[o + b];  // v = p_pred / m
        const auto g = force_vjp(cz[o + b], v, w[o + b]);
        gr.gpp[o + b] += g.v * inv_m[o + b];
        gr.p.cz[o + b] += g.c;  // full-layout scratch, gathered at the end
        gr.p.m[o + b] -= g.v * v * inv_m[o + b];
      }
    });
  }

  // F = -c v = -(c / m) p: the rate D = -force(c, 1 / m) on the free rows
  template <typename M, typename D, typename T>
  static void linear_rate(const M& m, const D& d, T* rate) {
    if (!d.on) return;
    const int64_t B = m.B;
    const T *inv_m = m.inv_m.data(), *cz = d.cz.data();
    free_rows(m, [&](int64_t o) {
      for (int64_t b = 0; b < B; ++b) rate[o + b] -= force(cz[o + b], inv_m[o + b]);
    });
  }
  template <typename M, typename D, typename T, typename G>
  static void linear_rate_vjp(const M& m, const D& d, const T* g_rate, const G& gr) {
    if (!d.on) return;
    const int64_t B = m.B;
    const T *inv_m = m.inv_m.data(), *cz = d.cz.data();
    free_rows(m, [&](int64_t o) {
      for (int64_t b = 0; b < B; ++b) {
        const auto g = force_vjp(cz[o + b], inv_m[o + b], -g_rate[o + b]);
        gr.p.cz[o + b] += g.c;
        gr.p.m[o + b] -= g.v * inv_m[o + b] * inv_m[o + b];  // d(1/m)/dm = -1/m^2
      }
    });
  }
};

}  // namespace metarobo_damping
