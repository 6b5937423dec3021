#include "keypose/nn/scheduler.hpp"

#include <algorithm>
#include <cmath>
#include <stdexcept>

namespace keypose::nn {

Sampler sampler_from_name(const std::string& name) {
  if (name == "ddpm") return Sampler::DDPM;
  if (name == "ddim") return Sampler::DDIM;
  throw std::invalid_argument("unknown sampler '" + name + "' (expected ddpm or ddim)");
}

const char* sampler_name(Sampler s) {
  return s == Sampler::DDPM ? "ddpm" : "ddim";
}

void NoiseSchedule::compute() {
  const int T = num_train_timesteps;
  if (T < 1 || T > 100000) throw std::invalid_argument("num_train_timesteps must be in 1..100000");
  if (!(clip_sample_range > 0)) throw std::invalid_argument("clip_sample_range must be positive");
  std::vector<float> betas(static_cast<std::size_t>(T));
  if (beta_schedule == "squaredcos_cap_v2") {
    // Nichol & Dhariwal's cosine schedule (diffusers' betas_for_alpha_bar, max_beta 0.999).
    constexpr double kPi = 3.14159265358979323846;
    auto alpha_bar = [](double t) {
      const double c = std::cos((t + 0.008) / 1.008 * kPi / 2.0);
      return c * c;
    };
    for (int i = 0; i < T; ++i) {
      const double b =
          1.0 - alpha_bar(static_cast<double>(i + 1) / T) / alpha_bar(static_cast<double>(i) / T);
      betas[static_cast<std::size_t>(i)] = static_cast<float>(std::min(b, 0.999));
    }
  } else if (beta_schedule == "linear" || beta_schedule == "scaled_linear") {
    const bool scaled = beta_schedule == "scaled_linear";
    const double a = scaled ? std::sqrt(beta_start) : beta_start;
    const double b = scaled ? std::sqrt(beta_end) : beta_end;
    for (int i = 0; i < T; ++i) {
      const double v = T == 1 ? a : a + (b - a) * i / (T - 1);
      betas[static_cast<std::size_t>(i)] = static_cast<float>(scaled ? v * v : v);
    }
  } else {
    throw std::invalid_argument("unknown beta_schedule '" + beta_schedule +
                                "' (expected squaredcos_cap_v2, linear or scaled_linear)");
  }
  alphas_cumprod.resize(static_cast<std::size_t>(T));
  double product = 1.0;
  for (int i = 0; i < T; ++i) {
    product *= static_cast<double>(1.0f - betas[static_cast<std::size_t>(i)]);
    alphas_cumprod[static_cast<std::size_t>(i)] = static_cast<float>(product);
  }
}

std::vector<int> NoiseSchedule::timesteps(int steps) const {
  if (steps < 1 || steps > num_train_timesteps) {
    throw std::invalid_argument("sampling steps must be in 1.." + std::to_string(num_train_timesteps) +
                                ", got " + std::to_string(steps));
  }
  const int ratio = num_train_timesteps / steps;
  std::vector<int> t(static_cast<std::size_t>(steps));
  for (int i = 0; i < steps; ++i) t[static_cast<std::size_t>(i)] = (steps - 1 - i) * ratio;
  return t;
}

void NoiseSchedule::step(Sampler sampler, const float* eps, int t, int prev_t, const float* sample,
                         const float* noise, float* out, std::int64_t n) const {
  if (t < 0 || t >= num_train_timesteps || prev_t >= t || prev_t < -1) {
    throw std::invalid_argument("scheduler step: bad timesteps t " + std::to_string(t) + ", prev " +
                                std::to_string(prev_t));
  }
  if (sampler == Sampler::DDPM && t > 0 && noise == nullptr) {
    throw std::invalid_argument("scheduler step: DDPM needs noise when t > 0");
  }
  // float32 throughout, in diffusers' order of operations (this file is compiled without FMA
  // contraction), so that the steps agree to a few float32 ulps.
  const float a_t = alphas_cumprod[static_cast<std::size_t>(t)];
  const float a_prev = prev_t >= 0 ? alphas_cumprod[static_cast<std::size_t>(prev_t)] : 1.0f;
  const float beta_t = 1.0f - a_t, beta_prev = 1.0f - a_prev;
  const float sqrt_a_t = std::sqrt(a_t), sqrt_beta_t = std::sqrt(beta_t);
  const float r = static_cast<float>(clip_sample_range);
  auto x0_of = [&](std::int64_t i) {
    float x0 = (sample[i] - sqrt_beta_t * eps[i]) / sqrt_a_t;
    return clip_sample ? std::clamp(x0, -r, r) : x0;
  };
  if (sampler == Sampler::DDIM) {
    // x_prev = sqrt(a_prev) x0 + sqrt(1 - a_prev) eps (eta = 0; eps is not re-derived after clipping).
    const float ca = std::sqrt(a_prev), cb = std::sqrt(1.0f - a_prev);
    for (std::int64_t i = 0; i < n; ++i) out[i] = ca * x0_of(i) + cb * eps[i];
    return;
  }
  // DDPM (Ho et al. 2020, eq. 7): posterior mean from x0 and x_t, plus the fixed_small noise.
  const float alpha_t = a_t / a_prev, cur_beta = 1.0f - alpha_t;
  const float c_x0 = std::sqrt(a_prev) * cur_beta / beta_t;
  const float c_xt = std::sqrt(alpha_t) * beta_prev / beta_t;
  const float sigma = t > 0 ? std::sqrt(std::max(beta_prev / beta_t * cur_beta, 1e-20f)) : 0.0f;
  for (std::int64_t i = 0; i < n; ++i) {
    float x = c_x0 * x0_of(i) + c_xt * sample[i];
    if (t > 0) x = x + sigma * noise[i];
    out[i] = x;
  }
}

}  // namespace keypose::nn
