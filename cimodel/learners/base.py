"""Shared machinery of RBCIL and EBCIL (Sec. IV-B/C): New_W, New_L, New_C, the absorb-or-store step
(Alg. 1 lines 6-17), Try_Clustering, recall, and save/load of the whole memory.

All settings are one :class:`~cimodel.config.LearnerConfig`. Options for the points the paper leaves open (the
first value is the paper's literal reading, the default):

* ``ll_min_mode``: ``"raw"`` log P(x|lambda) compared with the raw minimum over the prototype's sequences, or
  ``"per_frame"`` (both divided by their length).
* ``conceptual_update``: ``"new_exemplars"`` (the conceptual prototype absorbs x only on line 11, i.e. when x
  becomes an exemplar) or ``"all"`` (also when a perceptual prototype absorbed x on line 8).
* ``distance_source``: ``"generated"`` (eq. 18's x^1 sampled from lambda_1) or ``"training"`` (lambda_1's own
  training sequences).
* ``untried_order`` (only with ``conceptual_prototypes=False``): Alg. 1 line 1 can reach only concepts with an
  LTM prototype, so read literally a prototype-less concept could never be rewarded again and the variant would
  never learn. ``"creation"`` (default): after the LTM-ranked concepts, the untried prototype-less concepts are
  tried in creation order (the LTM holds nothing to rank them by); ``"exemplars"``: they are ranked with the
  LTM ones by their best WM exemplar's likelihood.
* ``update_mode``: ``"overweight"`` (absorb x into the stored sufficient statistics, the paper's over-weighting
  re-estimation) or ``"retrain"`` (Baum-Welch on all the prototype's sequences).

Line 15 without any perceptual prototype of the rewarded concept (i' is Null) follows lines 10-12.
"""
from __future__ import annotations

import math
from contextlib import contextmanager
from typing import Any, Callable, ClassVar, Hashable, Iterator, NamedTuple, Sequence

import torch

from cimodel.clustering import plan_clusters
from cimodel.config import LearnerConfig
from cimodel.distance import symmetric_distance_matrix
from cimodel.hmm import GaussianHMM, HMMBank, fit_models, validate_sequences
from cimodel.hmm.serialization import atomic_save, load_checked
from cimodel.learners.records import StepOutcome, StepRecord
from cimodel.memory import (Concept, ConceptMemory, Exemplar, MemoryFileError, ModelRef, Prototype,
                            element_problem)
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
        self._seed_counter = 0
        self._bank_cache: tuple[int, str, HMMBank] | None = None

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
        """The largest magnitude a demonstration of ``n_frames`` frames may hold: its squares, summed over all
        frames and features, must stay representable in :attr:`dtype` (the Gaussian densities need them)."""
        return math.sqrt(torch.finfo(self.dtype).max / (max(1, n_frames) * self.n_features))

    def validate(self, x: Any) -> torch.Tensor:
        """Check one demonstration and return it as a ``[T, n_features]`` tensor of :attr:`dtype` (a copy).

        Raises:
            ValueError: not a 2-D tensor, fewer than 2 frames, another feature dimension, NaN/Inf, or values too
                large to be learnt in :attr:`dtype` (:meth:`max_abs_value`).
        """
        if not isinstance(x, torch.Tensor):
            raise ValueError(f"observation must be a [T, {self.n_features}] torch.Tensor, got {type(x).__name__}")
        if x.dim() != 2:
            raise ValueError(f"observation must be [T, {self.n_features}], got shape {tuple(x.shape)}")
        if x.shape[0] < 2:
            raise ValueError(f"observation has {x.shape[0]} frame(s); a demonstration needs at least 2")
        seq = validate_sequences([x.detach()], self.n_features, dtype=self.dtype, min_length=2)[0]
        largest, limit = float(seq.abs().max()), self.max_abs_value(int(seq.shape[0]))
        if largest > limit:
            raise ValueError(f"observation values up to {largest:.3g} are too large to be learnt in "
                             f"{self.config.dtype} (the limit for {seq.shape[0]} frames is {limit:.3g}); rescale it")
        return seq.clone()

    @contextmanager
    def _step(self) -> Iterator[None]:
        """One learning step as a transaction: if anything raises inside (a teacher hook, an interrupt, a
        numerical failure) the memory, history, RNG counter and scoring cache are put back exactly as they were.
        A step whose new or updated models are not finite is undone and raises ``ValueError``: no NaN is ever
        kept in memory."""
        mem = self.memory
        saved = (mem.checkpoint(), len(self.history), self._seed_counter, self._bank_cache)

        def undo() -> None:
            mem.restore(saved[0])
            del self.history[saved[1]:]
            self._seed_counter, self._bank_cache = saved[2], saved[3]

        try:
            yield
            for what, el in mem.new_since(saved[0]):
                problem = element_problem(el, self.config)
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

    def _validate_action(self, a: Any, what: str) -> torch.Tensor:
        if not isinstance(a, torch.Tensor):
            raise ValueError(f"{what} must be a torch.Tensor, got {type(a).__name__}")
        if a.numel() == 0:
            raise ValueError(f"{what} is empty")
        if a.is_floating_point() and not torch.isfinite(a).all():
            raise ValueError(f"{what} contains NaN/Inf")
        return a.detach().clone()

    def _new_hmm(self) -> GaussianHMM:
        return GaussianHMM(**self.config.hmm_kwargs(), seed=self._next_seed())

    def _fit_groups(self, groups: Sequence[Sequence[torch.Tensor]]) -> list[GaussianHMM]:
        """Train one fresh HMM per group of sequences in ONE batched ``fit_models`` call (Baum-Welch)."""
        if not groups:
            return []
        models = [self._new_hmm() for _ in groups]
        return list(fit_models(models, [list(g) for g in groups]))

    def _ll_value(self, ll: float, length: int) -> float:
        return ll / length if self.config.ll_min_mode == "per_frame" else ll

    def _refresh_ll_min(self, protos: Sequence[Prototype]) -> None:
        """ll_min = min log-likelihood of each prototype's own sequences (one bank call for all of them)."""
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
        for p, v in zip(protos, vals):
            p.ll_min = min(v)

    def _update(self, protos_and_seqs: Sequence[tuple[Prototype, list[torch.Tensor]]]) -> None:
        """Update prototypes with new sequences: over-weighting absorb, or batched Baum-Welch retraining."""
        pending = []
        for p, seqs in protos_and_seqs:
            p.sequences.extend(seqs)
            if self.config.update_mode == "overweight":  # into a copy: a failed step restores the old model
                p.model = p.model.clone().absorb(list(seqs))
            else:
                pending.append(p)
        for p, m in zip(pending, self._fit_groups([p.sequences for p in pending])):
            p.model = m
        self._refresh_ll_min([p for p, _ in protos_and_seqs])
        self.memory.touch()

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
            ll = bank.log_likelihood([x]).to(torch.float64)[0]
        return {r[0]: (r[1], float(v)) for r, v in zip(refs, ll.tolist())}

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
        model = self._fit_groups([[x]])[0]
        y = mem.new_concept_id()
        mem.concepts[y] = Concept(y, motor, label, step)
        mem.wm.add(Exemplar(mem.new_model_id(), y, model, x, step))
        if self.config.conceptual_prototypes:
            mem.ltm.add(Prototype(mem.new_model_id(), y, "conceptual", model.clone(), [x], None, step))
        mem.touch()
        return y

    def _learn(self, x: torch.Tensor, y: int, winner: ModelRef | None, scores: Scores, step: int) -> StepOutcome:
        """Lines 6-17 for the rewarded (RBCIL) or recognised-effect (EBCIL) concept y.

        The candidate is the winner if perceptual (line 6), else (line 15) y's best perceptual prototype.
        """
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
            ll = scores[cand.ref][1]
            if cand.ll_min is not None and self._ll_value(ll, int(x.shape[0])) >= cand.ll_min:  # line 7
                updates = [(cand, [x])]  # line 8
                if conceptual is not None and self.config.conceptual_update == "all":
                    updates.append((conceptual, [x]))
                self._update(updates)
                return StepOutcome("absorbed")
        # lines 10-12
        mem.wm.add(Exemplar(mem.new_model_id(), y, self._fit_groups([[x]])[0], x, step))
        mem.touch()
        if conceptual is not None:
            self._update([(conceptual, [x])])
        return self._try_clustering(y, step)

    def _try_clustering(self, y: int, step: int) -> StepOutcome:
        """Try_Clustering(q_y): if y has more than Num_th exemplars, complete-link cluster its exemplars and
        perceptual prototypes (eqs. 18-20) and make / update / merge perceptual prototypes."""
        mem, c = self.memory, self.config
        res = StepOutcome("exemplar")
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
        new_groups: list[list[torch.Tensor]] = []
        updates: list[tuple[Prototype, list[torch.Tensor]]] = []
        for cl in plan.qualifying:
            ex_seqs = [elements[i].sequence for i in cl.exemplars]
            if cl.action == "new":
                new_groups.append(ex_seqs)
                res.created += 1
            elif cl.action == "update":
                updates.append((elements[cl.prototypes[0]], ex_seqs))
                res.updated += 1
            else:  # merge: New_L over all the cluster's elements, the old prototypes leave LTM
                merged = [s for i in cl.prototypes for s in elements[i].sequences] + ex_seqs
                for i in cl.prototypes:
                    mem.ltm.remove(elements[i].id)
                new_groups.append(merged)
                res.merged += 1
            for i in cl.exemplars:
                mem.wm.remove(elements[i].id)
                res.consumed += 1
        if self.config.update_mode == "retrain":
            # every (re)training of this clustering in one batched fit_models call
            for p, s in updates:
                p.sequences.extend(s)
            models = self._fit_groups([p.sequences for p, _ in updates] + new_groups)
            for (p, _), m in zip(updates, models):
                p.model = m
            new_models = models[len(updates):]
            touched = [p for p, _ in updates]
        else:
            if updates:
                self._update(updates)
            new_models = self._fit_groups(new_groups)
            touched = []
        for g, m in zip(new_groups, new_models):
            p = Prototype(mem.new_model_id(), y, "perceptual", m, list(g), None, step)
            mem.ltm.add(p)
            touched.append(p)
        self._refresh_ll_min(touched)
        mem.touch()
        return res

    def _record(self, step: int, y: int, created: bool, first_reward: int, tried: list[int],
                winner: ModelRef | None, out: StepOutcome) -> StepRecord:
        mem = self.memory
        rec = StepRecord(
            step=step, concept=y, created_concept=created, first_reward=int(first_reward), n_tries=len(tried),
            branch=out.branch, wm_size=mem.wm_size, ltm_size=mem.ltm_size,
            n_concepts=mem.n_concepts, n_perceptual=mem.n_perceptual,
            prototypes_created=out.created, prototypes_updated=out.updated,
            prototypes_merged=out.merged, exemplars_consumed=out.consumed, clustered=out.clustered,
            winning_model=None if winner is None else f"{winner.kind}:{winner.id}", tried=list(tried))
        self.history.append(rec)
        return rec

    def _motor_program(self, x: torch.Tensor, action: torch.Tensor | None) -> torch.Tensor:
        """Line 22: m* given, else motor_inverse(x), else x itself."""
        if action is not None:
            return action
        if self.motor_inverse is not None:
            return self._validate_action(self.motor_inverse(x), "motor_inverse(x)")
        return x.clone()

    # ------------------------------------------------------------------ recall (Sec. IV-D)
    def recognize(self, x: torch.Tensor, using: RecallMode = "prototypes") -> Recognition:
        """Eqs. 2-3 for one ``[T, D]`` sequence.

        Args:
            x: the demonstration.
            using: the models that recognise: ``"prototypes"`` (all LTM prototypes, the paper's choice),
                ``"perceptual"`` or ``"prototypes+exemplars"``.
        """
        return self.recognize_batch([x], using=using)[0]

    def recognize_batch(self, sequences: Sequence[torch.Tensor], using: RecallMode = "prototypes") -> list[Recognition]:
        """Eqs. 2-3 for many sequences with ONE batched HMMBank call."""
        if isinstance(sequences, torch.Tensor) and sequences.dim() == 2:
            raise ValueError("recognize_batch expects a list of [T, D] sequences; use recognize() for one")
        seqs = [self.validate(s) for s in sequences]
        if not seqs:
            return []
        return recognize_batch(self.memory, seqs, using=using)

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
            learner._seed_counter = int(payload["seed_counter"])
            if learner._seed_counter < 0:
                raise ValueError(f"seed_counter {learner._seed_counter} < 0")
            learner.history = [StepRecord.from_dict(d) for d in payload["history"]]
            learner._load_extra_state(payload["extra"])
        except MemoryFileError as exc:
            raise MemoryFileError(f"{path!r}: {exc}") from None
        except (KeyError, TypeError, ValueError) as exc:
            raise MemoryFileError(f"{path!r}: malformed learner payload: {exc}") from exc
        return learner
