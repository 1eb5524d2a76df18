"""The reproduction pipeline end to end on a small generated data set: report, figures, metrics.json."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from cimodel.experiments.dollar1 import default_dollar1_folder
from cimodel.experiments.reproduce import ReproduceConfig, reproduce
from cimodel.experiments.signs import PAPER_COUNTS


def test_small_reproduction_writes_report_figures_and_metrics(tmp_path):
    counts = {k: 6 for k in PAPER_COUNTS}  # 60 demonstrations, every variant
    cfg = ReproduceConfig(out=tmp_path, k=2, sign_counts=counts, scenario2_per_action=5, finetune=True,
                          finetune_epochs=1, scenario1=("visual", "motor"),
                          overrides={"n_states": 4, "covariance_type": "diag"})
    rep = reproduce(cfg, progress=False, log=lambda s: None)
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    for name in ("visual", "motor"):
        m = metrics["scenario1"][name]
        assert len(m["test_accuracy_per_fold"]) == 2 and len(m["prototypes_per_fold"]) == 2
        assert 0.5 < m["test_accuracy_mean"] <= 1.0  # six concepts: chance is 1/6
        assert set(m["accuracy_by_mode"]) == {"prototypes", "perceptual", "prototypes+exemplars"}
        assert set(m["baselines"]) == {"batch_conceptual", "batch_perceptual", "batch_both"}
    assert "visual+motor" in metrics["scenario1"]["fusion"]
    assert len(metrics["scenario1"]["visual_finetune"]) == 2
    s2 = metrics["scenario2"]["scenario2"]
    assert s2["test_accuracy_mean"] > 0.5  # four concepts
    report = (tmp_path / "report.md").read_text()
    assert "| visual |" in report and "0.9235" in report  # the paper's number beside ours
    for f in rep.figures:
        assert Path(f).exists() and Path(f).stat().st_size > 1000
    names = {Path(f).name for f in rep.figures}
    assert {"visual_reward.png", "visual_regenerated.png", "fusion.png", "hmm_types_and_baselines.png",
            "scenario2_regenerated_actions.png", "motor_confusion.png"} <= names
    assert any("auditory" in n for n in metrics["notes"]) is False  # auditory was not asked for


@pytest.mark.slow
def test_dollar1_relational_experiment_both_protocols(tmp_path):
    folder = default_dollar1_folder()
    if folder is None:
        pytest.skip("../shared/data/dollar1_unistroke is absent")
    cfg = ReproduceConfig(out=tmp_path, k=3, dollar1=folder, dollar1_reps=1, scenario1=None, scenario2=False,
                          baselines=False, compare_without_cp=False, overrides={"covariance_type": "diag"})
    reproduce(cfg, progress=False, log=lambda s: None)
    metrics = json.loads((tmp_path / "metrics.json").read_text())["dollar1"]
    for protocol in ("writers_mixed", "writers_left_out"):
        assert metrics[protocol]["n_demonstrations"] == 16 * 7  # one repetition per gesture and writer
        assert metrics[protocol]["test_accuracy_mean"] > 0.5  # seven concepts: chance is 1/7
