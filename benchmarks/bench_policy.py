"""Diffusion policy speed: the C++ engine against PyTorch eager, side by side in one run.

Per preset (cpu: 4 layers x 96, paper: 8 layers x 256), on ONE thread for both: one denoising
step of one chunk (the network alone, the memory computed afresh as PyTorch does), and a full
chunk (10 DDIM steps, the engine with its own noise; PyTorch with diffusers' DDIMScheduler, as
TorchPolicy runs it). Rounds of the contenders alternate so that a busy machine slows all alike;
medians are reported with GFLOP/s against the FMA peak of one core measured in the same run.

    python benchmarks/bench_policy.py [--rounds 20] [--json out.json]

Models have random weights (speed does not depend on the values).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import tempfile
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_predictor import timed  # noqa: E402  (one timing helper for the benchmarks)

from keypose import _core  # noqa: E402
from keypose.policy import PRESETS, DiffusionTransformer, Policy, PolicyConfig, TorchPolicy, export_policy  # noqa: E402
from keypose.predictor import MinMax  # noqa: E402


def cpu_name() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown CPU"


def random_policy(folder: Path, preset: str) -> Path:
    torch.manual_seed(0)
    model = DiffusionTransformer(PolicyConfig(kind="kp", **PRESETS[preset]["model"]))
    rng = np.random.default_rng(0)

    def mm(d):
        low = rng.uniform(-1, 0, d)
        return MinMax(low, low + 1.0, 1e-4).to_dict()

    return export_policy(
        model,
        folder / f"{preset}.kpw",
        {"observation": mm(23), "action": mm(10), "keypose": mm(11)},
        {"note": "benchmark, random weights"},
    )


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--presets", default="cpu,paper")
    parser.add_argument("--rounds", type=int, default=20, help="alternating rounds per contender")
    parser.add_argument("--round-seconds", type=float, default=0.2)
    parser.add_argument("--steps", type=int, default=10, help="DDIM steps of a full chunk")
    parser.add_argument("--json", default=None)
    args = parser.parse_args()
    torch.set_num_threads(1)
    load = " ".join(f"{v:.1f}" for v in os.getloadavg())
    peak = _core.nn_fma_peak_gflops(0.5)
    results = {}
    with tempfile.TemporaryDirectory() as tmp:
        for preset in args.presets.split(","):
            path = random_policy(Path(tmp), preset)
            engine, ref = Policy(path, threads=1), TorchPolicy(path)
            cfg = ref.config
            rng = np.random.default_rng(1)
            obs = rng.uniform(-0.5, 0.5, (1, cfg.n_obs_steps, 23))
            kp = rng.uniform(-0.5, 0.5, (1, cfg.n_obs_steps, 11))
            noise = rng.standard_normal((1, cfg.horizon, cfg.action_dim)).astype(np.float32)
            x = noise.copy()
            cond = ref.condition(obs, kp)
            x_t, cond_t = torch.from_numpy(x), torch.from_numpy(cond)
            seed = [0]

            def cpp_chunk():
                seed[0] += 1
                engine.sample(obs, kp, seed=seed[0], sampler="ddim", steps=args.steps)

            def torch_step():
                with torch.inference_mode():
                    ref.model(x_t, 50, cond_t)

            contenders = {
                "C++ one step": lambda: engine.predict_noise(x, 50, cond),
                "PyTorch one step": torch_step,
                f"C++ chunk ({args.steps} DDIM)": cpp_chunk,
                f"PyTorch chunk ({args.steps} DDIM)": lambda: ref.sample_with_noise(obs, kp, noise, "ddim", args.steps),
            }
            walls = {k: [] for k in contenders}
            for _ in range(args.rounds):
                for name, fn in contenders.items():
                    walls[name] += timed(fn, args.round_seconds)[0]
            median = {k: float(np.median(v)) for k, v in walls.items()}
            flops = {k: engine.flops_per_step() * (args.steps if "chunk" in k else 1) for k in contenders}
            results[preset] = {
                "parameters": engine.parameters,
                "median_ms": {k: v * 1e3 for k, v in median.items()},
                "gflops": {k: flops[k] / median[k] * 1e-9 for k in contenders},
            }
    print(
        f"machine: {cpu_name()}, {os.cpu_count()} cores, Python {platform.python_version()}, torch {torch.__version__}, "
        f"engine kernels {_core.nn_simd_level()}, 1 thread each; FMA peak of one core {peak:.1f} GFLOP/s; "
        f"load average before the run {load}; {args.rounds} alternating rounds, medians"
    )
    for preset, r in results.items():
        print(f"{preset} preset ({r['parameters'] / 1e6:.2f} M parameters, KP):")
        print(f"  {'contender':<28}{'median ms':>10}{'GFLOP/s':>9}{'% peak':>8}{'C++ speed-up':>14}")
        names = list(r["median_ms"])
        for i, name in enumerate(names):
            t = r["median_ms"][name]
            pair = names[i - 1] if name.startswith("PyTorch") else names[i + 1]
            ratio = (t / r["median_ms"][pair]) if name.startswith("PyTorch") else (r["median_ms"][pair] / t)
            speed = f"{ratio:.2f}x" if name.startswith("C++") else ""
            print(f"  {name:<28}{t:>10.3f}{r['gflops'][name]:>9.1f}{100 * r['gflops'][name] / peak:>7.0f}%{speed:>14}")
    if "cpu" in results:
        chunk = results["cpu"]["median_ms"][f"C++ chunk ({args.steps} DDIM)"]
        print(f"target: cpu-preset chunk <= 5 ms on one core: {'met' if chunk <= 5 else 'MISSED'} ({chunk:.2f} ms)")
    if args.json:
        Path(args.json).write_text(
            json.dumps(
                {
                    "cpu": cpu_name(),
                    "simd": _core.nn_simd_level(),
                    "fma_peak_gflops": peak,
                    "torch": torch.__version__,
                    "results": results,
                },
                indent=2,
            )
            + "\n"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
