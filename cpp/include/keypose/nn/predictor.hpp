#pragma once
//! The consistency-model keypose predictor (docs/predictor.md): one network evaluation maps
//! Gaussian noise to a keypose candidate given the observation, a second one at a small noise
//! level scores it. Batched over observations (OpenMP) and candidates (one GEMM per layer).
//!
//! Network (names as in python/keypose/predictor/model.py):
//!   h_obs   = obs_encoder(normalise(obs))                 Linear-act-Linear, 23 -> E -> E
//!   h_sigma = noise_mlp(sinusoidal(c_noise(sigma)))       Linear-act-Linear, F -> E -> E
//!   cond    = act(h_obs + h_sigma)
//!   h       = in_proj(c_in(sigma) x)                      11 -> H
//!   block i: (s, t) = blocks.i.film(cond); h += blocks.i.linear(act(LN(h) (1 + s) + t))
//!   F       = out_proj(act(LN(h)))                        H -> 11
//!   f(x, sigma) = c_skip(sigma) x + c_out(sigma) F
//!   stage logits = stage_head(h_obs)                      Linear-act-Linear, E -> E -> S
//! Sampling: x_hat = f(sigma_max z), z ~ N(0, I). Confidence: with eps ~ N(0, I),
//!   confidence = -|| f(x_hat + sigma_c eps, sigma_c) - x_hat ||_2   (normalised keypose space).

#include "keypose/minmax.hpp"
#include "keypose/nn/kernels.hpp"
#include "keypose/nn/layers.hpp"
#include "keypose/nn/tensor.hpp"
#include "keypose/nn/weights.hpp"

#include <cstdint>
#include <string>
#include <vector>

namespace keypose::nn {

//! Min-max statistics of a weight file's header (``low``, ``high``, ``min_range``), checked:
//! ``dim`` channels, finite, low <= high; errors name the key path.
MinMax minmax_from_json(const Json& j, std::size_t dim);

struct PredictorArchitecture {
  int obs_dim = 23;
  int keypose_dim = 11;
  int embed_dim = 128;
  int hidden_dim = 256;
  int num_blocks = 2;
  int fourier_dim = 64;
  double fourier_max_freq = 100.0;
  int num_stages = 1;
  kernels::Activation activation = kernels::Activation::SiLU;
  float layer_norm_eps = 1e-5f;
};

//! The EDM / consistency-model parameterisation (Karras et al. 2022; Song et al. 2023).
struct ConsistencyParams {
  double sigma_min = 0.002;
  double sigma_max = 80.0;
  double sigma_data = 0.5;
  double noise_embed_scale = 0.25;  //!< c_noise(sigma) = noise_embed_scale * ln(sigma)
  double confidence_sigma = 0.2;    //!< sigma_c of the confidence

  double c_skip(double sigma) const;
  double c_out(double sigma) const;
  double c_in(double sigma) const;
  double c_noise(double sigma) const;
};

struct Prediction {
  int batch = 0;
  int candidates = 0;
  Tensor keyposes;             //!< (B, N, D) in world units; the 6-D rotation as predicted
  Tensor keyposes_normalised;  //!< (B, N, D)
  Tensor confidence;           //!< (B, N), higher is better
  Tensor stage_logits;         //!< (B, S)
  std::vector<int> stage;      //!< (B,) argmax of the logits
};

//! Standard normal float samples, reproducible from (seed, stream) whatever the thread count:
//! SplitMix64 draws, Box-Muller in double precision.
void gaussian_noise(std::uint64_t seed, std::uint64_t stream, float* out, std::size_t n);

class KeyposePredictor {
 public:
  //! Reads and checks a weight file (WeightFileError on any problem).
  static KeyposePredictor load(const std::string& path);
  explicit KeyposePredictor(const WeightFile& file);

  //! N candidates per observation from the engine's own noise (seed, observation index).
  //! obs: (batch, obs_dim) raw observations, row-major.
  Prediction sample(const double* obs, int batch, int candidates, std::uint64_t seed,
                    bool reference = false) const;
  //! The same from given noise: z and eps are (batch, candidates, keypose_dim).
  Prediction sample_with_noise(const double* obs, int batch, int candidates, const float* z, const float* eps,
                               bool reference = false) const;
  //! The consistency function f(x, sigma | obs) on normalised keyposes x (batch, candidates, D).
  Tensor denoise(const double* obs, int batch, const float* x, int candidates, double sigma,
                 bool reference = false) const;
  //! Stage logits (batch, S).
  Tensor stage_logits(const double* obs, int batch, bool reference = false) const;

  //! Normalised (batch, D) keyposes back to world units, and world units to normalised.
  void denormalise_keyposes(const float* in, double* out, std::int64_t rows) const;
  void normalise_observations(const double* in, float* out, std::int64_t rows) const;

  const PredictorArchitecture& architecture() const { return arch_; }
  const ConsistencyParams& consistency() const { return cm_; }
  const MinMax& observation_stats() const { return obs_stats_; }
  const MinMax& keypose_stats() const { return kp_stats_; }
  const std::string& header_json() const { return header_text_; }
  const std::string& source() const { return source_; }
  std::int64_t parameters() const { return parameters_; }
  //! Floating-point operations of one sample_with_noise call (multiply-adds count two).
  double flops(int batch, int candidates) const;

  //! Threads for batches of several observations (0: OpenMP's default). One observation
  //! always runs on the calling thread.
  void set_threads(int threads) { threads_ = threads; }
  int threads() const { return threads_; }

 private:
  struct Workspace;
  struct Conditioning;
  //! Normalises one raw observation row and encodes it into h_obs.
  void encode(const double* obs, Tensor& h_obs, Workspace& ws, bool reference) const;
  void condition(const float* h_obs, double sigma, const float* h_sigma, Conditioning& c, Workspace& ws,
                 bool reference) const;
  void noise_features(double sigma, Tensor& h_sigma, Workspace& ws, bool reference) const;
  void consistency_fn(const float* x, int n, double sigma, const Conditioning& c, float* out, Workspace& ws,
                      bool reference) const;
  void check_obs(const double* obs, int batch) const;

  PredictorArchitecture arch_;
  ConsistencyParams cm_;
  MinMax obs_stats_;
  MinMax kp_stats_;
  std::string header_text_;
  std::string source_;
  std::int64_t parameters_ = 0;
  int threads_ = 0;

  Mlp obs_encoder_;
  Mlp noise_mlp_;
  Mlp stage_head_;
  Linear in_proj_;
  std::vector<Linear> film_;
  std::vector<Linear> block_linear_;
  Linear out_proj_;
  // Noise features of the two noise levels sampling uses, computed once at load time.
  Tensor h_sigma_max_, h_sigma_conf_;
  Tensor h_sigma_max_ref_, h_sigma_conf_ref_;
};

}  // namespace keypose::nn
