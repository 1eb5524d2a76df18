"""Batched, differentiable Gaussian HMMs: the engine under every exemplar and prototype."""

from . import inference
from .bank import HMMBank
from .em import SufficientStatistics
from .gaussian import GaussianHMM, fit_models, stack_parameters
from .inference import validate_sequences
from .serialization import CheckpointError

__all__ = [
    "GaussianHMM",
    "HMMBank",
    "fit_models",
    "stack_parameters",
    "SufficientStatistics",
    "validate_sequences",
    "CheckpointError",
    "inference",
]
