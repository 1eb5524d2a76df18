"""Progress of a long run on stderr: a tqdm bar on a terminal, plain lines with elapsed time and ETA elsewhere.

When stderr is a file or a CI log, a bar would be one unreadable line (or nothing); there each finished task
(a fold's learner, its comparison run, its baselines, ...) prints one line::

    [ 12/62] motor fold 3/5, RBCIL: 9.8 s | elapsed 1:05, ETA 2:30

The ETA divides the work left (in the tasks' weights: demonstrations streamed) by the rate the finished tasks
ran at (their own seconds per unit of weight) and by the number of workers running them side by side.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable
from typing import IO, Any

__all__ = ["ProgressReporter", "format_seconds"]


def format_seconds(s: float) -> str:
    """``m:ss`` (or ``h:mm:ss``) of a duration in seconds."""
    s = int(round(max(0.0, s)))
    h, rem = divmod(s, 3600)
    m, sec = divmod(rem, 60)
    return f"{h}:{m:02d}:{sec:02d}" if h else f"{m}:{sec:02d}"


class ProgressReporter:
    """Reports finished tasks of a run of known total weight.

    Args:
        total_weight: the summed weight of the tasks known now (:meth:`add` adds follow-ups).
        stream: where to write (default ``sys.stderr``).
        bar: a tqdm bar (default: when ``stream`` is a terminal); plain lines otherwise.
        enabled: False reports no task (:meth:`message` still logs).
        log: where :meth:`message` writes (default ``print``: stdout).
        workers: tasks running side by side (for the ETA).
    """

    def __init__(self, total_weight: float, *, stream: IO[str] | None = None, bar: bool | None = None,
                 enabled: bool = True, log: Callable[[str], None] = print, workers: int = 1) -> None:
        self.stream = sys.stderr if stream is None else stream
        self.enabled = enabled
        self.log = log
        self.workers = max(1, int(workers))
        self.total = float(total_weight)
        self.done = 0.0
        self.busy = 0.0  # the finished tasks' own seconds
        self.start = time.perf_counter()
        isatty = getattr(self.stream, "isatty", lambda: False)
        self.use_bar = bool(isatty()) if bar is None else bool(bar)
        self._bar: Any = None
        if enabled and self.use_bar:
            from tqdm.auto import tqdm  # lazy: only a terminal gets a bar

            self._bar = tqdm(total=round(self.total), unit="demo", file=self.stream, mininterval=0.5,
                             dynamic_ncols=True, leave=False)

    def add(self, weight: float) -> None:
        """More work became known (follow-up tasks)."""
        self.total += float(weight)
        if self._bar is not None:
            self._bar.total = round(self.total)
            self._bar.refresh()

    def elapsed(self) -> float:
        return time.perf_counter() - self.start

    def eta(self) -> float | None:
        """Seconds left: the work left at the finished tasks' rate, shared by the workers (None before any)."""
        if self.done <= 0:
            return None
        return self.busy / self.done * max(0.0, self.total - self.done) / self.workers

    def task_done(self, label: str, weight: float, seconds: float, index: int, count: int) -> None:
        """One task finished (its own ``seconds``), the ``index``-th of ``count`` known so far."""
        self.done += float(weight)
        self.busy += float(seconds)
        if not self.enabled:
            return
        if self._bar is not None:
            self._bar.set_description_str(label[:40], refresh=False)
            self._bar.update(round(self.done) - self._bar.n)
            return
        eta = self.eta()
        width = len(str(count))
        self.stream.write(f"[{index:>{width}}/{count}] {label}: {seconds:.1f} s | elapsed "
                          f"{format_seconds(self.elapsed())}, ETA {format_seconds(eta) if eta is not None else '?'}\n")
        self.stream.flush()

    def message(self, text: str) -> None:
        """A stage header or result through ``log``, above the bar on a terminal."""
        if self._bar is not None:
            with self._bar.external_write_mode():
                self.log(text)
        else:
            self.log(text)

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()
            self._bar = None
