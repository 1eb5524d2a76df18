"""Your own data and your own modality: a registered modality works wherever a built-in one does (features,
the protocol, fusion, the CLI), and ``cimodel run folder`` runs the protocol on a folder of recordings."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

import modalities
from cimodel.cli import main
from cimodel.experiments import generate_signs
from cimodel.experiments.data import Dataset, Demonstration
from cimodel.experiments.folder import load_folder, read_recording
from cimodel.experiments.fusion_runs import run_fusion
from cimodel.experiments.protocol import features_for, run_experiment
from cimodel.experiments.signs import PAPER_COUNTS
from modalities import Modality, ModalityError

PLUGIN = '''
import numpy as np
import modalities


def speed_and_turn(raw):
    xy = modalities.visual.smooth_path(modalities.visual.trajectory(raw), 15)
    d = modalities.visual.displacements(xy)
    heading = np.unwrap(np.arctan2(d[:, 1], d[:, 0]))
    return np.column_stack([np.linalg.norm(d, axis=1)[1:], np.diff(heading)])


modalities.register(modalities.Modality("pen_turn", 2, speed_and_turn, {"n_states": 4, "covariance_type": "diag"},
                                        signal="trajectory"), overwrite=True)
'''


@pytest.fixture
def pen_turn(tmp_path):
    """The notebook's pen_turn modality, registered from a plugin file (as ``--plugin`` does), removed after."""
    plugin = tmp_path / "pen_turn_plugin.py"
    plugin.write_text(PLUGIN)
    ns: dict = {}
    exec(compile(PLUGIN, str(plugin), "exec"), ns)
    yield plugin
    if "pen_turn" in modalities.names():
        modalities.unregister("pen_turn")


def _signs(n=4, seed=0):
    return Dataset(generate_signs(counts={k: n for k in PAPER_COUNTS}, seed=seed))


def test_registered_modality_reads_the_signal_it_names(pen_turn):
    demos = _signs(2)
    feats = features_for(demos, "pen_turn")
    direct = [modalities.get("pen_turn").extract(d.trajectory) for d in demos]
    assert len(feats) == len(demos) and all(torch.equal(a, b) for a, b in zip(feats, direct))
    # a demonstration's own signals[name] comes first
    own = Demonstration("A", "1", "s", signals={"pen_turn": demos[0].trajectory[::-1].copy()})
    assert torch.equal(features_for([own], "pen_turn")[0],
                       modalities.get("pen_turn").extract(demos[0].trajectory[::-1].copy()))


def test_modality_without_signal_says_where_it_looked():
    modalities.register(Modality("nosig", 1, lambda raw: np.asarray(raw, float)[:, :1]), overwrite=True)
    try:
        with pytest.raises(ValueError, match=r"no nosig signal.*signals\['nosig'\].*signal='trajectory'"):
            features_for(_signs(1)[:1], "nosig")
        d = Demonstration("A", "1", "s", signals={"nosig": np.ones((5, 3))})
        assert features_for([d], "nosig")[0].shape == (5, 1)
    finally:
        modalities.unregister("nosig")


def test_bad_signal_name_is_rejected():
    with pytest.raises(ModalityError, match="signal of modality 'x'"):
        Modality("x", 1, lambda r: r, signal="no such attribute!")


def test_registered_modality_runs_the_protocol_and_fuses(pen_turn):
    demos = _signs(4)
    kw = dict(k=2, seed=0, compare_without_cp=False, baselines=False)
    pen = run_experiment("pen_turn", demos, "pen_turn", **kw)
    vis = run_experiment("visual", demos, "visual", settings=modalities.get("visual").config(
        n_states=4, covariance_type="diag"), **kw)
    assert pen.accuracies().mean() > 1 / 6  # above chance among six concepts, from its own features
    fused = run_fusion({"visual": vis, "pen_turn": pen}).summary()
    assert set(fused) == {"visual", "pen_turn", "visual+pen_turn"}
    assert 0.0 <= fused["visual+pen_turn"]["accuracy_mean"] <= 1.0


def test_cli_runs_a_plugin_modality(pen_turn, tmp_path):
    modalities.unregister("pen_turn")  # the CLI must register it itself, from --plugin
    out = tmp_path / "run"
    code = main(["run", "scenario1", "--modality", "pen_turn", "--plugin", str(pen_turn), "--out", str(out),
                 "--folds", "2", "--no-compare", "--no-finetune", "--no-baselines", "--quiet", "--jobs", "1",
                 "--fsdd", "none"])
    assert code == 0
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["scenario1"]["pen_turn"]["settings"]["n_states"] == 4
    assert len(metrics["scenario1"]["pen_turn"]["test_accuracy_per_fold"]) == 2


def test_cli_rejects_an_unknown_modality(tmp_path, capsys):
    with pytest.raises(SystemExit) as exc:
        main(["run", "folder", "--data", str(tmp_path), "--modality", "sonar", "--out", str(tmp_path / "x")])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert "unknown modality 'sonar'" in err and "--plugin" in err


# ---------------------------------------------------------------------------------------------- folder runs
def _write_folder(root: Path, with_variants: bool, n: int = 6) -> None:
    """Two concepts drawn as paths: a circle (two drawing directions as variants) and a zig-zag line."""
    rng = np.random.default_rng(0)
    t = np.linspace(0, 1, 50)
    shapes = {("Circle", "ccw"): np.column_stack([np.cos(2 * np.pi * t), np.sin(2 * np.pi * t)]),
              ("Circle", "cw"): np.column_stack([np.cos(2 * np.pi * t), -np.sin(2 * np.pi * t)]),
              ("Zigzag", "zz"): np.column_stack([t * 2 - 1, 0.5 * np.sign(np.sin(6 * np.pi * t))])}
    for (concept, variant), xy in shapes.items():
        folder = root / concept / variant if with_variants else root / concept
        folder.mkdir(parents=True, exist_ok=True)
        for i in range(n):
            path = 200 + 80 * (xy + rng.normal(0, 0.02, xy.shape))
            name = f"{variant}_{i:02d}"
            if i % 2:
                np.save(folder / f"{name}.npy", path)
            else:
                np.savetxt(folder / f"{name}.csv", path, delimiter=",", header="u,v", comments="")
    (root / "Circle" / ".DS_Store").write_text("ignored")


@pytest.mark.parametrize("with_variants", [True, False])
def test_load_folder_reads_concepts_variants_and_formats(tmp_path, with_variants):
    _write_folder(tmp_path, with_variants)
    ds = load_folder(tmp_path, "visual")
    assert ds.concept_names == ["Circle", "Zigzag"] and len(ds) == 18
    expected = {("Circle", "ccw"), ("Circle", "cw"), ("Zigzag", "zz")} if with_variants else \
        {("Circle", "Circle"), ("Zigzag", "Zigzag")}
    assert set(ds.variant_keys) == expected
    npy = next(d for d in ds if d.meta["path"].endswith(".npy"))
    assert np.array_equal(npy.signals["visual"], np.load(npy.meta["path"]))
    csv = next(d for d in ds if d.meta["path"].endswith(".csv"))
    assert csv.signals["visual"].shape == (50, 2)  # the header row is skipped
    assert len(features_for(ds, "visual")) == 18


def test_load_folder_errors(tmp_path):
    with pytest.raises(ValueError, match="does not exist"):
        load_folder(tmp_path / "nope", "visual")
    (tmp_path / "A").mkdir()
    (tmp_path / "A" / "x.npy").write_bytes(b"not a numpy file")
    (tmp_path / "B").mkdir()
    np.save(tmp_path / "B" / "y.npy", np.zeros((5, 2)))
    with pytest.raises(ValueError, match="cannot read .*x.npy"):
        load_folder(tmp_path, "visual")
    (tmp_path / "A" / "x.npy").unlink()
    (tmp_path / "A" / "notes.docx").write_text("?")
    with pytest.raises(ValueError, match="unsupported file type '.docx'"):
        load_folder(tmp_path, "visual")
    (tmp_path / "A" / "notes.docx").unlink()
    with pytest.raises(ValueError, match="no recordings"):
        load_folder(tmp_path, "visual")
    (tmp_path / "A" / "v1").mkdir()
    np.save(tmp_path / "A" / "v1" / "z.npy", np.zeros((5, 2)))
    np.save(tmp_path / "A" / "loose.npy", np.zeros((5, 2)))
    with pytest.raises(ValueError, match="both recordings and variant folders"):
        load_folder(tmp_path, "visual")
    with pytest.raises(ValueError, match="effect channel"):
        load_folder(tmp_path, "tactile")
    with pytest.raises(KeyError, match="unknown modality 'sonar'"):
        load_folder(tmp_path, "sonar")
    assert read_recording(tmp_path / "clip.wav") == str(tmp_path / "clip.wav")


def test_cli_run_folder_reports_rbcil_against_the_baselines(tmp_path):
    data = tmp_path / "my_gestures"
    _write_folder(data, with_variants=True)
    out = tmp_path / "report"
    assert main(["run", "folder", "--data", str(data), "--modality", "visual", "--out", str(out), "--folds", "3",
                 "--no-finetune", "--quiet", "--jobs", "1"]) == 0
    metrics = json.loads((out / "metrics.json").read_text())
    exp = metrics["folder"]["visual"]
    assert len(exp["test_accuracy_per_fold"]) == 3 and exp["n_demonstrations"] == 18
    assert set(exp["baselines"]) == {"batch_conceptual", "batch_perceptual", "batch_both"}
    assert exp["test_accuracy_mean"] > 0.8  # two clearly different concepts
    assert metrics["scenario1"] == {"skipped": "not part of this run"}
    report = (out / "report.md").read_text()
    assert "Your recordings: my_gestures (visual modality)" in report
    assert "generated by cimodel" not in report  # nothing generated ran
    for name in ("folder_visual_confusion.png", "folder_visual_reward.png"):
        assert (out / "figures" / name).stat().st_size > 1000
