"""Effect recognisers for EBCIL (paper Sec. IV-C, VI): an observed effect -> a concept-effect label.

An effect recogniser is any callable ``effect -> label | None``.  :class:`FacialOrTouchEffect` combines the
Eigenfaces expression classifier and the touch recogniser of Table IV: the third agent's face gives "angry",
"unhappy" or "happy"; a caress on the head sensor gives "caress".  ``None`` means no recognised effect
(a neutral face, a tap or noise on the sensor).
"""

from __future__ import annotations

from typing import Any, Callable, Iterable, Mapping

from .emotion import EigenfacesClassifier
from .tactile import TouchEffectRecognizer

__all__ = ["EffectRecognizer", "FacialOrTouchEffect"]

EffectRecognizer = Callable[[Any], "str | None"]


class FacialOrTouchEffect:
    """Map ``dict(face=image)`` or ``dict(touch=signal)`` to a concept-effect label (or None)."""

    def __init__(self, classifier: EigenfacesClassifier, touch: TouchEffectRecognizer | None = None, *,
                 no_effect_labels: Iterable[str] = ("neutral",)):
        if not callable(getattr(classifier, "predict", None)):
            raise ValueError("classifier must have a predict(image) method (e.g. a fitted EigenfacesClassifier)")
        self.classifier = classifier
        self.touch = TouchEffectRecognizer() if touch is None else touch
        self.no_effect_labels = frozenset(no_effect_labels)

    def __call__(self, effect: Mapping[str, Any]) -> str | None:
        if not isinstance(effect, Mapping):
            raise ValueError(f"effect must be a dict with key 'face' or 'touch', got {type(effect).__name__}")
        keys = set(effect) & {"face", "touch"}
        extra = set(effect) - {"face", "touch"}
        if extra or len(keys) != 1:
            raise ValueError(f"effect must have exactly one of the keys 'face', 'touch'; got {sorted(effect)}")
        if "face" in keys:
            label = self.classifier.predict(effect["face"])
            return None if label in self.no_effect_labels else label
        return self.touch.recognize(effect["touch"])
