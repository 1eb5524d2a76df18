"""Discriminative fine-tuning of the models a learner recognises with (its prototypes, and its WM exemplars under
the default ``recall`` setting) through a Lightning ``Trainer`` (a use of the differentiable HMMs):
:class:`DiscriminativeFineTuner` and :func:`finetune_and_compare`, which reports it against the plain learner on
the same fold (the reproduction does this for the visual folds).
"""
from __future__ import annotations

import copy
import math
from typing import Any, Hashable, Mapping, Sequence

import lightning as L
import numpy as np
import torch
import torch.nn.functional as F
from torch.utils.data import DataLoader

from cimodel.experiments.lightning import quiet_lightning
from cimodel.experiments.protocol import concept_labels as protocol_concept_labels
from cimodel.experiments.protocol import check_learner, predict_labels
from cimodel.hmm import HMMBank
from cimodel.learners import ConceptLearner
from cimodel.memory import ModelRef
from cimodel.recall import candidates

__all__ = ["DiscriminativeFineTuner", "finetune_and_compare"]

Label = Hashable


class DiscriminativeFineTuner(L.LightningModule):
    """Gradient fine-tuning of the models a learner recognises with on concept labels (a use of the
    differentiable HMM).

    The models are those of recall mode ``using`` (:func:`cimodel.recall.candidates`; None: the learner's
    ``config.recall``): all LTM prototypes, the perceptual ones, or the LTM prototypes and the WM exemplars (the
    default setting), so that the fine-tuned models are exactly the ones recognition scores. Their
    :class:`~cimodel.hmm.GaussianHMM` are *copied* into an :class:`~cimodel.hmm.HMMBank` (trainable
    ``nn.Module``); the learner is not changed. Concept logits (eq. 2 made per frame):

    ``logit_y(x) = reduce_{lambda in q_y} log P(x | lambda) / T``, ``reduce`` = ``"max"`` (eq. 2; at step 0
    the predictions are exactly the learner's recall in that mode) or ``"logsumexp"`` (a soft max: every model of
    the concept gets gradient).

    Targets: the concept each training demonstration ended in (``learner.history[i].concept``, so
    ``train_sequences`` must be the learner's observations in order); demonstrations whose concept has no
    model are left out (counted in :attr:`n_dropped`). Loss: cross-entropy; Adam. Structural zeros of
    left-right models stay zero (masked logits); covariances are floored at each model's ``min_covar`` after
    every step. Any non-finite log-likelihood raises ``FloatingPointError``. The parameters with the lowest
    full-training-set cross-entropy seen (including the initial ones) are kept at the end of training.
    """

    def __init__(self, learner: ConceptLearner, train_sequences: Sequence[torch.Tensor], *, lr: float = 5e-2,
                 reduce: str = "max", using: str | None = None, batch_size: int | None = None, seed: int = 0) -> None:
        super().__init__()
        check_learner(learner)
        if batch_size is not None and (isinstance(batch_size, bool) or not isinstance(batch_size, int)
                                       or batch_size < 1):
            raise ValueError(f"batch_size must be a positive int or None, got {batch_size!r}")
        if reduce not in ("max", "logsumexp"):
            raise ValueError(f"reduce must be 'max' or 'logsumexp', got {reduce!r}")
        using = learner.recall_mode(using)
        if isinstance(lr, bool) or not (isinstance(lr, (int, float)) and math.isfinite(lr) and lr > 0):
            raise ValueError(f"lr must be a positive number, got {lr!r}")
        models = candidates(learner.memory, using)  # (ref, concept, model), LTM then WM
        if not models:
            raise ValueError(f"the learner's memory holds no model of recall mode {using!r} to fine-tune")
        seqs = list(train_sequences)
        if len(seqs) != len(learner.history):
            raise ValueError(f"{len(seqs)} training sequences but the learner observed {len(learner.history)}; pass "
                             "its observations in order")
        self.learner, self.lr, self.reduce, self.using, self.seed = learner, float(lr), reduce, using, int(seed)
        self.model_refs: list[ModelRef] = [ref for ref, _, _ in models]
        self.bank = HMMBank([model.clone() for _, _, model in models])
        self.concepts: list[int] = sorted({concept for _, concept, _ in models})
        col = {y: c for c, y in enumerate(self.concepts)}
        member = torch.zeros(len(self.concepts), len(models), dtype=torch.bool)
        for m, (_, concept, _) in enumerate(models):
            member[col[concept], m] = True
        self.register_buffer("membership", member)
        keep = [i for i, r in enumerate(learner.history) if r.concept in col]
        self.n_dropped = len(seqs) - len(keep)
        if not keep:
            raise ValueError("no training demonstration ended in a concept with a model to fine-tune")
        self.train_x = [learner.validate(seqs[i]) for i in keep]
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
        seqs = [self.learner.validate(s) for s in sequences]
        return [self.concepts[int(c)] for c in self(seqs).argmax(-1)]

    @property
    def n_prototypes(self) -> int:
        """LTM prototypes among the fine-tuned models (the rest are WM exemplars)."""
        return sum(ref.kind != "exemplar" for ref in self.model_refs)

    def finetuned_learner(self) -> ConceptLearner:
        """A deep copy of the learner whose prototypes (and exemplars) are the fine-tuned models (for
        recall/regeneration)."""
        out = copy.deepcopy(self.learner)
        for ref, m in zip(self.model_refs, self.bank.models):
            out.memory.model(ref).model = copy.deepcopy(m)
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
                         concept_labels: Mapping[int, Label] | None = None, epochs: int = 20, lr: float = 5e-2,
                         reduce: str = "max", using: str | None = None, batch_size: int | None = None, seed: int = 0,
                         return_tuner: bool = False, **trainer_kwargs: Any) -> dict[str, Any]:
    """Fine-tune the models ``learner`` recognises with through an ``L.Trainer`` and compare with the plain learner
    on ``test``, both in recall mode ``using`` (None: the learner's ``config.recall``).

    Args:
        learner: a trained learner (unchanged).
        train: its training observations in the order it saw them (e.g. ``ConceptLearningModule.observed``).
        test: ``(sequences, labels)`` of the test fold.
        concept_labels: learner concept id -> label (default: the concepts' own labels,
            :func:`.protocol.concept_labels` without a teacher; pass ``ConceptLearningModule.concept_labels`` or
            ``FoldResult.concept_labels`` for RBCIL).
        **trainer_kwargs: further ``L.Trainer`` options (the number of epochs is ``epochs``, not ``max_epochs``).

    Returns ``plain_accuracy`` (eqs. 2-3 with the learner's models), ``initial_accuracy`` (the fine-tuner before
    training: equals plain with ``reduce="max"`` up to ties), ``finetuned_accuracy``, ``initial_ce``,
    ``final_ce`` (of the kept parameters), ``ce_history`` (per epoch, first = initial), ``n_prototypes`` and
    ``n_exemplars`` (the fine-tuned LTM prototypes and WM exemplars), ``n_train``, ``n_train_dropped``, and the
    settings (``using``: the mode actually used); ``tuner`` with ``return_tuner=True``.
    """
    if not isinstance(test, (tuple, list)) or len(test) != 2:
        raise ValueError("test must be a (sequences, labels) pair")
    test_x, test_y = list(test[0]), list(test[1])
    if len(test_x) != len(test_y) or not test_x:
        raise ValueError(f"test needs as many labels as sequences (got {len(test_x)}, {len(test_y)})")
    if isinstance(epochs, bool) or not isinstance(epochs, int) or epochs < 1:
        raise ValueError(f"epochs must be a positive int, got {epochs!r}")
    if "max_epochs" in trainer_kwargs:  # the result reports ``epochs``: one way to set it
        raise ValueError("pass the number of epochs as epochs=..., not as the trainer's max_epochs")
    keys = dict(concept_labels) if concept_labels is not None else protocol_concept_labels(learner)
    using = learner.recall_mode(using)
    plain = predict_labels(learner, keys, test_x, using=using)
    tuner = DiscriminativeFineTuner(learner, train, lr=lr, reduce=reduce, using=using, batch_size=batch_size, seed=seed)
    initial = [keys[c] for c in tuner.predict_concepts(test_x)]
    opts: dict[str, Any] = dict(max_epochs=epochs, accelerator="cpu", devices=1, logger=False,
                                enable_checkpointing=False, enable_progress_bar=False, enable_model_summary=False,
                                num_sanity_val_steps=0, limit_val_batches=0, log_every_n_steps=1)
    opts.update(trainer_kwargs)
    quiet_lightning()
    L.Trainer(**opts).fit(tuner)
    tuned = [keys[c] for c in tuner.predict_concepts(test_x)]
    acc = lambda pred: float(np.mean([p == t for p, t in zip(pred, test_y)]))  # noqa: E731
    out: dict[str, Any] = dict(
        plain_accuracy=acc(plain), initial_accuracy=acc(initial), finetuned_accuracy=acc(tuned),
        initial_ce=tuner.ce_history[0], final_ce=tuner.cross_entropy(), ce_history=list(tuner.ce_history),
        n_prototypes=tuner.n_prototypes, n_exemplars=len(tuner.model_refs) - tuner.n_prototypes, n_train=len(tuner.train_x), n_train_dropped=tuner.n_dropped,
        reduce=reduce, epochs=epochs, lr=lr, using=using)
    if return_tuner:
        out["tuner"] = tuner
    return out
