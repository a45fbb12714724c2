"""Long runs of many independent jobs: an append-only record file, local workers or Dask.

Used by the planner studies (:mod:`needle_ompl.studies.experiments`) and the closed-loop simulations
(:mod:`needle_ompl.studies.simulations`), both through :func:`run_jobs`. The parent process alone
writes the record file, one JSON line per finished job, written whole and fsync'ed, so an
interrupt (Ctrl-C, kill) loses no finished job; a torn last line is cut off on resume and the
job it held is redone.
"""

from __future__ import annotations

import json
import os
import sys
import time
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from dataclasses import asdict
from multiprocessing import get_context
from pathlib import Path
from typing import Any

from ..errors import InputError

Job = tuple[Any, ...]
"""The arguments of one call of a job function (they pickle to the workers)."""


def refuse_existing(spec: Path, resume: bool, kind: str) -> None:
    """A run folder (its definition file ``spec``) already there continues only with --resume."""
    if spec.exists() and not resume:
        raise InputError(str(spec.parent), "", f"a {kind} exists here; pass --resume to continue it")


def open_folder(spec: Path, definition: dict[str, Any], resume: bool, kind: str) -> None:
    """Create the run folder with its definition file ``spec``, or reopen it (``resume``) when
    it holds the same definition; a different one is refused, naming the first field."""
    refuse_existing(spec, resume, kind)
    spec.parent.mkdir(parents=True, exist_ok=True)
    if not spec.exists():
        tmp = spec.with_name(f".{spec.name}.tmp")
        tmp.write_text(json.dumps(definition, indent=1) + "\n")
        tmp.replace(spec)
        return
    old = json.loads(spec.read_text())
    diff = [k for k in definition if old.get(k) != definition[k]]
    if diff:
        raise InputError(str(spec), diff[0], f"differs from this run ({old.get(diff[0])!r} vs "
                         f"{definition[diff[0]]!r}); use another --out")


def quiet_worker() -> None:
    """In a worker process: ignore Ctrl-C (the parent stops the runs) and leave without
    interpreter finalisation (where OMPL's nanobind bindings only print spurious leak reports)."""
    import atexit
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    atexit.register(os._exit, 0)


class ResultsFile:
    """An append-only file of JSON records, each carrying ``format``: ``record_format``."""

    def __init__(self, path: Path, record_format: str) -> None:
        self.path = path
        self.record_format = record_format

    def read(self, repair: bool = False) -> list[dict[str, Any]]:
        """Every whole record; with ``repair``, cut a torn last line off the file."""
        if not self.path.exists():
            return []
        data = self.path.read_bytes()
        records, good = [], 0
        for line in data.splitlines(keepends=True):
            if not line.endswith(b"\n"):
                break
            try:
                rec = json.loads(line)
            except json.JSONDecodeError:
                break
            if rec.get("format") != self.record_format:
                raise InputError(str(self.path), f"line {len(records) + 1}",
                                 f"not a {self.record_format} record")
            records.append(rec)
            good += len(line)
        if repair and good < len(data):
            with open(self.path, "r+b") as fh:
                fh.truncate(good)
        return records

    def append(self, record: dict[str, Any]) -> None:
        line = (json.dumps(record, separators=(",", ":")) + "\n").encode()
        with open(self.path, "ab") as fh:
            fh.write(line)
            fh.flush()
            os.fsync(fh.fileno())


class Progress:
    """A bar with ETA on a terminal, plain log lines (about every 5 %) otherwise;
    ``describe(record)`` says what a finished job gave."""

    def __init__(self, total: int, done: int, describe: Callable[[dict[str, Any]], str],
                 stream=None) -> None:
        stream = sys.stderr if stream is None else stream  # the current one, not the one at import
        self.total, self.count, self.stream = total, done, stream
        self.describe = describe
        self.t0 = time.monotonic()
        self.start = done
        self.bar = None
        if stream.isatty():
            from tqdm import tqdm

            self.bar = tqdm(total=total, initial=done, unit="run", file=stream, dynamic_ncols=True)
        self._next_log = done

    def update(self, record: dict[str, Any]) -> None:
        self.count += 1
        if self.bar is not None:
            self.bar.update(1)
            return
        if self.count >= self._next_log or self.count == self.total:
            rate = (time.monotonic() - self.t0) / max(1, self.count - self.start)
            eta = rate * (self.total - self.count)
            print(f"[{self.count}/{self.total}] {self.describe(record)}; ETA {eta:.0f} s",
                  file=self.stream, flush=True)
            self._next_log = self.count + max(1, self.total // 20)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def run_local(fn: Callable[..., dict[str, Any]], jobs: Sequence[Job], workers: int,
              initializer: Callable[[], None] | None = None) -> Iterator[dict[str, Any]]:
    """``fn(*job)`` in ``workers`` spawned processes, results as they finish. On an interrupt
    the runs in flight are stopped (their results would be dropped)."""
    ctx = get_context("spawn")
    pool = ProcessPoolExecutor(workers, mp_context=ctx, initializer=initializer)
    pending: set[Future] = set()
    queue = list(jobs)
    try:
        while queue or pending:
            while queue and len(pending) < 2 * workers:
                pending.add(pool.submit(fn, *queue.pop(0)))
            finished, pending = wait(pending, return_when=FIRST_COMPLETED)
            for fut in finished:
                yield fut.result()
    finally:
        procs = list((getattr(pool, "_processes", None) or {}).values())
        unfinished = any(not f.done() for f in pending)
        pool.shutdown(wait=not unfinished, cancel_futures=True)
        if unfinished:
            for proc in procs:
                proc.terminate()


def run_dask(fn: Callable[..., dict[str, Any]], jobs: Sequence[Job], address: str
             ) -> Iterator[dict[str, Any]]:
    """``fn(*job)`` on a ``dask.distributed`` cluster (``fn`` must be importable there)."""
    from distributed import Client, as_completed

    try:
        client = Client(address, timeout=10)
    except OSError as exc:
        raise InputError("--scheduler", "", f"cannot reach the Dask scheduler at {address}: {exc}") from exc
    futures = [client.submit(fn, *job, pure=False) for job in jobs]
    try:
        for fut in as_completed(futures):
            yield fut.result()
    finally:
        client.cancel(futures)
        client.close()


def run_jobs(results: ResultsFile, definition: Any, jobs: Sequence[Job], total: int,
             run: Callable[..., dict[str, Any]], remote: Callable[..., dict[str, Any]],
             describe: Callable[[dict[str, Any]], str], *, workers: int | None = None,
             scheduler: str | None = None, initializer: Callable[[], None] | None = None,
             progress: bool = True, on_record: Callable[[dict[str, Any]], None] | None = None) -> None:
    """Every job of a run of ``total`` jobs: ``run(definition, *job)`` in ``workers`` local
    processes (default one per core, each set up by ``initializer``), or with ``scheduler``
    ``remote(asdict(definition), *job)`` on that Dask cluster (the definition, a dataclass, as
    plain data). Each record as it comes, unless it says ``interrupted``, is appended to
    ``results``, then shown by a :class:`Progress` (with ``progress``; ``describe`` says what it
    gave), then passed to ``on_record``.

    KeyboardInterrupt propagates after the workers are stopped; finished jobs stay recorded.
    """
    bar = Progress(total, total - len(jobs), describe) if progress else None
    if scheduler:
        stream = run_dask(remote, [(asdict(definition), *job) for job in jobs], scheduler)
    else:
        stream = run_local(run, [(definition, *job) for job in jobs], workers or os.cpu_count() or 1,
                           initializer)
    try:
        for record in stream:
            if record.get("interrupted"):
                continue
            results.append(record)
            if bar is not None:
                bar.update(record)
            if on_record is not None:
                on_record(record)
    finally:
        if bar is not None:
            bar.close()
