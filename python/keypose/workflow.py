"""Workflows: what happens in a task, as the VLM describes it (the paper's JSON format).

A workflow file is the paper's JSON object of subtasks, plus an optional ``"meta"`` entry::

    {"meta": {"task": "can", "reference_length": 270},
     "subtask1": {"targeting": {...},
                  "interaction": {"start": 80, "end": 95,
                                  "connections": [[["robot", "can"], "grasp", 80],
                                                  [["can", "table"], "detach", 95]]}},
     "subtask2": {..., "result": {"connections": [[["can", "bin"], "land", 210]]}}}

Frames in a workflow file are trajectory frames of the reference demo (``reference_length``
frames long); the VLM step converts its sampled-frame indices before writing one. See
docs/workflow.md.
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

from . import _core
from .errors import WorkflowError

#: Primitive names in the order of their codes in the C++ core.
PRIMITIVES = tuple(_core.PRIMITIVES)  # the core's primitive codes, in order
#: The primitives of auto mode (no workflow): one event per gripper interval.
AUTO_PRIMITIVES = ("grasp", "release")
#: Names the authors' prompts and labeller also use, mapped to the primitive they mean.
ALIASES = {"attach_hang": "interact", "attach_approach": "interact", "attach": "interact", "attach_drop": "land"}
#: Top-level keys besides the subtasks: ours, and the authors' VLM step's (``{"target_fps"}``).
_INFO_KEYS = ("meta", "args")
#: The primitive names whose events the authors' labeller turns into keyposes.
AUTHORS_KEYPOSE_NAMES = ("grasp", "release", "attach_hang")
#: Phases of a subtask, in time order.
PHASES = ("targeting", "interaction", "result")

_SUBTASK_KEY = re.compile(r"^subtask(\d+)$")


@dataclass(frozen=True)
class WorkflowEvent:
    """One connection of the workflow: ``edge`` changes by ``primitive`` at ``frame``."""

    primitive: str
    subtask: int  # 0-based
    phase: str
    edge: tuple[str, str]
    frame: int  # trajectory frame on the reference demo
    name: str = ""  # the primitive as written (an alias such as "attach_hang"); "": primitive

    @property
    def code(self) -> int:
        return PRIMITIVES.index(self.primitive)

    @property
    def authors_keypose(self) -> bool:
        """Whether the authors' labeller makes a keypose of it (grasp, release, attach_hang)."""
        return (self.name or self.primitive) in AUTHORS_KEYPOSE_NAMES


@dataclass
class Workflow:
    """The ordered events of a task and the demo they were read from."""

    events: list[WorkflowEvent]
    reference_length: int = 0  # frames of the reference demo; 0: frames are not rescaled
    task: str | None = None
    document: dict = field(default_factory=dict, repr=False)  # the JSON it was parsed from

    def __post_init__(self) -> None:
        if not self.events:
            raise WorkflowError("workflow has no events; use auto mode to label from the gripper alone")

    @property
    def subtask_count(self) -> int:
        return max(e.subtask for e in self.events) + 1

    def core_events(self) -> list[tuple[int, int, int, bool]]:
        """(primitive code, subtask, frame, authors keypose) per event, as the C++ core takes
        them."""
        return [(e.code, e.subtask, e.frame, e.authors_keypose) for e in self.events]

    def to_json(self) -> str:
        return json.dumps(self.document, indent=2, sort_keys=False)

    def check_order(self, where: str = "workflow") -> None:
        """A WorkflowError when an event's frame is before the previous event's."""
        _check_order(self.events, where)

    def sorted_by_frame(self) -> "Workflow":
        """The events in frame order (ties keep their order), as the authors' labeller reads
        them."""
        events = sorted(self.events, key=lambda e: e.frame)
        return Workflow(events=events, reference_length=self.reference_length, task=self.task, document=self.document)

    @classmethod
    def from_document(cls, document: object, *, where: str = "workflow", ordered: bool = True) -> "Workflow":
        """Validates and parses the paper's JSON object; errors name the offending entry.
        ``ordered=False`` accepts events out of frame order (the authors' labeller sorts
        them)."""
        if not isinstance(document, dict):
            raise WorkflowError(f"{where}: expected a JSON object of subtasks, got {type(document).__name__}")
        meta = document.get("meta", {})
        if not isinstance(meta, dict):
            raise WorkflowError(f"{where}: 'meta' must be an object")
        reference_length = meta.get("reference_length", 0)
        if not isinstance(reference_length, int) or reference_length < 0:
            raise WorkflowError(
                f"{where}: meta.reference_length must be a non-negative integer, got {reference_length!r}"
            )
        subtasks = []
        for key, body in document.items():
            if key in _INFO_KEYS:
                continue
            match = _SUBTASK_KEY.match(key)
            if not match:
                raise WorkflowError(
                    f"{where}: unknown key {key!r}; expected 'subtask1', "
                    f"'subtask2', ... and optionally 'meta' or 'args'"
                )
            subtasks.append((int(match.group(1)), key, body))
        if not subtasks:
            raise WorkflowError(f"{where}: no subtasks")
        subtasks.sort()
        numbers = [n for n, _, _ in subtasks]
        if numbers != list(range(1, len(numbers) + 1)):
            raise WorkflowError(
                f"{where}: subtasks must be numbered 1..{len(numbers)}, got {', '.join(k for _, k, _ in subtasks)}"
            )
        events = []
        for index, (_, key, body) in enumerate(subtasks):
            events.extend(_parse_subtask(body, index, f"{where}.{key}", reference_length))
        if ordered:
            _check_order(events, where)
        return cls(events=events, reference_length=reference_length, task=meta.get("task"), document=document)

    @classmethod
    def load(cls, path: str | Path, *, ordered: bool = True) -> "Workflow":
        return cls.from_document(read_json_file(path, "workflow file"), where=str(path), ordered=ordered)


def read_json_file(path: str | Path, what: str) -> object:
    """The parsed JSON of a file; unreadable or invalid files are a WorkflowError naming
    ``what`` and where the JSON breaks."""
    path = Path(path)
    try:
        text = path.read_bytes().decode("utf-8")
    except OSError as error:
        raise WorkflowError(f"cannot read {what} {path}: {error.strerror}") from None
    except UnicodeDecodeError as error:
        raise WorkflowError(f"{path}: not UTF-8 text (byte {error.start})") from None
    try:
        return json.loads(text)
    except json.JSONDecodeError as error:
        raise WorkflowError(
            f"{path}: not valid JSON ({error.msg} at line {error.lineno}, column {error.colno})"
        ) from None
    except RecursionError:
        raise WorkflowError(f"{path}: JSON nested too deeply for a workflow") from None
    except ValueError as error:  # e.g. an integer of thousands of digits
        raise WorkflowError(f"{path}: unreadable JSON ({error})") from None


def _parse_subtask(body: object, index: int, where: str, reference_length: int) -> list[WorkflowEvent]:
    if not isinstance(body, dict):
        raise WorkflowError(f"{where}: expected an object with phases {', '.join(PHASES)}")
    unknown = sorted(set(body) - set(PHASES))
    if unknown:
        raise WorkflowError(f"{where}: unknown phase(s) {', '.join(unknown)}; expected {', '.join(PHASES)}")
    events = []
    for phase in PHASES:
        content = body.get(phase)
        if content is None:
            continue
        if not isinstance(content, dict):
            raise WorkflowError(f"{where}.{phase}: expected an object")
        connections = content.get("connections", [])
        if not isinstance(connections, list):
            raise WorkflowError(f"{where}.{phase}.connections: expected a list")
        for i, connection in enumerate(connections):
            events.append(
                _parse_connection(connection, index, phase, f"{where}.{phase}.connections[{i}]", reference_length)
            )
    return events


def _parse_connection(connection: object, subtask: int, phase: str, where: str, reference_length: int) -> WorkflowEvent:
    if not (isinstance(connection, list) and len(connection) == 3):
        raise WorkflowError(f"{where}: expected [[entity, entity], primitive, frame], got {json.dumps(connection)}")
    edge, primitive, frame = connection
    if not (isinstance(edge, list) and len(edge) == 2 and all(isinstance(e, str) for e in edge)):
        raise WorkflowError(f"{where}: the edge must be two entity names, got {json.dumps(edge)}")
    if not isinstance(primitive, str):
        raise WorkflowError(f"{where}: the primitive must be a string, got {json.dumps(primitive)}")
    name = ALIASES.get(primitive.lower(), primitive.lower())
    if name not in PRIMITIVES:
        raise WorkflowError(
            f"{where}: unknown primitive {primitive!r}; expected one of {', '.join(PRIMITIVES + tuple(ALIASES))}"
        )
    if isinstance(frame, bool) or not isinstance(frame, int) or frame < 0:
        raise WorkflowError(f"{where}: the frame must be a non-negative integer, got {json.dumps(frame)}")
    if reference_length and frame >= reference_length:
        raise WorkflowError(f"{where}: frame {frame} is outside the reference demo ({reference_length} frames)")
    written = primitive.lower()
    return WorkflowEvent(
        primitive=name,
        subtask=subtask,
        phase=phase,
        edge=(edge[0], edge[1]),
        frame=frame,
        name=written if written != name else "",
    )


def _check_order(events: list[WorkflowEvent], where: str) -> None:
    for before, after in zip(events, events[1:]):
        if after.frame < before.frame:
            raise WorkflowError(
                f"{where}: events out of order: {after.primitive} at frame {after.frame} "
                f"(subtask{after.subtask + 1}.{after.phase}) comes after {before.primitive} "
                f"at frame {before.frame}"
            )


#: Tasks whose workflow ships with the package.
SHIPPED_WORKFLOWS = ("can", "square")


def shipped_workflow(task: str) -> Workflow:
    """The workflow file of a task that ships inside the package (``can`` or ``square``)."""
    key = task.lower()
    if key not in SHIPPED_WORKFLOWS:
        raise WorkflowError(
            f"no shipped workflow for task {task!r}; shipped: "
            f"{', '.join(SHIPPED_WORKFLOWS)} (pass a workflow file or 'auto')"
        )
    text = resources.files("keypose").joinpath("data", f"workflow_{key}.json").read_text()
    return Workflow.from_document(json.loads(text), where=f"shipped workflow {key}")
