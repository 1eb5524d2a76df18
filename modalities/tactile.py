"""Tactile effect for EBCIL (paper Sec. VI, Table IV): a caress on Nao's head touch sensor.

The Love concept's effect is the third agent caressing the robot's head sensor.  A *caress* is modelled as a
short sustained pressure: a pressure signal in [0, 1] that stays above ``threshold`` for between
``min_duration_s`` and ``max_duration_s``; a tap (tens of milliseconds) or sensor noise is not a caress.
:func:`caress_signal`, :func:`tap_signal` and :func:`noise_signal` synthesise test signals.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from scipy.signal import medfilt

from ._checks import as_float_array

__all__ = ["DEFAULT_RATE_HZ", "caress_signal", "tap_signal", "noise_signal", "TouchEffectRecognizer", "extract"]

DEFAULT_RATE_HZ = 50.0


def _check_rng_rate(rng: Any, rate_hz: float) -> None:
    if not isinstance(rng, np.random.Generator):
        raise ValueError("rng must be a numpy.random.Generator (np.random.default_rng(seed))")
    if not (np.isfinite(rate_hz) and rate_hz > 0):
        raise ValueError(f"rate_hz must be positive, got {rate_hz!r}")


def _pad(core: np.ndarray, rng: np.random.Generator, rate_hz: float, pad_s: float, noise: float) -> np.ndarray:
    n = int(round(pad_s * rate_hz))
    x = np.concatenate([np.zeros(n), core, np.zeros(n)])
    return np.clip(x + rng.normal(0.0, noise, x.size), 0.0, 1.0)


def caress_signal(rng: np.random.Generator, duration_s: float | None = None, rate_hz: float = DEFAULT_RATE_HZ, *,
                  pad_s: float = 0.5, noise: float = 0.02) -> np.ndarray:
    """A caress: ramp up, sustained stroking pressure for ``duration_s`` (default U(0.8, 2.0) s), ramp down."""
    _check_rng_rate(rng, rate_hz)
    d = float(rng.uniform(0.8, 2.0)) if duration_s is None else float(duration_s)
    if not d > 0:
        raise ValueError(f"duration_s must be positive, got {duration_s!r}")
    t = np.arange(int(round(d * rate_hz))) / rate_hz
    ramp = np.clip(np.minimum(t, d - t) / 0.15, 0.0, 1.0)
    level = rng.uniform(0.4, 0.8) + 0.1 * np.sin(2 * np.pi * rng.uniform(1.0, 3.0) * t + rng.uniform(0, 2 * np.pi))
    return _pad(ramp * level, rng, rate_hz, pad_s, noise)


def tap_signal(rng: np.random.Generator, rate_hz: float = DEFAULT_RATE_HZ, *, pad_s: float = 0.5,
               noise: float = 0.02) -> np.ndarray:
    """A tap: a brief (40–120 ms) pressure spike."""
    _check_rng_rate(rng, rate_hz)
    n = max(1, int(round(rng.uniform(0.04, 0.12) * rate_hz)))
    return _pad(np.full(n, rng.uniform(0.5, 1.0)), rng, rate_hz, pad_s, noise)


def noise_signal(rng: np.random.Generator, duration_s: float = 2.0, rate_hz: float = DEFAULT_RATE_HZ, *,
                 noise: float = 0.03, n_glitches: int = 3) -> np.ndarray:
    """Sensor noise without contact: small Gaussian noise plus a few one-sample glitches."""
    _check_rng_rate(rng, rate_hz)
    x = np.abs(rng.normal(0.0, noise, int(round(duration_s * rate_hz))))
    if x.size == 0:
        raise ValueError("duration_s too short for one sample")
    x[rng.integers(0, x.size, n_glitches)] = rng.uniform(0.3, 1.0, n_glitches)
    return np.clip(x, 0.0, 1.0)


class TouchEffectRecognizer:
    """Recognise a caress in a head-sensor pressure signal ``[T]`` sampled at ``rate_hz``.

    The signal is median-filtered over ``median_s`` (removing one-sample glitches), then the longest run above
    ``threshold`` is measured: a run lasting ``min_duration_s``..``max_duration_s`` is a caress (``label``).
    """

    def __init__(self, rate_hz: float = DEFAULT_RATE_HZ, threshold: float = 0.2, min_duration_s: float = 0.4,
                 max_duration_s: float = 5.0, median_s: float = 0.1, label: str = "caress"):
        if not (rate_hz > 0 and 0 < threshold < 1 and 0 < min_duration_s < max_duration_s and median_s >= 0):
            raise ValueError("need rate_hz > 0, 0 < threshold < 1, 0 < min_duration_s < max_duration_s, "
                             "median_s >= 0")
        self.rate_hz, self.threshold, self.label = float(rate_hz), float(threshold), label
        self.min_duration_s, self.max_duration_s, self.median_s = float(min_duration_s), float(max_duration_s), \
            float(median_s)

    def contact_duration(self, signal: Any) -> float:
        """Seconds of the longest filtered run above ``threshold``."""
        x = as_float_array(signal, "touch signal", ndim=1, allow_bool=True)
        k = int(round(self.median_s * self.rate_hz)) | 1
        if k > 1 and x.size >= k:
            x = medfilt(x, k)
        above = np.concatenate([[False], x > self.threshold, [False]])
        edges = np.flatnonzero(np.diff(above.astype(np.int8)))
        runs = edges[1::2] - edges[0::2]
        return float(runs.max()) / self.rate_hz if runs.size else 0.0

    def recognize(self, signal: Any) -> str | None:
        """``label`` ("caress") if the signal holds a caress, else None."""
        d = self.contact_duration(signal)
        return self.label if self.min_duration_s <= d <= self.max_duration_s else None

    __call__ = recognize


def extract(raw: Any) -> torch.Tensor:
    """Touch perception ``[T, 1]``: the pressure signal itself, validated (an on/off sensor's booleans as 0/1)."""
    return torch.from_numpy(as_float_array(raw, "touch signal", ndim=1, allow_bool=True).reshape(-1, 1).copy())
