"""Speech recorded otherwise than FSDD: does a learner trained on FSDD (8 kHz, its own levels) recognise the same
test recordings resampled to 16, 44.1 and 48 kHz, played back quieter or louder, or with a DC offset?

    .venv/bin/python benchmarks/recording_conditions.py [--splits fsdd-2spk-A,fsdd-2spk-B] [--folds 1,2] [--seed 0]

Three tables, each the auditory defaults against the reading before them:

* sample rates: the mel filters up to :data:`modalities.auditory.F_MAX` (4 kHz, the default) or up to each
  recording's own Nyquist frequency (``f_max=None``);
* levels (gains of 0.03 to 3, i.e. -30 to +10 dB, clipped to [-1, 1]): each utterance scaled to
  :data:`modalities.auditory.LEVEL_DBFS` before its MFCCs (the default) or taken as recorded (``level_dbfs=None``);
* DC offsets of 0 to 1 times the recording's standard deviation: the waveform's mean removed first (the default) or
  kept (``remove_dc=False``).

For each fold, RBCIL learns the training recordings as they are, with the auditory defaults and that arm's feature
options (``real_data.py``'s folds). Each test recording is then changed (``scipy.signal.resample_poly`` for the
rates) and perceived again the same way. Printed: the learner's accuracy and, in brackets, the mean absolute change
of c0..c9 against the unchanged recording's features (dB-scale coefficients, over the frames both share). An 8 kHz
recording holds nothing above 4 kHz, so the rate table measures the features' dependence on the rate alone, not
what a wideband recording would add. One torch thread.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any, Callable

import numpy as np
import torch
from scipy.signal import resample_poly

sys.path.insert(0, str(Path(__file__).resolve().parent))
import real_data as rd  # noqa: E402
from cimodel.experiments.protocol import run_experiment  # noqa: E402
from modalities.auditory import F_MAX, LEVEL_DBFS, extract, read_wav  # noqa: E402

Change = tuple[str, Callable[[np.ndarray, int], tuple[np.ndarray, int]]]
RATES: list[Change] = [(f"{8000 * u // d} Hz", lambda x, sr, u=u, d=d: (resample_poly(x, u, d) if u != d else x,
                                                                        sr * u // d))
                       for u, d in ((1, 1), (2, 1), (11025, 2000), (6, 1))]
"""The 8 kHz recordings at 8, 16, 44.1 and 48 kHz."""
GAINS: list[Change] = [(f"x{g:g}", lambda x, sr, g=g: (np.clip(x * g, -1.0, 1.0), sr))
                       for g in (1.0, 0.3, 0.1, 0.03, 3.0)]
"""The recordings at 0, -10, -20, -30 and +10 dB (clipped)."""
OFFSETS: list[Change] = [(f"DC {c:g} std", lambda x, sr, c=c: (x + c * np.std(x), sr)) for c in (0.0, 0.1, 0.3, 1.0)]
"""The recordings with a DC offset of 0, 0.1, 0.3 and 1 times their standard deviation."""
TABLES: list[tuple[str, list[Change], list[tuple[str, dict[str, Any]]]]] = [
    ("sample rate", RATES, [(f"mel filters up to {F_MAX:g} Hz (default)", {}),
                            ("up to each recording's Nyquist (f_max=None)", {"f_max": None})]),
    ("gain", GAINS, [(f"scaled to {LEVEL_DBFS:g} dBFS (default)", {}),
                     ("as recorded (level_dbfs=None)", {"level_dbfs": None})]),
    ("DC offset", OFFSETS, [("mean removed (default)", {}), ("mean kept (remove_dc=False)", {"remove_dc": False})]),
]


def learn(split: rd.Split, folds: list[int], seed: int, options: dict[str, Any]) -> tuple[list, list]:
    """The features of ``split`` extracted with ``options``, and the learned folds (one ``FoldResult`` each)."""
    features = [extract(read_wav(d.audio_path), **options) for d in split.dataset]
    return features, [run_experiment(split.name, split.dataset, split.modality, settings=split.config(), seed=seed,
                                     folds=[f], features=features, splits=split.folds, compare_without_cp=False,
                                     baselines=False).folds[0] for f in folds]


def measure(split: rd.Split, learned: tuple[list, list], changes: list[Change], options: dict[str, Any]
            ) -> tuple[dict[str, list[float]], dict[str, list[float]]]:
    """Accuracy and c0..c9 change per condition over the learned folds, test features extracted with ``options``
    (those the training features were extracted with)."""
    features, fold_results = learned
    acc: dict[str, list[float]] = {}
    change: dict[str, list[float]] = {}
    for fr in fold_results:
        truth = [split.dataset[i].concept for i in fr.test_index]
        for label, how in changes:
            test = []
            for i in fr.test_index:
                test.append(extract(how(*read_wav(split.dataset[i].audio_path)), **options))
                n = min(len(test[-1]), len(features[i]))
                change.setdefault(label, []).append(float((test[-1][:n, :10] - features[i][:n, :10]).abs().mean()))
            rec = fr.learner.recognize_batch(test)
            acc.setdefault(label, []).append(
                float(np.mean([fr.concept_labels.get(r.concept) == t for r, t in zip(rec, truth)])))
    return acc, change


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--splits", default="fsdd-2spk-A,fsdd-2spk-B", help="comma-separated FSDD splits of real_data.py")
    ap.add_argument("--folds", default="1,2", help="comma-separated fold numbers (1-based)")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    names = [s for s in args.splits.split(",") if s]
    if not names or not all(n.startswith("fsdd") for n in names):
        ap.error("--splits: FSDD splits only (speech)")
    folds = [int(f) - 1 for f in args.folds.split(",")]
    splits = [rd.build_split(name, {}, seed=args.seed) for name in names]
    learned: dict[tuple, tuple[list, list]] = {}  # (split, options) -> learned once: the defaults serve every table
    for title, changes, arms in TABLES:
        print(f"\n| {title}: features | {' | '.join(label for label, _ in changes)} |")
        print(f"|---|{'---|' * len(changes)}")
        for arm, options in arms:
            acc: dict[str, list[float]] = {}
            change: dict[str, list[float]] = {}
            for split in splits:
                key = (split.name, tuple(sorted(options.items())))
                if key not in learned:
                    learned[key] = learn(split, folds, args.seed, options)
                a, c = measure(split, learned[key], changes, options)
                for k in a:
                    acc.setdefault(k, []).extend(a[k])
                    change.setdefault(k, []).extend(c[k])
            print(f"| {arm} | " + " | ".join(f"{np.mean(acc[k]):.3f} ({np.mean(change[k]):.2f})" for k, _ in changes)
                  + " |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
