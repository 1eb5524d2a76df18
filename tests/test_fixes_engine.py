"""QA probe fixes in the HMM engine: one-line load errors without torch's unsafe advice (F6), posteriors of
far-off frames (F10), a strict constructor (F11), complex (F12) and None (F13) input, file modes kept by
atomic saves (F15)."""
from __future__ import annotations

import io
import math
import os

import numpy as np
import pytest
import torch

from cimodel.hmm import GaussianHMM
from cimodel.hmm.serialization import CheckpointError, atomic_save, load_checked
from cimodel.learners import RBCIL, MemoryFileError


def data(n: int = 3, T: int = 30, seed: int = 0) -> list[torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    return [torch.randn(T, 2, generator=g, dtype=torch.float64).cumsum(0) * 0.3 for _ in range(n)]


@pytest.fixture(scope="module", params=["diag", "full"])
def fitted(request) -> GaussianHMM:
    return GaussianHMM(4, 2, covariance_type=request.param).fit(data())


# ------------------------------------------------------------------ F6: load errors are one safe line
def _numpy_pickle() -> bytes:
    buf = io.BytesIO()
    torch.save({"format": "cimodel.learner", "label": np.str_("happy")}, buf)
    return buf.getvalue()


@pytest.mark.parametrize("content", [b"garbage", b"", b"PK\x03\x04" + b"junk" * 20, _numpy_pickle()],
                         ids=["garbage", "empty", "broken zip", "numpy object"])
def test_unreadable_file_gives_one_line_without_unsafe_advice(tmp_path, content):
    path = tmp_path / "f.pt"
    path.write_bytes(content)
    for load in (lambda: GaussianHMM.load(path), lambda: RBCIL.load(str(path)),
                 lambda: load_checked(path, format="x", version=1)):
        with pytest.raises(CheckpointError) as info:
            load()
        message = str(info.value)
        assert "\n" not in message and "weights_only" not in message and "trust" not in message, message
        assert str(path) in message and "Error" in message  # names the file and the failure class


def test_numpy_object_error_says_what_the_file_holds(tmp_path):
    path = tmp_path / "f.pt"
    path.write_bytes(_numpy_pickle())
    with pytest.raises(MemoryFileError, match="objects other than tensors and primitives"):
        RBCIL.load(str(path))


# ------------------------------------------------------------------ F10: posteriors of far-off frames
@pytest.mark.parametrize("value", [1e160, 1e300])
def test_posteriors_that_cannot_be_resolved_raise_instead_of_nan(fitted, value):
    x = torch.full((5, 2), value, dtype=torch.float64)
    with pytest.raises(ValueError, match="posteriors .* cannot be resolved"):
        fitted.predict_proba(x)
    assert not math.isnan(fitted.score(x))
    with pytest.raises(ValueError, match="no state path can explain"):  # no path to return either (as "map")
        fitted.predict(x)


def test_posteriors_of_hopeless_but_finite_sequences_are_normalised_or_refused(fitted):
    """At 1e50 the log-likelihood is finite (about -1e101): the scaled recursions may resolve the posteriors
    (each row sums to 1) or, where rounding destroys the normalisation, refuse clearly; never NaN."""
    x = torch.full((5, 2), 1e50, dtype=torch.float64)
    try:
        p = fitted.predict_proba(x)
    except ValueError as exc:
        assert "cannot be resolved" in str(exc)
    else:
        assert torch.isfinite(p).all() and torch.allclose(p.sum(-1), torch.ones(5, dtype=p.dtype))


def test_posteriors_of_ordinary_and_far_frames_sum_to_one(fitted):
    for x in (data(n=1, T=12, seed=3)[0], torch.full((5, 2), 1e3, dtype=torch.float64)):
        p = fitted.predict_proba(x)
        assert torch.isfinite(p).all() and torch.allclose(p.sum(-1), torch.ones(p.shape[0], dtype=p.dtype))


# ------------------------------------------------------------------ F11: a strict constructor
@pytest.mark.parametrize("kw", [dict(min_covar=float("nan")), dict(min_covar=float("inf")), dict(n_states=2.5),
                                dict(n_states=True), dict(n_features=2.0), dict(dtype=torch.float16),
                                dict(dtype=torch.int64), dict(n_iter=-1), dict(n_iter=1.5), dict(tol=float("nan")),
                                dict(max_jump=1.5), dict(seed=0.5), dict(min_covar=True)])
def test_constructor_rejects_bad_settings(kw):
    with pytest.raises(ValueError):
        GaussianHMM(**(dict(n_states=4, n_features=2) | kw))


def test_constructor_accepts_numpy_ints_and_both_float_dtypes():
    m = GaussianHMM(np.int64(3), np.int32(2), seed=np.int64(7), n_iter=0, dtype=torch.float32)
    assert (m.n_states, m.n_features, m.seed, m.dtype) == (3, 2, 7, torch.float32)


# ------------------------------------------------------------------ F12, F13: complex and None input
def test_complex_input_is_rejected_by_fit_and_observe():
    m = GaussianHMM(3, 2)
    with pytest.raises(ValueError, match="complex"):
        m.fit([torch.zeros(10, 2, dtype=torch.complex64)])
    learner = RBCIL(2, n_states=3)
    with pytest.raises(ValueError, match="complex"):
        learner.observe(torch.ones(10, 2, dtype=torch.complex128), lambda y: 1)
    assert learner.memory.n_concepts == 0 and not learner.history


@pytest.mark.parametrize("method", ["score", "predict", "decode", "predict_proba"])
def test_none_input_names_the_argument(fitted, method):
    with pytest.raises(TypeError, match="x is a NoneType"):
        getattr(fitted, method)(None)
    with pytest.raises(ValueError, match="complex"):
        getattr(fitted, method)(np.zeros((5, 2), dtype=np.complex128))


# ------------------------------------------------------------------ F15: file modes
def test_atomic_save_gives_new_files_the_umask_mode(tmp_path):
    old = os.umask(0o027)
    try:
        atomic_save({"a": 1}, tmp_path / "new.pt")
    finally:
        os.umask(old)
    assert (tmp_path / "new.pt").stat().st_mode & 0o777 == 0o640


def test_atomic_save_keeps_a_replaced_files_mode(tmp_path):
    path = tmp_path / "kept.pt"
    atomic_save({"a": 1}, path)
    os.chmod(path, 0o604)
    atomic_save({"a": 2}, path)
    assert path.stat().st_mode & 0o777 == 0o604 and torch.load(path, weights_only=True)["a"] == 2
    assert sorted(p.name for p in tmp_path.iterdir()) == ["kept.pt"]
