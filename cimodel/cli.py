"""The ``cimodel`` command."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import torch

from cimodel.experiments.dollar1 import default_dollar1_folder
from cimodel.experiments.reproduce import reproduce
from cimodel.experiments.reproduction import ReproduceConfig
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


def _config(args: argparse.Namespace, **parts) -> ReproduceConfig:
    torch.set_num_threads(args.threads)
    dollar1 = getattr(args, "dollar1", "none")
    if dollar1 == "auto":
        dollar1 = default_dollar1_folder()
    elif dollar1 in (None, "none"):
        dollar1 = None
    else:
        dollar1 = _folder(dollar1, "$1 unistroke")
    return ReproduceConfig(out=Path(args.out), fsdd=_folder(args.fsdd, "FSDD"), dollar1=dollar1, k=args.folds,
                           seed=args.seed, compare_without_cp=not args.no_compare, baselines=not args.no_baselines,
                           finetune=not args.no_finetune, faces_dir=_folder(args.faces, "faces"), **parts)


def _run_and_report(cfg: ReproduceConfig, quiet: bool) -> int:
    rep = reproduce(cfg, progress=not quiet)
    print(f"report: {cfg.out / 'report.md'}  metrics: {cfg.out / 'metrics.json'}  "
          f"figures: {len(rep.figures)} PNG files in {cfg.out / 'figures'}")
    return 0


def _reproduce(args: argparse.Namespace) -> int:
    """The paper's scenarios end to end; writes DIR/report.md, DIR/metrics.json and DIR/figures/*.png."""
    return _run_and_report(_config(args), args.quiet)


def _run(args: argparse.Namespace) -> int:
    """One scenario (or one modality of Scenario 1, or the $1 experiment) with its own report folder."""
    if args.what == "scenario1":
        mods = ("visual", "motor", "auditory") if args.modality == "all" else (args.modality,)
        cfg = _config(args, scenario1=mods, scenario2=False)
        cfg.dollar1 = None
    elif args.what == "scenario2":
        cfg = _config(args, scenario1=None, scenario2=True)
        cfg.dollar1 = None
    else:
        if args.dollar1 in (None, "none"):
            raise SystemExit("cimodel run dollar1 needs --dollar1 FOLDER (or 'auto')")
        cfg = _config(args, scenario1=None, scenario2=False)
        if cfg.dollar1 is None:
            raise SystemExit("cimodel: no $1 unistroke folder found; pass --dollar1 FOLDER")
    return _run_and_report(cfg, args.quiet)


def _folder(value: str | None, what: str) -> Path | None:
    if value is None:
        return None
    p = Path(value)
    if not p.is_dir():
        raise SystemExit(f"cimodel: the {what} folder {value!r} does not exist")
    return p


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="cimodel", description="Conceptual imitation learning toolkit")
    sub = p.add_subparsers(dest="command", required=True)
    d = sub.add_parser("demo", help="fit, score and sample small HMMs on generated data")
    d.add_argument("--states", type=int, default=10)
    d.add_argument("--seed", type=int, default=0)
    d.set_defaults(func=_demo)
    r = sub.add_parser("reproduce", help="run the paper's scenarios and write the report (figures, tables, metrics.json)")
    _common(r)
    r.add_argument("--dollar1", default="none", help="$1 unistroke logs folder for the real-trajectory experiment; "
                   "'auto' uses ../shared/data/dollar1_unistroke; 'none' (default) skips it")
    r.set_defaults(func=_reproduce)
    u = sub.add_parser("run", help="run one scenario, one modality of Scenario 1, or the $1 experiment")
    u.add_argument("what", choices=["scenario1", "scenario2", "dollar1"])
    u.add_argument("--modality", default="all", choices=["visual", "motor", "auditory", "all"],
                   help="Scenario 1 modality (auditory needs --fsdd)")
    _common(u)
    u.add_argument("--dollar1", default="auto", help="$1 unistroke logs folder for 'run dollar1' ('auto': ../shared/data)")
    u.set_defaults(func=_run)
    return p


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", required=True, help="report folder to write")
    p.add_argument("--fsdd", default=None, help="FSDD-format folder of spoken digits ({digit}_{speaker}_{index}.wav): "
                   "adds the auditory modality")
    p.add_argument("--faces", default=None, help="real face images faces/<angry|unhappy|happy|neutral>/*.png for Scenario 2")
    p.add_argument("--folds", type=int, default=5, help="cross-validation folds (paper: 5)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=1, help="torch threads (1 is steadier for these small HMMs)")
    p.add_argument("--no-compare", action="store_true", help="skip the run without conceptual prototypes")
    p.add_argument("--no-baselines", action="store_true", help="skip the batch baselines")
    p.add_argument("--no-finetune", action="store_true", help="skip the discriminative fine-tuning run")
    p.add_argument("--quiet", action="store_true", help="no progress bars")


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return int(args.func(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
