#pragma once
//! The diffusion samplers of the policies (docs/policy.md, "Sampling"): diffusers'
//! DDPMScheduler (fixed_small variance) and DDIMScheduler (eta = 0, set_alpha_to_one), both with
//! epsilon prediction and x0 clipping, step for step. Given the same model output, sample and
//! noise, each step equals diffusers' to float32 rounding (the parity tests hold it to 1e-6).

#include <cstdint>
#include <string>
#include <vector>

namespace keypose::nn {

enum class Sampler { DDPM, DDIM };
Sampler sampler_from_name(const std::string& name);  //!< "ddpm" or "ddim"
const char* sampler_name(Sampler s);

struct NoiseSchedule {
  int num_train_timesteps = 100;
  double beta_start = 1e-4;
  double beta_end = 0.02;
  std::string beta_schedule = "squaredcos_cap_v2";  //!< or "linear", "scaled_linear"
  bool clip_sample = true;
  double clip_sample_range = 1.0;
  //! alpha_bar_t, t = 0..T-1, float32 as diffusers holds it: betas computed in double and
  //! rounded, alphas = 1 - betas in float, cumulative product accumulated in double.
  std::vector<float> alphas_cumprod;

  //! Fills alphas_cumprod from the other fields (std::invalid_argument on bad values).
  void compute();

  //! The inference timesteps, descending: DDPM and DDIM with diffusers' "leading" spacing,
  //! (0 .. steps - 1) * (T / steps) reversed. 1 <= steps <= T.
  std::vector<int> timesteps(int steps) const;

  //! One reverse step on n values: x_prev from the predicted noise eps at timestep t, whose
  //! successor in the timestep list is prev_t (-1 after the last). DDPM adds
  //! sqrt(variance) * noise when t > 0 (noise may be null only when t == 0); DDIM ignores noise.
  void step(Sampler sampler, const float* eps, int t, int prev_t, const float* sample, const float* noise,
            float* out, std::int64_t n) const;
};

}  // namespace keypose::nn
