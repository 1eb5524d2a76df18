"""Issue 11, engine items: tampered HMM records, data too large for the covariances, float32 scoring."""

from __future__ import annotations

import io
import math

import numpy as np
import pytest
import torch

from cimodel.hmm import CheckpointError, GaussianHMM, HMMBank, fit_models
from cimodel.hmm.serialization import atomic_save


def _fitted(cov: str = "diag", seed: int = 0) -> GaussianHMM:
    g = torch.Generator().manual_seed(seed)
    seqs = [torch.randn(25, 2, generator=g, dtype=torch.float64) + torch.linspace(0, 3, 25)[:, None] for _ in range(3)]
    return GaussianHMM(3, 2, covariance_type=cov).fit(seqs)


def _load_tampered(d: dict) -> GaussianHMM:
    buf = io.BytesIO()
    atomic_save(d, buf)  # a crafted file with a valid checksum
    buf.seek(0)
    return GaussianHMM.load(buf)


def _params(m: GaussianHMM) -> list[np.ndarray]:
    return [m.startprob_, m.transmat_, m.means_, m.covars_]


# ------------------------------------------------------------------ item 2: no allocation from a tampered config
@pytest.mark.parametrize("n_states", [50_000, 10**9])
def test_tampered_state_count_is_refused_before_any_model_is_built(monkeypatch, n_states):
    d = _fitted().to_dict()
    d["config"]["n_states"] = n_states

    def no_model(*args, **kwargs):
        raise AssertionError("a model was allocated from a tampered record")

    monkeypatch.setattr(GaussianHMM, "__init__", no_model)
    with pytest.raises(CheckpointError, match="n_states"):
        _load_tampered(d)


@pytest.mark.parametrize("key, value, match", [
    ("n_features", 7, "means has shape"),
    ("n_states", 4, "startprob has shape"),
    ("n_iter", -3, "n_iter"),
    ("min_covar", float("nan"), "min_covar"),
    ("covariance_type", "banana", "covariance_type"),
    ("max_jump", 2.5, "max_jump"),
    ("surprise", 1, "unknown config keys"),
])
def test_tampered_config_values_are_named(key, value, match):
    d = _fitted().to_dict()
    d["config"][key] = value
    with pytest.raises(CheckpointError, match=match):
        _load_tampered(d)


# ------------------------------------------------------------------ item 3: tampered contents
def _with(d: dict, path: tuple, value) -> dict:
    target = d
    for k in path[:-1]:
        target = target[k]
    target[path[-1]] = value
    return d


@pytest.mark.parametrize("cov", ["diag", "full"])
@pytest.mark.parametrize("path, value, match", [
    (("n_sequences",), float("nan"), "n_sequences"),
    (("n_sequences",), 7.0, "disagrees with the statistics"),
    (("monitor",), [1.0, float("nan")], "monitor"),
    (("stats", "obs"), torch.zeros(1, 5, 2, dtype=torch.float64), "stats.obs has shape"),
    (("stats", "trans"), torch.zeros(3, 3, dtype=torch.float64), "stats.trans has shape"),
    (("stats", "post"), torch.full((1, 3), float("nan"), dtype=torch.float64), "stats.post contains NaN"),
    (("stats", "start"), -torch.ones(1, 3, dtype=torch.float64), "negative expected counts"),
    (("means",), torch.full((3, 2), float("nan"), dtype=torch.float64), "means contains NaN"),
    (("covars",), "not a tensor", "covars is a str"),
])
def test_tampered_contents_raise_checkpoint_error(cov, path, value, match):
    d = _with(_fitted(cov).to_dict(), path, value)
    with pytest.raises(CheckpointError, match=match):
        _load_tampered(d)


def test_version_1_records_without_a_centre_still_load_and_absorb():
    m = _fitted()
    d = m.to_dict()
    stats = d["stats"]
    c = stats.pop("center")  # version 1 kept moments about the origin
    post = stats["post"][..., None]
    stats["obs2"] = stats["obs2"] + 2 * stats["obs"] * c[:, None, :] + post * c[:, None, :] ** 2
    stats["obs"] = stats["obs"] + post * c[:, None, :]
    d["version"] = 1
    old = _load_tampered(d)
    x = torch.randn(20, 2, dtype=torch.float64, generator=torch.Generator().manual_seed(5)) + 1.0
    np.testing.assert_allclose(old.absorb(x).means_, m.clone().absorb(x).means_, atol=1e-10)


# ------------------------------------------------------------------ item 4: data beyond the covariances' reach
@pytest.mark.parametrize("cov", ["diag", "full"])
def test_huge_values_are_rejected_before_any_change(cov):
    m = GaussianHMM(4, 2, covariance_type=cov)
    before = _params(m)
    with pytest.raises(ValueError, match="rescale the features"):
        m.fit([torch.randn(30, 2, dtype=torch.float64) * 1e155])
    for a, b in zip(before, _params(m)):
        np.testing.assert_array_equal(a, b)
    assert m.statistics_ is None
    # one bad group in a batched fit changes none of the models
    ok, bad = GaussianHMM(4, 2, covariance_type=cov), GaussianHMM(4, 2, covariance_type=cov)
    with pytest.raises(ValueError, match="model 1"):
        fit_models([ok, bad], [[torch.randn(30, 2, dtype=torch.float64)], [torch.randn(30, 2, dtype=torch.float64) * 1e200]])
    assert ok.statistics_ is None and bad.statistics_ is None
    # absorbing far-out data leaves a fitted model as it was
    fitted = _fitted(cov)
    before = _params(fitted)
    with pytest.raises(ValueError, match="rescale the features"):
        fitted.absorb(torch.randn(30, 2, dtype=torch.float64) * 1e160)
    for a, b in zip(before, _params(fitted)):
        np.testing.assert_array_equal(a, b)
    assert fitted.n_sequences_ == 3.0


@pytest.mark.parametrize("cov", ["diag", "full"])
def test_large_finite_values_learn_without_nan(cov):
    m = GaussianHMM(4, 2, covariance_type=cov).fit([torch.randn(30, 2, dtype=torch.float64) * 1e150])
    assert all(np.isfinite(p).all() for p in _params(m))
    assert math.isfinite(m.monitor_[-1])


@pytest.mark.parametrize("cov", ["diag", "full"])
def test_far_from_the_origin_learns_the_same_model_as_centred_data(cov):
    # moments about the data's centre: at an offset of 1e8 the variances must not cancel to the floor
    g = torch.Generator().manual_seed(2)
    seqs = [torch.randn(60, 2, generator=g, dtype=torch.float64) * torch.tensor([1.0, 0.3]) for _ in range(2)]
    near = GaussianHMM(2, 2, covariance_type=cov, min_covar=1e-6).fit(seqs)
    far = GaussianHMM(2, 2, covariance_type=cov, min_covar=1e-6).fit([s + 1e8 for s in seqs])
    np.testing.assert_allclose(far.means_ - 1e8, near.means_, atol=1e-6)
    np.testing.assert_allclose(far.covars_, near.covars_, rtol=1e-6, atol=1e-8)
    x = torch.randn(30, 2, generator=g, dtype=torch.float64)
    np.testing.assert_allclose(far.clone().absorb(x + 1e8).covars_, near.clone().absorb(x).covars_, rtol=1e-6, atol=1e-8)


@pytest.mark.parametrize("cov", ["diag", "full"])
def test_bank_scores_of_huge_values_are_minus_infinity_not_nan(cov):
    m = _fitted(cov)
    x = torch.randn(20, 2, dtype=torch.float64) * 1e200
    ll = HMMBank([m, m.clone()]).log_likelihood([x, torch.zeros(5, 2, dtype=torch.float64)])
    assert not bool(torch.isnan(ll).any())
    assert bool((ll[0] == -math.inf).all()) and bool(torch.isfinite(ll[1]).all())
    assert m.score(x) == -math.inf


# ------------------------------------------------------------------ item 6: float32 models compute in float64
@pytest.mark.parametrize("cov", ["diag", "full"])
def test_float32_score_of_a_long_sequence_does_not_drift(cov):
    m64 = _fitted(cov)
    m32 = m64.clone().to(torch.float32)
    wide = m32.clone().to(torch.float64)  # exactly the float32 parameters, in float64
    x = m64.sample(10_000, torch.Generator().manual_seed(3))[0]
    want = wide.score(x)
    ulp = abs(float(np.spacing(np.float32(want))))  # float32 can only round the float64 result
    assert abs(m32.score(x.float()) - want) <= ulp
    assert m32.log_likelihood([x.float()]).dtype == torch.float32
    path32, _ = m32.decode(x.float())
    assert torch.equal(path32, wide.decode(x)[0])


def test_a_model_fitted_in_a_batch_keeps_and_saves_only_its_own_statistics(tmp_path):
    # fit_models used to hand each model views into the batch's statistics: every model kept (and saved) all of them
    xs = [torch.randn(40, 3, dtype=torch.float64, generator=torch.Generator().manual_seed(i)) for i in range(3)]
    batch = [GaussianHMM(6, 3, n_iter=2, seed=i) for i in range(20)]
    fit_models(batch, [xs] * 20)
    alone = GaussianHMM(6, 3, n_iter=2, seed=0).fit(xs)
    batch[0].save(tmp_path / "batch.pt")
    alone.save(tmp_path / "alone.pt")
    assert (tmp_path / "batch.pt").stat().st_size < 1.2 * (tmp_path / "alone.pt").stat().st_size
    a, b = batch[0].statistics_.to_dict(), batch[1].statistics_.to_dict()
    assert all(a[k].untyped_storage().data_ptr() != b[k].untyped_storage().data_ptr() for k in a)


# ------------------------------------------------------------------ clone: a deep copy without nn.Module's generic one
@pytest.mark.parametrize("cov", ["diag", "full"])
def test_clone_is_an_independent_copy_like_deepcopy(cov):
    import copy

    m = _fitted(cov)
    m.means.grad = torch.ones_like(m.means)
    x = torch.randn(20, 2, dtype=torch.float64)
    c, d = m.clone(), copy.deepcopy(m)
    assert type(c) is type(m) and set(c.__dict__) == set(d.__dict__)
    for (name, a), b, e in zip(m.state_dict().items(), c.state_dict().values(), d.state_dict().values()):
        assert torch.equal(a, b) and torch.equal(b, e) and a.data_ptr() != b.data_ptr(), name
    assert isinstance(c.means, torch.nn.Parameter) and c.means.requires_grad == m.means.requires_grad
    assert torch.equal(c.means.grad, m.means.grad) and c.means.grad.data_ptr() != m.means.grad.data_ptr()
    for k, v in m.statistics_.to_dict().items():
        w = c.statistics_.to_dict()[k]
        assert torch.equal(v, w) and v.data_ptr() != w.data_ptr(), k
    assert c.monitor_ is not m.monitor_ and c._set == m._set and c._set is not m._set
    assert torch.equal(c.log_likelihood(x), m.log_likelihood(x))
    before = _params(m)
    c.absorb(x + 3.0)  # changing the copy leaves the original as it was
    c.means.data.add_(1.0)
    for a, b in zip(before, _params(m)):
        np.testing.assert_array_equal(a, b)
    assert torch.equal(m.log_likelihood(x), d.log_likelihood(x))
