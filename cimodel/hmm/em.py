"""Batched Baum-Welch: the E-step, the fit driver and the over-weighting update, for M models at once.

Parameters of ``M`` models travel as one stacked form (:class:`~cimodel.hmm.params.StackedParams`, or the
mixture form of :mod:`cimodel.hmm.gmm`); the sequences of all models travel in one padded batch with
``owner [B]`` naming the model each sequence trains, so fitting 50 models is one E-step per iteration
(:func:`fit_models`). Statistics are kept (:class:`~cimodel.hmm.statistics.SufficientStatistics`), so a
prototype can absorb one more demonstration against its own weight ``n`` without its past sequences — the
paper's over-weighting re-estimation (Sec. IV-B). The driver follows hmmlearn's fit loop: initialise (the
``init_params`` letters), then E-step, M-step (the ``params`` letters; MAP priors), report to the
:class:`~cimodel.hmm.monitor.ConvergenceMonitor`, stop at ``n_iter`` or when the gain is below ``tol``.
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from dataclasses import fields, replace
from typing import Any

import torch
from torch import Tensor

from . import kernels
from .checks import check_bool, check_int, check_tol
from .init import masks
from .monitor import ConvergenceMonitor, log
from .mstep import Priors, Update, transition_m_step
from .params import check_compatible, scatter
from .scaled import posteriors_pairs
from .sequences import pad_sequences, sequence_weights
from .statistics import SufficientStatistics

__all__ = ["Frames", "e_step", "m_step", "fit_models", "absorb", "frame_centers", "check_magnitude",
           "check_finite", "WORK_DTYPE", "SufficientStatistics"]

WORK_DTYPE = torch.float64  # Baum-Welch runs in float64 for every model dtype; results are cast back


class Frames:
    """What every E-step of one fit reuses: the frames centred on their model's centre and their features (the
    data do not change between iterations). Computed on first use (the compiled E-step needs none of them)."""

    def __init__(self, X: Tensor, owner: Tensor, center: Tensor | None) -> None:
        self._X, self._owner, self._center = X, owner, center
        self._cache: dict[Any, Tensor] = {}

    @property
    def Xc(self) -> Tensor:
        return self.cached("centred", lambda: self._X if self._center is None
                           else self._X - self._center[self._owner].unsqueeze(1))

    def cached(self, key: Any, make: Any) -> Tensor:
        if key not in self._cache:
            self._cache[key] = make()
        return self._cache[key]


def e_step(params: Any, X: Tensor, lengths: Tensor, owner: Tensor, weights: Tensor, n_models: int,
           center: Tensor | None = None, frames: Frames | None = None) -> SufficientStatistics:
    """Expected sufficient statistics of the padded batch ``X [B, T, D]`` (forward-backward).

    Args:
        params: the ``M`` models' stacked parameters.
        X, lengths: the padded batch.
        owner: ``[B]`` the model each sequence belongs to.
        weights: ``[B]`` scale each sequence's counts.
        n_models: ``M``.
        center: ``[M, D]`` the point each model's moments are taken about (``None``: the origin).
        frames: the same batch's :class:`Frames` (features computed once per fit).

    Gaussian emissions on the CPU run as one compiled call (:meth:`~cimodel.hmm.params.StackedChain.statistics_fused`:
    emissions, scaled forward-backward, moments); everything else by the batched PyTorch path below.
    """
    fused = params.statistics_fused(X, lengths, owner, weights, n_models, center)
    if fused is not None:
        return fused
    frames = frames if frames is not None else Frames(X, owner, center)
    log_b = params.log_emission(X, owner, frames, center)
    gamma, xi_sum, ll = posteriors_pairs(params.log_startprob, params.log_transmat, log_b, lengths, owner,
                                         params.log_endprob, params.band)
    w = weights.to(X.dtype)
    wg = gamma * w[:, None, None]
    M = n_models
    em = params.emission_stats(wg, X, frames, owner, M, log_b)
    return SufficientStatistics(scatter(wg[:, 0, :], owner, M), scatter(xi_sum * w[:, None, None], owner, M),
                                scatter(wg.sum(1), owner, M), em["obs"], em["obs2"], scatter(w, owner, M),
                                scatter(w * ll, owner, M), center, em.get("post_mix"))


def m_step(stats: SufficientStatistics, previous: Any, start_mask: Tensor, trans_mask: Tensor, min_covar: float,
           priors: Priors, update: Update) -> Any:
    """MAP re-estimation of every parameter whose letter is in ``update`` (:mod:`cimodel.hmm.mstep`)."""
    log_start, log_trans = transition_m_step(stats, previous.log_startprob, previous.log_transmat, start_mask,
                                             trans_mask, priors, update)
    new = previous.emission_m_step(stats, min_covar, priors, update)
    return replace(new, log_startprob=log_start, log_transmat=log_trans)


def frame_centers(X: Tensor, lengths: Tensor, owner: Tensor, w: Tensor, n_models: int) -> Tensor:
    """Each model's weighted mean frame ``[M, D]`` (the centre its statistics' moments are taken about)."""
    if kernels.usable_float64(X, w):
        return kernels.frame_stats(X, lengths, owner, w, n_models)[0]
    t = torch.arange(X.shape[1], device=X.device)
    valid = (t[None, :] < lengths[:, None]).to(X.dtype) * w[:, None]
    cnt = torch.zeros(n_models, dtype=X.dtype, device=X.device).index_add_(0, owner, valid.sum(1))
    s1 = torch.zeros(n_models, X.shape[-1], dtype=X.dtype, device=X.device).index_add_(
        0, owner, torch.einsum("bt,btd->bd", valid, X))
    return s1 / cnt.clamp_min(torch.finfo(X.dtype).tiny)[:, None]


def check_magnitude(X: Tensor, lengths: Tensor, owner: Tensor, center: Tensor, dtype: torch.dtype,
                    min_covar: float, names: Sequence[str] | None = None) -> None:
    """Refuse data whose spread about its centre would overflow the covariances or the E-step's moments.

    Second moments sum up to ``n`` squared deviations and a Mahalanobis term divides one by the covariance
    floor, so frames of model ``m`` must stay within ``sqrt(max(dtype) min(1, min_covar) / (16 n D))`` of
    its centre (about 1e150 for 30 frames in float64). Nothing is changed before this check.

    Raises:
        ValueError: naming the model, the largest deviation and the limit; suggests rescaling the features.
    """
    M = center.shape[0]
    if kernels.usable_float64(X, center):
        _, worst, n = kernels.frame_stats(X, lengths, owner, torch.ones(X.shape[0], dtype=X.dtype), M, center)
    else:
        t = torch.arange(X.shape[1], device=X.device)
        valid = t[None, :] < lengths[:, None]
        dev = ((X - center[owner].unsqueeze(1)).abs().amax(-1) * valid).amax(-1)  # [B]
        worst = torch.full((M,), float("-inf"), dtype=dev.dtype, device=dev.device).scatter_reduce_(0, owner, dev,
                                                                                                   "amax")
        n = torch.zeros(M, dtype=dev.dtype, device=dev.device).index_add_(0, owner, lengths.to(dev.dtype))
    limit = torch.sqrt(torch.finfo(dtype).max * min(1.0, min_covar) / (16.0 * n * X.shape[-1]))
    bad = ~(worst <= limit)  # NaN (an overflowing centre) is bad too
    if bool(bad.any()):
        i = int(bad.nonzero()[0])
        who = names[i] if names is not None else f"model {i}"
        raise ValueError(
            f"{who}: frames lie up to {float(worst[i]):.3g} from their mean, too far for {str(dtype)[6:]} "
            f"covariances (limit {float(limit[i]):.3g} for {int(n[i])} frames of dimension {X.shape[-1]}, "
            f"min_covar {min_covar:g}); rescale the features")



def _letters(models: Sequence[Any], attr: str) -> list[str]:
    return [str(getattr(m, attr)) for m in models]


def fit_models(
    models: Sequence[Any],
    sequence_groups: Sequence[Sequence[Tensor] | Tensor],
    weights: Sequence[Sequence[float] | Tensor | None] | None = None,
    n_iter: int | None = None,
    tol: float | None = None,
    *,
    init: bool = True,
    warn: bool = False,
) -> list[Any]:
    """Fit ``M`` independent models, each on its own sequences, in one batched Baum-Welch run (eq. 9).

    All sequences of all models share one padded batch; each E-step is a single forward-backward call over
    it. Models may differ in ``n_states`` (the batch is padded to the largest, e.g. to compare sizes by BIC).
    Each model follows hmmlearn's loop: its ``init_params`` letters (and any parameter never set) are
    initialised from its sequences, its ``params`` letters are re-estimated (the others stay exactly as set),
    and it stops after its ``n_iter`` iterations or when its total log-likelihood gained less than its ``tol``
    (it is then frozen while the others continue). ``n_iter=0`` only initialises.

    Args:
        models: compatible models (same kind, ``n_features``, covariance type).
        sequence_groups: the sequences of each model.
        weights: per-sequence weights of each group (``None``: ones).
        n_iter, tol: override every model's ``n_iter`` / ``tol``.
        init: initialise first; ``False`` starts every parameter from its current value.
        warn: log hmmlearn's warnings (parameters overwritten by initialisation, more free parameters than
            data, no convergence within ``n_iter``, a decreasing log-likelihood). Off by default: the learners
            fit thousands of one-sequence exemplars with more parameters than frames; ``GaussianHMM.fit``
            turns it on.

    Returns:
        The models, fitted in place, each with its ``statistics_``, ``n_sequences_``, ``monitor_`` (a
        :class:`~cimodel.hmm.monitor.ConvergenceMonitor`) and ``converged_`` (the gain fell below ``tol``).

    Raises:
        ValueError: mismatched groups or weights, a model given twice, ``n_iter`` not an int >= 0, a NaN
            ``tol``, bad sequences (naming the model), bad weights, data beyond the covariances' reach, or a
            non-finite result; no model is changed then.
        TypeError: weights that are not numbers.
    """
    models = list(models)
    check_compatible(models, same_states=False)
    if len(sequence_groups) != len(models):
        raise ValueError(f"got {len(sequence_groups)} sequence groups for {len(models)} models")
    if weights is not None and not (hasattr(weights, "__len__") and len(weights) == len(models)):
        raise ValueError(f"weights must hold one group per model ({len(models)}), got {weights!r:.80}")
    seen: dict[int, int] = {}
    for k, m in enumerate(models):
        if seen.setdefault(id(m), k) != k:
            raise ValueError(f"models {seen[id(m)]} and {k} are the same model object (each model is fitted once)")
    n_iter = None if n_iter is None else check_int("n_iter", n_iter, 0)
    tol = None if tol is None else check_tol(tol)
    check_bool("init", init)
    m0 = models[0]
    family = type(m0)
    dt, dev = m0.dtype, m0.device
    seqs: list[Tensor] = []
    owners: list[int] = []
    ws: list[Tensor] = []
    for i, (m, group) in enumerate(zip(models, sequence_groups)):
        try:  # NaN/Inf: one check of all frames below
            g = m.validate(group, check_finite=False)
        except ValueError as exc:
            raise ValueError(f"model {i}: {exc}") from None
        seqs.extend(g)
        owners.extend([i] * len(g))
        if weights is not None:
            ws.append(sequence_weights(weights[i], len(g), dt, dev))
    M = len(models)
    K = max(m.n_states for m in models)
    iters = [m.n_iter if n_iter is None else n_iter for m in models]
    tols = [m.tol if tol is None else tol for m in models]
    start_mask, trans_mask = masks(models, K)
    fitted = Update.from_letters(_letters(models, "params"), dev)

    with torch.no_grad():
        # computed in float64 whatever the models' dtype (float32 EM drifts), cast back when stored
        X, lengths = pad_sequences([s if s.dtype == WORK_DTYPE else s.to(WORK_DTYPE) for s in seqs])
        if not bool(torch.isfinite(X.sum())):  # the padding is 0; finite frames whose sum overflows pass below
            for i, (m, group) in enumerate(zip(models, sequence_groups)):
                try:
                    m.validate(group)
                except ValueError as exc:
                    raise ValueError(f"model {i}: {exc}") from None
        owner = torch.tensor(owners, dtype=torch.long, device=dev)
        w = torch.ones(len(seqs), dtype=WORK_DTYPE, device=dev) if weights is None else torch.cat(ws).to(WORK_DTYPE)
        center = frame_centers(X, lengths, owner, w, M)
        check_magnitude(X, lengths, owner, center, dt, m0.min_covar)
        frames = Frames(X, owner, center)
        initialised = [""] * M
        if init:
            initialised = [m.letters_to_initialise(warn=warn, who=_who(models, i)) for i, m in enumerate(models)]
        if init and all(set(ch) >= set(m.LETTERS) for ch, m in zip(initialised, models)):
            params = family.initialise(models, X, lengths, owner, w, center, K)  # fresh models: nothing to keep
        else:
            if M == 1 and m0.n_states == K and hasattr(m0, "stacked_work"):
                params = m0.stacked_work()  # cached while the parameters do not change
            else:
                params = family.stack(models, n_states=K).to(WORK_DTYPE)
            if any(initialised):
                fresh = family.initialise(models, X, lengths, owner, w, center, K)
                params = params.take(fresh, Update.from_letters(initialised, dev))
        if warn:
            _warn_degenerate(models, seqs, owners)
        priors = family.stack_priors(models, K, WORK_DTYPE, dev)
        monitors = [ConvergenceMonitor(tols[i], iters[i], m.verbose) for i, m in enumerate(models)]
        active = [n > 0 for n in iters]
        final_stats: SufficientStatistics | None = None
        for it in range(max(iters)):
            if not any(active):
                break
            stats = e_step(params, X, lengths, owner, w, M, center, frames)
            new = m_step(stats, params, start_mask, trans_mask, m0.min_covar, priors, fitted)
            if all(active):
                params, final_stats = new, stats
            else:
                mask = torch.tensor(active, dtype=torch.bool, device=dev)
                params = new.where(mask, params)
                final_stats = stats if final_stats is None else stats.where(mask, final_stats)
            for i, ll in enumerate(stats.loglik.tolist()):
                if active[i]:
                    active[i] = not monitors[i].report(ll, warn=warn, who=_who(models, i) if warn else "")
        if final_stats is None or max(iters) == 0 or min(iters) == 0:  # models that only initialise
            stats0 = e_step(params, X, lengths, owner, w, M, center, frames)
            zero = torch.tensor([n == 0 for n in iters], dtype=torch.bool, device=dev)
            final_stats = stats0 if final_stats is None else stats0.where(zero, final_stats)
        check_finite(params, final_stats)
        per_model, n_sequences = final_stats.split(), final_stats.weight.tolist()
        raw = {ch: (name, t.unbind(0), axes) for ch, (name, t, axes) in family.raw_stack(params).items()}
        for i, m in enumerate(models):
            h = monitors[i].history
            if warn and len(h) >= 2 and tols[i] > float("-inf") and not monitors[i].reached_tol:
                log.warning("%sEM did not converge in %d iterations (last gain %.4g >= tol %g)", _who(models, i),
                            iters[i], h[-1] - h[-2], tols[i])
            letters = "".join(sorted(set(initialised[i]) | (set(m.params) if iters[i] > 0 else set())))
            m.load_stacked_(params, i, letters=letters, raw=raw)
            m.fitted_(per_model[i].states(m.n_states).to(dt), float(n_sequences[i]), monitors[i], letters)
    return models


def _who(models: Sequence[Any], i: int) -> str:
    return "" if len(models) == 1 else f"model {i}: "


def _warn_degenerate(models: Sequence[Any], seqs: Sequence[Tensor], owners: Sequence[int]) -> None:
    data = [0] * len(models)
    for s, i in zip(seqs, owners):
        data[i] += s.numel()
    for i, m in enumerate(models):
        n = m.n_free_parameters(m.params)
        if data[i] < n:
            log.warning("%sFitting a model with %d free scalar parameters with only %d data points will result in "
                        "a degenerate solution.", _who(models, i), n, data[i])


@functools.lru_cache(maxsize=None)
def _field_names(cls: type) -> tuple[str, ...]:
    return tuple(f.name for f in fields(cls))


def check_finite(params: Any, stats: SufficientStatistics | None = None) -> None:
    """The last guard before parameters are stored: nothing non-finite reaches a model.

    Log-probabilities may be ``-inf`` (structural zeros); everything else must be finite.

    Raises:
        ValueError: naming the first model with a NaN/Inf parameter or statistic.
    """
    parts = []
    for name in _field_names(type(params)):
        v = getattr(params, name)
        if isinstance(v, Tensor):
            parts.append(v.exp() if name.startswith("log_") else v)
    if stats is not None:
        parts += stats._counts()
    # one reduction first: the sum is finite when every entry is (finite entries whose sum overflows are checked
    # one by one below, and pass)
    if bool(torch.isfinite(torch.cat([t.reshape(-1) for t in parts]).sum())):
        return
    for t in parts:
        bad = ~torch.isfinite(t.reshape(t.shape[0], -1)).all(-1)
        if bool(bad.any()):
            i = int(bad.nonzero()[0])
            raise ValueError(f"model {i}: Baum-Welch produced NaN/Inf parameters (the data's scale is out of "
                             f"reach of the covariances); nothing was changed")


def absorb(params: Any, past: SufficientStatistics, X: Tensor, lengths: Tensor, weights: Tensor,
           start_mask: Tensor, trans_mask: Tensor, min_covar: float, priors: Priors, update: Update, n_iter: int = 1
           ) -> tuple[Any, SufficientStatistics]:
    """The over-weighting re-estimation of Sec. IV-B for one model: pool the new sequences' expected counts
    with the statistics ``past`` of the sequences already encoded and re-estimate, ``n_iter`` times.

    Args:
        params: the model (a stack of one), in the dtype of ``X``.
        past: its statistics; their centre is kept.
        X, lengths, weights: the new sequences (padded) and their weights.
        start_mask, trans_mask: ``[1, K]``, ``[1, K, K]`` structural zeros.
        min_covar, priors, update: the floor, the MAP priors and the re-estimated letters.
        n_iter: E-steps of the new sequences under the updated parameters.

    Returns:
        The new parameters and the pooled statistics (checked finite).

    Raises:
        ValueError: new data too far from the model's centre, or a non-finite result.
    """
    center = past.center if past.center is not None else torch.zeros(1, X.shape[-1], dtype=X.dtype, device=X.device)
    owner = torch.zeros(X.shape[0], dtype=torch.long, device=X.device)
    check_magnitude(X, lengths, owner, center.to(X.dtype), past.obs.dtype, min_covar)
    total = past
    center = center.to(X.dtype)
    frames = Frames(X, owner, center)
    for _ in range(max(1, n_iter)):
        new = e_step(params, X, lengths, owner, weights, 1, center, frames)
        total = past.to(X.dtype) + new
        params = m_step(total, params, start_mask, trans_mask, min_covar, priors, update)
    check_finite(params, total)
    return params, total
