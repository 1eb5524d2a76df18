"""Bad input to the HMM engine is refused at the public entry points, naming the argument (audit s32: findings 5,
8a, 16, 6c and 18); valid input behaves as before."""
from __future__ import annotations

import io
import math

import numpy as np
import pytest
import torch

from cimodel.hmm import GMMHMM, GaussianHMM, HMMBank, fit_models
from cimodel.hmm.serialization import CheckpointError, atomic_save


def data(n: int = 4, T: int = 20, seed: int = 0) -> list[torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    return [torch.randn(T, 2, generator=g, dtype=torch.float64) for _ in range(n)]


@pytest.fixture(scope="module")
def fitted() -> GaussianHMM:
    return GaussianHMM(3, 2).fit(data())


def roundtrip(m: GaussianHMM) -> GaussianHMM:
    b = io.BytesIO()
    m.save(b)
    b.seek(0)
    return type(m).load(b)


def state(m: GaussianHMM) -> dict:
    return {k: v.clone() for k, v in m.state_dict().items()} | {"n": m.n_sequences_}


def same(a: dict, b: dict) -> bool:
    return a.keys() == b.keys() and all(torch.equal(a[k], b[k]) if isinstance(a[k], torch.Tensor) else a[k] == b[k]
                                        for k in a)


# ------------------------------------------------------------------ 5: what the loader refuses, the model refuses
@pytest.mark.parametrize("ct, value", [("diag", np.full((3, 2), 1e-9)), ("spherical", np.full(3, 1e-9)),
                                       ("full", np.tile(np.eye(2) * 1e-9, (3, 1, 1))), ("tied", np.eye(2) * 1e-9)])
def test_covars_setter_refuses_what_the_loader_refuses(ct, value):
    m = GaussianHMM(3, 2, ct).fit(data())
    before = state(m)
    with pytest.raises(ValueError, match="covars_: covars go down to 1e-09, below the covariance floor"):
        m.covars_ = value
    assert same(before, state(m))
    m.covars_ = np.asarray(value) / 1e-9 * 1e-3  # the floor itself is allowed, and loads
    roundtrip(m)


def test_gmm_covars_setter_refuses_values_below_the_floor():
    g = GMMHMM(2, 2, 2)
    with pytest.raises(ValueError, match="below the covariance floor"):
        g.covars_ = np.full((2, 2, 2), 1e-6)


@pytest.mark.parametrize("seed", [2**63, 2**70, -(2**63) - 1, 1.5, "1"])
def test_seed_outside_what_a_file_holds_is_refused(seed):
    with pytest.raises(ValueError, match="seed must be an int in"):
        GaussianHMM(3, 2, seed=seed)


@pytest.mark.parametrize("seed", [2**63 - 1, -(2**63), -1, 2**32])
def test_every_accepted_seed_fits_samples_and_loads(seed):
    for topology in ("left-right", "ergodic"):
        m = GaussianHMM(3, 2, topology=topology, seed=seed).fit(data())
        m.sample(5)
        assert roundtrip(m).seed == seed


def test_kmeans_seeds_in_numpy_range_are_unchanged():
    from cimodel.hmm.checks import kmeans_seed

    assert [kmeans_seed(s) for s in (0, 7, 2**32 - 1)] == [0, 7, 2**32 - 1]
    assert kmeans_seed(-1) == 2**32 - 1


# ------------------------------------------------------------------ 8a: Viterbi of an impossible sequence
def test_viterbi_of_an_impossible_sequence_raises_like_map():
    hs = GaussianHMM(3, 2, strict=True).fit(data())
    far = torch.full((6, 2), 1e200, dtype=torch.float64)
    with pytest.raises(ValueError, match=r"no state path can explain sequence\(s\) \[0\]: log-probability -inf"):
        hs.decode(far)
    with pytest.raises(ValueError, match="no state path can explain"):
        hs.predict(far)
    with pytest.raises(ValueError, match="cannot be resolved"):
        hs.decode(far, algorithm="map")
    assert hs.score(far) == -math.inf  # a log-likelihood of -inf is an answer (recognition ranks it last)
    path, score = hs.decode(data(1)[0])
    assert math.isfinite(score) and int(path[-1]) == 2


# ------------------------------------------------------------------ 16: arguments of the wrong type or range
@pytest.mark.parametrize("kwargs, match", [
    (dict(n=2.5), "n must be an int >= 1, got 2.5"), (dict(n="3"), "n must be an int >= 1, got '3'"),
    (dict(n=5, currstate=[0, 1]), "currstate must be one state, got 2"),
    (dict(n=5, currstate=1.5), "currstate must be an int state index"),
])
def test_sample_refuses_bad_arguments(fitted, kwargs, match):
    with pytest.raises(ValueError, match=match):
        fitted.sample(**kwargs)


def test_sample_refuses_a_draw_larger_than_the_memory(fitted, monkeypatch):
    """10**12 frames failed inside torch's allocator (a RuntimeError); now a ValueError says what it needs."""
    with pytest.raises(ValueError, match=r"sampling 1 sequence\(s\) of 1000000000000 frames from 1 model\(s\) needs "
                                         r"at least [\d,]+ GiB, more than this machine's"):
        fitted.sample(10**12)
    monkeypatch.setattr("cimodel.hmm.sampling._physical_memory", lambda: 10_000)  # bytes
    with pytest.raises(ValueError, match=r"sampling 3 sequence\(s\) of 4000 frames from 2 model\(s\)"):
        HMMBank([fitted, fitted.clone()]).sample(3, 4000)
    assert HMMBank([fitted, fitted.clone()]).sample(3, 40).shape == (2, 3, 40, 2)  # 5,760 bytes: drawn


def test_sample_refuses_a_generator_that_is_not_one(fitted):
    with pytest.raises(TypeError, match="generator must be a CPU torch.Generator or None, got int"):
        fitted.sample(5, 3)
    bank = HMMBank([fitted, fitted.clone()])
    with pytest.raises(TypeError, match="generator must be a CPU torch.Generator"):
        bank.sample(2, 5, 3)
    with pytest.raises(ValueError, match="n must be an int >= 1, got 2.0"):
        bank.sample(2.0, 5)
    with pytest.raises(ValueError, match="T must be an int >= 1, got 2.5"):
        bank.sample(2, 2.5)
    g1, g2 = torch.Generator().manual_seed(4), torch.Generator().manual_seed(4)
    assert torch.equal(fitted.sample(6, g1, currstate=np.int64(1))[0], fitted.sample(6, g2, currstate=1)[0])
    assert bank.sample(2, 5, torch.Generator().manual_seed(0)).shape == (2, 2, 5, 2)


@pytest.mark.parametrize("kwargs, error, match", [
    (dict(n_iter=2.5), ValueError, "n_iter must be an int >= 0, got 2.5"),
    (dict(n_iter="3"), ValueError, "n_iter must be an int >= 0, got '3'"),
    (dict(tol=float("nan")), ValueError, "tol must be a number, got nan"),
    (dict(tol="x"), ValueError, "tol must be a number, got 'x'"),
    (dict(weights="abc"), TypeError, "weights must be numbers, got 'abc'"),
])
def test_fit_overrides_get_the_constructors_checks(fitted, kwargs, error, match):
    m = fitted.clone()
    before = state(m)
    with pytest.raises(error, match=match):
        m.fit(data(), **kwargs)
    assert same(before, state(m))


@pytest.mark.parametrize("kwargs, match", [
    (dict(n_iter=-1), "n_iter must be an int >= 1, got -1"), (dict(n_iter=0), "n_iter must be an int >= 1"),
    (dict(n_iter=1.5), "n_iter must be an int >= 1, got 1.5"),
    (dict(weight="1"), "weight must be a positive finite number, got '1'"),
    (dict(weight=float("inf")), "weight must be a positive finite number"),
])
def test_absorb_refuses_bad_arguments_and_keeps_the_model(fitted, kwargs, match):
    m = fitted.clone()
    before = state(m)
    with pytest.raises(ValueError, match=match):
        m.absorb(data(1, seed=5)[0], **kwargs)
    assert same(before, state(m))
    a = fitted.clone().absorb(data(1, seed=5)[0], weight=torch.tensor(2.0), n_iter=np.int64(2))
    b = fitted.clone().absorb(data(1, seed=5)[0], weight=2.0, n_iter=2)
    assert same(state(a), state(b))


def test_fit_models_refuses_short_weights_and_one_model_twice(fitted):
    xs = data()
    with pytest.raises(ValueError, match=r"weights must hold one group per model \(2\), got \[\[1.0"):
        fit_models([fitted.clone(), fitted.clone()], [xs, xs], [[1.0] * 4])
    h = fitted.clone()
    with pytest.raises(ValueError, match="models 0 and 1 are the same model object"):
        fit_models([h, h], [xs, [x * 10 for x in xs]])
    with pytest.raises(ValueError, match="init must be True or False"):
        fit_models([h], [xs], init="no")


def test_strict_must_be_a_bool():
    with pytest.raises(ValueError, match="strict must be True or False, got 'no'"):
        GaussianHMM(3, 2, strict="no")
    assert GaussianHMM(3, 2, strict=np.bool_(True)).strict is True


@pytest.mark.parametrize("kwargs, match", [
    (dict(means_weight=float("nan")), "means_weight must be a finite number >= 0, got nan"),
    (dict(means_weight=-1.0), "means_weight must be a finite number >= 0"),
    (dict(covars_weight=float("inf")), "covars_weight must be a finite number, got inf"),
    (dict(covars_prior=-0.5), "covars_prior must be a finite number >= 0"),
    (dict(means_prior=[[0.0, 0.0, 0.0]]), r"means_prior of shape \(1, 3\) does not broadcast to \(3, 2\)"),
    (dict(transmat_prior=np.ones((2, 2))), r"transmat_prior of shape \(2, 2\) does not broadcast to \(3, 3\)"),
    (dict(transmat_prior="a"), "transmat_prior must be a number or an array of numbers, got 'a'"),
    (dict(startprob_prior=[1.0, -1.0, 1.0]), "startprob_prior must be >= 0"),
    (dict(startprob_prior=[1.0, float("nan"), 1.0]), "startprob_prior contains NaN or Inf"),
])
def test_priors_are_checked_by_the_constructor(kwargs, match):
    with pytest.raises(ValueError, match=match):
        GaussianHMM(3, 2, **kwargs)


def test_valid_priors_still_fit_as_before():
    xs = data()
    # hmmlearn's rule max(covars_weight - 1, 0): a negative covars_weight means no weight, like 1
    a = GaussianHMM(3, 2, covars_weight=-2.0, covars_prior=0.01).fit(xs)
    b = GaussianHMM(3, 2, covars_weight=1.0, covars_prior=0.01).fit(xs)
    np.testing.assert_array_equal(a.covars_, b.covars_)
    GaussianHMM(3, 2, "full", transmat_prior=np.full((3, 3), 2.0), means_prior=[0.0, 1.0], means_weight=[1, 2, 3],
                covars_prior=np.eye(2)).fit(xs)
    GMMHMM(2, 2, 2, "full").fit(xs)  # hmmlearn's negative GMMHMM defaults
    with pytest.raises(ValueError, match="means_weight must be >= 0"):
        GMMHMM(2, 2, 2, means_weight=np.full((2, 2), -1.0))


# ------------------------------------------------------------------ 6c: statistics a checkpoint cannot hold
def _with_stats(m: GaussianHMM, **change) -> dict:
    d = m.to_dict()
    for key, edit in change.items():
        d["stats"][key] = edit(d["stats"][key].clone())
    return d


def _set(index, value):
    def edit(t):
        t[index] = value
        return t
    return edit


@pytest.mark.parametrize("ct", ["diag", "full"])
def test_inconsistent_statistics_are_refused_on_load(ct):
    m = GaussianHMM(3, 2, ct).fit(data())
    diag = (0, 1, 0) if ct == "diag" else (0, 1, 0, 0)
    with pytest.raises(CheckpointError, match="stats.obs2 has negative second moments"):
        GaussianHMM.from_dict(_with_stats(m, obs2=_set(diag, -5.0)))
    with pytest.raises(CheckpointError, match=r"non-zero for a state with no expected frames \(stats.post = 0\)"):
        GaussianHMM.from_dict(_with_stats(m, post=_set((0, 1), 0.0)))
    with pytest.raises(CheckpointError, match="stats.post has negative expected counts"):
        GaussianHMM.from_dict(_with_stats(m, post=_set((0, 1), -1.0)))
    # rounding: a second moment a hair below 0, a state without frames with residues, load
    scale = float(m.to_dict()["stats"]["obs2"].abs().max())
    GaussianHMM.from_dict(_with_stats(m, obs2=_set(diag, -1e-9 * scale)))
    zero = _with_stats(m, post=_set((0, 2), 0.0), obs=_set((0, 2), 1e-300), obs2=_set((0, 2), 0.0))
    GaussianHMM.from_dict(zero)


def test_merged_absorbed_and_float32_statistics_still_load():
    xs = data(6)
    for ct in ("diag", "full", "tied", "spherical"):
        for dtype in (torch.float32, torch.float64):
            a = GaussianHMM(3, 2, ct, dtype=dtype).fit(xs[:3])
            far = 1e4 if dtype == torch.float64 else 5.0  # (float32 full covariances that far off: not PD in float32)
            b = GaussianHMM(3, 2, ct, dtype=dtype).fit([x + far for x in xs[3:]])
            for m in (GaussianHMM.merged(a, b), a.clone().absorb(xs[5] * 3)):
                roundtrip(m)


# ------------------------------------------------------------------ 18: the messages name the real problem
def test_load_onto_a_missing_device_names_the_device(fitted, monkeypatch):
    b = io.BytesIO()
    fitted.save(b)
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    b.seek(0)
    with pytest.raises(ValueError, match="map_location 'cuda': this machine has no cuda device"):
        GaussianHMM.load(b, map_location="cuda")
    b.seek(0)
    with pytest.raises(ValueError, match="map_location 'foo' is not a device"):
        GaussianHMM.load(b, map_location="foo")
    b.seek(0)
    assert GaussianHMM.load(b, map_location=torch.device("cpu")).n_sequences_ == fitted.n_sequences_


def test_save_errors_name_the_target_not_the_temporary_file(fitted, tmp_path):
    target = tmp_path / "missing" / "m.pt"
    with pytest.raises(FileNotFoundError, match="no folder") as exc:
        fitted.save(target)
    assert exc.value.filename == str(target) and ".partial" not in str(exc.value)
    with pytest.raises(IsADirectoryError, match="it is a directory") as exc:
        atomic_save({"a": 1}, tmp_path)
    assert exc.value.filename == str(tmp_path) and ".partial" not in str(exc.value)
    assert [p.name for p in tmp_path.iterdir()] == []


def test_float32_model_names_values_beyond_its_range():
    m = GaussianHMM(3, 2, dtype=torch.float32).fit(data())
    with pytest.raises(ValueError, match="has values up to 1e\\+39, beyond the range of float32"):
        m.score(torch.full((5, 2), 1e39, dtype=torch.float64))
    with pytest.raises(ValueError, match="beyond the range of float32"):
        m.clone().fit([torch.full((5, 2), 1e39, dtype=torch.float64)])
    with pytest.raises(ValueError, match="contains NaN or Inf"):
        m.score(torch.full((5, 2), float("nan"), dtype=torch.float64))


@pytest.mark.parametrize("covariance_type", ["full", "tied"])
def test_float32_full_covariance_model_far_from_the_origin_loads_back(covariance_type):
    """A float32 model's L L^T, rounded to float32, can lose the positive definiteness of an ill-conditioned L:
    files hold it in float64, and the setter factors what it is given in float64."""
    failed_before = 0
    for seed in range(6):
        g = torch.Generator().manual_seed(seed)
        X = [torch.randn(40, 3, generator=g, dtype=torch.float64) + 1e4 for _ in range(4)]
        X = [(x.cumsum(0) * 0.1 + x).float() for x in X]
        m = GaussianHMM(4, 3, covariance_type=covariance_type, dtype=torch.float32, seed=seed, n_iter=5).fit(X)
        c32 = torch.as_tensor(m.covars_)
        failed_before += int(bool((torch.linalg.cholesky_ex(c32.double())[1] != 0).any()))
        b = io.BytesIO()
        m.save(b)
        b.seek(0)
        back = GaussianHMM.load(b)
        assert back.dtype == torch.float32
        assert back.score(X[0]) == pytest.approx(m.score(X[0]), rel=1e-5)
    if covariance_type == "full":
        assert failed_before > 0  # the case exists: float32 L L^T not positive definite even in float64


def test_float32_full_covariance_mixture_far_from_the_origin_loads_back():
    from cimodel.hmm import GMMHMM
    for seed in range(3):
        g = torch.Generator().manual_seed(seed)
        X = [torch.randn(40, 3, generator=g, dtype=torch.float64) + 1e4 for _ in range(4)]
        X = [(x.cumsum(0) * 0.1 + x).float() for x in X]
        m = GMMHMM(3, 3, n_mix=2, covariance_type="full", dtype=torch.float32, seed=seed, n_iter=5).fit(X)
        b = io.BytesIO()
        m.save(b)
        b.seek(0)
        assert GMMHMM.load(b).score(X[0]) == pytest.approx(m.score(X[0]), rel=1e-5)
