// The VJP, recomputing per pixel (or reusing the forward's residual): pass 1 the forward and
// d loss / d occlusion sum; pass 2 the derivative sums (kernel_sums.h), scattered to the sample
// texels (`VjpPost`) in two phases of tiles (even, then odd: `vjp_tile`), so every output gets
// its terms in one fixed order at any thread count; pass 3 the chain to z and the raw normals.
// The parameters' gradients are summed per tile in double, then over the tiles in order.
#include "kernel_modes.h"
#include "kernel_sums.h"

namespace hdao {
namespace HDAO_ISA_NS {
namespace {

template <class T> void zero_task(void* ctx, int64_t t, int) {
  Call<T>& k = *(Call<T>*)ctx;
  const TileRows tr = tile_rows(k, t);
  const int64_t p0 = (int64_t)tr.r0 * k.W, p1 = (int64_t)tr.r1 * k.W;
  if (k.gz) memset(k.gz + p0, 0, sizeof(T) * (p1 - p0));
  if (k.g_zn) memset(k.g_zn + p0, 0, sizeof(T) * (p1 - p0));
  if (k.g_unit_n)
    for (int c = 0; c < 3; ++c) memset(k.g_unit_n + c * k.HW + p0, 0, sizeof(T) * (p1 - p0));
  value_planes(k, tr.r0, tr.r1, k.unit_normals);
}

// Pass 1: the forward per pixel, then d loss / d occlusion sum and d loss / d gate.
template <class T> void vjp_fwd_task(void* ctx, int64_t t, int slot) {
  Call<T>& k = *(Call<T>*)ctx;
  const Scratch<T> R = scratch_of(k, slot);
  const Item<T>& item = k.item;
  const TileRows tr = tile_rows(k, t);
  double g_inten = 0.0;
  if (!k.res_in) occ_tile(k, tr.r0, tr.r1, R);
  for (int i = tr.r0; i < tr.r1; ++i) {
    const int64_t o = (int64_t)i * k.W;
    const T* occr = R.occ_tile + (int64_t)(i - tr.r0) * k.W;
    for (const Window& win : row_windows(k, i))
      for (int j = win.cols.lo; j < win.cols.hi; ++j) {
        const int64_t p = o + j, out = win.out + j;
        const T occ = k.res_in ? k.res_in[out] : occr[j];
        const T G = k.normals ? (k.res_in ? k.res_in[k.n_out + out] : gate_at(k, i, j).G) : T(1);
        const T occt = k.normals ? occ * G : occ;
        const T x = occt * item.scale;
        const bool pass = keep_at(k, p) && x >= T(0) && x <= T(1);
        const T gx = pass ? -k.g[out] : T(0);
        const T go = gx * item.scale;
        g_inten += (double)(gx * occt);
        k.g_occ[p] = k.normals ? go * G : go;
        if (k.normals) k.g_gate[p] = go * occ;
      }
  }
  k.parts[t * kParts + P_I] = g_inten;
}

// Per sample, path and row: the sample texels' coefficients times g_occ, scattered into the
// gradient of z (path 0) or of zn (path 1). Clamped columns in order (several land on one
// texel); the interior vectorised (distinct texels).
template <class T> struct VjpPost {
  const Call<T>* k;
  HDAO_INLINE void operator()(int path, const Sample& sm, int i, int64_t ra, int64_t rb, Cols c,
                              const T* cAp, const T* cBp) {
    const int W = k->W;
    T* g = path == 0 ? k->gz : (k->normals ? k->g_zn : nullptr);
    if (!g) return;
    const T* __restrict cp = k->g_occ + (int64_t)i * W;
    auto scatter = [&](T* row, const T* coef, int dx) {
      T* __restrict out = row;
      const T* __restrict cf = coef;
      for (const Window& win : row_windows(*k, i))
        for_columns(c, W, win.cols, [&](auto clamp, int j0, int j1) {
          if (decltype(clamp)::value) {
            for (int j = j0; j < j1; ++j) out[column<true>(j, dx, W)] -= cp[j] * cf[j];
          } else {
#pragma GCC ivdep
            for (int j = j0; j < j1; ++j) out[j + dx] -= cp[j] * cf[j];
          }
        });
    };
    scatter(g + ra * W, cAp, sm.dx);
    scatter(g + rb * W, cBp, -sm.dx);
  }
};

// Pass 2: derivative coefficients times g_occ, scattered to the sample texels; parameters
// summed per tile; the gate's backward. Tiles of one parity at a time when scattering.
template <class T> void vjp_bwd_task(void* ctx, int64_t tt, int slot) {
  Call<T>& k = *(Call<T>*)ctx;
  const int64_t t = k.parity < 0 ? tt : 2 * tt + k.parity;
  if (t >= k.n_tiles) return;
  const Scratch<T> R = scratch_of(k, slot);
  const int W = k.W;
  const int64_t HW = k.HW;
  const TileRows tr = tile_rows(k, t);
  double acc[kParts] = {0, 0, 0, 0, 0, 0, 0, 0};
  if (k.soft) {
    VjpPost<T> post{&k};
    if (k.normals)
      grad_tile<T, true, false>(k, tr.r0, tr.r1, R, post);
    else
      grad_tile<T, false, false>(k, tr.r0, tr.r1, R, post);
    const Sums<T> S = sums_at(k, R, 0);
    for (int i = tr.r0; i < tr.r1; ++i) {
      const int64_t o = (int64_t)i * W, ot = (int64_t)(i - tr.r0) * W;
      for (const Window& win : row_windows(k, i))
        for (int j = win.cols.lo; j < win.cols.hi; ++j) {
          const int64_t pt = ot + j;
          const T cp = k.g_occ[o + j];
          if (k.gz) k.gz[o + j] += cp * S.c[pt];
          acc[P_A] += (double)(cp * S.a[pt]);
          acc[P_R] += (double)(cp * S.r[pt]);
          acc[P_IA] += (double)(cp * S.ia[pt]);
          acc[P_IR] += (double)(cp * S.ir[pt]);
          if (k.normals) {
            if (k.g_zn) k.g_zn[o + j] += cp * S.cn[pt];
            acc[P_NS] += (double)(cp * (S.cn[pt] * k.unit_n[2 * HW + o + j] - S.nz[pt]));
          }
        }
    }
  }
  if (k.normals) {
    for (int i = tr.r0; i < tr.r1; ++i) {
      const int64_t o = (int64_t)i * W;
      for (const Window& win : row_windows(k, i))
        for (int j = win.cols.lo; j < win.cols.hi; ++j) {
          const T gg = k.g_gate[o + j];
          if (gg == T(0)) continue;  // no term: autodiff adds exact zeros here
          const Gate<T> g = gate_at(k, i, j);
          acc[P_AA] += (double)(gg * g.dG_daa);
          acc[P_IANG] += (double)(gg * g.dG_diang);
          if (!k.g_unit_n) continue;
          for (int e = 0; e < 4; ++e) {
            const T gd = gg * g.dG_ddot[e];
            const int64_t a = g.pa[e], b = g.pb[e];
            for (int cc = 0; cc < 3; ++cc) {
              const T na = k.unit_n[cc * HW + a], nb = k.unit_n[cc * HW + b];
              k.g_unit_n[cc * HW + a] += gd * nb;
              k.g_unit_n[cc * HW + b] += gd * na;
            }
          }
        }
    }
  }
  for (int q = 0; q < kParts; ++q)
    if (q != P_I) k.parts[t * kParts + q] = acc[q];
}

// Pass 3: gradients of zf and zn to z; of nhat to the raw normals.
template <class T> void vjp_fin_task(void* ctx, int64_t t, int) {
  Call<T>& k = *(Call<T>*)ctx;
  const int64_t HW = k.HW;
  const TileRows tr = tile_rows(k, t);
  const Item<T>& item = k.item;
  for (int64_t p = (int64_t)tr.r0 * k.W; p < (int64_t)tr.r1 * k.W; ++p) {
    const T gzn = k.g_zn ? k.g_zn[p] : T(0);
    if (k.gz) k.gz[p] = finite(item.z[p]) ? k.gz[p] + gzn : T(0);
    if (k.gn) {
      const T gx = k.g_unit_n[p], gy = k.g_unit_n[HW + p];
      const T gzz = k.g_unit_n[2 * HW + p] + gzn * item.ns;
      bool pass;
      const T inv = inv_len(item.n[p], item.n[HW + p], item.n[2 * HW + p], pass);
      const T ux = k.unit_n[p], uy = k.unit_n[HW + p], uz = k.unit_n[2 * HW + p];
      const T d = pass ? (ux * gx + uy * gy) + uz * gzz : T(0);
      k.gn[p] = (gx - ux * d) * inv;
      k.gn[HW + p] = (gy - uy * d) * inv;
      k.gn[2 * HW + p] = (gzz - uz * d) * inv;
    }
  }
}

// The parameters' gradients of one item from the per-tile partial sums, in tile order.
template <class T> void parameter_grads(Call<T>& k, T* gp) {
  double sum[kParts] = {0, 0, 0, 0, 0, 0, 0, 0};
  for (int64_t t = 0; t < k.n_tiles; ++t)
    for (int q = 0; q < kParts; ++q) sum[q] += k.parts[t * kParts + q];
  const TemperatureScales<T>& ts = k.item.ts;
  gp[HDAO_ACCEPT] = (T)ts.g_accept(sum[P_A], sum[P_IA]);
  gp[HDAO_REJECT] = (T)ts.g_reject(sum[P_R], sum[P_IA], sum[P_IR]);
  gp[HDAO_INTENSITY] = (T)(sum[P_I] / k.c->norm);
  gp[HDAO_NORMAL_SCALE] = (T)sum[P_NS];
  gp[HDAO_ACCEPT_ANGLE] = (T)ts.g_angle(sum[P_AA], sum[P_IANG]);
  gp[HDAO_TEMPERATURE] = T(0);
  memset(k.parts, 0, sizeof(double) * kParts * k.n_tiles);
}

}  // namespace

template <class T> int32_t vjp(HDAO_VJP_ARGS(T)) {
  Call<T> k;
  Setup su;
  const bool normals = c->has_normals != 0;
  const bool need_n = normals && g_n;
  const bool scatter = g_z || need_n;
  // planes: g_occ, z_plane; with normals unit_n (3), zn, g_gate, g_zn (when scattering),
  // g_unit_n (3, need_n)
  const int64_t planes = 2 + (normals ? 5 + (scatter ? 1 : 0) + (need_n ? 3 : 0) : 0);
  if (!setup(k, su, c, n_threads, planes, 1, vjp_tile(c))) return kNoMemory;
  T* pl = (T*)su.planes;
  k.g_occ = pl, pl += k.HW;
  k.z_plane = pl, pl += k.HW;
  if (normals) {
    k.unit_n = pl, pl += 3 * k.HW;
    k.zn = pl, pl += k.HW;
    k.g_gate = pl, pl += k.HW;
    if (scatter) k.g_zn = pl, pl += k.HW;
    if (need_n) k.g_unit_n = pl, pl += 3 * k.HW;
  }
  for (int64_t b = 0; b < batch; ++b) {
    const int32_t st = set_item(k, b, s, z, n, m, p);
    if (st) return st;
    k.g = g + b * k.n_out;
    k.res_in = res ? res + b * 2 * k.n_out : nullptr;
    k.gz = g_z ? g_z + b * k.HW : nullptr;
    k.gn = need_n ? g_n + b * 3 * k.HW : nullptr;
    k.unit_normals = b == 0 || s.normals != 0;
    parallel_for(k.n_threads, k.n_tiles, zero_task<T>, &k);
    parallel_for(k.n_threads, k.n_tiles, vjp_fwd_task<T>, &k);
    if (k.soft || normals) {
      if (scatter) {
        for (int parity = 0; parity < 2; ++parity) {
          k.parity = parity;
          parallel_for(k.n_threads, (k.n_tiles + 1 - parity) / 2, vjp_bwd_task<T>, &k);
        }
      } else {
        k.parity = -1;
        parallel_for(k.n_threads, k.n_tiles, vjp_bwd_task<T>, &k);
      }
    }
    if (scatter) parallel_for(k.n_threads, k.n_tiles, vjp_fin_task<T>, &k);
    if (g_n && !normals) memset(g_n + b * 3 * k.HW, 0, sizeof(T) * 3 * k.HW);
    if (g_p) parameter_grads(k, g_p + b * HDAO_NPARAM);
  }
  return kOk;
}

template int32_t vjp<float>(HDAO_VJP_ARGS(float));
template int32_t vjp<double>(HDAO_VJP_ARGS(double));

}  // namespace HDAO_ISA_NS
}  // namespace hdao
