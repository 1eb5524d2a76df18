"""(fold, setting) sweeps spread over devices or nodes by Lightning's own strategies and launchers.

A sweep is a Lightning *evaluation* loop (``trainer.test``): each job runs the protocol's fold
(:func:`.protocol.run_fold`) -- a fresh learner trained on its fold's stream, then recognising the test fold --
inside one ``test_step``. Evaluation loops are not wrapped in DistributedDataParallel (there is nothing to
synchronise), so a module without parameters is fine. Rank ``r`` of ``W`` takes jobs ``r, r + W, ...`` (an
``IterableDataset``, so Lightning injects no ``DistributedSampler`` and duplicates no job); the per-job numbers
are merged with ``self.all_gather`` and logged on every rank, and each rank writes its full records to
``out_dir/sweep-rank{r}.json``.

* one machine, N processes: ``run_fold_sweep(..., devices=N, strategy="ddp_spawn")`` (or ``strategy="ddp"``
  from a script guarded by ``if __name__ == "__main__":``; Lightning re-launches the script per rank);
* a cluster, M nodes x N processes: ``run_fold_sweep(..., devices=N, num_nodes=M, strategy="ddp",
  out_dir=<shared filesystem>)`` started the way Lightning expects, e.g. SLURM ``srun`` with
  ``--ntasks-per-node=N`` (SLURMEnvironment), ``torchrun --nnodes=M --nproc-per-node=N`` (TorchElasticEnvironment)
  or by hand with ``MASTER_ADDR``, ``MASTER_PORT``, ``NODE_RANK`` set on each node. ``accelerator="cpu"`` uses the
  gloo backend; GPUs buy nothing here (the HMMs are small and the learner is sequential).
"""
from __future__ import annotations

import json
import os
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Hashable, Iterator, Mapping, Sequence

import lightning as L
import numpy as np
import torch
from torch.utils.data import DataLoader, IterableDataset

from cimodel.config import check_recall_mode
from cimodel.experiments.lightning import ConceptStreamDataModule, quiet_lightning
from cimodel.experiments.protocol import run_fold
from cimodel.learners import EBCIL, RBCIL

__all__ = ["SweepJob", "FoldSweepDataModule", "FoldSweepModule", "run_fold_sweep", "collect_sweep_results"]

Label = Hashable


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
        if settings is not None:
            for n, kw in settings.items():
                if not isinstance(kw, Mapping):
                    raise TypeError(f"settings[{n!r}] must be a mapping of learner arguments, got {type(kw).__name__}")
        settings = {"default": {}} if settings is None else {str(n): dict(kw) for n, kw in settings.items()}
        if not settings:
            raise ValueError("settings must name at least one setting")
        if folds is not None:
            if isinstance(folds, str) or not folds:
                raise ValueError(f"folds must be a non-empty sequence of fold indices, got {folds!r}")
            for f in folds:
                if isinstance(f, bool) or not isinstance(f, (int, np.integer)):
                    raise ValueError(f"folds must hold int fold indices, got {f!r}")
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
                 using: str | None = None, out_dir: str | os.PathLike | None = None, n_jobs: int | None = None) -> None:
        super().__init__()
        if algorithm not in ("rbcil", "ebcil"):
            raise ValueError(f"algorithm must be 'rbcil' or 'ebcil', got {algorithm!r}")
        if using is not None:
            check_recall_mode(using)
        self.n_features, self.algorithm, self.using = int(n_features), algorithm, using
        self.learner_kwargs = dict(learner_kwargs or {})
        self.out_dir = None if out_dir is None else str(out_dir)
        self.n_jobs = n_jobs
        self.records: list[dict[str, Any]] = []
        self.results: list[dict[str, Any]] = []

    def configure_optimizers(self) -> list:
        return []  # no optimizer: each job's learner updates its own memory (an empty list, not None: no warning)

    def run_job(self, item: Mapping[str, Any]) -> dict[str, Any]:
        """Run the protocol's fold for one job: a fresh learner on the job's training stream, then its test fold."""
        job: SweepJob = item["job"]
        klass = RBCIL if self.algorithm == "rbcil" else EBCIL
        learner = klass(self.n_features, **{**self.learner_kwargs, **job.learner_kwargs})
        mode = learner.recall_mode(self.using)  # None: the job's own setting (a sweep may vary ``recall``)
        res = run_fold(learner, item["train_x"], item["train_labels"], item["test_x"], item["test_labels"],
                       train_effects=item.get("train_effects"), modes=(mode,), fold=job.fold)
        mem = learner.memory
        return {"index": job.index, "fold": job.fold, "setting": job.setting, "recall": mode,
                "accuracy": res.accuracy[mode],
                "mean_first_reward": float(np.mean(res.first_rewards)),
                "first_reward": res.first_rewards,
                "n_prototypes": mem.ltm_size, "n_perceptual": mem.n_perceptual, "wm_size": mem.wm_size,
                "n_concepts": mem.n_concepts,
                "perceptual_per_concept": {str(k): v for k, v in res.prototypes_per_concept.items()},
                "confusion_labels": [str(y) for y in res.concept_names], "confusion": res.confusion.tolist()}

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
                   learner_kwargs: Mapping[str, Any] | None = None, using: str | None = None,
                   devices: int = 1, num_nodes: int = 1, strategy: str = "auto", out_dir: str | os.PathLike | None = None,
                   seed: int = 0, **trainer_kwargs: Any) -> list[dict[str, Any]]:
    """Run every job of ``datamodule`` with ``L.Trainer(accelerator="cpu", devices, num_nodes, strategy)`` and
    return the full per-job records (from ``out_dir``; a temporary folder when None -- a multi-node run needs a
    shared ``out_dir``). ``using``: the recall mode of every job (None: each job's learner's ``config.recall``, so a
    setting may vary ``recall``); each record names it (``"recall"``)."""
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
        quiet_lightning()
        L.Trainer(**opts).test(module, datamodule=datamodule, verbose=False)
        return collect_sweep_results(out_dir)
    finally:
        if tmp is not None:
            tmp.cleanup()
