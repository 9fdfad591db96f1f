// Relative (Rayleigh) damping on the hinge strain rates (metarobo/effects/relative_damping.py), written
// once: the rates of one hinge and its force, templated on the scalar. Per hinge from corner p of block a
// to corner q of block b, with n = v / |v| (v the hinge vector, hinge.h) and the corners' velocities
// V_p = v_a + w_a perp(R_a r_a), V_q = v_b + w_b perp(R_b r_b) (mm/s):
//   axial rate ax = n . (V_q - V_p) (mm/s), shear rate sh = (n x (V_q - V_p) / |v| - (w_a + w_b)/2) l0
//   (mm/s), rotation rate rot = w_b - w_a (rad/s);
//   R = 1/2 (c_ax ax^2 + c_sh sh^2 + c_rot rot^2), F = -dR/dqdot = -J^T C J qdot (J: the rates' rows).
// The velocities are the world's block velocities M.world.V at p_pred (the free rows' p_pred / m, the
// driven rows' prescribed rates, the strut-derived rows'), as ground damping reads p_pred. The reverse:
// the force is linear in the velocities with the symmetric matrix -J^T C J, so the velocity cotangent of
// the force cotangent w is the force at the velocities w, and w^T F = -sum c_i r_i(w) r_i(qdot) gives
// the coefficients' cotangents; its derivative over the state and the geometry (angles, displacements,
// centroids, arms, l0) is one evaluation of the same rates on duals with a tangent per input.
#pragma once

#include <cstdint>

#include "dual.h"
#include "effect.h"
#include "hinge.h"

// slots: rd_axial (H, B) N s/mm, rd_shear (H, B) N s/mm, rd_rot (H, B) N mm s/rad; l0 is the hinges'
#define METAROBO_RELATIVE_DAMPING_SLOTS(P, W, R, C) P(rd_axial) P(rd_shear) P(rd_rot)

namespace metarobo_reldamp {

// what the rates need of the geometry: the rotated arms R_a r_a, R_b r_b (mm), the unit hinge vector n
// and the inverse hinge length
template <typename S>
struct Frame {
  S rpx, rpy, rqx, rqy, nx, ny, inv_len;  // inv_len: 1 / |v| (1/mm)
};
template <typename S, typename P>
METAROBO_INLINE Frame<S> frame(S cha, S sha, S chb, S shb, S uax, S uay, S ubx, S uby, P cax, P cay, P cbx, P cby, P rax, P ray,
                               P rbx, P rby) {
  using metarobo_dual::dsqrt;
  const auto a = metarobo_hinge::full_angles(cha, sha, chb, shb);
  const auto h = metarobo_hinge::hinge_vector<S, P>(a.c_a, a.s_a, a.c_b, a.s_b, uax, uay, ubx, uby, cax, cay, cbx, cby, rax, ray, rbx, rby);
  const S inv = decltype(metarobo_dual::value(cha))(1) / dsqrt(h.vx * h.vx + h.vy * h.vy);
  return {h.rpx, h.rpy, h.rqx, h.rqy, h.vx * inv, h.vy * inv, inv};
}

// the strain rates ax, sh (mm/s), rot (rad/s) at the block velocities va, vb (vx, vy mm/s, w rad/s)
template <typename S>
struct Rates {
  S ax, sh, rot;
};
template <typename S, typename V, typename L>
METAROBO_INLINE Rates<S> rates(const Frame<S>& f, V vax, V vay, V wa, V vbx, V vby, V wb, L l0) {
  const S dvx = (vbx + wb * (V(0) - f.rqy)) - (vax + wa * (V(0) - f.rpy));
  const S dvy = (vby + wb * f.rqx) - (vay + wa * f.rpx);
  const S cr = f.nx * dvy - f.ny * dvx;
  return {f.nx * dvx + f.ny * dvy, (cr * f.inv_len - V(0.5) * (wa + wb)) * l0, metarobo_dual::lift<S>(wb - wa)};
}

// the generalised forces -dR/dqdot of blocks a and b (fa, fb: x, y in N, theta in N mm), from the rates
template <typename S>
METAROBO_INLINE void force(const Frame<S>& f, const Rates<S>& r, S l0, S c_ax, S c_sh, S c_rot, S* fa, S* fb) {
  using T = decltype(metarobo_dual::value(l0));
  const S fl = c_ax * r.ax, fs = c_sh * r.sh * l0 * f.inv_len;
  const S gx = fl * f.nx - fs * f.ny, gy = fl * f.ny + fs * f.nx;
  const S tc = T(0.5) * c_sh * r.sh * l0, td = c_rot * r.rot;
  fa[0] = gx;
  fa[1] = gy;
  fa[2] = tc + td + (f.rpx * gy - f.rpy * gx);
  fb[0] = T(0) - gx;
  fb[1] = T(0) - gy;
  fb[2] = tc - td - (f.rqx * gy - f.rqy * gx);
}

// the dissipated power 2R = c_ax ax^2 + c_sh sh^2 + c_rot rot^2 (N mm/s) of the rates
template <typename S>
METAROBO_INLINE S power_of(const Rates<S>& r, S c_ax, S c_sh, S c_rot) {
  return c_ax * r.ax * r.ax + c_sh * r.sh * r.sh + c_rot * r.rot * r.rot;
}

// the inputs the reverse differentiates (a dual tangent each): the two angles, b's displacement (a's and
// the centroids' follow: v depends on (c_b + u_b) - (c_a + u_a)), the reference arms and l0
enum Dir { TA, TB, UBX, UBY, RAX, RAY, RBX, RBY, L0, kDirs };

// The effect (effect.h): every hinge of the model's (H, 4) index, forward and reverse.
struct Effect : metarobo_effect::Base {
  static constexpr const char* name = "relative_damping";
  template <typename T>
  struct Data {
    bool on = false;
  };

  template <typename In, typename D>
  static void bind(In& in, D& d) {
    const auto& M = in.M;
    d.on = in.p.rd_axial.numel() > 0;
    if (!d.on) return;
    for (const auto* t : {&in.p.rd_axial, &in.p.rd_shear, &in.p.rd_rot}) in.check(*t, "relative damping", {M.H, M.B});
  }
  template <typename D>
  static bool velocities(const D& d) { return d.on; }

  // the hinge's frame (design b), and its rates at the block velocities va, vb (3, B)
  template <typename T, typename R>
  static METAROBO_INLINE Frame<T> frame_of(const R& r, int64_t b, int64_t B) {
    return frame<T, T>(r.csa[b], r.csa[B + b], r.csb[b], r.csb[B + b], r.ua[b], r.ua[B + b], r.ub[b], r.ub[B + b], r.ca[b], r.ca[B + b],
                       r.cb[b], r.cb[B + b], r.ra[b], r.ra[B + b], r.rb[b], r.rb[B + b]);
  }
  template <typename S, typename T>
  static METAROBO_INLINE Rates<S> rates_at(const Frame<S>& f, const T* va, const T* vb, int64_t b, int64_t B, S l0) {
    return rates<S, T, S>(f, va[b], va[B + b], va[2 * B + b], vb[b], vb[B + b], vb[2 * B + b], l0);
  }

  // the batch rows hinge h reads: the hinge's (hinge.h), the blocks' velocities, the coefficients
  template <typename T, typename R>
  struct Rows {
    R r;
    const T *va, *vb, *l0, *cax, *csh, *crot;
  };
  // body(h, rows) for every hinge h
  template <typename M, typename T, typename F>
  static void each_hinge(const M& m, const T* q, const T* cs, F&& body) {
    const int64_t B = m.B;
    const T* V = m.world.V.data();
    for (int64_t h = 0; h < m.H; ++h) {
      const auto r = metarobo_hinge::Effect::rows(m, h, q, cs);
      body(h, Rows<T, decltype(r)>{r, V + r.a * 3 * B, V + r.b * 3 * B, r.l0, m.prm.rd_axial + h * B, m.prm.rd_shear + h * B,
                                   m.prm.rd_rot + h * B});
    }
  }

  template <typename M, typename D, typename T>
  static void forces(const M& m, const D& d, const T* q, const T* cs, const T*, T* Q) {
    if (!d.on) return;
    const int64_t B = m.B;
    each_hinge(m, q, cs, [&](int64_t, const auto& x) {
      const auto& r = x.r;
      const T *va = x.va, *vb = x.vb, *l0 = x.l0, *cax = x.cax, *csh = x.csh, *crot = x.crot;
      T* oa = Q + r.a * 3 * B;
      T* ob = Q + r.b * 3 * B;
#pragma omp simd
      for (int64_t b = 0; b < B; ++b) {
        const Frame<T> f = frame_of<T>(r, b, B);
        T fa[3], fb[3];
        force<T>(f, rates_at<T, T>(f, va, vb, b, B, l0[b]), l0[b], cax[b], csh[b], crot[b], fa, fb);
        for (int k = 0; k < 3; ++k) {
          oa[k * B + b] += fa[k];
          ob[k * B + b] += fb[k];
        }
      }
    });
  }

  template <typename M, typename D, typename T>
  static void power(const M& m, const D& d, const T* q, const T* cs, const T*, T* pd) {
    if (!d.on) return;
    const int64_t B = m.B;
    each_hinge(m, q, cs, [&](int64_t, const auto& x) {
      for (int64_t b = 0; b < B; ++b) {
        const Frame<T> f = frame_of<T>(x.r, b, B);
        pd[b] += power_of<T>(rates_at<T, T>(f, x.va, x.vb, b, B, x.l0[b]), x.cax[b], x.csh[b], x.crot[b]);
      }
    });
  }

  // w (the force cotangent, used on the seeded rows): the state cotangents into gq, the velocities'
  // into the world's g_V, the parameters' into G.p (centroids, arms0, l0, rd_*)
  template <typename M, typename D, typename T, typename G>
  static void forces_vjp(const M& m, const D& d, const T* q, const T* cs, const T*, const T* w, const G& gr) {
    if (!d.on) return;
    using DT = metarobo_dual::DualN<T, kDirs>;
    const int64_t B = m.B;
    T *gq = gr.gq, *g_V = m.world.g_V.data();
    each_hinge(m, q, cs, [&](int64_t h, const auto& x) {
      const auto& r = x.r;
      const int64_t a = r.a, bb = r.b;
      const T *va = x.va, *vb = x.vb, *l0 = x.l0, *cax = x.cax, *csh = x.csh, *crot = x.crot;
      bool sa[3], sb[3];
      for (int k = 0; k < 3; ++k) {
        sa[k] = m.seeded[a * 3 + k];
        sb[k] = m.seeded[bb * 3 + k];
      }
      const T *wa = w + a * 3 * B, *wb = w + bb * 3 * B;
      T *ga = gq + a * 3 * B, *gb = gq + bb * 3 * B, *gva = g_V + a * 3 * B, *gvb = g_V + bb * 3 * B;
      T *gca = gr.p.centroids + a * 2 * B, *gcb = gr.p.centroids + bb * 2 * B;
      T *gra = gr.p.arms0 + (a * 4 + r.p) * 2 * B, *grb = gr.p.arms0 + (bb * 4 + r.q) * 2 * B;
      T *gl0 = gr.p.l0 + h * B, *gax = gr.p.rd_axial + h * B, *gsh = gr.p.rd_shear + h * B, *grot = gr.p.rd_rot + h * B;
      for (int64_t b = 0; b < B; ++b) {
        // the seeded force cotangents as the velocities of a and b (w rows: x, y, theta)
        T ua_w[3], ub_w[3];
        for (int k = 0; k < 3; ++k) {
          ua_w[k] = sa[k] ? wa[k * B + b] : T(0);
          ub_w[k] = sb[k] ? wb[k * B + b] : T(0);
        }
        const Frame<T> f = frame_of<T>(r, b, B);
        const Rates<T> rv = rates_at<T, T>(f, va, vb, b, B, l0[b]);
        const Rates<T> rw = rates<T, T, T>(f, ua_w[0], ua_w[1], ua_w[2], ub_w[0], ub_w[1], ub_w[2], l0[b]);
        // the velocities' cotangents: the force at the velocities w
        T fa[3], fb[3];
        force<T>(f, rw, l0[b], cax[b], csh[b], crot[b], fa, fb);
        for (int k = 0; k < 3; ++k) {
          gva[k * B + b] += fa[k];
          gvb[k * B + b] += fb[k];
        }
        // the coefficients': w^T F = -sum_i c_i r_i(w) r_i(qdot)
        gax[b] -= rw.ax * rv.ax;
        gsh[b] -= rw.sh * rv.sh;
        grot[b] -= rw.rot * rv.rot;
        // the state's and the geometry's: the gradient of w^T F over the inputs (Dir), one evaluation
        // on duals with a tangent per input
        const T cha = r.csa[b], sha = r.csa[B + b], chb = r.csb[b], shb = r.csb[B + b];
        auto in = [](T v, int dir, T slope) {
          DT x = metarobo_dual::constant<T, kDirs>(v);
          if (dir >= 0) x.e[dir] = slope;
          return x;
        };
        const Frame<DT> fd = frame<DT, DT>(in(cha, TA, T(-0.5) * sha), in(sha, TA, T(0.5) * cha), in(chb, TB, T(-0.5) * shb),
                                           in(shb, TB, T(0.5) * chb), in(r.ua[b], -1, T(0)), in(r.ua[B + b], -1, T(0)),
                                           in(r.ub[b], UBX, T(1)), in(r.ub[B + b], UBY, T(1)), in(r.ca[b], -1, T(0)),
                                           in(r.ca[B + b], -1, T(0)), in(r.cb[b], -1, T(0)), in(r.cb[B + b], -1, T(0)),
                                           in(r.ra[b], RAX, T(1)), in(r.ra[B + b], RAY, T(1)), in(r.rb[b], RBX, T(1)),
                                           in(r.rb[B + b], RBY, T(1)));
        const DT ld = in(l0[b], L0, T(1));
        const Rates<DT> dv = rates<DT, T, DT>(fd, va[b], va[B + b], va[2 * B + b], vb[b], vb[B + b], vb[2 * B + b], ld);
        const Rates<DT> dw = rates<DT, T, DT>(fd, ua_w[0], ua_w[1], ua_w[2], ub_w[0], ub_w[1], ub_w[2], ld);
        const DT phi = T(0) - (cax[b] * (dw.ax * dv.ax) + csh[b] * (dw.sh * dv.sh) + crot[b] * (dw.rot * dv.rot));
        const T* g = phi.e;
        ga[2 * B + b] += g[TA];
        gb[2 * B + b] += g[TB];
        for (int k = 0; k < 2; ++k) {
          gb[k * B + b] += g[UBX + k];
          ga[k * B + b] -= g[UBX + k];
          gcb[k * B + b] += g[UBX + k];
          gca[k * B + b] -= g[UBX + k];
          gra[k * B + b] += g[RAX + k];
          grb[k * B + b] += g[RBX + k];
        }
        gl0[b] += g[L0];
      }
    });
  }
};

}  // namespace metarobo_reldamp
