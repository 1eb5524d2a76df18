"""Request payloads -> perception sequences, with the app's size limits.

A stroke is what the page's pointer events give: ``[T, 3]`` rows (u, v, t) with u, v in the 640 x 480 image
of the robot's camera (u right, v down) and t in milliseconds; the visual modality resamples it at 60 Hz and
takes the displacements {dx, dy} (Sec. V-A). A spoken word is a WAV file (PCM 8/16/32-bit or float, mono or
stereo) uploaded as bytes; the auditory modality takes its MFCCs (Sec. V-B). Every check here runs before the
learner sees anything, so a rejected request leaves the memory as it was.
"""

from __future__ import annotations

import modalities
import numpy as np
import torch
from modalities.auditory import read_wav

__all__ = ["PerceptionError", "MAX_POINTS", "MAX_STROKE_MS", "MAX_COORDINATE", "MAX_AUDIO_S", "MIN_SAMPLE_RATE",
           "MAX_SAMPLE_RATE", "MAX_WAV_BYTES", "stroke_sequence", "decode_wav", "speech_sequence"]

#: At most this many pointer samples in one stroke.
MAX_POINTS = 10_000
#: A stroke lasts at most 30 s (1800 frames at 60 Hz).
MAX_STROKE_MS = 30_000.0
#: |u|, |v| at most this many pixels (the image is 640 x 480; strokes may leave it a little).
MAX_COORDINATE = 10_000.0
#: At most 10 s of audio.
MAX_AUDIO_S = 10.0
MIN_SAMPLE_RATE = 8_000
MAX_SAMPLE_RATE = 48_000
#: 10 s of 48 kHz stereo float32, plus a generous header.
MAX_WAV_BYTES = int(MAX_AUDIO_S * MAX_SAMPLE_RATE) * 2 * 4 + 4096


class PerceptionError(ValueError):
    """A demonstration payload the app rejects (too large, non-finite, malformed); the message says why."""


def stroke_sequence(points) -> torch.Tensor:
    """Pointer samples ``[T, 3]`` (u px, v px, t ms) -> the visual perception sequence ``[T', 2]`` ({dx, dy}).

    Raises:
        PerceptionError: not a ``[T, 3]`` array of finite numbers, more than :data:`MAX_POINTS` samples,
            coordinates beyond :data:`MAX_COORDINATE`, timestamps not strictly increasing, a stroke longer
            than :data:`MAX_STROKE_MS`, or too short to give two frames.
    """
    try:
        a = np.asarray(points, dtype=np.float64)
    except (TypeError, ValueError):
        raise PerceptionError("stroke must be a list of [u, v, t] number triples") from None
    if a.ndim != 2 or a.shape[1] != 3:
        raise PerceptionError(f"stroke must have shape [T, 3] (u, v, t), got {list(a.shape)}")
    if a.shape[0] > MAX_POINTS:
        raise PerceptionError(f"stroke has {a.shape[0]} points; at most {MAX_POINTS} are accepted")
    if a.shape[0] < 3:
        raise PerceptionError(f"stroke has {a.shape[0]} point(s); draw a longer gesture (at least 3 points)")
    if not np.isfinite(a).all():
        raise PerceptionError("stroke contains NaN or infinite numbers")
    if np.abs(a[:, :2]).max() > MAX_COORDINATE:
        raise PerceptionError(f"stroke coordinates must lie within +-{MAX_COORDINATE:g} px")
    dt = np.diff(a[:, 2])
    if (dt <= 0).any():
        raise PerceptionError(f"stroke timestamps must increase strictly (sample {int(np.argmax(dt <= 0)) + 1})")
    if a[-1, 2] - a[0, 2] > MAX_STROKE_MS:
        raise PerceptionError(f"stroke lasts {(a[-1, 2] - a[0, 2]) / 1000:.1f} s; at most "
                              f"{MAX_STROKE_MS / 1000:g} s are accepted")
    try:
        return modalities.get("visual").extract(a)
    except ValueError as exc:
        raise PerceptionError(f"stroke: {exc}") from None


def decode_wav(data: bytes) -> tuple[np.ndarray, int]:
    """WAV bytes -> (mono waveform in [-1, 1] float64, sample rate); read from memory, never from a path.

    Raises:
        PerceptionError: not bytes, not a WAV file, too large, a sample rate outside [8, 48] kHz, more than
            :data:`MAX_AUDIO_S` seconds, more than 2 channels, non-finite samples or float samples outside
            [-1, 1] (:func:`modalities.auditory.read_wav`).
    """
    if not isinstance(data, (bytes, bytearray)):
        raise PerceptionError(f"audio must be the WAV file's bytes, got {type(data).__name__}")
    if len(data) == 0:
        raise PerceptionError("audio is empty")
    if len(data) > MAX_WAV_BYTES:
        raise PerceptionError(f"audio file is {len(data)} bytes; at most {MAX_WAV_BYTES} "
                              f"({MAX_AUDIO_S:g} s) are accepted")
    try:
        w, sr = read_wav(bytes(data), max_channels=2)  # the one WAV reader: mono float64 in [-1, 1]
    except ValueError as exc:
        raise PerceptionError(f"audio: {exc}") from None
    if not MIN_SAMPLE_RATE <= sr <= MAX_SAMPLE_RATE:
        raise PerceptionError(f"audio sample rate {sr} Hz is outside [{MIN_SAMPLE_RATE}, {MAX_SAMPLE_RATE}] Hz")
    if w.shape[0] / sr > MAX_AUDIO_S:
        raise PerceptionError(f"audio lasts {w.shape[0] / sr:.1f} s; at most {MAX_AUDIO_S:g} s are accepted")
    return w, int(sr)


def speech_sequence(data: bytes) -> torch.Tensor:
    """WAV bytes -> the auditory perception sequence ``[T, D]`` of the auditory modality (MFCCs, Sec. V-B).

    Raises:
        PerceptionError: a rejected file (see :func:`decode_wav`) or audio without speech.
    """
    waveform, sr = decode_wav(data)
    try:
        return modalities.get("auditory").extract((waveform, sr))
    except ValueError as exc:
        raise PerceptionError(f"audio: {exc}") from None
