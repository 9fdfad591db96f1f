// Struts (body-mounted actuators; metarobo/dofs.py, metarobo/actuation.py), written once: the three laws
// below (drift of the angle, placement of the two blocks, reduction of their forces to the strut's
// coordinates) are templated on the scalar; the World members run them on plain numbers forward and on
// dual numbers in the reverse sweep (metarobo_dual::vjp: one evaluation per input, a strut has few).
// Per strut the integrated coordinates are the angle psi and, unless the midpoint is pinned, the
// centre displacement c (cx, cy); they are extra state rows after the 3n block rows. The x, y rows of its
// two blocks a, b are derived each step:
//   L = L0 + s(t), e = R(psi) e0, ua = c0 + c - wa L e - xa, ub = c0 + c + wb L e - xb, c0 = wa xa + wb xb,
// and their velocities cd -/+ w (Ld e + L psid ep), ep = (-e_y, e_x). The generalised forces are
// Q_c = fa + fb and Q_psi = L ep . (wb fb - wa fa), the derived rows' forces f with their ground damping
// (ground_damping.h). The psi coordinate's mass mr L^2 varies with time: the drift divides by it at
// t + h/2, velocities at t + h.
#pragma once

#include "dual.h"
#include "effect.h"
#include "ground_damping.h"

// slots (world tensors): the index strut_index (S, 4) int64 (block a, block b, pinned, first state row),
// the stacked strut (S, kRows, B) with rows weights wa, wb, rest length l0 (mm), direction e0 (2),
// reference centroids xa, xb (2 each, mm), reduced mass mr and total mass mt (Mg), and the signals
// strut_signals (steps, S, 3, B), filled at run time (metarobo/native/verlet.py)
#define METAROBO_STRUT_SLOTS(P, W, R, C) W(strut_index) W(strut) W(strut_signals) R(WA, wa) R(WB, wb) R(L0, l0) R(E0X, e0x) \
  R(E0Y, e0y) R(XAX, xax) R(XAY, xay) R(XBX, xbx) R(XBY, xby) R(MR, mr) R(MT, mt)

namespace metarobo_strut {
METAROBO_ROWS(METAROBO_STRUT_SLOTS)
}  // namespace metarobo_strut

#include "world.h"

namespace metarobo_strut {

// drift: dq_psi = h p_half / (mr L(t + h/2)^2), L = l0 + s(t + h/2)
enum DriftIn { D_PH, D_H, D_MR, D_L0, D_SM, kDriftIn };
template <typename S>
METAROBO_INLINE void drift(const S* x, S* dq) {
  const S L = x[D_L0] + x[D_SM];
  dq[0] = x[D_H] * x[D_PH] / (x[D_MR] * L * L);
}

// placement of the two blocks: state (cos and sin of psi, c), momenta p_pred (psi, c), the strut's
// parameters, s and its rate (psi enters through its cosine and sine: no trigonometry per dual evaluation)
enum PlaceIn { P_COS, P_SIN, P_CX, P_CY, P_PPSI, P_PCX, P_PCY, P_WA, P_WB, P_L0, P_E0X, P_E0Y, P_XAX, P_XAY, P_XBX, P_XBY, P_MR, P_MT,
               P_S, P_SD, kPlaceIn };
enum PlaceOut { P_UAX, P_UAY, P_UBX, P_UBY, P_VAX, P_VAY, P_VBX, P_VBY, kPlaceOut };
template <typename S, typename T>
METAROBO_INLINE void place(const S* x, bool pinned, bool vel, S* u) {
  const S c = x[P_COS], sn = x[P_SIN];
  const S ex = c * x[P_E0X] - sn * x[P_E0Y], ey = sn * x[P_E0X] + c * x[P_E0Y];
  const S L = x[P_L0] + x[P_S];
  const S cx = pinned ? metarobo_dual::lift<S>(T(0)) : x[P_CX], cy = pinned ? metarobo_dual::lift<S>(T(0)) : x[P_CY];
  const S wa = x[P_WA], wb = x[P_WB];
  const S c0x = wa * x[P_XAX] + wb * x[P_XBX], c0y = wa * x[P_XAY] + wb * x[P_XBY];
  u[P_UAX] = c0x + cx - wa * (L * ex) - x[P_XAX];
  u[P_UAY] = c0y + cy - wa * (L * ey) - x[P_XAY];
  u[P_UBX] = c0x + cx + wb * (L * ex) - x[P_XBX];
  u[P_UBY] = c0y + cy + wb * (L * ey) - x[P_XBY];
  if (!vel) return;
  const S psid = x[P_PPSI] / (x[P_MR] * L * L);
  const S cdx = pinned ? metarobo_dual::lift<S>(T(0)) : x[P_PCX] / x[P_MT], cdy = pinned ? metarobo_dual::lift<S>(T(0)) : x[P_PCY] / x[P_MT];
  const S rdx = x[P_SD] * ex + (L * psid) * -ey, rdy = x[P_SD] * ey + (L * psid) * ex;
  u[P_VAX] = cdx - wa * rdx;
  u[P_VAY] = cdy - wa * rdy;
  u[P_VBX] = cdx + wb * rdx;
  u[P_VBY] = cdy + wb * rdy;
}

// reduction: the derived rows' forces (without their damping), velocities and ground damping, cos and
// sin of psi, the parameters the reduction reads, s
enum ReduceIn { R_FAX, R_FAY, R_FBX, R_FBY, R_VAX, R_VAY, R_VBX, R_VBY, R_CAX, R_CAY, R_CBX, R_CBY, R_COS, R_SIN, R_WA, R_WB, R_L0,
                R_E0X, R_E0Y, R_S, kReduceIn };
enum ReduceOut { R_QCX, R_QCY, R_QPSI, kReduceOut };
template <typename S, typename T>
METAROBO_INLINE void reduce(const S* x, bool damped, S* o) {
  S fax = x[R_FAX], fay = x[R_FAY], fbx = x[R_FBX], fby = x[R_FBY];
  if (damped) {
    fax = fax + metarobo_damping::force(x[R_CAX], x[R_VAX]);
    fay = fay + metarobo_damping::force(x[R_CAY], x[R_VAY]);
    fbx = fbx + metarobo_damping::force(x[R_CBX], x[R_VBX]);
    fby = fby + metarobo_damping::force(x[R_CBY], x[R_VBY]);
  }
  const S c = x[R_COS], sn = x[R_SIN];
  const S ex = c * x[R_E0X] - sn * x[R_E0Y], ey = sn * x[R_E0X] + c * x[R_E0Y];
  const S L = x[R_L0] + x[R_S];
  const S rx = x[R_WB] * fbx - x[R_WA] * fax, ry = x[R_WB] * fby - x[R_WA] * fay;
  o[R_QCX] = fax + fbx;
  o[R_QCY] = fay + fby;
  o[R_QPSI] = L * (-ey * rx + ex * ry);
}

}  // namespace metarobo_strut

namespace metarobo_world {

// strut k's rows: blocks a, b, pinned, the centre's row (its first) and psi's row
struct StrutRows {
  int64_t a, b, pinned, row, rpsi;
};
METAROBO_INLINE StrutRows strut_rows(const int64_t* sidx, int64_t k) {
  const int64_t* ix = sidx + 4 * k;
  return {ix[0], ix[1], ix[2], ix[3], ix[3] + (ix[2] ? 0 : 2)};
}

// the drift's inputs of strut k, design b
template <typename T>
METAROBO_INLINE void drift_inputs(const World<T>& W, int64_t k, const T* ph, const T* sig, T h, int64_t b, T* x) {
  using namespace metarobo_strut;
  const int64_t B = W.B;
  x[D_PH] = ph[strut_rows(W.sidx, k).rpsi * B + b];
  x[D_H] = h;
  x[D_MR] = W.prm(k, MR)[b];
  x[D_L0] = W.prm(k, L0)[b];
  x[D_SM] = sig[(k * 3 + S_MID) * B + b];
}

// the placement's inputs of strut k, design b (state q, momenta pp)
template <typename T>
METAROBO_INLINE void place_inputs(const World<T>& W, int64_t k, const T* q, const T* pp, const T* sig, int64_t b, T* x) {
  using namespace metarobo_strut;
  const int64_t B = W.B;
  const StrutRows r = strut_rows(W.sidx, k);
  x[P_COS] = metarobo_vm::vcos(q[r.rpsi * B + b]);
  x[P_SIN] = metarobo_vm::vsin(q[r.rpsi * B + b]);
  x[P_PPSI] = pp ? pp[r.rpsi * B + b] : T(0);
  x[P_CX] = r.pinned ? T(0) : q[r.row * B + b];
  x[P_CY] = r.pinned ? T(0) : q[(r.row + 1) * B + b];
  x[P_PCX] = r.pinned || !pp ? T(0) : pp[r.row * B + b];
  x[P_PCY] = r.pinned || !pp ? T(0) : pp[(r.row + 1) * B + b];
  const int ids[] = {WA, WB, L0, E0X, E0Y, XAX, XAY, XBX, XBY, MR, MT};
  for (int i = 0; i < kRows; ++i) x[P_WA + i] = W.prm(k, ids[i])[b];
  x[P_S] = sig[(k * 3 + S_END) * B + b];
  x[P_SD] = sig[(k * 3 + SD_END) * B + b];
}

// the reduction's inputs of strut k, design b: F, Vd the derived rows' forces (undamped) and velocities (4, B)
template <typename T>
METAROBO_INLINE void reduce_inputs(const World<T>& W, int64_t k, const T* q, const T* sig, const T* F, const T* Vd, int64_t b, T* x) {
  using namespace metarobo_strut;
  const int64_t B = W.B;
  for (int d = 0; d < 4; ++d) {
    x[R_FAX + d] = F[d * B + b];
    x[R_VAX + d] = Vd ? Vd[d * B + b] : T(0);
    x[R_CAX + d] = W.sdamp ? W.sdamp[(k * 4 + d) * B + b] : T(0);
  }
  x[R_COS] = metarobo_vm::vcos(q[strut_rows(W.sidx, k).rpsi * B + b]);
  x[R_SIN] = metarobo_vm::vsin(q[strut_rows(W.sidx, k).rpsi * B + b]);
  const int ids[] = {WA, WB, L0, E0X, E0Y};
  for (int i = 0; i < 5; ++i) x[R_WA + i] = W.prm(k, ids[i])[b];
  x[R_S] = sig[(k * 3 + S_END) * B + b];
}

// psi rows: q += h p_half / (mr L(t + h/2)^2)
template <typename T>
inline void World<T>::drift(const T* ph, const T* sig, T h, T* q) const {
  for (int64_t k = 0; k < S; ++k) {
    const int64_t r = strut_rows(sidx, k).rpsi * B;
#pragma omp simd
    for (int64_t b = 0; b < B; ++b) {
      T x[metarobo_strut::kDriftIn], dq;
      drift_inputs(*this, k, ph, sig, h, b, x);
      metarobo_strut::drift(x, &dq);
      q[r + b] += dq;
    }
  }
}

// the derived x, y rows of the strut blocks (and, with velocities, their rates into V from p_pred)
template <typename T>
inline void World<T>::place(const T* sig, const T* pp, T* q) const {
  using namespace metarobo_strut;
  const bool vel = velocities;
  for (int64_t k = 0; k < S; ++k) {
    const StrutRows r = strut_rows(sidx, k);
    T *ua = q + r.a * 3 * B, *ub = q + r.b * 3 * B, *va = V.data() + r.a * 3 * B, *vb = V.data() + r.b * 3 * B;
#pragma omp simd
    for (int64_t b = 0; b < B; ++b) {
      T x[kPlaceIn], u[kPlaceOut];
      place_inputs(*this, k, q, vel ? pp : nullptr, sig, b, x);
      metarobo_strut::place<T, T>(x, r.pinned, vel, u);
      ua[b] = u[P_UAX];
      ua[B + b] = u[P_UAY];
      ub[b] = u[P_UBX];
      ub[B + b] = u[P_UBY];
      if (vel) {
        va[b] = u[P_VAX];
        va[B + b] = u[P_VAY];
        vb[b] = u[P_VBX];
        vb[B + b] = u[P_VBY];
      }
    }
  }
}

// the struts' generalised forces from the forces on their derived rows (the other effects', in Q) into
// their state rows, the strut-row ground damping applied; keeps the undamped forces in last_F
template <typename T>
inline void World<T>::strut_forces(const T* q, const T* sig, T* Q) const {
  using namespace metarobo_strut;
  const bool damped = velocities && sdamp;
  for (int64_t k = 0; k < S; ++k) {
    const StrutRows r = strut_rows(sidx, k);
    T* lf = last_F.data() + k * 4 * B;
    T* vd = Vk.data() + k * 4 * B;
    for (int d = 0; d < 2; ++d)
      for (int64_t b = 0; b < B; ++b) {
        lf[d * B + b] = Q[(r.a * 3 + d) * B + b];
        lf[(2 + d) * B + b] = Q[(r.b * 3 + d) * B + b];
        vd[d * B + b] = V[(r.a * 3 + d) * B + b];
        vd[(2 + d) * B + b] = V[(r.b * 3 + d) * B + b];
      }
#pragma omp simd
    for (int64_t b = 0; b < B; ++b) {
      T x[kReduceIn], o[kReduceOut];
      reduce_inputs(*this, k, q, sig, lf, damped ? vd : nullptr, b, x);
      metarobo_strut::reduce<T, T>(x, damped, o);
      if (!r.pinned) {
        Q[r.row * B + b] = o[R_QCX];
        Q[(r.row + 1) * B + b] = o[R_QCY];
      }
      Q[r.rpsi * B + b] = o[R_QPSI];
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

// Part 1, before the force VJP: the reverse of the reduction. Given the cotangent w of f on the strut
// rows, write the seeds of the derived rows' (undamped) forces into ws (block rows of a and b); add the
// damping, parameter and signal cotangents into gdamp, gprm, gsig and the derived velocities' into g_V;
// keep psi's in g_e (S, B) for place_vjp. F, Vd: the step's recorded undamped forces and velocities of
// the derived rows (S, 4, B); q: its state.
template <typename T>
inline void World<T>::reduce_vjp(const T* q, const T* sig, const T* F, const T* Vd, const T* w, T* ws, T* gprm, T* gdamp, T* gsig) const {
  using namespace metarobo_strut;
  using D = metarobo_dual::Dual<T>;
  const bool damped = velocities && sdamp;
  bool active[kReduceIn];
  for (int j = 0; j < kReduceIn; ++j) active[j] = damped || j < R_VAX || j >= R_COS;
  auto law = [&](const D* x, D* y) { metarobo_strut::reduce<D, T>(x, damped, y); };
  for (int64_t k = 0; k < S; ++k) {
    const StrutRows r = strut_rows(sidx, k);
    for (int64_t b = 0; b < B; ++b) {
      T x[kReduceIn], g[kReduceIn];
      reduce_inputs(*this, k, q, sig, F + k * 4 * B, damped ? Vd + k * 4 * B : nullptr, b, x);
      const T wk[kReduceOut] = {r.pinned ? T(0) : w[r.row * B + b], r.pinned ? T(0) : w[(r.row + 1) * B + b], w[r.rpsi * B + b]};
      metarobo_dual::vjp<kReduceIn, kReduceOut>(law, x, wk, active, g);
      const int64_t rows[4] = {r.a * 3, r.a * 3 + 1, r.b * 3, r.b * 3 + 1};
      for (int d = 0; d < 4; ++d) {
        ws[rows[d] * B + b] = g[R_FAX + d];
        if (damped) {
          g_V[rows[d] * B + b] += g[R_VAX + d];
          gdamp[(k * 4 + d) * B + b] += g[R_CAX + d];
        }
      }
      g_e[k * B + b] = x[R_COS] * g[R_SIN] - x[R_SIN] * g[R_COS];  // d(cos, sin)/dpsi = (-sin, cos)
      const int ids[] = {WA, WB, L0, E0X, E0Y};
      for (int i = 0; i < 5; ++i) gprm[(k * kRows + ids[i]) * B + b] += g[R_WA + i];
      gsig[(k * 3 + S_END) * B + b] += g[R_S];
    }
  }
}

// Part 2, after the force VJP: the reverse of the placement. gq holds the cotangents of every block row
// (the derived ones included) and g_V those of the derived velocities: carry them to the strut rows'
// state (into gq, with psi's from the reduction) and p_pred (into gpp), the parameters and the signals.
template <typename T>
inline void World<T>::place_vjp(const T* q, const T* pp, const T* sig, T* gq, T* gpp, T* gprm, T* gsig) const {
  using namespace metarobo_strut;
  using D = metarobo_dual::Dual<T>;
  const bool vel = velocities;
  for (int64_t k = 0; k < S; ++k) {
    const StrutRows r = strut_rows(sidx, k);
    bool active[kPlaceIn];
    for (int j = 0; j < kPlaceIn; ++j) {
      const bool rate = j == P_PPSI || j == P_PCX || j == P_PCY || j == P_MR || j == P_MT || j == P_SD;
      const bool centre = j == P_CX || j == P_CY || j == P_PCX || j == P_PCY;
      active[j] = (vel || !rate) && !(r.pinned && centre);
    }
    auto law = [&](const D* x, D* y) { metarobo_strut::place<D, T>(x, r.pinned, vel, y); };
    const int64_t rows[4] = {r.a * 3, r.a * 3 + 1, r.b * 3, r.b * 3 + 1};
    for (int64_t b = 0; b < B; ++b) {
      T x[kPlaceIn], g[kPlaceIn], wk[kPlaceOut];
      place_inputs(*this, k, q, vel ? pp : nullptr, sig, b, x);
      for (int d = 0; d < 4; ++d) {
        wk[P_UAX + d] = gq[rows[d] * B + b];
        wk[P_VAX + d] = vel ? g_V[rows[d] * B + b] : T(0);
      }
      metarobo_dual::vjp<kPlaceIn, kPlaceOut>(law, x, wk, active, g);
      gq[r.rpsi * B + b] += x[P_COS] * g[P_SIN] - x[P_SIN] * g[P_COS] + g_e[k * B + b];
      if (!r.pinned) {
        gq[r.row * B + b] += g[P_CX];
        gq[(r.row + 1) * B + b] += g[P_CY];
      }
      if (vel) {
        gpp[r.rpsi * B + b] += g[P_PPSI];
        if (!r.pinned) {
          gpp[r.row * B + b] += g[P_PCX];
          gpp[(r.row + 1) * B + b] += g[P_PCY];
        }
      }
      const int ids[] = {WA, WB, L0, E0X, E0Y, XAX, XAY, XBX, XBY, MR, MT};
      for (int i = 0; i < kRows; ++i) gprm[(k * kRows + ids[i]) * B + b] += g[P_WA + i];
      gsig[(k * 3 + S_END) * B + b] += g[P_S];
      gsig[(k * 3 + SD_END) * B + b] += g[P_SD];
    }
  }
}

// Reverse of drift(): gz holds the cotangent of the new psi rows. Their p_half = p + h/2 f: its cotangent
// goes into gp and, times h/2, into gf; the mass and signal cotangents into gprm, gsig; and the step
// length's explicit one into gh (B; null: not asked).
template <typename T>
inline void World<T>::drift_vjp(const T* ph, const T* sig, T h, const T* gz, T* gp, T* gf, T* gprm, T* gsig, T* gh) const {
  using namespace metarobo_strut;
  using D = metarobo_dual::Dual<T>;
  auto law = [](const D* x, D* y) { metarobo_strut::drift(x, y); };
  for (int64_t k = 0; k < S; ++k) {
    const int64_t r = strut_rows(sidx, k).rpsi * B;
    for (int64_t b = 0; b < B; ++b) {
      T x[kDriftIn], g[kDriftIn];
      drift_inputs(*this, k, ph, sig, h, b, x);
      metarobo_dual::vjp<kDriftIn, 1>(law, x, gz + r + b, nullptr, g);
      gp[r + b] += g[D_PH];
      gf[r + b] += T(0.5) * h * g[D_PH];
      if (gh) gh[b] += g[D_H];
      gprm[(k * kRows + MR) * B + b] += g[D_MR];
      gprm[(k * kRows + L0) * B + b] += g[D_L0];
      gsig[(k * 3 + S_MID) * B + b] += g[D_SM];
    }
  }
}

}  // namespace metarobo_world

namespace metarobo_strut {

// The effect (effect.h): the slots, their checks and the strut state rows. Struts are special: they
// integrate their own rows (World::drift, place, and the reduction strut_forces of the other effects'
// forces), which the Verlet step calls explicitly around the registered force loop (verlet_adjoint.cpp).
struct Effect : metarobo_effect::Base {
  static constexpr const char* name = "strut";

  // the strut rows after the 3n block rows: 1 (psi) for a pinned strut, else 3 (c, psi)
  template <typename In>
  static int64_t extra_rows(const In& in) {
    if (!in.has_world) return 0;
    const auto& sidx = in.w.strut_index;
    in.require(in.is_index(sidx, 4), "metarobo::verlet_run: strut index must be a contiguous (S, 4) int64 tensor");
    const int64_t* ix = sidx.template data_ptr<int64_t>();
    int64_t rows = 0;
    for (int64_t k = 0; k < sidx.size(0); ++k) rows += ix[4 * k + 2] ? 1 : 3;
    return rows;
  }

  template <typename In, typename D>
  static void bind(In& in, D&) {
    if (!in.has_world) return;
    auto& M = in.M;
    auto& W = M.world;
    using T = typename decltype(W.V)::value_type;
    const int64_t S = in.w.strut_index.size(0), B = M.B;
    W.S = S;
    if (!S) return;
    W.sidx = in.w.strut_index.template data_ptr<int64_t>();
    in.check(in.w.strut, "strut parameters", {S, int64_t(kRows), B});
    in.check(in.w.strut_signals, "strut signals", {in.total_steps, S, 3, B});
    W.sprm = in.w.strut.template data_ptr<T>();
    W.sig = in.w.strut_signals.template data_ptr<T>();
    int64_t row = 3 * M.n;
    for (int64_t k = 0; k < S; ++k) {
      const int64_t* ix = W.sidx + 4 * k;
      in.require(ix[0] >= 0 && ix[0] < M.n && ix[1] >= 0 && ix[1] < M.n && ix[0] != ix[1] && ix[3] == row,
                 "metarobo::verlet_run: strut ", k, " has bad blocks or state row");
      for (int64_t r : {ix[0] * 3, ix[0] * 3 + 1, ix[1] * 3, ix[1] * 3 + 1})
        in.require(!M.free_row[r], "metarobo::verlet_run: strut ", k, " drives a free DOF (row ", r, ")");
      const int64_t psi = row + (ix[2] ? 0 : 2);
      in.require(bool(M.free_row[psi]), "metarobo::verlet_run: strut ", k, " state rows are not in free_idx");
      std::fill(M.inv_m.begin() + psi * B, M.inv_m.begin() + (psi + 1) * B, T(0));  // drift() divides by mr L^2
      for (int64_t r : {ix[0] * 3, ix[0] * 3 + 1, ix[1] * 3, ix[1] * 3 + 1}) M.seeded[r] = 1;
      row += ix[2] ? 1 : 3;
    }
    in.require(row == M.R, "metarobo::verlet_run: the strut rows do not fill the state");
  }
};

}  // namespace metarobo_strut
