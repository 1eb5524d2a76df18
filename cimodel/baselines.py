"""Batch HMM baselines of Sec. V-A3: one HMM per concept, one per labelled perceptual variant, or both.

All models are trained in ONE batched :func:`cimodel.hmm.fit_models` call with the learners' settings (one
:class:`~cimodel.config.LearnerConfig`: 10 states, left-right, diag by default); recognition is eqs. 2-3
(:func:`cimodel.recall.recognize_scores`) over ONE :class:`HMMBank` call, with the learners' result type
:class:`~cimodel.recall.Recognition` (``concept`` is a concept label, ``model`` names the winning model by its
kind and its index in :attr:`~_BatchModels.models`).
"""
from __future__ import annotations

from typing import Any, Hashable, Sequence

import torch

from cimodel.config import LearnerConfig
from cimodel.hmm import GaussianHMM, HMMBank, fit_models, validate_sequences
from cimodel.memory import ModelRef
from cimodel.recall import Recognition, recognize_scores, score_matrix

__all__ = ["BatchConceptual", "BatchPerceptual", "BatchBoth"]


class _BatchModels:
    """Batch-trained HMMs of labelled demonstrations.

    Args:
        config: the settings of the HMMs (a :class:`LearnerConfig`, or ``n_features`` as an int); model ``k``
            is seeded with ``config.seed + k``.
        **overrides: settings over ``config`` (e.g. ``n_states=5``).
    """

    uses_concepts: bool = False
    uses_variants: bool = False

    def __init__(self, config: LearnerConfig | int | None = None, **overrides: Any) -> None:
        self.config = LearnerConfig.build(config, **overrides)
        self.models: list[GaussianHMM] = []
        self.model_concepts: list[Hashable] = []
        self.model_kinds: list[str] = []
        self.model_variants: list[Hashable | None] = []
        self._bank: HMMBank | None = None

    @property
    def n_features(self) -> int:
        return self.config.n_features

    def validate(self, sequences: Sequence[torch.Tensor]) -> list[torch.Tensor]:
        """Check a list of ``[T, n_features]`` sequences (at least ``config.min_length`` frames, finite, within
        the learners' magnitude limit :meth:`LearnerConfig.max_abs_value`) and return them."""
        if isinstance(sequences, torch.Tensor) and sequences.dim() == 2:
            raise ValueError("expected a list of [T, D] sequences, got one [T, D] tensor")
        seqs = validate_sequences(list(sequences), self.n_features, dtype=self.config.torch_dtype,
                                  min_length=self.config.min_length,
                                  min_length_reason="frames a demonstration needs with these HMMs")
        for i, s in enumerate(seqs):
            problem = self.config.magnitude_problem(s)
            if problem:
                raise ValueError(f"sequence {i} {problem}; rescale it")
        return seqs

    def fit(self, sequences: Sequence[torch.Tensor], concept_labels: Sequence[Hashable],
            variant_labels: Sequence[Hashable] | None = None) -> "_BatchModels":
        """Train the models on labelled demonstrations (variants needed by the perceptual models)."""
        seqs = self.validate(sequences)
        if len(concept_labels) != len(seqs):
            raise ValueError(f"{len(concept_labels)} concept labels for {len(seqs)} sequences")
        if self.uses_variants:
            if variant_labels is None or len(variant_labels) != len(seqs):
                raise ValueError(f"{type(self).__name__} needs one variant label per sequence")
        groups: dict[tuple, list[torch.Tensor]] = {}
        for i, (s, y) in enumerate(zip(seqs, concept_labels)):
            if self.uses_concepts:
                groups.setdefault(("conceptual", y, None), []).append(s)
            if self.uses_variants:
                groups.setdefault(("perceptual", y, variant_labels[i]), []).append(s)
        keys = list(groups)
        c = self.config
        models = [GaussianHMM(**c.hmm_kwargs(), seed=c.seed + k) for k in range(len(keys))]
        self.models = list(fit_models(models, [groups[k] for k in keys]))
        self.model_kinds = [k[0] for k in keys]
        self.model_concepts = [k[1] for k in keys]
        self.model_variants = [k[2] for k in keys]
        self._bank = HMMBank(self.models)
        return self

    def recognize_batch(self, sequences: Sequence[torch.Tensor]) -> list[Recognition]:
        """Eqs. 2-3 for every sequence in one [N, M] bank call."""
        if self._bank is None:
            raise ValueError(f"{type(self).__name__} is not fitted")
        ll = score_matrix(self.models, self.validate(sequences), bank=self._bank)
        refs = [ModelRef(k, i) for i, k in enumerate(self.model_kinds)]
        return recognize_scores(ll, refs, self.model_concepts)

    def recognize(self, x: torch.Tensor) -> Recognition:
        """Eqs. 2-3 for one ``[T, D]`` sequence."""
        return self.recognize_batch([x])[0]

    def predict(self, sequences: Sequence[torch.Tensor]) -> list[Hashable]:
        """The recognised concept label of every sequence."""
        return [r.concept for r in self.recognize_batch(sequences)]

    def regenerate(self, concept: Hashable, variant: Hashable | None = None, length: int | None = None) -> torch.Tensor:
        """Generalised trajectory of a perceptual model of ``concept`` (first one, or the given ``variant``)."""
        for m, k, y, v in zip(self.models, self.model_kinds, self.model_concepts, self.model_variants):
            if k == "perceptual" and y == concept and (variant is None or v == variant):
                return m.generalized_trajectory(length)
        raise ValueError(f"{type(self).__name__} has no perceptual model for concept {concept!r} (variant {variant!r})")


class BatchConceptual(_BatchModels):
    """One HMM per concept (all its variants pushed into one model): recognition only."""

    uses_concepts = True


class BatchPerceptual(_BatchModels):
    """One HMM per (concept, perceptual variant), variants labelled by hand: recognition and regeneration."""

    uses_variants = True


class BatchBoth(_BatchModels):
    """Conceptual and perceptual batch models together (the paper's non-standard third baseline): exactly the
    models of :class:`BatchConceptual` and :class:`BatchPerceptual` trained with the same settings, so a run that
    has both can :meth:`join` them instead of training them again."""

    uses_concepts = True
    uses_variants = True

    def fit(self, sequences: Sequence[torch.Tensor], concept_labels: Sequence[Hashable],
            variant_labels: Sequence[Hashable] | None = None) -> "BatchBoth":
        """Train the conceptual and the perceptual models (see :meth:`join`)."""
        if variant_labels is None or len(variant_labels) != len(concept_labels):
            raise ValueError(f"{type(self).__name__} needs one variant label per sequence")
        conceptual = BatchConceptual(self.config).fit(sequences, concept_labels)
        return self._take(conceptual, BatchPerceptual(self.config).fit(sequences, concept_labels, variant_labels))

    @classmethod
    def join(cls, conceptual: BatchConceptual, perceptual: BatchPerceptual) -> "BatchBoth":
        """The union of two fitted baselines of one setting (conceptual models first)."""
        if not isinstance(conceptual, BatchConceptual) or not isinstance(perceptual, BatchPerceptual):
            raise ValueError("BatchBoth.join needs a fitted BatchConceptual and a fitted BatchPerceptual")
        if conceptual.config != perceptual.config:
            raise ValueError("BatchBoth.join: the two baselines were trained with different settings")
        if conceptual._bank is None or perceptual._bank is None:
            raise ValueError("BatchBoth.join: both baselines must be fitted")
        return cls(conceptual.config)._take(conceptual, perceptual)

    def _take(self, conceptual: _BatchModels, perceptual: _BatchModels) -> "BatchBoth":
        parts = (conceptual, perceptual)
        self.models = [m for p in parts for m in p.models]
        self.model_kinds = [k for p in parts for k in p.model_kinds]
        self.model_concepts = [y for p in parts for y in p.model_concepts]
        self.model_variants = [v for p in parts for v in p.model_variants]
        self._bank = HMMBank(self.models)
        return self
