#pragma once
//! The engine's compute kernels. Each optimised kernel has a naive reference beside it
//! (suffix _ref, plain loops, double accumulation) and the test suite checks one against the
//! other. The optimised kernels are compiled for several x86-64 levels (AVX-512, AVX2+FMA,
//! baseline), each with its level's vector width and register tile, and the best set the CPU
//! runs is chosen at load time (simd_level), so one build runs on any x86-64 machine;
//! elsewhere the portable code is used. AVX2 machines thus never run AVX-512-wide code in
//! spilled halves.
//!
//! Matrices are row-major float32 with explicit row strides (ld*, in elements).

#include "keypose/nn/tensor.hpp"

#include <cstdint>
#include <string>
#include <vector>

namespace keypose::nn::kernels {

//! y[m, n] = b[n] + sum_k x[m, k] w[n, k]: a linear layer with PyTorch's (out, in) weight.
//! b may be null. Naive reference.
void linear_ref(const float* x, int ldx, const float* w, const float* b, float* y, int ldy, int M, int K,
                int N);

//! Columns per panel of a packed weight (one 64-byte cache line of floats).
constexpr int kPanel = 16;

//! A linear layer's weight repacked for the fast kernel: W^T (K, N) cut into column panels of
//! kPanel floats, each stored as one contiguous K x kPanel block (zeros beyond N), so that the
//! kernel streams the weights sequentially (row-major W^T would touch a new page every row for
//! wide layers); plus the bias padded the same way (zeros if none).
struct PackedLinear {
  int in = 0;   //!< K
  int out = 0;  //!< N
  AlignedFloats wt;
  AlignedFloats bias;
};
PackedLinear pack_linear(const float* w, const float* b, int out, int in);

//! y = x W^T + b with packed weights (register-blocked micro-kernel). x is (M, p.in) with row
//! stride ldx, y is (M, p.out) with row stride ldy; x and y must not overlap.
void linear(const float* x, int ldx, const PackedLinear& p, float* y, int ldy, int M);
//! y += x W^T + b (the residual form).
void linear_accumulate(const float* x, int ldx, const PackedLinear& p, float* y, int ldy, int M);

enum class Activation { Identity, ReLU, SiLU, Mish, GELU };
Activation activation_from_name(const std::string& name);  //!< "silu", "mish", "gelu", "relu", "identity"
const char* activation_name(Activation a);

//! In-place activation of n values, and its reference (double precision, std::exp/erf). The
//! fast GELU uses an erf approximation with absolute error below 1.5e-7.
void activate(Activation a, float* x, std::int64_t n);
void activate_ref(Activation a, float* x, std::int64_t n);

//! Layer normalisation over rows of length N: y = (x - mean) / sqrt(var + eps) * gamma + beta
//! (biased variance, as PyTorch). gamma/beta may be null (no affine part).
void layer_norm_ref(const float* x, int ldx, const float* gamma, const float* beta, float* y, int ldy, int M,
                    int N, float eps);

//! The same, optimised (vectorised reductions); gamma and beta both given or both null.
void layer_norm(const float* x, int ldx, const float* gamma, const float* beta, float* y, int ldy, int M,
                int N, float eps);

//! Multi-head scaled dot-product attention over one sequence. q is (Tq, heads * head_dim) with
//! row stride ldq, k and v (Tk, heads * head_dim), out (Tq, heads * head_dim); head h uses
//! columns [h * head_dim, (h + 1) * head_dim). Query i sees keys j < key_limit[i] (a prefix
//! mask: the causal mask is key_limit[i] = i + 1); key_limit null: every key. Each limit must be
//! in 1..Tk (std::invalid_argument otherwise). The reference forms every score, masks with
//! -infinity and takes the softmax in double.
void attention(const float* q, int ldq, const float* k, int ldk, const float* v, int ldv, float* out, int ldo,
               int Tq, int Tk, int heads, int head_dim, const int* key_limit);
void attention_ref(const float* q, int ldq, const float* k, int ldk, const float* v, int ldv, float* out,
                   int ldo, int Tq, int Tk, int heads, int head_dim, const int* key_limit);

//! The fused FiLM step of a residual block, row by row:
//!   y = act(LN(x) * scale1 + shift)    with scale1 = 1 + FiLM scale (precomputed),
//! LN without affine parameters; scale1 and shift are one row (N,) shared by all M rows.
void film_norm_act(const float* x, int ldx, const float* scale1, const float* shift, float* y, int ldy, int M,
                   int N, float eps, Activation act);
//! Its reference: layer_norm_ref, then the modulation, then activate_ref.
void film_norm_act_ref(const float* x, int ldx, const float* scale1, const float* shift, float* y, int ldy,
                       int M, int N, float eps, Activation act);

//! The optimised kernels of one instruction-set level, unchecked (the functions above check
//! sizes and skip empty calls, then run the set simd_level() names).
struct KernelSet {
  //! y (+)= x W^T + b on a packed weight's panels and padded bias (see PackedLinear).
  void (*linear)(const float* x, int ldx, const float* wt, const float* bias, float* y, int ldy, int M, int K,
                 int N, bool accumulate);
  void (*activate)(Activation a, float* x, std::int64_t n);
  void (*layer_norm)(const float* x, int ldx, const float* gamma, const float* beta, float* y, int ldy, int M,
                     int N, float eps);
  void (*film_norm_act)(const float* x, int ldx, const float* scale1, const float* shift, float* y, int ldy,
                        int M, int N, float eps, Activation act);
  void (*attention)(const float* q, int ldq, const float* k, int ldk, const float* v, int ldv, float* out,
                    int ldo, int Tq, int Tk, int heads, int head_dim, const int* key_limit);
  //! The register-resident FMA loop of the peak measurement: returns a checksum, *flops the work.
  double (*fma)(std::int64_t iterations, float seed, double* flops);
};

//! The instruction-set levels this CPU can run (whatever KEYPOSE_SIMD says), best first
//! ("avx512", "avx2", then "baseline"; "portable" off x86-64), and the kernels of one of them:
//! the tests check every level the CPU runs against the references, not only the one picked.
//! A level the CPU cannot run is std::invalid_argument.
std::vector<std::string> supported_simd_levels();
const KernelSet& kernels_at_level(const std::string& level);

//! Micro-benchmarks for the speed report (benchmarks/README.md): the FMA throughput of one
//! core with every accumulator in registers (the arithmetic peak), and the throughput of the
//! fast linear kernel on an (M, K) x (K, N) product, each timed for about `seconds`. GFLOP/s.
double measure_fma_peak_gflops(double seconds);
double measure_linear_gflops(int M, int K, int N, double seconds);

//! Name of the instruction set every fast kernel runs with ("avx512", "avx2", "baseline" or
//! "portable"): the best this CPU has, or a lower one named by the environment variable
//! KEYPOSE_SIMD (read once; to compare instruction sets on one machine).
std::string simd_level();

}  // namespace keypose::nn::kernels
