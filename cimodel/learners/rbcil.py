"""Reinforcement-Based Conceptual Imitation Learning, RBCIL (Sec. IV-B, Algorithm 1)."""
from __future__ import annotations

from typing import Callable

import torch

from cimodel.learners.base import ConceptLearner
from cimodel.learners.records import StepOutcome, StepRecord
from cimodel.learners.teachers import TeacherError, check_reinforcement

__all__ = ["RBCIL"]


class RBCIL(ConceptLearner):
    """Algorithm 1. ``observe(x, teacher)`` runs one cycle for demonstration x.

    The agent ranks the concepts by their best LTM prototype's log-likelihood of x (line 1, eq. 16-17), performs
    each in turn (``teacher(concept_id)`` judges it, +1 / -1; lines 3-5 and 18-19) until rewarded, then absorbs x
    into a perceptual prototype (lines 7-8) or stores it as an exemplar, updates the conceptual prototype and
    tries clustering (lines 10-12); if every concept is punished it founds a new concept (lines 22-24), calling
    ``teacher.on_new_concept(concept_id)`` when the teacher has it. ``conceptual_prototypes=False`` is the
    paper's comparison variant (no conceptual prototypes; see ``untried_order`` in :mod:`cimodel.learners.base`).
    """

    def observe(self, x: torch.Tensor, teacher: Callable[[int], int], action: torch.Tensor | None = None) -> StepRecord:
        """One Algorithm 1 cycle for demonstration ``x``.

        Args:
            x: the demonstration, ``[T, n_features]``.
            teacher: ``teacher(concept_id) -> +1 | -1`` (optionally with ``on_new_concept`` / ``bind_learner``).
            action: the motor program m* to store if ``x`` founds a concept (default: ``motor_inverse(x)``, else x).

        Returns:
            The step's :class:`StepRecord`.

        Raises:
            ValueError: bad input, or a step that could not be learnt (nothing changes).
            TeacherError: a teacher answer other than +1 / -1.

        A step that raises anything (a teacher or its ``on_new_concept`` hook, an interrupt) leaves the learner
        exactly as it was: memory, history, RNG counter and caches.
        """
        x = self.validate(x)
        if not callable(teacher):
            raise TeacherError(f"teacher must be callable concept_id -> +1/-1, got {type(teacher).__name__}")
        if action is not None:
            action = self._validate_action(action, "action")
        with self._step():
            bind = getattr(teacher, "bind_learner", None)
            if callable(bind):
                bind(self)
            step = len(self.history)
            scores, ranking = self._line1(x)
            tried: list[int] = []
            first_reward: int | None = None
            for y, winner, _ll in ranking:  # lines 1-5, repeated by line 19
                r = check_reinforcement(teacher(y), y)
                tried.append(y)
                if first_reward is None:
                    first_reward = r
                if r > 0:
                    out = self._learn(x, y, winner, scores, step)  # lines 6-17
                    return self._record(step, y, False, first_reward, tried, winner, out)
            # lines 21-24: no (untried) concept left
            motor = self._motor_program(x, action)
            y = self._new_concept(x, motor, step)
            hook = getattr(teacher, "on_new_concept", None)
            if callable(hook):
                hook(y)
            return self._record(step, y, True, -1 if first_reward is None else first_reward, tried, None,
                                StepOutcome("new_concept"))
