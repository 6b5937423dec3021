"""Consistency training of the keypose predictor (improved consistency training, Song &
Dhariwal 2023, with an EMA target network), plus the auxiliary stage head.

Per step, for a batch of (observation o, next keypose x, stage s) rows:

* discretisation N(k) = min(s0 2^floor(k / K'), s1) + 1 with K' = floor(K / (log2(s1/s0) + 1))
  (the iCT curriculum; K = total steps) and Karras noise levels
  sigma_i = (sigma_min^(1/rho) + i/(N-1) (sigma_max^(1/rho) - sigma_min^(1/rho)))^rho;
* i drawn with p(i) proportional to erf((ln sigma_{i+1} - P_mean) / (sqrt 2 P_std))
  - erf((ln sigma_i - P_mean) / (sqrt 2 P_std)) (the iCT lognormal schedule);
* z ~ N(0, I); student f_theta(x + sigma_{i+1} z, sigma_{i+1}), target
  f_target(x + sigma_i z, sigma_i) without gradient, the target being an EMA of the student
  with decay mu(k) = exp(s0 ln(mu0) / (N(k) - 1)) (the CT schedule, mu0 at the start; mu0 = 0 is iCT's plain
  stop-gradient);
* L_kp = mean( lambda(sigma_i) d(f_theta, f_target) ), lambda = 1 / (sigma_{i+1} - sigma_i),
  d the pseudo-Huber metric sqrt(|a - b|^2 + c^2) - c with c = 0.00054 sqrt(11);
* L = L_kp + stage_weight * CE(stage_head(h_obs), s).

A second, slow EMA of the student (decay ``ema_decay``) is what is evaluated and exported.
Checkpoints are written atomically every ``checkpoint_every`` steps and at the end.
"""

from __future__ import annotations

import copy
import json
import math
import sys
import time
from dataclasses import asdict, dataclass, fields
from pathlib import Path

import numpy as np
import torch
from torch.nn import functional as F

from ..errors import KeyposeError
from ..layout import POS
from ..nn import read_checkpoint, resolve_device, save_checkpoint
from ..progress import progress as progress_bar
from .dataset import TrainingData, load_training_data
from .model import KeyposeConsistencyModel, PredictorConfig

CHECKPOINT_FORMAT = "keypose-predictor-checkpoint"
CHECKPOINT_VERSION = 1


@dataclass
class TrainConfig:
    steps: int = 20000
    batch_size: int = 256
    lr: float = 5e-4
    warmup_steps: int = 500
    weight_decay: float = 0.0
    grad_clip: float = 1.0
    stage_weight: float = 0.1
    # iCT schedule and curriculum
    s0: int = 10
    s1: int = 1280
    rho: float = 7.0
    p_mean: float = -1.1
    p_std: float = 2.0
    #: target-network EMA: mu(k) = exp(s0 ln(mu0) / (N(k) - 1)); 0 gives iCT's stop-gradient target
    target_mu0: float = 0.9
    #: EMA of the student that is evaluated and exported
    ema_decay: float = 0.999
    seed: int = 0
    device: str = "auto"
    checkpoint_every: int = 2000
    eval_every: int = 1000
    eval_candidates: int = 24
    eval_max_rows: int = 512

    def __post_init__(self) -> None:
        def need(condition: bool, what: str, value) -> None:
            if not condition:
                raise KeyposeError(f"predictor training: {what}, got {value!r}")

        def finite(value) -> bool:
            return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)

        for name in ("steps", "batch_size", "s0", "checkpoint_every", "eval_every", "eval_candidates", "eval_max_rows"):
            value = getattr(self, name)
            need(
                isinstance(value, int) and not isinstance(value, bool) and value >= 1,
                f"{name} must be a whole number >= 1",
                value,
            )
        need(
            isinstance(self.warmup_steps, int) and self.warmup_steps >= 0,
            "warmup_steps must be a whole number >= 0",
            self.warmup_steps,
        )
        need(isinstance(self.s1, int) and self.s1 > self.s0, "s1 must be a whole number > s0", self.s1)
        need(finite(self.lr) and self.lr > 0, "lr must be a positive number", self.lr)
        for name in ("weight_decay", "stage_weight"):
            need(
                finite(getattr(self, name)) and getattr(self, name) >= 0,
                f"{name} must be a number >= 0",
                getattr(self, name),
            )
        for name in ("grad_clip", "rho", "p_std"):
            need(
                finite(getattr(self, name)) and getattr(self, name) > 0,
                f"{name} must be a positive number",
                getattr(self, name),
            )
        need(finite(self.p_mean), "p_mean must be a finite number", self.p_mean)
        for name in ("target_mu0", "ema_decay"):
            need(
                finite(getattr(self, name)) and 0 <= getattr(self, name) < 1,
                f"{name} must be in [0, 1)",
                getattr(self, name),
            )

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "TrainConfig":
        known = {f.name for f in fields(cls)}
        return cls(**{k: v for k, v in d.items() if k in known})


# ------------------------------------------------------------------------------------------
# Schedules
# ------------------------------------------------------------------------------------------


def discretisation(step: int, total: int, s0: int, s1: int) -> int:
    """N(k) of the iCT curriculum: doubles from s0 to s1 over training; returns N + 1."""
    k_prime = max(1, math.floor(total / (math.log2(s1 / s0) + 1)))
    return min(s0 * 2 ** (step // k_prime), s1) + 1


def karras_sigmas(n: int, sigma_min: float, sigma_max: float, rho: float) -> np.ndarray:
    i = np.arange(n, dtype=np.float64)
    a, b = sigma_min ** (1 / rho), sigma_max ** (1 / rho)
    return (a + i / (n - 1) * (b - a)) ** rho


def lognormal_index_probs(sigmas: np.ndarray, p_mean: float, p_std: float) -> np.ndarray:
    from scipy.special import erf

    cdf = erf((np.log(sigmas) - p_mean) / (math.sqrt(2.0) * p_std))
    p = cdf[1:] - cdf[:-1]
    p = np.maximum(p, 0.0)
    return p / p.sum()


def target_decay(n_plus_one: int, s0: int, mu0: float) -> float:
    if mu0 <= 0.0:
        return 0.0
    return math.exp(s0 * math.log(mu0) / (n_plus_one - 1))


def pseudo_huber(a: torch.Tensor, b: torch.Tensor, c: float) -> torch.Tensor:
    return torch.sqrt(((a - b) ** 2).sum(dim=-1) + c * c) - c


# ------------------------------------------------------------------------------------------
# Checkpoints
# ------------------------------------------------------------------------------------------


def load_checkpoint(path: str | Path) -> dict:
    return read_checkpoint(path, CHECKPOINT_FORMAT, CHECKPOINT_VERSION, "predictor")


def model_from_checkpoint(state: dict, which: str = "ema") -> KeyposeConsistencyModel:
    model = KeyposeConsistencyModel(PredictorConfig.from_dict(state["model_config"]))
    model.load_state_dict(state[which])
    model.eval()
    return model


# ------------------------------------------------------------------------------------------
# Evaluation during training
# ------------------------------------------------------------------------------------------


@torch.no_grad()
def quick_metrics(
    model: KeyposeConsistencyModel,
    obs: torch.Tensor,
    kp: torch.Tensor,
    stage: torch.Tensor,
    candidates: int,
    generator: torch.Generator,
    half_range: torch.Tensor,
) -> dict:
    """Stage accuracy and position errors (cm) of best-of-N and most-confident candidates,
    on normalised rows."""
    model.eval()
    b = obs.shape[0]
    shape = (b, candidates, kp.shape[-1])
    z = torch.randn(shape, generator=generator).to(obs.device)
    eps = torch.randn(shape, generator=generator).to(obs.device)
    out = model.sample(obs, z, eps)
    pos = (out["keyposes"][..., POS] - kp[:, None, POS]) * half_range[POS]
    err = torch.linalg.vector_norm(pos, dim=-1) * 100.0
    best = err.min(dim=1).values
    top = err[torch.arange(b), out["confidence"].argmax(dim=1)]
    acc = (out["stage_logits"].argmax(dim=1) == stage).float().mean()
    return {
        "stage_acc": float(acc),
        "pos_best_cm": float(best.mean()),
        "pos_top_cm": float(top.mean()),
        "pos_mean_cm": float(err.mean()),
    }


# ------------------------------------------------------------------------------------------
# Training
# ------------------------------------------------------------------------------------------


def _ema_update(target: torch.nn.Module, source: torch.nn.Module, decay: float) -> None:
    with torch.no_grad():
        for t, s in zip(target.parameters(), source.parameters()):
            t.lerp_(s, 1.0 - decay)


def _normaliser_record(data: TrainingData) -> dict:
    """The normalisers as the checkpoint stores them."""
    return {"observation": data.obs_norm.to_dict(), "keypose": data.keypose_norm.to_dict()}


def _check_resumed_data(resumed: dict, data: TrainingData) -> None:
    """A resumed run must see the demos, split and normalisers it started with."""
    record = resumed.get("data", {})
    checks = [
        ("label file (sha256)", record.get("labels_sha256"), data.labels_sha256),
        ("training demos", record.get("train_demos"), data.train),
        ("validation demos", record.get("valid_demos"), data.valid),
        ("normalisers", resumed.get("normaliser"), _normaliser_record(data)),
    ]
    for what, before, now in checks:
        if before != now:
            raise KeyposeError(
                f"cannot resume: the {what} differ from the checkpoint's (load the "
                f"same label file with the checkpoint's seed "
                f"{resumed['train_config'].get('seed')})"
            )


def train_predictor(
    data: TrainingData | str | Path,
    output: str | Path,
    *,
    dataset: str | Path | None = None,
    model_config: PredictorConfig | None = None,
    train_config: TrainConfig | None = None,
    resume: str | Path | None = None,
    progress: bool = True,
    log=None,
) -> dict:
    """Trains a predictor and writes checkpoints to ``output``; returns the final checkpoint
    state (``state["ema"]`` holds the weights to export)."""
    tc = train_config or TrainConfig()
    log = log or (lambda msg: print(msg, file=sys.stderr))
    resumed = load_checkpoint(resume) if resume else None
    if resumed is not None:
        # The run goes on as it was configured, on the device asked for now.
        tc = TrainConfig.from_dict({**resumed["train_config"], "steps": tc.steps, "device": tc.device})
    if not isinstance(data, TrainingData):
        data = load_training_data(data, dataset, seed=tc.seed)
    if resumed is not None:
        mc = PredictorConfig.from_dict(resumed["model_config"])
    else:
        mc = model_config or PredictorConfig()
        mc = PredictorConfig.from_dict({**mc.to_dict(), "num_stages": data.num_stages})
    if mc.num_stages < data.num_stages:
        raise KeyposeError(f"the data has {data.num_stages} stages, the checkpoint's model {mc.num_stages}")
    if resumed is not None:
        _check_resumed_data(resumed, data)

    torch.manual_seed(tc.seed)
    np_rng = np.random.default_rng(tc.seed)
    device = resolve_device(tc.device)
    model = KeyposeConsistencyModel(mc).to(device)
    target = copy.deepcopy(model).requires_grad_(False)
    ema = copy.deepcopy(model).requires_grad_(False)
    optimiser = torch.optim.AdamW(model.parameters(), lr=tc.lr, weight_decay=tc.weight_decay)
    start, history = 0, []
    if resumed is not None:
        model.load_state_dict(resumed["model"])
        target.load_state_dict(resumed["target"])
        ema.load_state_dict(resumed["ema"])
        optimiser.load_state_dict(resumed["optimizer"])
        start, history = int(resumed["step"]), list(resumed.get("history", []))
        torch.set_rng_state(resumed["torch_rng"])
        np_rng.bit_generator.state = resumed["numpy_rng"]
        if start >= tc.steps:
            log(f"checkpoint is at step {start} >= {tc.steps}: nothing to do")
            return resumed

    obs, kp, stage = (torch.from_numpy(a).to(device) for a in data.rows("train"))
    v_obs, v_kp, v_stage = data.rows("valid")
    if len(v_stage) > tc.eval_max_rows:
        pick = np.random.default_rng(tc.seed + 1).choice(len(v_stage), tc.eval_max_rows, replace=False)
        v_obs, v_kp, v_stage = v_obs[pick], v_kp[pick], v_stage[pick]
    v_obs, v_kp, v_stage = (torch.from_numpy(a).to(device) for a in (v_obs, v_kp, v_stage))
    half_range = torch.as_tensor(data.keypose_norm.half_range, dtype=torch.float32, device=device)
    huber_c = 0.00054 * math.sqrt(mc.keypose_dim)
    n_rows = obs.shape[0]

    record = {
        "labels": str(data.labels_path),
        "labels_sha256": data.labels_sha256,
        "dataset": str(data.dataset_path),
        "dataset_sha256": data.dataset_sha256,
        "train_demos": data.train,
        "valid_demos": data.valid,
    }

    def state_dict(step: int) -> dict:
        return {
            "format": CHECKPOINT_FORMAT,
            "version": CHECKPOINT_VERSION,
            "step": step,
            "model_config": mc.to_dict(),
            "train_config": tc.to_dict(),
            "model": model.state_dict(),
            "target": target.state_dict(),
            "ema": ema.state_dict(),
            "optimizer": optimiser.state_dict(),
            "history": history,
            "normaliser": _normaliser_record(data),
            "data": record,
            "torch_rng": torch.get_rng_state(),
            "numpy_rng": np_rng.bit_generator.state,
        }

    output = Path(output)
    eval_gen = torch.Generator().manual_seed(tc.seed + 2)
    bar = progress_bar(tc.steps, initial=start, enabled=progress, desc="train predictor", unit="step")
    t0 = time.perf_counter()
    cached_n, sigmas_t, probs = -1, None, None
    running = {"loss_kp": 0.0, "loss_stage": 0.0, "n": 0}
    for step in range(start, tc.steps):
        n_plus_one = discretisation(step, tc.steps, tc.s0, tc.s1)
        if n_plus_one != cached_n:
            sig = karras_sigmas(n_plus_one, mc.sigma_min, mc.sigma_max, tc.rho)
            probs = lognormal_index_probs(sig, tc.p_mean, tc.p_std)
            sigmas_t = torch.as_tensor(sig, dtype=torch.float32, device=device)
            cached_n = n_plus_one
        for group in optimiser.param_groups:
            group["lr"] = tc.lr * min(1.0, (step + 1) / max(1, tc.warmup_steps))

        rows = torch.from_numpy(np_rng.integers(0, n_rows, tc.batch_size)).to(device)
        idx = torch.from_numpy(np_rng.choice(len(probs), tc.batch_size, p=probs)).to(device)
        x0, o, s = kp[rows], obs[rows], stage[rows]
        z = torch.randn_like(x0)
        sigma_cur, sigma_next = sigmas_t[idx], sigmas_t[idx + 1]
        model.train()
        h_obs = model.encode(o)
        student = model.consistency(x0 + sigma_next[:, None] * z, sigma_next, h_obs)
        with torch.no_grad():
            teacher = target.consistency(x0 + sigma_cur[:, None] * z, sigma_cur, target.encode(o))
        weight = 1.0 / (sigma_next - sigma_cur)
        loss_kp = (weight * pseudo_huber(student, teacher, huber_c)).mean()
        loss_stage = F.cross_entropy(model.stage_logits(h_obs), s)
        loss = loss_kp + tc.stage_weight * loss_stage
        if not torch.isfinite(loss):
            raise KeyposeError(f"training diverged at step {step} (loss {float(loss)}); lower --lr")
        optimiser.zero_grad(set_to_none=True)
        loss.backward()
        if tc.grad_clip > 0:
            torch.nn.utils.clip_grad_norm_(model.parameters(), tc.grad_clip)
        optimiser.step()
        _ema_update(target, model, target_decay(n_plus_one, tc.s0, tc.target_mu0))
        _ema_update(ema, model, min(tc.ema_decay, (1 + step) / (10 + step)))

        running["loss_kp"] += loss_kp.item()
        running["loss_stage"] += loss_stage.item()
        running["n"] += 1
        done = step + 1
        bar.update(1)
        if done % tc.eval_every == 0 or done == tc.steps:
            entry = {
                "step": done,
                "N": n_plus_one - 1,
                "lr": optimiser.param_groups[0]["lr"],
                "loss_kp": running["loss_kp"] / running["n"],
                "loss_stage": running["loss_stage"] / running["n"],
                "seconds": time.perf_counter() - t0,
            }
            running = {"loss_kp": 0.0, "loss_stage": 0.0, "n": 0}
            if len(v_stage):
                entry.update(
                    {
                        f"valid_{k}": v
                        for k, v in quick_metrics(
                            ema, v_obs, v_kp, v_stage, tc.eval_candidates, eval_gen, half_range
                        ).items()
                    }
                )
            history.append(entry)
            bar.set_postfix(
                {
                    k: round(v, 3)
                    for k, v in entry.items()
                    if k in ("loss_kp", "valid_stage_acc", "valid_pos_best_cm", "valid_pos_top_cm")
                }
            )
            if not progress:
                log(json.dumps({k: (round(v, 5) if isinstance(v, float) else v) for k, v in entry.items()}))
        if done % tc.checkpoint_every == 0 or done == tc.steps:
            save_checkpoint(output, state_dict(done))
    bar.close()
    return state_dict(tc.steps)
