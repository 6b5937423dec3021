"""The predictor's weight file: its header sections (the format itself: keypose.nn.weights and
docs/predictor.md, "Weight file")."""

from __future__ import annotations

from datetime import datetime, timezone
from pathlib import Path

from .._version import __version__
from ..nn import training_commit, write_weight_file

PREDICTOR_MODEL = "keypose-consistency-predictor"


def predictor_header(
    config, obs_norm, keypose_norm, training: dict | None = None, stage_names: list[str] | None = None
) -> dict:
    """The header of a predictor weight file (the sections the C++ engine reads, plus the
    training record)."""
    from ..layout import OBS_KEYS

    cfg = config.to_dict()
    arch_keys = (
        "obs_dim",
        "keypose_dim",
        "embed_dim",
        "hidden_dim",
        "num_blocks",
        "fourier_dim",
        "fourier_max_freq",
        "num_stages",
        "activation",
        "layer_norm_eps",
    )
    cm_keys = ("sigma_min", "sigma_max", "sigma_data", "noise_embed_scale", "confidence_sigma")
    header = {
        "model": PREDICTOR_MODEL,
        "keypose_version": __version__,
        "created": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        "architecture": {k: cfg[k] for k in arch_keys},
        "consistency": {k: cfg[k] for k in cm_keys},
        "normaliser": {"observation": obs_norm.to_dict(), "keypose": keypose_norm.to_dict()},
        "observation_keys": [[k, w] for k, w in OBS_KEYS],
        "keypose_layout": "position(3, m, world) + r6d(6) + gripper_qpos(2, m)",
        "training": {"commit": training_commit(), **(training or {})},
    }
    if stage_names:
        header["stage_names"] = list(stage_names)
    return header


def export_predictor(
    model, path: str | Path, obs_norm, keypose_norm, training: dict | None = None, stage_names: list[str] | None = None
) -> Path:
    """Writes a KeyposeConsistencyModel's weights with its header."""
    tensors = {name: value.detach().cpu().float().numpy() for name, value in model.state_dict().items()}
    header = predictor_header(model.config, obs_norm, keypose_norm, training, stage_names)
    return write_weight_file(path, header, tensors)


def export_predictor_checkpoint(model, state: dict, weights, confidence_sigma: float | None = None) -> Path:
    """Writes a checkpoint's model (``model_from_checkpoint``) as a weight file with its
    normalisers and training record; ``confidence_sigma`` replaces the header's noise level."""
    from ..nn import MinMax

    if confidence_sigma is not None:
        from .model import PredictorConfig

        model.config = PredictorConfig.from_dict({**model.config.to_dict(), "confidence_sigma": confidence_sigma})
    norm = state["normaliser"]
    training = {
        **state["data"],
        "step": state["step"],
        "train_config": state["train_config"],
        "history_last": state["history"][-1] if state["history"] else None,
    }
    return export_predictor(
        model, weights, MinMax.from_dict(norm["observation"]), MinMax.from_dict(norm["keypose"]), training
    )
