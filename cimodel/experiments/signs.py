"""Generator of the six hand-drawn signs of Scenario 1 (Section V, Fig. 5).

Six concepts -- Heart, Rectangle, Infinity, Tick, Arc, Eight -- with one perceptual variant for Rectangle and
Infinity and two for the others. The paper shows its variants only in Fig. 5 ("drawn from left to right or
from right to left"); the variants chosen here are:

=========  =======  ==================================================================================
sign       variant  how it is drawn (as seen on the image, v down)
=========  =======  ==================================================================================
Heart      1        from the top cusp, left lobe first (anticlockwise), down to the tip, up the right lobe
Heart      2        *another start*: from the bottom tip, same anticlockwise direction (right lobe first)
Rectangle  1        from the top-left corner, clockwise (right, down, left, up)
Infinity   1        from the centre crossing, up-right into the right loop first, then the left loop
Tick       1        left to right: short stroke down to the vertex, long stroke up to the right
Tick       2        *another direction*: right to left, the same shape traced backwards
Arc        1        left to right over the top (an arch)
Arc        2        *another direction*: right to left
Eight      1        from the top, going left first (the usual handwritten 8)
Eight      2        *another direction*: from the top, going right first
=========  =======  ==================================================================================

Counts (Section V-A, 210 in all): Heart 22 + 21, Rectangle 23, Infinity 20, Tick 21 + 21, Arc 21 + 21,
Eight 20 + 20, demonstrated by five subjects. Each virtual subject has its own scale (0.82-1.18), aspect and
shear of the handwriting, tilt, tempo, speed profile (the two-thirds power law ``v ~ curvature^-beta`` with a
subject's beta, slowing in bends and corners, with acceleration and deceleration at the ends), tremor (AR(1)
correlated noise of a subject's amplitude) and position offset; every demonstration adds its own small scale,
rotation, offset, tempo and low-frequency shape jitter, and the hand tracker adds white centroid noise
(levels in :class:`Noise`). Sampling is 30 Hz, T = 60-150 frames.

Trajectories are image pixels of a 640x480 frame (u right, v down), centred near (320, 240), and every point
lies within +-160 px horizontally and +-120 px vertically of the centre (the region the robot's drawing plane
maps to reachable space). A demonstration that would leave that box is shrunk about the frame centre
(``meta["shrink"] < 1``; rare with the default parameters).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Mapping

import numpy as np
import torch
from scipy.ndimage import gaussian_filter1d

from modalities import visual

from .data import Demonstration, ar1_noise

__all__ = [
    "SIGNS", "PAPER_COUNTS", "VARIANT_DESCRIPTIONS", "FRAME_SIZE", "FRAME_CENTER", "HALF_EXTENT", "FPS",
    "SubjectStyle", "Noise", "subject_styles", "canonical_path", "generate_signs", "attach_motor", "render_demo_video",
]

SIGNS: tuple[str, ...] = ("Heart", "Rectangle", "Infinity", "Tick", "Arc", "Eight")
PAPER_COUNTS: dict[tuple[str, str], int] = {
    ("Heart", "1"): 22, ("Heart", "2"): 21,
    ("Rectangle", "1"): 23,
    ("Infinity", "1"): 20,
    ("Tick", "1"): 21, ("Tick", "2"): 21,
    ("Arc", "1"): 21, ("Arc", "2"): 21,
    ("Eight", "1"): 20, ("Eight", "2"): 20,
}
VARIANT_DESCRIPTIONS: dict[tuple[str, str], str] = {
    ("Heart", "1"): "from the top cusp, left lobe first (anticlockwise)",
    ("Heart", "2"): "from the bottom tip, anticlockwise (right lobe first)",
    ("Rectangle", "1"): "from the top-left corner, clockwise",
    ("Infinity", "1"): "from the centre, right loop first (up-right)",
    ("Tick", "1"): "left to right",
    ("Tick", "2"): "right to left",
    ("Arc", "1"): "left to right over the top",
    ("Arc", "2"): "right to left over the top",
    ("Eight", "1"): "from the top, left first",
    ("Eight", "2"): "from the top, right first",
}
FRAME_SIZE: tuple[int, int] = (640, 480)          # (width, height) in pixels
FRAME_CENTER: tuple[float, float] = (320.0, 240.0)
HALF_EXTENT: tuple[float, float] = (160.0, 120.0)  # allowed |u - 320|, |v - 240|
FPS: float = 30.0

# Half width / half height in pixels of each sign at subject scale 1, and its nominal length in frames.
_HALF_SIZE: dict[str, tuple[float, float]] = {
    "Heart": (72.0, 66.0), "Rectangle": (82.0, 58.0), "Infinity": (108.0, 46.0),
    "Tick": (68.0, 56.0), "Arc": (82.0, 52.0), "Eight": (46.0, 74.0),
}
_BASE_FRAMES: dict[str, float] = {
    "Heart": 105.0, "Rectangle": 110.0, "Infinity": 108.0, "Tick": 72.0, "Arc": 74.0, "Eight": 110.0,
}
_T_MIN, _T_MAX = 60, 150
_N_DENSE = 1200
_MAX_VIDEO_BYTES = 4 * 2**30


def _unit_box(xy: np.ndarray) -> np.ndarray:
    """Centre a path on its bounding box and scale each axis to [-1, 1]."""
    lo, hi = xy.min(0), xy.max(0)
    return (xy - (lo + hi) / 2) / np.maximum((hi - lo) / 2, 1e-12)


def _polyline(points: list[tuple[float, float]], n: int) -> np.ndarray:
    """n points evenly spaced in arc length along a polyline."""
    p = np.asarray(points, dtype=np.float64)
    seg = np.linalg.norm(np.diff(p, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    t = np.linspace(0.0, s[-1], n)
    return np.stack([np.interp(t, s, p[:, 0]), np.interp(t, s, p[:, 1])], axis=1)


def canonical_path(sign: str, variant: str, n: int = _N_DENSE) -> np.ndarray:
    """The ideal path of a sign variant, ``[n, 2]`` in a unit box with **y up** (maths convention).

    The generator flips y to image coordinates; this function is the single definition of Fig. 5's shapes.
    """
    key = (sign, variant)
    if key not in VARIANT_DESCRIPTIONS:
        raise ValueError(f"unknown sign variant {key}; known: {sorted(VARIANT_DESCRIPTIONS)}")
    t = np.linspace(0.0, 2 * np.pi, n)
    if sign == "Heart":
        if variant == "2":
            t = t + np.pi                                     # start at the bottom tip
        x = -16 * np.sin(t) ** 3                              # minus: anticlockwise, left lobe first from the cusp
        y = 13 * np.cos(t) - 5 * np.cos(2 * t) - 2 * np.cos(3 * t) - np.cos(4 * t)
        xy = np.stack([x, y], 1)
    elif sign == "Rectangle":
        xy = _polyline([(-1, 1), (1, 1), (1, -1), (-1, -1), (-1, 1)], n)
    elif sign == "Infinity":
        xy = np.stack([np.sin(t), np.sin(t) * np.cos(t)], 1)  # lemniscate of Gerono, right loop first
    elif sign == "Tick":
        xy = _polyline([(-0.55, 0.1), (-0.15, -0.6), (0.75, 0.75)], n)
        if variant == "2":
            xy = xy[::-1]
    elif sign == "Arc":
        th = np.linspace(np.pi, 0.0, n)
        xy = np.stack([np.cos(th), np.sin(th)], 1)
        if variant == "2":
            xy = xy[::-1]
    elif sign == "Eight":
        direction = -1.0 if variant == "1" else 1.0
        xy = np.stack([direction * np.sin(2 * t), np.cos(t)], 1)
    else:  # pragma: no cover - guarded above
        raise ValueError(sign)
    return _unit_box(xy)


@dataclass(frozen=True)
class SubjectStyle:
    """A virtual subject's drawing habits (see the module docstring)."""

    name: str
    scale: float
    aspect: float
    shear: float
    tilt_deg: float
    tempo: float
    beta: float
    tremor_px: float
    offset_px: tuple[float, float]


def subject_styles(n_subjects: int = 5, seed: int = 0) -> list[SubjectStyle]:
    """Deterministic styles of ``n_subjects`` virtual subjects.

    Scales are spread evenly over [0.82, 1.18] (then shuffled) so that subjects clearly differ in size, as the
    paper's scale-variant visual features make them do (Section V-A1).
    """
    if n_subjects < 1:
        raise ValueError(f"n_subjects must be >= 1, got {n_subjects}")
    rng = np.random.default_rng(np.random.SeedSequence([seed, 0x5157]))
    scales = np.linspace(0.82, 1.18, n_subjects) if n_subjects > 1 else np.array([1.0])
    scales = scales[rng.permutation(n_subjects)]
    styles = []
    for i in range(n_subjects):
        styles.append(SubjectStyle(
            name=f"subject{i + 1}",
            scale=float(scales[i]),
            aspect=float(rng.uniform(0.92, 1.08)),
            shear=float(rng.uniform(-0.08, 0.08)),
            tilt_deg=float(rng.uniform(-4.0, 4.0)),
            tempo=float(rng.uniform(0.88, 1.18)),
            beta=float(rng.uniform(0.2, 0.4)),
            tremor_px=float(rng.uniform(0.8, 2.8)),
            offset_px=(float(rng.uniform(-10, 10)), float(rng.uniform(-8, 8))),
        ))
    return styles


def _ar1(rng: np.random.Generator, T: int, std: float, phi: float = 0.85) -> np.ndarray:
    """[T, 2] stationary AR(1) noise (correlated tremor) of standard deviation ``std``."""
    return ar1_noise(rng, T, std, 2, phi)


def _time_sample(path: np.ndarray, T: int, beta: float, rng: np.random.Generator) -> np.ndarray:
    """Sample ``T`` frames along a dense pixel path with a non-uniform speed profile.

    Speed follows the two-thirds power law ``v ~ (kappa + kappa0)^-beta`` (slow in bends and corners),
    times a bell envelope (acceleration at the start, deceleration at the end) and a slow random modulation.
    """
    seg = np.linalg.norm(np.diff(path, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    L = s[-1]
    ds = L / (len(path) - 1)
    # Resample by arc length, then curvature of the lightly smoothed path.
    su = np.linspace(0.0, L, len(path))
    p = np.stack([np.interp(su, s, path[:, 0]), np.interp(su, s, path[:, 1])], 1)
    p_s = gaussian_filter1d(p, sigma=4, axis=0, mode="nearest")
    d1 = np.gradient(p_s, ds, axis=0)
    d2 = np.gradient(d1, ds, axis=0)
    kappa = np.abs(d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0]) / np.maximum(np.linalg.norm(d1, axis=1) ** 3, 1e-9)
    kappa0 = 1.0 / (0.6 * L / (2 * np.pi))
    u = su / L
    envelope = np.clip(np.sin(np.pi * u), 0.0, 1.0) ** 0.6 + 0.12
    phase = rng.uniform(0, 2 * np.pi)
    modulation = 1.0 + 0.12 * np.sin(2 * np.pi * rng.uniform(0.7, 1.6) * u + phase)
    v = (kappa + kappa0) ** (-beta) * envelope * modulation
    v = gaussian_filter1d(v, sigma=6, mode="nearest")
    dt = np.diff(su) / (0.5 * (v[1:] + v[:-1]))
    t = np.concatenate([[0.0], np.cumsum(dt)])
    t *= (T - 1) / t[-1]
    frames = np.arange(T, dtype=np.float64)
    return np.stack([np.interp(frames, t, p[:, 0]), np.interp(frames, t, p[:, 1])], 1)


@dataclass(frozen=True)
class Noise:
    """How sloppy the demonstrations are (all scale the per-demonstration randomness).

    shape_jitter: amplitude of the low-frequency shape deformation, in units of the sign's half size.
    tremor_scale: multiplies each subject's AR(1) tremor amplitude (pixels).
    tracker_noise_px: white noise of the hand tracker's centroid (pixels, per frame).
    """

    shape_jitter: float = 0.1
    tremor_scale: float = 1.0
    tracker_noise_px: float = 2.5


def _one_demo(sign: str, variant: str, style: SubjectStyle, rng: np.random.Generator,
              noise: Noise) -> tuple[np.ndarray, float]:
    base = canonical_path(sign, variant)
    n = len(base)
    u = np.linspace(0.0, 1.0, n)
    # Per-demonstration low-frequency shape jitter (a few sinusoids along the path), in unit-box units.
    jitter = np.zeros_like(base)
    for k in (1, 2, 3):
        amp = rng.normal(0.0, noise.shape_jitter / k, size=2)
        jitter += amp * np.sin(2 * np.pi * k * u[:, None] + rng.uniform(0, 2 * np.pi, size=2))
    xy = base + jitter
    # Subject's handwriting: aspect and shear.
    xy = xy @ np.array([[style.aspect, 0.0], [style.shear, 1.0 / style.aspect]])
    hw, hh = _HALF_SIZE[sign]
    scale = style.scale * rng.uniform(0.95, 1.05)
    xy = xy * np.array([hw, hh]) * scale
    ang = np.deg2rad(style.tilt_deg + rng.uniform(-3.0, 3.0))
    c, s_ = np.cos(ang), np.sin(ang)
    xy = xy @ np.array([[c, s_], [-s_, c]])
    xy[:, 1] = -xy[:, 1]                                    # y up -> image v down
    T = int(np.clip(round(_BASE_FRAMES[sign] * style.tempo * rng.uniform(0.92, 1.08)), _T_MIN, _T_MAX))
    traj = _time_sample(xy, T, style.beta, rng)
    traj = traj + _ar1(rng, T, style.tremor_px * noise.tremor_scale)
    traj = traj + rng.normal(0.0, 1.0, size=traj.shape) * noise.tracker_noise_px
    offset = np.array(style.offset_px) + rng.uniform(-6.0, 6.0, size=2)
    traj = traj + offset
    # Guard: shrink about the frame centre so every point lies inside the drawing region.
    limit = np.array(HALF_EXTENT)
    need = np.max(np.abs(traj) / limit)
    shrink = 1.0 if need <= 1.0 else float(0.999 / need)
    traj = traj * shrink + np.array(FRAME_CENTER)
    return traj, shrink


def generate_signs(
    counts: Mapping[tuple[str, str], int] | None = None,
    n_subjects: int = 5,
    seed: int = 0,
    with_motor: bool = False,
    render_video: bool = False,
    shuffle: bool = False,
    noise: Noise | None = None,
) -> list[Demonstration]:
    """Generate the demonstrations of Scenario 1 (Section V-A; 210 by default).

    Args:
        counts: demonstrations per ``(sign, variant)``; default :data:`PAPER_COUNTS`. A count may be 0.
        n_subjects: virtual subjects; each variant's demonstrations are dealt to them in turn.
        seed: everything is a deterministic function of ``seed`` (and of the counts / number of subjects).
        with_motor: fill ``.motor`` ([T, 4] joint angles) through the robot's inverse kinematics
            (:func:`attach_motor`).
        render_video: fill ``.frames`` with ``modalities.visual.render_trajectory_video`` ([T, 480, 640, 3]
            uint8, about 92 MB per 100-frame demonstration; more than 4 GiB in all is refused -- use
            :func:`render_demo_video` one demonstration at a time).
        shuffle: return in a seeded random order instead of grouped by sign, variant, subject.
        noise: shape jitter, tremor and tracker-noise levels (:class:`Noise`; default ``Noise()``).

    Returns:
        Demonstrations with ``trajectory`` [T, 2] (pixels), ``timestamps_ms`` [T] (30 Hz) and
        ``meta`` = {rep, variant_description, shrink, fps, seed}.
    """
    counts = dict(PAPER_COUNTS if counts is None else counts)
    noise = Noise() if noise is None else noise
    if min(noise.shape_jitter, noise.tremor_scale, noise.tracker_noise_px) < 0:
        raise ValueError(f"noise levels must be >= 0, got {noise}")
    for key, c in counts.items():
        if key not in VARIANT_DESCRIPTIONS:
            raise ValueError(f"unknown sign variant {key}; known: {sorted(VARIANT_DESCRIPTIONS)}")
        if int(c) != c or c < 0:
            raise ValueError(f"count for {key} must be a non-negative integer, got {c}")
    styles = subject_styles(n_subjects, seed)
    demos: list[Demonstration] = []
    keys = [k for k in VARIANT_DESCRIPTIONS if k in counts]
    for key in keys:
        sign, variant = key
        si, vi = SIGNS.index(sign), int(variant)
        for rep in range(int(counts[key])):
            style = styles[(rep + si) % n_subjects]
            rng = np.random.default_rng(np.random.SeedSequence([seed, si, vi, rep]))
            traj, shrink = _one_demo(sign, variant, style, rng, noise)
            demos.append(Demonstration(
                concept=sign, variant=variant, subject=style.name, trajectory=traj,
                timestamps_ms=np.arange(len(traj), dtype=np.float64) * (1000.0 / FPS),
                meta={"rep": rep, "variant_description": VARIANT_DESCRIPTIONS[key], "shrink": shrink, "fps": FPS,
                      "seed": seed},
            ))
    if shuffle:
        order = np.random.default_rng(np.random.SeedSequence([seed, 0xD0])).permutation(len(demos))
        demos = [demos[i] for i in order]
    if with_motor:
        attach_motor(demos)
    if render_video:
        n_bytes = sum(len(d.trajectory) for d in demos) * FRAME_SIZE[0] * FRAME_SIZE[1] * 3
        if n_bytes > _MAX_VIDEO_BYTES:
            raise ValueError(f"render_video would hold {n_bytes / 2**30:.1f} GiB of frames (limit "
                             f"{_MAX_VIDEO_BYTES / 2**30:.0f} GiB); render fewer demonstrations or call "
                             "render_demo_video(demo) one at a time")
        for d in demos:
            d.frames = render_demo_video(d)
    return demos


def _robot_trajectory_to_motor() -> Callable:
    """``robot.trajectory_to_motor``, imported on first use."""
    import robot  # lazy: robot loads pytorch-kinematics and the Nao URDF (about a second); only motor data needs it

    return robot.trajectory_to_motor


def attach_motor(demos: list[Demonstration], batch_size: int = 64) -> list[Demonstration]:
    """Fill each demonstration's ``.motor`` [T, 4] from its trajectory through ``robot.trajectory_to_motor``.

    Trajectories are batched: each is padded to the batch's longest by holding its last point (the arm stays
    still), the batch goes through the IK in one call and each result is cut back to its own length. The IK
    is warm-started frame to frame, so the held frames after the end do not change the frames before it.
    """
    fn = _robot_trajectory_to_motor()
    todo = [d for d in demos if d.trajectory is not None]
    if len(todo) != len(demos):
        raise ValueError("attach_motor needs a trajectory on every demonstration")
    order = sorted(range(len(todo)), key=lambda i: len(todo[i].trajectory))
    for start in range(0, len(order), batch_size):
        chunk = [todo[i] for i in order[start:start + batch_size]]
        T = max(len(d.trajectory) for d in chunk)
        xy = np.stack([np.concatenate([d.trajectory, np.repeat(d.trajectory[-1:], T - len(d.trajectory), 0)])
                       for d in chunk])
        motor, _ = fn(torch.as_tensor(xy, dtype=torch.float64))
        motor = motor.detach().cpu().numpy() if hasattr(motor, "detach") else np.asarray(motor)
        if motor.shape[:2] != xy.shape[:2] or motor.shape[-1] != 4:
            raise ValueError(f"robot.trajectory_to_motor returned shape {motor.shape}, expected {xy.shape[:2] + (4,)}")
        if not np.all(np.isfinite(motor)):
            raise ValueError("robot.trajectory_to_motor returned non-finite joint angles")
        for d, m in zip(chunk, motor):
            d.motor = np.asarray(m[: len(d.trajectory)], dtype=np.float64)
    return demos


def render_demo_video(demo: Demonstration, **kwargs):
    """Render a demonstration's trajectory as video frames with ``modalities.visual.render_trajectory_video``."""
    if demo.trajectory is None:
        raise ValueError("render_demo_video needs a demonstration with a trajectory")
    return visual.render_trajectory_video(demo.trajectory, **kwargs)
