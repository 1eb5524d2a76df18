"""Evaluation runs as Lightning runs (Sec. V-A protocol: k-fold, incremental stream, recall on the test fold).

* :class:`ConceptStreamDataModule` -- demonstrations ``[T, D]`` + concept labels (+ optional perceptual-variant
  labels for the stratification, optional effects for EBCIL); stratified k-fold with a fixed seed
  (:meth:`cimodel.experiments.data.Dataset.split_kfold`); ``train_dataloader`` streams the training fold one
  demonstration at a time in a seeded order (``batch_size=None``), ``test_dataloader`` yields the test fold in
  batches (lists of sequences).
* :class:`ConceptLearningModule` -- wraps an :class:`~cimodel.learners.rbcil.RBCIL` (teacher: a
  :class:`~cimodel.learners.teachers.SimulatedTeacher`) or an :class:`~cimodel.learners.ebcil.EBCIL` (effect
  labels). No gradients, no optimizer: ``training_step`` is one Algorithm 1 cycle, logging ``train/first_reward``,
  ``train/n_tries``, ``train/wm_size``, ``train/ltm_size``, ``train/n_perceptual``; ``test_step`` recognises a batch
  with eqs. 2-3 (``learner.recognize_batch``) and logs ``test/accuracy``; the confusion data is kept.

  >>> L.seed_everything(0)
  >>> dm = ConceptStreamDataModule(features, labels, variants, k=5, fold=0, seed=0)
  >>> module = ConceptLearningModule(RBCIL(n_features=2, n_states=10))
  >>> trainer = fold_trainer("runs")          # L.Trainer(max_epochs=1, accelerator="cpu", devices=1, CSVLogger, ...)
  >>> trainer.fit(module, datamodule=dm); trainer.test(module, datamodule=dm)

* :class:`DiscriminativeFineTuner` / :func:`finetune_and_compare` -- gradient training of a learner's LTM
  prototypes (copies, in an :class:`~cimodel.hmm.HMMBank`) on the concepts the training demonstrations ended in
  (the learner's own records; no extra labels), reported against the plain learner on the same fold.
* :class:`FoldSweepDataModule` / :class:`FoldSweepModule` / :func:`run_fold_sweep` -- (fold, setting) jobs spread
  over devices or nodes by Lightning's own strategies and launchers.

Several devices or nodes
------------------------
A sweep is a Lightning *evaluation* loop (``trainer.test``): each job trains a fresh learner on its fold and
recognises the test fold inside one ``test_step``. Evaluation loops are not wrapped in DistributedDataParallel
(there is nothing to synchronise), so a module without parameters is fine. Rank ``r`` of ``W`` takes jobs
``r, r + W, ...`` (an ``IterableDataset``, so Lightning injects no ``DistributedSampler`` and duplicates no job);
the per-job numbers are merged with ``self.all_gather`` and logged on every rank, and each rank writes its full
records to ``out_dir/sweep-rank{r}.json``.

* one machine, N processes: ``run_fold_sweep(..., devices=N, strategy="ddp_spawn")`` (or ``strategy="ddp"``
  from a script guarded by ``if __name__ == "__main__":``; Lightning re-launches the script per rank);
* a cluster, M nodes x N processes: ``run_fold_sweep(..., devices=N, num_nodes=M, strategy="ddp",
  out_dir=<shared filesystem>)`` started the way Lightning expects, e.g. SLURM ``srun`` with
  ``--ntasks-per-node=N`` (SLURMEnvironment), ``torchrun --nnodes=M --nproc-per-node=N`` (TorchElasticEnvironment)
  or by hand with ``MASTER_ADDR``, ``MASTER_PORT``, ``NODE_RANK`` set on each node. ``accelerator="cpu"`` uses the
  gloo backend; GPUs buy nothing here (the HMMs are small and the learner is sequential).
"""
from __future__ import annotations

import copy
import io
import json
import math
import os
import tempfile
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Callable, Hashable, Iterator, Mapping, Sequence

import lightning as L
import numpy as np
import torch
import torch.nn.functional as F
from torch.utils.data import DataLoader, Dataset as TorchDataset, IterableDataset

from cimodel.experiments.data import Dataset, Demonstration
from cimodel.hmm import validate_sequences
from cimodel.learners.base import ConceptLearner
from cimodel.learners.ebcil import EBCIL
from cimodel.learners.rbcil import RBCIL
from cimodel.learners.teachers import SimulatedTeacher

__all__ = [
    "DemonstrationStream", "collate_demonstrations", "ConceptStreamDataModule", "ConceptLearningModule",
    "fold_trainer", "run_fold", "concept_keys_of", "predict_keys", "confusion_matrix",
    "DiscriminativeFineTuner", "finetune_and_compare",
    "SweepJob", "FoldSweepDataModule", "FoldSweepModule", "run_fold_sweep", "collect_sweep_results",
]

Label = Hashable


# ====================================================================== data
def _check_label(label: Any, what: str) -> Label:
    if isinstance(label, bool) or not isinstance(label, (str, int)):
        raise ValueError(f"{what} must be a str or int, got {label!r} ({type(label).__name__})")
    return label


def _check_features(features: Sequence[Any]) -> list[torch.Tensor]:
    """Torch floating [T, D] demonstrations of one dimension, at least 2 frames, finite (the HMM engine's checks)."""
    features = list(features)
    for i, x in enumerate(features):
        if not isinstance(x, torch.Tensor):
            raise ValueError(f"features[{i}] must be a [T, D] torch.Tensor, got {type(x).__name__}")
        if not x.is_floating_point():
            raise ValueError(f"features[{i}] must be finite floating point (integer dtype found)")
    if not features:
        return []
    return validate_sequences(features, name="features[{i}]", min_length=2,
                              min_length_reason="frames a demonstration needs")


class DemonstrationStream(TorchDataset):
    """Items ``{"x": [T, D], "label", "variant", "effect", "index"}`` of ``indices`` in the given order."""

    def __init__(self, features: Sequence[torch.Tensor], labels: Sequence[Label], indices: Sequence[int],
                 variants: Sequence[Any] | None = None, effects: Sequence[Any] | None = None) -> None:
        self.features, self.labels, self.variants, self.effects = features, labels, variants, effects
        self.indices = [int(i) for i in indices]

    def __len__(self) -> int:
        return len(self.indices)

    def __getitem__(self, k: int) -> dict[str, Any]:
        i = self.indices[k]
        return {"x": self.features[i], "label": self.labels[i],
                "variant": None if self.variants is None else self.variants[i],
                "effect": None if self.effects is None else self.effects[i], "index": i}


def collate_demonstrations(items: Sequence[Mapping[str, Any]]) -> dict[str, list[Any]]:
    """Variable-length demonstrations -> ``{"x": [Tensor, ...], "label": [...], ...}`` (no padding)."""
    return {k: [it.get(k) for it in items] for k in ("x", "label", "variant", "effect", "index")}


class ConceptStreamDataModule(L.LightningDataModule):
    """One fold of the k-fold protocol (Sec. V-A, k = 5) over demonstrations.

    Args:
        features: one ``[T_i, D]`` float tensor per demonstration (e.g. ``modalities.get("visual").extract``).
        labels: the concept of each demonstration (str or int) -- the teacher's answer, never shown to the learner.
        variants: optional perceptual-variant labels; folds are stratified by ``(label, variant)``.
        effects: optional effect (label or raw effect) per demonstration, for EBCIL.
        k, fold, seed: ``k`` stratified folds dealt with ``seed``; this module serves fold ``fold``.
        order_seed: seeds the presentation order of the training stream (default: ``seed + fold``).
        test_batch_size: demonstrations per test batch.
    """

    def __init__(self, features: Sequence[torch.Tensor], labels: Sequence[Label], variants: Sequence[Any] | None = None,
                 *, effects: Sequence[Any] | None = None, k: int = 5, fold: int = 0, seed: int = 0,
                 order_seed: int | None = None, test_batch_size: int = 64) -> None:
        super().__init__()
        self.features = _check_features(features)
        n = len(self.features)
        self.labels = [_check_label(y, f"labels[{i}]") for i, y in enumerate(labels)]
        if len(self.labels) != n:
            raise ValueError(f"{n} feature sequences but {len(self.labels)} labels")
        for name, extra in (("variants", variants), ("effects", effects)):
            if extra is not None and len(extra) != n:
                raise ValueError(f"{n} feature sequences but {len(extra)} {name}")
        self.variants = None if variants is None else list(variants)
        self.effects = None if effects is None else list(effects)
        if isinstance(k, bool) or not isinstance(k, int) or k < 2:
            raise ValueError(f"k must be an int >= 2, got {k!r}")
        if isinstance(fold, bool) or not isinstance(fold, int) or not 0 <= fold < k:
            raise ValueError(f"fold must be an int in [0, {k}), got {fold!r}")
        if isinstance(test_batch_size, bool) or not isinstance(test_batch_size, int) or test_batch_size < 1:
            raise ValueError(f"test_batch_size must be a positive int, got {test_batch_size!r}")
        self.k, self.fold, self.seed, self.test_batch_size = k, fold, int(seed), test_batch_size
        self.order_seed = int(seed) + fold if order_seed is None else int(order_seed)
        strata = Dataset(Demonstration(concept=str(y), variant="" if self.variants is None else str(v), subject="")
                         for y, v in zip(self.labels, self.variants or [None] * n))
        self.folds = strata.split_kfold(k, seed=self.seed)
        f = self.folds[fold]
        self.train_indices: list[int] = [int(i) for i in np.random.default_rng(self.order_seed).permutation(f.train)]
        self.test_indices: list[int] = [int(i) for i in f.test]

    @classmethod
    def from_demonstrations(cls, demos: Sequence[Demonstration], modality: str = "visual",
                            raw: Callable[[Demonstration], Any] | None = None, **kwargs: Any) -> "ConceptStreamDataModule":
        """Features from :class:`Demonstration` objects through ``modalities.get(modality).extract``.

        ``raw`` picks the raw signal (default: ``trajectory`` for visual, ``motor`` for motor, ``audio`` for
        auditory); labels are ``demo.concept``, variants ``demo.variant``.
        """
        import modalities

        extractor = modalities.get(modality).extract
        if raw is None:
            attr = {"visual": "trajectory", "motor": "motor", "auditory": "audio"}.get(modality)
            if attr is None:
                raise ValueError(f"no default raw signal for modality {modality!r}; pass raw=")
            raw = lambda d: getattr(d, attr)  # noqa: E731
        feats = []
        for i, d in enumerate(demos):
            r = raw(d)
            if r is None:
                raise ValueError(f"demonstration {i} ({d.concept}/{d.variant}) has no raw {modality} signal")
            feats.append(extractor(r))
        return cls(feats, [d.concept for d in demos], [d.variant for d in demos], **kwargs)

    @property
    def n_features(self) -> int:
        return int(self.features[0].shape[1])

    def train_sequences(self) -> list[torch.Tensor]:
        """Training demonstrations in stream order."""
        return [self.features[i] for i in self.train_indices]

    def test_sequences(self) -> list[torch.Tensor]:
        return [self.features[i] for i in self.test_indices]

    @property
    def test_labels(self) -> list[Label]:
        return [self.labels[i] for i in self.test_indices]

    @property
    def train_labels(self) -> list[Label]:
        return [self.labels[i] for i in self.train_indices]

    def _stream(self, indices: Sequence[int]) -> DemonstrationStream:
        return DemonstrationStream(self.features, self.labels, indices, self.variants, self.effects)

    def train_dataloader(self) -> DataLoader:
        return DataLoader(self._stream(self.train_indices), batch_size=None, shuffle=False)

    def test_dataloader(self) -> DataLoader:
        return DataLoader(self._stream(self.test_indices), batch_size=self.test_batch_size, shuffle=False,
                          collate_fn=collate_demonstrations)


# ====================================================================== learning / recall helpers
def concept_keys_of(learner: ConceptLearner, teacher: SimulatedTeacher | None = None) -> dict[int, Label]:
    """Learner concept id -> concept key: the label the teacher founded it with (RBCIL), else ``concept.label``."""
    keys: dict[int, Label] = {}
    for cid, c in learner.memory.concepts.items():
        if teacher is not None and cid in teacher.founders:
            keys[cid] = teacher.founders[cid]
        elif c.label is not None:
            keys[cid] = c.label
        else:
            raise ValueError(f"concept {cid} has no label and no founder in the teacher; cannot name it")
    return keys


def predict_keys(learner: ConceptLearner, keys: Mapping[int, Label], sequences: Sequence[torch.Tensor],
                 using: str = "prototypes") -> list[Label | None]:
    """Eqs. 2-3 over ONE bank call; the winner's concept key (None when the memory holds no model)."""
    if not sequences:
        return []
    return [None if r.concept is None else keys[r.concept] for r in learner.recognize_batch(list(sequences), using=using)]


def confusion_matrix(true: Sequence[Label], predicted: Sequence[Label | None],
                     labels: Sequence[Label] | None = None) -> tuple[list[Label], np.ndarray]:
    """Counts ``[C, C + 1]``: row = true concept, column = predicted one; the last column counts
    "no concept recognised" (empty memory). ``labels`` default: true labels then predicted ones, sorted by str."""
    if labels is None:
        labels = sorted(set(true) | {p for p in predicted if p is not None}, key=str)
    labels = list(labels)
    col = {y: i for i, y in enumerate(labels)}
    m = np.zeros((len(labels), len(labels) + 1), dtype=np.int64)
    for t, p in zip(true, predicted):
        if t not in col or (p is not None and p not in col):
            raise ValueError(f"label {t if t not in col else p!r} is not in labels {labels}")
        m[col[t], len(labels) if p is None else col[p]] += 1
    return labels, m


def _observe(learner: ConceptLearner, teacher: SimulatedTeacher | None, x: torch.Tensor, label: Label,
             effect: Any = None):
    if isinstance(learner, EBCIL):
        return learner.observe(x, label if effect is None else effect)
    return learner.observe(x, teacher.judging(label))


# ====================================================================== one fold as a Lightning run
class ConceptLearningModule(L.LightningModule):
    """One incremental learning run (Alg. 1 over the training stream) and its recall test (Sec. IV-D).

    Args:
        learner: a fresh (or partly trained) :class:`RBCIL` or :class:`EBCIL`.
        teacher: RBCIL's teacher (default: a new :class:`SimulatedTeacher`); unused by EBCIL, which observes the
            batch's ``effect`` (or its ``label`` when there is none).
        using: recognition models (``"prototypes"``: the paper's choice, ``"perceptual"``, ``"prototypes+exemplars"``).
        key_of_label: maps a test item's label to the key its concept is named by (EBCIL names concepts by their
            effect labels: e.g. ``scenario2.effect_label``); default identity.

    After ``trainer.test``: :attr:`test_true`, :attr:`test_predicted`, :attr:`test_index`, :meth:`confusion`.
    :attr:`observed` holds the training sequences in the order the learner saw them.
    """

    def __init__(self, learner: ConceptLearner, teacher: SimulatedTeacher | None = None, using: str = "prototypes",
                 key_of_label: Callable[[Label], Label] | None = None) -> None:
        super().__init__()
        if not isinstance(learner, ConceptLearner):
            raise ValueError(f"learner must be an RBCIL or EBCIL, got {type(learner).__name__}")
        if isinstance(learner, RBCIL) and teacher is None:
            teacher = SimulatedTeacher()
        self.learner, self.teacher, self.using = learner, teacher, using
        self.key_of_label = key_of_label
        self.automatic_optimization = False
        self.observed: list[torch.Tensor] = []
        self.test_true: list[Label] = []
        self.test_predicted: list[Label | None] = []
        self.test_index: list[int] = []
        self.save_hyperparameters({"learner": type(learner).__name__, "using": using, **asdict(learner.config)})

    def configure_optimizers(self) -> None:
        """No optimizer: the learner updates its memory itself (Alg. 1)."""
        return None

    def setup(self, stage: str) -> None:
        if self.trainer is not None and self.trainer.world_size > 1:
            raise ValueError("a fold is ONE sequential stream and cannot be split over "
                             f"{self.trainer.world_size} processes; spread folds/settings with FoldSweepModule")

    @property
    def concept_keys(self) -> dict[int, Label]:
        return concept_keys_of(self.learner, self.teacher)

    # ---- batches ----------------------------------------------------------------------------------------
    def _check_train_batch(self, batch: Any) -> tuple[torch.Tensor, Label, Any]:
        if not isinstance(batch, Mapping) or "x" not in batch or "label" not in batch:
            raise ValueError("training batch must be a mapping with 'x' ([T, D] tensor) and 'label'; "
                             f"got {type(batch).__name__}")
        x = batch["x"]
        if isinstance(x, (list, tuple)) or (isinstance(x, torch.Tensor) and x.dim() == 3):
            raise ValueError("training_step takes ONE demonstration per batch (DataLoader batch_size=None); got a "
                             f"batch of {len(x)}")
        if not isinstance(x, torch.Tensor) or x.dim() != 2:
            raise ValueError(f"batch['x'] must be a [T, D] tensor, got {type(x).__name__} "
                             f"{tuple(x.shape) if isinstance(x, torch.Tensor) else ''}")
        return x, _check_label(batch["label"], "batch['label']"), batch.get("effect")

    def training_step(self, batch: Mapping[str, Any], batch_idx: int) -> None:
        """One Algorithm 1 cycle; logs the step record (on_step)."""
        x, label, effect = self._check_train_batch(batch)
        rec = _observe(self.learner, self.teacher, x, label, effect)
        self.observed.append(x)
        for name in ("first_reward", "n_tries", "wm_size", "ltm_size", "n_perceptual", "n_concepts"):
            self.log(f"train/{name}", float(getattr(rec, name)), on_step=True, on_epoch=False, batch_size=1)
        self.log("train/mean_first_reward", float(rec.first_reward), on_step=False, on_epoch=True, batch_size=1)
        return None

    def on_test_epoch_start(self) -> None:
        self.test_true, self.test_predicted, self.test_index = [], [], []

    def test_step(self, batch: Mapping[str, Any], batch_idx: int) -> None:
        """Eqs. 2-3 for the batch (one bank call); logs ``test/accuracy`` (epoch mean over demonstrations)."""
        if not isinstance(batch, Mapping) or "x" not in batch or "label" not in batch:
            raise ValueError("test batch must be a mapping with 'x' (list of [T, D] tensors) and 'label' (list)")
        xs, labels = batch["x"], batch["label"]
        if isinstance(xs, torch.Tensor) or not isinstance(xs, (list, tuple)) or not isinstance(labels, (list, tuple)):
            raise ValueError("test batch 'x' and 'label' must be lists (use collate_demonstrations)")
        if len(xs) != len(labels) or not xs:
            raise ValueError(f"test batch has {len(xs)} sequences and {len(labels)} labels")
        keys = self.concept_keys
        pred = predict_keys(self.learner, keys, xs, using=self.using)
        true = [self.key_of_label(y) if self.key_of_label else y for y in labels]
        self.test_true += true
        self.test_predicted += pred
        self.test_index += [int(i) for i in batch.get("index") or [-1] * len(xs)]
        acc = float(np.mean([p == t for p, t in zip(pred, true)]))
        self.log("test/accuracy", acc, on_step=False, on_epoch=True, batch_size=len(xs))

    def on_test_epoch_end(self) -> None:
        mem = self.learner.memory
        for name, v in (("n_prototypes", mem.ltm_size), ("n_perceptual", mem.n_perceptual), ("wm_size", mem.wm_size),
                        ("n_concepts", mem.n_concepts)):
            self.log(f"test/{name}", float(v), on_step=False, on_epoch=True, batch_size=1)

    def confusion(self, labels: Sequence[Label] | None = None) -> tuple[list[Label], np.ndarray]:
        """Confusion counts of the last test (see :func:`confusion_matrix`)."""
        return confusion_matrix(self.test_true, self.test_predicted, labels)

    # ---- checkpoints carry the memory --------------------------------------------------------------------
    def on_save_checkpoint(self, checkpoint: dict[str, Any]) -> None:
        buf = io.BytesIO()
        self.learner.save(buf)
        checkpoint["cimodel_learner"] = buf.getvalue()
        if self.teacher is not None:
            checkpoint["cimodel_founders"] = dict(self.teacher.founders)

    def on_load_checkpoint(self, checkpoint: dict[str, Any]) -> None:
        if "cimodel_learner" in checkpoint:
            self.learner = type(self.learner).load(io.BytesIO(checkpoint["cimodel_learner"]))
        if "cimodel_founders" in checkpoint:
            self.teacher = SimulatedTeacher(checkpoint["cimodel_founders"])


def fold_trainer(save_dir: str | os.PathLike | None = None, *, name: str = "cimodel", version: Any = None,
                 tensorboard: bool = False, **kwargs: Any) -> L.Trainer:
    """An ``L.Trainer`` for one fold: ``max_epochs=1, accelerator="cpu", devices=1``, a CSVLogger (plus a
    TensorBoardLogger with ``tensorboard=True``) under ``save_dir``, ``log_every_n_steps=1`` (one row per
    demonstration), no checkpointing. ``save_dir=None``: no logger. ``kwargs`` override any Trainer argument."""
    if save_dir is not None:
        from lightning.pytorch.loggers import CSVLogger, TensorBoardLogger

        loggers: list[Any] = [CSVLogger(save_dir, name=name, version=version)]
        if tensorboard:
            loggers.append(TensorBoardLogger(save_dir, name=name, version=version))
    else:
        loggers = []
    opts: dict[str, Any] = dict(max_epochs=1, accelerator="cpu", devices=1, logger=loggers or False,
                                log_every_n_steps=1, enable_checkpointing=False, enable_model_summary=False,
                                num_sanity_val_steps=0, limit_val_batches=0)
    opts.update(kwargs)
    return L.Trainer(**opts)


def run_fold(datamodule: ConceptStreamDataModule, learner: ConceptLearner, *, teacher: SimulatedTeacher | None = None,
             seed: int = 0, using: str = "prototypes", save_dir: str | os.PathLike | None = None,
             **trainer_kwargs: Any) -> ConceptLearningModule:
    """``L.seed_everything(seed)``, then ``trainer.fit`` + ``trainer.test`` of one fold; returns the module
    (``module.trainer.callback_metrics["test/accuracy"]``, ``module.confusion()``)."""
    L.seed_everything(seed, verbose=False)
    module = ConceptLearningModule(learner, teacher=teacher, using=using)
    trainer = fold_trainer(save_dir, **trainer_kwargs)
    trainer.fit(module, datamodule=datamodule)
    trainer.test(module, datamodule=datamodule, verbose=False)
    return module


# ====================================================================== discriminative fine-tuning
class DiscriminativeFineTuner(L.LightningModule):
    """Gradient fine-tuning of a learner's LTM prototypes on concept labels (a use of the differentiable HMM).

    The prototypes' :class:`~cimodel.hmm.GaussianHMM` are *copied* into an :class:`~cimodel.hmm.HMMBank`
    (trainable ``nn.Module``); the learner is not changed. Concept logits (eq. 2 made per frame):

    ``logit_y(x) = reduce_{lambda in q_y} log P(x | lambda) / T``, ``reduce`` = ``"max"`` (eq. 2; at step 0
    the predictions are exactly the learner's recall) or ``"logsumexp"`` (a soft max: every prototype of the
    concept gets gradient).

    Targets: the concept each training demonstration ended in (``learner.history[i].concept``, so
    ``train_sequences`` must be the learner's observations in order); demonstrations whose concept has no
    prototype are left out (counted in :attr:`n_dropped`). Loss: cross-entropy; Adam. Structural zeros of
    left-right models stay zero (masked logits); covariances are floored at each model's ``min_covar`` after
    every step. Any non-finite log-likelihood raises ``FloatingPointError``. The parameters with the lowest
    full-training-set cross-entropy seen (including the initial ones) are kept at the end of training.
    """

    def __init__(self, learner: ConceptLearner, train_sequences: Sequence[torch.Tensor], *, lr: float = 5e-2,
                 reduce: str = "max", using: str = "prototypes", batch_size: int | None = None, seed: int = 0) -> None:
        super().__init__()
        from cimodel.hmm import HMMBank

        if reduce not in ("max", "logsumexp"):
            raise ValueError(f"reduce must be 'max' or 'logsumexp', got {reduce!r}")
        if using not in ("prototypes", "perceptual"):
            raise ValueError(f"using must be 'prototypes' or 'perceptual', got {using!r}")
        if not (isinstance(lr, (int, float)) and math.isfinite(lr) and lr > 0):
            raise ValueError(f"lr must be a positive number, got {lr!r}")
        protos = [p for p in sorted(learner.memory.ltm, key=lambda p: p.id) if using == "prototypes" or p.kind == "perceptual"]
        if not protos:
            raise ValueError(f"the learner's LTM holds no {using} to fine-tune")
        seqs = list(train_sequences)
        if len(seqs) != len(learner.history):
            raise ValueError(f"{len(seqs)} training sequences but the learner observed {len(learner.history)}; pass "
                             "its observations in order")
        self.learner, self.lr, self.reduce, self.using, self.seed = learner, float(lr), reduce, using, int(seed)
        self.prototype_ids = [p.id for p in protos]
        self.bank = HMMBank([p.model.clone() for p in protos])
        self.concepts: list[int] = sorted({p.concept for p in protos})
        col = {y: c for c, y in enumerate(self.concepts)}
        member = torch.zeros(len(self.concepts), len(protos), dtype=torch.bool)
        for m, p in enumerate(protos):
            member[col[p.concept], m] = True
        self.register_buffer("membership", member)
        keep = [i for i, r in enumerate(learner.history) if r.concept in col]
        self.n_dropped = len(seqs) - len(keep)
        if not keep:
            raise ValueError("no training demonstration ended in a concept with a prototype")
        self.train_x = [learner._validate(seqs[i]) for i in keep]
        self.train_y = torch.tensor([col[learner.history[i].concept] for i in keep], dtype=torch.long)
        self.batch_size = len(keep) if batch_size is None else int(batch_size)
        self.ce_history: list[float] = []
        self._best: tuple[float, dict[str, torch.Tensor]] | None = None

    # ---- model -----------------------------------------------------------------------------------------
    def forward(self, sequences: Sequence[torch.Tensor]) -> torch.Tensor:
        """Concept logits ``[N, C]`` (columns: :attr:`concepts`)."""
        ll = self.bank.log_likelihood(list(sequences))  # [N, M]
        if not torch.isfinite(ll).all():
            raise FloatingPointError("fine-tuning: a log-likelihood became non-finite")
        T = torch.tensor([int(s.shape[0]) for s in sequences], dtype=ll.dtype, device=ll.device)
        per = (ll / T[:, None])[:, None, :].masked_fill(~self.membership[None], float("-inf"))  # [N, C, M]
        return per.amax(-1) if self.reduce == "max" else per.logsumexp(-1)

    def cross_entropy(self) -> float:
        """Mean training cross-entropy of the current parameters (no gradient)."""
        with torch.no_grad():
            logits = self(self.train_x)
            return float(F.cross_entropy(logits, self.train_y.to(logits.device)))

    @torch.no_grad()
    def predict_concepts(self, sequences: Sequence[torch.Tensor]) -> list[int]:
        """Learner concept ids by argmax of the logits."""
        seqs = [self.learner._validate(s) for s in sequences]
        return [self.concepts[int(c)] for c in self(seqs).argmax(-1)]

    def finetuned_learner(self) -> ConceptLearner:
        """A deep copy of the learner whose prototypes are the fine-tuned models (for recall/regeneration)."""
        out = copy.deepcopy(self.learner)
        for pid, m in zip(self.prototype_ids, self.bank.models):
            out.memory.ltm[pid].model = copy.deepcopy(m)
        out.memory.touch()
        return out

    # ---- Lightning ---------------------------------------------------------------------------------------
    def train_dataloader(self) -> DataLoader:
        g = torch.Generator().manual_seed(self.seed)
        return DataLoader(list(range(len(self.train_x))), batch_size=self.batch_size,
                          shuffle=self.batch_size < len(self.train_x), generator=g, collate_fn=list)

    def configure_optimizers(self) -> torch.optim.Optimizer:
        return torch.optim.Adam(self.bank.parameters(), lr=self.lr)

    def training_step(self, batch: list[int], batch_idx: int) -> torch.Tensor:
        logits = self([self.train_x[i] for i in batch])
        loss = F.cross_entropy(logits, self.train_y[batch].to(logits.device))
        self.log("finetune/ce_step", loss.detach(), on_step=True, on_epoch=False, batch_size=len(batch))
        return loss

    @torch.no_grad()
    def on_train_batch_end(self, outputs: Any, batch: Any, batch_idx: int) -> None:
        for m in self.bank.models:  # keep the covariance floor min_covar
            m.apply_covariance_floor_()

    def _remember(self) -> None:
        ce = self.cross_entropy()
        self.ce_history.append(ce)
        if self._best is None or ce < self._best[0]:
            self._best = (ce, copy.deepcopy(self.bank.state_dict()))

    def on_train_start(self) -> None:
        self.ce_history, self._best = [], None
        self._remember()

    def on_train_epoch_end(self) -> None:
        self._remember()
        self.log("finetune/ce", self.ce_history[-1], on_step=False, on_epoch=True, batch_size=len(self.train_x))

    def on_train_end(self) -> None:
        if self._best is not None:
            self.bank.load_state_dict(self._best[1])


def finetune_and_compare(learner: ConceptLearner, train: Sequence[torch.Tensor],
                         test: tuple[Sequence[torch.Tensor], Sequence[Label]], *,
                         concept_keys: Mapping[int, Label] | None = None, epochs: int = 20, lr: float = 5e-2,
                         reduce: str = "max", using: str = "prototypes", batch_size: int | None = None, seed: int = 0,
                         return_tuner: bool = False, **trainer_kwargs: Any) -> dict[str, Any]:
    """Fine-tune ``learner``'s prototypes through an ``L.Trainer`` and compare with the plain learner on ``test``.

    Args:
        learner: a trained learner (unchanged).
        train: its training observations in the order it saw them (e.g. ``ConceptLearningModule.observed``).
        test: ``(sequences, labels)`` of the test fold.
        concept_keys: learner concept id -> label (default :func:`concept_keys_of` without a teacher, i.e. the
            concepts' own labels; pass ``ConceptLearningModule.concept_keys`` for RBCIL).

    Returns ``plain_accuracy`` (eqs. 2-3 with the learner's models), ``initial_accuracy`` (the fine-tuner before
    training: equals plain with ``reduce="max"`` up to ties), ``finetuned_accuracy``, ``initial_ce``,
    ``final_ce`` (of the kept parameters), ``ce_history`` (per epoch, first = initial), ``n_prototypes``,
    ``n_train``, ``n_train_dropped``, and the settings; ``tuner`` with ``return_tuner=True``.
    """
    test_x, test_y = list(test[0]), list(test[1])
    if len(test_x) != len(test_y) or not test_x:
        raise ValueError(f"test needs as many labels as sequences (got {len(test_x)}, {len(test_y)})")
    if isinstance(epochs, bool) or not isinstance(epochs, int) or epochs < 1:
        raise ValueError(f"epochs must be a positive int, got {epochs!r}")
    keys = dict(concept_keys) if concept_keys is not None else concept_keys_of(learner)
    plain = predict_keys(learner, keys, test_x, using=using)
    tuner = DiscriminativeFineTuner(learner, train, lr=lr, reduce=reduce, using=using, batch_size=batch_size, seed=seed)
    initial = [keys[c] for c in tuner.predict_concepts(test_x)]
    opts: dict[str, Any] = dict(max_epochs=epochs, accelerator="cpu", devices=1, logger=False,
                                enable_checkpointing=False, enable_progress_bar=False, enable_model_summary=False,
                                num_sanity_val_steps=0, limit_val_batches=0, log_every_n_steps=1)
    opts.update(trainer_kwargs)
    L.Trainer(**opts).fit(tuner)
    tuned = [keys[c] for c in tuner.predict_concepts(test_x)]
    acc = lambda pred: float(np.mean([p == t for p, t in zip(pred, test_y)]))  # noqa: E731
    out: dict[str, Any] = dict(
        plain_accuracy=acc(plain), initial_accuracy=acc(initial), finetuned_accuracy=acc(tuned),
        initial_ce=tuner.ce_history[0], final_ce=tuner.cross_entropy(), ce_history=list(tuner.ce_history),
        n_prototypes=len(tuner.prototype_ids), n_train=len(tuner.train_x), n_train_dropped=tuner.n_dropped,
        reduce=reduce, epochs=epochs, lr=lr, using=using)
    if return_tuner:
        out["tuner"] = tuner
    return out


# ====================================================================== sweeps over devices / nodes
_SWEEP_FIELDS = ("accuracy", "mean_first_reward", "n_prototypes", "n_perceptual", "wm_size", "n_concepts")


@dataclass
class SweepJob:
    """One (fold, setting) run; ``learner_kwargs`` override the sweep's base learner arguments."""

    index: int
    fold: int
    setting: str
    learner_kwargs: dict[str, Any] = field(default_factory=dict)


class _RankShare(IterableDataset):
    """Jobs ``rank, rank + world, ...`` with their fold's data (an IterableDataset: no sampler injection)."""

    def __init__(self, owner: "FoldSweepDataModule", rank: int, world: int) -> None:
        self.owner, self.rank, self.world = owner, rank, world

    def __iter__(self) -> Iterator[dict[str, Any]]:
        for job in self.owner.jobs[self.rank::self.world]:
            yield self.owner.job_item(job)


class FoldSweepDataModule(L.LightningDataModule):
    """(fold, setting) jobs over the folds of one data set; each rank is served its share.

    Args:
        features, labels, variants, effects, k, seed: as :class:`ConceptStreamDataModule`.
        settings: setting name -> learner keyword overrides (e.g. ``{"rbcil": {}, "no_conceptual":
            {"conceptual_prototypes": False}}``).
        folds: folds to run (default all ``k``).
    """

    def __init__(self, features: Sequence[torch.Tensor], labels: Sequence[Label], variants: Sequence[Any] | None = None,
                 *, settings: Mapping[str, Mapping[str, Any]] | None = None, folds: Sequence[int] | None = None,
                 effects: Sequence[Any] | None = None, k: int = 5, seed: int = 0) -> None:
        super().__init__()
        settings = {"default": {}} if settings is None else {str(n): dict(kw) for n, kw in settings.items()}
        if not settings:
            raise ValueError("settings must name at least one setting")
        folds = list(range(k)) if folds is None else [int(f) for f in folds]
        self.folds = {f: ConceptStreamDataModule(features, labels, variants, effects=effects, k=k, fold=f, seed=seed)
                      for f in dict.fromkeys(folds)}
        self.jobs = [SweepJob(i, f, name, kw) for i, (f, (name, kw)) in
                     enumerate((f, s) for f in folds for s in settings.items())]

    @property
    def n_features(self) -> int:
        return next(iter(self.folds.values())).n_features

    def job_item(self, job: SweepJob) -> dict[str, Any]:
        dm = self.folds[job.fold]
        eff = dm.effects
        return {"job": job, "train_x": dm.train_sequences(), "train_labels": dm.train_labels,
                "train_effects": None if eff is None else [eff[i] for i in dm.train_indices],
                "test_x": dm.test_sequences(), "test_labels": dm.test_labels}

    def test_dataloader(self) -> DataLoader:
        rank, world = (self.trainer.global_rank, self.trainer.world_size) if self.trainer is not None else (0, 1)
        return DataLoader(_RankShare(self, rank, world), batch_size=None)


class FoldSweepModule(L.LightningModule):
    """Runs sweep jobs in ``test_step`` (``trainer.test``); results merged across ranks with ``all_gather``.

    Logs ``{setting}/fold{f}/{field}`` and ``{setting}/mean_accuracy`` (same values on every rank); writes
    ``out_dir/sweep-rank{r}.json`` with the full records when ``out_dir`` is set. :attr:`results` (on each rank)
    holds the merged per-job numbers.
    """

    def __init__(self, n_features: int, *, algorithm: str = "rbcil", learner_kwargs: Mapping[str, Any] | None = None,
                 using: str = "prototypes", out_dir: str | os.PathLike | None = None, n_jobs: int | None = None) -> None:
        super().__init__()
        if algorithm not in ("rbcil", "ebcil"):
            raise ValueError(f"algorithm must be 'rbcil' or 'ebcil', got {algorithm!r}")
        self.n_features, self.algorithm, self.using = int(n_features), algorithm, using
        self.learner_kwargs = dict(learner_kwargs or {})
        self.out_dir = None if out_dir is None else str(out_dir)
        self.n_jobs = n_jobs
        self.records: list[dict[str, Any]] = []
        self.results: list[dict[str, Any]] = []

    def configure_optimizers(self) -> None:
        return None

    def run_job(self, item: Mapping[str, Any]) -> dict[str, Any]:
        """Train a fresh learner on the job's training stream, recognise its test fold."""
        job: SweepJob = item["job"]
        klass = RBCIL if self.algorithm == "rbcil" else EBCIL
        learner = klass(self.n_features, **{**self.learner_kwargs, **job.learner_kwargs})
        teacher = SimulatedTeacher() if self.algorithm == "rbcil" else None
        effects = item.get("train_effects") or [None] * len(item["train_x"])
        recs = [_observe(learner, teacher, x, y, e) for x, y, e in zip(item["train_x"], item["train_labels"], effects)]
        keys = concept_keys_of(learner, teacher)
        pred = predict_keys(learner, keys, item["test_x"], using=self.using)
        labels, conf = confusion_matrix(item["test_labels"], pred)
        mem = learner.memory
        per_concept: dict[str, int] = {}
        for p in mem.ltm.perceptual():
            k = str(keys[p.concept])
            per_concept[k] = per_concept.get(k, 0) + 1
        return {"index": job.index, "fold": job.fold, "setting": job.setting,
                "accuracy": float(np.mean([p == t for p, t in zip(pred, item["test_labels"])])),
                "mean_first_reward": float(np.mean([r.first_reward for r in recs])),
                "first_reward": [r.first_reward for r in recs],
                "n_prototypes": mem.ltm_size, "n_perceptual": mem.n_perceptual, "wm_size": mem.wm_size,
                "n_concepts": mem.n_concepts, "perceptual_per_concept": per_concept,
                "confusion_labels": [str(y) for y in labels], "confusion": conf.tolist()}

    def on_test_epoch_start(self) -> None:
        self.records = []

    def test_step(self, batch: Mapping[str, Any], batch_idx: int) -> None:
        if not isinstance(batch, Mapping) or not isinstance(batch.get("job"), SweepJob):
            raise ValueError("FoldSweepModule.test_step expects items of FoldSweepDataModule (a 'job' SweepJob)")
        self.records.append(self.run_job(batch))

    def on_test_epoch_end(self) -> None:
        n_jobs = self.n_jobs
        if n_jobs is None:
            dm = getattr(self.trainer, "datamodule", None)
            n_jobs = len(dm.jobs) if dm is not None else 1 + max([r["index"] for r in self.records], default=-1)
        mine = torch.full((n_jobs, len(_SWEEP_FIELDS) + 1), float("nan"), dtype=torch.float64)
        for r in self.records:
            mine[r["index"]] = torch.tensor([float(r["fold"])] + [float(r[f]) for f in _SWEEP_FIELDS], dtype=torch.float64)
        gathered = self.all_gather(mine)
        if gathered.dim() == 2:
            gathered = gathered[None]
        merged = torch.nan_to_num(gathered, nan=0.0).sum(0)
        present = (~torch.isnan(gathered[..., 0])).sum(0)
        if int(present.max()) > 1:
            raise RuntimeError("a sweep job ran on more than one rank")
        settings = self._setting_names()
        self.results = []
        for j in range(n_jobs):
            if int(present[j]) == 0:
                continue
            row = {"index": j, "fold": int(merged[j, 0]), "setting": settings.get(j, "?"),
                   **{f: float(merged[j, 1 + i]) for i, f in enumerate(_SWEEP_FIELDS)}}
            self.results.append(row)
        by_setting: dict[str, list[float]] = {}
        for row in self.results:
            for f in _SWEEP_FIELDS:
                self.log(f"{row['setting']}/fold{row['fold']}/{f}", row[f], on_epoch=True, sync_dist=True, batch_size=1)
            by_setting.setdefault(row["setting"], []).append(row["accuracy"])
        for s, accs in by_setting.items():
            self.log(f"{s}/mean_accuracy", float(np.mean(accs)), on_epoch=True, sync_dist=True, batch_size=1)
        if self.out_dir is not None:
            Path(self.out_dir).mkdir(parents=True, exist_ok=True)
            path = Path(self.out_dir) / f"sweep-rank{self.global_rank}.json"
            path.write_text(json.dumps({"rank": self.global_rank, "world_size": self.trainer.world_size,
                                        "records": self.records}, indent=1))

    def _setting_names(self) -> dict[int, str]:
        dm = getattr(self.trainer, "datamodule", None)
        if dm is not None and hasattr(dm, "jobs"):
            return {j.index: j.setting for j in dm.jobs}
        return {r["index"]: r["setting"] for r in self.records}


def collect_sweep_results(out_dir: str | os.PathLike) -> list[dict[str, Any]]:
    """All ranks' records from ``out_dir/sweep-rank*.json``, sorted by job index."""
    files = sorted(Path(out_dir).glob("sweep-rank*.json"))
    if not files:
        raise ValueError(f"no sweep-rank*.json in {str(out_dir)!r}")
    recs: list[dict[str, Any]] = []
    for f in files:
        try:
            recs += json.loads(f.read_text())["records"]
        except (ValueError, KeyError) as exc:
            raise ValueError(f"cannot read sweep results {str(f)!r}: {exc}") from exc
    return sorted(recs, key=lambda r: r["index"])


def run_fold_sweep(datamodule: FoldSweepDataModule, *, algorithm: str = "rbcil",
                   learner_kwargs: Mapping[str, Any] | None = None, using: str = "prototypes",
                   devices: int = 1, num_nodes: int = 1, strategy: str = "auto", out_dir: str | os.PathLike | None = None,
                   seed: int = 0, **trainer_kwargs: Any) -> list[dict[str, Any]]:
    """Run every job of ``datamodule`` with ``L.Trainer(accelerator="cpu", devices, num_nodes, strategy)`` and
    return the full per-job records (from ``out_dir``; a temporary folder when None -- a multi-node run needs a
    shared ``out_dir``)."""
    L.seed_everything(seed, verbose=False)
    tmp = None
    if out_dir is None:
        tmp = tempfile.TemporaryDirectory(prefix="cimodel-sweep-")
        out_dir = tmp.name
    try:
        for f in Path(out_dir).glob("sweep-rank*.json"):
            f.unlink()
        module = FoldSweepModule(datamodule.n_features, algorithm=algorithm, learner_kwargs=learner_kwargs,
                                 using=using, out_dir=out_dir, n_jobs=len(datamodule.jobs))
        opts: dict[str, Any] = dict(accelerator="cpu", devices=devices, num_nodes=num_nodes, strategy=strategy,
                                    logger=False, enable_checkpointing=False, enable_model_summary=False)
        opts.update(trainer_kwargs)
        L.Trainer(**opts).test(module, datamodule=datamodule, verbose=False)
        return collect_sweep_results(out_dir)
    finally:
        if tmp is not None:
            tmp.cleanup()
