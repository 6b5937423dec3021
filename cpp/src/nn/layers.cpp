#include "keypose/nn/layers.hpp"

#include <cmath>
#include <stdexcept>

namespace keypose::nn {

Linear Linear::load(WeightRegistry& weights, const std::string& name, int in, int out, bool has_bias) {
  Linear l;
  l.in = in;
  l.out = out;
  l.weight = weights.get(name + ".weight", {out, in});
  if (has_bias) l.bias = weights.get(name + ".bias", {out});
  l.packed = kernels::pack_linear(l.weight.data(), has_bias ? l.bias.data() : nullptr, out, in);
  return l;
}

void Linear::forward(const float* x, int ldx, float* y, int ldy, int M, bool reference) const {
  if (reference) {
    kernels::linear_ref(x, ldx, weight.data(), bias.empty() ? nullptr : bias.data(), y, ldy, M, in, out);
  } else {
    kernels::linear(x, ldx, packed, y, ldy, M);
  }
}

void Linear::forward_accumulate(const float* x, int ldx, float* y, int ldy, int M, bool reference) const {
  if (reference) {
    std::vector<float> tmp(static_cast<std::size_t>(M) * out);
    kernels::linear_ref(x, ldx, weight.data(), bias.empty() ? nullptr : bias.data(), tmp.data(), out, M, in,
                        out);
    for (int m = 0; m < M; ++m) {
      for (int n = 0; n < out; ++n)
        y[static_cast<std::ptrdiff_t>(m) * ldy + n] += tmp[static_cast<std::size_t>(m) * out + n];
    }
  } else {
    kernels::linear_accumulate(x, ldx, packed, y, ldy, M);
  }
}

LayerNorm LayerNorm::load(WeightRegistry& weights, const std::string& name, int dim, float eps, bool affine) {
  LayerNorm ln;
  ln.dim = dim;
  ln.eps = eps;
  if (affine) {
    ln.weight = weights.get(name + ".weight", {dim});
    ln.bias = weights.get(name + ".bias", {dim});
  }
  return ln;
}

void LayerNorm::forward(const float* x, int ldx, float* y, int ldy, int M, bool reference) const {
  const float* g = weight.empty() ? nullptr : weight.data();
  const float* b = bias.empty() ? nullptr : bias.data();
  if (reference) {
    kernels::layer_norm_ref(x, ldx, g, b, y, ldy, M, dim, eps);
  } else {
    kernels::layer_norm(x, ldx, g, b, y, ldy, M, dim, eps);
  }
}

Mlp Mlp::load(WeightRegistry& weights, const std::string& name, const std::vector<int>& sizes,
              kernels::Activation activation) {
  if (sizes.size() < 2) throw std::invalid_argument("Mlp " + name + ": needs at least two sizes");
  Mlp mlp;
  mlp.activation = activation;
  for (std::size_t i = 0; i + 1 < sizes.size(); ++i) {
    // nn.Sequential numbers the activations too: Linear layers sit at 0, 2, 4, ...
    mlp.layers.push_back(Linear::load(weights, name + "." + std::to_string(2 * i), sizes[i], sizes[i + 1]));
  }
  return mlp;
}

void Mlp::forward(const float* x, int ldx, Tensor& y, Tensor& scratch, int M, bool reference) const {
  const float* in = x;
  int ld = ldx;
  for (std::size_t i = 0; i < layers.size(); ++i) {
    const Linear& l = layers[i];
    const bool last = i + 1 == layers.size();
    // Alternate between the two buffers so that the input never aliases the output.
    Tensor& out = (layers.size() - 1 - i) % 2 == 0 ? y : scratch;
    out.resize({M, l.out});
    l.forward(in, ld, out.data(), l.out, M, reference);
    if (!last) {
      if (reference)
        kernels::activate_ref(activation, out.data(), out.numel());
      else
        kernels::activate(activation, out.data(), out.numel());
    }
    in = out.data();
    ld = l.out;
  }
}

std::int64_t Mlp::parameters() const {
  std::int64_t n = 0;
  for (const Linear& l : layers) n += l.parameters();
  return n;
}

double Mlp::flops(int M) const {
  double f = 0.0;
  for (const Linear& l : layers) f += l.flops(M);
  return f;
}

void sinusoidal_embedding(double t, int dim, double max_freq, float* out) {
  if (dim < 2 || dim % 2 != 0) throw std::invalid_argument("sinusoidal_embedding: dim must be even and >= 2");
  const int half = dim / 2;
  for (int i = 0; i < half; ++i) {
    const double f = half == 1 ? 1.0 : std::pow(max_freq, static_cast<double>(i) / (half - 1));
    out[i] = static_cast<float>(std::cos(t * f));
    out[half + i] = static_cast<float>(std::sin(t * f));
  }
}

}  // namespace keypose::nn
