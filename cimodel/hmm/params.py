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
from dataclasses import dataclass, fields, replace
from typing import Any

import torch
from torch import Tensor

from . import covariance as cov
from . import kernels
from .emissions import expanded_gaussian, log_emission_batched, log_emission_cross, quadratic_features
from .mstep import Priors, Update, gaussian_m_step, keep
from .statistics import SufficientStatistics

__all__ = ["StackedChain", "StackedParams", "stack_parameters", "check_compatible", "common_band", "bakis_masks",
           "masked_log_softmax", "scale_tril_from_raw", "raw_from_scale_tril", "min_length", "stack_priors",
           "scatter", "pad_states", "version_key", "module_tensor", "stack_states", "end_constraint",
           "concat_stacked"]


# Sequences from which the bank's kernel runs eight (AVX-512) or four sequences per vector (gauss_score_lanes) rather
# than one pair at a time (gauss_score): the crossovers measured over T = 100 and 2,000, K = 2-10, 10 models with
# eight lanes, and T = 100-2,000, K = 3-10, 10-50 models with four (one thread)
LANES_MIN = 5 if kernels.lanes_width() == 8 else 2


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


def scatter(values: Tensor, owner: Tensor, n_models: int) -> Tensor:
    """Per-sequence ``values [B, ...]`` summed into their models -> ``[M, ...]``."""
    if n_models == 1:
        return values.sum(0, keepdim=True)
    out = torch.zeros((n_models, *values.shape[1:]), dtype=values.dtype, device=values.device)
    return out.index_add_(0, owner, values)


class StackedChain:
    """What every stacked form has: the chain ``log_startprob [M, K]``, ``log_transmat [M, K, K]``."""

    log_startprob: Tensor
    log_transmat: Tensor
    means: Tensor

    @property
    def startprob(self) -> Tensor:
        return torch.exp(self.log_startprob)

    @property
    def transmat(self) -> Tensor:
        return torch.exp(self.log_transmat)

    @property
    def n_models(self) -> int:
        return self.means.shape[0]

    @property
    def n_states(self) -> int:
        return self.log_startprob.shape[-1]

    def score_fused(self, X: Tensor, lengths: Tensor, seq: Tensor | None = None, model: Tensor | None = None
                    ) -> Tensor | None:
        """Log-likelihoods ``[P]`` of the pairs (``X[seq[p]]``, model ``model[p]``; ``None``: every sequence under
        model 0) in one compiled call, or ``None`` where there is no such call (this emission model, the kernels off, autograd, a non-CPU or
        non-float64 input, a non-finite frame): the caller then runs its PyTorch path."""
        return None

    def score_cross(self, X: Tensor, lengths: Tensor) -> Tensor | None:
        """Every sequence of ``X [N, T, D]`` under every model -> ``[M, N]`` in one compiled call, or ``None``
        (as :meth:`score_fused`)."""
        return None

    def statistics_fused(self, X: Tensor, lengths: Tensor, owner: Tensor, weights: Tensor, n_models: int,
                         center: Tensor | None) -> SufficientStatistics | None:
        """The E-step's sufficient statistics (:func:`cimodel.hmm.em.e_step`) in one compiled call, or ``None``
        (as :meth:`score_fused`)."""
        return None


class CachedCholesky:
    """The Cholesky factors of a stacked form's matrix covariances (``covars``, ``covariance_type``), computed once
    into ``scale_tril``: shared by :class:`StackedParams` and :class:`~cimodel.hmm.gmm.StackedGMM`."""

    covars: Tensor
    covariance_type: str
    scale_tril: Tensor | None

    def cholesky(self) -> Tensor:
        """Cholesky factors of ``covars`` (full and tied only), cached."""
        if not cov.is_full(self.covariance_type):
            raise ValueError(f"cholesky() is for matrix covariances, these are {self.covariance_type!r}")
        if self.scale_tril is None:
            self.scale_tril = torch.linalg.cholesky(self.covars)
        return self.scale_tril


@dataclass
class StackedParams(CachedCholesky, StackedChain):
    """Parameters of ``M`` Gaussian HMMs with ``K`` states over ``D`` features, stacked along dim 0.

    Attributes:
        log_startprob: ``[M, K]`` log pi.
        log_transmat: ``[M, K, K]`` log A (row = from-state).
        means: ``[M, K, D]``.
        covars: canonical covariances: ``[M, K, D]`` variances (spherical, diag) or ``[M, K, D, D]`` matrices
            (full, tied; tied repeats one matrix per state).
        covariance_type: one of :data:`cimodel.hmm.covariance.COVARIANCE_TYPES`.
        log_endprob: ``[M, K]`` allowed final states (``0`` / ``-inf``), ``None`` = any.
        band: the largest forward jump when all models are left-right (exact banded recursions), else ``None``.
        scale_tril: ``[M, K, D, D]`` Cholesky factors of matrix covariances (computed from ``covars`` when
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

    def emission_covars(self) -> Tensor:
        """What the emission densities take: variances (spherical, diag) or Cholesky factors (full, tied)."""
        return self.cholesky() if cov.is_full(self.covariance_type) else self.covars

    def log_emission(self, X: Tensor, owner: Tensor, frames: Any = None, center: Tensor | None = None) -> Tensor:
        """``X [B, T, D]`` scored by the model each sequence belongs to (``owner [B]``) -> ``[B, T, K]``.

        With ``frames`` (:class:`cimodel.hmm.em.Frames`, frames centred on ``center``) the features of the
        expanded form are computed once per fit and the means are centred on the same ``center``.
        """
        if frames is None or center is None:
            return log_emission_batched(X, self.means[owner], self.emission_covars()[owner])
        D = X.shape[-1]
        c = center[owner].unsqueeze(1)
        quad, lin, mu_l_mu, log_det, pairs = expanded_gaussian(self.means[owner] - c, self.emission_covars()[owner])
        feats = frames.cached(("features", pairs is None), lambda: torch.cat(
            [quadratic_features(frames.Xc, pairs), frames.Xc], dim=-1))
        const = mu_l_mu + log_det + D * math.log(2 * math.pi)
        w = torch.cat([quad, -2.0 * lin], dim=-1).transpose(-1, -2)
        return torch.baddbmm(const.unsqueeze(-2), feats, w).mul_(-0.5)

    def cross_log_emission(self, X: Tensor) -> Tensor:
        """Every sequence of ``X [N, T, D]`` under every model -> ``[M, N, T, K]``."""
        return log_emission_cross(X, self.means, self.emission_covars())

    def _fusable(self, X: Tensor) -> bool:
        grad = torch.is_grad_enabled() and (X.requires_grad or self.means.requires_grad or self.covars.requires_grad
                                            or self.log_transmat.requires_grad)
        return (not grad and X.dtype == torch.float64 and self.means.dtype == torch.float64
                and kernels.usable(X, self.means))

    def score_fused(self, X: Tensor, lengths: Tensor, seq: Tensor | None = None, model: Tensor | None = None
                    ) -> Tensor | None:
        """Emissions (difference form) and the exact scaled forward pass in one compiled call
        (:func:`cimodel.hmm.kernels.gauss_score`)."""
        if not self._fusable(X):
            return None
        return kernels.gauss_score(X, lengths, seq, model, self.log_startprob, self.log_transmat, self.log_endprob,
                                   self.means, self.emission_covars())

    def score_cross(self, X: Tensor, lengths: Tensor) -> Tensor | None:
        """Eight or four sequences per vector (:func:`cimodel.hmm.kernels.gauss_score_lanes`) from
        :data:`LANES_MIN` sequences on, one pair at a time (:meth:`score_fused`) below."""
        if not self._fusable(X):
            return None
        N, D = X.shape[0], X.shape[-1]
        M, K = self.log_startprob.shape
        if N >= LANES_MIN and K <= kernels.LANES_MAX_K and D <= 16:
            return kernels.gauss_score_lanes(X, lengths, self.log_startprob, self.log_transmat, self.log_endprob,
                                             self.means, self.emission_covars())
        ll = self.score_fused(X, lengths, torch.arange(N, device=X.device).repeat(M),
                              torch.arange(M, device=X.device).repeat_interleave(N))
        return None if ll is None else ll.reshape(M, N)

    def statistics_fused(self, X: Tensor, lengths: Tensor, owner: Tensor, weights: Tensor, n_models: int,
                         center: Tensor | None) -> SufficientStatistics | None:
        """Emissions, posteriors and moments in one compiled call (:func:`cimodel.hmm.kernels.gauss_estep`)."""
        if not self._fusable(X) or weights.dtype != torch.float64:
            return None
        s = kernels.gauss_estep(X, lengths, owner, weights, self.log_startprob, self.log_transmat, self.log_endprob,
                                self.means, self.emission_covars(), center)
        return SufficientStatistics(s["start"], s["trans"], s["post"], s["obs"], s["obs2"], s["weight"], s["loglik"],
                                    center)

    def emission_stats(self, wg: Tensor, X: Tensor, frames: Any, owner: Tensor, n_models: int, log_b: Tensor
                       ) -> dict[str, Tensor]:
        """Emission moments of the weighted posteriors ``wg [B, T, K]`` of the (centred) ``frames``: one product
        with the frames' first and second moments, built once per fit."""
        Xc = frames.Xc
        B, T, D = Xc.shape
        full = cov.is_full(self.covariance_type)
        feats = frames.cached(("moments", full), lambda: torch.cat(
            [Xc, (Xc.unsqueeze(-1) * Xc.unsqueeze(-2)).reshape(B, T, D * D) if full else Xc * Xc], -1))
        moments = scatter(torch.bmm(wg.transpose(1, 2), feats), owner, n_models)
        obs2 = moments[..., D:]
        return {"obs": moments[..., :D].contiguous(),
                "obs2": obs2.reshape(*obs2.shape[:-1], D, D) if full else obs2.contiguous()}

    def emission_m_step(self, stats: SufficientStatistics, min_covar: float, priors: Priors, update: Update
                        ) -> "StackedParams":
        """These parameters with means and covariances re-estimated (:func:`cimodel.hmm.mstep.gaussian_m_step`)."""
        means, covars = gaussian_m_step(stats, self.means, self.covars, self.covariance_type, min_covar, priors,
                                        update)
        return replace(self, means=means, covars=covars, scale_tril=None)

    def sample_emissions(self, states: Tensor, generator: torch.Generator) -> Tensor:
        """Frames ``[M, n, T, D]`` drawn along state paths ``states [M, n, T]`` (normal draws from ``generator``
        on the CPU)."""
        M, n, T = states.shape
        D = self.means.shape[-1]
        z = torch.randn(M, n, T, D, generator=generator, dtype=torch.float64).to(self.means)
        mi = torch.arange(M, device=states.device)[:, None, None]
        mu = self.means[mi, states]  # [M, n, T, D]
        if not cov.is_full(self.covariance_type):
            return mu + torch.sqrt(self.covars[mi, states]) * z
        return mu + (self.cholesky()[mi, states] @ z.unsqueeze(-1)).squeeze(-1)

    def to(self, dtype: torch.dtype) -> "StackedParams":
        """The same parameters in ``dtype``."""
        def cast(t: Tensor | None) -> Tensor | None:
            return None if t is None else t.to(dtype)

        return replace(self, log_startprob=cast(self.log_startprob), log_transmat=cast(self.log_transmat),
                       means=cast(self.means), covars=cast(self.covars), log_endprob=cast(self.log_endprob),
                       scale_tril=cast(self.scale_tril))

    def take(self, other: "StackedParams", letters: Update) -> "StackedParams":
        """These parameters with those of ``other`` where ``letters`` says so (per model and letter)."""
        ms = lambda mask, a, b: keep(mask, b, a)  # noqa: E731
        covars = ms(letters.c, self.covars, other.covars)
        return replace(self, log_startprob=ms(letters.s, self.log_startprob, other.log_startprob),
                       log_transmat=ms(letters.t, self.log_transmat, other.log_transmat),
                       means=ms(letters.m, self.means, other.means), covars=covars,
                       scale_tril=None if covars is not self.covars else self.scale_tril)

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


def check_compatible(models: Sequence[Any], *, same_states: bool = True) -> None:
    """Models that can be stacked: the same kind of HMM with the same ``n_features``, covariance type,
    mixture size, dtype and device, and (unless ``same_states=False``) the same ``n_states``.

    Raises:
        ValueError: no models, or a mismatch (naming the model).
        TypeError: something that is not an HMM of this engine.
    """
    if len(models) == 0:
        raise ValueError("no models given")
    m0 = models[0]
    sig0 = None
    for i, m in enumerate(models):
        start = _start_logits(m)
        if not hasattr(m, "stack_family") or not isinstance(start, Tensor):
            raise TypeError(f"model {i} is a {type(m).__name__}, not a GaussianHMM")
        # one tuple per model (the module's tables, not its attribute lookup); the messages name the mismatch
        sig = (m.stack_family(), m.n_states if same_states else None, m.n_features, start.dtype, start.device)
        if sig0 is None:
            sig0 = sig
        if sig == sig0:
            continue
        if m.stack_family() != m0.stack_family():
            raise ValueError(f"model {i} is a {m.stack_family()}, model 0 a {m0.stack_family()}: they cannot be stacked")
        if same_states and m.n_states != m0.n_states or m.n_features != m0.n_features:
            raise ValueError(
                f"model {i} has (n_states, n_features, covariance_type) = "
                f"{(m.n_states, m.n_features, m.covariance_type)}, model 0 has "
                f"{(m0.n_states, m0.n_features, m0.covariance_type)}"
            )
        raise ValueError(f"model {i} has dtype/device {m.dtype}/{m.device}, model 0 {m0.dtype}/{m0.device}")


def _start_logits(m: Any) -> Any:
    """``m.start_logits`` (:func:`module_tensor` for a module), ``None`` if it has none."""
    if not all(isinstance(getattr(m, t, None), dict) for t in ("_parameters", "_buffers")):
        return getattr(m, "start_logits", None)
    try:
        return module_tensor(m, "start_logits")
    except KeyError:
        return None


def common_band(models: Sequence[Any]) -> int | None:
    """One band for a batch of models (or of stacked forms: anything with a ``band``): the largest jump if all are
    left-right (exact for all), else None."""
    bands = [m.band for m in models]
    return None if any(b is None for b in bands) else max(bands)


def pad_states(t: Tensor, K: int, dims: tuple[int, ...], value: float) -> Tensor:
    """``t`` padded with ``value`` along each state axis in ``dims`` up to ``K`` states."""
    for d in dims:
        d = d % t.dim()
        missing = K - t.shape[d]
        if missing > 0:
            shape = list(t.shape)
            shape[d] = missing
            t = torch.cat([t, t.new_full(shape, value)], d)
    return t


def module_tensor(m: Any, name: str) -> Tensor:
    """The parameter or buffer ``name`` of model ``m`` (read from the module's tables: ``getattr`` on a module
    costs a failed attribute lookup first)."""
    t = m._parameters.get(name)
    return t if t is not None else m._buffers[name]


def stack_states(models: Sequence[Any], name: str, K: int, dims: tuple[int, ...], value: float) -> Tensor:
    """The tensor ``name`` of every model, padded with ``value`` to ``K`` states along ``dims``, stacked."""
    ts = [module_tensor(m, name) for m in models]
    if all(m.n_states == K for m in models):
        return torch.stack(ts)
    return torch.stack([pad_states(t, K, dims, value) for t in ts])


def end_constraint(models: Sequence[Any], K: int, dtype: torch.dtype, device: Any) -> Tensor | None:
    """``log_endprob [M, K]`` of a stack: 0 on the last state of strict models (and on every state of the others),
    ``-inf`` elsewhere; ``None`` when no model is strict."""
    if not any(m.strict for m in models):
        return None
    ninf = float("-inf")
    rows = [[ninf] * (m.n_states - 1) + [0.0] + [ninf] * (K - m.n_states) if m.strict else [0.0] * K
            for m in models]  # one tensor call: a stack is often one model, rebuilt whenever it changes
    return torch.tensor(rows, dtype=dtype, device=device)


def stack_parameters(models: Sequence[Any], *, differentiable: bool = False, n_states: int | None = None
                     ) -> StackedParams:
    """The parameters of compatible Gaussian HMMs as one :class:`StackedParams` (the one parameter form).

    The raw tensors are stacked first and transformed once (softmax over the allowed entries, exponentiated
    log variances, Cholesky factors from their raw form).

    Args:
        models: compatible :class:`~cimodel.hmm.GaussianHMM` (see :func:`check_compatible`).
        differentiable: keep the autograd graph to the models' parameters (bank scoring); by default the
            result is detached.
        n_states: pad every model to this many states (models of different sizes in one batch, e.g. a BIC
            search); the padded states can neither be entered nor left.
    """
    models = list(models)
    check_compatible(models, same_states=n_states is None)
    m0 = models[0]
    K = n_states or m0.n_states
    D, ct = m0.n_features, m0.covariance_type
    with torch.set_grad_enabled(differentiable and torch.is_grad_enabled()):
        log_start = masked_log_softmax(stack_states(models, "start_logits", K, (0,), 0.0),
                                       stack_states(models, "start_mask", K, (0,), False))
        log_trans = masked_log_softmax(stack_states(models, "trans_logits", K, (0, 1), 0.0),
                                       stack_states(models, "trans_mask", K, (0, 1), False))
        log_trans = torch.where(torch.isnan(log_trans), torch.full_like(log_trans, float("-inf")), log_trans)
        means = stack_states(models, "means", K, (0,), 0.0)
        raw = stack_states(models, "cov_raw", K, (0,) if ct != "tied" else (), 0.0)
        if not differentiable:
            log_start, log_trans, means, raw = (t.detach() for t in (log_start, log_trans, means, raw))
        covars, tril = cov.canonical(raw, ct, K, D)
        log_end = end_constraint(models, K, m0.dtype, m0.device)
    return StackedParams(log_start, log_trans, means, covars, ct, log_end, common_band(models), tril)


def concat_stacked(forms: Sequence[Any]) -> Any:
    """Stacked forms (:class:`StackedParams`, or a mixture's) of models one after another, as one form: the same
    numbers as stacking all the models at once (the transforms act per model), so a bank whose models are mostly
    unchanged re-stacks only those that changed. All forms have the same kind and ``K`` states."""
    forms = list(forms)
    if len(forms) == 1:
        return forms[0]
    f0 = forms[0]
    out: dict[str, Any] = {}
    for f in fields(f0):
        vals = [getattr(x, f.name) for x in forms]
        if f.name == "band":
            out[f.name] = common_band(forms)
        elif f.name == "log_endprob":  # as end_constraint: 0 on every state of the models that are not strict
            out[f.name] = None if all(v is None for v in vals) else torch.cat(
                [torch.zeros_like(x.log_startprob) if v is None else v for x, v in zip(forms, vals)])
        elif isinstance(vals[0], Tensor) or vals[0] is None:
            out[f.name] = None if any(v is None for v in vals) else torch.cat(vals)
        else:
            out[f.name] = vals[0]
    return type(f0)(**out)


def _broadcast(value: Any, shape: tuple[int, ...], dtype: torch.dtype, device: Any, name: str) -> Tensor:
    t = torch.as_tensor(value, dtype=dtype, device=device)
    try:
        return t.broadcast_to(shape)
    except RuntimeError:
        raise ValueError(f"{name} of shape {tuple(t.shape)} does not broadcast to {shape}") from None


def stack_priors(models: Sequence[Any], K: int, dtype: torch.dtype, device: Any) -> Priors:
    """The models' MAP priors (hmmlearn's attributes) broadcast, padded to ``K`` states and stacked.

    Raises:
        ValueError: a prior whose shape does not broadcast to its parameter's.
    """
    names = ("startprob", "transmat", "means", "means_weight", "covars", "covars_weight")
    scalar = _scalar_priors(models, K, dtype, device, names)
    if scalar is not None:
        return scalar
    out: dict[str, list[Tensor]] = {k: [] for k in names}
    for m in models:
        k, D, ct = m.n_states, m.n_features, m.covariance_type
        cshape = cov.prior_shape(ct, k, D)
        parts = {
            "startprob": (_broadcast(m.startprob_prior, (k,), dtype, device, "startprob_prior"), (0,), 1.0),
            "transmat": (_broadcast(m.transmat_prior, (k, k), dtype, device, "transmat_prior"), (0, 1), 1.0),
            "means": (_broadcast(m.means_prior, (k, D), dtype, device, "means_prior"), (0,), 0.0),
            "means_weight": (_broadcast(m.means_weight, (k,), dtype, device, "means_weight"), (0,), 0.0),
            "covars": (_broadcast(m.covars_prior, cshape, dtype, device, "covars_prior"),
                       (0,) if ct != "tied" else (), 0.0),
            "covars_weight": (_broadcast(m.covars_weight, (k,), dtype, device, "covars_weight"), (0,), 1.0),
        }
        for name, (t, dims, fill) in parts.items():
            out[name].append(pad_states(t, K, dims, fill))
    return Priors(**{k: torch.stack(v) for k, v in out.items()})


def _scalar_priors(models: Sequence[Any], K: int, dtype: torch.dtype, device: Any, names: Sequence[str]
                   ) -> Priors | None:
    """:func:`stack_priors` when every prior is a plain number and no model is padded: a few ``full`` tensors
    (broadcast views) instead of a dozen operations per model. ``None`` otherwise."""
    if any(m.n_states != K for m in models):
        return None
    values = [[getattr(m, a) for m in models] for a in ("startprob_prior", "transmat_prior", "means_prior",
                                                          "means_weight", "covars_prior", "covars_weight")]
    if not all(isinstance(v, (int, float)) and not isinstance(v, bool) for a in values for v in a):
        return None
    m0 = models[0]
    M, D, ct = len(models), m0.n_features, m0.covariance_type
    cshape = cov.prior_shape(ct, K, D)
    shapes = [(K,), (K, K), (K, D), (K,), cshape, (K,)]

    def stacked(vals: list[float], shape: tuple[int, ...]) -> Tensor:
        if all(v == vals[0] for v in vals):
            return torch.full((M, *shape), float(vals[0]), dtype=dtype, device=device)
        t = torch.tensor([float(v) for v in vals], dtype=dtype, device=device)
        return t.reshape(M, *([1] * len(shape))).expand(M, *shape)

    return Priors(**{n: stacked(v, sh) for n, v, sh in zip(names, values, shapes)})


def version_key(models: Sequence[Any]) -> tuple | None:
    """Identity and in-place version of every parameter and buffer, with the structure flags stacking reads:
    equal keys mean an equal stacked form. ``None`` (never equal: no caching) for inference-mode tensors,
    which keep no version counter."""
    tensors = [t for m in models for t in ((*m._parameters.values(), *m._buffers.values()) if not m._modules
                                           else (*m.parameters(), *m.buffers()))]
    if any(t.is_inference() for t in tensors):
        return None
    return tuple((id(t), t._version) for t in tensors) + tuple((m.strict, m.band, m.n_states) for m in models)
