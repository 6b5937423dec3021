// Compute kernels of the inference engine: naive references and register-blocked fast paths.
//
// The fast paths use GCC/Clang vector extensions and are compiled once per x86-64 level:
// AVX-512 (x86-64-v4), AVX2 + FMA (x86-64-v3) and the baseline, each with its level's native
// vector width and register tile; simd_level() picks the set at run time, so one build runs on
// any x86-64 machine. Elsewhere (aarch64) the portable set is compiled for the target. The
// micro-kernels are always_inline helpers with internal linkage, so each level's functions get
// their own copy compiled for that instruction set.
#include "keypose/nn/kernels.hpp"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdlib>
#include <cstring>
#include <stdexcept>
#include <vector>

#if defined(__x86_64__) && defined(__linux__) && (defined(__GNUC__) || defined(__clang__))
#define KP_HAVE_LEVELS 1  // per-level functions (target attributes), picked at run time
#else
#define KP_HAVE_LEVELS 0
#endif

#if defined(__GNUC__) || defined(__clang__)
#define KP_INLINE inline __attribute__((always_inline))
#else
#define KP_INLINE inline
#endif

namespace keypose::nn::kernels {

namespace {

// ----------------------------------------------------------------------------------------
// Vector helpers. Every fast kernel is a template over its vector type V (or float, for the
// scalar tails), instantiated once per instruction-set level with that level's native width:
// vf16 on AVX-512, vf8 on AVX2, vf4 on SSE2 / NEON. (A 16-float vector on AVX2 is two ymm
// registers, which spill: the element-wise kernels ran 4-5x slower that way.)
// ----------------------------------------------------------------------------------------

typedef float vf4 __attribute__((vector_size(16)));
typedef float vf8 __attribute__((vector_size(32)));
typedef float vf16 __attribute__((vector_size(64)));
typedef std::int32_t vi4 __attribute__((vector_size(16)));
typedef std::int32_t vi8 __attribute__((vector_size(32)));
typedef std::int32_t vi16 __attribute__((vector_size(64)));

template <typename V>
constexpr int lanes_of() {
  return static_cast<int>(sizeof(V) / sizeof(float));
}
template <typename V>
KP_INLINE V loadv(const float* p) {
  V v;
  std::memcpy(&v, p, sizeof(v));
  return v;
}
template <typename V>
KP_INLINE void storev(float* p, V v) {
  std::memcpy(p, &v, sizeof(v));
}
template <typename V>
KP_INLINE V splat(float c) {
  const V zero = {};
  return zero + c;
}
template <typename V>
KP_INLINE float hsum(V v) {
  float lanes[lanes_of<V>()];
  std::memcpy(lanes, &v, sizeof(lanes));
  float s = 0.0f;
  for (int i = 0; i < lanes_of<V>(); ++i) s += lanes[i];
  return s;
}

// 2^n for whole-number n (float or vector of floats) by building the exponent bits.
KP_INLINE float pow2i(float n) {
  const std::int32_t bits = (static_cast<std::int32_t>(n) + 127) << 23;
  float r;
  std::memcpy(&r, &bits, sizeof(r));
  return r;
}
template <typename V, typename VI>
KP_INLINE V pow2i_vec(V n) {
  const VI bits = (__builtin_convertvector(n, VI) + 127) << 23;
  V r;
  std::memcpy(&r, &bits, sizeof(r));
  return r;
}
KP_INLINE vf4 pow2i(vf4 n) {
  return pow2i_vec<vf4, vi4>(n);
}
KP_INLINE vf8 pow2i(vf8 n) {
  return pow2i_vec<vf8, vi8>(n);
}
KP_INLINE vf16 pow2i(vf16 n) {
  return pow2i_vec<vf16, vi16>(n);
}

// exp(x) for float: Cephes' polynomial on [-ln2/2, ln2/2] with a two-part ln2, about 1 ulp for
// x in [-87.3, 88.7] (the input is clamped to that range). One template over float and the
// vectors, so the scalar tail computes exactly what the vector body does. Rounding to the
// nearest integer uses the 1.5 * 2^23 trick (no library call).
template <typename V>
KP_INLINE V fast_exp(V x) {
  const V lo = splat<V>(-87.3f), hi = splat<V>(88.7f);
  x = x < lo ? lo : (x > hi ? hi : x);
  const V n = (x * 1.44269504088896341f + 12582912.0f) - 12582912.0f;
  V r = x - n * 0.693359375f;
  r = r - n * -2.12194440e-4f;
  V p = r * 1.9875691500e-4f + 1.3981999507e-3f;
  p = p * r + 8.3334519073e-3f;
  p = p * r + 4.1665795894e-2f;
  p = p * r + 1.6666665459e-1f;
  p = p * r + 5.0000001201e-1f;
  return (p * r * r + r + 1.0f) * pow2i(n);
}

template <typename V>
KP_INLINE V silu_fast(V x) {
  return x / (1.0f + fast_exp(-x));
}

// mish(x) = x tanh(softplus(x)) = x n / (n + 2) with n = e (e + 2), e = exp(x); x itself above 20.
template <typename V>
KP_INLINE V mish_fast(V x) {
  const V cap = splat<V>(20.0f);
  const V e = fast_exp(x < cap ? x : cap);
  const V n = e * (e + 2.0f);
  return x > cap ? x : x * n / (n + 2.0f);
}

// gelu(x) = x (1 + erf(x / sqrt 2)) / 2, erf by Abramowitz & Stegun 7.1.26 (absolute error
// below 1.5e-7) on |z| with the fast exp, the sign applied last.
template <typename V>
KP_INLINE V gelu_fast(V x) {
  const V z = x * 0.70710678118654752f;
  const V zero = {};
  const V a = z < zero ? -z : z;
  const V t = 1.0f / (1.0f + 0.3275911f * a);
  V p = t * 1.061405429f - 1.453152027f;
  p = p * t + 1.421413741f;
  p = p * t - 0.284496736f;
  p = p * t + 0.254829592f;
  const V e = 1.0f - p * t * fast_exp(-(a * a));
  return 0.5f * x * (1.0f + (z < zero ? -e : e));
}

// The activations as function objects for map_run (always inlined: a lambda would be compiled
// for the baseline and take the level's vectors through a mismatched calling convention).
struct Silu {
  template <typename T>
  KP_INLINE T operator()(T v) const {
    return silu_fast(v);
  }
};
struct Mish {
  template <typename T>
  KP_INLINE T operator()(T v) const {
    return mish_fast(v);
  }
};
struct Gelu {
  template <typename T>
  KP_INLINE T operator()(T v) const {
    return gelu_fast(v);
  }
};

// f over a contiguous run: vector body, scalar tail.
template <typename V, typename F>
KP_INLINE void map_run(float* x, std::int64_t n, F f) {
  constexpr int L = lanes_of<V>();
  const std::int64_t nv = n / L * L;
  for (std::int64_t i = 0; i < nv; i += L) storev(x + i, f(loadv<V>(x + i)));
  for (std::int64_t i = nv; i < n; ++i) x[i] = f(x[i]);
}

template <typename V>
KP_INLINE void activate_run(Activation a, float* x, std::int64_t n) {
  switch (a) {
    case Activation::Identity:
      return;
    case Activation::ReLU:
      for (std::int64_t i = 0; i < n; ++i) x[i] = x[i] > 0.0f ? x[i] : 0.0f;
      return;
    case Activation::SiLU:
      return map_run<V>(x, n, Silu{});
    case Activation::Mish:
      return map_run<V>(x, n, Mish{});
    case Activation::GELU:
      return map_run<V>(x, n, Gelu{});
  }
}

// ----------------------------------------------------------------------------------------
// Linear: MR rows x (NC * lanes) columns per micro-tile, accumulators in registers. The tile is
// chosen per instruction set so that MR * NC accumulators + NC weight vectors + 1 broadcast fit
// the register file: AVX-512 6 x 4 zmm (28 of 32), AVX2 6 x 2 ymm (15 of 16), SSE2 / NEON 4 x 3
// xmm (15 of 16). A 16-float vector on AVX2 would be two ymm registers and the AVX-512 tile
// would spill (measured: 3 GFLOP/s instead of about 40 on an AVX2-only EPYC).
// ----------------------------------------------------------------------------------------
// Panel rows the linear kernel asks the cache for ahead of use (measured on the paper-size
// policy, AVX2: 8 % faster per denoising step than leaving it to the hardware prefetcher).
constexpr int kPrefetchRows = 16;

template <typename V, int MR, int NC>
KP_INLINE void micro_tile(const float* x, int ldx, const float* wt, int j0, const float* bias, float* y,
                          int ldy, int K, int ncols, bool accumulate) {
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
      for (int c = 0; c < NC; ++c)
        storev(yr + c * L, accumulate ? acc[r][c] + loadv<V>(yr + c * L) : acc[r][c]);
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
KP_INLINE void micro_rows(int nc, const float* x, int ldx, const float* wt, int j0, const float* bias,
                          float* y, int ldy, int K, int ncols, bool accumulate) {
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
KP_INLINE void linear_body(const float* x, int ldx, const float* wt, const float* bias, float* y, int ldy,
                           int M, int K, int N, bool accumulate) {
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
      case 0:
        break;
      case 1:
        micro_rows<V, 1, NCMAX>(nc, xp, ldx, wt, j0, bias, yp, ldy, K, ncols, accumulate);
        break;
      case 2:
        micro_rows<V, 2, NCMAX>(nc, xp, ldx, wt, j0, bias, yp, ldy, K, ncols, accumulate);
        break;
      case 3:
        micro_rows<V, 3, NCMAX>(nc, xp, ldx, wt, j0, bias, yp, ldy, K, ncols, accumulate);
        break;
      case 4:
        micro_rows<V, 4, NCMAX>(nc, xp, ldx, wt, j0, bias, yp, ldy, K, ncols, accumulate);
        break;
      default:
        micro_rows<V, 5, NCMAX>(nc, xp, ldx, wt, j0, bias, yp, ldy, K, ncols, accumulate);
        break;
    }
  }
}

// ----------------------------------------------------------------------------------------
// Row kernels: layer norm (one pass for the mean, one for the variance, lane-wise partial sums
// then a fixed-order sum of the lanes), the fused FiLM step, attention.
// ----------------------------------------------------------------------------------------

template <typename V>
KP_INLINE void row_moments(const float* xr, int N, float eps, float* mean_out, float* rstd_out) {
  constexpr int L = lanes_of<V>();
  const int nv = N / L * L;
  const float inv_n = 1.0f / static_cast<float>(N);
  V s = {};
  for (int j = 0; j < nv; j += L) s += loadv<V>(xr + j);
  float sum = hsum(s);
  for (int j = nv; j < N; ++j) sum += xr[j];
  const float mean = sum * inv_n;
  V q = {};
  for (int j = 0; j < nv; j += L) {
    const V d = loadv<V>(xr + j) - mean;
    q += d * d;
  }
  float sq = hsum(q);
  for (int j = nv; j < N; ++j) sq += (xr[j] - mean) * (xr[j] - mean);
  *mean_out = mean;
  *rstd_out = 1.0f / std::sqrt(sq * inv_n + eps);
}

template <typename V>
KP_INLINE void film_norm_act_body(const float* x, int ldx, const float* scale1, const float* shift, float* y,
                                  int ldy, int M, int N, float eps, Activation act) {
  for (int m = 0; m < M; ++m) {
    const float* xr = x + static_cast<std::ptrdiff_t>(m) * ldx;
    float* yr = y + static_cast<std::ptrdiff_t>(m) * ldy;
    float mean, rstd;
    row_moments<V>(xr, N, eps, &mean, &rstd);
    for (int j = 0; j < N; ++j) yr[j] = ((xr[j] - mean) * rstd) * scale1[j] + shift[j];
    activate_run<V>(act, yr, N);
  }
}

template <typename V>
KP_INLINE void layer_norm_body(const float* x, int ldx, const float* gamma, const float* beta, float* y,
                               int ldy, int M, int N, float eps) {
  constexpr int L = lanes_of<V>();
  const int nv = N / L * L;
  for (int m = 0; m < M; ++m) {
    const float* xr = x + static_cast<std::ptrdiff_t>(m) * ldx;
    float* yr = y + static_cast<std::ptrdiff_t>(m) * ldy;
    float mean, rstd;
    row_moments<V>(xr, N, eps, &mean, &rstd);
    for (int j = 0; j < nv; j += L) {
      const V v = (loadv<V>(xr + j) - mean) * rstd;
      storev(yr + j, gamma ? v * loadv<V>(gamma + j) + loadv<V>(beta + j) : v);
    }
    for (int j = nv; j < N; ++j) {
      const float v = (xr[j] - mean) * rstd;
      yr[j] = gamma ? v * gamma[j] + beta[j] : v;
    }
  }
}

// sum_d a[d] b[d] over n values: lane-wise products, then the lanes and the tail.
template <typename V>
KP_INLINE float dot_run(const float* a, const float* b, int n) {
  constexpr int L = lanes_of<V>();
  const int nv = n / L * L;
  V acc = {};
  for (int d = 0; d < nv; d += L) acc += loadv<V>(a + d) * loadv<V>(b + d);
  float s = hsum(acc);
  for (int d = nv; d < n; ++d) s += a[d] * b[d];
  return s;
}

// y[d] += w x[d] over n values.
template <typename V>
KP_INLINE void axpy_run(float w, const float* x, float* y, int n) {
  constexpr int L = lanes_of<V>();
  const int nv = n / L * L;
  for (int d = 0; d < nv; d += L) storev(y + d, loadv<V>(y + d) + w * loadv<V>(x + d));
  for (int d = nv; d < n; ++d) y[d] += w * x[d];
}

template <typename V>
KP_INLINE void attention_body(const float* q, int ldq, const float* k, int ldk, const float* v, int ldv,
                              float* out, int ldo, int Tq, int Tk, int heads, int head_dim,
                              const int* key_limit) {
  const float scale = 1.0f / std::sqrt(static_cast<float>(head_dim));
  std::vector<float> p(static_cast<std::size_t>(Tk));
  for (int h = 0; h < heads; ++h) {
    const int c0 = h * head_dim;
    for (int i = 0; i < Tq; ++i) {
      const int nk = key_limit ? key_limit[i] : Tk;
      const float* qi = q + static_cast<std::ptrdiff_t>(i) * ldq + c0;
      float top = -3.0e38f;
      for (int j = 0; j < nk; ++j) {
        p[j] = dot_run<V>(qi, k + static_cast<std::ptrdiff_t>(j) * ldk + c0, head_dim) * scale;
        top = std::max(top, p[j]);
      }
      float total = 0.0f;
      for (int j = 0; j < nk; ++j) {
        p[j] = fast_exp(p[j] - top);
        total += p[j];
      }
      const float inv = 1.0f / total;
      float* oi = out + static_cast<std::ptrdiff_t>(i) * ldo + c0;
      std::fill(oi, oi + head_dim, 0.0f);
      for (int j = 0; j < nk; ++j)
        axpy_run<V>(p[j] * inv, v + static_cast<std::ptrdiff_t>(j) * ldv + c0, oi, head_dim);
    }
  }
}

double act_ref(Activation a, double x) {
  switch (a) {
    case Activation::Identity:
      return x;
    case Activation::ReLU:
      return x > 0.0 ? x : 0.0;
    case Activation::SiLU:
      return x / (1.0 + std::exp(-x));
    case Activation::Mish:
      return x * std::tanh(std::log1p(std::exp(x)));
    case Activation::GELU:
      return 0.5 * x * (1.0 + std::erf(x / std::sqrt(2.0)));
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

// ----------------------------------------------------------------------------------------
// One set of kernels per instruction-set level: each function compiled for its level with the
// level's vector type and tile, picked at run time (simd_level) or by name (the tests).
// ----------------------------------------------------------------------------------------

#define KP_DEFINE_LEVEL(NAME, TARGET, V, MR, NC, CHAINS)                                                    \
  TARGET void NAME##_linear(const float* x, int ldx, const float* wt, const float* bias, float* y, int ldy, \
                            int M, int K, int N, bool accumulate) {                                         \
    linear_body<V, MR, NC>(x, ldx, wt, bias, y, ldy, M, K, N, accumulate);                                  \
  }                                                                                                         \
  TARGET void NAME##_activate(Activation a, float* x, std::int64_t n) {                                     \
    activate_run<V>(a, x, n);                                                                               \
  }                                                                                                         \
  TARGET void NAME##_layer_norm(const float* x, int ldx, const float* gamma, const float* beta, float* y,   \
                                int ldy, int M, int N, float eps) {                                         \
    layer_norm_body<V>(x, ldx, gamma, beta, y, ldy, M, N, eps);                                             \
  }                                                                                                         \
  TARGET void NAME##_film_norm_act(const float* x, int ldx, const float* scale1, const float* shift,        \
                                   float* y, int ldy, int M, int N, float eps, Activation act) {            \
    film_norm_act_body<V>(x, ldx, scale1, shift, y, ldy, M, N, eps, act);                                   \
  }                                                                                                         \
  TARGET void NAME##_attention(const float* q, int ldq, const float* k, int ldk, const float* v, int ldv,   \
                               float* out, int ldo, int Tq, int Tk, int heads, int head_dim,                \
                               const int* limit) {                                                          \
    attention_body<V>(q, ldq, k, ldk, v, ldv, out, ldo, Tq, Tk, heads, head_dim, limit);                    \
  }                                                                                                         \
  TARGET double NAME##_fma(std::int64_t n, float seed, double* flops) {                                     \
    return fma_chains<V, CHAINS>(n, seed, flops);                                                           \
  }                                                                                                         \
  const KernelSet NAME##_kernels = {NAME##_linear,        NAME##_activate,  NAME##_layer_norm,              \
                                    NAME##_film_norm_act, NAME##_attention, NAME##_fma};

#if KP_HAVE_LEVELS
KP_DEFINE_LEVEL(avx512, __attribute__((target("arch=x86-64-v4"))), vf16, 6, 4, 24)
KP_DEFINE_LEVEL(avx2, __attribute__((target("arch=x86-64-v3"))), vf8, 6, 2, 12)
#endif
KP_DEFINE_LEVEL(portable, , vf4, 4, 3, 12)
#undef KP_DEFINE_LEVEL

std::string cpu_simd_level() {
#if KP_HAVE_LEVELS
  // The levels are compiled as arch=x86-64-v3 / v4, which may also use BMI1/2 (and AVX512CD):
  // a CPU or VM that hides one of them gets the lower level.
  __builtin_cpu_init();
  const bool v3 = __builtin_cpu_supports("avx2") && __builtin_cpu_supports("fma") &&
                  __builtin_cpu_supports("bmi") && __builtin_cpu_supports("bmi2");
  if (v3 && __builtin_cpu_supports("avx512f") && __builtin_cpu_supports("avx512bw") &&
      __builtin_cpu_supports("avx512dq") && __builtin_cpu_supports("avx512vl") &&
      __builtin_cpu_supports("avx512cd"))
    return "avx512";
  if (v3) return "avx2";
  return "baseline";
#else
  return "portable";
#endif
}

// The kernels simd_level() names, looked up once.
const KernelSet& active() {
  static const KernelSet& set = kernels_at_level(simd_level());
  return set;
}

}  // namespace

// ------------------------------------------------------------------------------------------
// Public entry points
// ------------------------------------------------------------------------------------------

void linear_ref(const float* x, int ldx, const float* w, const float* b, float* y, int ldy, int M, int K,
                int N) {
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
    throw std::invalid_argument("pack_linear: a linear layer needs positive sizes, got out " +
                                std::to_string(out) + ", in " + std::to_string(in));
  }
  PackedLinear p;
  p.in = in;
  p.out = out;
  const int padded = (out + kPanel - 1) / kPanel * kPanel;
  p.wt.assign(static_cast<std::size_t>(in) * padded, 0.0f);
  p.bias.assign(static_cast<std::size_t>(padded), 0.0f);
  for (int n = 0; n < out; ++n) {
    float* panel = p.wt.data() + static_cast<std::size_t>(n / kPanel) * in * kPanel + n % kPanel;
    for (int k = 0; k < in; ++k)
      panel[static_cast<std::size_t>(k) * kPanel] = w[static_cast<std::size_t>(n) * in + k];
    if (b) p.bias[static_cast<std::size_t>(n)] = b[n];
  }
  return p;
}

void linear(const float* x, int ldx, const PackedLinear& p, float* y, int ldy, int M) {
  if (M <= 0) return;
  active().linear(x, ldx, p.wt.data(), p.bias.data(), y, ldy, M, p.in, p.out, false);
}

std::vector<std::string> supported_simd_levels() {
  std::vector<std::string> levels;
  const std::string best = cpu_simd_level();
  if (best == "avx512") levels.push_back("avx512");
  if (best == "avx512" || best == "avx2") levels.push_back("avx2");
  levels.push_back(best == "portable" ? "portable" : "baseline");
  return levels;
}

const KernelSet& kernels_at_level(const std::string& level) {
  const std::vector<std::string> ok = supported_simd_levels();
  if (std::find(ok.begin(), ok.end(), level) == ok.end()) {
    throw std::invalid_argument("kernels_at_level: this CPU cannot run level '" + level + "'");
  }
#if KP_HAVE_LEVELS
  if (level == "avx512") return avx512_kernels;
  if (level == "avx2") return avx2_kernels;
#endif
  return portable_kernels;
}

void linear_accumulate(const float* x, int ldx, const PackedLinear& p, float* y, int ldy, int M) {
  if (M <= 0) return;
  active().linear(x, ldx, p.wt.data(), p.bias.data(), y, ldy, M, p.in, p.out, true);
}

Activation activation_from_name(const std::string& name) {
  if (name == "identity") return Activation::Identity;
  if (name == "relu") return Activation::ReLU;
  if (name == "silu") return Activation::SiLU;
  if (name == "mish") return Activation::Mish;
  if (name == "gelu") return Activation::GELU;
  throw std::invalid_argument("unknown activation '" + name +
                              "' (expected silu, mish, gelu, relu or identity)");
}

const char* activation_name(Activation a) {
  switch (a) {
    case Activation::Identity:
      return "identity";
    case Activation::ReLU:
      return "relu";
    case Activation::SiLU:
      return "silu";
    case Activation::Mish:
      return "mish";
    case Activation::GELU:
      return "gelu";
  }
  return "?";
}

void activate(Activation a, float* x, std::int64_t n) {
  if (n > 0 && a != Activation::Identity) active().activate(a, x, n);
}

void activate_ref(Activation a, float* x, std::int64_t n) {
  for (std::int64_t i = 0; i < n; ++i) x[i] = static_cast<float>(act_ref(a, x[i]));
}

void layer_norm_ref(const float* x, int ldx, const float* gamma, const float* beta, float* y, int ldy, int M,
                    int N, float eps) {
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

void layer_norm(const float* x, int ldx, const float* gamma, const float* beta, float* y, int ldy, int M,
                int N, float eps) {
  if (M <= 0 || N <= 0) return;
  active().layer_norm(x, ldx, gamma, beta, y, ldy, M, N, eps);
}

void check_attention_sizes(int Tq, int Tk, int heads, int head_dim, const int* key_limit) {
  if (Tq < 0 || Tk < 1 || heads < 1 || head_dim < 1) {
    throw std::invalid_argument("attention: need Tq >= 0, Tk >= 1, heads >= 1 and head_dim >= 1");
  }
  for (int i = 0; key_limit && i < Tq; ++i) {
    if (key_limit[i] < 1 || key_limit[i] > Tk) {
      throw std::invalid_argument("attention: query " + std::to_string(i) + " sees " +
                                  std::to_string(key_limit[i]) + " keys; must be 1.." + std::to_string(Tk));
    }
  }
}

void attention(const float* q, int ldq, const float* k, int ldk, const float* v, int ldv, float* out, int ldo,
               int Tq, int Tk, int heads, int head_dim, const int* key_limit) {
  check_attention_sizes(Tq, Tk, heads, head_dim, key_limit);
  active().attention(q, ldq, k, ldk, v, ldv, out, ldo, Tq, Tk, heads, head_dim, key_limit);
}

void attention_ref(const float* q, int ldq, const float* k, int ldk, const float* v, int ldv, float* out,
                   int ldo, int Tq, int Tk, int heads, int head_dim, const int* key_limit) {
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
          acc +=
              std::exp(score[j] - top) / total * v[static_cast<std::ptrdiff_t>(j) * ldv + h * head_dim + d];
        }
        out[static_cast<std::ptrdiff_t>(i) * ldo + h * head_dim + d] = static_cast<float>(acc);
      }
    }
  }
}

void film_norm_act(const float* x, int ldx, const float* scale1, const float* shift, float* y, int ldy, int M,
                   int N, float eps, Activation act) {
  if (M <= 0 || N <= 0) return;
  active().film_norm_act(x, ldx, scale1, shift, y, ldy, M, N, eps, act);
}

void film_norm_act_ref(const float* x, int ldx, const float* scale1, const float* shift, float* y, int ldy,
                       int M, int N, float eps, Activation act) {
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
    sink = sink + active().fma(iterations, 1.0f, &flops);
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
  std::vector<float> x(static_cast<std::size_t>(M) * K), w(static_cast<std::size_t>(N) * K),
      y(static_cast<std::size_t>(M) * N);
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

std::string simd_level() {
  // KEYPOSE_SIMD may lower the level (to compare instruction sets on one machine); a level the
  // CPU cannot run is ignored.
  static const std::string level = [] {
    const std::string best = cpu_simd_level();
    const char* asked = std::getenv("KEYPOSE_SIMD");
    if (asked == nullptr || best == "portable") return best;
    const std::string a = asked;
    const std::vector<std::string> order = {"baseline", "avx2", "avx512"};
    const auto want = std::find(order.begin(), order.end(), a),
               have = std::find(order.begin(), order.end(), best);
    return want != order.end() && want <= have ? a : best;
  }();
  return level;
}

}  // namespace keypose::nn::kernels
