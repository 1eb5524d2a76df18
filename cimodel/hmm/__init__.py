"""Batched, differentiable Gaussian HMMs: the engine under every exemplar and prototype.

Rooms: :mod:`.sequences` (checks, padding), :mod:`.emissions` (Gaussian log-densities), :mod:`.params` (the
stacked parameter form), :mod:`.inference` (exact log-space recursions), :mod:`.scaled` (the fast scaled
recursions and their exactness bound), :mod:`.em` (batched Baum-Welch), :mod:`.sampling`, :mod:`.gaussian`
(``GaussianHMM``), :mod:`.bank` (``HMMBank``), :mod:`.serialization` (checked, atomic files).
"""

from . import emissions, inference, scaled
from .bank import HMMBank
from .em import SufficientStatistics, fit_models
from .gaussian import GaussianHMM
from .params import StackedParams, stack_parameters
from .sequences import validate_sequences
from .serialization import CheckpointError

__all__ = [
    "GaussianHMM",
    "HMMBank",
    "fit_models",
    "stack_parameters",
    "StackedParams",
    "SufficientStatistics",
    "validate_sequences",
    "CheckpointError",
    "inference",
]
