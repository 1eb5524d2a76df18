"""Modalities: raw signals -> perception sequences ``[T, D]`` for the concept learners (paper Sec. V, VI).

Registered by default:

=========  ======  ==========  ============================================================  ======================
name       D       kind        raw input                                                     defaults (overrides)
=========  ======  ==========  ============================================================  ======================
visual     2       perception  frames / video / trajectory [T,2] / stylus [T,3] -> {dx, dy}  full, strict, Num_th 2, 1e-2
motor      4       perception  joints [T,4] / [T,5], or a visual trajectory via robot IK      full cov, floor 1e-5
auditory   20      perception  WAV path or (waveform, sample_rate) -> MFCC c0..c9 + deltas   5 states, K 0.9, Num_th 2, 1e-2
emotion    1024    effect      face image -> cropped 32x32 face (Eigenfaces input)           full cov
tactile    1       effect      head-sensor pressure [T] -> [T, 1]                            full cov
=========  ======  ==========  ============================================================  ======================

A modality's defaults are overrides of :class:`cimodel.config.LearnerConfig` (10 states, K_cutoff 0.5, Num_th 3,
left-right, diagonal covariances floored at 1e-3): ``modalities.get(name).config()`` is its settings,
``modalities.get(name).learner()`` a learner built with them. ``modalities.register(Modality(...))`` adds a new
modality; ``modalities.get(name).extract(raw)`` runs one. ``modalities.paper_modality(name)`` is a built-in modality
as the paper reads it: its features (speech: MFCC c0..c3 only, Sec. V-B) and its learner settings under
:data:`cimodel.config.PAPER_READING`.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Any

from cimodel.config import PAPER_READING

from . import auditory, effects, emotion, motor, tactile, visual
from .registry import Modality, ModalityError, UnknownModalityError, get, names, register, unregister

__all__ = [
    "Modality", "ModalityError", "UnknownModalityError", "register", "unregister", "get",
    "names", "paper_modality", "PAPER_FEATURES", "visual", "motor", "auditory", "emotion", "tactile", "effects",
]

# Learner settings of the built-in modalities, as overrides of cimodel.config.LearnerConfig. The paper states
# 10 states, K_cutoff 0.5, Num_th 3 (Sec. V-A, VI: the LearnerConfig defaults) and 5 states, K_cutoff 0.9 for
# speech (Sec. V-B). Our choices where it is silent: full covariances for the low-dimensional gestures and
# diagonal ones for the MFCCs; covariance floors in each modality's own units (dx, dy pixels; joint radians;
# MFCCs). Speech also clusters from Num_th 2 and makes a perceptual prototype from 2 exemplars (the paper: 3 and
# 3, `cimodel.config.PAPER_READING`): with 3 and 3 FSDD leaves 12-16 % of its demonstrations bare in WM, half of
# them in concepts left with <= Num_th exemplars, which Try_Clustering does not revisit; with 2 and 2, 6-9 % at
# the same accuracy (benchmarks/README.md, "Real recordings", "FSDD's bare exemplars"). The visual gestures too:
# with 3 and 3 the $1 splits leave 7.6-11.2 % bare (seeds 0-4), 84-89 % of them in concepts with <= Num_th
# exemplars; with 2 and 2, 4.7-6.1 %, mean accuracy over the 4 $1 splits 0.953 -> 0.956 (seeds 0-4; writers mixed
# 0.958 -> 0.948), the generated signs still 1.0 ("The $1 gestures' bare exemplars"). Motor keeps 3 and 3.
# Speech refits its conceptual prototypes when what they encode has doubled (refit_growth 2; the LearnerConfig
# default 1.25 elsewhere) and stops Baum-Welch at hmmlearn's tol 1e-2 (LearnerConfig: 1e-4): its 20-D emissions
# had made the refits the largest cost on FSDD (time per demonstration 1.76x the paper's reading, over issue 10's
# 1.5x budget); with both, the same accuracy (4 FSDD splits, seeds 0-2: mean 0.910 -> 0.907, speakers mixed
# 0.932 -> 0.935, batch perceptual 0.927) at 1.47-1.51x. On the $1 gestures refit_growth 2 would cost 0.003
# (benchmarks/README.md, "Speed: time per demonstration"). Since then speech refits when what they encode has
# tripled (refit_growth 3: at 1, 3, 9, 27 demonstrations) and samples 2 sequences per model for eq. 18 instead of
# 5: the same accuracy (4 FSDD splits, seeds 0-4: mean 0.902 -> 0.903; speakers mixed 0.922 -> 0.928) in about 5 %
# less time ("Cheaper speech settings"), and fits a WM exemplar (New_W, one demonstration) with at most 5
# Baum-Welch iterations (exemplar_n_iter; prototypes and the batch HMMs keep n_iter 20): the same accuracy (seeds
# 0-4: mean 0.903 -> 0.904) in 4-7 % less time ("Exemplar fits of at most 5 iterations"); since then at most 3,
# the largest cap that keeps the four-speaker stream within issue 10's 1.5x budget (1.44-1.48x instead of
# 1.51-1.52x): seeds 0-4 mean 0.904 -> 0.901, the held-out speaker pairs 0.959 -> 0.960 ("Exemplar fits of at most
# 3 iterations"); since then at most 2, which puts the four-speaker stream at 1.38x instead of 1.46x in the same run,
# with the same accuracy (4 FSDD splits at seeds 0-4 and the held-out pairs at 0-2, 32 pairs: -0.0014 +- 0.0021;
# speakers mixed 0.921 -> 0.925, over the paper's 0.9147 at every seed: "Exemplar fits of at most 2 iterations").
# With the option
# consolidation="end", speech re-clusters at 1.5x the Schwarz penalty, not LearnerConfig's 2: on FSDD (all
# folds, seeds 0-2) the prototype target is then met in 12 of 15 two-speaker-A folds instead of 6, at the same or
# better accuracy; on the $1 gestures 1.5 splits by writer (concepts within +-1 of their variants 0.27-0.67
# instead of 0.67-0.87: "Consolidation when the stream ends").
# The visual HMMs end in their last state (strict=True; the paper does not say, LearnerConfig: False): a free end lets
# a short gesture score as the first half of a longer one ($1: a caret as the start of a star). Over seeds 0-4 on the
# seven $1 splits RBCIL 0.959 -> 0.976 (writers mixed 0.948 -> 0.974, writers left out 0.901 -> 0.932, the held-out
# triple dollar1-3wr-E 0.961 -> 0.982, where it had been 0.024 below the batch HMMs), the batch perceptual HMMs
# 0.963 -> 0.979 with it; the generated signs stay at 1.0. Speech keeps a free end: over seeds 0-1 on the four
# FSDD splits a strict end moved RBCIL by -0.004 on average (benchmarks/README.md, "Strict left-right HMMs"). The strict
# visual HMMs took writers mixed to 1.51x the paper's time per demonstration, over issue 10's 1.5x; their WM
# exemplars are fitted with at most 5 Baum-Welch iterations, as speech's once were (exemplar_n_iter=5): the same
# accuracy (the seven $1 splits, seeds 0-4: 0.976 -> 0.976, paired -0.0003 +- 0.0011) in less time.
_GESTURE = {"covariance_type": "full"}
_SMALL_CLUSTERS = {"num_th": 2, "min_cluster_exemplars": 2}
_DEFAULTS = {
    "visual": {**_GESTURE, "min_covar": 1e-2, **_SMALL_CLUSTERS, "strict": True, "exemplar_n_iter": 5},
    "motor": {**_GESTURE, "min_covar": 1e-5},
    "auditory": {"n_states": 5, "k_cutoff": 0.9, "min_covar": 1e-2, **_SMALL_CLUSTERS, "refit_growth": 3.0,
                 "tol": 1e-2, "n_distance_samples": 2, "exemplar_n_iter": 2, "consolidation_penalty": 1.5},
    "emotion": _GESTURE,
    "tactile": _GESTURE,
}


def _register_defaults() -> None:
    for m in (
        Modality("visual", 2, visual.extract, _DEFAULTS["visual"],
                 description="hand trajectory displacements {dx, dy} in image pixels (Sec. V-A)", signal="trajectory"),
        Modality("motor", 4, motor.extract, _DEFAULTS["motor"],
                 description="RShoulderPitch, RShoulderRoll, RElbowYaw, RElbowRoll in rad (Sec. V-A2, VI)", signal="motor"),
        Modality("auditory", auditory.n_features(), auditory.extract, _DEFAULTS["auditory"],
                 description=f"MFCC c0..c{auditory.KEEP - 1} (mel filters up to {auditory.F_MAX / 1000:g} kHz) and "
                             f"their deltas, of silence-trimmed speech without its DC offset, scaled to "
                             f"{auditory.LEVEL_DBFS:g} dBFS (Sec. V-B)",
                 signal="audio"),
        Modality("emotion", 32 * 32, emotion.extract, _DEFAULTS["emotion"], kind="effect",
                 description="cropped, standardised face for the Eigenfaces effect recogniser (Sec. VI)"),
        Modality("tactile", 1, tactile.extract, _DEFAULTS["tactile"], kind="effect",
                 description="head touch-sensor pressure; a caress is the Love effect (Sec. VI)"),
    ):
        register(m, overwrite=True)


_register_defaults()

PAPER_FEATURES: dict[str, tuple[int, dict[str, Any]]] = {
    "auditory": (auditory.n_features(**auditory.PAPER_FEATURES), auditory.PAPER_FEATURES)}
"""``name -> (n_features, extractor options)`` of the paper's reading, for the built-in modalities whose default
features differ from it."""


def paper_modality(name: str) -> Modality:
    """The registered modality ``name`` as the paper reads it, for comparisons: the extractor with
    :data:`PAPER_FEATURES` (speech: MFCC c0..c3, no deltas, ``n_features`` 4; other modalities keep their features)
    and the learner defaults under :data:`cimodel.config.PAPER_READING`. It is not registered; pass it where a
    modality is expected (``features_for``) or use its ``config()`` / ``learner()``.

    Raises:
        UnknownModalityError: ``name`` is not registered.
    """
    m = get(name)
    n, options = PAPER_FEATURES.get(name, (m.n_features, {}))
    return dataclasses.replace(m, n_features=n, extractor=functools.partial(m.extractor, **options) if options
                               else m.extractor, defaults={**m.defaults, **PAPER_READING})
