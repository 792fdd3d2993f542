// Scalar maths of the kernel: min / max / clamp, the finite test, the vectorisable exp and the
// sigmoid. Part of one ISA's copy of the kernel (see kernel_call.h).
//
// Per-pixel code (this file, kernel_pair.h, the loops of kernel_sums.h) uses no host-only
// construct: no allocation, no standard library, no exceptions; every such function carries
// HDAO_HD, empty here, where a device compiler including these headers would add its qualifier.
#pragma once
#include <stdint.h>

#include "kernel_constants.h"

#ifndef HDAO_ISA_NS
#error "HDAO_ISA_NS must name the instruction set this copy is compiled for"
#endif
#ifndef HDAO_HD
#define HDAO_HD
#endif
#define HDAO_INLINE HDAO_HD inline __attribute__((always_inline))

namespace hdao {
namespace HDAO_ISA_NS {
namespace {

HDAO_INLINE double fma_(double a, double b, double c) { return __builtin_fma(a, b, c); }
HDAO_INLINE float fma_(float a, float b, float c) { return __builtin_fmaf(a, b, c); }
template <class T> HDAO_INLINE T min_(T a, T b) { return b < a ? b : a; }
template <class T> HDAO_INLINE T max_(T a, T b) { return a < b ? b : a; }
template <class T> HDAO_INLINE T clamp_(T x, T lo, T hi) { return min_(max_(x, lo), hi); }
template <class T> HDAO_INLINE T abs_(T a) { return a < T(0) ? -a : a; }
// An index clamped to [0, n) (clamp-to-edge reads).
HDAO_INLINE int clamp_index(int64_t v, int n) { return v < 0 ? 0 : (v > n - 1 ? n - 1 : (int)v); }
template <class T> HDAO_INLINE bool finite(T x);
template <> HDAO_INLINE bool finite(double x) {
  return __builtin_fabs(x) <= 1.7976931348623157e308;
}
template <> HDAO_INLINE bool finite(float x) { return __builtin_fabsf(x) <= 3.40282347e38f; }
HDAO_INLINE double sqrt_(double x) { return __builtin_sqrt(x); }
HDAO_INLINE float sqrt_(float x) { return __builtin_sqrtf(x); }
// sign(x) as torch's abs backward uses it (0 at 0).
template <class T> HDAO_INLINE T sign_(T x) { return x > T(0) ? T(1) : (x < T(0) ? T(-1) : T(0)); }

// exp for arguments the callers keep in range (|x| below ~700 in double, ~87 in float):
// Cody-Waite reduction x = n ln2 + r, |r| <= ln2 / 2, a polynomial for e^r, and 2^n built
// from the bits of the rounding shifter. Branch-free, so loops over it vectorise.
HDAO_INLINE double vexp(double x) {
  const double shift = 0x1.8p52, l2e = 1.4426950408889634;
  const double ln2_hi = 6.93147180369123816490e-01, ln2_lo = 1.90821492927058770002e-10;
  const double t = x * l2e + shift;
  const double n = t - shift;
  double r = x - n * ln2_hi;
  r = r - n * ln2_lo;
  const uint64_t sb = (__builtin_bit_cast(uint64_t, t) << 52) + (uint64_t(1023) << 52);
  const double scale = __builtin_bit_cast(double, sb);
  // Taylor to degree 13: its remainder is far below an ulp on |r| <= ln2 / 2.
  double p = 1.0 / 6227020800.0;
  p = fma_(p, r, 1.0 / 479001600.0);
  p = fma_(p, r, 1.0 / 39916800.0);
  p = fma_(p, r, 1.0 / 3628800.0);
  p = fma_(p, r, 1.0 / 362880.0);
  p = fma_(p, r, 1.0 / 40320.0);
  p = fma_(p, r, 1.0 / 5040.0);
  p = fma_(p, r, 1.0 / 720.0);
  p = fma_(p, r, 1.0 / 120.0);
  p = fma_(p, r, 1.0 / 24.0);
  p = fma_(p, r, 1.0 / 6.0);
  p = fma_(p, r, 0.5);
  const double y = fma_(p, r * r, r);  // e^r - 1
  return fma_(y, scale, scale);
}

HDAO_INLINE float vexp(float x) {
  const float shift = 0x1.8p23f, l2e = 1.44269504088896341f;
  const float c1 = 0.693359375f, c2 = -2.12194440e-4f;  // ln2 = c1 + c2 (Cephes)
  const float t = x * l2e + shift;
  const float n = t - shift;
  float r = x - n * c1;
  r = r - n * c2;
  const uint32_t sb = (__builtin_bit_cast(uint32_t, t) << 23) + (uint32_t(127) << 23);
  const float scale = __builtin_bit_cast(float, sb);
  float p = 1.9875691500e-4f;  // Cephes expf minimax polynomial
  p = fma_(p, r, 1.3981999507e-3f);
  p = fma_(p, r, 8.3334519073e-3f);
  p = fma_(p, r, 4.1665795894e-2f);
  p = fma_(p, r, 1.6666665459e-1f);
  p = fma_(p, r, 5.0000001201e-1f);
  const float y = fma_(p, r * r, r);
  return fma_(y, scale, scale);
}

// exp(x) with x clamped to [lo, hi].
template <class T> HDAO_INLINE T exp_clamped(T x, T lo, T hi) { return vexp(clamp_(x, lo, hi)); }

// sigmoid(x), its exp argument clamped so that neither overflow nor a subnormal result occurs.
template <class T> HDAO_INLINE T sigmoid(T x) {
  const T bound = Constants<T>::sigmoid_arg;
  const T e = exp_clamped(-x, -bound, bound);
  return T(1) / (T(1) + e);
}

}  // namespace
}  // namespace HDAO_ISA_NS
}  // namespace hdao
