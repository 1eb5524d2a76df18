"""``GaussianHMM``: a differentiable Gaussian hidden Markov model as a ``torch.nn.Module`` (one model's face).

The surface follows hmmlearn (``fit``, ``score``, ``predict``, ``sample``; ``startprob_``, ``transmat_``,
``means_``, ``covars_`` views) while parameters live in unconstrained ``nn.Parameter`` tensors, so
``log_likelihood`` can be minimised by gradient descent too (pomegranate 1.x style). The work is done
elsewhere: parameters in their stacked form (:mod:`.params`), exact recursions (:mod:`.inference`),
Baum-Welch batched over sequences and models (:mod:`.em`), sampling (:mod:`.sampling`), checked atomic
files (:mod:`.serialization`). A fitted model keeps its sufficient statistics, so it can absorb one more
demonstration with weight 1 against its own weight ``n`` — the "over-weighting" re-estimation of the paper's
Section IV-B — without storing past sequences.
"""

from __future__ import annotations

import copy
import math
import os
from collections.abc import Sequence
from typing import Any, BinaryIO, Literal

import numpy as np
import torch
from torch import Tensor, nn

from . import inference as inf
from . import interop
from .em import SufficientStatistics, e_step, fit_models, m_step
from .emissions import log_emission_diag, log_emission_full
from .params import (
    StackedParams,
    bakis_masks,
    check_compatible,
    masked_log_softmax,
    min_length,
    raw_from_scale_tril,
    scale_tril_from_raw,
    stack_parameters,
)
from .sampling import default_generator, sample_stacked
from .sequences import pad_sequences, sequence_weights, validate_sequences
from .serialization import CheckpointError, atomic_save, load_checked

CovarianceType = Literal["diag", "full"]
Topology = Literal["left-right", "ergodic"]

__all__ = ["GaussianHMM", "FORMAT", "VERSION"]

FORMAT = "cimodel.GaussianHMM"  # the file format of GaussianHMM.save
VERSION = 1


class GaussianHMM(nn.Module):
    """Gaussian HMM with ``n_states`` states over ``n_features``-dimensional frames.

    Args:
        n_states: number of hidden states ``K`` (the paper uses 10 for visual/motor data, 5 for audio).
        n_features: frame dimension ``D``.
        covariance_type: ``"diag"`` or ``"full"``.
        topology: ``"left-right"`` (Bakis: start in state 0, jumps of ``0..max_jump`` states) or
            ``"ergodic"``. Structural zeros of a left-right model stay exactly zero through fitting.
        max_jump: largest forward jump of a left-right model.
        strict: if True a left-right model must end in its last state, so a sequence needs at
            least ``ceil((K - 1) / max_jump) + 1`` frames; shorter ones raise ``ValueError``.
        min_covar: covariance floor applied at initialisation and at every M-step.
        n_iter, tol: Baum-Welch defaults (stop when the log-likelihood gain is below ``tol``).
        dtype, device: of all parameters; inputs are converted to them.
        seed: seeds k-means initialisation (ergodic) and default sampling.
    """

    def __init__(
        self,
        n_states: int,
        n_features: int,
        covariance_type: CovarianceType = "diag",
        topology: Topology = "left-right",
        *,
        max_jump: int = 1,
        strict: bool = False,
        min_covar: float = 1e-3,
        n_iter: int = 20,
        tol: float = 1e-4,
        dtype: torch.dtype = torch.float64,
        device: torch.device | str | None = None,
        seed: int = 0,
    ) -> None:
        super().__init__()
        if n_states < 1 or n_features < 1:
            raise ValueError(f"n_states and n_features must be >= 1, got {n_states}, {n_features}")
        if covariance_type not in ("diag", "full"):
            raise ValueError(f"covariance_type must be 'diag' or 'full', got {covariance_type!r}")
        if strict and topology != "left-right":
            raise ValueError("strict=True (end in the last state) needs topology='left-right'")
        if min_covar <= 0:
            raise ValueError(f"min_covar must be positive, got {min_covar}")
        self.n_states = int(n_states)
        self.n_features = int(n_features)
        self.covariance_type = covariance_type
        self.topology = topology
        self.max_jump = int(max_jump)
        self.strict = bool(strict)
        self.min_covar = float(min_covar)
        self.n_iter = int(n_iter)
        self.tol = float(tol)
        self.seed = int(seed)
        start_mask, trans_mask = bakis_masks(self.n_states, topology, self.max_jump)
        self.register_buffer("start_mask", start_mask.to(device))
        self.register_buffer("trans_mask", trans_mask.to(device))
        K, D = self.n_states, self.n_features
        fk = dict(dtype=dtype, device=device)
        self.start_logits = nn.Parameter(torch.zeros(K, **fk))
        tm = trans_mask.to(dtype=dtype, device=device)
        self.trans_logits = nn.Parameter(torch.log(tm / tm.sum(-1, keepdim=True)).clamp_min(-1e4))
        self.means = nn.Parameter(torch.zeros(K, D, **fk))
        if covariance_type == "diag":
            self.cov_raw = nn.Parameter(torch.zeros(K, D, **fk))  # log variances
        else:
            self.cov_raw = nn.Parameter(torch.zeros(K, D, D, **fk))  # Cholesky factor, log diagonal
        self.n_sequences_: float = 0.0
        self.monitor_: list[float] = []
        self.converged_: bool = False
        self._stats: SufficientStatistics | None = None

    # ------------------------------------------------------------------ derived parameters
    @property
    def dtype(self) -> torch.dtype:
        return self.means.dtype

    @property
    def device(self) -> torch.device:
        return self.means.device

    @property
    def min_length(self) -> int:
        """Shortest sequence the model can explain (> 1 only for ``strict`` left-right models)."""
        return min_length(self.n_states, self.max_jump, self.strict)

    @property
    def band(self) -> int | None:
        """Maximum forward jump of a left-right model (selects the exact banded recursions), else None."""
        return self.max_jump if self.topology == "left-right" else None

    def log_startprob(self) -> Tensor:
        return masked_log_softmax(self.start_logits, self.start_mask)

    def log_transmat(self) -> Tensor:
        return masked_log_softmax(self.trans_logits, self.trans_mask)

    def log_endprob(self) -> Tensor | None:
        if not self.strict:
            return None
        end = torch.full((self.n_states,), float("-inf"), dtype=self.dtype, device=self.device)
        end[-1] = 0.0
        return end

    def variances(self) -> Tensor:
        """Diagonal variances ``[K, D]`` (diag models only)."""
        if self.covariance_type != "diag":
            raise AttributeError("variances() is for diag models; use covariance_matrices()")
        return torch.exp(self.cov_raw)

    def scale_tril(self) -> Tensor:
        """Cholesky factors ``[K, D, D]`` of the state covariances."""
        if self.covariance_type == "diag":
            return torch.diag_embed(torch.exp(0.5 * self.cov_raw))
        return scale_tril_from_raw(self.cov_raw)

    def covariance_matrices(self) -> Tensor:
        """Full covariance matrices ``[K, D, D]`` for either covariance type."""
        if self.covariance_type == "diag":
            return torch.diag_embed(self.variances())
        L = self.scale_tril()
        return L @ L.transpose(-1, -2)

    def log_emission(self, X: Tensor) -> Tensor:
        """``log b_k(x_t)`` for a padded batch ``X [..., T, D]`` -> ``[..., T, K]``."""
        if self.covariance_type == "diag":
            return log_emission_diag(X, self.means, self.variances())
        return log_emission_full(X, self.means, self.scale_tril())

    # ------------------------------------------------------------------ stacking
    def stacked(self) -> StackedParams:
        """This model's parameters (detached) as a stack of one: :func:`~cimodel.hmm.stack_parameters`."""
        return stack_parameters([self])

    @torch.no_grad()
    def load_stacked_(self, params: StackedParams, index: int = 0) -> "GaussianHMM":
        """Set the parameters in place to those of model ``index`` of a stack (e.g. after a batched M-step)."""
        self.start_logits.copy_(params.log_startprob[index].clamp_min(-1e4))
        self.trans_logits.copy_(params.log_transmat[index].clamp_min(-1e4))
        self.means.copy_(params.means[index])
        if self.covariance_type == "diag":
            self.cov_raw.copy_(torch.log(params.covars[index]))
        else:
            self.cov_raw.copy_(raw_from_scale_tril(params.cholesky()[index]))
        return self

    @torch.no_grad()
    def _set_cov(self, cov: Tensor) -> None:
        if self.covariance_type == "diag":
            self.cov_raw.copy_(torch.log(cov))
        else:
            self.cov_raw.copy_(raw_from_scale_tril(torch.linalg.cholesky(cov)))

    @torch.no_grad()
    def apply_covariance_floor_(self) -> None:
        """Clamp the covariance parameters in place so that every variance (diag) or every diagonal entry of
        the Cholesky factor squared (full) is at least ``min_covar``: the floor EM keeps, restored after a
        gradient step (e.g. discriminative fine-tuning)."""
        floor = math.log(self.min_covar)
        if self.covariance_type == "diag":
            self.cov_raw.clamp_(min=floor)
        else:
            torch.diagonal(self.cov_raw, dim1=-2, dim2=-1).clamp_(min=0.5 * floor)

    # ------------------------------------------------------------------ validation
    def validate(self, sequences: Sequence[Tensor] | Tensor) -> list[Tensor]:
        """Sequences converted to the model's dtype/device (see :func:`~cimodel.hmm.validate_sequences`).

        Raises:
            ValueError: naming the problem (empty, wrong feature dimension, NaN/Inf, too short).
        """
        return validate_sequences(
            sequences, self.n_features, dtype=self.dtype, device=self.device, min_length=self.min_length
        )

    # ------------------------------------------------------------------ scoring
    def log_likelihood(self, sequences: Sequence[Tensor] | Tensor) -> Tensor:
        """``log P(x_n | lambda)`` of each sequence (the likelihood of eqs. 1 and 16), exact log-space forward.

        Args:
            sequences: ``[T, D]`` tensors/arrays, or a ``[N, T, D]`` tensor.

        Returns:
            ``[N]``, differentiable in the parameters.
        """
        seqs = self.validate(sequences)
        X, lengths = pad_sequences(seqs)
        return inf.forward_loglik(
            self.log_startprob(), self.log_transmat(), self.log_emission(X), lengths, self.log_endprob(), self.band
        )

    def forward(self, sequences: Sequence[Tensor] | Tensor) -> Tensor:  # nn.Module entry point
        return self.log_likelihood(sequences)

    def score(self, x: Tensor | np.ndarray) -> float:
        """Log-likelihood of one ``[T, D]`` sequence as a float (hmmlearn's ``score``)."""
        with torch.no_grad():
            return float(self.log_likelihood([torch.as_tensor(x)])[0])

    def predict(self, x: Tensor | np.ndarray) -> Tensor:
        """Viterbi state path ``[T]`` of one sequence."""
        return self.decode(x)[0]

    @torch.no_grad()
    def decode(self, x: Tensor | np.ndarray) -> tuple[Tensor, float]:
        """Viterbi path and its log-probability for one sequence."""
        (seq,) = self.validate([torch.as_tensor(x)])
        X, lengths = pad_sequences([seq])
        path, score = inf.viterbi(
            self.log_startprob(), self.log_transmat(), self.log_emission(X), lengths, self.log_endprob(), self.band
        )
        return path[0], float(score[0])

    @torch.no_grad()
    def predict_proba(self, x: Tensor | np.ndarray) -> Tensor:
        """State posteriors ``[T, K]`` of one sequence."""
        (seq,) = self.validate([torch.as_tensor(x)])
        X, lengths = pad_sequences([seq])
        gamma, _, _ = inf.posteriors(
            self.log_startprob(), self.log_transmat(), self.log_emission(X), lengths, self.log_endprob(), self.band
        )
        return gamma[0]

    # ------------------------------------------------------------------ fitting
    def fit(
        self,
        sequences: Sequence[Tensor] | Tensor,
        weights: Sequence[float] | Tensor | None = None,
        n_iter: int | None = None,
        tol: float | None = None,
        *,
        init: bool = True,
    ) -> "GaussianHMM":
        """Maximum-likelihood parameters by Baum-Welch (eq. 9), over variable-length, optionally weighted sequences.

        Args:
            sequences: the training sequences.
            weights: per-sequence weights (a sequence of weight 2 counts as two copies).
            n_iter, tol: override the model's ``n_iter`` / ``tol``.
            init: first initialise by uniform segmentation along time (left-right) or k-means (ergodic);
                ``False`` starts from the current parameters.

        Returns:
            ``self``. The log-likelihood of each iteration (before its M-step, as hmmlearn) is kept in
            ``monitor_``; it never decreases.
        """
        fit_models([self], [sequences], None if weights is None else [weights], n_iter=n_iter, tol=tol, init=init)
        return self

    def summarize(
        self, sequences: Sequence[Tensor] | Tensor, weights: Sequence[float] | Tensor | None = None
    ) -> SufficientStatistics:
        """Expected sufficient statistics of ``sequences`` under the current parameters (E-step)."""
        seqs = self.validate(sequences)
        X, lengths = pad_sequences(seqs)
        w = sequence_weights(weights, len(seqs), self.dtype, self.device)
        owner = torch.zeros(len(seqs), dtype=torch.long, device=self.device)
        with torch.no_grad():
            return e_step(self.stacked(), X, lengths, owner, w, 1)

    @torch.no_grad()
    def from_summaries(self, stats: SufficientStatistics) -> "GaussianHMM":
        """Re-estimate the parameters from sufficient statistics (M-step) and keep them."""
        new = m_step(stats, self.stacked(), self.start_mask[None], self.trans_mask[None], self.min_covar)
        self.load_stacked_(new)
        self._stats = stats
        self.n_sequences_ = float(stats.weight.sum())
        return self

    @property
    def statistics_(self) -> SufficientStatistics | None:
        """Sufficient statistics behind the current parameters (``None`` before fitting)."""
        return self._stats

    @statistics_.setter
    def statistics_(self, stats: SufficientStatistics | None) -> None:
        self._stats = stats

    @torch.no_grad()
    def absorb(
        self, sequences: Sequence[Tensor] | Tensor, weight: float = 1.0, n_iter: int = 1
    ) -> "GaussianHMM":
        """Absorb new sequence(s) with ``weight`` each against the model's own weight ``n_sequences_``.

        The paper's over-weighting re-estimation (Sec. IV-B): the statistics of the sequences
        already encoded (kept from the last fit/absorb, not the sequences themselves) are pooled
        with the new sequence's expected counts and the parameters re-estimated. ``n_iter > 1``
        repeats the new sequence's E-step under the updated parameters.
        """
        if self._stats is None:
            raise ValueError("this model has no sufficient statistics to absorb into: fit it first")
        if weight <= 0:
            raise ValueError(f"weight must be positive, got {weight}")
        seqs = self.validate(sequences)
        past = self._stats
        total = past
        for _ in range(max(1, n_iter)):
            new = self.summarize(seqs, [weight] * len(seqs))
            total = past + new
            self.from_summaries(total)
        return self

    @classmethod
    @torch.no_grad()
    def merged(cls, a: "GaussianHMM", b: "GaussianHMM") -> "GaussianHMM":
        """A model re-estimated from the pooled statistics of two fitted models (prototype merge)."""
        if a._stats is None or b._stats is None:
            raise ValueError("both models must have sufficient statistics (fit them first)")
        check_compatible([a, b])
        out = a.clone()
        out.from_summaries(a._stats + b._stats)
        return out

    # ------------------------------------------------------------------ generation
    @torch.no_grad()
    def sample(self, T: int, generator: torch.Generator | None = None) -> tuple[Tensor, Tensor]:
        """Draw one sequence of ``T`` frames: ``(X [T, D], states [T])``; reproducible with ``generator``."""
        X, states = sample_stacked(self.stacked(), 1, T, generator or default_generator(self.seed))
        return X[0, 0], states[0, 0]

    @torch.no_grad()
    def generalized_trajectory(self, T: int | None = None, *, interpolate: bool = False) -> Tensor:
        """Deterministic generalised trajectory: the mean observation path under expected state durations.

        States are visited along the most probable chain from the most probable start state
        (``0, 1, ..., K-1`` for a left-right model), each for its expected duration
        ``1 / (1 - a_kk)`` frames (the absorbing last state of a left-right model takes the mean
        duration of the others). With ``T`` the durations are rescaled to ``T`` frames in total.
        ``interpolate=True`` joins the state means linearly instead of holding them.
        """
        A = self.log_transmat().exp()
        order = [int(self.log_startprob().argmax())]
        while True:
            row = A[order[-1]].clone()
            row[order] = -1.0
            nxt = int(row.argmax())
            if row[nxt] <= 1e-12 or len(order) == self.n_states:
                break
            order.append(nxt)
        stay = torch.stack([A[k, k] for k in order])
        dur = 1.0 / (1.0 - stay).clamp_min(1e-3)
        absorbing = stay > 1 - 1e-6
        if absorbing.any():
            fill = dur[~absorbing].mean() if (~absorbing).any() else torch.tensor(1.0, dtype=dur.dtype)
            dur = torch.where(absorbing, fill, dur)
        total = int(round(float(dur.sum()))) if T is None else int(T)
        if total < 1:
            raise ValueError(f"trajectory length must be >= 1, got {total}")
        frames = _apportion(dur / dur.sum() * total, total)
        means = self.means.detach()[order]
        if not interpolate:
            return torch.repeat_interleave(means, frames.to(means.device), dim=0)
        centres = torch.cumsum(frames, 0).to(means.dtype) - frames.to(means.dtype) / 2.0
        t = torch.arange(total, dtype=means.dtype) + 0.5
        out = torch.empty(total, self.n_features, dtype=means.dtype)
        for d in range(self.n_features):
            out[:, d] = torch.from_numpy(np.interp(t.numpy(), centres.numpy(), means[:, d].cpu().numpy()))
        return out.to(means.device)

    # ------------------------------------------------------------------ hmmlearn-style views
    @property
    def startprob_(self) -> np.ndarray:
        return self.log_startprob().detach().exp().cpu().numpy()

    @startprob_.setter
    def startprob_(self, value: np.ndarray | Tensor) -> None:
        p = self._as_param_tensor(value, (self.n_states,), "startprob_")
        _check_stochastic(p[None], "startprob_")
        if bool((p[~self.start_mask] > 0).any()):
            raise ValueError("startprob_ puts mass on states a left-right model cannot start in")
        with torch.no_grad():
            self.start_logits.copy_(torch.log(p).clamp_min(-1e4))

    @property
    def transmat_(self) -> np.ndarray:
        return self.log_transmat().detach().exp().cpu().numpy()

    @transmat_.setter
    def transmat_(self, value: np.ndarray | Tensor) -> None:
        A = self._as_param_tensor(value, (self.n_states, self.n_states), "transmat_")
        _check_stochastic(A, "transmat_")
        if bool((A[~self.trans_mask] > 0).any()):
            raise ValueError("transmat_ has mass on transitions outside the left-right band (structural zeros)")
        with torch.no_grad():
            self.trans_logits.copy_(torch.log(A).clamp_min(-1e4))

    @property
    def means_(self) -> np.ndarray:
        return self.means.detach().cpu().numpy().copy()

    @means_.setter
    def means_(self, value: np.ndarray | Tensor) -> None:
        m = self._as_param_tensor(value, (self.n_states, self.n_features), "means_")
        with torch.no_grad():
            self.means.copy_(m)

    @property
    def covars_(self) -> np.ndarray:
        """``[K, D]`` variances for ``"diag"``, ``[K, D, D]`` matrices for ``"full"`` (hmmlearn's setter shapes)."""
        with torch.no_grad():
            c = self.variances() if self.covariance_type == "diag" else self.covariance_matrices()
        return c.cpu().numpy().copy()

    @covars_.setter
    def covars_(self, value: np.ndarray | Tensor) -> None:
        K, D = self.n_states, self.n_features
        if self.covariance_type == "diag":
            c = self._as_param_tensor(value, (K, D), "covars_")
            if bool((c <= 0).any()):
                raise ValueError("covars_ (diag) must be strictly positive")
        else:
            c = self._as_param_tensor(value, (K, D, D), "covars_")
            if not torch.allclose(c, c.transpose(-1, -2), atol=1e-8, rtol=1e-6):
                raise ValueError("covars_ (full) must be symmetric")
            _, info = torch.linalg.cholesky_ex(c)
            if bool((info != 0).any()):
                raise ValueError(f"covars_ (full) of states {info.nonzero().flatten().tolist()} are not positive definite")
        self._set_cov(c)

    def _as_param_tensor(self, value: np.ndarray | Tensor, shape: tuple[int, ...], name: str) -> Tensor:
        t = torch.as_tensor(np.array(value)) if not isinstance(value, Tensor) else value.detach().clone()
        t = t.to(dtype=self.dtype, device=self.device)
        if tuple(t.shape) != shape:
            raise ValueError(f"{name} must have shape {shape}, got {tuple(t.shape)}")
        if not torch.isfinite(t).all():
            raise ValueError(f"{name} contains NaN or Inf")
        return t

    # ------------------------------------------------------------------ interop and copies
    @classmethod
    def from_hmmlearn(cls, hm: Any, **kwargs: Any) -> "GaussianHMM":
        """Build from a fitted ``hmmlearn.hmm.GaussianHMM`` (see :func:`~cimodel.hmm.interop.from_hmmlearn`)."""
        return interop.from_hmmlearn(cls, hm, **kwargs)

    def to_hmmlearn(self) -> Any:
        """An ``hmmlearn.hmm.GaussianHMM`` with the same parameters (needs hmmlearn installed)."""
        return interop.to_hmmlearn(self)

    def clone(self) -> "GaussianHMM":
        return copy.deepcopy(self)

    def config(self) -> dict:
        return dict(
            n_states=self.n_states, n_features=self.n_features, covariance_type=self.covariance_type,
            topology=self.topology, max_jump=self.max_jump, strict=self.strict, min_covar=self.min_covar,
            n_iter=self.n_iter, tol=self.tol, seed=self.seed,
        )

    def to_dict(self) -> dict[str, Any]:
        """The model as tensors and primitives (format ``cimodel.GaussianHMM``, version 1): config, dtype,
        parameters, ``n_sequences_``, ``monitor_`` and the sufficient statistics if any."""
        with torch.no_grad():
            d: dict[str, Any] = {
                "format": FORMAT,
                "version": VERSION,
                "config": self.config(),
                "dtype": str(self.dtype).replace("torch.", ""),
                "startprob": self.log_startprob().exp().detach().cpu(),
                "transmat": self.log_transmat().exp().detach().cpu(),
                "means": self.means.detach().cpu().clone(),
                "covars": torch.as_tensor(self.covars_),
                "n_sequences": float(self.n_sequences_),
                "monitor": [float(v) for v in self.monitor_],
            }
            if self._stats is not None:
                d["stats"] = {k: v.detach().cpu() for k, v in self._stats.to_dict().items()}
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "GaussianHMM":
        """Rebuild a model from :meth:`to_dict`.

        Raises:
            CheckpointError: another format or version, or a malformed record.
        """
        if not isinstance(d, dict) or d.get("format") != FORMAT:
            found = d.get("format") if isinstance(d, dict) else type(d).__name__
            raise CheckpointError(f"not a {FORMAT} record (format={found!r})")
        if d.get("version") != VERSION:
            raise CheckpointError(f"unsupported {FORMAT} version {d.get('version')!r} (this cimodel reads {VERSION})")
        try:
            cfg = dict(d["config"])
            dtype = {"float32": torch.float32, "float64": torch.float64}[d["dtype"]]
            m = cls(**cfg, dtype=dtype)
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

    def save(self, path: str | os.PathLike | BinaryIO) -> None:
        """Write :meth:`to_dict` atomically (:func:`~cimodel.hmm.serialization.atomic_save`): a save that fails
        half-way leaves an existing file at ``path`` as it was."""
        atomic_save(self.to_dict(), path)

    @classmethod
    def load(cls, path: str | os.PathLike | BinaryIO, map_location: str | torch.device = "cpu") -> "GaussianHMM":
        """Read a file written by :meth:`save` (``torch.load(weights_only=True)``, format and version checked).

        Raises:
            FileNotFoundError: no such file.
            CheckpointError: unreadable, truncated, another format or version, or malformed.
        """
        m = cls.from_dict(load_checked(path, format=FORMAT, version=VERSION, map_location=map_location))
        return m.to(map_location) if map_location not in (None, "cpu") else m

    def extra_repr(self) -> str:
        return (
            f"n_states={self.n_states}, n_features={self.n_features}, covariance_type={self.covariance_type!r}, "
            f"topology={self.topology!r}, n_sequences={self.n_sequences_:g}"
        )


# ---------------------------------------------------------------------- helpers
def _apportion(shares: Tensor, total: int) -> Tensor:
    """Integer frame counts >= 1 summing to ``total`` (largest remainder); zero-length states allowed
    only when ``total`` is smaller than the number of states."""
    base = torch.floor(shares).long()
    rem = total - int(base.sum())
    if rem > 0:
        order = torch.argsort(shares - base, descending=True)
        base[order[:rem]] += 1
    return base


def _check_stochastic(P: Tensor, name: str) -> None:
    if bool((P < 0).any()):
        raise ValueError(f"{name} has negative probabilities")
    sums = P.sum(-1)
    if not torch.allclose(sums, torch.ones_like(sums), atol=1e-6):
        raise ValueError(f"{name} rows must sum to 1, got sums {sums.tolist()}")
