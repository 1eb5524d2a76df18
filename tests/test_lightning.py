"""Lightning runs of the protocol (Sec. V-A): one fold through a Trainer, seeded runs, discriminative fine-tuning
of the prototypes, fold sweeps over ranks, and clear errors for bad input."""
import csv
import math
from types import SimpleNamespace

import lightning as L
import numpy as np
import pytest
import torch

import modalities
from cimodel.experiments.finetune import DiscriminativeFineTuner, finetune_and_compare
from cimodel.experiments.lightning import (ConceptLearningModule, ConceptStreamDataModule, collate_demonstrations,
                                           fold_trainer, run_trainer_fold)
from cimodel.experiments.protocol import confusion_matrix, predict_labels
from cimodel.experiments.sweep import FoldSweepDataModule, _RankShare, run_fold_sweep
from cimodel.experiments.signs import PAPER_COUNTS, generate_signs
from cimodel.learners.ebcil import EBCIL
from cimodel.learners.rbcil import RBCIL

N_STATES = 5  # small models keep the suite fast; the protocol itself uses the paper's 10


pytestmark = [pytest.mark.filterwarnings("ignore:.*configure_optimizers.*returned .None"),
              pytest.mark.filterwarnings("ignore:.*LeafSpec"),
              pytest.mark.filterwarnings("ignore:.*all_gather is deprecated"),
              pytest.mark.filterwarnings("ignore::lightning.fabric.utilities.warnings.PossibleUserWarning")]




@pytest.fixture(scope="module")
def signs():
    demos = generate_signs(counts={k: 6 for k in PAPER_COUNTS}, seed=0)
    vis = modalities.get("visual")
    return [vis.extract(d.trajectory) for d in demos], [d.concept for d in demos], [d.variant for d in demos]


def make_dm(signs, **kw):
    x, y, v = signs
    kw.setdefault("k", 3)
    return ConceptStreamDataModule(x, y, v, **kw)


def learner(**kw):
    return RBCIL(n_features=2, n_states=N_STATES, seed=0, **kw)


@pytest.fixture(scope="module")
def fold_run(signs, tmp_path_factory):
    dm = make_dm(signs, fold=0, seed=0)
    out = tmp_path_factory.mktemp("run")
    module = run_trainer_fold(dm, learner(), seed=0, save_dir=out, enable_progress_bar=True)
    return dm, module, out


def read_csv(module):
    with open(f"{module.trainer.logger.log_dir}/metrics.csv") as fh:
        return list(csv.DictReader(fh))


# ---------------------------------------------------------------------- data module
def test_datamodule_folds_are_stratified_and_seeded(signs):
    dms = [make_dm(signs, fold=f, seed=3) for f in range(3)]
    tests = [set(dm.test_indices) for dm in dms]
    n = len(signs[0])
    assert set().union(*tests) == set(range(n)) and sum(map(len, tests)) == n
    for dm in dms:
        assert set(dm.train_indices) == set(range(n)) - set(dm.test_indices)
        for key in set(zip(signs[1], signs[2])):  # 6 per (concept, variant), 3 folds -> 2 per test fold
            assert sum((signs[1][i], signs[2][i]) == key for i in dm.test_indices) == 2
    again = make_dm(signs, fold=1, seed=3)
    assert again.train_indices == dms[1].train_indices
    assert make_dm(signs, fold=1, seed=3, order_seed=99).train_indices != dms[1].train_indices
    first = next(iter(dms[0].train_dataloader()))
    assert isinstance(first["x"], torch.Tensor) and first["x"].dim() == 2 and first["index"] == dms[0].train_indices[0]
    assert first["label"] == signs[1][first["index"]]
    batch = next(iter(dms[0].test_dataloader()))
    assert isinstance(batch["x"], list) and len(batch["x"]) == len(dms[0].test_indices)


@pytest.mark.parametrize("bad, match", [
    (dict(fold=3), "fold"), (dict(k=1), "k must"), (dict(test_batch_size=0), "test_batch_size"),
])
def test_datamodule_rejects_bad_settings(signs, bad, match):
    with pytest.raises(ValueError, match=match):
        make_dm(signs, **bad)


def test_datamodule_rejects_bad_features(signs):
    x, y, v = signs
    nan = x[0].clone()
    nan[3, 1] = float("nan")
    with pytest.raises(ValueError, match=r"features\[0\].*NaN"):
        ConceptStreamDataModule([nan] + x[1:], y, v, k=3)
    with pytest.raises(ValueError, match="1 frame"):
        ConceptStreamDataModule([x[0][:1]] + x[1:], y, v, k=3)
    with pytest.raises(ValueError, match="has 3"):
        ConceptStreamDataModule([torch.zeros(10, 3, dtype=torch.float64)] + x[1:], y, v, k=3)
    with pytest.raises(ValueError, match="labels"):
        ConceptStreamDataModule(x, y[:-1], v, k=3)
    with pytest.raises(ValueError, match="str or int"):
        ConceptStreamDataModule(x, [None] * len(x), v, k=3)


# ---------------------------------------------------------------------- one fold through the Trainer
def test_fold_run_logs_csv_metrics(fold_run):
    dm, module, out = fold_run
    rows = read_csv(module)
    train = [r for r in rows if r["train/first_reward"]]
    assert len(train) == len(dm.train_indices)
    assert [float(r["train/first_reward"]) for r in train] == [rec.first_reward for rec in module.learner.history]
    assert {float(r["train/first_reward"]) for r in train} <= {-1.0, 1.0}
    assert [int(float(r["train/ltm_size"])) for r in train] == [rec.ltm_size for rec in module.learner.history]
    assert float(train[0]["train/n_tries"]) == 0 and float(train[0]["train/wm_size"]) == 1
    acc_rows = [r for r in rows if r.get("test/accuracy")]
    assert len(acc_rows) == 1
    acc = float(acc_rows[0]["test/accuracy"])
    expected = np.mean([p == t for p, t in zip(module.test_predicted, module.test_true)])
    assert acc == pytest.approx(expected)
    assert acc >= 0.6  # 6 concepts: chance is 1/6
    assert module.trainer.callback_metrics["test/accuracy"].item() == pytest.approx(acc)
    labels, conf = module.confusion()
    assert conf.sum() == len(dm.test_indices) and np.trace(conf) == round(acc * len(dm.test_indices))
    assert sorted(labels) == sorted(set(dm.labels))
    assert (out / "cimodel" / "version_0" / "hparams.yaml").exists()


def test_seeded_fold_runs_are_identical(signs, tmp_path):
    runs = []
    for name in ("a", "b"):
        module = run_trainer_fold(make_dm(signs, fold=1, seed=0), learner(), seed=0, save_dir=tmp_path / name,
                          enable_progress_bar=False)
        runs.append((read_csv(module), module.test_predicted))
    assert runs[0] == runs[1]
    other = run_trainer_fold(make_dm(signs, fold=1, seed=0, order_seed=7), learner(), seed=0, save_dir=tmp_path / "c",
                     enable_progress_bar=False)
    assert [r["train/first_reward"] for r in read_csv(other)] != [r["train/first_reward"] for r in runs[0][0]]


def test_tensorboard_logger_optional(signs, tmp_path):
    dm = make_dm(signs, fold=2, seed=0)
    trainer = fold_trainer(tmp_path, tensorboard=True, enable_progress_bar=False, limit_train_batches=5)
    module = ConceptLearningModule(learner())
    trainer.fit(module, datamodule=dm)
    assert len(module.learner.history) == 5
    assert list((tmp_path / "cimodel").rglob("events.out.tfevents.*"))


def test_ebcil_module_with_effect_labels(signs):
    x, y, v = signs
    effects = [c.lower() for c in y]
    dm = ConceptStreamDataModule(x, y, v, effects=effects, k=3, fold=0)
    module = ConceptLearningModule(EBCIL(2, n_states=N_STATES, seed=0), concept_label_of=str.lower)
    trainer = fold_trainer(None, enable_progress_bar=False)
    trainer.fit(module, datamodule=dm)
    trainer.test(module, datamodule=dm, verbose=False)
    assert set(module.concept_labels.values()) == set(effects)
    assert set(module.test_true) == set(effects)
    assert module.trainer.callback_metrics["test/accuracy"].item() >= 0.6


def test_module_rejects_bad_batches(fold_run):
    dm, module, _ = fold_run
    x = dm.features[0]
    n = len(module.learner.history)
    with pytest.raises(ValueError, match="ONE demonstration"):
        module.training_step({"x": [x, x], "label": "Heart"}, 0)
    with pytest.raises(ValueError, match="ONE demonstration"):
        module.training_step({"x": torch.stack([x, x]), "label": "Heart"}, 0)
    with pytest.raises(ValueError, match="mapping"):
        module.training_step((x, "Heart"), 0)
    with pytest.raises(ValueError, match="str or int"):
        module.training_step({"x": x, "label": None}, 0)
    bad = x.clone()
    bad[0, 0] = float("inf")
    with pytest.raises(ValueError, match="(?i)nan|inf|finite"):
        module.training_step({"x": bad, "label": "Heart"}, 0)
    with pytest.raises(ValueError):
        module.training_step({"x": torch.zeros(20, 3, dtype=torch.float64), "label": "Heart"}, 0)
    assert len(module.learner.history) == n  # nothing was learnt from the bad batches
    with pytest.raises(ValueError, match="lists"):
        module.test_step({"x": torch.stack([x, x]), "label": ["Heart", "Tick"]}, 0)
    with pytest.raises(ValueError, match="2 sequences and 1 labels"):
        module.test_step(collate_demonstrations([{"x": x, "label": "Heart"}] * 2) | {"label": ["Heart"]}, 0)
    with pytest.raises(ValueError, match="RBCIL or EBCIL"):
        ConceptLearningModule(object())


def test_checkpoint_carries_the_memory(fold_run, tmp_path):
    dm, module, _ = fold_run
    path = tmp_path / "fold.ckpt"
    module.trainer.save_checkpoint(path)
    fresh = ConceptLearningModule(learner())
    fresh.on_load_checkpoint(torch.load(path, weights_only=False))
    assert fresh.learner.memory.ltm_size == module.learner.memory.ltm_size
    assert predict_labels(fresh.learner, fresh.concept_labels, dm.test_sequences()) == module.test_predicted


def test_confusion_matrix_counts_unrecognised():
    labels, m = confusion_matrix(["a", "a", "b"], ["a", None, "a"])
    assert labels == ["a", "b"] and m.tolist() == [[1, 0, 1], [1, 0, 0]]
    with pytest.raises(ValueError, match="not in labels"):
        confusion_matrix(["a"], ["c"], labels=["a"])


# ---------------------------------------------------------------------- discriminative fine-tuning
def test_finetuning_lowers_training_cross_entropy(fold_run):
    dm, module, _ = fold_run
    before = {p.id: p.model.means.detach().clone() for p in module.learner.memory.ltm}
    res = finetune_and_compare(module.learner, module.observed, (dm.test_sequences(), dm.test_labels),
                               concept_labels=module.concept_labels, epochs=15, lr=0.05, return_tuner=True)
    tuner = res["tuner"]
    plain = np.mean([p == t for p, t in zip(module.test_predicted, module.test_true)])
    assert res["plain_accuracy"] == pytest.approx(plain)
    assert res["initial_accuracy"] == res["plain_accuracy"]  # reduce="max" starts from eq. 2-3's decisions
    assert 0.0 <= res["finetuned_accuracy"] <= 1.0
    assert all(math.isfinite(c) for c in res["ce_history"]) and len(res["ce_history"]) == 16
    assert res["final_ce"] <= res["initial_ce"] - 0.05  # training clearly helps the training objective
    assert res["final_ce"] == pytest.approx(min(res["ce_history"]))
    assert res["n_prototypes"] == module.learner.memory.ltm_size and res["n_train"] == len(dm.train_indices)
    assert res["using"] == module.learner.config.recall == "prototypes+exemplars"  # the learner's recall models
    assert res["n_exemplars"] == module.learner.memory.wm_size
    for m in tuner.bank.models:  # structural zeros of the left-right models and the covariance floor hold
        assert np.all(m.transmat_[~m.trans_mask.numpy()] == 0) and np.all(m.startprob_[1:] == 0)
        assert float(m.variances().detach().min()) >= m.min_covar * (1 - 1e-9)
    assert any(not torch.equal(m.means, module.learner.memory.model(ref).model.means)
               for ref, m in zip(tuner.model_refs, tuner.bank.models))
    for p in module.learner.memory.ltm:  # the learner itself is untouched
        assert torch.equal(p.model.means, before[p.id])
    tuned = tuner.finetuned_learner()
    keys = module.concept_labels
    assert predict_labels(tuned, keys, dm.test_sequences()) == [keys[c] for c in tuner.predict_concepts(dm.test_sequences())]


def test_finetuner_logsumexp_and_errors(fold_run):
    dm, module, _ = fold_run
    tuner = DiscriminativeFineTuner(module.learner, module.observed, reduce="logsumexp")
    with torch.no_grad():
        soft = tuner(tuner.train_x[:4])
    tuner.reduce = "max"
    with torch.no_grad():
        hard = tuner(tuner.train_x[:4])
    assert torch.all(soft >= hard - 1e-12) and torch.all(torch.isfinite(soft))
    with pytest.raises(ValueError, match="observed"):
        DiscriminativeFineTuner(module.learner, module.observed[:-1])
    with pytest.raises(ValueError, match="reduce"):
        DiscriminativeFineTuner(module.learner, module.observed, reduce="mean")
    with pytest.raises(ValueError, match="no model"):
        DiscriminativeFineTuner(learner(), [])
    with pytest.raises(ValueError, match="recognition mode"):
        DiscriminativeFineTuner(module.learner, module.observed, using="exemplars")
    only_ltm = DiscriminativeFineTuner(module.learner, module.observed, using="perceptual")
    assert {ref.kind for ref in only_ltm.model_refs} == {"perceptual"}
    with torch.no_grad():
        tuner.bank.models[0].means.fill_(float("nan"))
    with pytest.raises(FloatingPointError, match="non-finite"):
        tuner.cross_entropy()


# ---------------------------------------------------------------------- sweeps over ranks
def sweep_dm(signs):
    x, y, v = signs
    return FoldSweepDataModule(x, y, v, k=3, folds=[0, 1],
                               settings={"rbcil": {}, "no_conceptual": {"conceptual_prototypes": False}})


def test_rank_shares_partition_the_jobs(signs):
    dm = sweep_dm(signs)
    assert [(j.fold, j.setting) for j in dm.jobs] == [(0, "rbcil"), (0, "no_conceptual"), (1, "rbcil"),
                                                      (1, "no_conceptual")]
    shares = [[item["job"].index for item in _RankShare(dm, r, 3)] for r in range(3)]
    assert shares == [[0, 3], [1], [2]]


def test_sweep_on_one_device_matches_the_fold_run(signs, fold_run):
    _, module, _ = fold_run
    res = run_fold_sweep(sweep_dm(signs), learner_kwargs=dict(n_states=N_STATES, seed=0), enable_progress_bar=False)
    assert [(r["fold"], r["setting"]) for r in res] == [(0, "rbcil"), (0, "no_conceptual"), (1, "rbcil"),
                                                        (1, "no_conceptual")]
    fold0 = res[0]
    assert fold0["first_reward"] == [rec.first_reward for rec in module.learner.history]
    assert fold0["accuracy"] == pytest.approx(module.trainer.callback_metrics["test/accuracy"].item())
    assert fold0["n_prototypes"] == module.learner.memory.ltm_size
    assert res[1]["n_prototypes"] == res[1]["n_perceptual"]  # no conceptual prototypes in that setting
    assert sum(map(sum, fold0["confusion"])) == len(make_dm(signs, fold=0).test_indices)


@pytest.mark.slow
def test_sweep_over_two_ddp_spawn_processes_matches_one(signs):
    kw = dict(learner_kwargs=dict(n_states=N_STATES, seed=0), enable_progress_bar=False)
    one = run_fold_sweep(sweep_dm(signs), **kw)
    two = run_fold_sweep(sweep_dm(signs), devices=2, strategy="ddp_spawn", **kw)
    assert two == one


def test_one_fold_refuses_several_processes():
    module = ConceptLearningModule(learner())
    module._trainer = SimpleNamespace(world_size=2)
    with pytest.raises(ValueError, match="FoldSweepModule"):
        module.setup("fit")
