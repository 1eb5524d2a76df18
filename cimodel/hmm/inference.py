"""Pure, batched, exact HMM inference in log space on padded sequences (no module state, no loop over sequences).

Every function works on arbitrary leading batch dimensions ``...`` so one call can hold ``[N]`` sequences
against one model, ``[B]`` (sequence, model) pairs during fitting, or the ``[N, M]`` cross product of
sequences and models. Shapes (``K`` states, ``T`` padded length):

* ``log_startprob``  ``[..., K]``      log pi
* ``log_transmat``   ``[..., K, K]``   log A, row = from-state
* ``log_emission``   ``[..., T, K]``   log b_k(x_t)
* ``lengths``        ``[...]``         true length of each sequence (>= 1)
* ``log_endprob``    ``[..., K]``      optional final-state constraint (``0`` allowed, ``-inf`` not)
* ``band``           ``int | None``    the largest jump of a left-right model (exact banded recursions)

Each dense step rescales by the running maximum before a matrix product; each banded step (left-right
models) adds the band's terms with ``logaddexp``, exact however badly a sequence fits; structural zeros
(``log A = -inf``) stay exact. These are the references: the fast scaled recursions of
:mod:`cimodel.hmm.scaled` fall back to them wherever their underflow bound cannot vouch for a result.
"""

from __future__ import annotations

import torch
from torch import Tensor

from .sequences import check_lengths

__all__ = ["forward", "forward_loglik", "backward", "posteriors", "viterbi", "check_normalised"]


def _log_matvec(log_v: Tensor, A: Tensor, *, transpose: bool = False) -> Tensor:
    """``log( exp(log_v) @ A )`` (or ``@ A^T``) computed stably; ``log_v [..., K]``, ``A [..., K, K]``."""
    m = log_v.max(dim=-1, keepdim=True).values
    m = torch.where(torch.isfinite(m), m, torch.zeros_like(m))
    At = A.transpose(-1, -2) if transpose else A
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


def _forward_pass(
    log_startprob: Tensor,
    log_transmat: Tensor,
    log_emission: Tensor,
    lengths: Tensor,
    band: int | None,
    keep_lattice: bool,
) -> tuple[Tensor, list[Tensor] | None]:
    """The one forward loop: ``log alpha`` of each sequence's last frame, and the lattice if asked for.

    A frame at or past a sequence's length holds its last valid value (no masking before the shortest ends).
    """
    le = _time_major(log_emission)
    step = _forward_stepper(log_transmat, band)
    la = _start(log_startprob, band) + le[0]
    alphas = [la] if keep_lattice else None
    min_len = int(lengths.min()) if lengths.numel() else 0
    for t in range(1, le.shape[0]):
        nxt = step(la) + le[t]
        la = torch.where((t < lengths).unsqueeze(-1), nxt, la) if t >= min_len else nxt
        if alphas is not None:
            alphas.append(la)
    return la, alphas


def forward(
    log_startprob: Tensor,
    log_transmat: Tensor,
    log_emission: Tensor,
    lengths: Tensor,
    log_endprob: Tensor | None = None,
    band: int | None = None,
) -> tuple[Tensor, Tensor]:
    """Forward algorithm in log space (Rabiner's alpha recursion, eq. 1's likelihood ``log P(x | lambda)``).

    Args:
        log_startprob, log_transmat, log_emission, lengths, log_endprob, band: see the module docstring.

    Returns:
        ``log_alpha [..., T, K]`` (frames at or past a sequence's length hold its last valid value) and the
        sequence log-likelihoods ``[...]``. Differentiable.

    Raises:
        ValueError: ``lengths`` do not match the batch or the padded length.
    """
    lengths = check_lengths(log_emission, lengths)
    la, alphas = _forward_pass(log_startprob, log_transmat, log_emission, lengths, band, True)
    return torch.stack(alphas, dim=-2), torch.logsumexp(_end_term(la, log_endprob), dim=-1)


def forward_loglik(
    log_startprob: Tensor,
    log_transmat: Tensor,
    log_emission: Tensor,
    lengths: Tensor,
    log_endprob: Tensor | None = None,
    band: int | None = None,
) -> Tensor:
    """Only the log-likelihoods ``[...]`` of :func:`forward` (the alpha lattice is not kept)."""
    lengths = check_lengths(log_emission, lengths)
    la, _ = _forward_pass(log_startprob, log_transmat, log_emission, lengths, band, False)
    return torch.logsumexp(_end_term(la, log_endprob), dim=-1)


def backward(
    log_transmat: Tensor,
    log_emission: Tensor,
    lengths: Tensor,
    log_endprob: Tensor | None = None,
    band: int | None = None,
) -> Tensor:
    """Backward algorithm in log space (Rabiner's beta recursion).

    Returns:
        ``log_beta [..., T, K]`` with ``beta_{T_i - 1}`` = the end probabilities (1 without ``log_endprob``);
        padding frames hold that same end value.
    """
    lengths = check_lengths(log_emission, lengths)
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
    """Forward-backward posteriors (the E-step of Baum-Welch).

    Returns:
        State posteriors ``gamma [..., T, K]`` (zero on padding), summed transition posteriors
        ``xi_sum [..., K, K]`` (expected transition counts) and log-likelihoods ``[...]``.

    Raises:
        ValueError: a sequence's posteriors cannot be resolved (see :func:`check_normalised`).
    """
    lengths = check_lengths(log_emission, lengths)
    log_alpha, loglik = forward(log_startprob, log_transmat, log_emission, lengths, log_endprob, band)
    log_beta = backward(log_transmat, log_emission, lengths, log_endprob, band)
    T, K = log_emission.shape[-2:]
    t_idx = torch.arange(T, device=log_emission.device)
    valid = t_idx < lengths.unsqueeze(-1)  # [..., T]
    ll = loglik.unsqueeze(-1).unsqueeze(-1)
    gamma = torch.exp(log_alpha + log_beta - ll) * valid.unsqueeze(-1)
    check_normalised(gamma, valid, loglik)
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


def check_normalised(gamma: Tensor, valid: Tensor, loglik: Tensor) -> None:
    """Raise ``ValueError`` unless every valid frame's posteriors sum to 1.

    They do not for a sequence of probability 0 (log-likelihood ``-inf``: frames beyond every state's reach,
    e.g. ``1e160`` against unit variances) or one so improbable (log-likelihood below about ``-1e10``) that
    ``exp(log alpha + log beta - log P)`` loses its normalisation to the rounding of ``log P``: the state
    posteriors of such a sequence cannot be resolved in this dtype."""
    tol = max(1e-6, 1e3 * torch.finfo(gamma.dtype).eps)
    off = (~((gamma.sum(-1) - 1).abs() <= tol) & valid).any(-1)  # NaN counts as off
    if bool(off.any()):
        worst = float(loglik[off].min())
        raise ValueError(f"the state posteriors of {int(off.sum())} sequence(s) cannot be resolved: log-likelihood "
                         f"{worst:.3g} (frames far outside every state's reach)")


def viterbi(
    log_startprob: Tensor,
    log_transmat: Tensor,
    log_emission: Tensor,
    lengths: Tensor,
    log_endprob: Tensor | None = None,
    band: int | None = None,
) -> tuple[Tensor, Tensor]:
    """Viterbi decoding in log space.

    Returns:
        The most likely state paths ``[..., T]`` (``-1`` on padding) and their log-probabilities ``[...]``.
    """
    lengths = check_lengths(log_emission, lengths)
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
