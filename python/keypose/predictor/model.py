"""The consistency-model keypose predictor in PyTorch (docs/predictor.md).

One network evaluation maps Gaussian noise to a keypose candidate for the current observation;
a second one at a small noise level scores the candidate (its confidence). The C++ engine
(``keypose._core.KeyposePredictor``) computes the same function from exported weights.

Network (E = embed_dim, H = hidden_dim, F = fourier_dim, S = num_stages)::

    h_obs   = obs_encoder(o)                 Linear(23, E) - act - Linear(E, E)
    h_sigma = noise_mlp(fourier(c_noise))    Linear(F, E) - act - Linear(E, E)
    cond    = act(h_obs + h_sigma)
    h       = in_proj(c_in * x)              Linear(11, H)
    block:  scale, shift = film(cond)        Linear(E, 2H)
            h = h + linear(act(LN(h) * (1 + scale) + shift))
    F       = out_proj(act(LN(h)))           Linear(H, 11)
    f(x, sigma | o) = c_skip(sigma) x + c_out(sigma) F
    stage logits = stage_head(h_obs)         Linear(E, E) - act - Linear(E, S)

The layer norms have no affine parameters (FiLM provides scale and shift). The scalar
coefficients and the sinusoidal noise features are computed in float64 and rounded once, as
the C++ engine does, so the two agree to float32 rounding.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields

import torch
from torch import nn
from torch.nn import functional as F

from ..layout import KEYPOSE_DIM, OBS_DIM

ACTIVATIONS = {"silu": nn.SiLU, "mish": nn.Mish, "gelu": nn.GELU, "relu": nn.ReLU}


@dataclass
class PredictorConfig:
    """Architecture and consistency-model parameterisation (stored in the weight header)."""

    obs_dim: int = OBS_DIM
    keypose_dim: int = KEYPOSE_DIM
    embed_dim: int = 144
    hidden_dim: int = 256
    num_blocks: int = 2
    fourier_dim: int = 64
    fourier_max_freq: float = 100.0
    num_stages: int = 5
    activation: str = "silu"
    layer_norm_eps: float = 1e-5
    # EDM / consistency parameterisation (Karras et al. 2022, Song et al. 2023).
    sigma_min: float = 0.002
    sigma_max: float = 80.0
    sigma_data: float = 0.5
    noise_embed_scale: float = 0.25
    #: noise level sigma_c of the confidence (see docs/predictor.md)
    confidence_sigma: float = 0.2

    def __post_init__(self) -> None:
        for name in ("obs_dim", "keypose_dim", "embed_dim", "hidden_dim", "fourier_dim", "num_stages"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"PredictorConfig.{name} must be positive, got {getattr(self, name)}")
        if self.num_blocks < 0:
            raise ValueError(f"PredictorConfig.num_blocks must be >= 0, got {self.num_blocks}")
        if self.fourier_dim % 2:
            raise ValueError(f"PredictorConfig.fourier_dim must be even, got {self.fourier_dim}")
        if self.activation not in ACTIVATIONS:
            raise ValueError(
                f"PredictorConfig.activation must be one of {sorted(ACTIVATIONS)}, got {self.activation!r}"
            )
        if not 0 < self.sigma_min < self.confidence_sigma <= self.sigma_max:
            raise ValueError("PredictorConfig: need 0 < sigma_min < confidence_sigma <= sigma_max")
        if self.sigma_data <= 0:
            raise ValueError("PredictorConfig.sigma_data must be positive")

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "PredictorConfig":
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise ValueError(f"PredictorConfig: unknown fields {unknown}")
        return cls(**d)

    # Scalar coefficients (float64 Python arithmetic, as in the C++ engine).
    def c_skip(self, sigma: float) -> float:
        d = sigma - self.sigma_min
        return self.sigma_data**2 / (d * d + self.sigma_data**2)

    def c_out(self, sigma: float) -> float:
        return (sigma - self.sigma_min) * self.sigma_data / math.sqrt(sigma**2 + self.sigma_data**2)

    def c_in(self, sigma: float) -> float:
        return 1.0 / math.sqrt(sigma**2 + self.sigma_data**2)


def _coefficients(config: PredictorConfig, sigma: torch.Tensor) -> tuple[torch.Tensor, ...]:
    """c_skip, c_out, c_in of per-sample noise levels (B,), in float64, rounded to float32."""
    s = sigma.double()
    d = s - config.sigma_min
    sd2 = config.sigma_data**2
    c_skip = sd2 / (d * d + sd2)
    c_out = d * config.sigma_data / torch.sqrt(s * s + sd2)
    c_in = 1.0 / torch.sqrt(s * s + sd2)
    return c_skip.float(), c_out.float(), c_in.float()


def sinusoidal_embedding(t: torch.Tensor, dim: int, max_freq: float) -> torch.Tensor:
    """[cos(t f_i), sin(t f_i)] with f_i = max_freq^(i / (dim/2 - 1)), in float64 -> float32."""
    half = dim // 2
    i = torch.arange(half, dtype=torch.float64, device=t.device)
    freqs = max_freq ** (i / (half - 1)) if half > 1 else torch.ones(1, dtype=torch.float64, device=t.device)
    args = t.double()[:, None] * freqs[None, :]
    return torch.cat([torch.cos(args), torch.sin(args)], dim=-1).float()


class ResidualFiLMBlock(nn.Module):
    """h + linear(act(LN(h) (1 + scale) + shift)), (scale, shift) = film(cond)."""

    def __init__(self, config: PredictorConfig):
        super().__init__()
        self.eps = config.layer_norm_eps
        self.film = nn.Linear(config.embed_dim, 2 * config.hidden_dim)
        self.linear = nn.Linear(config.hidden_dim, config.hidden_dim)
        self.act = ACTIVATIONS[config.activation]()

    def forward(self, h: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        # h: (B, N, H), cond: (B, E) shared by the N candidates of an observation.
        scale, shift = self.film(cond).chunk(2, dim=-1)
        y = F.layer_norm(h, (h.shape[-1],), eps=self.eps)
        y = self.act(y * (1 + scale)[:, None, :] + shift[:, None, :])
        return h + self.linear(y)


def _mlp(sizes: list[int], activation: str) -> nn.Sequential:
    layers: list[nn.Module] = []
    for i in range(len(sizes) - 1):
        if i:
            layers.append(ACTIVATIONS[activation]())
        layers.append(nn.Linear(sizes[i], sizes[i + 1]))
    return nn.Sequential(*layers)


class KeyposeConsistencyModel(nn.Module):
    """f(x, sigma | o) and the stage head. Inputs are normalised (observation and keypose)."""

    def __init__(self, config: PredictorConfig):
        super().__init__()
        self.config = config
        c = config
        self.obs_encoder = _mlp([c.obs_dim, c.embed_dim, c.embed_dim], c.activation)
        self.noise_mlp = _mlp([c.fourier_dim, c.embed_dim, c.embed_dim], c.activation)
        self.stage_head = _mlp([c.embed_dim, c.embed_dim, c.num_stages], c.activation)
        self.in_proj = nn.Linear(c.keypose_dim, c.hidden_dim)
        self.blocks = nn.ModuleList([ResidualFiLMBlock(c) for _ in range(c.num_blocks)])
        self.out_proj = nn.Linear(c.hidden_dim, c.keypose_dim)
        self.act = ACTIVATIONS[c.activation]()

    def num_parameters(self) -> int:
        return sum(p.numel() for p in self.parameters())

    def encode(self, obs: torch.Tensor) -> torch.Tensor:
        """Observation embedding h_obs (B, E) of normalised observations (B, obs_dim)."""
        return self.obs_encoder(obs)

    def stage_logits(self, h_obs: torch.Tensor) -> torch.Tensor:
        return self.stage_head(h_obs)

    def noise_features(self, sigma: torch.Tensor) -> torch.Tensor:
        c = self.config
        c_noise = c.noise_embed_scale * torch.log(sigma.double())
        return self.noise_mlp(sinusoidal_embedding(c_noise, c.fourier_dim, c.fourier_max_freq))

    def consistency(self, x: torch.Tensor, sigma: torch.Tensor, h_obs: torch.Tensor) -> torch.Tensor:
        """f(x, sigma | o): x (B, N, D) or (B, D) noisy normalised keyposes, sigma (B,) per
        observation, h_obs (B, E). Returns the denoised keyposes, same shape as x."""
        squeeze = x.dim() == 2
        if squeeze:
            x = x[:, None, :]
        c_skip, c_out, c_in = _coefficients(self.config, sigma)
        cond = self.act(h_obs + self.noise_features(sigma))
        h = self.in_proj(c_in[:, None, None] * x)
        for block in self.blocks:
            h = block(h, cond)
        h = self.act(F.layer_norm(h, (h.shape[-1],), eps=self.config.layer_norm_eps))
        out = c_skip[:, None, None] * x + c_out[:, None, None] * self.out_proj(h)
        return out[:, 0] if squeeze else out

    def forward(self, x: torch.Tensor, sigma: torch.Tensor, obs: torch.Tensor) -> torch.Tensor:
        return self.consistency(x, sigma, self.encode(obs))

    @torch.no_grad()
    def sample(self, obs: torch.Tensor, z: torch.Tensor, eps: torch.Tensor) -> dict:
        """One-step sampling with confidences, from given noise (the reference of the C++
        engine's sample_with_noise). obs (B, obs_dim) normalised, z and eps (B, N, D).

        Returns normalised ``keyposes`` (B, N, D), ``confidence`` (B, N) and
        ``stage_logits`` (B, S)."""
        c = self.config
        b = obs.shape[0]
        h_obs = self.encode(obs)
        sigma_max = torch.full((b,), c.sigma_max, dtype=obs.dtype, device=obs.device)
        x_hat = self.consistency(z * c.sigma_max, sigma_max, h_obs)
        sigma_c = torch.full((b,), c.confidence_sigma, dtype=obs.dtype, device=obs.device)
        x_tilde = self.consistency(x_hat + c.confidence_sigma * eps, sigma_c, h_obs)
        confidence = -torch.linalg.vector_norm(x_tilde - x_hat, dim=-1)
        return {"keyposes": x_hat, "confidence": confidence, "stage_logits": self.stage_logits(h_obs)}
