// Internal interface between the C API (api.cc), the thread pool (pool.cc) and the per-ISA
// copies of the kernel (kernel.cc compiled once per instruction set). Not installed, not public.
#pragma once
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

// The kernel copies' status codes (0 ok); api.cc turns them into messages and hdao_status.
enum Status : int32_t {
  kOk = 0,
  kNoMemory = 1,
  kBadReject = 2,       // reject radius not > 0 or not finite
  kBadTemperature = 3,  // soft mode with a temperature not > 0 or not finite
  kBadParam = 4,        // a non-finite parameter
};

// One ISA's copy of the kernel. n_threads is already resolved (>= 1).
struct Kernels {
  const char* name;
  int32_t (*forward_f32)(const hdao_config*, int, int64_t, hdao_strides, const float*,
                         const float*, const uint8_t*, const float*, float*, float*);
  int32_t (*forward_f64)(const hdao_config*, int, int64_t, hdao_strides, const double*,
                         const double*, const uint8_t*, const double*, double*, double*);
  int32_t (*jvp_f32)(const hdao_config*, int, int64_t, hdao_strides, const float*, const float*,
                     const uint8_t*, const float*, int32_t, hdao_strides, const float*,
                     const float*, const float*, float*, float*);
  int32_t (*jvp_f64)(const hdao_config*, int, int64_t, hdao_strides, const double*,
                     const double*, const uint8_t*, const double*, int32_t, hdao_strides,
                     const double*, const double*, const double*, double*, double*);
  int32_t (*vjp_f32)(const hdao_config*, int, int64_t, hdao_strides, const float*, const float*,
                     const uint8_t*, const float*, const float*, const float*, float*, float*,
                     float*);
  int32_t (*vjp_f64)(const hdao_config*, int, int64_t, hdao_strides, const double*,
                     const double*, const uint8_t*, const double*, const double*,
                     const double*, double*, double*, double*);
  void (*exp_f32)(const float*, float*, int64_t);
  void (*exp_f64)(const double*, double*, int64_t);
};

namespace baseline { extern const Kernels table; }
namespace avx2 { extern const Kernels table; }
namespace avx512 { extern const Kernels table; }

}  // namespace hdao
