"""The paper's figures for our runs (PNG, matplotlib Agg). Each function saves one file and returns its path.

Conventions: a title says what is averaged ("mean of 5 folds") and which fold a single-fold figure shows;
error bars are the standard deviation over folds (ddof 1, as the report's ``±``); every line style and
marker is in a legend.
"""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402
from matplotlib.lines import Line2D  # noqa: E402

from cimodel.config import RECALL_MODES  # noqa: E402
from cimodel.distance import symmetric_distance_matrix  # noqa: E402

from .fusion_runs import FusionResult  # noqa: E402
from .protocol import ExperimentResult  # noqa: E402

__all__ = [
    "smooth", "fold_std", "plot_reward", "plot_memory_load", "plot_regenerated_visual", "plot_regenerated_motor",
    "plot_proto_symbol_space", "plot_confusion", "plot_hmm_types", "plot_fusion", "classical_mds",
    "place_labels", "REWARD_MEANINGS",
]

REWARD_MEANINGS = {
    "first reinforcement": "first reinforcement: the teacher's answer to the first concept performed (+1 right, -1 wrong)",
    "score": "score (Sec. VI-A): +1 when the demonstration is recognised as its concept before it is learnt, else -1",
}
"""What the y axis of a learning curve means (written under the figure)."""


def smooth(values: Sequence[float], window: int = 10) -> np.ndarray:
    """Moving average over ``window`` (the paper smooths rewards over 10 demonstrations)."""
    v = np.asarray(values, dtype=float)
    if len(v) == 0:
        return v
    w = max(1, min(window, len(v)))
    c = np.cumsum(np.insert(v, 0, 0.0))
    out = np.empty_like(v)
    for i in range(len(v)):
        lo = max(0, i - w + 1)
        out[i] = (c[i + 1] - c[lo]) / (i + 1 - lo)
    return out


def fold_std(values: Sequence[float]) -> float:
    """Standard deviation over folds (ddof 1; 0 for one fold)."""
    v = np.asarray(values, dtype=float)
    return float(v.std(ddof=1)) if len(v) > 1 else 0.0


def _mean_curves(curves: Sequence[Sequence[float]]) -> np.ndarray:
    n = min(len(c) for c in curves)
    return np.mean([np.asarray(c[:n], dtype=float) for c in curves], axis=0)


def _folds_text(exp: ExperimentResult) -> str:
    return f"mean of {len(exp.folds)} folds" if len(exp.folds) > 1 else "1 fold"


def _save(fig, path: str | Path) -> str:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return str(path)


def plot_reward(exp: ExperimentResult, path: str | Path, window: int = 10, ylabel: str = "first reinforcement") -> str:
    """Figs. 6(a)/7(a)/9(a)/11(a): mean first reward (or score) over demonstrations, smoothed, with and without
    conceptual prototypes. ``ylabel`` is ``"first reinforcement"`` or ``"score"`` (defined under the plot)."""
    fig, ax = plt.subplots(figsize=(6.4, 3.9))
    has_no_cp = exp.folds[0].first_rewards_no_cp is not None
    ax.plot(smooth(_mean_curves([f.first_rewards for f in exp.folds]), window),
            label="with conceptual prototypes (RBCIL)" if has_no_cp else "EBCIL", color="C0")
    if has_no_cp:
        ax.plot(smooth(_mean_curves([f.first_rewards_no_cp for f in exp.folds]), window),
                label="without conceptual prototypes", color="C3", ls="--")
    ax.set_xlabel("training demonstration")
    ax.set_ylabel(f"{ylabel} (smoothed over {window})")
    ax.set_ylim(-1.05, 1.05)
    ax.axhline(0, color="0.8", lw=0.8)
    ax.set_title(f"{exp.name}: learning curve ({_folds_text(exp)})", fontsize=10)
    ax.legend(loc="lower right", fontsize=8)
    meaning = REWARD_MEANINGS.get(ylabel)
    if meaning:
        fig.text(0.5, -0.01, meaning, ha="center", va="top", fontsize=7.5, color="0.25")
    return _save(fig, path)


def plot_memory_load(exp: ExperimentResult, path: str | Path, window: int = 10) -> str:
    """Figs. 6(b)/7(b)/9(b)/11(b): sizes of the working and long-term memories during learning."""
    fig, ax = plt.subplots(figsize=(6.4, 3.7))
    ax.plot(smooth(_mean_curves([f.ltm_sizes for f in exp.folds]), window), label="LTM (prototypes)")
    ax.plot(smooth(_mean_curves([f.wm_sizes for f in exp.folds]), window), label="WM (exemplars)")
    ax.set_xlabel("training demonstration")
    ax.set_ylabel(f"number of HMMs (smoothed over {window})")
    ax.set_title(f"{exp.name}: memory load ({_folds_text(exp)})", fontsize=10)
    ax.legend(fontsize=8)
    return _save(fig, path)


def _integrate(dxdy: torch.Tensor) -> np.ndarray:
    d = dxdy.detach().cpu().numpy()
    return np.vstack([np.zeros((1, 2)), np.cumsum(d, axis=0)])


def _mean_length(sequences: Sequence[torch.Tensor]) -> int:
    return max(2, int(round(np.mean([len(s) for s in sequences]))))


def plot_regenerated_visual(exp: ExperimentResult, path: str | Path, fold: int = 1, n_samples: int = 3) -> str:
    """Fig. 6(c): each perceptual prototype's regenerated trajectory (solid) over some of its training
    demonstrations (dashed); red circles mark the start. The regeneration is the prototype's generalised
    trajectory with the state means joined smoothly (``generalized_trajectory(interpolate=True)``) at the
    demonstrations' mean length; visual prototypes encode {dx, dy}, so paths are integrated (y up)."""
    fold = min(fold, len(exp.folds) - 1)
    fr = exp.folds[fold]
    protos = sorted(fr.learner.memory.ltm.perceptual(), key=lambda p: (str(fr.concept_labels.get(p.concept)), p.id))
    n = max(1, len(protos))
    cols = min(6, n)
    rows = int(np.ceil(n / cols))
    fig, axes = plt.subplots(rows, cols, figsize=(2.3 * cols, 2.35 * rows + 0.7), squeeze=False)
    for ax in axes.flat:
        ax.axis("off")
    for ax, p in zip(axes.flat, protos):
        gen = _integrate(p.model.generalized_trajectory(_mean_length(p.sequences), interpolate=True))
        for s in p.sequences[:n_samples]:
            tr = _integrate(s)
            ax.plot(tr[:, 0], -tr[:, 1], "--", color="0.6", lw=0.8)
        ax.plot(gen[:, 0], -gen[:, 1], "-", color="C0", lw=1.8)
        ax.plot(gen[0, 0], -gen[0, 1], "o", mfc="none", mec="red", ms=7)
        ax.set_title(f"{fr.concept_labels.get(p.concept)}\nprototype {p.id}, {len(p.sequences)} demos", fontsize=8)
        ax.set_aspect("equal", adjustable="datalim")
        ax.axis("on")
        ax.set_xticks([])
        ax.set_yticks([])
    handles = [Line2D([], [], color="C0", lw=1.8, label="regenerated (generalised trajectory of the prototype)"),
               Line2D([], [], color="0.6", ls="--", lw=0.8, label=f"training demonstrations (first {n_samples})"),
               Line2D([], [], ls="none", marker="o", mfc="none", mec="red", ms=7, label="start")]
    fig.legend(handles=handles, loc="lower center", ncol=3, fontsize=8, frameon=False, bbox_to_anchor=(0.5, 0.0))
    fig.suptitle(f"{exp.name}: perceptual prototypes of fold {fold + 1}, regenerated trajectories", fontsize=10)
    fig.tight_layout(rect=(0, 0.06, 1, 0.97))
    return _save(fig, path)


def plot_regenerated_motor(exp: ExperimentResult, path: str | Path, fold: int = 0, joint_names: Sequence[str] = (
        "RShoulderPitch", "RShoulderRoll", "RElbowYaw", "RElbowRoll")) -> str:
    """Fig. 11(d)-like: each concept's regenerated joint trajectory (solid) over the training demonstrations of
    the prototype that regenerates it (dashed). The regeneration is Sec. IV-D's (the concept's largest
    perceptual prototype, else its stored motor program a_y), the prototype's generalised trajectory with its
    state means joined smoothly (``interpolate=True``) so that the arm does not jump between states."""
    fold = min(fold, len(exp.folds) - 1)
    fr = exp.folds[fold]
    learner = fr.learner
    concepts = sorted(learner.memory.concepts, key=lambda c: str(fr.concept_labels.get(c)))
    fig, axes = plt.subplots(len(concepts), 1, figsize=(7.2, 1.95 * len(concepts) + 0.8), squeeze=False, sharex=True)
    n_joints = 0
    for ax, c in zip(axes[:, 0], concepts):
        reg = learner.regenerate(c)
        traj = reg.trajectory.detach().cpu().numpy()
        if reg.model is not None:  # the prototype that regenerated the action: smooth its generalised trajectory
            proto = learner.memory.ltm[reg.model.id]
            traj = proto.model.generalized_trajectory(len(traj), interpolate=True).detach().cpu().numpy()
            for s in proto.sequences[:3]:
                for j in range(s.shape[1]):
                    ax.plot(s[:, j].numpy(), "--", color=f"C{j}", lw=0.7, alpha=0.6)
        n_joints = max(n_joints, traj.shape[1])
        for j in range(traj.shape[1]):
            ax.plot(traj[:, j], color=f"C{j}", lw=1.6)
        source = "perceptual prototype" if reg.model is not None else "stored motor program a_y"
        ax.set_title(f"{fr.concept_labels.get(c)}: regenerated from its {source}", fontsize=8)
        ax.set_ylabel("rad")
    axes[-1, 0].set_xlabel("frame")
    handles = [Line2D([], [], color=f"C{j}", lw=1.6, label=joint_names[j] if j < len(joint_names) else f"joint {j}")
               for j in range(n_joints)]
    handles += [Line2D([], [], color="0.3", lw=1.6, label="regenerated"),
                Line2D([], [], color="0.3", ls="--", lw=0.7, label="training demonstrations (first 3)")]
    fig.suptitle(f"{exp.name}: regenerated actions, fold {fold + 1}", fontsize=10)
    fig.tight_layout(rect=(0, 0.07, 1, 0.98))
    fig.legend(handles=handles, loc="lower center", ncol=3, fontsize=7.5, frameon=False, bbox_to_anchor=(0.5, 0.0))
    return _save(fig, path)


def classical_mds(d: np.ndarray, dims: int = 2) -> np.ndarray:
    """Classical (Torgerson) multidimensional scaling of a symmetric distance matrix."""
    d = np.asarray(d, dtype=float)
    n = len(d)
    if n == 1:
        return np.zeros((1, dims))
    j = np.eye(n) - np.ones((n, n)) / n
    b = -0.5 * j @ (d ** 2) @ j
    w, v = np.linalg.eigh(b)
    idx = np.argsort(w)[::-1][:dims]
    return v[:, idx] * np.sqrt(np.clip(w[idx], 0, None))


def place_labels(ax, xy: np.ndarray, texts: Sequence[str], fontsize: float = 7, colors: Sequence | None = None) -> list:
    """Annotate points with labels that overlap neither each other nor the points: each label takes the first
    free spot on rings of growing radius around its point (a thin line joins a label placed far away).

    Returns the text artists.
    """
    fig = ax.figure
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    pts = ax.transData.transform(np.asarray(xy, dtype=float))
    taken = [(x - 4, y - 4, x + 4, y + 4) for x, y in pts]  # the markers, in pixels
    out = []
    for i, ((px, py), text) in enumerate(zip(pts, texts)):
        t = ax.annotate(text, xy=tuple(xy[i]), xytext=(0, 0), textcoords="offset points", fontsize=fontsize,
                        color=None if colors is None else colors[i])
        bb = t.get_window_extent(renderer)
        w, h = bb.width, bb.height
        best = None
        for radius in (6, 12, 20, 30, 42, 56, 72, 90):
            for ang in np.linspace(0, 2 * np.pi, 16, endpoint=False):
                cx, cy = px + radius * np.cos(ang), py + radius * np.sin(ang)
                x0 = cx if np.cos(ang) >= -1e-9 else cx - w  # the label grows away from its point
                y0 = cy if np.sin(ang) >= -1e-9 else cy - h
                box = (x0, y0, x0 + w, y0 + h)
                if not any(box[0] < b[2] and b[0] < box[2] and box[1] < b[3] and b[1] < box[3] for b in taken):
                    best = box
                    break
            if best is not None:
                break
        if best is None:  # crowded beyond every ring: the first ring position
            best = (px + 6, py + 6, px + 6 + w, py + 6 + h)
        taken.append(best)
        dpi_scale = 72.0 / fig.dpi  # pixels -> points
        t.set_position(((best[0] - px) * dpi_scale, (best[1] - py) * dpi_scale))
        t.set_ha("left")
        t.set_va("bottom")
        edge = (float(np.clip(px, best[0], best[2])) - px, float(np.clip(py, best[1], best[3])) - py)
        if np.hypot(*edge) > 16:  # far from its point: a thin leader line to the label's nearest edge
            ax.annotate("", xy=tuple(xy[i]), xytext=(edge[0] * dpi_scale, edge[1] * dpi_scale),
                        textcoords="offset points", arrowprops=dict(arrowstyle="-", lw=0.5, color="0.6",
                                                                    shrinkA=1, shrinkB=4))
        out.append(t)
    return out


def plot_proto_symbol_space(exp: ExperimentResult, path: str | Path, fold: int = 0, seed: int = 0) -> str:
    """Figs. 6(d)/7(c)/9(c)/11(c): the proto-symbol space, MDS of eq. 19 distances among perceptual prototypes."""
    fold = min(fold, len(exp.folds) - 1)
    fr = exp.folds[fold]
    protos = sorted(fr.learner.memory.ltm.perceptual(), key=lambda p: p.id)
    fig, ax = plt.subplots(figsize=(5.6, 4.6))
    if len(protos) >= 2:
        T = int(np.mean([len(s) for p in protos for s in p.sequences]))
        d = symmetric_distance_matrix([p.model for p in protos], n_samples=5, length=T,
                                      generator=torch.Generator().manual_seed(seed)).numpy()
        xy = classical_mds(np.sqrt(np.clip(d, 0, None)))
        names = exp.concept_names
        labels = [fr.concept_labels.get(p.concept) for p in protos]
        colors = [f"C{names.index(lab) % 10 if lab in names else 0}" for lab in labels]
        ax.scatter(xy[:, 0], xy[:, 1], c=colors, s=40, zorder=3)
        span = np.ptp(xy, axis=0).max() if len(xy) > 1 else 1.0
        ax.set_xlim(xy[:, 0].min() - 0.25 * span, xy[:, 0].max() + 0.25 * span)
        ax.set_ylim(xy[:, 1].min() - 0.2 * span, xy[:, 1].max() + 0.2 * span)
        place_labels(ax, xy, [str(lab) for lab in labels], colors=colors)
    ax.set_title(f"{exp.name}: proto-symbol space, perceptual prototypes of fold {fold + 1}", fontsize=9)
    ax.set_xlabel("MDS 1 (sqrt of eq. 19 distance)")
    ax.set_ylabel("MDS 2")
    return _save(fig, path)


def plot_confusion(exp: ExperimentResult, path: str | Path) -> str:
    """Figs. 6(e)/7(d)/9(d): the row-normalised confusion matrix averaged over the folds (colour and the upper
    number), with the test demonstrations of each cell summed over the folds (the lower number)."""
    names = exp.concept_names
    mats, counts = [], []
    for f in exp.folds:
        c = f.confusion[: len(names), : len(names)]  # the concept names' rows / columns (not "no concept")
        counts.append(c)
        mats.append(c / np.clip(c.sum(1, keepdims=True), 1, None))
    m, total = np.mean(mats, axis=0), np.sum(counts, axis=0)
    size = max(4.8, 0.62 * len(names) + 2.2)
    fig, ax = plt.subplots(figsize=(size, size * 0.88))
    im = ax.imshow(m, cmap="Blues", vmin=0, vmax=1)
    for i in range(len(names)):
        for j in range(len(names)):
            if total[i, j] == 0 and i != j:
                continue
            ax.text(j, i, f"{m[i, j]:.2f}\n{int(total[i, j])}", ha="center", va="center", fontsize=6.5,
                    color="white" if m[i, j] > 0.5 else "black")
    ax.set_xticks(range(len(names)), names, rotation=45, ha="right", fontsize=8)
    ax.set_yticks(range(len(names)), names, fontsize=8)
    ax.set_xlabel("recognised")
    ax.set_ylabel("true")
    fig.colorbar(im, ax=ax, fraction=0.046, label="share of the row (mean over folds)")
    n_none = int(sum(f.confusion[: len(names), len(names):].sum() for f in exp.folds))
    none = f"; {n_none} recognised as no concept" if n_none else ""
    ax.set_title(f"{exp.name}: confusion, {_folds_text(exp)}\n(upper: row share; lower: count over all folds{none})",
                 fontsize=8.5)
    return _save(fig, path)


def _bars(ax, groups: Sequence[str], series: Sequence[tuple[str, Sequence[float], Sequence[float]]], ylabel: str,
          title: str, ylim: tuple[float, float] | None = None) -> None:
    """Grouped bars with fold-std error bars; ``series`` = (label, means per group, stds per group)."""
    w = 0.8 / max(1, len(series))
    x = np.arange(len(groups))
    for k, (label, means, stds) in enumerate(series):
        ax.bar(x + (k - (len(series) - 1) / 2) * w, means, w, yerr=stds, capsize=2.5, label=label, color=f"C{k}",
               error_kw=dict(lw=0.8))
    ax.set_xticks(x, groups, fontsize=8)
    ax.set_ylabel(ylabel)
    if ylim:
        ax.set_ylim(*ylim)
    ax.set_title(title, fontsize=9)


def plot_hmm_types(exps: Sequence[ExperimentResult], path: str | Path,
                   names: Sequence[str] | None = None) -> str:
    """Fig. 8: (a) accuracy by the HMMs used for recognition, (b) their number, (c) the headline (each fold's
    :attr:`~.protocol.FoldResult.recall`, the learners' ``config.recall``) against the batch baselines, for every
    experiment given (Scenario 1's modalities and Scenario 2; ``names`` for the legend). Bars: mean over
    folds; error bars: std."""
    names = list(names) if names is not None else [e.name for e in exps]
    modes = [m for m in RECALL_MODES if m in exps[0].folds[0].accuracy]  # the paper's order, whatever the headline
    bases = [b for b in exps[0].folds[0].baselines if all(b in e.folds[0].baselines for e in exps)]
    fig, axes = plt.subplots(1, 3 if bases else 2, figsize=(14 if bases else 9.5, 4.1))
    mode_names = [m.replace("+", "\n+ ") for m in modes]

    def stat(e: ExperimentResult, get) -> tuple[float, float]:
        v = [get(f) for f in e.folds]
        return float(np.mean(v)), fold_std(v)

    acc = [(n, *zip(*[stat(e, lambda f, m=m: f.accuracy[m]) for m in modes])) for n, e in zip(names, exps)]
    _bars(axes[0], mode_names, acc, "test accuracy", "(a) accuracy by the HMMs recognising", (0, 1.08))
    nm = [(n, *zip(*[stat(e, lambda f, m=m: f.n_models[m]) for m in modes])) for n, e in zip(names, exps)]
    _bars(axes[1], mode_names, nm, "number of HMMs", "(b) number of HMMs")
    if bases:
        groups = ["incremental\n(RBCIL / EBCIL)"] + [b.replace("batch_", "batch\n") for b in bases]
        vals = [(n, *zip(*([stat(e, lambda f: f.accuracy[f.recall])] +
                           [stat(e, lambda f, b=b: f.baselines[b]) for b in bases]))) for n, e in zip(names, exps)]
        _bars(axes[2], groups, vals, "test accuracy", "(c) against batch training (Sec. V-A3)", (0, 1.08))
    handles, labels = axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=len(exps), fontsize=8, frameon=False,
               bbox_to_anchor=(0.5, -0.02))
    n = {len(e.folds) for e in exps}
    fig.suptitle(f"Fig. 8: recognition by HMM type and against batch training (mean of {max(n)} folds; "
                 "error bars: std over folds)", fontsize=10)
    fig.tight_layout(rect=(0, 0.07, 1, 0.95))
    return _save(fig, path)


def plot_fusion(fusion: FusionResult, path: str | Path) -> str:
    """Fig. 10: (a) accuracy per modality combination, (b) eq. 26 confidence; mean over folds, error bars std.
    For a combination of several modalities a diamond marks the mean of its modalities' own confidences: eq. 26
    divides by L, so a fused confidence is at least that mean (the rival's max over a sum is at most the sum of
    the maxima) but can be below its best modality."""
    keys = ["+".join(c) for c in fusion.combos]
    fig, axes = plt.subplots(1, 2, figsize=(11.5, 4.2))
    x = np.arange(len(keys))
    acc = [np.mean(fusion.accuracy[k]) for k in keys]
    acc_err = [fold_std(fusion.accuracy[k]) for k in keys]
    axes[0].bar(x, acc, yerr=acc_err, capsize=3, color="C0")
    for i, (v, e) in enumerate(zip(acc, acc_err)):  # the value above its error bar
        axes[0].text(i, v + e + 0.015, f"{v:.3f}", ha="center", va="bottom", fontsize=7)
    axes[0].set_ylim(0, 1.15)
    axes[0].set_ylabel("test accuracy")
    axes[0].set_title("(a) recognition rate (eqs. 24-25)", fontsize=9)
    conf = {k: np.mean(fusion.confidence[k]) for k in keys}
    conf_err = [fold_std(fusion.confidence[k]) for k in keys]
    axes[1].bar(x, [conf[k] for k in keys], yerr=conf_err, capsize=3, color="C2", label="eq. 26 confidence")
    singles = [(i, np.mean([conf[m] for m in c])) for i, c in enumerate(fusion.combos)
               if len(c) > 1 and all(m in conf for m in c)]
    top = max([conf[k] + e for k, e in zip(keys, conf_err)] + [0.0])
    if singles:
        axes[1].plot([i for i, _ in singles], [v for _, v in singles], "D", color="k", ms=5,
                     label="mean of its modalities' own confidences")
        axes[1].set_ylim(top=top * 1.35 if top > 0 else None)  # room for the legend above the bars
        axes[1].legend(fontsize=7.5, loc="upper right")
    axes[1].set_ylabel("eq. 26: (1/L) per-frame log-likelihood margin")
    axes[1].set_title("(b) recognition confidence (eq. 26)", fontsize=9)
    for ax in axes:
        ax.set_xticks(x, keys, rotation=30, ha="right", fontsize=8)
    n = max(len(v) for v in fusion.accuracy.values())
    fig.suptitle(f"Fig. 10: multimodal fusion (mean of {n} folds; error bars: std over folds)", fontsize=10)
    fig.tight_layout(rect=(0, 0, 1, 0.95))
    return _save(fig, path)
