// The JVP: the forward and K tangents in one pass. Per tile the occlusion and derivative sums
// (kernel_sums.h) with, per sample, the sample texels' tangent terms (`JvpPost`); then per
// pixel the chain through the gate and the AO. Spatial tangents run in chunks of kMaxChunk.
#include "kernel_modes.h"
#include "kernel_sums.h"

namespace hdao {
namespace HDAO_ISA_NS {
namespace {

// Per sample, path and row: the tile's tangent sums -= the sample texels' coefficients times
// their tangents (z's on path 0, zn's spatial ones on path 1).
template <class T> struct JvpPost {
  const Call<T>* call;
  const Scratch<T>* R;
  int r0;
  bool tz, tn;  // spatial tangents of z / of zn present
  HDAO_INLINE void operator()(int path, const Sample& sm, int i, int64_t ra, int64_t rb, Cols c,
                              const T* cAp, const T* cBp) {
    const int W = call->W;
    const int64_t HW = call->HW, tw = (int64_t)call->tile * W;
    if (path == 0 ? !tz : !tn) return;
    const T* base = path == 0 ? call->tz : call->t_zn;
    const T* __restrict cA = cAp;
    const T* __restrict cB = cBp;
    for (int q = 0; q < call->n_tangents; ++q) {
      T* __restrict sum = R->tangent_sums + q * tw + (int64_t)(i - r0) * W;
      const T* a = base + q * HW + ra * W;
      const T* b = base + q * HW + rb * W;
      for (const Window& win : row_windows(*call, i))
        for_columns(c, W, win.cols, [&](auto clamp, int j0, int j1) {
          constexpr bool CL = decltype(clamp)::value;
          if (path == 0) {
            // a sky sample's coefficient is 0 and its tangent is not used (it may be anything)
#pragma GCC ivdep
            for (int j = j0; j < j1; ++j) {
              const T ta = a[column<CL>(j, sm.dx, W)], tb = b[column<CL>(j, -sm.dx, W)];
              sum[j] -= (cA[j] != T(0) ? cA[j] * ta : T(0)) + (cB[j] != T(0) ? cB[j] * tb : T(0));
            }
          } else {
#pragma GCC ivdep
            for (int j = j0; j < j1; ++j)
              sum[j] -= cA[j] * a[column<CL>(j, sm.dx, W)] + cB[j] * b[column<CL>(j, -sm.dx, W)];
          }
        });
    }
  }
};

// Spatial tangents of zn: (fin ? t_z : 0) + d(nhat_z) * normal_scale, per tangent.
template <class T> void jvp_prep_task(void* ctx, int64_t t, int) {
  Call<T>& call = *(Call<T>*)ctx;
  const TileRows tr = tile_rows(call, t);
  value_planes(call, tr.r0, tr.r1, true);
  if (!call.t_zn) return;
  const int64_t HW = call.HW;
  for (int q = 0; q < call.n_tangents; ++q)
    for (int64_t p = (int64_t)tr.r0 * call.W; p < (int64_t)tr.r1 * call.W; ++p) {
      T dz = T(0);
      if (call.tz && finite(call.item.z[p])) dz = call.tz[q * HW + p];
      T du[3] = {T(0), T(0), T(0)};
      if (call.tn) {
        const T* tn = call.tn + q * 3 * HW;
        unit_tangent(call, p, tn[p], tn[HW + p], tn[2 * HW + p], du);
      }
      call.t_zn[q * HW + p] = dz + du[2] * call.item.ns;
    }
}

// dG plus the gate's tangent through its four normal dot products at one pixel, for the raw
// normal tangent tn.
template <class T>
HDAO_INLINE T add_gate_tangent(const Call<T>& call, const Gate<T>& g, const T* tn, T dG) {
  const int64_t HW = call.HW;
  const T* u = call.unit_n;
  for (int e = 0; e < 4; ++e) {
    const int64_t a = g.pa[e], b = g.pb[e];
    T ta[3], tb[3];
    unit_tangent(call, a, tn[a], tn[HW + a], tn[2 * HW + a], ta);
    unit_tangent(call, b, tn[b], tn[HW + b], tn[2 * HW + b], tb);
    const T dd = (ta[0] * u[b] + ta[1] * u[HW + b]) + ta[2] * u[2 * HW + b] +
                 ((u[a] * tb[0] + u[HW + a] * tb[1]) + u[2 * HW + a] * tb[2]);
    dG += g.dG_ddot[e] * dd;
  }
  return dG;
}

template <class T> void jvp_task(void* ctx, int64_t t, int slot) {
  Call<T>& call = *(Call<T>*)ctx;
  const Scratch<T> R = scratch_of(call, slot);
  const Item<T>& item = call.item;
  const int W = call.W;
  const int64_t HW = call.HW;
  const TileRows tr = tile_rows(call, t);
  const int64_t tw = (int64_t)call.tile * W;
  // The value with the same bits as the forward, and the derivative sums.
  if (call.soft) {
    JvpPost<T> post{&call, &R, tr.r0, call.tz != nullptr, call.t_zn != nullptr};
    if (call.tz || call.t_zn)
      for (int q = 0; q < call.n_tangents; ++q)
        zero_tile(call, R.tangent_sums + q * tw, tr.r0, tr.r1);
    if (call.normals)
      grad_tile<T, true, true>(call, tr.r0, tr.r1, R, post);
    else
      grad_tile<T, false, true>(call, tr.r0, tr.r1, R, post);
  } else {
    occ_tile(call, tr.r0, tr.r1, R);
  }
  const Sums<T> S = sums_at(call, R, 0);
  for (int i = tr.r0; i < tr.r1; ++i) {
    const int64_t o = (int64_t)i * W, ot = (int64_t)(i - tr.r0) * W;
    for (const Window& win : row_windows(call, i)) {
      for (int j = win.cols.lo; j < win.cols.hi; ++j) {
        const int64_t p = o + j, pt = ot + j, out = win.out + j;
        const T occ = R.occ_tile[pt];
        Gate<T> g;
        T occt = occ;
        if (call.normals) {
          g = gate_at(call, i, j);
          occt = occ * g.G;
        }
        const T x = occt * item.scale;
        const bool keep = keep_at(call, p);
        if (call.ao && call.write_ao) call.ao[out] = keep ? T(1) - clamp_(x, T(0), T(1)) : T(1);
        const bool pass = keep && x >= T(0) && x <= T(1);
        for (int q = 0; q < call.n_tangents; ++q) {
          const T* tp = call.tp + q * HDAO_NPARAM;
          T docc = T(0);
          const T dns = tp[HDAO_NORMAL_SCALE];
          if (call.soft) {
            const T da = tp[HDAO_ACCEPT], dr = tp[HDAO_REJECT];
            docc = (call.tz || call.t_zn) ? R.tangent_sums[q * tw + pt] : T(0);
            if (call.tz && keep) docc += S.c[pt] * call.tz[q * HW + p];
            docc += (-item.valley.ia * S.a[pt]) * da + (item.valley.ir * S.r[pt]) * dr +
                    S.ia[pt] * item.ts.d_ia(da, dr) + S.ir[pt] * item.ts.d_ir(dr);
            if (call.normals) {
              T dznc = call.unit_n[2 * HW + p] * dns;
              if (call.t_zn) dznc += call.t_zn[q * HW + p];
              docc += S.cn[pt] * dznc - S.nz[pt] * dns;
            }
          }
          T docct = docc;
          if (call.normals) {
            const T daa = tp[HDAO_ACCEPT_ANGLE];
            T dG = g.dG_daa * daa + g.dG_diang * item.ts.d_iang(daa);
            if (call.tn) dG = add_gate_tangent(call, g, call.tn + q * 3 * HW, dG);
            docct = docc * g.G + occ * dG;
          }
          const T dx = docct * item.scale + occt * (tp[HDAO_INTENSITY] / (T)call.c->norm);
          call.tao[(int64_t)q * call.n_out + out] = pass ? -dx : T(0);
        }
      }
    }
  }
}

// Spatial tangents per pass: bounds the memory of their planes and tile sums. Parameter-only
// tangents need neither and all run in one pass.
constexpr int kMaxChunk = 4;

}  // namespace

template <class T> int32_t jvp(HDAO_JVP_ARGS(T)) {
  Call<T> call;
  Setup su;
  const bool normals = c->has_normals != 0;
  const bool spatial = normals && (t_z || t_n);  // zn has spatial tangents
  const bool sums = t_z || spatial;              // the per-pixel sample-tangent sums
  const int chunk = sums ? kMaxChunk : max_(K, 1);
  const int n_chunk = (int)min_<int64_t>(K, chunk);
  const int64_t planes = 1 + (normals ? 4 + (spatial ? n_chunk : 0) : 0);
  if (!setup(call, su, c, n_threads, planes, sums ? n_chunk : 1, forward_tile(c))) return kNoMemory;
  call.z_plane = (T*)su.planes;
  call.unit_n = normals ? call.z_plane + call.HW : nullptr;
  call.zn = normals ? call.z_plane + 4 * call.HW : nullptr;
  T* t_zn = spatial ? call.z_plane + 5 * call.HW : nullptr;
  for (int64_t b = 0; b < batch; ++b) {
    const int32_t st = set_item(call, b, s, z, n, m, p);
    if (st) return st;
    call.ao = ao ? ao + b * call.n_out : nullptr;
    for (int q0 = 0; q0 < (K > 0 ? K : 1); q0 += chunk) {
      call.n_tangents = (int)max_<int64_t>(min_<int64_t>(K - q0, chunk), 0);
      call.tz = t_z ? t_z + b * ts.z + (int64_t)q0 * call.HW : nullptr;
      call.tn = (t_n && normals) ? t_n + b * ts.normals + (int64_t)q0 * 3 * call.HW : nullptr;
      call.tp = t_p + b * ts.params + (int64_t)q0 * HDAO_NPARAM;
      call.tao = t_ao + (b * K + q0) * call.n_out;
      call.t_zn = t_zn;
      call.write_ao = q0 == 0;  // ao written once
      parallel_for(call.n_threads, call.n_tiles, jvp_prep_task<T>, &call);
      parallel_for(call.n_threads, call.n_tiles, jvp_task<T>, &call);
      if (K == 0) break;
    }
  }
  return kOk;
}

template int32_t jvp<float>(HDAO_JVP_ARGS(float));
template int32_t jvp<double>(HDAO_JVP_ARGS(double));

}  // namespace HDAO_ISA_NS
}  // namespace hdao
