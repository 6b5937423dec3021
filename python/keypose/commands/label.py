"""`keypose label DATASET --task square --workflow FILE|auto -o OUT`."""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from ..config import AUTHORS_REFERENCE, PRESETS, preset
from ..errors import ConfigError
from ..lerobot import COLUMN_MAP_PRESETS, ColumnMap, is_lerobot_dataset

#: Exit status of a run that labelled no demo (every demo flagged).
NOTHING_LABELLED = 1
#: Output names that mean a label file; any other name for a LeRobot dataset is a labelled copy.
LABEL_FILE_SUFFIXES = (".hdf5", ".h5")


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "label",
        help="label every demo of a robomimic or LeRobot dataset with keyposes",
        description="Label every demo of a robomimic HDF5 file or every episode of a LeRobot "
        "dataset folder, and write a label file (OUT.hdf5) or, for a LeRobot "
        "dataset, a labelled copy of it (OUT a folder). The input is never modified.",
        epilog="exit status: 0 when at least one demo was labelled; 1 when none could be (every demo "
        "flagged; the output is still written, with each demo's reason); 2 on bad input or "
        "options; 130 when interrupted.",
    )
    p.add_argument("dataset", help="robomimic HDF5 file or LeRobot dataset folder")
    p.add_argument(
        "--task",
        default="square",
        choices=PRESETS,
        help="parameter preset (and shipped workflow) of the task (default: square)",
    )
    p.add_argument(
        "--workflow",
        default=None,
        help="workflow JSON file, or 'auto' for gripper events only (default: the task's shipped workflow)",
    )
    p.add_argument(
        "-o",
        "--output",
        required=True,
        help="label file to write (.hdf5 or .h5); for a LeRobot dataset, a folder "
        "name writes a copy of the dataset with per-frame label features",
    )
    p.add_argument(
        "--map",
        dest="column_map",
        action="append",
        default=[],
        metavar="SPEC",
        help="LeRobot only: which columns hold what, as a preset "
        f"({', '.join(COLUMN_MAP_PRESETS)}), a JSON file, or NAME=COLUMN entries "
        "such as eef_pos=observation.state[0:3] (repeatable; docs/formats.md)",
    )
    p.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="NAME=VALUE",
        help="override a labelling parameter, e.g. --set window=51 --set theta=[0.03,0.02,0.03] (repeatable)",
    )
    p.add_argument(
        "--reference",
        action="store_true",
        help="reproduce the authors' labeller (CQU-finnalweapon/Keyframe_detection) "
        "exactly, demo for demo (--set rules=authors)",
    )
    p.add_argument("--threads", type=int, default=0, help="OpenMP threads (default: all cores)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def parse_overrides(pairs: list[str]) -> dict:
    """NAME=VALUE strings to typed values (JSON where it parses, the string otherwise)."""
    overrides = {}
    for pair in pairs:
        name, sep, value = pair.partition("=")
        if not sep or not name:
            raise ConfigError(f"--set expects NAME=VALUE, got {pair!r}")
        try:
            overrides[name.strip()] = json.loads(value)
        except json.JSONDecodeError:
            overrides[name.strip()] = value
    return overrides


def parse_column_map(specs: list[str]) -> ColumnMap | None:
    """``--map`` values to a column map: a preset or JSON file first (optional), then
    NAME=VALUE entries that change it (numbers are read as JSON)."""
    if not specs:
        return None
    base, entries = (specs[0], specs[1:]) if "=" not in specs[0] else (None, specs)
    values = ColumnMap.load(base).to_dict() if base is not None else {}
    for entry in entries:
        name, sep, value = entry.partition("=")
        if not sep or not name.strip():
            raise ConfigError(f"--map expects a preset, a JSON file or NAME=COLUMN, got {entry!r}")
        try:
            parsed = json.loads(value)  # numbers and null; a column name is not JSON
        except json.JSONDecodeError:
            parsed = value.strip()
        values[name.strip()] = parsed if parsed is None or isinstance(parsed, (int, float, str)) else value.strip()
    return ColumnMap.from_dict(values, "--map")


def run(args: argparse.Namespace) -> int:
    from ..labelfile import write_labels
    from ..labelling import label

    overrides = parse_overrides(args.overrides)
    if args.reference:
        overrides = {**AUTHORS_REFERENCE, **overrides}
    config = preset(args.task, **overrides)
    lerobot = is_lerobot_dataset(args.dataset)
    if args.column_map and not lerobot:
        raise ConfigError(f"--map applies to LeRobot datasets; {args.dataset} is not one")
    start = time.perf_counter()
    result = label(
        args.dataset,
        task=args.task,
        workflow=args.workflow,
        config=config,
        threads=args.threads,
        progress=not args.quiet,
        column_map=parse_column_map(args.column_map),
    )
    if lerobot and Path(args.output).suffix.lower() not in LABEL_FILE_SUFFIXES:
        from ..lerobot.labelled_copy import write_labelled_copy

        write_labelled_copy(result, args.output)
    else:
        write_labels(result, args.output)
    elapsed = time.perf_counter() - start
    print(result.summary())
    print(f"wrote {args.output} in {elapsed:.2f} s")
    if len(result.flagged) == len(result.demos):
        print(f"keypose label: no demo of {args.dataset} could be labelled (see the reasons above)", file=sys.stderr)
        return NOTHING_LABELLED
    return 0
