"""Scripted experts that move like a person teleoperating the arm.

An expert is a generator of :class:`Command` s, one per 20 Hz control step: the absolute
world-frame target of the grip site (position and rotation matrix) and the gripper command
(-1 open, +1 closed). It plans each motion when the motion begins, from the simulator state at
that moment, as an operator watching the scene would; so a plan adapts to where the object
actually is (after it settled, after it shifted in the hand).

What makes the motion look human rather than robotic (all drawn per demo from the expert's
generator, so a seed reproduces it):

- smooth minimum-jerk timing, with a per-demo tempo and per-motion jitter on every duration;
- curved transfer paths through a random via point instead of straight lines;
- short hesitations between motions (a pause with the hand still);
- a slow, careful approach before the grasp and before the insertion (a near-constant crawl of a
  few cm/s, below the labeller's velocity thresholds: what its subtle-motion layer is for);
- low-frequency hand tremor (a sum of sinusoids, 0.3-2 Hz, sub-millimetre), always on;
- optionally a retry: a missed grasp (closing beside the object), a lift, a pause, a re-grasp.

The Square expert inserts the nut in one of three orientations of its handle (:data:`SQUARE_MODES`)
drawn with stated probabilities, independently of how the nut lies on the table: the
multimodality of the task. The Can expert has one natural mode.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Iterator

import numpy as np

from ..geometry import RotationPath, angle_between, rotz, wrap_angle, yaw_of
from .env import DT, SimError
from .modes import EXPERT_PRESETS, GRASP_SIDES, SQUARE_MODE_PROBS, SQUARE_MODES
from .scene import Scene

#: Comfortable heading changes of the closing axis from the home pose, degrees (low, high), per
#: robot model class; the wrist's joint range narrows them further.
COMFORT = {"Panda": (-85.0, 165.0), "default": (-200.0, 200.0)}
#: Distance from the square nut's centre to its handle site along the nut's x axis (square-nut.xml).
NUT_HANDLE_OFFSET = 0.054
#: Resting heights of the object centres (measured in robosuite 1.5.2).
CAN_REST_Z = 0.860  # on the floor of a bin (bin floor top at 0.82)
NUT_REST_Z = 0.830  # on the table (table top at 0.82)
#: Heights of obstacles the carried object must clear.
BIN_WALL_TOP = 0.90
PEG_TOP = 0.95
#: Inner half extents of a bin (bins_arena.xml: walls at +-0.2 / +-0.25, 1 cm thick).
BIN_INNER_HALF = (0.19, 0.24)


@dataclass
class Command:
    """One control step of the expert. ``pos``/``rot``: grip-site target; ``grip``: -1 or +1."""

    pos: np.ndarray
    rot: np.ndarray
    grip: float
    phase: str


@dataclass
class ExpertConfig:
    """Knobs of the scripted experts; the defaults produce the shipped datasets."""

    retry_prob: float = 0.0  # probability that a demo holds one missed grasp and a re-grasp
    mode_probs: tuple[float, float, float] = SQUARE_MODE_PROBS  # Square insertion modes
    hesitation_prob: float = 0.3  # chance of a short pause at each motion boundary
    tremor_rms: float = 6e-4  # hand tremor, metres RMS per axis
    tremor_rot_rms: float = 0.003  # rotational tremor, radians RMS per axis
    align_pause_prob: float = 0.5  # chance of a pause before aligning the nut over the peg
    pause_scale: float = 1.0  # factor on the waits: reaction time, before closing, looking
    grip_wait_scale: float = 1.0  # factor on the waits while the fingers close or open
    tempo: tuple[float, float] = (0.8, 1.15)  # per-demo duration factor range
    approach_speed: tuple[float, float] = (0.016, 0.028)  # careful approach, m/s
    #: Square: "mode" grasps the handle from the side that suits the drawn insertion mode (so
    #: one nut pose is grasped from either side); "pose" picks the side from the nut pose alone
    #: and draws the insertion mode among those reachable from it.
    grasp_side: str = "mode"
    #: Square: turn the held nut at the unhurried pace whatever the tempo (a quick turn swings the
    #: nut about its handle and drops it).
    gentle_turns: bool = False
    max_steps: int = 400  # the evaluation horizon: a longer attempt is abandoned as failed

    def __post_init__(self):
        if self.grasp_side not in GRASP_SIDES:
            raise SimError(f"grasp_side must be one of {GRASP_SIDES}, got {self.grasp_side!r}")
        for name in ("hesitation_prob", "align_pause_prob"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise SimError(f"{name} must be in [0, 1], got {getattr(self, name)}")
        for name in ("pause_scale", "grip_wait_scale"):
            if not getattr(self, name) >= 0.0:
                raise SimError(f"{name} must be >= 0, got {getattr(self, name)}")
        for name in ("tempo", "approach_speed"):
            low, high = getattr(self, name)
            if not 0.0 < low <= high:
                raise SimError(f"{name} must be a range 0 < low <= high, got {getattr(self, name)}")
        self.mode_probs = tuple(float(p) for p in self.mode_probs)
        if len(self.mode_probs) != 3 or min(self.mode_probs) < 0 or sum(self.mode_probs) <= 0:
            raise SimError(f"mode_probs must be 3 non-negative numbers, got {self.mode_probs}")
        total = sum(self.mode_probs)
        self.mode_probs = tuple(p / total for p in self.mode_probs)
        if not 0.0 <= self.retry_prob <= 1.0:
            raise SimError(f"retry_prob must be in [0, 1], got {self.retry_prob}")

    def to_dict(self) -> dict:
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in self.__dict__.items()}

    @classmethod
    def preset(cls, name: str, **overrides) -> "ExpertConfig":
        """The settings of one of :data:`EXPERT_PRESETS`, with ``overrides`` on top."""
        if name not in EXPERT_PRESETS:
            raise SimError(f"expert preset must be one of {', '.join(EXPERT_PRESETS)}, got {name!r}")
        return cls(**{**EXPERT_PRESETS[name], **overrides})


class Abort(Exception):
    """The expert saw that the attempt failed (object dropped, not grasped)."""


class Tremor:
    """Low-frequency hand tremor: per axis a sum of three sinusoids between 0.3 and 2 Hz."""

    def __init__(self, rng: np.random.Generator, rms: float, rot_rms: float):
        self.freq = rng.uniform(0.3, 2.0, size=(2, 3, 3))  # (pos/rot, axis, component)
        self.phase = rng.uniform(0.0, 2 * np.pi, size=(2, 3, 3))
        weights = rng.uniform(0.5, 1.0, size=(2, 3, 3))
        # A sum of sinusoids with amplitudes a_k has RMS sqrt(sum a_k^2 / 2).
        norm = np.sqrt((weights**2).sum(axis=2, keepdims=True) / 2.0)
        self.amp = weights / norm * np.array([rms, rot_rms])[:, None, None]

    def __call__(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        wave = (self.amp * np.sin(2 * np.pi * self.freq * t + self.phase)).sum(axis=2)
        return wave[0], wave[1]


def minimum_jerk(u: float) -> float:
    u = min(max(u, 0.0), 1.0)
    return u * u * u * (10.0 - 15.0 * u + 6.0 * u * u)


def crawl(u: float, ramp: float = 0.2) -> float:
    """Near-constant speed with smooth (cosine) ramps of ``ramp`` of the time at each end.

    Peak speed is ``1 / (1 - ramp)`` times the average, against 1.875 for minimum jerk.
    """
    u = min(max(u, 0.0), 1.0)
    peak = 1.0 / (1.0 - ramp)
    if u < ramp:  # velocity rises as (1 - cos) over [0, ramp]
        return peak * (u / 2.0 - ramp / (2 * np.pi) * np.sin(np.pi * u / ramp))
    if u > 1.0 - ramp:
        return 1.0 - crawl(1.0 - u, ramp)
    return peak * (ramp / 2.0 + (u - ramp))


class Expert:
    """Shared motion primitives; subclasses write :meth:`script`."""

    def __init__(self, scene: Scene, rng: np.random.Generator, config: ExpertConfig):
        self.scene = scene
        self.rng = rng
        self.config = config
        self.tempo = rng.uniform(*config.tempo)
        self.tremor = Tremor(rng, config.tremor_rms, config.tremor_rot_rms)
        self.pos, self.rot = scene.site_pose()
        #: Unwrapped heading of the commanded closing axis (radians): it tells a quarter turn
        #: one way from three quarters the other, which the wrist's range cares about.
        self.heading = yaw_of(self.rot)
        self.grip = -1.0
        self.step = 0
        #: Facts of the plan that the dataset records (insertion mode, retry, ...).
        self.info: dict = {"retry": False}
        #: The recording stops once the task has been solved for this many steps of the retreat
        #: (an operator stops when they see it done).
        self.stop_after_success = int(rng.integers(2, 7))
        self._yaw_range = self._comfortable_yaw_range()

    # -- primitives ------------------------------------------------------------------------
    def _emit(self, phase: str) -> Command:
        shake_pos, shake_rot = self.tremor(self.step * DT)
        self.step += 1
        rot = self.rot @ _small_rotation(shake_rot)
        return Command(self.pos + shake_pos, rot, self.grip, phase)

    def _steps(self, seconds: float) -> int:
        return max(1, int(round(seconds / DT)))

    def jitter(self, seconds: float, spread: float = 0.15) -> float:
        """A duration scaled by the demo's tempo and a per-motion random factor."""
        return seconds * self.tempo * self.rng.uniform(1.0 - spread, 1.0 + spread)

    def hold(self, seconds: float, phase: str) -> Iterator[Command]:
        for _ in range(self._steps(seconds)):
            yield self._emit(phase)

    def hesitate(self, phase: str, prob: float | None = None) -> Iterator[Command]:
        prob = self.config.hesitation_prob if prob is None else prob
        if self.rng.random() < prob:
            yield from self.hold(self.rng.uniform(0.15, 0.6), phase)

    def pause(self, seconds: float, phase: str) -> Iterator[Command]:
        """A wait of the operator's (reaction, looking), scaled by the preset's ``pause_scale``."""
        if seconds * self.config.pause_scale >= 0.5 * DT:
            yield from self.hold(seconds * self.config.pause_scale, phase)

    def gripper(self, value: float, seconds: float, phase: str) -> Iterator[Command]:
        """Switch the gripper command and keep the hand still while the fingers move."""
        self.grip = float(value)
        yield from self.hold(seconds * self.config.grip_wait_scale, phase)

    def close_on_object(self, miss: bool) -> Iterator[Command]:
        """Pause at the grasp pose and close; after a planned miss (the fingers closed on air),
        lift a little, wait, open and wait again before the re-grasp."""
        rng = self.rng
        yield from self.pause(rng.uniform(0.0, 0.3), "approach")
        yield from self.gripper(1.0, rng.uniform(0.5, 0.8), "grasp")
        if miss:
            yield from self.move(self.pos + [0, 0, rng.uniform(0.03, 0.05)], speed=0.08, phase="miss")
            yield from self.hold(rng.uniform(0.3, 0.7), "miss")
            yield from self.gripper(-1.0, rng.uniform(0.4, 0.7), "miss")
            yield from self.hold(rng.uniform(0.2, 0.5), "miss")

    def move(
        self,
        pos,
        rot=None,
        seconds: float | None = None,
        speed: float = 0.16,
        turn_speed: float = 1.1,
        via=None,
        profile=minimum_jerk,
        phase: str = "move",
        turn: float | None = None,
    ):
        """Move the target to ``pos``/``rot`` along a straight line or a quadratic curve via ``via``.

        The heading turns by ``turn`` radians about the world z axis (default: the short way to
        ``rot``'s heading); whatever else differs between the rotations is interpolated
        spherically. Without ``seconds`` the duration follows the path length at average
        ``speed`` (m/s) and the turn at average ``turn_speed`` (rad/s), scaled by the tempo.
        """
        start_pos, start_rot = self.pos.copy(), self.rot.copy()
        end_pos = np.asarray(pos, dtype=np.float64)
        end_rot = start_rot if rot is None else np.asarray(rot, dtype=np.float64)
        if turn is None:
            turn = wrap_angle(yaw_of(end_rot) - yaw_of(start_rot))
        rest = RotationPath(start_rot, rotz(-turn) @ end_rot)  # the part besides the turn
        if seconds is None:
            length = np.linalg.norm(end_pos - start_pos)
            if via is not None:
                length = np.linalg.norm(via - start_pos) + np.linalg.norm(end_pos - via)
            angle = abs(turn) + angle_between(start_rot, rotz(-turn) @ end_rot)
            seconds = self.jitter(max(0.5, length / speed, angle / turn_speed))
        n = self._steps(seconds)
        heading = self.heading
        for i in range(1, n + 1):
            s = profile(i / n)
            if via is None:
                self.pos = start_pos + s * (end_pos - start_pos)
            else:
                self.pos = (1 - s) ** 2 * start_pos + 2 * s * (1 - s) * via + s**2 * end_pos
            self.rot = rotz(s * turn) @ rest(s)
            self.heading = heading + s * turn
            yield self._emit(phase)
        self.heading = heading + turn

    def careful(self, pos, phase: str, rot=None) -> Iterator[Command]:
        """The slow, careful approach: a crawl at a few cm/s, sometimes with a pause midway."""
        pos = np.asarray(pos, dtype=np.float64)
        speed = self.rng.uniform(*self.config.approach_speed)
        if self.rng.random() < self.config.hesitation_prob:
            middle = self.pos + self.rng.uniform(0.35, 0.65) * (pos - self.pos)
            yield from self.move(
                middle, rot, seconds=np.linalg.norm(middle - self.pos) / speed, profile=crawl, phase=phase
            )
            yield from self.hold(self.rng.uniform(0.2, 0.5), phase)
        yield from self.move(
            pos, rot, seconds=max(0.3, np.linalg.norm(pos - self.pos) / speed), profile=crawl, phase=phase
        )

    def via_point(self, end, lift: tuple[float, float], sideways: float = 0.03) -> np.ndarray:
        """A random via point between the current target and ``end``, raised by ``lift``."""
        start = self.pos
        middle = 0.5 * (start + end)
        direction = end - start
        direction[2] = 0.0
        norm = np.linalg.norm(direction)
        side = np.array([-direction[1], direction[0], 0.0]) / norm if norm > 1e-6 else np.zeros(3)
        return middle + np.array([0, 0, self.rng.uniform(*lift)]) + side * self.rng.uniform(-sideways, sideways)

    def draw_tilt(self, spread: float = 0.04) -> np.ndarray:
        """A small random wrist tilt (radians about the site's x and y axes)."""
        return self.rng.uniform(-spread, spread, size=3) * np.array([1.0, 1.0, 0.0])

    def down_rot(self, yaw: float, tilt=0.04) -> np.ndarray:
        """A grip-site rotation pointing down, closing axis (site x) at heading ``yaw``.

        ``tilt`` is a tilt vector from :meth:`draw_tilt`, or a spread to draw one from: a small
        random tilt keeps the wrist from looking machine-perfect.
        """
        if np.isscalar(tilt):
            tilt = self.draw_tilt(float(tilt))
        base = rotz(yaw) @ np.diag([1.0, -1.0, -1.0])  # x along yaw, z down
        return base @ _small_rotation(tilt)

    def settle(
        self, phase: str, tol: float = 0.004, min_seconds: float = 0.2, max_seconds: float = 1.0
    ) -> Iterator[Command]:
        """Keep still until the arm has caught up with the target (as a person waits to see it)."""
        for i in range(self._steps(max_seconds)):
            yield self._emit(phase)
            if (i + 1) * DT >= min_seconds and np.linalg.norm(self.scene.site_pose()[0] - self.pos) < tol:
                break

    def unwrap_yaw(self, yaw: float) -> float:
        """``yaw`` shifted by whole turns to the value nearest the current heading."""
        return self.heading + wrap_angle(yaw - self.heading)

    def _comfortable_yaw_range(self) -> tuple[float, float]:
        """Headings of the closing axis the arm reaches comfortably, unwrapped, radians.

        The last wrist joint's range (less a margin), its current angle and the sign of its
        effect on the heading bound it; :data:`COMFORT` narrows it further where the arm as a
        whole runs into its limits first (measured: the Panda tracks well from 90 degrees one
        way to 210 the other from its home pose, over the nut and over the peg).
        """
        env = self.scene.env
        robot = env.robots[0]
        model, data = env.sim.model, env.sim.data
        joint = model.joint_name2id(robot.robot_joints[-1])
        dof = model.jnt_dofadr[joint]
        jacr = np.zeros((3, model.nv))
        import mujoco

        mujoco.mj_jacSite(model._model, data._data, None, jacr, self.scene.site_id)
        # A rotation about world z turns the (horizontal) closing axis by the same angle, so the
        # sign of the wrist's world-z angular Jacobian is the sign of its effect on the heading.
        sign = -1.0 if jacr[2, dof] < 0 else 1.0
        lo, hi = COMFORT.get(type(robot.robot_model).__name__, COMFORT["default"])
        lo, hi = np.radians(lo), np.radians(hi)
        if model.jnt_limited[joint]:
            low, high = model.jnt_range[joint]
            q0 = data.qpos[model.jnt_qposadr[joint]]
            margin = 0.35
            a, b = sign * (low + margin - q0), sign * (high - margin - q0)
            lo, hi = max(lo, min(a, b)), min(hi, max(a, b))
        return self.heading + lo, self.heading + hi

    def in_reach(self, yaw: float) -> bool:
        return self._yaw_range[0] <= yaw <= self._yaw_range[1]

    def holding(self) -> bool:
        return self.scene.contacts()["held"]

    def script(self) -> Iterator[Command]:  # pragma: no cover - abstract
        raise NotImplementedError


def _small_rotation(rotvec) -> np.ndarray:
    """Rotation matrix of a small rotation vector (exact Rodrigues formula)."""
    v = np.asarray(rotvec, dtype=np.float64)
    angle = np.linalg.norm(v)
    if angle < 1e-12:
        return np.eye(3)
    k = v / angle
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K


class CanExpert(Expert):
    """PickPlaceCan: pick the can from the left bin and drop it into its quadrant of the right bin."""

    def script(self) -> Iterator[Command]:
        rng = self.rng
        yield from self.pause(rng.uniform(0.3, 0.8), "start")  # reaction time; the can settles
        if rng.random() < self.config.retry_prob:
            self.info["retry"] = True
            yield from self._grasp(miss=True)
        yield from self._grasp(miss=False)
        yield from self._place()

    def _grasp_yaw(self, can_pos) -> float:
        """Closing direction that keeps both fingers clear of the bin walls."""
        centre = self.scene.body_pos("bin1")
        room_x = BIN_INNER_HALF[0] - abs(can_pos[0] - centre[0])  # free space along x
        room_y = BIN_INNER_HALF[1] - abs(can_pos[1] - centre[1])
        natural = self.heading + self.rng.uniform(-0.3, 0.3)
        need = 0.075  # finger reach from the can centre with the gripper open
        closing_x = abs(np.cos(natural))  # share of the closing axis along x
        if (room_x < need and closing_x > 0.5) or (room_y < need and closing_x < 0.5):
            # Turn a quarter so the fingers close parallel to the near wall.
            natural = natural + (np.pi / 2 if wrap_angle(natural) < 0 else -np.pi / 2)
            natural = self.unwrap_yaw(natural)
        if room_x < need and room_y < need:  # a corner: close along the diagonal into the bin
            toward = np.arctan2(centre[1] - can_pos[1], centre[0] - can_pos[0])
            natural = self.unwrap_yaw(toward)
        return natural

    def _grasp(self, miss: bool) -> Iterator[Command]:
        rng = self.rng
        can_pos, _ = self.scene.object_pose()
        yaw = self._grasp_yaw(can_pos)
        rot = self.down_rot(yaw)
        offset = np.array([rng.uniform(-0.004, 0.004), rng.uniform(-0.004, 0.004), rng.uniform(-0.002, 0.012)])
        if miss:  # beside the can, off the closing axis: the fingers close on air
            offset = offset + rot[:, 1] * rng.choice([-1.0, 1.0]) * rng.uniform(0.05, 0.06)
        # Hover with the fingertips (about 1 cm below the grip site) clear of the can's top.
        hover = rng.uniform(0.065, 0.085)
        slow = rng.uniform(0.025, 0.04)  # the last stretch is the careful crawl

        def plan():
            grasp = self.scene.object_pose()[0] + offset
            return grasp, grasp + np.array([0.0, 0.0, hover - offset[2]])

        grasp, above = plan()
        via = self.via_point(above, lift=(0.0, 0.04))
        yield from self.move(above, rot, via=via, speed=rng.uniform(0.22, 0.3), phase="reach")
        yield from self.settle("reach")
        grasp, above = plan()  # look again: the can may have been nudged
        if np.linalg.norm(above - self.pos) > 0.003:
            yield from self.move(above, seconds=self.jitter(0.5), phase="reach")
            yield from self.settle("reach")
        yield from self.hesitate("reach")
        yield from self.move(grasp + [0.0, 0.0, slow], speed=rng.uniform(0.05, 0.08), phase="approach")
        yield from self.careful(grasp, "approach")
        yield from self.close_on_object(miss)

    def _place(self) -> Iterator[Command]:
        rng = self.rng
        lift_to = self.pos + np.array([0, 0, rng.uniform(0.06, 0.10)])
        yield from self.move(lift_to, speed=0.12, phase="lift")
        if not self.holding():
            raise Abort("can not held after the lift")
        can_pos, _ = self.scene.object_pose()
        site_pos, _ = self.scene.site_pose()
        offset = site_pos - can_pos  # where the can sits in the hand
        # The can's quadrant of the right bin is the one away from the robot; its centre lies at
        # the edge of the Panda's reach, so the can goes down in the near part of the quadrant,
        # clear of the dividers (1 cm half thickness) by its radius and a margin.
        bin2 = self.scene.body_pos("bin2")
        target = np.array([bin2[0] + rng.uniform(0.045, 0.075), bin2[1] + rng.uniform(0.045, 0.09), bin2[2]])
        release_z = CAN_REST_Z + rng.uniform(0.008, 0.02)  # can centre at release
        carry_z = max(BIN_WALL_TOP + 0.045 + rng.uniform(0.04, 0.09), self.pos[2])
        above = np.array([target[0], target[1], carry_z + rng.uniform(-0.01, 0.01)]) + offset
        above[2] = max(above[2], carry_z)
        via = self.via_point(above, lift=(0.02, 0.06), sideways=0.05)
        via[2] = max(via[2], carry_z)
        yield from self.move(above, via=via, speed=rng.uniform(0.24, 0.32), phase="carry")
        yield from self.hesitate("carry")
        lower = np.array([target[0], target[1], release_z]) + offset
        yield from self.move(lower, speed=rng.uniform(0.1, 0.14), phase="lower")
        # Watch the can and settle it a little above the floor before letting go: the arm lags
        # its target (more so stretched out over the far bin), so the hand adjusts to what it sees.
        drop = rng.uniform(0.008, 0.02)
        for _ in range(3):
            yield from self.pause(rng.uniform(0.1, 0.2), "lower")
            error = CAN_REST_Z + drop - self.scene.object_pose()[0][2]
            if abs(error) < 0.004:
                break
            yield from self.move(self.pos + [0.0, 0.0, error], seconds=self.jitter(0.3), phase="lower")
        yield from self.gripper(-1.0, rng.uniform(0.4, 0.7), "release")
        yield from self.move(
            self.pos + [rng.uniform(-0.02, 0.02), rng.uniform(-0.02, 0.02), rng.uniform(0.08, 0.13)],
            speed=0.12,
            phase="retreat",
        )
        yield from self.settle("retreat", max_seconds=1.5)


class SquareExpert(Expert):
    """NutAssemblySquare: pick the square nut by its handle and drop it over the square peg."""

    def script(self) -> Iterator[Command]:
        rng = self.rng
        # Draw the insertion mode before anything else, so that it depends on the seed alone.
        drawn = int(rng.choice(3, p=self.config.mode_probs))
        yaw_noise = rng.uniform(-0.04, 0.04)
        yield from self.pause(rng.uniform(0.3, 0.8), "start")  # reaction time; the nut settles
        _, nut_rot = self.scene.object_pose()
        nut_yaw = yaw_of(nut_rot)
        grasps = self._grasp_headings(nut_yaw)
        if self.config.grasp_side == "pose":
            grasps = self._side_from_pose(nut_yaw, grasps)
        plans = {mode: self._plan_turn(nut_yaw, SQUARE_MODES[mode][1] + yaw_noise, grasps) for mode in SQUARE_MODES}
        mode = drawn
        if plans[mode] is None:
            # The wrist cannot turn the nut that far from this grasp: choose among the modes it
            # can reach, with the same relative probabilities (a person would do the same).
            feasible = [m for m in SQUARE_MODES if plans[m] is not None]
            if not feasible:
                raise Abort("no insertion orientation is reachable from this nut pose")
            weights = np.array([self.config.mode_probs[m] for m in feasible]) + 1e-12
            mode = int(rng.choice(feasible, p=weights / weights.sum()))
        self.info["insertion_mode"] = mode
        self.info["insertion_mode_redrawn"] = mode != drawn
        grasp_yaw, turn = plans[mode]
        if rng.random() < self.config.retry_prob:
            self.info["retry"] = True
            yield from self._grasp(grasp_yaw, miss=True)
        yield from self._grasp(grasp_yaw, miss=False)
        yield from self._insert(SQUARE_MODES[mode][1] + yaw_noise, turn)

    def _grasp_headings(self, nut_yaw: float) -> list[float]:
        """The unwrapped headings of the closing axis across the handle that the wrist reaches
        comfortably: either side of the handle (half a turn apart), a whole turn either way."""
        base = self.unwrap_yaw(nut_yaw + 0.5 * np.pi)
        return [base + k * np.pi for k in range(-2, 3) if self.in_reach(base + k * np.pi)]

    def _side_from_pose(self, nut_yaw: float, grasps: list[float]) -> list[float]:
        """The one grasp heading a proficient operator uses for this nut pose: the one from which
        the most insertion modes are reachable, then the least wrist rotation from the start
        (a function of the nut's heading alone: no per-demo noise enters it)."""

        def score(grasp):
            feasible = sum(self._plan_turn(nut_yaw, SQUARE_MODES[m][1], [grasp]) is not None for m in SQUARE_MODES)
            return -feasible, abs(grasp - self.heading)

        return [min(grasps, key=score)] if grasps else []

    def _plan_turn(self, nut_yaw: float, target_yaw: float, grasps: list[float]):
        """The grasp heading among ``grasps`` and the turn that bring the nut to ``target_yaw``.

        The nut may turn either way round. Of the combinations whose headings all stay in the
        comfortable range, the one with the least total wrist rotation wins; None when there is
        none.
        """
        short = wrap_angle(target_yaw - nut_yaw)
        best = None
        for grasp in grasps:
            for turn in (short, short - 2 * np.pi, short + 2 * np.pi):
                if not (self.in_reach(grasp) and self.in_reach(grasp + turn)):
                    continue
                cost = abs(grasp - self.heading) + abs(turn)
                if best is None or cost < best[0]:
                    best = (cost, grasp, turn)
        return None if best is None else best[1:]

    def _grasp(self, grasp_yaw: float, miss: bool) -> Iterator[Command]:
        rng = self.rng
        # The fingers (pads about 2 cm wide) must clear the nut's ring, which ends 4.4 cm from the
        # centre, and stay on the handle, which ends 7.9 cm from it.
        along = NUT_HANDLE_OFFSET + rng.uniform(0.0, 0.008)
        if miss:  # past the end of the handle: the fingers close on air
            along = NUT_HANDLE_OFFSET + rng.uniform(0.05, 0.06)
        height = rng.uniform(0.005, 0.010)
        rise = rng.uniform(0.025, 0.045)
        tilt = self.draw_tilt(0.03)

        def plan():
            nut_pos, nut_rot = self.scene.object_pose()
            grasp = nut_pos + along * nut_rot[:, 0]
            grasp[2] = nut_pos[2] + height
            # Across the handle, on the side nearest the planned heading (unwrapped).
            yaw = grasp_yaw + wrap_angle(yaw_of(nut_rot) + 0.5 * np.pi - grasp_yaw)
            if wrap_angle(yaw - grasp_yaw) > 0.5 * np.pi:
                yaw -= np.pi
            elif wrap_angle(yaw - grasp_yaw) < -0.5 * np.pi:
                yaw += np.pi
            return grasp, yaw

        grasp, yaw = plan()
        above = grasp + np.array([0.0, 0.0, rise])
        via = self.via_point(above, lift=(0.01, 0.05))
        yield from self.move(
            above,
            self.down_rot(yaw, tilt=tilt),
            via=via,
            turn=yaw - self.heading,
            speed=rng.uniform(0.22, 0.3),
            turn_speed=rng.uniform(0.9, 1.3),
            phase="reach",
        )
        yield from self.settle("reach")
        grasp, yaw = plan()  # look again: the nut may have been nudged
        if np.linalg.norm(grasp + [0, 0, rise] - self.pos) > 0.003:
            yield from self.move(
                grasp + [0, 0, rise],
                self.down_rot(yaw, tilt=tilt),
                turn=yaw - self.heading,
                seconds=self.jitter(0.6),
                phase="reach",
            )
            yield from self.settle("reach")
        yield from self.hesitate("reach")
        yield from self.careful(grasp, "approach")
        yield from self.close_on_object(miss)

    def _nut_goal_site(self, nut_goal_pos, nut_goal_rot, site_in_nut) -> tuple[np.ndarray, np.ndarray]:
        """Grip-site target that puts the nut at the goal, given the grasp ``site_in_nut``."""
        pos_in_nut, rot_in_nut = site_in_nut
        return nut_goal_pos + nut_goal_rot @ pos_in_nut, nut_goal_rot @ rot_in_nut

    def _site_in_nut(self):
        nut_pos, nut_rot = self.scene.object_pose()
        site_pos, site_rot = self.scene.site_pose()
        return nut_rot.T @ (site_pos - nut_pos), nut_rot.T @ site_rot

    def _insert(self, target_yaw: float, turn: float) -> Iterator[Command]:
        rng = self.rng
        # Lift clear of the table, then carry in one curved motion that rises over the peg.
        lift_to = self.pos + np.array([0, 0, rng.uniform(0.10, 0.14)])
        yield from self.move(lift_to, speed=0.18, phase="lift")
        self._check_held("after the lift")
        peg = self.scene.body_pos("peg1")
        hover_z = PEG_TOP + 0.012 + rng.uniform(0.01, 0.025)  # nut centre above the peg top
        goal = np.array([peg[0], peg[1], hover_z + 0.02])
        site_pos, site_rot = self._nut_goal_site(goal, rotz(target_yaw), self._site_in_nut())
        via = self.via_point(site_pos, lift=(0.0, 0.03), sideways=0.04)
        # The planned turn, corrected for how the nut actually sits in the hand, the same way round.
        _, nut_rot = self.scene.object_pose()
        turn = turn + wrap_angle(target_yaw - yaw_of(nut_rot) - turn)
        # Turning the nut swings it about the grasp on its handle; people turn it gently.
        turn_speed = rng.uniform(0.8, 1.1) * (self.tempo if self.config.gentle_turns else 1.0)
        yield from self.move(
            site_pos, site_rot, via=via, speed=rng.uniform(0.12, 0.17), turn=turn, turn_speed=turn_speed, phase="carry"
        )
        self._check_held("during the carry")
        yield from self.hesitate("align", prob=self.config.align_pause_prob)
        for tries in range(3):
            yield from self._align(peg, hover_z, target_yaw)
            # Careful insertion: crawl down until the nut is well onto the peg.
            engaged = self.pos + np.array([0, 0, -(hover_z - (PEG_TOP - 0.015))])
            yield from self.careful(engaged, "insert")
            self._check_held("during the insertion")
            _, nut_rot = self.scene.object_pose()
            if self.scene.peg_enclosed() and nut_rot[2, 2] > np.cos(np.radians(8.0)):
                break
            # Caught on the peg's top: back off and line it up again.
            yield from self.move(self.pos + [0, 0, hover_z - (PEG_TOP - 0.015) + 0.01], speed=0.05, phase="align")
        else:
            raise Abort("the nut did not go onto the peg in 3 tries")
        release_z = NUT_REST_Z + rng.uniform(0.03, 0.07)
        nut_pos, _ = self.scene.object_pose()
        down = self.pos + np.array([0, 0, release_z - nut_pos[2]])
        yield from self.move(down, speed=rng.uniform(0.06, 0.1), phase="insert")
        yield from self.pause(rng.uniform(0.0, 0.3), "insert")
        yield from self.gripper(-1.0, rng.uniform(0.4, 0.7), "release")
        yield from self.move(
            self.pos + [rng.uniform(-0.03, 0.0), rng.uniform(-0.02, 0.02), rng.uniform(0.08, 0.13)],
            speed=0.12,
            phase="retreat",
        )
        yield from self.settle("retreat", max_seconds=1.5)

    def _align(self, peg, hover_z: float, target_yaw: float) -> Iterator[Command]:
        """Look at the nut and move it over the peg, turned to the target (one or two passes)."""
        rng = self.rng
        for attempt in range(3):
            yield from self.pause(rng.uniform(0.1, 0.2), "align")
            self._check_held("while aligning")
            nut_pos, nut_rot = self.scene.object_pose()
            error = np.array([peg[0] - nut_pos[0], peg[1] - nut_pos[1], hover_z - nut_pos[2]])
            turn = wrap_angle(target_yaw - yaw_of(nut_rot))
            if attempt > 0 and np.linalg.norm(error[:2]) < 0.002 and abs(turn) < np.radians(3):
                break
            # Shift the target by the error seen and turn it about the nut's centre.
            correction = rotz(turn)
            new_pos = nut_pos + error + correction @ (self.pos - nut_pos)
            yield from self.move(new_pos, correction @ self.rot, seconds=self.jitter(0.45), phase="align")

    def _check_held(self, when: str) -> None:
        if not self.holding():
            raise Abort(f"nut dropped {when}")


EXPERTS = {"can": CanExpert, "square": SquareExpert}
