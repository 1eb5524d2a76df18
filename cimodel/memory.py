"""Associative concept memory (Sec. IV-B, eqs. 10-15, Fig. 1).

* Working memory ``WM`` (eq. 10): HMM exemplars, each trained on one demonstration, with ``c^W`` (eq. 13).
* Long-term memory ``LTM`` (eq. 11): HMM prototypes, ``"conceptual"`` (one per concept, all its variants) or
  ``"perceptual"`` (one per perceptual variant, carrying ``ll_min``), with ``c^L`` (eq. 14).
* Concepts ``Q`` (eq. 12): each with its stored motor program ``a_y`` (Alg. 1 line 24) and an optional label
  (the effect label in EBCIL).

Model ids are unique over WM and LTM and never reused. Serialisation (:meth:`ConceptMemory.to_dict`) uses only
tensors and primitives so that ``torch.load(weights_only=True)`` can read it back; the memory is stored inside a
learner file (``ConceptLearner.save``), whose one checked loader gives every problem as :class:`MemoryFileError`.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Hashable, Iterator, Literal

import torch

from cimodel.config import LearnerConfig
from cimodel.hmm import CheckpointError, GaussianHMM

ModelKind = Literal["exemplar", "conceptual", "perceptual"]
PrototypeKind = Literal["conceptual", "perceptual"]

__all__ = [
    "ModelKind", "PrototypeKind", "ModelRef", "Exemplar", "Prototype", "Concept",
    "WorkingMemory", "LongTermMemory", "ConceptMemory", "MemoryCheckpoint", "MemoryFileError", "check_memory",
    "element_problem", "motor_program_problem",
]


class MemoryFileError(CheckpointError):
    """A learner memory file cannot be read (corrupt, truncated, wrong format or version, malformed contents).

    A :class:`cimodel.hmm.CheckpointError` (and so a ``ValueError``): HMM and learner files share one error type.
    """


@dataclass(frozen=True)
class ModelRef:
    """Names one HMM of the memory: its kind and its id."""

    kind: ModelKind
    id: int


@dataclass
class Exemplar:
    """An HMM exemplar lambda_e of WM: trained on one demonstration ``sequence`` (New_W, eq. 21).

    Attributes:
        id: model id (unique over WM and LTM).
        concept: its concept c^W (eq. 13).
        model: the HMM.
        sequence: the demonstration it encodes.
        step: the learning step that stored it.
    """

    id: int
    concept: int
    model: Any  # cimodel.hmm.GaussianHMM
    sequence: torch.Tensor
    step: int = 0

    @property
    def ref(self) -> ModelRef:
        return ModelRef("exemplar", self.id)

    @property
    def sequences(self) -> list[torch.Tensor]:
        return [self.sequence]


@dataclass
class Prototype:
    """An HMM prototype lambda_p of LTM (New_L, eq. 22) with the sequences encoded in it and ``ll_min``.

    Attributes:
        id: model id (unique over WM and LTM).
        concept: its concept c^L (eq. 14).
        kind: ``"conceptual"`` (all the concept's variants) or ``"perceptual"`` (one variant).
        model: the HMM.
        sequences: the demonstrations encoded in it, or a uniform reservoir sample of them when the learner
            bounds them (``LearnerConfig.reservoir``).
        ll_min: the lowest (or ``ll_min_quantile``) log-likelihood, raw or per frame (``ll_min_mode``), of those
            sequences (Alg. 1 line 7; perceptual prototypes only).
        step: the learning step that made it.
        n_encoded: how many demonstrations it encodes (default: ``len(sequences)``).
        members: the learning steps of the demonstrations it encodes (provenance for studies; an int each).
    """

    id: int
    concept: int
    kind: PrototypeKind
    model: Any  # cimodel.hmm.GaussianHMM
    sequences: list[torch.Tensor] = field(default_factory=list)
    ll_min: float | None = None
    step: int = 0
    n_encoded: int = 0
    members: list[int] = field(default_factory=list)

    def __post_init__(self) -> None:
        if self.n_encoded == 0:
            self.n_encoded = len(self.sequences)

    @property
    def ref(self) -> ModelRef:
        return ModelRef(self.kind, self.id)


@dataclass
class Concept:
    """A concept q_y (New_C, eq. 23) with its motor program a_y and optional label (EBCIL effect).

    Attributes:
        id: concept id.
        motor_program: a_y, what the agent performs for it when it has no perceptual prototype.
        label: EBCIL's effect label (None for RBCIL, whose concepts are named by the teacher).
        step: the learning step that founded it.
    """

    id: int
    motor_program: torch.Tensor
    label: str | int | None = None
    step: int = 0


class WorkingMemory:
    """WM (eq. 10): exemplars by id; ``c_W`` maps exemplar id -> concept id (eq. 13)."""

    def __init__(self) -> None:
        self.exemplars: dict[int, Exemplar] = {}

    def __len__(self) -> int:
        return len(self.exemplars)

    def __iter__(self) -> Iterator[Exemplar]:
        return iter(self.exemplars.values())

    def __getitem__(self, i: int) -> Exemplar:
        return self.exemplars[i]

    @property
    def c_W(self) -> dict[int, int]:
        return {e.id: e.concept for e in self}

    def of_concept(self, concept: int) -> list[Exemplar]:
        return [e for e in self if e.concept == concept]

    def add(self, e: Exemplar) -> None:
        self.exemplars[e.id] = e

    def remove(self, i: int) -> Exemplar:
        return self.exemplars.pop(i)


class LongTermMemory:
    """LTM (eq. 11): prototypes by id; ``c_L`` maps prototype id -> concept id (eq. 14)."""

    def __init__(self) -> None:
        self.prototypes: dict[int, Prototype] = {}

    def __len__(self) -> int:
        return len(self.prototypes)

    def __iter__(self) -> Iterator[Prototype]:
        return iter(self.prototypes.values())

    def __getitem__(self, i: int) -> Prototype:
        return self.prototypes[i]

    @property
    def c_L(self) -> dict[int, int]:
        return {p.id: p.concept for p in self}

    def perceptual(self, concept: int | None = None) -> list[Prototype]:
        return [p for p in self if p.kind == "perceptual" and (concept is None or p.concept == concept)]

    def conceptual(self, concept: int) -> Prototype | None:
        for p in self:
            if p.kind == "conceptual" and p.concept == concept:
                return p
        return None

    def of_concept(self, concept: int) -> list[Prototype]:
        return [p for p in self if p.concept == concept]

    def add(self, p: Prototype) -> None:
        self.prototypes[p.id] = p

    def remove(self, i: int) -> Prototype:
        return self.prototypes.pop(i)


class ConceptMemory:
    """The agent's whole memory: WM, LTM, concepts Q and motor programs a_y (Fig. 1)."""

    def __init__(self) -> None:
        self.wm = WorkingMemory()
        self.ltm = LongTermMemory()
        self.concepts: dict[int, Concept] = {}
        self._next_model_id = 0
        self._next_concept_id = 0
        self.version = 0  # bumped on every change (cache key for scoring banks)

    # ---- ids and bookkeeping -------------------------------------------------------------------------
    def new_model_id(self) -> int:
        self._next_model_id += 1
        return self._next_model_id - 1

    def new_concept_id(self) -> int:
        self._next_concept_id += 1
        return self._next_concept_id - 1

    def touch(self) -> None:
        self.version += 1

    # ---- transactions --------------------------------------------------------------------------------
    def checkpoint(self) -> "MemoryCheckpoint":
        """What :meth:`restore` needs to undo every change a learning step can make (references, no copies:
        a step replaces models, lists and dict entries but never changes an existing model in place)."""
        return MemoryCheckpoint(
            exemplars=dict(self.wm.exemplars), prototypes=dict(self.ltm.prototypes), concepts=dict(self.concepts),
            next_ids=(self._next_model_id, self._next_concept_id), version=self.version,
            prototype_state={p.id: (p.model, list(p.sequences), p.ll_min, p.n_encoded, len(p.members))
                             for p in self.ltm})

    def restore(self, cp: "MemoryCheckpoint") -> None:
        """Put the memory back to ``cp`` exactly (ids, models, sequences, ll_min, version)."""
        self.wm.exemplars = dict(cp.exemplars)
        self.ltm.prototypes = dict(cp.prototypes)
        self.concepts = dict(cp.concepts)
        self._next_model_id, self._next_concept_id = cp.next_ids
        self.version = cp.version
        for pid, (model, sequences, ll_min, n_encoded, n_members) in cp.prototype_state.items():
            p = cp.prototypes[pid]
            p.model, p.sequences, p.ll_min, p.n_encoded = model, list(sequences), ll_min, n_encoded
            del p.members[n_members:]  # a step only appends members (a merge makes a new prototype)

    def new_since(self, cp: "MemoryCheckpoint") -> list[tuple[str, Exemplar | Prototype]]:
        """``(name, element)`` of the exemplars and prototypes whose model or ll_min changed since ``cp``."""
        old = {id(st[0]) for st in cp.prototype_state.values()} | {id(e.model) for e in cp.exemplars.values()}
        out: list[tuple[str, Exemplar | Prototype]] = [(f"exemplar {e.id}", e) for e in self.wm if id(e.model) not in old]
        for p in self.ltm:
            before = cp.prototype_state.get(p.id)
            if before is None or before[0] is not p.model or before[2] != p.ll_min:
                out.append((f"prototype {p.id}", p))
        return out

    # ---- views ---------------------------------------------------------------------------------------
    @property
    def c_W(self) -> dict[int, int]:
        return self.wm.c_W

    @property
    def c_L(self) -> dict[int, int]:
        return self.ltm.c_L

    @property
    def concept_labels(self) -> dict[int, Hashable]:
        """Concept id -> label, for the concepts that carry one (EBCIL: the effect label they were founded with)."""
        return {c.id: c.label for c in self.concepts.values() if c.label is not None}

    @property
    def a_y(self) -> dict[int, torch.Tensor]:
        """Concept id -> a copy of its motor program (changing it does not change the memory)."""
        return {c.id: c.motor_program.clone() for c in self.concepts.values()}

    @property
    def Q(self) -> dict[int, list[int]]:
        """Concept id -> ids of its prototypes (eq. 12)."""
        return {y: [p.id for p in self.ltm.of_concept(y)] for y in self.concepts}

    @property
    def wm_size(self) -> int:
        return len(self.wm)

    @property
    def ltm_size(self) -> int:
        return len(self.ltm)

    @property
    def n_concepts(self) -> int:
        return len(self.concepts)

    @property
    def n_perceptual(self) -> int:
        return len(self.ltm.perceptual())

    def model(self, ref: ModelRef) -> Exemplar | Prototype:
        """The exemplar or prototype ``ref`` names."""
        return self.wm[ref.id] if ref.kind == "exemplar" else self.ltm[ref.id]

    def sizes(self) -> dict[str, int]:
        """WM, LTM, concept and perceptual prototype counts."""
        return {"wm": self.wm_size, "ltm": self.ltm_size, "concepts": self.n_concepts,
                "perceptual": self.n_perceptual}

    def snapshot(self) -> dict[str, Any]:
        """A comparable summary of the memory's structure (ids, maps, absorbed counts, ll_min)."""
        return {
            "c_W": self.c_W,
            "c_L": self.c_L,
            "kinds": {p.id: p.kind for p in self.ltm},
            "n_seq": {p.id: len(p.sequences) for p in self.ltm},
            "ll_min": {p.id: p.ll_min for p in self.ltm},
            "concepts": sorted(self.concepts),
            "next": (self._next_model_id, self._next_concept_id),
        }

    # ---- serialisation -------------------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        """The memory as tensors and primitives (the ``"memory"`` part of a learner file)."""
        return {
            "next_model_id": self._next_model_id,
            "next_concept_id": self._next_concept_id,
            "exemplars": [
                {"id": e.id, "concept": e.concept, "model": e.model.to_dict(), "sequence": e.sequence, "step": e.step}
                for e in self.wm
            ],
            "prototypes": [
                {"id": p.id, "concept": p.concept, "kind": p.kind, "model": p.model.to_dict(),
                 "sequences": list(p.sequences), "ll_min": p.ll_min, "step": p.step, "n_encoded": p.n_encoded,
                 "members": torch.tensor(p.members, dtype=torch.int64)}
                for p in self.ltm
            ],
            "concepts": [
                {"id": c.id, "motor_program": c.motor_program, "label": c.label, "step": c.step}
                for c in self.concepts.values()
            ],
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any], config: LearnerConfig | None = None) -> "ConceptMemory":
        """Rebuild from :meth:`to_dict` and check the WHOLE memory (:func:`check_memory`, against ``config``).

        Raises:
            MemoryFileError: naming the first thing that is malformed.
        """
        if not isinstance(d, dict):
            raise MemoryFileError(f"malformed memory: expected a dict, got {type(d).__name__}")
        mem = cls()
        exemplars, prototypes = [], []
        try:
            mem._next_model_id = _integer(d["next_model_id"], "next_model_id")
            mem._next_concept_id = _integer(d["next_concept_id"], "next_concept_id")
            for c in d["concepts"]:
                cid = _integer(c["id"], "concept id")
                if cid in mem.concepts:
                    raise ValueError(f"concept id {cid} appears twice")
                mem.concepts[cid] = Concept(cid, c["motor_program"], c["label"], _integer(c["step"], "step"))
            for e in d["exemplars"]:
                exemplars.append(Exemplar(_integer(e["id"], "exemplar id"), _integer(e["concept"], "concept"),
                                          GaussianHMM.from_dict(e["model"]), e["sequence"],
                                          _integer(e["step"], "step")))
            for p in d["prototypes"]:
                if p["kind"] not in ("conceptual", "perceptual"):
                    raise ValueError(f"unknown prototype kind {p['kind']!r}")
                ll_min = None if p["ll_min"] is None else float(p["ll_min"])
                members = p.get("members", torch.zeros(0, dtype=torch.int64))
                if not isinstance(members, torch.Tensor) or members.dim() != 1 or members.is_floating_point():
                    raise TypeError("prototype members is not a 1-D integer tensor")
                n_encoded = _integer(p.get("n_encoded", len(p["sequences"])), "n_encoded")
                if n_encoded < len(p["sequences"]):
                    raise ValueError(f"prototype {p['id']} encodes {n_encoded} demonstrations but stores "
                                     f"{len(p['sequences'])}")
                prototypes.append(Prototype(_integer(p["id"], "prototype id"), _integer(p["concept"], "concept"),
                                            p["kind"], GaussianHMM.from_dict(p["model"]), list(p["sequences"]),
                                            ll_min, _integer(p["step"], "step"), n_encoded,
                                            [int(v) for v in members.tolist()]))
        except CheckpointError as exc:
            raise MemoryFileError(f"malformed memory: {exc}") from None
        except (KeyError, TypeError, ValueError, AttributeError, IndexError) as exc:
            raise MemoryFileError(f"malformed memory: {type(exc).__name__}: {exc}") from None
        ids = [el.id for el in (*exemplars, *prototypes)]
        dup = sorted({i for i in ids if ids.count(i) > 1})
        if dup:
            raise MemoryFileError(f"malformed memory: model id {dup[0]} appears twice (ids are unique over WM and LTM)")
        for e in exemplars:
            mem.wm.add(e)
        for p in prototypes:
            mem.ltm.add(p)
        check_memory(mem, config)
        return mem


def _integer(v: Any, what: str) -> int:
    if isinstance(v, bool) or not isinstance(v, int):
        raise TypeError(f"{what} must be an int, got {v!r}")
    return v


def _sequence_problem(s: Any, config: LearnerConfig | None) -> str | None:
    if not isinstance(s, torch.Tensor) or not s.is_floating_point() or s.dim() != 2:
        return "is not a [T, D] floating-point tensor"
    if config is not None and s.shape[1] != config.n_features:
        return f"has {s.shape[1]} features, the learner {config.n_features}"
    if config is not None and s.dtype != config.torch_dtype:  # a learner stores what it saw in its own dtype
        return f"is {s.dtype}, the learner {config.torch_dtype}"
    if s.shape[0] < 2:
        return f"has {s.shape[0]} frame(s)"
    if config is not None:  # NaN/Inf and values too large to be learnt (ConceptLearner.validate's limit), one pass
        return config.magnitude_problem(s)
    if not torch.isfinite(s).all():
        return "contains NaN/Inf"
    return None


def motor_program_problem(a: Any) -> str | None:
    """What is wrong with a motor program a_y (a non-empty real or integer tensor, finite), or None."""
    if not isinstance(a, torch.Tensor):
        return f"is a {type(a).__name__}, not a torch.Tensor"
    if a.numel() == 0:
        return "is empty"
    if a.is_complex():
        return f"is complex ({a.dtype}); a motor program is a real (or integer) signal"
    if a.is_floating_point() and not torch.isfinite(a).all():
        return "contains NaN/Inf"
    return None


def _model_problem(m: Any, config: LearnerConfig | None) -> str | None:
    if not isinstance(m, GaussianHMM):
        return f"is a {type(m).__name__}, not a GaussianHMM"
    if config is not None:
        for name in ("n_features", "n_states", "covariance_type", "topology", "max_jump", "strict", "min_covar"):
            if getattr(m, name) != getattr(config, name):
                return f"has {name}={getattr(m, name)!r}, the learner's config {getattr(config, name)!r}"
        if m.dtype != config.torch_dtype:
            return f"has dtype {m.dtype}, the learner's config {config.dtype}"
    if not _all_finite(m.parameters()):
        return "has NaN/Inf parameters"
    if not (math.isfinite(m.n_sequences_) and m.n_sequences_ >= 0):
        return f"has n_sequences {m.n_sequences_!r}"
    stats = m.statistics_
    if stats is not None and not _all_finite(stats.to_dict().values()):
        return "has NaN/Inf sufficient statistics"
    return None


def _all_finite(tensors: Any) -> bool:
    """Whether every element of these tensors is finite: one pass over them all (a learning step checks each model
    it makes, so this runs often)."""
    flat = [t.detach().reshape(-1) for t in tensors]
    return not flat or bool(torch.isfinite(torch.cat(flat)).all())  # cat promotes mixed dtypes


def element_problem(el: Exemplar | Prototype, config: LearnerConfig | None = None, *,
                    sequences: bool = True) -> str | None:
    """The first problem of an exemplar or prototype's own contents (sequences, HMM, ll_min), or None.
    ``sequences=False`` skips the stored sequences: a learning step checks only what it computed, since every
    sequence it stores was validated when it was observed."""
    if not el.sequences:
        return "encodes no sequence"
    for k, s in enumerate(el.sequences if sequences else ()):
        problem = _sequence_problem(s, config)
        if problem:
            return f"sequence {k} {problem}"
    problem = _model_problem(el.model, config)
    if problem:
        return f"its HMM {problem}"
    if isinstance(el, Prototype):
        if el.ll_min is None and el.kind == "perceptual":
            return "is perceptual but has no ll_min"
        if el.ll_min is not None and not math.isfinite(el.ll_min):
            return f"has ll_min {el.ll_min!r}"
    return None


def check_memory(mem: ConceptMemory, config: LearnerConfig | None = None) -> None:
    """Check a whole memory: links, ids, sequences, ll_min and every HMM (against ``config`` when given).

    Raises:
        MemoryFileError: naming the first problem.
    """
    def fail(msg: str) -> None:
        raise MemoryFileError(f"malformed memory: {msg}")

    for c in mem.concepts.values():
        if not 0 <= c.id < mem._next_concept_id:
            fail(f"concept id {c.id} is not below next_concept_id {mem._next_concept_id}")
        problem = motor_program_problem(c.motor_program)
        if problem:
            fail(f"the motor program of concept {c.id} {problem}")
        if c.label is not None and (isinstance(c.label, bool) or not isinstance(c.label, (str, int))):
            fail(f"concept {c.id} has label {c.label!r} (str, int or None)")
    conceptual: set[int] = set()
    for el in (*mem.wm, *mem.ltm):
        what = f"{'exemplar' if isinstance(el, Exemplar) else 'prototype'} {el.id}"
        if not 0 <= el.id < mem._next_model_id:
            fail(f"{what}: id not below next_model_id {mem._next_model_id}")
        if el.concept not in mem.concepts:
            fail(f"{what} links to unknown concept {el.concept}")
        if el.step < 0:
            fail(f"{what} has step {el.step}")
        problem = element_problem(el, config)
        if problem:
            fail(f"{what}: {problem}")
        if isinstance(el, Prototype) and el.kind == "conceptual":
            if el.concept in conceptual:
                fail(f"concept {el.concept} has two conceptual prototypes")
            conceptual.add(el.concept)


@dataclass(frozen=True)
class MemoryCheckpoint:
    """A :class:`ConceptMemory`'s state before a learning step (:meth:`ConceptMemory.checkpoint`)."""

    exemplars: dict[int, Exemplar]
    prototypes: dict[int, Prototype]
    concepts: dict[int, Concept]
    next_ids: tuple[int, int]
    version: int
    prototype_state: dict[int, tuple[Any, list[torch.Tensor], float | None, int, int]]  # + n_encoded, len(members)
