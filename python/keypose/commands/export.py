"""`keypose export predictor` and `keypose export policy`: a checkpoint's weights as the C++
engine's weight file."""

from __future__ import annotations

import argparse
from pathlib import Path


def register(subparsers) -> None:
    e = subparsers.add_parser("export", help="export a trained network to the C++ weight file")
    esub = e.add_subparsers(dest="network", metavar="NETWORK", required=True)
    ep = esub.add_parser(
        "predictor",
        help="the keypose predictor",
        description="Write a predictor checkpoint's EMA weights as a weight file (format: docs/predictor.md).",
    )
    ep.add_argument("checkpoint")
    ep.add_argument("-o", "--output", required=True, help="weight file to write, e.g. square.kpw")
    ep.add_argument(
        "--which",
        choices=("ema", "model"),
        default="ema",
        help="ema: the averaged weights (default); model: the raw student",
    )
    ep.add_argument(
        "--confidence-sigma", type=float, default=None, help="override the confidence noise level stored in the header"
    )
    ep.set_defaults(func=run_export)
    epp = esub.add_parser(
        "policy",
        help="a diffusion policy",
        description="Write a policy checkpoint's EMA weights as a weight file (docs/policy.md).",
    )
    epp.add_argument("checkpoint")
    epp.add_argument("-o", "--output", required=True, help="weight file to write, e.g. square_kp.kpw")
    epp.add_argument(
        "--which",
        choices=("ema", "model"),
        default="ema",
        help="ema: the averaged weights (default); model: the raw network",
    )
    epp.set_defaults(func=run_export_policy)


def run_export(args: argparse.Namespace) -> int:
    from ..predictor.export import export_predictor_checkpoint
    from ..predictor.training import load_checkpoint, model_from_checkpoint

    state = load_checkpoint(args.checkpoint)
    model = model_from_checkpoint(state, args.which)
    export_predictor_checkpoint(model, state, Path(args.output), args.confidence_sigma)
    print(f"wrote {args.output} ({model.num_parameters()} parameters, step {state['step']})")
    return 0


def run_export_policy(args: argparse.Namespace) -> int:
    from ..policy.export import export_checkpoint
    from ..policy.training import load_policy_checkpoint

    state = load_policy_checkpoint(args.checkpoint)
    export_checkpoint(state, Path(args.output), args.which)
    print(f"wrote {args.output} ({state['model_config']['kind']} policy, epoch {state['epoch']})")
    return 0
