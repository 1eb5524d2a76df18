"""The paper's evaluation protocol (Sections V and VI): the one fold runner and its evaluation helper.

A fold (:func:`run_fold`): the training demonstrations are presented one at a time to a learner (RBCIL with a
simulated teacher, or EBCIL with effect labels / an effect recogniser; :func:`teach` is one step), optionally
also to the variant without conceptual prototypes on the same stream (Figs. 6a/7a/9a); the learned memory then
recognises the test demonstrations with each set of HMMs of Fig. 8 (:func:`evaluate`: accuracy, number of
models, confusion matrix, perceptual prototypes per concept). :func:`run_experiment` runs the k folds of a
:class:`Dataset` (Sec. V-A: k = 5), with the batch baselines of Sec. V-A3 on every fold; :func:`run_fusion` the
modality combinations of Sec. V-C. The Lightning modules (:mod:`.lightning`, :mod:`.sweep`) are thin faces over
these functions. Nothing here prints or plots; the CLI and :mod:`.report` do.

A learner's concepts are named by one map, ``concept_labels`` (concept id -> label): the label a simulated
teacher founded the concept with (RBCIL), else the concept's own label (EBCIL's effect label); see
:func:`concept_labels`.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Hashable, Mapping, Sequence
from dataclasses import dataclass, field
from itertools import combinations
from typing import Any

import numpy as np
import torch

import modalities
from cimodel.baselines import BatchBoth, BatchConceptual, BatchPerceptual
from cimodel.config import LearnerConfig
from cimodel.fusion import MissingRule, MultimodalRecognizer, recognition_confidence
from cimodel.learners import EBCIL, RBCIL, ConceptLearner, SimulatedTeacher, StepRecord
from cimodel.recall import RECALL_MODES, candidates

from .data import DataError, Dataset, Demonstration, Fold

__all__ = [
    "features_for", "concept_labels", "teach", "learn_stream", "predict_labels", "confusion_matrix",
    "Evaluation", "evaluate", "baseline_accuracies", "FoldResult", "ExperimentResult", "run_fold",
    "run_experiment", "run_fusion", "FusionResult", "PAPER_RESULTS", "SETTINGS_SUMMARY",
]

Label = Hashable
StepCallback = Callable[[int, int, str], None]
"""``on_step(step, n_steps, suffix)``: progress of a fold's stream (``suffix`` names the comparison run)."""

# The paper's reported figures, shown beside ours in the report.
PAPER_RESULTS: dict[str, dict[str, Any]] = {
    "visual": {"accuracy": (0.9235, 0.0458), "table": "I", "prototypes_total": [10, 12, 11, 11, 10]},
    "motor": {"accuracy": (0.9619, 0.0213), "table": "II", "prototypes_total": [10, 11, 11, 10, 11]},
    "auditory": {"accuracy": (0.9147, 0.0391), "table": "III", "prototypes_total": [11, 12, 12, 11, 10]},
    "scenario2": {"accuracy": (1.0, 0.0), "table": "V", "prototypes_total": [8, 9, 8, 8, 9]},
}

SETTINGS_SUMMARY = ("n_states", "k_cutoff", "num_th", "covariance_type", "topology", "max_jump", "min_covar")
"""The settings an experiment summary reports: the paper's knobs (Sec. V) and our HMM structure choices."""


def features_for(demos: Sequence[Demonstration], modality: str, **extract_kwargs: Any) -> list[torch.Tensor]:
    """Perception sequences of ``demos`` in ``modality`` through the registry's extractors (keyword arguments
    go to the extractor, e.g. ``smoothing=0`` for the visual one).

    Raises:
        DataError: the extractor refused a demonstration's signal (naming it).
    """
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
        try:
            out.append(m.extract(raw, **extract_kwargs))
        except ValueError as exc:  # the extractor refused this recording (silent, too short, out of range...)
            raise DataError(f"demonstration {i} ({d.audio_path or f'{d.concept}/{d.variant}'}): {exc}") from None
    return out


# ====================================================================== one step, one stream
def concept_labels(learner: ConceptLearner, teacher: SimulatedTeacher | None = None) -> dict[int, Label]:
    """Learner concept id -> label: the label ``teacher`` founded it with (RBCIL), else the concept's own label.

    Raises:
        ValueError: a concept has neither.
    """
    own = learner.memory.concept_labels
    taught = {} if teacher is None else teacher.concept_labels
    out: dict[int, Label] = {}
    for cid in learner.memory.concepts:
        if cid in taught:
            out[cid] = taught[cid]
        elif cid in own:
            out[cid] = own[cid]
        else:
            raise ValueError(f"concept {cid} has no label and no founder in the teacher; cannot name it")
    return out


def teach(learner: ConceptLearner, x: torch.Tensor, label: Label, *, teacher: SimulatedTeacher | None = None,
          effect: Any = None, action: torch.Tensor | None = None) -> StepRecord | None:
    """One learning step on demonstration ``x`` of concept ``label``.

    RBCIL observes with ``teacher.judging(label)``. EBCIL observes ``effect`` (``label`` itself when None); a raw
    effect its recogniser does not recognise (``None``) tells nothing about the concept and is not learnt.

    Returns:
        The step's record, or None for a demonstration EBCIL did not learn.
    """
    if isinstance(learner, EBCIL):
        effect = label if effect is None else effect
        if learner.effect_recognizer is not None and learner.effect_recognizer(effect) is None:
            return None
        return learner.observe(x, effect, action=action)
    if teacher is None:
        raise ValueError("an RBCIL learner needs a teacher (e.g. SimulatedTeacher())")
    return learner.observe(x, teacher.judging(label), action=action)


def learn_stream(learner: ConceptLearner, sequences: Sequence[torch.Tensor], labels: Sequence[Label], *,
                 teacher: SimulatedTeacher | None = None, effects: Sequence[Any] | None = None,
                 actions: Sequence[torch.Tensor] | None = None,
                 on_step: Callable[[int, int], None] | None = None) -> list[StepRecord]:
    """:func:`teach` every demonstration in order; returns the records of the steps that were learnt."""
    n = len(sequences)
    records = []
    for step, (x, y) in enumerate(zip(sequences, labels)):
        rec = teach(learner, x, y, teacher=teacher, effect=None if effects is None else effects[step],
                    action=None if actions is None else actions[step])
        if rec is not None:
            records.append(rec)
        if on_step is not None:
            on_step(step, n)
    return records


# ====================================================================== evaluation
def predict_labels(learner: ConceptLearner, labels: Mapping[int, Label], sequences: Sequence[torch.Tensor],
                   using: str = "prototypes") -> list[Label | None]:
    """Eqs. 2-3 over ONE bank call; the winner's concept label (None when the memory holds no model)."""
    if not sequences:
        return []
    return [None if r.concept is None else labels[r.concept]
            for r in learner.recognize_batch(list(sequences), using=using)]


def confusion_matrix(true: Sequence[Label], predicted: Sequence[Label | None],
                     labels: Sequence[Label] | None = None) -> tuple[list[Label], np.ndarray]:
    """Counts ``[C, C + 1]``: row = true concept, column = recognised one; the last column counts
    "no concept recognised" (empty memory). ``labels`` default: true labels then predicted ones, sorted by str.

    Raises:
        ValueError: a label that is not in ``labels``.
    """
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


@dataclass
class Evaluation:
    """Recall of a learned memory on test demonstrations (Sec. IV-D, Fig. 8).

    Attributes:
        accuracy: test accuracy per recognition mode.
        n_models: HMMs each mode recognises with.
        predicted: recognised labels per mode (None: no concept).
        labels: the label order of ``confusion`` and ``prototypes_per_concept``.
        confusion: :func:`confusion_matrix` counts of the first mode.
        prototypes_per_concept: perceptual prototypes of each label's concept.
    """

    accuracy: dict[str, float]
    n_models: dict[str, int]
    predicted: dict[str, list[Label | None]]
    labels: list[Label]
    confusion: np.ndarray
    prototypes_per_concept: dict[Label, int]


def evaluate(learner: ConceptLearner, labels_of: Mapping[int, Label], test_x: Sequence[torch.Tensor],
             test_y: Sequence[Label], *, labels: Sequence[Label] | None = None,
             modes: Sequence[str] = RECALL_MODES) -> Evaluation:
    """Recognise ``test_x`` with every mode in ``modes`` (eqs. 2-3, one bank call each) and score it.

    Args:
        learner: the trained learner.
        labels_of: its ``concept_labels`` map.
        test_x, test_y: test demonstrations and their true labels.
        labels: label order of the confusion matrix and prototype counts (default: all true, known and
            recognised labels, sorted by str); recognised labels outside it are appended.
        modes: recognition modes, the first one for the confusion matrix.
    """
    accuracy, n_models, predicted = {}, {}, {}
    for mode in modes:
        pred = predict_labels(learner, labels_of, test_x, using=mode)
        predicted[mode] = pred
        accuracy[mode] = float(np.mean([p == y for p, y in zip(pred, test_y)]))
        n_models[mode] = len(candidates(learner.memory, mode))
    main = predicted[modes[0]]
    if labels is None:
        labels = sorted(set(test_y) | set(labels_of.values()) | {p for p in main if p is not None}, key=str)
    labels = list(labels)
    labels += sorted({p for p in main if p is not None and p not in labels}, key=str)
    _, conf = confusion_matrix(test_y, main, labels)
    counts = {c: 0 for c in labels}
    for p in learner.memory.ltm.perceptual():
        label = labels_of.get(p.concept)
        if label in counts:
            counts[label] += 1
    return Evaluation(accuracy, n_models, predicted, labels, conf, counts)


def baseline_accuracies(config: LearnerConfig, train_x: Sequence[torch.Tensor], train_y: Sequence[Label],
                        train_variants: Sequence[Hashable], test_x: Sequence[torch.Tensor],
                        test_y: Sequence[Label]) -> dict[str, float]:
    """Test accuracy of the three batch baselines of Sec. V-A3 trained with ``config`` on the training fold."""
    out = {}
    for name, cls in (("batch_conceptual", BatchConceptual), ("batch_perceptual", BatchPerceptual),
                      ("batch_both", BatchBoth)):
        pred = cls(config).fit(train_x, train_y, train_variants).predict(test_x)
        out[name] = float(np.mean([p == y for p, y in zip(pred, test_y)]))
    return out


# ====================================================================== the fold runner
@dataclass
class FoldResult:
    """Everything one fold produced (the learners are kept for figures; they are not serialised)."""

    fold: int
    concept_names: list[Label]
    first_rewards: list[int]
    first_rewards_no_cp: list[int] | None
    wm_sizes: list[int]
    ltm_sizes: list[int]
    accuracy: dict[str, float]
    n_models: dict[str, int]
    confusion: np.ndarray
    prototypes_per_concept: dict[Label, int]
    baselines: dict[str, float]
    test_true: list[Label]
    test_pred: list[Label | None]
    concept_labels: dict[int, Label]
    learn_seconds: float
    learner: Any = field(default=None, repr=False)
    learner_no_cp: Any = field(default=None, repr=False)
    train_index: np.ndarray | None = field(default=None, repr=False)
    test_index: np.ndarray | None = field(default=None, repr=False)
    records: list[StepRecord] = field(default_factory=list, repr=False)

    def summary(self) -> dict[str, Any]:
        """The fold's numbers as plain values (``metrics.json``)."""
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


def run_fold(
    learner: ConceptLearner,
    train_x: Sequence[torch.Tensor],
    train_labels: Sequence[Label],
    test_x: Sequence[torch.Tensor],
    test_labels: Sequence[Label],
    *,
    teacher: SimulatedTeacher | None = None,
    train_effects: Sequence[Any] | None = None,
    train_actions: Sequence[torch.Tensor] | None = None,
    labels: Sequence[Label] | None = None,
    relabel: Callable[[Label], Label] | None = None,
    learner_no_cp: ConceptLearner | None = None,
    modes: Sequence[str] = RECALL_MODES,
    fold: int = 0,
    on_step: StepCallback | None = None,
    train_index: np.ndarray | None = None,
    test_index: np.ndarray | None = None,
) -> FoldResult:
    """One fold of the protocol: learn the training stream in order, then recognise the test fold.

    Args:
        learner: a fresh (or partly trained) RBCIL or EBCIL; it learns the stream.
        train_x, train_labels: the training stream in presentation order and each demonstration's concept.
        test_x, test_labels: the test fold.
        teacher: RBCIL's teacher (default: a new :class:`SimulatedTeacher`).
        train_effects: EBCIL's effect per training demonstration (default: its label).
        train_actions: motor programs m* per training demonstration (Alg. 1 line 22).
        labels: label order of the confusion matrix and prototype counts (see :func:`evaluate`).
        relabel: maps the learner's concept labels to test labels (e.g. EBCIL effect label -> concept name).
        learner_no_cp: a second learner (the variant without conceptual prototypes) taught the same stream
            by its own simulated teacher; only its first rewards are kept.
        modes: recognition modes to evaluate (the first one gives the confusion matrix).
        fold, train_index, test_index: kept in the result.
        on_step: progress callback.

    Returns:
        The :class:`FoldResult` (``baselines`` empty: see :func:`baseline_accuracies`).
    """
    rbcil = isinstance(learner, RBCIL)
    if rbcil and teacher is None:
        teacher = SimulatedTeacher()
    t0 = time.perf_counter()
    step_cb = None if on_step is None else (lambda s, n: on_step(s, n, ""))
    records = learn_stream(learner, train_x, train_labels, teacher=teacher, effects=train_effects,
                           actions=train_actions, on_step=step_cb)
    no_cp_records = None
    if learner_no_cp is not None:
        step_cb = None if on_step is None else (lambda s, n: on_step(s, n, " (no conceptual prototypes)"))
        no_cp_records = learn_stream(learner_no_cp, train_x, train_labels,
                                     teacher=SimulatedTeacher() if isinstance(learner_no_cp, RBCIL) else None,
                                     effects=train_effects, actions=train_actions, on_step=step_cb)
    learn_seconds = time.perf_counter() - t0
    names = concept_labels(learner, teacher)
    if relabel is not None:
        names = {cid: relabel(lab) for cid, lab in names.items()}
    ev = evaluate(learner, names, test_x, test_labels, labels=labels, modes=modes)
    return FoldResult(
        fold=fold, concept_names=ev.labels, first_rewards=[r.first_reward for r in records],
        first_rewards_no_cp=None if no_cp_records is None else [r.first_reward for r in no_cp_records],
        wm_sizes=[r.wm_size for r in records], ltm_sizes=[r.ltm_size for r in records],
        accuracy=ev.accuracy, n_models=ev.n_models, confusion=ev.confusion,
        prototypes_per_concept=ev.prototypes_per_concept, baselines={}, test_true=list(test_labels),
        test_pred=ev.predicted[modes[0]], concept_labels=names, learn_seconds=learn_seconds, learner=learner,
        learner_no_cp=learner_no_cp, train_index=train_index, test_index=test_index, records=records,
    )


# ====================================================================== k folds of a data set
@dataclass
class ExperimentResult:
    """All folds of one experiment (one modality of one scenario)."""

    name: str
    modality: str
    settings: LearnerConfig
    folds: list[FoldResult]
    dataset: Dataset | None = field(default=None, repr=False)
    features: list[torch.Tensor] | None = field(default=None, repr=False)

    @property
    def concept_names(self) -> list[Label]:
        return self.folds[0].concept_names

    def accuracies(self, mode: str = "prototypes") -> np.ndarray:
        return np.array([f.accuracy[mode] for f in self.folds])

    def summary(self) -> dict[str, Any]:
        """Mean / std accuracy, accuracy by mode, baselines and prototype counts of every fold."""
        acc = self.accuracies()
        return {
            "name": self.name,
            "modality": self.modality,
            "settings": {k: getattr(self.settings, k) for k in SETTINGS_SUMMARY},
            "n_folds": len(self.folds),
            "test_accuracy_mean": float(acc.mean()),
            "test_accuracy_std": float(acc.std(ddof=1)) if len(acc) > 1 else 0.0,
            "accuracy_by_mode": {m: [f.accuracy[m] for f in self.folds] for m in self.folds[0].accuracy},
            "baselines": {b: [f.baselines[b] for f in self.folds] for b in self.folds[0].baselines},
            "prototypes_per_fold": [f.prototypes_per_concept for f in self.folds],
            "perceptual_prototypes_total_per_fold": [int(sum(f.prototypes_per_concept.values())) for f in self.folds],
            "folds": [f.summary() for f in self.folds],
        }


def _stream_order(n: int, seed: int, fold: int) -> np.ndarray:
    return np.random.default_rng(np.random.SeedSequence([seed, fold, 0x5EED])).permutation(n)


def _dataset_fold(features: Sequence[torch.Tensor], dataset: Dataset, fold: Fold, config: LearnerConfig, *,
                  seed: int, effect_recognizer: Callable[[Any], Hashable | None] | None,
                  motor_programs: Sequence[torch.Tensor] | None, compare_without_cp: bool, baselines: bool,
                  on_step: StepCallback | None) -> FoldResult:
    """One fold of a :class:`Dataset`: seeded stream order, learners seeded ``seed + fold``, baselines."""
    order = fold.train[_stream_order(len(fold.train), seed, fold.index)]
    cfg = config.replace(seed=seed + fold.index)
    train_x = [features[i] for i in order]
    train_y = [dataset[i].concept for i in order]
    kw: dict[str, Any] = {}
    if effect_recognizer is None:  # Scenario 1: RBCIL, a simulated teacher (Sec. V-A)
        learner = RBCIL(cfg)
        if compare_without_cp:
            kw["learner_no_cp"] = RBCIL(cfg.replace(conceptual_prototypes=False))
        if motor_programs is not None:
            kw["train_actions"] = [motor_programs[i] for i in order]
    else:  # Scenario 2: EBCIL, the concept given by the recognised effect (Sec. VI)
        learner = EBCIL(cfg, effect_recognizer=effect_recognizer)
        kw["train_effects"] = [d.effect if d.effect is not None else d.meta["effect_label"]
                               for d in (dataset[i] for i in order)]
        kw["train_actions"] = train_x  # kinesthetic teaching: the demonstration is the motor program
        name_of_effect = {d.meta["effect_label"]: d.concept for d in dataset}
        kw["relabel"] = lambda label: name_of_effect.get(label, str(label))
    result = run_fold(learner, train_x, train_y, [features[i] for i in fold.test],
                      [dataset[i].concept for i in fold.test], labels=dataset.concept_names, fold=fold.index,
                      on_step=on_step, train_index=order, test_index=fold.test, **kw)
    if baselines:
        result.baselines = baseline_accuracies(config.replace(seed=seed), train_x, train_y,
                                               [dataset[i].key for i in order], [features[i] for i in fold.test],
                                               result.test_true)
    return result


def run_experiment(
    name: str,
    dataset: Dataset,
    modality: str,
    *,
    settings: LearnerConfig | None = None,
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

    Args:
        name, dataset, modality: the experiment, its demonstrations and the modality they are perceived in.
        settings: the learners' settings (default: ``modalities.get(modality).config()``); the learner of
            fold f is seeded ``seed + f``, the baselines ``seed``.
        k, seed, folds: stratified k-fold split dealt with ``seed``; ``folds`` picks some of them.
        features: precomputed perception sequences (default: :func:`features_for`).
        motor_programs: m* per demonstration, stored with new concepts (Alg. 1 line 22).
        effect_recognizer: raw effect -> effect label (EBCIL, Scenario 2).
        compare_without_cp: also run RBCIL without conceptual prototypes on the same stream.
        baselines: train the batch baselines of Sec. V-A3 on every fold.
        progress: ``progress(description, done, total)``.
        splits: replaces the stratified k-fold split (e.g. leave-writers-out folds).

    Raises:
        ValueError: the features' dimension differs from ``settings.n_features``.
    """
    settings = settings or modalities.get(modality).config()
    feats = list(features) if features is not None else features_for(dataset, modality)
    if feats and int(feats[0].shape[1]) != settings.n_features:
        raise ValueError(f"{name}: the features have dimension {int(feats[0].shape[1])} but the settings say "
                         f"n_features={settings.n_features}")
    splits = list(splits) if splits is not None else dataset.split_kfold(k, seed)
    k = len(splits)
    results = []
    for f in (range(k) if folds is None else folds):
        step_cb = None if progress is None else (
            lambda s, n, extra="", f=f: progress(f"{name} fold {f + 1}/{k}{extra}", s + 1, n))
        results.append(_dataset_fold(feats, dataset, splits[f], settings, seed=seed,
                                     effect_recognizer=effect_recognizer, motor_programs=motor_programs,
                                     compare_without_cp=compare_without_cp and effect_recognizer is None,
                                     baselines=baselines, on_step=step_cb))
    return ExperimentResult(name, modality, settings, results, dataset=dataset, features=feats)


# ====================================================================== fusion over modalities (Sec. V-C)
@dataclass
class FusionResult:
    """Sec. V-C: per modality combination, test accuracy and eq. 26 confidence of every fold."""

    combos: list[tuple[str, ...]]
    accuracy: dict[str, list[float]]
    confidence: dict[str, list[float]]

    def summary(self) -> dict[str, Any]:
        """Mean / std accuracy and mean confidence per combination."""
        out = {}
        for c in self.combos:
            acc = self.accuracy["+".join(c)]
            out["+".join(c)] = {
                "accuracy_mean": float(np.mean(acc)),
                "accuracy_std": float(np.std(acc, ddof=1)) if len(acc) > 1 else 0.0,
                "confidence_mean": float(np.mean(self.confidence["+".join(c)])),
                "accuracy_per_fold": acc,
            }
        return out


def run_fusion(experiments: dict[str, ExperimentResult], combos: Sequence[Sequence[str]] | None = None, *,
               using: str = "prototypes", missing: MissingRule = "worst") -> FusionResult:
    """Recognise the test demonstrations of every fold with eqs. 24-25 over modality combinations.

    The experiments must come from the same dataset and folds (they do when :func:`run_experiment` ran on
    one :class:`Dataset` with one seed): the same test demonstration is then perceived in every modality.
    ``using`` and ``missing`` are :class:`~cimodel.fusion.MultimodalRecognizer`'s.
    """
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
            rec = MultimodalRecognizer({m: folds[m].learner for m in c},
                                       concept_labels={m: folds[m].concept_labels for m in c}, using=using,
                                       missing=missing)
            out = rec.recognize_batch([{m: experiments[m].features[i] for m in c} for i in test_idx])
            key = "+".join(c)
            acc[key].append(float(np.mean([o.concept == y for o, y in zip(out, truth)])))
            conf[key].append(recognition_confidence(out, truth))
    return FusionResult(combos, acc, conf)
