"""The `keypose` command line: one subcommand per job.

Each subcommand lives in its own module, which exposes ``register(subparsers)``; that function
adds the subparser and sets ``func`` to the callable that runs it (``func(args) -> int``).
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys

from ._version import __version__
from .errors import KeyposeError

# Each subcommand and the module that adds it, in help order.
COMMANDS = {
    "label": "keypose.commands.label",
    "convert": "keypose.commands.convert",
    "demo": "keypose.commands.demo",
    "demos": "keypose.commands.demos",
    "render": "keypose.commands.render",
    "analyze": "keypose.commands.analyze",
    "plot": "keypose.commands.plot",
    "train": "keypose.commands.train",
    "export": "keypose.commands.export",
    "assess": "keypose.commands.assess",
    "reach": "keypose.commands.reach",
    "eval": "keypose.commands.eval",
    "experiment": "keypose.commands.experiment",
}

# Optional dependencies (pyproject.toml's extras): the top-level module and the extra that
# installs it. The labeller needs none of them.
EXTRA_OF_MODULE = {"torch": "train", "diffusers": "train", "robosuite": "sim", "mujoco": "sim", "ray": "ray"}


def missing_extra(error: ModuleNotFoundError) -> str | None:
    """The extra that provides the module an import failed on, or None if it is not optional."""
    return EXTRA_OF_MODULE.get((error.name or "").split(".")[0])


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The parser of every subcommand, or only of ``command``'s module (a command starts
    faster when the others' modules are not imported)."""
    parser = argparse.ArgumentParser(
        prog="keypose",
        description="Automatic keypose labelling of robot demonstrations.",
    )
    parser.add_argument("--version", action="version", version=f"keypose {__version__}")
    parser.add_argument(
        "--verbose", action="store_true", help="also show the libraries' own start-up warnings (robosuite's)"
    )
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND")
    modules = [COMMANDS[command]] if command in COMMANDS else COMMANDS.values()
    for name in dict.fromkeys(modules):
        importlib.import_module(name).register(subparsers)
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    command = next((a for a in argv if not a.startswith("-")), None)
    parser = build_parser(command)
    args = parser.parse_args(argv)
    if args.verbose:
        os.environ["KEYPOSE_VERBOSE"] = "1"  # read where robosuite is imported, also by workers
    if not hasattr(args, "func"):
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except (KeyposeError, OSError) as error:
        print(f"keypose {args.command}: error: {error}", file=sys.stderr)
        return 2
    except ModuleNotFoundError as error:
        extra = missing_extra(error)
        if extra is None:
            raise
        print(
            f"keypose {args.command}: error: this command needs {error.name.split('.')[0]}, an optional "
            f"dependency: pip install 'keypose[{extra}]'",
            file=sys.stderr,
        )
        return 2
    except KeyboardInterrupt:
        print(f"keypose {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
