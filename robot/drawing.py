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
from functools import lru_cache

import torch
from torch import Tensor

from .nao import MOTOR_JOINTS, NaoRightArm

__all__ = [
    "DEFAULT_CENTER", "DEFAULT_SCALE", "IMAGE_SIZE", "REGION_HALF_PX", "DrawingPlane", "Performance",
    "default_arm", "motor_signal", "motor_to_joints", "perform", "trajectory_to_motor",
]

#: Image size (width, height) in pixels of the robot's camera frames.
IMAGE_SIZE: tuple[int, int] = (640, 480)
#: The drawing region around the image centre (half-width, half-height) in pixels; the data generators keep
#: every sign inside it.
REGION_HALF_PX: tuple[float, float] = (160.0, 120.0)
#: Torso-frame point (m) the image centre maps to: in front of the right shoulder, chest height.
DEFAULT_CENTER: tuple[float, float, float] = (0.17, -0.11, 0.09)
#: Metres per pixel of the default plane: 0.3 mm/px, so the +-160 x +-120 px region is 9.6 cm x 7.2 cm and a
#: 100-240 px sign is 3-7.2 cm across. With the 4 motor joints active the whole region is tracked with every
#: frame converged, RElbowRoll in about [0.99, 1.24] rad (limits 0.035-1.545) and RShoulderRoll in about
#: [-0.84, -0.29] rad (limits -1.33-0.31); a 1.6x larger region still converges (elbow down to 0.65 rad).
DEFAULT_SCALE: float = 3e-4


@lru_cache(maxsize=4)
def default_arm(dtype: torch.dtype = torch.float64) -> NaoRightArm:
    """A shared :class:`NaoRightArm` (cached per dtype)."""
    return NaoRightArm(dtype=dtype)


def _as_float(x, dtype: torch.dtype | None = None) -> Tensor:
    x = torch.as_tensor(x)
    if not x.is_floating_point():
        x = x.to(torch.float64 if dtype is None else dtype)
    return x if dtype is None else x.to(dtype)


class DrawingPlane:
    """Affine map between image pixels (u right, v down) and a plane in the torso frame.

    ``center``: torso point (m) of the image point ``center_px`` (default: the image centre);
    ``u_axis`` / ``v_axis``: torso directions of image +u / +v (orthonormal; default -Y and -Z, i.e. the robot
    draws what it sees as it sees it); ``scale``: metres per pixel. The defaults keep the whole
    ``REGION_HALF_PX`` region reachable with the elbow off its limits and continuous IK (see
    tests/test_robot.py::test_full_size_sign_at_region_edge_is_tracked).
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
        self.center = torch.as_tensor(center, dtype=torch.float64).clone()
        u = torch.as_tensor(u_axis, dtype=torch.float64)
        v = torch.as_tensor(v_axis, dtype=torch.float64)
        if self.center.shape != (3,) or u.shape != (3,) or v.shape != (3,):
            raise ValueError("center, u_axis and v_axis must be 3-vectors")
        if not (torch.isfinite(self.center).all() and torch.isfinite(u).all() and torch.isfinite(v).all()):
            raise ValueError("plane center/axes contain NaN or Inf")
        if u.norm() < 1e-9 or v.norm() < 1e-9:
            raise ValueError("u_axis and v_axis must be non-zero")
        u, v = u / u.norm(), v / v.norm()
        if abs(float(u @ v)) > 1e-6:
            raise ValueError(f"u_axis and v_axis must be orthogonal (dot = {float(u @ v):.3g})")
        if not (scale > 0 and float(scale) < float("inf")):
            raise ValueError(f"scale must be a positive finite number of metres per pixel, got {scale}")
        self.u_axis, self.v_axis = u, v
        self.normal = torch.linalg.cross(u, v)
        self.scale = float(scale)
        self.image_size = (int(image_size[0]), int(image_size[1]))
        cp = (self.image_size[0] / 2.0, self.image_size[1] / 2.0) if center_px is None else center_px
        self.center_px = torch.tensor([float(cp[0]), float(cp[1])], dtype=torch.float64)

    def _basis(self, dtype: torch.dtype) -> tuple[Tensor, Tensor, Tensor]:
        return (self.center.to(dtype), torch.stack([self.u_axis, self.v_axis]).to(dtype),
                self.center_px.to(dtype))

    def to_torso(self, xy: Tensor) -> Tensor:
        """Image points [..., 2] (px) -> torso-frame points [..., 3] (m) on the plane."""
        xy = _as_float(xy)
        if xy.shape[-1:] != (2,):
            raise ValueError(f"image points must have shape [..., 2], got {tuple(xy.shape)}")
        if not torch.isfinite(xy).all():
            raise ValueError("image points contain NaN or Inf")
        c, axes, c_px = self._basis(xy.dtype)
        return c + ((xy - c_px) * self.scale) @ axes

    def to_image(self, points: Tensor) -> Tensor:
        """Torso points [..., 3] (m) -> image points [..., 2] (px): orthogonal projection onto the plane."""
        points = _as_float(points)
        if points.shape[-1:] != (3,):
            raise ValueError(f"torso points must have shape [..., 3], got {tuple(points.shape)}")
        c, axes, c_px = self._basis(points.dtype)
        return c_px + ((points - c) @ axes.T) / self.scale

    def distance(self, points: Tensor) -> Tensor:
        """Signed distance [...] (m) of torso points from the plane along its normal."""
        points = _as_float(points)
        return (points - self.center.to(points.dtype)) @ self.normal.to(points.dtype)

    def in_region(self, xy: Tensor, half_px: tuple[float, float] = REGION_HALF_PX) -> Tensor:
        """Boolean [...]: image points inside the drawing region around ``center_px``."""
        d = (_as_float(xy) - self.center_px.to(_as_float(xy).dtype)).abs()
        return (d[..., 0] <= half_px[0]) & (d[..., 1] <= half_px[1])

    def __repr__(self) -> str:
        return (f"DrawingPlane(center={self.center.tolist()}, u_axis={self.u_axis.tolist()}, "
                f"v_axis={self.v_axis.tolist()}, scale={self.scale:g} m/px)")


@dataclass
class Performance:
    """Result of ``perform``: the hand path and what the robot's camera sees of it."""

    hand: Tensor  # [..., T, 3] torso-frame hand positions (m)
    xy: Tensor  # [..., T, 2] image-plane projection (px)
    off_plane: Tensor  # [..., T] signed distance from the drawing plane (m)


def motor_to_joints(m: Tensor, wrist_yaw: float = 0.0, arm: NaoRightArm | None = None) -> Tensor:
    """4-D motor signal [..., 4] -> full joint vector [..., 5] with RWristYaw = ``wrist_yaw``."""
    arm = default_arm() if arm is None else arm
    m = _as_float(m)
    if m.shape[-1:] != (len(MOTOR_JOINTS),):
        raise ValueError(f"motor signal must have shape [..., {len(MOTOR_JOINTS)}], got {tuple(m.shape)}")
    q = torch.full((*m.shape[:-1], arm.n_joints), float(wrist_yaw), dtype=m.dtype)
    q[..., list(arm.motor_indices)] = m
    return q


def perform(q: Tensor, plane: DrawingPlane | None = None, arm: NaoRightArm | None = None) -> Performance:
    """Perform(m) (Algorithm 1): play joint trajectory ``q`` [..., T, 5] (or a motor signal [..., T, 4],
    RWristYaw = 0) -> hand path by forward kinematics and its image-plane projection."""
    arm = default_arm() if arm is None else arm
    plane = DrawingPlane() if plane is None else plane
    q = _as_float(q, arm.dtype)
    if q.shape[-1] == len(MOTOR_JOINTS):
        q = motor_to_joints(q, arm=arm)
    hand = arm.forward_kinematics(q)
    return Performance(hand=hand, xy=plane.to_image(hand), off_plane=plane.distance(hand))


def motor_signal(q: Tensor, arm: NaoRightArm | None = None) -> Tensor:
    """The paper's motor modality: joint trajectory [..., 5] -> (RShoulderPitch, RShoulderRoll, RElbowYaw,
    RElbowRoll) [..., 4] (Sec. V-A)."""
    arm = default_arm() if arm is None else arm
    q = _as_float(q)
    if q.shape[-1:] != (arm.n_joints,):
        raise ValueError(f"joint angles must have shape [..., {arm.n_joints}], got {tuple(q.shape)}")
    return q[..., list(arm.motor_indices)]


def trajectory_to_motor(xy: Tensor, plane: DrawingPlane | None = None, arm: NaoRightArm | None = None,
                        **ik_kwargs):
    """Image trajectory [T, 2] or [B, T, 2] (px) -> (motor signal [..., T, 4], IKResult) through the drawing
    plane and inverse kinematics ("find m* such that Perform(m*) = x", Algorithm 1 line 22).

    All B trajectories are solved together, frame by frame, each started from (and its redundancy pulled to) the
    rest pose for the plane's centre. ``ik_kwargs`` go to :func:`robot.ik.solve_path`.
    Raises ``ValueError`` (``UnreachableTargetError``) naming frames that are NaN or cannot be reached.
    """
    from .ik import solve_path

    arm = default_arm() if arm is None else arm
    plane = DrawingPlane() if plane is None else plane
    xy = _as_float(xy, arm.dtype)
    if xy.dim() not in (2, 3) or xy.shape[-1] != 2:
        raise ValueError(f"image trajectory must have shape [T, 2] or [B, T, 2], got {tuple(xy.shape)}")
    bad = ~torch.isfinite(xy).all(dim=-1)
    if bad.any():
        from .ik import UnreachableTargetError, _name_frames

        frames = [tuple(map(int, ix)) for ix in (bad if xy.dim() == 3 else bad[None]).nonzero()]
        raise UnreachableTargetError(
            f"image trajectory contains NaN/Inf at {_name_frames(frames, xy.dim() == 3)}", frames)
    from .ik import default_rest_pose

    ik_kwargs.setdefault("rest", default_rest_pose(arm, plane.center))
    res = solve_path(arm, plane.to_torso(xy), **ik_kwargs)
    return motor_signal(res.q, arm), res
