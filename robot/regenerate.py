"""Regeneration: a perceptual prototype's generalised trajectory -> a joint trajectory the Nao can play.

Sec. IV (recall) and Sec. V-A (Fig. 6(f)): the winning perceptual prototype generates a generalised motion
pattern that the robot's inverse models turn into motor commands. Visual prototypes give per-frame image
displacements (dx, dy), integrated here into an image path and sent through the drawing plane and IK; motor
prototypes give the 4 motor joint angles directly. Either way the trajectory is timed to the requested duration
and, where a joint would exceed its velocity limit, slowed down uniformly; the time scale is reported.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from .drawing import DrawingPlane, Performance, _as_float, default_arm, motor_to_joints, perform
from .ik import IKResult, default_rest_pose, solve_path
from .nao import MOTOR_JOINTS, NaoRightArm

__all__ = ["Regeneration", "integrate_displacements", "time_joint_trajectory", "regenerate_visual",
           "regenerate_motor"]


@dataclass
class Regeneration:
    """A timed joint trajectory (RWristYaw included) and how it was obtained."""

    q: Tensor  # [T', 5] joint angles (rad)
    times: Tensor  # [T'] seconds from 0 to duration_s
    duration_s: float  # actual duration (>= requested_duration_s)
    requested_duration_s: float
    time_scale: float  # duration_s / requested_duration_s; 1.0 when the velocity limits allow the request
    peak_velocity_ratio: float  # max_t,j |dq_j/dt| / max_velocity_j at the actual duration (<= limit fraction)
    performance: Performance  # hand path (FK) and its image projection, frame by frame
    ik: IKResult | None = None  # the IK diagnostics (visual regeneration only)
    xy: Tensor | None = None  # [T, 2] the integrated image path that was tracked (visual regeneration only)
    n_clamped: int = 0  # joint values pulled back onto a limit (motor regeneration only)

    @property
    def velocity(self) -> Tensor:
        """Finite-difference joint velocities [T'-1, 5] (rad/s)."""
        return torch.diff(self.q, dim=0) / torch.diff(self.times)[:, None]


def integrate_displacements(dxdy: Tensor, start_xy: Tensor | tuple[float, float] | None = None,
                            plane: DrawingPlane | None = None) -> Tensor:
    """Per-frame displacements [T, 2] (px; the visual modality's dx, dy) -> image path [T + 1, 2] (px).

    ``start_xy``: the path's first point; default: the path's bounding box is centred on the plane's
    ``center_px`` (the middle of the drawing region).
    """
    d = _as_float(dxdy)
    if d.dim() != 2 or d.shape[-1] != 2:
        raise ValueError(f"displacements must have shape [T, 2], got {tuple(d.shape)}")
    if d.shape[0] < 1:
        raise ValueError("displacements are empty")
    if not torch.isfinite(d).all():
        raise ValueError("displacements contain NaN or Inf")
    path = torch.cat([torch.zeros(1, 2, dtype=d.dtype), torch.cumsum(d, dim=0)])
    if start_xy is None:
        plane = DrawingPlane() if plane is None else plane
        mid = 0.5 * (path.amin(0) + path.amax(0))
        return path - mid + plane.center_px.to(d.dtype)
    start = torch.as_tensor(start_xy, dtype=d.dtype)
    if start.shape != (2,) or not torch.isfinite(start).all():
        raise ValueError(f"start_xy must be a finite 2-vector, got {start_xy!r}")
    return path + start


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
    """Time ``q`` [T, 5] uniformly over ``duration_s``; slow down uniformly if a velocity limit is exceeded.

    Returns ``(q', times, duration, time_scale, peak_velocity_ratio)``. ``rate_hz`` resamples linearly at a
    control rate (the velocity bound is kept: linear interpolation does not raise finite-difference speeds).
    """
    arm = default_arm() if arm is None else arm
    if not (duration_s > 0 and duration_s < float("inf")):
        raise ValueError(f"duration_s must be positive and finite, got {duration_s}")
    if not (0 < max_velocity_fraction <= 1):
        raise ValueError(f"max_velocity_fraction must be in (0, 1], got {max_velocity_fraction}")
    if q.dim() != 2 or q.shape[0] < 2:
        raise ValueError(f"a joint trajectory needs at least two frames, got shape {tuple(q.shape)}")
    n_frames = q.shape[0]
    dt = duration_s / (n_frames - 1)
    vmax = arm.max_velocity.to(q.dtype) * max_velocity_fraction
    ratio = float((torch.diff(q, dim=0).abs() / (dt * vmax)).max())
    time_scale = max(1.0, ratio)
    duration = duration_s * time_scale
    times = torch.linspace(0.0, duration, n_frames, dtype=q.dtype)
    if rate_hz is not None:
        if not rate_hz > 0:
            raise ValueError(f"rate_hz must be positive, got {rate_hz}")
        q, times = _resample(q, times, rate_hz)
    peak = float((torch.diff(q, dim=0).abs() / (torch.diff(times)[:, None] * arm.max_velocity.to(q.dtype))).max())
    return q, times, duration, time_scale, peak


def regenerate_visual(dxdy: Tensor, duration_s: float, start_xy=None, plane: DrawingPlane | None = None,
                      arm: NaoRightArm | None = None, *, max_velocity_fraction: float = 1.0,
                      rate_hz: float | None = None, **ik_kwargs) -> Regeneration:
    """Visual prototype's generalised trajectory (dx, dy) [T, 2] (px) -> timed joint trajectory.

    Integrates the displacements (:func:`integrate_displacements`), maps the path onto the drawing plane, solves
    IK frame to frame (raises ``UnreachableTargetError`` naming frames it cannot reach), then times it.
    """
    arm = default_arm() if arm is None else arm
    plane = DrawingPlane() if plane is None else plane
    xy = integrate_displacements(_as_float(dxdy, arm.dtype), start_xy, plane)
    ik_kwargs.setdefault("rest", default_rest_pose(arm, plane.center))
    res = solve_path(arm, plane.to_torso(xy), **ik_kwargs)
    q, times, duration, scale, peak = time_joint_trajectory(
        res.q, duration_s, arm, max_velocity_fraction=max_velocity_fraction, rate_hz=rate_hz)
    return Regeneration(q=q, times=times, duration_s=duration, requested_duration_s=float(duration_s),
                        time_scale=scale, peak_velocity_ratio=peak, performance=perform(q, plane, arm),
                        ik=res, xy=xy)


def regenerate_motor(joint4: Tensor, duration_s: float, arm: NaoRightArm | None = None,
                     plane: DrawingPlane | None = None, *, wrist_yaw: float = 0.0, limit_tolerance: float = 0.05,
                     max_velocity_fraction: float = 1.0, rate_hz: float | None = None) -> Regeneration:
    """Motor prototype's generalised trajectory [T, 4] (RShoulderPitch, RShoulderRoll, RElbowYaw, RElbowRoll;
    rad) -> timed joint trajectory [T', 5] (RWristYaw = ``wrist_yaw``).

    Values up to ``limit_tolerance`` rad outside a joint limit are clamped onto it (counted in ``n_clamped``);
    farther out raises ``ValueError`` naming the frames and joints.
    """
    arm = default_arm() if arm is None else arm
    m = _as_float(joint4, arm.dtype)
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
    return Regeneration(q=q, times=times, duration_s=duration, requested_duration_s=float(duration_s),
                        time_scale=scale, peak_velocity_ratio=peak, performance=perform(q, plane, arm),
                        n_clamped=int(outside.sum()))
