"""Independent tasks of a run, executed in this process or spread over worker processes.

An experiment is made of tasks that share no state: per fold, the learner's stream and its evaluation, the
comparison learner's stream and the batch baselines (:class:`~.protocol.FoldTask`); after them, e.g. the
fine-tuning of a fold's prototypes. :func:`run_tasks` runs a list of them and returns their results by key:
with ``jobs=1`` one after the other in this process, else in ``jobs`` worker processes (``spawn``; each worker
pins torch to ``threads`` threads and ignores Ctrl-C so that the main process alone reports an interrupt).
Every task is seeded by its own inputs, so the results do not depend on ``jobs`` or on the order tasks finish in.
As with any ``spawn`` pool, a script that runs tasks with ``jobs > 1`` must do so under
``if __name__ == "__main__":`` (each worker imports the main module).

A task is any picklable object with ``key`` (hashable), ``label`` (for progress lines), ``weight`` (its expected
cost, for the ETA) and ``run()``. ``follow_up(task, result)`` may return new tasks once a task is done
(dependent work starts as soon as what it needs exists).
"""

from __future__ import annotations

import ctypes
import multiprocessing
import os
import pickle
import queue
import signal
import sys
import time
from collections.abc import Callable, Hashable, Iterable, Sequence
from dataclasses import dataclass
from typing import Any, Protocol

import torch

__all__ = ["Task", "TaskDone", "run_tasks", "available_cpus", "default_jobs"]


class Task(Protocol):
    key: Hashable
    label: str
    weight: float

    def run(self) -> Any: ...


@dataclass(frozen=True)
class TaskDone:
    """What :func:`run_tasks` tells ``on_done`` after each task: the task, its result and its own seconds."""

    task: Any
    result: Any
    seconds: float
    done: int
    total: int


def available_cpus() -> int:
    """CPUs this process may run on (the affinity mask where the platform has one)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - macOS / Windows
        return max(1, os.cpu_count() or 1)


def default_jobs(threads: int = 1) -> int:
    """Worker processes that keep the available CPUs busy with ``threads`` torch threads each."""
    return max(1, available_cpus() // max(1, int(threads)))


def _init_worker(threads: int) -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the main process reports Ctrl-C once and stops the pool
    if sys.platform.startswith("linux"):  # a worker whose main process is killed ends too (PR_SET_PDEATHSIG)
        try:
            ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)
        except (OSError, AttributeError):  # pragma: no cover - another libc
            pass
    torch.set_num_threads(threads)


def _timed_run(task: Any) -> tuple[Any, float]:
    t = time.perf_counter()
    result = task.run()
    return result, time.perf_counter() - t


def _run_pickled(blob: bytes) -> bytes:
    """A worker's job. Tasks and results travel as plain pickles: multiprocessing's own pickler would move every
    tensor into shared memory with a file descriptor of its own (thousands per run: slow, and past the limit of
    open files)."""
    return pickle.dumps(_timed_run(pickle.loads(blob)), protocol=pickle.HIGHEST_PROTOCOL)


def _order(tasks: Iterable[Any]) -> list[Any]:
    """Costliest first (the tail of a parallel run is then made of short tasks)."""
    return sorted(tasks, key=lambda t: -float(t.weight))


def run_tasks(
    tasks: Sequence[Any],
    *,
    jobs: int = 1,
    threads: int | None = None,
    on_done: Callable[[TaskDone], None] | None = None,
    follow_up: Callable[[Any, Any], Sequence[Any]] | None = None,
) -> dict[Hashable, Any]:
    """Run ``tasks`` (and the follow-ups they lead to); returns ``{task.key: result}``.

    Args:
        tasks: the independent tasks.
        jobs: worker processes; 1 runs everything here, in order of decreasing weight.
        threads: torch threads per worker (default: this process's setting).
        on_done: called in this process after each task.
        follow_up: ``follow_up(task, result)`` -> new tasks to run.

    Raises:
        ValueError: two tasks with one key, or ``jobs`` < 1.
        Exception: the first exception a task raised (the other workers are stopped).
    """
    if isinstance(jobs, bool) or not isinstance(jobs, int) or jobs < 1:
        raise ValueError(f"jobs must be a positive int, got {jobs!r}")
    pending = _order(tasks)
    results: dict[Hashable, Any] = {}
    total = len(pending)

    def record(task: Any, result: Any, seconds: float) -> list[Any]:
        if task.key in results:
            raise ValueError(f"two tasks have the key {task.key!r}")
        results[task.key] = result
        more = list(follow_up(task, result)) if follow_up is not None else []
        nonlocal total
        total += len(more)
        if on_done is not None:
            on_done(TaskDone(task, result, seconds, len(results), total))
        return more

    if jobs == 1 or total <= 1:
        while pending:
            task = pending.pop(0)
            result, seconds = _timed_run(task)
            pending = _order(pending + record(task, result, seconds))
        return results

    threads = torch.get_num_threads() if threads is None else int(threads)
    done_q: queue.Queue = queue.Queue()
    pool = multiprocessing.get_context("spawn").Pool(min(jobs, total), initializer=_init_worker, initargs=(threads,))
    try:
        running = 0

        def submit(task: Any) -> None:
            nonlocal running
            running += 1
            pool.apply_async(_run_pickled, (pickle.dumps(task, protocol=pickle.HIGHEST_PROTOCOL),),
                             callback=lambda out, t=task: done_q.put((t, out, None)),
                             error_callback=lambda exc, t=task: done_q.put((t, None, exc)))

        for task in pending:
            submit(task)
        while running:
            try:
                task, out, exc = done_q.get(timeout=0.5)
            except queue.Empty:
                continue
            running -= 1
            if exc is not None:
                raise exc
            for more in _order(record(task, *pickle.loads(out))):
                submit(more)
        pool.close()
    except BaseException:
        pool.terminate()
        raise
    finally:
        pool.join()
    return results
