"""The learner on a small subset of real recordings beats a fixed floor (issue 10 item 5).

FSDD (``../shared/data/fsdd``): george + jackson, the first 6 recordings of every digit by each (120 in all,
the paper's digit -> sign concepts), stratified 5-fold, folds 1 and 2, the auditory modality's default settings
and features. Measured (benchmarks/README.md, "Real recordings"): the paper's literal reading (the defaults before
issue 10, four MFCCs: ``modalities.paper_modality``) reaches 0.625 / 0.792 (mean 0.708); today's learner settings
on the four MFCCs 0.875 / 0.917 (0.896); the defaults (ten MFCCs and their deltas) 0.958 / 0.958, 1.0 / 0.958
when speech refitted at refit_growth 2 with tol 1e-2, and 0.958 / 0.958 since it refits at refit_growth 3 and samples
2 sequences for eq. 18, and since its exemplar fits stop at 5, then 3 iterations; batch perceptual HMMs 0.958 / 0.917 on four MFCCs, 1.0 / 0.958 on the default features.
"""
import numpy as np
import pytest

import modalities
from cimodel.experiments.data import Dataset
from cimodel.experiments.fsdd import default_fsdd_folder, load_fsdd
from cimodel.experiments.protocol import features_for, run_experiment

FLOOR = 0.93


def test_rbcil_on_real_speech_beats_the_floor():  # ~4 s
    folder = default_fsdd_folder()
    if folder is None:
        pytest.skip("../shared/data/fsdd is absent: the real-data floor needs the FSDD recordings")
    demos = [d for d in load_fsdd(folder, speakers=("george", "jackson")) if d.meta["index"] < 6]
    ds = Dataset(demos, "fsdd george+jackson, 6 per digit")
    exp = run_experiment(ds.name, ds, "auditory", settings=modalities.get("auditory").config(),
                         features=features_for(ds, "auditory"), folds=[0, 1], compare_without_cp=False,
                         baselines=False)
    accuracy = float(np.mean([fr.accuracy["prototypes"] for fr in exp.folds]))
    assert accuracy >= FLOOR, f"RBCIL accuracy {accuracy:.3f} on folds 1-2 is below the floor {FLOOR}"
