"""The diffusion policy's denoiser in PyTorch: the transformer of Chi et al. (2023)
(diffusion_policy's ``TransformerForDiffusion`` with ``time_as_cond``, ``obs_as_cond``,
``causal_attn`` and ``n_cond_layers = 0``), written anew with the same structure and state-dict
names, so the C++ engine (``keypose._core.DiffusionPolicy``) reads its weights.

Shapes (B batch, H horizon, To observation steps, E = n_emb, C = cond_dim)::

    tokens  = input_emb(a_t) + pos_emb                  (B, H, E)   a_t: noisy normalised actions
    memory  = encoder([time_emb(t); cond_obs_emb(c)] + cond_pos_emb)   (B, 1 + To, E)
              encoder = Linear(E, 4E) - Mish - Linear(4E, E), row by row
    decoder = n_layer pre-norm layers (nn.TransformerDecoderLayer, GELU, FFN 4E):
              x += SelfAttn(LN1(x)), causal: action token i sees tokens j <= i
              x += CrossAttn(LN2(x), memory): token i sees memory rows s <= i + 1
                   (row 0 is the diffusion time, row s >= 1 observation step s - 1)
              x += FFN(LN3(x))
    eps     = head(ln_f(x))                              (B, H, Da)

The condition c of DP is the normalised observation history (B, To, 23); of KP it is
[o_t; k_t] (B, To, 34), the normalised observation and keypose of each step.
The time embedding is diffusion_policy's ``SinusoidalPosEmb`` ([sin, cos] of t 10000^(-i/(E/2-1))),
computed here in float64 and rounded once, as the C++ engine does.
"""

from __future__ import annotations

import math

import torch
from torch import nn

from .config import PolicyConfig


def time_embedding(t: torch.Tensor, dim: int) -> torch.Tensor:
    """[sin(t f_i), cos(t f_i)], f_i = 10000^(-i / (dim/2 - 1)): float64 arithmetic, float32 result."""
    half = dim // 2
    scale = math.log(10000.0) / (half - 1)
    freqs = torch.exp(torch.arange(half, dtype=torch.float64, device=t.device) * -scale)
    args = t.double()[:, None] * freqs[None, :]
    return torch.cat([torch.sin(args), torch.cos(args)], dim=-1).float()


def attention_masks(horizon: int, n_obs_steps: int) -> tuple[torch.Tensor, torch.Tensor]:
    """The additive masks (0 visible, -inf hidden) of the causal self-attention (H, H) and of
    the cross-attention (H, 1 + To)."""
    t = torch.arange(horizon)[:, None]
    self_visible = torch.arange(horizon)[None, :] <= t
    memory_visible = torch.arange(1 + n_obs_steps)[None, :] <= t + 1

    def additive(visible: torch.Tensor) -> torch.Tensor:
        return torch.zeros(visible.shape).masked_fill(~visible, float("-inf"))

    return additive(self_visible), additive(memory_visible)


class DiffusionTransformer(nn.Module):
    """eps_theta(a_t, t | c): the noise predicted for a noisy normalised action chunk."""

    def __init__(self, config: PolicyConfig):
        super().__init__()
        self.config = config
        c = config
        e = c.n_emb
        self.input_emb = nn.Linear(c.action_dim, e)
        self.pos_emb = nn.Parameter(torch.zeros(1, c.horizon, e))
        self.cond_obs_emb = nn.Linear(c.cond_dim, e)
        self.cond_pos_emb = nn.Parameter(torch.zeros(1, 1 + c.n_obs_steps, e))
        self.drop = nn.Dropout(c.p_drop_emb)
        self.encoder = nn.Sequential(nn.Linear(e, 4 * e), nn.Mish(), nn.Linear(4 * e, e))
        layer = nn.TransformerDecoderLayer(
            d_model=e,
            nhead=c.n_head,
            dim_feedforward=4 * e,
            dropout=c.p_drop_attn,
            activation="gelu",
            batch_first=True,
            norm_first=True,
        )
        self.decoder = nn.TransformerDecoder(layer, num_layers=c.n_layer)
        self.ln_f = nn.LayerNorm(e)
        self.head = nn.Linear(e, c.action_dim)
        mask, memory_mask = attention_masks(c.horizon, c.n_obs_steps)
        self.register_buffer("mask", mask, persistent=False)
        self.register_buffer("memory_mask", memory_mask, persistent=False)
        self.apply(self._init_weights)
        nn.init.normal_(self.pos_emb, std=0.02)
        nn.init.normal_(self.cond_pos_emb, std=0.02)

    @staticmethod
    def _init_weights(module: nn.Module) -> None:
        # diffusion_policy's initialisation: N(0, 0.02) weights, zero biases, unit layer norms.
        if isinstance(module, nn.Linear):
            nn.init.normal_(module.weight, std=0.02)
            if module.bias is not None:
                nn.init.zeros_(module.bias)
        elif isinstance(module, nn.MultiheadAttention):
            nn.init.normal_(module.in_proj_weight, std=0.02)
            nn.init.zeros_(module.in_proj_bias)
        elif isinstance(module, nn.LayerNorm):
            nn.init.ones_(module.weight)
            nn.init.zeros_(module.bias)

    def num_parameters(self) -> int:
        return sum(p.numel() for p in self.parameters())

    def optim_groups(self, weight_decay: float) -> list[dict]:
        """diffusion_policy's split: weight decay on the weight matrices of linear and
        attention layers; none on biases, layer norms and positional embeddings."""
        decay, no_decay = [], []
        for name, p in self.named_parameters():
            (decay if p.ndim == 2 and not name.endswith("pos_emb") else no_decay).append(p)
        return [{"params": decay, "weight_decay": weight_decay}, {"params": no_decay, "weight_decay": 0.0}]

    def memory(self, timestep: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        """The cross-attention memory (B, 1 + To, E) of timesteps (B,) and conditions (B, To, C)."""
        time = time_embedding(timestep, self.config.n_emb)[:, None, :]
        x = torch.cat([time, self.cond_obs_emb(cond)], dim=1) + self.cond_pos_emb
        return self.encoder(self.drop(x))

    def forward(self, sample: torch.Tensor, timestep, cond: torch.Tensor) -> torch.Tensor:
        """sample (B, H, Da), timestep int, float or (B,), cond (B, To, C) -> eps (B, H, Da)."""
        b = sample.shape[0]
        timestep = torch.as_tensor(timestep, device=sample.device)
        if timestep.ndim == 0:
            timestep = timestep.expand(b)
        memory = self.memory(timestep, cond)
        x = self.drop(self.input_emb(sample) + self.pos_emb)
        x = self.decoder(tgt=x, memory=memory, tgt_mask=self.mask, memory_mask=self.memory_mask)
        return self.head(self.ln_f(x))
