"""Issue 10's prototype target without the stream: cluster ALL of a concept's training demonstrations at once into a
mixture of HMMs, the best a model-based clustering could do, and see whether its clusters are the variants.

    .venv/bin/python benchmarks/concept_mixtures.py [--splits NAME,...] [--folds 1,2] [--penalties 1,2,3] [--verbose]

Per concept of each fold (its training demonstrations, the learner's HMM settings and covariance prior):

* mixtures of k HMMs for k = 1 .. min(2 * variants + 2, demonstrations / 3), each by hard EM (fit one HMM per cluster,
  move each sequence to the HMM that explains it best, up to 8 rounds) from five starts: k-means on the sequences
  resampled to 16 frames (``cimodel.learners.splitting.k_means``, the split test's start for any k; 3 seeds) and
  the average- and complete-link cuts of the DTW tree (``variant_distances.dtw``); the start with the largest
  classification log-likelihood is kept;
* **truth**: the same hard EM started from the variant labels. When it ends with a LOWER classification
  log-likelihood than the best unsupervised start at k = variants, the variant partition is not the maximum-likelihood
  one: no criterion that ranks partitions by likelihood (BIC, a likelihood-ratio test) prefers it, however well
  it searches;
* k chosen by BIC with the penalty scaled by each of ``--penalties`` (1 = Schwarz, frames as the sample size), and
  that clustering's count, share of pure clusters (>= 0.9 of one variant) and adjusted Rand index.

The number of variants bounds the search only. One torch thread.
"""
from __future__ import annotations

import argparse
import sys
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np
import torch

torch.set_num_threads(1)

sys.path.insert(0, str(Path(__file__).resolve().parent))
import real_data as rd  # noqa: E402
from variant_distances import dtw  # noqa: E402

from scipy.cluster.hierarchy import fcluster, linkage  # noqa: E402
from scipy.spatial.distance import squareform  # noqa: E402

from cimodel.clustering import adjusted_rand_index  # noqa: E402
from cimodel.learners.consolidation import mixture_bic  # noqa: E402
from cimodel.learners.rbcil import RBCIL  # noqa: E402
from cimodel.learners.splitting import (  # noqa: E402
    classification_ll, groups_of, hard_em, k_means, sequence_summary)

HARD_EM_ROUNDS = 8
KMEANS_SEEDS = 3


def fit_mixture(learner: RBCIL, seqs: list[torch.Tensor], starts: list[np.ndarray],
                k: int) -> tuple[np.ndarray, float, int]:
    """Hard EM of a k-HMM mixture from each start (``splitting.hard_em``, up to :data:`HARD_EM_ROUNDS` rounds,
    the learner's fits): the best start's (labels, classification log-likelihood, free parameters per HMM)."""
    first = iter(learner._fit_groups([g for s in starts for g in groups_of(seqs, s, k)]))
    runs = hard_em(seqs, starts, [[next(first) for _ in range(k)] for _ in starts], learner._fit_groups, 2,
                   rounds=HARD_EM_ROUNDS)
    labels, models, ll = max(runs, key=lambda r: classification_ll(r[2], r[0]))
    return labels, classification_ll(ll, labels), models[0].n_free_parameters(models[0].params)


def starts(seqs: list[torch.Tensor], k: int, dist: np.ndarray) -> list[np.ndarray]:
    if k == 1:
        return [np.zeros(len(seqs), dtype=np.int64)]
    summary = np.stack([sequence_summary(s) for s in seqs])
    out = [lab for lab in (k_means(summary, k, seed) for seed in range(KMEANS_SEEDS)) if lab is not None]
    tree = squareform(dist, checks=False)
    for method in ("average", "complete"):
        lab = fcluster(linkage(tree, method=method), t=k, criterion="maxclust") - 1
        if len(set(lab)) == k and np.bincount(lab).min() >= 2:
            out.append(lab)
    return out


def structure(labels: np.ndarray, truth: np.ndarray, k: int, n_variants: int) -> dict[str, float]:
    table = [[int(((labels == j) & (truth == v)).sum()) for v in range(n_variants)] for j in range(k)]
    purity = [max(row) / sum(row) for row in table if sum(row)]
    return {"k": k, "ari": adjusted_rand_index(table) if n_variants > 1 else float("nan"),
            "pure": float(np.mean([p >= 0.9 for p in purity])), "min_purity": min(purity)}


def concept_mixtures(split: rd.Split, fold: int, penalties: list[float]) -> list[dict[str, Any]]:
    """One row per concept of ``fold``: the truth test and, per penalty, the BIC-chosen clustering."""
    ds, fo = split.dataset, split.folds[fold]
    learner = RBCIL(split.config())
    for i in fo.train:  # the covariance prior's noise statistics, as after the training stream
        learner.noise.perceive(split.features[i])
    by_concept: dict[str, list[int]] = defaultdict(list)
    for i in fo.train:
        by_concept[ds[i].concept].append(int(i))
    rows = []
    for concept, idx in sorted(by_concept.items()):
        variants = sorted({ds[i].variant for i in idx})
        nv = len(variants)
        truth = np.array([variants.index(ds[i].variant) for i in idx])
        seqs = [split.features[i] for i in idx]
        raw = [s.numpy() for s in seqs]
        dist = np.zeros((len(seqs), len(seqs)))
        for a in range(len(seqs)):
            for b in range(a + 1, len(seqs)):
                dist[a, b] = dist[b, a] = dtw(raw[a], raw[b])
        n_frames = sum(int(s.shape[0]) for s in seqs)
        fits = {k: fit_mixture(learner, seqs, starts(seqs, k, dist), k)
                for k in range(1, max(1, min(2 * nv + 2, len(seqs) // 3)) + 1)}
        row: dict[str, Any] = {"concept": concept, "variants": nv, "n": len(seqs)}
        if nv > 1 and nv in fits:
            t_labels, t_cll, _ = fit_mixture(learner, seqs, [truth], nv)
            row["truth"] = {"cll": t_cll, "found_cll": fits[nv][1], "is_ml": t_cll >= fits[nv][1] - 1e-6,
                            **structure(t_labels, truth, nv, nv)}
            row["oracle_k"] = structure(fits[nv][0], truth, nv, nv)
        for pen in penalties:
            bic = {k: mixture_bic(cll, k, p, n_frames, pen) for k, (_lab, cll, p) in fits.items()}
            k = min(bic, key=bic.get)
            row[f"bic x{pen:g}"] = structure(fits[k][0], truth, k, nv)
        rows.append(row)
    return rows


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--splits", default="fsdd-mixed,fsdd-2spk-A,dollar1-mixed,dollar1-3wr-A")
    ap.add_argument("--folds", default="1,2", help="1-based folds")
    ap.add_argument("--penalties", default="1,2,3", help="BIC penalty scales")
    ap.add_argument("--verbose", action="store_true", help="a line per concept")
    args = ap.parse_args(argv)
    folds = [int(f) - 1 for f in args.folds.split(",")]
    penalties = [float(p) for p in args.penalties.split(",")]
    cache: dict = {}
    for name in args.splits.split(","):
        split = rd.build_split(name, cache)
        for f in folds:
            rows = concept_mixtures(split, f, penalties)
            multi = [r for r in rows if "truth" in r]
            n_ml = sum(r["truth"]["is_ml"] for r in multi)
            line = (f"{name} fold {f + 1}: variant partition is the ML one in {n_ml}/{len(multi)} concepts with 2+ "
                    f"variants; k = variants, best start: ARI {np.mean([r['oracle_k']['ari'] for r in multi]):.2f}, "
                    f"min purity {min(r['oracle_k']['min_purity'] for r in multi):.2f}")
            for pen in penalties:
                key = f"bic x{pen:g}"
                k_tot = sum(r[key]["k"] for r in rows)
                within = sum(abs(r[key]["k"] - r["variants"]) <= 1 for r in rows)
                pure = sum(r[key]["pure"] * r[key]["k"] for r in rows) / k_tot
                line += (f" | {key}: {k_tot}/{sum(r['variants'] for r in rows)} clusters, within +-1 {within}/"
                         f"{len(rows)}, pure {pure:.2f}, min {min(r[key]['min_purity'] for r in rows):.2f}")
            print(line, flush=True)
            if args.verbose:
                for r in multi:
                    t = r["truth"]
                    print(f"    {r['concept']}: {r['variants']} variants, {r['n']} demos; truth cll {t['cll']:.0f} "
                          f"vs found {t['found_cll']:.0f} (ML: {t['is_ml']}), truth after EM ARI {t['ari']:.2f}; "
                          f"found ARI {r['oracle_k']['ari']:.2f}; "
                          + ", ".join(f"{p}: k {r[p]['k']} ARI {r[p]['ari']:.2f}" for p in r if p.startswith("bic")),
                          flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
