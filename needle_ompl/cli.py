"""`needle-ompl <command>`: one module per command under :mod:`needle_ompl.commands`.

Exit codes: 0 success; 2 bad input (a one-line message on stderr naming the file and field,
nothing on stdout); 3 the planner found no plan within its budget; 130 interrupted.

Only the command being run is imported (and only its sub-parser gets its options), so
``--help`` and ``--version`` return without loading OMPL, numpy or numba. A value that starts
with a minus sign is read as the value of the option before it when that option takes one
(``--target -62.5,20,-40``), which argparse alone would take for an unknown option.
"""

from __future__ import annotations

import argparse
import importlib
import os
import re
import sys
from collections.abc import Sequence

from . import __version__
from .commands import COMMANDS
from .errors import NeedleOmplError
from .planners.blas import pin_before_loading

EXIT_OK = 0
EXIT_INPUT = 2
EXIT_UNSOLVED = 3
EXIT_INTERRUPTED = 130

_NEGATIVE = re.compile(r"^-(\d|\.\d)")


def selected_command(argv: Sequence[str]) -> str | None:
    """The command named in ``argv`` (its first word that is not an option), or None."""
    word = next((a for a in argv if not a.startswith("-")), None)
    return word if word in COMMANDS else None


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The top-level parser; the sub-parser of ``command`` gets its options, the others (all,
    when None) only their help line."""
    parser = argparse.ArgumentParser(
        prog="needle-ompl",
        description="Force-aware steerable-needle planning on OMPL (units: mm, 1/mm, mN).",
    )
    parser.add_argument("--version", action="version", version=f"needle-ompl {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name, (module_name, text) in COMMANDS.items():
        cmd = sub.add_parser(name, help=text, description=text)
        if name == command:
            module = importlib.import_module(f"{__package__}.commands.{module_name}")
            module.add_arguments(cmd)
            cmd.set_defaults(run=module.run)
    return parser


def _value_options(parser: argparse.ArgumentParser) -> set[str]:
    """Option strings (of the parser and its sub-parsers) that take a value."""
    out: set[str] = set()
    stack = [parser]
    while stack:
        p = stack.pop()
        for action in p._actions:  # argparse offers no public view of its actions
            if isinstance(action, argparse._SubParsersAction):
                stack.extend(action.choices.values())
            elif action.option_strings and action.nargs != 0:
                out.update(action.option_strings)
    return out


def join_negative_values(argv: Sequence[str], parser: argparse.ArgumentParser) -> list[str]:
    """``[--opt, -1,2,3]`` -> ``[--opt=-1,2,3]`` for options that take a value."""
    takes = _value_options(parser)
    out: list[str] = []
    i = 0
    while i < len(argv):
        a = argv[i]
        if a in takes and i + 1 < len(argv) and _NEGATIVE.match(argv[i + 1]):
            out.append(f"{a}={argv[i + 1]}")
            i += 2
            continue
        out.append(a)
        i += 1
    return out


def main(argv: Sequence[str] | None = None) -> int:
    """Parse, run, and map errors to exit codes with a one-line message.

    One BLAS thread per process unless the environment says otherwise (set before numpy is first
    imported): the commands' parallelism is processes (search trees, study and simulation
    workers), and BLAS threads in each of them would oversubscribe the cores (refinement ran 3-4
    times slower with two trees on two cores)."""
    pin_before_loading()
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser(selected_command(argv))
    args = parser.parse_args(join_negative_values(argv, parser))
    try:
        return int(args.run(args))
    except NeedleOmplError as exc:
        print(f"needle-ompl {args.command}: error: {exc}", file=sys.stderr)
        return EXIT_INPUT
    except KeyboardInterrupt:
        print(f"needle-ompl {args.command}: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED


def entry() -> None:
    """Console-script entry: exit without interpreter finalisation (fast, and nothing of
    OMPL's bindings left to tear down)."""
    try:
        code = main()
    except SystemExit as exc:  # argparse: --help, --version, usage errors
        code = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 2)
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)


if __name__ == "__main__":
    entry()
