"""The VLM step end to end: frames of one demo, the prompt, the model's answer, the workflow."""

from __future__ import annotations

import json
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path

from .._version import __version__
from ..errors import WorkflowError
from ..outputs import write_text
from ..workflow import Workflow
from .client import ChatAnswer, ChatClient
from .context import TaskContext, shipped_context
from .frames import DemoImages, demo_images, to_data_url
from .parse import SampledFrames, parse_answer
from .prompt import build_messages, repair_message


@dataclass
class Analysis:
    """What one analysis produced."""

    workflow: Workflow  # parsed, frames in trajectory frames of the reference demo
    document: dict  # the workflow file's JSON (with "meta")
    answer: ChatAnswer  # the answer that was used
    sampled: SampledFrames  # what the VLM was shown
    images: DemoImages
    messages: list[dict]  # the conversation that produced the answer
    attempts: int  # answers read (1 + repairs)

    def summary(self) -> str:
        meta = self.document["meta"]
        lines = [
            f"workflow of {meta['reference_demo']} ({meta['reference_length']} frames; "
            f"{len(self.sampled.frames)} images, {self.images.source}) by {self.answer.model}"
            + (" (cached answer)" if self.answer.cached else "")
            + (f" after {self.attempts} answers" if self.attempts > 1 else "")
        ]
        shown = {t: k for k, t in enumerate(self.sampled.frames)}
        for event in self.workflow.events:
            k = shown.get(event.frame)
            via = f"image {k} -> " if k is not None and self.sampled.labels == "sampled" else ""
            lines.append(
                f"  subtask{event.subtask + 1} {event.phase:<12}{event.primitive:<9}"
                f"{'-'.join(event.edge):<18}{via}frame {event.frame}"
            )
        return "\n".join(lines)


def resolve_demo_name(dataset: str | Path, demo: str | int) -> str:
    """``3``, ``"3"`` or ``"demo_3"`` (``episode_3`` in a LeRobot dataset) to a demo name of the
    dataset (an error lists them)."""
    from ..datasets import open_dataset

    with open_dataset(dataset) as ds:
        return ds.resolve(demo)


def _context(task: str | None, context: TaskContext | str | Path | None) -> TaskContext:
    if isinstance(context, TaskContext):
        return context
    if context is not None:
        return TaskContext.load(context)
    if task is None:
        raise WorkflowError("give a task with a shipped context (can, square) or a task context file (--context)")
    return shipped_context(task)


def analyze_demo(
    dataset: str | Path,
    demo: str | int = 0,
    *,
    task: str | None = None,
    context: TaskContext | str | Path | None = None,
    client: ChatClient | None = None,
    fps: float | None = 5.0,
    count: int | None = None,
    images: str = "auto",
    image_key: str | None = None,
    frames_dir: str | Path | None = None,
    camera: str = "agentview",
    size: int = 384,
    repair: int = 1,
    use_cache: bool = True,
    progress: bool = True,
) -> Analysis:
    """Asks the VLM what happens in one demo and returns the workflow, in trajectory frames.

    ``fps`` or ``count`` chooses the sampled frames; ``images`` their source (see
    :mod:`keypose.vlm.frames`). An unusable answer is sent back with the reason up to
    ``repair`` times; a usable answer is cached (when the client has a cache and ``use_cache``).
    """
    dataset = Path(dataset)
    name = resolve_demo_name(dataset, demo)
    context = _context(task, context)
    shown = demo_images(
        dataset,
        name,
        fps=fps,
        count=count,
        source=images,
        image_key=image_key,
        frames_dir=frames_dir,
        camera=camera,
        size=size,
        progress=progress,
    )
    messages = build_messages(
        context, shown.sampled, [to_data_url(i) for i in shown.images], source_fps=shown.source_fps
    )
    client = client or ChatClient()
    where = f"{dataset.name}: {name}"

    def finish(answer: ChatAnswer, body: dict, conversation: list[dict], attempts: int) -> Analysis:
        meta = {
            "task": context.task or task,
            "reference_length": shown.sampled.num_frames,
            "reference_demo": name,
            "source_file": dataset.name,
            "description": context.description,
            "model": answer.model,
            "frames": list(shown.sampled.frames),
            "frame_labels": shown.sampled.labels,
            "fps": shown.sampled.fps,
            "images": shown.source,
            "analysed": datetime.now(timezone.utc).isoformat(timespec="seconds"),
            "keypose_version": __version__,
        }
        document = {"meta": meta, **body}
        workflow = Workflow.from_document(document, where=where)
        return Analysis(
            workflow=workflow,
            document=document,
            answer=answer,
            sampled=shown.sampled,
            images=shown,
            messages=conversation,
            attempts=attempts,
        )

    # The cache holds the usable answer to the first request (frames, prompt, model), whatever
    # repairs it took; a cached answer that no longer parses is asked again.
    cached = client.cached(messages) if use_cache else None
    if cached is not None:
        try:
            return finish(cached, parse_answer(cached.text, shown.sampled, context), messages, 1)
        except WorkflowError:
            pass
    conversation = list(messages)
    for attempt in range(repair + 1):
        answer = client.complete(conversation)
        try:
            body = parse_answer(answer.text, shown.sampled, context)
        except WorkflowError as error:
            reason = str(error)
            if answer.finish_reason == "length":
                reason += " (the server cut the answer off at max_tokens)"
            if attempt == repair:
                tries = f" (after {attempt + 1} answers)" if attempt else ""
                raise WorkflowError(f"{where}{tries}: {reason}") from None
            conversation = conversation + [{"role": "assistant", "content": answer.text}, repair_message(reason)]
            continue
        if use_cache:
            client.remember(messages, answer)
        return finish(answer, body, conversation, attempt + 1)
    raise AssertionError("unreachable")


def format_workflow(document: dict) -> str:
    """The workflow JSON with objects indented and lists on one line."""

    def dump(value, indent: int) -> str:
        if isinstance(value, dict):
            if not value:
                return "{}"
            pad = " " * (indent + 2)
            items = [f"{pad}{json.dumps(k)}: {dump(v, indent + 2)}" for k, v in value.items()]
            return "{\n" + ",\n".join(items) + "\n" + " " * indent + "}"
        return json.dumps(value)

    return dump(document, 0) + "\n"


def write_workflow(document: dict, path: str | Path) -> Path:
    """Writes a workflow file atomically (a temporary file renamed into place)."""
    return write_text(path, format_workflow(document))
