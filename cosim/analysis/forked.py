"""Independent jobs run side by side in forked copies of this process: how the figures of a log are drawn
on every core (drawing is matplotlib's Python, one core's worth per process)."""

from __future__ import annotations

import os
import pickle
import select
import threading
from typing import Callable

__all__ = ["run_forked"]


def run_forked(jobs: list[Callable], workers: int | None = None) -> list:
    """The results of the callables `jobs`, in their order. Each job runs in a forked copy of this
    process of its own, up to `workers` at a time (default: one per CPU), which returns its result
    (a picklable value) through a pipe; an exception a job raised is raised here, the first in job
    order. Jobs start in their order, the next as soon as any copy ends: give the longest first. A
    copy of its own per job, so that what one figure leaves behind (freed arrays the allocator
    keeps, caches) never adds to the next one's peak. Run here one by one with one job or one CPU,
    without fork, or while other threads run (a forked copy of those could hold their locks
    forever)."""
    workers = min(len(jobs), workers or os.cpu_count() or 1)
    if workers <= 1 or not hasattr(os, "fork") or threading.active_count() > 1:
        return [job() for job in jobs]
    results: dict[int, tuple[bool, object]] = {}
    running: list[tuple[int, int]] = []        # (pid, pipe) in the order started
    waiting = list(range(len(jobs)))
    try:
        while waiting or running:
            while waiting and len(running) < workers:
                running.append(_fork(jobs, [waiting.pop(0)]))
            # the copy that finishes first, whichever it is, makes room for the next job: waiting for
            # them in the order started would hold a free core while a long job ahead still runs
            ready = select.select([fd for _, fd in running], [], [])[0][0]
            pid, fd = running.pop([fd for _, fd in running].index(ready))
            with os.fdopen(fd, "rb") as pipe:
                data = pipe.read()
            os.waitpid(pid, 0)
            for i, ok, value in pickle.loads(data) if data else []:
                results[i] = (ok, value)
    finally:
        for pid, fd in running:                # an interrupted wait: reap what was started
            os.close(fd)
            os.waitpid(pid, 0)
    ordered = [results.get(i, (False, RuntimeError(f"the process drawing job {i} died"))) for i in range(len(jobs))]
    for ok, value in ordered:
        if not ok:
            raise value
    return [value for _, value in ordered]


def _fork(jobs: list[Callable], group: list[int]) -> tuple[int, int]:
    """(pid, read end of its pipe) of a forked copy running `jobs[i]` for i in `group`."""
    read, write = os.pipe()
    pid = os.fork()
    if pid:
        os.close(write)
        return pid, read
    os.close(read)
    try:
        out: list = []
        try:
            for i in group:
                try:
                    out.append((i, True, jobs[i]()))
                except Exception as exc:        # raised in the parent, in job order
                    out.append((i, False, exc))
                    break
            data = pickle.dumps(out)
        except Exception as exc:                # a result or an exception that does not pickle
            data = pickle.dumps([(group[0], False, RuntimeError(f"{type(exc).__name__}: {exc}"))])
        with os.fdopen(write, "wb") as pipe:
            pipe.write(data)
    finally:
        # whatever ends the copy (KeyboardInterrupt at Ctrl-C included) must not return into the
        # caller's code in it; no atexit handlers, no flushing of the parent's buffers
        os._exit(0)
