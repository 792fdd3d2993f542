// The modes of one ISA's copy of the kernel (kernel_forward.cc, kernel_jvp.cc, kernel_vjp.cc),
// each instantiated for float and double; kernel_table.cc lists them in the copy's table.
#pragma once
#include <stdint.h>

#include "hdao_internal.h"

#ifndef HDAO_ISA_NS
#error "HDAO_ISA_NS must name the instruction set this copy is compiled for"
#endif

namespace hdao {
namespace HDAO_ISA_NS {

// ao (B, H, W); res (B, 2, H, W) or null.
template <class T> int32_t forward(HDAO_FORWARD_ARGS(T));
// ao (B, H, W) or null, t_ao (B, K, H, W).
template <class T> int32_t jvp(HDAO_JVP_ARGS(T));
// g_z (B, H, W), g_n (B, 3, H, W), g_p (B, NPARAM), each or null; res: the forward's residual
// or null.
template <class T> int32_t vjp(HDAO_VJP_ARGS(T));
// The kernel's exp over n values.
template <class T> void exp_array(const T* x, T* y, int64_t n);

}  // namespace HDAO_ISA_NS
}  // namespace hdao
