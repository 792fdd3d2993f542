// The C interface of hdao_native.h: argument checks, error messages, the thread count and the
// choice of the per-ISA kernel copy (run-time CPU detection; HDAO_ISA may force a lower one).
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include <string>

#include "hdao_internal.h"

namespace {

thread_local std::string g_error;

int32_t fail(const std::string& msg) {
  g_error = msg;
  return 1;
}

int rank(const char* name) {
  if (!strcmp(name, "avx512")) return 2;
  if (!strcmp(name, "avx2")) return 1;
  return 0;
}

const hdao::Kernels* pick() {
  int best = 0;
#if defined(__x86_64__) && defined(HDAO_HAVE_X86_COPIES)
  __builtin_cpu_init();
  if (__builtin_cpu_supports("avx2") && __builtin_cpu_supports("fma")) best = 1;
  if (best == 1 && __builtin_cpu_supports("avx512f") && __builtin_cpu_supports("avx512dq") &&
      __builtin_cpu_supports("avx512vl") && __builtin_cpu_supports("avx512bw"))
    best = 2;
#endif
  if (const char* s = getenv("HDAO_ISA")) {
    const int want = rank(s);
    if (want < best) best = want;
  }
#if defined(HDAO_HAVE_X86_COPIES)
  if (best == 2) return &hdao::avx512::table;
  if (best == 1) return &hdao::avx2::table;
#endif
  return &hdao::baseline::table;
}

const hdao::Kernels& kernels() {
  static const hdao::Kernels* k = pick();
  return *k;
}

int32_t check(const hdao_config* c, int64_t batch, const hdao_strides& s, const void* z,
              const void* normals, const void* mask, const void* params) {
  if (!c) return fail("config: NULL");
  if (c->h < 1 || c->w < 1)
    return fail("config: expected an image of at least 1x1 texels, got h=" +
                std::to_string(c->h) + ", w=" + std::to_string(c->w));
  if (c->n_gathers < 1 || !c->offsets || !c->weights || !c->lanes)
    return fail("config: expected at least one gather with offsets, weights and lanes");
  if (c->has_normals && !c->normal_pairs) return fail("config: normal_pairs NULL with normals");
  if (!(c->norm > 0)) return fail("config: norm must be > 0");
  if (batch < 0) return fail("batch: expected >= 0, got " + std::to_string(batch));
  if (s.z < 0 || s.normals < 0 || s.mask < 0 || s.params < 0)
    return fail("strides: expected batch strides >= 0");
  if (!z) return fail("z: NULL");
  if (!params) return fail("params: NULL");
  if (c->has_normals && !normals) return fail("normals: NULL although config.has_normals is 1");
  if (c->has_mask && !mask) return fail("mask: NULL although config.has_mask is 1");
  return 0;
}

int threads(const hdao_config* c) {
  return c->n_threads > 0 ? c->n_threads : hdao::default_threads();
}

int32_t status(int32_t st) {
  switch (st) {
    case hdao::kOk: return 0;
    case hdao::kNoMemory: return fail("out of memory for the kernel's work planes");
    case hdao::kBadReject: return fail("params: reject radius must be finite and > 0");
    case hdao::kBadTemperature:
      return fail("params: soft mode needs a finite temperature > 0");
    case hdao::kBadParam: return fail("params: expected finite values");
    default: return fail("internal error " + std::to_string(st));
  }
}

}  // namespace

extern "C" {

const char* hdao_last_error(void) { return g_error.c_str(); }
int32_t hdao_default_threads(void) { return hdao::default_threads(); }
const char* hdao_isa(void) { return kernels().name; }

int32_t hdao_forward_f32(const hdao_config* c, int64_t batch, hdao_strides s, const float* z,
                         const float* normals, const uint8_t* mask, const float* params,
                         float* ao) {
  if (int32_t e = check(c, batch, s, z, normals, mask, params)) return e;
  if (!ao) return fail("ao: NULL");
  return status(
      kernels().forward_f32(c, threads(c), batch, s, z, normals, mask, params, ao, nullptr));
}

int32_t hdao_forward_f64(const hdao_config* c, int64_t batch, hdao_strides s, const double* z,
                         const double* normals, const uint8_t* mask, const double* params,
                         double* ao) {
  if (int32_t e = check(c, batch, s, z, normals, mask, params)) return e;
  if (!ao) return fail("ao: NULL");
  return status(
      kernels().forward_f64(c, threads(c), batch, s, z, normals, mask, params, ao, nullptr));
}

static int32_t check_jvp(int32_t k, const hdao_strides& ts, const void* t_params,
                         const void* t_ao) {
  if (k < 0) return fail("k: expected >= 0 tangents, got " + std::to_string(k));
  if (ts.z < 0 || ts.normals < 0 || ts.params < 0)
    return fail("tangent strides: expected batch strides >= 0");
  if (k > 0 && !t_params) return fail("t_params: NULL (pass zeros for no parameter tangent)");
  if (k > 0 && !t_ao) return fail("t_ao: NULL");
  return 0;
}

int32_t hdao_jvp_f32(const hdao_config* c, int64_t batch, hdao_strides s, const float* z,
                     const float* normals, const uint8_t* mask, const float* params, int32_t k,
                     hdao_strides ts, const float* t_z, const float* t_normals,
                     const float* t_params, float* ao, float* t_ao) {
  if (int32_t e = check(c, batch, s, z, normals, mask, params)) return e;
  if (int32_t e = check_jvp(k, ts, t_params, t_ao)) return e;
  return status(kernels().jvp_f32(c, threads(c), batch, s, z, normals, mask, params, k, ts, t_z,
                                  t_normals, t_params, ao, t_ao));
}

int32_t hdao_jvp_f64(const hdao_config* c, int64_t batch, hdao_strides s, const double* z,
                     const double* normals, const uint8_t* mask, const double* params,
                     int32_t k, hdao_strides ts, const double* t_z, const double* t_normals,
                     const double* t_params, double* ao, double* t_ao) {
  if (int32_t e = check(c, batch, s, z, normals, mask, params)) return e;
  if (int32_t e = check_jvp(k, ts, t_params, t_ao)) return e;
  return status(kernels().jvp_f64(c, threads(c), batch, s, z, normals, mask, params, k, ts, t_z,
                                  t_normals, t_params, ao, t_ao));
}

int32_t hdao_vjp_f32(const hdao_config* c, int64_t batch, hdao_strides s, const float* z,
                     const float* normals, const uint8_t* mask, const float* params,
                     const float* g, float* g_z, float* g_normals, float* g_params) {
  if (int32_t e = check(c, batch, s, z, normals, mask, params)) return e;
  if (!g) return fail("g: NULL");
  return status(kernels().vjp_f32(c, threads(c), batch, s, z, normals, mask, params, nullptr, g,
                                  g_z, g_normals, g_params));
}

int32_t hdao_vjp_f64(const hdao_config* c, int64_t batch, hdao_strides s, const double* z,
                     const double* normals, const uint8_t* mask, const double* params,
                     const double* g, double* g_z, double* g_normals, double* g_params) {
  if (int32_t e = check(c, batch, s, z, normals, mask, params)) return e;
  if (!g) return fail("g: NULL");
  return status(kernels().vjp_f64(c, threads(c), batch, s, z, normals, mask, params, nullptr, g,
                                  g_z, g_normals, g_params));
}

int32_t hdao_forward_res_f32(const hdao_config* c, int64_t batch, hdao_strides s,
                             const float* z, const float* normals, const uint8_t* mask,
                             const float* params, float* ao, float* res) {
  if (int32_t e = check(c, batch, s, z, normals, mask, params)) return e;
  if (!ao || !res) return fail("ao, res: NULL");
  return status(kernels().forward_f32(c, threads(c), batch, s, z, normals, mask, params, ao, res));
}

int32_t hdao_forward_res_f64(const hdao_config* c, int64_t batch, hdao_strides s,
                             const double* z, const double* normals, const uint8_t* mask,
                             const double* params, double* ao, double* res) {
  if (int32_t e = check(c, batch, s, z, normals, mask, params)) return e;
  if (!ao || !res) return fail("ao, res: NULL");
  return status(kernels().forward_f64(c, threads(c), batch, s, z, normals, mask, params, ao, res));
}

int32_t hdao_vjp_res_f32(const hdao_config* c, int64_t batch, hdao_strides s, const float* z,
                         const float* normals, const uint8_t* mask, const float* params,
                         const float* res, const float* g, float* g_z, float* g_normals,
                         float* g_params) {
  if (int32_t e = check(c, batch, s, z, normals, mask, params)) return e;
  if (!g || !res) return fail("g, res: NULL");
  return status(kernels().vjp_f32(c, threads(c), batch, s, z, normals, mask, params, res, g, g_z,
                                  g_normals, g_params));
}

int32_t hdao_vjp_res_f64(const hdao_config* c, int64_t batch, hdao_strides s, const double* z,
                         const double* normals, const uint8_t* mask, const double* params,
                         const double* res, const double* g, double* g_z, double* g_normals,
                         double* g_params) {
  if (int32_t e = check(c, batch, s, z, normals, mask, params)) return e;
  if (!g || !res) return fail("g, res: NULL");
  return status(kernels().vjp_f64(c, threads(c), batch, s, z, normals, mask, params, res, g, g_z,
                                  g_normals, g_params));
}

void hdao_exp_f32(const float* x, float* y, int64_t n) { kernels().exp_f32(x, y, n); }
void hdao_exp_f64(const double* x, double* y, int64_t n) { kernels().exp_f64(x, y, n); }

}  // extern "C"
