"""Spoken digits (FSDD format) as the auditory demonstrations of Section V-B.

The teacher utters a digit while demonstrating a sign; the digit stands for the sign's perceptual variant:
0, 1 -> Heart (variants 1, 2); 3 -> Rectangle; 6 -> Infinity; 2, 5 -> Tick (1, 2); 4, 7 -> Arc (1, 2);
8, 9 -> Eight (1, 2). The paper used Persian digits; here any folder of Free Spoken Digit Dataset files
``{digit}_{speaker}_{index}.wav`` works (e.g. ``../shared/data/fsdd``; cite FSDD when reporting on it).
An auditory demonstration's ``variant`` is its digit; :data:`DIGIT_TO_SIGN` gives the sign variant it is
paired with in multimodal runs (:func:`pair_with_gestures`).
"""
from __future__ import annotations

import re
import warnings
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Iterable, Mapping, Sequence

import numpy as np

from modalities import auditory

from .data import DataError, Demonstration
from .signs import PAPER_COUNTS

__all__ = [
    "DIGIT_TO_CONCEPT", "DIGIT_TO_SIGN", "SIGN_TO_DIGIT", "FSDD_PATTERN", "FSDDFile", "FSDDScan",
    "FSDDSkippedFilesWarning", "scan_fsdd", "read_wav", "load_fsdd", "default_fsdd_folder",
    "select_paper_counts", "pair_with_gestures",
]

DIGIT_TO_SIGN: dict[int, tuple[str, str]] = {
    0: ("Heart", "1"), 1: ("Heart", "2"),
    3: ("Rectangle", "1"),
    6: ("Infinity", "1"),
    2: ("Tick", "1"), 5: ("Tick", "2"),
    4: ("Arc", "1"), 7: ("Arc", "2"),
    8: ("Eight", "1"), 9: ("Eight", "2"),
}
DIGIT_TO_CONCEPT: dict[int, str] = {d: c for d, (c, _) in DIGIT_TO_SIGN.items()}
SIGN_TO_DIGIT: dict[tuple[str, str], int] = {v: d for d, v in DIGIT_TO_SIGN.items()}
FSDD_PATTERN = re.compile(r"^(?P<digit>[0-9])_(?P<speaker>[A-Za-z0-9]+)_(?P<index>[0-9]+)\.wav$")


class FSDDSkippedFilesWarning(UserWarning):
    """Some files in an FSDD folder did not match ``{digit}_{speaker}_{index}.wav`` and were skipped."""


@dataclass(frozen=True)
class FSDDFile:
    digit: int
    speaker: str
    index: int
    path: Path


@dataclass
class FSDDScan:
    """What :func:`scan_fsdd` found: matching files (sorted by digit, speaker, index) and skipped names."""

    folder: Path
    files: list[FSDDFile]
    skipped: list[str] = field(default_factory=list)


def scan_fsdd(folder: str | Path) -> FSDDScan:
    """List the FSDD-named WAV files of a folder (not recursive). Raises ValueError if there are none."""
    folder = Path(folder)
    if not folder.is_dir():
        raise DataError(f"FSDD folder {str(folder)!r} does not exist or is not a directory")
    files, skipped = [], []
    for p in sorted(folder.iterdir()):
        if not p.is_file():
            continue
        m = FSDD_PATTERN.match(p.name)
        if m is None:
            if p.name != "ABOUT.md" and not p.name.startswith("."):
                skipped.append(p.name)
            continue
        files.append(FSDDFile(int(m["digit"]), m["speaker"], int(m["index"]), p))
    if not files:
        raise DataError(
            f"no FSDD files ('{{digit}}_{{speaker}}_{{index}}.wav') in {str(folder)!r}"
            + (f"; found {len(skipped)} other files, e.g. {skipped[:3]}" if skipped else ""))
    files.sort(key=lambda f: (f.digit, f.speaker, f.index))
    return FSDDScan(folder, files, skipped)


def read_wav(path: str | Path) -> tuple[np.ndarray, int]:
    """A mono WAV file -> ``(float32 waveform in [-1, 1], sample_rate)``, read by
    :func:`modalities.auditory.read_wav` (truncated, multi-channel, NaN/Inf or over-range files are refused) with
    its errors as :class:`~cimodel.experiments.data.DataError`."""
    try:
        wave, sr = auditory.read_wav(path, max_channels=1)
    except ValueError as exc:
        raise DataError(str(exc)) from None
    if wave.size < 2:
        raise DataError(f"WAV file {str(path)!r} holds {wave.size} samples")
    return wave.astype(np.float32), sr


def load_fsdd(
    folder: str | Path,
    digits: Iterable[int] | None = None,
    speakers: Iterable[str] | None = None,
    max_per_digit_speaker: int | None = None,
    load_audio: bool = True,
) -> list[Demonstration]:
    """Load FSDD recordings as auditory demonstrations of the sign concepts (Section V-B).

    Args:
        folder: a folder of ``{digit}_{speaker}_{index}.wav`` files; other files are skipped with a
            :class:`FSDDSkippedFilesWarning` naming them.
        digits / speakers: keep only these (unknown ones are an error).
        max_per_digit_speaker: keep at most this many recordings per (digit, speaker), lowest indices first.
        load_audio: read the waveforms (``.audio``); otherwise only ``.audio_path`` is set.

    Returns:
        Demonstrations sorted by digit, speaker, index, with ``concept`` from :data:`DIGIT_TO_CONCEPT`,
        ``variant`` = the digit as a string, ``subject`` = the speaker and ``meta`` = {digit, speaker, index,
        sign_variant}.
    """
    scan = scan_fsdd(folder)
    if scan.skipped:
        warnings.warn(f"skipped {len(scan.skipped)} files not named like FSDD in {str(scan.folder)!r}: "
                      f"{scan.skipped[:5]}{' ...' if len(scan.skipped) > 5 else ''}", FSDDSkippedFilesWarning,
                      stacklevel=2)
    files = scan.files
    if digits is not None:
        want = {int(d) for d in digits}
        bad = sorted(want - set(DIGIT_TO_CONCEPT))
        if bad:
            raise ValueError(f"digits {bad} are not 0-9")
        files = [f for f in files if f.digit in want]
    if speakers is not None:
        want_s = set(speakers)
        unknown = sorted(want_s - {f.speaker for f in scan.files})
        if unknown:
            raise ValueError(f"speakers {unknown} not found in {str(scan.folder)!r}; "
                             f"found {sorted({f.speaker for f in scan.files})}")
        files = [f for f in files if f.speaker in want_s]
    if max_per_digit_speaker is not None:
        if max_per_digit_speaker < 1:
            raise ValueError(f"max_per_digit_speaker must be >= 1, got {max_per_digit_speaker}")
        kept, seen = [], {}
        for f in files:  # sorted by digit, speaker, index
            n = seen.get((f.digit, f.speaker), 0)
            if n < max_per_digit_speaker:
                kept.append(f)
                seen[(f.digit, f.speaker)] = n + 1
        files = kept
    if not files:
        raise DataError(f"no FSDD files left in {str(scan.folder)!r} after filtering "
                        f"(digits={digits}, speakers={speakers})")
    demos = []
    for f in files:
        demos.append(Demonstration(
            concept=DIGIT_TO_CONCEPT[f.digit], variant=str(f.digit), subject=f.speaker,
            audio=read_wav(f.path) if load_audio else None, audio_path=str(f.path),
            meta={"digit": f.digit, "speaker": f.speaker, "index": f.index, "sign_variant": DIGIT_TO_SIGN[f.digit][1]},
        ))
    return demos


def default_fsdd_folder() -> Path | None:
    """``../shared/data/fsdd`` beside the checkout, if it exists and holds FSDD files; else None."""
    root = Path(__file__).resolve().parents[2]
    folder = root.parent / "shared" / "data" / "fsdd"
    if folder.is_dir() and any(FSDD_PATTERN.match(p.name) for p in folder.iterdir()):
        return folder
    return None


def select_paper_counts(
    audio_demos: Sequence[Demonstration],
    counts: Mapping[tuple[str, str], int] | None = None,
    seed: int = 0,
) -> list[Demonstration]:
    """Pick as many recordings of each digit as the paper has demonstrations of its sign variant.

    Default counts are Section V-A's (digit 0: 22 for Heart 1, digit 1: 21 for Heart 2, ...; 210 in all),
    drawn at random (seeded) with speakers as balanced as the folder allows. Result sorted by digit.
    """
    counts = dict(PAPER_COUNTS if counts is None else counts)
    rng = np.random.default_rng(np.random.SeedSequence([seed, 0xF5DD]))
    out: list[Demonstration] = []
    for key, n in counts.items():
        if key not in SIGN_TO_DIGIT:
            raise ValueError(f"sign variant {key} has no digit; known: {sorted(SIGN_TO_DIGIT)}")
        digit = SIGN_TO_DIGIT[key]
        pool = [d for d in audio_demos if d.meta.get("digit") == digit]
        if len(pool) < n:
            raise DataError(f"need {n} recordings of digit {digit} for {key}, only {len(pool)} available")
        by_speaker: dict[str, list[Demonstration]] = {}
        for d in pool:
            by_speaker.setdefault(d.subject, []).append(d)
        queues = {s: [v[i] for i in rng.permutation(len(v))] for s, v in sorted(by_speaker.items())}
        picked: list[Demonstration] = []
        while len(picked) < n:  # round-robin over speakers
            for s in list(queues):
                if queues[s] and len(picked) < n:
                    picked.append(queues[s].pop())
        out.extend(picked)
    out.sort(key=lambda d: (d.meta["digit"], d.subject, d.meta["index"]))
    return out


def pair_with_gestures(
    audio_demos: Sequence[Demonstration],
    gesture_demos: Sequence[Demonstration],
    seed: int = 0,
) -> list[Demonstration]:
    """Pair each auditory demonstration with a gesture of the same sign variant (digit 0 -> Heart 1, ...).

    Gestures of a variant are used in a seeded random order, each once before any is reused. The result
    carries the audio and the gesture's trajectory / timestamps / motor; ``variant`` is the sign variant,
    ``subject`` the speaker, and ``meta`` holds the digit, the speaker and the gesture's subject and rep.
    """
    rng = np.random.default_rng(np.random.SeedSequence([seed, 0xA1]))
    pools: dict[tuple[str, str], list[Demonstration]] = {}
    for g in gesture_demos:
        pools.setdefault(g.key, []).append(g)
    queues: dict[tuple[str, str], list[Demonstration]] = {}
    out = []
    for a in audio_demos:
        digit = a.meta.get("digit")
        if digit not in DIGIT_TO_SIGN:
            raise ValueError(f"auditory demonstration {a.audio_path!r} has no digit 0-9 in meta")
        key = DIGIT_TO_SIGN[digit]
        if key not in pools:
            raise ValueError(f"no gesture demonstration of {key} to pair with digit {digit}")
        if not queues.get(key):
            pool = pools[key]
            queues[key] = [pool[i] for i in rng.permutation(len(pool))]
        g = queues[key].pop()
        out.append(replace(
            a, concept=key[0], variant=key[1], trajectory=g.trajectory, timestamps_ms=g.timestamps_ms,
            motor=g.motor, frames=g.frames,
            meta={**a.meta, "gesture_subject": g.subject, "gesture_rep": g.meta.get("rep"), "digit": digit},
        ))
    return out
