"""One RBCIL pass over 210 synthetic 2-D sign demonstrations (6 concepts, 10 perceptual variants, T 60-150),
the paper's settings (10 states, K_cutoff 0.5, Num_th 3), on one CPU thread.

    .venv/bin/python benchmarks/rbcil_bench.py [--variants] [--profile] [--seed 0]
    .venv/bin/python benchmarks/rbcil_bench.py --before-after [--repeats 3]   # time per demo, paper vs defaults
    .venv/bin/python benchmarks/rbcil_bench.py --before-after --splits fsdd-mixed,dollar1-mixed  # every fold
    .venv/bin/python benchmarks/rbcil_bench.py --before-after --splits fsdd-mixed --option n_distance_samples=2
    .venv/bin/python benchmarks/rbcil_bench.py --long 10000 [--long-paper 2000]  # flat cost (issue 11 item 11)

Prints the wall time, where it went (scoring / exemplar & prototype fitting / distance matrix / clustering),
the final memory and a short learning summary. ``--variants`` also runs the options of the points the paper
leaves open on the same stream (see benchmarks/README_learners.md).
"""
from __future__ import annotations

import argparse
import cProfile
import math
import pstats
import time
from collections import Counter, defaultdict
from typing import Any

import torch

import cimodel.learners.base as base
from cimodel.baselines import BatchBoth, BatchConceptual, BatchPerceptual
from cimodel.config import LearnerConfig, parse_settings
from cimodel.learners import RBCIL, SimulatedTeacher

# (concept, variant, count) as in Sec. V-A: 43 Heart (22+21), 23 Rectangle, 20 Infinity, 42 Tick, 42 Arc, 40 Eight
PAPER_COUNTS = [("heart", 0, 22), ("heart", 1, 21), ("rectangle", 0, 23), ("infinity", 0, 20), ("tick", 0, 21),
                ("tick", 1, 21), ("arc", 0, 21), ("arc", 1, 21), ("eight", 0, 20), ("eight", 1, 20)]


def _curve(name: str, s: torch.Tensor) -> torch.Tensor:
    """Unit-size 2-D path of a sign at parameter s in [0, 1] -> [len(s), 2]."""
    t = 2 * math.pi * s
    if name == "heart":
        x = 16 * torch.sin(t) ** 3
        y = 13 * torch.cos(t) - 5 * torch.cos(2 * t) - 2 * torch.cos(3 * t) - torch.cos(4 * t)
    elif name == "rectangle":
        corners = torch.tensor([[0.0, 0.0], [1.6, 0.0], [1.6, -1.0], [0.0, -1.0], [0.0, 0.0]])
        u = (s * 4).clamp(max=4 - 1e-9)
        k = u.floor().long()
        f = (u - k).unsqueeze(1)
        p = corners[k] * (1 - f) + corners[k + 1] * f
        x, y = p[:, 0], p[:, 1]
    elif name == "infinity":
        d = 1 + torch.sin(t) ** 2
        x, y = torch.cos(t) / d, torch.sin(t) * torch.cos(t) / d
    elif name == "tick":
        u = s * 3
        x = torch.where(u < 1, 0.4 * u, 0.4 + 0.6 * (u - 1))
        y = torch.where(u < 1, -0.5 * u, -0.5 + 0.75 * (u - 1))
    elif name == "arc":
        x, y = -torch.cos(math.pi * s), torch.sin(math.pi * s)
    elif name == "eight":
        x, y = 0.5 * torch.sin(2 * t), torch.sin(t)
    else:
        raise ValueError(name)
    p = torch.stack([x, y], 1).to(torch.float64)
    return (p - p.mean(0)) / (p.amax(0) - p.amin(0)).max()


def make_demo(name: str, variant: int, T: int, g: torch.Generator, noise: float = 0.1) -> torch.Tensor:
    """One demonstration as dx/dy features [T, 2]: random size (x0.7-1.3), rotation (+-0.4 rad), time warp, noise.
    Variant 1 is the sign drawn in the opposite direction (heart, eight) or from right to left (tick, arc:
    mirrored in x)."""
    r = lambda: float(torch.rand((), generator=g, dtype=torch.float64))
    warp = torch.linspace(0, 1, T + 1, dtype=torch.float64)
    a = 0.3 * (r() - 0.5)
    s = (warp + a * torch.sin(math.pi * warp)).clamp(0, 1)
    p = _curve(name, s)
    if variant == 1:
        if name in ("tick", "arc"):
            p = p * torch.tensor([-1.0, 1.0], dtype=torch.float64)
        else:
            p = p.flip(0)
    ang = 0.8 * (r() - 0.5)
    rot = torch.tensor([[math.cos(ang), -math.sin(ang)], [math.sin(ang), math.cos(ang)]], dtype=torch.float64)
    p = p @ rot.T * (0.7 + 0.6 * r())
    feats = p.diff(dim=0) * (T / 10.0)
    return feats + noise * torch.randn(T, 2, generator=g, dtype=torch.float64)


LONG_CONCEPTS = [(c, v, quarter) for quarter in (0, 1) for c in ("heart", "rectangle", "infinity", "tick", "arc", "eight")
                 for v in (0, 1)][:20]
"""The 20 concepts of the long stream: the 6 signs x 2 drawing directions x (upright, turned a quarter)."""


def make_long_stream(n: int, seed: int = 0, t_range=(60, 150)):
    """A generator of ``n`` demonstrations (x, concept index) spread uniformly at random over the 20
    :data:`LONG_CONCEPTS` (made on the fly: the stream itself is not held in memory)."""
    g = torch.Generator().manual_seed(seed)
    quarter = torch.tensor([[0.0, -1.0], [1.0, 0.0]], dtype=torch.float64)
    for _ in range(n):
        k = int(torch.randint(len(LONG_CONCEPTS), (1,), generator=g))
        c, v, q = LONG_CONCEPTS[k]
        T = int(torch.randint(t_range[0], t_range[1] + 1, (1,), generator=g))
        x = make_demo(c, v, T, g)
        yield (x @ quarter.T if q else x), k


def rss_mib() -> float:
    """Resident memory of this process now (MiB), from /proc/self/statm."""
    import os

    with open("/proc/self/statm") as f:
        pages = int(f.read().split()[1])
    return pages * os.sysconf("SC_PAGE_SIZE") / 2**20


def long_run(n: int, seed: int, marks=(100, 1000, 10000), window: int = 50, **kw) -> list[dict]:
    """Learn ``n`` demonstrations of the long stream; at each mark the mean time per demonstration over the
    last ``window`` of them, the resident memory, the memory's sizes and the sequences it stores."""
    from cimodel.learners import RBCIL, SimulatedTeacher

    learner = RBCIL(2, seed=seed, **kw)
    teacher = SimulatedTeacher()
    out, times = [], []
    for i, (x, k) in enumerate(make_long_stream(n, seed), start=1):
        t0 = time.perf_counter()
        learner.observe(x, teacher.judging(k))
        times.append(time.perf_counter() - t0)
        if i in marks or i == n:
            mem = learner.memory
            stored = sum(len(p.sequences) for p in mem.ltm) + mem.wm_size
            out.append({"demos": i, "ms_per_demo": 1e3 * sum(times[-window:]) / len(times[-window:]),
                        "rss_mib": rss_mib(), "wm": mem.wm_size, "ltm": mem.ltm_size,
                        "stored_sequences": stored, "concepts": mem.n_concepts})
            print(f"    {i:6d} demos: {out[-1]['ms_per_demo']:7.1f} ms/demo over the last {window}, RSS "
                  f"{out[-1]['rss_mib']:7.1f} MiB, WM {mem.wm_size}, LTM {mem.ltm_size}, stored sequences "
                  f"{stored}, concepts {mem.n_concepts}", flush=True)
    return out


def make_stream(seed: int = 0, counts=PAPER_COUNTS, t_range=(60, 150)):
    """Shuffled stream of (x, concept, variant) following the paper's counts."""
    g = torch.Generator().manual_seed(seed)
    items = [(c, v) for c, v, n in counts for _ in range(n)]
    order = torch.randperm(len(items), generator=g).tolist()
    out = []
    for i in order:
        c, v = items[i]
        T = int(torch.randint(t_range[0], t_range[1] + 1, (1,), generator=g))
        out.append((make_demo(c, v, T, g), c, v))
    return out


class Timers:
    """Exclusive wall time of named learner internals (nested calls are charged to the innermost name)."""

    def __init__(self) -> None:
        self.t: dict[str, float] = defaultdict(float)
        self.n: Counter = Counter()
        self._stack: list[list] = []

    def timed(self, name, f):
        def wrapper(*a, **k):
            if name == "fit" and any(fr[0] == "Try_Clustering (rest)" for fr in self._stack):
                label = "fit new/merged prototypes (fit_models)"
            elif name == "fit" and any(fr[0] == "prototype updates (absorb + ll_min)" for fr in self._stack):
                label = "prototype updates (absorb + ll_min)"
            elif name == "fit":
                label = "New_W exemplar fits (fit_models)"
            else:
                label = name
            frame = [label, 0.0]
            self._stack.append(frame)
            t0 = time.perf_counter()
            try:
                return f(*a, **k)
            finally:
                dt = time.perf_counter() - t0
                self._stack.pop()
                self.t[label] += dt - frame[1]
                self.n[label] += 1
                if self._stack:
                    self._stack[-1][1] += dt
        return wrapper


def run(stream, timers: Timers | None = None, **kw):
    learner = RBCIL(2, **kw)
    patched = {}
    if timers is not None:
        for attr, name in (("_score", "line-1 scoring (HMMBank)"), ("_fit_groups", "fit"),
                           ("_update", "prototype updates (absorb + ll_min)"),
                           ("_try_clustering", "Try_Clustering (rest)"),
                           ("_refresh_ll_min", "prototype updates (absorb + ll_min)")):
            setattr(learner, attr, timers.timed(name, getattr(learner, attr)))
        for attr, name in (("symmetric_distance_matrix", "distance matrix eqs. 18-19 (HMMBank)"),
                           ("plan_clusters", "complete-link + eq. 20 (scipy)")):
            patched[attr] = getattr(base, attr)
            setattr(base, attr, timers.timed(name, patched[attr]))
    teacher = SimulatedTeacher()
    t0 = time.perf_counter()
    c0 = time.process_time()
    try:
        for x, c, _v in stream:
            learner.observe(x, teacher.judging(c))
    finally:
        for attr, f in patched.items():
            setattr(base, attr, f)
    learner.cpu_s = time.process_time() - c0
    return learner, teacher, time.perf_counter() - t0


def summary(learner, teacher, stream) -> dict:
    h = learner.history
    fr = [r.first_reward for r in h]
    per_concept = defaultdict(list)
    for p in learner.memory.ltm.perceptual():
        per_concept[teacher.concept_labels[p.concept]].append(p.id)
    key = lambda x: tuple(x[:3].flatten().tolist())
    variant_of = {key(x): (c, v) for x, c, v in stream}
    mixed = sum(len({variant_of[key(q)] for q in p.sequences}) > 1 for p in learner.memory.ltm.perceptual())
    labels_per_concept = defaultdict(set)
    for r, (_x, c, _v) in zip(h, stream):
        labels_per_concept[r.concept].add(c)
    return {
        "concepts": learner.memory.n_concepts,
        "impure_concepts": sum(len(s) > 1 for s in labels_per_concept.values()),
        "perceptual_per_label": {k: len(v) for k, v in sorted(per_concept.items())},
        "perceptual": learner.memory.n_perceptual, "mixed_variant_prototypes": mixed, "ltm": learner.memory.ltm_size, "wm": learner.memory.wm_size,
        "mean_first_reward_1_50": sum(fr[:50]) / 50, "mean_first_reward_51_210": sum(fr[50:]) / max(1, len(fr[50:])),
        "mean_tries": sum(r.n_tries for r in h) / len(h),
        "first_reward_per_30": [round(sum(fr[i:i + 30]) / len(fr[i:i + 30]), 2) for i in range(0, len(fr), 30)],
        "ltm_wm_every_30": [(h[i].ltm_size, h[i].wm_size) for i in range(29, len(h), 30)],
    }


def recall_accuracy(learner, teacher, test, using="prototypes") -> float:
    recs = learner.recognize_batch([x for x, _, _ in test], using=using)
    return sum(teacher.concept_labels.get(r.concept) == c for r, (_, c, _) in zip(recs, test)) / len(test)


def compare(n_seeds: int) -> None:
    """Average first-reward curve (windows of 30) and LTM/WM sizes over several streams, per option."""
    options = [("RBCIL (conceptual prototypes)", {}), ("RBCIL, ll_min per frame", dict(ll_min_mode="per_frame")),
               ("without conceptual prototypes, creation order", dict(conceptual_prototypes=False)),
               ("without conceptual prototypes, by exemplars", dict(conceptual_prototypes=False, untried_order="exemplars"))]
    for name, kw in options:
        curves, first20, percs, mixed = [], [], [], []
        for seed in range(n_seeds):
            stream = make_stream(seed)
            lr, te, _ = run(stream, None, seed=seed, **kw)
            s = summary(lr, te, stream)
            curves.append(s["first_reward_per_30"])
            first20.append(sum(r.first_reward for r in lr.history[:20]) / 20)
            percs.append(s["perceptual"])
            mixed.append(s["mixed_variant_prototypes"])
        mean = [round(sum(c[i] for c in curves) / n_seeds, 2) for i in range(len(curves[0]))]
        print(f"[{name}] over {n_seeds} streams: first reward per 30 demos {mean}; "
              f"mean over first 20 {sum(first20) / n_seeds:.2f}; perceptual prototypes {percs} "
              f"(of which holding two variants {mixed})")


def _real_streams(names=("fsdd-2spk-A", "dollar1-3wr-A"), every_fold: bool = False,
                  folders: dict[str, str] | None = None):
    """Training streams of real splits of benchmarks/real_data.py (by default fold 1 of fsdd-2spk-A and
    dollar1-3wr-A; ``every_fold``: each fold), when ../shared/data is present, read both ways: (name, {"paper
    reading": (config, sequences), "defaults": (config, sequences)}, labels). The paper's reading perceives speech as
    MFCC c0..c3 (``modalities.paper_modality``), the defaults as c0..c9 with deltas. ``folders``: the data folders
    (``fsdd``, ``dollar1``) instead of ../shared/data's, as ``real_data.py --fsdd / --dollar1``."""
    from real_data import build_split

    out, cache = [], {}
    for name in names:
        try:
            readings = {label: build_split(name, cache, paper=paper, **(folders or {}))
                        for label, paper in (("paper reading", True), ("defaults", False))}
        except SystemExit as exc:  # its data are absent: say why and go on with the others
            print(f"{name}: skipped ({exc})", flush=True)
            continue
        folds = readings["defaults"].folds
        for k, fold in enumerate(folds if every_fold else folds[:1]):
            out.append((f"{name} fold {k + 1}" if every_fold else name,
                        {label: (sp.config(), [sp.features[i] for i in fold.train]) for label, sp in readings.items()},
                        [readings["defaults"].dataset[i].concept for i in fold.train]))
    return out


def before_after(seed: int, repeats: int, splits: list[str] | None = None,
                 options: dict[str, Any] | None = None, folders: dict[str, str] | None = None) -> None:
    """Time per demonstration of the paper's literal reading (``LearnerConfig.paper``, the defaults before
    issue 10, and for speech its four MFCCs), of today's defaults, and of the defaults with
    ``consolidation="end"`` (its one consolidation counted in), on the same streams, best of ``repeats`` (the arms
    interleaved), one thread; ratio after/before. ``splits``: instead, every fold of these real_data.py splits,
    the paper's reading and the defaults only, with each split's ratio of the summed times. ``options``
    (``--option NAME=VALUE``, :func:`cimodel.config.parse_settings`): one more arm, the defaults with these
    settings over them, timed in the same interleaved passes. ``folders``: data folders for ``splits`` (e.g.
    real_data.py's ``fsdd-all`` / ``dollar1-all`` on recordings of your own)."""
    from cimodel.experiments.protocol import learn_stream
    from cimodel.learners import RBCIL, SimulatedTeacher

    if splits:
        streams = _real_streams(splits, every_fold=True, folders=folders)
        if not streams:
            raise SystemExit(f"none of {splits} could be read (is ../shared/data there?)")
    else:
        syn = make_stream(seed)
        xs = [x for x, _, _ in syn]
        cfg = LearnerConfig(2, seed=seed)
        streams = [("synthetic signs (210)", {"paper reading": (LearnerConfig.paper(cfg), xs),
                                              "defaults": (cfg, xs)}, [c for _, c, _ in syn])]
        streams += _real_streams()
    per_split: dict[str, dict[str, float]] = defaultdict(lambda: defaultdict(float))
    for name, readings, ys in streams:
        c, xs = readings["defaults"]
        if not splits:
            readings["consolidation"] = (c.replace(consolidation="end"), xs)  # learn_stream consolidates at the end
        if options:
            readings["options"] = (c.replace(**options), xs)
        times: dict[str, list[float]] = defaultdict(list)
        for _ in range(repeats):  # the arms interleaved, so that a drift of the machine's speed hits them alike
            for label, (c, xs) in readings.items():
                learner = RBCIL(c)
                c0 = time.process_time()
                learn_stream(learner, xs, ys, teacher=SimulatedTeacher())
                times[label].append((time.process_time() - c0) / len(xs))
        best = {label: min(t) for label, t in times.items()}
        ref = best["paper reading"]
        line = (f"{name:24s} paper reading {1e3 * ref:6.1f} ms/demo, defaults {1e3 * best['defaults']:6.1f} ms/demo "
                f"(CPU, best of {repeats}): ratio {best['defaults'] / ref:.2f} (target <= 1.5)")
        if "consolidation" in best:
            line += (f"; with consolidation=\"end\" {1e3 * best['consolidation']:6.1f} ms/demo, ratio "
                     f"{best['consolidation'] / ref:.2f}")
        if "options" in best:
            line += (f"; with {_settings_text(options)} {1e3 * best['options']:6.1f} ms/demo, "
                     f"ratio {best['options'] / ref:.2f}")
        print(line, flush=True)
        if splits:
            for label in best:
                per_split[name.rsplit(" fold ", 1)[0]][label] += best[label] * len(xs)
    if splits:
        for name, t in per_split.items():
            line = f"{name:24s} all folds: ratio {t['defaults'] / t['paper reading']:.2f} (target <= 1.5)"
            if "options" in t:
                line += f"; with {_settings_text(options)} {t['options'] / t['paper reading']:.2f}"
            print(line)


def _settings_text(options: dict[str, Any]) -> str:
    return " ".join(f"{k}={v!r}" for k, v in options.items())


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--variants", action="store_true", help="also run the vague-point options on the same stream")
    ap.add_argument("--profile", action="store_true", help="cProfile top functions")
    ap.add_argument("--compare-seeds", type=int, default=0,
                    help="Fig. 6(a)-style: first reward per 30 demos with / without conceptual prototypes, "
                         "averaged over this many streams (seeds 0..N-1), and nothing else")
    ap.add_argument("--before-after", action="store_true",
                    help="time per demonstration, the paper's literal reading against today's defaults, on the "
                         "synthetic stream and (with ../shared/data) one real FSDD and one $1 stream")
    ap.add_argument("--repeats", type=int, default=3, help="--before-after: best of this many passes")
    ap.add_argument("--splits", default="",
                    help="--before-after on every fold of these comma-separated real_data.py splits instead "
                         "(e.g. fsdd-mixed,fsdd-speaker-out,fsdd-2spk-A,fsdd-2spk-B)")
    ap.add_argument("--option", action="append", default=[], metavar="NAME=VALUE",
                    help="--before-after: also time the defaults with this learner setting over them (repeatable; "
                         "as real_data.py --option)")
    ap.add_argument("--fsdd", default=None, metavar="DIR", help="--splits: FSDD folder (as real_data.py --fsdd)")
    ap.add_argument("--dollar1", default=None, metavar="DIR", help="--splits: $1 folder (as real_data.py --dollar1)")
    ap.add_argument("--long", type=int, default=0, metavar="N",
                    help="a stream of N demonstrations over 20 concepts: time per demonstration and resident "
                         "memory at 10^2, 10^3, 10^4 (issue 11 item 11); --long-paper also runs the paper reading")
    ap.add_argument("--long-paper", type=int, default=0, metavar="N",
                    help="with --long: the paper's literal reading (every sequence kept) on the first N")
    args = ap.parse_args()
    torch.set_num_threads(1)
    if args.before_after:
        try:
            options = parse_settings(args.option)
            LearnerConfig(2).replace(**options)  # a bad value fails here, before any data is read
        except (TypeError, ValueError) as exc:
            ap.error(str(exc))
        folders = {k: v for k, v in (("fsdd", args.fsdd), ("dollar1", args.dollar1)) if v is not None}
        before_after(args.seed, args.repeats, [n for n in args.splits.split(",") if n] or None, options or None,
                     folders or None)
        return
    if args.option:
        ap.error("--option needs --before-after")
    if args.long:
        from cimodel.config import PAPER_READING

        print(f"long stream: {args.long} demonstrations over {len(LONG_CONCEPTS)} concepts, defaults, 1 thread")
        long_run(args.long, args.seed)
        if args.long_paper:
            print(f"the paper's literal reading (no reservoir, ...) on the first {args.long_paper}")
            long_run(args.long_paper, args.seed, **PAPER_READING)
        return
    if args.compare_seeds:
        compare(args.compare_seeds)
        return
    stream = make_stream(args.seed)
    test = make_stream(args.seed + 1000, counts=[(c, v, 10) for c, v, _ in PAPER_COUNTS])
    timers = Timers()
    if args.profile:
        prof = cProfile.Profile(); prof.enable()
    learner, teacher, wall = run(stream, timers, seed=args.seed)
    if args.profile:
        prof.disable(); pstats.Stats(prof).sort_stats("cumulative").print_stats(25)
    print(f"RBCIL pass over {len(stream)} demonstrations (paper settings, 1 thread): wall {wall:.2f} s, "
          f"CPU {learner.cpu_s:.2f} s")
    for k, v in sorted(timers.t.items(), key=lambda kv: -kv[1]):
        print(f"  {k:<45s} {v:7.2f} s  {100 * v / wall:5.1f} %  ({timers.n[k]} calls)")
    rest = wall - sum(timers.t.values())
    print(f"  {'rest (ranking, teacher, bookkeeping)':<45s} {rest:7.2f} s  {100 * rest / wall:5.1f} %")
    print("  summary:", summary(learner, teacher, stream))
    print(f"  recall accuracy on {len(test)} held-out demos: prototypes {recall_accuracy(learner, teacher, test):.3f}, "
          f"perceptual {recall_accuracy(learner, teacher, test, 'perceptual'):.3f}, "
          f"prototypes+exemplars {recall_accuracy(learner, teacher, test, 'prototypes+exemplars'):.3f}")
    if args.variants:
        for cls in (BatchConceptual, BatchPerceptual, BatchBoth):
            t0 = time.perf_counter()
            b = cls(2, seed=args.seed).fit([x for x, _, _ in stream], [c for _, c, _ in stream], [v for _, _, v in stream])
            pred = b.predict([x for x, _, _ in test])
            acc = sum(p == c for p, (_, c, _) in zip(pred, test)) / len(test)
            print(f"[batch {cls.__name__}] {len(b.models)} HMMs, fit {time.perf_counter() - t0:.1f} s, recall {acc:.3f}")
        options = [
            ("no conceptual prototypes, untried in creation order", dict(conceptual_prototypes=False)),
            ("no conceptual prototypes, untried by exemplars", dict(conceptual_prototypes=False, untried_order="exemplars")),
            ("ll_min per frame", dict(ll_min_mode="per_frame")),
            ("conceptual prototype absorbs all", dict(conceptual_update="all")),
            ("eq.18 on training sequences", dict(distance_source="training")),
            ("update_mode retrain", dict(update_mode="retrain")),
        ]
        for name, kw in options:
            lr, te, w = run(stream, None, seed=args.seed, **kw)
            s = summary(lr, te, stream)
            print(f"[{name}] wall {w:.1f} s, CPU {lr.cpu_s:.1f} s, recall {recall_accuracy(lr, te, test):.3f} "
                  f"(perceptual {recall_accuracy(lr, te, test, 'perceptual'):.3f}, "
                  f"+exemplars {recall_accuracy(lr, te, test, 'prototypes+exemplars'):.3f}):", s)


if __name__ == "__main__":
    main()
