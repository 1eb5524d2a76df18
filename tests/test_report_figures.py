"""Figure helpers and the report's building blocks: label placement, the CPU name, BatchBoth from its parts."""

from __future__ import annotations

import platform

import matplotlib.pyplot as plt
import numpy as np
import pytest
import torch

from cimodel.baselines import BatchBoth, BatchConceptual, BatchPerceptual
from cimodel.experiments.figures import place_labels
from cimodel.experiments.report import processor_name


def test_labels_of_crowded_points_do_not_overlap():
    rng = np.random.default_rng(0)
    xy = np.vstack([rng.normal(0, 0.02, (6, 2)), rng.normal(1, 0.02, (6, 2))])  # two tight clusters
    fig, ax = plt.subplots(figsize=(4, 3))
    ax.scatter(xy[:, 0], xy[:, 1])
    ax.set_xlim(-1, 2)
    ax.set_ylim(-1, 2)
    texts = place_labels(ax, xy, [f"Concept-{i}" for i in range(len(xy))])
    fig.canvas.draw()
    boxes = [t.get_window_extent(fig.canvas.get_renderer()) for t in texts]
    overlaps = [(i, j) for i in range(len(boxes)) for j in range(i + 1, len(boxes)) if boxes[i].overlaps(boxes[j])]
    plt.close(fig)
    assert not overlaps


def test_processor_name_reads_proc_cpuinfo_when_platform_is_blank(monkeypatch):
    monkeypatch.setattr(platform, "processor", lambda: "")
    name = processor_name()
    assert name and name not in ("x86_64", "aarch64")
    try:
        cpuinfo = open("/proc/cpuinfo").read()
    except OSError:
        pytest.skip("no /proc/cpuinfo here")
    if "model name" in cpuinfo:
        assert name in cpuinfo


def test_batch_both_is_the_union_of_the_other_two():
    g = torch.Generator().manual_seed(0)
    t = torch.linspace(0, 1, 40, dtype=torch.float64)
    shapes = {("up", "a"): torch.stack([t, t], 1), ("up", "b"): torch.stack([t, 2 * t], 1),
              ("down", "a"): torch.stack([t, -t], 1)}
    xs, ys, vs = [], [], []
    for (y, v), s in shapes.items():
        for _ in range(5):
            xs.append(s + 0.05 * torch.randn(s.shape, generator=g, dtype=s.dtype))
            ys.append(y)
            vs.append((y, v))
    kw = dict(n_states=3)
    conceptual, perceptual = BatchConceptual(2, **kw).fit(xs, ys), BatchPerceptual(2, **kw).fit(xs, ys, vs)
    joined, fitted = BatchBoth.join(conceptual, perceptual), BatchBoth(2, **kw).fit(xs, ys, vs)
    assert joined.model_kinds == ["conceptual"] * 2 + ["perceptual"] * 3 == fitted.model_kinds
    for a, b in zip(joined.models, fitted.models):
        assert torch.equal(a.means, b.means) and torch.equal(a.trans_logits, b.trans_logits)
    assert joined.predict(xs) == fitted.predict(xs) == ys
    with pytest.raises(ValueError, match="different settings"):
        BatchBoth.join(conceptual, BatchPerceptual(2, n_states=4).fit(xs, ys, vs))
    with pytest.raises(ValueError, match="needs a fitted BatchConceptual"):
        BatchBoth.join(perceptual, conceptual)
    with pytest.raises(ValueError, match="one variant label per sequence"):
        BatchBoth(2, **kw).fit(xs, ys)
