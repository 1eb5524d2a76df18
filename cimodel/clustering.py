"""Complete-link clustering of a concept's exemplars and perceptual prototypes (Sec. IV-B, Try_Clustering, eq. 20).

Pure functions on a symmetric distance matrix (eq. 19), so they can be tested with hand-made matrices.

* ``D_cutoff = mu_D - K_cutoff * sigma_D`` (eq. 20), with mu_D / sigma_D the mean / (population) standard
  deviation of the distances over all unordered pairs ``i < j`` of the clustered elements (the concept's
  exemplars *and* perceptual prototypes, as the paper says "between all the exemplars and perceptual prototypes
  in the concept").
* Agglomerative complete-link clustering (``scipy.cluster.hierarchy``) cut so that every cluster's diameter
  (largest pairwise distance) is strictly below ``D_cutoff``.
* :func:`adjusted_rand_index` scores a clustering against known labels (studies: how well a concept's perceptual
  prototypes match its variants).
* A cluster makes / changes a perceptual prototype when it holds at least one perceptual prototype and one
  exemplar, or at least ``min_exemplars`` (3) exemplars (Sec. V-A). Its :attr:`Cluster.action` is then
  ``"new"`` (exemplars only), ``"update"`` (one prototype + exemplars) or ``"merge"`` (two or more prototypes).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal, Sequence

import numpy as np
import torch
from scipy.cluster.hierarchy import linkage
from scipy.spatial.distance import squareform

ClusterAction = Literal["new", "update", "merge"]

__all__ = ["Cluster", "ClusterPlan", "d_cutoff", "complete_link_clusters", "plan_clusters", "adjusted_rand_index"]


def _as_matrix(d: torch.Tensor | np.ndarray) -> np.ndarray:
    a = d.detach().cpu().numpy() if isinstance(d, torch.Tensor) else np.asarray(d)
    a = np.asarray(a, dtype=np.float64)
    if a.ndim != 2 or a.shape[0] != a.shape[1]:
        raise ValueError(f"distance matrix must be square [M, M], got shape {a.shape}")
    if not np.isfinite(a).all():
        raise ValueError("distance matrix contains NaN/Inf")
    if not (np.abs(a - a.T) <= 1e-9 + 1e-9 * np.abs(a.T)).all():  # np.allclose(a, a.T, 1e-9, 1e-9), finite a
        raise ValueError("distance matrix must be symmetric (use eq. 19)")
    a = 0.5 * (a + a.T)
    np.fill_diagonal(a, 0.0)
    return a


def _pairs(a: np.ndarray) -> np.ndarray:
    """The distances of the pairs ``i < j`` of a checked matrix, row by row (scipy's condensed form)."""
    return squareform(a, checks=False)


def d_cutoff(distances: torch.Tensor | np.ndarray, k_cutoff: float = 0.5) -> float:
    """Eq. 20 over the upper-triangle pairs ``i < j`` (population std). Needs at least 2 elements."""
    a = _as_matrix(distances)
    if a.shape[0] < 2:
        raise ValueError("d_cutoff needs at least two elements")
    return _cutoff(_pairs(a), k_cutoff)


def _cutoff(pairs: np.ndarray, k_cutoff: float) -> float:
    return float(pairs.mean() - float(k_cutoff) * pairs.std())


def complete_link_clusters(distances: torch.Tensor | np.ndarray, cutoff: float) -> list[tuple[int, ...]]:
    """Complete-link clusters whose diameter is strictly below ``cutoff``; sorted by first member, singletons kept."""
    a = _as_matrix(distances)
    return _clusters(_pairs(a), a.shape[0], cutoff)


def _clusters(condensed: np.ndarray, m: int, cutoff: float) -> list[tuple[int, ...]]:
    if m == 0:
        return []
    if m == 1:
        return [(0,)]
    # Sampled pseudo-distances can be slightly negative; complete link commutes with a constant shift, so shift
    # them (and the cutoff) to be non-negative, as scipy requires.
    shift = min(0.0, float(condensed.min()))
    z = linkage(condensed - shift, method="complete")
    # A merge is kept when the largest height below it is at most the next float below ``cutoff``: for complete
    # link the height is the diameter, so this is the strict inequality. scipy's fcluster(criterion="distance")
    # cuts the same way; this loop over the m - 1 merges is the same cut without its overhead.
    t = np.nextafter(float(cutoff) - shift, -np.inf)
    members: list[list[int]] = [[i] for i in range(m)]
    highest = [0.0] * m
    whole = [True] * m  # node not split by the cut
    for left, right, height, _ in z.tolist():
        left, right = int(left), int(right)
        h = max(height, highest[left], highest[right])
        highest.append(h)
        members.append(members[left] + members[right])
        whole.append(h <= t)
    clusters, todo = [], [2 * m - 2]
    while todo:  # the largest whole subtrees, from the root down
        node = todo.pop()
        if whole[node]:
            clusters.append(tuple(sorted(members[node])))
        else:
            k = node - m
            todo.extend((int(z[k, 0]), int(z[k, 1])))
    return sorted(clusters, key=lambda c: c[0])


@dataclass(frozen=True)
class Cluster:
    """One complete-link cluster over element indices; ``prototypes`` / ``exemplars`` split ``members``."""

    members: tuple[int, ...]
    exemplars: tuple[int, ...]
    prototypes: tuple[int, ...]
    diameter: float

    @property
    def action(self) -> ClusterAction:
        if not self.prototypes:
            return "new"
        return "update" if len(self.prototypes) == 1 else "merge"


@dataclass(frozen=True)
class ClusterPlan:
    """Result of :func:`plan_clusters`: the cutoff of eq. 20, every cluster, and those that qualify."""

    cutoff: float
    clusters: tuple[Cluster, ...]
    qualifying: tuple[Cluster, ...]


def plan_clusters(
    distances: torch.Tensor | np.ndarray,
    is_prototype: Sequence[bool],
    k_cutoff: float = 0.5,
    min_exemplars: int = 3,
) -> ClusterPlan:
    """Cluster elements (exemplars and perceptual prototypes of one concept) and pick the qualifying clusters.

    A cluster qualifies iff its diameter < D_cutoff (by construction) and it holds (>= 1 prototype and >= 1
    exemplar) or (>= ``min_exemplars`` exemplars).
    """
    a = _as_matrix(distances)
    flags = [bool(f) for f in is_prototype]
    if len(flags) != a.shape[0]:
        raise ValueError(f"is_prototype has {len(flags)} entries for a {a.shape[0]}x{a.shape[0]} distance matrix")
    if a.shape[0] < 2:
        return ClusterPlan(float("nan"), tuple(Cluster((i,), () if flags[i] else (i,), (i,) if flags[i] else (), 0.0)
                                                 for i in range(a.shape[0])), ())
    pairs = _pairs(a)
    cut = _cutoff(pairs, k_cutoff)
    clusters, qualifying = [], []
    for members in _clusters(pairs, a.shape[0], cut):
        idx = np.array(members)
        diameter = float(a[np.ix_(idx, idx)].max()) if len(members) > 1 else 0.0
        protos = tuple(i for i in members if flags[i])
        exs = tuple(i for i in members if not flags[i])
        c = Cluster(members, exs, protos, diameter)
        clusters.append(c)
        if len(members) > 1 and diameter < cut and ((protos and exs) or len(exs) >= min_exemplars):
            qualifying.append(c)
    return ClusterPlan(cut, tuple(clusters), tuple(qualifying))


def adjusted_rand_index(table: Sequence[Sequence[int]] | np.ndarray) -> float:
    """Adjusted Rand index (Hubert & Arabie, 1985) of a contingency table, ``table[i][j]`` = items of cluster i with
    label j: 1 when the clusters are exactly the labels, about 0 for a chance assignment; impure clusters and a
    label spread over several clusters both lower it. NaN for fewer than 2 items.

    Raises:
        ValueError: not a 2-D table of counts >= 0.
    """
    t = np.asarray(table)
    if t.ndim != 2 or not np.issubdtype(t.dtype, np.integer) or (t < 0).any():
        raise ValueError(f"a contingency table must be a 2-D array of counts >= 0, got {t.dtype} of shape {t.shape}")
    n = int(t.sum())
    if n < 2:
        return float("nan")
    pairs = lambda v: float(sum(math.comb(int(x), 2) for x in np.ravel(v)))  # noqa: E731
    both, rows, cols = pairs(t), pairs(t.sum(1)), pairs(t.sum(0))
    expected, most = rows * cols / math.comb(n, 2), (rows + cols) / 2
    return 1.0 if most == expected else (both - expected) / (most - expected)
