// The forward: per tile the occlusion sums (kernel_sums.h), then per pixel the gate and the
// AO; optionally the residual the VJP reuses (occlusion sum and gate per pixel).
#include "kernel_modes.h"
#include "kernel_sums.h"

namespace hdao {
namespace HDAO_ISA_NS {
namespace {

template <class T> void forward_task(void* ctx, int64_t t, int slot) {
  Call<T>& k = *(Call<T>*)ctx;
  const Scratch<T> R = scratch_of(k, slot);
  const TileRows tr = tile_rows(k, t);
  occ_tile(k, tr.r0, tr.r1, R);
  for (int i = tr.r0; i < tr.r1; ++i) {
    const int64_t o = (int64_t)i * k.W;
    const T* occr = R.occ_tile + (int64_t)(i - tr.r0) * k.W;
    for (const Window& win : row_windows(k, i))
      for (int j = win.cols.lo; j < win.cols.hi; ++j) {
        const int64_t out = win.out + j;
        T occ = occr[j];
        const T G = k.normals ? gate_at(k, i, j).G : T(1);
        if (k.res) k.res[out] = occ, k.res[k.n_out + out] = G;
        if (k.normals) occ = occ * G;
        const T x = occ * k.item.scale;
        const T ao = T(1) - clamp_(x, T(0), T(1));
        k.ao[out] = keep_at(k, o + j) ? ao : T(1);
      }
  }
}

template <class T> void prep_task(void* ctx, int64_t t, int) {
  Call<T>& k = *(Call<T>*)ctx;
  const TileRows tr = tile_rows(k, t);
  value_planes(k, tr.r0, tr.r1, k.unit_normals);
}

}  // namespace

template <class T> int32_t forward(HDAO_FORWARD_ARGS(T)) {
  Call<T> k;
  Setup su;
  if (!setup(k, su, c, n_threads, c->has_normals ? 5 : 1, 1, forward_tile(c))) return kNoMemory;
  k.z_plane = (T*)su.planes;
  k.unit_n = k.normals ? k.z_plane + k.HW : nullptr;
  k.zn = k.normals ? k.z_plane + 4 * k.HW : nullptr;
  for (int64_t b = 0; b < batch; ++b) {
    const int32_t st = set_item(k, b, s, z, n, m, p);
    if (st) return st;
    k.ao = ao + b * k.n_out;
    k.res = res ? res + b * 2 * k.n_out : nullptr;
    k.unit_normals = b == 0 || s.normals != 0;  // unit normals shared across the batch
    parallel_for(k.n_threads, k.n_tiles, prep_task<T>, &k);
    parallel_for(k.n_threads, k.n_tiles, forward_task<T>, &k);
  }
  return kOk;
}

template int32_t forward<float>(HDAO_FORWARD_ARGS(float));
template int32_t forward<double>(HDAO_FORWARD_ARGS(double));

}  // namespace HDAO_ISA_NS
}  // namespace hdao
