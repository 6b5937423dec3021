#include "keypose/nn/predictor.hpp"

#include "../rng.hpp"

#include <cmath>
#include <limits>
#include <stdexcept>

#ifdef _OPENMP
#include <omp.h>
#endif

namespace keypose::nn {

// ------------------------------------------------------------------------------------------
// Statistics, parameterisation, noise
// ------------------------------------------------------------------------------------------

MinMax minmax_from_json(const Json& j, std::size_t dim) {
  MinMax s;
  s.low = j.at("low").as_numbers();
  s.high = j.at("high").as_numbers();
  s.min_range = j.number_or("min_range", 1e-6);
  if (s.low.size() != dim || s.high.size() != dim) {
    throw std::runtime_error(j.path() + ": low and high must hold " + std::to_string(dim) + " values, got " +
                             std::to_string(s.low.size()) + " and " + std::to_string(s.high.size()));
  }
  for (std::size_t d = 0; d < dim; ++d) {
    if (!std::isfinite(s.low[d]) || !std::isfinite(s.high[d]) || s.high[d] < s.low[d]) {
      throw std::runtime_error(j.path() + ": channel " + std::to_string(d) + " has low " +
                               std::to_string(s.low[d]) + " and high " + std::to_string(s.high[d]));
    }
  }
  if (!(s.min_range > 0.0)) throw std::runtime_error(j.path() + ".min_range must be positive");
  return s;
}

double ConsistencyParams::c_skip(double sigma) const {
  const double d = sigma - sigma_min;
  return sigma_data * sigma_data / (d * d + sigma_data * sigma_data);
}
double ConsistencyParams::c_out(double sigma) const {
  return (sigma - sigma_min) * sigma_data / std::sqrt(sigma * sigma + sigma_data * sigma_data);
}
double ConsistencyParams::c_in(double sigma) const {
  return 1.0 / std::sqrt(sigma * sigma + sigma_data * sigma_data);
}
double ConsistencyParams::c_noise(double sigma) const {
  return noise_embed_scale * std::log(sigma);
}

void gaussian_noise(std::uint64_t seed, std::uint64_t stream, float* out, std::size_t n) {
  using detail::splitmix64;
  std::uint64_t mix = seed;
  std::uint64_t state = splitmix64(mix) ^ (stream * 0xD1B54A32D192ED03ull + 0x8CB92BA72F3D8DD7ull);
  constexpr double kTwoPi = 6.283185307179586476925286766559;
  for (std::size_t i = 0; i < n; i += 2) {
    // u1 in (0, 1]: never log(0).
    const double u1 = (static_cast<double>(splitmix64(state) >> 11) + 1.0) * 0x1.0p-53;
    const double u2 = static_cast<double>(splitmix64(state) >> 11) * 0x1.0p-53;
    const double r = std::sqrt(-2.0 * std::log(u1));
    out[i] = static_cast<float>(r * std::cos(kTwoPi * u2));
    if (i + 1 < n) out[i + 1] = static_cast<float>(r * std::sin(kTwoPi * u2));
  }
}

// ------------------------------------------------------------------------------------------
// Loading
// ------------------------------------------------------------------------------------------

struct KeyposePredictor::Workspace {
  Tensor obs_n, h_obs, cond, film_out, scratch, scratch2, emb, h, y, x, x_hat, x_c, x_tilde, f;
};

struct KeyposePredictor::Conditioning {
  std::vector<Tensor> scale1;  // per block, (H,)
  std::vector<Tensor> shift;
  Tensor ones, zeros;  // the final layer norm: no modulation
  float c_skip = 0, c_out = 0, c_in = 0;
};

KeyposePredictor KeyposePredictor::load(const std::string& path) {
  return KeyposePredictor(read_weight_file(path));
}

KeyposePredictor::KeyposePredictor(const WeightFile& file)
    : header_text_(file.header_text), source_(file.source) {
  try {
    const Json& h = file.header;
    const std::string model = h.at("model").as_string();
    if (model != "keypose-consistency-predictor") {
      throw std::runtime_error("header.model is \"" + model + "\", not a keypose-consistency-predictor");
    }
    const Json& a = h.at("architecture");
    auto positive = [&](const char* key) {
      const std::int64_t v = a.at(key).as_int();
      if (v < 1 || v > (1 << 20)) {
        throw std::runtime_error(a.path() + "." + key + " must be a positive size, got " + std::to_string(v));
      }
      return static_cast<int>(v);
    };
    arch_.obs_dim = positive("obs_dim");
    arch_.keypose_dim = positive("keypose_dim");
    arch_.embed_dim = positive("embed_dim");
    arch_.hidden_dim = positive("hidden_dim");
    arch_.num_blocks = static_cast<int>(a.at("num_blocks").as_int());
    if (arch_.num_blocks < 0 || arch_.num_blocks > 64)
      throw std::runtime_error(a.path() + ".num_blocks out of range");
    arch_.fourier_dim = positive("fourier_dim");
    if (arch_.fourier_dim % 2 != 0 || arch_.fourier_dim < 2) {
      throw std::runtime_error(a.path() + ".fourier_dim must be even and >= 2");
    }
    arch_.fourier_max_freq = a.at("fourier_max_freq").as_number();
    if (!(std::isfinite(arch_.fourier_max_freq) && arch_.fourier_max_freq > 0)) {
      throw std::runtime_error(a.path() + ".fourier_max_freq must be a positive number");
    }
    arch_.num_stages = positive("num_stages");
    try {
      arch_.activation = kernels::activation_from_name(a.at("activation").as_string());
    } catch (const std::invalid_argument& e) {
      throw std::runtime_error(a.path() + ".activation: " + e.what());
    }
    arch_.layer_norm_eps = static_cast<float>(a.at("layer_norm_eps").as_number());
    if (!(std::isfinite(arch_.layer_norm_eps) && arch_.layer_norm_eps > 0)) {
      throw std::runtime_error(a.path() + ".layer_norm_eps must be a positive number");
    }

    const Json& c = h.at("consistency");
    cm_.sigma_min = c.at("sigma_min").as_number();
    cm_.sigma_max = c.at("sigma_max").as_number();
    cm_.sigma_data = c.at("sigma_data").as_number();
    cm_.noise_embed_scale = c.at("noise_embed_scale").as_number();
    cm_.confidence_sigma = c.at("confidence_sigma").as_number();
    if (!(cm_.sigma_min > 0 && cm_.sigma_max > cm_.sigma_min && cm_.sigma_data > 0 &&
          cm_.confidence_sigma > cm_.sigma_min && cm_.confidence_sigma <= cm_.sigma_max)) {
      throw std::runtime_error(c.path() +
                               ": need 0 < sigma_min < confidence_sigma <= sigma_max and sigma_data > 0");
    }
    const Json& n = h.at("normaliser");
    obs_stats_ = minmax_from_json(n.at("observation"), static_cast<std::size_t>(arch_.obs_dim));
    kp_stats_ = minmax_from_json(n.at("keypose"), static_cast<std::size_t>(arch_.keypose_dim));
  } catch (const WeightFileError&) {
    throw;
  } catch (const std::exception& e) {
    throw WeightFileError(file.source + ": " + e.what());
  }

  WeightRegistry w(file);
  const int E = arch_.embed_dim, H = arch_.hidden_dim, D = arch_.keypose_dim;
  obs_encoder_ = Mlp::load(w, "obs_encoder", {arch_.obs_dim, E, E}, arch_.activation);
  noise_mlp_ = Mlp::load(w, "noise_mlp", {arch_.fourier_dim, E, E}, arch_.activation);
  stage_head_ = Mlp::load(w, "stage_head", {E, E, arch_.num_stages}, arch_.activation);
  in_proj_ = Linear::load(w, "in_proj", D, H);
  for (int b = 0; b < arch_.num_blocks; ++b) {
    film_.push_back(Linear::load(w, "blocks." + std::to_string(b) + ".film", E, 2 * H));
    block_linear_.push_back(Linear::load(w, "blocks." + std::to_string(b) + ".linear", H, H));
  }
  out_proj_ = Linear::load(w, "out_proj", H, D);
  w.require_all_used();
  parameters_ = w.parameters_used();

  Workspace ws;
  noise_features(cm_.sigma_max, h_sigma_max_, ws, false);
  noise_features(cm_.confidence_sigma, h_sigma_conf_, ws, false);
  noise_features(cm_.sigma_max, h_sigma_max_ref_, ws, true);
  noise_features(cm_.confidence_sigma, h_sigma_conf_ref_, ws, true);
}

// ------------------------------------------------------------------------------------------
// Forward pieces
// ------------------------------------------------------------------------------------------

void KeyposePredictor::normalise_observations(const double* in, float* out, std::int64_t rows) const {
  const int d = arch_.obs_dim;
  for (std::int64_t r = 0; r < rows; ++r) {
    for (int j = 0; j < d; ++j) {
      out[r * d + j] = static_cast<float>((in[r * d + j] - obs_stats_.centre(j)) / obs_stats_.half_range(j));
    }
  }
}

void KeyposePredictor::denormalise_keyposes(const float* in, double* out, std::int64_t rows) const {
  const int d = arch_.keypose_dim;
  for (std::int64_t r = 0; r < rows; ++r) {
    for (int j = 0; j < d; ++j) {
      out[r * d + j] = static_cast<double>(in[r * d + j]) * kp_stats_.half_range(j) + kp_stats_.centre(j);
    }
  }
}

void KeyposePredictor::noise_features(double sigma, Tensor& h_sigma, Workspace& ws, bool reference) const {
  ws.emb.resize({1, arch_.fourier_dim});
  sinusoidal_embedding(cm_.c_noise(sigma), arch_.fourier_dim, arch_.fourier_max_freq, ws.emb.data());
  noise_mlp_.forward(ws.emb.data(), arch_.fourier_dim, h_sigma, ws.scratch, 1, reference);
}

void KeyposePredictor::encode(const double* obs, Tensor& h_obs, Workspace& ws, bool reference) const {
  ws.obs_n.resize({1, arch_.obs_dim});
  normalise_observations(obs, ws.obs_n.data(), 1);
  obs_encoder_.forward(ws.obs_n.data(), arch_.obs_dim, h_obs, ws.scratch, 1, reference);
}

void KeyposePredictor::condition(const float* h_obs, double sigma, const float* h_sigma, Conditioning& c,
                                 Workspace& ws, bool reference) const {
  const int E = arch_.embed_dim, H = arch_.hidden_dim;
  ws.cond.resize({1, E});
  for (int j = 0; j < E; ++j) ws.cond[j] = h_obs[j] + h_sigma[j];
  if (reference)
    kernels::activate_ref(arch_.activation, ws.cond.data(), E);
  else
    kernels::activate(arch_.activation, ws.cond.data(), E);
  c.scale1.resize(static_cast<std::size_t>(arch_.num_blocks));
  c.shift.resize(static_cast<std::size_t>(arch_.num_blocks));
  ws.film_out.resize({1, 2 * H});
  for (int b = 0; b < arch_.num_blocks; ++b) {
    film_[static_cast<std::size_t>(b)].forward(ws.cond.data(), E, ws.film_out.data(), 2 * H, 1, reference);
    Tensor& s1 = c.scale1[static_cast<std::size_t>(b)];
    Tensor& t = c.shift[static_cast<std::size_t>(b)];
    s1.resize({H});
    t.resize({H});
    for (int j = 0; j < H; ++j) {
      s1[j] = 1.0f + ws.film_out[j];
      t[j] = ws.film_out[H + j];
    }
  }
  if (c.ones.numel() != H) {
    c.ones = Tensor({H});
    c.ones.fill(1.0f);
    c.zeros = Tensor({H});
  }
  c.c_skip = static_cast<float>(cm_.c_skip(sigma));
  c.c_out = static_cast<float>(cm_.c_out(sigma));
  c.c_in = static_cast<float>(cm_.c_in(sigma));
}

void KeyposePredictor::consistency_fn(const float* x, int n, double /*sigma*/, const Conditioning& c,
                                      float* out, Workspace& ws, bool reference) const {
  const int H = arch_.hidden_dim, D = arch_.keypose_dim;
  const float eps = arch_.layer_norm_eps;
  ws.x.resize({n, D});
  for (std::int64_t i = 0; i < static_cast<std::int64_t>(n) * D; ++i) ws.x[i] = c.c_in * x[i];
  ws.h.resize({n, H});
  ws.y.resize({n, H});
  in_proj_.forward(ws.x.data(), D, ws.h.data(), H, n, reference);
  for (int b = 0; b < arch_.num_blocks; ++b) {
    const auto bi = static_cast<std::size_t>(b);
    if (reference) {
      kernels::film_norm_act_ref(ws.h.data(), H, c.scale1[bi].data(), c.shift[bi].data(), ws.y.data(), H, n,
                                 H, eps, arch_.activation);
    } else {
      kernels::film_norm_act(ws.h.data(), H, c.scale1[bi].data(), c.shift[bi].data(), ws.y.data(), H, n, H,
                             eps, arch_.activation);
    }
    block_linear_[bi].forward_accumulate(ws.y.data(), H, ws.h.data(), H, n, reference);
  }
  if (reference) {
    kernels::film_norm_act_ref(ws.h.data(), H, c.ones.data(), c.zeros.data(), ws.y.data(), H, n, H, eps,
                               arch_.activation);
  } else {
    kernels::film_norm_act(ws.h.data(), H, c.ones.data(), c.zeros.data(), ws.y.data(), H, n, H, eps,
                           arch_.activation);
  }
  ws.f.resize({n, D});
  out_proj_.forward(ws.y.data(), H, ws.f.data(), D, n, reference);
  for (std::int64_t i = 0; i < static_cast<std::int64_t>(n) * D; ++i)
    out[i] = c.c_skip * x[i] + c.c_out * ws.f[i];
}

void KeyposePredictor::check_obs(const double* obs, int batch) const {
  if (batch < 1) throw std::invalid_argument("predictor: need at least one observation");
  for (std::int64_t i = 0; i < static_cast<std::int64_t>(batch) * arch_.obs_dim; ++i) {
    if (!std::isfinite(obs[i])) {
      throw std::invalid_argument("predictor: observation " + std::to_string(i / arch_.obs_dim) +
                                  ", column " + std::to_string(i % arch_.obs_dim) + " is not finite");
    }
  }
}

namespace {

// Runs body(b) for every observation, in parallel when there are several; the first error
// is rethrown after the loop (exceptions must not leave an OpenMP region).
template <typename Body>
void for_each_observation(int batch, int threads, Body body) {
  std::string error;
#ifdef _OPENMP
  const int t = threads > 0 ? threads : omp_get_max_threads();
#pragma omp parallel for schedule(static) num_threads(t) if (batch > 1 && t > 1)
#endif
  for (int b = 0; b < batch; ++b) {
    try {
      body(b);
    } catch (const std::exception& e) {
#ifdef _OPENMP
#pragma omp critical(keypose_nn_error)
#endif
      if (error.empty()) error = e.what();
    }
  }
  (void)threads;
  if (!error.empty()) throw std::runtime_error(error);
}

}  // namespace

// ------------------------------------------------------------------------------------------
// Public calls
// ------------------------------------------------------------------------------------------

Prediction KeyposePredictor::sample_with_noise(const double* obs, int batch, int candidates, const float* z,
                                               const float* eps, bool reference) const {
  check_obs(obs, batch);
  if (candidates < 1) throw std::invalid_argument("predictor: need at least one candidate");
  const int D = arch_.keypose_dim, S = arch_.num_stages;
  Prediction p;
  p.batch = batch;
  p.candidates = candidates;
  p.keyposes = Tensor({batch, candidates, D});
  p.keyposes_normalised = Tensor({batch, candidates, D});
  p.confidence = Tensor({batch, candidates});
  p.stage_logits = Tensor({batch, S});
  p.stage.assign(static_cast<std::size_t>(batch), 0);
  const std::int64_t per_obs = static_cast<std::int64_t>(candidates) * D;
  const float sigma_c = static_cast<float>(cm_.confidence_sigma);
  const float sigma_max = static_cast<float>(cm_.sigma_max);

  for_each_observation(batch, threads_, [&](int b) {
    Workspace ws;
    Conditioning cond;
    encode(obs + static_cast<std::int64_t>(b) * arch_.obs_dim, ws.h_obs, ws, reference);
    Tensor logits;
    stage_head_.forward(ws.h_obs.data(), arch_.embed_dim, logits, ws.scratch2, 1, reference);
    float* out_logits = p.stage_logits.row(b);
    int best = 0;
    for (int s = 0; s < S; ++s) {
      out_logits[s] = logits[s];
      if (logits[s] > logits[best]) best = s;
    }
    p.stage[static_cast<std::size_t>(b)] = best;

    // One step from pure noise.
    const float* zb = z + b * per_obs;
    Tensor x_t({candidates, D});
    for (std::int64_t i = 0; i < per_obs; ++i) x_t[i] = sigma_max * zb[i];
    condition(ws.h_obs.data(), cm_.sigma_max, (reference ? h_sigma_max_ref_ : h_sigma_max_).data(), cond, ws,
              reference);
    float* x_hat = p.keyposes_normalised.row(b);
    consistency_fn(x_t.data(), candidates, cm_.sigma_max, cond, x_hat, ws, reference);

    // Confidence: re-noise to sigma_c, denoise once, measure how far the candidate moved.
    const float* eb = eps + b * per_obs;
    for (std::int64_t i = 0; i < per_obs; ++i) x_t[i] = x_hat[i] + sigma_c * eb[i];
    condition(ws.h_obs.data(), cm_.confidence_sigma, (reference ? h_sigma_conf_ref_ : h_sigma_conf_).data(),
              cond, ws, reference);
    ws.x_tilde.resize({candidates, D});
    consistency_fn(x_t.data(), candidates, cm_.confidence_sigma, cond, ws.x_tilde.data(), ws, reference);
    float* conf = p.confidence.row(b);
    for (int i = 0; i < candidates; ++i) {
      double sq = 0.0;
      for (int d = 0; d < D; ++d) {
        const double diff = static_cast<double>(ws.x_tilde[i * D + d]) - x_hat[i * D + d];
        sq += diff * diff;
      }
      conf[i] = static_cast<float>(-std::sqrt(sq));
    }
    std::vector<double> world(static_cast<std::size_t>(per_obs));
    denormalise_keyposes(x_hat, world.data(), candidates);
    float* out = p.keyposes.row(b);
    for (std::int64_t i = 0; i < per_obs; ++i)
      out[i] = static_cast<float>(world[static_cast<std::size_t>(i)]);
  });
  return p;
}

Prediction KeyposePredictor::sample(const double* obs, int batch, int candidates, std::uint64_t seed,
                                    bool reference) const {
  check_obs(obs, batch);
  if (candidates < 1) throw std::invalid_argument("predictor: need at least one candidate");
  const std::size_t per_obs = static_cast<std::size_t>(candidates) * arch_.keypose_dim;
  std::vector<float> z(per_obs * batch), eps(per_obs * batch);
  for (int b = 0; b < batch; ++b) {
    gaussian_noise(seed, 2ull * b, z.data() + b * per_obs, per_obs);
    gaussian_noise(seed, 2ull * b + 1, eps.data() + b * per_obs, per_obs);
  }
  return sample_with_noise(obs, batch, candidates, z.data(), eps.data(), reference);
}

Tensor KeyposePredictor::denoise(const double* obs, int batch, const float* x, int candidates, double sigma,
                                 bool reference) const {
  check_obs(obs, batch);
  if (candidates < 1) throw std::invalid_argument("predictor: need at least one candidate");
  if (!(sigma >= cm_.sigma_min) || !std::isfinite(sigma)) {
    throw std::invalid_argument("predictor: sigma must be finite and at least sigma_min = " +
                                std::to_string(cm_.sigma_min));
  }
  const int D = arch_.keypose_dim;
  Tensor out({batch, candidates, D});
  const std::int64_t per_obs = static_cast<std::int64_t>(candidates) * D;
  for_each_observation(batch, threads_, [&](int b) {
    Workspace ws;
    Conditioning cond;
    encode(obs + static_cast<std::int64_t>(b) * arch_.obs_dim, ws.h_obs, ws, reference);
    Tensor h_sigma;
    noise_features(sigma, h_sigma, ws, reference);
    condition(ws.h_obs.data(), sigma, h_sigma.data(), cond, ws, reference);
    consistency_fn(x + b * per_obs, candidates, sigma, cond, out.row(b), ws, reference);
  });
  return out;
}

Tensor KeyposePredictor::stage_logits(const double* obs, int batch, bool reference) const {
  check_obs(obs, batch);
  Tensor out({batch, arch_.num_stages});
  for_each_observation(batch, threads_, [&](int b) {
    Workspace ws;
    encode(obs + static_cast<std::int64_t>(b) * arch_.obs_dim, ws.h_obs, ws, reference);
    Tensor logits;
    stage_head_.forward(ws.h_obs.data(), arch_.embed_dim, logits, ws.scratch2, 1, reference);
    for (int s = 0; s < arch_.num_stages; ++s) out.row(b)[s] = logits[s];
  });
  return out;
}

double KeyposePredictor::flops(int batch, int candidates) const {
  double per_obs = obs_encoder_.flops(1) + stage_head_.flops(1);
  for (const Linear& f : film_) per_obs += 2.0 * f.flops(1);  // two noise levels
  double per_pass = in_proj_.flops(candidates) + out_proj_.flops(candidates);
  for (const Linear& l : block_linear_) per_pass += l.flops(candidates);
  per_obs += 2.0 * per_pass;
  return per_obs * batch;
}

}  // namespace keypose::nn
