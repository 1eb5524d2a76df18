"""Correctness of cimodel.hmm: brute force, hmmlearn as the reference, EM, gradients, bad input."""

from __future__ import annotations

import collections
import dataclasses
import itertools
import math

import numpy as np
import pytest
import torch
from hmmlearn import hmm as hl

from cimodel.hmm import CheckpointError, GaussianHMM, HMMBank, fit_models, inference as inf
from cimodel.hmm.covariance import clears_floor, floor as floor_covariances
from cimodel.hmm.params import stack_parameters
from cimodel.hmm.sampling import sample_stacked
from cimodel.hmm.sequences import pad_sequences


def random_model(K, D, cov="diag", topology="ergodic", seed=0, dtype=torch.float64, max_jump=1):
    rng = np.random.default_rng(seed)
    m = GaussianHMM(K, D, covariance_type=cov, topology=topology, max_jump=max_jump, dtype=dtype)
    if topology == "ergodic":
        m.startprob_ = rng.dirichlet(np.ones(K))
        m.transmat_ = rng.dirichlet(np.ones(K), size=K)
    else:
        A = np.zeros((K, K))
        for i in range(K):
            j = np.arange(i, min(K, i + max_jump + 1))
            A[i, j] = rng.dirichlet(np.ones(len(j)))
        m.transmat_ = A
    m.means_ = rng.normal(size=(K, D)) * 2
    if cov == "diag":
        m.covars_ = rng.uniform(0.5, 2.0, size=(K, D))
    else:
        B = rng.normal(size=(K, D, D))
        m.covars_ = B @ B.transpose(0, 2, 1) + 0.5 * np.eye(D)
    return m


def brute_force(m: GaussianHMM, x: torch.Tensor):
    """log P(x) and the best path by enumerating all K^T state paths."""
    K, T = m.n_states, x.shape[0]
    ls, lt = m.log_startprob().detach(), m.log_transmat().detach()
    lb = m.log_emission(x[None]).detach()[0]  # [T, K]
    scores, paths = [], []
    for path in itertools.product(range(K), repeat=T):
        s = ls[path[0]] + lb[0, path[0]]
        for t in range(1, T):
            s = s + lt[path[t - 1], path[t]] + lb[t, path[t]]
        scores.append(float(s))
        paths.append(path)
    scores = np.array(scores)
    finite = scores[np.isfinite(scores)]
    ll = np.log(np.exp(finite - finite.max()).sum()) + finite.max()
    best = int(np.argmax(scores))
    return ll, paths[best], scores[best]


@pytest.mark.parametrize("cov", ["diag", "full"])
@pytest.mark.parametrize("topology", ["ergodic", "left-right"])
def test_forward_and_viterbi_equal_brute_force(cov, topology):
    m = random_model(3, 2, cov, topology, seed=1)
    x = torch.randn(5, 2, dtype=torch.float64, generator=torch.Generator().manual_seed(3))
    ll, path, score = brute_force(m, x)
    assert m.score(x) == pytest.approx(ll, abs=1e-10)
    vpath, vscore = m.decode(x)
    assert vscore == pytest.approx(score, abs=1e-10)
    assert tuple(vpath.tolist()) == path
    # posteriors sum to one per frame and xi sums to T-1
    X, L = pad_sequences([x])
    gamma, xi, _ = inf.posteriors(m.log_startprob(), m.log_transmat(), m.log_emission(X), L)
    assert torch.allclose(gamma.sum(-1), torch.ones(1, 5, dtype=torch.float64))
    assert float(xi.detach().sum()) == pytest.approx(4.0)


def _strict(m: GaussianHMM) -> GaussianHMM:
    """``m`` (left-right) as a strict model: the same parameters, ending in the last state."""
    s = GaussianHMM(m.n_states, m.n_features, covariance_type=m.covariance_type, topology="left-right",
                    max_jump=m.max_jump, strict=True, dtype=torch.float64)
    s.load_state_dict(m.state_dict())
    return s


@pytest.mark.parametrize("cov", ["diag", "full"])
def test_strict_model_equals_brute_force_over_paths_that_end_last(cov):
    """A strict left-right model sums (and Viterbi maximises) over the paths that end in the last state only:
    alone and in a bank beside a model that is not strict."""
    m = random_model(3, 2, cov, "left-right", seed=4, max_jump=2)
    s = _strict(m)
    x = torch.randn(6, 2, dtype=torch.float64, generator=torch.Generator().manual_seed(5))
    K, T = 3, 6
    ls, lt = m.log_startprob().detach(), m.log_transmat().detach()
    lb = m.log_emission(x[None]).detach()[0]
    ending = []
    for path in itertools.product(range(K), repeat=T):
        if path[-1] == K - 1:
            ending.append((float(ls[path[0]] + lb[0, path[0]] + sum(lt[path[t - 1], path[t]] + lb[t, path[t]]
                                                                     for t in range(1, T))), path))
    scores = np.array([v for v, _ in ending])
    finite = scores[np.isfinite(scores)]
    want = np.log(np.exp(finite - finite.max()).sum()) + finite.max()
    assert s.score(x) == pytest.approx(want, abs=1e-10)
    assert m.score(x) > s.score(x) + 1e-6  # the free end adds the paths that stop earlier
    path, best = s.decode(x)
    assert best == pytest.approx(max(ending)[0], abs=1e-10) and tuple(path.tolist()) == max(ending)[1]
    with torch.no_grad():
        both = HMMBank([m, s]).log_likelihood([x, x[:4]]).numpy()
    assert both[0, 1] == pytest.approx(want, abs=1e-10) and both[0, 0] == pytest.approx(m.score(x), abs=1e-10)
    assert both[1, 1] == pytest.approx(s.score(x[:4]), abs=1e-10)


def test_strict_samples_are_drawn_given_the_end():
    """Paths sampled from a strict model end in its last state, with the chain's law given that end: the
    frequencies of the paths over 4 frames match P(path | last state at frame 4) exactly computed."""
    m = random_model(3, 1, "diag", "left-right", seed=6)
    s = _strict(m)
    A, pi = m.transmat_, m.startprob_
    law = {}
    for path in itertools.product(range(3), repeat=4):
        if path[-1] == 2:
            law[path] = pi[path[0]] * np.prod([A[path[t - 1], path[t]] for t in range(1, 4)])
    total = sum(law.values())
    g = torch.Generator().manual_seed(0)
    n = 20000
    _, states = sample_stacked(s.stacked(), n, 4, g)
    counts = collections.Counter(tuple(p) for p in states[0].tolist())
    assert set(counts) <= set(law)
    for path, p in law.items():
        expected = n * p / total
        assert abs(counts[path] - expected) < 5 * math.sqrt(expected) + 1, path
    assert int(s.sample(7, torch.Generator().manual_seed(1))[1][-1]) == 2
    with pytest.raises(ValueError, match="cannot reach its last state in 2 frames"):
        s.sample(2)
    with pytest.raises(ValueError, match="from currstate"):
        s.sample(2, currstate=0)
    assert int(s.sample(3, torch.Generator().manual_seed(1), currstate=0)[1][-1]) == 2
    for free in (m, random_model(3, 1, "diag", "ergodic", seed=7)):  # banded and full backward passes
        _, mixed = sample_stacked(HMMBank([free, s]).stacked(), 400, 5, g)  # beside a free model, still ends last
        assert bool((mixed[1, :, -1] == 2).all()) and not bool((mixed[0, :, -1] == 2).all())


@pytest.mark.parametrize("cov", ["diag", "full"])
def test_loglik_equals_hmmlearn_variable_lengths(cov):
    rng = np.random.default_rng(7)
    models = [random_model(4, 3, cov, seed=s) for s in range(3)]
    seqs = [torch.tensor(rng.normal(size=(T, 3)) * 2) for T in (1, 2, 9, 33, 60)]
    bank = HMMBank(models)
    with torch.no_grad():
        ll_bank = bank.log_likelihood(seqs).numpy()
    for j, m in enumerate(models):
        ref = m.to_hmmlearn()
        want = np.array([ref.score(s.numpy()) for s in seqs])
        with torch.no_grad():
            got = m.log_likelihood(seqs).numpy()
        np.testing.assert_allclose(got, want, atol=1e-6, rtol=0)
        np.testing.assert_allclose(ll_bank[:, j], want, atol=1e-6, rtol=0)
        # one call on the concatenation with lengths, as hmmlearn users do
        total = ref.score(np.concatenate([s.numpy() for s in seqs]), [len(s) for s in seqs])
        assert float(got.sum()) == pytest.approx(total, abs=1e-6)


@pytest.mark.parametrize("cov", ["diag", "full"])
def test_badly_fitting_sequences_match_exact_reference(cov):
    # A left-right model trained on reversed arcs scoring forward arcs: the mass must be tracked along
    # states far below the best one (scaling-only recursions lose it); compare with hmmlearn's log-space
    # forward, single model and bank, diag and full.
    g = torch.Generator().manual_seed(0)

    def arc(T, d):
        t = torch.linspace(0, 1, T, dtype=torch.float64)
        return torch.stack([torch.cos(math.pi * t), torch.sin(math.pi * t)], 1) * d + 0.05 * torch.randn(
            T, 2, generator=g, dtype=torch.float64)

    groups = [[arc(40, 1.0) for _ in range(3)], [arc(40, -1.0) for _ in range(3)]]
    fwd, rev = fit_models([GaussianHMM(5, 2, covariance_type=cov, seed=i) for i in range(2)], groups)
    tests = [arc(40, 1.0), arc(25, 1.0), arc(40, -1.0)]
    ref = rev.to_hmmlearn()
    ref.implementation = "log"
    want = np.array([ref.score(x.numpy()) for x in tests])
    assert want[0] < -1000  # really a bad fit
    with torch.no_grad():
        np.testing.assert_allclose(rev.log_likelihood(tests).numpy(), want, rtol=1e-9)
        bank = HMMBank([fwd, rev]).log_likelihood(tests).numpy()
    np.testing.assert_allclose(bank[:, 1], want, rtol=1e-9)
    ref_f = fwd.to_hmmlearn()
    ref_f.implementation = "log"
    np.testing.assert_allclose(bank[:, 0], [ref_f.score(x.numpy()) for x in tests], rtol=1e-9)
    # Viterbi on the bad fit agrees with hmmlearn's too
    path, score = rev.decode(tests[0])
    ref_score, ref_path = ref.decode(tests[0].numpy(), algorithm="viterbi")
    assert score == pytest.approx(ref_score, rel=1e-9)


def test_ergodic_bank_far_data_is_finite_and_exact():
    m = random_model(5, 2, "diag", "ergodic", seed=2)
    m.covars_ = np.full((5, 2), 1e-3)
    far = torch.full((12, 2), 40.0, dtype=torch.float64)
    near = torch.tensor(np.random.default_rng(0).normal(size=(12, 2)), dtype=torch.float64)
    with torch.no_grad():
        got = HMMBank([m, random_model(5, 2, "diag", "ergodic", seed=3)]).log_likelihood([far, near])
    ref = m.to_hmmlearn()
    ref.implementation = "log"
    assert torch.isfinite(got).all()
    np.testing.assert_allclose(got[:, 0].numpy(), [ref.score(far.numpy()), ref.score(near.numpy())], rtol=1e-9)


@pytest.mark.parametrize("cov", ["diag", "full"])
def test_em_follows_hmmlearn(cov):
    K, D = 3, 2
    gen = random_model(K, D, "diag", seed=5)
    seqs = [gen.sample(T, torch.Generator().manual_seed(i))[0] for i, T in enumerate((45, 60, 51, 70))]
    init = random_model(K, D, cov, seed=9)
    init.means_ = gen.means_ + 0.7  # a poor but not degenerate start
    ref = init.to_hmmlearn()
    ref.set_params(n_iter=12, tol=-np.inf, covars_prior=0.0, init_params="", params="stmc")
    ref.fit(np.concatenate([s.numpy() for s in seqs]), [len(s) for s in seqs])
    ours = init.clone()
    ours.min_covar = 1e-9  # hmmlearn's M-step has no floor; keep ours out of the way
    ours.fit(seqs, n_iter=12, tol=-np.inf, init=False)
    np.testing.assert_allclose(ours.monitor_, ref.monitor_.history, rtol=0, atol=1e-6)
    np.testing.assert_allclose(ours.means_, ref.means_, atol=1e-6)
    assert ours.monitor_[-1] > ours.monitor_[0] + 1.0  # EM actually moved


@pytest.mark.parametrize("cov", ["diag", "full"])
@pytest.mark.parametrize("topology", ["ergodic", "left-right"])
def test_training_loglik_never_decreases(cov, topology):
    gen = random_model(4, 2, "diag", "left-right", seed=3)
    seqs = [gen.sample(T, torch.Generator().manual_seed(T))[0] for T in (30, 45, 60, 50)]
    m = GaussianHMM(4, 2, covariance_type=cov, topology=topology, n_iter=25, tol=-1.0)
    m.fit(seqs)
    h = np.array(m.monitor_)
    assert len(h) == 25
    assert np.all(np.diff(h) >= -1e-8 * np.abs(h[1:])), h


def test_left_right_keeps_structural_zeros():
    gen = random_model(6, 2, "diag", "left-right", seed=4, max_jump=2)
    seqs = [gen.sample(50, torch.Generator().manual_seed(i))[0] for i in range(4)]
    m = GaussianHMM(6, 2, topology="left-right", max_jump=2).fit(seqs)
    A = m.transmat_
    i, j = np.indices(A.shape)
    assert np.all(A[(j < i) | (j > i + 2)] == 0.0)
    assert np.all(m.startprob_[1:] == 0.0)
    np.testing.assert_allclose(A.sum(1), 1.0)


def test_one_frame_sequences_score_and_fit():
    m = GaussianHMM(4, 3).fit([torch.zeros(1, 3), torch.ones(1, 3), torch.randn(5, 3)])
    assert math.isfinite(m.score(torch.zeros(1, 3)))
    ref = m.to_hmmlearn()
    assert m.score(torch.ones(1, 3)) == pytest.approx(ref.score(np.ones((1, 3))), abs=1e-8)


def test_gradient_descent_improves_nll():
    gen = random_model(3, 2, "diag", "left-right", seed=8)
    seqs = [gen.sample(40, torch.Generator().manual_seed(i))[0] for i in range(5)]
    for cov in ("diag", "full"):
        m = GaussianHMM(3, 2, covariance_type=cov)
        opt = torch.optim.Adam(m.parameters(), lr=0.1)
        first = None
        for _ in range(25):
            opt.zero_grad()
            nll = -m.log_likelihood(seqs).sum()
            nll.backward()
            assert all(torch.isfinite(p.grad).all() for p in m.parameters() if p.grad is not None)
            opt.step()
            first = float(nll.detach()) if first is None else first
        assert float(-m.log_likelihood(seqs).sum().detach()) < first - 50
        # the bank is differentiable too
        bank = HMMBank([m, m.clone()])
        bank.log_likelihood(seqs).sum().backward()
        assert m.means.grad is not None


def _same_stack(a, b) -> None:
    """Two stacked forms hold exactly the same values (every field)."""
    assert type(a) is type(b)
    for f in dataclasses.fields(a):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if isinstance(x, torch.Tensor) or isinstance(y, torch.Tensor):
            assert x is not None and y is not None and torch.equal(x, y), f.name
        else:
            assert x == y, f.name


@pytest.mark.parametrize("cov", ["diag", "full", "spherical", "tied"])
def test_bank_stack_equals_stacking_at_once_and_restacks_a_changed_model(cov):
    """A bank puts its models' own cached stacked forms one after another: exactly stack_parameters of all of them
    (mixed topologies, jumps and end constraints), and after one model changes only that one is stacked again."""
    g = torch.Generator().manual_seed(0)

    def fitted(seed, topology, **kw):
        m = GaussianHMM(4, 3, covariance_type=cov, topology=topology, seed=seed, n_iter=3, dtype=torch.float64, **kw)
        return m.fit([torch.randn(25, 3, generator=g, dtype=torch.float64) for _ in range(3)])

    models = [fitted(0, "ergodic"), fitted(1, "left-right"), fitted(2, "left-right", max_jump=2),
              fitted(3, "left-right", strict=True)]
    for some in (models, models[1:], models[1:3], models[:2]):
        _same_stack(HMMBank(some).stacked(), stack_parameters(some))
    bank = HMMBank(models)
    before, form0 = bank.stacked(), models[0].stacked()
    with torch.no_grad():
        models[2].means.add_(1.0)
    after = bank.stacked()
    assert after is not before and models[0].stacked() is form0
    _same_stack(after, stack_parameters(models))
    assert bank.stacked() is after  # nothing changed since


def test_fit_models_equals_separate_fits():
    gens = [random_model(4, 2, "diag", "left-right", seed=s) for s in range(3)]
    groups = [[g.sample(T, torch.Generator().manual_seed(T + 7 * s))[0] for T in (20, 35, 28)] for s, g in enumerate(gens)]
    batched = fit_models([GaussianHMM(4, 2) for _ in range(3)], groups, n_iter=10)
    for m, g in zip(batched, groups):
        single = GaussianHMM(4, 2).fit(g, n_iter=10)
        np.testing.assert_allclose(m.monitor_, single.monitor_, rtol=1e-9)
        np.testing.assert_allclose(m.means_, single.means_, atol=1e-8)


def test_weighted_fit_equals_repeated_sequences():
    gen = random_model(3, 2, "diag", "left-right", seed=12)
    a, b = (gen.sample(30, torch.Generator().manual_seed(i))[0] for i in (1, 2))
    w = GaussianHMM(3, 2).fit([a, b], weights=[2.0, 1.0], n_iter=5)
    r = GaussianHMM(3, 2).fit([a, a, b], n_iter=5)
    np.testing.assert_allclose(w.means_, r.means_, atol=1e-8)
    np.testing.assert_allclose(w.transmat_, r.transmat_, atol=1e-8)


def test_absorb_overweights_from_statistics_without_sequences():
    gen = random_model(4, 2, "diag", "left-right", seed=13)
    seqs = [gen.sample(40, torch.Generator().manual_seed(i))[0] for i in range(3)]
    m = GaussianHMM(4, 2).fit(seqs)
    assert m.n_sequences_ == pytest.approx(3.0)
    stats_before = m.statistics_
    x = gen.sample(40, torch.Generator().manual_seed(99))[0] + 0.5
    expected = m.clone().from_summaries(stats_before + m.summarize([x]))
    before = m.score(x)
    m.absorb(x)
    assert m.n_sequences_ == pytest.approx(4.0)
    np.testing.assert_allclose(m.means_, expected.means_, atol=1e-12)
    assert m.score(x) > before
    # the retrain alternative (Baum-Welch on all stored sequences) lands close to it
    retrained = GaussianHMM(4, 2).fit(seqs + [x])
    assert abs(retrained.score(x) - m.score(x)) < 0.1 * abs(before)
    merged = GaussianHMM.merged(m, retrained)
    assert merged.n_sequences_ == pytest.approx(8.0)


def test_sampling_and_generalized_trajectory_reproducible():
    m = random_model(5, 2, "diag", "left-right", seed=14)
    a = m.sample(30, torch.Generator().manual_seed(5))
    b = m.sample(30, torch.Generator().manual_seed(5))
    assert torch.equal(a[0], b[0]) and torch.equal(a[1], b[1])
    assert torch.all(torch.diff(a[1]) >= 0)  # left-right paths never go back
    g1, g2 = m.generalized_trajectory(50), m.generalized_trajectory(50)
    assert g1.shape == (50, 2) and torch.equal(g1, g2)
    assert torch.allclose(g1[0], m.means[0].detach())
    assert torch.allclose(g1[-1], m.means[-1].detach())
    bank = HMMBank([m, random_model(5, 2, "diag", "left-right", seed=15)])
    s1 = bank.sample(3, 20, torch.Generator().manual_seed(1))
    s2 = bank.sample(3, 20, torch.Generator().manual_seed(1))
    assert s1.shape == (2, 3, 20, 2) and torch.equal(s1, s2)


@pytest.mark.parametrize("n_states, topology, n, T, chunk", [(5, "left-right", 4, 40, None), (10, "ergodic", 3, 120, 64),
                                                         (2, "ergodic", 1, 3000, None)])
def test_state_paths_are_torch_multinomial_draws(monkeypatch, n_states, topology, n, T, chunk):
    """The path walk draws exactly what ``torch.multinomial(row, 1)`` frame after frame draws from the same
    generator (so sampled sequences, and the eq. 18 distances built on them, stay those of a per-frame loop),
    also when the exponentials come in chunks of frames."""
    from cimodel.hmm import sampling
    if chunk is not None:
        monkeypatch.setattr(sampling, "_CHUNK", chunk)
    params = HMMBank([random_model(n_states, 2, "diag", topology, seed=s) for s in (18, 19)]).stacked()
    g = torch.Generator().manual_seed(7)
    X, paths = sampling.sample_stacked(params, n, T, g)
    ref = torch.Generator().manual_seed(7)
    trans = params.transmat.detach().double()
    rows = params.startprob.detach().double().repeat_interleave(n, dim=0)
    s = torch.multinomial(rows, 1, generator=ref).squeeze(1)
    want = [s]
    owner = torch.arange(2).repeat_interleave(n)
    for _ in range(1, T):
        s = torch.multinomial(trans[owner, s], 1, generator=ref).squeeze(1)
        want.append(s)
    assert torch.equal(paths.reshape(2 * n, T), torch.stack(want, 1))
    assert torch.equal(X, params.sample_emissions(paths, ref))  # the emissions then draw from the same point


def test_sample_statistics_match_model():
    m = random_model(2, 1, "diag", "ergodic", seed=16)
    X = HMMBank([m]).sample(400, 50, torch.Generator().manual_seed(0))[0]
    # stationary mean of the chain
    A = torch.tensor(m.transmat_)
    evals, evecs = torch.linalg.eig(A.T)
    pi = evecs[:, torch.argmin((evals - 1).abs())].real
    pi = pi / pi.sum()
    stationary_mean = float(pi @ torch.tensor(m.means_[:, 0]))
    assert float(X[:, 10:].mean()) == pytest.approx(stationary_mean, abs=0.1)


@pytest.mark.parametrize("cov", ["diag", "full"])
def test_save_load_round_trip_and_corrupt_files(tmp_path, cov):
    gen = random_model(3, 2, "diag", "left-right", seed=17)
    m = GaussianHMM(3, 2, covariance_type=cov).fit([gen.sample(30, torch.Generator().manual_seed(1))[0]])
    p = tmp_path / "m.pt"
    m.save(p)
    r = GaussianHMM.load(p)
    x = torch.randn(12, 2, dtype=torch.float64)
    assert r.score(x) == pytest.approx(m.score(x), abs=1e-10)
    r.absorb(x)  # statistics survived
    (tmp_path / "junk.pt").write_bytes(b"not a checkpoint at all")
    with pytest.raises(CheckpointError, match="not a readable"):
        GaussianHMM.load(tmp_path / "junk.pt")
    torch.save({"format": "something-else"}, tmp_path / "other.pt")
    with pytest.raises(CheckpointError, match="not a cimodel.GaussianHMM"):
        GaussianHMM.load(tmp_path / "other.pt")
    torch.save(np.random.default_rng(0), tmp_path / "pickle.pt")  # arbitrary object: refused
    with pytest.raises(CheckpointError):
        GaussianHMM.load(tmp_path / "pickle.pt")
    data = p.read_bytes()
    (tmp_path / "trunc.pt").write_bytes(data[: len(data) // 2])
    with pytest.raises(CheckpointError):
        GaussianHMM.load(tmp_path / "trunc.pt")


def test_float32_end_to_end():
    gen = random_model(3, 2, "diag", "left-right", seed=18)
    seqs = [gen.sample(30, torch.Generator().manual_seed(i))[0].float() for i in range(3)]
    m = GaussianHMM(3, 2, dtype=torch.float32).fit(seqs)
    ll = m.log_likelihood(seqs)
    assert ll.dtype == torch.float32
    ref = GaussianHMM(3, 2).fit([s.double() for s in seqs])
    np.testing.assert_allclose(ll.detach().numpy(), ref.log_likelihood(seqs).detach().numpy(), rtol=1e-3)
    assert HMMBank([m]).log_likelihood(seqs).dtype == torch.float32


# ------------------------------------------------------------------ bad input
@pytest.mark.parametrize(
    "bad, match",
    [
        ([torch.tensor([[0.0, float("nan")], [1.0, 1.0]])], "NaN or Inf"),
        ([torch.tensor([[0.0, float("inf")]])], "NaN or Inf"),
        ([torch.zeros(0, 2)], "empty"),
        ([], "no sequences"),
        ([torch.zeros(5, 3)], "feature dimension 3, expected 2"),
        ([torch.zeros(5)], "2-D"),
    ],
)
def test_bad_sequences_raise_value_error(bad, match):
    m = GaussianHMM(3, 2)
    with pytest.raises(ValueError, match=match):
        m.log_likelihood(bad)
    with pytest.raises(ValueError, match=match):
        m.fit(bad)
    with pytest.raises(ValueError, match=match):
        HMMBank([m]).log_likelihood(bad)


def test_lengths_must_match_batch_and_strict_paths():
    m = GaussianHMM(3, 2)
    X = torch.zeros(2, 5, 2, dtype=torch.float64)
    with pytest.raises(ValueError, match="lengths"):
        inf.forward(m.log_startprob(), m.log_transmat(), m.log_emission(X), torch.tensor([5, 5, 5]))
    with pytest.raises(ValueError, match="lengths"):
        inf.forward(m.log_startprob(), m.log_transmat(), m.log_emission(X), torch.tensor([5, 9]))
    strict = GaussianHMM(5, 2, strict=True)
    with pytest.raises(ValueError, match="strict left-right"):
        strict.log_likelihood([torch.zeros(4, 2)])
    assert math.isfinite(strict.fit([torch.randn(8, 2)]).score(torch.randn(5, 2)))


def test_constant_sequence_fits_thanks_to_floor():
    m = GaussianHMM(4, 2, min_covar=1e-3).fit([torch.ones(30, 2), torch.ones(20, 2)])
    assert np.all(m.covars_ >= 1e-3 - 1e-15)
    assert math.isfinite(m.score(torch.ones(10, 2)))
    full = GaussianHMM(3, 2, covariance_type="full").fit([torch.ones(30, 2)])
    assert np.all(np.linalg.eigvalsh(full.covars_) >= 1e-3 - 1e-12)


def test_clears_floor_passes_only_what_floor_keeps():
    """clears_floor (one Cholesky factorisation) is one-sided: a matrix it passes, floor returns unchanged; one
    near or under the floor it leaves to floor's eigenvalues; well above the floor it passes."""
    g = torch.Generator().manual_seed(0)
    floor = 1e-3
    for scale in (1e-6, 1e-3, 1.0, 1e4):
        A = torch.randn(4, 30, 5, generator=g, dtype=torch.float64)
        sym = scale * (A.transpose(-1, -2) @ A) / 30
        sym = 0.5 * (sym + sym.transpose(-1, -2))
        keeps = torch.equal(floor_covariances(sym, "full", floor), sym)
        assert not clears_floor(sym, floor) or keeps
        assert clears_floor(sym, floor) == (scale >= 1.0) and keeps == (scale >= 1.0)
    at = torch.eye(3, dtype=torch.float64) * floor  # exactly at the floor: left to the eigenvalues
    assert not clears_floor(at, floor) and torch.equal(floor_covariances(at, "full", floor), at)
    assert clears_floor(at * 1.01, floor)
    assert not clears_floor(torch.full((3, 3), math.nan, dtype=torch.float64), floor)


def test_bad_parameters_through_views_are_rejected():
    m = GaussianHMM(3, 2, topology="ergodic")
    with pytest.raises(ValueError, match="sum to 1"):
        m.transmat_ = np.full((3, 3), 0.5)
    with pytest.raises(ValueError, match="sum to 1"):
        m.startprob_ = np.array([0.5, 0.2, 0.2])
    with pytest.raises(ValueError, match="negative"):
        m.startprob_ = np.array([1.2, -0.2, 0.0])
    with pytest.raises(ValueError, match="shape"):
        m.means_ = np.zeros((2, 2))
    with pytest.raises(ValueError, match="positive"):
        m.covars_ = np.zeros((3, 2))
    f = GaussianHMM(2, 2, covariance_type="full")
    with pytest.raises(ValueError, match="positive definite"):
        f.covars_ = np.array([[[1.0, 2.0], [2.0, 1.0]]] * 2)
    with pytest.raises(ValueError, match="symmetric"):
        f.covars_ = np.array([[[1.0, 0.5], [0.0, 1.0]]] * 2)
    lr = GaussianHMM(3, 2)
    with pytest.raises(ValueError, match="structural zeros"):
        lr.transmat_ = np.full((3, 3), 1 / 3)
    with pytest.raises(ValueError, match="cannot start"):
        lr.startprob_ = np.array([0.5, 0.5, 0.0])


def test_hmmlearn_round_trip_preserves_topology():
    m = random_model(4, 2, "full", "left-right", seed=19, max_jump=2)
    back = GaussianHMM.from_hmmlearn(m.to_hmmlearn())
    assert back.topology == "left-right" and back.max_jump == 2
    np.testing.assert_allclose(back.covars_, m.covars_, atol=1e-12)
