"""``BaseHMM``: what every HMM of the engine shares — the Markov chain, scoring, decoding, sampling, fitting.

The emission model (Gaussian, Gaussian mixture) is a subclass's (:mod:`.gaussian`, :mod:`.gmm`). The surface
follows hmmlearn (``fit``, ``score``, ``score_samples``, ``predict``, ``predict_proba``, ``decode``,
``sample``, ``aic``, ``bic``, ``get_stationary_distribution``; ``params``/``init_params``; MAP priors; a
``ConvergenceMonitor``) while parameters live in unconstrained ``nn.Parameter`` tensors, so
``log_likelihood`` can be minimised by gradient descent too. The work is done elsewhere: the stacked
parameter form (:mod:`.params`), exact recursions (:mod:`.inference`), fast recursions (:mod:`.scaled`),
batched Baum-Welch (:mod:`.em`), checked atomic files (:mod:`.serialization`).
"""

from __future__ import annotations

import copy
import functools
import math
import os
from collections import OrderedDict
from collections.abc import Sequence
from typing import Any, BinaryIO, ClassVar

import numpy as np
import torch
from torch import Tensor, nn

from .checks import check_bool, check_generator, check_int, check_positive, check_prior, check_seed, check_tol
from .em import WORK_DTYPE, absorb, check_finite, check_magnitude, e_step, fit_models, frame_centers, m_step
from .inference import check_normalised
from .monitor import ConvergenceMonitor, log
from .mstep import Update
from .params import bakis_masks, check_compatible, masked_log_softmax, min_length, version_key
from .sampling import default_generator, sample_stacked
from .scaled import forward_pairs, posteriors_pairs, viterbi_pairs
from .sequences import as_sequence_list, pad_sequences, sequence_weights, split_lengths, validate_sequences
from .records import DTYPES, below_floor
from .serialization import CheckpointError, atomic_save, load_checked
from .statistics import SufficientStatistics

__all__ = ["BaseHMM"]

_NAMES = {"s": "startprob_", "t": "transmat_", "m": "means_", "c": "covars_", "w": "weights_"}


class BaseHMM(nn.Module):
    """An HMM with ``n_states`` states over ``n_features``-dimensional frames; the emission model is the
    subclass's.

    Args:
        n_states: number of hidden states ``K``.
        n_features: frame dimension ``D``.
        topology: ``"left-right"`` (Bakis: start in state 0, jumps of ``0..max_jump`` states) or
            ``"ergodic"``. Structural zeros of a left-right model stay exactly zero through fitting.
        max_jump: largest forward jump of a left-right model.
        strict: a left-right model must end in its last state (sequences need ``ceil((K - 1) / max_jump) + 1``
            frames).
        min_covar: covariance floor applied at initialisation and at every M-step.
        n_iter, tol: Baum-Welch defaults (hmmlearn's rule: stop when the total log-likelihood gains less than
            ``tol``).
        verbose: report every EM iteration on ``sys.stderr`` (hmmlearn's format).
        params, init_params: letters of the parameters EM re-estimates and ``fit`` initialises (hmmlearn's).
        startprob_prior, transmat_prior: Dirichlet concentrations of pi and of each row of A (1: none), finite,
            >= 0 and broadcasting to ``[K]`` / ``[K, K]``.
        algorithm: the default of :meth:`decode`, ``"viterbi"`` or ``"map"``.
        dtype, device: of all parameters; inputs are converted to them (float32 models compute in float64).
        seed: seeds k-means initialisation (ergodic; modulo ``2**32``) and default sampling: an int in
            ``[-2**63, 2**63 - 1]`` (what a file stores).

    Raises:
        ValueError: an argument of the wrong type or out of range, naming it.
    """

    LETTERS: ClassVar[str] = "stmc"
    FORMAT: ClassVar[str] = ""
    VERSION: ClassVar[int] = 2
    READS: ClassVar[tuple[int, ...]] = (2,)

    def __init__(self, n_states: int, n_features: int, topology: str = "left-right", *, max_jump: int = 1,
                 strict: bool = False, min_covar: float = 1e-3, n_iter: int = 20, tol: float = 1e-2,
                 verbose: bool = False, params: str | None = None, init_params: str | None = None,
                 startprob_prior: Any = 1.0, transmat_prior: Any = 1.0, algorithm: str = "viterbi",
                 dtype: torch.dtype = torch.float64, device: torch.device | str | None = None, seed: int = 0) -> None:
        super().__init__()
        _check_settings(n_states=n_states, n_features=n_features, max_jump=max_jump, min_covar=min_covar,
                        n_iter=n_iter, tol=tol, dtype=dtype, seed=seed, strict=strict)
        check_prior("startprob_prior", startprob_prior, (n_states,), 0.0)
        check_prior("transmat_prior", transmat_prior, (n_states, n_states), 0.0)
        if strict and topology != "left-right":
            raise ValueError("strict=True (end in the last state) needs topology='left-right'")
        if algorithm not in ("viterbi", "map"):
            raise ValueError(f"algorithm must be 'viterbi' or 'map', got {algorithm!r}")
        self._settings_(
            n_states=int(n_states), n_features=int(n_features), topology=topology, max_jump=int(max_jump),
            strict=bool(strict), min_covar=float(min_covar), n_iter=int(n_iter), tol=float(tol), verbose=bool(verbose),
            params=self._check_letters(self.LETTERS if params is None else params, "params"),
            init_params=self._check_letters(self.LETTERS if init_params is None else init_params, "init_params"),
            startprob_prior=startprob_prior, transmat_prior=transmat_prior, algorithm=algorithm, seed=int(seed))
        start_mask, trans_mask, trans_logits = _initial_chain(self.n_states, topology, self.max_jump, dtype)
        # copies: a model's buffers and parameters are its own (load_state_dict writes into them)
        own = Tensor.clone if device is None else functools.partial(Tensor.to, device=device, copy=True)
        self._new_tensors_(buffers={"start_mask": own(start_mask), "trans_mask": own(trans_mask)},
                           parameters={"start_logits": torch.zeros(self.n_states, dtype=dtype, device=device),
                                       "trans_logits": own(trans_logits)})
        # _set: the letters set by the user, a fit or a file (hmmlearn's "attribute is set")
        self._settings_(n_sequences_=0.0, monitor_=ConvergenceMonitor(self.tol, self.n_iter, self.verbose),
                        converged_=False, _stats=None, _set=set())

    def __setattr__(self, name: str, value: Any) -> None:
        """``nn.Module.__setattr__`` without its type checks for plain values (settings, fitted attributes) under
        names that are no parameter, buffer or submodule: a model sets some thirty of them when it is built."""
        if type(value) in _PLAIN_TYPES and name not in self.__dict__.get("_parameters", _NO_NAMES) \
                and name not in self.__dict__.get("_buffers", _NO_NAMES) \
                and name not in self.__dict__.get("_modules", _NO_NAMES):
            object.__setattr__(self, name, value)
        else:
            super().__setattr__(name, value)

    def _settings_(self, **values: Any) -> None:
        """Set plain attributes (no tensors or modules) of a model being built, in one step."""
        params, buffers = self._parameters, self._buffers
        for name, v in values.items():
            if (type(v) not in _PLAIN_TYPES and isinstance(v, (Tensor, nn.Module))) or name in params or name in buffers:
                raise TypeError(f"{name!r} is not a plain setting")
        self.__dict__.update(values)

    def _new_tensors_(self, *, parameters: dict[str, Tensor] | None = None, buffers: dict[str, Tensor] | None = None
                      ) -> None:
        """Register the parameters and (persistent) buffers of a model being built: what ``register_parameter`` and
        ``register_buffer`` do, without their lookup of each new name through ``__getattr__`` (which fails by
        raising, some microseconds each)."""
        for store, items, make in ((self._parameters, parameters, nn.Parameter), (self._buffers, buffers, None)):
            for name, t in (items or {}).items():
                if name in self.__dict__ or name in self._parameters or name in self._buffers or name in self._modules:
                    raise KeyError(f"attribute {name!r} already exists")
                store[name] = make(t) if make is not None else t

    def _check_letters(self, letters: str, name: str) -> str:
        if letters is self.LETTERS:
            return letters
        bad = sorted(set(str(letters)) - set(self.LETTERS))
        if bad:
            raise ValueError(f"{name} may contain only the letters {self.LETTERS!r}, got {letters!r}")
        return str(letters)

    # ------------------------------------------------------------------ hooks of the emission model
    def stack_family(self) -> tuple:
        """What must agree for models to be stacked in one batch."""
        raise NotImplementedError

    def emission_log_density(self, X: Tensor) -> Tensor:
        """``log b_k(x_t)`` of a padded float64 batch ``[N, T, D]`` -> ``[N, T, K]`` (differentiable)."""
        raise NotImplementedError

    def n_free_parameters(self, letters: str | None = None) -> int:
        """Free scalars of the parameters named by ``letters`` (default: all), as hmmlearn counts them, but
        with the structural zeros of a left-right chain left out."""
        letters = self.LETTERS if letters is None else letters
        n = 0
        if "s" in letters:
            n += int(self.start_mask.sum()) - 1
        if "t" in letters:
            n += int((self.trans_mask.sum(-1) - 1).sum())
        return n + self._n_emission_parameters(letters)

    def _n_emission_parameters(self, letters: str) -> int:
        raise NotImplementedError

    def load_stacked_(self, params: Any, index: int = 0, *, letters: str | None = None,
                      raw: dict[str, tuple[str, Tensor, int]] | None = None) -> "BaseHMM":
        """Set the parameters named by ``letters`` (default: all) in place to those of model ``index`` of a
        stack (padded states dropped); the others are not touched. ``raw``: the stack's :meth:`raw_stack`, when
        many models load from one stack (computed once for all of them; its tensors may be given as sequences of
        the models' rows)."""
        letters = self.LETTERS if letters is None else letters
        K = self.n_states
        with torch.no_grad():
            raw = type(self).raw_stack(params) if raw is None else raw
            for ch in letters:
                if ch in raw:
                    name, t, state_axes = raw[ch]
                    v = t[index]
                    for ax in range(state_axes):
                        if v.shape[ax] != K:
                            v = v.narrow(ax, 0, K)
                    self._parameters[name].copy_(v)
        return self

    @classmethod
    def raw_stack(cls, params: Any) -> dict[str, tuple[str, Tensor, int]]:
        """The unconstrained parameters of every model of a stack, by letter: ``letter -> (parameter name,
        [M, ...] tensor, number of leading state axes)`` (log-probabilities clamped at ``-1e4``)."""
        return {"s": ("start_logits", params.log_startprob.clamp_min(-1e4), 1),
                "t": ("trans_logits", params.log_transmat.clamp_min(-1e4), 2), **cls._raw_emission_stack(params)}

    @classmethod
    def _raw_emission_stack(cls, params: Any) -> dict[str, tuple[str, Tensor, int]]:
        raise NotImplementedError

    # ------------------------------------------------------------------ the chain
    @property
    def dtype(self) -> torch.dtype:
        return self.start_logits.dtype

    @property
    def device(self) -> torch.device:
        return self.start_logits.device

    @property
    def min_length(self) -> int:
        """Shortest sequence the model can explain (> 1 only for ``strict`` left-right models)."""
        return min_length(self.n_states, self.max_jump, self.strict)

    @property
    def band(self) -> int | None:
        """Maximum forward jump of a left-right model (selects the exact banded recursions), else None."""
        return self.max_jump if self.topology == "left-right" else None

    def log_startprob(self) -> Tensor:
        return masked_log_softmax(self.start_logits, self.start_mask)

    def log_transmat(self) -> Tensor:
        return masked_log_softmax(self.trans_logits, self.trans_mask)

    def log_endprob(self) -> Tensor | None:
        if not self.strict:
            return None
        end = torch.full((self.n_states,), float("-inf"), dtype=self.dtype, device=self.device)
        end[-1] = 0.0
        return end

    def stacked(self) -> Any:
        """This model's parameters (detached) as a stack of one: :func:`~cimodel.hmm.stack_parameters`.

        Cached until a parameter changes (in place or replaced): scoring a model many times stacks it once.
        """
        return self._stacked_forms()[1]

    def stacked_work(self) -> Any:
        """:meth:`stacked` in the engine's working precision (float64), cached with it."""
        forms = self._stacked_forms()
        if forms[2] is None:
            forms[2] = forms[1].to(WORK_DTYPE)
        return forms[2]

    def _stacked_forms(self) -> list:
        key = version_key([self])
        cached = getattr(self, "_stacked_cache", None)
        if key is None or cached is None or cached[0] != key:
            cached = [key, type(self).stack([self]), None]
            self._stacked_cache = cached
        return cached

    @property
    def startprob_(self) -> np.ndarray:
        return self.log_startprob().detach().exp().cpu().numpy()

    @startprob_.setter
    def startprob_(self, value: np.ndarray | Tensor) -> None:
        p = self._as_param_tensor(value, (self.n_states,), "startprob_")
        _check_stochastic(p[None], "startprob_")
        if bool((p[~self.start_mask] > 0).any()):
            raise ValueError("startprob_ puts mass on states a left-right model cannot start in")
        with torch.no_grad():
            self.start_logits.copy_(torch.log(p).clamp_min(-1e4))
        self._set.add("s")

    @property
    def transmat_(self) -> np.ndarray:
        return self.log_transmat().detach().exp().cpu().numpy()

    @transmat_.setter
    def transmat_(self, value: np.ndarray | Tensor) -> None:
        A = self._as_param_tensor(value, (self.n_states, self.n_states), "transmat_")
        _check_stochastic(A, "transmat_")
        if bool((A[~self.trans_mask] > 0).any()):
            raise ValueError("transmat_ has mass on transitions outside the left-right band (structural zeros)")
        with torch.no_grad():
            self.trans_logits.copy_(torch.log(A).clamp_min(-1e4))
        self._set.add("t")

    def _as_param_tensor(self, value: np.ndarray | Tensor, shape: tuple[int, ...] | None, name: str) -> Tensor:
        t = torch.as_tensor(np.array(value)) if not isinstance(value, Tensor) else value.detach().clone()
        t = t.to(dtype=self.dtype, device=self.device)
        if shape is not None and tuple(t.shape) != shape:
            raise ValueError(f"{name} must have shape {shape}, got {tuple(t.shape)}")
        if not torch.isfinite(t).all():
            raise ValueError(f"{name} contains NaN or Inf")
        return t

    def _matrices_to_factor(self, value: Any, c: Tensor) -> Tensor:
        """The covariance matrices a ``covars_`` setter factors: ``c`` (``value`` in the model's dtype), or
        ``value`` itself in float64 when a lower-precision model is given float64 matrices (its files hold them:
        :func:`~cimodel.hmm.covariance.float64_products`)."""
        if self.dtype == torch.float64 or getattr(value, "dtype", None) not in (torch.float64, np.float64):
            return c
        v = value.detach() if isinstance(value, Tensor) else np.asarray(value)
        return torch.as_tensor(v, dtype=torch.float64, device=self.device).clone()

    def _check_floor(self, covars: Tensor, full: bool) -> None:
        """Refuse covariances (a ``covars_`` view) below ``min_covar``: the loader's rule
        (:func:`~cimodel.hmm.records.below_floor`)."""
        problem = below_floor(covars, full, self.min_covar)
        if problem is not None:
            raise ValueError(f"covars_: {problem}")

    def get_stationary_distribution(self) -> np.ndarray:
        """The stationary distribution of the chain: the left eigenvector of A for eigenvalue 1 (hmmlearn)."""
        evals, evecs = np.linalg.eig(self.transmat_.astype(np.float64).T)
        vec = np.real_if_close(evecs[:, np.argmax(evals.real)])
        return np.real(vec / vec.sum())

    # ------------------------------------------------------------------ scoring and decoding
    def validate(self, sequences: Sequence[Tensor] | Tensor, name: str = "sequence {i}", *,
                 check_finite: bool = True) -> list[Tensor]:
        """Sequences converted to the model's dtype/device (see :func:`~cimodel.hmm.validate_sequences`; ``name``
        is how messages name a sequence; ``check_finite=False`` skips the NaN/Inf scan for callers that did it).

        Raises:
            ValueError: naming the problem (empty, wrong feature dimension, complex, NaN/Inf, too short).
            TypeError: None or non-numeric input.
        """
        return validate_sequences(sequences, self.n_features, dtype=self.dtype, device=self.device,
                                  min_length=self.min_length, name=name, check_finite=check_finite)

    def _terms(self, sequences: Any) -> tuple[Tensor, Tensor, Tensor, Tensor, Tensor | None, Tensor]:
        """log pi, log A, log b [N, T, K], lengths, the end constraint (float64) and the owner index.

        With autograd the emissions are the exact difference form, differentiable in the parameters; without,
        the stacked parameters' one-product expanded form (centred, as the E-step's)."""
        X, lengths = pad_sequences([s.to(WORK_DTYPE) for s in self.validate(sequences)])
        owner = torch.zeros(X.shape[0], dtype=torch.long, device=X.device)
        if torch.is_grad_enabled() and any(p.requires_grad for p in self.parameters()):
            end = self.log_endprob()
            return (self.log_startprob().to(WORK_DTYPE), self.log_transmat().to(WORK_DTYPE),
                    self.emission_log_density(X), lengths, None if end is None else end.to(WORK_DTYPE), owner)
        p = self.stacked().to(WORK_DTYPE)
        return (p.log_startprob[0], p.log_transmat[0], p.log_emission(X, owner), lengths,
                None if p.log_endprob is None else p.log_endprob[0], owner)

    def log_likelihood(self, sequences: Sequence[Tensor] | Tensor) -> Tensor:
        """``log P(x_n | lambda)`` of each sequence (the likelihood of eqs. 1 and 16) -> ``[N]``.

        Exact: the compiled scaled forward pass (with its underflow bound and exact fallback) without autograd
        (Gaussian emissions: computed in the same call), the log-space forward (differentiable in the parameters)
        with it; computed in float64, returned in the model's dtype.
        """
        if not (torch.is_grad_enabled() and any(p.requires_grad for p in self.parameters())):
            # the kernel checks the frames: a NaN/Inf sends the call to the path below, whose validation names it
            X, lengths = pad_sequences([s if s.dtype == WORK_DTYPE else s.to(WORK_DTYPE)
                                        for s in self.validate(sequences, check_finite=False)])
            ll = self.stacked_work().score_fused(X, lengths)
            if ll is not None:
                dtype = self.dtype
                return ll if dtype == WORK_DTYPE else ll.to(dtype)
        ls, lt, lb, lengths, le, owner = self._terms(sequences)
        return forward_pairs(ls[None], lt[None], lb, lengths, owner, None if le is None else le[None],
                             self.band).to(self.dtype)

    def forward(self, sequences: Sequence[Tensor] | Tensor) -> Tensor:  # nn.Module entry point
        return self.log_likelihood(sequences)

    def score(self, x: Any, lengths: Sequence[int] | None = None) -> float:
        """Total log-likelihood of one ``[T, D]`` sequence, a list of them, or hmmlearn's ``(X, lengths)``."""
        with torch.no_grad():
            ll = self.log_likelihood(as_sequence_list(split_lengths(x, lengths)))
        return float(ll) if ll.numel() == 1 else float(ll.sum(dtype=torch.float64))  # one sequence: no reduction

    @torch.no_grad()
    def score_samples(self, x: Any, lengths: Sequence[int] | None = None) -> tuple[float, Tensor]:
        """hmmlearn's ``score_samples``: the total log-likelihood and the state posteriors ``[sum T, K]``."""
        ls, lt, lb, L, le, owner = self._terms(as_sequence_list(split_lengths(x, lengths)))
        gamma, _, ll = posteriors_pairs(ls[None], lt[None], lb, L, owner, None if le is None else le[None], self.band)
        valid = torch.arange(lb.shape[1], device=lb.device) < L.unsqueeze(-1)
        check_normalised(gamma, valid, ll)  # a sequence of probability ~0 has no posteriors: say so, not NaN
        return float(ll.sum()), gamma[valid].to(self.dtype)

    def predict_proba(self, x: Any, lengths: Sequence[int] | None = None) -> Tensor:
        """State posteriors ``[sum T, K]`` (forward-backward)."""
        return self.score_samples(x, lengths)[1]

    @torch.no_grad()
    def decode(self, x: Any, lengths: Sequence[int] | None = None, algorithm: str | None = None
               ) -> tuple[Tensor, float]:
        """Most likely states ``[sum T]`` and their log-probability.

        ``algorithm="viterbi"`` (default: the model's ``algorithm``): the best path and its joint log-probability;
        ``"map"``: the most probable state of each frame and the sum of their log posteriors (hmmlearn returns
        the sum of the posteriors themselves). Unlike hmmlearn the path comes first, as in earlier versions.

        Raises:
            ValueError: bad sequences, or one no state path can explain (log-probability ``-inf``, e.g. frames
                far outside every state's reach; ``"map"``: its posteriors cannot be resolved).
        """
        algorithm = algorithm or self.algorithm
        if algorithm == "map":
            _, gamma = self.score_samples(x, lengths)
            best = gamma.max(-1)
            return best.indices, float(torch.log(best.values.double()).sum())
        if algorithm != "viterbi":
            raise ValueError(f"algorithm must be 'viterbi' or 'map', got {algorithm!r}")
        ls, lt, lb, L, le, owner = self._terms(as_sequence_list(split_lengths(x, lengths)))
        path, score = viterbi_pairs(ls[None], lt[None], lb, L, owner, None if le is None else le[None], self.band)
        if not bool((score > float("-inf")).all()):  # NaN too: no path to return
            bad = (~(score > float("-inf"))).nonzero().flatten()[:5].tolist()
            raise ValueError(f"no state path can explain sequence(s) {bad}: log-probability -inf (frames far outside "
                             f"every state's reach{', or no path to the last state' if self.strict else ''})")
        valid = torch.arange(lb.shape[1], device=lb.device) < L.unsqueeze(-1)
        return path[valid], float(score.sum())

    def predict(self, x: Any, lengths: Sequence[int] | None = None) -> Tensor:
        """Viterbi state path ``[sum T]``."""
        return self.decode(x, lengths, algorithm="viterbi")[0]

    def aic(self, x: Any, lengths: Sequence[int] | None = None) -> float:
        """Akaike information criterion ``-2 log L + 2 p`` (``p``: free parameters of ``params``; hmmlearn)."""
        return -2.0 * self.score(x, lengths) + 2.0 * self.n_free_parameters(self.params)

    def bic(self, x: Any, lengths: Sequence[int] | None = None) -> float:
        """Bayesian information criterion ``-2 log L + p log n`` (``n``: frames; hmmlearn)."""
        seqs = self.validate(as_sequence_list(split_lengths(x, lengths)))
        n = sum(s.shape[0] for s in seqs)
        return -2.0 * self.score(seqs) + self.n_free_parameters(self.params) * math.log(n)

    # ------------------------------------------------------------------ generation
    @torch.no_grad()
    def sample(self, n: int, generator: torch.Generator | None = None, *, currstate: int | None = None
               ) -> tuple[Tensor, Tensor]:
        """``n`` frames: ``(X [n, D], states [n])``, reproducible with ``generator``; ``currstate`` fixes the
        first frame's state (hmmlearn: continue a sampled path). A ``strict`` model's path ends in its last state
        (drawn given that end; :func:`~cimodel.hmm.sampling.sample_stacked`).

        Raises:
            ValueError: ``n`` not an int >= 1, a ``currstate`` that is not one state, a strict model that cannot
                end in its last state in ``n`` frames, or more frames than this machine's memory holds.
            TypeError: ``generator`` not a CPU ``torch.Generator``.
        """
        check_int("n", n, 1)
        check_generator(generator)
        X, states = sample_stacked(self.stacked(), 1, n, generator or default_generator(self.seed), currstate=currstate)
        return X[0, 0], states[0, 0]

    # ------------------------------------------------------------------ fitting
    def fit(self, sequences: Any, weights: Sequence[float] | Tensor | None = None, n_iter: int | None = None,
            tol: float | None = None, *, lengths: Sequence[int] | None = None, init: bool = True) -> "BaseHMM":
        """MAP / maximum-likelihood parameters by Baum-Welch (eq. 9), hmmlearn's loop with its warnings.

        Args:
            sequences: the training sequences (one ``[T, D]``, a list, or hmmlearn's concatenated ``X`` with
                ``lengths``).
            weights: per-sequence weights (a sequence of weight 2 counts as two copies).
            n_iter, tol: override the model's; ``n_iter=0`` only initialises.
            init: initialise the ``init_params`` letters (and parameters never set) first; ``False`` starts
                every parameter from its current value.

        Returns:
            ``self``; ``monitor_`` holds the log-likelihood of every iteration (before its M-step).

        Raises:
            ValueError: bad sequences or weights, ``n_iter`` not an int >= 0, a NaN ``tol`` (the constructor's
                checks), data beyond the covariances' reach; the model is then unchanged.
        """
        fit_models([self], [as_sequence_list(split_lengths(sequences, lengths))], None if weights is None else [weights],
                   n_iter=n_iter, tol=tol, init=init, warn=True)
        return self

    def initialize(self, sequences: Any, weights: Sequence[float] | Tensor | None = None, *,
                   init_params: str | None = None, lengths: Sequence[int] | None = None) -> "BaseHMM":
        """Initialise only some parameters from data, without EM (``init_params`` letters; default the model's);
        the others stay exactly as they are."""
        letters = self._check_letters(self.init_params if init_params is None else init_params, "init_params")
        old, self._init_override = getattr(self, "_init_override", None), letters
        try:
            fit_models([self], [as_sequence_list(split_lengths(sequences, lengths))], None if weights is None else [weights],
                       n_iter=0, warn=False)
        finally:
            self._init_override = old
        return self

    def letters_to_initialise(self, *, warn: bool = False, who: str = "") -> str:
        """hmmlearn's ``_needs_init``: the ``init_params`` letters (warning when that overwrites a parameter that
        was set) and every parameter never set; an explicit :meth:`initialize` request exactly its letters."""
        override = getattr(self, "_init_override", None)
        if override is not None:
            return override
        out = ""
        for ch in self.LETTERS:
            if ch in self.init_params:
                if warn and ch in self._set:
                    log.warning("%sEven though the %r attribute is set, it will be overwritten during initialization "
                                "because 'init_params' contains %r", who, _NAMES[ch], ch)
                out += ch
            elif ch not in self._set:
                out += ch
        return out

    def mark_fitted_(self, letters: str) -> None:
        """Record that the parameters named by ``letters`` now hold fitted values."""
        self._set |= set(letters)

    def fitted_(self, stats: SufficientStatistics, n_sequences: float, monitor: ConvergenceMonitor, letters: str
                ) -> None:
        """Record the outcome of a fit: its statistics, their weight, the monitor (``converged_``: the gain fell
        below ``tol``) and the letters that now hold fitted values (:meth:`mark_fitted_`)."""
        self._settings_(_stats=stats, n_sequences_=n_sequences, monitor_=monitor, converged_=monitor.reached_tol)
        self.mark_fitted_(letters)

    def _padded(self, sequences: Any, weights: Sequence[float] | Tensor | None) -> tuple[Tensor, Tensor, Tensor]:
        seqs = self.validate(sequences)
        X, lengths = pad_sequences([s.to(WORK_DTYPE) for s in seqs])
        return X, lengths, sequence_weights(weights, len(seqs), WORK_DTYPE, self.device)

    def _priors_update(self) -> tuple[Any, Update]:
        return type(self).stack_priors([self], self.n_states, WORK_DTYPE, self.device), \
            Update.from_letters([self.params], self.device)

    @torch.no_grad()
    def summarize(self, sequences: Any, weights: Sequence[float] | Tensor | None = None) -> SufficientStatistics:
        """Expected sufficient statistics of ``sequences`` under the current parameters (E-step).

        Moments are taken about the centre of the model's own statistics if it has them, else about the
        sequences' mean frame. Computed in float64, returned in the model's dtype.
        """
        X, lengths, w = self._padded(sequences, weights)
        owner = torch.zeros(X.shape[0], dtype=torch.long, device=self.device)
        if self._stats is not None and self._stats.center is not None:
            center = self._stats.center.to(WORK_DTYPE)
        else:
            center = frame_centers(X, lengths, owner, w, 1)
        check_magnitude(X, lengths, owner, center, self.dtype, self.min_covar)
        return e_step(self.stacked().to(WORK_DTYPE), X, lengths, owner, w, 1, center).to(self.dtype)

    @torch.no_grad()
    def from_summaries(self, stats: SufficientStatistics) -> "BaseHMM":
        """Re-estimate the ``params`` letters from sufficient statistics (M-step, eq. 9) and keep them.

        Raises:
            ValueError: the statistics give non-finite parameters (the model is left unchanged).
        """
        priors, update = self._priors_update()
        new = m_step(stats.to(WORK_DTYPE), self.stacked().to(WORK_DTYPE), self.start_mask[None], self.trans_mask[None],
                     self.min_covar, priors, update)
        check_finite(new, stats)
        self.load_stacked_(new, letters=self.params)
        self._stats = stats
        self.n_sequences_ = float(stats.weight.sum())
        return self

    @property
    def statistics_(self) -> SufficientStatistics | None:
        """Sufficient statistics behind the current parameters (``None`` before fitting)."""
        return self._stats

    @statistics_.setter
    def statistics_(self, stats: SufficientStatistics | None) -> None:
        self._stats = stats

    @torch.no_grad()
    def absorb(self, sequences: Any, weight: float = 1.0, n_iter: int = 1) -> "BaseHMM":
        """Absorb new sequence(s) with ``weight`` each against the model's own weight ``n_sequences_``.

        The paper's over-weighting re-estimation (Sec. IV-B): the statistics of the sequences already encoded
        (kept from the last fit/absorb, not the sequences themselves) are pooled with the new sequences'
        expected counts and the ``params`` letters re-estimated (:func:`cimodel.hmm.em.absorb`).

        Raises:
            ValueError: no statistics, a weight that is not a positive finite number, ``n_iter`` not an int >= 1,
                bad sequences, or data out of the covariances' reach; the model is then unchanged.
        """
        if self._stats is None:
            raise ValueError("this model has no sufficient statistics to absorb into: fit it first")
        weight = check_positive("weight", weight)
        n_iter = check_int("n_iter", n_iter, 1)
        X, lengths, _ = self._padded(sequences, None)
        w = torch.full((X.shape[0],), weight, dtype=WORK_DTYPE, device=self.device)
        priors, update = self._priors_update()
        params, total = absorb(self.stacked().to(WORK_DTYPE), self._stats, X, lengths, w, self.start_mask[None],
                               self.trans_mask[None], self.min_covar, priors, update, n_iter)
        self.load_stacked_(params, letters=self.params)
        self._stats = total.to(self.dtype)
        self.n_sequences_ = float(total.weight.sum())
        return self

    @classmethod
    @torch.no_grad()
    def merged(cls, a: "BaseHMM", b: "BaseHMM") -> "BaseHMM":
        """A model re-estimated from the pooled statistics of two fitted models (prototype merge)."""
        if a._stats is None or b._stats is None:
            raise ValueError("both models must have sufficient statistics (fit them first)")
        check_compatible([a, b])
        out = a.clone()
        out.from_summaries(a._stats + b._stats)
        return out

    # ------------------------------------------------------------------ copies and files
    def clone(self) -> "BaseHMM":
        """An independent deep copy (the stacked-parameter cache is not copied: the copy rebuilds it)."""
        cache, self._stacked_cache = getattr(self, "_stacked_cache", None), None
        try:
            # the tensors copied directly, seeded into deepcopy's memo (aliases stay aliases): a generic deepcopy
            # of an nn.Module is 2-3x slower, and the learner's transactional steps clone every model they update
            memo: dict[int, Any] = {}
            for t in self._parameters.values():
                if t is not None:
                    p = memo[id(t)] = nn.Parameter(t.detach().clone(), requires_grad=t.requires_grad)
                    if t.grad is not None:
                        p.grad = t.grad.detach().clone()
            for t in self._buffers.values():
                if t is not None:
                    memo[id(t)] = t.detach().clone()
            stats = self.__dict__.get("_stats")
            if stats is not None:
                for t in vars(stats).values():
                    if isinstance(t, Tensor) and id(t) not in memo:
                        memo[id(t)] = t.detach().clone()
            out = object.__new__(type(self))  # what deepcopy does for an nn.Module, without its generic dispatch
            memo[id(self)] = out
            out.__dict__.update({k: v if type(v) in _IMMUTABLE else OrderedDict() if type(v) is OrderedDict and not v
                                 else copy.deepcopy(v, memo) for k, v in self.__dict__.items()})
            return out
        finally:
            self._stacked_cache = cache

    def config(self) -> dict[str, Any]:
        """Constructor arguments (primitives and lists) that rebuild this model's structure."""
        return dict(n_states=self.n_states, n_features=self.n_features, topology=self.topology,
                    max_jump=self.max_jump, strict=self.strict, min_covar=self.min_covar, n_iter=self.n_iter,
                    tol=self.tol, seed=self.seed, verbose=self.verbose, params=self.params,
                    init_params=self.init_params, algorithm=self.algorithm,
                    startprob_prior=_plain(self.startprob_prior), transmat_prior=_plain(self.transmat_prior))

    def _record(self) -> dict[str, Any]:
        """The chain's part of :meth:`to_dict`."""
        with torch.no_grad():
            d: dict[str, Any] = {
                "format": self.FORMAT, "version": self.VERSION, "config": self.config(),
                "dtype": str(self.dtype).replace("torch.", ""),
                "startprob": self.log_startprob().exp().detach().cpu(),
                "transmat": self.log_transmat().exp().detach().cpu(),
                "n_sequences": float(self.n_sequences_), "monitor": [float(v) for v in self.monitor_],
                "set": "".join(sorted(self._set)),
            }
            if self._stats is not None:
                d["stats"] = {k: v.detach().cpu().clone() for k, v in self._stats.to_dict().items()}  # no views
        return d

    @classmethod
    def _rebuild(cls, cfg: dict[str, Any], dtype: torch.dtype, d: dict[str, Any], emissions: Sequence[str]
                 ) -> "BaseHMM":
        """A model built from a checked record: config, the emission views named (``means`` -> ``means_``...)
        and the chain; any remaining inconsistency becomes a :class:`CheckpointError`."""
        try:
            m = cls(**cfg, dtype=dtype)
            for name in emissions:
                setattr(m, name + "_", d[name])
            m._restore(d, dtype)
        except CheckpointError:
            raise
        except (KeyError, TypeError, ValueError, RuntimeError) as exc:
            raise CheckpointError(f"corrupt {cls.FORMAT} record: {type(exc).__name__}: {exc}") from None
        return m

    def _restore(self, d: dict[str, Any], dtype: torch.dtype) -> None:
        """Fill the chain's part of a freshly built model from a checked record."""
        self.startprob_ = d["startprob"]
        self.transmat_ = d["transmat"]
        self.n_sequences_ = float(d["n_sequences"])
        self.monitor_ = ConvergenceMonitor(self.tol, self.n_iter, self.verbose, d.get("monitor", []))
        if "stats" in d:
            self._stats = SufficientStatistics.from_dict({k: torch.as_tensor(v).to(dtype) for k, v in d["stats"].items()})
        self._set = set(str(d.get("set", self.LETTERS)))

    @classmethod
    def _check_format(cls, d: Any) -> None:
        if not isinstance(d, dict) or d.get("format") != cls.FORMAT:
            found = d.get("format") if isinstance(d, dict) else type(d).__name__
            raise CheckpointError(f"not a {cls.FORMAT} record (format={found!r})")
        if d.get("version") not in cls.READS:
            raise CheckpointError(f"unsupported {cls.FORMAT} version {d.get('version')!r} (this cimodel reads {cls.READS})")

    def save(self, path: str | os.PathLike | BinaryIO) -> None:
        """Write :meth:`to_dict` atomically (:func:`~cimodel.hmm.serialization.atomic_save`): a save that fails
        half-way leaves an existing file at ``path`` as it was."""
        atomic_save(self.to_dict(), path)

    @classmethod
    def load(cls, path: str | os.PathLike | BinaryIO, map_location: str | torch.device = "cpu") -> "BaseHMM":
        """Read a file written by :meth:`save` (``torch.load(weights_only=True)``, format and version checked).

        Raises:
            FileNotFoundError: no such file.
            ValueError: ``map_location`` is no device of this machine.
            CheckpointError: unreadable, truncated, another format or version, or malformed.
        """
        m = cls.from_dict(load_checked(path, format=cls.FORMAT, version=cls.READS, map_location=map_location))
        return m.to(map_location) if map_location not in (None, "cpu") else m

    def to_dict(self) -> dict[str, Any]:
        raise NotImplementedError

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "BaseHMM":
        raise NotImplementedError

    def extra_repr(self) -> str:
        return (f"n_states={self.n_states}, n_features={self.n_features}, topology={self.topology!r}, "
                f"n_sequences={self.n_sequences_:g}")


_IMMUTABLE = frozenset({int, float, bool, str, type(None)})
_PLAIN_TYPES = frozenset({int, float, bool, str, type(None), set, ConvergenceMonitor, SufficientStatistics})
_NO_NAMES: dict = {}


@functools.lru_cache(maxsize=256)
def _initial_chain(n_states: int, topology: str, max_jump: int, dtype: torch.dtype) -> tuple[Tensor, Tensor, Tensor]:
    """The masks of :func:`~cimodel.hmm.params.bakis_masks` and the logits of a uniform transition matrix over the
    allowed entries (computed once per structure; the model copies them)."""
    start_mask, trans_mask = bakis_masks(n_states, topology, max_jump)
    tm = trans_mask.to(dtype)
    return start_mask, trans_mask, torch.log(tm / tm.sum(-1, keepdim=True)).clamp_min(-1e4)


def _plain(v: Any) -> Any:
    """A prior as a float or nested lists (files hold primitives)."""
    if isinstance(v, (int, float)):
        return float(v)
    return np.asarray(v, dtype=np.float64).tolist()


def _check_stochastic(P: Tensor, name: str) -> None:
    if bool((P < 0).any()):
        raise ValueError(f"{name} has negative probabilities")
    sums = P.sum(-1)
    if not torch.allclose(sums, torch.ones_like(sums), atol=1e-6):
        raise ValueError(f"{name} rows must sum to 1, got sums {sums.tolist()}")


def _check_settings(*, n_states: Any, n_features: Any, max_jump: Any, min_covar: Any, n_iter: Any, tol: Any,
                    dtype: Any, seed: Any, strict: Any) -> None:
    """Raise ``ValueError`` naming the first constructor argument of the wrong type or out of range (the checkers
    of :mod:`.checks`, which ``fit``/``absorb``/``sample`` share)."""
    for name, v, low in (("n_states", n_states, 1), ("n_features", n_features, 1), ("max_jump", max_jump, 1),
                         ("n_iter", n_iter, 0)):
        check_int(name, v, low)
    check_positive("min_covar", min_covar)
    check_tol(tol)
    if dtype not in DTYPES.values():
        raise ValueError(f"dtype must be one of {sorted(DTYPES)} (torch.float32 / torch.float64), got {dtype!r}")
    check_seed(seed)
    check_bool("strict", strict)
