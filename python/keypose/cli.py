"""The `keypose` command line: one subcommand per job.

Each subcommand lives in its own module, which exposes ``register(subparsers)``; that function
adds the subparser and sets ``func`` to the callable that runs it (``func(args) -> int``).
"""
from __future__ import annotations

import argparse
import importlib
import sys

from ._version import __version__
from .errors import KeyposeError

# Modules that each add one or more subcommands.
COMMAND_MODULES = (
    "keypose.commands.label",
    "keypose.commands.demo",
    "keypose.commands.demos",
    "keypose.commands.render",
    "keypose.commands.analyze",
    "keypose.commands.plot",
    "keypose.commands.train",
    "keypose.commands.reach",
    "keypose.commands.eval",
    "keypose.commands.experiment",
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="keypose",
        description="Automatic keypose labelling of robot demonstrations.",
    )
    parser.add_argument("--version", action="version", version=f"keypose {__version__}")
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMAND_MODULES:
        importlib.import_module(name).register(subparsers)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not hasattr(args, "func"):
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except (KeyposeError, OSError) as error:
        print(f"keypose {args.command}: error: {error}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"keypose {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
