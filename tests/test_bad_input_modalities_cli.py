"""Bad input to the extractors, the folder loader and the ``cimodel`` command: a clear error naming the problem
(a ValueError, or one line ``cimodel: error: ...`` with status 2), never a deep traceback or a silent cast."""
from __future__ import annotations

import io
import struct
from pathlib import Path

import numpy as np
import pytest
import torch
from scipy.io import wavfile

import cimodel.experiments.reproduce as reproduce_module
import modalities
from cimodel import EBCIL
from cimodel.experiments.data import DataError
from cimodel.experiments.folder import load_folder, read_recording, scan_folder
from cimodel.experiments.reproduction import ReproduceConfig, ReproduceConfigError
from modalities import ModalityError, auditory, tactile
from helpers import one_error_line, run_cli

SR = 8000
TONE = 0.5 * np.sin(2 * np.pi * 440 * np.arange(SR // 2) / SR) * np.hanning(SR // 2)
XY = np.stack([100 + 50 * np.cos(np.linspace(0, 2 * np.pi, 40)), 100 + 50 * np.sin(np.linspace(0, 2 * np.pi, 40))], 1)
XYT = np.concatenate([XY, 10.0 * np.arange(40)[:, None]], 1)
V, A = modalities.get("visual"), modalities.get("auditory")


@pytest.fixture
def no_compute(monkeypatch):
    """Fail loudly if a run gets as far as computing anything."""
    def boom(*a, **k):
        raise AssertionError("the run started computing")
    for name in ("_plan_scenario1", "generate_scenario2", "dollar1_dataset", "load_folder"):
        monkeypatch.setattr(reproduce_module, name, boom)


# ------------------------------------------------------------------------- 4: `cimodel run folder` on bad data
class _Touch:
    """Pickled, it would create ``path`` when unpickled."""

    def __init__(self, path: Path):
        self.path = path

    def __reduce__(self):
        return (Path.touch, (self.path,))


def _concepts(root: Path, files: dict[str, np.ndarray | bytes]) -> Path:
    """``files``: "<concept>/<file>" -> an array (saved with pickles allowed) or raw bytes."""
    for rel, content in files.items():
        p = root / rel
        p.parent.mkdir(parents=True, exist_ok=True)
        np.save(p, content, allow_pickle=True) if isinstance(content, np.ndarray) else p.write_bytes(content)
    root.mkdir(exist_ok=True)
    return root


def _run_folder(data: Path, out: Path) -> list[str]:
    return ["run", "folder", "--modality", "visual", "--data", str(data), "--out", str(out), "--jobs", "1", "--quiet"]


@pytest.mark.parametrize("files, says", [
    ({}, "found 0 concept folder"),
    ({"A/x.npy": XY}, "found 1 concept folder"),
    ({"A/x.npy": XY, "B/y.txt.bak": b"?"}, "unsupported file type '.bak'"),
])
def test_folder_layout_mistakes_fail_before_computing(tmp_path, capsys, no_compute, files, says):
    data = _concepts(tmp_path / "data", files)
    assert run_cli(_run_folder(data, tmp_path / "out")) == 2
    assert says in one_error_line(capsys)
    assert not (tmp_path / "out").exists()
    with pytest.raises(DataError, match=says):
        scan_folder(data)
    with pytest.raises(ReproduceConfigError, match=says):
        ReproduceConfig(out=tmp_path / "out", folder=data, folder_modality="visual", scenario1=None).check()


@pytest.mark.parametrize("content, says", [
    (b"garbage", "magic string"),
    (np.array([{"a": 1}], dtype=object), "Object arrays cannot be loaded"),
])
def test_unreadable_or_pickled_npy_is_one_error_line_naming_the_file(tmp_path, capsys, content, says):
    data = _concepts(tmp_path / "data", {"A/x.npy": XY, "B/bad.npy": content})
    assert run_cli(_run_folder(data, tmp_path / "out")) == 2
    line = one_error_line(capsys)
    assert str(data / "B" / "bad.npy") in line and says in line


def test_npy_files_never_unpickle(tmp_path):
    marker = tmp_path / "unpickled"
    path = tmp_path / "evil.npy"
    np.save(path, np.array([_Touch(marker)], dtype=object), allow_pickle=True)
    with pytest.raises(DataError, match="evil.npy.*Object arrays"):
        read_recording(path)
    zipped = tmp_path / "two.npy"
    with open(zipped, "wb") as f:
        np.savez(f, a=XY, b=XY)  # an .npz archive under an .npy name
    with pytest.raises(DataError, match="two.npy"):
        read_recording(zipped)
    assert not marker.exists()


def test_bad_recording_content_names_the_file(tmp_path, capsys):
    data = _concepts(tmp_path / "data", {"A/x.npy": XY, "B/y.npy": XY + 1j * XY})
    assert run_cli(_run_folder(data, tmp_path / "out")) == 2
    line = one_error_line(capsys)
    assert str(data / "B" / "y.npy") in line and "complex" in line
    assert isinstance(load_folder(data, "visual")[0].signals["visual"], np.ndarray)  # loading alone is fine


# ----------------------------------------------------------------------------------- 9: truncated WAV files
def _wav_bytes(samples: np.ndarray, extra_chunk: bytes = b"") -> bytes:
    buf = io.BytesIO()
    wavfile.write(buf, SR, samples)
    data = buf.getvalue() + extra_chunk
    return data[:4] + struct.pack("<I", len(data) - 8) + data[8:]  # the RIFF size covers the extra chunk


def test_truncated_wav_is_refused_naming_the_file(tmp_path):
    full = _wav_bytes((TONE * 30000).astype(np.int16))
    path = tmp_path / "cut.wav"
    path.write_bytes(full[:2000])
    with pytest.raises(ValueError, match=r"cut\.wav: the file is truncated"):
        auditory.read_wav(path)
    with pytest.raises(ValueError, match="WAV data: the file is truncated"):
        auditory.read_wav(full[:2000])
    with pytest.raises(ValueError, match="truncated"):
        A.extract(path)


def test_wav_with_an_unknown_chunk_still_reads():
    samples = (TONE * 30000).astype(np.int16)
    plain = auditory.read_wav(_wav_bytes(samples))
    with_chunk = auditory.read_wav(_wav_bytes(samples, b"abcd" + struct.pack("<I", 4) + b"1234"))
    assert with_chunk[1] == plain[1] == SR and np.array_equal(with_chunk[0], plain[0])


# ----------------------------------------------------------------------- 10: complex, boolean, string input
@pytest.mark.parametrize("call", [
    lambda: V.extract(XY + 1j * XY),
    lambda: V.extract(torch.tensor(XY + 1j * XY)),
    lambda: V.extract([[complex(u, 1), v] for u, v in XY]),
    lambda: modalities.get("motor").extract(np.zeros((10, 4)) + 0j),
    lambda: A.extract((TONE + 1j * TONE, SR)),
    lambda: auditory.mfcc(TONE + 1j * TONE, SR),
])
def test_complex_input_is_refused(call):
    with pytest.raises(ValueError, match="complex values"):
        call()


def test_boolean_and_string_samples_are_refused_but_an_on_off_touch_sensor_is_read():
    with pytest.raises(ValueError, match="boolean values"):
        V.extract(XY > 100)
    with pytest.raises(ValueError, match="boolean values"):
        A.extract((TONE > 0, SR))
    with pytest.raises(ValueError, match="string values"):
        V.extract(XY.astype(str))
    touch = np.r_[np.zeros(20, bool), np.ones(40, bool), np.zeros(20, bool)]
    assert torch.equal(modalities.get("tactile").extract(touch), torch.tensor(touch, dtype=torch.float64)[:, None])
    assert tactile.TouchEffectRecognizer()(touch) == "caress"


# ------------------------------------------------------------------------------ 11: auditory options
@pytest.mark.parametrize("option, value", [
    ("top_db", float("nan")), ("top_db", -5.0), ("top_db", "x"), ("keep", 4.5), ("keep", True), ("n_mfcc", 13.5),
    ("n_mels", "a"), ("frame_ms", float("inf")), ("frame_ms", "25"), ("hop_ms", float("nan")), ("f_min", "0"),
    ("f_max", float("nan")), ("cmn", "no"), ("trim_silence", "no"),
])
def test_bad_auditory_options_are_named(option, value):
    with pytest.raises(ValueError, match=option):
        A.extract((TONE, SR), **{option: value})


@pytest.mark.parametrize("rate, says", [(10**30, "shorter than one"), (10**400, "sample_rate"),
                                        (float("inf"), "sample_rate"), (8000.5, "sample_rate")])
def test_out_of_range_sample_rates_are_refused(rate, says):
    with pytest.raises(ValueError, match=says):
        A.extract((TONE, rate))
    assert A.extract((TONE, float(SR))).shape[1] == 20  # a whole number of Hz is fine


def test_frames_too_long_for_the_rate_are_refused():
    with pytest.raises(ValueError, match="too long"):
        auditory.mfcc(TONE, SR, frame_ms=1e306)


# ------------------------------------------------------------------------------- 12: visual options
@pytest.mark.parametrize("raw", [XY, XYT])
@pytest.mark.parametrize("options", [{"smoothin": 0}, {"foo": 1}, {"segmentation": "color"}])
def test_visual_options_nothing_reads_are_refused(raw, options):
    with pytest.raises(ValueError, match=f"options \\['{next(iter(options))}'\\] do not apply"):
        V.extract(raw, **options)


def test_visual_options_nothing_reads_are_refused_for_stylus_files(tmp_path):
    path = tmp_path / "g.xml"
    path.write_text('<Gesture Name="o">' + "".join(f'<Point X="{u}" Y="{v}" T="{t}"/>' for u, v, t in XYT)
                    + "</Gesture>")
    assert V.extract(path).shape[1] == 2
    with pytest.raises(ValueError, match=r"options \['foo'\] do not apply"):
        V.extract(path, foo=1)


@pytest.mark.parametrize("smoothing", ["7", float("nan"), -3, 2.5, None])
def test_bad_smoothing_is_named(smoothing):
    with pytest.raises(ValueError, match="smoothing must be an int >= 0"):
        V.extract(XY, smoothing=smoothing)
    assert torch.equal(V.extract(XY, smoothing=np.int64(7)), V.extract(XY))


@pytest.mark.parametrize("rate", ["100", None, float("nan")])
def test_bad_rate_is_named(rate):
    with pytest.raises(ValueError, match="rate_hz must be a positive finite number"):
        V.extract(XYT, rate_hz=rate)


# -------------------------------------------------------------------------------------- 17: CLI arguments
@pytest.mark.parametrize("plugin, says", [
    ("", "--plugin needs a Python file or a module name"),
    (".relative", "cannot import plugin '.relative': TypeError"),
    ("syntax.py", "SyntaxError: invalid syntax"),
    ("raises.py", "ValueError: plugin boom"),
    ("notes.txt", "is not a Python file"),
])
def test_plugins_that_cannot_load_are_one_error_line(tmp_path, capsys, monkeypatch, no_compute, plugin, says):
    monkeypatch.chdir(tmp_path)
    Path("syntax.py").write_text("def x(:\n")
    Path("raises.py").write_text("raise ValueError('plugin boom\\nsecond line')\n")
    Path("notes.txt").write_text("x = 1\n")
    assert run_cli(["run", "scenario2", "--out", str(tmp_path / "out"), "--plugin", plugin]) == 2
    line = one_error_line(capsys)
    assert says in line and "second line" not in line


def test_huge_seeds_are_refused(tmp_path, capsys, no_compute):
    assert run_cli(["demo", "--seed", str(2**63)]) == 2
    assert "--seed: must be at most 9223372036854775807" in one_error_line(capsys)
    assert run_cli(["reproduce", "--no-real", "--out", str(tmp_path / "out"), "--seed", "9" * 23]) == 2
    assert "seed must be an int in [0, 2**63 - 1]" in one_error_line(capsys)
    with pytest.raises(ReproduceConfigError, match="seed"):
        ReproduceConfig(out=tmp_path / "out", seed=2**63).check()
    ReproduceConfig(out=tmp_path / "out", seed=2**63 - 1, scenario1=None, scenario2=False).check()


def test_an_empty_report_folder_is_refused(tmp_path, capsys, monkeypatch, no_compute):
    monkeypatch.chdir(tmp_path)
    assert run_cli(["reproduce", "--no-real", "--out", ""]) == 2
    assert "--out: empty path" in one_error_line(capsys)
    assert list(tmp_path.iterdir()) == []  # nothing written into the current directory
    with pytest.raises(ReproduceConfigError, match="empty path"):
        ReproduceConfig(out="").check()


# -------------------------------------------------------------------------------------- 18: the registry
def test_learner_needs_a_learner_class():
    visual = modalities.get("visual")
    for bad in (str, dict, "RBCIL", lambda cfg: cfg):
        with pytest.raises(ModalityError, match="algorithm must be a ConceptLearner class"):
            visual.learner(bad)
    assert isinstance(modalities.get("motor").learner(EBCIL, effect_recognizer=str.lower), EBCIL)


def test_names_knows_only_the_modality_kinds():
    for bad in ("bogus", "Perception", 1):
        with pytest.raises(ModalityError, match="kind must be 'perception' or 'effect'"):
            modalities.names(bad)
    assert modalities.names("effect") == ["emotion", "tactile"]
