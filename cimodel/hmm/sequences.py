"""Input checks and padding of ragged batches: what every entry point of the engine does first.

A batch of ``N`` sequences of different lengths ``T_i`` travels as one padded tensor ``X [N, T_max, D]`` with
``lengths [N]``; the recursions mask the padding through ``lengths``.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

import torch
from torch import Tensor

__all__ = ["validate_sequences", "pad_sequences", "check_lengths", "sequence_weights", "split_lengths",
           "as_sequence_list"]


def validate_sequences(
    sequences: Sequence[Tensor] | Tensor,
    n_features: int | None = None,
    *,
    dtype: torch.dtype | None = None,
    device: torch.device | str | None = None,
    min_length: int = 1,
    name: str = "sequence {i}",
    min_length_reason: str = "a strict left-right path needs",
    check_finite: bool = True,
) -> list[Tensor]:
    """Return ``sequences`` as a list of 2-D float tensors, raising ``ValueError`` naming any problem.

    Accepts one ``[T, D]`` array/tensor, a ``[N, T, D]`` tensor, or a list of ``[T_i, D]`` arrays.

    Args:
        sequences: the input.
        n_features: expected frame dimension ``D`` (``None``: any, but the same for all).
        dtype, device: convert every sequence to these.
        min_length: shortest accepted sequence.
        name: how messages name a sequence (formatted with its index ``i``), e.g. ``"features[{i}]"``.
        min_length_reason: how messages explain ``min_length``.
        check_finite: look for NaN/Inf (``False`` only where the caller's compiled kernel checks the frames
            itself and validates again, to raise, when it finds one).

    Raises:
        ValueError: empty input, a sequence that is not 2-D, empty or too short, a wrong feature dimension,
            complex, NaN or Inf (or finite values beyond the range of ``dtype``).
        TypeError: None, or something that is not an array of numbers.
    """
    if sequences is None:
        raise TypeError("sequences is None; expected a [T, D] array/tensor or a list of them")
    if isinstance(sequences, Tensor) or hasattr(sequences, "__array__"):
        arr = _as_tensor(sequences, "the sequences")
        if arr.dim() == 2:
            sequences = [arr]
        elif arr.dim() == 3:
            sequences = list(arr.unbind(0))
        else:
            raise ValueError(f"expected a [T, D] sequence or a list of them, got a tensor of shape {tuple(arr.shape)}")
    sequences = list(sequences)
    if len(sequences) == 0:
        raise ValueError("no sequences given (empty list)")
    out: list[Tensor] = []
    given: list[Tensor] = []  # before the conversion to dtype: where a NaN/Inf came from, if one is found
    for i, s in enumerate(sequences):
        t = s if type(s) is Tensor and not s.is_complex() else _as_tensor(s, name.format(i=i))
        given.append(t)
        if (dtype is not None and t.dtype != dtype) or (device is not None and t.device != device):
            t = t.to(dtype=dtype or (t.dtype if t.is_floating_point() else torch.get_default_dtype()), device=device)
        if not t.is_floating_point():
            t = t.to(torch.get_default_dtype())
        if t.dim() == 1 and n_features == 1:
            t = t[:, None]
        if t.dim() != 2:
            raise ValueError(f"{name.format(i=i)} must be 2-D [T, D], got shape {tuple(t.shape)}")
        if t.shape[0] == 0:
            raise ValueError(f"{name.format(i=i)} is empty (zero frames)")
        if t.shape[0] < min_length:
            raise ValueError(
                f"{name.format(i=i)} has {t.shape[0]} frame(s), shorter than the {min_length} {min_length_reason}"
            )
        if n_features is not None and t.shape[1] != n_features:
            raise ValueError(f"{name.format(i=i)} has feature dimension {t.shape[1]}, expected {n_features}")
        out.append(t)
    d0 = out[0].shape[1]
    for i, t in enumerate(out):
        if t.shape[1] != d0:
            raise ValueError(f"{name.format(i=i)} has {t.shape[1]} features, {name.format(i=0)} has {d0}")
    if not check_finite:
        return out
    # one finiteness check for the whole batch (same dtype/device): the sum is finite when every frame is (finite
    # frames whose sum overflows are checked one by one, and pass); then locate the culprit
    same = all(t.dtype == out[0].dtype and t.device == out[0].device for t in out)
    if not same or not bool(torch.isfinite((out[0] if len(out) == 1 else torch.cat(out)).sum())):
        for i, t in enumerate(out):
            if not torch.isfinite(t).all():
                bad = (~torch.isfinite(t)).any(dim=1).nonzero().flatten()[:5].tolist()
                src = given[i]
                if src.is_floating_point() and src.dtype != t.dtype and bool(torch.isfinite(src).all()):
                    raise ValueError(f"{name.format(i=i)} has values up to {float(src.abs().max()):.3g}, beyond the "
                                     f"range of {str(t.dtype)[6:]} (max {torch.finfo(t.dtype).max:.3g}; frames "
                                     f"{bad}...)")
                raise ValueError(f"{name.format(i=i)} contains NaN or Inf (frames {bad}...)")
    return out


def _as_tensor(s: object, what: str) -> Tensor:
    """``torch.as_tensor(s)``; ``TypeError`` naming ``what`` for None, strings and other non-numeric input,
    ``ValueError`` for complex numbers (a Gaussian HMM models real frames)."""
    if s is None or isinstance(s, (str, bytes)):
        raise TypeError(f"{what} is a {type(s).__name__}, not an array of numbers")
    try:
        # arrays and nested lists via numpy, so Python floats stay float64 (torch.as_tensor would round to float32)
        t = s if isinstance(s, Tensor) else torch.as_tensor(np.asarray(s))
    except (TypeError, ValueError, RuntimeError) as exc:
        raise TypeError(f"{what} is not an array of numbers ({type(s).__name__}: {exc})") from None
    if t.is_complex():
        raise ValueError(f"{what} is complex ({t.dtype}); the frames must be real numbers")
    return t


def pad_sequences(sequences: Sequence[Tensor], *, pad_value: float = 0.0) -> tuple[Tensor, Tensor]:
    """Stack variable-length ``[T_i, D]`` tensors into ``X [N, T_max, D]`` and ``lengths [N]``.

    Padding frames repeat ``pad_value``; inference masks them out through ``lengths``.
    """
    if len(sequences) == 1:  # one long sequence (scoring, decoding): the fewest tensor operations
        s0 = sequences[0]
        return s0[None], torch.full((1,), s0.shape[0], dtype=torch.int64, device=s0.device)
    # through numpy: torch.tensor of a Python list costs several microseconds even for one sequence
    lengths = torch.from_numpy(np.fromiter((s.shape[0] for s in sequences), dtype=np.int64, count=len(sequences)))
    if sequences[0].device.type != "cpu":
        lengths = lengths.to(sequences[0].device)
    if all(s.shape[0] == sequences[0].shape[0] for s in sequences):  # nothing to pad: a plain stack is ~8x faster
        return torch.stack(list(sequences)), lengths
    X = torch.nn.utils.rnn.pad_sequence(list(sequences), batch_first=True, padding_value=pad_value)
    return X, lengths


def check_lengths(log_emission: Tensor, lengths: Tensor) -> Tensor:
    """``lengths`` as a long tensor of the batch shape of ``log_emission [..., T, K]``, each in ``[1, T]``.

    Raises:
        ValueError: a shape that does not match the batch, or a length outside ``[1, T]``.
    """
    batch = log_emission.shape[:-2]
    lengths = torch.as_tensor(lengths, device=log_emission.device).long()
    try:
        lengths = lengths.expand(batch) if lengths.dim() <= len(batch) else lengths
    except RuntimeError as exc:
        raise ValueError(f"lengths of shape {tuple(lengths.shape)} do not match the batch {tuple(batch)}") from exc
    if lengths.shape != batch:
        raise ValueError(f"lengths of shape {tuple(lengths.shape)} do not match the batch {tuple(batch)}")
    T = log_emission.shape[-2]
    if lengths.numel() and (lengths.min() < 1 or lengths.max() > T):
        raise ValueError(f"lengths must lie in [1, {T}] (padded length); got min {int(lengths.min())}, max {int(lengths.max())}")
    return lengths


def sequence_weights(weights: Sequence[float] | Tensor | None, n: int, dtype: torch.dtype,
                     device: torch.device | str | None) -> Tensor:
    """Per-sequence weights ``[n]`` (ones when ``None``).

    Raises:
        ValueError: not ``n`` of them, NaN/Inf or negative, or all zero.
        TypeError: not numbers.
    """
    if weights is None:
        return torch.ones(n, dtype=dtype, device=device)
    try:
        if isinstance(weights, (str, bytes)):
            raise TypeError
        w = torch.as_tensor(weights, dtype=dtype, device=device).reshape(-1)
    except (TypeError, ValueError, RuntimeError):
        raise TypeError(f"weights must be numbers, got {weights!r:.80}") from None
    if w.numel() != n:
        raise ValueError(f"got {w.numel()} weights for {n} sequences")
    if not torch.isfinite(w).all() or bool((w < 0).any()) or float(w.sum()) <= 0:
        raise ValueError("weights must be finite, non-negative and not all zero")
    return w


def split_lengths(x: Any, lengths: Sequence[int] | None) -> Any:
    """hmmlearn's ``(X, lengths)`` (concatenated sequences) as a list of sequences; ``x`` itself without lengths.

    Raises:
        ValueError: lengths that do not add up to the frames of ``x``.
    """
    if lengths is None:
        return x
    t = _as_tensor(x, "x") if not isinstance(x, Tensor) else x
    lengths = [int(v) for v in lengths]
    if sum(lengths) != t.shape[0] or min(lengths, default=1) < 1:
        raise ValueError(f"lengths {lengths} do not split {t.shape[0]} frames into non-empty sequences")
    return list(torch.split(t, lengths))


def as_sequence_list(x: Any) -> Any:
    """One ``[T, D]`` sequence as a list of one; lists and ``[N, T, D]`` tensors unchanged."""
    if isinstance(x, (list, tuple)):
        return x
    t = _as_tensor(x, "x")
    return [t] if t.dim() == 2 else t
