"""A quick trial of a candidate denoiser before it enters the package (issue 26, "measure before
choosing"): train it with the package's recipe (the same data windows, normalisers, DDPM schedule,
AdamW, cosine schedule, EMA) for a fixed wall-clock budget on one thread, and evaluate its EMA
weights in the package's closed loop (`keypose.transfer.rollout.run_episode`, DP, Panda, DDPM 100)
at checkpoints along the way, in PyTorch (the candidate has no C++ engine yet).

    python benchmarks/denoiser_trial.py runs/ph/data/square_labels.hdf5 --task square \\
        --arch mlp --minutes 30 --eval-every 2500 --episodes 20 -o runs/ph/trial_mlp.json

Writes a JSON record: settings, machine, the loss curve and the success at each checkpoint.
`python benchmarks/denoiser_trial.py --table RECORD...` prints the records' evaluations as a
Markdown table (docs/policy.md).
"""

from __future__ import annotations

import argparse
import copy
import json
import sys
import time
from pathlib import Path

import numpy as np
import torch
from torch.nn import functional as F

sys.path.insert(0, str(Path(__file__).resolve().parent))
from train_throughput import MlpDenoiser, UnetDenoiser  # noqa: E402

from keypose.nn import machine_record  # noqa: E402
from keypose.policy import PolicyConfig, load_policy_dataset  # noqa: E402
from keypose.policy.training import ema_decay  # noqa: E402

ARCHS = {"mlp": MlpDenoiser, "unet": UnetDenoiser}


class TrialPolicy:
    """The Planner's view of a policy (kind, n_obs_steps, obs_norm, act) over a PyTorch
    denoiser, sampled with diffusers' DDPM as the package's policies are."""

    def __init__(self, model, config: PolicyConfig, data):
        self.model, self.config = model, config
        self.kind, self.n_obs_steps, self.n_action_steps = "dp", config.n_obs_steps, config.n_action_steps
        self.obs_norm, self.action_norm = data.obs_norm, data.action_norm

    def act(self, history, keypose=None, seed: int = 0, sampler: str = "ddpm", steps: int = 100):
        scheduler = self.config.noise_scheduler(sampler)
        scheduler.set_timesteps(int(steps))
        generator = torch.Generator().manual_seed(int(seed) % (1 << 63))
        cond = torch.from_numpy(self.obs_norm.normalise(history)[None].astype(np.float32))
        x = torch.randn((1, self.config.horizon, self.config.action_dim), generator=generator)
        with torch.no_grad():
            for t in scheduler.timesteps:
                x = scheduler.step(self.model(x, t, cond), t, x, generator=generator).prev_sample
        chunk = self.action_norm.denormalise(x[0].numpy())
        start = self.n_obs_steps - 1
        return chunk[start : start + self.n_action_steps]


def evaluate(model, config, data, task: str, episodes: int) -> dict:
    from keypose.sim import env as simenv
    from keypose.transfer.rollout import Planner, run_episode

    env = simenv.make_env(task)
    planner = Planner("dp", TrialPolicy(model, config, data), sampler="ddpm", steps=100)
    rows = [run_episode(env, planner, task=task, robot="Panda", seed=0, episode=e).to_dict() for e in range(episodes)]
    env.close()
    return {
        "success": float(np.mean([r["success"] for r in rows])),
        "outcomes": [r["outcome"] for r in rows],
        "grasp": [r["grasp"] for r in rows],
    }


def markdown(records: list[dict]) -> str:
    """The trials' evaluations as a Markdown table (success and failure classes per checkpoint)."""
    from keypose.transfer.report import format_number, grasp_summary

    lines = [
        "| task | denoiser | parameters | steps | training minutes | success | closed | offset (cm) | angle (deg) |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in records:
        for e in r["evaluations"]:
            g = grasp_summary([{"grasp": f, "outcome": o} for f, o in zip(e["grasp"], e["outcomes"])])
            wins = round(e["success"] * len(e["outcomes"]))
            lines.append(
                f"| {r['settings']['task']} | {r['arch']} | {r['parameters'] / 1e6:.1f} M | {e['step']:,} | "
                f"{e['train_seconds'] / 60:.1f} | {wins} / {len(e['outcomes'])} | {100 * g['closed']:.0f} % | "
                f"{format_number(g['close_offset'], 100)} | {format_number(g['close_angle_deg'])} |"
            )
    return "\n".join(lines) + "\n"


def main() -> None:
    if len(sys.argv) > 1 and sys.argv[1] == "--table":  # the table of existing records
        print(markdown([json.loads(Path(p).read_text()) for p in sys.argv[2:]]), end="")
        return
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("labels")
    parser.add_argument("--task", required=True, choices=("can", "square"))
    parser.add_argument("--arch", choices=sorted(ARCHS), default="mlp")
    parser.add_argument("--minutes", type=float, default=30.0, help="training wall-clock budget")
    parser.add_argument("--eval-every", type=int, default=2500, help="steps between evaluations")
    parser.add_argument("--episodes", type=int, default=20)
    parser.add_argument("--lr", type=float, default=3e-4)
    parser.add_argument("--precision", choices=("fp32", "bf16"), default="bf16")
    parser.add_argument("--obs-norm", default="floor")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("-o", "--output", required=True)
    args = parser.parse_args()
    torch.set_num_threads(1)
    torch.manual_seed(args.seed)
    data = load_policy_dataset(args.labels, obs_norm=args.obs_norm, seed=args.seed)
    config = PolicyConfig(kind="dp")
    part = data.split("train", config)
    rng = np.random.default_rng(args.seed)
    model = ARCHS[args.arch](config)
    ema = copy.deepcopy(model).requires_grad_(False).eval()
    optimiser = torch.optim.AdamW(model.parameters(), lr=args.lr, betas=(0.9, 0.95), weight_decay=1e-3)
    scheduler = config.noise_scheduler("ddpm")
    alphas = scheduler.alphas_cumprod
    obs, actions, windows = (torch.from_numpy(a) for a in (part.obs, part.action, part.windows))
    budget, start = 60.0 * args.minutes, time.perf_counter()
    record = {
        "arch": args.arch,
        "parameters": sum(p.numel() for p in model.parameters()),
        "settings": vars(args),
        "machine": machine_record(),
        "losses": [],
        "evaluations": [],
    }
    autocast = torch.autocast("cpu", dtype=torch.bfloat16, enabled=args.precision == "bf16")
    step, train_seconds = 0, 0.0
    while train_seconds < budget:
        tick = time.perf_counter()
        rows = torch.from_numpy(rng.integers(0, len(part), 256))
        w = windows[rows]
        cond, a0 = obs[w[:, : config.n_obs_steps]], actions[w]
        noise = torch.randn(a0.shape)
        t = torch.randint(0, config.num_train_timesteps, (256,))
        ab = alphas[t][:, None, None]
        with autocast:
            loss = F.mse_loss(model(ab.sqrt() * a0 + (1 - ab).sqrt() * noise, t, cond).float(), noise)
        optimiser.zero_grad(set_to_none=True)
        loss.backward()
        optimiser.step()
        step += 1
        decay = ema_decay(step, 0.75, 1.0, 0.9999)
        with torch.no_grad():
            for e, p in zip(ema.parameters(), model.parameters()):
                e.mul_(decay).add_(p.detach(), alpha=1.0 - decay)
        train_seconds += time.perf_counter() - tick
        if step % 100 == 0:
            record["losses"].append({"step": step, "loss": float(loss), "seconds": train_seconds})
        if step % args.eval_every == 0 or train_seconds >= budget:
            result = evaluate(ema, config, data, args.task, args.episodes)
            record["evaluations"].append({"step": step, "train_seconds": train_seconds, **result})
            print(
                f"step {step} ({train_seconds / 60:.1f} min of training): success {result['success']:.2f}", flush=True
            )
            Path(args.output).write_text(json.dumps(record, indent=1))
    record["wall_seconds"] = time.perf_counter() - start
    Path(args.output).write_text(json.dumps(record, indent=1))


if __name__ == "__main__":
    main()
