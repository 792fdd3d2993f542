// The C interface of hdao_native.h: argument checks, error messages and status codes, the
// thread count and the choice of the per-ISA kernel copy (run-time CPU detection; HDAO_ISA may
// force one the CPU runs).
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include <string>

#include "hdao_internal.h"
#include "kernel_constants.h"

namespace {

thread_local std::string g_error;

int32_t fail(int32_t status, const std::string& msg) {
  g_error = msg;
  return status;
}

// ---------------------------------------------------------------------------------------------
// The kernel copy: the best the CPU runs, or the one HDAO_ISA names.

const char* const kIsaNames[] = {"baseline", "avx2", "avx512"};

int best_isa() {
  int best = 0;
#if defined(__x86_64__) && defined(HDAO_HAVE_X86_COPIES)
  __builtin_cpu_init();
  if (__builtin_cpu_supports("avx2") && __builtin_cpu_supports("fma")) best = 1;
  if (best == 1 && __builtin_cpu_supports("avx512f") && __builtin_cpu_supports("avx512dq") &&
      __builtin_cpu_supports("avx512vl") && __builtin_cpu_supports("avx512bw"))
    best = 2;
#endif
  return best;
}

struct Choice {
  const hdao::Kernels* kernels = nullptr;  // null when HDAO_ISA is invalid
  std::string error;
};

Choice pick() {
  Choice c;
  const int best = best_isa();
  int isa = best;
  const char* want = getenv("HDAO_ISA");
  if (want && *want) {
    isa = -1;
    for (int i = 0; i < 3; ++i)
      if (!strcmp(want, kIsaNames[i])) isa = i;
    std::string runs = "baseline";
    for (int i = 1; i <= best; ++i) runs += std::string(", ") + kIsaNames[i];
    if (isa < 0) {
      c.error = std::string("HDAO_ISA: expected one of baseline, avx2, avx512 (this CPU runs ") +
                runs + "), got '" + want + "'";
      return c;
    }
    if (isa > best) {
      c.error = std::string("HDAO_ISA: this CPU cannot run '") + want + "' (it runs " + runs + ")";
      return c;
    }
  }
#if defined(HDAO_HAVE_X86_COPIES)
  if (isa == 2) c.kernels = &hdao::avx512::table;
  if (isa == 1) c.kernels = &hdao::avx2::table;
#endif
  if (!c.kernels) c.kernels = &hdao::baseline::table;
  return c;
}

const Choice& choice() {
  static const Choice c = pick();
  return c;
}

const hdao::Kernels& kernels() { return *choice().kernels; }

// HDAO_OK when HDAO_ISA and HDAO_NUM_THREADS are valid (the thread count only when it is used).
int32_t check_environment(bool threads_used) {
  if (!choice().kernels) return fail(HDAO_ERR_ENVIRONMENT, choice().error);
  const char* why = nullptr;
  if (threads_used && hdao::env_threads(&why) < 0) return fail(HDAO_ERR_ENVIRONMENT, why);
  return HDAO_OK;
}

// ---------------------------------------------------------------------------------------------
// Argument checks

std::string str(int64_t v) { return std::to_string(v); }

// The largest element offset of a call: batch * per-item elements must stay below the bound.
int32_t check_elements(const char* what, int64_t batch, int64_t per_item) {
  if (batch > 0 && per_item > HDAO_MAX_ELEMENTS / batch)
    return fail(HDAO_ERR_SHAPE, std::string(what) + ": " + str(batch) + " items of " +
                                    str(per_item) + " elements exceed the kernel's bound of " +
                                    str(HDAO_MAX_ELEMENTS) + " elements per call");
  return HDAO_OK;
}

// The pixel subset: flat indices in [0, h * w), strictly increasing (so N <= h * w).
int32_t check_pixels(const hdao_config* c) {
  if (!c->has_pixels) return HDAO_OK;
  const int64_t hw = int64_t{c->h} * c->w, n = c->n_pixels;
  if (n < 0 || n > hw)
    return fail(HDAO_ERR_ARGUMENT,
                "pixels: expected 0.." + str(hw) + " indices (at most h * w), got " + str(n));
  if (n > 0 && !c->pixels) return fail(HDAO_ERR_INTERNAL, "pixels: NULL");
  for (int64_t i = 0; i < n; ++i) {
    const int64_t p = c->pixels[i];
    if (p < 0 || p >= hw)
      return fail(HDAO_ERR_ARGUMENT, "pixels: expected flat indices row * w + col in [0, " +
                                         str(hw) + "), got " + str(p) + " at position " + str(i));
    if (i > 0 && p <= c->pixels[i - 1])
      return fail(HDAO_ERR_ARGUMENT,
                  "pixels: expected strictly increasing indices (sorted, "
                  "unique), got " +
                      str(p) + " after " + str(c->pixels[i - 1]) + " at position " + str(i));
  }
  return HDAO_OK;
}

int32_t check(const hdao_config* c, int64_t batch, const hdao_strides& s, const void* z,
              const void* normals, const void* mask, const void* params) {
  if (int32_t e = check_environment(c && c->n_threads <= 0)) return e;
  if (!c) return fail(HDAO_ERR_INTERNAL, "config: NULL");
  if (c->h < 1 || c->w < 1 || c->h > HDAO_MAX_SIDE || c->w > HDAO_MAX_SIDE ||
      int64_t{c->h} * c->w > HDAO_MAX_TEXELS)
    return fail(HDAO_ERR_SHAPE, "image size: expected 1.." + str(HDAO_MAX_SIDE) +
                                    " texels per side and at most " + str(HDAO_MAX_TEXELS) +
                                    " in all, got h=" + str(c->h) + ", w=" + str(c->w));
  if (c->n_gathers < 1 || c->n_gathers > HDAO_MAX_GATHERS)
    return fail(HDAO_ERR_ARGUMENT, "config: expected 1.." + str(HDAO_MAX_GATHERS) +
                                       " gathers, got " + str(c->n_gathers));
  if (!c->offsets || !c->weights || !c->lanes)
    return fail(HDAO_ERR_INTERNAL, "config: offsets, weights or lanes NULL");
  if (c->has_normals && !c->normal_pairs)
    return fail(HDAO_ERR_INTERNAL, "config: normal_pairs NULL with normals");
  for (int t = 0; t < 8; ++t)
    if (c->lanes[t] < -1 || c->lanes[t] > 1 ||
        (c->has_normals && (c->normal_pairs[t] < -64 || c->normal_pairs[t] > 64)))
      return fail(HDAO_ERR_ARGUMENT, "config: lanes must be in -1..1 and normal pairs in -64..64");
  if (!(c->norm > 0) || !(c->norm < 1e300))
    return fail(HDAO_ERR_ARGUMENT, "config: norm must be finite and > 0");
  if (batch < 0) return fail(HDAO_ERR_SHAPE, "batch: expected >= 0, got " + str(batch));
  if (s.z < 0 || s.normals < 0 || s.mask < 0 || s.params < 0)
    return fail(HDAO_ERR_SHAPE, "strides: expected batch strides >= 0");
  if (int32_t e = check_elements("batch", batch, 3 * int64_t{c->h} * c->w)) return e;
  if (!z) return fail(HDAO_ERR_INTERNAL, "z: NULL");
  if (!params) return fail(HDAO_ERR_INTERNAL, "params: NULL");
  if (c->has_normals && !normals)
    return fail(HDAO_ERR_INTERNAL, "normals: NULL although config.has_normals is 1");
  if (c->has_mask && !mask)
    return fail(HDAO_ERR_INTERNAL, "mask: NULL although config.has_mask is 1");
  return check_pixels(c);
}

int threads(const hdao_config* c) {
  const int n = c->n_threads > 0 ? c->n_threads : hdao::default_threads();
  return n < hdao::kMaxThreads ? n : hdao::kMaxThreads;
}

int32_t status(int32_t st) {
  switch (st) {
    case hdao::kOk: return HDAO_OK;
    case hdao::kNoMemory:
      return fail(HDAO_ERR_NO_MEMORY, "out of memory for the kernel's work planes");
    case hdao::kBadReject:
      return fail(HDAO_ERR_PARAMS, "params: reject radius must be finite and > 0");
    case hdao::kBadTemperature:
      return fail(HDAO_ERR_PARAMS,
                  "params: soft mode needs a finite temperature > 0, neither so small that "
                  "1 / (temperature * radius) or its derivative overflows nor so large that sky "
                  "stops dropping "
                  "its pairs (temperature * reject_radius below about 2e297, 1.6e28 in float32)");
    case hdao::kBadParam: return fail(HDAO_ERR_PARAMS, "params: expected finite values");
    default: return fail(HDAO_ERR_INTERNAL, "internal error " + str(st));
  }
}

int32_t check_jvp(const hdao_config* c, int64_t batch, int32_t k, const hdao_strides& ts,
                  const void* t_params, const void* t_ao) {
  if (k < 0 || k > HDAO_MAX_TANGENTS)
    return fail(HDAO_ERR_SHAPE,
                "k: expected 0.." + str(HDAO_MAX_TANGENTS) + " tangents, got " + str(k));
  if (ts.z < 0 || ts.normals < 0 || ts.params < 0)
    return fail(HDAO_ERR_SHAPE, "tangent strides: expected batch strides >= 0");
  if (int32_t e = check_elements("tangents", batch, 3 * int64_t{c->h} * c->w * k)) return e;
  if (k > 0 && !t_params)
    return fail(HDAO_ERR_INTERNAL, "t_params: NULL (pass zeros for no parameter tangent)");
  if (k > 0 && !t_ao) return fail(HDAO_ERR_INTERNAL, "t_ao: NULL");
  return HDAO_OK;
}

int32_t need(const void* p, const char* what) {
  return p ? HDAO_OK : fail(HDAO_ERR_INTERNAL, std::string(what) + ": NULL");
}

// The f32/f64 entry points, written once: each checks its arguments and runs the copy's kernel.
template <class T>
int32_t forward(const hdao_config* c, int64_t batch, hdao_strides s, const T* z, const T* normals,
                const uint8_t* mask, const T* params, T* ao, T* res, bool want_res) {
  if (int32_t e = check(c, batch, s, z, normals, mask, params)) return e;
  if (int32_t e = need(ao, "ao")) return e;
  if (want_res)
    if (int32_t e = need(res, "res")) return e;
  if (batch == 0) return HDAO_OK;
  return status(
      kernels().of<T>().forward(c, threads(c), batch, s, z, normals, mask, params, ao, res));
}

template <class T>
int32_t jvp(const hdao_config* c, int64_t batch, hdao_strides s, const T* z, const T* normals,
            const uint8_t* mask, const T* params, int32_t k, hdao_strides ts, const T* t_z,
            const T* t_normals, const T* t_params, T* ao, T* t_ao) {
  if (int32_t e = check(c, batch, s, z, normals, mask, params)) return e;
  if (int32_t e = check_jvp(c, batch, k, ts, t_params, t_ao)) return e;
  if (batch == 0) return HDAO_OK;
  return status(kernels().of<T>().jvp(c, threads(c), batch, s, z, normals, mask, params, k, ts, t_z,
                                      t_normals, t_params, ao, t_ao));
}

template <class T>
int32_t vjp(const hdao_config* c, int64_t batch, hdao_strides s, const T* z, const T* normals,
            const uint8_t* mask, const T* params, const T* res, const T* g, T* g_z, T* g_normals,
            T* g_params, bool want_res) {
  if (int32_t e = check(c, batch, s, z, normals, mask, params)) return e;
  if (int32_t e = need(g, "g")) return e;
  if (want_res)
    if (int32_t e = need(res, "res")) return e;
  if (batch == 0) return HDAO_OK;
  return status(kernels().of<T>().vjp(c, threads(c), batch, s, z, normals, mask, params, res, g,
                                      g_z, g_normals, g_params));
}

template <class T> int32_t constants(double* out, int32_t n) {
  using K = hdao::Constants<T>;
  const double v[] = {K::cut,
                      K::lim,
                      (double)K::sigmoid_arg,
                      (double)K::reflect_arg,
                      (double)K::reflect_margin,
                      (double)K::reflect_cap,
                      (double)K::sky};
  const int32_t count = (int32_t)(sizeof(v) / sizeof(v[0]));
  for (int32_t i = 0; i < n && i < count; ++i) out[i] = v[i];
  return count;
}

}  // namespace

extern "C" {

const char* hdao_last_error(void) { return g_error.c_str(); }
int32_t hdao_check_environment(void) { return check_environment(true); }
int32_t hdao_default_threads(void) {
  return hdao::env_threads(nullptr) < 0 ? 0 : hdao::default_threads();
}
const char* hdao_isa(void) { return choice().kernels ? choice().kernels->name : ""; }

int32_t hdao_forward_f32(const hdao_config* c, int64_t batch, hdao_strides s, const float* z,
                         const float* normals, const uint8_t* mask, const float* params,
                         float* ao) {
  return forward<float>(c, batch, s, z, normals, mask, params, ao, nullptr, false);
}
int32_t hdao_forward_f64(const hdao_config* c, int64_t batch, hdao_strides s, const double* z,
                         const double* normals, const uint8_t* mask, const double* params,
                         double* ao) {
  return forward<double>(c, batch, s, z, normals, mask, params, ao, nullptr, false);
}
int32_t hdao_forward_res_f32(const hdao_config* c, int64_t batch, hdao_strides s, const float* z,
                             const float* normals, const uint8_t* mask, const float* params,
                             float* ao, float* res) {
  return forward<float>(c, batch, s, z, normals, mask, params, ao, res, true);
}
int32_t hdao_forward_res_f64(const hdao_config* c, int64_t batch, hdao_strides s, const double* z,
                             const double* normals, const uint8_t* mask, const double* params,
                             double* ao, double* res) {
  return forward<double>(c, batch, s, z, normals, mask, params, ao, res, true);
}

int32_t hdao_jvp_f32(const hdao_config* c, int64_t batch, hdao_strides s, const float* z,
                     const float* normals, const uint8_t* mask, const float* params, int32_t k,
                     hdao_strides ts, const float* t_z, const float* t_normals,
                     const float* t_params, float* ao, float* t_ao) {
  return jvp<float>(c, batch, s, z, normals, mask, params, k, ts, t_z, t_normals, t_params, ao,
                    t_ao);
}
int32_t hdao_jvp_f64(const hdao_config* c, int64_t batch, hdao_strides s, const double* z,
                     const double* normals, const uint8_t* mask, const double* params, int32_t k,
                     hdao_strides ts, const double* t_z, const double* t_normals,
                     const double* t_params, double* ao, double* t_ao) {
  return jvp<double>(c, batch, s, z, normals, mask, params, k, ts, t_z, t_normals, t_params, ao,
                     t_ao);
}

int32_t hdao_vjp_f32(const hdao_config* c, int64_t batch, hdao_strides s, const float* z,
                     const float* normals, const uint8_t* mask, const float* params, const float* g,
                     float* g_z, float* g_normals, float* g_params) {
  return vjp<float>(c, batch, s, z, normals, mask, params, nullptr, g, g_z, g_normals, g_params,
                    false);
}
int32_t hdao_vjp_f64(const hdao_config* c, int64_t batch, hdao_strides s, const double* z,
                     const double* normals, const uint8_t* mask, const double* params,
                     const double* g, double* g_z, double* g_normals, double* g_params) {
  return vjp<double>(c, batch, s, z, normals, mask, params, nullptr, g, g_z, g_normals, g_params,
                     false);
}
int32_t hdao_vjp_res_f32(const hdao_config* c, int64_t batch, hdao_strides s, const float* z,
                         const float* normals, const uint8_t* mask, const float* params,
                         const float* res, const float* g, float* g_z, float* g_normals,
                         float* g_params) {
  return vjp<float>(c, batch, s, z, normals, mask, params, res, g, g_z, g_normals, g_params, true);
}
int32_t hdao_vjp_res_f64(const hdao_config* c, int64_t batch, hdao_strides s, const double* z,
                         const double* normals, const uint8_t* mask, const double* params,
                         const double* res, const double* g, double* g_z, double* g_normals,
                         double* g_params) {
  return vjp<double>(c, batch, s, z, normals, mask, params, res, g, g_z, g_normals, g_params, true);
}

int32_t hdao_kernel_constants(int32_t bytes, double* out, int32_t n) {
  if (bytes == 4) return constants<float>(out, n);
  if (bytes == 8) return constants<double>(out, n);
  return 0;
}

void hdao_exp_f32(const float* x, float* y, int64_t n) {
  if (choice().kernels) kernels().f32.exp(x, y, n);
}
void hdao_exp_f64(const double* x, double* y, int64_t n) {
  if (choice().kernels) kernels().f64.exp(x, y, n);
}

}  // extern "C"
