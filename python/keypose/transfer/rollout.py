"""The closed loop of propose-filter-generate in robosuite (docs/transfer.md, "The loop").

Every ``n_action_steps`` (Ta = 8) control steps: **propose** (the predictor samples 24 keypose
candidates for the current observation), **filter** (KP+Reach: the candidates against the
target robot's map, :func:`keypose.transfer.filter_candidates`), **generate** (the policy's chunk
conditioned on the chosen keypose), then the Ta actions are executed. DP generates without a
keypose; KP takes the most confident candidate unfiltered; KP+Reach+Project replaces a
fallback (no candidate reachable) by the nearest reachable tilt, turn or shift of it in the map
(:func:`keypose.transfer.filter.project_to_reachable`). The observation is built exactly as
in the training data (:func:`keypose.sim.env.observe`, the 23-D layout of
:data:`keypose.predictor.OBS_KEYS`); the environment is the demos' (absolute world-frame OSC,
the Panda gripper on every arm). Success is the environment's own check.
"""
from __future__ import annotations

import time
from collections import deque
from dataclasses import asdict, dataclass, field

import numpy as np

from ..errors import KeyposeError
from ..geometry import r6d_to_matrix
from ..predictor.dataset import OBS_KEYS

METHODS = ("dp", "kp", "kp+reach", "kp+reach+project")
#: Tag mixed into evaluation seeds, so that no episode starts where a scripted demo did (the
#: demos' environment seeds come from SeedSequence([run seed, attempt])).
EVAL_SEED_TAG = 0x6B706576


def episode_seed(seed: int, episode: int) -> int:
    """The environment seed of evaluation episode `episode` of run `seed`: the same for every
    method and robot, disjoint from the scripted demos' seeds."""
    return int(np.random.SeedSequence([EVAL_SEED_TAG, int(seed), int(episode)]).generate_state(1)[0])


def obs_vector(obs: dict) -> np.ndarray:
    """The 23-D observation of the training data from an :func:`observe` dictionary."""
    return np.concatenate([np.asarray(obs[key], np.float64).reshape(-1)[:width] for key, width in OBS_KEYS])


def action_to_env(action10: np.ndarray) -> np.ndarray:
    """10-D absolute actions (..., 10) ``[pos, r6d, gripper]`` to robosuite's absolute OSC
    actions (..., 7) ``[pos, axis-angle, gripper]``; the 6-D rotation is orthonormalised first."""
    from scipy.spatial.transform import Rotation

    a = np.asarray(action10, np.float64)
    if a.shape[-1] != 10:
        raise ValueError(f"actions must have 10 columns, got shape {a.shape}")
    flat = a.reshape(-1, 10)
    rotvec = Rotation.from_matrix(r6d_to_matrix(flat[:, 3:9])).as_rotvec()
    return np.concatenate([flat[:, :3], rotvec, flat[:, 9:10]], axis=1).reshape(a.shape[:-1] + (7,))


@dataclass
class StageTimes:
    predictor: float = 0.0
    filter: float = 0.0
    policy: float = 0.0
    simulation: float = 0.0


@dataclass
class EpisodeResult:
    task: str
    robot: str
    method: str
    seed: int
    episode: int
    env_seed: int
    success: bool
    steps: int
    plans: int
    acceptance: float | None      # share of candidates the map called reachable (kp+reach)
    fallback_rate: float | None   # share of plans with no reachable candidate (kp+reach)
    projected: int | None = None  # fallbacks replaced by a reachable projection (kp+reach+project)
    seconds: StageTimes = field(default_factory=StageTimes)
    object_lift: float = 0.0      # highest rise of the object above its start (m)
    outcome: str = ""             # success, "not lifted" or "lifted, not placed" (OUTCOMES)

    def to_dict(self) -> dict:
        return asdict(self)


#: Episode outcomes, the failure modes of docs/transfer.md: the object never rose LIFTED_M
#: above its start (grasp missed or lost at once), or it did but the task was not completed.
OUTCOMES = ("success", "not lifted", "lifted, not placed")
LIFTED_M = 0.03
#: The object's world height in the observation: robosuite's object-state of Can and Square is
#: [object-to-eef position, quaternion, object position, quaternion] (checked on the demos: entry 9
#: rests on the table or bin floor and rises with the grasp).
OBJECT_Z = 9


def outcome_of(success: bool, object_lift: float) -> str:
    if success:
        return OUTCOMES[0]
    return OUTCOMES[1] if object_lift < LIFTED_M else OUTCOMES[2]


class Planner:
    """Chooses the keypose and generates the next Ta actions for one method."""

    def __init__(self, method: str, policy, predictor=None, reach_map=None, *, candidates: int = 24,
                 sampler: str = "ddim", steps: int = 10, gripper: str = "PandaGripper", filter_rule: str = "exact"):
        if method not in METHODS:
            raise KeyposeError(f"method must be one of {', '.join(METHODS)}, got {method!r}")
        if (method == "dp") != (policy.kind == "dp"):
            raise KeyposeError(f"method {method} needs a {'DP' if method == 'dp' else 'KP'} policy, "
                               f"got a {policy.kind.upper()} one")
        if method != "dp" and predictor is None:
            raise KeyposeError(f"method {method} needs the keypose predictor")
        if method.startswith("kp+reach") and reach_map is None:
            raise KeyposeError(f"method {method} needs the target robot's reachability map")
        self.method, self.policy, self.predictor, self.reach_map = method, policy, predictor, reach_map
        self.candidates, self.sampler, self.steps = candidates, sampler, steps
        self.gripper, self.filter_rule = gripper, filter_rule
        self.times = StageTimes()
        self.accepted, self.proposed, self.fallbacks, self.plans, self.projected = 0, 0, 0, 0, 0

    def plan(self, history: np.ndarray, seed: int) -> np.ndarray:
        """(Ta, 10) actions for an observation history (To, 23), oldest first."""
        from .filter import filter_candidates, project_to_reachable

        keypose = None
        if self.method != "dp":
            t0 = time.perf_counter()
            c = self.predictor.sample(history[-1], self.candidates, seed=seed)
            t1 = time.perf_counter()
            self.times.predictor += t1 - t0
            if self.method == "kp":
                keypose = c.most_confident()[0]
            else:
                result = filter_candidates(c.keyposes, c.confidence, self.reach_map, gripper=self.gripper,
                                           rule=self.filter_rule)
                keypose = result.keyposes(c.keyposes)[0]
                if self.method == "kp+reach+project" and result.fallback[0]:
                    keypose, found = project_to_reachable(keypose, self.reach_map, gripper=self.gripper,
                                                          rule=self.filter_rule)
                    self.projected += int(found)
                self.accepted += int(result.reachable.sum())
                self.proposed += result.reachable.size
                self.fallbacks += int(result.fallback[0])
                self.times.filter += time.perf_counter() - t1
        t2 = time.perf_counter()
        actions = self.policy.act(history, keypose, seed=seed, sampler=self.sampler, steps=self.steps)
        self.times.policy += time.perf_counter() - t2
        self.plans += 1
        return actions


def run_episode(env, planner: Planner, *, task: str, robot: str, seed: int, episode: int,
                max_steps: int = 400, on_step=None) -> EpisodeResult:
    """One evaluation episode: reset to the episode's seed, plan every Ta steps, stop at success
    or after `max_steps` control steps. `on_step(env, step)`, when given, is called after the
    reset (step 0) and after every control step (e.g. to render frames)."""
    from ..sim import env as simenv

    env_seed = episode_seed(seed, episode)
    planner.times = StageTimes()
    planner.accepted = planner.proposed = planner.fallbacks = planner.plans = planner.projected = 0
    t0 = time.perf_counter()
    obs = obs_vector(simenv.reset(env, env_seed))
    to = planner.policy.n_obs_steps
    history = deque([obs] * to, maxlen=to)
    planner.times.simulation += time.perf_counter() - t0
    start_z = top_z = obs[OBJECT_Z]
    success, step, queue = False, 0, []
    if on_step:
        on_step(env, 0)
    rng = np.random.default_rng([EVAL_SEED_TAG, seed, episode])
    while step < max_steps and not success:
        if not queue:
            queue = list(action_to_env(planner.plan(np.stack(history), int(rng.integers(1 << 62)))))
        t1 = time.perf_counter()
        env.step(queue.pop(0))
        history.append(obs_vector(simenv.observe(env)))
        top_z = max(top_z, history[-1][OBJECT_Z])
        success = simenv.check_success(env)
        planner.times.simulation += time.perf_counter() - t1
        step += 1
        if on_step:
            on_step(env, step)
    reach = planner.method.startswith("kp+reach")
    return EpisodeResult(task, robot, planner.method, int(seed), int(episode), env_seed, bool(success), step,
                         planner.plans,
                         planner.accepted / planner.proposed if reach and planner.proposed else None,
                         planner.fallbacks / planner.plans if reach and planner.plans else None,
                         planner.projected if planner.method == "kp+reach+project" else None, planner.times,
                         float(top_z - start_z), outcome_of(bool(success), float(top_z - start_z)))
