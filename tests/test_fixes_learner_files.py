"""QA probe fixes for learner files and learners: bounded configs (F1), models checked against the config
(F2, F3), checked history (F4), labels a file can hold (F5), no nested steps (F16), fusion over modality sets
(F17), strict regenerate arguments (F18)."""
from __future__ import annotations

import enum

import numpy as np
import pytest
import torch

from cimodel.config import MAX_DISTANCE_LENGTH, MAX_DISTANCE_SAMPLES, LearnerConfig
from cimodel.fusion import MultimodalRecognizer
from cimodel.hmm import GaussianHMM
from cimodel.hmm.records import MAX_STATES
from cimodel.hmm.serialization import CheckpointError, atomic_save
from cimodel.learners import EBCIL, RBCIL, MemoryFileError, SimulatedTeacher
from helpers import stream


@pytest.fixture(scope="module")
def taught() -> RBCIL:
    learner, teacher = RBCIL(2, n_states=4, n_iter=5), SimulatedTeacher()
    for x, c in stream(n=6):  # 6 per concept: a perceptual prototype forms with the defaults (4 was luck)
        learner.observe(x, teacher.judging(c))
    assert learner.memory.n_perceptual > 0
    return learner


def tampered(learner, tmp_path, change) -> str:
    path = tmp_path / "l.pt"
    learner.save(str(path))
    payload = torch.load(path, weights_only=True)
    change(payload)
    atomic_save(payload, path)  # a crafted file with a valid checksum
    return str(path)


# ------------------------------------------------------------------ F1: bounded settings
@pytest.mark.parametrize("key,value", [("n_states", MAX_STATES + 1), ("n_states", 10**9), ("n_features", 10**9),
                                       ("n_iter", 10**12), ("n_distance_samples", MAX_DISTANCE_SAMPLES + 1),
                                       ("distance_length", MAX_DISTANCE_LENGTH + 1)])
def test_config_rejects_absurd_sizes(key, value):
    with pytest.raises(ValueError, match=f"{key}.*above the maximum"):
        LearnerConfig(**({"n_features": 2} | {key: value}))


@pytest.mark.parametrize("key,value", [("n_states", 50_000), ("n_states", 10**9), ("n_distance_samples", 10**9),
                                       ("distance_length", 10**9)])
def test_tampered_config_is_refused_at_load(tmp_path, key, value):
    path = tampered(RBCIL(2), tmp_path, lambda p: p["config"].__setitem__(key, value))
    with pytest.raises(MemoryFileError, match="above the maximum"):
        RBCIL.load(path)


# ------------------------------------------------------------------ F2, F3: models against the config and floor
def test_float32_model_in_a_float64_learner_is_refused(tmp_path, taught):
    def to_float32(p):
        m = p["memory"]["exemplars"][0]["model"]
        m["dtype"] = "float32"
        for k in ("startprob", "transmat", "means", "covars"):
            m[k] = m[k].float()
    with pytest.raises(MemoryFileError, match="dtype"):
        RBCIL.load(tampered(taught, tmp_path, to_float32))


@pytest.mark.parametrize("where", ["exemplar", "prototype"])
def test_float32_sequence_in_a_float64_learner_is_refused(tmp_path, taught, where):
    def to_float32(p):
        if where == "exemplar":
            e = p["memory"]["exemplars"][0]
            e["sequence"] = e["sequence"].float()
        else:
            q = p["memory"]["prototypes"][0]
            q["sequences"][0] = q["sequences"][0].float()
    with pytest.raises(MemoryFileError, match="is torch.float32, the learner torch.float64"):
        RBCIL.load(tampered(taught, tmp_path, to_float32))


def test_prototype_with_another_covariance_floor_is_refused(tmp_path, taught):
    def floor(p):
        next(q for q in p["memory"]["prototypes"] if q["kind"] == "perceptual")["model"]["config"]["min_covar"] = 1e3
    with pytest.raises(MemoryFileError, match="min_covar"):
        RBCIL.load(tampered(taught, tmp_path, floor))


@pytest.mark.parametrize("cov", ["diag", "full"])
def test_hmm_file_with_covariances_under_the_floor_is_refused(tmp_path, cov):
    g = torch.Generator().manual_seed(0)
    m = GaussianHMM(4, 2, cov, min_covar=1e-2).fit([torch.randn(30, 2, generator=g, dtype=torch.float64)])
    path = tmp_path / "m.pt"
    m.save(path)
    GaussianHMM.load(path)  # the floor holds on a fitted model
    d = torch.load(path, weights_only=True)
    d["covars"] = (torch.full((4, 2), 1e-300, dtype=torch.float64) if cov == "diag"
                   else torch.eye(2, dtype=torch.float64).repeat(4, 1, 1) * 1e-4)
    d.pop("stats")
    d["n_sequences"] = 0.0
    atomic_save(d, path)
    with pytest.raises(CheckpointError, match="covariance floor"):
        GaussianHMM.load(path)


def test_unfitted_model_with_a_floor_above_one_round_trips(tmp_path):
    path = tmp_path / "m.pt"
    GaussianHMM(3, 2, min_covar=4.0).save(path)  # its initial variances sit on the floor, not at 1
    assert float(GaussianHMM.load(path).variances().detach().min()) == pytest.approx(4.0)


# ------------------------------------------------------------------ F4: history and seed counter
HISTORY = {
    "n_tries negative": lambda p: p["history"][0].__setitem__("n_tries", -5),
    "unknown branch": lambda p: p["history"][0].__setitem__("branch", "evil"),
    "unknown concept": lambda p: p["history"][0].__setitem__("concept", 12345),
    "tried unknown concept": lambda p: p["history"][1].update(tried=[999], n_tries=1),
    "step out of order": lambda p: p["history"][1].__setitem__("step", 7),
    "reward 3": lambda p: p["history"][0].__setitem__("first_reward", 3),
    "seed counter str": lambda p: p.__setitem__("seed_counter", "5"),
    "seed counter float": lambda p: p.__setitem__("seed_counter", 5.7),
    "seed counter bool": lambda p: p.__setitem__("seed_counter", True),
}


@pytest.mark.parametrize("case", list(HISTORY))
def test_tampered_history_or_seed_counter_is_refused(tmp_path, taught, case):
    with pytest.raises(MemoryFileError):
        RBCIL.load(tampered(taught, tmp_path, HISTORY[case]))


def test_untampered_history_round_trips(tmp_path, taught):
    back = RBCIL.load(tampered(taught, tmp_path, lambda p: None))
    assert [r.to_dict() for r in back.history] == [r.to_dict() for r in taught.history]


# ------------------------------------------------------------------ F5: labels a learner file can hold
class Mood(enum.IntEnum):
    HAPPY = 1
    SAD = 2


class Tag(str):
    pass


@pytest.mark.parametrize("labels,plain", [
    ((np.array(["happy", "sad"])[0], np.array(["happy", "sad"])[1]), ("happy", "sad")),
    ((Mood.HAPPY, Mood.SAD), (1, 2)),
    ((Tag("a"), Tag("b")), ("a", "b")),
    ((np.int64(4), np.int64(5)), (4, 5)),
], ids=["numpy str", "IntEnum", "str subclass", "numpy int"])
def test_labels_are_stored_as_plain_str_or_int(tmp_path, labels, plain):
    learner = EBCIL(2, n_states=3, n_iter=3)
    for x, c in stream(n=2):
        learner.observe(x, labels[0] if c == "up" else labels[1])
    assert sorted(map(type, learner.memory.concept_labels.values()), key=str) == [type(plain[0])] * 2
    learner.save(str(tmp_path / "e.pt"))
    assert sorted(EBCIL.load(str(tmp_path / "e.pt")).memory.concept_labels.values()) == sorted(plain)


# ------------------------------------------------------------------ F16: steps do not nest
def test_teacher_calling_observe_on_its_learner_is_refused_without_trace(taught):
    learner = RBCIL(taught.config)
    teacher = SimulatedTeacher()
    for x, c in stream(n=2):
        learner.observe(x, teacher.judging(c))
    before = (learner.memory.snapshot(), [r.to_dict() for r in learner.history], learner._seed_counter)
    inner = stream(n=1, seed=5)[0][0]

    def nesting_teacher(y):
        learner.observe(inner, lambda z: -1)
        return 1
    with pytest.raises(RuntimeError, match="cannot nest"):
        learner.observe(stream(n=1, seed=6)[0][0], nesting_teacher)
    assert (learner.memory.snapshot(), [r.to_dict() for r in learner.history], learner._seed_counter) == before
    learner.observe(inner, teacher.judging("up"))  # and the learner still learns
    assert [r.step for r in learner.history] == list(range(len(learner.history)))


# ------------------------------------------------------------------ F17: fusion compares modality sets
def test_fusion_items_may_list_their_modalities_in_any_order():
    a, b = EBCIL(2, n_states=3, n_iter=3), EBCIL(2, n_states=3, n_iter=3)
    for x, c in stream(n=2):
        a.observe(x, c)
        b.observe(x, c)
    x = stream(n=1, seed=9)[0][0]
    r = MultimodalRecognizer({"a": a, "b": b})
    one, other = r.recognize_batch([{"a": x, "b": x}, {"b": x, "a": x}])
    assert one.concept == other.concept and one.scores == other.scores
    with pytest.raises(ValueError, match="perceives modalities"):
        r.recognize_batch([{"a": x, "b": x}, {"a": x}])


# ------------------------------------------------------------------ F18: regenerate arguments
@pytest.mark.parametrize("target", [True, False, 1.0, "1"])
def test_regenerate_refuses_targets_that_are_not_concept_ids(taught, target):
    with pytest.raises(TypeError):
        taught.regenerate(target)


@pytest.mark.parametrize("length", [2.5, "10", True, 0])
def test_regenerate_refuses_lengths_that_are_not_ints(taught, length):
    y = next(p.concept for p in taught.memory.ltm if p.kind == "perceptual")
    with pytest.raises(ValueError, match="length"):
        taught.regenerate(y, length=length)


def test_regenerate_accepts_numpy_ints(taught):
    y = next(p.concept for p in taught.memory.ltm if p.kind == "perceptual")
    assert taught.regenerate(np.int64(y), length=np.int64(12)).trajectory.shape[0] == 12
