"""Batched Baum-Welch: sufficient statistics (E-step) and re-estimation (M-step) for M models at once.

Parameters of ``M`` models with ``K`` states and ``D`` features are stacked as plain tensors:
``startprob [M, K]``, ``transmat [M, K, K]``, ``means [M, K, D]`` and ``covars`` (``[M, K, D]`` variances
for ``"diag"``, ``[M, K, D, D]`` matrices for ``"full"``). Sequences of all models travel in one padded
batch with ``owner [B]`` naming the model each sequence trains, so fitting 50 models is one E-step.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import torch
from torch import Tensor

from . import inference as inf

__all__ = ["SufficientStatistics", "StackedParams", "e_step", "m_step", "floor_covariances"]


@dataclass
class StackedParams:
    """Parameters of ``M`` HMMs stacked along dim 0 (probabilities, not logits)."""

    startprob: Tensor  # [M, K]
    transmat: Tensor  # [M, K, K]
    means: Tensor  # [M, K, D]
    covars: Tensor  # [M, K, D] (diag) | [M, K, D, D] (full)
    covariance_type: str
    endprob: Tensor | None = None  # [M, K] 0/1 mask of allowed final states, None = any
    band: int | None = None  # max forward jump when all models are left-right (exact banded recursions)

    def log_emission(self, X: Tensor, owner: Tensor) -> Tensor:
        """``X [B, T, D]`` scored by the model each sequence belongs to -> ``[B, T, K]``."""
        if self.covariance_type == "diag":
            return inf.log_emission_batched(X, self.means[owner], self.covars[owner])
        return inf.log_emission_batched(X, self.means[owner], torch.linalg.cholesky(self.covars[owner]))

    def log_endprob(self, owner: Tensor) -> Tensor | None:
        if self.endprob is None:
            return None
        return torch.log(self.endprob[owner])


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


def e_step(
    params: StackedParams,
    X: Tensor,
    lengths: Tensor,
    owner: Tensor,
    weights: Tensor,
    n_models: int,
) -> SufficientStatistics:
    """Expected sufficient statistics of the padded batch ``X [B, T, D]`` (forward-backward).

    ``owner [B]`` maps sequences to models, ``weights [B]`` scale each sequence's counts.
    """
    log_start = torch.log(params.startprob[owner])
    log_trans = torch.log(params.transmat[owner])
    log_b = params.log_emission(X, owner)
    log_end = params.log_endprob(owner)
    # Rabiner's scaled recursion; sequences it may get wrong are redone in exact (banded) log space
    gamma, xi_sum, ll = inf.posteriors_scaled(log_start, log_trans, log_b, lengths, log_end, params.band)
    w = weights.to(X.dtype)
    wg = gamma * w[:, None, None]
    M = n_models

    def scatter(values: Tensor) -> Tensor:
        if M == 1:
            return values.sum(0, keepdim=True)
        out = torch.zeros((M, *values.shape[1:]), dtype=values.dtype, device=values.device)
        return out.index_add_(0, owner, values)

    start = scatter(wg[:, 0, :])
    trans = scatter(xi_sum * w[:, None, None])
    post = scatter(wg.sum(1))
    D = X.shape[-1]
    if params.covariance_type == "diag":
        moments = scatter(torch.bmm(wg.transpose(1, 2), torch.cat([X, X * X], -1)))  # [M, K, 2D]
        obs, obs2 = moments[..., :D].contiguous(), moments[..., D:].contiguous()
    else:
        obs = scatter(torch.bmm(wg.transpose(1, 2), X))
        obs2 = scatter(torch.einsum("btk,btd,bte->bkde", wg, X, X))
    weight = scatter(w)
    loglik = scatter(w * ll)
    return SufficientStatistics(start, trans, post, obs, obs2, weight, loglik)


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


def m_step(
    stats: SufficientStatistics,
    previous: StackedParams,
    start_mask: Tensor,
    trans_mask: Tensor,
    min_covar: float,
) -> StackedParams:
    """Maximum-likelihood re-estimation (Rabiner's formulas for multiple sequences, weighted).

    States or rows without any expected count keep their previous parameters; structural zeros
    (``start_mask``/``trans_mask`` False) stay exactly zero.
    """
    eps = 1e-300 if stats.start.dtype == torch.float64 else 1e-30
    start = stats.start * start_mask
    s_sum = start.sum(-1, keepdim=True)
    startprob = torch.where(s_sum > eps, start / s_sum.clamp_min(eps), previous.startprob)

    trans = stats.trans * trans_mask
    t_sum = trans.sum(-1, keepdim=True)
    transmat = torch.where(t_sum > eps, trans / t_sum.clamp_min(eps), previous.transmat)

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
    return StackedParams(startprob, transmat, means, covars, previous.covariance_type, previous.endprob, previous.band)
