"""The ``cimodel`` command."""

from __future__ import annotations

import argparse
import sys

import torch


def _demo(args: argparse.Namespace) -> int:
    """Fit, score and sample small HMMs on generated data (a smoke test of the engine)."""
    from cimodel.hmm import GaussianHMM, HMMBank, fit_models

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


def _reproduce(args: argparse.Namespace) -> int:
    """The paper's scenarios end to end; writes DIR/report.md, DIR/metrics.json and DIR/figures/*.png."""
    from pathlib import Path

    from cimodel.experiments.dollar1 import default_dollar1_folder
    from cimodel.experiments.reproduce import ReproduceConfig, reproduce

    torch.set_num_threads(args.threads)
    fsdd = _folder(args.fsdd, "FSDD")
    if args.dollar1 == "auto":
        dollar1 = default_dollar1_folder()
    elif args.dollar1 in (None, "none"):
        dollar1 = None
    else:
        dollar1 = _folder(args.dollar1, "$1 unistroke")
    cfg = ReproduceConfig(out=Path(args.out), fsdd=fsdd, dollar1=dollar1, k=args.folds, seed=args.seed,
                          compare_without_cp=not args.no_compare, baselines=not args.no_baselines,
                          finetune=not args.no_finetune)
    rep = reproduce(cfg, progress=not args.quiet)
    print(f"report: {Path(args.out) / 'report.md'}  metrics: {Path(args.out) / 'metrics.json'}  "
          f"figures: {len(rep.figures)} PNG files in {Path(args.out) / 'figures'}")
    return 0


def _folder(value: str | None, what: str):
    from pathlib import Path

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
    r.add_argument("--out", required=True, help="report folder to write")
    r.add_argument("--fsdd", default=None, help="FSDD-format folder of spoken digits ({digit}_{speaker}_{index}.wav): adds the auditory modality")
    r.add_argument("--dollar1", default="auto", help="$1 unistroke logs folder; 'auto' (default) uses ../shared/data/dollar1_unistroke if present, 'none' skips")
    r.add_argument("--folds", type=int, default=5, help="cross-validation folds (paper: 5)")
    r.add_argument("--seed", type=int, default=0)
    r.add_argument("--threads", type=int, default=1, help="torch threads (1 is steadier for these small HMMs)")
    r.add_argument("--no-compare", action="store_true", help="skip the run without conceptual prototypes")
    r.add_argument("--no-baselines", action="store_true", help="skip the batch baselines")
    r.add_argument("--no-finetune", action="store_true", help="skip the discriminative fine-tuning run")
    r.add_argument("--quiet", action="store_true", help="no progress bars")
    r.set_defaults(func=_reproduce)
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return int(args.func(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
