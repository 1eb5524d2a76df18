"""Conversion to and from hmmlearn's ``GaussianHMM`` (the peer the engine is tested against)."""

from __future__ import annotations

from typing import Any

import numpy as np

__all__ = ["from_hmmlearn", "to_hmmlearn"]


def from_hmmlearn(cls: type, hm: Any, **kwargs: Any) -> Any:
    """A ``cls`` (a :class:`~cimodel.hmm.GaussianHMM`) with the parameters of a fitted hmmlearn model.

    The topology is read from the parameters unless given: no start mass after state 0 and no backward
    transition make a left-right model with the largest forward jump as ``max_jump``.

    Raises:
        ValueError: a covariance type the engine does not support, or variances below ``min_covar`` (hmmlearn's
            M-step does not keep its floor: pass a smaller ``min_covar``).
    """
    cov_type = hm.covariance_type
    if cov_type not in ("spherical", "diag", "full", "tied"):
        raise ValueError(f"covariance_type {cov_type!r} of the hmmlearn model is not supported")
    start = np.asarray(hm.startprob_)
    trans = np.asarray(hm.transmat_)
    K, D = np.asarray(hm.means_).shape
    if "topology" not in kwargs:
        offsets = [j - i for i in range(K) for j in range(K) if trans[i, j] > 0]
        is_lr = start[1:].sum() == 0 and min(offsets) >= 0
        kwargs["topology"] = "left-right" if is_lr else "ergodic"
        if is_lr:
            kwargs.setdefault("max_jump", max(1, max(offsets)))
    kwargs.setdefault("min_covar", float(getattr(hm, "min_covar", 1e-3)))
    for name in ("n_iter", "tol", "params", "init_params", "algorithm", "verbose"):
        if hasattr(hm, name):
            kwargs.setdefault(name, getattr(hm, name))
    for name in _PRIORS:
        if hasattr(hm, name) and name not in kwargs:
            kwargs[name] = np.asarray(getattr(hm, name), dtype=np.float64).tolist()
    m = cls(K, D, covariance_type=cov_type, **kwargs)
    m.startprob_ = start
    m.transmat_ = trans
    m.means_ = np.asarray(hm.means_)
    m.covars_ = np.asarray(hm._covars_)  # hmmlearn's type-specific shapes (its getter returns full matrices)
    return m


_PRIORS = ("startprob_prior", "transmat_prior", "means_prior", "means_weight", "covars_prior", "covars_weight")


def to_hmmlearn(model: Any) -> Any:
    """An ``hmmlearn.hmm.GaussianHMM`` with ``model``'s parameters, ``params`` and priors (``init_params=""``, so
    ``fit`` starts there)."""
    from hmmlearn import hmm as hl  # optional peer (dev extra): imported only when asked for

    out = hl.GaussianHMM(
        n_components=model.n_states, covariance_type=model.covariance_type, min_covar=model.min_covar,
        init_params="", params=model.params, n_iter=model.n_iter, tol=model.tol,
        **{name: np.asarray(getattr(model, name), dtype=np.float64) if not np.isscalar(getattr(model, name))
           else float(getattr(model, name)) for name in _PRIORS},
    )
    out.n_features = model.n_features
    out.startprob_ = model.startprob_.astype(np.float64)
    out.transmat_ = model.transmat_.astype(np.float64)
    out.means_ = model.means_.astype(np.float64)
    out.covars_ = model.covars_.astype(np.float64)
    return out
