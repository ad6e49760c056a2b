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

    def receive(self, ready: list, done: OnRecord) -> tuple[int, bool]:
        """Take the worker's message, if ``ready`` (from :func:`wait`) says one came; returns ``(trials
        finished, dead)``. A worker that could not load is a :class:`TrialsError`."""
        if self.conn not in ready and self.proc.sentinel not in ready:
            return 0, False
        try:
            if not self.conn.poll():
                return 0, not self.proc.is_alive()
            kind, payload = self.conn.recv()
        except (EOFError, OSError):
            return 0, True
        if kind == "ready":
            self.ready = True
        elif kind == "init-error":
            raise TrialsError(f"a trial worker could not start: {payload}")
        elif kind == "done":
            done(payload)
            self.task = None
            return 1, False
        return 0, False

    def timed_out(self, trial_timeout: float | None) -> bool:
        return (self.task is not None and trial_timeout is not None
                and time.monotonic() - self.since > trial_timeout)

    def retire(self, timed_out: bool, trial_timeout: float | None, done: OnRecord) -> int:
        """End a dead or timed-out worker, recording its trial as an error; returns 1 for a trial recorded,
        0 when it held none. One that died while starting is a :class:`TrialsError`."""
        if timed_out:
            self.proc.kill()
        self.proc.join(5.0)
        if self.task is None:
            if not self.ready:
                raise TrialsError(f"a trial worker died while starting (exit code {self.proc.exitcode})")
            self.conn.close()   # died between trials: no trial to record
            return 0
        why = (f"timed out after {trial_timeout:g} s" if timed_out
               else f"worker process died (exit code {self.proc.exitcode}) during this trial")
        done(_error_record(self.task, why, time.monotonic() - self.since))
        self.conn.close()
        return 1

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
    return _run_pool(tasks, settings, done, workers, trial_timeout)


def _run_pool(tasks: list[TrialTask], settings: TrialSettings, done: OnRecord, workers: int,
              trial_timeout: float | None) -> int:
    """``tasks`` in ``workers`` processes, one trial each at a time; a dead or timed-out worker is replaced."""
    mpctx = mp.get_context("spawn")
    pending = deque(tasks)
    pool = [_Worker(mpctx, settings) for _ in range(min(workers, len(tasks)))]
    finished = 0
    try:
        while pending or any(w.task is not None for w in pool):
            _hand_out(pool, pending, mpctx, settings)
            ready = wait([w.conn for w in pool] + [w.proc.sentinel for w in pool],
                         timeout=_wait_seconds(pool, trial_timeout))
            for i, w in enumerate(list(pool)):
                got, dead = w.receive(ready, done)
                finished += got
                timed_out = w.timed_out(trial_timeout)
                if dead or timed_out:
                    finished += w.retire(timed_out, trial_timeout, done)
                    pool[i] = _Worker(mpctx, settings)
    finally:
        for w in pool:
            w.stop()
    return finished


def _hand_out(pool: list[_Worker], pending: deque, mpctx, settings: TrialSettings) -> None:
    """The next pending task to each idle, ready worker."""
    for i, w in enumerate(pool):
        if w.ready and w.task is None and pending:
            if w.assign(pending[0]):
                pending.popleft()
            else:   # died while idle: no trial was lost; keep the task queued for a fresh worker
                w.conn.close()
                pool[i] = _Worker(mpctx, settings)


def _wait_seconds(pool: list[_Worker], trial_timeout: float | None) -> float:
    """How long to wait for a message: a second at most, and no later than the earliest trial deadline."""
    wait_s = 1.0
    if trial_timeout is not None:
        for w in pool:
            if w.task is not None:
                wait_s = min(wait_s, max(0.0, w.since + trial_timeout - time.monotonic()))
    return wait_s
