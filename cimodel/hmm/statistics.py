"""Sufficient statistics of Baum-Welch: what a model keeps so it can absorb new demonstrations (Sec. IV-B)."""

from __future__ import annotations

from dataclasses import dataclass, replace

import torch
from torch import Tensor

__all__ = ["SufficientStatistics"]

_COUNTS = ("start", "trans", "post", "obs", "obs2", "weight", "loglik")
_OPTIONAL = ("center", "post_mix")


@dataclass
class SufficientStatistics:
    """Expected counts of Baum-Welch for ``M`` models (``[M, ...]``), weighted by sequence weights.

    ``weight`` is the total sequence weight behind the statistics (``n`` for a prototype built from
    ``n`` sequences); ``loglik`` the weighted total log-likelihood of those sequences at the E-step.
    The first and second moments are taken about ``center [M, D]`` (``None``: the origin), by default the
    mean of the training frames: re-estimated variances are then differences of moderate numbers, exact
    however far the data sit from the origin. Statistics add (``a + b`` pools two sets of sequences; ``b``
    is first moved to ``a``'s centre) and scale (``w * a`` re-weights them).

    Mixture emissions (:class:`~cimodel.hmm.GMMHMM`) add a mixture axis: ``post_mix [M, K, C]`` (expected
    frames per component), ``obs [M, K, C, D]`` and ``obs2 [M, K, C, D(, D)]``.
    """

    start: Tensor  # [M, K]
    trans: Tensor  # [M, K, K]
    post: Tensor  # [M, K]
    obs: Tensor  # [M, K, D]: sum_t gamma_t(k) (x_t - c)
    obs2: Tensor  # [M, K, D] (diag) | [M, K, D, D] (full): second moments about c
    weight: Tensor  # [M]
    loglik: Tensor  # [M]
    center: Tensor | None = None  # [M, D]
    post_mix: Tensor | None = None  # [M, K, C] (mixture emissions only)

    def _counts(self) -> list[Tensor]:
        return [getattr(self, n) for n in _COUNTS] + ([] if self.post_mix is None else [self.post_mix])

    def _rebuild(self, counts: list[Tensor], center: Tensor | None) -> "SufficientStatistics":
        mix = counts[len(_COUNTS)] if len(counts) > len(_COUNTS) else None
        return SufficientStatistics(*counts[:len(_COUNTS)], center, mix)

    def moved_to(self, center: Tensor | None) -> "SufficientStatistics":
        """The same statistics with moments about ``center [M, D]`` (``None``: the origin)."""
        if center is None and self.center is None:
            return self
        mine = self.center if self.center is not None else torch.zeros_like(center)
        new = center if center is not None else torch.zeros_like(mine)
        d = (mine - new).to(self.obs.dtype)  # x - new = (x - mine) + d
        if not bool(d.any()):
            return replace(self, center=center)
        post = self.post if self.post_mix is None else self.post_mix  # [M, K(, C)]
        d = d.reshape(d.shape[0], *([1] * (self.obs.dim() - 2)), d.shape[-1])  # [M, 1(, 1), D]
        pd = post.unsqueeze(-1) * d
        obs = self.obs + pd
        if self.obs2.dim() == self.obs.dim():  # diagonal second moments
            obs2 = self.obs2 + 2.0 * self.obs * d + pd * d
        else:
            cross = self.obs.unsqueeze(-1) * d.unsqueeze(-2)
            obs2 = self.obs2 + cross + cross.transpose(-1, -2) + pd.unsqueeze(-1) * d.unsqueeze(-2)
        return replace(self, obs=obs, obs2=obs2, center=center)

    def __add__(self, other: "SufficientStatistics") -> "SufficientStatistics":
        other = other.moved_to(self.center)
        return self._rebuild([a + b for a, b in zip(self._counts(), other._counts())], self.center)

    def __mul__(self, w: float | Tensor) -> "SufficientStatistics":
        w = torch.as_tensor(w, dtype=self.start.dtype, device=self.start.device)
        out = [v * w.reshape(-1, *([1] * (v.dim() - 1))) if w.dim() else v * w for v in self._counts()]
        return self._rebuild(out, self.center)

    __rmul__ = __mul__

    def split(self) -> list["SufficientStatistics"]:
        """The statistics of each stacked model, as ``M`` stacks of one (copies: a model fitted in a batch must
        not keep, and save, the whole batch's tensors; a stack of one is returned as it is)."""
        if self.start.shape[0] == 1:  # a batch of one model: its tensors are its own already
            return [self]
        parts = [[t.clone() for t in v.split(1)] for v in self._counts()]
        M = len(parts[0])
        centers = [None] * M if self.center is None else [t.clone() for t in self.center.split(1)]
        return [self._rebuild([p[i] for p in parts], centers[i]) for i in range(M)]

    def states(self, K: int) -> "SufficientStatistics":
        """The statistics of the first ``K`` states (drops the padding of a batch of models of several sizes)."""
        if self.start.shape[-1] == K:
            return self
        state_axes = {"start": (1,), "trans": (1, 2), "post": (1,), "obs": (1,), "obs2": (1,), "weight": (),
                      "loglik": (), "post_mix": (1,)}
        names = list(_COUNTS) + ([] if self.post_mix is None else ["post_mix"])
        out = []
        for n, v in zip(names, self._counts()):
            for ax in state_axes[n]:
                v = v.narrow(ax, 0, K)
            out.append(v)
        return self._rebuild(out, self.center)

    def where(self, mask: Tensor, other: "SufficientStatistics") -> "SufficientStatistics":
        """Models where ``mask [M]`` is True from ``self``, the others from ``other`` (same centres)."""
        return self._rebuild([torch.where(mask.reshape(-1, *([1] * (a.dim() - 1))), a, b)
                              for a, b in zip(self._counts(), other._counts())], self.center)

    def to(self, dtype: torch.dtype) -> "SufficientStatistics":
        """The statistics in ``dtype`` (``self`` when they already are)."""
        if all(v.dtype == dtype for v in self._counts()) and (self.center is None or self.center.dtype == dtype):
            return self
        return self._rebuild([v.to(dtype) for v in self._counts()], None if self.center is None else self.center.to(dtype))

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
        counts = [torch.cat([s._counts()[i] for s in items], 0) for i in range(len(items[0]._counts()))]
        return items[0]._rebuild(counts, center)

    def to_dict(self) -> dict[str, Tensor]:
        d = {n: getattr(self, n) for n in _COUNTS}
        for n in _OPTIONAL:
            if getattr(self, n) is not None:
                d[n] = getattr(self, n)
        return d

    @staticmethod
    def from_dict(d: dict[str, Tensor]) -> "SufficientStatistics":
        return SufficientStatistics(*(d[n] for n in _COUNTS), d.get("center"), d.get("post_mix"))
