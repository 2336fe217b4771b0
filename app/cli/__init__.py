"""`hmcl` console script: one subcommand per module in this package."""

import argparse
import sys

from app import __version__
from app.cli.errors import CliError

COMMAND_MODULES = ("simulate", "analyze", "run", "study", "emulator", "serve", "token")
"""Modules of app.cli, each with register(subparsers) that adds its parser and sets `func`."""


def build_parser() -> argparse.ArgumentParser:
    """The argument parser with every subcommand registered."""
    import importlib

    parser = argparse.ArgumentParser(prog="hmcl", description="Hybrid mock circulatory loop dashboard.")
    parser.add_argument("--version", action="version", version=f"hmcl {__version__}")
    subparsers = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name in COMMAND_MODULES:
        importlib.import_module(f"app.cli.{name}").register(subparsers)
    return parser


def main(argv=None) -> int:
    """Entry point: parse, dispatch, and turn a CliError into one line on stderr with exit code 2."""
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except CliError as error:
        print(f"hmcl: error: {error}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
