// Vector trigonometry for `#pragma omp simd` loops over the designs: glibc's vector math library
// (libmvec) provides SIMD variants of these declarations, so the compiler calls them on whole
// vectors of designs (link with -lmvec; see metarobo/fused.py for the flags).
#pragma once

#include <cstdint>

extern "C" {
#pragma omp declare simd notinbranch
double atan2(double, double);
#pragma omp declare simd notinbranch
double sin(double);
#pragma omp declare simd notinbranch
double cos(double);
#pragma omp declare simd notinbranch
float atan2f(float, float);
#pragma omp declare simd notinbranch
float sinf(float);
#pragma omp declare simd notinbranch
float cosf(float);
}

namespace metarobo_vm {
inline double vatan2(double y, double x) { return atan2(y, x); }
inline float vatan2(float y, float x) { return atan2f(y, x); }
inline double vsin(double x) { return sin(x); }
inline float vsin(float x) { return sinf(x); }
inline double vcos(double x) { return cos(x); }
inline float vcos(float x) { return cosf(x); }

// cos and sin of theta/2 of every block of a batch-last state q (n, 3, B) into cs (n, 2, B)
template <typename T>
void half_angles(const T* q, int64_t n, int64_t B, T* cs) {
  for (int64_t i = 0; i < n; ++i) {
    const T* th = q + (i * 3 + 2) * B;
    T* ch = cs + i * 2 * B;
    T* sh = ch + B;
#pragma omp simd
    for (int64_t b = 0; b < B; ++b) {
      const T half = T(0.5) * th[b];
      ch[b] = vcos(half);
      sh[b] = vsin(half);
    }
  }
}
}  // namespace metarobo_vm
