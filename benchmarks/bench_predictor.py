"""Keypose predictor speed: the C++ engine against PyTorch eager, side by side in one run.

The call: one observation -> 24 keypose candidates with confidences (two network evaluations per
candidate, docs/predictor.md) and the stage, on ONE thread for both (torch.set_num_threads(1);
the engine runs a single observation on the calling thread). Rounds of the contenders alternate
so that a busy machine slows all of them alike; the medians are reported. Also measured: the
arithmetic peak of one core (register-resident FMA loop), the engine's linear kernel, and
PyTorch's single-thread GEMM on a large product (the best this core does through a BLAS).

    python benchmarks/bench_predictor.py [--weights W.kpw] [--candidates 24] [--rounds 30]

Without --weights a default-size model (0.36 M parameters) with random weights is exported to a
temporary file: speed does not depend on the weight values.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from keypose import _core
from keypose.predictor import MinMax, Predictor, TorchPredictor, export_predictor
from keypose.predictor.model import KeyposeConsistencyModel, PredictorConfig


def timed(fn, min_seconds: float) -> tuple[list[float], float, int]:
    """Calls fn for at least min_seconds: (wall-clock seconds of each call, thread CPU seconds
    of all calls, number of calls). The thread CPU time does not count the time slices other
    processes take on a busy machine; the per-call wall times give robust medians."""
    fn()
    walls = []
    cpu0, start = time.thread_time(), time.perf_counter()
    while True:
        t0 = time.perf_counter()
        fn()
        t1 = time.perf_counter()
        walls.append(t1 - t0)
        if t1 - start >= min_seconds and len(walls) >= 5:
            return walls, time.thread_time() - cpu0, len(walls)


def timed_mean(fn, min_seconds: float) -> float:
    walls, _, n = timed(fn, min_seconds)
    return float(np.median(walls))


def torch_gemm_gflops(n: int = 1024, seconds: float = 0.5) -> float:
    a, b = torch.randn(n, n), torch.randn(n, n)
    t = timed_mean(lambda: torch.mm(a, b), seconds)
    return 2.0 * n**3 / t * 1e-9


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--weights", default=None, help="weight file (default: random default-size model)")
    parser.add_argument("--candidates", type=int, default=24)
    parser.add_argument("--rounds", type=int, default=30, help="alternating rounds per contender")
    parser.add_argument("--round-seconds", type=float, default=0.1)
    parser.add_argument("--json", default=None, help="also write the figures as JSON here")
    args = parser.parse_args()

    torch.set_num_threads(1)
    load = " ".join(f"{v:.1f}" for v in os.getloadavg())
    tmp = None
    weights = args.weights
    if weights is None:
        tmp = tempfile.TemporaryDirectory()
        torch.manual_seed(0)
        model = KeyposeConsistencyModel(PredictorConfig())
        rng = np.random.default_rng(0)
        low = rng.uniform(-1, 0, 23)
        kp_low = rng.uniform(-1, 0, 11)
        weights = export_predictor(
            model,
            Path(tmp.name) / "random.kpw",
            MinMax(low, low + 1.0, 1e-4),
            MinMax(kp_low, kp_low + 1.0),
            {"note": "benchmark, random weights"},
        )
    engine = Predictor(weights, threads=1)
    ref = TorchPredictor(weights)
    n = args.candidates
    obs = np.asarray(ref.obs_norm.centre, np.float64)[None, :]
    rng = np.random.default_rng(1)
    z = rng.standard_normal((1, n, 11)).astype(np.float32)
    eps = rng.standard_normal((1, n, 11)).astype(np.float32)
    obs_t = torch.from_numpy(ref.obs_norm.normalise(obs).astype(np.float32))
    z_t, eps_t = torch.from_numpy(z), torch.from_numpy(eps)
    gen = torch.Generator().manual_seed(0)

    def torch_call():  # the same call: noise, one step, confidences, stage
        with torch.inference_mode():
            zz = torch.randn((1, n, 11), generator=gen)
            ee = torch.randn((1, n, 11), generator=gen)
            ref.model.sample(obs_t, zz, ee)

    def torch_given_noise():
        with torch.inference_mode():
            ref.model.sample(obs_t, z_t, eps_t)

    seed = [0]

    def cpp_call():
        seed[0] += 1
        engine.sample(obs, n, seed[0])

    contenders = {
        "C++ engine, sample (own noise)": cpp_call,
        "C++ engine, sample_with_noise": lambda: engine.sample_with_noise(obs, z, eps),
        "C++ reference kernels": lambda: engine.sample(obs, n, 0, reference=True),
        "PyTorch eager, noise + sample": torch_call,
        "PyTorch eager, given noise": torch_given_noise,
    }
    walls = {k: [] for k in contenders}
    cpu = {k: [0.0, 0] for k in contenders}
    for _ in range(args.rounds):
        for name, fn in contenders.items():
            w, c, n_calls = timed(fn, args.round_seconds)
            walls[name] += w
            cpu[name][0] += c
            cpu[name][1] += n_calls
    median = {k: float(np.median(v)) for k, v in walls.items()}
    best = {k: float(np.percentile(v, 5)) for k, v in walls.items()}
    cpu_per_call = {k: c / n_calls for k, (c, n_calls) in cpu.items()}

    flops = engine.flops(1, n)
    peak = _core.nn_fma_peak_gflops(0.5)
    hidden = ref.config.hidden_dim
    linear = _core.nn_linear_gflops(n, hidden, hidden, 0.5)
    blas = torch_gemm_gflops()
    cpp = median["C++ engine, sample (own noise)"]
    pt = median["PyTorch eager, noise + sample"]

    cpu_name = "unknown CPU"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu_name = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    print(
        f"machine: {cpu_name}, {os.cpu_count()} cores, {platform.python_version()}, torch {torch.__version__}, "
        f"engine kernels {_core.nn_simd_level()}, 1 thread each"
    )
    print(
        f"call: 1 observation -> {n} candidates + confidences + stage ({flops / 1e6:.2f} MFLOP, "
        f"{engine.parameters} parameters); {args.rounds} alternating rounds; per-call wall-clock median "
        f"and 5th percentile, thread CPU time per call; GFLOP/s and ratios from the medians; load "
        f"average before the run {load}"
    )
    print(f"  {'contender':<34}{'median us':>10}{'p5 us':>8}{'CPU us':>8}{'GFLOP/s':>9}{'vs PyTorch':>12}")
    for name, t in median.items():
        print(
            f"  {name:<34}{t * 1e6:>10.1f}{best[name] * 1e6:>8.1f}{cpu_per_call[name] * 1e6:>8.1f}"
            f"{flops / t * 1e-9:>9.1f}{pt / t:>11.2f}x"
        )
    print(
        f"peak of one core: FMA loop {peak:.1f} GFLOP/s; engine linear kernel ({n}x{hidden})x({hidden}x{hidden}) "
        f"{linear:.1f} GFLOP/s; PyTorch GEMM 1024^3 {blas:.1f} GFLOP/s"
    )
    print(
        f"the C++ call reaches {flops / cpp * 1e-9:.1f} GFLOP/s = {100 * flops / cpp * 1e-9 / peak:.0f} % of "
        f"the FMA peak; target <= 1000 us: {'met' if cpp <= 1e-3 else 'MISSED'} ({cpp * 1e6:.0f} us); "
        f">= 2x PyTorch: {'met' if pt / cpp >= 2 else 'MISSED'} ({pt / cpp:.1f}x)"
    )
    if args.json:
        Path(args.json).write_text(
            json.dumps(
                {
                    "cpu": cpu_name,
                    "cores": os.cpu_count(),
                    "torch": torch.__version__,
                    "simd": _core.nn_simd_level(),
                    "candidates": n,
                    "mflop_per_call": flops / 1e6,
                    "parameters": engine.parameters,
                    "median_us": {k: v * 1e6 for k, v in median.items()},
                    "p5_us": {k: v * 1e6 for k, v in best.items()},
                    "cpu_us_per_call": {k: v * 1e6 for k, v in cpu_per_call.items()},
                    "fma_peak_gflops": peak,
                    "linear_kernel_gflops": linear,
                    "torch_gemm_gflops": blas,
                },
                indent=2,
            )
            + "\n"
        )
    if tmp is not None:
        tmp.cleanup()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
