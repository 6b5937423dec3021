"""The prompt of the VLM step: the paper's structure, filled from a task context.

The VLM sees the sampled frames of one demonstration, each preceded by a text label and with its
number drawn in the corner, and answers with the paper's JSON object: subtasks, each with a
``targeting`` phase, an ``interaction`` phase and an optional ``result`` phase; each phase with
``start``, ``end``, a ``description`` and ``connections`` ``[[entity_a, entity_b], primitive,
frame]``. :func:`build_messages` returns the chat messages; :func:`prompt_text` the text part
alone (what ``keypose analyze --print-prompt`` shows).
"""

from __future__ import annotations

import json

from ..config import DEMO_DT
from .context import TaskContext
from .parse import SampledFrames

SYSTEM_PROMPT = (
    "You annotate videos of robot manipulation. From frames of one demonstration you work out "
    "its structure: the subtasks it consists of and the contact events inside each, and you "
    "write that structure as one JSON object in the format you are given. Reply with the JSON "
    "object only: no explanations, no markdown."
)

PRIMITIVE_MEANINGS = (
    ("grasp", "the gripper closes on an object and holds it", "[robot, object]"),
    ("detach", "the held object leaves the surface it was resting on", "[object, surface]"),
    ("interact", "the carried object first touches or engages the thing it is brought to", "[object, target]"),
    ("release", "the gripper opens and lets the object go", "[robot, object]"),
    ("land", "the released object comes to rest on or in its target", "[object, target]"),
)


def _listing(names: list[str]) -> str:
    return ", ".join(f'"{n}"' for n in names)


def example_answer(context: TaskContext, sampled: SampledFrames | None = None) -> dict:
    """A two-subtask answer in the context's own entity names, with illustrative frames spread
    over the numbers the images carry (a 0-25 scale when ``sampled`` is None)."""

    def at(x: int) -> int:
        if sampled is None:
            return x
        return sampled.label(round(x / 25 * (len(sampled.frames) - 1)))

    robot = context.robot
    thing = context.objects[0]
    support = context.surfaces[0] if context.surfaces else "table"
    target = (
        context.surfaces[-1]
        if len(context.surfaces) > 1
        else (context.objects[1] if len(context.objects) > 1 else support)
    )
    return {
        "subtask1": {
            "targeting": {"start": at(0), "end": at(6), "description": f"move the gripper to the {thing}"},
            "interaction": {
                "start": at(6),
                "end": at(10),
                "description": f"close on the {thing} and lift it",
                "connections": [[[robot, thing], "grasp", at(7)], [[thing, support], "detach", at(9)]],
            },
        },
        "subtask2": {
            "targeting": {"start": at(10), "end": at(19), "description": f"carry the {thing} to the {target}"},
            "interaction": {
                "start": at(19),
                "end": at(23),
                "description": f"bring the {thing} onto the {target} and let go",
                "connections": [[[thing, target], "interact", at(20)], [[robot, thing], "release", at(22)]],
            },
            "result": {
                "start": at(23),
                "end": at(25),
                "description": f"the {thing} settles on the {target}",
                "connections": [[[thing, target], "land", at(24)]],
            },
        },
    }


def prompt_text(context: TaskContext, sampled: SampledFrames, source_fps: float = 1.0 / DEMO_DT) -> str:
    """The instructions of the user message (the images follow it)."""
    count = len(sampled.frames)
    seconds = sampled.num_frames / source_fps
    rate = f"sampled uniformly at {sampled.fps:g} frames per second" if sampled.fps else "sampled uniformly in time"
    if sampled.labels == "sampled":
        numbering = (
            f'Each image comes after a text label "frame k" and shows the same number k '
            f"in its top-left corner; k counts the images, from 0 to {count - 1}. "
            "Whenever you give a frame, give this number k."
        )
    else:
        numbering = (
            f'Each image comes after a text label "frame t" and shows the same number t '
            f"in its top-left corner; t is the frame of the recording (0 to "
            f"{sampled.num_frames - 1}). Whenever you give a frame, give one of the "
            "numbers shown."
        )
    primitives = "\n".join(f'- "{name}": {meaning}; the pair is {pair}.' for name, meaning, pair in PRIMITIVE_MEANINGS)
    lines = [
        f"Task: {context.description.strip()}",
        f'Entities, the only names to use: the robot "{context.robot}"; objects it moves: '
        f"{_listing(context.objects)}; surfaces and fixtures: {_listing(context.surfaces)}.",
        "",
        f"You are shown {count} frames of one demonstration, {rate} from a {source_fps:g} Hz "
        f"recording of {sampled.num_frames} frames ({seconds:.1f} s). {numbering}",
        "",
        "Describe the demonstration as subtasks in time order, named subtask1, subtask2, ...: a "
        "new subtask begins when the robot goes for something new (typically one subtask to pick "
        "an object up and one to put it where it belongs). Every subtask has these phases:",
        '- "targeting": the robot moves toward what it will act on; no contact changes yet;',
        '- "interaction": contacts change (the gripper closes or opens, the object leaves its '
        "support or meets its target);",
        '- "result" (only when something happens after the gripper lets go): the object settles.',
        'A phase has "start" and "end" frames, a short "description" and "connections": the '
        "contact events in it, each written [[entity_a, entity_b], primitive, frame] with one of "
        "these primitives:",
        primitives,
        "List the events in the order they happen; a later event never has an earlier frame. "
        "Use only frames that you were shown and only the entity names above. Report what the "
        "frames show, including a grasp that fails and is tried again.",
    ]
    if context.notes.strip():
        lines += ["", context.notes.strip()]
    lines += [
        "",
        "Reply with a single JSON object shaped like this example (its frames are only an illustration):",
        json.dumps(example_answer(context, sampled), separators=(", ", ": ")),
    ]
    return "\n".join(lines)


def build_messages(
    context: TaskContext, sampled: SampledFrames, image_urls: list[str], source_fps: float = 1.0 / DEMO_DT
) -> list[dict]:
    """Chat messages: the system prompt, then one user message with the instructions and every
    image after its label. ``image_urls[k]`` is image k, usually a ``data:`` URL."""
    if len(image_urls) != len(sampled.frames):
        raise ValueError(f"{len(image_urls)} images for {len(sampled.frames)} sampled frames")
    content: list[dict] = [{"type": "text", "text": prompt_text(context, sampled, source_fps)}]
    for k, url in enumerate(image_urls):
        content.append({"type": "text", "text": f"frame {sampled.label(k)}"})
        content.append({"type": "image_url", "image_url": {"url": url}})
    return [{"role": "system", "content": SYSTEM_PROMPT}, {"role": "user", "content": content}]


def repair_message(error: str) -> dict:
    """The follow-up that asks for a corrected answer after an unusable one."""
    return {
        "role": "user",
        "content": (
            f"That answer cannot be used: {error}. Reply again with the corrected JSON object only, "
            "in the same format, using only the frames you were shown and the entity names given."
        ),
    }
