// Velocity-Verlet runs and their discrete adjoint (exact gradients of the discrete solution) with
// clamped and driven blocks and struts (see metarobo/native/verlet.py), registered as the torch
// operators metarobo::verlet_run and metarobo::verlet_adjoint. The physics is one header per effect,
// registered in effects.h (the torch reference in metarobo/effects/); this file binds, runs and reverses
// every registered effect through the registry (METAROBO_EFFECTS) and names none of them, except the
// struts, which integrate their own state rows (drift, placement, reduction: strut.h). The parameter
// layout is that of layout.h, and the step that of metarobo/solvers.py (_verlet_steps):
//   p_half = p + h/2 f;  z += h p_half / m;  p_pred = p_half + h/2 f (velocity-dependent forces) or p_half;
//   f = F(z, p_pred; s(t + h));  p = p_half + h/2 f.
// A composition (verlet4) makes each step of an output interval's length H the substeps c_j H, c_j the
// fractions in `stages`; the kernels run substep i of an interval with h = c_(i mod s) H. A composition
// (more than one stage) needs a time-symmetric substep to reach its order: forces linear in the momenta,
// F = Fc(z) - D p (the registered effects' linear_rate; ground damping), are taken at p_half, which the
// first half kick then solves for, and the state carries the conservative force fc = F + D p_half:
//   p_half = (p + h/2 fc) / (1 + h/2 D);  z += h p_half / m;  F = F(z, p_half);  fc = F + D p_half;  p = p_half + h/2 F.
// The conservative forces are Q = -dE/dq, so the reverse sweep needs H w (H the Hessian of E over the
// DOFs and the parameters, w the force cotangent): forward-mode dual numbers (dual.h) through each
// effect's analytic energy gradient or force law, the same templates the forward run evaluates. Everything is batch-last: (..., B), the designs innermost, so
// every loop over the batch is a `#pragma omp simd` loop (libmvec trigonometry as in pair_forces.cpp).
#include <ATen/Parallel.h>
#include <ATen/core/Tensor.h>
#include <ATen/ops/cat.h>
#include <ATen/ops/empty.h>
#include <ATen/ops/zeros.h>
#include <torch/library.h>

#include <cmath>
#include <algorithm>
#include <cstdint>
#include <future>
#include <limits>
#include <optional>
#include <vector>

#include "dual.h"
#include "effects.h"
#include "layout.h"
#include "vector_math.h"

namespace {

using metarobo_dual::Dual;
using metarobo_layout::kParams;
using metarobo_layout::ParamPtrs;
using metarobo_layout::param_ptrs;
namespace L = metarobo_layout;

// ------------------------------------------------------------------ the model
// States live in the full DOF layout (3n rows of B: block * 3 + dof): the integrated coordinates
// are the free rows, driven rows hold the prescribed displacement, clamped rows stay 0. Per-row
// inverse masses and damping are 0 off the free rows, so one pass over all rows updates the state
// without gathers; the reduced (nz, B) layout appears only at the output times.
template <typename T>
struct Model {
  int64_t B, n, R, H, nz, np;
  const int64_t* hinges;  // (H, 4): a, p, b, q
  ParamPtrs<const T> prm;
  bool predict;
  bool symmetric = false;           // the time-symmetric substep of the compositions (see the top)
  std::vector<T> rate;              // (R, B): D of the forces linear in the momenta (symmetric only)
  const int64_t *free_idx, *p_idx;  // (nz), (np): rows of the free and driven DOFs
  std::vector<uint8_t> free_row;    // (R): 1 on the free rows
  std::vector<uint8_t> seeded;      // (R): rows whose forces carry a cotangent: the free and strut-derived rows
  std::vector<T> inv_m;             // (R, B): 1/m, 0 off the free rows (and on strut angle rows)
  metarobo_world::World<T> world;   // the struts' state, the block velocities
  // every registered effect's data (d_HINGE, ...)
#define METAROBO_DATA(id, E, X) typename E::template Data<T> d_##id;
  METAROBO_EFFECTS(METAROBO_DATA, )
#undef METAROBO_DATA

  // reduced (nz, B) -> full rows (others untouched)
  void scatter(const T* src, T* dst) const {
    for (int64_t i = 0; i < nz; ++i) std::copy(src + i * B, src + (i + 1) * B, dst + free_idx[i] * B);
  }
  void gather(const T* src, T* dst) const {
    for (int64_t i = 0; i < nz; ++i) std::copy(src + free_idx[i] * B, src + (free_idx[i] + 1) * B, dst + i * B);
  }
  // full rows += reduced (nz, B)
  void scatter_add(const T* src, T* dst) const {
    for (int64_t i = 0; i < nz; ++i)
      for (int64_t b = 0; b < B; ++b) dst[free_idx[i] * B + b] += src[i * B + b];
  }
  void set_prescribed(const T* presc, T* q) const {
    for (int64_t j = 0; j < np; ++j) std::copy(presc + j * B, presc + (j + 1) * B, q + p_idx[j] * B);
  }

  // cos and sin of theta/2 of every block: cs (n, 2, B)
  void half_angles(const T* q, T* cs) const { metarobo_vm::half_angles(q, n, B, cs); }

  // generalised forces Q (R, B) of every registered effect at q (cs: half_angles(q), pp: p_pred), in
  // registry order; the struts' reduction follows in step()
  void forces(const T* q, const T* cs, const T* pp, T* Q) const {
    std::fill(Q, Q + R * B, T(0));
#define METAROBO_FORCES(id, E, X) E::forces(*this, d_##id, q, cs, pp, Q);
    METAROBO_EFFECTS(METAROBO_FORCES, )
#undef METAROBO_FORCES
  }
};

// The reverse sweep's cotangents: state rows gq, p_pred rows gpp (R, B), the parameters' and world's.
template <typename T>
struct Grads {
  ParamPtrs<T> p;
  L::WorldPtrs<T> w;
  T *gq, *gpp;
};

// Work space: half angles and forces (and the reverse sweep's seeds and results), all (R, B) or (n, 2, B).
template <typename T>
struct Scratch {
  std::vector<T> cs, Q, ph, pp, gq, gpp;
  explicit Scratch(const Model<T>& M)
      : cs(M.n * 2 * M.B), Q(M.R * M.B), ph(M.R * M.B), pp(M.R * M.B), gq(M.R * M.B), gpp(M.R * M.B) {}
};

// One Verlet step of the full-layout state (q, p, f), in place, with step h and the prescribed
// displacements (np, B) at the end of the step, and their velocities pv (np, B; null: the forces read
// none). Leaves p_half and p_pred in S.ph, S.pp.
template <typename T>
void step(const Model<T>& M, Scratch<T>& S, T h, const T* presc, const T* pv, const T* sig, T* q, T* p, T* f) {
  const int64_t N = M.R * M.B, B = M.B;
  const T hh = T(0.5) * h;
  const T* inv_m = M.inv_m.data();
  T* ph = S.ph.data();
  T* pp = S.pp.data();
  const T* D = M.rate.data();
  if (M.symmetric) {
#pragma omp simd
    for (int64_t k = 0; k < N; ++k) {
      const T half = (p[k] + hh * f[k]) / (T(1) + hh * D[k]);
      ph[k] = half;
      q[k] += h * half * inv_m[k];
      pp[k] = half;
    }
  } else {
#pragma omp simd
    for (int64_t k = 0; k < N; ++k) {
      const T half = p[k] + hh * f[k];
      ph[k] = half;
      q[k] += h * half * inv_m[k];
      pp[k] = M.predict ? half + hh * f[k] : half;
    }
  }
  const auto& W = M.world;
  if (W.S) W.drift(ph, sig, h, q);
  M.set_prescribed(presc, q);
  if (W.velocities) {
    W.free_velocities(pp, inv_m, M.free_idx, M.nz);
    W.driven_velocities(pv, M.p_idx, M.np);
  }
  if (W.S) W.place(sig, pp, q);
  M.half_angles(q, S.cs.data());
  M.forces(q, S.cs.data(), pp, S.Q.data());
  if (W.S) W.strut_forces(q, sig, S.Q.data());
  for (int64_t r = 0; r < M.R; ++r) {
    const int64_t o = r * B;
    const T* Qr = S.Q.data() + o;
    if (M.free_row[r]) {
#pragma omp simd
      for (int64_t b = 0; b < B; ++b) {
        const T fr = Qr[b];
        f[o + b] = M.symmetric ? fr + D[o + b] * ph[o + b] : fr;
        p[o + b] = ph[o + b] + hh * fr;
      }
    }
  }
}

// The energy books' powers after a step to q (S holds its half angles, p_pred and forces), per design: the dissipated
// power of the registered effects (their power()), and actuator power sum_j (m_j a_j - Q_j) v_j over the
// driven rows (v, a: their prescribed velocity and acceleration).
template <typename T>
void powers(const Model<T>& M, const Scratch<T>& S, const T* q, const T* vel, const T* acc, const T* m_p, T* pd, T* pw) {
  const int64_t B = M.B;
  std::fill(pd, pd + B, T(0));
  std::fill(pw, pw + B, T(0));
  const T *pp = S.pp.data(), *Q = S.Q.data(), *cs = S.cs.data();
#define METAROBO_POWER(id, E, X) E::power(M, M.d_##id, q, cs, pp, pd);
  METAROBO_EFFECTS(METAROBO_POWER, )
#undef METAROBO_POWER
  for (int64_t j = 0; j < M.np; ++j)
    for (int64_t b = 0; b < B; ++b)
      pw[b] += (m_p[j * B + b] * acc[j * B + b] - Q[M.p_idx[j] * B + b]) * vel[j * B + b];
}

// Reverse of the force evaluation f = F(q, p_pred) at a recorded state: given the cotangent w of f
// (R, B; used on the free and strut-derived rows), set S.gq = (dF/dq)^T w on every row (driven rows included),
// S.gpp = (dF/dp_pred)^T w, and add the parameter cotangents to G (every registered effect's forces_vjp).
template <typename T>
void force_vjp(const Model<T>& M, Scratch<T>& S, const T* q, const T* pp, const T* w, Grads<T>& G) {
  M.half_angles(q, S.cs.data());
  std::fill(S.gq.begin(), S.gq.end(), T(0));
  std::fill(S.gpp.begin(), S.gpp.end(), T(0));
  G.gq = S.gq.data();
  G.gpp = S.gpp.data();
  const T* cs = S.cs.data();
#define METAROBO_VJP(id, E, X) E::forces_vjp(M, M.d_##id, q, cs, pp, w, G);
  METAROBO_EFFECTS(METAROBO_VJP, )
#undef METAROBO_VJP
}

// ------------------------------------------------------------------ operators
void check(const at::Tensor& t, const char* name, at::ScalarType dtype, at::IntArrayRef sizes) {
  TORCH_CHECK(t.device().is_cpu() && t.scalar_type() == dtype && t.is_contiguous() && t.sizes() == sizes,
              "metarobo verlet kernels: ", name, " must be a contiguous CPU ", dtype, " tensor of size ", sizes, ", got ",
              t.scalar_type(), " ", t.sizes(), t.is_contiguous() ? "" : " (not contiguous)");
}

// out[b] += scale * sum over the rows r of x[r, b] y[r, b] (z[r, b]): (R, B) batch-last arrays; one
// vectorised reduction over all rows for a single design
template <typename T>
void row_dots(int64_t R, int64_t B, T scale, const T* x, const T* y, const T* z, T* out) {
  if (B == 1) {
    T acc = T(0);
    if (z) {
#pragma omp simd reduction(+ : acc)
      for (int64_t r = 0; r < R; ++r) acc += x[r] * y[r] * z[r];
    } else {
#pragma omp simd reduction(+ : acc)
      for (int64_t r = 0; r < R; ++r) acc += x[r] * y[r];
    }
    out[0] += scale * acc;
    return;
  }
  for (int64_t r = 0; r < R; ++r) {
    const int64_t o = r * B;
#pragma omp simd
    for (int64_t b = 0; b < B; ++b) out[b] += scale * x[o + b] * y[o + b] * (z ? z[o + b] : T(1));
  }
}

template <typename F>
void by_dtype(at::ScalarType dt, F&& fn) {
  if (dt == at::kDouble)
    fn(double{});
  else
    fn(float{});
}

// The tensors by slot name, as the effects' bind() reads them (in.p.<slot>, in.w.<slot>)
struct ParamTensors {
#define METAROBO_FIELD(name) const at::Tensor& name;
  METAROBO_PARAMS(METAROBO_FIELD)
};
struct WorldTensors {
  METAROBO_WORLD(METAROBO_FIELD)
#undef METAROBO_FIELD
};

// What an effect's bind() gets (effect.h): the model under construction, its tensors and constants by
// name, and the checks
template <typename T>
struct Binder {
  Model<T>& M;
  const ParamTensors& p;
  const WorldTensors& w;
  L::Consts c;
  bool has_world;
  int64_t total_steps;
  at::ScalarType dt;
  void check(const at::Tensor& t, const char* name, at::IntArrayRef sizes) const { ::check(t, name, dt, sizes); }
  template <typename... A>
  void require(bool ok, const A&... what) const {
    TORCH_CHECK(ok, what...);
  }
  static bool is_index(const at::Tensor& t, int64_t cols) {
    return t.scalar_type() == at::kLong && t.dim() == 2 && t.size(1) == cols && t.is_contiguous();
  }
};

// The model of a run: the DOF layout, then every registered effect's bind() in registry order (the
// system's masses first, the struts' rows next). world: [] or the kWorld world tensors.
using L::kWorld;

template <typename T>
Model<T> make_model(const at::Tensor& hinges, at::TensorList params, at::TensorList world, const at::Tensor& free_idx,
                    const at::Tensor& p_idx, const at::Tensor& consts, bool predict, int64_t B, int64_t total_steps,
                    bool symmetric, bool driven_rates) {
  TORCH_CHECK(params.size() == kParams, "metarobo verlet kernels: expected ", kParams, " parameter tensors, got ", params.size());
  TORCH_CHECK(world.empty() || world.size() == kWorld, "metarobo::verlet_run: the world is ", kWorld, " tensors or none");
  check(consts, "constants", at::kDouble, {L::kConsts});
  const at::Tensor none = at::zeros({0});
  const ParamTensors pt{
#define METAROBO_GET(name) params[L::P_##name],
      METAROBO_PARAMS(METAROBO_GET)
#undef METAROBO_GET
  };
  const WorldTensors wt{
#define METAROBO_GET(name) world.empty() ? none : world[L::W_##name],
      METAROBO_WORLD(METAROBO_GET)
#undef METAROBO_GET
  };
  Model<T> M;
  Binder<T> in{M, pt, wt, L::consts_of(consts.data_ptr<double>()), !world.empty(), total_steps, params[L::P_centroids].scalar_type()};
  int64_t extra_rows = 0;
#define METAROBO_ROWS_OF(id, E, X) extra_rows += E::extra_rows(in);
  METAROBO_EFFECTS(METAROBO_ROWS_OF, )
#undef METAROBO_ROWS_OF
  M.B = B;
  M.n = params[L::P_centroids].size(0);
  M.R = 3 * M.n + extra_rows;
  M.H = hinges.size(0);
  M.nz = free_idx.size(0);
  M.np = p_idx.size(0);
  check(hinges, "hinges", at::kLong, {M.H, 4});
  check(free_idx, "free_idx", at::kLong, {M.nz});
  check(p_idx, "p_idx", at::kLong, {M.np});
  const int64_t* hp = hinges.data_ptr<int64_t>();
  for (int64_t h = 0; h < M.H; ++h)
    TORCH_CHECK(hp[4 * h] >= 0 && hp[4 * h] < M.n && hp[4 * h + 2] >= 0 && hp[4 * h + 2] < M.n && hp[4 * h + 1] >= 0 &&
                    hp[4 * h + 1] < 4 && hp[4 * h + 3] >= 0 && hp[4 * h + 3] < 4,
                "metarobo verlet kernels: hinge ", h, " refers to a block or corner out of range");
  M.free_row.assign(M.R, 0);
  for (const at::Tensor* idx : {&free_idx, &p_idx}) {
    const int64_t* ip = idx->template data_ptr<int64_t>();
    for (int64_t i = 0; i < idx->size(0); ++i) {
      TORCH_CHECK(ip[i] >= 0 && ip[i] < M.R, "metarobo verlet kernels: DOF index ", ip[i], " out of range");
      TORCH_CHECK(!M.free_row[ip[i]], "metarobo verlet kernels: DOF ", ip[i], " is listed twice");
      M.free_row[ip[i]] = idx == &free_idx ? 1 : 2;
    }
  }
  for (auto& r : M.free_row) r = r == 1;
  M.seeded = M.free_row;
  M.hinges = hp;
  M.free_idx = free_idx.data_ptr<int64_t>();
  M.p_idx = p_idx.data_ptr<int64_t>();
  M.predict = predict;
  auto& W = M.world;
  W.on = !world.empty();
  W.n = M.n;
  W.B = B;
#define METAROBO_BIND(id, E, X) E::bind(in, M.d_##id);
  METAROBO_EFFECTS(METAROBO_BIND, )
#undef METAROBO_BIND
  M.prm = param_ptrs<const T>([&](int i) { return params[i].numel() ? params[i].template data_ptr<T>() : nullptr; });
  bool velocities = false;
#define METAROBO_VELOCITIES(id, E, X) velocities = velocities || E::velocities(M.d_##id);
  METAROBO_EFFECTS(METAROBO_VELOCITIES, )
#undef METAROBO_VELOCITIES
  W.velocities = velocities;
  TORCH_CHECK(!W.velocities || M.np == 0 || driven_rates,
              "metarobo::verlet_run: forces that read the block velocities with driven DOFs need the prescribed velocities (presc_rate)");
  TORCH_CHECK(!symmetric || !W.velocities,
              "metarobo::verlet_run: a composition needs forces linear in the momenta (floor friction and damped struts are not)");
  M.symmetric = symmetric;
  M.rate.assign(M.R * B, T(0));
#define METAROBO_RATE(id, E, X) \
  if (symmetric) E::linear_rate(M, M.d_##id, M.rate.data());
  METAROBO_EFFECTS(METAROBO_RATE, )
#undef METAROBO_RATE
  const int64_t S = W.S;
  W.V.assign(3 * M.n * B, T(0));
  W.last_F.assign(4 * S * B, T(0));
  W.Vk.assign(4 * S * B, T(0));
  W.g_e.assign(S * B, T(0));
  W.g_V.assign(3 * M.n * B, T(0));
  return M;
}

void check_schedule(const at::Tensor& steps, const at::Tensor& hs, const at::Tensor& stages, const at::Tensor& presc, int64_t np,
                    int64_t B, at::ScalarType dt) {
  TORCH_CHECK(steps.device().is_cpu() && steps.scalar_type() == at::kLong && steps.dim() == 1 && steps.is_contiguous(),
              "metarobo verlet kernels: steps must be a 1-D contiguous int64 CPU tensor");
  const int64_t K = steps.size(0);
  check(hs, "hs", at::kDouble, {K});
  TORCH_CHECK(stages.dim() == 1 && stages.size(0) >= 1, "metarobo verlet kernels: stages must be a 1-D tensor of substep fractions");
  check(stages, "stages", at::kDouble, {stages.size(0)});
  int64_t total = 0;
  const int64_t* sp = steps.data_ptr<int64_t>();
  for (int64_t k = 0; k < K; ++k) {
    TORCH_CHECK(sp[k] >= 1 && sp[k] % stages.size(0) == 0,
                "metarobo verlet kernels: every output interval needs a positive whole number of steps of ", stages.size(0), " substeps");
    total += sp[k];
  }
  check(presc, "prescribed values", dt, {total, np, B});
}

// Forward run: states (z, p, f) at every output time, each (n_out, nz, B), and the index of the
// first output whose state is non-finite or has a coordinate beyond +-bound (-1: none). The run
// stops there (later outputs are NaN). With the energy books (books = prescribed velocities and
// accelerations (steps, np, B), driven masses (np, B), the powers at the start (2, B)), also the
// dissipated energy and actuator work (n_out, 2, B) by the trapezoidal rule, else an empty tensor.
// pv: the driven rows' prescribed velocities at the steps' ends (steps, np, B; mm/s, rad/s) for the
// forces that read block velocities (relative damping), or empty.
using RunResult = std::tuple<at::Tensor, at::Tensor, at::Tensor, int64_t, at::Tensor>;

RunResult run_designs(const at::Tensor& z0, const at::Tensor& p0, const at::Tensor& f0,
                                                             const at::Tensor& steps, const at::Tensor& hs, const at::Tensor& stages,
                                                             const at::Tensor& presc, const at::Tensor& hinges,
                                                             at::TensorList params, const at::Tensor& free_idx,
                                                             const at::Tensor& p_idx, const at::Tensor& consts, bool predict, double bound, at::TensorList books,
                                                             at::TensorList world, const at::Tensor& pv) {
  const auto dt = z0.scalar_type();
  TORCH_CHECK(dt == at::kDouble || dt == at::kFloat, "metarobo::verlet_run: float32 or float64 states only");
  TORCH_CHECK(z0.dim() == 2, "metarobo::verlet_run: z0 must be (nz, B)");
  TORCH_CHECK(books.empty() || books.size() == 4, "metarobo::verlet_run: the energy books are 4 tensors or none");
  const int64_t nz = z0.size(0), B = z0.size(1), K = steps.size(0);
  check(z0, "z0", dt, {nz, B});
  check(p0, "p0", dt, {nz, B});
  check(f0, "f0", dt, {nz, B});
  check_schedule(steps, hs, stages, presc, p_idx.size(0), B, dt);
  auto opts = z0.options();
  at::Tensor zs = at::empty({K + 1, nz, B}, opts), ps = at::empty({K + 1, nz, B}, opts), fs = at::empty({K + 1, nz, B}, opts);
  const bool books_on = !books.empty();
  at::Tensor dw = at::zeros({books_on ? K + 1 : 0, 2, B}, opts);
  if (books_on) {
    const int64_t np = p_idx.size(0);
    check(books[0], "prescribed velocities", dt, presc.sizes());
    check(books[1], "prescribed accelerations", dt, presc.sizes());
    check(books[2], "driven masses", dt, {np, B});
    check(books[3], "initial powers", dt, {2, B});
  }
  if (pv.numel()) check(pv, "prescribed velocities", dt, presc.sizes());
  int64_t bad = -1;
  by_dtype(dt, [&](auto zero) {
    using T = decltype(zero);
    int64_t total_steps = 0;
    for (int64_t k = 0; k < K; ++k) total_steps += steps.data_ptr<int64_t>()[k];
    Model<T> M = make_model<T>(hinges, params, world, free_idx, p_idx, consts, predict, B, total_steps, stages.size(0) > 1, pv.numel() > 0);
    TORCH_CHECK(M.nz == nz, "metarobo::verlet_run: z0 has ", nz, " coordinates, free_idx ", M.nz);
    const T* pva = pv.numel() ? pv.data_ptr<T>() : nullptr;
    TORCH_CHECK(!books_on || !M.world.any(), "metarobo::verlet_run: no energy books with struts, gravity or floor");
    const T* sg = M.world.S ? M.world.sig : nullptr;
    const int64_t sg_step = 3 * M.world.S * B;
    Scratch<T> S(M);
    const int64_t N = nz * B;
    std::vector<T> q(M.R * B, T(0)), p(M.R * B, T(0)), f(M.R * B, T(0));
    M.scatter(z0.data_ptr<T>(), q.data());
    M.scatter(p0.data_ptr<T>(), p.data());
    M.scatter(f0.data_ptr<T>(), f.data());
    if (M.symmetric)  // the state carries the conservative force fc = F(z0, p0) + D p0
      for (int64_t k = 0; k < M.R * B; ++k) f[k] += M.rate[k] * p[k];
    T *Z = zs.data_ptr<T>(), *P = ps.data_ptr<T>(), *F = fs.data_ptr<T>();
    const T* pr = presc.data_ptr<T>();
    const int64_t* sp = steps.data_ptr<int64_t>();
    const double* hp = hs.data_ptr<double>();
    const double* cp = stages.data_ptr<double>();
    const int64_t ns = stages.size(0);
    std::copy(z0.data_ptr<T>(), z0.data_ptr<T>() + N, Z);
    std::copy(p0.data_ptr<T>(), p0.data_ptr<T>() + N, P);
    M.gather(f.data(), F);
    // the books: D, W and the powers at the last step
    std::vector<T> D(B, T(0)), W(B, T(0)), pd(B), pw(B), pd_new(B), pw_new(B);
    if (books_on) {
      std::copy(books[3].data_ptr<T>(), books[3].data_ptr<T>() + B, pd.begin());
      std::copy(books[3].data_ptr<T>() + B, books[3].data_ptr<T>() + 2 * B, pw.begin());
    }
    T* DW = books_on ? dw.data_ptr<T>() : nullptr;
    int64_t g = 0;
    for (int64_t k = 0; k < K && bad < 0; ++k) {
      for (int64_t i = 0; i < sp[k]; ++i, ++g) {
        const T h = T(hp[k] * cp[i % ns]);
        step<T>(M, S, h, pr + g * M.np * B, pva ? pva + g * M.np * B : nullptr, sg ? sg + g * sg_step : nullptr, q.data(), p.data(),
                f.data());
        if (books_on) {
          const int64_t o = g * M.np * B;
          powers(M, S, q.data(), books[0].data_ptr<T>() + o, books[1].data_ptr<T>() + o, books[2].data_ptr<T>(), pd_new.data(), pw_new.data());
          for (int64_t b = 0; b < B; ++b) {
            // the symmetric substep's dissipated power is at p_half, its middle: the midpoint rule
            D[b] += M.symmetric ? h * pd_new[b] : T(0.5) * h * (pd[b] + pd_new[b]);
            W[b] += T(0.5) * h * (pw[b] + pw_new[b]);
          }
          std::swap(pd, pd_new);
          std::swap(pw, pw_new);
        }
      }
      if (books_on) {
        std::copy(D.begin(), D.end(), DW + (k + 1) * 2 * B);
        std::copy(W.begin(), W.end(), DW + (k + 1) * 2 * B + B);
      }
      T* Zk = Z + (k + 1) * N;
      T* Pk = P + (k + 1) * N;
      M.gather(q.data(), Zk);
      M.gather(p.data(), Pk);
      M.gather(f.data(), F + (k + 1) * N);
      bool ok = true;
      for (int64_t j = 0; j < N; ++j) ok &= std::abs(Zk[j]) < T(bound) && std::isfinite(Pk[j]);  // false for NaN
      if (!ok) {
        bad = k + 1;
        const T nan = std::numeric_limits<T>::quiet_NaN();
        for (T* X : {Z, P, F}) std::fill(X + (k + 2) * N, X + (K + 1) * N, nan);
        if (books_on) std::fill(DW + (k + 2) * 2 * B, DW + (K + 1) * 2 * B, nan);
      }
    }
  });
  return {zs, ps, fs, bad, dw};
}

// Reverse sweep: from the recorded output states (zs, ps, fs) and the cotangents of zs and ps
// (each (n_out, nz, B)), the cotangents of z0, p0, f0, the prescribed values (total steps, np, B)
// and every parameter (same shapes as params; zero-size ones stay empty); with a world, also those
// of the strut parameters, strut damping, strut signals, gravity weight and floor; last, those of
// the step sizes hs per design (K, B; with step_grads, else (0, B)): the partial derivatives of the
// steps w.r.t. their length (the prescribed values' and signals' dependence on the step times is the
// caller's); and after them those of the prescribed velocities pv (as run_designs; empty without).
std::vector<at::Tensor> adjoint_designs(const at::Tensor& zs, const at::Tensor& ps, const at::Tensor& fs,
                                          const at::Tensor& gzs, const at::Tensor& gps, const at::Tensor& steps,
                                          const at::Tensor& hs, const at::Tensor& stages, const at::Tensor& presc,
                                          const at::Tensor& hinges, at::TensorList params, const at::Tensor& free_idx,
                                          const at::Tensor& p_idx, const at::Tensor& consts, bool predict,
                                          at::TensorList world, bool step_grads, const at::Tensor& pv) {
  const auto dt = zs.scalar_type();
  TORCH_CHECK(dt == at::kDouble || dt == at::kFloat, "metarobo::verlet_adjoint: float32 or float64 states only");
  TORCH_CHECK(zs.dim() == 3, "metarobo::verlet_adjoint: zs must be (n_out, nz, B)");
  const int64_t K = steps.size(0), nz = zs.size(1), B = zs.size(2);
  for (const auto* t : {&zs, &ps, &fs, &gzs, &gps}) check(*t, "recorded states and cotangents", dt, {K + 1, nz, B});
  check_schedule(steps, hs, stages, presc, p_idx.size(0), B, dt);
  if (pv.numel()) check(pv, "prescribed velocities", dt, presc.sizes());
  std::vector<at::Tensor> grads;
  for (int i = 0; i < 3; ++i) grads.push_back(at::zeros({nz, B}, zs.options()));  // z0, p0, f0
  grads.push_back(at::zeros(presc.sizes(), zs.options()));
  for (const auto& p : params) grads.push_back(at::zeros(p.sizes(), p.options()));
  const size_t g_world = grads.size();
  if (!world.empty())
    for (int i = 1; i < kWorld; ++i) grads.push_back(at::zeros(world[i].sizes(), world[i].options()));
  grads.push_back(at::zeros({step_grads ? K : 0, B}, zs.options()));  // step sizes hs, per design (summed by the caller)
  grads.push_back(pv.numel() ? at::zeros(presc.sizes(), zs.options()) : at::zeros({0}, zs.options()));  // the prescribed velocities
  by_dtype(dt, [&](auto zero) {
    using T = decltype(zero);
    int64_t n_steps = 0;
    for (int64_t k = 0; k < K; ++k) n_steps += steps.data_ptr<int64_t>()[k];
    Model<T> M = make_model<T>(hinges, params, world, free_idx, p_idx, consts, predict, B, n_steps, stages.size(0) > 1, pv.numel() > 0);
    const T* pva = pv.numel() ? pv.data_ptr<T>() : nullptr;
    T* gpva = pv.numel() ? grads.back().template data_ptr<T>() : nullptr;
    TORCH_CHECK(M.nz == nz, "metarobo::verlet_adjoint: states have ", nz, " coordinates, free_idx ", M.nz);
    const auto& W = M.world;
    const int64_t SB = 4 * W.S * B, sg_step = 3 * W.S * B;
    const T* sg = W.S ? W.sig : nullptr;
    const int64_t RB = M.R * B, N = nz * B, np = M.np;
    // the cotangents: the outputs' pointers (out), redirected by the effects to their scratch (G); the
    // world's (none for the strut index) only where the world has the tensor
    Grads<T> out{param_ptrs<T>([&](int i) { return grads[4 + i].numel() ? grads[4 + i].template data_ptr<T>() : nullptr; }),
                 L::world_ptrs<T>([&](int i) {
                   return i != L::W_strut_index && !world.empty() && grads[g_world + i - 1].numel()
                              ? grads[g_world + i - 1].template data_ptr<T>() : nullptr;
                 }),
                 nullptr, nullptr};
    // the mass cotangents accumulate in the full layout, gathered at the end
    std::vector<T> gm_full(RB, T(0));
    Grads<T> G = out;
    G.p.m = gm_full.data();
#define METAROBO_BEGIN(id, E, X) E::begin_adjoint(M, M.d_##id, G);
    METAROBO_EFFECTS(METAROBO_BEGIN, )
#undef METAROBO_BEGIN
    // the struts' reverse (strut.h) takes their cotangents directly
    T *gsprm = W.S ? G.w.strut : nullptr, *gsdamp = W.S && W.sdamp ? G.w.strut_damping : nullptr;
    T* gssig = W.S ? G.w.strut_signals : nullptr;
    Scratch<T> S(M);
    const int64_t* sp = steps.data_ptr<int64_t>();
    const double* hp = hs.data_ptr<double>();
    const double* cp = stages.data_ptr<double>();
    const int64_t ns = stages.size(0);
    int64_t max_steps = 0, g_end = 0;
    for (int64_t k = 0; k < K; ++k) {
      max_steps = sp[k] > max_steps ? sp[k] : max_steps;
      g_end += sp[k];
    }
    // one interval's recorded steps: q, p_half, p_pred and f after each step (and the strut-derived
    // rows' forces and velocities); the force at the interval's start
    std::vector<T> rq(max_steps * RB), rph(max_steps * RB), rpp(max_steps * RB), rf(step_grads ? max_steps * RB : 0),
        rF(max_steps * SB), rV(max_steps * SB), ws(RB), f_start(step_grads ? RB : 0);
    T* ghs = step_grads ? grads[grads.size() - 2].template data_ptr<T>() : nullptr;
    std::vector<T> gh_sub(step_grads ? B : 0);  // one substep's cotangent of its own length h
    std::vector<T> q(RB), p(RB), f(RB), gz(RB, T(0)), gp(RB, T(0)), gf(RB, T(0));
    // the symmetric substep's: the cotangent of the carried force fc before the kick's, and of the rate D
    std::vector<T> gfc(M.symmetric ? RB : 0), g_rate(M.symmetric ? RB : 0, T(0));
    const T* D = M.rate.data();
    const T *Z = zs.data_ptr<T>(), *P = ps.data_ptr<T>(), *F = fs.data_ptr<T>();
    const T *GZ = gzs.data_ptr<T>(), *GP = gps.data_ptr<T>();
    const T* pr = presc.data_ptr<T>();
    T* gpr = grads[3].data_ptr<T>();
    const T* inv_m = M.inv_m.data();
    M.scatter(GZ + K * N, gz.data());
    M.scatter(GP + K * N, gp.data());
    for (int64_t k = K - 1; k >= 0; --k) {
      const int64_t ms = sp[k], g0 = g_end - ms;
      std::fill(q.begin(), q.end(), T(0));
      std::fill(p.begin(), p.end(), T(0));
      std::fill(f.begin(), f.end(), T(0));
      M.scatter(Z + k * N, q.data());
      M.scatter(P + k * N, p.data());
      M.scatter(F + k * N, f.data());
      if (step_grads) std::copy(f.begin(), f.end(), f_start.begin());
      for (int64_t i = 0; i < ms; ++i) {
        step<T>(M, S, T(hp[k] * cp[i % ns]), pr + (g0 + i) * np * B, pva ? pva + (g0 + i) * np * B : nullptr,
                sg ? sg + (g0 + i) * sg_step : nullptr, q.data(), p.data(), f.data());
        std::copy(q.begin(), q.end(), rq.begin() + i * RB);
        if (step_grads) std::copy(f.begin(), f.end(), rf.begin() + i * RB);
        std::copy(S.ph.begin(), S.ph.end(), rph.begin() + i * RB);
        std::copy(S.pp.begin(), S.pp.end(), rpp.begin() + i * RB);
        if (W.S) {
          std::copy(W.last_F.begin(), W.last_F.end(), rF.begin() + i * SB);
          if (W.velocities) W.derived_velocities(rV.data() + i * SB);
        }
      }
      for (int64_t i = ms - 1; i >= 0; --i) {
        const T* qi = rq.data() + i * RB;
        const T* ppi = rpp.data() + i * RB;
        const T* sgi = sg ? sg + (g0 + i) * sg_step : nullptr;
        T* gsgi = gssig ? gssig + (g0 + i) * sg_step : nullptr;
        const T c = T(cp[i % ns]), h = T(hp[k] * cp[i % ns]), hh = T(0.5) * h;  // as the forward run rounds it
        // the substep's explicit dependence on its length h = c H (cotangent into ghk, then c times it into
        // H's): p_i = p_half + h/2 f_i, q_i = q_{i-1} + h p_half / m (and the struts' drift), and p_half,
        // p_pred = p_{i-1} + h/2 f_{i-1} (+ h/2 f_{i-1})
        T* ghk = step_grads ? gh_sub.data() : nullptr;
        if (step_grads) std::fill(gh_sub.begin(), gh_sub.end(), T(0));
        const T* fprev = step_grads ? (i ? rf.data() + (i - 1) * RB : f_start.data()) : nullptr;
        // p_i = p_half + h/2 f_i
        const T* phi = rph.data() + i * RB;
        if (step_grads) row_dots<T>(M.R, B, T(0.5), gp.data(), rf.data() + i * RB, nullptr, ghk);
        if (M.symmetric) {
          // f_i is fc_i = F_i + D p_half: p_i = p_half + h/2 (fc_i - D p_half), and fc_i's own cotangent
          if (step_grads) row_dots<T>(M.R, B, T(-0.5), gp.data(), D, phi, ghk);
          std::copy(gf.begin(), gf.end(), gfc.begin());
        }
#pragma omp simd
        for (int64_t j = 0; j < RB; ++j) gf[j] += hh * gp[j];
        // f_i = F(q_i, p_pred): state rows take the free rows of (dF/dq)^T gf, driven rows go to the
        // prescribed values; the struts' generalised forces seed their derived rows first
        const T* seeds = gf.data();
        const T* rVi = rV.data() + i * SB;
        const T* pvi = pva ? pva + (g0 + i) * np * B : nullptr;
        if (W.any() || W.velocities) W.begin_vjp(ppi, inv_m, M.free_idx, M.nz, pvi, M.p_idx, np, rVi);
        if (W.S) {
          std::copy(gf.begin(), gf.end(), ws.begin());
          W.reduce_vjp(qi, sgi, rF.data() + i * SB, rVi, gf.data(), ws.data(), gsprm, gsdamp, gsgi);
          seeds = ws.data();
        }
        force_vjp(M, S, qi, ppi, seeds, G);  // leaves the half angles of q_i in S.cs
        if (W.velocities) {
          W.velocity_vjp(ppi, inv_m, M.free_idx, M.nz, S.gpp.data(), gm_full.data());
          if (gpva) W.driven_velocity_vjp(M.p_idx, np, gpva + (g0 + i) * np * B);
        }
        if (W.S) W.place_vjp(qi, ppi, sgi, S.gq.data(), S.gpp.data(), gsprm, gsgi);
        for (int64_t r = 0; r < M.R; ++r)
          if (M.free_row[r])
            for (int64_t b = 0; b < B; ++b) gz[r * B + b] += S.gq[r * B + b];
        for (int64_t j = 0; j < np; ++j)
          for (int64_t b = 0; b < B; ++b) gpr[(g0 + i) * np * B + j * B + b] += S.gq[M.p_idx[j] * B + b];
        const T* gpp = S.gpp.data();
        T* gm = gm_full.data();
        if (step_grads) row_dots<T>(M.R, B, T(1), gz.data(), phi, inv_m, ghk);  // q_i = q_{i-1} + h p_half / m
        if (M.symmetric) {
          // p_half = (p_{i-1} + h/2 fc_{i-1}) / (1 + h/2 D) is also p_pred and enters fc_i = F_i + D p_half
#pragma omp simd
          for (int64_t j = 0; j < RB; ++j) {
            const T u = (gp[j] + gpp[j] + h * gz[j] * inv_m[j] + D[j] * gfc[j]) / (T(1) + hh * D[j]);
            g_rate[j] += (gfc[j] - hh * u) * phi[j];
            gm[j] -= h * phi[j] * gz[j] * inv_m[j] * inv_m[j];
            gf[j] = hh * u;
            gp[j] = u;
          }
          // d p_half / dh = (fc_{i-1} - D p_half) / 2 / (1 + h/2 D): the fc part below, the D part here
          if (step_grads) row_dots<T>(M.R, B, T(-0.5), gp.data(), D, phi, ghk);
        } else {
#pragma omp simd
          for (int64_t j = 0; j < RB; ++j) {
            // p_pred = p_half (+ h/2 f_{i-1}); q_i = q_{i-1} + h p_half / m; p_half = p_{i-1} + h/2 f_{i-1}
            const T g_half = gp[j] + gpp[j] + h * gz[j] * inv_m[j];
            gm[j] -= h * phi[j] * gz[j] * inv_m[j] * inv_m[j];
            gf[j] = hh * g_half + (M.predict ? hh * gpp[j] : T(0));
            gp[j] = g_half;
          }
        }
        if (W.S) W.drift_vjp(phi, sgi, h, gz.data(), gp.data(), gf.data(), gsprm, gsgi, ghk);
        // f_{i-1} enters the step only as h/2 f_{i-1}: its whole cotangent here (gf) times f_{i-1} / h
        if (step_grads) {
          row_dots<T>(M.R, B, T(1) / h, gf.data(), fprev, nullptr, ghk);
          for (int64_t b = 0; b < B; ++b) ghs[k * B + b] += c * ghk[b];
        }
      }
      M.scatter_add(GZ + k * N, gz.data());
      M.scatter_add(GP + k * N, gp.data());
      g_end = g0;
    }
    if (M.symmetric) {
      // fc_0 = f0 + D p0 (run_designs); the rate's cotangent goes to the effects that make it
      std::fill(p.begin(), p.end(), T(0));
      M.scatter(P, p.data());
      for (int64_t j = 0; j < RB; ++j) {
        gp[j] += D[j] * gf[j];
        g_rate[j] += gf[j] * p[j];
      }
#define METAROBO_RATE_VJP(id, E, X) E::linear_rate_vjp(M, M.d_##id, g_rate.data(), G);
      METAROBO_EFFECTS(METAROBO_RATE_VJP, )
#undef METAROBO_RATE_VJP
    }
    M.gather(gz.data(), grads[0].data_ptr<T>());
    M.gather(gp.data(), grads[1].data_ptr<T>());
    M.gather(gf.data(), grads[2].data_ptr<T>());
#define METAROBO_END(id, E, X) E::end_adjoint(M, M.d_##id, out);
    METAROBO_EFFECTS(METAROBO_END, )
#undef METAROBO_END
    M.gather(gm_full.data(), out.p.m);
  });
  return grads;
}

// ------------------------------------------------------------------ batches over threads
// The designs are independent, so a batch runs as one contiguous group of designs per torch
// thread (at::get_num_threads(), i.e. torch.set_num_threads / OMP_NUM_THREADS), each group through
// the whole run on its own thread; a single design stays on one thread. Groups are cut and joined
// on the calling thread; the other threads only run the kernels.

// the columns [b0, b0 + nb) of a batch-last tensor (absent ones, 1-D and empty, stay empty; zero-size
// batch-last ones such as (steps, 0, B) are cut like the others)
at::Tensor cols(const at::Tensor& t, int64_t b0, int64_t nb) { return t.dim() >= 2 ? t.narrow(-1, b0, nb).contiguous() : t; }


// (first design, designs) of each group
std::vector<std::pair<int64_t, int64_t>> groups(int64_t B) {
  const int64_t g = std::max<int64_t>(1, std::min<int64_t>(at::get_num_threads(), B));
  std::vector<std::pair<int64_t, int64_t>> out;
  for (int64_t i = 0, b0 = 0; i < g; ++i) {
    const int64_t nb = B / g + (i < B % g ? 1 : 0);
    out.emplace_back(b0, nb);
    b0 += nb;
  }
  return out;
}

// each group's columns of the batch-last tensors ts, in order
std::vector<std::vector<at::Tensor>> cut(const std::vector<std::pair<int64_t, int64_t>>& gs, const std::vector<at::Tensor>& ts) {
  std::vector<std::vector<at::Tensor>> out;
  for (const auto& [b0, nb] : gs) {
    std::vector<at::Tensor> part;
    for (const auto& t : ts) part.push_back(cols(t, b0, nb));
    out.push_back(std::move(part));
  }
  return out;
}

// work(i) for every group i, group 0 on the calling thread and the others on their own threads (an
// exception in any is rethrown here)
template <typename Work>
void in_parallel(size_t n, Work&& work) {
  std::vector<std::future<void>> others;
  for (size_t i = 1; i < n; ++i) others.push_back(std::async(std::launch::async, [&work, i] { work(i); }));
  work(0);
  for (auto& f : others) f.get();
}

// the groups' results (each a list of batch-last tensors) joined along the batch
std::vector<at::Tensor> join(const std::vector<std::vector<at::Tensor>>& parts) {
  std::vector<at::Tensor> out;
  for (size_t i = 0; i < parts[0].size(); ++i) {
    std::vector<at::Tensor> pieces;
    for (const auto& p : parts) pieces.push_back(p[i]);
    out.push_back(parts[0][i].numel() ? at::cat(pieces, -1) : parts[0][i]);
  }
  return out;
}

// The world's batch-last tensors (all but the strut index, the first) appended to a batch to cut into
// thread groups; how many.
size_t append_world(std::vector<at::Tensor>& batched, at::TensorList world) {
  if (world.empty()) return 0;
  batched.insert(batched.end(), world.begin() + 1, world.end());
  return kWorld - 1;
}

// A thread group's world: the shared strut index before its columns of the batch-last tensors, which
// start at t[first] ([] without a world).
std::vector<at::Tensor> group_world(at::TensorList world, const std::vector<at::Tensor>& t, size_t first) {
  if (world.empty()) return {};
  std::vector<at::Tensor> w{world[L::W_strut_index]};
  w.insert(w.end(), t.begin() + first, t.begin() + first + kWorld - 1);
  return w;
}

RunResult verlet_run_op(const at::Tensor& z0, const at::Tensor& p0, const at::Tensor& f0, const at::Tensor& steps,
                        const at::Tensor& hs, const at::Tensor& stages, const at::Tensor& presc, const at::Tensor& hinges, at::TensorList params,
                        const at::Tensor& free_idx, const at::Tensor& p_idx, const at::Tensor& consts,
                        bool predict, double bound, at::TensorList books, at::TensorList world,
                        const std::optional<at::Tensor>& presc_rate) {
  const at::Tensor pv = presc_rate.has_value() ? *presc_rate : at::zeros({0}, z0.options());
  TORCH_CHECK(z0.dim() == 2 && presc.dim() == 3 && presc.size(-1) == z0.size(1),
              "metarobo::verlet_run: z0 must be (nz, B) and the prescribed values (steps, np, B)");
  TORCH_CHECK(world.empty() || world.size() == kWorld, "metarobo::verlet_run: the world is ", kWorld, " tensors or none");
  const auto gs = groups(z0.size(1));
  if (gs.size() == 1)
    return run_designs(z0, p0, f0, steps, hs, stages, presc, hinges, params, free_idx, p_idx, consts, predict, bound, books,
                       world, pv);
  std::vector<at::Tensor> batched(params.begin(), params.end());
  batched.insert(batched.end(), {z0, p0, f0, presc});
  batched.insert(batched.end(), books.begin(), books.end());
  append_world(batched, world);
  batched.push_back(pv);  // last (an empty one stays empty)
  const auto in = cut(gs, batched);
  std::vector<std::vector<at::Tensor>> out(gs.size());
  std::vector<int64_t> bad(gs.size(), -1);
  in_parallel(gs.size(), [&](size_t i) {
    const auto& t = in[i];
    const size_t nb = books.size();
    const auto w = group_world(world, t, kParams + 4 + nb);
    auto [z, p, f, b, dw] = run_designs(t[kParams], t[kParams + 1], t[kParams + 2], steps, hs, stages, t[kParams + 3], hinges,
                                        at::TensorList(t).slice(0, kParams), free_idx, p_idx, consts, predict,
                                        bound, at::TensorList(t).slice(kParams + 4, nb), w, t.back());
    out[i] = {z, p, f, dw};
    bad[i] = b;
  });
  // the first diverged output over the groups; outputs after it are NaN in every group
  int64_t first = -1;
  for (int64_t b : bad)
    if (b >= 0 && (first < 0 || b < first)) first = b;
  auto joined = join(out);
  if (first >= 0)
    for (auto& x : joined)
      if (x.numel()) x.narrow(0, first + 1, x.size(0) - first - 1).fill_(std::numeric_limits<double>::quiet_NaN());
  return {joined[0], joined[1], joined[2], first, joined[3]};
}

std::vector<at::Tensor> verlet_adjoint_op(const at::Tensor& zs, const at::Tensor& ps, const at::Tensor& fs,
                                          const at::Tensor& gzs, const at::Tensor& gps, const at::Tensor& steps,
                                          const at::Tensor& hs, const at::Tensor& stages, const at::Tensor& presc,
                                          const at::Tensor& hinges, at::TensorList params, const at::Tensor& free_idx,
                                          const at::Tensor& p_idx, const at::Tensor& consts, bool predict,
                                          at::TensorList world, bool step_grads, const std::optional<at::Tensor>& presc_rate) {
  const at::Tensor pv = presc_rate.has_value() ? *presc_rate : at::zeros({0}, zs.options());
  TORCH_CHECK(zs.dim() == 3 && presc.dim() == 3 && presc.size(-1) == zs.size(2),
              "metarobo::verlet_adjoint: zs must be (n_out, nz, B) and the prescribed values (steps, np, B)");
  TORCH_CHECK(world.empty() || world.size() == kWorld, "metarobo::verlet_adjoint: the world is ", kWorld, " tensors or none");
  const auto gs = groups(zs.size(2));
  if (gs.size() == 1)
    return adjoint_designs(zs, ps, fs, gzs, gps, steps, hs, stages, presc, hinges, params, free_idx, p_idx, consts, predict,
                           world, step_grads, pv);
  std::vector<at::Tensor> batched(params.begin(), params.end());
  batched.insert(batched.end(), {zs, ps, fs, gzs, gps, presc});
  append_world(batched, world);
  batched.push_back(pv);  // last (an empty one stays empty)
  const auto in = cut(gs, batched);
  std::vector<std::vector<at::Tensor>> out(gs.size());
  in_parallel(gs.size(), [&](size_t i) {
    const auto& t = in[i];
    const auto w = group_world(world, t, kParams + 6);
    out[i] = adjoint_designs(t[kParams], t[kParams + 1], t[kParams + 2], t[kParams + 3], t[kParams + 4], steps, hs, stages,
                             t[kParams + 5], hinges, at::TensorList(t).slice(0, kParams), free_idx, p_idx, consts, predict, w, step_grads,
                             t.back());
  });
  return join(out);
}

}  // namespace

TORCH_LIBRARY_FRAGMENT(metarobo, m) {
  m.def("verlet_run(Tensor z0, Tensor p0, Tensor f0, Tensor steps, Tensor hs, Tensor stages, Tensor presc, Tensor hinges, Tensor[] params, "
        "Tensor free_idx, Tensor p_idx, Tensor consts, bool predict, float bound, Tensor[] books, "
        "Tensor[] world, Tensor? presc_rate=None) -> (Tensor, Tensor, Tensor, int, Tensor)");
  m.def("verlet_adjoint(Tensor zs, Tensor ps, Tensor fs, Tensor gzs, Tensor gps, Tensor steps, Tensor hs, Tensor stages, Tensor presc, "
        "Tensor hinges, Tensor[] params, Tensor free_idx, Tensor p_idx, Tensor consts, bool predict, "
        "Tensor[] world, bool step_grads, Tensor? presc_rate=None) -> Tensor[]");
}

TORCH_LIBRARY_IMPL(metarobo, CPU, m) {
  m.impl("verlet_run", &verlet_run_op);
  m.impl("verlet_adjoint", &verlet_adjoint_op);
}
