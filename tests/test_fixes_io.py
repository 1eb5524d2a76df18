"""QA probe fixes at the edges: bad data found by a run is one CLI error line (F7), an unwritable teaching memory
is refused at start (F8), bounded visual resampling (F9), one WAV reader that holds float samples to [-1, 1]
(F14)."""
from __future__ import annotations

import io
import socket
from pathlib import Path

import numpy as np
import pytest
from scipy.io import wavfile

import cimodel.cli as cli
import cimodel.experiments.reproduce as reproduce_module
import modalities
from cimodel.experiments.data import DataError, Dataset
from cimodel.experiments.dollar1 import read_dollar1_xml
from cimodel.experiments.fsdd import load_fsdd
from cimodel.experiments.reproduction import ReproduceConfig, ReproduceConfigError
from cimodel.experiments.scenario2 import generate_scenario2
from cimodel.experiments.signs import generate_signs
from cimodel.hmm.serialization import atomic_save
from modalities.auditory import read_wav
from modalities.visual import MAX_RESAMPLED_FRAMES, resample
from helpers import one_error_line, run_cli


@pytest.fixture
def faces(tmp_path) -> dict[str, Path]:
    """Face folders: corrupt PNGs in every expression folder, only one expression, none."""
    bad = tmp_path / "faces_bad"
    for e in ("angry", "unhappy", "happy", "neutral"):
        (bad / e).mkdir(parents=True)
        (bad / e / "a.png").write_bytes(b"not a png")
    partial = tmp_path / "faces_partial"
    (partial / "happy").mkdir(parents=True)
    (partial / "happy" / "a.png").write_bytes(b"x")
    empty = tmp_path / "empty"
    empty.mkdir()
    return {"bad": bad, "partial": partial, "empty": empty}


# ------------------------------------------------------------------ F7: data errors
def test_loaders_raise_data_errors(tmp_path, faces):
    fsdd = tmp_path / "fsdd"
    fsdd.mkdir()
    (fsdd / "0_x_0.wav").write_bytes(b"not a wav file at all")
    with pytest.raises(DataError, match="0_x_0.wav"):
        load_fsdd(fsdd)
    (tmp_path / "junk.xml").write_text("<<<not xml")
    with pytest.raises(DataError, match="junk.xml"):
        read_dollar1_xml(tmp_path / "junk.xml")
    with pytest.raises(DataError, match="cannot read face image"):
        generate_scenario2(n_per_action=1, faces_dir=faces["bad"])
    with pytest.raises(DataError, match="cannot split 3 demonstrations into 5 folds"):
        Dataset(generate_signs({("Heart", "1"): 3})).split_kfold(5)


def test_unusable_recordings_are_data_errors_naming_them():
    demos = generate_signs({("Heart", "1"): 1})
    demos[0].audio, demos[0].audio_path = (np.zeros(8000), 8000), "silent.wav"
    with pytest.raises(DataError, match="silent.wav.*silent"):
        reproduce_module.features_for(demos, "auditory")


@pytest.mark.parametrize("case", ["partial", "empty", "folds", "seed"])
def test_mistakes_found_before_computing(tmp_path, faces, case):
    cfg = dict(partial=dict(faces_dir=faces["partial"]), empty=dict(faces_dir=faces["empty"]), folds=dict(k=1000),
               seed=dict(seed=-1))[case]
    with pytest.raises(ReproduceConfigError):
        ReproduceConfig(out=tmp_path / "out", scenario1=None, **cfg).check()


def test_scenario1_folds_are_checked_against_its_own_size(tmp_path):
    with pytest.raises(ReproduceConfigError, match="Scenario 1 has 4"):
        ReproduceConfig(out=tmp_path / "o", k=5, scenario2=False, sign_counts={("Heart", "1"): 4}).check()
    ReproduceConfig(out=tmp_path / "o", k=5, scenario2=False, sign_counts={("Heart", "1"): 5}).check()


@pytest.mark.parametrize("case", ["faces", "dollar1"])
def test_bad_data_during_a_run_is_one_error_line(tmp_path, capsys, faces, case):
    out = tmp_path / "out"
    out.mkdir()
    (out / "report.md").write_text("PREVIOUS RUN")
    if case == "faces":
        argv = ["run", "scenario2", "--faces", str(faces["bad"])]
    else:
        (tmp_path / "dollar" / "s01").mkdir(parents=True)
        (tmp_path / "dollar" / "s01" / "junk.xml").write_text("<<<not xml")
        argv = ["run", "dollar1", "--dollar1", str(tmp_path / "dollar")]
    assert run_cli([*argv, "--out", str(out), "--folds", "2", "--no-baselines", "--quiet"]) == 2
    assert ("face image" if case == "faces" else "no $1 gesture files") in one_error_line(capsys)
    assert sorted(p.name for p in out.iterdir()) == ["report.md"]
    assert (out / "report.md").read_text() == "PREVIOUS RUN"


def test_a_bug_during_a_run_stays_a_traceback(tmp_path, monkeypatch):
    def bug(*a, **k):
        raise ValueError("a bug, not bad data")
    monkeypatch.setattr(reproduce_module, "generate_scenario2", bug)
    with pytest.raises(ValueError, match="a bug"):
        cli.main(["run", "scenario2", "--out", str(tmp_path / "o"), "--folds", "2", "--quiet"])


# ------------------------------------------------------------------ F8: the teaching memory's folder
def test_teach_refuses_a_memory_file_in_a_missing_folder(tmp_path, capsys):
    pytest.importorskip("fastapi", reason="the [app] extra (fastapi) is not installed")
    pytest.importorskip("uvicorn", reason="the [app] extra (uvicorn) is not installed")
    from cimodel.app.session import SessionError, TeachingSession

    with pytest.raises(SessionError, match="not writable"):
        TeachingSession("visual", memory=tmp_path / "no" / "dir" / "m.pt")
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    assert run_cli(["teach", "--memory", str(tmp_path / "no" / "dir" / "m.pt"), "--port", str(port)]) == 2
    assert "not writable" in one_error_line(capsys)
    assert capsys.readouterr().out == ""  # nothing was served or "autosaved"


# ------------------------------------------------------------------ F9: bounded resampling
@pytest.mark.parametrize("span_ms,rate", [(1e10, 60.0), (1e15, 60.0), (1000.0, 1e12)])
def test_resampling_to_too_many_frames_is_refused(span_ms, rate):
    a = np.array([[0.0, 0.0, 0.0], [5.0, 5.0, span_ms / 2], [10.0, 0.0, span_ms]])
    with pytest.raises(ValueError, match=f"maximum of {MAX_RESAMPLED_FRAMES}"):
        modalities.get("visual").extract(a, rate_hz=rate)
    with pytest.raises(ValueError, match="maximum"):
        modalities.get("motor").extract(a, rate_hz=rate)


def test_resampling_at_the_maximum_still_works():
    span = (MAX_RESAMPLED_FRAMES - 1) * 1000.0 / 60.0
    assert resample(np.array([[0.0, 0.0, 0.0], [1.0, 1.0, span]]), 60.0).shape == (MAX_RESAMPLED_FRAMES, 2)


# ------------------------------------------------------------------ F14: one WAV reader
def _wav(samples: np.ndarray, rate: int = 16000) -> bytes:
    buf = io.BytesIO()
    wavfile.write(buf, rate, samples)
    return buf.getvalue()


def test_read_wav_takes_paths_bytes_and_file_objects(tmp_path):
    x = (0.5 * np.sin(np.arange(1600) / 5.0) * 32767).astype(np.int16)
    data = _wav(x)
    (tmp_path / "w.wav").write_bytes(data)
    outs = [read_wav(tmp_path / "w.wav"), read_wav(data), read_wav(io.BytesIO(data))]
    for w, sr in outs:
        assert sr == 16000 and np.array_equal(w, outs[0][0]) and np.abs(w).max() <= 1.0
    with pytest.raises(ValueError, match="3 channels"):
        read_wav(_wav(np.zeros((100, 3), np.int16)), max_channels=2)


def test_float_wav_outside_full_scale_is_refused():
    loud = (np.random.default_rng(0).standard_normal(16000) * 1e30).astype(np.float32)
    with pytest.raises(ValueError, match=r"\[-1, 1\]"):
        read_wav(_wav(loud))
    w, _ = read_wav(_wav(np.linspace(-1, 1, 1000).astype(np.float32)))
    assert w.min() == -1.0 and w.max() == 1.0


def test_app_refuses_float_wav_outside_full_scale():
    pytest.importorskip("fastapi", reason="the [app] extra (fastapi) is not installed")
    from cimodel.app.perception import PerceptionError, decode_wav

    loud = (np.random.default_rng(0).standard_normal(16000) * 1e30).astype(np.float32)
    with pytest.raises(PerceptionError, match=r"\[-1, 1\]"):
        decode_wav(_wav(loud))
    with pytest.raises(PerceptionError, match="not a readable WAV"):
        decode_wav(b"RIFF1234WAVEjunk")


# ------------------------------------------------------------------ F1, F6 through the app
def test_app_refuses_tampered_and_garbage_memory_files_in_one_line(tmp_path):
    pytest.importorskip("fastapi", reason="the [app] extra (fastapi) is not installed")
    pytest.importorskip("httpx2", reason="the test client needs httpx2 (dev extra)")
    import torch
    from fastapi.testclient import TestClient

    from cimodel.app.server import create_app
    from cimodel.app.session import SessionError, TeachingSession
    from cimodel.learners import RBCIL

    path = tmp_path / "m.pt"
    RBCIL(2).save(str(path))
    payload = torch.load(path, weights_only=True)
    payload["config"]["n_states"] = 50_000
    atomic_save(payload, path)
    with pytest.raises(SessionError, match="above the maximum"):
        TeachingSession("visual", memory=path)
    good = tmp_path / "good.pt"
    session = TeachingSession("visual", memory=good)
    good.write_bytes(b"garbage")
    r = TestClient(create_app(session), raise_server_exceptions=False).post("/api/load", json={})
    message = r.json()["error"]["message"]
    assert r.status_code in (409, 422) and "\n" not in message and "weights_only" not in message, message
