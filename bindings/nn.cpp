// Bindings of the inference engine (keypose/nn.hpp): the weight-file reader, the keypose
// predictor, the diffusion policies with their noise schedule, and the kernel micro-benchmarks. Shapes are
// checked here; the work runs without the GIL.
#include <pybind11/numpy.h>
#include <pybind11/pybind11.h>
#include <pybind11/stl.h>

#include "keypose/nn.hpp"

#include <cstring>
#include <string>

namespace py = pybind11;
namespace knn = keypose::nn;

namespace {

using F64 = py::array_t<double, py::array::c_style | py::array::forcecast>;
using F32 = py::array_t<float, py::array::c_style | py::array::forcecast>;

std::string shape_of(const py::array& a) {
  std::string s = "(";
  for (py::ssize_t d = 0; d < a.ndim(); ++d) s += (d ? ", " : "") + std::to_string(a.shape(d));
  return s + (a.ndim() == 1 ? ",)" : ")");
}

py::array_t<float> to_numpy(const knn::Tensor& t) {
  std::vector<py::ssize_t> shape(t.shape().begin(), t.shape().end());
  py::array_t<float> out(shape);
  if (t.numel() > 0)
    std::memcpy(out.mutable_data(), t.data(), sizeof(float) * static_cast<std::size_t>(t.numel()));
  return out;
}

void require_obs(const knn::KeyposePredictor& p, const F64& obs) {
  if (obs.ndim() != 2 || obs.shape(1) != p.architecture().obs_dim) {
    throw py::value_error("obs must have shape (B, " + std::to_string(p.architecture().obs_dim) + "), got " +
                          shape_of(obs));
  }
  if (obs.shape(0) < 1) throw py::value_error("obs holds no observation");
}

void require_noise(const knn::KeyposePredictor& p, const F32& a, py::ssize_t batch, const char* what) {
  if (a.ndim() != 3 || a.shape(0) != batch || a.shape(2) != p.architecture().keypose_dim || a.shape(1) < 1) {
    throw py::value_error(std::string(what) + " must have shape (" + std::to_string(batch) + ", N, " +
                          std::to_string(p.architecture().keypose_dim) + "), got " + shape_of(a));
  }
}

//! Throws ValueError naming `what` unless `a` has exactly `shape` (-1: any extent).
void require_shape(const py::array& a, const std::vector<py::ssize_t>& shape, const std::string& what) {
  bool ok = a.ndim() == static_cast<py::ssize_t>(shape.size());
  for (std::size_t d = 0; ok && d < shape.size(); ++d)
    ok = shape[d] < 0 || a.shape(static_cast<py::ssize_t>(d)) == shape[d];
  if (!ok) {
    std::string want = "(";
    for (std::size_t d = 0; d < shape.size(); ++d)
      want += (d ? ", " : "") + (shape[d] < 0 ? std::string("N") : std::to_string(shape[d]));
    throw py::value_error(what + " must have shape " + want + (shape.size() == 1 ? ",)" : ")") + ", got " +
                          shape_of(a));
  }
}

py::array_t<double> chunk_actions(const knn::PolicyChunk& c, const knn::PolicyArchitecture& a) {
  py::array_t<double> out({static_cast<py::ssize_t>(c.batch), static_cast<py::ssize_t>(a.horizon),
                           static_cast<py::ssize_t>(a.action_dim)});
  std::memcpy(out.mutable_data(), c.actions.data(), sizeof(double) * c.actions.size());
  return out;
}

py::dict chunk_dict(const knn::PolicyChunk& c, const knn::PolicyArchitecture& a) {
  py::dict d;
  d["actions"] = chunk_actions(c, a);
  d["normalised"] = to_numpy(c.normalised);
  return d;
}

//! The raw observation history (B, To, obs_dim) and, for KP, keyposes (B, To, keypose_dim).
const double* policy_inputs(const knn::DiffusionPolicy& p, const F64& obs, const py::object& keypose,
                            F64& kp_holder) {
  const auto& a = p.architecture();
  require_shape(obs, {-1, a.n_obs_steps, a.obs_dim}, "obs");
  if (obs.shape(0) < 1) throw py::value_error("obs holds no observation history");
  if (!a.keypose_conditioned) {
    if (!keypose.is_none()) throw py::value_error("keypose given to a DP policy, which takes none");
    return nullptr;
  }
  if (keypose.is_none()) throw py::value_error("a KP policy needs keypose of shape (B, To, 11)");
  kp_holder = F64::ensure(keypose);
  if (!kp_holder) throw py::value_error("keypose must be a float array");
  require_shape(kp_holder, {obs.shape(0), a.n_obs_steps, a.keypose_dim}, "keypose");
  return kp_holder.data();
}

py::dict prediction_dict(const knn::Prediction& r) {
  py::dict d;
  d["keyposes"] = to_numpy(r.keyposes);
  d["keyposes_normalised"] = to_numpy(r.keyposes_normalised);
  d["confidence"] = to_numpy(r.confidence);
  d["stage_logits"] = to_numpy(r.stage_logits);
  py::array_t<std::int64_t> stage(static_cast<py::ssize_t>(r.stage.size()));
  for (std::size_t i = 0; i < r.stage.size(); ++i) stage.mutable_data()[i] = r.stage[i];
  d["stage"] = stage;
  return d;
}

}  // namespace

void register_nn(py::module_& m) {
  py::register_exception<knn::WeightFileError>(m, "WeightFileError", PyExc_ValueError);

  m.def(
      "nn_read_weight_file",
      [](const std::string& path) {
        knn::WeightFile f;
        {
          py::gil_scoped_release release;
          f = knn::read_weight_file(path);
        }
        py::dict tensors;
        for (const std::string& name : f.names) tensors[py::str(name)] = to_numpy(f.tensors.at(name));
        return py::make_tuple(f.header_text, tensors);
      },
      py::arg("path"), "Reads and checks a weight file: (header JSON text, {name: float32 array}).");

  py::class_<knn::KeyposePredictor>(m, "KeyposePredictor", "The consistency-model keypose predictor in C++.")
      .def(py::init([](const std::string& path) {
             py::gil_scoped_release release;
             return knn::KeyposePredictor::load(path);
           }),
           py::arg("path"))
      .def(
          "sample",
          [](const knn::KeyposePredictor& p, const F64& obs, int candidates, std::uint64_t seed,
             bool reference) {
            require_obs(p, obs);
            if (candidates < 1)
              throw py::value_error("candidates must be at least 1, got " + std::to_string(candidates));
            knn::Prediction r;
            {
              py::gil_scoped_release release;
              r = p.sample(obs.data(), static_cast<int>(obs.shape(0)), candidates, seed, reference);
            }
            return prediction_dict(r);
          },
          py::arg("obs"), py::arg("candidates") = 24, py::arg("seed") = 0, py::arg("reference") = false)
      .def(
          "sample_with_noise",
          [](const knn::KeyposePredictor& p, const F64& obs, const F32& z, const F32& eps, bool reference) {
            require_obs(p, obs);
            require_noise(p, z, obs.shape(0), "z");
            require_noise(p, eps, obs.shape(0), "eps");
            if (eps.shape(1) != z.shape(1)) throw py::value_error("z and eps must have the same shape");
            knn::Prediction r;
            {
              py::gil_scoped_release release;
              r = p.sample_with_noise(obs.data(), static_cast<int>(obs.shape(0)),
                                      static_cast<int>(z.shape(1)), z.data(), eps.data(), reference);
            }
            return prediction_dict(r);
          },
          py::arg("obs"), py::arg("z"), py::arg("eps"), py::arg("reference") = false)
      .def(
          "denoise",
          [](const knn::KeyposePredictor& p, const F64& obs, const F32& x, double sigma, bool reference) {
            require_obs(p, obs);
            require_noise(p, x, obs.shape(0), "x");
            knn::Tensor r;
            {
              py::gil_scoped_release release;
              r = p.denoise(obs.data(), static_cast<int>(obs.shape(0)), x.data(),
                            static_cast<int>(x.shape(1)), sigma, reference);
            }
            return to_numpy(r);
          },
          py::arg("obs"), py::arg("x"), py::arg("sigma"), py::arg("reference") = false)
      .def(
          "stage_logits",
          [](const knn::KeyposePredictor& p, const F64& obs, bool reference) {
            require_obs(p, obs);
            knn::Tensor r;
            {
              py::gil_scoped_release release;
              r = p.stage_logits(obs.data(), static_cast<int>(obs.shape(0)), reference);
            }
            return to_numpy(r);
          },
          py::arg("obs"), py::arg("reference") = false)
      .def("flops", &knn::KeyposePredictor::flops, py::arg("batch") = 1, py::arg("candidates") = 24,
           "Floating-point operations of one sampling call (multiply-adds count two).")
      .def_property("threads", &knn::KeyposePredictor::threads, &knn::KeyposePredictor::set_threads)
      .def_property_readonly("header", &knn::KeyposePredictor::header_json)
      .def_property_readonly("source", &knn::KeyposePredictor::source)
      .def_property_readonly("parameters", &knn::KeyposePredictor::parameters)
      .def_property_readonly("num_stages",
                             [](const knn::KeyposePredictor& p) { return p.architecture().num_stages; })
      .def_property_readonly("obs_dim",
                             [](const knn::KeyposePredictor& p) { return p.architecture().obs_dim; })
      .def_property_readonly("keypose_dim",
                             [](const knn::KeyposePredictor& p) { return p.architecture().keypose_dim; })
      .def_property_readonly("confidence_sigma",
                             [](const knn::KeyposePredictor& p) { return p.consistency().confidence_sigma; });

  py::class_<knn::NoiseSchedule>(m, "NoiseSchedule",
                                 "The DDPM noise schedule with the DDPM and DDIM reverse steps.")
      .def(py::init([](int num_train_timesteps, double beta_start, double beta_end,
                       const std::string& beta_schedule, bool clip_sample, double clip_sample_range) {
             knn::NoiseSchedule s;
             s.num_train_timesteps = num_train_timesteps;
             s.beta_start = beta_start;
             s.beta_end = beta_end;
             s.beta_schedule = beta_schedule;
             s.clip_sample = clip_sample;
             s.clip_sample_range = clip_sample_range;
             try {
               s.compute();
             } catch (const std::invalid_argument& e) {
               throw py::value_error(e.what());
             }
             return s;
           }),
           py::arg("num_train_timesteps") = 100, py::arg("beta_start") = 1e-4, py::arg("beta_end") = 0.02,
           py::arg("beta_schedule") = "squaredcos_cap_v2", py::arg("clip_sample") = true,
           py::arg("clip_sample_range") = 1.0)
      .def_property_readonly("alphas_cumprod",
                             [](const knn::NoiseSchedule& s) {
                               py::array_t<float> a(static_cast<py::ssize_t>(s.alphas_cumprod.size()));
                               std::memcpy(a.mutable_data(), s.alphas_cumprod.data(),
                                           sizeof(float) * s.alphas_cumprod.size());
                               return a;
                             })
      .def(
          "timesteps",
          [](const knn::NoiseSchedule& s, int steps) {
            try {
              return s.timesteps(steps);
            } catch (const std::invalid_argument& e) {
              throw py::value_error(e.what());
            }
          },
          py::arg("steps"))
      .def(
          "step",
          [](const knn::NoiseSchedule& s, const std::string& sampler, const F32& eps, int t, int prev_t,
             const F32& sample, const py::object& noise) {
            if (eps.size() != sample.size() || eps.ndim() != sample.ndim()) {
              throw py::value_error("eps and sample must have the same shape, got " + shape_of(eps) +
                                    " and " + shape_of(sample));
            }
            F32 nz;
            if (!noise.is_none()) {
              nz = F32::ensure(noise);
              if (!nz || nz.size() != sample.size())
                throw py::value_error("noise must have the shape of sample");
            }
            std::vector<py::ssize_t> shape(sample.shape(), sample.shape() + sample.ndim());
            py::array_t<float> out(shape);
            try {
              const knn::Sampler kind = knn::sampler_from_name(sampler);
              py::gil_scoped_release release;
              s.step(kind, eps.data(), t, prev_t, sample.data(), nz ? nz.data() : nullptr, out.mutable_data(),
                     static_cast<std::int64_t>(sample.size()));
            } catch (const std::invalid_argument& e) {
              throw py::value_error(e.what());
            }
            return out;
          },
          py::arg("sampler"), py::arg("eps"), py::arg("t"), py::arg("prev_t"), py::arg("sample"),
          py::arg("noise") = py::none(),
          "One reverse step (diffusers' DDPMScheduler / DDIMScheduler.step with epsilon prediction).");

  py::class_<knn::DiffusionPolicy>(m, "DiffusionPolicy", "A DP or KP diffusion policy in C++.")
      .def(py::init([](const std::string& path) {
             py::gil_scoped_release release;
             return knn::DiffusionPolicy::load(path);
           }),
           py::arg("path"))
      .def(
          "sample",
          [](const knn::DiffusionPolicy& p, const F64& obs, const py::object& keypose,
             const std::string& sampler, int steps, std::uint64_t seed, bool reference) {
            F64 kp;
            const double* k = policy_inputs(p, obs, keypose, kp);
            knn::PolicyChunk c;
            try {
              const knn::Sampler kind = knn::sampler_from_name(sampler);
              py::gil_scoped_release release;
              c = p.sample(obs.data(), k, static_cast<int>(obs.shape(0)), kind, steps, seed, reference);
            } catch (const std::invalid_argument& e) {
              throw py::value_error(e.what());
            }
            return chunk_dict(c, p.architecture());
          },
          py::arg("obs"), py::arg("keypose") = py::none(), py::arg("sampler") = "ddim", py::arg("steps") = 10,
          py::arg("seed") = 0, py::arg("reference") = false)
      .def(
          "sample_with_noise",
          [](const knn::DiffusionPolicy& p, const F64& obs, const py::object& keypose,
             const std::string& sampler, int steps, const F32& noise, const py::object& step_noise,
             bool reference) {
            F64 kp;
            const double* k = policy_inputs(p, obs, keypose, kp);
            const auto& a = p.architecture();
            const py::ssize_t b = obs.shape(0);
            require_shape(noise, {b, a.horizon, a.action_dim}, "noise");
            F32 sn;
            if (!step_noise.is_none()) {
              sn = F32::ensure(step_noise);
              if (!sn) throw py::value_error("step_noise must be a float array");
              require_shape(sn, {steps, b, a.horizon, a.action_dim}, "step_noise");
            }
            knn::PolicyChunk c;
            try {
              const knn::Sampler kind = knn::sampler_from_name(sampler);
              py::gil_scoped_release release;
              c = p.sample_with_noise(obs.data(), k, static_cast<int>(b), kind, steps, noise.data(),
                                      sn ? sn.data() : nullptr, reference);
            } catch (const std::invalid_argument& e) {
              throw py::value_error(e.what());
            }
            return chunk_dict(c, p.architecture());
          },
          py::arg("obs"), py::arg("keypose"), py::arg("sampler"), py::arg("steps"), py::arg("noise"),
          py::arg("step_noise") = py::none(), py::arg("reference") = false)
      .def(
          "predict_noise",
          [](const knn::DiffusionPolicy& p, const F32& x, int timestep, const F32& cond, bool reference) {
            const auto& a = p.architecture();
            require_shape(x, {-1, a.horizon, a.action_dim}, "x");
            require_shape(cond, {x.shape(0), a.n_obs_steps, a.cond_dim()}, "cond");
            if (x.shape(0) < 1) throw py::value_error("x holds no chunk");
            knn::Tensor r;
            try {
              py::gil_scoped_release release;
              r = p.predict_noise(x.data(), timestep, cond.data(), static_cast<int>(x.shape(0)), reference);
            } catch (const std::invalid_argument& e) {
              throw py::value_error(e.what());
            }
            return to_numpy(r);
          },
          py::arg("x"), py::arg("timestep"), py::arg("cond"), py::arg("reference") = false,
          "The denoiser alone on normalised inputs: eps (B, H, Da).")
      .def("flops_per_step", &knn::DiffusionPolicy::flops_per_step)
      .def_property("threads", &knn::DiffusionPolicy::threads, &knn::DiffusionPolicy::set_threads)
      .def_property_readonly("schedule", &knn::DiffusionPolicy::schedule)
      .def_property_readonly("header", &knn::DiffusionPolicy::header_json)
      .def_property_readonly("source", &knn::DiffusionPolicy::source)
      .def_property_readonly("parameters", &knn::DiffusionPolicy::parameters)
      .def_property_readonly("kind",
                             [](const knn::DiffusionPolicy& p) {
                               return std::string(p.architecture().keypose_conditioned ? "kp" : "dp");
                             })
      .def_property_readonly("horizon",
                             [](const knn::DiffusionPolicy& p) { return p.architecture().horizon; })
      .def_property_readonly("n_obs_steps",
                             [](const knn::DiffusionPolicy& p) { return p.architecture().n_obs_steps; })
      .def_property_readonly("n_action_steps",
                             [](const knn::DiffusionPolicy& p) { return p.architecture().n_action_steps; })
      .def_property_readonly("action_dim",
                             [](const knn::DiffusionPolicy& p) { return p.architecture().action_dim; })
      .def_property_readonly("obs_dim",
                             [](const knn::DiffusionPolicy& p) { return p.architecture().obs_dim; })
      .def_property_readonly("keypose_dim",
                             [](const knn::DiffusionPolicy& p) { return p.architecture().keypose_dim; });

  m.def("nn_simd_level", &knn::kernels::simd_level,
        "Instruction set of the engine's fast kernels on this CPU.");
  m.def(
      "nn_fma_peak_gflops",
      [](double seconds) {
        py::gil_scoped_release release;
        return knn::kernels::measure_fma_peak_gflops(seconds);
      },
      py::arg("seconds") = 0.5, "Arithmetic peak of one core (register-resident FMA loop), GFLOP/s.");
  m.def(
      "nn_linear_gflops",
      [](int M, int K, int N, double seconds) {
        if (M < 1 || K < 1 || N < 1) throw py::value_error("M, K and N must be positive");
        py::gil_scoped_release release;
        return knn::kernels::measure_linear_gflops(M, K, N, seconds);
      },
      py::arg("M"), py::arg("K"), py::arg("N"), py::arg("seconds") = 0.5,
      "Throughput of the engine's linear kernel on an (M, K) x (K, N) product, GFLOP/s.");
}
