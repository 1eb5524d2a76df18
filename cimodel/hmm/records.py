"""Checks of a stored HMM record that trust nothing, run before anything is allocated.

A record (``GaussianHMM.to_dict``, inside an HMM file or a learner's memory file) is read from disk and may
have been tampered with: every config value is checked for its type and against sane bounds, and every
stored tensor for its dtype, its shape (against the config) and finiteness, before a model is built. A model
then allocates no more than the tensors the file already holds.
"""

from __future__ import annotations

import math
from typing import Any

import torch
from torch import Tensor

from .checks import SEED_RANGE
from .serialization import CheckpointError

__all__ = ["check_gaussian_record", "check_floor", "below_floor", "check_moments", "MAX_STATES", "MAX_FEATURES",
           "MAX_ITER", "COVAR_FLOOR_RTOL", "STATISTICS_RTOL", "DTYPES", "STATISTICS_KEYS"]

MAX_STATES = 10_000  # bounds a tampered config cannot exceed (far above any model this engine is meant for)
MAX_FEATURES = 10_000
MAX_ITER = 10_000_000
COVAR_FLOOR_RTOL = 1e-5  # stored variances may sit this far (relatively) under min_covar: float32 rounding
STATISTICS_RTOL = 1e-5  # stored moments may be this far (relative to their largest) off what sums give: rounding
DTYPES = {"float32": torch.float32, "float64": torch.float64}
STATISTICS_KEYS = ("start", "trans", "post", "obs", "obs2", "weight", "loglik")

_INT_KEYS = ("n_states", "n_features", "max_jump", "n_iter", "seed", "n_mix")
_PRIOR_KEYS = ("startprob_prior", "transmat_prior", "means_prior", "means_weight", "covars_prior", "covars_weight",
               "weights_prior")


def _finite_numbers(v: Any, depth: int = 0) -> bool:
    if _is_real(v):
        return math.isfinite(v)
    return isinstance(v, list) and depth < 5 and all(_finite_numbers(x, depth + 1) for x in v)


def _fail(what: str, message: str) -> CheckpointError:
    return CheckpointError(f"corrupt {what} record: {message}")


def _is_int(v: Any) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _is_real(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def check_tensor(d: dict, key: str, shape: tuple[int, ...], what: str, where: str = "") -> Tensor:
    t = d.get(key)
    name = f"{where}{key}"
    if not isinstance(t, Tensor) or not t.is_floating_point():
        raise _fail(what, f"{name} is a {type(t).__name__}{'' if not isinstance(t, Tensor) else ' of ' + str(t.dtype)},"
                          f" expected a floating-point tensor")
    if tuple(t.shape) != shape:
        raise _fail(what, f"{name} has shape {tuple(t.shape)}, the config implies {shape}")
    if not bool(torch.isfinite(t).all()):
        raise _fail(what, f"{name} contains NaN or Inf")
    return t


def check_config(cfg: Any, what: str, covariance_types: tuple[str, ...], extra_keys: tuple[str, ...] = ()
                 ) -> dict[str, Any]:
    """The config dict of a record, each value of the right type and within bounds.

    Raises:
        CheckpointError: naming the offending key.
    """
    if not isinstance(cfg, dict):
        raise _fail(what, f"config is a {type(cfg).__name__}, not a dict")
    known = {"n_states", "n_features", "covariance_type", "topology", "max_jump", "strict", "min_covar", "n_iter",
             "tol", "seed", "verbose", "params", "init_params", "algorithm", *_PRIOR_KEYS, *extra_keys}
    unknown = sorted(str(k) for k in cfg if k not in known)
    if unknown:
        raise _fail(what, f"unknown config keys {unknown}")
    for key in ("n_states", "n_features"):
        if key not in cfg:
            raise _fail(what, f"config lacks {key}")
    for key in _INT_KEYS:
        if key in cfg and not _is_int(cfg[key]):
            raise _fail(what, f"config {key} = {cfg[key]!r} is not an integer")
    bounds = {"n_states": (1, MAX_STATES), "n_features": (1, MAX_FEATURES), "n_iter": (0, MAX_ITER),
              "max_jump": (1, max(1, cfg["n_states"])), "seed": SEED_RANGE}
    for key, (lo, hi) in bounds.items():
        if key in cfg and not lo <= cfg[key] <= hi:
            raise _fail(what, f"config {key} = {cfg[key]} is outside [{lo}, {hi}]")
    if cfg.get("covariance_type", "diag") not in covariance_types:
        raise _fail(what, f"config covariance_type = {cfg.get('covariance_type')!r} is not one of {covariance_types}")
    if cfg.get("topology", "left-right") not in ("left-right", "ergodic"):
        raise _fail(what, f"config topology = {cfg.get('topology')!r} is not 'left-right' or 'ergodic'")
    for key in ("strict", "verbose"):
        if key in cfg and not isinstance(cfg[key], bool):
            raise _fail(what, f"config {key} = {cfg[key]!r} is not a bool")
    for key in ("params", "init_params"):
        if key in cfg and not (isinstance(cfg[key], str) and len(cfg[key]) <= 16):
            raise _fail(what, f"config {key} = {cfg[key]!r} is not a string of parameter letters")
    if cfg.get("algorithm", "viterbi") not in ("viterbi", "map"):
        raise _fail(what, f"config algorithm = {cfg.get('algorithm')!r} is not 'viterbi' or 'map'")
    for key in _PRIOR_KEYS:
        if key in cfg and cfg[key] is not None and not _finite_numbers(cfg[key]):
            raise _fail(what, f"config {key} is not a finite number or nested list of them")
    if "min_covar" in cfg and not (_is_real(cfg["min_covar"]) and 0 < cfg["min_covar"] < math.inf):
        raise _fail(what, f"config min_covar = {cfg['min_covar']!r} is not a positive finite number")
    if "tol" in cfg and not (_is_real(cfg["tol"]) and not math.isnan(cfg["tol"])):
        raise _fail(what, f"config tol = {cfg['tol']!r} is not a number")
    return dict(cfg)


def check_statistics(stats: Any, K: int, D: int, full: bool, what: str, n_mix: int | None = None
                     ) -> dict[str, Tensor]:
    """The stored sufficient statistics of one model: the expected keys, shapes, finite, counts >= 0, moments
    consistent with the counts (:func:`check_moments`).

    Raises:
        CheckpointError: naming the offending entry.
    """
    if not isinstance(stats, dict):
        raise _fail(what, f"stats is a {type(stats).__name__}, not a dict")
    extra = sorted(str(k) for k in stats if k not in (*STATISTICS_KEYS, "center", "post_mix"))
    if extra:
        raise _fail(what, f"unknown statistics {extra}")
    C = () if n_mix is None else (n_mix,)
    shapes = {"start": (1, K), "trans": (1, K, K), "post": (1, K), "obs": (1, K, *C, D),
              "obs2": (1, K, *C, D, D) if full else (1, K, *C, D), "weight": (1,), "loglik": (1,)}
    if "center" in stats:
        shapes["center"] = (1, D)
    if n_mix is not None:
        shapes["post_mix"] = (1, K, n_mix)
    out = {k: check_tensor(stats, k, shape, what, "stats.") for k, shape in shapes.items()}
    for k in ("start", "trans", "post", "weight", *(("post_mix",) if n_mix is not None else ())):
        if bool((out[k] < 0).any()):
            raise _fail(what, f"stats.{k} has negative expected counts")
    check_moments(out["post"] if n_mix is None else out["post_mix"], out["obs"], out["obs2"], full, what)
    if not float(out["weight"]) > 0:
        raise _fail(what, "stats.weight is not positive")
    return out


def check_moments(counts: Tensor, obs: Tensor, obs2: Tensor, full: bool, what: str) -> None:
    """Moments that sums of ``gamma (x - c)`` and ``gamma (x - c)^2`` can give, up to rounding
    (:data:`STATISTICS_RTOL` of the largest magnitudes, which is what the rounding of moving them to another
    centre can lose): no negative second moment (full: diagonal entry), and none but rounding residues where a
    state (component) has no expected frame (``counts == 0``). ``counts [1, K(, C)]``, ``obs [..., D]``,
    ``obs2 [..., D(, D)]``."""
    second = torch.diagonal(obs2, dim1=-2, dim2=-1) if full else obs2
    tiny = torch.finfo(obs.dtype).tiny
    seen = counts > 0
    # obs^2 / post: the part of a second moment a change of centre adds (and whose rounding it leaves)
    spread = torch.where(seen.unsqueeze(-1), obs * obs / counts.clamp_min(tiny).unsqueeze(-1), 0.0)
    limit2 = STATISTICS_RTOL * float((second.abs() + spread).max()) + tiny
    if bool((second < -limit2).any()):
        raise _fail(what, f"stats.obs2 has negative second moments (down to {float(second.min()):.3g})")
    if not bool(seen.all()):
        limit1 = STATISTICS_RTOL * float(obs.abs().max()) + tiny
        stray = (obs.abs().amax(-1) > limit1) | (obs2.abs().flatten(counts.dim()).amax(-1) > limit2)
        if bool((stray & ~seen).any()):
            raise _fail(what, "stats.obs/obs2 are non-zero for a state with no expected frames (stats.post = 0)")


def check_gaussian_record(d: dict[str, Any], what: str = "cimodel.GaussianHMM",
                          covariance_types: tuple[str, ...] = ("spherical", "diag", "full", "tied")
                          ) -> tuple[dict[str, Any], torch.dtype]:
    """Check a ``GaussianHMM.to_dict`` record completely; return its config and dtype.

    Format and version are the caller's (``GaussianHMM.from_dict``). Checked here: the config
    (:func:`check_config`), ``dtype``, the parameter tensors against the config's shapes (finite; a stochastic
    start vector and transition matrix are the setters' to check), ``n_sequences`` (finite, >= 0, equal to the
    statistics' weight), ``monitor`` (finite numbers) and the statistics (:func:`check_statistics`).

    Raises:
        CheckpointError: naming the first problem found.
    """
    cfg = check_config(d.get("config"), what, covariance_types)
    if d.get("dtype") not in DTYPES:
        raise _fail(what, f"dtype {d.get('dtype')!r} is not one of {sorted(DTYPES)}")
    K, D = cfg["n_states"], cfg["n_features"]
    ct = cfg.get("covariance_type", "diag")
    full = ct in ("full", "tied")
    check_chain(d, K, what)
    check_tensor(d, "means", (K, D), what)
    covars = check_tensor(d, "covars", {"spherical": (K,), "diag": (K, D), "full": (K, D, D), "tied": (D, D)}[ct],
                          what)
    check_floor(covars, full, cfg.get("min_covar", 1e-3), what)
    check_common(d, K, D, full, what)
    return cfg, DTYPES[d["dtype"]]


def below_floor(covars: Tensor, full: bool, min_covar: float) -> str | None:
    """What is wrong when a variance (full/tied: a diagonal entry, which bounds the least eigenvalue from above)
    is below the covariance floor ``min_covar`` (up to :data:`COVAR_FLOOR_RTOL`), as EM and fine-tuning keep it;
    ``None`` when none is. The rule of the loader (:func:`check_floor`) and of the ``covars_`` setters."""
    variances = torch.diagonal(covars, dim1=-2, dim2=-1) if full else covars
    if bool((variances < min_covar * (1 - COVAR_FLOOR_RTOL)).any()):
        return f"covars go down to {float(variances.min()):.3g}, below the covariance floor min_covar = {min_covar!r}"
    return None


def check_floor(covars: Tensor, full: bool, min_covar: float, what: str) -> None:
    """Stored covariances that keep the floor (:func:`below_floor`)."""
    problem = below_floor(covars, full, min_covar)
    if problem is not None:
        raise _fail(what, problem)


def check_chain(d: dict[str, Any], K: int, what: str) -> None:
    """The stored start vector and transition matrix: floating tensors of the config's shapes, finite."""
    check_tensor(d, "startprob", (K,), what)
    check_tensor(d, "transmat", (K, K), what)


def check_common(d: dict[str, Any], K: int, D: int, full: bool, what: str, n_mix: int | None = None) -> None:
    """``n_sequences``, ``monitor``, ``set`` and the statistics of a record."""
    n = d.get("n_sequences")
    if not (_is_real(n) and math.isfinite(n) and n >= 0):
        raise _fail(what, f"n_sequences = {n!r} is not a finite number >= 0")
    monitor = d.get("monitor", [])
    if not isinstance(monitor, list) or len(monitor) > MAX_ITER or not all(
            _is_real(v) and math.isfinite(v) for v in monitor):
        raise _fail(what, "monitor is not a list of finite numbers")
    if "set" in d and not (isinstance(d["set"], str) and len(d["set"]) <= 16):
        raise _fail(what, "set is not a string of parameter letters")
    if "stats" in d:
        stats = check_statistics(d["stats"], K, D, full, what, n_mix)
        w = float(stats["weight"])
        if abs(w - n) > 1e-6 * max(1.0, w):
            raise _fail(what, f"n_sequences = {n} disagrees with the statistics' weight {w}")
