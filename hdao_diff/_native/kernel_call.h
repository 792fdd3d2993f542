// One call's state: its inputs, configuration and scratch (`Call`), a batch item's derived
// parameters (`Item`, `TemperatureScales`), the scratch layout, the row tiles and the column
// split. Part of one ISA's copy of the kernel.
//
// The kernel (kernel_*.cc, kernel_*.h) is compiled once per instruction set with HDAO_ISA_NS
// set (baseline, avx2, avx512). The headers' functions have internal linkage; the three modes
// (kernel_modes.h) are templates in the ISA's namespace; no standard-library template is used,
// so no inline function compiled for one ISA can be picked by the linker for another.
//
// Layout of the work: rows are split into fixed tiles (their height depends on the pattern,
// never on the thread count), so every pixel runs the same arithmetic whatever the threads.
// Within a row the loops run over columns with a fixed sample, which the compiler vectorises;
// clamp-to-edge reads are index clamps on the border columns only (`for_columns`). Sky is a
// far-in-front sentinel in the value planes, so no loop tests it per sample.
// Floating point: no contraction (-ffp-contract=off) except the explicit fma of exp's
// polynomial, so every ISA copy gives the same bits. Denormals are flushed in the pool's
// threads (pool.cc), so no pass slows down on them.
#pragma once
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#include "hdao_internal.h"
#include "kernel_pair.h"

namespace hdao {
namespace HDAO_ISA_NS {
namespace {

struct Sample {
  int dx, dy;  // offset of the sample (its twin at -(dx, dy)), clamped to the image
  double w;    // lane weight
};

// ---------------------------------------------------------------------------------------------
// The column split: clamped reads left and right, direct reads between.

struct Cols {
  int lo, hi;
};
HDAO_INLINE Cols interior(int dx, int W) {
  const int a = dx < 0 ? -dx : dx;
  const int lo = a < W ? a : W;
  const int hi = W - a > lo ? W - a : lo;
  return {lo, hi};
}

template <bool C> struct Clamped { static constexpr bool value = C; };

// f(Clamped<true>, 0, lo), f(Clamped<false>, lo, hi), f(Clamped<true>, hi, W), each cut to the
// columns `range` and skipped when empty: every column loop of one sample over a window of a
// row, its index clamps only where the sample or its twin leaves the image.
template <class F> HDAO_INLINE void for_columns(Cols c, int W, Cols range, F&& f) {
  auto part = [&](auto clamp, int j0, int j1) {
    j0 = max_(j0, range.lo), j1 = min_(j1, range.hi);
    if (j0 < j1) f(clamp, j0, j1);
  };
  part(Clamped<true>(), 0, c.lo);
  part(Clamped<false>(), c.lo, c.hi);
  part(Clamped<true>(), c.hi, W);
}

// ---------------------------------------------------------------------------------------------
// The evaluated pixels: per row, windows of consecutive columns (the whole row, or the runs of
// a pixel subset), in increasing column order, so that every loop over a row's pixels, and the
// order in which the VJP scatters their terms, is the whole image's with the other pixels left
// out.

struct Window {
  Cols cols;    // columns [lo, hi) of the row
  int64_t out;  // the output index of column j is out + j (per output plane of an item)
};

struct RowWindows {
  const Window *first, *last;
  HDAO_INLINE const Window* begin() const { return first; }
  HDAO_INLINE const Window* end() const { return last; }
  HDAO_INLINE bool empty() const { return first == last; }
};

// The column of sample offset dx from column j: clamped (CLAMP) or direct.
template <bool CLAMP> HDAO_INLINE int column(int j, int dx, int W) {
  return CLAMP ? clamp_index((int64_t)j + dx, W) : j + dx;
}

// ---------------------------------------------------------------------------------------------
// A batch item's parameters

// _params.soft_scales and its chain rule, as autodiff takes it (maximum: half each at a tie;
// clip: the gradient passes where lo <= x). ia = 1 / (T max(a, accept_floor r)),
// ir = 1 / (T r), iang = 1 / (T max(1 - accept_angle, angle_floor)).
template <class T> struct TemperatureScales {
  T ia, ir, iang;
  T dia_dm, dm_da, dm_dr, dir_dr, diang_daa;  // the partial derivatives of the chain

  HDAO_INLINE void set(T accept, T reject, T accept_angle, T temp, T accept_floor, T angle_floor) {
    const T fr = accept_floor * reject;
    const T mval = max_(accept, fr);
    ia = T(1) / (temp * mval);
    ir = T(1) / (temp * reject);
    dia_dm = -temp * ia * ia;
    dm_da = accept > fr ? T(1) : (accept == fr ? T(0.5) : T(0));
    dm_dr = accept_floor * (accept < fr ? T(1) : (accept == fr ? T(0.5) : T(0)));
    dir_dr = -temp * ir * ir;
    const T one_m = T(1) - accept_angle;
    iang = T(1) / (temp * max_(one_m, angle_floor));
    diang_daa = one_m >= angle_floor ? temp * iang * iang : T(0);
  }
  void zero() { ia = ir = iang = dia_dm = dm_da = dm_dr = dir_dr = diang_daa = T(0); }

  // Forward mode: the scales' tangents for tangents da, dr, daa of accept, reject, the angle.
  HDAO_INLINE T d_ia(T da, T dr) const { return dia_dm * (dm_da * da + dm_dr * dr); }
  HDAO_INLINE T d_ir(T dr) const { return dir_dr * dr; }
  HDAO_INLINE T d_iang(T daa) const { return diang_daa * daa; }
  // Reverse mode: gradients of accept, reject and the angle from the sums of d/da (times -ia:
  // sum_a), d/dr (times ir: sum_r), d/dia, d/dir, the gate's d/daa and d/diang.
  double g_accept(double sum_a, double sum_ia) const {
    return -(double)ia * sum_a + sum_ia * dia_dm * dm_da;
  }
  double g_reject(double sum_r, double sum_ia, double sum_ir) const {
    return (double)ir * sum_r + sum_ia * dia_dm * dm_dr + sum_ir * dir_dr;
  }
  double g_angle(double sum_aa, double sum_iang) const { return sum_aa + sum_iang * diang_daa; }
};

template <class T> struct Item {
  // inputs of this batch item
  const T* z;
  const T* n;  // raw normals (3, H, W) or null
  const uint8_t* m;
  const T* p;
  T reject, accept, inten, ns, aa, temp;  // its parameters (ns, aa: normal scale and angle)
  T scale;  // intensity / (k * total): the AO per unit of occlusion sum
  Valley<T> valley;
  TemperatureScales<T> ts;
  Reflection<T> reflect;
};

// ---------------------------------------------------------------------------------------------
// The call

// Per-pixel derivative sums of a tile (see `grad_cols`), each tile-sized in the scratch.
enum Sum { kSumC, kSumCn, kSumA, kSumR, kSumIa, kSumIr, kSumNz, kSums };
template <class T> struct Sums {
  T *c, *cn;   // d/d centre Z, d/d centre zn
  T *a, *r;    // the integrands of d/da (times -ia) and d/dr (times ir)
  T *ia, *ir;  // d/dia, d/dir
  T* nz;       // the sample texels' nhat_z terms (for normal_scale)
};

// One participating thread's scratch: row buffers, then tile buffers.
template <class T> struct Scratch {
  T* occ;                    // a row's occlusion sums
  T *cAz, *cBz, *cAn, *cBn;  // a sample's texel coefficients (z path, zn path; A and B)
  T* occ_tile;               // the tile's occlusion sums
  T *e1, *e2;                // reflected passes: exponentials of the tile's rows and B rows
  T* sums;                   // kSums tile-sized arrays (`Sum`)
  T* tangent_sums;           // JVP: per tangent a tile-sized array of sample-tangent sums
};

template <class T> struct Call {
  // configuration
  const hdao_config* c;
  int H, W;
  int64_t HW;
  bool normals, mask, soft;
  int n_threads;
  const Sample* samples;  // G * 4 lane samples
  int n_samples;
  int sample_reach;  // the largest |dy| of a sample
  int tile;          // rows per tile
  int64_t n_tiles;
  // the evaluated pixels: row i's windows are windows[row_start[i] .. row_start[i + 1])
  bool subset;               // c->pixels only (else every pixel)
  int64_t n_out;             // outputs per item and plane: the subset's pixels, or H * W
  const Window* windows;     // ascending (row, column)
  const int64_t* row_start;  // (H + 1)
  // the batch item's inputs and parameters
  Item<T> item;
  bool unit_normals;  // recompute the unit normals (not shared with the previous item)
  // planes (per item): z_plane is z with sky as the sentinel; unit_n (3, H, W); zn the
  // normal-offset Z; t_zn (JVP) the spatial tangents of zn (n_tangents, H, W); g_occ, g_gate
  // (VJP) d loss / d occlusion sum and / d gate; g_zn, g_unit_n the gradients of zn and nhat
  T *z_plane, *unit_n, *zn, *t_zn, *g_occ, *g_gate, *g_zn, *g_unit_n;
  // scratch
  T* scratch;         // `Scratch` per slot
  int64_t slot_size;  // elements of scratch per slot
  int tangent_rows;   // tangent-sum arrays per slot
  double* parts;      // VJP: per tile kParts partial sums of the parameter gradients
  // forward outputs
  T* ao;
  T* res;  // the residual (2, H, W) for the VJP (occlusion sum, gate), or null
  // JVP
  int n_tangents;  // in this chunk
  const T* tz;     // (n_tangents, H, W) or null
  const T* tn;     // (n_tangents, 3, H, W) or null
  const T* tp;     // (n_tangents, NPARAM)
  T* tao;          // (n_tangents, H, W)
  bool write_ao;   // the chunk writes ao (the first one)
  // VJP
  const T* res_in;  // the forward's residual, or null (recompute the forward)
  const T* g;
  T *gz, *gn;
  int parity;  // the tiles of a scatter pass: 0 even, 1 odd, -1 all (no scatter)
};

constexpr int kParts = 8;
enum { P_A, P_R, P_IA, P_IR, P_NS, P_I, P_AA, P_IANG };

// Rows of the reflected passes' exponential buffers: a tile and the rows its B samples lie on.
template <class T> int64_t exp_rows(const Call<T>& call) {
  return min_<int64_t>((int64_t)call.tile + call.sample_reach, call.H);
}

// The scratch of one slot at base (null: only its size, in elements).
template <class T> int64_t scratch_layout(const Call<T>& call, T* base, Scratch<T>* s) {
  const int64_t W = call.W, tw = (int64_t)call.tile * W;
  int64_t at = 0;
  auto take = [&](T** p, int64_t n) {
    if (s) *p = base + at;
    at += n;
  };
  Scratch<T> unused;
  if (!s) s = &unused;
  take(&s->occ, W);
  T** coef[] = {&s->cAz, &s->cBz, &s->cAn, &s->cBn};
  for (T** p : coef) take(p, W);
  take(&s->occ_tile, tw);
  take(&s->e1, exp_rows(call) * W);
  take(&s->e2, exp_rows(call) * W);
  take(&s->sums, kSums * tw);
  take(&s->tangent_sums, call.tangent_rows * tw);
  return at;
}

template <class T> Scratch<T> scratch_of(const Call<T>& call, int slot) {
  Scratch<T> s;
  scratch_layout(call, call.scratch + (int64_t)slot * call.slot_size, &s);
  return s;
}

// The derivative sums of row offset `off` (elements from the tile's first row).
template <class T> Sums<T> sums_at(const Call<T>& call, const Scratch<T>& s, int64_t off) {
  const int64_t tw = (int64_t)call.tile * call.W;
  T* b = s.sums + off;
  return {b + kSumC * tw,  b + kSumCn * tw, b + kSumA * tw, b + kSumR * tw,
          b + kSumIa * tw, b + kSumIr * tw, b + kSumNz * tw};
}

// The rows [r0, r1) of tile t.
struct TileRows {
  int r0, r1;
};
template <class T> TileRows tile_rows(const Call<T>& call, int64_t t) {
  return {(int)(t * call.tile), (int)min_<int64_t>((t + 1) * call.tile, call.H)};
}

// A sample's offset along an axis of n texels, in 64 bits and clamped to +-n: every read at a
// farther offset lands on the same border texel (and no B sample there is ever reflected), so
// the results are those of the unclamped offset, and no index the kernel forms can overflow.
inline int sample_offset(int32_t gather, int32_t lane, int n) {
  const int64_t d = (int64_t)gather + lane;
  return d < -n ? -n : (d > n ? n : (int)d);
}

// Rows a pixel's terms reach (samples and, with normals, the gate's pairs).
inline int row_reach(const hdao_config* c) {
  int r = 0;
  for (int g = 0; g < c->n_gathers; ++g)
    for (int l = 0; l < 4; ++l) {
      const int dy = sample_offset(c->offsets[2 * g + 1], c->lanes[2 * l + 1], c->h);
      r = max_(r, dy < 0 ? -dy : dy);
    }
  if (c->has_normals)
    for (int t = 0; t < 4; ++t) {
      const int oy = c->normal_pairs[2 * t + 1];
      r = max_(r, max_(oy < 0 ? -oy : oy, oy + 1 < 0 ? -(oy + 1) : oy + 1));
    }
  return r;
}

constexpr int kTileRows = 4;  // forward / JVP tiles: no scatter, small for load balance
// The reflected soft forward computes its tile's B rows again as halo rows: taller tiles.
inline int forward_tile(const hdao_config* c) { return c->soft ? 32 : kTileRows; }
// The VJP scatters into its outputs in two phases (even tiles, then odd tiles): tiles at least
// twice the rows a pixel reaches, so every output receives its terms in one fixed order.
inline int vjp_tile(const hdao_config* c) { return max_(2 * row_reach(c), 2); }

// ---------------------------------------------------------------------------------------------
// Set-up: samples, tiles, planes, scratch (freed with the Setup).

struct Setup {
  Sample* samples = nullptr;
  void* planes = nullptr;
  void* scratch = nullptr;
  double* parts = nullptr;
  Window* windows = nullptr;
  int64_t* row_start = nullptr;
  ~Setup() {
    free(samples);
    scratch_free(planes);
    scratch_free(scratch);
    scratch_free(parts);
    free(windows);
    free(row_start);
  }
};

// The windows of every row (`Window`): each whole row, or the runs of consecutive indices in one
// row of c->pixels (strictly increasing and in range: hdao_native.h's checks). Returns false
// when out of memory.
template <class T> bool set_windows(Call<T>& call, Setup& su, const hdao_config* c) {
  const int64_t W = call.W;
  call.subset = c->has_pixels != 0;
  call.n_out = call.subset ? c->n_pixels : call.HW;
  const int64_t* px = c->pixels;
  int64_t runs = call.H;
  if (call.subset) {
    runs = 0;
    for (int64_t n = 0; n < call.n_out; ++n)
      runs += n == 0 || px[n] != px[n - 1] + 1 || px[n] % W == 0;
  }
  su.windows = (Window*)malloc(sizeof(Window) * (size_t)max_<int64_t>(runs, 1));
  su.row_start = (int64_t*)malloc(sizeof(int64_t) * (size_t)(call.H + 1));
  if (!su.windows || !su.row_start) return false;
  call.windows = su.windows, call.row_start = su.row_start;
  if (!call.subset) {
    for (int i = 0; i <= call.H; ++i) su.row_start[i] = i;
    for (int i = 0; i < call.H; ++i) su.windows[i] = {{0, call.W}, (int64_t)i * W};
    return true;
  }
  int64_t at = -1;  // the current window
  int row = 0;      // row_start is set up to this row
  su.row_start[0] = 0;
  for (int64_t n = 0; n < call.n_out; ++n) {
    const int i = (int)(px[n] / W), j = (int)(px[n] % W);
    if (at >= 0 && px[n] == px[n - 1] + 1 && j != 0) {
      su.windows[at].cols.hi = j + 1;
      continue;
    }
    while (row < i) su.row_start[++row] = at + 1;
    su.windows[++at] = {{j, j + 1}, n - j};
  }
  while (row < call.H) su.row_start[++row] = at + 1;
  return true;
}

template <class T> HDAO_INLINE RowWindows row_windows(const Call<T>& call, int i) {
  return {call.windows + call.row_start[i], call.windows + call.row_start[i + 1]};
}

// Prefetches the texels one sample reads for row i's windows (`src` rows i + dy and i - dy at
// the windows' columns + dx and - dx): a pixel subset's windows lie far
// apart, so their reads miss the cache where the whole image's stream. Changes no result.
template <class T>
HDAO_INLINE void prefetch_sample(const Call<T>& call, const T* src, int i, int dx, int dy) {
#if defined(__GNUC__) && !defined(__CUDACC__)
  if (i < 0 || i >= call.H) return;
  const int64_t W = call.W;
  const T* ra = src + clamp_index((int64_t)i + dy, call.H) * W;
  const T* rb = src + clamp_index((int64_t)i - dy, call.H) * W;
  for (const Window& win : row_windows(call, i)) {
    const int64_t lo = win.cols.lo, hi = win.cols.hi - 1;
    __builtin_prefetch(ra + clamp_index(lo + dx, W));
    __builtin_prefetch(ra + clamp_index(hi + dx, W));
    __builtin_prefetch(rb + clamp_index(lo - dx, W));
    __builtin_prefetch(rb + clamp_index(hi - dx, W));
  }
#else
  (void)call, (void)src, (void)i, (void)dx, (void)dy;
#endif
}

// Zeroes the evaluated pixels of rows [r0, r1) of a tile-shaped array (row i at (i - r0) * W).
template <class T> void zero_tile(const Call<T>& call, T* a, int r0, int r1) {
  if (!call.subset) {
    memset(a, 0, sizeof(T) * (size_t)(r1 - r0) * call.W);
    return;
  }
  for (int i = r0; i < r1; ++i)
    for (const Window& win : row_windows(call, i))
      memset(a + (int64_t)(i - r0) * call.W + win.cols.lo, 0,
             sizeof(T) * (size_t)(win.cols.hi - win.cols.lo));
}

// Returns false when out of memory.
template <class T>
bool setup(Call<T>& call, Setup& su, const hdao_config* c, int n_threads, int64_t n_planes,
           int tangent_rows, int tile) {
  memset(&call, 0, sizeof(call));
  call.c = c;
  call.H = c->h, call.W = c->w;
  call.HW = (int64_t)c->h * c->w;
  call.normals = c->has_normals != 0;
  call.mask = c->has_mask != 0;
  call.soft = c->soft != 0;
  call.n_samples = c->n_gathers * 4;
  su.samples = (Sample*)malloc(sizeof(Sample) * (size_t)max_(call.n_samples, 1));
  if (!su.samples) return false;
  for (int g = 0; g < c->n_gathers; ++g)
    for (int l = 0; l < 4; ++l) {
      Sample& s = su.samples[g * 4 + l];
      s.dx = sample_offset(c->offsets[2 * g], c->lanes[2 * l], call.W);
      s.dy = sample_offset(c->offsets[2 * g + 1], c->lanes[2 * l + 1], call.H);
      s.w = c->weights[4 * g + l];
    }
  call.samples = su.samples;
  call.tile = max_(min_(tile, call.H), 1);  // an image shorter than a tile is one tile
  call.n_tiles = (call.H + call.tile - 1) / call.tile;
  call.n_threads = (int)min_<int64_t>(n_threads, call.n_tiles);
  if (n_planes > 0) {
    su.planes = scratch_alloc(sizeof(T) * (size_t)(n_planes * call.HW));
    if (!su.planes) return false;
  }
  call.tangent_rows = max_(tangent_rows, 1);
  call.sample_reach = 0;
  for (int i = 0; i < call.n_samples; ++i)
    call.sample_reach = max_(call.sample_reach, max_(call.samples[i].dy, -call.samples[i].dy));
  call.slot_size = scratch_layout<T>(call, nullptr, nullptr);
  su.scratch = scratch_alloc(sizeof(T) * (size_t)(call.slot_size * call.n_threads));
  su.parts = (double*)scratch_alloc(sizeof(double) * (size_t)(call.n_tiles * kParts));
  if (!su.scratch || !su.parts) return false;
  memset(su.parts, 0, sizeof(double) * (size_t)(call.n_tiles * kParts));
  call.scratch = (T*)su.scratch;
  call.parts = su.parts;
  return set_windows(call, su, c);
}

// The batch item b's inputs and derived parameters, or the status that rejects them.
template <class T>
int32_t set_item(Call<T>& call, int64_t b, hdao_strides s, const T* z, const T* n, const uint8_t* m,
                 const T* p) {
  Item<T>& item = call.item;
  item.z = z + b * s.z;
  item.n = n ? n + b * s.normals : nullptr;
  item.m = m ? m + b * s.mask : nullptr;
  item.p = p + b * s.params;
  const T* par = item.p;
  item.reject = par[HDAO_REJECT];
  item.accept = par[HDAO_ACCEPT];
  item.inten = par[HDAO_INTENSITY];
  item.ns = call.normals ? par[HDAO_NORMAL_SCALE] : T(0);
  item.aa = call.normals ? par[HDAO_ACCEPT_ANGLE] : T(0);
  item.temp = call.soft ? par[HDAO_TEMPERATURE] : T(0);
  if (!finite(item.accept) || !finite(item.inten) || !finite(item.ns) || !finite(item.aa))
    return kBadParam;
  if (!(item.reject > T(0)) || !finite(item.reject)) return kBadReject;
  if (call.soft && (!(item.temp > T(0)) || !finite(item.temp))) return kBadTemperature;
  item.scale = item.inten / (T)call.c->norm;
  Valley<T>& v = item.valley;
  v.a = item.accept;
  v.r = item.reject;
  const double lim = Constants<T>::lim;
  v.lim = (T)lim;
  v.lim1 = (T)(lim + 1.0);
  v.big = (T)(1.0 / Constants<T>::cut);
  Reflection<T>& rf = item.reflect;
  if (!call.soft) {
    rf.on = false;
    rf.c1 = rf.c2 = rf.c1_cap = rf.c2_cap = rf.e_cap = T(0);
    item.ts.zero();
    v.ia = v.ir = T(0);
    return kOk;
  }
  item.ts.set(item.accept, item.reject, item.aa, item.temp, (T)call.c->accept_floor,
              (T)call.c->angle_floor);
  // a temperature so small against the radii that an inverse temperature or its derivative
  // overflows T
  const TemperatureScales<T>& ts = item.ts;
  if (!finite(ts.ia) || !finite(ts.ir) || !finite(ts.iang) || !finite(ts.dia_dm) ||
      !finite(ts.dir_dr) || !finite(ts.diang_daa))
    return kBadTemperature;
  // nor so large that the sky sentinel's pairs would survive: their reject exponential must
  // reach the clamp (with half the sentinel's distance to spare for the centre's depth)
  const T sky_reach = (T(-0.5) * Constants<T>::sky - item.reject) * item.ts.ir;
  if (!(sky_reach >= (T)(Constants<T>::lim + 1.0))) return kBadTemperature;
  v.ia = item.ts.ia, v.ir = item.ts.ir;
  // The reflected passes (kernel_sums.h) when their exponentials stay in range.
  const double span = 2.0 * (double)max_(item.accept * v.ia, item.reject * v.ir);
  rf.on = span <= (double)Constants<T>::reflect_arg - lim - (double)Constants<T>::reflect_margin;
  rf.c1 = rf.on ? vexp(T(2) * item.accept * v.ia) : T(0);
  rf.c2 = rf.on ? vexp(T(-2) * item.reject * v.ir) : T(0);
  rf.c1_cap = rf.c1 * Constants<T>::reflect_cap, rf.c2_cap = rf.c2 * Constants<T>::reflect_cap;
  rf.e_cap = (T)__builtin_exp(lim + 1.0);
  return kOk;
}

template <class T> HDAO_INLINE bool keep_at(const Call<T>& call, int64_t p) {
  return finite(call.item.z[p]) && (!call.mask || call.item.m[p] != 0);
}

}  // namespace
}  // namespace HDAO_ISA_NS
}  // namespace hdao
