"""Safe saving and loading of HMMs: tensors and primitives only, read with ``weights_only=True``.

No arbitrary Python object is ever unpickled; a file that is corrupt, truncated or not a cimodel
checkpoint raises :class:`CheckpointError` (a ``ValueError``) saying so.
"""

from __future__ import annotations

import os
from typing import Any

import torch

from .em import SufficientStatistics

__all__ = ["CheckpointError", "FORMAT", "VERSION", "model_to_dict", "model_from_dict", "save_model", "load_model",
           "safe_torch_load"]

FORMAT = "cimodel.GaussianHMM"
VERSION = 1


class CheckpointError(ValueError):
    """A checkpoint file is unreadable, corrupt, of another format, or of an unsupported version."""


def safe_torch_load(path: str | os.PathLike, map_location: Any = "cpu") -> Any:
    """``torch.load(weights_only=True)`` with every failure turned into :class:`CheckpointError`."""
    try:
        return torch.load(path, map_location=map_location, weights_only=True)
    except FileNotFoundError:
        raise
    except Exception as exc:  # corrupt zip, truncated file, pickle of foreign objects...
        raise CheckpointError(f"{os.fspath(path)!s} is not a readable cimodel checkpoint ({type(exc).__name__}: {exc})") from None


def model_to_dict(model) -> dict[str, Any]:
    with torch.no_grad():
        d: dict[str, Any] = {
            "format": FORMAT,
            "version": VERSION,
            "config": model.config(),
            "dtype": str(model.dtype).replace("torch.", ""),
            "startprob": model.log_startprob().exp().detach().cpu(),
            "transmat": model.log_transmat().exp().detach().cpu(),
            "means": model.means.detach().cpu().clone(),
            "covars": torch.as_tensor(model.covars_),
            "n_sequences": float(model.n_sequences_),
            "monitor": [float(v) for v in model.monitor_],
        }
        if model.statistics_ is not None:
            d["stats"] = {k: v.detach().cpu() for k, v in model.statistics_.to_dict().items()}
    return d


def model_from_dict(d: dict[str, Any]):
    from .gaussian import GaussianHMM

    if not isinstance(d, dict) or d.get("format") != FORMAT:
        raise CheckpointError(f"not a {FORMAT} record (format={d.get('format') if isinstance(d, dict) else type(d).__name__!r})")
    if d.get("version") != VERSION:
        raise CheckpointError(f"unsupported {FORMAT} version {d.get('version')!r} (this cimodel reads {VERSION})")
    try:
        cfg = dict(d["config"])
        dtype = {"float32": torch.float32, "float64": torch.float64}[d["dtype"]]
        m = GaussianHMM(**cfg, dtype=dtype)
        m.startprob_ = d["startprob"]
        m.transmat_ = d["transmat"]
        m.means_ = d["means"]
        m.covars_ = d["covars"]
        m.n_sequences_ = float(d["n_sequences"])
        m.monitor_ = list(d.get("monitor", []))
        if "stats" in d:
            stats = {k: torch.as_tensor(v).to(dtype) for k, v in d["stats"].items()}
            m._stats = SufficientStatistics.from_dict(stats)
    except CheckpointError:
        raise
    except (KeyError, TypeError, ValueError, RuntimeError) as exc:
        raise CheckpointError(f"corrupt {FORMAT} record: {type(exc).__name__}: {exc}") from None
    return m


def save_model(model, path: str | os.PathLike) -> None:
    torch.save(model_to_dict(model), path)


def load_model(path: str | os.PathLike, map_location: Any = "cpu"):
    m = model_from_dict(safe_torch_load(path, map_location=map_location))
    return m.to(map_location) if map_location not in (None, "cpu") else m
