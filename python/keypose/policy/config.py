"""Architecture, noise schedule and presets of the diffusion policies (docs/policy.md).

One dataclass holds everything the network and its samplers need; it is stored in the
checkpoint and, as the ``architecture`` and ``scheduler`` sections, in the weight file the C++
engine reads. The presets are the only place the model sizes are written down.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields

from ..layout import ACTION_DIM, KEYPOSE_DIM, OBS_DIM

KINDS = ("dp", "kp")
#: Training arithmetic: fp32, or bf16 autocast (PolicyTrainConfig.precision).
PRECISIONS = ("fp32", "bf16")
BETA_SCHEDULES = ("squaredcos_cap_v2", "linear", "scaled_linear")


@dataclass
class PolicyConfig:
    kind: str = "kp"
    obs_dim: int = OBS_DIM
    keypose_dim: int = KEYPOSE_DIM
    action_dim: int = ACTION_DIM
    horizon: int = 10
    n_obs_steps: int = 2
    n_action_steps: int = 8
    n_layer: int = 8
    n_head: int = 4
    n_emb: int = 256
    p_drop_emb: float = 0.0
    p_drop_attn: float = 0.3
    # The DDPM noise schedule of diffusion_policy's low-dim transformer (diffusers' DDPMScheduler).
    num_train_timesteps: int = 100
    beta_start: float = 0.0001
    beta_end: float = 0.02
    beta_schedule: str = "squaredcos_cap_v2"
    clip_sample: bool = True
    clip_sample_range: float = 1.0

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ValueError(f"PolicyConfig.kind must be one of {KINDS}, got {self.kind!r}")
        for name in (
            "obs_dim",
            "action_dim",
            "horizon",
            "n_obs_steps",
            "n_action_steps",
            "n_layer",
            "n_head",
            "n_emb",
            "num_train_timesteps",
        ):
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or value < 1:
                raise ValueError(f"PolicyConfig.{name} must be a positive integer, got {value!r}")
        if self.kind == "kp" and self.keypose_dim < 1:
            raise ValueError("PolicyConfig.keypose_dim must be positive for a KP policy")
        if self.n_emb % self.n_head or (self.n_emb // 2) < 2:
            raise ValueError(
                f"PolicyConfig.n_emb ({self.n_emb}) must be a multiple of n_head ({self.n_head}) and at least 4"
            )
        if self.n_obs_steps - 1 + self.n_action_steps > self.horizon:
            raise ValueError(
                f"PolicyConfig: n_obs_steps - 1 + n_action_steps "
                f"({self.n_obs_steps - 1 + self.n_action_steps}) exceeds the horizon "
                f"({self.horizon})"
            )
        for name in ("p_drop_emb", "p_drop_attn"):
            if not 0.0 <= getattr(self, name) < 1.0:
                raise ValueError(f"PolicyConfig.{name} must be in [0, 1), got {getattr(self, name)}")
        if self.beta_schedule not in BETA_SCHEDULES:
            raise ValueError(f"PolicyConfig.beta_schedule must be one of {BETA_SCHEDULES}")
        if not self.clip_sample_range > 0:
            raise ValueError("PolicyConfig.clip_sample_range must be positive")

    @property
    def cond_dim(self) -> int:
        """Width of one condition token: the observation, plus the keypose for KP."""
        return self.obs_dim + (self.keypose_dim if self.kind == "kp" else 0)

    @property
    def action_start(self) -> int:
        """Index in the chunk of the first executed action (diffusion_policy: To - 1)."""
        return self.n_obs_steps - 1

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "PolicyConfig":
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise ValueError(f"PolicyConfig: unknown fields {unknown}")
        return cls(**d)

    def noise_scheduler(self, sampler: str = "ddpm"):
        """diffusers' DDPMScheduler (fixed_small variance, epsilon prediction, as
        diffusion_policy) or DDIMScheduler (eta = 0) with this schedule."""
        from diffusers import DDIMScheduler, DDPMScheduler

        common = dict(
            num_train_timesteps=self.num_train_timesteps,
            beta_start=self.beta_start,
            beta_end=self.beta_end,
            beta_schedule=self.beta_schedule,
            clip_sample=self.clip_sample,
            clip_sample_range=self.clip_sample_range,
            prediction_type="epsilon",
        )
        if sampler == "ddpm":
            return DDPMScheduler(variance_type="fixed_small", **common)
        if sampler == "ddim":
            return DDIMScheduler(set_alpha_to_one=True, steps_offset=0, **common)
        raise ValueError(f"sampler must be 'ddpm' or 'ddim', got {sampler!r}")


#: Model and training sizes. `paper`: diffusion_policy's low-dim transformer (8.97 M parameters
#: for KP). `cpu`: sized so that Can trains within an hour on 2 CPU cores (docs/policy.md).
PRESETS = {
    "paper": {
        "model": {"n_layer": 8, "n_head": 4, "n_emb": 256, "p_drop_attn": 0.3},
        "train": {"epochs": 3000, "lr": 1e-4, "warmup_steps": 1000, "checkpoint_every": 50},
    },
    "cpu": {
        "model": {"n_layer": 4, "n_head": 4, "n_emb": 96, "p_drop_attn": 0.1},
        "train": {"epochs": 50, "lr": 5e-4, "warmup_steps": 500, "checkpoint_every": 2},
    },
}
