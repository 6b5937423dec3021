"""`keypose demo`: the README's main job, end to end on a small dataset.

Generates a handful of scripted Square demonstrations in robosuite (or reuses them), some with a
missed grasp and a re-grasp, labels them with the shipped Square workflow and preset, writes the
label file, prints the summary and writes the timeline figure of one demo. No VLM server is
needed. Without robosuite, or with --synthetic, it uses synthetic demos instead.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from ..errors import KeyposeError


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "demo", help="label a small scripted dataset end to end", description=__doc__.split("\n\n")[1]
    )
    p.add_argument("--out", default="out/demo", help="output folder (default: out/demo)")
    p.add_argument("-n", "--demos", type=int, default=5, help="demos to make (default: 5)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument(
        "--retry-prob",
        type=float,
        default=0.4,
        help="share of scripted demos with a missed grasp and a re-grasp (default: 0.4)",
    )
    p.add_argument(
        "--synthetic", action="store_true", help="synthetic demos (no simulator) instead of scripted robosuite ones"
    )
    p.add_argument(
        "--workers",
        type=int,
        default=max(1, min(os.cpu_count() or 1, 4)),
        help="simulator worker processes (default: the cores, at most 4)",
    )
    p.add_argument(
        "--plot-demo",
        default=None,
        help="demo whose timeline to draw (default: the first with a re-grasp, else demo_0)",
    )
    p.set_defaults(func=run)


def _scripted(out: Path, n: int, seed: int, retry_prob: float, workers: int) -> Path | None:
    """The scripted Square dataset, made or reused; None when the simulator is unavailable."""
    dataset = out / f"square_scripted_{n}_seed{seed}_retry{retry_prob:g}.hdf5"
    if dataset.exists():
        print(f"reusing {dataset}")
        return dataset
    try:
        from ..sim.expert import ExpertConfig
        from ..sim.generate import generate
        from ..sim.render import configure_gl

        configure_gl()
        config = ExpertConfig(retry_prob=retry_prob)
    except ImportError as error:
        print(f"robosuite is not available ({error}); using synthetic demos", file=sys.stderr)
        return None
    out.mkdir(parents=True, exist_ok=True)
    try:
        report = generate("square", n, seed, dataset, workers=workers, config=config)
    except ImportError as error:
        print(f"robosuite is not available ({error}); using synthetic demos", file=sys.stderr)
        return None
    print(report.summary())
    return dataset


def _synthetic(out: Path, n: int, seed: int) -> Path:
    from ..sim.synthetic import write_synthetic_dataset

    dataset = out / f"synthetic_{n}_seed{seed}.hdf5"
    if dataset.exists():
        print(f"reusing {dataset}")
    else:
        write_synthetic_dataset(dataset, n_demos=n, seed=seed)
        print(f"made {dataset} ({n} synthetic pick-and-place demos)")
    return dataset


def run(args: argparse.Namespace) -> int:
    from ..config import preset
    from ..labelfile import write_labels
    from ..labelling import label
    from ..plotting import plot_demo, save_figure

    if args.demos < 1:
        raise KeyposeError(f"-n must be at least 1, got {args.demos}")
    if not 0.0 <= args.retry_prob <= 1.0:
        raise KeyposeError(f"--retry-prob must be in [0, 1], got {args.retry_prob}")
    out = Path(args.out)
    dataset = None if args.synthetic else _scripted(out, args.demos, args.seed, args.retry_prob, args.workers)
    if dataset is None:
        dataset = _synthetic(out, args.demos, args.seed)
    config = preset("square")
    result = label(dataset, task="square", config=config)
    labels = write_labels(result, out / "labels.hdf5")
    print(result.summary())
    # What ordinal matching (the authors' way of pairing events with gripper intervals) would
    # have done with the same demos, everything else equal.
    ordinal = label(dataset, task="square", config=preset("square", matching="ordinal"), progress=False)
    moved = [a.name for a, o in zip(result, ordinal) if [e.frame for e in a.events] != [e.frame for e in o.events]]
    print(
        f"ordinal matching (as the authors pair events) labels {len(moved)} of {len(result)} demos "
        f"differently{': ' + ', '.join(moved) if moved else ''}"
    )
    print(f"wrote {labels}")
    if args.plot_demo is not None:
        name = args.plot_demo if str(args.plot_demo).startswith("demo_") else f"demo_{args.plot_demo}"
        try:
            demo = result[name]
        except KeyError:
            raise KeyposeError(f"no demo {name!r} in {dataset}") from None
    else:
        drawable = [d for d in result if len(d.arrays)]
        if not drawable:
            print("no demo could be labelled: no figure")
            return 0
        demo = next((d for d in drawable if d.notes), drawable[0])
    figure = plot_demo(demo, config)
    path = save_figure(figure, out / f"timeline_{demo.name}.png")
    print(f"wrote {path} (the labelling timeline of {demo.name})")
    return 0
