"""What a reproduction run is asked to do (:class:`ReproduceConfig`) and what it produced (:class:`Reproduction`).

Its own small module so that :mod:`.reproduce` (which runs) and :mod:`.report` (which writes) both use these
types without importing each other. :meth:`ReproduceConfig.check` finds the user's mistakes (a report folder
that is a file, too few folds, a data folder that is missing or holds no data) before anything is computed.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import modalities
from cimodel.hmm.checks import SEED_RANGE

from .dollar1 import dollar1_subject_folders
from .folder import scan_folder
from .fsdd import default_fsdd_folder, scan_fsdd
from .fusion_runs import FusionResult
from .protocol import ExperimentResult
from .scenario2 import ACTIONS, _face_files
from .signs import PAPER_COUNTS

__all__ = ["AUTO", "MAX_SEED", "ReproduceConfig", "ReproduceConfigError", "Reproduction", "SCENARIO1_MODALITIES"]

SCENARIO1_MODALITIES = ("visual", "motor", "auditory")
"""The built-in modalities of Scenario 1; any registered perception modality that reads a signal the generated
signs carry may join them."""

AUTO: Literal["auto"] = "auto"
"""A data folder given as ``"auto"``: the shared copy beside the checkout (``../shared/data/...``) if present."""


MAX_SEED = SEED_RANGE[1]
"""The largest seed of a run: a signed 64-bit int, what torch's generators and the HMM files hold."""


class ReproduceConfigError(ValueError):
    """A reproduction cannot run as asked (a user mistake): the message says what to change."""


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

    def check(self) -> None:
        """Raise :class:`ReproduceConfigError` naming the first mistake; reads folder listings only."""
        if isinstance(self.k, bool) or not isinstance(self.k, int) or self.k < 2:
            raise ReproduceConfigError(f"the number of folds must be an int >= 2, got {self.k!r}")
        if not str(self.out).strip():
            raise ReproduceConfigError("the report folder is an empty path; name a folder (--out DIR)")
        out = Path(self.out)
        for p in (out, *out.parents):
            if p.exists() and not p.is_dir():
                raise ReproduceConfigError(f"the report folder {str(out)!r} cannot be made: {str(p)!r} is a file")
        if isinstance(self.jobs, bool) or not isinstance(self.jobs, int) or self.jobs < 1:
            raise ReproduceConfigError(f"the number of worker processes must be an int >= 1, got {self.jobs!r}")
        wanted = tuple(self.scenario1 or ())
        perception = modalities.names("perception")
        unknown = [m for m in wanted if m not in perception]
        if unknown:
            raise ReproduceConfigError(f"unknown Scenario 1 modalities {unknown}; registered perception modalities: "
                                       f"{perception} (--plugin FILE.py registers your own)")
        fsdd = default_fsdd_folder() if self.fsdd == AUTO else self.fsdd
        if wanted == ("auditory",) and fsdd is None:
            raise ReproduceConfigError("the auditory modality needs an FSDD folder (--fsdd FOLDER)"
                                       + ("; none at ../shared/data/fsdd" if self.fsdd == AUTO else ""))
        for name in perception:  # every learner setting over every modality's defaults, before anything runs
            try:
                modalities.get(name).config(**self.overrides)
            except (TypeError, ValueError) as exc:
                raise ReproduceConfigError(f"learner settings {self.overrides} over the {name} modality's: {exc}") from exc
        if (self.folder is None) != (self.folder_modality is None):
            raise ReproduceConfigError("a folder run needs both the folder (--data DIR) and its modality (--modality)")
        if self.folder_modality is not None and self.folder_modality not in perception:
            raise ReproduceConfigError(f"unknown modality {self.folder_modality!r}; registered perception "
                                       f"modalities: {perception} (--plugin FILE.py registers your own)")
        try:
            if self.fsdd not in (None, AUTO):
                scan_fsdd(self.fsdd)
            if self.dollar1 not in (None, AUTO):
                dollar1_subject_folders(self.dollar1)
        except ValueError as exc:
            raise ReproduceConfigError(str(exc)) from None
        if self.folder is not None and not Path(self.folder).is_dir():
            raise ReproduceConfigError(f"the recordings folder {str(self.folder)!r} does not exist")
        try:
            if self.folder is not None:
                scan_folder(self.folder)  # its layout: concept folders, recordings of known types (listing only)
        except ValueError as exc:
            raise ReproduceConfigError(str(exc)) from None
        if self.faces_dir is not None and not Path(self.faces_dir).is_dir():
            raise ReproduceConfigError(f"the faces folder {str(self.faces_dir)!r} does not exist")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or not 0 <= self.seed <= MAX_SEED:
            raise ReproduceConfigError(f"the seed must be an int in [0, 2**63 - 1], got {self.seed!r}")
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
