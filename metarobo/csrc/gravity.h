// In-plane gravity (metarobo/effects/gravity.py): the weight (n, 2, B) of every block, a constant force
// on its x, y rows; the reverse passes the force cotangent to the weight.
#pragma once

#include <cstdint>
#include <type_traits>

#include "effect.h"

// slots: the weight gravity (n, 2, B) N, a world tensor
#define METAROBO_GRAVITY_SLOTS(P, W, R, C) W(gravity)

namespace metarobo_gravity {

struct Effect : metarobo_effect::Base {
  static constexpr const char* name = "gravity";
  template <typename T>
  struct Data {
    const T* weight = nullptr;
  };

  template <typename In, typename D>
  static void bind(In& in, D& d) {
    using T = std::remove_const_t<std::remove_pointer_t<decltype(d.weight)>>;
    if (!in.w.gravity.numel()) return;
    in.check(in.w.gravity, "gravity weight", {in.M.n, 2, in.M.B});
    d.weight = in.w.gravity.template data_ptr<T>();
  }

  template <typename M, typename D, typename T>
  static void forces(const M& m, const D& d, const T*, const T*, const T*, T* Q) {
    if (!d.weight) return;
    const int64_t B = m.B;
    for (int64_t i = 0; i < m.n; ++i)
      for (int d2 = 0; d2 < 2; ++d2) {
        const T* w = d.weight + (i * 2 + d2) * B;
        T* o = Q + (i * 3 + d2) * B;
#pragma omp simd
        for (int64_t b = 0; b < B; ++b) o[b] += w[b];
      }
  }

  template <typename M, typename D, typename T, typename G>
  static void forces_vjp(const M& m, const D& d, const T*, const T*, const T*, const T* ws, const G& gr) {
    if (!d.weight || !gr.w.gravity) return;
    const int64_t B = m.B;
    for (int64_t i = 0; i < m.n; ++i)
      for (int d2 = 0; d2 < 2; ++d2)
        if (m.seeded[i * 3 + d2])
          for (int64_t b = 0; b < B; ++b) gr.w.gravity[(i * 2 + d2) * B + b] += ws[(i * 3 + d2) * B + b];
  }
};

}  // namespace metarobo_gravity
