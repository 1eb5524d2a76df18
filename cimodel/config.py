"""The one settings object of the concept learners: :class:`LearnerConfig`.

Every learner (:class:`~cimodel.learners.RBCIL`, :class:`~cimodel.learners.EBCIL`), every batch baseline
(:mod:`cimodel.baselines`) and every experiment takes a ``LearnerConfig``. A modality's defaults
(``modalities.get(name).defaults``) are overrides of it, so ``modalities.get("auditory").config()`` is the
paper's auditory setting (Sec. V-B: 5 states, K_cutoff 0.9) and ``modalities.get("auditory").learner()`` a
learner built with it.

The defaults are the paper's Sec. V-A values where it states them (10 states, K_cutoff 0.5, Num_th 3) and our
choices where it does not (left-right topology with jumps of one state, diagonal covariances floored at
``min_covar = 1e-3``, 20 Baum-Welch iterations). Options for the points the paper leaves open are documented in
:mod:`cimodel.learners.base`; the first value of each is the paper's literal reading.
"""
from __future__ import annotations

import dataclasses
import math
import numbers
from dataclasses import dataclass
from typing import Any, Literal

import torch

__all__ = ["LearnerConfig", "DTYPES"]

DTYPES: dict[str, torch.dtype] = {"float64": torch.float64, "float32": torch.float32}
"""The parameter dtypes a learner may use, by name."""

_CHOICES: dict[str, tuple[Any, ...]] = {
    "covariance_type": ("diag", "full"), "topology": ("left-right", "ergodic"),
    "update_mode": ("overweight", "retrain"), "ll_min_mode": ("raw", "per_frame"),
    "conceptual_update": ("new_exemplars", "all"), "untried_order": ("creation", "exemplars"),
    "distance_source": ("generated", "training"), "dtype": tuple(DTYPES),
}
_POSITIVE_INTS = ("n_features", "n_states", "n_distance_samples", "n_iter", "min_cluster_exemplars", "max_jump")


def _is_int(v: Any) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


@dataclass(frozen=True)
class LearnerConfig:
    """All settings of a concept learner (Sec. IV-V); checked on construction.

    Args:
        n_features: frame dimension D of the perception sequences.
        n_states: HMM states (Sec. V-A: 10; auditory, Sec. V-B: 5).
        k_cutoff: K_cutoff of the clustering threshold D_cutoff (eq. 20; 0.5, auditory 0.9).
        num_th: Num_th, Try_Clustering runs when a concept has more than this many exemplars (3).
        min_cluster_exemplars: exemplars a cluster needs to become a new perceptual prototype (3).
        covariance_type: ``"diag"`` or ``"full"`` HMM covariances (not in the paper).
        topology: ``"left-right"`` (Bakis) or ``"ergodic"`` HMMs (not in the paper).
        max_jump: largest forward jump of a left-right HMM.
        min_covar: covariance floor of every HMM, in the modality's own units.
        n_iter: Baum-Welch iterations of every fit (at most).
        tol: a fit stops early when an iteration raises the total log-likelihood by less than ``tol``
            (hmmlearn's rule). The learners keep 1e-4, with which every result in the README was measured
            (``GaussianHMM`` alone defaults to hmmlearn's 1e-2).
        conceptual_prototypes: keep one conceptual prototype per concept (``False``: the paper's comparison
            variant).
        update_mode: ``"overweight"`` (absorb into stored sufficient statistics) or ``"retrain"``.
        ll_min_mode: ``"raw"`` or ``"per_frame"`` log-likelihoods against ll_min (Alg. 1 line 7).
        conceptual_update: ``"new_exemplars"`` (line 11 only) or ``"all"``.
        untried_order: ``"creation"`` or ``"exemplars"`` (only with ``conceptual_prototypes=False``).
        distance_source: ``"generated"`` (eq. 18 on sampled sequences) or ``"training"``.
        n_distance_samples: sequences sampled per model for eq. 18.
        distance_length: length of those sequences (None: the mean training length).
        seed: seeds every HMM initialisation and distance sample of the learner.
        dtype: ``"float64"`` or ``"float32"`` (a ``torch.dtype`` is accepted and stored by name).
    """

    n_features: int
    n_states: int = 10
    k_cutoff: float = 0.5
    num_th: int = 3
    min_cluster_exemplars: int = 3
    covariance_type: Literal["diag", "full"] = "diag"
    topology: Literal["left-right", "ergodic"] = "left-right"
    max_jump: int = 1
    min_covar: float = 1e-3
    n_iter: int = 20
    tol: float = 1e-4
    conceptual_prototypes: bool = True
    update_mode: Literal["overweight", "retrain"] = "overweight"
    ll_min_mode: Literal["raw", "per_frame"] = "raw"
    conceptual_update: Literal["new_exemplars", "all"] = "new_exemplars"
    untried_order: Literal["creation", "exemplars"] = "creation"
    distance_source: Literal["generated", "training"] = "generated"
    n_distance_samples: int = 5
    distance_length: int | None = None
    seed: int = 0
    dtype: str = "float64"

    def __post_init__(self) -> None:
        if isinstance(self.dtype, torch.dtype):
            object.__setattr__(self, "dtype", str(self.dtype).replace("torch.", ""))
        cp = self.conceptual_prototypes
        if not isinstance(cp, bool) and (isinstance(cp, numbers.Integral) or type(cp).__name__ == "bool_"):
            object.__setattr__(self, "conceptual_prototypes", bool(cp))  # 0/1, numpy bools
        if isinstance(self.seed, numbers.Integral) and not isinstance(self.seed, bool):
            object.__setattr__(self, "seed", int(self.seed))  # numpy ints (e.g. seed + fold index)
        self.check()

    @classmethod
    def field_names(cls) -> tuple[str, ...]:
        """Names of all settings."""
        return tuple(f.name for f in dataclasses.fields(cls))

    @classmethod
    def build(cls, base: "LearnerConfig | int | None" = None, **overrides: Any) -> "LearnerConfig":
        """A config from ``base`` (a config, or ``n_features`` as an int) with keyword ``overrides``.

        Raises:
            TypeError: an override names no setting, or ``n_features`` is given twice.
        """
        if isinstance(base, LearnerConfig):
            return base.replace(**overrides) if overrides else base  # frozen: safe to share
        if base is not None:
            if "n_features" in overrides:
                raise TypeError("n_features given twice (positionally and as a keyword)")
            overrides["n_features"] = base
        if "n_features" not in overrides:
            raise TypeError("a LearnerConfig needs n_features (the frame dimension D)")
        cls._check_names(overrides)
        return cls(**overrides)

    @classmethod
    def _check_names(cls, overrides: dict[str, Any]) -> None:
        unknown = sorted(set(overrides) - set(cls.field_names()))
        if unknown:
            raise TypeError(f"unknown learner setting(s) {unknown}; LearnerConfig has {list(cls.field_names())}")

    def replace(self, **overrides: Any) -> "LearnerConfig":
        """A copy with ``overrides`` (checked like a new config)."""
        self._check_names(overrides)
        return dataclasses.replace(self, **overrides)

    def check(self) -> None:
        """Raise ``ValueError`` naming the first setting that is out of range."""
        for name, allowed in _CHOICES.items():
            if getattr(self, name) not in allowed:
                raise ValueError(f"{name}={getattr(self, name)!r}; expected one of {allowed}")
        for name in _POSITIVE_INTS:
            v = getattr(self, name)
            if not _is_int(v) or v < 1:
                raise ValueError(f"{name} must be a positive int, got {v!r}")
        if not _is_int(self.num_th) or self.num_th < 0:
            raise ValueError(f"num_th must be an int >= 0, got {self.num_th!r}")
        if self.distance_length is not None and (not _is_int(self.distance_length) or self.distance_length < 2):
            raise ValueError(f"distance_length must be None or an int >= 2, got {self.distance_length!r}")
        if isinstance(self.k_cutoff, bool) or not isinstance(self.k_cutoff, (int, float)) \
                or not math.isfinite(self.k_cutoff):
            raise ValueError(f"k_cutoff must be a finite number, got {self.k_cutoff!r}")
        if isinstance(self.min_covar, bool) or not isinstance(self.min_covar, (int, float)) \
                or not (math.isfinite(self.min_covar) and self.min_covar > 0):
            raise ValueError(f"min_covar must be a positive finite number, got {self.min_covar!r}")
        if isinstance(self.tol, bool) or not isinstance(self.tol, (int, float)) \
                or not (math.isfinite(self.tol) and self.tol >= 0):
            raise ValueError(f"tol must be a finite number >= 0, got {self.tol!r}")
        if not isinstance(self.conceptual_prototypes, bool):
            raise ValueError(f"conceptual_prototypes must be a bool, got {self.conceptual_prototypes!r}")
        if not _is_int(self.seed):
            raise ValueError(f"seed must be an int, got {self.seed!r}")

    @property
    def torch_dtype(self) -> torch.dtype:
        """:attr:`dtype` as a ``torch.dtype``."""
        return DTYPES[self.dtype]

    def hmm_kwargs(self) -> dict[str, Any]:
        """Keyword arguments of :class:`cimodel.hmm.GaussianHMM` for this config (all but ``seed``)."""
        return dict(n_states=self.n_states, n_features=self.n_features, covariance_type=self.covariance_type,
                    topology=self.topology, max_jump=self.max_jump, min_covar=self.min_covar, n_iter=self.n_iter,
                    tol=self.tol, dtype=self.torch_dtype)

    def to_dict(self) -> dict[str, Any]:
        """Plain values of every setting (what a learner file stores)."""
        return dataclasses.asdict(self)
