// Ground (absolute) viscous damping (metarobo/effects/ground_damping.py), written once: the force of one
// DOF, F = -c v, templated on the scalar; its reverse (force_vjp) evaluates the same law on dual numbers.
// The Verlet step applies it to the free rows with v = p_pred / m, the struts to their derived rows.
#pragma once

#include "dual.h"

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

}  // namespace metarobo_damping
