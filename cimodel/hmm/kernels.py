"""The compiled per-frame recursions (``cimodel/hmm/_kernels.c``) behind a PyTorch face, with a switch.

``pip install -e .`` builds the C extension when a compiler is available; without it (or with the environment
variable ``CIMODEL_KERNELS=0``, or :func:`set_enabled` ``(False)``) every caller runs its PyTorch recursion
instead, with the same results. The kernels run on CPU float64 tensors; each pair's result comes with a flag
saying whether the underflow bound vouches for it (flagged pairs are recomputed exactly by the caller).
"""

from __future__ import annotations

import os

import torch
from torch import Tensor

try:  # optional compiled extension, built by `pip install -e .` (see pyproject.toml)
    from . import _kernels
except ImportError:  # no compiler at install time: the PyTorch recursions serve
    _kernels = None

__all__ = ["available", "set_enabled", "usable", "forward", "forward_backward", "viterbi", "forward_log",
           "forward_backward_log"]

_enabled = _kernels is not None and os.environ.get("CIMODEL_KERNELS", "1") != "0"
_F64 = torch.float64
EPS = torch.finfo(torch.float64).eps


def available() -> bool:
    """Whether the compiled recursions are built and switched on."""
    return _enabled


def set_enabled(flag: bool) -> bool:
    """Switch the compiled recursions on or off (e.g. to compare with the PyTorch path); returns the old state.

    Raises:
        RuntimeError: switching on when the extension was not built.
    """
    global _enabled
    if flag and _kernels is None:
        raise RuntimeError("cimodel.hmm._kernels is not built (pip install -e . with a C compiler)")
    old, _enabled = _enabled, bool(flag)
    return old


def usable(*tensors: Tensor | None) -> bool:
    """The kernels apply: switched on, CPU tensors, no autograd graph to keep."""
    if not _enabled:
        return False
    for t in tensors:
        if t is not None and (t.device.type != "cpu" or (t.requires_grad and torch.is_grad_enabled())):
            return False
    return True


def _c(t: Tensor, dtype: torch.dtype = _F64) -> Tensor:
    return t.to(dtype).contiguous()


def _ptr(t: Tensor | None) -> int:
    return 0 if t is None else t.data_ptr()


def forward(b: Tensor, lengths: Tensor, start: Tensor, trans: Tensor, model: Tensor, end: Tensor | None,
            limit: float, tol: float = EPS) -> tuple[Tensor, Tensor]:
    """Scaled forward pass of ``P`` pairs.

    Args:
        b: ``[P, T, K]`` emission probabilities divided by each frame's best state.
        lengths: ``[P]``; start ``[M, K]``, trans ``[M, K, K]``, end ``[M, K]`` or ``None`` (probabilities);
        model: ``[P]`` index of each pair's model.
        limit: nats of decay below which the cheap bound suffices (:func:`cimodel.hmm.scaled.loss_limit`).
        tol: largest accepted relative error of a likelihood from underflow.

    Returns:
        ``log P`` relative to the frame shifts ``[P]`` and the flags ``[P]`` (True: recompute exactly).
    """
    P, T, K = b.shape
    b, lengths, start, trans, model = _c(b), _c(lengths, torch.int64), _c(start), _c(trans), _c(model, torch.int64)
    end = None if end is None else _c(end)
    ll = torch.empty(P, dtype=_F64)
    flag = torch.empty(P, dtype=torch.int64)
    _kernels.forward(P, T, K, b.data_ptr(), lengths.data_ptr(), start.data_ptr(), trans.data_ptr(),
                     model.data_ptr(), _ptr(end), ll.data_ptr(), flag.data_ptr(), float(limit), float(tol))
    return ll, flag.bool()


def forward_backward(b: Tensor, lengths: Tensor, start: Tensor, trans: Tensor, model: Tensor, end: Tensor | None,
                     tol: float = EPS) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """Scaled forward-backward of ``P`` pairs (arguments as :func:`forward`).

    Returns:
        Posteriors ``gamma [P, T, K]`` (zero on padding), expected transition counts ``xi [P, K, K]``,
        ``log P`` relative to the frame shifts ``[P]`` and the flags ``[P]``.
    """
    P, T, K = b.shape
    b, lengths, start, trans, model = _c(b), _c(lengths, torch.int64), _c(start), _c(trans), _c(model, torch.int64)
    end = None if end is None else _c(end)
    gamma = torch.empty(P, T, K, dtype=_F64)
    xi = torch.empty(P, K, K, dtype=_F64)
    ll = torch.empty(P, dtype=_F64)
    flag = torch.empty(P, dtype=torch.int64)
    _kernels.forward_backward(P, T, K, b.data_ptr(), lengths.data_ptr(), start.data_ptr(), trans.data_ptr(),
                              model.data_ptr(), _ptr(end), gamma.data_ptr(), xi.data_ptr(), ll.data_ptr(),
                              flag.data_ptr(), float(tol))
    return gamma, xi, ll, flag.bool()


def viterbi(log_b: Tensor, lengths: Tensor, log_start: Tensor, log_trans: Tensor, model: Tensor,
            log_end: Tensor | None) -> tuple[Tensor, Tensor]:
    """Log-space Viterbi of ``P`` pairs -> paths ``[P, T]`` (``-1`` on padding) and scores ``[P]``."""
    P, T, K = log_b.shape
    log_b, lengths = _c(log_b), _c(lengths, torch.int64)
    log_start, log_trans, model = _c(log_start), _c(log_trans), _c(model, torch.int64)
    log_end = None if log_end is None else _c(log_end)
    path = torch.empty(P, T, dtype=torch.int64)
    score = torch.empty(P, dtype=_F64)
    _kernels.viterbi(P, T, K, log_b.data_ptr(), lengths.data_ptr(), log_start.data_ptr(), log_trans.data_ptr(),
                     model.data_ptr(), _ptr(log_end), path.data_ptr(), score.data_ptr())
    return path, score


def forward_log(log_b: Tensor, lengths: Tensor, log_start: Tensor, log_trans: Tensor, model: Tensor,
                log_end: Tensor | None) -> Tensor:
    """Exact log-space forward pass of ``P`` pairs -> ``log P [P]`` (the fallback of the scaled kernels)."""
    P, T, K = log_b.shape
    log_b, lengths = _c(log_b), _c(lengths, torch.int64)
    log_start, log_trans, model = _c(log_start), _c(log_trans), _c(model, torch.int64)
    log_end = None if log_end is None else _c(log_end)
    ll = torch.empty(P, dtype=_F64)
    _kernels.forward_log(P, T, K, log_b.data_ptr(), lengths.data_ptr(), log_start.data_ptr(), log_trans.data_ptr(),
                         model.data_ptr(), _ptr(log_end), ll.data_ptr())
    return ll


def forward_backward_log(log_b: Tensor, lengths: Tensor, log_start: Tensor, log_trans: Tensor, model: Tensor,
                         log_end: Tensor | None) -> tuple[Tensor, Tensor, Tensor]:
    """Exact log-space posteriors of ``P`` pairs -> ``gamma [P, T, K]``, ``xi [P, K, K]``, ``log P [P]``."""
    P, T, K = log_b.shape
    log_b, lengths = _c(log_b), _c(lengths, torch.int64)
    log_start, log_trans, model = _c(log_start), _c(log_trans), _c(model, torch.int64)
    log_end = None if log_end is None else _c(log_end)
    gamma = torch.empty(P, T, K, dtype=_F64)
    xi = torch.empty(P, K, K, dtype=_F64)
    ll = torch.empty(P, dtype=_F64)
    _kernels.forward_backward_log(P, T, K, log_b.data_ptr(), lengths.data_ptr(), log_start.data_ptr(),
                                  log_trans.data_ptr(), model.data_ptr(), _ptr(log_end), gamma.data_ptr(),
                                  xi.data_ptr(), ll.data_ptr())
    return gamma, xi, ll
