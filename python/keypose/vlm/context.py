"""The task context the prompt is filled from: what the task is and which entities exist.

A context is a small JSON file that a user can copy and edit::

    {"task": "square",
     "description": "The robot picks up the square nut by its handle and fits it over the peg.",
     "robot": "robot", "objects": ["nut"], "surfaces": ["table", "peg"],
     "aliases": {"gripper": "robot", "square nut": "nut"},
     "notes": "optional extra instructions appended to the prompt"}

``objects`` are what the robot moves; ``surfaces`` what they rest on, touch or go into. Every
entity that a VLM answer names must be one of ``robot``, ``objects`` and ``surfaces``, or an alias
of one (matched without regard to case or surrounding spaces). Contexts of the shipped tasks live
in ``keypose/vlm/contexts/``.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

from ..errors import WorkflowError
from ..workflow import read_json_file

#: Tasks whose context ships with the package.
SHIPPED_CONTEXTS = ("can", "square")

_FIELDS = ("task", "description", "robot", "objects", "surfaces", "aliases", "notes")


def _name(text: str) -> str:
    return " ".join(text.strip().lower().split())


@dataclass
class TaskContext:
    """What the VLM is told about a task, and the entity names its answer may use."""

    description: str
    objects: list[str]
    surfaces: list[str]
    robot: str = "robot"
    task: str | None = None
    aliases: dict[str, str] = field(default_factory=dict)
    notes: str = ""

    def __post_init__(self) -> None:
        where = f"task context {self.task or ''}".rstrip()
        if not isinstance(self.description, str) or not self.description.strip():
            raise WorkflowError(f"{where}: 'description' must be a non-empty string")
        for key in ("objects", "surfaces"):
            value = getattr(self, key)
            if not (isinstance(value, list) and all(isinstance(v, str) and v.strip() for v in value)):
                raise WorkflowError(f"{where}: '{key}' must be a list of names")
        if not self.objects:
            raise WorkflowError(f"{where}: 'objects' must name at least one object")
        if not isinstance(self.robot, str) or not self.robot.strip():
            raise WorkflowError(f"{where}: 'robot' must be a name")
        names = [_name(n) for n in self.entities]
        duplicates = sorted({n for n in names if names.count(n) > 1})
        if duplicates:
            raise WorkflowError(f"{where}: entity names appear twice: {', '.join(duplicates)}")
        if not isinstance(self.aliases, dict):
            raise WorkflowError(f"{where}: 'aliases' must be an object of alias: entity")
        for alias, target in self.aliases.items():
            if not isinstance(target, str) or _name(target) not in names:
                raise WorkflowError(
                    f"{where}: alias {alias!r} points to {target!r}, which is not "
                    f"an entity ({', '.join(self.entities)})"
                )
        if not isinstance(self.notes, str):
            raise WorkflowError(f"{where}: 'notes' must be a string")

    @property
    def entities(self) -> list[str]:
        """Every entity name an answer may use: the robot, the objects, the surfaces."""
        return [self.robot, *self.objects, *self.surfaces]

    def canonical(self, name: str) -> str | None:
        """The entity a name refers to (itself or through an alias), or None."""
        key = _name(name)
        for entity in self.entities:
            if _name(entity) == key:
                return entity
        for alias, target in self.aliases.items():
            if _name(alias) == key:
                return self.canonical(target)
        return None

    def to_dict(self) -> dict:
        return {
            "task": self.task,
            "description": self.description,
            "robot": self.robot,
            "objects": list(self.objects),
            "surfaces": list(self.surfaces),
            "aliases": dict(self.aliases),
            "notes": self.notes,
        }

    @classmethod
    def from_dict(cls, values: object, where: str = "task context") -> "TaskContext":
        if not isinstance(values, dict):
            raise WorkflowError(f"{where}: expected a JSON object")
        unknown = sorted(set(values) - set(_FIELDS))
        if unknown:
            raise WorkflowError(f"{where}: unknown key(s) {', '.join(unknown)}; known: {', '.join(_FIELDS)}")
        missing = [k for k in ("description", "objects", "surfaces") if k not in values]
        if missing:
            raise WorkflowError(f"{where}: missing {', '.join(missing)}")
        return cls(
            description=values["description"],
            objects=list(values["objects"]),
            surfaces=list(values["surfaces"]),
            robot=values.get("robot", "robot"),
            task=values.get("task"),
            aliases=dict(values.get("aliases") or {}),
            notes=values.get("notes", ""),
        )

    @classmethod
    def load(cls, path: str | Path) -> "TaskContext":
        return cls.from_dict(read_json_file(path, "task context"), where=str(path))


def shipped_context(task: str) -> TaskContext:
    """The context of a task that ships with the package (``can`` or ``square``)."""
    key = task.lower()
    if key not in SHIPPED_CONTEXTS:
        raise WorkflowError(
            f"no shipped task context for {task!r}; shipped: {', '.join(SHIPPED_CONTEXTS)} (pass --context FILE)"
        )
    text = resources.files("keypose.vlm").joinpath("contexts", f"{key}.json").read_text()
    return TaskContext.from_dict(json.loads(text), where=f"shipped task context {key}")
