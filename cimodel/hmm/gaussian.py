"""``GaussianHMM``: a differentiable Gaussian hidden Markov model as a ``torch.nn.Module``.

The surface follows hmmlearn (``fit``, ``score``, ``predict``, ``sample``; ``startprob_``,
``transmat_``, ``means_``, ``covars_`` views) while parameters live in unconstrained ``nn.Parameter``
tensors, so ``log_likelihood`` can be minimised by gradient descent too (pomegranate 1.x style).
Baum-Welch runs batched over sequences and over models (:func:`fit_models`), and a prototype keeps
its sufficient statistics so it can absorb one more demonstration with weight 1 against its own
weight ``n`` — the "over-weighting" re-estimation of the paper's Section IV-B — without storing
past sequences.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Sequence
from typing import Literal

import numpy as np
import torch
from torch import Tensor, nn

from . import inference as inf
from .em import StackedParams, SufficientStatistics, e_step, floor_covariances, m_step

CovarianceType = Literal["diag", "full"]
Topology = Literal["left-right", "ergodic"]

__all__ = ["GaussianHMM", "fit_models", "stack_parameters", "common_band"]


def _bakis_masks(n_states: int, topology: str, max_jump: int) -> tuple[Tensor, Tensor]:
    if topology == "ergodic":
        return torch.ones(n_states, dtype=torch.bool), torch.ones(n_states, n_states, dtype=torch.bool)
    if topology != "left-right":
        raise ValueError(f"topology must be 'left-right' or 'ergodic', got {topology!r}")
    if max_jump < 1:
        raise ValueError(f"max_jump must be >= 1, got {max_jump}")
    i = torch.arange(n_states)
    jump = i[None, :] - i[:, None]
    trans = (jump >= 0) & (jump <= max_jump)
    start = i == 0
    return start, trans


def masked_log_softmax(logits: Tensor, mask: Tensor) -> Tensor:
    """Log-probabilities from unconstrained logits ``[..., K]``; ``mask`` False = structural zero (``-inf``)."""
    return logits.masked_fill(~mask, float("-inf")).log_softmax(-1)


def scale_tril_from_raw(raw: Tensor) -> Tensor:
    """Cholesky factors ``[..., D, D]`` from the full-covariance parameters (strict lower part, log diagonal)."""
    return torch.tril(raw, -1) + torch.diag_embed(torch.exp(torch.diagonal(raw, dim1=-2, dim2=-1)))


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
        start_mask, trans_mask = _bakis_masks(self.n_states, topology, self.max_jump)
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
        if not self.strict:
            return 1
        return math.ceil((self.n_states - 1) / self.max_jump) + 1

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
            return inf.log_emission_diag(X, self.means, self.variances())
        return inf.log_emission_full(X, self.means, self.scale_tril())

    # ------------------------------------------------------------------ stacking
    def stacked(self) -> StackedParams:
        """This model's parameters (detached probabilities) as a stack of one."""
        with torch.no_grad():
            cov = self.variances() if self.covariance_type == "diag" else self.covariance_matrices()
            end = None
            if self.strict:
                end = torch.zeros(1, self.n_states, dtype=self.dtype, device=self.device)
                end[0, -1] = 1.0
            return StackedParams(
                self.log_startprob().exp()[None],
                self.log_transmat().exp()[None],
                self.means.detach().clone()[None],
                cov.detach().clone()[None],
                self.covariance_type,
                end,
                self.band,
            )

    @torch.no_grad()
    def _load_stacked(self, p: StackedParams, i: int = 0) -> None:
        self.start_logits.copy_(torch.log(p.startprob[i]).clamp_min(-1e4))
        self.trans_logits.copy_(torch.log(p.transmat[i]).clamp_min(-1e4))
        self.means.copy_(p.means[i])
        self._set_cov(p.covars[i])

    @torch.no_grad()
    def _set_cov(self, cov: Tensor) -> None:
        if self.covariance_type == "diag":
            self.cov_raw.copy_(torch.log(cov))
        else:
            L = torch.linalg.cholesky(cov)
            diag = torch.log(torch.diagonal(L, dim1=-2, dim2=-1))
            self.cov_raw.copy_(torch.tril(L, -1) + torch.diag_embed(diag))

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
        """Sequences converted to the model's dtype/device; ``ValueError`` naming any problem."""
        return inf.validate_sequences(
            sequences, self.n_features, dtype=self.dtype, device=self.device, min_length=self.min_length
        )

    # ------------------------------------------------------------------ scoring
    def log_likelihood(self, sequences: Sequence[Tensor] | Tensor) -> Tensor:
        """``log P(x_n | lambda)`` for each sequence -> ``[N]``; differentiable in the parameters."""
        seqs = self.validate(sequences)
        X, lengths = inf.pad_sequences(seqs)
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
        X, lengths = inf.pad_sequences([seq])
        path, score = inf.viterbi(
            self.log_startprob(), self.log_transmat(), self.log_emission(X), lengths, self.log_endprob(), self.band
        )
        return path[0], float(score[0])

    @torch.no_grad()
    def predict_proba(self, x: Tensor | np.ndarray) -> Tensor:
        """State posteriors ``[T, K]`` of one sequence."""
        (seq,) = self.validate([torch.as_tensor(x)])
        X, lengths = inf.pad_sequences([seq])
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
        """Baum-Welch over variable-length sequences with optional per-sequence weights.

        ``init=True`` first initialises by uniform segmentation along time (left-right) or
        k-means (ergodic). The log-likelihood of each iteration (before its M-step, as hmmlearn)
        is kept in ``monitor_``; it never decreases.
        """
        fit_models([self], [sequences], None if weights is None else [weights], n_iter=n_iter, tol=tol, init=init)
        return self

    def summarize(
        self, sequences: Sequence[Tensor] | Tensor, weights: Sequence[float] | Tensor | None = None
    ) -> SufficientStatistics:
        """Expected sufficient statistics of ``sequences`` under the current parameters (E-step)."""
        seqs = self.validate(sequences)
        X, lengths = inf.pad_sequences(seqs)
        w = _weights_tensor(weights, len(seqs), self.dtype, self.device)
        owner = torch.zeros(len(seqs), dtype=torch.long, device=self.device)
        with torch.no_grad():
            return e_step(self.stacked(), X, lengths, owner, w, 1)

    @torch.no_grad()
    def from_summaries(self, stats: SufficientStatistics) -> "GaussianHMM":
        """Re-estimate the parameters from sufficient statistics (M-step) and keep them."""
        new = m_step(stats, self.stacked(), self.start_mask[None], self.trans_mask[None], self.min_covar)
        self._load_stacked(new)
        self._stats = stats
        self.n_sequences_ = float(stats.weight.sum())
        return self

    @property
    def statistics_(self) -> SufficientStatistics | None:
        """Sufficient statistics behind the current parameters (``None`` before fitting)."""
        return self._stats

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
        _check_compatible([a, b])
        out = a.clone()
        out.from_summaries(a._stats + b._stats)
        return out

    # ------------------------------------------------------------------ generation
    @torch.no_grad()
    def sample(self, T: int, generator: torch.Generator | None = None) -> tuple[Tensor, Tensor]:
        """Draw one sequence of ``T`` frames: ``(X [T, D], states [T])``; reproducible with ``generator``."""
        X, states = sample_stacked(self.stacked(), 1, T, generator or _default_generator(self.seed))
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
    def from_hmmlearn(cls, hm, **kwargs) -> "GaussianHMM":
        """Build from a fitted ``hmmlearn.hmm.GaussianHMM`` ("diag" or "full")."""
        cov_type = hm.covariance_type
        if cov_type not in ("diag", "full"):
            raise ValueError(f"only 'diag' and 'full' hmmlearn models are supported, got {cov_type!r}")
        start = np.asarray(hm.startprob_)
        trans = np.asarray(hm.transmat_)
        K, D = np.asarray(hm.means_).shape
        if "topology" not in kwargs:
            offsets = [j - i for i in range(K) for j in range(K) if trans[i, j] > 0]
            is_lr = start[1:].sum() == 0 and min(offsets) >= 0
            kwargs["topology"] = "left-right" if is_lr else "ergodic"
            if is_lr:
                kwargs.setdefault("max_jump", max(1, max(offsets)))
        kwargs.setdefault("min_covar", float(getattr(hm, "min_covar", 1e-3)))
        m = cls(K, D, covariance_type=cov_type, **kwargs)
        m.startprob_ = start
        m.transmat_ = trans
        m.means_ = np.asarray(hm.means_)
        full = np.asarray(hm.covars_)
        m.covars_ = np.diagonal(full, axis1=1, axis2=2) if cov_type == "diag" else full
        return m

    def to_hmmlearn(self):
        """An ``hmmlearn.hmm.GaussianHMM`` with the same parameters (needs hmmlearn installed)."""
        from hmmlearn import hmm as hl

        out = hl.GaussianHMM(
            n_components=self.n_states, covariance_type=self.covariance_type, min_covar=self.min_covar,
            init_params="", params="stmc", n_iter=self.n_iter, tol=self.tol,
        )
        out.n_features = self.n_features
        out.startprob_ = self.startprob_.astype(np.float64)
        out.transmat_ = self.transmat_.astype(np.float64)
        out.means_ = self.means_.astype(np.float64)
        out.covars_ = self.covars_.astype(np.float64)
        return out

    def clone(self) -> "GaussianHMM":
        return copy.deepcopy(self)

    def config(self) -> dict:
        return dict(
            n_states=self.n_states, n_features=self.n_features, covariance_type=self.covariance_type,
            topology=self.topology, max_jump=self.max_jump, strict=self.strict, min_covar=self.min_covar,
            n_iter=self.n_iter, tol=self.tol, seed=self.seed,
        )

    def to_dict(self) -> dict:
        from .serialization import model_to_dict

        return model_to_dict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "GaussianHMM":
        from .serialization import model_from_dict

        return model_from_dict(d)

    def save(self, path) -> None:
        from .serialization import save_model

        save_model(self, path)

    @classmethod
    def load(cls, path, map_location: str | torch.device = "cpu") -> "GaussianHMM":
        from .serialization import load_model

        return load_model(path, map_location=map_location)

    def extra_repr(self) -> str:
        return (
            f"n_states={self.n_states}, n_features={self.n_features}, covariance_type={self.covariance_type!r}, "
            f"topology={self.topology!r}, n_sequences={self.n_sequences_:g}"
        )


# ---------------------------------------------------------------------- helpers
def _default_generator(seed: int) -> torch.Generator:
    g = torch.Generator()
    g.manual_seed(seed)
    return g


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


def _weights_tensor(weights, n: int, dtype, device) -> Tensor:
    if weights is None:
        return torch.ones(n, dtype=dtype, device=device)
    w = torch.as_tensor(weights, dtype=dtype, device=device).reshape(-1)
    if w.numel() != n:
        raise ValueError(f"got {w.numel()} weights for {n} sequences")
    if not torch.isfinite(w).all() or bool((w < 0).any()) or float(w.sum()) <= 0:
        raise ValueError("weights must be finite, non-negative and not all zero")
    return w


def _check_compatible(models: Sequence[GaussianHMM]) -> None:
    if len(models) == 0:
        raise ValueError("no models given")
    m0 = models[0]
    for i, m in enumerate(models):
        if not isinstance(m, GaussianHMM):
            raise TypeError(f"model {i} is a {type(m).__name__}, not a GaussianHMM")
        if (m.n_states, m.n_features, m.covariance_type) != (m0.n_states, m0.n_features, m0.covariance_type):
            raise ValueError(
                f"model {i} has (n_states, n_features, covariance_type) = "
                f"{(m.n_states, m.n_features, m.covariance_type)}, model 0 has "
                f"{(m0.n_states, m0.n_features, m0.covariance_type)}"
            )
        if m.dtype != m0.dtype or m.device != m0.device:
            raise ValueError(f"model {i} has dtype/device {m.dtype}/{m.device}, model 0 {m0.dtype}/{m0.device}")


def stack_parameters(models: Sequence[GaussianHMM]) -> StackedParams:
    """Stack the (detached) parameters of compatible models along a new leading dim."""
    _check_compatible(models)
    parts = [m.stacked() for m in models]
    if all(p.endprob is None for p in parts):
        end = None
    else:
        end = torch.cat(
            [p.endprob if p.endprob is not None else torch.ones_like(p.startprob) for p in parts], 0
        )
    return StackedParams(
        torch.cat([p.startprob for p in parts]),
        torch.cat([p.transmat for p in parts]),
        torch.cat([p.means for p in parts]),
        torch.cat([p.covars for p in parts]),
        models[0].covariance_type,
        end,
        common_band(models),
    )


def common_band(models: Sequence[GaussianHMM]) -> int | None:
    """One band for a batch of models: the largest jump if all are left-right (exact for all), else None."""
    bands = [m.band for m in models]
    return None if any(b is None for b in bands) else max(bands)


def sample_stacked(
    params: StackedParams, n: int, T: int, generator: torch.Generator
) -> tuple[Tensor, Tensor]:
    """``n`` sequences of ``T`` frames from each of the ``M`` stacked models -> ``([M, n, T, D], [M, n, T])``.

    Random numbers are drawn on the CPU from ``generator`` so results are reproducible.
    """
    if T < 1 or n < 1:
        raise ValueError(f"need T >= 1 and n >= 1, got T={T}, n={n}")
    M, K, D = params.means.shape
    dev, dt = params.means.device, params.means.dtype
    start = params.startprob.cpu().double()
    trans = params.transmat.cpu().double()
    states = torch.empty(M, n, T, dtype=torch.long)
    probs = start[:, None, :].expand(M, n, K).reshape(M * n, K)
    s = torch.multinomial(probs, 1, generator=generator).reshape(M, n)
    states[:, :, 0] = s
    m_idx = torch.arange(M)[:, None].expand(M, n)
    for t in range(1, T):
        rows = trans[m_idx, s].reshape(M * n, K)
        s = torch.multinomial(rows, 1, generator=generator).reshape(M, n)
        states[:, :, t] = s
    z = torch.randn(M, n, T, D, generator=generator, dtype=torch.float64).to(device=dev, dtype=dt)
    states_d = states.to(dev)
    mi = torch.arange(M, device=dev)[:, None, None]
    mu = params.means[mi, states_d]  # [M, n, T, D]
    if params.covariance_type == "diag":
        X = mu + torch.sqrt(params.covars[mi, states_d]) * z
    else:
        L = torch.linalg.cholesky(params.covars)[mi, states_d]  # [M, n, T, D, D]
        X = mu + (L @ z.unsqueeze(-1)).squeeze(-1)
    return X, states_d


# ---------------------------------------------------------------------- batched Baum-Welch
def _init_stats_uniform(X: Tensor, lengths: Tensor, owner: Tensor, w: Tensor, M: int, K: int, cov_type: str):
    """Hard state assignment by uniform segmentation along time, as sufficient statistics."""
    B, T, D = X.shape
    t = torch.arange(T, device=X.device)
    seg = torch.clamp((t[None, :] * K) // lengths[:, None], max=K - 1)  # [B, T]
    valid = t[None, :] < lengths[:, None]
    gamma = torch.nn.functional.one_hot(seg, K).to(X.dtype) * valid[..., None]
    wg = gamma * w[:, None, None]

    def scatter(values):
        out = torch.zeros((M, *values.shape[1:]), dtype=values.dtype, device=values.device)
        return out.index_add_(0, owner, values)

    post = scatter(wg.sum(1))
    obs = scatter(torch.einsum("btk,btd->bkd", wg, X))
    if cov_type == "diag":
        obs2 = scatter(torch.einsum("btk,btd->bkd", wg, X * X))
    else:
        obs2 = scatter(torch.einsum("btk,btd,bte->bkde", wg, X, X))
    # transition counts of the hard path
    stay = (seg[:, 1:] == seg[:, :-1]) & valid[:, 1:]
    move = (seg[:, 1:] != seg[:, :-1]) & valid[:, 1:]
    frm = seg[:, :-1]
    to = seg[:, 1:]
    trans = torch.zeros(B, K, K, dtype=X.dtype, device=X.device)
    idx_b = torch.arange(B, device=X.device)[:, None].expand_as(frm)
    trans.index_put_((idx_b[stay | move], frm[stay | move], to[stay | move]), w[idx_b[stay | move]], accumulate=True)
    trans = scatter(trans)
    return post, obs, obs2, trans


def _initialise(models: Sequence[GaussianHMM], X: Tensor, lengths: Tensor, owner: Tensor, w: Tensor) -> StackedParams:
    M = len(models)
    m0 = models[0]
    K, D, cov_type = m0.n_states, m0.n_features, m0.covariance_type
    dt, dev = m0.dtype, m0.device
    params = stack_parameters(models)
    t = torch.arange(X.shape[1], device=dev)
    valid = (t[None, :] < lengths[:, None]).to(dt) * w[:, None]
    # pooled (per-model) moments: fallback for states without frames and the covariance baseline
    cnt = torch.zeros(M, dtype=dt, device=dev).index_add_(0, owner, valid.sum(1))
    s1 = torch.zeros(M, D, dtype=dt, device=dev).index_add_(0, owner, torch.einsum("bt,btd->bd", valid, X))
    s2 = torch.zeros(M, D, D, dtype=dt, device=dev).index_add_(0, owner, torch.einsum("bt,btd,bte->bde", valid, X, X))
    g_mean = s1 / cnt[:, None]
    g_cov = s2 / cnt[:, None, None] - g_mean[:, :, None] * g_mean[:, None, :]
    g_cov = floor_covariances(g_cov + m0.min_covar * torch.eye(D, dtype=dt, device=dev), "full", m0.min_covar)
    g_var = torch.diagonal(g_cov, dim1=-2, dim2=-1)
    start_mask = torch.stack([m.start_mask for m in models])
    trans_mask = torch.stack([m.trans_mask for m in models])
    lr = torch.tensor([m.topology == "left-right" for m in models], device=dev)

    post, obs, obs2, trans = _init_stats_uniform(X, lengths, owner, w, M, K, cov_type)
    # k-means for ergodic models (init only: a per-model loop over scipy is acceptable here)
    for i in (~lr).nonzero().flatten().tolist():
        from scipy.cluster.vq import kmeans2

        sel = owner == i
        frames = torch.cat([X[b, : lengths[b]] for b in sel.nonzero().flatten().tolist()]).cpu().double().numpy()
        k = min(K, len(frames))
        _, labels = kmeans2(frames, k, minit="++", seed=models[i].seed)
        onehot = np.eye(K)[labels]
        xt = torch.from_numpy(frames).to(dt)
        g = torch.from_numpy(onehot).to(dt)
        post[i] = g.sum(0).to(dev)
        obs[i] = (g.T @ xt).to(dev)
        obs2[i] = (torch.einsum("nk,nd->kd", g, xt * xt) if cov_type == "diag" else torch.einsum("nk,nd,ne->kde", g, xt, xt)).to(dev)
        trans[i] = torch.ones(K, K, dtype=dt, device=dev)
    seen = post > 0.5
    denom = post.clamp_min(1e-10)[..., None]
    means = torch.where(seen[..., None], obs / denom, g_mean[:, None, :].expand(M, K, D))
    if cov_type == "diag":
        var = obs2 / denom - means * means
        ok = post > 1.5
        covars = torch.where(ok[..., None], var, g_var[:, None, :].expand(M, K, D))
    else:
        cov = obs2 / denom[..., None] - means[..., :, None] * means[..., None, :]
        ok = post > D + 0.5
        covars = torch.where(ok[..., None, None], cov, g_cov[:, None].expand(M, K, D, D))
    covars = floor_covariances(covars, cov_type, m0.min_covar)
    # transitions: hard-path counts plus a small pseudo-count on every allowed entry
    tm = trans_mask.to(dt)
    trans = (trans + 0.1 * tm) * tm
    transmat = trans / trans.sum(-1, keepdim=True)
    sm = start_mask.to(dt)
    startprob = sm / sm.sum(-1, keepdim=True)
    return StackedParams(startprob, transmat, means, covars, cov_type, params.endprob, params.band)


def fit_models(
    models: Sequence[GaussianHMM],
    sequence_groups: Sequence[Sequence[Tensor] | Tensor],
    weights: Sequence[Sequence[float] | Tensor | None] | None = None,
    n_iter: int | None = None,
    tol: float | None = None,
    *,
    init: bool = True,
) -> list[GaussianHMM]:
    """Fit ``M`` independent models, each on its own sequences, in one batched Baum-Welch run.

    All sequences of all models share one padded batch; each E-step is a single forward-backward
    call over it. Models stop individually when their log-likelihood gain drops below ``tol``
    (their parameters are then frozen while the others continue). Returns the models, fitted in place.
    """
    models = list(models)
    _check_compatible(models)
    if len(sequence_groups) != len(models):
        raise ValueError(f"got {len(sequence_groups)} sequence groups for {len(models)} models")
    m0 = models[0]
    dt, dev = m0.dtype, m0.device
    seqs: list[Tensor] = []
    owners: list[int] = []
    ws: list[Tensor] = []
    for i, (m, group) in enumerate(zip(models, sequence_groups)):
        try:
            g = m.validate(group)
        except ValueError as exc:
            raise ValueError(f"model {i}: {exc}") from None
        seqs.extend(g)
        owners.extend([i] * len(g))
        ws.append(_weights_tensor(None if weights is None else weights[i], len(g), dt, dev))
    X, lengths = inf.pad_sequences(seqs)
    owner = torch.tensor(owners, dtype=torch.long, device=dev)
    w = torch.cat(ws)
    M = len(models)
    n_iter = m0.n_iter if n_iter is None else int(n_iter)
    tol = m0.tol if tol is None else float(tol)
    start_mask = torch.stack([m.start_mask for m in models])
    trans_mask = torch.stack([m.trans_mask for m in models])

    with torch.no_grad():
        params = _initialise(models, X, lengths, owner, w) if init else stack_parameters(models)
        history: list[list[float]] = [[] for _ in range(M)]
        active = torch.ones(M, dtype=torch.bool, device=dev)
        stats: SufficientStatistics | None = None
        final_stats: SufficientStatistics | None = None
        for _ in range(max(1, n_iter)):
            stats = e_step(params, X, lengths, owner, w, M)
            for i in active.nonzero().flatten().tolist():
                history[i].append(float(stats.loglik[i]))
            new = m_step(stats, params, start_mask, trans_mask, m0.min_covar)
            if bool(active.all()):
                params, final_stats = new, stats
            else:
                params = _where_models(active, new, params)
                final_stats = stats if final_stats is None else _where_stats(active, stats, final_stats)
            for i in active.nonzero().flatten().tolist():
                h = history[i]
                if len(h) >= 2 and h[-1] - h[-2] < tol:
                    active[i] = False
            if not bool(active.any()):
                break
        assert final_stats is not None
        for i, m in enumerate(models):
            m._load_stacked(params, i)
            m._stats = final_stats.select(i)
            m.n_sequences_ = float(final_stats.weight[i])
            m.monitor_ = history[i]
            m.converged_ = not bool(active[i])
    return models


def _where_models(mask: Tensor, a: StackedParams, b: StackedParams) -> StackedParams:
    def pick(x: Tensor, y: Tensor) -> Tensor:
        return torch.where(mask.reshape(-1, *([1] * (x.dim() - 1))), x, y)

    return StackedParams(
        pick(a.startprob, b.startprob), pick(a.transmat, b.transmat), pick(a.means, b.means),
        pick(a.covars, b.covars), a.covariance_type, a.endprob, a.band,
    )


def _where_stats(mask: Tensor, a: SufficientStatistics, b: SufficientStatistics) -> SufficientStatistics:
    da, db = a.to_dict(), b.to_dict()
    return SufficientStatistics.from_dict(
        {k: torch.where(mask.reshape(-1, *([1] * (v.dim() - 1))), v, db[k]) for k, v in da.items()}
    )
