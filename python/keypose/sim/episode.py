"""Run one scripted attempt and record it in robomimic's layout."""

from __future__ import annotations

import json
from dataclasses import dataclass, field

import numpy as np

from ..geometry import mat_to_quat, mat_to_rotvec, quat_to_r6d
from . import env as simenv
from .expert import EXPERTS, Abort, ExpertConfig
from .groundtruth import ground_truth
from .scene import Scene


@dataclass
class Episode:
    """One recorded attempt. Arrays have T rows (``next_obs`` is ``obs`` shifted by one)."""

    task: str
    seed: int
    attempt: int
    success: bool
    reason: str
    obs: dict = field(default_factory=dict)
    next_obs: dict = field(default_factory=dict)
    actions: np.ndarray | None = None
    actions_abs10: np.ndarray | None = None
    states: np.ndarray | None = None
    rewards: np.ndarray | None = None
    dones: np.ndarray | None = None
    model_file: str = ""
    events: dict = field(default_factory=dict)
    info: dict = field(default_factory=dict)
    phases: list = field(default_factory=list)

    @property
    def num_samples(self) -> int:
        return 0 if self.actions is None else len(self.actions)


def attempt_seeds(seed: int, attempt: int) -> tuple[int, np.random.Generator]:
    """The environment seed and the expert's generator of attempt ``attempt`` of run ``seed``."""
    sequence = np.random.SeedSequence([int(seed), int(attempt)])
    env_seq, expert_seq = sequence.spawn(2)
    return int(env_seq.generate_state(1)[0]), np.random.default_rng(expert_seq)


class Recorder:
    """Holds one environment and records attempts with it (one per worker process)."""

    def __init__(
        self, task: str, robot: str = "Panda", gripper: str | None = "PandaGripper", config: ExpertConfig | None = None
    ):
        self.task = simenv.task_spec(task).name
        self.config = config or ExpertConfig()
        self.env = simenv.make_env(self.task, robot=robot, gripper=gripper)
        self.scene = None
        self._model_file = None

    def record(self, seed: int, attempt: int) -> Episode:
        env_seed, rng = attempt_seeds(seed, attempt)
        env = self.env
        simenv.reset(env, env_seed)
        if self.scene is None:
            self.scene = Scene(env, self.task)
            self._model_file = env.sim.model.get_xml()
        scene = self.scene
        expert = EXPERTS[self.task](scene, rng, self.config)
        obs_rows, states, actions, rewards, grips = [], [], [], [], []
        facts = {"held": [], "support": [], "goal": [], "peg": []}
        phases: list[list] = []
        reason = ""
        solved = 0  # consecutive solved steps during the retreat
        try:
            for command in expert.script():
                if len(actions) >= self.config.max_steps:
                    raise Abort(f"longer than {self.config.max_steps} steps")
                obs_rows.append(simenv.observe(env))
                states.append(simenv.get_state(env))
                for key, value in scene.contacts().items():
                    facts[key].append(value)
                action = np.concatenate([command.pos, mat_to_rotvec(command.rot), [command.grip]])
                actions.append((action, quat_to_r6d(mat_to_quat(command.rot))))
                grips.append(command.grip)
                if not phases or phases[-1][0] != command.phase:
                    phases.append([command.phase, len(actions) - 1, len(actions)])
                phases[-1][2] = len(actions)
                _, reward, _, _ = env.step(action)
                rewards.append(float(reward))
                if command.phase == "retreat":
                    solved = solved + 1 if simenv.check_success(env) else 0
                    if solved >= expert.stop_after_success:
                        break
        except Abort as abort:
            reason = str(abort)
        except (ValueError, FloatingPointError, RuntimeError) as error:
            # A simulation that blew up counts as a failed attempt, named, not a crashed run.
            reason = f"simulation error: {type(error).__name__}: {error}"
        final_obs = simenv.observe(env)
        success = not reason and simenv.check_success(env)
        if not reason and not success:
            reason = "the task was not solved at the end of the script"
        episode = Episode(
            task=self.task,
            seed=int(seed),
            attempt=int(attempt),
            success=bool(success),
            reason=reason,
            info=dict(expert.info),
            phases=phases,
        )
        if not success or not actions:
            return episode
        n = len(actions)
        episode.obs = {key: np.stack([row[key] for row in obs_rows]) for key in simenv.DATASET_OBS_KEYS}
        episode.next_obs = {
            key: np.concatenate([episode.obs[key][1:], final_obs[key][None]]) for key in simenv.DATASET_OBS_KEYS
        }
        episode.actions = np.stack([a for a, _ in actions])
        episode.actions_abs10 = np.concatenate(
            [episode.actions[:, :3], np.stack([r for _, r in actions]), episode.actions[:, 6:7]], axis=1
        )
        episode.states = np.stack(states)
        episode.rewards = np.asarray(rewards, dtype=np.float64)
        episode.dones = np.zeros(n, dtype=np.int64)
        episode.dones[-1] = 1
        episode.model_file = self._model_file
        episode.events = ground_truth(
            self.task, np.asarray(grips), *(np.asarray(facts[k]) for k in ("held", "support", "goal", "peg"))
        )
        return episode

    @property
    def env_args(self) -> dict:
        return self.env.keypose_env_args

    def close(self) -> None:
        try:
            self.env.close()
        except Exception:  # closing a renderer-less env can only fail harmlessly
            pass


def phases_json(phases: list) -> str:
    return json.dumps([[name, int(start), int(end)] for name, start, end in phases])
