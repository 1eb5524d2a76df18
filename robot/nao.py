"""The Nao right arm: URDF (written by the project from the published tables) + batched kinematics.

``NaoRightArm`` is the one entry point: it loads ``robot/nao_right_arm.urdf`` with pytorch-kinematics
(``arm.chain`` is the ``pk.SerialChain``, used as the reference implementation and by the IK benchmark's peer),
and computes forward kinematics / the position Jacobian with a fused batched kernel
(:mod:`robot.kinematics`) whose parameters are read from the same URDF in float64.
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path

import pytorch_kinematics as pk
import torch
from pytorch_kinematics.urdf_parser_py.urdf import URDF
from torch import Tensor

from .kinematics import ChainParameters, fk_and_jacobian, rpy_matrix

__all__ = ["NaoRightArm", "MOTOR_JOINTS", "URDF_PATH"]

URDF_PATH: Path = Path(str(resources.files("robot").joinpath("nao_right_arm.urdf")))
ROOT_LINK = "torso"
HAND_LINK = "r_hand_point"
#: The paper's motor modality (Sec. V-A): roll and pitch of the right shoulder and elbow, in this order.
MOTOR_JOINTS: tuple[str, ...] = ("RShoulderPitch", "RShoulderRoll", "RElbowYaw", "RElbowRoll")


def _chain_parameters(robot: URDF, root: str, end: str) -> tuple[ChainParameters, list]:
    """Walk the URDF from ``root`` to ``end``; fold fixed joints into the next revolute joint / the tool."""
    by_child = {j.child: j for j in robot.joints}
    path = []
    link = end
    while link != root:
        if link not in by_child:
            raise ValueError(f"URDF has no joint path from {root!r} to {end!r} (stuck at {link!r})")
        joint = by_child[link]
        path.append(joint)
        link = joint.parent
    path.reverse()

    def transform(joint) -> tuple[Tensor, Tensor]:
        xyz = torch.tensor(joint.origin.xyz if joint.origin is not None else (0.0, 0.0, 0.0), dtype=torch.float64)
        rpy = joint.origin.rpy if joint.origin is not None else (0.0, 0.0, 0.0)
        return xyz, rpy_matrix(tuple(rpy))

    xyz_acc, rot_acc = torch.zeros(3, dtype=torch.float64), torch.eye(3, dtype=torch.float64)
    origin_xyz, origin_rot, axes, movable = [], [], [], []
    for joint in path:
        xyz, rot = transform(joint)
        xyz_acc, rot_acc = xyz_acc + rot_acc @ xyz, rot_acc @ rot
        if joint.type == "fixed":
            continue
        if joint.type not in ("revolute", "continuous"):
            raise ValueError(f"joint {joint.name!r} has unsupported type {joint.type!r}")
        axis = torch.tensor(joint.axis if joint.axis is not None else (1.0, 0.0, 0.0), dtype=torch.float64)
        origin_xyz.append(xyz_acc)
        origin_rot.append(rot_acc)
        axes.append(axis / axis.norm())
        movable.append(joint)
        xyz_acc, rot_acc = torch.zeros(3, dtype=torch.float64), torch.eye(3, dtype=torch.float64)
    params = ChainParameters(torch.stack(origin_xyz), torch.stack(origin_rot), torch.stack(axes), xyz_acc, rot_acc)
    return params, movable


class NaoRightArm:
    """Kinematic model of the Nao's right arm (5 revolute joints to a fixed hand point), torso frame, metres.

    Joint order: ``joint_names`` = (RShoulderPitch, RShoulderRoll, RElbowYaw, RElbowRoll, RWristYaw).
    ``lower`` / ``upper`` / ``max_velocity``: tensors [5] (rad, rad/s) read from the URDF.
    """

    def __init__(self, dtype: torch.dtype = torch.float64, urdf_path: str | Path | None = None) -> None:
        if dtype not in (torch.float32, torch.float64):
            raise ValueError(f"dtype must be torch.float32 or torch.float64, got {dtype}")
        self.dtype = dtype
        self.urdf_path = Path(urdf_path) if urdf_path is not None else URDF_PATH
        text = self.urdf_path.read_text()
        #: pytorch-kinematics chain (reference FK/Jacobian, PseudoInverseIK peer).
        self.chain: pk.SerialChain = pk.build_serial_chain_from_urdf(text, HAND_LINK, ROOT_LINK).to(dtype=dtype)
        params, joints = _chain_parameters(URDF.from_xml_string(text), ROOT_LINK, HAND_LINK)
        self._params = params.to(dtype)
        self.joint_names: tuple[str, ...] = tuple(j.name for j in joints)
        if list(self.joint_names) != self.chain.get_joint_parameter_names():
            raise ValueError("URDF joint order disagrees with pytorch-kinematics' chain")
        self.lower = torch.tensor([j.limit.lower for j in joints], dtype=dtype)
        self.upper = torch.tensor([j.limit.upper for j in joints], dtype=dtype)
        self.max_velocity = torch.tensor([j.limit.velocity for j in joints], dtype=dtype)
        self.motor_indices: tuple[int, ...] = tuple(self.joint_names.index(n) for n in MOTOR_JOINTS)
        self._reach_cache: dict[float, tuple[float, float]] = {}

    @property
    def n_joints(self) -> int:
        return len(self.joint_names)

    @property
    def shoulder(self) -> Tensor:
        """Torso-frame position of the shoulder (the RShoulderPitch / RShoulderRoll axes meet there) [3]."""
        return self._params.origin_xyz[0].clone()

    def _check_q(self, q: Tensor) -> Tensor:
        q = torch.as_tensor(q)
        if not q.is_floating_point():
            q = q.to(self.dtype)
        if q.shape[-1:] != (self.n_joints,):
            raise ValueError(f"joint angles must have shape [..., {self.n_joints}], got {tuple(q.shape)}")
        if not torch.isfinite(q).all():
            raise ValueError("joint angles contain NaN or Inf")
        return q.to(self.dtype)

    def forward_kinematics(self, q: Tensor) -> Tensor:
        """Hand-point position [..., 3] (m, torso frame) for joint angles ``q`` [..., 5] (rad)."""
        return fk_and_jacobian(self._params, self._check_q(q), jacobian=False)[0]

    def jacobian(self, q: Tensor) -> Tensor:
        """Position Jacobian d p_hand / d q, [..., 3, 5]."""
        return fk_and_jacobian(self._params, self._check_q(q))[1]

    def fk_and_jacobian(self, q: Tensor) -> tuple[Tensor, Tensor]:
        """Both in one pass (no input checks; used inside the IK loop)."""
        hand, jac, _ = fk_and_jacobian(self._params, q)
        return hand, jac

    def link_points(self, q: Tensor) -> Tensor:
        """Shoulder, elbow, wrist and hand positions [..., 4, 3] (for drawing the arm)."""
        hand, _, origins = fk_and_jacobian(self._params, self._check_q(q), jacobian=False)
        # joint origins: 0,1 shoulder; 2,3 elbow; 4 wrist.
        return torch.stack([origins[..., 0, :], origins[..., 2, :], origins[..., 4, :], hand], dim=-2)

    def inverse_kinematics(self, points: Tensor, q0: Tensor | None = None, **kwargs):
        """Position-only IK of hand paths ``points`` [T, 3] or [B, T, 3] -> :class:`robot.ik.IKResult`
        (``q`` [..., T, 5], per-frame ``error`` / ``converged`` / ``iterations``); see :func:`robot.ik.solve_path`."""
        from .ik import solve_path

        return solve_path(self, points, q0=q0, **kwargs)

    def within_limits(self, q: Tensor, atol: float = 1e-9) -> Tensor:
        """Boolean [...]: every joint inside [lower, upper] (``atol`` slack)."""
        q = torch.as_tensor(q, dtype=self.dtype)
        return ((q >= self.lower - atol) & (q <= self.upper + atol)).all(dim=-1)

    def clamp(self, q: Tensor) -> Tensor:
        return torch.maximum(torch.minimum(q, self.upper), self.lower)

    def reach(self, wrist_yaw: float = 0.0) -> tuple[float, float]:
        """(min, max) shoulder-to-hand distance over the elbow's joint range, with RWristYaw held at ``wrist_yaw``.

        The two shoulder joints rotate about axes through the shoulder point, so this distance depends on
        RElbowYaw / RElbowRoll (and RWristYaw) only; a target outside the interval cannot be reached.
        """
        key = float(wrist_yaw)
        if key not in self._reach_cache:
            i_yaw, i_roll = self.joint_names.index("RElbowYaw"), self.joint_names.index("RElbowRoll")
            yaw = torch.linspace(float(self.lower[i_yaw]), float(self.upper[i_yaw]), 121, dtype=torch.float64)
            roll = torch.linspace(float(self.lower[i_roll]), float(self.upper[i_roll]), 121, dtype=torch.float64)
            q = torch.zeros(121, 121, self.n_joints, dtype=torch.float64)
            q[..., i_yaw] = yaw[:, None]
            q[..., i_roll] = roll[None, :]
            q[..., -1] = key
            params = self._params.to(torch.float64)
            d = (fk_and_jacobian(params, q, jacobian=False)[0] - params.origin_xyz[0]).norm(dim=-1)
            self._reach_cache[key] = (float(d.min()), float(d.max()))
        return self._reach_cache[key]

    def __repr__(self) -> str:
        return f"NaoRightArm(dtype={self.dtype}, urdf={self.urdf_path.name!r})"
