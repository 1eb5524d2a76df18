"""What the robot performs for a concept, as plain JSON-ready data for the page.

Sec. IV-D: the agent performs a concept by regenerating the winning perceptual prototype's generalised
trajectory (else the concept's stored motor program a_y). For the visual modality that trajectory is a
sequence of displacements {dx, dy}: integrated it is the path drawn on the page's canvas, and through the
drawing plane and the robot IK (:func:`robot.regenerate_visual`) it is the joint trajectory the Nao right arm
plays, sent as the arm's shoulder/elbow/wrist/hand points from forward kinematics for the stick figure.

Choices (the paper does not cover a person drawing on a screen): a path larger than the arm's drawing region
(+-160 x +-120 px around the image centre, about 9.6 x 7.2 cm in front of the chest) is scaled down about its
centre to fit 95 % of it, and the arm follows at most :data:`ARM_FRAMES` frames of it (linearly resampled), so
the IK of one answer stays well inside the 200 ms budget (the page interpolates between the frames); the
canvas path is drawn in full.
"""

from __future__ import annotations

import modalities
import robot
import torch
from torch import Tensor

from cimodel.recall import Regeneration

__all__ = ["ARM_FRAMES", "FRAME_RATE_HZ", "gesture_path", "arm_motion", "performance", "thumbnail"]

#: The arm follows at most this many frames of a regenerated path.
ARM_FRAMES = 40
#: Frames per second of the visual perception sequence (the stroke is resampled at this rate).
FRAME_RATE_HZ = modalities.visual.DEFAULT_RATE_HZ
#: The fraction of the drawing region a large path is scaled to.
REGION_FILL = 0.95


def _rounded(t: Tensor, decimals: int) -> list:
    return torch.round(t.to(torch.float64), decimals=decimals).tolist()


def gesture_path(dxdy: Tensor) -> Tensor:
    """Displacements [T, 2] -> the image path [T + 1, 2] (px), its bounding box centred on the image centre."""
    return robot.integrate_displacements(dxdy)


def _resample_path(path: Tensor, n: int) -> Tensor:
    if path.shape[0] <= n:
        return path
    pos = torch.linspace(0, path.shape[0] - 1, n, dtype=torch.float64)
    lo = pos.floor().long().clamp(max=path.shape[0] - 2)
    w = (pos - lo)[:, None]
    return path[lo] * (1 - w) + path[lo + 1] * w


def arm_motion(path: Tensor, duration_s: float) -> dict:
    """The Nao right arm drawing an image path: IK joint trajectory and the arm's points frame by frame.

    Args:
        path: image path [T, 2] (px), T >= 2.
        duration_s: the requested duration (s); slowed down where a joint's velocity limit requires.

    Returns:
        ``{"times": [T'], "points": [T', 4, 3] (shoulder, elbow, wrist, hand; m, torso frame),
        "joints": [T', 5] (rad), "joint_names", "hand_xy": [T', 2] (px, the hand's image projection),
        "converged": fraction of frames the IK reached within 1 um, "scale": the fit-to-region factor,
        "time_scale"}``.
    """
    path = path.to(torch.float64)
    centre = 0.5 * (path.amin(0) + path.amax(0))
    extent = (path.amax(0) - path.amin(0)).clamp_min(1e-9)
    half = torch.tensor(robot.REGION_HALF_PX, dtype=torch.float64)
    scale = min(1.0, float((2 * half * REGION_FILL / extent).min()))
    image_centre = torch.tensor([robot.IMAGE_SIZE[0] / 2, robot.IMAGE_SIZE[1] / 2], dtype=torch.float64)
    fitted = _resample_path((path - centre) * scale + image_centre, ARM_FRAMES)
    traj = robot.regenerate_visual(torch.diff(fitted, dim=0), duration_s, start_xy=fitted[0],
                                   raise_on_failure=False)
    arm = robot.default_arm()
    return {
        "times": _rounded(traj.times, 4),
        "points": _rounded(arm.link_points(traj.q), 4),
        "joints": _rounded(traj.q, 4),
        "joint_names": list(arm.joint_names),
        "hand_xy": _rounded(traj.performance.xy, 1),
        "converged": float(traj.ik.converged.to(torch.float64).mean()),
        "scale": scale,
        "time_scale": traj.time_scale,
    }


def performance(regen: Regeneration, modality: str, with_arm: bool = True) -> dict:
    """A regenerated concept (:func:`cimodel.recall.regenerate`) -> what the page shows.

    Args:
        regen: the regeneration (a perceptual prototype's generalised trajectory or the motor program a_y).
        modality: ``"visual"`` (a path on the canvas and the arm) or ``"auditory"`` (MFCC curves).
        with_arm: compute the arm's motion (visual only).

    Returns:
        ``{"kind", "modality", "path": [T+1, 2] px}`` plus ``"arm"`` (see :func:`arm_motion`) for the visual
        modality, or ``{"kind", "modality", "mfcc": [T, D]}`` (the auditory features) for the auditory one.
    """
    traj = regen.trajectory.detach().to(torch.float64)
    out: dict = {"kind": regen.kind, "modality": modality}
    if modality == "visual":
        path = gesture_path(traj)
        out["path"] = _rounded(path, 1)
        if with_arm:
            out["arm"] = arm_motion(path, max(traj.shape[0], 2) / FRAME_RATE_HZ)
    else:
        out["mfcc"] = _rounded(traj, 3)
    return out


def thumbnail(model, length: int, modality: str, max_points: int = 48) -> list:
    """A prototype's generalised trajectory as a small list of points: the image path (visual) or the MFCC
    frames (auditory), at most ``max_points`` of them."""
    traj = model.generalized_trajectory(max(2, int(length))).detach().to(torch.float64)
    data = gesture_path(traj) if modality == "visual" else traj
    return _rounded(_resample_path(data, max_points), 1 if modality == "visual" else 3)
