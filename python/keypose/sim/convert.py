"""Raw robosuite recordings (states and actions, no observations) to robomimic datasets.

robosuite's own collection script writes ``data/demo_N/states`` (flattened MuJoCo states, the
state before each action) and ``actions``, with the environment and its controller in the
``data`` attributes ``env`` and ``env_info``. Replaying each state in robosuite 1.5 gives the
observations the labeller and the policies read (docs/formats.md, "Converted recordings").
"""

from __future__ import annotations

import json
from pathlib import Path

import h5py
import numpy as np

from ..errors import DatasetError
from ..geometry import quat_to_r6d
from ..progress import iterate
from . import env as simenv
from .writer import DatasetWriter


def parse_segment(text: str | None) -> tuple[int, int | None] | None:
    """``"START:END"`` (half-open frames of the recording; either side may be empty) to a
    pair, None for None."""
    if text is None:
        return None
    start, sep, end = str(text).partition(":")
    try:
        first = int(start) if start.strip() else 0
        last = int(end) if end.strip() else None
    except ValueError:
        first = last = -1
    if not sep or first < 0 or (last is not None and last <= first):
        raise DatasetError(f"--segment expects START:END with 0 <= START < END, got {text!r}")
    return first, last


def recording_info(path: Path) -> dict:
    """The recorded environment, robots and controller of a raw robosuite file."""
    with h5py.File(path, "r") as f:
        if "data" not in f:
            raise DatasetError(f"{path}: no 'data' group; not a robosuite recording")
        attrs = f["data"].attrs
        raw = attrs.get("env_info")
        try:
            info = json.loads(raw) if raw is not None else {}
        except (TypeError, json.JSONDecodeError):
            raise DatasetError(f"{path}: data attribute 'env_info' is not JSON") from None
        robots = info.get("robots", "Panda")
        return {
            "env": str(attrs.get("env", info.get("env_name", ""))),
            "robots": [robots] if isinstance(robots, str) else list(robots),
            "controller_configs": info.get("controller_configs"),
            "repository_version": str(attrs.get("repository_version", "")),
            "demos": sorted(
                (n for n in f["data"] if n.startswith("demo_")),
                key=lambda n: int(n.split("_")[1]) if n.split("_")[1].isdigit() else -1,
            ),
        }


#: MuJoCo's joint types (mjtJoint) by their MJCF names; a joint without a type is a hinge.
JOINT_TYPES = {"free": 0, "ball": 1, "slide": 2, "hinge": 3}


def recorded_joints(model_xml: str, where: str) -> list[tuple[str, int]]:
    """(name, MuJoCo joint type) of every joint of a recorded MJCF model, in file order (the
    order of the state's qpos)."""
    import xml.etree.ElementTree as ET

    try:
        root = ET.fromstring(model_xml)
    except ET.ParseError as error:
        raise DatasetError(f"{where}: model_file is not readable MJCF ({error})") from None
    worldbody = root.find("worldbody")
    joints = []
    for element in worldbody.iter() if worldbody is not None else ():
        if element.tag == "freejoint":
            joints.append((element.get("name", ""), JOINT_TYPES["free"]))
        elif element.tag == "joint":
            kind = element.get("type", "hinge")
            if kind not in JOINT_TYPES:
                raise DatasetError(f"{where}: model_file joint {element.get('name')!r} has type {kind!r}")
            joints.append((element.get("name", ""), JOINT_TYPES[kind]))
    return joints


def check_model_layout(model_xml: str, env, env_name: str, where: str) -> list[str]:
    """Refuses a recording whose model orders its joints' types differently from the replay
    model's (the state would be read into the wrong joints even when its size fits); returns
    notes on joints whose names alone differ (robosuite renamed some between versions)."""
    recorded = recorded_joints(model_xml, where)
    model = env.sim.model
    replay = [(model.joint_id2name(j) or "", int(model.jnt_type[j])) for j in range(model.njnt)]
    names = {v: k for k, v in JOINT_TYPES.items()}
    if [t for _, t in recorded] != [t for _, t in replay]:
        k = next((i for i, (a, b) in enumerate(zip(recorded, replay)) if a[1] != b[1]), min(len(recorded), len(replay)))
        got = f"{recorded[k][0]!r} ({names[recorded[k][1]]})" if k < len(recorded) else "nothing"
        want = f"{replay[k][0]!r} ({names[replay[k][1]]})" if k < len(replay) else "nothing"
        raise DatasetError(
            f"{where}: the recording's model has {len(recorded)} joints and {env_name}'s "
            f"{len(replay)}; joint {k} is {got} there and {want} here: pick an "
            f"environment with the recording's layout (--env)"
        )
    return [
        f"joint {k}: recorded {a!r}, replayed {b!r}"
        for k, ((a, _), (b, _)) in enumerate(zip(recorded, replay))
        if a != b
    ]


def _replay_env(env_name: str, robots: list[str]):
    # Observations only: the controller is never stepped, so robosuite's default is fine.
    kwargs = {
        "robots": robots,
        "control_freq": simenv.CONTROL_FREQ,
        "has_renderer": False,
        "has_offscreen_renderer": False,
        "use_camera_obs": False,
        "use_object_obs": True,
        "ignore_done": True,
        "hard_reset": False,
        "reward_shaping": False,
    }
    return simenv._make(env_name, kwargs, seed=0), kwargs


def absolute_actions(obs: dict, command: np.ndarray) -> np.ndarray:
    """(T, 10) absolute world-frame actions ``[pos, r6d, gripper]`` that reach each next
    recorded grip-site pose (the last step holds its pose), with the recorded gripper command."""
    pos = obs["robot0_eef_pos"]
    r6d = quat_to_r6d(obs["robot0_eef_quat_site"])
    following = np.concatenate([np.arange(1, len(pos)), [len(pos) - 1]])
    return np.concatenate([pos[following], r6d[following], command[:, None]], axis=1)


def convert_robosuite(
    raw: str | Path,
    output: str | Path,
    *,
    env_name: str | None = None,
    segment: tuple[int, int | None] | None = None,
    progress: bool = True,
) -> Path:
    """Replays every demo of a raw robosuite recording in robosuite 1.5 and writes a robomimic
    file: observations (eef pose at the grip site and the hand, gripper, joints, the object's
    14-D state), the recorded actions and states, ``actions_abs10`` rebuilt from the replayed
    poses, and ``env_args`` naming the replay environment with the recorded controller.

    ``env_name`` replays in another environment whose model has the recording's layout (e.g.
    ``PickPlaceCan`` for a four-object ``PickPlace`` recording); ``segment`` keeps frames
    ``[start, end)`` of each demo. The recorded model is used only for its layout: a state whose
    size differs from the replay model's is an error naming both, and so is a recorded
    ``model_file`` (MJCF text; robosuite 1.0's file names are not read) whose joint types come
    in another order (joints that were only renamed are listed in the demo's ``renamed_joints``
    attribute).
    """
    raw, output = Path(raw), Path(output)
    if not raw.is_file():
        raise DatasetError(f"{raw}: no such file")
    if output.exists() and output.resolve() == raw.resolve():
        raise DatasetError(f"{output}: refusing to write over the recording")
    info = recording_info(raw)
    name = env_name or info["env"]
    if not name:
        raise DatasetError(f"{raw}: the recording names no environment; pass --env")
    if not info["demos"]:
        raise DatasetError(f"{raw}: the 'data' group holds no demo_N groups")
    env, kwargs = _replay_env(name, info["robots"])
    import robosuite

    env_args = {
        "env_name": name,
        "env_version": robosuite.__version__,
        "type": 1,
        "env_kwargs": {**kwargs, "controller_configs": info["controller_configs"]},
        "converted_from": {
            "file": raw.name,
            "env": info["env"],
            "repository_version": info["repository_version"],
            "segment": list(segment) if segment else None,
        },
    }
    with h5py.File(raw, "r") as f, DatasetWriter(output, env_args, {"converter": "keypose convert robosuite"}) as out:
        for demo in info["demos"]:
            group = f["data"][demo]
            try:
                states = np.asarray(group["states"][()], dtype=np.float64)
                actions = np.asarray(group["actions"][()], dtype=np.float64)
            except KeyError as error:
                raise DatasetError(f"{raw}: {demo}: missing {error}") from None
            if states.ndim != 2 or actions.ndim != 2 or len(states) != len(actions):
                raise DatasetError(
                    f"{raw}: {demo}: states {states.shape} and actions {actions.shape} do not pair up frame for frame"
                )
            first, last = segment or (0, None)
            last = len(states) if last is None else min(last, len(states))
            if first >= last:
                raise DatasetError(f"{raw}: {demo}: segment [{first}, {last}) is empty ({len(states)} frames)")
            states, actions = states[first:last], actions[first:last]
            renamed = []
            model_file = str(group.attrs.get("model_file", ""))
            # robosuite 1.0 stored the name of a model_N.xml file beside the recording, not the XML.
            if model_file.lstrip().startswith("<"):
                renamed = check_model_layout(model_file, env, name, f"{raw}: {demo}")
            rows = []
            for state in iterate(states, desc=f"replaying {demo}", unit="frame", enabled=progress):
                try:
                    simenv.set_state(env, state)
                except simenv.SimError as error:
                    raise DatasetError(
                        f"{raw}: {demo}: {error}: the recording's model differs from "
                        f"{name}'s; pick an environment with its layout (--env)"
                    ) from None
                rows.append(simenv.observe(env))
            obs = {key: np.stack([row[key] for row in rows]) for key in simenv.DATASET_OBS_KEYS}
            out.add_demo(
                obs=obs,
                actions=actions,
                states=states,
                actions_abs10=absolute_actions(obs, actions[:, -1]),
                model_file=env.sim.model.get_xml(),
                attrs={"source_demo": demo, "source_start": first, "renamed_joints": json.dumps(renamed)},
            )
        return out.close(valid_fraction=0.0)
