"""Reading a VLM's answer into a workflow, strictly.

The answer is the paper's JSON object of subtasks (docs/vlm.md). It may come wrapped in a code
fence, with prose around it, or after a ``<think>`` block; anything else that is wrong is an error
that names the entry at fault: a truncated object, a shape the schema does not allow, an unknown
primitive, an entity the task context does not have, a frame that was never shown, events out of
time order.

Frames. The VLM names frames by the number drawn on each image. With ``labels="sampled"`` (the
paper's way) that number is the image's position ``k`` in the sampled sequence, and the trajectory
frame is ``frames[k]``, the k-th sampled index: no arithmetic on rates at all. (The authors divide
the VLM's number by 20 as if it counted seconds of the 20 Hz recording; at 5 fps sampling that
puts every event at a quarter of its time.) With ``labels="trajectory"`` the images carry their
trajectory frame and the number is used as it is, checked to lie inside the demo.
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass

from ..errors import WorkflowError
from ..workflow import ALIASES, PHASES, PRIMITIVES
from .context import TaskContext

#: How the number drawn on each image relates to the trajectory.
FRAME_LABELS = ("sampled", "trajectory")

_FRAME = {"type": "integer", "minimum": 0}

#: JSON schema (draft 2020-12) of an answer, before frames are converted. Primitive and entity
#: names are checked afterwards, with messages that list what is allowed.
ANSWER_SCHEMA = {
    "$schema": "https://json-schema.org/draft/2020-12/schema",
    "type": "object",
    "patternProperties": {"^subtask[1-9][0-9]*$": {"$ref": "#/$defs/subtask"}},
    "additionalProperties": False,
    "minProperties": 1,
    "$defs": {
        "subtask": {
            "type": "object",
            "properties": {phase: {"$ref": "#/$defs/phase"} for phase in PHASES},
            "required": ["targeting", "interaction"],
            "additionalProperties": False,
        },
        "phase": {
            "type": "object",
            "properties": {
                "start": _FRAME,
                "end": _FRAME,
                "description": {"type": "string"},
                "connections": {"type": "array", "items": {"$ref": "#/$defs/connection"}},
            },
            "additionalProperties": False,
        },
        "connection": {
            "type": "array",
            "prefixItems": [
                {"type": "array", "items": {"type": "string", "minLength": 1}, "minItems": 2, "maxItems": 2},
                {"type": "string", "minLength": 1},
                _FRAME,
            ],
            "minItems": 3,
            "maxItems": 3,
        },
    },
}


@dataclass(frozen=True)
class SampledFrames:
    """The frames shown to the VLM: ``frames[k]`` is the trajectory frame of image ``k``.

    ``labels`` says which number is drawn on each image (and so which number the VLM answers
    with): ``"sampled"`` (k) or ``"trajectory"`` (``frames[k]``). ``fps`` is the sampling rate when
    the frames were sampled by rate (informational; the conversion uses ``frames``).
    """

    frames: tuple[int, ...]
    num_frames: int
    labels: str = "sampled"
    fps: float | None = None

    def __post_init__(self) -> None:
        if self.labels not in FRAME_LABELS:
            raise WorkflowError(f"frame labels must be one of {', '.join(FRAME_LABELS)}, got {self.labels!r}")
        if not self.frames:
            raise WorkflowError("no frames were sampled")
        if list(self.frames) != sorted(set(self.frames)):
            raise WorkflowError("sampled frames must be strictly increasing")
        if self.frames[0] < 0 or self.frames[-1] >= self.num_frames:
            raise WorkflowError(
                f"sampled frames must lie in [0, {self.num_frames}), got {self.frames[0]} ... {self.frames[-1]}"
            )

    def label(self, k: int) -> int:
        """The number drawn on image k."""
        return k if self.labels == "sampled" else self.frames[k]

    def to_trajectory(self, value: int, where: str) -> int:
        """The trajectory frame of a number the VLM gave."""
        if self.labels == "sampled":
            if not 0 <= value < len(self.frames):
                raise WorkflowError(
                    f"{where}: frame {value} was never shown (the images are numbered 0 to {len(self.frames) - 1})"
                )
            return int(self.frames[value])
        if not 0 <= value < self.num_frames:
            raise WorkflowError(
                f"{where}: frame {value} is outside the demo ({self.num_frames} frames, 0 to {self.num_frames - 1})"
            )
        return int(value)


_THINK = re.compile(r"<think>.*?</think>", re.DOTALL | re.IGNORECASE)
_FENCE = re.compile(r"```[ \t]*([A-Za-z0-9_-]*)[ \t]*\n(.*?)```", re.DOTALL)


def extract_json(text: str, where: str = "VLM answer") -> object:
    """The JSON object in an answer: a fenced block, or the first object in the prose."""
    if not isinstance(text, str) or not text.strip():
        raise WorkflowError(f"{where}: the answer is empty")
    text = _THINK.sub("", text)
    if "<think>" in text.lower():
        raise WorkflowError(f"{where}: the answer stops inside its <think> block (truncated?)")
    candidates = [body for lang, body in _FENCE.findall(text) if lang.lower() in ("", "json")]
    candidates.append(text)  # no usable fence: look in the whole text
    decoder = json.JSONDecoder()
    first_error = None
    for candidate in candidates:
        start = candidate.find("{")
        if start < 0:
            continue
        try:
            value, _ = decoder.raw_decode(candidate, start)
            return value
        except json.JSONDecodeError as error:
            if first_error is None:
                first_error = (error, candidate)
        except RecursionError:
            raise WorkflowError(f"{where}: the JSON object is nested too deeply for a workflow") from None
        except ValueError as error:  # e.g. an integer of thousands of digits
            raise WorkflowError(f"{where}: unreadable JSON ({error})") from None
    if first_error is None:
        raise WorkflowError(f"{where}: no JSON object in the answer (it begins {text.strip()[:60]!r})")
    error, candidate = first_error
    if not candidate[error.pos :].strip() or "Unterminated" in error.msg:
        raise WorkflowError(
            f"{where}: the JSON object is incomplete: the answer ends at "
            f"character {len(candidate.rstrip())} before the object closes "
            f"(truncated? raise max_tokens)"
        )
    raise WorkflowError(f"{where}: not valid JSON ({error.msg} at line {error.lineno}, column {error.colno})")


def _path(parts) -> str:
    out = ""
    for part in parts:
        out += f"[{part}]" if isinstance(part, int) else f".{part}"
    return out


def check_schema(document: object, where: str = "VLM answer") -> None:
    """Structural validation against :data:`ANSWER_SCHEMA`; the error names the entry."""
    import jsonschema

    validator = jsonschema.Draft202012Validator(ANSWER_SCHEMA)
    errors = sorted(validator.iter_errors(document), key=lambda e: (list(map(str, e.path)), e.message))
    if not errors:
        return
    error = jsonschema.exceptions.best_match(errors)
    message = error.message
    if error.validator == "additionalProperties" and isinstance(error.instance, dict):
        known = error.schema.get("properties", {})
        patterns = error.schema.get("patternProperties", {})
        extras = [k for k in error.instance if k not in known and not any(re.search(p, k) for p in patterns)]
        expected = ", ".join(known) if known else "subtask1, subtask2, ..."
        message = (
            f"unknown key{'s' if len(extras) > 1 else ''} {', '.join(repr(k) for k in extras)}; expected {expected}"
        )
    more = f" (and {len(errors) - 1} more problem{'s' if len(errors) > 2 else ''})" if len(errors) > 1 else ""
    raise WorkflowError(f"{where}{_path(error.absolute_path)}: {message}{more}")


def parse_answer(
    text: str, sampled: SampledFrames, context: TaskContext | None = None, where: str = "VLM answer"
) -> dict:
    """The workflow document (paper's format, trajectory frames, no ``meta``) of an answer.

    Raises :class:`~keypose.WorkflowError` naming the entry at fault when the answer cannot be
    used.
    """
    document = extract_json(text, where)
    check_schema(document, where)
    subtasks = sorted(document.items(), key=lambda item: int(item[0][len("subtask") :]))
    numbers = [int(key[len("subtask") :]) for key, _ in subtasks]
    if numbers != list(range(1, len(numbers) + 1)):
        raise WorkflowError(
            f"{where}: subtasks must be numbered 1..{len(numbers)}, got {', '.join(key for key, _ in subtasks)}"
        )
    out: dict = {}
    events = []  # (VLM number, trajectory frame, label) in workflow order
    for key, body in subtasks:
        converted = {}
        for phase in PHASES:
            if phase not in body:
                continue
            content = body[phase]
            here = f"{where}.{key}.{phase}"
            new: dict = {}
            if "description" in content:
                new["description"] = content["description"]
            bounds = {}
            for bound in ("start", "end"):
                if bound in content:
                    bounds[bound] = int(content[bound])
                    new[bound] = sampled.to_trajectory(bounds[bound], f"{here}.{bound}")
            if len(bounds) == 2 and bounds["end"] < bounds["start"]:
                raise WorkflowError(f"{here}: end {bounds['end']} is before start {bounds['start']}")
            connections = []
            for i, (edge, primitive, frame) in enumerate(content.get("connections", [])):
                at = f"{here}.connections[{i}]"
                name = ALIASES.get(primitive.strip().lower(), primitive.strip().lower())
                if name not in PRIMITIVES:
                    raise WorkflowError(
                        f"{at}: unknown primitive {primitive!r}; expected one of "
                        f"{', '.join(PRIMITIVES + tuple(ALIASES))}"
                    )
                entities = []
                for entity in edge:
                    canonical = context.canonical(entity) if context is not None else entity
                    if canonical is None:
                        raise WorkflowError(
                            f"{at}: entity {entity!r} is not in the task context ({', '.join(context.entities)})"
                        )
                    entities.append(canonical)
                trajectory = sampled.to_trajectory(int(frame), at)
                connections.append([entities, name, trajectory])
                events.append((int(frame), trajectory, f"{name} at frame {int(frame)} ({key}.{phase})"))
            if "connections" in content:
                new["connections"] = connections
            converted[phase] = new
        out[key] = converted
    if not events:
        raise WorkflowError(f"{where}: no connections: the answer names no event")
    for (_, before, label_before), (_, after, label_after) in zip(events, events[1:]):
        if after < before:
            raise WorkflowError(f"{where}: events out of time order: {label_after} comes after {label_before}")
    return out
