// C++ side of the policy benchmark (benchmarks/README.md, "Diffusion policies"): one chunk of
// a DP or KP policy (DDIM or DDPM) for one observation history on the calling thread, with the
// mean, spread and worst case over the calls, GFLOP/s against the FMA peak of one core.
// bench_policy.py runs the side-by-side comparison with PyTorch; this program needs no Python.
//
//   bench_policy WEIGHTS [--sampler ddim|ddpm] [--steps 10] [--seconds 2] [--reference]
#include "keypose/nn.hpp"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <numeric>
#include <string>
#include <vector>

using namespace keypose::nn;

int main(int argc, char** argv) {
  if (argc < 2) {
    std::fprintf(
        stderr,
        "usage: bench_policy WEIGHTS [--sampler ddim|ddpm] [--steps N] [--seconds S] [--reference]\n");
    return 2;
  }
  std::string sampler = "ddim";
  int steps = 10;
  double seconds = 2.0;
  bool reference = false;
  for (int i = 2; i < argc; ++i) {
    const std::string a = argv[i];
    if (a == "--sampler" && i + 1 < argc)
      sampler = argv[++i];
    else if (a == "--steps" && i + 1 < argc)
      steps = std::atoi(argv[++i]);
    else if (a == "--seconds" && i + 1 < argc)
      seconds = std::atof(argv[++i]);
    else if (a == "--reference")
      reference = true;
    else {
      std::fprintf(stderr, "bench_policy: unknown argument %s\n", a.c_str());
      return 2;
    }
  }
  try {
    DiffusionPolicy p = DiffusionPolicy::load(argv[1]);
    p.set_threads(1);
    const Sampler kind = sampler_from_name(sampler);
    const auto& a = p.architecture();
    // Observations and keyposes at the middle of their ranges (speed does not depend on them).
    std::vector<double> obs(static_cast<std::size_t>(a.n_obs_steps) * a.obs_dim, 0.0);
    std::vector<double> kp(static_cast<std::size_t>(a.n_obs_steps) * a.keypose_dim, 0.0);
    std::vector<double> times;
    std::uint64_t seed = 0;
    const auto start = std::chrono::steady_clock::now();
    while (std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count() < seconds ||
           times.size() < 20) {
      const auto t0 = std::chrono::steady_clock::now();
      const PolicyChunk c = p.sample(obs.data(), a.keypose_conditioned ? kp.data() : nullptr, 1, kind, steps,
                                     seed++, reference);
      times.push_back(std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count());
      if (!std::isfinite(c.actions[0])) return 1;
    }
    const double mean = std::accumulate(times.begin(), times.end(), 0.0) / times.size();
    double var = 0.0;
    for (double t : times) var += (t - mean) * (t - mean);
    const double sd = std::sqrt(var / times.size());
    std::sort(times.begin(), times.end());
    const double median = times[times.size() / 2];
    const double flops = p.flops_per_step() * steps;
    const double peak = kernels::measure_fma_peak_gflops(0.5);
    const double gemm = kernels::measure_linear_gflops(a.horizon, a.n_emb, 4 * a.n_emb, 0.5);
    std::printf("weights            %s (%lld parameters, %s)\n", argv[1],
                static_cast<long long>(p.parameters()), a.keypose_conditioned ? "KP" : "DP");
    std::printf("kernels            %s%s\n", kernels::simd_level().c_str(),
                reference ? " (reference path)" : "");
    std::printf("call               one chunk (%d x %d), %s %d steps, 1 observation history, 1 thread\n",
                a.horizon, a.action_dim, sampler_name(kind), steps);
    std::printf("time               mean %.3f ms, sd %.3f ms, median %.3f ms, worst %.3f ms over %zu calls\n",
                mean * 1e3, sd * 1e3, median * 1e3, times.back() * 1e3, times.size());
    std::printf("work               %.2f MFLOP per chunk -> %.1f GFLOP/s (median)\n", flops * 1e-6,
                flops / median * 1e-9);
    std::printf("peak (FMA loop)    %.1f GFLOP/s on one core; the call reaches %.0f %%\n", peak,
                100.0 * flops / median * 1e-9 / peak);
    std::printf("linear kernel      %.1f GFLOP/s on (%d x %d) x (%d x %d)\n", gemm, a.horizon, a.n_emb,
                a.n_emb, 4 * a.n_emb);
  } catch (const std::exception& e) {
    std::fprintf(stderr, "bench_policy: %s\n", e.what());
    return 1;
  }
  return 0;
}
