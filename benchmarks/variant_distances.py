"""Is eq. 19 the limit? How well other distances between one-demonstration exemplars tell a concept's variants apart
(issue 10's prototype target), on the exemplars and folds of ``real_data.py``'s distance measurement.

    .venv/bin/python benchmarks/variant_distances.py [--splits NAME,...] [--folds 1,2] [--scale-normalise]
                                                     [--learn]

For the same sample of each concept's training demonstrations (``real_data.pick_exemplars``, 8 per variant), the
AUC = P(a between-variant distance > a within-variant one) of:

* ``eq19``: Kulic's pseudo-distance between their exemplar HMMs (eqs. 18-19, the learner's defaults), as
  ``real_data.py --distances-only`` prints it;
* ``summary16``: Euclidean distance between the sequences resampled to 16 frames, features standardised over the
  fold's training frames (the representation the split test's 2-means starts from, ``cimodel.learners.splitting``);
* ``dtw`` / ``dtw_z``: dynamic time warping (Euclidean frame cost, the path's cost over the two lengths) on the raw /
  standardised features: a template matcher's distance, no model at all.

and, for each, an upper bound on clustering by it: the share of a concept's sampled exemplars that the best cut of
the complete-link tree (chosen per concept, labels in hand) puts in clusters of >= 3 with purity >= 0.9, averaged
over the concepts with two or more variants. Each distance's pairs are the same.

``--scale-normalise`` (gestures only) first rescales each gesture's displacements so that its path's bounding-box
diagonal is the split's median (the $1 recogniser's scale step; the visual features are scale variant, as the paper
notes). ``--learn`` also runs RBCIL and the batch HMMs on the chosen folds of those features (``real_data.run_split``).
One torch thread.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import torch

torch.set_num_threads(1)

sys.path.insert(0, str(Path(__file__).resolve().parent))
import real_data as rd  # noqa: E402

from scipy.cluster.hierarchy import fcluster, linkage  # noqa: E402
from scipy.spatial.distance import squareform  # noqa: E402

from cimodel.learners.splitting import sequence_summary  # noqa: E402

DISTANCES = ("eq19", "summary16", "dtw", "dtw_z")


def dtw(a: np.ndarray, b: np.ndarray) -> float:
    """DTW between ``a`` [n, D] and ``b`` [m, D] (steps (1,0), (0,1), (1,1), Euclidean frame cost), over n + m.

    Row by row: with ``a_j = c_ij + min(D[i-1, j], D[i-1, j-1])`` and ``R`` the running sum of row i's costs,
    ``D[i, j] = R_j + min_{k <= j}(a_k - R_k)``, so each row is one cumulative minimum."""
    cost = np.sqrt(((a[:, None, :] - b[None, :, :]) ** 2).sum(-1))
    prev = np.concatenate([[0.0], np.full(len(b), np.inf)])
    for row in cost:
        step = row + np.minimum(prev[1:], prev[:-1])
        run = np.cumsum(row)
        prev = np.concatenate([[np.inf], run + np.minimum.accumulate(step - run)])
    return float(prev[-1] / (len(a) + len(b)))


def scale_normalised(features: list[torch.Tensor]) -> list[torch.Tensor]:
    """Each displacement sequence scaled so that its path's bounding-box diagonal is the median over ``features``."""
    diag = []
    for f in features:
        path = torch.cumsum(f, 0)
        diag.append(max(float(torch.linalg.norm(path.max(0).values - path.min(0).values)), 1e-9))
    ref = float(np.median(diag))
    return [f * (ref / d) for f, d in zip(features, diag)]


def best_pure_share(d: np.ndarray, labels: list[str], min_size: int = 3, purity: float = 0.9) -> float:
    """An upper bound on clustering one concept's exemplars by the distances ``d``: the largest share of them that
    lands in clusters of ``min_size`` or more with purity >= ``purity``, over every cut of the complete-link tree
    (every D_cutoff a threshold rule could pick, chosen per concept with the labels in hand)."""
    n = len(labels)
    if n < 2:
        return float("nan")
    tree = linkage(squareform(d, checks=False), method="complete")
    lab = np.asarray(labels)
    best = 0.0
    for height in np.concatenate([[0.0], tree[:, 2]]):
        clusters = fcluster(tree, t=height, criterion="distance")
        good = 0
        for c in np.unique(clusters):
            members = lab[clusters == c]
            if len(members) >= min_size and np.unique(members, return_counts=True)[1].max() >= purity * len(members):
                good += len(members)
        best = max(best, good / n)
    return best


def fold_measures(split: rd.Split, fold: int) -> dict[str, tuple[float, float]]:
    """(AUC, mean over concepts of :func:`best_pure_share`) of each of :data:`DISTANCES` on ``fold``'s sampled
    exemplars."""
    frames = torch.cat([split.features[i] for i in split.folds[fold].train]).to(torch.float64)
    mu, sd = frames.mean(0), frames.std(0) + 1e-12
    eq19 = rd.exemplar_distances(split, fold, {})
    pairs: dict[str, tuple[list[float], list[float]]] = {k: ([], []) for k in DISTANCES}
    shares: dict[str, list[float]] = {k: [] for k in DISTANCES}
    for concept, idx, lab in rd.pick_exemplars(split, fold):
        raw = [split.features[i].to(torch.float64) for i in idx]
        z = [(s - mu) / sd for s in raw]
        summary = np.stack([sequence_summary(s) for s in z])
        d = {k: np.zeros((len(idx), len(idx))) for k in DISTANCES}
        d["eq19"] = eq19["matrices"][concept]
        for a in range(len(idx)):
            for b in range(a + 1, len(idx)):
                d["summary16"][a, b] = float(np.linalg.norm(summary[a] - summary[b]))
                d["dtw"][a, b] = dtw(raw[a].numpy(), raw[b].numpy())
                d["dtw_z"][a, b] = dtw(z[a].numpy(), z[b].numpy())
        for k in DISTANCES:
            m = np.triu(d[k], 1)
            m = m + m.T
            for a in range(len(idx)):
                for b in range(a + 1, len(idx)):
                    pairs[k][0 if lab[a] == lab[b] else 1].append(float(m[a, b]))
            if len(set(lab)) > 1:
                shares[k].append(best_pure_share(m, lab))
    return {k: (rd.separation_auc(*pairs[k]), float(np.mean(shares[k]))) for k in DISTANCES}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--splits", default="fsdd-2spk-A,fsdd-mixed,dollar1-mixed,dollar1-3wr-A")
    ap.add_argument("--folds", default="1,2", help="1-based folds")
    ap.add_argument("--scale-normalise", action="store_true", help="gestures: normalise each path's size first")
    ap.add_argument("--learn", action="store_true", help="also run RBCIL and the batch HMMs on these folds")
    args = ap.parse_args(argv)
    folds = [int(f) - 1 for f in args.folds.split(",")]
    cache: dict = {}
    print("AUC (between-variant > within-variant) and, after /, the best share of a concept's exemplars in pure "
          "clusters of >= 3 (complete link, any cut)", flush=True)
    print(f"{'split':20s} fold " + " ".join(f"{k:>13s}" for k in DISTANCES), flush=True)
    for name in args.splits.split(","):
        split = rd.build_split(name, cache)
        if args.scale_normalise:
            if split.modality != "visual":
                print(f"{name}: --scale-normalise is for the gestures; skipped")
                continue
            split.features = scale_normalised(split.features)
        for f in folds:
            res = fold_measures(split, f)
            print(f"{name:20s} {f + 1:4d} " + " ".join(f"{res[k][0]:6.3f} / {res[k][1]:.2f}" for k in DISTANCES),
                  flush=True)
        if args.learn:
            for r in rd.run_split(split, folds, {}, log=lambda s: None):
                a = r["accuracy"]
                print(f"{name:20s} {r['fold'] + 1:4d} rbcil {a['rbcil']:.3f}, batch perceptual "
                      f"{a['batch_perceptual']:.3f}; perceptual prototypes {sum(r['perceptual_per_concept'].values())}"
                      f" / variants {sum(r['variants_per_concept'].values())}, pure {r['share_pure']:.2f}, "
                      f"ARI {r['variant_ari']:.2f}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
