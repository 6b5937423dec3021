"""The C++ inference engine of the keypose predictor, and its PyTorch twin.

:class:`Predictor` loads a weight file into the C++ engine and samples keypose candidates with
confidences; :class:`TorchPredictor` runs the same network from the same file in PyTorch (the
reference of the parity tests and the benchmark's baseline). Given the same noise
(``sample_with_noise``) the two agree to float32 rounding; ``sample(seed=...)`` draws its noise
with each one's own generator, so the candidates differ.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..layout import R6D
from ..nn import MinMax, WeightFileError, load_engine, read_weight_file
from .export import PREDICTOR_MODEL


@dataclass
class Candidates:
    """Keypose candidates of one or more observations.

    ``keyposes`` (B, N, 11) in world units ``[position (m), r6d, gripper qpos (m)]`` with the
    6-D rotation as predicted (orthonormalise it with :func:`keypose.r6d_to_quat`);
    ``confidence`` (B, N), higher is better (minus the denoising residual, see
    docs/predictor.md); ``stage`` (B,) and ``stage_probs`` (B, S) of the auxiliary head."""

    keyposes: np.ndarray
    keyposes_normalised: np.ndarray
    confidence: np.ndarray
    stage_logits: np.ndarray
    stage: np.ndarray

    @property
    def stage_probs(self) -> np.ndarray:
        z = self.stage_logits - self.stage_logits.max(axis=-1, keepdims=True)
        e = np.exp(z)
        return e / e.sum(axis=-1, keepdims=True)

    def most_confident(self) -> np.ndarray:
        """(B, 11): the candidate of highest confidence per observation."""
        i = np.argmax(self.confidence, axis=1)
        return self.keyposes[np.arange(len(i)), i]

    def quats(self) -> np.ndarray:
        """(B, N, 4) xyzw quaternions of the candidates' orientations (Gram-Schmidt)."""
        from ..geometry import r6d_to_quat

        b, n, _ = self.keyposes.shape
        return r6d_to_quat(self.keyposes[..., R6D].reshape(-1, 6).astype(np.float64)).reshape(b, n, 4)


def _obs_batch(obs) -> tuple[np.ndarray, bool]:
    a = np.asarray(obs, dtype=np.float64)
    if a.ndim == 1:
        return a[None, :], True
    return a, False


class Predictor:
    """The keypose predictor on the C++ engine.

    >>> p = Predictor("square.kpw")
    >>> c = p.sample(obs, candidates=24, seed=0)   # obs: (23,) or (B, 23), raw
    >>> c.keyposes.shape, c.confidence.shape        # (1, 24, 11), (1, 24)
    """

    def __init__(self, path: str | Path, threads: int = 0):
        self.path = Path(path)
        self._engine, self.header = load_engine("KeyposePredictor", self.path, threads)

    @property
    def num_stages(self) -> int:
        return self._engine.num_stages

    @property
    def parameters(self) -> int:
        return self._engine.parameters

    @property
    def threads(self) -> int:
        return self._engine.threads

    @threads.setter
    def threads(self, value: int) -> None:
        self._engine.threads = int(value)

    def flops(self, batch: int = 1, candidates: int = 24) -> float:
        return self._engine.flops(batch, candidates)

    @staticmethod
    def _wrap(d: dict) -> Candidates:
        return Candidates(d["keyposes"], d["keyposes_normalised"], d["confidence"], d["stage_logits"], d["stage"])

    def sample(self, obs, candidates: int = 24, seed: int = 0, reference: bool = False) -> Candidates:
        """Candidates from the engine's own noise (reproducible from ``seed``). obs: raw
        23-D observations, (23,) or (B, 23); the result always has a batch axis."""
        batch, _ = _obs_batch(obs)
        return self._wrap(self._engine.sample(batch, int(candidates), int(seed), bool(reference)))

    def sample_with_noise(self, obs, z, eps, reference: bool = False) -> Candidates:
        """Candidates from given noise z, eps (B, N, 11)."""
        batch, _ = _obs_batch(obs)
        return self._wrap(
            self._engine.sample_with_noise(
                batch, np.asarray(z, np.float32), np.asarray(eps, np.float32), bool(reference)
            )
        )

    def denoise(self, obs, x, sigma: float, reference: bool = False) -> np.ndarray:
        """The consistency function f(x, sigma | obs) on normalised keyposes x (B, N, 11)."""
        batch, _ = _obs_batch(obs)
        return self._engine.denoise(batch, np.asarray(x, np.float32), float(sigma), bool(reference))

    def stage_logits(self, obs) -> np.ndarray:
        batch, _ = _obs_batch(obs)
        return self._engine.stage_logits(batch)


class TorchPredictor:
    """The same predictor in PyTorch, loaded from the same weight file (eager, CPU)."""

    def __init__(self, path: str | Path, device: str = "cpu"):
        import torch

        from .model import KeyposeConsistencyModel, PredictorConfig

        header, tensors = read_weight_file(path)
        if header.get("model") != PREDICTOR_MODEL:
            raise WeightFileError(f"{path}: header.model is {header.get('model')!r}, not {PREDICTOR_MODEL}")
        self.header = header
        self.config = PredictorConfig.from_dict({**header["architecture"], **header["consistency"]})
        self.model = KeyposeConsistencyModel(self.config).to(device)
        state = {k: torch.from_numpy(np.array(v)) for k, v in tensors.items()}
        missing, unexpected = self.model.load_state_dict(state, strict=False)
        if missing or unexpected:
            raise WeightFileError(
                f"{path}: tensors do not fit the architecture (missing {missing}, unexpected {unexpected})"
            )
        self.model.eval()
        self.device = device
        self.obs_norm = MinMax.from_dict(header["normaliser"]["observation"])
        self.keypose_norm = MinMax.from_dict(header["normaliser"]["keypose"])

    def sample_with_noise(self, obs, z, eps) -> Candidates:
        import torch

        batch, _ = _obs_batch(obs)
        obs_n = torch.from_numpy(self.obs_norm.normalise(batch).astype(np.float32)).to(self.device)
        out = self.model.sample(
            obs_n,
            torch.as_tensor(np.asarray(z, np.float32), device=self.device),
            torch.as_tensor(np.asarray(eps, np.float32), device=self.device),
        )
        kp_n = out["keyposes"].cpu().numpy()
        logits = out["stage_logits"].cpu().numpy()
        return Candidates(
            self.keypose_norm.denormalise(kp_n).astype(np.float32),
            kp_n,
            out["confidence"].cpu().numpy(),
            logits,
            np.argmax(logits, axis=-1),
        )

    def sample(self, obs, candidates: int = 24, seed: int = 0) -> Candidates:
        import torch

        batch, _ = _obs_batch(obs)
        g = torch.Generator().manual_seed(int(seed))
        shape = (len(batch), int(candidates), self.config.keypose_dim)
        return self.sample_with_noise(
            batch, torch.randn(shape, generator=g).numpy(), torch.randn(shape, generator=g).numpy()
        )
