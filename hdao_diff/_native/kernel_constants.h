// Constants of the kernel's maths, per compute type, in one place (hdao_kernel_constants()
// returns them, so tests compare them with hdao_diff/_kernel.py's definitions).
#pragma once

namespace hdao {

template <class T> struct Constants;

template <> struct Constants<double> {
  // _kernel.cutoff: valley terms below cut (tiny ** (1 / 3) as Python computes it) are
  // dropped; lim = -log(cut) bounds the exponentials' arguments (tests/test_native.py checks
  // both against the definition).
  static constexpr double cut = 2.8126442852362986e-103, lim = 236.13213951075468;
  // The sigmoids' exp argument bound, and the reflected passes' bound on theirs (2 / T must
  // stay below reflect_arg - lim - reflect_margin, so that a clamped sample's reflection is
  // dropped, or rounds 1 + e to 1, exactly as the direct test does).
  static constexpr double sigmoid_arg = 700.0, reflect_arg = 700.0, reflect_margin = 5.0;
  // K = e^45: the reflected B exponentials are capped at c K, where 1 / (1 + 1/K) rounds to 1.
  static constexpr double reflect_cap = 3.4934271057485095e19;
  // The value planes' stand-in for a sky texel: so far in front that every pair with a sky
  // sample is dropped.
  static constexpr double sky = -1e300;
};

template <> struct Constants<float> {
  static constexpr double cut = 2.273736754432324e-13, lim = 29.112181583517703;
  static constexpr float sigmoid_arg = 80.0f, reflect_arg = 86.0f, reflect_margin = 5.0f;
  static constexpr float reflect_cap = 65659968.0f;  // K = e^18
  static constexpr float sky = -1e30f;
};

}  // namespace hdao
