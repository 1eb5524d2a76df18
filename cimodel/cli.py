"""The ``cimodel`` command."""

from __future__ import annotations

import argparse
import importlib
import importlib.util
import sys
from pathlib import Path
from typing import Callable, NoReturn

import torch

import modalities
from cimodel.config import parse_settings
from cimodel.experiments.data import DataError
from cimodel.experiments.dollar1 import default_dollar1_folder
from cimodel.experiments.reproduce import reproduce
from cimodel.experiments.reproduction import AUTO, ReproduceConfig, ReproduceConfigError
from cimodel.experiments.runner import default_jobs
from cimodel.hmm import GaussianHMM, HMMBank, fit_models
from cimodel.hmm.checks import SEED_RANGE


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
    try:
        overrides = parse_settings(args.settings)
    except ValueError as exc:
        raise ReproduceConfigError(f"--set: {exc}") from exc
    torch.set_num_threads(args.threads)
    jobs = default_jobs(args.threads) if args.jobs is None else args.jobs
    return ReproduceConfig(out=Path(args.out), fsdd=_data_folder(args.fsdd, "FSDD"),
                           dollar1=_data_folder(getattr(args, "dollar1", "none"), "$1 unistroke"), k=args.folds,
                           seed=args.seed, compare_without_cp=not args.no_compare, baselines=not args.no_baselines,
                           finetune=not args.no_finetune, faces_dir=_folder(args.faces, "faces"), jobs=jobs,
                           overrides=overrides, **parts)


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
        cfg = _config(args, scenario1=mods, scenario2=False)
        cfg.dollar1 = None
    elif args.what == "scenario2":
        cfg = _config(args, scenario1=None, scenario2=True)
        cfg.dollar1, cfg.fsdd = None, None
    elif args.what == "folder":
        if args.data is None or args.modality in (None, "all"):
            raise ReproduceConfigError("run folder needs --data DIR and --modality NAME "
                                       f"(registered perception modalities: {', '.join(perception)})")
        cfg = _config(args, scenario1=None, scenario2=False, folder=_folder(args.data, "recordings"),
                      folder_modality=args.modality)
        cfg.dollar1, cfg.fsdd = None, None
    else:
        if args.dollar1 in (None, "none"):
            raise ReproduceConfigError("run dollar1 needs --dollar1 FOLDER (or 'auto')")
        if args.dollar1 == AUTO and default_dollar1_folder() is None:
            raise ReproduceConfigError("no $1 unistroke folder found at ../shared/data/dollar1_unistroke; "
                                       "pass --dollar1 FOLDER")
        cfg = _config(args, scenario1=None, scenario2=False)
        cfg.fsdd = None
    return _run_and_report(cfg, args.quiet)


def _folder(value: str | None, what: str) -> Path | None:
    if value is None:
        return None
    p = Path(value)
    if not p.is_dir():
        raise ReproduceConfigError(f"the {what} folder {value!r} does not exist")
    return p


def load_plugins(specs: list[str] | None) -> None:
    """Import each ``--plugin``: a Python file or an importable module that registers modalities.

    Raises:
        ReproduceConfigError: a missing file, a name that cannot be imported, or a plugin that fails on import
            (naming the plugin and the exception's first line).
    """
    for spec in specs or []:
        if not spec.strip():
            raise ReproduceConfigError("--plugin needs a Python file or a module name, got an empty one")
        path = Path(spec)
        as_file = spec.endswith(".py") or path.is_file()
        if as_file and not (path.is_file() and path.suffix == ".py"):
            raise ReproduceConfigError(f"plugin file {spec!r} " + ("is not a Python file (.py)" if path.is_file()
                                                                   else "does not exist"))
        name = f"cimodel_plugin_{path.stem}"
        try:
            if as_file:
                module_spec = importlib.util.spec_from_file_location(name, path)
                sys.modules[name] = importlib.util.module_from_spec(module_spec)
                module_spec.loader.exec_module(sys.modules[name])
            else:
                importlib.import_module(spec)
        except Exception as exc:  # a SyntaxError in it, what it raises on import, a relative or unknown name...
            if as_file:
                sys.modules.pop(name, None)
            first = (str(exc).strip().splitlines() or [""])[0]
            raise ReproduceConfigError(f"cannot import plugin {spec!r}: {type(exc).__name__}: {first}") from None


class _Parser(argparse.ArgumentParser):
    """argparse with every error as ONE line ``cimodel: error: ...`` and exit status 2 (usage: ``--help``)."""

    def error(self, message: str) -> NoReturn:
        _fail(f"{message} (see cimodel --help)")


def _fail(message: str) -> NoReturn:
    print(f"cimodel: error: {message}", file=sys.stderr)
    sys.exit(2)


def _int_in(low: int, high: int | None = None) -> Callable[[str], int]:
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
        if value < low:
            raise argparse.ArgumentTypeError(f"must be at least {low}, got {value}")
        if high is not None and value > high:
            raise argparse.ArgumentTypeError(f"must be at most {high}, got {value}")
        return value
    parse.__name__ = f"int >= {low}"
    return parse


def _out_folder(text: str) -> str:
    """``--out``: any path but an empty one (which would mean the current directory)."""
    if not text.strip():
        raise argparse.ArgumentTypeError("empty path; name the report folder")
    return text


def _teach(args: argparse.Namespace) -> int:
    """``cimodel teach``: the local web app (Algorithm 1 with a person as the teacher); needs the [app] extra."""
    import socket

    try:
        import uvicorn

        from cimodel.app.server import create_app
    except ImportError as exc:  # the [app] extra is optional
        _fail(f"`cimodel teach` needs the app extra (pip install 'cimodel[app]'): {exc}")
    from cimodel.app.session import SessionError, TeachingSession

    if not 0 < args.port < 65536:
        _fail(f"--port must be in 1..65535, got {args.port}")
    try:
        with socket.create_server((args.host, args.port)):
            pass
    except OSError as exc:
        _fail(f"cannot listen on {args.host}:{args.port}: {exc.strerror or exc}")
    torch.set_num_threads(1)
    try:
        session = TeachingSession(args.modality, memory=args.memory)
    except SessionError as exc:
        _fail(str(exc))
    host = f"[{args.host}]" if ":" in args.host else args.host
    steps = len(next(iter(session.learners.values())).history)
    print(f"cimodel teach ({args.modality}): open http://{host}:{args.port}/ in a browser"
          + (f"; memory {args.memory} ({steps} steps so far, autosaved)" if args.memory else "") + "; Ctrl-C stops")
    uvicorn.run(create_app(session, allowed_hosts=[args.host, host]), host=args.host, port=args.port,
                log_level="warning")
    return 0


def build_parser() -> argparse.ArgumentParser:
    """The ``cimodel`` argument parser (``demo``, ``reproduce``, ``run``, ``teach``)."""
    p = _Parser(prog="cimodel", description="Conceptual imitation learning toolkit")
    sub = p.add_subparsers(dest="command", required=True)
    d = sub.add_parser("demo", help="fit, score and sample small HMMs on generated data (a smoke test of the engine)")
    d.add_argument("--states", type=_int_in(1), default=10)
    d.add_argument("--seed", type=_int_in(*SEED_RANGE), default=0)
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
    t = sub.add_parser("teach", help="teach the robot yourself in a local web app (Algorithm 1 live; [app] extra)")
    t.add_argument("--modality", default="visual", choices=["visual", "auditory", "both"],
                   help="what a demonstration is: a drawn gesture, a spoken word, or both (fusion)")
    t.add_argument("--memory", default=None, help="memory file: loaded when it exists, saved after every step")
    t.add_argument("--host", default="127.0.0.1", help="address to bind (default: localhost only)")
    t.add_argument("--port", type=int, default=8765)
    t.set_defaults(func=_teach)
    return p


def _dollar1_option(p: argparse.ArgumentParser) -> None:
    p.add_argument("--dollar1", default=AUTO, help="$1 unistroke logs (a folder holding xml_logs/): 'auto' (default) "
                   "uses ../shared/data/dollar1_unistroke when it is there and says so when it is not; 'none' skips them")


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", required=True, type=_out_folder, help="report folder to write (a finished run replaces "
                   "the previous run's report.md, metrics.json, timings.json and figures/ at once; other files stay)")
    p.add_argument("--fsdd", default=AUTO, help="FSDD-format spoken digits ({digit}_{speaker}_{index}.wav) for the "
                   "auditory modality: 'auto' (default) uses ../shared/data/fsdd when it is there; 'none' skips it")
    p.add_argument("--faces", default=None, help="real face images for Scenario 2's effects: "
                   "FACES/<angry|unhappy|happy>/*.png (the reactions to Anger, Unhappiness and Happiness; Love's "
                   "is a caress on the touch sensor); any other sub-folder, e.g. neutral/, trains the recogniser only")
    p.add_argument("--folds", type=_int_in(2), default=5, help="cross-validation folds (paper: 5)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=_int_in(1), default=1,
                   help="torch threads per process (1 is steadier for these small HMMs)")
    p.add_argument("--jobs", type=_int_in(1), default=None, help="worker processes for the folds (default: "
                   "one per CPU available; the results do not depend on it)")
    p.add_argument("--plugin", action="append", default=[], metavar="FILE.py|MODULE",
                   help="import this first (e.g. a file that calls modalities.register); repeatable")
    p.add_argument("--set", action="append", default=[], metavar="NAME=VALUE", dest="settings",
                   help="a LearnerConfig setting over every modality's defaults, e.g. --set consolidation=end or "
                        "--set k_cutoff=0.7 (repeatable; report.md and metrics.json record them)")
    p.add_argument("--no-compare", action="store_true", help="skip the run without conceptual prototypes")
    p.add_argument("--no-baselines", action="store_true", help="skip the batch baselines")
    p.add_argument("--no-finetune", action="store_true", help="skip the discriminative fine-tuning run")
    p.add_argument("--quiet", action="store_true", help="no progress lines or bars")


def main(argv: list[str] | None = None) -> int:
    """Run the command; a user mistake or bad data (:class:`~cimodel.experiments.data.DataError`) ends as one line
    ``cimodel: error: ...`` with status 2, Ctrl-C as one line with status 130."""
    try:
        args = build_parser().parse_args(argv)
        load_plugins(getattr(args, "plugin", None))
        return int(args.func(args) or 0)
    except ReproduceConfigError as exc:
        _fail(str(exc))
    except DataError as exc:  # bad data found while running (a corrupt file, too few demonstrations...)
        _fail(" ".join(str(exc).split()))
    except KeyboardInterrupt:
        print("cimodel: interrupted (nothing of this run was kept)", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
