"""`cimodel teach` benchmark: the time to answer a drawn gesture against a memory of about 50 prototypes.

Answering = what ``POST /api/demonstrate`` does before it replies: extract the visual perception sequence
from the pointer stroke (60 Hz resampling, smoothing, {dx, dy}), rank the concepts (Alg. 1 line 1: every LTM
prototype scores the demonstration in one HMMBank call), regenerate the first concept's gesture (Sec. IV-D)
and solve the robot IK of the arm drawing it (at most 40 frames). The budget is 200 ms on one core
(torch.set_num_threads(1)). Peer in the same run: the same ranking with the prototypes scored one at a time
(``GaussianHMM.log_likelihood`` in a Python loop, the way an app without a batched bank would do it).

The memory: Scenario-1 signs (synthetic, ``cimodel.experiments.signs``) taught by a simulated teacher
under 40 labels (10 sign variants x 4 virtual subjects, so 40 concepts), up to 6 demonstrations each, until
the LTM holds at least 50 prototypes (conceptual and perceptual); held-out strokes of the same signs are
then answered.

    .venv/bin/python benchmarks/app_bench.py [--answers 20] [--min-prototypes 50]
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

import numpy as np
import torch

from cimodel.app import perception
from cimodel.app.performance import arm_motion, gesture_path
from cimodel.app.session import TeachingSession, default_learner
from cimodel.experiments.signs import PAPER_COUNTS, generate_signs
from cimodel.learners.teachers import SimulatedTeacher

BUDGET_S = 0.200


def stroke_of(demo) -> list[list[float]]:
    return np.column_stack([demo.trajectory, demo.timestamps_ms]).tolist()


def build_memory(min_prototypes: int, seed: int = 0):
    """A visual RBCIL learner taught signs under 40 labels until its LTM holds ``min_prototypes``."""
    learner = default_learner("visual")
    teacher = SimulatedTeacher()
    demos = generate_signs({k: 24 for k in PAPER_COUNTS}, n_subjects=4, seed=seed, shuffle=True)
    taught = 0
    for d in demos:
        if learner.memory.ltm_size >= min_prototypes:
            break
        label = f"{d.concept}{d.variant}-{d.subject}"
        learner.observe(perception.stroke_sequence(stroke_of(d)), teacher.judging(label))
        taught += 1
    return learner, taught


def timed(fn):
    t0 = time.perf_counter()
    out = fn()
    return out, time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--answers", type=int, default=20)
    ap.add_argument("--min-prototypes", type=int, default=50)
    args = ap.parse_args()
    torch.set_num_threads(1)

    (learner, taught), t_build = timed(lambda: build_memory(args.min_prototypes))
    mem = learner.memory
    session = TeachingSession("visual", learner_factory=lambda m: learner)
    per_variant = -(-args.answers // len(PAPER_COUNTS))
    held_out = generate_signs({k: per_variant for k in PAPER_COUNTS}, seed=99, shuffle=True)[: args.answers]
    strokes = [stroke_of(d) for d in held_out]
    session.demonstrate({"visual": perception.stroke_sequence(strokes[0])})  # warm-up (arm, rest pose)

    rows = {k: [] for k in ("extract", "rank", "regenerate", "ik", "answer", "rank_loop")}
    for s in strokes:
        x, t = timed(lambda: perception.stroke_sequence(s))
        rows["extract"].append(t)
        ranking, t = timed(lambda: learner.rank_concepts(x))
        rows["rank"].append(t)
        top = ranking[0]
        regen, t = timed(lambda: learner.regenerate(top.concept))
        rows["regenerate"].append(t)
        path = gesture_path(regen.trajectory)
        _, t = timed(lambda: arm_motion(path, max(regen.trajectory.shape[0], 2) / 60.0))
        rows["ik"].append(t)
        # the whole answer, as the endpoint runs it (extract + session.demonstrate)
        _, t = timed(lambda: session.demonstrate({"visual": perception.stroke_sequence(s)}))
        rows["answer"].append(t)

        def loop_rank():  # peer: one prototype at a time
            with torch.no_grad():
                return sorted(((float(p.model.log_likelihood([x])[0]), p.concept) for p in mem.ltm), reverse=True)

        _, t = timed(loop_rank)
        rows["rank_loop"].append(t)

    n_perc = sum(1 for p in mem.ltm if p.kind == "perceptual")
    print(f"machine: nproc={os.cpu_count()}  load1={os.getloadavg()[0]:.1f}  torch={torch.__version__}  "
          f"threads={torch.get_num_threads()}")
    print(f"memory: {mem.ltm_size} LTM prototypes ({mem.ltm_size - n_perc} conceptual, {n_perc} perceptual), "
          f"{mem.wm_size} WM exemplars, {mem.n_concepts} concepts; taught from {taught} demonstrations "
          f"in {t_build:.1f} s")
    print(f"answers: {len(strokes)} held-out strokes, {np.mean([len(s) for s in strokes]):.0f} pointer samples "
          f"on average (30 Hz, resampled to 60 Hz)")
    print(f"{'stage':<34} {'median ms':>10} {'max ms':>8}")
    labels = {"extract": "extract (stroke -> {dx, dy})", "rank": "rank (line 1, one HMMBank call)",
              "regenerate": "regenerate (Sec. IV-D)", "ik": "IK + arm points (<= 40 frames)",
              "answer": "whole answer (extract + demonstrate)", "rank_loop": "peer: rank, prototypes one by one"}
    for k, label in labels.items():
        v = [1000 * t for t in rows[k]]
        print(f"{label:<34} {statistics.median(v):>10.1f} {max(v):>8.1f}")
    med = statistics.median(rows["answer"])
    print(f"budget {1000 * BUDGET_S:.0f} ms: median answer = {med / BUDGET_S:.2f} of it, max = "
          f"{max(rows['answer']) / BUDGET_S:.2f}")
    print(f"ranking speed-up of the bank over one-by-one scoring: "
          f"{statistics.median(rows['rank_loop']) / statistics.median(rows['rank']):.1f}x")


if __name__ == "__main__":
    main()
