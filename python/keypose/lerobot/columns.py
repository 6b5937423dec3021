"""Column maps: which columns of a LeRobot dataset hold the end-effector pose, the gripper and
the rest (docs/formats.md, "LeRobot datasets")."""

from __future__ import annotations

import dataclasses
import json
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import DatasetError

#: Rotation conventions of the end-effector orientation column.
ROTATIONS = ("quat_xyzw", "quat_wxyz", "axis_angle")
_COLUMN = re.compile(r"^\s*([^\[\]]+?)\s*(?:\[\s*(-?\d*)\s*(?::\s*(-?\d*)\s*)?\])?\s*$")


@dataclass(frozen=True)
class Column:
    """A feature, or a range of its entries: ``observation.state``, ``action[-1]``,
    ``observation.state[3:7]`` (Python's slice rules)."""

    feature: str
    start: int | None = None
    stop: int | None = None
    single: bool = False  # ``name[i]``: one entry

    @classmethod
    def parse(cls, text: str, where: str) -> "Column":
        match = _COLUMN.match(str(text))
        if not match:
            raise DatasetError(
                f"{where}: {text!r} is not a column; write FEATURE, FEATURE[i] "
                "or FEATURE[a:b], e.g. observation.state[0:3]"
            )
        feature, start, stop = match.groups()
        bracket = "[" in str(text)
        if bracket and stop is None and start in (None, ""):
            raise DatasetError(f"{where}: {text!r} has an empty index")
        single = bracket and stop is None and ":" not in str(text)
        to_int = lambda v: int(v) if v not in (None, "") else None  # noqa: E731
        return cls(feature, to_int(start), to_int(stop), single)

    def indices(self, width: int, where: str) -> np.ndarray:
        """The entries of a feature ``width`` wide that this column takes."""
        if self.single:
            if not -width <= self.start < width:
                raise DatasetError(
                    f"{where}: index {self.start} is outside {self.feature!r}, which has {width} entries"
                )
            return np.array([self.start % width])
        taken = np.arange(width)[self.start : self.stop]
        if not len(taken):
            raise DatasetError(f"{where}: {self} selects no entry of {self.feature!r} ({width} entries)")
        return taken

    def __str__(self) -> str:
        if self.single:
            return f"{self.feature}[{self.start}]"
        if self.start is None and self.stop is None:
            return self.feature
        return f"{self.feature}[{'' if self.start is None else self.start}:{'' if self.stop is None else self.stop}]"


@dataclass(frozen=True)
class ColumnMap:
    """Which columns of a LeRobot dataset hold what the labeller and the trainers read.

    ``eef_pos`` (3 entries, m, world frame), ``eef_rot`` (the orientation in the convention
    ``rotation``: ``quat_xyzw``, ``quat_wxyz`` or ``axis_angle``), ``gripper`` (2 entries: the
    finger joints, or 1 entry mapped to the opening width in metres as
    ``gripper_scale * value + gripper_offset``). Optional: ``gripper_command`` (1 entry; closed
    where it is above ``command_threshold``, or below it with ``command_closed="below"``),
    ``joint_pos``, ``object`` (robosuite's 14-D object state), ``actions`` (7-D absolute
    ``[pos, axis-angle, gripper]``) and ``actions_abs10`` (10-D ``[pos, r6d, gripper]``) for
    policy training.
    """

    eef_pos: str
    eef_rot: str
    gripper: str
    rotation: str = "quat_xyzw"
    gripper_scale: float = 1.0
    gripper_offset: float = 0.0
    gripper_command: str | None = None
    command_threshold: float = 0.0
    command_closed: str = "above"
    joint_pos: str | None = None
    object: str | None = None
    actions: str | None = None
    actions_abs10: str | None = None

    COLUMNS = ("eef_pos", "eef_rot", "gripper", "gripper_command", "joint_pos", "object", "actions", "actions_abs10")

    def __post_init__(self) -> None:
        where = "column map"
        for name in self.COLUMNS:
            value = getattr(self, name)
            if value is not None:
                Column.parse(value, f"{where}: {name}")
        if self.rotation not in ROTATIONS:
            raise DatasetError(f"{where}: rotation must be one of {', '.join(ROTATIONS)}, got {self.rotation!r}")
        if self.command_closed not in ("above", "below"):
            raise DatasetError(f"{where}: command_closed must be 'above' or 'below', got {self.command_closed!r}")
        for name in ("gripper_scale", "gripper_offset", "command_threshold"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not np.isfinite(value):
                raise DatasetError(f"{where}: {name} must be a finite number, got {value!r}")
        if self.gripper_scale == 0:
            raise DatasetError(f"{where}: gripper_scale must not be 0")

    def column(self, name: str) -> Column | None:
        value = getattr(self, name)
        return None if value is None else Column.parse(value, f"column map: {name}")

    def features(self) -> list[str]:
        """The dataset features this map reads."""
        return list(dict.fromkeys(self.column(n).feature for n in self.COLUMNS if getattr(self, n)))

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    def replace(self, **changes) -> "ColumnMap":
        """A copy with some entries changed (checked as :meth:`from_dict` checks)."""
        return ColumnMap.from_dict({**self.to_dict(), **changes})

    @classmethod
    def from_dict(cls, values: dict, where: str = "column map") -> "ColumnMap":
        if not isinstance(values, dict):
            raise DatasetError(f"{where}: expected a JSON object, got {type(values).__name__}")
        required = [f.name for f in dataclasses.fields(cls) if f.default is dataclasses.MISSING]
        missing = [name for name in required if name not in values]
        if missing:
            raise DatasetError(
                f"{where}: missing {', '.join(missing)} (the columns of the "
                "end-effector position, orientation and gripper)"
            )
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise DatasetError(
                f"{where}: unknown entr{'y' if len(unknown) == 1 else 'ies'} "
                f"{', '.join(unknown)}; known: {', '.join(sorted(known))}"
            )
        try:
            return cls(**values)
        except DatasetError as error:
            raise DatasetError(f"{where}: {str(error).removeprefix('column map: ')}") from None

    @classmethod
    def load(cls, spec: "ColumnMap | dict | str | Path | None") -> "ColumnMap | None":
        """A map from a :class:`ColumnMap`, a dict, a preset name (:data:`COLUMN_MAP_PRESETS`) or
        a JSON file; None stays None (the reader then picks the preset the features fit)."""
        if spec is None or isinstance(spec, ColumnMap):
            return spec
        if isinstance(spec, dict):
            return cls.from_dict(spec)
        text = str(spec)
        if text in COLUMN_MAP_PRESETS:
            return COLUMN_MAP_PRESETS[text]
        path = Path(text)
        if not path.is_file():
            raise DatasetError(
                f"column map {text!r}: neither a preset ({', '.join(COLUMN_MAP_PRESETS)}) nor a JSON file"
            )
        try:
            values = json.loads(path.read_text())
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as error:
            raise DatasetError(f"{path}: not a readable JSON column map ({error})") from None
        return cls.from_dict(values, str(path))


#: Layouts of common LeRobot datasets.
#: ``robomimic``: a feature per robomimic observation key (``observation.robot0_eef_pos`` ...),
#: ``action`` robosuite's 7-D action (the layout of ``benchmarks/lerobot_roundtrip.py``).
#: ``libero``: LIBERO's LeRobot conversions (openpi's and others): ``observation.state`` 8-D
#: ``[eef_pos(3), axis-angle(3), finger joints(2)]``, ``action`` 7-D with the gripper command
#: last (-1 open, +1 closed).
COLUMN_MAP_PRESETS = {
    "robomimic": ColumnMap(
        eef_pos="observation.robot0_eef_pos",
        eef_rot="observation.robot0_eef_quat",
        gripper="observation.robot0_gripper_qpos",
        gripper_command="action[-1]",
        joint_pos="observation.robot0_joint_pos",
        object="observation.object",
        actions="action",
        actions_abs10="action_abs10",
    ),
    "libero": ColumnMap(
        eef_pos="observation.state[0:3]",
        eef_rot="observation.state[3:6]",
        rotation="axis_angle",
        gripper="observation.state[6:8]",
        gripper_command="action[-1]",
    ),
}


def to_xyzw(values: np.ndarray, rotation: str, where: str) -> np.ndarray:
    """(T, 4) xyzw quaternions of an orientation column in the convention ``rotation``."""
    expected = 3 if rotation == "axis_angle" else 4
    if values.shape[1] != expected:
        raise DatasetError(f"{where}: {rotation} needs {expected} entries, the column has {values.shape[1]}")
    if rotation == "quat_wxyz":
        return np.ascontiguousarray(values[:, [1, 2, 3, 0]])
    if rotation == "axis_angle":
        from scipy.spatial.transform import Rotation

        return Rotation.from_rotvec(values).as_quat() if len(values) else np.zeros((0, 4))
    return values
