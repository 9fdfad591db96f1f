// Forward-mode dual numbers (value, tangent) for the adjoint's Hessian-vector products: every effect's
// energy gradient (or force law) is written once, templated on the scalar S, and evaluated on plain
// numbers (S = T: forces) or on Dual<T> seeded by the force cotangent (the reverse sweep). value() and
// the select helpers let one template branch on the value whatever S is.
#pragma once

#include <cmath>

#include "vector_math.h"

namespace metarobo_dual {

template <typename T>
struct Dual {
  T v, e;
  Dual() = default;
  Dual(T value, T tangent = T(0)) : v(value), e(tangent) {}
};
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
inline double dsqrt(double a) { return std::sqrt(a); }
inline float dsqrt(float a) { return std::sqrt(a); }
inline double datan2(double y, double x) { return metarobo_vm::vatan2(y, x); }
inline float datan2(float y, float x) { return metarobo_vm::vatan2(y, x); }

// the value of a scalar, for branches
inline double value(double x) { return x; }
inline float value(float x) { return x; }
template <typename T> inline T value(Dual<T> x) { return x.v; }

// the tangent (0 for plain numbers)
template <typename T> inline T tangent(Dual<T> x) { return x.e; }

}  // namespace metarobo_dual
