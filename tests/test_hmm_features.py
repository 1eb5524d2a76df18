"""Issue 12: the hmmlearn surface of the engine, each feature checked against hmmlearn on the same parameters."""

from __future__ import annotations

import logging

import numpy as np
import pytest
import torch
from hmmlearn import hmm as hl

from cimodel.hmm import GaussianHMM, GMMHMM, HMMBank, fit_models, kernels
from cimodel.hmm.selection import select_n_states

COV_TYPES = ["spherical", "diag", "full", "tied"]


def hmmlearn_model(cov: str, K: int = 3, D: int = 2, seed: int = 0, **kw) -> hl.GaussianHMM:
    rng = np.random.default_rng(seed)
    h = hl.GaussianHMM(K, cov, init_params="", **kw)
    h.startprob_ = rng.dirichlet(np.ones(K))
    h.transmat_ = rng.dirichlet(np.ones(K), size=K)
    h.means_ = rng.normal(size=(K, D)) * 3
    B = rng.normal(size=(K, D, D))
    full = B @ B.transpose(0, 2, 1) + 0.5 * np.eye(D)
    h.covars_ = {"spherical": rng.uniform(0.5, 2, K), "diag": rng.uniform(0.5, 2, (K, D)), "full": full,
                 "tied": full[0]}[cov]
    return h


def hl_covars(h) -> np.ndarray:
    """hmmlearn's type-specific covariances (its M-step leaves spherical ones tiled to [K, D])."""
    c = np.asarray(h._covars_)
    return c[:, 0] if h.covariance_type == "spherical" and c.ndim == 2 else c


def data(h, n=3, T=60, seed=1):
    return [h.sample(T, random_state=seed + i)[0] for i in range(n)]


# ------------------------------------------------------------------ 1. covariance types
@pytest.mark.parametrize("cov", COV_TYPES)
def test_covariance_types_score_like_hmmlearn_single_and_bank(cov):
    h = hmmlearn_model(cov)
    xs = data(h)
    m = GaussianHMM.from_hmmlearn(h, topology="ergodic")
    assert m.covariance_type == cov
    want = [h.score(x) for x in xs]
    np.testing.assert_allclose([m.score(x) for x in xs], want, atol=1e-8)
    other = GaussianHMM.from_hmmlearn(hmmlearn_model(cov, seed=5), topology="ergodic")
    with torch.no_grad():
        bank = HMMBank([m, other]).log_likelihood([torch.tensor(x) for x in xs])
    np.testing.assert_allclose(bank[:, 0].numpy(), want, atol=1e-8)
    # a bank of one model scores with the model's own cached stacked form (not stacked again)
    one = HMMBank([m])
    assert one.stacked() is m.stacked()
    with torch.no_grad():
        np.testing.assert_allclose(one.log_likelihood([torch.tensor(x) for x in xs])[:, 0].numpy(), want, atol=1e-8)


@pytest.mark.parametrize("cov", COV_TYPES)
@pytest.mark.parametrize("prior", [False, True])
def test_one_em_step_equals_hmmlearn_with_and_without_map_priors(cov, prior):
    K, D = 3, 2
    h = hmmlearn_model(cov, K, D)
    xs = data(h)
    X, lengths = np.concatenate(xs), [len(x) for x in xs]
    rng = np.random.default_rng(3)
    priors = dict(covars_prior=0.0)
    if prior:
        cp = {"spherical": 0.3, "diag": rng.uniform(0.1, 0.5, (K, D)), "full": 0.2 * np.eye(D) + 0.05,
              "tied": 0.2 * np.eye(D) + 0.05}[cov]
        priors = dict(startprob_prior=rng.uniform(1, 3, K), transmat_prior=rng.uniform(1, 3, (K, K)),
                      means_prior=rng.normal(size=(K, D)), means_weight=1.5, covars_prior=cp,
                      covars_weight=2.5 if cov in ("spherical", "diag") else 3.0 + D)  # hmmlearn: scalar weights
    ref = hl.GaussianHMM(K, cov, init_params="", n_iter=1, tol=-np.inf, min_covar=1e-9, **priors)
    ref.startprob_, ref.transmat_, ref.means_, ref.covars_ = h.startprob_, h.transmat_, h.means_, h._covars_
    ours = GaussianHMM.from_hmmlearn(ref, topology="ergodic", min_covar=1e-9)
    ref.fit(X, lengths)
    ours.fit(xs, n_iter=1, tol=-np.inf, init=False)
    for name in ("startprob_", "transmat_", "means_"):
        np.testing.assert_allclose(getattr(ours, name), getattr(ref, name), atol=1e-9, err_msg=name)
    np.testing.assert_allclose(ours.covars_, hl_covars(ref), atol=1e-9)
    np.testing.assert_allclose(ours.monitor_.history, list(ref.monitor_.history), atol=1e-8)


@pytest.mark.parametrize("cov", COV_TYPES)
def test_covariance_types_fit_sample_save_load(tmp_path, cov):
    h = hmmlearn_model(cov)
    xs = [torch.tensor(x) for x in data(h, n=4)]
    m = GaussianHMM(3, 2, cov, "ergodic", n_iter=30).fit(xs)
    h2 = m.monitor_.history
    assert np.all(np.diff(h2) >= -1e-8 * np.abs(h2[1:]))
    if cov == "spherical":
        assert m.covars_.shape == (3,)
    if cov == "tied":
        assert m.covars_.shape == (2, 2) and torch.allclose(m.covariance_matrices()[0], m.covariance_matrices()[2])
    X, states = m.sample(50, torch.Generator().manual_seed(0))
    assert X.shape == (50, 2) and states.shape == (50,)
    m.save(tmp_path / "m.pt")
    r = GaussianHMM.load(tmp_path / "m.pt")
    assert r.covariance_type == cov
    assert r.score(xs[0]) == pytest.approx(m.score(xs[0]), abs=1e-10)
    r.absorb(xs[1])  # the statistics of every covariance type survive


# ------------------------------------------------------------------ 2. aic / bic and the state-number helper
def test_aic_bic_equal_hmmlearn():
    h = hmmlearn_model("diag")
    X = np.concatenate(data(h))
    m = GaussianHMM.from_hmmlearn(h, topology="ergodic")
    assert m.aic(X) == pytest.approx(h.aic(X), rel=1e-10)
    assert m.bic(X) == pytest.approx(h.bic(X), rel=1e-10)
    lengths = [60, 60, 60]
    assert m.bic(X, lengths) == pytest.approx(h.bic(X, lengths), rel=1e-10)


def test_state_numbers_fitted_in_one_batch_equal_separate_fits_and_bic_finds_three():
    gen = hl.GaussianHMM(3, "diag", init_params="")
    gen.startprob_, gen.transmat_ = np.ones(3) / 3, np.full((3, 3), 0.1) + 0.7 * np.eye(3)
    gen.means_, gen.covars_ = np.array([[0, 0], [6, 6], [-6, 6.0]]), np.ones((3, 2))
    x = torch.tensor(gen.sample(500, random_state=2)[0])
    sel = select_n_states([x], range(1, 6), topology="ergodic", n_iter=50)
    assert sel.n_states == 3 and sel.best.n_states == 3 and sel.criterion == "bic"
    for k in (2, 4):
        alone = GaussianHMM(k, 2, topology="ergodic", n_iter=50).fit([x])
        np.testing.assert_allclose(sel.models[k].monitor_.history, alone.monitor_.history, rtol=1e-9)
        np.testing.assert_allclose(sel.models[k].means_, alone.means_, atol=1e-8)


# ------------------------------------------------------------------ 3. params / init_params
def test_frozen_parameters_stay_exactly_as_set_and_match_hmmlearn():
    h = hmmlearn_model("diag")
    xs = data(h)
    ref = hl.GaussianHMM(3, "diag", init_params="", params="mc", n_iter=5, tol=-np.inf, covars_prior=0.0, min_covar=1e-9)
    ref.startprob_, ref.transmat_, ref.means_, ref.covars_ = h.startprob_, h.transmat_, h.means_ + 0.5, h._covars_
    ours = GaussianHMM.from_hmmlearn(ref, topology="ergodic", min_covar=1e-9, params="mc")
    start_before = ours.start_logits.detach().clone()
    trans_before = ours.trans_logits.detach().clone()
    ref.fit(np.concatenate(xs), [60] * 3)
    ours.fit(xs, n_iter=5, tol=-np.inf, init=False)
    assert torch.equal(ours.start_logits, start_before) and torch.equal(ours.trans_logits, trans_before)
    np.testing.assert_allclose(ours.means_, ref.means_, atol=1e-9)
    np.testing.assert_allclose(ours.covars_, hl_covars(ref), atol=1e-9)


def test_init_params_and_n_iter_zero_only_initialise():
    x = torch.tensor(data(hmmlearn_model("diag"), n=1)[0])
    m = GaussianHMM(3, 2, topology="ergodic")
    m.transmat_ = np.full((3, 3), 1 / 3)
    m.init_params = "mc"  # 't' was set and is not in init_params: kept
    m.fit(x, n_iter=0)
    assert len(m.monitor_) == 0 and m.monitor_.iter == 0
    np.testing.assert_array_equal(m.transmat_, np.full((3, 3), 1 / 3))
    assert not np.allclose(m.means_, 0.0)
    # a public way to initialise only some parameters
    means, covars = m.means_.copy(), m.covars_.copy()
    m.initialize([x + 10.0], init_params="m")
    assert not np.allclose(m.means_, means)
    np.testing.assert_array_equal(m.covars_, covars)
    np.testing.assert_array_equal(m.transmat_, np.full((3, 3), 1 / 3))


# ------------------------------------------------------------------ 4. warnings
def test_fit_warns_like_hmmlearn(caplog):
    x = torch.tensor(data(hmmlearn_model("diag"), n=1, T=40)[0])
    m = GaussianHMM(3, 2, topology="ergodic", n_iter=2, tol=1e-12)
    m.startprob_ = np.array([0.2, 0.3, 0.5])
    with caplog.at_level(logging.WARNING, logger="cimodel.hmm"):
        m.fit(x)
    text = caplog.text
    assert "will be overwritten" in text and "'startprob_'" in text
    assert "did not converge in 2 iterations" in text
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="cimodel.hmm"):
        GaussianHMM(10, 2, "full").fit(x[:5])
    assert "degenerate solution" in caplog.text


def test_fit_models_is_quiet_by_default_for_the_learners(caplog):
    # thousands of one-sequence exemplars with more free parameters than frames: no log flood
    groups = [[torch.randn(8, 2, dtype=torch.float64, generator=torch.Generator().manual_seed(i))] for i in range(20)]
    with caplog.at_level(logging.DEBUG, logger="cimodel.hmm"):
        fit_models([GaussianHMM(10, 2, "full", n_iter=3) for _ in groups], groups)
    assert caplog.records == []
    with caplog.at_level(logging.WARNING, logger="cimodel.hmm"):
        fit_models([GaussianHMM(10, 2, "full", n_iter=3) for _ in groups[:2]], groups[:2], warn=True)
    assert "model 1: Fitting a model" in caplog.text


# ------------------------------------------------------------------ 5. convergence monitor
def test_convergence_monitor_and_iteration_count_match_hmmlearn(capsys):
    h = hmmlearn_model("diag")
    xs = data(h, n=4)
    ref = hl.GaussianHMM(3, "diag", init_params="", n_iter=200, tol=1e-2, covars_prior=0.0, min_covar=1e-9,
                         implementation="scaling")
    ref.startprob_, ref.transmat_ = np.ones(3) / 3, np.full((3, 3), 1 / 3)
    ref.means_, ref.covars_ = h.means_ + 1.0, np.ones((3, 2))  # a poor but not degenerate start
    ours = GaussianHMM.from_hmmlearn(ref, topology="ergodic", min_covar=1e-9, verbose=True)
    ref.fit(np.concatenate(xs), [60] * 4)
    ours.fit(xs, init=False)
    assert ours.tol == 1e-2 and ours.monitor_.tol == 1e-2
    assert ours.monitor_.iter == ref.monitor_.iter < 200
    assert ours.monitor_.converged and ref.monitor_.converged and ours.converged_
    np.testing.assert_allclose(ours.monitor_.history, list(ref.monitor_.history), atol=1e-6)
    assert len(capsys.readouterr().err.splitlines()) == ours.monitor_.iter  # verbose: one line per iteration


# ------------------------------------------------------------------ 6. the rest of the surface
@pytest.mark.parametrize("cov", ["diag", "full"])
def test_score_samples_predict_proba_decode_stationary_like_hmmlearn(cov):
    h = hmmlearn_model(cov)
    X = np.concatenate(data(h))
    lengths = [60, 60, 60]
    m = GaussianHMM.from_hmmlearn(h, topology="ergodic")
    ll, post = m.score_samples(X, lengths)
    ref_ll, ref_post = h.score_samples(X, lengths)
    assert ll == pytest.approx(ref_ll, abs=1e-8)
    np.testing.assert_allclose(post.numpy(), ref_post, atol=1e-9)
    np.testing.assert_allclose(m.predict_proba(X, lengths).numpy(), h.predict_proba(X, lengths), atol=1e-9)
    for algorithm in ("viterbi", "map"):
        path, _ = m.decode(X, lengths, algorithm=algorithm)
        _, ref_path = h.decode(X, lengths, algorithm=algorithm)
        np.testing.assert_array_equal(path.numpy(), ref_path)
    vscore, _ = h.decode(X[:60], algorithm="viterbi")
    assert m.decode(X[:60])[1] == pytest.approx(vscore, abs=1e-8)
    np.testing.assert_allclose(m.get_stationary_distribution(), h.get_stationary_distribution(), atol=1e-10)


def test_sample_continues_from_currstate():
    m = GaussianHMM.from_hmmlearn(hmmlearn_model("diag"), topology="ergodic")
    _, states = m.sample(20, torch.Generator().manual_seed(0))
    _, more = m.sample(10, torch.Generator().manual_seed(1), currstate=int(states[-1]))
    assert int(more[0]) == int(states[-1])
    with pytest.raises(ValueError, match="currstate"):
        m.sample(5, currstate=7)


# ------------------------------------------------------------------ 7. GMMHMM
def gmm_pair(cov: str, K=3, C=2, D=2, seed=0):
    rng = np.random.default_rng(seed)
    h = hl.GMMHMM(K, C, covariance_type=cov, init_params="", n_iter=1, tol=-np.inf, min_covar=1e-12)
    h.startprob_, h.transmat_ = rng.dirichlet(np.ones(K)), rng.dirichlet(np.ones(K), size=K)
    h.weights_, h.means_ = rng.dirichlet(np.ones(C), size=K), rng.normal(size=(K, C, D)) * 2
    if cov == "diag":
        h.covars_ = rng.uniform(0.5, 2, (K, C, D))
    else:
        B = rng.normal(size=(K, C, D, D))
        h.covars_ = B @ B.transpose(0, 1, 3, 2) + 0.5 * np.eye(D)
    return h, GMMHMM.from_hmmlearn(h, min_covar=1e-12)


@pytest.mark.parametrize("cov", ["diag", "full"])
def test_gmmhmm_loglik_and_one_em_step_equal_hmmlearn(cov):
    h, m = gmm_pair(cov)
    X = h.sample(300, random_state=4)[0]
    assert m.score(X) == pytest.approx(h.score(X), abs=1e-6)
    with torch.no_grad():
        bank = HMMBank([m, gmm_pair(cov, seed=3)[1]]).log_likelihood([torch.tensor(X), torch.tensor(X[:50])])
    assert float(bank[0, 0]) == pytest.approx(h.score(X), abs=1e-6)
    assert float(bank[1, 0]) == pytest.approx(h.score(X[:50]), abs=1e-6)
    pair = [m, gmm_pair(cov, seed=3)[1]]  # the bank's stack of the models' own forms: exactly GMMHMM.stack
    got, want = HMMBank(pair).stacked(), GMMHMM.stack(pair)
    assert type(got) is type(want) and (got.band, got.covariance_type) == (want.band, want.covariance_type)
    for name in ("log_startprob", "log_transmat", "log_weights", "means", "covars"):
        assert torch.equal(getattr(got, name), getattr(want, name)), name
    h.fit(X)
    m.fit(torch.tensor(X), n_iter=1, tol=-np.inf, init=False)
    for name in ("startprob_", "transmat_", "weights_", "means_", "covars_"):
        np.testing.assert_allclose(getattr(m, name), getattr(h, name), atol=1e-6, err_msg=name)
    assert m.monitor_.history[0] == pytest.approx(h.monitor_.history[0], abs=1e-6)


@pytest.mark.parametrize("cov", ["diag", "full"])
def test_gmmhmm_fit_sample_save_load(tmp_path, cov):
    h, gen = gmm_pair(cov)
    xs = [gen.sample(80, torch.Generator().manual_seed(i))[0] for i in range(4)]
    m = GMMHMM(3, 2, 2, cov, "ergodic", n_iter=25).fit(xs)
    hist = m.monitor_.history
    assert np.all(np.diff(hist) >= -1e-8 * np.abs(hist[1:])) and hist[-1] > hist[0]
    np.testing.assert_allclose(m.weights_.sum(-1), 1.0)
    m.save(tmp_path / "g.pt")
    r = GMMHMM.load(tmp_path / "g.pt")
    assert r.score(xs[0]) == pytest.approx(m.score(xs[0]), abs=1e-10)
    before = r.n_sequences_
    r.absorb(xs[1])
    assert r.n_sequences_ == before + 1
    assert HMMBank([m, r]).sample(2, 10, torch.Generator().manual_seed(0)).shape == (2, 2, 10, 2)
    assert m.generalized_trajectory(30).shape == (30, 2)


# ------------------------------------------------------------------ 8. compiled kernels = PyTorch recursions
@pytest.mark.skipif(not kernels.available(), reason="cimodel.hmm._kernels not built (no C compiler at install)")
def test_compiled_kernels_equal_the_pytorch_recursions():
    h = hmmlearn_model("full", K=4)
    xs = [torch.tensor(x) for x in data(h, n=3, T=300)]
    m = GaussianHMM.from_hmmlearn(h, topology="ergodic")
    fast = (m.log_likelihood(xs), m.score_samples(xs[0])[1], m.decode(xs[1])[0],
            GaussianHMM.from_hmmlearn(h, topology="ergodic").fit(xs, n_iter=3, init=False).means_)
    old = kernels.set_enabled(False)
    try:
        slow = (m.log_likelihood(xs), m.score_samples(xs[0])[1], m.decode(xs[1])[0],
                GaussianHMM.from_hmmlearn(h, topology="ergodic").fit(xs, n_iter=3, init=False).means_)
    finally:
        kernels.set_enabled(old)
    torch.testing.assert_close(fast[0], slow[0], rtol=1e-12, atol=1e-9)
    torch.testing.assert_close(fast[1], slow[1], rtol=0, atol=1e-10)
    assert torch.equal(fast[2], slow[2])
    np.testing.assert_allclose(fast[3], slow[3], atol=1e-9)


@pytest.mark.skipif(not kernels.available(), reason="cimodel.hmm._kernels not built (no C compiler at install)")
@pytest.mark.parametrize("full", [False, True])
def test_compiled_segmentation_moments_equal_the_pytorch_ones(full):
    """The left-right initialisation's moments (a uniform segmentation) in one compiled pass are bit for bit those
    of the PyTorch path, for weighted sequences of models of several sizes in one padded batch."""
    from cimodel.hmm.init import hard_assignments, state_moments
    from cimodel.hmm.sequences import pad_sequences

    g = torch.Generator().manual_seed(3)
    seqs = [torch.randn(int(torch.randint(4, 40, (1,), generator=g)), 3, generator=g, dtype=torch.float64) * 2 + 5
            for _ in range(7)]
    X, lengths = pad_sequences(seqs)
    owner = torch.tensor([0, 0, 1, 2, 2, 2, 1])
    w = torch.rand(7, generator=g, dtype=torch.float64) + 0.25
    models = [GaussianHMM(k, 3, topology="left-right") for k in (4, 6, 3)]
    center = torch.randn(3, 3, generator=g, dtype=torch.float64)
    labels, trans = hard_assignments(models, X, lengths, owner, w, 6)
    slow = (*state_moments(labels, lengths, owner, w, X - center[owner].unsqueeze(1), 3, 6, full), trans)
    fast = kernels.segment_stats(X, lengths, owner, w, torch.tensor([4, 6, 3]), center, 6, full)
    for name, a, b in zip(("post", "obs", "second", "trans"), fast, slow):
        assert a.shape == b.shape and torch.equal(a, b), name
    assert float(fast[0].sum()) == pytest.approx(float((w * lengths).sum()))
