"""`keypose eval`: a method on a target robot, episodes of the closed loop (docs/transfer.md)."""

from __future__ import annotations

import argparse
import json

from ..outputs import write_text


def register(subparsers) -> None:
    from ..policy.engine import SAMPLERS
    from ..transfer.evaluate import BACKENDS, MAX_STEPS
    from ..transfer.rollout import METHODS

    p = subparsers.add_parser(
        "eval",
        help="evaluate a policy (DP, KP, KP+Reach) on a robot in robosuite",
        description="Run episodes of propose-filter-generate (or plain DP) in robosuite on the target arm with the "
        "Panda gripper; one JSON line per episode goes to --output, which is also the cache: an "
        "interrupted evaluation continues where it stopped. Episode e starts from the same state for "
        "every method and robot.",
    )
    p.add_argument("--task", choices=("can", "square"), required=True)
    p.add_argument("--robot", choices=("Panda", "Kinova3", "UR5e"), required=True)
    p.add_argument("--method", choices=METHODS, required=True)
    p.add_argument("--policy", required=True, help="policy weight file (DP for dp, KP otherwise)")
    p.add_argument("--predictor", default=None, help="keypose predictor weight file (kp, kp+reach)")
    p.add_argument("--reach", default=None, help="the target robot's reachability map (kp+reach)")
    p.add_argument("--episodes", type=int, default=50)
    p.add_argument("--seed", type=int, default=0, help="evaluation seed (initial states)")
    p.add_argument("--max-steps", type=int, default=MAX_STEPS, help=f"step limit per episode (default {MAX_STEPS})")
    p.add_argument(
        "--sampler",
        choices=SAMPLERS,
        default="ddim",
        help="the policy's sampler (default ddim; diffusion_policy evaluates with ddpm)",
    )
    p.add_argument(
        "--denoise-steps",
        type=int,
        default=10,
        help="denoising steps per chunk (default 10; ddpm: use 100, the training schedule)",
    )
    p.add_argument("--workers", type=int, default=1, help="worker processes (or Ray CPUs)")
    p.add_argument(
        "--backend",
        choices=BACKENDS,
        default="local",
        help="local: worker processes on this machine; ray: Ray tasks (keypose[ray])",
    )
    p.add_argument("--address", default=None, help="Ray cluster address (default: a local Ray instance)")
    p.add_argument("-o", "--output", default=None, help="episode log, JSON lines (also the cache)")
    p.add_argument(
        "--filmstrip",
        default=None,
        metavar="PNG",
        help="instead of evaluating: render episode --filmstrip-episode into this PNG "
        "(frames over time, the paper's Fig. 3)",
    )
    p.add_argument("--filmstrip-episode", type=int, default=0)
    p.add_argument("--summary", default=None, help="also write the summary as JSON here")
    p.add_argument("--quiet", action="store_true")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from ..errors import KeyposeError
    from ..transfer.evaluate import EvalSpec, evaluate

    spec = EvalSpec(
        task=args.task,
        robot=args.robot,
        method=args.method,
        policy=args.policy,
        predictor=args.predictor,
        reach=args.reach,
        seed=args.seed,
        max_steps=args.max_steps,
        sampler=args.sampler,
        steps=args.denoise_steps,
    )
    if args.filmstrip:
        from ..transfer.filmstrip import filmstrip

        row = filmstrip(spec, args.filmstrip, episode=args.filmstrip_episode)
        print(
            f"{args.task} {args.robot} {args.method} episode {args.filmstrip_episode}: {row['outcome']} "
            f"after {row['steps']} steps; wrote {args.filmstrip}"
        )
        return 0
    if not args.output:
        raise KeyposeError("eval needs -o/--output (the episode log), or --filmstrip PNG")
    summary = evaluate(
        spec,
        args.episodes,
        args.output,
        workers=args.workers,
        backend=args.backend,
        address=args.address,
        progress=not args.quiet,
    )
    acc = (
        ""
        if summary.get("acceptance") is None
        else (f", filter acceptance {summary['acceptance']:.1%}, fallback {summary['fallback_rate']:.1%}")
    )
    share = summary.get("planning_share_of_simulation")
    print(
        f"{args.task} {args.robot} {args.method}: success {summary['success_rate']:.3f} over "
        f"{summary['episodes']} episodes, mean {summary['mean_steps']:.0f} steps{acc}"
        + (f"; planning time {share:.0%} of simulation time" if share is not None else "")
    )
    if args.summary:
        write_text(args.summary, json.dumps(summary, indent=2) + "\n")
    return 0
