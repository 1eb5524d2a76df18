"""Batched, differentiable HMMs: the engine under every exemplar and prototype (a batched hmmlearn).

Rooms: :mod:`.sequences` (checks, padding), :mod:`.checks` (the public methods' argument checks),
:mod:`.emissions` (Gaussian log-densities), :mod:`.covariance` (the four covariance types), :mod:`.params` (the
stacked parameter form), :mod:`.inference` (exact log-space recursions), :mod:`.scaled` (the fast recursions,
their exactness bound, the compiled :mod:`.kernels`), :mod:`.statistics`, :mod:`.init`, :mod:`.mstep`,
:mod:`.em` (batched Baum-Welch), :mod:`.monitor`, :mod:`.sampling`, :mod:`.base` (what every HMM shares),
:mod:`.gaussian` (``GaussianHMM``), :mod:`.gmm` (``GMMHMM``), :mod:`.bank` (``HMMBank``), :mod:`.selection`
(number of states by BIC), :mod:`.records` and :mod:`.serialization` (checked, atomic files).
"""

from . import emissions, inference, kernels, scaled
from .bank import HMMBank
from .em import fit_models
from .gaussian import GaussianHMM
from .gmm import GMMHMM
from .monitor import ConvergenceMonitor
from .params import StackedParams, stack_parameters
from .selection import StateSelection, select_n_states
from .sequences import validate_sequences
from .serialization import CheckpointError
from .statistics import SufficientStatistics

__all__ = [
    "GaussianHMM",
    "GMMHMM",
    "HMMBank",
    "fit_models",
    "stack_parameters",
    "StackedParams",
    "SufficientStatistics",
    "ConvergenceMonitor",
    "select_n_states",
    "StateSelection",
    "validate_sequences",
    "CheckpointError",
    "inference",
]
