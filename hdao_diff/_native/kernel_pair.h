// The valley test of one texel pair (_kernel._denoms, pair_value, pair_grads), in one place:
// its value, its derivatives, and the reflected form of the soft passes.
//
// A pair is a centre texel's depth differences dA, dB to the sample A and its twin B. Hard: the
// pair counts when a < d < r for both. Soft: v = 1 / (D(dA) D(dB)), D(d) = (1 + e1)(1 + e2) with
// e1 = exp((a - d) ia), e2 = exp((d - r) ir), dropped (0) once its product passes 1 / cut
// (Constants::cut, _kernel.cutoff). Its derivatives all follow from v and the four sigmoid
// complements q = e / (1 + e) (`valley_grads`): the direct form computes the q's from the four
// exponentials, the reflected form (`reflected_b`) from the twin pixel's two (see
// kernel_sums.h); both feed the one `valley_grads`.
#pragma once
#include "kernel_math.h"

namespace hdao {
namespace HDAO_ISA_NS {
namespace {

// The soft test's scales for one batch item.
template <class T> struct Valley {
  T a, r;       // accept and reject radii
  T ia, ir;     // their inverse temperatures (`TemperatureScales`)
  T lim, lim1;  // -log(cut) and -log(cut) + 1: the exponentials' argument bounds
  T big;        // 1 / cut: a pair whose product of denominators passes it is dropped
};

template <class T> HDAO_INLINE T x_accept(T d, const Valley<T>& s) { return (s.a - d) * s.ia; }
template <class T> HDAO_INLINE T x_reject(T d, const Valley<T>& s) { return (d - s.r) * s.ir; }

// Hard mode: w when both differences lie strictly inside (a, r), else 0.
template <class T> HDAO_INLINE T hard_pair(T dA, T dB, T a, T r, T w) {
  return ((dA > a) & (dA < r) & (dB > a) & (dB < r)) ? w : T(0);
}

// The soft pair's value.
template <class T> HDAO_INLINE T valley_value(T dA, T dB, const Valley<T>& s) {
  const T e1a = exp_clamped(x_accept(dA, s), -s.lim, s.lim1);
  const T e2a = exp_clamped(x_reject(dA, s), -s.lim, s.lim1);
  const T e1b = exp_clamped(x_accept(dB, s), -s.lim, s.lim1);
  const T e2b = exp_clamped(x_reject(dB, s), -s.lim, s.lim1);
  const T prod = ((T(1) + e1a) * (T(1) + e2a)) * ((T(1) + e1b) * (T(1) + e2b));
  const T v = T(1) / min_(prod, s.big);
  return prod < s.big ? v : T(0);
}

// The pair's value and its four sigmoid complements q = e / (1 + e) (0 when dropped).
template <class T> struct PairTerms { T v, q1a, q2a, q1b, q2b; };

// The pair's value v and d v/d dA, d v/d dB, and the integrands of d/da (times -ia), d/dr
// (times ir), d/dia and d/dir: _kernel.pair_grads with c = 1.
template <class T> struct PairD { T v, gA, gB, ga, gr, gia, gir; };

template <class T>
HDAO_INLINE PairD<T> valley_grads(const PairTerms<T>& p, T dA, T dB, const Valley<T>& s) {
  PairD<T> o;
  o.v = p.v;
  o.gA = p.v * (p.q1a * s.ia - p.q2a * s.ir);
  o.gB = p.v * (p.q1b * s.ia - p.q2b * s.ir);
  o.ga = p.v * (p.q1a + p.q1b);
  o.gr = p.v * (p.q2a + p.q2b);
  o.gia = p.v * (p.q1a * (dA - s.a) + p.q1b * (dB - s.a));
  o.gir = p.v * (p.q2a * (s.r - dA) + p.q2b * (s.r - dB));
  return o;
}

// The direct form: the four exponentials (those below the cutoff exactly 0).
template <class T> HDAO_INLINE PairD<T> valley_direct(T dA, T dB, const Valley<T>& s) {
  const T x1a = x_accept(dA, s), x2a = x_reject(dA, s);
  const T x1b = x_accept(dB, s), x2b = x_reject(dB, s);
  T e1a = exp_clamped(x1a, -s.lim, s.lim1), e2a = exp_clamped(x2a, -s.lim, s.lim1);
  T e1b = exp_clamped(x1b, -s.lim, s.lim1), e2b = exp_clamped(x2b, -s.lim, s.lim1);
  e1a = x1a < -s.lim ? T(0) : e1a;
  e2a = x2a < -s.lim ? T(0) : e2a;
  e1b = x1b < -s.lim ? T(0) : e1b;
  e2b = x2b < -s.lim ? T(0) : e2b;
  const T d1a = T(1) + e1a, d2a = T(1) + e2a, d1b = T(1) + e1b, d2b = T(1) + e2b;
  const T pa = d1a * d2a, pb = d1b * d2b;
  const T prod = pa * pb;
  const T v0 = T(1) / min_(prod, s.big);
  PairTerms<T> p;
  p.v = prod < s.big ? v0 : T(0);
  const T u = p.v * pb, t = p.v * pa;  // 1 / P_A and 1 / P_B (0 with v)
  p.q1a = e1a * (u * d2a), p.q2a = e2a * (u * d1a);
  p.q1b = e1b * (t * d2b), p.q2b = e2b * (t * d1b);
  return valley_grads(p, dA, dB, s);
}

// The reflected form. The B sample's D(dB) is Db / Nb with its q1 = n1b / Db, q2 = n2b / Db:
// reflected, from the exponentials E1p, E2p of the twin pixel's A sample (e1' = c1 / e1,
// e2' = c2 / e2, c1 = exp(2 a ia), c2 = exp(-2 r ir): D(dB) = (e1 + c1)(e2 + c2) / (e1 e2)), or
// direct where the twin pixel is outside the image.
template <class T> struct BTerm { T Nb, Db, n1b, n2b; };

// The item's constants of the reflected form (set by `set_item`).
template <class T> struct Reflection {
  bool on;           // whether the reflected form is exact at this temperature
  T c1, c2;          // exp(2 a ia), exp(-2 r ir)
  T c1_cap, c2_cap;  // c1 K, c2 K (K = Constants::reflect_cap): above, the sigmoid is 1 in T
  T e_cap;           // exp(lim + 1): an exponential above it drops its pair
};

template <class T, bool REFL>
HDAO_INLINE BTerm<T> reflected_b(T dB, T E1p, T E2p, const Valley<T>& s, const Reflection<T>& rf) {
  BTerm<T> o;
  if (REFL) {
    // Bounded so that Nb, Db never overflow.
    const T e1 = min_(E1p, rf.c1_cap), e2 = min_(E2p, rf.c2_cap);
    const T f1 = e1 + rf.c1, f2 = e2 + rf.c2;
    o.Nb = e1 * e2, o.Db = f1 * f2, o.n1b = rf.c1 * f2, o.n2b = rf.c2 * f1;
  } else {
    const T L = Constants<T>::reflect_arg;
    const T e1 = min_(exp_clamped(x_accept(dB, s), -L, L), rf.e_cap);
    const T e2 = min_(exp_clamped(x_reject(dB, s), -L, L), rf.e_cap);
    const T d1 = T(1) + e1, d2 = T(1) + e2;
    o.Nb = T(1), o.Db = d1 * d2, o.n1b = e1 * d2, o.n2b = e2 * d1;
  }
  return o;
}

// The pair's terms from the A sample's exponentials and the B sample's terms, with one
// division: with t = Da Db, 1 / Da = Db / t and 1 / Db = Da / t. kept: not dropped.
template <class T>
HDAO_INLINE PairTerms<T> reflected_terms(T E1a, T E2a, const BTerm<T>& b, const Valley<T>& s,
                                         const Reflection<T>& rf, bool grad, bool& kept) {
  const T e1a = min_(E1a, rf.e_cap), e2a = min_(E2a, rf.e_cap);  // above e_cap: dropped
  const T d1a = T(1) + e1a, d2a = T(1) + e2a;
  const T Da = d1a * d2a;
  const T t = Da * b.Db;
  kept = t < s.big * b.Nb;
  PairTerms<T> p;
  p.v = kept ? b.Nb / t : T(0);
  if (!grad) return p;
  const T rt = T(1) / t;
  const T inv_da = rt * b.Db, inv_db = rt * Da;
  // a dropped pair's terms may overflow (inf * 0): selected away
  p.q1a = kept ? e1a * d2a * inv_da : T(0), p.q2a = kept ? e2a * d1a * inv_da : T(0);
  p.q1b = kept ? b.n1b * inv_db : T(0), p.q2b = kept ? b.n2b * inv_db : T(0);
  return p;
}

}  // namespace
}  // namespace HDAO_ISA_NS
}  // namespace hdao
