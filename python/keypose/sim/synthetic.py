"""Scripted synthetic demonstrations with known answers, in robomimic HDF5 format.

No simulator is needed: a script of waypoints (moves with minimum-jerk timing, slow careful
approaches, pauses, gripper actions) is rendered at 20 Hz into the observations a robosuite
Panda demonstration would record, and the frames of every event are known by construction.
Used by ``keypose demo``, the test suite and the benchmarks.

Units and conventions: metres, seconds, radians; quaternions are ``xyzw`` (robosuite's order);
frames are 0-indexed and intervals half-open ``[start, end)``.

Observation timing follows robosuite: the action of frame ``t`` acts after observation ``t``,
so a gripper command that switches at frame ``c`` first moves the fingers in observation
``c + 1``.

Ground truth (each an int64 array of frames, in time order):

* ``gt_grasp``: frame whose action switches the gripper command to closed for the grasp (the
  fingers first move one frame later), the definition the simulator demos use too.
* ``gt_detach``: first frame of the lift-off move after each grasp.
* ``gt_release``: frame whose action switches the gripper command to open for the release.
* ``gt_land``: first frame after the fingers have finished opening (the object rests free on
  its target), i.e. the end of the opening.
* ``gt_missed_grasp`` (re-grasp demos): command frame of each closing on nothing.
* ``gt_corrections`` ``(n, 2)``: ``[closing start, opening start]`` of each gripper correction,
  at the first finger motion (one frame after the commands; the gripper timeline's intervals
  with ``snap_to_command`` off).
* ``gt_phases`` ``(P, 3)``: ``[start, end, code]`` of the arm's motion phases with the codes of
  :data:`PHASE_CODES` (pause, move, slow approach); the gripper acts during pauses.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from ..config import DEMO_DT as DT  # the recording interval (20 Hz), seconds

#: Left finger joint of the Panda gripper when open (m); the right finger is its negative.
FINGER_OPEN = 0.04
#: Left finger joint when holding a can-sized object (m).
FINGER_HOLD = 0.021
#: Left finger joint when closed on nothing (m).
FINGER_SHUT = 0.0005
#: Gripper commands (the last action component).
COMMAND_OPEN, COMMAND_CLOSED = -1.0, 1.0
#: Codes of ``gt_phases``.
PHASE_CODES = {"pause": 0, "move": 1, "slow": 2}
#: Kinds of demonstration :func:`make_synthetic_demo` can script.
KINDS = ("pick_place", "hesitant", "correction", "regrasp", "hold_end")
#: Natural scripts longer than this are shrunk to it (frames).
MAX_NATURAL_FRAMES = 400
#: Table surface height (m) and the object's centre above it (m).
TABLE_Z = 0.82
OBJECT_HALF_HEIGHT = 0.06
#: Panda home joint configuration (rad), robosuite's default.
PANDA_HOME = np.array([0.0, np.pi / 16, 0.0, -np.pi / 2 - np.pi / 3, 0.0, np.pi - 0.2, np.pi / 4])
#: Fixed rotation from the grip site to the hand body (xyzw): 90 degrees about the local z axis.
SITE_TO_HAND = np.array([0.0, 0.0, np.sqrt(0.5), np.sqrt(0.5)])
#: Placeholder MJCF stored as each demo's ``model_file`` attribute.
MODEL_FILE_PLACEHOLDER = (
    '<mujoco model="keypose_synthetic"><!-- scripted synthetic demo, not a simulation model --><worldbody/></mujoco>'
)
ENV_ARGS = {
    "env_name": "Synthetic",
    "type": 1,
    "env_kwargs": {"robots": ["Panda"], "control_freq": 20, "synthetic": True},
}


# --------------------------------------------------------------------------------------------
# Quaternion helpers (xyzw).
# --------------------------------------------------------------------------------------------


def _quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product ``a * b`` of xyzw quaternions (broadcast over leading axes)."""
    ax, ay, az, aw = np.moveaxis(a, -1, 0)
    bx, by, bz, bw = np.moveaxis(b, -1, 0)
    return np.stack(
        [
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz,
        ],
        axis=-1,
    )


def _quat_conj(q: np.ndarray) -> np.ndarray:
    return q * np.array([-1.0, -1.0, -1.0, 1.0])


def _quat_from_axis_angle(axis: np.ndarray, angle: np.ndarray) -> np.ndarray:
    axis = np.asarray(axis, dtype=np.float64)
    half = np.asarray(angle, dtype=np.float64)[..., None] / 2
    return np.concatenate([axis * np.sin(half), np.cos(half)], axis=-1)


def _quat_to_axis_angle(q: np.ndarray) -> np.ndarray:
    """Axis-angle vectors (rad) of xyzw quaternions, angle in [0, pi]."""
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    q = np.where(q[..., 3:4] < 0, -q, q)
    s = np.linalg.norm(q[..., :3], axis=-1)
    # Element by element: numpy's vectorised arctan2 can differ in the last bit with the
    # array's memory alignment, and the demos must be bit-identical for a seed.
    angle = 2 * np.vectorize(math.atan2, otypes=[np.float64])(s, q[..., 3])
    scale = np.where(s > 1e-12, angle / np.maximum(s, 1e-12), 2.0)
    return q[..., :3] * scale[..., None]


def _rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rotate vectors ``v`` by xyzw quaternions ``q``."""
    qv = np.concatenate([v, np.zeros(v.shape[:-1] + (1,))], axis=-1)
    return _quat_mul(_quat_mul(q, qv), _quat_conj(q))[..., :3]


def _site_quat(yaw: np.ndarray, tilt: np.ndarray) -> np.ndarray:
    """Grip-site orientation: fingers pointing down (pi about x), then yaw about world z and a
    small tilt about world x."""
    down = np.array([1.0, 0.0, 0.0, 0.0])
    q_yaw = _quat_from_axis_angle(np.array([0.0, 0.0, 1.0]), yaw)
    q_tilt = _quat_from_axis_angle(np.array([1.0, 0.0, 0.0]), tilt)
    return _quat_mul(q_tilt, _quat_mul(q_yaw, np.broadcast_to(down, q_yaw.shape)))


# --------------------------------------------------------------------------------------------
# Scripts.
# --------------------------------------------------------------------------------------------


def _min_jerk(n: int) -> np.ndarray:
    """Fractions of the way done after each of ``n`` frames: 10s^3 - 15s^4 + 6s^5, s = j/n."""
    s = np.arange(1, n + 1) / n
    return 10 * s**3 - 15 * s**4 + 6 * s**5


class _Script:
    """A list of steps, each lasting a whole number of frames.

    Step kinds: ``move``/``slow`` (arm to a target pose, minimum-jerk), ``pause`` (arm still),
    ``grip`` (arm still, gripper command set at the step's first frame, fingers ramping to a
    target from the next frame on). ``flexible`` steps are stretched when a frame count is
    requested.
    """

    def __init__(self) -> None:
        self.steps: list[dict] = []

    def move(self, n, pos, yaw=None, slow=False, tag=None):
        self.steps.append(
            dict(kind="slow" if slow else "move", n=int(n), pos=np.asarray(pos, float), yaw=yaw, flexible=True, tag=tag)
        )

    def pause(self, n, tag=None):
        self.steps.append(dict(kind="pause", n=int(n), flexible=True, tag=tag))

    def grip(self, n, command, finger, ramp, tag=None, hold_object=None):
        # ``n`` frames with the command set; the fingers ramp to ``finger`` over ``ramp``
        # frames starting one frame after the step begins (ramp < n).
        self.steps.append(
            dict(
                kind="grip",
                n=int(n),
                command=float(command),
                finger=float(finger),
                ramp=int(ramp),
                flexible=False,
                tag=tag,
                hold_object=hold_object,
            )
        )

    def fit(self, n_frames: int | None) -> None:
        """Stretch or shrink the flexible steps so that the script lasts ``n_frames``."""
        if n_frames is None:
            return
        fixed = sum(s["n"] for s in self.steps if not s["flexible"])
        flexible = [s for s in self.steps if s["flexible"]]
        nominal = sum(s["n"] for s in flexible)
        minimum = sum(3 if s["kind"] == "pause" else 8 for s in flexible)
        if n_frames - fixed < minimum:
            raise ValueError(f"n_frames={n_frames} is too short for this script (needs at least {fixed + minimum})")
        scale = (n_frames - fixed) / nominal
        for s in flexible:
            s["n"] = max(3 if s["kind"] == "pause" else 8, int(round(s["n"] * scale)))
        # Put the rounding remainder into the longest flexible steps, one frame at a time.
        remainder = n_frames - fixed - sum(s["n"] for s in flexible)
        order = sorted(flexible, key=lambda s: -s["n"])
        i = 0
        while remainder != 0:
            step = order[i % len(order)]
            if remainder > 0:
                step["n"] += 1
                remainder -= 1
            elif step["n"] > (3 if step["kind"] == "pause" else 8):
                step["n"] -= 1
                remainder += 1
            i += 1

    @property
    def n_frames(self) -> int:
        return sum(s["n"] for s in self.steps)


def _sample_layout(rng: np.random.Generator) -> dict:
    """Start pose, object, target and heights of one pick-and-place."""
    obj = np.array([rng.uniform(-0.08, 0.08), rng.uniform(-0.25, -0.10), TABLE_Z + OBJECT_HALF_HEIGHT])
    target = np.array(
        [rng.uniform(-0.05, 0.10), rng.uniform(0.10, 0.25), TABLE_Z + OBJECT_HALF_HEIGHT + rng.uniform(0.0, 0.02)]
    )
    home = np.array([rng.uniform(-0.12, -0.04), rng.uniform(-0.05, 0.05), rng.uniform(1.00, 1.08)])
    return dict(
        home=home,
        obj=obj,
        target=target,
        approach_h=rng.uniform(0.06, 0.09),
        lift_h=rng.uniform(0.14, 0.22),
        retreat_h=rng.uniform(0.10, 0.16),
        yaw0=rng.uniform(-0.3, 0.3),
        yaw_grasp=rng.uniform(-0.6, 0.6),
        yaw_place=rng.uniform(-0.6, 0.6),
    )


def _script_for(kind: str, rng: np.random.Generator, layout: dict) -> _Script:
    L = layout
    sc = _Script()
    obj, target = L["obj"], L["target"]
    above_obj = obj + [0, 0, L["approach_h"]]
    lifted = obj + [0, 0, L["lift_h"]]
    above_target = np.array([target[0], target[1], lifted[2]])
    n_close = int(rng.integers(8, 12))
    n_open = int(rng.integers(6, 10))

    def grasp():
        sc.grip(
            n_close + 1 + int(rng.integers(0, 3)), COMMAND_CLOSED, FINGER_HOLD, n_close, tag="grasp", hold_object=True
        )

    def release():
        sc.grip(
            n_open + 1 + int(rng.integers(0, 3)), COMMAND_OPEN, FINGER_OPEN, n_open, tag="release", hold_object=False
        )

    sc.pause(int(rng.integers(3, 10)))
    if kind == "regrasp":
        # Approach beside the object, close on nothing, notice, re-open, shift, grasp.
        miss = np.array([rng.choice([-1, 1]) * rng.uniform(0.025, 0.04), 0.0, 0.0])
        sc.move(int(rng.integers(35, 55)), above_obj + miss, yaw=L["yaw_grasp"])
        sc.move(int(rng.integers(30, 45)), obj + miss, slow=True)
        sc.pause(int(rng.integers(5, 10)))
        n_shut = int(rng.integers(10, 13))
        sc.grip(n_shut + 1 + int(rng.integers(20, 28)), COMMAND_CLOSED, FINGER_SHUT, n_shut, tag="missed_grasp")
        sc.grip(11 + int(rng.integers(0, 3)), COMMAND_OPEN, FINGER_OPEN, 10, tag="missed_open")
        sc.pause(int(rng.integers(3, 7)))
        sc.move(int(rng.integers(25, 35)), obj, slow=True)
        sc.pause(int(rng.integers(5, 10)))
    elif kind == "hesitant":
        sc.move(int(rng.integers(35, 55)), above_obj, yaw=L["yaw_grasp"])
        half = (above_obj + obj) / 2
        sc.move(int(rng.integers(18, 26)), half, slow=True)
        sc.pause(int(rng.integers(12, 25)))  # hesitation halfway down
        sc.move(int(rng.integers(18, 26)), obj, slow=True)
        sc.pause(int(rng.integers(8, 16)))
    else:
        sc.move(int(rng.integers(35, 55)), above_obj, yaw=L["yaw_grasp"])
        sc.move(int(rng.integers(30, 45)), obj, slow=True)
        sc.pause(int(rng.integers(5, 12)))
    if kind == "correction":
        # Close a little, think better of it and re-open at once, without moving.
        k = int(rng.integers(6, 9))
        sc.grip(k, COMMAND_CLOSED, FINGER_OPEN - 0.0025 * k, k, tag="correction_close")
        sc.grip(k + 2, COMMAND_OPEN, FINGER_OPEN, k, tag="correction_open")
        sc.pause(int(rng.integers(8, 15)))
    grasp()
    sc.pause(int(rng.integers(3, 8)))
    sc.move(int(rng.integers(25, 40)), lifted, tag="lift")
    if kind == "hesitant":
        mid = lifted + 0.55 * (above_target - lifted)
        yaw_mid = L["yaw_grasp"] + 0.55 * (L["yaw_place"] - L["yaw_grasp"])
        sc.move(int(rng.integers(30, 45)), mid, yaw=yaw_mid)
        sc.pause(int(rng.integers(15, 30)))  # hesitation mid-carry
        sc.move(int(rng.integers(25, 40)), above_target, yaw=L["yaw_place"])
    else:
        sc.move(int(rng.integers(45, 75)), above_target, yaw=L["yaw_place"])
    if kind == "hold_end":
        sc.pause(int(rng.integers(5, 15)))
        return sc
    sc.move(int(rng.integers(25, 40)), target)
    sc.pause(int(rng.integers(10, 20)) if kind == "hesitant" else int(rng.integers(3, 8)))
    release()
    sc.pause(int(rng.integers(2, 6)))
    sc.move(int(rng.integers(25, 40)), target + [0, 0, L["retreat_h"]])
    sc.pause(int(rng.integers(3, 15)))
    return sc


def _render(sc: _Script, layout: dict) -> dict:
    """Clean per-frame site pose, finger joint, command and the ground truth of a script."""
    n = sc.n_frames
    pos = np.zeros((n, 3))
    yaw = np.zeros(n)
    finger = np.zeros(n)
    command = np.zeros(n)
    held = np.zeros(n, dtype=bool)
    gt = {k: [] for k in ("grasp", "detach", "release", "land", "missed_grasp")}
    corrections: list[list[int]] = []
    phases: list[list[int]] = []

    cur_pos = layout["home"].astype(float).copy()
    cur_yaw = float(layout["yaw0"])
    cur_command = COMMAND_OPEN
    ramps: list[tuple[int, float, int]] = []  # (first moving frame, target, length)
    t = 0
    for step in sc.steps:
        m = step["n"]
        frames = slice(t, t + m)
        if step["kind"] in ("move", "slow"):
            fraction = _min_jerk(m)
            target_yaw = cur_yaw if step["yaw"] is None else float(step["yaw"])
            pos[frames] = cur_pos + fraction[:, None] * (step["pos"] - cur_pos)
            yaw[frames] = cur_yaw + fraction * (target_yaw - cur_yaw)
            cur_pos, cur_yaw = step["pos"].copy(), target_yaw
            phases.append([t, t + m, PHASE_CODES[step["kind"]]])
            if step["tag"] == "lift":
                gt["detach"].append(t)
        else:
            pos[frames] = cur_pos
            yaw[frames] = cur_yaw
            if phases and phases[-1][2] == PHASE_CODES["pause"] and phases[-1][1] == t:
                phases[-1][1] = t + m
            else:
                phases.append([t, t + m, PHASE_CODES["pause"]])
        if step["kind"] == "grip":
            cur_command = step["command"]
            ramps.append((t + 1, step["finger"], step["ramp"]))
            tag = step["tag"]
            if tag in ("grasp", "missed_grasp", "release"):
                gt[tag].append(t)
            if tag == "release":
                gt["land"].append(t + 1 + step["ramp"])
            if tag == "correction_close":
                corrections.append([t + 1, -1])
            if tag == "correction_open":
                # The last closing frame falls in the open command run and is masked, so the
                # opening interval starts at t + 1.
                corrections[-1][1] = t + 1
        command[frames] = cur_command
        if step["kind"] == "grip" and step.get("hold_object") is not None:
            # The object is held from the end of the closing and free from the release start.
            holding = bool(step["hold_object"])
            held[(t + 1 + step["ramp"]) if holding else (t + 1) :] = holding
        t += m

    # Fingers: each command change starts a rate-limited ramp one frame later (the action of
    # frame t acts after observation t); a ramp runs until it ends or the next one starts, so
    # a command flipped back at once still moves the fingers on the flip frame.
    current, ramp = FINGER_OPEN, None
    pending = list(ramps)
    for j in range(n):
        if pending and pending[0][0] == j:
            first, target, length = pending.pop(0)
            weights = 0.6 + np.sin(np.pi * (np.arange(length) + 0.5) / length)
            # Eased, every step well above the labeller's 1e-4 per-frame threshold.
            ramp = (first, current, target, np.cumsum(weights) / weights.sum())
        if ramp is not None:
            first, origin, target, done = ramp
            k = j - first
            current = origin + done[min(k, len(done) - 1)] * (target - origin)
        finger[j] = current
    return dict(
        pos=pos,
        yaw=yaw,
        finger=finger,
        command=command,
        held=held,
        gt={k: np.array(v, dtype=np.int64) for k, v in gt.items()},
        corrections=np.array(corrections, dtype=np.int64).reshape(-1, 2),
        phases=np.array(phases, dtype=np.int64).reshape(-1, 3),
    )


def _smooth_noise(
    rng: np.random.Generator, n: int, dims: int, amplitude: float, frequencies=(0.3, 0.7, 1.3)
) -> np.ndarray:
    """Low-frequency tremor: a sum of sinusoids (Hz) with random phases, peak ~ amplitude."""
    t = np.arange(n) * DT
    out = np.zeros((n, dims))
    for f in frequencies:
        phase = rng.uniform(0, 2 * np.pi, size=dims)
        weight = rng.uniform(0.5, 1.0, size=dims)
        out += weight * np.sin(2 * np.pi * f * t[:, None] + phase)
    return amplitude * out / len(frequencies)


def make_synthetic_demo(
    rng: np.random.Generator,
    *,
    n_frames: int | None = None,
    kind: str = "pick_place",
    noise: float = 1e-4,
    tremor: float = 3e-4,
    gripper_noise: float = 5e-6,
) -> dict:
    """One scripted Panda demonstration at 20 Hz with known event frames.

    Parameters
    ----------
    rng: the random generator (the demo is a deterministic function of its state).
    n_frames: total length; None keeps the script's natural length (about 180-400 frames,
        capped at :data:`MAX_NATURAL_FRAMES`).
        The flexible steps (moves and pauses) are stretched or shrunk to fit; gripper actions
        keep their length.
    kind: one of :data:`KINDS`: ``pick_place`` (move above the object, slow careful descent,
        pause, close over ~10 frames, lift, carry, lower, open, retreat), ``hesitant`` (the
        same with a pause halfway down and one mid-carry), ``correction`` (a brief close and
        immediate re-open without moving before the real grasp), ``regrasp`` (close fully on
        nothing beside the object, re-open, shift onto it, grasp) and ``hold_end`` (pick and
        carry, the demo ends holding).
    noise: standard deviation of white noise on the end-effector position (m).
    tremor: amplitude of the low-frequency tremor of the end-effector (m).
    gripper_noise: standard deviation of white noise on the finger joints (m); keep it well
        below the labeller's 1e-4 per-frame change threshold.

    Returns
    -------
    A dict of numpy arrays, ``T`` frames:
    ``eef_pos (T,3)`` m (grip site, = ``robot0_eef_pos``), ``eef_quat (T,4)`` xyzw (hand body,
    = ``robot0_eef_quat``), ``robot0_eef_quat_site (T,4)`` xyzw, ``gripper_qpos (T,2)`` m
    (left ~ +0.04 open, right = -left), ``gripper_command (T,)`` (-1 open, +1 closed),
    ``joint_pos`` = ``robot0_joint_pos (T,7)`` rad, ``object (T,14)``
    (``[obj_to_eef_pos(3), obj_to_eef_quat(4), obj_pos(3), obj_quat(4)]``, the object's pose in
    the grip-site frame then in the world, xyzw), ``actions (T,7)`` (absolute world-frame
    targets ``[pos(3), axis-angle(3) of the grip site, gripper command]``), ``states (T,32)``
    (a placeholder flat state), ``rewards (T,)``, ``dones (T,)``, the ground truth ``gt_*``
    described in the module docstring, ``kind`` and ``dt``.
    """
    if kind not in KINDS:
        raise ValueError(f"unknown synthetic demo kind {kind!r}; choose one of {', '.join(KINDS)}")
    layout = _sample_layout(rng)
    script = _script_for(kind, rng, layout)
    if n_frames is None and script.n_frames > MAX_NATURAL_FRAMES:
        n_frames = MAX_NATURAL_FRAMES
    script.fit(n_frames)
    clean = _render(script, layout)
    n = script.n_frames

    tilt = _smooth_noise(rng, n, 1, 0.02)[:, 0]
    site_quat = _site_quat(clean["yaw"], tilt)
    hand_quat = _quat_mul(site_quat, np.broadcast_to(SITE_TO_HAND, site_quat.shape))
    tremor_xyz = _smooth_noise(rng, n, 3, tremor)
    eef_pos = clean["pos"] + tremor_xyz + rng.normal(0.0, noise, size=(n, 3))

    left = clean["finger"] + rng.normal(0.0, gripper_noise, size=n)
    right = -clean["finger"] + rng.normal(0.0, gripper_noise, size=n)
    gripper_qpos = np.stack([left, right], axis=1)

    # Object: at rest, carried rigidly by the grip site while held, at rest again after.
    obj_pos = np.zeros((n, 3))
    obj_quat = np.zeros((n, 4))
    cur_pos = layout["obj"].copy()
    cur_quat = _quat_from_axis_angle(np.array([0.0, 0.0, 1.0]), np.array(layout["yaw0"] * 0.5))
    rel_pos = rel_quat = None
    site_pos_clean = clean["pos"] + tremor_xyz
    for t in range(n):
        if clean["held"][t]:
            if rel_pos is None:
                inv = _quat_conj(site_quat[t])
                rel_pos = _rotate(inv, cur_pos - site_pos_clean[t])
                rel_quat = _quat_mul(inv, cur_quat)
            cur_pos = site_pos_clean[t] + _rotate(site_quat[t], rel_pos)
            cur_quat = _quat_mul(site_quat[t], rel_quat)
        else:
            rel_pos = rel_quat = None
        obj_pos[t], obj_quat[t] = cur_pos, cur_quat
    obj_quat /= np.linalg.norm(obj_quat, axis=1, keepdims=True)
    inv_site = _quat_conj(site_quat)
    obj_to_eef_pos = _rotate(inv_site, obj_pos - eef_pos)
    obj_to_eef_quat = _quat_mul(inv_site, obj_quat)
    obj_to_eef_quat *= np.where(obj_to_eef_quat[:, 3:4] < 0, -1.0, 1.0)
    obj = np.concatenate([obj_to_eef_pos, obj_to_eef_quat, obj_pos, obj_quat], axis=1)

    # Joints: home plus a fixed linear response to the end-effector displacement and yaw, plus
    # a slow wander; plausible, smooth, not kinematically exact.
    response = rng.normal(0.0, 1.0, size=(7, 4)) * np.array([1.2, 1.2, 1.2, 0.3])
    response[6, 3] = 1.0
    displacement = np.concatenate([clean["pos"] - layout["home"], (clean["yaw"] - layout["yaw0"])[:, None]], axis=1)
    joint_pos = PANDA_HOME + displacement @ response.T + _smooth_noise(rng, n, 7, 0.01, frequencies=(0.1, 0.25))

    # Actions: the next frame's clean site pose (the controller's absolute target).
    nxt = np.minimum(np.arange(n) + 1, n - 1)
    actions = np.concatenate(
        [clean["pos"][nxt], _quat_to_axis_angle(site_quat[nxt]), clean["command"][:, None]], axis=1
    )

    finger_vel = np.zeros((n, 2))
    finger_vel[1:] = np.diff(gripper_qpos, axis=0) / DT
    joint_vel = np.zeros((n, 7))
    joint_vel[1:] = np.diff(joint_pos, axis=0) / DT
    obj_vel = np.zeros((n, 6))
    obj_vel[1:, :3] = np.diff(obj_pos, axis=0) / DT
    obj_quat_wxyz = obj_quat[:, [3, 0, 1, 2]]
    states = np.concatenate(
        [np.arange(n)[:, None] * DT, joint_pos, gripper_qpos, obj_pos, obj_quat_wxyz, joint_vel, finger_vel, obj_vel],
        axis=1,
    )

    gt = clean["gt"]
    rewards = np.zeros(n)
    if gt["land"].size:
        rewards[gt["land"][-1] :] = 1.0
    dones = np.zeros(n, dtype=np.int64)
    dones[-1] = 1

    return {
        "eef_pos": eef_pos,
        "eef_quat": hand_quat,
        "robot0_eef_quat_site": site_quat,
        "gripper_qpos": gripper_qpos,
        "gripper_command": clean["command"].copy(),
        "joint_pos": joint_pos,
        "robot0_joint_pos": joint_pos,
        "object": obj,
        "actions": actions,
        "states": states,
        "rewards": rewards,
        "dones": dones,
        "gt_grasp": gt["grasp"],
        "gt_detach": gt["detach"],
        "gt_release": gt["release"],
        "gt_land": gt["land"],
        "gt_missed_grasp": gt["missed_grasp"],
        "gt_corrections": clean["corrections"],
        "gt_phases": clean["phases"],
        "kind": kind,
        "dt": DT,
    }


def synthetic_workflow(demo: dict) -> list[tuple[str, int, int]]:
    """The pick-and-place workflow of a synthetic demo as ``(primitive, subtask, frame)`` events:
    subtask 0 grasp + detach, subtask 1 release + land, at the ground-truth frames (what a
    perfect VLM would answer on this demo; ``hold_end`` demos have no land and release at
    their last frame)."""
    n = len(demo["eef_pos"])
    grasp = int(demo["gt_grasp"][0])
    detach = int(demo["gt_detach"][0])
    events = [("grasp", 0, grasp), ("detach", 0, detach)]
    if demo["gt_release"].size:
        events += [("release", 1, int(demo["gt_release"][0])), ("land", 1, int(demo["gt_land"][0]))]
    else:
        events += [("release", 1, n - 1)]
    return events


#: The dataset key of each observation and the synthetic demo's field that holds it.
DEMO_FIELD_OF_KEY = {
    "object": "object",
    "robot0_eef_pos": "eef_pos",
    "robot0_eef_quat": "eef_quat",
    "robot0_eef_quat_site": "robot0_eef_quat_site",
    "robot0_gripper_qpos": "gripper_qpos",
    "robot0_joint_pos": "robot0_joint_pos",
}
GT_ATTRS = ("gt_grasp", "gt_detach", "gt_release", "gt_land", "gt_missed_grasp", "gt_corrections", "gt_phases")


def write_synthetic_dataset(
    path,
    n_demos: int = 10,
    seed: int = 0,
    kinds=("pick_place", "hesitant", "correction", "regrasp"),
    n_frames: int | None = None,
    **demo_options,
) -> Path:
    """Write ``n_demos`` synthetic demos to a robomimic-format HDF5 file; returns its path.

    Demo ``i`` has kind ``kinds[i % len(kinds)]`` and its own generator spawned from ``seed``,
    so the file's content is a deterministic function of the arguments. Layout (DESIGN.md
    section 5): ``data/demo_i/{obs/<key>, actions, states, rewards, dones}``, ``data`` attrs
    ``total`` and ``env_args`` (JSON), demo attrs ``num_samples``, ``model_file`` and the ground
    truth (``gt_grasp``, ``gt_detach``, ``gt_release``, ``gt_land``, ``gt_missed_grasp``,
    ``gt_corrections``, ``gt_phases``, ``kind``), ``mask/train`` and ``mask/valid`` (byte
    strings such as ``b"demo_0"``; every 10th demo, at least one when there are two or more, is
    a validation demo). Written by the scripted demos' :class:`keypose.sim.writer.DatasetWriter`
    (which adds ``next_obs`` and the generator record), so a failure leaves any existing file
    untouched.
    """
    if n_demos < 1:
        raise ValueError(f"n_demos must be >= 1, got {n_demos}")
    kinds = tuple(kinds)
    for kind in kinds:
        if kind not in KINDS:
            raise ValueError(f"unknown synthetic demo kind {kind!r}; choose from {', '.join(KINDS)}")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    children = np.random.SeedSequence(seed).spawn(n_demos)
    names = [f"demo_{i}" for i in range(n_demos)]
    valid = [name for i, name in enumerate(names) if i % 10 == 9]
    if not valid and n_demos >= 2:
        valid = [names[-1]]

    from .writer import DatasetWriter

    info = {"generator": "keypose.sim.synthetic", "seed": int(seed), "kinds": list(kinds)}
    with DatasetWriter(path, ENV_ARGS, info) as writer:
        for i in range(n_demos):
            demo = make_synthetic_demo(
                np.random.default_rng(children[i]), n_frames=n_frames, kind=kinds[i % len(kinds)], **demo_options
            )
            attrs = {"kind": demo["kind"], **{key: np.asarray(demo[key], dtype=np.int64) for key in GT_ATTRS}}
            writer.add_demo(
                obs={key: np.asarray(demo[source], dtype=np.float64) for key, source in DEMO_FIELD_OF_KEY.items()},
                actions=demo["actions"].astype(np.float64),
                states=demo["states"].astype(np.float64),
                rewards=demo["rewards"].astype(np.float64),
                dones=demo["dones"].astype(np.int64),
                model_file=MODEL_FILE_PLACEHOLDER,
                attrs=attrs,
            )
        writer.close(valid=valid)
    return path
