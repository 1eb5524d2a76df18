"""Figures of regenerated signs (as the paper's Fig. 6(c)) and of the arm along a path.

Plotting functions build ``matplotlib.figure.Figure`` objects directly (no pyplot state, works with Agg) and
return them; pass ``ax`` to draw into an existing axes instead.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from matplotlib.figure import Figure
from torch import Tensor

from .checks import as_float_tensor, check_count
from .drawing import DrawingPlane, motor_to_joints, plane_or_default
from .nao import REGION_HALF_PX, NaoRightArm, arm_or_default

__all__ = ["plot_regenerated", "plot_arm_pose_3d"]


def _xy(a, name: str) -> Tensor:
    a = as_float_tensor(a, name, torch.float64)
    if a.dim() != 2 or a.shape[-1] != 2 or a.shape[0] < 1:
        raise ValueError(f"{name} must have shape [T, 2] with T >= 1, got {tuple(a.shape)}")
    if not torch.isfinite(a).all():
        raise ValueError(f"{name} contains NaN or Inf")
    return a


def plot_regenerated(generated_xy: Tensor, training_xys: Sequence[Tensor] = (), ax=None, *,
                     align: str | None = "centroid", title: str | None = None) -> Figure:
    """Fig. 6(c): a generated trajectory (solid) with training samples (dashed), red circle at the start.

    Image coordinates (px, v down, so the y axis is inverted).

    Args:
        generated_xy: the generated path [T, 2] (px).
        training_xys: training paths [T_i, 2] (px) drawn dashed.
        ax: an existing axes to draw into (default: a new figure).
        align: ``"centroid"`` or ``"start"`` translates each training sample onto the generated one; ``None``
            plots them where they are.
        title: the axes title.

    Returns:
        The figure.
    """
    if align not in (None, "centroid", "start"):
        raise ValueError(f"align must be None, 'centroid' or 'start', got {align!r}")
    gen = _xy(generated_xy, "generated_xy")
    if ax is None:
        fig = Figure(figsize=(4, 3.5), layout="constrained")
        ax = fig.add_subplot(1, 1, 1)
    else:
        fig = ax.figure
    for i, tr in enumerate(training_xys):
        tr = _xy(tr, f"training_xys[{i}]")
        if align == "centroid":
            tr = tr - tr.mean(0) + gen.mean(0)
        elif align == "start":
            tr = tr - tr[0] + gen[0]
        ax.plot(tr[:, 0].numpy(), tr[:, 1].numpy(), linestyle="--", linewidth=0.8, color="0.45",
                label="training" if i == 0 else None)
    ax.plot(gen[:, 0].numpy(), gen[:, 1].numpy(), linestyle="-", linewidth=2.0, color="C0", label="generated")
    ax.plot([float(gen[0, 0])], [float(gen[0, 1])], marker="o", markersize=9, markerfacecolor="none",
            markeredgecolor="red", markeredgewidth=2, linestyle="none", label="start")
    ax.set_aspect("equal", adjustable="datalim")
    if not ax.yaxis_inverted():
        ax.invert_yaxis()
    ax.set_xlabel("u (px)")
    ax.set_ylabel("v (px)")
    if title:
        ax.set_title(title)
    return fig


def plot_arm_pose_3d(q: Tensor, ax=None, *, arm: NaoRightArm | None = None, plane: DrawingPlane | None = None,
                     n_poses: int = 6, title: str | None = None) -> Figure:
    """3-D view of the right arm (shoulder-elbow-wrist-hand) along a joint trajectory, the hand path, and the
    drawing region's outline on the plane (torso frame, m).

    Args:
        q: joint trajectory [T, 5] or motor signal [T, 4].
        ax: an existing 3-D axes to draw into (default: a new figure).
        arm: the arm (default :func:`robot.default_arm`).
        plane: the drawing plane whose region is outlined.
        n_poses: how many evenly spaced frames to draw the arm at (an integer >= 1).
        title: the axes title.

    Returns:
        The figure.
    """
    arm = arm_or_default(arm)
    plane = plane_or_default(plane)
    n_poses = check_count("n_poses", n_poses)
    q = as_float_tensor(q, "q", arm.dtype)
    if q.dim() != 2 or q.shape[0] < 1:
        raise ValueError(f"q must have shape [T, 5] or [T, 4], got {tuple(q.shape)}")
    if q.shape[-1] == 4:
        q = motor_to_joints(q, arm=arm)
    pts = arm.link_points(q).double()  # [T, 4, 3]
    if ax is None:
        fig = Figure(figsize=(5, 4.5), layout="constrained")
        ax = fig.add_subplot(1, 1, 1, projection="3d")
    else:
        fig = ax.figure
    hand = pts[:, -1]
    ax.plot(hand[:, 0].numpy(), hand[:, 1].numpy(), hand[:, 2].numpy(), color="C0", linewidth=2, label="hand path")
    frames = torch.linspace(0, q.shape[0] - 1, max(1, min(n_poses, q.shape[0]))).round().long().unique()
    for k, t in enumerate(frames.tolist()):
        s = pts[t]
        shade = 0.25 + 0.6 * (k / max(1, len(frames) - 1))
        ax.plot(s[:, 0].numpy(), s[:, 1].numpy(), s[:, 2].numpy(), color=(shade, 0.3, 1 - shade), marker="o",
                markersize=3, linewidth=1.5, label="arm" if k == 0 else None)
    hw, hh = REGION_HALF_PX
    c = plane.center_px
    corners = torch.tensor([[-hw, -hh], [hw, -hh], [hw, hh], [-hw, hh], [-hw, -hh]], dtype=torch.float64) + c
    outline = plane.to_torso(corners)
    ax.plot(outline[:, 0].numpy(), outline[:, 1].numpy(), outline[:, 2].numpy(), color="0.6", linestyle=":",
            label="drawing region")
    sh = arm.shoulder.double()
    ax.plot([0.0, float(sh[0])], [0.0, float(sh[1])], [0.0, float(sh[2])], color="0.3", linewidth=1)
    ax.scatter([0.0], [0.0], [0.0], color="k", s=15)
    allp = torch.cat([pts.reshape(-1, 3), outline, torch.zeros(1, 3, dtype=torch.float64)])
    span = (allp.amax(0) - allp.amin(0)).clamp_min(1e-3)
    ax.set_box_aspect(tuple(span.tolist()))  # equal scale on x, y, z
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_zlabel("z (m)")
    ax.legend(loc="upper left", fontsize="small")
    if title:
        ax.set_title(title)
    return fig
