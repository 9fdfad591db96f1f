// The hinge law (metarobo/effects/hinges.py), written once: one hinge's energy gradient over the DOFs
// and the parameters, templated on the state's scalar S (T: the forces of the forward run and of the
// batched pair kernel; Dual<T>: the adjoint's Hessian-vector products). Per hinge from corner p of block
// a to corner q of block b:
//   E = 1/2 ks (|v| - l0)^2 + 1/2 kg gamma^2 + 1/2 kr phi^2, v = (cb + ub + R_b rb) - (ca + ua + R_a ra),
//   gamma = atan2(w x v, w . v), w = R((theta_a + theta_b)/2) v0, phi = theta_b - theta_a, kg = k_shear l0^2.
#pragma once

#include <cstdint>

#include "dual.h"

namespace metarobo_hinge {

template <typename S>
struct HingeGrad {
  S ux, uy, ta;      // dE/d(u_a) = -dE/d(u_b) = dE/dc_a and dE/dtheta_a
  S tb;              // dE/dtheta_b
  S rax, ray, rbx, rby, v0x, v0y, l0, ks, kg, kr;  // dE/d(parameters)
};

// c_a, s_a, c_b, s_b: cos, sin of theta_a, theta_b; cw, sw: of (theta_a + theta_b)/2; u: the blocks'
// displacements; phi = theta_b - theta_a; then the hinge's centroids, arms, v0 and stiffness
template <typename S, typename T>
METAROBO_INLINE HingeGrad<S> hinge_grad(S c_a, S s_a, S c_b, S s_b, S cw, S sw, S uax, S uay, S ubx, S uby, S phi, T cax, T cay,
                               T cbx, T cby, T rax, T ray, T rbx, T rby, T v0x, T v0y, T l0, T ks, T kg, T kr) {
  using metarobo_dual::datan2;
  using metarobo_dual::dsqrt;
  const S rpx = c_a * rax - s_a * ray, rpy = s_a * rax + c_a * ray;
  const S rqx = c_b * rbx - s_b * rby, rqy = s_b * rbx + c_b * rby;
  // the torch path's association (corner = (centroid + u) + arm): a design at rest then has v = v0
  // exactly, and so no forces
  const S vx = ((cbx + ubx) + rqx) - ((cax + uax) + rpx);
  const S vy = ((cby + uby) + rqy) - ((cay + uay) + rpy);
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

// The same from the half angles of the two blocks (cha = cos(theta_a/2), ...), as every caller keeps
// them: cos/sin of the angles and of their mean follow without further trigonometry.
template <typename S, typename T>
METAROBO_INLINE HingeGrad<S> hinge_grad_half(S cha, S sha, S chb, S shb, S uax, S uay, S ubx, S uby, S phi, T cax, T cay, T cbx,
                                    T cby, T rax, T ray, T rbx, T rby, T v0x, T v0y, T l0, T ks, T kg, T kr) {
  return hinge_grad<S, T>(cha * cha - sha * sha, T(2) * cha * sha, chb * chb - shb * shb, T(2) * chb * shb,
                          cha * chb - sha * shb, sha * chb + cha * shb, uax, uay, ubx, uby, phi, cax, cay, cbx, cby, rax,
                          ray, rbx, rby, v0x, v0y, l0, ks, kg, kr);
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

}  // namespace metarobo_hinge
