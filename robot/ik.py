"""Position-only inverse kinematics of hand paths, batched over paths and warm-started frame to frame.

This stands in for the Nao's built-in inverse-kinematics module that turns a seen hand trajectory into joint
angles (Sec. V-A; Algorithm 1 line 22, "find m* such that Perform(m*) = x").

Method (per frame t, all B paths at once): damped least squares / Gauss-Newton on the 3-D hand position,
started from the solution of frame t-1. The redundancy (4 active joints for a 3-D target: the elbow swivel) is
resolved by a weak pull towards a rest pose: the first step of every frame is
``dq = J+ e + (I - J+ J) k (q_rest - q)``, i.e. the minimum-norm correction plus a fraction ``k`` (``rest_gain``)
of the way to the rest pose inside the null space, the next steps are plain damped Gauss-Newton; so the joint
trajectory stays continuous (small steps) and does not drift along closed signs. Joint limits are an active set:
a joint a step would push past its limit is put on the limit and the step is re-solved with the other joints.
RWristYaw is held fixed by default (``active_joints`` = the four motor joints), so the paper's 4-D motor signal
determines the hand path completely.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Protocol

import torch
from torch import Tensor

from .checks import as_float_tensor, check_count, check_real

__all__ = ["ArmModel", "IKResult", "UnreachableTargetError", "solve_path", "solve_rest_pose"]


class ArmModel(Protocol):
    """What the solver needs of an arm (implemented by :class:`robot.NaoRightArm`)."""

    dtype: torch.dtype
    joint_names: tuple[str, ...]
    motor_indices: tuple[int, ...]
    lower: Tensor
    upper: Tensor

    @property
    def n_joints(self) -> int: ...

    @property
    def shoulder(self) -> Tensor: ...

    def fk_and_jacobian(self, q: Tensor) -> tuple[Tensor, Tensor]: ...

    def clamp(self, q: Tensor) -> Tensor: ...

    def reach(self, wrist_yaw: float = 0.0) -> tuple[float, float]: ...

    def rest_pose(self, center=None) -> Tensor: ...


def _name_frames(frames: list[tuple[int, int]], batched: bool, limit: int = 12) -> str:
    shown = [f"(path {b}, frame {t})" if batched else f"frame {t}" for b, t in frames[:limit]]
    more = f" and {len(frames) - limit} more" if len(frames) > limit else ""
    return ", ".join(shown) + more


class UnreachableTargetError(ValueError):
    """IK targets that are NaN/Inf, out of the arm's reach, or on which the solver did not converge.

    Attributes:
        frames: the offending (path index, frame index) pairs.
        result: the partial :class:`IKResult` when the solver ran, else ``None``.
    """

    def __init__(self, message: str, frames: list[tuple[int, int]], result: "IKResult | None" = None) -> None:
        super().__init__(message)
        self.frames = frames
        self.result = result

    @classmethod
    def at(cls, message: str, mask: Tensor, batched: bool, result: "IKResult | None" = None,
           detail: str = "") -> "UnreachableTargetError":
        """The error for the frames where ``mask`` [B, T] is True: "``message`` at frame 3, frame 7``detail``".

        Args:
            message: what is wrong, e.g. "IK targets contain NaN/Inf".
            mask: boolean [B, T] (B = 1 for a single path).
            batched: name frames as "(path b, frame t)" (True) or "frame t" (False).
            result: the partial result to attach.
            detail: text appended after the frame list.
        """
        frames = [tuple(map(int, ix)) for ix in mask.nonzero()]
        return cls(f"{message} at {_name_frames(frames, batched)}{detail}", frames, result)


@dataclass
class IKResult:
    """Joint trajectory and per-frame diagnostics; leading dims match the targets ([T] or [B, T]).

    Attributes:
        q: [..., T, 5] joint angles (rad), inside the joint limits.
        error: [..., T] hand position error |FK(q) - target| (m).
        converged: [..., T] bool, ``error < tol``.
        iterations: [..., T] Gauss-Newton iterations used at that frame.
        joint_step: [..., T] max |q_t - q_{t-1}| over joints (rad), 0 at t = 0.
        at_limit: [..., T, 5] bool, an active joint on (within 1e-6 rad of) a limit.
        targets: [..., T, 3] the hand targets (m, torso frame).
        out_of_reach: [..., T] bool, the target's shoulder distance is outside the arm's reach (such a frame
            never converges; its ``q`` is the solver's closest approach).
        tol: the position tolerance (m).
        info: solver settings (active joints, rest pose, rest gain).
    """

    q: Tensor
    error: Tensor
    converged: Tensor
    iterations: Tensor
    joint_step: Tensor
    at_limit: Tensor
    targets: Tensor
    out_of_reach: Tensor
    tol: float = 1e-6
    info: dict = field(default_factory=dict)

    @property
    def all_converged(self) -> bool:
        """Every frame of every path converged."""
        return bool(self.converged.all())

    @property
    def max_error(self) -> float:
        """Largest hand position error (m)."""
        return float(self.error.max())

    @property
    def max_joint_step(self) -> float:
        """Largest joint change between consecutive frames (rad)."""
        return float(self.joint_step.max())


def _dls(jac: Tensor, err: Tensor, null: Tensor, free: Tensor, lam2: Tensor) -> Tensor:
    """dq = J+ (e - J z) + z with J+ = J^T (J J^T + lam2 I)^-1 over the free joints; z = ``null`` (free part)."""
    jf = jac * free[:, None, :]
    z = null * free
    a = jf @ jf.transpose(1, 2)
    a = a + lam2[:, None, None] * torch.eye(3, dtype=jac.dtype)
    r = err - (jf @ z[:, :, None])[..., 0]
    y = torch.linalg.solve(a, r)
    return (jf.transpose(1, 2) @ y[:, :, None])[..., 0] + z


def solve_path(
    arm: ArmModel,
    points: Tensor,
    q0: Tensor | None = None,
    *,
    rest: Tensor | None = None,
    active_joints: tuple[str, ...] | None = None,
    tol: float = 1e-6,
    max_iter: int = 60,
    damping: float = 1e-3,
    rest_gain: float = 0.02,
    max_step: float = 0.25,
    raise_on_failure: bool = True,
) -> IKResult:
    """Inverse kinematics of hand paths, all paths at once, warm-started frame to frame.

    Args:
        arm: the arm (a :class:`robot.NaoRightArm`).
        points: hand targets [T, 3] or [B, T, 3] (m, torso frame).
        q0: start configuration of frame 0, [5] or [B, 5] (default ``rest``).
        rest: the pose [5] the redundancy is pulled to (default ``arm.rest_pose()``).
        active_joints: the joints the solver moves (default the four motor joints; RWristYaw held).
        tol: position tolerance (m) for convergence, > 0.
        max_iter: Gauss-Newton iterations per frame, >= 1.
        damping: DLS damping (m), in [0, 1] (more than the arm's length would only stall the solver);
            ``lam^2 = damping^2 + 0.1 |e|^2``.
        rest_gain: fraction in [0, 1] of the way to ``rest`` taken in the null space on each frame's first step.
        max_step: largest joint change per iteration (rad), > 0.
        raise_on_failure: raise for frames that are out of reach or did not converge; ``False`` returns the
            result with ``converged`` (and ``out_of_reach``) False/True there instead.

    Returns:
        The :class:`IKResult` (leading dims as ``points``).

    Raises:
        UnreachableTargetError: (a ``ValueError``) naming the frames that are NaN/Inf or too far to compute
            with (always), or out of reach / not converged (only when ``raise_on_failure``).
        ValueError: a parameter is out of range or a shape is wrong.
        TypeError: ``active_joints`` is not a sequence of names (e.g. a single name).
    """
    tol = check_real("tol", tol, low=0.0, low_open=True)
    max_iter = check_count("max_iter", max_iter)
    damping = check_real("damping", damping, low=0.0, high=1.0)
    rest_gain = check_real("rest_gain", rest_gain, low=0.0, high=1.0)
    max_step = check_real("max_step", max_step, low=0.0, low_open=True)
    if not isinstance(raise_on_failure, bool):
        raise ValueError(f"raise_on_failure must be True or False, got {raise_on_failure!r}")
    pts = as_float_tensor(points, "IK targets (points)", arm.dtype)
    batched = pts.dim() == 3
    if pts.dim() not in (2, 3) or pts.shape[-1] != 3:
        raise ValueError(f"points must have shape [T, 3] or [B, T, 3], got {tuple(pts.shape)}")
    p = pts if batched else pts[None]
    n_paths, n_frames = p.shape[0], p.shape[1]
    if n_frames == 0 or n_paths == 0:
        raise ValueError(f"points must contain at least one frame, got shape {tuple(pts.shape)}")
    sq = (p * p).sum(-1)  # not finite: NaN/Inf, or so far that the solver's squared error overflows (NaN q)
    if not torch.isfinite(sq).all():
        bad = ~torch.isfinite(p).all(dim=-1)
        if bad.any():
            raise UnreachableTargetError.at("IK targets contain NaN/Inf", bad, batched)
        raise UnreachableTargetError.at(f"IK targets too far away to compute with in {arm.dtype}",
                                        ~torch.isfinite(sq), batched)

    n = arm.n_joints
    names = arm.joint_names
    if isinstance(active_joints, str) or not (active_joints is None or isinstance(active_joints, Iterable)):
        raise TypeError(f"active_joints must be a sequence of joint names, got {type(active_joints).__name__} "
                        f"{active_joints!r:.40}")
    active = tuple(arm.joint_names[i] for i in arm.motor_indices) if active_joints is None else tuple(active_joints)
    unknown = [a for a in active if a not in names]
    if unknown:
        raise ValueError(f"unknown joints in active_joints: {unknown} (the arm's joints: {list(names)})")
    if not active:
        raise ValueError("active_joints is empty: the solver needs at least one joint to move")
    free0 = torch.tensor([nm in active for nm in names], dtype=arm.dtype)

    rest_q = arm.rest_pose() if rest is None else as_float_tensor(rest, "rest", arm.dtype)
    if rest_q.shape != (n,):
        raise ValueError(f"rest must have shape [{n}], got {tuple(rest_q.shape)}")
    if not torch.isfinite(rest_q).all():
        raise ValueError("rest contains NaN or Inf")
    if q0 is None:
        q = rest_q.expand(n_paths, n).clone()
    else:
        q0 = as_float_tensor(q0, "q0", arm.dtype)
        if q0.shape not in ((n,), (n_paths, n)):
            raise ValueError(f"q0 must have shape [{n}] or [{n_paths}, {n}], got {tuple(q0.shape)}")
        if not torch.isfinite(q0).all():
            raise ValueError("q0 contains NaN or Inf")
        q = q0.expand(n_paths, n).clone()
    q = arm.clamp(q)

    # Reach pre-check: shoulder-to-target distance against the reachable interval (fixed wrist held at q).
    i_wrist = names.index("RWristYaw")
    if names[i_wrist] in active:
        lo_r, hi_r = _reach_free_wrist(arm)
    else:
        bounds = [arm.reach(w) for w in sorted(set(q[:, i_wrist].tolist()))]
        lo_r, hi_r = min(b[0] for b in bounds), max(b[1] for b in bounds)
    dist = (p - arm.shoulder).norm(dim=-1)
    margin = 1e-3  # the interval is estimated on a grid; targets this close to it are left to the solver
    out = (dist > hi_r + margin) | (dist < lo_r - margin)
    if raise_on_failure and out.any():
        raise UnreachableTargetError.at(
            f"IK targets out of the arm's reach (shoulder distance outside [{lo_r:.4f}, {hi_r:.4f}] m)", out,
            batched)

    lower, upper = arm.lower, arm.upper
    q_out = torch.empty(n_paths, n_frames, n, dtype=arm.dtype)
    err_out = torch.empty(n_paths, n_frames, dtype=arm.dtype)
    it_out = torch.zeros(n_paths, n_frames, dtype=torch.long)
    free_b = free0.expand(n_paths, n)
    lam0 = damping * damping
    hand, jac = arm.fk_and_jacobian(q)  # carried over from frame to frame
    for t in range(n_frames):
        target = p[:, t]
        e = target - hand
        en = e.norm(dim=-1)
        best_q, best_e = q, en
        todo = torch.ones(n_paths, dtype=torch.bool)  # at least one step per frame (the rest pull acts)
        iters = torch.zeros(n_paths, dtype=torch.long)
        for it in range(max_iter):
            lam2 = lam0 + 0.1 * (e * e).sum(-1)
            null = rest_gain * (rest_q - q) if it == 0 and rest_gain else torch.zeros_like(q)
            dq = _dls(jac, e, null, free_b, lam2)
            q_try = q + dq
            viol = ((q_try < lower) | (q_try > upper)) & (free_b > 0)
            if viol.any():
                # active set: violating joints go to their limit, the rest re-solve the remaining error
                dq_fix = (torch.maximum(torch.minimum(q_try, upper), lower) - q) * viol
                e2 = e - (jac @ dq_fix[:, :, None])[..., 0]
                dq = _dls(jac, e2, null, free_b * (~viol), lam2) + dq_fix
            scale = (max_step / dq.abs().amax(-1).clamp_min(1e-30)).clamp(max=1.0)
            q_new = torch.maximum(torch.minimum(q + dq * scale[:, None], upper), lower)
            h_new, j_new = arm.fk_and_jacobian(q_new)
            # rows already converged keep their solution
            keep = todo[:, None]
            q = torch.where(keep, q_new, q)
            hand = torch.where(keep, h_new, hand)
            jac = torch.where(keep[:, :, None], j_new, jac)
            e = target - hand
            en = e.norm(dim=-1)
            iters = iters + todo
            better = en < best_e
            best_q = torch.where(better[:, None], q, best_q)
            best_e = torch.where(better, en, best_e)
            todo = todo & (en >= tol)
            if not todo.any():
                break
        # frames that never reached tol keep their best iterate (warm start for the next frame)
        worse = en > best_e
        if worse.any():
            q = torch.where(worse[:, None], best_q, q)
            hand, jac = arm.fk_and_jacobian(q)
        q_out[:, t] = q
        err_out[:, t] = best_e
        it_out[:, t] = iters

    converged = err_out < tol
    step = torch.zeros(n_paths, n_frames, dtype=arm.dtype)
    if n_frames > 1:
        step[:, 1:] = (q_out[:, 1:] - q_out[:, :-1]).abs().amax(-1)
    at_limit = ((q_out - lower).abs() < 1e-6) | ((upper - q_out).abs() < 1e-6)
    at_limit = at_limit & (free0 > 0)
    sq = (lambda x: x) if batched else (lambda x: x[0])
    result = IKResult(q=sq(q_out), error=sq(err_out), converged=sq(converged), iterations=sq(it_out),
                      joint_step=sq(step), at_limit=sq(at_limit), targets=pts, out_of_reach=sq(out), tol=tol,
                      info={"active_joints": active, "rest": rest_q, "rest_gain": rest_gain})
    if raise_on_failure and not converged.all():
        raise UnreachableTargetError.at(
            f"IK did not converge (error >= {tol:g} m; target out of reach or outside the joint limits)",
            ~converged, batched, result, f"; worst error {float(err_out.max()):.3g} m")
    return result


def _reach_free_wrist(arm: ArmModel) -> tuple[float, float]:
    lo, hi = float("inf"), -float("inf")
    for w in torch.linspace(float(arm.lower[-1]), float(arm.upper[-1]), 13).tolist():
        a, b = arm.reach(w)
        lo, hi = min(lo, a), max(hi, b)
    return lo, hi


def solve_rest_pose(arm: ArmModel, center: Tensor) -> Tensor:
    """The rest pose [5] (rad) for a hand centre: the hand on ``center`` [3] (m, torso frame), the joints as
    close to the middle of their ranges as that allows (RWristYaw 0).

    The null-space pull of :func:`solve_path` is iterated to (near) its fixed point. Prefer
    :meth:`robot.NaoRightArm.rest_pose`, which caches the result and solves in float64.

    Raises:
        UnreachableTargetError: ``center`` is out of the arm's reach.
    """
    mid = 0.5 * (arm.lower + arm.upper)
    mid[-1] = 0.0  # RWristYaw held straight
    target = as_float_tensor(center, "center", arm.dtype).reshape(1, 3)
    q = mid.clone()
    for _ in range(60):
        q = solve_path(arm, target, q0=q, rest=mid, rest_gain=0.5, tol=1e-12, max_iter=100).q[0]
    return q
