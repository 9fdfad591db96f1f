// Batched hinge forces and contact torques with the designs as the innermost, contiguous dimension (see
// metarobo/native/pair.py), registered as the torch operators metarobo::hinge_forces and
// metarobo::contact_torques; and metarobo::layout, the parameter layout of all native operators
// (layout.h). The physics is that of hinge.h and contact_barrier.h, the same code the Verlet run and its
// adjoint evaluate. Every loop over the batch is a `#pragma omp simd` loop; sin, cos and atan2 come from
// glibc's vector math library (libmvec), so the trigonometry runs on whole vectors of designs.
#include <ATen/core/Tensor.h>
#include <torch/library.h>

#include <cmath>
#include <string>
#include <cstdint>
#include <vector>

#include "contact_barrier.h"
#include "hinge.h"
#include "layout.h"
#include "vector_math.h"

namespace {

// Batch-first (B, ...) <-> batch-last (R, B) copies in tiles of 8 rows: every source cache line
// is read once and each of the 8 destination rows is written sequentially.
constexpr int64_t kTile = 8;

// dst[r * B + b] = src[b * ld + r * step] for r < R
template <typename T>
void gather_batch_last(const T* __restrict src, int64_t ld, int64_t step, int64_t R, int64_t B, T* __restrict dst) {
  for (int64_t r0 = 0; r0 < R; r0 += kTile) {
    const int64_t r1 = r0 + kTile < R ? r0 + kTile : R;
    for (int64_t b = 0; b < B; ++b)
      for (int64_t r = r0; r < r1; ++r) dst[r * B + b] = src[b * ld + r * step];
  }
}

// out[b * ld + r * step] += src[r * B + b] for r < R
template <typename T>
void add_batch_first(const T* __restrict src, int64_t R, int64_t B, int64_t ld, int64_t step, T* __restrict out) {
  for (int64_t r0 = 0; r0 < R; r0 += kTile) {
    const int64_t r1 = r0 + kTile < R ? r0 + kTile : R;
    for (int64_t b = 0; b < B; ++b)
      for (int64_t r = r0; r < r1; ++r) out[b * ld + r * step] += src[r * B + b];
  }
}

// q, out: (B, n, 3) batch-first. Geometry and stiffness batch-last, expanded to B and contiguous:
// centroids (n, 2, B), arms0 (n, 4, 2, B), v0 (H, 2, B), l0, ks, kshl2 (= k_shear l0^2), kr (H, B).
// hinges: (H, 4) int64 rows (a, p, b, q). The forces are added to out.
template <typename T>
void hinge_forces(int64_t B, int64_t n, int64_t H, const T* __restrict q, const T* __restrict centroids,
                  const T* __restrict arms0, const int64_t* __restrict hinges, const T* __restrict v0,
                  const T* __restrict l0, const T* __restrict ks, const T* __restrict kshl2, const T* __restrict kr,
                  T* __restrict out) {
  const int64_t nb = n * B;
  thread_local std::vector<T> buf;
  buf.resize(static_cast<size_t>(nb * (3 + 2 + 3)));
  T* __restrict qt = buf.data();   // (n, 3, B)
  T* __restrict cs = qt + 3 * nb;  // (n, 2, B): cos, sin of theta/2
  T* __restrict f = cs + 2 * nb;   // (n, 3, B)
  gather_batch_last(q, 3 * n, 1, 3 * n, B, qt);
  metarobo_vm::half_angles(qt, n, B, cs);
  for (int64_t k = 0; k < 3 * nb; ++k) f[k] = T(0);
  // the corner arms R(theta) r and positions of a hinge's two corners are made where they are used
  // rather than stored for every corner: in the rotating-squares grids a corner belongs to at most
  // one hinge, and the working set (state, half-angles, forces, inputs) stays in cache; this cut a
  // batch-64 run of the bench scene from 1.33-1.40 s to 1.14-1.29 s (docs/performance.md)
  for (int64_t h = 0; h < H; ++h) {
    const int64_t a = hinges[h * 4], p = hinges[h * 4 + 1], bb = hinges[h * 4 + 2], qc = hinges[h * 4 + 3];
    const T* rp0 = arms0 + (a * 4 + p) * 2 * B;
    const T* rq0 = arms0 + (bb * 4 + qc) * 2 * B;
    const T* ca0 = centroids + a * 2 * B;
    const T* cb0 = centroids + bb * 2 * B;
    const T* ua = qt + a * 3 * B;
    const T* ub = qt + bb * 3 * B;
    const T* csa = cs + a * 2 * B;
    const T* csb = cs + bb * 2 * B;
    const T* w0 = v0 + h * 2 * B;
    const T* l0h = l0 + h * B;
    const T* ksh = ks + h * B;
    const T* kgh = kshl2 + h * B;
    const T* krh = kr + h * B;
    T* fa = f + a * 3 * B;
    T* fb = f + bb * 3 * B;
#pragma omp simd
    for (int64_t b = 0; b < B; ++b) {
      metarobo_hinge::add_forces(b, B, csa, csb, ua, ub, ca0, cb0, rp0, rq0, w0, l0h, ksh, kgh, krh, fa, fb);
    }
  }
  add_batch_first(f, 3 * n, B, 3 * n, 1, out);
}

// Contact barrier torques (metarobo/effects/contact.py, contact_barrier.h) of the pairs (a, b) of each hinge.
// q, out: (B, n, 3); k, void1, void2: (H, B); pairs: (H, 4) hinge rows (a, p, b, q). The torques
// are added to out.
template <typename T>
void contact_torques(int64_t B, int64_t n, int64_t H, const T* __restrict q, const int64_t* __restrict pairs, const T* __restrict k, const T* __restrict void1,
                     const T* __restrict void2, double cutoff, double width, double x_min, T* __restrict out) {
  thread_local std::vector<T> buf;
  buf.resize(static_cast<size_t>(2 * n * B));
  T* __restrict th = buf.data();   // (n, B)
  T* __restrict tau = th + n * B;  // (n, B)
  gather_batch_last(q + 2, 3 * n, 3, n, B, th);
  for (int64_t i = 0; i < n * B; ++i) tau[i] = T(0);
  const T c = T(cutoff), w = T(width), inv_w = T(1.0 / width), xm = T(x_min);
  for (int64_t h = 0; h < H; ++h) {
    const int64_t a = pairs[h * 4], bb = pairs[h * 4 + 2];
    const T* tha = th + a * B;
    const T* thb = th + bb * B;
    const T* kh = k + h * B;
    const T* r1 = void1 + h * B;
    const T* r2 = void2 + h * B;
    T* ta = tau + a * B;
    T* tb = tau + bb * B;
#pragma omp simd
    for (int64_t b = 0; b < B; ++b) {
      const T d = metarobo_contact::contact_grad<T, T>(tha[b] - thb[b], r1[b], r2[b], kh[b], c, w, inv_w, xm).dth;  // dE/dtheta_a
      ta[b] -= d;
      tb[b] += d;
    }
  }
  add_batch_first(tau, n, B, 3 * n, 3, out + 2);
}

}  // namespace

namespace {

void check(const at::Tensor& t, const char* name, at::ScalarType dtype, at::IntArrayRef sizes) {
  TORCH_CHECK(t.device().is_cpu() && t.scalar_type() == dtype && t.is_contiguous() && t.sizes() == sizes, "metarobo pair kernels: ",
              name, " must be a contiguous CPU ", dtype, " tensor of size ", sizes, ", got ", t.scalar_type(), " ", t.sizes());
}

template <typename F>
void by_dtype(const at::Tensor& q, F&& fn) {
  if (q.scalar_type() == at::kDouble)
    fn(double{});
  else if (q.scalar_type() == at::kFloat)
    fn(float{});
  else
    TORCH_CHECK(false, "metarobo pair kernels: float32 or float64 states only, got ", q.scalar_type());
}

void hinge_forces_op(const at::Tensor& q_in, const at::Tensor& centroids, const at::Tensor& arms0, const at::Tensor& hinges,
                     const at::Tensor& v0, const at::Tensor& l0, const at::Tensor& ks, const at::Tensor& kshl2,
                     const at::Tensor& kr, at::Tensor& out) {
  TORCH_CHECK(q_in.dim() == 3 && q_in.size(2) == 3, "metarobo::hinge_forces: q must be (B, n, 3), got ", q_in.sizes());
  const at::Tensor q = q_in.contiguous();
  const int64_t B = q.size(0), n = q.size(1), H = hinges.size(0);
  const auto dt = q.scalar_type();
  check(out, "out", dt, q.sizes());
  check(centroids, "centroids", dt, {n, 2, B});
  check(arms0, "arms0", dt, {n, 4, 2, B});
  check(hinges, "hinges", at::kLong, {H, 4});
  check(v0, "v0", dt, {H, 2, B});
  for (const auto* t : {&l0, &ks, &kshl2, &kr}) check(*t, "hinge parameters", dt, {H, B});
  by_dtype(q, [&](auto zero) {
    using T = decltype(zero);
    hinge_forces<T>(B, n, H, q.data_ptr<T>(), centroids.data_ptr<T>(), arms0.data_ptr<T>(), hinges.data_ptr<int64_t>(),
                    v0.data_ptr<T>(), l0.data_ptr<T>(), ks.data_ptr<T>(), kshl2.data_ptr<T>(), kr.data_ptr<T>(),
                    out.data_ptr<T>());
  });
}

void contact_torques_op(const at::Tensor& q_in, const at::Tensor& pairs, const at::Tensor& k, const at::Tensor& void1,
                        const at::Tensor& void2, double cutoff, double width, double x_min, at::Tensor& out) {
  TORCH_CHECK(q_in.dim() == 3 && q_in.size(2) == 3, "metarobo::contact_torques: q must be (B, n, 3), got ", q_in.sizes());
  const at::Tensor q = q_in.contiguous();
  const int64_t B = q.size(0), H = pairs.size(0);
  const auto dt = q.scalar_type();
  check(out, "out", dt, q.sizes());
  check(pairs, "pairs", at::kLong, {H, 4});
  for (const auto* t : {&k, &void1, &void2}) check(*t, "contact parameters", dt, {H, B});
  by_dtype(q, [&](auto zero) {
    using T = decltype(zero);
    contact_torques<T>(B, q.size(1), H, q.data_ptr<T>(), pairs.data_ptr<int64_t>(), k.data_ptr<T>(), void1.data_ptr<T>(),
                       void2.data_ptr<T>(), cutoff, width, x_min, out.data_ptr<T>());
  });
}

}  // namespace

std::string layout_op() { return metarobo_layout::layout_string(); }

TORCH_LIBRARY(metarobo, m) {
  m.def("layout() -> str");
  m.def("hinge_forces(Tensor q, Tensor centroids, Tensor arms0, Tensor hinges, Tensor v0, Tensor l0, Tensor ks, "
        "Tensor kshl2, Tensor kr, Tensor(a!) out) -> ()");
  m.def("contact_torques(Tensor q, Tensor pairs, Tensor k, Tensor void1, Tensor void2, float cutoff, float width, "
        "float x_min, Tensor(a!) out) -> ()");
}

TORCH_LIBRARY_IMPL(metarobo, CatchAll, m) { m.impl("layout", &layout_op); }

TORCH_LIBRARY_IMPL(metarobo, CPU, m) {
  m.impl("hinge_forces", &hinge_forces_op);
  m.impl("contact_torques", &contact_torques_op);
}
