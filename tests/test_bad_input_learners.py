"""Bad input to the learners, their memory and files, recall, fusion and the batch baselines: clear errors, and
the memory is never changed through what the learner hands out."""
from __future__ import annotations

import copy
import io
import math

import numpy as np
import pytest
import torch

from cimodel.baselines import BatchPerceptual
from cimodel.config import LearnerConfig
from cimodel.fusion import MultimodalRecognizer, fuse_scores
from cimodel.learners import EBCIL, RBCIL, MemoryFileError, SimulatedTeacher
from cimodel.learners.teachers import InteractiveTeacher
from cimodel.memory import ModelRef
from cimodel.recall import Recognition, recognize_scores
from cimodel.hmm.serialization import atomic_save
from helpers import stream


@pytest.fixture(scope="module")
def taught() -> RBCIL:
    learner, teacher = RBCIL(2, n_states=4, n_iter=5), SimulatedTeacher()
    for x, c in stream(n=6):
        learner.observe(x, teacher.judging(c))
    assert learner.memory.n_perceptual > 0
    return learner


def tampered(learner, change) -> io.BytesIO:
    buf = io.BytesIO()
    learner.save(buf)
    buf.seek(0)
    payload = torch.load(buf, weights_only=True)
    change(payload)
    out = io.BytesIO()
    atomic_save(payload, out)  # a crafted file with a valid checksum
    out.seek(0)
    return out


def x0() -> torch.Tensor:
    return stream(n=1, seed=3)[0][0]


# ------------------------------------------------------------------ 1: numpy scalars in the config
@pytest.mark.parametrize("setting", [{"k_cutoff": np.float64(0.5)}, {"min_covar": np.float32(1e-3)},
                                     {"covariance_prior": np.float64(10.0)}, {"covariance_type": np.str_("diag")},
                                     {"n_iter": np.int64(5)}, {"strict": np.bool_(True)},
                                     {"reservoir": np.int32(20)}])
def test_numpy_scalars_in_the_config_are_stored_plain_and_the_file_loads(setting):
    learner = RBCIL(n_features=2, n_states=3, **setting)
    assert all(type(v) in (bool, int, float, str, type(None)) for v in learner.config.to_dict().values())
    learner.observe(x0(), SimulatedTeacher().judging("A"))
    buf = io.BytesIO()
    learner.save(buf)
    buf.seek(0)
    assert RBCIL.load(buf).config == learner.config


def test_numpy_int_is_accepted_for_an_int_setting():
    c = LearnerConfig(np.int64(2), n_states=np.int64(3))
    assert (c.n_features, c.n_states) == (2, 3) and type(c.n_states) is int


@pytest.mark.parametrize("value", [np.array(["diag"]), ["diag"], b"diag"])
def test_a_choice_that_is_not_a_string_is_rejected(value):
    with pytest.raises(ValueError, match="covariance_type=.*expected one of"):
        LearnerConfig(2, covariance_type=value)


def test_a_float_for_an_int_setting_is_still_rejected():
    with pytest.raises(ValueError, match="n_states must be a positive int"):
        LearnerConfig(2, n_states=np.float64(3.0))


# ------------------------------------------------------------------ 2: what regenerate hands out is a copy
def test_regenerated_motor_program_and_a_y_are_copies():
    learner = RBCIL(n_features=2, n_states=3)
    learner.observe(x0(), SimulatedTeacher().judging("A"), action=torch.ones(5, 2, dtype=torch.float64))
    learner.regenerate(0).trajectory.mul_(-7)
    learner.memory.a_y[0].mul_(3)
    assert torch.equal(learner.memory.concepts[0].motor_program, torch.ones(5, 2, dtype=torch.float64))


def test_a_teacher_that_changes_the_shown_gesture_does_not_change_memory():
    learner = RBCIL(n_features=2, n_states=3)
    learner.observe(x0(), SimulatedTeacher().judging("A"), action=torch.ones(5, 2, dtype=torch.float64))
    teacher = InteractiveTeacher(show=lambda cid, regen: regen.trajectory.cumsum_(0), input=lambda p: "n")
    learner.observe(stream(n=1, seed=4)[1][0], teacher)
    assert torch.equal(learner.memory.concepts[0].motor_program, torch.ones(5, 2, dtype=torch.float64))


def test_motor_inverse_gets_a_copy_of_the_demonstration():
    learner = RBCIL(n_features=2, n_states=3, motor_inverse=lambda x: x.mul_(0).add_(1.0))
    x = x0()
    learner.observe(x, SimulatedTeacher().judging("A"))
    assert torch.equal(learner.memory.wm[0].sequence, x)


# ------------------------------------------------------------------ 3: complex motor programs
@pytest.mark.parametrize("action", [torch.tensor([complex(float("inf"), float("nan"))]),
                                    torch.ones(3, dtype=torch.complex128)])
def test_complex_actions_are_rejected(action):
    learner = RBCIL(n_features=2, n_states=3)
    with pytest.raises(ValueError, match="action is complex"):
        learner.observe(x0(), lambda c: -1, action=action)
    assert learner.memory.n_concepts == 0 and not learner.history
    with pytest.raises(ValueError, match=r"motor_inverse\(x\) is complex"):
        RBCIL(n_features=2, n_states=3, motor_inverse=lambda x: action).observe(x0(), lambda c: -1)


def test_integer_actions_are_kept():
    learner = EBCIL(n_features=2, n_states=3)
    learner.observe(x0(), "A", action=torch.tensor([3, 1]))
    assert torch.equal(learner.regenerate(0).trajectory, torch.tensor([3, 1]))


def test_file_with_a_complex_motor_program_is_refused(taught):
    def to_complex(p):
        c = p["memory"]["concepts"][0]
        c["motor_program"] = torch.full((2,), complex(float("inf"), float("nan")))
    with pytest.raises(MemoryFileError, match="motor program of concept 0 is complex"):
        RBCIL.load(tampered(taught, to_complex))


# ------------------------------------------------------------------ 6: tampered files that load but misbehave
def test_file_with_sequences_too_large_to_learn_is_refused(taught):
    def scale(p):
        q = next(q for q in p["memory"]["prototypes"] if q["kind"] == "perceptual")
        q["sequences"] = [s * 1e200 for s in q["sequences"]]
    with pytest.raises(MemoryFileError, match="too large to be learnt in float64"):
        RBCIL.load(tampered(taught, scale))


def test_file_whose_config_is_strict_but_its_hmms_are_not_is_refused(taught):
    with pytest.raises(MemoryFileError, match="strict=False, the learner's config True"):
        RBCIL.load(tampered(taught, lambda p: p["config"].__setitem__("strict", True)))


def test_file_whose_history_is_cut_short_is_refused(taught):
    with pytest.raises(MemoryFileError, match="history holds 3 steps"):
        RBCIL.load(tampered(taught, lambda p: p.__setitem__("history", p["history"][:3])))


def test_untampered_file_still_loads(taught):
    assert RBCIL.load(tampered(taught, lambda p: None)).memory.snapshot() == taught.memory.snapshot()


# ------------------------------------------------------------------ 7: regenerate of a stale or foreign Recognition
def test_regenerate_of_a_recognition_whose_model_is_gone(taught):
    learner = copy.deepcopy(taught)
    rec = learner.recognize(x0(), using="perceptual")
    assert rec.model.kind == "perceptual"
    learner.memory.ltm.remove(rec.model.id)  # as a later merge or split would
    with pytest.raises(ValueError, match="no longer in memory"):
        learner.regenerate(rec)


def test_regenerate_of_a_recognition_naming_another_concepts_model(taught):
    p = next(p for p in taught.memory.ltm if p.kind == "perceptual")
    other = next(y for y in taught.memory.concepts if y != p.concept)
    with pytest.raises(ValueError, match=f"perceptual prototype of concept {p.concept}, not the recognition's"):
        taught.regenerate(Recognition(other, p.ref, 0.0, {}, {}))
    c = next(c for c in taught.memory.ltm if c.kind == "conceptual")
    with pytest.raises(ValueError, match="is a conceptual prototype"):
        taught.regenerate(Recognition(c.concept, ModelRef("perceptual", c.id), 0.0, {}, {}))
    with pytest.raises(ValueError, match="no longer in memory"):
        taught.regenerate(Recognition(p.concept, ModelRef("perceptual", 10**6), 0.0, {}, {}))


# ------------------------------------------------------------------ 8b: no model can explain the sequence
def test_recognize_scores_refuses_a_row_of_minus_inf():
    ll = torch.tensor([[-1.0, -2.0], [float("-inf"), float("-inf")]], dtype=torch.float64)
    with pytest.raises(ValueError, match="sequence 1: no model can explain it"):
        recognize_scores(ll, [ModelRef("perceptual", 0), ModelRef("perceptual", 1)], ["A", "B"])
    ok = recognize_scores(ll[:1].clone().index_fill_(1, torch.tensor([0]), float("-inf")),
                          [ModelRef("perceptual", 0), ModelRef("perceptual", 1)], ["A", "B"])
    assert ok[0].concept == "B"


def test_baseline_refuses_values_too_large_like_the_learners(taught):
    seqs = [x for x, _ in stream(n=2)]
    labels = [c for _, c in stream(n=2)]
    base = BatchPerceptual(taught.config).fit(seqs, labels, labels)
    with pytest.raises(ValueError, match="too large to be learnt"):
        taught.recognize(seqs[0] * 1e200)
    with pytest.raises(ValueError, match="sequence 0 has values up to .* too large to be learnt"):
        base.recognize(seqs[0] * 1e200)


# ------------------------------------------------------------------ 13: batch errors name the item
def test_recognize_batch_names_the_bad_item(taught):
    ok = x0()
    bad = ok.clone()
    bad[3, 1] = float("nan")
    with pytest.raises(ValueError, match="sequence 2 contains NaN"):
        taught.recognize_batch([ok, ok, bad])
    with pytest.raises(ValueError, match="sequence 1 has 1 frame"):
        taught.recognize_batch([ok, ok[:1]])
    r = MultimodalRecognizer({"a": taught}, concept_labels={"a": {y: y for y in taught.memory.concepts}})
    with pytest.raises(ValueError, match="modality 'a': sequence 2 contains NaN"):
        r.recognize_batch([{"a": ok}, {"a": ok}, {"a": bad}])


# ------------------------------------------------------------------ 14: MultimodalRecognizer arguments
def test_fusion_recognize_needs_a_dict(taught):
    r = MultimodalRecognizer({"a": taught}, concept_labels={"a": {y: y for y in taught.memory.concepts}})
    with pytest.raises(TypeError, match="dict modality name"):
        r.recognize(x0())
    with pytest.raises(TypeError, match="item 0 is a Tensor"):
        r.recognize_batch([x0()])
    with pytest.raises(TypeError, match="use recognize"):
        r.recognize_batch({"a": x0()})


def test_fusion_refuses_a_slot_that_is_no_learner(taught):
    with pytest.raises(TypeError, match="modality 'b': expected a learner"):
        MultimodalRecognizer({"a": taught, "b": object()}, concept_labels={"a": {}, "b": {}})
    with pytest.raises(TypeError, match="modality 'a': concept_labels must be a dict"):
        MultimodalRecognizer({"a": taught}, concept_labels={"a": ["up", "down"]})


def test_fusion_reads_ebcil_labels_live():
    learner = EBCIL(2, n_states=3, n_iter=3)
    data = stream(n=2)
    for x, c in data[:2]:
        learner.observe(x, c)
    r = MultimodalRecognizer({"a": learner})
    learner.observe(data[0][0] * -1, "new")  # a concept founded after the recogniser was built
    assert set(r.recognize({"a": data[0][0]}).scores) == {"up", "down", "new"}


# ------------------------------------------------------------------ 15: fuse_scores inputs
@pytest.mark.parametrize("bad,error,match", [
    ({"a": {"A": float("nan")}}, ValueError, "score nan"),
    ({"a": {"A": float("inf")}, "b": {"A": float("-inf")}}, ValueError, "score inf"),
    ({"a": {"A": "1"}}, TypeError, "not a real number"),
    ({"a": {"A": True}}, TypeError, "not a real number"),
    ([{"A": 1.0}], TypeError, "per_modality must be a dict"),
    ({"a": [1.0]}, TypeError, "modality 'a': the terms must be a dict"),
])
def test_fuse_scores_rejects_bad_scores(bad, error, match):
    with pytest.raises(error, match=match):
        fuse_scores(bad)


def test_fuse_scores_keeps_minus_inf():
    fused = fuse_scores({"a": {"A": float("-inf"), "B": np.float64(-1.0)}, "b": {"A": -2.0, "B": -3}})
    assert fused == {"A": -math.inf, "B": -4.0}


# ------------------------------------------------------------------ 18: small ones
@pytest.mark.parametrize("n", [0, -1, True, 2.5, "3"])
def test_interactive_teacher_needs_a_positive_number_of_attempts(n):
    with pytest.raises(ValueError, match="max_attempts must be an int >= 1"):
        InteractiveTeacher(max_attempts=n, input=lambda p: "y")


def test_float32_learner_names_values_beyond_its_range():
    learner = RBCIL(n_features=2, n_states=3, dtype="float32")
    with pytest.raises(ValueError, match="beyond the range of float32"):
        learner.observe(x0() * 1e39, SimulatedTeacher().judging("A"))
    with pytest.raises(ValueError, match="sequence 0 has values up to .* beyond the range of float32"):
        BatchPerceptual(2, n_states=3, dtype="float32").fit([x0() * 1e39], ["A"], ["a"])
