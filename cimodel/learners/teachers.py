"""Teachers for RBCIL (Sec. III-C): same/different judgement of the concept the agent performed.

Protocol: ``teacher(concept_id) -> +1 | -1``; anything else is an error (:func:`check_reinforcement`).
A teacher may implement ``on_new_concept(concept_id)``; the learner calls it when it founds a concept with the
current demonstration (Alg. 1 lines 22-24). A teacher may implement ``bind_learner(learner)``; RBCIL calls it
before asking, so a teacher can show the performed gesture (:class:`InteractiveTeacher`).
"""
from __future__ import annotations

import numbers
from typing import Any, Callable, Hashable, Protocol, runtime_checkable

import torch

__all__ = ["Teacher", "TeacherError", "check_reinforcement", "SimulatedTeacher", "ScriptedTeacher",
           "InteractiveTeacher", "summarize_gesture", "plot_gesture"]


class TeacherError(ValueError):
    """A teacher answered something other than +1 / -1, or was asked about a concept it cannot judge."""


@runtime_checkable
class Teacher(Protocol):
    def __call__(self, concept_id: int) -> int: ...


def check_reinforcement(value: Any, concept_id: int) -> int:
    """Return +1/-1 or raise :class:`TeacherError` (bools, other numbers, strings, None are rejected)."""
    if isinstance(value, bool) or not isinstance(value, (int, float)) or value not in (1, -1):
        raise TeacherError(f"teacher answered {value!r} for concept {concept_id}; expected +1 or -1")
    return int(value)


class _Judgement:
    """The teacher's view of one demonstration with label ``label``."""

    def __init__(self, teacher: "SimulatedTeacher", label: Hashable) -> None:
        self.teacher, self.label = teacher, label

    def __call__(self, concept_id: int) -> int:
        labels = self.teacher.concept_labels
        if concept_id not in labels:
            raise TeacherError(f"SimulatedTeacher: concept {concept_id} was never founded in front of this teacher")
        return 1 if labels[concept_id] == self.label else -1

    def on_new_concept(self, concept_id: int) -> None:
        self.teacher.concept_labels[int(concept_id)] = self.label


class SimulatedTeacher:
    """Judges a performed concept by the label of the demonstration that founded it.

    ``for x, y in stream: learner.observe(x, teacher.judging(y))``.

    Args:
        concept_labels: concept id -> label, learnt through ``on_new_concept`` (the label of the demonstration
            that founded the concept); may be given, e.g. after loading a learner.
    """

    def __init__(self, concept_labels: dict[int, Hashable] | None = None) -> None:
        self.concept_labels: dict[int, Hashable] = dict(concept_labels or {})

    def judging(self, label: Hashable) -> _Judgement:
        """The teacher's judgement of the concepts performed for one demonstration of concept ``label``."""
        return _Judgement(self, label)


class ScriptedTeacher:
    """Answers from a fixed script: ``answers`` a list consumed in order, or a dict concept -> answer.

    Records every question in ``asked``; ``on_new_concept`` ids in ``founded``. For tests and demos.
    """

    def __init__(self, answers: list[Any] | dict[int, Any]) -> None:
        self.answers = answers if isinstance(answers, dict) else list(answers)
        self.asked: list[int] = []
        self.founded: list[int] = []

    def __call__(self, concept_id: int) -> Any:
        self.asked.append(concept_id)
        if isinstance(self.answers, dict):
            return self.answers.get(concept_id, -1)
        if not self.answers:
            raise TeacherError("ScriptedTeacher: script exhausted")
        return self.answers.pop(0)

    def on_new_concept(self, concept_id: int) -> None:
        self.founded.append(concept_id)


def summarize_gesture(trajectory: torch.Tensor) -> str:
    """One-line text description of a [T, D] performed trajectory (for the terminal teacher)."""
    t = trajectory.detach().to(torch.float64)
    if t.dim() != 2:
        return f"a motor program of shape {tuple(t.shape)}"
    net = t.sum(0) if t.shape[1] == 2 else t[-1] - t[0]
    fmt = lambda v: "(" + ", ".join(f"{float(a):.2f}" for a in v) + ")"
    return (f"{t.shape[0]} frames, {t.shape[1]}-D; start {fmt(t[0])}, end {fmt(t[-1])}, "
            f"sum/net {fmt(net)}, range {fmt(t.amax(0) - t.amin(0))}")


def plot_gesture(trajectory: torch.Tensor, path: str, *, displacements: bool = True, title: str = "") -> str:
    """Save a plot of a 2-D gesture to ``path`` (Agg backend); with ``displacements`` the frames are dx/dy and
    are integrated into a path. Returns ``path``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = trajectory.detach().to(torch.float64).cpu()
    if t.dim() != 2 or t.shape[1] < 2:
        raise ValueError(f"plot_gesture needs a [T, >=2] trajectory, got {tuple(t.shape)}")
    xy = t[:, :2].cumsum(0) if displacements else t[:, :2]
    fig, ax = plt.subplots(figsize=(3, 3))
    ax.plot(xy[:, 0].numpy(), xy[:, 1].numpy(), "-")
    ax.plot(xy[:1, 0].numpy(), xy[:1, 1].numpy(), "ro")
    ax.set_aspect("equal")
    ax.set_title(title)
    fig.savefig(path, dpi=80, bbox_inches="tight")
    plt.close(fig)
    return path


class InteractiveTeacher:
    """A terminal teacher: shows the performed gesture and asks yes/no.

    ``learner`` supplies the gesture (its :meth:`regenerate`; bound automatically by ``RBCIL.observe`` when not
    given); ``show(concept_id, regeneration)`` may display or
    save it (e.g. with :func:`plot_gesture`); the text summary is part of the prompt given to ``input``.
    Answers y/yes/+/+1/1 -> +1, n/no/-/-1 -> -1; anything else is asked again up to ``max_attempts`` times,
    then :class:`TeacherError`.
    """

    def __init__(self, learner: Any = None, show: Callable[[int, Any], Any] | None = None,
                 input: Callable[[str], str] = input, max_attempts: int = 3) -> None:
        if isinstance(max_attempts, bool) or not isinstance(max_attempts, numbers.Integral) or max_attempts < 1:
            raise ValueError(f"max_attempts must be an int >= 1, got {max_attempts!r}")
        self.learner, self.show, self.input, self.max_attempts = learner, show, input, int(max_attempts)

    def bind_learner(self, learner: Any) -> None:
        """Called by RBCIL.observe: the learner whose performed gesture is shown (kept if already given)."""
        if self.learner is None:
            self.learner = learner

    YES = {"y", "yes", "+", "+1", "1"}
    NO = {"n", "no", "-", "-1"}

    def __call__(self, concept_id: int) -> int:
        summary = f"concept {concept_id}"
        if self.learner is not None:
            regen = self.learner.regenerate(concept_id)
            summary += f" ({regen.kind}: {summarize_gesture(regen.trajectory)})"
            if self.show is not None:
                self.show(concept_id, regen)
        for _ in range(self.max_attempts):
            answer = str(self.input(f"The robot performs {summary}. Same concept as your demonstration? [y/n] "))
            a = answer.strip().lower()
            if a in self.YES:
                return 1
            if a in self.NO:
                return -1
        raise TeacherError(f"InteractiveTeacher: no yes/no answer after {self.max_attempts} attempts")
