"""Regeneration: a perceptual prototype's generalised trajectory -> a joint trajectory the Nao can play.

Sec. IV (recall) and Sec. V-A (Fig. 6(f)): the winning perceptual prototype generates a generalised motion
pattern that the robot's inverse models turn into motor commands. Visual prototypes give per-frame image
displacements (dx, dy), integrated here into an image path and sent through the drawing plane and IK; motor
prototypes give the 4 motor joint angles directly. Either way the trajectory is timed to the requested duration
and, where a joint would exceed its velocity limit, slowed down uniformly; the time scale is reported in the
resulting :class:`JointTrajectory`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import Tensor

from .checks import as_finite_tensor, as_float_tensor, check_real
from .drawing import DrawingPlane, Performance, motor_to_joints, perform, plane_or_default
from .ik import IKResult, solve_path
from .nao import MOTOR_JOINTS, NaoRightArm, arm_or_default

__all__ = ["JointTrajectory", "MAX_RESAMPLED_FRAMES", "integrate_displacements", "time_joint_trajectory",
           "regenerate_visual", "regenerate_motor"]

#: :func:`time_joint_trajectory` resamples to at most this many frames (2.8 hours at the Nao's 100 Hz).
MAX_RESAMPLED_FRAMES = 1_000_000


@dataclass
class JointTrajectory:
    """A timed joint trajectory (RWristYaw included) for the Nao's right arm and how it was obtained.

    Attributes:
        q: [T', 5] joint angles (rad).
        times: [T'] seconds from 0 to ``duration_s``.
        duration_s: the actual duration (>= ``requested_duration_s``).
        requested_duration_s: the duration asked for.
        time_scale: ``duration_s / requested_duration_s``; 1.0 when the velocity limits allow the request.
        peak_velocity_ratio: max over t, j of |dq_j/dt| / max_velocity_j at the actual duration (<= the limit
            fraction).
        performance: the hand path (FK) and its image projection, frame by frame.
        ik: the IK diagnostics (visual regeneration only).
        xy: [T, 2] the integrated image path that was tracked (visual regeneration only).
        n_clamped: joint values pulled back onto a limit (motor regeneration only).
    """

    q: Tensor
    times: Tensor
    duration_s: float
    requested_duration_s: float
    time_scale: float
    peak_velocity_ratio: float
    performance: Performance
    ik: IKResult | None = None
    xy: Tensor | None = None
    n_clamped: int = 0

    @property
    def velocity(self) -> Tensor:
        """Finite-difference joint velocities [T'-1, 5] (rad/s)."""
        return torch.diff(self.q, dim=0) / torch.diff(self.times)[:, None]


def integrate_displacements(dxdy: Tensor, start_xy: Tensor | tuple[float, float] | None = None,
                            plane: DrawingPlane | None = None) -> Tensor:
    """Per-frame displacements (the visual modality's dx, dy) -> an image path.

    Args:
        dxdy: displacements [T, 2] (px), T >= 1.
        start_xy: the path's first point (px); default: the path's bounding box is centred on the plane's
            ``center_px`` (the middle of the drawing region).
        plane: the drawing plane (default :class:`robot.DrawingPlane()`).

    Returns:
        The image path [T + 1, 2] (px).

    Raises:
        ValueError: wrong shape, empty, NaN/Inf, a bad ``start_xy``, or a path beyond the dtype's range.
    """
    d = as_float_tensor(dxdy, "displacements")
    if d.dim() != 2 or d.shape[-1] != 2:
        raise ValueError(f"displacements must have shape [T, 2], got {tuple(d.shape)}")
    if d.shape[0] < 1:
        raise ValueError("displacements are empty")
    if not torch.isfinite(d).all():
        raise ValueError("displacements contain NaN or Inf")
    plane = plane_or_default(plane)
    path = torch.cat([torch.zeros(1, 2, dtype=d.dtype), torch.cumsum(d, dim=0)])
    if start_xy is None:
        mid = 0.5 * (path.amin(0) + path.amax(0))
        path = path - mid + plane.center_px.to(d.dtype)
    else:
        start = as_float_tensor(start_xy, "start_xy", d.dtype)
        if start.shape != (2,) or not torch.isfinite(start).all():
            raise ValueError(f"start_xy must be a finite 2-vector, got {start_xy!r}")
        path = path + start
    if not torch.isfinite(path).all():
        raise ValueError(f"displacements are too large: the integrated path overflows {d.dtype}")
    return path


def _resample(q: Tensor, times: Tensor, rate_hz: float) -> tuple[Tensor, Tensor]:
    n = int(round(float(times[-1]) * rate_hz)) + 1
    t_new = torch.linspace(0.0, float(times[-1]), max(n, 2), dtype=q.dtype)
    idx = torch.searchsorted(times, t_new, right=True).clamp(1, len(times) - 1)
    t0, t1 = times[idx - 1], times[idx]
    w = ((t_new - t0) / (t1 - t0))[:, None]
    return q[idx - 1] * (1 - w) + q[idx] * w, t_new


def time_joint_trajectory(q: Tensor, duration_s: float, arm: NaoRightArm | None = None, *,
                          max_velocity_fraction: float = 1.0, rate_hz: float | None = None
                          ) -> tuple[Tensor, Tensor, float, float, float]:
    """Time a joint path uniformly over ``duration_s``; slow it down uniformly where a velocity limit would be
    exceeded.

    Args:
        q: joint path [T, 5], T >= 2, finite.
        duration_s: requested duration (s), > 0.
        arm: the arm whose ``max_velocity`` applies (default :func:`robot.default_arm`).
        max_velocity_fraction: the fraction in (0, 1] of each joint's velocity limit allowed.
        rate_hz: resample linearly at this control rate (> 0; at most :data:`MAX_RESAMPLED_FRAMES` frames); the
            velocity bound is kept, since linear interpolation does not raise finite-difference speeds.

    Returns:
        ``(q', times, duration, time_scale, peak_velocity_ratio)``.

    Raises:
        ValueError: ``q`` not [T >= 2, 5] or NaN/Inf, an option out of range, a duration too short for the
            velocity limits, or a resampling of more than :data:`MAX_RESAMPLED_FRAMES` frames.
    """
    arm = arm_or_default(arm)
    duration_s = check_real("duration_s", duration_s, low=0.0, low_open=True)
    check_real("max_velocity_fraction", max_velocity_fraction, low=0.0, high=1.0, low_open=True)
    if rate_hz is not None:
        rate_hz = check_real("rate_hz", rate_hz, low=0.0, low_open=True)
    q = as_finite_tensor(q, "joint trajectory", last_dim=arm.n_joints)
    if q.dim() != 2 or q.shape[0] < 2:
        raise ValueError(f"a joint trajectory needs at least two frames, got shape {tuple(q.shape)}")
    n_frames = q.shape[0]
    dt = duration_s / (n_frames - 1)
    vmax = arm.max_velocity.to(q.dtype) * max_velocity_fraction
    ratio = float((torch.diff(q, dim=0).abs() / (dt * vmax)).max())
    time_scale = max(1.0, ratio)
    duration = duration_s * time_scale
    if not math.isfinite(duration):
        raise ValueError(f"duration_s={duration_s!r} with max_velocity_fraction={max_velocity_fraction!r} is too "
                         "short to time this trajectory within the velocity limits")
    times = torch.linspace(0.0, duration, n_frames, dtype=q.dtype)
    if rate_hz is not None:
        if duration * rate_hz > MAX_RESAMPLED_FRAMES:
            raise ValueError(f"rate_hz={rate_hz:g} over {duration:.4g} s would give {duration * rate_hz:.3g} frames; "
                             f"at most {MAX_RESAMPLED_FRAMES} are produced")
        q, times = _resample(q, times, rate_hz)
    peak = float((torch.diff(q, dim=0).abs() / (torch.diff(times)[:, None] * arm.max_velocity.to(q.dtype))).max())
    return q, times, duration, time_scale, peak


def regenerate_visual(dxdy: Tensor, duration_s: float, start_xy=None, plane: DrawingPlane | None = None,
                      arm: NaoRightArm | None = None, *, max_velocity_fraction: float = 1.0,
                      rate_hz: float | None = None, **ik_kwargs) -> JointTrajectory:
    """A visual prototype's generalised trajectory -> a timed joint trajectory (Algorithm 1 line 4's gesture).

    Integrates the displacements (:func:`integrate_displacements`), maps the path onto the drawing plane,
    solves IK frame to frame, then times it (:func:`time_joint_trajectory`).

    Args:
        dxdy: displacements [T, 2] (px).
        duration_s: requested duration (s).
        start_xy: the path's first point (default: centred in the drawing region).
        plane: the drawing plane (default :class:`robot.DrawingPlane()`).
        arm: the arm (default :func:`robot.default_arm`).
        max_velocity_fraction, rate_hz: as in :func:`time_joint_trajectory`.
        **ik_kwargs: options of :func:`robot.ik.solve_path`.

    Returns:
        The :class:`JointTrajectory` with ``ik`` and ``xy`` filled in.

    Raises:
        UnreachableTargetError: frames the arm cannot reach (unless ``raise_on_failure=False``).
    """
    arm = arm_or_default(arm)
    plane = plane_or_default(plane)
    xy = integrate_displacements(as_float_tensor(dxdy, "displacements", arm.dtype), start_xy, plane)
    ik_kwargs.setdefault("rest", arm.rest_pose(plane.center))
    res = solve_path(arm, plane.to_torso(xy), **ik_kwargs)
    q, times, duration, scale, peak = time_joint_trajectory(
        res.q, duration_s, arm, max_velocity_fraction=max_velocity_fraction, rate_hz=rate_hz)
    return JointTrajectory(q=q, times=times, duration_s=duration, requested_duration_s=float(duration_s),
                           time_scale=scale, peak_velocity_ratio=peak, performance=perform(q, plane, arm),
                           ik=res, xy=xy)


def regenerate_motor(joint4: Tensor, duration_s: float, arm: NaoRightArm | None = None,
                     plane: DrawingPlane | None = None, *, wrist_yaw: float = 0.0, limit_tolerance: float = 0.05,
                     max_velocity_fraction: float = 1.0, rate_hz: float | None = None) -> JointTrajectory:
    """A motor prototype's generalised trajectory -> a timed joint trajectory.

    Args:
        joint4: motor trajectory [T, 4] (RShoulderPitch, RShoulderRoll, RElbowYaw, RElbowRoll; rad).
        duration_s: requested duration (s).
        arm: the arm (default :func:`robot.default_arm`).
        plane: the drawing plane its performance is projected on.
        wrist_yaw: RWristYaw (rad) filled in.
        limit_tolerance: values up to this many rad outside a joint limit are clamped onto it (counted in
            ``n_clamped``); farther out raises.
        max_velocity_fraction, rate_hz: as in :func:`time_joint_trajectory`.

    Returns:
        The :class:`JointTrajectory` [T', 5].

    Raises:
        ValueError: wrong shape, NaN/Inf, or joints beyond their limits by more than ``limit_tolerance``
            (naming the frames and joints).
    """
    arm = arm_or_default(arm)
    plane = plane_or_default(plane)
    limit_tolerance = check_real("limit_tolerance", limit_tolerance, low=0.0)
    m = as_float_tensor(joint4, "motor trajectory", arm.dtype)
    if m.dim() != 2 or m.shape[-1] != len(MOTOR_JOINTS):
        raise ValueError(f"motor trajectory must have shape [T, {len(MOTOR_JOINTS)}], got {tuple(m.shape)}")
    if not torch.isfinite(m).all():
        raise ValueError("motor trajectory contains NaN or Inf")
    q = motor_to_joints(m, wrist_yaw=wrist_yaw, arm=arm)
    lo, hi = arm.lower.to(q.dtype), arm.upper.to(q.dtype)
    far = (q < lo - limit_tolerance) | (q > hi + limit_tolerance)
    if far.any():
        bad = [(int(t), arm.joint_names[int(j)]) for t, j in far.nonzero()[:12]]
        raise ValueError(f"motor trajectory leaves the joint limits by more than {limit_tolerance} rad at "
                         f"(frame, joint) {bad}{' ...' if int(far.sum()) > 12 else ''}")
    outside = (q < lo) | (q > hi)
    q = torch.maximum(torch.minimum(q, hi), lo)
    q, times, duration, scale, peak = time_joint_trajectory(
        q, duration_s, arm, max_velocity_fraction=max_velocity_fraction, rate_hz=rate_hz)
    return JointTrajectory(q=q, times=times, duration_s=duration, requested_duration_s=float(duration_s),
                           time_scale=scale, peak_velocity_ratio=peak, performance=perform(q, plane, arm),
                           n_clamped=int(outside.sum()))
