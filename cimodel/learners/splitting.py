"""The split test of a perceptual prototype: one HMM against two, by BIC (issue 10).

A perceptual prototype should encode ONE variant of its concept (Sec. IV-B). On real gestures a prototype often
encodes several: the eq. 19 distances between one-demonstration exemplars do not separate the variants well
enough (``benchmarks/real_data_notes.md`` 2c), and absorption (Alg. 1 line 7) then grows the prototype that was
made. HMMs fitted on several sequences each tell the variants apart far better (batch HMMs trained per variant
assign it right 0.87-1.00 of the time), so the learner tests its prototypes with models, not distances:

1. split the prototype's stored sequences in two by 2-means on a fixed-length summary (each sequence resampled to
   :data:`SUMMARY_POINTS` frames, standardised; the best of :data:`KMEANS_RESTARTS` seeded starts);
2. refine by hard EM: fit one HMM per half (Baum-Welch), move each sequence to the half whose HMM explains it
   better, up to :data:`HARD_EM_ROUNDS` times;
3. compare BIC (Schwarz) of one HMM on all sequences against the two-component mixture (its classification
   log-likelihood, mixing proportions included): split when the mixture's BIC is lower.

:func:`merge_delta_bic` is the same comparison the other way round, for two existing prototypes and one HMM
fitted on both: the learner merges them when the one HMM wins.

Not in the paper, which never revisits a prototype once made; ``LearnerConfig.split_test="none"`` is its reading.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Callable, Sequence

import numpy as np
import torch

from cimodel.hmm import HMMBank

__all__ = ["SplitResult", "bic_split", "merge_delta_bic", "sequence_summary", "k_means", "two_means", "hard_em",
           "classification_ll", "groups_of", "SUMMARY_POINTS",
           "KMEANS_RESTARTS", "HARD_EM_ROUNDS", "SPLIT_GROWTH"]

SUMMARY_POINTS = 16
"""Frames each sequence is resampled to (nearest frame, evenly spaced) for the 2-means start."""
KMEANS_RESTARTS = 5
"""Seeded 2-means starts; the one with the smallest within-cluster sum of squares is kept."""
HARD_EM_ROUNDS = 4
"""Most reassignment rounds of the hard-EM refinement (it stops earlier when no sequence moves)."""
SPLIT_GROWTH = 1.5
"""A prototype is tested when it reaches ``split_min`` demonstrations and then each time it has grown by this
factor since the last test point (``split_min``, x1.5, x1.5^2, ...): a few tests per prototype, not one per
absorption."""

Fit = Callable[..., list[Any]]
"""Fits one fresh HMM per group of sequences, in one batched call (the learner's ``_fit_groups``); with
``start=models`` it begins each fit from a copy of those models instead (:func:`hard_em`'s ``warm``), with
``n_iter=N`` it runs at most N Baum-Welch iterations."""


@dataclass
class SplitResult:
    """The two-HMM alternative to one prototype: ``labels[i]`` (0 or 1) is the half of sequence i,
    ``models`` the HMMs of the halves, ``delta_bic`` = BIC(one HMM) - BIC(two): positive favours the split."""

    labels: list[int]
    models: list[Any]
    delta_bic: float


def sequence_summary(seq: torch.Tensor, points: int = SUMMARY_POINTS) -> np.ndarray:
    """``seq`` [T, D] resampled to ``points`` evenly spaced frames (nearest frame) and flattened."""
    idx = torch.linspace(0, int(seq.shape[0]) - 1, points).round().long()
    return seq[idx].detach().to(torch.float64).flatten().numpy()


def k_means(x: np.ndarray, k: int, seed: int, restarts: int = KMEANS_RESTARTS, iters: int = 50) -> np.ndarray | None:
    """k-means labels of the rows of ``x`` (standardised per column), the best of ``restarts`` seeded starts by the
    within-cluster sum of squares, or None when no start gives ``k`` non-empty clusters."""
    z = (x - x.mean(0)) / (x.std(0) + 1e-12)
    rng = np.random.default_rng(seed)
    best: tuple[float, np.ndarray] | None = None
    for _ in range(restarts):
        centres = z[rng.choice(len(z), k, replace=False)]
        labels = np.zeros(len(z), dtype=np.int64)
        for _ in range(iters):
            new = np.argmin(((z[:, None, :] - centres[None]) ** 2).sum(-1), axis=1)
            if np.bincount(new, minlength=k).min() == 0:
                break
            converged = bool((new == labels).all())
            labels = new
            centres = np.stack([z[labels == j].mean(0) for j in range(k)])
            if converged:
                break
        if np.bincount(labels, minlength=k).min() == 0:
            continue
        sse = float(((z - centres[labels]) ** 2).sum())
        if best is None or sse < best[0]:
            best = (sse, labels.copy())
    return None if best is None else best[1]


def two_means(x: np.ndarray, seed: int, restarts: int = KMEANS_RESTARTS, iters: int = 50) -> np.ndarray | None:
    """2-means labels of the rows of ``x`` (:func:`k_means` with k = 2), the split test's start."""
    return k_means(x, 2, seed, restarts, iters)


def groups_of(seqs: Sequence[torch.Tensor], labels: Sequence[int] | np.ndarray, k: int) -> list[list[torch.Tensor]]:
    """The sequences of each of the ``k`` clusters that ``labels`` assigns."""
    return [[s for s, lab in zip(seqs, labels) if lab == j] for j in range(k)]


def hard_em(seqs: Sequence[torch.Tensor], starts: Sequence[np.ndarray], models: Sequence[list[Any]], fit: Fit,
            min_size: int, rounds: int = HARD_EM_ROUNDS, warm: bool = False,
            n_iter: int | None = None) -> list[tuple[np.ndarray, list[Any], torch.Tensor]]:
    """Hard EM of mixtures of HMMs, one per start, run in lockstep so that each round scores every start's HMMs in
    one bank call and refits them in one batched ``fit`` call. Start i is the partition ``starts[i]`` with
    ``models[i]`` (one HMM per cluster) fitted on it. Each round every sequence moves to the HMM of its mixture that
    explains it best and the HMMs are refitted, up to ``rounds`` times. A start stops when nothing moves, or when a
    move would leave a cluster with fewer than ``min_size`` sequences; it then keeps its last partition. ``warm``:
    each refit starts from the cluster's HMM of the round before (``fit(groups, start=models)``), not afresh;
    ``n_iter``: at most this many Baum-Welch iterations per refit (``fit(groups, n_iter=...)``). Returns, per
    start, the labels, the HMMs and their log-likelihoods ``[len(seqs), k]`` (float64)."""
    labels = [np.asarray(s) for s in starts]
    models = [list(m) for m in models]
    lls: list[torch.Tensor] = [torch.empty(0)] * len(labels)
    active = list(range(len(labels)))
    with torch.no_grad():
        for r in range(rounds + 1):
            ll_all = HMMBank([m for i in active for m in models[i]]).log_likelihood(seqs).to(torch.float64)
            refit, col = [], 0
            for i in active:
                k = len(models[i])
                lls[i], col = ll_all[:, col:col + k], col + k
                moved = lls[i].argmax(1).numpy()
                if r == rounds or (moved == labels[i]).all() or np.bincount(moved, minlength=k).min() < min_size:
                    continue  # done; a too-small cluster keeps the last partition whose clusters are large enough
                labels[i] = moved
                refit.append(i)
            if not refit:
                break
            groups = [g for i in refit for g in groups_of(seqs, labels[i], len(models[i]))]
            kw: dict[str, Any] = {} if n_iter is None else {"n_iter": n_iter}
            if warm:
                kw["start"] = [m for i in refit for m in models[i]]
            fitted = iter(fit(groups, **kw))
            for i in refit:
                models[i] = [next(fitted) for _ in models[i]]
            active = refit
    return [(labels[i], models[i], lls[i]) for i in range(len(labels))]


def classification_ll(ll: torch.Tensor, labels: np.ndarray) -> float:
    """The classification log-likelihood of a hard partition: each sequence's log-likelihood under its cluster's
    HMM (``ll`` ``[n, k]``) plus the log mixing proportions, sum over clusters of n_j log(n_j / n)."""
    counts = np.bincount(labels, minlength=ll.shape[1])
    idx = torch.as_tensor(labels)
    return float(ll[torch.arange(len(labels)), idx].sum()) + float(sum(c * math.log(c / len(labels))
                                                                        for c in counts if c))


def bic_split(seqs: Sequence[torch.Tensor], fit: Fit, seed: int, min_size: int = 2) -> SplitResult | None:
    """Test one HMM on ``seqs`` against a two-HMM mixture (module docstring); None when no split leaves both
    halves ``min_size`` sequences or more. ``fit`` makes the HMMs (the one-HMM fit and the first halves' fits
    share one batched call)."""
    seqs = list(seqs)
    if len(seqs) < 2 * min_size:
        return None
    labels = two_means(np.stack([sequence_summary(s) for s in seqs]), seed)
    if labels is None or np.bincount(labels, minlength=2).min() < min_size:
        return None
    one, *two = fit([seqs, *groups_of(seqs, labels, 2)])
    ((labels, two, ll_two),) = hard_em(seqs, [labels], [two], fit, min_size)
    with torch.no_grad():
        ll_one = one.log_likelihood(seqs).to(torch.float64)
    n_frames = sum(int(s.shape[0]) for s in seqs)
    k = one.n_free_parameters(one.params)
    return SplitResult([int(v) for v in labels], list(two),
                       _delta_bic(float(ll_one.sum()), classification_ll(ll_two, labels), k, n_frames))


def _delta_bic(ll_one: float, ll_two: float, k: int, n_frames: int) -> float:
    """BIC(one HMM) - BIC(two-HMM mixture), ``k`` free parameters per HMM (the mixture has 2k + 1)."""
    return (-2.0 * ll_one + k * math.log(n_frames)) - (-2.0 * ll_two + (2 * k + 1) * math.log(n_frames))


def merge_delta_bic(groups: Sequence[Sequence[torch.Tensor]], models: Sequence[Any], merged: Any) -> float:
    """BIC(two prototypes ``models``, each on its ``groups``) - BIC(``merged``, one HMM on both): positive favours
    the merge (the reverse of :func:`bic_split`'s test, on two existing prototypes)."""
    a, b = (list(g) for g in groups)
    with torch.no_grad():
        ll_two = sum(float(m.log_likelihood(g).to(torch.float64).sum()) for m, g in zip(models, (a, b)))
        ll_one = float(merged.log_likelihood(a + b).to(torch.float64).sum())
    n = len(a) + len(b)
    ll_two += len(a) * math.log(len(a) / n) + len(b) * math.log(len(b) / n)
    n_frames = sum(int(s.shape[0]) for s in a + b)
    return -_delta_bic(ll_one, ll_two, merged.n_free_parameters(merged.params), n_frames)
