"""`needle-ompl <command>`: one module per command under :mod:`needle_ompl.commands`.

Exit codes: 0 success; 2 bad input (a one-line message on stderr naming the file and field,
nothing on stdout); 3 the planner found no plan within its budget; 130 interrupted.
"""

from __future__ import annotations

import argparse
import importlib
import os
import pkgutil
import sys
from collections.abc import Sequence

from . import commands
from .errors import NeedleOmplError

EXIT_OK = 0
EXIT_INPUT = 2
EXIT_UNSOLVED = 3
EXIT_INTERRUPTED = 130


def build_parser() -> argparse.ArgumentParser:
    """The top-level parser with every command module's sub-parser."""
    parser = argparse.ArgumentParser(
        prog="needle-ompl",
        description="Force-aware steerable-needle planning on OMPL (units: mm, 1/mm, mN).",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for info in sorted(pkgutil.iter_modules(commands.__path__), key=lambda m: m.name):
        module = importlib.import_module(f"{commands.__name__}.{info.name}")
        cmd = sub.add_parser(module.NAME, help=module.HELP, description=module.HELP)
        module.add_arguments(cmd)
        cmd.set_defaults(run=module.run)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Parse, run, and map errors to exit codes with a one-line message."""
    args = build_parser().parse_args(argv)
    try:
        return int(args.run(args))
    except NeedleOmplError as exc:
        print(f"needle-ompl {args.command}: error: {exc}", file=sys.stderr)
        return EXIT_INPUT
    except KeyboardInterrupt:
        print(f"needle-ompl {args.command}: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED


def entry() -> None:
    """Console-script entry: exit without interpreter finalisation, which in OMPL 2.0.1's
    nanobind bindings only prints spurious 'leaked instance' reports."""
    code = main()
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)


if __name__ == "__main__":
    entry()
