"""One teaching session: Algorithm 1 (RBCIL) run interactively, one request at a time.

A person demonstrates (a stroke, a spoken word, or both); the learner ranks its concepts for the
demonstration (Alg. 1 line 1, deterministic for a fixed memory) and the session shows them one by one, each
performed by regeneration (Sec. IV-D) and the robot arm. The person rewards (+1) or punishes (-1) each; on a
reward, or when every concept has been punished, the session commits the step with ONE
``learner.observe(x, teacher)`` whose teacher replays the person's answers (:class:`ReplayTeacher`; it checks
that the learner asks for the same concepts in the same order the page showed), so the memory update is
exactly Algorithm 1's: absorb / store an exemplar / cluster (lines 6-17) or found a new concept (lines 22-24).

With both modalities each has its own learner (as in :mod:`cimodel.fusion`); the proposals are ranked by the
fused score (eqs. 24-25) and every learner observes its own perception with a teacher answering +1 exactly
for the concept the person rewarded (a modality's own ranking may differ from the fused one, so there the
order is not checked). The learners found concepts at the same steps, so their concept ids stay equal; this
is checked after every step and on load.

Every update runs under one lock, works on the learners only after the request has been validated, and
restores the previous memory on any failure (including a failed autosave), so a step that fails leaves no
trace.
"""

from __future__ import annotations

import copy
import os
import tempfile
import threading
import unicodedata
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Mapping

import modalities
import torch

from cimodel.app.performance import performance, thumbnail
from cimodel.fusion import MultimodalRecognizer
from cimodel.learners import RBCIL, RankedConcept
from cimodel.learners.records import StepRecord
from cimodel.learners.teachers import TeacherError
from cimodel.memory import ModelRef
from cimodel.recall import Recognition, regenerate

__all__ = ["MODES", "MAX_NAME_LENGTH", "SessionError", "ReplayTeacher", "TeachingSession", "memory_files",
           "default_learner"]

#: ``--modality`` choices -> the modalities a demonstration carries.
MODES: dict[str, tuple[str, ...]] = {"visual": ("visual",), "auditory": ("auditory",),
                                     "both": ("visual", "auditory")}
MAX_NAME_LENGTH = 40


class SessionError(ValueError):
    """A request the session refuses; ``status`` is the HTTP status the server answers with."""

    def __init__(self, message: str, status: int = 400, code: str = "bad_request") -> None:
        super().__init__(message)
        self.status, self.code = status, code


@dataclass
class _Pending:
    id: int
    perception: dict[str, torch.Tensor]
    ranking: list[RankedConcept]  # with both modalities: model None, the fused eq. 24 score
    punished: list[int] = field(default_factory=list)
    shown: dict[int, dict] = field(default_factory=dict)  # proposal index -> performance (cached)


class ReplayTeacher:
    """The person's answers replayed to ``learner.observe``: +1 for ``rewarded``, -1 for every other concept.

    Args:
        rewarded: the concept the person rewarded, or None when every proposal was punished.
        shown: the concepts the page showed, in order; when given, the learner must ask exactly these.
    """

    def __init__(self, rewarded: int | None, shown: list[int] | None = None) -> None:
        self.rewarded, self.shown = rewarded, shown
        self.asked: list[int] = []
        self.founded: int | None = None

    def __call__(self, concept_id: int) -> int:
        k = len(self.asked)
        self.asked.append(int(concept_id))
        if self.shown is not None and (k >= len(self.shown) or self.shown[k] != concept_id):
            expected = self.shown[k] if k < len(self.shown) else "nothing more"
            raise TeacherError(f"the learner asked for concept {concept_id} as try {k + 1}; the page showed "
                               f"{expected} (line-1 ranking changed between the requests)")
        return 1 if concept_id == self.rewarded else -1

    def on_new_concept(self, concept_id: int) -> None:
        self.founded = int(concept_id)

    def check_complete(self) -> None:
        """Raise :class:`TeacherError` unless the learner asked for every concept the page showed."""
        if self.shown is not None and self.asked != self.shown:
            raise TeacherError(f"the learner asked for concepts {self.asked}; the page showed {self.shown}")


def memory_files(path: str | Path | None, mode: str) -> dict[str, Path]:
    """Where each modality's learner is saved: ``path`` itself for one modality; for both,
    ``memory.visual.pt`` and ``memory.auditory.pt`` beside ``memory.pt``.

    Raises:
        SessionError: ``path`` is not a str / path-like, or is empty (which would name the current folder).
    """
    if path is None:
        return {}
    if not isinstance(path, (str, os.PathLike)) or not str(path).strip():
        raise SessionError(f"the memory file must be a non-empty path, got {path!r:.60}", 422, "memory_file")
    p = Path(path)
    mods = MODES[mode]
    if len(mods) == 1:
        return {mods[0]: p}
    return {m: p.with_name(f"{p.stem}.{m}{p.suffix}") for m in mods}


def default_learner(modality: str) -> RBCIL:
    """A fresh RBCIL learner with the modality's settings (Sec. V-A / V-B)."""
    return modalities.get(modality).learner(RBCIL)


def _check_writable_folder(path: Path) -> None:
    """Raise :class:`SessionError` unless a file can be written beside ``path`` (where every step autosaves)."""
    folder = path.absolute().parent
    try:
        with tempfile.NamedTemporaryFile(dir=folder, prefix=".cimodel-write-check-"):
            pass
    except OSError as exc:
        raise SessionError(f"cannot save the memory to {path}: the folder {str(folder)!r} is not writable "
                           f"({exc.strerror or exc})", 409, "memory_file") from None


def _clean_name(name) -> str:
    if not isinstance(name, str):
        raise SessionError(f"a concept name must be a string, got {type(name).__name__}", 422, "invalid_name")
    name = unicodedata.normalize("NFC", name).strip()
    if not name:
        raise SessionError("a concept name must not be empty", 422, "invalid_name")
    if len(name) > MAX_NAME_LENGTH:
        raise SessionError(f"a concept name has at most {MAX_NAME_LENGTH} characters", 422, "invalid_name")
    if any(unicodedata.category(ch).startswith("C") for ch in name):
        raise SessionError("a concept name must not contain control characters", 422, "invalid_name")
    return name


class TeachingSession:
    """The learner(s) of one app and Algorithm 1 across requests.

    Args:
        mode: ``"visual"``, ``"auditory"`` or ``"both"`` (:data:`MODES`).
        memory: the memory file (see :func:`memory_files`); loaded when it exists, written after every step.
        learner_factory: modality name -> a fresh :class:`cimodel.learners.RBCIL` (default
            :func:`default_learner`).

    Raises:
        SessionError: an unknown mode, an empty memory path, memory files in a folder that is missing or not
            writable, or memory files that are unreadable, of the wrong modality, or disagree with each other.
    """

    def __init__(self, mode: str = "visual", memory: str | Path | None = None,
                 learner_factory: Callable[[str], RBCIL] | None = None) -> None:
        if not isinstance(mode, str) or mode not in MODES:
            raise SessionError(f"unknown modality mode {mode!r}; expected one of {list(MODES)}", 422)
        self.mode = mode
        self.modalities = MODES[mode]
        self.files = memory_files(memory, mode)
        for path in self.files.values():
            _check_writable_folder(path)
        self._factory = learner_factory or default_learner
        self._lock = threading.RLock()
        self._pending: _Pending | None = None
        self._next_demo = 1
        self._thumbs: tuple[tuple, list] | None = None
        existing = [p for p in self.files.values() if p.exists()]
        if existing and len(existing) != len(self.files):
            raise SessionError(f"only some memory files exist ({[str(p) for p in existing]}); "
                               f"expected all of {[str(p) for p in self.files.values()]}", 409, "memory_files")
        self.learners = self._read_files() if existing else {m: self._factory(m) for m in self.modalities}

    # ------------------------------------------------------------------ memory files
    @property
    def display_modality(self) -> str:
        """The modality whose regeneration the page shows (visual when taught)."""
        return "visual" if "visual" in self.modalities else self.modalities[0]

    def _read_files(self) -> dict[str, RBCIL]:
        learners = {}
        for m, path in self.files.items():
            try:
                learner = RBCIL.load(str(path))
            except (OSError, ValueError) as exc:
                raise SessionError(f"cannot load the memory file {path}: {exc}", 409, "memory_file") from None
            want = modalities.get(m).n_features
            if learner.n_features != want:
                raise SessionError(f"{path} holds a learner of {learner.n_features}-D perceptions; the {m} "
                                   f"modality needs {want}-D", 409, "memory_file")
            learners[m] = learner
        self._check_lockstep(learners)
        return learners

    @staticmethod
    def _check_lockstep(learners: Mapping[str, RBCIL]) -> None:
        first = next(iter(learners.values()))
        for m, learner in learners.items():
            if sorted(learner.memory.concepts) != sorted(first.memory.concepts) or \
                    len(learner.history) != len(first.history):
                raise SessionError(f"the modalities' memories disagree ({m}: concepts "
                                   f"{sorted(learner.memory.concepts)}, {len(learner.history)} steps)", 409,
                                   "memory_files")

    def _write_files(self, before: Mapping[str, RBCIL] | None = None) -> None:
        """Save every learner to its file. When one save fails (the folder went away, a full disk ...), the files
        this call already wrote are written again from ``before`` (the learners as they were before the step),
        so that with both modalities the files still agree with each other."""
        written: list[str] = []
        for m, path in self.files.items():
            try:
                self.learners[m].save(str(path))
            except OSError as exc:
                stale = []
                for w in written if before is not None else ():
                    try:
                        before[w].save(str(self.files[w]))
                    except OSError:
                        stale.append(str(self.files[w]))
                raise SessionError(f"cannot save the memory to {path}: {exc.strerror or exc}; the memory is as it "
                                   "was before this request" + (f" ({stale} could not be put back)" if stale else ""),
                                   503, "save_failed") from None
            written.append(m)

    def save(self) -> dict:
        """Write every learner to its memory file now (atomically, by the learner's own save)."""
        with self._lock:
            if not self.files:
                raise SessionError("this app was started without --memory FILE; there is nowhere to save",
                                   409, "no_memory_file")
            self._write_files()
            return self.state()

    def load(self) -> dict:
        """Replace the memory by the memory files' contents (a pending demonstration is dropped)."""
        with self._lock:
            if not self.files:
                raise SessionError("this app was started without --memory FILE; there is nothing to load",
                                   409, "no_memory_file")
            if not all(p.exists() for p in self.files.values()):
                raise SessionError("the memory file does not exist yet (save first)", 404, "no_memory_file")
            self.learners = self._read_files()
            self._pending = None
            return self.state()

    def _changing(self, change: Callable[[], dict]) -> dict:
        """Run ``change`` and autosave; on any failure restore the learners as they were and re-raise."""
        backup = copy.deepcopy(self.learners)
        try:
            out = change()
            if self.files:
                self._write_files(backup)
            return out
        except BaseException:
            self.learners = backup
            raise

    # ------------------------------------------------------------------ Algorithm 1 across requests
    def _perception(self, perception: Mapping[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        if not isinstance(perception, Mapping):
            raise SessionError(f"a demonstration must map modality names to perception sequences, got "
                               f"{type(perception).__name__}", 422, "wrong_modalities")
        missing = [m for m in self.modalities if m not in perception]
        extra = [m for m in perception if m not in self.modalities]
        if missing or extra:
            need = " and ".join({"visual": "a stroke", "auditory": "a spoken word"}[m] for m in self.modalities)
            raise SessionError(f"this app is taught {' + '.join(self.modalities)}: a demonstration needs {need}"
                               + (f" (missing {missing})" if missing else f" (unexpected {extra})"), 422,
                               "wrong_modalities")
        out = {}
        for m in self.modalities:
            try:
                out[m] = self.learners[m].validate(perception[m])
            except ValueError as exc:
                raise SessionError(f"{m} demonstration: {exc}", 422, "invalid_demonstration") from None
        return out

    def _ranking(self, perception: dict[str, torch.Tensor]) -> list[RankedConcept]:
        """Line 1: the learner's own ranking; with both modalities, the concepts by fused score (eqs. 24-25),
        then those no modality can score, in creation order."""
        if len(self.modalities) == 1:
            m = self.modalities[0]
            return self.learners[m].rank_concepts(perception[m])
        labels = {m: {c: c for c in lr.memory.concepts} for m, lr in self.learners.items()}
        fused = MultimodalRecognizer(self.learners, concept_labels=labels).recognize(perception).scores
        order = sorted(fused.items(), key=lambda kv: (-kv[1], kv[0]))
        ranked = [RankedConcept(int(c), None, float(s)) for c, s in order]
        seen = {p.concept for p in ranked}
        concepts = self.learners[self.display_modality].memory.concepts
        return ranked + [RankedConcept(c, None, float("-inf")) for c in sorted(concepts) if c not in seen]

    def _name(self, concept: int | None) -> str | None:
        if concept is None:
            return None
        c = self.learners[self.display_modality].memory.concepts.get(concept)
        return None if c is None or c.label is None else str(c.label)

    def _performed(self, concept: int, model: ModelRef | None = None, score: float = 0.0) -> dict:
        m = self.display_modality
        learner = self.learners[m]
        if model is not None and model.kind == "perceptual" and len(self.modalities) == 1:
            regen = regenerate(learner.memory, Recognition(concept, model, score, {}, {model: score}))
        else:
            regen = learner.regenerate(concept)
        return performance(regen, m)

    def _proposal(self, demo: _Pending) -> dict:
        k = len(demo.punished)
        p = demo.ranking[k]
        if k not in demo.shown:
            demo.shown[k] = self._performed(p.concept, p.model, p.log_likelihood)
        return {"demo": demo.id, "committed": None, "proposal": {
            "index": k, "of": len(demo.ranking), "concept": p.concept, "name": self._name(p.concept),
            "score": p.log_likelihood if p.log_likelihood > float("-inf") else None, "performance": demo.shown[k]}}

    def _pending_for(self, demo_id: int) -> _Pending:
        if self._pending is None or self._pending.id != demo_id:
            raise SessionError(f"demonstration {demo_id} is not waiting for an answer (draw again)", 409,
                               "no_such_demonstration")
        return self._pending

    def demonstrate(self, perception: Mapping[str, torch.Tensor]) -> dict:
        """A new demonstration: rank the concepts (line 1) and show the first; an empty memory founds a
        concept at once (lines 22-24). A pending demonstration is replaced.

        Args:
            perception: modality -> perception sequence [T, D] (see :mod:`cimodel.app.perception`).

        Returns:
            ``{"demo", "proposal": {index, of, concept, name, score, performance}, "committed": None}`` or,
            when nothing can be proposed, ``{"committed": {...}, "state": {...}}``.
        """
        with self._lock:
            x = self._perception(perception)
            ranking = self._ranking(x)
            demo = _Pending(self._next_demo, x, ranking)
            self._next_demo += 1
            self._pending = demo
            if not ranking:
                return self._commit(demo, None)
            return self._proposal(demo)

    def answer(self, demo_id: int, reward: int) -> dict:
        """The person's +1 / -1 for the concept shown: +1 commits the step with it; -1 shows the next concept,
        and after the last one commits a new concept."""
        with self._lock:
            if isinstance(reward, bool) or reward not in (1, -1):
                raise SessionError(f"reward must be +1 or -1, got {reward!r}", 422, "invalid_reward")
            demo = self._pending_for(demo_id)
            shown = demo.ranking[len(demo.punished)].concept
            if reward == 1:
                return self._commit(demo, shown)
            demo.punished.append(shown)
            if len(demo.punished) == len(demo.ranking):
                return self._commit(demo, None)
            return self._proposal(demo)

    def found_new_concept(self, demo_id: int) -> dict:
        """"None of these": punish every concept not shown yet and found a new concept (lines 21-24)."""
        with self._lock:
            demo = self._pending_for(demo_id)
            demo.punished = [p.concept for p in demo.ranking]
            return self._commit(demo, None)

    def cancel(self, demo_id: int) -> dict:
        """Drop the pending demonstration; the memory is unchanged."""
        with self._lock:
            self._pending_for(demo_id)
            self._pending = None
            return self.state()

    def _commit(self, demo: _Pending, rewarded: int | None) -> dict:
        shown = demo.punished + ([rewarded] if rewarded is not None else [])
        check_order = len(self.modalities) == 1

        def observe() -> dict[str, StepRecord]:
            records = {}
            for m, learner in self.learners.items():
                teacher = ReplayTeacher(rewarded, shown if check_order else None)
                records[m] = learner.observe(demo.perception[m], teacher)
                teacher.check_complete()
            self._check_lockstep(self.learners)
            return records

        self._pending = None  # answered or failed: either way this demonstration is done
        try:
            records = self._changing(observe)
        except TeacherError as exc:
            raise SessionError(f"the memory changed since the proposals were shown ({exc}); demonstrate again",
                               409, "ranking_changed") from None
        rec = records[self.display_modality]
        return {"demo": None, "proposal": None, "committed": self._record_view(rec), "state": self.state()}

    # ------------------------------------------------------------------ naming, recognition
    def name_concept(self, concept: int, name: str) -> dict:
        """Give a concept the person's name for it (stored as the concept's label in every learner)."""
        with self._lock:
            if isinstance(concept, bool) or not isinstance(concept, int) or \
                    concept not in self.learners[self.display_modality].memory.concepts:
                raise SessionError(f"unknown concept {concept!r}", 404, "unknown_concept")
            name = _clean_name(name)
            for c, other in self.learners[self.display_modality].memory.concepts.items():
                if c != concept and other.label == name:
                    raise SessionError(f"concept {c} is already called {name!r}", 409, "name_taken")

            def rename() -> dict:
                for learner in self.learners.values():
                    learner.memory.concepts[concept].label = name
                return {}

            self._changing(rename)
            return self.state()

    def recognise(self, perception: Mapping[str, torch.Tensor]) -> dict:
        """Recognise-only (eqs. 2-3, or 24-25 with both modalities): the concept and its performance; the
        memory is not changed."""
        with self._lock:
            x = self._perception(perception)
            m = self.display_modality
            if len(self.modalities) == 1:
                rec = self.learners[m].recognize(x[m])
                if rec.concept is None:
                    return {"concept": None, "name": None, "score": None, "performance": None}
                perf = performance(regenerate(self.learners[m].memory, rec), m)
                return {"concept": rec.concept, "name": self._name(rec.concept), "score": rec.score,
                        "performance": perf}
            ranking = self._ranking(x)
            if not ranking or ranking[0].log_likelihood == float("-inf"):
                return {"concept": None, "name": None, "score": None, "performance": None}
            best = ranking[0]
            return {"concept": best.concept, "name": self._name(best.concept), "score": best.log_likelihood,
                    "performance": self._performed(best.concept)}

    # ------------------------------------------------------------------ views
    def _record_view(self, r: StepRecord) -> dict:
        return {"step": r.step, "concept": r.concept, "name": self._name(r.concept),
                "created": r.created_concept, "first_reward": r.first_reward, "tries": r.n_tries,
                "tried": [{"concept": c, "name": self._name(c)} for c in r.tried], "branch": r.branch,
                "wm_size": r.wm_size, "ltm_size": r.ltm_size}

    def _concepts_view(self) -> list[dict]:
        m = self.display_modality
        learner = self.learners[m]
        key = (m, learner.memory.version, len(learner.memory.ltm))
        if self._thumbs is None or self._thumbs[0] != key:
            protos = {}
            for p in sorted(learner.memory.ltm, key=lambda p: p.id):
                length = round(sum(int(s.shape[0]) for s in p.sequences) / max(1, len(p.sequences)))
                protos.setdefault(p.concept, []).append({
                    "id": p.id, "kind": p.kind, "n_sequences": len(p.sequences),
                    "thumbnail": thumbnail(p.model, length, m)})
            self._thumbs = (key, protos)
        protos = self._thumbs[1]
        mem = learner.memory
        return [{"id": c, "name": self._name(c), "n_exemplars": len(mem.wm.of_concept(c)),
                 "n_perceptual": len(mem.ltm.perceptual(c)), "prototypes": protos.get(c, [])}
                for c in sorted(mem.concepts)]

    def state(self) -> dict:
        """Everything the page shows: concepts with prototype thumbnails, the history, WM/LTM sizes per
        step (per modality), and the pending proposal."""
        with self._lock:
            disp = self.learners[self.display_modality]
            pending = None
            if self._pending is not None and len(self._pending.punished) < len(self._pending.ranking):
                pending = self._proposal(self._pending)
            return {
                "mode": self.mode, "modalities": list(self.modalities),
                "memory_file": None if not self.files else ", ".join(p.name for p in self.files.values()),
                "steps": len(disp.history),
                "concepts": self._concepts_view(),
                "history": [self._record_view(r) for r in disp.history],
                "sizes": {m: [[r.step, r.wm_size, r.ltm_size] for r in lr.history]
                          for m, lr in self.learners.items()},
                "pending": pending,
            }
