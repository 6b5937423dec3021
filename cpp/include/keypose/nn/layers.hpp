#pragma once
//! Layers of the inference engine, each built from a WeightRegistry under a name prefix that
//! matches the PyTorch module path ("blocks.0.film" reads "blocks.0.film.weight" and
//! "blocks.0.film.bias"). Every forward takes a `reference` flag that runs the naive kernels
//! instead of the fast ones (the tests compare the two).
//!
//! The transformer of KP-DP adds, next to these: multi-head self- and cross-attention (q/k/v/o
//! Linear layers over (batch, sequence, features) tensors) and learned or sinusoidal positional
//! embeddings (sinusoidal_embedding below, indexed by position instead of noise level).

#include "keypose/nn/kernels.hpp"
#include "keypose/nn/tensor.hpp"
#include "keypose/nn/weights.hpp"

#include <string>
#include <vector>

namespace keypose::nn {

struct Linear {
  int in = 0;
  int out = 0;
  Tensor weight;  //!< (out, in), PyTorch layout, for the reference path
  Tensor bias;    //!< (out,) or empty
  kernels::PackedLinear packed;

  static Linear load(WeightRegistry& weights, const std::string& name, int in, int out, bool has_bias = true);
  //! y (M, out) = x (M, in) W^T + b.
  void forward(const float* x, int ldx, float* y, int ldy, int M, bool reference = false) const;
  //! y += x W^T + b.
  void forward_accumulate(const float* x, int ldx, float* y, int ldy, int M, bool reference = false) const;
  std::int64_t parameters() const { return weight.numel() + bias.numel(); }
  double flops(int M) const { return 2.0 * M * in * out; }
};

struct LayerNorm {
  int dim = 0;
  float eps = 1e-5f;
  Tensor weight;  //!< (dim,) or empty (no affine part)
  Tensor bias;

  static LayerNorm load(WeightRegistry& weights, const std::string& name, int dim, float eps, bool affine);
  void forward(const float* x, int ldx, float* y, int ldy, int M, bool reference = false) const;
};

//! A stack of Linear layers with the activation between them (none after the last).
struct Mlp {
  std::vector<Linear> layers;
  kernels::Activation activation = kernels::Activation::SiLU;

  //! Layers "<name>.0", "<name>.2", ... as nn.Sequential(Linear, act, Linear, ...) names them.
  static Mlp load(WeightRegistry& weights, const std::string& name, const std::vector<int>& sizes,
                  kernels::Activation activation);
  //! One row at a time is enough for the encoders; `y` gets (M, last size). Uses `scratch`.
  void forward(const float* x, int ldx, Tensor& y, Tensor& scratch, int M, bool reference = false) const;
  int out() const { return layers.back().out; }
  std::int64_t parameters() const;
  double flops(int M) const;
};

//! Sinusoidal features of a scalar t: [cos(t f_0), ..., cos(t f_{h-1}), sin(t f_0), ...] with
//! h = dim / 2 frequencies f_i = max_freq^(i / (h - 1)) (f_0 = 1), computed in double and
//! rounded to float once. The predictor feeds it the noise level c_noise(sigma); the
//! transformer will feed it positions.
void sinusoidal_embedding(double t, int dim, double max_freq, float* out);

}  // namespace keypose::nn
