// Forward-mode dual numbers (value, tangent) for the adjoint's Hessian-vector products: every effect's
// energy gradient (or force law) is written once, templated on the scalar S, and evaluated on plain
// numbers (S = T: forces) or on Dual<T> seeded by the force cotangent (the reverse sweep). value() and
// the select helpers let one template branch on the value whatever S is.
#pragma once

#include <cmath>

#include "vector_math.h"

// the per-item laws are inlined into their batch loops, so that those vectorise (`#pragma omp simd`)
#define METAROBO_INLINE inline __attribute__((always_inline))

namespace metarobo_dual {

template <typename T>
struct Dual {
  T v, e;
};

// a plain constant as the scalar S (T or Dual<T>, tangent 0)
template <typename S>
struct Lift {
  template <typename T>
  static S of(T x) { return x; }
};
template <typename T>
struct Lift<Dual<T>> {
  static Dual<T> of(T x) { return {x, T(0)}; }
};
template <typename S, typename T>
inline S lift(T x) {
  return Lift<S>::of(x);
}
template <typename T> inline Dual<T> operator+(Dual<T> a, Dual<T> b) { return {a.v + b.v, a.e + b.e}; }
template <typename T> inline Dual<T> operator-(Dual<T> a, Dual<T> b) { return {a.v - b.v, a.e - b.e}; }
template <typename T> inline Dual<T> operator-(Dual<T> a) { return {-a.v, -a.e}; }
template <typename T> inline Dual<T> operator*(Dual<T> a, Dual<T> b) { return {a.v * b.v, a.e * b.v + a.v * b.e}; }
template <typename T> inline Dual<T> operator/(Dual<T> a, Dual<T> b) {
  const T r = T(1) / b.v;
  return {a.v * r, (a.e - a.v * r * b.e) * r};
}
template <typename T> inline Dual<T> operator+(Dual<T> a, T b) { return {a.v + b, a.e}; }
template <typename T> inline Dual<T> operator+(T a, Dual<T> b) { return {a + b.v, b.e}; }
template <typename T> inline Dual<T> operator-(Dual<T> a, T b) { return {a.v - b, a.e}; }
template <typename T> inline Dual<T> operator-(T a, Dual<T> b) { return {a - b.v, -b.e}; }
template <typename T> inline Dual<T> operator*(Dual<T> a, T b) { return {a.v * b, a.e * b}; }
template <typename T> inline Dual<T> operator*(T a, Dual<T> b) { return {a * b.v, a * b.e}; }
template <typename T> inline Dual<T> operator/(Dual<T> a, T b) { return {a.v / b, a.e / b}; }
template <typename T> inline Dual<T> operator/(T a, Dual<T> b) {
  const T r = T(1) / b.v;
  return {a * r, -a * r * r * b.e};
}
template <typename T> inline Dual<T> dsqrt(Dual<T> a) {
  const T s = std::sqrt(a.v);
  return {s, a.e * T(0.5) / s};
}
template <typename T> inline Dual<T> datan2(Dual<T> y, Dual<T> x) {
  return {metarobo_vm::vatan2(y.v, x.v), (x.v * y.e - y.v * x.e) / (x.v * x.v + y.v * y.v)};
}
template <typename T> inline Dual<T> dsin(Dual<T> a) { return {metarobo_vm::vsin(a.v), metarobo_vm::vcos(a.v) * a.e}; }
template <typename T> inline Dual<T> dcos(Dual<T> a) { return {metarobo_vm::vcos(a.v), -metarobo_vm::vsin(a.v) * a.e}; }
inline double dsin(double a) { return metarobo_vm::vsin(a); }
inline float dsin(float a) { return metarobo_vm::vsin(a); }
inline double dcos(double a) { return metarobo_vm::vcos(a); }
inline float dcos(float a) { return metarobo_vm::vcos(a); }
inline double dsqrt(double a) { return std::sqrt(a); }
inline float dsqrt(float a) { return std::sqrt(a); }
inline double datan2(double y, double x) { return metarobo_vm::vatan2(y, x); }
inline float datan2(float y, float x) { return metarobo_vm::vatan2(y, x); }

// Forward-mode dual numbers with N tangents: the gradient of a scalar law over N inputs in one
// evaluation (relative_damping.h), where N seeded Dual<T> evaluations would repeat the values' work.
template <typename T, int N>
struct DualN {
  T v;
  T e[N];
};
template <typename T, int N>
inline DualN<T, N> constant(T x) {
  DualN<T, N> r;
  r.v = x;
  for (int i = 0; i < N; ++i) r.e[i] = T(0);
  return r;
}
// a + s b (tangents), with the value v
template <typename T, int N>
inline DualN<T, N> combine(T v, const DualN<T, N>& a, T sa, const DualN<T, N>& b, T sb) {
  DualN<T, N> r;
  r.v = v;
  for (int i = 0; i < N; ++i) r.e[i] = sa * a.e[i] + sb * b.e[i];
  return r;
}
template <typename T, int N>
inline DualN<T, N> scaled(T v, const DualN<T, N>& a, T s) {
  DualN<T, N> r;
  r.v = v;
  for (int i = 0; i < N; ++i) r.e[i] = s * a.e[i];
  return r;
}
template <typename T, int N> inline DualN<T, N> operator+(const DualN<T, N>& a, const DualN<T, N>& b) { return combine(a.v + b.v, a, T(1), b, T(1)); }
template <typename T, int N> inline DualN<T, N> operator-(const DualN<T, N>& a, const DualN<T, N>& b) { return combine(a.v - b.v, a, T(1), b, T(-1)); }
template <typename T, int N> inline DualN<T, N> operator-(const DualN<T, N>& a) { return scaled(-a.v, a, T(-1)); }
template <typename T, int N> inline DualN<T, N> operator*(const DualN<T, N>& a, const DualN<T, N>& b) { return combine(a.v * b.v, a, b.v, b, a.v); }
template <typename T, int N> inline DualN<T, N> operator/(const DualN<T, N>& a, const DualN<T, N>& b) {
  const T r = T(1) / b.v, v = a.v * r;
  return combine(v, a, r, b, -v * r);
}
template <typename T, int N> inline DualN<T, N> operator+(const DualN<T, N>& a, T b) { return scaled(a.v + b, a, T(1)); }
template <typename T, int N> inline DualN<T, N> operator+(T a, const DualN<T, N>& b) { return scaled(a + b.v, b, T(1)); }
template <typename T, int N> inline DualN<T, N> operator-(const DualN<T, N>& a, T b) { return scaled(a.v - b, a, T(1)); }
template <typename T, int N> inline DualN<T, N> operator-(T a, const DualN<T, N>& b) { return scaled(a - b.v, b, T(-1)); }
template <typename T, int N> inline DualN<T, N> operator*(const DualN<T, N>& a, T b) { return scaled(a.v * b, a, b); }
template <typename T, int N> inline DualN<T, N> operator*(T a, const DualN<T, N>& b) { return scaled(a * b.v, b, a); }
template <typename T, int N> inline DualN<T, N> operator/(const DualN<T, N>& a, T b) { return scaled(a.v / b, a, T(1) / b); }
template <typename T, int N> inline DualN<T, N> operator/(T a, const DualN<T, N>& b) {
  const T r = T(1) / b.v;
  return scaled(a * r, b, -a * r * r);
}
template <typename T, int N> inline DualN<T, N> dsqrt(const DualN<T, N>& a) {
  const T s = std::sqrt(a.v);
  return scaled(s, a, T(0.5) / s);
}
template <typename T, int N>
struct Lift<DualN<T, N>> {
  static DualN<T, N> of(T x) { return constant<T, N>(x); }
};

// the value of a scalar, for branches
inline double value(double x) { return x; }
inline float value(float x) { return x; }
template <typename T> inline T value(Dual<T> x) { return x.v; }
template <typename T, int N> inline T value(const DualN<T, N>& x) { return x.v; }

// the tangent (0 for plain numbers)
template <typename T> inline T tangent(Dual<T> x) { return x.e; }

// The cotangents g (NI) of a law's inputs x (NI) from the cotangents w (NO) of its outputs: one dual
// evaluation per input (those with active[j], or all; the others get 0). f(const Dual<T>* x, Dual<T>* y)
// is the law templated on the scalar, the same code the forward pass runs on plain numbers. For the
// laws with few inputs per item (a strut, a floor corner), where a hand-written reverse would be a
// second copy of the physics.
template <int NI, int NO, typename T, typename F>
METAROBO_INLINE void vjp(F&& f, const T* x, const T* w, const bool* active, T* g) {
  Dual<T> xd[NI], yd[NO];
  for (int i = 0; i < NI; ++i) xd[i] = Dual<T>{x[i], T(0)};
  for (int j = 0; j < NI; ++j) {
    g[j] = T(0);
    if (active && !active[j]) continue;
    xd[j].e = T(1);
    f(xd, yd);
    T s = T(0);
    for (int k = 0; k < NO; ++k) s += w[k] * yd[k].e;
    g[j] = s;
    xd[j].e = T(0);
  }
}

}  // namespace metarobo_dual
