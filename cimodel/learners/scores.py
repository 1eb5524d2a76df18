"""Log-likelihoods of WM exemplars under perceptual prototypes, kept between ``reabsorb`` tests.

``reabsorb`` tests a concept's WM exemplars against its perceptual prototypes (Alg. 1 line 7 again) each time
the concept stores an exemplar. Between two tests most pairs are unchanged: a learning step replaces the models
it changes and never changes one in place, and an exemplar's sequence never changes. So
``log P(exemplar's sequence | prototype's model)`` is kept for each pair of those objects, found again by their
identity and the model's parameter versions (a model changed in place between steps, e.g. by hand, is scored
again), and only the pairs that are new (a new exemplar, a new or updated prototype) are scored, in one
:class:`~cimodel.hmm.HMMBank` call. A new exemplar's scores under the models line 1 ranked it by are known
before it is stored (:meth:`ExemplarScores.line1`): line 1 scores them in the same step.

Nothing here is saved with the memory: a loaded learner scores its pairs again.
"""
from __future__ import annotations

from collections.abc import Iterable, Sequence
from typing import Any

import torch

from cimodel.hmm import HMMBank
from cimodel.hmm.params import version_key
from cimodel.memory import Exemplar, Prototype

__all__ = ["ExemplarScores"]

# prototype id -> (its model when scored, that model's version_key or None (line 1, this step), log-likelihood)
Row = dict[int, tuple[Any, tuple | None, float]]


class ExemplarScores:
    """Cached ``log P(sequence | model)`` of exemplars (rows) under prototype models, by object identity."""

    def __init__(self) -> None:
        self._rows: dict[int, tuple[torch.Tensor, Row]] = {}  # exemplar id -> (its sequence, row)
        self._line1: tuple[torch.Tensor, Sequence[int], Sequence[Any], Sequence[float]] | None = None

    def line1(self, x: torch.Tensor, ids: Sequence[int], models: Sequence[Any], lls: Sequence[float]) -> None:
        """Line 1's scores of demonstration ``x`` (model ids, models, log-likelihoods, kept as given: most steps
        store no exemplar); they become the row of the exemplar that stores ``x`` (the same tensor), if one does."""
        self._line1 = (x, ids, models, lls)

    def matrix(self, exemplars: Sequence[Exemplar], prototypes: Sequence[Prototype]) -> torch.Tensor:
        """``[E, P]`` float64 log-likelihoods of the exemplars' sequences under the prototypes' models; the pairs
        not kept are scored in one bank call. Rows of exemplars not given are kept only while their exemplars
        are (:meth:`forget`)."""
        rows = [self._row(e) for e in exemplars]
        versions = [version_key([p.model]) for p in prototypes]

        def kept(entry: tuple | None, p: Prototype, v: tuple | None) -> bool:
            return entry is not None and entry[0] is p.model and v is not None and entry[1] in (v, None)

        stale = [[not kept(row.get(p.id), p, v) for p, v in zip(prototypes, versions)] for row in rows]
        todo_e = [i for i, s in enumerate(stale) if any(s)]
        if todo_e:
            todo_p = [k for k in range(len(prototypes)) if any(stale[i][k] for i in todo_e)]
            with torch.no_grad():
                ll = HMMBank([prototypes[k].model for k in todo_p]).log_likelihood(
                    [exemplars[i].sequence for i in todo_e]).to(torch.float64).tolist()
            for a, i in enumerate(todo_e):
                for b, k in enumerate(todo_p):
                    rows[i][prototypes[k].id] = (prototypes[k].model, versions[k], ll[a][b])
        ids = {p.id for p in prototypes}
        for row in rows:  # what else a row held (other models of line 1, prototypes since gone) is of no more use
            for pid in [pid for pid in row if pid not in ids]:
                del row[pid]
            for p, v in zip(prototypes, versions):  # line 1's entries, now stamped with the version they had
                m, was, value = row[p.id]
                if was is None:
                    row[p.id] = (m, v, value)
        return torch.tensor([[row[p.id][2] for p in prototypes] for row in rows], dtype=torch.float64)

    def forget(self, keep: Iterable[int]) -> None:
        """Drop the rows of exemplars whose ids are not in ``keep`` (those that left WM)."""
        keep = set(keep)
        for eid in [eid for eid in self._rows if eid not in keep]:
            del self._rows[eid]

    def _row(self, e: Exemplar) -> Row:
        entry = self._rows.get(e.id)
        if entry is None or entry[0] is not e.sequence:  # a new exemplar (or an id reused after an undone step)
            fresh: Row = {}
            if self._line1 is not None and self._line1[0] is e.sequence:
                fresh = {i: (m, None, ll) for i, m, ll in zip(*self._line1[1:])}
            entry = (e.sequence, fresh)
            self._rows[e.id] = entry
        return entry[1]
