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
  Call<T>& call = *(Call<T>*)ctx;
  const TileRows tr = tile_rows(call, t);
  const int64_t p0 = (int64_t)tr.r0 * call.W, p1 = (int64_t)tr.r1 * call.W;
  if (call.gz) memset(call.gz + p0, 0, sizeof(T) * (p1 - p0));
  if (call.g_zn) memset(call.g_zn + p0, 0, sizeof(T) * (p1 - p0));
  if (call.g_unit_n)
    for (int c = 0; c < 3; ++c) memset(call.g_unit_n + c * call.HW + p0, 0, sizeof(T) * (p1 - p0));
  value_planes(call, tr.r0, tr.r1, call.unit_normals);
}

// Pass 1: the forward per pixel, then d loss / d occlusion sum and d loss / d gate.
template <class T> void vjp_fwd_task(void* ctx, int64_t t, int slot) {
  Call<T>& call = *(Call<T>*)ctx;
  const Scratch<T> R = scratch_of(call, slot);
  const Item<T>& item = call.item;
  const TileRows tr = tile_rows(call, t);
  double g_inten = 0.0;
  if (!call.res_in) occ_tile(call, tr.r0, tr.r1, R);
  for (int i = tr.r0; i < tr.r1; ++i) {
    const int64_t o = (int64_t)i * call.W;
    const T* occr = R.occ_tile + (int64_t)(i - tr.r0) * call.W;
    for (const Window& win : row_windows(call, i))
      for (int j = win.cols.lo; j < win.cols.hi; ++j) {
        const int64_t p = o + j, out = win.out + j;
        const T occ = call.res_in ? call.res_in[out] : occr[j];
        const T G = call.normals
                        ? (call.res_in ? call.res_in[call.n_out + out] : gate_at(call, i, j).G)
                        : T(1);
        const T occt = call.normals ? occ * G : occ;
        const T x = occt * item.scale;
        const bool pass = keep_at(call, p) && x >= T(0) && x <= T(1);
        const T gx = pass ? -call.g[out] : T(0);
        const T go = gx * item.scale;
        g_inten += (double)(gx * occt);
        call.g_occ[p] = call.normals ? go * G : go;
        if (call.normals) call.g_gate[p] = go * occ;
      }
  }
  call.parts[t * kParts + P_I] = g_inten;
}

// Per sample, path and row: the sample texels' coefficients times g_occ, scattered into the
// gradient of z (path 0) or of zn (path 1). Clamped columns in order (several land on one
// texel); the interior vectorised (distinct texels).
template <class T> struct VjpPost {
  const Call<T>* call;
  HDAO_INLINE void operator()(int path, const Sample& sm, int i, int64_t ra, int64_t rb, Cols c,
                              const T* cAp, const T* cBp) {
    const int W = call->W;
    T* g = path == 0 ? call->gz : (call->normals ? call->g_zn : nullptr);
    if (!g) return;
    const T* __restrict cp = call->g_occ + (int64_t)i * W;
    auto scatter = [&](T* row, const T* coef, int dx) {
      T* __restrict out = row;
      const T* __restrict cf = coef;
      for (const Window& win : row_windows(*call, i))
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
  Call<T>& call = *(Call<T>*)ctx;
  const int64_t t = call.parity < 0 ? tt : 2 * tt + call.parity;
  if (t >= call.n_tiles) return;
  const Scratch<T> R = scratch_of(call, slot);
  const int W = call.W;
  const int64_t HW = call.HW;
  const TileRows tr = tile_rows(call, t);
  double acc[kParts] = {0, 0, 0, 0, 0, 0, 0, 0};
  if (call.soft) {
    VjpPost<T> post{&call};
    if (call.normals)
      grad_tile<T, true, false>(call, tr.r0, tr.r1, R, post);
    else
      grad_tile<T, false, false>(call, tr.r0, tr.r1, R, post);
    const Sums<T> S = sums_at(call, R, 0);
    for (int i = tr.r0; i < tr.r1; ++i) {
      const int64_t o = (int64_t)i * W, ot = (int64_t)(i - tr.r0) * W;
      for (const Window& win : row_windows(call, i))
        for (int j = win.cols.lo; j < win.cols.hi; ++j) {
          const int64_t pt = ot + j;
          const T cp = call.g_occ[o + j];
          if (call.gz) call.gz[o + j] += cp * S.c[pt];
          acc[P_A] += (double)(cp * S.a[pt]);
          acc[P_R] += (double)(cp * S.r[pt]);
          acc[P_IA] += (double)(cp * S.ia[pt]);
          acc[P_IR] += (double)(cp * S.ir[pt]);
          if (call.normals) {
            if (call.g_zn) call.g_zn[o + j] += cp * S.cn[pt];
            acc[P_NS] += (double)(cp * (S.cn[pt] * call.unit_n[2 * HW + o + j] - S.nz[pt]));
          }
        }
    }
  }
  if (call.normals) {
    for (int i = tr.r0; i < tr.r1; ++i) {
      const int64_t o = (int64_t)i * W;
      for (const Window& win : row_windows(call, i))
        for (int j = win.cols.lo; j < win.cols.hi; ++j) {
          const T gg = call.g_gate[o + j];
          if (gg == T(0)) continue;  // no term: autodiff adds exact zeros here
          const Gate<T> g = gate_at(call, i, j);
          acc[P_AA] += (double)(gg * g.dG_daa);
          acc[P_IANG] += (double)(gg * g.dG_diang);
          if (!call.g_unit_n) continue;
          for (int e = 0; e < 4; ++e) {
            const T gd = gg * g.dG_ddot[e];
            const int64_t a = g.pa[e], b = g.pb[e];
            for (int cc = 0; cc < 3; ++cc) {
              const T na = call.unit_n[cc * HW + a], nb = call.unit_n[cc * HW + b];
              call.g_unit_n[cc * HW + a] += gd * nb;
              call.g_unit_n[cc * HW + b] += gd * na;
            }
          }
        }
    }
  }
  for (int q = 0; q < kParts; ++q)
    if (q != P_I) call.parts[t * kParts + q] = acc[q];
}

// Pass 3: gradients of zf and zn to z; of nhat to the raw normals.
template <class T> void vjp_fin_task(void* ctx, int64_t t, int) {
  Call<T>& call = *(Call<T>*)ctx;
  const int64_t HW = call.HW;
  const TileRows tr = tile_rows(call, t);
  const Item<T>& item = call.item;
  for (int64_t p = (int64_t)tr.r0 * call.W; p < (int64_t)tr.r1 * call.W; ++p) {
    const T gzn = call.g_zn ? call.g_zn[p] : T(0);
    if (call.gz) call.gz[p] = finite(item.z[p]) ? call.gz[p] + gzn : T(0);
    if (call.gn) {
      const T gx = call.g_unit_n[p], gy = call.g_unit_n[HW + p];
      const T gzz = call.g_unit_n[2 * HW + p] + gzn * item.ns;
      bool pass;
      const T inv = inv_len(item.n[p], item.n[HW + p], item.n[2 * HW + p], pass);
      const T ux = call.unit_n[p], uy = call.unit_n[HW + p], uz = call.unit_n[2 * HW + p];
      const T d = pass ? (ux * gx + uy * gy) + uz * gzz : T(0);
      call.gn[p] = (gx - ux * d) * inv;
      call.gn[HW + p] = (gy - uy * d) * inv;
      call.gn[2 * HW + p] = (gzz - uz * d) * inv;
    }
  }
}

// The parameters' gradients of one item from the per-tile partial sums, in tile order.
template <class T> void parameter_grads(Call<T>& call, T* gp) {
  double sum[kParts] = {0, 0, 0, 0, 0, 0, 0, 0};
  for (int64_t t = 0; t < call.n_tiles; ++t)
    for (int q = 0; q < kParts; ++q) sum[q] += call.parts[t * kParts + q];
  const TemperatureScales<T>& ts = call.item.ts;
  gp[HDAO_ACCEPT] = (T)ts.g_accept(sum[P_A], sum[P_IA]);
  gp[HDAO_REJECT] = (T)ts.g_reject(sum[P_R], sum[P_IA], sum[P_IR]);
  gp[HDAO_INTENSITY] = (T)(sum[P_I] / call.c->norm);
  gp[HDAO_NORMAL_SCALE] = (T)sum[P_NS];
  gp[HDAO_ACCEPT_ANGLE] = (T)ts.g_angle(sum[P_AA], sum[P_IANG]);
  gp[HDAO_TEMPERATURE] = T(0);
  memset(call.parts, 0, sizeof(double) * kParts * call.n_tiles);
}

}  // namespace

template <class T> int32_t vjp(HDAO_VJP_ARGS(T)) {
  Call<T> call;
  Setup su;
  const bool normals = c->has_normals != 0;
  const bool need_n = normals && g_n;
  const bool scatter = g_z || need_n;
  // planes: g_occ, z_plane; with normals unit_n (3), zn, g_gate, g_zn (when scattering),
  // g_unit_n (3, need_n)
  const int64_t planes = 2 + (normals ? 5 + (scatter ? 1 : 0) + (need_n ? 3 : 0) : 0);
  if (!setup(call, su, c, n_threads, planes, 1, vjp_tile(c))) return kNoMemory;
  T* pl = (T*)su.planes;
  call.g_occ = pl, pl += call.HW;
  call.z_plane = pl, pl += call.HW;
  if (normals) {
    call.unit_n = pl, pl += 3 * call.HW;
    call.zn = pl, pl += call.HW;
    call.g_gate = pl, pl += call.HW;
    if (scatter) call.g_zn = pl, pl += call.HW;
    if (need_n) call.g_unit_n = pl, pl += 3 * call.HW;
  }
  for (int64_t b = 0; b < batch; ++b) {
    const int32_t st = set_item(call, b, s, z, n, m, p);
    if (st) return st;
    call.g = g + b * call.n_out;
    call.res_in = res ? res + b * 2 * call.n_out : nullptr;
    call.gz = g_z ? g_z + b * call.HW : nullptr;
    call.gn = need_n ? g_n + b * 3 * call.HW : nullptr;
    call.unit_normals = b == 0 || s.normals != 0;
    parallel_for(call.n_threads, call.n_tiles, zero_task<T>, &call);
    parallel_for(call.n_threads, call.n_tiles, vjp_fwd_task<T>, &call);
    if (call.soft || normals) {
      if (scatter) {
        for (int parity = 0; parity < 2; ++parity) {
          call.parity = parity;
          parallel_for(call.n_threads, (call.n_tiles + 1 - parity) / 2, vjp_bwd_task<T>, &call);
        }
      } else {
        call.parity = -1;
        parallel_for(call.n_threads, call.n_tiles, vjp_bwd_task<T>, &call);
      }
    }
    if (scatter) parallel_for(call.n_threads, call.n_tiles, vjp_fin_task<T>, &call);
    if (g_n && !normals) memset(g_n + b * 3 * call.HW, 0, sizeof(T) * 3 * call.HW);
    if (g_p) parameter_grads(call, g_p + b * HDAO_NPARAM);
  }
  return kOk;
}

template int32_t vjp<float>(HDAO_VJP_ARGS(float));
template int32_t vjp<double>(HDAO_VJP_ARGS(double));

}  // namespace HDAO_ISA_NS
}  // namespace hdao
