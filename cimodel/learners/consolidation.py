"""Consolidation: a concept's perceptual prototypes re-clustered at once into a mixture of HMMs chosen by BIC
(issue 10; not in the paper).

Learning one demonstration at a time, the learner settles each prototype's extent from a few early exemplars
(Alg. 1, lines 7 and 24-33) and never revisits it. Consolidation revisits them all together once a stream has been
learnt, as a "sleep" step. The sequences that a concept's perceptual prototypes store are re-partitioned by a
mixture of k HMMs:

1. for each k from 1 up to ``k_max``, by hard EM (:func:`~cimodel.learners.splitting.hard_em`) from up to three
   starts, those that group the sequences differently: k-means on the sequences resampled to 16 frames
   (:func:`~cimodel.learners.splitting.k_means`, :data:`KMEANS_STARTS` seeds), the average-link cut of the same
   summaries, and the prototypes' own partition when it has k clusters. All starts run in lockstep with short,
   warm-started fits (:data:`SEARCH_ITER` Baum-Welch iterations). The start with the largest classification
   log-likelihood is kept. This upward search stops once :data:`STOP_AFTER_WORSE` k in a row score worse, by the
   BIC of step 3, than the best so far;
2. a downward pass (:func:`merge_down`): from the largest k searched down to 2, every merge of two clusters of
   the best k-mixture starts a (k - 1)-mixture, kept when it explains the sequences better than the best found
   for k - 1. Hard EM alone cannot take a subgroup out of a cluster whose HMM was trained on it (fsdd-2spk-B: one
   speaker's "four" kept with the "sevens", although the digits' own partition explains the recordings better);
3. k chosen by BIC, the Schwarz penalty (frames as the sample size) scaled by ``penalty``:
   ``-2 log L_c + penalty * (k p + k - 1) log(frames)``, ``p`` the free parameters of one HMM;
4. the chosen mixture's HMMs are trained on to the learner's ``n_iter`` / ``tol``.

Measured by clustering whole concepts (``benchmarks/concept_mixtures.py``, ``benchmarks/README.md`` "Without the
stream"): with ``penalty = 1`` a concept splits by speaker or writer, with 3 its variants merge. ``penalty = 2``
puts nearly every concept within one cluster of its variants, and the clusters are pure on two speakers and on the
generated signs. Where the recordings' maximum-likelihood partition is not the variants (four speakers saying 8
and 9; a check and a v) no penalty gives pure prototypes. In the learner: ``benchmarks/README.md``, "Consolidation
when the stream ends" and "The search's downward pass".
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from itertools import combinations
from typing import Any, Sequence

import numpy as np
import torch
from scipy.cluster.hierarchy import fcluster, linkage

from cimodel.learners.splitting import Fit, classification_ll, groups_of, hard_em, k_means, sequence_summary

__all__ = ["MixturePartition", "mixture_partition", "merge_down", "mixture_bic", "same_partition", "EXTRA_CLUSTERS"]

KMEANS_STARTS = 1
"""Seeds of the k-means start (each the best of ``splitting.KMEANS_RESTARTS`` restarts). One since the downward
pass: three cost about a fifth more time for no better structure (``benchmarks/README.md``, "The search's downward
pass")."""
SEARCH_ITER = 5
"""Baum-Welch iterations of each fit during the search (starts and hard-EM refits, warm-started); the chosen
mixture's HMMs are then trained on to the learner's ``n_iter`` / ``tol``."""
STOP_AFTER_WORSE = 2
"""The search over k stops when this many k in a row score worse than the best so far."""
EXTRA_CLUSTERS = 2
"""The learner searches k up to its concept's perceptual prototypes + this many (they split by subject far more
often than they lump variants: ``benchmarks/README.md``, "Without the stream")."""


_Fitted = tuple[float, np.ndarray, list[Any]]
"""The best k-mixture of a search: (classification log-likelihood, labels, one HMM per cluster)."""


@dataclass
class MixturePartition:
    """The BIC-chosen mixture: ``labels[i]`` the cluster of sequence i (0 .. k-1), ``models`` one HMM per cluster,
    ``bic`` its penalised criterion (lower is better)."""

    labels: list[int]
    models: list[Any]
    bic: float


def _starts(summary: np.ndarray, z: np.ndarray, k: int, seed: int, current: np.ndarray | None,
            min_size: int) -> list[np.ndarray]:
    if k == 1:
        return [np.zeros(len(z), dtype=np.int64)]
    out = [lab for lab in (k_means(summary, k, seed + i) for i in range(KMEANS_STARTS)) if lab is not None]
    out.append(fcluster(linkage(z, method="average"), t=k, criterion="maxclust") - 1)
    if current is not None and len(set(current.tolist())) == k:
        out.append(current)
    kept: list[np.ndarray] = []
    for s in out:  # starts that group the sequences alike would end alike: fit each partition once
        if len(set(s.tolist())) == k and np.bincount(s, minlength=k).min() >= min_size \
                and not any(same_partition(s.tolist(), t.tolist()) for t in kept):
            kept.append(s)
    return kept


def mixture_partition(seqs: Sequence[torch.Tensor], fit: Fit, seed: int, *, k_max: int, penalty: float,
                      min_size: int = 2, current: Sequence[int] | None = None) -> MixturePartition | None:
    """The mixture of HMMs that BIC (penalty scaled by ``penalty``) prefers for ``seqs`` among k = 1 .. ``k_max``
    clusters of at least ``min_size`` sequences each (module docstring); ``current``: the present partition, one
    more start. None when no k has a start (fewer than ``min_size`` sequences)."""
    seqs = list(seqs)
    if len(seqs) < min_size:
        return None
    summary = np.stack([sequence_summary(s) for s in seqs])
    z = (summary - summary.mean(0)) / (summary.std(0) + 1e-12)
    cur = None if current is None else np.asarray(current, dtype=np.int64)
    n_frames = sum(int(s.shape[0]) for s in seqs)
    fits: dict[int, _Fitted] = {}

    def bic(k: int) -> float:
        models = fits[k][2]
        return mixture_bic(fits[k][0], k, models[0].n_free_parameters(models[0].params), n_frames, penalty)

    best, worse = math.inf, 0
    for k in range(1, max(1, min(k_max, len(seqs) // min_size)) + 1):
        starts = _starts(summary, z, k, seed, cur, min_size)
        if not starts:
            continue
        fits[k] = _search(seqs, starts, k, fit, min_size)
        if bic(k) < best:
            best, worse = bic(k), 0
        else:
            worse += 1
            if worse == STOP_AFTER_WORSE:
                break
    if not fits:
        return None
    merge_down(seqs, fits, fit, min_size)
    k = min(fits, key=bic)
    _cll, labels, models = fits[k]
    # the chosen partition's HMMs, trained to the config's n_iter / tol from the search's
    return MixturePartition([int(v) for v in labels], fit(groups_of(seqs, labels, k), start=models), bic(k))


def _search(seqs: list[torch.Tensor], starts: list[np.ndarray], k: int, fit: Fit, min_size: int) -> _Fitted:
    """Hard EM of a k-HMM mixture from every start in lockstep, short warm fits (the search ranks partitions; the
    chosen one is refitted): the start that ends with the largest classification log-likelihood."""
    first = iter(fit([g for s in starts for g in groups_of(seqs, s, k)], n_iter=SEARCH_ITER))
    runs = hard_em(seqs, starts, [[next(first) for _ in range(k)] for _ in starts], fit, min_size, warm=True,
                   n_iter=SEARCH_ITER)
    return max(((classification_ll(ll, lab), lab, m) for lab, m, ll in runs), key=lambda r: r[0])


def merge_down(seqs: Sequence[torch.Tensor], fits: dict[int, _Fitted], fit: Fit, min_size: int) -> None:
    """The downward pass (in place): from the largest k searched down, every partition made by merging two
    clusters of the best k-mixture starts a (k-1)-mixture (hard EM, in lockstep), which replaces the best one
    found for k-1 when it explains the sequences better (larger classification log-likelihood).

    Hard EM cannot move a subgroup out of a cluster whose HMM has been trained on it: a speaker's "four" kept with
    the "sevens" of both speakers, its right place reachable only through k + 1 clusters where it stands alone.
    """
    seqs = list(seqs)
    for k in sorted(fits, reverse=True):
        if k - 1 not in fits:
            continue
        labels = np.asarray(fits[k][1])
        starts: list[np.ndarray] = []
        for a, b in combinations(range(k), 2):
            lab = np.where(labels == b, a, labels)
            lab = np.unique(lab, return_inverse=True)[1].astype(np.int64)
            if not any(same_partition(lab.tolist(), t.tolist())
                       for t in [*starts, np.asarray(fits[k - 1][1])]):
                starts.append(lab)
        if starts:
            found = _search(seqs, starts, k - 1, fit, min_size)
            if found[0] > fits[k - 1][0]:
                fits[k - 1] = found


def mixture_bic(cll: float, k: int, n_params: int, n_frames: int, penalty: float = 1.0) -> float:
    """BIC of a k-HMM mixture with classification log-likelihood ``cll``, ``n_params`` free parameters per HMM
    (k - 1 more for the mixing proportions), the Schwarz penalty over ``n_frames`` frames scaled by ``penalty``."""
    return -2.0 * cll + float(penalty) * (k * n_params + k - 1) * math.log(n_frames)


def same_partition(a: Sequence[int], b: Sequence[int]) -> bool:
    """Whether two labelings group the items the same way (up to renaming the clusters)."""
    pairs = set(zip(a, b))
    return len(pairs) == len(set(a)) == len(set(b))
