"""The four covariance types of hmmlearn — ``"spherical"``, ``"diag"``, ``"full"``, ``"tied"`` — in one place.

Three forms of the same covariances:

* raw (the model's unconstrained ``nn.Parameter``): log variances ``[K]`` (spherical) or ``[K, D]`` (diag);
  a Cholesky factor with log diagonal ``[K, D, D]`` (full) or ``[D, D]`` (tied, shared by all states);
* canonical (what the engine computes with, one per state): variances ``[..., K, D]`` for spherical/diag,
  matrices ``[..., K, D, D]`` (with their Cholesky factors) for full/tied;
* the hmmlearn view (``covars_``'s setter shapes): ``[K]``, ``[K, D]``, ``[K, D, D]``, ``[D, D]``.
"""

from __future__ import annotations

import math

import numpy as np
import torch
from torch import Tensor

__all__ = ["COVARIANCE_TYPES", "is_full", "raw_shape", "canonical", "raw_from_canonical", "float64_products", "cholesky", "view", "from_view",
           "prior_shape", "n_parameters", "floor", "clears_floor", "tie", "apply_floor_"]

COVARIANCE_TYPES = ("spherical", "diag", "full", "tied")


def check_type(covariance_type: str) -> str:
    if covariance_type not in COVARIANCE_TYPES:
        raise ValueError(f"covariance_type must be one of {COVARIANCE_TYPES}, got {covariance_type!r}")
    return covariance_type


def is_full(covariance_type: str) -> bool:
    """Matrices (full, tied) rather than variances (spherical, diag) in the canonical form."""
    return covariance_type in ("full", "tied")


def raw_shape(covariance_type: str, K: int, D: int) -> tuple[int, ...]:
    return {"spherical": (K,), "diag": (K, D), "full": (K, D, D), "tied": (D, D)}[covariance_type]


def prior_shape(covariance_type: str, K: int, D: int) -> tuple[int, ...]:
    """Shape of one model's ``covars_prior`` (hmmlearn's: spherical priors are per feature too)."""
    return {"spherical": (K, D), "diag": (K, D), "full": (K, D, D), "tied": (D, D)}[covariance_type]


def _tril_from_raw(raw: Tensor) -> Tensor:
    return torch.tril(raw, -1) + torch.diag_embed(torch.exp(torch.diagonal(raw, dim1=-2, dim2=-1)))


def _raw_from_tril(L: Tensor) -> Tensor:
    return torch.tril(L, -1) + torch.diag_embed(torch.log(torch.diagonal(L, dim1=-2, dim2=-1)))


def canonical(raw: Tensor, covariance_type: str, K: int, D: int) -> tuple[Tensor, Tensor | None]:
    """Canonical covariances of stacked raw parameters ``[M, *raw_shape]``.

    Returns:
        ``(variances [M, K, D], None)`` or ``(matrices [M, K, D, D], cholesky [M, K, D, D])``.
    """
    M = raw.shape[0]
    if covariance_type == "diag":
        return torch.exp(raw), None
    if covariance_type == "spherical":
        return torch.exp(raw).unsqueeze(-1).expand(M, K, D), None
    tril = _tril_from_raw(raw)
    if covariance_type == "tied":
        tril = tril.unsqueeze(1).expand(M, K, D, D)
    return tril @ tril.transpose(-1, -2), tril


def raw_from_canonical(covars: Tensor, tril: Tensor | None, covariance_type: str) -> Tensor:
    """Raw parameters from canonical covariances ``[..., K, D]`` / ``[..., K, D, D]`` (one model, or a stack;
    tied: state 0's, all states equal)."""
    if covariance_type == "diag":
        return torch.log(covars)
    if covariance_type == "spherical":
        return torch.log(covars[..., 0])
    if tril is None:
        tril, info = cholesky(covars)
        if bool((info != 0).any()):
            raise torch.linalg.LinAlgError(f"covars_ ({covariance_type}) are not positive definite")
    return _raw_from_tril(tril[..., 0, :, :] if covariance_type == "tied" else tril)


def float64_products(tril: Tensor) -> Tensor:
    """``L L^T`` in float64 (exact products of float32 factors): what a lower-precision model's file holds, since
    ``L L^T`` rounded to float32 can lose the positive definiteness of an ill-conditioned ``L``."""
    t = tril.detach().double()
    return t @ t.transpose(-1, -2)


def cholesky(c: Tensor) -> tuple[Tensor, Tensor]:
    """``torch.linalg.cholesky_ex`` of symmetric matrices ``[..., D, D]``: the factor in ``c``'s dtype and the
    info codes (0: factored). A float32 matrix that float32 cannot factor (positive definite, but too
    ill-conditioned for its precision, e.g. a float32 model's saved ``L L^T``) is factored in float64."""
    L, info = torch.linalg.cholesky_ex(c)
    if c.dtype != torch.float64 and bool((info != 0).any()):
        L64, info = torch.linalg.cholesky_ex(c.double())
        L = L64.to(c.dtype)
    return L, info


def view(covars: Tensor, covariance_type: str) -> Tensor:
    """hmmlearn's setter-shaped covariances of one model from its canonical ones."""
    if covariance_type == "spherical":
        return covars[:, 0]
    if covariance_type == "tied":
        return covars[0]
    return covars


def from_view(c: Tensor, covariance_type: str, K: int, D: int) -> Tensor:
    """Canonical covariances ``[K, D]`` / ``[K, D, D]`` from hmmlearn's setter shapes, checked.

    Raises:
        ValueError: wrong shape, non-positive variances, asymmetric or not positive definite matrices.
    """
    shape = raw_shape(covariance_type, K, D)
    if tuple(c.shape) != shape:
        raise ValueError(f"covars_ ({covariance_type}) must have shape {shape}, got {tuple(c.shape)}")
    if not is_full(covariance_type):
        if bool((c <= 0).any()):
            raise ValueError(f"covars_ ({covariance_type}) must be strictly positive")
        return c.unsqueeze(-1).expand(K, D).clone() if covariance_type == "spherical" else c
    if not torch.allclose(c, c.transpose(-1, -2), atol=1e-8, rtol=1e-6):
        raise ValueError(f"covars_ ({covariance_type}) must be symmetric")
    _, info = cholesky(c)
    if bool((info != 0).any()):
        which = info.reshape(-1).nonzero().flatten().tolist()
        raise ValueError(f"covars_ ({covariance_type}) of states {which} are not positive definite")
    return c.unsqueeze(0).expand(K, D, D).clone() if covariance_type == "tied" else c


def n_parameters(covariance_type: str, K: int, D: int) -> int:
    """Free scalars of the covariances (hmmlearn's count)."""
    return {"spherical": K, "diag": K * D, "full": K * D * (D + 1) // 2, "tied": D * (D + 1) // 2}[covariance_type]


def floor(covars: Tensor, covariance_type: str, min_covar: float) -> Tensor:
    """The floor every M-step keeps: variances ``>= min_covar`` (spherical/diag), eigenvalues ``>= min_covar``
    (full/tied, symmetrised first)."""
    if not is_full(covariance_type):
        return covars.clamp_min(min_covar)
    sym = 0.5 * (covars + covars.transpose(-1, -2))
    evals, evecs = torch.linalg.eigh(sym)
    if bool((evals >= min_covar).all()) and bool((torch.linalg.cholesky_ex(sym)[1] == 0).all()):
        return sym
    # eigenvalues below the floor, or (far from the origin of the scale) below what Cholesky resolves
    lo = torch.maximum(torch.full_like(evals[..., :1], min_covar), 1e-12 * evals.abs().amax(-1, keepdim=True))
    return evecs @ torch.diag_embed(evals.clamp(min=lo)) @ evecs.transpose(-1, -2)


# How far above min_covar, relative to the trace, clears_floor asks every eigenvalue to be: far beyond the
# rounding of Cholesky and of eigh (about D * 1e-16 of the largest eigenvalue), so it never passes a matrix that
# floor's eigenvalue test would change.
FLOOR_MARGIN = 1e-10


def clears_floor(sym: Tensor, min_covar: float) -> bool:
    """Whether every symmetric matrix of ``sym [..., D, D]`` has all its eigenvalues above ``min_covar`` with a
    margin (``FLOOR_MARGIN`` of its trace), so that :func:`floor` would keep it as it is: one Cholesky
    factorisation of ``sym - (min_covar + FLOOR_MARGIN |trace|) I`` instead of an eigendecomposition. False for a
    matrix near or under the floor and for NaN/Inf (then :func:`floor` decides by the eigenvalues).

    For a caller whose matrices are usually well above the floor (the learner's noise prior). :func:`floor`
    itself does not try it first: in the M-steps of the 2-D gestures some state of a batch sits at the floor in
    most iterations, and the Cholesky would be spent for nothing there."""
    shifted = sym.clone()
    diagonal = shifted.diagonal(dim1=-2, dim2=-1)
    diagonal.sub_(diagonal.sum(-1, keepdim=True).abs_().mul_(FLOOR_MARGIN).add_(min_covar))
    return not bool(torch.linalg.cholesky_ex(shifted).info.any())


def tie(per_state: Tensor, numer_sum: Tensor, denom_sum: Tensor, covariance_type: str) -> Tensor:
    """Reduce per-state estimates to the type's structure.

    ``spherical``: each state's variances averaged over features (hmmlearn); ``tied``: one matrix,
    ``numer_sum / denom_sum`` (``[M, D, D]`` / ``[M, 1, 1]``), for every state; others unchanged.
    """
    if covariance_type == "spherical":
        return per_state.mean(-1, keepdim=True).expand_as(per_state)
    if covariance_type == "tied":
        shared = numer_sum / denom_sum
        return shared.unsqueeze(1).expand_as(per_state)
    return per_state


@torch.no_grad()
def apply_floor_(raw: Tensor, covariance_type: str, min_covar: float) -> None:
    """Clamp raw parameters in place so every variance (spherical/diag) or every diagonal entry of the Cholesky
    factor squared (full/tied) is at least ``min_covar``."""
    lo = math.log(min_covar)
    if not is_full(covariance_type):
        raw.clamp_(min=lo)
    else:
        torch.diagonal(raw, dim1=-2, dim2=-1).clamp_(min=0.5 * lo)


def as_numpy_view(covars: Tensor, covariance_type: str) -> np.ndarray:
    return view(covars, covariance_type).detach().cpu().numpy().copy()
