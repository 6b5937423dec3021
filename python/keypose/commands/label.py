"""`keypose label DATASET --task square --workflow FILE|auto -o OUT`."""
from __future__ import annotations

import argparse
import json
import time

from ..config import AUTHORS_REFERENCE, PRESETS, preset
from ..errors import ConfigError


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "label", help="label every demo of a robomimic dataset with keyposes",
        description="Label every demo of a robomimic HDF5 dataset and write a label file. "
                    "The input is never modified.")
    p.add_argument("dataset", help="robomimic HDF5 file")
    p.add_argument("--task", default="square", choices=PRESETS,
                   help="parameter preset (and shipped workflow) of the task (default: square)")
    p.add_argument("--workflow", default=None,
                   help="workflow JSON file, or 'auto' for gripper events only "
                        "(default: the task's shipped workflow)")
    p.add_argument("-o", "--output", required=True, help="label file to write (HDF5)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="NAME=VALUE",
                   help="override a labelling parameter, e.g. --set window=51 "
                        "--set theta=[0.03,0.02,0.03] (repeatable)")
    p.add_argument("--reference", action="store_true",
                   help="reproduce the authors' labeller (CQU-finnalweapon/Keyframe_detection) "
                        "exactly, demo for demo (--set rules=authors)")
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


def run(args: argparse.Namespace) -> int:
    from ..labelfile import write_labels
    from ..labelling import label

    overrides = parse_overrides(args.overrides)
    if args.reference:
        overrides = {**AUTHORS_REFERENCE, **overrides}
    config = preset(args.task, **overrides)
    start = time.perf_counter()
    result = label(args.dataset, task=args.task, workflow=args.workflow, config=config,
                   threads=args.threads, progress=not args.quiet)
    write_labels(result, args.output)
    elapsed = time.perf_counter() - start
    print(result.summary())
    print(f"wrote {args.output} in {elapsed:.2f} s")
    return 0
