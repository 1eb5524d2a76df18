"""Multimodal fusion over the folds of per-modality experiments (Sec. V-C, eqs. 24-26, Fig. 10).

:func:`run_fusion` recognises every fold's test demonstrations with eqs. 24-25 over combinations of the
modalities whose :class:`~.protocol.ExperimentResult` ran on the same :class:`~.data.Dataset` and folds, and
scores each combination's accuracy and eq. 26 confidence.
"""
from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from itertools import combinations
from typing import Any

import numpy as np

from cimodel.config import RecallMode
from cimodel.fusion import MissingRule, MultimodalRecognizer, recognition_confidence

from .protocol import ExperimentResult

__all__ = ["FusionResult", "run_fusion"]


@dataclass
class FusionResult:
    """Sec. V-C: per modality combination, test accuracy and eq. 26 confidence of every fold."""

    combos: list[tuple[str, ...]]
    accuracy: dict[str, list[float]]
    confidence: dict[str, list[float]]

    def summary(self) -> dict[str, Any]:
        """Mean / std accuracy and mean confidence per combination."""
        out = {}
        for c in self.combos:
            acc = self.accuracy["+".join(c)]
            out["+".join(c)] = {
                "accuracy_mean": float(np.mean(acc)),
                "accuracy_std": float(np.std(acc, ddof=1)) if len(acc) > 1 else 0.0,
                "confidence_mean": float(np.mean(self.confidence["+".join(c)])),
                "accuracy_per_fold": acc,
            }
        return out


def run_fusion(experiments: dict[str, ExperimentResult], combos: Sequence[Sequence[str]] | None = None, *,
               using: RecallMode | None = None, missing: MissingRule = "worst") -> FusionResult:
    """Recognise the test demonstrations of every fold with eqs. 24-25 over modality combinations.

    The experiments must come from the same dataset and folds (they do when :func:`run_experiment` ran on
    one :class:`Dataset` with one seed): the same test demonstration is then perceived in every modality.
    ``using`` and ``missing`` are :class:`~cimodel.fusion.MultimodalRecognizer`'s (``using`` None: each modality's
    learners recall with their own ``config.recall``).
    """
    if not isinstance(experiments, Mapping) or not experiments:
        raise ValueError("experiments must be a non-empty mapping of modality name -> ExperimentResult")
    for m, e in experiments.items():
        if not isinstance(e, ExperimentResult):
            raise TypeError(f"experiments[{m!r}] must be an ExperimentResult, got {type(e).__name__}")
    names = list(experiments)
    if combos is None:
        combos = [c for r in range(1, len(names) + 1) for c in combinations(names, r)]
    for c in combos:
        if isinstance(c, str) or not c or any(m not in experiments for m in c):
            raise ValueError(f"combination {c!r} must be a non-empty sequence of experiment names {names}")
    combos = [tuple(c) for c in combos]
    for m, e in experiments.items():
        n_test = 1 + max((int(i) for fr in e.folds if fr.test_index is not None for i in fr.test_index), default=-1)
        if e.features is None or len(e.features) < n_test:
            raise ValueError(f"experiments[{m!r}] has no features for its test demonstrations "
                             f"({0 if e.features is None else len(e.features)} features, {n_test} needed)")
    n_folds = {len(e.folds) for e in experiments.values()}
    if len(n_folds) != 1:
        raise ValueError(f"experiments have different numbers of folds: {n_folds}")
    acc: dict[str, list[float]] = {"+".join(c): [] for c in combos}
    conf: dict[str, list[float]] = {"+".join(c): [] for c in combos}
    for f in range(n_folds.pop()):
        folds = {m: experiments[m].folds[f] for m in names}
        tests = {tuple(fr.test_index.tolist()) for fr in folds.values()}
        if len(tests) != 1:
            raise ValueError(f"fold {f}: the experiments do not share their test demonstrations")
        test_idx = folds[names[0]].test_index
        truth = folds[names[0]].test_true
        for c in combos:
            rec = MultimodalRecognizer({m: folds[m].learner for m in c},
                                       concept_labels={m: folds[m].concept_labels for m in c}, using=using,
                                       missing=missing)
            out = rec.recognize_batch([{m: experiments[m].features[i] for m in c} for i in test_idx])
            key = "+".join(c)
            acc[key].append(float(np.mean([o.concept == y for o, y in zip(out, truth)])))
            conf[key].append(recognition_confidence(out, truth))
    return FusionResult(combos, acc, conf)
