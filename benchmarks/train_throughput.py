"""Training throughput of diffusion-policy denoisers on this machine (issue 26): optimiser steps
per second at batch 256 (forward, backward, AdamW), for 1 and 2 PyTorch threads, float32 and
bfloat16 autocast, side by side in one process.

Denoisers: the package's transformer at its `cpu` and `paper` presets, and two that users of
this field also train, written here for the measurement only (not part of the package unless
chosen): a 1-D convolutional UNet in the manner of diffusion_policy's ConditionalUnet1D (residual
conv blocks with FiLM conditioning, down and up once), and an MLP over the flattened chunk as in
DPPO's robomimic configs (residual blocks, time and condition concatenated).

    python benchmarks/train_throughput.py --steps 20 --json out.json

Prints a table (steps/s and the ratio to the cpu transformer in fp32 on one thread) and names
the CPU and its instruction set.
"""

from __future__ import annotations

import argparse
import json
import time

import torch
from torch import nn
from torch.nn import functional as F

from keypose.nn import machine_record
from keypose.policy import DiffusionTransformer, PolicyConfig
from keypose.policy.config import PRESETS
from keypose.policy.model import time_embedding


class MlpDenoiser(nn.Module):
    """eps(a_t, t | c) from [flatten(a_t), c, time embedding] through residual MLP blocks."""

    def __init__(self, config: PolicyConfig, width: int = 1024, blocks: int = 3):
        super().__init__()
        self.config = config
        c = config
        self.inp = nn.Linear(c.horizon * c.action_dim + c.n_obs_steps * c.cond_dim + 128, width)
        self.blocks = nn.ModuleList(
            nn.Sequential(nn.LayerNorm(width), nn.Linear(width, width), nn.Mish(), nn.Linear(width, width))
            for _ in range(blocks)
        )
        self.out = nn.Linear(width, c.horizon * c.action_dim)

    def forward(self, sample, timestep, cond):
        b = sample.shape[0]
        t = time_embedding(timestep.expand(b) if timestep.ndim == 0 else timestep, 128)
        x = self.inp(torch.cat([sample.flatten(1), cond.flatten(1), t], dim=1))
        for block in self.blocks:
            x = x + block(x)
        return self.out(x).view_as(sample)


class _ResBlock1d(nn.Module):
    def __init__(self, cin: int, cout: int, cond: int):
        super().__init__()
        self.conv1 = nn.Conv1d(cin, cout, 5, padding=2)
        self.conv2 = nn.Conv1d(cout, cout, 5, padding=2)
        self.norm1, self.norm2 = nn.GroupNorm(8, cout), nn.GroupNorm(8, cout)
        self.film = nn.Linear(cond, 2 * cout)
        self.skip = nn.Conv1d(cin, cout, 1) if cin != cout else nn.Identity()

    def forward(self, x, cond):
        h = F.mish(self.norm1(self.conv1(x)))
        scale, shift = self.film(cond).unsqueeze(-1).chunk(2, dim=1)
        h = F.mish(self.norm2(self.conv2(h * (1 + scale) + shift)))
        return h + self.skip(x)


class UnetDenoiser(nn.Module):
    """A 1-D UNet over the chunk's time axis (widths e.g. 64-128-256), FiLM-conditioned on the
    flattened condition and the time embedding."""

    def __init__(self, config: PolicyConfig, widths=(64, 128, 256)):
        super().__init__()
        self.config = c = config
        cond = c.n_obs_steps * c.cond_dim + 128
        w0, w1, w2 = widths
        self.down0 = _ResBlock1d(c.action_dim, w0, cond)
        self.down1 = _ResBlock1d(w0, w1, cond)
        self.mid = _ResBlock1d(w1, w2, cond)
        self.up1 = _ResBlock1d(w2 + w1, w1, cond)
        self.up0 = _ResBlock1d(w1 + w0, w0, cond)
        self.head = nn.Conv1d(w0, c.action_dim, 1)

    def forward(self, sample, timestep, cond):
        b = sample.shape[0]
        t = time_embedding(timestep.expand(b) if timestep.ndim == 0 else timestep, 128)
        g = torch.cat([cond.flatten(1), t], dim=1)
        x0 = self.down0(sample.transpose(1, 2), g)
        x1 = self.down1(F.avg_pool1d(x0, 2, ceil_mode=True), g)
        m = self.mid(x1, g)
        u1 = self.up1(torch.cat([m, x1], dim=1), g)
        u0 = self.up0(torch.cat([F.interpolate(u1, size=x0.shape[-1]), x0], dim=1), g)
        return self.head(u0).transpose(1, 2)


def denoisers() -> dict:
    kp = dict(kind="kp")
    return {
        "transformer cpu": lambda: DiffusionTransformer(PolicyConfig(**kp, **PRESETS["cpu"]["model"])),
        "transformer paper": lambda: DiffusionTransformer(PolicyConfig(**kp, **PRESETS["paper"]["model"])),
        "unet 64-128-256": lambda: UnetDenoiser(PolicyConfig(**kp)),
        "mlp 3 x 1024": lambda: MlpDenoiser(PolicyConfig(**kp)),
    }


def steps_per_second(make, threads: int, precision: str, steps: int, batch: int = 256) -> tuple[float, int]:
    torch.set_num_threads(threads)
    torch.manual_seed(0)
    model = make()
    c = model.config
    optimiser = torch.optim.AdamW(model.parameters(), lr=1e-4)
    sample = torch.randn(batch, c.horizon, c.action_dim)
    cond = torch.randn(batch, c.n_obs_steps, c.cond_dim)
    autocast = torch.autocast("cpu", dtype=torch.bfloat16, enabled=precision == "bf16")

    def step():
        t = torch.randint(0, 100, (batch,))
        with autocast:
            loss = F.mse_loss(model(sample, t, cond).float(), sample)
        optimiser.zero_grad(set_to_none=True)
        loss.backward()
        optimiser.step()

    for _ in range(3):  # warm-up: allocations, kernel selection
        step()
    start = time.perf_counter()
    for _ in range(steps):
        step()
    return steps / (time.perf_counter() - start), sum(p.numel() for p in model.parameters())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=20, help="timed steps per cell (default 20)")
    parser.add_argument("--threads", default="1,2")
    parser.add_argument("--precisions", default="fp32,bf16")
    parser.add_argument("--only", default=None, help="comma-separated denoiser names")
    parser.add_argument("--json", default=None)
    args = parser.parse_args()
    machine = machine_record()
    print(f"CPU: {machine['cpu']}, kernels {machine['simd']}, {machine['cores']} cores, torch {machine['torch']}")
    rows, base = [], None
    chosen = denoisers()
    if args.only:
        chosen = {k: v for k, v in chosen.items() if k in args.only.split(",")}
    for name, make in chosen.items():
        for threads in (int(t) for t in args.threads.split(",")):
            for precision in args.precisions.split(","):
                rate, params = steps_per_second(make, threads, precision, args.steps)
                base = base or rate
                rows.append(
                    {
                        "denoiser": name,
                        "parameters": params,
                        "threads": threads,
                        "precision": precision,
                        "steps_per_s": rate,
                        "ratio": rate / base,
                    }
                )
                print(
                    f"{name:<18} {params / 1e6:5.2f} M  {threads} thread(s) {precision}: {rate:6.2f} steps/s "
                    f"({rate / base:4.2f}x)",
                    flush=True,
                )
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"machine": machine, "steps": args.steps, "rows": rows}, f, indent=1)


if __name__ == "__main__":
    main()
