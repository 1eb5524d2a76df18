"""Saves are atomic (issue: a save that fails half-way must not destroy the previous good file), and HMM and
learner files share one error type on load."""
import pytest
import torch

from cimodel.hmm import CheckpointError, GaussianHMM
import cimodel.hmm.serialization as ser
from cimodel.hmm.serialization import atomic_save, load_checked
from cimodel.learners import RBCIL, MemoryFileError, SimulatedTeacher


class _Unpicklable:
    def __reduce__(self):
        raise RuntimeError("cannot pickle this on purpose")


def _learner():
    g = torch.Generator().manual_seed(0)
    learner = RBCIL(n_features=2, n_states=3, n_iter=3)
    teacher = SimulatedTeacher()
    for label in ("a", "b", "a"):
        learner.observe(torch.randn(12, 2, generator=g, dtype=torch.float64), teacher.judging(label))
    return learner


def test_failed_learner_save_keeps_previous_file(tmp_path):
    learner = _learner()
    path = tmp_path / "memory.pt"
    learner.save(path)
    before = path.read_bytes()
    learner.memory.concepts[0].label = _Unpicklable()
    with pytest.raises(RuntimeError, match="on purpose"):
        learner.save(path)
    assert path.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == ["memory.pt"]  # no temporary file left behind
    assert RBCIL.load(path).memory.snapshot() == _learner().memory.snapshot()


def test_failed_hmm_save_keeps_previous_file(tmp_path, monkeypatch):
    m = GaussianHMM(3, 2).fit([torch.randn(20, 2, dtype=torch.float64)])
    path = tmp_path / "hmm.pt"
    m.save(path)
    before = path.read_bytes()
    real = GaussianHMM.to_dict
    monkeypatch.setattr(GaussianHMM, "to_dict", lambda model: {**real(model), "extra": _Unpicklable()})
    with pytest.raises(RuntimeError, match="on purpose"):
        m.save(path)  # fails while writing: the old file must survive
    assert path.read_bytes() == before
    assert len(list(tmp_path.iterdir())) == 1
    assert GaussianHMM.load(path).score(torch.zeros(5, 2)) == pytest.approx(m.score(torch.zeros(5, 2)))


def test_one_error_type_for_hmm_and_learner_files(tmp_path):
    assert issubclass(MemoryFileError, CheckpointError) and issubclass(CheckpointError, ValueError)
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"\x00not a checkpoint")
    with pytest.raises(CheckpointError):
        GaussianHMM.load(bad)
    with pytest.raises(CheckpointError):
        RBCIL.load(bad)
    atomic_save({"format": "other", "version": 1}, bad)
    with pytest.raises(CheckpointError, match="not a learner memory file"):
        RBCIL.load(bad)
    atomic_save({"format": "x", "version": 2}, bad)
    with pytest.raises(CheckpointError, match="unsupported x version 2"):
        load_checked(bad, format="x", version=1)
    assert load_checked(bad, format="x", version=2)["version"] == 2
