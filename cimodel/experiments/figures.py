"""The paper's figures for our runs (PNG, matplotlib Agg). Each function saves one file and returns its path."""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402

from cimodel.distance import symmetric_distance_matrix  # noqa: E402

from .protocol import ExperimentResult, FusionResult  # noqa: E402

__all__ = [
    "smooth", "plot_reward", "plot_memory_load", "plot_regenerated_visual", "plot_regenerated_motor",
    "plot_proto_symbol_space", "plot_confusion", "plot_hmm_types", "plot_fusion", "classical_mds",
]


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


def _mean_curves(curves: Sequence[Sequence[float]]) -> np.ndarray:
    n = min(len(c) for c in curves)
    return np.mean([np.asarray(c[:n], dtype=float) for c in curves], axis=0)


def _save(fig, path: str | Path) -> str:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return str(path)


def plot_reward(exp: ExperimentResult, path: str | Path, window: int = 10, ylabel: str = "first reinforcement") -> str:
    """Figs. 6(a)/7(a)/9(a)/11(a): mean first reward (or score) over demonstrations, smoothed, with and without
    conceptual prototypes."""
    fig, ax = plt.subplots(figsize=(6, 3.6))
    ax.plot(smooth(_mean_curves([f.first_rewards for f in exp.folds]), window), label="with conceptual prototypes (RBCIL)"
            if exp.folds[0].first_rewards_no_cp is not None else "EBCIL score", color="C0")
    if exp.folds[0].first_rewards_no_cp is not None:
        ax.plot(smooth(_mean_curves([f.first_rewards_no_cp for f in exp.folds]), window),
                label="without conceptual prototypes", color="C3", ls="--")
    ax.set_xlabel("training demonstration")
    ax.set_ylabel(f"{ylabel} (smoothed over {window})")
    ax.set_ylim(-1.05, 1.05)
    ax.axhline(0, color="0.8", lw=0.8)
    ax.set_title(f"{exp.name}: learning curve (mean of {len(exp.folds)} folds)")
    ax.legend(loc="lower right", fontsize=8)
    return _save(fig, path)


def plot_memory_load(exp: ExperimentResult, path: str | Path, window: int = 10) -> str:
    """Figs. 6(b)/7(b)/9(b)/11(b): sizes of the working and long-term memories during learning."""
    fig, ax = plt.subplots(figsize=(6, 3.6))
    ax.plot(smooth(_mean_curves([f.ltm_sizes for f in exp.folds]), window), label="LTM (prototypes)")
    ax.plot(smooth(_mean_curves([f.wm_sizes for f in exp.folds]), window), label="WM (exemplars)")
    ax.set_xlabel("training demonstration")
    ax.set_ylabel("number of HMMs")
    ax.set_title(f"{exp.name}: memory load")
    ax.legend(fontsize=8)
    return _save(fig, path)


def _integrate(dxdy: torch.Tensor) -> np.ndarray:
    d = dxdy.detach().cpu().numpy()
    return np.vstack([np.zeros((1, 2)), np.cumsum(d, axis=0)])


def plot_regenerated_visual(exp: ExperimentResult, path: str | Path, fold: int = 0, n_samples: int = 3) -> str:
    """Fig. 6(c): generalised trajectories of the perceptual prototypes (solid) over some of their training
    samples (dashed); red circles mark the start. Visual prototypes encode {dx, dy}: paths are integrated."""
    fr = exp.folds[fold]
    protos = sorted(fr.learner.memory.ltm.perceptual(), key=lambda p: (str(fr.concept_labels.get(p.concept)), p.id))
    n = max(1, len(protos))
    cols = min(6, n)
    rows = int(np.ceil(n / cols))
    fig, axes = plt.subplots(rows, cols, figsize=(2.2 * cols, 2.2 * rows), squeeze=False)
    for ax in axes.flat:
        ax.axis("off")
    for ax, p in zip(axes.flat, protos):
        T = int(np.mean([len(s) for s in p.sequences]))
        gen = _integrate(p.model.generalized_trajectory(T))
        for s in p.sequences[:n_samples]:
            tr = _integrate(s)
            ax.plot(tr[:, 0], -tr[:, 1], "--", color="0.6", lw=0.8)
        ax.plot(gen[:, 0], -gen[:, 1], "-", color="C0", lw=1.6)
        ax.plot(gen[0, 0], -gen[0, 1], "o", mfc="none", mec="red", ms=7)
        ax.set_title(f"{fr.concept_labels.get(p.concept)} (#{p.id}, n={len(p.sequences)})", fontsize=8)
        ax.set_aspect("equal", adjustable="datalim")
        ax.axis("on")
        ax.set_xticks([])
        ax.set_yticks([])
    fig.suptitle(f"{exp.name}: regenerated trajectories, fold {fold + 1}", fontsize=10)
    return _save(fig, path)


def plot_regenerated_motor(exp: ExperimentResult, path: str | Path, fold: int = 0, joint_names: Sequence[str] = (
        "RShoulderPitch", "RShoulderRoll", "RElbowYaw", "RElbowRoll")) -> str:
    """Fig. 11(d)-like: each concept's regenerated joint trajectory (generalised trajectory of its largest
    perceptual prototype, else the stored motor program) over its training samples."""
    fr = exp.folds[fold]
    learner = fr.learner
    concepts = sorted(learner.memory.concepts, key=lambda c: str(fr.concept_labels.get(c)))
    fig, axes = plt.subplots(len(concepts), 1, figsize=(7, 1.9 * len(concepts)), squeeze=False)
    for ax, c in zip(axes[:, 0], concepts):
        reg = learner.regenerate(c)
        traj = reg.trajectory.detach().cpu().numpy()
        if reg.model is not None:  # the training samples of the prototype that regenerated the action
            for s in learner.memory.ltm[reg.model.id].sequences[:3]:
                for j in range(s.shape[1]):
                    ax.plot(s[:, j].numpy(), "--", color=f"C{j}", lw=0.6, alpha=0.6)
        for j in range(traj.shape[1]):
            ax.plot(traj[:, j], color=f"C{j}", lw=1.5, label=joint_names[j] if j < len(joint_names) else f"joint {j}")
        ax.set_title(f"{fr.concept_labels.get(c)}: regenerated from {reg.kind.replace('_', ' ')}", fontsize=8)
        ax.set_ylabel("rad")
    axes[0, 0].legend(fontsize=6, ncol=4, loc="upper right")
    axes[-1, 0].set_xlabel("frame")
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


def plot_proto_symbol_space(exp: ExperimentResult, path: str | Path, fold: int = 0, seed: int = 0) -> str:
    """Figs. 6(d)/7(c)/9(c)/11(c): the proto-symbol space, MDS of eq. 19 distances among perceptual prototypes."""
    fr = exp.folds[fold]
    protos = sorted(fr.learner.memory.ltm.perceptual(), key=lambda p: p.id)
    fig, ax = plt.subplots(figsize=(5, 4.2))
    if len(protos) >= 2:
        T = int(np.mean([len(s) for p in protos for s in p.sequences]))
        d = symmetric_distance_matrix([p.model for p in protos], n_samples=5, length=T,
                                      generator=torch.Generator().manual_seed(seed)).numpy()
        xy = classical_mds(np.sqrt(np.clip(d, 0, None)))
        names = exp.concept_names
        for p, (x, y) in zip(protos, xy):
            label = fr.concept_labels.get(p.concept)
            k = names.index(label) if label in names else 0
            ax.scatter(x, y, color=f"C{k}", s=40)
            ax.annotate(f"{label}", (x, y), fontsize=7, xytext=(3, 3), textcoords="offset points")
    ax.set_title(f"{exp.name}: proto-symbol space (fold {fold + 1})", fontsize=9)
    ax.set_xlabel("MDS 1 (sqrt of eq. 19 distance)")
    ax.set_ylabel("MDS 2")
    return _save(fig, path)


def plot_confusion(exp: ExperimentResult, path: str | Path) -> str:
    """Figs. 6(e)/7(d)/9(d): average row-normalised confusion matrix over the folds."""
    names = exp.concept_names
    mats = []
    for f in exp.folds:
        c = f.confusion[: len(names), : len(names)]  # the concept names' rows / columns (not "no concept")
        mats.append(c / np.clip(c.sum(1, keepdims=True), 1, None))
    m = np.mean(mats, axis=0)
    fig, ax = plt.subplots(figsize=(4.8, 4.2))
    im = ax.imshow(m, cmap="Blues", vmin=0, vmax=1)
    for i in range(len(names)):
        for j in range(len(names)):
            ax.text(j, i, f"{m[i, j]:.2f}", ha="center", va="center", fontsize=7,
                    color="white" if m[i, j] > 0.5 else "black")
    ax.set_xticks(range(len(names)), names, rotation=45, ha="right", fontsize=8)
    ax.set_yticks(range(len(names)), names, fontsize=8)
    ax.set_xlabel("recognised")
    ax.set_ylabel("true")
    fig.colorbar(im, ax=ax, fraction=0.046)
    ax.set_title(f"{exp.name}: confusion", fontsize=9)
    return _save(fig, path)


def plot_hmm_types(exps: Sequence[ExperimentResult], path: str | Path) -> str:
    """Fig. 8: (a) accuracy by the HMMs used for recognition, (b) their number, (c) against the batch baselines."""
    modes = list(exps[0].folds[0].accuracy)
    bases = list(exps[0].folds[0].baselines)
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.8))
    w = 0.8 / max(1, len(exps))
    for k, e in enumerate(exps):
        acc = [np.mean([f.accuracy[m] for f in e.folds]) for m in modes]
        err = [np.std([f.accuracy[m] for f in e.folds]) for m in modes]
        axes[0].bar(np.arange(len(modes)) + k * w, acc, w, yerr=err, label=e.name)
        nm = [np.mean([f.n_models[m] for f in e.folds]) for m in modes]
        axes[1].bar(np.arange(len(modes)) + k * w, nm, w, label=e.name)
        if bases:
            vals = [np.mean(e.accuracies())] + [np.mean([f.baselines[b] for f in e.folds]) for b in bases]
            axes[2].bar(np.arange(len(vals)) + k * w, vals, w, label=e.name)
    axes[0].set_xticks(np.arange(len(modes)) + w * (len(exps) - 1) / 2, modes, fontsize=8)
    axes[0].set_ylabel("test accuracy")
    axes[0].set_ylim(0, 1.05)
    axes[0].set_title("(a) accuracy by HMM type", fontsize=9)
    axes[1].set_xticks(np.arange(len(modes)) + w * (len(exps) - 1) / 2, modes, fontsize=8)
    axes[1].set_ylabel("number of HMMs")
    axes[1].set_title("(b) number of HMMs", fontsize=9)
    labels = ["RBCIL"] + [b.replace("batch_", "batch ") for b in bases]
    axes[2].set_xticks(np.arange(len(labels)) + w * (len(exps) - 1) / 2, labels, fontsize=8)
    axes[2].set_ylim(0, 1.05)
    axes[2].set_title("(c) against batch training", fontsize=9)
    for ax in axes:
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=7)
    return _save(fig, path)


def plot_fusion(fusion: FusionResult, path: str | Path) -> str:
    """Fig. 10: (a) accuracy per modality combination, (b) eq. 26 confidence."""
    keys = ["+".join(c) for c in fusion.combos]
    fig, axes = plt.subplots(1, 2, figsize=(11, 3.8))
    acc = [np.mean(fusion.accuracy[k]) for k in keys]
    err = [np.std(fusion.accuracy[k]) for k in keys]
    axes[0].bar(range(len(keys)), acc, yerr=err, color="C0")
    axes[0].set_ylim(0, 1.05)
    axes[0].set_ylabel("test accuracy")
    axes[0].set_title("(a) recognition rate", fontsize=9)
    axes[1].bar(range(len(keys)), [np.mean(fusion.confidence[k]) for k in keys], color="C2")
    axes[1].set_ylabel("eq. 26 confidence (per-frame log-lik. margin)")
    axes[1].set_title("(b) recognition confidence", fontsize=9)
    for ax in axes:
        ax.set_xticks(range(len(keys)), keys, rotation=30, ha="right", fontsize=8)
    return _save(fig, path)
