"""Batched Baum-Welch: initialisation, sufficient statistics (E-step), re-estimation (M-step), the fit driver.

Parameters of ``M`` models travel as one :class:`~cimodel.hmm.params.StackedParams`; the sequences of all
models travel in one padded batch with ``owner [B]`` naming the model each sequence trains, so fitting 50
models is one E-step per iteration (:func:`fit_models`). Statistics are kept (:class:`SufficientStatistics`),
so a prototype can absorb one more demonstration against its own weight ``n`` without its past sequences —
the paper's over-weighting re-estimation (Sec. IV-B).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, fields
from typing import Any

import numpy as np
import torch
from scipy.cluster.vq import kmeans2
from torch import Tensor

from .params import StackedParams, check_compatible, stack_parameters
from .scaled import posteriors_scaled
from .sequences import pad_sequences, sequence_weights

__all__ = ["SufficientStatistics", "e_step", "m_step", "floor_covariances", "initialise", "fit_models"]


@dataclass
class SufficientStatistics:
    """Expected counts of Baum-Welch for ``M`` models (``[M, ...]``), weighted by sequence weights.

    ``weight`` is the total sequence weight behind the statistics (``n`` for a prototype built from
    ``n`` sequences); ``loglik`` the weighted total log-likelihood of those sequences at the E-step.
    Statistics add: ``a + b`` pools two sets of sequences, ``w * a`` re-weights them.
    """

    start: Tensor  # [M, K]
    trans: Tensor  # [M, K, K]
    post: Tensor  # [M, K]
    obs: Tensor  # [M, K, D]
    obs2: Tensor  # [M, K, D] (diag) | [M, K, D, D] (full)
    weight: Tensor  # [M]
    loglik: Tensor  # [M]

    def __add__(self, other: "SufficientStatistics") -> "SufficientStatistics":
        return SufficientStatistics(*(getattr(self, f.name) + getattr(other, f.name) for f in fields(self)))

    def __mul__(self, w: float | Tensor) -> "SufficientStatistics":
        w = torch.as_tensor(w, dtype=self.start.dtype, device=self.start.device)
        out = []
        for f in fields(self):
            v = getattr(self, f.name)
            out.append(v * w.reshape(-1, *([1] * (v.dim() - 1))) if w.dim() else v * w)
        return SufficientStatistics(*out)

    __rmul__ = __mul__

    def select(self, index: int | slice | Tensor) -> "SufficientStatistics":
        """Statistics of a subset of the stacked models (an int keeps a leading dim of 1)."""
        if isinstance(index, int):
            index = slice(index, index + 1)
        return SufficientStatistics(*(getattr(self, f.name)[index] for f in fields(self)))

    def where(self, mask: Tensor, other: "SufficientStatistics") -> "SufficientStatistics":
        """Models where ``mask [M]`` is True from ``self``, the others from ``other``."""
        return SufficientStatistics(*(
            torch.where(mask.reshape(-1, *([1] * (getattr(self, f.name).dim() - 1))), getattr(self, f.name),
                        getattr(other, f.name)) for f in fields(self)))

    @staticmethod
    def stack(items: list["SufficientStatistics"]) -> "SufficientStatistics":
        return SufficientStatistics(
            *(torch.cat([getattr(s, f.name) for s in items], 0) for f in fields(SufficientStatistics))
        )

    def to_dict(self) -> dict[str, Tensor]:
        return {f.name: getattr(self, f.name) for f in fields(self)}

    @staticmethod
    def from_dict(d: dict[str, Tensor]) -> "SufficientStatistics":
        return SufficientStatistics(**{f.name: d[f.name] for f in fields(SufficientStatistics)})


def _scatter(values: Tensor, owner: Tensor, n_models: int) -> Tensor:
    """Per-sequence ``values [B, ...]`` summed into their models -> ``[M, ...]``."""
    if n_models == 1:
        return values.sum(0, keepdim=True)
    out = torch.zeros((n_models, *values.shape[1:]), dtype=values.dtype, device=values.device)
    return out.index_add_(0, owner, values)


def e_step(params: StackedParams, X: Tensor, lengths: Tensor, owner: Tensor, weights: Tensor,
           n_models: int) -> SufficientStatistics:
    """Expected sufficient statistics of the padded batch ``X [B, T, D]`` (forward-backward).

    Args:
        params: the ``M`` models.
        X, lengths: the padded batch.
        owner: ``[B]`` the model each sequence belongs to.
        weights: ``[B]`` scale each sequence's counts.
        n_models: ``M``.
    """
    log_end = None if params.log_endprob is None else params.log_endprob[owner]
    # Rabiner's scaled recursion; sequences it may get wrong are redone in exact (banded) log space
    gamma, xi_sum, ll = posteriors_scaled(params.log_startprob[owner], params.log_transmat[owner],
                                          params.log_emission(X, owner), lengths, log_end, params.band)
    w = weights.to(X.dtype)
    wg = gamma * w[:, None, None]
    M = n_models
    start = _scatter(wg[:, 0, :], owner, M)
    trans = _scatter(xi_sum * w[:, None, None], owner, M)
    post = _scatter(wg.sum(1), owner, M)
    D = X.shape[-1]
    if params.covariance_type == "diag":
        moments = _scatter(torch.bmm(wg.transpose(1, 2), torch.cat([X, X * X], -1)), owner, M)  # [M, K, 2D]
        obs, obs2 = moments[..., :D].contiguous(), moments[..., D:].contiguous()
    else:
        obs = _scatter(torch.bmm(wg.transpose(1, 2), X), owner, M)
        obs2 = _scatter(torch.einsum("btk,btd,bte->bkde", wg, X, X), owner, M)
    return SufficientStatistics(start, trans, post, obs, obs2, _scatter(w, owner, M), _scatter(w * ll, owner, M))


def floor_covariances(covars: Tensor, covariance_type: str, min_covar: float) -> Tensor:
    """Covariance floor applied at every M-step: variances ``>= min_covar`` (diag), eigenvalues
    ``>= min_covar`` (full, symmetrised first)."""
    if covariance_type == "diag":
        return covars.clamp_min(min_covar)
    sym = 0.5 * (covars + covars.transpose(-1, -2))
    evals, evecs = torch.linalg.eigh(sym)
    if bool((evals >= min_covar).all()):
        return sym
    evals = evals.clamp_min(min_covar)
    return evecs @ torch.diag_embed(evals) @ evecs.transpose(-1, -2)


def m_step(stats: SufficientStatistics, previous: StackedParams, start_mask: Tensor, trans_mask: Tensor,
           min_covar: float) -> StackedParams:
    """Maximum-likelihood re-estimation (Rabiner's formulas for multiple sequences, weighted).

    States or rows without any expected count keep their previous parameters; structural zeros
    (``start_mask``/``trans_mask`` False) stay exactly zero; covariances are floored
    (:func:`floor_covariances`).
    """
    eps = 1e-300 if stats.start.dtype == torch.float64 else 1e-30
    start = stats.start * start_mask
    s_sum = start.sum(-1, keepdim=True)
    log_start = torch.where(s_sum > eps, torch.log(start / s_sum.clamp_min(eps)), previous.log_startprob)

    trans = stats.trans * trans_mask
    t_sum = trans.sum(-1, keepdim=True)
    log_trans = torch.where(t_sum > eps, torch.log(trans / t_sum.clamp_min(eps)), previous.log_transmat)

    post = stats.post
    seen = post > 1e-10
    denom = post.clamp_min(1e-10).unsqueeze(-1)
    means = torch.where(seen.unsqueeze(-1), stats.obs / denom, previous.means)
    if previous.covariance_type == "diag":
        var = (stats.obs2 - 2 * means * stats.obs + means * means * post.unsqueeze(-1)) / denom
        covars = torch.where(seen.unsqueeze(-1), var, previous.covars)
    else:
        outer = stats.obs.unsqueeze(-1) * means.unsqueeze(-2)
        cov = (
            stats.obs2 - outer - outer.transpose(-1, -2) + means.unsqueeze(-1) * means.unsqueeze(-2) * post[..., None, None]
        ) / denom.unsqueeze(-1)
        covars = torch.where(seen[..., None, None], cov, previous.covars)
    covars = floor_covariances(covars, previous.covariance_type, min_covar)
    return StackedParams(log_start, log_trans, means, covars, previous.covariance_type, previous.log_endprob,
                         previous.band)


# ---------------------------------------------------------------------- initialisation
def _uniform_segmentation_stats(X: Tensor, lengths: Tensor, owner: Tensor, w: Tensor, M: int, K: int,
                                cov_type: str) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """Hard state assignment by uniform segmentation along time, as sufficient statistics."""
    B, T, D = X.shape
    t = torch.arange(T, device=X.device)
    seg = torch.clamp((t[None, :] * K) // lengths[:, None], max=K - 1)  # [B, T]
    valid = t[None, :] < lengths[:, None]
    gamma = torch.nn.functional.one_hot(seg, K).to(X.dtype) * valid[..., None]
    wg = gamma * w[:, None, None]

    def scatter(values):
        out = torch.zeros((M, *values.shape[1:]), dtype=values.dtype, device=values.device)
        return out.index_add_(0, owner, values)

    post = scatter(wg.sum(1))
    obs = scatter(torch.einsum("btk,btd->bkd", wg, X))
    if cov_type == "diag":
        obs2 = scatter(torch.einsum("btk,btd->bkd", wg, X * X))
    else:
        obs2 = scatter(torch.einsum("btk,btd,bte->bkde", wg, X, X))
    # transition counts of the hard path
    moved = valid[:, 1:]
    frm, to = seg[:, :-1], seg[:, 1:]
    trans = torch.zeros(B, K, K, dtype=X.dtype, device=X.device)
    idx_b = torch.arange(B, device=X.device)[:, None].expand_as(frm)
    trans.index_put_((idx_b[moved], frm[moved], to[moved]), w[idx_b[moved]], accumulate=True)
    return post, obs, obs2, scatter(trans)


def initialise(models: Sequence[Any], X: Tensor, lengths: Tensor, owner: Tensor, w: Tensor) -> StackedParams:
    """Initial parameters of ``models`` from their sequences (the padded batch ``X``, ``owner``, weights ``w``).

    Left-right models: uniform segmentation along time; ergodic models: k-means++ (seeded by each model's
    ``seed``) on its frames. A state's covariance falls back to the model's pooled covariance when too few
    frames fall in it; transitions get the hard path's counts plus a pseudo-count of 0.1 on every allowed
    entry; the start distribution is uniform over the allowed start states.
    """
    M = len(models)
    m0 = models[0]
    K, D, cov_type = m0.n_states, m0.n_features, m0.covariance_type
    dt, dev = m0.dtype, m0.device
    params = stack_parameters(models)
    t = torch.arange(X.shape[1], device=dev)
    valid = (t[None, :] < lengths[:, None]).to(dt) * w[:, None]
    # pooled (per-model) moments: fallback for states without frames and the covariance baseline
    cnt = torch.zeros(M, dtype=dt, device=dev).index_add_(0, owner, valid.sum(1))
    s1 = torch.zeros(M, D, dtype=dt, device=dev).index_add_(0, owner, torch.einsum("bt,btd->bd", valid, X))
    s2 = torch.zeros(M, D, D, dtype=dt, device=dev).index_add_(0, owner, torch.einsum("bt,btd,bte->bde", valid, X, X))
    g_mean = s1 / cnt[:, None]
    g_cov = s2 / cnt[:, None, None] - g_mean[:, :, None] * g_mean[:, None, :]
    g_cov = floor_covariances(g_cov + m0.min_covar * torch.eye(D, dtype=dt, device=dev), "full", m0.min_covar)
    g_var = torch.diagonal(g_cov, dim1=-2, dim2=-1)
    start_mask = torch.stack([m.start_mask for m in models])
    trans_mask = torch.stack([m.trans_mask for m in models])
    lr = torch.tensor([m.topology == "left-right" for m in models], device=dev)

    post, obs, obs2, trans = _uniform_segmentation_stats(X, lengths, owner, w, M, K, cov_type)
    # k-means for ergodic models (init only: a per-model loop over scipy is acceptable here)
    for i in (~lr).nonzero().flatten().tolist():
        sel = owner == i
        frames = torch.cat([X[b, : lengths[b]] for b in sel.nonzero().flatten().tolist()]).cpu().double().numpy()
        k = min(K, len(frames))
        _, labels = kmeans2(frames, k, minit="++", seed=models[i].seed)
        onehot = np.eye(K)[labels]
        xt = torch.from_numpy(frames).to(dt)
        g = torch.from_numpy(onehot).to(dt)
        post[i] = g.sum(0).to(dev)
        obs[i] = (g.T @ xt).to(dev)
        obs2[i] = (torch.einsum("nk,nd->kd", g, xt * xt) if cov_type == "diag" else torch.einsum("nk,nd,ne->kde", g, xt, xt)).to(dev)
        trans[i] = torch.ones(K, K, dtype=dt, device=dev)
    seen = post > 0.5
    denom = post.clamp_min(1e-10)[..., None]
    means = torch.where(seen[..., None], obs / denom, g_mean[:, None, :].expand(M, K, D))
    if cov_type == "diag":
        var = obs2 / denom - means * means
        ok = post > 1.5
        covars = torch.where(ok[..., None], var, g_var[:, None, :].expand(M, K, D))
    else:
        cov = obs2 / denom[..., None] - means[..., :, None] * means[..., None, :]
        ok = post > D + 0.5
        covars = torch.where(ok[..., None, None], cov, g_cov[:, None].expand(M, K, D, D))
    covars = floor_covariances(covars, cov_type, m0.min_covar)
    # transitions: hard-path counts plus a small pseudo-count on every allowed entry
    tm = trans_mask.to(dt)
    trans = (trans + 0.1 * tm) * tm
    transmat = trans / trans.sum(-1, keepdim=True)
    sm = start_mask.to(dt)
    startprob = sm / sm.sum(-1, keepdim=True)
    return StackedParams(torch.log(startprob), torch.log(transmat), means, covars, cov_type, params.log_endprob,
                         params.band)


# ---------------------------------------------------------------------- the fit driver
def fit_models(
    models: Sequence[Any],
    sequence_groups: Sequence[Sequence[Tensor] | Tensor],
    weights: Sequence[Sequence[float] | Tensor | None] | None = None,
    n_iter: int | None = None,
    tol: float | None = None,
    *,
    init: bool = True,
) -> list[Any]:
    """Fit ``M`` independent models, each on its own sequences, in one batched Baum-Welch run.

    All sequences of all models share one padded batch; each E-step is a single forward-backward call over
    it. Models stop individually when their log-likelihood gain drops below ``tol`` (their parameters are
    then frozen while the others continue).

    Args:
        models: compatible :class:`~cimodel.hmm.GaussianHMM` (same states, features, covariance type).
        sequence_groups: the sequences of each model.
        weights: per-sequence weights of each group (``None``: ones).
        n_iter, tol: override the first model's ``n_iter`` / ``tol``.
        init: initialise first (:func:`initialise`); ``False`` starts from the models' current parameters.

    Returns:
        The models, fitted in place, each with its ``statistics_``, ``n_sequences_``, ``monitor_`` (the
        log-likelihood of each iteration before its M-step, as hmmlearn) and ``converged_``.

    Raises:
        ValueError: mismatched groups, bad sequences (naming the model) or bad weights.
    """
    models = list(models)
    check_compatible(models)
    if len(sequence_groups) != len(models):
        raise ValueError(f"got {len(sequence_groups)} sequence groups for {len(models)} models")
    m0 = models[0]
    dt, dev = m0.dtype, m0.device
    seqs: list[Tensor] = []
    owners: list[int] = []
    ws: list[Tensor] = []
    for i, (m, group) in enumerate(zip(models, sequence_groups)):
        try:
            g = m.validate(group)
        except ValueError as exc:
            raise ValueError(f"model {i}: {exc}") from None
        seqs.extend(g)
        owners.extend([i] * len(g))
        ws.append(sequence_weights(None if weights is None else weights[i], len(g), dt, dev))
    X, lengths = pad_sequences(seqs)
    owner = torch.tensor(owners, dtype=torch.long, device=dev)
    w = torch.cat(ws)
    M = len(models)
    n_iter = m0.n_iter if n_iter is None else int(n_iter)
    tol = m0.tol if tol is None else float(tol)
    start_mask = torch.stack([m.start_mask for m in models])
    trans_mask = torch.stack([m.trans_mask for m in models])

    with torch.no_grad():
        params = initialise(models, X, lengths, owner, w) if init else stack_parameters(models)
        history: list[list[float]] = [[] for _ in range(M)]
        active = torch.ones(M, dtype=torch.bool, device=dev)
        final_stats: SufficientStatistics | None = None
        for _ in range(max(1, n_iter)):
            stats = e_step(params, X, lengths, owner, w, M)
            for i in active.nonzero().flatten().tolist():
                history[i].append(float(stats.loglik[i]))
            new = m_step(stats, params, start_mask, trans_mask, m0.min_covar)
            if bool(active.all()):
                params, final_stats = new, stats
            else:
                params = new.where(active, params)
                final_stats = stats if final_stats is None else stats.where(active, final_stats)
            for i in active.nonzero().flatten().tolist():
                h = history[i]
                if len(h) >= 2 and h[-1] - h[-2] < tol:
                    active[i] = False
            if not bool(active.any()):
                break
        assert final_stats is not None
        for i, m in enumerate(models):
            m.load_stacked_(params, i)
            m.statistics_ = final_stats.select(i)
            m.n_sequences_ = float(final_stats.weight[i])
            m.monitor_ = history[i]
            m.converged_ = not bool(active[i])
    return models
