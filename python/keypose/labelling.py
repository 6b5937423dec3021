"""Labelling demos: the public entry point :func:`label` and its results."""

from __future__ import annotations

from collections import Counter
from collections.abc import Iterable, Mapping, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from . import _core
from .config import LabelConfig, preset
from .datasets import dataset_sha256, open_dataset
from .errors import DatasetError, KeyposeError
from .progress import progress as progress_bar
from .workflow import AUTO_PRIMITIVES, PRIMITIVES, Workflow, shipped_workflow

#: Demos handed to the C++ core per call; progress is reported between chunks.
_CHUNK = 64


@dataclass(frozen=True)
class Event:
    """A labelled event of one demo."""

    primitive: str
    edge: tuple[str, str]
    frame: int  # final frame
    source_frame: int  # the workflow's frame scaled to this demo
    matched: bool  # False: no trajectory evidence; the frame is the source frame


@dataclass
class DemoLabels:
    """Labels of one demo. ``arrays`` holds every array of docs/labelling.md by name
    (``keyposes``, ``stage``, ``timeline``, ``gripper_intervals``, ...)."""

    name: str
    num_frames: int
    events: list[Event]
    problems: list[str]
    arrays: Mapping[str, np.ndarray] = field(repr=False)
    #: What the time-aware alignment skipped (extra gripper intervals); notes do not flag.
    notes: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return not self.problems

    @property
    def status(self) -> str:
        return "ok" if self.ok else "flagged"

    @property
    def keyposes(self) -> np.ndarray:
        """(K, 11) keyposes ``[pos(3), r6d(6), gripper_qpos(2)]``."""
        return self.arrays["keyposes"]

    def __getitem__(self, key: str) -> np.ndarray:
        return self.arrays[key]


@dataclass
class LabelResult:
    """Labels of a set of demos with the configuration and workflow that made them."""

    demos: list[DemoLabels]
    config: LabelConfig
    workflow: Workflow | None  # None: auto mode
    source: str | None = None
    source_sha256: str | None = None
    #: The column map of a LeRobot source (None: robomimic), as a dict.
    column_map: dict | None = None

    def __len__(self) -> int:
        return len(self.demos)

    def __iter__(self):
        return iter(self.demos)

    def __getitem__(self, key: int | str) -> DemoLabels:
        if isinstance(key, str):
            for demo in self.demos:
                if demo.name == key:
                    return demo
            raise KeyError(f"no demo {key!r}")
        return self.demos[key]

    @property
    def flagged(self) -> list[DemoLabels]:
        return [d for d in self.demos if not d.ok]

    def _primitives(self) -> list[str]:
        """Primitives in workflow order (grasp and release in auto mode)."""
        if self.workflow is None:
            return list(AUTO_PRIMITIVES)
        return list(dict.fromkeys(e.primitive for e in self.workflow.events))

    def event_counts(self) -> dict[str, tuple[int, int]]:
        """Per primitive: (matched events, events the workflow asks for) over all demos."""
        matched = Counter(e.primitive for d in self.demos for e in d.events if e.matched)
        asked = Counter(e.primitive for d in self.demos for e in d.events)
        return {p: (matched.get(p, 0), asked.get(p, 0)) for p in self._primitives()}

    def normaliser(self) -> tuple[np.ndarray, np.ndarray]:
        """Per-dimension (low, high), each (11,), over the keyposes of unflagged demos."""
        stacked = [d.keyposes for d in self.demos if d.ok and len(d.keyposes)]
        if not stacked:
            raise KeyposeError("no unflagged demo has keyposes: nothing to normalise")
        low, high = _core.fit_normaliser(np.concatenate(stacked))
        return low[0], high[0]

    def summary(self) -> str:
        """A table of matched events per type and the flagged demos with reasons."""
        lines = [
            f"labelled {len(self.demos)} demos: {len(self.demos) - len(self.flagged)} ok, {len(self.flagged)} flagged",
            f"  {'event':<10}{'matched':>9}{'of':>7}",
        ]
        for primitive, (matched, asked) in self.event_counts().items():
            lines.append(f"  {primitive:<10}{matched:>9}{asked:>7}")
        for demo in self.flagged:
            lines.append(f"  flagged {demo.name}: {'; '.join(demo.problems)}")
        for demo in self.demos:
            if demo.notes:
                lines.append(f"  note {demo.name}: {'; '.join(demo.notes)}")
        return "\n".join(lines)


def _resolve_workflow(workflow: Workflow | str | Path | None, task: str, config: LabelConfig) -> Workflow | None:
    """The workflow to label with: the authors' rules read its events in frame order, the
    project's refuse events out of order."""
    where = "workflow"
    if workflow is None:
        workflow = shipped_workflow(task)
    elif str(workflow) == "auto":
        return None
    elif not isinstance(workflow, Workflow):
        where = str(workflow)
        workflow = Workflow.load(workflow, ordered=False)
    if config.rules == "authors":
        return workflow.sorted_by_frame()
    workflow.check_order(where)
    return workflow


def label_arrays(
    demos: Sequence[dict],
    *,
    names: Sequence[str] | None = None,
    task: str = "square",
    workflow: Workflow | str | Path | None = None,
    config: LabelConfig | None = None,
    threads: int = 0,
    progress: bool = False,
) -> LabelResult:
    """Labels demos given as dicts of arrays (``eef_pos (T,3)``, ``eef_quat (T,4)`` xyzw,
    ``gripper_qpos (T,2)``, optional ``gripper_command (T,)`` and ``joint_pos (T,J)``).

    ``workflow``: a :class:`Workflow`, a workflow file, ``"auto"`` (gripper events only) or
    None for the task's shipped workflow. ``config`` defaults to the task's preset.
    """
    config = config or preset(task)
    for i, demo in enumerate(demos):
        for key, value in demo.items():
            if value is not None and np.iscomplexobj(value):
                raise KeyposeError(
                    f"demo {i}: '{key}' holds complex numbers; positions, rotations and commands are real"
                )
    resolved = _resolve_workflow(workflow, task, config)
    names = list(names) if names is not None else [f"demo_{i}" for i in range(len(demos))]
    if len(names) != len(demos):
        raise KeyposeError(f"{len(names)} names for {len(demos)} demos")
    results = []
    core_config = config.to_dict()
    core_events = resolved.core_events() if resolved else None
    with progress_bar(len(demos), desc="labelling", unit="demo", enabled=progress, leave=False) as bar:
        for start in range(0, len(demos), _CHUNK):
            chunk = list(demos[start : start + _CHUNK])
            raw = _core.label_demos(
                chunk, core_events, resolved.reference_length if resolved else 0, core_config, threads
            )
            for name, demo, labels in zip(names[start:], chunk, raw):
                results.append(_demo_labels(name, len(demo["eef_pos"]), labels, resolved))
            bar.update(len(chunk))
    return LabelResult(demos=results, config=config, workflow=resolved)


class DemoArrays(Mapping):
    """The arrays of one labelled demo by name, copied out of the core on first access."""

    def __init__(self, core_labels=None):
        self._core = core_labels
        self._cache: dict[str, np.ndarray] = {}

    @property
    def _names(self) -> tuple[str, ...]:
        return tuple(self._core.array_names()) if self._core is not None else ()

    def __getitem__(self, name: str) -> np.ndarray:
        if name not in self._cache:
            if self._core is None:
                raise KeyError(name)
            self._cache[name] = self._core.array(name)  # KeyError for an unknown name
        return self._cache[name]

    def __iter__(self):
        return iter(self._names)

    def __len__(self) -> int:
        return len(self._names)


def _demo_labels(name: str, num_frames: int, core_labels, workflow: Workflow | None) -> DemoLabels:
    events = []
    for i, (code, _, frame, source, matched) in enumerate(core_labels.events):
        edge = workflow.events[i].edge if workflow else ("robot", "object")
        events.append(Event(primitive=PRIMITIVES[code], edge=edge, frame=frame, source_frame=source, matched=matched))
    return DemoLabels(
        name=name,
        num_frames=num_frames,
        events=events,
        problems=list(core_labels.problems),
        arrays=DemoArrays(core_labels),
        notes=list(core_labels.notes),
    )


def _unreadable(name: str, num_frames: int, problem: str) -> DemoLabels:
    return DemoLabels(name=name, num_frames=num_frames, events=[], problems=[problem], arrays=DemoArrays())


def label(
    dataset: str | Path,
    *,
    task: str = "square",
    workflow: Workflow | str | Path | None = None,
    config: LabelConfig | None = None,
    demos: Iterable[str] | None = None,
    threads: int = 0,
    progress: bool = True,
    column_map=None,
) -> LabelResult:
    """Labels the demos of a robomimic HDF5 file or the episodes of a LeRobot folder; returns
    per-demo results as numpy arrays.

    A demo that cannot be read (a missing key, a wrong shape) is flagged with the reason and
    the others are labelled. ``demos`` selects demos by name (default: all). For a LeRobot
    folder, ``column_map`` (a :class:`keypose.lerobot.ColumnMap`, a preset name, a dict or a
    JSON file) says which columns hold the pose and the gripper, and the configuration follows
    the dataset's frame rate (:meth:`LabelConfig.at_frame_rate`).
    """
    path = Path(dataset)
    config = config or preset(task)
    with ThreadPoolExecutor(max_workers=1) as pool:
        # The source hash (recorded in the label file) reads the file beside h5py.
        digest = pool.submit(dataset_sha256, path)
        with open_dataset(path, column_map) as ds:
            if ds.fps is not None:  # a LeRobot folder declares its rate
                config = config.at_frame_rate(ds.fps)
            names = list(demos) if demos is not None else ds.demo_names
            others = [] if demos is not None else ds.other_names
            if not names:
                raise DatasetError(f"{path}: the 'data' group holds no demo_N groups")
            readable, arrays, unreadable = [], [], {}
            with progress_bar(len(names), desc="reading", unit="demo", enabled=progress, leave=False) as bar:
                for name in names:
                    try:
                        arrays.append(ds.read_demo(name))
                        readable.append(name)
                    except DatasetError as error:
                        unreadable[name] = str(error).removeprefix(f"{path}: ")
                    bar.update(1)
            used_map = ds.column_map.to_dict() if ds.column_map is not None else None
        result = label_arrays(
            arrays, names=readable, task=task, workflow=workflow, config=config, threads=threads, progress=progress
        )
        result.source_sha256 = digest.result()
    if unreadable:
        by_name = {d.name: d for d in result.demos}
        result.demos = [by_name[n] if n in by_name else _unreadable(n, 0, unreadable[n]) for n in names]
    # A member of data not named demo_N is reported, not silently left out.
    result.demos += [
        _unreadable(n, 0, f"data/{n} is not named demo_N, so it is not read as a demo (rename it to label it)")
        for n in others
    ]
    result.source = str(path)
    result.column_map = used_map
    return result
