// The HDAO operator after depth preparation, mirroring hdao_diff/_kernel.py: forward, JVP with
// k tangents, VJP recomputing per pixel. Compiled once per instruction set with HDAO_ISA_NS set
// (baseline, avx2, avx512): everything here has internal linkage but the per-ISA table, and no
// standard-library template is used, so no inline function compiled for one ISA can be picked
// by the linker for another.
//
// Layout of the work: rows are split into fixed tiles (their height depends on the pattern,
// never on the thread count), so every pixel runs the same arithmetic whatever the threads.
// The VJP scatters into its outputs in two phases (even tiles, then odd tiles, tiles at least
// twice the rows a pixel reaches), so every output receives its terms in one fixed order.
// Within a row the loops run over columns with a fixed sample, which the compiler vectorises;
// clamp-to-edge reads are index clamps on the border columns only. Sky is a far-in-front
// sentinel in the value planes, so no loop tests it per sample.
// The soft passes compute each texel pair's two exponentials once and reflect them for the
// twin sample (`reflect_exps`), at temperatures where that is exact to working precision; the
// definition's four-exponential form (`soft_pair`, `soft_pair_d`) runs otherwise.
// Floating point: no contraction (-ffp-contract=off) except the explicit fma of exp's
// polynomial, so every ISA copy gives the same bits. Denormals are flushed in the pool's
// threads (pool.cc), so no pass slows down on them.
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#include "hdao_internal.h"

#ifndef HDAO_ISA_NS
#error "HDAO_ISA_NS must name the instruction set this copy is compiled for"
#endif
#define HDAO_STR2(x) #x
#define HDAO_STR(x) HDAO_STR2(x)
#define HDAO_INLINE inline __attribute__((always_inline))

namespace hdao {
namespace HDAO_ISA_NS {
namespace {

// ---------------------------------------------------------------------------------------------
// Scalars

HDAO_INLINE double fma_(double a, double b, double c) { return __builtin_fma(a, b, c); }
HDAO_INLINE float fma_(float a, float b, float c) { return __builtin_fmaf(a, b, c); }
template <class T> HDAO_INLINE T mn(T a, T b) { return b < a ? b : a; }
template <class T> HDAO_INLINE T mx(T a, T b) { return a < b ? b : a; }
template <class T> HDAO_INLINE T absv(T a) { return a < T(0) ? -a : a; }
HDAO_INLINE int clampi(int64_t v, int n) { return v < 0 ? 0 : (v > n - 1 ? n - 1 : (int)v); }
template <class T> HDAO_INLINE bool finite(T x);
template <> HDAO_INLINE bool finite(double x) { return __builtin_fabs(x) <= 1.7976931348623157e308; }
template <> HDAO_INLINE bool finite(float x) { return __builtin_fabsf(x) <= 3.40282347e38f; }
HDAO_INLINE double sqrt_(double x) { return __builtin_sqrt(x); }
HDAO_INLINE float sqrt_(float x) { return __builtin_sqrtf(x); }
// sign(x) as torch's abs backward uses it (0 at 0).
template <class T> HDAO_INLINE T sgn(T x) { return x > T(0) ? T(1) : (x < T(0) ? T(-1) : T(0)); }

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

// one: the bound K of `b_term`'s reflected exponentials (relative to c1, c2).
// sig: the sigmoids' exp argument bound. exp: the reflected forward's bound on its exp
// arguments; 2 / T must stay below exp - lim - margin so that a clamped sample's reflection is
// dropped (or rounds 1 + e to 1) exactly as the direct test. sky: the value planes' stand-in
// for a sky texel, so far in front that every pair with a sky sample is dropped.
template <class T> struct Lim;
template <> struct Lim<double> {
  static constexpr double sig = 700.0, exp = 700.0, margin = 5.0, sky = -1e300;
  static constexpr double one = 3.4934271057485095e19;  // K = e^45: 1 / (1 + 1/K) rounds to 1
};
template <> struct Lim<float> {
  static constexpr float sig = 80.0f, exp = 86.0f, margin = 5.0f, sky = -1e30f;
  static constexpr float one = 65659968.0f;  // K = e^18
};

// sigmoid(x), its exp argument clamped so that neither overflow nor a subnormal result occurs.
template <class T> HDAO_INLINE T sigmoid(T x) {
  const T e = vexp(mn(mx(-x, -Lim<T>::sig), Lim<T>::sig));
  return T(1) / (T(1) + e);
}

// ---------------------------------------------------------------------------------------------
// The valley tests (see _kernel._denoms, pair_value, pair_grads)

template <class T> struct Soft {
  T a, r, ia, ir;  // accept, reject, their inverse temperatures
  T lim, lim1;     // -log(cut), -log(cut) + 1
  T big;           // 1 / cut
};

template <class T> HDAO_INLINE T soft_pair(T dA, T dB, const Soft<T>& s) {
  const T e1a = vexp(mn(mx((s.a - dA) * s.ia, -s.lim), s.lim1));
  const T e2a = vexp(mn(mx((dA - s.r) * s.ir, -s.lim), s.lim1));
  const T e1b = vexp(mn(mx((s.a - dB) * s.ia, -s.lim), s.lim1));
  const T e2b = vexp(mn(mx((dB - s.r) * s.ir, -s.lim), s.lim1));
  const T prod = ((T(1) + e1a) * (T(1) + e2a)) * ((T(1) + e1b) * (T(1) + e2b));
  const T v = T(1) / mn(prod, s.big);
  return prod < s.big ? v : T(0);
}

// The pair's value v and d v/d dA, d v/d dB, and the integrands of d/da (times -ia), d/dr
// (times ir), d/dia and d/dir: _kernel.pair_grads with c = 1.
template <class T> struct PairD { T v, gA, gB, ga, gr, gia, gir; };

template <class T> HDAO_INLINE PairD<T> soft_pair_d(T dA, T dB, const Soft<T>& s) {
  const T x1a = (s.a - dA) * s.ia, x2a = (dA - s.r) * s.ir;
  const T x1b = (s.a - dB) * s.ia, x2b = (dB - s.r) * s.ir;
  T e1a = vexp(mn(mx(x1a, -s.lim), s.lim1)), e2a = vexp(mn(mx(x2a, -s.lim), s.lim1));
  T e1b = vexp(mn(mx(x1b, -s.lim), s.lim1)), e2b = vexp(mn(mx(x2b, -s.lim), s.lim1));
  e1a = x1a < -s.lim ? T(0) : e1a;
  e2a = x2a < -s.lim ? T(0) : e2a;
  e1b = x1b < -s.lim ? T(0) : e1b;
  e2b = x2b < -s.lim ? T(0) : e2b;
  const T d1a = T(1) + e1a, d2a = T(1) + e2a, d1b = T(1) + e1b, d2b = T(1) + e2b;
  const T pa = d1a * d2a, pb = d1b * d2b;
  const T prod = pa * pb;
  const T v0 = T(1) / mn(prod, s.big);
  const T v = prod < s.big ? v0 : T(0);
  const T u = v * pb, t = v * pa;  // 1 / P_A and 1 / P_B (0 with v)
  const T q1a = e1a * (u * d2a), q2a = e2a * (u * d1a);
  const T q1b = e1b * (t * d2b), q2b = e2b * (t * d1b);
  PairD<T> o;
  o.v = v;
  o.gA = v * (q1a * s.ia - q2a * s.ir);
  o.gB = v * (q1b * s.ia - q2b * s.ir);
  o.ga = v * (q1a + q1b);
  o.gr = v * (q2a + q2b);
  o.gia = v * (q1a * (dA - s.a) + q1b * (dB - s.a));
  o.gir = v * (q2a * (s.r - dA) + q2b * (s.r - dB));
  return o;
}

// ---------------------------------------------------------------------------------------------
// Per-call and per-item state

struct Sample {
  int dx, dy;
  double w;
};

template <class T> struct Item {
  // inputs of this batch item
  const T* z;
  const T* n;  // raw normals (3, H, W) or null
  const uint8_t* m;
  const T* p;
  // derived parameters
  T reject, accept, inten, ns, aa, temp;
  T q;  // intensity / (k * total)
  Soft<T> sp;
  T iang;
  // soft_scales derivatives
  T dia_dm, dm_da, dm_dr, dir_dr, diang_daa;
  // The reflected passes (see `reflect_exps`): exp(2 a ia), exp(-2 r ir), and whether they
  // and the sample exponentials stay in range at this temperature.
  bool reflect;
  T c1, c2;
  T kc1, kc2;  // c1 K, c2 K: reflected e's above these have a sigmoid of 1 in T
  T b1;        // exp(lim + 1): an e above it drops its pair
};

// Scratch a row needs, per participating thread.
// Row-sized buffers, then tile-sized ones: the occlusion sums, the reflected passes' sample
// exponentials (the tile's rows and those its B samples lie on), the derivative sums per pixel
// (see `grad_cols`) and the JVP's sample-tangent sums (tk_rows of them).
template <class T> struct Rows {
  T *zc, *znc, *occ, *Sc, *Scn, *Sa, *Sr, *Sia, *Sir, *Sns, *cAz, *cBz, *cAn, *cBn, *G, *Tk;
  T *occT, *E1, *E2, *tS, *tTk;  // tS: Sc, Scn, Sa, Sr, Sia, Sir, Sns, each tile-sized
};
constexpr int kRowBufs = 15;  // arrays before Tk

template <class T> struct Call {
  const hdao_config* c;
  int H, W;
  int64_t HW;
  bool normals, mask, soft;
  int n_threads;
  const Sample* smp;  // G * 4 lane samples
  int n_smp;
  int tile;  // rows per tile
  int64_t n_tiles;
  Item<T> it;
  // planes (per item)
  T* zs;   // value plane: z, sky as the sentinel (H, W)
  T* nh;   // unit normals (3, H, W)
  T* zn;   // normal-offset Z (H, W)
  T* dzn;  // JVP: spatial tangents of zn (KC, H, W)
  T* cpx;  // VJP: d loss / d occlusion sum
  T* gG;   // VJP: d loss / d gate
  T* gzn;  // VJP: gradient of zn
  T* gnh;  // VJP: gradient of unit normals (3, H, W)
  T* scratch;  // per-slot row buffers
  int64_t row_stride;  // elements of scratch per slot
  int tk_rows;         // rows of Tk (JVP tangents)
  int smp_reach;       // the largest |dy| of a sample
  double* part;        // per-tile partial sums (kParts each)
  // JVP
  int kc;  // tangents in this chunk
  const T* tz;  // (kc, H, W) or null
  const T* tn;  // (kc, 3, H, W) or null
  const T* tp;  // (kc, NPARAM)
  T* ao;
  T* tao;  // (kc, H, W)
  T* res;  // forward: the residual (2, H, W) for the VJP (occlusion sum, gate), or null
  const T* res_in;  // VJP: that residual, or null (recompute the forward)
  // VJP
  const T* g;
  T* gz;
  T* gn;
  int phase;  // two-phase scatter: 0 even tiles, 1 odd tiles
  int32_t status;
};

constexpr int kParts = 8;
enum { P_A, P_R, P_IA, P_IR, P_NS, P_I, P_AA, P_IANG };

// A sample's offset along an axis of n texels, in 64 bits and clamped to +-n: every read at a
// farther offset lands on the same border texel (and no B sample there is ever reflected), so
// the results are those of the unclamped offset, and no index the kernel forms can overflow.
HDAO_INLINE int sample_offset(int32_t gather, int32_t lane, int n) {
  const int64_t d = (int64_t)gather + lane;
  return d < -n ? -n : (d > n ? n : (int)d);
}

// Rows of the reflected passes' exponential buffers: a tile and the rows its B samples lie on.
template <class T> int64_t exp_rows(const Call<T>& k) {
  return mn<int64_t>((int64_t)k.tile + k.smp_reach, k.H);
}

template <class T> Rows<T> rows_of(const Call<T>& k, int slot) {
  T* b = k.scratch + (int64_t)slot * k.row_stride;
  const int64_t W = k.W;
  Rows<T> r;
  T** f[] = {&r.zc, &r.znc, &r.occ, &r.Sc, &r.Scn, &r.Sa, &r.Sr, &r.Sia,
             &r.Sir, &r.Sns, &r.cAz, &r.cBz, &r.cAn, &r.cBn, &r.G, &r.Tk};
  for (int i = 0; i < kRowBufs + 1; ++i) *f[i] = b + i * W;
  T* t = b + (kRowBufs + k.tk_rows) * W;
  const int64_t tw = (int64_t)k.tile * W, ew = exp_rows(k) * W;
  r.occT = t, t += tw;
  r.E1 = t, t += ew;
  r.E2 = t, t += ew;
  r.tS = t, t += 7 * tw;
  r.tTk = t;
  return r;
}

template <class T> int32_t set_item(Call<T>& k, int64_t b, hdao_strides s, const T* z,
                                    const T* n, const uint8_t* m, const T* p) {
  Item<T>& it = k.it;
  it.z = z + b * s.z;
  it.n = n ? n + b * s.normals : nullptr;
  it.m = m ? m + b * s.mask : nullptr;
  it.p = p + b * s.params;
  const T* q = it.p;
  it.reject = q[HDAO_REJECT];
  it.accept = q[HDAO_ACCEPT];
  it.inten = q[HDAO_INTENSITY];
  it.ns = k.normals ? q[HDAO_NORMAL_SCALE] : T(0);
  it.aa = k.normals ? q[HDAO_ACCEPT_ANGLE] : T(0);
  it.temp = k.soft ? q[HDAO_TEMPERATURE] : T(0);
  if (!finite(it.accept) || !finite(it.inten) || !finite(it.ns) || !finite(it.aa))
    return kBadParam;
  if (!(it.reject > T(0)) || !finite(it.reject)) return kBadReject;
  if (k.soft && (!(it.temp > T(0)) || !finite(it.temp))) return kBadTemperature;
  it.q = it.inten / (T)k.c->norm;
  Soft<T>& sp = it.sp;
  sp.a = it.accept;
  sp.r = it.reject;
  // cut = tiny^(1/3) of T (see _kernel.cutoff), computed in double as Python does.
  const double cut = sizeof(T) == 4 ? 2.2737367544323206e-13 : 2.8134813001038266e-103;
  const double lim = sizeof(T) == 4 ? 29.112182530740236 : 236.43152524014614;
  sp.lim = (T)lim;
  sp.lim1 = (T)(lim + 1.0);
  sp.big = (T)(1.0 / cut);
  if (k.soft) {
    // _params.soft_scales, and its derivatives as autodiff takes them (maximum: half each at a
    // tie; clip: the gradient passes where lo <= x).
    const T fr = (T)k.c->accept_floor * it.reject;
    const T mval = mx(it.accept, fr);
    sp.ia = T(1) / (it.temp * mval);
    sp.ir = T(1) / (it.temp * it.reject);
    it.dia_dm = -it.temp * sp.ia * sp.ia;
    it.dm_da = it.accept > fr ? T(1) : (it.accept == fr ? T(0.5) : T(0));
    it.dm_dr = (T)k.c->accept_floor * (it.accept < fr ? T(1) : (it.accept == fr ? T(0.5) : T(0)));
    it.dir_dr = -it.temp * sp.ir * sp.ir;
    const T one_m = T(1) - it.aa;
    const T af = (T)k.c->angle_floor;
    it.iang = T(1) / (it.temp * mx(one_m, af));
    it.diang_daa = one_m >= af ? it.temp * it.iang * it.iang : T(0);
    const double span = 2.0 * (double)mx(it.accept * sp.ia, it.reject * sp.ir);
    it.reflect = span <= (double)Lim<T>::exp - lim - (double)Lim<T>::margin;
    it.c1 = it.reflect ? vexp(T(2) * it.accept * sp.ia) : T(0);
    it.c2 = it.reflect ? vexp(T(-2) * it.reject * sp.ir) : T(0);
    it.kc1 = it.c1 * Lim<T>::one, it.kc2 = it.c2 * Lim<T>::one;
    it.b1 = (T)__builtin_exp(lim + 1.0);
  } else {
    it.reflect = false;
    it.c1 = it.c2 = it.kc1 = it.kc2 = it.b1 = T(0);
    sp.ia = sp.ir = it.iang = T(0);
    it.dia_dm = it.dm_da = it.dm_dr = it.dir_dr = it.diang_daa = T(0);
  }
  return kOk;
}

// ---------------------------------------------------------------------------------------------
// Normals: unit normals, the normal-offset plane, the gate

// inv = 1 / sqrt(max(|n|^2, 1e-30)) and whether the max passes the gradient (|n|^2 >= 1e-30).
template <class T> HDAO_INLINE T inv_len(T x, T y, T z, bool& pass) {
  const T sq = (x * x + y * y) + z * z;
  pass = sq >= T(1e-30);
  return T(1) / sqrt_(mx(sq, T(1e-30)));
}

// The value planes of rows [r0, r1): zs = z with sky replaced by the sentinel and, with
// normals, zn = zf + nhat_z * normal_scale (the sentinel on sky) and (if `unit`) nhat itself.
template <class T> void value_planes(Call<T>& k, int r0, int r1, bool unit) {
  const int64_t HW = k.HW, W = k.W;
  const Item<T>& it = k.it;
  for (int64_t j = (int64_t)r0 * W; j < (int64_t)r1 * W; ++j)
    k.zs[j] = finite(it.z[j]) ? it.z[j] : Lim<T>::sky;
  if (!k.normals) return;
  for (int i = r0; i < r1; ++i) {
    const int64_t o = (int64_t)i * W;
    if (unit) {
      for (int64_t j = o; j < o + W; ++j) {
        const T x = it.n[j], y = it.n[HW + j], z = it.n[2 * HW + j];
        const T sq = (x * x + y * y) + z * z;
        const T l = sqrt_(mx(sq, T(1e-30)));
        k.nh[j] = x / l, k.nh[HW + j] = y / l, k.nh[2 * HW + j] = z / l;
      }
    }
    for (int64_t j = o; j < o + W; ++j) {
      const T zz = it.z[j];
      k.zn[j] = finite(zz) ? zz + k.nh[2 * HW + j] * it.ns : Lim<T>::sky;
    }
  }
}

// The tangent of the unit normal at texel p for the raw normal tangent (dx, dy, dz).
template <class T> HDAO_INLINE void unit_tangent(const Call<T>& k, int64_t p, T dx, T dy, T dz,
                                                 T* o) {
  const Item<T>& it = k.it;
  const int64_t HW = k.HW;
  bool pass;
  const T inv = inv_len(it.n[p], it.n[HW + p], it.n[2 * HW + p], pass);
  const T ux = k.nh[p], uy = k.nh[HW + p], uz = k.nh[2 * HW + p];
  const T d = pass ? (ux * dx + uy * dy) + uz * dz : T(0);
  o[0] = (dx - ux * d) * inv, o[1] = (dy - uy * d) * inv, o[2] = (dz - uz * d) * inv;
}

// The normal rejection gate at one pixel and its partial derivatives (see _kernel.normal_gate).
template <class T> struct Gate {
  T G;
  T dG_ddot[4];
  T dG_daa, dG_diang;
  int64_t pa[4], pb[4];
};

template <class T> HDAO_INLINE Gate<T> gate_at(const Call<T>& k, int i, int j) {
  const int64_t HW = k.HW, W = k.W;
  const Item<T>& it = k.it;
  const int32_t* np = k.c->normal_pairs;
  Gate<T> g;
  T dot[4], rej[4], sa[4], m[4];
  T s = T(0);
  for (int t = 0; t < 4; ++t) {
    const int ox = np[2 * t], oy = np[2 * t + 1];
    const int64_t pa = (int64_t)clampi(i + oy, k.H) * W + clampi(j + ox, k.W);
    const int64_t pb = (int64_t)clampi(i - oy - 1, k.H) * W + clampi(j - ox - 1, k.W);
    g.pa[t] = pa, g.pb[t] = pb;
    const T d = (k.nh[pa] * k.nh[pb] + k.nh[HW + pa] * k.nh[HW + pb]) +
                k.nh[2 * HW + pa] * k.nh[2 * HW + pb];
    dot[t] = d;
    m[t] = T(1) - absv(d) / T(4);
    if (k.soft) {
      sa[t] = sigmoid((d - it.aa) * it.iang);
      rej[t] = T(1) - sa[t];
    } else {
      rej[t] = (d > it.aa) ? T(0) : T(1);
    }
    s = s + rej[t] * m[t];
  }
  const T f = T(0.5) + s / T(4);
  T dG_ds;
  g.dG_daa = g.dG_diang = T(0);
  if (k.soft) {
    const T gc = (T)k.c->gate_centre;
    const T sg = sigmoid((s - gc) / (gc * it.temp));
    g.G = sg * f;
    dG_ds = (sg * (T(1) - sg)) / (gc * it.temp) * f + sg / T(4);
    for (int t = 0; t < 4; ++t) {
      const T ds = sa[t] * (T(1) - sa[t]);
      g.dG_ddot[t] = dG_ds * (-ds * it.iang * m[t] - rej[t] * sgn(dot[t]) / T(4));
      g.dG_daa += dG_ds * (ds * it.iang * m[t]);
      g.dG_diang += dG_ds * (-ds * (dot[t] - it.aa) * m[t]);
    }
  } else {
    g.G = s > T(0) ? f : T(0);
    dG_ds = s > T(0) ? T(0.25) : T(0);
    for (int t = 0; t < 4; ++t) g.dG_ddot[t] = dG_ds * (-rej[t] * sgn(dot[t]) / T(4));
  }
  return g;
}

// ---------------------------------------------------------------------------------------------
// One row's sample loop

// Column ranges of one sample: clamped reads left and right, direct reads between.
struct Cols {
  int lo, hi;
};
HDAO_INLINE Cols interior(int dx, int W) {
  const int a = dx < 0 ? -dx : dx;
  const int lo = a < W ? a : W;
  const int hi = W - a > lo ? W - a : lo;
  return {lo, hi};
}

// Values only: occ[j] += w * (v_z + v_zn), reading the value planes (`value_planes`: sky is a
// far-in-front sentinel there, so a sky sample's pair is exactly 0 without a test).
template <class T, bool SOFT, bool NORM, bool CLAMP>
HDAO_INLINE void value_cols(int j0, int j1, int dx, int W, T w, const T* zc, const T* zA,
                            const T* zB, const T* nc, const T* nA, const T* nB, T* occ,
                            const Item<T>& it) {
  T* __restrict o = occ;
#pragma GCC ivdep
  for (int j = j0; j < j1; ++j) {
    const int ja = CLAMP ? clampi((int64_t)j + dx, W) : j + dx;
    const int jb = CLAMP ? clampi((int64_t)j - dx, W) : j - dx;
    const T c = zc[j];
    if (SOFT) {
      T v = soft_pair(c - zA[ja], c - zB[jb], it.sp);
      if (NORM) v = v + soft_pair(nc[j] - nA[ja], nc[j] - nB[jb], it.sp);
      o[j] += w * v;
    } else {  // w * v for v in {0, 1, 2}, as selects (the sum of two w's is exact)
      const T a = it.sp.a, r = it.sp.r;
      const T dA = c - zA[ja], dB = c - zB[jb];
      T v = ((dA > a) & (dA < r) & (dB > a) & (dB < r)) ? w : T(0);
      if (NORM) {
        const T eA = nc[j] - nA[ja], eB = nc[j] - nB[jb];
        v = v + (((eA > a) & (eA < r) & (eB > a) & (eB < r)) ? w : T(0));
      }
      o[j] += v;
    }
  }
}

// One sample's rows for the pixels of row i: the (clamped) A and B rows of the value planes
// and of nhat_z, its interior columns and weight.
template <class T> struct SampleRows {
  int64_t ra, rb;
  const T *zA, *zB, *nA, *nB, *uA, *uB;
  Cols c;
  T w;
};

template <class T> HDAO_INLINE SampleRows<T> sample_rows(const Call<T>& k, int i,
                                                         const Sample& sm) {
  SampleRows<T> o;
  const int64_t W = k.W;
  o.ra = clampi((int64_t)i + sm.dy, k.H), o.rb = clampi((int64_t)i - sm.dy, k.H);
  o.zA = k.zs + o.ra * W, o.zB = k.zs + o.rb * W;
  o.nA = k.zn ? k.zn + o.ra * W : nullptr, o.nB = k.zn ? k.zn + o.rb * W : nullptr;
  const T* u = k.nh ? k.nh + 2 * k.HW : nullptr;
  o.uA = u ? u + o.ra * W : nullptr, o.uB = u ? u + o.rb * W : nullptr;
  o.c = interior(sm.dx, k.W);
  o.w = (T)sm.w;
  return o;
}

template <class T, bool SOFT, bool NORM> void value_row(const Call<T>& k, int i, const Rows<T>& R) {
  const int W = k.W;
  for (int j = 0; j < W; ++j) R.occ[j] = T(0);
  const T* zc = k.zs + (int64_t)i * W;
  const T* nc = NORM ? k.zn + (int64_t)i * W : nullptr;
  for (int s = 0; s < k.n_smp; ++s) {
    const int dx = k.smp[s].dx;
    const SampleRows<T> q = sample_rows(k, i, k.smp[s]);
    const Cols c = q.c;
    value_cols<T, SOFT, NORM, true>(0, c.lo, dx, W, q.w, zc, q.zA, q.zB, nc, q.nA, q.nB, R.occ,
                                    k.it);
    value_cols<T, SOFT, NORM, false>(c.lo, c.hi, dx, W, q.w, zc, q.zA, q.zB, nc, q.nA, q.nB,
                                     R.occ, k.it);
    value_cols<T, SOFT, NORM, true>(c.hi, W, dx, W, q.w, zc, q.zA, q.zB, nc, q.nA, q.nB, R.occ,
                                    k.it);
  }
}

// The soft forward with half the exponentials. Pixel p's twin pair at offset o is
// 1 / (D(d_A) D(d_B)), D(d) = (1 + e1)(1 + e2), with d_A = z_p - z_{p+o} and d_B = z_p - z_{p-o}:
// d_B is minus the A depth of pixel q = p - o, so its e's follow from q's: e1' = c1 / e1,
// e2' = c2 / e2 (c1 = exp(2 a ia), c2 = exp(-2 r ir)) and D(d_B) = (e1 + c1)(e2 + c2) / (e1 e2).
// Pass 1 computes q's e's once per texel (for the tile's rows, D of their A samples; for the
// rows their B samples lie on, the reflected numerator and denominator); pass 2 combines them.
// Where p - o leaves the image the B sample is clamped: computed directly. Exponent arguments
// are clamped to +-Lim::exp (not the cutoff); `set_item` enables this only at temperatures
// where a clamped reflection is still dropped exactly (sky samples included).
template <class T, bool CLAMP>
HDAO_INLINE void reflect_pass1(int j0, int j1, int dx, int W, const T* zu, const T* za, T* e1o,
                               T* e2o, const Item<T>& it) {
  const T L = Lim<T>::exp;
  const Soft<T>& sp = it.sp;
  T* __restrict o1 = e1o;
  T* __restrict o2 = e2o;
#pragma GCC ivdep
  for (int j = j0; j < j1; ++j) {
    const int ja = CLAMP ? clampi((int64_t)j + dx, W) : j + dx;
    const T d = zu[j] - za[ja];
    o1[j] = vexp(mn(mx((sp.a - d) * sp.ia, -L), L));
    o2[j] = vexp(mn(mx((d - sp.r) * sp.ir, -L), L));
  }
}

// Pass 1 of one sample and path: the exponentials of rows [u0, u1) into E1, E2 (row u - u0).
template <class T> void reflect_exps(const Call<T>& k, const T* src, int dx, int dy, int u0,
                                     int u1, const Rows<T>& R) {
  const int W = k.W;
  const Cols c = interior(dx, W);
  for (int u = u0; u < u1; ++u) {
    const T* zu = src + (int64_t)u * W;
    const T* za = src + (int64_t)clampi((int64_t)u + dy, k.H) * W;
    T* e1 = R.E1 + (int64_t)(u - u0) * W;
    T* e2 = R.E2 + (int64_t)(u - u0) * W;
    reflect_pass1<T, true>(0, c.lo, dx, W, zu, za, e1, e2, k.it);
    reflect_pass1<T, false>(c.lo, c.hi, dx, W, zu, za, e1, e2, k.it);
    reflect_pass1<T, true>(c.hi, W, dx, W, zu, za, e1, e2, k.it);
  }
}

// The B sample's denominator terms: reflected from pixel p - o's exponentials (REFL) or
// direct (clamped reads). Nb / Db is its sigmoid product; n1b / Db and n2b / Db are its
// q1 = 1 - s1 and q2 = 1 - s2.
template <class T> struct BTerm { T Nb, Db, n1b, n2b; };

template <class T, bool REFL>
HDAO_INLINE BTerm<T> b_term(T dB, T E1p, T E2p, const Item<T>& it) {
  BTerm<T> o;
  if (REFL) {
    // Bounded so that Nb, Db never overflow: above c K the B sample's sigmoid is 1 in T.
    const T e1 = mn(E1p, it.kc1), e2 = mn(E2p, it.kc2);
    const T f1 = e1 + it.c1, f2 = e2 + it.c2;
    o.Nb = e1 * e2, o.Db = f1 * f2, o.n1b = it.c1 * f2, o.n2b = it.c2 * f1;
  } else {
    const T L = Lim<T>::exp;
    const T e1 = mn(vexp(mn(mx((it.sp.a - dB) * it.sp.ia, -L), L)), it.b1);
    const T e2 = mn(vexp(mn(mx((dB - it.sp.r) * it.sp.ir, -L), L)), it.b1);
    const T d1 = T(1) + e1, d2 = T(1) + e2;
    o.Nb = T(1), o.Db = d1 * d2, o.n1b = e1 * d2, o.n2b = e2 * d1;
  }
  return o;
}

// Rows [u0, u1) a sample's pass 1 covers for the tile [r0, r1): its rows and its B rows.
HDAO_INLINE void b_rows(int r0, int r1, int dy, int H, int& u0, int& u1) {
  u0 = mx(mn(r0, r0 - dy), 0), u1 = mn(mx(r1, r1 - dy), H);
}

// The occlusion sums of rows [r0, r1) into R.occT.
template <class T> void occ_tile(const Call<T>& k, int r0, int r1, const Rows<T>& R);

// Derivative coefficients (soft only), on the value planes (a sky sample's pair and all its
// derivatives are exactly 0): per pixel the sums Sc (centre Z), Scn (centre zn), Sa, Sr, Sia,
// Sir (parameters), Sns (sample nhat_z, for normal_scale); per sample the coefficients cA*,
// cB* of the sample texels (z and zn paths), left in R for `post`.
template <class T, bool NORM, bool CLAMP>
HDAO_INLINE void grad_cols(int j0, int j1, int dx, int W, T w, const T* zc, const T* zA,
                           const T* zB, const T* znc, const T* nA, const T* nB, const T* uA,
                           const T* uB, const Rows<T>& R, const Item<T>& it) {
  T* __restrict Sc = R.Sc;
  T* __restrict Scn = R.Scn;
  T* __restrict Sa = R.Sa;
  T* __restrict Sr = R.Sr;
  T* __restrict Sia = R.Sia;
  T* __restrict Sir = R.Sir;
  T* __restrict Sns = R.Sns;
  T* __restrict cAz = R.cAz;
  T* __restrict cBz = R.cBz;
  T* __restrict cAn = R.cAn;
  T* __restrict cBn = R.cBn;
#pragma GCC ivdep
  for (int j = j0; j < j1; ++j) {
    const int ja = CLAMP ? clampi((int64_t)j + dx, W) : j + dx;
    const int jb = CLAMP ? clampi((int64_t)j - dx, W) : j - dx;
    const PairD<T> d = soft_pair_d(zc[j] - zA[ja], zc[j] - zB[jb], it.sp);
    T ga = d.ga, gr = d.gr, gia = d.gia, gir = d.gir;
    const T cA = w * d.gA, cB = w * d.gB;
    if (NORM) {
      const T c = znc[j];
      const PairD<T> e = soft_pair_d(c - nA[ja], c - nB[jb], it.sp);
      ga = ga + e.ga, gr = gr + e.gr, gia = gia + e.gia, gir = gir + e.gir;
      const T dA = w * e.gA, dB = w * e.gB;
      Scn[j] += dA + dB;
      Sns[j] += dA * uA[ja] + dB * uB[jb];
      cAn[j] = dA, cBn[j] = dB;
    }
    Sc[j] += cA + cB;
    Sa[j] += w * ga;
    Sr[j] += w * gr;
    Sia[j] += w * gia;
    Sir[j] += w * gir;
    cAz[j] = cA, cBz[j] = cB;
  }
}

// post(s, ra, rb, cols) runs after each sample's columns (JVP tangents, VJP scatter).
template <class T, bool NORM, class Post>
void grad_row(const Call<T>& k, int i, const Rows<T>& R, Post& post) {
  const int W = k.W;
  T* zero[] = {R.Sc, R.Scn, R.Sa, R.Sr, R.Sia, R.Sir, R.Sns};
  for (T* p : zero) memset(p, 0, sizeof(T) * W);
  const T* zc = k.zs + (int64_t)i * W;
  const T* znc = NORM ? k.zn + (int64_t)i * W : nullptr;
  for (int s = 0; s < k.n_smp; ++s) {
    const Sample& sm = k.smp[s];
    const SampleRows<T> q = sample_rows(k, i, sm);
    const Cols c = q.c;
    grad_cols<T, NORM, true>(0, c.lo, sm.dx, W, q.w, zc, q.zA, q.zB, znc, q.nA, q.nB, q.uA,
                             q.uB, R, k.it);
    grad_cols<T, NORM, false>(c.lo, c.hi, sm.dx, W, q.w, zc, q.zA, q.zB, znc, q.nA, q.nB, q.uA,
                              q.uB, R, k.it);
    grad_cols<T, NORM, true>(c.hi, W, sm.dx, W, q.w, zc, q.zA, q.zB, znc, q.nA, q.nB, q.uA,
                             q.uB, R, k.it);
    post(0, sm, i, q.ra, q.rb, c, R.cAz, R.cBz);
    if (NORM) post(1, sm, i, q.ra, q.rb, c, R.cAn, R.cBn);
  }
}

// Pass 2 of the reflected passes (see `reflect_exps`), one row: the pair's value from the A
// sample's and the (reflected or direct) B sample's terms, into occT when OCC; with GRAD its
// derivatives, with one more division: with t = Da Db, 1 / Da = Db / t and 1 / Db = Da / t.
// The per-pixel sums go to the tile-sized arrays (tS), the coefficients of the sample texels
// to cAo, cBo for `post`.
template <class T, bool GRAD, bool PATH1, bool OCC, bool REFL, bool CLAMP>
HDAO_INLINE void grad_cols_r(int j0, int j1, int dx, int W, T w, const T* zc, const T* zA,
                             const T* zB, const T* eA1, const T* eA2, const T* eB1,
                             const T* eB2, const T* uA, const T* uB, T* occ, T* const* S,
                             T* cAo, T* cBo, const Item<T>& it) {
  const Soft<T>& sp = it.sp;
  T* __restrict o = occ;
  T* __restrict Sc = PATH1 ? S[1] : S[0];
  T* __restrict Sa = S[2];
  T* __restrict Sr = S[3];
  T* __restrict Sia = S[4];
  T* __restrict Sir = S[5];
  T* __restrict Sns = S[6];
  T* __restrict cA_ = cAo;
  T* __restrict cB_ = cBo;
#pragma GCC ivdep
  for (int j = j0; j < j1; ++j) {
    const int ja = CLAMP ? clampi((int64_t)j + dx, W) : j + dx;
    const int jb = CLAMP ? clampi((int64_t)j - dx, W) : j - dx;
    const T dA = zc[j] - zA[ja], dB = zc[j] - zB[jb];
    const T e1a = mn(eA1[j], it.b1), e2a = mn(eA2[j], it.b1);  // above b1: dropped
    const T d1a = T(1) + e1a, d2a = T(1) + e2a;
    const T Da = d1a * d2a;
    const BTerm<T> b = b_term<T, REFL>(dB, REFL ? eB1[jb] : T(0), REFL ? eB2[jb] : T(0), it);
    const T t = Da * b.Db;
    const bool kept = t < sp.big * b.Nb;
    const T v = kept ? b.Nb / t : T(0);
    if (OCC) o[j] += w * v;
    if (!GRAD) continue;
    const T rt = T(1) / t;
    const T ia_ = rt * b.Db, ib_ = rt * Da;  // 1 / Da and 1 / Db
    // a dropped pair's terms may overflow (inf * 0): selected away
    const T q1a = kept ? e1a * d2a * ia_ : T(0), q2a = kept ? e2a * d1a * ia_ : T(0);
    const T q1b = kept ? b.n1b * ib_ : T(0), q2b = kept ? b.n2b * ib_ : T(0);
    const T gA = v * (q1a * sp.ia - q2a * sp.ir), gB = v * (q1b * sp.ia - q2b * sp.ir);
    const T cA = w * gA, cB = w * gB;
    Sc[j] += cA + cB;
    if (PATH1) Sns[j] += cA * uA[ja] + cB * uB[jb];
    Sa[j] += w * (v * (q1a + q1b));
    Sr[j] += w * (v * (q2a + q2b));
    Sia[j] += w * (v * (q1a * (dA - sp.a) + q1b * (dB - sp.a)));
    Sir[j] += w * (v * (q2a * (sp.r - dA) + q2b * (sp.r - dB)));
    cA_[j] = cA, cB_[j] = cB;
  }
}

// A tile's reflected pass: per sample and path, pass 1 (`reflect_exps`) then pass 2 row by
// row, then post(path, sample, row, ...) (JVP tangents, VJP scatter) when GRAD.
template <class T, bool NORM, bool OCC, bool GRAD, class Post>
void grad_tile(const Call<T>& k, int r0, int r1, const Rows<T>& R, Post& post) {
  const int W = k.W, H = k.H;
  const Item<T>& it = k.it;
  const int64_t tw = (int64_t)(r1 - r0) * W;
  if (OCC) memset(R.occT, 0, sizeof(T) * tw);
  if (GRAD) memset(R.tS, 0, sizeof(T) * 7 * (int64_t)k.tile * W);
  const T* u = NORM ? k.nh + 2 * k.HW : nullptr;
  for (int s = 0; s < k.n_smp; ++s) {
    const Sample& sm = k.smp[s];
    const int dx = sm.dx, dy = sm.dy;
    const T w = (T)sm.w;
    const Cols c = interior(dx, W);
    int u0, u1;
    b_rows(r0, r1, dy, H, u0, u1);
    for (int path = 0; path < (NORM ? 2 : 1); ++path) {
      const T* src = path ? k.zn : k.zs;
      reflect_exps(k, src, dx, dy, u0, u1, R);
      for (int i = r0; i < r1; ++i) {
        const int64_t rbr = (int64_t)i - dy;
        const bool refl = rbr >= 0 && rbr < H;
        const int64_t ra = clampi((int64_t)i + dy, H), rb = clampi(rbr, H);
        const T* zc = src + (int64_t)i * W;
        const T* zA = src + ra * W;
        const T* zB = src + rb * W;
        const T* eA1 = R.E1 + (int64_t)(i - u0) * W;
        const T* eA2 = R.E2 + (int64_t)(i - u0) * W;
        const T* eB1 = R.E1 + (rb - u0) * W;
        const T* eB2 = R.E2 + (rb - u0) * W;
        const T* uA = NORM ? u + ra * W : nullptr;
        const T* uB = NORM ? u + rb * W : nullptr;
        const int64_t off = (int64_t)(i - r0) * W;
        T* occ = R.occT + off;
        T* S[7];
        for (int q = 0; q < 7; ++q) S[q] = R.tS + q * (int64_t)k.tile * W + off;
#define HDAO_GC(P1, RF, CL, J0, J1)                                                           \
  grad_cols_r<T, GRAD, P1, OCC, RF, CL>(J0, J1, dx, W, w, zc, zA, zB, eA1, eA2, eB1, eB2, uA,  \
                                        uB, occ, S, R.cAz, R.cBz, it)
#define HDAO_ROW(P1)                                                                          \
  HDAO_GC(P1, false, true, 0, c.lo);                                                          \
  if (refl) HDAO_GC(P1, true, false, c.lo, c.hi);                                             \
  else HDAO_GC(P1, false, false, c.lo, c.hi);                                                 \
  HDAO_GC(P1, false, true, c.hi, W);
        if (path) {
          HDAO_ROW(true)
        } else {
          HDAO_ROW(false)
        }
#undef HDAO_ROW
#undef HDAO_GC
        if (GRAD) post(path, sm, i, ra, rb, c, R.cAz, R.cBz);
      }
    }
  }
}

// The derivative sums of rows [r0, r1) into the tile arrays (tS, tTk), and (OCC) the value
// into occT: reflected when the temperature allows, else row by row (`grad_row`).
template <class T, bool NORM, bool OCC, class Post>
void grad_any(const Call<T>& k, int r0, int r1, const Rows<T>& R, Post& post) {
  if (k.it.reflect) {
    grad_tile<T, NORM, OCC, true>(k, r0, r1, R, post);
    return;
  }
  if (OCC) occ_tile(k, r0, r1, R);
  for (int i = r0; i < r1; ++i) {
    Rows<T> Ri = R;  // the row's slice of the tile arrays
    const int64_t off = (int64_t)(i - r0) * k.W, tw = (int64_t)k.tile * k.W;
    T** f[] = {&Ri.Sc, &Ri.Scn, &Ri.Sa, &Ri.Sr, &Ri.Sia, &Ri.Sir, &Ri.Sns};
    for (int q = 0; q < 7; ++q) *f[q] = R.tS + q * tw + off;
    grad_row<T, NORM>(k, i, Ri, post);
  }
}

// The tile arrays of the per-pixel derivative sums (see `grad_cols`).
template <class T> struct TileSums { const T *Sc, *Scn, *Sa, *Sr, *Sia, *Sir, *Sns; };
template <class T> TileSums<T> tile_sums(const Call<T>& k, const Rows<T>& R) {
  const int64_t tw = (int64_t)k.tile * k.W;
  const T* b = R.tS;
  return {b, b + tw, b + 2 * tw, b + 3 * tw, b + 4 * tw, b + 5 * tw, b + 6 * tw};
}

template <class T> HDAO_INLINE bool keep_at(const Call<T>& k, int64_t p) {
  return finite(k.it.z[p]) && (!k.mask || k.it.m[p] != 0);
}

// ---------------------------------------------------------------------------------------------
// Forward

struct NoPost {
  template <class... A> HDAO_INLINE void operator()(A...) {}
};

template <class T> void occ_row(const Call<T>& k, int i, const Rows<T>& R) {
  if (k.soft) {
    if (k.normals) value_row<T, true, true>(k, i, R);
    else value_row<T, true, false>(k, i, R);
  } else {
    if (k.normals) value_row<T, false, true>(k, i, R);
    else value_row<T, false, false>(k, i, R);
  }
}

template <class T> void occ_tile(const Call<T>& k, int r0, int r1, const Rows<T>& R) {
  if (k.soft && k.it.reflect) {
    NoPost post;
    if (k.normals) grad_tile<T, true, true, false>(k, r0, r1, R, post);
    else grad_tile<T, false, true, false>(k, r0, r1, R, post);
    return;
  }
  for (int i = r0; i < r1; ++i) {
    occ_row(k, i, R);
    memcpy(R.occT + (int64_t)(i - r0) * k.W, R.occ, sizeof(T) * k.W);
  }
}

template <class T> void forward_task(void* ctx, int64_t t, int slot) {
  Call<T>& k = *(Call<T>*)ctx;
  const Rows<T> R = rows_of(k, slot);
  const int r0 = (int)(t * k.tile), r1 = (int)mn<int64_t>((t + 1) * k.tile, k.H);
  occ_tile(k, r0, r1, R);
  for (int i = r0; i < r1; ++i) {
    const int64_t o = (int64_t)i * k.W;
    const T* occr = R.occT + (int64_t)(i - r0) * k.W;
    for (int j = 0; j < k.W; ++j) {
      T occ = occr[j];
      const T G = k.normals ? gate_at(k, i, j).G : T(1);
      if (k.res) k.res[o + j] = occ, k.res[k.HW + o + j] = G;
      if (k.normals) occ = occ * G;
      const T x = occ * k.it.q;
      const T ao = T(1) - mn(mx(x, T(0)), T(1));
      k.ao[o + j] = keep_at(k, o + j) ? ao : T(1);
    }
  }
}

template <class T> void prep_task(void* ctx, int64_t t, int) {
  Call<T>& k = *(Call<T>*)ctx;
  const int r0 = (int)(t * k.tile), r1 = (int)mn<int64_t>((t + 1) * k.tile, k.H);
  value_planes(k, r0, r1, k.phase == 0);
}

// Shared set-up: samples, tiles, planes, scratch. Returns false when out of memory.
template <class T> struct Setup {
  Sample* smp = nullptr;
  void* planes = nullptr;
  void* scratch = nullptr;
  double* part = nullptr;
  ~Setup() {
    free(smp);
    free(planes);
    free(scratch);
    free(part);
  }
};

template <class T> bool setup(Call<T>& k, Setup<T>& su, const hdao_config* c, int n_threads,
                              int64_t n_planes, int tk_rows, int tile) {
  k.c = c;
  k.H = c->h, k.W = c->w;
  k.HW = (int64_t)c->h * c->w;
  k.normals = c->has_normals != 0;
  k.mask = c->has_mask != 0;
  k.soft = c->soft != 0;
  k.n_smp = c->n_gathers * 4;
  su.smp = (Sample*)malloc(sizeof(Sample) * (size_t)mx(k.n_smp, 1));
  if (!su.smp) return false;
  for (int g = 0; g < c->n_gathers; ++g)
    for (int l = 0; l < 4; ++l) {
      Sample& s = su.smp[g * 4 + l];
      s.dx = sample_offset(c->offsets[2 * g], c->lanes[2 * l], k.W);
      s.dy = sample_offset(c->offsets[2 * g + 1], c->lanes[2 * l + 1], k.H);
      s.w = c->weights[4 * g + l];
    }
  k.smp = su.smp;
  k.tile = mx(mn(tile, k.H), 1);  // an image shorter than a tile is one tile
  k.n_tiles = (k.H + k.tile - 1) / k.tile;
  k.n_threads = (int)mn<int64_t>(n_threads, k.n_tiles);
  if (n_planes > 0) {
    su.planes = malloc(sizeof(T) * (size_t)(n_planes * k.HW));
    if (!su.planes) return false;
  }
  k.tk_rows = mx(tk_rows, 1);
  k.smp_reach = 0;
  for (int i = 0; i < k.n_smp; ++i) k.smp_reach = mx(k.smp_reach, mx(k.smp[i].dy, -k.smp[i].dy));
  k.row_stride = (int64_t)(kRowBufs + k.tk_rows) * k.W + (int64_t)k.tile * k.W * (8 + k.tk_rows) +
                 2 * exp_rows(k) * k.W;
  su.scratch = malloc(sizeof(T) * (size_t)(k.row_stride * k.n_threads));
  su.part = (double*)calloc((size_t)(k.n_tiles * kParts), sizeof(double));
  if (!su.scratch || !su.part) return false;
  k.scratch = (T*)su.scratch;
  k.part = su.part;
  k.status = kOk;
  return true;
}

// Rows a pixel's terms reach (samples and, with normals, the gate's pairs).
int row_reach(const hdao_config* c) {
  int r = 0;
  for (int g = 0; g < c->n_gathers; ++g)
    for (int l = 0; l < 4; ++l) {
      const int dy = sample_offset(c->offsets[2 * g + 1], c->lanes[2 * l + 1], c->h);
      r = mx(r, dy < 0 ? -dy : dy);
    }
  if (c->has_normals)
    for (int t = 0; t < 4; ++t) {
      const int oy = c->normal_pairs[2 * t + 1];
      r = mx(r, mx(oy < 0 ? -oy : oy, oy + 1 < 0 ? -(oy + 1) : oy + 1));
    }
  return r;
}

constexpr int kTileRows = 4;  // forward / JVP tiles: no scatter, small for load balance
// The reflected soft forward computes its tile's B rows again as halo rows: taller tiles.
int forward_tile(const hdao_config* c) { return c->soft ? 32 : kTileRows; }

template <class T>
int32_t forward(const hdao_config* c, int n_threads, int64_t batch, hdao_strides s, const T* z,
                const T* n, const uint8_t* m, const T* p, T* ao, T* res) {
  Call<T> k;
  Setup<T> su;
  if (!setup(k, su, c, n_threads, c->has_normals ? 5 : 1, 1, forward_tile(c)))
    return kNoMemory;
  k.zs = (T*)su.planes;
  k.nh = k.normals ? k.zs + k.HW : nullptr;
  k.zn = k.normals ? k.zs + 4 * k.HW : nullptr;
  for (int64_t b = 0; b < batch; ++b) {
    const int32_t st = set_item(k, b, s, z, n, m, p);
    if (st) return st;
    k.ao = ao + b * k.HW;
    k.res = res ? res + b * 2 * k.HW : nullptr;
    k.phase = (b == 0 || s.normals != 0) ? 0 : 1;  // unit normals shared across the batch
    parallel_for(k.n_threads, k.n_tiles, prep_task<T>, &k);
    parallel_for(k.n_threads, k.n_tiles, forward_task<T>, &k);
  }
  return kOk;
}

// ---------------------------------------------------------------------------------------------
// JVP

// Per sample, path and row: Tk -= the sample texels' coefficients times their tangents (z's
// on path 0, zn's spatial ones on path 1), into the tile's Tk arrays.
template <class T> struct JvpPost {
  const Call<T>* k;
  const Rows<T>* R;
  int r0;
  bool tz, tn;  // spatial tangents of z / of zn present
  HDAO_INLINE void operator()(int path, const Sample& sm, int i, int64_t ra, int64_t rb, Cols c,
                              const T* cAp, const T* cBp) {
    const int W = k->W;
    const int64_t HW = k->HW, tw = (int64_t)k->tile * W;
    if (path == 0 ? !tz : !tn) return;
    const T* base = path == 0 ? k->tz : k->dzn;
    const T* __restrict cA = cAp;
    const T* __restrict cB = cBp;
    for (int q = 0; q < k->kc; ++q) {
      T* __restrict tk = R->tTk + q * tw + (int64_t)(i - r0) * W;
      const T* a = base + q * HW + ra * W;
      const T* b = base + q * HW + rb * W;
      if (path == 0) {
        // a sky sample's coefficient is 0 and its tangent is not used (it may be anything)
        for (int j = 0; j < c.lo; ++j) {
          const T ta = a[clampi((int64_t)j + sm.dx, W)], tb = b[clampi((int64_t)j - sm.dx, W)];
          tk[j] -= (cA[j] != T(0) ? cA[j] * ta : T(0)) + (cB[j] != T(0) ? cB[j] * tb : T(0));
        }
#pragma GCC ivdep
        for (int j = c.lo; j < c.hi; ++j) {
          const T ta = a[j + sm.dx], tb = b[j - sm.dx];
          tk[j] -= (cA[j] != T(0) ? cA[j] * ta : T(0)) + (cB[j] != T(0) ? cB[j] * tb : T(0));
        }
        for (int j = c.hi; j < W; ++j) {
          const T ta = a[clampi((int64_t)j + sm.dx, W)], tb = b[clampi((int64_t)j - sm.dx, W)];
          tk[j] -= (cA[j] != T(0) ? cA[j] * ta : T(0)) + (cB[j] != T(0) ? cB[j] * tb : T(0));
        }
      } else {
        for (int j = 0; j < c.lo; ++j)
          tk[j] -= cA[j] * a[clampi((int64_t)j + sm.dx, W)] +
                   cB[j] * b[clampi((int64_t)j - sm.dx, W)];
#pragma GCC ivdep
        for (int j = c.lo; j < c.hi; ++j) tk[j] -= cA[j] * a[j + sm.dx] + cB[j] * b[j - sm.dx];
        for (int j = c.hi; j < W; ++j)
          tk[j] -= cA[j] * a[clampi((int64_t)j + sm.dx, W)] +
                   cB[j] * b[clampi((int64_t)j - sm.dx, W)];
      }
    }
  }
};

// Spatial tangents of zn: (fin ? t_z : 0) + d(nhat_z) * normal_scale, per tangent.
template <class T> void jvp_prep_task(void* ctx, int64_t t, int) {
  Call<T>& k = *(Call<T>*)ctx;
  const int r0 = (int)(t * k.tile), r1 = (int)mn<int64_t>((t + 1) * k.tile, k.H);
  value_planes(k, r0, r1, true);
  if (!k.dzn) return;
  const int64_t HW = k.HW;
  for (int q = 0; q < k.kc; ++q)
    for (int64_t p = (int64_t)r0 * k.W; p < (int64_t)r1 * k.W; ++p) {
      T dz = T(0);
      if (k.tz && finite(k.it.z[p])) dz = k.tz[q * HW + p];
      T du[3] = {T(0), T(0), T(0)};
      if (k.tn) {
        const T* tn = k.tn + q * 3 * HW;
        unit_tangent(k, p, tn[p], tn[HW + p], tn[2 * HW + p], du);
      }
      k.dzn[q * HW + p] = dz + du[2] * k.it.ns;
    }
}

template <class T> void jvp_task(void* ctx, int64_t t, int slot) {
  Call<T>& k = *(Call<T>*)ctx;
  const Rows<T> R = rows_of(k, slot);
  const Item<T>& it = k.it;
  const int W = k.W;
  const int64_t HW = k.HW;
  const int r0 = (int)(t * k.tile), r1 = (int)mn<int64_t>((t + 1) * k.tile, k.H);
  const int64_t tw = (int64_t)k.tile * W;
  // The value with the same bits as the forward, and the derivative sums.
  if (k.soft) {
    JvpPost<T> post{&k, &R, r0, k.tz != nullptr, k.dzn != nullptr};
    if (k.tz || k.dzn) memset(R.tTk, 0, sizeof(T) * k.kc * tw);
    if (k.normals) grad_any<T, true, true>(k, r0, r1, R, post);
    else grad_any<T, false, true>(k, r0, r1, R, post);
  } else {
    occ_tile(k, r0, r1, R);
  }
  const TileSums<T> S = tile_sums(k, R);
  for (int i = r0; i < r1; ++i) {
    const int64_t o = (int64_t)i * W, ot = (int64_t)(i - r0) * W;
    for (int j = 0; j < W; ++j) {
      const int64_t p = o + j, pt = ot + j;
      const T occ = R.occT[pt];
      Gate<T> g;
      T occt = occ;
      if (k.normals) {
        g = gate_at(k, i, j);
        occt = occ * g.G;
      }
      const T x = occt * it.q;
      const bool keep = keep_at(k, p);
      if (k.ao && k.phase == 0) k.ao[p] = keep ? T(1) - mn(mx(x, T(0)), T(1)) : T(1);
      const bool pass = keep && x >= T(0) && x <= T(1);
      for (int q = 0; q < k.kc; ++q) {
        const T* tp = k.tp + q * HDAO_NPARAM;
        T docc = T(0);
        const T dns = tp[HDAO_NORMAL_SCALE];
        if (k.soft) {
          const T da = tp[HDAO_ACCEPT], dr = tp[HDAO_REJECT];
          const T dia = it.dia_dm * (it.dm_da * da + it.dm_dr * dr);
          const T dir = it.dir_dr * dr;
          docc = (k.tz || k.dzn) ? R.tTk[q * tw + pt] : T(0);
          if (k.tz && keep) docc += S.Sc[pt] * k.tz[q * HW + p];
          docc += (-it.sp.ia * S.Sa[pt]) * da + (it.sp.ir * S.Sr[pt]) * dr + S.Sia[pt] * dia +
                  S.Sir[pt] * dir;
          if (k.normals) {
            T dznc = k.nh[2 * HW + p] * dns;
            if (k.dzn) dznc += k.dzn[q * HW + p];
            docc += S.Scn[pt] * dznc - S.Sns[pt] * dns;
          }
        }
        T docct = docc;
        if (k.normals) {
          T dG = g.dG_daa * tp[HDAO_ACCEPT_ANGLE] +
                 g.dG_diang * (it.diang_daa * tp[HDAO_ACCEPT_ANGLE]);
          if (k.tn) {
            const T* tn = k.tn + q * 3 * HW;
            for (int u = 0; u < 4; ++u) {
              const int64_t a = g.pa[u], b = g.pb[u];
              T ta[3], tb[3];
              unit_tangent(k, a, tn[a], tn[HW + a], tn[2 * HW + a], ta);
              unit_tangent(k, b, tn[b], tn[HW + b], tn[2 * HW + b], tb);
              const T dd = (ta[0] * k.nh[b] + ta[1] * k.nh[HW + b]) + ta[2] * k.nh[2 * HW + b] +
                           ((k.nh[a] * tb[0] + k.nh[HW + a] * tb[1]) + k.nh[2 * HW + a] * tb[2]);
              dG += g.dG_ddot[u] * dd;
            }
          }
          docct = docc * g.G + occ * dG;
        }
        const T dx = docct * it.q + occt * (tp[HDAO_INTENSITY] / (T)k.c->norm);
        k.tao[(int64_t)q * HW + p] = pass ? -dx : T(0);
      }
    }
  }
}

// Spatial tangents per pass: bounds the memory of their planes and tile sums. Parameter-only
// tangents need neither and all run in one pass.
constexpr int kMaxChunk = 4;

template <class T>
int32_t jvp(const hdao_config* c, int n_threads, int64_t batch, hdao_strides s, const T* z,
            const T* n, const uint8_t* m, const T* p, int32_t K, hdao_strides ts, const T* t_z,
            const T* t_n, const T* t_p, T* ao, T* t_ao) {
  Call<T> k;
  Setup<T> su;
  const bool normals = c->has_normals != 0;
  const bool spatial = normals && (t_z || t_n);  // zn has spatial tangents
  const bool sums = t_z || spatial;                // the per-pixel sample-tangent sums (Tk)
  const int chunk = sums ? kMaxChunk : mx(K, 1);
  const int kc = (int)mn<int64_t>(K, chunk);
  const int64_t planes = 1 + (normals ? 4 + (spatial ? kc : 0) : 0);
  if (!setup(k, su, c, n_threads, planes, sums ? kc : 1, forward_tile(c))) return kNoMemory;
  k.zs = (T*)su.planes;
  k.nh = normals ? k.zs + k.HW : nullptr;
  k.zn = normals ? k.zs + 4 * k.HW : nullptr;
  T* dzn = spatial ? k.zs + 5 * k.HW : nullptr;
  // parameter tangents of chunk items, padded to full rows (temperature ignored)
  for (int64_t b = 0; b < batch; ++b) {
    const int32_t st = set_item(k, b, s, z, n, m, p);
    if (st) return st;
    k.ao = ao ? ao + b * k.HW : nullptr;
    for (int q0 = 0; q0 < (K > 0 ? K : 1); q0 += chunk) {
      k.kc = (int)mn<int64_t>(K - q0, chunk);
      if (k.kc < 0) k.kc = 0;
      k.tz = t_z ? t_z + b * ts.z + (int64_t)q0 * k.HW : nullptr;
      k.tn = (t_n && normals) ? t_n + b * ts.normals + (int64_t)q0 * 3 * k.HW : nullptr;
      k.tp = t_p + b * ts.params + (int64_t)q0 * HDAO_NPARAM;
      k.tao = t_ao + (b * K + q0) * k.HW;
      k.dzn = dzn;
      k.phase = q0 == 0 ? 0 : 1;  // ao written once
      parallel_for(k.n_threads, k.n_tiles, jvp_prep_task<T>, &k);
      parallel_for(k.n_threads, k.n_tiles, jvp_task<T>, &k);
      if (K == 0) break;
    }
  }
  return kOk;
}

// ---------------------------------------------------------------------------------------------
// VJP

template <class T> void zero_task(void* ctx, int64_t t, int) {
  Call<T>& k = *(Call<T>*)ctx;
  const int64_t p0 = t * k.tile * k.W, p1 = mn<int64_t>((t + 1) * k.tile, k.H) * k.W;
  if (k.gz) memset(k.gz + p0, 0, sizeof(T) * (p1 - p0));
  if (k.gzn) memset(k.gzn + p0, 0, sizeof(T) * (p1 - p0));
  if (k.gnh)
    for (int c = 0; c < 3; ++c) memset(k.gnh + c * k.HW + p0, 0, sizeof(T) * (p1 - p0));
  const int r0 = (int)(t * k.tile), r1 = (int)mn<int64_t>((t + 1) * k.tile, k.H);
  value_planes(k, r0, r1, k.phase == 0);
}

// Pass 1: the forward per pixel, then d loss / d occlusion sum (cpx) and d loss / d gate.
template <class T> void vjp_fwd_task(void* ctx, int64_t t, int slot) {
  Call<T>& k = *(Call<T>*)ctx;
  const Rows<T> R = rows_of(k, slot);
  const Item<T>& it = k.it;
  const int r0 = (int)(t * k.tile), r1 = (int)mn<int64_t>((t + 1) * k.tile, k.H);
  double a_i = 0.0;
  if (!k.res_in) occ_tile(k, r0, r1, R);
  for (int i = r0; i < r1; ++i) {
    const int64_t o = (int64_t)i * k.W;
    const T* occr = k.res_in ? k.res_in + o : R.occT + (int64_t)(i - r0) * k.W;
    for (int j = 0; j < k.W; ++j) {
      const int64_t p = o + j;
      const T occ = occr[j];
      const T G = k.normals ? (k.res_in ? k.res_in[k.HW + p] : gate_at(k, i, j).G) : T(1);
      const T occt = k.normals ? occ * G : occ;
      const T x = occt * it.q;
      const bool pass = keep_at(k, p) && x >= T(0) && x <= T(1);
      const T gx = pass ? -k.g[p] : T(0);
      const T go = gx * it.q;
      a_i += (double)(gx * occt);
      k.cpx[p] = k.normals ? go * G : go;
      if (k.normals) k.gG[p] = go * occ;
    }
  }
  k.part[t * kParts + P_I] = a_i;
}

// Per sample, path and row: the sample texels' coefficients times cpx, scattered into the
// gradient of z (path 0) or of zn (path 1). Clamped columns in order (several land on one
// texel); the interior vectorised (distinct texels).
template <class T> struct VjpPost {
  const Call<T>* k;
  HDAO_INLINE void operator()(int path, const Sample& sm, int i, int64_t ra, int64_t rb, Cols c,
                              const T* cAp, const T* cBp) {
    const int W = k->W;
    T* g = path == 0 ? k->gz : (k->normals ? k->gzn : nullptr);
    if (!g) return;
    const T* __restrict cp = k->cpx + (int64_t)i * W;
    auto scatter = [&](T* row, const T* coef, int dx) {
      T* __restrict out = row;
      const T* __restrict cf = coef;
      for (int j = 0; j < c.lo; ++j) out[clampi((int64_t)j + dx, W)] -= cp[j] * cf[j];
#pragma GCC ivdep
      for (int j = c.lo; j < c.hi; ++j) out[j + dx] -= cp[j] * cf[j];
      for (int j = c.hi; j < W; ++j) out[clampi((int64_t)j + dx, W)] -= cp[j] * cf[j];
    };
    scatter(g + ra * W, cAp, sm.dx);
    scatter(g + rb * W, cBp, -sm.dx);
  }
};

// Pass 2: derivative coefficients times cpx, scattered to the sample texels; parameters summed
// per tile; the gate's backward. Tiles of one parity at a time when scattering.
template <class T> void vjp_bwd_task(void* ctx, int64_t tt, int slot) {
  Call<T>& k = *(Call<T>*)ctx;
  const int64_t t = k.phase < 0 ? tt : 2 * tt + k.phase;
  if (t >= k.n_tiles) return;
  const Rows<T> R = rows_of(k, slot);
  const int W = k.W;
  const int64_t HW = k.HW;
  const int r0 = (int)(t * k.tile), r1 = (int)mn<int64_t>((t + 1) * k.tile, k.H);
  double acc[kParts] = {0, 0, 0, 0, 0, 0, 0, 0};
  if (k.soft) {
    VjpPost<T> post{&k};
    if (k.normals) grad_any<T, true, false>(k, r0, r1, R, post);
    else grad_any<T, false, false>(k, r0, r1, R, post);
    const TileSums<T> S = tile_sums(k, R);
    for (int i = r0; i < r1; ++i) {
      const int64_t o = (int64_t)i * W, ot = (int64_t)(i - r0) * W;
      for (int j = 0; j < W; ++j) {
        const int64_t pt = ot + j;
        const T cp = k.cpx[o + j];
        if (k.gz) k.gz[o + j] += cp * S.Sc[pt];
        acc[P_A] += (double)(cp * S.Sa[pt]);
        acc[P_R] += (double)(cp * S.Sr[pt]);
        acc[P_IA] += (double)(cp * S.Sia[pt]);
        acc[P_IR] += (double)(cp * S.Sir[pt]);
        if (k.normals) {
          if (k.gzn) k.gzn[o + j] += cp * S.Scn[pt];
          acc[P_NS] += (double)(cp * (S.Scn[pt] * k.nh[2 * HW + o + j] - S.Sns[pt]));
        }
      }
    }
  }
  for (int i = r0; i < r1; ++i) {
    const int64_t o = (int64_t)i * W;
    if (k.normals) {
      for (int j = 0; j < W; ++j) {
        const T gg = k.gG[o + j];
        if (gg == T(0)) continue;  // no term: autodiff adds exact zeros here
        const Gate<T> g = gate_at(k, i, j);
        acc[P_AA] += (double)(gg * g.dG_daa);
        acc[P_IANG] += (double)(gg * g.dG_diang);
        if (!k.gnh) continue;
        for (int u = 0; u < 4; ++u) {
          const T gd = gg * g.dG_ddot[u];
          const int64_t a = g.pa[u], b = g.pb[u];
          for (int cc = 0; cc < 3; ++cc) {
            const T na = k.nh[cc * HW + a], nb = k.nh[cc * HW + b];
            k.gnh[cc * HW + a] += gd * nb;
            k.gnh[cc * HW + b] += gd * na;
          }
        }
      }
    }
  }
  for (int q = 0; q < kParts; ++q)
    if (q != P_I) k.part[t * kParts + q] = acc[q];
}

// Pass 3: gradients of zf and zn to z; of nhat to the raw normals.
template <class T> void vjp_fin_task(void* ctx, int64_t t, int) {
  Call<T>& k = *(Call<T>*)ctx;
  const int64_t HW = k.HW;
  const int64_t p0 = t * k.tile * k.W, p1 = mn<int64_t>((t + 1) * k.tile, k.H) * k.W;
  const Item<T>& it = k.it;
  for (int64_t p = p0; p < p1; ++p) {
    const T gzn = k.gzn ? k.gzn[p] : T(0);
    if (k.gz) k.gz[p] = finite(it.z[p]) ? k.gz[p] + gzn : T(0);
    if (k.gn) {
      const T gx = k.gnh[p], gy = k.gnh[HW + p], gzz = k.gnh[2 * HW + p] + gzn * it.ns;
      bool pass;
      const T inv = inv_len(it.n[p], it.n[HW + p], it.n[2 * HW + p], pass);
      const T ux = k.nh[p], uy = k.nh[HW + p], uz = k.nh[2 * HW + p];
      const T d = pass ? (ux * gx + uy * gy) + uz * gzz : T(0);
      k.gn[p] = (gx - ux * d) * inv;
      k.gn[HW + p] = (gy - uy * d) * inv;
      k.gn[2 * HW + p] = (gzz - uz * d) * inv;
    }
  }
}

template <class T>
int32_t vjp(const hdao_config* c, int n_threads, int64_t batch, hdao_strides s, const T* z,
            const T* n, const uint8_t* m, const T* p, const T* res, const T* g, T* g_z, T* g_n,
            T* g_p) {
  Call<T> k;
  Setup<T> su;
  const bool normals = c->has_normals != 0;
  const bool need_n = normals && g_n;
  const bool scatter = g_z || need_n;
  // planes: cpx, zs; with normals nhat (3), zn, gG, gzn (when scattering), gnh (3, need_n)
  const int64_t planes = 2 + (normals ? 5 + (scatter ? 1 : 0) + (need_n ? 3 : 0) : 0);
  const int tile = mx(2 * row_reach(c), 2);
  if (!setup(k, su, c, n_threads, planes, 1, tile)) return kNoMemory;
  T* pl = (T*)su.planes;
  k.cpx = pl, pl += k.HW;
  k.zs = pl, pl += k.HW;
  k.nh = k.zn = k.gG = k.gzn = k.gnh = nullptr;
  if (normals) {
    k.nh = pl, pl += 3 * k.HW;
    k.zn = pl, pl += k.HW;
    k.gG = pl, pl += k.HW;
    if (scatter) k.gzn = pl, pl += k.HW;
    if (need_n) k.gnh = pl, pl += 3 * k.HW;
  }
  for (int64_t b = 0; b < batch; ++b) {
    const int32_t st = set_item(k, b, s, z, n, m, p);
    if (st) return st;
    const Item<T>& it = k.it;
    k.g = g + b * k.HW;
    k.res_in = res ? res + b * 2 * k.HW : nullptr;
    k.gz = g_z ? g_z + b * k.HW : nullptr;
    k.gn = need_n ? g_n + b * 3 * k.HW : nullptr;
    k.phase = (b == 0 || s.normals != 0) ? 0 : 1;
    parallel_for(k.n_threads, k.n_tiles, zero_task<T>, &k);
    parallel_for(k.n_threads, k.n_tiles, vjp_fwd_task<T>, &k);
    if (k.soft || normals) {
      if (scatter) {
        for (int ph = 0; ph < 2; ++ph) {
          k.phase = ph;
          parallel_for(k.n_threads, (k.n_tiles + 1 - ph) / 2, vjp_bwd_task<T>, &k);
        }
      } else {
        k.phase = -1;
        parallel_for(k.n_threads, k.n_tiles, vjp_bwd_task<T>, &k);
      }
    }
    if (scatter) parallel_for(k.n_threads, k.n_tiles, vjp_fin_task<T>, &k);
    if (g_n && !normals) memset(g_n + b * 3 * k.HW, 0, sizeof(T) * 3 * k.HW);
    if (g_p) {
      double sum[kParts] = {0, 0, 0, 0, 0, 0, 0, 0};
      for (int64_t t = 0; t < k.n_tiles; ++t)
        for (int q = 0; q < kParts; ++q) sum[q] += k.part[t * kParts + q];
      T* gp = g_p + b * HDAO_NPARAM;
      const double ia = it.sp.ia, ir = it.sp.ir;
      gp[HDAO_ACCEPT] = (T)(-ia * sum[P_A] + sum[P_IA] * it.dia_dm * it.dm_da);
      gp[HDAO_REJECT] =
          (T)(ir * sum[P_R] + sum[P_IA] * it.dia_dm * it.dm_dr + sum[P_IR] * it.dir_dr);
      gp[HDAO_INTENSITY] = (T)(sum[P_I] / k.c->norm);
      gp[HDAO_NORMAL_SCALE] = (T)sum[P_NS];
      gp[HDAO_ACCEPT_ANGLE] = (T)(sum[P_AA] + sum[P_IANG] * it.diang_daa);
      gp[HDAO_TEMPERATURE] = T(0);
      memset(k.part, 0, sizeof(double) * kParts * k.n_tiles);
    }
  }
  return kOk;
}

// ---------------------------------------------------------------------------------------------

template <class T> void exp_array(const T* x, T* y, int64_t n) {
  const T* __restrict xs = x;
  T* __restrict ys = y;
  for (int64_t i = 0; i < n; ++i) ys[i] = vexp(xs[i]);
}

int32_t forward_f32(const hdao_config* c, int nt, int64_t b, hdao_strides s, const float* z,
                    const float* n, const uint8_t* m, const float* p, float* ao, float* res) {
  return forward<float>(c, nt, b, s, z, n, m, p, ao, res);
}
int32_t forward_f64(const hdao_config* c, int nt, int64_t b, hdao_strides s, const double* z,
                    const double* n, const uint8_t* m, const double* p, double* ao,
                    double* res) {
  return forward<double>(c, nt, b, s, z, n, m, p, ao, res);
}
int32_t jvp_f32(const hdao_config* c, int nt, int64_t b, hdao_strides s, const float* z,
                const float* n, const uint8_t* m, const float* p, int32_t k, hdao_strides ts,
                const float* tz, const float* tn, const float* tp, float* ao, float* tao) {
  return jvp<float>(c, nt, b, s, z, n, m, p, k, ts, tz, tn, tp, ao, tao);
}
int32_t jvp_f64(const hdao_config* c, int nt, int64_t b, hdao_strides s, const double* z,
                const double* n, const uint8_t* m, const double* p, int32_t k, hdao_strides ts,
                const double* tz, const double* tn, const double* tp, double* ao, double* tao) {
  return jvp<double>(c, nt, b, s, z, n, m, p, k, ts, tz, tn, tp, ao, tao);
}
int32_t vjp_f32(const hdao_config* c, int nt, int64_t b, hdao_strides s, const float* z,
                const float* n, const uint8_t* m, const float* p, const float* res,
                const float* g, float* gz, float* gn, float* gp) {
  return vjp<float>(c, nt, b, s, z, n, m, p, res, g, gz, gn, gp);
}
int32_t vjp_f64(const hdao_config* c, int nt, int64_t b, hdao_strides s, const double* z,
                const double* n, const uint8_t* m, const double* p, const double* res,
                const double* g, double* gz, double* gn, double* gp) {
  return vjp<double>(c, nt, b, s, z, n, m, p, res, g, gz, gn, gp);
}
void exp_f32(const float* x, float* y, int64_t n) { exp_array<float>(x, y, n); }
void exp_f64(const double* x, double* y, int64_t n) { exp_array<double>(x, y, n); }

}  // namespace

extern const Kernels table = {HDAO_STR(HDAO_ISA_NS), forward_f32, forward_f64, jvp_f32,
                              jvp_f64, vjp_f32, vjp_f64, exp_f32, exp_f64};

}  // namespace HDAO_ISA_NS
}  // namespace hdao
