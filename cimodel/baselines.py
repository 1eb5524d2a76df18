"""Batch HMM baselines of Sec. V-A3: one HMM per concept, one per labelled perceptual variant, or both.

All models are trained in ONE batched :func:`cimodel.hmm.fit_models` call (same parameters as the learners:
10 states, left-right, diag); recognition is eqs. 2-3 over ONE :class:`HMMBank` call.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Hashable, Literal, Sequence

import torch

__all__ = ["BatchRecognition", "BatchConceptual", "BatchPerceptual", "BatchBoth"]


@dataclass
class BatchRecognition:
    """``concept``: recognised label; ``model``: index into ``models``; ``kind``: "conceptual" | "perceptual";
    ``scores``: eq. 2 value per concept label; ``log_likelihoods``: [M] tensor over all models."""

    concept: Hashable
    model: int
    kind: Literal["conceptual", "perceptual"]
    scores: dict
    log_likelihoods: torch.Tensor


class _BatchModels:
    uses_concepts: bool = False
    uses_variants: bool = False

    def __init__(self, n_features: int, n_states: int = 10, covariance_type: str = "diag",
                 topology: str = "left-right", max_jump: int = 1, min_covar: float = 1e-3, n_iter: int = 20,
                 seed: int = 0, dtype: torch.dtype = torch.float64) -> None:
        self.n_features, self.n_states, self.covariance_type, self.topology = n_features, n_states, covariance_type, topology
        self.max_jump, self.min_covar, self.n_iter, self.seed, self.dtype = max_jump, min_covar, n_iter, seed, dtype
        self.models: list = []
        self.model_concepts: list[Hashable] = []
        self.model_kinds: list[str] = []
        self.model_variants: list[Hashable | None] = []
        self._bank = None

    def _validate(self, sequences: Sequence[torch.Tensor]) -> list[torch.Tensor]:
        from cimodel.hmm import validate_sequences

        if isinstance(sequences, torch.Tensor) and sequences.dim() == 2:
            raise ValueError("expected a list of [T, D] sequences, got one [T, D] tensor")
        return validate_sequences(list(sequences), self.n_features, dtype=self.dtype, min_length=2)

    def fit(self, sequences: Sequence[torch.Tensor], concept_labels: Sequence[Hashable],
            variant_labels: Sequence[Hashable] | None = None) -> "_BatchModels":
        """Train the models on labelled demonstrations (variants needed by the perceptual models)."""
        from cimodel.hmm import GaussianHMM, HMMBank, fit_models

        seqs = self._validate(sequences)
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
        models = [GaussianHMM(self.n_states, self.n_features, self.covariance_type, self.topology,
                              max_jump=self.max_jump, min_covar=self.min_covar, n_iter=self.n_iter,
                              dtype=self.dtype, seed=self.seed + k) for k in range(len(keys))]
        self.models = list(fit_models(models, [groups[k] for k in keys]))
        self.model_kinds = [k[0] for k in keys]
        self.model_concepts = [k[1] for k in keys]
        self.model_variants = [k[2] for k in keys]
        self._bank = HMMBank(self.models)
        return self

    def recognize_batch(self, sequences: Sequence[torch.Tensor]) -> list[BatchRecognition]:
        """Eqs. 2-3 for every sequence in one [N, M] bank call."""
        if self._bank is None:
            raise ValueError(f"{type(self).__name__} is not fitted")
        seqs = self._validate(sequences)
        with torch.no_grad():
            ll = self._bank.log_likelihood(seqs).to(torch.float64)
        out = []
        for row in ll:
            best = int(torch.argmax(row))
            scores: dict = {}
            for y, v in zip(self.model_concepts, row.tolist()):
                scores[y] = max(scores.get(y, float("-inf")), v)
            out.append(BatchRecognition(self.model_concepts[best], best, self.model_kinds[best], scores, row.clone()))
        return out

    def recognize(self, x: torch.Tensor) -> BatchRecognition:
        return self.recognize_batch([x])[0]

    def predict(self, sequences: Sequence[torch.Tensor]) -> list[Hashable]:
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
    """Conceptual and perceptual batch models together (the paper's non-standard third baseline)."""

    uses_concepts = True
    uses_variants = True
