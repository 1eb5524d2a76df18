"""``cimodel reproduce``: the paper's scenarios end to end on bundled (generated) data, plus real data if present.

Scenario 1 (Sec. V): 210 generated sign demonstrations; visual {dx, dy} and motor (robot IK) learners, 5-fold
cross-validation with and without conceptual prototypes, recognition by HMM type, batch baselines, and
multimodal fusion. With an FSDD folder the auditory modality joins (spoken digits paired with the gestures of
their concept). Scenario 2 (Sec. VI): EBCIL on 120 generated kinesthetic actions whose effects are rendered
faces (Eigenfaces) and a touch caress. With the $1 logs: the relational experiment on real stylus trajectories,
writers mixed across folds and writers left out.
"""

from __future__ import annotations

import json
import logging
import os
import shutil
import tempfile
import time
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm.auto import tqdm

import modalities
from cimodel.config import LearnerConfig
from modalities.effects import FacialOrTouchEffect
from modalities.emotion import EigenfacesClassifier, render_face

from .data import DataError, Dataset
from .dollar1 import load_dollar1
from .fsdd import load_fsdd, pair_with_gestures, select_paper_counts
from .protocol import features_for, run_experiment, run_fusion
from .report import write_report
from .reproduction import ReproduceConfig, ReproduceConfigError, Reproduction
from .scenario2 import generate_scenario2
from .signs import generate_signs

__all__ = ["ReproduceConfig", "ReproduceConfigError", "Reproduction", "reproduce", "build_effect_recognizer",
           "dollar1_dataset", "scenario1_dataset"]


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


def _progress_factory(enabled: bool) -> tuple[Callable[[str, int, int], None] | None, Callable[[], None]]:
    if not enabled:
        return None, lambda: None
    state: dict[str, Any] = {"bar": None, "desc": None}

    def cb(desc: str, done: int, total: int) -> None:
        if state["desc"] != desc:
            if state["bar"] is not None:
                state["bar"].close()
            state["bar"] = tqdm(total=total, desc=desc, unit="demo", leave=False, disable=None, mininterval=1.0)
            state["desc"] = desc
        bar = state["bar"]
        bar.update(done - bar.n)

    def close() -> None:
        if state["bar"] is not None:
            state["bar"].close()
            state["bar"] = None
            state["desc"] = None

    return cb, close


def scenario1_dataset(seed: int = 0, fsdd: Path | None = None,
                      sign_counts: dict[tuple[str, str], int] | None = None) -> Dataset:
    """Scenario 1's demonstrations (Sec. V): generated signs with their motor signals (robot IK), and with an
    FSDD folder each spoken digit paired with a gesture of its concept's variant (Sec. V-B)."""
    signs = generate_signs(counts=sign_counts, seed=seed, with_motor=True)
    if fsdd is None:
        return Dataset(signs, "scenario1")
    audio = select_paper_counts(load_fsdd(fsdd), seed=seed)
    return Dataset(pair_with_gestures(audio, signs, seed=seed), "scenario1+fsdd")


def _scenario1(cfg: ReproduceConfig, rep: Reproduction, cb, close, log) -> None:
    """Scenario 1 (Sec. V): the sign concepts from visual, motor and (with FSDD) auditory perceptions."""
    # ---------------------------------------------------------------- Scenario 1 data
    t = time.perf_counter()
    wanted = list(cfg.scenario1)
    modalities_used = [m for m in ("visual", "motor") if m in wanted]
    with_audio = cfg.fsdd is not None and "auditory" in wanted
    ds1 = scenario1_dataset(cfg.seed, cfg.fsdd if with_audio else None, cfg.sign_counts)
    if with_audio:
        modalities_used.append("auditory")
        log(f"auditory modality: {len(ds1)} FSDD recordings from {cfg.fsdd}, paired with the generated gestures")
    else:
        if "auditory" in wanted:
            rep.notes.append("No FSDD folder given (--fsdd): Scenario 1 ran without the auditory modality.")
            log("no FSDD folder given: Scenario 1 runs without the auditory modality (use --fsdd FOLDER)")
    feats = {m: features_for(ds1, m) for m in modalities_used}
    motor_programs = [torch.as_tensor(d.motor) for d in ds1]  # Alg. 1 line 22: m* with Perform(m*) = x (robot IK)
    rep.timings["scenario1_data"] = time.perf_counter() - t

    # ---------------------------------------------------------------- Scenario 1 learners
    for m in modalities_used:
        t = time.perf_counter()
        log(f"Scenario 1, {m}: {cfg.k}-fold RBCIL" + (" with and without conceptual prototypes" if cfg.compare_without_cp else ""))
        rep.experiments[m] = run_experiment(
            f"{m}", ds1, m, k=cfg.k, seed=cfg.seed, features=feats[m], motor_programs=motor_programs,
            settings=_settings(cfg, m),
            compare_without_cp=cfg.compare_without_cp, baselines=cfg.baselines, progress=cb,
        )
        close()
        rep.timings[f"scenario1_{m}"] = time.perf_counter() - t
        s = rep.experiments[m].summary()
        log(f"  {m}: test accuracy {s['test_accuracy_mean']:.4f} +- {s['test_accuracy_std']:.4f}; "
            f"perceptual prototypes per fold {s['perceptual_prototypes_total_per_fold']}")
    if len(modalities_used) > 1:
        t = time.perf_counter()
        rep.fusion = run_fusion({m: rep.experiments[m] for m in modalities_used})
        rep.timings["scenario1_fusion"] = time.perf_counter() - t

    # ---------------------------------------------------------------- discriminative fine-tuning (Lightning)
    if cfg.finetune and "visual" in rep.experiments:
        t = time.perf_counter()
        try:
            from .finetune import finetune_and_compare  # lazy: imports lightning, needed only here
        except ImportError as exc:  # pragma: no cover - reported, not hidden
            rep.notes.append(f"Discriminative fine-tuning skipped: {exc}")
        else:
            exp = rep.experiments["visual"]
            # Lightning's banner lines (GPU/TPU available, tips) once per fold would drown the run's own log
            logging.getLogger("lightning.pytorch").setLevel(logging.WARNING)
            logging.getLogger("lightning.fabric").setLevel(logging.WARNING)
            warnings.filterwarnings("ignore", message=".*LeafSpec.*")
            for fr in exp.folds:
                # training targets: the concept each demonstration ended in (the learner's own records)
                train = [exp.features[i] for i in fr.train_index]
                test = ([exp.features[i] for i in fr.test_index], fr.test_true)
                res = finetune_and_compare(fr.learner, train, test, concept_labels=fr.concept_labels, seed=cfg.seed,
                                           epochs=cfg.finetune_epochs)
                keep = ("plain_accuracy", "finetuned_accuracy", "initial_ce", "final_ce", "n_prototypes")
                rep.finetune.append({"fold": fr.fold, **{k: res[k] for k in keep}})
        rep.timings["finetune_visual"] = time.perf_counter() - t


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
    cb, close = _progress_factory(progress)
    t_all = time.perf_counter()

    if cfg.scenario1:
        _scenario1(cfg, rep, cb, close, log)

    # ---------------------------------------------------------------- Scenario 2 (EBCIL)
    if cfg.scenario2:
        t = time.perf_counter()
        log(f"Scenario 2: {cfg.k}-fold EBCIL on kinesthetic actions, effects recognised from faces and touch")
        ds2 = Dataset(generate_scenario2(n_per_action=cfg.scenario2_per_action, seed=cfg.seed,
                                         faces_dir=cfg.faces_dir), "scenario2")
        recognizer = build_effect_recognizer(cfg.seed, faces_dir=cfg.faces_dir)
        truth = [d.meta["effect_label"] for d in ds2]
        effect_acc = float(np.mean([recognizer(d.effect) == y for d, y in zip(ds2, truth)]))
        rep.notes.append(f"Scenario 2 effect recogniser (Eigenfaces + touch) accuracy on the {len(ds2)} effects: "
                         f"{effect_acc:.3f}" + (f" (faces from {cfg.faces_dir})" if cfg.faces_dir else " (rendered faces)"))
        rep.experiments["scenario2"] = run_experiment(
            "scenario2", ds2, "motor", k=cfg.k, seed=cfg.seed, effect_recognizer=recognizer, baselines=cfg.baselines,
            settings=_settings(cfg, "motor"),
            progress=cb,
        )
        close()
        rep.timings["scenario2"] = time.perf_counter() - t
        s = rep.experiments["scenario2"].summary()
        log(f"  scenario2: test accuracy {s['test_accuracy_mean']:.4f} +- {s['test_accuracy_std']:.4f}")

    # ---------------------------------------------------------------- $1 unistroke logs (real data)
    if cfg.dollar1 is not None:
        t = time.perf_counter()
        ds3 = dollar1_dataset(cfg.dollar1, cfg.dollar1_reps, cfg.dollar1_speeds, cfg.seed)
        log(f"$1 unistroke logs: {len(ds3)} real stylus gestures of {len(ds3.subjects)} writers as "
            f"{len(ds3.concept_names)} relational concepts")
        f3 = features_for(ds3, "visual")
        rep.dollar1["writers_mixed"] = run_experiment(
            "dollar1 writers mixed", ds3, "visual", k=cfg.k, seed=cfg.seed, features=f3,
            settings=_settings(cfg, "visual"),
            compare_without_cp=False, baselines=cfg.baselines, progress=cb)
        close()
        n_groups = min(cfg.k, len(ds3.subjects))
        rep.dollar1["writers_left_out"] = run_experiment(
            "dollar1 writers left out", ds3, "visual", k=n_groups, seed=cfg.seed, features=f3,
            settings=_settings(cfg, "visual"),
            compare_without_cp=False, baselines=cfg.baselines, progress=cb,
            splits=ds3.split_by_subject(n_groups=n_groups, seed=cfg.seed))
        close()
        rep.timings["dollar1"] = time.perf_counter() - t
        for k_, e in rep.dollar1.items():
            s = e.summary()
            log(f"  dollar1 {k_}: test accuracy {s['test_accuracy_mean']:.4f} +- {s['test_accuracy_std']:.4f}")
    else:
        rep.notes.append("The $1 unistroke experiment did not run (add --dollar1 auto or --dollar1 FOLDER).")

    rep.timings["total_before_report"] = time.perf_counter() - t_all
    t = time.perf_counter()
    write_report(rep, out, cfg)
    rep.timings["report"] = time.perf_counter() - t
    (out / "timings.json").write_text(json.dumps({k: round(v, 2) for k, v in rep.timings.items()}, indent=2))
    return rep
