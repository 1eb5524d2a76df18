"""Batched forward kinematics and position Jacobian of a serial chain of revolute joints.

The chain parameters (joint origins, axes) are read from the URDF; this module only does the arithmetic, fused
for speed on the CPU: one pass gives the hand position, the world positions of every joint origin and the
3 x n position Jacobian (column i = axis_i x (p_hand - origin_i)). It is checked against pytorch-kinematics'
own ``SerialChain.forward_kinematics`` / ``jacobian`` in ``tests/test_robot.py``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import torch
from torch import Tensor

__all__ = ["ChainParameters", "fk_and_jacobian", "rpy_matrix"]


def rpy_matrix(rpy: tuple[float, float, float], dtype: torch.dtype = torch.float64) -> Tensor:
    """URDF fixed-axis roll-pitch-yaw -> rotation matrix R = Rz(yaw) Ry(pitch) Rx(roll).

    Args:
        rpy: (roll, pitch, yaw) in rad.
        dtype: the result's dtype (computed in float64).

    Returns:
        The rotation matrix [3, 3].
    """
    r, p, y = (torch.tensor(v, dtype=torch.float64) for v in rpy)
    cr, sr, cp, sp, cy, sy = r.cos(), r.sin(), p.cos(), p.sin(), y.cos(), y.sin()
    rot = torch.stack(
        [
            torch.stack([cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr]),
            torch.stack([sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr]),
            torch.stack([-sp, cp * sr, cp * cr]),
        ]
    )
    return rot.to(dtype)


@dataclass(frozen=True)
class ChainParameters:
    """Serial chain of ``n`` revolute joints followed by a fixed tool offset.

    Attributes:
        origin_xyz, origin_rot: [n, 3] / [n, 3, 3] transform from the previous joint's (rotated) frame to joint
            i's frame (fixed joints between revolute ones are already folded in).
        axis: [n, 3] unit joint axis in joint i's frame.
        tool_xyz, tool_rot: [3] / [3, 3] fixed transform from the last joint frame to the hand point.
    """

    origin_xyz: Tensor  # [n, 3]
    origin_rot: Tensor  # [n, 3, 3]
    axis: Tensor  # [n, 3]
    tool_xyz: Tensor  # [3]
    tool_rot: Tensor  # [3, 3]
    skew: Tensor = field(init=False)  # [n, 3, 3] cross-product matrices [a]x
    has_origin_rot: tuple[bool, ...] = field(init=False)

    def __post_init__(self) -> None:
        x, y, z = self.axis.unbind(-1)
        o = torch.zeros_like(x)
        skew = torch.stack([torch.stack([o, -z, y], -1), torch.stack([z, o, -x], -1),
                            torch.stack([-y, x, o], -1)], -2)
        object.__setattr__(self, "skew", skew)
        eye = torch.eye(3, dtype=self.origin_rot.dtype)
        object.__setattr__(self, "has_origin_rot", tuple(not torch.equal(r, eye) for r in self.origin_rot))

    @property
    def n_joints(self) -> int:
        return int(self.axis.shape[0])

    def to(self, dtype: torch.dtype) -> "ChainParameters":
        return ChainParameters(*(t.to(dtype) for t in (self.origin_xyz, self.origin_rot, self.axis,
                                                          self.tool_xyz, self.tool_rot)))


def fk_and_jacobian(params: ChainParameters, q: Tensor, jacobian: bool = True
                    ) -> tuple[Tensor, Tensor | None, Tensor]:
    """Hand position, position Jacobian and joint origins for joint angles ``q`` [..., n].

    Rotations use Rodrigues' formula applied to the accumulated frame ``R``:
    ``R Rot(a, q) = cos(q) (R - w a^T) + sin(q) R [a]x + w a^T`` with ``w = R a`` the joint axis in the base frame.

    Args:
        params: the chain.
        q: joint angles [..., n] (rad; not checked).
        jacobian: also compute the Jacobian.

    Returns:
        ``(p_hand [..., 3], J [..., 3, n] or None, origins [..., n, 3])`` in the base (torso) frame.
    """
    batch = q.shape[:-1]
    dtype = q.dtype
    cos, sin = q.cos(), q.sin()
    rot = torch.eye(3, dtype=dtype).expand(*batch, 3, 3)
    pos = torch.zeros(*batch, 3, dtype=dtype)
    origins, axes = [], []
    for i in range(params.n_joints):
        pos = pos + rot @ params.origin_xyz[i]
        if params.has_origin_rot[i]:
            rot = rot @ params.origin_rot[i]
        w = rot @ params.axis[i]  # joint axis in the base frame
        origins.append(pos)
        axes.append(w)
        waT = w[..., :, None] * params.axis[i]
        rot = cos[..., i, None, None] * (rot - waT) + sin[..., i, None, None] * (rot @ params.skew[i]) + waT
    hand = pos + rot @ params.tool_xyz  # (tool_rot does not move the hand point)
    origin_t = torch.stack(origins, dim=-2)
    if not jacobian:
        return hand, None, origin_t
    axis_t = torch.stack(axes, dim=-2)  # [..., n, 3]
    jac = torch.linalg.cross(axis_t, hand[..., None, :] - origin_t, dim=-1).transpose(-1, -2)
    return hand, jac, origin_t
