"""``GaussianHMM``: a differentiable Gaussian hidden Markov model as a ``torch.nn.Module`` (one model's face).

hmmlearn's ``GaussianHMM`` with its four covariance types, ``params``/``init_params``, MAP priors and
``ConvergenceMonitor`` (see :class:`~cimodel.hmm.base.BaseHMM` for the shared surface), batched like
everything in the engine. A fitted model keeps its sufficient statistics, so it can absorb one more
demonstration with weight 1 against its own weight ``n`` — the "over-weighting" re-estimation of the paper's
Section IV-B — without storing past sequences.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any, Literal

import numpy as np
import torch
from torch import Tensor, nn

from . import covariance as cov
from . import interop
from .base import BaseHMM, _plain
from .checks import check_prior
from .emissions import log_emission_diag, log_emission_full
from .init import initialise_gaussian
from .params import StackedParams, stack_parameters, stack_priors
from .records import check_gaussian_record
from .trajectory import generalized_trajectory

CovarianceType = Literal["spherical", "diag", "full", "tied"]
Topology = Literal["left-right", "ergodic"]

__all__ = ["GaussianHMM", "FORMAT", "VERSION"]

FORMAT = "cimodel.GaussianHMM"  # the file format of GaussianHMM.save
VERSION = 2  # 2: statistics carry the centre of their moments; version-1 records (moments about 0) still load


class GaussianHMM(BaseHMM):
    """Gaussian HMM with ``n_states`` states over ``n_features``-dimensional frames.

    Args:
        n_states: number of hidden states ``K`` (the paper uses 10 for visual/motor data, 5 for audio).
        n_features: frame dimension ``D``.
        covariance_type: ``"spherical"``, ``"diag"``, ``"full"`` or ``"tied"`` (hmmlearn's).
        topology, max_jump, strict, min_covar, n_iter, tol, verbose, params, init_params, startprob_prior,
            transmat_prior, algorithm, dtype, device, seed: see :class:`~cimodel.hmm.base.BaseHMM`
            (``params``/``init_params`` letters ``s t m c``).
        means_prior, means_weight: mean and precision (>= 0) of the normal prior of the means (hmmlearn's).
        covars_prior, covars_weight: the inverse-gamma (spherical, diag) or inverse-Wishart (full, tied) prior
            of the covariances, as hmmlearn uses them. The default ``covars_prior=0`` is plain maximum
            likelihood with the ``min_covar`` floor; hmmlearn's default is ``1e-2``. Spherical/diag scales
            must be >= 0; ``covars_weight`` may be any finite number (hmmlearn's ``max(covars_weight - 1, 0)``,
            full/tied ``- D``: values below that mean no weight).
        Every prior is finite and broadcasts to its parameter's shape (checked here, not at the first fit).
    """

    FORMAT = FORMAT
    VERSION = VERSION
    READS = (1, 2)
    LETTERS = "stmc"

    def __init__(
        self,
        n_states: int,
        n_features: int,
        covariance_type: CovarianceType = "diag",
        topology: Topology = "left-right",
        *,
        max_jump: int = 1,
        strict: bool = False,
        min_covar: float = 1e-3,
        n_iter: int = 20,
        tol: float = 1e-2,
        verbose: bool = False,
        params: str | None = None,
        init_params: str | None = None,
        startprob_prior: Any = 1.0,
        transmat_prior: Any = 1.0,
        means_prior: Any = 0.0,
        means_weight: Any = 0.0,
        covars_prior: Any = 0.0,
        covars_weight: Any = 1.0,
        algorithm: str = "viterbi",
        dtype: torch.dtype = torch.float64,
        device: torch.device | str | None = None,
        seed: int = 0,
    ) -> None:
        cov.check_type(covariance_type)
        super().__init__(n_states, n_features, topology, max_jump=max_jump, strict=strict, min_covar=min_covar,
                         n_iter=n_iter, tol=tol, verbose=verbose, params=params, init_params=init_params,
                         startprob_prior=startprob_prior, transmat_prior=transmat_prior, algorithm=algorithm,
                         dtype=dtype, device=device, seed=seed)
        K, D = self.n_states, self.n_features
        check_prior("means_prior", means_prior, (K, D))
        check_prior("means_weight", means_weight, (K,), 0.0)
        # variances' scales >= 0 (matrices: only finite; the floor keeps them positive definite); covars_weight any
        # finite number: hmmlearn uses max(covars_weight - 1, 0) (full, tied: - D), so values below 1 mean none
        check_prior("covars_prior", covars_prior, cov.prior_shape(covariance_type, K, D),
                    None if cov.is_full(covariance_type) else 0.0)
        check_prior("covars_weight", covars_weight, (K,))
        self._settings_(covariance_type=covariance_type, means_prior=means_prior, means_weight=means_weight,
                        covars_prior=covars_prior, covars_weight=covars_weight)
        fk = dict(dtype=dtype, device=device)
        # log variances (spherical, diag) or a Cholesky factor with log diagonal (full, tied): unit variances, or
        # the floor when it is above 1 (so that an unfitted model still satisfies its own floor, e.g. on load)
        log_var = math.log(max(1.0, self.min_covar))
        if cov.is_full(covariance_type):
            raw = torch.zeros(cov.raw_shape(covariance_type, K, D), **fk)
            torch.diagonal(raw, dim1=-2, dim2=-1).fill_(0.5 * log_var)
        else:
            raw = torch.full(cov.raw_shape(covariance_type, K, D), log_var, **fk)
        self._new_tensors_(parameters={"means": torch.zeros(K, D, **fk), "cov_raw": raw})

    # ------------------------------------------------------------------ the family's batched hooks
    def stack_family(self) -> tuple:
        return ("GaussianHMM", self.covariance_type, self.n_features)

    @classmethod
    def stack(cls, models: Sequence["GaussianHMM"], *, differentiable: bool = False, n_states: int | None = None
              ) -> StackedParams:
        return stack_parameters(models, differentiable=differentiable, n_states=n_states)

    @classmethod
    def initialise(cls, models: Sequence["GaussianHMM"], X: Tensor, lengths: Tensor, owner: Tensor, w: Tensor,
                   center: Tensor, K: int) -> StackedParams:
        return initialise_gaussian(models, X, lengths, owner, w, center, K)

    @classmethod
    def stack_priors(cls, models: Sequence["GaussianHMM"], K: int, dtype: torch.dtype, device: Any):
        return stack_priors(models, K, dtype, device)

    # ------------------------------------------------------------------ emissions
    def _canonical(self) -> tuple[Tensor, Tensor | None]:
        covars, tril = cov.canonical(self.cov_raw[None], self.covariance_type, self.n_states, self.n_features)
        return covars[0], None if tril is None else tril[0]

    def variances(self) -> Tensor:
        """Variances ``[K, D]`` (spherical and diag models)."""
        if cov.is_full(self.covariance_type):
            raise AttributeError("variances() is for spherical/diag models; use covariance_matrices()")
        return self._canonical()[0]

    def scale_tril(self) -> Tensor:
        """Cholesky factors ``[K, D, D]`` of the state covariances."""
        covars, tril = self._canonical()
        return tril if tril is not None else torch.diag_embed(torch.sqrt(covars))

    def covariance_matrices(self) -> Tensor:
        """Full covariance matrices ``[K, D, D]`` for every covariance type."""
        covars, tril = self._canonical()
        return covars if tril is not None else torch.diag_embed(covars)

    def log_emission(self, X: Tensor) -> Tensor:
        """``log b_k(x_t)`` for a padded batch ``X [..., T, D]`` -> ``[..., T, K]`` (model dtype)."""
        covars, tril = self._canonical()
        return log_emission_diag(X, self.means, covars) if tril is None else log_emission_full(X, self.means, tril)

    def emission_log_density(self, X: Tensor) -> Tensor:
        covars, tril = self._canonical()
        means = self.means.to(X.dtype)
        if tril is None:
            return log_emission_diag(X, means, covars.to(X.dtype))
        return log_emission_full(X, means, tril.to(X.dtype))

    @torch.no_grad()
    def apply_covariance_floor_(self) -> None:
        """Clamp the covariance parameters in place so that every variance (spherical/diag) or every diagonal
        entry of the Cholesky factor squared (full/tied) is at least ``min_covar``: the floor EM keeps,
        restored after a gradient step (e.g. discriminative fine-tuning)."""
        cov.apply_floor_(self.cov_raw, self.covariance_type, self.min_covar)

    def _n_emission_parameters(self, letters: str) -> int:
        K, D = self.n_states, self.n_features
        return (K * D if "m" in letters else 0) + (cov.n_parameters(self.covariance_type, K, D) if "c" in letters else 0)

    @classmethod
    def _raw_emission_stack(cls, params: StackedParams) -> dict[str, tuple[str, Tensor, int]]:
        ct = params.covariance_type
        tril = params.cholesky() if cov.is_full(ct) else None
        return {"m": ("means", params.means, 1),
                "c": ("cov_raw", cov.raw_from_canonical(params.covars, tril, ct), 0 if ct == "tied" else 1)}

    def generalized_trajectory(self, T: int | None = None, *, interpolate: bool = False) -> Tensor:
        """Deterministic generalised trajectory ``[T, D]`` for regeneration (see
        :func:`cimodel.hmm.trajectory.generalized_trajectory`)."""
        return generalized_trajectory(self.log_transmat(), self.log_startprob(), self.means, T, interpolate=interpolate)

    # ------------------------------------------------------------------ hmmlearn-style views
    @property
    def means_(self) -> np.ndarray:
        return self.means.detach().cpu().numpy().copy()

    @means_.setter
    def means_(self, value: np.ndarray | Tensor) -> None:
        m = self._as_param_tensor(value, (self.n_states, self.n_features), "means_")
        with torch.no_grad():
            self.means.copy_(m)
        self._set.add("m")

    @property
    def covars_(self) -> np.ndarray:
        """hmmlearn's setter shapes: ``[K]`` (spherical), ``[K, D]`` (diag), ``[K, D, D]`` (full), ``[D, D]``
        (tied). (hmmlearn's getter returns full matrices; :meth:`covariance_matrices` does.) The setter refuses
        variances below ``min_covar`` (``ValueError``), as the loader does."""
        with torch.no_grad():
            return cov.as_numpy_view(self._canonical()[0], self.covariance_type)

    @covars_.setter
    def covars_(self, value: np.ndarray | Tensor) -> None:
        c = self._as_param_tensor(value, None, "covars_")
        full = cov.is_full(self.covariance_type)
        if full:
            c = self._matrices_to_factor(value, c)
        canon = cov.from_view(c, self.covariance_type, self.n_states, self.n_features)
        self._check_floor(c, full)
        with torch.no_grad():
            self.cov_raw.copy_(cov.raw_from_canonical(canon, None, self.covariance_type))
        self._set.add("c")

    # ------------------------------------------------------------------ interop, files
    @classmethod
    def from_hmmlearn(cls, hm: Any, **kwargs: Any) -> "GaussianHMM":
        """Build from a fitted ``hmmlearn.hmm.GaussianHMM`` (see :func:`~cimodel.hmm.interop.from_hmmlearn`)."""
        return interop.from_hmmlearn(cls, hm, **kwargs)

    def to_hmmlearn(self) -> Any:
        """An ``hmmlearn.hmm.GaussianHMM`` with the same parameters and priors (needs hmmlearn installed)."""
        return interop.to_hmmlearn(self)

    def config(self) -> dict[str, Any]:
        return dict(super().config(), covariance_type=self.covariance_type, means_prior=_plain(self.means_prior),
                    means_weight=_plain(self.means_weight), covars_prior=_plain(self.covars_prior),
                    covars_weight=_plain(self.covars_weight))

    def to_dict(self) -> dict[str, Any]:
        """The model as tensors and primitives (format ``cimodel.GaussianHMM``, version 2): config, dtype,
        parameters, ``n_sequences_``, the monitor's history and the sufficient statistics if any."""
        d = self._record()
        with torch.no_grad():
            d["means"] = self.means.detach().cpu().clone()
            tril = self._canonical()[1]
            d["covars"] = torch.as_tensor(self.covars_) if tril is None or self.dtype == torch.float64 else \
                cov.view(cov.float64_products(tril), self.covariance_type).cpu().clone()
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "GaussianHMM":
        """Rebuild a model from :meth:`to_dict`, trusting nothing in it.

        Every config value, tensor shape and number is checked (:func:`~cimodel.hmm.records.check_gaussian_record`)
        before anything is allocated, so a tampered record cannot make the model allocate more than the record's
        own tensors.

        Raises:
            CheckpointError: another format or version, or a malformed record (naming the problem).
        """
        cls._check_format(d)
        cfg, dtype = check_gaussian_record(d, FORMAT)
        return cls._rebuild(cfg, dtype, d, ("means", "covars"))

    def extra_repr(self) -> str:
        return (f"n_states={self.n_states}, n_features={self.n_features}, covariance_type={self.covariance_type!r}, "
                f"topology={self.topology!r}, n_sequences={self.n_sequences_:g}")
