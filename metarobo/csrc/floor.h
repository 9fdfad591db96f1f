// The penalty floor and its friction (metarobo/effects/floor.py). The law of one corner is written once,
// templated on the scalar (corner_force): plain numbers in the forward run, dual numbers seeded per
// input in the reverse sweep (floor_vjp), which adds only the corner's kinematics (position, velocity,
// lever arm). Per corner at depth d below the floor (mm): the penalty normal force k (d^2 / (2 delta) up
// to delta, d - delta/2 beyond); with friction also the normal damping -cn min(d, delta)/delta v_y and the
// regularised Coulomb force -mu F_n v_x / sqrt(v_x^2 + vs^2).
#pragma once

#include "dual.h"
#include "world.h"

namespace metarobo_floor {

template <typename S>
struct CornerForce {
  S fx, fy;
};

// d: depth (mm), cvx, cvy: the corner's velocity (mm/s); k, mu, cn: the floor's parameters
template <typename S, typename T>
inline CornerForce<S> corner_force(S d, S cvx, S cvy, S k, S mu, S cn, T delta, T inv_delta, T vs2, bool friction) {
  using metarobo_dual::dsqrt;
  using metarobo_dual::value;
  const S dq = value(d) < T(0) ? S(T(0)) : (value(d) > delta ? S(delta) : d);
  const S deep = value(d) > delta ? d - delta : S(T(0));
  const S fn = k * (T(0.5) * dq * dq * inv_delta + deep);
  S fx = S(T(0)), fy = fn;
  if (friction) {
    fx = -(mu * fn * cvx / dsqrt(cvx * cvx + vs2));
    fy = fy - cn * (dq * inv_delta) * cvy;
  }
  return {fx, fy};
}

}  // namespace metarobo_floor

namespace metarobo_world {

template <typename T>
inline void World<T>::floor_forces(const T* q, const T* cs, const T* arms0, const T* centroids, T* Q) const {
  const T *k = floor + FK * B, *hgt = floor + FH * B, *mu = floor + FMU * B, *cn = floor + FCN * B;
  const T dl = delta, inv_dl = T(1) / delta, v2 = vs2;
  const bool fr = friction;
  for (int64_t i = 0; i < n; ++i) {
    const T *ch = cs + i * 2 * B, *sh = ch + B, *cy = centroids + (i * 2 + 1) * B, *uy = q + (i * 3 + 1) * B;
    const T *vx = V.data() + i * 3 * B, *vy = vx + B, *w = vx + 2 * B;
    T *ox = Q + i * 3 * B, *oy = ox + B, *ot = ox + 2 * B;
    for (int c = 0; c < 4; ++c) {
      const T *rx = arms0 + ((i * 4 + c) * 2) * B, *ry = rx + B;
#pragma omp simd
      for (int64_t b = 0; b < B; ++b) {
        const T co = ch[b] * ch[b] - sh[b] * sh[b], si = T(2) * ch[b] * sh[b];
        const T ax = co * rx[b] - si * ry[b], ay = si * rx[b] + co * ry[b];
        const T d = hgt[b] - (cy[b] + uy[b] + ay);
        const T cvx = fr ? vx[b] - w[b] * ay : T(0), cvy = fr ? vy[b] + w[b] * ax : T(0);
        const auto f = metarobo_floor::corner_force<T, T>(d, cvx, cvy, k[b], mu[b], cn[b], dl, inv_dl, v2, fr);
        ox[b] += f.fx;
        oy[b] += f.fy;
        ot[b] += ax * f.fy - ay * f.fx;
      }
    }
  }
}

template <typename T>
inline void World<T>::floor_vjp(const T* q, const T* cs, const T* arms0, const T* ws, const uint8_t* seeded, T* gq,
                                T* g_arms0, T* g_centroids, T* g_floor, const T* centroids) const {
  using D = metarobo_dual::Dual<T>;
  const T *k = floor + FK * B, *hgt = floor + FH * B, *mu = floor + FMU * B, *cn = floor + FCN * B;
  T *gk = g_floor + FK * B, *ghg = g_floor + FH * B, *gmu = g_floor + FMU * B, *gcn = g_floor + FCN * B;
  const T dl = delta, inv_dl = T(1) / delta, v2 = vs2;
  const bool fr = friction;
  for (int64_t i = 0; i < n; ++i) {
    const bool sx = seeded[i * 3], sy = seeded[i * 3 + 1], st = seeded[i * 3 + 2];
    const T *wx = ws + i * 3 * B, *wy = wx + B, *wt = wx + 2 * B;
    const T *ch = cs + i * 2 * B, *sh = ch + B, *cy = centroids + (i * 2 + 1) * B, *uy = q + (i * 3 + 1) * B;
    const T *vx = V.data() + i * 3 * B, *vy = vx + B, *w = vx + 2 * B;
    T *guy = gq + (i * 3 + 1) * B, *gth = gq + (i * 3 + 2) * B, *gcy = g_centroids + (i * 2 + 1) * B;
    T *gvx = g_V.data() + i * 3 * B, *gvy = gvx + B, *gw = gvx + 2 * B;
    for (int c = 0; c < 4; ++c) {
      const T *rx = arms0 + ((i * 4 + c) * 2) * B, *ry = rx + B;
      T *grx = g_arms0 + ((i * 4 + c) * 2) * B, *gry = grx + B;
      for (int64_t b = 0; b < B; ++b) {
        const T co = ch[b] * ch[b] - sh[b] * sh[b], si = T(2) * ch[b] * sh[b];
        const T ax = co * rx[b] - si * ry[b], ay = si * rx[b] + co * ry[b];
        const T d = hgt[b] - (cy[b] + uy[b] + ay);
        if (!(d > T(0))) continue;  // above the floor: no force, no cotangent
        const T cvx = fr ? vx[b] - w[b] * ay : T(0), cvy = fr ? vy[b] + w[b] * ax : T(0);
        const auto f = metarobo_floor::corner_force<T, T>(d, cvx, cvy, k[b], mu[b], cn[b], dl, inv_dl, v2, fr);
        const T Gx = sx ? wx[b] : T(0), Gy = sy ? wy[b] : T(0), Gt = st ? wt[b] : T(0);
        // Q += (fx, fy, ax fy - ay fx)
        const T g_fx = Gx - ay * Gt, g_fy = Gy + ax * Gt;
        T g_ax = Gt * f.fy, g_ay = -Gt * f.fx;
        // the law's cotangents: one dual evaluation per input (d, k; with friction also cvx, cvy, mu, cn)
        const int n_in = fr ? 6 : 2;
        T g_in[6] = {T(0), T(0), T(0), T(0), T(0), T(0)};
        for (int j = 0; j < n_in; ++j) {
          const auto fd = metarobo_floor::corner_force<D, T>(D(d, T(j == 0)), D(cvx, T(j == 2)), D(cvy, T(j == 3)),
                                                             D(k[b], T(j == 1)), D(mu[b], T(j == 4)), D(cn[b], T(j == 5)),
                                                             dl, inv_dl, v2, fr);
          g_in[j] = g_fx * fd.fx.e + g_fy * fd.fy.e;
        }
        const T g_d = g_in[0];
        gk[b] += g_in[1];
        if (fr) {
          const T g_cvx = g_in[2], g_cvy = g_in[3];
          gmu[b] += g_in[4];
          gcn[b] += g_in[5];
          // cvx = vx - w ay, cvy = vy + w ax
          gvx[b] += g_cvx;
          gvy[b] += g_cvy;
          gw[b] += -g_cvx * ay + g_cvy * ax;
          g_ay -= g_cvx * w[b];
          g_ax += g_cvy * w[b];
        }
        // d = h - (cy + uy + ay)
        ghg[b] += g_d;
        gcy[b] -= g_d;
        guy[b] -= g_d;
        g_ay -= g_d;
        grx[b] += co * g_ax + si * g_ay;
        gry[b] += -si * g_ax + co * g_ay;
        const T g_co = rx[b] * g_ax + ry[b] * g_ay, g_si = -ry[b] * g_ax + rx[b] * g_ay;
        gth[b] += -si * g_co + co * g_si;
      }
    }
  }
}

}  // namespace metarobo_world
