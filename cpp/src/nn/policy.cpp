#include "keypose/nn/policy.hpp"

#include <algorithm>
#include <cmath>
#include <cstring>
#include <stdexcept>

#ifdef _OPENMP
#include <omp.h>
#endif

namespace keypose::nn {

namespace {

constexpr const char* kPolicyModel = "keypose-diffusion-policy";

//! A Linear layer made of rows [row0, row0 + rows) of a stacked projection (PyTorch's
//! in_proj_weight holds q, k and v one above the other).
Linear linear_rows(const Tensor& weight, const Tensor& bias, int row0, int rows) {
  const int in = static_cast<int>(weight.dim(1));
  Linear l;
  l.in = in;
  l.out = rows;
  l.weight = Tensor({rows, in}, weight.data() + static_cast<std::ptrdiff_t>(row0) * in);
  l.bias = Tensor({rows}, bias.data() + row0);
  l.packed = kernels::pack_linear(l.weight.data(), l.bias.data(), rows, in);
  return l;
}

//! diffusion_policy's SinusoidalPosEmb: [sin(t f_i), cos(t f_i)], f_i = 10000^(-i / (h - 1)).
void time_embedding(int t, int dim, float* out) {
  const int half = dim / 2;
  const double scale = std::log(10000.0) / (half - 1);
  for (int i = 0; i < half; ++i) {
    const double arg = static_cast<double>(t) * std::exp(static_cast<double>(i) * -scale);
    out[i] = static_cast<float>(std::sin(arg));
    out[half + i] = static_cast<float>(std::cos(arg));
  }
}

int positive(const Json& a, const char* key, int max = 1 << 20) {
  const std::int64_t v = a.at(key).as_int();
  if (v < 1 || v > max) {
    throw std::runtime_error(a.path() + "." + key + " must be in 1.." + std::to_string(max) + ", got " +
                             std::to_string(v));
  }
  return static_cast<int>(v);
}

}  // namespace

struct DiffusionPolicy::Workspace {
  Tensor x, h, qkv, att, q, ff, mem_in, mem_hidden;
};

DiffusionPolicy DiffusionPolicy::load(const std::string& path) {
  return DiffusionPolicy(read_weight_file(path));
}

DiffusionPolicy::DiffusionPolicy(const WeightFile& file)
    : header_text_(file.header_text), source_(file.source) {
  try {
    const Json& h = file.header;
    const std::string model = h.at("model").as_string();
    if (model != kPolicyModel)
      throw std::runtime_error("header.model is \"" + model + "\", not a " + kPolicyModel);
    const Json& a = h.at("architecture");
    const std::string kind = a.at("kind").as_string();
    if (kind != "dp" && kind != "kp") throw std::runtime_error(a.path() + ".kind must be \"dp\" or \"kp\"");
    arch_.keypose_conditioned = kind == "kp";
    arch_.obs_dim = positive(a, "obs_dim");
    arch_.keypose_dim = positive(a, "keypose_dim");
    arch_.action_dim = positive(a, "action_dim");
    arch_.horizon = positive(a, "horizon", 4096);
    arch_.n_obs_steps = positive(a, "n_obs_steps", 4096);
    arch_.n_action_steps = positive(a, "n_action_steps", 4096);
    arch_.n_layer = positive(a, "n_layer", 256);
    arch_.n_head = positive(a, "n_head", 1024);
    arch_.n_emb = positive(a, "n_emb");
    arch_.layer_norm_eps = static_cast<float>(a.at("layer_norm_eps").as_number());
    if (!(std::isfinite(arch_.layer_norm_eps) && arch_.layer_norm_eps > 0)) {
      throw std::runtime_error(a.path() + ".layer_norm_eps must be a positive number");
    }
    if (arch_.n_emb % arch_.n_head != 0 || arch_.n_emb < 4) {
      throw std::runtime_error(a.path() + ": n_emb must be a multiple of n_head and at least 4");
    }
    if (arch_.action_start() + arch_.n_action_steps > arch_.horizon) {
      throw std::runtime_error(a.path() + ": n_obs_steps - 1 + n_action_steps exceeds the horizon");
    }
    if (a.at("cond_dim").as_int() != arch_.cond_dim()) {
      throw std::runtime_error(a.path() + ".cond_dim is " + std::to_string(a.at("cond_dim").as_int()) +
                               ", expected " + std::to_string(arch_.cond_dim()) + " for kind \"" + kind +
                               "\"");
    }
    for (const char* key : {"activation", "encoder_activation"}) {
      const std::string want = std::string(key) == "activation" ? "gelu" : "mish";
      if (a.at(key).as_string() != want)
        throw std::runtime_error(a.path() + "." + key + " must be \"" + want + "\"");
    }
    if (!a.at("causal_attn").as_bool()) throw std::runtime_error(a.path() + ".causal_attn must be true");

    const Json& s = h.at("scheduler");
    schedule_.num_train_timesteps = positive(s, "num_train_timesteps", 100000);
    schedule_.beta_start = s.at("beta_start").as_number();
    schedule_.beta_end = s.at("beta_end").as_number();
    schedule_.beta_schedule = s.at("beta_schedule").as_string();
    schedule_.clip_sample = s.at("clip_sample").as_bool();
    schedule_.clip_sample_range = s.at("clip_sample_range").as_number();
    if (s.at("prediction_type").as_string() != "epsilon" ||
        s.at("variance_type").as_string() != "fixed_small") {
      throw std::runtime_error(s.path() +
                               ": only prediction_type \"epsilon\" with variance_type \"fixed_small\"");
    }
    try {
      schedule_.compute();
    } catch (const std::invalid_argument& e) {
      throw std::runtime_error(s.path() + ": " + e.what());
    }
    // The header carries diffusers' own schedule: a mismatch means another formula.
    const std::vector<double> stored = s.at("alphas_cumprod").as_numbers();
    if (stored.size() != schedule_.alphas_cumprod.size()) {
      throw std::runtime_error(s.path() + ".alphas_cumprod holds " + std::to_string(stored.size()) +
                               " values, expected " + std::to_string(schedule_.alphas_cumprod.size()));
    }
    for (std::size_t i = 0; i < stored.size(); ++i) {
      if (!(std::fabs(stored[i] - schedule_.alphas_cumprod[i]) <= 1e-6)) {
        throw std::runtime_error(s.path() + ".alphas_cumprod[" + std::to_string(i) + "] is " +
                                 std::to_string(stored[i]) + " but the schedule gives " +
                                 std::to_string(schedule_.alphas_cumprod[i]));
      }
    }
    const Json& n = h.at("normaliser");
    obs_stats_ = minmax_from_json(n.at("observation"), static_cast<std::size_t>(arch_.obs_dim));
    action_stats_ = minmax_from_json(n.at("action"), static_cast<std::size_t>(arch_.action_dim));
    if (arch_.keypose_conditioned) {
      kp_stats_ = minmax_from_json(n.at("keypose"), static_cast<std::size_t>(arch_.keypose_dim));
    }
  } catch (const WeightFileError&) {
    throw;
  } catch (const std::exception& e) {
    throw WeightFileError(file.source + ": " + e.what());
  }

  WeightRegistry w(file);
  const int E = arch_.n_emb, H = arch_.horizon, To = arch_.n_obs_steps;
  const float ln_eps = arch_.layer_norm_eps;
  input_emb_ = Linear::load(w, "input_emb", arch_.action_dim, E);
  pos_emb_ = w.get("pos_emb", {1, H, E});
  cond_obs_emb_ = Linear::load(w, "cond_obs_emb", arch_.cond_dim(), E);
  cond_pos_emb_ = w.get("cond_pos_emb", {1, 1 + To, E});
  enc1_ = Linear::load(w, "encoder.0", E, 4 * E);
  enc2_ = Linear::load(w, "encoder.2", 4 * E, E);
  for (int l = 0; l < arch_.n_layer; ++l) {
    const std::string p = "decoder.layers." + std::to_string(l) + ".";
    Layer L;
    L.norm1 = LayerNorm::load(w, p + "norm1", E, ln_eps, true);
    L.norm2 = LayerNorm::load(w, p + "norm2", E, ln_eps, true);
    L.norm3 = LayerNorm::load(w, p + "norm3", E, ln_eps, true);
    L.self_qkv = linear_rows(w.get(p + "self_attn.in_proj_weight", {3 * E, E}),
                             w.get(p + "self_attn.in_proj_bias", {3 * E}), 0, 3 * E);
    L.self_out = Linear::load(w, p + "self_attn.out_proj", E, E);
    const Tensor& cw = w.get(p + "multihead_attn.in_proj_weight", {3 * E, E});
    const Tensor& cb = w.get(p + "multihead_attn.in_proj_bias", {3 * E});
    L.cross_q = linear_rows(cw, cb, 0, E);
    L.cross_kv = linear_rows(cw, cb, E, 2 * E);
    L.cross_out = Linear::load(w, p + "multihead_attn.out_proj", E, E);
    L.linear1 = Linear::load(w, p + "linear1", E, 4 * E);
    L.linear2 = Linear::load(w, p + "linear2", 4 * E, E);
    layers_.push_back(std::move(L));
  }
  ln_f_ = LayerNorm::load(w, "ln_f", E, ln_eps, true);
  head_ = Linear::load(w, "head", E, arch_.action_dim);
  w.require_all_used();
  parameters_ = w.parameters_used();

  for (int i = 0; i < H; ++i) {
    self_limit_.push_back(i + 1);
    memory_limit_.push_back(std::min(i + 2, 1 + To));
  }
  // Keys and values of the time row of the memory, for every timestep (fast path).
  Workspace ws;
  Tensor row({1, E});
  time_kv_.assign(static_cast<std::size_t>(arch_.n_layer), Tensor({schedule_.num_train_timesteps, 2 * E}));
  for (int t = 0; t < schedule_.num_train_timesteps; ++t) {
    time_memory(t, row.data(), ws, false);
    for (int l = 0; l < arch_.n_layer; ++l) {
      layers_[static_cast<std::size_t>(l)].cross_kv.forward(
          row.data(), E, time_kv_[static_cast<std::size_t>(l)].row(t), 2 * E, 1, false);
    }
  }
}

double DiffusionPolicy::flops_per_step() const {
  const double E = arch_.n_emb, H = arch_.horizon, S = 1 + arch_.n_obs_steps, Da = arch_.action_dim;
  const double layer = 2 * H * E * (3 * E + E + E + E + 8 * E) + 4 * H * H * E + 4 * H * S * E;
  return 2 * H * Da * E + arch_.n_layer * layer + 2 * H * E * Da;
}

// ------------------------------------------------------------------------------------------
// Memory
// ------------------------------------------------------------------------------------------

void DiffusionPolicy::encode_memory(const float* in, int rows, float* out, Workspace& ws,
                                    bool reference) const {
  const int E = arch_.n_emb;
  ws.mem_hidden.resize({rows, 4 * E});
  enc1_.forward(in, E, ws.mem_hidden.data(), 4 * E, rows, reference);
  if (reference) {
    kernels::activate_ref(kernels::Activation::Mish, ws.mem_hidden.data(), ws.mem_hidden.numel());
  } else {
    kernels::activate(kernels::Activation::Mish, ws.mem_hidden.data(), ws.mem_hidden.numel());
  }
  enc2_.forward(ws.mem_hidden.data(), 4 * E, out, E, rows, reference);
}

void DiffusionPolicy::time_memory(int t, float* memory, Workspace& ws, bool reference) const {
  const int E = arch_.n_emb;
  ws.mem_in.resize({1, E});
  time_embedding(t, E, ws.mem_in.data());
  for (int j = 0; j < E; ++j) ws.mem_in[j] += cond_pos_emb_[j];
  encode_memory(ws.mem_in.data(), 1, memory, ws, reference);
}

void DiffusionPolicy::observation_memory(const float* cond, float* memory, Workspace& ws,
                                         bool reference) const {
  const int E = arch_.n_emb, To = arch_.n_obs_steps;
  ws.mem_in.resize({To, E});
  cond_obs_emb_.forward(cond, arch_.cond_dim(), ws.mem_in.data(), E, To, reference);
  for (int s = 0; s < To; ++s) {
    for (int j = 0; j < E; ++j) ws.mem_in.at(s, j) += cond_pos_emb_[static_cast<std::int64_t>(1 + s) * E + j];
  }
  encode_memory(ws.mem_in.data(), To, memory, ws, reference);
}

void DiffusionPolicy::memory_kv(const float* memory, int batch, std::vector<Tensor>& kv,
                                bool reference) const {
  const int E = arch_.n_emb, S = 1 + arch_.n_obs_steps;
  kv.resize(layers_.size());
  for (std::size_t l = 0; l < layers_.size(); ++l) {
    kv[l].resize({batch, S, 2 * E});
    layers_[l].cross_kv.forward(memory, E, kv[l].data(), 2 * E, batch * S, reference);
  }
}

// ------------------------------------------------------------------------------------------
// The denoiser
// ------------------------------------------------------------------------------------------

void DiffusionPolicy::decoder(const float* x_in, int batch, const std::vector<Tensor>& kv, float* eps,
                              Workspace& ws, bool reference) const {
  const int E = arch_.n_emb, H = arch_.horizon, S = 1 + arch_.n_obs_steps, M = batch * H;
  const int heads = arch_.n_head, dh = E / heads;
  auto attention = reference ? kernels::attention_ref : kernels::attention;
  ws.x.resize({M, E});
  ws.h.resize({M, E});
  ws.qkv.resize({M, 3 * E});
  ws.att.resize({M, E});
  ws.q.resize({M, E});
  ws.ff.resize({M, 4 * E});
  input_emb_.forward(x_in, arch_.action_dim, ws.x.data(), E, M, reference);
  for (int r = 0; r < M; ++r) {
    const float* pe = pos_emb_.data() + static_cast<std::ptrdiff_t>(r % H) * E;
    float* xr = ws.x.row(r);
    for (int j = 0; j < E; ++j) xr[j] += pe[j];
  }
  for (std::size_t l = 0; l < layers_.size(); ++l) {
    const Layer& L = layers_[l];
    L.norm1.forward(ws.x.data(), E, ws.h.data(), E, M, reference);
    L.self_qkv.forward(ws.h.data(), E, ws.qkv.data(), 3 * E, M, reference);
    for (int b = 0; b < batch; ++b) {
      const float* q = ws.qkv.row(static_cast<std::int64_t>(b) * H);
      attention(q, 3 * E, q + E, 3 * E, q + 2 * E, 3 * E, ws.att.row(static_cast<std::int64_t>(b) * H), E, H,
                H, heads, dh, self_limit_.data());
    }
    L.self_out.forward_accumulate(ws.att.data(), E, ws.x.data(), E, M, reference);

    L.norm2.forward(ws.x.data(), E, ws.h.data(), E, M, reference);
    L.cross_q.forward(ws.h.data(), E, ws.q.data(), E, M, reference);
    for (int b = 0; b < batch; ++b) {
      const float* m = kv[l].data() + static_cast<std::ptrdiff_t>(b) * S * 2 * E;
      attention(ws.q.row(static_cast<std::int64_t>(b) * H), E, m, 2 * E, m + E, 2 * E,
                ws.att.row(static_cast<std::int64_t>(b) * H), E, H, S, heads, dh, memory_limit_.data());
    }
    L.cross_out.forward_accumulate(ws.att.data(), E, ws.x.data(), E, M, reference);

    L.norm3.forward(ws.x.data(), E, ws.h.data(), E, M, reference);
    L.linear1.forward(ws.h.data(), E, ws.ff.data(), 4 * E, M, reference);
    if (reference) {
      kernels::activate_ref(kernels::Activation::GELU, ws.ff.data(), ws.ff.numel());
    } else {
      kernels::activate(kernels::Activation::GELU, ws.ff.data(), ws.ff.numel());
    }
    L.linear2.forward_accumulate(ws.ff.data(), 4 * E, ws.x.data(), E, M, reference);
  }
  ln_f_.forward(ws.x.data(), E, ws.h.data(), E, M, reference);
  head_.forward(ws.h.data(), E, eps, arch_.action_dim, M, reference);
}

Tensor DiffusionPolicy::predict_noise(const float* x, int timestep, const float* cond, int batch,
                                      bool reference) const {
  if (batch < 1) throw std::invalid_argument("predict_noise: batch must be positive");
  if (timestep < 0 || timestep >= schedule_.num_train_timesteps) {
    throw std::invalid_argument("predict_noise: timestep " + std::to_string(timestep) + " outside 0.." +
                                std::to_string(schedule_.num_train_timesteps - 1));
  }
  const int E = arch_.n_emb, To = arch_.n_obs_steps, S = 1 + To, C = arch_.cond_dim();
  Workspace ws;
  Tensor memory({batch, S, E});
  for (int b = 0; b < batch; ++b) {
    float* m = memory.row(b);
    time_memory(timestep, m, ws, reference);
    observation_memory(cond + static_cast<std::ptrdiff_t>(b) * To * C, m + E, ws, reference);
  }
  std::vector<Tensor> kv;
  memory_kv(memory.data(), batch, kv, reference);
  Tensor eps({batch, arch_.horizon, arch_.action_dim});
  decoder(x, batch, kv, eps.data(), ws, reference);
  return eps;
}

// ------------------------------------------------------------------------------------------
// Sampling
// ------------------------------------------------------------------------------------------

void DiffusionPolicy::condition(const double* obs, const double* keypose, int batch, float* cond) const {
  const int To = arch_.n_obs_steps, C = arch_.cond_dim(), Do = arch_.obs_dim, Dk = arch_.keypose_dim;
  if (arch_.keypose_conditioned && keypose == nullptr) {
    throw std::invalid_argument("a KP policy needs a keypose for every observation step");
  }
  for (std::int64_t r = 0; r < static_cast<std::int64_t>(batch) * To; ++r) {
    float* c = cond + r * C;
    for (int j = 0; j < Do; ++j) {
      c[j] = static_cast<float>((obs[r * Do + j] - obs_stats_.centre(j)) / obs_stats_.half_range(j));
    }
    if (!arch_.keypose_conditioned) continue;
    for (int j = 0; j < Dk; ++j) {
      c[Do + j] = static_cast<float>((keypose[r * Dk + j] - kp_stats_.centre(j)) / kp_stats_.half_range(j));
    }
  }
}

void DiffusionPolicy::run_chunks(const float* cond, int batch, Sampler sampler, int steps, const float* noise,
                                 const float* step_noise, std::int64_t step_stride, float* out,
                                 bool reference) const {
  const int E = arch_.n_emb, To = arch_.n_obs_steps, S = 1 + To, C = arch_.cond_dim();
  const std::int64_t chunk = static_cast<std::int64_t>(arch_.horizon) * arch_.action_dim;
  const std::vector<int> ts = schedule_.timesteps(steps);
  Workspace ws;
  Tensor memory({batch, S, E});
  // The observation rows of the memory are the same at every step: their keys and values are
  // computed once here (fast path); the time row's come from the per-timestep table.
  for (int b = 0; b < batch; ++b) {
    observation_memory(cond + static_cast<std::ptrdiff_t>(b) * To * C, memory.row(b) + E, ws, reference);
  }
  std::vector<Tensor> kv;
  if (!reference) memory_kv(memory.data(), batch, kv, false);
  Tensor x({batch, arch_.horizon, arch_.action_dim}, noise);
  Tensor eps({batch, arch_.horizon, arch_.action_dim});
  for (std::size_t i = 0; i < ts.size(); ++i) {
    const int t = ts[i];
    if (reference) {
      for (int b = 0; b < batch; ++b) time_memory(t, memory.row(b), ws, true);
      memory_kv(memory.data(), batch, kv, true);
    } else {
      for (std::size_t l = 0; l < layers_.size(); ++l) {
        for (int b = 0; b < batch; ++b) std::memcpy(kv[l].row(b), time_kv_[l].row(t), sizeof(float) * 2 * E);
      }
    }
    decoder(x.data(), batch, kv, eps.data(), ws, reference);
    const int prev = i + 1 < ts.size() ? ts[i + 1] : -1;
    const float* nz = step_noise ? step_noise + static_cast<std::int64_t>(i) * step_stride : nullptr;
    schedule_.step(sampler, eps.data(), t, prev, x.data(), nz, x.data(), batch * chunk);
  }
  std::memcpy(out, x.data(), sizeof(float) * static_cast<std::size_t>(batch * chunk));
}

PolicyChunk DiffusionPolicy::sample_with_noise(const double* obs, const double* keypose, int batch,
                                               Sampler sampler, int steps, const float* noise,
                                               const float* step_noise, bool reference) const {
  if (batch < 1) throw std::invalid_argument("sample: batch must be positive");
  if (sampler == Sampler::DDPM && step_noise == nullptr && steps > 1) {
    throw std::invalid_argument("sample: the DDPM sampler needs the noise of every step");
  }
  schedule_.timesteps(steps);  // checks the step count before any work
  const int To = arch_.n_obs_steps, C = arch_.cond_dim(), Da = arch_.action_dim;
  const std::int64_t chunk = static_cast<std::int64_t>(arch_.horizon) * Da;
  std::vector<float> cond(static_cast<std::size_t>(batch) * To * C);
  condition(obs, keypose, batch, cond.data());
  PolicyChunk result;
  result.batch = batch;
  result.normalised = Tensor({batch, arch_.horizon, Da});
  const float* sn = sampler == Sampler::DDPM ? step_noise : nullptr;
  int workers = 1;
#ifdef _OPENMP
  workers = std::max(1, std::min(batch, threads_ > 0 ? threads_ : omp_get_max_threads()));
#endif
  if (workers == 1) {
    run_chunks(cond.data(), batch, sampler, steps, noise, sn, batch * chunk, result.normalised.data(),
               reference);
  } else {
    std::vector<std::string> errors(static_cast<std::size_t>(workers));
#pragma omp parallel for num_threads(workers) schedule(static, 1)
    for (int w = 0; w < workers; ++w) {
      const int b0 = static_cast<int>(static_cast<std::int64_t>(batch) * w / workers);
      const int b1 = static_cast<int>(static_cast<std::int64_t>(batch) * (w + 1) / workers);
      try {
        run_chunks(cond.data() + static_cast<std::ptrdiff_t>(b0) * To * C, b1 - b0, sampler, steps,
                   noise + b0 * chunk, sn ? sn + b0 * chunk : nullptr, batch * chunk,
                   result.normalised.data() + b0 * chunk, reference);
      } catch (const std::exception& e) {
        errors[static_cast<std::size_t>(w)] = e.what();
      }
    }
    for (const std::string& e : errors) {
      if (!e.empty()) throw std::runtime_error(e);
    }
  }
  result.actions.resize(static_cast<std::size_t>(batch * chunk));
  for (std::int64_t i = 0; i < batch * chunk; ++i) {
    const int d = static_cast<int>(i % Da);
    result.actions[static_cast<std::size_t>(i)] =
        static_cast<double>(result.normalised[i]) * action_stats_.half_range(d) + action_stats_.centre(d);
  }
  return result;
}

PolicyChunk DiffusionPolicy::sample(const double* obs, const double* keypose, int batch, Sampler sampler,
                                    int steps, std::uint64_t seed, bool reference) const {
  if (batch < 1) throw std::invalid_argument("sample: batch must be positive");
  schedule_.timesteps(steps);
  const std::int64_t chunk = static_cast<std::int64_t>(arch_.horizon) * arch_.action_dim;
  std::vector<float> noise(static_cast<std::size_t>(batch * chunk));
  std::vector<float> step_noise;
  if (sampler == Sampler::DDPM) step_noise.resize(static_cast<std::size_t>(steps * batch * chunk));
  // Stream b * (steps + 1) is chunk b's initial noise, the next `steps` streams its step noise.
  for (int b = 0; b < batch; ++b) {
    const std::uint64_t base = static_cast<std::uint64_t>(b) * (static_cast<std::uint64_t>(steps) + 1);
    gaussian_noise(seed, base, noise.data() + b * chunk, static_cast<std::size_t>(chunk));
    for (int s = 0; s < steps && !step_noise.empty(); ++s) {
      gaussian_noise(seed, base + 1 + s,
                     step_noise.data() + (static_cast<std::int64_t>(s) * batch + b) * chunk,
                     static_cast<std::size_t>(chunk));
    }
  }
  return sample_with_noise(obs, keypose, batch, sampler, steps, noise.data(),
                           step_noise.empty() ? nullptr : step_noise.data(), reference);
}

}  // namespace keypose::nn
