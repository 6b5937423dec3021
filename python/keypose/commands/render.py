"""`keypose render DATASET --demo 0 --fps 10 -o DIR`: frames of a demo, each stamped with its index."""

from __future__ import annotations

import argparse


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "render",
        help="re-render a demo's frames from its saved states",
        description="Re-render a demo of a robomimic dataset from its saved simulator states, "
        "offscreen, sampling frames uniformly at FPS and drawing each frame's "
        "trajectory index (0-indexed, 20 Hz) on it. Writes frame_NNNNN.png and "
        "frames.json to DIR. Without a GPU it uses OSMesa (MUJOCO_GL=osmesa).",
    )
    p.add_argument("dataset", help="robomimic HDF5 file with states and env_args")
    p.add_argument("--demo", default="0", help="demo number or name (default: 0)")
    p.add_argument(
        "--fps", type=float, default=10.0, help="sampling rate, frames per second of the 20 Hz demo (default: 10)"
    )
    p.add_argument("-o", "--output", required=True, help="directory for the frames")
    p.add_argument("--camera", default="agentview", help="camera name (default: agentview)")
    p.add_argument("--size", type=int, default=512, help="image width and height in pixels (default: 512)")
    p.add_argument("--force", action="store_true", help="replace frames already in DIR")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from ..sim.render import configure_gl

    configure_gl()  # before robosuite is imported
    from ..sim.render import render_demo

    paths = render_demo(
        args.dataset,
        args.demo,
        args.output,
        fps=args.fps,
        camera=args.camera,
        size=args.size,
        force=args.force,
        progress=not args.quiet,
    )
    print(f"wrote {len(paths)} frames of demo {args.demo} to {args.output}")
    return 0
