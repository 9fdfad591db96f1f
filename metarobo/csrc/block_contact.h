// Block-to-block contact (metarobo/effects/block_contact.py), written once: the generalised forces of one
// block corner inside another block, templated on the scalar (plain numbers in the forward run, dual
// numbers in the reverse sweep: Effect::forces_vjp, metarobo_dual::vjp). For every candidate pair (a, b)
// each corner of a is tested against the quad of b and each corner of b against a: its depth is the
// smallest inward distance to the quad's four edges (d > 0 only inside all four), the normal that edge's
// inward normal n; the floor's penalty law (floor.h) gives f = k (d^2 / (2 delta) up to delta, d - delta/2
// beyond), the corner gets -f n and the other block +f n at the corner's location.
#pragma once

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <vector>

#include "dual.h"
#include "effect.h"
#include "floor.h"

// slots: the stiffness bc_k (1, B) (N/mm per corner), the candidate pairs' block ids bc_pairs (P, 2, B) as
// numbers (the same for every design); constant: the smoothing depth bc_delta (mm)
#define METAROBO_BLOCK_CONTACT_SLOTS(P, W, R, C) P(bc_k) P(bc_pairs) C(BC_DELTA, bc_delta)

namespace metarobo_block_contact {

// one corner-edge contact's inputs: the corner's block i: ux, uy (mm), half angles cos, sin (theta/2);
// the quad's block j: the same; the reference centroids of i and j (mm); the corner's reference arm and
// the reference arms of the edge's two corners (CCW: from r0 to r1) (mm); the stiffness k (N/mm)
enum In { UIX, UIY, CHI, SHI, UJX, UJY, CHJ, SHJ, CIX, CIY, CJX, CJY, RX, RY, R0X, R0Y, R1X, R1Y, K, kIn };
// its outputs: the generalised forces of blocks i and j (N, N, N mm)
enum Out { QIX, QIY, QIT, QJX, QJY, QJT, kOut };

// the geometry of a corner against one edge: the corner's rotated arm (ax, ay), its position from j's
// centroid (lx, ly) and the edge's inward unit normal (nx, ny) (mm, mm, 1); returns the depth (mm)
template <typename S>
struct Geometry {
  S ax, ay, lx, ly, nx, ny;
};
template <typename S>
METAROBO_INLINE S depth(const S* x, Geometry<S>& g) {
  using metarobo_dual::dsqrt;
  using T = decltype(metarobo_dual::value(x[0]));
  const S coi = x[CHI] * x[CHI] - x[SHI] * x[SHI], sii = (x[CHI] + x[CHI]) * x[SHI];
  const S coj = x[CHJ] * x[CHJ] - x[SHJ] * x[SHJ], sij = (x[CHJ] + x[CHJ]) * x[SHJ];
  g.ax = coi * x[RX] - sii * x[RY];
  g.ay = sii * x[RX] + coi * x[RY];
  const S gx = x[CJX] + x[UJX], gy = x[CJY] + x[UJY];  // j's centroid
  g.lx = ((x[CIX] + x[UIX]) + g.ax) - gx;
  g.ly = ((x[CIY] + x[UIY]) + g.ay) - gy;
  const S a0x = coj * x[R0X] - sij * x[R0Y], a0y = sij * x[R0X] + coj * x[R0Y];
  const S ex = (coj * x[R1X] - sij * x[R1Y]) - a0x, ey = (sij * x[R1X] + coj * x[R1Y]) - a0y;
  const S inv_len = T(1) / dsqrt(ex * ex + ey * ey);
  g.nx = (T(0) - ey) * inv_len;
  g.ny = ex * inv_len;
  return g.nx * (g.lx - a0x) + g.ny * (g.ly - a0y);
}

template <typename S, typename T>
METAROBO_INLINE void corner_edge(const S* x, T delta, T inv_delta, S* q) {
  Geometry<S> g;
  const S f = x[K] * metarobo_floor::penalty(depth(x, g), delta, inv_delta);
  const S fx = T(0) - f * g.nx, fy = T(0) - f * g.ny;  // on the corner of i
  q[QIX] = fx;
  q[QIY] = fy;
  q[QIT] = g.ax * fy - g.ay * fx;
  q[QJX] = T(0) - fx;
  q[QJY] = T(0) - fy;
  q[QJT] = g.ly * fx - g.lx * fy;
}

// The inputs x of corner c of block i against block j, design b: whether the corner is inside j's quad,
// and then the nearest edge (from j's corner edge to edge + 1) and its inputs in x
template <typename T>
METAROBO_INLINE bool nearest_edge(int64_t B, const T* q, const T* cs, const T* arms0, const T* centroids, const T* k, int64_t i,
                                  int64_t j, int c, int64_t b, T* x, int& edge) {
  const int64_t bi = i * 3 * B, bj = j * 3 * B;
  x[UIX] = q[bi + b];
  x[UIY] = q[bi + B + b];
  x[CHI] = cs[i * 2 * B + b];
  x[SHI] = cs[(i * 2 + 1) * B + b];
  x[UJX] = q[bj + b];
  x[UJY] = q[bj + B + b];
  x[CHJ] = cs[j * 2 * B + b];
  x[SHJ] = cs[(j * 2 + 1) * B + b];
  x[CIX] = centroids[i * 2 * B + b];
  x[CIY] = centroids[(i * 2 + 1) * B + b];
  x[CJX] = centroids[j * 2 * B + b];
  x[CJY] = centroids[(j * 2 + 1) * B + b];
  x[RX] = arms0[((i * 4 + c) * 2) * B + b];
  x[RY] = arms0[((i * 4 + c) * 2 + 1) * B + b];
  x[K] = k[b];
  auto set_edge = [&](int e) {
    const int e1 = (e + 1) % 4;
    x[R0X] = arms0[((j * 4 + e) * 2) * B + b];
    x[R0Y] = arms0[((j * 4 + e) * 2 + 1) * B + b];
    x[R1X] = arms0[((j * 4 + e1) * 2) * B + b];
    x[R1Y] = arms0[((j * 4 + e1) * 2 + 1) * B + b];
  };
  T best = T(0);
  edge = -1;
  for (int e = 0; e < 4; ++e) {
    set_edge(e);
    Geometry<T> g;
    const T d = depth(x, g);
    if (!(d > T(0))) return false;  // outside this edge's half-plane: outside the quad
    if (edge < 0 || d < best) {
      best = d;
      edge = e;
    }
  }
  set_edge(edge);
  return true;
}

// The effect (effect.h): every candidate pair both ways; a pair whose circumcircles are apart is skipped
// (no corner can be inside)
struct Effect : metarobo_effect::Base {
  static constexpr const char* name = "block_contact";
  template <typename T>
  struct Data {
    bool on = false;
    T delta = T(1);
    std::vector<int64_t> pairs;  // (P, 2)
    std::vector<T> radius;       // (n, B): the blocks' circumradii (mm)
  };

  template <typename In, typename D>
  static void bind(In& in, D& d) {
    using T = decltype(d.delta);
    const auto& M = in.M;
    d.on = in.p.bc_k.numel() > 0;
    if (!d.on) return;
    in.check(in.p.bc_k, "block contact stiffness", {1, M.B});
    const int64_t P = in.p.bc_pairs.size(0);
    in.check(in.p.bc_pairs, "block contact pairs", {P, 2, M.B});
    const T* ids = in.p.bc_pairs.template data_ptr<T>();
    d.pairs.resize(P * 2);
    for (int64_t k = 0; k < P * 2; ++k) {
      d.pairs[k] = int64_t(ids[k * M.B]);
      in.require(d.pairs[k] >= 0 && d.pairs[k] < M.n, "block contact pairs: block id ", d.pairs[k], " out of range");
    }
    d.delta = T(in.c.bc_delta);
    const T* arms0 = in.p.arms0.template data_ptr<T>();
    d.radius.assign(M.n * M.B, T(0));
    for (int64_t i = 0; i < M.n; ++i)
      for (int c = 0; c < 4; ++c)
        for (int64_t b = 0; b < M.B; ++b) {
          const T rx = arms0[((i * 4 + c) * 2) * M.B + b], ry = arms0[((i * 4 + c) * 2 + 1) * M.B + b];
          d.radius[i * M.B + b] = std::max(d.radius[i * M.B + b], std::sqrt(rx * rx + ry * ry));
        }
  }

  // f(i, j, b): every directed pair (corners of i against the quad of j) of design b whose circumcircles
  // meet
  template <typename M, typename D, typename T, typename F>
  static void each_near(const M& m, const D& d, const T* q, F&& f) {
    const int64_t B = m.B;
    const T* cen = m.prm.centroids;
    for (size_t p = 0; p < d.pairs.size() / 2; ++p) {
      const int64_t a = d.pairs[2 * p], bb = d.pairs[2 * p + 1];
      for (int64_t b = 0; b < B; ++b) {
        const T dx = (cen[a * 2 * B + b] + q[a * 3 * B + b]) - (cen[bb * 2 * B + b] + q[bb * 3 * B + b]);
        const T dy = (cen[(a * 2 + 1) * B + b] + q[(a * 3 + 1) * B + b]) - (cen[(bb * 2 + 1) * B + b] + q[(bb * 3 + 1) * B + b]);
        const T reach = d.radius[a * B + b] + d.radius[bb * B + b];
        if (dx * dx + dy * dy >= reach * reach) continue;
        f(a, bb, b);
        f(bb, a, b);
      }
    }
  }

  template <typename M, typename D, typename T>
  static void forces(const M& m, const D& d, const T* q, const T* cs, const T*, T* Q) {
    if (!d.on) return;
    const int64_t B = m.B;
    const T dl = d.delta, inv_dl = T(1) / d.delta;
    each_near(m, d, q, [&](int64_t i, int64_t j, int64_t b) {
      for (int c = 0; c < 4; ++c) {
        T x[kIn], f[kOut];
        int edge;
        if (!nearest_edge(B, q, cs, m.prm.arms0, m.prm.centroids, m.prm.bc_k, i, j, c, b, x, edge)) continue;
        corner_edge<T, T>(x, dl, inv_dl, f);
        for (int r = 0; r < 3; ++r) {
          Q[(i * 3 + r) * B + b] += f[QIX + r];
          Q[(j * 3 + r) * B + b] += f[QJX + r];
        }
      }
    });
  }

  // ws: the seeds of the block rows' forces (used where seeded); the state cotangents into gq, the
  // geometry's and the stiffness's into the parameter cotangents
  template <typename M, typename D, typename T, typename G>
  static void forces_vjp(const M& m, const D& d, const T* q, const T* cs, const T*, const T* ws, const G& gr) {
    if (!d.on) return;
    using DT = metarobo_dual::Dual<T>;
    const int64_t B = m.B;
    const T dl = d.delta, inv_dl = T(1) / d.delta;
    T *gq = gr.gq, *g_arms0 = gr.p.arms0, *g_cen = gr.p.centroids, *g_k = gr.p.bc_k;
    auto law = [&](const DT* x, DT* y) { corner_edge<DT, T>(x, dl, inv_dl, y); };
    auto seed = [&](int64_t row, int64_t b) { return m.seeded[row] ? ws[row * B + b] : T(0); };
    each_near(m, d, q, [&](int64_t i, int64_t j, int64_t b) {
      const T w[kOut] = {seed(i * 3, b), seed(i * 3 + 1, b), seed(i * 3 + 2, b), seed(j * 3, b), seed(j * 3 + 1, b), seed(j * 3 + 2, b)};
      for (int c = 0; c < 4; ++c) {
        T x[kIn], g[kIn];
        int edge;
        if (!nearest_edge(B, q, cs, m.prm.arms0, m.prm.centroids, m.prm.bc_k, i, j, c, b, x, edge)) continue;
        metarobo_dual::vjp<kIn, kOut>(law, x, w, nullptr, g);
        const int e1 = (edge + 1) % 4;
        gq[i * 3 * B + b] += g[UIX];
        gq[(i * 3 + 1) * B + b] += g[UIY];
        gq[(i * 3 + 2) * B + b] += T(0.5) * (x[CHI] * g[SHI] - x[SHI] * g[CHI]);  // d(ch, sh)/dtheta = (-sh, ch) / 2
        gq[j * 3 * B + b] += g[UJX];
        gq[(j * 3 + 1) * B + b] += g[UJY];
        gq[(j * 3 + 2) * B + b] += T(0.5) * (x[CHJ] * g[SHJ] - x[SHJ] * g[CHJ]);
        g_cen[i * 2 * B + b] += g[CIX];
        g_cen[(i * 2 + 1) * B + b] += g[CIY];
        g_cen[j * 2 * B + b] += g[CJX];
        g_cen[(j * 2 + 1) * B + b] += g[CJY];
        g_arms0[((i * 4 + c) * 2) * B + b] += g[RX];
        g_arms0[((i * 4 + c) * 2 + 1) * B + b] += g[RY];
        g_arms0[((j * 4 + edge) * 2) * B + b] += g[R0X];
        g_arms0[((j * 4 + edge) * 2 + 1) * B + b] += g[R0Y];
        g_arms0[((j * 4 + e1) * 2) * B + b] += g[R1X];
        g_arms0[((j * 4 + e1) * 2 + 1) * B + b] += g[R1Y];
        g_k[b] += g[K];
      }
    });
  }
};

}  // namespace metarobo_block_contact
