"""How the learner estimates an HMM from a few demonstrations: covariances shrunk toward the stream's noise.

An exemplar is an HMM trained on ONE demonstration (New_W, eq. 21), a new prototype on three or so. Maximum
likelihood then gives each state a covariance from a handful of frames: near-degenerate, so that eq. 18
distances and line-7 log-likelihoods are dominated by estimation noise (on the FSDD and $1 recordings the
median eq. 19 distance between two one-demonstration exemplars of the same variant is 14 and 35 nats per
frame; with the shrinkage below 12 and 7, and the variants separate better: see benchmarks/README.md).

:class:`NoiseStatistics` keeps, over every demonstration the learner has perceived, the second moment of the
frame-to-frame differences divided by two: the covariance of the noise around a slowly varying state mean
(for a piecewise constant mean, ``E[(x_t - x_{t-1})(x_t - x_{t-1})^T] / 2`` is the within-state covariance),
a prior guess of a state's covariance that does not include the spread between states.
:func:`shrink_covariances_` moves every state's covariance toward it as a conjugate prior of ``tau``
pseudo-frames would: ``Sigma_k = (n_k S_k + tau Sigma_0) / (n_k + tau)``, ``n_k`` the state's expected frame
count, ``S_k`` its maximum-likelihood covariance. It is applied after every Baum-Welch fit and every
over-weighting update (a post-hoc MAP step; the EM iterations themselves stay maximum likelihood).
"""
from __future__ import annotations

from typing import Any

import torch

from cimodel.hmm import GaussianHMM
from cimodel.hmm.covariance import clears_floor, floor as floor_covariances

__all__ = ["NoiseStatistics", "shrink_covariances_"]


class NoiseStatistics:
    """Running covariance of the frame-to-frame differences / 2 over the perceived demonstrations."""

    def __init__(self, n_features: int) -> None:
        self.n_features = int(n_features)
        self.frames = 0
        self.sum_outer = torch.zeros(self.n_features, self.n_features, dtype=torch.float64)
        self._covariance: tuple[float, torch.Tensor] | None = None  # (min_covar, covariance) until the next change

    def perceive(self, x: torch.Tensor) -> None:
        """Add the differences of one validated ``[T, D]`` demonstration."""
        d = x.detach().to(torch.float64).diff(dim=0)
        self.frames += int(d.shape[0])
        self.sum_outer += d.T @ d / 2.0
        self._covariance = None

    def covariance(self, min_covar: float) -> torch.Tensor | None:
        """``[D, D]`` noise covariance (eigenvalues floored at ``min_covar``), None before any difference.
        Computed once per change of the statistics (do not modify the returned tensor)."""
        if self.frames == 0:
            return None
        if self._covariance is None or self._covariance[0] != min_covar:
            cov = self.sum_outer / self.frames
            sym = 0.5 * (cov + cov.T)  # far above the floor as a rule: kept without an eigendecomposition
            self._covariance = (min_covar, sym if clears_floor(sym, min_covar) else
                                floor_covariances(sym, "full", min_covar))
        return self._covariance[1]

    def state(self) -> tuple[int, torch.Tensor]:
        """What :meth:`restore` needs to undo later :meth:`perceive` calls (a learning step's transaction)."""
        return self.frames, self.sum_outer.clone()

    def restore(self, state: tuple[int, torch.Tensor]) -> None:
        self.frames, self.sum_outer = state[0], state[1].clone()
        self._covariance = None

    def to_dict(self) -> dict[str, Any]:
        return {"frames": self.frames, "sum_outer": self.sum_outer.clone()}

    @classmethod
    def from_dict(cls, d: dict[str, Any], n_features: int) -> "NoiseStatistics":
        """Rebuild from :meth:`to_dict`; raises ValueError for a malformed state."""
        out = cls(n_features)
        s = d["sum_outer"]
        if not isinstance(s, torch.Tensor) or tuple(s.shape) != (n_features, n_features):
            raise ValueError(f"noise statistics: sum_outer must be a [{n_features}, {n_features}] tensor")
        if not bool(torch.isfinite(s).all()):
            raise ValueError("noise statistics: sum_outer holds NaN/Inf")
        frames = d["frames"]
        if isinstance(frames, bool) or not isinstance(frames, int) or frames < 0:
            raise ValueError(f"noise statistics: frames must be an int >= 0, got {frames!r}")
        out.frames = frames
        out.sum_outer = s.to(torch.float64).clone()
        return out


@torch.no_grad()
def shrink_covariances_(model: GaussianHMM, tau: float, sigma0: torch.Tensor | None) -> GaussianHMM:
    """Shrink ``model``'s state covariances toward ``sigma0`` with ``tau`` pseudo-frames, in place.

    Uses the expected frame count of each state from the model's sufficient statistics (the fit or update
    that produced its parameters). Does nothing for ``tau == 0``, a missing ``sigma0`` or a model without
    statistics.
    """
    stats = model.statistics_
    if tau <= 0 or sigma0 is None or stats is None:
        return model
    n = stats.post.reshape(-1).to(torch.float64)  # [K]
    s0 = sigma0.to(torch.float64)
    if model.covariance_type == "diag":  # in the raw form (log variances) directly: what covars_ would set
        cov = torch.exp(model.cov_raw).to(torch.float64)
        new = (n[:, None] * cov + tau * torch.diagonal(s0)) / (n[:, None] + tau)
        model.cov_raw.copy_(torch.log(floor_covariances(new, "diag", model.min_covar).to(model.dtype)))
        model._set.add("c")
        return model
    cov = model.covariance_matrices().to(torch.float64)
    new = (n[:, None, None] * cov + tau * s0) / (n[:, None, None] + tau)
    model.covars_ = floor_covariances(new, model.covariance_type, model.min_covar).to(model.dtype)
    return model
