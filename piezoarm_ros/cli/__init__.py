"""``piezoarm``: the one user-facing command, with subcommands.

Each subcommand lives in a module that exposes ``register(subparsers)``; it adds its parser and
sets ``func`` to a callable taking the parsed arguments and returning an exit code. Every
:class:`~piezoarm_ros.errors.PiezoarmError` ends the command with one line on stderr and the
error's exit code; Ctrl-C ends it with 130.
"""
from __future__ import annotations

import argparse
import importlib
import sys

from ..errors import PiezoarmError

# Modules that add subcommands, in the order `piezoarm --help` lists them.
SUBCOMMAND_MODULES = (
    "piezoarm_ros.cli.demo",
    "piezoarm_ros.cli.core",
    "piezoarm_ros.cli.bag",
    "piezoarm_ros.cli.sim",
    "piezoarm_ros.cli.replay",
    "piezoarm_ros.cli.topic",
    "piezoarm_ros.cli.report",
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="piezoarm",
        description="Flexible two-link manipulator with piezo actuators under LQR control (Shen et al. 1997).",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name in SUBCOMMAND_MODULES:
        importlib.import_module(name).register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except PiezoarmError as exc:
        print(f"piezoarm {args.command}: error: {exc}", file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt:
        print(f"piezoarm {args.command}: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        return 0

