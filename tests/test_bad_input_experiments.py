"""Bad input to the experiment API (protocol, Lightning face, fine-tuning, sweeps, fusion, data sets) gets a
clear error naming the argument or the demonstration."""
from __future__ import annotations

import copy

import numpy as np
import pytest
import torch

from cimodel import RBCIL, LearnerConfig, SimulatedTeacher
from cimodel.experiments import protocol as P
from cimodel.experiments.data import Dataset, Demonstration
from cimodel.experiments.finetune import DiscriminativeFineTuner, finetune_and_compare
from cimodel.experiments.fusion_runs import run_fusion
from cimodel.experiments.lightning import ConceptLearningModule
from cimodel.experiments.sweep import FoldSweepDataModule


def _seqs(n: int) -> list[torch.Tensor]:
    g = torch.Generator().manual_seed(0)
    return [torch.randn(12, 2, dtype=torch.float64, generator=g) + (i % 2) * 4 for i in range(n)]


X, Y = _seqs(8), ["a", "b"] * 4


@pytest.fixture(scope="module")
def trained():
    learner, teacher = RBCIL(2), SimulatedTeacher()
    P.learn_stream(learner, X[:6], Y[:6], teacher=teacher)
    return learner, P.concept_labels(learner, teacher)


@pytest.fixture(scope="module")
def experiments():
    ds = Dataset([Demonstration("ab"[i % 2], "1", "s") for i in range(8)])
    return {m: P.run_experiment(m, ds, "motor", settings=LearnerConfig(n_features=2), features=X, k=2,
                                compare_without_cp=False, baselines=False) for m in ("u", "v")}


def test_split_kfold_bad_k_and_labels():
    ds = Dataset([Demonstration("a", "1", "s")] * 6)
    for k in (2.5, "3", True):
        with pytest.raises(ValueError, match="k must be an int >= 2"):
            ds.split_kfold(k)
    with pytest.raises(TypeError, match="demonstration 0: concept and variant must be hashable"):
        Dataset([Demonstration(["a"], "1", "s")] * 3).split_kfold(2)
    with pytest.raises(TypeError, match="one sortable type"):
        Dataset([Demonstration(None, "1", "s"), Demonstration("a", "1", "s")] * 3).split_kfold(2)
    with pytest.raises(TypeError, match="indices must be integers"):
        ds.subset([0.5])
    assert len(ds.subset([])) == 0


def test_learn_stream_mismatched_and_bad_labels():
    with pytest.raises(ValueError, match="6 sequences but 4 labels"):
        P.learn_stream(RBCIL(2), X[:6], Y[:4], teacher=SimulatedTeacher())
    with pytest.raises(ValueError, match="6 sequences but 2 effects"):
        P.learn_stream(RBCIL(2), X[:6], Y[:6], teacher=SimulatedTeacher(), effects=Y[:2])
    with pytest.raises(ValueError, match="6 sequences but 2 actions"):
        P.run_fold(RBCIL(2), X[:6], Y[:6], X[6:], Y[6:], train_actions=X[:2])
    for bad in (None, ["a"]):
        with pytest.raises(ValueError, match=r"labels\[0\] must be a hashable label"):
            P.run_fold(RBCIL(2), X[:6], [bad] * 6, X[6:], Y[6:])
    with pytest.raises(TypeError, match="learner must be an RBCIL or EBCIL, got str"):
        P.run_fold("rbcil", X[:6], Y[:6], X[6:], Y[6:])
    assert len(P.learn_stream(RBCIL(2), iter(X[:6]), Y[:6], teacher=SimulatedTeacher())) == 6


def test_evaluate_bad_test_fold_and_modes(trained):
    learner, names = trained
    with pytest.raises(ValueError, match="at least one test demonstration"):
        P.evaluate(learner, names, [], [])
    with pytest.raises(ValueError, match="at least one test demonstration"):
        P.run_fold(RBCIL(2), X[:6], Y[:6], [], [])
    with pytest.raises(ValueError, match="2 test sequences but 1 test_y"):
        P.evaluate(learner, names, X[6:], Y[6:7])
    for modes in ("prototypes", ()):
        with pytest.raises(ValueError, match="modes must be a non-empty sequence"):
            P.evaluate(learner, names, X[6:], Y[6:], modes=modes)
    with pytest.raises(ValueError, match="have no label in the concept label map"):
        P.evaluate(learner, {}, X[6:], Y[6:])
    assert P.evaluate(learner, names, X[6:], Y[6:], modes=["prototypes"]).accuracy == {"prototypes": 1.0}


def test_plan_experiment_bad_folds_and_features():
    ds = Dataset([Demonstration("ab"[i % 2], "1", "s") for i in range(8)])
    cfg = LearnerConfig(n_features=2)
    for folds in ([5], [-1], "0"):
        with pytest.raises(ValueError, match=r"folds must hold fold indices in \[0, 2\)"):
            P.plan_experiment("e", ds, "motor", settings=cfg, features=X, k=2, folds=folds)
    with pytest.raises(ValueError, match="folds repeats a fold"):
        P.plan_experiment("e", ds, "motor", settings=cfg, features=X, k=2, folds=[0, 0])
    with pytest.raises(ValueError, match="5 features for 8 demonstrations"):
        P.plan_experiment("e", ds, "motor", settings=cfg, features=X[:5], k=2)
    with pytest.raises(ValueError, match="2 motor_programs for 8 demonstrations"):
        P.plan_experiment("e", ds, "motor", settings=cfg, features=X, k=2, motor_programs=X[:2])
    bad = X[:3] + [torch.zeros(12, 3, dtype=torch.float64)] + X[4:]
    with pytest.raises(ValueError, match=r"demonstration 3 have shape \(12, 3\)"):
        P.plan_experiment("e", ds, "motor", settings=cfg, features=bad, k=2)


def test_lightning_module_and_sweep_arguments():
    with pytest.raises(TypeError, match="teacher must be a SimulatedTeacher"):
        ConceptLearningModule(RBCIL(2), teacher="t")
    with pytest.raises(TypeError, match="concept_label_of must be callable"):
        ConceptLearningModule(RBCIL(2), concept_label_of=3)
    Y10 = ["a", "b"] * 5
    for folds in ("0", []):
        with pytest.raises(ValueError, match="folds must be a non-empty sequence"):
            FoldSweepDataModule(_seqs(10), Y10, folds=folds, k=2)
    with pytest.raises(ValueError, match="folds must hold int fold indices, got 0.7"):
        FoldSweepDataModule(_seqs(10), Y10, folds=[0.7], k=2)
    with pytest.raises(TypeError, match=r"settings\['s'\] must be a mapping"):
        FoldSweepDataModule(_seqs(10), Y10, settings={"s": 3}, k=2)


def test_finetune_arguments(trained):
    learner, names = trained
    with pytest.raises(TypeError, match="learner must be an RBCIL or EBCIL"):
        DiscriminativeFineTuner("x", X[:6])
    for bs in (0, 2.5):
        with pytest.raises(ValueError, match="batch_size must be a positive int"):
            DiscriminativeFineTuner(learner, X[:6], batch_size=bs)
    with pytest.raises(ValueError, match="lr must be a positive number"):
        DiscriminativeFineTuner(learner, X[:6], lr=True)
    with pytest.raises(ValueError, match=r"test must be a \(sequences, labels\) pair"):
        finetune_and_compare(learner, X[:6], X[5:], concept_labels=names, epochs=1)
    with pytest.raises(ValueError, match="no label in the concept label map"):
        finetune_and_compare(learner, X[:6], (X[6:], Y[6:]), concept_labels={}, epochs=1)
    with pytest.raises(ValueError, match="pass the number of epochs as epochs="):
        finetune_and_compare(learner, X[:6], (X[6:], Y[6:]), concept_labels=names, epochs=1, max_epochs=3)


def test_run_fusion_bad_experiments(experiments):
    assert run_fusion(experiments).accuracy["u+v"] == [1.0, 1.0]
    with pytest.raises(ValueError, match="non-empty mapping"):
        run_fusion({})
    with pytest.raises(TypeError, match=r"experiments\['v'\] must be an ExperimentResult"):
        run_fusion({"u": experiments["u"], "v": 3})
    for combo in (("u", "zz"), "uv", ()):
        with pytest.raises(ValueError, match="must be a non-empty sequence of experiment names"):
            run_fusion(experiments, [combo])
    for feats in (None, X[:4]):
        e = copy.copy(experiments["v"])
        e.features = feats
        with pytest.raises(ValueError, match=r"experiments\['v'\] has no features for its test demonstrations"):
            run_fusion({"u": experiments["u"], "v": e})
