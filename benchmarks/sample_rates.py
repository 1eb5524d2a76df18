"""Speech recorded at other sample rates: does a learner trained on FSDD (8 kHz) recognise the same test recordings
resampled to 16, 44.1 and 48 kHz? Once with the mel filters up to :data:`modalities.auditory.F_MAX` (4 kHz, the
default) and once up to each recording's own Nyquist frequency (``f_max=None``, the default before).

    .venv/bin/python benchmarks/sample_rates.py [--splits fsdd-2spk-A,fsdd-2spk-B] [--folds 1,2] [--seed 0]

For each fold, RBCIL learns the training recordings at 8 kHz with the auditory defaults (``real_data.py``'s folds
and features). Each test recording is then resampled (``scipy.signal.resample_poly``) and perceived again with the
same ``f_max``. The script prints the learner's accuracy at each rate and the mean absolute change of c0..c9 against
the 8 kHz features (dB-scale coefficients, over the frames both share). An 8 kHz recording holds nothing above
4 kHz, so this measures the features' dependence on the rate alone, not what a wideband recording would add.
One torch thread.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import torch
from scipy.signal import resample_poly

sys.path.insert(0, str(Path(__file__).resolve().parent))
import real_data as rd  # noqa: E402
from cimodel.experiments.protocol import run_experiment  # noqa: E402
from modalities.auditory import F_MAX, extract, read_wav  # noqa: E402

RATES = ((1, 1), (2, 1), (11025, 2000), (6, 1))
"""Resampling factors (up, down) of the 8 kHz recordings: 8, 16, 44.1 and 48 kHz."""


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--splits", default="fsdd-2spk-A,fsdd-2spk-B", help="comma-separated FSDD splits of real_data.py")
    ap.add_argument("--folds", default="1,2", help="comma-separated fold numbers (1-based)")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    names = [s for s in args.splits.split(",") if s]
    if not all(n.startswith("fsdd") for n in names):
        ap.error("--splits: FSDD splits only (speech)")
    folds = [int(f) - 1 for f in args.folds.split(",")]
    print(f"| f_max | {' | '.join(f'{8000 * u // d} Hz' for u, d in RATES)} |")
    print(f"|---|{'---|' * len(RATES)}")
    for f_max in (F_MAX, None):
        acc: dict[int, list[float]] = {}
        change: dict[int, list[float]] = {}
        for name in names:
            split = rd.build_split(name, {}, seed=args.seed)
            # the training features with this f_max (at 8 kHz both are the same filters; recomputed to be sure)
            features = [extract(read_wav(d.audio_path), f_max=f_max) for d in split.dataset]
            for f in folds:
                exp = run_experiment(split.name, split.dataset, split.modality, settings=split.config(),
                                     seed=args.seed, folds=[f], features=features, splits=split.folds,
                                     compare_without_cp=False, baselines=False)
                fr = exp.folds[0]
                truth = [split.dataset[i].concept for i in fr.test_index]
                for up, down in RATES:
                    test = []
                    for i in fr.test_index:
                        x, sr = read_wav(split.dataset[i].audio_path)
                        y = resample_poly(x, up, down) if up != down else x
                        test.append(extract((y, sr * up // down), f_max=f_max))
                        n = min(len(test[-1]), len(features[i]))
                        change.setdefault(8000 * up // down, []).append(
                            float((test[-1][:n, :10] - features[i][:n, :10]).abs().mean()))
                    rec = fr.learner.recognize_batch(test)
                    acc.setdefault(8000 * up // down, []).append(
                        float(np.mean([fr.concept_labels.get(r.concept) == t for r, t in zip(rec, truth)])))
        label = f"{F_MAX:g} Hz (default)" if f_max is not None else "Nyquist (None)"
        print(f"| {label} | " + " | ".join(f"{np.mean(acc[r]):.3f} (c0..c9 change {np.mean(change[r]):.2f})"
                                           for r in acc) + " |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
