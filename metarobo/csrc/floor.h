// The penalty floor and its friction (metarobo/effects/floor.py), written once: the generalised force of
// one block corner (corner), templated on the scalar: plain numbers in the forward run, dual numbers in
// the reverse sweep (floor_vjp: one evaluation per input, metarobo_dual::vjp). Per corner at depth d
// below the floor (mm): the penalty normal force k (d^2 / (2 delta) up to delta, d - delta/2 beyond);
// with friction also the normal damping -cn min(d, delta)/delta v_y and the regularised Coulomb force
// -mu F_n v_x / sqrt(v_x^2 + vs^2), v the corner's velocity; the block gets (fx, fy, arm x f).
#pragma once

#include "dual.h"
#include "world.h"

namespace metarobo_floor {

// one corner's inputs: the block's uy (mm), half angles cos, sin (theta/2), velocity vx, vy (mm/s), w
// (rad/s); the corner's reference arm rx, ry (mm); the block's reference centroid y (mm); the floor's
// height (mm), stiffness k (N/mm), mu and normal damping cn (N s/mm)
enum In { UY, CH, SH, VX, VY, W, RX, RY, CY, H, K, MU, CN, kIn };
// its outputs: the block's generalised force (N, N, N mm)
enum Out { QX, QY, QT, kOut };

template <typename S>
METAROBO_INLINE S depth(const S* x, S& ax, S& ay) {
  const S co = x[CH] * x[CH] - x[SH] * x[SH], si = (x[CH] + x[CH]) * x[SH];
  ax = co * x[RX] - si * x[RY];
  ay = si * x[RX] + co * x[RY];
  return x[H] - (x[CY] + x[UY] + ay);
}

template <typename S, typename T>
METAROBO_INLINE void corner(const S* x, T delta, T inv_delta, T vs2, bool friction, S* q) {
  using metarobo_dual::dsqrt;
  using metarobo_dual::value;
  S ax, ay;
  const S d = depth(x, ax, ay);
  const S dq = value(d) < T(0) ? metarobo_dual::lift<S>(T(0)) : (value(d) > delta ? metarobo_dual::lift<S>(delta) : d);
  const S deep = value(d) > delta ? d - delta : metarobo_dual::lift<S>(T(0));
  const S fn = x[K] * (T(0.5) * dq * dq * inv_delta + deep);
  S fx = metarobo_dual::lift<S>(T(0)), fy = fn;
  if (friction) {
    const S cvx = x[VX] - x[W] * ay, cvy = x[VY] + x[W] * ax;
    fx = -(x[MU] * fn * cvx / dsqrt(cvx * cvx + vs2));
    fy = fy - x[CN] * (dq * inv_delta) * cvy;
  }
  q[QX] = fx;
  q[QY] = fy;
  q[QT] = ax * fy - ay * fx;
}

}  // namespace metarobo_floor

namespace metarobo_world {

// the inputs of corner c of block i, design b
template <typename T>
METAROBO_INLINE void floor_inputs(const World<T>& wd, const T* q, const T* cs, const T* arms0, const T* centroids, int64_t i, int c, int64_t b,
                         T* x) {
  using namespace metarobo_floor;
  const int64_t B = wd.B;
  const T* v = wd.V.data() + i * 3 * B;
  x[UY] = q[(i * 3 + 1) * B + b];
  x[CH] = cs[i * 2 * B + b];
  x[SH] = cs[(i * 2 + 1) * B + b];
  x[VX] = v[b];
  x[VY] = v[B + b];
  x[W] = v[2 * B + b];
  x[RX] = arms0[((i * 4 + c) * 2) * B + b];
  x[RY] = arms0[((i * 4 + c) * 2 + 1) * B + b];
  x[CY] = centroids[(i * 2 + 1) * B + b];
  x[H] = wd.floor[FH * B + b];
  x[K] = wd.floor[FK * B + b];
  x[MU] = wd.floor[FMU * B + b];
  x[CN] = wd.floor[FCN * B + b];
}

template <typename T>
inline void World<T>::floor_forces(const T* q, const T* cs, const T* arms0, const T* centroids, T* Q) const {
  const T dl = delta, inv_dl = T(1) / delta, v2 = vs2;
  const bool fr = friction;
  for (int64_t i = 0; i < n; ++i) {
    T *ox = Q + i * 3 * B, *oy = ox + B, *ot = ox + 2 * B;
    for (int c = 0; c < 4; ++c) {
#pragma omp simd
      for (int64_t b = 0; b < B; ++b) {
        T x[metarobo_floor::kIn], f[metarobo_floor::kOut];
        floor_inputs(*this, q, cs, arms0, centroids, i, c, b, x);
        metarobo_floor::corner<T, T>(x, dl, inv_dl, v2, fr, f);
        ox[b] += f[metarobo_floor::QX];
        oy[b] += f[metarobo_floor::QY];
        ot[b] += f[metarobo_floor::QT];
      }
    }
  }
}

template <typename T>
inline void World<T>::floor_vjp(const T* q, const T* cs, const T* arms0, const T* ws, const uint8_t* seeded, T* gq,
                                T* g_arms0, T* g_centroids, T* g_floor, const T* centroids) const {
  using namespace metarobo_floor;
  using D = metarobo_dual::Dual<T>;
  const T dl = delta, inv_dl = T(1) / delta, v2 = vs2;
  const bool fr = friction;
  // without friction the velocities, mu and cn do not enter
  bool active[kIn];
  for (int j = 0; j < kIn; ++j) active[j] = fr || !(j == VX || j == VY || j == W || j == MU || j == CN);
  auto law = [&](const D* x, D* y) { corner<D, T>(x, dl, inv_dl, v2, fr, y); };
  for (int64_t i = 0; i < n; ++i) {
    const bool sx = seeded[i * 3], sy = seeded[i * 3 + 1], st = seeded[i * 3 + 2];
    for (int c = 0; c < 4; ++c) {
      for (int64_t b = 0; b < B; ++b) {
        T x[kIn], g[kIn], ax, ay;
        floor_inputs(*this, q, cs, arms0, centroids, i, c, b, x);
        if (!(depth(x, ax, ay) > T(0))) continue;  // above the floor: no force, no cotangent
        const T w[kOut] = {sx ? ws[i * 3 * B + b] : T(0), sy ? ws[(i * 3 + 1) * B + b] : T(0), st ? ws[(i * 3 + 2) * B + b] : T(0)};
        metarobo_dual::vjp<kIn, kOut>(law, x, w, active, g);
        gq[(i * 3 + 1) * B + b] += g[UY];
        gq[(i * 3 + 2) * B + b] += T(0.5) * (x[CH] * g[SH] - x[SH] * g[CH]);  // d(ch, sh)/dtheta = (-sh, ch) / 2
        g_V[i * 3 * B + b] += g[VX];
        g_V[(i * 3 + 1) * B + b] += g[VY];
        g_V[(i * 3 + 2) * B + b] += g[W];
        g_arms0[((i * 4 + c) * 2) * B + b] += g[RX];
        g_arms0[((i * 4 + c) * 2 + 1) * B + b] += g[RY];
        g_centroids[(i * 2 + 1) * B + b] += g[CY];
        g_floor[FH * B + b] += g[H];
        g_floor[FK * B + b] += g[K];
        g_floor[FMU * B + b] += g[MU];
        g_floor[FCN * B + b] += g[CN];
      }
    }
  }
}

}  // namespace metarobo_world
