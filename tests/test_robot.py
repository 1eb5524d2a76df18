"""Tests of robot/: the Nao right arm URDF, FK/Jacobian, IK of hand paths, the drawing plane, Perform(m),
the motor signal, regeneration under velocity limits, and the plots."""

from __future__ import annotations

import math

import matplotlib

matplotlib.use("Agg")

import numpy as np
import pytest
import torch

import robot
from robot import UnreachableTargetError

# Published table (../shared/facts/nao-right-arm.md), metres / rad / rad/s.
SHOULDER = np.array([0.0, -0.098, 0.100])
ELBOW_OFFSET = np.array([0.105, -0.015, 0.0])
LOWER_ARM = np.array([0.05595, 0.0, 0.0])
HAND_OFFSET = np.array([0.05775, 0.0, -0.01231])
TABLE = {
    "RShoulderPitch": (-2.0857, 2.0857, 8.27),
    "RShoulderRoll": (-1.3265, 0.3142, 7.19),
    "RElbowYaw": (-2.0857, 2.0857, 8.27),
    "RElbowRoll": (0.0349, 1.5446, 7.19),
    "RWristYaw": (-1.8238, 1.8238, 24.62),
}


def rx(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def ry(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def rz(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def fk_by_hand(q) -> np.ndarray:
    """Hand point from the table with numpy rotation matrices (independent of robot/ and pytorch-kinematics)."""
    q1, q2, q3, q4, q5 = (float(v) for v in q)
    r_shoulder = ry(q1) @ rz(q2)
    r_elbow = r_shoulder @ rx(q3) @ rz(q4)
    r_wrist = r_elbow @ rx(q5)
    return SHOULDER + r_shoulder @ ELBOW_OFFSET + r_elbow @ LOWER_ARM + r_wrist @ HAND_OFFSET


@pytest.fixture(scope="module")
def arm():
    return robot.NaoRightArm(dtype=torch.float64)


def heart_xy(n: int, width: float) -> np.ndarray:
    """Classic heart curve, ``width`` across, centred on its bounding box, v pointing down (image style)."""
    t = np.linspace(0.0, 2 * np.pi, n)
    x = 16 * np.sin(t) ** 3
    y = 13 * np.cos(t) - 5 * np.cos(2 * t) - 2 * np.cos(3 * t) - np.cos(4 * t)
    pts = np.stack([x, -y], axis=-1) * (width / 32.0)
    return pts - 0.5 * (pts.min(0) + pts.max(0))


def random_q(arm, n, seed, elbow_min=0.0):
    g = torch.Generator().manual_seed(seed)
    q = arm.lower + (arm.upper - arm.lower) * torch.rand(n, 5, generator=g, dtype=torch.float64)
    q[:, 3] = q[:, 3].clamp(min=elbow_min)
    q[:, 4] = 0.0  # RWristYaw is held at 0 by the IK
    return q


# ---------------------------------------------------------------- URDF and forward kinematics

def test_urdf_joints_limits_and_velocities_match_the_table(arm):
    assert arm.joint_names == tuple(TABLE)
    assert arm.chain.get_joint_parameter_names() == list(TABLE)
    np.testing.assert_allclose(arm.lower.numpy(), [v[0] for v in TABLE.values()])
    np.testing.assert_allclose(arm.upper.numpy(), [v[1] for v in TABLE.values()])
    np.testing.assert_allclose(arm.max_velocity.numpy(), [v[2] for v in TABLE.values()])
    assert robot.URDF_PATH.name == "nao_right_arm.urdf" and robot.URDF_PATH.exists()


def test_fk_zero_pose_is_the_published_hand_point(arm):
    p = arm.forward_kinematics(torch.zeros(5, dtype=torch.float64))
    np.testing.assert_allclose(p.numpy(), [0.219, -0.113, 0.088], atol=1e-3)
    # exact sum of the offsets: 0.105 + 0.05595 + 0.05775, -0.098 - 0.015, 0.100 - 0.01231
    np.testing.assert_allclose(p.numpy(), [0.21870, -0.11300, 0.08769], atol=1e-12)


def test_fk_hand_computed_poses(arm):
    # RShoulderPitch = +pi/2 (about +Y): the arm points straight down; the hand's -Z offset turns to -X.
    q = torch.tensor([math.pi / 2, 0, 0, 0, 0], dtype=torch.float64)
    np.testing.assert_allclose(arm.forward_kinematics(q).numpy(), [-0.01231, -0.113, 0.1 - 0.2187], atol=1e-12)
    # RElbowRoll = +pi/2 (about +Z): the forearm (0.1137 m long in x) swings towards +Y at the elbow.
    q = torch.tensor([0, 0, 0, math.pi / 2, 0], dtype=torch.float64)
    np.testing.assert_allclose(arm.forward_kinematics(q).numpy(), [0.105, -0.113 + 0.1137, 0.08769], atol=1e-12)
    # RWristYaw = pi/2 (about +X): the hand's 12.31 mm downward offset turns to +Y.
    q = torch.tensor([0, 0, 0, 0, math.pi / 2], dtype=torch.float64)
    np.testing.assert_allclose(arm.forward_kinematics(q).numpy(), [0.2187, -0.113 + 0.01231, 0.1], atol=1e-12)


def test_fk_matches_numpy_rotation_chain_on_random_poses(arm):
    g = torch.Generator().manual_seed(1)
    q = arm.lower + (arm.upper - arm.lower) * torch.rand(50, 5, generator=g, dtype=torch.float64)
    expected = np.stack([fk_by_hand(qi) for qi in q.numpy()])
    np.testing.assert_allclose(arm.forward_kinematics(q).numpy(), expected, atol=1e-12)


def test_fk_and_jacobian_match_pytorch_kinematics(arm):
    g = torch.Generator().manual_seed(2)
    q = arm.lower + (arm.upper - arm.lower) * torch.rand(4, 7, 5, generator=g, dtype=torch.float64)
    p = arm.forward_kinematics(q)
    assert p.shape == (4, 7, 3)
    flat = q.reshape(-1, 5)
    ref_p = arm.chain.forward_kinematics(flat).get_matrix()[:, :3, 3]
    ref_j = arm.chain.jacobian(flat)[:, :3]
    # pytorch-kinematics parses offsets in float32 (~1e-8 m rounding)
    np.testing.assert_allclose(p.reshape(-1, 3).numpy(), ref_p.numpy(), atol=1e-7)
    jac = arm.jacobian(q)
    assert jac.shape == (4, 7, 3, 5)
    np.testing.assert_allclose(jac.reshape(-1, 3, 5).numpy(), ref_j.numpy(), atol=1e-7)


def test_jacobian_matches_finite_differences(arm):
    q = random_q(arm, 5, seed=3)
    q[:, 4] = 0.3
    jac = arm.jacobian(q)
    h = 1e-6
    for j in range(5):
        dq = torch.zeros(5, dtype=torch.float64)
        dq[j] = h
        num = (arm.forward_kinematics(q + dq) - arm.forward_kinematics(q - dq)) / (2 * h)
        np.testing.assert_allclose(jac[..., j].numpy(), num.numpy(), atol=1e-8)


def test_float32_arm_agrees_with_float64(arm):
    arm32 = robot.NaoRightArm(dtype=torch.float32)
    q = random_q(arm, 20, seed=4)
    p32 = arm32.forward_kinematics(q.float())
    assert p32.dtype == torch.float32
    np.testing.assert_allclose(p32.double().numpy(), arm.forward_kinematics(q).numpy(), atol=1e-6)
    with pytest.raises(ValueError):
        robot.NaoRightArm(dtype=torch.float16)


def test_fk_rejects_bad_input(arm):
    with pytest.raises(ValueError, match="shape"):
        arm.forward_kinematics(torch.zeros(4, dtype=torch.float64))
    with pytest.raises(ValueError, match="NaN"):
        arm.forward_kinematics(torch.tensor([0, float("nan"), 0, 0, 0], dtype=torch.float64))


# ---------------------------------------------------------------- inverse kinematics

def test_fk_ik_fk_round_trip_on_random_reachable_targets(arm):
    q_true = random_q(arm, 300, seed=5)
    targets = arm.forward_kinematics(q_true)
    res = arm.inverse_kinematics(targets[:, None, :], raise_on_failure=False)  # 300 one-frame paths
    assert res.q.shape == (300, 1, 5)
    err = (arm.forward_kinematics(res.q) - targets[:, None]).norm(dim=-1)
    assert float(err.max()) < 1e-3  # under 1 mm everywhere
    np.testing.assert_allclose(err.numpy(), res.error.numpy(), atol=1e-12)
    assert bool(arm.within_limits(res.q).all())
    # away from the straight-elbow singularity every target converges to the 1 um tolerance
    well = q_true[:, 3] > 0.2
    assert bool(res.converged[well].all())
    assert float(res.converged.float().mean()) > 0.97


def _heart_points(n=100, width=0.05, center=(0.17, -0.11, 0.09)):
    h = torch.as_tensor(heart_xy(n, width))
    c = torch.tensor(center, dtype=torch.float64)
    return torch.stack([torch.full((n,), c[0].item(), dtype=torch.float64), c[1] - h[:, 0], c[2] - h[:, 1]], -1)


def test_5cm_heart_is_traced_with_every_frame_converged_and_small_joint_steps(arm):
    pts = _heart_points()
    res = arm.inverse_kinematics(pts)
    assert res.q.shape == (100, 5) and res.error.shape == (100,) and res.converged.shape == (100,)
    assert res.all_converged
    assert res.max_error < 1e-6
    np.testing.assert_allclose(arm.forward_kinematics(res.q).numpy(), pts.numpy(), atol=1e-6)
    assert res.max_joint_step < 0.03  # rad per frame, 100 frames around a 5 cm heart (~15 cm of path)
    assert bool(arm.within_limits(res.q).all())
    assert not bool(res.at_limit.any())
    elbow = res.q[:, 3]
    assert float(elbow.min()) > arm.lower[3] + 0.3 and float(elbow.max()) < arm.upper[3] - 0.2
    assert bool((res.q[:, 4] == 0).all())  # RWristYaw held


def test_full_size_sign_at_region_edge_is_tracked():
    """240 px signs against each edge of the +-160 x +-120 px drawing region, and the region's perimeter."""
    arm = robot.default_arm()
    plane = robot.DrawingPlane()
    hw, hh = robot.REGION_HALF_PX
    c = plane.center_px.numpy()
    heart = heart_xy(120, 240.0)  # 240 px wide, ~218 px tall
    hx, hy = heart[:, 0].max(), heart[:, 1].max()
    paths = [heart + c + [dx, dy] for dx in (-(hw - hx), hw - hx) for dy in (-(hh - hy), hh - hy)]
    corners = np.array([[-hw, -hh], [hw, -hh], [hw, hh], [-hw, hh], [-hw, -hh]]) + c
    s = np.linspace(0, 1, 30, endpoint=False)[:, None]
    paths.append(np.concatenate([a + (b - a) * s for a, b in zip(corners[:-1], corners[1:])]))
    xy = torch.tensor(np.stack(paths))
    assert bool(plane.in_region(xy).all())
    motor, res = robot.trajectory_to_motor(xy, plane, arm)
    assert motor.shape == (5, 120, 4)
    assert res.all_converged  # every frame of every path
    assert res.max_joint_step < 0.05
    assert not bool(res.at_limit.any())
    elbow = res.q[..., 3]
    assert float(elbow.min()) > float(arm.lower[3]) + 0.5 and float(elbow.max()) < float(arm.upper[3]) - 0.2
    perf = robot.perform(res.q, plane, arm)
    np.testing.assert_allclose(perf.xy.numpy(), xy.numpy(), atol=0.01)  # px


def test_batched_ik_equals_one_path_at_a_time(arm):
    t = torch.linspace(0, 2 * math.pi, 60, dtype=torch.float64)
    plane = robot.DrawingPlane()
    xy = torch.stack([torch.stack([320 + r * torch.sin(t), 240 + 0.5 * r * torch.sin(2 * t)], -1)
                      for r in (60.0, 90.0, 120.0)])
    pts = plane.to_torso(xy)
    batched = arm.inverse_kinematics(pts)
    for b in range(3):
        single = arm.inverse_kinematics(pts[b])
        np.testing.assert_allclose(batched.q[b].numpy(), single.q.numpy(), atol=1e-9)
        np.testing.assert_array_equal(batched.iterations[b].numpy(), single.iterations.numpy())


def test_repeated_sign_does_not_drift(arm):
    t = torch.linspace(0, 2 * math.pi, 81, dtype=torch.float64)[:-1]
    xy = torch.stack([320 + 100 * torch.sin(t), 240 + 50 * torch.sin(2 * t)], -1)
    motor, res = robot.trajectory_to_motor(torch.cat([xy, xy, xy]), arm=arm)
    assert float((motor[80:160] - motor[:80]).abs().max()) < 0.01
    assert float((motor[160:] - motor[80:160]).abs().max()) < 0.01


def test_warm_start_q0_is_used(arm):
    pts = _heart_points(20)
    res = arm.inverse_kinematics(pts)
    again = arm.inverse_kinematics(pts[5:], q0=res.q[4])
    assert abs(float(again.joint_step[1:].max()) - float(res.joint_step[6:].max())) < 0.01
    np.testing.assert_allclose(again.q[0].numpy(), res.q[5].numpy(), atol=0.05)
    with pytest.raises(ValueError, match="q0"):
        arm.inverse_kinematics(pts, q0=torch.zeros(3, dtype=torch.float64))


def test_out_of_reach_target_raises_naming_the_frames(arm):
    pts = _heart_points(10)
    pts[3] = torch.tensor([0.5, -0.1, 0.1])  # 0.5 m from the shoulder: beyond the 0.22 m reach
    pts[7] = torch.tensor([0.0, -0.098, 0.1])  # at the shoulder itself: inside the minimum reach
    with pytest.raises(UnreachableTargetError, match="frame 3, frame 7") as info:
        arm.inverse_kinematics(pts)
    assert isinstance(info.value, ValueError)
    assert info.value.frames == [(0, 3), (0, 7)]


def test_target_behind_joint_limits_raises_with_diagnostics(arm):
    pts = _heart_points(6)
    pts[4] = torch.tensor([-0.15, -0.10, 0.10])  # within arm length but behind the back: joint limits
    with pytest.raises(UnreachableTargetError, match="frame 4") as info:
        arm.inverse_kinematics(pts)
    res = info.value.result
    assert res is not None and info.value.frames == [(0, 4)]
    assert not bool(res.converged[4]) and bool(res.converged[:4].all())
    assert float(res.error[4]) > 0.01
    quiet = arm.inverse_kinematics(pts, raise_on_failure=False)
    assert quiet.converged.tolist() == [True, True, True, True, False, True]


def test_nan_targets_raise(arm):
    pts = _heart_points(8)
    pts[2, 1] = float("nan")
    with pytest.raises(UnreachableTargetError, match="NaN") as info:
        arm.inverse_kinematics(pts)
    assert info.value.frames == [(0, 2)]
    xy = torch.full((2, 5, 2), 320.0, dtype=torch.float64)
    xy[1, 3, 0] = float("inf")
    with pytest.raises(ValueError, match=r"path 1, frame 3"):
        robot.trajectory_to_motor(xy)
    with pytest.raises(ValueError, match="shape"):
        arm.inverse_kinematics(torch.zeros(5, 2, dtype=torch.float64))
    with pytest.raises(ValueError, match="at least one frame"):
        arm.inverse_kinematics(torch.zeros(0, 3, dtype=torch.float64))


def test_out_of_reach_without_raising_returns_per_frame_flags(arm):
    """raise_on_failure=False: an out-of-reach target is flagged, not raised (issue 11 item 8)."""
    pts = _heart_points(10)
    pts[3] = torch.tensor([0.5, -0.1, 0.1])  # beyond the 0.22 m reach
    pts[7] = torch.tensor([0.0, -0.098, 0.1])  # inside the minimum reach
    res = arm.inverse_kinematics(pts, raise_on_failure=False)
    flags = [i not in (3, 7) for i in range(10)]
    assert res.converged.tolist() == flags
    assert res.out_of_reach.tolist() == [not f for f in flags]
    lo, hi = arm.reach(0.0)
    shoulder_dist = float((pts[3] - arm.shoulder).norm())
    # the closest approach: the hand stretched towards the target, about (distance - max reach) short of it
    assert float(res.error[3]) == pytest.approx(shoulder_dist - hi, abs=0.01)
    assert float(res.error[7]) > 0.05
    assert bool(torch.isfinite(res.q).all()) and bool(arm.within_limits(res.q).all())
    np.testing.assert_allclose(arm.forward_kinematics(res.q[~res.out_of_reach]).numpy(),
                               pts[~res.out_of_reach].numpy(), atol=1e-6)
    # batched, and through the drawing plane: a point 2000 px off the image is flagged on its own path only
    xy = torch.full((2, 4, 2), 320.0, dtype=torch.float64)
    xy[1, 2] = torch.tensor([2320.0, 240.0])
    motor, res2 = robot.trajectory_to_motor(xy, raise_on_failure=False)
    assert motor.shape == (2, 4, 4)
    assert res2.converged.tolist() == [[True] * 4, [True, True, False, True]]
    assert res2.out_of_reach.tolist() == [[False] * 4, [False, False, True, False]]


@pytest.mark.parametrize("option, value", [
    ("tol", -1), ("tol", 0.0), ("tol", float("nan")), ("tol", float("inf")), ("tol", "1e-6"),
    ("max_iter", 0), ("max_iter", 2.5), ("max_iter", True), ("damping", -1e-3), ("damping", float("nan")),
    ("rest_gain", 1.5), ("rest_gain", -0.1), ("max_step", 0.0), ("max_step", -1.0),
    ("raise_on_failure", "no"), ("active_joints", ()),
])
def test_nonsense_ik_options_are_rejected(arm, option, value):
    pts = _heart_points(5)
    with pytest.raises(ValueError, match=option):
        arm.inverse_kinematics(pts, **{option: value})


def test_nonsense_regeneration_options_are_rejected():
    dxdy, _ = _infinity_dxdy(20)
    motor, _ = robot.trajectory_to_motor(robot.integrate_displacements(dxdy))
    with pytest.raises(ValueError, match="duration_s"):
        robot.regenerate_visual(dxdy, float("nan"))
    with pytest.raises(ValueError, match="max_velocity_fraction"):
        robot.regenerate_visual(dxdy, 2.0, max_velocity_fraction=float("nan"))
    with pytest.raises(ValueError, match="rate_hz"):
        robot.regenerate_motor(motor, 2.0, rate_hz=float("inf"))
    with pytest.raises(ValueError, match="limit_tolerance"):
        robot.regenerate_motor(motor, 2.0, limit_tolerance=-0.1)
    with pytest.raises(ValueError, match="scale"):
        robot.DrawingPlane(scale=float("nan"))


def _write_urdf(path, body: str):
    path.write_text(f'<?xml version="1.0"?><robot name="broken">{body}</robot>')
    return path


def test_broken_urdfs_get_clear_errors(tmp_path):
    good = robot.URDF_PATH.read_text()
    no_joints = _write_urdf(tmp_path / "no_joints.urdf", '<link name="torso"/><link name="r_hand_point"/>')
    with pytest.raises(ValueError, match="no joints"):
        robot.NaoRightArm(urdf_path=no_joints)
    with pytest.raises(ValueError, match="no joints"):  # not even a link: still a clear message
        robot.NaoRightArm(urdf_path=_write_urdf(tmp_path / "empty.urdf", ""))
    (tmp_path / "garbage.urdf").write_text("this is not xml <<<")
    with pytest.raises(ValueError, match="not a readable URDF"):
        robot.NaoRightArm(urdf_path=tmp_path / "garbage.urdf")
    no_hand = tmp_path / "no_hand.urdf"
    no_hand.write_text(good.replace("r_hand_point", "r_hand_tip"))
    with pytest.raises(ValueError, match="r_hand_point"):
        robot.NaoRightArm(urdf_path=no_hand)
    no_limit = tmp_path / "no_limit.urdf"
    no_limit.write_text(good.replace('<limit lower="-2.0857" upper="2.0857" velocity="8.27" effort="0"/>', "", 1))
    with pytest.raises(ValueError, match="RShoulderPitch.*limit"):
        robot.NaoRightArm(urdf_path=no_limit)
    with pytest.raises(OSError):
        robot.NaoRightArm(urdf_path=tmp_path / "missing.urdf")


@pytest.mark.parametrize("bad", ["abc", None, b"\x00" * 40, [1.0, "x", 0, 0, 0], [1j, 0, 0, 0, 0]])
def test_non_numeric_joint_angles_get_a_clear_error(arm, bad):
    with pytest.raises(TypeError, match="joint angles must be real numbers"):
        arm.forward_kinematics(bad)
    with pytest.raises(TypeError, match="joint angles must be real numbers"):
        arm.jacobian(bad)
    with pytest.raises(TypeError, match="image points must be real numbers"):
        robot.DrawingPlane().to_torso(bad)
    # numeric lists are fine
    np.testing.assert_allclose(arm.forward_kinematics([0, 0, 0, 0, 0]).numpy(), [0.2187, -0.113, 0.08769])


def test_float32_ik(arm):
    arm32 = robot.NaoRightArm(dtype=torch.float32)
    res32 = arm32.inverse_kinematics(_heart_points(50).float())
    res64 = arm.inverse_kinematics(_heart_points(50))
    assert res32.q.dtype == torch.float32 and res32.all_converged
    np.testing.assert_allclose(res32.q.double().numpy(), res64.q.numpy(), atol=1e-4)


# ---------------------------------------------------------------- drawing plane, Perform, motor signal

def test_drawing_plane_orientation_scale_and_round_trip():
    plane = robot.DrawingPlane()
    centre = plane.to_torso(torch.tensor([320.0, 240.0], dtype=torch.float64))
    np.testing.assert_allclose(centre.numpy(), robot.DEFAULT_CENTER, atol=1e-12)
    # image right = the robot's right = -Y; image down = -Z
    right = plane.to_torso(torch.tensor([330.0, 240.0], dtype=torch.float64)) - centre
    down = plane.to_torso(torch.tensor([320.0, 250.0], dtype=torch.float64)) - centre
    np.testing.assert_allclose(right.numpy(), [0, -10 * robot.DEFAULT_SCALE, 0], atol=1e-15)
    np.testing.assert_allclose(down.numpy(), [0, 0, -10 * robot.DEFAULT_SCALE], atol=1e-15)
    xy = torch.rand(3, 7, 2, dtype=torch.float64) * torch.tensor([640.0, 480.0])
    np.testing.assert_allclose(plane.to_image(plane.to_torso(xy)).numpy(), xy.numpy(), atol=1e-9)
    custom = robot.DrawingPlane(center=(0.18, -0.1, 0.1), u_axis=(0, -1, 0), v_axis=(-0.6, 0, -0.8), scale=2e-4)
    p = custom.to_torso(xy)
    np.testing.assert_allclose(custom.distance(p).numpy(), 0.0, atol=1e-12)
    np.testing.assert_allclose(custom.to_image(p).numpy(), xy.numpy(), atol=1e-9)
    with pytest.raises(ValueError, match="orthogonal"):
        robot.DrawingPlane(u_axis=(0, -1, 0), v_axis=(0, -1, -1))
    with pytest.raises(ValueError):
        robot.DrawingPlane(scale=0.0)
    with pytest.raises(ValueError, match="NaN"):
        plane.to_torso(torch.tensor([[float("nan"), 1.0]]))


def test_perform_inverts_trajectory_to_motor():
    t = torch.linspace(0, 2 * math.pi, 70, dtype=torch.float64)
    xy = torch.stack([300 + 90 * torch.sin(t) ** 3, 250 - 60 * torch.cos(t)], -1)
    motor, res = robot.trajectory_to_motor(xy)
    assert motor.shape == (70, 4) and res.q.shape == (70, 5)
    np.testing.assert_allclose(motor.numpy(), res.q[:, :4].numpy())
    np.testing.assert_allclose(robot.motor_signal(res.q).numpy(), motor.numpy())
    for m in (res.q, motor):  # Perform(m) from the joint or the 4-D motor trajectory
        perf = robot.perform(m)
        assert perf.hand.shape == (70, 3) and perf.xy.shape == (70, 2)
        np.testing.assert_allclose(perf.xy.numpy(), xy.numpy(), atol=0.01)
        np.testing.assert_allclose(perf.off_plane.numpy(), 0.0, atol=1e-6)


def test_motor_signal_picks_shoulder_and_elbow_joints():
    q = torch.arange(15, dtype=torch.float64).reshape(3, 5)
    np.testing.assert_array_equal(robot.motor_signal(q).numpy(), q[:, :4].numpy())
    assert robot.MOTOR_JOINTS == ("RShoulderPitch", "RShoulderRoll", "RElbowYaw", "RElbowRoll")
    back = robot.motor_to_joints(robot.motor_signal(q), wrist_yaw=0.5)
    np.testing.assert_array_equal(back[:, 4].numpy(), 0.5)
    with pytest.raises(ValueError):
        robot.motor_signal(torch.zeros(3, 4))


# ---------------------------------------------------------------- regeneration

def _infinity_dxdy(n=80, r=100.0):
    t = torch.linspace(0, 2 * math.pi, n + 1, dtype=torch.float64)
    xy = torch.stack([r * torch.sin(t), 0.5 * r * torch.sin(2 * t)], -1)
    return torch.diff(xy, dim=0), xy


def test_regenerate_visual_respects_velocity_limits():
    arm = robot.default_arm()
    dxdy, xy = _infinity_dxdy()
    slow = robot.regenerate_visual(dxdy, duration_s=4.0)
    assert slow.time_scale == 1.0 and slow.duration_s == 4.0 and slow.q.shape == (81, 5)
    assert slow.peak_velocity_ratio <= 1.0
    # the integrated path is centred on the drawing region and traced
    np.testing.assert_allclose(slow.xy.numpy(), (xy + torch.tensor([320.0, 240.0])).numpy(), atol=1e-9)
    np.testing.assert_allclose(slow.performance.xy.numpy(), slow.xy.numpy(), atol=0.01)
    fast = robot.regenerate_visual(dxdy, duration_s=0.05)
    assert fast.time_scale > 1.0
    assert fast.duration_s == pytest.approx(0.05 * fast.time_scale)
    assert fast.peak_velocity_ratio == pytest.approx(1.0, abs=1e-9)  # slowed exactly to the limit
    assert bool((fast.velocity.abs() <= arm.max_velocity * (1 + 1e-9)).all())
    ratio_at_request = (torch.diff(fast.q, dim=0).abs() / (0.05 / 80) / arm.max_velocity).max()
    assert float(ratio_at_request) == pytest.approx(fast.time_scale)
    start = robot.regenerate_visual(dxdy, 2.0, start_xy=(300.0, 250.0))
    np.testing.assert_allclose(start.xy[0].numpy(), [300.0, 250.0])


def test_regenerate_motor_respects_velocity_limits_and_joint_limits():
    arm = robot.default_arm()
    dxdy, xy = _infinity_dxdy(60)
    motor, _ = robot.trajectory_to_motor(xy + torch.tensor([320.0, 240.0]))
    reg = robot.regenerate_motor(motor, 0.02, rate_hz=500.0)
    assert reg.time_scale > 1.0 and reg.q.shape[1] == 5
    assert bool((reg.velocity.abs() <= arm.max_velocity * (1 + 1e-9)).all())
    assert reg.times[-1].item() == pytest.approx(reg.duration_s)
    assert abs(float(reg.times[1] - reg.times[0]) - 1 / 500.0) < 1e-3
    np.testing.assert_allclose(reg.performance.xy[0].numpy(), (xy[0] + torch.tensor([320.0, 240.0])).numpy(),
                               atol=0.01)
    ok = robot.regenerate_motor(motor, 10.0)
    assert ok.time_scale == 1.0 and ok.n_clamped == 0
    nudged = motor.clone()
    nudged[5, 3] = arm.upper[3] + 0.01
    assert robot.regenerate_motor(nudged, 10.0).n_clamped == 1
    nudged[7, 1] = arm.upper[1] + 0.5
    with pytest.raises(ValueError, match="RShoulderRoll"):
        robot.regenerate_motor(nudged, 10.0)
    with pytest.raises(ValueError, match="two frames"):
        robot.regenerate_motor(motor[:1], 1.0)
    with pytest.raises(ValueError, match="duration"):
        robot.regenerate_motor(motor, 0.0)


# ---------------------------------------------------------------- plots

def test_plots_produce_figures():
    from matplotlib.figure import Figure

    dxdy, xy = _infinity_dxdy(50)
    reg = robot.regenerate_visual(dxdy, 2.0)
    training = [reg.xy * 1.05 + 3.0, reg.xy * 0.95 - 2.0]
    fig = robot.plot_regenerated(reg.xy, training, title="Infinity")
    assert isinstance(fig, Figure)
    ax = fig.axes[0]
    styles = [line.get_linestyle() for line in ax.get_lines()]
    assert styles.count("--") == 2 and styles.count("-") == 1
    start = [ln for ln in ax.get_lines() if ln.get_marker() == "o"][0]
    assert start.get_markeredgecolor() == "red"
    np.testing.assert_allclose(np.asarray(start.get_xydata())[0], reg.xy[0].numpy())
    assert ax.yaxis_inverted()
    fig.canvas.draw()
    fig3 = robot.plot_arm_pose_3d(reg.q, n_poses=4)
    assert isinstance(fig3, Figure) and fig3.axes[0].name == "3d"
    assert len(fig3.axes[0].get_lines()) >= 1 + 4 + 1
    fig3.canvas.draw()
    with pytest.raises(ValueError):
        robot.plot_regenerated(torch.zeros(5, 3))


def test_custom_plane_is_tracked_from_its_own_rest_pose():
    arm = robot.default_arm()
    plane = robot.DrawingPlane(center=(0.19, -0.09, 0.11), scale=2.5e-4)
    rest = arm.rest_pose(plane.center)
    np.testing.assert_allclose(arm.forward_kinematics(rest).numpy(), [0.19, -0.09, 0.11], atol=1e-9)
    assert bool(arm.within_limits(rest)) and float(rest[4]) == 0.0
    dxdy, xy = _infinity_dxdy(60)
    motor, res = robot.trajectory_to_motor(xy + plane.center_px, plane, arm)
    assert res.all_converged and res.max_joint_step < 0.05
    np.testing.assert_allclose(robot.perform(motor, plane, arm).xy.numpy(), (xy + plane.center_px).numpy(),
                               atol=0.01)
    with pytest.raises(UnreachableTargetError):
        arm.rest_pose((0.6, 0.0, 0.0))


def test_python_floats_keep_float64_precision():
    """Tuples of Python floats (e.g. DEFAULT_CENTER) must not pass through float32 on their way to float64:
    the cached rest pose must equal the one solved from the exact centre."""
    from robot.checks import as_float_tensor
    from robot.ik import solve_rest_pose
    from robot.nao import DEFAULT_CENTER, NaoRightArm

    assert as_float_tensor((0.17, -0.11), dtype=torch.float64).tolist() == [0.17, -0.11]
    arm = NaoRightArm(torch.float64)
    exact = solve_rest_pose(arm, torch.tensor(DEFAULT_CENTER, dtype=torch.float64))
    assert torch.equal(arm.rest_pose(), exact)
