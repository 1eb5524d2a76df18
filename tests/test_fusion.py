"""Multimodal fusion (eqs. 24-26) on a constructed case where each modality alone confuses a different pair."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from cimodel import RBCIL, MultimodalRecognizer, SimulatedTeacher, recognition_confidence
from cimodel.fusion import fuse_scores

# modality "a" cannot tell A from B; modality "b" cannot tell B from C.
DIRECTIONS = {
    "a": {"A": (1.0, 0.0), "B": (1.0, 0.0), "C": (0.0, 1.0)},
    "b": {"A": (-1.0, 1.0), "B": (1.0, 1.0), "C": (1.0, 1.0)},
}


def demo(modality: str, concept: str, rng: np.random.Generator, T: int = 16) -> torch.Tensor:
    d = np.array(DIRECTIONS[modality][concept])
    t = np.linspace(0, 1, T)[:, None]
    return torch.tensor(t * d * 3 + rng.normal(scale=0.15, size=(T, 2)))


@pytest.fixture(scope="module")
def trained():
    rng = np.random.default_rng(0)
    stream = [c for _ in range(8) for c in "ABC"]
    learners = {}
    keys = {}
    for m in ("a", "b"):
        learner = RBCIL(2, n_states=3, seed=1)
        teacher = SimulatedTeacher()
        for c in stream:
            learner.observe(demo(m, c, rng), teacher.judging(c))
        learners[m] = learner
        keys[m] = dict(teacher.concept_labels)
    test = [(c, {m: demo(m, c, rng) for m in ("a", "b")}) for _ in range(10) for c in "ABC"]
    return learners, keys, test


def test_fusion_beats_each_modality_alone(trained):
    learners, keys, test = trained
    truth = [c for c, _ in test]
    accs = {}
    for combo in (("a",), ("b",), ("a", "b")):
        rec = MultimodalRecognizer({m: learners[m] for m in combo}, concept_labels={m: keys[m] for m in combo})
        out = rec.recognize_batch([{m: p[m] for m in combo} for _, p in test])
        accs[combo] = np.mean([o.concept == y for o, y in zip(out, truth)])
    assert accs[("a", "b")] >= 0.95
    assert accs[("a", "b")] > accs[("a",)] + 0.15
    assert accs[("a", "b")] > accs[("b",)] + 0.15
    # each modality alone gets the concept it can separate right
    rec_a = MultimodalRecognizer({"a": learners["a"]}, concept_labels={"a": keys["a"]})
    assert all(r.concept == "C" for r in rec_a.recognize_batch([{"a": p["a"]} for c, p in test if c == "C"]))


def test_fused_score_is_sum_of_per_frame_terms_and_confidence(trained):
    learners, keys, test = trained
    rec = MultimodalRecognizer(learners, concept_labels=keys)
    c, item = test[0]
    out = rec.recognize(item)
    # eq. 24 by hand: per modality, max over the concept's prototypes of log P / T
    for key, score in out.scores.items():
        manual = 0.0
        for m in ("a", "b"):
            seq = item[m]
            r = learners[m].recognize(seq)
            cid = {v: k for k, v in keys[m].items()}[key]
            manual += r.scores[cid] / seq.shape[0]
        assert score == pytest.approx(manual, rel=1e-9)
    assert out.concept == max(out.scores, key=out.scores.get)  # eq. 25
    # eq. 26 on the items modality "a" confuses (A, B): its margin is about zero or negative, the fused one
    # is clearly positive
    confused = [(c, p) for c, p in test if c in "AB"]
    truth = [c for c, _ in confused]
    conf_fused = recognition_confidence(rec.recognize_batch([p for _, p in confused]), truth)
    single = MultimodalRecognizer({"a": learners["a"]}, concept_labels={"a": keys["a"]})
    conf_a = recognition_confidence(single.recognize_batch([{"a": p["a"]} for _, p in confused]), truth)
    assert conf_a < 0.2 * conf_fused and conf_fused > 0.5


def test_missing_term_is_never_worth_more_than_a_present_one():
    # issue 11, item 10: modality b knows only Arc; an Arc demonstration, noise in b
    terms = {"a": {"Arc": -3.67, "Eight": -7.41}, "b": {"Arc": -16.26}}
    fused = fuse_scores(terms)  # default: the modality's worst per-frame score for a missing term
    assert fused == pytest.approx({"Arc": -19.93, "Eight": -7.41 - 16.26})
    assert max(fused, key=fused.get) == "Arc"
    assert fuse_scores(terms, missing="common") == pytest.approx({"Arc": -19.93})  # only concepts known everywhere
    assert fuse_scores(terms, missing="skip") == pytest.approx({"Arc": -19.93, "Eight": -7.41})  # the old rule
    assert fuse_scores({"a": {"A": -1.0, "B": -2.0}, "b": {"A": -0.5}}) == {"A": -1.5, "B": -2.5}
    # no concept known in every modality: no candidate under "common"; each one with the other's worst term
    assert fuse_scores({"a": {"A": -1.0}, "b": {"B": -2.0}}, missing="common") == {}
    assert fuse_scores({"a": {"A": -1.0}, "b": {"B": -2.0}}) == {"A": -3.0, "B": -3.0}
    with pytest.raises(ValueError, match="missing"):
        fuse_scores(terms, missing="zero")


def test_concept_unknown_to_a_modality_does_not_win_on_its_noise():
    rng = np.random.default_rng(3)
    stream = [c for _ in range(6) for c in "AB"]
    a, b = RBCIL(2, n_states=3, seed=1), RBCIL(2, n_states=3, seed=1)
    ta, tb = SimulatedTeacher(), SimulatedTeacher()
    for c in stream:
        a.observe(demo("a", "A" if c == "A" else "C", rng), ta.judging(c))  # a tells A from B
    for _ in range(6):
        b.observe(demo("b", "A", rng), tb.judging("A"))  # b only ever saw A
    labels = {"a": ta.concept_labels, "b": tb.concept_labels}
    items = [{"a": demo("a", "A", rng), "b": torch.tensor(rng.normal(scale=3.0, size=(16, 2)))} for _ in range(10)]
    fused = MultimodalRecognizer({"a": a, "b": b}, concept_labels=labels).recognize_batch(items)
    assert all(r.concept == "A" for r in fused)
    skip = MultimodalRecognizer({"a": a, "b": b}, concept_labels=labels, missing="skip").recognize_batch(items)
    assert any(r.concept == "B" for r in skip)  # the rule this replaces: B wins on the missing b term


def test_skipped_modality_and_errors(trained):
    learners, keys, test = trained
    rec = MultimodalRecognizer(learners, concept_labels=keys)
    with pytest.raises(ValueError, match="unknown modalities"):
        rec.recognize({"a": test[0][1]["a"], "sound": test[0][1]["b"]})
    with pytest.raises(ValueError, match="feature dimension|dimension"):
        rec.recognize({"a": torch.zeros(10, 3, dtype=torch.float64), "b": test[0][1]["b"]})
    with pytest.raises(ValueError, match="perceives modalities"):
        rec.recognize_batch([{"a": test[0][1]["a"]}, {"b": test[0][1]["b"]}])
    with pytest.raises(ValueError, match="NaN"):
        bad = test[0][1]["a"].clone()
        bad[3, 0] = float("nan")
        rec.recognize({"a": bad, "b": test[0][1]["b"]})
    with pytest.raises(ValueError, match="no label"):
        MultimodalRecognizer(learners)  # RBCIL concepts carry no label: keys must be given
