"""``ConvergenceMonitor``: hmmlearn's record of an EM run (history, iter, converged), also a list of floats."""

from __future__ import annotations

import logging
import math
import sys
from collections.abc import Iterable, Iterator

import numpy as np

__all__ = ["ConvergenceMonitor", "log"]

log = logging.getLogger("cimodel.hmm")
_PRECISION = sys.float_info.epsilon ** 0.5  # a decrease below this is rounding, not divergence (hmmlearn)


class ConvergenceMonitor:
    """The log-likelihood of every EM iteration and hmmlearn's convergence rule.

    EM has converged when ``n_iter`` iterations were run or the total log-likelihood gained less than ``tol``
    in the last one (hmmlearn's ``ConvergenceMonitor.converged``); :attr:`reached_tol` tells the second case
    apart. The history is also what earlier versions of this engine exposed as ``monitor_``: the monitor is a
    sequence of floats (``len``, indexing, iteration, ``numpy.asarray``).

    Args:
        tol: convergence threshold on the gain of the total log-likelihood.
        n_iter: maximum number of iterations.
        verbose: write one line per iteration to ``sys.stderr`` (hmmlearn's format). An explicit opt-in: the
            engine otherwise never prints.
    """

    _template = "{iter:>10d} {log_prob:>16.8f} {delta:>+16.8f}"

    def __init__(self, tol: float, n_iter: int, verbose: bool = False, history: Iterable[float] = ()) -> None:
        self.tol = float(tol)
        self.n_iter = int(n_iter)
        self.verbose = bool(verbose)
        self.history: list[float] = [float(v) for v in history]
        self.iter = len(self.history)

    def _reset(self) -> None:
        self.iter = 0
        self.history.clear()

    def report(self, log_prob: float, *, warn: bool = True, who: str = "") -> bool:
        """Record one iteration's log-likelihood (and warn, as hmmlearn, when it decreased); returns
        :attr:`converged`."""
        h = self.history
        if self.verbose:
            delta = log_prob - h[-1] if h else math.nan
            print(self._template.format(iter=self.iter + 1, log_prob=log_prob, delta=delta), file=sys.stderr)
        if warn and h and log_prob - h[-1] < -_PRECISION:
            log.warning("%sModel is not converging.  Current: %s is not greater than %s. Delta is %s", who,
                        log_prob, h[-1], log_prob - h[-1])
        h.append(float(log_prob))
        self.iter += 1
        return self.converged

    @property
    def reached_tol(self) -> bool:
        """The last iteration gained less than ``tol``."""
        return len(self.history) >= 2 and self.history[-1] - self.history[-2] < self.tol

    @property
    def converged(self) -> bool:
        """Whether EM converged (hmmlearn: ``n_iter`` reached, or a gain below ``tol``)."""
        return self.iter == self.n_iter or self.reached_tol

    # a sequence of floats, as the history list this monitor replaced
    def __len__(self) -> int:
        return len(self.history)

    def __getitem__(self, i):  # noqa: ANN001
        return self.history[i]

    def __iter__(self) -> Iterator[float]:
        return iter(self.history)

    def __array__(self, dtype=None, copy=None):  # noqa: ANN001
        return np.asarray(self.history, dtype=dtype)

    def __eq__(self, other: object) -> bool:
        if isinstance(other, ConvergenceMonitor):
            return self.history == other.history and self.tol == other.tol and self.n_iter == other.n_iter
        if isinstance(other, (list, tuple)):
            return self.history == list(other)
        return NotImplemented

    def __repr__(self) -> str:
        return (f"ConvergenceMonitor(tol={self.tol}, n_iter={self.n_iter}, verbose={self.verbose}, "
                f"iter={self.iter}, history={self.history})")
