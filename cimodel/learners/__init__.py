"""Conceptual imitation learners (Sec. IV): RBCIL (Alg. 1), EBCIL, teachers and step records."""
from cimodel.config import LearnerConfig
from cimodel.learners.base import ConceptLearner, MemoryFileError, RankedConcept
from cimodel.learners.ebcil import EBCIL
from cimodel.learners.rbcil import RBCIL
from cimodel.learners.records import StepOutcome, StepRecord
from cimodel.learners.teachers import (InteractiveTeacher, ScriptedTeacher, SimulatedTeacher, TeacherError,
                                       check_reinforcement, plot_gesture, summarize_gesture)

__all__ = ["ConceptLearner", "LearnerConfig", "MemoryFileError", "RankedConcept", "RBCIL", "EBCIL", "StepRecord",
           "StepOutcome", "SimulatedTeacher", "ScriptedTeacher", "InteractiveTeacher", "TeacherError",
           "check_reinforcement", "plot_gesture", "summarize_gesture"]
