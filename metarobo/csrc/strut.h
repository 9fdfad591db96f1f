// Struts (body-mounted actuators; metarobo/dofs.py, metarobo/actuation.py): the World members of the
// forward run and their reverse.
// Struts. Per strut the integrated coordinates are the angle psi and, unless the midpoint is pinned, the
// centre displacement c (cx, cy); they are extra state rows after the 3n block rows. The x, y rows of its
// two blocks a, b are derived each step:
//   L = L0 + s(t), e = R(psi) e0, ua = c0 + c - wa L e - xa, ub = c0 + c + wb L e - xb, c0 = wa xa + wb xb,
// and their velocities cd -/+ w (Ld e + L psid ep), ep = (-e_y, e_x). The generalised forces are
// Q_c = fa + fb and Q_psi = L ep . (wb fb - wa fa). The psi coordinate's mass mr L^2 varies with time:
// the drift divides by it at t + h/2, velocities at t + h.
// The strut rows' ground damping is the law of ground_damping.h.
#pragma once

#include "ground_damping.h"
#include "world.h"

namespace metarobo_world {

// psi rows: q += h p_half / (mr L(t + h/2)^2)
template <typename T>
inline void World<T>::drift(const T* ph, const T* sig, T h, T* q) const {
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
template <typename T>
inline void World<T>::place(const T* sig, const T* pp, T* q) const {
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

// the struts' generalised forces from the (undamped) forces on their derived rows into their state rows,
// the strut-row ground damping (ground_damping.h) applied first; keeps the damped forces in last_F
template <typename T>
inline void World<T>::strut_forces(const T* sig, T* Q) const {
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
        gax += metarobo_damping::force(cd[b], vax[b]);
        gay += metarobo_damping::force(cd[B + b], vay[b]);
        gbx += metarobo_damping::force(cd[2 * B + b], vbx[b]);
        gby += metarobo_damping::force(cd[3 * B + b], vby[b]);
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

// The derived rows' velocities (S, 4, B) of the last place(), for the recording of a step.
template <typename T>
inline void World<T>::derived_velocities(T* out) const {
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
template <typename T>
inline void World<T>::reduce_vjp(const T* q, const T* sig, const T* F, const T* Vd, const T* w, T* ws, T* gprm, T* gdamp, T* gsig) const {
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
        const auto da = metarobo_damping::force_vjp(cd[b], vax, gfax), db = metarobo_damping::force_vjp(cd[B + b], vay, gfay);
        const auto dc = metarobo_damping::force_vjp(cd[2 * B + b], vbx, gfbx), dd = metarobo_damping::force_vjp(cd[3 * B + b], vby, gfby);
        gd[b] += da.c;
        gd[B + b] += db.c;
        gd[2 * B + b] += dc.c;
        gd[3 * B + b] += dd.c;
        gvx_a[b] += da.v;
        gvy_a[b] += db.v;
        gvx_b[b] += dc.v;
        gvy_b[b] += dd.v;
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
template <typename T>
inline void World<T>::place_vjp(const T* q, const T* pp, const T* sig, T* gq, T* gpp, T* gprm, T* gsig) const {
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

// Reverse of drift(): gz holds the cotangent of the new psi rows. Their p_half = p + h/2 f gets h gz /
// (mr L^2), added into gp and, times h/2, into gf; the mass and signal cotangents; and the step
// length's explicit one, gz p_half / (mr L^2), into gh (B; null: not asked).
template <typename T>
inline void World<T>::drift_vjp(const T* ph, const T* sig, T h, const T* gz, T* gp, T* gf, T* gprm, T* gsig, T* gh) const {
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

}  // namespace metarobo_world
