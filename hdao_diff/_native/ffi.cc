// XLA FFI handlers over the native kernel (hdao_native.h): what the JAX primitives lower to.
//
// Thin by design: each handler reads shapes, infers per operand whether it carries a leading
// batch dim (rank one above its unbatched rank: batch stride, else 0 = shared), fills the
// kernel's config from the call's attributes and calls the C function. The recipe (offsets,
// weights) and the parameters (temperature included) are operands, so a new kernel scale or
// temperature reuses the compiled executable.
//
// Operands of every handler, in order:
//   z (B?, H, W), normals (B?, 3, H, W) or (0,), mask (B?, H, W) bool or (0,),
//   params (B?, HDAO_NPARAM), offsets (G, 2) int32, weights (G, 4) of z's dtype, pixels (N,)
//   int32 flat output-pixel indices or (0,).
// jvp adds t_z (B?, K, H, W), t_normals (B?, K, 3, H, W), t_params (B?, K, HDAO_NPARAM), each
// (0,) when that input's tangent is zero; vjp adds the cotangent g (B?, H, W).
// Attributes: norm, accept_floor, angle_floor, gate_centre (f64); soft, has_normals, has_mask,
// has_pixels (i32); lanes, normal_pairs (i32 arrays of 8); vjp: need_z, need_normals,
// need_params (i32). With has_pixels, every per-pixel array (H, W) of the results and of the
// cotangent is (N,) instead: the kernel evaluates those pixels only (hdao_native.h).
//
// Parameters the kernel rejects (reject <= 0, a non-finite value, T <= 0 when soft) give NaN
// outputs for the batch items concerned instead of failing the executable: a user's bad input
// is reported by the JAX front-end's checks (eqx.error_if), while solvers (optimistix) evaluate
// linearised functions at placeholder states, all zeros, whose results they discard, and a
// batched solve must not lose every item to one item's step.
#include <algorithm>
#include <cstdint>
#include <cstring>
#include <limits>
#include <string>
#include <vector>

#include "hdao_native.h"
#include "xla/ffi/api/ffi.h"

namespace ffi = xla::ffi;

namespace {

struct Call {
  hdao_config c{};
  hdao_strides s{};
  int64_t batch = 1;
  int64_t plane = 0;            // elements of one per-pixel plane: H * W, or N at pixels
  std::vector<double> weights;  // the kernel takes float64 weights whatever the image dtype
  std::vector<int64_t> pixels;  // the kernel takes int64 indices (JAX's default ints are 32-bit)
};

// The rank of a per-pixel plane of the results: 1 (N,) with has_pixels, else 2 (H, W).
ffi::Error PlaneRank(const ffi::Dictionary& attrs, size_t* rank) {
  auto has_pixels = attrs.get<int32_t>("has_pixels");
  if (has_pixels.has_error()) return has_pixels.error();
  *rank = *has_pixels ? 1 : 2;
  return ffi::Error::Success();
}

template <typename T> ffi::ErrorOr<T> Get(const ffi::Dictionary& attrs, const char* name) {
  return attrs.get<T>(name);
}

// The batch stride of an operand: `elems` when it has one dim more than its unbatched rank.
ffi::Error Stride(const char* name, ffi::AnyBuffer::Dimensions dims, size_t rank, int64_t batch,
                  int64_t elems, int64_t* stride) {
  if (dims.size() == rank) {
    *stride = 0;
    return ffi::Error::Success();
  }
  if (dims.size() == rank + 1 && dims[0] == batch) {
    *stride = elems;
    return ffi::Error::Success();
  }
  return ffi::Error::InvalidArgument(std::string("hdao ffi: ") + name +
                                     " has an unexpected rank or batch size");
}

// Shapes, strides and config of one call; `out` is the first result (B?, [K,] H, W).
template <ffi::DataType T>
ffi::Error Setup(ffi::Buffer<T> z, ffi::Buffer<T> normals, ffi::AnyBuffer mask,
                 ffi::Buffer<T> params, ffi::Buffer<ffi::S32> offsets, ffi::Buffer<T> weights,
                 ffi::Buffer<ffi::S32> pixels, const ffi::Dictionary& attrs, int64_t batch,
                 Call* call) {
  auto zd = z.dimensions();
  if (zd.size() < 2) return ffi::Error::InvalidArgument("hdao ffi: z must be (B?, H, W)");
  const int64_t h = zd[zd.size() - 2], w = zd[zd.size() - 1];
  if (h < 1 || w < 1 || h > HDAO_MAX_SIDE || w > HDAO_MAX_SIDE || h * w > HDAO_MAX_TEXELS)
    return ffi::Error::InvalidArgument("hdao ffi: z's image size is outside the kernel's bounds");
  auto od = offsets.dimensions();
  auto wd = weights.dimensions();
  if (od.size() != 2 || od[1] != 2 || wd.size() != 2 || wd[0] != od[0] || wd[1] != 4 ||
      od[0] > HDAO_MAX_GATHERS)
    return ffi::Error::InvalidArgument("hdao ffi: offsets must be (G, 2), weights (G, 4)");
  auto norm = Get<double>(attrs, "norm");
  auto accept_floor = Get<double>(attrs, "accept_floor");
  auto angle_floor = Get<double>(attrs, "angle_floor");
  auto gate_centre = Get<double>(attrs, "gate_centre");
  auto soft = Get<int32_t>(attrs, "soft");
  auto has_normals = Get<int32_t>(attrs, "has_normals");
  auto has_mask = Get<int32_t>(attrs, "has_mask");
  auto lanes = Get<ffi::Span<const int32_t>>(attrs, "lanes");
  auto pairs = Get<ffi::Span<const int32_t>>(attrs, "normal_pairs");
  if (norm.has_error()) return norm.error();
  if (accept_floor.has_error()) return accept_floor.error();
  if (angle_floor.has_error()) return angle_floor.error();
  if (gate_centre.has_error()) return gate_centre.error();
  if (soft.has_error()) return soft.error();
  if (has_normals.has_error()) return has_normals.error();
  if (has_mask.has_error()) return has_mask.error();
  if (lanes.has_error()) return lanes.error();
  if (pairs.has_error()) return pairs.error();
  if (lanes->size() != 8 || pairs->size() != 8)
    return ffi::Error::InvalidArgument("hdao ffi: lanes and normal_pairs must hold 4 (x, y)");

  call->batch = batch;
  call->weights.assign(weights.typed_data(), weights.typed_data() + weights.element_count());
  hdao_config& c = call->c;
  c.h = static_cast<int32_t>(h);
  c.w = static_cast<int32_t>(w);
  c.n_gathers = static_cast<int32_t>(od[0]);
  c.offsets = offsets.typed_data();
  c.weights = call->weights.data();
  c.lanes = lanes->begin();
  c.normal_pairs = pairs->begin();
  c.norm = *norm;
  c.accept_floor = *accept_floor;
  c.angle_floor = *angle_floor;
  c.gate_centre = *gate_centre;
  c.has_normals = *has_normals;
  c.has_mask = *has_mask;
  c.soft = *soft;
  c.n_threads = 0;  // the pool's default (HDAO_NUM_THREADS or the cores)
  auto has_pixels = Get<int32_t>(attrs, "has_pixels");
  if (has_pixels.has_error()) return has_pixels.error();
  call->plane = h * w;
  if (*has_pixels) {
    if (pixels.dimensions().size() != 1)
      return ffi::Error::InvalidArgument("hdao ffi: pixels must be (N,)");
    call->pixels.assign(pixels.typed_data(), pixels.typed_data() + pixels.element_count());
    c.has_pixels = 1;
    c.n_pixels = static_cast<int64_t>(call->pixels.size());
    c.pixels = call->pixels.data();
    call->plane = c.n_pixels;
  }

  const int64_t hw = h * w;
  if (auto e = Stride("z", zd, 2, batch, hw, &call->s.z); e.failure()) return e;
  if (c.has_normals) {
    if (auto e = Stride("normals", normals.dimensions(), 3, batch, 3 * hw, &call->s.normals);
        e.failure())
      return e;
  }
  if (c.has_mask) {
    if (mask.element_type() != ffi::DataType::PRED && mask.element_type() != ffi::DataType::U8)
      return ffi::Error::InvalidArgument("hdao ffi: mask must be bool");
    if (auto e = Stride("mask", mask.dimensions(), 2, batch, hw, &call->s.mask); e.failure())
      return e;
  }
  if (auto e = Stride("params", params.dimensions(), 1, batch, HDAO_NPARAM, &call->s.params);
      e.failure())
    return e;
  auto pd = params.dimensions();
  if (pd[pd.size() - 1] != HDAO_NPARAM)
    return ffi::Error::InvalidArgument("hdao ffi: params must be (B?, HDAO_NPARAM)");
  return ffi::Error::Success();
}

// Batch size of a result (B?, <rank dims>): its leading dim when it has one more.
int64_t BatchOf(ffi::AnyBuffer::Dimensions dims, size_t rank) {
  return dims.size() == rank + 1 ? dims[0] : 1;
}

// The kernel's hdao_status, by value, as an XLA FFI error.
ffi::Error Status(int32_t rc) {
  if (rc == HDAO_OK) return ffi::Error::Success();
  const std::string msg = std::string("hdao native kernel: ") + hdao_last_error();
  switch (rc) {
    case HDAO_ERR_PARAMS:
    case HDAO_ERR_ARGUMENT:
    case HDAO_ERR_SHAPE:
    case HDAO_ERR_ENVIRONMENT: return ffi::Error::InvalidArgument(msg);
    case HDAO_ERR_NO_MEMORY: return ffi::Error(ffi::ErrorCode::kResourceExhausted, msg);
    default: return ffi::Error::Internal(msg);
  }
}

template <typename P> P* Off(P* p, int64_t n) { return p ? p + n : nullptr; }

// run(b0, nb) calls the kernel on items [b0, b0 + nb); outs are (pointer, elements per item).
// On a parameter error, items are run one by one and those the kernel rejects become NaN.
template <typename F, typename Run>
ffi::Error Tolerant(int64_t batch, Run run, std::initializer_list<std::pair<F*, int64_t>> outs) {
  int32_t rc = run(0, batch);
  if (rc != HDAO_ERR_PARAMS) return Status(rc);
  for (int64_t b = 0; b < batch; ++b) {
    rc = run(b, 1);
    if (rc == HDAO_OK) continue;
    if (rc != HDAO_ERR_PARAMS) return Status(rc);
    for (const auto& [p, n] : outs)
      if (p) std::fill(p + b * n, p + (b + 1) * n, std::numeric_limits<F>::quiet_NaN());
  }
  return ffi::Error::Success();
}

template <ffi::DataType T> const ffi::NativeType<T>* Data(ffi::Buffer<T> b, bool present) {
  return present ? b.typed_data() : nullptr;
}

const uint8_t* MaskData(ffi::AnyBuffer m, bool present) {
  return present ? static_cast<const uint8_t*>(m.untyped_data()) : nullptr;
}

// The C entry points by dtype.
template <typename F> struct Kernel;
template <> struct Kernel<float> {
  static constexpr auto forward = hdao_forward_f32;
  static constexpr auto jvp = hdao_jvp_f32;
  static constexpr auto vjp = hdao_vjp_f32;
};
template <> struct Kernel<double> {
  static constexpr auto forward = hdao_forward_f64;
  static constexpr auto jvp = hdao_jvp_f64;
  static constexpr auto vjp = hdao_vjp_f64;
};

template <ffi::DataType T>
ffi::Error Forward(ffi::Buffer<T> z, ffi::Buffer<T> normals, ffi::AnyBuffer mask,
                   ffi::Buffer<T> params, ffi::Buffer<ffi::S32> offsets, ffi::Buffer<T> weights,
                   ffi::Buffer<ffi::S32> pixels, ffi::Result<ffi::Buffer<T>> ao,
                   ffi::Dictionary attrs) {
  using F = ffi::NativeType<T>;
  Call k;
  size_t plane_rank;
  if (auto e = PlaneRank(attrs, &plane_rank); e.failure()) return e;
  const int64_t batch = BatchOf(ao->dimensions(), plane_rank);
  if (auto e = Setup<T>(z, normals, mask, params, offsets, weights, pixels, attrs, batch, &k);
      e.failure())
    return e;
  const int64_t plane = k.plane;
  const F* n = Data(normals, k.c.has_normals);
  const uint8_t* m = MaskData(mask, k.c.has_mask);
  F* out = ao->typed_data();
  auto run = [&](int64_t b0, int64_t nb) {
    return Kernel<F>::forward(&k.c, nb, k.s, z.typed_data() + b0 * k.s.z, Off(n, b0 * k.s.normals),
                              Off(m, b0 * k.s.mask), params.typed_data() + b0 * k.s.params,
                              out + b0 * plane);
  };
  return Tolerant<F>(k.batch, run, {{out, plane}});
}

template <ffi::DataType T>
ffi::Error Jvp(ffi::Buffer<T> z, ffi::Buffer<T> normals, ffi::AnyBuffer mask, ffi::Buffer<T> params,
               ffi::Buffer<ffi::S32> offsets, ffi::Buffer<T> weights, ffi::Buffer<ffi::S32> pixels,
               ffi::Buffer<T> t_z, ffi::Buffer<T> t_normals, ffi::Buffer<T> t_params,
               ffi::Result<ffi::Buffer<T>> t_ao, ffi::Dictionary attrs) {
  using F = ffi::NativeType<T>;
  Call k;
  size_t plane_rank;
  if (auto e = PlaneRank(attrs, &plane_rank); e.failure()) return e;
  auto td = t_ao->dimensions();  // (B?, K, H, W) or (B?, K, N)
  if (td.size() < plane_rank + 1)
    return ffi::Error::InvalidArgument("hdao ffi: t_ao must be (B?, K, H, W) or (B?, K, N)");
  const int64_t batch = BatchOf(td, plane_rank + 1);
  const int64_t kk = td[td.size() - plane_rank - 1];
  if (kk > HDAO_MAX_TANGENTS)
    return ffi::Error::InvalidArgument("hdao ffi: more tangents than the kernel's bound");
  if (auto e = Setup<T>(z, normals, mask, params, offsets, weights, pixels, attrs, batch, &k);
      e.failure())
    return e;
  const int64_t hw = int64_t{k.c.h} * k.c.w;
  hdao_strides ts{};
  const bool has_tz = t_z.element_count() > 0;
  const bool has_tn = k.c.has_normals && t_normals.element_count() > 0;
  const bool has_tp = t_params.element_count() > 0;
  if (has_tz) {
    if (auto e = Stride("t_z", t_z.dimensions(), 3, batch, kk * hw, &ts.z); e.failure()) return e;
  }
  if (has_tn) {
    if (auto e = Stride("t_normals", t_normals.dimensions(), 4, batch, kk * 3 * hw, &ts.normals);
        e.failure())
      return e;
  }
  if (has_tp) {
    if (auto e = Stride("t_params", t_params.dimensions(), 2, batch, kk * HDAO_NPARAM, &ts.params);
        e.failure())
      return e;
  }
  // the kernel reads a parameter tangent always: absent, a zero one shared by the batch
  std::vector<F> zero_tp(has_tp ? 0 : kk * HDAO_NPARAM, F(0));
  const F* n = Data(normals, k.c.has_normals);
  const uint8_t* m = MaskData(mask, k.c.has_mask);
  const F* tz = Data(t_z, has_tz);
  const F* tn = Data(t_normals, has_tn);
  const F* tp = has_tp ? t_params.typed_data() : zero_tp.data();
  F* out = t_ao->typed_data();
  auto run = [&](int64_t b0, int64_t nb) {
    return Kernel<F>::jvp(
        &k.c, nb, k.s, z.typed_data() + b0 * k.s.z, Off(n, b0 * k.s.normals), Off(m, b0 * k.s.mask),
        params.typed_data() + b0 * k.s.params, static_cast<int32_t>(kk), ts, Off(tz, b0 * ts.z),
        Off(tn, b0 * ts.normals), tp + b0 * ts.params, nullptr, out + b0 * kk * k.plane);
  };
  return Tolerant<F>(k.batch, run, {{out, kk * k.plane}});
}

template <ffi::DataType T>
ffi::Error Vjp(ffi::Buffer<T> z, ffi::Buffer<T> normals, ffi::AnyBuffer mask, ffi::Buffer<T> params,
               ffi::Buffer<ffi::S32> offsets, ffi::Buffer<T> weights, ffi::Buffer<ffi::S32> pixels,
               ffi::Buffer<T> g, ffi::Result<ffi::Buffer<T>> g_z,
               ffi::Result<ffi::Buffer<T>> g_normals, ffi::Result<ffi::Buffer<T>> g_params,
               ffi::Dictionary attrs) {
  using F = ffi::NativeType<T>;
  Call k;
  size_t plane_rank;
  if (auto e = PlaneRank(attrs, &plane_rank); e.failure()) return e;
  auto gd = g.dimensions();
  if (gd.size() < plane_rank)
    return ffi::Error::InvalidArgument("hdao ffi: g must be (B?, H, W) or (B?, N)");
  const int64_t batch = BatchOf(gd, plane_rank);
  if (auto e = Setup<T>(z, normals, mask, params, offsets, weights, pixels, attrs, batch, &k);
      e.failure())
    return e;
  auto need_z = Get<int32_t>(attrs, "need_z");
  auto need_n = Get<int32_t>(attrs, "need_normals");
  auto need_p = Get<int32_t>(attrs, "need_params");
  if (need_z.has_error()) return need_z.error();
  if (need_n.has_error()) return need_n.error();
  if (need_p.has_error()) return need_p.error();
  const int64_t hw = int64_t{k.c.h} * k.c.w;
  const F* n = Data(normals, k.c.has_normals);
  const uint8_t* m = MaskData(mask, k.c.has_mask);
  F* gz = *need_z ? g_z->typed_data() : nullptr;
  F* gn = (*need_n && k.c.has_normals) ? g_normals->typed_data() : nullptr;
  F* gp = *need_p ? g_params->typed_data() : nullptr;
  auto run = [&](int64_t b0, int64_t nb) {
    return Kernel<F>::vjp(&k.c, nb, k.s, z.typed_data() + b0 * k.s.z, Off(n, b0 * k.s.normals),
                          Off(m, b0 * k.s.mask), params.typed_data() + b0 * k.s.params,
                          g.typed_data() + b0 * k.plane, Off(gz, b0 * hw), Off(gn, b0 * 3 * hw),
                          Off(gp, b0 * HDAO_NPARAM));
  };
  return Tolerant<F>(k.batch, run, {{gz, hw}, {gn, 3 * hw}, {gp, HDAO_NPARAM}});
}

template <ffi::DataType T> auto Inputs() {
  return ffi::Ffi::Bind()
      .Arg<ffi::Buffer<T>>()                   // z
      .template Arg<ffi::Buffer<T>>()          // normals
      .template Arg<ffi::AnyBuffer>()          // mask
      .template Arg<ffi::Buffer<T>>()          // params
      .template Arg<ffi::Buffer<ffi::S32>>()   // offsets
      .template Arg<ffi::Buffer<T>>()          // weights
      .template Arg<ffi::Buffer<ffi::S32>>();  // pixels
}

}  // namespace

#define HDAO_EXPORT extern "C" __attribute__((visibility("default")))
HDAO_EXPORT XLA_FFI_Error* hdao_ffi_forward_f32(XLA_FFI_CallFrame*);
HDAO_EXPORT XLA_FFI_Error* hdao_ffi_forward_f64(XLA_FFI_CallFrame*);
HDAO_EXPORT XLA_FFI_Error* hdao_ffi_jvp_f32(XLA_FFI_CallFrame*);
HDAO_EXPORT XLA_FFI_Error* hdao_ffi_jvp_f64(XLA_FFI_CallFrame*);
HDAO_EXPORT XLA_FFI_Error* hdao_ffi_vjp_f32(XLA_FFI_CallFrame*);
HDAO_EXPORT XLA_FFI_Error* hdao_ffi_vjp_f64(XLA_FFI_CallFrame*);

#define HDAO_FORWARD(T) Inputs<T>().Ret<ffi::Buffer<T>>().Attrs()
#define HDAO_JVP(T)          \
  Inputs<T>()                \
      .Arg<ffi::Buffer<T>>() \
      .Arg<ffi::Buffer<T>>() \
      .Arg<ffi::Buffer<T>>() \
      .Ret<ffi::Buffer<T>>() \
      .Attrs()
#define HDAO_VJP(T)          \
  Inputs<T>()                \
      .Arg<ffi::Buffer<T>>() \
      .Ret<ffi::Buffer<T>>() \
      .Ret<ffi::Buffer<T>>() \
      .Ret<ffi::Buffer<T>>() \
      .Attrs()

XLA_FFI_DEFINE_HANDLER_SYMBOL(hdao_ffi_forward_f32, Forward<ffi::F32>, HDAO_FORWARD(ffi::F32));
XLA_FFI_DEFINE_HANDLER_SYMBOL(hdao_ffi_forward_f64, Forward<ffi::F64>, HDAO_FORWARD(ffi::F64));
XLA_FFI_DEFINE_HANDLER_SYMBOL(hdao_ffi_jvp_f32, Jvp<ffi::F32>, HDAO_JVP(ffi::F32));
XLA_FFI_DEFINE_HANDLER_SYMBOL(hdao_ffi_jvp_f64, Jvp<ffi::F64>, HDAO_JVP(ffi::F64));
XLA_FFI_DEFINE_HANDLER_SYMBOL(hdao_ffi_vjp_f32, Vjp<ffi::F32>, HDAO_VJP(ffi::F32));
XLA_FFI_DEFINE_HANDLER_SYMBOL(hdao_ffi_vjp_f64, Vjp<ffi::F64>, HDAO_VJP(ffi::F64));
