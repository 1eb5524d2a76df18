"""The report folder: ``report.md`` (real data first, our numbers beside the paper's), PNG figures and
``metrics.json`` (every number of the report, every timing, ``{"skipped": reason}`` for what did not run)."""

from __future__ import annotations

import json
import platform
from pathlib import Path
from typing import Any, Sequence

import numpy as np
import torch

from . import figures as F
from .fusion_runs import FusionResult
from .protocol import PAPER_RESULTS, ExperimentResult
from .reproduction import ReproduceConfig, Reproduction
from .runner import available_cpus

__all__ = ["write_report", "write_metrics", "metrics_dict", "processor_name", "real_data_metrics",
           "fusion_confidence_check"]

_FIG_NAMES = {
    "visual": ("6a", "6b", "6c", "6d", "6e"),
    "motor": ("7a", "7b", None, "7c", "7d"),
    "auditory": ("9a", "9b", None, "9c", "9d"),
    "scenario2": ("11a", "11b", "11d", "11c", None),
}
_FIG_FOLD = {"visual": 1}  # the paper's Fig. 6(c, d) show the 2nd fold; Figs. 7(c), 9(c), 11(c) the 1st

_LEGEND = {"visual": "visual (generated)", "motor": "motor (generated)", "auditory": "auditory (FSDD speech)",
           "scenario2": "Scenario 2, EBCIL (generated)"}
_PAPER_FUSION = "the paper (Fig. 10a): fusion improves recognition; motor+auditory and visual+motor+auditory reach 1.0"

EASIER = ("The generated demonstrations are easier than real recordings: on them RBCIL and every batch baseline "
          "score about 1.0, so they cannot tell a good learner from a bad one. Judge the learner by the real-data "
          "rows.")


def processor_name() -> str:
    """The CPU model: ``platform.processor()``, else ``model name`` from ``/proc/cpuinfo``, else the machine type."""
    name = platform.processor().strip()
    if name and name not in ("x86_64", "aarch64", "arm64", "i386"):
        return name
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.lower().startswith(("model name", "hardware", "processor\t: ")) and ":" in line:
                value = line.split(":", 1)[1].strip()
                if value and not value.isdigit():
                    return value
    except OSError:
        pass
    return name or platform.machine()


def _ms(values) -> str:
    v = np.asarray(values, dtype=float)
    return f"{v.mean():.4f} ± {F.fold_std(v):.4f}"


def _paper_acc(name: str) -> str:
    pa = PAPER_RESULTS.get(name, {}).get("accuracy")
    return f"{pa[0]:.4f} ± {pa[1]:.4f} (Table {PAPER_RESULTS[name]['table']})" if pa else "–"


def _baseline(exp: ExperimentResult, name: str = "batch_perceptual") -> str:
    return _ms([f.baselines[name] for f in exp.folds]) if exp.folds[0].baselines else "–"


def _prototype_table(exp: ExperimentResult, paper_totals: list[int] | None) -> list[str]:
    names = exp.concept_names
    head = "| Fold | " + " | ".join(names) + " | Total |" + (" Paper total |" if paper_totals else "")
    lines = [head, "|" + "---|" * (len(names) + 2 + (1 if paper_totals else 0))]
    for i, f in enumerate(exp.folds):
        counts = [f.prototypes_per_concept.get(c, 0) for c in names]
        row = f"| {f.fold + 1} | " + " | ".join(str(c) for c in counts) + f" | {sum(counts)} |"
        if paper_totals:
            row += f" {paper_totals[i] if i < len(paper_totals) else ''} |"
        lines.append(row)
    return lines


def _experiment_entry(exp: ExperimentResult) -> dict[str, Any]:
    s = exp.summary()
    return {
        "test_accuracy_mean": s["test_accuracy_mean"], "test_accuracy_std": s["test_accuracy_std"],
        "test_accuracy_per_fold": s["accuracy_by_mode"][exp.recall],
        "accuracy_by_mode": s["accuracy_by_mode"], "baselines": s["baselines"],
        "prototypes_per_fold": s["prototypes_per_fold"],
        "perceptual_prototypes_total_per_fold": s["perceptual_prototypes_total_per_fold"],
        "mean_first_reward": [f["mean_first_reward"] for f in s["folds"]],
        "mean_first_reward_no_cp": [f["mean_first_reward_no_cp"] for f in s["folds"]],
        "n_demonstrations": len(exp.dataset) if exp.dataset is not None else None,
        "settings": s["settings"],
        "timings_s": {k: [f[k] for f in s["folds"]] for k in ("learn_seconds", "no_cp_seconds", "baseline_seconds")},
        "paper": PAPER_RESULTS.get(exp.name),
    }


def fusion_confidence_check(fusion: FusionResult) -> dict[str, dict[str, Any]]:
    """Per multi-modality combination: its eq. 26 confidence against the mean and the best of its modalities'
    own (fold means), and in how many folds it is at least the mean of theirs (it must be, when every modality
    knows every concept: the best rival of a sum scores at most the sum of each modality's best rival)."""
    conf = {"+".join(c): np.asarray(fusion.confidence["+".join(c)], dtype=float) for c in fusion.combos}
    out = {}
    for c in fusion.combos:
        key = "+".join(c)
        if len(c) < 2 or not all(m in conf for m in c):
            continue
        singles = np.stack([conf[m] for m in c])
        mean = singles.mean(0)
        out[key] = {"fused": float(conf[key].mean()), "mean_of_modalities": float(mean.mean()),
                    "best_modality": float(singles.mean(1).max()),
                    "folds_at_least_mean": int(np.sum(conf[key] >= mean - 1e-9)), "n_folds": len(mean)}
    return out


def real_data_metrics(rep: Reproduction) -> dict[str, Any]:
    """The real-data results under keys named after modality and data set (``{"skipped": reason}`` if not run)."""
    out: dict[str, Any] = {}
    aud = rep.experiments.get("auditory")
    if aud is not None:
        out["auditory_fsdd"] = {**_experiment_entry(aud), "data": rep.real.get("fsdd")}
    else:
        out["auditory_fsdd"] = {"skipped": rep.skipped.get("auditory", "the auditory modality was not asked for")}
    if rep.fusion is not None and aud is not None:
        summ = rep.fusion.summary()
        out["fusion_fsdd_speech+generated_gestures"] = {
            k: v for k, v in summ.items() if "auditory" in k.split("+")} | {"paper": _PAPER_FUSION}
    else:
        out["fusion_fsdd_speech+generated_gestures"] = {
            "skipped": rep.skipped.get("auditory") or rep.skipped.get("fusion") or "fusion with speech did not run"}
    for protocol in ("writers_mixed", "writers_left_out"):
        e = rep.dollar1.get(protocol)
        key = f"visual_dollar1_{protocol}"
        out[key] = ({**_experiment_entry(e), "data": rep.real.get("dollar1")} if e is not None
                    else {"skipped": rep.skipped.get("dollar1", "the $1 experiment did not run")})
    return out


def metrics_dict(rep: Reproduction, cfg: ReproduceConfig) -> dict[str, Any]:
    """Machine-readable results: the real data first, then per scenario and modality the mean/std test accuracy,
    accuracy by recognition mode, baselines and prototype counts per fold; what did not run as
    ``{"skipped": reason}``; every timing."""
    out: dict[str, Any] = {
        "config": {"k": cfg.k, "seed": cfg.seed, "jobs": cfg.jobs,
                   "fsdd": str(rep.real["fsdd"]["folder"]) if "fsdd" in rep.real else None,
                   "dollar1": str(rep.real["dollar1"]["folder"]) if "dollar1" in rep.real else None,
                   "folder": str(cfg.folder) if cfg.folder else None, "overrides": cfg.overrides},
        "machine": {"python": platform.python_version(), "torch": torch.__version__,
                    "torch_threads": torch.get_num_threads(), "processor": processor_name(),
                    "cpus": available_cpus()},
        "real_data": real_data_metrics(rep),
        "scenario1": {}, "scenario2": {}, "dollar1": {}, "folder": {}, "notes": rep.notes,
        "skipped": dict(rep.skipped),
        "timings_s": {k: round(v, 2) for k, v in rep.timings.items()},
    }
    for name, exp in rep.experiments.items():
        (out["scenario2"] if name == "scenario2" else out["scenario1"])[name] = _experiment_entry(exp)
    for name in ("visual", "motor", "auditory"):
        if name not in out["scenario1"] and name in rep.skipped:
            out["scenario1"][name] = {"skipped": rep.skipped[name]}
    if not rep.experiments.get("scenario2"):
        out["scenario2"] = {"skipped": rep.skipped.get("scenario2", "did not run")}
    if rep.fusion is not None:
        out["scenario1"]["fusion"] = rep.fusion.summary()
        out["scenario1"]["fusion_confidence_check"] = fusion_confidence_check(rep.fusion)
    elif "fusion" in rep.skipped:
        out["scenario1"]["fusion"] = {"skipped": rep.skipped["fusion"]}
    if rep.finetune:
        out["scenario1"]["visual_finetune"] = rep.finetune
    elif "visual_finetune" in rep.skipped:
        out["scenario1"]["visual_finetune"] = {"skipped": rep.skipped["visual_finetune"]}
    if "scenario1" in rep.skipped and not rep.experiments.get("visual"):
        out["scenario1"] = {"skipped": rep.skipped["scenario1"]}
    for name, exp in rep.dollar1.items():
        out["dollar1"][name] = _experiment_entry(exp)
    if not rep.dollar1:
        out["dollar1"] = {"skipped": rep.skipped.get("dollar1", "did not run")}
    for name, exp in rep.folder.items():
        out["folder"][name] = _experiment_entry(exp)
    if not rep.folder:
        out["folder"] = {"skipped": "no --data folder given"}
    return out


# ====================================================================== report.md
def _speech_features(rep: Reproduction) -> str:
    """A sentence on how speech was perceived, when the report has the auditory experiment."""
    if "auditory" not in rep.experiments:
        return ""
    import modalities

    m = modalities.get("auditory")
    return (f" Speech is perceived as {m.description}: {m.n_features} features per frame (the paper keeps MFCC "
            "c0..c3, `modalities.paper_modality(\"auditory\")`).")


def _real_rows(rep: Reproduction) -> list[str]:
    lines = ["| Experiment | data | ours: RBCIL (mean ± std over folds) | batch perceptual (same folds) | paper |",
             "|---|---|---|---|---|"]
    aud = rep.experiments.get("auditory")
    if aud is not None:
        d = rep.real.get("fsdd", {})
        lines.append(f"| auditory: spoken digits | FSDD, {d.get('recordings', len(aud.dataset))} recordings of "
                     f"{d.get('speakers', '?')} speakers | {_ms(aud.accuracies())} | {_baseline(aud)} | "
                     f"{_paper_acc('auditory')} (Persian digits) |")
        if rep.fusion is not None:
            for k, v in rep.fusion.summary().items():
                if "auditory" in k.split("+") and "+" in k:
                    lines.append(f"| fusion {k} (eqs. 24-25) | FSDD speech + its paired generated gestures | "
                                 f"{v['accuracy_mean']:.4f} ± {v['accuracy_std']:.4f} | – | "
                                 f"{'1.0 (Fig. 10a)' if k in ('motor+auditory', 'visual+motor+auditory') else 'above each modality alone (Fig. 10a)'} |")
    for protocol, e in rep.dollar1.items():
        d = rep.real.get("dollar1", {})
        lines.append(f"| visual: $1 gestures, {protocol.replace('_', ' ')} | $1 unistroke logs, {len(e.dataset)} "
                     f"gestures of {d.get('writers', '?')} writers, 7 relational concepts | {_ms(e.accuracies())} | "
                     f"{_baseline(e)} | – (not in the paper; its visual signs: {_paper_acc('visual')}) |")
    for name, e in rep.folder.items():
        lines.append(f"| {name}: your recordings | {e.dataset.name}, {len(e.dataset)} demonstrations, "
                     f"{len(e.concept_names)} concepts | {_ms(e.accuracies())} | {_baseline(e)} | – |")
    return lines if len(lines) > 2 else []


_RECALL_WORDS = {"prototypes": "all LTM prototypes (the paper)", "perceptual": "the perceptual prototypes alone",
                 "prototypes+exemplars": "the LTM prototypes and the WM exemplars"}


def _recall_phrase(exps: Sequence[ExperimentResult]) -> str:
    """How the headline accuracies of ``exps`` recognise (their learners' ``recall`` setting)."""
    modes = sorted({e.recall for e in exps}, key=lambda m: (m not in _RECALL_WORDS, m))
    said = " / ".join(f"{_RECALL_WORDS.get(m, m)} (`recall=\"{m}\"`)" for m in modes)
    return f"recognition with {said}" + ("" if modes == ["prototypes"] else "; the paper recognises with all LTM "
                                          "prototypes, every mode is in each section's table")


def _sentence(text: str) -> str:
    return text[:1].upper() + text[1:]


def _figure_links(paths: list[str], out: Path) -> list[str]:
    return [f"![{Path(p).stem}]({Path(p).relative_to(out)})" for p in paths]


def _experiment_section(rep: Reproduction, name: str, exp: ExperimentResult, out: Path, title: str,
                        slug: str | None = None) -> list[str]:
    figs = out / "figures"
    tags = _FIG_NAMES.get(name, (None,) * 5)
    slug = slug or name.replace(" ", "_")
    lines = [f"## {title}", ""]
    if exp.folds[0].first_rewards_no_cp is not None:
        with_cp = np.mean([np.mean(f.first_rewards[:30]) for f in exp.folds])
        no_cp = np.mean([np.mean(f.first_rewards_no_cp[:30]) for f in exp.folds])
        lines += [f"Mean first reward over the first 30 demonstrations: {with_cp:+.3f} with conceptual prototypes, "
                  f"{no_cp:+.3f} without (paper: conceptual prototypes help early on).", ""]
    fold = min(_FIG_FOLD.get(name, 0), len(exp.folds) - 1)
    paths = [F.plot_reward(exp, figs / f"{slug}_reward.png",
                           ylabel="score" if name == "scenario2" else "first reinforcement"),
             F.plot_memory_load(exp, figs / f"{slug}_memory_load.png")]
    if exp.modality == "visual":
        paths.append(F.plot_regenerated_visual(exp, figs / f"{slug}_regenerated.png", fold=fold))
    elif name == "scenario2":
        paths.append(F.plot_regenerated_motor(exp, figs / f"{slug}_regenerated_actions.png", fold=fold))
    paths.append(F.plot_proto_symbol_space(exp, figs / f"{slug}_proto_symbol_space.png", fold=fold))
    paths.append(F.plot_confusion(exp, figs / f"{slug}_confusion.png"))
    rep.figures += paths
    lines += _figure_links(paths, out) + [""]
    table = PAPER_RESULTS.get(name, {}).get("table")
    lines += [f"Perceptual prototypes per concept per fold" + (f" (paper Table {table}; paper figures: "
                                                                f"{', '.join(t for t in tags if t)})" if table else "")
              + ":", ""]
    lines += _prototype_table(exp, PAPER_RESULTS.get(name, {}).get("prototypes_total")) + [""]
    lines += ["| HMMs used for recognition (Fig. 8a/b) | accuracy | number of HMMs |", "|---|---|---|"]
    for m in exp.folds[0].accuracy:
        head = " (headline: the learners' `recall`)" if m == exp.recall else ""
        lines.append(f"| {m}{head} | {_ms([f.accuracy[m] for f in exp.folds])} | "
                     f"{np.mean([f.n_models[m] for f in exp.folds]):.1f} |")
    if exp.folds[0].baselines:
        lines += ["", "| Batch baseline (Sec. V-A3, Fig. 8c) | accuracy |", "|---|---|"]
        for b in exp.folds[0].baselines:
            lines.append(f"| {b} | {_ms([f.baselines[b] for f in exp.folds])} |")
    return lines + [""]


def _fusion_section(rep: Reproduction, out: Path) -> list[str]:
    p = F.plot_fusion(rep.fusion, out / "figures" / "fusion.png")
    rep.figures.append(p)
    lines = ["## Multimodal fusion (Sec. V-C, eqs. 24-26, Fig. 10)", "",
             "| Modalities | accuracy | eq. 26 confidence |", "|---|---|---|"]
    for k, v in rep.fusion.summary().items():
        lines.append(f"| {k} | {v['accuracy_mean']:.4f} ± {v['accuracy_std']:.4f} | {v['confidence_mean']:.3f} |")
    lines += ["", f"Paper: {_PAPER_FUSION.removeprefix('the paper (Fig. 10a): ')}.", ""]
    check = fusion_confidence_check(rep.fusion)
    if check:
        below = [k for k, c in check.items() if c["fused"] < c["best_modality"]]
        held = all(c["folds_at_least_mean"] == c["n_folds"] for c in check.values())
        parts = "; ".join(f"{k}: {c['fused']:.3f} against {c['mean_of_modalities']:.3f} (mean) and "
                          f"{c['best_modality']:.3f} (best)" for k, c in check.items())
        lines += ["Eq. 26 is computed as the paper defines it (`cimodel.fusion.recognition_confidence`): per test "
                  "demonstration, (1/L) times the fused eq. 24 score of the true concept minus the best fused score "
                  "of another concept, averaged. Because of the 1/L, a fused confidence is at least the mean of its "
                  "modalities' own confidences (the best rival of a sum scores at most the sum of each modality's "
                  "best rival), not at least the best one: when one modality's per-frame log-likelihood margins are "
                  "on a larger scale than another's (4-D joint angles floored at 1e-5 rad² against pixel "
                  "displacements), their fused mean lies between the two. Here: " + parts + "."
                  + (" The bound held in every fold." if held else
                     " The bound failed in some folds: a concept missing in one modality changes the set of rivals.")
                  + (f" So {', '.join(below)} {'is' if len(below) == 1 else 'are'} less confident than "
                     "the best modality alone, unlike the paper's Fig. 10(b); the accuracy column is the comparison "
                     "that carries over." if below else ""), ""]
    return lines + [f"![fusion]({Path(p).relative_to(out)})", ""]


def _not_run(rep: Reproduction) -> list[str]:
    shown = {k: v for k, v in rep.skipped.items() if v != "not part of this run"}
    if not shown:
        return []
    return ["## Not run", ""] + [f"- {k}: {v}" for k, v in shown.items()] + [""]


def write_report(rep: Reproduction, out: Path, cfg: ReproduceConfig) -> None:
    """Figures into ``out/figures`` and ``out/report.md``: the real data first, then the generated data,
    each experiment with the paper's figures, Fig. 8, fusion, fine-tuning, the $1 logs, one's own folder,
    notes and timings."""
    out = Path(out)
    generated = [n for n in rep.experiments if n != "auditory"]
    lines = ["# cimodel reproduction report", "",
             "Conceptual imitation learning (Hajimirsadeghi, Ahmadabadi & Araabi): our runs beside the paper's numbers.",
             ""]
    if cfg.overrides:  # the run's own learner settings (--set), so that its numbers are read as such
        lines += ["Learner settings over every modality's defaults (`--set`): "
                  + ", ".join(f"`{k}={v}`" for k, v in cfg.overrides.items()) + ".", ""]
    real = _real_rows(rep)
    real_exps = [e for e in (rep.experiments.get("auditory"), *rep.dollar1.values(), *rep.folder.values())
                 if e is not None]
    if real:
        lines += ["## Real data", "", f"{cfg.k}-fold cross-validation (the $1 writers-left-out protocol: one fold per "
                  f"group of writers); {_recall_phrase(real_exps)}.{_speech_features(rep)}", ""] + real + [""]
        if generated:
            lines += [EASIER.replace("real-data rows", "real-data rows above"), ""]
    lines += _not_run(rep)
    if generated:
        lines += [f"## Generated data: test accuracy ({cfg.k}-fold cross-validation)", "",
                  f"{_sentence(_recall_phrase([rep.experiments[n] for n in generated]))}. Scenario 1 and 2 demonstrations are generated by cimodel (the paper's own recordings are not "
                  "public), so the numbers are comparable in kind, not identical data."
                  + ("" if real else " " + EASIER), "",
                  "| Experiment | ours (mean ± std) | batch perceptual | paper | perceptual prototypes per fold | "
                  "paper totals (Table) |", "|---|---|---|---|---|---|"]
        for name in generated:
            exp = rep.experiments[name]
            paper = PAPER_RESULTS.get(name, {})
            lines.append(f"| {name} | {_ms(exp.accuracies())} | {_baseline(exp)} | {_paper_acc(name)} | "
                         f"{[int(sum(f.prototypes_per_concept.values())) for f in exp.folds]} | "
                         f"{paper.get('prototypes_total', '–')} ({paper.get('table', '')}) |")
        lines.append("")
    for n in rep.notes:
        lines.append(f"- {n}")
    if rep.notes:
        lines.append("")
    for name, exp in rep.experiments.items():
        title = {"auditory": "auditory (real speech: FSDD spoken digits)", "scenario2": "scenario2 (EBCIL)"}.get(
            name, f"{name} (generated signs)")
        lines += _experiment_section(rep, name, exp, out, title)
    if rep.experiments:
        p = F.plot_hmm_types(list(rep.experiments.values()), out / "figures" / "hmm_types_and_baselines.png",
                             names=[_LEGEND.get(n, n) for n in rep.experiments])
        rep.figures.append(p)
        lines += ["## Recognition by HMM type and against batch training (Fig. 8)", "",
                  f"![hmm_types]({Path(p).relative_to(out)})", ""]
    if rep.fusion is not None:
        lines += _fusion_section(rep, out)
    if rep.finetune:
        keys = [k for k in rep.finetune[0] if k != "fold"]
        lines += ["## Discriminative fine-tuning of the visual prototypes (Lightning, differentiable HMMs)", "",
                  "The models of the learners' recall mode (`using`) are tuned, so that plain and fine-tuned "
                  "accuracies recognise with the same models.", "",
                  "| fold | " + " | ".join(keys) + " |", "|" + "---|" * (len(keys) + 1)]
        for r in rep.finetune:
            lines.append(f"| {r['fold'] + 1} | " + " | ".join(
                f"{r[k]:.4f}" if isinstance(r[k], float) else str(r[k]) for k in keys) + " |")
        lines.append("")
    if rep.dollar1:
        lines += ["## $1 unistroke logs: real stylus trajectories as relational concepts", "",
                  "Concept grouping: see `cimodel.experiments.dollar1` (e.g. confirm = check + v, enclose = circle + "
                  "rectangle + triangle). Cite Wobbrock, Wilson & Li (UIST 2007).", "",
                  "| Protocol | demonstrations | RBCIL | batch conceptual | batch perceptual | batch both |",
                  "|---|---|---|---|---|---|"]
        for k, e in rep.dollar1.items():
            lines.append(f"| {k.replace('_', ' ')} | {len(e.dataset)} | {_ms(e.accuracies())} | "
                         f"{_baseline(e, 'batch_conceptual')} | {_baseline(e)} | {_baseline(e, 'batch_both')} |")
        lines.append("")
        for k, e in rep.dollar1.items():
            p = F.plot_confusion(e, out / "figures" / f"dollar1_{k}_confusion.png")
            rep.figures.append(p)
            lines.append(f"![dollar1 {k}]({Path(p).relative_to(out)})")
        lines.append("")
    for name, exp in rep.folder.items():
        lines += _experiment_section(rep, exp.name, exp, out, f"Your recordings: {exp.dataset.name} ({name} modality)",
                                     slug=f"folder_{name}")
    lines += ["## Timings (seconds)", "",
              f"Each experiment's line is the time of its tasks summed (learner, comparison run, baselines of every "
              f"fold); with {cfg.jobs} worker process{'es' if cfg.jobs > 1 else ''} they overlap, `tasks_wall` is "
              "the wall time they took together and `total` the whole run. Per-fold times are in metrics.json.", "",
              "| step | s |", "|---|---|"]
    lines += [f"| {k} | {v:.1f} |" for k, v in rep.timings.items()]
    (out / "report.md").write_text("\n".join(lines) + "\n")


def write_metrics(rep: Reproduction, out: Path, cfg: ReproduceConfig) -> None:
    """``out/metrics.json`` (:func:`metrics_dict`) and ``out/timings.json``; written last, with every timing."""
    out = Path(out)
    (out / "metrics.json").write_text(json.dumps(metrics_dict(rep, cfg), indent=2, default=_json_default))
    (out / "timings.json").write_text(json.dumps({k: round(v, 2) for k, v in rep.timings.items()}, indent=2))


def _json_default(o: Any):
    if isinstance(o, (np.integer,)):
        return int(o)
    if isinstance(o, (np.floating,)):
        return float(o)
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, (tuple, set)):
        return list(o)
    if isinstance(o, Path):
        return str(o)
    return str(o)
