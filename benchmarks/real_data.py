"""Real-data study of the incremental learner (issue 10): RBCIL against the batch HMMs of Sec. V-A3 on real
recordings, the same folds, features and HMM settings for both.

    .venv/bin/python benchmarks/real_data.py [--quick] [--paper] [--splits NAME,...] [--option KEY=VALUE ...]
                                             [--fsdd DIR] [--dollar1 DIR]
                                             [--json FILE] [--plots DIR [--distances-only]]

Data (read from ``../shared/data``, or from the folders ``--fsdd`` / ``--dollar1`` name; nothing is copied or
downloaded):

* FSDD spoken digits (4 speakers), the auditory modality (MFCC c0..c9 and deltas; ``--paper``: c0..c3), the
  paper's digit -> sign concepts: ``fsdd-mixed`` (the paper's 210 recordings, speakers round-robin, 5-fold stratified; what
  ``cimodel run scenario1 --modality auditory --fsdd ../shared/data/fsdd`` learns), ``fsdd-speaker-out``
  (the same 210, each speaker left out in turn), ``fsdd-2spk-A`` / ``fsdd-2spk-B`` (two speakers x 10 digits
  x 10 recordings, 5-fold: the size of issue 10's held-out speakers; A = george + jackson, B = nicolas + theo;
  the other pairs, ``fsdd-2spk-C`` to ``F``, only when named: see :data:`SPEAKER_PAIRS`).
* $1 unistroke stylus gestures (7 writers), the ``visual`` modality (the settings of the generated signs),
  the 7 relational concepts of :mod:`cimodel.experiments.dollar1`: ``dollar1-mixed`` (2 medium-speed
  repetitions per gesture and writer, 224 gestures, 5-fold; what ``cimodel run dollar1 --dollar1 auto``
  learns), ``dollar1-writers-out`` (the same 224, writers dealt into 5 groups, each left out),
  ``dollar1-3wr-A`` / ``dollar1-3wr-B`` (three writers x 16 gestures x 4 medium repetitions, 5-fold: the size
  of issue 10's held-out writers; A = s02 s03 s05, B = s06 s08 s09; ``dollar1-3wr-C`` to ``E``, with s11, only
  when named: see :data:`WRITER_TRIPLES`).
* Recordings of your own, in the same formats: ``fsdd-all`` (every speaker of the FSDD folder, 10 recordings per
  digit and speaker, 5-fold) and ``dollar1-all`` (every writer of the $1 folder, 16 gestures x 4 medium
  repetitions, 5-fold), run only when named. With ``--fsdd DIR`` / ``--dollar1 DIR`` holding two new speakers or
  three new writers they are issue 10's held-out protocol, e.g. ``real_data.py --fsdd new/fsdd --dollar1 new/dollar1
  --splits fsdd-all,dollar1-all``.

Per fold it reports test accuracy of RBCIL (``rbcil``: the headline, recognising with the learner's ``recall``
setting, by default prototypes + WM exemplars; and each mode under its name: ``rbcil_prototypes`` all LTM
prototypes, the paper's recall; ``rbcil_perceptual`` perceptual prototypes only; ``rbcil_with_exemplars``
prototypes + exemplars) and of BatchConceptual / BatchPerceptual / BatchBoth; the memory over the stream
(WM size; exemplars never abstracted = bare WM exemplars at the end, as a share of the training
demonstrations); perceptual prototypes per concept against its number of variants, and each prototype's purity
(largest share of one variant among the demonstrations it encodes), and how well a concept's perceptual prototypes
match its variants in one number (the adjusted Rand index of prototypes against variants, averaged over the concepts
with two or more variants: 1 when each variant is exactly one prototype); the learner's time per demonstration.
With ``--plots DIR`` it also draws the WM size over the stream and the eq. 19 distances between one-demonstration
exemplars within a variant and between the variants of a concept, against that concept's D_cutoff (eq. 20).

``--quick`` runs two folds of each split (folds 1-2; ``--folds`` picks others; the distance plot uses the first).
``--option KEY=VALUE`` sets a :class:`~cimodel.config.LearnerConfig` setting over every modality's defaults (e.g.
``ll_min_mode=per_frame``); the batch baselines train with the same config (they use its HMM structure: states,
covariances, topology, floor).
``--paper`` runs the paper's literal reading: speech perceived as MFCC c0..c3 only (:func:`modalities.paper_modality`)
and Algorithm 1 read literally (:data:`cimodel.config.PAPER_READING`, the defaults before issue 10).
One torch thread (``torch.set_num_threads(1)``).
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from collections import Counter, defaultdict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np
import torch

torch.set_num_threads(1)

from cimodel.clustering import adjusted_rand_index  # noqa: E402
from cimodel.experiments.data import Dataset, Fold  # noqa: E402
from cimodel.experiments.dollar1 import default_dollar1_folder, load_dollar1  # noqa: E402
from cimodel.experiments.fsdd import default_fsdd_folder, load_fsdd, select_paper_counts  # noqa: E402
import modalities  # noqa: E402
from cimodel.config import PAPER_READING, LearnerConfig, parse_settings  # noqa: E402
from cimodel.experiments.protocol import features_for, run_experiment  # noqa: E402
from cimodel.experiments.reproduce import dollar1_dataset  # noqa: E402
from cimodel.experiments.signs import generate_signs  # noqa: E402

__all__ = ["Split", "build_split", "SPLITS", "KNOWN_SPLITS", "HELD_OUT_SPLITS", "FOLDER_SPLITS", "SPEAKER_PAIRS",
           "WRITER_TRIPLES", "fold_metrics", "run_split", "pick_exemplars", "separation_auc", "main"]


# ------------------------------------------------------------------------------------------------ the data
@dataclass
class Split:
    """One dataset with its modality, features and cross-validation folds."""

    name: str
    modality: str
    dataset: Dataset
    features: list[torch.Tensor]
    folds: list[Fold]
    note: str = ""
    perception: modalities.Modality | None = None
    """The modality object whose extractor made ``features`` and whose defaults the learners start from
    (``modalities.paper_modality`` for the paper's reading); None: the registered ``modality``."""

    def config(self, **options: Any) -> LearnerConfig:
        """The learner settings of this split: its modality's defaults with ``options`` over them."""
        return (self.perception or modalities.get(self.modality)).config(**options)


def _fsdd_speakers(folder: Path, speakers: tuple[str, ...] | None, per_digit: int = 10, seed: int = 0) -> Dataset:
    """``per_digit`` seeded recordings of every digit by each speaker (issue 10's held-out size for two speakers;
    ``speakers`` None: every speaker of the folder)."""
    demos = load_fsdd(folder, speakers=speakers)
    speakers = tuple(sorted({d.subject for d in demos})) if speakers is None else speakers
    rng = np.random.default_rng(np.random.SeedSequence([seed, 0x25B]))
    groups: dict[tuple, list] = defaultdict(list)
    for d in demos:
        groups[(d.meta["digit"], d.subject)].append(d)
    picked = []
    for key in sorted(groups):
        g = groups[key]
        picked.extend(g[i] for i in sorted(rng.choice(len(g), size=min(per_digit, len(g)), replace=False)))
    return Dataset(picked, f"fsdd {'+'.join(speakers)}")


def _dollar1_writers(folder: Path, writers: tuple[str, ...] | None, reps: int = 4) -> Dataset:
    """``reps`` medium-speed repetitions of all 16 gestures by each writer (issue 10's held-out size for three
    writers; ``writers`` None: every writer of the folder)."""
    demos = load_dollar1(folder, subjects=writers, speeds=("medium",))
    writers = tuple(sorted({d.subject for d in demos})) if writers is None else writers
    kept = [d for d in demos if d.meta["rep"] <= reps]
    return Dataset(kept, f"dollar1 {'+'.join(writers)}")


SPLITS = ("fsdd-mixed", "fsdd-speaker-out", "fsdd-2spk-A", "fsdd-2spk-B",
          "dollar1-mixed", "dollar1-writers-out", "dollar1-3wr-A", "dollar1-3wr-B", "signs-visual", "signs-motor")
"""The real-data splits, then the default reproduction's generated signs (visual, motor) as the guard that the
one set of settings per modality still holds the paper's accuracies there."""

SPEAKER_PAIRS = {"A": ("george", "jackson"), "B": ("nicolas", "theo"), "C": ("george", "nicolas"),
                 "D": ("george", "theo"), "E": ("jackson", "nicolas"), "F": ("jackson", "theo")}
WRITER_TRIPLES = {"A": ("s02", "s03", "s05"), "B": ("s06", "s08", "s09"), "C": ("s02", "s06", "s11"),
                  "D": ("s03", "s08", "s11"), "E": ("s05", "s09", "s11")}
"""The held-out-size subsets: ``fsdd-2spk-X`` two speakers, ``dollar1-3wr-X`` three writers. A and B are the
ones every setting was measured on while it was chosen; C-F (FSDD) and C-E ($1, each with s11, the writer no
other subset has) were added afterwards as a check that the settings generalise, and are not in the default run."""
HELD_OUT_SPLITS = tuple([f"fsdd-2spk-{k}" for k in SPEAKER_PAIRS if k not in "AB"]
                        + [f"dollar1-3wr-{k}" for k in WRITER_TRIPLES if k not in "AB"])
FOLDER_SPLITS = ("fsdd-all", "dollar1-all")
"""Every speaker / writer of the data folder, at the held-out subsets' size per speaker / writer: for recordings
of your own (``--fsdd`` / ``--dollar1``)."""
KNOWN_SPLITS = SPLITS + HELD_OUT_SPLITS + FOLDER_SPLITS


def build_split(name: str, cache: dict[str, Any], seed: int = 0, paper: bool = False, *,
                fsdd: str | Path | None = None, dollar1: str | Path | None = None) -> Split:
    """Build one of :data:`KNOWN_SPLITS` (feature extraction shared through ``cache``); ``paper``: perceived and
    learned as the paper reads it (:func:`modalities.paper_modality`: speech as MFCC c0..c3, Algorithm 1
    literally). ``fsdd`` / ``dollar1``: the data folders (default ``../shared/data/fsdd`` and
    ``../shared/data/dollar1_unistroke``)."""
    split = _build_split(name, cache, seed, paper, fsdd, dollar1)
    if paper:
        split.perception = modalities.paper_modality(split.modality)
    return split


def _data_folder(given: str | Path | None, default: Callable[[], Path | None], what: str, option: str) -> Path:
    """The folder named by ``--fsdd`` / ``--dollar1``, else the one in ../shared/data; a clear exit if neither."""
    folder = default() if given is None else Path(given)
    if folder is None:
        raise SystemExit(f"real_data.py: ../shared/data/{what} not found (name a folder with {option})")
    if not folder.is_dir():
        raise SystemExit(f"real_data.py: {str(folder)!r} is not a folder")
    return folder


def _build_split(name: str, cache: dict[str, Any], seed: int, paper: bool, fsdd: str | Path | None,
                 dollar1: str | Path | None) -> Split:
    speech = modalities.paper_modality("auditory") if paper else "auditory"
    if name.startswith("signs"):
        modality = name.split("-")[1]
        ds = Dataset(generate_signs(seed=seed, with_motor=modality == "motor"), "scenario1")
        return Split(name, modality, ds, features_for(ds, modality), ds.split_kfold(5, seed),
                     "the default reproduction's 210 generated signs, 5-fold")
    if name.startswith("fsdd"):
        folder = _data_folder(fsdd, default_fsdd_folder, "fsdd", "--fsdd")
        if name in ("fsdd-mixed", "fsdd-speaker-out"):
            if ("fsdd210", paper, folder) not in cache:
                ds = Dataset(select_paper_counts(load_fsdd(folder), seed=seed), "fsdd 210")
                cache["fsdd210", paper, folder] = (ds, features_for(ds, speech))
            ds, feats = cache["fsdd210", paper, folder]
            folds = ds.split_kfold(5, seed) if name == "fsdd-mixed" else ds.split_by_subject()
            note = ("5-fold stratified, speakers mixed" if name == "fsdd-mixed"
                    else f"leave one speaker out ({', '.join(sorted(ds.by_subject()))})")
        else:
            pair = None if name == "fsdd-all" else SPEAKER_PAIRS[name.rsplit("-", 1)[1]]
            ds = _fsdd_speakers(folder, pair, seed=seed)
            feats = features_for(ds, speech)
            folds = ds.split_kfold(5, seed)
            note = f"{' + '.join(sorted(ds.by_subject()))}, 10 recordings per digit and speaker, 5-fold"
        return Split(name, "auditory", ds, feats, folds, note)
    folder = _data_folder(dollar1, default_dollar1_folder, "dollar1_unistroke", "--dollar1")
    if name in ("dollar1-mixed", "dollar1-writers-out"):
        if ("dollar224", folder) not in cache:
            ds = dollar1_dataset(folder, 2, ("medium",), seed)
            cache["dollar224", folder] = (ds, features_for(ds, "visual"))
        ds, feats = cache["dollar224", folder]
        if name == "dollar1-mixed":
            folds, note = ds.split_kfold(5, seed), "2 medium repetitions per gesture and writer, 5-fold"
        else:
            folds = ds.split_by_subject(n_groups=5, seed=seed)
            note = "7 writers dealt into 5 groups, each group left out"
    else:
        ds = _dollar1_writers(folder, None if name == "dollar1-all" else WRITER_TRIPLES[name.rsplit("-", 1)[1]])
        feats = features_for(ds, "visual")
        folds = ds.split_kfold(5, seed)
        note = f"writers {' '.join(sorted(ds.by_subject()))}, 16 gestures x 4 medium repetitions, 5-fold"
    return Split(name, "visual", ds, feats, folds, note)


# ------------------------------------------------------------------------------------------------ metrics
def fold_metrics(split: Split, fr) -> dict[str, Any]:
    """Everything the study reports about one learned fold (see the module docstring)."""
    ds, learner, names = split.dataset, fr.learner, fr.concept_labels
    mem = learner.memory
    variant_at = [ds[i].key for i in fr.train_index]  # a prototype's members are learning steps
    train_counts = Counter(ds[i].key for i in fr.train_index)
    variants_per_concept = Counter(c for c, _v in train_counts)
    protos: dict[str, list[dict[str, Any]]] = defaultdict(list)
    for p in sorted(mem.ltm.perceptual(), key=lambda p: p.id):
        members = Counter(variant_at[t] for t in p.members)
        top, n_top = members.most_common(1)[0]
        protos[str(names.get(p.concept, "?"))].append({
            "n": int(sum(members.values())), "purity": n_top / sum(members.values()), "variant": top[1],
            "variants": {f"{k[1]}": v for k, v in members.items()}})
    n_train = len(fr.train_index)
    per_concept = {c: len(protos.get(c, [])) for c in variants_per_concept}
    off = {c: per_concept[c] - variants_per_concept[c] for c in variants_per_concept}
    purities = [q["purity"] for v in protos.values() for q in v]
    aris = []  # per concept with >= 2 variants among its perceptual prototypes' demonstrations
    for ps in protos.values():
        names_v = sorted({v for q in ps for v in q["variants"]})
        if len(names_v) > 1:
            aris.append(adjusted_rand_index([[q["variants"].get(v, 0) for v in names_v] for q in ps]))
    return {
        "fold": fr.fold,
        "n_train": n_train,
        "n_test": len(fr.test_index),
        "recall": fr.recall,
        "accuracy": {"rbcil": fr.accuracy[fr.recall], "rbcil_prototypes": fr.accuracy["prototypes"],
                     "rbcil_perceptual": fr.accuracy["perceptual"],
                     "rbcil_with_exemplars": fr.accuracy["prototypes+exemplars"], **fr.baselines},
        "final_wm": fr.wm_sizes[-1],
        "bare_fraction": fr.wm_sizes[-1] / n_train,
        "wm_sizes": fr.wm_sizes,
        "n_concepts_learned": mem.n_concepts,
        "perceptual_per_concept": per_concept,
        "variants_per_concept": dict(variants_per_concept),
        "count_within_1": all(abs(v) <= 1 for v in off.values()),
        "prototypes": dict(protos),
        "min_purity": min(purities) if purities else float("nan"),
        "share_pure": float(np.mean([q >= 0.9 for q in purities])) if purities else float("nan"),
        "variant_ari": float(np.mean(aris)) if aris else float("nan"),
        "seconds_per_demo": fr.learn_seconds / n_train,
    }


def run_split(split: Split, folds: list[int] | None, options: dict[str, Any], seed: int = 0,
              baselines: bool = True, log: Callable[[str], None] = print) -> list[dict[str, Any]]:
    """RBCIL (and the batch baselines) on the chosen folds of ``split``; one :func:`fold_metrics` row per fold."""
    chosen = range(len(split.folds)) if folds is None else [f for f in folds if f < len(split.folds)]
    out = []
    for f in chosen:
        exp = run_experiment(split.name, split.dataset, split.modality, settings=split.config(**options),
                             seed=seed, folds=[f], features=split.features, splits=split.folds,
                             compare_without_cp=False, baselines=baselines)
        m = fold_metrics(split, exp.folds[0])
        out.append(m)
        a = m["accuracy"]
        log(f"  {split.name} fold {f + 1}: rbcil ({m['recall']}) {a['rbcil']:.3f} (protos {a['rbcil_prototypes']:.3f}, "
            f"perc {a['rbcil_perceptual']:.3f}, +ex {a['rbcil_with_exemplars']:.3f}) | batch c {a.get('batch_conceptual', float('nan')):.3f} "
            f"p {a.get('batch_perceptual', float('nan')):.3f} b {a.get('batch_both', float('nan')):.3f} | "
            f"bare {m['bare_fraction']:.2f} protos {sum(m['perceptual_per_concept'].values())}"
            f"/{sum(m['variants_per_concept'].values())} +-1 {m['count_within_1']} purity>=0.9 "
            f"{m['share_pure']:.2f} | {m['seconds_per_demo'] * 1e3:.0f} ms/demo")
    return out


def summarize(name: str, rows: list[dict[str, Any]]) -> dict[str, Any]:
    acc = defaultdict(list)
    for r in rows:
        for k, v in r["accuracy"].items():
            acc[k].append(v)
    return {
        "split": name, "folds": [r["fold"] + 1 for r in rows], "recall": sorted({r["recall"] for r in rows}),
        "accuracy": {k: (float(np.mean(v)), float(np.std(v))) for k, v in acc.items()},
        "bare_fraction": float(np.mean([r["bare_fraction"] for r in rows])),
        "perceptual_total": [sum(r["perceptual_per_concept"].values()) for r in rows],
        "variants_total": [sum(r["variants_per_concept"].values()) for r in rows],
        "count_within_1": float(np.mean([r["count_within_1"] for r in rows])),
        "share_pure": float(np.nanmean([r["share_pure"] for r in rows])),
        "min_purity": float(np.nanmin([r["min_purity"] for r in rows])),
        "variant_ari": float(np.nanmean([r["variant_ari"] for r in rows])),
        "ms_per_demo": float(np.mean([r["seconds_per_demo"] for r in rows]) * 1e3),
    }


def print_table(summaries: list[dict[str, Any]], log: Callable[[str], None] = print) -> None:
    log("| split | folds | RBCIL (recall) | all prototypes | perceptual only | +exemplars | batch conceptual "
        "| batch perceptual | batch both | RBCIL - batch perc. | bare WM | protos / variants "
        "| concepts with variants +-1 | protos purity>=0.9 | prototypes vs variants (ARI) | ms/demo |")
    log("|" + "---|" * 16)
    for s in summaries:
        a = s["accuracy"]
        f = lambda k: f"{a[k][0]:.3f} +- {a[k][1]:.3f}" if k in a else "-"
        gap = a["rbcil"][0] - a["batch_perceptual"][0] if "batch_perceptual" in a else float("nan")
        log(f"| {s['split']} | {','.join(map(str, s['folds']))} | {f('rbcil')} ({', '.join(s['recall'])}) | "
            f"{f('rbcil_prototypes')} | {f('rbcil_perceptual')} | "
            f"{f('rbcil_with_exemplars')} | {f('batch_conceptual')} | {f('batch_perceptual')} | {f('batch_both')} | "
            f"{gap:+.3f} | {s['bare_fraction']:.2f} | {sum(s['perceptual_total'])}/{sum(s['variants_total'])} | "
            f"{s['count_within_1']:.2f} | {s['share_pure']:.2f} (min {s['min_purity']:.2f}) | {s['variant_ari']:.2f} | "
            f"{s['ms_per_demo']:.0f} |")


# ------------------------------------------------------------------------------------------------ distances
def separation_auc(within: Any, between: Any) -> float:
    """P(a between-variant distance > a within-variant one), ties counted half; NaN without both kinds."""
    w, b = np.asarray(within, dtype=np.float64), np.asarray(between, dtype=np.float64)
    if not len(w) or not len(b):
        return float("nan")
    return float(np.mean(b[:, None] > w[None, :]) + 0.5 * np.mean(b[:, None] == w[None, :]))


def pick_exemplars(split: Split, fold: int, per_variant: int = 8,
                   seed: int = 0) -> list[tuple[str, list[int], list[str]]]:
    """Up to ``per_variant`` training demonstrations of each variant of each concept of ``fold`` (seeded):
    ``(concept, dataset indices, their variants)`` per concept, the sample every exemplar-distance measurement
    uses."""
    rng = np.random.default_rng(seed)
    ds, fo = split.dataset, split.folds[fold]
    by_concept: dict[str, dict[str, list[int]]] = defaultdict(lambda: defaultdict(list))
    for i in fo.train:
        by_concept[ds[i].concept][ds[i].variant].append(int(i))
    out = []
    for concept, variants in sorted(by_concept.items()):
        idx, lab = [], []
        for v, members in sorted(variants.items()):
            pick = rng.choice(members, size=min(per_variant, len(members)), replace=False)
            idx.extend(int(i) for i in pick)
            lab.extend([v] * len(pick))
        out.append((concept, idx, lab))
    return out


def exemplar_distances(split: Split, fold: int, options: dict[str, Any], per_variant: int = 8,
                       seed: int = 0) -> dict[str, Any]:
    """Eq. 19 distances between one-demonstration exemplars (New_W) of each concept's training demonstrations,
    within a variant and between its variants, and the concept's D_cutoff (eq. 20) over all those pairs
    (``matrices``: each concept's distance matrix, in :func:`pick_exemplars`' order)."""
    from cimodel.clustering import d_cutoff
    from cimodel.distance import symmetric_distance_matrix
    from cimodel.learners.rbcil import RBCIL

    learner = RBCIL(split.config(**options).replace(seed=seed))
    for i in split.folds[fold].train:  # the noise statistics of covariance_prior, as after the training stream
        learner.noise.perceive(split.features[i])
    within, between, cutoffs, matrices = [], [], {}, {}
    c = learner.config
    for concept, idx, lab in pick_exemplars(split, fold, per_variant, seed):
        seqs = [split.features[i] for i in idx]
        models = learner._fit_groups([[s] for s in seqs])
        length = c.distance_length or max(2, int(round(np.mean([s.shape[0] for s in seqs]))))
        gen = torch.Generator().manual_seed(seed)
        d = symmetric_distance_matrix(models, source=c.distance_source, n_samples=c.n_distance_samples,
                                      length=length, generator=gen, sequences=[[s] for s in seqs]).numpy()
        cutoffs[concept] = d_cutoff(d, c.k_cutoff)
        matrices[concept] = d
        iu = np.triu_indices(len(idx), 1)
        for a, b in zip(*iu):
            (within if lab[a] == lab[b] else between).append((concept, float(d[a, b])))
    w = np.array([v for _, v in within])
    b = np.array([v for _, v in between])
    auc = separation_auc(w, b)
    below_w = float(np.mean([v < cutoffs[cn] for cn, v in within]))
    below_b = float(np.mean([v < cutoffs[cn] for cn, v in between])) if between else float("nan")
    return {"within": within, "between": between, "cutoffs": cutoffs, "matrices": matrices, "auc": auc,
            "within_below_cutoff": below_w, "between_below_cutoff": below_b}


def plot_distances(results: dict[str, dict[str, dict[str, Any]]], path: Path) -> None:
    """One row per reading (e.g. the paper's literal reading and the defaults), one column per split."""
    import matplotlib.pyplot as plt

    rows = list(results)
    cols = list(results[rows[0]])
    fig, axes = plt.subplots(len(rows), len(cols), figsize=(4.2 * len(cols), 3.3 * len(rows)), squeeze=False)
    for r, reading in enumerate(rows):
        for c, name in enumerate(cols):
            ax, res = axes[r][c], results[reading][name]
            # distances relative to each concept's D_cutoff, so that one line marks every concept's cutoff
            w = [v - res["cutoffs"][cn] for cn, v in res["within"]]
            b = [v - res["cutoffs"][cn] for cn, v in res["between"]]
            lo, hi = np.percentile(w + b, [1, 97])
            bins = np.linspace(lo, hi, 40)
            ax.hist(np.clip(w, lo, hi), bins=bins, alpha=0.6, density=True, label="within a variant")
            if b:
                ax.hist(np.clip(b, lo, hi), bins=bins, alpha=0.6, density=True, label="between variants of a concept")
            ax.axvline(0.0, color="k", lw=1, ls="--", label="D_cutoff (eq. 20)")
            ax.set_title(f"{name}, {reading}\nAUC {res['auc']:.2f}; below cutoff: within "
                         f"{res['within_below_cutoff']:.2f}, between {res['between_below_cutoff']:.2f}", fontsize=8)
            ax.set_xlabel("eq. 19 distance - the concept's D_cutoff (nats/frame)", fontsize=8)
            ax.legend(fontsize=6)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_wm(curves: dict[str, dict[str, list[dict[str, Any]]]], path: Path) -> None:
    """WM size over the training stream, mean over the folds, one line per reading, one panel per split."""
    import matplotlib.pyplot as plt

    names = list(dict.fromkeys(n for rows in curves.values() for n in rows))
    ncol = min(5, len(names))
    nrow = (len(names) + ncol - 1) // ncol
    fig, axes = plt.subplots(nrow, ncol, figsize=(3.4 * ncol, 2.8 * nrow), squeeze=False)
    for ax in axes.flat[len(names):]:
        ax.axis("off")
    for ax, name in zip(axes.flat, names):
        for reading, rows_by_split in curves.items():
            rows = rows_by_split.get(name)
            if not rows:
                continue
            n = min(len(r["wm_sizes"]) for r in rows)
            mean = np.mean([r["wm_sizes"][:n] for r in rows], axis=0)
            n_train = np.mean([r["n_train"] for r in rows])
            ax.plot(np.arange(1, n + 1), mean, lw=1.2,
                    label=f"{reading} (end {mean[-1] / n_train:.0%} of the stream)")
        ax.set_title(name, fontsize=9)
        ax.set_xlabel("training demonstration", fontsize=8)
        ax.set_ylabel("WM size (mean over folds)", fontsize=8)
        ax.legend(fontsize=6)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


# ------------------------------------------------------------------------------------------------ CLI
def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--splits", default=",".join(SPLITS),
                    help=f"comma-separated, from {KNOWN_SPLITS} "
                         f"(default: all but the held-out check {HELD_OUT_SPLITS} and {FOLDER_SPLITS})")
    ap.add_argument("--fsdd", default=None, metavar="DIR",
                    help="FSDD-format spoken digits ({digit}_{speaker}_{index}.wav; default ../shared/data/fsdd)")
    ap.add_argument("--dollar1", default=None, metavar="DIR",
                    help="$1 unistroke logs, a folder holding xml_logs/ (default ../shared/data/dollar1_unistroke)")
    ap.add_argument("--quick", action="store_true", help="two folds per split (folds 1-2)")
    ap.add_argument("--folds", default=None, help="comma-separated fold numbers (1-based) to run")
    ap.add_argument("--option", action="append", default=[],
                    help="LearnerConfig setting KEY=VALUE over the modality defaults (repeatable)")
    ap.add_argument("--paper", action="store_true",
                    help="the paper's literal reading (modalities.paper_modality: speech as MFCC c0..c3, "
                         "LearnerConfig.paper: the defaults before issue 10)")
    ap.add_argument("--distances-only", action="store_true", help="with --plots: only the eq. 19 distance plot")
    ap.add_argument("--compare-json", default=None,
                    help="with --plots: a --json file of another run (e.g. --paper) drawn beside this one's WM sizes")
    ap.add_argument("--no-baselines", action="store_true")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", default=None, help="write all per-fold results here")
    ap.add_argument("--plots", default=None, help="folder for the WM and distance plots")
    args = ap.parse_args(argv)
    names = [s.strip() for s in args.splits.split(",") if s.strip()]
    unknown = sorted(set(names) - set(KNOWN_SPLITS))
    if unknown:
        ap.error(f"unknown splits {unknown}; known: {KNOWN_SPLITS}")
    folds = [int(f) - 1 for f in args.folds.split(",")] if args.folds else ([0, 1] if args.quick else None)
    try:
        options = {**(PAPER_READING if args.paper else {}), **parse_settings(args.option)}
    except ValueError as exc:
        ap.error(f"--option: {exc}")
    print(f"real-data study: splits {names}, folds {'all' if folds is None else [f + 1 for f in folds]}, "
          f"learner settings over the modality defaults {options}, 1 torch thread", flush=True)
    dist_fold = folds[0] if folds else 0  # the fold of the eq. 19 distance plot: the first one chosen
    cache: dict[str, Any] = {}
    rows_by_split, summaries, dists = {}, [], {}
    t0 = time.perf_counter()
    for name in names:
        split = build_split(name, cache, args.seed, paper=args.paper, fsdd=args.fsdd, dollar1=args.dollar1)
        print(f"{name}: {len(split.dataset)} demonstrations, {len(split.dataset.concept_names)} concepts, "
              f"{len(split.dataset.variant_keys)} variants; {split.note}", flush=True)
        if not args.distances_only:
            rows = run_split(split, folds, options, args.seed, baselines=not args.no_baselines,
                             log=lambda s: print(s, flush=True))
            rows_by_split[name] = rows
            summaries.append(summarize(name, rows))
        if args.plots and name in ("fsdd-mixed", "fsdd-2spk-A", "dollar1-mixed", "dollar1-3wr-A"):
            for reading, sp in (("paper's reading", build_split(name, cache, args.seed, paper=True, fsdd=args.fsdd,
                                                                dollar1=args.dollar1)),
                                ("these settings", split)):
                dists.setdefault(reading, {})[name] = exemplar_distances(sp, dist_fold, options, seed=args.seed)
    print(f"\nall splits in {time.perf_counter() - t0:.0f} s\n")
    print_table(summaries)
    if args.plots:
        out = Path(args.plots)
        out.mkdir(parents=True, exist_ok=True)
        curves: dict[str, dict[str, list[dict[str, Any]]]] = {}
        if args.compare_json:
            other = json.loads(Path(args.compare_json).read_text())
            curves["paper's reading" if other.get("options") == PAPER_READING or not other.get("options")
                   else str(other.get("options"))] = other["folds"]
        if rows_by_split:
            curves["these settings"] = rows_by_split
        if curves:
            plot_wm(curves, out / "real_data_wm.png")
        if dists:
            plot_distances(dists, out / "real_data_distances.png")
            for reading, per_split in dists.items():
                for k, r in per_split.items():
                    print(f"distances {k} fold {dist_fold + 1}, {reading}: AUC within<between {r['auc']:.3f}; "
                          f"share below D_cutoff: within {r['within_below_cutoff']:.2f}, "
                          f"between {r['between_below_cutoff']:.2f}")
        print(f"plots in {out}")
    if args.json:
        Path(args.json).write_text(json.dumps({"options": options, "summaries": summaries,
                                               "folds": rows_by_split}, indent=1, default=str))
    return 0


if __name__ == "__main__":
    sys.exit(main())
