#pragma once
//! The diffusion policies (DP and keypose-guided KP, docs/policy.md) on the inference engine:
//! the transformer denoiser of python/keypose/policy/model.py and the DDPM / DDIM samplers.
//!
//! Network (E = n_emb, H = horizon, To = n_obs_steps, names as the PyTorch state dict):
//!   tokens   = input_emb(a_t) + pos_emb                               (H, E)
//!   memory   = encoder([time_emb(t); cond_obs_emb(c)] + cond_pos_emb)   (1 + To, E)
//!              encoder = Linear(E, 4E) - Mish - Linear(4E, E) per row
//!   layer l  = decoder.layers.l, pre-norm:
//!              x += self_attn(norm1(x))     causal: token i sees tokens j <= i
//!              x += multihead_attn(norm2(x), memory)   token i sees memory rows s <= i + 1
//!              x += linear2(gelu(linear1(norm3(x))))
//!   eps      = head(ln_f(x))                                          (H, Da)
//! Memory rows do not depend on each other (the encoder is row-wise), so the fast path keeps
//! the observation rows' keys and values for a whole chunk and precomputes the time row's for
//! every timestep at load; the reference path recomputes everything at every step with the
//! naive kernels, as the formula reads.

#include "keypose/nn/layers.hpp"
#include "keypose/nn/predictor.hpp"
#include "keypose/nn/scheduler.hpp"
#include "keypose/nn/tensor.hpp"
#include "keypose/nn/weights.hpp"

#include <cstdint>
#include <string>
#include <vector>

namespace keypose::nn {

struct PolicyArchitecture {
  bool keypose_conditioned = true;  //!< "kind": "kp" (true) or "dp"
  int obs_dim = 23;
  int keypose_dim = 11;  //!< used only by KP
  int action_dim = 10;
  int horizon = 10;
  int n_obs_steps = 2;
  int n_action_steps = 8;
  int n_layer = 8;
  int n_head = 4;
  int n_emb = 256;
  float layer_norm_eps = 1e-5f;
  int cond_dim() const { return obs_dim + (keypose_conditioned ? keypose_dim : 0); }
  int action_start() const { return n_obs_steps - 1; }  //!< first executed action of a chunk
};

struct PolicyChunk {
  int batch = 0;
  Tensor normalised;            //!< (B, H, Da) the sampler's output
  std::vector<double> actions;  //!< (B, H, Da) in world units
};

class DiffusionPolicy {
 public:
  static DiffusionPolicy load(const std::string& path);
  explicit DiffusionPolicy(const WeightFile& file);

  //! A chunk from given noise. obs: (B, To, obs_dim) raw; keypose: (B, To, keypose_dim) raw
  //! (KP; null for DP); noise: (B, H, Da) initial sample; step_noise: (steps, B, H, Da), the
  //! DDPM variance noise of each step (step i uses slice i; null for DDIM).
  PolicyChunk sample_with_noise(const double* obs, const double* keypose, int batch, Sampler sampler,
                                int steps, const float* noise, const float* step_noise,
                                bool reference = false) const;
  //! A chunk from the engine's own noise, reproducible from (seed, batch index) whatever the
  //! thread count.
  PolicyChunk sample(const double* obs, const double* keypose, int batch, Sampler sampler, int steps,
                     std::uint64_t seed, bool reference = false) const;
  //! The network alone: eps (B, H, Da) of normalised noisy chunks x (B, H, Da) at one timestep,
  //! given normalised condition tokens cond (B, To, cond_dim).
  Tensor predict_noise(const float* x, int timestep, const float* cond, int batch,
                       bool reference = false) const;

  //! Normalised condition tokens (B, To, cond_dim) of raw observations and keyposes.
  void condition(const double* obs, const double* keypose, int batch, float* cond) const;

  const PolicyArchitecture& architecture() const { return arch_; }
  const NoiseSchedule& schedule() const { return schedule_; }
  const std::string& header_json() const { return header_text_; }
  const std::string& source() const { return source_; }
  std::int64_t parameters() const { return parameters_; }
  //! Floating-point operations of one denoising step of one chunk on the fast path.
  double flops_per_step() const;

  void set_threads(int threads) { threads_ = threads; }
  int threads() const { return threads_; }

 private:
  struct Layer {
    LayerNorm norm1, norm2, norm3;
    Linear self_qkv, self_out;            // self_attn.in_proj (3E), self_attn.out_proj
    Linear cross_q, cross_kv, cross_out;  // multihead_attn.in_proj rows [0, E) and [E, 3E)
    Linear linear1, linear2;
  };
  struct Workspace;
  //! Memory rows (rows, E) from their input embeddings (rows, E): encoder MLP.
  void encode_memory(const float* in, int rows, float* out, Workspace& ws, bool reference) const;
  //! Memory rows of the To observation steps of one condition (To, cond_dim).
  void observation_memory(const float* cond, float* memory, Workspace& ws, bool reference) const;
  //! Memory row of the diffusion time t.
  void time_memory(int t, float* memory, Workspace& ws, bool reference) const;
  //! eps of `batch` chunks; `kv` holds per layer the keys and values of the (1 + To) memory
  //! rows of each chunk, (batch, 1 + To, 2E) per layer.
  void decoder(const float* x, int batch, const std::vector<Tensor>& kv, float* eps, Workspace& ws,
               bool reference) const;
  //! Keys and values of every layer for `batch` memories (batch, 1 + To, E).
  void memory_kv(const float* memory, int batch, std::vector<Tensor>& kv, bool reference) const;
  void run_chunks(const float* cond, int batch, Sampler sampler, int steps, const float* noise,
                  const float* step_noise, std::int64_t step_stride, float* out, bool reference) const;

  PolicyArchitecture arch_;
  NoiseSchedule schedule_;
  MinMax obs_stats_, action_stats_, kp_stats_;
  std::string header_text_, source_;
  std::int64_t parameters_ = 0;
  int threads_ = 0;

  Linear input_emb_, cond_obs_emb_, enc1_, enc2_, head_;
  Tensor pos_emb_, cond_pos_emb_;
  std::vector<Layer> layers_;
  LayerNorm ln_f_;
  std::vector<int> self_limit_, memory_limit_;  // prefix masks per action token
  //! Per layer, (T, 2E): keys and values of the time memory row of every train timestep.
  std::vector<Tensor> time_kv_;
};

}  // namespace keypose::nn
