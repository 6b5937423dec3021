"""Labelling accuracy against the ground truth of scripted demonstrations (docs/label_accuracy.md).

    python -m keypose.sim.accuracy can.hdf5 --task can [--reference] [--json report.json]

Labels every demo with the task's preset and shipped workflow (or the given ones) and compares
each labelled event with the ground-truth frame of the same type and order (``gt_<type>``
attributes, docs/demos.md): the k-th labelled grasp against the k-th true grasp, and so on.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections import Counter, defaultdict
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import DatasetError, KeyposeError
from ..robomimic import RobomimicDataset
from .groundtruth import EVENT_TYPES


@dataclass
class EventStats:
    """Frame errors (labelled minus true) of one event type."""

    errors: list[int] = field(default_factory=list)
    unmatched: int = 0  # labelled events the labeller found no trajectory evidence for
    without_truth: int = 0  # labelled events with no true event of that order
    missing: int = 0  # true events the labeller did not produce

    def row(self) -> dict:
        e = np.abs(np.asarray(self.errors, dtype=float))
        signed = np.asarray(self.errors, dtype=float)
        return {
            "n": int(e.size),
            "median": float(np.median(e)) if e.size else None,
            "p95": float(np.percentile(e, 95)) if e.size else None,
            "max": float(e.max()) if e.size else None,
            "mean_signed": float(signed.mean()) if e.size else None,
            "exact": float((e == 0).mean()) if e.size else None,
            "unmatched": self.unmatched,
            "without_truth": self.without_truth,
            "missing": self.missing,
        }


@dataclass
class AccuracyReport:
    dataset: str
    task: str
    demos: int
    flagged: int
    flag_reasons: dict
    events: dict  # type -> EventStats
    label_seconds: float = 0.0

    @property
    def flagged_fraction(self) -> float:
        return self.flagged / self.demos if self.demos else 0.0

    def to_dict(self) -> dict:
        return {
            "dataset": self.dataset,
            "task": self.task,
            "demos": self.demos,
            "flagged": self.flagged,
            "flagged_fraction": self.flagged_fraction,
            "flag_reasons": self.flag_reasons,
            "label_seconds": self.label_seconds,
            "events": {k: v.row() for k, v in self.events.items()},
        }

    def table(self) -> str:
        lines = [
            f"{self.task}: {self.demos} demos, {self.flagged} flagged ({100 * self.flagged_fraction:.1f} %)",
            "| event | n | median abs error | p95 | max | mean signed | exact | unmatched |",
            "|---|---|---|---|---|---|---|---|",
        ]
        for name in EVENT_TYPES:
            if name not in self.events:
                continue
            row = self.events[name].row()
            if not row["n"]:
                continue
            lines.append(
                f"| {name} | {row['n']} | {row['median']:.1f} | {row['p95']:.1f} | "
                f"{row['max']:.0f} | {row['mean_signed']:+.1f} | "
                f"{100 * row['exact']:.0f} % | {row['unmatched']} |"
            )
        if self.flag_reasons:
            lines.append("flag reasons: " + "; ".join(f"{n}x {r}" for r, n in self.flag_reasons.most_common()))
        return "\n".join(lines)


def compare(result, dataset: str | Path) -> AccuracyReport:
    """Compare a :class:`keypose.LabelResult` of ``dataset`` with its ground truth."""
    path = Path(dataset)
    events: dict[str, EventStats] = defaultdict(EventStats)
    reasons: Counter = Counter()
    flagged = 0
    with RobomimicDataset(path) as ds:
        for demo in result.demos:
            if demo.name not in ds.demo_names:
                raise DatasetError(f"{path}: labels name {demo.name}, which the dataset lacks")
            attrs = ds.attrs(demo.name)
            if not any(f"gt_{e}" in attrs for e in EVENT_TYPES):
                raise DatasetError(f"{path}: {demo.name}: no gt_* attributes; not a scripted dataset with ground truth")
            if not demo.ok:
                flagged += 1
                for problem in demo.problems:
                    reasons[_reason(problem)] += 1
            seen: Counter = Counter()
            for event in demo.events:
                kind = event.primitive
                truth = np.asarray(attrs.get(f"gt_{kind}", []), dtype=np.int64)
                k = seen[kind]
                seen[kind] += 1
                stats = events[kind]
                if not event.matched:
                    stats.unmatched += 1
                if k < truth.size:
                    stats.errors.append(int(event.frame) - int(truth[k]))
                else:
                    stats.without_truth += 1
            for kind in EVENT_TYPES:
                truth = np.asarray(attrs.get(f"gt_{kind}", []))
                if kind in {e.primitive for e in demo.events}:
                    events[kind].missing += max(0, truth.size - seen[kind])
    return AccuracyReport(
        dataset=str(path),
        task=str(result.config.preset),
        demos=len(result.demos),
        flagged=flagged,
        flag_reasons=reasons,
        events=dict(events),
    )


def _reason(problem: str) -> str:
    """A flag reason without its frame numbers, for counting."""
    import re

    return re.sub(r"\d+", "N", problem)


def label_accuracy(
    dataset: str | Path, task: str, workflow=None, config=None, threads: int = 0, progress: bool = True
) -> AccuracyReport:
    """Label ``dataset`` (task preset and shipped workflow by default) and compare with its truth."""
    import time

    try:
        from ..labelling import label
    except ImportError as error:  # the compiled core is missing
        raise KeyposeError(f"the labeller cannot be imported ({error}); build the package") from None
    start = time.perf_counter()
    result = label(dataset, task=task, workflow=workflow, config=config, threads=threads, progress=progress)
    seconds = time.perf_counter() - start
    report = compare(result, dataset)
    report.task = task
    report.label_seconds = seconds
    return report


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m keypose.sim.accuracy",
        description="Labelling accuracy against the ground truth of scripted demos.",
    )
    parser.add_argument("dataset", nargs="+", help="scripted robomimic HDF5 file(s)")
    parser.add_argument("--task", required=True, help="task preset and shipped workflow")
    parser.add_argument("--workflow", default=None, help="workflow file (default: shipped)")
    parser.add_argument(
        "--reference", action="store_true", help="the authors' labeller (reference mode) instead of the defaults"
    )
    parser.add_argument("--json", default=None, help="write the report(s) as JSON here")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    args = parser.parse_args(argv)
    reports = []
    try:
        config = None
        if args.reference:
            from ..config import AUTHORS_REFERENCE, preset

            config = preset(args.task, **AUTHORS_REFERENCE)
        for dataset in args.dataset:
            report = label_accuracy(dataset, args.task, workflow=args.workflow, config=config, progress=not args.quiet)
            print(f"{dataset}")
            print(report.table())
            reports.append(report.to_dict())
    except KeyposeError as error:
        print(f"accuracy: error: {error}", file=sys.stderr)
        return 2
    if args.json:
        from ..outputs import write_text

        write_text(args.json, json.dumps(reports, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
