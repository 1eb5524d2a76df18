"""What a reproduction run is asked to do (:class:`ReproduceConfig`) and what it produced (:class:`Reproduction`).

Its own small module so that :mod:`.reproduce` (which runs) and :mod:`.report` (which writes) both use these
types without importing each other.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from .protocol import ExperimentResult, FusionResult

__all__ = ["AUTO", "ReproduceConfig", "Reproduction"]

AUTO: Literal["auto"] = "auto"
"""A data folder given as ``"auto"``: the shared copy beside the checkout (``../shared/data/...``) if present."""


@dataclass
class ReproduceConfig:
    """One reproduction run: output folder, data folders, protocol and which scenarios run.

    ``fsdd`` / ``dollar1``: a folder, :data:`AUTO` (the shared copy if present; the run says so when it is not)
    or None. ``folder`` + ``folder_modality``: one's own recordings (:func:`.folder.load_folder`).
    ``overrides`` are :class:`~cimodel.config.LearnerConfig` settings applied over every modality's defaults.
    ``jobs``: worker processes (1: everything in this process; the results do not depend on it).
    ``skipped``: experiments the caller left out, with the reason (reported as ``{"skipped": reason}``).
    """

    out: Path
    fsdd: Path | Literal["auto"] | None = None
    dollar1: Path | Literal["auto"] | None = None
    folder: Path | None = None
    folder_modality: str | None = None
    jobs: int = 1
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
    skipped: dict[str, str] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if isinstance(self.jobs, bool) or not isinstance(self.jobs, int) or self.jobs < 1:
            raise ValueError(f"jobs must be a positive int, got {self.jobs!r}")
        if (self.folder is None) != (self.folder_modality is None):
            raise ValueError("a folder run needs both folder and folder_modality")


@dataclass
class Reproduction:
    """Results of a run: experiments by name, fusion, the $1 experiments, one's own folder, fine-tuning rows,
    timings, notes; ``skipped`` experiment -> why it did not run; ``real`` the real data sets used (folder, size)."""

    experiments: dict[str, ExperimentResult] = field(default_factory=dict)
    fusion: FusionResult | None = None
    dollar1: dict[str, ExperimentResult] = field(default_factory=dict)
    folder: dict[str, ExperimentResult] = field(default_factory=dict)
    skipped: dict[str, str] = field(default_factory=dict)
    real: dict[str, dict[str, Any]] = field(default_factory=dict)
    finetune: list[dict[str, Any]] = field(default_factory=list)
    timings: dict[str, float] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)
    figures: list[str] = field(default_factory=list)
