"""The paper's evaluation protocol (Sections V and VI): k-fold cross-validation of the incremental learners.

One fold of Scenario 1 (:func:`run_rbcil_fold`): the training demonstrations are presented one at a time, in a
seeded order, to RBCIL with a simulated teacher (and, for Figs. 6a/7a/9a, to the variant without conceptual
prototypes on the same stream); the learned memory then recognises the test demonstrations with each set of
HMMs of Fig. 8 (all prototypes, perceptual only, prototypes + exemplars) and the batch baselines of Sec. V-A3
are trained on the same fold. Scenario 2 (:func:`run_ebcil_fold`) uses EBCIL with an effect recogniser.
Nothing here prints or plots; the CLI and :mod:`.report` do.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Hashable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch

from cimodel.baselines import BatchBoth, BatchConceptual, BatchPerceptual
from cimodel.learners.ebcil import EBCIL
from cimodel.learners.rbcil import RBCIL
from cimodel.learners.teachers import SimulatedTeacher
from cimodel.recall import RECALL_MODES, candidates

from .data import Dataset, Demonstration, Fold

__all__ = [
    "LearnerSettings", "settings_for", "features_for", "FoldResult", "ExperimentResult",
    "run_rbcil_fold", "run_ebcil_fold", "run_experiment", "run_fusion", "FusionResult", "PAPER_RESULTS",
]

# The paper's reported figures, shown beside ours in the report.
PAPER_RESULTS: dict[str, dict[str, Any]] = {
    "visual": {"accuracy": (0.9235, 0.0458), "table": "I", "prototypes_total": [10, 12, 11, 11, 10]},
    "motor": {"accuracy": (0.9619, 0.0213), "table": "II", "prototypes_total": [10, 11, 11, 10, 11]},
    "auditory": {"accuracy": (0.9147, 0.0391), "table": "III", "prototypes_total": [11, 12, 12, 11, 10]},
    "scenario2": {"accuracy": (1.0, 0.0), "table": "V", "prototypes_total": [8, 9, 8, 8, 9]},
}


@dataclass(frozen=True)
class LearnerSettings:
    """The paper's knobs for one modality (Sec. V-A: 10 states, K_cutoff 0.5, Num_th 3; V-B: 5 states, 0.9)."""

    n_states: int = 10
    k_cutoff: float = 0.5
    num_th: int = 3
    covariance_type: str = "diag"
    topology: str = "left-right"
    max_jump: int = 1
    min_covar: float = 1e-3

    def learner_kwargs(self) -> dict[str, Any]:
        return dict(n_states=self.n_states, k_cutoff=self.k_cutoff, num_th=self.num_th,
                    covariance_type=self.covariance_type, topology=self.topology, max_jump=self.max_jump,
                    min_covar=self.min_covar)

    def hmm_kwargs(self) -> dict[str, Any]:
        return dict(n_states=self.n_states, covariance_type=self.covariance_type, topology=self.topology,
                    max_jump=self.max_jump, min_covar=self.min_covar)


# Per-modality covariance floors (in the modality's own units): dx,dy pixels, joint radians, MFCCs.
_MIN_COVAR = {"visual": 1e-2, "motor": 1e-5, "auditory": 1e-2}


def settings_for(modality: str, **overrides: Any) -> LearnerSettings:
    """Settings from the modality registry's defaults (paper values), with ``overrides``."""
    import modalities

    d = modalities.get(modality).defaults
    base = dict(n_states=d.n_states, k_cutoff=d.k_cutoff, num_th=d.num_th, covariance_type=d.covariance_type,
                topology=d.topology, max_jump=d.max_jump, min_covar=_MIN_COVAR.get(modality, 1e-3))
    base.update(overrides)
    return LearnerSettings(**base)


def features_for(demos: Sequence[Demonstration], modality: str, **extract_kwargs: Any) -> list[torch.Tensor]:
    """Perception sequences of ``demos`` in ``modality`` through the registry's extractors (keyword arguments
    go to the extractor, e.g. ``smoothing=0`` for the visual one)."""
    import modalities

    m = modalities.get(modality)
    out = []
    for i, d in enumerate(demos):
        if modality == "visual":
            raw = d.trajectory
            ts = d.timestamps_ms
            if ts is not None and len(ts) > 2 and np.std(np.diff(ts)) > 1e-6 * max(1.0, float(np.mean(np.diff(ts)))):
                raw = np.column_stack([d.trajectory, ts])  # irregular sampling ($1 logs): resampled by the modality
        elif modality == "motor":
            raw = d.motor
        elif modality == "auditory":
            raw = d.audio if d.audio is not None else d.audio_path
        else:
            raise ValueError(f"features_for: no raw signal mapping for modality {modality!r}")
        if raw is None:
            raise ValueError(f"demonstration {i} ({d.concept}/{d.variant}) has no {modality} signal")
        out.append(m.extract(raw, **extract_kwargs))
    return out


@dataclass
class FoldResult:
    """Everything one fold produced (the learners are kept for figures; they are not serialised)."""

    fold: int
    concept_names: list[str]
    first_rewards: list[int]
    first_rewards_no_cp: list[int] | None
    wm_sizes: list[int]
    ltm_sizes: list[int]
    accuracy: dict[str, float]
    n_models: dict[str, int]
    confusion: np.ndarray
    prototypes_per_concept: dict[str, int]
    baselines: dict[str, float]
    test_true: list[str]
    test_pred: list[str]
    founders: dict[int, Hashable]
    learn_seconds: float
    learner: Any = field(default=None, repr=False)
    learner_no_cp: Any = field(default=None, repr=False)
    train_index: np.ndarray | None = field(default=None, repr=False)
    test_index: np.ndarray | None = field(default=None, repr=False)

    def summary(self) -> dict[str, Any]:
        return {
            "fold": self.fold,
            "accuracy": self.accuracy,
            "n_models": self.n_models,
            "prototypes_per_concept": self.prototypes_per_concept,
            "perceptual_prototypes": int(sum(self.prototypes_per_concept.values())),
            "baselines": self.baselines,
            "mean_first_reward": float(np.mean(self.first_rewards)),
            "mean_first_reward_no_cp": None if self.first_rewards_no_cp is None else float(np.mean(self.first_rewards_no_cp)),
            "final_wm": self.wm_sizes[-1] if self.wm_sizes else 0,
            "final_ltm": self.ltm_sizes[-1] if self.ltm_sizes else 0,
            "learn_seconds": round(self.learn_seconds, 2),
        }


@dataclass
class ExperimentResult:
    """All folds of one experiment (one modality of one scenario)."""

    name: str
    modality: str
    settings: LearnerSettings
    folds: list[FoldResult]
    dataset: Dataset | None = field(default=None, repr=False)
    features: list[torch.Tensor] | None = field(default=None, repr=False)

    @property
    def concept_names(self) -> list[str]:
        return self.folds[0].concept_names

    def accuracies(self, mode: str = "prototypes") -> np.ndarray:
        return np.array([f.accuracy[mode] for f in self.folds])

    def summary(self) -> dict[str, Any]:
        acc = self.accuracies()
        out = {
            "name": self.name,
            "modality": self.modality,
            "settings": self.settings.__dict__,
            "n_folds": len(self.folds),
            "test_accuracy_mean": float(acc.mean()),
            "test_accuracy_std": float(acc.std(ddof=1)) if len(acc) > 1 else 0.0,
            "accuracy_by_mode": {m: [f.accuracy[m] for f in self.folds] for m in self.folds[0].accuracy},
            "baselines": {b: [f.baselines[b] for f in self.folds] for b in self.folds[0].baselines},
            "prototypes_per_fold": [f.prototypes_per_concept for f in self.folds],
            "perceptual_prototypes_total_per_fold": [int(sum(f.prototypes_per_concept.values())) for f in self.folds],
            "folds": [f.summary() for f in self.folds],
        }
        return out


def _stream_order(n: int, seed: int, fold: int) -> np.ndarray:
    return np.random.default_rng(np.random.SeedSequence([seed, fold, 0x5EED])).permutation(n)


def _evaluate(learner, founders: dict[int, Hashable], test_x: list[torch.Tensor], test_y: list[str],
              names: list[str]) -> tuple[dict[str, float], dict[str, int], np.ndarray, list[str]]:
    accuracy, n_models, pred_main = {}, {}, []
    for mode in RECALL_MODES:
        recs = learner.recognize_batch(test_x, using=mode)
        pred = [founders.get(r.concept, "?") if r.concept is not None else "?" for r in recs]
        accuracy[mode] = float(np.mean([p == y for p, y in zip(pred, test_y)]))
        n_models[mode] = len(candidates(learner.memory, mode))
        if mode == "prototypes":
            pred_main = pred
    idx = {c: i for i, c in enumerate(names)}
    conf = np.zeros((len(names), len(names)))
    for y, p in zip(test_y, pred_main):
        if p in idx:
            conf[idx[y], idx[p]] += 1
    return accuracy, n_models, conf, pred_main


def _prototypes_per_concept(learner, founders: dict[int, Hashable], names: list[str]) -> dict[str, int]:
    counts = {c: 0 for c in names}
    for p in learner.memory.ltm.perceptual():
        label = founders.get(p.concept)
        if label in counts:
            counts[label] += 1
    return counts


def _baselines(settings: LearnerSettings, n_features: int, train_x, train_y, train_v, test_x, test_y,
               seed: int) -> dict[str, float]:
    out = {}
    for name, cls in (("batch_conceptual", BatchConceptual), ("batch_perceptual", BatchPerceptual),
                      ("batch_both", BatchBoth)):
        model = cls(n_features, seed=seed, **settings.hmm_kwargs()).fit(train_x, train_y, train_v)
        pred = model.predict(test_x)
        out[name] = float(np.mean([p == y for p, y in zip(pred, test_y)]))
    return out


def run_rbcil_fold(
    features: Sequence[torch.Tensor],
    dataset: Dataset,
    fold: Fold,
    settings: LearnerSettings,
    *,
    seed: int = 0,
    motor_programs: Sequence[torch.Tensor] | None = None,
    compare_without_cp: bool = True,
    baselines: bool = True,
    learner_options: dict[str, Any] | None = None,
    on_step: Callable[[int, int], None] | None = None,
) -> FoldResult:
    """One fold of Scenario 1 with RBCIL and a simulated teacher (Sec. V-A protocol)."""
    names = dataset.concept_names
    n_features = int(features[0].shape[1])
    order = fold.train[_stream_order(len(fold.train), seed, fold.index)]
    opts = dict(learner_options or {})
    t0 = time.perf_counter()
    runs = {}
    for cp in ([True, False] if compare_without_cp else [True]):
        kw = {**settings.learner_kwargs(), **opts}
        kw["conceptual_prototypes"] = cp and kw.get("conceptual_prototypes", True)
        learner = RBCIL(n_features, seed=seed + fold.index, **kw)
        teacher = SimulatedTeacher()
        for step, i in enumerate(order):
            action = None if motor_programs is None else motor_programs[i]
            learner.observe(features[i], teacher.judging(dataset[i].concept), action=action)
            if on_step is not None:
                on_step(step, len(order), "" if cp else " (no conceptual prototypes)")
        runs[cp] = (learner, teacher)
    learn_seconds = time.perf_counter() - t0
    learner, teacher = runs[True]
    test_x = [features[i] for i in fold.test]
    test_y = [dataset[i].concept for i in fold.test]
    accuracy, n_models, conf, pred = _evaluate(learner, teacher.founders, test_x, test_y, names)
    base = {}
    if baselines:
        base = _baselines(settings, n_features, [features[i] for i in order], [dataset[i].concept for i in order],
                          [dataset[i].key for i in order], test_x, test_y, seed)
    no_cp = runs.get(False)
    return FoldResult(
        fold=fold.index, concept_names=names,
        first_rewards=[r.first_reward for r in learner.history],
        first_rewards_no_cp=None if no_cp is None else [r.first_reward for r in no_cp[0].history],
        wm_sizes=[r.wm_size for r in learner.history], ltm_sizes=[r.ltm_size for r in learner.history],
        accuracy=accuracy, n_models=n_models, confusion=conf,
        prototypes_per_concept=_prototypes_per_concept(learner, teacher.founders, names),
        baselines=base, test_true=test_y, test_pred=pred, founders=dict(teacher.founders),
        learn_seconds=learn_seconds, learner=learner, learner_no_cp=None if no_cp is None else no_cp[0],
        train_index=order, test_index=fold.test,
    )


def run_ebcil_fold(
    features: Sequence[torch.Tensor],
    dataset: Dataset,
    fold: Fold,
    settings: LearnerSettings,
    effect_recognizer: Callable[[Any], Hashable | None],
    *,
    seed: int = 0,
    baselines: bool = False,
    on_step: Callable[[int, int], None] | None = None,
) -> FoldResult:
    """One fold of Scenario 2 (Sec. VI): EBCIL, the concept given by the recognised effect of each action.

    ``first_rewards`` holds the Sec. VI-A score (+1 if the demonstration was recognised correctly before
    learning). Concepts are named by the ground-truth concept of the effect label they were founded with.
    """
    names = dataset.concept_names
    label_to_name = {d.meta["effect_label"]: d.concept for d in dataset}
    n_features = int(features[0].shape[1])
    order = fold.train[_stream_order(len(fold.train), seed, fold.index)]
    learner = EBCIL(n_features, effect_recognizer=effect_recognizer, seed=seed + fold.index, **settings.learner_kwargs())
    t0 = time.perf_counter()
    skipped = 0
    for step, i in enumerate(order):
        effect = dataset[i].effect if dataset[i].effect is not None else dataset[i].meta["effect_label"]
        if effect_recognizer is not None and effect_recognizer(effect) is None:
            skipped += 1  # no recognisable effect: nothing tells the concept; the demonstration is not learnt
            continue
        learner.observe(features[i], effect, action=features[i])
        if on_step is not None:
            on_step(step, len(order))
    learn_seconds = time.perf_counter() - t0
    founders = {c.id: label_to_name.get(c.label, str(c.label)) for c in learner.memory.concepts.values()}
    test_x = [features[i] for i in fold.test]
    test_y = [dataset[i].concept for i in fold.test]
    accuracy, n_models, conf, pred = _evaluate(learner, founders, test_x, test_y, names)
    base = {}
    if baselines:
        base = _baselines(settings, n_features, [features[i] for i in order], [dataset[i].concept for i in order],
                          [dataset[i].key for i in order], test_x, test_y, seed)
    return FoldResult(
        fold=fold.index, concept_names=names, first_rewards=[r.first_reward for r in learner.history],
        first_rewards_no_cp=None, wm_sizes=[r.wm_size for r in learner.history],
        ltm_sizes=[r.ltm_size for r in learner.history], accuracy=accuracy, n_models=n_models, confusion=conf,
        prototypes_per_concept=_prototypes_per_concept(learner, founders, names), baselines=base,
        test_true=test_y, test_pred=pred, founders=founders, learn_seconds=learn_seconds, learner=learner,
        train_index=order, test_index=fold.test,
    )


def run_experiment(
    name: str,
    dataset: Dataset,
    modality: str,
    *,
    settings: LearnerSettings | None = None,
    k: int = 5,
    seed: int = 0,
    folds: Sequence[int] | None = None,
    features: Sequence[torch.Tensor] | None = None,
    motor_programs: Sequence[torch.Tensor] | None = None,
    effect_recognizer: Callable[[Any], Hashable | None] | None = None,
    compare_without_cp: bool = True,
    baselines: bool = True,
    progress: Callable[[str, int, int], None] | None = None,
    splits: Sequence[Fold] | None = None,
) -> ExperimentResult:
    """k-fold cross-validation (Sec. V-A: k = 5) of RBCIL, or of EBCIL when ``effect_recognizer`` is given.

    ``splits`` replaces the stratified k-fold split (e.g. leave-writers-out folds)."""
    settings = settings or settings_for(modality)
    feats = list(features) if features is not None else features_for(dataset, modality)
    splits = list(splits) if splits is not None else dataset.split_kfold(k, seed)
    k = len(splits)
    chosen = range(k) if folds is None else folds
    results = []
    for f in chosen:
        fold = splits[f]
        step_cb = None if progress is None else (
            lambda s, n, extra="", f=f: progress(f"{name} fold {f + 1}/{k}{extra}", s + 1, n))
        if effect_recognizer is not None:
            results.append(run_ebcil_fold(feats, dataset, fold, settings, effect_recognizer, seed=seed,
                                          baselines=baselines, on_step=step_cb))
        else:
            results.append(run_rbcil_fold(feats, dataset, fold, settings, seed=seed, motor_programs=motor_programs,
                                          compare_without_cp=compare_without_cp, baselines=baselines, on_step=step_cb))
    return ExperimentResult(name, modality, settings, results, dataset=dataset, features=feats)


@dataclass
class FusionResult:
    """Sec. V-C: per modality combination, test accuracy and eq. 26 confidence of every fold."""

    combos: list[tuple[str, ...]]
    accuracy: dict[str, list[float]]
    confidence: dict[str, list[float]]

    def summary(self) -> dict[str, Any]:
        return {
            "+".join(c): {
                "accuracy_mean": float(np.mean(self.accuracy["+".join(c)])),
                "accuracy_std": float(np.std(self.accuracy["+".join(c)], ddof=1)) if len(self.accuracy["+".join(c)]) > 1 else 0.0,
                "confidence_mean": float(np.mean(self.confidence["+".join(c)])),
                "accuracy_per_fold": self.accuracy["+".join(c)],
            }
            for c in self.combos
        }


def run_fusion(experiments: dict[str, ExperimentResult], combos: Sequence[Sequence[str]] | None = None) -> FusionResult:
    """Recognise the test demonstrations of every fold with eqs. 24-25 over modality combinations.

    The experiments must come from the same dataset and folds (they do when :func:`run_experiment` ran on
    one :class:`Dataset` with one seed): the same test demonstration is then perceived in every modality.
    """
    from itertools import combinations

    from cimodel.fusion import MultimodalRecognizer, recognition_confidence

    names = list(experiments)
    if combos is None:
        combos = [c for r in range(1, len(names) + 1) for c in combinations(names, r)]
    combos = [tuple(c) for c in combos]
    n_folds = {len(e.folds) for e in experiments.values()}
    if len(n_folds) != 1:
        raise ValueError(f"experiments have different numbers of folds: {n_folds}")
    acc: dict[str, list[float]] = {"+".join(c): [] for c in combos}
    conf: dict[str, list[float]] = {"+".join(c): [] for c in combos}
    for f in range(n_folds.pop()):
        folds = {m: experiments[m].folds[f] for m in names}
        tests = {tuple(fr.test_index.tolist()) for fr in folds.values()}
        if len(tests) != 1:
            raise ValueError(f"fold {f}: the experiments do not share their test demonstrations")
        test_idx = folds[names[0]].test_index
        truth = folds[names[0]].test_true
        for c in combos:
            rec = MultimodalRecognizer({m: folds[m].learner for m in c}, concept_keys={m: folds[m].founders for m in c})
            items = [{m: experiments[m].features[i] for m in c} for i in test_idx]
            out = rec.recognize_batch(items)
            key = "+".join(c)
            acc[key].append(float(np.mean([o.concept == y for o, y in zip(out, truth)])))
            conf[key].append(recognition_confidence(out, truth))
    return FusionResult(combos, acc, conf)
