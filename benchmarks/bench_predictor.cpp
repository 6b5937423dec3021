// C++ side of the predictor benchmark (benchmarks/README.md, "Keypose predictor"): one-step
// sampling of N candidates with confidences for one observation on the calling thread, the
// FMA peak of one core and the linear kernel's throughput. bench_predictor.py runs the
// side-by-side comparison with PyTorch; this program needs no Python.
//
//   bench_predictor WEIGHTS [--candidates 24] [--seconds 2] [--reference]
#include "keypose/nn.hpp"

#include <algorithm>
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <random>
#include <string>
#include <vector>

using namespace keypose::nn;

int main(int argc, char** argv) {
  if (argc < 2) {
    std::fprintf(stderr, "usage: bench_predictor WEIGHTS [--candidates N] [--seconds S] [--reference]\n");
    return 2;
  }
  int candidates = 24;
  double seconds = 2.0;
  bool reference = false;
  for (int i = 2; i < argc; ++i) {
    const std::string a = argv[i];
    if (a == "--candidates" && i + 1 < argc)
      candidates = std::atoi(argv[++i]);
    else if (a == "--seconds" && i + 1 < argc)
      seconds = std::atof(argv[++i]);
    else if (a == "--reference")
      reference = true;
    else {
      std::fprintf(stderr, "bench_predictor: unknown argument %s\n", a.c_str());
      return 2;
    }
  }
  try {
    KeyposePredictor p = KeyposePredictor::load(argv[1]);
    p.set_threads(1);
    const auto& stats = p.observation_stats();
    std::vector<double> obs(static_cast<std::size_t>(p.architecture().obs_dim));
    for (int j = 0; j < p.architecture().obs_dim; ++j) obs[static_cast<std::size_t>(j)] = stats.centre(j);
    std::vector<double> times;
    std::uint64_t seed = 0;
    const auto start = std::chrono::steady_clock::now();
    while (std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count() < seconds ||
           times.size() < 20) {
      const auto t0 = std::chrono::steady_clock::now();
      const Prediction r = p.sample(obs.data(), 1, candidates, seed++, reference);
      times.push_back(std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count());
      if (r.confidence.numel() != candidates) return 1;
    }
    std::sort(times.begin(), times.end());
    const double median = times[times.size() / 2];
    const double p10 = times[times.size() / 10];
    const double flops = p.flops(1, candidates);
    const double peak = kernels::measure_fma_peak_gflops(0.5);
    const int H = p.architecture().hidden_dim;
    const double gemm = kernels::measure_linear_gflops(candidates, H, H, 0.5);
    std::printf("weights            %s (%lld parameters)\n", argv[1], static_cast<long long>(p.parameters()));
    std::printf("kernels            %s%s\n", kernels::simd_level().c_str(),
                reference ? " (reference path)" : "");
    std::printf("call               %d candidates + confidences, 1 observation, 1 thread\n", candidates);
    std::printf("time               median %.1f us, p10 %.1f us over %zu calls\n", median * 1e6, p10 * 1e6,
                times.size());
    std::printf("work               %.2f MFLOP per call -> %.1f GFLOP/s (median)\n", flops * 1e-6,
                flops / median * 1e-9);
    std::printf("peak (FMA loop)    %.1f GFLOP/s on one core; the call reaches %.0f %%\n", peak,
                100.0 * flops / median * 1e-9 / peak);
    std::printf("linear kernel      %.1f GFLOP/s on (%d x %d) x (%d x %d)\n", gemm, candidates, H, H, H);
  } catch (const std::exception& e) {
    std::fprintf(stderr, "bench_predictor: %s\n", e.what());
    return 1;
  }
  return 0;
}
