"""Experiments of the paper (Sections V and VI): demonstration data, loaders and (later) the protocol.

Data layer:
- :mod:`.data` -- :class:`Demonstration`, :class:`Dataset` (stratified k-fold, leave-subjects-out).
- :mod:`.signs` -- generated hand-drawn signs of Scenario 1 (Sec. V-A, 210 demonstrations).
- :mod:`.fsdd` -- spoken digits as auditory demonstrations (Sec. V-B), paired with gestures.
- :mod:`.dollar1` -- the $1 unistroke logs grouped into relational concepts.
- :mod:`.scenario2` -- Scenario 2 kinesthetic actions and their emotional effects (Sec. VI, Table IV).
"""
from .data import Dataset, Demonstration, Fold
from .dollar1 import DOLLAR1_CONCEPTS, default_dollar1_folder, load_dollar1
from .fsdd import DIGIT_TO_SIGN, default_fsdd_folder, load_fsdd, pair_with_gestures, select_paper_counts
from .scenario2 import CONCEPT_ACTIONS, EFFECT_LABELS, effect_label, generate_scenario2
from .signs import PAPER_COUNTS, SIGNS, Noise, attach_motor, generate_signs, render_demo_video

__all__ = [
    "Dataset", "Demonstration", "Fold",
    "generate_signs", "attach_motor", "render_demo_video", "Noise", "PAPER_COUNTS", "SIGNS",
    "load_fsdd", "default_fsdd_folder", "select_paper_counts", "pair_with_gestures", "DIGIT_TO_SIGN",
    "load_dollar1", "default_dollar1_folder", "DOLLAR1_CONCEPTS",
    "generate_scenario2", "effect_label", "EFFECT_LABELS", "CONCEPT_ACTIONS",
]
