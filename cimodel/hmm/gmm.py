"""``GMMHMM``: HMMs whose states emit Gaussian mixtures (diag or full), hmmlearn's ``GMMHMM`` batched.

Each state ``k`` emits ``b_k(x) = sum_c w_kc N(x; mu_kc, Sigma_kc)``. Everything the chain does is
:class:`~cimodel.hmm.base.BaseHMM`'s; this module holds the mixture's stacked form (:class:`StackedGMM`), its
E-step statistics (expected frames and moments per component), its M-step — hmmlearn's ``GMMHMM._do_mstep``,
including that the covariances are taken about the component means of the E-step — and its initialisation
(k-means of each state's frames into ``n_mix`` components).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
import torch
from scipy.cluster.vq import kmeans2
from torch import Tensor, nn

from . import covariance as cov
from .base import BaseHMM, _plain
from .checks import check_int, check_prior, kmeans_seed
from .emissions import log_emission_cross, log_emission_diag, log_emission_full
from .init import hard_assignments, initial_transitions, pooled_moments, state_moments
from .mstep import Priors, Update, keep
from .params import CachedCholesky, StackedChain, check_compatible, common_band, masked_log_softmax, pad_states, scatter
from .records import check_chain, check_common, check_config, check_floor, check_tensor
from .serialization import CheckpointError
from .statistics import SufficientStatistics
from .trajectory import generalized_trajectory

__all__ = ["GMMHMM", "StackedGMM"]

FORMAT = "cimodel.GMMHMM"


@dataclass
class StackedGMM(CachedCholesky, StackedChain):
    """Parameters of ``M`` Gaussian-mixture HMMs (``K`` states, ``C`` components, ``D`` features).

    Attributes:
        log_startprob, log_transmat, log_endprob, band: the chain, as :class:`~cimodel.hmm.StackedParams`.
        log_weights: ``[M, K, C]`` log mixture weights.
        means: ``[M, K, C, D]``.
        covars: ``[M, K, C, D]`` variances (diag) or ``[M, K, C, D, D]`` matrices (full).
        covariance_type: ``"diag"`` or ``"full"``.
        scale_tril: cached Cholesky factors of full covariances.
    """

    log_startprob: Tensor
    log_transmat: Tensor
    log_weights: Tensor
    means: Tensor
    covars: Tensor
    covariance_type: str
    log_endprob: Tensor | None = None
    band: int | None = None
    scale_tril: Tensor | None = None

    def _flat(self) -> tuple[Tensor, Tensor]:
        """Components as states: means ``[M, K C, D]`` and variances / Cholesky factors."""
        M, K, C, D = self.means.shape
        c = self.cholesky() if self.covariance_type == "full" else self.covars
        return self.means.reshape(M, K * C, D), c.reshape(M, K * C, *c.shape[3:])

    def component_log_density(self, X: Tensor, owner: Tensor) -> Tensor:
        """``log w_kc N(x_t; mu_kc, Sigma_kc)`` of ``X [B, T, D]`` under each sequence's model -> ``[B, T, K, C]``."""
        M, K, C, D = self.means.shape
        means, covs = self._flat()
        lb = (log_emission_diag(X, means[owner], covs[owner]) if self.covariance_type == "diag"
              else log_emission_full(X, means[owner], covs[owner]))
        return lb.reshape(*lb.shape[:-1], K, C) + self.log_weights[owner].unsqueeze(1)

    def log_emission(self, X: Tensor, owner: Tensor, frames: Any = None, center: Tensor | None = None) -> Tensor:
        return torch.logsumexp(self.component_log_density(X, owner), -1)

    def cross_log_emission(self, X: Tensor) -> Tensor:
        """Every sequence of ``X [N, T, D]`` under every model -> ``[M, N, T, K]``."""
        M, K, C, D = self.means.shape
        means, covs = self._flat()
        lc = log_emission_cross(X, means, covs)  # [M, N, T, K C]
        lc = lc.reshape(*lc.shape[:3], K, C) + self.log_weights[:, None, None]
        return torch.logsumexp(lc, -1)

    def emission_stats(self, wg: Tensor, X: Tensor, frames: Any, owner: Tensor, n_models: int, log_b: Tensor
                       ) -> dict[str, Tensor]:
        """Expected frames ``post_mix [M, K, C]`` and moments ``obs``, ``obs2`` per component (about the centre)."""
        Xc = frames.Xc
        resp = torch.exp(self.component_log_density(X, owner) - log_b.unsqueeze(-1))  # [B, T, K, C]
        g = wg.unsqueeze(-1) * resp
        post_mix = scatter(g.sum(1), owner, n_models)
        obs = scatter(torch.einsum("btkc,btd->bkcd", g, Xc), owner, n_models)
        if self.covariance_type == "diag":
            obs2 = scatter(torch.einsum("btkc,btd->bkcd", g, Xc * Xc), owner, n_models)
        else:
            obs2 = scatter(torch.einsum("btkc,btd,bte->bkcde", g, Xc, Xc), owner, n_models)
        return {"obs": obs, "obs2": obs2, "post_mix": post_mix}

    def emission_m_step(self, stats: SufficientStatistics, min_covar: float, priors: Priors, update: Update
                        ) -> "StackedGMM":
        """hmmlearn's ``GMMHMM._do_mstep`` (with its default priors: maximum likelihood, covariances about the
        E-step's component means), floored at ``min_covar``; components without frames keep their parameters."""
        M, K, C, D = self.means.shape
        dt = stats.obs.dtype
        center = stats.center if stats.center is not None else torch.zeros(M, D, dtype=dt, device=stats.obs.device)
        c = center.to(dt)[:, None, None, :]  # [M, 1, 1, D]
        pm, post = stats.post_mix, stats.post  # [M, K, C], [M, K]
        seen = pm > 1e-10
        alpha1 = priors.weights - 1.0
        w_n = pm + alpha1
        w_d = (post + alpha1.sum(-1)).unsqueeze(-1)
        log_w = torch.where((post > 1e-10).unsqueeze(-1) & (w_d > 0),
                            torch.log(torch.clamp(w_n, min=0.0) / w_d.clamp_min(1e-300)), self.log_weights)
        log_w = keep(update.w, log_w, self.log_weights)
        lam = priors.means_weight  # [M, K, C]
        mu0_c = priors.means - c
        mu_c = (lam.unsqueeze(-1) * mu0_c + stats.obs) / (pm + lam).clamp_min(1e-300).unsqueeze(-1)
        means = keep(update.m, torch.where(seen.unsqueeze(-1), mu_c + c, self.means), self.means)
        d_old = self.means - c  # hmmlearn centres the covariance statistics on the E-step's means
        diff = means - c - mu0_c  # new mu - mu0
        if self.covariance_type == "diag":
            c_stats = stats.obs2 - 2 * d_old * stats.obs + pm.unsqueeze(-1) * d_old * d_old
            c_n = lam.unsqueeze(-1) * diff * diff + 2 * priors.covars_weight + c_stats
            c_d = pm.unsqueeze(-1) + 1 + 2 * (priors.covars + 1)
            new = torch.where(seen.unsqueeze(-1), c_n / c_d.clamp_min(1e-300), self.covars)
        else:
            cross = stats.obs.unsqueeze(-1) * d_old.unsqueeze(-2)
            c_stats = stats.obs2 - cross - cross.transpose(-1, -2) + pm[..., None, None] * d_old.unsqueeze(-1) * d_old.unsqueeze(-2)
            c_n = priors.covars.transpose(-1, -2) + lam[..., None, None] * diff.unsqueeze(-1) * diff.unsqueeze(-2) + c_stats
            c_d = (pm + 1 + priors.covars_weight + D + 1)[..., None, None]
            new = torch.where(seen[..., None, None], c_n / c_d.clamp_min(1e-300), self.covars)
        new = cov.floor(new, self.covariance_type, min_covar)
        return replace(self, log_weights=log_w, means=means, covars=keep(update.c, new, self.covars), scale_tril=None)

    def sample_emissions(self, states: Tensor, generator: torch.Generator) -> Tensor:
        M, n, T = states.shape
        C, D = self.means.shape[2:]
        mi = torch.arange(M, device=states.device)[:, None, None]
        w = self.log_weights.exp()[mi, states].detach().cpu().double().reshape(-1, C)
        comp = torch.multinomial(w, 1, generator=generator).reshape(M, n, T).to(states.device)
        z = torch.randn(M, n, T, D, generator=generator, dtype=torch.float64).to(self.means)
        mu = self.means[mi, states, comp]
        if self.covariance_type == "diag":
            return mu + torch.sqrt(self.covars[mi, states, comp]) * z
        return mu + (self.cholesky()[mi, states, comp] @ z.unsqueeze(-1)).squeeze(-1)

    def _fields(self) -> tuple[str, ...]:
        return ("log_startprob", "log_transmat", "log_weights", "means", "covars", "log_endprob")

    def to(self, dtype: torch.dtype) -> "StackedGMM":
        return replace(self, scale_tril=None if self.scale_tril is None else self.scale_tril.to(dtype),
                       **{f: None if getattr(self, f) is None else getattr(self, f).to(dtype) for f in self._fields()})

    def where(self, mask: Tensor, other: "StackedGMM") -> "StackedGMM":
        def pick(x: Tensor, y: Tensor) -> Tensor:
            return torch.where(mask.reshape(-1, *([1] * (x.dim() - 1))), x, y)

        return replace(self, scale_tril=None, **{f: pick(getattr(self, f), getattr(other, f))
                                                 for f in self._fields()[:5]})

    def take(self, other: "StackedGMM", letters: Update) -> "StackedGMM":
        return replace(self, log_startprob=keep(letters.s, other.log_startprob, self.log_startprob),
                       log_transmat=keep(letters.t, other.log_transmat, self.log_transmat),
                       log_weights=keep(letters.w, other.log_weights, self.log_weights),
                       means=keep(letters.m, other.means, self.means), covars=keep(letters.c, other.covars, self.covars),
                       scale_tril=None)


class GMMHMM(BaseHMM):
    """HMM with Gaussian-mixture emissions (hmmlearn's ``GMMHMM``), ``"diag"`` or ``"full"`` components.

    Args:
        n_states: number of hidden states ``K``.
        n_features: frame dimension ``D``.
        n_mix: mixture components per state ``C``.
        covariance_type: ``"diag"`` or ``"full"``.
        weights_prior, means_prior, means_weight, covars_prior, covars_weight: hmmlearn's GMMHMM priors and
            defaults (``None``: the type's default, which makes the M-step maximum likelihood).
        Others: see :class:`~cimodel.hmm.base.BaseHMM` (``params``/``init_params`` letters ``s t m c w``).
    """

    FORMAT = FORMAT
    VERSION = 2
    READS = (2,)
    LETTERS = "stmcw"

    def __init__(self, n_states: int, n_features: int, n_mix: int = 1, covariance_type: str = "diag",
                 topology: str = "left-right", *, weights_prior: Any = 1.0, means_prior: Any = 0.0,
                 means_weight: Any = 0.0, covars_prior: Any = None, covars_weight: Any = None, **kwargs: Any) -> None:
        if covariance_type not in ("diag", "full"):
            raise ValueError(f"GMMHMM covariance_type must be 'diag' or 'full', got {covariance_type!r}")
        check_int("n_mix", n_mix, 1)
        super().__init__(n_states, n_features, topology, **kwargs)
        self.n_mix, self.covariance_type = int(n_mix), covariance_type
        K, C, D = self.n_states, self.n_mix, self.n_features
        full = covariance_type == "full"
        # the Dirichlet and the means' precision >= 0; the covariance priors any finite numbers (hmmlearn's GMMHMM
        # defaults are negative)
        check_prior("weights_prior", weights_prior, (K, C), 0.0)
        check_prior("means_prior", means_prior, (K, C, D))
        check_prior("means_weight", means_weight, (K, C), 0.0)
        if covars_prior is not None:
            check_prior("covars_prior", covars_prior, (K, C, D, D) if full else (K, C, D))
        if covars_weight is not None:
            check_prior("covars_weight", covars_weight, (K, C) if full else (K, C, D))
        self.weights_prior, self.means_prior, self.means_weight = weights_prior, means_prior, means_weight
        default_prior, default_weight = ((-1.5, 0.0) if covariance_type == "diag" else (0.0, -(1.0 + D + 1.0)))
        self.covars_prior = default_prior if covars_prior is None else covars_prior
        self.covars_weight = default_weight if covars_weight is None else covars_weight
        fk = dict(dtype=self.dtype, device=self.device)
        self._new_tensors_(parameters={
            "weight_logits": torch.zeros(K, C, **fk), "means": torch.zeros(K, C, D, **fk),
            "cov_raw": torch.zeros((K, C, D) if covariance_type == "diag" else (K, C, D, D), **fk)})

    # ------------------------------------------------------------------ batched hooks
    def stack_family(self) -> tuple:
        return ("GMMHMM", self.covariance_type, self.n_features, self.n_mix)

    @classmethod
    def stack(cls, models: Sequence["GMMHMM"], *, differentiable: bool = False, n_states: int | None = None
              ) -> StackedGMM:
        models = list(models)
        check_compatible(models, same_states=n_states is None)
        m0 = models[0]
        K = n_states or m0.n_states

        def raw(name: str, dims: tuple[int, ...], value: Any) -> Tensor:
            return torch.stack([pad_states(getattr(m, name), K, dims, value) for m in models])

        with torch.set_grad_enabled(differentiable and torch.is_grad_enabled()):
            ls = masked_log_softmax(raw("start_logits", (0,), 0.0), raw("start_mask", (0,), False))
            lt = masked_log_softmax(raw("trans_logits", (0, 1), 0.0), raw("trans_mask", (0, 1), False))
            lt = torch.where(torch.isnan(lt), torch.full_like(lt, float("-inf")), lt)
            lw = raw("weight_logits", (0,), 0.0).log_softmax(-1)
            means, cr = raw("means", (0,), 0.0), raw("cov_raw", (0,), 0.0)
            if not differentiable:
                ls, lt, lw, means, cr = (t.detach() for t in (ls, lt, lw, means, cr))
            tril = None
            if m0.covariance_type == "diag":
                covars = torch.exp(cr)
            else:
                tril = torch.tril(cr, -1) + torch.diag_embed(torch.exp(torch.diagonal(cr, dim1=-2, dim2=-1)))
                covars = tril @ tril.transpose(-1, -2)
            log_end = None
            if any(m.strict for m in models):
                log_end = torch.zeros(len(models), K, dtype=m0.dtype, device=m0.device)
                for i, m in enumerate(models):
                    if m.strict:
                        log_end[i, : m.n_states - 1] = float("-inf")
                        log_end[i, m.n_states:] = float("-inf")
        return StackedGMM(ls, lt, lw, means, covars, m0.covariance_type, log_end, common_band(models), tril)

    @classmethod
    def initialise(cls, models: Sequence["GMMHMM"], X: Tensor, lengths: Tensor, owner: Tensor, w: Tensor,
                   center: Tensor, K: int) -> StackedGMM:
        """States by uniform segmentation (left-right) or k-means (ergodic); each state's frames split into
        ``n_mix`` components by k-means++ (seeded); weights uniform; every component starts with the model's
        pooled covariance (+ ``min_covar`` I, as hmmlearn)."""
        M, m0 = len(models), models[0]
        C, D, dt, dev = m0.n_mix, m0.n_features, X.dtype, X.device
        labels, trans = hard_assignments(models, X, lengths, owner, w, K)
        full = m0.covariance_type == "full"
        g_mu, g_cov = pooled_moments(*state_moments(labels, lengths, owner, w, X - center[owner].unsqueeze(1), M, K,
                                                    full), m0.min_covar)
        means = (g_mu + center)[:, None, None, :].expand(M, K, C, D).clone()
        t = torch.arange(X.shape[1], device=dev)
        valid = t[None, :] < lengths[:, None]
        for i, m in enumerate(models):
            rows = (owner == i).nonzero().flatten()
            frames, states = X[rows][valid[rows]], labels[rows][valid[rows]]
            for k in range(m.n_states):
                fk = frames[states == k].cpu().double().numpy()
                if len(fk) >= C:
                    centers, _ = kmeans2(fk, C, minit="++", seed=kmeans_seed(m.seed + k))
                    means[i, k] = torch.from_numpy(centers).to(dt)
                elif len(fk):
                    means[i, k] = torch.from_numpy(fk.mean(0)).to(dt)
        if m0.covariance_type == "diag":
            covars = g_cov[:, None, None, :].expand(M, K, C, D).clone()
        else:
            covars = g_cov[:, None, None].expand(M, K, C, D, D).clone()
        log_w = torch.full((M, K, C), -math.log(C), dtype=dt, device=dev)
        ls, lt = initial_transitions(models, trans, K)
        base = cls.stack(models, n_states=K)
        return StackedGMM(ls, lt, log_w, means, covars, m0.covariance_type, base.log_endprob, base.band)

    @classmethod
    def stack_priors(cls, models: Sequence["GMMHMM"], K: int, dtype: torch.dtype, device: Any) -> Priors:
        def b(v: Any, shape: tuple[int, ...], dims: tuple[int, ...], fill: float) -> Tensor:
            return pad_states(torch.as_tensor(v, dtype=dtype, device=device).broadcast_to(shape), K, dims, fill)

        out: dict[str, list[Tensor]] = {n: [] for n in ("startprob", "transmat", "means", "means_weight", "covars",
                                                       "covars_weight", "weights")}
        for m in models:
            k, C, D = m.n_states, m.n_mix, m.n_features
            full = m.covariance_type == "full"
            out["startprob"].append(b(m.startprob_prior, (k,), (0,), 1.0))
            out["transmat"].append(b(m.transmat_prior, (k, k), (0, 1), 1.0))
            out["weights"].append(b(m.weights_prior, (k, C), (0,), 1.0))
            out["means"].append(b(m.means_prior, (k, C, D), (0,), 0.0))
            out["means_weight"].append(b(m.means_weight, (k, C), (0,), 0.0))
            out["covars"].append(b(m.covars_prior, (k, C, D, D) if full else (k, C, D), (0,), 0.0))
            out["covars_weight"].append(b(m.covars_weight, (k, C) if full else (k, C, D), (0,), 0.0))
        return Priors(**{n: torch.stack(v) for n, v in out.items()})

    # ------------------------------------------------------------------ emissions
    def _canonical(self) -> tuple[Tensor, Tensor | None]:
        if self.covariance_type == "diag":
            return torch.exp(self.cov_raw), None
        r = self.cov_raw
        tril = torch.tril(r, -1) + torch.diag_embed(torch.exp(torch.diagonal(r, dim1=-2, dim2=-1)))
        return tril @ tril.transpose(-1, -2), tril

    def emission_log_density(self, X: Tensor) -> Tensor:
        K, C, D = self.n_states, self.n_mix, self.n_features
        covars, tril = self._canonical()
        means = self.means.to(X.dtype).reshape(K * C, D)
        lb = (log_emission_diag(X, means, covars.to(X.dtype).reshape(K * C, D)) if tril is None
              else log_emission_full(X, means, tril.to(X.dtype).reshape(K * C, D, D)))
        lw = self.weight_logits.log_softmax(-1).to(X.dtype)
        return torch.logsumexp(lb.reshape(*lb.shape[:-1], K, C) + lw, -1)

    def _n_emission_parameters(self, letters: str) -> int:
        K, C, D = self.n_states, self.n_mix, self.n_features
        n = K * C * D if "m" in letters else 0
        if "c" in letters:
            n += K * C * (D if self.covariance_type == "diag" else D * (D + 1) // 2)
        return n + (K * (C - 1) if "w" in letters else 0)

    @classmethod
    def _raw_emission_stack(cls, params: StackedGMM) -> dict[str, tuple[str, Tensor, int]]:
        if params.covariance_type == "diag":
            raw = torch.log(params.covars)
        else:
            L = params.cholesky()
            raw = torch.tril(L, -1) + torch.diag_embed(torch.log(torch.diagonal(L, dim1=-2, dim2=-1)))
        return {"w": ("weight_logits", params.log_weights.clamp_min(-1e4), 1), "m": ("means", params.means, 1),
                "c": ("cov_raw", raw, 1)}

    @torch.no_grad()
    def apply_covariance_floor_(self) -> None:
        """Clamp the covariance parameters in place to the floor ``min_covar`` EM keeps."""
        cov.apply_floor_(self.cov_raw, self.covariance_type, self.min_covar)

    def generalized_trajectory(self, T: int | None = None, *, interpolate: bool = False) -> Tensor:
        """The generalised trajectory of the chain with each state's mixture mean ``sum_c w_kc mu_kc``."""
        w = self.weight_logits.softmax(-1).unsqueeze(-1)
        return generalized_trajectory(self.log_transmat(), self.log_startprob(), (w * self.means).sum(1), T,
                                      interpolate=interpolate)

    # ------------------------------------------------------------------ hmmlearn views
    @property
    def weights_(self) -> np.ndarray:
        return self.weight_logits.detach().softmax(-1).cpu().numpy()

    @weights_.setter
    def weights_(self, value: Any) -> None:
        wts = self._as_param_tensor(value, (self.n_states, self.n_mix), "weights_")
        if bool((wts < 0).any()) or not torch.allclose(wts.sum(-1), torch.ones_like(wts[:, 0]), atol=1e-6):
            raise ValueError("weights_ rows must be non-negative and sum to 1")
        with torch.no_grad():
            self.weight_logits.copy_(torch.log(wts).clamp_min(-1e4))
        self._set.add("w")

    @property
    def means_(self) -> np.ndarray:
        return self.means.detach().cpu().numpy().copy()

    @means_.setter
    def means_(self, value: Any) -> None:
        m = self._as_param_tensor(value, (self.n_states, self.n_mix, self.n_features), "means_")
        with torch.no_grad():
            self.means.copy_(m)
        self._set.add("m")

    @property
    def covars_(self) -> np.ndarray:
        """``[K, C, D]`` variances (diag) or ``[K, C, D, D]`` matrices (full), hmmlearn's shapes."""
        with torch.no_grad():
            return self._canonical()[0].cpu().numpy().copy()

    @covars_.setter
    def covars_(self, value: Any) -> None:
        K, C, D = self.n_states, self.n_mix, self.n_features
        c = self._as_param_tensor(value, (K, C, D) if self.covariance_type == "diag" else (K, C, D, D), "covars_")
        if self.covariance_type == "full":
            c = self._matrices_to_factor(value, c)
        canon = cov.from_view(c.reshape(K * C, *c.shape[2:]), self.covariance_type, K * C, D).reshape(c.shape)
        self._check_floor(c, self.covariance_type == "full")
        with torch.no_grad():
            if self.covariance_type == "diag":
                self.cov_raw.copy_(torch.log(canon))
            else:
                L = cov.cholesky(canon)[0]  # factorable: from_view checked it
                self.cov_raw.copy_(torch.tril(L, -1) + torch.diag_embed(torch.log(torch.diagonal(L, dim1=-2, dim2=-1))))
        self._set.add("c")

    # ------------------------------------------------------------------ interop and files
    @classmethod
    def from_hmmlearn(cls, hm: Any, **kwargs: Any) -> "GMMHMM":
        """An ergodic GMMHMM with the parameters and priors of a fitted ``hmmlearn.hmm.GMMHMM``."""
        K, C, D = np.asarray(hm.means_).shape
        kwargs.setdefault("topology", "ergodic")
        kwargs.setdefault("min_covar", float(hm.min_covar))
        for name in ("startprob_prior", "transmat_prior", "weights_prior", "means_prior", "means_weight",
                     "covars_prior", "covars_weight"):
            v = getattr(hm, name, None)
            if v is not None and name not in kwargs:
                kwargs[name] = np.asarray(v, dtype=np.float64).tolist()
        m = cls(K, D, C, hm.covariance_type, **kwargs)
        m.startprob_, m.transmat_, m.weights_ = hm.startprob_, hm.transmat_, hm.weights_
        m.means_, m.covars_ = hm.means_, hm.covars_
        return m

    def to_hmmlearn(self) -> Any:
        """An ``hmmlearn.hmm.GMMHMM`` with the same parameters and priors (needs hmmlearn installed)."""
        from hmmlearn import hmm as hl  # optional peer (dev extra): imported only when asked for

        out = hl.GMMHMM(n_components=self.n_states, n_mix=self.n_mix, covariance_type=self.covariance_type,
                        min_covar=self.min_covar, init_params="", params=self.params, n_iter=self.n_iter, tol=self.tol,
                        weights_prior=np.asarray(self.weights_prior, dtype=float), means_prior=np.asarray(self.means_prior, dtype=float),
                        means_weight=np.asarray(self.means_weight, dtype=float),
                        covars_prior=np.asarray(self.covars_prior, dtype=float),
                        covars_weight=np.asarray(self.covars_weight, dtype=float))
        out.n_features = self.n_features
        out.startprob_, out.transmat_ = self.startprob_.astype(float), self.transmat_.astype(float)
        out.weights_, out.means_, out.covars_ = self.weights_.astype(float), self.means_.astype(float), self.covars_.astype(float)
        return out

    def config(self) -> dict[str, Any]:
        return dict(super().config(), n_mix=self.n_mix, covariance_type=self.covariance_type,
                    weights_prior=_plain(self.weights_prior), means_prior=_plain(self.means_prior),
                    means_weight=_plain(self.means_weight), covars_prior=_plain(self.covars_prior),
                    covars_weight=_plain(self.covars_weight))

    def to_dict(self) -> dict[str, Any]:
        """The model as tensors and primitives (format ``cimodel.GMMHMM``, version 2)."""
        d = self._record()
        d["weights"] = torch.as_tensor(self.weights_)
        d["means"] = self.means.detach().cpu().clone()
        tril = self._canonical()[1]
        d["covars"] = torch.as_tensor(self.covars_) if tril is None or self.dtype == torch.float64 else \
            cov.float64_products(tril).cpu().clone()
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "GMMHMM":
        """Rebuild from :meth:`to_dict`, every config value and tensor shape checked before allocation.

        Raises:
            CheckpointError: another format or version, or a malformed record.
        """
        cls._check_format(d)
        cfg = check_config(d.get("config"), FORMAT, ("diag", "full"), extra_keys=("n_mix",))
        if "n_mix" not in cfg or not 1 <= cfg["n_mix"] <= 1024:
            raise CheckpointError(f"corrupt {FORMAT} record: config n_mix missing or outside [1, 1024]")
        if d.get("dtype") not in ("float32", "float64"):
            raise CheckpointError(f"corrupt {FORMAT} record: dtype {d.get('dtype')!r}")
        K, D, C = cfg["n_states"], cfg["n_features"], cfg["n_mix"]
        full = cfg.get("covariance_type", "diag") == "full"
        check_chain(d, K, FORMAT)
        check_tensor(d, "weights", (K, C), FORMAT)
        check_tensor(d, "means", (K, C, D), FORMAT)
        covars = check_tensor(d, "covars", (K, C, D, D) if full else (K, C, D), FORMAT)
        check_floor(covars, full, cfg.get("min_covar", 1e-3), FORMAT)
        check_common(d, K, D, full, FORMAT, n_mix=C)
        dtype = torch.float64 if d["dtype"] == "float64" else torch.float32
        return cls._rebuild(cfg, dtype, d, ("weights", "means", "covars"))

    def extra_repr(self) -> str:
        return (f"n_states={self.n_states}, n_features={self.n_features}, n_mix={self.n_mix}, "
                f"covariance_type={self.covariance_type!r}, topology={self.topology!r}")
