"""`keypose experiment transfer`: the cached, resumable transfer experiment (docs/transfer.md);
`keypose experiment curves`: learning curves from its records and logs (docs/policy.md)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path


def register(subparsers) -> None:
    from ..transfer.experiment import PRESETS, ROBOTS, TASKS
    from ..transfer.rollout import METHODS

    p = subparsers.add_parser(
        "experiment",
        help="run a whole experiment, every stage cached",
        description="Experiments made of keypose commands, each stage cached.",
    )
    sub = p.add_subparsers(dest="experiment", metavar="EXPERIMENT", required=True)
    t = sub.add_parser(
        "transfer",
        help="the paper's Table II: DP, KP, KP+Reach on Panda, Kinova3, UR5e",
        description="Scripted Panda demos, labels, predictors, DP and KP policies, reachability maps and the "
        "evaluation grid; a stage whose output exists is skipped (training resumes, evaluation "
        "continues its episode log), so an interrupted run continues where it stopped. Writes "
        "OUTPUT/table.json with the success rates (mean and std over checkpoints).",
    )
    t.add_argument("-o", "--output", required=True, help="experiment folder (the cache)")
    t.add_argument(
        "--preset",
        choices=sorted(PRESETS),
        default="cpu",
        help="cpu: 1 training seed x 3 checkpoints x 20 episodes per cell; paper: 3 x 3 x 50; "
        "smoke: every stage at toy size in minutes (checks an installation, measures nothing)",
    )
    t.add_argument("--tasks", default=",".join(TASKS))
    t.add_argument("--robots", default=",".join(ROBOTS))
    t.add_argument("--methods", default=",".join(METHODS))
    t.add_argument(
        "--seeds",
        default=None,
        help="training seeds, comma-separated (default: the preset's; cpu 0, paper 0,1,2); "
        "the seeds already trained and evaluated are reused",
    )
    t.add_argument(
        "--workers", type=int, default=None, help="processes for demos and evaluation (default: the preset's, 2)"
    )
    t.add_argument(
        "--max-minutes",
        type=float,
        default=0.0,
        help="stop between stages (training: at an epoch end) after this many minutes; rerun to continue",
    )
    t.set_defaults(func=run)
    c = sub.add_parser(
        "curves",
        help="learning curves: success of the kept checkpoints against steps and CPU-hours",
        description="Join the training records (RUN/policy/*.json, written beside each checkpoint) with the "
        "episode logs (RUN/eval/*.jsonl) on the weight files' sha256 and write RUN/curves.json and "
        "RUN/curves.png: success against gradient steps and CPU-hours per run and method, and RUN/curves.md "
        "with the tables (success and failure classes per checkpoint).",
    )
    c.add_argument("run", help="experiment folder (or any folder with policy/*.json and eval/*.jsonl)")
    c.set_defaults(func=run_curves)


def _names(text: str, allowed: tuple, what: str) -> tuple:
    from ..errors import KeyposeError

    names = tuple(n.strip() for n in text.split(",") if n.strip())
    bad = [n for n in names if n not in allowed]
    if bad or not names:
        raise KeyposeError(f"--{what}: {', '.join(bad) or 'nothing given'}; choose from {', '.join(allowed)}")
    return names


def _seeds(text: str | None) -> list[int] | None:
    from ..errors import KeyposeError

    if text is None:
        return None
    try:
        return [int(s) for s in text.split(",") if s.strip()]
    except ValueError:
        raise KeyposeError(f"--seeds: {text!r} is not a comma-separated list of integers") from None


def run(args: argparse.Namespace) -> int:
    from ..transfer.experiment import ROBOTS, TASKS, run_experiment
    from ..transfer.rollout import METHODS

    exp = run_experiment(
        args.output,
        args.preset,
        tasks=_names(args.tasks, TASKS, "tasks"),
        robots=_names(args.robots, ROBOTS, "robots"),
        methods=_names(args.methods, METHODS, "methods"),
        max_minutes=args.max_minutes,
        workers=args.workers,
        seeds=_seeds(args.seeds),
    )
    from ..outputs import write_text as atomic_write_text
    from ..transfer.report import markdown, plot

    table = exp.table()
    rows = [{"task": t, "robot": r, "method": m, **v} for (t, r, m), v in sorted(table.items())]
    out = Path(args.output)
    atomic_write_text(out / "table.json", json.dumps(rows, indent=2) + "\n")
    atomic_write_text(out / "report.md", markdown(table))
    if table:
        plot(table, out / "success.png")
    print(markdown(table))
    print(f"wrote {out / 'table.json'}, {out / 'report.md'} and {out / 'success.png'}")
    return 0


def run_curves(args: argparse.Namespace) -> int:
    from ..errors import KeyposeError
    from ..outputs import write_text
    from ..transfer.curves import learning_curves, markdown_curves, plot_curves

    root = Path(args.run)
    records, logs = sorted(root.glob("policy/*.json")), sorted(root.glob("eval/*.jsonl"))
    if not records or not logs:
        raise KeyposeError(
            f"{root}: needs training records in policy/*.json and episode logs in eval/*.jsonl "
            f"(found {len(records)} and {len(logs)})"
        )
    curves = learning_curves(records, logs)
    if not curves:
        raise KeyposeError(f"{root}: no episode log ran a kept checkpoint of these training records")
    write_text(root / "curves.json", json.dumps(curves, indent=1) + "\n")
    plot_curves(curves, root / "curves.png")
    write_text(root / "curves.md", markdown_curves(curves))
    for curve in curves:
        points = ", ".join(f"{p['step'] / 1000:.1f}k: {100 * p['success']:.0f} %" for p in curve["points"])
        print(f"{curve['task']} {curve['robot']} {curve['method']} seed {curve['seed']}: {points}")
    print(f"wrote {root / 'curves.json'}, {root / 'curves.md'} and {root / 'curves.png'}")
    return 0
