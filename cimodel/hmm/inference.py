"""Pure, batched HMM inference on padded sequences (no module state, no Python loop over sequences).

Every function works on arbitrary leading batch dimensions ``...`` so one call can hold
``[N]`` sequences against one model, ``[B]`` (sequence, model) pairs during fitting, or the
``[N, M]`` cross product of sequences and models used by recognition and clustering.

Shapes (``K`` states, ``T`` padded length, ``D`` features):

* ``log_startprob``  ``[..., K]``      log pi
* ``log_transmat``   ``[..., K, K]``   log A, row = from-state
* ``log_emission``   ``[..., T, K]``   log b_k(x_t)
* ``lengths``        ``[...]``         true length of each sequence (>= 1)

Recursions are carried out in log space (Rabiner's forward/backward in the log domain): each
step rescales by the running maximum before a matrix product, so nothing underflows and
structural zeros of a left-right model (``log A = -inf``) stay exact.
"""

from __future__ import annotations

import math
from typing import Sequence

import torch
from torch import Tensor

__all__ = [
    "validate_sequences",
    "pad_sequences",
    "log_emission_diag",
    "log_emission_full",
    "forward",
    "forward_loglik",
    "forward_loglik_shared",
    "forward_loglik_shared_gaussian",
    "backward",
    "posteriors",
    "posteriors_scaled",
    "viterbi",
]


def validate_sequences(
    sequences: Sequence[Tensor] | Tensor,
    n_features: int | None = None,
    *,
    dtype: torch.dtype | None = None,
    device: torch.device | str | None = None,
    min_length: int = 1,
    name: str = "sequence {i}",
    min_length_reason: str = "a strict left-right path needs",
) -> list[Tensor]:
    """Return ``sequences`` as a list of 2-D float tensors, raising ``ValueError`` naming any problem.

    Accepts one ``[T, D]`` array/tensor, a ``[N, T, D]`` tensor, or a list of ``[T_i, D]`` arrays.
    Rejects empty input, non-2-D sequences, a wrong feature dimension, NaN/Inf, and sequences
    shorter than ``min_length``. ``name`` (formatted with the index ``i``) and ``min_length_reason`` word
    the messages for the caller's vocabulary, e.g. ``name="features[{i}]"``.
    """
    if isinstance(sequences, Tensor) or hasattr(sequences, "__array__"):
        arr = torch.as_tensor(sequences)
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
    for i, s in enumerate(sequences):
        t = torch.as_tensor(s)
        if dtype is not None or device is not None:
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
        if not torch.isfinite(t).all():
            bad = (~torch.isfinite(t)).any(dim=1).nonzero().flatten()[:5].tolist()
            raise ValueError(f"{name.format(i=i)} contains NaN or Inf (frames {bad}...)")
        out.append(t)
    d0 = out[0].shape[1]
    for i, t in enumerate(out):
        if t.shape[1] != d0:
            raise ValueError(f"{name.format(i=i)} has {t.shape[1]} features, {name.format(i=0)} has {d0}")
    return out


def pad_sequences(sequences: Sequence[Tensor], *, pad_value: float = 0.0) -> tuple[Tensor, Tensor]:
    """Stack variable-length ``[T_i, D]`` tensors into ``X [N, T_max, D]`` and ``lengths [N]``.

    Padding frames repeat ``pad_value``; inference masks them out through ``lengths``.
    """
    lengths = torch.tensor([s.shape[0] for s in sequences], dtype=torch.long, device=sequences[0].device)
    X = torch.nn.utils.rnn.pad_sequence(list(sequences), batch_first=True, padding_value=pad_value)
    return X, lengths


def _check_lengths(log_emission: Tensor, lengths: Tensor) -> Tensor:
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


def log_emission_diag(X: Tensor, means: Tensor, variances: Tensor) -> Tensor:
    """Diagonal-Gaussian log densities.

    ``X [..., T, D]`` against ``means, variances [..., K, D]`` (broadcast over the leading dims)
    gives ``[..., T, K]`` using the difference form (exact, no cancellation). The cross product of
    ``N`` sequences and ``M`` models is fused into :func:`forward_loglik_shared_gaussian`.
    """
    D = X.shape[-1]
    diff = X.unsqueeze(-2) - means.unsqueeze(-3)  # [..., T, K, D]
    maha = (diff * diff / variances.unsqueeze(-3)).sum(-1)
    log_det = torch.log(variances).sum(-1).unsqueeze(-2)
    return -0.5 * (D * math.log(2 * math.pi) + log_det + maha)


def log_emission_full(X: Tensor, means: Tensor, scale_tril: Tensor) -> Tensor:
    """Full-covariance Gaussian log densities.

    ``X [..., T, D]`` against ``means [..., K, D]`` and Cholesky factors ``scale_tril [..., K, D, D]``
    gives ``[..., T, K]``. Uses the difference form ``|L^-1 (x - mu)|^2`` (no cancellation).
    """
    D = X.shape[-1]
    diff = X.unsqueeze(-2) - means.unsqueeze(-3)  # [..., T, K, D]
    eye = torch.eye(D, dtype=scale_tril.dtype, device=scale_tril.device).expand_as(scale_tril)
    Linv = torch.linalg.solve_triangular(scale_tril, eye, upper=False)  # [..., K, D, D], once per state
    z = (Linv.unsqueeze(-4) @ diff.unsqueeze(-1)).squeeze(-1)  # L^-1 (x - mu)
    maha = (z * z).sum(-1)
    log_det = 2.0 * torch.log(torch.diagonal(scale_tril, dim1=-2, dim2=-1)).sum(-1).unsqueeze(-2)
    return -0.5 * (D * math.log(2 * math.pi) + log_det + maha)


def _log_matvec(log_v: Tensor, A: Tensor, *, transpose: bool = False, rows: bool = False) -> Tensor:
    """``log( exp(log_v) @ A )`` (or ``@ A^T``) computed stably; ``log_v [..., K]``, ``A [..., K, K]``.

    With ``rows=True`` ``log_v`` is ``[..., R, K]`` and every row shares the batch's ``A`` (one bmm).
    """
    m = log_v.max(dim=-1, keepdim=True).values
    m = torch.where(torch.isfinite(m), m, torch.zeros_like(m))
    At = A.transpose(-1, -2) if transpose else A
    if rows:
        out = torch.exp(log_v - m) @ At
    else:
        out = (torch.exp(log_v - m).unsqueeze(-2) @ At).squeeze(-2)
    return _safe_log(out) + m


def _safe_log(x: Tensor) -> Tensor:
    """``log x`` with exact zeros mapped to ``-inf`` (structurally unreachable states stay unreachable) and
    a zero gradient there instead of NaN."""
    pos = x > 0
    return torch.where(pos, torch.log(torch.where(pos, x, torch.ones_like(x))), torch.full_like(x, float("-inf")))


def _time_major(log_emission: Tensor) -> Tensor:
    return log_emission.movedim(-2, 0).contiguous()


def _end_term(la: Tensor, log_endprob: Tensor | None) -> Tensor:
    return la if log_endprob is None else la + log_endprob


# ---------------------------------------------------------------------- banded (left-right) recursions
# A left-right (Bakis) model only moves 0..band states forward, so the exact log-space recursion needs
# band + 1 terms per state: alpha_t(j) = logsumexp_d alpha_{t-1}(j - d) + log a_{j-d, j}. This is exact
# however badly a sequence fits (no state is ever lost to underflow) and cheaper than a K x K product.
# Outside the chain (j - d < 0) and for structural zeros the recursion uses NEG instead of -inf, which keeps
# gradients finite; exp(NEG) is exactly 0 in float32 and float64.
NEG = -1e30


def _no_inf(x: Tensor) -> Tensor:
    return x.clamp_min(NEG)


def _band_diagonals(log_transmat: Tensor, band: int, into: bool) -> list[Tensor]:
    """Band entries of log A as ``[..., K]`` vectors, one per jump ``d = 0..band`` (NEG where undefined).

    ``into=True``: ``out[d][j] = log a_{j-d, j}`` (transitions into each state, for the forward pass);
    ``into=False``: ``out[d][i] = log a_{i, i+d}`` (transitions out of each state, for the backward pass).
    """
    K = log_transmat.shape[-1]
    out = []
    for d in range(min(band, K - 1) + 1):
        diag = torch.diagonal(log_transmat, offset=d, dim1=-2, dim2=-1)  # [..., K - d]: a_{i, i+d}
        if d:
            pad = diag.new_full((*diag.shape[:-1], d), NEG)
            diag = torch.cat([pad, diag] if into else [diag, pad], -1)
        out.append(_no_inf(diag))
    return out


def _band_dest(log_transmat: Tensor, band: int) -> list[Tensor]:
    return _band_diagonals(log_transmat, band, into=True)


def _band_src(log_transmat: Tensor, band: int) -> list[Tensor]:
    return _band_diagonals(log_transmat, band, into=False)


def _shift(x: Tensor, d: int, axis: int, down: bool) -> Tensor:
    """``down``: out[j] = x[j - d]; else out[i] = x[i + d]; NEG where undefined (along ``axis``)."""
    axis = axis % x.dim()
    K = x.shape[axis]
    pad = [0, 0] * (x.dim() - 1 - axis) + ([d, 0] if down else [0, d])
    part = x.narrow(axis, 0, K - d) if down else x.narrow(axis, d, K - d)
    return torch.nn.functional.pad(part, pad, value=NEG)


def _band_forward_step(la: Tensor, dest: list[Tensor], axis: int = -1) -> Tensor:
    out = la + dest[0]
    for d in range(1, len(dest)):
        out = torch.logaddexp(out, _shift(la, d, axis, True) + dest[d])
    return out


def _band_backward_step(v: Tensor, src: list[Tensor], axis: int = -1) -> Tensor:
    out = v + src[0]
    for d in range(1, len(src)):
        out = torch.logaddexp(out, _shift(v, d, axis, False) + src[d])
    return out


def _forward_stepper(log_transmat: Tensor, band: int | None):
    if band is None:
        A = torch.exp(log_transmat)
        return lambda la: _log_matvec(la, A)
    dest = _band_dest(log_transmat, band)
    return lambda la: _band_forward_step(la, dest)


def _backward_stepper(log_transmat: Tensor, band: int | None):
    if band is None:
        A = torch.exp(log_transmat)
        return lambda v: _log_matvec(v, A, transpose=True)
    src = _band_src(log_transmat, band)
    return lambda v: _band_backward_step(v, src)


def _start(log_startprob: Tensor, band: int | None) -> Tensor:
    return log_startprob if band is None else _no_inf(log_startprob)


def forward(
    log_startprob: Tensor,
    log_transmat: Tensor,
    log_emission: Tensor,
    lengths: Tensor,
    log_endprob: Tensor | None = None,
    band: int | None = None,
) -> tuple[Tensor, Tensor]:
    """Forward algorithm in log space.

    Returns ``log_alpha [..., T, K]`` (frames at or past a sequence's length hold its last valid
    value) and the sequence log-likelihoods ``log P(x | lambda)`` of shape ``[...]``.
    ``log_endprob [..., K]`` (optional) constrains the final state (``0`` allowed, ``-inf`` not),
    as a strict left-right model that must end in its last state. ``band`` (the maximum jump of a
    left-right model) selects the exact banded recursion; ``None`` the dense one, where each step is
    ``log(exp(alpha - max) @ A) + max``. Differentiable.
    """
    lengths = _check_lengths(log_emission, lengths)
    le = _time_major(log_emission)
    step = _forward_stepper(log_transmat, band)
    la = _start(log_startprob, band) + le[0]
    alphas = [la]
    for t in range(1, le.shape[0]):
        nxt = step(la) + le[t]
        la = torch.where((t < lengths).unsqueeze(-1), nxt, la)
        alphas.append(la)
    log_alpha = torch.stack(alphas, dim=-2)
    return log_alpha, torch.logsumexp(_end_term(la, log_endprob), dim=-1)


def forward_loglik(
    log_startprob: Tensor,
    log_transmat: Tensor,
    log_emission: Tensor,
    lengths: Tensor,
    log_endprob: Tensor | None = None,
    band: int | None = None,
) -> Tensor:
    """Only the log-likelihoods of :func:`forward` (does not keep the alpha lattice)."""
    lengths = _check_lengths(log_emission, lengths)
    le = _time_major(log_emission)
    step = _forward_stepper(log_transmat, band)
    la = _start(log_startprob, band) + le[0]
    min_len = int(lengths.min()) if lengths.numel() else 0
    for t in range(1, le.shape[0]):
        nxt = step(la) + le[t]
        la = torch.where((t < lengths).unsqueeze(-1), nxt, la) if t >= min_len else nxt
    return torch.logsumexp(_end_term(la, log_endprob), dim=-1)


def forward_loglik_shared(
    log_startprob: Tensor,
    log_transmat: Tensor,
    log_emission: Tensor,
    lengths: Tensor,
    log_endprob: Tensor | None = None,
    band: int | None = None,
) -> Tensor:
    """Log-likelihoods of ``N`` sequences under each of ``M`` models.

    ``log_startprob [M, K]``, ``log_transmat [M, K, K]``, ``log_emission [M, N, T, K]``,
    ``lengths [N]`` -> ``[M, N]``. Dense steps are one ``[M, N, K] @ [M, K, K]`` batched product.
    """
    M, N, T, K = log_emission.shape
    lengths = torch.as_tensor(lengths, device=log_emission.device).long()
    if lengths.shape != (N,):
        raise ValueError(f"lengths of shape {tuple(lengths.shape)} do not match the {N} sequences")
    le = _time_major(log_emission)  # [T, M, N, K]
    if band is None:
        A = torch.exp(log_transmat)
        step = lambda la: _log_matvec(la, A, rows=True)  # noqa: E731
    else:
        dest = [d.unsqueeze(1) for d in _band_dest(log_transmat, band)]  # [M, 1, K]
        step = lambda la: _band_forward_step(la, dest)  # noqa: E731
    la = _start(log_startprob, band).unsqueeze(1) + le[0]
    for t in range(1, T):
        nxt = step(la) + le[t]
        la = torch.where((t < lengths).unsqueeze(-1), nxt, la)
    end = None if log_endprob is None else log_endprob.unsqueeze(1)
    return torch.logsumexp(_end_term(la, end), dim=-1)


def forward_loglik_shared_gaussian(
    log_startprob: Tensor,
    log_transmat: Tensor,
    X: Tensor,
    lengths: Tensor,
    means: Tensor,
    covars: Tensor,
    log_endprob: Tensor | None = None,
    band: int | None = None,
) -> Tensor:
    """Fused Gaussian emissions + forward: ``N`` sequences ``X [N, T, D]`` under ``M`` models.

    ``covars`` are variances ``[M, K, D]`` (diagonal models) or Cholesky factors ``[M, K, D, D]`` of full
    covariances. The recognition / clustering hot path; equal to :func:`forward_loglik_shared` on the
    cross product of Gaussian emissions but much faster: the Mahalanobis form is expanded in the
    features ``x_i x_j`` (i <= j) and ``x_i``, so each frame's emissions for all pairs are one
    ``[M*K, F] @ [F, N]`` product inside the time loop (nothing of size ``N*M*T*K`` is built);
    states sit on the middle axis (``[M, K, N]``) so reductions over states vectorise over
    sequences, and alpha is carried as ``alpha_hat * exp(log_scale)`` with ``alpha_hat`` rescaled
    to a maximum of 1 at every frame (Rabiner's scaling), so only ``[M, N]`` logarithms are taken
    per frame. Pairs where scaling loses information are detected and recomputed exactly in log space
    (:func:`forward_loglik`): all states underflowing in one frame, or (left-right models, ``band``)
    any reachable state's scaled alpha hitting exactly 0 — a path far below the best one that could
    win later. Returns ``[M, N]``.
    """
    N, T, D = X.shape
    M, K, _ = means.shape
    lengths = torch.as_tensor(lengths, device=X.device).long()
    if lengths.shape != (N,):
        raise ValueError(f"lengths of shape {tuple(lengths.shape)} do not match the {N} sequences")
    full = covars.dim() == 4
    if full:
        # Lambda = Sigma^-1 from the Cholesky factor; log b = -0.5 x'Lx + x'L mu - 0.5 (mu'L mu + log|S| + D log 2pi)
        eye = torch.eye(D, dtype=covars.dtype, device=covars.device).expand_as(covars)
        Linv = torch.linalg.solve_triangular(covars, eye, upper=False)
        prec = Linv.transpose(-1, -2) @ Linv  # [M, K, D, D]
        log_det = 2.0 * torch.log(torch.diagonal(covars, dim1=-2, dim2=-1)).sum(-1)
        iu, ju = torch.triu_indices(D, D, device=X.device)
        weight = torch.where(iu == ju, 1.0, 2.0).to(X.dtype)  # x_i x_j appears twice off the diagonal
        quad_w = -0.5 * prec[..., iu, ju] * weight  # [M, K, D(D+1)/2]
        lin_w = (prec @ means.unsqueeze(-1)).squeeze(-1)  # [M, K, D]
        mu_l_mu = (means * lin_w).sum(-1)
        quad_x = X[..., iu] * X[..., ju]
    else:
        prec_d = 1.0 / covars  # [M, K, D]
        log_det = torch.log(covars).sum(-1)
        quad_w = -0.5 * prec_d
        lin_w = means * prec_d
        mu_l_mu = (means * lin_w).sum(-1)
        quad_x = X * X
    F = quad_w.shape[-1] + D
    rhs = torch.cat([quad_w, lin_w], dim=-1).reshape(M * K, F)
    const = (-0.5 * (mu_l_mu + log_det + D * math.log(2 * math.pi))).reshape(M * K, 1)
    lhs = torch.cat([quad_x, X], dim=-1).permute(1, 2, 0).contiguous()  # [T, F, N]
    AT = torch.exp(log_transmat).transpose(-1, -2).contiguous()  # [M, K_to, K_from]
    tiny = torch.finfo(X.dtype).tiny
    min_len = int(lengths.min())

    def emission(t: int) -> Tensor:
        return torch.addmm(const, rhs, lhs[t]).view(M, K, N)

    la0 = _start(log_startprob, band).unsqueeze(-1) + emission(0)
    s0 = la0.amax(1, keepdim=True)  # [M, 1, N]
    alpha = torch.exp(la0 - s0)
    shifts = [s0]
    scales = []
    lost = None
    # in-place arithmetic saves allocations on the no-grad hot path; autograd needs the plain ops
    grad = torch.is_grad_enabled() and any(
        t.requires_grad for t in (log_startprob, log_transmat, means, covars, X))
    for t in range(1, T):
        e = emission(t)
        s = e.amax(1, keepdim=True)
        if grad:
            nxt = torch.bmm(AT, alpha) * torch.exp(e - s)
            r = nxt.amax(1, keepdim=True).clamp_min(tiny)
            nxt = nxt / r
        else:
            nxt = torch.bmm(AT, alpha).mul_(torch.exp(e.sub_(s)))
            r = nxt.amax(1, keepdim=True).clamp_min_(tiny)
            nxt = nxt.div_(r)
        if t >= min_len:
            active = (t < lengths).view(1, 1, N)
            nxt = torch.where(active, nxt, alpha)
            s = torch.where(active, s, torch.zeros_like(s))
            r = torch.where(active, r, torch.ones_like(r))
        if band is not None:
            # a reachable state whose scaled alpha hit exactly 0 lost a path that log space keeps
            z = nxt[:, : min(K, t * band + 1)].amin(1, keepdim=True)
            lost = z if lost is None else torch.minimum(lost, z)
        shifts.append(s)
        scales.append(r)
        alpha = nxt
    if log_endprob is not None:
        alpha = alpha * torch.exp(log_endprob).unsqueeze(-1)
    log_scale = torch.stack(shifts).sum(0)
    if scales:
        r_all = torch.stack(scales)
        log_scale = log_scale + torch.log(r_all).sum(0)
        underflow = (r_all <= tiny).any(0)
    else:
        underflow = torch.zeros_like(s0, dtype=torch.bool)
    ll = (log_scale + torch.log(alpha.sum(1, keepdim=True).clamp_min(tiny))).squeeze(1)  # [M, N]
    underflow = underflow.squeeze(1)
    if lost is not None:
        underflow = underflow | (lost.squeeze(1) <= 0)
    if bool(underflow.any()):
        mi, ni = underflow.nonzero(as_tuple=True)
        log_b = (log_emission_full(X[ni], means[mi], covars[mi]) if full
                 else log_emission_diag(X[ni], means[mi], covars[mi]))
        end = None if log_endprob is None else log_endprob[mi]
        exact = forward_loglik(log_startprob[mi], log_transmat[mi], log_b, lengths[ni], end, band)
        ll = ll.index_put((mi, ni), exact)
    return ll


def backward(
    log_transmat: Tensor,
    log_emission: Tensor,
    lengths: Tensor,
    log_endprob: Tensor | None = None,
    band: int | None = None,
) -> Tensor:
    """Backward algorithm in log space: ``log_beta [..., T, K]`` with ``beta_{T_i - 1}`` = the end
    probabilities (1 without ``log_endprob``); padding frames hold that same end value."""
    lengths = _check_lengths(log_emission, lengths)
    le = _time_major(log_emission)
    T = le.shape[0]
    step = _backward_stepper(log_transmat, band)
    end = torch.zeros_like(le[0]) if log_endprob is None else torch.zeros_like(le[0]) + log_endprob
    if band is not None:
        end = _no_inf(end)
    lb = end
    betas = [lb]
    for t in range(T - 2, -1, -1):
        nxt = step(lb + le[t + 1])
        lb = torch.where((t < lengths - 1).unsqueeze(-1), nxt, end)
        betas.append(lb)
    return torch.stack(betas[::-1], dim=-2)


def posteriors(
    log_startprob: Tensor,
    log_transmat: Tensor,
    log_emission: Tensor,
    lengths: Tensor,
    log_endprob: Tensor | None = None,
    band: int | None = None,
) -> tuple[Tensor, Tensor, Tensor]:
    """State posteriors ``gamma [..., T, K]`` (zero on padding), summed transition posteriors
    ``xi_sum [..., K, K]`` (expected transition counts), and log-likelihoods ``[...]``."""
    lengths = _check_lengths(log_emission, lengths)
    log_alpha, loglik = forward(log_startprob, log_transmat, log_emission, lengths, log_endprob, band)
    log_beta = backward(log_transmat, log_emission, lengths, log_endprob, band)
    T, K = log_emission.shape[-2:]
    t_idx = torch.arange(T, device=log_emission.device)
    valid = t_idx < lengths.unsqueeze(-1)  # [..., T]
    ll = loglik.unsqueeze(-1).unsqueeze(-1)
    gamma = torch.exp(log_alpha + log_beta - ll) * valid.unsqueeze(-1)
    batch = log_emission.shape[:-2]
    xi_sum = torch.zeros((*batch, K, K), dtype=log_emission.dtype, device=log_emission.device)
    if T == 1:
        return gamma, xi_sum, loglik
    la = log_alpha[..., :-1, :]
    lr = log_emission[..., 1:, :] + log_beta[..., 1:, :]
    vmask = valid[..., 1:].unsqueeze(-1)
    if band is not None:
        # xi_t(i, i+d) = alpha_t(i) a_{i,i+d} b_{i+d}(x_{t+1}) beta_{t+1}(i+d) / P, band entries only
        src = _band_src(log_transmat, band)
        diags = []
        for d, lsrc in enumerate(src):
            shifted = _shift(lr, d, -1, False) if d else lr
            x = torch.exp(la + lsrc.unsqueeze(-2) + shifted - ll) * vmask
            diags.append(x.sum(-2))  # [..., K] by source state
        for d, v in enumerate(diags):
            idx = torch.arange(K - d, device=xi_sum.device)
            xi_sum[..., idx, idx + d] = v[..., : K - d]
        return gamma, xi_sum, loglik
    # dense: sum_t alpha_t(i) A_ij b_j(x_{t+1}) beta_{t+1}(j) / P via one product over t
    ma = la.max(-1, keepdim=True).values
    mr = lr.max(-1, keepdim=True).values
    ma = torch.where(torch.isfinite(ma), ma, torch.zeros_like(ma))
    mr = torch.where(torch.isfinite(mr), mr, torch.zeros_like(mr))
    scale = torch.exp((ma + mr).squeeze(-1) - loglik.unsqueeze(-1)) * valid[..., 1:]
    a = torch.exp(la - ma) * scale.unsqueeze(-1)
    r = torch.exp(lr - mr)
    xi_sum = (a.transpose(-1, -2) @ r) * torch.exp(log_transmat)
    return gamma, xi_sum, loglik


def posteriors_scaled(
    log_startprob: Tensor, log_transmat: Tensor, log_emission: Tensor, lengths: Tensor
) -> tuple[Tensor, Tensor, Tensor] | None:
    """:func:`posteriors` by Rabiner's scaled forward-backward (probabilities renormalised every frame).

    About three times fewer tensor operations per frame than the log-space recursion, which is
    what makes Baum-Welch on small models fast. Padding frames get emission 1 so they leave the
    scaled quantities untouched. Returns ``None`` when scaling underflows (every reachable state
    ~700 nats (float64) below the frame's best state); callers then use the exact log-space
    :func:`posteriors`.
    """
    lengths = _check_lengths(log_emission, lengths)
    B, T, K = log_emission.shape[-3:] if log_emission.dim() == 3 else (None, *log_emission.shape[-2:])
    if log_emission.dim() != 3:
        return None
    t_idx = torch.arange(T, device=log_emission.device)
    valid = (t_idx < lengths.unsqueeze(-1)).unsqueeze(-1)  # [B, T, 1]
    mx = log_emission.amax(-1, keepdim=True)
    b = torch.where(valid, torch.exp(log_emission - mx), torch.ones_like(log_emission))
    mx = mx * valid
    A = torch.exp(log_transmat)
    A = A.expand(B, K, K) if A.dim() == 2 else A
    a = torch.exp(log_startprob).expand(B, K) * b[:, 0]
    c0 = a.sum(-1, keepdim=True)
    alphas = [a / c0]
    cs = [c0]
    for t in range(1, T):
        a = torch.bmm(alphas[-1].unsqueeze(1), A).squeeze(1) * b[:, t]
        c = a.sum(-1, keepdim=True)
        cs.append(c)
        alphas.append(a / c)
    c = torch.stack(cs, 1)  # [B, T, 1]
    if not bool((c > 0).all()) or not bool(torch.isfinite(c).all()):
        return None
    alpha = torch.stack(alphas, 1)
    loglik = (torch.log(c) + mx).sum((1, 2))
    bc = b / c  # b_{t} / c_{t}
    beta = torch.ones(B, K, dtype=b.dtype, device=b.device)
    betas = [beta]
    At = A.transpose(-1, -2)
    for t in range(T - 2, -1, -1):
        beta = torch.bmm((bc[:, t + 1] * beta).unsqueeze(1), At).squeeze(1)
        betas.append(beta)
    beta = torch.stack(betas[::-1], 1)
    gamma = alpha * beta * valid
    if T > 1:
        r = (bc[:, 1:] * beta[:, 1:]) * valid[:, 1:]
        xi_sum = (alpha[:, :-1].transpose(1, 2) @ r) * A
    else:
        xi_sum = torch.zeros_like(A)
    return gamma, xi_sum, loglik


def viterbi(
    log_startprob: Tensor,
    log_transmat: Tensor,
    log_emission: Tensor,
    lengths: Tensor,
    log_endprob: Tensor | None = None,
    band: int | None = None,
) -> tuple[Tensor, Tensor]:
    """Most likely state paths ``[..., T]`` (``-1`` on padding) and their log-probabilities ``[...]``."""
    lengths = _check_lengths(log_emission, lengths)
    le = _time_major(log_emission)
    T, K = le.shape[0], le.shape[-1]
    dest = _band_dest(log_transmat, band) if band is not None else None
    delta = _start(log_startprob, band) + le[0]
    states = torch.arange(K, device=le.device)
    backptrs = []
    for t in range(1, T):
        if dest is None:
            cand = delta.unsqueeze(-1) + log_transmat  # [..., K_from, K_to]
            best, arg = cand.max(dim=-2)
        else:
            cand = torch.stack([_shift(delta, d, -1, True) + dest[d] if d else delta + dest[0]
                                for d in range(len(dest))], -2)  # [..., band+1, K_to]
            best, jump = cand.max(dim=-2)
            arg = (states - jump).clamp_min(0)
        nxt = best + le[t]
        active = (t < lengths).unsqueeze(-1)
        delta = torch.where(active, nxt, delta)
        backptrs.append(arg)
    score, last = _end_term(delta, log_endprob).max(dim=-1)
    path = torch.full((*log_emission.shape[:-2], T), -1, dtype=torch.long, device=log_emission.device)
    state = last
    for t in range(T - 1, -1, -1):
        at_end = t == lengths - 1
        inside = t < lengths - 1
        if t < T - 1:
            prev = torch.gather(backptrs[t], -1, state.unsqueeze(-1)).squeeze(-1)
            state = torch.where(inside, prev, state)
        state = torch.where(at_end, last, state)
        path[..., t] = torch.where(t < lengths, state, torch.full_like(state, -1))
    return path, score
