"""``HMMBank``: many Gaussian HMMs stacked so that N sequences are scored against M models in one call.

This is the hot path of recognition (eqs. 2-3, 16) and of the pseudo-distance matrix (eq. 18): each frame's
emissions of all (sequence, model) pairs come from one matrix product and each forward step is one batched
``[M, K, K] @ [M, K, N]`` product, so there is no Python loop over models or sequences
(:func:`cimodel.hmm.scaled.forward_loglik_shared_gaussian`, scaled, with its exact fallback).
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import Tensor, nn

from .gaussian import GaussianHMM
from .params import StackedParams, check_compatible, stack_parameters
from .sampling import default_generator, sample_stacked
from .scaled import forward_loglik_shared_gaussian
from .sequences import pad_sequences, validate_sequences

__all__ = ["HMMBank"]


class HMMBank(nn.Module):
    """A stack of compatible :class:`GaussianHMM` (same ``n_states``, ``n_features``, covariance type).

    ``bank.log_likelihood(sequences)`` -> ``[N, M]``; ``bank.sample(n, T, generator)`` -> ``[M, n, T, D]``.
    Scoring is differentiable with respect to every model's parameters.
    """

    def __init__(self, models: Sequence[GaussianHMM]) -> None:
        super().__init__()
        models = list(models)
        check_compatible(models)
        self.models = nn.ModuleList(models)

    def __len__(self) -> int:
        return len(self.models)

    def __getitem__(self, i: int) -> GaussianHMM:
        return self.models[i]

    @property
    def n_states(self) -> int:
        return self.models[0].n_states

    @property
    def n_features(self) -> int:
        return self.models[0].n_features

    def stacked(self, *, differentiable: bool = False) -> StackedParams:
        """All models' parameters in the engine's one stacked form (:func:`~cimodel.hmm.stack_parameters`)."""
        return stack_parameters(list(self.models), differentiable=differentiable)

    def log_likelihood(self, sequences: Sequence[Tensor] | Tensor) -> Tensor:
        """``log P(x_n | lambda_m)`` for every sequence and model (eq. 2's scores) -> ``[N, M]`` in one pass.

        Raises:
            ValueError: bad sequences (see :func:`~cimodel.hmm.validate_sequences`).
        """
        m0 = self.models[0]
        min_len = max(m.min_length for m in self.models)
        seqs = validate_sequences(sequences, m0.n_features, dtype=m0.dtype, device=m0.device, min_length=min_len)
        X, lengths = pad_sequences(seqs)
        p = self.stacked(differentiable=True)
        # emissions fused into the time loop: variances (diag) or Cholesky factors (full)
        ll = forward_loglik_shared_gaussian(p.log_startprob, p.log_transmat, X, lengths, p.means,
                                            p.emission_covars(), p.log_endprob, p.band)
        return ll.T

    forward = log_likelihood

    @torch.no_grad()
    def sample(self, n: int, T: int, generator: torch.Generator | None = None) -> Tensor:
        """``n`` sequences of ``T`` frames from every model -> ``[M, n, T, D]`` (reproducible with ``generator``)."""
        X, _ = sample_stacked(self.stacked(), n, T, generator or default_generator(0))
        return X
