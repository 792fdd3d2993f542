// The forward: per tile the occlusion sums (kernel_sums.h), then per pixel the gate and the
// AO; optionally the residual the VJP reuses (occlusion sum and gate per pixel).
#include "kernel_modes.h"
#include "kernel_sums.h"

namespace hdao {
namespace HDAO_ISA_NS {
namespace {

template <class T> void forward_task(void* ctx, int64_t t, int slot) {
  Call<T>& call = *(Call<T>*)ctx;
  const Scratch<T> R = scratch_of(call, slot);
  const TileRows tr = tile_rows(call, t);
  occ_tile(call, tr.r0, tr.r1, R);
  for (int i = tr.r0; i < tr.r1; ++i) {
    const int64_t o = (int64_t)i * call.W;
    const T* occr = R.occ_tile + (int64_t)(i - tr.r0) * call.W;
    for (const Window& win : row_windows(call, i))
      for (int j = win.cols.lo; j < win.cols.hi; ++j) {
        const int64_t out = win.out + j;
        T occ = occr[j];
        const T G = call.normals ? gate_at(call, i, j).G : T(1);
        if (call.res) call.res[out] = occ, call.res[call.n_out + out] = G;
        if (call.normals) occ = occ * G;
        const T x = occ * call.item.scale;
        const T ao = T(1) - clamp_(x, T(0), T(1));
        call.ao[out] = keep_at(call, o + j) ? ao : T(1);
      }
  }
}

template <class T> void prep_task(void* ctx, int64_t t, int) {
  Call<T>& call = *(Call<T>*)ctx;
  const TileRows tr = tile_rows(call, t);
  value_planes(call, tr.r0, tr.r1, call.unit_normals);
}

}  // namespace

template <class T> int32_t forward(HDAO_FORWARD_ARGS(T)) {
  Call<T> call;
  Setup su;
  if (!setup(call, su, c, n_threads, c->has_normals ? 5 : 1, 1, forward_tile(c))) return kNoMemory;
  call.z_plane = (T*)su.planes;
  call.unit_n = call.normals ? call.z_plane + call.HW : nullptr;
  call.zn = call.normals ? call.z_plane + 4 * call.HW : nullptr;
  for (int64_t b = 0; b < batch; ++b) {
    const int32_t st = set_item(call, b, s, z, n, m, p);
    if (st) return st;
    call.ao = ao + b * call.n_out;
    call.res = res ? res + b * 2 * call.n_out : nullptr;
    call.unit_normals = b == 0 || s.normals != 0;  // unit normals shared across the batch
    parallel_for(call.n_threads, call.n_tiles, prep_task<T>, &call);
    parallel_for(call.n_threads, call.n_tiles, forward_task<T>, &call);
  }
  return kOk;
}

template int32_t forward<float>(HDAO_FORWARD_ARGS(float));
template int32_t forward<double>(HDAO_FORWARD_ARGS(double));

}  // namespace HDAO_ISA_NS
}  // namespace hdao
