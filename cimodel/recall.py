"""Recall phase (Sec. IV-D): concept recognition by eqs. 2-3 and regeneration.

Recognition scores sequences against a set of the memory's HMMs in ONE batched :class:`HMMBank` call:
``using="prototypes"`` (all LTM prototypes, the paper's choice), ``"perceptual"`` (perceptual prototypes
only) or ``"prototypes+exemplars"`` (LTM and WM, Sec. V-A3). Eq. 2 takes, per concept, the best of its models;
eq. 3 the best concept. Regeneration uses the winning perceptual prototype's generalised trajectory, else the
concept's stored motor program a_y.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Literal, Sequence

import torch

from cimodel.memory import ConceptMemory, ModelRef

RecallMode = Literal["prototypes", "perceptual", "prototypes+exemplars"]
RECALL_MODES = ("prototypes", "perceptual", "prototypes+exemplars")

__all__ = ["RecallMode", "RECALL_MODES", "Recognition", "Regeneration", "candidates", "score_matrix",
           "recognize_batch", "regenerate"]


@dataclass
class Recognition:
    """Eq. 2-3 result for one sequence.

    ``concept``/``model``: the winner (None when the memory has no model of the requested kind);
    ``score``: its log-likelihood; ``scores``: eq. 2 value per concept; ``log_likelihoods``: every scored model.
    """

    concept: int | None
    model: ModelRef | None
    score: float
    scores: dict[int, float]
    log_likelihoods: dict[ModelRef, float]


@dataclass
class Regeneration:
    """What the agent performs for a concept: ``kind`` is ``"perceptual_prototype"`` or ``"motor_program"``."""

    kind: Literal["perceptual_prototype", "motor_program"]
    trajectory: torch.Tensor
    concept: int
    model: ModelRef | None


def candidates(memory: ConceptMemory, using: RecallMode = "prototypes") -> list[tuple[ModelRef, int, object]]:
    """(ref, concept, model) of the HMMs used for recognition, in a fixed order (LTM then WM, by id)."""
    if using not in RECALL_MODES:
        raise ValueError(f"unknown recognition mode {using!r}; expected one of {RECALL_MODES}")
    out = []
    for p in sorted(memory.ltm, key=lambda p: p.id):
        if using != "perceptual" or p.kind == "perceptual":
            out.append((p.ref, p.concept, p.model))
    if using == "prototypes+exemplars":
        for e in sorted(memory.wm, key=lambda e: e.id):
            out.append((e.ref, e.concept, e.model))
    return out


def score_matrix(models: Sequence, sequences: Sequence[torch.Tensor], bank=None) -> torch.Tensor:
    """[N, M] log-likelihoods of ``sequences`` under ``models`` in one batched call (``bank`` reused if given)."""
    if bank is None:
        from cimodel.hmm import HMMBank

        bank = HMMBank(list(models))
    with torch.no_grad():
        return bank.log_likelihood(list(sequences)).to(torch.float64)


def _per_concept(ll: torch.Tensor, concept_of_model: torch.Tensor, n_concepts: int) -> torch.Tensor:
    """Eq. 2: [N, C] maximum log-likelihood over each concept's models (-inf for a concept without models)."""
    n = ll.shape[0]
    out = torch.full((n, n_concepts), float("-inf"), dtype=ll.dtype)
    idx = concept_of_model.unsqueeze(0).expand(n, -1)
    return out.scatter_reduce(1, idx, ll, reduce="amax", include_self=True)


def recognize_batch(
    memory: ConceptMemory,
    sequences: Sequence[torch.Tensor],
    using: RecallMode = "prototypes",
    bank=None,
) -> list[Recognition]:
    """Recognise every sequence (already validated) with eqs. 2-3 over ONE [N, M] bank call."""
    cands = candidates(memory, using)
    if not cands:
        return [Recognition(None, None, float("-inf"), {}, {}) for _ in sequences]
    refs = [c[0] for c in cands]
    concepts = sorted({c[1] for c in cands})
    col = {y: k for k, y in enumerate(concepts)}
    ll = score_matrix([c[2] for c in cands], sequences, bank=bank)  # [N, M]
    per_concept = _per_concept(ll, torch.tensor([col[c[1]] for c in cands]), len(concepts))
    out = []
    for r in range(ll.shape[0]):
        row = ll[r]
        best = int(torch.argmax(row))  # eq. 3 winner = best model of the best concept (ties: first model)
        out.append(Recognition(
            concept=cands[best][1],
            model=refs[best],
            score=float(row[best]),
            scores={y: float(per_concept[r, col[y]]) for y in concepts},
            log_likelihoods={ref: float(v) for ref, v in zip(refs, row.tolist())},
        ))
    return out


def _length_of(sequences: Sequence[torch.Tensor]) -> int:
    return max(2, int(round(sum(int(s.shape[0]) for s in sequences) / len(sequences))))


def regenerate(memory: ConceptMemory, target: int | Recognition, length: int | None = None) -> Regeneration:
    """Sec. IV-D: the generalised trajectory of the winning perceptual prototype, else the motor program a_y.

    ``target`` a :class:`Recognition`: its winner if perceptual; else the concept's perceptual prototype with the
    highest scored log-likelihood; else a_y. ``target`` a concept id: its perceptual prototype holding the most
    sequences (ties: lowest id), else a_y. ``length`` defaults to the prototype's mean training length.
    """
    if isinstance(target, Recognition):
        if target.concept is None:
            raise ValueError("regenerate: the recognition has no concept (empty memory)")
        concept = target.concept
        proto = None
        if target.model is not None and target.model.kind == "perceptual":
            proto = memory.ltm[target.model.id]
        else:
            scored = [(v, ref.id) for ref, v in target.log_likelihoods.items()
                      if ref.kind == "perceptual" and ref.id in memory.ltm.prototypes
                      and memory.ltm[ref.id].concept == concept]
            if scored:
                proto = memory.ltm[max(scored, key=lambda t: (t[0], -t[1]))[1]]
    else:
        concept = int(target)
        if concept not in memory.concepts:
            raise ValueError(f"regenerate: unknown concept {concept}")
        percs = memory.ltm.perceptual(concept)
        proto = max(percs, key=lambda p: (len(p.sequences), -p.id)) if percs else None
    if proto is None and concept not in memory.concepts:
        raise ValueError(f"regenerate: unknown concept {concept}")
    if proto is not None:
        t = int(length) if length is not None else _length_of(proto.sequences)
        traj = proto.model.generalized_trajectory(t)
        return Regeneration("perceptual_prototype", traj, concept, proto.ref)
    return Regeneration("motor_program", memory.concepts[concept].motor_program, concept, None)
