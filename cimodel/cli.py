"""The ``cimodel`` command."""

from __future__ import annotations

import argparse
import importlib
import importlib.util
import sys
from pathlib import Path

import torch

import modalities
from cimodel.experiments.reproduce import reproduce
from cimodel.experiments.reproduction import AUTO, ReproduceConfig
from cimodel.experiments.runner import default_jobs
from cimodel.hmm import GaussianHMM, HMMBank, fit_models


def _demo(args: argparse.Namespace) -> int:
    """Fit, score and sample small HMMs on generated data (a smoke test of the engine)."""
    torch.manual_seed(args.seed)
    g = torch.Generator().manual_seed(args.seed)
    t = torch.linspace(0, 1, 60, dtype=torch.float64)
    shapes = {
        "circle": torch.stack([torch.cos(2 * torch.pi * t), torch.sin(2 * torch.pi * t)], 1),
        "line": torch.stack([t, t], 1),
        "wave": torch.stack([t, torch.sin(4 * torch.pi * t)], 1),
    }
    groups = {k: [v + 0.05 * torch.randn(v.shape, generator=g, dtype=v.dtype) for _ in range(8)] for k, v in shapes.items()}
    models = fit_models([GaussianHMM(args.states, 2) for _ in shapes], list(groups.values()))
    bank = HMMBank(models)
    tests = [v + 0.05 * torch.randn(v.shape, generator=g, dtype=v.dtype) for v in shapes.values()]
    with torch.no_grad():
        ll = bank.log_likelihood(tests)
    names = list(shapes)
    for i, name in enumerate(names):
        print(f"{name:>7}: recognised as {names[int(ll[i].argmax())]}  (log-likelihoods {[round(float(v), 1) for v in ll[i]]})")
    x, states = models[0].sample(20, g)
    print(f"sampled 20 frames from the '{names[0]}' model; states {states.tolist()}")
    return 0


def _data_folder(value: str | None, what: str) -> Path | str | None:
    """A data folder option: ``auto`` (the shared copy, if present), ``none`` or a folder that must exist."""
    if value is None or value == "none":
        return None
    if value == AUTO:
        return AUTO
    return _folder(value, what)


def _config(args: argparse.Namespace, **parts) -> ReproduceConfig:
    torch.set_num_threads(args.threads)
    jobs = default_jobs(args.threads) if args.jobs is None else args.jobs
    return ReproduceConfig(out=Path(args.out), fsdd=_data_folder(args.fsdd, "FSDD"),
                           dollar1=_data_folder(getattr(args, "dollar1", "none"), "$1 unistroke"), k=args.folds,
                           seed=args.seed, compare_without_cp=not args.no_compare, baselines=not args.no_baselines,
                           finetune=not args.no_finetune, faces_dir=_folder(args.faces, "faces"), jobs=jobs, **parts)


def _run_and_report(cfg: ReproduceConfig, quiet: bool) -> int:
    rep = reproduce(cfg, progress=not quiet)
    print(f"report: {cfg.out / 'report.md'}  metrics: {cfg.out / 'metrics.json'}  "
          f"figures: {len(rep.figures)} PNG files in {cfg.out / 'figures'}")
    return 0


def _reproduce(args: argparse.Namespace) -> int:
    """The paper's scenarios end to end; writes DIR/report.md, DIR/metrics.json and DIR/figures/*.png."""
    if args.no_real:
        args.fsdd = args.dollar1 = "none"
    cfg = _config(args)
    if args.no_real:
        cfg.skipped.update({"auditory": "real data skipped with --no-real (FSDD spoken digits)",
                            "dollar1": "real data skipped with --no-real ($1 unistroke logs)"})
    return _run_and_report(cfg, args.quiet)


def _run(args: argparse.Namespace) -> int:
    """One scenario (or some modalities of Scenario 1), the $1 experiment, or a folder of one's own recordings."""
    perception = modalities.names("perception")
    if args.what == "scenario1":
        signs = [m for m in perception if modalities.get(m).signal]  # those the generated signs carry a signal for
        mods = tuple(signs) if args.modality in (None, "all") else tuple(args.modality.split(","))
        unknown = [m for m in mods if m not in perception]
        if unknown:
            _usage_error(f"unknown modality {unknown[0]!r}; registered perception modalities: "
                         f"{', '.join(perception)} (--plugin FILE.py registers your own)")
        cfg = _config(args, scenario1=mods, scenario2=False)
        cfg.dollar1 = None
    elif args.what == "scenario2":
        cfg = _config(args, scenario1=None, scenario2=True)
        cfg.dollar1, cfg.fsdd = None, None
    elif args.what == "folder":
        if args.data is None or args.modality in (None, "all"):
            _usage_error("run folder needs --data DIR and --modality NAME "
                         f"(registered perception modalities: {', '.join(perception)})")
        if args.modality not in perception:
            _usage_error(f"unknown modality {args.modality!r}; registered perception modalities: "
                         f"{', '.join(perception)} (--plugin FILE.py registers your own)")
        cfg = _config(args, scenario1=None, scenario2=False, folder=_folder(args.data, "recordings"),
                      folder_modality=args.modality)
        cfg.dollar1, cfg.fsdd = None, None
    else:
        if args.dollar1 in (None, "none"):
            _usage_error("cimodel run dollar1 needs --dollar1 FOLDER (or 'auto')")
        cfg = _config(args, scenario1=None, scenario2=False)
        cfg.fsdd = None
    return _run_and_report(cfg, args.quiet)


def _folder(value: str | None, what: str) -> Path | None:
    if value is None:
        return None
    p = Path(value)
    if not p.is_dir():
        raise SystemExit(f"cimodel: the {what} folder {value!r} does not exist")
    return p


def _usage_error(message: str) -> None:
    """One line ``cimodel: error: ...`` on stderr, exit status 2 (argparse's convention for usage errors)."""
    print(f"cimodel: error: {message}", file=sys.stderr)
    raise SystemExit(2)


def load_plugins(specs: list[str] | None) -> None:
    """Import each ``--plugin``: a Python file or an importable module that registers modalities."""
    for spec in specs or []:
        path = Path(spec)
        if spec.endswith(".py") or path.is_file():
            if not path.is_file():
                _usage_error(f"plugin file {spec!r} does not exist")
            module_spec = importlib.util.spec_from_file_location(f"cimodel_plugin_{path.stem}", path)
            module = importlib.util.module_from_spec(module_spec)
            sys.modules[module_spec.name] = module
            module_spec.loader.exec_module(module)
        else:
            importlib.import_module(spec)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="cimodel", description="Conceptual imitation learning toolkit")
    sub = p.add_subparsers(dest="command", required=True)
    d = sub.add_parser("demo", help="fit, score and sample small HMMs on generated data (a smoke test of the engine)")
    d.add_argument("--states", type=int, default=10)
    d.add_argument("--seed", type=int, default=0)
    d.set_defaults(func=_demo)
    r = sub.add_parser("reproduce", help="run the paper's scenarios on generated data and on the real data found "
                       "(FSDD, $1) and write the report (figures, tables, metrics.json)")
    _common(r)
    _dollar1_option(r)
    r.add_argument("--no-real", action="store_true", help="generated data only: skip the FSDD and $1 real data")
    r.set_defaults(func=_reproduce)
    u = sub.add_parser("run", help="run one scenario, some modalities of Scenario 1, the $1 experiment, or your own "
                       "recordings (folder)")
    u.add_argument("what", choices=["scenario1", "scenario2", "dollar1", "folder"])
    u.add_argument("--modality", default=None,
                   help="scenario1: a registered perception modality, several joined by commas, or 'all' (default: "
                   "every one that reads a trajectory, joint angles or speech); "
                   "folder: the modality of the recordings (required)")
    u.add_argument("--data", default=None, help="folder: DIR/<concept>/[<variant>/]<recording> (one file per "
                   "demonstration: .npy, .csv/.tsv/.txt tables, .wav, videos)")
    _common(u)
    _dollar1_option(u)
    u.set_defaults(func=_run)
    return p


def _dollar1_option(p: argparse.ArgumentParser) -> None:
    p.add_argument("--dollar1", default=AUTO, help="$1 unistroke logs (a folder holding xml_logs/): 'auto' (default) "
                   "uses ../shared/data/dollar1_unistroke when it is there and says so when it is not; 'none' skips them")


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", required=True, help="report folder to write")
    p.add_argument("--fsdd", default=AUTO, help="FSDD-format spoken digits ({digit}_{speaker}_{index}.wav) for the "
                   "auditory modality: 'auto' (default) uses ../shared/data/fsdd when it is there; 'none' skips it")
    p.add_argument("--faces", default=None, help="real face images for Scenario 2's effects: "
                   "FACES/<angry|unhappy|happy>/*.png (the reactions to Anger, Unhappiness and Happiness; Love's "
                   "is a caress on the touch sensor); any other sub-folder, e.g. neutral/, trains the recogniser only")
    p.add_argument("--folds", type=int, default=5, help="cross-validation folds (paper: 5)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=1, help="torch threads per process (1 is steadier for these small HMMs)")
    p.add_argument("--jobs", type=int, default=None, help="worker processes for the folds (default: one per CPU "
                   "available; the results do not depend on it)")
    p.add_argument("--plugin", action="append", default=[], metavar="FILE.py|MODULE",
                   help="import this first (e.g. a file that calls modalities.register); repeatable")
    p.add_argument("--no-compare", action="store_true", help="skip the run without conceptual prototypes")
    p.add_argument("--no-baselines", action="store_true", help="skip the batch baselines")
    p.add_argument("--no-finetune", action="store_true", help="skip the discriminative fine-tuning run")
    p.add_argument("--quiet", action="store_true", help="no progress lines or bars")


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    load_plugins(getattr(args, "plugin", None))
    return int(args.func(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
