"""Motor modality (paper Sec. V-A2, VI): the Nao right arm's 4-D joint sequence.

The perception sequence is (RShoulderPitch, RShoulderRoll, RElbowYaw, RElbowRoll) in radians.  Raw inputs:

* ``[T, 4]`` joint angles (kinesthetic teaching, recorded performance), used directly;
* ``[T, 5]`` full right-arm joints (… , RWristYaw): the first four are kept;
* a visual trajectory ``[T, 2]`` in image pixels (640x480, v down), ``[T, 3]`` timestamped stylus points, a video
  or frames: turned into a hand trajectory by :mod:`modalities.visual` and then into joints by the robot's
  inverse kinematics, ``robot.trajectory_to_motor(xy)`` (as the paper does with Nao's IK module).

Joint angles outside the Nao limits (plus ``JOINT_LIMIT_TOL``) raise ValueError.
"""

from __future__ import annotations

import os
from typing import Any

import numpy as np
import torch

from . import visual
from ._checks import as_float_array

__all__ = ["JOINT_NAMES", "JOINT_LIMITS", "JOINT_LIMIT_TOL", "check_joints", "extract"]

JOINT_NAMES = ("RShoulderPitch", "RShoulderRoll", "RElbowYaw", "RElbowRoll")
JOINT_LIMITS = np.array([[-2.0857, 2.0857], [-1.3265, 0.3142], [-2.0857, 2.0857], [0.0349, 1.5446]])
"""Lower/upper limits (rad) of :data:`JOINT_NAMES` (Aldebaran joint tables, /shared/facts/nao-right-arm.md)."""
JOINT_LIMIT_TOL = 1e-3


def check_joints(q: Any, what: str = "joint angles") -> np.ndarray:
    """Validate a ``[T, 4]`` joint sequence (finite, within the Nao limits); returns it as float64."""
    a = as_float_array(q, what, ndim=2, last_dim=4, min_len=2)
    lo, hi = JOINT_LIMITS[:, 0] - JOINT_LIMIT_TOL, JOINT_LIMITS[:, 1] + JOINT_LIMIT_TOL
    for j, name in enumerate(JOINT_NAMES):
        bad = (a[:, j] < lo[j]) | (a[:, j] > hi[j])
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise ValueError(f"{what}: {name} = {a[i, j]:.4f} rad at frame {i} is outside the Nao limits "
                             f"[{JOINT_LIMITS[j, 0]}, {JOINT_LIMITS[j, 1]}]")
    return a


def extract(raw: Any, *, ik_kwargs: dict[str, Any] | None = None, **visual_kwargs: Any) -> torch.Tensor:
    """Motor perception sequence ``[T, 4]`` (float64 radians) from joints, or from a visual trajectory via IK.

    ``visual_kwargs`` (e.g. ``rate_hz``, tracker options) go to :func:`modalities.visual.trajectory` and
    ``ik_kwargs`` (e.g. ``plane``) to ``robot.trajectory_to_motor``; both apply to visual input only.
    """
    is_visual = (isinstance(raw, (str, os.PathLike)) or (isinstance(raw, np.ndarray) and raw.ndim == 4)
                 or (isinstance(raw, (list, tuple)) and len(raw) > 0 and isinstance(raw[0], np.ndarray)
                     and raw[0].ndim == 3))
    if not is_visual:
        a = as_float_array(raw, "motor input", ndim=2, last_dim=(2, 3, 4, 5), min_len=2)
        if a.shape[1] in (4, 5):
            if visual_kwargs or ik_kwargs:
                raise ValueError(f"motor input: options {sorted(visual_kwargs) + sorted(ik_kwargs or {})} "
                                 "apply only to visual input")
            return torch.from_numpy(check_joints(a[:, :4], "motor input").copy())
        raw = a
    xy = visual.trajectory(raw, **visual_kwargs)
    if xy.shape[0] < 2:
        raise ValueError(f"motor input: trajectory has {xy.shape[0]} point(s); at least 2 are needed")
    try:
        import robot  # lazy: robot loads pytorch-kinematics and the Nao URDF (about a second); only IK needs it
        to_motor = robot.trajectory_to_motor
    except (ImportError, AttributeError) as exc:
        raise RuntimeError("motor input: a visual trajectory needs robot.trajectory_to_motor "
                         f"(robot inverse kinematics), which is unavailable: {exc}") from None
    motor, _ik_result = to_motor(xy, **(ik_kwargs or {}))
    return torch.as_tensor(check_joints(motor, "motor input (from IK)").copy())
