"""benchmarks/real_data.py on recordings of your own: ``--fsdd`` / ``--dollar1`` name the folders, and the
``fsdd-all`` / ``dollar1-all`` splits take every speaker / writer there at the held-out subsets' size (issue 10's
"the same targets on recordings that are not in ../shared"). Skipped when ../shared/data is absent."""
import importlib.util
import json
import sys
from pathlib import Path

import pytest
import torch

from cimodel.experiments.dollar1 import default_dollar1_folder
from cimodel.experiments.fsdd import default_fsdd_folder

BENCH = Path(__file__).resolve().parents[1] / "benchmarks" / "real_data.py"


@pytest.fixture(scope="module")
def real_data():
    spec = importlib.util.spec_from_file_location("real_data_under_test", BENCH)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod
    spec.loader.exec_module(mod)
    return mod


def _linked(folder: Path, names, out: Path) -> Path:
    out.mkdir(parents=True)
    for src in names:
        (out / src.name).symlink_to(src)
    return out


def _same(a, b) -> None:
    assert [(d.subject, d.concept, d.variant, d.meta.get("index", d.meta.get("rep"))) for d in a.dataset] == \
        [(d.subject, d.concept, d.variant, d.meta.get("index", d.meta.get("rep"))) for d in b.dataset]
    assert all(torch.equal(x, y) for x, y in zip(a.features, b.features))
    assert [list(f.test) for f in a.folds] == [list(f.test) for f in b.folds]


def test_dollar1_all_on_a_folder_of_three_writers_is_that_triple(real_data, tmp_path):
    src = default_dollar1_folder()
    if src is None:
        pytest.skip("../shared/data/dollar1_unistroke is absent")
    triple = real_data.WRITER_TRIPLES["B"]
    mine = _linked(src, [src / "xml_logs" / w for w in triple], tmp_path / "mine" / "xml_logs").parent
    split = real_data.build_split("dollar1-all", {}, dollar1=mine)
    assert sorted(split.dataset.by_subject()) == sorted(triple)
    assert len(split.dataset) == 3 * 16 * 4
    _same(split, real_data.build_split("dollar1-3wr-B", {}))


def test_fsdd_all_on_a_folder_of_two_speakers_is_that_pair(real_data, tmp_path):
    src = default_fsdd_folder()
    if src is None:
        pytest.skip("../shared/data/fsdd is absent")
    pair = real_data.SPEAKER_PAIRS["A"]
    mine = _linked(src, sorted(p for p in src.iterdir() if p.suffix == ".wav" and p.name.split("_")[1] in pair),
                   tmp_path / "mine")
    split = real_data.build_split("fsdd-all", {}, fsdd=mine)
    assert sorted(split.dataset.by_subject()) == sorted(pair)
    assert len(split.dataset) == 2 * 10 * 10
    _same(split, real_data.build_split("fsdd-2spk-A", {}))


def test_main_runs_a_folder_split_and_names_a_missing_folder(real_data, tmp_path, capsys):
    src = default_dollar1_folder()
    if src is None:
        pytest.skip("../shared/data/dollar1_unistroke is absent")
    mine = _linked(src, [src / "xml_logs" / w for w in ("s02", "s06", "s11")], tmp_path / "mine" / "xml_logs").parent
    out = tmp_path / "r.json"
    assert real_data.main(["--dollar1", str(mine), "--splits", "dollar1-all", "--folds", "1", "--no-baselines",
                           "--json", str(out)]) == 0
    assert "writers s02 s06 s11, 16 gestures x 4 medium repetitions, 5-fold" in capsys.readouterr().out
    (row,) = json.loads(out.read_text())["folds"]["dollar1-all"]
    assert row["n_train"] + row["n_test"] == 3 * 16 * 4 and row["accuracy"]["rbcil"] > 0.8
    with pytest.raises(SystemExit, match="is not a folder"):
        real_data.main(["--fsdd", str(tmp_path / "nowhere"), "--splits", "fsdd-all"])
