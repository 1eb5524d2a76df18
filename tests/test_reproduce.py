"""The reproduction pipeline end to end on small data: report, figures, metrics.json; real data by default."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

import cimodel.cli as cli
import cimodel.experiments.reproduce as reproduce_module
from cimodel.experiments.dollar1 import default_dollar1_folder
from cimodel.experiments.fsdd import default_fsdd_folder
from cimodel.experiments.reproduce import ReproduceConfig, Reproduction, reproduce, resolve_real_data
from cimodel.experiments.signs import PAPER_COUNTS

SMALL = {"n_states": 4, "covariance_type": "diag"}


@pytest.fixture(scope="module")
def small_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("small")
    counts = {k: 6 for k in PAPER_COUNTS}  # 60 demonstrations, every variant
    cfg = ReproduceConfig(out=out, k=2, sign_counts=counts, scenario2_per_action=5, finetune=True,
                          finetune_epochs=1, scenario1=("visual", "motor"), overrides=SMALL)
    rep = reproduce(cfg, progress=False, log=lambda s: None)
    return out, rep, json.loads((out / "metrics.json").read_text()), (out / "report.md").read_text()


def test_small_reproduction_writes_report_figures_and_metrics(small_run):
    out, rep, metrics, report = small_run
    for name in ("visual", "motor"):
        m = metrics["scenario1"][name]
        assert len(m["test_accuracy_per_fold"]) == 2 and len(m["prototypes_per_fold"]) == 2
        assert 0.5 < m["test_accuracy_mean"] <= 1.0  # six concepts: chance is 1/6
        assert set(m["accuracy_by_mode"]) == {"prototypes", "perceptual", "prototypes+exemplars"}
        assert set(m["baselines"]) == {"batch_conceptual", "batch_perceptual", "batch_both"}
        assert all(v is not None and v >= 0 for k in ("learn_seconds", "no_cp_seconds", "baseline_seconds")
                   for v in m["timings_s"][k])
    assert "visual+motor" in metrics["scenario1"]["fusion"]
    assert len(metrics["scenario1"]["visual_finetune"]) == 2
    s2 = metrics["scenario2"]["scenario2"]
    assert s2["test_accuracy_mean"] > 0.5  # four concepts
    assert "| visual | " in report and "0.9235" in report  # the paper's number beside ours
    assert metrics["config"]["overrides"] == SMALL  # the run's own learner settings, in both
    assert "(`--set`): `n_states=4`, `covariance_type=diag`." in report
    for f in rep.figures:
        assert Path(f).exists() and Path(f).stat().st_size > 1000
    names = {Path(f).name for f in rep.figures}
    assert {"visual_reward.png", "visual_regenerated.png", "fusion.png", "hmm_types_and_baselines.png",
            "scenario2_regenerated_actions.png", "motor_confusion.png"} <= names
    assert any("auditory" in n for n in metrics["notes"]) is False  # auditory was not asked for


def test_metrics_mark_skipped_experiments_and_hold_every_timing(small_run):
    out, rep, metrics, report = small_run
    assert metrics["machine"]["processor"]  # /proc/cpuinfo when platform.processor() is blank
    assert metrics["dollar1"] == {"skipped": "not part of this run"}
    assert metrics["folder"] == {"skipped": "no --data folder given"}
    assert set(metrics["real_data"]) == {"auditory_fsdd", "fusion_fsdd_speech+generated_gestures",
                                         "visual_dollar1_writers_mixed", "visual_dollar1_writers_left_out"}
    assert all(set(v) == {"skipped"} for v in metrics["real_data"].values())
    t = metrics["timings_s"]
    assert {"scenario1_data", "scenario1_visual", "scenario1_motor", "scenario2_data", "scenario2", "finetune_visual",
            "scenario1_fusion", "tasks_wall", "report", "total"} <= set(t)
    assert t["total"] >= t["tasks_wall"] > 0
    assert json.loads((out / "timings.json").read_text()) == t
    assert "--dollar1" not in report and "## Real data" not in report  # nothing real was asked for


def test_fusion_confidence_is_at_least_the_mean_of_its_modalities(small_run):
    _, rep, metrics, report = small_run
    check = metrics["scenario1"]["fusion_confidence_check"]["visual+motor"]
    assert check["folds_at_least_mean"] == check["n_folds"] == 2
    assert check["mean_of_modalities"] <= check["fused"] + 1e-9
    assert "Eq. 26 is computed as the paper defines it" in report


def test_auto_real_data_says_what_is_missing(monkeypatch, tmp_path):
    monkeypatch.setattr(reproduce_module, "default_fsdd_folder", lambda: None)
    monkeypatch.setattr(reproduce_module, "default_dollar1_folder", lambda: None)
    rep = Reproduction()
    cfg = ReproduceConfig(out=tmp_path, fsdd="auto", dollar1="auto")
    assert resolve_real_data(cfg, rep) == (None, None)
    assert "../shared/data/fsdd" in rep.skipped["auditory"] and "--fsdd FOLDER" in rep.skipped["auditory"]
    assert "../shared/data/dollar1_unistroke" in rep.skipped["dollar1"]
    found = tmp_path / "fsdd"
    monkeypatch.setattr(reproduce_module, "default_fsdd_folder", lambda: found)
    rep = Reproduction()
    assert resolve_real_data(ReproduceConfig(out=tmp_path, fsdd="auto", dollar1=None), rep) == (found, None)
    assert rep.skipped == {}


def test_cli_reproduce_uses_real_data_unless_no_real(monkeypatch, tmp_path):
    seen = []
    monkeypatch.setattr(cli, "reproduce", lambda cfg, progress: seen.append(cfg) or Reproduction())
    cli.main(["reproduce", "--out", str(tmp_path / "a")])
    cli.main(["reproduce", "--out", str(tmp_path / "b"), "--no-real", "--jobs", "3"])
    auto, none = seen
    assert auto.fsdd == "auto" and auto.dollar1 == "auto" and auto.jobs >= 1
    assert none.fsdd is None and none.dollar1 is None and none.jobs == 3
    assert "--no-real" in none.skipped["auditory"] and "--no-real" in none.skipped["dollar1"]
    cli.main(["run", "scenario1", "--modality", "visual", "--out", str(tmp_path / "c")])
    assert seen[-1].dollar1 is None and seen[-1].scenario1 == ("visual",)


@pytest.fixture(scope="module")
def dollar1_folder():
    folder = default_dollar1_folder()
    if folder is None:
        pytest.skip("../shared/data/dollar1_unistroke is absent")
    return folder


def test_dollar1_only_report_has_no_empty_table_and_no_generated_line(tmp_path, dollar1_folder):
    cfg = ReproduceConfig(out=tmp_path, k=2, dollar1=dollar1_folder, dollar1_reps=1, scenario1=None, scenario2=False,
                          baselines=False, overrides=SMALL)
    reproduce(cfg, progress=False, log=lambda s: None)
    report = (tmp_path / "report.md").read_text()
    assert "## Real data" in report and "visual: $1 gestures, writers mixed" in report
    assert "Generated data" not in report and "generated by cimodel" not in report
    assert "Test accuracy" not in report  # the old header-only table
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    assert metrics["real_data"]["visual_dollar1_writers_mixed"]["n_demonstrations"] == 16 * 7
    assert metrics["scenario1"] == {"skipped": "not part of this run"}


@pytest.mark.slow
def test_real_data_rows_come_first_beside_the_papers(tmp_path, dollar1_folder):
    fsdd = default_fsdd_folder()
    if fsdd is None:
        pytest.skip("../shared/data/fsdd is absent")
    counts = {k: 3 for k in PAPER_COUNTS}
    cfg = ReproduceConfig(out=tmp_path, k=2, fsdd=fsdd, dollar1=dollar1_folder, dollar1_reps=1, sign_counts=counts,
                          scenario2_per_action=3, finetune=False, compare_without_cp=False, overrides=SMALL, jobs=2)
    reproduce(cfg, progress=False, log=lambda s: None)
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    real = metrics["real_data"]
    assert 0.0 <= real["auditory_fsdd"]["test_accuracy_mean"] <= 1.0
    assert real["auditory_fsdd"]["paper"]["accuracy"] == [0.9147, 0.0391]
    assert real["auditory_fsdd"]["data"]["recordings"] == 30
    assert {"auditory", "visual+auditory", "motor+auditory", "visual+motor+auditory"} <= \
        set(real["fusion_fsdd_speech+generated_gestures"])
    assert np.isfinite(real["visual_dollar1_writers_left_out"]["test_accuracy_mean"])
    report = (tmp_path / "report.md").read_text()
    assert report.index("## Real data") < report.index("## Generated data")
    assert "0.9147" in report.split("## Generated data")[0]
    assert "The generated demonstrations are easier than real recordings" in report


@pytest.mark.slow
def test_dollar1_relational_experiment_both_protocols(tmp_path, dollar1_folder):
    cfg = ReproduceConfig(out=tmp_path, k=3, dollar1=dollar1_folder, dollar1_reps=1, scenario1=None, scenario2=False,
                          baselines=False, compare_without_cp=False, overrides={"covariance_type": "diag"})
    reproduce(cfg, progress=False, log=lambda s: None)
    metrics = json.loads((tmp_path / "metrics.json").read_text())["dollar1"]
    for protocol in ("writers_mixed", "writers_left_out"):
        assert metrics[protocol]["n_demonstrations"] == 16 * 7  # one repetition per gesture and writer
        assert metrics[protocol]["test_accuracy_mean"] > 0.5  # seven concepts: chance is 1/7
