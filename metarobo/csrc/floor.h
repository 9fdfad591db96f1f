// The penalty floor and its friction (metarobo/effects/floor.py), written once: the generalised force of
// one block corner (corner), templated on the scalar: plain numbers in the forward run, dual numbers in
// the reverse sweep (Effect::forces_vjp: one evaluation per input, metarobo_dual::vjp). Per corner at depth d
// below the floor (mm): the penalty normal force k (d^2 / (2 delta) up to delta, d - delta/2 beyond);
// with friction also the normal damping -cn min(d, delta)/delta v_y and the regularised Coulomb force
// -mu F_n v_x / sqrt(v_x^2 + vs^2), v the corner's velocity; the block gets (fx, fy, arm x f).
#pragma once

#include <cstdint>
#include <type_traits>

#include "dual.h"
#include "effect.h"

// slots: the stacked world slot floor (kRows, B) with rows stiffness k (N/mm per corner), height (mm), mu,
// normal damping c_n (N s/mm); constants: the smoothing depth delta (mm), the friction slip velocity
// squared (mm^2/s^2) and whether friction is on (0/1)
#define METAROBO_FLOOR_SLOTS(P, W, R, C) W(floor) R(FK, k) R(FH, height) R(FMU, mu) R(FCN, c_n) \
  C(DELTA, floor_delta) C(VS2, slip_vs2) C(FRICTION, friction)

namespace metarobo_floor {

METAROBO_ROWS(METAROBO_FLOOR_SLOTS)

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

// the depth d (mm) clamped to [0, delta]
template <typename S, typename T>
METAROBO_INLINE S ramp(const S& d, T delta) {
  using metarobo_dual::lift;
  return metarobo_dual::value(d) < T(0) ? lift<S>(T(0)) : (metarobo_dual::value(d) > delta ? lift<S>(delta) : d);
}

// the penalty law per unit stiffness at depth d (mm): d^2 / (2 delta) up to the smoothing depth delta
// (mm), d - delta/2 beyond, 0 above the surface (the force of block_contact.h's corners too)
template <typename S, typename T>
METAROBO_INLINE S penalty(const S& d, T delta, T inv_delta) {
  const S dq = ramp(d, delta);
  const S deep = metarobo_dual::value(d) > delta ? d - delta : metarobo_dual::lift<S>(T(0));
  return T(0.5) * dq * dq * inv_delta + deep;
}

template <typename S, typename T>
METAROBO_INLINE void corner(const S* x, T delta, T inv_delta, T vs2, bool friction, S* q) {
  using metarobo_dual::dsqrt;
  S ax, ay;
  const S d = depth(x, ax, ay);
  const S dq = ramp(d, delta);
  const S fn = x[K] * penalty(d, delta, inv_delta);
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

// the inputs of corner c of block i, design b (V: the block velocities (3n, B), fl: the floor (kRows, B))
template <typename T>
METAROBO_INLINE void inputs(int64_t B, const T* V, const T* fl, const T* q, const T* cs, const T* arms0, const T* centroids, int64_t i,
                            int c, int64_t b, T* x) {
  const T* v = V + i * 3 * B;
  x[UY] = q[(i * 3 + 1) * B + b];
  x[CH] = cs[i * 2 * B + b];
  x[SH] = cs[(i * 2 + 1) * B + b];
  x[VX] = v[b];
  x[VY] = v[B + b];
  x[W] = v[2 * B + b];
  x[RX] = arms0[((i * 4 + c) * 2) * B + b];
  x[RY] = arms0[((i * 4 + c) * 2 + 1) * B + b];
  x[CY] = centroids[(i * 2 + 1) * B + b];
  x[H] = fl[FH * B + b];
  x[K] = fl[FK * B + b];
  x[MU] = fl[FMU * B + b];
  x[CN] = fl[FCN * B + b];
}

// The effect (effect.h): the four corners of every block; the velocities are the world's (M.world.V,
// its reverse's cotangents M.world.g_V).
struct Effect : metarobo_effect::Base {
  static constexpr const char* name = "floor";
  template <typename T>
  struct Data {
    const T* floor = nullptr;
    T delta = T(1), vs2 = T(1);
    bool friction = false;
  };

  template <typename In, typename D>
  static void bind(In& in, D& d) {
    using T = decltype(d.delta);
    if (!in.w.floor.numel()) return;
    in.check(in.w.floor, "floor parameters", {int64_t(kRows), in.M.B});
    d.floor = in.w.floor.template data_ptr<T>();
    d.delta = T(in.c.floor_delta);
    d.vs2 = T(in.c.slip_vs2);
    d.friction = in.c.friction != 0;
  }
  template <typename D>
  static bool velocities(const D& d) { return d.floor && d.friction; }

  template <typename M, typename D, typename T>
  static void forces(const M& m, const D& d, const T* q, const T* cs, const T*, T* Q) {
    if (!d.floor) return;
    const int64_t B = m.B;
    const T dl = d.delta, inv_dl = T(1) / d.delta, v2 = d.vs2;
    const bool fr = d.friction;
    const T *V = m.world.V.data(), *fl = d.floor, *arms0 = m.prm.arms0, *centroids = m.prm.centroids;
    for (int64_t i = 0; i < m.n; ++i) {
      T *ox = Q + i * 3 * B, *oy = ox + B, *ot = ox + 2 * B;
      for (int c = 0; c < 4; ++c) {
#pragma omp simd
        for (int64_t b = 0; b < B; ++b) {
          T x[kIn], f[kOut];
          inputs(B, V, fl, q, cs, arms0, centroids, i, c, b, x);
          corner<T, T>(x, dl, inv_dl, v2, fr, f);
          ox[b] += f[QX];
          oy[b] += f[QY];
          ot[b] += f[QT];
        }
      }
    }
  }

  // ws: the seeds of the block rows' forces (used where seeded); the state cotangents into gq (uy and
  // theta rows), the velocity cotangents into the world's g_V
  template <typename M, typename D, typename T, typename G>
  static void forces_vjp(const M& m, const D& d, const T* q, const T* cs, const T*, const T* ws, const G& gr) {
    if (!d.floor) return;
    using DT = metarobo_dual::Dual<T>;
    const int64_t B = m.B;
    const T dl = d.delta, inv_dl = T(1) / d.delta, v2 = d.vs2;
    const bool fr = d.friction;
    const T *V = m.world.V.data(), *fl = d.floor, *arms0 = m.prm.arms0, *centroids = m.prm.centroids;
    T *gq = gr.gq, *g_V = m.world.g_V.data(), *g_arms0 = gr.p.arms0, *g_centroids = gr.p.centroids, *g_floor = gr.w.floor;
    // without friction the velocities, mu and cn do not enter
    bool active[kIn];
    for (int j = 0; j < kIn; ++j) active[j] = fr || !(j == VX || j == VY || j == W || j == MU || j == CN);
    auto law = [&](const DT* x, DT* y) { corner<DT, T>(x, dl, inv_dl, v2, fr, y); };
    for (int64_t i = 0; i < m.n; ++i) {
      const bool sx = m.seeded[i * 3], sy = m.seeded[i * 3 + 1], st = m.seeded[i * 3 + 2];
      for (int c = 0; c < 4; ++c) {
        for (int64_t b = 0; b < B; ++b) {
          T x[kIn], g[kIn], ax, ay;
          inputs(B, V, fl, q, cs, arms0, centroids, i, c, b, x);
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
};

}  // namespace metarobo_floor
