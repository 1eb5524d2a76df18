"""Tests of modalities/: registry, visual tracker and features, motor, auditory MFCC, Eigenfaces, touch, effects."""

from __future__ import annotations

import wave
import xml.etree.ElementTree as ET
from pathlib import Path

import cv2
import numpy as np
import pytest
import scipy.fft
import torch
from scipy.signal import resample_poly

import modalities
from modalities import auditory, emotion, tactile, visual
from modalities.effects import FacialOrTouchEffect
from cimodel import EBCIL, RBCIL, LearnerConfig
from modalities.registry import Modality, ModalityError

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"
FSDD = DATA / "fsdd"
UNISTROKE = DATA / "dollar1_unistroke" / "xml_logs"


@pytest.fixture(scope="module")
def fsdd() -> Path:
    if not (FSDD / "0_george_0.wav").is_file():
        pytest.skip(f"FSDD recordings not found at {FSDD} (expected ../shared/data/fsdd beside the checkout)")
    return FSDD


@pytest.fixture(scope="module")
def unistroke() -> Path:
    if not UNISTROKE.is_dir():
        pytest.skip(f"$1 unistroke logs not found at {UNISTROKE} (expected ../shared/data/dollar1_unistroke)")
    return UNISTROKE


# ----------------------------------------------------------------------------------------------- registry
def test_default_modalities_and_paper_defaults():
    assert modalities.names()[:5] == ["visual", "motor", "auditory", "emotion", "tactile"]
    assert modalities.names("effect") == ["emotion", "tactile"]
    dims = {n: modalities.get(n).n_features for n in ("visual", "motor", "auditory", "tactile")}
    assert dims == {"visual": 2, "motor": 4, "auditory": 20, "tactile": 1}
    # Num_th and the cluster size: measured choices (2 and 2) for the gestures and speech; the paper's 3 and 3
    # (PAPER_READING) for the arm joints
    for name, floor, small in (("visual", 1e-2, 2), ("motor", 1e-5, 3)):
        c = modalities.get(name).config()
        assert (c.n_states, c.k_cutoff, c.covariance_type, c.min_covar) == (10, 0.5, "full", floor)
        assert (c.num_th, c.min_cluster_exemplars) == (small, small)
        assert c.n_features == modalities.get(name).n_features
    c = modalities.get("auditory").config()
    assert (c.n_states, c.k_cutoff, c.covariance_type, c.min_covar) == (5, 0.9, "diag", 1e-2)
    assert (c.num_th, c.min_cluster_exemplars) == (2, 2)
    # measured choices for the 20-D speech (time per demonstration at the same accuracy)
    assert (c.refit_growth, c.tol, c.n_distance_samples) == (3.0, 1e-2, 2)
    assert c.hmm_kwargs()["n_states"] == 5 and c.hmm_kwargs()["tol"] == 1e-2
    # a modality's defaults are overrides of the one LearnerConfig: everything else is LearnerConfig's default
    base = LearnerConfig(n_features=20)
    assert c.replace(**{k: getattr(base, k) for k in modalities.get("auditory").defaults}) == base


def test_paper_modality_is_the_papers_reading():
    """paper_modality: speech as the paper's four MFCCs (Sec. V-B), every learner setting under PAPER_READING;
    the registry is left as it was."""
    from cimodel.config import PAPER_READING

    paper = modalities.paper_modality("auditory")
    assert paper.n_features == 4 and modalities.get("auditory").n_features == 20
    c = paper.config()
    assert c.n_features == 4 and (c.n_states, c.k_cutoff) == (5, 0.9)
    assert all(getattr(c, k) == v for k, v in PAPER_READING.items())
    tone = np.sin(2 * np.pi * 300 * np.arange(4000) / 8000) * np.hanning(4000)
    four = paper.extract((tone, 8000))
    assert four.shape[1] == 4
    default = modalities.get("auditory").extract
    # the recording as it is (no level scaling, no DC removal): the default's first four coefficients so read
    as_is = dict(level_dbfs=None, remove_dc=False)
    np.testing.assert_array_equal(four.numpy(), default((tone, 8000), **as_is)[:, :4].numpy())
    np.testing.assert_array_equal(paper.extract((0.01 * tone + 0.001, 8000)).numpy(),
                                  default((0.01 * tone + 0.001, 8000), **as_is)[:, :4].numpy())
    assert not np.allclose(four.numpy(), default((tone, 8000))[:, :4].numpy())
    visual = modalities.paper_modality("visual")  # features already the paper's: only the settings differ
    assert visual.n_features == 2 and visual.extractor is modalities.get("visual").extractor
    assert visual.config().num_th == 3 and modalities.get("visual").config().num_th == 2
    with pytest.raises(modalities.UnknownModalityError, match="sonar"):
        modalities.paper_modality("sonar")


def test_a_modality_learner_in_one_call():
    learner = modalities.get("auditory").learner()
    assert isinstance(learner, RBCIL) and learner.config == modalities.get("auditory").config()
    eb = modalities.get("motor").learner(EBCIL, seed=3, k_cutoff=0.7, effect_recognizer=str.lower)
    assert isinstance(eb, EBCIL) and eb.effect_recognizer is str.lower
    assert (eb.config.seed, eb.config.k_cutoff, eb.config.min_covar, eb.config.n_features) == (3, 0.7, 1e-5, 4)
    with pytest.raises(TypeError, match="unknown learner setting"):
        modalities.get("visual").config(n_sates=3)


def test_unknown_modality_lists_known_names():
    with pytest.raises(KeyError, match=r"unknown modality 'sonar'.*'visual', 'motor', 'auditory'"):
        modalities.get("sonar")
    with pytest.raises(ValueError, match="registered modalities"):
        modalities.get("sonar")


def test_duplicate_registration_needs_overwrite():
    original = modalities.get("visual")
    with pytest.raises(ModalityError, match="'visual' is already registered; pass overwrite=True"):
        modalities.register(Modality("visual", 2, visual.extract))
    try:
        replaced = modalities.register(Modality("visual", 2, visual.extract, description="x"), overwrite=True)
        assert modalities.get("visual") is replaced
    finally:
        modalities.register(original, overwrite=True)
    assert modalities.get("visual") is original


def test_new_modality_in_a_few_lines_and_output_checked():
    speed = Modality("pen_speed", 1, lambda xy: np.linalg.norm(np.diff(np.asarray(xy, float), axis=0), axis=1)[:, None],
                     {"n_states": 4, "covariance_type": "diag"})
    modalities.register(speed)
    try:
        out = modalities.get("pen_speed").extract([[0, 0], [3, 4], [3, 5]])
        assert out.dtype == torch.float64 and out.shape == (2, 1)
        assert out[:, 0].tolist() == [5.0, 1.0]
        assert modalities.get("pen_speed").extract([[0, 0], [3, 4]], dtype=torch.float32).dtype == torch.float32
    finally:
        modalities.unregister("pen_speed")
    assert "pen_speed" not in modalities.names()
    wrong = Modality("wrong_dim", 3, lambda raw: np.zeros((5, 2)))
    with pytest.raises(ValueError, match=r"returned shape \(5, 2\), expected \[T, 3\]"):
        wrong.extract(None)
    with pytest.raises(ValueError, match="NaN or Inf"):
        Modality("nan_out", 1, lambda raw: np.full((3, 1), np.nan)).extract(None)


@pytest.mark.parametrize("kwargs, msg", [
    (dict(name="", n_features=2), "name"), (dict(name="a b", n_features=2), "name"),
    (dict(name="ok", n_features=0), "n_features"), (dict(name="ok", n_features=2.5), "n_features"),
])
def test_bad_modality_definitions(kwargs, msg):
    with pytest.raises(ModalityError, match=msg):
        Modality(extractor=lambda r: r, **kwargs)
    with pytest.raises(ModalityError, match="covariance_type"):
        Modality("ok", 2, lambda r: r, {"covariance_type": "spherical"})
    with pytest.raises(ModalityError, match="unknown learner setting"):
        Modality("ok", 2, lambda r: r, {"n_sates": 3})
    with pytest.raises(ModalityError, match="n_features"):
        Modality("ok", 2, lambda r: r, {"n_features": 3})
    with pytest.raises(ModalityError, match="expects a Modality"):
        modalities.register("visual")


# ------------------------------------------------------------------------------------------------- visual
def _heart(T: int = 40, centre=(160.0, 120.0), scale: float = 5.0) -> np.ndarray:
    t = np.linspace(0, 2 * np.pi, T)
    x = 16 * np.sin(t) ** 3
    y = 13 * np.cos(t) - 5 * np.cos(2 * t) - 2 * np.cos(3 * t) - np.cos(4 * t)
    return np.stack([centre[0] + scale * x, centre[1] - scale * y], axis=1)


def test_tracker_recovers_rendered_trajectory_with_dropped_frames():
    xy = _heart()
    hidden = [7, 8, 9, 22, 23, 24, 25]
    frames = visual.render_trajectory_video(xy, size=(240, 320), radius=9, hidden=hidden, seed=3)
    assert frames.shape == (40, 240, 320, 3) and frames.dtype == np.uint8
    track = visual.track_hand(frames)
    expected = np.ones(40, bool)
    expected[hidden] = False
    np.testing.assert_array_equal(track.detected, expected)
    err = np.linalg.norm(track.xy - xy, axis=1)
    assert err[expected].max() < 1.0  # detections: sub-pixel
    assert err.max() < 3.0  # bridged frames: within a few pixels
    # linear gap filling cuts the corners of this curved path: the cubic default is better
    lin = visual.track_hand(frames, interpolation="linear")
    assert np.linalg.norm(lin.xy - xy, axis=1).max() > err.max()


def test_tracker_ignores_static_distractor_and_fails_loudly_when_lost():
    xy = _heart(30)
    frames = visual.render_trajectory_video(xy, size=(240, 320), radius=9, seed=1)
    for f in frames:  # a smaller skin-coloured blob in a corner
        cv2.circle(f, (300, 225), 6, (105, 145, 215), -1)
    track = visual.track_hand(frames)
    assert np.linalg.norm(track.xy - xy, axis=1).max() < 1.0
    lost = visual.render_trajectory_video(xy, size=(240, 320), radius=9, hidden=range(10, 18), seed=1)
    with pytest.raises(ValueError, match="not detected in 6 consecutive frames"):
        visual.track_hand(lost, max_missing=5)
    empty = visual.render_trajectory_video(xy[:5], size=(60, 80), hidden=range(5), seed=1)
    with pytest.raises(ValueError, match="not detected"):
        visual.track_hand(empty, max_missing=10)


def test_tracker_colour_segmentation():
    xy = _heart(20)
    frames = visual.render_trajectory_video(xy, size=(240, 320), radius=9, seed=4)
    track = visual.track_hand(frames, segmentation="color", lower=(0, 80, 150), upper=(25, 255, 255))
    assert np.linalg.norm(track.xy - xy, axis=1).max() < 1.0
    with pytest.raises(ValueError, match="needs HSV bounds"):
        visual.track_hand(frames, segmentation="color")
    with pytest.raises(ValueError, match="segmentation must be"):
        visual.track_hand(frames, segmentation="depth")


def test_tracker_reads_a_video_file(tmp_path):
    xy = _heart(24)
    frames = visual.render_trajectory_video(xy, size=(240, 320), radius=9, seed=2)
    path = tmp_path / "hand.avi"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 25.0, (320, 240))
    if not writer.isOpened():
        pytest.skip("this OpenCV build cannot write MJPG video")
    for f in frames:
        writer.write(f)
    writer.release()
    assert visual.read_video(path).shape == frames.shape
    dxdy = modalities.get("visual").extract(path, smoothing=0)
    assert dxdy.shape == (23, 2)
    np.testing.assert_allclose(dxdy.numpy(), np.diff(xy, axis=0), atol=2.0)
    with pytest.raises(ValueError, match="not found"):
        visual.read_video(tmp_path / "missing.avi")
    (tmp_path / "junk.avi").write_bytes(b"not a video")
    with pytest.raises(ValueError, match="video file"):
        visual.read_video(tmp_path / "junk.avi")


def test_visual_extract_forms_agree():
    xy = _heart(20)
    vis = modalities.get("visual")
    np.testing.assert_allclose(vis.extract(xy, smoothing=0).numpy(), np.diff(xy, axis=0))
    frames = visual.render_trajectory_video(xy, size=(240, 320), radius=9, seed=0)
    np.testing.assert_allclose(vis.extract(frames, smoothing=0).numpy(), np.diff(xy, axis=0), atol=1.5)
    np.testing.assert_allclose(vis.extract(list(frames)).numpy(), vis.extract(frames).numpy())
    # [T, 3] with ms timestamps at 50 Hz, resampled at 50 Hz, gives the trajectory back
    xyt = np.column_stack([xy, 1000.0 + 20.0 * np.arange(20)])
    np.testing.assert_allclose(vis.extract(xyt, rate_hz=50.0, smoothing=0).numpy(), np.diff(xy, axis=0), atol=1e-9)
    assert vis.extract(xyt, rate_hz=25.0).shape == (9, 2)


def test_visual_smoothing_removes_tracker_jitter():
    t = np.linspace(0, 2 * np.pi, 90)
    clean = np.column_stack([320 + 80 * np.cos(t), 240 + 60 * np.sin(2 * t)])
    noisy = clean + np.random.default_rng(0).normal(scale=2.5, size=clean.shape)
    vis = modalities.get("visual")
    target = np.diff(clean, axis=0)
    err_raw = np.abs(vis.extract(noisy, smoothing=0).numpy() - target).mean()
    err_smooth = np.abs(vis.extract(noisy).numpy() - target).mean()  # default Savitzky-Golay window
    assert err_smooth < 0.4 * err_raw
    # the smoother keeps a clean path's motion (order-2 polynomial fits are exact on smooth curves)
    np.testing.assert_allclose(vis.extract(clean).numpy(), target, atol=0.5)


def test_resample_and_displacements():
    xyt = np.array([[0.0, 0.0, 100.0], [10.0, -5.0, 110.0], [30.0, 5.0, 130.0]])
    out = visual.resample(xyt, rate_hz=100.0)  # instants 100, 110, 120, 130 ms
    np.testing.assert_allclose(out, [[0, 0], [10, -5], [20, 0], [30, 5]])
    np.testing.assert_allclose(visual.displacements(out), [[10, -5], [10, 5], [10, 5]])
    with pytest.raises(ValueError, match="strictly increasing"):
        visual.resample(xyt[[0, 2, 1]], 100.0)
    with pytest.raises(ValueError, match="rate_hz"):
        visual.resample(xyt, 0.0)


@pytest.mark.parametrize("raw, msg", [
    (np.array([[0.0, 1.0], [np.nan, 2.0], [3.0, 4.0]]), "NaN"),
    (np.array([[0.0, 1.0], [np.inf, 2.0], [3.0, 4.0]]), "Inf"),
    (np.zeros((0, 2)), "empty"),
    (np.zeros((5, 4)), "last dimension must be 2 or 3"),
    (np.zeros(5), "2-D"),
    (np.zeros((2, 2)), "at least 3"),
    (np.zeros((3, 24, 32, 3), np.float32), "uint8"),
    (np.zeros((3, 24, 32, 1), np.uint8), r"\[T, H, W, 3\]"),
    ("no/such/video.avi", "not found"),
])
def test_visual_bad_input(raw, msg):
    with pytest.raises(ValueError, match=msg):
        modalities.get("visual").extract(raw)


def test_real_unistroke_trajectories(unistroke):
    files = [unistroke / "s02" / "fast" / "arrow01.xml", unistroke / "s05" / "slow" / "circle03.xml",
             unistroke / "s11" / "medium" / "pigtail10.xml", unistroke / "s08" / "fast" / "star05.xml"]
    for f in files:
        if not f.is_file():
            pytest.skip(f"expected gesture file missing: {f}")
        root = ET.fromstring(f.read_text(encoding="utf-8-sig"))
        xyt = visual.read_unistroke(f)
        assert xyt.shape == (int(root.get("NumPts")), 3)
        assert xyt[-1, 2] - xyt[0, 2] == float(root.get("Millseconds"))
        assert 0 <= xyt[:, 0].min() and xyt[:, 0].max() <= 240 and 0 <= xyt[:, 1].min() and xyt[:, 1].max() <= 320
        xy = visual.resample(xyt, 60.0)
        assert xy.shape == (int(np.floor(float(root.get("Millseconds")) * 60 / 1000 + 1e-9)) + 1, 2)
        dxdy = modalities.get("visual").extract(f, smoothing=0)  # the .xml path form, default 60 Hz
        assert dxdy.shape == (xy.shape[0] - 1, 2) and dxdy.dtype == torch.float64
        np.testing.assert_allclose(dxdy.sum(0).numpy(), xy[-1] - xy[0], atol=1e-9)  # telescoping sum
        assert dxdy.abs().max() < 60  # pixels per 1/60 s: plausible stylus speed
        assert torch.equal(dxdy, modalities.get("visual").extract(xyt, smoothing=0))


def test_unistroke_corrupt_file(tmp_path):
    (tmp_path / "a.xml").write_text("<Gesture><Point X='1' Y='2'/></Gesture>", encoding="utf-8")
    with pytest.raises(ValueError, match="malformed"):
        visual.read_unistroke(tmp_path / "a.xml")
    (tmp_path / "b.xml").write_text("<Gesture><Point", encoding="utf-8")
    with pytest.raises(ValueError, match="cannot parse"):
        visual.read_unistroke(tmp_path / "b.xml")


# -------------------------------------------------------------------------------------------------- motor
def test_motor_joint_inputs():
    q = np.column_stack([np.linspace(-0.5, 0.5, 6), np.full(6, -0.3), np.full(6, 1.0), np.linspace(0.2, 1.2, 6)])
    out = modalities.get("motor").extract(q)
    assert out.shape == (6, 4) and out.dtype == torch.float64
    np.testing.assert_array_equal(out.numpy(), q)
    q5 = np.column_stack([q, np.full(6, 0.7)])
    np.testing.assert_array_equal(modalities.get("motor").extract(q5).numpy(), q)
    with pytest.raises(ValueError, match="RElbowRoll = 2.0000 rad at frame 3 is outside the Nao limits"):
        bad = q.copy()
        bad[3, 3] = 2.0
        modalities.get("motor").extract(bad)
    with pytest.raises(ValueError, match="NaN"):
        modalities.get("motor").extract(np.where(np.eye(6, 4) > 0, np.nan, q))
    with pytest.raises(ValueError, match="last dimension"):
        modalities.get("motor").extract(np.zeros((6, 6)))
    with pytest.raises(ValueError, match="at least 2"):
        modalities.get("motor").extract(q[:1])


def test_motor_from_visual_trajectory():
    robot = pytest.importorskip("robot")
    if not hasattr(robot, "trajectory_to_motor"):
        pytest.skip("robot.trajectory_to_motor is not available yet (robot/ IK is written separately)")
    xy = _heart(30, centre=(320.0, 240.0), scale=4.0)
    expected, _ = robot.trajectory_to_motor(xy)
    out = modalities.get("motor").extract(xy)
    assert out.shape == (30, 4)
    np.testing.assert_allclose(out.numpy(), np.asarray(expected, dtype=np.float64))


# ----------------------------------------------------------------------------------------------- auditory
def _reference_mfcc(x: np.ndarray, sr: int, n_mfcc=13, keep=4, frame_ms=25.0, hop_ms=10.0, n_mels=26,
                    top_db=80.0) -> np.ndarray:
    """MFCC from the definition (numpy/scipy): framing, unit-sum periodic Hann, |rfft|^2, HTK mel triangles,
    10 log10, top_db clamp, orthonormal DCT-II — independent of torchaudio."""
    win, hop = round(sr * frame_ms / 1000), round(sr * hop_ms / 1000)
    n = 1 + (x.size - win) // hop
    frames = np.stack([x[i * hop: i * hop + win] for i in range(n)])
    w = 0.5 - 0.5 * np.cos(2 * np.pi * np.arange(win) / win)
    power = np.abs(np.fft.rfft(frames * (w / w.sum()), n=win, axis=1)) ** 2
    mel = lambda f: 2595.0 * np.log10(1.0 + f / 700.0)  # noqa: E731
    hz = lambda m: 700.0 * (10.0 ** (m / 2595.0) - 1.0)  # noqa: E731
    edges = hz(np.linspace(mel(0.0), mel(sr / 2), n_mels + 2))
    f = np.arange(win // 2 + 1) * sr / win
    fb = np.stack([np.clip(np.minimum((f - edges[m]) / (edges[m + 1] - edges[m]),
                                      (edges[m + 2] - f) / (edges[m + 2] - edges[m + 1])), 0, None)
                   for m in range(n_mels)], axis=1)
    db = 10.0 * np.log10(np.maximum(power @ fb, 1e-10))
    db = np.maximum(db, db.max() - top_db)
    return scipy.fft.dct(db, type=2, norm="ortho", axis=1)[:, :n_mfcc][:, :keep]


def _read_int16_wav(path: Path) -> tuple[np.ndarray, int]:
    with wave.open(str(path), "rb") as w:
        assert w.getsampwidth() == 2 and w.getnchannels() == 1
        return np.frombuffer(w.readframes(w.getnframes()), dtype="<i2") / 32768.0, w.getframerate()


def test_read_wav_matches_stdlib_wave(fsdd):
    x, sr = auditory.read_wav(fsdd / "7_jackson_3.wav")
    ref, ref_sr = _read_int16_wav(fsdd / "7_jackson_3.wav")
    assert sr == ref_sr == 8000
    np.testing.assert_array_equal(x, ref)


def test_mfcc_matches_reference_definition(fsdd):
    x, sr = auditory.read_wav(fsdd / "4_nicolas_12.wav")
    ours = auditory.mfcc(x, sr, trim_silence=False, level_dbfs=None, remove_dc=False)  # the recording as it is ...
    ref = _reference_mfcc(x, sr, keep=auditory.KEEP)
    x = x - x.mean()  # ... and by default without its DC offset, scaled to LEVEL_DBFS
    k = 10 ** (auditory.LEVEL_DBFS / 20) / np.std(x)
    np.testing.assert_allclose(auditory.mfcc(x, sr, trim_silence=False).numpy(),
                               _reference_mfcc(x * k, sr, keep=auditory.KEEP), rtol=1e-5, atol=1e-4)
    assert ours.shape == ref.shape == (1 + (x.size - 200) // 80, 10) and ours.dtype == torch.float64
    # torchaudio builds its mel filterbank and DCT matrix in float32: agreement to ~1e-5 of values ~1-250
    np.testing.assert_allclose(ours.numpy(), ref, rtol=1e-5, atol=1e-4)
    all13 = auditory.mfcc(x, sr, keep=13, trim_silence=False, level_dbfs=None, remove_dc=False)
    np.testing.assert_allclose(all13.numpy(), _reference_mfcc(x, sr, keep=13), rtol=1e-5, atol=1e-4)
    hop5 = auditory.mfcc(x, sr, keep=4, frame_ms=20, hop_ms=5, trim_silence=False, level_dbfs=None, remove_dc=False)
    np.testing.assert_allclose(hop5.numpy(), _reference_mfcc(x, sr, frame_ms=20, hop_ms=5), rtol=1e-5, atol=1e-4)


def test_extract_is_mean_normalised_mfccs_and_their_slopes(fsdd):
    """extract = c0..c9 less their utterance mean, then each one's slope (c[t+1] - c[t-1]) / 2, edges repeated."""
    x, sr = auditory.read_wav(fsdd / "8_theo_3.wav")
    c = auditory.mfcc(x, sr).numpy()
    c = c - c.mean(0)
    padded = np.concatenate([c[:1], c, c[-1:]])
    slopes = (padded[2:] - padded[:-2]) / 2
    feats = auditory.extract((x, sr)).numpy()
    assert feats.shape == (c.shape[0], 20) == (c.shape[0], auditory.n_features())
    np.testing.assert_allclose(feats, np.concatenate([c, slopes], axis=1), rtol=1e-6, atol=1e-6)
    wide = auditory.extract((x, sr), delta_width=5).numpy()[:, 10:]
    p2 = np.concatenate([c[:1], c[:1], c, c[-1:], c[-1:]])
    np.testing.assert_allclose(wide, (p2[3:-1] - p2[1:-3] + 2 * (p2[4:] - p2[:-4])) / 10, rtol=1e-6, atol=1e-6)
    assert auditory.extract((x, sr), keep=4, deltas=False).shape[1] == 4 == auditory.n_features(4, deltas=False)


def test_mfcc_shapes_on_fsdd_files(fsdd):
    for name in ("0_george_0.wav", "3_theo_7.wav", "6_jackson_20.wav", "9_nicolas_49.wav"):
        x, sr = auditory.read_wav(fsdd / name)
        trimmed = auditory.trim_silence(x, sr)
        feats = modalities.get("auditory").extract(fsdd / name)
        assert feats.shape == (1 + (trimmed.size - 200) // 80, 20)
        assert torch.isfinite(feats).all()
        assert modalities.get("auditory").extract((x, sr)).equal(feats)


def test_different_digits_give_different_features(fsdd):
    """Leave-one-out 1-NN on utterance summaries (mean and std of c0..c3) recognises digits far above chance."""
    feats, labels = [], []
    for digit in range(10):
        for rep in range(4):
            f = auditory.mfcc(*auditory.read_wav(fsdd / f"{digit}_george_{rep}.wav")).numpy()
            feats.append(np.concatenate([f.mean(0), f.std(0)]))
            labels.append(digit)
    z = np.asarray(feats)
    z = (z - z.mean(0)) / z.std(0)
    d = np.linalg.norm(z[:, None] - z[None], axis=2) + np.diag(np.full(len(z), np.inf))
    acc = np.mean(np.asarray(labels)[d.argmin(1)] == np.asarray(labels))
    assert acc >= 0.6, acc  # chance is 0.1
    a = auditory.mfcc(*auditory.read_wav(fsdd / "0_george_0.wav"))
    b = auditory.mfcc(*auditory.read_wav(fsdd / "6_george_0.wav"))
    assert not np.allclose(a.mean(0).numpy(), b.mean(0).numpy(), atol=1.0)


def test_8k_and_resampled_16k_are_consistent(fsdd):
    x, sr = auditory.read_wav(fsdd / "2_theo_5.wav")
    x16 = resample_poly(x, 2, 1)
    f8 = auditory.mfcc(x, 8000, trim_silence=False, f_max=4000)
    f16 = auditory.mfcc(x16, 16000, trim_silence=False, f_max=4000)
    assert f8.shape == f16.shape
    assert (f8 - f16).abs().mean() < 1.0  # dB-scale coefficients agree closely
    full16 = auditory.extract((x16, 16000))  # default f_max: 4 kHz, the same band at both rates; trimming on
    e8 = auditory.extract((x, 8000))
    assert full16.shape[1] == 20 and abs(full16.shape[0] - e8.shape[0]) <= 1
    n = min(len(e8), len(full16))
    assert (full16[:n, :10] - e8[:n, :10]).abs().mean() < 0.5
    torch.testing.assert_close(auditory.mfcc(x, 8000, f_max=None), auditory.mfcc(x, 8000))  # 8 kHz: the same filters
    wide = auditory.extract((x16, 16000), f_max=None)  # filters up to 8 kHz: rate-dependent features
    assert (wide[:n, :10] - e8[:n, :10]).abs().mean() > 2.0
    assert torch.equal(auditory.mfcc(x16, 16000, f_max=1e6), auditory.mfcc(x16, 16000, f_max=None))  # ends at Nyquist


def test_silence_trimming_shortens_padded_signal(fsdd):
    x, sr = auditory.read_wav(fsdd / "5_jackson_1.wav")
    rng = np.random.default_rng(0)
    pad = lambda n: 1e-4 * rng.standard_normal(n)  # noqa: E731
    padded = np.concatenate([pad(4000), x, pad(6000)])
    trimmed = auditory.trim_silence(padded, sr)
    assert trimmed.size < x.size + 2 * 200  # the 1.25 s of padding is gone (within a frame each side)
    assert trimmed.size > 0.5 * x.size
    t_pad = auditory.mfcc(padded, sr).shape[0]
    t_raw = auditory.mfcc(padded, sr, trim_silence=False).shape[0]
    # frames straddling the recording's edges may stay (at most ceil(win / hop) = 3 per side)
    assert t_pad < t_raw - 100 and abs(t_pad - auditory.mfcc(x, sr).shape[0]) <= 6


@pytest.mark.filterwarnings("ignore::scipy.io.wavfile.WavFileWarning")  # scipy warns before failing on junk
def test_auditory_bad_input(tmp_path):
    with pytest.raises(ValueError, match="NaN"):
        auditory.mfcc(np.array([0.1, np.nan] * 500), 8000)
    with pytest.raises(ValueError, match="empty"):
        auditory.mfcc(np.zeros(0), 8000)
    with pytest.raises(ValueError, match="mono"):
        auditory.mfcc(np.zeros((2, 1000)), 8000)
    with pytest.raises(ValueError, match="silent"):
        auditory.mfcc(np.zeros(4000), 8000)
    with pytest.raises(ValueError, match="sample_rate"):
        auditory.mfcc(np.ones(4000), 0)
    with pytest.raises(ValueError, match="fewer than 2 frames"):
        auditory.mfcc(np.ones(210), 8000, trim_silence=False)
    with pytest.raises(ValueError, match="keep"):
        auditory.mfcc(np.ones(4000), 8000, keep=14)
    (tmp_path / "bad.wav").write_bytes(b"RIFF0000WAVEjunk")
    tone = np.sin(2 * np.pi * 440 * np.arange(8000) / 8000)
    for rate in ("8000", None, b"8000", [8000], 8000.5, True):
        with pytest.raises(ValueError, match="sample_rate"):
            modalities.get("auditory").extract((tone, rate))
    assert modalities.get("auditory").extract((tone, 8000.0)).shape[1] == 20  # a whole number of Hz is fine
    for width in (1, 4, 2.0, True, "3"):
        with pytest.raises(ValueError, match="delta_width must be an odd whole number"):
            modalities.get("auditory").extract((tone, 8000), delta_width=width)
    with pytest.raises(ValueError, match="deltas must be True or False"):
        modalities.get("auditory").extract((tone, 8000), deltas="no")
    with pytest.raises(ValueError, match=r"sample_rate 100 Hz is below"):
        auditory.mfcc(np.random.default_rng(0).standard_normal(7000), 100)
    with pytest.raises(ValueError, match="no speech energy"):
        modalities.get("auditory").extract((np.full(8000, 0.5), 8000))  # DC only
    with pytest.raises(ValueError, match="no speech energy"):
        auditory.mfcc(0.5 + 1e-9 * np.random.default_rng(0).standard_normal(8000), 8000)
    with pytest.raises(ValueError, match="cannot read WAV"):
        modalities.get("auditory").extract(tmp_path / "bad.wav")
    with pytest.raises(ValueError, match="not found"):
        modalities.get("auditory").extract(tmp_path / "missing.wav")
    with pytest.raises(ValueError, match="WAV path or a"):
        modalities.get("auditory").extract(np.ones(4000))


# ------------------------------------------------------------------------------------------------ emotion
def _faces(rng, n, scene_size=None):
    return [(emotion.render_face(e, rng, scene_size=scene_size), e) for e in emotion.EXPRESSIONS for _ in range(n)]


def test_eigenfaces_separates_rendered_expressions():
    rng = np.random.default_rng(0)
    train, test = _faces(rng, 20), _faces(rng, 25)
    clf = emotion.EigenfacesClassifier(n_components=20).fit([a for a, _ in train], [b for _, b in train])
    assert clf.classes_ == sorted(emotion.EXPRESSIONS) and clf.components_.shape == (20, 32 * 32)
    pred = clf.predict_many([a for a, _ in test])
    acc = np.mean([p == t for p, (_, t) in zip(pred, test)])
    assert acc >= 0.9, acc
    proba = clf.predict_proba([a for a, _ in test[:8]])
    np.testing.assert_allclose(proba.sum(1), 1.0)
    assert [clf.classes_[i] for i in proba.argmax(1)] == pred[:8]
    assert clf.predict(test[0][0]) == pred[0]


def test_face_detection_and_classification_in_scenes():
    rng = np.random.default_rng(1)
    ious = []
    for i in range(12):
        img, (x, y, w, h) = emotion.render_face(emotion.EXPRESSIONS[i % 4], rng, scene_size=(120, 160),
                                                return_box=True)
        assert img.shape == (120, 160) and img.dtype == np.uint8
        bx, by, bw, bh = emotion.detect_face(img, "contour")
        ix = max(0, min(x + w, bx + bw) - max(x, bx))
        iy = max(0, min(y + h, by + bh) - max(y, by))
        ious.append(ix * iy / (w * h + bw * bh - ix * iy))
    assert min(ious) > 0.7, ious
    train, test = _faces(rng, 20, (120, 160)), _faces(rng, 25, (120, 160))
    clf = emotion.EigenfacesClassifier().fit([a for a, _ in train], [b for _, b in train])
    acc = np.mean([p == t for p, (_, t) in zip(clf.predict_many([a for a, _ in test]), test)])
    assert acc >= 0.85, acc


def test_emotion_errors_and_detector_choice():
    rng = np.random.default_rng(2)
    with pytest.raises(ValueError, match="unknown expression 'surprised'"):
        emotion.render_face("surprised", rng)
    with pytest.raises(ValueError, match="not fitted"):
        emotion.EigenfacesClassifier().predict(emotion.render_face("happy", rng))
    with pytest.raises(ValueError, match="no face detected"):
        emotion.detect_face(np.full((64, 64), 40, np.uint8))
    with pytest.raises(ValueError, match="face_detector must be"):
        emotion.detect_face(emotion.render_face("happy", rng), "dnn")
    with pytest.raises(ValueError, match="NaN"):
        emotion.crop_face(np.full((64, 64), np.nan))
    with pytest.raises(ValueError, match="two expression classes"):
        emotion.EigenfacesClassifier().fit([emotion.render_face("happy", rng)] * 2, ["happy"] * 2)
    face = emotion.render_face("happy", rng)
    assert emotion.detect_face(face, "none") == (0, 0, 64, 64)
    assert emotion.detect_face(face, lambda g: (1, 2, 30, 40)) == (1, 2, 30, 40)
    if hasattr(cv2, "CascadeClassifier"):
        pytest.skip("this OpenCV build has Haar cascades; the missing-cascade error path is not exercised")
    with pytest.raises(RuntimeError, match="face_detector='haar' needs cv2.CascadeClassifier"):
        emotion.detect_face(face, "haar")
    assert modalities.get("emotion").extract(face).shape == (1, 1024)


# ------------------------------------------------------------------------------------------------ tactile
def test_touch_recogniser_separates_caress_from_tap_and_noise():
    rec = tactile.TouchEffectRecognizer()
    rng = np.random.default_rng(0)
    for _ in range(20):
        assert rec.recognize(tactile.caress_signal(rng)) == "caress"
        assert rec.recognize(tactile.tap_signal(rng)) is None
        assert rec.recognize(tactile.noise_signal(rng)) is None
    assert rec.recognize(tactile.caress_signal(rng, duration_s=8.0)) is None  # a long press is no caress
    d = rec.contact_duration(tactile.caress_signal(rng, duration_s=1.2))
    assert 0.9 < d < 1.3
    with pytest.raises(ValueError, match="NaN"):
        rec.recognize(np.array([0.1, np.nan, 0.2]))
    with pytest.raises(ValueError, match="empty"):
        rec.recognize(np.array([]))
    with pytest.raises(ValueError, match="1-D"):
        rec.recognize(np.zeros((4, 2)))
    assert modalities.get("tactile").extract(tactile.tap_signal(rng)).shape[1] == 1


def test_facial_or_touch_effect():
    rng = np.random.default_rng(3)
    train = _faces(rng, 15)
    clf = emotion.EigenfacesClassifier().fit([a for a, _ in train], [b for _, b in train])
    effect = FacialOrTouchEffect(clf, tactile.TouchEffectRecognizer())
    faces = {e: emotion.render_face(e, rng) for e in emotion.EXPRESSIONS}
    got = {e: effect(dict(face=faces[e])) for e in ("angry", "unhappy", "happy")}
    assert got == {"angry": "angry", "unhappy": "unhappy", "happy": "happy"}
    assert effect(dict(face=faces["neutral"])) is None
    assert effect(dict(touch=tactile.caress_signal(rng))) == "caress"
    assert effect(dict(touch=tactile.tap_signal(rng))) is None
    with pytest.raises(ValueError, match="exactly one of the keys"):
        effect(dict(face=faces["happy"], touch=tactile.tap_signal(rng)))
    with pytest.raises(ValueError, match="exactly one of the keys"):
        effect(dict(smell=1.0))
    with pytest.raises(ValueError, match="must be a dict"):
        effect(faces["happy"])


def test_speech_features_do_not_depend_on_the_recording_level(fsdd):
    """Each utterance is scaled to LEVEL_DBFS first: -30 dB or +10 dB of gain gives the same features; as recorded
    (``level_dbfs=None``) a quiet recording's coefficients move (the dB floor is absolute)."""
    x, sr = auditory.read_wav(fsdd / "3_theo_7.wav")
    ref = auditory.extract((x, sr))
    for gain in (0.03, 0.3, 10.0):
        torch.testing.assert_close(auditory.extract((x * gain, sr)), ref, rtol=0, atol=1e-9)
    raw = auditory.extract((x, sr), level_dbfs=None)
    assert (auditory.extract((x * 0.03, sr), level_dbfs=None) - raw).abs().mean() > 1.0
    for bad in (1.0, -200.0, float("nan"), "loud"):
        with pytest.raises(ValueError, match="level_dbfs"):
            auditory.extract((x, sr), level_dbfs=bad)


def test_speech_features_do_not_depend_on_a_dc_offset(fsdd):
    """The waveform's mean is removed first: an offset gives the same features; with ``remove_dc=False`` it moves
    them (the lowest mel filter, and silent frames that are no longer trimmed)."""
    x, sr = auditory.read_wav(fsdd / "3_theo_7.wav")
    ref = auditory.extract((x, sr))
    for dc in (0.01, -0.05, 0.3):
        torch.testing.assert_close(auditory.extract((x + dc, sr)), ref, rtol=0, atol=1e-6)
    kept = auditory.extract((x + 0.3 * x.std(), sr), remove_dc=False)
    n = min(len(kept), len(ref))
    assert len(kept) != len(ref) or (kept[:n] - ref[:n]).abs().mean() > 0.5
    with pytest.raises(ValueError, match="remove_dc"):
        auditory.extract((x, sr), remove_dc="yes")
