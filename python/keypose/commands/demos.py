"""`keypose demos --task square -n 200 --seed 0 -o FILE`: scripted demonstrations in robosuite."""

from __future__ import annotations

import argparse
import os
from pathlib import Path

from ..errors import KeyposeError


def _probabilities(text: str) -> tuple[float, float, float]:
    try:
        values = tuple(float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected three comma-separated numbers, got {text!r}")
    if len(values) != 3 or min(values) < 0 or sum(values) <= 0:
        raise argparse.ArgumentTypeError(f"expected three non-negative numbers, got {text!r}")
    return values


def register(subparsers) -> None:
    from ..sim.modes import EXPERT_PRESETS, SQUARE_MODE_PROBS, SQUARE_MODES

    modes = ", ".join(f"{name}" for name, _ in SQUARE_MODES.values())
    p = subparsers.add_parser(
        "demos",
        help="generate scripted robosuite demonstrations (robomimic HDF5)",
        description="Run the scripted expert in robosuite until N attempts have succeeded and "
        "write them, with ground-truth event frames, as a robomimic HDF5 file "
        "(format: docs/demos.md). The same seed gives the same file for any number "
        "of workers.",
    )
    p.add_argument(
        "--task",
        required=True,
        choices=("can", "square"),
        help="can: PickPlaceCan; square: NutAssemblySquare (three insertion modes)",
    )
    p.add_argument("-n", "--num-demos", type=int, default=200, help="successful demos to keep (default: 200)")
    p.add_argument("--seed", type=int, default=0, help="seed of the run (default: 0)")
    p.add_argument("-o", "--output", required=True, help="HDF5 file to write")
    p.add_argument(
        "--workers",
        type=int,
        default=max(1, min(os.cpu_count() or 1, 8)),
        help="worker processes (default: the number of cores, at most 8)",
    )
    p.add_argument(
        "--robot", default="Panda", choices=("Panda", "Kinova3", "UR5e"), help="arm (default: Panda, the source robot)"
    )
    p.add_argument(
        "--gripper",
        default="PandaGripper",
        help="gripper model, or 'default' for the arm's own (default: PandaGripper)",
    )
    p.add_argument(
        "--preset",
        choices=EXPERT_PRESETS,
        default="ph",
        help="ph: a proficient operator, demos like robomimic's proficient-human sets "
        "(default); mh: the slow, hesitant expert of the earlier datasets, whose "
        "grasp side follows the insertion mode (docs/demos.md)",
    )
    p.add_argument(
        "--retry-prob",
        type=float,
        default=0.0,
        help="probability of a missed grasp followed by a re-grasp in a demo (default: 0)",
    )
    p.add_argument(
        "--mode-probs",
        type=_probabilities,
        default=SQUARE_MODE_PROBS,
        metavar="P0,P1,P2",
        help=f"Square insertion mode probabilities ({modes}; default: {','.join(str(v) for v in SQUARE_MODE_PROBS)})",
    )
    p.add_argument("--valid-fraction", type=float, default=0.1, help="share of demos in mask/valid (default: 0.1)")
    p.add_argument(
        "--max-attempts", type=int, default=None, help="give up after this many attempts (default: 3 N + 20)"
    )
    p.add_argument("--force", action="store_true", help="replace OUTPUT if it exists")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from ..sim.expert import ExpertConfig
    from ..sim.generate import generate

    output = Path(args.output)
    if output.exists() and not args.force:
        raise KeyposeError(f"{output} exists; pass --force to replace it")
    if output.is_dir():
        raise KeyposeError(f"{output} is a directory; give a file name")
    if args.num_demos < 1:
        raise KeyposeError(f"-n must be at least 1, got {args.num_demos}")
    config = ExpertConfig.preset(args.preset, retry_prob=args.retry_prob, mode_probs=args.mode_probs)
    report = generate(
        args.task,
        args.num_demos,
        args.seed,
        output,
        workers=args.workers,
        robot=args.robot,
        gripper=None if args.gripper == "default" else args.gripper,
        config=config,
        valid_fraction=args.valid_fraction,
        max_attempts=args.max_attempts,
        progress=not args.quiet,
    )
    print(report.summary())
    return 0
