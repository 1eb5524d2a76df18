"""One's own labelled recordings as a :class:`Dataset`: one sub-folder per concept, optionally one per variant.

Layout (``cimodel run folder --data DIR --modality NAME``)::

    DIR/
      Wave/                    a concept: every file below is a demonstration of it
        left_hand/             optional: a perceptual variant of the concept (stratifies the folds and
          take01.npy           trains the batch perceptual baseline); without variant folders each
          take02.csv           concept is its own single variant
        right_hand/
          ...
      Point/
        ...

One file is one demonstration, read into the raw signal of the modality ``NAME`` (``Demonstration.signals``):

* ``.npy`` -- an array (``numpy.load``, no pickles), e.g. ``[T, 2]`` pixels for ``visual`` or ``[T, 4]`` joint
  angles for ``motor``;
* ``.csv``, ``.tsv``, ``.txt`` -- a numeric table, one frame per row (a header row is skipped);
* ``.wav`` and video files (``.mp4``, ``.avi``, ``.mov``, ``.mkv``, ``.webm``) -- their path, which the
  modality's extractor reads (``auditory`` takes WAV files, ``visual`` tracks the hand in a video).

Files and folders whose names start with ``.`` or ``_`` are ignored; any other file type is an error naming it.
:func:`scan_folder` checks the layout from the folder listings alone (``cimodel run folder`` does so before it
computes anything); :func:`load_folder` then reads every file. Both raise :class:`~.data.DataError` naming the
file or folder at fault.
The modality's extractor then turns each raw signal into the ``[T, D]`` perception sequence
(:func:`.protocol.features_for`), exactly as for the built-in data sets.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

import modalities

from .data import DataError, Dataset, Demonstration

__all__ = ["ARRAY_SUFFIXES", "TABLE_SUFFIXES", "PATH_SUFFIXES", "read_recording", "scan_folder", "load_folder"]

ARRAY_SUFFIXES = (".npy",)
TABLE_SUFFIXES = (".csv", ".tsv", ".txt")
PATH_SUFFIXES = (".wav", ".mp4", ".avi", ".mov", ".mkv", ".webm")
_SUPPORTED = ARRAY_SUFFIXES + TABLE_SUFFIXES + PATH_SUFFIXES


def _visible(p: Path) -> bool:
    return not p.name.startswith((".", "_"))


def _read_table(path: Path) -> np.ndarray:
    delimiter = "," if path.suffix.lower() == ".csv" else ("\t" if path.suffix.lower() == ".tsv" else None)
    for skip in (0, 1):  # a first row that is not numeric is a header
        try:
            return np.loadtxt(path, delimiter=delimiter, skiprows=skip, ndmin=2, dtype=np.float64)
        except ValueError as exc:
            err = exc
    raise DataError(f"{path}: not a numeric table ({err})")


def _check_suffix(path: Path) -> None:
    if path.suffix.lower() not in _SUPPORTED:
        raise DataError(f"{path}: unsupported file type {path.suffix!r} (supported: {' '.join(_SUPPORTED)})")


def read_recording(path: str | Path) -> np.ndarray | str:
    """The raw signal in one recording file: an array (``.npy``, tables) or the file's path (audio, video).

    ``.npy`` files are read without pickles (an untrusted file cannot run code).

    Raises:
        DataError: an unsupported file type, an unreadable file, or an array with no frames.
    """
    path = Path(path)
    _check_suffix(path)
    suffix = path.suffix.lower()
    if suffix in PATH_SUFFIXES:
        return str(path)
    if suffix in ARRAY_SUFFIXES:
        try:  # what numpy.load does with an .npy file, without its fall-backs to .npz archives and pickles
            with open(path, "rb") as f:
                raw = np.lib.format.read_array(f, allow_pickle=False)
        except (ValueError, OSError, EOFError, MemoryError) as exc:  # MemoryError: a header claiming a huge shape
            raise DataError(f"cannot read {path} as a numpy array: {exc}") from None
    else:
        raw = _read_table(path)
    if raw.ndim == 0 or raw.shape[0] == 0:
        raise DataError(f"{path}: the recording holds no frames (shape {raw.shape})")
    return raw


def _files(folder: Path) -> list[Path]:
    return sorted(p for p in folder.iterdir() if _visible(p) and p.is_file())


def scan_folder(root: str | Path) -> list[tuple[str, str, list[Path]]]:
    """The recordings under ``root/<concept>/[<variant>/]``, from the folder listings only (no file is read).

    Returns:
        ``(concept, variant, files)`` per variant, sorted by concept, variant and file name (``variant`` = the
        concept when it has no variant folders).

    Raises:
        DataError: a missing folder, files at the top, a concept folder mixing files and variant folders or holding
            nothing, an unsupported file, or fewer than two concepts.
    """
    root = Path(root)
    if not root.is_dir():
        raise DataError(f"data folder {str(root)!r} does not exist or is not a directory")
    stray = _files(root)
    if stray:
        raise DataError(f"{root}: expected one sub-folder per concept, found files at the top: "
                        f"{[p.name for p in stray[:3]]}")
    groups: list[tuple[str, str, list[Path]]] = []
    concepts = sorted(p for p in root.iterdir() if _visible(p) and p.is_dir())
    for cdir in concepts:
        files, variants = _files(cdir), sorted(p for p in cdir.iterdir() if _visible(p) and p.is_dir())
        if files and variants:
            raise DataError(f"{cdir}: holds both recordings and variant folders; put every recording of the concept "
                            "in a variant folder, or use no variant folders")
        for variant, vfiles in [(v.name, _files(v)) for v in variants] if variants else [(cdir.name, files)]:
            if not vfiles:
                raise DataError(f"{cdir / variant if variants else cdir}: no recordings")
            for f in vfiles:
                _check_suffix(f)
            groups.append((cdir.name, variant, vfiles))
    if len(concepts) < 2:
        raise DataError(f"{root}: found {len(concepts)} concept folder(s); concept learning needs at least two")
    return groups


def load_folder(root: str | Path, modality: str) -> Dataset:
    """Read ``root/<concept>/[<variant>/]<file>`` recordings as demonstrations of the modality ``modality``.

    Returns:
        A :class:`Dataset` sorted by concept, variant and file name; each demonstration has ``concept`` and
        ``variant`` from the folder names (``variant`` = the concept when there are no variant folders),
        ``signals = {modality: raw}`` and ``meta = {"path": file}``.

    Raises:
        ValueError: an unknown or non-perception modality.
        DataError: what :func:`scan_folder` and :func:`read_recording` raise.
    """
    m = modalities.get(modality)
    if m.kind != "perception":
        raise ValueError(f"modality {modality!r} is an effect channel; a folder run learns a perception modality "
                         f"({', '.join(modalities.names('perception'))})")
    demos = [Demonstration(concept=concept, variant=variant, subject="", signals={modality: read_recording(f)},
                           meta={"path": str(f)})
             for concept, variant, files in scan_folder(root) for f in files]
    return Dataset(demos, Path(root).name)
