"""Gaussian emission log-densities ``log b_k(x_t)`` over stacked parameters (eq. 1's output densities).

Two forms of the same density:

* the difference form ``-(D log 2 pi + log|Sigma_k| + |L_k^-1 (x - mu_k)|^2) / 2``
  (:func:`log_emission_diag`, :func:`log_emission_full`): exact, broadcast over any leading dims;
* the form expanded in the features ``x_i x_j``, ``x_i`` and 1 (:func:`expanded_gaussian`), so that the
  emissions of a whole batch are one matrix product (:func:`log_emission_batched`, and the bank's fused
  recursion in :mod:`cimodel.hmm.scaled`).

Covariances are given as variances ``[..., K, D]`` (diagonal) or Cholesky factors ``[..., K, D, D]`` (full).
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

__all__ = ["log_emission_diag", "log_emission_full", "log_emission_batched", "log_emission_cross",
           "expanded_gaussian", "quadratic_features"]


def log_emission_diag(X: Tensor, means: Tensor, variances: Tensor) -> Tensor:
    """Diagonal-Gaussian log densities.

    Args:
        X: frames ``[..., T, D]``.
        means, variances: ``[..., K, D]`` (broadcast over the leading dims).

    Returns:
        ``[..., T, K]``, by the difference form (exact, no cancellation).
    """
    D = X.shape[-1]
    diff = X.unsqueeze(-2) - means.unsqueeze(-3)  # [..., T, K, D]
    maha = (diff * diff / variances.unsqueeze(-3)).sum(-1)
    log_det = torch.log(variances).sum(-1).unsqueeze(-2)
    return -0.5 * (D * math.log(2 * math.pi) + log_det + maha)


def log_emission_full(X: Tensor, means: Tensor, scale_tril: Tensor) -> Tensor:
    """Full-covariance Gaussian log densities.

    Args:
        X: frames ``[..., T, D]``.
        means: ``[..., K, D]``.
        scale_tril: Cholesky factors ``[..., K, D, D]`` of the covariances.

    Returns:
        ``[..., T, K]``, by the difference form ``|L^-1 (x - mu)|^2`` (no cancellation).
    """
    D = X.shape[-1]
    diff = X.unsqueeze(-2) - means.unsqueeze(-3)  # [..., T, K, D]
    eye = torch.eye(D, dtype=scale_tril.dtype, device=scale_tril.device).expand_as(scale_tril)
    Linv = torch.linalg.solve_triangular(scale_tril, eye, upper=False)  # [..., K, D, D], once per state
    z = (Linv.unsqueeze(-4) @ diff.unsqueeze(-1)).squeeze(-1)  # L^-1 (x - mu)
    maha = (z * z).sum(-1)
    log_det = 2.0 * torch.log(torch.diagonal(scale_tril, dim1=-2, dim2=-1)).sum(-1).unsqueeze(-2)
    return -0.5 * (D * math.log(2 * math.pi) + log_det + maha)


def expanded_gaussian(means: Tensor, covars: Tensor) -> tuple[Tensor, Tensor, Tensor, Tensor, Tensor | None]:
    """Coefficients of the Mahalanobis form expanded in features: ``maha = q . f2(x) - 2 l . x + c``.

    Args:
        means: ``[..., K, D]``.
        covars: variances ``[..., K, D]`` (diagonal) or Cholesky factors ``[..., K, D, D]`` (full).

    Returns:
        ``q [..., K, F2]`` (precision entries, off-diagonal ones doubled), ``l = Lambda mu``,
        ``c = mu' Lambda mu``, ``log|Sigma|`` and the ``(i, j)`` index pairs of the features
        ``f2(x) = x_i x_j`` (``None`` for diagonal models, where ``f2(x) = x * x``); see
        :func:`quadratic_features`.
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


def quadratic_features(X: Tensor, pairs: Tensor | None, dim: int = -1) -> Tensor:
    """The features ``x_i x_j`` of :func:`expanded_gaussian` along ``dim`` of ``X``."""
    if pairs is None:
        return X * X
    return X.index_select(dim, pairs[0]) * X.index_select(dim, pairs[1])


def log_emission_batched(X: Tensor, means: Tensor, covars: Tensor) -> Tensor:
    """Gaussian log densities of a batch, one model per sequence (the Baum-Welch path).

    Args:
        X: ``[B, T, D]``.
        means: ``[B, K, D]``.
        covars: variances ``[B, K, D]`` (diagonal) or Cholesky factors ``[B, K, D, D]`` (full).

    Returns:
        ``[B, T, K]``. The Mahalanobis form is expanded in the features ``x_i x_j`` and ``x_i`` so the whole
        batch is one ``[B, T, F] @ [B, F, K]`` product (as hmmlearn does for diagonal models). Data and means
        are first centred on the model's mean of means, which keeps the expansion's cancellation error at
        rounding level of the distances themselves, not of the raw coordinates.
    """
    D = X.shape[-1]
    center = means.mean(-2, keepdim=True)  # [B, 1, D]
    Xc = X - center
    quad, lin, mu_l_mu, log_det, pairs = expanded_gaussian(means - center, covars)
    const = mu_l_mu + log_det + D * math.log(2 * math.pi)  # [B, K]
    feats = torch.cat([quadratic_features(Xc, pairs), Xc], dim=-1)  # [B, T, F]
    w = torch.cat([quad, -2.0 * lin], dim=-1).transpose(-1, -2)  # [B, F, K]
    return -0.5 * (torch.baddbmm(const.unsqueeze(-2), feats, w))


def log_emission_cross(X: Tensor, means: Tensor, covars: Tensor) -> Tensor:
    """Gaussian log densities of every sequence under every model: ``X [N, T, D]`` against ``means [M, K, D]``
    and variances ``[M, K, D]`` or Cholesky factors ``[M, K, D, D]`` -> ``[M, N, T, K]``.

    One ``[M K, F] @ [F, N T]`` product of the expanded form; data and means are centred on the mean of all
    means first (cancellation at the rounding level of the distances).
    """
    N, T, D = X.shape
    M, K, _ = means.shape
    center = means.reshape(-1, D).mean(0)
    quad, lin, mu_l_mu, log_det, pairs = expanded_gaussian(means - center, covars)
    const = mu_l_mu + log_det + D * math.log(2 * math.pi)  # [M, K]
    Xc = (X - center).reshape(N * T, D)
    feats = torch.cat([quadratic_features(Xc, pairs), Xc], dim=-1)  # [N T, F]
    w = torch.cat([quad, -2.0 * lin], dim=-1).reshape(M * K, -1)  # [M K, F]
    out = torch.addmm(const.reshape(M * K, 1), w, feats.T).mul_(-0.5)  # [M K, N T]
    return out.reshape(M, K, N, T).permute(0, 2, 3, 1)
