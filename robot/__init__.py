"""The Nao right arm: kinematics (pytorch-kinematics URDF), inverse kinematics, the drawing plane and
Perform(m), the motor modality's signal, and gesture regeneration (Sec. V-A, Algorithm 1 lines 4 and 22).

>>> import robot
>>> arm = robot.NaoRightArm()
>>> motor, res = robot.trajectory_to_motor(xy)        # image path [T, 2] / [B, T, 2] -> motor [.., T, 4]
>>> perf = robot.perform(res.q)                        # joint path -> hand path and image projection
>>> traj = robot.regenerate_visual(dxdy, duration_s=3)  # prototype's (dx, dy) -> timed JointTrajectory
"""

from .drawing import DrawingPlane, Performance, motor_signal, motor_to_joints, perform, trajectory_to_motor
from .ik import IKResult, UnreachableTargetError, solve_path
from .nao import (DEFAULT_CENTER, DEFAULT_SCALE, IMAGE_SIZE, MOTOR_JOINTS, REGION_HALF_PX, URDF_PATH, NaoRightArm,
                  default_arm)
from .plotting import plot_arm_pose_3d, plot_regenerated
from .regenerate import (JointTrajectory, integrate_displacements, regenerate_motor, regenerate_visual,
                         time_joint_trajectory)

__all__ = [
    "DEFAULT_CENTER", "DEFAULT_SCALE", "IMAGE_SIZE", "REGION_HALF_PX", "MOTOR_JOINTS", "URDF_PATH",
    "NaoRightArm", "DrawingPlane", "Performance", "IKResult", "UnreachableTargetError", "JointTrajectory",
    "default_arm", "solve_path", "motor_signal", "motor_to_joints", "perform",
    "trajectory_to_motor", "integrate_displacements", "time_joint_trajectory", "regenerate_visual",
    "regenerate_motor", "plot_regenerated", "plot_arm_pose_3d",
]
