"""Bad input to the teaching app (`cimodel teach`: HTTP API and session object) and to the robot package: clear
errors naming the problem, the learner memory (its saved bytes) unchanged after a refused request."""

from __future__ import annotations

import base64
import io
import re

import pytest
import torch

import robot

NAN = float("nan")


# ---------------------------------------------------------------- the app

@pytest.fixture(scope="module")
def app():
    """tests/test_app.py's helpers (strokes, word, b64, client); skips without the [app] extra."""
    return pytest.importorskip("test_app")


def memory_bytes(session) -> dict[str, bytes]:
    """Each learner's saved file, as bytes: what must not change when a request is refused."""
    out = {}
    for m, learner in session.learners.items():
        buf = io.BytesIO()
        learner.save(buf)
        out[m] = buf.getvalue()
    return out


def test_stroke_coordinates_must_be_json_numbers(app):
    from cimodel.app.session import TeachingSession

    session = TeachingSession("visual")
    c = app.client(session)
    heart = app.strokes("Heart", 1, seed=1)[0]
    before = memory_bytes(session)
    for bad in ([[str(u), str(v), str(t)] for u, v, t in heart], [[True, False, t] for _, _, t in heart]):
        r = c.post("/api/demonstrate", json={"stroke": bad})
        assert (r.status_code, r.json()["error"]["code"]) == (422, "invalid_request"), r.text[:200]
        assert "stroke.0.0: Input should be a valid number" in r.json()["error"]["message"]
        assert memory_bytes(session) == before
    ints = [[round(u), round(v), round(t)] for u, v, t in heart]  # JSON integers are numbers
    assert c.post("/api/demonstrate", json={"stroke": ints}).status_code == 200


def test_failed_autosave_of_one_modality_puts_the_other_file_back(tmp_path, app):
    from cimodel.app.session import TeachingSession, memory_files

    path = tmp_path / "m.pt"
    session = TeachingSession("both", memory=path)
    c = app.client(session)
    heart, tick = app.strokes("Heart", 1, seed=1)[0], app.strokes("Tick", 1, seed=2)[0]
    first = c.post("/api/demonstrate", json={"stroke": heart, "audio_wav_base64": app.b64(app.word())})
    assert first.status_code == 200
    files = memory_files(path, "both")
    saved = {m: p.read_bytes() for m, p in files.items()}
    before = memory_bytes(session)
    files["auditory"].unlink()
    files["auditory"].mkdir()  # the second file's save fails, after the first one was written
    r = c.post("/api/demonstrate", json={"stroke": tick, "audio_wav_base64": app.b64(app.word((700, 250), seed=1))})
    r = c.post("/api/answer", json={"demo": r.json()["demo"], "reward": -1})
    assert (r.status_code, r.json()["error"]["code"]) == (503, "save_failed")
    assert "memory is as it was before this request" in r.json()["error"]["message"]
    assert memory_bytes(session) == before
    assert files["visual"].read_bytes() == saved["visual"]  # not one step ahead of the auditory file
    files["auditory"].rmdir()
    files["auditory"].write_bytes(saved["auditory"])
    restarted = TeachingSession("both", memory=path)  # the files still agree
    assert [len(lr.history) for lr in restarted.learners.values()] == [1, 1]


def test_session_arguments_of_the_wrong_kind_are_session_errors(tmp_path, app):
    from cimodel.app.session import SessionError, TeachingSession

    with pytest.raises(SessionError, match="unknown modality mode"):
        TeachingSession(["visual"])
    for memory in ("", "  ", 123):
        with pytest.raises(SessionError, match="the memory file must be a non-empty path"):
            TeachingSession("visual", memory=memory)
    session = TeachingSession("visual")
    c = app.client(session)
    c.post("/api/demonstrate", json={"stroke": app.strokes("Heart", 1, seed=1)[0]})
    before = memory_bytes(session)
    for bad in (None, [torch.zeros(20, 2)], "visual"):
        with pytest.raises(SessionError, match="must map modality names to perception sequences") as info:
            session.demonstrate(bad)
        assert info.value.status == 422
        with pytest.raises(SessionError, match="must map modality names"):
            session.recognise(bad)
    assert memory_bytes(session) == before


def test_decode_wav_names_a_payload_that_is_not_bytes(app):
    from cimodel.app.perception import PerceptionError, decode_wav

    for bad in ("RIFF....WAVE", base64.b64encode(app.word()).decode(), [1, 2], None):
        with pytest.raises(PerceptionError, match=f"audio must be the WAV file's bytes, got {type(bad).__name__}"):
            decode_wav(bad)
    with pytest.raises(PerceptionError, match="audio is empty"):
        decode_wav(b"")


# ---------------------------------------------------------------- robot

@pytest.fixture(scope="module")
def arm():
    return robot.default_arm()


def test_within_limits_and_clamp_check_their_joint_angles(arm):
    for f in (arm.within_limits, arm.clamp):
        with pytest.raises(ValueError, match=re.escape("joint angles must have shape [..., 5], got (3,)")):
            f(torch.zeros(3))
        with pytest.raises(ValueError, match=re.escape("must have shape [..., 5], got (4, 1)")):
            f(torch.zeros(4, 1))  # broadcast silently before
        with pytest.raises(ValueError, match="joint angles must be finite"):
            f(torch.tensor([0.0, NAN, 0.0, 0.5, 0.0]))
    assert arm.clamp([0.0, 0.0, 0.0, 0.0, 0.0])[3] == arm.lower[3]  # a list works like a tensor


@pytest.mark.parametrize("edit, message", [
    (lambda t: t.replace('lower="-2.0857"', 'lower="nan"', 1), "RShoulderPitch.*lower=nan.*finite with lower <= upper"),
    (lambda t: t.replace('lower="-2.0857" upper="2.0857"', 'lower="2.0857" upper="-2.0857"', 1),
     "RShoulderPitch.*lower <= upper"),
    (lambda t: t.replace('velocity="8.27"', 'velocity="0"', 1), "RShoulderPitch.*velocity=0.0"),
    (lambda t: re.sub(r'<axis xyz="[^"]*"', '<axis xyz="0 0 0"', t, count=1), "RShoulderPitch.*axis.*non-zero"),
    (lambda t: re.sub(r'(<joint name="RShoulderPitch".*?<origin xyz=")[^"]*"', r'\1nan 0 0"', t, count=1,
                      flags=re.S), "RShoulderPitch.*non-finite <origin"),
])
def test_urdf_with_nonsense_values_is_refused(tmp_path, edit, message):
    text = robot.URDF_PATH.read_text()
    bad = edit(text)
    assert bad != text
    path = tmp_path / "arm.urdf"
    path.write_text(bad)
    with pytest.raises(ValueError, match=message):
        robot.NaoRightArm(urdf_path=path)


def test_urdf_that_is_not_text_is_refused_naming_the_file(tmp_path):
    path = tmp_path / "arm.urdf"
    path.write_bytes(b"\xff\xfe\x00<robot>")
    with pytest.raises(ValueError, match="arm.urdf: not a readable URDF .not UTF-8"):
        robot.NaoRightArm(urdf_path=path)


def test_ik_never_returns_nan_joint_angles(arm):
    hand = robot.perform(arm.rest_pose()[None]).hand
    with pytest.raises(ValueError, match=re.escape("damping must be a finite number in [0, 1]")):
        robot.solve_path(arm, hand, damping=1e200)  # damping**2 overflowed: NaN q reported as converged
    far = torch.tensor([[1e160, 0.0, 0.0]], dtype=torch.float64)
    with pytest.raises(robot.UnreachableTargetError, match="too far away to compute with in torch.float64 at frame 0"):
        robot.solve_path(arm, far, raise_on_failure=False)  # the squared error overflowed: NaN q
    with pytest.raises(robot.UnreachableTargetError, match="too far away"):
        robot.trajectory_to_motor(torch.tensor([[1e300, 0.0]], dtype=torch.float64), raise_on_failure=False)
    res = robot.solve_path(arm, torch.tensor([[10.0, 0.0, 0.0]], dtype=torch.float64), raise_on_failure=False)
    assert bool(res.out_of_reach.all()) and bool(torch.isfinite(res.q).all())  # merely out of reach: as before


def test_active_joints_must_be_a_sequence_of_names(arm):
    hand = robot.perform(arm.rest_pose()[None]).hand
    for bad in ("RShoulderPitch", 5):
        with pytest.raises(TypeError, match=f"must be a sequence of joint names, got {type(bad).__name__}"):
            robot.solve_path(arm, hand, active_joints=bad)
    assert robot.solve_path(arm, hand, active_joints=["RShoulderPitch", "RShoulderRoll"]).all_converged


def test_drawing_plane_checks_points_sizes_and_region():
    plane = robot.DrawingPlane()
    for f in (plane.to_image, plane.distance):
        with pytest.raises(ValueError, match="torso points must be finite"):
            f(torch.tensor([[NAN, 0.0, 0.0]]))
        with pytest.raises(ValueError, match=re.escape("torso points must have shape [..., 3], got (4, 2)")):
            f(torch.zeros(4, 2))
    with pytest.raises(ValueError, match=re.escape("image points must have shape [..., 2], got (4, 1)")):
        plane.in_region(torch.zeros(4, 1))  # broadcast to a wrong answer before
    with pytest.raises(ValueError, match="image points must be finite"):
        plane.in_region(torch.tensor([[NAN, 0.0]]))
    with pytest.raises(ValueError, match=re.escape("half_px[0] must be a finite number")):
        plane.in_region(torch.zeros(4, 2), half_px=(NAN, 10.0))
    with pytest.raises(ValueError, match="half_px must be"):
        plane.in_region(torch.zeros(4, 2), half_px="ab")
    for size, message in ((None, "image_size must be"), ((640,), "image_size must be"),
                          ((-640, 480), "image_size width must be an integer >= 1"),
                          ((640, NAN), "image_size height must be an integer >= 1")):
        with pytest.raises(ValueError, match=re.escape(message)):
            robot.DrawingPlane(image_size=size)
    assert plane.in_region(torch.tensor([[320.0, 240.0], [0.0, 0.0]])).tolist() == [True, False]


def test_motor_signal_conversions_refuse_nan():
    with pytest.raises(ValueError, match="motor signal must be finite"):
        robot.motor_to_joints(torch.full((3, 4), NAN))
    with pytest.raises(ValueError, match="joint angles must be finite"):
        robot.motor_signal(torch.full((3, 5), NAN))


def test_integrated_path_that_overflows_is_refused():
    with pytest.raises(ValueError, match="displacements are too large: the integrated path overflows torch.float64"):
        robot.integrate_displacements(torch.full((4, 2), 1e308, dtype=torch.float64))
    with pytest.raises(ValueError, match="overflows torch.float32"):
        robot.integrate_displacements(torch.full((4, 2), 3e38))
    with pytest.raises(ValueError, match="overflows"):
        robot.integrate_displacements(torch.full((1, 2), 1e308, dtype=torch.float64), start_xy=(1.7e308, 0.0))


def test_time_joint_trajectory_checks_its_path_duration_and_rate():
    from robot.regenerate import MAX_RESAMPLED_FRAMES

    q = torch.linspace(0, 0.5, 10, dtype=torch.float64)[:, None].repeat(1, 5)
    with pytest.raises(ValueError, match="joint trajectory must be finite"):
        robot.time_joint_trajectory(torch.full((5, 5), NAN), 1.0)
    with pytest.raises(ValueError, match=re.escape("joint trajectory must have shape [..., 5], got (5, 3)")):
        robot.time_joint_trajectory(torch.zeros(5, 3), 1.0)
    with pytest.raises(ValueError, match="too short to time this trajectory"):
        robot.time_joint_trajectory(q, 1.0, max_velocity_fraction=1e-320)
    with pytest.raises(ValueError, match=f"at most {MAX_RESAMPLED_FRAMES} are produced"):
        robot.time_joint_trajectory(q, 1.0, rate_hz=1e9)  # 8 GB of frames before
    with pytest.raises(ValueError, match="would give inf frames"):
        robot.time_joint_trajectory(q, 1e308, rate_hz=100.0)  # OverflowError before
    _, times, *_ = robot.time_joint_trajectory(q, 1.0, rate_hz=100.0)
    assert len(times) == 101


def test_plot_arm_pose_3d_checks_n_poses():
    q = torch.zeros(3, 5, dtype=torch.float64)
    for bad in (0, -3, 2.5, "3"):
        with pytest.raises(ValueError, match="n_poses must be an integer >= 1"):
            robot.plot_arm_pose_3d(q, n_poses=bad)


def test_arm_and_plane_arguments_of_the_wrong_type_are_named():
    q = torch.zeros(4, 5, dtype=torch.float64)
    m = torch.zeros(4, 4, dtype=torch.float64)
    calls = {
        "plane": [lambda v: robot.perform(q, plane=v), lambda v: robot.trajectory_to_motor(torch.zeros(3, 2), plane=v),
                  lambda v: robot.regenerate_visual(torch.ones(3, 2), 1.0, plane=v),
                  lambda v: robot.regenerate_motor(m, 1.0, plane=v),
                  lambda v: robot.integrate_displacements(torch.ones(3, 2), plane=v),
                  lambda v: robot.plot_arm_pose_3d(q, plane=v)],
        "arm": [lambda v: robot.perform(q, arm=v), lambda v: robot.motor_signal(q, arm=v),
                lambda v: robot.motor_to_joints(m, arm=v), lambda v: robot.time_joint_trajectory(q, 1.0, arm=v),
                lambda v: robot.regenerate_motor(m, 1.0, arm=v), lambda v: robot.plot_arm_pose_3d(q, arm=v)],
    }
    kinds = {"plane": "robot.DrawingPlane", "arm": "robot.NaoRightArm"}
    for name, fns in calls.items():
        for fn in fns:
            for bad in ("xy", 3):
                with pytest.raises(TypeError, match=rf"{name} must be a {re.escape(kinds[name])} .*got {type(bad).__name__}"):
                    fn(bad)
    assert robot.perform(q, plane=robot.DrawingPlane(), arm=robot.default_arm()).hand.shape == (4, 3)
