"""What a reproduction run is asked to do (:class:`ReproduceConfig`) and what it produced (:class:`Reproduction`).

Its own small module so that :mod:`.reproduce` (which runs) and :mod:`.report` (which writes) both use these
types without importing each other.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .protocol import ExperimentResult, FusionResult

__all__ = ["ReproduceConfig", "Reproduction"]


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
