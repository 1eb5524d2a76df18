"""Saves are atomic (issue: a save that fails half-way must not destroy the previous good file), and HMM and
learner files share one error type on load."""
import io
import sys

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


# ------------------------------------------------------------------ checksums: a file changed after it was written
def _flip_inside(path, data: bytes) -> None:
    """Flip one bit inside the stored bytes of a tensor whose contents are ``data``."""
    raw = bytearray(path.read_bytes())
    at = raw.find(data)
    assert at >= 0, "the tensor's bytes are not in the file"
    raw[at + len(data) // 2] ^= 0x01
    path.write_bytes(bytes(raw))


@pytest.mark.parametrize("kind", ["hmm", "learner"])
def test_file_with_a_flipped_bit_in_a_tensor_is_refused(tmp_path, kind):
    """A bit flipped inside an HMM's means or a learner's stored sequence still unpickles: the checksum refuses it."""
    if kind == "hmm":
        saved = GaussianHMM(3, 2, seed=0).fit([torch.randn(30, 2, dtype=torch.float64)])
        load, error, data = GaussianHMM.load, CheckpointError, torch.as_tensor(saved.means_)
    else:
        saved = _learner()
        load, error, data = RBCIL.load, MemoryFileError, saved.memory.wm[0].sequence
    path = tmp_path / f"{kind}.pt"
    saved.save(path)
    load(path)
    _flip_inside(path, data.contiguous().numpy().tobytes())
    with pytest.raises(error, match="is corrupt: its contents do not match the checksum"):
        load(path)


def test_files_without_a_checksum_still_load_and_saving_leaves_the_payload_alone(tmp_path):
    learner = _learner()
    path = tmp_path / "memory.pt"
    learner.save(path)
    payload = torch.load(path, weights_only=True)
    assert payload["digest"] == ser.payload_digest(payload)
    del payload["digest"]  # a file written before checksums existed
    torch.save(payload, path)
    assert RBCIL.load(path).memory.snapshot() == learner.memory.snapshot()
    mine = {"format": "x", "version": 1, "t": torch.arange(3)}
    atomic_save(mine, tmp_path / "x.pt")
    assert set(mine) == {"format", "version", "t"}
    assert load_checked(tmp_path / "x.pt", format="x", version=1).keys() == mine.keys()
    bad = dict(torch.load(tmp_path / "x.pt", weights_only=True), t=torch.arange(1, 4))  # another value, old digest
    torch.save(bad, tmp_path / "y.pt")
    with pytest.raises(CheckpointError, match="is corrupt"):
        load_checked(tmp_path / "y.pt", format="x", version=1)


def test_payload_digest_tells_apart_what_pickles_apart():
    base = {"format": "x", "t": torch.zeros(2, dtype=torch.float64), "n": 1, "s": "a", "l": [1, 2]}
    variants = [dict(base, t=torch.zeros(2, dtype=torch.float32)), dict(base, t=torch.zeros(1, 2, dtype=torch.float64)),
                dict(base, n=1.0), dict(base, n=True), dict(base, s="b"), dict(base, l=(1, 2)), dict(base, l=[12]),
                dict(base, t=torch.tensor([0.0, -0.0], dtype=torch.float64))]
    digests = {ser.payload_digest(v) for v in variants} | {ser.payload_digest(base)}
    assert len(digests) == len(variants) + 1
    assert ser.payload_digest(dict(base, digest="ignored")) == ser.payload_digest(base)


def test_a_payload_nested_too_deeply_to_check_is_refused():
    deep: list = []
    cur = deep
    for _ in range(3000):
        cur.append([])
        cur = cur[0]
    buf = io.BytesIO()
    old = sys.getrecursionlimit()
    sys.setrecursionlimit(50_000)  # torch.save recurses; the loader does not, and its check must not crash either
    try:
        torch.save({"format": "x", "version": 1, "deep": deep, "digest": "0" * 64}, buf)
    finally:
        sys.setrecursionlimit(old)
    buf.seek(0)
    with pytest.raises(CheckpointError, match="nested too deeply"):
        load_checked(buf, format="x", version=1)
