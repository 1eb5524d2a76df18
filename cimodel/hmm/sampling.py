"""Drawing sequences from stacked Gaussian HMMs (reproducible: random numbers come from a CPU generator)."""

from __future__ import annotations

import torch
from torch import Tensor

from .params import StackedParams

__all__ = ["sample_stacked", "default_generator"]


def default_generator(seed: int) -> torch.Generator:
    """A CPU generator seeded with ``seed``."""
    g = torch.Generator()
    g.manual_seed(seed)
    return g


def sample_stacked(params: StackedParams, n: int, T: int, generator: torch.Generator) -> tuple[Tensor, Tensor]:
    """``n`` sequences of ``T`` frames from each of the ``M`` stacked models.

    Returns:
        ``X [M, n, T, D]`` and the state paths ``[M, n, T]``. Random numbers are drawn on the CPU from
        ``generator`` so results are reproducible on any device.

    Raises:
        ValueError: ``T < 1`` or ``n < 1``.
    """
    if T < 1 or n < 1:
        raise ValueError(f"need T >= 1 and n >= 1, got T={T}, n={n}")
    M, K, D = params.means.shape
    dev, dt = params.means.device, params.means.dtype
    start = params.startprob.cpu().double()
    trans = params.transmat.cpu().double()
    states = torch.empty(M, n, T, dtype=torch.long)
    probs = start[:, None, :].expand(M, n, K).reshape(M * n, K)
    s = torch.multinomial(probs, 1, generator=generator).reshape(M, n)
    states[:, :, 0] = s
    m_idx = torch.arange(M)[:, None].expand(M, n)
    for t in range(1, T):
        rows = trans[m_idx, s].reshape(M * n, K)
        s = torch.multinomial(rows, 1, generator=generator).reshape(M, n)
        states[:, :, t] = s
    z = torch.randn(M, n, T, D, generator=generator, dtype=torch.float64).to(device=dev, dtype=dt)
    states_d = states.to(dev)
    mi = torch.arange(M, device=dev)[:, None, None]
    mu = params.means[mi, states_d]  # [M, n, T, D]
    if params.covariance_type == "diag":
        X = mu + torch.sqrt(params.covars[mi, states_d]) * z
    else:
        L = params.cholesky()[mi, states_d]  # [M, n, T, D, D]
        X = mu + (L @ z.unsqueeze(-1)).squeeze(-1)
    return X, states_d
