"""Initial parameters for batched Baum-Welch, from the training sequences of each model.

Left-right models: uniform segmentation along time; ergodic models: k-means++ on the model's frames (seeded
by its ``seed``). The hard assignment gives the first moments; a state's covariance falls back to the model's
pooled covariance when too few frames fall in it; transitions get the hard path's counts plus a pseudo-count
of 0.1 on every allowed entry; the start distribution is uniform over the allowed start states. Models of
different sizes can share one batch (padded to the largest, see :func:`~cimodel.hmm.params.stack_parameters`).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import torch
from scipy.cluster.vq import kmeans2
from torch import Tensor

from . import covariance as cov
from .params import StackedParams, common_band, end_constraint, scatter, stack_states

__all__ = ["hard_assignments", "masks", "initial_transitions", "initialise_gaussian", "pooled_moments"]


def masks(models: Sequence[Any], K: int) -> tuple[Tensor, Tensor]:
    """Start ``[M, K]`` and transition ``[M, K, K]`` masks of the models, padded to ``K`` states."""
    return (stack_states(models, "start_mask", K, (0,), False), stack_states(models, "trans_mask", K, (0, 1), False))


def hard_assignments(models: Sequence[Any], X: Tensor, lengths: Tensor, owner: Tensor, w: Tensor, K: int
                     ) -> tuple[Tensor, Tensor]:
    """One-hot state of every frame ``[B, T, K]`` (zero on padding) and the weighted transition counts of the
    hard paths ``[M, K, K]`` (ergodic models: ones)."""
    B, T, D = X.shape
    M, dev, dt = len(models), X.device, X.dtype
    Ks = torch.tensor([m.n_states for m in models], device=dev)[owner]  # [B]
    t = torch.arange(T, device=dev)
    seg = torch.minimum((t[None, :] * Ks[:, None]) // lengths[:, None], Ks[:, None] - 1)  # [B, T]
    valid = t[None, :] < lengths[:, None]
    gamma = torch.zeros(B, T, K, dtype=dt, device=dev).scatter_(2, seg[..., None], valid[..., None].to(dt))
    # every step of every sequence, those past its end with weight 0 (no boolean selection: the same sums)
    moves = w[:, None] * valid[:, 1:].to(dt)
    trans = torch.zeros(B, K, K, dtype=dt, device=dev)
    idx_b = torch.arange(B, device=dev)[:, None].expand(B, T - 1)
    trans.index_put_((idx_b, seg[:, :-1], seg[:, 1:]), moves, accumulate=True)
    trans = scatter(trans, owner, M)
    # k-means for ergodic models (init only: a per-model loop over scipy is acceptable here)
    for i, m in enumerate(models):
        if m.topology == "left-right":
            continue
        rows = (owner == i).nonzero().flatten().tolist()
        frames = torch.cat([X[b, : lengths[b]] for b in rows]).cpu().double().numpy()
        k = min(m.n_states, len(frames))
        _, labels = kmeans2(frames, k, minit="++", seed=m.seed)
        onehot = torch.from_numpy(np.eye(K)[labels]).to(dt).to(dev)
        start = 0
        for b in rows:
            L = int(lengths[b])
            gamma[b, :L] = onehot[start:start + L]
            start += L
        trans[i] = torch.ones(K, K, dtype=dt, device=dev)
    return gamma, trans


def initial_transitions(models: Sequence[Any], trans_counts: Tensor, K: int) -> tuple[Tensor, Tensor]:
    """``log pi`` (uniform over allowed starts) and ``log A`` (hard-path counts + 0.1 on allowed entries)."""
    start_mask, trans_mask = masks(models, K)
    dt = trans_counts.dtype
    tm = trans_mask.to(dt)
    trans = (trans_counts + 0.1 * tm) * tm
    total = trans.sum(-1, keepdim=True)
    transmat = torch.where(total > 0, trans / total.clamp_min(1e-300), torch.zeros_like(trans))
    sm = start_mask.to(dt)
    return torch.log(sm / sm.sum(-1, keepdim=True)), torch.log(transmat)


def pooled_moments(X: Tensor, lengths: Tensor, owner: Tensor, w: Tensor, center: Tensor, min_covar: float
                   ) -> tuple[Tensor, Tensor]:
    """Each model's mean about its centre ``[M, D]`` and floored covariance (+ ``min_covar`` I) ``[M, D, D]``."""
    M, D = center.shape
    dt, dev = X.dtype, X.device
    Xc = X - center[owner].unsqueeze(1)
    t = torch.arange(X.shape[1], device=dev)
    valid = (t[None, :] < lengths[:, None]).to(dt) * w[:, None]
    cnt = scatter(valid.sum(1), owner, M)
    s1 = scatter(torch.einsum("bt,btd->bd", valid, Xc), owner, M)
    s2 = scatter(torch.einsum("bt,btd,bte->bde", valid, Xc, Xc), owner, M)
    mu = s1 / cnt[:, None]
    g_cov = s2 / cnt[:, None, None] - mu[:, :, None] * mu[:, None, :]
    g_cov = cov.floor(g_cov + min_covar * torch.eye(D, dtype=dt, device=dev), "full", min_covar)
    return mu, g_cov


def initialise_gaussian(models: Sequence[Any], X: Tensor, lengths: Tensor, owner: Tensor, w: Tensor,
                        center: Tensor, K: int) -> StackedParams:
    """Initial parameters of Gaussian HMMs (in ``X``'s dtype, padded to ``K`` states).

    Args:
        models: the models (their structure: states, masks, topology, floor, seed, covariance type).
        X, lengths, owner, w: the padded batch of all models' sequences, each sequence's model and weight.
        center: ``[M, D]`` each model's frame mean; moments are taken about it (exact far from the origin).
        K: the batch's number of states (the largest model's).
    """
    M = len(models)
    m0 = models[0]
    D, ct, floor = m0.n_features, m0.covariance_type, m0.min_covar
    dt = X.dtype
    g_mu, g_cov = pooled_moments(X, lengths, owner, w, center, floor)
    gamma, trans = hard_assignments(models, X, lengths, owner, w, K)
    wg = gamma * w[:, None, None]
    Xc = X - center[owner].unsqueeze(1)
    post = scatter(wg.sum(1), owner, M)
    obs = scatter(torch.bmm(wg.transpose(1, 2), Xc), owner, M)
    seen = post > 0.5
    denom = post.clamp_min(1e-10)[..., None]
    mu = torch.where(seen[..., None], obs / denom, g_mu[:, None, :].expand(M, K, D))  # about the centre
    if not cov.is_full(ct):
        var = scatter(torch.bmm(wg.transpose(1, 2), Xc * Xc), owner, M) / denom - mu * mu
        g_var = torch.diagonal(g_cov, dim1=-2, dim2=-1)
        covars = torch.where((post > 1.5)[..., None], var, g_var[:, None, :].expand(M, K, D))
        covars = cov.tie(covars, None, None, ct)
    else:
        second = scatter(torch.einsum("btk,btd,bte->bkde", wg, Xc, Xc), owner, M)
        covars = torch.where((post > D + 0.5)[..., None, None], second / denom[..., None] - mu[..., :, None] * mu[..., None, :],
                             g_cov[:, None].expand(M, K, D, D))
        if ct == "tied":  # the within-state scatter pooled over states
            within = second - post[..., None, None] * mu[..., :, None] * mu[..., None, :]
            pooled = within.sum(1) / post.sum(1).clamp_min(1e-10)[:, None, None]
            covars = cov.tie(covars, pooled, torch.ones(M, 1, 1, dtype=dt, device=X.device), ct)
    covars = cov.floor(covars, ct, floor)
    log_start, log_trans = initial_transitions(models, trans, K)
    return StackedParams(log_start, log_trans, mu + center.unsqueeze(1), covars, ct,
                         end_constraint(models, K, dt, X.device), common_band(models))
