"""The diffusion policy on the C++ engine (:class:`Policy`) and its PyTorch twin
(:class:`TorchPolicy`, diffusers' schedulers), both loaded from the same weight file.

Inputs are raw (world units): the observation history ``(To, 23)`` or ``(B, To, 23)``, oldest
first, and for KP the keypose ``(11,)``, ``(B, 11)`` (given to every step of the history) or
``(B, To, 11)``. :meth:`Policy.act` returns the ``n_action_steps`` actions to execute
(diffusion_policy's ``action_pred[:, To - 1 : To - 1 + Ta]``); :meth:`Policy.sample` the whole
chunk. Given the same noise (``sample_with_noise``) the two agree to float32 rounding.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..nn import MinMax, WeightFileError, load_engine, read_weight_file
from .export import POLICY_MODEL

SAMPLERS = ("ddim", "ddpm")


def _inputs(obs, keypose, n_obs_steps: int, obs_dim: int, keypose_dim: int, kind: str):
    """(B, To, obs_dim) float64, (B, To, keypose_dim) float64 or None, and whether the input
    had no batch axis."""
    o = np.asarray(obs, dtype=np.float64)
    single = o.ndim == 2
    if single:
        o = o[None]
    if o.ndim != 3 or o.shape[1:] != (n_obs_steps, obs_dim):
        raise ValueError(
            f"obs_history must have shape ({n_obs_steps}, {obs_dim}) or (B, {n_obs_steps}, "
            f"{obs_dim}), got {np.shape(obs)}"
        )
    if not np.isfinite(o).all():
        raise ValueError("obs_history holds non-finite values")
    if kind == "dp":
        if keypose is not None:
            raise ValueError("a DP policy takes no keypose")
        return o, None, single
    if keypose is None:
        raise ValueError("a KP policy needs a keypose (11,), (B, 11) or (B, To, 11)")
    k = np.asarray(keypose, dtype=np.float64)
    if k.ndim == 0 or k.ndim > 3 or k.shape[-1] != keypose_dim:
        raise ValueError(
            f"keypose must have shape ({keypose_dim},), (B, {keypose_dim}) or (B, {n_obs_steps}, "
            f"{keypose_dim}), got {np.shape(keypose)}"
        )
    if k.ndim == 1:
        k = np.broadcast_to(k, (len(o), keypose_dim))
    if k.ndim == 2:
        k = np.broadcast_to(k[:, None, :], (k.shape[0], n_obs_steps, k.shape[-1]))
    if k.shape != (len(o), n_obs_steps, keypose_dim):
        raise ValueError(
            f"keypose must have shape ({keypose_dim},), (B, {keypose_dim}) or (B, {n_obs_steps}, "
            f"{keypose_dim}) with B = {len(o)}, got {np.shape(keypose)}"
        )
    if not np.isfinite(k).all():
        raise ValueError("keypose holds non-finite values")
    return o, np.ascontiguousarray(k), single


def _check_sampler(sampler: str, steps: int, train_steps: int) -> None:
    if sampler not in SAMPLERS:
        raise ValueError(f"sampler must be one of {SAMPLERS}, got {sampler!r}")
    if not 1 <= int(steps) <= train_steps:
        raise ValueError(f"steps must be in 1..{train_steps}, got {steps}")


def diffusers_step_noise(seed: int, steps: int, shape: tuple) -> np.ndarray:
    """The variance noise diffusers' DDPMScheduler draws over `steps` steps from
    ``torch.Generator().manual_seed(seed)`` (one draw of `shape` per step with t > 0, none at the
    last), as the (steps, *shape) array :meth:`Policy.sample_with_noise` takes: the same noise
    for both engines in the parity checks."""
    import torch

    g = torch.Generator().manual_seed(int(seed))
    draws = [torch.randn(tuple(shape), generator=g).numpy() for _ in range(steps - 1)]
    return np.stack(draws + [np.zeros(tuple(shape), np.float32)])


class Policy:
    """A trained DP or KP policy on the C++ engine.

    >>> policy = Policy("square_kp.kpw")
    >>> actions = policy.act(obs_history, keypose=k, seed=0)   # (Ta, 10) world-frame actions
    """

    def __init__(self, path: str | Path, threads: int = 0):
        self.path = Path(path)
        self._engine, self.header = load_engine("DiffusionPolicy", self.path, threads)

    kind = property(lambda self: self._engine.kind)
    horizon = property(lambda self: self._engine.horizon)
    n_obs_steps = property(lambda self: self._engine.n_obs_steps)
    n_action_steps = property(lambda self: self._engine.n_action_steps)
    parameters = property(lambda self: self._engine.parameters)

    @property
    def threads(self) -> int:
        return self._engine.threads

    @threads.setter
    def threads(self, value: int) -> None:
        self._engine.threads = int(value)

    @property
    def num_train_timesteps(self) -> int:
        return int(self.header["scheduler"]["num_train_timesteps"])

    @property
    def obs_norm(self) -> MinMax:
        """The observation normaliser the policy was trained with (its weight file's)."""
        return MinMax.from_dict(self.header["normaliser"]["observation"])

    def flops_per_step(self) -> float:
        return self._engine.flops_per_step()

    def _prepare(self, obs_history, keypose):
        return _inputs(
            obs_history, keypose, self.n_obs_steps, self._engine.obs_dim, self._engine.keypose_dim, self.kind
        )

    def sample(
        self, obs_history, keypose=None, seed: int = 0, sampler: str = "ddim", steps: int = 10, reference: bool = False
    ) -> np.ndarray:
        """The whole predicted chunk (B, H, 10) in world units (no batch axis for unbatched input)."""
        _check_sampler(sampler, steps, self.num_train_timesteps)
        o, k, single = self._prepare(obs_history, keypose)
        out = self._engine.sample(o, k, sampler, int(steps), int(seed), bool(reference))["actions"]
        return out[0] if single else out

    def act(self, obs_history, keypose=None, seed: int = 0, sampler: str = "ddim", steps: int = 10) -> np.ndarray:
        """The actions to execute, (Ta, 10) or (B, Ta, 10): position (m, world), 6-D rotation,
        gripper (-1 open .. +1 closed)."""
        chunk = self.sample(obs_history, keypose, seed, sampler, steps)
        start = self.n_obs_steps - 1
        return chunk[..., start : start + self.n_action_steps, :]

    def sample_with_noise(
        self,
        obs_history,
        keypose,
        noise,
        step_noise=None,
        sampler: str = "ddim",
        steps: int = 10,
        reference: bool = False,
    ) -> np.ndarray:
        """A chunk (B, H, 10) from given noise (B, H, 10) and, for DDPM, the step noise
        (steps, B, H, 10)."""
        _check_sampler(sampler, steps, self.num_train_timesteps)
        o, k, _ = self._prepare(obs_history, keypose)
        sn = None if step_noise is None else np.asarray(step_noise, np.float32)
        return self._engine.sample_with_noise(
            o, k, sampler, int(steps), np.asarray(noise, np.float32), sn, bool(reference)
        )["actions"]

    def predict_noise(self, x, timestep: int, cond, reference: bool = False) -> np.ndarray:
        """The denoiser alone: eps (B, H, 10) of normalised chunks x at `timestep`, given
        normalised condition tokens cond (B, To, C)."""
        return self._engine.predict_noise(
            np.asarray(x, np.float32), int(timestep), np.asarray(cond, np.float32), bool(reference)
        )


class TorchPolicy:
    """The same policy in PyTorch with diffusers' schedulers (eager; the parity reference and
    the benchmark's baseline)."""

    def __init__(self, path: str | Path, device: str = "cpu"):
        import torch

        from .config import PolicyConfig
        from .model import DiffusionTransformer

        header, tensors = read_weight_file(path)
        if header.get("model") != POLICY_MODEL:
            raise WeightFileError(f"{path}: header.model is {header.get('model')!r}, not {POLICY_MODEL}")
        self.header = header
        arch = {k: v for k, v in header["architecture"].items() if k in PolicyConfig.__dataclass_fields__}
        sched = {k: v for k, v in header["scheduler"].items() if k in PolicyConfig.__dataclass_fields__}
        self.config = PolicyConfig.from_dict({**arch, **sched})
        self.model = DiffusionTransformer(self.config).to(device).eval()
        state = {k: torch.from_numpy(np.array(v)) for k, v in tensors.items()}
        missing, unexpected = self.model.load_state_dict(state, strict=False)
        if missing or unexpected:
            raise WeightFileError(
                f"{path}: tensors do not fit the architecture (missing {missing}, unexpected {unexpected})"
            )
        self.device = device
        norm = header["normaliser"]
        self.obs_norm = MinMax.from_dict(norm["observation"])
        self.action_norm = MinMax.from_dict(norm["action"])
        self.keypose_norm = MinMax.from_dict(norm["keypose"])

    def condition(self, obs_history, keypose=None) -> np.ndarray:
        """Normalised condition tokens (B, To, C) of raw inputs."""
        c = self.config
        o, k, _ = _inputs(obs_history, keypose, c.n_obs_steps, c.obs_dim, c.keypose_dim, c.kind)
        parts = [self.obs_norm.normalise(o)]
        if k is not None:
            parts.append(self.keypose_norm.normalise(k))
        return np.concatenate(parts, axis=-1).astype(np.float32)

    def sample_with_noise(
        self, obs_history, keypose, noise, sampler: str = "ddim", steps: int = 10, generator=None
    ) -> np.ndarray:
        """A chunk (B, H, 10) in world units from the initial noise; DDPM draws its step noise
        from `generator` (a torch.Generator) as diffusers does."""
        import torch

        _check_sampler(sampler, steps, self.config.num_train_timesteps)
        cond = torch.from_numpy(self.condition(obs_history, keypose)).to(self.device)
        scheduler = self.config.noise_scheduler(sampler)
        scheduler.set_timesteps(int(steps))
        x = torch.as_tensor(np.asarray(noise, np.float32), device=self.device)
        with torch.no_grad():
            for t in scheduler.timesteps:
                eps = self.model(x, t, cond)
                x = scheduler.step(eps, t, x, generator=generator).prev_sample
        return self.action_norm.denormalise(x.cpu().numpy())
