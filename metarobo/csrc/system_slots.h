// The system's own slots (metarobo/native/layout.py's _system_params): reference centroids (n, 2, B) and
// arms (n, 4, 2, B), the masses of the integrated coordinates m (nz, B). Not an effect: no forces; its
// bind checks the shapes and sets the per-row inverse masses the step integrates with.
#pragma once

#include <type_traits>
#include <vector>

#include "effect.h"

#define METAROBO_SYSTEM_SLOTS(P, W, R, C) P(centroids) P(arms0) P(m)

namespace metarobo_system {

struct Effect : metarobo_effect::Base {
  static constexpr const char* name = "system";
  template <typename In, typename D>
  static void bind(In& in, D&) {
    auto& M = in.M;
    using T = typename std::decay_t<decltype(M.inv_m)>::value_type;
    in.check(in.p.centroids, "centroids", {M.n, 2, M.B});
    in.check(in.p.arms0, "arms0", {M.n, 4, 2, M.B});
    in.check(in.p.m, "masses", {M.nz, M.B});
    M.inv_m.assign(M.R * M.B, T(0));
    const T* m = in.p.m.template data_ptr<T>();
    std::vector<T> inv(M.nz * M.B);
    for (int64_t k = 0; k < M.nz * M.B; ++k) inv[k] = T(1) / m[k];
    M.scatter(inv.data(), M.inv_m.data());
  }
};

}  // namespace metarobo_system
