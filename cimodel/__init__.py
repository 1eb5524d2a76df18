"""cimodel: conceptual imitation learning on PyTorch (Hajimirsadeghi, Ahmadabadi & Araabi).

Batched differentiable Gaussian HMMs (:mod:`cimodel.hmm`), the associative concept memory
(:mod:`cimodel.memory`), the one settings object :class:`LearnerConfig` (:mod:`cimodel.config`), the RBCIL / EBCIL
learners (Algorithm 1, Sec. IV-B/C), recall (eqs. 2-3),
the HMM pseudo-distance and clustering (eqs. 18-20), multimodal fusion (eqs. 24-26) and the paper's
experiments (:mod:`cimodel.experiments`).
"""

from .config import LearnerConfig
from .baselines import BatchBoth, BatchConceptual, BatchPerceptual
from .fusion import FusedRecognition, MultimodalRecognizer, recognition_confidence
from .hmm import GaussianHMM, HMMBank, fit_models
from .learners import (EBCIL, RBCIL, ConceptLearner, InteractiveTeacher, MemoryFileError, RankedConcept,
                       ScriptedTeacher, SimulatedTeacher, StepRecord, TeacherError)
from .memory import Concept, ConceptMemory, Exemplar, LongTermMemory, ModelRef, Prototype, WorkingMemory
from .recall import Recognition, Regeneration

__version__ = "0.1.0"

__all__ = [
    "GaussianHMM", "HMMBank", "fit_models",
    "LearnerConfig", "ConceptLearner", "RBCIL", "EBCIL", "RankedConcept", "SimulatedTeacher", "InteractiveTeacher", "ScriptedTeacher", "TeacherError",
    "MemoryFileError", "StepRecord",
    "ConceptMemory", "WorkingMemory", "LongTermMemory", "Exemplar", "Prototype", "Concept", "ModelRef",
    "Recognition", "Regeneration", "BatchConceptual", "BatchPerceptual", "BatchBoth",
    "MultimodalRecognizer", "FusedRecognition", "recognition_confidence",
]
