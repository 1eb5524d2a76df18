"""Eqs. 18-20 and the Try_Clustering criteria (cimodel.distance, cimodel.clustering)."""
import math

import numpy as np
import pytest
import torch

from cimodel.clustering import adjusted_rand_index, complete_link_clusters, d_cutoff, plan_clusters
from cimodel.distance import pseudo_distance_matrix, symmetric_distance_matrix, symmetrize
from cimodel.hmm import GaussianHMM, HMMBank, fit_models




def _line(T, direction, g, noise=0.05):
    t = torch.linspace(0, 1, T, dtype=torch.float64)
    base = torch.stack([torch.cos(math.pi * t), torch.sin(math.pi * t)], 1) * direction
    return base + noise * torch.randn(T, 2, generator=g, dtype=torch.float64)


@pytest.fixture(scope="module")
def models():
    g = torch.Generator().manual_seed(0)
    groups = [[_line(40, 1.0, g) for _ in range(3)], [_line(40, 1.0, g) for _ in range(3)],
              [_line(40, -1.0, g) for _ in range(3)]]
    ms = fit_models([GaussianHMM(5, 2, seed=i) for i in range(3)], groups)
    return ms, groups


def test_generated_distance_matrix_is_batched_reproducible_and_separates(models):
    ms, _ = models
    d1 = pseudo_distance_matrix(ms, n_samples=4, length=40, generator=torch.Generator().manual_seed(3))
    d2 = pseudo_distance_matrix(ms, n_samples=4, length=40, generator=torch.Generator().manual_seed(3))
    assert d1.shape == (3, 3) and torch.equal(d1, d2)
    assert torch.all(torch.diagonal(d1) == 0)
    ds = symmetrize(d1)
    assert torch.allclose(ds, ds.T)
    # two models of the same shape are much closer than a model of the reversed shape
    assert ds[0, 1] < 0.2 * ds[0, 2] and ds[0, 1] < 0.2 * ds[1, 2]
    assert ds[0, 2] > 1.0


def test_generated_distance_matches_eq18_by_hand(models):
    ms, _ = models
    d = pseudo_distance_matrix(ms, n_samples=2, length=30, generator=torch.Generator().manual_seed(9))
    bank = HMMBank(ms)
    xs = bank.sample(2, 30, torch.Generator().manual_seed(9))  # same draws
    i, j = 2, 0
    one = lambda x, k: float(bank.log_likelihood([x]).detach()[0, k])  # one sequence at a time
    by_hand = np.mean([(one(xs[i, s], i) - one(xs[i, s], j)) / 30 for s in range(2)])
    assert float(d[i, j]) == pytest.approx(by_hand, rel=1e-8, abs=1e-10)


def test_training_source_uses_own_sequences_per_frame(models):
    ms, groups = models
    d = pseudo_distance_matrix(ms, source="training", sequences=groups)
    bank = HMMBank(ms)
    one = lambda x, k: float(bank.log_likelihood([x]).detach()[0, k])
    manual = np.mean([(one(s, 1) - one(s, 2)) / s.shape[0] for s in groups[1]])
    assert float(d[1, 2]) == pytest.approx(manual, rel=1e-8)
    assert symmetric_distance_matrix(ms, source="training", sequences=groups)[0, 2] > 1.0
    with pytest.raises(ValueError, match="one list of sequences per model"):
        pseudo_distance_matrix(ms, source="training", sequences=groups[:2])


def test_distance_bad_arguments(models):
    ms, _ = models
    with pytest.raises(ValueError, match="length"):
        pseudo_distance_matrix(ms, length=None)
    with pytest.raises(ValueError, match="unknown source"):
        pseudo_distance_matrix(ms, source="sampled", length=10)
    with pytest.raises(ValueError, match="no models"):
        pseudo_distance_matrix([], length=10)


def _block(sizes, within=1.0, between=10.0):
    n = sum(sizes)
    d = np.full((n, n), between)
    k = 0
    for s in sizes:
        d[k:k + s, k:k + s] = within
        k += s
    np.fill_diagonal(d, 0.0)
    return d


def test_d_cutoff_is_eq20_over_upper_pairs():
    rng = np.random.default_rng(0)
    a = rng.uniform(0, 5, (6, 6))
    a = (a + a.T) / 2
    np.fill_diagonal(a, 0)
    pairs = a[np.triu_indices(6, 1)]
    assert d_cutoff(a, 0.5) == pytest.approx(pairs.mean() - 0.5 * pairs.std())
    assert d_cutoff(a, 0.0) == pytest.approx(pairs.mean())


def test_complete_link_diameter_strictly_below_cutoff():
    d = _block([3, 2])
    assert complete_link_clusters(d, 10.0) == [(0, 1, 2), (3, 4)]  # strict: 10 is not < 10
    assert complete_link_clusters(d, 10.0001) == [(0, 1, 2, 3, 4)]
    assert complete_link_clusters(d, 1.0) == [(i,) for i in range(5)]
    # chain: complete link must not chain 0-1-2 when 0-2 is far
    chain = np.array([[0, 1, 5], [1, 0, 1], [5, 1, 0.0]])
    cl = complete_link_clusters(chain, 2.0)
    assert all(max(chain[i, j] for i in c for j in c) < 2.0 for c in cl)
    assert len(cl) == 2
    # negative (sampled) distances are handled by a constant shift
    neg = _block([3, 2], within=-0.5, between=4.0)
    assert complete_link_clusters(neg, 0.0) == [(0, 1, 2), (3, 4)]


def test_complete_link_cut_is_scipys_fcluster_cut():
    """The dendrogram is cut by hand (fcluster's overhead was half of a clustering's plan); the clusters are
    exactly those of ``fcluster(criterion="distance")`` at the next float below the cutoff, ties included."""
    from scipy.cluster.hierarchy import fcluster, linkage
    from scipy.spatial.distance import squareform

    rng = np.random.default_rng(3)
    for trial in range(300):
        m = int(rng.integers(2, 25))
        a = rng.integers(0, 4, (m, m)).astype(float) if trial % 2 else rng.normal(size=(m, m))
        a = a + a.T
        np.fill_diagonal(a, 0.0)
        pairs = squareform(a, checks=False)
        shift = min(0.0, float(pairs.min()))
        z = linkage(pairs - shift, method="complete")
        for cut in (float(rng.choice(pairs)), float(pairs.mean() - 0.5 * pairs.std()), float(pairs.max()) + 1.0):
            labels = fcluster(z, t=np.nextafter(cut - shift, -np.inf), criterion="distance")
            want = sorted((tuple(np.flatnonzero(labels == k).tolist()) for k in set(labels.tolist())),
                          key=lambda c: c[0])
            assert complete_link_clusters(a, cut) == want


def test_plan_criteria_new_update_merge_and_rejections():
    d = _block([3, 2, 2, 2, 3])  # 12 elements
    flags = [False] * 3 + [True, False] + [False, False] + [True, True] + [True, False, False]
    plan = plan_clusters(d, flags, k_cutoff=0.5)
    assert plan.cutoff == pytest.approx(d_cutoff(d, 0.5))
    got = {c.members: c.action for c in plan.qualifying}
    assert got == {(0, 1, 2): "new", (3, 4): "update", (9, 10, 11): "update"}
    # two exemplars alone, two prototypes without an exemplar: no prototype
    assert (5, 6) not in got and (7, 8) not in got
    flags2 = [False] * 3 + [True, False] + [False, False] + [True, True] + [True, True, False]
    plan2 = plan_clusters(d, flags2)
    merge = [c for c in plan2.qualifying if c.members == (9, 10, 11)][0]
    assert merge.action == "merge" and merge.prototypes == (9, 10) and merge.exemplars == (11,)
    # min_exemplars is respected
    assert (0, 1, 2) not in {c.members for c in plan_clusters(d, flags, min_exemplars=4).qualifying}


def test_plan_rejects_bad_matrices():
    with pytest.raises(ValueError, match="square"):
        plan_clusters(np.zeros((2, 3)), [False, False])
    with pytest.raises(ValueError, match="NaN"):
        plan_clusters(np.array([[0, np.nan], [np.nan, 0]]), [False, False])
    with pytest.raises(ValueError, match="symmetric"):
        plan_clusters(np.array([[0, 1.0], [2.0, 0]]), [False, False])
    with pytest.raises(ValueError, match="is_prototype"):
        plan_clusters(np.zeros((2, 2)), [False])


def test_adjusted_rand_index_matches_scikit_learn():
    sklearn_metrics = pytest.importorskip("sklearn.metrics")
    rng = np.random.default_rng(0)
    for _ in range(20):
        clusters, labels = rng.integers(0, 4, 30), rng.integers(0, 3, 30)
        table = np.zeros((4, 3), dtype=np.int64)
        np.add.at(table, (clusters, labels), 1)
        assert adjusted_rand_index(table) == pytest.approx(sklearn_metrics.adjusted_rand_score(labels, clusters),
                                                           abs=1e-12)
    assert adjusted_rand_index([[5, 0], [0, 3]]) == 1.0  # each label exactly one cluster
    assert adjusted_rand_index([[3, 0], [2, 0], [0, 3]]) < 1.0  # a label split over two clusters
    assert adjusted_rand_index([[1]]) != adjusted_rand_index([[1]])  # NaN: one item
    with pytest.raises(ValueError, match="contingency table"):
        adjusted_rand_index([[1.5, 2.0]])
    with pytest.raises(ValueError, match="contingency table"):
        adjusted_rand_index([[-1, 2]])
