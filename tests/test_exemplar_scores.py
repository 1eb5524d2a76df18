"""reabsorb's kept scores (cimodel.learners.scores): the same log-likelihoods as scoring afresh, new pairs only."""
import torch

import cimodel.learners.scores as scores_module
from cimodel.hmm import GaussianHMM, HMMBank
from cimodel.learners import RBCIL, SimulatedTeacher
from cimodel.learners.scores import ExemplarScores
from cimodel.memory import Exemplar, Prototype

D = 20  # above the lane kernels' 16 features: each pair is scored on its own, so the values are equal bit for bit


def _model(seed: int, shift: float) -> GaussianHMM:
    g = torch.Generator().manual_seed(seed)
    m = GaussianHMM(4, D, topology="left-right", seed=seed)
    m.fit([torch.randn(30, D, dtype=torch.float64, generator=g) + shift for _ in range(2)])
    return m


def _fresh(exemplars, prototypes) -> torch.Tensor:
    with torch.no_grad():
        return HMMBank([p.model for p in prototypes]).log_likelihood([e.sequence for e in exemplars]).to(torch.float64)


class _CountingBank(HMMBank):
    pairs = 0

    def log_likelihood(self, sequences):
        _CountingBank.pairs += len(sequences) * len(self.models)
        return super().log_likelihood(sequences)


def test_kept_scores_equal_fresh_ones_and_only_new_pairs_are_scored(monkeypatch):
    monkeypatch.setattr(scores_module, "HMMBank", _CountingBank)
    g = torch.Generator().manual_seed(1)
    exemplars = [Exemplar(10 + i, 0, None, torch.randn(25, D, dtype=torch.float64, generator=g) + i % 2)
                 for i in range(4)]
    protos = [Prototype(1, 0, "perceptual", _model(1, 0.0)), Prototype(2, 0, "perceptual", _model(2, 1.0))]
    cache = ExemplarScores()
    assert torch.equal(cache.matrix(exemplars, protos), _fresh(exemplars, protos))
    assert _CountingBank.pairs == 8
    assert torch.equal(cache.matrix(exemplars, protos), _fresh(exemplars, protos))
    assert _CountingBank.pairs == 8  # nothing new: nothing scored

    protos[1].model = _model(3, 0.5)  # an updated prototype is a new model object: its column is scored again
    new = Exemplar(14, 0, None, torch.randn(25, D, dtype=torch.float64, generator=g))
    cache.line1(new.sequence, [1], [protos[0].model], [123.0])  # line 1 scored the new exemplar's sequence already
    got = cache.matrix(exemplars + [new], protos)
    assert _CountingBank.pairs == 8 + 5 * 1 + 1 * 0  # the new column, for all five; the new row's other pair known
    assert float(got[4, 0]) == 123.0
    assert torch.equal(got[:4], _fresh(exemplars, protos)) and torch.equal(got[4, 1:], _fresh([new], protos)[0, 1:])

    # an id used again (a step undone) with another sequence, and an exemplar that left WM, are not read back
    again = Exemplar(14, 0, None, torch.randn(25, D, dtype=torch.float64, generator=g))
    cache.forget([10, 14])
    before = _CountingBank.pairs
    got = cache.matrix([exemplars[0], again], protos)
    assert _CountingBank.pairs == before + 2 and torch.equal(got, _fresh([exemplars[0], again], protos))
    assert set(cache._rows) == {10, 14}

    # a model changed in place (by hand: a learning step never does it) is scored again
    with torch.no_grad():
        protos[0].model.means.add_(0.25)
    before = _CountingBank.pairs
    got = cache.matrix([exemplars[0], again], protos)
    assert _CountingBank.pairs == before + 2 and torch.equal(got, _fresh([exemplars[0], again], protos))


def test_in_a_stream_every_kept_score_is_the_fresh_one_and_most_are_kept(monkeypatch):
    monkeypatch.setattr(scores_module, "HMMBank", _CountingBank)
    checked = []
    matrix = ExemplarScores.matrix

    def checking(self, exemplars, prototypes):
        got = matrix(self, exemplars, prototypes)
        assert torch.equal(got, _fresh(exemplars, prototypes))
        checked.append(len(exemplars) * len(prototypes))
        return got

    monkeypatch.setattr(ExemplarScores, "matrix", checking)
    g = torch.Generator().manual_seed(0)
    means = {v: 1.5 * torch.randn(D, dtype=torch.float64, generator=g) for v in "abcd"}
    learner, teacher = RBCIL(D, n_states=3, seed=0), SimulatedTeacher()
    _CountingBank.pairs = 0
    for _ in range(60):
        v = "abcd"[int(torch.randint(4, (1,), generator=g))]
        T = int(torch.randint(20, 35, (1,), generator=g))
        learner.observe(means[v] + torch.randn(T, D, dtype=torch.float64, generator=g), teacher.judging("AB"[v in "cd"]))
    assert len(checked) >= 10
    assert _CountingBank.pairs < 0.5 * sum(checked)  # most pairs were kept, not scored again
