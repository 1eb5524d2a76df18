"""IK benchmark: hand paths of 100 frames -> joint trajectories, frames per second on one core.

Compares robot.solve_path (batched damped least squares, warm-started frame to frame) with pytorch-kinematics'
own PseudoInverseIK run on the same paths in the same run (position only: orientation_weight=0,
rot_tolerance=4 > pi; same position tolerance; RWristYaw made a fixed joint so both solve the same 4-joint
problem; warm start = the previous frame's solution; clamp_to_limits=True instead of the default post-solve
limit refinement). Timings are the best of ``--repeats`` runs (the two solvers interleaved),
torch.set_num_threads(1).

    .venv/bin/python benchmarks/ik_bench.py [--repeats 3] [--paths 210] [--frames 100]
"""

from __future__ import annotations

import argparse
import math
import os
import platform
import time

import pytorch_kinematics as pk
import torch

import robot

TOL = 1e-6  # m, both solvers


def sign_paths(n_paths: int, n_frames: int, seed: int = 0) -> torch.Tensor:
    """Infinity / heart-like closed image paths (px) inside the drawing region, 100-240 px across."""
    g = torch.Generator().manual_seed(seed)
    t = torch.linspace(0, 2 * math.pi, n_frames, dtype=torch.float64)
    size = 50 + 70 * torch.rand(n_paths, 1, generator=g, dtype=torch.float64)  # half-width 50-120 px
    room_u = 160 - size
    room_v = 120 - 0.5 * size
    cu = (2 * torch.rand(n_paths, 1, generator=g, dtype=torch.float64) - 1) * room_u
    cv = (2 * torch.rand(n_paths, 1, generator=g, dtype=torch.float64) - 1) * room_v
    kind = torch.rand(n_paths, 1, generator=g) < 0.5
    u = torch.where(kind, size * torch.sin(t), size * torch.sin(t) ** 3)
    v = torch.where(kind, 0.5 * size * torch.sin(2 * t),
                    -0.5 * size * (0.8 * torch.cos(t) - 0.3 * torch.cos(2 * t) - 0.1 * torch.cos(3 * t)))
    return torch.stack([320 + cu + u, 240 + cv + v], dim=-1)


def pk_chain_fixed_wrist(arm: robot.NaoRightArm) -> pk.SerialChain:
    text = arm.urdf_path.read_text()
    text = text.replace('<joint name="RWristYaw" type="revolute">', '<joint name="RWristYaw" type="fixed">')
    return pk.build_serial_chain_from_urdf(text, "r_hand_point", "torso").to(dtype=arm.dtype)


def pk_solve_paths(chain: pk.SerialChain, points: torch.Tensor, q0: torch.Tensor, max_iter: int = 60):
    """PseudoInverseIK frame by frame, all paths batched, each warm-started from its previous solution."""
    n_paths, n_frames, _ = points.shape
    low, high = chain.get_joint_limits()
    limits = torch.tensor([low, high], dtype=chain.dtype).T
    ik = pk.PseudoInverseIK(chain, retry_configs=q0[:1].clone(), joint_limits=limits, pos_tolerance=TOL,
                            rot_tolerance=4.0, orientation_weight=0.0, max_iterations=max_iter,
                            early_stopping_any_converged=True, enforce_joint_limits=False,
                            clamp_to_limits=True)
    rot = torch.eye(3, dtype=chain.dtype).expand(n_paths, 3, 3)
    q = q0.clone()
    out = torch.empty(n_paths, n_frames, q0.shape[-1], dtype=chain.dtype)
    err = torch.empty(n_paths, n_frames, dtype=chain.dtype)
    iters = 0
    for t in range(n_frames):
        ik.initial_config = q[:, None, :].clone()  # one retry per problem: the previous solution
        ik.num_retries = 1
        sol = ik.solve(pk.Transform3d(rot=rot, pos=points[:, t], dtype=chain.dtype))
        q = sol.solutions[:, 0]
        out[:, t] = q
        err[:, t] = sol.err_pos[:, 0]
        iters += sol.iterations
    return out, err, iters


def best_times(fns, repeats: int):
    """Best wall time of each function, the functions interleaved run by run (fair under a varying load)."""
    best, values = [float("inf")] * len(fns), [None] * len(fns)
    for _ in range(repeats):
        for i, fn in enumerate(fns):
            t0 = time.perf_counter()
            values[i] = fn()
            best[i] = min(best[i], time.perf_counter() - t0)
    return best, values


def cpu_model() -> str:
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--paths", type=int, default=210)
    ap.add_argument("--frames", type=int, default=100)
    args = ap.parse_args()
    torch.set_num_threads(1)

    arm = robot.NaoRightArm(dtype=torch.float64)
    plane = robot.DrawingPlane()
    rest = arm.rest_pose()
    chain = pk_chain_fixed_wrist(arm)
    xy = sign_paths(args.paths, args.frames)
    pts = plane.to_torso(xy)
    q0_pk = rest[:4].expand(args.paths, 4).clone()

    rows = []
    for label, p in (("1 path", pts[:1]), (f"{args.paths} paths (batched)", pts)):
        n = p.shape[0] * p.shape[1]
        (t_ours, t_pk), (res, (q_pk, e_pk, it_pk)) = best_times(
            [lambda: robot.solve_path(arm, p, tol=TOL, raise_on_failure=False),
             lambda: pk_solve_paths(chain, p, q0_pk[: p.shape[0]])], args.repeats)
        # recompute pk's error with our FK (wrist held at 0) to compare like with like
        q_pk5 = torch.cat([q_pk, torch.zeros_like(q_pk[..., :1])], dim=-1)
        e_pk_fk = (arm.forward_kinematics(q_pk5) - p).norm(dim=-1)
        step_pk = (q_pk[:, 1:] - q_pk[:, :-1]).abs().amax(-1).max()
        rows.append((label, "robot.solve_path", n, t_ours, n / t_ours, float(res.converged.float().mean()),
                     res.max_error, res.max_joint_step, float(res.iterations.float().mean())))
        rows.append((label, "pk.PseudoInverseIK", n, t_pk, n / t_pk, float((e_pk_fk < TOL).float().mean()),
                     float(e_pk_fk.max()), float(step_pk), it_pk / p.shape[1]))

    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"machine: nproc={os.cpu_count()}  load1={load:.1f}  cpu={cpu_model()}  torch={torch.__version__}  "
          f"pytorch_kinematics={getattr(pk, '__version__', '0.10')}  threads={torch.get_num_threads()}")
    print(f"paths: {args.frames} frames each, default DrawingPlane, tol {TOL:g} m, best of {args.repeats}")
    hdr = f"{'case':<22} {'solver':<20} {'frames':>7} {'time s':>8} {'frames/s':>10} {'conv':>6} " \
          f"{'max err m':>10} {'max step':>9} {'it/frame':>8}"
    print(hdr)
    print("-" * len(hdr))
    for r in rows:
        print(f"{r[0]:<22} {r[1]:<20} {r[2]:>7d} {r[3]:>8.3f} {r[4]:>10.0f} {r[5]:>6.3f} {r[6]:>10.2e} "
              f"{r[7]:>9.4f} {r[8]:>8.2f}")
    for i in range(0, len(rows), 2):
        print(f"speed-up over pk.PseudoInverseIK, {rows[i][0]}: {rows[i][4] / rows[i + 1][4]:.1f}x")


if __name__ == "__main__":
    main()
