// In-plane gravity (metarobo/effects/gravity.py): the weight (n, 2, B) of every block, a constant force
// on its x, y rows; the reverse passes the force cotangent to the weight.
#pragma once

#include "world.h"

namespace metarobo_world {

template <typename T>
inline void World<T>::gravity_forces(T* Q) const {
  for (int64_t i = 0; i < n; ++i)
    for (int d = 0; d < 2; ++d) {
      const T* w = weight + (i * 2 + d) * B;
      T* o = Q + (i * 3 + d) * B;
#pragma omp simd
      for (int64_t b = 0; b < B; ++b) o[b] += w[b];
    }
}

template <typename T>
inline void World<T>::gravity_vjp(const T* ws, const uint8_t* seeded, T* g_weight) const {
  for (int64_t i = 0; i < n; ++i)
    for (int d = 0; d < 2; ++d)
      if (seeded[i * 3 + d])
        for (int64_t b = 0; b < B; ++b) g_weight[(i * 2 + d) * B + b] += ws[(i * 3 + d) * B + b];
}

}  // namespace metarobo_world
