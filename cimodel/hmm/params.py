"""The one parameter form of the engine: Gaussian HMM parameters of ``M`` models stacked along dim 0.

A :class:`~cimodel.hmm.GaussianHMM` keeps unconstrained tensors (``start_logits``, ``trans_logits``, ``means``,
``cov_raw``: log variances, or a Cholesky factor with log diagonal) so gradient descent can move them freely.
Everything that computes with parameters — bank scoring, Baum-Welch, sampling — works on
:class:`StackedParams`, built from any number of compatible models by the one function
:func:`stack_parameters` (one model: ``model.stacked()``), which stacks the raw tensors and transforms them
once.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import Any

import torch
from torch import Tensor

from .emissions import log_emission_batched

__all__ = ["StackedParams", "stack_parameters", "check_compatible", "common_band", "bakis_masks",
           "masked_log_softmax", "scale_tril_from_raw", "raw_from_scale_tril", "min_length"]


def bakis_masks(n_states: int, topology: str, max_jump: int) -> tuple[Tensor, Tensor]:
    """Allowed start states ``[K]`` and transitions ``[K, K]`` (False = structural zero).

    ``"left-right"`` (Bakis): start in state 0, jumps of ``0..max_jump`` states; ``"ergodic"``: everything.
    """
    if topology == "ergodic":
        return torch.ones(n_states, dtype=torch.bool), torch.ones(n_states, n_states, dtype=torch.bool)
    if topology != "left-right":
        raise ValueError(f"topology must be 'left-right' or 'ergodic', got {topology!r}")
    if max_jump < 1:
        raise ValueError(f"max_jump must be >= 1, got {max_jump}")
    i = torch.arange(n_states)
    jump = i[None, :] - i[:, None]
    trans = (jump >= 0) & (jump <= max_jump)
    start = i == 0
    return start, trans


def min_length(n_states: int, max_jump: int, strict: bool) -> int:
    """Shortest sequence a model can explain (> 1 only for strict left-right models, which end in the last state)."""
    return math.ceil((n_states - 1) / max_jump) + 1 if strict else 1


def masked_log_softmax(logits: Tensor, mask: Tensor) -> Tensor:
    """Log-probabilities from unconstrained logits ``[..., K]``; ``mask`` False = structural zero (``-inf``)."""
    return logits.masked_fill(~mask, float("-inf")).log_softmax(-1)


def scale_tril_from_raw(raw: Tensor) -> Tensor:
    """Cholesky factors ``[..., D, D]`` from the full-covariance parameters (strict lower part, log diagonal)."""
    return torch.tril(raw, -1) + torch.diag_embed(torch.exp(torch.diagonal(raw, dim1=-2, dim2=-1)))


def raw_from_scale_tril(L: Tensor) -> Tensor:
    """Inverse of :func:`scale_tril_from_raw`."""
    return torch.tril(L, -1) + torch.diag_embed(torch.log(torch.diagonal(L, dim1=-2, dim2=-1)))


@dataclass
class StackedParams:
    """Parameters of ``M`` Gaussian HMMs with ``K`` states over ``D`` features, stacked along dim 0.

    Attributes:
        log_startprob: ``[M, K]`` log pi.
        log_transmat: ``[M, K, K]`` log A (row = from-state).
        means: ``[M, K, D]``.
        covars: ``[M, K, D]`` variances (``"diag"``) or ``[M, K, D, D]`` matrices (``"full"``).
        covariance_type: ``"diag"`` or ``"full"``.
        log_endprob: ``[M, K]`` allowed final states (``0`` / ``-inf``), ``None`` = any.
        band: the largest forward jump when all models are left-right (exact banded recursions), else ``None``.
        scale_tril: ``[M, K, D, D]`` Cholesky factors of full covariances (computed from ``covars`` when
            ``None``).
    """

    log_startprob: Tensor
    log_transmat: Tensor
    means: Tensor
    covars: Tensor
    covariance_type: str
    log_endprob: Tensor | None = None
    band: int | None = None
    scale_tril: Tensor | None = None

    @property
    def startprob(self) -> Tensor:
        return torch.exp(self.log_startprob)

    @property
    def transmat(self) -> Tensor:
        return torch.exp(self.log_transmat)

    @property
    def n_models(self) -> int:
        return self.means.shape[0]

    def cholesky(self) -> Tensor:
        """Cholesky factors ``[M, K, D, D]`` (``"full"`` only), cached."""
        if self.covariance_type != "full":
            raise ValueError(f"cholesky() is for full covariances, these are {self.covariance_type!r}")
        if self.scale_tril is None:
            self.scale_tril = torch.linalg.cholesky(self.covars)
        return self.scale_tril

    def emission_covars(self) -> Tensor:
        """What the emission densities take: variances (diag) or Cholesky factors (full)."""
        return self.covars if self.covariance_type == "diag" else self.cholesky()

    def log_emission(self, X: Tensor, owner: Tensor) -> Tensor:
        """``X [B, T, D]`` scored by the model each sequence belongs to (``owner [B]``) -> ``[B, T, K]``."""
        return log_emission_batched(X, self.means[owner], self.emission_covars()[owner])

    def where(self, mask: Tensor, other: "StackedParams") -> "StackedParams":
        """Models where ``mask [M]`` is True from ``self``, the others from ``other``."""
        def pick(x: Tensor, y: Tensor) -> Tensor:
            return torch.where(mask.reshape(-1, *([1] * (x.dim() - 1))), x, y)

        tril = None
        if self.scale_tril is not None and other.scale_tril is not None:
            tril = pick(self.scale_tril, other.scale_tril)
        return replace(self, log_startprob=pick(self.log_startprob, other.log_startprob),
                       log_transmat=pick(self.log_transmat, other.log_transmat), means=pick(self.means, other.means),
                       covars=pick(self.covars, other.covars), scale_tril=tril)


def check_compatible(models: Sequence[Any]) -> None:
    """Models that can be stacked: all Gaussian HMMs with the same ``n_states``, ``n_features``, covariance
    type, dtype and device.

    Raises:
        ValueError: no models, or a mismatch (naming the model).
        TypeError: something that is not a Gaussian HMM.
    """
    if len(models) == 0:
        raise ValueError("no models given")
    m0 = models[0]
    for i, m in enumerate(models):
        if not isinstance(getattr(m, "cov_raw", None), Tensor) or not hasattr(m, "trans_mask"):
            raise TypeError(f"model {i} is a {type(m).__name__}, not a GaussianHMM")
        if (m.n_states, m.n_features, m.covariance_type) != (m0.n_states, m0.n_features, m0.covariance_type):
            raise ValueError(
                f"model {i} has (n_states, n_features, covariance_type) = "
                f"{(m.n_states, m.n_features, m.covariance_type)}, model 0 has "
                f"{(m0.n_states, m0.n_features, m0.covariance_type)}"
            )
        if m.dtype != m0.dtype or m.device != m0.device:
            raise ValueError(f"model {i} has dtype/device {m.dtype}/{m.device}, model 0 {m0.dtype}/{m0.device}")


def common_band(models: Sequence[Any]) -> int | None:
    """One band for a batch of models: the largest jump if all are left-right (exact for all), else None."""
    bands = [m.band for m in models]
    return None if any(b is None for b in bands) else max(bands)


def stack_parameters(models: Sequence[Any], *, differentiable: bool = False) -> StackedParams:
    """The parameters of compatible models as one :class:`StackedParams` (the engine's one parameter form).

    The raw tensors are stacked first and transformed once (softmax over the allowed entries, exponentiated
    log variances, Cholesky factors from their raw form).

    Args:
        models: compatible :class:`~cimodel.hmm.GaussianHMM` (see :func:`check_compatible`).
        differentiable: keep the autograd graph to the models' parameters (bank scoring); by default the
            result is detached.
    """
    models = list(models)
    check_compatible(models)
    with torch.set_grad_enabled(differentiable and torch.is_grad_enabled()):
        def stack(name: str) -> Tensor:
            return torch.stack([getattr(m, name) for m in models])

        log_start = masked_log_softmax(stack("start_logits"), stack("start_mask"))
        log_trans = masked_log_softmax(stack("trans_logits"), stack("trans_mask"))
        means, raw = stack("means"), stack("cov_raw")
        if not differentiable:
            log_start, log_trans, means, raw = (t.detach() for t in (log_start, log_trans, means, raw))
        tril = None
        if models[0].covariance_type == "diag":
            covars = torch.exp(raw)
        else:
            tril = scale_tril_from_raw(raw)
            covars = tril @ tril.transpose(-1, -2)
        log_end = None
        if any(m.strict for m in models):
            m0 = models[0]
            log_end = torch.zeros(len(models), m0.n_states, dtype=m0.dtype, device=m0.device)
            strict = torch.tensor([m.strict for m in models], device=m0.device)
            log_end[strict, :-1] = float("-inf")
    return StackedParams(log_start, log_trans, means, covars, models[0].covariance_type, log_end,
                         common_band(models), tril)
