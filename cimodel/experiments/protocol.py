"""The paper's evaluation protocol (Sections V and VI): the one fold runner and its evaluation helper.

A fold (:func:`run_fold`): the training demonstrations are presented one at a time to a learner (RBCIL with a
simulated teacher, or EBCIL with effect labels / an effect recogniser; :func:`teach` is one step), optionally
also to the variant without conceptual prototypes on the same stream (Figs. 6a/7a/9a); the learned memory then
recognises the test demonstrations with each set of HMMs of Fig. 8 (:func:`evaluate`: accuracy, number of
models, confusion matrix, perceptual prototypes per concept). :func:`run_experiment` runs the k folds of a
:class:`Dataset` (Sec. V-A: k = 5), with the batch baselines of Sec. V-A3 on every fold; :func:`~.fusion_runs.run_fusion`
the modality combinations of Sec. V-C. The Lightning modules (:mod:`.lightning`, :mod:`.sweep`) are thin faces over
these functions. Nothing here prints or plots; the CLI and :mod:`.report` do.

A learner's concepts are named by one map, ``concept_labels`` (concept id -> label): the label a simulated
teacher founded the concept with (RBCIL), else the concept's own label (EBCIL's effect label); see
:func:`concept_labels`.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Hashable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch

import modalities
from cimodel.baselines import BatchBoth, BatchConceptual, BatchPerceptual
from cimodel.config import LearnerConfig, check_recall_mode
from cimodel.learners import EBCIL, RBCIL, ConceptLearner, SimulatedTeacher, StepRecord
from cimodel.recall import RECALL_MODES, RecallMode, candidates

from .data import DataError, Dataset, Demonstration, Fold
from .runner import TaskDone, run_tasks

__all__ = [
    "raw_signal", "features_for", "check_learner", "concept_labels", "teach", "learn_stream", "predict_labels",
    "recall_modes", "confusion_matrix",
    "Evaluation", "evaluate", "baseline_accuracies", "FoldResult", "ExperimentResult", "run_fold",
    "run_experiment", "plan_experiment", "ExperimentPlan", "FoldInputs", "FoldTask", "FOLD_PARTS", "PAPER_RESULTS",
    "SETTINGS_SUMMARY",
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

SETTINGS_SUMMARY = ("n_states", "k_cutoff", "num_th", "covariance_type", "topology", "max_jump", "min_covar",
                    "recall")
"""The settings an experiment summary reports: the paper's knobs (Sec. V) and our HMM structure choices."""


def _modality(modality: str | modalities.Modality) -> modalities.Modality:
    return modality if isinstance(modality, modalities.Modality) else modalities.get(modality)


def raw_signal(demo: Demonstration, modality: str | modalities.Modality) -> Any:
    """The raw signal ``demo`` carries for ``modality`` (a registered name or a :class:`~modalities.Modality`):
    ``demo.signals[name]`` if present, else the attribute the modality reads (``Modality.signal``: a trajectory
    with irregular timestamps gets them as a third column, ``"audio"`` falls back to the WAV path); None when it
    has none."""
    m = _modality(modality)
    if m.name in demo.signals:
        return demo.signals[m.name]
    attr = m.signal
    if attr == "trajectory":
        raw, ts = demo.trajectory, demo.timestamps_ms
        if raw is not None and ts is not None and len(ts) > 2 \
                and np.std(np.diff(ts)) > 1e-6 * max(1.0, float(np.mean(np.diff(ts)))):
            raw = np.column_stack([raw, ts])  # irregular sampling ($1 logs): resampled by the modality
        return raw
    if attr == "audio":
        return demo.audio if demo.audio is not None else demo.audio_path
    return None if attr is None else getattr(demo, attr, None)


def features_for(demos: Sequence[Demonstration], modality: str | modalities.Modality,
                 **extract_kwargs: Any) -> list[torch.Tensor]:
    """Perception sequences of ``demos`` in any registered ``modality`` or a :class:`~modalities.Modality` object
    such as ``modalities.paper_modality("auditory")`` (:func:`raw_signal` through its extractor; keyword
    arguments go to the extractor, e.g. ``smoothing=0`` for the visual one).

    Raises:
        DataError: the extractor refused a demonstration's signal (naming it).
        ValueError: a demonstration without a signal for the modality (the message says where it is looked for).
    """
    m = _modality(modality)
    out = []
    for i, d in enumerate(demos):
        raw = raw_signal(d, m)
        if raw is None:
            where = f"Demonstration.signals[{m.name!r}]" + (f" or .{m.signal}" if m.signal else
                                                             f"; register the modality with signal='trajectory' "
                                                             f"(or another Demonstration attribute) to read that")
            raise ValueError(f"demonstration {i} ({d.concept}/{d.variant}) has no {m.name} signal (looked in "
                             f"{where})")
        try:
            out.append(m.extract(raw, **extract_kwargs))
        except ValueError as exc:  # the extractor refused this recording (silent, too short, out of range...)
            where = d.audio_path or d.meta.get("path") or f"{d.concept}/{d.variant}"
            raise DataError(f"demonstration {i} ({where}): {exc}") from None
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


def check_learner(learner: Any) -> None:
    """Raise ``TypeError`` unless ``learner`` is a concept learner (RBCIL, EBCIL)."""
    if not isinstance(learner, ConceptLearner):
        raise TypeError(f"learner must be an RBCIL or EBCIL, got {type(learner).__name__}")


def _check_labels(labels: Sequence[Any], name: str, n: int, n_name: str) -> None:
    """``n`` labels, each hashable and not None (a ValueError naming ``name[i]``)."""
    if len(labels) != n:
        raise ValueError(f"{n} {n_name} but {len(labels)} {name}")
    for i, y in enumerate(labels):
        if y is None or not isinstance(y, Hashable):
            raise ValueError(f"{name}[{i}] must be a hashable label (e.g. str), got {y!r}")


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
    """:func:`teach` every demonstration in order, then, with ``LearnerConfig.consolidation="end"``, let the learner
    consolidate (:meth:`~cimodel.learners.base.ConceptLearner.consolidate`); returns the records of the steps that
    were learnt."""
    check_learner(learner)
    sequences = list(sequences)
    n = len(sequences)
    _check_labels(labels, "labels", n, "sequences")
    for name, extra in (("effects", effects), ("actions", actions)):
        if extra is not None and len(extra) != n:
            raise ValueError(f"{n} sequences but {len(extra)} {name}")
    records = []
    for step, (x, y) in enumerate(zip(sequences, labels)):
        rec = teach(learner, x, y, teacher=teacher, effect=None if effects is None else effects[step],
                    action=None if actions is None else actions[step])
        if rec is not None:
            records.append(rec)
        if on_step is not None:
            on_step(step, n)
    if learner.config.consolidation == "end":
        learner.consolidate()
    return records


# ====================================================================== evaluation
def recall_modes(learner: ConceptLearner) -> tuple[str, ...]:
    """Every recall mode of :data:`RECALL_MODES`, the learner's setting ``config.recall`` (the headline) first."""
    first = learner.recall_mode()
    return (first, *(m for m in RECALL_MODES if m != first))


def predict_labels(learner: ConceptLearner, labels: Mapping[int, Label], sequences: Sequence[torch.Tensor],
                   using: RecallMode | None = None) -> list[Label | None]:
    """Eqs. 2-3 over ONE bank call; the winner's concept label (None when the memory holds no model).
    ``using``: the recall mode (None: the learner's ``config.recall``)."""
    if not sequences:
        return []
    results = learner.recognize_batch(list(sequences), using=using)
    unnamed = sorted({r.concept for r in results if r.concept is not None and r.concept not in labels})
    if unnamed:
        raise ValueError(f"concept(s) {unnamed} of the learner have no label in the concept label map")
    return [None if r.concept is None else labels[r.concept] for r in results]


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
        accuracy: test accuracy per recognition mode; the first is the headline (the learner's ``config.recall``
            unless ``modes`` said otherwise).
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
             modes: Sequence[str] | None = None) -> Evaluation:
    """Recognise ``test_x`` with every mode in ``modes`` (eqs. 2-3, one bank call each) and score it.

    Args:
        learner: the trained learner.
        labels_of: its ``concept_labels`` map.
        test_x, test_y: test demonstrations and their true labels.
        labels: label order of the confusion matrix and prototype counts (default: all true, known and
            recognised labels, sorted by str); recognised labels outside it are appended.
        modes: recognition modes, the first one for the confusion matrix (and the headline); None: every mode of
            :data:`RECALL_MODES`, the learner's ``config.recall`` first (:func:`recall_modes`).
    """
    check_learner(learner)
    test_x = list(test_x)
    if not test_x:
        raise ValueError("evaluate needs at least one test demonstration (test_x is empty)")
    _check_labels(test_y, "test_y", len(test_x), "test sequences")
    if modes is not None and (isinstance(modes, str) or not modes):
        raise ValueError(f"modes must be a non-empty sequence of recall modes, got {modes!r}")
    modes = recall_modes(learner) if modes is None else tuple(check_recall_mode(m) for m in modes)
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
    """Test accuracy of the three batch baselines of Sec. V-A3 trained with ``config`` on the training fold
    (``batch_both`` joins the other two's models: :meth:`~cimodel.baselines.BatchBoth.join`)."""
    conceptual = BatchConceptual(config).fit(train_x, train_y)
    perceptual = BatchPerceptual(config).fit(train_x, train_y, train_variants)
    models = {"batch_conceptual": conceptual, "batch_perceptual": perceptual,
              "batch_both": BatchBoth.join(conceptual, perceptual)}
    return {name: float(np.mean([p == y for p, y in zip(m.predict(test_x), test_y)])) for name, m in models.items()}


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
    no_cp_seconds: float | None = None
    baseline_seconds: float | None = None

    @property
    def recall(self) -> str:
        """The headline recall mode: the first the fold was evaluated with (by default the learner's
        ``config.recall``, :func:`recall_modes`); ``test_pred`` and ``confusion`` are its."""
        return next(iter(self.accuracy))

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
            "no_cp_seconds": None if self.no_cp_seconds is None else round(self.no_cp_seconds, 2),
            "baseline_seconds": None if self.baseline_seconds is None else round(self.baseline_seconds, 2),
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
    modes: Sequence[str] | None = None,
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
        modes: recognition modes to evaluate (the first one gives the confusion matrix and ``test_pred``); None:
            all, the learner's ``config.recall`` first (:func:`recall_modes`).
        fold, train_index, test_index: kept in the result.
        on_step: progress callback.

    Returns:
        The :class:`FoldResult` (``baselines`` empty: see :func:`baseline_accuracies`).
    """
    check_learner(learner)
    if not test_x:
        raise ValueError("run_fold needs at least one test demonstration (test_x is empty)")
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
        test_pred=ev.predicted[next(iter(ev.accuracy))], concept_labels=names, learn_seconds=learn_seconds, learner=learner,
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

    @property
    def recall(self) -> str:
        """The headline recall mode of the folds (:attr:`FoldResult.recall`)."""
        return self.folds[0].recall

    def accuracies(self, mode: str | None = None) -> np.ndarray:
        """Test accuracy per fold with recall mode ``mode`` (None: the headline, :attr:`recall`)."""
        mode = self.recall if mode is None else mode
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


FOLD_PARTS: dict[str, str] = {"learn": "RBCIL", "no_cp": "without conceptual prototypes", "baselines": "batch baselines"}
"""The independent parts of a fold (:class:`FoldTask`) and how progress lines name them."""


@dataclass(frozen=True)
class FoldInputs:
    """What one fold of a :class:`Dataset` needs, in stream order; picklable, so tasks carry it to workers.

    ``config`` seeds the fold's learners (``seed + fold``), ``baseline_config`` the batch baselines (``seed``).
    EBCIL folds have an ``effect_recognizer``, the effects of the stream and ``name_of_effect`` (effect label ->
    concept name); RBCIL folds may have ``train_actions`` (m*, Alg. 1 line 22).
    """

    fold: int
    train_index: np.ndarray
    test_index: np.ndarray
    train_x: list[torch.Tensor]
    train_y: list[Label]
    train_keys: list[Hashable]
    test_x: list[torch.Tensor]
    test_y: list[Label]
    labels: list[Label]
    config: LearnerConfig
    baseline_config: LearnerConfig
    train_actions: list[torch.Tensor] | None = None
    train_effects: list[Any] | None = None
    effect_recognizer: Callable[[Any], Hashable | None] | None = None
    name_of_effect: dict[Hashable, Label] | None = None

    @classmethod
    def of(cls, features: Sequence[torch.Tensor], dataset: Dataset, fold: Fold, config: LearnerConfig, *, seed: int,
           effect_recognizer: Callable[[Any], Hashable | None] | None = None,
           motor_programs: Sequence[torch.Tensor] | None = None) -> "FoldInputs":
        """A fold of ``dataset``: seeded stream order, learners seeded ``seed + fold``, baselines ``seed``."""
        order = fold.train[_stream_order(len(fold.train), seed, fold.index)]
        train_x = [features[i] for i in order]
        kw: dict[str, Any] = {}
        if effect_recognizer is None:  # Scenario 1: RBCIL, a simulated teacher (Sec. V-A)
            if motor_programs is not None:
                kw["train_actions"] = [motor_programs[i] for i in order]
        else:  # Scenario 2: EBCIL, the concept given by the recognised effect (Sec. VI)
            kw["effect_recognizer"] = effect_recognizer
            kw["train_effects"] = [d.effect if d.effect is not None else d.meta["effect_label"]
                                   for d in (dataset[i] for i in order)]
            kw["name_of_effect"] = {d.meta["effect_label"]: d.concept for d in dataset}
        return cls(fold=fold.index, train_index=order, test_index=fold.test, train_x=train_x,
                   train_y=[dataset[i].concept for i in order], train_keys=[dataset[i].key for i in order],
                   test_x=[features[i] for i in fold.test], test_y=[dataset[i].concept for i in fold.test],
                   labels=dataset.concept_names, config=config.replace(seed=seed + fold.index),
                   baseline_config=config.replace(seed=seed), **kw)


@dataclass(frozen=True)
class FoldTask:
    """One independent part of a fold (:data:`FOLD_PARTS`), run here or in a worker (:mod:`.runner`).

    ``"learn"``: the learner (RBCIL, or EBCIL with an effect recogniser) learns the stream, then recognises the
    test fold (:func:`run_fold`) -> :class:`FoldResult`. ``"no_cp"``: RBCIL without conceptual prototypes on the
    same stream, its own simulated teacher -> ``(first rewards, seconds)``. ``"baselines"``: the batch
    baselines -> ``(accuracies, seconds)``.
    """

    experiment: str
    n_folds: int
    part: str
    inputs: FoldInputs

    def __post_init__(self) -> None:
        if self.part not in FOLD_PARTS:
            raise ValueError(f"unknown fold part {self.part!r}; expected one of {list(FOLD_PARTS)}")

    @property
    def key(self) -> tuple[str, int, str]:
        return (self.experiment, self.inputs.fold, self.part)

    @property
    def label(self) -> str:
        what = "EBCIL" if self.part == "learn" and self.inputs.effect_recognizer is not None else FOLD_PARTS[self.part]
        return f"{self.experiment} fold {self.inputs.fold + 1}/{self.n_folds}, {what}"

    @property
    def weight(self) -> float:
        """Expected cost: demonstrations streamed (the baselines' batch fits cost about half a stream)."""
        return len(self.inputs.train_x) * (0.5 if self.part == "baselines" else 1.0)

    def run(self) -> Any:
        inp = self.inputs
        t0 = time.perf_counter()
        if self.part == "baselines":
            return baseline_accuracies(inp.baseline_config, inp.train_x, inp.train_y, inp.train_keys, inp.test_x,
                                       inp.test_y), time.perf_counter() - t0
        if self.part == "no_cp":
            records = learn_stream(RBCIL(inp.config.replace(conceptual_prototypes=False)), inp.train_x, inp.train_y,
                                   teacher=SimulatedTeacher(), actions=inp.train_actions)
            return [r.first_reward for r in records], time.perf_counter() - t0
        kw: dict[str, Any] = {}
        if inp.effect_recognizer is None:
            learner: ConceptLearner = RBCIL(inp.config)
            kw["train_actions"] = inp.train_actions
        else:
            learner = EBCIL(inp.config, effect_recognizer=inp.effect_recognizer)
            names = inp.name_of_effect or {}
            kw.update(train_effects=inp.train_effects, relabel=lambda label: names.get(label, str(label)),
                      train_actions=inp.train_x)  # kinesthetic teaching: the demonstration is the motor program
        return run_fold(learner, inp.train_x, inp.train_y, inp.test_x, inp.test_y, labels=inp.labels,
                        fold=inp.fold, train_index=inp.train_index, test_index=inp.test_index, **kw)


@dataclass
class ExperimentPlan:
    """The tasks of one k-fold experiment and how their results make an :class:`ExperimentResult`."""

    name: str
    modality: str
    settings: LearnerConfig
    dataset: Dataset
    features: list[torch.Tensor]
    folds: list[int]
    tasks: list[FoldTask]

    def assemble(self, results: Mapping[Hashable, Any]) -> ExperimentResult:
        """The experiment from ``{task.key: result}`` (the plan's tasks must all be there)."""
        out = []
        for f in self.folds:
            fr: FoldResult = results[(self.name, f, "learn")]
            if (self.name, f, "no_cp") in results:
                fr.first_rewards_no_cp, fr.no_cp_seconds = results[(self.name, f, "no_cp")]
            if (self.name, f, "baselines") in results:
                fr.baselines, fr.baseline_seconds = results[(self.name, f, "baselines")]
            out.append(fr)
        return ExperimentResult(self.name, self.modality, self.settings, out, dataset=self.dataset,
                                features=self.features)


def plan_experiment(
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
    splits: Sequence[Fold] | None = None,
) -> ExperimentPlan:
    """The tasks of a k-fold experiment (Sec. V-A: k = 5) of RBCIL, or of EBCIL when ``effect_recognizer`` is
    given: per fold the learner, its comparison run and the baselines (:class:`FoldTask`), to run alone
    (:func:`run_experiment`) or with other experiments' (:func:`.runner.run_tasks`, :meth:`ExperimentPlan.assemble`).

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
        splits: replaces the stratified k-fold split (e.g. leave-writers-out folds).

    Raises:
        ValueError: the features' dimension differs from ``settings.n_features``.
    """
    settings = settings or modalities.get(modality).config()
    feats = list(features) if features is not None else features_for(dataset, modality)
    for what, seqs in (("features", feats), ("motor_programs", motor_programs)):
        if seqs is not None and len(seqs) != len(dataset):
            raise ValueError(f"{name}: {len(seqs)} {what} for {len(dataset)} demonstrations")
    for i, x in enumerate(feats):
        shape = tuple(getattr(x, "shape", ()))
        if len(shape) != 2 or int(shape[1]) != settings.n_features:
            raise ValueError(f"{name}: the features of demonstration {i} have shape {shape} but the settings say "
                             f"n_features={settings.n_features}")
    splits = list(splits) if splits is not None else dataset.split_kfold(k, seed)
    chosen = list(range(len(splits)) if folds is None else folds)
    for f in chosen:
        if isinstance(f, bool) or not isinstance(f, (int, np.integer)) or not 0 <= f < len(splits):
            raise ValueError(f"{name}: folds must hold fold indices in [0, {len(splits)}), got {f!r}")
    if len(set(chosen)) != len(chosen):
        raise ValueError(f"{name}: folds repeats a fold: {chosen}")
    parts = ["learn"] + (["no_cp"] if compare_without_cp and effect_recognizer is None else []) \
        + (["baselines"] if baselines else [])
    tasks = []
    for f in chosen:
        inputs = FoldInputs.of(feats, dataset, splits[f], settings, seed=seed, effect_recognizer=effect_recognizer,
                               motor_programs=motor_programs)
        tasks += [FoldTask(name, len(splits), part, inputs) for part in parts]
    return ExperimentPlan(name, modality, settings, dataset, feats, chosen, tasks)


def run_experiment(name: str, dataset: Dataset, modality: str, *, jobs: int = 1,
                   on_done: Callable[[TaskDone], None] | None = None, **options: Any) -> ExperimentResult:
    """k-fold cross-validation of RBCIL (or EBCIL) with the batch baselines: :func:`plan_experiment`'s tasks,
    run and assembled.

    Args:
        name, dataset, modality, **options: as :func:`plan_experiment` (``settings``, ``k``, ``seed``, ``folds``,
            ``features``, ``motor_programs``, ``effect_recognizer``, ``compare_without_cp``, ``baselines``,
            ``splits``).
        jobs: worker processes for the folds' independent parts (:mod:`.runner`; the results do not depend on it).
        on_done: called after each part (:class:`~.runner.TaskDone`), e.g. for progress lines.
    """
    plan = plan_experiment(name, dataset, modality, **options)
    return plan.assemble(run_tasks(plan.tasks, jobs=jobs, on_done=on_done))
