"""`keypose train predictor` and `keypose train policy`."""

from __future__ import annotations

import argparse
import time
from pathlib import Path

#: Model and training settings of `--preset small`: trains in a few minutes on 2 CPU cores.
SMALL_PRESET = {
    "embed_dim": 64,
    "hidden_dim": 128,
    "num_blocks": 2,
    "steps": 3000,
    "batch_size": 256,
    "lr": 1e-3,
    "warmup_steps": 200,
    "eval_every": 500,
    "checkpoint_every": 1000,
}


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "train",
        help="train a network (the keypose predictor, a diffusion policy)",
        description="Train a network from a label file and its dataset.",
    )
    sub = p.add_subparsers(dest="network", metavar="NETWORK", required=True)
    t = sub.add_parser(
        "predictor",
        help="the consistency-model keypose predictor",
        description="Consistency training (iCT schedule, EMA target, pseudo-Huber) of the keypose "
        "predictor with its auxiliary stage head, on the unflagged demos of a label file. "
        "Writes checkpoints to OUTPUT and the C++ weight file to --weights "
        "(docs/predictor.md).",
    )
    t.add_argument("labels", help="label file written by `keypose label`, or a labelled LeRobot copy")
    t.add_argument("-o", "--output", required=True, help="checkpoint to write (PyTorch), e.g. square.ckpt")
    t.add_argument(
        "--dataset",
        default=None,
        help="robomimic dataset the labels come from (default: the label file's source_file "
        "in the label file's directory)",
    )
    t.add_argument("--weights", default=None, help="weight file for the C++ engine (default: OUTPUT with suffix .kpw)")
    t.add_argument(
        "--preset",
        choices=("default", "small"),
        default="default",
        help="default: the 0.36 M-parameter model, 20000 steps; small: a 0.09 M model, "
        "3000 steps (minutes on a laptop)",
    )
    t.add_argument("--steps", type=int, default=None, help="training steps")
    t.add_argument("--batch-size", type=int, default=None)
    t.add_argument("--lr", type=float, default=None, help="peak learning rate (AdamW)")
    t.add_argument("--stage-weight", type=float, default=None, help="lambda of L_kp + lambda L_stage")
    t.add_argument(
        "--target-mu0",
        type=float,
        default=None,
        help="EMA target decay mu0 of mu(k) = exp(s0 ln mu0 / N(k)); 0: stop-gradient target",
    )
    t.add_argument("--embed-dim", type=int, default=None)
    t.add_argument("--hidden-dim", type=int, default=None)
    t.add_argument("--blocks", type=int, default=None, help="residual FiLM blocks")
    t.add_argument("--confidence-sigma", type=float, default=None, help="noise level of the confidence")
    t.add_argument("--checkpoint-every", type=int, default=None, help="steps between checkpoints")
    t.add_argument("--eval-every", type=int, default=None, help="steps between validation metrics")
    t.add_argument("--seed", type=int, default=0)
    t.add_argument("--device", default="auto", help="auto (CUDA when present, else CPU), cpu, cuda, cuda:1 ...")
    t.add_argument(
        "--threads",
        type=int,
        default=1,
        help="PyTorch CPU threads (default: 1; the model is small and extra threads mostly "
        "wait on each other, especially on a shared machine)",
    )
    t.add_argument("--resume", default=None, help="continue from this checkpoint (to --steps)")
    t.add_argument(
        "--no-hash-check",
        action="store_true",
        help="accept a dataset whose SHA-256 differs from the one the labels record",
    )
    t.add_argument("--quiet", action="store_true", help="no progress bar (log lines instead)")
    t.set_defaults(func=run_train)
    _register_train_policy(sub)


def _output_paths(args) -> tuple[Path, Path]:
    """The checkpoint (-o) and the weight file (--weights, default: the checkpoint's name with
    suffix .kpw) of a training command."""
    from ..errors import KeyposeError

    output = Path(args.output)
    if output.is_dir():
        raise KeyposeError(f"{output} is a directory; give a checkpoint file name")
    weights = Path(args.weights) if args.weights else output.with_suffix(".kpw")
    if weights.resolve() == output.resolve():
        raise KeyposeError(
            f"the checkpoint and the weight file would both be {output}; name the checkpoint *.ckpt or pass --weights"
        )
    return output, weights


def _configs(args):
    from ..predictor.model import PredictorConfig
    from ..predictor.training import TrainConfig

    preset = SMALL_PRESET if args.preset == "small" else {}
    model_keys = {
        "embed_dim": args.embed_dim,
        "hidden_dim": args.hidden_dim,
        "num_blocks": args.blocks,
        "confidence_sigma": args.confidence_sigma,
    }
    train_keys = {
        "steps": args.steps,
        "batch_size": args.batch_size,
        "lr": args.lr,
        "stage_weight": args.stage_weight,
        "target_mu0": args.target_mu0,
        "checkpoint_every": args.checkpoint_every,
        "eval_every": args.eval_every,
    }
    model = {k: v for k, v in preset.items() if k in PredictorConfig.__dataclass_fields__}
    model.update({k: v for k, v in model_keys.items() if v is not None})
    train = {k: v for k, v in preset.items() if k in TrainConfig.__dataclass_fields__}
    train.update({k: v for k, v in train_keys.items() if v is not None})
    train.update(seed=args.seed, device=args.device)
    return PredictorConfig(**model), TrainConfig(**train)


def run_train(args: argparse.Namespace) -> int:
    import torch

    from ..errors import KeyposeError
    from ..predictor.dataset import load_training_data
    from ..predictor.export import export_predictor_checkpoint
    from ..predictor.training import TrainConfig, load_checkpoint, model_from_checkpoint, train_predictor

    if args.threads > 0:
        torch.set_num_threads(args.threads)
    output, weights = _output_paths(args)
    try:
        model_config, train_config = _configs(args)
    except ValueError as error:
        raise KeyposeError(str(error)) from None
    if args.resume:
        # A resumed run keeps its split (drawn from its seed) and, unless asked, its length.
        resumed_config = load_checkpoint(args.resume)["train_config"]
        keep = {"seed": resumed_config["seed"]}
        if args.steps is None:
            keep["steps"] = resumed_config["steps"]
        train_config = TrainConfig.from_dict({**train_config.to_dict(), **keep})
    data = load_training_data(args.labels, args.dataset, check_hash=not args.no_hash_check, seed=train_config.seed)
    print(data.summary())
    start = time.perf_counter()
    state = train_predictor(
        data, output, model_config=model_config, train_config=train_config, resume=args.resume, progress=not args.quiet
    )
    elapsed = time.perf_counter() - start
    model = model_from_checkpoint(state)
    export_predictor_checkpoint(model, state, weights)
    last = state["history"][-1] if state["history"] else {}
    print(
        f"trained {model.num_parameters()} parameters for {state['step']} steps in {elapsed:.0f} s "
        f"on {train_config.device}; wrote {output} and {weights}"
    )
    if last:
        print(
            "last validation: "
            + ", ".join(f"{k} {v:.4g}" for k, v in last.items() if k.startswith("valid_") or k == "loss_kp")
        )
    return 0


# ------------------------------------------------------------------------------------------
# Policies
# ------------------------------------------------------------------------------------------


def _register_train_policy(sub) -> None:
    from ..policy.config import PRECISIONS, PRESETS
    from ..policy.dataset import OBS_NORMS

    t = sub.add_parser(
        "policy",
        help="a diffusion policy (DP baseline or keypose-guided KP)",
        description="Train diffusion_policy's low-dim transformer (DDPM noise prediction, AdamW, cosine schedule "
        "with warm-up, EMA) on the unflagged demos of a label file. KP conditions on the labelled next "
        "keypose, DP on the observation only. Checkpoints go to OUTPUT every --checkpoint-every "
        "epochs; --resume continues a run exactly; the C++ weight file goes to --weights "
        "(docs/policy.md).",
    )
    t.add_argument("labels", help="label file written by `keypose label`, or a labelled LeRobot copy")
    t.add_argument("-o", "--output", required=True, help="checkpoint to write (PyTorch), e.g. square_kp.ckpt")
    t.add_argument(
        "--kind",
        choices=("dp", "kp"),
        required=True,
        help="dp: the plain Diffusion Policy; kp: conditioned on the next keypose",
    )
    t.add_argument(
        "--preset",
        choices=sorted(PRESETS),
        default="cpu",
        help="cpu: 4 layers x 96 (0.68 M parameters, about an hour for Can on 2 cores); "
        "paper: diffusion_policy's 8 layers x 256 (9 M parameters; a GPU)",
    )
    t.add_argument(
        "--dataset",
        default=None,
        help="robomimic file or LeRobot folder the labels come from (default: the label file's source_file)",
    )
    t.add_argument("--weights", default=None, help="weight file for the C++ engine (default: OUTPUT with suffix .kpw)")
    t.add_argument("--epochs", type=int, default=None, help="training epochs (default: the preset's)")
    t.add_argument("--batch-size", type=int, default=None, help="windows per step (default 256)")
    t.add_argument("--lr", type=float, default=None, help="peak learning rate (default: the preset's)")
    t.add_argument("--checkpoint-every", type=int, default=None, help="epochs between checkpoints")
    t.add_argument(
        "--keep-epochs",
        default=None,
        help="comma-separated epochs whose EMA weights are also written as OUTPUT_STEM.eNNNN.kpw",
    )
    t.add_argument(
        "--max-minutes",
        type=float,
        default=0.0,
        help="stop cleanly (with a checkpoint) at the first epoch end after this many minutes; "
        "--resume continues (default: no limit)",
    )
    t.add_argument(
        "--obs-norm",
        choices=OBS_NORMS,
        default=None,
        help="observation normaliser: minmax per channel, floor (per channel, half range at "
        "least 0.05), global (diffusion_policy's one scale) (default: the preset's)",
    )
    t.add_argument(
        "--precision",
        choices=PRECISIONS,
        default=None,
        help="fp32, or bf16 autocast (CPUs with AVX512-BF16 or AMX, recent GPUs) (default: the preset's)",
    )
    t.add_argument("--seed", type=int, default=0)
    t.add_argument("--device", default="auto", help="auto (CUDA when present, else CPU), cpu, cuda, cuda:1 ...")
    t.add_argument("--threads", type=int, default=0, help="PyTorch CPU threads (default: PyTorch's choice)")
    t.add_argument("--resume", default=None, help="continue from this checkpoint")
    t.add_argument(
        "--no-hash-check",
        action="store_true",
        help="accept a dataset whose SHA-256 differs from the one the labels record",
    )
    t.add_argument("--quiet", action="store_true", help="no progress bar (one log line per epoch)")
    t.set_defaults(func=run_train_policy)


def _policy_configs(args):
    from ..errors import KeyposeError
    from ..policy.config import PRESETS, PolicyConfig
    from ..policy.training import PolicyTrainConfig

    preset = PRESETS[args.preset]
    train = dict(preset["train"])
    overrides = {
        "epochs": args.epochs,
        "batch_size": args.batch_size,
        "lr": args.lr,
        "checkpoint_every": args.checkpoint_every,
        "obs_norm": args.obs_norm,
        "precision": args.precision,
    }
    train.update({k: v for k, v in overrides.items() if v is not None})
    if args.keep_epochs:
        try:
            train["keep_epochs"] = sorted({int(v) for v in args.keep_epochs.split(",") if v.strip()})
        except ValueError:
            raise KeyposeError(f"--keep-epochs must be comma-separated integers, got {args.keep_epochs!r}") from None
    train.update(seed=args.seed, device=args.device, max_minutes=args.max_minutes)
    try:
        return PolicyConfig(kind=args.kind, **preset["model"]), PolicyTrainConfig(**train)
    except ValueError as error:
        raise KeyposeError(str(error)) from None


def run_train_policy(args: argparse.Namespace) -> int:
    import torch

    from ..errors import KeyposeError
    from ..policy.dataset import load_policy_dataset
    from ..policy.export import export_checkpoint
    from ..policy.training import (
        kept_weight_path,
        load_policy_checkpoint,
        record_path,
        train_policy,
        write_training_record,
    )

    if args.threads > 0:
        torch.set_num_threads(args.threads)
    output, weights = _output_paths(args)
    model_config, train_config = _policy_configs(args)
    seed = train_config.seed
    if args.resume:
        resumed = load_policy_checkpoint(args.resume)
        if resumed["model_config"]["kind"] != args.kind:
            raise KeyposeError(f"{args.resume} is a {resumed['model_config']['kind']} policy, not {args.kind}")
        seed = resumed["train_config"]["seed"]
        if args.epochs is None:
            train_config.epochs = resumed["train_config"]["epochs"]
        train_config.obs_norm = resumed["train_config"].get("obs_norm", "minmax")
    data = load_policy_dataset(
        args.labels, args.dataset, check_hash=not args.no_hash_check, seed=seed, obs_norm=train_config.obs_norm
    )
    print(data.summary())
    start = time.perf_counter()
    state = train_policy(
        data,
        output,
        model_config=model_config,
        train_config=train_config,
        resume=args.resume,
        progress=not args.quiet,
        on_keep=lambda s, e: export_checkpoint(s, kept_weight_path(output, e)),
    )
    elapsed = time.perf_counter() - start
    export_checkpoint(state, weights)
    write_training_record(output, state, [weights])
    last = state["history"][-1] if state["history"] else {}
    done = state["epoch"] >= state["train_config"]["epochs"]
    print(
        f"{'trained' if done else 'paused'} {args.kind} policy: epoch {state['epoch']}/"
        f"{state['train_config']['epochs']}, {state['step']} steps, {elapsed:.0f} s this run; "
        f"wrote {output}, {weights} and the record {record_path(output)}"
    )
    if last:
        print(
            f"last epoch: train loss {last['train_loss']:.5f}, validation loss "
            f"{last['valid_loss'] if last['valid_loss'] is None else round(last['valid_loss'], 5)}"
        )
    return 0
