"""Shared machinery of RBCIL and EBCIL (Sec. IV-B/C): New_W, New_L, New_C, the absorb-or-store step
(Alg. 1 lines 6-17), Try_Clustering, recall, and save/load of the whole memory.

All settings are one :class:`~cimodel.config.LearnerConfig`. Options for the points the paper leaves open; the
paper's literal reading of each is kept (``LearnerConfig.paper(...)`` / ``PAPER_READING`` sets them all), and the
defaults are what measured best on real recordings (FSDD speech and $1 stylus gestures, 5 folds x 7 splits,
``benchmarks/real_data.py``; numbers in benchmarks/README.md, "Real recordings"):

* ``ll_min_mode``: ``"raw"`` (paper) log P(x|lambda) compared with the raw minimum over the prototype's
  sequences, or ``"per_frame"`` (default: both divided by their length, so that a short demonstration of another
  variant does not clear a long member's ll_min).
* ``ll_min_quantile``: 0 (paper: the minimum) or, default 0.1, that quantile of the members' log-likelihoods:
  one outlying member no longer opens the prototype to the whole concept.
* ``absorb_test``: ``"ll_min"`` (paper: line 7 as written) or ``"competitive"`` (default): x must also be
  explained better by the candidate perceptual prototype than by its concept's conceptual prototype, a
  likelihood-ratio test of "this variant" against "this concept". On real data more than half of what the
  literal test let the first prototype of a concept absorb belonged to another variant.
* ``covariance_prior``: 0 (paper: maximum likelihood) or, default 10, pseudo-frames per state of a shrinkage
  prior toward the stream's frame-to-frame noise (:mod:`cimodel.learners.estimation`) for every HMM fit and
  update: a one-demonstration exemplar otherwise has near-degenerate covariances.
* ``conceptual_fit``: ``"absorb"`` (paper: the conceptual prototype is updated by over-weighting like the others,
  its state alignment frozen on the demonstration that founded the concept) or ``"refit"`` (default: Baum-Welch on
  its stored sequences whenever what it encodes has grown by ``refit_growth`` = 1.25, absorbing in between).
* ``reabsorb``: False (paper) or True (default): each time concept y stores an exemplar, its older WM exemplars
  are tested again (line 7) against y's current perceptual prototypes and absorbed when they pass.
* ``reservoir``: None (paper: a prototype keeps every sequence it encodes, so ll_min and the time per
  demonstration grow with the stream) or, default 30, a uniform reservoir sample (Vitter's algorithm R) that
  ll_min, refits and merges use; refits and merges weight the stored sequences to stand for all it encodes.
* ``recall``: the models recognition (Sec. IV-D, eqs. 2-3) scores when :meth:`~ConceptLearner.recognize` gets no
  ``using``: ``"prototypes"`` (paper: all LTM prototypes) or ``"prototypes+exemplars"`` (default: also the WM
  exemplars, the paper's Fig. 8a variant). On FSDD with speakers mixed the gap to batch perceptual HMMs is -0.014
  instead of -0.037 (seeds 0-2); it scores twice the HMMs per test sequence there (the paper: about 3x;
  ``benchmarks/recall_cost.py``). ``"perceptual"`` (the perceptual prototypes alone) is the third mode.
* ``conceptual_update``: ``"new_exemplars"`` (the conceptual prototype absorbs x only on line 11, i.e. when x
  becomes an exemplar) or ``"all"`` (also when a perceptual prototype absorbed x on line 8).
* ``distance_source``: ``"generated"`` (eq. 18's x^1 sampled from lambda_1) or ``"training"`` (lambda_1's own
  training sequences).
* ``untried_order`` (only with ``conceptual_prototypes=False``): Alg. 1 line 1 can reach only concepts with an
  LTM prototype, so read literally a prototype-less concept could never be rewarded again and the variant would
  never learn. ``"creation"`` (default): after the LTM-ranked concepts, the untried prototype-less concepts are
  tried in creation order (the LTM holds nothing to rank them by); ``"exemplars"``: they are ranked with the
  LTM ones by their best WM exemplar's likelihood.
* ``split_test``: ``"none"`` (paper: a prototype, once made, is never revisited) or ``"bic"``: a perceptual
  prototype that still stores every demonstration it encodes is tested when it reaches ``split_min`` of them and
  at each x1.5 of growth after that, one HMM against two by BIC (:mod:`cimodel.learners.splitting`); when two
  win, the two halves replace it (and are tested in turn). The reverse test follows: two of the concept's
  perceptual prototypes become one when BIC favours one HMM for both. On the $1 gestures a prototype often holds
  several variants of its concept (a triangle, a rectangle and a circle), which the eq. 19 distances cannot tell
  apart. The test makes the $1 prototypes purer (share pure 0.60-0.69 -> 0.78-0.90) but more numerous, with
  the same accuracy there on average. It costs FSDD with four speakers 0.021 and takes 1.7x the paper's time per
  demonstration (benchmarks/README.md, "A split test").
* ``consolidation``: ``"none"`` (paper: the prototypes stay as the stream left them) or ``"end"``: when a stream
  ends, the fold runners call :meth:`ConceptLearner.consolidate`. It re-clusters the stored sequences of each
  concept's perceptual prototypes at once into the BIC-chosen mixture of HMMs (penalty x
  ``consolidation_penalty``, 1.5 for speech; :mod:`cimodel.learners.consolidation`). 87-100 % of the FSDD
  concepts then end within one prototype of their variants, and the ARI against the variants doubles. FSDD
  accuracy moves -0.013 to +0.041, and its time is 2.1-2.3x the paper's (benchmarks/README.md, "Consolidation when
  the stream ends", "The search's downward pass").
* ``update_mode``: ``"overweight"`` (absorb x into the stored sufficient statistics, the paper's over-weighting
  re-estimation) or ``"retrain"`` (Baum-Welch on all the prototype's sequences).

Each prototype records how many demonstrations it encodes (``n_encoded``) and their learning steps
(``members``, for studies such as the purity of benchmarks/real_data.py).

Line 15 without any perceptual prototype of the rewarded concept (i' is Null) follows lines 10-12.
"""
from __future__ import annotations

import math
from contextlib import contextmanager
from fractions import Fraction
from typing import Any, Callable, ClassVar, Hashable, Iterator, NamedTuple, Sequence

import torch

from cimodel.clustering import plan_clusters
from cimodel.config import LearnerConfig, check_recall_mode
from cimodel.distance import symmetric_distance_matrix
from cimodel.hmm import GaussianHMM, HMMBank, fit_models, validate_sequences
from cimodel.hmm.serialization import atomic_save, load_checked
from cimodel.learners.consolidation import EXTRA_CLUSTERS, mixture_partition, same_partition
from cimodel.learners.estimation import NoiseStatistics, shrink_covariances_
from cimodel.learners.records import StepOutcome, StepRecord
from cimodel.learners.scores import ExemplarScores
from cimodel.learners.splitting import SPLIT_GROWTH, bic_split, merge_delta_bic
from cimodel.memory import (Concept, ConceptMemory, Exemplar, MemoryFileError, ModelRef, Prototype,
                            element_problem, motor_program_problem)
from cimodel.recall import RecallMode, Recognition, Regeneration, best_per_concept, recognize_batch, regenerate

__all__ = ["ConceptLearner", "RankedConcept", "MemoryFileError", "LEARNER_FORMAT", "LEARNER_VERSION"]

LEARNER_FORMAT = "cimodel.learner"
LEARNER_VERSION = 1


class RankedConcept(NamedTuple):
    """One entry of Algorithm 1's line-1 order (eqs. 16-17).

    Attributes:
        concept: the concept id.
        model: its best-scoring model (None for a concept without a scored model, tried after the others).
        log_likelihood: log P(x | model) (``-inf`` when ``model`` is None).
    """

    concept: int
    model: ModelRef | None
    log_likelihood: float


Scores = dict[ModelRef, tuple[int, float]]


def linear_quantile(values: Sequence[float], q: float) -> float:
    """The ``q``-quantile of ``values`` by linear interpolation between order statistics (``torch.quantile``'s
    and numpy's default), without building a tensor: for a prototype's few stored log-likelihoods
    (``ll_min_quantile``) the tensor and the sort kernel cost ten times more. ``a + w (b - a)`` is rounded once (a
    fused multiply-add, from ``b``'s side when ``w >= 0.5``), as ``torch.lerp`` rounds it: the same float as
    ``torch.quantile`` in float64 (``test_linear_quantile_is_torch_quantile``); NaN if a value is NaN."""
    if not values:
        raise ValueError("the quantile of no values")
    if any(math.isnan(v) for v in values):
        return math.nan
    s = sorted(values)
    rank = q * (len(s) - 1)
    lo = int(rank)
    w = rank - lo
    if w == 0:
        return s[lo]
    a, b = s[lo], s[lo + 1]
    if math.isfinite(a) and math.isfinite(b):
        if w < 0.5:
            return float(Fraction(a) + Fraction(w) * Fraction(b - a))
        return float(Fraction(b) - Fraction(b - a) * Fraction(1 - w))
    return a + w * (b - a) if w < 0.5 else b - (b - a) * (1 - w)  # an infinity: the fused form gives the same


class ConceptLearner:
    """Base of :class:`RBCIL` / :class:`EBCIL`: owns :attr:`memory` (WM, LTM, Q, a_y) and :attr:`history`.

    Args:
        config: the settings (a :class:`~cimodel.config.LearnerConfig`, or ``n_features`` as an int; a
            modality's settings: ``modalities.get(name).config()``).
        motor_inverse: optional ``x -> m*`` giving the motor program stored with a new concept (Alg. 1 line 22)
            when ``observe`` gets no action.
        **overrides: settings over ``config``, e.g. ``RBCIL(n_features=2, k_cutoff=0.9)``.

    Raises:
        TypeError: an override names no setting.
        ValueError: a setting is out of range.
    """

    registry: ClassVar[dict[str, type["ConceptLearner"]]] = {}

    def __init_subclass__(cls, **kw: Any) -> None:
        super().__init_subclass__(**kw)
        ConceptLearner.registry[cls.__name__] = cls

    def __init__(self, config: LearnerConfig | int | None = None, *,
                 motor_inverse: Callable[[torch.Tensor], torch.Tensor] | None = None, **overrides: Any) -> None:
        self.config = LearnerConfig.build(config, **overrides)
        self.motor_inverse = motor_inverse
        self.memory = ConceptMemory()
        self.history: list[StepRecord] = []
        self.noise = NoiseStatistics(self.n_features)
        self._seed_counter = 0
        self._bank_cache: tuple[int, str, HMMBank] | None = None
        self._exemplar_scores = ExemplarScores()  # reabsorb's pairs (exemplar, perceptual prototype) scored before
        self._in_step = False  # a learning step is running (steps cannot nest)

    # ------------------------------------------------------------------ small helpers
    @property
    def n_features(self) -> int:
        """Frame dimension D of the demonstrations."""
        return self.config.n_features

    @property
    def dtype(self) -> torch.dtype:
        """dtype of every HMM of the memory."""
        return self.config.torch_dtype

    def _next_seed(self) -> int:
        self._seed_counter += 1
        return (self.config.seed * 1_000_003 + self._seed_counter * 7_919) % (2**31 - 1)

    def max_abs_value(self, n_frames: int) -> float:
        """The largest magnitude a demonstration of ``n_frames`` frames may hold
        (:meth:`LearnerConfig.max_abs_value <cimodel.config.LearnerConfig.max_abs_value>`)."""
        return self.config.max_abs_value(n_frames)

    def validate(self, x: Any, what: str = "observation") -> torch.Tensor:
        """Check one demonstration and return it as a ``[T, n_features]`` tensor of :attr:`dtype` (a copy);
        messages call it ``what`` (e.g. ``"sequence 2"`` for an item of a batch).

        Raises:
            ValueError: not a 2-D tensor, fewer than 2 frames (``config.min_length`` with ``strict`` HMMs),
                another feature dimension, NaN/Inf, values beyond the range of :attr:`dtype`, or values too large
                to be learnt in it (:meth:`max_abs_value`).
        """
        if not isinstance(x, torch.Tensor):
            raise ValueError(f"{what} must be a [T, {self.n_features}] torch.Tensor, got {type(x).__name__}")
        if x.dim() != 2:
            raise ValueError(f"{what} must be [T, {self.n_features}], got shape {tuple(x.shape)}")
        need = self.config.min_length
        if x.shape[0] < need:
            why = (f"a strict left-right HMM of {self.config.n_states} states needs at least {need}"
                   if need > 2 else "a demonstration needs at least 2")
            raise ValueError(f"{what} has {x.shape[0]} frame(s); {why}")
        seq = validate_sequences([x.detach()], self.n_features, dtype=self.dtype, min_length=need,
                                 name=what.replace("{", "{{").replace("}", "}}"))[0]
        problem = self.config.magnitude_problem(seq)
        if problem:
            raise ValueError(f"{what} {problem}; rescale it")
        return seq.clone()

    @contextmanager
    def _step(self) -> Iterator[None]:
        """One learning step as a transaction: if anything raises inside (a teacher hook, an interrupt, a
        numerical failure) the memory, history, RNG counter and scoring cache are put back exactly as they were.
        A step whose new or updated models are not finite is undone and raises ``ValueError``: no NaN is ever
        kept in memory. A step started inside another (a teacher calling ``observe`` on the learner it judges)
        raises ``RuntimeError`` before changing anything, and so undoes the outer step too."""
        if self._in_step:
            raise RuntimeError(f"{type(self).__name__}.observe was called again while a step of the same learner was "
                               "running (e.g. from its teacher): steps cannot nest; that step is undone")
        mem = self.memory
        saved = (mem.checkpoint(), len(self.history), self._seed_counter, self._bank_cache, self.noise.state())
        self._in_step = True

        def undo() -> None:
            mem.restore(saved[0])
            del self.history[saved[1]:]
            self._seed_counter, self._bank_cache = saved[2], saved[3]
            self.noise.restore(saved[4])

        try:
            yield
            for what, el in mem.new_since(saved[0]):
                problem = element_problem(el, self.config, sequences=False)  # they were validated on the way in
                if problem:
                    raise ValueError(f"learning this demonstration made {what} invalid ({problem}); the values may "
                                     "be too large or degenerate for the HMMs; nothing was learnt")
        except torch.linalg.LinAlgError as exc:
            undo()
            raise ValueError(f"learning this demonstration failed numerically ({str(exc).splitlines()[0]}); "
                             "nothing was learnt") from exc
        except BaseException:
            undo()
            raise
        finally:
            self._in_step = False

    def _validate_action(self, a: Any, what: str) -> torch.Tensor:
        """A copy of motor program ``a`` (:func:`~cimodel.memory.motor_program_problem`), else ``ValueError``."""
        problem = motor_program_problem(a)
        if problem:
            raise ValueError(f"{what} {problem}")
        return a.detach().clone()

    def _new_hmm(self) -> GaussianHMM:
        return GaussianHMM(**self.config.hmm_kwargs(), seed=self._next_seed())

    def _fit_groups(self, groups: Sequence[Sequence[torch.Tensor]],
                    weights: Sequence[Sequence[float] | None] | None = None, *,
                    start: Sequence[GaussianHMM] | None = None, n_iter: int | None = None,
                    exemplars: Sequence[int] = ()) -> list[GaussianHMM]:
        """Train one fresh HMM per group of sequences in ONE batched ``fit_models`` call (Baum-Welch), each
        sequence with its weight (default 1), covariances then shrunk toward the noise prior. ``start``: begin each
        fit from a copy of that model's parameters instead (a warm start; the models given are not changed).
        ``n_iter``: at most this many Baum-Welch iterations (default: the config's). ``exemplars``: the indices
        of the groups that are New_W exemplars (one demonstration each), fitted with at most
        ``exemplar_n_iter`` iterations when that is set."""
        if not groups:
            return []
        if start is not None and len(start) != len(groups):
            raise ValueError(f"{len(start)} start models for {len(groups)} groups")
        models = [self._new_hmm() for _ in groups] if start is None else [m.clone() for m in start]
        cap = self.config.exemplar_n_iter
        if cap is not None:
            for i in exemplars:  # each model stops at its own n_iter within the batch
                models[i].n_iter = min(models[i].n_iter, cap)
        fitted = list(fit_models(models, [list(g) for g in groups], None if weights is None else list(weights),
                                 n_iter=n_iter, init=start is None))
        return [self._shrink(m) for m in fitted]

    def _perceive(self, x: torch.Tensor) -> None:
        """Add a validated demonstration to the noise statistics behind ``covariance_prior``."""
        self.noise.perceive(x)

    def _shrink(self, model: GaussianHMM) -> GaussianHMM:
        """``covariance_prior``: shrink the model's covariances toward the stream's noise (estimation.py)."""
        tau = float(self.config.covariance_prior)
        if tau <= 0:
            return model
        return shrink_covariances_(model, tau, self.noise.covariance(self.config.min_covar))

    def _encode(self, p: Prototype, seqs: Sequence[torch.Tensor], steps: Sequence[int]) -> None:
        """Record that ``p`` now encodes ``seqs`` (learning steps ``steps``): keep them all, or a uniform
        reservoir sample of ``reservoir`` sequences (Vitter's algorithm R, seeded by the learner)."""
        cap = self.config.reservoir
        for s in seqs:
            p.n_encoded += 1
            if cap is None or len(p.sequences) < cap:
                p.sequences.append(s)
            else:
                g = torch.Generator().manual_seed(self._next_seed())
                j = int(torch.randint(p.n_encoded, (1,), generator=g))
                if j < cap:
                    p.sequences[j] = s
        p.members.extend(int(t) for t in steps)

    def _weights(self, p: Prototype) -> list[float]:
        """Per-sequence weights that make ``p``'s stored sequences stand for all it encodes."""
        return [p.n_encoded / len(p.sequences)] * len(p.sequences)

    def _ll_value(self, ll: float, length: int) -> float:
        return ll / length if self.config.ll_min_mode == "per_frame" else ll

    def _refresh_ll_min(self, protos: Sequence[Prototype]) -> None:
        """ll_min = min (or the ``ll_min_quantile``) log-likelihood of each prototype's own (stored) sequences,
        one bank call for all of them."""
        protos = [p for p in protos if p.kind == "perceptual"]
        if not protos:
            return
        flat, owner = [], []
        for k, p in enumerate(protos):
            flat.extend(p.sequences)
            owner.extend([k] * len(p.sequences))
        with torch.no_grad():
            if len(protos) == 1:
                ll = protos[0].model.log_likelihood(flat).to(torch.float64).unsqueeze(1)
            else:
                ll = HMMBank([p.model for p in protos]).log_likelihood(flat).to(torch.float64)
        vals: list[list[float]] = [[] for _ in protos]
        for r, (k, s) in enumerate(zip(owner, flat)):
            vals[k].append(self._ll_value(float(ll[r, k]), int(s.shape[0])))
        q = float(self.config.ll_min_quantile)
        for p, v in zip(protos, vals):
            p.ll_min = min(v) if q == 0 else linear_quantile(v, q)

    def _refits(self, p: Prototype, n_before: int) -> bool:
        """Whether the update of ``p`` that took it from ``n_before`` to ``p.n_encoded`` demonstrations is a
        Baum-Welch refit (``update_mode="retrain"``; ``conceptual_fit="refit"`` on its growth schedule)."""
        c = self.config
        if c.update_mode == "retrain":
            return True
        if p.kind != "conceptual" or c.conceptual_fit != "refit":
            return False
        due = 1  # the schedule 1, 2, 3, ... each next point max(t + 1, ceil(t * refit_growth))
        while due <= n_before:
            due = max(due + 1, math.ceil(due * c.refit_growth))
        return due <= p.n_encoded

    def _update(self, updates: Sequence[tuple[Prototype, list[torch.Tensor], list[int]]],
                new_groups: Sequence[tuple[list[torch.Tensor], list[float] | None]] = (), *,
                exemplars: bool = False) -> list[GaussianHMM]:
        """Update prototypes with new sequences (and their learning steps): over-weighting absorb, or Baum-Welch
        refits on the stored sequences (weighted to stand for all the prototype encodes); the refits and the
        fresh models of ``new_groups`` (sequences, weights; ``exemplars``: New_W exemplars) are fitted in ONE
        batched call, whose new models are returned."""
        pending = []
        for p, seqs, steps in updates:
            n_before = p.n_encoded
            self._encode(p, seqs, steps)
            if self._refits(p, n_before):
                pending.append(p)
            else:  # into a copy (a failed step restores the old model), then shrunk toward the noise prior
                p.model = self._shrink(p.model.clone().absorb(list(seqs)))
        models = self._fit_groups([p.sequences for p in pending] + [g for g, _ in new_groups],
                                  [self._weights(p) for p in pending] + [w for _, w in new_groups],
                                  exemplars=range(len(pending), len(pending) + len(new_groups)) if exemplars else ())
        for p, m in zip(pending, models):
            p.model = m
        if updates:
            self._refresh_ll_min([p for p, _, _ in updates])
            self.memory.touch()
        return models[len(pending):]

    # ------------------------------------------------------------------ scoring (one bank call)
    def _scored_refs(self) -> list[tuple[ModelRef, int, Any]]:
        """Models line 1 ranks concepts by: all LTM prototypes, plus (variant, ``untried_order="exemplars"``)
        the WM exemplars of concepts without any prototype."""
        out = [(p.ref, p.concept, p.model) for p in sorted(self.memory.ltm, key=lambda p: p.id)]
        if not self.config.conceptual_prototypes and self.config.untried_order == "exemplars":
            with_proto = {p.concept for p in self.memory.ltm}
            out += [(e.ref, e.concept, e.model) for e in sorted(self.memory.wm, key=lambda e: e.id)
                    if e.concept not in with_proto]
        return out

    def _score(self, x: torch.Tensor) -> Scores:
        """ref -> (concept, log P(x|lambda)) for the line-1 models, in ONE HMMBank call (bank cached)."""
        refs = self._scored_refs()
        if not refs:
            return {}
        key = (self.memory.version, "line1")
        if self._bank_cache is not None and self._bank_cache[:2] == key:
            bank = self._bank_cache[2]
        else:
            bank = HMMBank([r[2] for r in refs])
            self._bank_cache = (*key, bank)
        with torch.no_grad():
            ll = bank.log_likelihood([x]).to(torch.float64)[0].tolist()
        if self.config.reabsorb:
            self._exemplar_scores.line1(x, [r[0].id for r in refs], [r[2] for r in refs], ll)
        return {r[0]: (r[1], v) for r, v in zip(refs, ll)}

    def _ranking(self, scores: Scores) -> list[RankedConcept]:
        """Concepts in the order Alg. 1 line 1 (repeated via line 19) tries them: by their best model's
        log-likelihood (eq. 2; ties: lower concept id); then prototype-less concepts in creation order (variant)."""
        ranking: list[RankedConcept] = []
        if scores:
            refs = list(scores)
            concepts = sorted({y for y, _ in scores.values()})
            col = {y: k for k, y in enumerate(concepts)}
            ll = torch.tensor([[v for _, v in scores.values()]], dtype=torch.float64)
            values, best = best_per_concept(ll, torch.tensor([col[y] for y, _ in scores.values()]), len(concepts))
            ranked = sorted(((float(values[0, k]), y, refs[int(best[0, k])]) for y, k in col.items()),
                            key=lambda t: (-t[0], t[1]))
            ranking = [RankedConcept(y, ref, v) for v, y, ref in ranked]
        scored = {r.concept for r in ranking}
        ranking += [RankedConcept(y, None, float("-inf")) for y in sorted(self.memory.concepts) if y not in scored]
        return ranking

    def _line1(self, x: torch.Tensor) -> tuple[Scores, list[RankedConcept]]:
        """Scores of the line-1 models and the line-1 order for a validated ``x``."""
        scores = self._score(x)
        return scores, self._ranking(scores)

    def rank_concepts(self, x: torch.Tensor) -> list[RankedConcept]:
        """Algorithm 1 line 1: the concepts in the order the learner would perform them for demonstration ``x``.

        Every concept of the memory appears once: first those with a scored model, by their best model's
        log-likelihood (eqs. 16-17; ties: lower concept id), then the others in creation order. Nothing is
        learnt. Lines 3-5 and 19 perform them in this order until the teacher rewards one.

        Raises:
            ValueError: ``x`` is not a valid demonstration (see :meth:`validate`).
        """
        return self._line1(self.validate(x))[1]

    # ------------------------------------------------------------------ Algorithm 1 pieces
    def _new_concept(self, x: torch.Tensor, motor: torch.Tensor, step: int, label: Hashable = None) -> int:
        """Lines 22-24: New_W(x), New_L(lambda_e) as conceptual prototype, New_C, a_y = m*."""
        mem = self.memory
        self._perceive(x)
        model = self._fit_groups([[x]], exemplars=[0])[0]
        y = mem.new_concept_id()
        mem.concepts[y] = Concept(y, motor, label, step)
        mem.wm.add(Exemplar(mem.new_model_id(), y, model, x, step))
        if self.config.conceptual_prototypes:
            mem.ltm.add(Prototype(mem.new_model_id(), y, "conceptual", model.clone(), [x], None, step, members=[step]))
        mem.touch()
        return y

    def _learn(self, x: torch.Tensor, y: int, winner: ModelRef | None, scores: Scores, step: int) -> StepOutcome:
        """Lines 6-17 for the rewarded (RBCIL) or recognised-effect (EBCIL) concept y.

        The candidate is the winner if perceptual (line 6), else (line 15) y's best perceptual prototype; it
        absorbs x if :meth:`_absorbs` says so.
        """
        mem = self.memory
        self._perceive(x)
        if self.config.split_test == "none":
            return self._absorb_or_store(x, y, winner, scores, step)
        sizes_before = {p.id: p.n_encoded for p in mem.ltm.perceptual(y)}
        out = self._absorb_or_store(x, y, winner, scores, step)
        out.split += self._split_prototypes(y, sizes_before, step)
        if out.split or out.created or out.merged:
            out.merged += self._merge_prototypes(y, sizes_before)
        return out

    def _absorb_or_store(self, x: torch.Tensor, y: int, winner: ModelRef | None, scores: Scores,
                         step: int) -> StepOutcome:
        """Lines 6-17 proper (see :meth:`_learn`)."""
        mem = self.memory
        cand: Prototype | None = None
        if winner is not None and winner.kind == "perceptual":
            cand = mem.ltm[winner.id]
        else:
            percs = [(ll, ref) for ref, (c, ll) in scores.items() if c == y and ref.kind == "perceptual"]
            if percs:
                cand = mem.ltm[max(percs, key=lambda t: (t[0], -t[1].id))[1].id]
        conceptual = mem.ltm.conceptual(y) if self.config.conceptual_prototypes else None
        if cand is not None:
            ll_conc = None if conceptual is None else scores.get(conceptual.ref, (y, None))[1]
            if self._absorbs(cand, scores[cand.ref][1], ll_conc, int(x.shape[0])):  # line 7
                updates = [(cand, [x], [step])]  # line 8
                if conceptual is not None and self.config.conceptual_update == "all":
                    updates.append((conceptual, [x], [step]))
                self._update(updates)
                return StepOutcome("absorbed")
        # lines 10-12: New_W(x) and the conceptual prototype's update in one batched fit
        exemplar = self._update([] if conceptual is None else [(conceptual, [x], [step])], [([x], None)],
                                exemplars=True)[0]
        mem.wm.add(Exemplar(mem.new_model_id(), y, exemplar, x, step))
        mem.touch()
        return self._try_clustering(y, step)

    def _absorbs(self, cand: Prototype, ll: float, ll_conceptual: float | None, length: int) -> bool:
        """Line 7: log P(x|cand) >= ll_min (raw or per frame); with ``absorb_test="competitive"`` x must also be
        explained better by ``cand`` than by its concept's conceptual prototype (``ll_conceptual``, when the
        concept has one): a likelihood-ratio test of "this variant" against "this concept"."""
        if cand.ll_min is None or self._ll_value(ll, length) < cand.ll_min:
            return False
        return not (self.config.absorb_test == "competitive" and ll_conceptual is not None and ll_conceptual > ll)

    def _reabsorb(self, y: int) -> int:
        """``reabsorb``: lines 7-8 again for concept y's WM exemplars against its current perceptual prototypes
        (each to its best one, the same test as line 7); returns how many left WM. The pairs scored before are
        not scored again (:class:`~cimodel.learners.scores.ExemplarScores`), and the conceptual prototype (the
        competitive test) only for the exemplars that clear ll_min."""
        mem = self.memory
        percs = sorted(mem.ltm.perceptual(y), key=lambda p: p.id)
        exemplars = sorted(mem.wm.of_concept(y), key=lambda e: e.id)
        if not percs or not exemplars:
            return 0
        self._exemplar_scores.forget(e.id for e in mem.wm)
        ll = self._exemplar_scores.matrix(exemplars, percs)
        best = [(e, percs[k], float(ll[i, k])) for i, (e, k) in enumerate(zip(exemplars, torch.argmax(ll, 1).tolist()))]
        passing = [(e, p, v) for e, p, v in best if self._absorbs(p, v, None, int(e.sequence.shape[0]))]
        conceptual = mem.ltm.conceptual(y) if self.config.conceptual_prototypes else None
        ll_conc: list[float | None] = [None] * len(passing)
        if conceptual is not None and passing:
            with torch.no_grad():
                ll_conc = HMMBank([conceptual.model]).log_likelihood(
                    [e.sequence for e, _, _ in passing]).to(torch.float64)[:, 0].tolist()
        moves: dict[int, tuple[Prototype, list[Exemplar]]] = {}
        for (e, p, v), lc in zip(passing, ll_conc):
            if self._absorbs(p, v, lc, int(e.sequence.shape[0])):
                moves.setdefault(p.id, (p, []))[1].append(e)
        for p, es in moves.values():
            for e in es:
                mem.wm.remove(e.id)
        if moves:
            self._update([(p, [e.sequence for e in es], [e.step for e in es]) for p, es in moves.values()])
        return sum(len(es) for _, es in moves.values())

    def _try_clustering(self, y: int, step: int) -> StepOutcome:
        """Try_Clustering(q_y): if y has more than Num_th exemplars, complete-link cluster its exemplars and
        perceptual prototypes (eqs. 18-20) and make / update / merge perceptual prototypes."""
        mem, c = self.memory, self.config
        res = StepOutcome("exemplar")
        if c.reabsorb:  # every time an exemplar is stored, whatever the number of exemplars
            res.consumed += self._reabsorb(y)
        exemplars = sorted(mem.wm.of_concept(y), key=lambda e: e.id)
        if len(exemplars) <= c.num_th:
            return res
        protos = sorted(mem.ltm.perceptual(y), key=lambda p: p.id)
        elements: list[Exemplar | Prototype] = [*exemplars, *protos]
        seqs = [el.sequences for el in elements]
        length = c.distance_length or max(2, int(round(
            sum(sum(int(s.shape[0]) for s in g) / len(g) for g in seqs) / len(seqs))))
        gen = torch.Generator().manual_seed(self._next_seed())
        dist = symmetric_distance_matrix([el.model for el in elements], source=c.distance_source,
                                         n_samples=c.n_distance_samples, length=length, generator=gen,
                                         sequences=seqs)
        plan = plan_clusters(dist, [isinstance(el, Prototype) for el in elements], c.k_cutoff,
                             c.min_cluster_exemplars)
        res.clustered = True
        new_groups: list[tuple[list[torch.Tensor], list[float], int, list[int]]] = []  # seqs, weights, n, steps
        updates: list[tuple[Prototype, list[torch.Tensor], list[int]]] = []
        for cl in plan.qualifying:
            ex = [elements[i] for i in cl.exemplars]
            ex_seqs, ex_steps = [e.sequence for e in ex], [e.step for e in ex]
            if cl.action == "new":
                new_groups.append((ex_seqs, [1.0] * len(ex), len(ex), ex_steps))
                res.created += 1
            elif cl.action == "update":
                updates.append((elements[cl.prototypes[0]], ex_seqs, ex_steps))
                res.updated += 1
            else:  # merge: New_L over all the cluster's elements, the old prototypes leave LTM
                olds = [elements[i] for i in cl.prototypes]
                new_groups.append(([s for p in olds for s in p.sequences] + ex_seqs,
                                   [w for p in olds for w in self._weights(p)] + [1.0] * len(ex),
                                   sum(p.n_encoded for p in olds) + len(ex),
                                   [t for p in olds for t in p.members] + ex_steps))
                for p in olds:
                    mem.ltm.remove(p.id)
                res.merged += 1
            for e in ex:
                mem.wm.remove(e.id)
                res.consumed += 1
        # every refit and new prototype of this clustering in one batched fit_models call
        new_models = self._update(updates, [(g[0], g[1]) for g in new_groups])
        touched = []
        for (seqs, _w, n, steps), m in zip(new_groups, new_models):
            p = Prototype(mem.new_model_id(), y, "perceptual", m, step=step)
            self._encode_all(p, seqs, n, steps)
            mem.ltm.add(p)
            touched.append(p)
        self._refresh_ll_min(touched)
        mem.touch()
        return res

    def _split_due(self, p: Prototype, n_before: int) -> bool:
        """Whether ``split_test`` tests ``p`` after it grew from ``n_before`` to ``p.n_encoded`` demonstrations:
        it still stores all of them (so each member's half is known) and crossed a point of the schedule
        ``split_min``, x:data:`~cimodel.learners.splitting.SPLIT_GROWTH`, ..."""
        c = self.config
        if c.split_test == "none" or p.kind != "perceptual" or not _stores_all(p):
            return False
        due = c.split_min
        while due <= n_before:
            due = max(due + 1, math.ceil(due * SPLIT_GROWTH))
        return due <= p.n_encoded

    def _split_prototypes(self, y: int, sizes_before: dict[int, int], step: int) -> int:
        """``split_test``: concept y's perceptual prototypes that are due (:meth:`_split_due`) are tested, one HMM
        against two (:func:`~cimodel.learners.splitting.bic_split`); a prototype that loses is replaced by its two
        halves, new prototypes with the halves' HMMs, sequences and members, which are tested in turn. Returns
        how many prototypes were split."""
        mem = self.memory
        queue = [p for p in sorted(mem.ltm.perceptual(y), key=lambda p: p.id)
                 if self._split_due(p, sizes_before.get(p.id, 0))]
        n_split = 0
        while queue:
            p = queue.pop(0)
            res = bic_split(p.sequences, self._fit_groups, self._next_seed(), self.config.min_cluster_exemplars)
            if res is None or not res.delta_bic > 0:
                continue
            mem.ltm.remove(p.id)
            halves = []
            for k, model in enumerate(res.models):
                idx = [i for i, lab in enumerate(res.labels) if lab == k]
                half = Prototype(mem.new_model_id(), y, "perceptual", model, step=step)
                self._encode_all(half, [p.sequences[i] for i in idx], len(idx), [p.members[i] for i in idx])
                mem.ltm.add(half)
                halves.append(half)
            self._refresh_ll_min(halves)
            queue.extend(h for h in halves if self._split_due(h, 0))
            n_split += 1
        if n_split:
            mem.touch()
        return n_split

    def _merge_prototypes(self, y: int, sizes_before: dict[int, int]) -> int:
        """``split_test``: merges two of concept y's perceptual prototypes while BIC favours one HMM over the two
        (:func:`~cimodel.learners.splitting.merge_delta_bic`, the best pair first, the candidate pairs fitted in one
        batched call), so that two prototypes of one variant become one: the reverse of the split test. A pair
        needs one prototype made or changed in this step (not in ``sizes_before`` with its size), and both must
        still store all they encode, within the reservoir. Returns how many merges."""
        mem, c = self.memory, self.config
        if c.split_test == "none":
            return 0
        fresh = {p.id for p in mem.ltm.perceptual(y) if sizes_before.get(p.id) != p.n_encoded}
        merges = 0
        while True:
            percs = [p for p in sorted(mem.ltm.perceptual(y), key=lambda p: p.id) if _stores_all(p)]
            pairs = [(a, b) for i, a in enumerate(percs) for b in percs[i + 1:] if (a.id in fresh or b.id in fresh)
                     and (c.reservoir is None or a.n_encoded + b.n_encoded <= c.reservoir)]
            if not pairs:
                return merges
            fitted = self._fit_groups([a.sequences + b.sequences for a, b in pairs])
            gains = [(merge_delta_bic([a.sequences, b.sequences], [a.model, b.model], m), k)
                     for k, ((a, b), m) in enumerate(zip(pairs, fitted))]
            gain, k = max(gains)
            if not gain > 0:
                return merges
            (a, b), m = pairs[k], fitted[k]
            mem.ltm.remove(a.id)
            mem.ltm.remove(b.id)
            p = Prototype(mem.new_model_id(), y, "perceptual", m, step=max(a.step, b.step))
            self._encode_all(p, a.sequences + b.sequences, a.n_encoded + b.n_encoded, a.members + b.members)
            mem.ltm.add(p)
            self._refresh_ll_min([p])
            mem.touch()  # every change bumps the version that keys the scoring banks
            fresh.add(p.id)
            merges += 1

    def consolidate(self) -> dict[int, tuple[int, int]]:
        """Consolidation (:mod:`cimodel.learners.consolidation`; ``LearnerConfig.consolidation="end"`` has the fold
        runners call it when a stream ends): the sequences stored by each concept's perceptual prototypes are
        re-clustered at once into the mixture of HMMs that BIC prefers (penalty ``consolidation_penalty``, k up to
        the concept's prototypes + 2, clusters of ``min_cluster_exemplars`` or more), and the prototypes are
        replaced by its clusters when the partition changes. Prototypes that no longer store every demonstration
        they encode (over ``reservoir``) are left as they are. One transaction: if anything fails, the memory is
        unchanged.

        Returns:
            ``{concept id: (perceptual prototypes re-clustered, prototypes made)}`` for each concept it changed.
        """
        changed: dict[int, tuple[int, int]] = {}
        mem, c = self.memory, self.config
        with self._step():
            for y in sorted({p.concept for p in mem.ltm.perceptual()}):
                protos = [p for p in sorted(mem.ltm.perceptual(y), key=lambda p: p.id) if _stores_all(p)]
                seqs = [s for p in protos for s in p.sequences]
                members = [t for p in protos for t in p.members]
                current = [j for j, p in enumerate(protos) for _ in p.sequences]
                if len(seqs) < 2 * c.min_cluster_exemplars:
                    continue
                res = mixture_partition(seqs, self._fit_groups, self._next_seed(), k_max=len(protos) + EXTRA_CLUSTERS,
                                        penalty=c.consolidation_penalty, min_size=c.min_cluster_exemplars,
                                        current=current)
                if res is None or same_partition(res.labels, current):
                    continue
                for p in protos:
                    mem.ltm.remove(p.id)
                made = []
                for k, model in enumerate(res.models):
                    idx = sorted((i for i, lab in enumerate(res.labels) if lab == k), key=lambda i: members[i])
                    q = Prototype(mem.new_model_id(), y, "perceptual", model, step=max(members[i] for i in idx))
                    self._encode_all(q, [seqs[i] for i in idx], len(idx), [members[i] for i in idx])
                    mem.ltm.add(q)
                    made.append(q)
                self._refresh_ll_min(made)
                changed[y] = (len(protos), len(made))
            if changed:
                mem.touch()  # the version that keys the scoring banks
        return changed

    def _encode_all(self, p: Prototype, seqs: Sequence[torch.Tensor], n: int, steps: Sequence[int]) -> None:
        """A new prototype encoding ``n`` demonstrations, ``seqs`` those that stand for them (a merge's
        stored sequences may be fewer than it encodes): keeps them within the reservoir."""
        cap = self.config.reservoir
        keep = list(seqs)
        if cap is not None and len(keep) > cap:
            g = torch.Generator().manual_seed(self._next_seed())
            keep = [keep[i] for i in sorted(torch.randperm(len(keep), generator=g)[:cap].tolist())]
        p.sequences = keep
        p.n_encoded = int(n)
        p.members = [int(t) for t in steps]

    def _record(self, step: int, y: int, created: bool, first_reward: int, tried: list[int],
                winner: ModelRef | None, out: StepOutcome) -> StepRecord:
        mem = self.memory
        rec = StepRecord(
            step=step, concept=y, created_concept=created, first_reward=int(first_reward), n_tries=len(tried),
            branch=out.branch, wm_size=mem.wm_size, ltm_size=mem.ltm_size,
            n_concepts=mem.n_concepts, n_perceptual=mem.n_perceptual,
            prototypes_created=out.created, prototypes_updated=out.updated,
            prototypes_merged=out.merged, prototypes_split=out.split, exemplars_consumed=out.consumed,
            clustered=out.clustered,
            winning_model=None if winner is None else f"{winner.kind}:{winner.id}", tried=list(tried))
        self.history.append(rec)
        return rec

    def _motor_program(self, x: torch.Tensor, action: torch.Tensor | None) -> torch.Tensor:
        """Line 22: m* given, else motor_inverse(x), else x itself."""
        if action is not None:
            return action
        if self.motor_inverse is not None:
            return self._validate_action(self.motor_inverse(x.clone()), "motor_inverse(x)")
        return x.clone()

    # ------------------------------------------------------------------ recall (Sec. IV-D)
    def recall_mode(self, using: RecallMode | None = None) -> RecallMode:
        """``using``, or the learner's setting :attr:`LearnerConfig.recall` when it is None.

        Raises:
            ValueError: an unknown mode.
        """
        return check_recall_mode(self.config.recall if using is None else using)

    def recognize(self, x: torch.Tensor, using: RecallMode | None = None) -> Recognition:
        """Eqs. 2-3 for one ``[T, D]`` sequence.

        Args:
            x: the demonstration.
            using: the models that recognise: ``"prototypes"`` (all LTM prototypes, the paper's choice),
                ``"perceptual"`` or ``"prototypes+exemplars"`` (LTM prototypes and WM exemplars); None (default):
                the learner's setting ``config.recall`` (``"prototypes+exemplars"`` unless configured otherwise,
                ``"prototypes"`` in :meth:`LearnerConfig.paper`).
        """
        mode = self.recall_mode(using)
        return recognize_batch(self.memory, [self.validate(x)], using=mode)[0]

    def recognize_batch(self, sequences: Sequence[torch.Tensor], using: RecallMode | None = None) -> list[Recognition]:
        """Eqs. 2-3 for many sequences with ONE batched HMMBank call; ``using`` as in :meth:`recognize` (None:
        ``config.recall``)."""
        mode = self.recall_mode(using)
        if isinstance(sequences, torch.Tensor) and sequences.dim() == 2:
            raise ValueError("recognize_batch expects a list of [T, D] sequences; use recognize() for one")
        seqs = [self.validate(s, f"sequence {i}") for i, s in enumerate(sequences)]
        if not seqs:
            return []
        return recognize_batch(self.memory, seqs, using=mode)

    def regenerate(self, target: int | Recognition, length: int | None = None) -> Regeneration:
        """Sec. IV-D: generalised trajectory of the winning perceptual prototype, else the motor program a_y."""
        return regenerate(self.memory, target, length)

    # ------------------------------------------------------------------ persistence
    def _extra_state(self) -> dict[str, Any]:
        return {}

    def _load_extra_state(self, state: dict[str, Any]) -> None:
        pass

    def save(self, path: str) -> None:
        """Save config, whole memory, history and RNG counters (tensors + primitives, versioned), atomically:
        a save that fails half-way leaves an existing file at ``path`` unchanged."""
        payload = {
            "format": LEARNER_FORMAT, "version": LEARNER_VERSION, "class": type(self).__name__,
            "config": self.config.to_dict(), "memory": self.memory.to_dict(), "seed_counter": self._seed_counter,
            "history": [r.to_dict() for r in self.history], "extra": self._extra_state(),
            "noise": self.noise.to_dict(),
        }
        atomic_save(payload, path)

    @classmethod
    def load(cls, path: str, motor_inverse: Callable | None = None, **kwargs: Any) -> "ConceptLearner":
        """Load a learner saved by :meth:`save` through the one checked loader (``torch.load(weights_only=True)``).

        Args:
            path: the file (or a binary file object).
            motor_inverse: as in the constructor (functions are not stored).
            **kwargs: other constructor arguments that are not stored (e.g. EBCIL's ``effect_recognizer``).

        Raises:
            MemoryFileError: a corrupt, truncated, foreign or newer file, or malformed contents.
        """
        payload = load_checked(path, format=LEARNER_FORMAT, version=LEARNER_VERSION, what="learner memory",
                               error=MemoryFileError)
        name = payload.get("class")
        klass = ConceptLearner.registry.get(name) if isinstance(name, str) else None
        if klass is None or not issubclass(klass, cls):
            raise MemoryFileError(f"{path!r} holds a {name!r} learner, not a {cls.__name__}")
        try:
            config = LearnerConfig(**dict(payload["config"]))
            learner = klass(config, motor_inverse=motor_inverse, **kwargs)
            learner.memory = ConceptMemory.from_dict(payload["memory"], config)
            learner._seed_counter = payload["seed_counter"]
            if isinstance(learner._seed_counter, bool) or not isinstance(learner._seed_counter, int) \
                    or learner._seed_counter < 0:
                raise ValueError(f"seed_counter {learner._seed_counter!r} is not an int >= 0")
            learner.history = [StepRecord.from_dict(d) for d in payload["history"]]
            _check_history(learner.history, learner.memory)
            if "noise" in payload:
                learner.noise = NoiseStatistics.from_dict(payload["noise"], learner.n_features)
            learner._load_extra_state(payload["extra"])
        except MemoryFileError as exc:
            raise MemoryFileError(f"{path!r}: {exc}") from None
        except (KeyError, TypeError, ValueError) as exc:
            raise MemoryFileError(f"{path!r}: malformed learner payload: {exc}") from exc
        return learner


def _stores_all(p: Prototype) -> bool:
    """Whether ``p`` still stores every demonstration it encodes (in step order), so that a split can say which
    members each half holds (``split_test``)."""
    return len(p.sequences) == p.n_encoded == len(p.members)


def _check_history(history: list[StepRecord], memory: ConceptMemory) -> None:
    """Raise ``ValueError`` unless the records are steps 0, 1, 2, ... naming concepts of ``memory``, and every
    exemplar and prototype was made at one of those steps (a history cut short is refused)."""
    late = [el for el in (*memory.wm, *memory.ltm) if el.step >= len(history)]
    if late:
        raise ValueError(f"model {late[0].id} was made at step {late[0].step}, but the history holds {len(history)} "
                         "steps (cut short?)")
    for k, rec in enumerate(history):
        if rec.step != k:
            raise ValueError(f"history record {k} has step {rec.step}")
        unknown = sorted({rec.concept, *rec.tried} - set(memory.concepts))
        if unknown:
            raise ValueError(f"history record {k} names unknown concept(s) {unknown}")
