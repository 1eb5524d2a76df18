"""The fast scaled recursions of the two hot paths, their exactness bound, and the fallback to log space.

* :func:`forward_loglik_shared_gaussian`: bank scoring, ``N`` sequences under ``M`` Gaussian HMMs (eqs. 2-3,
  16, 18), emissions fused into the recursion;
* :func:`posteriors_scaled`: the Baum-Welch E-step over a batch of (sequence, model) pairs;
* :func:`forward_pairs`, :func:`posteriors_pairs`, :func:`viterbi_pairs`: the same over precomputed emissions
  of ``B`` pairs, by the compiled per-frame kernels (:mod:`cimodel.hmm.kernels`) when they are built: no
  Python loop over frames, which is what long sequences need.

Both run Rabiner's scaled recursions in the probability domain, rescale only every few frames, bound what
underflow can have lost (:func:`loss_limit`), and recompute exactly, with the log-space recursions of
:mod:`cimodel.hmm.inference`, the sequences where that bound exceeds the dtype's precision.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

from . import kernels
from .emissions import expanded_gaussian, log_emission_diag, log_emission_full, quadratic_features
from .inference import forward_loglik, posteriors, viterbi
from .sequences import check_lengths

__all__ = ["forward_loglik_shared_gaussian", "posteriors_scaled", "loss_limit", "renorm_interval", "as_float64",
           "forward_pairs", "posteriors_pairs", "viterbi_pairs"]


def as_float64(*tensors: Tensor | None) -> list[Tensor | None]:
    """The scaled recursions run in float64 (float32's exponent range would flag most long sequences)."""
    return [None if t is None else t.to(torch.float64) for t in tensors]


# Sequences per call of the bank's recursion on the CPU: the per-frame [M, K, n] tensors stay near 512 KiB in
# float64 (three of them fit a core's L2 cache); ~10 % faster than one [M, K, N] block of 800 KiB in
# benchmarks/hmm_bench.py (a).
_CHUNK_ELEMENTS = 1 << 16
# On an accelerator the pieces only bound memory: [M, K, n] tensors of at most 2^24 values (128 MiB in float64),
# so a bank of 1e3 models x 1e4 sequences runs in a few GiB.
_DEVICE_CHUNK_ELEMENTS = 1 << 24


def renorm_interval(dtype: torch.dtype) -> int:
    """Frames between rescalings of the scaled recursions: 8 in float64, 2 in narrower types (every factor is
    at most 1, so the scaled mass only decays in between; float32 underflows after ~87 nats)."""
    return 8 if dtype == torch.float64 else 2


def loss_limit(dtype: torch.dtype, T: int, K: int) -> float:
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
    covariances. The recognition / clustering hot path; equal to :func:`~cimodel.hmm.inference.forward_loglik`
    on the cross product of Gaussian emissions but much faster:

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
    scaled mass after a rescaling frame. A pair with ``d`` above :func:`loss_limit` (relative loss
    possibly above the dtype's epsilon) is flagged: flagged models x flagged sequences are rescored
    with shifted emissions (``d`` then counts the misfit relative to the best state only), and pairs
    still flagged by the exact log-space :func:`forward_loglik` (banded for left-right models). This
    catches the case the plain max-rescaled recursion gets wrong: a path far behind the best one that
    wins later. float32/float16 inputs are scored in float64 and the result cast back (float32's range
    would flag most badly fitting pairs).
    """
    if X.dtype != torch.float64:  # narrower types are scored in float64 and cast back (see above)
        wide = as_float64(log_startprob, log_transmat, X, means, covars, log_endprob)
        return forward_loglik_shared_gaussian(
            wide[0], wide[1], wide[2], lengths, wide[3], wide[4], wide[5], band,
            shift_emissions=shift_emissions, renorm_every=renorm_every).to(X.dtype)
    N, T, D = X.shape
    M, K, _ = means.shape
    lengths = torch.as_tensor(lengths, device=X.device).long()
    if lengths.shape != (N,):
        raise ValueError(f"lengths of shape {tuple(lengths.shape)} do not match the {N} sequences")
    pieces = -(-(M * K * N) // (_CHUNK_ELEMENTS if X.device.type == "cpu" else _DEVICE_CHUNK_ELEMENTS))
    if pieces > 1 and N > 1:  # per-frame [M, K, n] tensors cache-sized (CPU) or memory-bounded (GPU)
        chunk = -(-N // min(pieces, N))
        parts = [forward_loglik_shared_gaussian(log_startprob, log_transmat, X[i:i + chunk], lengths[i:i + chunk],
                                                means, covars, log_endprob, band, shift_emissions=shift_emissions,
                                                renorm_every=renorm_every) for i in range(0, N, chunk)]
        return torch.cat(parts, 1)
    if renorm_every is None:
        renorm_every = 1 if shift_emissions else renorm_interval(X.dtype)
    full = covars.dim() == 4
    # emission(t) = -maha / 2 = rhs @ lhs[t]: features x_i x_j, x_i and a constant 1 (for -mu'L mu / 2)
    quad, lin, mu_l_mu, log_det, pairs = expanded_gaussian(means, covars)
    rhs = torch.cat([-0.5 * quad, lin, (-0.5 * mu_l_mu).unsqueeze(-1)], dim=-1).reshape(M * K, -1)
    Xt = X.permute(1, 2, 0).contiguous()  # [T, D, N]: features built time-major
    lhs = torch.cat([quadratic_features(Xt, pairs, 1), Xt, torch.ones_like(Xt[:, :1])], dim=1)  # [T, F, N]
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
    limit = loss_limit(X.dtype, T, K)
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
        flagged = flagged.index_copy(1, cols, ~(peak[:, cols] - last <= limit))  # NaN (overflow) too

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
    whose forward or backward mass fell more than :func:`loss_limit` nats after a rescaling step (where
    underflow may have lost a path that mattered, see :func:`forward_loglik_shared_gaussian`), or that
    overflowed, are recomputed exactly by the log-space :func:`posteriors` (``band`` selects its banded
    recursion). Narrower dtypes are computed in float64 and cast back. Not differentiable (uses ``out=``
    buffers): with autograd on it returns :func:`posteriors`.
    """
    lengths = check_lengths(log_emission, lengths)
    grad = torch.is_grad_enabled() and any(
        t is not None and t.requires_grad for t in (log_startprob, log_transmat, log_emission, log_endprob))
    if log_emission.dim() != 3 or grad:
        return posteriors(log_startprob, log_transmat, log_emission, lengths, log_endprob, band)
    if log_emission.dtype != torch.float64:  # float32's range would send most long sequences to log space
        wide = as_float64(log_startprob, log_transmat, log_emission, log_endprob)
        out = posteriors_scaled(wide[0], wide[1], wide[2], lengths, wide[3], band, renorm_every=renorm_every)
        return tuple(t.to(log_emission.dtype) for t in out)  # type: ignore[return-value]
    B, T, K = log_emission.shape
    dt, dev = log_emission.dtype, log_emission.device
    tiny = torch.finfo(dt).tiny
    renorm_every = renorm_every or renorm_interval(dt)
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
    limit = loss_limit(dt, T, K)
    ok = torch.isfinite(loglik + Z.sum(0).squeeze(-1)) & (Z.amin(0).squeeze(-1) > 0)  # no overflow, no empty frame
    redo = (peak_f - last_f > limit) | (peak_b - last_b > limit) | ~ok
    if bool(redo.any()):
        i = redo.nonzero().flatten()
        end_i = None if log_endprob is None else log_endprob.expand(B, K)[i]
        g_i, x_i, l_i = posteriors(log_startprob.expand(B, K)[i], log_transmat.expand(B, K, K)[i],
                                   log_emission[i], lengths[i], end_i, band)
        gamma, xi_sum, loglik = gamma.index_copy(0, i, g_i), xi_sum.index_copy(0, i, x_i), loglik.index_copy(0, i, l_i)
    return gamma, xi_sum, loglik


def _frame_shift(log_b: Tensor) -> tuple[Tensor, Tensor]:
    """Emission probabilities divided by each frame's best state, and the log shifts ``[B, T]``. (A NaN density,
    from an expanded form that overflowed far from every state, counts as zero.)"""
    mx = torch.nan_to_num(log_b.amax(-1, keepdim=True), nan=0.0, posinf=0.0, neginf=0.0)
    return torch.exp(log_b - mx), mx.squeeze(-1)


def _shift_total(shift: Tensor, lengths: Tensor) -> Tensor:
    """The frame shifts of each sequence summed over its own frames."""
    T = shift.shape[-1]
    if bool((lengths == T).all()):
        return shift.sum(-1)
    return (shift * (torch.arange(T, device=shift.device) < lengths.unsqueeze(-1))).sum(-1)


def posteriors_pairs(log_startprob: Tensor, log_transmat: Tensor, log_b: Tensor, lengths: Tensor, owner: Tensor,
                     log_endprob: Tensor | None = None, band: int | None = None) -> tuple[Tensor, Tensor, Tensor]:
    """Posteriors of ``B`` sequences, each under its model (``owner [B]`` into ``[M, ...]`` parameters).

    The compiled scaled forward-backward where available (exact log-space kernel for the pairs its underflow
    bound flags), else :func:`cimodel.hmm.scaled.posteriors_scaled`.

    Returns:
        ``gamma [B, T, K]`` (zero on padding), ``xi_sum [B, K, K]`` and log-likelihoods ``[B]``.
    """
    if not kernels.usable(log_b, log_startprob, log_transmat) or log_b.dtype != torch.float64:
        log_b = torch.nan_to_num(log_b, nan=-math.inf, posinf=math.inf, neginf=-math.inf)  # NaN: the expanded form overflowed (density 0)
        end = None if log_endprob is None else log_endprob[owner]
        return posteriors_scaled(log_startprob[owner], log_transmat[owner], log_b, lengths, end, band)
    b, shift = _frame_shift(log_b)  # NaN densities (overflow far from every state) flag the pair: exact kernel
    end = None if log_endprob is None else torch.exp(log_endprob)
    gamma, xi, ll, flag = kernels.forward_backward(b, lengths, torch.exp(log_startprob), torch.exp(log_transmat),
                                                   owner, end)
    ll = ll + _shift_total(shift, lengths)
    if bool(flag.any()):
        i = flag.nonzero().flatten()
        g_i, x_i, l_i = kernels.forward_backward_log(log_b[i], lengths[i], log_startprob, log_transmat, owner[i],
                                                     log_endprob)
        gamma, xi, ll = gamma.index_copy(0, i, g_i), xi.index_copy(0, i, x_i), ll.index_copy(0, i, l_i)
    return gamma, xi, ll


def forward_pairs(log_startprob: Tensor, log_transmat: Tensor, log_b: Tensor, lengths: Tensor, owner: Tensor,
                  log_endprob: Tensor | None = None, band: int | None = None) -> Tensor:
    """Log-likelihoods ``[B]`` of ``B`` sequences, each under its model (``owner [B]`` into ``[M, ...]``).

    The compiled scaled forward pass where available (pairs its underflow bound flags are redone by the exact
    log-space kernel), else the exact log-space :func:`cimodel.hmm.inference.forward_loglik`. Differentiable
    only through the latter (autograd on selects it).
    """
    if not kernels.usable(log_b, log_startprob, log_transmat) or log_b.dtype != torch.float64:
        log_b = torch.nan_to_num(log_b, nan=-math.inf, posinf=math.inf, neginf=-math.inf)  # NaN: the expanded form overflowed (density 0)
        end = None if log_endprob is None else log_endprob[owner]
        return forward_loglik(log_startprob[owner], log_transmat[owner], log_b, lengths, end, band)
    B, T, K = log_b.shape
    b, shift = _frame_shift(log_b)  # NaN densities (overflow far from every state) flag the pair: exact kernel
    end = None if log_endprob is None else torch.exp(log_endprob)
    ll, flag = kernels.forward(b, lengths, torch.exp(log_startprob), torch.exp(log_transmat), owner, end,
                               loss_limit(torch.float64, T, K))
    ll = ll + _shift_total(shift, lengths)
    if bool(flag.any()):
        i = flag.nonzero().flatten()
        ll = ll.index_copy(0, i, kernels.forward_log(log_b[i], lengths[i], log_startprob, log_transmat, owner[i],
                                                     log_endprob))
    return ll


def viterbi_pairs(log_startprob: Tensor, log_transmat: Tensor, log_b: Tensor, lengths: Tensor, owner: Tensor,
                  log_endprob: Tensor | None = None, band: int | None = None) -> tuple[Tensor, Tensor]:
    """Viterbi paths ``[B, T]`` (``-1`` on padding) and scores ``[B]`` of ``B`` sequences under their models
    (compiled kernel where available, else :func:`cimodel.hmm.inference.viterbi`)."""
    if not kernels.usable(log_b, log_startprob, log_transmat) or log_b.dtype != torch.float64:
        log_b = torch.nan_to_num(log_b, nan=-math.inf, posinf=math.inf, neginf=-math.inf)  # NaN: the expanded form overflowed (density 0)
        end = None if log_endprob is None else log_endprob[owner]
        return viterbi(log_startprob[owner], log_transmat[owner], log_b, lengths, end, band)
    return kernels.viterbi(log_b, lengths, log_startprob, log_transmat, owner, log_endprob)
