"""M-steps of batched Baum-Welch: maximum a posteriori re-estimation exactly as hmmlearn, for M models at once.

With the default priors (Dirichlet 1, no mean prior, ``covars_prior=0``) these are the maximum-likelihood
formulas of Rabiner for multiple weighted sequences (eq. 9). Beyond hmmlearn: states or rows without any
expected count keep their previous parameters (hmmlearn divides by zero), structural zeros stay exactly zero,
moments are taken about the statistics' centre, and covariances keep the floor ``min_covar``.
Parameters whose letter is not in a model's ``params`` are copied unchanged (frozen).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import torch
from torch import Tensor

from . import covariance as cov
from .statistics import SufficientStatistics

__all__ = ["Priors", "ModelMask", "Update", "transition_m_step", "gaussian_m_step", "keep"]


@dataclass
class Priors:
    """Stacked MAP priors (hmmlearn's names), each broadcast to ``[M, ...]``.

    Attributes:
        startprob: ``[M, K]`` Dirichlet concentration of pi.
        transmat: ``[M, K, K]`` Dirichlet concentration of each row of A.
        means: ``[M, K(, C), D]`` prior means; means_weight ``[M, K(, C)]`` their precision.
        covars: prior scale: ``[M, K, D]`` (spherical/diag), ``[M, K, D, D]`` (full), ``[M, D, D]`` (tied);
            covars_weight ``[M, K]``. Mixture emissions use hmmlearn's GMMHMM shapes instead.
        weights: ``[M, K, C]`` Dirichlet concentration of mixture weights (mixture emissions only).
    """

    startprob: Tensor
    transmat: Tensor
    means: Tensor
    means_weight: Tensor
    covars: Tensor
    covars_weight: Tensor
    weights: Tensor | None = None


class ModelMask:
    """A per-model boolean ``[M]`` that also knows, without a tensor operation, whether it is all True or all
    False (the common case: every model updates the same letters)."""

    def __init__(self, values: Sequence[bool], device: torch.device | str | None = None) -> None:
        self.values = [bool(v) for v in values]
        self.all, self.any = all(self.values), any(self.values)
        self._device = device
        self._tensor: Tensor | None = None

    @property
    def tensor(self) -> Tensor:
        if self._tensor is None:
            self._tensor = torch.tensor(self.values, dtype=torch.bool, device=self._device)
        return self._tensor


@dataclass
class Update:
    """Which parameters each of ``M`` models re-estimates (hmmlearn's ``params`` letters), as ``[M]`` masks."""

    s: ModelMask
    t: ModelMask
    m: ModelMask
    c: ModelMask
    w: ModelMask | None = None

    @staticmethod
    def from_letters(letters: list[str], device: torch.device | str | None = None) -> "Update":
        def mask(ch: str) -> ModelMask:
            return ModelMask([ch in p for p in letters], device)

        return Update(mask("s"), mask("t"), mask("m"), mask("c"), mask("w"))

    @staticmethod
    def all(M: int, device: torch.device | str | None = None) -> "Update":
        return Update.from_letters(["stmcw"] * M, device)


def keep(mask: ModelMask, new: Tensor, old: Tensor) -> Tensor:
    """``new`` where ``mask [M]`` is True, ``old`` (bit for bit) elsewhere."""
    if mask.all:
        return new
    if not mask.any:
        return old
    return torch.where(mask.tensor.reshape(-1, *([1] * (new.dim() - 1))), new, old)


def _dirichlet_map(counts: Tensor, prior: Tensor, mask: Tensor, previous_log: Tensor) -> Tensor:
    """log of ``max(prior - 1 + counts, 0)`` normalised over the last axis (hmmlearn), zero off ``mask``; rows
    without mass keep ``previous_log``."""
    eps = 1e-300 if counts.dtype == torch.float64 else 1e-30
    num = torch.clamp(prior - 1.0 + counts, min=0.0) * mask
    total = num.sum(-1, keepdim=True)
    # the log of the allowed entries only: log(0) of the structural zeros is a slow path of torch.log (4x)
    log_p = torch.where(mask, torch.log(torch.where(mask, num / total.clamp_min(eps), 1.0)), float("-inf"))
    return torch.where(total > eps, log_p, previous_log)


def transition_m_step(stats: SufficientStatistics, log_startprob: Tensor, log_transmat: Tensor, start_mask: Tensor,
                      trans_mask: Tensor, priors: Priors, update: Update) -> tuple[Tensor, Tensor]:
    """Re-estimated ``log pi [M, K]`` and ``log A [M, K, K]`` (Dirichlet MAP, structural zeros kept)."""
    log_start = _dirichlet_map(stats.start, priors.startprob, start_mask, log_startprob)
    log_trans = _dirichlet_map(stats.trans, priors.transmat, trans_mask, log_transmat)
    return keep(update.s, log_start, log_startprob), keep(update.t, log_trans, log_transmat)


def gaussian_m_step(stats: SufficientStatistics, means_old: Tensor, covars_old: Tensor, covariance_type: str,
                    min_covar: float, priors: Priors, update: Update) -> tuple[Tensor, Tensor]:
    """Re-estimated means ``[M, K, D]`` and canonical covariances of Gaussian emissions (hmmlearn's
    ``GaussianHMM._do_mstep``, after Huang, Acero & Hon pp. 443-445), moments about the statistics' centre.

    Means: ``(w mu0 + sum gamma x) / (w + sum gamma)``. Spherical/diag:
    ``(covars_prior + w (mu - mu0)^2 + sum gamma (x - mu)^2) / max(max(covars_weight - 1, 0) + sum gamma, 1e-5)``
    (spherical: averaged over features); full: the same with outer products over
    ``max(covars_weight - D, 0) + sum gamma``; tied: numerator and denominator summed over states.
    Priors have the shapes built by :func:`cimodel.hmm.params.stack_priors`.
    """
    dt = stats.obs.dtype
    M, K, D = stats.obs.shape
    center = stats.center if stats.center is not None else torch.zeros(M, D, dtype=dt, device=stats.obs.device)
    c = center.to(dt).unsqueeze(1)  # [M, 1, D]
    post = stats.post
    seen = post > 1e-10
    mw = priors.means_weight  # [M, K]
    mu0_c = priors.means - c  # prior means about the centre
    mu_c = (mw.unsqueeze(-1) * mu0_c + stats.obs) / (mw + post).clamp_min(1e-300).unsqueeze(-1)
    means = keep(update.m, torch.where(seen.unsqueeze(-1), mu_c + c, means_old), means_old)
    mu_c = means - c  # the means the covariances are taken about (new, or frozen)
    diff = mu_c - mu0_c  # mu - mu0
    cw = priors.covars_weight  # [M, K]
    if not cov.is_full(covariance_type):
        c_n = mw.unsqueeze(-1) * diff * diff + stats.obs2 - 2 * mu_c * stats.obs + mu_c * mu_c * post.unsqueeze(-1)
        c_d = torch.clamp(cw - 1.0, min=0.0).unsqueeze(-1) + post.unsqueeze(-1)
        new = cov.tie((priors.covars + c_n) / torch.clamp(c_d, min=1e-5), None, None, covariance_type)
        new = torch.where(seen.unsqueeze(-1), new, covars_old)
    else:
        outer = stats.obs.unsqueeze(-1) * mu_c.unsqueeze(-2)
        c_n = (mw[..., None, None] * diff.unsqueeze(-1) * diff.unsqueeze(-2) + stats.obs2 - outer
               - outer.transpose(-1, -2) + mu_c.unsqueeze(-1) * mu_c.unsqueeze(-2) * post[..., None, None])
        cvw = torch.clamp(cw - D, min=0.0)  # [M, K]
        if covariance_type == "full":
            new = (priors.covars + c_n) / (cvw + post)[..., None, None].clamp_min(1e-300)
            new = torch.where(seen[..., None, None], new, covars_old)
        else:  # tied: one matrix from the numerators and denominators pooled over states
            num = priors.covars + c_n.sum(1)  # [M, D, D]
            den = (cvw[:, 0] + post.sum(1)).reshape(M, 1, 1).clamp_min(1e-300)
            new = cov.tie(c_n, num, den, covariance_type)
            new = torch.where(seen.any(1).reshape(M, 1, 1, 1), new, covars_old)
    new = cov.floor(new, covariance_type, min_covar)
    return means, keep(update.c, new, covars_old)
