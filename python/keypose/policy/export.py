"""The policy's weight file: the shared format (keypose.nn.weights, the one writer)
with model ``keypose-diffusion-policy`` and these header sections (docs/policy.md):

* ``architecture``: the PolicyConfig fields the network needs (kind, sizes, horizon, steps);
* ``scheduler``: the DDPM schedule (num_train_timesteps, betas, clip) and diffusers'
  ``alphas_cumprod`` for reference (the C++ engine computes its own and checks it against this);
* ``normaliser``: ``observation`` (23), ``action`` (10) and ``keypose`` (11) min-max statistics;
* ``training``: the label file, demos, epoch and the commit.
"""

from __future__ import annotations

from datetime import datetime, timezone
from pathlib import Path

from .._version import __version__
from ..layout import OBS_KEYS
from ..nn import training_commit, write_weight_file
from .config import PolicyConfig

POLICY_MODEL = "keypose-diffusion-policy"
ARCHITECTURE_KEYS = (
    "kind",
    "obs_dim",
    "keypose_dim",
    "action_dim",
    "horizon",
    "n_obs_steps",
    "n_action_steps",
    "n_layer",
    "n_head",
    "n_emb",
)
SCHEDULER_KEYS = ("num_train_timesteps", "beta_start", "beta_end", "beta_schedule", "clip_sample", "clip_sample_range")


def policy_header(config: PolicyConfig, normaliser: dict, training: dict | None = None) -> dict:
    cfg = config.to_dict()
    scheduler = {k: cfg[k] for k in SCHEDULER_KEYS}
    scheduler.update(
        prediction_type="epsilon",
        variance_type="fixed_small",
        alphas_cumprod=[float(v) for v in config.noise_scheduler("ddpm").alphas_cumprod],
    )
    return {
        "model": POLICY_MODEL,
        "keypose_version": __version__,
        "created": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        "architecture": {
            **{k: cfg[k] for k in ARCHITECTURE_KEYS},
            "cond_dim": config.cond_dim,
            "ffn_dim": 4 * config.n_emb,
            "activation": "gelu",
            "encoder_activation": "mish",
            "layer_norm_eps": 1e-5,
            "causal_attn": True,
        },
        "scheduler": scheduler,
        "normaliser": dict(normaliser),
        "observation_keys": [[k, w] for k, w in OBS_KEYS],
        "action_layout": "position(3, m, world) + r6d(6) + gripper(1, -1 open .. +1 closed)",
        "training": {"commit": training_commit(), **(training or {})},
    }


def export_policy(model, path: str | Path, normaliser: dict, training: dict | None = None) -> Path:
    """Writes a DiffusionTransformer's weights and header atomically to ``path``."""
    tensors = {name: value.detach().cpu().float().numpy() for name, value in model.state_dict().items()}
    return write_weight_file(path, policy_header(model.config, normaliser, training), tensors)


def export_checkpoint(state: dict, path: str | Path, which: str = "ema") -> Path:
    """Writes a policy checkpoint's EMA (or raw) weights as a weight file."""
    from .training import policy_from_checkpoint

    model = policy_from_checkpoint(state, which)
    training = {
        **state["data"],
        "epoch": state["epoch"],
        "step": state["step"],
        "weights": which,
        "train_config": state["train_config"],
        "history_last": state["history"][-1] if state["history"] else None,
    }
    return export_policy(model, path, state["normaliser"], training)
