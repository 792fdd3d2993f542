// One ISA's copy of the kernel: its table of modes (hdao_internal.h), and the exp it exports.
#include "kernel_math.h"
#include "kernel_modes.h"

#define HDAO_STR2(x) #x
#define HDAO_STR(x) HDAO_STR2(x)

namespace hdao {
namespace HDAO_ISA_NS {

template <class T> void exp_array(const T* x, T* y, int64_t n) {
  const T* __restrict xs = x;
  T* __restrict ys = y;
  for (int64_t i = 0; i < n; ++i) ys[i] = vexp(xs[i]);
}

extern const Kernels table = {
    HDAO_STR(HDAO_ISA_NS),
    {&forward<float>, &jvp<float>, &vjp<float>, &exp_array<float>},
    {&forward<double>, &jvp<double>, &vjp<double>, &exp_array<double>},
};

}  // namespace HDAO_ISA_NS
}  // namespace hdao
