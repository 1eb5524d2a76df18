"""Tasks run in this process or in worker processes with the same results; progress lines for logs."""

from __future__ import annotations

import io
import re
from dataclasses import dataclass

import pytest
import torch

from cimodel.experiments import generate_signs
from cimodel.experiments.data import Dataset
from cimodel.experiments.progress import ProgressReporter, format_seconds
from cimodel.experiments.protocol import FoldTask, plan_experiment
from cimodel.experiments.runner import run_tasks
from cimodel.experiments.signs import PAPER_COUNTS
import modalities


@dataclass(frozen=True)
class Square:
    x: int
    weight: float = 1.0

    @property
    def key(self):
        return ("square", self.x)

    @property
    def label(self):
        return f"square {self.x}"

    def run(self):
        if self.x < 0:
            raise ValueError(f"negative input {self.x}")
        return self.x * self.x


def test_serial_run_gives_every_result_and_follow_ups():
    seen = []

    def follow_up(task, result):
        return [Square(100 + task.x)] if task.x < 3 else []

    out = run_tasks([Square(i, weight=10 + i) for i in range(5)], on_done=seen.append, follow_up=follow_up)
    assert out == {("square", i): i * i for i in range(5)} | {("square", 100 + i): (100 + i) ** 2 for i in range(3)}
    assert [d.done for d in seen] == list(range(1, 9)) and seen[-1].total == 8
    assert [d.task.x for d in seen[:5]] == [4, 3, 2, 1, 0]  # costliest first


def test_errors_and_bad_arguments():
    with pytest.raises(ValueError, match="negative input -1"):
        run_tasks([Square(1), Square(-1)])
    with pytest.raises(ValueError, match="jobs must be a positive int"):
        run_tasks([Square(1)], jobs=0)
    with pytest.raises(ValueError, match="two tasks have the key"):
        run_tasks([Square(1), Square(1)])
    with pytest.raises(ValueError, match="unknown fold part"):
        FoldTask("x", 2, "dance", None)


def _plan():
    ds = Dataset(generate_signs(counts={k: 3 for k in PAPER_COUNTS}, seed=0))
    settings = modalities.get("visual").config(n_states=3, covariance_type="diag", n_iter=5)
    return plan_experiment("visual", ds, "visual", settings=settings, k=2, seed=0)


def test_workers_give_the_results_of_one_process():
    """Every task is seeded by its own inputs: the folds learnt in two worker processes equal those learnt here."""
    serial, parallel = _plan(), _plan()
    assert [t.key for t in serial.tasks] == [("visual", f, p) for f in (0, 1) for p in ("learn", "no_cp", "baselines")]
    a = serial.assemble(run_tasks(serial.tasks, jobs=1))
    times = []
    b = parallel.assemble(run_tasks(parallel.tasks, jobs=2, threads=1, on_done=lambda d: times.append(d.seconds)))
    assert len(times) == len(parallel.tasks)
    for fa, fb in zip(a.folds, b.folds):
        assert fa.first_rewards == fb.first_rewards and fa.first_rewards_no_cp == fb.first_rewards_no_cp
        assert fa.accuracy == fb.accuracy and fa.baselines == fb.baselines and fa.wm_sizes == fb.wm_sizes
        assert (fa.confusion == fb.confusion).all()
        pa = sorted(fa.learner.memory.ltm, key=lambda p: p.id)
        pb = sorted(fb.learner.memory.ltm, key=lambda p: p.id)
        assert [p.id for p in pa] == [p.id for p in pb]
        for x, y in zip(pa, pb):
            assert torch.equal(x.model.means, y.model.means)
    with pytest.raises(ValueError, match="negative input -3"):
        run_tasks([Square(2), Square(-3)], jobs=2)


def test_progress_lines_for_logs():
    stream = io.StringIO()
    rep = ProgressReporter(30.0, stream=stream, log=lambda s: stream.write(f"LOG {s}\n"))
    assert rep.eta() is None
    assert not rep.use_bar  # a StringIO is not a terminal
    rep.task_done("visual fold 1/5, RBCIL", 10.0, 2.5, 1, 3)
    rep.add(10.0)
    rep.message("  visual: done")
    rep.task_done("visual fold 2/5, RBCIL", 10.0, 3.0, 2, 4)
    rep.close()
    lines = stream.getvalue().splitlines()
    assert re.fullmatch(r"\[1/3\] visual fold 1/5, RBCIL: 2\.5 s \| elapsed \d:\d\d, ETA \d:\d\d", lines[0])
    assert lines[1] == "LOG   visual: done"
    assert lines[2].startswith("[2/4] visual fold 2/5, RBCIL: 3.0 s | elapsed")
    assert rep.done == 20.0 and rep.total == 40.0 and rep.eta() == pytest.approx(5.5)  # (2.5 + 3.0) / 20 * 20 left
    assert format_seconds(3725) == "1:02:05" and format_seconds(65) == "1:05"


def test_progress_bar_on_a_terminal_and_quiet():
    class Tty(io.StringIO):
        def isatty(self):
            return True

    tty = Tty()
    rep = ProgressReporter(20.0, stream=tty)
    assert rep.use_bar
    rep.task_done("motor fold 1/5, RBCIL", 10.0, 1.0, 1, 2)
    assert rep._bar.n == 10 and "motor fold 1/5" in rep._bar.desc
    rep.close()
    assert "[1/2]" not in tty.getvalue() and "demo" in tty.getvalue()  # a bar, not the plain lines
    quiet = io.StringIO()
    rep = ProgressReporter(20.0, stream=quiet, enabled=False, log=lambda s: None)
    rep.task_done("x", 1.0, 1.0, 1, 1)
    assert quiet.getvalue() == ""
