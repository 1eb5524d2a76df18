"""Issue 10's direction "the number of states of each prototype chosen by BIC", measured where it has the most room:
batch perceptual HMMs (one per labelled variant, the Fig. 8 peer) with the modality's fixed ``n_states`` against the
same HMMs with each variant's number of states chosen by BIC (:func:`cimodel.hmm.select_n_states`), on the folds and
features of ``real_data.py``. If labelled batch models gain nothing from it, prototypes learnt one demonstration at a
time will not either.

    .venv/bin/python benchmarks/batch_states.py [--splits NAME,...] [--states-visual 4,6,...]
                                                [--states-auditory 3,4,...]

One torch thread. Recognition scores every test sequence against every model (eqs. 2-3), one bank per number of
states.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import torch

torch.set_num_threads(1)

sys.path.insert(0, str(Path(__file__).resolve().parent))
import real_data as rd  # noqa: E402

from cimodel.baselines import BatchPerceptual  # noqa: E402
from cimodel.hmm import HMMBank, select_n_states  # noqa: E402


def fold_accuracies(split: rd.Split, f: int, candidates: list[int]) -> tuple[float, float, list[int]]:
    """(accuracy with the fixed states, accuracy with states by BIC, the states chosen) on fold ``f``."""
    cfg = split.config()
    kw = cfg.hmm_kwargs()
    del kw["n_states"], kw["n_features"]
    fold, X = split.folds[f], split.features
    y = [d.concept for d in split.dataset]
    v = [d.variant for d in split.dataset]
    tr, te = [int(i) for i in fold.train], [int(i) for i in fold.test]
    test = [X[i] for i in te]
    fixed = BatchPerceptual(cfg).fit([X[i] for i in tr], [y[i] for i in tr], [v[i] for i in tr])
    acc_fixed = sum(p == y[i] for p, i in zip(fixed.predict(test), te)) / len(te)
    groups: dict[tuple[str, str], list[torch.Tensor]] = {}
    for i in tr:
        groups.setdefault((y[i], v[i]), []).append(X[i])
    chosen = [select_n_states(seqs, candidates, seed=cfg.seed + k, **kw) for k, seqs in enumerate(groups.values())]
    concepts = [key[0] for key in groups]
    ll = torch.full((len(te), len(chosen)), -float("inf"), dtype=torch.float64)
    for n in sorted({s.n_states for s in chosen}):
        idx = [j for j, s in enumerate(chosen) if s.n_states == n]
        ll[:, idx] = HMMBank([chosen[j].best for j in idx]).log_likelihood(test).to(torch.float64)
    pred = [concepts[j] for j in ll.argmax(1).tolist()]
    acc_bic = sum(p == y[i] for p, i in zip(pred, te)) / len(te)
    return acc_fixed, acc_bic, sorted(s.n_states for s in chosen)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--splits", default="dollar1-mixed,dollar1-3wr-A,fsdd-mixed,fsdd-2spk-A")
    ap.add_argument("--states-visual", default="4,6,8,10,12,14", help="candidate numbers of states ($1)")
    ap.add_argument("--states-auditory", default="3,4,5,6,8,10", help="candidate numbers of states (FSDD)")
    args = ap.parse_args(argv)
    cands = {m: [int(k) for k in getattr(args, f"states_{m}").split(",")] for m in ("visual", "auditory")}
    cache: dict = {}
    for name in args.splits.split(","):
        split = rd.build_split(name, cache)
        rows = []
        for f in range(len(split.folds)):
            a, b, ks = fold_accuracies(split, f, cands[split.modality])
            rows.append((a, b))
            print(f"{name} fold {f + 1}: fixed {split.config().n_states} states {a:.3f} | by BIC {b:.3f}, states {ks}",
                  flush=True)
        n = len(rows)
        print(f"{name}: fixed {sum(a for a, _ in rows) / n:.3f} | by BIC {sum(b for _, b in rows) / n:.3f}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
