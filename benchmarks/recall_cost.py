"""What recognition (Sec. IV-D, eqs. 2-3) costs in each recall mode (``LearnerConfig.recall``), on one fold of a
real-data split of ``benchmarks/real_data.py``: HMMs scored per test sequence and test-time seconds, against the
paper's mode (all LTM prototypes) measured in the same run.

    .venv/bin/python benchmarks/recall_cost.py [--split fsdd-mixed] [--fold 1] [--repeats 5]

The learner learns the fold's training stream once with the modality's default settings; then every mode
recognises the whole test fold (one batched bank call, :meth:`~cimodel.learners.RBCIL.recognize_batch`)
``--repeats`` times, the best time kept. One torch thread (``torch.set_num_threads(1)``).
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import torch

torch.set_num_threads(1)

sys.path.insert(0, str(Path(__file__).resolve().parent))  # real_data.py beside this script
from real_data import SPLITS, build_split  # noqa: E402

from cimodel.config import RECALL_MODES  # noqa: E402
from cimodel.experiments.protocol import learn_stream  # noqa: E402
from cimodel.learners import RBCIL, SimulatedTeacher  # noqa: E402
from cimodel.recall import candidates  # noqa: E402


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--split", default="fsdd-mixed", choices=[s for s in SPLITS if not s.startswith("signs")])
    ap.add_argument("--fold", type=int, default=1, help="1-based fold number")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    split = build_split(args.split, {}, args.seed)
    fold = split.folds[args.fold - 1]
    learner = RBCIL(split.config().replace(seed=args.seed + args.fold - 1))
    ds = split.dataset
    learn_stream(learner, [split.features[i] for i in fold.train], [ds[i].concept for i in fold.train],
                 teacher=SimulatedTeacher())
    test = [learner.validate(split.features[i]) for i in fold.test]
    mem = learner.memory
    print(f"{args.split} fold {args.fold}: {len(fold.train)} training demonstrations -> WM {mem.wm_size} exemplars, "
          f"LTM {mem.ltm_size} prototypes ({mem.n_perceptual} perceptual); {len(test)} test sequences; "
          f"default recall {learner.config.recall!r}; 1 torch thread")
    rows = {}
    for mode in RECALL_MODES:
        learner.recognize_batch(test, using=mode)  # warm-up (bank built, kernels loaded)
        best = float("inf")
        for _ in range(args.repeats):
            t = time.perf_counter()
            learner.recognize_batch(test, using=mode)
            best = min(best, time.perf_counter() - t)
        rows[mode] = (len(candidates(mem, mode)), best)
    ref_models, ref_s = rows["prototypes"]
    print("| recall | HMMs scored per test sequence | test fold s (best of "
          f"{args.repeats}) | ms per test sequence | x the paper's mode (models, time) |")
    print("|---|---|---|---|---|")
    for mode, (n, s) in rows.items():
        print(f"| {mode} | {n} | {s:.3f} | {s / len(test) * 1e3:.2f} | {n / ref_models:.2f}, {s / ref_s:.2f} |")


if __name__ == "__main__":
    main()
