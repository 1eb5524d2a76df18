"""Input checks shared by the extractors: every problem is a ValueError that names it."""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

_NOT_REAL = {"c": "complex", "b": "boolean", "U": "string", "S": "bytes"}
"""Array kinds that are not real numbers (NumPy ``dtype.kind``): refused instead of cast."""


def as_float_array(raw: Any, what: str, *, ndim: int | None = None, last_dim: int | tuple[int, ...] | None = None,
                   min_len: int = 1, allow_bool: bool = False) -> np.ndarray:
    """``raw`` (array-like or tensor) as a finite float64 array, checking dimensions and length.

    Complex, string and (unless ``allow_bool``) boolean input is refused: casting would drop the imaginary part or
    read text or truth values as samples.
    """
    try:
        if isinstance(raw, torch.Tensor):
            raw = raw.detach().cpu().numpy()
        src = raw if isinstance(raw, np.ndarray) else np.asarray(raw)
        kind = src.dtype.kind
        arr = None if kind in _NOT_REAL and not (kind == "b" and allow_bool) else np.asarray(src, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{what}: cannot be read as a numeric array ({exc})") from None
    if arr is None:
        raise ValueError(f"{what}: {_NOT_REAL[kind]} values (dtype {src.dtype}) are not accepted; expected real "
                         "numbers")
    if arr.size == 0:
        raise ValueError(f"{what}: empty input (shape {arr.shape})")
    if ndim is not None and arr.ndim != ndim:
        raise ValueError(f"{what}: expected a {ndim}-D array, got shape {arr.shape}")
    if last_dim is not None:
        allowed = (last_dim,) if isinstance(last_dim, int) else tuple(last_dim)
        if arr.shape[-1] not in allowed:
            raise ValueError(f"{what}: last dimension must be {' or '.join(map(str, allowed))}, got shape {arr.shape}")
    if not np.isfinite(arr).all():
        bad = "NaN" if np.isnan(arr).any() else "Inf"
        raise ValueError(f"{what}: contains {bad} values")
    if arr.shape[0] < min_len:
        raise ValueError(f"{what}: needs at least {min_len} samples along the first axis, got {arr.shape[0]}")
    return arr
