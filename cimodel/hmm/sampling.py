"""Drawing sequences from stacked HMMs (reproducible: random numbers come from a CPU generator)."""

from __future__ import annotations

import functools
import os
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

    A strict left-right model (``log_endprob`` of the stack) ends in its last state: its paths are drawn from the
    chain conditioned on that end (each next state weighted by the chance of still reaching the end in the frames
    left, a backward pass over the transitions alone), so its samples are sequences it can explain. A stack without
    a strict model draws exactly as before; in a mixed stack the other models' rows are not weighted.

    Returns:
        ``X [M, n, T, D]`` and the state paths ``[M, n, T]``.

    Raises:
        ValueError: ``T < 1``, ``n < 1``, a ``currstate`` outside the states, a strict model that cannot reach
            its last state in ``T`` frames (from ``currstate``), or a draw larger than this machine's memory.
    """
    if T < 1 or n < 1:
        raise ValueError(f"need T >= 1 and n >= 1, got T={T}, n={n}")
    M, K = params.log_startprob.shape
    end = getattr(params, "log_endprob", None)
    _check_memory(M, n, T, K * (end is not None), params)
    start = params.startprob.detach().cpu().double()
    trans = params.transmat.detach().cpu().double()
    reach = None if end is None else _reach(trans, end.detach().cpu().double().exp(), T, getattr(params, "band", None))
    states = torch.empty(M, n, T, dtype=torch.long)
    if currstate is None:
        first = start if reach is None else start * reach[0]
        if reach is not None and not bool((first.sum(1) > 0).all()):
            raise ValueError(f"a strict model cannot reach its last state in {T} frames")
        probs = first[:, None, :].expand(M, n, K).reshape(M * n, K)
        s = torch.multinomial(probs, 1, generator=generator).reshape(M, n)
    else:
        s = _currstate(currstate, M).reshape(-1, 1).expand(M, n).clone()
        if bool((s < 0).any()) or bool((s >= K).any()):
            raise ValueError(f"currstate must lie in [0, {K - 1}], got {torch.as_tensor(currstate).tolist()}")
        if reach is not None and not bool((torch.gather(reach[0], 1, s) > 0).all()):
            raise ValueError(f"a strict model cannot reach its last state in {T} frames from currstate "
                             f"{torch.as_tensor(currstate).tolist()}")
    states[:, :, 0] = s
    if T > 1:
        _walk(states, s.reshape(M * n), trans.repeat_interleave(n, dim=0), generator,
              None if reach is None else reach.repeat_interleave(n, dim=1))
    states_d = states.to(params.log_startprob.device)
    return params.sample_emissions(states_d, generator), states_d


@functools.cache
def _physical_memory() -> int | None:
    """This machine's memory in bytes (None where the system does not say); asked once."""
    try:
        return int(os.sysconf("SC_PAGE_SIZE")) * int(os.sysconf("SC_PHYS_PAGES"))
    except (AttributeError, ValueError, OSError):
        return None


def _check_memory(M: int, n: int, T: int, K_end: int, params: Any) -> None:
    """Refuse a draw whose frames and state paths alone (a lower bound of what it allocates) would not fit in this
    machine's memory: torch would fail inside its allocator, or the system would kill the process. ``K_end``: the
    states of the end constraint's backward pass (0 for a stack without strict models)."""
    d = int(params.means.shape[-1])
    per_frame = 8 + d * params.means.element_size() + 8 * K_end
    need, have = M * n * T * per_frame, _physical_memory()
    if have is not None and need > have:
        raise ValueError(f"sampling {n} sequence(s) of {T} frames from {M} model(s) needs at least {need / 2**30:,.0f} GiB, "
                         f"more than this machine's {have / 2**30:,.0f} GiB of memory; ask for fewer or shorter sequences")


def _currstate(currstate: Any, M: int) -> Tensor:
    """``currstate`` as a long tensor of one state or ``M`` (one per model).

    Raises:
        ValueError: not integers (``1.5`` is no state), or neither one nor ``M`` of them.
    """
    try:
        t = torch.as_tensor(np.asarray(currstate) if not isinstance(currstate, Tensor) else currstate)
    except (TypeError, ValueError, RuntimeError):
        t = None
    if t is None or t.is_floating_point() or t.is_complex() or t.dtype == torch.bool:
        raise ValueError(f"currstate must be an int state index (or one per model), got {currstate!r}")
    if t.numel() not in (1, M):
        raise ValueError(f"currstate must be one state{f' or {M}, one per model' if M > 1 else ''}, got "
                         f"{t.numel()}: {t.tolist()}")
    return t.to(torch.long).reshape(-1)


_CHUNK = 1 << 20
"""Exponentials drawn at once (a chunk of frames of every row and state)."""


def _reach(trans: Tensor, end: Tensor, T: int, band: int | None) -> Tensor:
    """``[T, M, K]``: per frame t and state, the chance that the chain of ``trans [M, K, K]``, in that state at frame
    t, is in an allowed end state (``end [M, K]``, 1 / 0) at frame T - 1; exactly 1 for the models without an end
    constraint (every state allowed). ``band``: the stack's largest forward jump when every model is left-right, which
    takes the recursion along the ``band + 1`` diagonals instead of full products. No rescaling is needed: a strict
    model is left-right, so its last state is absorbing and keeps the chance 1."""
    A = trans.numpy()
    M, K = end.shape
    out = np.empty((T, M, K))
    out[T - 1] = end.numpy()
    if band is not None:
        diagonals = [np.ascontiguousarray(np.diagonal(A, j, 1, 2)) for j in range(min(band, K - 1) + 1)]
        for t in range(T - 2, -1, -1):
            r, b = out[t + 1], out[t]
            np.multiply(diagonals[0], r, out=b)
            for j in range(1, len(diagonals)):
                b[:, :K - j] += diagonals[j] * r[:, j:]
    else:
        for t in range(T - 2, -1, -1):
            out[t] = np.matmul(A, out[t + 1][..., None])[..., 0]
    out[:, (out[T - 1] == 1.0).all(1)] = 1.0  # the free models: no weight, not the row sums' rounding
    return torch.from_numpy(out)


def _walk(states: Tensor, s: Tensor, trans: Tensor, generator: torch.Generator, reach: Tensor | None = None) -> None:
    """Fill ``states [M, n, T]`` from frame 1 on, each row's next state drawn from ``trans [M n, K, K]``
    (weighted by ``reach [T, M n, K]``, :func:`_reach`, for strict models).

    The same draws as ``torch.multinomial(trans[r, s_r], 1)`` frame after frame, whose one-sample path is
    ``argmax(p / q)`` with ``q`` standard exponentials, one per row and state: the exponentials of a chunk of
    frames come from one call (the generator's stream is the same), and the walk over frames runs on NumPy views
    (a few microseconds a frame instead of a multinomial call's tens).
    """
    R, K, T = trans.shape[0], trans.shape[-1], states.shape[-1]
    step = max(1, _CHUNK // (R * K))
    flat = states.view(R, T).numpy()
    p = trans.numpy()
    w = None if reach is None else reach.numpy()
    rows = np.arange(R)
    col = s.numpy()
    for t0 in range(1, T, step):
        q = torch.empty(min(step, T - t0), R, K, dtype=trans.dtype).exponential_(1, generator=generator).numpy()
        for c in range(q.shape[0]):
            if w is None:
                col = (p[rows, col] / q[c]).argmax(1)
            else:
                col = (p[rows, col] * w[t0 + c] / q[c]).argmax(1)
            flat[:, t0 + c] = col
