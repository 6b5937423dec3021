#pragma once
//! The engine's compute kernels. Each optimised kernel has a naive reference beside it
//! (suffix _ref, plain loops, double accumulation) and the test suite checks one against the
//! other. The optimised kernels are compiled for several x86-64 levels (AVX-512, AVX2+FMA,
//! baseline) and the best one the CPU supports is chosen at load time, so one build runs on
//! any x86-64 machine; elsewhere the portable code is used.
//!
//! Matrices are row-major float32 with explicit row strides (ld*, in elements). The linear
//! kernel's register tile is chosen per instruction set (see kernels.cpp), so AVX2 machines do
//! not run the AVX-512 tile in spilled halves.

#include "keypose/nn/tensor.hpp"

#include <cstdint>
#include <string>
#include <vector>

namespace keypose::nn::kernels {

//! y[m, n] = b[n] + sum_k x[m, k] w[n, k]: a linear layer with PyTorch's (out, in) weight.
//! b may be null. Naive reference.
void linear_ref(const float* x, int ldx, const float* w, const float* b, float* y, int ldy, int M, int K, int N);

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

//! The instruction-set levels this CPU can run (whatever KEYPOSE_SIMD says), best first ("avx512", "avx2", then "baseline";
//! "portable" off x86-64), and the linear kernel of a given level: the tests check every tile
//! the CPU can run against the reference, not only the one dispatch picks.
std::vector<std::string> supported_simd_levels();
void linear_at_level(const std::string& level, const float* x, int ldx, const PackedLinear& p, float* y, int ldy,
                     int M, bool accumulate);

enum class Activation { Identity, ReLU, SiLU, Mish, GELU };
Activation activation_from_name(const std::string& name);  //!< "silu", "mish", "gelu", "relu", "identity"
const char* activation_name(Activation a);

//! In-place activation of n values, and its reference (double precision, std::exp/erf). The
//! fast GELU uses an erf approximation with absolute error below 1.5e-7.
void activate(Activation a, float* x, std::int64_t n);
void activate_ref(Activation a, float* x, std::int64_t n);

//! Layer normalisation over rows of length N: y = (x - mean) / sqrt(var + eps) * gamma + beta
//! (biased variance, as PyTorch). gamma/beta may be null (no affine part).
void layer_norm_ref(const float* x, int ldx, const float* gamma, const float* beta, float* y, int ldy, int M, int N,
                    float eps);

//! The same, optimised (vectorised reductions); gamma and beta both given or both null.
void layer_norm(const float* x, int ldx, const float* gamma, const float* beta, float* y, int ldy, int M, int N,
                float eps);

//! Multi-head scaled dot-product attention over one sequence. q is (Tq, heads * head_dim) with
//! row stride ldq, k and v (Tk, heads * head_dim), out (Tq, heads * head_dim); head h uses
//! columns [h * head_dim, (h + 1) * head_dim). Query i sees keys j < key_limit[i] (a prefix
//! mask: the causal mask is key_limit[i] = i + 1); key_limit null: every key. Each limit must be
//! in 1..Tk (std::invalid_argument otherwise). The reference forms every score, masks with
//! -infinity and takes the softmax in double.
void attention(const float* q, int ldq, const float* k, int ldk, const float* v, int ldv, float* out, int ldo, int Tq,
               int Tk, int heads, int head_dim, const int* key_limit);
void attention_ref(const float* q, int ldq, const float* k, int ldk, const float* v, int ldv, float* out, int ldo,
                   int Tq, int Tk, int heads, int head_dim, const int* key_limit);

//! The fused FiLM step of a residual block, row by row:
//!   y = act(LN(x) * scale1 + shift)    with scale1 = 1 + FiLM scale (precomputed),
//! LN without affine parameters; scale1 and shift are one row (N,) shared by all M rows.
void film_norm_act(const float* x, int ldx, const float* scale1, const float* shift, float* y, int ldy, int M, int N,
                   float eps, Activation act);
//! Its reference: layer_norm_ref, then the modulation, then activate_ref.
void film_norm_act_ref(const float* x, int ldx, const float* scale1, const float* shift, float* y, int ldy, int M,
                       int N, float eps, Activation act);

//! Micro-benchmarks for the speed report (benchmarks/README.md): the FMA throughput of one
//! core with every accumulator in registers (the arithmetic peak), and the throughput of the
//! fast linear kernel on an (M, K) x (K, N) product, each timed for about `seconds`. GFLOP/s.
double measure_fma_peak_gflops(double seconds);
double measure_linear_gflops(int M, int K, int N, double seconds);

//! Name of the instruction set the linear kernel and the peak loop run with ("avx512", "avx2",
//! "baseline" or "portable"): the best this CPU has, or a lower one named by the environment
//! variable KEYPOSE_SIMD (read once; to compare instruction sets on one machine). The
//! element-wise kernels always take the best clone the CPU runs.
std::string simd_level();

}  // namespace keypose::nn::kernels
