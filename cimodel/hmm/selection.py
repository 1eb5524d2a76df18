"""Choosing the number of states: candidate sizes fitted in ONE batched ``fit_models`` call, ranked by BIC/AIC."""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any

from torch import Tensor

from .base import BaseHMM
from .em import fit_models
from .gaussian import GaussianHMM

__all__ = ["StateSelection", "select_n_states"]


@dataclass
class StateSelection:
    """The outcome of :func:`select_n_states`.

    Attributes:
        best: the fitted model with the lowest criterion.
        n_states: its number of states.
        criterion: ``"bic"`` or ``"aic"``.
        scores: candidate size -> criterion value (lower is better).
        models: candidate size -> fitted model.
    """

    best: BaseHMM
    n_states: int
    criterion: str
    scores: dict[int, float] = field(default_factory=dict)
    models: dict[int, BaseHMM] = field(default_factory=dict)


def select_n_states(sequences: Sequence[Tensor] | Tensor, candidates: Iterable[int] = range(2, 11), *,
                    criterion: str = "bic", family: type[BaseHMM] = GaussianHMM,
                    weights: Sequence[float] | None = None, **model_kwargs: Any) -> StateSelection:
    """Fit one model per candidate number of states on the same sequences and keep the best by BIC or AIC.

    All candidates train in a single batched :func:`~cimodel.hmm.fit_models` call (padded to the largest size),
    then each is scored on the sequences (:meth:`~cimodel.hmm.base.BaseHMM.bic`, hmmlearn's criterion with
    the chain's structural zeros not counted as free parameters).

    Args:
        sequences: the training sequences ``[T_i, D]``.
        candidates: the numbers of states to try.
        criterion: ``"bic"`` (default) or ``"aic"``.
        family: the model class (:class:`~cimodel.hmm.GaussianHMM` or :class:`~cimodel.hmm.GMMHMM`).
        weights: per-sequence weights.
        **model_kwargs: constructor arguments of every candidate (``n_features`` is read from the data when
            not given), e.g. ``covariance_type``, ``topology``, ``min_covar``, ``n_iter``, ``tol``, ``seed``.

    Returns:
        A :class:`StateSelection`; ties go to the fewer states.

    Raises:
        ValueError: no candidates, a candidate below 1, an unknown criterion, or bad sequences.
    """
    sizes = sorted({int(k) for k in candidates})
    if not sizes or sizes[0] < 1:
        raise ValueError(f"candidates must be numbers of states >= 1, got {sizes}")
    if criterion not in ("bic", "aic"):
        raise ValueError(f"criterion must be 'bic' or 'aic', got {criterion!r}")
    seqs = list(sequences) if not isinstance(sequences, Tensor) or sequences.dim() == 3 else [sequences]
    n_features = model_kwargs.pop("n_features", None) or int(seqs[0].shape[-1])
    models = [family(k, n_features, **model_kwargs) for k in sizes]
    fit_models(models, [seqs] * len(models), None if weights is None else [weights] * len(models))
    score = {k: float(getattr(m, criterion)(seqs)) for k, m in zip(sizes, models)}
    best = min(sizes, key=lambda k: (score[k], k))
    return StateSelection(models[sizes.index(best)], best, criterion, score, dict(zip(sizes, models)))
