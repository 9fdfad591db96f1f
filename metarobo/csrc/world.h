// The forward run's world effects (metarobo::verlet_run only; the adjoint has none of them):
// struts (body-mounted actuators), in-plane gravity, the penalty floor and its friction. Same model as
// metarobo/dofs.py (struts) and metarobo/effects/{gravity,floor}.py, batch-last (..., B) like
// verlet_adjoint.cpp.
//
// Struts. Per strut the integrated coordinates are the angle psi and, unless the midpoint is pinned, the
// centre displacement c (cx, cy); they are extra state rows after the 3n block rows. The x, y rows of its
// two blocks a, b are derived each step:
//   L = L0 + s(t), e = R(psi) e0, ua = c0 + c - wa L e - xa, ub = c0 + c + wb L e - xb, c0 = wa xa + wb xb,
// and their velocities cd -/+ w (Ld e + L psid ep), ep = (-e_y, e_x). The generalised forces are
// Q_c = fa + fb and Q_psi = L ep . (wb fb - wa fa). The psi coordinate's mass mr L^2 varies with time:
// the drift divides by it at t + h/2, velocities at t + h.
#pragma once

#include <cmath>
#include <cstdint>
#include <vector>

#include "vector_math.h"

namespace metarobo_world {

// per-strut float parameters (S, kStrutParams, B)
enum StrutParam { WA, WB, L0, E0X, E0Y, XAX, XAY, XBX, XBY, MR, MT, kStrutParams };
// per-step strut signal values (steps, S, 3, B): s(t + h), sd(t + h) (mm, mm/s), s(t + h/2) (mm)
enum StrutSignal { S_END, SD_END, S_MID };
// floor parameters (4, B): stiffness (N/mm per corner), height (mm), mu, normal damping (N s/mm per corner)
enum FloorParam { FK, FH, FMU, FCN };

template <typename T>
struct World {
  int64_t n = 0, B = 0, S = 0;
  const int64_t* sidx = nullptr;  // (S, 4): block a, block b, pinned (0/1), first state row
  const T* sprm = nullptr;        // (S, kStrutParams, B)
  const T* sdamp = nullptr;       // (S, 4, B): ground damping of the derived rows xa, ya, xb, yb
  const T* weight = nullptr;      // (n, 2, B) gravity force (N) or null
  const T* floor = nullptr;       // (4, B) or null
  bool friction = false, velocities = false;
  T delta = T(1), vs2 = T(1);
  mutable std::vector<T> V, trig;  // block velocities (3n, B); cos, sin psi (S, 2, B)

  bool any() const { return S > 0 || weight || floor; }
  const T* prm(int64_t k, int i) const { return sprm + (k * kStrutParams + i) * B; }

  // psi rows: q += h p_half / (mr L(t + h/2)^2)
  void drift(const T* ph, const T* sig, T h, T* q) const {
    for (int64_t k = 0; k < S; ++k) {
      const int64_t r = (sidx[4 * k + 3] + (sidx[4 * k + 2] ? 0 : 2)) * B;
      const T *mr = prm(k, MR), *l0 = prm(k, L0), *sm = sig + (k * 3 + S_MID) * B;
#pragma omp simd
      for (int64_t b = 0; b < B; ++b) {
        const T L = l0[b] + sm[b];
        q[r + b] += h * ph[r + b] / (mr[b] * L * L);
      }
    }
  }

  // the derived x, y rows of the strut blocks (and, with velocities, their rates into V from p_pred)
  void place(const T* sig, const T* pp, T* q) const {
    for (int64_t k = 0; k < S; ++k) {
      const int64_t a = sidx[4 * k], bb = sidx[4 * k + 1], pinned = sidx[4 * k + 2], row = sidx[4 * k + 3];
      const int64_t rpsi = (row + (pinned ? 0 : 2)) * B, rc = row * B;
      const T *wa = prm(k, WA), *wb = prm(k, WB), *l0 = prm(k, L0), *ex0 = prm(k, E0X), *ey0 = prm(k, E0Y);
      const T *xax = prm(k, XAX), *xay = prm(k, XAY), *xbx = prm(k, XBX), *xby = prm(k, XBY), *mr = prm(k, MR), *mt = prm(k, MT);
      const T *s = sig + (k * 3 + S_END) * B, *sd = sig + (k * 3 + SD_END) * B;
      T *cp = trig.data() + k * 2 * B, *sp = cp + B;
      T *uax = q + a * 3 * B, *uay = uax + B, *ubx = q + bb * 3 * B, *uby = ubx + B;
      T *vax = V.data() + a * 3 * B, *vay = vax + B, *vbx = V.data() + bb * 3 * B, *vby = vbx + B;
      const bool vel = velocities;
#pragma omp simd
      for (int64_t b = 0; b < B; ++b) {
        const T psi = q[rpsi + b];
        const T c = metarobo_vm::vcos(psi), sn = metarobo_vm::vsin(psi);
        cp[b] = c;
        sp[b] = sn;
        const T ex = c * ex0[b] - sn * ey0[b], ey = sn * ex0[b] + c * ey0[b];
        const T L = l0[b] + s[b];
        const T cx = pinned ? T(0) : q[rc + b], cy = pinned ? T(0) : q[rc + B + b];
        const T c0x = wa[b] * xax[b] + wb[b] * xbx[b], c0y = wa[b] * xay[b] + wb[b] * xby[b];
        uax[b] = c0x + cx - wa[b] * (L * ex) - xax[b];
        uay[b] = c0y + cy - wa[b] * (L * ey) - xay[b];
        ubx[b] = c0x + cx + wb[b] * (L * ex) - xbx[b];
        uby[b] = c0y + cy + wb[b] * (L * ey) - xby[b];
        if (vel) {
          const T psid = pp[rpsi + b] / (mr[b] * L * L);
          const T cdx = pinned ? T(0) : pp[rc + b] / mt[b], cdy = pinned ? T(0) : pp[rc + B + b] / mt[b];
          const T rdx = sd[b] * ex + (L * psid) * -ey, rdy = sd[b] * ey + (L * psid) * ex;
          vax[b] = cdx - wa[b] * rdx;
          vay[b] = cdy - wa[b] * rdy;
          vbx[b] = cdx + wb[b] * rdx;
          vby[b] = cdy + wb[b] * rdy;
        }
      }
    }
  }

  // the free rows' velocities p_pred / m into V (before place(), which writes the strut rows)
  void free_velocities(const T* pp, const T* inv_m, const int64_t* free_idx, int64_t nz) const {
    for (int64_t i = 0; i < nz; ++i) {
      const int64_t r = free_idx[i];
      if (r >= 3 * n) continue;
      const T *src = pp + r * B, *im = inv_m + r * B;
      T* dst = V.data() + r * B;
#pragma omp simd
      for (int64_t b = 0; b < B; ++b) dst[b] = src[b] * im[b];
    }
  }

  // gravity, floor and friction on the block rows of Q (cs: half angles, arms0 (n,4,2,B), centroids (n,2,B)),
  // the strut rows' ground damping, then the struts' generalised forces into their state rows
  void forces(const T* q, const T* cs, const T* arms0, const T* centroids, const T* sig, T* Q) const {
    if (weight)
      for (int64_t i = 0; i < n; ++i)
        for (int d = 0; d < 2; ++d) {
          const T* w = weight + (i * 2 + d) * B;
          T* o = Q + (i * 3 + d) * B;
#pragma omp simd
          for (int64_t b = 0; b < B; ++b) o[b] += w[b];
        }
    if (floor) floor_forces(q, cs, arms0, centroids, Q);
    for (int64_t k = 0; k < S; ++k) {
      const int64_t a = sidx[4 * k], bb = sidx[4 * k + 1], pinned = sidx[4 * k + 2], row = sidx[4 * k + 3];
      const T *wa = prm(k, WA), *wb = prm(k, WB), *l0 = prm(k, L0), *ex0 = prm(k, E0X), *ey0 = prm(k, E0Y);
      const T *s = sig + (k * 3 + S_END) * B, *cd = sdamp + k * 4 * B;
      const T *cp = trig.data() + k * 2 * B, *sp = cp + B;
      T *fax = Q + a * 3 * B, *fay = fax + B, *fbx = Q + bb * 3 * B, *fby = fbx + B;
      const T *vax = V.data() + a * 3 * B, *vay = vax + B, *vbx = V.data() + bb * 3 * B, *vby = vbx + B;
      T *qc = Q + row * B, *qpsi = Q + (row + (pinned ? 0 : 2)) * B;
      const bool damped = velocities && sdamp;
#pragma omp simd
      for (int64_t b = 0; b < B; ++b) {
        T gax = fax[b], gay = fay[b], gbx = fbx[b], gby = fby[b];
        if (damped) {
          gax -= cd[b] * vax[b];
          gay -= cd[B + b] * vay[b];
          gbx -= cd[2 * B + b] * vbx[b];
          gby -= cd[3 * B + b] * vby[b];
        }
        const T ex = cp[b] * ex0[b] - sp[b] * ey0[b], ey = sp[b] * ex0[b] + cp[b] * ey0[b];
        const T L = l0[b] + s[b];
        const T rx = wb[b] * gbx - wa[b] * gax, ry = wb[b] * gby - wa[b] * gay;
        if (!pinned) {
          qc[b] = gax + gbx;
          qc[B + b] = gay + gby;
        }
        qpsi[b] = L * (-ey * rx + ex * ry);
      }
    }
  }

  // per corner: penalty normal force k (d^2 / (2 delta) up to delta, d - delta/2 beyond) with d the depth
  // below the floor; with friction also the normal damping -cn min(d, delta)/delta v_y and the regularised
  // Coulomb force -mu F_n v_x / sqrt(v_x^2 + vs^2) (effects/floor.py)
  void floor_forces(const T* q, const T* cs, const T* arms0, const T* centroids, T* Q) const {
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
          const T dq = d < T(0) ? T(0) : (d > dl ? dl : d);
          const T deep = d > dl ? d - dl : T(0);
          const T fn = k[b] * (T(0.5) * dq * dq * inv_dl + deep);
          T fx = T(0), fy = fn;
          if (fr) {
            const T cvx = vx[b] - w[b] * ay, cvy = vy[b] + w[b] * ax;
            fx = -mu[b] * fn * cvx / std::sqrt(cvx * cvx + v2);
            fy -= cn[b] * (dq * inv_dl) * cvy;
          }
          ox[b] += fx;
          oy[b] += fy;
          ot[b] += ax * fy - ay * fx;
        }
      }
    }
  }
};

}  // namespace metarobo_world
