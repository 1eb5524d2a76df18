"""``HMMBank``: many Gaussian HMMs stacked so that N sequences are scored against M models in one call.

This is the hot path of recognition (eqs. 2-3, 16) and of the pseudo-distance matrix (eq. 18):
each frame's emissions of all (sequence, model) pairs come from one matrix product and each forward step
is one batched ``[M, K, K] @ [M, K, N]`` product, so there is no Python loop over models or sequences
(:func:`cimodel.hmm.inference.forward_loglik_shared_gaussian`, scaled and exact).
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import Tensor, nn

from . import inference as inf
from .gaussian import (
    GaussianHMM,
    _check_compatible,
    _default_generator,
    common_band,
    masked_log_softmax,
    sample_stacked,
    scale_tril_from_raw,
    stack_parameters,
)

__all__ = ["HMMBank"]


class HMMBank(nn.Module):
    """A stack of compatible :class:`GaussianHMM` (same ``n_states``, ``n_features``, covariance type).

    ``bank.log_likelihood(sequences)`` -> ``[N, M]``; ``bank.sample(n, T, generator)`` -> ``[M, n, T, D]``.
    Scoring is differentiable with respect to every model's parameters.
    """

    def __init__(self, models: Sequence[GaussianHMM]) -> None:
        super().__init__()
        models = list(models)
        _check_compatible(models)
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

    def _stacked_log_params(self) -> tuple[Tensor, Tensor, Tensor, Tensor, Tensor | None]:
        """Log start/transition probabilities, means and variances (diag) or Cholesky factors (full) of
        all models, stacked ``[M, ...]``: the raw parameters are stacked first and transformed once."""
        ms = list(self.models)
        stack = lambda name: torch.stack([getattr(m, name) for m in ms])  # noqa: E731
        log_start = masked_log_softmax(stack("start_logits"), stack("start_mask"))
        log_trans = masked_log_softmax(stack("trans_logits"), stack("trans_mask"))
        means, raw = stack("means"), stack("cov_raw")
        cov = torch.exp(raw) if ms[0].covariance_type == "diag" else scale_tril_from_raw(raw)
        if any(m.strict for m in ms):
            ends = []
            for m in ms:
                e = m.log_endprob()
                ends.append(e if e is not None else torch.zeros(m.n_states, dtype=m.dtype, device=m.device))
            log_end = torch.stack(ends)
        else:
            log_end = None
        return log_start, log_trans, means, cov, log_end

    def log_likelihood(self, sequences: Sequence[Tensor] | Tensor) -> Tensor:
        """``log P(x_n | lambda_m)`` for every sequence and model -> ``[N, M]`` in one batched pass."""
        m0 = self.models[0]
        min_len = max(m.min_length for m in self.models)
        seqs = inf.validate_sequences(sequences, m0.n_features, dtype=m0.dtype, device=m0.device, min_length=min_len)
        X, lengths = inf.pad_sequences(seqs)
        log_start, log_trans, means, cov, log_end = self._stacked_log_params()
        band = common_band(list(self.models))
        # cov: variances (diag) or Cholesky factors (full); emissions fused into the time loop
        ll = inf.forward_loglik_shared_gaussian(log_start, log_trans, X, lengths, means, cov, log_end, band)
        return ll.T

    forward = log_likelihood

    @torch.no_grad()
    def sample(self, n: int, T: int, generator: torch.Generator | None = None) -> Tensor:
        """``n`` sequences of ``T`` frames from every model -> ``[M, n, T, D]`` (reproducible with ``generator``)."""
        X, _ = sample_stacked(stack_parameters(list(self.models)), n, T, generator or _default_generator(0))
        return X
