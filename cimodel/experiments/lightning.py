"""Evaluation runs as Lightning runs: a thin Lightning face over the protocol's fold (:mod:`.protocol`).

* :class:`ConceptStreamDataModule` -- demonstrations ``[T, D]`` + concept labels (+ optional perceptual-variant
  labels for the stratification, optional effects for EBCIL); stratified k-fold with a fixed seed
  (:meth:`cimodel.experiments.data.Dataset.split_kfold`); ``train_dataloader`` streams the training fold one
  demonstration at a time in a seeded order (``batch_size=None``), ``test_dataloader`` yields the test fold in
  batches (lists of sequences).
* :class:`ConceptLearningModule` -- wraps an :class:`~cimodel.learners.rbcil.RBCIL` (teacher: a
  :class:`~cimodel.learners.teachers.SimulatedTeacher`) or an :class:`~cimodel.learners.ebcil.EBCIL` (effect
  labels). No gradients, no optimizer: ``training_step`` is one protocol step (:func:`.protocol.teach`, one
  Algorithm 1 cycle), logging ``train/first_reward``, ``train/n_tries``, ``train/wm_size``, ``train/ltm_size``,
  ``train/n_perceptual``; ``test_step`` recognises a batch with eqs. 2-3 (:func:`.protocol.predict_labels`) and
  logs ``test/accuracy``; the confusion data is kept (:func:`.protocol.confusion_matrix`).

  >>> L.seed_everything(0)
  >>> dm = ConceptStreamDataModule(features, labels, variants, k=5, fold=0, seed=0)
  >>> module = ConceptLearningModule(RBCIL(n_features=2, n_states=10))
  >>> trainer = fold_trainer("runs")          # L.Trainer(max_epochs=1, accelerator="cpu", devices=1, CSVLogger, ...)
  >>> trainer.fit(module, datamodule=dm); trainer.test(module, datamodule=dm)

Gradient fine-tuning of the prototypes is in :mod:`.finetune`; (fold, setting) sweeps over devices and nodes in
:mod:`.sweep`.
"""
from __future__ import annotations

import io
import logging
import os
import warnings
from typing import Any, Callable, Hashable, Mapping, Sequence

import lightning as L
import numpy as np
import torch
from torch.utils.data import DataLoader, Dataset as TorchDataset

import modalities
from cimodel.experiments.data import Dataset, Demonstration
from cimodel.experiments.protocol import concept_labels, confusion_matrix, features_for, predict_labels, teach
from cimodel.hmm import validate_sequences
from cimodel.learners import ConceptLearner, RBCIL, SimulatedTeacher

__all__ = [
    "DemonstrationStream", "collate_demonstrations", "ConceptStreamDataModule", "ConceptLearningModule",
    "fold_trainer", "run_trainer_fold", "check_label", "quiet_lightning",
]

Label = Hashable


class _DropAdvert(logging.Filter):
    """Drops Lightning's "try installing litlogger" tip, printed by every Trainer without a LitLogger."""

    def filter(self, record: logging.LogRecord) -> bool:
        return "litlogger" not in record.getMessage().lower()


def quiet_lightning() -> None:
    """Silence the noise of our Trainers that no Trainer option avoids (idempotent): Lightning's litlogger
    advert and its own ``LeafSpec`` deprecation warning under torch >= 2.10 (raised inside Lightning's
    ``CombinedLoader``, not by our code). Other Lightning messages stay."""
    log = logging.getLogger("lightning.pytorch.utilities.rank_zero")
    if not any(isinstance(f, _DropAdvert) for f in log.filters):
        log.addFilter(_DropAdvert())
    warnings.filterwarnings("ignore", message=r".*isinstance\(treespec, LeafSpec\).*is deprecated",
                            category=Warning)


# ====================================================================== data
def check_label(label: Any, what: str) -> Label:
    """``label`` if it is a str or int, else a ``ValueError`` naming ``what``."""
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
        self.labels = [check_label(y, f"labels[{i}]") for i, y in enumerate(labels)]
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
        """Features from :class:`Demonstration` objects in any registered modality.

        ``raw`` picks the raw signal (default: :func:`.protocol.features_for`, the signal the modality reads);
        labels are ``demo.concept``, variants ``demo.variant``.
        """
        if raw is None:
            feats = features_for(demos, modality)
        else:
            extractor = modalities.get(modality).extract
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


# ====================================================================== one fold as a Lightning run
class ConceptLearningModule(L.LightningModule):
    """One incremental learning run (Alg. 1 over the training stream) and its recall test (Sec. IV-D).

    Args:
        learner: a fresh (or partly trained) :class:`RBCIL` or :class:`EBCIL`.
        teacher: RBCIL's teacher (default: a new :class:`SimulatedTeacher`); unused by EBCIL, which observes the
            batch's ``effect`` (or its ``label`` when there is none).
        using: recognition models (``"prototypes"``: the paper's choice, ``"perceptual"``, ``"prototypes+exemplars"``);
            None (default): the learner's setting ``config.recall``.
        concept_label_of: maps a test item's label to the label its concept carries (EBCIL concepts carry the
            effect labels they were founded with: e.g. ``scenario2.effect_label``); default identity.

    After ``trainer.test``: :attr:`test_true`, :attr:`test_predicted`, :attr:`test_index`, :meth:`confusion`.
    :attr:`observed` holds the training sequences in the order the learner saw them.
    """

    def __init__(self, learner: ConceptLearner, teacher: SimulatedTeacher | None = None, using: str | None = None,
                 concept_label_of: Callable[[Label], Label] | None = None) -> None:
        super().__init__()
        if not isinstance(learner, ConceptLearner):
            raise ValueError(f"learner must be an RBCIL or EBCIL, got {type(learner).__name__}")
        if teacher is not None and not isinstance(teacher, SimulatedTeacher):
            raise TypeError(f"teacher must be a SimulatedTeacher or None, got {type(teacher).__name__}")
        if concept_label_of is not None and not callable(concept_label_of):
            raise TypeError(f"concept_label_of must be callable or None, got {type(concept_label_of).__name__}")
        if isinstance(learner, RBCIL) and teacher is None:
            teacher = SimulatedTeacher()
        self.learner, self.teacher, self.using = learner, teacher, learner.recall_mode(using)
        self.concept_label_of = concept_label_of
        self.automatic_optimization = False
        self.observed: list[torch.Tensor] = []
        self.test_true: list[Label] = []
        self.test_predicted: list[Label | None] = []
        self.test_index: list[int] = []
        self.save_hyperparameters({"learner": type(learner).__name__, "using": self.using, **learner.config.to_dict()})

    def configure_optimizers(self) -> list:
        """No optimizer: the learner updates its memory itself (Alg. 1). An empty list (not None, which
        Lightning warns about) says so."""
        return []

    def setup(self, stage: str) -> None:
        if self.trainer is not None and self.trainer.world_size > 1:
            raise ValueError("a fold is ONE sequential stream and cannot be split over "
                             f"{self.trainer.world_size} processes; spread folds/settings with FoldSweepModule")

    @property
    def concept_labels(self) -> dict[int, Label]:
        """The learner's concept id -> label map (:func:`.protocol.concept_labels`)."""
        return concept_labels(self.learner, self.teacher)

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
        return x, check_label(batch["label"], "batch['label']"), batch.get("effect")

    def training_step(self, batch: Mapping[str, Any], batch_idx: int) -> None:
        """One protocol step (:func:`.protocol.teach`); logs the step record (on_step)."""
        x, label, effect = self._check_train_batch(batch)
        rec = teach(self.learner, x, label, teacher=self.teacher, effect=effect)
        if rec is None:  # EBCIL: an effect its recogniser does not recognise is not learnt
            return None
        self.observed.append(x)
        for name in ("first_reward", "n_tries", "wm_size", "ltm_size", "n_perceptual", "n_concepts"):
            self.log(f"train/{name}", float(getattr(rec, name)), on_step=True, on_epoch=False, batch_size=1)
        self.log("train/mean_first_reward", float(rec.first_reward), on_step=False, on_epoch=True, batch_size=1)
        return None

    def on_train_end(self) -> None:
        """``LearnerConfig.consolidation="end"``: the stream is learnt, so the learner consolidates
        (:meth:`~cimodel.learners.base.ConceptLearner.consolidate`)."""
        if self.learner.config.consolidation == "end":
            self.learner.consolidate()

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
        pred = predict_labels(self.learner, self.concept_labels, xs, using=self.using)
        true = [self.concept_label_of(y) if self.concept_label_of else y for y in labels]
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
            checkpoint["cimodel_concept_labels"] = dict(self.teacher.concept_labels)

    def on_load_checkpoint(self, checkpoint: dict[str, Any]) -> None:
        if "cimodel_learner" in checkpoint:
            self.learner = type(self.learner).load(io.BytesIO(checkpoint["cimodel_learner"]))
        labels = checkpoint.get("cimodel_concept_labels", checkpoint.get("cimodel_founders"))  # (earlier key)
        if labels is not None:
            self.teacher = SimulatedTeacher(labels)


def fold_trainer(save_dir: str | os.PathLike | None = None, *, name: str = "cimodel", version: Any = None,
                 tensorboard: bool = False, **kwargs: Any) -> L.Trainer:
    """An ``L.Trainer`` for one fold: ``max_epochs=1, accelerator="cpu", devices=1``, a CSVLogger (plus a
    TensorBoardLogger with ``tensorboard=True``) under ``save_dir``, ``log_every_n_steps=1`` (one row per
    demonstration), no checkpointing. ``save_dir=None``: no logger. ``kwargs`` override any Trainer argument."""
    if save_dir is not None:
        from lightning.pytorch.loggers import CSVLogger, TensorBoardLogger  # lazy: TensorBoard is optional

        loggers: list[Any] = [CSVLogger(save_dir, name=name, version=version)]
        if tensorboard:
            loggers.append(TensorBoardLogger(save_dir, name=name, version=version))
    else:
        loggers = []
    opts: dict[str, Any] = dict(max_epochs=1, accelerator="cpu", devices=1, logger=loggers or False,
                                log_every_n_steps=1, enable_checkpointing=False, enable_model_summary=False,
                                num_sanity_val_steps=0, limit_val_batches=0)
    opts.update(kwargs)
    quiet_lightning()
    return L.Trainer(**opts)


def run_trainer_fold(datamodule: ConceptStreamDataModule, learner: ConceptLearner, *,
                     teacher: SimulatedTeacher | None = None, seed: int = 0, using: str | None = None,
                     save_dir: str | os.PathLike | None = None, **trainer_kwargs: Any) -> ConceptLearningModule:
    """``L.seed_everything(seed)``, then ``trainer.fit`` + ``trainer.test`` of one fold; returns the module
    (``module.trainer.callback_metrics["test/accuracy"]``, ``module.confusion()``)."""
    L.seed_everything(seed, verbose=False)
    module = ConceptLearningModule(learner, teacher=teacher, using=using)
    trainer = fold_trainer(save_dir, **trainer_kwargs)
    trainer.fit(module, datamodule=datamodule)
    trainer.test(module, datamodule=datamodule, verbose=False)
    return module
