// The contact angle barrier (metarobo/effects/contact.py), written once: the energy gradient of one
// pair, templated on the state's scalar S (T: torques of the forward run and of the batched pair
// kernel; Dual<T>: the adjoint's Hessian-vector products). With d_theta = theta_a - theta_b the void
// angles are void1 + d_theta and void2 - d_theta; per angle with x = min((angle - c) / w, 0),
// xc = max(x, x_min): E = k w^2/4 (1/(xc+1) - 1/(xc-1) - 2) + B'(xc) w (x - xc) (linear below x_min),
// B' = dE/dangle = k w xc / (xc^2 - 1)^2, exactly 0 for an open void.
#pragma once

#include "dual.h"
#include "effect.h"

// slots: k ck, reference void angles void1, void2 (H, B); constants: cutoff, width = cutoff - minimum, x_min
// (rad, rad, 1)
#define METAROBO_CONTACT_SLOTS(P, W, R, C) P(ck) P(void1) P(void2) C(CUTOFF, cutoff) C(WIDTH, width) C(X_MIN, x_min)

namespace metarobo_contact {

template <typename S>
struct ContactGrad {
  S dth;           // dE/dtheta_a = -dE/dtheta_b (N mm)
  S void1, void2;  // dE/d(reference void angles)
  S k;             // dE/dk
};

// k (N mm/rad), cutoff c and width w = c - minimum angle (rad), inv_width = 1 / w, x_min (-1 + delta)
template <typename S, typename T>
METAROBO_INLINE ContactGrad<S> contact_grad(S dth, T void1, T void2, T k, T c, T width, T inv_width, T x_min) {
  using metarobo_dual::value;
  const S r1 = (void1 + dth - c) * inv_width, r2 = (void2 - dth - c) * inv_width;
  const S o1 = value(r1) < T(0) ? r1 : metarobo_dual::lift<S>(T(0)), o2 = value(r2) < T(0) ? r2 : metarobo_dual::lift<S>(T(0));  // x
  const S x1 = value(o1) > x_min ? o1 : metarobo_dual::lift<S>(x_min), x2 = value(o2) > x_min ? o2 : metarobo_dual::lift<S>(x_min);  // xc
  const S u1 = x1 * x1 - T(1), u2 = x2 * x2 - T(1);
  const S s1 = u1 * u1, s2 = u2 * u2;
  ContactGrad<S> g;
  g.dth = k * width * (x1 * s2 - x2 * s1) / (s1 * s2);  // one division for both angles
  g.void1 = k * width * x1 / s1;
  g.void2 = k * width * x2 / s2;
  const S e1 = T(0.25) * width * width * (T(1) / (x1 + T(1)) - T(1) / (x1 - T(1)) - T(2)) + width * width * x1 / s1 * (o1 - x1);
  const S e2 = T(0.25) * width * width * (T(1) / (x2 + T(1)) - T(1) / (x2 - T(1)) - T(2)) + width * width * x2 / s2 * (o2 - x2);
  g.k = e1 + e2;
  return g;
}

// Whether both voids of a pair are open (x >= 0 for both angles): the pair's energy and all its
// derivatives are then exactly 0, and a reverse sweep may skip it.
template <typename T>
inline bool both_open(T dth, T void1, T void2, T c) {
  return void1 + dth - c >= T(0) && void2 - dth - c >= T(0);
}

// The effect (effect.h): one pair per hinge (the hinge index's blocks a, b); absent without ck.
struct Effect : metarobo_effect::Base {
  static constexpr const char* name = "contact";
  template <typename T>
  struct Data {
    bool on = false;
    T cutoff = T(0), width = T(1), x_min = T(0);
  };

  template <typename In, typename D>
  static void bind(In& in, D& d) {
    using T = decltype(d.cutoff);
    const auto& M = in.M;
    d.on = in.p.ck.numel() > 0;
    if (!d.on) return;
    for (const auto* t : {&in.p.ck, &in.p.void1, &in.p.void2}) in.check(*t, "contact parameters", {M.H, M.B});
    d.cutoff = T(in.c.cutoff);
    d.width = T(in.c.width);
    d.x_min = T(in.c.x_min);
  }

  template <typename M, typename D, typename T>
  static void forces(const M& m, const D& d, const T* q, const T*, const T*, T* Q) {
    if (!d.on) return;
    const int64_t B = m.B;
    const T c = d.cutoff, width = d.width, inv_w = T(1) / width, xm = d.x_min;
    for (int64_t h = 0; h < m.H; ++h) {
      const int64_t a = m.hinges[h * 4], bb = m.hinges[h * 4 + 2];
      const T* tha = q + (a * 3 + 2) * B;
      const T* thb = q + (bb * 3 + 2) * B;
      const T *k = m.prm.ck + h * B, *r1 = m.prm.void1 + h * B, *r2 = m.prm.void2 + h * B;
      T* ta = Q + (a * 3 + 2) * B;
      T* tb = Q + (bb * 3 + 2) * B;
#pragma omp simd
      for (int64_t b = 0; b < B; ++b) {
        const T dd = contact_grad<T, T>(tha[b] - thb[b], r1[b], r2[b], k[b], c, width, inv_w, xm).dth;  // dE/dtheta_a
        ta[b] -= dd;
        tb[b] += dd;
      }
    }
  }

  // Q_a -= dE/dtheta_a, Q_b += it: the energy gradient on duals along d_theta's tangent w_a - w_b
  template <typename M, typename D, typename T, typename G>
  static void forces_vjp(const M& m, const D& d, const T* q, const T*, const T*, const T* w, const G& gr) {
    if (!d.on) return;
    using DT = metarobo_dual::Dual<T>;
    const int64_t B = m.B;
    const auto& P = m.prm;
    const T c = d.cutoff, width = d.width, inv_w = T(1) / width, xm = d.x_min;
    auto seed = [&](int64_t row, int64_t b) { return m.seeded[row] ? w[row * B + b] : T(0); };
    for (int64_t h = 0; h < m.H; ++h) {
      const int64_t a = m.hinges[h * 4], bb = m.hinges[h * 4 + 2];
      const T* tha = q + (a * 3 + 2) * B;
      const T* thb = q + (bb * 3 + 2) * B;
      T* ga = gr.gq + (a * 3 + 2) * B;
      T* gb = gr.gq + (bb * 3 + 2) * B;
      const int64_t hB = h * B;
      for (int64_t b = 0; b < B; ++b) {
        if (both_open(tha[b] - thb[b], P.void1[hB + b], P.void2[hB + b], c)) continue;  // no cotangent
        const DT dth{tha[b] - thb[b], seed(a * 3 + 2, b) - seed(bb * 3 + 2, b)};
        const auto g = contact_grad<DT, T>(dth, P.void1[hB + b], P.void2[hB + b], P.ck[hB + b], c, width, inv_w, xm);
        ga[b] -= g.dth.e;
        gb[b] += g.dth.e;
        gr.p.void1[hB + b] -= g.void1.e;
        gr.p.void2[hB + b] -= g.void2.e;
        gr.p.ck[hB + b] -= g.k.e;
      }
    }
  }
};

}  // namespace metarobo_contact
