"""Data of the paper's experiments: generated signs (Sec. V), FSDD (Sec. V-B), $1 logs, Scenario 2 (Sec. VI)."""
from __future__ import annotations

import re
import warnings
from collections import Counter
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
from scipy.io import wavfile

from cimodel.experiments.data import Dataset, Demonstration
from cimodel.experiments.signs import (FRAME_CENTER, HALF_EXTENT, PAPER_COUNTS, SIGNS, Noise, generate_signs,
                                       subject_styles)
from cimodel.experiments import fsdd as F
from cimodel.experiments import dollar1 as D1
from cimodel.experiments import scenario2 as S2
from cimodel.experiments.reproduce import build_effect_recognizer
from modalities.emotion import render_face

SHARED = Path(__file__).resolve().parents[1].parent / "shared"
FSDD_DIR = SHARED / "data" / "fsdd"
DOLLAR_DIR = SHARED / "data" / "dollar1_unistroke"
FACTS = SHARED / "facts" / "nao-right-arm.md"


@pytest.fixture(scope="module")
def signs() -> list[Demonstration]:
    return generate_signs(seed=0)


# --------------------------------------------------------------------------------------------- signs (V)
def test_signs_paper_counts_and_subjects(signs):
    assert len(signs) == 210
    assert Counter(d.key for d in signs) == Counter(PAPER_COUNTS)
    assert Counter(d.concept for d in signs) == {"Heart": 43, "Rectangle": 23, "Infinity": 20, "Tick": 42,
                                                 "Arc": 42, "Eight": 40}
    per_subject = Counter(d.subject for d in signs)
    assert len(per_subject) == 5 and max(per_subject.values()) - min(per_subject.values()) <= 3
    assert set(d.concept for d in signs) == set(SIGNS)


def test_signs_deterministic_for_a_seed(signs):
    again = generate_signs(seed=0)
    assert all(np.array_equal(a.trajectory, b.trajectory) and a.subject == b.subject for a, b in zip(signs, again))
    other = generate_signs(seed=1)
    assert not np.allclose(signs[0].trajectory[:20], other[0].trajectory[:20])
    # A subset with other counts reproduces the same demonstrations (per-demo seeds).
    few = generate_signs(counts={("Tick", "2"): 3}, seed=0)
    full_tick2 = [d for d in signs if d.key == ("Tick", "2")][:3]
    assert all(np.array_equal(a.trajectory, b.trajectory) for a, b in zip(few, full_tick2))


def test_signs_inside_drawing_region_lengths_and_timing(signs):
    c, h = np.array(FRAME_CENTER), np.array(HALF_EXTENT)
    for d in signs:
        x = d.trajectory
        assert x.ndim == 2 and x.shape[1] == 2 and np.isfinite(x).all()
        assert np.all(np.abs(x - c) <= h), (d.key, np.abs(x - c).max(0))
        assert 60 <= len(x) <= 150
        assert np.allclose(np.diff(d.timestamps_ms), 1000 / 30)
    centres = np.array([(d.trajectory.min(0) + d.trajectory.max(0)) / 2 for d in signs])
    assert np.all(np.abs(centres - c) < 40)
    lengths = [len(d.trajectory) for d in signs]
    assert np.std(lengths) > 10                                          # not all the same length


def _left_first(d):
    """True if the path reaches its leftmost point before its rightmost."""
    return int(np.argmin(d.trajectory[:, 0])) < int(np.argmax(d.trajectory[:, 0]))


def test_sign_variants_are_perceptually_different(signs):
    by = lambda k: [d for d in signs if d.key == k]
    for sign in ("Tick", "Arc"):                                         # left-to-right vs right-to-left
        assert all(d.trajectory[-1, 0] > d.trajectory[0, 0] + 60 for d in by((sign, "1")))
        assert all(d.trajectory[-1, 0] < d.trajectory[0, 0] - 60 for d in by((sign, "2")))
    early_u = lambda d: (d.trajectory[: len(d.trajectory) // 5, 0] - d.trajectory[0, 0]).mean()
    assert all(early_u(d) < 0 for d in by(("Eight", "1")))               # Eight: left first / right first
    assert all(early_u(d) > 0 for d in by(("Eight", "2")))
    for d in by(("Eight", "1")) + by(("Eight", "2")):                    # both start at the top
        assert d.trajectory[0, 1] - d.trajectory[:, 1].min() < 0.15 * np.ptp(d.trajectory[:, 1])
    height = lambda d: (d.trajectory[0, 1] - d.trajectory[:, 1].min()) / np.ptp(d.trajectory[:, 1])
    assert all(height(d) < 0.6 and _left_first(d) for d in by(("Heart", "1")))      # top cusp, left lobe
    assert all(height(d) > 0.8 and not _left_first(d) for d in by(("Heart", "2")))  # bottom tip, right lobe
    for d in by(("Rectangle", "1")):                                     # top-left corner, to the right
        lo, hi = d.trajectory.min(0), d.trajectory.max(0)
        n = max(3, int(0.1 * len(d.trajectory)))
        assert np.all((d.trajectory[0] - lo) / (hi - lo) < 0.4) and d.trajectory[n, 0] > d.trajectory[0, 0]
    for d in by(("Infinity", "1")):                                      # centre crossing, right loop first
        centre = (d.trajectory.min(0) + d.trajectory.max(0)) / 2
        assert np.abs(d.trajectory[0] - centre)[0] < 0.25 * np.ptp(d.trajectory[:, 0]) and not _left_first(d)


def test_subjects_differ_in_scale_and_speed_is_not_uniform(signs):
    styles = subject_styles(5, seed=signs[0].meta["seed"])
    scale = {s.name: s.scale for s in styles}
    assert max(scale.values()) / min(scale.values()) > 1.3
    hearts = [d for d in signs if d.concept == "Heart"]
    size = {}
    for d in hearts:
        size.setdefault(d.subject, []).append(np.ptp(d.trajectory[:, 0]))
    med = {s: np.median(v) for s, v in size.items()}
    big, small = max(scale, key=scale.get), min(scale, key=scale.get)
    assert med[big] > 1.15 * med[small]                                  # the largest subject draws largest
    for d in signs:
        speed = np.linalg.norm(np.diff(d.trajectory, axis=0), axis=1)
        assert speed.std() / speed.mean() > 0.25                        # bell profile, slow in bends
    # Tremor: second differences are not zero (noise), but small relative to the path.
    acc = np.abs(np.diff(signs[0].trajectory, 2, axis=0)).mean()
    assert 0.05 < acc < 12.0


def test_bad_counts_are_errors():
    with pytest.raises(ValueError, match="unknown sign variant"):
        generate_signs(counts={("Rectangle", "2"): 3})
    with pytest.raises(ValueError, match="non-negative"):
        generate_signs(counts={("Heart", "1"): -1})
    with pytest.raises(ValueError, match="n_subjects"):
        generate_signs(n_subjects=0)
    with pytest.raises(ValueError, match="noise"):
        generate_signs(noise=Noise(tracker_noise_px=-1.0))


def test_noise_levels_change_the_jitter():
    quiet = generate_signs(counts={("Arc", "1"): 3}, noise=Noise(0.0, 0.0, 0.0))
    noisy = generate_signs(counts={("Arc", "1"): 3}, noise=Noise(0.05, 1.0, 3.0))
    rough = lambda ds: np.mean([np.abs(np.diff(d.trajectory, 2, axis=0)).mean() for d in ds])
    assert rough(noisy) > 3 * rough(quiet)


def test_signs_with_motor_through_robot_ik():
    torch.set_num_threads(1)
    demos = generate_signs(counts={("Tick", "1"): 2, ("Heart", "2"): 1}, seed=3, with_motor=True)
    lim = S2.JOINT_LIMITS
    for d in demos:
        assert d.motor.shape == (len(d.trajectory), 4) and np.isfinite(d.motor).all()
        assert np.all(d.motor >= lim[:, 0] - 1e-6) and np.all(d.motor <= lim[:, 1] + 1e-6)
        assert np.abs(np.diff(d.motor, axis=0)).max() < 0.2                 # continuous joint path
    # Padding by holding the last point does not change a shorter trajectory's motor signal.
    alone = generate_signs(counts={("Heart", "2"): 1}, seed=3, with_motor=True)[0]
    same = [d for d in demos if d.key == ("Heart", "2")][0]
    assert np.allclose(alone.motor, same.motor, atol=1e-5)


def test_signs_render_video():
    d = generate_signs(counts={("Arc", "1"): 1}, render_video=True)[0]
    assert d.frames.shape[:1] == (len(d.trajectory),) and d.frames.shape[1:3] == (480, 640)
    with pytest.raises(ValueError, match="GiB"):
        generate_signs(render_video=True)                                  # 210 videos would not fit


# --------------------------------------------------------------------------------------------- Dataset
def test_stratified_kfold_and_leave_subjects_out(signs):
    ds = Dataset(signs, "signs")
    folds = ds.split_kfold(k=5, seed=0)
    assert len(folds) == 5
    tests = np.concatenate([f.test for f in folds])
    assert np.array_equal(np.sort(tests), np.arange(210))
    for f in folds:
        assert not set(f.train) & set(f.test) and len(f.train) + len(f.test) == 210
        assert 41 <= len(f.test) <= 43
    for key, n in PAPER_COUNTS.items():
        per_fold = [sum(ds[i].key == key for i in f.test) for f in folds]
        assert max(per_fold) - min(per_fold) <= 1 and sum(per_fold) == n
    again = ds.split_kfold(k=5, seed=0)
    assert all(np.array_equal(a.test, b.test) for a, b in zip(folds, again))
    assert not all(np.array_equal(a.test, b.test) for a, b in zip(folds, ds.split_kfold(k=5, seed=1)))
    lso = ds.split_by_subject()
    assert len(lso) == 5
    for f in lso:
        assert not {ds[i].subject for i in f.train} & {ds[i].subject for i in f.test}
    assert ds.labels().max() == 5 and ds.concept_names == list(SIGNS)
    with pytest.raises(ValueError):
        ds.split_kfold(k=1)


# --------------------------------------------------------------------------------------------- FSDD (V-B)
needs_fsdd = pytest.mark.skipif(not FSDD_DIR.is_dir(), reason=f"FSDD data not found at {FSDD_DIR}")


@needs_fsdd
def test_fsdd_counts_mapping_and_audio():
    demos = F.load_fsdd(FSDD_DIR, load_audio=False)
    assert len(demos) == 2000
    per = Counter((d.meta["digit"], d.subject) for d in demos)
    assert set(per.values()) == {50} and {s for _, s in per} == {"george", "jackson", "nicolas", "theo"}
    expected = {0: "Heart", 1: "Heart", 3: "Rectangle", 6: "Infinity", 2: "Tick", 5: "Tick", 4: "Arc", 7: "Arc",
                8: "Eight", 9: "Eight"}
    for d in demos:
        assert d.concept == expected[d.meta["digit"]] and d.variant == str(d.meta["digit"])
        assert Path(d.audio_path).name == f"{d.meta['digit']}_{d.subject}_{d.meta['index']}.wav"
    few = F.load_fsdd(FSDD_DIR, digits=[0, 3], speakers=["george"], max_per_digit_speaker=4)
    assert [(d.meta["digit"], d.meta["index"]) for d in few] == [(0, i) for i in range(4)] + [(3, i) for i in range(4)]
    wave, sr = few[0].audio
    assert sr == 8000 and wave.dtype == np.float32 and wave.ndim == 1 and 0.01 < np.abs(wave).max() <= 1.0
    assert F.default_fsdd_folder().resolve() == FSDD_DIR.resolve()
    with pytest.raises(ValueError, match="speakers"):
        F.load_fsdd(FSDD_DIR, speakers=["nobody"], load_audio=False)


@needs_fsdd
def test_fsdd_paper_counts_and_pairing_with_gestures(signs):
    audio = F.select_paper_counts(F.load_fsdd(FSDD_DIR, load_audio=False), seed=0)
    assert len(audio) == 210
    per_digit = Counter(d.meta["digit"] for d in audio)
    assert all(per_digit[F.SIGN_TO_DIGIT[k]] == n for k, n in PAPER_COUNTS.items())
    assert len({d.subject for d in audio if d.meta["digit"] == 0}) == 4       # speakers balanced
    paired = F.pair_with_gestures(audio, signs, seed=0)
    assert len(paired) == 210
    for a, p in zip(audio, paired):
        assert p.key == F.DIGIT_TO_SIGN[a.meta["digit"]] and p.audio_path == a.audio_path
        src = [g for g in signs if g.key == p.key and g.subject == p.meta["gesture_subject"]
               and g.meta["rep"] == p.meta["gesture_rep"]]
        assert len(src) == 1 and src[0].trajectory is p.trajectory
    # Same counts on both sides -> every gesture used exactly once.
    assert len({(p.key, p.meta["gesture_rep"]) for p in paired}) == 210
    with pytest.raises(ValueError, match="no gesture"):
        F.pair_with_gestures(audio, [g for g in signs if g.concept != "Arc"])


def test_fsdd_bad_folders(tmp_path):
    with pytest.raises(ValueError, match="does not exist"):
        F.load_fsdd(tmp_path / "missing")
    with pytest.raises(ValueError, match="no FSDD files"):
        F.load_fsdd(tmp_path)
    (tmp_path / "hello.wav").write_bytes(b"RIFF")
    (tmp_path / "notes.txt").write_text("x")
    with pytest.raises(ValueError, match="no FSDD files"):
        F.load_fsdd(tmp_path)
    wavfile.write(tmp_path / "7_ann_0.wav", 8000, (np.sin(np.arange(800) * 0.3) * 8000).astype(np.int16))
    with pytest.warns(F.FSDDSkippedFilesWarning, match="hello.wav"):
        demos = F.load_fsdd(tmp_path)
    assert len(demos) == 1 and demos[0].key == ("Arc", "7") and demos[0].meta["sign_variant"] == "2"
    assert np.isclose(np.abs(demos[0].audio[0]).max(), 8000 / 32768, atol=1e-3)
    (tmp_path / "8_ann_0.wav").write_bytes(b"RIFF\x00\x00garbage")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", F.FSDDSkippedFilesWarning)
        with pytest.raises(ValueError, match="8_ann_0.wav"):
            F.load_fsdd(tmp_path)
    (tmp_path / "8_ann_0.wav").unlink()
    wavfile.write(tmp_path / "9_ann_0.wav", 8000, np.zeros((100, 2), np.int16))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", F.FSDDSkippedFilesWarning)
        with pytest.raises(ValueError, match="channels"):
            F.load_fsdd(tmp_path)
    (tmp_path / "9_ann_0.wav").unlink()
    whole = (tmp_path / "7_ann_0.wav").read_bytes()
    (tmp_path / "7_ann_0.wav").write_bytes(whole[:len(whole) // 2])  # the one WAV reader refuses a truncated file
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", F.FSDDSkippedFilesWarning)
        with pytest.raises(ValueError, match="7_ann_0.wav.*truncated"):
            F.load_fsdd(tmp_path)


# --------------------------------------------------------------------------------------------- $1 logs
needs_dollar = pytest.mark.skipif(not (DOLLAR_DIR / "xml_logs").is_dir(),
                                  reason=f"$1 unistroke logs not found at {DOLLAR_DIR}")


@pytest.fixture(scope="module")
def dollar():
    return D1.load_dollar1(DOLLAR_DIR)


@needs_dollar
def test_dollar1_counts_timestamps_and_attributes(dollar):
    assert len(dollar) == 3360
    assert Counter(d.subject for d in dollar) == {s: 480 for s in ("s02", "s03", "s05", "s06", "s08", "s09", "s11")}
    assert set(Counter((d.subject, d.meta["speed"], d.variant) for d in dollar).values()) == {10}
    assert Counter(d.meta["speed"] for d in dollar) == {"slow": 1120, "medium": 1120, "fast": 1120}
    for d in dollar:
        t = d.timestamps_ms
        assert t[0] == 0 and np.all(np.diff(t) > 0) and len(t) == len(d.trajectory) >= 25
    # Agreement with the file's own header (NumPts, Millseconds) on a sample of files.
    for d in dollar[::97]:
        head = Path(d.meta["path"]).read_bytes()[:400].decode("utf-8-sig")
        assert int(re.search(r'NumPts="(\d+)"', head)[1]) == len(d.trajectory)
        assert int(re.search(r'Millseconds="(\d+)"', head)[1]) == d.timestamps_ms[-1]
    assert D1.default_dollar1_folder().resolve() == DOLLAR_DIR.resolve()


@needs_dollar
def test_dollar1_grouping_and_filters(dollar):
    assert set(D1.DOLLAR1_CONCEPTS) == set(D1.DOLLAR1_GESTURES) and len(D1.DOLLAR1_GESTURES) == 16
    assert {d.variant for d in dollar} == set(D1.DOLLAR1_GESTURES)
    variants = {}
    for g, c in D1.DOLLAR1_CONCEPTS.items():
        variants.setdefault(c, []).append(g)
    assert len(variants) >= 5 and all(1 <= len(v) <= 3 for v in variants.values())
    assert sum(len(v) >= 2 for v in variants.values()) >= 5                   # relational: several variants
    assert all(d.concept == D1.DOLLAR1_CONCEPTS[d.variant] for d in dollar)
    few = D1.load_dollar1(DOLLAR_DIR / "xml_logs", gestures=["check", "v"], subjects=["s02"], speeds=["fast"])
    assert len(few) == 20 and {d.concept for d in few} == {"confirm"}
    framed = D1.load_dollar1(DOLLAR_DIR, subjects=["s05"], image_frame=True)
    pts = np.concatenate([d.trajectory for d in framed])
    assert np.all(np.abs(pts - np.array(FRAME_CENTER)) <= np.array(HALF_EXTENT))
    with pytest.raises(ValueError, match="unknown gestures"):
        D1.load_dollar1(DOLLAR_DIR, gestures=["spiral"])
    with pytest.raises(ValueError, match="unknown subjects"):
        D1.load_dollar1(DOLLAR_DIR, subjects=["s04"])                          # the held-out split is absent


def _write_log(path: Path, points, bom: bool = True):
    body = ('<?xml version="1.0" encoding="utf-8" standalone="yes"?>\n<Gesture Name="v01" Subject="2" '
            'Speed="fast" Number="1">\n' + "".join(f'  <Point X="{x}" Y="{y}" T="{t}" />\n' for x, y, t in points)
            + "</Gesture>\n")
    path.write_bytes((b"\xef\xbb\xbf" if bom else b"") + body.encode("utf-8"))


def test_dollar1_xml_bom_and_bad_files(tmp_path):
    for bom in (True, False):
        _write_log(tmp_path / "a.xml", [(1, 2, 1000), (3, 4, 1014), (5, 9, 1030)], bom=bom)
        xy, t, attrs = D1.read_dollar1_xml(tmp_path / "a.xml")
        assert xy.tolist() == [[1, 2], [3, 4], [5, 9]] and t.tolist() == [0, 14, 30] and attrs["Speed"] == "fast"
    _write_log(tmp_path / "b.xml", [(1, 2, 1000), (3, 4, 1000)])
    with pytest.raises(ValueError, match="strictly increase"):
        D1.read_dollar1_xml(tmp_path / "b.xml")
    _write_log(tmp_path / "c.xml", [(1, 2, 1000)])
    with pytest.raises(ValueError, match="at least 2"):
        D1.read_dollar1_xml(tmp_path / "c.xml")
    (tmp_path / "d.xml").write_bytes(b"\xef\xbb\xbf<Gesture><Point X=")
    with pytest.raises(ValueError, match="cannot parse"):
        D1.read_dollar1_xml(tmp_path / "d.xml")
    with pytest.raises(ValueError, match="no subject folders"):
        D1.load_dollar1(tmp_path)
    logs = tmp_path / "xml_logs" / "s01" / "fast"
    logs.mkdir(parents=True)
    _write_log(logs / "v01.xml", [(1, 2, 1000), (3, 4, 1014)])
    demos = D1.load_dollar1(tmp_path)
    assert len(demos) == 1 and demos[0].key == ("confirm", "v") and demos[0].meta["rep"] == 1


# --------------------------------------------------------------------------------------------- Scenario 2
@pytest.fixture(scope="module")
def scenario2():
    return S2.generate_scenario2(seed=0, with_effects=False)


def test_scenario2_counts_labels_and_determinism(scenario2):
    assert len(scenario2) == 120
    assert Counter(d.variant for d in scenario2) == {a: 15 for a in S2.ACTIONS} and len(S2.ACTIONS) == 8
    assert Counter(d.concept for d in scenario2) == {"Anger": 30, "Unhappiness": 30, "Happiness": 15, "Love": 45}
    assert {d.meta["effect_label"] for d in scenario2 if d.concept == "Love"} == {"caress"}
    assert [S2.effect_label(c) for c in ("Anger", "Unhappiness", "Happiness", "Love")] == \
        ["angry", "unhappy", "happy", "caress"]
    again = S2.generate_scenario2(seed=0, with_effects=False)
    assert all(np.array_equal(a.motor, b.motor) for a, b in zip(scenario2, again))
    assert not np.allclose(scenario2[0].motor[:30], S2.generate_scenario2(seed=1, with_effects=False)[0].motor[:30])
    with pytest.raises(ValueError, match="unknown action"):
        S2.generate_scenario2(actions=["Waving"])
    with pytest.raises(ValueError, match="unknown Scenario 2 concept"):
        S2.effect_label("Fear")


def test_scenario2_joint_limits(scenario2):
    lim = S2.JOINT_LIMITS
    if FACTS.is_file():  # the limits are the published ones
        text = FACTS.read_text()
        for j, name in enumerate(S2.JOINT_NAMES):
            lo, hi = re.search(rf"\| {name} \| (−?-?[\d.]+) \| (−?-?[\d.]+) \|", text).groups()
            assert np.allclose(lim[j], [float(lo.replace("−", "-")), float(hi.replace("−", "-"))])
    for d in scenario2:
        q = d.motor
        assert q.shape[1] == 4 and 60 <= len(q) <= 150 and np.isfinite(q).all()
        assert np.all(q >= lim[:, 0]) and np.all(q <= lim[:, 1])
        assert np.all(np.abs(np.diff(q, axis=0)).max(0) * 30 < S2.MAX_VELOCITY)   # within the speed limits


def test_scenario2_actions_are_distinct_but_varied(scenario2):
    def resample(q, n=40):
        t = np.linspace(0, 1, len(q))
        return np.stack([np.interp(np.linspace(0, 1, n), t, q[:, j]) for j in range(4)], 1).ravel()
    X = np.stack([resample(d.motor) for d in scenario2])
    y = np.array([S2.ACTIONS.index(d.variant) for d in scenario2])
    means = np.stack([X[y == a].mean(0) for a in range(8)])
    pred = np.argmin(((X[:, None] - means[None]) ** 2).sum(-1), axis=1)
    assert (pred == y).mean() >= 0.95
    for a in range(8):                                                # demonstrations of an action vary
        assert X[y == a].std(0).mean() > 0.02
        assert len({len(d.motor) for d in scenario2 if S2.ACTIONS.index(d.variant) == a}) > 3


def test_scenario2_effects_rendered_or_from_folder(tmp_path):
    rng = np.random.default_rng(0)
    for e in S2.FACE_EXPRESSIONS:
        (tmp_path / e).mkdir()
        for i in range(2):
            cv2.imwrite(str(tmp_path / e / f"{i}.png"), render_face(e, rng))
    acts = ["Striking from Right", "Hitting on Chest", "Throwing Fist Up & Down"]
    demos = S2.generate_scenario2(n_per_action=2, actions=acts, faces_dir=tmp_path)
    for d in demos:
        assert d.effect["face"].shape == (64, 64)
        assert Path(d.meta["face_path"]).parent.name == d.meta["effect_label"]
    recognise = build_effect_recognizer(faces_dir=tmp_path)           # what `run scenario2 --faces` perceives with
    assert [recognise(d.effect) for d in demos] == [d.meta["effect_label"] for d in demos]
    base = S2.generate_scenario2(n_per_action=2, actions=acts, with_effects=False)
    assert all(np.array_equal(a.motor, b.motor) for a, b in zip(demos, base))   # effects don't shift the seeds
    (tmp_path / "happy" / "0.png").unlink()
    (tmp_path / "happy" / "1.png").unlink()
    with pytest.raises(ValueError, match="happy"):
        S2.generate_scenario2(n_per_action=1, actions=acts, faces_dir=tmp_path)
    rendered = S2.generate_scenario2(n_per_action=1, actions=acts)
    assert all(d.effect["face"].ndim == 2 and d.effect["face"].dtype == np.uint8 for d in rendered)


def test_scenario2_love_touch_effect():
    demos = S2.generate_scenario2(n_per_action=2, actions=["Air Kiss", "Caressing the Face"])
    assert all("touch" in d.effect and d.meta["effect_label"] == "caress" for d in demos)
