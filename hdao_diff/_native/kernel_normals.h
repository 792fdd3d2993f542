// Normals: the value planes (sky as the sentinel), unit normals, the normal-offset plane, the
// tangent of a unit normal and the normal rejection gate. Part of one ISA's copy of the kernel.
#pragma once
#include "kernel_call.h"

namespace hdao {
namespace HDAO_ISA_NS {
namespace {

// inv = 1 / sqrt(max(|n|^2, 1e-30)) and whether the max passes the gradient (|n|^2 >= 1e-30).
template <class T> HDAO_INLINE T inv_len(T x, T y, T z, bool& pass) {
  const T sq = (x * x + y * y) + z * z;
  pass = sq >= T(1e-30);
  return T(1) / sqrt_(max_(sq, T(1e-30)));
}

// The value planes of rows [r0, r1): z_plane = z with sky replaced by the sentinel and, with
// normals, zn = zf + nhat_z * normal_scale (the sentinel on sky) and (if `unit`) nhat itself.
template <class T> void value_planes(Call<T>& call, int r0, int r1, bool unit) {
  const int64_t HW = call.HW, W = call.W;
  const Item<T>& item = call.item;
  for (int64_t j = (int64_t)r0 * W; j < (int64_t)r1 * W; ++j)
    call.z_plane[j] = finite(item.z[j]) ? item.z[j] : Constants<T>::sky;
  if (!call.normals) return;
  for (int i = r0; i < r1; ++i) {
    const int64_t o = (int64_t)i * W;
    if (unit) {
      for (int64_t j = o; j < o + W; ++j) {
        const T x = item.n[j], y = item.n[HW + j], z = item.n[2 * HW + j];
        const T sq = (x * x + y * y) + z * z;
        const T l = sqrt_(max_(sq, T(1e-30)));
        call.unit_n[j] = x / l, call.unit_n[HW + j] = y / l, call.unit_n[2 * HW + j] = z / l;
      }
    }
    for (int64_t j = o; j < o + W; ++j) {
      const T zz = item.z[j];
      call.zn[j] = finite(zz) ? zz + call.unit_n[2 * HW + j] * item.ns : Constants<T>::sky;
    }
  }
}

// The tangent of the unit normal at texel p for the raw normal tangent (dx, dy, dz).
template <class T>
HDAO_INLINE void unit_tangent(const Call<T>& call, int64_t p, T dx, T dy, T dz, T* o) {
  const Item<T>& item = call.item;
  const int64_t HW = call.HW;
  bool pass;
  const T inv = inv_len(item.n[p], item.n[HW + p], item.n[2 * HW + p], pass);
  const T ux = call.unit_n[p], uy = call.unit_n[HW + p], uz = call.unit_n[2 * HW + p];
  const T d = pass ? (ux * dx + uy * dy) + uz * dz : T(0);
  o[0] = (dx - ux * d) * inv, o[1] = (dy - uy * d) * inv, o[2] = (dz - uz * d) * inv;
}

// The normal rejection gate at one pixel and its partial derivatives (see _kernel.normal_gate).
template <class T> struct Gate {
  T G;
  T dG_ddot[4];
  T dG_daa, dG_diang;
  int64_t pa[4], pb[4];
};

template <class T> HDAO_INLINE Gate<T> gate_at(const Call<T>& call, int i, int j) {
  const int64_t HW = call.HW, W = call.W;
  const Item<T>& item = call.item;
  const int32_t* np = call.c->normal_pairs;
  Gate<T> g;
  T dot[4], rej[4], sa[4], m[4];
  T s = T(0);
  for (int t = 0; t < 4; ++t) {
    const int ox = np[2 * t], oy = np[2 * t + 1];
    const int64_t pa = (int64_t)clamp_index(i + oy, call.H) * W + clamp_index(j + ox, call.W);
    const int64_t pb =
        (int64_t)clamp_index(i - oy - 1, call.H) * W + clamp_index(j - ox - 1, call.W);
    g.pa[t] = pa, g.pb[t] = pb;
    const T d = (call.unit_n[pa] * call.unit_n[pb] + call.unit_n[HW + pa] * call.unit_n[HW + pb]) +
                call.unit_n[2 * HW + pa] * call.unit_n[2 * HW + pb];
    dot[t] = d;
    m[t] = T(1) - abs_(d) / T(4);
    if (call.soft) {
      sa[t] = sigmoid((d - item.aa) * item.ts.iang);
      rej[t] = T(1) - sa[t];
    } else {
      rej[t] = (d > item.aa) ? T(0) : T(1);
    }
    s = s + rej[t] * m[t];
  }
  const T f = T(0.5) + s / T(4);
  T dG_ds;
  g.dG_daa = g.dG_diang = T(0);
  if (call.soft) {
    const T gc = (T)call.c->gate_centre;
    const T sg = sigmoid((s - gc) / (gc * item.temp));
    g.G = sg * f;
    dG_ds = (sg * (T(1) - sg)) / (gc * item.temp) * f + sg / T(4);
    for (int t = 0; t < 4; ++t) {
      const T ds = sa[t] * (T(1) - sa[t]);
      g.dG_ddot[t] = dG_ds * (-ds * item.ts.iang * m[t] - rej[t] * sign_(dot[t]) / T(4));
      g.dG_daa += dG_ds * (ds * item.ts.iang * m[t]);
      g.dG_diang += dG_ds * (-ds * (dot[t] - item.aa) * m[t]);
    }
  } else {
    g.G = s > T(0) ? f : T(0);
    dG_ds = s > T(0) ? T(0.25) : T(0);
    for (int t = 0; t < 4; ++t) g.dG_ddot[t] = dG_ds * (-rej[t] * sign_(dot[t]) / T(4));
  }
  return g;
}

}  // namespace
}  // namespace HDAO_ISA_NS
}  // namespace hdao
