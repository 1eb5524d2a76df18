"""Drawing sequences from stacked HMMs (reproducible: random numbers come from a CPU generator)."""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from torch import Tensor

__all__ = ["sample_stacked", "default_generator"]


def default_generator(seed: int) -> torch.Generator:
    """A CPU generator seeded with ``seed``."""
    g = torch.Generator()
    g.manual_seed(seed)
    return g


def sample_stacked(params: Any, n: int, T: int, generator: torch.Generator, *,
                   currstate: Tensor | int | None = None) -> tuple[Tensor, Tensor]:
    """``n`` sequences of ``T`` frames from each of the ``M`` stacked models.

    Args:
        params: stacked parameters (their ``sample_emissions`` draws the frames of a state path).
        n, T: sequences per model and frames per sequence.
        generator: a CPU generator: results are reproducible on any device.
        currstate: the state of the first frame (hmmlearn's ``currstate``: continue a sampled path), one for
            all or ``[M]``; default: drawn from the start distribution.

    Returns:
        ``X [M, n, T, D]`` and the state paths ``[M, n, T]``.

    Raises:
        ValueError: ``T < 1``, ``n < 1`` or a ``currstate`` outside the states.
    """
    if T < 1 or n < 1:
        raise ValueError(f"need T >= 1 and n >= 1, got T={T}, n={n}")
    M, K = params.log_startprob.shape
    start = params.startprob.detach().cpu().double()
    trans = params.transmat.detach().cpu().double()
    states = torch.empty(M, n, T, dtype=torch.long)
    if currstate is None:
        probs = start[:, None, :].expand(M, n, K).reshape(M * n, K)
        s = torch.multinomial(probs, 1, generator=generator).reshape(M, n)
    else:
        s = torch.as_tensor(currstate, dtype=torch.long).reshape(-1, 1).expand(M, n).clone()
        if bool((s < 0).any()) or bool((s >= K).any()):
            raise ValueError(f"currstate must lie in [0, {K - 1}], got {torch.as_tensor(currstate).tolist()}")
    states[:, :, 0] = s
    if T > 1:
        _walk(states, s.reshape(M * n), trans.repeat_interleave(n, dim=0), generator)
    states_d = states.to(params.log_startprob.device)
    return params.sample_emissions(states_d, generator), states_d


_CHUNK = 1 << 20
"""Exponentials drawn at once (a chunk of frames of every row and state)."""


def _walk(states: Tensor, s: Tensor, trans: Tensor, generator: torch.Generator) -> None:
    """Fill ``states [M, n, T]`` from frame 1 on, each row's next state drawn from ``trans [M n, K, K]``.

    The same draws as ``torch.multinomial(trans[r, s_r], 1)`` frame after frame, whose one-sample path is
    ``argmax(p / q)`` with ``q`` standard exponentials, one per row and state: the exponentials of a chunk of
    frames come from one call (the generator's stream is the same), and the walk over frames runs on NumPy views
    (a few microseconds a frame instead of a multinomial call's tens).
    """
    R, K, T = trans.shape[0], trans.shape[-1], states.shape[-1]
    step = max(1, _CHUNK // (R * K))
    flat = states.view(R, T).numpy()
    p = trans.numpy()
    rows = np.arange(R)
    col = s.numpy()
    for t0 in range(1, T, step):
        q = torch.empty(min(step, T - t0), R, K, dtype=trans.dtype).exponential_(1, generator=generator).numpy()
        for c in range(q.shape[0]):
            col = (p[rows, col] / q[c]).argmax(1)
            flat[:, t0 + c] = col
