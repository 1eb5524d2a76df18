"""The paper's vague points, measured on the default reproduction data (generated signs, visual {dx, dy}).

    python benchmarks/vague_points.py [--folds 5] [--modality visual]
    python benchmarks/vague_points.py --fusion ../shared/data/fsdd [--folds 5]

For every option of the learner that settles a point the paper leaves open, runs the same 5-fold RBCIL
protocol (same folds, same presentation order, one torch thread) and prints test accuracy, perceptual
prototypes per fold, prototypes that hold more than one perceptual variant, and the mean first reward over
the first 30 training demonstrations. The literal reading (the default) is the first row.

``--fusion FSDD_FOLDER`` measures the fusion rule for a concept a modality holds no prototype of (eq. 24's
missing term, :data:`cimodel.fusion.MISSING_RULES`) on the fusion experiment of ``cimodel run scenario1
--modality all --fsdd FOLDER``: the same visual, motor and auditory learners (paper settings, 5 folds), every
combination of modalities, recognising with all prototypes (the paper's choice) and with perceptual prototypes
only (where concepts without a prototype in some modality do occur).
"""

from __future__ import annotations

import argparse
import time
from collections import Counter

import numpy as np
import torch

torch.set_num_threads(1)

from cimodel.experiments import Dataset, generate_signs  # noqa: E402
import modalities  # noqa: E402
from cimodel.experiments.fusion_runs import run_fusion  # noqa: E402
from cimodel.experiments.protocol import features_for, run_experiment  # noqa: E402
from cimodel.experiments.reproduce import scenario1_dataset  # noqa: E402
from cimodel.fusion import MISSING_RULES  # noqa: E402

OPTIONS = [
    ("literal defaults (ll_min raw, conceptual update line 11, eq. 18 generated)", {}),
    ("ll_min per frame", {"ll_min_mode": "per_frame"}),
    ("conceptual prototype also absorbs line-8 demos", {"conceptual_update": "all"}),
    ("eq. 18 on the models' own training sequences", {"distance_source": "training"}),
    ("update_mode retrain (Baum-Welch on stored sequences)", {"update_mode": "retrain"}),
]


def mixed_prototypes(fr, ds, order_features) -> int:
    """Perceptual prototypes whose sequences come from more than one (concept, variant)."""
    def sig(x: torch.Tensor) -> tuple:
        return (int(x.shape[0]), round(float(x.double().sum()), 6), round(float(x.double().abs().sum()), 6))

    key_of = {sig(order_features[i]): ds[i].key for i in range(len(ds))}
    n = 0
    for p in fr.learner.memory.ltm.perceptual():
        keys = Counter(key_of.get(sig(s)) for s in p.sequences)
        keys.pop(None, None)
        n += len(keys) > 1
    return n


def fusion_rules(fsdd: str, n_folds: int) -> None:
    """Fused accuracy and eq. 26 confidence per missing-term rule, recognition mode and modality combination."""
    ds = scenario1_dataset(0, fsdd)
    motor = [torch.as_tensor(d.motor) for d in ds]
    splits = ds.split_kfold(5, 0)[:n_folds]
    exps = {}
    for m in ("visual", "motor", "auditory"):
        t = time.perf_counter()
        exps[m] = run_experiment(m, ds, m, features=features_for(ds, m), motor_programs=motor, splits=splits,
                                 compare_without_cp=False, baselines=False)
        print(f"{m}: accuracy {exps[m].accuracies().mean():.4f}, {time.perf_counter() - t:.0f} s")
    for using in ("prototypes", "perceptual"):
        gaps = sum(len(set(e.dataset.concept_names) - {f.concept_labels[p.concept] for p in f.learner.memory.ltm
                                                         if using == "prototypes" or p.kind == "perceptual"})
                   for e in exps.values() for f in e.folds)
        print(f"\nrecognition with {using}: (fold, modality, concept) triples without a model: {gaps}")
        rows = {rule: run_fusion(exps, using=using, missing=rule).summary() for rule in MISSING_RULES}
        print(f"{'modalities':<24s}" + "".join(f"{rule + ' acc':>14s}{'conf':>8s}" for rule in MISSING_RULES))
        for combo in rows["worst"]:
            print(f"{combo:<24s}" + "".join(f"{rows[r][combo]['accuracy_mean']:>14.4f}"
                                            f"{rows[r][combo]['confidence_mean']:>8.3f}" for r in MISSING_RULES))


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--folds", type=int, default=5)
    ap.add_argument("--fusion", metavar="FSDD_FOLDER", default=None,
                    help="measure the fusion rule for missing terms on the FSDD fusion experiment instead")
    ap.add_argument("--modality", default="visual", choices=["visual", "motor"])
    ap.add_argument("--covariance", default=None, choices=["diag", "full"], help="override the modality default")
    ap.add_argument("--smoothing", type=int, default=None, help="visual path smoothing window (0: raw {dx, dy})")
    args = ap.parse_args()
    if args.fusion:
        fusion_rules(args.fusion, args.folds)
        return
    ds = Dataset(generate_signs(seed=0, with_motor=args.modality == "motor"))
    extract_kwargs = {} if args.smoothing is None or args.modality != "visual" else {"smoothing": args.smoothing}
    feats = features_for(ds, args.modality, **extract_kwargs)
    splits = ds.split_kfold(5, 0)[: args.folds]
    settings = modalities.get(args.modality).config(**({"covariance_type": args.covariance} if args.covariance else {}))
    print(f"{args.modality}: {len(ds)} generated demonstrations, {args.folds} folds, settings {settings}")
    print(f"{'option':<74s} {'accuracy':>15s} {'protos/fold':>22s} {'mixed':>6s} {'reward 1-30':>11s} {'s':>6s}")
    for label, opts in OPTIONS:
        t = time.perf_counter()
        rows = run_experiment(label, ds, args.modality, settings=settings.replace(**opts), features=feats,
                              splits=splits, compare_without_cp=False, baselines=False).folds
        acc = np.array([r.accuracy["prototypes"] for r in rows])
        protos = [int(sum(r.prototypes_per_concept.values())) for r in rows]
        mixed = sum(mixed_prototypes(r, ds, feats) for r in rows)
        early = np.mean([np.mean(r.first_rewards[:30]) for r in rows])
        print(f"{label:<74s} {acc.mean():.4f}±{acc.std(ddof=1) if len(acc) > 1 else 0:.4f} {str(protos):>22s} "
              f"{mixed:>6d} {early:>+11.3f} {time.perf_counter() - t:6.1f}")
    t = time.perf_counter()
    for order in ("creation", "exemplars"):
        rows = run_experiment(order, ds, args.modality,
                              settings=settings.replace(conceptual_prototypes=False, untried_order=order),
                              features=feats, splits=splits, compare_without_cp=False, baselines=False).folds
        acc = np.array([r.accuracy["prototypes"] for r in rows])
        early = np.mean([np.mean(r.first_rewards[:30]) for r in rows])
        protos = [int(sum(r.prototypes_per_concept.values())) for r in rows]
        print(f"{'no conceptual prototypes, untried concepts in ' + order + ' order':<74s} "
              f"{acc.mean():.4f}±{acc.std(ddof=1) if len(acc) > 1 else 0:.4f} {str(protos):>22s} {'':>6s} "
              f"{early:>+11.3f} {time.perf_counter() - t:6.1f}")
        t = time.perf_counter()


if __name__ == "__main__":
    main()
