// The contact angle barrier (metarobo/effects/contact.py), written once: the energy gradient of one
// pair, templated on the state's scalar S (T: torques of the forward run and of the batched pair
// kernel; Dual<T>: the adjoint's Hessian-vector products). With d_theta = theta_a - theta_b the void
// angles are void1 + d_theta and void2 - d_theta; per angle with x = min((angle - c) / w, 0),
// xc = max(x, x_min): E = k w^2/4 (1/(xc+1) - 1/(xc-1) - 2) + B'(xc) w (x - xc) (linear below x_min),
// B' = dE/dangle = k w xc / (xc^2 - 1)^2, exactly 0 for an open void.
#pragma once

#include "dual.h"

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

}  // namespace metarobo_contact
