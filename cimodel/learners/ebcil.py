"""Effect-Based Conceptual Imitation Learning, EBCIL (Sec. IV-C)."""
from __future__ import annotations

from typing import Any, Callable, Hashable

import torch

from cimodel.config import LearnerConfig
from cimodel.learners.base import ConceptLearner, RankedConcept, Scores
from cimodel.learners.records import StepOutcome, StepRecord

__all__ = ["EBCIL"]


class EBCIL(ConceptLearner):
    """The memory and clustering of RBCIL with the concept given by the effect of the demonstration.

    ``observe(x, effect)``: ``effect`` is an effect label (str or int), or a raw effect when
    ``effect_recognizer`` (callable effect -> label) is given. A new label founds a concept (Alg. 1 lines
    22-24) whose ``label`` it becomes (``memory.concept_labels``); a known one is learnt exactly as a rewarded
    concept in RBCIL (lines 6-17). ``first_reward`` of the record is the Sec. VI-A score: +1 if x was recognised
    as that concept before learning, else -1.

    Args:
        config, motor_inverse, **overrides: as :class:`~cimodel.learners.base.ConceptLearner`.
        effect_recognizer: optional raw effect -> effect label.
    """

    def __init__(self, config: LearnerConfig | int | None = None, *,
                 effect_recognizer: Callable[[Any], Hashable] | None = None,
                 motor_inverse: Callable[[torch.Tensor], torch.Tensor] | None = None, **overrides: Any) -> None:
        super().__init__(config, motor_inverse=motor_inverse, **overrides)
        self.effect_recognizer = effect_recognizer

    @staticmethod
    def _check_label(label: Any) -> Hashable:
        if isinstance(label, bool) or not isinstance(label, (str, int)):
            raise ValueError(f"effect label must be a str or int, got {label!r} ({type(label).__name__})")
        return label

    def _concept_of_label(self, label: Hashable) -> int | None:
        return next((cid for cid, lab in self.memory.concept_labels.items() if lab == label), None)

    def rank_concepts(self, x: torch.Tensor) -> list[RankedConcept]:
        """The concepts by their best LTM prototype's log-likelihood of ``x`` (the order the Sec. VI-A score
        reads its prediction from; WM exemplars are not ranked). See :meth:`ConceptLearner.rank_concepts`."""
        return self._ranking_without_exemplars(self._score(self.validate(x)))

    def _ranking_without_exemplars(self, scores: Scores) -> list[RankedConcept]:
        return self._ranking({r: v for r, v in scores.items() if r.kind != "exemplar"})

    def observe(self, x: torch.Tensor, effect: Any, action: torch.Tensor | None = None) -> StepRecord:
        """One EBCIL cycle for demonstration ``x``.

        Args:
            x: the demonstration, ``[T, n_features]``.
            effect: its effect label, or a raw effect for ``effect_recognizer``.
            action: the motor program to store if ``x`` founds a concept (default: ``motor_inverse(x)``, else x).

        Returns:
            The step's :class:`StepRecord`.

        Raises:
            ValueError: bad input, an effect label that is not a str or int, or a step that could not be learnt
                (nothing changes; a step that raises anything leaves the learner exactly as it was).
        """
        x = self.validate(x)
        if action is not None:
            action = self._validate_action(action, "action")
        label = self._check_label(self.effect_recognizer(effect) if self.effect_recognizer is not None else effect)
        with self._step():
            step = len(self.history)
            scores = self._score(x)
            ranking = self._ranking_without_exemplars(scores)
            predicted = ranking[0].concept if ranking and ranking[0].model is not None else None
            y = self._concept_of_label(label)
            score = 1 if (y is not None and predicted == y) else -1
            if y is None:
                y = self._new_concept(x, self._motor_program(x, action), step, label=label)
                return self._record(step, y, True, score, [], None, StepOutcome("new_concept"))
            winner = next((ref for c, ref, _ in ranking if c == y), None)
            out = self._learn(x, y, winner, scores, step)
            return self._record(step, y, False, score, [], winner, out)

    @classmethod
    def load(cls, path: str, motor_inverse: Callable | None = None, effect_recognizer: Callable | None = None,
             **kwargs: Any) -> "EBCIL":
        """:meth:`ConceptLearner.load` with the (not stored) ``effect_recognizer``."""
        return super().load(path, motor_inverse=motor_inverse, effect_recognizer=effect_recognizer, **kwargs)
