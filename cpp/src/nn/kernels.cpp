// Compute kernels of the inference engine: naive references and register-blocked fast paths.
//
// The fast paths use GCC/Clang vector extensions (16 floats = one AVX-512 register) and are
// compiled as function clones for x86-64-v4 (AVX-512), x86-64-v3 (AVX2 + FMA) and the baseline;
// the dynamic loader picks the best clone for the CPU (GNU ifunc). The micro-kernels are
// always_inline helpers with internal linkage, so each clone gets its own copy compiled for its
// instruction set and nothing is shared across translation units built with other flags.
#include "keypose/nn/kernels.hpp"

#include <algorithm>
#include <chrono>
#include <vector>
#include <cmath>
#include <cstdlib>
#include <cstring>
#include <stdexcept>

#if defined(__x86_64__) && defined(__linux__) && (defined(__GNUC__) || defined(__clang__))
#define KP_HAVE_CLONES 1  // the linear kernel's per-level functions, picked at run time
#else
#define KP_HAVE_CLONES 0
#endif
// The element-wise kernels as GCC function clones. Clang (14) refuses the 16-float helper
// vectors inside an AVX2 clone ("changes the ABI"), so a clang build runs their baseline code.
#if KP_HAVE_CLONES && !defined(__clang__)
#define KP_CLONES __attribute__((target_clones("arch=x86-64-v4", "arch=x86-64-v3", "default")))
#else
#define KP_CLONES
#endif

#if defined(__GNUC__) || defined(__clang__)
#define KP_INLINE inline __attribute__((always_inline))
#else
#define KP_INLINE inline
#endif

namespace keypose::nn::kernels {

namespace {

// ----------------------------------------------------------------------------------------
// Vector helpers
// ----------------------------------------------------------------------------------------

typedef float vf16 __attribute__((vector_size(64)));
constexpr int kLanes = 16;

KP_INLINE vf16 load16(const float* p) {
  vf16 v;
  std::memcpy(&v, p, sizeof(v));
  return v;
}
KP_INLINE void store16(float* p, vf16 v) { std::memcpy(p, &v, sizeof(v)); }
KP_INLINE vf16 splat(float c) {
  const vf16 zero = {};
  return zero + c;
}

typedef std::int32_t vi16 __attribute__((vector_size(64)));

// exp(x) for float: Cephes' polynomial on [-ln2/2, ln2/2] with a two-part ln2, about 1 ulp for
// x in [-87.3, 88.7] (the input is clamped to that range). Written once as a template over
// float and the 16-lane vector, so the scalar tail computes exactly what the vector body does.
// Rounding to the nearest integer uses the 1.5 * 2^23 trick (no library call).
template <typename V>
KP_INLINE V exp_poly(V x, V n) {
  V r = x - n * 0.693359375f;
  r = r - n * -2.12194440e-4f;
  V p = r * 1.9875691500e-4f + 1.3981999507e-3f;
  p = p * r + 8.3334519073e-3f;
  p = p * r + 4.1665795894e-2f;
  p = p * r + 1.6666665459e-1f;
  p = p * r + 5.0000001201e-1f;
  return p * r * r + r + 1.0f;
}

KP_INLINE float fast_exp(float x) {
  x = x < -87.3f ? -87.3f : (x > 88.7f ? 88.7f : x);
  const float n = (x * 1.44269504088896341f + 12582912.0f) - 12582912.0f;
  const float p = exp_poly(x, n);
  const std::int32_t bits = (static_cast<std::int32_t>(n) + 127) << 23;
  float scale;
  std::memcpy(&scale, &bits, sizeof(scale));
  return p * scale;
}

KP_INLINE vf16 fast_exp(vf16 x) {
  const vf16 lo = splat(-87.3f), hi = splat(88.7f);
  x = x < lo ? lo : (x > hi ? hi : x);
  const vf16 n = (x * 1.44269504088896341f + 12582912.0f) - 12582912.0f;
  const vf16 p = exp_poly(x, n);
  const vi16 bits = (__builtin_convertvector(n, vi16) + 127) << 23;
  vf16 scale;
  std::memcpy(&scale, &bits, sizeof(scale));
  return p * scale;
}

template <typename V>
KP_INLINE V silu_fast(V x) {
  return x / (1.0f + fast_exp(-x));
}

// mish(x) = x tanh(softplus(x)) = x n / (n + 2) with n = e (e + 2), e = exp(x); x itself above 20.
KP_INLINE float mish_fast(float x) {
  const float e = fast_exp(x < 20.0f ? x : 20.0f);
  const float n = e * (e + 2.0f);
  return x > 20.0f ? x : x * n / (n + 2.0f);
}
KP_INLINE vf16 mish_fast(vf16 x) {
  const vf16 cap = splat(20.0f);
  const vf16 e = fast_exp(x < cap ? x : cap);
  const vf16 n = e * (e + 2.0f);
  return x > cap ? x : x * n / (n + 2.0f);
}

// erf(x) by Abramowitz & Stegun 7.1.26 (absolute error below 1.5e-7) with the fast exp; the
// sign is applied last, so one template serves the scalar tail and the vector body.
template <typename V>
KP_INLINE V erf_abs(V a) {
  const V t = 1.0f / (1.0f + 0.3275911f * a);
  V p = t * 1.061405429f - 1.453152027f;
  p = p * t + 1.421413741f;
  p = p * t - 0.284496736f;
  p = p * t + 0.254829592f;
  return 1.0f - p * t * fast_exp(-(a * a));
}
KP_INLINE float gelu_fast(float x) {
  const float z = x * 0.70710678118654752f;
  const float e = erf_abs(z < 0.0f ? -z : z);
  return 0.5f * x * (1.0f + (z < 0.0f ? -e : e));
}
KP_INLINE vf16 gelu_fast(vf16 x) {
  const vf16 z = x * 0.70710678118654752f;
  const vf16 zero = {};
  const vf16 e = erf_abs(z < zero ? -z : z);
  return 0.5f * x * (1.0f + (z < zero ? -e : e));
}

// One activation over a contiguous run: 16-lane body, scalar tail.
KP_INLINE void activate_run(Activation a, float* x, std::int64_t n) {
  const std::int64_t nv = n / kLanes * kLanes;
  switch (a) {
    case Activation::Identity: return;
    case Activation::ReLU:
      for (std::int64_t i = 0; i < n; ++i) x[i] = x[i] > 0.0f ? x[i] : 0.0f;
      return;
    case Activation::SiLU:
      for (std::int64_t i = 0; i < nv; i += kLanes) store16(x + i, silu_fast(load16(x + i)));
      for (std::int64_t i = nv; i < n; ++i) x[i] = silu_fast(x[i]);
      return;
    case Activation::Mish:
      for (std::int64_t i = 0; i < nv; i += kLanes) store16(x + i, mish_fast(load16(x + i)));
      for (std::int64_t i = nv; i < n; ++i) x[i] = mish_fast(x[i]);
      return;
    case Activation::GELU:
      for (std::int64_t i = 0; i < nv; i += kLanes) store16(x + i, gelu_fast(load16(x + i)));
      for (std::int64_t i = nv; i < n; ++i) x[i] = gelu_fast(x[i]);
      return;
  }
}

// ----------------------------------------------------------------------------------------
// Linear: MR rows x (NC * lanes) columns per micro-tile, accumulators in registers. The tile is
// chosen per instruction set so that MR * NC accumulators + NC weight vectors + 1 broadcast fit
// the register file: AVX-512 6 x 4 zmm (28 of 32), AVX2 6 x 2 ymm (15 of 16), SSE2 / NEON 4 x 3
// xmm (15 of 16). A 16-float vector on AVX2 would be two ymm registers and the AVX-512 tile
// would spill (measured: 3 GFLOP/s instead of about 40 on an AVX2-only EPYC).
// ----------------------------------------------------------------------------------------

typedef float vf8 __attribute__((vector_size(32)));
typedef float vf4 __attribute__((vector_size(16)));
template <typename V>
constexpr int lanes_of() { return static_cast<int>(sizeof(V) / sizeof(float)); }
template <typename V>
KP_INLINE V loadv(const float* p) {
  V v;
  std::memcpy(&v, p, sizeof(v));
  return v;
}
template <typename V>
KP_INLINE void storev(float* p, V v) { std::memcpy(p, &v, sizeof(v)); }

// Panel rows the linear kernel asks the cache for ahead of use (measured on the paper-size
// policy, AVX2: 8 % faster per denoising step than leaving it to the hardware prefetcher).
constexpr int kPrefetchRows = 16;

template <typename V, int MR, int NC>
KP_INLINE void micro_tile(const float* x, int ldx, const float* wt, int j0, const float* bias, float* y, int ldy,
                          int K, int ncols, bool accumulate) {
  constexpr int L = lanes_of<V>();
  static_assert(kPanel % L == 0, "a vector must not straddle two weight panels");
  // Vector c of the tile reads columns j0 + c L .. of its panel: one contiguous stream per panel.
  const float* wc[NC];
#pragma GCC unroll 4
  for (int c = 0; c < NC; ++c) {
    const int j = j0 + c * L;
    wc[c] = wt + static_cast<std::ptrdiff_t>(j / kPanel) * K * kPanel + j % kPanel;
  }
  V acc[MR][NC];
#pragma GCC unroll 8
  for (int r = 0; r < MR; ++r) {
#pragma GCC unroll 4
    for (int c = 0; c < NC; ++c) acc[r][c] = loadv<V>(bias + j0 + c * L);
  }
  for (int k = 0; k < K; ++k) {
    V w[NC];
#pragma GCC unroll 4
    for (int c = 0; c < NC; ++c) {
      __builtin_prefetch(wc[c] + static_cast<std::ptrdiff_t>(k + kPrefetchRows) * kPanel);
      w[c] = loadv<V>(wc[c] + static_cast<std::ptrdiff_t>(k) * kPanel);
    }
#pragma GCC unroll 8
    for (int r = 0; r < MR; ++r) {
      const float a = x[static_cast<std::ptrdiff_t>(r) * ldx + k];
#pragma GCC unroll 4
      for (int c = 0; c < NC; ++c) acc[r][c] += w[c] * a;
    }
  }
  if (ncols == NC * L) {
#pragma GCC unroll 8
    for (int r = 0; r < MR; ++r) {
      float* yr = y + static_cast<std::ptrdiff_t>(r) * ldy;
#pragma GCC unroll 4
      for (int c = 0; c < NC; ++c) storev(yr + c * L, accumulate ? acc[r][c] + loadv<V>(yr + c * L) : acc[r][c]);
    }
  } else {
    alignas(64) float tile[NC * L];
    for (int r = 0; r < MR; ++r) {
      float* yr = y + static_cast<std::ptrdiff_t>(r) * ldy;
      for (int c = 0; c < NC; ++c) storev(tile + c * L, acc[r][c]);
      for (int j = 0; j < ncols; ++j) yr[j] = accumulate ? yr[j] + tile[j] : tile[j];
    }
  }
}

template <typename V, int MR, int NCMAX>
KP_INLINE void micro_rows(int nc, const float* x, int ldx, const float* wt, int j0, const float* bias, float* y,
                          int ldy, int K, int ncols, bool accumulate) {
  if constexpr (NCMAX >= 4) {
    if (nc >= 4) return micro_tile<V, MR, 4>(x, ldx, wt, j0, bias, y, ldy, K, ncols, accumulate);
  }
  if constexpr (NCMAX >= 3) {
    if (nc == 3) return micro_tile<V, MR, 3>(x, ldx, wt, j0, bias, y, ldy, K, ncols, accumulate);
  }
  if (nc >= 2) return micro_tile<V, MR, 2>(x, ldx, wt, j0, bias, y, ldy, K, ncols, accumulate);
  micro_tile<V, MR, 1>(x, ldx, wt, j0, bias, y, ldy, K, ncols, accumulate);
}

template <typename V, int MR, int NCMAX>
KP_INLINE void linear_body(const float* x, int ldx, const float* wt, const float* bias, float* y, int ldy, int M, int K,
                           int N, bool accumulate) {
  constexpr int L = lanes_of<V>();
  // Column blocks outermost: one K x (NCMAX * L) block of W stays in cache while every row
  // block uses it, so the weights stream from memory once per call.
  for (int j0 = 0; j0 < N; j0 += NCMAX * L) {
    const int ncols = std::min(NCMAX * L, N - j0);
    const int nc = (ncols + L - 1) / L;
    int i0 = 0;
    for (; i0 + MR <= M; i0 += MR) {
      micro_rows<V, MR, NCMAX>(nc, x + static_cast<std::ptrdiff_t>(i0) * ldx, ldx, wt, j0, bias,
                               y + static_cast<std::ptrdiff_t>(i0) * ldy + j0, ldy, K, ncols, accumulate);
    }
    const float* xp = x + static_cast<std::ptrdiff_t>(i0) * ldx;
    float* yp = y + static_cast<std::ptrdiff_t>(i0) * ldy + j0;
    switch (M - i0) {
      case 0: break;
      case 1: micro_rows<V, 1, NCMAX>(nc, xp, ldx, wt, j0, bias, yp, ldy, K, ncols, accumulate); break;
      case 2: micro_rows<V, 2, NCMAX>(nc, xp, ldx, wt, j0, bias, yp, ldy, K, ncols, accumulate); break;
      case 3: micro_rows<V, 3, NCMAX>(nc, xp, ldx, wt, j0, bias, yp, ldy, K, ncols, accumulate); break;
      case 4: micro_rows<V, 4, NCMAX>(nc, xp, ldx, wt, j0, bias, yp, ldy, K, ncols, accumulate); break;
      default: micro_rows<V, 5, NCMAX>(nc, xp, ldx, wt, j0, bias, yp, ldy, K, ncols, accumulate); break;
    }
  }
}

using LinearFn = void (*)(const float*, int, const float*, const float*, float*, int, int, int, int, bool);

#if KP_HAVE_CLONES
__attribute__((target("arch=x86-64-v4"))) void linear_avx512(const float* x, int ldx, const float* wt,
                                                              const float* bias, float* y, int ldy, int M, int K, int N,
                                                              bool accumulate) {
  linear_body<vf16, 6, 4>(x, ldx, wt, bias, y, ldy, M, K, N, accumulate);
}
__attribute__((target("arch=x86-64-v3"))) void linear_avx2(const float* x, int ldx, const float* wt, const float* bias,
                                                            float* y, int ldy, int M, int K, int N, bool accumulate) {
  linear_body<vf8, 6, 2>(x, ldx, wt, bias, y, ldy, M, K, N, accumulate);
}
#endif
void linear_portable(const float* x, int ldx, const float* wt, const float* bias, float* y, int ldy, int M, int K,
                     int N, bool accumulate) {
  linear_body<vf4, 4, 3>(x, ldx, wt, bias, y, ldy, M, K, N, accumulate);
}

LinearFn linear_for_level(const std::string& level) {
#if KP_HAVE_CLONES
  if (level == "avx512") return linear_avx512;
  if (level == "avx2") return linear_avx2;
#endif
  return linear_portable;
}

LinearFn select_linear() { return linear_for_level(simd_level()); }

void linear_impl(const float* x, int ldx, const float* wt, const float* bias, float* y, int ldy, int M, int K, int N,
                 bool accumulate) {
  static const LinearFn fn = select_linear();
  fn(x, ldx, wt, bias, y, ldy, M, K, N, accumulate);
}

// ----------------------------------------------------------------------------------------
// Row reductions for layer norm: 16 partial sums, then a fixed-order tree.
// ----------------------------------------------------------------------------------------

KP_INLINE float hsum(vf16 v) {
  float lanes[kLanes];
  std::memcpy(lanes, &v, sizeof(lanes));
  float s = 0.0f;
  for (int i = 0; i < kLanes; ++i) s += lanes[i];
  return s;
}

// Mean and 1 / sqrt(biased variance + eps) of one row: 16 partial sums, then a fixed-order tree.
KP_INLINE void row_moments(const float* xr, int N, float eps, float* mean_out, float* rstd_out) {
  const int nv = N / kLanes * kLanes;
  const float inv_n = 1.0f / static_cast<float>(N);
  vf16 s = {};
  for (int j = 0; j < nv; j += kLanes) s += load16(xr + j);
  float sum = hsum(s);
  for (int j = nv; j < N; ++j) sum += xr[j];
  const float mean = sum * inv_n;
  vf16 q = {};
  for (int j = 0; j < nv; j += kLanes) {
    const vf16 d = load16(xr + j) - mean;
    q += d * d;
  }
  float sq = hsum(q);
  for (int j = nv; j < N; ++j) sq += (xr[j] - mean) * (xr[j] - mean);
  *mean_out = mean;
  *rstd_out = 1.0f / std::sqrt(sq * inv_n + eps);
}

KP_CLONES void film_norm_act_impl(const float* x, int ldx, const float* scale1, const float* shift, float* y, int ldy,
                                  int M, int N, float eps, Activation act) {
  for (int m = 0; m < M; ++m) {
    const float* xr = x + static_cast<std::ptrdiff_t>(m) * ldx;
    float* yr = y + static_cast<std::ptrdiff_t>(m) * ldy;
    float mean, rstd;
    row_moments(xr, N, eps, &mean, &rstd);
    for (int j = 0; j < N; ++j) yr[j] = ((xr[j] - mean) * rstd) * scale1[j] + shift[j];
    activate_run(act, yr, N);
  }
}

KP_CLONES void layer_norm_impl(const float* x, int ldx, const float* gamma, const float* beta, float* y, int ldy, int M,
                               int N, float eps) {
  const int nv = N / kLanes * kLanes;
  for (int m = 0; m < M; ++m) {
    const float* xr = x + static_cast<std::ptrdiff_t>(m) * ldx;
    float* yr = y + static_cast<std::ptrdiff_t>(m) * ldy;
    float mean, rstd;
    row_moments(xr, N, eps, &mean, &rstd);
    for (int j = 0; j < nv; j += kLanes) {
      const vf16 v = (load16(xr + j) - mean) * rstd;
      store16(yr + j, gamma ? v * load16(gamma + j) + load16(beta + j) : v);
    }
    for (int j = nv; j < N; ++j) {
      const float v = (xr[j] - mean) * rstd;
      yr[j] = gamma ? v * gamma[j] + beta[j] : v;
    }
  }
}

KP_CLONES void attention_impl(const float* q, int ldq, const float* k, int ldk, const float* v, int ldv, float* out,
                              int ldo, int Tq, int Tk, int heads, int head_dim, const int* key_limit) {
  const float scale = 1.0f / std::sqrt(static_cast<float>(head_dim));
  std::vector<float> p(static_cast<std::size_t>(Tk));
  for (int h = 0; h < heads; ++h) {
    const int c0 = h * head_dim;
    for (int i = 0; i < Tq; ++i) {
      const int nk = key_limit ? key_limit[i] : Tk;
      const float* qi = q + static_cast<std::ptrdiff_t>(i) * ldq + c0;
      float top = -3.0e38f;
      for (int j = 0; j < nk; ++j) {
        const float* kj = k + static_cast<std::ptrdiff_t>(j) * ldk + c0;
        float dot = 0.0f;
        for (int d = 0; d < head_dim; ++d) dot += qi[d] * kj[d];
        p[j] = dot * scale;
        top = std::max(top, p[j]);
      }
      float total = 0.0f;
      for (int j = 0; j < nk; ++j) {
        p[j] = fast_exp(p[j] - top);
        total += p[j];
      }
      const float inv = 1.0f / total;
      float* oi = out + static_cast<std::ptrdiff_t>(i) * ldo + c0;
      for (int d = 0; d < head_dim; ++d) oi[d] = 0.0f;
      for (int j = 0; j < nk; ++j) {
        const float w = p[j] * inv;
        const float* vj = v + static_cast<std::ptrdiff_t>(j) * ldv + c0;
        for (int d = 0; d < head_dim; ++d) oi[d] += w * vj[d];
      }
    }
  }
}

KP_CLONES void activate_impl(Activation a, float* x, std::int64_t n) { activate_run(a, x, n); }

double act_ref(Activation a, double x) {
  switch (a) {
    case Activation::Identity: return x;
    case Activation::ReLU: return x > 0.0 ? x : 0.0;
    case Activation::SiLU: return x / (1.0 + std::exp(-x));
    case Activation::Mish: return x * std::tanh(std::log1p(std::exp(x)));
    case Activation::GELU: return 0.5 * x * (1.0 + std::erf(x / std::sqrt(2.0)));
  }
  return x;
}

// Independent FMA chains, enough to cover the FMA latency on two ports, all in registers:
// 24 zmm on AVX-512, 12 ymm on AVX2, 12 xmm on SSE2 / NEON. Returns a checksum; *flops gets the
// floating-point operations done.
template <typename V, int CHAINS>
KP_INLINE double fma_chains(std::int64_t iterations, float seed, double* flops) {
  V acc[CHAINS];
  const V zero = {};
  for (int i = 0; i < CHAINS; ++i) acc[i] = zero + (seed + static_cast<float>(i));
  const V a = zero + 0.999999f;
  const V b = zero + 1e-7f;
  for (std::int64_t it = 0; it < iterations; ++it) {
#pragma GCC unroll 24
    for (int i = 0; i < CHAINS; ++i) acc[i] = acc[i] * a + b;
  }
  double s = 0.0;
  for (int i = 0; i < CHAINS; ++i) {
    for (int l = 0; l < lanes_of<V>(); ++l) s += acc[i][l];
  }
  *flops = 2.0 * lanes_of<V>() * CHAINS * static_cast<double>(iterations);
  return s;
}

#if KP_HAVE_CLONES
__attribute__((target("arch=x86-64-v4"))) double fma_avx512(std::int64_t n, float seed, double* flops) {
  return fma_chains<vf16, 24>(n, seed, flops);
}
__attribute__((target("arch=x86-64-v3"))) double fma_avx2(std::int64_t n, float seed, double* flops) {
  return fma_chains<vf8, 12>(n, seed, flops);
}
#endif
double fma_portable(std::int64_t n, float seed, double* flops) { return fma_chains<vf4, 12>(n, seed, flops); }

double fma_loop(std::int64_t iterations, float seed, double* flops) {
#if KP_HAVE_CLONES
  static const std::string level = simd_level();
  if (level == "avx512") return fma_avx512(iterations, seed, flops);
  if (level == "avx2") return fma_avx2(iterations, seed, flops);
#endif
  return fma_portable(iterations, seed, flops);
}

}  // namespace

// ------------------------------------------------------------------------------------------
// Public entry points
// ------------------------------------------------------------------------------------------

void linear_ref(const float* x, int ldx, const float* w, const float* b, float* y, int ldy, int M, int K, int N) {
  for (int m = 0; m < M; ++m) {
    for (int n = 0; n < N; ++n) {
      double acc = b ? b[n] : 0.0;
      for (int k = 0; k < K; ++k) {
        acc += static_cast<double>(x[static_cast<std::ptrdiff_t>(m) * ldx + k]) *
               w[static_cast<std::ptrdiff_t>(n) * K + k];
      }
      y[static_cast<std::ptrdiff_t>(m) * ldy + n] = static_cast<float>(acc);
    }
  }
}

PackedLinear pack_linear(const float* w, const float* b, int out, int in) {
  if (out < 1 || in < 1) {
    throw std::invalid_argument("pack_linear: a linear layer needs positive sizes, got out " + std::to_string(out) +
                                ", in " + std::to_string(in));
  }
  PackedLinear p;
  p.in = in;
  p.out = out;
  const int padded = (out + kPanel - 1) / kPanel * kPanel;
  p.wt.assign(static_cast<std::size_t>(in) * padded, 0.0f);
  p.bias.assign(static_cast<std::size_t>(padded), 0.0f);
  for (int n = 0; n < out; ++n) {
    float* panel = p.wt.data() + static_cast<std::size_t>(n / kPanel) * in * kPanel + n % kPanel;
    for (int k = 0; k < in; ++k) panel[static_cast<std::size_t>(k) * kPanel] = w[static_cast<std::size_t>(n) * in + k];
    if (b) p.bias[static_cast<std::size_t>(n)] = b[n];
  }
  return p;
}

void linear(const float* x, int ldx, const PackedLinear& p, float* y, int ldy, int M) {
  if (M <= 0) return;
  linear_impl(x, ldx, p.wt.data(), p.bias.data(), y, ldy, M, p.in, p.out, false);
}

namespace {
std::string cpu_simd_level();
}  // namespace

std::vector<std::string> supported_simd_levels() {
  std::vector<std::string> levels;
  const std::string best = cpu_simd_level();
  if (best == "avx512") levels.push_back("avx512");
  if (best == "avx512" || best == "avx2") levels.push_back("avx2");
  levels.push_back(best == "portable" ? "portable" : "baseline");
  return levels;
}

void linear_at_level(const std::string& level, const float* x, int ldx, const PackedLinear& p, float* y, int ldy,
                     int M, bool accumulate) {
  const std::vector<std::string> ok = supported_simd_levels();
  if (std::find(ok.begin(), ok.end(), level) == ok.end()) {
    throw std::invalid_argument("linear_at_level: this CPU cannot run level '" + level + "'");
  }
  if (M <= 0) return;
  linear_for_level(level)(x, ldx, p.wt.data(), p.bias.data(), y, ldy, M, p.in, p.out, accumulate);
}

void linear_accumulate(const float* x, int ldx, const PackedLinear& p, float* y, int ldy, int M) {
  if (M <= 0) return;
  linear_impl(x, ldx, p.wt.data(), p.bias.data(), y, ldy, M, p.in, p.out, true);
}

Activation activation_from_name(const std::string& name) {
  if (name == "identity") return Activation::Identity;
  if (name == "relu") return Activation::ReLU;
  if (name == "silu") return Activation::SiLU;
  if (name == "mish") return Activation::Mish;
  if (name == "gelu") return Activation::GELU;
  throw std::invalid_argument("unknown activation '" + name + "' (expected silu, mish, gelu, relu or identity)");
}

const char* activation_name(Activation a) {
  switch (a) {
    case Activation::Identity: return "identity";
    case Activation::ReLU: return "relu";
    case Activation::SiLU: return "silu";
    case Activation::Mish: return "mish";
    case Activation::GELU: return "gelu";
  }
  return "?";
}

void activate(Activation a, float* x, std::int64_t n) {
  if (n > 0 && a != Activation::Identity) activate_impl(a, x, n);
}

void activate_ref(Activation a, float* x, std::int64_t n) {
  for (std::int64_t i = 0; i < n; ++i) x[i] = static_cast<float>(act_ref(a, x[i]));
}

void layer_norm_ref(const float* x, int ldx, const float* gamma, const float* beta, float* y, int ldy, int M, int N,
                    float eps) {
  for (int m = 0; m < M; ++m) {
    const float* xr = x + static_cast<std::ptrdiff_t>(m) * ldx;
    float* yr = y + static_cast<std::ptrdiff_t>(m) * ldy;
    double mean = 0.0;
    for (int j = 0; j < N; ++j) mean += xr[j];
    mean /= N;
    double var = 0.0;
    for (int j = 0; j < N; ++j) var += (xr[j] - mean) * (xr[j] - mean);
    var /= N;
    const double rstd = 1.0 / std::sqrt(var + eps);
    for (int j = 0; j < N; ++j) {
      double v = (xr[j] - mean) * rstd;
      if (gamma) v *= gamma[j];
      if (beta) v += beta[j];
      yr[j] = static_cast<float>(v);
    }
  }
}

void layer_norm(const float* x, int ldx, const float* gamma, const float* beta, float* y, int ldy, int M, int N,
                float eps) {
  if (M <= 0 || N <= 0) return;
  layer_norm_impl(x, ldx, gamma, beta, y, ldy, M, N, eps);
}

void check_attention_sizes(int Tq, int Tk, int heads, int head_dim, const int* key_limit) {
  if (Tq < 0 || Tk < 1 || heads < 1 || head_dim < 1) {
    throw std::invalid_argument("attention: need Tq >= 0, Tk >= 1, heads >= 1 and head_dim >= 1");
  }
  for (int i = 0; key_limit && i < Tq; ++i) {
    if (key_limit[i] < 1 || key_limit[i] > Tk) {
      throw std::invalid_argument("attention: query " + std::to_string(i) + " sees " + std::to_string(key_limit[i]) +
                                  " keys; must be 1.." + std::to_string(Tk));
    }
  }
}

void attention(const float* q, int ldq, const float* k, int ldk, const float* v, int ldv, float* out, int ldo, int Tq,
               int Tk, int heads, int head_dim, const int* key_limit) {
  check_attention_sizes(Tq, Tk, heads, head_dim, key_limit);
  attention_impl(q, ldq, k, ldk, v, ldv, out, ldo, Tq, Tk, heads, head_dim, key_limit);
}

void attention_ref(const float* q, int ldq, const float* k, int ldk, const float* v, int ldv, float* out, int ldo,
                   int Tq, int Tk, int heads, int head_dim, const int* key_limit) {
  check_attention_sizes(Tq, Tk, heads, head_dim, key_limit);
  // The textbook form: scores for every key, -infinity where masked, softmax, weighted sum.
  std::vector<double> score(static_cast<std::size_t>(Tk));
  for (int h = 0; h < heads; ++h) {
    for (int i = 0; i < Tq; ++i) {
      for (int j = 0; j < Tk; ++j) {
        double dot = 0.0;
        for (int d = 0; d < head_dim; ++d) {
          dot += static_cast<double>(q[static_cast<std::ptrdiff_t>(i) * ldq + h * head_dim + d]) *
                 k[static_cast<std::ptrdiff_t>(j) * ldk + h * head_dim + d];
        }
        const bool visible = !key_limit || j < key_limit[i];
        score[j] = visible ? dot / std::sqrt(static_cast<double>(head_dim)) : -INFINITY;
      }
      const double top = *std::max_element(score.begin(), score.end());
      double total = 0.0;
      for (int j = 0; j < Tk; ++j) total += std::exp(score[j] - top);
      for (int d = 0; d < head_dim; ++d) {
        double acc = 0.0;
        for (int j = 0; j < Tk; ++j) {
          acc += std::exp(score[j] - top) / total * v[static_cast<std::ptrdiff_t>(j) * ldv + h * head_dim + d];
        }
        out[static_cast<std::ptrdiff_t>(i) * ldo + h * head_dim + d] = static_cast<float>(acc);
      }
    }
  }
}

void film_norm_act(const float* x, int ldx, const float* scale1, const float* shift, float* y, int ldy, int M, int N,
                   float eps, Activation act) {
  if (M <= 0 || N <= 0) return;
  film_norm_act_impl(x, ldx, scale1, shift, y, ldy, M, N, eps, act);
}

void film_norm_act_ref(const float* x, int ldx, const float* scale1, const float* shift, float* y, int ldy, int M,
                       int N, float eps, Activation act) {
  layer_norm_ref(x, ldx, nullptr, nullptr, y, ldy, M, N, eps);
  for (int m = 0; m < M; ++m) {
    float* yr = y + static_cast<std::ptrdiff_t>(m) * ldy;
    for (int j = 0; j < N; ++j) yr[j] = static_cast<float>(static_cast<double>(yr[j]) * scale1[j] + shift[j]);
    activate_ref(act, yr, N);
  }
}

namespace {
double seconds_since(std::chrono::steady_clock::time_point t0) {
  return std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
}
}  // namespace

double measure_fma_peak_gflops(double seconds) {
  volatile double sink = 0.0;
  std::int64_t iterations = 1 << 16;
  double best = 0.0;
  const auto start = std::chrono::steady_clock::now();
  while (seconds_since(start) < seconds) {
    const auto t0 = std::chrono::steady_clock::now();
    double flops = 0.0;
    sink = sink + fma_loop(iterations, 1.0f, &flops);
    const double dt = seconds_since(t0);
    if (dt < 1e-3) {
      iterations *= 2;
      continue;
    }
    best = std::max(best, flops / dt * 1e-9);
  }
  return best;
}

double measure_linear_gflops(int M, int K, int N, double seconds) {
  std::vector<float> x(static_cast<std::size_t>(M) * K), w(static_cast<std::size_t>(N) * K), y(static_cast<std::size_t>(M) * N);
  for (std::size_t i = 0; i < x.size(); ++i) x[i] = static_cast<float>((i * 7919) % 1000) * 1e-3f - 0.5f;
  for (std::size_t i = 0; i < w.size(); ++i) w[i] = static_cast<float>((i * 104729) % 1000) * 1e-3f - 0.5f;
  const PackedLinear p = pack_linear(w.data(), nullptr, N, K);
  int reps = 1;
  double best = 0.0;
  const auto start = std::chrono::steady_clock::now();
  while (seconds_since(start) < seconds) {
    const auto t0 = std::chrono::steady_clock::now();
    for (int r = 0; r < reps; ++r) linear(x.data(), K, p, y.data(), N, M);
    const double dt = seconds_since(t0);
    if (dt < 1e-3) {
      reps *= 2;
      continue;
    }
    best = std::max(best, 2.0 * M * K * N * reps / dt * 1e-9);
  }
  return best;
}

namespace {
std::string cpu_simd_level() {
#if KP_HAVE_CLONES
  __builtin_cpu_init();
  if (__builtin_cpu_supports("avx512f") && __builtin_cpu_supports("avx512bw") && __builtin_cpu_supports("avx512dq") &&
      __builtin_cpu_supports("avx512vl"))
    return "avx512";
  if (__builtin_cpu_supports("avx2") && __builtin_cpu_supports("fma")) return "avx2";
  return "baseline";
#else
  return "portable";
#endif
}
}  // namespace

std::string simd_level() {
  // KEYPOSE_SIMD may lower the level (to compare instruction sets on one machine); a level the
  // CPU cannot run is ignored.
  static const std::string level = [] {
    const std::string best = cpu_simd_level();
    const char* asked = std::getenv("KEYPOSE_SIMD");
    if (asked == nullptr || best == "portable") return best;
    const std::string a = asked;
    const std::vector<std::string> order = {"baseline", "avx2", "avx512"};
    const auto want = std::find(order.begin(), order.end(), a), have = std::find(order.begin(), order.end(), best);
    return want != order.end() && want <= have ? a : best;
  }();
  return level;
}

}  // namespace keypose::nn::kernels
