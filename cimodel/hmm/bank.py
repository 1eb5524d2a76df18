"""``HMMBank``: many HMMs stacked so that N sequences are scored against M models in one call.

This is the hot path of recognition (eqs. 2-3, 16) and of the pseudo-distance matrix (eq. 18). Gaussian HMMs on
the CPU without autograd: one compiled call computes the emissions and the exact recursions of every pair
(:meth:`~cimodel.hmm.params.StackedParams.score_cross`: eight sequences per vector with AVX-512, four otherwise, for
many pairs, one pair at a time for few). Otherwise (autograd, an accelerator, mixtures, the kernels off) two ways,
the same numbers:

* many (model, sequence) pairs of Gaussian HMMs: the fused scaled recursion
  (:func:`cimodel.hmm.scaled.forward_loglik_shared_gaussian`): each frame's emissions of all pairs come from
  one matrix product and each forward step is one batched ``[M, K, K] @ [M, K, N]`` product;
* few pairs, long sequences, or mixture emissions: the emissions of all pairs in cache-sized pieces, then the
  compiled per-frame recursion over all pairs (:func:`cimodel.hmm.scaled.forward_pairs`); no Python loop over
  frames.

Both are exact (underflow bound and log-space fallback) and bounded in memory (sequences are scored in pieces).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import torch
from torch import Tensor, nn

from . import kernels
from .base import BaseHMM
from .checks import check_generator, check_int
from .params import StackedParams, check_compatible, concat_stacked
from .sampling import default_generator, sample_stacked
from .scaled import forward_loglik_shared_gaussian, forward_pairs
from .sequences import pad_sequences, validate_sequences

__all__ = ["HMMBank"]

# (model, state, sequence) triples per frame from which the fused recursion's batched products amortise
# the per-frame Python work (measured on benchmarks/hmm_bench.py (a) and (d), one thread)
FUSED_MIN_WORK = 1 << 15
# emission values [M, n, T, K] per piece of the pairs path (32 MiB in float64)
PAIRS_PIECE = 1 << 22


class HMMBank(nn.Module):
    """A stack of compatible HMMs (same kind, ``n_states``, ``n_features``, covariance type).

    ``bank.log_likelihood(sequences)`` -> ``[N, M]``; ``bank.sample(n, T, generator)`` -> ``[M, n, T, D]``.
    Scoring is differentiable with respect to every model's parameters.
    """

    def __init__(self, models: Sequence[BaseHMM]) -> None:
        super().__init__()
        models = list(models)
        check_compatible(models)
        self.models = nn.ModuleList(models)
        self._cache: tuple | None = None

    def __len__(self) -> int:
        return len(self.models)

    def __getitem__(self, i: int) -> BaseHMM:
        return self.models[i]

    @property
    def n_states(self) -> int:
        return self.models[0].n_states

    @property
    def n_features(self) -> int:
        return self.models[0].n_features

    def stacked(self, *, differentiable: bool = False) -> Any:
        """All models' parameters in the engine's one stacked form (:func:`~cimodel.hmm.stack_parameters`).

        The detached form is each model's own (cached by the model until one of its parameters changes, and
        kept across banks) put one after another (:func:`~cimodel.hmm.params.concat_stacked`), cached until one
        of them changes: a bank rebuilt after one model changed re-stacks that model only."""
        models = list(self.models)
        if differentiable and torch.is_grad_enabled():
            return type(models[0]).stack(models, differentiable=True)
        forms = [m.stacked() for m in models]
        if self._cache is None or len(self._cache[0]) != len(forms) or any(
                a is not b for a, b in zip(self._cache[0], forms)):
            self._cache = (forms, concat_stacked(forms))
        return self._cache[1]

    def log_likelihood(self, sequences: Sequence[Tensor] | Tensor) -> Tensor:
        """``log P(x_n | lambda_m)`` for every sequence and model (eq. 2's scores) -> ``[N, M]`` in one pass.

        Raises:
            ValueError: bad sequences (see :func:`~cimodel.hmm.validate_sequences`).
        """
        m0 = self.models[0]
        min_len = max(m.min_length for m in self.models)
        grad = torch.is_grad_enabled() and any(t.requires_grad for m in self.models for t in m._parameters.values())
        # without autograd the compiled kernel checks the frames; a NaN/Inf is named by the full validation below
        seqs = validate_sequences(sequences, m0.n_features, dtype=m0.dtype, device=m0.device, min_length=min_len,
                                  check_finite=grad)
        X, lengths = pad_sequences(seqs)
        if not grad:
            ll = self.stacked().to(torch.float64).score_cross(X.to(torch.float64), lengths)
            if ll is not None:  # emissions and recursions of all pairs in one compiled call
                return ll.T.to(m0.dtype)
            validate_sequences(seqs, m0.n_features, min_length=min_len)  # NaN/Inf raise here
        p = self.stacked(differentiable=True)
        N, M, K = X.shape[0], len(self.models), m0.n_states
        fused = isinstance(p, StackedParams) and (
            not kernels.usable(X, p.means, p.covars) or M * N * K * K >= FUSED_MIN_WORK)
        if fused:
            # emissions fused into the time loop: variances (spherical, diag) or Cholesky factors (full, tied)
            return forward_loglik_shared_gaussian(p.log_startprob, p.log_transmat, X, lengths, p.means,
                                                  p.emission_covars(), p.log_endprob, p.band).T
        return self._pairs(p, X.to(torch.float64), lengths).to(m0.dtype)

    def _pairs(self, p: Any, X: Tensor, lengths: Tensor) -> Tensor:
        p = p.to(torch.float64)
        N, T, _ = X.shape
        M, K = p.log_startprob.shape
        n = max(1, min(N, PAIRS_PIECE // max(1, M * T * K)))
        out = []
        for i in range(0, N, n):
            log_b = p.cross_log_emission(X[i:i + n])  # [M, n, T, K]
            m_, n_ = log_b.shape[:2]
            owner = torch.arange(M, device=X.device).repeat_interleave(n_)
            ll = forward_pairs(p.log_startprob, p.log_transmat, log_b.reshape(m_ * n_, T, K),
                               lengths[i:i + n].repeat(M), owner, p.log_endprob, p.band)
            out.append(ll.reshape(M, n_))
        return torch.cat(out, 1).T

    forward = log_likelihood

    @torch.no_grad()
    def sample(self, n: int, T: int, generator: torch.Generator | None = None) -> Tensor:
        """``n`` sequences of ``T`` frames from every model -> ``[M, n, T, D]`` (reproducible with ``generator``).

        Raises:
            ValueError: ``n`` or ``T`` not an int >= 1, a strict model that cannot end in ``T`` frames, or more
                frames than this machine's memory holds.
            TypeError: ``generator`` not a CPU ``torch.Generator``.
        """
        check_int("n", n, 1)
        check_int("T", T, 1)
        check_generator(generator)
        X, _ = sample_stacked(self.stacked(), n, T, generator or default_generator(0))
        return X
