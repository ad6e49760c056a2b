"""Running trials in worker processes, one record streamed to the log per finished trial.

Each worker is its own process (``spawn``: safe with torch threads and CUDA)
that loads the model and patch once and then runs one trial at a time, so
the parent always knows which trial a worker holds. A Python exception inside
a trial comes back as an ``error`` record; a worker that dies (PyBullet can
segfault) or runs past the per-trial timeout is replaced and its trial is
recorded as an error. Only the parent writes the log.
"""

from __future__ import annotations

import dataclasses
import multiprocessing as mp
import os
import time
from collections import deque
from multiprocessing.connection import wait
from typing import Callable, Sequence

from .protocols import TrialContext, TrialSettings, TrialTask
from .store import TrialsError, TrialStore

OnRecord = Callable[[dict], None]


def _worker_main(conn, settings: TrialSettings) -> None:
    import torch

    torch.set_num_threads(max(1, int(settings.threads)))
    try:
        ctx = TrialContext(settings)
    except Exception as exc:  # noqa: BLE001 - reported to the parent as one line
        conn.send(("init-error", f"{type(exc).__name__}: {exc}"))
        return
    conn.send(("ready", os.getpid()))
    while True:
        try:
            msg = conn.recv()
        except (EOFError, KeyboardInterrupt):
            return
        if msg is None:
            return
        conn.send(("done", ctx.run(TrialTask(**msg))))


class _Worker:
    def __init__(self, mpctx, settings: TrialSettings):
        self.conn, child = mpctx.Pipe()
        self.proc = mpctx.Process(target=_worker_main, args=(child, settings), daemon=True)
        self.proc.start()
        child.close()
        self.ready = False
        self.task: TrialTask | None = None
        self.since = 0.0

    def assign(self, task: TrialTask) -> bool:
        """Hand ``task`` to the worker; False when the worker has already died (the task was not started)."""
        try:
            self.conn.send(dataclasses.asdict(task))
        except (BrokenPipeError, OSError):
            return False
        self.task, self.since = task, time.monotonic()
        return True

    def stop(self, timeout: float = 5.0) -> None:
        try:
            if self.proc.is_alive():
                self.conn.send(None)
        except (BrokenPipeError, OSError):
            pass
        self.proc.join(timeout)
        if self.proc.is_alive():
            self.proc.kill()
            self.proc.join(timeout)
        self.conn.close()


def _error_record(task: TrialTask, message: str, seconds: float) -> dict:
    return {"key": task.key, "protocol": task.protocol, "unit": task.unit, "trial": task.trial, "seed": task.seed,
            "status": "error", "error": message, "seconds": seconds}


def run_tasks(tasks: Sequence[TrialTask], settings: TrialSettings, store: TrialStore, *, workers: int = 1,
              trial_timeout: float | None = None, on_record: OnRecord | None = None,
              context: TrialContext | None = None) -> int:
    """Run ``tasks``, appending each finished record to ``store``; returns how many were run.

    ``workers=0`` runs in this process (no crash isolation; for notebooks and
    quick checks; ``context`` may hold an already loaded one). Otherwise
    ``workers`` processes run trials in parallel.
    """
    tasks = list(tasks)
    if not tasks:
        return 0

    def done(rec: dict) -> None:
        store.append(rec)
        if on_record is not None:
            on_record(rec)

    if workers <= 0:
        ctx = context or TrialContext(settings)
        for task in tasks:
            done(ctx.run(task))
        return len(tasks)

    mpctx = mp.get_context("spawn")
    pending = deque(tasks)
    pool = [_Worker(mpctx, settings) for _ in range(min(workers, len(tasks)))]
    finished = 0
    try:
        while pending or any(w.task is not None for w in pool):
            for i, w in enumerate(pool):
                if w.ready and w.task is None and pending:
                    if w.assign(pending[0]):
                        pending.popleft()
                    else:   # died while idle: no trial was lost; keep the task queued for a fresh worker
                        w.conn.close()
                        pool[i] = _Worker(mpctx, settings)
            wait_s = 1.0
            if trial_timeout is not None:   # wake up in time for the earliest deadline
                for w in pool:
                    if w.task is not None:
                        wait_s = min(wait_s, max(0.0, w.since + trial_timeout - time.monotonic()))
            ready = wait([w.conn for w in pool] + [w.proc.sentinel for w in pool], timeout=wait_s)
            for i, w in enumerate(list(pool)):
                dead = False
                if w.conn in ready or w.proc.sentinel in ready:
                    try:
                        if w.conn.poll():
                            kind, payload = w.conn.recv()
                            if kind == "ready":
                                w.ready = True
                            elif kind == "init-error":
                                raise TrialsError(f"a trial worker could not start: {payload}")
                            elif kind == "done":
                                done(payload)
                                finished += 1
                                w.task = None
                        elif not w.proc.is_alive():
                            dead = True
                    except (EOFError, OSError):
                        dead = True
                timed_out = (w.task is not None and trial_timeout is not None
                             and time.monotonic() - w.since > trial_timeout)
                if not (dead or timed_out):
                    continue
                if timed_out:
                    w.proc.kill()
                w.proc.join(5.0)
                if w.task is None:
                    if not w.ready:
                        raise TrialsError(f"a trial worker died while starting (exit code {w.proc.exitcode})")
                    w.conn.close()   # died between trials: no trial to record
                    pool[i] = _Worker(mpctx, settings)
                    continue
                why = (f"timed out after {trial_timeout:g} s" if timed_out
                       else f"worker process died (exit code {w.proc.exitcode}) during this trial")
                done(_error_record(w.task, why, time.monotonic() - w.since))
                finished += 1
                w.conn.close()
                pool[i] = _Worker(mpctx, settings)
    finally:
        for w in pool:
            w.stop()
    return finished
