"""The Nao right arm: URDF (written by the project from the published tables), batched kinematics, and the
constants every robot module shares (the camera image, the drawing region and the plane's default centre).

``NaoRightArm`` is the one entry point: it loads ``robot/nao_right_arm.urdf`` with pytorch-kinematics
(``arm.chain`` is the ``pk.SerialChain``, used as the reference implementation and by the IK benchmark's peer),
and computes forward kinematics / the position Jacobian with a fused batched kernel
(:mod:`robot.kinematics`) whose parameters are read from the same URDF in float64. Inverse kinematics is
:mod:`robot.ik` (which knows no constant of this module: the arm hands it its rest pose).
"""

from __future__ import annotations

import math
from functools import lru_cache
from importlib import resources
from pathlib import Path

import pytorch_kinematics as pk
import torch
from pytorch_kinematics.urdf_parser_py.urdf import URDF
from torch import Tensor

from .checks import as_finite_tensor, as_float_tensor, check_real, instance_or_default
from .ik import IKResult, solve_path, solve_rest_pose
from .kinematics import ChainParameters, fk_and_jacobian, rpy_matrix

__all__ = ["NaoRightArm", "default_arm", "MOTOR_JOINTS", "URDF_PATH", "IMAGE_SIZE", "REGION_HALF_PX",
           "DEFAULT_CENTER", "DEFAULT_SCALE"]

URDF_PATH: Path = Path(str(resources.files("robot").joinpath("nao_right_arm.urdf")))
ROOT_LINK = "torso"
HAND_LINK = "r_hand_point"
#: The paper's motor modality (Sec. V-A): roll and pitch of the right shoulder and elbow, in this order.
MOTOR_JOINTS: tuple[str, ...] = ("RShoulderPitch", "RShoulderRoll", "RElbowYaw", "RElbowRoll")
#: Image size (width, height) in pixels of the robot's camera frames.
IMAGE_SIZE: tuple[int, int] = (640, 480)
#: The drawing region around the image centre (half-width, half-height) in pixels; the data generators keep
#: every sign inside it.
REGION_HALF_PX: tuple[float, float] = (160.0, 120.0)
#: Torso-frame point (m) the image centre maps to: in front of the right shoulder, chest height. The default
#: rest pose puts the hand here.
DEFAULT_CENTER: tuple[float, float, float] = (0.17, -0.11, 0.09)
#: Metres per pixel of the default plane: 0.3 mm/px, so the +-160 x +-120 px region is 9.6 cm x 7.2 cm and a
#: 100-240 px sign is 3-7.2 cm across. With the 4 motor joints active the whole region is tracked with every
#: frame converged, RElbowRoll in about [0.99, 1.24] rad (limits 0.035-1.545) and RShoulderRoll in about
#: [-0.84, -0.29] rad (limits -1.33-0.31); a 1.6x larger region still converges (elbow down to 0.65 rad).
DEFAULT_SCALE: float = 3e-4


def _parse_urdf(text: str, path: Path) -> URDF:
    """Parse and sanity-check a URDF: links ``torso`` and ``r_hand_point`` and joints between them."""
    try:
        robot = URDF.from_xml_string(text)
    except Exception as exc:  # the parser raises assorted XML / attribute errors
        raise ValueError(f"{path}: not a readable URDF ({type(exc).__name__}: {exc})") from None
    if not robot.joints:
        raise ValueError(f"{path}: the URDF has no joints (an arm needs revolute joints from {ROOT_LINK!r} "
                         f"to {HAND_LINK!r})")
    links = {link.name for link in robot.links}
    missing = [name for name in (ROOT_LINK, HAND_LINK) if name not in links]
    if missing:
        raise ValueError(f"{path}: the URDF has no link(s) {missing}")
    return robot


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
        xyz = joint.origin.xyz if joint.origin is not None else (0.0, 0.0, 0.0)
        rpy = joint.origin.rpy if joint.origin is not None else (0.0, 0.0, 0.0)
        if not all(math.isfinite(v) for v in (*xyz, *rpy)):
            raise ValueError(f"joint {joint.name!r} has a non-finite <origin xyz={list(xyz)} rpy={list(rpy)}>")
        return torch.tensor(xyz, dtype=torch.float64), rpy_matrix(tuple(rpy))

    xyz_acc, rot_acc = torch.zeros(3, dtype=torch.float64), torch.eye(3, dtype=torch.float64)
    origin_xyz, origin_rot, axes, movable = [], [], [], []
    for joint in path:
        xyz, rot = transform(joint)
        xyz_acc, rot_acc = xyz_acc + rot_acc @ xyz, rot_acc @ rot
        if joint.type == "fixed":
            continue
        if joint.type not in ("revolute", "continuous"):
            raise ValueError(f"joint {joint.name!r} has unsupported type {joint.type!r}")
        limit = joint.limit
        if limit is None or limit.lower is None or limit.upper is None:
            raise ValueError(f"joint {joint.name!r} has no <limit lower=... upper=...>")
        if not (math.isfinite(limit.lower) and math.isfinite(limit.upper) and limit.lower <= limit.upper):
            raise ValueError(f"joint {joint.name!r}: <limit lower={limit.lower} upper={limit.upper}> must be finite "
                             "with lower <= upper")
        if limit.velocity is None or not (math.isfinite(limit.velocity) and limit.velocity > 0):
            raise ValueError(f"joint {joint.name!r}: <limit velocity={limit.velocity}> must be a finite number > 0")
        axis = torch.tensor(joint.axis if joint.axis is not None else (1.0, 0.0, 0.0), dtype=torch.float64)
        if not (torch.isfinite(axis).all() and axis.norm() > 1e-9):
            raise ValueError(f"joint {joint.name!r}: <axis xyz={axis.tolist()}> must be a finite non-zero vector")
        origin_xyz.append(xyz_acc)
        origin_rot.append(rot_acc)
        axes.append(axis / axis.norm())
        movable.append(joint)
        xyz_acc, rot_acc = torch.zeros(3, dtype=torch.float64), torch.eye(3, dtype=torch.float64)
    if not movable:
        raise ValueError(f"URDF has no revolute joint between {root!r} and {end!r}")
    params = ChainParameters(torch.stack(origin_xyz), torch.stack(origin_rot), torch.stack(axes), xyz_acc, rot_acc)
    return params, movable


class NaoRightArm:
    """Kinematic model of the Nao's right arm (5 revolute joints to a fixed hand point), torso frame, metres.

    Args:
        dtype: ``torch.float32`` or ``torch.float64`` (the dtype of every result).
        urdf_path: the URDF to load (default :data:`URDF_PATH`); it needs links ``torso`` and ``r_hand_point``
            joined by revolute joints with limits, and the four :data:`MOTOR_JOINTS` among them.

    Attributes:
        joint_names: (RShoulderPitch, RShoulderRoll, RElbowYaw, RElbowRoll, RWristYaw), the order of ``q``.
        lower, upper, max_velocity: tensors [5] (rad, rad/s) read from the URDF.
        motor_indices: positions of :data:`MOTOR_JOINTS` in ``joint_names``.
        chain: the pytorch-kinematics chain (reference FK/Jacobian, PseudoInverseIK peer).

    Raises:
        ValueError: a bad dtype, or a URDF that is unreadable, lacks the links, joints or limits above, or has
            non-finite origins, zero axes, or limits that are not finite with lower <= upper and velocity > 0.
        OSError: the URDF file cannot be read.
    """

    def __init__(self, dtype: torch.dtype = torch.float64, urdf_path: str | Path | None = None) -> None:
        if dtype not in (torch.float32, torch.float64):
            raise ValueError(f"dtype must be torch.float32 or torch.float64, got {dtype}")
        self.dtype = dtype
        self.urdf_path = Path(urdf_path) if urdf_path is not None else URDF_PATH
        try:
            text = self.urdf_path.read_text()
        except UnicodeDecodeError as exc:
            raise ValueError(f"{self.urdf_path}: not a readable URDF (not UTF-8 text: {exc.reason})") from None
        # checked first: pytorch-kinematics fails obscurely (UnboundLocalError) on a URDF without joints
        params, joints = _chain_parameters(_parse_urdf(text, self.urdf_path), ROOT_LINK, HAND_LINK)
        self.chain: pk.SerialChain = pk.build_serial_chain_from_urdf(text, HAND_LINK, ROOT_LINK).to(dtype=dtype)
        self._params = params.to(dtype)
        self.joint_names: tuple[str, ...] = tuple(j.name for j in joints)
        if list(self.joint_names) != self.chain.get_joint_parameter_names():
            raise ValueError("URDF joint order disagrees with pytorch-kinematics' chain")
        missing = [n for n in MOTOR_JOINTS if n not in self.joint_names]
        if missing or self.joint_names[-1] != "RWristYaw":
            raise ValueError(f"{self.urdf_path}: the chain's joints {list(self.joint_names)} must include "
                             f"{list(MOTOR_JOINTS)} and end with 'RWristYaw'")
        self.lower = torch.tensor([j.limit.lower for j in joints], dtype=dtype)
        self.upper = torch.tensor([j.limit.upper for j in joints], dtype=dtype)
        self.max_velocity = torch.tensor([j.limit.velocity for j in joints], dtype=dtype)
        self.motor_indices: tuple[int, ...] = tuple(self.joint_names.index(n) for n in MOTOR_JOINTS)
        self._reach_cache: dict[float, tuple[float, float]] = {}
        self._rest_poses: dict[tuple[float, float, float], Tensor] = {}

    @property
    def n_joints(self) -> int:
        """Number of joints (5)."""
        return len(self.joint_names)

    @property
    def shoulder(self) -> Tensor:
        """Torso-frame position of the shoulder (the RShoulderPitch / RShoulderRoll axes meet there) [3]."""
        return self._params.origin_xyz[0].clone()

    def _check_q(self, q) -> Tensor:
        return as_finite_tensor(q, "joint angles", self.dtype, last_dim=self.n_joints)

    def forward_kinematics(self, q: Tensor) -> Tensor:
        """Hand-point position for joint angles.

        Args:
            q: joint angles [..., 5] (rad), in ``joint_names`` order.

        Returns:
            Hand positions [..., 3] (m, torso frame).

        Raises:
            TypeError: ``q`` is not numeric.
            ValueError: wrong last dimension, or NaN/Inf.
        """
        return fk_and_jacobian(self._params, self._check_q(q), jacobian=False)[0]

    def jacobian(self, q: Tensor) -> Tensor:
        """Position Jacobian d p_hand / d q [..., 3, 5] for joint angles ``q`` [..., 5] (checked as in
        :meth:`forward_kinematics`)."""
        return fk_and_jacobian(self._params, self._check_q(q))[1]

    def fk_and_jacobian(self, q: Tensor) -> tuple[Tensor, Tensor]:
        """Hand position [..., 3] and Jacobian [..., 3, 5] in one pass (no input checks; the IK loop's call)."""
        hand, jac, _ = fk_and_jacobian(self._params, q)
        return hand, jac

    def link_points(self, q: Tensor) -> Tensor:
        """Shoulder, elbow, wrist and hand positions [..., 4, 3] (m) for ``q`` [..., 5] (for drawing the arm)."""
        hand, _, origins = fk_and_jacobian(self._params, self._check_q(q), jacobian=False)
        # joint origins: 0,1 shoulder; 2,3 elbow; 4 wrist.
        return torch.stack([origins[..., 0, :], origins[..., 2, :], origins[..., 4, :], hand], dim=-2)

    def inverse_kinematics(self, points: Tensor, q0: Tensor | None = None, **kwargs) -> IKResult:
        """Position-only IK of hand paths (see :func:`robot.ik.solve_path` for every option).

        Args:
            points: hand targets [T, 3] or [B, T, 3] (m, torso frame).
            q0: start configuration [5] or [B, 5] (default the rest pose).
            **kwargs: ``tol``, ``max_iter``, ``raise_on_failure`` ... of :func:`robot.ik.solve_path`.

        Returns:
            :class:`robot.ik.IKResult`: ``q`` [..., T, 5] and per-frame ``error`` / ``converged`` /
            ``out_of_reach`` / ``iterations``.

        Raises:
            UnreachableTargetError: NaN/Inf targets; with ``raise_on_failure=True`` (the default) also
                unreachable or unconverged frames.
        """
        return solve_path(self, points, q0=q0, **kwargs)

    def rest_pose(self, center: Tensor | tuple[float, float, float] | None = None) -> Tensor:
        """The pose [5] (rad) that starts every IK path and resolves its redundancy.

        The hand on ``center``, the joints as close to the middle of their ranges as that allows, RWristYaw 0
        (:func:`robot.ik.solve_rest_pose`, solved in float64). Cached per centre.

        Args:
            center: torso point [3] (m); default :data:`DEFAULT_CENTER`, the default drawing plane's centre.

        Raises:
            UnreachableTargetError: ``center`` is out of reach.
        """
        c = as_float_tensor(DEFAULT_CENTER if center is None else center, "center", torch.float64)
        if c.shape != (3,) or not torch.isfinite(c).all():
            raise ValueError(f"center must be a finite 3-vector, got {c.tolist()}")
        key = tuple(c.tolist())
        if key not in self._rest_poses:
            arm64 = self if self.dtype == torch.float64 else NaoRightArm(torch.float64, self.urdf_path)
            self._rest_poses[key] = solve_rest_pose(arm64, c).to(self.dtype)
        return self._rest_poses[key]

    def within_limits(self, q: Tensor, atol: float = 1e-9) -> Tensor:
        """Boolean [...]: every joint of ``q`` [..., 5] inside [lower, upper] (``atol`` rad of slack).

        Raises:
            ValueError: ``q`` has another last dimension or NaN/Inf (as :meth:`forward_kinematics`).
        """
        atol = check_real("atol", atol, low=0.0)
        q = self._check_q(q)
        return ((q >= self.lower - atol) & (q <= self.upper + atol)).all(dim=-1)

    def clamp(self, q: Tensor) -> Tensor:
        """``q`` [..., 5] with every joint clamped into its limits (``q`` checked as in :meth:`forward_kinematics`)."""
        q = self._check_q(q)
        return torch.maximum(torch.minimum(q, self.upper), self.lower)

    def reach(self, wrist_yaw: float = 0.0) -> tuple[float, float]:
        """(min, max) shoulder-to-hand distance (m) over the elbow's joint range.

        The two shoulder joints rotate about axes through the shoulder point, so this distance depends on
        RElbowYaw / RElbowRoll (and RWristYaw) only; a target outside the interval cannot be reached.

        Args:
            wrist_yaw: RWristYaw (rad) held fixed.
        """
        key = check_real("wrist_yaw", wrist_yaw)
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


def arm_or_default(arm: "NaoRightArm | None") -> "NaoRightArm":
    """``arm``, or :func:`default_arm` when it is None; anything else raises ``TypeError`` naming it."""
    return instance_or_default("arm", arm, NaoRightArm, default_arm)


@lru_cache(maxsize=4)
def default_arm(dtype: torch.dtype = torch.float64) -> NaoRightArm:
    """A shared :class:`NaoRightArm` from the packaged URDF (cached per dtype)."""
    return NaoRightArm(dtype=dtype)
