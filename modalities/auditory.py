"""Auditory modality (paper Sec. V-B): speech -> the first MFCCs per frame.

The paper extracts 13 Mel-frequency cepstral coefficients per speech frame and keeps the first four.  Here:

* :func:`read_wav` reads a WAV file (a path, bytes or a file object) with ``scipy.io.wavfile`` (not
  ``torchaudio.load``, which needs torchcodec/ffmpeg) into a mono float waveform in [-1, 1] at its own sample
  rate; it is the one WAV reader (the teaching app decodes uploads with it too);
* :func:`trim_silence` removes leading and trailing silence by frame energy: frames (``frame_ms`` long, every
  ``hop_ms``) whose RMS level is more than ``top_db`` dB below the loudest frame's are silent; the waveform is
  cut to the span from the first to the last non-silent frame (pauses inside the utterance are kept);
* :func:`mfcc` removes the waveform's mean (a DC offset), scales the trimmed utterance to a fixed level
  (:data:`LEVEL_DBFS`) and computes ``torchaudio.transforms.MFCC`` with frames of ``frame_ms`` every ``hop_ms`` at any
  sample rate: window and hop in samples follow from the rate; ``n_fft`` equals the window, so the FFT bins
  are ``1000 / frame_ms`` Hz apart at every rate; no centring or padding, so ``T = 1 + (N - win) // hop``;
  a periodic Hann window scaled to unit sum (so a sinusoid's power, hence the coefficients, do not depend on
  the sample rate); ``n_mels`` HTK mel filters up to ``f_max`` (:data:`F_MAX`, 4 kHz, by default, so that
  recordings at every rate from 8 kHz up give the same features); dB log-mel energies
  (``top_db=80``); an orthonormal DCT-II; coefficients c0..c(keep-1) are kept;
* :func:`extract`, the modality's extractor, keeps c0..c9 (:data:`KEEP`; the paper's four are
  :data:`PAPER_FEATURES`), subtracts their mean over the utterance and appends their deltas.
"""

from __future__ import annotations

import io
import math
import numbers
import os
import warnings
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np
import torch
from scipy.io import wavfile

from cimodel.hmm.checks import check_bool, check_int, check_real

from ._checks import as_float_array

__all__ = ["read_wav", "frame_signal_db", "trim_silence", "mfcc", "extract", "n_features", "KEEP", "DELTA_WIDTH",
           "PAPER_FEATURES", "MIN_SAMPLE_RATE", "MIN_SPEECH_DBFS", "F_MAX", "LEVEL_DBFS"]

MIN_SAMPLE_RATE = 4000
"""Hz. Below it the spectrum ends under 2 kHz, short of the first two formants that tell speech sounds apart, and
the mel filters of a 25 ms frame hold (almost) no FFT bins: the MFCCs would be zeros. FSDD is recorded at 8 kHz."""
F_MAX = 4000.0
"""Hz: the mel filters' upper edge by default. It is FSDD's Nyquist frequency (8 kHz recordings) and the top of the
telephone band, so a recording at 8, 16, 44.1 or 48 kHz gives the same features and a learner trained on one rate
recognises the others. With the filters up to each recording's own Nyquist frequency (``f_max=None``, this module's
default before), a learner trained on FSDD recognised the same test recordings resampled to 16 / 44.1 / 48 kHz at
0.47 / 0.36 / 0.38 instead of 0.97 (fsdd-2spk-A and B, folds 1-2, seed 0; benchmarks/README.md, "Recordings at other
sample rates and levels"). FSDD's own features do not change: at 8 kHz the two are the same filters."""
LEVEL_DBFS = -30.0
"""dB full scale: the level (standard deviation of the silence-trimmed waveform) every utterance is scaled to before
its MFCCs, about FSDD's median (-30.5 dBFS; its recordings lie between -52 and -19). The dB log-mel energies have an
absolute floor (``AmplitudeToDB``'s ``amin``), so without it a quiet recording's coefficients differ from a loud
one's: a learner trained on FSDD recognised its test recordings 30 dB quieter at 0.869 instead of 0.956, and at
0.969 at every gain from -30 to 0 dB with it (fsdd-2spk-A and B, folds 1-2, seed 0; benchmarks/README.md,
"Recordings at other sample rates and levels"). On FSDD itself it moved the learner by -0.002 on average (10 better,
11 worse of 30 split-seed pairs). ``level_dbfs=None``: as recorded (the paper's reading, :data:`PAPER_FEATURES`)."""
KEEP = 10
"""MFCCs kept per frame by default (c0..c9, with their deltas: 20 features). The paper keeps the first four and
says nothing of deltas (Sec. V-B; :data:`PAPER_FEATURES`). Four coefficients hold too little of the spectrum to
tell the digits of several speakers apart: on FSDD's four speakers (fsdd-mixed, seed 0; benchmarks/README.md, "The
auditory features") batch perceptual HMMs reach 0.795 with c0..c3, 0.890 with c0..c9 and 0.929 with their slopes
too, and the incremental learner follows them (0.810, 0.900, 0.938)."""
DELTA_WIDTH = 3
"""Frames over which :func:`extract` measures each coefficient's slope (``compute_deltas``' ``win_length``)."""
PAPER_FEATURES: dict[str, Any] = {"keep": 4, "deltas": False, "level_dbfs": None, "remove_dc": False}
""":func:`extract`'s options as Sec. V-B reads: the first four of 13 MFCCs of the recording as it is, nothing more."""
MIN_SPEECH_DBFS = -80.0
"""dB full scale. A waveform whose level, once its mean (DC) is removed, is below this holds no speech energy
(a constant or near-constant signal); its MFCCs would be numerical noise."""


def read_wav(source: str | os.PathLike | bytes | bytearray | BinaryIO, *,
             max_channels: int | None = None) -> tuple[np.ndarray, int]:
    """WAV file -> ``(waveform [N] float64 in [-1, 1], sample_rate)``; multi-channel audio is averaged to mono.

    Args:
        source: a path, the file's bytes, or a binary file object (read from memory, never from a path).
        max_channels: refuse audio with more channels.

    Raises:
        ValueError: no such file, not a readable WAV file, too many channels, no samples, NaN/Inf samples, or
            float samples outside [-1, 1] (the full scale of a float WAV).
    """
    if isinstance(source, (bytes, bytearray)):
        name, handle = "WAV data", io.BytesIO(bytes(source))
    elif hasattr(source, "read"):
        name, handle = "WAV data", source
    else:
        path = Path(source)
        if not path.is_file():
            raise ValueError(f"WAV file not found: {path}")
        name, handle = f"WAV file {path}", str(path)
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", wavfile.WavFileWarning)
            sr, data = wavfile.read(handle)
    except Exception as exc:  # scipy raises ValueError, struct.error, EOFError... on malformed files
        raise ValueError(f"cannot read {name}: not a readable WAV file ({type(exc).__name__}: {exc})") from None
    for w in caught:  # scipy skips unknown or broken chunks after the data ("skipping it", "ignoring it"): harmless
        if not issubclass(w.category, wavfile.WavFileWarning):
            warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)
        elif not str(w.message).rstrip(".").endswith(("skipping it", "ignoring it")):
            raise ValueError(f"cannot read {name}: the file is truncated ({w.message})")
    if max_channels is not None and data.ndim == 2 and data.shape[1] > max_channels:
        raise ValueError(f"{name} has {data.shape[1]} channels; at most {max_channels} are accepted")
    if data.dtype == np.uint8:
        x = (data.astype(np.float64) - 128.0) / 128.0
    elif np.issubdtype(data.dtype, np.integer):
        x = data.astype(np.float64) / float(-np.iinfo(data.dtype).min)
    else:
        x = data.astype(np.float64)
    if x.ndim == 2:
        x = x.mean(axis=1)
    if x.size == 0:
        raise ValueError(f"{name} has no samples")
    if not np.isfinite(x).all():
        raise ValueError(f"{name} contains NaN or Inf samples")
    peak = float(np.abs(x).max())
    if peak > 1.0:
        raise ValueError(f"{name} has float samples up to {peak:.3g}; a float WAV holds samples in [-1, 1]")
    return x, int(sr)


def _check_waveform(waveform: Any, sample_rate: Any) -> tuple[np.ndarray, int]:
    x = as_float_array(waveform, "waveform")
    if x.ndim == 2 and 1 in x.shape:
        x = x.reshape(-1)
    if x.ndim != 1:
        raise ValueError(f"waveform: expected a mono 1-D signal, got shape {x.shape}")
    check_real("sample_rate (Hz)", sample_rate, low=0, strict=True, whole=True)
    if sample_rate < MIN_SAMPLE_RATE:
        raise ValueError(f"sample_rate {sample_rate:g} Hz is below the {MIN_SAMPLE_RATE} Hz a speech recording needs "
                         "(wrong rate passed, or not audio?)")
    return x, int(sample_rate)


def _frame_params(sample_rate: int, frame_ms: float, hop_ms: float) -> tuple[int, int]:
    check_real("frame_ms", frame_ms, low=0, strict=True)
    check_real("hop_ms", hop_ms, low=0, strict=True)
    win_f, hop_f = sample_rate * frame_ms / 1000.0, sample_rate * hop_ms / 1000.0
    if not (math.isfinite(win_f) and math.isfinite(hop_f)):
        raise ValueError(f"frame of {frame_ms} ms / hop of {hop_ms} ms is too long at {sample_rate} Hz")
    win, hop = int(round(win_f)), int(round(hop_f))
    if win < 2 or hop < 1:
        raise ValueError(f"frame of {frame_ms} ms / hop of {hop_ms} ms is too short at {sample_rate} Hz")
    return win, hop


def frame_signal_db(x: np.ndarray, win: int, hop: int) -> np.ndarray:
    """RMS level (dB) of frames of ``win`` samples every ``hop`` samples (no padding)."""
    n = 1 + (x.size - win) // hop
    idx = np.arange(win)[None, :] + hop * np.arange(n)[:, None]
    rms = np.sqrt(np.mean(x[idx] ** 2, axis=1))
    return 20.0 * np.log10(np.maximum(rms, 1e-12))


def trim_silence(waveform: Any, sample_rate: int, *, top_db: float = 35.0, frame_ms: float = 25.0,
                 hop_ms: float = 10.0) -> np.ndarray:
    """Cut leading/trailing silence: keep from the first to the last frame within ``top_db`` dB of the loudest.

    Raises ValueError for a silent (all-zero) or shorter-than-one-frame signal.
    """
    x, sr = _check_waveform(waveform, sample_rate)
    win, hop = _frame_params(sr, frame_ms, hop_ms)
    check_real("top_db", top_db, low=0)
    if x.size < win:
        raise ValueError(f"waveform of {x.size} samples is shorter than one {frame_ms} ms frame ({win} samples)")
    if not np.any(x != 0):
        raise ValueError("waveform is silent (all samples are zero)")
    db = frame_signal_db(x, win, hop)
    loud = np.flatnonzero(db >= db.max() - top_db)
    return x[loud[0] * hop: loud[-1] * hop + win]


def mfcc(waveform: Any, sample_rate: int, n_mfcc: int = 13, keep: int = KEEP, frame_ms: float = 25.0,
         hop_ms: float = 10.0, trim_silence: bool = True, *, n_mels: int = 26, f_min: float = 0.0,
         f_max: float | None = F_MAX, top_db: float = 35.0, level_dbfs: float | None = LEVEL_DBFS,
         remove_dc: bool = True) -> torch.Tensor:
    """MFCC perception sequence ``[T, keep]`` (float64) of a mono waveform at any sample rate (Sec. V-B).

    ``trim_silence`` applies :func:`trim_silence` (``top_db`` below the loudest frame) first.  Fewer than two
    frames after trimming raise ValueError. ``f_min`` / ``f_max``: the band of the mel filters (Hz); an ``f_max``
    above the recording's Nyquist frequency ends there (a recording under 8 kHz holds less than :data:`F_MAX`);
    None: the Nyquist frequency of each recording (wideband, so the features then depend on the sample rate).
    ``level_dbfs``: scale the trimmed waveform to this level first (:data:`LEVEL_DBFS`), so the features do not
    depend on the recording's gain; None: as recorded. ``remove_dc``: subtract the waveform's mean before anything
    else. A DC offset (some microphones and sound cards have one) otherwise adds energy to the lowest mel filter
    and keeps silent frames from being trimmed. A learner trained on FSDD recognised test recordings with an offset
    of 0.3 / 1 times their standard deviation at 0.944 / 0.944 without it and 0.969 / 0.969 with it (fsdd-2spk-A and
    B, folds 1-2, seed 0). On FSDD itself, some of whose recordings have an offset (up to 0.23 standard deviations),
    it moved RBCIL by +0.005 (17 better, 7 worse of 30 split-seed pairs) and the batch HMMs by +0.003
    (benchmarks/README.md, "Recordings at other sample rates and levels").
    """
    import torchaudio  # lazy: only the auditory path needs it

    x, sr = _check_waveform(waveform, sample_rate)
    for value, name in ((keep, "keep"), (n_mfcc, "n_mfcc"), (n_mels, "n_mels")):
        check_int(name, value, low=1)
    check_bool("trim_silence", trim_silence)
    check_bool("remove_dc", remove_dc)
    constant = False
    if remove_dc:
        centred = x - x.mean()
        constant = bool(x.any()) and not centred.any()  # a DC offset only: nothing left to trim or hear
        x = centred
    if not (1 <= keep <= n_mfcc <= n_mels):
        raise ValueError(f"need 1 <= keep <= n_mfcc <= n_mels, got keep={keep}, n_mfcc={n_mfcc}, n_mels={n_mels}")
    win, hop = _frame_params(sr, frame_ms, hop_ms)
    if trim_silence:
        if constant:
            raise ValueError("waveform has no speech energy: it is constant (a DC offset only)")
        x = globals()["trim_silence"](x, sr, top_db=top_db, frame_ms=frame_ms, hop_ms=hop_ms)
    if x.size < win + hop:
        raise ValueError(f"waveform gives fewer than 2 frames of {frame_ms} ms every {hop_ms} ms "
                         f"({x.size} samples at {sr} Hz)")
    level = 20.0 * np.log10(max(float(np.std(x)), 1e-300))
    if level < MIN_SPEECH_DBFS:
        raise ValueError(f"waveform has no speech energy: {level:.0f} dBFS once its mean (DC) is removed, below "
                         f"{MIN_SPEECH_DBFS:.0f} dBFS (a constant signal?)")
    if level_dbfs is not None:
        target = check_real("level_dbfs", level_dbfs)
        if not -120.0 <= target <= 0.0:
            raise ValueError(f"level_dbfs must be between -120 and 0 dB full scale, got {level_dbfs!r}")
        x = x * (10.0 ** (target / 20.0) / float(np.std(x)))
    check_real("f_min", f_min, low=0)
    f_max = sr / 2.0 if f_max is None else min(check_real("f_max", f_max, low=0), sr / 2.0)
    if not (0 <= f_min < f_max <= sr / 2.0):
        raise ValueError(f"need 0 <= f_min < f_max <= sample_rate/2, got f_min={f_min}, f_max={f_max}, sr={sr}")
    n_fft = win
    transform = torchaudio.transforms.MFCC(
        sample_rate=sr, n_mfcc=n_mfcc, dct_type=2, norm="ortho", log_mels=False,
        melkwargs=dict(n_fft=n_fft, win_length=win, hop_length=hop, f_min=f_min, f_max=f_max, n_mels=n_mels,
                       center=False, normalized=False, window_fn=_unit_sum_hann, power=2.0,
                       mel_scale="htk", norm=None),
    ).to(torch.float64)
    feats = transform(torch.from_numpy(x))  # [n_mfcc, T]
    return feats[:keep].T.contiguous()


def _unit_sum_hann(n: int, **kwargs: Any) -> torch.Tensor:
    w = torch.hann_window(n, **kwargs)
    return w / w.sum()


def extract(raw: Any, *, keep: int = KEEP, cmn: bool = True, deltas: bool = True, delta_width: int = DELTA_WIDTH,
            **kwargs: Any) -> torch.Tensor:
    """Auditory perception sequence ``[T, keep]`` (``[T, 2 keep]`` with ``deltas``) from a WAV path or a
    ``(waveform, sample_rate)`` tuple.

    ``keep``: MFCCs c0..c(keep-1) per frame; the paper keeps four (:data:`PAPER_FEATURES`), we keep ten, see
    :data:`KEEP`. ``cmn``: cepstral mean normalisation (each coefficient minus its mean over the utterance), the
    standard removal of speaker and channel offsets; the paper does not say whether it normalised. Measured on
    FSDD (4 speakers, paper's counts, fold 1 of 5, 5-state HMMs, four MFCCs): RBCIL accuracy 0.45 without,
    0.62 with; batch perceptual HMMs 0.74 / 0.79. ``cmn=False`` gives the plain MFCCs of :func:`mfcc`.
    ``deltas``: append each coefficient's slope over ``delta_width`` frames
    (``torchaudio.functional.compute_deltas``, edges replicated), the usual companion of MFCCs in speech HMMs;
    see :data:`KEEP` for what they gain.
    """
    if isinstance(raw, (str, os.PathLike)):
        x, sr = read_wav(raw)
    elif isinstance(raw, tuple) and len(raw) == 2:
        x, sr = raw
    else:
        raise ValueError("auditory input: expected a WAV path or a (waveform, sample_rate) tuple, "
                         f"got {type(raw).__name__}")
    check_bool("deltas", deltas)
    check_bool("cmn", cmn)
    if isinstance(delta_width, bool) or not isinstance(delta_width, numbers.Integral) or delta_width < 3 \
            or delta_width % 2 == 0:
        raise ValueError(f"delta_width must be an odd whole number of frames >= 3, got {delta_width!r}")
    feats = mfcc(x, sr, keep=keep, **kwargs)
    if cmn:
        feats = feats - feats.mean(0, keepdim=True)
    if not deltas:
        return feats
    import torchaudio.functional as taf  # lazy, as in mfcc

    slopes = taf.compute_deltas(feats.T.contiguous(), win_length=int(delta_width)).T
    return torch.cat([feats, slopes], dim=1).contiguous()


def n_features(keep: int = KEEP, deltas: bool = True, **options: Any) -> int:
    """The dimension of :func:`extract`'s sequences for these options (the others, e.g. ``level_dbfs``, do not change
    it)."""
    return keep * (2 if deltas else 1)
