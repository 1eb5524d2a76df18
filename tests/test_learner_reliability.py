"""A learner trusts no file and no input: the whole memory is checked on load, numbers it cannot learn are
rejected, and a step that fails leaves no trace (issue 11, items 3-5)."""
import copy
import math

import pytest
import torch

from cimodel.learners import EBCIL, RBCIL, MemoryFileError, ScriptedTeacher, SimulatedTeacher
from cimodel.hmm.serialization import atomic_save

N_STATES = 4


def _stream(seed=0, n=5, T=24):
    g = torch.Generator().manual_seed(seed)
    t = torch.linspace(0, 1, T, dtype=torch.float64)[:, None]
    shapes = {"up": torch.tensor([[1.0, 1.0]], dtype=torch.float64),
              "down": torch.tensor([[1.0, -1.0]], dtype=torch.float64)}
    items = [c for _ in range(n) for c in shapes]
    return [(torch.cat([t, t], 1) * shapes[c] * 3 + 0.1 * torch.randn(T, 2, generator=g, dtype=torch.float64), c)
            for c in items]


@pytest.fixture(scope="module")
def taught():
    learner = RBCIL(2, n_states=N_STATES, n_iter=5, seed=0)
    teacher = SimulatedTeacher()
    for x, c in _stream():
        learner.observe(x, teacher.judging(c))
    assert learner.memory.n_perceptual >= 1 and learner.memory.wm_size >= 1
    return learner, teacher


def _state(learner):
    """Everything a step may change, deep-copied for comparison."""
    mem = learner.memory
    models = {("e", e.id): e.model for e in mem.wm} | {("p", p.id): p.model for p in mem.ltm}
    return {
        "snapshot": mem.snapshot(),
        "version": mem.version,
        "params": {k: [t.detach().clone() for t in m.parameters()] for k, m in models.items()},
        "stats": {k: {n: v.clone() for n, v in m.statistics_.to_dict().items()} for k, m in models.items()},
        "sequences": {p.id: [s.clone() for s in p.sequences] for p in mem.ltm},
        "history": [r.to_dict() for r in learner.history],
        "seed_counter": learner._seed_counter,
        "bank_cache": learner._bank_cache,
    }


def _assert_same(a, b):
    assert a["snapshot"] == b["snapshot"] and a["version"] == b["version"]
    assert a["history"] == b["history"] and a["seed_counter"] == b["seed_counter"]
    assert a["bank_cache"] is b["bank_cache"]
    assert a["params"].keys() == b["params"].keys()
    for k in a["params"]:
        assert all(torch.equal(x, y) for x, y in zip(a["params"][k], b["params"][k])), k
        assert all(torch.equal(a["stats"][k][n], b["stats"][k][n]) for n in a["stats"][k]), k
    for pid in a["sequences"]:
        assert len(a["sequences"][pid]) == len(b["sequences"][pid])


# --------------------------------------------------------------------------- item 3: the whole memory on load
def _tamper_n_features(p):
    p["config"]["n_features"] = 3


def _tamper_n_states(p):
    p["config"]["n_states"] = N_STATES + 2


def _tamper_exemplar_width(p):
    e = p["memory"]["exemplars"][0]
    e["sequence"] = torch.zeros(e["sequence"].shape[0], 3, dtype=torch.float64)


def _tamper_nan_sequence(p):
    proto = next(q for q in p["memory"]["prototypes"] if q["kind"] == "perceptual")
    proto["sequences"][0] = proto["sequences"][0].clone()
    proto["sequences"][0][1, 0] = float("nan")


def _tamper_nan_ll_min(p):
    next(q for q in p["memory"]["prototypes"] if q["kind"] == "perceptual")["ll_min"] = float("nan")


def _tamper_nan_n_sequences(p):
    p["memory"]["prototypes"][0]["model"]["n_sequences"] = float("nan")


def _tamper_duplicate_ids(p):
    protos = p["memory"]["prototypes"]
    protos[1]["id"] = protos[0]["id"]


def _tamper_exemplar_id_of_a_prototype(p):
    p["memory"]["exemplars"][0]["id"] = p["memory"]["prototypes"][0]["id"]


def _tamper_nan_means(p):
    m = p["memory"]["exemplars"][0]["model"]
    m["means"] = m["means"].clone()
    m["means"][0, 0] = float("nan")


def _tamper_id_beyond_counter(p):
    p["memory"]["next_model_id"] = 1


TAMPERING = {f.__name__[len("_tamper_"):]: f for f in (
    _tamper_n_features, _tamper_n_states, _tamper_exemplar_width, _tamper_nan_sequence, _tamper_nan_ll_min,
    _tamper_nan_n_sequences, _tamper_duplicate_ids, _tamper_exemplar_id_of_a_prototype, _tamper_nan_means,
    _tamper_id_beyond_counter)}


@pytest.mark.parametrize("name", list(TAMPERING))
def test_tampered_memory_file_is_rejected_whole(taught, tmp_path, name):
    learner, _ = taught
    good = tmp_path / "good.pt"
    learner.save(good)
    assert RBCIL.load(good).memory.snapshot() == learner.memory.snapshot()
    payload = torch.load(good, weights_only=True)
    TAMPERING[name](payload)
    bad = tmp_path / f"{name}.pt"
    atomic_save(payload, bad)  # a crafted file with a valid checksum
    with pytest.raises(MemoryFileError):
        RBCIL.load(bad)


# --------------------------------------------------------------------------- item 4: huge values
def test_values_too_large_to_learn_are_rejected_before_any_change(taught):
    learner = copy.deepcopy(taught[0])
    teacher = SimulatedTeacher(taught[1].concept_labels)
    before = _state(learner)
    x = _stream(seed=5, n=1)[0][0]
    with pytest.raises(ValueError, match="too large"):
        learner.observe(x * 1e200, teacher.judging("up"))
    _assert_same(before, _state(learner))
    with pytest.raises(ValueError, match="too large"):
        EBCIL(2, n_states=N_STATES).observe(x * 1e200, "up")


@pytest.mark.parametrize("scale", [1e100, 1e140, 1e154])
@pytest.mark.parametrize("covariance_type", ["diag", "full"])
def test_large_values_are_learnt_without_nan_or_rejected_without_change(scale, covariance_type):
    learner = RBCIL(2, n_states=N_STATES, n_iter=5, covariance_type=covariance_type)
    teacher = SimulatedTeacher()
    for x, c in _stream(n=3):
        try:
            learner.observe(x * scale, teacher.judging(c))
        except ValueError:
            pass  # rejected: the state is checked below
        mem = learner.memory
        models = [e.model for e in mem.wm] + [p.model for p in mem.ltm]
        assert all(torch.isfinite(t).all() for m in models for t in m.parameters())
        assert all(p.ll_min is None or math.isfinite(p.ll_min) for p in mem.ltm)
        assert [r.step for r in learner.history] == list(range(len(learner.history)))


# --------------------------------------------------------------------------- item 5: a failing step leaves no trace
class _FailingHook(ScriptedTeacher):
    def __init__(self, exc):
        super().__init__({})
        self.exc = exc

    def on_new_concept(self, concept_id):
        raise self.exc


@pytest.mark.parametrize("exc", [RuntimeError("hook failed"), KeyboardInterrupt()])
def test_failing_new_concept_hook_leaves_no_trace(taught, exc):
    learner = copy.deepcopy(taught[0])
    twin = copy.deepcopy(taught[0])
    before = _state(learner)
    x = _stream(seed=7, n=1)[0][0]
    with pytest.raises(type(exc)):
        learner.observe(x, _FailingHook(exc))  # punished everywhere: founds a concept, then the hook raises
    _assert_same(before, _state(learner))
    # it continues exactly as a learner that never saw the failed step
    y = _stream(seed=8, n=1)[0][0]
    ta, tb = SimulatedTeacher(taught[1].concept_labels), SimulatedTeacher(taught[1].concept_labels)
    assert learner.observe(y, ta.judging("up")).to_dict() == twin.observe(y, tb.judging("up")).to_dict()
    assert learner.memory.snapshot() == twin.memory.snapshot()


def test_failure_after_an_absorb_restores_the_prototype(taught, monkeypatch):
    learner = copy.deepcopy(taught[0])
    teacher = SimulatedTeacher(taught[1].concept_labels)
    proto = learner.memory.ltm.perceptual()[0]
    label = teacher.concept_labels[proto.concept]
    # a member the defaults absorb (its ll_min is a quantile and absorption competitive: not every member is)
    absorbed = [s for s in proto.sequences
                if copy.deepcopy(learner).observe(s.clone(), teacher.judging(label)).branch == "absorbed"]
    assert absorbed, "no stored sequence of the prototype is absorbed again"
    x = absorbed[0].clone()
    before = _state(learner)
    real = type(learner)._record

    def failing_record(self, *a, **k):
        assert a[-1].branch == "absorbed"  # the memory did change before the failure
        raise OSError("disk full while recording")

    monkeypatch.setattr(type(learner), "_record", failing_record)
    with pytest.raises(OSError, match="disk full"):
        learner.observe(x, teacher.judging(label))
    monkeypatch.setattr(type(learner), "_record", real)
    _assert_same(before, _state(learner))
