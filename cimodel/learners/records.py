"""Per-step learning records (what the paper's Figs. 6(a), 6(b), 11(a), 11(b) plot)."""
from __future__ import annotations

from dataclasses import asdict, dataclass, field, fields
from typing import Any, Literal, get_args

Branch = Literal["absorbed", "exemplar", "new_concept"]

__all__ = ["Branch", "StepOutcome", "StepRecord"]


@dataclass
class StepOutcome:
    """What the learning part of one step did (Alg. 1 lines 6-17 or 22-24), before it is recorded.

    Attributes:
        branch: ``"absorbed"``, ``"exemplar"`` or ``"new_concept"``.
        created, updated, merged: perceptual prototypes made, updated, merged by Try_Clustering (merged also
            counts the merges of ``LearnerConfig.split_test``).
        split: perceptual prototypes replaced by their two halves (``LearnerConfig.split_test``).
        consumed: exemplars that left WM into those prototypes.
        clustered: whether Try_Clustering ran (the concept had more than Num_th exemplars).
    """

    branch: Branch
    created: int = 0
    updated: int = 0
    merged: int = 0
    split: int = 0
    consumed: int = 0
    clustered: bool = False


@dataclass
class StepRecord:
    """What one demonstration did to the memory.

    ``branch``: ``"absorbed"`` (Alg. 1 line 8), ``"exemplar"`` (lines 10-12) or ``"new_concept"`` (lines 22-24).
    ``first_reward``: RBCIL, the teacher's first reinforcement (+1/-1; -1 when nothing could be performed, i.e.
    an empty memory, with ``n_tries == 0``); EBCIL, the +1/-1 recognition score taken before learning (Sec. VI-A).
    ``n_tries``: concepts performed, the rewarded one included (0 for EBCIL). ``tried``: those concepts in order.
    ``winning_model``: ``"kind:id"`` of the model whose concept was rewarded (None for a new concept).
    Sizes are taken after the step.
    """

    step: int
    concept: int
    created_concept: bool
    first_reward: int
    n_tries: int
    branch: Branch
    wm_size: int
    ltm_size: int
    n_concepts: int
    n_perceptual: int
    prototypes_created: int = 0
    prototypes_updated: int = 0
    prototypes_merged: int = 0
    prototypes_split: int = 0
    exemplars_consumed: int = 0
    clustered: bool = False
    winning_model: str | None = None
    tried: list[int] = field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "StepRecord":
        """Rebuild a record from :meth:`to_dict`, checking every field's type and range.

        Raises:
            TypeError: not a dict, or unknown or missing fields.
            ValueError: a field of the wrong type or out of range (e.g. ``n_tries`` < 0, an unknown branch).
        """
        if not isinstance(d, dict):
            raise TypeError(f"a step record must be a dict, got {type(d).__name__}")
        rec = cls(**d)
        for f in fields(cls):
            v = getattr(rec, f.name)
            if f.name in ("created_concept", "clustered"):
                ok = isinstance(v, bool)
            elif f.name == "first_reward":
                ok = _is_int(v) and v in (1, -1)
            elif f.name == "branch":
                ok = v in get_args(Branch)
            elif f.name == "winning_model":
                ok = v is None or (isinstance(v, str) and len(v) < 100)
            elif f.name == "tried":
                ok = isinstance(v, list) and all(_is_int(y) and y >= 0 for y in v)
            else:  # counts, sizes, ids
                ok = _is_int(v) and v >= 0
            if not ok:
                raise ValueError(f"step record field {f.name} = {v!r} is not valid")
        if rec.n_tries != len(rec.tried):
            raise ValueError(f"step record: n_tries = {rec.n_tries} but {len(rec.tried)} concepts tried")
        return rec


def _is_int(v: Any) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)
