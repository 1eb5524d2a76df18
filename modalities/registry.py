"""Modality registry: a name, a feature dimension, a feature extractor and default learner settings.

A *modality* turns a raw signal (video frames, stylus points, a WAV file, joint angles, a face image, a
touch signal) into the perception sequence ``[T, D]`` that the HMM exemplars and prototypes learn
(Sections V-A, V-B and VI of the paper).  Adding a modality takes a few lines::

    import modalities
    modalities.register(modalities.Modality(
        name="pen_speed", n_features=1,
        extractor=lambda raw: np.linalg.norm(np.diff(raw, axis=0), axis=1, keepdims=True)))
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from typing import Any, Callable, Literal

import numpy as np
import torch

__all__ = [
    "LearnerDefaults",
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


@dataclass(frozen=True)
class LearnerDefaults:
    """Default concept-learner settings of a modality (paper Sec. V-A, V-B, VI).

    ``n_states``: HMM states (10 for visual/motor/kinesthetic, 5 for auditory);
    ``k_cutoff``: K_cutoff of the clustering threshold D_cutoff (eq. 20; 0.5, auditory 0.9);
    ``num_th``: Num_th, minimum cluster size for a new perceptual prototype (3);
    ``covariance_type`` / ``topology`` / ``max_jump``: HMM structure (the paper does not state them; these are
    our choices: left-right models, full covariances for the low-dimensional trajectories, diagonal for MFCCs).
    """

    n_states: int = 10
    covariance_type: Literal["diag", "full"] = "full"
    k_cutoff: float = 0.5
    topology: Literal["left-right", "ergodic"] = "left-right"
    max_jump: int = 1
    num_th: int = 3

    def __post_init__(self) -> None:
        if int(self.n_states) != self.n_states or self.n_states < 1:
            raise ModalityError(f"n_states must be a positive integer, got {self.n_states!r}")
        if self.covariance_type not in ("diag", "full"):
            raise ModalityError(f"covariance_type must be 'diag' or 'full', got {self.covariance_type!r}")
        if self.topology not in ("left-right", "ergodic"):
            raise ModalityError(f"topology must be 'left-right' or 'ergodic', got {self.topology!r}")
        if not (np.isfinite(self.k_cutoff) and self.k_cutoff > 0):
            raise ModalityError(f"k_cutoff must be a positive finite number, got {self.k_cutoff!r}")
        if self.max_jump < 1 or self.num_th < 1:
            raise ModalityError("max_jump and num_th must be >= 1")

    def hmm_kwargs(self) -> dict[str, Any]:
        """Keyword arguments for ``cimodel.hmm.GaussianHMM`` (``n_features`` comes from the modality)."""
        return dict(n_states=self.n_states, covariance_type=self.covariance_type, topology=self.topology,
                    max_jump=self.max_jump)


_NAME_RE = re.compile(r"^[A-Za-z_][A-Za-z0-9_\-]*$")


@dataclass(frozen=True)
class Modality:
    """One perception channel: ``extract(raw) -> Tensor [T, n_features]`` plus learner defaults.

    ``kind`` is ``"perception"`` for sequences that HMMs learn (visual, motor, auditory) and ``"effect"`` for
    the EBCIL effect channels (emotion, tactile) whose output feeds an effect recogniser.
    ``extract`` checks the extractor's output (a finite, non-empty ``[T, n_features]`` array) so a wrongly
    written extractor fails loudly, and returns it as a tensor of ``dtype`` (float64 by default).
    """

    name: str
    n_features: int
    extractor: Callable[..., Any] = field(repr=False)
    defaults: LearnerDefaults = field(default_factory=LearnerDefaults)
    kind: Literal["perception", "effect"] = "perception"
    description: str = ""

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not _NAME_RE.match(self.name):
            raise ModalityError(f"modality name must be an identifier-like non-empty string, got {self.name!r}")
        if isinstance(self.n_features, bool) or int(self.n_features) != self.n_features or self.n_features < 1:
            raise ModalityError(f"n_features must be a positive integer, got {self.n_features!r}")
        if not callable(self.extractor):
            raise ModalityError(f"extractor of modality {self.name!r} is not callable")
        if not isinstance(self.defaults, LearnerDefaults):
            raise ModalityError(f"defaults of modality {self.name!r} must be a LearnerDefaults")
        if self.kind not in ("perception", "effect"):
            raise ModalityError(f"kind must be 'perception' or 'effect', got {self.kind!r}")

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


def names(kind: str | None = None) -> list[str]:
    """Registered modality names in registration order, optionally only those of ``kind``."""
    return [n for n, m in _REGISTRY.items() if kind is None or m.kind == kind]
