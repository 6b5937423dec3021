"""Training windows of the diffusion policies, from a robomimic file and its label file.

Per step of every unflagged demo: the 23-D observation (the predictor's, see
:data:`keypose.layout.OBS_KEYS`), the 10-D absolute action and the labelled next keypose
(11-D). A window starting at step s holds the observations of steps s .. s + To - 1 and the
actions of steps s .. s + H - 1; starts run from -(To - 1) to T - H + (Ta - 1), and indices
outside the demo repeat its first or last step (diffusion_policy's ``SequenceSampler`` with
``pad_before = To - 1``, ``pad_after = Ta - 1``).

Normalisers (fit on the training demos, stored with the weights, shared by every robot):
observations by one of :data:`OBS_NORMS` (all stored as per-channel bounds, so the C++ engine
applies any of them); action positions min-max, the 6-D rotation
and the gripper left as they are (their range is already [-1, 1]; diffusion_policy's
normaliser for robomimic's absolute actions); keyposes with the label file's normaliser (the
predictor's output space, so its candidates condition the policy directly).

The 10-D action is ``actions_abs10`` when the dataset has it (the scripted demos), else it is
derived from a 7-D absolute ``actions`` ``[pos, axis-angle, gripper]`` (robomimic's ``*_abs``
datasets), as diffusion_policy does.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..datasets import open_dataset
from ..errors import DatasetError
from ..layout import ACTION_DIM, R6D
from ..nn import MinMax
from ..predictor.dataset import TrainingData, load_training_data
from .config import PolicyConfig

#: Action channels left unnormalised: the 6-D rotation and the gripper command.
ACTION_IDENTITY_CHANNELS = slice(R6D.start, ACTION_DIM)
#: Observation normalisers. ``minmax``: each channel min-max to [-1, 1] (the predictor's; a
#: channel that barely varies in the demos is amplified many times). ``floor``: the same with
#: each half range at least :data:`OBS_HALF_RANGE_FLOOR` about the channel's centre. ``global``:
#: diffusion_policy's for robomimic low-dim observations, one scale 1 / max|x| for every channel.
OBS_NORMS = ("minmax", "floor", "global")
#: Smallest half range of the ``floor`` normaliser (metres for positions, unit quaternion
#: components, finger joint metres alike): 5 cm, or about 6 degrees of quaternion tilt.
OBS_HALF_RANGE_FLOOR = 0.05


def axis_angle_to_r6d(axis_angle: np.ndarray) -> np.ndarray:
    """(N, 3) axis-angle vectors to (N, 6) ``[R[:, 0]; R[:, 1]]`` (Rodrigues' formula)."""
    v = np.asarray(axis_angle, np.float64)
    angle = np.linalg.norm(v, axis=1)
    safe = np.where(angle > 1e-12, angle, 1.0)
    k = v / safe[:, None]
    k[angle <= 1e-12] = 0.0
    kx, ky, kz = k[:, 0], k[:, 1], k[:, 2]
    c, s = np.cos(angle), np.sin(angle)
    t = 1.0 - c
    col0 = np.stack([c + kx * kx * t, kz * s + ky * kx * t, -ky * s + kz * kx * t], axis=1)
    col1 = np.stack([kx * ky * t - kz * s, c + ky * ky * t, kx * s + kz * ky * t], axis=1)
    return np.concatenate([col0, col1], axis=1)


def read_actions(ds, demo: str) -> np.ndarray:
    """The (T, 10) absolute actions of one demo of a dataset of :func:`keypose.datasets.open_dataset`
    (see the module docstring)."""
    if ds.has_key(demo, "actions_abs10"):
        return ds.read_key(demo, "actions_abs10", ACTION_DIM)
    if not ds.has_key(demo, "actions"):
        raise DatasetError(f"{ds.path}: {demo}: no 'actions_abs10' and no 'actions'")
    actions = ds.read_key(demo, "actions", None)
    if actions.shape[1] != 7:
        raise DatasetError(
            f"{ds.path}: {demo}: no 'actions_abs10', and 'actions' has shape "
            f"{actions.shape}; expected absolute (T, 7) [pos, axis-angle, gripper]"
        )
    return np.concatenate([actions[:, :3], axis_angle_to_r6d(actions[:, 3:6]), actions[:, 6:7]], axis=1)


def fit_action_norm(actions: np.ndarray, min_range: float) -> MinMax:
    """Min-max on the positions; identity ([-1, 1] bounds) on the rotation and gripper."""
    norm = MinMax.fit(actions, min_range)
    norm.low[ACTION_IDENTITY_CHANNELS] = -1.0
    norm.high[ACTION_IDENTITY_CHANNELS] = 1.0
    return norm


def fit_obs_norm(predictor_norm: MinMax, how: str) -> MinMax:
    """The policy's observation normaliser (see :data:`OBS_NORMS`) from the min-max bounds of
    the training observations."""
    low, high = predictor_norm.low.copy(), predictor_norm.high.copy()
    if how == "floor":
        centre = 0.5 * (low + high)
        low = np.minimum(low, centre - OBS_HALF_RANGE_FLOOR)
        high = np.maximum(high, centre + OBS_HALF_RANGE_FLOOR)
    elif how == "global":
        bound = float(np.max(np.maximum(np.abs(low), np.abs(high))))
        low, high = np.full_like(low, -bound), np.full_like(high, bound)
    elif how != "minmax":
        raise DatasetError(f"observation normaliser must be one of {OBS_NORMS}, got {how!r}")
    return MinMax(low, high, predictor_norm.min_range)


def window_indices(length: int, horizon: int, n_obs_steps: int, n_action_steps: int) -> np.ndarray:
    """(W, H) step indices of every window of a demo of `length` steps, clipped to the demo
    (the padding). Row w is the window starting at step w - (To - 1)."""
    starts = np.arange(-(n_obs_steps - 1), length - horizon + (n_action_steps - 1) + 1)
    if len(starts) == 0:  # a demo shorter than the padded horizon still gives one window
        starts = np.array([-(n_obs_steps - 1)])
    return np.clip(starts[:, None] + np.arange(horizon)[None, :], 0, length - 1)


@dataclass
class PolicyData:
    """Normalised per-step arrays of the demos of a split, and the window table over them.

    ``obs`` (N, 23), ``keypose`` (N, 11), ``action`` (N, 10): every step of the split's demos,
    concatenated and normalised (float32). ``windows`` (W, H): indices into those rows;
    ``demo_of_window`` (W,) the demo each window belongs to."""

    obs: np.ndarray
    keypose: np.ndarray
    action: np.ndarray
    windows: np.ndarray
    demo_of_window: np.ndarray
    demo_names: list[str]

    def __len__(self) -> int:
        return len(self.windows)

    def condition(self, rows: np.ndarray, config: PolicyConfig) -> np.ndarray:
        """(len(rows), To, C) condition tokens of the given windows."""
        steps = self.windows[rows][:, : config.n_obs_steps]
        if config.kind == "kp":
            return np.concatenate([self.obs[steps], self.keypose[steps]], axis=-1)
        return self.obs[steps]

    def actions(self, rows: np.ndarray) -> np.ndarray:
        """(len(rows), H, 10) normalised action chunks of the given windows."""
        return self.action[self.windows[rows]]


@dataclass
class PolicyDataset:
    """The demos of a label file prepared for policy training: the predictor's training data
    (observations, next keyposes, stages, split, observation normaliser) plus the actions."""

    base: TrainingData
    actions: dict[str, np.ndarray]  # demo -> (T, 10) raw
    action_norm: MinMax
    obs_norm: MinMax

    @property
    def keypose_norm(self) -> MinMax:
        return self.base.keypose_norm

    @property
    def train(self) -> list[str]:
        return self.base.train

    @property
    def valid(self) -> list[str]:
        return self.base.valid

    def normalisers(self) -> dict:
        """The three normalisers as the checkpoint and the weight file store them."""
        return {
            "observation": self.obs_norm.to_dict(),
            "action": self.action_norm.to_dict(),
            "keypose": self.keypose_norm.to_dict(),
        }

    def split(self, which: str, config: PolicyConfig) -> PolicyData:
        names = {"train": self.train, "valid": self.valid, "all": self.train + self.valid}[which]
        obs, kp, act, windows, owner = [], [], [], [], []
        offset = 0
        for i, name in enumerate(names):
            demo = self.base.demos[name]
            n = len(demo)
            obs.append(demo.obs)
            kp.append(demo.next_keypose)
            act.append(self.actions[name])
            w = window_indices(n, config.horizon, config.n_obs_steps, config.n_action_steps)
            windows.append(w + offset)
            owner.append(np.full(len(w), i, np.int64))
            offset += n
        if not names:
            empty = np.zeros((0, config.horizon), np.int64)
            return PolicyData(
                np.zeros((0, config.obs_dim), np.float32),
                np.zeros((0, config.keypose_dim), np.float32),
                np.zeros((0, config.action_dim), np.float32),
                empty,
                np.zeros(0, np.int64),
                [],
            )
        return PolicyData(
            self.obs_norm.normalise(np.concatenate(obs)).astype(np.float32),
            self.keypose_norm.normalise(np.concatenate(kp)).astype(np.float32),
            self.action_norm.normalise(np.concatenate(act)).astype(np.float32),
            np.concatenate(windows),
            np.concatenate(owner),
            list(names),
        )

    def summary(self) -> str:
        return self.base.summary()


def load_policy_dataset(
    labels: str | Path,
    dataset: str | Path | None = None,
    *,
    check_hash: bool = True,
    seed: int = 0,
    valid_fraction: float = 0.1,
    obs_norm: str = "minmax",
) -> PolicyDataset:
    """Observations, keyposes and split of :func:`keypose.predictor.load_training_data`, plus
    the 10-D actions and their normaliser fit on the training demos; ``obs_norm`` names the
    observation normaliser (:data:`OBS_NORMS`)."""
    if obs_norm not in OBS_NORMS:
        raise DatasetError(f"observation normaliser must be one of {OBS_NORMS}, got {obs_norm!r}")
    base = load_training_data(labels, dataset, check_hash=check_hash, seed=seed, valid_fraction=valid_fraction)
    actions = {}
    with open_dataset(base.dataset_path, base.column_map) as ds:
        for name, demo in base.demos.items():
            a = read_actions(ds, name)
            if len(a) != len(demo):
                raise DatasetError(f"{base.dataset_path}: {name}: {len(a)} actions for {len(demo)} observations")
            if not np.isfinite(a).all():
                raise DatasetError(
                    f"{base.dataset_path}: {name}: non-finite action at step "
                    f"{int(np.flatnonzero(~np.isfinite(a).all(axis=1))[0])}"
                )
            actions[name] = a
    action_norm = fit_action_norm(np.concatenate([actions[n] for n in base.train]), base.obs_norm.min_range)
    return PolicyDataset(base, actions, action_norm, fit_obs_norm(base.obs_norm, obs_norm))


class PolicyWindows:
    """A PyTorch map-style dataset of policy windows, for a user's own training loop::

        data = load_policy_dataset("square_labels.hdf5")
        windows = PolicyWindows(data, PolicyConfig(kind="kp"), split="train")
        loader = torch.utils.data.DataLoader(windows, batch_size=256, shuffle=True)
        for batch in loader:      # batch["cond"] (B, To, 34), batch["action"] (B, H, 10)
            ...

    Items are dicts of float32 tensors: ``cond`` (To, C), normalised condition tokens, and
    ``action`` (H, 10), the normalised action chunk (diffusion_policy's ``obs`` / ``action``)."""

    def __init__(self, data: PolicyDataset, config: PolicyConfig, split: str = "train"):
        self.config = config
        self.data = data.split(split, config)

    def __len__(self) -> int:
        return len(self.data)

    def __getitem__(self, index: int) -> dict:
        import torch

        if not -len(self) <= index < len(self):
            raise IndexError(f"window {index} out of range (0..{len(self) - 1})")
        rows = np.array([index % len(self)])
        return {
            "cond": torch.from_numpy(self.data.condition(rows, self.config)[0]),
            "action": torch.from_numpy(self.data.actions(rows)[0]),
        }
