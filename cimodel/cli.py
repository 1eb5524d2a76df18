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


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="cimodel", description="Conceptual imitation learning toolkit")
    sub = p.add_subparsers(dest="command", required=True)
    d = sub.add_parser("demo", help="fit, score and sample small HMMs on generated data")
    d.add_argument("--states", type=int, default=10)
    d.add_argument("--seed", type=int, default=0)
    d.set_defaults(func=_demo)
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return int(args.func(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
