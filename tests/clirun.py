"""The CLI's entry point run inside the test process, read as a finished child process is read.

``run("plan", scene, "--out", out)`` calls :func:`needle_ompl.cli.main` as the console script
does (argparse's exits mapped to codes as :func:`needle_ompl.cli.entry` maps them) with file
descriptors 1 and 2 sent to files for the call, so what Python prints and what compiled code
writes (OMPL's log) are both read back, as a child's pipes would hold them. It saves the 1-2 s
of a child process's start (imports, numba's cache, OMPL's bindings) per command.

Warnings are printed to stderr under the filters a fresh interpreter starts with (pytest would
otherwise record them, and a one-line error check would not see them). Per-process state is
restored after the call: the working directory, the SIGINT and SIGTERM handlers (a job
runner's quiet worker ignores SIGINT, and every child started afterwards would inherit that),
and the environment (the
CLI pins BLAS threads by environment variables before numpy loads, which in this process has
loaded long before: see :func:`needle_ompl.planners.blas.pin_before_loading`). Commands whose
test needs a process of its own stay subprocesses: a kill or Ctrl-C, a plugin on another
``sys.path``, OMPL's planners (their random generator takes one seed per process), the
console script's exit itself.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import tempfile
import warnings
from pathlib import Path

from needle_ompl.cli import main


def run(*args: object, cwd: str | Path | None = None, env: dict[str, str] | None = None
        ) -> subprocess.CompletedProcess:
    """``needle-ompl *args`` in this process (in ``cwd``, with the variables of ``env`` added to
    the environment): its exit code, stdout and stderr (text)."""
    argv = [str(a) for a in args]
    sys.stdout.flush()
    sys.stderr.flush()
    saved_fds = os.dup(1), os.dup(2)
    saved_streams = sys.stdout, sys.stderr
    saved_env, saved_cwd = dict(os.environ), os.getcwd()
    saved_signals = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}
    with tempfile.TemporaryFile() as out, tempfile.TemporaryFile() as err:
        os.dup2(out.fileno(), 1)
        os.dup2(err.fileno(), 2)
        sys.stdout = open(1, "w", encoding="utf-8", closefd=False)  # noqa: SIM115 (closed below)
        sys.stderr = open(2, "w", encoding="utf-8", closefd=False)  # noqa: SIM115
        try:
            if cwd is not None:
                os.chdir(cwd)
            os.environ.update(env or {})
            with warnings.catch_warnings():
                _interpreter_warnings()
                try:
                    code = main(argv)
                except SystemExit as exc:  # argparse: --help, usage errors
                    code = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 2)
        finally:
            sys.stdout.close()
            sys.stderr.close()
            sys.stdout, sys.stderr = saved_streams
            os.dup2(saved_fds[0], 1)
            os.dup2(saved_fds[1], 2)
            for fd in saved_fds:
                os.close(fd)
            os.chdir(saved_cwd)
            for name in set(os.environ) - set(saved_env):
                del os.environ[name]
            os.environ.update(saved_env)
            for sig, handler in saved_signals.items():
                signal.signal(sig, handler)
        out.seek(0)
        err.seek(0)
        stdout, stderr = out.read().decode(), err.read().decode()
    return subprocess.CompletedProcess(["needle-ompl", *argv], code, stdout, stderr)


def _interpreter_warnings() -> None:
    """Python's default warning filters, each warning shown on (the current) sys.stderr."""
    warnings.resetwarnings()
    warnings.simplefilter("default")
    for category in (DeprecationWarning, PendingDeprecationWarning, ImportWarning, ResourceWarning):
        warnings.filterwarnings("ignore", category=category)
    warnings.filterwarnings("default", category=DeprecationWarning, module="__main__")

    def show(message, category, filename, lineno, file=None, line=None) -> None:  # noqa: ARG001
        sys.stderr.write(warnings.formatwarning(message, category, filename, lineno, line))

    warnings.showwarning = show
