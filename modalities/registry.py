"""Modality registry: a name, a feature dimension, a feature extractor and default learner settings.

A *modality* turns a raw signal (video frames, stylus points, a WAV file, joint angles, a face image, a
touch signal) into the perception sequence ``[T, D]`` that the HMM exemplars and prototypes learn
(Sections V-A, V-B and VI of the paper).  Its learner defaults are overrides of the one settings object
:class:`cimodel.config.LearnerConfig`, so a modality's learner is one call away::

    learner = modalities.get("auditory").learner()              # RBCIL with 5 states, K_cutoff 0.9 (Sec. V-B)
    learner = modalities.get("motor").learner(EBCIL, seed=3)    # any learner class, any override

Adding a modality takes a few lines::

    import modalities
    modalities.register(modalities.Modality(
        name="pen_speed", n_features=1,
        extractor=lambda raw: np.linalg.norm(np.diff(raw, axis=0), axis=1, keepdims=True),
        defaults={"n_states": 6}, signal="trajectory"))

A registered modality then works wherever a built-in one does: ``features_for(demos, "pen_speed")`` reads each
demonstration's ``signal`` (here its hand trajectory), the experiments and ``cimodel run ... --modality
pen_speed`` (with ``--plugin FILE.py`` registering it) learn it, and fusion combines it with the others.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any, Callable, Literal, Mapping

import numpy as np
import torch

from cimodel.config import LearnerConfig
from cimodel.learners import RBCIL, ConceptLearner

__all__ = [
    "Modality",
    "ModalityError",
    "UnknownModalityError",
    "register",
    "unregister",
    "get",
    "names",
]


class ModalityError(ValueError):
    """Raised for registry misuse (duplicate name, bad modality definition)."""


class UnknownModalityError(ModalityError, KeyError):
    """Raised by :func:`get` for a name that is not registered; the message lists the known names."""

    def __str__(self) -> str:  # KeyError would otherwise repr-quote the message
        return str(self.args[0]) if self.args else ""


_NAME_RE = re.compile(r"^[A-Za-z_][A-Za-z0-9_\-]*$")
_KINDS = ("perception", "effect")


@dataclass(frozen=True)
class Modality:
    """One perception channel: ``extract(raw) -> Tensor [T, n_features]`` plus learner defaults.

    Args:
        name: identifier-like name.
        n_features: the dimension D of the sequences ``extract`` returns.
        extractor: raw signal -> ``[T, n_features]`` array or tensor.
        defaults: the modality's learner settings as overrides of :class:`cimodel.config.LearnerConfig`
            (e.g. ``{"n_states": 5, "k_cutoff": 0.9, "min_covar": 1e-2}``); checked on construction.
        kind: ``"perception"`` for sequences that HMMs learn (visual, motor, auditory) and ``"effect"`` for
            the EBCIL effect channels (emotion, tactile) whose output feeds an effect recogniser.
        description: one line for listings.
        signal: which raw signal of a :class:`~cimodel.experiments.data.Demonstration` the extractor reads when
            the demonstration has no ``signals[name]`` of its own: ``"trajectory"`` (the hand path; irregular
            timestamps are appended as a third column), ``"motor"`` (joint angles), ``"audio"`` (the waveform,
            else the WAV path) or another attribute name; None: only ``signals[name]``.

    ``extract`` checks the extractor's output (a finite, non-empty ``[T, n_features]`` array) so a wrongly
    written extractor fails loudly, and returns it as a tensor of ``dtype`` (float64 by default).
    """

    name: str
    n_features: int
    extractor: Callable[..., Any] = field(repr=False)
    defaults: Mapping[str, Any] = field(default_factory=dict)
    kind: Literal["perception", "effect"] = "perception"
    description: str = ""
    signal: str | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not _NAME_RE.match(self.name):
            raise ModalityError(f"modality name must be an identifier-like non-empty string, got {self.name!r}")
        if isinstance(self.n_features, bool) or int(self.n_features) != self.n_features or self.n_features < 1:
            raise ModalityError(f"n_features must be a positive integer, got {self.n_features!r}")
        if not callable(self.extractor):
            raise ModalityError(f"extractor of modality {self.name!r} is not callable")
        if not isinstance(self.defaults, Mapping):
            raise ModalityError(f"defaults of modality {self.name!r} must be a mapping of LearnerConfig "
                                f"settings, got {type(self.defaults).__name__}")
        if "n_features" in self.defaults:
            raise ModalityError(f"defaults of modality {self.name!r} may not set n_features (it is the "
                                "modality's own)")
        object.__setattr__(self, "defaults", MappingProxyType(dict(self.defaults)))
        try:
            self.config()
        except (TypeError, ValueError) as exc:
            raise ModalityError(f"defaults of modality {self.name!r}: {exc}") from None
        _check_kind(self.kind)
        if self.signal is not None and (not isinstance(self.signal, str) or not self.signal.isidentifier()):
            raise ModalityError(f"signal of modality {self.name!r} must be a Demonstration attribute name such as "
                                f"'trajectory', 'motor' or 'audio' (or None), got {self.signal!r}")

    def config(self, **overrides: Any) -> LearnerConfig:
        """The modality's learner settings: :class:`LearnerConfig` defaults, the modality's, then ``overrides``."""
        return LearnerConfig.build(self.n_features, **{**self.defaults, **overrides})

    def learner(self, algorithm: type[ConceptLearner] = RBCIL, /, **overrides: Any) -> ConceptLearner:
        """A fresh learner with the modality's settings.

        Args:
            algorithm: the learner class (``RBCIL`` by default, or ``EBCIL``).
            **overrides: settings over the modality's (e.g. ``seed=3``) and other constructor arguments
                (``motor_inverse``, EBCIL's ``effect_recognizer``).

        Raises:
            ModalityError: ``algorithm`` is not a :class:`~cimodel.learners.ConceptLearner` class.
        """
        if not (isinstance(algorithm, type) and issubclass(algorithm, ConceptLearner)):
            raise ModalityError(f"learner() of modality {self.name!r}: algorithm must be a ConceptLearner class "
                                f"such as RBCIL or EBCIL, got {algorithm!r}")
        fields = set(LearnerConfig.field_names())
        settings = {k: v for k, v in overrides.items() if k in fields}
        extras = {k: v for k, v in overrides.items() if k not in fields}
        return algorithm(self.config(**settings), **extras)

    def extract(self, raw: Any, *, dtype: torch.dtype = torch.float64, **kwargs: Any) -> torch.Tensor:
        """Raw signal -> perception sequence ``[T, n_features]`` (extra keyword arguments go to the extractor)."""
        out = self.extractor(raw, **kwargs)
        if isinstance(out, torch.Tensor):
            out = out.detach().to(dtype=dtype, device="cpu")
        else:
            out = torch.as_tensor(np.asarray(out, dtype=np.float64), dtype=dtype)
        if out.ndim != 2 or out.shape[1] != self.n_features:
            raise ValueError(f"modality {self.name!r}: extractor returned shape {tuple(out.shape)}, "
                             f"expected [T, {self.n_features}]")
        if out.shape[0] == 0:
            raise ValueError(f"modality {self.name!r}: extractor returned an empty sequence")
        if not torch.isfinite(out).all():
            raise ValueError(f"modality {self.name!r}: extractor returned NaN or Inf values")
        return out


_REGISTRY: dict[str, Modality] = {}


def register(modality: Modality, *, overwrite: bool = False) -> Modality:
    """Add ``modality`` to the registry under ``modality.name``; a taken name needs ``overwrite=True``."""
    if not isinstance(modality, Modality):
        raise ModalityError(f"register() expects a Modality, got {type(modality).__name__}")
    if modality.name in _REGISTRY and not overwrite:
        raise ModalityError(f"modality {modality.name!r} is already registered; "
                            f"pass overwrite=True to replace it")
    _REGISTRY[modality.name] = modality
    return modality


def unregister(name: str) -> Modality:
    """Remove and return the modality called ``name``."""
    modality = get(name)
    del _REGISTRY[name]
    return modality


def get(name: str) -> Modality:
    """The registered modality called ``name``; an unknown name raises and lists the known ones."""
    try:
        return _REGISTRY[name]
    except (KeyError, TypeError):
        known = ", ".join(repr(n) for n in names()) or "none"
        raise UnknownModalityError(f"unknown modality {name!r}; registered modalities: {known}") from None


def _check_kind(kind: Any) -> None:
    if not isinstance(kind, str) or kind not in _KINDS:
        raise ModalityError(f"kind must be 'perception' or 'effect', got {kind!r}")


def names(kind: str | None = None) -> list[str]:
    """Registered modality names in registration order, optionally only those of ``kind`` (``"perception"`` or
    ``"effect"``)."""
    if kind is not None:
        _check_kind(kind)
    return [n for n, m in _REGISTRY.items() if kind is None or m.kind == kind]
