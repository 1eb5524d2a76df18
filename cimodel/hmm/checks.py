"""Argument checks of the engine's public entry points: one checker per kind of setting, shared by the
constructors and the methods that override their settings (``fit``, ``absorb``, ``sample``, :func:`fit_models`).

They run once per call, never per frame or per EM iteration. Settings raise ``ValueError`` naming the argument
and the bad value (the constructors' convention); a generator of the wrong kind raises ``TypeError``.
"""

from __future__ import annotations

import math
import numbers
import reprlib
from typing import Any

import numpy as np
import torch
from torch import Tensor

__all__ = ["SEED_RANGE", "KMEANS_SEEDS", "check_int", "check_real", "check_tol", "check_seed", "check_bool", "check_positive",
           "check_prior", "check_generator", "kmeans_seed"]

SEED_RANGE = (-(2**63), 2**63 - 1)  # what a file stores (a signed 64-bit int) and torch's generators accept
KMEANS_SEEDS = 2**32  # numpy's RandomState (scipy's k-means) takes seeds in [0, 2**32)


def _is_int(v: Any) -> bool:
    return type(v) is int or isinstance(v, numbers.Integral) and not isinstance(v, (bool, np.bool_))


def _is_real(v: Any) -> bool:
    return type(v) in (float, int) or isinstance(v, numbers.Real) and not isinstance(v, (bool, np.bool_))


def check_int(name: str, v: Any, low: int | None = None) -> int:
    """``v`` as an int ``>= low`` (Python or NumPy integers; no bools, floats or strings)."""
    if not _is_int(v) or (low is not None and v < low):
        raise ValueError(f"{name} must be an int" + ("" if low is None else f" >= {low}") + f", got {reprlib.repr(v)}")
    return int(v)


def check_real(name: str, v: Any, *, low: float | None = None, strict: bool = False, whole: bool = False) -> float:
    """``v`` as a finite float (a Python/NumPy number, not a bool, or a one-element real tensor), ``>= low``
    (``> low`` with ``strict``), a whole number with ``whole``."""
    if isinstance(v, Tensor) and v.numel() == 1 and not v.is_complex() and v.dtype != torch.bool:
        v = v.item()
    try:
        x = float(v) if _is_real(v) else math.nan
    except OverflowError:  # an int beyond float's range
        x = math.nan
    if not math.isfinite(x) or (low is not None and (x <= low if strict else x < low)) \
            or (whole and not x.is_integer()):
        kind = "whole number" if whole else "number"
        if low == 0 and strict:
            bound = f"a positive finite {kind}"
        else:
            bound = f"a finite {kind}" + ("" if low is None else f" {'>' if strict else '>='} {low:g}")
        raise ValueError(f"{name} must be {bound}, got {reprlib.repr(v)}")
    return x


def check_tol(v: Any) -> float:
    """``tol`` as a float: any number but NaN (``-inf``: never stop early)."""
    if not _is_real(v) or math.isnan(v):
        raise ValueError(f"tol must be a number, got {v!r}")
    return float(v)


def check_seed(v: Any) -> int:
    """``seed`` as an int in :data:`SEED_RANGE` (what a saved model's file can hold)."""
    if not _is_int(v) or not SEED_RANGE[0] <= v <= SEED_RANGE[1]:
        raise ValueError(f"seed must be an int in [-2**63, 2**63 - 1], got {v!r}")
    return int(v)


def check_bool(name: str, v: Any) -> bool:
    """``v`` as a bool (Python or NumPy; not a truthy string or number)."""
    if not isinstance(v, (bool, np.bool_)):
        raise ValueError(f"{name} must be True or False, got {reprlib.repr(v)}")
    return bool(v)


def check_positive(name: str, v: Any) -> float:
    """A positive finite number (:func:`check_real` above 0)."""
    return check_real(name, v, low=0, strict=True)


def check_prior(name: str, value: Any, shape: tuple[int, ...], minimum: float | None = None) -> None:
    """A MAP prior: a finite number, or an array of them broadcasting to its parameter's ``shape``, each
    ``>= minimum`` if given. The value itself is kept as given (only checked)."""
    if _is_real(value):  # the common case, without building an array
        if not math.isfinite(value) or (minimum is not None and value < minimum):
            raise ValueError(f"{name} must be a finite number{'' if minimum is None else f' >= {minimum:g}'}, "
                             f"got {value!r}")
        return
    try:
        if isinstance(value, (str, bytes)):
            raise TypeError
        a = value.detach().cpu().double().numpy() if isinstance(value, Tensor) else np.asarray(value, np.float64)
    except (TypeError, ValueError, RuntimeError):
        raise ValueError(f"{name} must be a number or an array of numbers, got {value!r:.80}") from None
    try:
        ok_shape = np.broadcast_shapes(a.shape, shape) == shape
    except ValueError:
        ok_shape = False
    if not ok_shape:
        raise ValueError(f"{name} of shape {a.shape} does not broadcast to {shape}")
    if not np.isfinite(a).all():
        raise ValueError(f"{name} contains NaN or Inf")
    if minimum is not None and a.size and float(a.min()) < minimum:
        raise ValueError(f"{name} must be >= {minimum:g}, got a value {float(a.min()):g}")


def check_generator(generator: Any) -> None:
    """``None`` or a CPU ``torch.Generator`` (sampling draws its random numbers on the CPU)."""
    if generator is not None and not (isinstance(generator, torch.Generator) and generator.device.type == "cpu"):
        what = f"a generator on {generator.device}" if isinstance(generator, torch.Generator) else \
            type(generator).__name__
        raise TypeError(f"generator must be a CPU torch.Generator or None, got {what}")


def kmeans_seed(seed: int) -> int:
    """A model's seed (any int in :data:`SEED_RANGE`) as a seed of scipy's k-means: itself in
    ``[0, 2**32)``, else reduced modulo ``2**32``."""
    return seed % KMEANS_SEEDS
