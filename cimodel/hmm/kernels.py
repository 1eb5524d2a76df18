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
           "forward_backward_log", "gauss_score", "gauss_score_lanes", "gauss_estep", "frame_stats", "segment_stats",
           "usable_float64", "LANES_MAX_K", "ESTEP_LANES_MIN", "lanes_width"]

LANES_MAX_K = 32  # the largest n_states of gauss_score_lanes and of gauss_estep's lanes (and n_features <= 16)
# sequences from which gauss_estep runs four pairs per vector (faster from 2 on: K = 4, 10, T = 80-2,000, one thread)
ESTEP_LANES_MIN = 2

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


def usable_float64(X: Tensor, *others: Tensor) -> bool:
    """The kernels apply (:func:`usable`) to ``X`` and every one of ``others`` is float64 (the kernels' type)."""
    return X.dtype == _F64 and all(t.dtype == _F64 for t in others) and usable(X)


def lanes_width() -> int:
    """Sequences per vector of :func:`gauss_score_lanes` on this CPU: 8 with AVX-512, 4 otherwise (8 when the
    kernels are not built)."""
    return 8 if _kernels is None else int(_kernels.lanes_width())


def _c(t: Tensor, dtype: torch.dtype = _F64) -> Tensor:
    return t if t.dtype == dtype and t.is_contiguous() else t.to(dtype).contiguous()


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
                     model.data_ptr(), _ptr(end), ll.data_ptr(), flag.data_ptr(), float(limit), float(tol),
                     start.shape[0])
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
                              flag.data_ptr(), float(tol), start.shape[0])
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


def _gauss(means: Tensor, covars: Tensor) -> tuple[Tensor, Tensor, int]:
    """Means and the covariance form the fused kernels take: variances ``[M, K, D]`` or Cholesky factors
    ``[M, K, D, D]`` (``full = 1``)."""
    full = int(covars.dim() == means.dim() + 1)
    return _c(means), _c(covars), full


def gauss_score(X: Tensor, lengths: Tensor, seq: Tensor | None, model: Tensor | None, log_start: Tensor,
                log_trans: Tensor, log_end: Tensor | None, means: Tensor, covars: Tensor, tol: float = EPS
                ) -> Tensor | None:
    """Exact ``log P(x_seq[p] | model[p])`` of ``P`` pairs of Gaussian HMMs, emissions computed in the kernel.

    Args:
        X: ``[N, T, D]`` frames (padding ignored), ``lengths [N]``.
        seq, model: ``[P]`` each pair's sequence and model (``None``, both: the ``N`` sequences under model 0).
        log_start ``[M, K]``, log_trans ``[M, K, K]``, log_end ``[M, K]`` or ``None``; means ``[M, K, D]``;
        covars: variances ``[M, K, D]`` (spherical, diag) or Cholesky factors ``[M, K, D, D]`` (full, tied).

    Returns:
        ``[P]`` log-likelihoods, or ``None`` when a frame is not finite (the caller's validation names it).
    """
    N, T, D = X.shape
    M, K = log_start.shape
    P = N if seq is None else seq.shape[0]
    X, lengths = _c(X), _c(lengths, torch.int64)
    seq, model = (None, None) if seq is None else (_c(seq, torch.int64), _c(model, torch.int64))
    log_start, log_trans = _c(log_start), _c(log_trans)
    log_end = None if log_end is None else _c(log_end)
    means, covars, full = _gauss(means, covars)
    ll = torch.empty(P, dtype=_F64)
    finite = _kernels.gauss_score(P, T, D, K, M, X.data_ptr(), _ptr(seq), lengths.data_ptr(), _ptr(model),
                                  log_start.data_ptr(), log_trans.data_ptr(), _ptr(log_end), means.data_ptr(),
                                  covars.data_ptr(), full, ll.data_ptr(), float(tol))
    return ll if finite else None


def gauss_score_lanes(X: Tensor, lengths: Tensor, log_start: Tensor, log_trans: Tensor, log_end: Tensor | None,
                      means: Tensor, covars: Tensor, tol: float = EPS) -> Tensor | None:
    """Exact ``log P(x_n | model m)`` of every sequence under every model -> ``[M, N]`` (arguments as
    :func:`gauss_score`), eight sequences per vector with AVX-512, four otherwise: what many pairs need
    (``n_states <= 32``, ``D <= 16``).

    Returns:
        ``None`` when a frame is not finite.
    """
    N, T, D = X.shape
    M, K = log_start.shape
    X, lengths = _c(X), _c(lengths, torch.int64)
    order = torch.sort(lengths, descending=True, stable=True).indices.contiguous()
    log_start, log_trans = _c(log_start), _c(log_trans)
    log_end = None if log_end is None else _c(log_end)
    means, covars, full = _gauss(means, covars)
    ll = torch.empty(M, N, dtype=_F64)
    finite = _kernels.gauss_score_lanes(N, T, D, K, M, X.data_ptr(), lengths.data_ptr(), order.data_ptr(),
                                        log_start.data_ptr(), log_trans.data_ptr(), _ptr(log_end), means.data_ptr(),
                                        covars.data_ptr(), full, ll.data_ptr(), float(tol))
    return ll if finite else None


def gauss_estep(X: Tensor, lengths: Tensor, owner: Tensor, weights: Tensor, log_start: Tensor, log_trans: Tensor,
                log_end: Tensor | None, means: Tensor, covars: Tensor, center: Tensor | None, tol: float = EPS,
                lanes: bool | None = None) -> dict[str, Tensor]:
    """Baum-Welch sufficient statistics of ``B`` weighted sequences ``X [B, T, D]`` (each under model
    ``owner[b]``; parameters as :func:`gauss_score`), moments about ``center [M, D]`` (``None``: the origin).

    ``lanes``: four pairs per vector (``n_states <= 32``, ``n_features <= 16``), the default from
    :data:`ESTEP_LANES_MIN` sequences on; otherwise one pair at a time.

    Returns:
        ``start [M, K]``, ``trans [M, K, K]``, ``post [M, K]``, ``obs [M, K, D]``, ``obs2 [M, K, D]`` (variances)
        or ``[M, K, D, D]`` (Cholesky factors given), ``loglik [M]`` and ``weight [M]``, as
        :func:`cimodel.hmm.em.e_step` sums them.
    """
    B, T, D = X.shape
    M, K = log_start.shape
    X, lengths, owner, weights = _c(X), _c(lengths, torch.int64), _c(owner, torch.int64), _c(weights)
    log_start, log_trans = _c(log_start), _c(log_trans)
    log_end = None if log_end is None else _c(log_end)
    means, covars, full = _gauss(means, covars)
    center = None if center is None else _c(center)
    fits = K <= LANES_MAX_K and D <= 16
    if lanes is None:
        lanes = fits and B >= ESTEP_LANES_MIN
    elif lanes and not fits:
        raise ValueError(f"gauss_estep lanes need n_states <= {LANES_MAX_K} and n_features <= 16, got {K}, {D}")
    out = {"start": torch.empty(M, K, dtype=_F64), "trans": torch.empty(M, K, K, dtype=_F64),
           "post": torch.empty(M, K, dtype=_F64), "obs": torch.empty(M, K, D, dtype=_F64),
           "obs2": torch.empty((M, K, D, D) if full else (M, K, D), dtype=_F64),
           "loglik": torch.empty(M, dtype=_F64), "weight": torch.empty(M, dtype=_F64)}
    _kernels.gauss_estep(B, T, D, K, M, X.data_ptr(), lengths.data_ptr(), owner.data_ptr(), weights.data_ptr(),
                         log_start.data_ptr(), log_trans.data_ptr(), _ptr(log_end), means.data_ptr(),
                         covars.data_ptr(), full, _ptr(center), float(tol), *(out[k].data_ptr() for k in
                         ("start", "trans", "post", "obs", "obs2", "loglik", "weight")), int(lanes))
    return out


def frame_stats(X: Tensor, lengths: Tensor, owner: Tensor, weights: Tensor, n_models: int,
                center: Tensor | None = None) -> tuple[Tensor, Tensor, Tensor]:
    """Per model of a padded batch ``X [B, T, D]``: its weighted mean frame (``center [M, D]``, computed when not
    given), the largest ``|x_d - center_d|`` over its frames (NaN when one is NaN) and its number of frames."""
    B, T, D = X.shape
    X, lengths, owner, weights = _c(X), _c(lengths, torch.int64), _c(owner, torch.int64), _c(weights)
    mode = 1 if center is None else 0
    center = torch.empty(n_models, D, dtype=_F64) if center is None else _c(center).clone()
    worst = torch.empty(n_models, dtype=_F64)
    count = torch.empty(n_models, dtype=_F64)
    _kernels.frame_stats(B, T, D, n_models, X.data_ptr(), lengths.data_ptr(), owner.data_ptr(), weights.data_ptr(),
                         center.data_ptr(), worst.data_ptr(), count.data_ptr(), mode)
    return center, worst, count


def segment_stats(X: Tensor, lengths: Tensor, owner: Tensor, weights: Tensor, n_states: Tensor, center: Tensor,
                  K: int, full: bool) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """The moments of a uniform segmentation of a padded batch ``X [B, T, D]`` (frame ``t`` of ``L`` in state
    ``min(t k // L, k - 1)``, ``k = n_states [M]`` of its model): weighted frame counts ``[M, K]``, sums
    ``[M, K, D]`` and second moments (``[M, K, D]`` squares, ``[M, K, D, D]`` when ``full``) about each model's
    ``center [M, D]``, and the weighted transition counts of the hard paths ``[M, K, K]``; the sums of
    :func:`cimodel.hmm.init.hard_assignments` and :func:`~cimodel.hmm.init.state_moments`."""
    B, T, D = X.shape
    M = center.shape[0]
    X, lengths, owner, weights = _c(X), _c(lengths, torch.int64), _c(owner, torch.int64), _c(weights)
    n_states, center = _c(n_states, torch.int64), _c(center)
    post = torch.empty(M, K, dtype=_F64)
    obs = torch.empty(M, K, D, dtype=_F64)
    second = torch.empty((M, K, D, D) if full else (M, K, D), dtype=_F64)
    trans = torch.empty(M, K, K, dtype=_F64)
    _kernels.segment_stats(B, T, D, M, K, X.data_ptr(), lengths.data_ptr(), owner.data_ptr(), weights.data_ptr(),
                           n_states.data_ptr(), center.data_ptr(), int(full), post.data_ptr(), obs.data_ptr(),
                           second.data_ptr(), trans.data_ptr())
    return post, obs, second, trans
