"""Recall phase (Sec. IV-D): concept recognition by eqs. 2-3 and regeneration.

Eqs. 2-3 are written once, over an ``[N, M]`` matrix of log-likelihoods and the concept of each model
(:func:`best_per_concept`, :func:`recognize_scores`): the learners' memories (:func:`recognize_batch`), the
batch baselines (:mod:`cimodel.baselines`) and Algorithm 1's line-1 ranking all go through them.

Recognition scores sequences against a set of the memory's HMMs in ONE batched :class:`HMMBank` call:
``using="prototypes"`` (all LTM prototypes, the paper's choice), ``"perceptual"`` (perceptual prototypes
only) or ``"prototypes+exemplars"`` (LTM and WM, Sec. V-A3). A memory has no setting of its own, so the functions
here take ``using`` explicitly; the learners default it to their :attr:`LearnerConfig.recall
<cimodel.config.LearnerConfig>`. Eq. 2 takes, per concept, the best of its models;
eq. 3 the best concept. Regeneration uses the winning perceptual prototype's generalised trajectory, else the
concept's stored motor program a_y.
"""
from __future__ import annotations

import numbers
from dataclasses import dataclass
from typing import Hashable, Literal, Sequence

import torch

from cimodel.config import RECALL_MODES, RecallMode, check_recall_mode
from cimodel.hmm import HMMBank
from cimodel.memory import ConceptMemory, ModelRef

__all__ = ["RecallMode", "RECALL_MODES", "Recognition", "Regeneration", "candidates", "score_matrix",
           "best_per_concept", "recognize_scores", "recognize_batch", "regenerate"]


@dataclass
class Recognition:
    """Eq. 2-3 result for one sequence.

    Attributes:
        concept: the winning concept (a memory's concept id, or a baseline's concept label); None when there
            is no model of the requested kind.
        model: the winning model's :class:`ModelRef` (a baseline's models are named by their index).
        score: its log-likelihood.
        scores: eq. 2 value per concept.
        log_likelihoods: every scored model's log-likelihood.
    """

    concept: Hashable | None
    model: ModelRef | None
    score: float
    scores: dict[Hashable, float]
    log_likelihoods: dict[ModelRef, float]


@dataclass
class Regeneration:
    """What the agent performs for a concept: ``kind`` is ``"perceptual_prototype"`` or ``"motor_program"``."""

    kind: Literal["perceptual_prototype", "motor_program"]
    trajectory: torch.Tensor
    concept: int
    model: ModelRef | None


def candidates(memory: ConceptMemory, using: RecallMode) -> list[tuple[ModelRef, int, object]]:
    """(ref, concept, model) of the HMMs mode ``using`` recognises with, in a fixed order (LTM then WM, by id).

    Raises:
        ValueError: an unknown ``using``.
    """
    check_recall_mode(using)
    out = []
    for p in sorted(memory.ltm, key=lambda p: p.id):
        if using != "perceptual" or p.kind == "perceptual":
            out.append((p.ref, p.concept, p.model))
    if using == "prototypes+exemplars":
        for e in sorted(memory.wm, key=lambda e: e.id):
            out.append((e.ref, e.concept, e.model))
    return out


def score_matrix(models: Sequence, sequences: Sequence[torch.Tensor], bank: HMMBank | None = None) -> torch.Tensor:
    """[N, M] float64 log-likelihoods of ``sequences`` under ``models`` in one batched call (``bank`` reused)."""
    if bank is None:
        bank = HMMBank(list(models))
    with torch.no_grad():
        return bank.log_likelihood(list(sequences)).to(torch.float64)


def best_per_concept(ll: torch.Tensor, column: torch.Tensor, n_concepts: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Eq. 2: per sequence and concept, the best of the concept's models.

    Args:
        ll: ``[N, M]`` log-likelihoods.
        column: ``[M]`` concept column (``0..n_concepts-1``) of each model.
        n_concepts: number of concept columns ``C``.

    Returns:
        ``values [N, C]`` (``-inf`` for a concept without models) and ``model [N, C]``, the index of the first
        model reaching the value (``-1`` for a concept without models).
    """
    member = torch.nn.functional.one_hot(column, n_concepts).T.bool()  # [C, M]
    masked = ll[:, None, :].masked_fill(~member[None], float("-inf"))  # [N, C, M]
    values = masked.amax(-1)
    hit = member[None] & (ll[:, None, :] == values[..., None])
    model = torch.where(hit.any(-1), hit.to(torch.int8).argmax(-1), torch.full_like(values, -1, dtype=torch.long))
    return values, model


def recognize_scores(ll: torch.Tensor, refs: Sequence[ModelRef], concepts: Sequence[Hashable],
                     order: Sequence[Hashable] | None = None) -> list[Recognition]:
    """Eqs. 2-3 for every row of ``ll``.

    Args:
        ll: ``[N, M]`` log-likelihoods of N sequences under M models.
        refs: name of each model.
        concepts: concept of each model.
        order: the concepts in the order ``Recognition.scores`` lists them (default: first appearance).

    Returns:
        One :class:`Recognition` per row; the eq. 3 winner is the best model (ties: the first), its concept
        the recognised one.

    Raises:
        ValueError: a row whose every log-likelihood is ``-inf`` (no model can explain that sequence).
    """
    order = list(dict.fromkeys(concepts)) if order is None else list(order)
    col = {y: k for k, y in enumerate(order)}
    per_concept, _ = best_per_concept(ll, torch.tensor([col[y] for y in concepts], dtype=torch.long), len(order))
    hopeless = (ll == float("-inf")).all(1).nonzero().flatten()
    if len(hopeless):
        raise ValueError(f"sequence {int(hopeless[0])}: no model can explain it (every log-likelihood is -inf); "
                         "its values may be far outside what was learnt")
    out = []
    for r in range(ll.shape[0]):
        row = ll[r]
        best = int(torch.argmax(row))
        out.append(Recognition(
            concept=concepts[best],
            model=refs[best],
            score=float(row[best]),
            scores={y: float(per_concept[r, col[y]]) for y in order},
            log_likelihoods={ref: float(v) for ref, v in zip(refs, row.tolist())},
        ))
    return out


def recognize_batch(
    memory: ConceptMemory,
    sequences: Sequence[torch.Tensor],
    using: RecallMode,
    bank: HMMBank | None = None,
) -> list[Recognition]:
    """Recognise every sequence (already validated) with eqs. 2-3 over ONE [N, M] bank call of the models of
    mode ``using`` (:func:`candidates`)."""
    cands = candidates(memory, using)
    if not cands:
        return [Recognition(None, None, float("-inf"), {}, {}) for _ in sequences]
    ll = score_matrix([c[2] for c in cands], sequences, bank=bank)  # [N, M]
    return recognize_scores(ll, [c[0] for c in cands], [c[1] for c in cands], order=sorted({c[1] for c in cands}))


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
            proto = memory.ltm.prototypes.get(target.model.id)
            if proto is None:
                raise ValueError(f"regenerate: the recognised model perceptual:{target.model.id} is no longer in "
                                 "memory (learning since replaced it); recognise the sequence again")
            if proto.kind != "perceptual" or proto.concept != concept:
                raise ValueError(f"regenerate: model {target.model.id} of this memory is a {proto.kind} prototype "
                                 f"of concept {proto.concept}, not the recognition's perceptual prototype of concept "
                                 f"{concept!r} (a recognition by another learner?)")
        else:
            scored = [(v, ref.id) for ref, v in target.log_likelihoods.items()
                      if ref.kind == "perceptual" and ref.id in memory.ltm.prototypes
                      and memory.ltm[ref.id].concept == concept]
            if scored:
                proto = memory.ltm[max(scored, key=lambda t: (t[0], -t[1]))[1]]
    else:
        if isinstance(target, bool) or not isinstance(target, numbers.Integral):
            raise TypeError(f"regenerate: target must be a concept id (int) or a Recognition, got {target!r}")
        concept = int(target)
        if concept not in memory.concepts:
            raise ValueError(f"regenerate: unknown concept {concept}")
        percs = memory.ltm.perceptual(concept)
        proto = max(percs, key=lambda p: (len(p.sequences), -p.id)) if percs else None
    if proto is None and concept not in memory.concepts:
        raise ValueError(f"regenerate: unknown concept {concept}")
    if length is not None and (isinstance(length, bool) or not isinstance(length, numbers.Integral)
                               or length < 1):
        raise ValueError(f"regenerate: length must be None or an int >= 1, got {length!r}")
    if proto is not None:
        t = int(length) if length is not None else _length_of(proto.sequences)
        traj = proto.model.generalized_trajectory(t)
        return Regeneration("perceptual_prototype", traj, concept, proto.ref)
    return Regeneration("motor_program", memory.concepts[concept].motor_program.clone(), concept, None)
