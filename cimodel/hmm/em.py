"""Batched Baum-Welch: initialisation, sufficient statistics (E-step), re-estimation (M-step), the fit driver.

Parameters of ``M`` models travel as one :class:`~cimodel.hmm.params.StackedParams`; the sequences of all
models travel in one padded batch with ``owner [B]`` naming the model each sequence trains, so fitting 50
models is one E-step per iteration (:func:`fit_models`). Statistics are kept (:class:`SufficientStatistics`),
so a prototype can absorb one more demonstration against its own weight ``n`` without its past sequences —
the paper's over-weighting re-estimation (Sec. IV-B).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
import torch
from scipy.cluster.vq import kmeans2
from torch import Tensor

from .params import StackedParams, check_compatible, stack_parameters
from .scaled import posteriors_scaled
from .sequences import pad_sequences, sequence_weights

__all__ = ["SufficientStatistics", "e_step", "m_step", "floor_covariances", "initialise", "fit_models", "absorb",
           "frame_centers", "check_magnitude", "check_finite", "WORK_DTYPE"]

WORK_DTYPE = torch.float64  # Baum-Welch runs in float64 for every model dtype; results are cast back


_COUNTS = ("start", "trans", "post", "obs", "obs2", "weight", "loglik")


@dataclass
class SufficientStatistics:
    """Expected counts of Baum-Welch for ``M`` models (``[M, ...]``), weighted by sequence weights.

    ``weight`` is the total sequence weight behind the statistics (``n`` for a prototype built from
    ``n`` sequences); ``loglik`` the weighted total log-likelihood of those sequences at the E-step.
    The first and second moments are taken about ``center [M, D]`` (``None``: the origin), by default the
    mean of the training frames: re-estimated variances are then differences of moderate numbers, exact
    however far the data sit from the origin. Statistics add (``a + b`` pools two sets of sequences; ``b``
    is first moved to ``a``'s centre) and scale (``w * a`` re-weights them).
    """

    start: Tensor  # [M, K]
    trans: Tensor  # [M, K, K]
    post: Tensor  # [M, K]
    obs: Tensor  # [M, K, D]: sum_t gamma_t(k) (x_t - c)
    obs2: Tensor  # [M, K, D] (diag) | [M, K, D, D] (full): second moments about c
    weight: Tensor  # [M]
    loglik: Tensor  # [M]
    center: Tensor | None = None  # [M, D]

    def _counts(self) -> list[Tensor]:
        return [getattr(self, n) for n in _COUNTS]

    def moved_to(self, center: Tensor | None) -> "SufficientStatistics":
        """The same statistics with moments about ``center [M, D]`` (``None``: the origin)."""
        if center is None and self.center is None:
            return self
        mine = self.center if self.center is not None else torch.zeros_like(center)
        new = center if center is not None else torch.zeros_like(mine)
        d = (mine - new).to(self.obs.dtype)  # x - new = (x - mine) + d
        if not bool(d.any()):
            return replace(self, center=center)
        pd = self.post.unsqueeze(-1) * d.unsqueeze(-2)  # [M, K, D]
        obs = self.obs + pd
        if self.obs2.dim() == self.obs.dim():  # diagonal second moments
            obs2 = self.obs2 + 2.0 * self.obs * d.unsqueeze(-2) + pd * d.unsqueeze(-2)
        else:
            cross = self.obs.unsqueeze(-1) * d[:, None, None, :]
            obs2 = self.obs2 + cross + cross.transpose(-1, -2) + pd.unsqueeze(-1) * d[:, None, None, :]
        return replace(self, obs=obs, obs2=obs2, center=center)

    def __add__(self, other: "SufficientStatistics") -> "SufficientStatistics":
        other = other.moved_to(self.center)
        return SufficientStatistics(*(a + b for a, b in zip(self._counts(), other._counts())), self.center)

    def __mul__(self, w: float | Tensor) -> "SufficientStatistics":
        w = torch.as_tensor(w, dtype=self.start.dtype, device=self.start.device)
        out = [v * w.reshape(-1, *([1] * (v.dim() - 1))) if w.dim() else v * w for v in self._counts()]
        return SufficientStatistics(*out, self.center)

    __rmul__ = __mul__

    def select(self, index: int | slice | Tensor) -> "SufficientStatistics":
        """Statistics of a subset of the stacked models (an int keeps a leading dim of 1)."""
        if isinstance(index, int):
            index = slice(index, index + 1)
        return SufficientStatistics(*(v[index] for v in self._counts()),
                                    None if self.center is None else self.center[index])

    def where(self, mask: Tensor, other: "SufficientStatistics") -> "SufficientStatistics":
        """Models where ``mask [M]`` is True from ``self``, the others from ``other`` (same centres)."""
        return SufficientStatistics(*(
            torch.where(mask.reshape(-1, *([1] * (a.dim() - 1))), a, b)
            for a, b in zip(self._counts(), other._counts())), self.center)

    def to(self, dtype: torch.dtype) -> "SufficientStatistics":
        return SufficientStatistics(*(v.to(dtype) for v in self._counts()),
                                    None if self.center is None else self.center.to(dtype))

    def is_finite(self) -> bool:
        return all(bool(torch.isfinite(v).all()) for v in self._counts())

    @staticmethod
    def stack(items: list["SufficientStatistics"]) -> "SufficientStatistics":
        """Concatenate statistics of several model stacks (moved to the origin where centres are missing)."""
        if any(s.center is not None for s in items):
            items = [s if s.center is not None else s.moved_to(torch.zeros_like(s.obs[:, 0])) for s in items]
            center = torch.cat([s.center for s in items], 0)
        else:
            center = None
        return SufficientStatistics(*(torch.cat([getattr(s, n) for s in items], 0) for n in _COUNTS), center)

    def to_dict(self) -> dict[str, Tensor]:
        d = {n: getattr(self, n) for n in _COUNTS}
        if self.center is not None:
            d["center"] = self.center
        return d

    @staticmethod
    def from_dict(d: dict[str, Tensor]) -> "SufficientStatistics":
        return SufficientStatistics(*(d[n] for n in _COUNTS), d.get("center"))


def _scatter(values: Tensor, owner: Tensor, n_models: int) -> Tensor:
    """Per-sequence ``values [B, ...]`` summed into their models -> ``[M, ...]``."""
    if n_models == 1:
        return values.sum(0, keepdim=True)
    out = torch.zeros((n_models, *values.shape[1:]), dtype=values.dtype, device=values.device)
    return out.index_add_(0, owner, values)


def e_step(params: StackedParams, X: Tensor, lengths: Tensor, owner: Tensor, weights: Tensor,
           n_models: int, center: Tensor | None = None) -> SufficientStatistics:
    """Expected sufficient statistics of the padded batch ``X [B, T, D]`` (forward-backward).

    Args:
        params: the ``M`` models.
        X, lengths: the padded batch.
        owner: ``[B]`` the model each sequence belongs to.
        weights: ``[B]`` scale each sequence's counts.
        n_models: ``M``.
        center: ``[M, D]`` the point each model's moments are taken about (``None``: the origin).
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
    if center is not None:
        X = X - center[owner].unsqueeze(1)
    if params.covariance_type == "diag":
        moments = _scatter(torch.bmm(wg.transpose(1, 2), torch.cat([X, X * X], -1)), owner, M)  # [M, K, 2D]
        obs, obs2 = moments[..., :D].contiguous(), moments[..., D:].contiguous()
    else:
        obs = _scatter(torch.bmm(wg.transpose(1, 2), X), owner, M)
        obs2 = _scatter(torch.einsum("btk,btd,bte->bkde", wg, X, X), owner, M)
    return SufficientStatistics(start, trans, post, obs, obs2, _scatter(w, owner, M), _scatter(w * ll, owner, M),
                                center)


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
    mu = stats.obs / denom  # state means about the statistics' centre
    shifted = mu if stats.center is None else mu + stats.center.unsqueeze(-2).to(mu.dtype)
    means = torch.where(seen.unsqueeze(-1), shifted, previous.means)
    if previous.covariance_type == "diag":
        var = (stats.obs2 - 2 * mu * stats.obs + mu * mu * post.unsqueeze(-1)) / denom
        covars = torch.where(seen.unsqueeze(-1), var, previous.covars)
    else:
        outer = stats.obs.unsqueeze(-1) * mu.unsqueeze(-2)
        cov = (
            stats.obs2 - outer - outer.transpose(-1, -2) + mu.unsqueeze(-1) * mu.unsqueeze(-2) * post[..., None, None]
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


def initialise(models: Sequence[Any], X: Tensor, lengths: Tensor, owner: Tensor, w: Tensor,
               center: Tensor) -> StackedParams:
    """Initial parameters of ``models`` from their sequences.

    Left-right models: uniform segmentation along time; ergodic models: k-means++ (seeded by each model's
    ``seed``) on its frames. A state's covariance falls back to the model's pooled covariance when too few
    frames fall in it; transitions get the hard path's counts plus a pseudo-count of 0.1 on every allowed
    entry; the start distribution is uniform over the allowed start states.

    Args:
        models: the models (their structure: states, masks, topology, floor, seed).
        X, lengths, owner, w: the padded batch of all models' sequences, each sequence's model and weight.
        center: ``[M, D]`` each model's frame mean; moments are taken about it (exact far from the origin).

    Returns:
        The parameters in ``X``'s dtype.
    """
    M = len(models)
    m0 = models[0]
    K, D, cov_type = m0.n_states, m0.n_features, m0.covariance_type
    dt, dev = X.dtype, X.device
    params = stack_parameters(models).to(dt)
    Xc = X - center[owner].unsqueeze(1)
    t = torch.arange(X.shape[1], device=dev)
    valid = (t[None, :] < lengths[:, None]).to(dt) * w[:, None]
    # pooled (per-model) moments about the centre: fallback for states without frames and the covariance baseline
    cnt = torch.zeros(M, dtype=dt, device=dev).index_add_(0, owner, valid.sum(1))
    s1 = torch.zeros(M, D, dtype=dt, device=dev).index_add_(0, owner, torch.einsum("bt,btd->bd", valid, Xc))
    s2 = torch.zeros(M, D, D, dtype=dt, device=dev).index_add_(0, owner, torch.einsum("bt,btd,bte->bde", valid, Xc, Xc))
    g_mu = s1 / cnt[:, None]
    g_cov = s2 / cnt[:, None, None] - g_mu[:, :, None] * g_mu[:, None, :]
    g_cov = floor_covariances(g_cov + m0.min_covar * torch.eye(D, dtype=dt, device=dev), "full", m0.min_covar)
    g_var = torch.diagonal(g_cov, dim1=-2, dim2=-1)
    start_mask = torch.stack([m.start_mask for m in models])
    trans_mask = torch.stack([m.trans_mask for m in models])
    lr = torch.tensor([m.topology == "left-right" for m in models], device=dev)

    post, obs, obs2, trans = _uniform_segmentation_stats(Xc, lengths, owner, w, M, K, cov_type)
    # k-means for ergodic models (init only: a per-model loop over scipy is acceptable here)
    for i in (~lr).nonzero().flatten().tolist():
        rows = (owner == i).nonzero().flatten().tolist()
        frames = torch.cat([X[b, : lengths[b]] for b in rows]).cpu().double().numpy()
        k = min(K, len(frames))
        _, labels = kmeans2(frames, k, minit="++", seed=models[i].seed)
        g = torch.from_numpy(np.eye(K)[labels]).to(dt)
        xt = torch.cat([Xc[b, : lengths[b]] for b in rows]).cpu()
        post[i] = g.sum(0).to(dev)
        obs[i] = (g.T @ xt).to(dev)
        obs2[i] = (torch.einsum("nk,nd->kd", g, xt * xt) if cov_type == "diag" else torch.einsum("nk,nd,ne->kde", g, xt, xt)).to(dev)
        trans[i] = torch.ones(K, K, dtype=dt, device=dev)
    seen = post > 0.5
    denom = post.clamp_min(1e-10)[..., None]
    mu = torch.where(seen[..., None], obs / denom, g_mu[:, None, :].expand(M, K, D))  # about the centre
    if cov_type == "diag":
        var = obs2 / denom - mu * mu
        ok = post > 1.5
        covars = torch.where(ok[..., None], var, g_var[:, None, :].expand(M, K, D))
    else:
        cov = obs2 / denom[..., None] - mu[..., :, None] * mu[..., None, :]
        ok = post > D + 0.5
        covars = torch.where(ok[..., None, None], cov, g_cov[:, None].expand(M, K, D, D))
    covars = floor_covariances(covars, cov_type, m0.min_covar)
    # transitions: hard-path counts plus a small pseudo-count on every allowed entry
    tm = trans_mask.to(dt)
    trans = (trans + 0.1 * tm) * tm
    transmat = trans / trans.sum(-1, keepdim=True)
    sm = start_mask.to(dt)
    startprob = sm / sm.sum(-1, keepdim=True)
    return StackedParams(torch.log(startprob), torch.log(transmat), mu + center.unsqueeze(1), covars, cov_type,
                         params.log_endprob, params.band)


def frame_centers(X: Tensor, lengths: Tensor, owner: Tensor, w: Tensor, n_models: int) -> Tensor:
    """Each model's weighted mean frame ``[M, D]`` (the centre its statistics' moments are taken about)."""
    t = torch.arange(X.shape[1], device=X.device)
    valid = (t[None, :] < lengths[:, None]).to(X.dtype) * w[:, None]
    cnt = torch.zeros(n_models, dtype=X.dtype, device=X.device).index_add_(0, owner, valid.sum(1))
    s1 = torch.zeros(n_models, X.shape[-1], dtype=X.dtype, device=X.device).index_add_(
        0, owner, torch.einsum("bt,btd->bd", valid, X))
    return s1 / cnt.clamp_min(torch.finfo(X.dtype).tiny)[:, None]


def check_magnitude(X: Tensor, lengths: Tensor, owner: Tensor, center: Tensor, dtype: torch.dtype,
                    min_covar: float, names: Sequence[str] | None = None) -> None:
    """Refuse data whose spread about its centre would overflow the covariances or the E-step's moments.

    Second moments sum up to ``n`` squared deviations and a Mahalanobis term divides one by the covariance
    floor, so frames of model ``m`` must stay within ``sqrt(max(dtype) min(1, min_covar) / (16 n D))`` of
    its centre (about 1e150 for 30 frames in float64). Nothing is changed before this check.

    Raises:
        ValueError: naming the model, the largest deviation and the limit; suggests rescaling the features.
    """
    t = torch.arange(X.shape[1], device=X.device)
    valid = t[None, :] < lengths[:, None]
    dev = ((X - center[owner].unsqueeze(1)).abs().amax(-1) * valid).amax(-1)  # [B]
    M = center.shape[0]
    worst = torch.full((M,), float("-inf"), dtype=dev.dtype, device=dev.device).scatter_reduce_(0, owner, dev, "amax")
    n = torch.zeros(M, dtype=dev.dtype, device=dev.device).index_add_(0, owner, lengths.to(dev.dtype))
    limit = torch.sqrt(torch.finfo(dtype).max * min(1.0, min_covar) / (16.0 * n * X.shape[-1]))
    bad = ~(worst <= limit)  # NaN (an overflowing centre) is bad too
    if bool(bad.any()):
        i = int(bad.nonzero()[0])
        who = names[i] if names is not None else f"model {i}"
        raise ValueError(
            f"{who}: frames lie up to {float(worst[i]):.3g} from their mean, too far for {str(dtype)[6:]} "
            f"covariances (limit {float(limit[i]):.3g} for {int(n[i])} frames of dimension {X.shape[-1]}, "
            f"min_covar {min_covar:g}); rescale the features")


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
    M = len(models)
    n_iter = m0.n_iter if n_iter is None else int(n_iter)
    tol = m0.tol if tol is None else float(tol)
    start_mask = torch.stack([m.start_mask for m in models])
    trans_mask = torch.stack([m.trans_mask for m in models])

    with torch.no_grad():
        # computed in float64 whatever the models' dtype (float32 EM drifts), cast back when stored
        X, lengths = pad_sequences([s.to(WORK_DTYPE) for s in seqs])
        owner = torch.tensor(owners, dtype=torch.long, device=dev)
        w = torch.cat(ws).to(WORK_DTYPE)
        center = frame_centers(X, lengths, owner, w, M)
        check_magnitude(X, lengths, owner, center, dt, m0.min_covar)
        params = initialise(models, X, lengths, owner, w, center) if init else stack_parameters(models).to(WORK_DTYPE)
        history: list[list[float]] = [[] for _ in range(M)]
        active = torch.ones(M, dtype=torch.bool, device=dev)
        final_stats: SufficientStatistics | None = None
        for _ in range(max(1, n_iter)):
            stats = e_step(params, X, lengths, owner, w, M, center)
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
        check_finite(params, final_stats)
        for i, m in enumerate(models):
            m.load_stacked_(params, i)
            m.statistics_ = final_stats.select(i).to(dt)
            m.n_sequences_ = float(final_stats.weight[i])
            m.monitor_ = history[i]
            m.converged_ = not bool(active[i])
    return models


def check_finite(params: StackedParams, stats: SufficientStatistics | None = None) -> None:
    """The last guard before parameters are stored: nothing non-finite reaches a model.

    Raises:
        ValueError: naming the first model with a NaN/Inf parameter or statistic.
    """
    parts = [params.means, params.covars, params.log_startprob.exp(), params.log_transmat.exp()]
    if stats is not None:
        parts += stats._counts()
    for t in parts:
        bad = ~torch.isfinite(t.reshape(t.shape[0], -1)).all(-1)
        if bool(bad.any()):
            i = int(bad.nonzero()[0])
            raise ValueError(f"model {i}: Baum-Welch produced NaN/Inf parameters (the data's scale is out of "
                             f"reach of the covariances); nothing was changed")


def absorb(params: StackedParams, past: SufficientStatistics, X: Tensor, lengths: Tensor, weights: Tensor,
           start_mask: Tensor, trans_mask: Tensor, min_covar: float, n_iter: int = 1
           ) -> tuple[StackedParams, SufficientStatistics]:
    """The over-weighting re-estimation of Sec. IV-B for one model: pool the new sequences' expected counts
    with the statistics ``past`` of the sequences already encoded and re-estimate, ``n_iter`` times.

    Args:
        params: the model (a stack of one), in the dtype of ``X``.
        past: its statistics; their centre is kept.
        X, lengths, weights: the new sequences (padded) and their weights.
        start_mask, trans_mask: ``[1, K]``, ``[1, K, K]`` structural zeros.
        min_covar: the covariance floor.
        n_iter: E-steps of the new sequences under the updated parameters.

    Returns:
        The new parameters and the pooled statistics (checked finite).

    Raises:
        ValueError: new data too far from the model's centre, or a non-finite result.
    """
    center = past.center if past.center is not None else torch.zeros_like(params.means[:, 0])
    owner = torch.zeros(X.shape[0], dtype=torch.long, device=X.device)
    check_magnitude(X, lengths, owner, center.to(X.dtype), past.obs.dtype, min_covar)
    total = past
    for _ in range(max(1, n_iter)):
        new = e_step(params, X, lengths, owner, weights, 1, center.to(X.dtype))
        total = past.to(X.dtype) + new
        params = m_step(total, params, start_mask, trans_mask, min_covar)
    check_finite(params, total)
    return params, total
