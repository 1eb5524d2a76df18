"""What a reproduction run is asked to do (:class:`ReproduceConfig`) and what it produced (:class:`Reproduction`).

Its own small module so that :mod:`.reproduce` (which runs) and :mod:`.report` (which writes) both use these
types without importing each other. :meth:`ReproduceConfig.check` finds the user's mistakes (a report folder
that is a file, too few folds, a data folder that is missing or holds no data) before anything is computed.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .dollar1 import dollar1_subject_folders
from .fsdd import scan_fsdd
from .protocol import ExperimentResult, FusionResult
from .scenario2 import ACTIONS, _face_files
from .signs import PAPER_COUNTS

__all__ = ["ReproduceConfig", "ReproduceConfigError", "Reproduction", "SCENARIO1_MODALITIES"]

SCENARIO1_MODALITIES = ("visual", "motor", "auditory")


class ReproduceConfigError(ValueError):
    """A reproduction cannot run as asked (a user mistake): the message says what to change."""


@dataclass
class ReproduceConfig:
    """One reproduction run: output folder, data folders, protocol and which scenarios run.

    ``overrides`` are :class:`~cimodel.config.LearnerConfig` settings applied over every modality's defaults.
    """

    out: Path
    fsdd: Path | None = None
    dollar1: Path | None = None
    k: int = 5
    seed: int = 0
    dollar1_reps: int = 2
    dollar1_speeds: tuple[str, ...] = ("medium",)
    compare_without_cp: bool = True
    baselines: bool = True
    finetune: bool = True
    finetune_epochs: int = 5  # Lightning fine-tuning epochs per fold (each ~2 s on one core)
    scenario1: tuple[str, ...] | None = ("visual", "motor", "auditory")  # modalities; None skips Scenario 1
    scenario2: bool = True
    faces_dir: Path | None = None
    sign_counts: dict[tuple[str, str], int] | None = None  # None: the paper's 210 (Sec. V-A)
    scenario2_per_action: int = 15  # Sec. VI: 15 demonstrations per action
    overrides: dict[str, Any] = field(default_factory=dict)  # LearnerConfig settings over the paper's values

    def check(self) -> None:
        """Raise :class:`ReproduceConfigError` naming the first mistake; reads folder listings only."""
        if isinstance(self.k, bool) or not isinstance(self.k, int) or self.k < 2:
            raise ReproduceConfigError(f"the number of folds must be an int >= 2, got {self.k!r}")
        out = Path(self.out)
        for p in (out, *out.parents):
            if p.exists() and not p.is_dir():
                raise ReproduceConfigError(f"the report folder {str(out)!r} cannot be made: {str(p)!r} is a file")
        wanted = tuple(self.scenario1 or ())
        unknown = [m for m in wanted if m not in SCENARIO1_MODALITIES]
        if unknown:
            raise ReproduceConfigError(f"unknown Scenario 1 modalities {unknown}; choose from {SCENARIO1_MODALITIES}")
        if wanted == ("auditory",) and self.fsdd is None:
            raise ReproduceConfigError("the auditory modality needs an FSDD folder (--fsdd FOLDER)")
        try:
            if self.fsdd is not None:
                scan_fsdd(self.fsdd)
            if self.dollar1 is not None:
                dollar1_subject_folders(self.dollar1)
        except ValueError as exc:
            raise ReproduceConfigError(str(exc)) from None
        if self.faces_dir is not None and not Path(self.faces_dir).is_dir():
            raise ReproduceConfigError(f"the faces folder {str(self.faces_dir)!r} does not exist")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise ReproduceConfigError(f"the seed must be an int >= 0, got {self.seed!r}")
        try:
            if self.faces_dir is not None and self.scenario2:
                _face_files(Path(self.faces_dir))  # every expression folder holds images (listing only)
        except ValueError as exc:
            raise ReproduceConfigError(str(exc)) from None
        sizes = {"Scenario 1": sum((self.sign_counts or PAPER_COUNTS).values()) if wanted else None,
                 "Scenario 2": len(ACTIONS) * self.scenario2_per_action if self.scenario2 else None}
        for name, n in sizes.items():
            if n is not None and n < self.k:
                raise ReproduceConfigError(f"{self.k} folds need at least {self.k} demonstrations; {name} has {n}")


@dataclass
class Reproduction:
    """Results of a run: experiments by name, fusion, the $1 experiments, fine-tuning rows, timings, notes."""

    experiments: dict[str, ExperimentResult] = field(default_factory=dict)
    fusion: FusionResult | None = None
    dollar1: dict[str, ExperimentResult] = field(default_factory=dict)
    finetune: list[dict[str, Any]] = field(default_factory=list)
    timings: dict[str, float] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)
    figures: list[str] = field(default_factory=list)
