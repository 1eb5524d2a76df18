"""Scenario 2 (Section VI, Table IV): actions taught kinesthetically, concepts given by their emotional effect.

The teacher moves the robot's right arm; the robot records the 4-D joint sequence (RShoulderPitch,
RShoulderRoll, RElbowYaw, RElbowRoll) and then perceives the third agent's reaction:

===========  ====================================================  ==============================  ========
concept      actions (perceptual variants)                         third agent's response          label
===========  ====================================================  ==============================  ========
Anger        Striking from Right, Striking from Left               angry face                      angry
Unhappiness  Hitting on Head, Hitting on Chest                     unhappy face                    unhappy
Happiness    Throwing Fist Up & Down                               happy face                      happy
Love         Sketching Heart Sign, Air Kiss, Caressing the Face    caress on the head tactile      caress
===========  ====================================================  ==============================  ========

Each action is a set of joint-space key poses (designed here from the action's description; the paper gives
no joint data) joined by monotone cubic (PCHIP) interpolation, so the path never overshoots its key poses.
Per demonstration: amplitude about the action's mean pose, a per-joint offset, key-pose jitter, time warping
of the key instants, duration (speed) and AR(1) sensor/hand noise; a demonstration whose peak joint speed
would pass 60 % of the joint's maximum velocity is slowed down (made longer, up to 150 frames). Key poses are clamped 0.05 rad inside the
Nao joint limits (../shared/facts/nao-right-arm.md) and the final signal is clipped to the limits (the joint
stops there), so every sample is within the limits. 15 demonstrations per action, 120 in all (Section VI).

Effects: a face image from ``modalities.emotion.render_face(expression, rng)`` or, with ``faces_dir``, a real
image drawn from ``faces_dir/<expression>/*.png`` (read as uint8 grayscale, like the rendered ones); for Love a touch signal from
``modalities.tactile.caress_signal(rng)``. Stored as ``effect = {"face": image}`` or ``{"touch": signal}``;
the ground truth is ``meta["effect_label"]``.
"""
from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np
from scipy.interpolate import PchipInterpolator

from modalities import emotion, tactile

from .data import DataError, Demonstration, ar1_noise
from .signs import canonical_path

__all__ = [
    "JOINT_NAMES", "JOINT_LIMITS", "MAX_VELOCITY", "CONCEPT_ACTIONS", "ACTIONS", "EFFECT_LABELS", "FACE_EXPRESSIONS", "FPS",
    "action_keyframes", "generate_scenario2", "effect_label", "make_effect",
]

JOINT_NAMES: tuple[str, ...] = ("RShoulderPitch", "RShoulderRoll", "RElbowYaw", "RElbowRoll")
JOINT_LIMITS: np.ndarray = np.array([[-2.0857, 2.0857], [-1.3265, 0.3142], [-2.0857, 2.0857], [0.0349, 1.5446]])
CONCEPT_ACTIONS: dict[str, tuple[str, ...]] = {
    "Anger": ("Striking from Right", "Striking from Left"),
    "Unhappiness": ("Hitting on Head", "Hitting on Chest"),
    "Happiness": ("Throwing Fist Up & Down",),
    "Love": ("Sketching Heart Sign", "Air Kiss", "Caressing the Face"),
}
ACTIONS: tuple[str, ...] = tuple(a for acts in CONCEPT_ACTIONS.values() for a in acts)
EFFECT_LABELS: dict[str, str] = {"Anger": "angry", "Unhappiness": "unhappy", "Happiness": "happy", "Love": "caress"}
FACE_EXPRESSIONS: tuple[str, ...] = ("angry", "unhappy", "happy")
MAX_VELOCITY: np.ndarray = np.array([8.27, 7.19, 8.27, 7.19])  # rad/s, same joint order
FPS: float = 30.0
_SPEED_FRACTION = 0.6
_MARGIN = 0.05
_T_MIN, _T_MAX = 60, 150

_REST = (1.45, -0.15, 1.2, 0.45)  # arm hanging by the side, elbow slightly bent


def _heart_keys() -> list[tuple[float, tuple[float, float, float, float]]]:
    """Sketching a heart with the extended arm: shoulder roll sweeps sideways, shoulder pitch up/down."""
    path = canonical_path("Heart", "1", n=25)  # unit box, y up, from the top cusp
    keys = [(0.0, _REST)]
    for i, (x, y) in enumerate(path):
        phase = 0.15 + 0.7 * i / (len(path) - 1)
        keys.append((phase, (0.05 - 0.32 * y, -0.4 - 0.3 * x, 1.2, 0.3)))
    keys.append((1.0, _REST))
    return keys


_KEYS: dict[str, tuple[float, list[tuple[float, tuple[float, float, float, float]]]]] = {
    # action: (nominal frames, [(phase, (pitch, roll, yaw, elbow_roll)), ...])
    "Striking from Right": (80, [
        (0.0, _REST), (0.25, (0.2, -1.15, 1.0, 1.2)), (0.55, (0.15, 0.15, 0.6, 0.15)),
        (0.75, (0.4, 0.0, 0.8, 0.4)), (1.0, _REST)]),
    "Striking from Left": (80, [
        (0.0, _REST), (0.25, (0.3, 0.22, 0.3, 1.45)), (0.55, (0.2, -1.1, 1.4, 0.2)),
        (0.75, (0.6, -0.7, 1.2, 0.4)), (1.0, _REST)]),
    "Hitting on Head": (110, [
        (0.0, _REST), (0.26, (-1.3, -0.3, 1.4, 1.2)), (0.42, (-0.3, -0.1, 1.4, 0.4)),
        (0.57, (-1.2, -0.3, 1.4, 1.1)), (0.73, (-0.25, -0.1, 1.4, 0.35)), (1.0, _REST)]),
    "Hitting on Chest": (100, [
        (0.0, _REST), (0.2, (0.5, -0.2, 1.3, 1.45)), (0.38, (0.35, 0.0, 1.3, 0.15)),
        (0.55, (0.5, -0.2, 1.3, 1.45)), (0.73, (0.35, 0.0, 1.3, 0.15)), (1.0, _REST)]),
    "Throwing Fist Up & Down": (120, [
        (0.0, _REST), (0.15, (-0.6, -0.35, 1.5, 1.4)), (0.27, (-1.5, -0.3, 1.5, 0.5)),
        (0.39, (-0.5, -0.35, 1.5, 1.45)), (0.51, (-1.5, -0.3, 1.5, 0.5)), (0.63, (-0.5, -0.35, 1.5, 1.45)),
        (0.75, (-1.5, -0.3, 1.5, 0.5)), (0.87, (-0.6, -0.35, 1.5, 1.4)), (1.0, _REST)]),
    "Sketching Heart Sign": (130, _heart_keys()),
    "Air Kiss": (90, [
        (0.0, _REST), (0.3, (-0.3, 0.2, 1.8, 1.45)), (0.45, (-0.32, 0.18, 1.8, 1.45)),
        (0.7, (-0.2, -0.6, 1.0, 0.25)), (1.0, _REST)]),
    "Caressing the Face": (130, [
        (0.0, _REST), (0.2, (-0.2, -0.2, 1.0, 0.7)), (0.32, (0.1, -0.35, 1.1, 0.6)),
        (0.44, (-0.2, -0.2, 1.0, 0.7)), (0.56, (0.1, -0.35, 1.1, 0.6)), (0.68, (-0.2, -0.2, 1.0, 0.7)),
        (0.8, (0.1, -0.35, 1.1, 0.6)), (1.0, _REST)]),
}


def action_keyframes(action: str) -> tuple[int, np.ndarray, np.ndarray]:
    """``(nominal frames, phases [K], key poses [K, 4])`` of an action of Table IV."""
    if action not in _KEYS:
        raise ValueError(f"unknown action {action!r}; known: {list(_KEYS)}")
    n, keys = _KEYS[action]
    return n, np.array([k[0] for k in keys]), np.array([k[1] for k in keys], dtype=np.float64)


def effect_label(concept: str) -> str:
    """Ground-truth effect of a concept: "angry", "unhappy", "happy" or "caress"."""
    if concept not in EFFECT_LABELS:
        raise ValueError(f"unknown Scenario 2 concept {concept!r}; known: {list(EFFECT_LABELS)}")
    return EFFECT_LABELS[concept]


def _face_files(faces_dir: Path) -> dict[str, list[Path]]:
    if not faces_dir.is_dir():
        raise DataError(f"faces_dir {str(faces_dir)!r} does not exist")
    out = {}
    for e in FACE_EXPRESSIONS:
        files = sorted((faces_dir / e).glob("*.png")) if (faces_dir / e).is_dir() else []
        if not files:
            raise DataError(f"faces_dir {str(faces_dir)!r} has no {e}/*.png images")
        out[e] = files
    return out


def make_effect(label: str, rng: np.random.Generator, face_files: dict[str, list[Path]] | None = None,
                meta: dict | None = None) -> dict:
    """The effect perceived after an action: ``{"face": image}`` or ``{"touch": signal}`` (Section VI), what
    :class:`modalities.effects.FacialOrTouchEffect` reads. A real face image's file goes into ``meta["face_path"]``
    when ``meta`` is given."""
    if label == "caress":
        return {"touch": tactile.caress_signal(rng)}
    if label not in FACE_EXPRESSIONS:
        raise ValueError(f"unknown effect label {label!r}")
    if face_files is not None:
        import cv2  # lazy: OpenCV is needed only to read real face images

        files = face_files[label]
        path = files[int(rng.integers(len(files)))]
        img = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
        if img is None:
            raise DataError(f"cannot read face image {str(path)!r}")
        if meta is not None:
            meta["face_path"] = str(path)
        return {"face": img}
    return {"face": emotion.render_face(label, rng)}


def _ar1(rng: np.random.Generator, T: int, std: float, phi: float = 0.9) -> np.ndarray:
    return ar1_noise(rng, T, std, 4, phi)


def _one_action(action: str, tempo: float, gain: float, rng: np.random.Generator) -> np.ndarray:
    n, phases, keys = action_keyframes(action)
    lo, hi = JOINT_LIMITS[:, 0] + _MARGIN, JOINT_LIMITS[:, 1] - _MARGIN
    mean = keys.mean(0)
    amp = gain * rng.uniform(0.85, 1.15)
    keys = mean + amp * (keys - mean) + rng.normal(0.0, 0.04, size=4) + rng.normal(0.0, 0.03, size=keys.shape)
    keys = np.clip(keys, lo, hi)
    # Time warping: jitter interior key instants, keeping their order.
    gaps = np.diff(phases) * rng.uniform(0.8, 1.2, size=len(phases) - 1)
    phases = np.concatenate([[0.0], np.cumsum(gaps)]) / gaps.sum()
    T = int(np.clip(round(n * tempo * rng.uniform(0.85, 1.2)), _T_MIN, _T_MAX))
    spline = PchipInterpolator(phases, keys, axis=0)
    q = spline(np.linspace(0.0, 1.0, T))
    # A teacher moving the arm stays well below the joints' maximum speeds: slow down (lengthen) if needed.
    ratio = float(np.max(np.abs(np.diff(q, axis=0)).max(0) * FPS / (_SPEED_FRACTION * MAX_VELOCITY)))
    if ratio > 1.0:
        T = min(_T_MAX, int(np.ceil(T * ratio)))
        q = spline(np.linspace(0.0, 1.0, T))
    q = q + _ar1(rng, T, 0.008)
    return np.clip(q, JOINT_LIMITS[:, 0], JOINT_LIMITS[:, 1])


def generate_scenario2(
    n_per_action: int = 15,
    seed: int = 0,
    n_subjects: int = 1,
    with_effects: bool = True,
    faces_dir: str | Path | None = None,
    actions: Sequence[str] | None = None,
    shuffle: bool = False,
) -> list[Demonstration]:
    """Generate Scenario 2's kinesthetic demonstrations (Table IV; 8 actions x 15 = 120 by default).

    Args:
        n_per_action: demonstrations per action.
        seed: everything is a deterministic function of the seed; the joint sequences do not depend on
            ``with_effects`` or ``faces_dir``.
        n_subjects: teachers, each with a tempo and amplitude habit; demonstrations dealt in turn.
        with_effects: fill ``.effect`` (needs modalities.emotion / modalities.tactile, or ``faces_dir``
            for the faces). Without it only ``meta["effect_label"]`` is set.
        faces_dir: use real images ``faces_dir/<angry|unhappy|happy>/*.png`` instead of rendered faces.
        actions: a subset of :data:`ACTIONS`.
        shuffle: seeded random order instead of grouped by concept and action.

    Returns:
        Demonstrations with ``concept``, ``variant`` = action, ``motor`` [T, 4] (radians, T 60-150),
        ``timestamps_ms`` (30 Hz), ``effect`` and ``meta`` = {rep, effect_label, action}.
    """
    if n_per_action < 1:
        raise ValueError(f"n_per_action must be >= 1, got {n_per_action}")
    if n_subjects < 1:
        raise ValueError(f"n_subjects must be >= 1, got {n_subjects}")
    chosen = list(ACTIONS) if actions is None else list(actions)
    for a in chosen:
        action_keyframes(a)
    face_files = _face_files(Path(faces_dir)) if (with_effects and faces_dir is not None) else None
    srng = np.random.default_rng(np.random.SeedSequence([seed, 0x52]))
    styles = [(float(srng.uniform(0.9, 1.12)), float(srng.uniform(0.93, 1.07))) for _ in range(n_subjects)]
    if n_subjects == 1:
        styles = [(1.0, 1.0)]
    demos: list[Demonstration] = []
    for concept, acts in CONCEPT_ACTIONS.items():
        for action in acts:
            if action not in chosen:
                continue
            ai = ACTIONS.index(action)
            for rep in range(n_per_action):
                tempo, gain = styles[rep % n_subjects]
                rng = np.random.default_rng(np.random.SeedSequence([seed, ai, rep]))
                q = _one_action(action, tempo, gain, rng)
                label = EFFECT_LABELS[concept]
                effect = None
                meta = {"rep": rep, "effect_label": label, "action": action, "fps": FPS}
                if with_effects:
                    erng = np.random.default_rng(np.random.SeedSequence([seed, ai, rep, 0xEF]))
                    effect = make_effect(label, erng, face_files, meta)
                demos.append(Demonstration(
                    concept=concept, variant=action, subject=f"teacher{rep % n_subjects + 1}", motor=q,
                    timestamps_ms=np.arange(len(q), dtype=np.float64) * (1000.0 / FPS), effect=effect, meta=meta,
                ))
    if shuffle:
        order = np.random.default_rng(np.random.SeedSequence([seed, 0xD1])).permutation(len(demos))
        demos = [demos[i] for i in order]
    return demos
