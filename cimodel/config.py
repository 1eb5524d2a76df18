"""The one settings object of the concept learners: :class:`LearnerConfig`.

Every learner (:class:`~cimodel.learners.RBCIL`, :class:`~cimodel.learners.EBCIL`), every batch baseline
(:mod:`cimodel.baselines`) and every experiment takes a ``LearnerConfig``. A modality's defaults
(``modalities.get(name).defaults``) are overrides of it, so ``modalities.get("auditory").config()`` is the
auditory modality's setting (the paper's Sec. V-B 5 states and K_cutoff 0.9, with our choices for speech; the
paper's reading: ``modalities.paper_modality("auditory")``) and ``modalities.get("auditory").learner()`` a
learner built with it.

The defaults are the paper's Sec. V-A values where it states them (10 states, K_cutoff 0.5, Num_th 3) and our
choices where it does not (left-right topology with jumps of one state, diagonal covariances floored at
``min_covar = 1e-3``, 20 Baum-Welch iterations). Options for the points the paper leaves open are documented in
:mod:`cimodel.learners.base`; the first value of each is the paper's literal reading.
"""
from __future__ import annotations

import ast
import dataclasses
import math
import numbers
from dataclasses import dataclass
from typing import Any, Literal, Sequence

import numpy as np
import torch

from cimodel.hmm.params import min_length
from cimodel.hmm.records import MAX_FEATURES, MAX_ITER, MAX_STATES

__all__ = ["LearnerConfig", "parse_settings", "DTYPES", "MAX_DISTANCE_SAMPLES", "MAX_DISTANCE_LENGTH", "PAPER_READING", "RecallMode",
           "RECALL_MODES", "check_recall_mode"]

DTYPES: dict[str, torch.dtype] = {"float64": torch.float64, "float32": torch.float32}
"""The parameter dtypes a learner may use, by name."""

RecallMode = Literal["prototypes", "perceptual", "prototypes+exemplars"]
RECALL_MODES: tuple[str, ...] = ("prototypes", "perceptual", "prototypes+exemplars")
"""The model sets recognition (Sec. IV-D, eqs. 2-3) can score, :attr:`LearnerConfig.recall`: all LTM prototypes
(the paper), the perceptual prototypes only, or the LTM prototypes and the WM exemplars (Sec. V-A3, Fig. 8a).
Defined here, not in :mod:`cimodel.recall`, because that module imports :mod:`cimodel.memory`, which imports this
one; :mod:`cimodel.recall` re-exports both names."""


def check_recall_mode(mode: Any) -> RecallMode:
    """``mode`` if it is one of :data:`RECALL_MODES`.

    Raises:
        ValueError: naming the unknown mode and the known ones.
    """
    if not isinstance(mode, str) or mode not in RECALL_MODES:
        raise ValueError(f"unknown recognition mode {mode!r}; expected one of {RECALL_MODES}")
    return mode  # type: ignore[return-value]

_CHOICES: dict[str, tuple[Any, ...]] = {
    "covariance_type": ("diag", "full"), "topology": ("left-right", "ergodic"),
    "update_mode": ("overweight", "retrain"), "ll_min_mode": ("raw", "per_frame"),
    "conceptual_update": ("new_exemplars", "all"), "untried_order": ("creation", "exemplars"),
    "distance_source": ("generated", "training"), "dtype": tuple(DTYPES),
    "absorb_test": ("ll_min", "competitive"), "conceptual_fit": ("absorb", "refit"), "recall": RECALL_MODES,
    "split_test": ("none", "bic"), "consolidation": ("none", "end"),
}
PAPER_READING: dict[str, Any] = {
    "covariance_prior": 0.0, "ll_min_mode": "raw", "ll_min_quantile": 0.0, "absorb_test": "ll_min",
    "conceptual_fit": "absorb", "reabsorb": False, "reservoir": None, "recall": "prototypes",
    "num_th": 3, "min_cluster_exemplars": 3, "tol": 1e-4, "n_distance_samples": 5, "exemplar_n_iter": None,
    "strict": False,
}
"""The paper's literal reading of every point where the defaults (LearnerConfig's or a modality's: the auditory
and visual modalities' ``num_th=2``, ``min_cluster_exemplars=2`` and exemplar caps, the auditory ``tol=1e-2`` and
``n_distance_samples=2``, the visual ``strict=True``) are our measured choice (benchmarks/README.md, "Real
recordings"): ``LearnerConfig.paper(n_features)`` or ``config.replace(**PAPER_READING)``. The paper gives no EM
stopping rule, no number of eq. 18 samples and no end state; ``tol``, ``n_distance_samples`` and ``strict`` are
LearnerConfig's own 1e-4, 5 and False, kept here so that the paper's reading is the one measured before the
modalities' changes."""
_POSITIVE_INTS = ("n_features", "n_states", "n_distance_samples", "n_iter", "min_cluster_exemplars", "max_jump",
                  "split_min")
MAX_DISTANCE_SAMPLES = 1_000
"""Most sequences sampled per model for eq. 18 (a tampered file must not make a clustering allocate gigabytes)."""
MAX_DISTANCE_LENGTH = 100_000
"""Longest sampled sequence for eq. 18 (frames)."""
_UPPER_BOUNDS = {"n_states": MAX_STATES, "n_features": MAX_FEATURES, "n_iter": MAX_ITER, "exemplar_n_iter": MAX_ITER,
                 "n_distance_samples": MAX_DISTANCE_SAMPLES, "distance_length": MAX_DISTANCE_LENGTH}


def _is_int(v: Any) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _is_real(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _plain(v: Any) -> Any:
    """``v`` with numpy (and other) scalars of the built-in kinds as plain ``bool`` / ``int`` / ``float`` /
    ``str``; anything else unchanged (for :meth:`LearnerConfig.check` to judge)."""
    if type(v) in (bool, int, float, str) or v is None:
        return v
    if isinstance(v, np.bool_):  # not a numbers.Integral
        return bool(v)
    if isinstance(v, numbers.Integral) and not isinstance(v, bool):
        return int(v)
    if isinstance(v, numbers.Real) and not isinstance(v, bool):
        return float(v)
    if isinstance(v, str):
        return str.__str__(v)
    return v


@dataclass(frozen=True)
class LearnerConfig:
    """All settings of a concept learner (Sec. IV-V); checked on construction.

    Args:
        n_features: frame dimension D of the perception sequences.
        n_states: HMM states (Sec. V-A: 10; auditory, Sec. V-B: 5).
        k_cutoff: K_cutoff of the clustering threshold D_cutoff (eq. 20; 0.5, auditory 0.9).
        num_th: Num_th, Try_Clustering runs when a concept has more than this many exemplars (3; auditory, visual 2).
        min_cluster_exemplars: exemplars a cluster needs to become a new perceptual prototype (3; auditory, visual 2).
        covariance_type: ``"diag"`` or ``"full"`` HMM covariances (not in the paper).
        topology: ``"left-right"`` (Bakis) or ``"ergodic"`` HMMs (not in the paper).
        max_jump: largest forward jump of a left-right HMM.
        strict: a left-right HMM must end in its last state (``GaussianHMM(strict=True)``, HTK's exit state), so
            that a short gesture cannot score as the first half of a longer one; demonstrations then need
            :attr:`min_length` frames. The paper does not say (False, its reading; the visual modality: True,
            README "Choices").
        min_covar: covariance floor of every HMM, in the modality's own units.
        n_iter: Baum-Welch iterations of every fit (at most).
        exemplar_n_iter: at most this many Baum-Welch iterations for the fit of a WM exemplar (New_W, one
            demonstration; a new concept's first conceptual prototype is that model, Alg. 1 lines 22-23); None:
            ``n_iter`` (the paper). Perceptual prototypes, conceptual refits and the batch baselines keep ``n_iter``.
        tol: a fit stops early when an iteration raises the total log-likelihood by less than ``tol``
            (hmmlearn's rule). 1e-4 here (the auditory modality: 1e-2); ``GaussianHMM`` alone defaults to
            hmmlearn's 1e-2.
        conceptual_prototypes: keep one conceptual prototype per concept (``False``: the paper's comparison
            variant).
        update_mode: ``"overweight"`` (absorb into stored sufficient statistics) or ``"retrain"``.
        ll_min_mode: ``"raw"`` or ``"per_frame"`` log-likelihoods against ll_min (Alg. 1 line 7).
        conceptual_update: ``"new_exemplars"`` (line 11 only) or ``"all"``.
        untried_order: ``"creation"`` or ``"exemplars"`` (only with ``conceptual_prototypes=False``).
        distance_source: ``"generated"`` (eq. 18 on sampled sequences) or ``"training"``.
        n_distance_samples: sequences sampled per model for eq. 18.
        distance_length: length of those sequences (None: the mean training length).
        covariance_prior: pseudo-frames per state of a shrinkage prior on every HMM covariance, toward the
            stream's frame-to-frame noise (:mod:`cimodel.learners.estimation`); 0 is plain maximum likelihood
            (the paper).
        ll_min_quantile: ll_min is this quantile of the log-likelihoods of the prototype's sequences; 0 is
            their minimum (the paper).
        absorb_test: ``"ll_min"`` (line 7 as written) or ``"competitive"`` (also: the candidate perceptual
            prototype must explain x better than its concept's conceptual prototype).
        conceptual_fit: ``"absorb"`` (the conceptual prototype is updated like the others, the paper) or
            ``"refit"`` (Baum-Welch on its stored sequences whenever the number of demonstrations it encodes
            has grown by ``refit_growth`` since the last refit; over-weighting updates in between).
        refit_growth: the growth factor of that schedule (>= 1; 1 refits at every update).
        reabsorb: at every Try_Clustering, test the concept's WM exemplars again against its perceptual
            prototypes (lines 7-8 with the same test) before clustering what is left.
        reservoir: at most this many sequences kept per prototype for ll_min, refits and merges, a uniform
            reservoir sample of what it encodes (None: keep them all, the paper).
        split_test: ``"none"`` (the paper: a prototype is never revisited) or ``"bic"``: a perceptual prototype is
            tested at ``split_min`` demonstrations and each x1.5 after, one HMM against two by BIC, and replaced by
            the two halves when they win; two prototypes of a concept merge when one HMM wins
            (:mod:`cimodel.learners.splitting`).
        split_min: the size at which a prototype is first tested (with ``split_test="bic"``: at least
            2 * ``min_cluster_exemplars``, so that each half can keep that many).
        consolidation: ``"none"`` (the paper) or ``"end"``: when a training stream ends, the fold runners
            (:func:`cimodel.experiments.protocol.learn_stream`, the Lightning module's ``on_train_end``) call
            ``learner.consolidate()``, which re-clusters each concept's perceptual prototypes at once into the
            mixture of HMMs that BIC prefers (:mod:`cimodel.learners.consolidation`).
        consolidation_penalty: the scale of that BIC's Schwarz penalty (> 0). 2 measured best on the $1 gestures,
            where 1.5 splits a concept by writer and 3 merges its variants; the auditory modality uses 1.5.
        recall: the models recognition scores (Sec. IV-D, eqs. 2-3; :data:`RECALL_MODES`) when ``recognize`` /
            ``recognize_batch`` and the experiments get no explicit ``using``: ``"prototypes"`` (all LTM
            prototypes, the paper), ``"perceptual"`` (perceptual prototypes only) or ``"prototypes+exemplars"``
            (LTM prototypes and WM exemplars, the default: closer to batch HMMs on real speech, at twice the HMMs
            scored per test sequence; README "Choices").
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
    strict: bool = False
    min_covar: float = 1e-3
    n_iter: int = 20
    exemplar_n_iter: int | None = None
    tol: float = 1e-4
    conceptual_prototypes: bool = True
    update_mode: Literal["overweight", "retrain"] = "overweight"
    ll_min_mode: Literal["raw", "per_frame"] = "per_frame"
    conceptual_update: Literal["new_exemplars", "all"] = "new_exemplars"
    untried_order: Literal["creation", "exemplars"] = "creation"
    distance_source: Literal["generated", "training"] = "generated"
    n_distance_samples: int = 5
    distance_length: int | None = None
    covariance_prior: float = 10.0
    ll_min_quantile: float = 0.1
    absorb_test: Literal["ll_min", "competitive"] = "competitive"
    conceptual_fit: Literal["absorb", "refit"] = "refit"
    refit_growth: float = 1.25
    reabsorb: bool = True
    reservoir: int | None = 30
    recall: RecallMode = "prototypes+exemplars"
    split_test: Literal["none", "bic"] = "none"
    split_min: int = 6
    consolidation: Literal["none", "end"] = "none"
    consolidation_penalty: float = 2.0
    seed: int = 0
    dtype: str = "float64"

    def __post_init__(self) -> None:
        if isinstance(self.dtype, torch.dtype):
            object.__setattr__(self, "dtype", str(self.dtype).replace("torch.", ""))
        cp = self.conceptual_prototypes
        if not isinstance(cp, bool) and isinstance(cp, numbers.Integral):
            object.__setattr__(self, "conceptual_prototypes", bool(cp))  # 0/1
        for f in dataclasses.fields(self):  # numpy scalars as plain values: a learner file holds only those
            object.__setattr__(self, f.name, _plain(getattr(self, f.name)))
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

    @classmethod
    def paper(cls, base: "LearnerConfig | int | None" = None, **overrides: Any) -> "LearnerConfig":
        """:meth:`build` with :data:`PAPER_READING` under ``overrides``: Algorithm 1 read literally."""
        return cls.build(base, **{**PAPER_READING, **overrides})

    def replace(self, **overrides: Any) -> "LearnerConfig":
        """A copy with ``overrides`` (checked like a new config)."""
        self._check_names(overrides)
        return dataclasses.replace(self, **overrides)

    def check(self) -> None:
        """Raise ``ValueError`` naming the first setting that is out of range.

        Sizes have upper bounds (``n_states``, ``n_features``, ``n_iter``: those of HMM files,
        :mod:`cimodel.hmm.records`; :data:`MAX_DISTANCE_SAMPLES`, :data:`MAX_DISTANCE_LENGTH`), so a tampered
        learner file is refused on load instead of allocating gigabytes at its first step."""
        for name, allowed in _CHOICES.items():
            if not isinstance(getattr(self, name), str) or getattr(self, name) not in allowed:
                raise ValueError(f"{name}={getattr(self, name)!r}; expected one of {allowed}")
        for name in _POSITIVE_INTS:
            v = getattr(self, name)
            if not _is_int(v) or v < 1:
                raise ValueError(f"{name} must be a positive int, got {v!r}")
        if not _is_int(self.num_th) or self.num_th < 0:
            raise ValueError(f"num_th must be an int >= 0, got {self.num_th!r}")
        if self.exemplar_n_iter is not None and (not _is_int(self.exemplar_n_iter) or self.exemplar_n_iter < 1):
            raise ValueError(f"exemplar_n_iter must be None or a positive int, got {self.exemplar_n_iter!r}")
        if self.distance_length is not None and (not _is_int(self.distance_length) or self.distance_length < 2):
            raise ValueError(f"distance_length must be None or an int >= 2, got {self.distance_length!r}")
        for name, most in _UPPER_BOUNDS.items():  # the HMM files' bounds (cimodel.hmm.records), one definition
            if getattr(self, name) is not None and getattr(self, name) > most:
                raise ValueError(f"{name}={getattr(self, name)!r} is above the maximum {most}")
        if isinstance(self.k_cutoff, bool) or not isinstance(self.k_cutoff, (int, float)) \
                or not math.isfinite(self.k_cutoff):
            raise ValueError(f"k_cutoff must be a finite number, got {self.k_cutoff!r}")
        if isinstance(self.min_covar, bool) or not isinstance(self.min_covar, (int, float)) \
                or not (math.isfinite(self.min_covar) and self.min_covar > 0):
            raise ValueError(f"min_covar must be a positive finite number, got {self.min_covar!r}")
        if isinstance(self.tol, bool) or not isinstance(self.tol, (int, float)) \
                or not (math.isfinite(self.tol) and self.tol >= 0):
            raise ValueError(f"tol must be a finite number >= 0, got {self.tol!r}")
        for name in ("conceptual_prototypes", "reabsorb", "strict"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"{name} must be a bool, got {getattr(self, name)!r}")
        if self.strict and self.topology != "left-right":
            raise ValueError(f"strict=True (end in the last state) needs topology='left-right', got {self.topology!r}")
        if not _is_real(self.covariance_prior) or not self.covariance_prior >= 0:
            raise ValueError(f"covariance_prior must be a finite number >= 0 (pseudo-frames), "
                             f"got {self.covariance_prior!r}")
        if not _is_real(self.ll_min_quantile) or not 0 <= self.ll_min_quantile < 1:
            raise ValueError(f"ll_min_quantile must be a number in [0, 1), got {self.ll_min_quantile!r}")
        if not _is_real(self.refit_growth) or not self.refit_growth >= 1:
            raise ValueError(f"refit_growth must be a finite number >= 1, got {self.refit_growth!r}")
        if self.reservoir is not None and (not _is_int(self.reservoir) or self.reservoir < 2):
            raise ValueError(f"reservoir must be None or an int >= 2, got {self.reservoir!r}")
        if self.split_test != "none" and self.split_min < 2 * self.min_cluster_exemplars:
            raise ValueError(f"split_min must be >= 2 * min_cluster_exemplars = {2 * self.min_cluster_exemplars} "
                             f"(each half of a split keeps min_cluster_exemplars), got {self.split_min!r}")
        if not _is_real(self.consolidation_penalty) or not self.consolidation_penalty > 0:
            raise ValueError(f"consolidation_penalty must be a finite number > 0, got {self.consolidation_penalty!r}")
        if not _is_int(self.seed):
            raise ValueError(f"seed must be an int, got {self.seed!r}")

    @property
    def torch_dtype(self) -> torch.dtype:
        """:attr:`dtype` as a ``torch.dtype``."""
        return DTYPES[self.dtype]

    def max_abs_value(self, n_frames: int) -> float:
        """The largest magnitude a sequence of ``n_frames`` frames may hold: its squares, summed over all frames
        and features, must stay representable in :attr:`dtype` (the Gaussian densities need them)."""
        return math.sqrt(torch.finfo(self.torch_dtype).max / (max(1, n_frames) * self.n_features))

    def magnitude_problem(self, seq: torch.Tensor) -> str | None:
        """What is wrong with the values of a ``[T, D]`` sequence (one pass): NaN/Inf, or magnitudes above
        :meth:`max_abs_value`; None when they can be learnt."""
        largest, limit = float(seq.abs().amax()), self.max_abs_value(int(seq.shape[0]))
        if largest <= limit:
            return None
        if not math.isfinite(largest):
            return "contains NaN/Inf"
        return (f"has values up to {largest:.3g}, too large to be learnt in {self.dtype} (the limit for "
                f"{seq.shape[0]} frames is {limit:.3g})")

    def hmm_kwargs(self) -> dict[str, Any]:
        """Keyword arguments of :class:`cimodel.hmm.GaussianHMM` for this config (all but ``seed``)."""
        return dict(n_states=self.n_states, n_features=self.n_features, covariance_type=self.covariance_type,
                    topology=self.topology, max_jump=self.max_jump, strict=self.strict,
                    min_covar=self.min_covar, n_iter=self.n_iter, tol=self.tol, dtype=self.torch_dtype)

    @property
    def min_length(self) -> int:
        """Fewest frames a demonstration needs: 2, or what a :attr:`strict` left-right HMM needs to reach its
        last state (``ceil((n_states - 1) / max_jump) + 1``)."""
        return max(2, min_length(self.n_states, self.max_jump, self.strict))

    def to_dict(self) -> dict[str, Any]:
        """Plain values of every setting (what a learner file stores)."""
        return dataclasses.asdict(self)


def parse_settings(items: Sequence[str]) -> dict[str, Any]:
    """``NAME=VALUE`` strings (``--set`` on the command line, ``--option`` of the benchmarks) as
    :class:`LearnerConfig` overrides: each value read as a Python literal (``0.7``, ``True``, ``None``), else kept as
    text (``consolidation=end``). The values are checked where the overrides meet a modality's defaults
    (``modalities.get(name).config(**overrides)``).

    Raises:
        ValueError: an item that is not ``NAME=VALUE``, a name that is no setting (or ``n_features``, which the
            modality's features fix), or a name given twice.
    """
    out: dict[str, Any] = {}
    for item in items:
        name, sep, text = item.partition("=")
        name = name.strip()
        if not sep or not name:
            raise ValueError(f"learner setting {item!r} is not NAME=VALUE (e.g. consolidation=end)")
        if name == "n_features":
            raise ValueError("n_features cannot be set: each modality's features fix it")
        if name not in LearnerConfig.field_names():
            raise ValueError(f"unknown learner setting {name!r}; LearnerConfig has "
                             f"{[n for n in LearnerConfig.field_names() if n != 'n_features']}")
        if name in out:
            raise ValueError(f"learner setting {name!r} given twice")
        try:
            out[name] = ast.literal_eval(text.strip())
        except (ValueError, SyntaxError):
            out[name] = text.strip()
    return out
