// The hinge law (metarobo/effects/hinges.py), written once: one hinge's energy gradient over the DOFs
// and the parameters, templated on the state's scalar S (T: the forces of the forward run and of the
// batched pair kernel; Dual<T>: the adjoint's Hessian-vector products). Per hinge from corner p of block
// a to corner q of block b:
//   E = 1/2 ks (|v| - l0)^2 + 1/2 kg gamma^2 + 1/2 kr phi^2, v = (cb + ub + R_b rb) - (ca + ua + R_a ra),
//   gamma = atan2(w x v, w . v), w = R((theta_a + theta_b)/2) v0, phi = theta_b - theta_a, kg = k_shear l0^2.
#pragma once

#include <cstdint>

#include "dual.h"
#include "effect.h"

// slots: v0 (H, 2, B), l0, ks, kg (= k_shear l0^2), kr (H, B)
#define METAROBO_HINGE_SLOTS(P, W, R, C) P(v0) P(l0) P(ks) P(kg) P(kr)

namespace metarobo_hinge {

template <typename S>
struct HingeGrad {
  S ux, uy, ta;      // dE/d(u_a) = -dE/d(u_b) = dE/dc_a and dE/dtheta_a
  S tb;              // dE/dtheta_b
  S rax, ray, rbx, rby, v0x, v0y, l0, ks, kg, kr;  // dE/d(parameters)
};

// The hinge vector v (mm) from corner p of block a to corner q of block b and the rotated arms R_a ra,
// R_b rb (mm): c_a, s_a, c_b, s_b: cos, sin of theta_a, theta_b; u: the blocks' displacements (mm);
// c: their reference centroids, r: the corners' reference arms (mm), of the scalar P (the state's S, or
// plain T where they are parameters of an energy gradient). Shared by the hinge law and the relative
// damping's (relative_damping.h).
template <typename S>
struct HingeVector {
  S rpx, rpy, rqx, rqy, vx, vy;
};
template <typename S, typename P>
METAROBO_INLINE HingeVector<S> hinge_vector(S c_a, S s_a, S c_b, S s_b, S uax, S uay, S ubx, S uby, P cax, P cay, P cbx, P cby,
                                            P rax, P ray, P rbx, P rby) {
  HingeVector<S> h;
  h.rpx = c_a * rax - s_a * ray;
  h.rpy = s_a * rax + c_a * ray;
  h.rqx = c_b * rbx - s_b * rby;
  h.rqy = s_b * rbx + c_b * rby;
  // the torch path's association (corner = (centroid + u) + arm): a design at rest then has v = v0
  // exactly, and so no forces
  h.vx = ((cbx + ubx) + h.rqx) - ((cax + uax) + h.rpx);
  h.vy = ((cby + uby) + h.rqy) - ((cay + uay) + h.rpy);
  return h;
}

// cos and sin of theta and of the mean angle from the half angles (cha = cos(theta_a/2), ...), as every
// caller keeps them: no further trigonometry
template <typename S>
struct FullAngles {
  S c_a, s_a, c_b, s_b, cw, sw;
};
template <typename S>
METAROBO_INLINE FullAngles<S> full_angles(S cha, S sha, S chb, S shb) {
  using T = decltype(metarobo_dual::value(cha));
  return {cha * cha - sha * sha, T(2) * cha * sha, chb * chb - shb * shb, T(2) * chb * shb, cha * chb - sha * shb, sha * chb + cha * shb};
}

// c_a, s_a, c_b, s_b: cos, sin of theta_a, theta_b; cw, sw: of (theta_a + theta_b)/2; u: the blocks'
// displacements; phi = theta_b - theta_a; then the hinge's centroids, arms, v0 and stiffness
template <typename S, typename T>
METAROBO_INLINE HingeGrad<S> hinge_grad(S c_a, S s_a, S c_b, S s_b, S cw, S sw, S uax, S uay, S ubx, S uby, S phi, T cax, T cay,
                               T cbx, T cby, T rax, T ray, T rbx, T rby, T v0x, T v0y, T l0, T ks, T kg, T kr) {
  using metarobo_dual::datan2;
  using metarobo_dual::dsqrt;
  const HingeVector<S> hv = hinge_vector<S, T>(c_a, s_a, c_b, s_b, uax, uay, ubx, uby, cax, cay, cbx, cby, rax, ray, rbx, rby);
  const S rpx = hv.rpx, rpy = hv.rpy, rqx = hv.rqx, rqy = hv.rqy, vx = hv.vx, vy = hv.vy;
  const S len = dsqrt(vx * vx + vy * vy);
  const S wx = cw * v0x - sw * v0y, wy = sw * v0x + cw * v0y;
  const S cr = wx * vy - wy * vx, dt = wx * vx + wy * vy;
  const S gamma = datan2(cr, dt);
  const S stretch = len - l0;
  const S dL = ks * stretch, dg = kg * gamma, dphi = kr * phi;
  const S dg_r2 = dg / (cr * cr + dt * dt);  // one division per hinge for both shear terms
  const S dcr = dg_r2 * dt, ddt = T(0) - dg_r2 * cr;
  const S wbx = dcr * vy + ddt * vx, wby = ddt * vy - dcr * vx;
  const S fl = dL / len;
  const S vbx = ddt * wx - dcr * wy + fl * vx, vby = dcr * wx + ddt * wy + fl * vy;
  const S mb = wx * wby - wy * wbx;
  HingeGrad<S> g;
  g.ux = T(0) - vbx;
  g.uy = T(0) - vby;
  g.tb = (rqx * vby - rqy * vbx) + T(0.5) * mb + dphi;
  g.ta = (rpy * vbx - rpx * vby) + T(0.5) * mb - dphi;
  g.rbx = c_b * vbx + s_b * vby;
  g.rby = c_b * vby - s_b * vbx;
  g.rax = T(0) - (c_a * vbx + s_a * vby);
  g.ray = s_a * vbx - c_a * vby;
  g.v0x = cw * wbx + sw * wby;
  g.v0y = cw * wby - sw * wbx;
  g.l0 = T(0) - dL;
  g.ks = T(0.5) * stretch * stretch;
  g.kg = T(0.5) * gamma * gamma;
  g.kr = T(0.5) * phi * phi;
  return g;
}

// The same from the half angles of the two blocks (cha = cos(theta_a/2), ...).
template <typename S, typename T>
METAROBO_INLINE HingeGrad<S> hinge_grad_half(S cha, S sha, S chb, S shb, S uax, S uay, S ubx, S uby, S phi, T cax, T cay, T cbx,
                                    T cby, T rax, T ray, T rbx, T rby, T v0x, T v0y, T l0, T ks, T kg, T kr) {
  const FullAngles<S> f = full_angles(cha, sha, chb, shb);
  return hinge_grad<S, T>(f.c_a, f.s_a, f.c_b, f.s_b, f.cw, f.sw, uax, uay, ubx, uby, phi, cax, cay, cbx, cby, rax, ray, rbx, rby,
                          v0x, v0y, l0, ks, kg, kr);
}

// Add hinge h's generalised forces Q = -dE/dq of design b to the rows of its blocks a and b (fa, fb:
// (3, B) rows each). Pointers to the batch-last rows the hinge reads: half angles cs (2, B), states u
// (3, B), centroids c (2, B), reference arms r (2, B), v0 (2, B), and its parameters l0, ks, kg, kr (B).
template <typename T>
METAROBO_INLINE void add_forces(int64_t b, int64_t B, const T* csa, const T* csb, const T* ua, const T* ub, const T* ca, const T* cb,
                       const T* ra, const T* rb, const T* w0, const T* l0, const T* ks, const T* kg, const T* kr, T* fa, T* fb) {
  const HingeGrad<T> g = hinge_grad_half<T, T>(csa[b], csa[B + b], csb[b], csb[B + b], ua[b], ua[B + b], ub[b], ub[B + b],
                                               ub[2 * B + b] - ua[2 * B + b], ca[b], ca[B + b], cb[b], cb[B + b], ra[b],
                                               ra[B + b], rb[b], rb[B + b], w0[b], w0[B + b], l0[b], ks[b], kg[b], kr[b]);
  fa[b] -= g.ux;
  fa[B + b] -= g.uy;
  fa[2 * B + b] -= g.ta;
  fb[b] += g.ux;
  fb[B + b] += g.uy;
  fb[2 * B + b] -= g.tb;
}

// The effect (effect.h): every hinge of the model's (H, 4) index (a, p, b, q), forward and reverse.
struct Effect : metarobo_effect::Base {
  static constexpr const char* name = "hinges";

  template <typename In, typename D>
  static void bind(In& in, D&) {
    const auto& M = in.M;
    in.check(in.p.v0, "v0", {M.H, 2, M.B});
    for (const auto* t : {&in.p.l0, &in.p.ks, &in.p.kg, &in.p.kr}) in.check(*t, "hinge parameters", {M.H, M.B});
  }

  // the batch rows hinge h reads: its two corners' reference arms, the blocks' centroids, states and
  // half angles, and its own parameters
  template <typename T>
  struct Rows {
    int64_t a, b, p, q;
    const T *ra, *rb, *ca, *cb, *ua, *ub, *csa, *csb, *w0, *l0, *ks, *kg, *kr;
  };
  template <typename M, typename T>
  static METAROBO_INLINE Rows<T> rows(const M& m, int64_t h, const T* q, const T* cs) {
    const int64_t B = m.B;
    const int64_t a = m.hinges[h * 4], p = m.hinges[h * 4 + 1], b = m.hinges[h * 4 + 2], qc = m.hinges[h * 4 + 3];
    return {a, b, p, qc, m.prm.arms0 + (a * 4 + p) * 2 * B, m.prm.arms0 + (b * 4 + qc) * 2 * B, m.prm.centroids + a * 2 * B,
            m.prm.centroids + b * 2 * B, q + a * 3 * B, q + b * 3 * B, cs + a * 2 * B, cs + b * 2 * B, m.prm.v0 + h * 2 * B,
            m.prm.l0 + h * B, m.prm.ks + h * B, m.prm.kg + h * B, m.prm.kr + h * B};
  }

  template <typename M, typename D, typename T>
  static void forces(const M& m, const D&, const T* q, const T* cs, const T*, T* Q) {
    const int64_t B = m.B;
    for (int64_t h = 0; h < m.H; ++h) {
      const Rows<T> r = rows(m, h, q, cs);
      const T *ra = r.ra, *rb = r.rb, *ca = r.ca, *cb = r.cb, *ua = r.ua, *ub = r.ub, *csa = r.csa, *csb = r.csb, *w0 = r.w0;
      const T *l0 = r.l0, *ks = r.ks, *kg = r.kg, *kr = r.kr;
      T* fa = Q + r.a * 3 * B;
      T* fb = Q + r.b * 3 * B;
#pragma omp simd
      for (int64_t b = 0; b < B; ++b) {
        add_forces(b, B, csa, csb, ua, ub, ca, cb, ra, rb, w0, l0, ks, kg, kr, fa, fb);
      }
    }
  }

  // gq -= eps(dE/dq), parameter cotangents -= eps(dE/dparam), q seeded with w (on the seeded rows)
  template <typename M, typename D, typename T, typename G>
  static void forces_vjp(const M& m, const D&, const T* q, const T* cs, const T*, const T* w, const G& gr) {
    using metarobo_dual::Dual;
    const int64_t B = m.B;
    T* gq = gr.gq;
    for (int64_t h = 0; h < m.H; ++h) {
      const Rows<T> r = rows(m, h, q, cs);
      const T *ra = r.ra, *rb = r.rb, *ca = r.ca, *cb = r.cb, *ua = r.ua, *ub = r.ub, *csa = r.csa, *csb = r.csb, *w0 = r.w0;
      const T *l0 = r.l0, *ks = r.ks, *kg = r.kg, *kr = r.kr;
      const int64_t a = r.a, bb = r.b, p = r.p, qc = r.q;
      const bool fa[3] = {bool(m.seeded[a * 3]), bool(m.seeded[a * 3 + 1]), bool(m.seeded[a * 3 + 2])};
      const bool fb[3] = {bool(m.seeded[bb * 3]), bool(m.seeded[bb * 3 + 1]), bool(m.seeded[bb * 3 + 2])};
      const T* wa = w + a * 3 * B;
      const T* wb = w + bb * 3 * B;
      T* ga = gq + a * 3 * B;
      T* gb = gq + bb * 3 * B;
      T* gca = gr.p.centroids + a * 2 * B;
      T* gcb = gr.p.centroids + bb * 2 * B;
      T* gra = gr.p.arms0 + (a * 4 + p) * 2 * B;
      T* grb = gr.p.arms0 + (bb * 4 + qc) * 2 * B;
      T* gv0 = gr.p.v0 + h * 2 * B;
      T *gl0 = gr.p.l0 + h * B, *gks = gr.p.ks + h * B, *gkg = gr.p.kg + h * B, *gkr = gr.p.kr + h * B;
#pragma omp simd
      for (int64_t b = 0; b < B; ++b) {
        using DT = Dual<T>;
        const T dax = fa[0] ? wa[b] : T(0), day = fa[1] ? wa[B + b] : T(0), dat = fa[2] ? wa[2 * B + b] : T(0);
        const T dbx = fb[0] ? wb[b] : T(0), dby = fb[1] ? wb[B + b] : T(0), dbt = fb[2] ? wb[2 * B + b] : T(0);
        const DT cha{csa[b], -csa[B + b] * T(0.5) * dat}, sha{csa[B + b], csa[b] * T(0.5) * dat};
        const DT chb{csb[b], -csb[B + b] * T(0.5) * dbt}, shb{csb[B + b], csb[b] * T(0.5) * dbt};
        const HingeGrad<DT> g = hinge_grad_half<DT, T>(
            cha, sha, chb, shb, DT{ua[b], dax}, DT{ua[B + b], day}, DT{ub[b], dbx}, DT{ub[B + b], dby},
            DT{ub[2 * B + b] - ua[2 * B + b], dbt - dat}, ca[b], ca[B + b], cb[b], cb[B + b], ra[b], ra[B + b], rb[b],
            rb[B + b], w0[b], w0[B + b], l0[b], ks[b], kg[b], kr[b]);
        ga[b] -= g.ux.e;
        ga[B + b] -= g.uy.e;
        ga[2 * B + b] -= g.ta.e;
        gb[b] += g.ux.e;
        gb[B + b] += g.uy.e;
        gb[2 * B + b] -= g.tb.e;
        gca[b] -= g.ux.e;
        gca[B + b] -= g.uy.e;
        gcb[b] += g.ux.e;
        gcb[B + b] += g.uy.e;
        gra[b] -= g.rax.e;
        gra[B + b] -= g.ray.e;
        grb[b] -= g.rbx.e;
        grb[B + b] -= g.rby.e;
        gv0[b] -= g.v0x.e;
        gv0[B + b] -= g.v0y.e;
        gl0[b] -= g.l0.e;
        gks[b] -= g.ks.e;
        gkg[b] -= g.kg.e;
        gkr[b] -= g.kr.e;
      }
    }
  }
};

}  // namespace metarobo_hinge
