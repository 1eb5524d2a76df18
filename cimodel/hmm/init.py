"""Initial parameters for batched Baum-Welch, from the training sequences of each model.

Left-right models: uniform segmentation along time; ergodic models: k-means++ on the model's frames (seeded
by its ``seed``). The hard assignment gives the first moments; a state's covariance falls back to the model's
pooled covariance when too few frames fall in it; transitions get the hard path's counts plus a pseudo-count
of 0.1 on every allowed entry; the start distribution is uniform over the allowed start states. A batch of
left-right models on the CPU in float64 takes the segmentation's sums from one compiled pass
(:func:`cimodel.hmm.kernels.segment_stats`, the same sums). Models of different sizes can share one batch
(padded to the largest, see :func:`~cimodel.hmm.params.stack_parameters`).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import torch
from scipy.cluster.vq import kmeans2
from torch import Tensor

from . import covariance as cov
from . import kernels
from .checks import kmeans_seed
from .params import StackedParams, common_band, end_constraint, stack_states

__all__ = ["hard_assignments", "masks", "initial_transitions", "initialise_gaussian", "pooled_moments",
           "state_moments"]


def masks(models: Sequence[Any], K: int) -> tuple[Tensor, Tensor]:
    """Start ``[M, K]`` and transition ``[M, K, K]`` masks of the models, padded to ``K`` states."""
    return (stack_states(models, "start_mask", K, (0,), False), stack_states(models, "trans_mask", K, (0, 1), False))


def hard_assignments(models: Sequence[Any], X: Tensor, lengths: Tensor, owner: Tensor, w: Tensor, K: int
                     ) -> tuple[Tensor, Tensor]:
    """The state of every frame ``[B, T]`` (uniform segmentation, or k-means labels for ergodic models; any state
    on padding) and the weighted transition counts of the hard paths ``[M, K, K]`` (ergodic models: ones)."""
    B, T, D = X.shape
    M, dev, dt = len(models), X.device, X.dtype
    Ks = torch.tensor([m.n_states for m in models], device=dev)[owner]  # [B]
    t = torch.arange(T, device=dev)
    labels = torch.minimum((t[None, :] * Ks[:, None]) // lengths[:, None], Ks[:, None] - 1)  # [B, T]
    valid = t[None, :] < lengths[:, None]
    # every step of every sequence, those past its end with weight 0 (no boolean selection: the same sums)
    moves = w[:, None] * valid[:, 1:].to(dt)
    trans = torch.zeros(M * K * K, dtype=dt, device=dev)
    trans.index_add_(0, ((owner[:, None] * K + labels[:, :-1]) * K + labels[:, 1:]).reshape(-1), moves.reshape(-1))
    trans = trans.reshape(M, K, K)
    # k-means for ergodic models (init only: a per-model loop over scipy is acceptable here)
    for i, m in enumerate(models):
        if m.topology == "left-right":
            continue
        rows = (owner == i).nonzero().flatten().tolist()
        frames = torch.cat([X[b, : lengths[b]] for b in rows]).cpu().double().numpy()
        k = min(m.n_states, len(frames))
        _, found = kmeans2(frames, k, minit="++", seed=kmeans_seed(m.seed))
        found = torch.from_numpy(found).to(dev)
        start = 0
        for b in rows:
            L = int(lengths[b])
            labels[b, :L] = found[start:start + L]
            start += L
        trans[i] = torch.ones(K, K, dtype=dt, device=dev)
    return labels, trans


def state_moments(labels: Tensor, lengths: Tensor, owner: Tensor, w: Tensor, Xc: Tensor, M: int, K: int,
                  full: bool) -> tuple[Tensor, Tensor, Tensor]:
    """Weighted frame counts ``[M, K]``, sums ``[M, K, D]`` and second moments (``[M, K, D]`` squares, or
    ``[M, K, D, D]`` outer products when ``full``) of the frames ``Xc [B, T, D]`` of each hard state."""
    B, T, D = Xc.shape
    dt, dev = Xc.dtype, Xc.device
    idx = (owner[:, None] * K + labels).reshape(-1)
    wf = (w[:, None] * (torch.arange(T, device=dev)[None, :] < lengths[:, None]).to(dt)).reshape(-1, 1)
    xf = Xc.reshape(-1, D) * wf  # padding frames weigh 0: no boolean selection, the same sums
    post = torch.zeros(M * K, dtype=dt, device=dev).index_add_(0, idx, wf[:, 0]).reshape(M, K)
    obs = torch.zeros(M * K, D, dtype=dt, device=dev).index_add_(0, idx, xf).reshape(M, K, D)
    if not full:
        second = torch.zeros(M * K, D, dtype=dt, device=dev).index_add_(0, idx, xf * Xc.reshape(-1, D))
        return post, obs, second.reshape(M, K, D)
    second = torch.zeros(M * K, D, D, dtype=dt, device=dev)
    chunk = max(1, (1 << 22) // (D * D))  # outer products of at most ~4M entries at a time
    for a in range(0, idx.shape[0], chunk):
        x = Xc.reshape(-1, D)[a:a + chunk]
        second.index_add_(0, idx[a:a + chunk], xf[a:a + chunk, :, None] * x[:, None, :])
    return post, obs, second.reshape(M, K, D, D)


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


def pooled_moments(post: Tensor, obs: Tensor, second: Tensor, min_covar: float) -> tuple[Tensor, Tensor]:
    """Each model's mean about its centre ``[M, D]`` and floored covariance (+ ``min_covar``), from the per-state
    sums of :func:`state_moments`: variances ``[M, D]`` when ``second`` holds squares, else matrices
    ``[M, D, D]`` (eigenvalues floored)."""
    cnt = post.sum(1)
    mu = obs.sum(1) / cnt[:, None]
    s2 = second.sum(1)
    if s2.dim() == 2:  # the diagonal of the full case below: its eigenvalues are >= min_covar already
        return mu, (s2 / cnt[:, None] - mu * mu + min_covar).clamp_min(min_covar)
    D = mu.shape[-1]
    g_cov = s2 / cnt[:, None, None] - mu[:, :, None] * mu[:, None, :]
    g_cov = cov.floor(g_cov + min_covar * torch.eye(D, dtype=mu.dtype, device=mu.device), "full", min_covar)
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
    if all(m.topology == "left-right" for m in models) and kernels.usable_float64(X, w, center):
        # the same sums in one compiled pass: no [B, T] labels, no padded moment tensors
        ks = torch.tensor([m.n_states for m in models], dtype=torch.int64)
        post, obs, second, trans = kernels.segment_stats(X, lengths, owner, w, ks, center, K, cov.is_full(ct))
    else:
        labels, trans = hard_assignments(models, X, lengths, owner, w, K)
        Xc = X - center[owner].unsqueeze(1)
        post, obs, second = state_moments(labels, lengths, owner, w, Xc, M, K, cov.is_full(ct))
    g_mu, g_cov = pooled_moments(post, obs, second, floor)
    seen = post > 0.5
    denom = post.clamp_min(1e-10)[..., None]
    mu = torch.where(seen[..., None], obs / denom, g_mu[:, None, :].expand(M, K, D))  # about the centre
    if not cov.is_full(ct):
        var = second / denom - mu * mu
        covars = torch.where((post > 1.5)[..., None], var, g_cov[:, None, :].expand(M, K, D))
        covars = cov.tie(covars, None, None, ct)
    else:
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
