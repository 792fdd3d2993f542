// The native HDAO kernel's C interface: forward, JVP (k tangents) and VJP of the whole operator
// after depth preparation, over raw pointers. No framework headers; the torch binding calls it
// through ctypes, the JAX binding through XLA FFI handlers compiled into the same library.
//
// Layout: images are row-major (H, W); normals (3, H, W); a batch is a leading dim whose stride
// (in elements) is given per operand, 0 meaning "shared by every batch item" (vmap of some
// operands only, without copies). Outputs are always dense and fully batched.
//
// Pixel subsets: with config.has_pixels, every mode evaluates the output pixels config.pixels
// only (the same N for every batch item; the inputs stay whole, since each pixel reads its
// neighbours). Per-pixel arrays (H, W) of the outputs, of the residual and of the VJP's
// cotangent are then (N,), in the order of `pixels`; the VJP's gradients stay (H, W) and
// (3, H, W). The values have the bits of the whole image's at those pixels, and the VJP's those
// of the whole image's VJP with a zero cotangent elsewhere (up to the sign of a zero). `pixels`
// out of [0, h * w) or not strictly increasing is HDAO_ERR_ARGUMENT.
//
// Parameters per batch item: HDAO_NPARAM values in this order (the Python PARAM_NAMES order,
// then the temperature, ignored in hard mode).
//
// hdao_forward_res / hdao_vjp_res: the forward also saves a residual that the VJP reuses instead
// of recomputing the forward. hdao_exp_f32/_f64: the kernel's exp, for tests and for the
// benchmark's bound. Derivatives follow autodiff of _kernel.py: in hard mode the valley tests
// have none, but intensity and (with normals) the normals through the gate's |dot| terms do.
// Errors: every entry point returns a nonzero hdao_status with hdao_last_error() set, never a
// silent NaN.
#pragma once
#include <stdint.h>

#ifdef __cplusplus
extern "C" {
#endif

enum {
  HDAO_REJECT = 0,
  HDAO_ACCEPT = 1,
  HDAO_INTENSITY = 2,
  HDAO_NORMAL_SCALE = 3,
  HDAO_ACCEPT_ANGLE = 4,
  HDAO_TEMPERATURE = 5,
  HDAO_NPARAM = 6
};

typedef struct {
  int32_t h, w;
  int32_t n_gathers;            // G
  const int32_t* offsets;       // (G, 2): rounded quad top-left (rx, ry) per gather
  const double* weights;        // (G, 4): lane weights, lanes in LANES order
  const int32_t* lanes;         // (4, 2): lane offsets (lx, ly)
  const int32_t* normal_pairs;  // (4, 2): normal-test pair offsets (mirror at -(o + (1, 1)))
  double norm;                  // k * total: 2 * total without normals, 3 * total with
  double accept_floor;          // soft: t_accept = T * max(accept, accept_floor * reject)
  double angle_floor;           // soft: t_angle = T * max(1 - accept_angle, angle_floor)
  double gate_centre;           // soft normal gate centre
  int32_t has_normals;          // 0/1
  int32_t has_mask;             // 0/1
  int32_t soft;                 // 0: hard (exact shader), 1: soft (temperature in params)
  int32_t n_threads;            // <= 0: the pool's default (HDAO_NUM_THREADS or the cores)
  int32_t has_pixels;           // 0: every pixel; 1: the output pixels `pixels` only
  int64_t n_pixels;             // N, with has_pixels
  const int64_t* pixels;        // (N,): flat indices row * w + col, strictly increasing
} hdao_config;

// Batch strides, in elements, of every input operand (0 = shared across the batch).
typedef struct {
  int64_t z, normals, mask, params;
} hdao_strides;

// Every entry point returns an hdao_status (as int32_t): HDAO_OK, or the kind of the error, whose
// message (human text naming the argument) hdao_last_error() returns (thread-local). Bindings
// map the kind to their typed errors by value, never by parsing the message.
typedef enum {
  HDAO_OK = 0,
  HDAO_ERR_PARAMS = 1,       // a batch item's parameter values (reject <= 0, non-finite, T <= 0)
  HDAO_ERR_ARGUMENT = 2,     // a configuration value or option out of its range
  HDAO_ERR_SHAPE = 3,        // an image size, batch size, tangent count or stride out of range
  HDAO_ERR_ENVIRONMENT = 4,  // HDAO_NUM_THREADS or HDAO_ISA holds an invalid value
  HDAO_ERR_NO_MEMORY = 5,    // the kernel's work planes could not be allocated
  HDAO_ERR_INTERNAL = 6,     // a NULL pointer where an array is required, or a bug
} hdao_status;

// Size bounds, so that no index, offset or size in the kernel can overflow: image sides and
// their product, the gathers of a recipe, tangents per call, and batch * texels * channels *
// tangents (the largest element offset a call computes). Gather offsets may be any int32: the
// kernel clamps them to the image, where every farther read lands on the same border texel.
#define HDAO_MAX_SIDE (1 << 24)
#define HDAO_MAX_TEXELS (INT64_C(1) << 34)
#define HDAO_MAX_GATHERS (1 << 16)
#define HDAO_MAX_TANGENTS (1 << 20)
#define HDAO_MAX_ELEMENTS (INT64_C(1) << 60)

const char* hdao_last_error(void);
// Validates HDAO_NUM_THREADS (a positive integer, when set) and HDAO_ISA (one of "baseline",
// "avx2", "avx512" that this CPU runs, when set): HDAO_OK or HDAO_ERR_ENVIRONMENT.
int32_t hdao_check_environment(void);
int32_t hdao_default_threads(void);
// The threads a call with n_threads <= 0 runs on (0 when HDAO_NUM_THREADS is invalid).
// Which SIMD code path runs ("avx512", "avx2" or "baseline"; "" when HDAO_ISA is invalid).
const char* hdao_isa(void);

// ao (B, H, W). normals / mask (uint8, nonzero = HDAO applies) may be NULL when absent.
int32_t hdao_forward_f32(const hdao_config* c, int64_t batch, hdao_strides s, const float* z,
                         const float* normals, const uint8_t* mask, const float* params, float* ao);
int32_t hdao_forward_f64(const hdao_config* c, int64_t batch, hdao_strides s, const double* z,
                         const double* normals, const uint8_t* mask, const double* params,
                         double* ao);

// Forward plus k tangents in one pass. Tangent inputs are (B, K, ...) with their own batch
// strides in ts (0 = shared); a NULL tangent pointer means that input's tangents are zero.
// t_params is (B, K, HDAO_NPARAM) (temperature tangent ignored). Outputs ao (B, H, W) (may be
// NULL) and t_ao (B, K, H, W).
int32_t hdao_jvp_f32(const hdao_config* c, int64_t batch, hdao_strides s, const float* z,
                     const float* normals, const uint8_t* mask, const float* params, int32_t k,
                     hdao_strides ts, const float* t_z, const float* t_normals,
                     const float* t_params, float* ao, float* t_ao);
int32_t hdao_jvp_f64(const hdao_config* c, int64_t batch, hdao_strides s, const double* z,
                     const double* normals, const uint8_t* mask, const double* params, int32_t k,
                     hdao_strides ts, const double* t_z, const double* t_normals,
                     const double* t_params, double* ao, double* t_ao);

// VJP of ao for the cotangent g (B, H, W, dense): g_z (B, H, W), g_normals (B, 3, H, W) and
// g_params (B, HDAO_NPARAM) (temperature entry 0); any output pointer may be NULL (not needed).
// Recomputes per pixel; bit-identical at any thread count.
int32_t hdao_vjp_f32(const hdao_config* c, int64_t batch, hdao_strides s, const float* z,
                     const float* normals, const uint8_t* mask, const float* params, const float* g,
                     float* g_z, float* g_normals, float* g_params);
int32_t hdao_vjp_f64(const hdao_config* c, int64_t batch, hdao_strides s, const double* z,
                     const double* normals, const uint8_t* mask, const double* params,
                     const double* g, double* g_z, double* g_normals, double* g_params);

// The forward, also writing res (B, 2, H, W), dense: per pixel the occlusion sum and the normal
// gate (1 without normals). hdao_vjp_res takes that residual (from the same inputs) and skips
// recomputing the forward; its results have the same bits as hdao_vjp's.
int32_t hdao_forward_res_f32(const hdao_config* c, int64_t batch, hdao_strides s, const float* z,
                             const float* normals, const uint8_t* mask, const float* params,
                             float* ao, float* res);
int32_t hdao_forward_res_f64(const hdao_config* c, int64_t batch, hdao_strides s, const double* z,
                             const double* normals, const uint8_t* mask, const double* params,
                             double* ao, double* res);
int32_t hdao_vjp_res_f32(const hdao_config* c, int64_t batch, hdao_strides s, const float* z,
                         const float* normals, const uint8_t* mask, const float* params,
                         const float* res, const float* g, float* g_z, float* g_normals,
                         float* g_params);
int32_t hdao_vjp_res_f64(const hdao_config* c, int64_t batch, hdao_strides s, const double* z,
                         const double* normals, const uint8_t* mask, const double* params,
                         const double* res, const double* g, double* g_z, double* g_normals,
                         double* g_params);

// The kernel's vectorised exp over n values (single-threaded; arguments within +-80 in float,
// +-700 in double). For tests of its accuracy and the benchmark's bound.
void hdao_exp_f32(const float* x, float* y, int64_t n);
void hdao_exp_f64(const double* x, double* y, int64_t n);

// The kernel's constants for the compute type of `bytes` (4: float, 8: double), in this order:
// cut, lim (= -log cut), sigmoid_arg, reflect_arg, reflect_margin, reflect_cap, sky (see
// kernel_constants.h). Writes at most n; returns how many there are (0 for another size).
int32_t hdao_kernel_constants(int32_t bytes, double* out, int32_t n);

// The scratch memory kept for later calls (large blocks of recent calls), in bytes, and its
// release. Kept blocks are reused by calls of a similar size; their contents never matter.
int64_t hdao_scratch_kept(void);
void hdao_scratch_release(void);

#ifdef __cplusplus
}
#endif
