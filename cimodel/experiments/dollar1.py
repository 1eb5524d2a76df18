"""Real 2-D trajectories: the $1 unistroke gesture logs (Wobbrock, Wilson & Li, UIST 2007) as relational concepts.

Layout ``xml_logs/sNN/{slow,medium,fast}/<gesture><rep>.xml``; each file is UTF-8 with a byte-order mark and
holds ``<Point X= Y= T= />`` in time order (screen pixels of a 240x320 Pocket PC, y down; T in ms).
Cite the $1 paper when reporting results on these data.

Relational grouping (ours). Section III-A's relational concepts unify *perceptually different* demonstrations
that share a *function*. The 16 $1 gestures are pen commands and proofreading marks, so they are grouped by
what the mark asks for in an editing interface; each concept has 2-3 perceptually different variants, and
some look-alikes land in different concepts (caret vs. v, x vs. star) so that perception alone is not enough:

=============  ==========================================  ===============================================
concept        gestures (variants)                         shared function
=============  ==========================================  ===============================================
open-bracket   left_sq_bracket, left_curly_brace           open a group / start a selection
close-bracket  right_sq_bracket, right_curly_brace         close a group / end a selection
confirm        check, v                                    accept, tick off ("yes")
delete         x, delete_mark, pigtail                     strike out (the pigtail is the proofreader's dele)
enclose        circle, rectangle, triangle                 lasso a region to select it
point          caret, arrow                                insert or move here (a pointer to a position)
flag           star, question_mark                         mark for attention (important / query)
=============  ==========================================  ===============================================
"""
from __future__ import annotations

import re
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import Iterable

import numpy as np

from .data import Demonstration

__all__ = [
    "DOLLAR1_GESTURES", "DOLLAR1_CONCEPTS", "DOLLAR1_CONCEPT_NAMES", "DOLLAR1_SPEEDS", "DOLLAR1_SCREEN",
    "read_dollar1_xml", "load_dollar1", "dollar1_subject_folders", "default_dollar1_folder", "to_image_frame",
]

DOLLAR1_GESTURES: tuple[str, ...] = (
    "arrow", "caret", "check", "circle", "delete_mark", "left_curly_brace", "left_sq_bracket", "pigtail",
    "question_mark", "rectangle", "right_curly_brace", "right_sq_bracket", "star", "triangle", "v", "x",
)
DOLLAR1_CONCEPTS: dict[str, str] = {
    "left_sq_bracket": "open-bracket", "left_curly_brace": "open-bracket",
    "right_sq_bracket": "close-bracket", "right_curly_brace": "close-bracket",
    "check": "confirm", "v": "confirm",
    "x": "delete", "delete_mark": "delete", "pigtail": "delete",
    "circle": "enclose", "rectangle": "enclose", "triangle": "enclose",
    "caret": "point", "arrow": "point",
    "star": "flag", "question_mark": "flag",
}
DOLLAR1_CONCEPT_NAMES: tuple[str, ...] = tuple(dict.fromkeys(DOLLAR1_CONCEPTS.values()))
DOLLAR1_SPEEDS: tuple[str, ...] = ("slow", "medium", "fast")
DOLLAR1_SCREEN: tuple[int, int] = (240, 320)  # (width, height) of the Pocket PC screen in pixels

_FILE = re.compile(r"^(?P<gesture>[a-z_]+?)(?P<rep>[0-9]{2})\.xml$")
_SUBJECT = re.compile(r"^s[0-9]{2}$")


def read_dollar1_xml(path: str | Path) -> tuple[np.ndarray, np.ndarray, dict]:
    """Parse one $1 log file: ``(xy [T, 2] float64 pixels, timestamps_ms [T] from 0, attributes)``.

    Raises ValueError naming the file on unparsable XML, missing attributes, fewer than two points,
    non-finite values or timestamps that do not strictly increase.
    """
    path = Path(path)
    try:
        text = path.read_bytes().decode("utf-8-sig")   # strip the byte-order mark
        root = ET.fromstring(text)
    except (ET.ParseError, UnicodeDecodeError, OSError) as exc:
        raise ValueError(f"cannot parse $1 gesture log {str(path)!r}: {exc}") from exc
    if root.tag != "Gesture":
        raise ValueError(f"{str(path)!r}: root element is <{root.tag}>, expected <Gesture>")
    try:
        pts = np.array([[float(p.attrib["X"]), float(p.attrib["Y"]), float(p.attrib["T"])]
                        for p in root.iter("Point")], dtype=np.float64)
    except (KeyError, ValueError) as exc:
        raise ValueError(f"{str(path)!r}: a <Point> lacks a numeric X, Y or T ({exc})") from exc
    if len(pts) < 2:
        raise ValueError(f"{str(path)!r}: {len(pts)} points; at least 2 needed")
    if not np.all(np.isfinite(pts)):
        raise ValueError(f"{str(path)!r}: non-finite point values")
    t = pts[:, 2] - pts[0, 2]
    if np.any(np.diff(t) <= 0):
        raise ValueError(f"{str(path)!r}: timestamps do not strictly increase")
    return pts[:, :2].copy(), t, dict(root.attrib)


def to_image_frame(xy: np.ndarray, scale: float = 0.75) -> np.ndarray:
    """Map stylus pixels into the 640x480 camera frame: centred on (320, 240), one global scale.

    A single scale for every gesture keeps size differences between writers (the visual features are scale
    variant); with the default 0.75 the 320-px screen height fits the +-120 px drawing region.
    """
    xy = np.asarray(xy, dtype=np.float64)
    centre = (xy.min(0) + xy.max(0)) / 2
    return (xy - centre) * scale + np.array([320.0, 240.0])


def _check_filter(name: str, values: Iterable[str] | None, known: Iterable[str]) -> set[str] | None:
    if values is None:
        return None
    want, known = set(values), set(known)
    bad = sorted(want - known)
    if bad:
        raise ValueError(f"unknown {name} {bad}; known: {sorted(known)}")
    return want


def load_dollar1(
    folder: str | Path,
    gestures: Iterable[str] | None = None,
    subjects: Iterable[str] | None = None,
    speeds: Iterable[str] | None = None,
    image_frame: bool = False,
) -> list[Demonstration]:
    """Load $1 gesture logs as demonstrations of the relational concepts in :data:`DOLLAR1_CONCEPTS`.

    Args:
        folder: the data folder (holding ``xml_logs/``) or the ``xml_logs`` folder itself.
        gestures / subjects (``"s02"``...) / speeds: keep only these.
        image_frame: map trajectories into the 640x480 frame with :func:`to_image_frame`; otherwise they stay
            in stylus screen pixels (``meta["frame"]`` says which).

    Returns:
        Demonstrations sorted by subject, speed, gesture, rep: ``concept`` from the grouping, ``variant`` the
        gesture name, ``subject`` the writer (``"s02"``), ``trajectory`` [T, 2], ``timestamps_ms`` [T] from 0
        (irregular sampling), ``meta`` = {speed, rep, gesture, path, frame}.
    """
    logs, subject_dirs = dollar1_subject_folders(folder)
    want_g = _check_filter("gestures", gestures, DOLLAR1_GESTURES)
    want_v = _check_filter("speeds", speeds, DOLLAR1_SPEEDS)
    want_s = _check_filter("subjects", subjects, [p.name for p in subject_dirs])
    demos: list[Demonstration] = []
    for sdir in subject_dirs:
        if want_s is not None and sdir.name not in want_s:
            continue
        for speed in DOLLAR1_SPEEDS:
            if want_v is not None and speed not in want_v:
                continue
            vdir = sdir / speed
            if not vdir.is_dir():
                continue
            for p in sorted(vdir.glob("*.xml")):
                m = _FILE.match(p.name)
                if m is None or m["gesture"] not in DOLLAR1_CONCEPTS:
                    raise ValueError(f"unexpected file {str(p)!r} in a $1 log folder")
                gesture = m["gesture"]
                if want_g is not None and gesture not in want_g:
                    continue
                xy, t, attrs = read_dollar1_xml(p)
                if attrs.get("Speed", speed) != speed:
                    raise ValueError(f"{str(p)!r}: Speed={attrs.get('Speed')!r} disagrees with its folder")
                demos.append(Demonstration(
                    concept=DOLLAR1_CONCEPTS[gesture], variant=gesture, subject=sdir.name,
                    trajectory=to_image_frame(xy) if image_frame else xy, timestamps_ms=t,
                    meta={"speed": speed, "rep": int(m["rep"]), "gesture": gesture, "path": str(p),
                          "frame": "image640x480" if image_frame else "stylus240x320"},
                ))
    if not demos:
        raise ValueError(f"no $1 gesture files matched in {str(logs)!r} "
                         f"(gestures={gestures}, subjects={subjects}, speeds={speeds})")
    demos.sort(key=lambda d: (d.subject, DOLLAR1_SPEEDS.index(d.meta["speed"]), d.variant, d.meta["rep"]))
    return demos


def dollar1_subject_folders(folder: str | Path) -> tuple[Path, list[Path]]:
    """The ``xml_logs`` folder of a $1 data folder (or that folder itself) and its writer folders ``sNN``.

    Raises:
        ValueError: the folder does not exist or holds no writer folder.
    """
    folder = Path(folder)
    logs = folder / "xml_logs" if (folder / "xml_logs").is_dir() else folder
    if not logs.is_dir():
        raise ValueError(f"$1 folder {str(folder)!r} does not exist")
    subject_dirs = sorted(p for p in logs.iterdir() if p.is_dir() and _SUBJECT.match(p.name))
    if not subject_dirs:
        raise ValueError(f"no subject folders (sNN) in {str(logs)!r}: not a $1 xml_logs folder")
    return logs, subject_dirs


def default_dollar1_folder() -> Path | None:
    """``../shared/data/dollar1_unistroke`` beside the checkout, if it holds ``xml_logs/``; else None."""
    folder = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "dollar1_unistroke"
    return folder if (folder / "xml_logs").is_dir() else None
