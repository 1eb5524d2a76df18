"""The learner's options for real recordings (issue 10): bad values rejected, each option's behaviour, the
clustering keeping clearly different variants apart and merging near-duplicates, the bounded memory."""
import math

import numpy as np
import pytest
import torch

import modalities

from cimodel import LearnerConfig
from cimodel.clustering import adjusted_rand_index
from cimodel.config import PAPER_READING
from cimodel.learners import RBCIL, SimulatedTeacher
from cimodel.learners import consolidation
from cimodel.learners.base import linear_quantile
from cimodel.hmm.covariance import floor as floor_covariances
from cimodel.learners.estimation import NoiseStatistics, shrink_covariances_
from cimodel.learners.splitting import bic_split, k_means, merge_delta_bic, two_means
from cimodel.memory import Prototype
from cimodel.hmm.serialization import atomic_save

N_STATES = 6


def _demo(kind: str, T: int, g: torch.Generator, noise: float = 0.05) -> torch.Tensor:
    s = torch.linspace(0, 1, T + 1, dtype=torch.float64)
    if kind == "arc":
        p = torch.stack([-torch.cos(math.pi * s), torch.sin(math.pi * s)], 1)
    elif kind == "circle":
        p = torch.stack([torch.cos(2 * math.pi * s), torch.sin(2 * math.pi * s)], 1)
    elif kind == "stroke":
        p = torch.stack([s, -s], 1)
    else:
        raise KeyError(kind)
    p = p * (0.9 + 0.2 * torch.rand((), generator=g, dtype=torch.float64))
    return p.diff(dim=0) * (T / 10) + noise * torch.randn(T, 2, generator=g, dtype=torch.float64)


def _stream(kinds: dict[str, str], n: int, seed: int = 0, noise: float = 0.05):
    """(x, concept, variant) in a seeded order; ``kinds`` maps each variant to its concept."""
    g = torch.Generator().manual_seed(seed)
    items = [v for v in kinds for _ in range(n)]
    order = torch.randperm(len(items), generator=g).tolist()
    return [(_demo(items[i], int(torch.randint(30, 46, (1,), generator=g)), g, noise), kinds[items[i]], items[i])
            for i in order]


def _learn(stream, **kw) -> tuple[RBCIL, SimulatedTeacher]:
    learner = RBCIL(2, n_states=N_STATES, **kw)
    teacher = SimulatedTeacher()
    for x, c, _ in stream:
        learner.observe(x, teacher.judging(c))
    return learner, teacher


# --------------------------------------------------------------------------------------------- settings
@pytest.mark.parametrize("name, bad", [
    ("covariance_prior", -1.0), ("covariance_prior", float("nan")), ("covariance_prior", float("inf")),
    ("covariance_prior", "10"), ("covariance_prior", True), ("covariance_prior", None),
    ("ll_min_quantile", -0.1), ("ll_min_quantile", 1.0), ("ll_min_quantile", float("nan")),
    ("ll_min_quantile", "0.2"), ("ll_min_quantile", False),
    ("absorb_test", "likelihood"), ("absorb_test", None),
    ("conceptual_fit", "retrain"), ("conceptual_fit", 1),
    ("refit_growth", 0.9), ("refit_growth", float("inf")), ("refit_growth", "1.5"), ("refit_growth", True),
    ("exemplar_n_iter", 0), ("exemplar_n_iter", -1), ("exemplar_n_iter", 2.5), ("exemplar_n_iter", "5"),
    ("exemplar_n_iter", True), ("exemplar_n_iter", 10**9),
    ("reabsorb", 1), ("reabsorb", "yes"), ("reabsorb", None),
    ("reservoir", 1), ("reservoir", 0), ("reservoir", -5), ("reservoir", 2.5), ("reservoir", True), ("reservoir", "30"),
    ("recall", "exemplars"), ("recall", "Prototypes"), ("recall", None), ("recall", 1), ("recall", ("prototypes",)),
    ("split_test", "split"), ("split_test", None), ("split_test", True),
    ("split_min", 0), ("split_min", 2.5), ("split_min", "6"), ("split_min", True),
    ("consolidation", "bic"), ("consolidation", None), ("consolidation", True),
    ("consolidation_penalty", 0.0), ("consolidation_penalty", -2.0), ("consolidation_penalty", float("nan")),
    ("consolidation_penalty", float("inf")), ("consolidation_penalty", "2"), ("consolidation_penalty", True),
    ("strict", 1), ("strict", "yes"), ("strict", None),
])
def test_bad_option_values_are_rejected_naming_the_option(name, bad):
    with pytest.raises(ValueError, match=name):
        LearnerConfig(2, **{name: bad})
    with pytest.raises(ValueError, match=name):
        RBCIL(2, **{name: bad})


def test_paper_reading_is_one_call_away():
    cfg = LearnerConfig.paper(2, k_cutoff=0.9)
    assert all(getattr(cfg, k) == v for k, v in PAPER_READING.items())
    assert cfg.k_cutoff == 0.9
    assert cfg.recall == "prototypes" and LearnerConfig(2).recall == "prototypes+exemplars"
    base = LearnerConfig(4, n_states=5)
    assert LearnerConfig.paper(base).n_states == 5 and LearnerConfig.paper(base).absorb_test == "ll_min"
    # every listed point is one where the defaults (LearnerConfig's or a built-in modality's) depart from the paper
    default = LearnerConfig(2)
    same = [k for k, v in PAPER_READING.items() if getattr(default, k) == v]
    assert same == ["num_th", "min_cluster_exemplars", "tol", "n_distance_samples", "exemplar_n_iter", "strict"]
    auditory = modalities.get("auditory").config()  # points where the auditory defaults depart
    assert (auditory.tol, auditory.n_distance_samples, auditory.exemplar_n_iter) == (1e-2, 2, 2)
    for name in ("auditory", "visual"):
        modality = modalities.get(name)
        assert (modality.config().num_th, modality.config().min_cluster_exemplars) == (2, 2)
    literal = modalities.get("auditory").config(**PAPER_READING)
    assert (literal.num_th, literal.min_cluster_exemplars, literal.k_cutoff, literal.n_states) == (3, 3, 0.9, 5)
    assert (literal.tol, literal.n_distance_samples, literal.exemplar_n_iter) == (1e-4, 5, None)
    literal = modalities.get("visual").config(**PAPER_READING)
    assert (literal.num_th, literal.min_cluster_exemplars, literal.covariance_type) == (3, 3, "full")
    assert modalities.get("visual").config().strict and not literal.strict
    assert modalities.get("visual").config().exemplar_n_iter == 5 and literal.exemplar_n_iter is None
    assert not modalities.get("auditory").config().strict and not modalities.get("motor").config().strict


def test_strict_needs_left_right_and_long_enough_demonstrations():
    """strict: a left-right HMM ends in its last state, so a demonstration needs n_states frames (max_jump 1); a
    shorter one is refused naming the reason, and the memory stays as it was."""
    with pytest.raises(ValueError, match="strict=True .* needs topology='left-right'"):
        LearnerConfig(2, strict=True, topology="ergodic")
    assert LearnerConfig(2, strict=True, n_states=6).min_length == 6
    assert LearnerConfig(2, strict=True, n_states=7, max_jump=2).min_length == 4
    assert LearnerConfig(2, n_states=6).min_length == 2
    learner = RBCIL(2, strict=True, n_states=6, num_th=2, min_cluster_exemplars=2)
    teacher = SimulatedTeacher()
    for x, c, _ in _stream({"arc": "A", "stroke": "B"}, 3):
        learner.observe(x, teacher.judging(c))
    before = learner.memory.to_dict()
    with pytest.raises(ValueError, match="5 frame.*strict left-right HMM of 6 states needs at least 6"):
        learner.observe(torch.randn(5, 2, dtype=torch.float64), teacher.judging("A"))
    with pytest.raises(ValueError, match="strict left-right HMM of 6 states"):
        learner.recognize(torch.randn(5, 2, dtype=torch.float64))
    assert str(learner.memory.to_dict()) == str(before)
    assert learner.recognize(torch.randn(6, 2, dtype=torch.float64)).concept is not None


# --------------------------------------------------------------------------------------------- recall
def _exemplar_only_concept():
    """A learner whose concept A has a perceptual prototype and whose concept B only a WM exemplar (no conceptual
    prototypes), and a new demonstration of B."""
    strokes = _stream({"stroke": "B"}, 2, seed=2)
    learner, teacher = _learn(_stream({"arc": "A"}, 10, seed=1) + strokes[:1], conceptual_prototypes=False)
    b = next(c for c, label in teacher.concept_labels.items() if label == "B")
    assert not learner.memory.ltm.of_concept(b) and learner.memory.wm.of_concept(b)
    assert learner.memory.ltm.perceptual()
    return learner, b, strokes[1][0]


def test_recall_setting_is_the_default_of_recognition_and_using_overrides_it():
    learner, b, x = _exemplar_only_concept()
    assert learner.config.recall == "prototypes+exemplars"
    assert learner.recognize(x).concept == b  # only its WM exemplar can recognise B
    assert [r.concept for r in learner.recognize_batch([x, x])] == [b, b]
    assert learner.recognize(x, using="prototypes").concept != b  # the explicit keyword wins
    paper = RBCIL(learner.config.replace(recall="prototypes"))
    paper.memory = learner.memory
    assert paper.recognize(x).concept != b and paper.recognize(x, using="prototypes+exemplars").concept == b
    with pytest.raises(ValueError, match="recognition mode"):
        learner.recognize(x, using="exemplars")


def test_recall_setting_reaches_the_experiments_and_fusion():
    from cimodel.experiments.protocol import evaluate, predict_labels
    from cimodel.fusion import MultimodalRecognizer

    learner, b, x = _exemplar_only_concept()
    labels = {c: f"c{c}" for c in learner.memory.concepts}
    assert predict_labels(learner, labels, [x]) == [labels[b]]
    assert predict_labels(learner, labels, [x], using="prototypes") != [labels[b]]
    ev = evaluate(learner, labels, [x], [labels[b]])
    assert list(ev.accuracy) == ["prototypes+exemplars", "prototypes", "perceptual"]  # the headline first
    assert ev.accuracy == {"prototypes+exemplars": 1.0, "prototypes": 0.0, "perceptual": 0.0}
    i = ev.labels.index(labels[b])
    assert ev.confusion[i, i] == 1  # the confusion matrix is the headline's
    fused = MultimodalRecognizer({"v": learner}, concept_labels={"v": labels})
    assert fused.recognize({"v": x}).concept == labels[b]
    assert MultimodalRecognizer({"v": learner}, concept_labels={"v": labels},
                                using="prototypes").recognize({"v": x}).concept != labels[b]
    with pytest.raises(ValueError, match="recognition mode"):
        MultimodalRecognizer({"v": learner}, concept_labels={"v": labels}, using="all")


def test_learner_file_without_recall_loads_with_the_default(tmp_path):
    learner, b, x = _exemplar_only_concept()
    path = tmp_path / "old.pt"
    learner.save(str(path))
    payload = torch.load(path, weights_only=True)
    del payload["config"]["recall"]  # a file written before the setting existed (and before checksums)
    del payload["digest"]
    torch.save(payload, path)
    old = RBCIL.load(str(path))
    assert old.config.recall == "prototypes+exemplars" and old.recognize(x).concept == b
    paper = learner.config.replace(recall="prototypes")
    learner.config = paper
    learner.save(str(path))
    assert RBCIL.load(str(path)).config.recall == "prototypes"


# --------------------------------------------------------------------------------------------- clustering
def test_clustering_keeps_two_different_variants_apart_and_merges_near_duplicates():
    # concept "B" has two clearly different variants (a circle and a straight stroke), each demonstrated as
    # near-duplicates; concept "A" one variant
    for seed in (3, 4):
        stream = _stream({"arc": "A", "circle": "B", "stroke": "B"}, n=10, seed=seed, noise=0.02)
        learner, teacher = _learn(stream, seed=0)
        names = teacher.concept_labels
        variant_at = [v for _, _, v in stream]
        members: dict[str, list[list[str]]] = {"A": [], "B": []}
        for p in learner.memory.ltm.perceptual():
            members[names[p.concept]].append([variant_at[t] for t in p.members])
        # apart: no perceptual prototype holds both variants, and B has a prototype of each
        assert all(len(set(m)) == 1 for protos in members.values() for m in protos), members
        assert {m[0] for m in members["B"]} == {"circle", "stroke"}, members
        # merged: each variant's near-duplicates mostly sit in ONE prototype
        for variant in ("circle", "stroke"):
            biggest = max(len(m) for m in members["B"] if m[0] == variant)
            assert biggest >= 0.6 * variant_at.count(variant), (variant, members)


# --------------------------------------------------------------------------------------------- each option
def test_competitive_absorption_needs_to_beat_the_conceptual_prototype():
    learner = RBCIL(2, n_states=N_STATES, absorb_test="competitive", ll_min_mode="raw")
    literal = RBCIL(2, n_states=N_STATES, absorb_test="ll_min", ll_min_mode="raw")
    cand = Prototype(0, 0, "perceptual", None, [], ll_min=-100.0)
    assert learner._absorbs(cand, -50.0, -60.0, 10) and literal._absorbs(cand, -50.0, -60.0, 10)
    assert not learner._absorbs(cand, -50.0, -40.0, 10)  # the concept's general model explains x better
    assert literal._absorbs(cand, -50.0, -40.0, 10)
    assert not learner._absorbs(cand, -150.0, -200.0, 10)  # below ll_min either way
    assert learner._absorbs(cand, -50.0, None, 10)  # no conceptual prototype: line 7 as written


def test_ll_min_quantile_is_a_quantile_of_the_members():
    stream = _stream({"arc": "A"}, n=12, seed=1)
    for q in (0.0, 0.3):
        learner, _ = _learn(stream, seed=0, ll_min_quantile=q, ll_min_mode="raw")
        for p in learner.memory.ltm.perceptual():
            with torch.no_grad():
                ll = p.model.log_likelihood(p.sequences).to(torch.float64)
            expected = float(ll.min()) if q == 0 else float(torch.quantile(ll, q))
            assert p.ll_min == pytest.approx(expected, rel=1e-9, abs=1e-9)


def test_linear_quantile_is_torch_quantile():
    """ll_min's quantile without a tensor gives torch.quantile's float64 value to the bit (its lerp rounds once)."""
    rng = np.random.default_rng(0)
    for _ in range(3000):
        n = int(rng.integers(1, 40))
        v = (rng.standard_normal(n) * 10.0 ** rng.uniform(-3, 4, n) - rng.uniform(0, 100, n)).tolist()
        for q in (0.1, 0.25, 0.5, 0.9, float(rng.uniform())):
            assert linear_quantile(v, q) == float(torch.quantile(torch.tensor(v, dtype=torch.float64), q))
    for v, q in (([3.0, -math.inf, 1.0], 0.1), ([-math.inf, 1.0], 0.9), ([-math.inf, -math.inf, 2.0], 0.3)):
        expected = float(torch.quantile(torch.tensor(v, dtype=torch.float64), q))  # an infinity: inf or NaN alike
        got = linear_quantile(v, q)
        assert got == expected or (math.isnan(got) and math.isnan(expected))
    assert math.isnan(linear_quantile([1.0, math.nan], 0.5))
    with pytest.raises(ValueError, match="no values"):
        linear_quantile([], 0.1)


def test_conceptual_refit_follows_the_growth_schedule():
    learner = RBCIL(2, n_states=N_STATES, conceptual_fit="refit", refit_growth=1.25)
    p = Prototype(0, 0, "conceptual", None, [])
    due = []
    for n in range(1, 31):
        p.n_encoded = n
        if learner._refits(p, n - 1):
            due.append(n)
    assert due == [1, 2, 3, 4, 5, 7, 9, 12, 15, 19, 24, 30]
    every = RBCIL(2, n_states=N_STATES, conceptual_fit="refit", refit_growth=1.0)
    assert all(every._refits(Prototype(0, 0, "conceptual", None, [], n_encoded=n), n - 1) for n in range(1, 20))
    absorb = RBCIL(2, n_states=N_STATES, conceptual_fit="absorb")
    assert not absorb._refits(Prototype(0, 0, "conceptual", None, [], n_encoded=5), 4)
    perceptual = Prototype(0, 0, "perceptual", None, [], n_encoded=5)
    assert not learner._refits(perceptual, 4)


def test_exemplar_n_iter_caps_the_fits_of_wm_exemplars_only():
    """New_W exemplars (and so a new concept's first conceptual prototype) stop at exemplar_n_iter iterations; the
    perceptual prototypes made from them and the conceptual refits keep n_iter; None is the paper (n_iter)."""
    stream = _stream({"arc": "A", "circle": "B"}, 6, seed=3)
    capped, _ = _learn(stream, exemplar_n_iter=1, tol=0.0, n_iter=6)
    plain, _ = _learn(stream, tol=0.0, n_iter=6)
    iterations = lambda els: [len(e.model.monitor_.history) for e in els]  # noqa: E731
    assert len(capped.memory.wm) >= 3 and set(iterations(capped.memory.wm)) == {1}
    assert set(iterations(plain.memory.wm)) == {6}
    # the prototypes: made by Try_Clustering from >= 2 exemplars, or refitted (conceptual) on what they encode
    assert len(capped.memory.ltm.perceptual()) == 2 and len(capped.memory.ltm) == 4
    assert all(p.n_encoded > 1 for p in capped.memory.ltm) and set(iterations(capped.memory.ltm)) == {6}


def test_reservoir_bounds_what_a_prototype_stores_but_not_what_it_encodes():
    stream = _stream({"arc": "A"}, n=40, seed=2)
    learner, _ = _learn(stream, seed=0, reservoir=6)
    protos = list(learner.memory.ltm)
    assert all(len(p.sequences) <= 6 for p in protos)
    encoded = sum(p.n_encoded for p in learner.memory.ltm.perceptual()) + learner.memory.wm_size
    assert encoded == len(stream)  # every demonstration is in a perceptual prototype or bare in WM
    assert max(p.n_encoded for p in learner.memory.ltm.perceptual()) > 6
    for p in protos:
        assert len(p.members) == p.n_encoded
        assert all(any(torch.equal(s, x) for x, _, _ in stream) for s in p.sequences)
    assert learner.memory.ltm.conceptual(0).n_encoded == sum(r.branch != "absorbed" for r in learner.history)


def test_noise_prior_shrinks_one_demonstration_exemplars_and_is_saved(tmp_path):
    g = torch.Generator().manual_seed(0)
    xs = [_demo("arc", 40, g) for _ in range(3)]
    noise = NoiseStatistics(2)
    for x in xs:
        noise.perceive(x)
    d = torch.cat([x.diff(dim=0) for x in xs])
    assert torch.allclose(noise.covariance(1e-9), d.T @ d / (2 * d.shape[0]))
    cov = noise.sum_outer / noise.frames  # the floor binds or not: floor's value either way
    for floor in (1e-9, 10.0 * float(torch.linalg.eigvalsh(cov)[0])):
        noise._covariance = None
        assert torch.equal(noise.covariance(floor), floor_covariances(0.5 * (cov + cov.T), "full", floor))
    plain = RBCIL(2, n_states=N_STATES, covariance_type="full", covariance_prior=0.0)._fit_groups([[xs[0]]])[0]
    shrunk = plain.clone()
    sigma0 = noise.covariance(1e-3)
    shrink_covariances_(shrunk, 10.0, sigma0)
    n = plain.statistics_.post.reshape(-1)
    expected = (n[:, None, None] * plain.covariance_matrices() + 10.0 * sigma0) / (n[:, None, None] + 10.0)
    assert torch.allclose(shrunk.covariance_matrices(), expected, atol=1e-8)
    # diagonal models are shrunk in their raw form: bit for bit what the covars_ setter makes of the same formula
    plain = RBCIL(2, n_states=N_STATES, covariance_prior=0.0)._fit_groups([[xs[0]]])[0]
    fast, ref = plain.clone(), plain.clone()
    shrink_covariances_(fast, 10.0, sigma0)
    n = plain.statistics_.post.reshape(-1)
    ref.covars_ = ((n[:, None] * plain.variances() + 10.0 * torch.diagonal(sigma0)) / (n[:, None] + 10.0)
                   ).clamp_min(plain.min_covar)
    assert plain.covariance_type == "diag" and not torch.equal(fast.cov_raw, plain.cov_raw)
    assert torch.equal(fast.cov_raw, ref.cov_raw)
    learner, _ = _learn(_stream({"arc": "A", "stroke": "B"}, n=5), seed=0)
    assert learner.noise.frames > 0
    path = tmp_path / "m.pt"
    learner.save(path)
    back = RBCIL.load(path)
    assert back.noise.frames == learner.noise.frames
    assert torch.equal(back.noise.sum_outer, learner.noise.sum_outer)
    assert [p.members for p in back.memory.ltm] == [p.members for p in learner.memory.ltm]
    assert [p.n_encoded for p in back.memory.ltm] == [p.n_encoded for p in learner.memory.ltm]


# --------------------------------------------------------------------------------------------- split test
def test_split_min_must_leave_each_half_a_cluster():
    with pytest.raises(ValueError, match="split_min"):
        LearnerConfig(2, split_test="bic", split_min=3, min_cluster_exemplars=2)
    assert LearnerConfig(2, split_test="bic", split_min=4, min_cluster_exemplars=2).split_min == 4
    assert LearnerConfig(2, split_min=3, min_cluster_exemplars=2).split_test == "none"  # only checked when used


def _learner_that_perceived(seqs, **kw) -> RBCIL:
    learner = RBCIL(2, n_states=N_STATES, split_test="bic", **kw)
    for x in seqs:
        learner._perceive(x)
    return learner


def test_bic_split_separates_two_variants_and_keeps_one_whole():
    g = torch.Generator().manual_seed(5)
    circles = [_demo("circle", 36, g) for _ in range(6)]
    strokes = [_demo("stroke", 36, g) for _ in range(6)]
    learner = _learner_that_perceived(circles + strokes)
    mixed = [s for pair in zip(circles, strokes) for s in pair]
    res = bic_split(mixed, learner._fit_groups, seed=0)
    assert res is not None and res.delta_bic > 0
    assert len(set(res.labels[0::2])) == 1 and len(set(res.labels[1::2])) == 1 and res.labels[0] != res.labels[1]
    whole = bic_split(circles + [_demo("circle", 36, g) for _ in range(6)], learner._fit_groups, seed=0)
    assert whole is None or whole.delta_bic < 0
    assert bic_split(circles[:3], learner._fit_groups, seed=0) is None  # too few for two halves of 2
    assert two_means(torch.zeros(4, 3).numpy(), seed=0) is None  # identical rows: no two clusters


def test_k_means_finds_three_separated_groups_and_refuses_more_clusters_than_distinct_rows():
    rng = np.random.default_rng(0)
    truth = np.repeat([0, 1, 2], 5)
    x = np.array([[0.0, 0.0], [6.0, 0.0], [0.0, 6.0]])[truth] + rng.normal(scale=0.3, size=(15, 2))
    labels = k_means(x, 3, seed=0)
    assert labels is not None and adjusted_rand_index(
        [[int(((labels == j) & (truth == v)).sum()) for v in range(3)] for j in range(3)]) == 1.0
    assert k_means(np.repeat([[0.0, 1.0], [2.0, 3.0]], 3, axis=0), 3, seed=0) is None  # two distinct rows
    assert (two_means(x[:10], seed=0) == k_means(x[:10], 2, seed=0)).all()


def test_split_replaces_an_impure_prototype_by_its_pure_halves_and_merge_undoes_duplicates():
    g = torch.Generator().manual_seed(6)
    circles = [_demo("circle", 36, g) for _ in range(6)]
    strokes = [_demo("stroke", 36, g) for _ in range(6)]
    mixed = [s for pair in zip(circles, strokes) for s in pair]
    learner = _learner_that_perceived(mixed, split_min=6)
    mem = learner.memory
    y = learner._new_concept(mixed[0], torch.zeros(3, 4), 0)
    impure = Prototype(mem.new_model_id(), y, "perceptual", learner._fit_groups([mixed])[0], step=12)
    impure.sequences, impure.n_encoded, impure.members = list(mixed), 12, list(range(12))
    mem.ltm.add(impure)
    learner._refresh_ll_min([impure])
    assert RBCIL(2, n_states=N_STATES)._split_prototypes(y, {}, 12) == 0  # split_test="none": nothing
    assert learner._split_due(impure, 0) and not learner._split_due(impure, 12)
    assert learner._split_prototypes(y, {}, 12) >= 1
    halves = mem.ltm.perceptual(y)
    assert impure.id not in {p.id for p in halves}
    assert sorted(t for p in halves for t in p.members) == list(range(12))  # the members are partitioned
    for p in halves:
        assert len({t % 2 for t in p.members}) == 1, p.members  # even steps circles, odd steps strokes
        assert p.ll_min is not None and len(p.sequences) == p.n_encoded == len(p.members)
    # two prototypes of one variant are merged back into one; prototypes of different variants are not
    circle_halves = [p for p in halves if p.members[0] % 2 == 0]
    stroke_halves = [p for p in halves if p.members[0] % 2 == 1]
    assert merge_delta_bic([circle_halves[0].sequences, stroke_halves[0].sequences],
                           [circle_halves[0].model, stroke_halves[0].model],
                           learner._fit_groups([circle_halves[0].sequences + stroke_halves[0].sequences])[0]) < 0
    extra = Prototype(mem.new_model_id(), y, "perceptual", learner._fit_groups([circles[:3]])[0], step=13)
    extra.sequences, extra.n_encoded, extra.members = [c.clone() for c in circles[:3]], 3, [20, 22, 24]
    mem.ltm.add(extra)
    learner._refresh_ll_min([extra])
    n_before = len(mem.ltm.perceptual(y))
    learner._score(circles[0])  # caches the line-1 bank of the current prototypes
    assert learner._merge_prototypes(y, {p.id: p.n_encoded for p in halves}) >= 1
    scores = learner._score(circles[0])  # after a merge, line 1 scores the prototypes now in LTM
    assert set(scores) == {p.ref for p in mem.ltm}
    for p in mem.ltm:
        with torch.no_grad():
            assert scores[p.ref][1] == pytest.approx(float(p.model.log_likelihood([circles[0]])[0]), rel=1e-9)
    after = mem.ltm.perceptual(y)
    assert len(after) < n_before
    assert all(len({t % 2 for t in p.members}) == 1 for p in after)  # still pure
    assert {20, 22, 24} <= {t for p in after for t in p.members}


def _concept_with(learner: RBCIL, groups: list[list[torch.Tensor]], steps: list[list[int]]) -> tuple[int, list]:
    """A concept whose perceptual prototypes encode ``groups`` (learning steps ``steps``)."""
    mem = learner.memory
    y = learner._new_concept(groups[0][0], torch.zeros(3, 4), 0)
    protos = []
    for seqs, members in zip(groups, steps):
        p = Prototype(mem.new_model_id(), y, "perceptual", learner._fit_groups([seqs])[0], step=max(members))
        p.sequences, p.n_encoded, p.members = list(seqs), len(seqs), list(members)
        mem.ltm.add(p)
        protos.append(p)
    learner._refresh_ll_min(protos)
    return y, protos


def test_consolidation_regroups_mixed_and_duplicate_prototypes_into_one_pure_prototype_per_variant():
    g = torch.Generator().manual_seed(7)
    circles = [_demo("circle", 36, g) for _ in range(8)]
    strokes = [_demo("stroke", 36, g) for _ in range(8)]
    learner = _learner_that_perceived(circles + strokes)
    # an impure prototype (circles at even steps, strokes at odd), and a circle and a stroke prototype of 3 each
    mixed = [s for pair in zip(circles[:5], strokes[:5]) for s in pair]
    y, protos = _concept_with(learner, [mixed, circles[5:], strokes[5:]],
                              [list(range(10)), [10, 12, 14], [11, 13, 15]])
    version = learner.memory.version
    learner._score(circles[0])  # caches the line-1 bank of the prototypes before
    assert learner.consolidate() == {y: (3, 2)}
    after = learner.memory.ltm.perceptual(y)
    assert len(after) == 2 and not {p.id for p in protos} & {p.id for p in after}
    assert sorted(t for p in after for t in p.members) == list(range(16))  # the members are partitioned
    for p in after:
        assert len({t % 2 for t in p.members}) == 1, p.members  # pure: all circles or all strokes
        assert p.members == sorted(p.members) and len(p.sequences) == p.n_encoded == len(p.members)
        assert p.ll_min is not None
    assert learner.memory.version > version
    scores = learner._score(circles[0])  # line 1 now scores the consolidated prototypes
    assert set(scores) == {p.ref for p in learner.memory.ltm}
    assert learner.consolidate() == {}  # a consolidated concept is left as it is


def test_consolidation_search_merges_down_out_of_a_partition_hard_em_cannot_leave():
    g = torch.Generator().manual_seed(1)
    small = [_demo("circle", 36, g) for _ in range(6)]
    large = [_demo("circle", 36, g) * 1.3 for _ in range(6)]  # the same variant, another "speaker"
    strokes = [_demo("stroke", 36, g) for _ in range(6)]
    seqs = small + large + strokes
    learner = _learner_that_perceived(seqs)
    stuck = np.array([0] * 6 + [1] * 12)  # the large circles kept with the strokes
    truth = np.array([0] * 12 + [1] * 6)
    fits = {2: consolidation._search(seqs, [stuck], 2, learner._fit_groups, 2),
            3: consolidation._search(seqs, [np.repeat([0, 1, 2], 6)], 3, learner._fit_groups, 2)}
    assert consolidation.same_partition(fits[2][1].tolist(), stuck.tolist())  # hard EM does not leave it
    cll_stuck = fits[2][0]
    consolidation.merge_down(seqs, fits, learner._fit_groups, 2)
    assert consolidation.same_partition(fits[2][1].tolist(), truth.tolist())  # both circles merged from k = 3
    assert fits[2][0] > cll_stuck + 100
    kept = fits[2][1].copy()
    consolidation.merge_down(seqs, fits, learner._fit_groups, 2)  # nothing better left: unchanged
    assert np.array_equal(fits[2][1], kept)


def test_consolidation_leaves_pure_prototypes_and_those_over_the_reservoir_alone_and_undoes_a_failure():
    g = torch.Generator().manual_seed(8)
    circles = [_demo("circle", 36, g) for _ in range(6)]
    strokes = [_demo("stroke", 36, g) for _ in range(6)]
    learner = _learner_that_perceived(circles + strokes)
    y, protos = _concept_with(learner, [circles, strokes], [[0, 2, 4, 6, 8, 10], [1, 3, 5, 7, 9, 11]])
    assert learner.consolidate() == {}
    assert [p.id for p in learner.memory.ltm.perceptual(y)] == [p.id for p in protos]
    # a prototype that encodes more than it stores (over the reservoir) cannot be re-partitioned: left out
    mixed = [s for pair in zip(circles, strokes) for s in pair]
    z, (sampled,) = _concept_with(learner, [mixed], [list(range(20, 32))])
    sampled.n_encoded, sampled.members = 40, list(range(20, 60))
    assert learner.consolidate() == {}
    assert learner.memory.ltm.perceptual(z) == [sampled]
    # a failure half-way leaves the memory as it was
    sampled.n_encoded, sampled.members = 12, list(range(20, 32))
    before = {p.id: (list(p.members), p.model) for p in learner.memory.ltm.perceptual()}
    calls = []

    def failing(groups, *args, **kw):
        calls.append(len(groups))
        if len(calls) > 2:
            raise RuntimeError("interrupted")
        return RBCIL._fit_groups(learner, groups, *args, **kw)

    learner._fit_groups = failing
    with pytest.raises(RuntimeError, match="interrupted"):
        learner.consolidate()
    assert {p.id: (list(p.members), p.model) for p in learner.memory.ltm.perceptual()} == before
    del learner._fit_groups
    assert learner.consolidate() == {z: (1, 2)}


def test_consolidation_at_the_end_of_a_stream_by_the_fold_runners_and_after_save_and_load(tmp_path):
    from cimodel.experiments.lightning import ConceptLearningModule
    from cimodel.experiments.protocol import learn_stream

    stream = _stream({"arc": "A", "circle": "B", "stroke": "B"}, n=10, seed=1, noise=0.05)
    xs, ys, variant_at = [x for x, _, _ in stream], [c for _, c, _ in stream], [v for _, _, v in stream]
    kw = dict(n_states=N_STATES, seed=0, num_th=2, min_cluster_exemplars=2)  # the real-data modalities' sizes
    plain = RBCIL(2, **kw)
    learn_stream(plain, xs, ys, teacher=SimulatedTeacher())
    learner = RBCIL(2, **kw, consolidation="end")
    learn_stream(learner, xs, ys, teacher=SimulatedTeacher())
    by_concept = {}
    for p in learner.memory.ltm.perceptual():
        assert len({variant_at[t] for t in p.members}) == 1  # every prototype pure
        by_concept.setdefault(p.concept, []).append(p)
    assert sorted(len(v) for v in by_concept.values()) == [1, 2]  # one per variant: arc; circle and stroke
    # speech re-clusters at 1.5x the Schwarz penalty, the gestures at LearnerConfig's 2x (benchmarks/README.md)
    assert modalities.get("auditory").config().consolidation_penalty == 1.5
    assert modalities.get("visual").config().consolidation_penalty == LearnerConfig(2).consolidation_penalty == 2.0
    assert plain.memory.n_perceptual > learner.memory.n_perceptual == 3  # the stream alone made more
    path = str(tmp_path / "consolidated.pt")
    learner.save(path)
    again = RBCIL.load(path)
    assert again.config.consolidation == "end" and again.memory.n_perceptual == learner.memory.n_perceptual
    # the Lightning loop's end of training consolidates when the config says so, and only then
    stepwise = RBCIL(2, **kw, consolidation="end")
    teacher = SimulatedTeacher()
    for x, c in zip(xs, ys):
        stepwise.observe(x, teacher.judging(c))
    n_plain, n_stepwise = plain.memory.n_perceptual, stepwise.memory.n_perceptual
    ConceptLearningModule(plain).on_train_end()
    assert plain.memory.n_perceptual == n_plain
    ConceptLearningModule(stepwise, teacher=teacher).on_train_end()
    assert stepwise.memory.n_perceptual < n_stepwise
    assert all(len({variant_at[t] for t in p.members}) == 1 for p in stepwise.memory.ltm.perceptual())


def test_split_test_in_a_stream_keeps_variants_apart_and_survives_save_and_load(tmp_path):
    stream = _stream({"arc": "A", "circle": "B", "stroke": "B"}, n=10, seed=3, noise=0.02)
    learner, teacher = _learn(stream, seed=0, split_test="bic")
    variant_at = [v for _, _, v in stream]
    for p in learner.memory.ltm.perceptual():
        assert len({variant_at[t] for t in p.members}) == 1
    encoded = sum(p.n_encoded for p in learner.memory.ltm.perceptual()) + learner.memory.wm_size
    assert encoded == len(stream)
    assert all(r.prototypes_split >= 0 for r in learner.history)
    path = str(tmp_path / "split.pt")
    learner.save(path)
    again = RBCIL.load(path)
    assert again.config.split_test == "bic"
    assert [r.prototypes_split for r in again.history] == [r.prototypes_split for r in learner.history]
