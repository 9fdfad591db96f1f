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
  mutable std::vector<T> last_F;   // the derived rows' forces of the last evaluation, damping included (S, 4, B)
  // the reverse sweep's per-step cotangents of the strut rows' p_pred ((R - 3n), B), of e (S, 2, B) and
  // of the block velocities the world's forces read (3n, B)
  mutable std::vector<T> g_rows_pp, g_e, g_V;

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
      T* lf = last_F.data() + k * 4 * B;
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
        lf[b] = gax;
        lf[B + b] = gay;
        lf[2 * B + b] = gbx;
        lf[3 * B + b] = gby;
        if (!pinned) {
          qc[b] = gax + gbx;
          qc[B + b] = gay + gby;
        }
        qpsi[b] = L * (-ey * rx + ex * ry);
      }
    }
  }

  // ---------------------------------------------------------------- reverse (struts only; no floor)
  // The derived rows' velocities (S, 4, B) of the last place(), for the recording of a step.
  void derived_velocities(T* out) const {
    for (int64_t k = 0; k < S; ++k) {
      const int64_t a = sidx[4 * k], bb = sidx[4 * k + 1];
      for (int d = 0; d < 2; ++d) {
        std::copy(V.begin() + (a * 3 + d) * B, V.begin() + (a * 3 + d + 1) * B, out + (k * 4 + d) * B);
        std::copy(V.begin() + (bb * 3 + d) * B, V.begin() + (bb * 3 + d + 1) * B, out + (k * 4 + 2 + d) * B);
      }
    }
  }

  // Part 1, before the force VJP. Given the cotangent w of f on the strut rows, write the seeds of the
  // derived rows' forces into ws (block rows of a and b), and keep in g_e and g_V the cotangents of e and
  // of the derived rows' velocities that the reduction Q_c = Fa + Fb, Q_psi = L ep . (wb Fb - wa Fa) and
  // the strut-row damping F = Q - c v give. F, Vd: the step's recorded forces (after damping) and
  // velocities of the derived rows (S, 4, B); q: its state; gprm, gdamp, gsig: parameter, damping and
  // signal cotangents (+=). (psi's own cotangent from the reduction comes through e, in place_vjp.)
  void reduce_vjp(const T* q, const T* sig, const T* F, const T* Vd, const T* w, T* ws, T* gprm, T* gdamp, T* gsig) const {
    std::fill(g_e.begin(), g_e.end(), T(0));
    for (int64_t k = 0; k < S; ++k) {
      const int64_t a = sidx[4 * k], bb = sidx[4 * k + 1], pinned = sidx[4 * k + 2], row = sidx[4 * k + 3];
      const int64_t rpsi = row + (pinned ? 0 : 2);
      const T *wa = prm(k, WA), *wb = prm(k, WB), *l0 = prm(k, L0), *ex0 = prm(k, E0X), *ey0 = prm(k, E0Y);
      const T* s = sig + (k * 3 + S_END) * B;
      const T *fk = F + k * 4 * B, *vk = Vd + k * 4 * B;
      const T* cd = sdamp ? sdamp + k * 4 * B : nullptr;
      const T *wc = w + row * B, *wpsi = w + rpsi * B;
      T *sax = ws + a * 3 * B, *say = sax + B, *sbx = ws + bb * 3 * B, *sby = sbx + B;
      T *gex = g_e.data() + k * 2 * B, *gey = gex + B;
      T *gwa = gprm + (k * kStrutParams + WA) * B, *gwb = gprm + (k * kStrutParams + WB) * B;
      T* gl0 = gprm + (k * kStrutParams + L0) * B;
      T* gs = gsig + (k * 3 + S_END) * B;
      T* gd = gdamp ? gdamp + k * 4 * B : nullptr;
      T *gvx_a = g_V.data() + a * 3 * B, *gvy_a = gvx_a + B, *gvx_b = g_V.data() + bb * 3 * B, *gvy_b = gvx_b + B;
      const bool vel = velocities && sdamp;
      for (int64_t b = 0; b < B; ++b) {
        const T psi = q[rpsi * B + b], c = metarobo_vm::vcos(psi), sn = metarobo_vm::vsin(psi);
        const T ex = c * ex0[b] - sn * ey0[b], ey = sn * ex0[b] + c * ey0[b];  // e; ep = (-ey, ex)
        const T L = l0[b] + s[b];
        const T fax = fk[b], fay = fk[B + b], fbx = fk[2 * B + b], fby = fk[3 * B + b];
        const T rx = wb[b] * fbx - wa[b] * fax, ry = wb[b] * fby - wa[b] * fay;
        const T cx = pinned ? T(0) : wc[b], cy = pinned ? T(0) : wc[B + b], wp = wpsi[b];
        // cotangents of the damped derived-row forces
        const T gfax = cx - wa[b] * L * -ey * wp, gfay = cy - wa[b] * L * ex * wp;
        const T gfbx = cx + wb[b] * L * -ey * wp, gfby = cy + wb[b] * L * ex * wp;
        T gL = wp * (-ey * rx + ex * ry);
        T gex_ = wp * L * ry, gey_ = -wp * L * rx;  // Q_psi = L e . R90^T rel_f
        gwa[b] -= wp * L * (-ey * fax + ex * fay);
        gwb[b] += wp * L * (-ey * fbx + ex * fby);
        sax[b] = gfax;
        say[b] = gfay;
        sbx[b] = gfbx;
        sby[b] = gfby;
        if (vel) {
          // F = Q - c v: the seeds above are those of Q too; v's cotangent goes on to place_vjp
          const T vax = vk[b], vay = vk[B + b], vbx = vk[2 * B + b], vby = vk[3 * B + b];
          gd[b] -= gfax * vax;
          gd[B + b] -= gfay * vay;
          gd[2 * B + b] -= gfbx * vbx;
          gd[3 * B + b] -= gfby * vby;
          gvx_a[b] -= cd[b] * gfax;
          gvy_a[b] -= cd[B + b] * gfay;
          gvx_b[b] -= cd[2 * B + b] * gfbx;
          gvy_b[b] -= cd[3 * B + b] * gfby;
        }
        gex[b] += gex_;
        gey[b] += gey_;
        gl0[b] += gL;
        gs[b] += gL;
      }
    }
  }

  // Part 2, after the force VJP: gq holds the cotangents of every block row (the derived ones included).
  // Carry the derived rows' through place() to psi, the centre and the parameters, finish e's (into psi
  // and e0), and add the strut rows' cotangents of q and p_pred into gq and gpp.
  void place_vjp(const T* q, const T* pp, const T* sig, T* gq, T* gpp, T* gprm, T* gsig) const {
    const int64_t r0 = 3 * n;
    std::fill(g_rows_pp.begin(), g_rows_pp.end(), T(0));
    for (int64_t k = 0; k < S; ++k) {
      const int64_t a = sidx[4 * k], bb = sidx[4 * k + 1], pinned = sidx[4 * k + 2], row = sidx[4 * k + 3];
      const int64_t rpsi = row + (pinned ? 0 : 2);
      const T *wa = prm(k, WA), *wb = prm(k, WB), *l0 = prm(k, L0), *ex0 = prm(k, E0X), *ey0 = prm(k, E0Y);
      const T *xax = prm(k, XAX), *xay = prm(k, XAY), *xbx = prm(k, XBX), *xby = prm(k, XBY), *mr = prm(k, MR), *mt = prm(k, MT);
      const T *s = sig + (k * 3 + S_END) * B, *sd = sig + (k * 3 + SD_END) * B;
      const T *gax = gq + a * 3 * B, *gay = gax + B, *gbx = gq + bb * 3 * B, *gby = gbx + B;
      const T *gvax = g_V.data() + a * 3 * B, *gvay = gvax + B, *gvbx = g_V.data() + bb * 3 * B, *gvby = gvbx + B;
      T *gex = g_e.data() + k * 2 * B, *gey = gex + B;
      auto G = [&](int i) { return gprm + (k * kStrutParams + i) * B; };
      T *gwa = G(WA), *gwb = G(WB), *gl0 = G(L0), *ge0x = G(E0X), *ge0y = G(E0Y);
      T *gxax = G(XAX), *gxay = G(XAY), *gxbx = G(XBX), *gxby = G(XBY), *gmr = G(MR), *gmt = G(MT);
      T *gs = gsig + (k * 3 + S_END) * B, *gsd = gsig + (k * 3 + SD_END) * B;
      T *gppsi = g_rows_pp.data() + (rpsi - r0) * B, *gppc = g_rows_pp.data() + (row - r0) * B;
      const bool vel = velocities;
      for (int64_t b = 0; b < B; ++b) {
        const T psi = q[rpsi * B + b], c = metarobo_vm::vcos(psi), sn = metarobo_vm::vsin(psi);
        const T ex = c * ex0[b] - sn * ey0[b], ey = sn * ex0[b] + c * ey0[b];
        const T L = l0[b] + s[b];
        if (vel) {
          // va = cd - wa reld, vb = cd + wb reld, reld = sd e + L psid R90 e, psid = pp_psi / (mr L^2), cd = pp_c / M
          const T ga_x = gvax[b], ga_y = gvay[b], gb_x = gvbx[b], gb_y = gvby[b];
          const T psid = pp[rpsi * B + b] / (mr[b] * L * L);
          const T rdx = sd[b] * ex + L * psid * -ey, rdy = sd[b] * ey + L * psid * ex;
          const T grx = -wa[b] * ga_x + wb[b] * gb_x, gry = -wa[b] * ga_y + wb[b] * gb_y;
          gwa[b] -= ga_x * rdx + ga_y * rdy;
          gwb[b] += gb_x * rdx + gb_y * rdy;
          if (!pinned) {
            const T gcdx = ga_x + gb_x, gcdy = ga_y + gb_y;
            gppc[b] += gcdx / mt[b];
            gppc[B + b] += gcdy / mt[b];
            gmt[b] -= (gcdx * pp[row * B + b] + gcdy * pp[(row + 1) * B + b]) / (mt[b] * mt[b]);
          }
          gsd[b] += grx * ex + gry * ey;
          gex[b] += sd[b] * grx + L * psid * gry;
          gey[b] += sd[b] * gry - L * psid * grx;
          const T gpsid = L * (-ey * grx + ex * gry);
          const T gLv = psid * (-ey * grx + ex * gry) - T(2) * gpsid * psid / L;
          gl0[b] += gLv;
          gs[b] += gLv;
          gppsi[b] += gpsid / (mr[b] * L * L);
          gmr[b] -= gpsid * psid / mr[b];
        }
        const T uax = gax[b], uay = gay[b], ubx = gbx[b], uby = gby[b];
        const T sx = uax + ubx, sy = uay + uby;
        // ua = c0 + cc - wa L e - xa, ub = c0 + cc + wb L e - xb, c0 = wa xa + wb xb
        const T gx = -wa[b] * uax + wb[b] * ubx, gy = -wa[b] * uay + wb[b] * uby;
        gex[b] += L * gx;
        gey[b] += L * gy;
        const T gL = ex * gx + ey * gy;
        gl0[b] += gL;
        gs[b] += gL;
        gwa[b] += xax[b] * sx + xay[b] * sy - L * (ex * uax + ey * uay);
        gwb[b] += xbx[b] * sx + xby[b] * sy + L * (ex * ubx + ey * uby);
        gxax[b] += wa[b] * sx - uax;
        gxay[b] += wa[b] * sy - uay;
        gxbx[b] += wb[b] * sx - ubx;
        gxby[b] += wb[b] * sy - uby;
        // e = R(psi) e0: de/dpsi = ep = (-ey, ex)
        const T gpsi = gex[b] * -ey + gey[b] * ex;
        ge0x[b] += c * gex[b] + sn * gey[b];
        ge0y[b] += -sn * gex[b] + c * gey[b];
        T* gqs = gq + rpsi * B;
        gqs[b] += gpsi;
        if (!pinned) {
          gq[row * B + b] += sx;
          gq[(row + 1) * B + b] += sy;
        }
      }
      for (int64_t r = row; r <= rpsi; ++r)
        for (int64_t b = 0; b < B; ++b) gpp[r * B + b] += g_rows_pp[(r - r0) * B + b];
    }
  }

  // Start of a step's reverse: zero the velocity cotangents and rebuild the step's block velocities V
  // (free rows from p_pred, strut-derived rows from their recording Vd (S, 4, B)).
  void begin_vjp(const T* pp, const T* inv_m, const int64_t* free_idx, int64_t nz, const T* Vd) const {
    std::fill(g_V.begin(), g_V.end(), T(0));
    if (!velocities) return;
    std::fill(V.begin(), V.end(), T(0));
    free_velocities(pp, inv_m, free_idx, nz);
    for (int64_t k = 0; k < S; ++k) {
      const int64_t a = sidx[4 * k], bb = sidx[4 * k + 1];
      for (int d = 0; d < 2; ++d) {
        std::copy(Vd + (k * 4 + d) * B, Vd + (k * 4 + d + 1) * B, V.begin() + (a * 3 + d) * B);
        std::copy(Vd + (k * 4 + 2 + d) * B, Vd + (k * 4 + 3 + d) * B, V.begin() + (bb * 3 + d) * B);
      }
    }
  }

  // Reverse of gravity and the floor: ws are the seeds of the block rows' forces (used where seeded),
  // the state cotangents go into gq (uy and theta rows), the velocity cotangents into g_V, the
  // parameter cotangents into g_arms0 (n,4,2,B), g_centroids (n,2,B), g_weight (n,2,B), g_floor (4,B).
  void forces_vjp(const T* q, const T* cs, const T* arms0, const T* ws, const uint8_t* seeded, T* gq, T* g_arms0,
                  T* g_centroids, T* g_weight, T* g_floor, const T* centroids) const {
    if (weight && g_weight)
      for (int64_t i = 0; i < n; ++i)
        for (int d = 0; d < 2; ++d)
          if (seeded[i * 3 + d])
            for (int64_t b = 0; b < B; ++b) g_weight[(i * 2 + d) * B + b] += ws[(i * 3 + d) * B + b];
    if (!floor) return;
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
          const T dq = d > dl ? dl : d, deep = d > dl ? d - dl : T(0);
          const T fn = k[b] * (T(0.5) * dq * dq * inv_dl + deep);
          T fx = T(0), fy = fn, cvx = T(0), cvy = T(0), r = T(1);
          if (fr) {
            cvx = vx[b] - w[b] * ay;
            cvy = vy[b] + w[b] * ax;
            r = std::sqrt(cvx * cvx + v2);
            fx = -mu[b] * fn * cvx / r;
            fy -= cn[b] * (dq * inv_dl) * cvy;
          }
          const T Gx = sx ? wx[b] : T(0), Gy = sy ? wy[b] : T(0), Gt = st ? wt[b] : T(0);
          // Q += (fx, fy, ax fy - ay fx)
          const T g_fx = Gx - ay * Gt, g_fy = Gy + ax * Gt;
          T g_ax = Gt * fy, g_ay = -Gt * fx, g_fn = g_fy, g_dq = T(0);
          if (fr) {
            gcn[b] -= g_fy * dq * inv_dl * cvy;
            g_dq -= g_fy * cn[b] * cvy * inv_dl;
            const T g_cvy = -g_fy * cn[b] * dq * inv_dl;
            const T g_cvx = -g_fx * mu[b] * fn * v2 / (r * r * r);
            g_fn -= g_fx * mu[b] * cvx / r;
            gmu[b] -= g_fx * fn * cvx / r;
            gvx[b] += g_cvx;
            gvy[b] += g_cvy;
            gw[b] += -g_cvx * ay + g_cvy * ax;
            g_ay -= g_cvx * w[b];
            g_ax += g_cvy * w[b];
          }
          gk[b] += g_fn * (T(0.5) * dq * dq * inv_dl + deep);
          g_dq += g_fn * k[b] * dq * inv_dl;
          const T g_d = d > dl ? g_fn * k[b] : g_dq;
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

  // The free rows' velocity cotangents g_V (v = p_pred / m) into gpp and the mass cotangents gm (full layout).
  void velocity_vjp(const T* pp, const T* inv_m, const int64_t* free_idx, int64_t nz, T* gpp, T* gm) const {
    for (int64_t i = 0; i < nz; ++i) {
      const int64_t r = free_idx[i];
      if (r >= 3 * n) continue;
      for (int64_t b = 0; b < B; ++b) {
        const int64_t o = r * B + b;
        const T g = g_V[o];
        gpp[o] += g * inv_m[o];
        gm[o] -= g * pp[o] * inv_m[o] * inv_m[o];
      }
    }
  }

  // Reverse of drift(): gz holds the cotangent of the new psi rows. Their p_half = p + h/2 f gets h gz /
  // (mr L^2), added into gp and, times h/2, into gf; the mass and signal cotangents; and the step
  // length's explicit one, gz p_half / (mr L^2), into gh (B; null: not asked).
  void drift_vjp(const T* ph, const T* sig, T h, const T* gz, T* gp, T* gf, T* gprm, T* gsig, T* gh) const {
    for (int64_t k = 0; k < S; ++k) {
      const int64_t r = (sidx[4 * k + 3] + (sidx[4 * k + 2] ? 0 : 2)) * B;
      const T *mr = prm(k, MR), *l0 = prm(k, L0), *sm = sig + (k * 3 + S_MID) * B;
      T *gmr = gprm + (k * kStrutParams + MR) * B, *gl0 = gprm + (k * kStrutParams + L0) * B, *gsm = gsig + (k * 3 + S_MID) * B;
      for (int64_t b = 0; b < B; ++b) {
        const T L = l0[b] + sm[b], m = mr[b] * L * L, g = gz[r + b];
        const T dq = h * ph[r + b] / m;
        gp[r + b] += h * g / m;
        gf[r + b] += T(0.5) * h * h * g / m;
        if (gh) gh[b] += g * ph[r + b] / m;
        gmr[b] -= g * dq / mr[b];
        const T gL = -T(2) * g * dq / L;
        gl0[b] += gL;
        gsm[b] += gL;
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
