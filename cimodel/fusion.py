"""Multimodal concept recognition (Sec. V-C, eqs. 24-26).

A multimodal concept is a set of prototypes from several modalities. Here each modality has its own
learner (its own memory of exemplars and prototypes); ``concept_labels`` align the modalities' concept
ids to shared concept labels (by default each concept's ``label``: the effect label in EBCIL; an RBCIL
learner's concepts are named by its teacher, ``SimulatedTeacher.concept_labels``).

Eq. 24: ``log P(x_1..x_L | q_y) = sum_l max_{lambda in q_y, modality l} log P(x_l | lambda) / T_l``;
eq. 25: ``y* = argmax_y``; eq. 26: the confidence, the mean over test items of
``(1/L) (log P(.. | q_true) - max_{y != true} log P(.. | q_y))``.

Choice where the paper is silent: the max of eq. 24 over a concept's prototypes in a modality where the concept
has none. Read literally it is -inf, so a concept missing from one perceived modality could never win.
``missing`` chooses (:data:`MISSING_RULES`):

* ``"worst"`` (default): the missing term is the modality's worst per-frame score among the concepts it knows
  for that item. A missing term is then never worth more than a present one, and a concept learned from fewer
  modalities stays recognisable;
* ``"common"``: only concepts known in every perceived modality are candidates (the literal -inf reading);
* ``"skip"``: the term is left out of the sum. This favours the concepts a modality never learned (an unknown
  concept escapes that modality's, usually negative, term) and is kept only for comparison.

A concept none of the perceived modalities knows is never a candidate. Measured on the FSDD fusion experiment
(README "Choices"; ``benchmarks/vague_points.py --fusion``).
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Hashable, Mapping, Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np
import torch

from cimodel.config import check_recall_mode
from cimodel.learners.base import ConceptLearner
from cimodel.recall import RecallMode, recognize_batch

__all__ = ["FusedRecognition", "MultimodalRecognizer", "fuse_scores", "recognition_confidence", "MISSING_RULES",
           "MissingRule"]

MissingRule = Literal["worst", "common", "skip"]
MISSING_RULES: tuple[str, ...] = ("worst", "common", "skip")


@dataclass
class FusedRecognition:
    """Eq. 25 result: the concept label, the fused eq. 24 score of every candidate concept, and the
    per-modality per-frame terms (``per_modality[name][label]``)."""

    concept: Hashable | None
    scores: dict[Hashable, float]
    per_modality: dict[str, dict[Hashable, float]]


def fuse_scores(per_modality: Mapping[str, Mapping[Hashable, float]],
                missing: MissingRule = "worst") -> dict[Hashable, float]:
    """Eq. 24 from per-modality, per-concept length-normalised log-likelihoods.

    Args:
        per_modality: modality -> {concept label: max over its prototypes of log P(x_l | lambda) / T_l}.
        missing: what a concept without a term in a modality gets (see the module docstring); a modality that
            knows no concept at all adds nothing.

    Returns:
        Concept label -> fused score, for the candidate concepts.

    Raises:
        ValueError: an unknown ``missing`` rule; a NaN or +inf score (-inf, a concept no model of it can explain,
            is kept).
        TypeError: ``per_modality`` or a modality's terms not a mapping, a score that is not a real number.
    """
    if missing not in MISSING_RULES:
        raise ValueError(f"unknown missing-term rule {missing!r}; expected one of {MISSING_RULES}")
    if not isinstance(per_modality, Mapping):
        raise TypeError(f"per_modality must be a dict modality -> {{concept: score}}, got "
                        f"{type(per_modality).__name__}")
    for name, terms in per_modality.items():
        if not isinstance(terms, Mapping):
            raise TypeError(f"modality {name!r}: the terms must be a dict concept -> score, got {type(terms).__name__}")
        for key, v in terms.items():
            if isinstance(v, bool) or not isinstance(v, numbers.Real):
                raise TypeError(f"modality {name!r}, concept {key!r}: score {v!r} is not a real number")
            if math.isnan(v) or v == math.inf:
                raise ValueError(f"modality {name!r}, concept {key!r}: score {v!r}; expected a log-likelihood "
                                 "(finite, or -inf)")
    present = [terms for terms in per_modality.values() if terms]
    keys = list(dict.fromkeys(k for terms in present for k in terms))
    if missing == "common":
        keys = [k for k in keys if all(k in terms for terms in present)]
    fused: dict[Hashable, float] = {}
    for key in keys:
        total = 0.0
        for terms in present:
            if key in terms:
                total += float(terms[key])
            elif missing == "worst":
                total += float(min(terms.values()))
        fused[key] = total
    return fused


class MultimodalRecognizer:
    """Recognise simultaneous perceptions of several modalities with eqs. 24-25.

    Args:
        learners: modality name -> a trained learner (``RBCIL``/``EBCIL``) of that modality.
        concept_labels: modality name -> {learner concept id -> shared concept label}. Missing modalities
            use each concept's ``label`` (an error if a concept has none).
        using: which of each memory's HMMs recognise (:data:`~cimodel.config.RECALL_MODES`); None (default): each
            modality's learner its own setting ``config.recall``. Eq. 24 sums one term per modality, each the
            best of that modality's models, so modalities whose learners recall differently fuse without
            conflict (e.g. a paper-reading learner, ``"prototypes"``, beside a default one,
            ``"prototypes+exemplars"``).
        missing: the eq. 24 term of a concept a modality has no prototype of (:func:`fuse_scores`).
    """

    def __init__(
        self,
        learners: Mapping[str, object],
        concept_labels: Mapping[str, Mapping[int, Hashable]] | None = None,
        using: RecallMode | None = None,
        missing: MissingRule = "worst",
    ) -> None:
        if not learners:
            raise ValueError("MultimodalRecognizer needs at least one modality's learner")
        if using is not None:
            check_recall_mode(using)
        if missing not in MISSING_RULES:
            raise ValueError(f"unknown missing-term rule {missing!r}; expected one of {MISSING_RULES}")
        if concept_labels is not None and not isinstance(concept_labels, Mapping):
            raise TypeError(f"concept_labels must be a dict modality -> {{concept id: label}}, got "
                            f"{type(concept_labels).__name__}")
        self.learners = dict(learners)
        for name, learner in self.learners.items():
            if not isinstance(learner, ConceptLearner):
                raise TypeError(f"modality {name!r}: expected a learner (RBCIL, EBCIL), got {type(learner).__name__}")
        self.using = using
        self.missing = missing
        self._given: dict[str, dict[int, Hashable]] = {}
        for name in self.learners:
            given = None if concept_labels is None else concept_labels.get(name)
            if given is not None:
                if not isinstance(given, Mapping):
                    raise TypeError(f"modality {name!r}: concept_labels must be a dict concept id -> label, got "
                                    f"{type(given).__name__}")
                self._given[name] = dict(given)
            else:
                self.labels_of(name)  # every concept must carry a label

    def labels_of(self, name: str) -> dict[int, Hashable]:
        """Modality ``name``'s concept id -> shared label: the ``concept_labels`` given, else its concepts' own
        labels as they are now (a concept founded after construction included).

        Raises:
            ValueError: a concept without a label.
        """
        if name in self._given:
            return self._given[name]
        memory = self.learners[name].memory
        labels = memory.concept_labels
        unlabelled = [cid for cid in memory.concepts if cid not in labels]
        if unlabelled:
            raise ValueError(f"modality {name!r}: concept {unlabelled[0]} has no label; pass concept_labels "
                             "to align the modalities")
        return labels

    @property
    def concept_labels(self) -> dict[str, dict[int, Hashable]]:
        """Modality name -> :meth:`labels_of` it."""
        return {name: self.labels_of(name) for name in self.learners}

    @property
    def modalities(self) -> list[str]:
        return list(self.learners)

    def mode_of(self, name: str) -> RecallMode:
        """The recall mode modality ``name`` recognises with: ``using``, else its learner's ``config.recall``."""
        return self.using if self.using is not None else self.learners[name].config.recall

    def modality_terms(self, name: str, sequences: Sequence[torch.Tensor]) -> list[dict[Hashable, float]]:
        """Per-item ``{key: max_lambda log P(x|lambda) / T}`` for one modality (one batched bank call)."""
        if name not in self.learners:
            raise ValueError(f"unknown modality {name!r}; this recogniser has {self.modalities}")
        learner = self.learners[name]
        try:
            seqs = [learner.validate(s, f"sequence {i}") for i, s in enumerate(sequences)]
            recs = recognize_batch(learner.memory, seqs, using=self.mode_of(name))
        except ValueError as exc:
            raise ValueError(f"modality {name!r}: {exc}") from None
        keys = self.labels_of(name)
        out = []
        for seq, rec in zip(seqs, recs):
            T = int(seq.shape[0])
            terms: dict[Hashable, float] = {}
            for cid, ll in rec.scores.items():
                if not np.isfinite(ll):
                    continue  # the concept has no model in this modality: skipped
                if cid not in keys:
                    raise ValueError(f"modality {name!r}: concept {cid} is missing from concept_labels")
                key = keys[cid]
                terms[key] = max(terms.get(key, -np.inf), ll / T)
            out.append(terms)
        return out

    def recognize_batch(self, perceptions: Sequence[Mapping[str, torch.Tensor]]) -> list[FusedRecognition]:
        """Eqs. 24-25 for many items; each item maps modality names to its ``[T_l, D_l]`` sequence.

        All items must perceive the same modalities (batched per modality)."""
        if isinstance(perceptions, Mapping):
            raise TypeError("recognize_batch expects a list of dicts modality name -> sequence; use recognize() "
                            "for one")
        perceptions = list(perceptions)
        if not perceptions:
            return []
        for i, p in enumerate(perceptions):
            if not isinstance(p, Mapping):
                raise TypeError(f"item {i} is a {type(p).__name__}; each item must be a dict modality name -> "
                                "[T, D] sequence")
        names = list(perceptions[0])
        if not names:
            raise ValueError("an item perceives no modality")
        for i, p in enumerate(perceptions):
            if set(p) != set(names):  # the same modalities, in any order
                raise ValueError(f"item {i} perceives modalities {list(p)}, item 0 perceives {names}")
        unknown = [n for n in names if n not in self.learners]
        if unknown:
            raise ValueError(f"unknown modalities {unknown}; this recogniser has {self.modalities}")
        terms = {n: self.modality_terms(n, [p[n] for p in perceptions]) for n in names}
        out = []
        for i in range(len(perceptions)):
            per = {n: terms[n][i] for n in names}
            fused = fuse_scores(per, self.missing)
            best = max(fused, key=fused.get) if fused else None
            out.append(FusedRecognition(best, fused, per))
        return out

    def recognize(self, perception: Mapping[str, torch.Tensor]) -> FusedRecognition:
        """Eqs. 24-25 for one item (modality name -> ``[T_l, D_l]`` sequence)."""
        if not isinstance(perception, Mapping):
            raise TypeError(f"recognize needs a dict modality name -> [T, D] sequence, got "
                            f"{type(perception).__name__}")
        return self.recognize_batch([perception])[0]


def recognition_confidence(results: Sequence[FusedRecognition], true_keys: Sequence[Hashable]) -> float:
    """Eq. 26: mean over items of ``(1/L)(score(true) - max_{y != true} score(y))``.

    ``L`` is the number of modalities perceived by the item. Items whose true concept is not among
    the candidates count with the true score at -inf (so a missing concept shows up, rather than
    being silently dropped) — the result is then -inf.
    """
    if len(results) != len(true_keys) or not results:
        raise ValueError(f"need one true concept per result; got {len(results)} results, {len(true_keys)} keys")
    vals = []
    for r, y in zip(results, true_keys):
        L = max(1, len(r.per_modality))
        true = r.scores.get(y, -np.inf)
        others = [v for k, v in r.scores.items() if k != y]
        rival = max(others) if others else -np.inf
        if not np.isfinite(rival):
            rival = true if np.isfinite(true) else 0.0  # a single candidate: margin 0
        vals.append((true - rival) / L)
    return float(np.mean(vals))
