"""Typed containers for the demonstrations of the paper's experiments (Sections V and VI).

A :class:`Demonstration` is one teacher demonstration with whichever raw signals it carries (hand trajectory,
joint angles, speech, the effect seen after it) plus its ground-truth *concept* and *perceptual variant*.
The learners never see ``concept``/``variant`` directly: the protocol uses them as the teacher's answer (RBCIL)
or to check recognition. :class:`Dataset` adds the splits the protocol needs: stratified k-fold (Section V-A,
k = 5) and leave-writers-out.
"""
from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field
from typing import Any, Iterable, Iterator, Sequence

import numpy as np

from cimodel.hmm.checks import check_int

__all__ = ["Demonstration", "Dataset", "Fold", "DataError", "ar1_noise"]


class DataError(ValueError):
    """A data set's contents cannot be used as asked: a corrupt or unreadable file, a missing class folder, too
    few demonstrations for the folds. Raised by the loaders and splitters; the message names the file or folder
    (the ``cimodel`` command prints it as one line, status 2)."""


def ar1_noise(rng: np.random.Generator, T: int, std: float, dim: int, phi: float) -> np.ndarray:
    """``[T, dim]`` stationary AR(1) noise of standard deviation ``std`` (correlated tremor / jitter)."""
    e = rng.normal(0.0, std * np.sqrt(1 - phi ** 2), size=(T, dim))
    out = np.empty_like(e)
    out[0] = rng.normal(0.0, std, size=dim)
    for i in range(1, T):
        out[i] = phi * out[i - 1] + e[i]
    return out


@dataclass
class Demonstration:
    """One demonstration.

    Attributes:
        concept: ground-truth concept name (e.g. ``"Heart"``, ``"Anger"``).
        variant: perceptual variant within the concept (e.g. ``"1"``, a digit, a gesture or action name).
        subject: who demonstrated it (virtual subject, FSDD speaker, $1 writer, teacher).
        trajectory: ``[T, 2]`` float64 hand path. For generated signs: image pixels of a 640x480 frame
            (u right, v down). For $1 logs: stylus screen pixels unless mapped to the frame.
        timestamps_ms: ``[T]`` float64 milliseconds from the first sample (strictly increasing).
        motor: ``[T, 4]`` float64 (RShoulderPitch, RShoulderRoll, RElbowYaw, RElbowRoll) in radians.
        audio: ``(waveform [N] float32 in [-1, 1], sample_rate)``.
        audio_path: path of the WAV file the audio came from.
        frames: rendered video frames for the visual tracker (only when asked for; large).
        effect: the effect perceived after the action (Scenario 2): ``{"face": image}`` or ``{"touch": signal}``.
        signals: raw signals by modality name, for any registered modality (a folder of one's own recordings,
            :mod:`.folder`); they take precedence over the attribute a modality reads (``Modality.signal``).
        meta: anything else (rep index, speed, digit, effect_label, ...).
    """

    concept: str
    variant: str
    subject: str
    trajectory: np.ndarray | None = None
    timestamps_ms: np.ndarray | None = None
    motor: np.ndarray | None = None
    audio: tuple[np.ndarray, int] | None = None
    audio_path: str | None = None
    frames: Any = None
    effect: dict[str, Any] | None = None
    signals: dict[str, Any] = field(default_factory=dict)
    meta: dict[str, Any] = field(default_factory=dict)

    @property
    def key(self) -> tuple[str, str]:
        """``(concept, variant)`` — the stratum used by :meth:`Dataset.split_kfold`."""
        return (self.concept, self.variant)

    @property
    def length(self) -> int:
        """Number of frames of the first sequence present (trajectory, motor), or audio samples."""
        for arr in (self.trajectory, self.motor):
            if arr is not None:
                return int(len(arr))
        if self.audio is not None:
            return int(len(self.audio[0]))
        return 0


@dataclass(frozen=True)
class Fold:
    """Indices into a :class:`Dataset` for one cross-validation fold (sorted ascending)."""

    index: int
    train: np.ndarray
    test: np.ndarray


class Dataset(Sequence[Demonstration]):
    """An ordered list of demonstrations with the concept names and the protocol's splits."""

    def __init__(self, demos: Iterable[Demonstration], name: str = "") -> None:
        self.demos: list[Demonstration] = list(demos)
        self.name = name
        for i, d in enumerate(self.demos):
            if not isinstance(d, Demonstration):
                raise TypeError(f"Dataset item {i} is {type(d).__name__}, not a Demonstration")

    # --- sequence protocol -------------------------------------------------------------------------------
    def __len__(self) -> int:
        return len(self.demos)

    def __iter__(self) -> Iterator[Demonstration]:
        return iter(self.demos)

    def __getitem__(self, item):  # type: ignore[override]
        if isinstance(item, slice):
            return Dataset(self.demos[item], self.name)
        if isinstance(item, (list, tuple, np.ndarray)):
            return self.subset(item)
        return self.demos[item]

    def __repr__(self) -> str:
        return f"Dataset({self.name!r}, {len(self)} demonstrations, concepts={self.concept_names})"

    # --- labels ------------------------------------------------------------------------------------------
    @property
    def concept_names(self) -> list[str]:
        """Concept names in order of first appearance."""
        return list(dict.fromkeys(d.concept for d in self.demos))

    @property
    def variant_keys(self) -> list[tuple[str, str]]:
        """``(concept, variant)`` pairs in order of first appearance."""
        return list(dict.fromkeys(d.key for d in self.demos))

    @property
    def subjects(self) -> list[str]:
        return list(dict.fromkeys(d.subject for d in self.demos))

    def labels(self, concept_names: Sequence[str] | None = None) -> np.ndarray:
        """Integer concept label per demonstration (index into ``concept_names``)."""
        names = list(concept_names) if concept_names is not None else self.concept_names
        lookup = {c: i for i, c in enumerate(names)}
        missing = sorted({d.concept for d in self.demos} - set(lookup))
        if missing:
            raise ValueError(f"concepts {missing} are not in concept_names {names}")
        return np.array([lookup[d.concept] for d in self.demos], dtype=np.int64)

    def counts(self) -> dict[tuple[str, str], int]:
        """Number of demonstrations per ``(concept, variant)``."""
        return dict(Counter(d.key for d in self.demos))

    def subset(self, indices: Iterable[int]) -> "Dataset":
        raw = np.asarray(list(indices) if not isinstance(indices, np.ndarray) else indices)
        if raw.size and raw.dtype.kind not in "iu":
            raise TypeError(f"dataset indices must be integers, got dtype {raw.dtype}")
        idx = raw.astype(np.int64)
        if idx.size and (idx.min() < 0 or idx.max() >= len(self)):
            raise IndexError(f"indices out of range for a dataset of {len(self)}")
        return Dataset([self.demos[i] for i in idx], self.name)

    def shuffled(self, seed: int = 0) -> "Dataset":
        """A copy in a seeded random presentation order (the learners are incremental)."""
        return self.subset(np.random.default_rng(seed).permutation(len(self)))

    # --- splits ------------------------------------------------------------------------------------------
    def split_kfold(self, k: int = 5, seed: int = 0) -> list[Fold]:
        """Stratified k-fold split by ``(concept, variant)`` (Section V-A: k = 5).

        Each stratum is permuted with ``seed`` and dealt round-robin over the folds, the dealing position
        carried over from one stratum to the next, so each stratum's test counts differ by at most one across
        folds and the fold sizes differ by at most one. Every demonstration is in exactly one test set.
        Indices are sorted; the protocol chooses the presentation order.
        """
        k = check_int("k", k, 2)
        if len(self) < k:
            raise DataError(f"cannot split {len(self)} demonstrations into {k} folds")
        rng = np.random.default_rng(seed)
        fold_of = np.empty(len(self), dtype=np.int64)
        pos = 0
        strata: dict[tuple[str, str], list[int]] = {}
        for i, d in enumerate(self.demos):
            try:
                strata.setdefault(d.key, []).append(i)
            except TypeError:
                raise TypeError(f"demonstration {i}: concept and variant must be hashable (e.g. str), got "
                                f"{d.key!r}") from None
        try:
            keys = sorted(strata)
        except TypeError:
            raise TypeError("the demonstrations' concepts and variants must be of one sortable type (e.g. str), got "
                            f"{sorted({type(v).__name__ for key in strata for v in key})}") from None
        for key in keys:
            members = np.array(strata[key])[rng.permutation(len(strata[key]))]
            fold_of[members] = (pos + np.arange(len(members))) % k
            pos += len(members)
        every = np.arange(len(self))
        return [Fold(f, every[fold_of != f], every[fold_of == f]) for f in range(k)]

    def by_subject(self) -> dict[str, np.ndarray]:
        """Indices of each subject's demonstrations (for leave-writers-out)."""
        out: dict[str, list[int]] = {}
        for i, d in enumerate(self.demos):
            out.setdefault(d.subject, []).append(i)
        return {s: np.array(v, dtype=np.int64) for s, v in out.items()}

    def split_by_subject(self, n_groups: int | None = None, seed: int = 0) -> list[Fold]:
        """Leave-subjects-out folds: each fold tests on a group of subjects never seen in its training set.

        ``n_groups=None`` gives one fold per subject; otherwise the subjects are permuted with ``seed`` and
        dealt round-robin into ``n_groups`` groups.
        """
        subjects = sorted(self.by_subject())
        if len(subjects) < 2:
            raise DataError(f"leave-subjects-out needs at least 2 subjects, got {subjects}")
        n = len(subjects) if n_groups is None else int(n_groups)
        if not 2 <= n <= len(subjects):
            raise ValueError(f"n_groups must be in [2, {len(subjects)}], got {n_groups}")
        order = [subjects[i] for i in np.random.default_rng(seed).permutation(len(subjects))] \
            if n_groups is not None else subjects
        group_of = {s: j % n for j, s in enumerate(order)}
        g = np.array([group_of[d.subject] for d in self.demos])
        every = np.arange(len(self))
        return [Fold(f, every[g != f], every[g == f]) for f in range(n)]
