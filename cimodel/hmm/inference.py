"""Pure, batched HMM inference on padded sequences (no module state, no Python loop over sequences).

Every function works on arbitrary leading batch dimensions ``...`` so one call can hold
``[N]`` sequences against one model, ``[B]`` (sequence, model) pairs during fitting, or the
``[N, M]`` cross product of sequences and models used by recognition and clustering.

Shapes (``K`` states, ``T`` padded length, ``D`` features):

* ``log_startprob``  ``[..., K]``      log pi
* ``log_transmat``   ``[..., K, K]``   log A, row = from-state
* ``log_emission``   ``[..., T, K]``   log b_k(x_t)
* ``lengths``        ``[...]``         true length of each sequence (>= 1)

The reference recursions (:func:`forward`, :func:`backward`, :func:`posteriors`, :func:`viterbi`) are
carried out in log space: each step rescales by the running maximum before a matrix product (dense
models) or adds the band's terms with ``logaddexp`` (left-right models, exact however badly a sequence
fits), and structural zeros (``log A = -inf``) stay exact. The two hot paths, bank scoring
(:func:`forward_loglik_shared_gaussian`) and the Baum-Welch E-step (:func:`posteriors_scaled`), run
Rabiner's scaled recursions in the probability domain, bound what underflow can have lost, and
recompute exactly (in log space) the sequences where that bound exceeds the dtype's precision.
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
    "log_emission_batched",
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
        out.append(t)
    d0 = out[0].shape[1]
    for i, t in enumerate(out):
        if t.shape[1] != d0:
            raise ValueError(f"{name.format(i=i)} has {t.shape[1]} features, {name.format(i=0)} has {d0}")
    # one finiteness check for the whole batch (same dtype/device), then locate the culprit
    same = all(t.dtype == out[0].dtype and t.device == out[0].device for t in out)
    if not same or not bool(torch.isfinite(torch.cat(out)).all()):
        for i, t in enumerate(out):
            if not torch.isfinite(t).all():
                bad = (~torch.isfinite(t)).any(dim=1).nonzero().flatten()[:5].tolist()
                raise ValueError(f"{name.format(i=i)} contains NaN or Inf (frames {bad}...)")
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


def _expanded_gaussian(means: Tensor, covars: Tensor) -> tuple[Tensor, Tensor, Tensor, Tensor, Tensor | None]:
    """Coefficients of the Mahalanobis form expanded in features: ``maha = q . f2(x) - 2 l . x + c``.

    ``means [..., K, D]`` with variances ``[..., K, D]`` (diagonal) or Cholesky factors ``[..., K, D, D]``
    (full). Returns ``q [..., K, F2]`` (precision entries, off-diagonal ones doubled), ``l = Lambda mu``,
    ``c = mu' Lambda mu``, ``log|Sigma|`` and the ``(i, j)`` index pairs of the features
    ``f2(x) = x_i x_j`` (``None`` for diagonal models, where ``f2(x) = x * x``); see :func:`_quadratic_features`.
    """
    D = means.shape[-1]
    if covars.dim() == means.dim() + 1:
        eye = torch.eye(D, dtype=covars.dtype, device=covars.device).expand_as(covars)
        Linv = torch.linalg.solve_triangular(covars, eye, upper=False)
        prec = Linv.transpose(-1, -2) @ Linv  # Lambda = Sigma^-1 from the Cholesky factor
        log_det = 2.0 * torch.log(torch.diagonal(covars, dim1=-2, dim2=-1)).sum(-1)
        pairs = torch.triu_indices(D, D, device=means.device)
        weight = torch.where(pairs[0] == pairs[1], 1.0, 2.0).to(means.dtype)  # x_i x_j twice off the diagonal
        quad = prec[..., pairs[0], pairs[1]] * weight
        lin = (prec @ means.unsqueeze(-1)).squeeze(-1)
    else:
        quad, log_det, pairs = 1.0 / covars, torch.log(covars).sum(-1), None
        lin = means * quad
    return quad, lin, (means * lin).sum(-1), log_det, pairs


def _quadratic_features(X: Tensor, pairs: Tensor | None, dim: int = -1) -> Tensor:
    """The features ``x_i x_j`` of :func:`_expanded_gaussian` along ``dim`` of ``X``."""
    if pairs is None:
        return X * X
    return X.index_select(dim, pairs[0]) * X.index_select(dim, pairs[1])


def log_emission_batched(X: Tensor, means: Tensor, covars: Tensor) -> Tensor:
    """Gaussian log densities of a batch, one model per sequence: ``X [B, T, D]`` against ``means [B, K, D]``
    and variances ``[B, K, D]`` (diagonal) or Cholesky factors ``[B, K, D, D]`` (full) -> ``[B, T, K]``.

    The Baum-Welch path: the Mahalanobis form is expanded in the features ``x_i x_j`` and ``x_i`` so the
    whole batch is one ``[B, T, F] @ [B, F, K]`` product (as hmmlearn does for diagonal models). Data and
    means are first centred on the model's mean of means, which keeps the expansion's cancellation error
    at rounding level of the distances themselves, not of the raw coordinates.
    """
    D = X.shape[-1]
    center = means.mean(-2, keepdim=True)  # [B, 1, D]
    Xc = X - center
    quad, lin, mu_l_mu, log_det, pairs = _expanded_gaussian(means - center, covars)
    const = mu_l_mu + log_det + D * math.log(2 * math.pi)  # [B, K]
    feats = torch.cat([_quadratic_features(Xc, pairs), Xc], dim=-1)  # [B, T, F]
    w = torch.cat([quad, -2.0 * lin], dim=-1).transpose(-1, -2)  # [B, F, K]
    return -0.5 * (torch.baddbmm(const.unsqueeze(-2), feats, w))


def _as_float64(*tensors: Tensor | None) -> list[Tensor | None]:
    """The scaled recursions run in float64 (float32's exponent range would flag most long sequences)."""
    return [None if t is None else t.to(torch.float64) for t in tensors]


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


# Sequences per call of the bank's recursion on the CPU: the per-frame [M, K, n] tensors stay near 512 KiB in
# float64 (three of them fit a core's L2 cache); ~10 % faster than one [M, K, N] block of 800 KiB in
# benchmarks/hmm_bench.py (a).
_CHUNK_ELEMENTS = 1 << 16


def _renorm_interval(dtype: torch.dtype) -> int:
    """Frames between rescalings of the scaled recursions: 8 in float64, 2 in narrower types (every factor is
    at most 1, so the scaled mass only decays in between; float32 underflows after ~87 nats)."""
    return 8 if dtype == torch.float64 else 2


def _loss_limit(dtype: torch.dtype, T: int, K: int) -> float:
    """Largest decay (nats) of the scaled forward mass after a rescaling frame that keeps the underflow loss
    of the scaled recursion below ``eps`` relative (see :func:`forward_loglik_shared_gaussian`).

    Every value that underflows is below ``tiny`` times the scale in force; its paths can gain at most the
    per-frame bound 1 of the scaled emissions later, so T (K + 1) such losses cost at most
    ``T (K + 1) tiny / (decay after the loss)`` of the likelihood.
    """
    fi = torch.finfo(dtype)
    return -math.log(fi.tiny) + math.log(fi.eps) - math.log(T * (K + 1))


def forward_loglik_shared_gaussian(
    log_startprob: Tensor,
    log_transmat: Tensor,
    X: Tensor,
    lengths: Tensor,
    means: Tensor,
    covars: Tensor,
    log_endprob: Tensor | None = None,
    band: int | None = None,
    *,
    shift_emissions: bool = False,
    renorm_every: int | None = None,
) -> Tensor:
    """Fused Gaussian emissions + forward: ``N`` sequences ``X [N, T, D]`` under ``M`` models -> ``[M, N]``.

    ``covars`` are variances ``[M, K, D]`` (diagonal models) or Cholesky factors ``[M, K, D, D]`` of full
    covariances. The recognition / clustering hot path; equal to :func:`forward_loglik_shared` on the
    cross product of Gaussian emissions but much faster:

    * the Mahalanobis form is expanded in the features ``x_i x_j`` (i <= j), ``x_i`` and 1, so each frame's
      emissions for all pairs are one ``[M*K, F] @ [F, N]`` product (nothing of size ``N*M*T*K`` is built);
    * alpha is carried in the probability domain as ``alpha_hat * exp(log_scale)`` (Rabiner's scaling).
      Each state's density is split as ``exp(g_k) * exp(-maha_k / 2)`` with ``g_k`` its log normaliser;
      ``exp(g_k - max g)`` is folded into the transition matrix and ``max g`` added once per frame, so a
      frame costs one product, one ``exp`` and one multiplication, and ``alpha_hat`` is rescaled to a
      maximum of 1 only every ``renorm_every`` frames (default 8; every factor is <= 1, so nothing can
      overflow in between). ``shift_emissions=True`` also divides each frame's densities by its best
      state's (one more pass per frame; the second stage below);
    * states sit on the middle axis (``[M, K, N]``) so reductions over states vectorise over sequences;
      ended sequences are read off at their last frame (no masking inside the loop).

    Exactness. A scaled value that underflows is below ``tiny`` times the scale in force, and the paths
    through it can gain at most a factor 1 per later frame (the bound of the scaled densities), so all
    losses together cost at most ``T (K + 1) tiny exp(d)`` of the likelihood, ``d`` the largest fall of the
    scaled mass after a rescaling frame. A pair with ``d`` above :func:`_loss_limit` (relative loss
    possibly above the dtype's epsilon) is flagged: flagged models x flagged sequences are rescored
    with shifted emissions (``d`` then counts the misfit relative to the best state only), and pairs
    still flagged by the exact log-space :func:`forward_loglik` (banded for left-right models). This
    catches the case the plain max-rescaled recursion gets wrong: a path far behind the best one that
    wins later. float32/float16 inputs are scored in float64 and the result cast back (float32's range
    would flag most badly fitting pairs).
    """
    if X.dtype != torch.float64:  # narrower types are scored in float64 and cast back (see above)
        wide = _as_float64(log_startprob, log_transmat, X, means, covars, log_endprob)
        return forward_loglik_shared_gaussian(
            wide[0], wide[1], wide[2], lengths, wide[3], wide[4], wide[5], band,
            shift_emissions=shift_emissions, renorm_every=renorm_every).to(X.dtype)
    N, T, D = X.shape
    M, K, _ = means.shape
    lengths = torch.as_tensor(lengths, device=X.device).long()
    if lengths.shape != (N,):
        raise ValueError(f"lengths of shape {tuple(lengths.shape)} do not match the {N} sequences")
    pieces = -(-(M * K * N) // _CHUNK_ELEMENTS)
    if X.device.type == "cpu" and pieces > 1 and N > 1:  # keep the per-frame [M, K, n] tensors cache-sized
        chunk = -(-N // min(pieces, N))
        parts = [forward_loglik_shared_gaussian(log_startprob, log_transmat, X[i:i + chunk], lengths[i:i + chunk],
                                                means, covars, log_endprob, band, shift_emissions=shift_emissions,
                                                renorm_every=renorm_every) for i in range(0, N, chunk)]
        return torch.cat(parts, 1)
    if renorm_every is None:
        renorm_every = 1 if shift_emissions else _renorm_interval(X.dtype)
    full = covars.dim() == 4
    # emission(t) = -maha / 2 = rhs @ lhs[t]: features x_i x_j, x_i and a constant 1 (for -mu'L mu / 2)
    quad, lin, mu_l_mu, log_det, pairs = _expanded_gaussian(means, covars)
    rhs = torch.cat([-0.5 * quad, lin, (-0.5 * mu_l_mu).unsqueeze(-1)], dim=-1).reshape(M * K, -1)
    Xt = X.permute(1, 2, 0).contiguous()  # [T, D, N]: features built time-major
    lhs = torch.cat([_quadratic_features(Xt, pairs, 1), Xt, torch.ones_like(Xt[:, :1])], dim=1)  # [T, F, N]
    g = -0.5 * (log_det + D * math.log(2 * math.pi))  # [M, K] log normalisers
    g_max = g.amax(-1)  # [M]
    w = torch.exp(g - g_max.unsqueeze(-1))  # [M, K], <= 1
    AT = (torch.exp(log_transmat) * w.unsqueeze(-2)).transpose(-1, -2).contiguous()  # [M, K_to, K_from]
    start = (torch.exp(log_startprob) * w).unsqueeze(-1)  # [M, K, 1]
    end = None if log_endprob is None else torch.exp(log_endprob).unsqueeze(-1)
    tiny = torch.finfo(X.dtype).tiny
    # in-place arithmetic and reused buffers save allocations on the no-grad hot path; autograd needs plain ops
    grad = torch.is_grad_enabled() and any(
        t.requires_grad for t in (log_startprob, log_transmat, means, covars, X))
    ebuf = None if grad else torch.empty(M * K, N, dtype=X.dtype, device=X.device)

    def emission(t: int) -> Tensor:
        """Scaled densities ``[M, K, N]`` of frame ``t`` (``exp(-maha/2)``, or over the best state's)."""
        e = torch.mm(rhs, lhs[t]) if grad else torch.mm(rhs, lhs[t], out=ebuf)
        e = e.view(M, K, N)
        s = e.amax(1, keepdim=True) if shift_emissions else None
        if grad:
            return (torch.exp(e - s) if s is not None else torch.exp(e)), s
        return (e.sub_(s) if s is not None else e).exp_(), s

    ll = torch.zeros(M, N, dtype=X.dtype, device=X.device)
    flagged = torch.zeros(M, N, dtype=torch.bool, device=X.device)
    log_scale = lengths.to(X.dtype) * g_max.unsqueeze(-1)  # [M, N]: the folded max g of every frame (+ shifts)
    acc = torch.zeros(M, N, dtype=X.dtype, device=X.device)  # sum of log rescaling factors so far
    peak = torch.zeros_like(acc)  # its running maximum over the rescaling frames
    limit = _loss_limit(X.dtype, T, K)
    ends: dict[int, Tensor] = {}
    for L in torch.unique(lengths).tolist():
        ends[int(L) - 1] = (lengths == L).nonzero().flatten()

    def read_off(a: Tensor, cols: Tensor) -> None:
        nonlocal ll, flagged
        if cols.numel() == N:  # every sequence ends here (all of one length)
            cols = torch.arange(N, device=X.device)
        else:
            a = a[:, :, cols]
        log_tot = torch.log((a if end is None else a * end).sum(1).clamp_min(tiny))  # [M, n]
        last = acc[:, cols] + log_tot
        ll = ll.index_copy(1, cols, log_scale[:, cols] + last)
        flagged = flagged.index_copy(1, cols, peak[:, cols] - last > limit)

    b0, s = emission(0)
    alpha = start * b0
    if s is not None:
        log_scale = log_scale + s.squeeze(1)
    spare = None if grad else torch.empty_like(alpha)
    for t in range(T):
        if t:
            b, s = emission(t)
            if grad:
                alpha = torch.bmm(AT, alpha) * b
            else:
                alpha, spare = torch.bmm(AT, alpha, out=spare).mul_(b), alpha
            if s is not None:
                log_scale = log_scale + s.squeeze(1) if grad else log_scale.add_(s.squeeze(1))
        if t in ends:
            read_off(alpha, ends[t])
        if t == T - 1:
            break
        if t % renorm_every == renorm_every - 1:
            r = alpha.amax(1, keepdim=True).clamp_min(tiny)  # [M, 1, N]
            alpha = alpha / r if grad else alpha.div_(r)
            lr = torch.log(r.squeeze(1))
            acc = acc + lr if grad else acc.add_(lr)
            peak = torch.maximum(peak, acc)
    if not bool(flagged.any()):
        return ll
    mi, ni = flagged.nonzero(as_tuple=True)
    if not shift_emissions:
        # second stage: the robust pass (shifted emissions) on the flagged models x flagged sequences
        mu, nu = torch.unique(mi), torch.unique(ni)
        sub = forward_loglik_shared_gaussian(
            log_startprob[mu], log_transmat[mu], X[nu], lengths[nu], means[mu], covars[mu],
            None if log_endprob is None else log_endprob[mu], band, shift_emissions=True,
        )
        return ll.index_put((mi, ni), sub[torch.searchsorted(mu, mi), torch.searchsorted(nu, ni)])
    log_b = (log_emission_full(X[ni], means[mi], covars[mi]) if full
             else log_emission_diag(X[ni], means[mi], covars[mi]))
    end_l = None if log_endprob is None else log_endprob[mi]
    exact = forward_loglik(log_startprob[mi], log_transmat[mi], log_b, lengths[ni], end_l, band)
    return ll.index_put((mi, ni), exact)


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
    log_startprob: Tensor,
    log_transmat: Tensor,
    log_emission: Tensor,
    lengths: Tensor,
    log_endprob: Tensor | None = None,
    band: int | None = None,
    *,
    renorm_every: int | None = None,
) -> tuple[Tensor, Tensor, Tensor]:
    """:func:`posteriors` by scaled forward-backward (Rabiner), for a batch ``log_emission [B, T, K]``.

    What makes Baum-Welch on small models fast. Each frame's emissions are divided by their best state
    (``b_t <= 1``; padding frames get 1, and with a strict end state they step by the identity so the end
    constraint holds at each sequence's last frame). The forward and the backward recursion are
    independent, so both advance in the same batched product: step ``i`` computes ``u_i = A^T alpha_{i-1}``
    and ``beta_{T-1-i}`` as ``[A^T ; A] @ (b * [u_{i-1} ; beta_{T-i}])``, one ``[2B, K, K] @ [2B, K, 1]``
    call. Each recursion is rescaled by its own sum every ``renorm_every`` steps (default 8 in float64),
    and the posteriors of a frame are normalised by ``Z_t = sum_k alpha_hat_t beta_hat_t``. Sequences
    whose forward or backward mass fell more than :func:`_loss_limit` nats after a rescaling step (where
    underflow may have lost a path that mattered, see :func:`forward_loglik_shared_gaussian`), or that
    overflowed, are recomputed exactly by the log-space :func:`posteriors` (``band`` selects its banded
    recursion). Narrower dtypes are computed in float64 and cast back. Not differentiable (uses ``out=``
    buffers): with autograd on it returns :func:`posteriors`.
    """
    lengths = _check_lengths(log_emission, lengths)
    grad = torch.is_grad_enabled() and any(
        t is not None and t.requires_grad for t in (log_startprob, log_transmat, log_emission, log_endprob))
    if log_emission.dim() != 3 or grad:
        return posteriors(log_startprob, log_transmat, log_emission, lengths, log_endprob, band)
    if log_emission.dtype != torch.float64:  # float32's range would send most long sequences to log space
        wide = _as_float64(log_startprob, log_transmat, log_emission, log_endprob)
        out = posteriors_scaled(wide[0], wide[1], wide[2], lengths, wide[3], band, renorm_every=renorm_every)
        return tuple(t.to(log_emission.dtype) for t in out)  # type: ignore[return-value]
    B, T, K = log_emission.shape
    dt, dev = log_emission.dtype, log_emission.device
    tiny = torch.finfo(dt).tiny
    renorm_every = renorm_every or _renorm_interval(dt)
    valid = torch.arange(T, device=dev) < lengths.unsqueeze(-1)  # [B, T]
    vt = valid.T.unsqueeze(-1)  # [T, B, 1]
    mx = log_emission.amax(-1, keepdim=True)  # [B, T, 1]
    b = torch.exp((log_emission - mx).transpose(0, 1)).masked_fill_(~vt, 1.0)  # [T, B, K]; 1 on padding
    A = torch.exp(log_transmat).expand(B, K, K)
    end = None if log_endprob is None else torch.exp(log_endprob).expand(B, K)
    # Column vectors: forward u_t = A^T alpha_{t-1} (so alpha_t = u_t b_t), u_{t+1} = A^T diag(b_t) u_t; backward
    # beta_t = A diag(b_{t+1}) beta_{t+1}. Each step is one elementwise product and one [2B] batched product.
    At = A.transpose(-1, -2)
    AA = torch.cat([At, A], 0).contiguous()  # [2B, K, K]
    strict_pad = end is not None and bool((~valid).any())
    if strict_pad:
        # a strict end must hold at the last valid frame: padding frames step by the identity instead of A
        eye = torch.eye(K, dtype=dt, device=dev)
        vnext = vt[1:].unsqueeze(-1)  # [T-1, B, 1, 1]: frame t+1 valid
        AAs = torch.cat([torch.where(vnext, At, eye), torch.where(vnext.flip(0), A, eye)], 1).unbind(0)
    rev = torch.arange(T - 1, -1, -1, device=dev)  # time reversal (index_select is cheaper than flip)
    bb = torch.cat([b[:-1], b.index_select(0, rev[:-1])], 1).unsqueeze(-1)  # [T-1, 2B, K, 1]: b_{i-1}, b_{T-i}
    v = torch.empty(T, 2 * B, K, 1, dtype=dt, device=dev)  # v[i] = [u_i ; beta_{T-1-i}]
    c = torch.ones(T, 2 * B, 1, 1, dtype=dt, device=dev)  # rescaling factors (1 off the rescaling steps)
    v[0, :B, :, 0] = torch.exp(log_startprob).expand(B, K)
    v[0, B:, :, 0] = 1.0 if end is None else end
    vs, bs = v.unbind(0), bb.unbind(0)
    tmp = torch.empty(2 * B, K, 1, dtype=dt, device=dev)
    for i in range(T):
        if i:  # v_i = [A^T ; A] diag(b) v_{i-1}
            torch.bmm(AAs[i - 1] if strict_pad else AA, torch.mul(vs[i - 1], bs[i - 1], out=tmp), out=vs[i])
        if i % renorm_every == 0:
            ci = c[i]
            torch.sum(vs[i], -2, keepdim=True, out=ci).clamp_min_(tiny)
            vs[i].div_(ci)
    v, c = v.view(T, 2 * B, K), c.view(T, 2 * B)
    alpha, beta = v[:, :B] * b, v[:, B:].index_select(0, rev)  # [T, B, K], time order
    cf, cb = c[:, :B], c[:, B:]  # forward factor of frame t; backward factor of step t (frame T-1-t)
    ab = alpha * beta
    Z = ab.sum(-1, keepdim=True)  # [T, B, 1]
    gamma = (ab.div_(Z).mul_(vt)).transpose(0, 1)  # [B, T, K]
    log_cf, log_cb = torch.log(cf), torch.log(cb)
    acc_f, acc_b = log_cf.sum(0), log_cb.sum(0)
    last_f = acc_f + torch.log((alpha[-1] if end is None else alpha[-1] * end).sum(-1).clamp_min(tiny))
    start_b = (v[0, :B] * b[0] * beta[0]).sum(-1)
    last_b = acc_b + torch.log(start_b.clamp_min(tiny))
    peak_f = log_cf.cumsum(0).amax(0).clamp_min(0.0)
    peak_b = log_cb.cumsum(0).amax(0).clamp_min(0.0)
    loglik = last_f + (mx.squeeze(-1) * valid).sum(-1)
    if T > 1:
        # xi_t(i, j) = alpha_hat_t(i) a_ij b_{t+1}(j) beta_hat_{t+1}(j) / (cf_{t+1} Z_{t+1})
        r = b[1:] * beta[1:] * (vt[1:] / (cf[1:].unsqueeze(-1) * Z[1:]))
        xi_sum = torch.bmm(alpha[:-1].permute(1, 2, 0), r.transpose(0, 1)) * A
    else:
        xi_sum = torch.zeros_like(A)
    limit = _loss_limit(dt, T, K)
    ok = torch.isfinite(loglik + Z.sum(0).squeeze(-1)) & (Z.amin(0).squeeze(-1) > 0)  # no overflow, no empty frame
    redo = (peak_f - last_f > limit) | (peak_b - last_b > limit) | ~ok
    if bool(redo.any()):
        i = redo.nonzero().flatten()
        end_i = None if log_endprob is None else log_endprob.expand(B, K)[i]
        g_i, x_i, l_i = posteriors(log_startprob.expand(B, K)[i], log_transmat.expand(B, K, K)[i],
                                   log_emission[i], lengths[i], end_i, band)
        gamma, xi_sum, loglik = gamma.index_copy(0, i, g_i), xi_sum.index_copy(0, i, x_i), loglik.index_copy(0, i, l_i)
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
