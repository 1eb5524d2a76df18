"""API tests of `cimodel teach` (cimodel/app) with the framework's test client: Algorithm 1 across requests,
every rejected input (memory unchanged), recognise-only, both modalities, save/load and restart, the CLI."""

from __future__ import annotations

import base64
import io
import socket
import threading

import numpy as np
import pytest
import torch

pytest.importorskip("fastapi", reason="the [app] extra (fastapi) is not installed")
pytest.importorskip("httpx2", reason="the test client needs httpx2 (dev extra)")

from fastapi.testclient import TestClient  # noqa: E402
from scipy.io import wavfile  # noqa: E402

import modalities  # noqa: E402

from cimodel import cli  # noqa: E402
from cimodel.app import perception  # noqa: E402
from cimodel.app.server import MAX_BODY_BYTES, create_app  # noqa: E402
from cimodel.app.session import ReplayTeacher, TeachingSession, default_learner, memory_files  # noqa: E402
from cimodel.experiments.signs import generate_signs  # noqa: E402
from cimodel.learners import RBCIL  # noqa: E402
from cimodel.learners.teachers import ScriptedTeacher, TeacherError  # noqa: E402


def strokes(sign: str, n: int, seed: int = 0, variant: str = "1") -> list[list[list[float]]]:
    """Demonstrations of a Scenario-1 sign as pointer strokes [[u, v, t_ms], ...]."""
    demos = generate_signs({(sign, variant): n}, seed=seed)
    return [np.column_stack([d.trajectory, d.timestamps_ms]).tolist() for d in demos]


def word(freqs=(300.0, 900.0), seconds: float = 0.6, rate: int = 16000, seed: int = 0, channels: int = 1) -> bytes:
    """A WAV 'word': two voiced tone segments in silence (int16)."""
    g = np.random.default_rng(seed)
    t = np.arange(int(seconds * rate)) / rate
    half = len(t) // 2
    f = np.where(np.arange(len(t)) < half, freqs[0], freqs[1])
    voice = 0.5 * np.sin(2 * np.pi * f * t) * np.hanning(len(t)) + 0.01 * g.standard_normal(len(t))
    x = np.concatenate([np.zeros(rate // 10), voice, np.zeros(rate // 10)])
    pcm = (np.clip(x, -1, 1) * 32767).astype(np.int16)
    if channels > 1:
        pcm = np.repeat(pcm[:, None], channels, axis=1)
    buf = io.BytesIO()
    wavfile.write(buf, rate, pcm)
    return buf.getvalue()


def b64(data: bytes) -> str:
    return base64.b64encode(data).decode()


@pytest.fixture(scope="module")
def hearts():
    return strokes("Heart", 4, seed=1)


@pytest.fixture(scope="module")
def ticks():
    return strokes("Tick", 3, seed=2)


def client(session: TeachingSession) -> TestClient:
    return TestClient(create_app(session), raise_server_exceptions=False)


def fingerprint(session: TeachingSession) -> tuple:
    """What must not change when a request fails."""
    return tuple((m, lr.memory.version, len(lr.history), lr.memory.wm_size, lr.memory.ltm_size,
                  tuple(sorted((c, x.label) for c, x in lr.memory.concepts.items())))
                 for m, lr in session.learners.items())


def teach(c: TestClient, stroke, answers: list[int]) -> dict:
    """Demonstrate and answer with +1/-1 in turn until a step is committed."""
    r = c.post("/api/demonstrate", json={"stroke": stroke})
    assert r.status_code == 200, r.text
    out = r.json()
    for a in answers:
        assert out["committed"] is None
        r = c.post("/api/answer", json={"demo": out["demo"], "reward": a})
        assert r.status_code == 200, r.text
        out = r.json()
    assert out["committed"] is not None
    return out


# ---------------------------------------------------------------- Algorithm 1 across requests

def test_happy_path_matches_algorithm_1_run_directly(hearts, ticks):
    session = TeachingSession("visual")
    c = client(session)
    first = teach(c, hearts[0], [])  # empty memory: a new concept at once (lines 22-24)
    assert first["committed"]["created"] and first["committed"]["concept"] == 0
    assert c.post("/api/name", json={"concept": 0, "name": "heart"}).status_code == 200

    r = c.post("/api/demonstrate", json={"stroke": hearts[1]}).json()
    p = r["proposal"]
    assert (p["concept"], p["name"], p["index"], p["of"]) == (0, "heart", 0, 1)
    perf = p["performance"]
    assert perf["modality"] == "visual" and len(perf["path"]) >= 10
    arm = perf["arm"]
    assert np.asarray(arm["points"]).shape[1:] == (4, 3) and len(arm["times"]) == len(arm["points"])
    assert arm["converged"] == 1.0 and arm["times"][0] == 0.0
    # the arm's hand, projected back to the image, draws the regenerated path (fitted to the drawing region)
    hand = np.asarray(arm["hand_xy"])
    path = np.asarray(perf["path"])
    assert abs((hand.max(0) - hand.min(0)) / (path.max(0) - path.min(0)) - arm["scale"]).max() < 0.06  # 40 frames
    second = c.post("/api/answer", json={"demo": r["demo"], "reward": 1}).json()["committed"]
    assert second["concept"] == 0 and not second["created"] and second["tries"] == 1
    assert second["first_reward"] == 1

    third = teach(c, ticks[0], [-1])  # the tick is not a heart: punished, then a new concept
    assert third["committed"]["created"] and third["committed"]["concept"] == 1
    assert third["committed"]["tried"] == [{"concept": 0, "name": "heart"}]
    fourth = teach(c, hearts[2], [1])
    assert fourth["committed"]["concept"] == 0

    state = c.get("/api/state").json()
    assert [x["name"] for x in state["concepts"]] == ["heart", None]
    assert [h["concept"] for h in state["history"]] == [0, 0, 1, 0]
    assert state["sizes"]["visual"] == [[h["step"], h["wm_size"], h["ltm_size"]] for h in state["history"]]
    assert all(len(p["thumbnail"]) > 1 for x in state["concepts"] for p in x["prototypes"])

    # the same demonstrations and answers given to Algorithm 1 directly leave the same memory
    ref = default_learner("visual")
    for s, ans in ((hearts[0], []), (hearts[1], [1]), (ticks[0], [-1]), (hearts[2], [1])):
        ref.observe(perception.stroke_sequence(s), ScriptedTeacher(ans))
    app_learner = session.learners["visual"]
    assert [r.to_dict() for r in ref.history] == [r.to_dict() for r in app_learner.history]
    assert ref.memory.wm_size == app_learner.memory.wm_size and ref.memory.ltm_size == app_learner.memory.ltm_size


def test_none_of_these_punishes_every_concept_and_founds_one(hearts, ticks):
    session = TeachingSession("visual")
    c = client(session)
    teach(c, hearts[0], [])
    teach(c, ticks[0], [-1])
    r = c.post("/api/demonstrate", json={"stroke": strokes("Arc", 1, seed=3)[0]}).json()
    ranking = [p.concept for p in session._pending.ranking]
    assert sorted(ranking) == [0, 1]
    out = c.post("/api/new-concept", json={"demo": r["demo"]}).json()["committed"]
    assert out["created"] and out["concept"] == 2
    assert [t["concept"] for t in out["tried"]] == ranking and out["first_reward"] == -1
    # the pending demonstration is gone
    assert c.post("/api/answer", json={"demo": r["demo"], "reward": 1}).status_code == 409


def test_replay_teacher_checks_the_order_and_a_changed_ranking_leaves_no_trace(hearts, ticks):
    t = ReplayTeacher(rewarded=3, shown=[1, 3])
    assert t(1) == -1 and t(3) == 1
    t.check_complete()
    with pytest.raises(TeacherError, match="page showed 1"):
        ReplayTeacher(None, shown=[1, 0])(0)
    with pytest.raises(TeacherError):
        ReplayTeacher(None, shown=[1, 0]).check_complete()

    session = TeachingSession("visual")
    c = client(session)
    teach(c, hearts[0], [])
    teach(c, ticks[0], [-1])
    r = c.post("/api/demonstrate", json={"stroke": hearts[1]}).json()
    session._pending.ranking.reverse()  # as if the memory had changed between the requests
    before = fingerprint(session)
    res = c.post("/api/answer", json={"demo": r["demo"], "reward": 1})
    assert res.status_code == 409 and res.json()["error"]["code"] == "ranking_changed"
    assert "page showed" in res.json()["error"]["message"]
    assert fingerprint(session) == before


def test_cancel_and_stale_demonstrations(hearts):
    session = TeachingSession("visual")
    c = client(session)
    teach(c, hearts[0], [])
    r = c.post("/api/demonstrate", json={"stroke": hearts[1]}).json()
    newer = c.post("/api/demonstrate", json={"stroke": hearts[2]}).json()  # replaces the pending one
    assert c.post("/api/answer", json={"demo": r["demo"], "reward": 1}).json()["error"]["code"] == \
        "no_such_demonstration"
    before = fingerprint(session)
    assert c.post("/api/cancel", json={"demo": newer["demo"]}).status_code == 200
    assert fingerprint(session) == before and c.get("/api/state").json()["pending"] is None


def test_pending_proposal_survives_a_page_reload(hearts):
    session = TeachingSession("visual")
    c = client(session)
    teach(c, hearts[0], [])
    r = c.post("/api/demonstrate", json={"stroke": hearts[1]}).json()
    pending = c.get("/api/state").json()["pending"]
    assert pending["demo"] == r["demo"] and pending["proposal"] == r["proposal"]


def test_recognise_only_leaves_the_memory_alone(hearts, ticks):
    session = TeachingSession("visual")
    c = client(session)
    assert c.post("/api/recognise", json={"stroke": hearts[0]}).json()["concept"] is None
    teach(c, hearts[0], [])
    teach(c, ticks[0], [-1])
    c.post("/api/name", json={"concept": 1, "name": "tick"})
    before = fingerprint(session)
    r = c.post("/api/recognise", json={"stroke": ticks[1]}).json()
    assert (r["concept"], r["name"]) == (1, "tick") and len(r["performance"]["path"]) > 2
    assert c.post("/api/recognise", json={"stroke": hearts[1]}).json()["concept"] == 0
    assert fingerprint(session) == before


def test_updates_are_serialised_by_the_lock(hearts):
    session = TeachingSession("visual")
    c = client(session)
    teach(c, hearts[0], [])
    codes = []

    def worker(s):
        r = c.post("/api/demonstrate", json={"stroke": s}).json()
        codes.append(c.post("/api/answer", json={"demo": r["demo"], "reward": 1}).status_code)

    threads = [threading.Thread(target=worker, args=(s,)) for s in hearts[1:4]]
    for th in threads:
        th.start()
    for th in threads:
        th.join()
    learner = session.learners["visual"]
    assert codes.count(200) >= 1 and set(codes) <= {200, 409}
    assert len(learner.history) == 1 + codes.count(200)  # every committed answer is one whole step
    assert [r.step for r in learner.history] == list(range(len(learner.history)))


# ---------------------------------------------------------------- rejected inputs

def _bad_requests(hearts):
    ok = hearts[0]
    t_back = [list(p) for p in ok]
    t_back[5][2] = t_back[4][2]
    far = [list(p) for p in ok]
    far[3][0] = 1e5
    slow = [[p[0], p[1], p[2] * 400] for p in ok]
    return [
        ("post", "/api/demonstrate", b'{"stroke": [[1, 2, NaN], [1, 2, 3], [1, 2, 4]]}', 422, "invalid_request"),
        ("post", "/api/demonstrate", b'{"stroke": [[1, 2, Infinity], [1, 2, 3], [1, 2, 4]]}', 422, "invalid_request"),
        ("post", "/api/demonstrate", {"stroke": [["a", 2, 3]] * 3}, 422, "invalid_request"),
        ("post", "/api/demonstrate", {"stroke": [[1, 2]] * 5}, 422, "invalid_request"),
        ("post", "/api/demonstrate", {"stroke": [[1.0, 2.0, float(i)] for i in range(10_001)]}, 422,
         "invalid_request"),
        ("post", "/api/demonstrate", {"stroke": ok[:2]}, 422, "invalid_demonstration"),
        ("post", "/api/demonstrate", {"stroke": t_back}, 422, "invalid_demonstration"),
        ("post", "/api/demonstrate", {"stroke": far}, 422, "invalid_demonstration"),
        ("post", "/api/demonstrate", {"stroke": slow}, 422, "invalid_demonstration"),
        ("post", "/api/demonstrate", {"stroke": ok, "path": "/etc/passwd"}, 422, "invalid_request"),
        ("post", "/api/demonstrate", {}, 422, "invalid_demonstration"),
        ("post", "/api/demonstrate", {"audio_wav_base64": b64(word())}, 422, "wrong_modalities"),
        ("post", "/api/demonstrate", {"stroke": ok, "audio_wav_base64": b64(word())}, 422, "wrong_modalities"),
        ("post", "/api/demonstrate", {"stroke": ok, "audio_wav_base64": "%%%"}, 422, "invalid_demonstration"),
        ("post", "/api/recognise", {"stroke": ok[:1]}, 422, "invalid_demonstration"),
        ("post", "/api/answer", {"demo": 999, "reward": 1}, 409, "no_such_demonstration"),
        ("post", "/api/answer", {"demo": 1, "reward": 0}, 422, "invalid_reward"),
        ("post", "/api/answer", {"demo": 1, "reward": True}, 422, "invalid_request"),
        ("post", "/api/answer", {"demo": "1", "reward": 1}, 422, "invalid_request"),
        ("post", "/api/answer", {"demo": 1}, 422, "invalid_request"),
        ("post", "/api/new-concept", {"demo": 5}, 409, "no_such_demonstration"),
        ("post", "/api/cancel", {"demo": 5}, 409, "no_such_demonstration"),
        ("post", "/api/name", {"concept": 7, "name": "x"}, 404, "unknown_concept"),
        ("post", "/api/name", {"concept": 0, "name": "   "}, 422, "invalid_name"),
        ("post", "/api/name", {"concept": 0, "name": "x" * 41}, 422, "invalid_name"),
        ("post", "/api/name", {"concept": 0, "name": "a\nb"}, 422, "invalid_name"),
        ("post", "/api/name", {"concept": 0, "name": "taken"}, 409, "name_taken"),
        ("post", "/api/name", {"concept": True, "name": "x"}, 422, "invalid_request"),
        ("post", "/api/save", {}, 409, "no_memory_file"),
        ("post", "/api/load", {}, 409, "no_memory_file"),
        ("get", "/static/../session.py", None, 404, "http_error"),
        ("get", "/static/nope.js", None, 404, "not_found"),
        ("get", "/api/nothing", None, 404, "http_error"),
    ]


def test_every_rejected_input_gives_a_json_error_and_leaves_the_memory_unchanged(hearts, ticks):
    session = TeachingSession("visual")
    c = client(session)
    teach(c, hearts[0], [])
    teach(c, ticks[0], [-1])
    c.post("/api/name", json={"concept": 1, "name": "taken"})
    pending = c.post("/api/demonstrate", json={"stroke": hearts[1]}).json()
    for method, path, body, status, code in _bad_requests(hearts):
        before = fingerprint(session)
        if method == "get":
            r = c.get(path)
        elif isinstance(body, bytes):
            r = c.post(path, content=body, headers={"content-type": "application/json"})
        else:
            r = c.post(path, json=body)
        assert (r.status_code, r.json()["error"]["code"]) == (status, code), (path, body if not isinstance(
            body, dict) or len(str(body)) < 200 else "...", r.text[:300])
        assert r.json()["error"]["message"]
        assert fingerprint(session) == before, (path, r.text[:200])
    # no rejected request replaced the pending demonstration
    assert c.post("/api/answer", json={"demo": pending["demo"], "reward": 1}).status_code == 200


def test_transport_level_rejections(hearts):
    session = TeachingSession("visual")
    c = client(session)
    r = c.post("/api/demonstrate", content=b'{"stroke": []}', headers={"content-type": "text/plain"})
    assert (r.status_code, r.json()["error"]["code"]) == (415, "unsupported_media_type")
    r = c.post("/api/demonstrate", content=b"[" * (MAX_BODY_BYTES + 1), headers={"content-type": "application/json"})
    assert (r.status_code, r.json()["error"]["code"]) == (413, "too_large")

    def chunks():  # no Content-Length: the limit holds while streaming
        for _ in range(MAX_BODY_BYTES // 65536 + 2):
            yield b" " * 65536

    r = c.post("/api/demonstrate", content=chunks(), headers={"content-type": "application/json"})
    assert r.status_code == 413
    assert c.get("/api/state", headers={"host": "attacker.example"}).status_code == 400
    assert len(session.learners["visual"].history) == 0


def test_page_and_assets_come_from_the_package_without_a_cdn():
    c = client(TeachingSession("visual"))
    page = c.get("/")
    assert page.status_code == 200 and "text/html" in page.headers["content-type"]
    for name, ctype in (("app.js", "javascript"), ("style.css", "text/css")):
        r = c.get(f"/static/{name}")
        assert r.status_code == 200 and ctype in r.headers["content-type"]
        assert f"/static/{name}" in page.text
        for text in (page.text, r.text):
            assert "https://" not in text and "http://" not in text.replace("http://www.w3.org/2000/svg", "")


# ---------------------------------------------------------------- audio, both modalities

def test_audio_uploads_are_checked_before_the_learner_sees_them():
    session = TeachingSession("auditory")
    c = client(session)
    first = c.post("/api/demonstrate", json={"audio_wav_base64": b64(word())}).json()["committed"]
    assert first["created"]
    r = c.post("/api/demonstrate", json={"audio_wav_base64": b64(word(seed=1, channels=2))}).json()
    assert r["proposal"]["concept"] == 0 and r["proposal"]["performance"]["modality"] == "auditory"
    assert np.asarray(r["proposal"]["performance"]["mfcc"]).shape[1] == modalities.get("auditory").n_features
    c.post("/api/cancel", json={"demo": r["demo"]})
    before = fingerprint(session)
    silent = io.BytesIO()
    wavfile.write(silent, 16000, np.zeros(16000, np.int16))
    cases = {
        "lasts": word(seconds=10.5),
        "sample rate": word(rate=4000),
        "channels": word(channels=3),
        "not a readable WAV": b"RIFF1234WAVEjunk",
        "silent": silent.getvalue(),
    }
    for what, data in cases.items():
        r = c.post("/api/demonstrate", json={"audio_wav_base64": b64(data)})
        assert r.status_code == 422 and what in r.json()["error"]["message"], (what, r.text)
        assert fingerprint(session) == before
    with pytest.raises(perception.PerceptionError, match="bytes"):
        perception.decode_wav(b"\0" * (perception.MAX_WAV_BYTES + 1))


def test_both_modalities_learn_in_lock_step(hearts, ticks):
    session = TeachingSession("both")
    c = client(session)
    body = lambda s, f, seed: {"stroke": s, "audio_wav_base64": b64(word(f, seed=seed))}
    first = c.post("/api/demonstrate", json=body(hearts[0], (300, 900), 0)).json()
    assert first["committed"]["created"]
    r = c.post("/api/demonstrate", json=body(hearts[1], (300, 900), 1)).json()
    assert r["proposal"]["concept"] == 0 and "arm" in r["proposal"]["performance"]
    c.post("/api/answer", json={"demo": r["demo"], "reward": 1})
    r = c.post("/api/demonstrate", json=body(ticks[0], (700, 250), 2)).json()
    out = c.post("/api/answer", json={"demo": r["demo"], "reward": -1}).json()["committed"]
    assert out["created"] and out["concept"] == 1
    c.post("/api/name", json={"concept": 1, "name": "tick"})
    for learner in session.learners.values():
        assert sorted(learner.memory.concepts) == [0, 1] and len(learner.history) == 3
        assert learner.memory.concepts[1].label == "tick"
    rec = c.post("/api/recognise", json=body(ticks[1], (700, 250), 3)).json()
    assert rec["concept"] == 1 and rec["name"] == "tick"
    missing = c.post("/api/demonstrate", json={"stroke": hearts[2]})
    assert missing.status_code == 422 and "spoken word" in missing.json()["error"]["message"]


# ---------------------------------------------------------------- save / load / restart

def test_autosave_restart_and_load(tmp_path, hearts, ticks):
    path = tmp_path / "memory.pt"
    session = TeachingSession("visual", memory=path)
    c = client(session)
    assert c.post("/api/load", json={}).status_code == 404  # nothing saved yet
    teach(c, hearts[0], [])
    assert path.exists()  # autosaved after the step
    c.post("/api/name", json={"concept": 0, "name": "heart"})
    teach(c, ticks[0], [-1])
    # the file is the learner's own format
    again = RBCIL.load(str(path))
    assert len(again.history) == 2 and again.memory.concepts[0].label == "heart"
    # a restart resumes where the person left off
    restarted = TeachingSession("visual", memory=path)
    state = client(restarted).get("/api/state").json()
    assert state["steps"] == 2 and [x["name"] for x in state["concepts"]] == ["heart", None]
    assert state["memory_file"] == "memory.pt"
    # load replaces the memory by the file's
    teach(client(restarted), hearts[1], [1])
    session.learners["visual"].memory.concepts[0].label = "changed without saving"
    assert c.post("/api/load", json={}).json()["steps"] == 3
    assert session.learners["visual"].memory.concepts[0].label == "heart"
    assert c.post("/api/save", json={}).status_code == 200


def test_failed_autosave_undoes_the_step(tmp_path, hearts):
    blocker = tmp_path / "file"
    blocker.mkdir()
    session = TeachingSession("visual", memory=blocker / "memory.pt")
    blocker.rmdir()
    blocker.write_text("x")  # its folder is now a file (a missing folder is refused at start)
    c = client(session)
    before = fingerprint(session)
    r = c.post("/api/demonstrate", json={"stroke": hearts[0]})
    assert r.status_code == 503 and r.json()["error"]["code"] == "save_failed"
    assert fingerprint(session) == before and len(session.learners["visual"].history) == 0


def test_bad_memory_files_are_refused_at_start(tmp_path, hearts):
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a learner")
    with pytest.raises(ValueError, match="cannot load the memory file"):
        TeachingSession("visual", memory=bad)
    audio = tmp_path / "audio.pt"
    s = TeachingSession("auditory", memory=audio)
    client(s).post("/api/demonstrate", json={"audio_wav_base64": b64(word())})
    with pytest.raises(ValueError, match=f"{modalities.get('auditory').n_features}-D perceptions; the visual "
                                         "modality needs 2"):
        TeachingSession("visual", memory=audio)
    both = tmp_path / "m.pt"
    files = memory_files(both, "both")
    assert [p.name for p in files.values()] == ["m.visual.pt", "m.auditory.pt"]
    files["visual"].write_bytes(b"")
    with pytest.raises(ValueError, match="only some memory files exist"):
        TeachingSession("both", memory=both)


def _cli_status(argv):
    """The exit status of ``cimodel ARGV`` (user mistakes leave through SystemExit(2), as in test_cli)."""
    try:
        return cli.main(argv)
    except SystemExit as exc:
        return exc.code


def test_cli_teach_refuses_bad_options_clearly(tmp_path, capsys):
    assert "teach" in cli.build_parser().format_help()
    assert _cli_status(["teach", "--port", "70000"]) == 2
    assert "--port" in capsys.readouterr().err
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"junk")
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        free = probe.getsockname()[1]
    assert _cli_status(["teach", "--memory", str(bad), "--port", str(free)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("cimodel: error:") and "cannot load the memory file" in err
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        assert _cli_status(["teach", "--port", str(port)]) == 2
        assert "cannot listen" in capsys.readouterr().err
    assert _cli_status(["teach", "--modality", "smell"]) == 2
    torch.set_num_threads(1)
