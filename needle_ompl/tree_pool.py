"""Several search trees in parallel processes that share the cost threshold c_max.

Tree 0 runs in the calling process; trees 1..N-1 run in processes forked from it once the
problem is set up (so each starts with the collision world, the compiled kernels and the
planner's setup in memory, at no cost). Every tree runs Algorithm 1 around its own RG-RRT
(its own seed) in slices of RG-RRT iterations; at the end of every slice all trees meet at a
barrier (bulk synchronous): each hands over the plans it improved on during the slice, tree 0
answers every tree with the cheapest cost found by any, and each tree lowers its threshold to
it, so any tree's solution prunes all. Because the trees meet only at fixed iteration counts,
the same seed and thread count give the same plan whenever the budget is counted in
iterations; with a budget in seconds the slices end where the clock says.

Messages through one pipe per child: ``("slice", entries, paths)`` answered by
``(best cost, stop)``; ``("done", entries, paths, summary)`` when a tree's budget ends; and
``("error", text)`` if a child fails (tree 0 raises it).
"""

from __future__ import annotations

import math
import multiprocessing as mp
import os
import traceback
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from .path import NeedlePath


@dataclass
class Improvement:
    """One plan a tree reported: which tree, its trace entry, the plan."""

    tree: int
    entry: Any
    path: NeedlePath


@dataclass
class TreeLink:
    """A child tree's end of its pipe."""

    conn: Any
    stop: bool = False

    def barrier(self, entries: list, paths: list[NeedlePath]) -> float:
        """Hand over this slice's improvements; the cheapest cost of any tree (and whether to stop)."""
        self.conn.send(("slice", entries, paths))
        best, stop = self.conn.recv()
        self.stop = self.stop or stop
        return best

    def done(self, entries: list, paths: list[NeedlePath], summary: dict[str, Any]) -> None:
        self.conn.send(("done", entries, paths, summary))


@dataclass
class TreePool:
    """Tree 0's view of the child trees: their pipes, what they reported, who is still running."""

    conns: list[Any]
    pids: list[int]
    improvements: list[Improvement] = field(default_factory=list)
    summaries: dict[int, dict[str, Any]] = field(default_factory=dict)
    live: list[int] = field(default_factory=list)

    @classmethod
    def fork(cls, children: int, run_child: Callable[[int, TreeLink], dict[str, Any]]) -> TreePool:
        """Fork ``children`` processes; child k (1-based) runs ``run_child(k, link)``, which
        returns its summary (sent with its last improvements by ``link.done``, then it exits)."""
        ctx = mp.get_context("fork")
        conns, pids = [], []
        for k in range(1, children + 1):
            parent_end, child_end = ctx.Pipe()
            pid = os.fork()
            if pid == 0:  # the child: run, report, leave without running the parent's exit code
                parent_end.close()
                code = 0
                try:
                    run_child(k, TreeLink(child_end))
                except BaseException:  # noqa: BLE001 - anything a child meets goes to tree 0
                    code = 1
                    try:
                        child_end.send(("error", traceback.format_exc()))
                    except OSError:
                        pass
                finally:
                    os._exit(code)
            child_end.close()
            conns.append(parent_end)
            pids.append(pid)
        return cls(conns, pids, live=list(range(len(conns))))

    def best_cost(self) -> float:
        return min((i.entry.objective_cost for i in self.improvements), default=math.inf)

    def _record(self, tree: int, entries: list, paths: list[NeedlePath]) -> None:
        self.improvements += [Improvement(tree, e, p) for e, p in zip(entries, paths, strict=True)]

    def _round(self, stop: bool) -> None:
        """One barrier round: a message from every live child, then the answer to each."""
        waiting = []
        for c in list(self.live):
            try:
                msg = self.conns[c].recv()
            except EOFError:
                self.live.remove(c)
                raise RuntimeError(f"search tree {c + 1} ended without reporting") from None
            if msg[0] == "error":
                self.live.remove(c)
                raise RuntimeError(f"search tree {c + 1} failed:\n{msg[1]}")
            self._record(c + 1, msg[1], msg[2])
            if msg[0] == "done":
                self.summaries[c + 1] = msg[3]
                self.live.remove(c)
            else:
                waiting.append(c)
        best = self.best_cost()
        for c in waiting:
            self.conns[c].send((best, stop))

    def barrier(self, entries: list, paths: list[NeedlePath]) -> float:
        """Tree 0 at the end of a slice: its own improvements, then one round with the children;
        the cheapest cost of any tree."""
        self._record(0, entries, paths)
        self._round(False)
        return self.best_cost()

    def finish(self, entries: list, paths: list[NeedlePath]) -> None:
        """Tree 0's budget is over: its last improvements, then rounds (telling the children to
        stop) until every child has reported its end; the children are reaped."""
        self._record(0, entries, paths)
        try:
            while self.live:
                self._round(True)
        finally:
            for c in self.conns:
                c.close()
            for pid in self.pids:
                os.waitpid(pid, 0)

    def kill(self) -> None:
        """Stop every child now (tree 0 failed)."""
        import signal

        for pid in self.pids:
            try:
                os.kill(pid, signal.SIGKILL)
                os.waitpid(pid, 0)
            except (ProcessLookupError, ChildProcessError):
                pass


def merged(improvements: list[Improvement]) -> list[Improvement]:
    """Every tree's improvements in the order found (time, then tree), keeping each that is
    cheaper than all before it (or as cheap and shorter): the search's improvements as one."""
    out: list[Improvement] = []
    for i in sorted(improvements, key=lambda i: (i.entry.time, i.tree)):
        if not out or i.entry.objective_cost < out[-1].entry.objective_cost or (
                i.entry.objective_cost <= out[-1].entry.objective_cost
                and i.path.total_length < out[-1].path.total_length):
            out.append(i)
    return out
