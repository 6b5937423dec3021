"""`keypose assess predictor` and `keypose assess policy`: a trained network measured on held-out
demos."""

from __future__ import annotations

import argparse

from ..outputs import write_text


def register(subparsers) -> None:
    a = subparsers.add_parser("assess", help="measure a trained network on held-out demos")
    asub = a.add_subparsers(dest="network", metavar="NETWORK", required=True)
    ap = asub.add_parser(
        "predictor",
        help="the keypose predictor",
        description="Stage accuracy and best-of-N / most-confident position and rotation "
        "errors against the labelled next keypose on held-out demos; on "
        "Square, insertion modes among the candidates "
        "(docs/predictor_quality.md).",
    )
    ap.add_argument("weights", help="weight file")
    ap.add_argument("labels", help="label file")
    ap.add_argument("--dataset", default=None, help="source dataset (default: beside the label file)")
    ap.add_argument("--candidates", type=int, default=24)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--stride", type=int, default=1, help="assess every STRIDE-th step")
    ap.add_argument(
        "--split",
        choices=("valid", "train", "all"),
        default="valid",
        help="valid: the held-out demos recorded in the weight file (default); train: the training demos; all",
    )
    ap.add_argument("--json", default=None, help="also write the metrics as JSON here")
    ap.add_argument("--no-hash-check", action="store_true")
    ap.add_argument("--quiet", action="store_true")
    ap.set_defaults(func=run_assess)
    pp = asub.add_parser(
        "policy",
        help="a diffusion policy",
        description="Chunk errors (position cm, rotation degrees, gripper) per stage on held-out "
        "demos, a figure of predicted against demonstrated chunks, and for KP on "
        "Square the mode-following check (docs/policy.md).",
    )
    pp.add_argument("weights", help="policy weight file")
    pp.add_argument("labels", help="label file")
    pp.add_argument("--dataset", default=None, help="source dataset (default: beside the label file)")
    pp.add_argument(
        "--split",
        choices=("valid", "train"),
        default="valid",
        help="valid: the held-out demos recorded in the weight file (default)",
    )
    pp.add_argument("--stride", type=int, default=8, help="assess every STRIDE-th step (default 8, one per chunk)")
    pp.add_argument("--sampler", choices=("ddim", "ddpm"), default="ddim")
    pp.add_argument("--steps", type=int, default=10, help="sampling steps (default 10 DDIM steps)")
    pp.add_argument("--seed", type=int, default=0)
    pp.add_argument("--plot", default=None, help="write the chunk figure of one demo here (.png, .pdf, .svg)")
    pp.add_argument(
        "--modes", type=int, default=200, help="held-out Square states for the mode-following check (KP only; 0: skip)"
    )
    pp.add_argument("--json", default=None, help="also write the metrics as JSON here")
    pp.add_argument("--no-hash-check", action="store_true")
    pp.add_argument("--quiet", action="store_true")
    pp.set_defaults(func=run_assess_policy)


def run_assess(args: argparse.Namespace) -> int:
    from ..predictor.evaluate import assess_predictor

    result = assess_predictor(
        args.weights,
        args.labels,
        args.dataset,
        candidates=args.candidates,
        seed=args.seed,
        stride=args.stride,
        split=args.split,
        check_hash=not args.no_hash_check,
        progress=not args.quiet,
    )
    return _report(result, args)


def _report(result, args: argparse.Namespace) -> int:
    """Prints an assessment's table and writes its JSON where --json asks."""
    print(result.table())
    if args.json:
        write_text(args.json, result.to_json() + "\n")
        print(f"wrote {args.json}")
    return 0


def run_assess_policy(args: argparse.Namespace) -> int:
    from ..policy.assess import assess_policy

    result = assess_policy(
        args.weights,
        args.labels,
        args.dataset,
        split=args.split,
        stride=args.stride,
        sampler=args.sampler,
        steps=args.steps,
        seed=args.seed,
        mode_states=args.modes,
        check_hash=not args.no_hash_check,
        progress=not args.quiet,
    )
    if args.plot:
        result.plot(args.plot)
        print(f"wrote {args.plot}")
    return _report(result, args)
