"""The ``cimodel`` command fails clearly and never loses or mixes work (issue 11, item 9)."""
from __future__ import annotations

import json
from pathlib import Path

import pytest

import cimodel.cli as cli
import cimodel.experiments.figures as figures
import cimodel.experiments.reproduce as reproduce_module
from cimodel.experiments.reproduce import reproduce
from cimodel.experiments.reproduction import ReproduceConfig
from cimodel.experiments.signs import PAPER_COUNTS


def run_cli(argv: list[str]) -> int:
    try:
        return cli.main(argv)
    except SystemExit as exc:  # argparse's own exits
        return int(exc.code)


@pytest.fixture
def no_compute(monkeypatch):
    """Fail loudly if a run gets as far as computing anything."""
    def boom(*a, **k):
        raise AssertionError("the run started computing")
    monkeypatch.setattr(reproduce_module, "_plan_scenario1", boom)
    monkeypatch.setattr(reproduce_module, "generate_scenario2", boom)
    monkeypatch.setattr(reproduce_module, "dollar1_dataset", boom)


def one_error_line(capsys) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    assert err[0].startswith("cimodel: error: "), err
    return err[0]


MISTAKES = {
    "out is a file": lambda f, o: ["reproduce", "--out", str(f)],
    "out under a file": lambda f, o: ["reproduce", "--out", str(f / "sub")],
    "folds 0": lambda f, o: ["reproduce", "--out", str(o), "--folds", "0"],
    "folds 1": lambda f, o: ["reproduce", "--out", str(o), "--folds", "1"],
    "threads 0": lambda f, o: ["reproduce", "--out", str(o), "--threads", "0"],
    "auditory without fsdd": lambda f, o: ["run", "scenario1", "--modality", "auditory", "--fsdd", "none", "--out",
                                           str(o)],
    "unknown modality": lambda f, o: ["run", "scenario1", "--modality", "sonar", "--out", str(o)],
    "folder run without --data": lambda f, o: ["run", "folder", "--modality", "visual", "--out", str(o)],
    "missing plugin file": lambda f, o: ["run", "scenario2", "--out", str(o), "--plugin", str(o.parent / "no.py")],
    "jobs 0": lambda f, o: ["reproduce", "--out", str(o), "--jobs", "0"],
    "missing fsdd folder": lambda f, o: ["reproduce", "--out", str(o), "--fsdd", str(o.parent / "nope")],
    "missing faces folder": lambda f, o: ["run", "scenario2", "--out", str(o), "--faces", str(o.parent / "nope")],
    "missing dollar1 folder": lambda f, o: ["run", "dollar1", "--out", str(o), "--dollar1", str(o.parent / "no")],
    "fsdd folder without recordings": lambda f, o: ["reproduce", "--out", str(o), "--fsdd", str(o.parent)],
    "unknown option": lambda f, o: ["reproduce", "--out", str(o), "--bogus", "3"],
    "demo states 0": lambda f, o: ["demo", "--states", "0"],
    "learner setting without a value": lambda f, o: ["reproduce", "--out", str(o), "--set", "k_cutoff"],
    "unknown learner setting": lambda f, o: ["run", "scenario2", "--out", str(o), "--set", "kcutoff=0.7"],
    "learner setting out of range": lambda f, o: ["reproduce", "--out", str(o), "--set", "n_states=0"],
    "learner setting of a wrong kind": lambda f, o: ["reproduce", "--out", str(o), "--set", "consolidation=maybe"],
    "learner setting the features fix": lambda f, o: ["reproduce", "--out", str(o), "--set", "n_features=3"],
    "learner setting given twice": lambda f, o: ["reproduce", "--out", str(o), "--set", "num_th=2", "--set",
                                                 "num_th=3"],
}


SAYS = {  # what the error line must name, where argparse's own "unrecognized arguments" would not do
    "learner setting without a value": "'k_cutoff' is not NAME=VALUE",
    "unknown learner setting": "unknown learner setting 'kcutoff'",
    "learner setting out of range": "n_states must be a positive int",
    "learner setting of a wrong kind": "consolidation='maybe'",
    "learner setting the features fix": "n_features cannot be set",
    "learner setting given twice": "'num_th' given twice",
}


@pytest.mark.parametrize("case", list(MISTAKES))
def test_user_mistakes_end_in_one_error_line_and_status_2(tmp_path, capsys, no_compute, case):
    a_file = tmp_path / "a_file"
    a_file.write_text("x")
    assert run_cli(MISTAKES[case](a_file, tmp_path / "out")) == 2
    line = one_error_line(capsys)
    assert SAYS.get(case, "") in line
    assert not (tmp_path / "out").exists() or not any((tmp_path / "out").iterdir())


def test_unwritable_output_folder_fails_before_computing(capsys, no_compute):
    target = Path("/sys/cimodel-test-output")
    try:
        target.mkdir()
    except OSError:
        pass
    else:  # pragma: no cover - a machine where /sys is writable
        target.rmdir()
        pytest.skip("/sys is writable here")
    assert run_cli(["reproduce", "--out", str(target)]) == 2
    assert "writ" in one_error_line(capsys)


def test_ctrl_c_ends_with_one_line_and_status_130(tmp_path, capsys, monkeypatch):
    def interrupted(*a, **k):
        raise KeyboardInterrupt
    monkeypatch.setattr(cli, "reproduce", interrupted)
    assert run_cli(["run", "scenario2", "--out", str(tmp_path / "o")]) == 130
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("cimodel: ") and "Traceback" not in err[0]


# --------------------------------------------------------------------------- atomic report folders
def _tiny(out: Path, modalities=("visual",), seed=0) -> ReproduceConfig:
    return ReproduceConfig(out=out, k=2, seed=seed, sign_counts={k: 3 for k in PAPER_COUNTS}, scenario1=modalities,
                           scenario2=False, finetune=False, baselines=False, compare_without_cp=False,
                           overrides={"n_states": 3, "covariance_type": "diag", "n_iter": 3})


def _folder(out: Path) -> dict[str, bytes]:
    return {str(p.relative_to(out)): p.read_bytes() for p in sorted(out.rglob("*")) if p.is_file()}


@pytest.mark.parametrize("failure", [RuntimeError("plotting failed"), KeyboardInterrupt()])
def test_failed_run_leaves_the_previous_run_whole(tmp_path, monkeypatch, failure):
    out = tmp_path / "report"
    reproduce(_tiny(out, ("visual", "motor")), progress=False, log=lambda s: None)
    before = _folder(out)
    assert {"report.md", "metrics.json"} <= set(before)

    def fail(*a, **k):  # after some figures of the new run were written
        raise failure
    monkeypatch.setattr(figures, "plot_confusion", fail)
    with pytest.raises(type(failure)):
        reproduce(_tiny(out, seed=1), progress=False, log=lambda s: None)  # other data: other figures
    assert _folder(out) == before  # nothing of the failed run, nothing of the old run lost
    assert [p.name for p in out.iterdir() if p.name.startswith(".")] == []


def test_new_run_replaces_the_old_one_entirely(tmp_path):
    out = tmp_path / "report"
    reproduce(_tiny(out, ("visual", "motor")), progress=False, log=lambda s: None)
    (out / "notes.txt").write_text("the user's own file")
    rep = reproduce(_tiny(out), progress=False, log=lambda s: None)
    files = _folder(out)
    assert not any("motor" in f for f in files)  # no figure of the old run survives
    ran = json.loads(files["metrics.json"])["scenario1"]
    assert [k for k, v in ran.items() if "skipped" not in v] == ["visual"]
    assert files["notes.txt"] == b"the user's own file"  # files that are not the run's are left alone
    assert all(Path(f).exists() and Path(f).parent.parent == out for f in rep.figures)
    assert [p.name for p in out.iterdir() if p.name.startswith(".")] == []


def test_learner_settings_on_the_command_line_reach_the_run(monkeypatch, tmp_path):
    seen = {}

    def capture(cfg, progress):
        seen["cfg"] = cfg
        raise KeyboardInterrupt  # stop before computing anything

    monkeypatch.setattr(cli, "reproduce", capture)
    assert run_cli(["run", "scenario1", "--modality", "visual", "--out", str(tmp_path / "o"), "--set",
                    "consolidation=end", "--set", "k_cutoff=0.7", "--set", "reservoir=None"]) == 130
    assert seen["cfg"].overrides == {"consolidation": "end", "k_cutoff": 0.7, "reservoir": None}
    assert reproduce_module._settings(seen["cfg"], "visual").consolidation == "end"
    assert reproduce_module._settings(seen["cfg"], "auditory").k_cutoff == 0.7
