"""The drawing plane in front of the robot, Perform(m), and the motor modality's signal.

The robot sees hand trajectories in image coordinates (u right, v down, 640 x 480 pixels, Sec. V-A) and draws
them in a vertical plane in front of its chest, as seen from its own camera (image right = the robot's right,
-Y; image down = -Z). :class:`DrawingPlane` is that affine map. ``perform`` plays a joint trajectory: forward
kinematics gives the hand path, the plane projects it back to the image, so learners can check
"Perform(m*) = x" (Algorithm 1, lines 4 and 22). ``trajectory_to_motor`` is the inverse: image trajectory ->
hand path -> inverse kinematics -> the 4-D motor signal (RShoulderPitch, RShoulderRoll, RElbowYaw, RElbowRoll).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from .checks import as_finite_tensor, as_float_tensor, check_count, check_real, instance_or_default
from .ik import IKResult, UnreachableTargetError, solve_path
from .nao import DEFAULT_CENTER, DEFAULT_SCALE, IMAGE_SIZE, MOTOR_JOINTS, REGION_HALF_PX, NaoRightArm, arm_or_default

__all__ = ["DrawingPlane", "Performance", "plane_or_default", "motor_signal", "motor_to_joints", "perform",
           "trajectory_to_motor"]


class DrawingPlane:
    """Affine map between image pixels (u right, v down) and a plane in the torso frame.

    The defaults keep the whole ``REGION_HALF_PX`` region reachable with the elbow off its limits and
    continuous IK (see tests/test_robot.py::test_full_size_sign_at_region_edge_is_tracked).

    Args:
        center: torso point (m) of the image point ``center_px``.
        u_axis, v_axis: torso directions of image +u / +v (orthogonal, normalised here; default -Y and -Z, i.e.
            the robot draws what it sees as it sees it).
        scale: metres per pixel, > 0.
        image_size: (width, height) in pixels.
        center_px: the image point mapped to ``center`` (default: the image centre).

    Raises:
        ValueError: non-3-vectors, NaN/Inf, zero or non-orthogonal axes, a non-positive scale, or an image size
            that is not two integers >= 1.
    """

    def __init__(
        self,
        center: tuple[float, float, float] | Tensor = DEFAULT_CENTER,
        u_axis: tuple[float, float, float] | Tensor = (0.0, -1.0, 0.0),
        v_axis: tuple[float, float, float] | Tensor = (0.0, 0.0, -1.0),
        scale: float = DEFAULT_SCALE,
        image_size: tuple[int, int] = IMAGE_SIZE,
        center_px: tuple[float, float] | None = None,
    ) -> None:
        self.center = as_float_tensor(center, "center", torch.float64).clone()
        u = as_float_tensor(u_axis, "u_axis", torch.float64)
        v = as_float_tensor(v_axis, "v_axis", torch.float64)
        if self.center.shape != (3,) or u.shape != (3,) or v.shape != (3,):
            raise ValueError("center, u_axis and v_axis must be 3-vectors")
        if not (torch.isfinite(self.center).all() and torch.isfinite(u).all() and torch.isfinite(v).all()):
            raise ValueError("plane center/axes contain NaN or Inf")
        if u.norm() < 1e-9 or v.norm() < 1e-9:
            raise ValueError("u_axis and v_axis must be non-zero")
        u, v = u / u.norm(), v / v.norm()
        if abs(float(u @ v)) > 1e-6:
            raise ValueError(f"u_axis and v_axis must be orthogonal (dot = {float(u @ v):.3g})")
        self.scale = check_real("scale (metres per pixel)", scale, low=0.0, low_open=True)
        self.u_axis, self.v_axis = u, v
        self.normal = torch.linalg.cross(u, v)
        if not isinstance(image_size, (tuple, list)) or len(image_size) != 2:
            raise ValueError(f"image_size must be (width, height) in pixels, got {image_size!r:.40}")
        self.image_size = (check_count("image_size width", image_size[0]), check_count("image_size height",
                                                                                        image_size[1]))
        cp = (self.image_size[0] / 2.0, self.image_size[1] / 2.0) if center_px is None else center_px
        self.center_px = as_float_tensor(cp, "center_px", torch.float64).clone()
        if self.center_px.shape != (2,) or not torch.isfinite(self.center_px).all():
            raise ValueError(f"center_px must be a finite 2-vector, got {cp!r}")

    def _basis(self, dtype: torch.dtype) -> tuple[Tensor, Tensor, Tensor]:
        return (self.center.to(dtype), torch.stack([self.u_axis, self.v_axis]).to(dtype),
                self.center_px.to(dtype))

    def to_torso(self, xy: Tensor) -> Tensor:
        """Image points [..., 2] (px) -> torso-frame points [..., 3] (m) on the plane.

        Raises:
            TypeError: non-numeric input.
            ValueError: wrong last dimension, or NaN/Inf.
        """
        xy = as_finite_tensor(xy, "image points", last_dim=2)
        c, axes, c_px = self._basis(xy.dtype)
        return c + ((xy - c_px) * self.scale) @ axes

    def to_image(self, points: Tensor) -> Tensor:
        """Torso points [..., 3] (m) -> image points [..., 2] (px): orthogonal projection onto the plane.

        Raises:
            TypeError: non-numeric input.
            ValueError: wrong last dimension, or NaN/Inf.
        """
        points = as_finite_tensor(points, "torso points", last_dim=3)
        c, axes, c_px = self._basis(points.dtype)
        return c_px + ((points - c) @ axes.T) / self.scale

    def distance(self, points: Tensor) -> Tensor:
        """Signed distance [...] (m) of torso points [..., 3] from the plane along its normal (``points``
        checked as in :meth:`to_image`)."""
        points = as_finite_tensor(points, "torso points", last_dim=3)
        return (points - self.center.to(points.dtype)) @ self.normal.to(points.dtype)

    def in_region(self, xy: Tensor, half_px: tuple[float, float] = REGION_HALF_PX) -> Tensor:
        """Boolean [...]: image points [..., 2] inside the drawing region (``half_px`` around ``center_px``).

        Raises:
            ValueError: ``xy`` as in :meth:`to_torso`, or ``half_px`` not two finite numbers >= 0.
        """
        xy = as_finite_tensor(xy, "image points", last_dim=2)
        if not isinstance(half_px, (tuple, list)) or len(half_px) != 2:
            raise ValueError(f"half_px must be (half-width, half-height) in pixels, got {half_px!r:.40}")
        hw, hh = (check_real(f"half_px[{i}]", v, low=0.0) for i, v in enumerate(half_px))
        d = (xy - self.center_px.to(xy.dtype)).abs()
        return (d[..., 0] <= hw) & (d[..., 1] <= hh)

    def __repr__(self) -> str:
        return (f"DrawingPlane(center={self.center.tolist()}, u_axis={self.u_axis.tolist()}, "
                f"v_axis={self.v_axis.tolist()}, scale={self.scale:g} m/px)")


def plane_or_default(plane: DrawingPlane | None) -> DrawingPlane:
    """``plane``, or a default :class:`DrawingPlane` when it is None; anything else raises ``TypeError`` naming it."""
    return instance_or_default("plane", plane, DrawingPlane, DrawingPlane)


@dataclass
class Performance:
    """Result of :func:`perform`: the hand path and what the robot's camera sees of it.

    Attributes:
        hand: [..., T, 3] torso-frame hand positions (m).
        xy: [..., T, 2] image-plane projection (px).
        off_plane: [..., T] signed distance from the drawing plane (m).
    """

    hand: Tensor
    xy: Tensor
    off_plane: Tensor


def motor_to_joints(m: Tensor, wrist_yaw: float = 0.0, arm: NaoRightArm | None = None) -> Tensor:
    """4-D motor signal -> full joint vector.

    Args:
        m: motor signal [..., 4] (RShoulderPitch, RShoulderRoll, RElbowYaw, RElbowRoll; rad).
        wrist_yaw: the RWristYaw value (rad) filled in.
        arm: the arm (default :func:`robot.default_arm`).

    Returns:
        Joint angles [..., 5].

    Raises:
        ValueError: ``m`` not [..., 4], NaN/Inf, or a bad ``wrist_yaw``.
    """
    arm = arm_or_default(arm)
    m = as_finite_tensor(m, "motor signal", last_dim=len(MOTOR_JOINTS))
    q = torch.full((*m.shape[:-1], arm.n_joints), check_real("wrist_yaw", wrist_yaw), dtype=m.dtype)
    q[..., list(arm.motor_indices)] = m
    return q


def perform(q: Tensor, plane: DrawingPlane | None = None, arm: NaoRightArm | None = None) -> Performance:
    """Perform(m) (Algorithm 1): play a joint trajectory.

    Args:
        q: joint trajectory [..., T, 5], or a motor signal [..., T, 4] (RWristYaw = 0).
        plane: the drawing plane (default :class:`DrawingPlane()`).
        arm: the arm (default :func:`robot.default_arm`).

    Returns:
        The hand path by forward kinematics and its image-plane projection (:class:`Performance`).
    """
    arm = arm_or_default(arm)
    plane = plane_or_default(plane)
    q = as_float_tensor(q, "joint trajectory", arm.dtype)
    if q.shape[-1:] == (len(MOTOR_JOINTS),):
        q = motor_to_joints(q, arm=arm)
    hand = arm.forward_kinematics(q)
    return Performance(hand=hand, xy=plane.to_image(hand), off_plane=plane.distance(hand))


def motor_signal(q: Tensor, arm: NaoRightArm | None = None) -> Tensor:
    """The paper's motor modality (Sec. V-A): joint trajectory [..., 5] -> (RShoulderPitch, RShoulderRoll,
    RElbowYaw, RElbowRoll) [..., 4]; ``q`` not [..., 5] or NaN/Inf raises ``ValueError``."""
    arm = arm_or_default(arm)
    q = as_finite_tensor(q, "joint angles", last_dim=arm.n_joints)
    return q[..., list(arm.motor_indices)]


def trajectory_to_motor(xy: Tensor, plane: DrawingPlane | None = None, arm: NaoRightArm | None = None,
                        **ik_kwargs) -> tuple[Tensor, IKResult]:
    """Image trajectory -> motor signal through the drawing plane and inverse kinematics ("find m* such that
    Perform(m*) = x", Algorithm 1 line 22).

    All B trajectories are solved together, frame by frame, each started from (and its redundancy pulled to)
    the rest pose for the plane's centre.

    Args:
        xy: image trajectory [T, 2] or [B, T, 2] (px).
        plane: the drawing plane (default :class:`DrawingPlane()`).
        arm: the arm (default :func:`robot.default_arm`).
        **ik_kwargs: options of :func:`robot.ik.solve_path` (``tol``, ``raise_on_failure`` ...).

    Returns:
        ``(motor [..., T, 4], IKResult)``.

    Raises:
        UnreachableTargetError: (a ``ValueError``) naming frames that are NaN or cannot be reached.
    """
    arm = arm_or_default(arm)
    plane = plane_or_default(plane)
    xy = as_float_tensor(xy, "image trajectory", arm.dtype)
    if xy.dim() not in (2, 3) or xy.shape[-1] != 2:
        raise ValueError(f"image trajectory must have shape [T, 2] or [B, T, 2], got {tuple(xy.shape)}")
    bad = ~torch.isfinite(xy).all(dim=-1)
    if bad.any():
        raise UnreachableTargetError.at("image trajectory contains NaN/Inf", bad if xy.dim() == 3 else bad[None],
                                        xy.dim() == 3)
    ik_kwargs.setdefault("rest", arm.rest_pose(plane.center))
    res = solve_path(arm, plane.to_torso(xy), **ik_kwargs)
    return motor_signal(res.q, arm), res
