// Internal interface between the C API (api.cc), the thread pool (pool.cc) and the per-ISA
// copies of the kernel (kernel.cc compiled once per instruction set). Not installed, not public.
#pragma once
#include <stddef.h>
#include <stdint.h>

#include "hdao_native.h"

namespace hdao {

// Runs fn(ctx, task, slot) for every task in [0, n_tasks) on at most n_threads threads, the
// caller included; slot in [0, n_threads) names the participating thread (per-thread scratch).
// Returns when every task is done. Each participating thread runs with denormals flushed
// (FTZ/DAZ) and gets its previous floating-point state back afterwards.
using TaskFn = void (*)(void* ctx, int64_t task, int slot);
// Threads that start no thread run on fewer (the caller at least), with the same results.
void parallel_for(int n_threads, int64_t n_tasks, TaskFn fn, void* ctx);
constexpr int kMaxThreads = 4096;
// HDAO_NUM_THREADS: its value, 0 when unset, -1 when invalid (*why: the message, if why).
int env_threads(const char** why);
// HDAO_NUM_THREADS when valid, else the machine's cores (at most kMaxThreads).
int default_threads();

// A call's scratch memory (scratch.cc): like malloc / free (contents undefined), but large
// blocks are kept for the next call of a similar size.
void* scratch_alloc(size_t bytes);
void scratch_free(void* p);

// The kernel copies' status codes (0 ok); api.cc turns them into messages and hdao_status.
enum Status : int32_t {
  kOk = 0,
  kNoMemory = 1,
  kBadReject = 2,       // reject radius not > 0 or not finite
  kBadTemperature = 3,  // soft mode with a temperature not > 0 or not finite
  kBadParam = 4,        // a non-finite parameter
};

// The parameter lists of the three modes for compute type T (hdao_native.h's, after the
// config: n_threads already resolved (>= 1) and batch >= 1).
#define HDAO_FORWARD_ARGS(T)                                                                  \
  const hdao_config *c, int n_threads, int64_t batch, hdao_strides s, const T *z, const T *n, \
      const uint8_t *m, const T *p, T *ao, T *res
#define HDAO_JVP_ARGS(T)                                                                      \
  const hdao_config *c, int n_threads, int64_t batch, hdao_strides s, const T *z, const T *n, \
      const uint8_t *m, const T *p, int32_t K, hdao_strides ts, const T *t_z, const T *t_n,   \
      const T *t_p, T *ao, T *t_ao
#define HDAO_VJP_ARGS(T)                                                                      \
  const hdao_config *c, int n_threads, int64_t batch, hdao_strides s, const T *z, const T *n, \
      const uint8_t *m, const T *p, const T *res, const T *g, T *g_z, T *g_n, T *g_p

// One ISA's copy of the kernel: its modes for one compute type, and for both.
template <class T> struct Modes {
  int32_t (*forward)(HDAO_FORWARD_ARGS(T));
  int32_t (*jvp)(HDAO_JVP_ARGS(T));
  int32_t (*vjp)(HDAO_VJP_ARGS(T));
  void (*exp)(const T*, T*, int64_t);
};
struct Kernels {
  const char* name;
  Modes<float> f32;
  Modes<double> f64;
  template <class T> const Modes<T>& of() const;
};
template <> inline const Modes<float>& Kernels::of<float>() const { return f32; }
template <> inline const Modes<double>& Kernels::of<double>() const { return f64; }

namespace baseline {
extern const Kernels table;
}
namespace avx2 {
extern const Kernels table;
}
namespace avx512 {
extern const Kernels table;
}

}  // namespace hdao
