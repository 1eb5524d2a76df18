"""The generalised trajectory of an HMM: its mean observation path under expected state durations, the
deterministic gesture a prototype regenerates (Sec. IV-D, recall)."""

from __future__ import annotations

import numpy as np
import torch
from torch import Tensor

__all__ = ["generalized_trajectory"]


def _apportion(shares: Tensor, total: int) -> Tensor:
    """Integer frame counts >= 1 summing to ``total`` (largest remainder); zero-length states allowed
    only when ``total`` is smaller than the number of states."""
    base = torch.floor(shares).long()
    rem = total - int(base.sum())
    if rem > 0:
        order = torch.argsort(shares - base, descending=True)
        base[order[:rem]] += 1
    return base


@torch.no_grad()
def generalized_trajectory(log_transmat: Tensor, log_startprob: Tensor, means: Tensor, T: int | None = None, *,
                           interpolate: bool = False) -> Tensor:
    """Deterministic generalised trajectory ``[T, D]``: the mean observation path under expected state durations.

    States are visited along the most probable chain from the most probable start state
    (``0, 1, ..., K-1`` for a left-right model), each for its expected duration ``1 / (1 - a_kk)`` frames
    (the absorbing last state of a left-right model takes the mean duration of the others).

    Args:
        log_transmat, log_startprob: the chain, ``[K, K]`` and ``[K]``.
        means: ``[K, D]`` the observation mean of each state.
        T: rescale the durations to ``T`` frames in total (default: their rounded sum).
        interpolate: join the state means linearly instead of holding them.

    Raises:
        ValueError: a length below 1.
    """
    A = log_transmat.exp()
    K, D = means.shape
    order = [int(log_startprob.argmax())]
    while True:
        row = A[order[-1]].clone()
        row[order] = -1.0
        nxt = int(row.argmax())
        if row[nxt] <= 1e-12 or len(order) == K:
            break
        order.append(nxt)
    stay = torch.stack([A[k, k] for k in order])
    dur = 1.0 / (1.0 - stay).clamp_min(1e-3)
    absorbing = stay > 1 - 1e-6
    if absorbing.any():
        fill = dur[~absorbing].mean() if (~absorbing).any() else torch.tensor(1.0, dtype=dur.dtype)
        dur = torch.where(absorbing, fill, dur)
    total = int(round(float(dur.sum()))) if T is None else int(T)
    if total < 1:
        raise ValueError(f"trajectory length must be >= 1, got {total}")
    frames = _apportion(dur / dur.sum() * total, total)
    means = means.detach()[order]
    if not interpolate:
        return torch.repeat_interleave(means, frames.to(means.device), dim=0)
    centres = torch.cumsum(frames, 0).to(means.dtype) - frames.to(means.dtype) / 2.0
    t = torch.arange(total, dtype=means.dtype) + 0.5
    out = torch.empty(total, D, dtype=means.dtype)
    for d in range(D):
        out[:, d] = torch.from_numpy(np.interp(t.numpy(), centres.numpy(), means[:, d].cpu().numpy()))
    return out.to(means.device)
