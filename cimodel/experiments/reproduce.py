"""``cimodel reproduce``: the paper's scenarios end to end on generated data and on the real data found.

Scenario 1 (Sec. V): 210 generated sign demonstrations; visual {dx, dy} and motor (robot IK) learners, 5-fold
cross-validation with and without conceptual prototypes, recognition by HMM type, batch baselines, and
multimodal fusion. With an FSDD folder the auditory modality joins (spoken digits paired with the gestures of
their concept). Scenario 2 (Sec. VI): EBCIL on 120 generated kinesthetic actions whose effects are rendered
faces (Eigenfaces) and a touch caress. With the $1 logs: the relational experiment on real stylus trajectories,
writers mixed across folds and writers left out. With a folder of one's own recordings
(:mod:`.folder`): the same protocol on them.

Every experiment is planned first (:func:`.protocol.plan_experiment`); all their tasks then run together,
spread over ``cfg.jobs`` worker processes (:mod:`.runner`), with one progress line per finished task
(:mod:`.progress`). The results do not depend on ``jobs``.
"""

from __future__ import annotations

import logging
import os
import shutil
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

import modalities
from cimodel.config import LearnerConfig
from modalities.effects import FacialOrTouchEffect
from modalities.emotion import EigenfacesClassifier, render_face

from .data import DataError, Dataset
from .dollar1 import default_dollar1_folder, load_dollar1
from .folder import load_folder
from .fsdd import default_fsdd_folder, load_fsdd, pair_with_gestures, select_paper_counts
from .progress import ProgressReporter
from .fusion_runs import run_fusion
from .protocol import ExperimentPlan, FoldResult, features_for, plan_experiment
from .report import write_metrics, write_report
from .reproduction import AUTO, ReproduceConfig, ReproduceConfigError, Reproduction
from .runner import TaskDone, run_tasks
from .scenario2 import generate_scenario2
from .signs import generate_signs

__all__ = ["ReproduceConfig", "ReproduceConfigError", "Reproduction", "reproduce", "build_effect_recognizer",
           "dollar1_dataset", "scenario1_dataset", "FinetuneTask", "resolve_real_data"]


def _settings(cfg: ReproduceConfig, modality: str) -> LearnerConfig:
    """The modality's learner settings with the run's overrides."""
    return modalities.get(modality).config(**cfg.overrides)


def build_effect_recognizer(seed: int = 0, n_per_class: int = 20, faces_dir: Path | None = None):
    """The robot's prior knowledge of effects (Sec. VI): Eigenfaces on faces it saw before and the touch-sensor
    caress recogniser. Faces are rendered with other seeds than the experiment's, or, with ``faces_dir``
    (``faces_dir/<expression>/*.png``), every other real image of each expression is used for training."""
    images, labels = [], []
    if faces_dir is not None:
        import cv2  # lazy: OpenCV is needed only to read real face images

        for sub in sorted(p for p in Path(faces_dir).iterdir() if p.is_dir()):
            for f in sorted(sub.glob("*.png"))[::2]:
                img = cv2.imread(str(f), cv2.IMREAD_GRAYSCALE)
                if img is None:
                    raise DataError(f"cannot read face image {f}")
                images.append(img)
                labels.append(sub.name)
        if not images:
            raise DataError(f"no <expression>/*.png face images under {faces_dir}")
    else:
        rng = np.random.default_rng(np.random.SeedSequence([seed, 0xFACE]))
        for expr in ("angry", "unhappy", "happy", "neutral"):
            for _ in range(n_per_class):
                images.append(render_face(expr, rng))
                labels.append(expr)
    clf = EigenfacesClassifier().fit(images, labels)
    return FacialOrTouchEffect(clf)


def dollar1_dataset(folder: Path, reps: int, speeds: tuple[str, ...], seed: int = 0) -> Dataset:
    """The $1 logs as relational concepts, ``reps`` repetitions per gesture, writer and speed (seeded pick)."""
    demos = load_dollar1(folder, speeds=speeds)
    rng = np.random.default_rng(np.random.SeedSequence([seed, 0xD011]))
    groups: dict[tuple, list] = {}
    for d in demos:
        groups.setdefault((d.variant, d.subject, d.meta.get("speed")), []).append(d)
    picked = []
    for key in sorted(groups):
        g = groups[key]
        picked.extend(g[i] for i in sorted(rng.choice(len(g), size=min(reps, len(g)), replace=False)))
    return Dataset(picked, "dollar1")


def resolve_real_data(cfg: ReproduceConfig, rep: Reproduction) -> tuple[Path | None, Path | None]:
    """The FSDD and $1 folders of the run: ``"auto"`` looks for ``../shared/data/{fsdd,dollar1_unistroke}``
    beside the checkout. What is wanted but missing goes into ``rep.skipped`` with the reason and how to add it
    (``cfg.skipped`` says why the caller left something out, e.g. ``--no-real``)."""
    rep.skipped.update(cfg.skipped)
    wants_audio = bool(cfg.scenario1) and "auditory" in cfg.scenario1
    fsdd = default_fsdd_folder() if cfg.fsdd == AUTO else cfg.fsdd
    if fsdd is None and wants_audio and "auditory" not in rep.skipped:
        where = "at ../shared/data/fsdd" if cfg.fsdd == AUTO else "given"
        rep.skipped["auditory"] = (f"no FSDD folder {where}: Scenario 1 ran without the auditory modality and "
                                   "without real-speech fusion (pass --fsdd FOLDER)")
    dollar1 = default_dollar1_folder() if cfg.dollar1 == AUTO else cfg.dollar1
    if dollar1 is None and cfg.dollar1 == AUTO and "dollar1" not in rep.skipped:
        rep.skipped["dollar1"] = ("no $1 unistroke logs at ../shared/data/dollar1_unistroke: the real-gesture "
                                  "experiment did not run (pass --dollar1 FOLDER)")
    return (None if fsdd is None else Path(fsdd)), (None if dollar1 is None else Path(dollar1))


# ====================================================================== follow-up task: fine-tuning a fold
@dataclass(frozen=True)
class FinetuneTask:
    """Discriminative fine-tuning (Lightning) of one fold's prototypes, compared with the plain learner."""

    fold: FoldResult
    train: list[torch.Tensor]
    test: list[torch.Tensor]
    epochs: int
    seed: int

    @property
    def key(self) -> tuple[str, int, str]:
        return ("finetune", self.fold.fold, "finetune")

    @property
    def label(self) -> str:
        return f"visual fold {self.fold.fold + 1}, discriminative fine-tuning"

    @property
    def weight(self) -> float:
        return 0.02 * len(self.train) * self.epochs

    def run(self) -> dict[str, Any]:
        from .finetune import finetune_and_compare  # lazy: imports lightning, needed only here

        # Lightning's banner lines (GPU/TPU available) once per fold would drown the run's own log
        logging.getLogger("lightning.pytorch").setLevel(logging.WARNING)
        logging.getLogger("lightning.fabric").setLevel(logging.WARNING)
        t = time.perf_counter()
        res = finetune_and_compare(self.fold.learner, self.train, (self.test, self.fold.test_true),
                                   concept_labels=self.fold.concept_labels, seed=self.seed, epochs=self.epochs)
        keep = ("using", "plain_accuracy", "finetuned_accuracy", "initial_ce", "final_ce", "n_prototypes", "n_exemplars")
        return {"fold": self.fold.fold, **{k: res[k] for k in keep}, "seconds": round(time.perf_counter() - t, 2)}


# ====================================================================== planning
@dataclass
class _Planned:
    """An experiment to run: where its result goes (``section``, ``key``) and what it logs when done."""

    section: str  # "experiments", "dollar1" or "folder"
    key: str
    plan: ExperimentPlan
    stage: str  # timings key


def scenario1_dataset(seed: int = 0, fsdd: Path | None = None,
                      sign_counts: dict[tuple[str, str], int] | None = None) -> Dataset:
    """Scenario 1's demonstrations (Sec. V): generated signs with their motor signals (robot IK), and with an
    FSDD folder each spoken digit paired with a gesture of its concept's variant (Sec. V-B; as many recordings
    of each digit as ``sign_counts`` has gestures of its variant)."""
    signs = generate_signs(counts=sign_counts, seed=seed, with_motor=True)
    if fsdd is None:
        return Dataset(signs, "scenario1")
    audio = select_paper_counts(load_fsdd(fsdd), counts=sign_counts, seed=seed)
    return Dataset(pair_with_gestures(audio, signs, seed=seed), "scenario1+fsdd")


def _plan_scenario1(cfg: ReproduceConfig, rep: Reproduction, fsdd: Path | None, log) -> tuple[list[_Planned], list[str]]:
    """Scenario 1 (Sec. V): the sign concepts from visual, motor, (with FSDD) auditory and registered modalities."""
    t = time.perf_counter()
    wanted = list(cfg.scenario1)
    if wanted == ["auditory"] and fsdd is None:
        raise ReproduceConfigError("the auditory modality needs an FSDD folder (--fsdd FOLDER)")
    used = [m for m in wanted if m != "auditory"]
    with_audio = fsdd is not None and "auditory" in wanted
    ds1 = scenario1_dataset(cfg.seed, fsdd if with_audio else None, cfg.sign_counts)
    if with_audio:
        used.append("auditory")
        rep.real["fsdd"] = {"folder": str(fsdd), "recordings": len(ds1), "speakers": len(ds1.subjects)}
        log(f"auditory modality: {len(ds1)} FSDD recordings of {len(ds1.subjects)} speakers from {fsdd}, "
            "paired with the generated gestures")
    elif "auditory" in rep.skipped:
        log(rep.skipped["auditory"])
    feats = {m: features_for(ds1, m) for m in used}
    motor_programs = [torch.as_tensor(d.motor) for d in ds1]  # Alg. 1 line 22: m* with Perform(m*) = x (robot IK)
    rep.timings["scenario1_data"] = time.perf_counter() - t
    planned = []
    for m in used:
        log(f"Scenario 1, {m}: {cfg.k}-fold RBCIL" + (" with and without conceptual prototypes" if cfg.compare_without_cp else "")
            + (", batch baselines" if cfg.baselines else ""))
        plan = plan_experiment(m, ds1, m, k=cfg.k, seed=cfg.seed, features=feats[m], motor_programs=motor_programs,
                               settings=_settings(cfg, m), compare_without_cp=cfg.compare_without_cp,
                               baselines=cfg.baselines)
        planned.append(_Planned("experiments", m, plan, f"scenario1_{m}"))
    return planned, used


def _plan_scenario2(cfg: ReproduceConfig, rep: Reproduction, log) -> list[_Planned]:
    """Scenario 2 (Sec. VI): EBCIL on kinesthetic actions, the concept given by the recognised effect."""
    t = time.perf_counter()
    log(f"Scenario 2: {cfg.k}-fold EBCIL on kinesthetic actions, effects recognised from faces and touch")
    ds2 = Dataset(generate_scenario2(n_per_action=cfg.scenario2_per_action, seed=cfg.seed,
                                     faces_dir=cfg.faces_dir), "scenario2")
    recognizer = build_effect_recognizer(cfg.seed, faces_dir=cfg.faces_dir)
    truth = [d.meta["effect_label"] for d in ds2]
    effect_acc = float(np.mean([recognizer(d.effect) == y for d, y in zip(ds2, truth)]))
    rep.notes.append(f"Scenario 2 effect recogniser (Eigenfaces + touch) accuracy on the {len(ds2)} effects: "
                     f"{effect_acc:.3f}" + (f" (faces from {cfg.faces_dir})" if cfg.faces_dir else " (rendered faces)"))
    plan = plan_experiment("scenario2", ds2, "motor", k=cfg.k, seed=cfg.seed, effect_recognizer=recognizer,
                           baselines=cfg.baselines, settings=_settings(cfg, "motor"))
    rep.timings["scenario2_data"] = time.perf_counter() - t
    return [_Planned("experiments", "scenario2", plan, "scenario2")]


def _plan_dollar1(cfg: ReproduceConfig, rep: Reproduction, folder: Path, log) -> list[_Planned]:
    """The $1 logs (real stylus trajectories) as relational concepts: writers mixed and writers left out."""
    t = time.perf_counter()
    ds3 = dollar1_dataset(folder, cfg.dollar1_reps, cfg.dollar1_speeds, cfg.seed)
    rep.real["dollar1"] = {"folder": str(folder), "gestures": len(ds3), "writers": len(ds3.subjects)}
    log(f"$1 unistroke logs: {len(ds3)} real stylus gestures of {len(ds3.subjects)} writers from {folder} as "
        f"{len(ds3.concept_names)} relational concepts, writers mixed and left out")
    f3 = features_for(ds3, "visual")
    rep.timings["dollar1_data"] = time.perf_counter() - t
    n_groups = min(cfg.k, len(ds3.subjects))
    common = dict(k=cfg.k, seed=cfg.seed, features=f3, settings=_settings(cfg, "visual"), compare_without_cp=False,
                  baselines=cfg.baselines)
    return [
        _Planned("dollar1", "writers_mixed", plan_experiment("dollar1 writers mixed", ds3, "visual", **common),
                 "dollar1_writers_mixed"),
        _Planned("dollar1", "writers_left_out", plan_experiment(
            "dollar1 writers left out", ds3, "visual", splits=ds3.split_by_subject(n_groups=n_groups, seed=cfg.seed),
            **common), "dollar1_writers_left_out"),
    ]


def _plan_folder(cfg: ReproduceConfig, rep: Reproduction, log) -> list[_Planned]:
    """One's own labelled recordings (:func:`.folder.load_folder`) in one registered modality."""
    t = time.perf_counter()
    modality = cfg.folder_modality
    ds = load_folder(cfg.folder, modality)
    log(f"{cfg.folder}: {len(ds)} demonstrations of {len(ds.concept_names)} concepts "
        f"({len(ds.variant_keys)} variants) in the {modality} modality; {cfg.k}-fold RBCIL")
    feats = features_for(ds, modality)
    rep.timings["folder_data"] = time.perf_counter() - t
    plan = plan_experiment(f"{ds.name} ({modality})", ds, modality, k=cfg.k, seed=cfg.seed, features=feats,
                           settings=_settings(cfg, modality), compare_without_cp=cfg.compare_without_cp,
                           baselines=cfg.baselines)
    return [_Planned("folder", modality, plan, f"folder_{modality}")]


# ====================================================================== running
def _summary_line(name: str, exp) -> str:
    s = exp.summary()
    line = f"  {name}: test accuracy {s['test_accuracy_mean']:.4f} +- {s['test_accuracy_std']:.4f}"
    if s["baselines"].get("batch_perceptual"):
        line += f" (batch perceptual {np.mean(s['baselines']['batch_perceptual']):.4f})"
    return line + f"; perceptual prototypes per fold {s['perceptual_prototypes_total_per_fold']}"


def _run_planned(planned: list[_Planned], cfg: ReproduceConfig, rep: Reproduction, progress: bool, log) -> None:
    """All tasks of all experiments (and the fine-tuning follow-ups) together; results into ``rep``."""
    tasks = [t for p in planned for t in p.plan.tasks]
    reporter = ProgressReporter(sum(t.weight for t in tasks), enabled=progress, log=log, workers=cfg.jobs)
    left = {p.plan.name: len(p.plan.tasks) for p in planned}
    seconds: dict[str, float] = {p.plan.name: 0.0 for p in planned}
    by_name = {p.plan.name: p for p in planned}
    results: dict[Any, Any] = {}
    visual = by_name.get("visual") if (cfg.finetune and cfg.scenario1) else None

    def follow_up(task: Any, result: Any) -> list[Any]:
        if visual is None or not (task.key[0] == "visual" and task.key[2] == "learn"):
            return []
        feats = visual.plan.features
        more = [FinetuneTask(result, [feats[i] for i in result.train_index], [feats[i] for i in result.test_index],
                             cfg.finetune_epochs, cfg.seed)]
        reporter.add(sum(t.weight for t in more))
        return more

    def on_done(d: TaskDone) -> None:
        reporter.task_done(d.task.label, d.task.weight, d.seconds, d.done, d.total)
        if isinstance(d.task, FinetuneTask):
            rep.timings["finetune_visual"] = rep.timings.get("finetune_visual", 0.0) + d.seconds
            return
        name = d.task.experiment
        results[d.task.key] = d.result
        seconds[name] += d.seconds
        left[name] -= 1
        if left[name] == 0:
            p = by_name[name]
            exp = p.plan.assemble(results)
            getattr(rep, p.section)[p.key] = exp
            rep.timings[p.stage] = seconds[name]
            reporter.message(_summary_line(name, exp))

    log(f"running {len(tasks)} tasks" + (f" (and {cfg.k} fine-tuning runs)" if visual is not None else "")
        + (f" in {cfg.jobs} worker processes" if cfg.jobs > 1 else " in this process"))
    t = time.perf_counter()
    try:
        done = run_tasks(tasks, jobs=cfg.jobs, on_done=on_done, follow_up=follow_up)
    finally:
        reporter.close()
    rep.timings["tasks_wall"] = time.perf_counter() - t
    rep.finetune = sorted((v for k, v in done.items() if k[0] == "finetune"), key=lambda r: r["fold"])
    # the experiments in the order they were planned (the report lists them so)
    for section in ("experiments", "dollar1", "folder"):
        d = getattr(rep, section)
        order = [p.key for p in planned if p.section == section]
        setattr(rep, section, {k: d[k] for k in order})


_OUTPUTS = ("report.md", "metrics.json", "timings.json", "figures")
"""What a run writes into its report folder; ``report.md`` and ``metrics.json`` make it look finished."""


def _open_work_folder(out: Path) -> Path:
    """Make ``out`` and a hidden work folder ``out/.partial-*`` in it: the run writes there, then publishes.

    Raises:
        ReproduceConfigError: ``out`` cannot be made or written (checked before anything is computed).
    """
    try:
        out.mkdir(parents=True, exist_ok=True)
        work = Path(tempfile.mkdtemp(prefix=".partial-", dir=out))
        (work / ".writable").write_bytes(b"")
        (work / ".writable").unlink()
    except OSError as exc:
        raise ReproduceConfigError(f"the report folder {str(out)!r} is not writable: {exc.strerror or exc}") from None
    return work


def _publish(work: Path, out: Path, rep: Reproduction) -> None:
    """Replace the previous run's outputs in ``out`` with the finished ones in ``work``.

    The old ``report.md`` and ``metrics.json`` go first and the new ones come last, so at no moment does ``out``
    look finished while holding a mix of two runs; files that are not a run's output are left alone.
    """
    for name in _OUTPUTS:
        old = out / name
        if old.is_dir() and not old.is_symlink():
            shutil.rmtree(old)
        elif old.exists() or old.is_symlink():
            old.unlink()
    for name in reversed(_OUTPUTS):  # figures, timings, then metrics.json, report.md last
        if (work / name).exists():
            os.replace(work / name, out / name)
    rep.figures = [str(out / Path(f).relative_to(work)) for f in rep.figures]
    shutil.rmtree(work)


def reproduce(cfg: ReproduceConfig, *, progress: bool = True, log: Callable[[str], None] = print) -> Reproduction:
    """Run everything and write figures, ``report.md``, ``metrics.json`` and ``timings.json`` into ``cfg.out``.

    The run checks ``cfg`` (:meth:`ReproduceConfig.check`) and that ``cfg.out`` is writable before computing,
    works in a hidden ``cfg.out/.partial-*`` folder and publishes its outputs only when everything is written: a
    run that fails or is interrupted leaves the previous run's outputs as they were and no trace of its own.

    Args:
        cfg: what to run.
        progress: one line (or a bar on a terminal) per finished task on stderr.
        log: where stage headers and results go.

    Raises:
        ReproduceConfigError: a mistake in ``cfg`` or an unwritable report folder (nothing was computed).
    """
    cfg.check()
    out = Path(cfg.out)
    work = _open_work_folder(out)
    try:
        rep = _run(cfg, work, progress, log)
        _publish(work, out, rep)
    except BaseException:
        shutil.rmtree(work, ignore_errors=True)
        raise
    return rep


def _run(cfg: ReproduceConfig, out: Path, progress: bool, log: Callable[[str], None]) -> Reproduction:
    """All of the run, written into ``out`` (the work folder)."""
    rep = Reproduction()
    t_all = time.perf_counter()
    fsdd, dollar1 = resolve_real_data(cfg, rep)
    planned: list[_Planned] = []
    s1_modalities: list[str] = []
    if cfg.scenario1:
        s1, s1_modalities = _plan_scenario1(cfg, rep, fsdd, log)
        planned += s1
    else:
        rep.skipped["scenario1"] = "not part of this run"
    if cfg.scenario2:
        planned += _plan_scenario2(cfg, rep, log)
    else:
        rep.skipped["scenario2"] = "not part of this run"
    if dollar1 is not None:
        planned += _plan_dollar1(cfg, rep, dollar1, log)
    elif "dollar1" in rep.skipped:
        log(rep.skipped["dollar1"])
    else:
        rep.skipped["dollar1"] = "not part of this run"
    if cfg.folder is not None:
        planned += _plan_folder(cfg, rep, log)
    if not cfg.finetune:
        rep.skipped["visual_finetune"] = "not asked for (--no-finetune)"
    elif "visual" not in s1_modalities:
        rep.skipped["visual_finetune"] = ("the visual modality did not run" if s1_modalities
                                          else "not part of this run")  # e.g. `run dollar1`
    if planned:
        _run_planned(planned, cfg, rep, progress, log)

    if len(s1_modalities) > 1:
        t = time.perf_counter()
        rep.fusion = run_fusion({m: rep.experiments[m] for m in s1_modalities})
        rep.timings["scenario1_fusion"] = time.perf_counter() - t
    elif cfg.scenario1:
        rep.skipped["fusion"] = "fusion needs at least two Scenario 1 modalities"

    rep.timings["total_before_report"] = time.perf_counter() - t_all
    t = time.perf_counter()
    write_report(rep, out, cfg)
    rep.timings["report"] = time.perf_counter() - t
    rep.timings["total"] = time.perf_counter() - t_all
    write_metrics(rep, out, cfg)
    return rep
