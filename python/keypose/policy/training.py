"""Training of the diffusion policies: diffusion_policy's recipe for the low-dim transformer.

Per step, for a batch of windows (condition c, normalised action chunk a0): t ~ U{0..T-1},
eps ~ N(0, I), a_t = diffusers' ``add_noise(a0, eps, t)``, loss = MSE(eps_theta(a_t, t | c), eps).
AdamW (betas 0.9 / 0.95, weight decay on weight matrices only), cosine learning rate with a
linear warm-up (diffusers' ``get_cosine_schedule_with_warmup``, per step), EMA weights with
diffusion_policy's warm-up decay 1 - (1 + k / inv_gamma)^-power clamped to [0, max_decay].

Epochs are the unit of the schedule, of validation and of checkpoints, as in diffusion_policy.
A checkpoint holds everything a resumed run needs to continue bit for bit (model, EMA,
optimiser, learning-rate schedule, both random generators, history); it is written atomically
every ``checkpoint_every`` epochs, at the end, and when ``max_minutes`` is reached (the run
then stops cleanly and ``--resume`` continues it). ``keep_epochs`` additionally writes the EMA
weights of those epochs as weight files next to the checkpoint (the paper evaluates three
checkpoints per seed).
"""

from __future__ import annotations

import copy
import json
import sys
import time
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path

import numpy as np
import torch
from torch.nn import functional as F

from ..errors import KeyposeError
from ..nn import machine_record, read_checkpoint, resolve_device, save_checkpoint
from ..progress import progress as progress_bar
from .config import PRECISIONS, PolicyConfig
from .dataset import OBS_NORMS, PolicyDataset, fit_obs_norm
from .model import DiffusionTransformer

CHECKPOINT_FORMAT = "keypose-policy-checkpoint"
CHECKPOINT_VERSION = 1


@dataclass
class PolicyTrainConfig:
    epochs: int = 100
    batch_size: int = 256
    lr: float = 1e-4
    weight_decay: float = 1e-3
    beta1: float = 0.9
    beta2: float = 0.95
    warmup_steps: int = 1000
    ema_power: float = 0.75
    ema_inv_gamma: float = 1.0
    ema_max_decay: float = 0.9999
    seed: int = 0
    device: str = "auto"
    checkpoint_every: int = 10
    keep_epochs: list[int] = field(default_factory=list)
    valid_max_windows: int = 2048
    #: stop cleanly (with a checkpoint) at the first epoch end after this many minutes; 0: never
    max_minutes: float = 0.0
    #: the observation normaliser (keypose.policy.dataset.OBS_NORMS); the data must be loaded with it
    obs_norm: str = "minmax"
    #: fp32, or bf16: forward and loss under bfloat16 autocast (weights, optimiser and EMA stay
    #: float32); fast on CPUs with AVX512-BF16 or AMX and on recent GPUs
    precision: str = "fp32"

    def __post_init__(self) -> None:
        for name in ("epochs", "batch_size", "checkpoint_every", "valid_max_windows"):
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or value < 1:
                raise KeyposeError(f"{name} must be a positive integer, got {value!r}")
        if not (np.isfinite(self.lr) and self.lr > 0):
            raise KeyposeError(f"lr must be a positive number, got {self.lr}")
        if not (np.isfinite(self.weight_decay) and self.weight_decay >= 0):
            raise KeyposeError(f"weight_decay must be >= 0, got {self.weight_decay}")
        if self.warmup_steps < 0:
            raise KeyposeError(f"warmup_steps must be >= 0, got {self.warmup_steps}")
        if not (np.isfinite(self.max_minutes) and self.max_minutes >= 0):
            raise KeyposeError(f"max_minutes must be >= 0, got {self.max_minutes}")
        if not 0 <= self.ema_max_decay < 1:
            raise KeyposeError(f"ema_max_decay must be in [0, 1), got {self.ema_max_decay}")
        if self.precision not in PRECISIONS:
            raise KeyposeError(f"precision must be one of {PRECISIONS}, got {self.precision!r}")
        if self.obs_norm not in OBS_NORMS:
            raise KeyposeError(f"obs_norm must be one of {OBS_NORMS}, got {self.obs_norm!r}")

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "PolicyTrainConfig":
        known = {f.name for f in fields(cls)}
        return cls(**{k: v for k, v in d.items() if k in known})


def kept_weight_path(checkpoint: str | Path, epoch: int) -> Path:
    """Where the weights of kept epoch `epoch` of a run with this checkpoint are written."""
    checkpoint = Path(checkpoint)
    return checkpoint.with_name(f"{checkpoint.stem}.e{epoch:04d}.kpw")


def record_path(checkpoint: str | Path) -> Path:
    """The training record beside a checkpoint (``run.ckpt`` -> ``run.json``)."""
    return Path(checkpoint).with_suffix(".json")


def write_training_record(checkpoint: str | Path, state: dict, weights=()) -> Path:
    """Writes (atomically) the run's record beside its checkpoint: settings, data and their
    hashes, the per-epoch loss curve, the machine, and the sha256 of every weight file written
    so far (the kept epochs' and ``weights``). Small enough for docs/results; no weights."""
    from ..outputs import write_text
    from ..robomimic import file_sha256

    files = [kept_weight_path(checkpoint, e) for e in state["train_config"]["keep_epochs"]] + [Path(w) for w in weights]
    record = {
        "format": "keypose-policy-training-record",
        "version": 1,
        "kind": state["model_config"]["kind"],
        "epoch": state["epoch"],
        "step": state["step"],
        "model_config": state["model_config"],
        "train_config": state["train_config"],
        "data": state["data"],
        "machine": machine_record(),
        "weights": {f.name: file_sha256(f) for f in files if f.is_file()},
        "history": state["history"],
    }
    return write_text(record_path(checkpoint), json.dumps(record, indent=1) + "\n")


def ema_decay(step: int, power: float, inv_gamma: float, max_decay: float) -> float:
    """diffusion_policy's EMAModel.get_decay of optimisation step `step` (1-based)."""
    k = step - 1
    if k <= 0:
        return 0.0
    return float(min(max_decay, max(0.0, 1.0 - (1.0 + k / inv_gamma) ** -power)))


def load_policy_checkpoint(path: str | Path) -> dict:
    return read_checkpoint(path, CHECKPOINT_FORMAT, CHECKPOINT_VERSION, "policy")


def policy_from_checkpoint(state: dict, which: str = "ema") -> DiffusionTransformer:
    model = DiffusionTransformer(PolicyConfig.from_dict(state["model_config"]))
    model.load_state_dict(state[which])
    model.eval()
    return model


def _data_record(data: PolicyDataset) -> dict:
    b = data.base
    return {
        "labels": str(b.labels_path),
        "labels_sha256": b.labels_sha256,
        "dataset": str(b.dataset_path),
        "dataset_sha256": b.dataset_sha256,
        "train_demos": b.train,
        "valid_demos": b.valid,
    }


def _check_resumed(resumed: dict, data: PolicyDataset, mc: PolicyConfig) -> None:
    record = resumed["data"]
    checks = [
        ("label file (sha256)", record["labels_sha256"], data.base.labels_sha256),
        ("training demos", record["train_demos"], data.train),
        ("validation demos", record["valid_demos"], data.valid),
        ("normalisers", resumed["normaliser"], data.normalisers()),
    ]
    for what, before, now in checks:
        if before != now:
            raise KeyposeError(
                f"cannot resume: the {what} differ from the checkpoint's (load the same "
                f"label file with the checkpoint's seed {resumed['train_config']['seed']})"
            )
    if resumed["model_config"] != mc.to_dict():
        raise KeyposeError("cannot resume: the model configuration differs from the checkpoint's")


class _Batches:
    """Normalised windows of one split as tensors on the training device."""

    def __init__(self, data: PolicyDataset, split: str, mc: PolicyConfig, device: torch.device):
        part = data.split(split, mc)
        self.n = len(part)
        self.windows = torch.from_numpy(part.windows).to(device)
        obs = torch.from_numpy(part.obs).to(device)
        self.cond_rows = torch.cat([obs, torch.from_numpy(part.keypose).to(device)], dim=1) if mc.kind == "kp" else obs
        self.action_rows = torch.from_numpy(part.action).to(device)
        self.to = mc.n_obs_steps

    def get(self, rows: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        w = self.windows[rows]
        return self.cond_rows[w[:, : self.to]], self.action_rows[w]


def train_policy(
    data: PolicyDataset,
    output: str | Path,
    *,
    model_config: PolicyConfig | None = None,
    train_config: PolicyTrainConfig | None = None,
    resume: str | Path | None = None,
    progress: bool = True,
    log=None,
    on_keep=None,
) -> dict:
    """Trains a DP or KP policy, writing checkpoints to ``output``; returns the last state
    (``state["ema"]`` holds the weights to export). ``on_keep(state, epoch)`` is called at
    each of ``keep_epochs``."""
    from diffusers.optimization import get_cosine_schedule_with_warmup

    tc = train_config or PolicyTrainConfig()
    log = log or (lambda msg: print(msg, file=sys.stderr))
    resumed = load_policy_checkpoint(resume) if resume else None
    if resumed is not None:
        # The run goes on as configured; only its length, time limit and device may change.
        tc = PolicyTrainConfig.from_dict(
            {
                **resumed["train_config"],
                "epochs": tc.epochs,
                "precision": resumed["train_config"].get("precision", "fp32"),
                "device": tc.device,
                "max_minutes": tc.max_minutes,
                "keep_epochs": tc.keep_epochs or resumed["train_config"]["keep_epochs"],
            }
        )
        mc = PolicyConfig.from_dict(resumed["model_config"])
        _check_resumed(resumed, data, mc)
    else:
        mc = model_config or PolicyConfig()

    if data.obs_norm.to_dict() != fit_obs_norm(data.base.obs_norm, tc.obs_norm).to_dict():
        raise KeyposeError(
            f"the data were loaded with another observation normaliser than the "
            f"run's {tc.obs_norm!r}; load them with obs_norm={tc.obs_norm!r}"
        )
    device = resolve_device(tc.device)
    autocast = torch.autocast(device.type, dtype=torch.bfloat16, enabled=tc.precision == "bf16")
    torch.manual_seed(tc.seed)
    np_rng = np.random.default_rng(tc.seed)
    train = _Batches(data, "train", mc, device)
    valid = _Batches(data, "valid", mc, device)
    if train.n == 0:
        raise KeyposeError("no training windows")
    steps_per_epoch = (train.n + tc.batch_size - 1) // tc.batch_size
    total_steps = steps_per_epoch * tc.epochs

    model = DiffusionTransformer(mc).to(device)
    ema = copy.deepcopy(model).requires_grad_(False).eval()
    optimiser = torch.optim.AdamW(model.optim_groups(tc.weight_decay), lr=tc.lr, betas=(tc.beta1, tc.beta2))
    lr_schedule = get_cosine_schedule_with_warmup(optimiser, tc.warmup_steps, total_steps)
    scheduler = mc.noise_scheduler("ddpm")
    alphas = scheduler.alphas_cumprod.to(device)
    epoch, step, history = 0, 0, []
    if resumed is not None:
        model.load_state_dict(resumed["model"])
        ema.load_state_dict(resumed["ema"])
        optimiser.load_state_dict(resumed["optimizer"])
        lr_schedule.load_state_dict(resumed["lr_schedule"])
        epoch, step, history = int(resumed["epoch"]), int(resumed["step"]), list(resumed["history"])
        torch.set_rng_state(resumed["torch_rng"])
        np_rng.bit_generator.state = resumed["numpy_rng"]
        if epoch >= tc.epochs:
            log(f"checkpoint is at epoch {epoch} >= {tc.epochs}: nothing to do")
            return resumed
    if resumed is not None and resumed["train_config"]["epochs"] != tc.epochs:
        # A longer (or shorter) run: the cosine schedule is stretched to the new total.
        lr_schedule = get_cosine_schedule_with_warmup(optimiser, tc.warmup_steps, total_steps, last_epoch=step - 1)

    # Fixed validation noise: the same windows, timesteps and noise at every epoch.
    vgen = torch.Generator().manual_seed(tc.seed + 1)
    v_rows = torch.randperm(valid.n, generator=vgen)[: tc.valid_max_windows].to(device) if valid.n else None
    if v_rows is not None:
        v_t = torch.randint(0, mc.num_train_timesteps, (len(v_rows),), generator=vgen).to(device)
        v_noise = torch.randn((len(v_rows), mc.horizon, mc.action_dim), generator=vgen).to(device)

    def add_noise(a0, noise, t):
        # diffusers' DDPMScheduler.add_noise, on the training device.
        ab = alphas[t][:, None, None]
        return ab.sqrt() * a0 + (1 - ab).sqrt() * noise

    @torch.no_grad()
    def validation_loss() -> float | None:
        if v_rows is None:
            return None
        losses = []
        for i in range(0, len(v_rows), 512):
            rows = v_rows[i : i + 512]
            cond, a0 = valid.get(rows)
            pred = ema(add_noise(a0, v_noise[i : i + 512], v_t[i : i + 512]), v_t[i : i + 512], cond)
            losses.append(F.mse_loss(pred, v_noise[i : i + 512], reduction="sum").item())
        return sum(losses) / (len(v_rows) * mc.horizon * mc.action_dim)

    record = _data_record(data)

    def state_dict() -> dict:
        return {
            "format": CHECKPOINT_FORMAT,
            "version": CHECKPOINT_VERSION,
            "epoch": epoch,
            "step": step,
            "model_config": mc.to_dict(),
            "train_config": tc.to_dict(),
            "model": model.state_dict(),
            "ema": ema.state_dict(),
            "optimizer": optimiser.state_dict(),
            "lr_schedule": lr_schedule.state_dict(),
            "history": history,
            "normaliser": data.normalisers(),
            "data": record,
            "torch_rng": torch.get_rng_state(),
            "numpy_rng": np_rng.bit_generator.state,
        }

    output = Path(output)
    t_start = time.perf_counter()
    elapsed_before = float(history[-1]["seconds"]) if history else 0.0
    bar = progress_bar(tc.epochs, initial=epoch, enabled=progress, desc=f"train {mc.kind} policy", unit="epoch")
    while epoch < tc.epochs:
        model.train()
        order = torch.from_numpy(np_rng.permutation(train.n)).to(device)
        total, count = 0.0, 0
        for i in range(0, train.n, tc.batch_size):
            cond, a0 = train.get(order[i : i + tc.batch_size])
            noise = torch.randn(a0.shape, device=device)
            t = torch.randint(0, mc.num_train_timesteps, (a0.shape[0],), device=device)
            with autocast:
                loss = F.mse_loss(model(add_noise(a0, noise, t), t, cond).float(), noise)
            if not torch.isfinite(loss):
                raise KeyposeError(f"training diverged at epoch {epoch}, step {step} (loss {float(loss)}); lower --lr")
            optimiser.zero_grad(set_to_none=True)
            loss.backward()
            optimiser.step()
            lr_schedule.step()
            step += 1
            decay = ema_decay(step, tc.ema_power, tc.ema_inv_gamma, tc.ema_max_decay)
            with torch.no_grad():
                for e, p in zip(ema.parameters(), model.parameters()):
                    e.mul_(decay).add_(p.detach(), alpha=1.0 - decay)
            total += loss.item() * a0.shape[0]
            count += a0.shape[0]
        epoch += 1
        entry = {
            "epoch": epoch,
            "step": step,
            "lr": optimiser.param_groups[0]["lr"],
            "train_loss": total / count,
            "valid_loss": validation_loss(),
            "seconds": elapsed_before + time.perf_counter() - t_start,
        }
        history.append(entry)
        bar.update(1)
        bar.set_postfix(
            train=f"{entry['train_loss']:.4f}",
            valid=f"{entry['valid_loss']:.4f}" if entry["valid_loss"] is not None else "-",
        )
        if not progress:
            log(json.dumps({k: (round(v, 6) if isinstance(v, float) else v) for k, v in entry.items()}))
        out_of_time = tc.max_minutes > 0 and time.perf_counter() - t_start > 60.0 * tc.max_minutes
        if epoch % tc.checkpoint_every == 0 or epoch == tc.epochs or out_of_time or epoch in tc.keep_epochs:
            state = state_dict()
            save_checkpoint(output, state)
            if epoch in tc.keep_epochs and on_keep is not None:
                on_keep(state, epoch)
            write_training_record(output, state)
        if out_of_time and epoch < tc.epochs:
            log(
                f"stopped after {tc.max_minutes:g} minutes at epoch {epoch}/{tc.epochs}; "
                f"continue with --resume {output}"
            )
            break
    bar.close()
    return state_dict()
