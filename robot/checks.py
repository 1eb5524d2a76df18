"""Input checks shared by robot's modules: numeric arrays and real-valued parameters, with clear errors.

Every public function of ``robot`` turns its array arguments into tensors through :func:`as_float_tensor`
(:func:`as_finite_tensor` where NaN/Inf or another last dimension must be refused) and checks its scalar
options with :func:`check_real` / :func:`check_count`, so a string, a complex number, NaN or a negative
tolerance is rejected up front with a message naming the argument instead of failing deep inside torch.
"""

from __future__ import annotations

import math
import numbers
from typing import Any, Callable

import numpy as np
import torch
from torch import Tensor

__all__ = ["as_float_tensor", "as_finite_tensor", "check_real", "check_count", "instance_or_default"]


def as_float_tensor(x, what: str = "input", dtype: torch.dtype | None = None) -> Tensor:
    """Real numbers (tensor, array, nested list) -> a floating tensor.

    Args:
        x: the data; integer and boolean data become float64 (or ``dtype``).
        what: the argument's name, used in error messages.
        dtype: the floating dtype to cast to; ``None`` keeps a floating input's dtype.

    Returns:
        A floating-point tensor (not a copy when ``x`` already is one of the requested dtype).

    Raises:
        TypeError: ``x`` is not numeric (e.g. a string or ``None``) or is complex.
    """
    if isinstance(x, (str, bytes)) or x is None:
        raise TypeError(f"{what} must be real numbers (a tensor, array or nested list of floats), "
                        f"got {type(x).__name__} {x!r:.40}")
    try:
        # Python floats become float64 (torch.as_tensor alone would round them to float32 first)
        t = x if isinstance(x, Tensor) else torch.as_tensor(np.asarray(x))
    except (TypeError, ValueError, RuntimeError) as exc:
        raise TypeError(f"{what} must be real numbers (a tensor, array or nested list of floats), "
                        f"got {type(x).__name__}: {exc}") from None
    if t.is_complex():
        raise TypeError(f"{what} must be real numbers, got complex values ({t.dtype})")
    if not t.is_floating_point():
        t = t.to(torch.float64 if dtype is None else dtype)
    return t if dtype is None else t.to(dtype)


def as_finite_tensor(x, what: str = "input", dtype: torch.dtype | None = None, *,
                     last_dim: int | None = None) -> Tensor:
    """:func:`as_float_tensor`, then the shape ``[..., last_dim]`` (when given) and finiteness checked.

    Raises:
        TypeError: as :func:`as_float_tensor`.
        ValueError: another last dimension, or NaN/Inf.
    """
    t = as_float_tensor(x, what, dtype)
    if last_dim is not None and t.shape[-1:] != (last_dim,):
        raise ValueError(f"{what} must have shape [..., {last_dim}], got {tuple(t.shape)}")
    if not torch.isfinite(t).all():
        raise ValueError(f"{what} must be finite, got NaN or Inf")
    return t


def check_real(name: str, value, *, low: float | None = None, high: float | None = None,
               low_open: bool = False, high_open: bool = False) -> float:
    """A finite real parameter inside [low, high] (or open ends) -> ``float(value)``.

    Args:
        name: the parameter's name, used in error messages.
        value: the value; booleans and non-numbers are rejected.
        low, high: bounds (``None``: unbounded on that side).
        low_open, high_open: exclude the bound itself.

    Raises:
        ValueError: ``value`` is not a finite real number in the range.
    """
    if isinstance(value, bool) or not isinstance(value, (numbers.Real, Tensor)) or (
            isinstance(value, Tensor) and (value.numel() != 1 or value.is_complex())):
        raise ValueError(f"{name} must be a real number, got {type(value).__name__} {value!r:.40}")
    v = float(value)
    lo_ok = low is None or (v > low if low_open else v >= low)
    hi_ok = high is None or (v < high if high_open else v <= high)
    if not (math.isfinite(v) and lo_ok and hi_ok):
        lo = "-inf" if low is None else f"{low:g}"
        hi = "inf" if high is None else f"{high:g}"
        rng = f"{'(' if low_open or low is None else '['}{lo}, {hi}{')' if high_open or high is None else ']'}"
        raise ValueError(f"{name} must be a finite number in {rng}, got {value!r}")
    return v


def check_count(name: str, value, minimum: int = 1) -> int:
    """An integer parameter ``>= minimum`` -> ``int(value)``.

    Raises:
        ValueError: ``value`` is a bool, not an integer, or below ``minimum``.
    """
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or int(value) < minimum:
        raise ValueError(f"{name} must be an integer >= {minimum}, got {value!r}")
    return int(value)


def instance_or_default(name: str, value: Any, kind: type, default: Callable[[], Any]) -> Any:
    """``value``, or ``default()`` when it is None; anything that is not a ``kind`` raises ``TypeError`` naming
    ``name`` (e.g. a string given as the drawing plane)."""
    if value is None:
        return default()
    if not isinstance(value, kind):
        raise TypeError(f"{name} must be a robot.{kind.__name__} (or None for the default {name}), got "
                        f"{type(value).__name__} {value!r:.60}")
    return value
