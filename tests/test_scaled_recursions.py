"""The fast scaled recursions (bank scoring, Baum-Welch E-step) against the exact log-space ones.

Both fast paths carry probabilities rescaled only every few frames and recompute, exactly, what their
underflow bound cannot vouch for; these tests drive them through well and badly fitting data, strict end
states, padding and float32, and compare with the log-space recursions (and hmmlearn where it applies).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from cimodel.hmm import GaussianHMM, HMMBank, emissions, fit_models, inference as inf, scaled
from cimodel.hmm.sequences import pad_sequences


def _chain(B: int, K: int, g: torch.Generator, left_right: bool) -> tuple[torch.Tensor, torch.Tensor]:
    if left_right:
        stay = torch.rand(B, K, generator=g, dtype=torch.float64) * 0.5 + 0.4
        A = torch.diag_embed(stay) + torch.diag_embed(1 - stay[:, :-1], 1)
        A[:, -1, -1] = 1.0
        pi = torch.zeros(B, K, dtype=torch.float64)
        pi[:, 0] = 1.0
    else:
        A = torch.rand(B, K, K, generator=g, dtype=torch.float64)
        A = A / A.sum(-1, keepdim=True)
        pi = torch.rand(B, K, generator=g, dtype=torch.float64)
        pi = pi / pi.sum(-1, keepdim=True)
    return pi, A


@pytest.mark.parametrize(("left_right", "strict"), [(False, False), (True, False), (True, True)])
@pytest.mark.parametrize("misfit", [1.0, 100.0, 3000.0])
def test_posteriors_scaled_equal_log_space(left_right, strict, misfit):
    g = torch.Generator().manual_seed(int(misfit) + 7 * left_right + 3 * strict)
    B, T, K = 6, 45, 5
    pi, A = _chain(B, K, g, left_right)
    log_b = -misfit * torch.rand(B, T, K, generator=g, dtype=torch.float64)
    lengths = torch.randint(K, T + 1, (B,), generator=g)
    lengths[0] = T
    end = None
    if strict:
        end = torch.full((B, K), -math.inf, dtype=torch.float64)
        end[:, -1] = 0.0
    band = 1 if left_right else None
    with torch.no_grad():
        g_ref, x_ref, l_ref = inf.posteriors(pi.log(), A.log(), log_b, lengths, end, band)
        g_fast, x_fast, l_fast = scaled.posteriors_scaled(pi.log(), A.log(), log_b, lengths, end, band)
    torch.testing.assert_close(l_fast, l_ref, rtol=1e-10, atol=1e-8)
    torch.testing.assert_close(g_fast, g_ref, rtol=0, atol=1e-9)
    torch.testing.assert_close(x_fast, x_ref, rtol=0, atol=1e-8)
    assert torch.allclose(g_fast.sum((1, 2)), lengths.to(torch.float64))


def _arc(T: int, direction: float, g: torch.Generator) -> torch.Tensor:
    t = torch.linspace(0, 1, T, dtype=torch.float64)
    path = torch.stack([torch.cos(math.pi * t), torch.sin(math.pi * t)], 1) * direction
    return path + 0.05 * torch.randn(T, 2, generator=g, dtype=torch.float64)


def test_scaled_em_statistics_of_a_badly_fitting_sequence_are_exact():
    # A left-right model of reversed arcs reading a forward arc: the winning paths lag far behind the
    # best state for most of the sequence, which is what plain max-rescaling gets wrong.
    g = torch.Generator().manual_seed(0)
    (rev,) = fit_models([GaussianHMM(5, 2, covariance_type="full", seed=1)], [[_arc(40, -1.0, g) for _ in range(3)]])
    x = [_arc(40, 1.0, g), _arc(31, 1.0, g)]
    X, lengths = pad_sequences(x)
    with torch.no_grad():
        args = (rev.log_startprob()[None].expand(2, -1), rev.log_transmat()[None].expand(2, -1, -1),
                rev.log_emission(X), lengths)
        ref = inf.posteriors(*args, None, rev.band)
        fast = scaled.posteriors_scaled(*args, None, rev.band)
    assert float(ref[2].max()) < -1000
    for a, b in zip(fast, ref):
        torch.testing.assert_close(a, b, rtol=1e-9, atol=1e-9)


def test_posteriors_of_a_path_lost_to_underflow_are_exact():
    # Left-right, 2 states at 0 and 10: 30 frames at 10 then 30 at 0. Staying in state 0 throughout (30 bad
    # frames) beats jumping at once (31 bad frames) by ~10 nats, but it falls > 708 nats behind the jumping
    # path by frame 15: a scaled recursion flushes it to 0 and would put the posterior on the wrong path.
    m = GaussianHMM(2, 1, topology="left-right")
    m.transmat_ = np.array([[0.5, 0.5], [0.0, 1.0]])
    m.means_ = np.array([[0.0], [10.0]])
    m.covars_ = np.array([[1.0], [1.0]])
    x = torch.cat([torch.full((30, 1), 10.0), torch.zeros(30, 1)]).double()
    X, lengths = pad_sequences([x])
    with torch.no_grad():
        args = (m.log_startprob()[None], m.log_transmat()[None], m.log_emission(X), lengths, None, m.band)
        ref = inf.posteriors(*args)
        fast = scaled.posteriors_scaled(*args)
        bank = HMMBank([m]).log_likelihood([x])[0, 0]
    assert float(ref[0][0, 45, 0]) > 0.99  # the winning path waited in state 0
    for a, b in zip(fast, ref):
        torch.testing.assert_close(a, b, rtol=1e-9, atol=1e-9)
    assert float(bank) == pytest.approx(float(ref[2][0]), rel=1e-12)


def test_ergodic_path_through_an_underflowed_state_is_recovered():
    # State 1 explains the data but is entered with probability 1e-320 (subnormal): the scaled recursions
    # keep it only approximately, and the bound must send the pair to the exact recursion.
    m = GaussianHMM(2, 1, topology="ergodic")
    m.startprob_ = np.array([1.0 - 1e-12, 1e-12])
    m.transmat_ = np.array([[1.0 - 1e-320, 1e-320], [1e-3, 1.0 - 1e-3]])
    m.means_ = np.array([[0.0], [10.0]])
    m.covars_ = np.array([[1.0], [1.0]])
    x = torch.full((60, 1), 10.0, dtype=torch.float64)
    ref = m.to_hmmlearn()
    ref.implementation = "log"
    want = ref.score(x.numpy())
    with torch.no_grad():
        got = float(HMMBank([m]).log_likelihood([x])[0, 0])
        X, lengths = pad_sequences([x])
        post = scaled.posteriors_scaled(m.log_startprob()[None], m.log_transmat()[None], m.log_emission(X), lengths)
    assert got == pytest.approx(want, rel=1e-9)
    assert float(post[2][0]) == pytest.approx(want, rel=1e-9)


@pytest.mark.parametrize("cov", ["diag", "full"])
@pytest.mark.parametrize("topology", ["ergodic", "left-right"])
def test_bank_equals_log_space_cross_product_from_good_to_terrible_fits(cov, topology):
    rng = np.random.default_rng(3)
    models = []
    for s in range(4):
        m = GaussianHMM(4, 3, covariance_type=cov, topology=topology, seed=s)
        m.means_ = rng.normal(size=(4, 3)) * (1 + 3 * s)
        models.append(m)
    seqs = [torch.tensor(rng.normal(size=(T, 3)) * scale) for T, scale in ((1, 1), (7, 1), (50, 3), (90, 10), (64, 30))]
    bank = HMMBank(models)
    with torch.no_grad():
        got = bank.log_likelihood(seqs)
        want = torch.stack([m.log_likelihood(seqs) for m in models], 1)  # exact log-space forward
        got32 = HMMBank([m.clone().to(torch.float32) for m in models]).log_likelihood([s.float() for s in seqs])
    assert float(want.min()) < -1e4  # the terrible fits are there
    torch.testing.assert_close(got, want, rtol=1e-10, atol=1e-8)
    assert got32.dtype == torch.float32
    torch.testing.assert_close(got32.double(), want, rtol=1e-5, atol=1e-3)


def test_bank_gradient_equals_log_space_gradient():
    rng = np.random.default_rng(5)
    seqs = [torch.tensor(rng.normal(size=(T, 2))) for T in (12, 30, 30)]
    m = GaussianHMM(3, 2, covariance_type="full", seed=2)
    m.means_ = rng.normal(size=(3, 2))
    twin = m.clone()
    HMMBank([m]).log_likelihood(seqs).sum().backward()  # fused scaled forward
    twin.log_likelihood(seqs).sum().backward()  # log-space forward
    for a, b in zip(m.parameters(), twin.parameters()):
        torch.testing.assert_close(a.grad, b.grad, rtol=1e-8, atol=1e-10)


@pytest.mark.parametrize("cov", ["diag", "full"])
def test_batched_emissions_equal_difference_form_far_from_the_origin(cov):
    g = torch.Generator().manual_seed(1)
    B, T, K, D = 3, 20, 4, 3
    X = torch.randn(B, T, D, generator=g, dtype=torch.float64) * 2 + 1e3
    mu = torch.randn(B, K, D, generator=g, dtype=torch.float64) + 1e3
    var = torch.rand(B, K, D, generator=g, dtype=torch.float64) + 0.05
    if cov == "diag":
        want = emissions.log_emission_diag(X, mu, var)
        got = emissions.log_emission_batched(X, mu, var)
    else:
        L = torch.linalg.cholesky(torch.diag_embed(var) + 0.02)
        want = emissions.log_emission_full(X, mu, L)
        got = emissions.log_emission_batched(X, mu, L)
    torch.testing.assert_close(got, want, rtol=1e-12, atol=1e-9)


def test_bank_scores_in_cache_sized_chunks_equal_one_block(monkeypatch):
    rng = np.random.default_rng(9)
    models = [GaussianHMM(3, 2, seed=s) for s in range(3)]
    seqs = [torch.tensor(rng.normal(size=(T, 2)) * 3) for T in (5, 40, 17, 40, 2, 33, 8)]
    with torch.no_grad():
        whole = HMMBank(models).log_likelihood(seqs)
        monkeypatch.setattr(scaled, "_CHUNK_ELEMENTS", 20)  # 9 states x 2 sequences per piece
        pieces = HMMBank(models).log_likelihood(seqs)
    torch.testing.assert_close(pieces, whole, rtol=1e-12, atol=1e-10)
    torch.testing.assert_close(whole, torch.stack([m.log_likelihood(seqs) for m in models], 1), rtol=1e-10, atol=1e-8)


def test_float32_posteriors_are_computed_wide_and_returned_narrow():
    g = torch.Generator().manual_seed(4)
    pi, A = _chain(3, 4, g, left_right=False)
    log_b = -200.0 * torch.rand(3, 80, 4, generator=g, dtype=torch.float64)  # > float32's range over the sequence
    lengths = torch.tensor([80, 61, 7])
    with torch.no_grad():
        ref = inf.posteriors(pi.log(), A.log(), log_b, lengths)
        got = scaled.posteriors_scaled(pi.log().float(), A.log().float(), log_b.float(), lengths)
    assert all(t.dtype == torch.float32 for t in got)
    torch.testing.assert_close(got[2].double(), ref[2], rtol=1e-6, atol=1e-2)
    torch.testing.assert_close(got[0].double(), ref[0], rtol=0, atol=1e-4)


@pytest.mark.parametrize("cov", ["diag", "full", "spherical", "tied"])
@pytest.mark.parametrize("topology,strict", [("left-right", False), ("left-right", True), ("ergodic", False)])
def test_fused_estep_four_pairs_per_vector_equals_one_pair_at_a_time(cov, topology, strict):
    # gauss_estep's lanes (four pairs of any models per vector, ragged lengths, flagged pairs recomputed one by
    # one) against the one-pair kernel, with a badly fitting pair (reversed arcs) among them
    from cimodel.hmm import kernels
    from cimodel.hmm.em import frame_centers

    if not kernels.available():
        pytest.skip("compiled kernels not built")
    g = torch.Generator().manual_seed(3)
    groups = [[_arc(int(T), d, g) for T in torch.randint(12, 45, (3,), generator=g)] for d in (1.0, -1.0, 1.0)]
    models = fit_models([GaussianHMM(5, 2, cov, topology, strict=strict, seed=i) for i in range(3)], groups, n_iter=3)
    groups[1].append(_arc(40, 1.0, g))  # model 1 learnt reversed arcs
    p = GaussianHMM.stack(models).to(torch.float64)
    seqs = [s for grp in groups for s in grp]
    X, lengths = pad_sequences(seqs)
    owner = torch.tensor([i for i, grp in enumerate(groups) for _ in grp])
    w = torch.rand(len(seqs), generator=g, dtype=torch.float64) + 0.5
    center = frame_centers(X, lengths, owner, w, 3)
    args = (X, lengths, owner, w, p.log_startprob, p.log_transmat, p.log_endprob, p.means, p.emission_covars(), center)
    one, lanes = kernels.gauss_estep(*args, lanes=False), kernels.gauss_estep(*args, lanes=True)
    assert float(lanes["loglik"][1]) < -500
    for k in one:
        torch.testing.assert_close(lanes[k], one[k], rtol=1e-12, atol=1e-12 * float(one[k].abs().max()))
