"""Visual modality (paper Sec. V-A): hand trajectory in the image -> relative displacements {dx, dy}.

Raw inputs accepted by :func:`extract`:

* video frames — an array ``[T, H, W, 3]`` (uint8, BGR as OpenCV delivers them), a list of ``[H, W, 3]``
  frames, or a path to a video file read with ``cv2.VideoCapture``; the hand is tracked with
  :func:`track_hand` (skin or colour segmentation + blob tracking that bridges a few frames without a detection);
* an already extracted trajectory ``[T, 2]`` in image pixels (u right, v down);
* an irregularly sampled trajectory ``[T, 3]`` = (u, v, t in ms), resampled to ``rate_hz`` (:func:`resample`),
  e.g. the $1 unistroke stylus logs (:func:`read_unistroke`);

and the perception sequence is :func:`displacements` of the trajectory, ``[T-1, 2]``.  Displacements make the
features invariant to translations of the hand in the image, not to scale (as the paper notes).
"""

from __future__ import annotations

import os
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import Any, NamedTuple, Sequence

import cv2
import numpy as np
import torch
from scipy.interpolate import CubicSpline
from scipy.signal import savgol_filter

from cimodel.hmm.checks import check_int, check_real

from ._checks import as_float_array

__all__ = [
    "DEFAULT_RATE_HZ",
    "MAX_RESAMPLED_FRAMES",
    "SKIN_YCRCB_LOWER",
    "SKIN_YCRCB_UPPER",
    "Track",
    "track_hand",
    "read_video",
    "render_trajectory_video",
    "resample",
    "displacements",
    "read_unistroke",
    "extract",
]

DEFAULT_RATE_HZ: float = 60.0
"""Default resampling rate of ``[T, 3]`` timestamped input (the $1 stylus logs are sampled at ~70 Hz median)."""

MAX_RESAMPLED_FRAMES: int = 1_000_000
"""Most frames :func:`resample` returns (4.6 hours at 60 Hz, 16 MB): a longer span is a unit or rate mistake."""

SKIN_YCRCB_LOWER = (0, 133, 77)
SKIN_YCRCB_UPPER = (255, 173, 127)
"""Classic YCrCb skin box (Chai & Ngan 1999): Cr in [133, 173], Cb in [77, 127]."""

_HAND_BGR = (105, 145, 215)  # a skin tone inside the YCrCb box above


class Track(NamedTuple):
    """Result of :func:`track_hand`: blob centroids ``xy [T, 2]`` (pixels) and ``detected [T]`` (bool)."""

    xy: np.ndarray
    detected: np.ndarray


# --------------------------------------------------------------------------------------------------- frames
def read_video(path: str | os.PathLike) -> np.ndarray:
    """All frames of a video file as ``[T, H, W, 3]`` uint8 BGR (``cv2.VideoCapture``)."""
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"video file not found: {path}")
    cap = cv2.VideoCapture(str(path))
    try:
        if not cap.isOpened():
            raise ValueError(f"cannot open video file {path} with OpenCV")
        frames = []
        while True:
            ok, frame = cap.read()
            if not ok:
                break
            frames.append(frame)
    finally:
        cap.release()
    if not frames:
        raise ValueError(f"video file {path} has no readable frames")
    return np.stack(frames)


def _as_frames(frames: Any) -> np.ndarray | Sequence[np.ndarray]:
    if isinstance(frames, (str, os.PathLike)):
        frames = read_video(frames)
    if isinstance(frames, np.ndarray):
        if frames.ndim != 4 or frames.shape[-1] != 3:
            raise ValueError(f"frames: expected [T, H, W, 3] colour frames, got shape {frames.shape}")
        seq: Sequence[np.ndarray] = frames
    elif isinstance(frames, (list, tuple)):
        seq = frames
    else:
        raise ValueError(f"frames: expected an array, a list of frames or a video path, got {type(frames).__name__}")
    if len(seq) == 0:
        raise ValueError("frames: empty sequence")
    shape = None
    for i, f in enumerate(seq):
        if not isinstance(f, np.ndarray) or f.ndim != 3 or f.shape[-1] != 3:
            raise ValueError(f"frames: frame {i} is not an [H, W, 3] array")
        if f.dtype != np.uint8:
            raise ValueError(f"frames: frame {i} has dtype {f.dtype}; expected uint8 BGR images")
        if shape is None:
            shape = f.shape
        elif f.shape != shape:
            raise ValueError(f"frames: frame {i} has shape {f.shape}, frame 0 has {shape}")
    return seq


def _segment(frame: np.ndarray, segmentation: str, lower: Any, upper: Any, kernel: np.ndarray) -> np.ndarray:
    if segmentation == "skin":
        mask = cv2.inRange(cv2.cvtColor(frame, cv2.COLOR_BGR2YCrCb), np.array(lower, np.uint8),
                           np.array(upper, np.uint8))
    else:  # "color": HSV box
        mask = cv2.inRange(cv2.cvtColor(frame, cv2.COLOR_BGR2HSV), np.array(lower, np.uint8),
                           np.array(upper, np.uint8))
    mask = cv2.morphologyEx(mask, cv2.MORPH_OPEN, kernel)
    return cv2.morphologyEx(mask, cv2.MORPH_CLOSE, kernel)


def track_hand(frames: Any, *, segmentation: str = "skin", lower: Sequence[int] | None = None,
               upper: Sequence[int] | None = None, min_area: int = 40, max_missing: int = 5,
               max_jump_px: float | None = 80.0, kernel_size: int = 3,
               interpolation: str = "cubic") -> Track:
    """Track the hand blob through video frames; returns its centroid per frame and a detection mask.

    Each frame is segmented — ``segmentation="skin"`` (YCrCb box, default :data:`SKIN_YCRCB_LOWER`..
    :data:`SKIN_YCRCB_UPPER`) or ``"color"`` (HSV box ``lower``..``upper``, required) — cleaned with a
    morphological open/close, and split into connected blobs of at least ``min_area`` pixels.  The blob whose
    centroid is nearest the constant-velocity prediction (within ``max_jump_px``) is the hand; on the first
    frames, the largest blob.  Frames without a detection (hand hidden, motion blur) are bridged: interior gaps
    by interpolation through the detections (``interpolation="cubic"`` spline or ``"linear"``), a gap at the
    start or end by constant-velocity prediction.  More than ``max_missing`` consecutive missing frames, or no
    detection at all, raise ValueError.
    """
    seq = _as_frames(frames)
    if segmentation == "skin":
        lower = SKIN_YCRCB_LOWER if lower is None else lower
        upper = SKIN_YCRCB_UPPER if upper is None else upper
    elif segmentation == "color":
        if lower is None or upper is None:
            raise ValueError("track_hand: segmentation='color' needs HSV bounds lower=(h, s, v) and upper=(h, s, v)")
    else:
        raise ValueError(f"track_hand: segmentation must be 'skin' or 'color', got {segmentation!r}")
    if interpolation not in ("cubic", "linear"):
        raise ValueError(f"track_hand: interpolation must be 'cubic' or 'linear', got {interpolation!r}")
    if max_missing < 0 or min_area < 1:
        raise ValueError("track_hand: max_missing must be >= 0 and min_area >= 1")
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (kernel_size, kernel_size))

    T = len(seq)
    xy = np.full((T, 2), np.nan)
    detected = np.zeros(T, dtype=bool)
    last: list[tuple[int, np.ndarray]] = []  # the last two detections (frame index, centroid)
    run = 0
    for t, frame in enumerate(seq):
        mask = _segment(frame, segmentation, lower, upper, kernel)
        n, _, stats, cents = cv2.connectedComponentsWithStats(mask, connectivity=8)
        idx = [i for i in range(1, n) if stats[i, cv2.CC_STAT_AREA] >= min_area]
        choice = None
        if idx:
            if last:
                if len(last) == 2:
                    (t0, p0), (t1, p1) = last
                    pred = p1 + (p1 - p0) * (t - t1) / (t1 - t0)
                else:
                    pred = last[-1][1]
                d = [float(np.linalg.norm(cents[i] - pred)) for i in idx]
                j = int(np.argmin(d))
                if max_jump_px is None or d[j] <= max_jump_px * (1 + run):
                    choice = idx[j]
            else:
                choice = max(idx, key=lambda i: stats[i, cv2.CC_STAT_AREA])
        if choice is None:
            run += 1
            if run > max_missing:
                raise ValueError(f"track_hand: hand not detected in {run} consecutive frames "
                                 f"(from frame {t - run + 1}); max_missing={max_missing}")
            continue
        run = 0
        xy[t] = cents[choice]
        detected[t] = True
        last = (last + [(t, xy[t].copy())])[-2:]

    hits = np.flatnonzero(detected)
    if hits.size == 0:
        raise ValueError("track_hand: the hand was not detected in any frame")
    if run > max_missing:  # pragma: no cover - raised in the loop already
        raise ValueError("track_hand: hand lost at the end")
    miss = np.flatnonzero(~detected)
    inner = miss[(miss > hits[0]) & (miss < hits[-1])]
    if inner.size:
        if interpolation == "cubic" and hits.size >= 4:
            xy[inner] = CubicSpline(hits, xy[hits], axis=0)(inner)
        else:
            for k in range(2):
                xy[inner, k] = np.interp(inner, hits, xy[hits, k])
    if hits[0] > 0:  # leading gap: predict backwards with the first velocity
        if hits[0] > max_missing:
            raise ValueError(f"track_hand: hand not detected in the first {hits[0]} frames; max_missing={max_missing}")
        v = (xy[hits[1]] - xy[hits[0]]) / (hits[1] - hits[0]) if hits.size > 1 else np.zeros(2)
        for t in range(hits[0]):
            xy[t] = xy[hits[0]] - v * (hits[0] - t)
    if hits[-1] < T - 1:  # trailing gap: constant-velocity prediction
        v = (xy[hits[-1]] - xy[hits[-2]]) / (hits[-1] - hits[-2]) if hits.size > 1 else np.zeros(2)
        for t in range(hits[-1] + 1, T):
            xy[t] = xy[hits[-1]] + v * (t - hits[-1])
    return Track(xy=xy, detected=detected)


def render_trajectory_video(xy: Any, size: tuple[int, int] = (480, 640), *, radius: int = 14,
                            hidden: Sequence[int] | np.ndarray | None = None, seed: int = 0,
                            n_clutter: int = 14, noise_std: float = 4.0,
                            hand_bgr: tuple[int, int, int] = _HAND_BGR) -> np.ndarray:
    """Render a skin-coloured hand blob following ``xy [T, 2]`` (pixels) on a cluttered background.

    Returns ``[T, H, W, 3]`` uint8 BGR frames (``size = (H, W)``).  The blob is a shaded ellipse whose centroid is
    ``xy[t]``; the background is a fixed random arrangement of non-skin (grey, green, blue) shapes plus per-frame
    Gaussian pixel noise.  Frames listed in ``hidden`` (indices or a boolean mask) show no hand, to test that the
    tracker bridges missed detections.  For tests and the experiments' ``--video`` option.
    """
    pts = as_float_array(xy, "render_trajectory_video: xy", ndim=2, last_dim=2)
    H, W = int(size[0]), int(size[1])
    if H < 8 or W < 8:
        raise ValueError(f"render_trajectory_video: frame size {size} too small")
    T = pts.shape[0]
    hide = np.zeros(T, dtype=bool)
    if hidden is not None:
        h = np.asarray(hidden)
        if h.dtype == bool:
            if h.shape != (T,):
                raise ValueError(f"render_trajectory_video: boolean hidden mask must have shape ({T},)")
            hide = h.copy()
        elif h.size:
            if (h < 0).any() or (h >= T).any():
                raise ValueError("render_trajectory_video: hidden frame index out of range")
            hide[h.astype(int)] = True
    rng = np.random.default_rng(seed)
    bg = np.empty((H, W, 3), np.uint8)
    bg[:] = (rng.integers(90, 140),) * 3
    palette = [(120, 120, 120), (60, 150, 60), (170, 110, 40), (200, 200, 200), (90, 60, 30), (40, 40, 40),
               (150, 170, 90)]
    for _ in range(n_clutter):
        col = tuple(int(c) for c in palette[rng.integers(len(palette))])
        cx, cy = int(rng.integers(0, W)), int(rng.integers(0, H))
        if rng.random() < 0.5:
            w, h2 = int(rng.integers(15, W // 5 + 16)), int(rng.integers(15, H // 5 + 16))
            cv2.rectangle(bg, (cx, cy), (cx + w, cy + h2), col, -1)
        else:
            cv2.circle(bg, (cx, cy), int(rng.integers(8, max(9, min(H, W) // 8))), col, -1)
    frames = np.empty((T, H, W, 3), np.uint8)
    hand = np.array(hand_bgr, np.float32)
    ry, rx = int(np.ceil(radius * 1.3)) + 2, radius + 2
    for t in range(T):
        img = bg.astype(np.float32)
        if not hide[t]:
            u, v = pts[t]
            x0, x1 = max(int(np.floor(u)) - rx, 0), min(int(np.ceil(u)) + rx + 1, W)
            y0, y1 = max(int(np.floor(v)) - ry, 0), min(int(np.ceil(v)) + ry + 1, H)
            if x0 < x1 and y0 < y1:
                layer = np.zeros((y1 - y0, x1 - x0), np.uint8)
                c = (int(round((u - x0) * 16)), int(round((v - y0) * 16)))
                cv2.ellipse(layer, c, (int(radius * 16), int(radius * 1.3 * 16)), 0, 0, 360, 255, -1,
                            cv2.LINE_AA, shift=4)
                alpha = layer.astype(np.float32)[..., None] / 255.0
                roi = img[y0:y1, x0:x1]
                img[y0:y1, x0:x1] = roi * (1 - alpha) + hand * alpha
        img += rng.standard_normal((H, W, 3), dtype=np.float32) * np.float32(noise_std)
        frames[t] = np.clip(img, 0, 255).astype(np.uint8)
    return frames


# ------------------------------------------------------------------------------------------- trajectories
def resample(xyt: Any, rate_hz: float = DEFAULT_RATE_HZ) -> np.ndarray:
    """Irregular samples ``[T, 3]`` = (u, v, t in ms, strictly increasing) -> ``[T', 2]`` at ``rate_hz``.

    Linear interpolation at ``t0 + k / rate_hz`` for every ``k`` with the instant inside the recording.

    Raises:
        ValueError: bad samples or rate, or more than :data:`MAX_RESAMPLED_FRAMES` output frames (checked before
            anything is allocated).
    """
    a = as_float_array(xyt, "resample: xyt", ndim=2, last_dim=3, min_len=2)
    check_real("resample: rate_hz", rate_hz, low=0, strict=True)
    t = a[:, 2]
    if (np.diff(t) <= 0).any():
        raise ValueError("resample: timestamps must be strictly increasing")
    step = 1000.0 / rate_hz
    frames = np.floor((t[-1] - t[0]) / step + 1e-9) + 1
    if not frames <= MAX_RESAMPLED_FRAMES:
        raise ValueError(f"resample: {(t[-1] - t[0]) / 1000:.6g} s at {rate_hz:g} Hz would give {frames:.6g} frames, "
                         f"more than the maximum of {MAX_RESAMPLED_FRAMES} (timestamps not in ms, or a wrong rate?)")
    n = int(frames)
    tq = t[0] + step * np.arange(n)
    return np.stack([np.interp(tq, t, a[:, 0]), np.interp(tq, t, a[:, 1])], axis=1)


def displacements(xy: Any) -> np.ndarray:
    """Relative displacements ``{dx, dy}`` of a trajectory ``[T, 2]`` -> ``[T-1, 2]`` (paper Sec. V-A)."""
    a = as_float_array(xy, "displacements: xy", ndim=2, last_dim=2, min_len=2)
    return np.diff(a, axis=0)


def read_unistroke(path: str | os.PathLike) -> np.ndarray:
    """One $1 unistroke gesture log (Wobbrock et al. 2007 XML, UTF-8 with BOM) -> ``[T, 3]`` (x, y, t in ms)."""
    path = Path(path)
    try:
        root = ET.fromstring(path.read_text(encoding="utf-8-sig"))
    except (OSError, UnicodeDecodeError, ET.ParseError) as exc:
        raise ValueError(f"read_unistroke: cannot parse {path}: {exc}") from None
    if root.tag != "Gesture":
        raise ValueError(f"read_unistroke: {path} has root <{root.tag}>, expected <Gesture>")
    try:
        pts = [(float(p.attrib["X"]), float(p.attrib["Y"]), float(p.attrib["T"])) for p in root.iter("Point")]
    except (KeyError, ValueError) as exc:
        raise ValueError(f"read_unistroke: {path} has a malformed <Point>: {exc}") from None
    return as_float_array(pts, f"read_unistroke: points of {path}", ndim=2, last_dim=3, min_len=2)


def trajectory(raw: Any, *, rate_hz: float = DEFAULT_RATE_HZ, **track_kwargs: Any) -> np.ndarray:
    """Any accepted raw visual input -> hand trajectory ``[T, 2]`` in image pixels (see the module docstring).

    ``track_kwargs`` go to :func:`track_hand` and apply to video input only; given with a trajectory or stylus
    input (where nothing would read them, e.g. a misspelt ``smoothing``) they raise ValueError.
    """
    path = isinstance(raw, (str, os.PathLike))
    if (path and Path(raw).suffix.lower() != ".xml") or (isinstance(raw, np.ndarray) and raw.ndim == 4) \
            or (isinstance(raw, (list, tuple)) and raw and isinstance(raw[0], np.ndarray) and raw[0].ndim == 3):
        return track_hand(raw, **track_kwargs).xy
    if track_kwargs:
        raise ValueError(f"visual input: options {sorted(track_kwargs)} do not apply to a trajectory (tracker "
                         "options apply to video input only; misspelt?)")
    a = read_unistroke(raw) if path else as_float_array(raw, "visual input", ndim=2, last_dim=(2, 3))
    return resample(a, rate_hz) if a.shape[1] == 3 else a


DEFAULT_SMOOTHING = 7
"""Savitzky-Golay window (frames) applied to the hand path before differencing (0 or 1: none)."""


def smooth_path(xy: np.ndarray, window: int = DEFAULT_SMOOTHING, order: int = 2) -> np.ndarray:
    """Savitzky-Golay smoothing of a trajectory ``[T, 2]`` along time (window shrunk for short paths).

    Tracker jitter of a few pixels per frame is of the size of the hand's displacement per frame, so
    differencing a raw track gives {dx, dy} dominated by noise; a short polynomial smoother (as trackers
    commonly apply) keeps the motion and removes most of the jitter.
    """
    w = min(int(window), xy.shape[0] - (1 - xy.shape[0] % 2))  # odd and <= T
    if w <= order + 1:
        return xy
    return savgol_filter(xy, w, order, axis=0, mode="interp")


def extract(raw: Any, *, rate_hz: float = DEFAULT_RATE_HZ, smoothing: int = DEFAULT_SMOOTHING,
            **track_kwargs: Any) -> torch.Tensor:
    """Visual perception sequence ``{dx, dy}`` ``[T-1, 2]`` (float64) from frames, a video, or a trajectory.

    The hand path is smoothed over ``smoothing`` frames (Savitzky-Golay, order 2; 0 disables) before the
    displacements are taken. Needs at least 3 trajectory points so that the sequence has at least 2 frames.
    """
    check_int("smoothing", smoothing, low=0)
    xy = trajectory(raw, rate_hz=rate_hz, **track_kwargs)
    if xy.shape[0] < 3:
        raise ValueError(f"visual input: trajectory has {xy.shape[0]} point(s); at least 3 are needed "
                         f"(after resampling at {rate_hz} Hz for timestamped input)")
    if smoothing > 1:
        xy = smooth_path(np.asarray(xy, dtype=np.float64), int(smoothing))
    return torch.from_numpy(displacements(xy))
