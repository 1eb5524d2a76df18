"""Modalities: raw signals -> perception sequences ``[T, D]`` for the concept learners (paper Sec. V, VI).

Registered by default:

=========  ======  ==========  ============================================================  =================
name       D       kind        raw input                                                     defaults
=========  ======  ==========  ============================================================  =================
visual     2       perception  frames / video / trajectory [T,2] / stylus [T,3] -> {dx, dy}  10 states, K 0.5
motor      4       perception  joints [T,4] / [T,5], or a visual trajectory via robot IK      10 states, K 0.5
auditory   4       perception  WAV path or (waveform, sample_rate) -> MFCC c0..c3            5 states, K 0.9
emotion    1024    effect      face image -> cropped 32x32 face (Eigenfaces input)           10 states, K 0.5
tactile    1       effect      head-sensor pressure [T] -> [T, 1]                            10 states, K 0.5
=========  ======  ==========  ============================================================  =================

``modalities.register(Modality(...))`` adds a new one; ``modalities.get(name).extract(raw)`` runs one.
"""

from __future__ import annotations

from . import auditory, effects, emotion, motor, tactile, visual
from .registry import (LearnerDefaults, Modality, ModalityError, UnknownModalityError, get, names, register,
                       unregister)

__all__ = [
    "LearnerDefaults", "Modality", "ModalityError", "UnknownModalityError", "register", "unregister", "get",
    "names", "visual", "motor", "auditory", "emotion", "tactile", "effects", "GESTURE_DEFAULTS",
    "AUDITORY_DEFAULTS",
]

GESTURE_DEFAULTS = LearnerDefaults(n_states=10, covariance_type="full", k_cutoff=0.5)
"""Sec. V-A / VI: 10 HMM states, K_cutoff = 0.5, Num_th = 3."""
AUDITORY_DEFAULTS = LearnerDefaults(n_states=5, covariance_type="diag", k_cutoff=0.9)
"""Sec. V-B: 5 HMM states, K_cutoff = 0.9 (other settings as in Sec. V-A)."""


def _register_defaults() -> None:
    for m in (
        Modality("visual", 2, visual.extract, GESTURE_DEFAULTS,
                 description="hand trajectory displacements {dx, dy} in image pixels (Sec. V-A)"),
        Modality("motor", 4, motor.extract, GESTURE_DEFAULTS,
                 description="RShoulderPitch, RShoulderRoll, RElbowYaw, RElbowRoll in rad (Sec. V-A2, VI)"),
        Modality("auditory", 4, auditory.extract, AUDITORY_DEFAULTS,
                 description="MFCC c0..c3 of silence-trimmed speech (Sec. V-B)"),
        Modality("emotion", 32 * 32, emotion.extract, GESTURE_DEFAULTS, kind="effect",
                 description="cropped, standardised face for the Eigenfaces effect recogniser (Sec. VI)"),
        Modality("tactile", 1, tactile.extract, GESTURE_DEFAULTS, kind="effect",
                 description="head touch-sensor pressure; a caress is the Love effect (Sec. VI)"),
    ):
        register(m, overwrite=True)


_register_defaults()
