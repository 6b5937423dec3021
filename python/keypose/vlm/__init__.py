"""The VLM step of the paper: one vision-language model call on one demo says what happens in a
task (subtasks, contact events at approximate frames); the workflow it yields is applied to every
demo by :func:`keypose.label`. See docs/vlm.md.

>>> from keypose.vlm import ChatClient, analyze_demo
>>> analysis = analyze_demo("low_dim.hdf5", demo=0, task="square",
...                         client=ChatClient("http://localhost:8000/v1"))   # doctest: +SKIP
>>> analysis.workflow.events                                                 # doctest: +SKIP
"""

from .analyze import Analysis, analyze_demo, format_workflow, resolve_demo_name, write_workflow
from .client import (
    DEFAULT_API_KEY_ENV,
    DEFAULT_MODEL,
    ChatAnswer,
    ChatClient,
    ResponseCache,
    VLMError,
    default_cache_dir,
)
from .context import SHIPPED_CONTEXTS, TaskContext, shipped_context
from .frames import IMAGE_SOURCES, DemoImages, demo_images, sample_frame_indices, to_data_url
from .parse import ANSWER_SCHEMA, FRAME_LABELS, SampledFrames, extract_json, parse_answer
from .prompt import SYSTEM_PROMPT, build_messages, prompt_text

__all__ = [
    "ANSWER_SCHEMA",
    "Analysis",
    "ChatAnswer",
    "ChatClient",
    "DEFAULT_API_KEY_ENV",
    "DEFAULT_MODEL",
    "DemoImages",
    "FRAME_LABELS",
    "IMAGE_SOURCES",
    "ResponseCache",
    "SHIPPED_CONTEXTS",
    "SYSTEM_PROMPT",
    "SampledFrames",
    "TaskContext",
    "VLMError",
    "analyze_demo",
    "build_messages",
    "default_cache_dir",
    "demo_images",
    "extract_json",
    "format_workflow",
    "parse_answer",
    "prompt_text",
    "resolve_demo_name",
    "sample_frame_indices",
    "shipped_context",
    "to_data_url",
    "write_workflow",
]
