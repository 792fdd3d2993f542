// The sample loops: per pixel the occlusion sum and (soft) the derivative sums, row by row or,
// where the temperature allows, a tile at a time with reflected exponentials. Part of one ISA's
// copy of the kernel.
//
// Reflected passes: pixel p's twin pair at offset o is 1 / (D(d_A) D(d_B)), with
// d_A = z_p - z_{p+o} and d_B = z_p - z_{p-o}: d_B is minus the A depth of pixel q = p - o, so
// its e's follow from q's (`reflected_b`, kernel_pair.h). Pass 1 (`reflect_exps`) computes q's
// e's once per texel, for the tile's rows and the rows their B samples lie on; pass 2
// (`reflected_cols`) combines them. Where p - o leaves the image the B sample is clamped and
// computed directly. Exponent arguments are clamped to +-Constants::reflect_arg (not the
// cutoff); `set_item` enables this only at temperatures where a clamped reflection is still
// dropped exactly (sky samples included). Both forms feed the same `valley_grads`; the
// exactness tests hold them to autodiff of the definition on either side of that threshold.
#pragma once
#include "kernel_normals.h"

namespace hdao {
namespace HDAO_ISA_NS {
namespace {

// One sample's rows for the pixels of row i: the (clamped) A and B rows of the value planes
// and of nhat_z, its interior columns and weight.
template <class T> struct SampleRows {
  int64_t ra, rb;
  const T *zA, *zB, *nA, *nB, *uA, *uB;
  Cols c;
  T w;
};

template <class T>
HDAO_INLINE SampleRows<T> sample_rows(const Call<T>& call, int i, const Sample& sm) {
  SampleRows<T> o;
  const int64_t W = call.W;
  o.ra = clamp_index((int64_t)i + sm.dy, call.H), o.rb = clamp_index((int64_t)i - sm.dy, call.H);
  o.zA = call.z_plane + o.ra * W, o.zB = call.z_plane + o.rb * W;
  o.nA = call.zn ? call.zn + o.ra * W : nullptr, o.nB = call.zn ? call.zn + o.rb * W : nullptr;
  const T* u = call.unit_n ? call.unit_n + 2 * call.HW : nullptr;
  o.uA = u ? u + o.ra * W : nullptr, o.uB = u ? u + o.rb * W : nullptr;
  o.c = interior(sm.dx, call.W);
  o.w = (T)sm.w;
  return o;
}

// The next sample's reads for row i's windows (a pixel subset's), on both paths with normals.
template <class T>
HDAO_INLINE void prefetch_next(const Call<T>& call, int i, const Sample& next, bool norm) {
  prefetch_sample(call, call.z_plane, i, next.dx, next.dy);
  if (norm) prefetch_sample(call, call.zn, i, next.dx, next.dy);
}

// ---------------------------------------------------------------------------------------------
// Values, row by row

// occ[j] += w * (v_z + v_zn), reading the value planes (`value_planes`: sky is a far-in-front
// sentinel there, so a sky sample's pair is exactly 0 without a test).
template <class T, bool SOFT, bool NORM, bool CLAMP>
HDAO_INLINE void value_cols(int j0, int j1, int dx, int W, const T* zc, const T* nc,
                            const SampleRows<T>& q, T* occ, const Valley<T>& s) {
  T* __restrict o = occ;
  const T w = q.w;
#pragma GCC ivdep
  for (int j = j0; j < j1; ++j) {
    const int ja = column<CLAMP>(j, dx, W), jb = column<CLAMP>(j, -dx, W);
    const T c = zc[j];
    if (SOFT) {
      T v = valley_value(c - q.zA[ja], c - q.zB[jb], s);
      if (NORM) v = v + valley_value(nc[j] - q.nA[ja], nc[j] - q.nB[jb], s);
      o[j] += w * v;
    } else {  // w * v for v in {0, 1, 2}, as selects (the sum of two w's is exact)
      T v = hard_pair(c - q.zA[ja], c - q.zB[jb], s.a, s.r, w);
      if (NORM) v = v + hard_pair(nc[j] - q.nA[ja], nc[j] - q.nB[jb], s.a, s.r, w);
      o[j] += v;
    }
  }
}

template <class T, bool SOFT, bool NORM>
void value_row(const Call<T>& call, int i, const Scratch<T>& R) {
  const int W = call.W;
  const RowWindows rw = row_windows(call, i);
  for (const Window& win : rw)
    for (int j = win.cols.lo; j < win.cols.hi; ++j) R.occ[j] = T(0);
  const T* zc = call.z_plane + (int64_t)i * W;
  const T* nc = NORM ? call.zn + (int64_t)i * W : nullptr;
  for (int s = 0; s < call.n_samples; ++s) {
    const int dx = call.samples[s].dx;
    if (call.subset && s + 1 < call.n_samples) prefetch_next(call, i, call.samples[s + 1], NORM);
    const SampleRows<T> q = sample_rows(call, i, call.samples[s]);
    for (const Window& win : rw)
      for_columns(q.c, W, win.cols, [&](auto clamp, int j0, int j1) {
        value_cols<T, SOFT, NORM, decltype(clamp)::value>(j0, j1, dx, W, zc, nc, q, R.occ,
                                                          call.item.valley);
      });
  }
}

// ---------------------------------------------------------------------------------------------
// Derivative sums, row by row (the direct form)

// Per pixel the sums (`Sums`) and per sample the coefficients cA*, cB* of the sample texels (z
// and zn paths), left in R for `post`. On the value planes a sky sample's pair and all its
// derivatives are exactly 0.
template <class T, bool NORM, bool CLAMP>
HDAO_INLINE void grad_cols(int j0, int j1, int dx, int W, const T* zc, const T* znc,
                           const SampleRows<T>& q, const Sums<T>& S, const Scratch<T>& R,
                           const Valley<T>& s) {
  T* __restrict Sc = S.c;
  T* __restrict Scn = S.cn;
  T* __restrict Sa = S.a;
  T* __restrict Sr = S.r;
  T* __restrict Sia = S.ia;
  T* __restrict Sir = S.ir;
  T* __restrict Snz = S.nz;
  T* __restrict cAz = R.cAz;
  T* __restrict cBz = R.cBz;
  T* __restrict cAn = R.cAn;
  T* __restrict cBn = R.cBn;
  const T w = q.w;
#pragma GCC ivdep
  for (int j = j0; j < j1; ++j) {
    const int ja = column<CLAMP>(j, dx, W), jb = column<CLAMP>(j, -dx, W);
    const PairD<T> d = valley_direct(zc[j] - q.zA[ja], zc[j] - q.zB[jb], s);
    T ga = d.ga, gr = d.gr, gia = d.gia, gir = d.gir;
    const T cA = w * d.gA, cB = w * d.gB;
    if (NORM) {
      const T c = znc[j];
      const PairD<T> e = valley_direct(c - q.nA[ja], c - q.nB[jb], s);
      ga = ga + e.ga, gr = gr + e.gr, gia = gia + e.gia, gir = gir + e.gir;
      const T dA = w * e.gA, dB = w * e.gB;
      Scn[j] += dA + dB;
      Snz[j] += dA * q.uA[ja] + dB * q.uB[jb];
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

// post(path, sample, row, ra, rb, cols, cA, cB) runs after each sample's columns (JVP
// tangents, VJP scatter), over the row's windows.
template <class T, bool NORM, class Post>
void grad_row(const Call<T>& call, int i, const Sums<T>& S, const Scratch<T>& R, Post& post) {
  const int W = call.W;
  const RowWindows rw = row_windows(call, i);
  T* zero[] = {S.c, S.cn, S.a, S.r, S.ia, S.ir, S.nz};
  for (T* p : zero) zero_tile(call, p, i, i + 1);
  const T* zc = call.z_plane + (int64_t)i * W;
  const T* znc = NORM ? call.zn + (int64_t)i * W : nullptr;
  for (int s = 0; s < call.n_samples; ++s) {
    const Sample& sm = call.samples[s];
    if (call.subset && s + 1 < call.n_samples) prefetch_next(call, i, call.samples[s + 1], NORM);
    const SampleRows<T> q = sample_rows(call, i, sm);
    for (const Window& win : rw)
      for_columns(q.c, W, win.cols, [&](auto clamp, int j0, int j1) {
        grad_cols<T, NORM, decltype(clamp)::value>(j0, j1, sm.dx, W, zc, znc, q, S, R,
                                                   call.item.valley);
      });
    post(0, sm, i, q.ra, q.rb, q.c, R.cAz, R.cBz);
    if (NORM) post(1, sm, i, q.ra, q.rb, q.c, R.cAn, R.cBn);
  }
}

// ---------------------------------------------------------------------------------------------
// The reflected passes, a tile at a time

// Pass 1 of one row: the A sample's two exponentials per texel.
template <class T, bool CLAMP>
HDAO_INLINE void reflect_cols(int j0, int j1, int dx, int W, const T* zu, const T* za, T* e1o,
                              T* e2o, const Valley<T>& s) {
  const T L = Constants<T>::reflect_arg;
  T* __restrict o1 = e1o;
  T* __restrict o2 = e2o;
#pragma GCC ivdep
  for (int j = j0; j < j1; ++j) {
    const T d = zu[j] - za[column<CLAMP>(j, dx, W)];
    o1[j] = exp_clamped(x_accept(d, s), -L, L);
    o2[j] = exp_clamped(x_reject(d, s), -L, L);
  }
}

// Pass 1 of one sample and path at the columns `cols` of row u, into e1, e2 (row u - u0).
template <class T>
void reflect_row(const Call<T>& call, const T* src, int dx, int dy, int u, int u0, Cols cols,
                 const Scratch<T>& R) {
  const int W = call.W;
  const T* zu = src + (int64_t)u * W;
  const T* za = src + (int64_t)clamp_index((int64_t)u + dy, call.H) * W;
  T* e1 = R.e1 + (int64_t)(u - u0) * W;
  T* e2 = R.e2 + (int64_t)(u - u0) * W;
  for_columns(interior(dx, W), W, cols, [&](auto clamp, int j0, int j1) {
    reflect_cols<T, decltype(clamp)::value>(j0, j1, dx, W, zu, za, e1, e2, call.item.valley);
  });
}

// Pass 1 of one sample and path for the tile [r0, r1), whose texels' exponentials it reads
// (the pixels' own and their B samples'): rows [u0, u1) whole, or of a pixel subset each
// window and its B columns (one texel's exponentials are the same wherever they are read).
template <class T>
void reflect_exps(const Call<T>& call, const T* src, int dx, int dy, int r0, int r1, int u0, int u1,
                  const Scratch<T>& R) {
  const int W = call.W;
  if (!call.subset) {
    for (int u = u0; u < u1; ++u) reflect_row(call, src, dx, dy, u, u0, {0, W}, R);
    return;
  }
  for (int i = r0; i < r1; ++i) {
    if (i + 1 < r1) prefetch_sample(call, src, i + 1, dx, dy);
    for (const Window& win : row_windows(call, i)) {
      reflect_row(call, src, dx, dy, i, u0, win.cols, R);
      const int64_t b = (int64_t)i - dy;
      const Cols cb = {max_(win.cols.lo - dx, 0), min_(win.cols.hi - dx, W)};
      if (b >= 0 && b < call.H) reflect_row(call, src, dx, dy, (int)b, u0, cb, R);
    }
  }
}

// Rows [u0, u1) a sample's pass 1 covers for the tile [r0, r1): its rows and its B rows.
HDAO_INLINE void b_rows(int r0, int r1, int dy, int H, int& u0, int& u1) {
  u0 = max_(min_(r0, r0 - dy), 0), u1 = min_(max_(r1, r1 - dy), H);
}

// One row of pass 2 for one path: the pair's value into occ when OCC; with GRAD its
// derivatives into the tile sums S (the zn path, PATH1, into S.cn and S.nz) and the sample
// texels' coefficients into cAo, cBo for `post`.
template <class T> struct ReflectRow {
  const T *zc, *zA, *zB, *eA1, *eA2, *eB1, *eB2, *uA, *uB;
  T* occ;
  Sums<T> S;
};

template <class T, bool GRAD, bool PATH1, bool OCC, bool REFL, bool CLAMP>
HDAO_INLINE void reflected_cols(int j0, int j1, int dx, int W, T w, const ReflectRow<T>& q, T* cAo,
                                T* cBo, const Item<T>& item) {
  const Valley<T>& s = item.valley;
  T* __restrict o = q.occ;
  T* __restrict Sc = PATH1 ? q.S.cn : q.S.c;
  T* __restrict Sa = q.S.a;
  T* __restrict Sr = q.S.r;
  T* __restrict Sia = q.S.ia;
  T* __restrict Sir = q.S.ir;
  T* __restrict Snz = q.S.nz;
  T* __restrict cA_ = cAo;
  T* __restrict cB_ = cBo;
#pragma GCC ivdep
  for (int j = j0; j < j1; ++j) {
    const int ja = column<CLAMP>(j, dx, W), jb = column<CLAMP>(j, -dx, W);
    const T dA = q.zc[j] - q.zA[ja], dB = q.zc[j] - q.zB[jb];
    const BTerm<T> b =
        reflected_b<T, REFL>(dB, REFL ? q.eB1[jb] : T(0), REFL ? q.eB2[jb] : T(0), s, item.reflect);
    bool kept;
    const PairTerms<T> p = reflected_terms(q.eA1[j], q.eA2[j], b, s, item.reflect, GRAD, kept);
    if (OCC) o[j] += w * p.v;
    if (!GRAD) continue;
    const PairD<T> d = valley_grads(p, dA, dB, s);
    const T cA = w * d.gA, cB = w * d.gB;
    Sc[j] += cA + cB;
    if (PATH1) Snz[j] += cA * q.uA[ja] + cB * q.uB[jb];
    Sa[j] += w * d.ga;
    Sr[j] += w * d.gr;
    Sia[j] += w * d.gia;
    Sir[j] += w * d.gir;
    cA_[j] = cA, cB_[j] = cB;
  }
}

// A tile's reflected pass: per sample and path, pass 1 (`reflect_exps`) then pass 2 row by
// row, then post(path, sample, row, ...) (JVP tangents, VJP scatter) when GRAD.
template <class T, bool NORM, bool OCC, bool GRAD, class Post>
void reflected_tile(const Call<T>& call, int r0, int r1, const Scratch<T>& R, Post& post) {
  const int W = call.W, H = call.H;
  const int64_t tw = (int64_t)call.tile * W;
  if (OCC) zero_tile(call, R.occ_tile, r0, r1);
  if (GRAD)
    for (int a = 0; a < kSums; ++a) zero_tile(call, R.sums + a * tw, r0, r1);
  const T* u = NORM ? call.unit_n + 2 * call.HW : nullptr;
  for (int s = 0; s < call.n_samples; ++s) {
    const Sample& sm = call.samples[s];
    const int dx = sm.dx, dy = sm.dy;
    const T w = (T)sm.w;
    const Cols c = interior(dx, W);
    int u0, u1;
    b_rows(r0, r1, dy, H, u0, u1);
    for (int path = 0; path < (NORM ? 2 : 1); ++path) {
      const T* src = path ? call.zn : call.z_plane;
      reflect_exps(call, src, dx, dy, r0, r1, u0, u1, R);
      for (int i = r0; i < r1; ++i) {
        const RowWindows rw = row_windows(call, i);
        if (rw.empty()) continue;
        const int64_t rbr = (int64_t)i - dy;
        const bool refl = rbr >= 0 && rbr < H;
        const int64_t ra = clamp_index((int64_t)i + dy, H), rb = clamp_index(rbr, H);
        const int64_t off = (int64_t)(i - r0) * W;
        ReflectRow<T> q;
        q.zc = src + (int64_t)i * W, q.zA = src + ra * W, q.zB = src + rb * W;
        q.eA1 = R.e1 + (int64_t)(i - u0) * W, q.eA2 = R.e2 + (int64_t)(i - u0) * W;
        q.eB1 = R.e1 + (rb - u0) * W, q.eB2 = R.e2 + (rb - u0) * W;
        q.uA = NORM ? u + ra * W : nullptr, q.uB = NORM ? u + rb * W : nullptr;
        q.occ = R.occ_tile + off;
        q.S = sums_at(call, R, off);
        auto row = [&](auto path1) {
          constexpr bool P1 = decltype(path1)::value;
          for (const Window& win : rw)
            for_columns(c, W, win.cols, [&](auto clamp, int j0, int j1) {
              constexpr bool CL = decltype(clamp)::value;
              if (!CL && refl)  // the twin pixel is inside the image: reflected
                reflected_cols<T, GRAD, P1, OCC, true, false>(j0, j1, dx, W, w, q, R.cAz, R.cBz,
                                                              call.item);
              else
                reflected_cols<T, GRAD, P1, OCC, false, CL>(j0, j1, dx, W, w, q, R.cAz, R.cBz,
                                                            call.item);
            });
        };
        if (path)
          row(Clamped<true>());
        else
          row(Clamped<false>());
        if (GRAD) post(path, sm, i, ra, rb, c, R.cAz, R.cBz);
      }
    }
  }
}

// ---------------------------------------------------------------------------------------------
// Per tile: the occlusion sums and the derivative sums

struct NoPost {
  template <class... A> HDAO_INLINE void operator()(A...) {}
};

template <class T> void occ_row(const Call<T>& call, int i, const Scratch<T>& R) {
  if (call.soft) {
    if (call.normals)
      value_row<T, true, true>(call, i, R);
    else
      value_row<T, true, false>(call, i, R);
  } else {
    if (call.normals)
      value_row<T, false, true>(call, i, R);
    else
      value_row<T, false, false>(call, i, R);
  }
}

// The occlusion sums of rows [r0, r1) into R.occ_tile.
template <class T> void occ_tile(const Call<T>& call, int r0, int r1, const Scratch<T>& R) {
  if (call.soft && call.item.reflect.on) {
    NoPost post;
    if (call.normals)
      reflected_tile<T, true, true, false>(call, r0, r1, R, post);
    else
      reflected_tile<T, false, true, false>(call, r0, r1, R, post);
    return;
  }
  for (int i = r0; i < r1; ++i) {
    occ_row(call, i, R);
    for (const Window& win : row_windows(call, i))
      memcpy(R.occ_tile + (int64_t)(i - r0) * call.W + win.cols.lo, R.occ + win.cols.lo,
             sizeof(T) * (size_t)(win.cols.hi - win.cols.lo));
  }
}

// The derivative sums of rows [r0, r1) into the tile sums, and (OCC) the value into
// occ_tile: reflected when the temperature allows, else row by row (`grad_row`).
template <class T, bool NORM, bool OCC, class Post>
void grad_tile(const Call<T>& call, int r0, int r1, const Scratch<T>& R, Post& post) {
  if (call.item.reflect.on) {
    reflected_tile<T, NORM, OCC, true>(call, r0, r1, R, post);
    return;
  }
  if (OCC) occ_tile(call, r0, r1, R);
  for (int i = r0; i < r1; ++i)
    grad_row<T, NORM>(call, i, sums_at(call, R, (int64_t)(i - r0) * call.W), R, post);
}

}  // namespace
}  // namespace HDAO_ISA_NS
}  // namespace hdao
