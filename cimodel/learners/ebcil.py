"""Effect-Based Conceptual Imitation Learning, EBCIL (Sec. IV-C)."""
from __future__ import annotations

from typing import Any, Callable, Hashable

import torch

from cimodel.learners.base import ConceptLearner
from cimodel.learners.records import StepRecord

__all__ = ["EBCIL"]


class EBCIL(ConceptLearner):
    """The memory and clustering of RBCIL with the concept given by the effect of the demonstration.

    ``observe(x, effect)``: ``effect`` is an effect label (str or int), or a raw effect when
    ``effect_recognizer`` (callable effect -> label) is given. A new label founds a concept (Alg. 1 lines
    22-24); a known one is learnt exactly as a rewarded concept in RBCIL (lines 6-17). ``first_reward`` of the
    record is the Sec. VI-A score: +1 if x was recognised as that concept before learning, else -1.
    """

    def __init__(self, n_features: int, *args: Any, effect_recognizer: Callable[[Any], Hashable] | None = None,
                 **kwargs: Any) -> None:
        super().__init__(n_features, *args, **kwargs)
        self.effect_recognizer = effect_recognizer

    @property
    def label_to_concept(self) -> dict[Hashable, int]:
        return {c.label: c.id for c in self.memory.concepts.values()}

    @staticmethod
    def _check_label(label: Any) -> Hashable:
        if isinstance(label, bool) or not isinstance(label, (str, int)):
            raise ValueError(f"effect label must be a str or int, got {label!r} ({type(label).__name__})")
        return label

    def observe(self, x: torch.Tensor, effect: Any, action: torch.Tensor | None = None) -> StepRecord:
        """One EBCIL cycle; returns the :class:`StepRecord`. Bad input raises before memory changes."""
        x = self._validate(x)
        if action is not None:
            action = self._validate_action(action, "action")
        label = self._check_label(self.effect_recognizer(effect) if self.effect_recognizer is not None else effect)
        step = len(self.history)
        scores = self._score(x)
        ranking = self._ranking({r: v for r, v in scores.items() if r.kind != "exemplar"})
        predicted = ranking[0][0] if ranking and ranking[0][1] is not None else None
        y = self.label_to_concept.get(label)
        score = 1 if (y is not None and predicted == y) else -1
        if y is None:
            y = self._new_concept(x, self._motor_program(x, action), step, label=label)
            return self._record(step, y, True, score, [], None, {"branch": "new_concept"})
        winner = next((ref for c, ref, _ in ranking if c == y), None)
        out = self._learn(x, y, winner, scores, step)
        rec = self._record(step, y, False, score, [], winner, out)
        return rec

    @classmethod
    def load(cls, path: str, motor_inverse: Callable | None = None, effect_recognizer: Callable | None = None,
             **kwargs: Any) -> "EBCIL":
        return super().load(path, motor_inverse=motor_inverse, effect_recognizer=effect_recognizer, **kwargs)
