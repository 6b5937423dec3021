"""robosuite environments for the scripted demonstrations (DESIGN section 6).

Every environment made here uses absolute world-frame operational-space control: the 7-D action is
``[x, y, z, axis-angle(3), gripper]`` for the gripper's ``grip_site`` in the world frame, not
clipped, with the gripper command -1 open and +1 closed. Quaternions are ``xyzw`` (robosuite's
order) everywhere.
"""

from __future__ import annotations

import copy
import logging
import os
import warnings
from dataclasses import dataclass

import numpy as np

from ..errors import KeyposeError


class SimError(KeyposeError):
    """A simulation could not be set up or driven (bad task, robot, env_args or state)."""


@dataclass(frozen=True)
class TaskSpec:
    """What the generator needs to know about one robosuite task."""

    name: str  # the keypose name: "can" or "square"
    env_name: str  # the robosuite class
    object_name: str  # the manipulated object, as robosuite names it
    horizon: int  # the evaluation horizon in 20 Hz steps


TASKS = {
    "can": TaskSpec("can", "PickPlaceCan", "Can", 400),
    "square": TaskSpec("square", "NutAssemblySquare", "SquareNut", 400),
}
_BY_ENV_NAME = {spec.env_name: spec for spec in TASKS.values()}

#: Arms the generator runs with; Panda is the source robot of the datasets.
ROBOTS = ("Panda", "Kinova3", "UR5e")
#: Control rate of the demonstrations (DESIGN section 3).
CONTROL_FREQ = 20
DT = 1.0 / CONTROL_FREQ

#: Observation keys written to datasets (the policy's 23-D observation, keypose.layout, takes four);
#: ``object`` is robosuite's 14-D ``object-state``.
ROBOT_OBS_KEYS = (
    "robot0_eef_pos",
    "robot0_eef_quat",
    "robot0_eef_quat_site",
    "robot0_gripper_qpos",
    "robot0_joint_pos",
)
DATASET_OBS_KEYS = ("object",) + ROBOT_OBS_KEYS


def task_spec(task: str) -> TaskSpec:
    """The :class:`TaskSpec` of a keypose task name ("can", "square") or a robosuite env name."""
    if task in _BY_ENV_NAME:
        return _BY_ENV_NAME[task]
    key = str(task).lower()
    if key in TASKS:
        return TASKS[key]
    raise SimError(f"unknown task {task!r}; choose one of {', '.join(TASKS)}")


class _ErrorsOnly(logging.Filter):
    def filter(self, record: logging.LogRecord) -> bool:
        return record.levelno >= logging.ERROR


def import_robosuite():
    """Import robosuite with its log noise turned down; a clear error when it is missing.

    robosuite's start-up warnings (no private macro file, robosuite_models, mink) say nothing to
    a user of this tool: only its errors pass, unless KEYPOSE_VERBOSE is set (`keypose
    --verbose`). The filter sits on robosuite's logger before the import, so it also holds in
    worker processes, which import robosuite themselves."""
    if not os.environ.get("KEYPOSE_VERBOSE"):
        warnings.filterwarnings("ignore", module=r"robosuite(\..*)?")
        logger = logging.getLogger("robosuite_logs")
        if not any(isinstance(f, _ErrorsOnly) for f in logger.filters):
            logger.addFilter(_ErrorsOnly())
    try:
        import robosuite
    except ImportError as error:  # pragma: no cover - depends on the installation
        raise SimError(
            f"robosuite is needed for simulation but cannot be imported ({error}); pip install 'keypose[sim]'"
        ) from error
    return robosuite


def controller_config(robot: str) -> dict:
    """The robot's default composite controller with the arm set to absolute world-frame OSC."""
    import_robosuite()
    from robosuite.controllers import load_composite_controller_config

    config = load_composite_controller_config(controller="BASIC", robot=robot)
    arm = config["body_parts"]["right"]
    if arm.get("type") != "OSC_POSE":
        raise SimError(f"robot {robot}: expected an OSC_POSE arm controller, got {arm.get('type')}")
    arm["input_type"] = "absolute"
    arm["input_ref_frame"] = "world"
    # These robots have a fixed base and one arm; the other parts would only raise warnings.
    config["body_parts"] = {"right": arm}
    return config


def env_kwargs(
    task: str,
    robot: str = "Panda",
    gripper: str | None = "PandaGripper",
    render: bool = False,
    camera: str = "agentview",
    size: int = 256,
) -> dict:
    """robosuite keyword arguments of a generator environment (JSON-serialisable).

    ``gripper="default"`` (or None) keeps the robot's own gripper (Robotiq85 on Kinova3 and UR5e);
    the default mounts the Panda gripper on every arm so that only the arm differs.
    """
    spec = task_spec(task)
    if robot not in ROBOTS:
        raise SimError(f"unknown robot {robot!r}; choose one of {', '.join(ROBOTS)}")
    kwargs = {
        "robots": [robot],
        "controller_configs": controller_config(robot),
        "control_freq": CONTROL_FREQ,
        "horizon": spec.horizon,
        "has_renderer": False,
        "has_offscreen_renderer": bool(render),
        "use_camera_obs": False,
        "use_object_obs": True,
        "reward_shaping": False,
        "ignore_done": True,
        "hard_reset": False,
        "camera_names": camera,
        "camera_heights": int(size),
        "camera_widths": int(size),
        "camera_depths": False,
    }
    if gripper not in (None, "default"):
        kwargs["gripper_types"] = gripper
    return kwargs


def make_env(
    task: str,
    robot: str = "Panda",
    gripper: str | None = "PandaGripper",
    seed: int | None = None,
    render: bool = False,
    camera: str = "agentview",
    size: int = 256,
):
    """A robosuite environment for ``task`` with absolute world-frame OSC at 20 Hz.

    The model is kept across resets (``hard_reset=False``). ``env.keypose_env_args`` holds
    robomimic's ``env_args`` dictionary that recreates it (:func:`env_from_args`).
    """
    spec = task_spec(task)
    kwargs = env_kwargs(spec.name, robot, gripper, render=render, camera=camera, size=size)
    env = _make(spec.env_name, kwargs, seed)
    import robosuite

    env.keypose_env_args = {
        "env_name": spec.env_name,
        "env_version": robosuite.__version__,
        "type": 1,
        "env_kwargs": kwargs,
    }
    return env


def _make(env_name: str, kwargs: dict, seed: int | None):
    suite = import_robosuite()
    try:
        return suite.make(env_name, seed=seed, **kwargs)
    except Exception as error:  # robosuite raises many kinds; say which environment failed
        raise SimError(
            f"cannot create robosuite environment {env_name} "
            f"(robots={kwargs.get('robots')}): {type(error).__name__}: {error}"
        ) from error


def env_from_args(
    env_args: dict, render: bool = False, camera: str | None = None, size: int | None = None, seed: int | None = None
):
    """Recreate the environment that a dataset's ``env_args`` describes (ours or robomimic's).

    With ``render`` the offscreen renderer is switched on; ``camera`` and ``size`` override the
    stored camera settings. A controller configuration this robosuite cannot read (robomimic files
    from robosuite 1.4) is dropped with a warning when ``render`` is set, since replaying saved
    states needs no controller.
    """
    if not isinstance(env_args, dict) or "env_name" not in env_args:
        raise SimError("env_args: expected a JSON object with 'env_name' and 'env_kwargs'")
    env_name = env_args["env_name"]
    kwargs = copy.deepcopy(env_args.get("env_kwargs", {}))
    kwargs.pop("env_name", None)
    kwargs["has_renderer"] = False
    kwargs["has_offscreen_renderer"] = bool(render)
    kwargs["use_camera_obs"] = False
    if camera is not None:
        kwargs["camera_names"] = camera
    if size is not None:
        kwargs["camera_heights"] = int(size)
        kwargs["camera_widths"] = int(size)
    try:
        env = _make(env_name, kwargs, seed)
    except SimError:
        if not render or "controller_configs" not in kwargs:
            raise
        warnings.warn(
            f"env_args of {env_name}: the stored controller configuration is not "
            "usable with this robosuite; replaying states with the default controller"
        )
        kwargs.pop("controller_configs")
        env = _make(env_name, kwargs, seed)
    env.keypose_env_args = copy.deepcopy(env_args)
    return env


def reseed(env, seed: int) -> None:
    """Reseed the environment's generator in place.

    NutAssembly's placement sampler keeps a reference to the Generator it was built with, so the
    Generator object must stay the same; only its state is replaced.
    """
    env.rng.bit_generator.state = np.random.default_rng(seed).bit_generator.state


def reset(env, seed: int | None = None) -> dict:
    """Reset (reseeding first when ``seed`` is given) and return :func:`observe`'s observation."""
    if seed is not None:
        reseed(env, seed)
    env.reset()
    return observe(env)


def observe(env) -> dict:
    """The dataset observation of the current simulator state.

    The derived quantities are recomputed from the state (``mj_forward``) and every observable is
    refreshed twice, so the observation is a function of ``get_state(env)`` alone: resetting to a
    saved state reproduces it. This also fills the object-relative part of ``object-state``, which
    robosuite leaves at zero right after ``reset()`` and computes one update late otherwise.
    """
    env.sim.forward()
    # robosuite computes the object-relative sensors from the observation cache, some of whose
    # entries (the object's own pose) are refreshed later in the same pass; a second pass makes
    # every entry current.
    env._update_observables(force=True)
    raw = env._get_observations(force_update=True)
    obs = {"object": np.asarray(raw["object-state"], dtype=np.float64).copy()}
    for key in ROBOT_OBS_KEYS:
        obs[key] = np.asarray(raw[key], dtype=np.float64).copy()
    return obs


def get_state(env) -> np.ndarray:
    """The flattened MuJoCo state ``[time, qpos, qvel]`` (robomimic's ``states``)."""
    return np.asarray(env.sim.get_state().flatten(), dtype=np.float64)


def set_state(env, state: np.ndarray) -> None:
    """Put the simulator in a saved flattened state and recompute derived quantities."""
    state = np.asarray(state, dtype=np.float64)
    expected = 1 + env.sim.model.nq + env.sim.model.nv
    if state.shape != (expected,):
        raise SimError(
            f"state has shape {state.shape}, but this model needs ({expected},) "
            f"(1 + nq {env.sim.model.nq} + nv {env.sim.model.nv})"
        )
    env.sim.set_state_from_flattened(state)
    env.sim.forward()


def load_model_xml(env, xml: str) -> None:
    """Reload the environment from a dataset's ``model_file`` XML (robomimic's reset_to)."""
    try:
        env.reset_from_xml_string(env.edit_model_xml(xml))
    except Exception as error:
        raise SimError(f"cannot load the stored model_file: {type(error).__name__}: {error}") from error


def check_success(env) -> bool:
    return bool(env._check_success())
