"""Offline assessment of a trained policy on held-out demos (docs/policy.md, "Assessment").

Chunk errors: at every ``stride``-th step t of each held-out demo, the policy sees the
observation history of steps t - 1, t (the first step repeated at t = 0) and, for KP, the
labelled next keypose of those steps; the Ta executed actions of its chunk are compared with
the demonstrated actions of steps t .. t + Ta - 1 (clipped at the demo's end): position error
(cm), rotation error (degrees, the geodesic angle between the 6-D rotations orthonormalised)
and gripper error (absolute difference of the commands in [-1, 1]), per stage and overall.

Mode following (KP on Square, demos with an ``insertion_mode`` attribute): for held-out states
whose next keypose is one the insertion mode sets (within each mode the stage's keyposes lie
mostly within a mode threshold of the mode's medoid, and the medoids of different modes are
pairwise more than a threshold apart: 5 cm or 20 degrees of heading, the filter's), the
policy is conditioned in turn on the keypose of each mode (the training keypose of that stage
and mode nearest the mode's median position). With the normalised pose distance
D = |dp| / 5 cm + |d heading| / 20 degrees (heading: yaw of the grip site), a trial follows
when the chunk's last executed action is nearer the given keypose than the end effector was at
the start (D decreases). Trials starting within D < 0.5 are skipped. On Square the front
insertion differs from the others by 90 degrees of heading, left and right by 11 cm of
position. Also reported: how often, among one state's chunks, the one conditioned on mode m
ends nearest mode m's keypose (discrimination; chance is one in three), and a control: the
same states conditioned on their own labelled keypose, measured against every mode's keypose
(how often a chunk heads toward a mode it was not given).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import KeyposeError
from ..geometry import r6d_to_matrix, rotation_angle_deg
from ..layout import EEF_POS, EEF_QUAT, GRIPPER_COMMAND, POS, R6D
from ..progress import iterate
from .dataset import load_policy_dataset
from .engine import Policy

MODE_SKIP_DISTANCE = 0.5


def rotation_error_deg(r6d_a: np.ndarray, r6d_b: np.ndarray) -> np.ndarray:
    return rotation_angle_deg(r6d_to_matrix(r6d_a), r6d_to_matrix(r6d_b))


def obs_histories(obs: np.ndarray, steps: np.ndarray, n_obs_steps: int) -> np.ndarray:
    """(len(steps), To, D) histories ending at each step, the first step repeated before 0."""
    idx = np.clip(steps[:, None] + np.arange(-(n_obs_steps - 1), 1)[None, :], 0, len(obs) - 1)
    return obs[idx]


@dataclass
class PolicyAssessment:
    weights: str
    kind: str
    split: str
    sampler: str
    steps: int
    states: int
    overall: dict
    per_stage: dict
    mode_following: dict | None = None
    parity: dict | None = None
    plot_data: dict = field(default_factory=dict, repr=False)

    def table(self) -> str:
        o = self.overall
        lines = [
            f"{self.kind} policy {self.weights}: {self.states} {self.split} states, {self.sampler} {self.steps} steps",
            f"  overall: position {o['position_cm']:.2f} cm, rotation {o['rotation_deg']:.2f} deg, "
            f"gripper {o['gripper']:.3f} (mean over the executed chunk)",
            f"  {'stage':>5} {'states':>7} {'pos cm':>8} {'rot deg':>8} {'gripper':>8}",
        ]
        for stage, m in self.per_stage.items():
            lines.append(
                f"  {stage:>5} {m['states']:>7} {m['position_cm']:>8.2f} {m['rotation_deg']:>8.2f} {m['gripper']:>8.3f}"
            )
        if self.mode_following:
            f = self.mode_following
            lines.append(
                f"  mode following: {f['following']:.1%} of {f['trials']} trials head toward the given mode's "
                f"keypose ({f['states']} states, stages {f['stages']}); discrimination "
                f"{f['discrimination']:.1%}; control (own keypose, not the mode's) "
                f"{f['control_following']:.1%}"
            )
        if self.parity:
            p = self.parity
            lines.append(
                f"  C++ against PyTorch (given noise, {p['states']} states): DDIM {p['ddim_max_abs']:.1e}, "
                f"DDPM {p['ddpm_max_abs']:.1e} max abs difference of the chunk in world units"
            )
        return "\n".join(lines)

    def to_json(self) -> str:
        d = {k: v for k, v in self.__dict__.items() if k != "plot_data"}
        return json.dumps(d, indent=2, default=float)

    def plot(self, path: str | Path) -> Path:
        """Predicted executed chunks against the demonstrated actions of one demo."""
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        from ..plotting import save_figure

        p = self.plot_data
        fig, axes = plt.subplots(4, 1, figsize=(10, 8), sharex=True)
        labels = ("x (m)", "y (m)", "z (m)", "gripper")
        columns = (0, 1, 2, 9)
        for ax, label, c in zip(axes, labels, columns):
            ax.plot(
                np.arange(len(p["demo_actions"])), p["demo_actions"][:, c], color="0.3", lw=1.5, label="demonstrated"
            )
            for i, (t, chunk) in enumerate(zip(p["starts"], p["chunks"])):
                ax.plot(
                    t + np.arange(len(chunk)),
                    chunk[:, c],
                    color="tab:orange",
                    lw=1.2,
                    label="predicted chunks" if i == 0 else None,
                )
            ax.set_ylabel(label)
        axes[0].legend(loc="upper right", fontsize=8)
        axes[0].set_title(f"{self.kind.upper()} policy on {p['demo']}: executed chunks every {p['stride']} steps")
        axes[-1].set_xlabel("step (20 Hz)")
        fig.tight_layout()
        out = save_figure(fig, path)
        plt.close(fig)
        return out


def _chunk_errors(pred: np.ndarray, demo_actions: np.ndarray, starts: np.ndarray, ta: int):
    idx = np.clip(starts[:, None] + np.arange(ta)[None, :], 0, len(demo_actions) - 1)
    target = demo_actions[idx]
    pos = np.linalg.norm(pred[..., POS] - target[..., POS], axis=-1).mean(axis=1) * 100.0
    rot = rotation_error_deg(pred[..., R6D], target[..., R6D]).mean(axis=1)
    grip = np.abs(pred[..., GRIPPER_COMMAND] - target[..., GRIPPER_COMMAND]).mean(axis=1)
    return pos, rot, grip


def _pose_distance(p_a, yaw_a, p_b, yaw_b):
    """|dp| / distance threshold + |d heading| / angle threshold (the filter's mode scale); 1 or
    less in both terms means the same mode."""
    from .. import _core
    from ..geometry import wrap

    scale = _core.FILTER_DEFAULTS  # the filter's own thresholds (keypose::select::FilterOptions)
    dp = np.linalg.norm(np.asarray(p_a) - np.asarray(p_b), axis=-1)
    return (
        dp / scale["distance_threshold"]
        + np.abs(wrap(np.asarray(yaw_a) - np.asarray(yaw_b))) / scale["angle_threshold"]
    )


def _mode_keyposes(data, stage: int) -> dict[int, np.ndarray] | None:
    """Per insertion mode, the training keypose of `stage` nearest the mode's median position;
    None unless every two modes are more than a mode threshold apart (position or heading)."""
    from ..geometry import heading

    by_mode: dict[int, list[np.ndarray]] = {}
    for name in data.train:
        demo = data.base.demos[name]
        mode = demo.attrs.get("insertion_mode")
        if mode is None or stage >= len(demo.keyposes):
            continue
        by_mode.setdefault(int(mode), []).append(demo.keyposes[stage])
    if len(by_mode) < 2:
        return None
    chosen = {}
    for mode, kps in by_mode.items():
        kps = np.asarray(kps)
        median = np.median(kps[:, POS], axis=0)
        medoid = kps[np.argmin(np.linalg.norm(kps[:, POS] - median, axis=1))]
        yaw = heading(r6d_to_matrix(kps[:, R6D]))
        spread = _pose_distance(kps[:, POS], yaw, medoid[POS], heading(r6d_to_matrix(medoid[R6D])))
        if np.median(spread) > 1.0:  # the stage's keypose is not set by the mode (e.g. the grasp)
            return None
        chosen[mode] = medoid
    modes = sorted(chosen)
    apart = all(
        _pose_distance(
            chosen[i][POS],
            heading(r6d_to_matrix(chosen[i][R6D])),
            chosen[j][POS],
            heading(r6d_to_matrix(chosen[j][R6D])),
        )
        > 1.0
        for i in modes
        for j in modes
        if i < j
    )
    return chosen if apart else None


def _mode_following(
    policy: Policy, data, names: list[str], max_states: int, seed: int, sampler: str, steps: int
) -> dict | None:
    from ..geometry import heading, r6d_hand_to_site

    to = policy.n_obs_steps
    stage_modes, candidates = {}, []
    for name in names:
        demo = data.base.demos[name]
        for t in range(len(demo)):
            s = int(demo.stage[t])
            if s not in stage_modes:
                stage_modes[s] = _mode_keyposes(data, s)
            if stage_modes[s] is not None:
                candidates.append((name, t, s))
    if not candidates:
        return None
    rng = np.random.default_rng(seed)
    pick = rng.choice(len(candidates), min(max_states, len(candidates)), replace=False)
    states = [candidates[i] for i in sorted(pick)]
    histories, keyposes, owners, own = [], [], [], []
    for k, (name, t, s) in enumerate(states):
        demo = data.base.demos[name]
        hist = obs_histories(demo.obs, np.array([t]), to)[0]
        for mode, kp in sorted(stage_modes[s].items()):
            histories.append(hist)
            keyposes.append(kp)
            owners.append(k)
            own.append(demo.next_keypose[t])
    histories, keyposes, owners, own = (np.asarray(a) for a in (histories, keyposes, owners, own))
    chunks = policy.act(histories, keyposes, seed=seed, sampler=sampler, steps=steps)
    # The control: the same states conditioned on their own labelled keypose, measured against
    # every mode's keypose: how often a chunk that was not told the mode heads toward it anyway.
    control = policy.act(histories, own, seed=seed, sampler=sampler, steps=steps)
    # Headings in the grip-site frame, the frame of the actions: the keypose and the current
    # hand orientation converted once (keypose.geometry).
    from ..geometry import quat_to_r6d

    target = heading(r6d_to_matrix(r6d_hand_to_site(keyposes[:, R6D])))
    start = heading(r6d_to_matrix(r6d_hand_to_site(quat_to_r6d(histories[:, -1, EEF_QUAT]))))
    end = heading(r6d_to_matrix(chunks[:, -1, R6D]))
    d0 = _pose_distance(histories[:, -1, EEF_POS], start, keyposes[:, POS], target)
    d1 = _pose_distance(chunks[:, -1, POS], end, keyposes[:, POS], target)
    valid = d0 > MODE_SKIP_DISTANCE
    follows = d1 < d0
    d_control = _pose_distance(
        control[:, -1, POS], heading(r6d_to_matrix(control[:, -1, R6D])), keyposes[:, POS], target
    )
    control_follows = d_control < d0
    # Discrimination: among the chunks of one state, the one conditioned on mode m ends nearest
    # the mode-m keypose.
    wins = 0
    for i in range(len(owners)):
        rows = np.flatnonzero(owners == owners[i])
        dist = _pose_distance(chunks[rows, -1, :3], end[rows], keyposes[i, :3], target[i])
        wins += int(rows[np.argmin(dist)] == i)
    return {
        "trials": int(valid.sum()),
        "following": float(follows[valid].mean()) if valid.any() else float("nan"),
        "states": len(states),
        "stages": sorted(s for s, m in stage_modes.items() if m is not None),
        "discrimination": wins / len(owners),
        "control_following": float(control_follows[valid].mean()) if valid.any() else float("nan"),
        "criterion": f"pose distance |dp| / 5 cm + |d heading| / 20 deg to the given keypose smaller at "
        f"the chunk's last executed action than at the start; trials starting below "
        f"{MODE_SKIP_DISTANCE} skipped",
    }


def _parity(policy: Policy, weights, data, names: list[str], seed: int, states: int = 8) -> dict:
    """Largest difference between the C++ chunk and diffusers' in PyTorch, given the same noise."""
    import torch

    from .engine import TorchPolicy, diffusers_step_noise

    ref = TorchPolicy(weights)
    to, h, da = policy.n_obs_steps, policy.horizon, ref.config.action_dim
    demo = data.base.demos[names[0]]
    t = np.linspace(0, len(demo) - 1, states).astype(int)
    obs = obs_histories(demo.obs, t, to)
    kp = obs_histories(demo.next_keypose, t, to) if policy.kind == "kp" else None
    noise = np.random.default_rng(seed).standard_normal((states, h, da)).astype(np.float32)
    out = {"states": states}
    for sampler, steps in (("ddim", 10), ("ddpm", ref.config.num_train_timesteps)):
        expected = ref.sample_with_noise(obs, kp, noise, sampler, steps, generator=torch.Generator().manual_seed(seed))
        step_noise = diffusers_step_noise(seed, steps, noise.shape) if sampler == "ddpm" else None
        got = policy.sample_with_noise(obs, kp, noise, step_noise, sampler, steps)
        out[f"{sampler}_max_abs"] = float(np.abs(got - expected).max())
    return out


def assess_policy(
    weights: str | Path,
    labels: str | Path,
    dataset: str | Path | None = None,
    *,
    split: str = "valid",
    stride: int = 8,
    sampler: str = "ddim",
    steps: int = 10,
    seed: int = 0,
    mode_states: int = 200,
    check_hash: bool = True,
    progress: bool = True,
) -> PolicyAssessment:
    """Chunk errors per stage on the held-out demos named in the weight file, and for KP the
    mode-following check (see the module docstring)."""
    if stride < 1:
        raise KeyposeError(f"stride must be >= 1, got {stride}")
    policy = Policy(weights)
    training = policy.header.get("training", {})
    data = load_policy_dataset(
        labels, dataset, check_hash=check_hash, seed=training.get("train_config", {}).get("seed", 0)
    )
    names = training.get(f"{split}_demos") or (data.valid if split == "valid" else data.train)
    missing = [n for n in names if n not in data.base.demos]
    if missing:
        raise KeyposeError(
            f"{labels}: the weight file's {split} demos {missing[:3]} are not usable demos of this label file"
        )
    if not names:
        raise KeyposeError(f"no {split} demos to assess")
    to, ta = policy.n_obs_steps, policy.n_action_steps
    per_stage: dict[int, list] = {}
    all_errors = []
    plot_data = {}
    for name in iterate(names, enabled=progress, desc="assess policy", unit="demo"):
        demo = data.base.demos[name]
        actions = data.actions[name]
        starts = np.arange(0, len(demo), stride)
        hist = obs_histories(demo.obs, starts, to)
        kp = obs_histories(demo.next_keypose, starts, to) if policy.kind == "kp" else None
        pred = policy.act(hist, kp, seed=seed, sampler=sampler, steps=steps)
        pos, rot, grip = _chunk_errors(pred, actions, starts, ta)
        for s, p, r, g in zip(demo.stage[starts], pos, rot, grip):
            per_stage.setdefault(int(s), []).append((p, r, g))
            all_errors.append((p, r, g))
        if not plot_data:
            plot_data = {"demo": name, "demo_actions": actions, "starts": starts, "chunks": pred, "stride": stride}
    errors = np.asarray(all_errors)

    def summary(e: np.ndarray) -> dict:
        return {
            "states": int(len(e)),
            "position_cm": float(e[:, 0].mean()),
            "rotation_deg": float(e[:, 1].mean()),
            "gripper": float(e[:, 2].mean()),
            "position_cm_p90": float(np.percentile(e[:, 0], 90)),
        }

    parity = _parity(policy, weights, data, list(names), seed)
    modes = None
    if policy.kind == "kp" and mode_states > 0:
        modes = _mode_following(policy, data, list(names), mode_states, seed, sampler, steps)
    return PolicyAssessment(
        str(weights),
        policy.kind,
        split,
        sampler,
        steps,
        len(errors),
        summary(errors),
        {s: summary(np.asarray(v)) for s, v in sorted(per_stage.items())},
        modes,
        parity,
        plot_data,
    )
