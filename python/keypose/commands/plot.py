"""`keypose plot DATASET --demo N -o fig.png`: the labelling timeline and the 3-D path of a demo."""

from __future__ import annotations

import argparse

from ..config import PRESETS


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "plot",
        help="draw the labelling timeline and 3-D path of one demo",
        description="Label one demo of a robomimic dataset and draw the paper's Fig. 1 timeline "
        "(per-axis velocity and position with their labels, merged boundaries, "
        "motion phases, gripper intervals, the workflow's and the corrected event "
        "frames) beside the 3-D end-effector path with its keyposes.",
    )
    p.add_argument("dataset", help="robomimic HDF5 file")
    p.add_argument("--demo", default="0", help="demo number or name (default: 0)")
    p.add_argument(
        "--task",
        default="square",
        choices=PRESETS,
        help="parameter preset (and shipped workflow) of the task (default: square)",
    )
    p.add_argument(
        "--workflow", default=None, help="workflow JSON file, or 'auto' (default: the task's shipped workflow)"
    )
    p.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="NAME=VALUE",
        help="override a labelling parameter, as for keypose label (repeatable)",
    )
    p.add_argument("-o", "--output", required=True, help="image to write (.png, .pdf, .svg)")
    p.add_argument("--no-3d", action="store_true", help="the timeline only")
    p.add_argument("--dpi", type=int, default=None, help="resolution (default: 110)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from ..config import preset
    from ..labelling import label
    from ..plotting import plot_demo, save_figure
    from ..vlm.analyze import resolve_demo_name
    from .label import parse_overrides

    name = resolve_demo_name(args.dataset, args.demo)
    config = preset(args.task, **parse_overrides(args.overrides))
    result = label(args.dataset, task=args.task, workflow=args.workflow, config=config, demos=[name], progress=False)
    demo = result[name]
    figure = plot_demo(demo, config, path_3d=not args.no_3d)
    path = save_figure(figure, args.output, dpi=args.dpi)
    events = ", ".join(f"{e.primitive} {e.frame}" + ("" if e.matched else "?") for e in demo.events)
    print(f"{name}: {demo.status}; events {events or 'none'}")
    for problem in demo.problems:
        print(f"  problem: {problem}")
    for note in demo.notes:
        print(f"  note: {note}")
    print(f"wrote {path}")
    return 0
