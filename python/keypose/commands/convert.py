"""`keypose convert robosuite RAW.hdf5 -o robomimic.hdf5`: raw recordings to robomimic files."""

from __future__ import annotations

import argparse


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "convert",
        help="convert raw recordings into robomimic datasets",
        description="Convert demonstrations recorded in another layout into robomimic HDF5 "
        "files that keypose labels and trains on.",
    )
    sub = p.add_subparsers(dest="source", metavar="SOURCE", required=True)
    r = sub.add_parser(
        "robosuite",
        help="robosuite's own recordings (states and actions, no observations)",
        description="Replay every state of a robosuite recording in robosuite 1.5 and write "
        "robomimic observations (grip-site and hand pose, gripper, joints, the "
        "object's state), the recorded actions and states, and absolute actions "
        "rebuilt from the replayed poses. The recorded model is used for its layout "
        "only: a state that does not fit the replay environment is an error.",
    )
    r.add_argument("raw", help="robosuite recording (HDF5 with data/demo_N/states and actions)")
    r.add_argument("-o", "--output", required=True, help="robomimic HDF5 file to write")
    r.add_argument(
        "--env",
        default=None,
        help="replay environment (default: the recorded one), e.g. PickPlaceCan or "
        "NutAssemblySquare for the one-object variants of a PickPlace or "
        "NutAssembly recording",
    )
    r.add_argument(
        "--segment",
        default=None,
        metavar="START:END",
        help="keep frames [START, END) of each demo (either side may be empty)",
    )
    r.add_argument("--quiet", action="store_true", help="no progress bar")
    r.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from ..sim.convert import convert_robosuite, parse_segment

    path = convert_robosuite(
        args.raw, args.output, env_name=args.env, segment=parse_segment(args.segment), progress=not args.quiet
    )
    print(f"wrote {path}")
    return 0
