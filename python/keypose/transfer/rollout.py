"""The closed loop of propose-filter-generate in robosuite (docs/transfer.md, "The loop").

Every ``n_action_steps`` (Ta = 8) control steps: **propose** (the predictor samples 24 keypose
candidates for the current observation), **filter** (KP+Reach: the candidates against the
target robot's map, :func:`keypose.transfer.filter_candidates`), **generate** (the policy's chunk
conditioned on the chosen keypose), then the Ta actions are executed. DP generates without a
keypose; KP takes the most confident candidate unfiltered; KP+Reach+Project replaces a
fallback (no candidate reachable) by the nearest reachable tilt, turn or shift of it in the map
(:func:`keypose.transfer.filter.project_to_reachable`). The observation is built exactly as
in the training data (:func:`keypose.sim.env.observe`, the 23-D layout of
:data:`keypose.layout.OBS_KEYS`); the environment is the demos' (absolute world-frame OSC,
the Panda gripper on every arm). Success is the environment's own check.
"""

from __future__ import annotations

import time
from collections import deque
from dataclasses import asdict, dataclass, field

import numpy as np

from ..errors import KeyposeError
from ..geometry import r6d_to_matrix
from ..layout import EEF_QUAT, GRIPPER_QPOS, OBJECT_Z, OBS_KEYS, R6D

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


def quaternion_reference(policy) -> np.ndarray:
    """The middle of the training data's hand quaternions (the policy's observation
    normaliser): the side of q ~ -q the networks were trained on."""
    norm = policy.obs_norm
    mid = (norm.low + norm.high)[EEF_QUAT] / 2
    return mid / max(np.linalg.norm(mid), 1e-12)


def canonical_quaternion(obs: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """`obs` with its hand quaternion on the reference's side: q and -q are one rotation, but
    another arm's hand body can report the other sign (UR5e and Kinova3 start at x = -1 where
    the Panda's demos have x = +1), which the normalised input would put hundreds of ranges
    outside the training data."""
    if float(np.dot(obs[EEF_QUAT], reference)) >= 0.0:
        return obs
    out = obs.copy()
    out[EEF_QUAT] = -out[EEF_QUAT]
    return out


#: Homing: the target arm's grip site is first driven to the pose the Panda starts the same
#: episode in (all demonstrations start there), within these tolerances or steps.
HOME_POSITION_TOLERANCE = 0.005  # m
HOME_ANGLE_TOLERANCE = np.radians(3.0)
HOME_MAX_STEPS = 60


#: The arm the demonstrations were recorded with: every other arm starts from its state.
DEMO_ROBOT = "Panda"


def demo_robot_env(task: str, robot: str, gripper: str):
    """The demonstration arm's environment that `robot`'s episodes start from
    (:func:`run_episode`), or None for the demonstration arm itself."""
    from ..sim import env as simenv

    return None if robot == DEMO_ROBOT else simenv.make_env(task, DEMO_ROBOT, gripper)


def home_pose(home_env, env_seed: int) -> tuple[np.ndarray, np.ndarray]:
    """The grip site's pose (position, xyzw quaternion) after the reset of episode `env_seed`
    in `home_env` (the Panda's environment of the task)."""
    from ..sim import env as simenv

    obs = simenv.reset(home_env, env_seed)
    return np.asarray(obs["robot0_eef_pos"], np.float64), np.asarray(obs["robot0_eef_quat_site"], np.float64)


def copy_objects(source_env, target_env) -> None:
    """Puts every free body of `target_env` (the task's objects) where the body of the same
    name is in `source_env`, at rest. robosuite draws an arm's initial joint noise and the
    objects' placement from one generator, so a 6-joint arm (UR5e) gets other placements than
    the 7-joint Panda from the same seed."""
    source, target = source_env.sim, target_env.sim
    for j in range(target.model.njnt):
        if target.model.jnt_type[j] != 0:  # mjJNT_FREE
            continue
        s = source.model.joint_name2id(target.model.joint_id2name(j))
        qt, qs = target.model.jnt_qposadr[j], source.model.jnt_qposadr[s]
        target.data.qpos[qt : qt + 7] = source.data.qpos[qs : qs + 7]
        dof = target.model.jnt_dofadr[j]
        target.data.qvel[dof : dof + 6] = 0.0
    target.forward()


def drive_home(env, position: np.ndarray, quat_site: np.ndarray) -> int:
    """Absolute OSC steps (gripper open) toward a grip-site pose until it is within the homing
    tolerances; returns the steps taken (HOME_MAX_STEPS at most)."""
    from scipy.spatial.transform import Rotation

    from ..sim import env as simenv

    target = Rotation.from_quat(quat_site)
    action = np.concatenate([position, target.as_rotvec(), [-1.0]])
    for step in range(HOME_MAX_STEPS):
        obs = simenv.observe(env)
        offset = np.linalg.norm(np.asarray(obs["robot0_eef_pos"]) - position)
        angle = (Rotation.from_quat(obs["robot0_eef_quat_site"]) * target.inv()).magnitude()
        if offset <= HOME_POSITION_TOLERANCE and angle <= HOME_ANGLE_TOLERANCE:
            return step
        env.step(action)
    return HOME_MAX_STEPS


def action_to_env(action10: np.ndarray) -> np.ndarray:
    """10-D absolute actions (..., 10) ``[pos, r6d, gripper]`` to robosuite's absolute OSC
    actions (..., 7) ``[pos, axis-angle, gripper]``; the 6-D rotation is orthonormalised first."""
    from scipy.spatial.transform import Rotation

    a = np.asarray(action10, np.float64)
    if a.shape[-1] != 10:
        raise ValueError(f"actions must have 10 columns, got shape {a.shape}")
    flat = a.reshape(-1, 10)
    rotvec = Rotation.from_matrix(r6d_to_matrix(flat[:, R6D])).as_rotvec()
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
    acceptance: float | None  # share of candidates the map called reachable (kp+reach)
    fallback_rate: float | None  # share of plans with no reachable candidate (kp+reach)
    projected: int | None = None  # fallbacks replaced by a reachable projection (kp+reach+project)
    seconds: StageTimes = field(default_factory=StageTimes)
    object_lift: float = 0.0  # highest rise of the object above its start (m)
    outcome: str = ""  # success, "not lifted" or "lifted, not placed" (OUTCOMES)
    homing_steps: int = 0  # steps that brought the grip site to the Panda's start pose
    grasp: dict = field(default_factory=dict)  # where the fingers first closed (GraspProbe.facts)

    def to_dict(self) -> dict:
        return asdict(self)


#: Episode outcomes, the failure modes of docs/transfer.md: the object never rose LIFTED_M
#: above its start (grasp missed or lost at once), or it did but the task was not completed.
OUTCOMES = ("success", "not lifted", "lifted, not placed")
LIFTED_M = 0.03
#: The fingers count as closed once their opening is this much (m) below the widest it has been
#: in the episode (robosuite resets the Panda's fingers half closed, 4.2 cm, and they open to 8 cm;
#: holding the can they stay 5 cm apart, on the nut's handle 3 cm).
CLOSED_BY = 0.01
#: The rule's name in every episode's grasp record (logs written before it say nothing: they
#: counted from the opening at the reset instead of the widest).
CLOSED_RULE = "1 cm below the widest opening so far"


def outcome_of(success: bool, object_lift: float) -> str:
    if success:
        return OUTCOMES[0]
    return OUTCOMES[1] if object_lift < LIFTED_M else OUTCOMES[2]


class GraspProbe:
    """What an episode's failure class rests on: where the fingers first closed (the first step
    at which their opening is CLOSED_BY less than the widest so far), as the distance from the grip
    site to the grasp point (the can's centre, or the middle of the nut's handle) and, on
    Square, the angle between the closing axis and the handle's cross axis (folded to [0, 90]
    degrees); the step of the first lift by LIFTED_M; and the largest absolute normalised
    observation the policy saw (well above 1: outside its training data)."""

    def __init__(self, env, task: str, obs_norm):
        from ..sim.scene import Scene

        self.scene = Scene(env, task)
        self.half = obs_norm.half_range
        self.centre = obs_norm.centre
        self.open_width = 0.0  # the widest opening so far (m)
        self.close_step = self.lift_step = None
        self.offset = self.angle = None
        self.max_abs_obs = 0.0

    def _grasp_point(self) -> tuple[np.ndarray, np.ndarray]:
        from ..sim.expert import NUT_HANDLE_OFFSET

        pos, rot = self.scene.object_pose()
        if self.scene.spec.name == "square":
            return pos + NUT_HANDLE_OFFSET * rot[:, 0], rot[:, 1]
        return pos, None

    def observe(self, step: int, obs: np.ndarray, rise: float) -> None:
        """The observation after control step ``step`` and the object's rise so far (m)."""
        self.max_abs_obs = max(self.max_abs_obs, float(np.max(np.abs((obs - self.centre) / self.half))))
        fingers = obs[GRIPPER_QPOS]
        width = float(fingers[0] - fingers[-1])
        self.open_width = max(self.open_width, width)
        if self.close_step is None and width <= self.open_width - CLOSED_BY:
            self.close_step = step
            site, site_rot = self.scene.site_pose()
            point, across = self._grasp_point()
            self.offset = float(np.linalg.norm(site - point))
            if across is not None:  # the closing axis (site x) against the handle's cross axis
                closing = site_rot[:, 0]
                horizontal = np.array([closing[0], closing[1], 0.0])
                cos = abs(float(np.dot(horizontal, across))) / max(np.linalg.norm(horizontal), 1e-12)
                self.angle = float(np.degrees(np.arccos(min(1.0, cos))))
        if self.lift_step is None and rise >= LIFTED_M:
            self.lift_step = step

    def facts(self) -> dict:
        return {
            "closed_rule": CLOSED_RULE,
            "close_step": self.close_step,
            "close_offset": self.offset,
            "close_angle_deg": self.angle,
            "lift_step": self.lift_step,
            "max_abs_obs": self.max_abs_obs,
        }


class Planner:
    """Chooses the keypose and generates the next Ta actions for one method."""

    def __init__(
        self,
        method: str,
        policy,
        predictor=None,
        reach_map=None,
        *,
        candidates: int = 24,
        sampler: str = "ddim",
        steps: int = 10,
        gripper: str = "PandaGripper",
        filter_rule: str = "exact",
    ):
        if method not in METHODS:
            raise KeyposeError(f"method must be one of {', '.join(METHODS)}, got {method!r}")
        if (method == "dp") != (policy.kind == "dp"):
            raise KeyposeError(
                f"method {method} needs a {'DP' if method == 'dp' else 'KP'} policy, got a {policy.kind.upper()} one"
            )
        if method != "dp" and predictor is None:
            raise KeyposeError(f"method {method} needs the keypose predictor")
        if method.startswith("kp+reach") and reach_map is None:
            raise KeyposeError(f"method {method} needs the target robot's reachability map")
        self.method, self.policy, self.predictor, self.reach_map = method, policy, predictor, reach_map
        self.candidates, self.sampler, self.steps = candidates, sampler, steps
        self.gripper, self.filter_rule = gripper, filter_rule
        self.quat_reference = quaternion_reference(policy)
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
                result = filter_candidates(
                    c.keyposes, c.confidence, self.reach_map, gripper=self.gripper, rule=self.filter_rule
                )
                keypose = result.keyposes(c.keyposes)[0]
                if self.method == "kp+reach+project" and result.fallback[0]:
                    keypose, found = project_to_reachable(
                        keypose, self.reach_map, gripper=self.gripper, rule=self.filter_rule
                    )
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


def run_episode(
    env,
    planner: Planner,
    *,
    task: str,
    robot: str,
    seed: int,
    episode: int,
    max_steps: int = 400,
    on_step=None,
    home_env=None,
) -> EpisodeResult:
    """One evaluation episode: reset to the episode's seed, plan every Ta steps, stop at success
    or after `max_steps` control steps. `on_step(env, step)`, when given, is called after the
    reset (step 0) and after every control step (e.g. to render frames). With `home_env` (the
    Panda's environment of the task, for another arm) the objects are put where the Panda's
    reset puts them and the grip site is driven to the pose the Panda starts this episode in
    (those steps are not counted in `max_steps`), so every arm starts from the Panda's state.
    Observations reach the networks with the hand quaternion on the training data's side
    (:func:`canonical_quaternion`)."""
    from ..sim import env as simenv

    env_seed = episode_seed(seed, episode)
    planner.times = StageTimes()
    planner.accepted = planner.proposed = planner.fallbacks = planner.plans = planner.projected = 0
    t0 = time.perf_counter()
    reference = planner.quat_reference
    simenv.reset(env, env_seed)
    homing = 0
    if home_env is not None:  # the Panda's initial state of this episode: its objects and grip pose
        pose = home_pose(home_env, env_seed)
        copy_objects(home_env, env)
        homing = drive_home(env, *pose)
    obs = canonical_quaternion(obs_vector(simenv.observe(env)), reference)
    to = planner.policy.n_obs_steps
    history = deque([obs] * to, maxlen=to)
    planner.times.simulation += time.perf_counter() - t0
    start_z = top_z = obs[OBJECT_Z]
    probe = GraspProbe(env, task, planner.policy.obs_norm)
    probe.observe(-1, obs, 0.0)  # the start: the fingers' open width
    success, step, queue = False, 0, []
    if on_step:
        on_step(env, 0)
    rng = np.random.default_rng([EVAL_SEED_TAG, seed, episode])
    while step < max_steps and not success:
        if not queue:
            queue = list(action_to_env(planner.plan(np.stack(history), int(rng.integers(1 << 62)))))
        t1 = time.perf_counter()
        action = queue.pop(0)
        env.step(action)
        history.append(canonical_quaternion(obs_vector(simenv.observe(env)), reference))
        top_z = max(top_z, history[-1][OBJECT_Z])
        probe.observe(step, history[-1], float(top_z - start_z))
        success = simenv.check_success(env)
        planner.times.simulation += time.perf_counter() - t1
        step += 1
        if on_step:
            on_step(env, step)
    reach = planner.method.startswith("kp+reach")
    return EpisodeResult(
        task,
        robot,
        planner.method,
        int(seed),
        int(episode),
        env_seed,
        bool(success),
        step,
        planner.plans,
        planner.accepted / planner.proposed if reach and planner.proposed else None,
        planner.fallbacks / planner.plans if reach and planner.plans else None,
        planner.projected if planner.method == "kp+reach+project" else None,
        planner.times,
        float(top_z - start_z),
        outcome_of(bool(success), float(top_z - start_z)),
        homing,
        probe.facts(),
    )
