"""The report of an evaluation: ``results.json``, ``report.md`` and PNG figures.

:func:`build_results` turns the summary of
:func:`earlyturn.experiments.evaluate_configs` (or
:func:`~earlyturn.experiments.run_experiments`) into the plain JSON document
laid out in ``docs/results.md``; :func:`write_report` writes it with the
Markdown report and the figures into a directory. Nothing here trains or
evaluates; it only reads the summary, so a report can be rebuilt from a saved
``results.json`` (:func:`render`).

Every table and figure says **simulated data** when ``dataset.simulated`` is
true. Figures are drawn with matplotlib's Agg backend (no display needed).
"""

from __future__ import annotations

import datetime as _dt
import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from evidence.files import atomic_write, atomic_write_text

__all__ = [
    "RESULTS_FORMAT",
    "HUMAN_BASELINE_NOTE",
    "build_results",
    "write_results",
    "write_predictions",
    "read_results",
    "render_markdown",
    "draw_figures",
    "write_report",
    "render",
    "plot_belief",
    "plot_confusion",
    "task_entry",
    "TASK_KEYS",
]

RESULTS_FORMAT = "earlyturn.results/1"

HUMAN_BASELINE_NOTE = (
    "The paper's human baseline (section VI-E: the participants watched other participants' "
    "videos, paused at random times, and said whether an instrument was wanted) cannot be "
    "re-run without people, and the paper's per-τ human F1 values are not tabulated, so no "
    "human baseline appears here.")

SIMULATED = "simulated data"


# ---------------------------------------------------------------------------------------
# results.json
# ---------------------------------------------------------------------------------------

def _plain(obj: Any) -> Any:
    if obj is None or isinstance(obj, str | bool | int):
        return obj
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, np.generic):
        return _plain(obj.item())
    if isinstance(obj, np.ndarray):
        return [_plain(v) for v in obj.tolist()]
    if isinstance(obj, dict):
        return {str(k): _plain(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_plain(v) for v in obj]
    if hasattr(obj, "to_dict"):
        return _plain(obj.to_dict())
    return str(obj)


def dataset_info(segments: Any, *, name: str, path: str | None, simulated: bool,
                 extra: dict[str, Any] | None = None) -> dict[str, Any]:
    """The ``dataset`` entry of results.json, from a :class:`~predictors.segments.Segments`."""
    y = np.asarray(segments.y)
    lengths = np.asarray(segments.lengths)
    info = {
        "name": name,
        "path": path,
        "simulated": bool(simulated),
        "n_segments": int(y.size),
        "per_class": {str(int(k)): int((y == k).sum()) for k in np.unique(y)},
        "classes": list(getattr(segments, "hypotheses", ("operating", "requesting"))),
        "subjects": [_plain(s) for s in np.unique(np.asarray(segments.subject))],
        "sensors": list(segments.sensor_names),
        "n_channels": int(len(segments.channels)),
        "frame_rate": float(segments.frame_rate),
        "length_frames": {"min": int(lengths.min()), "median": float(np.median(lengths)),
                          "max": int(lengths.max())},
    }
    info.update(extra or {})
    return info


def build_results(summary: dict[str, Any], dataset: dict[str, Any],
                  run: dict[str, Any] | None = None) -> dict[str, Any]:
    """The results.json document (see ``docs/results.md``).

    Parameters
    ----------
    summary : dict
        From :func:`earlyturn.experiments.evaluate_configs` or
        :func:`~earlyturn.experiments.run_experiments`.
    dataset : dict
        From :func:`dataset_info`; must hold ``simulated``.
    run : dict, optional
        How it was produced (command, wall time, preset, backend, ...).
    """
    if "simulated" not in dataset:
        raise ValueError("The dataset parameter of earlyturn.report.build_results must hold a "
                         "'simulated' flag; got keys " f"{sorted(dataset)} instead.")
    configs: dict[str, Any] = {}
    dropout: dict[str, Any] = {}
    for name, entry in summary["configs"].items():
        cfg = entry["config"]
        main = entry["scenarios"]["none"]
        configs[name] = {"label": cfg.label, "kind": cfg.kind, "feature_set": cfg.feature_set,
                         **{k: v for k, v in main.items() if k != "folds"},
                         "folds": main["folds"], "settings": cfg.to_dict()}
        others = {sc: {k: v for k, v in e.items() if k != "folds"}
                  for sc, e in entry["scenarios"].items()}
        if len(others) > 1:
            for sc, e in entry["scenarios"].items():
                others[sc]["folds"] = [{"subject": r["subject"], "f1": r["f1"], "pof": r["pof"],
                                        "poc": r["poc"]} for r in e["folds"]]
            dropout[name] = others
    classes = list(summary.get("classes") or dataset.get("classes")
                   or ("operating", "requesting"))
    doc: dict[str, Any] = {
        "format": RESULTS_FORMAT,
        "taus": [float(t) for t in summary["taus"]],
        "classes": classes,
        "f1_kind": summary.get("f1_kind", "f1 of class 1" if len(classes) <= 2 else "macro f1"),
        "dataset": dataset,
        "folds": summary["folds"],
        "configs": configs,
    }
    if dropout:
        doc["dropout"] = dropout
    diagnostics = {name: entry["diagnostics"] for name, entry in summary["configs"].items()
                   if entry.get("diagnostics")}
    if diagnostics:
        doc["diagnostics"] = diagnostics
    if "chance" in summary:
        doc["chance"] = summary["chance"]
    if "experiments" in summary:
        doc["experiments"] = summary["experiments"]
    if "significance" in summary:
        doc["significance"] = summary["significance"]
    doc["human_baseline"] = {"available": False, "note": HUMAN_BASELINE_NOTE}
    doc["run"] = {"created": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
                  "wall_seconds": summary.get("wall_seconds"), **(run or {})}
    return _plain(doc)


#: The keys of a task's entry under ``tasks.<name>`` (the top level's layout).
TASK_KEYS = ("title", "taus", "classes", "f1_kind", "dataset", "folds", "configs", "dropout",
             "diagnostics", "chance", "significance", "run")


def task_entry(doc: dict[str, Any], title: str) -> dict[str, Any]:
    """A results document of another task (:func:`build_results`), as its entry under
    ``tasks.<name>`` of the main document: the same layout, without the human baseline
    and format."""
    out = {"title": title}
    out.update({k: doc[k] for k in TASK_KEYS if k in doc and k != "title"})
    return out


def write_results(doc: dict[str, Any], directory: str | Path) -> Path:
    """Write ``results.json`` atomically; returns its path."""
    path = Path(directory) / "results.json"
    return atomic_write_text(path, json.dumps(doc, indent=2, allow_nan=False) + "\n",
                             parents=True)


def write_predictions(summary: dict[str, Any], directory: str | Path, n_segments: int) -> Path:
    """Write every prediction to ``predictions.npz`` (no pickle).

    Keys ``<config>/<scenario>``: int array ``(N, n_taus)`` in the segments
    file's order, the label ``0 .. K-1`` predicted at every τ by the model of
    the fold that held that segment out (-1: no decision, the fused mass was
    vacuous; the metrics score it as wrong, :func:`earlyturn.experiments.scored`);
    ``<config>/none/interval``: the fusion's set-valued decision (-1: it
    abstained, two or more classes undominated); ``fold``: ``(N,)`` the fold
    of each segment; ``taus``; ``classes`` (K,) the class names, label i is
    ``classes[i]``. The metrics of results.json can be recomputed from it.
    """
    arrays: dict[str, np.ndarray] = {"taus": np.asarray(summary["taus"], dtype=float)}
    if summary.get("classes"):
        arrays["classes"] = np.asarray([str(c) for c in summary["classes"]])
    fold_of = np.full(n_segments, -1, dtype=np.int64)
    n_taus = len(summary["taus"])
    for name, entry in summary["configs"].items():
        for fold, preds in entry["predictions"].items():
            te = entry["tests"][fold]
            fold_of[te] = fold
            for sc, p in preds.items():
                key = f"{name}/{sc}"
                if key not in arrays:
                    arrays[key] = np.full((n_segments, n_taus), -1, dtype=np.int64)
                arrays[key][te] = p
        for fold, iv in entry.get("interval", {}).items():
            key = f"{name}/none/interval"
            if key not in arrays:
                arrays[key] = np.full((n_segments, n_taus), -1, dtype=np.int64)
            arrays[key][entry["tests"][fold]] = iv
    arrays["fold"] = fold_of
    return atomic_write(Path(directory) / "predictions.npz",
                        lambda f: np.savez_compressed(f, **arrays), parents=True)


def read_results(path: str | Path) -> dict[str, Any]:
    """Read a results.json (a directory holding one, or the file)."""
    p = Path(path)
    if p.is_dir():
        p = p / "results.json"
    try:
        doc = json.loads(p.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ValueError(f"No results file at {p}.") from None
    except json.JSONDecodeError as exc:
        raise ValueError(f"The results file {p} is not valid JSON: {exc}") from None
    if doc.get("format") != RESULTS_FORMAT:
        raise ValueError(f"The results file {p} must have format {RESULTS_FORMAT!r}; got "
                         f"{doc.get('format')!r} instead.")
    return doc


# ---------------------------------------------------------------------------------------
# report.md
# ---------------------------------------------------------------------------------------

def _pm(mean: Any, se: Any, pct: bool = False) -> str:
    if mean is None:
        return "–"
    if pct:
        return f"{100 * mean:.1f} ± {100 * (se or 0):.1f}"
    return f"{mean:.3f} ± {(se or 0):.3f}"


def _tag(doc: dict[str, Any]) -> str:
    return f" ({SIMULATED})" if doc["dataset"].get("simulated") else ""


def _macro(doc: dict[str, Any]) -> bool:
    return doc.get("f1_kind") == "macro f1"


def _f1_word(doc: dict[str, Any]) -> str:
    return "macro-F1 (mean of the per-class F1)" if _macro(doc) else "F1"


def _f1_table(doc: dict[str, Any], names: Sequence[str], title: str) -> list[str]:
    taus = doc["taus"]
    lines = [f"**{title}{_tag(doc)}** — {_f1_word(doc)} at τ, mean ± standard error over "
             f"{len(doc['folds'])} leave-one-subject-out folds", "",
             "| configuration | " + " | ".join(f"τ={t:g}" for t in taus) + " |",
             "|---|" + "---:|" * len(taus)]
    for n in names:
        c = doc["configs"][n]
        cells = [_pm(m, s) for m, s in zip(c["f1"]["mean"], c["f1"]["se"], strict=True)]
        lines.append(f"| `{n}` ({c['label']}) | " + " | ".join(cells) + " |")
    return lines + [""]


def _early_table(doc: dict[str, Any], names: Sequence[str], title: str) -> list[str]:
    has_hm = all("harmonic_mean" in doc["configs"][n] for n in names)
    head = "| configuration | PoF (% of segment) | PoC (% of segment) |"
    sep = "|---|---:|---:|"
    if has_hm:
        head += " earliness | harmonic mean |"
        sep += "---:|---:|"
    lines = [f"**{title}{_tag(doc)}** — lower PoF/PoC is better (100 % when never correct)",
             "", head, sep]
    for n in names:
        c = doc["configs"][n]
        row = (f"| `{n}` | {_pm(c['pof']['mean'], c['pof']['se'], True)} | "
               f"{_pm(c['poc']['mean'], c['poc']['se'], True)} |")
        if has_hm:
            e, h = c["earliness"], c["harmonic_mean"]
            row += f" {_pm(e['mean'], e['se'])} | {_pm(h['mean'], h['se'])} |"
        lines.append(row)
    return lines + [""]


def _sig_lines(sig: dict[str, Any] | None) -> list[str]:
    if not sig:
        return []
    if "error" in sig:
        return [f"Significance test not available: {sig['error']}", ""]
    a = sig.get("anova") or {}
    lines = [f"The paper's block-design ANOVA (response F1 at every τ; blocks: "
             f"{', '.join(sig.get('blocks', []))}; the ten τ of a fold are not independent, so "
             f"its p-values are overstated): " + _anova_text(a), ""]
    tk = sig.get("tukey")
    rows = _tukey_rows(tk)
    if rows:
        lines += ["| pair | difference | 95 % CI | adjusted p |", "|---|---:|---|---:|"]
        lines += rows
        lines.append("")
    pf = sig.get("per_fold")
    if pf and "error" not in pf:
        gg = f", Greenhouse–Geisser p = {_p(pf['p_gg'])}" if pf.get("p_gg") is not None else ""
        lines += ["Per-fold summaries (one value per fold and configuration: F1 averaged over "
                  "τ; folds as blocks): " + _anova_text(pf.get("anova") or {}) + gg, ""]
        rows = _tukey_rows(pf.get("tukey"))
        if rows:
            lines += ["| pair | difference | 95 % CI | adjusted p |", "|---|---:|---|---:|"]
            lines += rows
            lines.append("")
    elif pf:
        lines += [f"Per-fold significance test not available: {pf['error']}", ""]
    return lines


def _anova_text(a: dict[str, Any]) -> str:
    rows = a.get("rows") or []
    t = next((r for r in rows if r.get("source") == a.get("treatment")), None)
    if t is None or t.get("f") is None:
        return "not available"
    p = t["p"]
    ptxt = f"p = {p:.3g}" if p >= 1e-3 else "p < 0.001"
    ptxt += f" (p = {p:.2g})" if 0 < p < 1e-3 else ""
    return f"F({t['df']}, {a.get('df_error')}) = {t['f']:.3g}, {ptxt} (n = {a.get('n')})"


def _tukey_rows(tk: Any) -> list[str]:
    if not tk:
        return []
    pairs = tk.get("pairs") if isinstance(tk, dict) else tk
    rows = []
    for p in pairs or []:
        a, b = p.get("a", p.get("group1", "?")), p.get("b", p.get("group2", "?"))
        diff = p.get("diff", p.get("difference", float("nan")))
        lo, hi = p.get("low", p.get("ci_low", float("nan"))), p.get("high", p.get("ci_high",
                                                                                  float("nan")))
        pv = p.get("p", p.get("p_adj", p.get("pvalue", float("nan"))))
        rows.append(f"| {a} − {b} | {diff:.3f} | [{lo:.3f}, {hi:.3f}] | {_p(pv)} |")
    return rows


def _chance_lines(doc: dict[str, Any]) -> list[str]:
    lines = ["## Chance baseline", "",
             f"**Predictors that ignore their input{_tag(doc)}** — exact expectations per fold "
             f"(`predictors.evaluation.chance_metrics`) from the training fold's class "
             f"frequencies, mean ± SE over folds; the same at every τ.", "",
             "| strategy | F1 | accuracy | PoF (%) | PoC (%) |", "|---|---:|---:|---:|---:|"]
    for name, c in doc["chance"].items():
        f1m, f1s = c["f1"]["mean"][0], c["f1"]["se"][0]
        am, asd = c["accuracy"]["mean"][0], c["accuracy"]["se"][0]
        lines.append(f"| {name} | {_pm(f1m, f1s)} | {_pm(am, asd)} | "
                     f"{_pm(c['pof']['mean'], c['pof']['se'], True)} | "
                     f"{_pm(c['poc']['mean'], c['poc']['se'], True)} |")
    return lines + [""]


def _p(p: Any) -> str:
    if p is None:
        return "–"
    return "< 0.001" if p < 1e-3 else f"{p:.3g}"


def _dropout_lines(doc: dict[str, Any]) -> list[str]:
    lines: list[str] = []
    for name, scen in doc.get("dropout", {}).items():
        taus = doc["taus"]
        lines += [f"**Sensor dropout, `{name}`{_tag(doc)}** — F1 at τ (mean ± SE over folds), "
                  f"PoF and PoC; `lost:s` drops sensor s for the whole test segment, `random:p` "
                  f"drops bursts of frames (mean 5 frames) from every sensor independently, a "
                  f"fraction p of them; `only:s` is sensor s's own LSTM without fusion.", "",
                  "| scenario | " + " | ".join(f"τ={t:g}" for t in taus) + " | PoF % | PoC % |",
                  "|---|" + "---:|" * (len(taus) + 2)]
        for sc, e in scen.items():
            cells = [_pm(m, s) for m, s in zip(e["f1"]["mean"], e["f1"]["se"], strict=True)]
            lines.append(f"| {sc} | " + " | ".join(cells) +
                         f" | {_pm(e['pof']['mean'], e['pof']['se'], True)} | "
                         f"{_pm(e['poc']['mean'], e['poc']['se'], True)} |")
        lines.append("")
    return lines


def _pooled_table(doc: dict[str, Any], names: Sequence[str]) -> list[str]:
    names = [n for n in names if doc["configs"][n].get("pooled_f1") is not None]
    if not names:
        return []
    taus = doc["taus"]
    what = ("macro-F1 (mean of the per-class F1)" if _macro(doc) else "F1 of class 1")
    lines = [f"**Pooled F1{_tag(doc)}** — {what} over every leave-one-subject-out "
             f"prediction of all folds together (`predictions.npz`; a −1 counts as wrong); the "
             f"best at each τ in bold.", "",
             "| configuration | " + " | ".join(f"τ={t:g}" for t in taus) + " |",
             "|---|" + "---:|" * len(taus)]
    best = [max((doc["configs"][n]["pooled_f1"][k] or 0.0) for n in names)
            for k in range(len(taus))]
    for n in names:
        cells = []
        for k, v in enumerate(doc["configs"][n]["pooled_f1"]):
            txt = "–" if v is None else f"{v:.3f}"
            cells.append(f"**{txt}**" if v is not None and v >= best[k] - 1e-12 else txt)
        lines.append(f"| {n} | " + " | ".join(cells) + " |")
    return lines + [""]


def _band_indices(taus: Sequence[float]) -> list[tuple[str, list[int]]]:
    """The τ bands of the confusion matrices: early (τ ≤ 0.3), middle (≤ 0.6), late."""
    bands = [("early (τ ≤ 0.3)", [k for k, t in enumerate(taus) if t <= 0.3 + 1e-9]),
             ("middle (0.3 < τ ≤ 0.6)", [k for k, t in enumerate(taus)
                                          if 0.3 + 1e-9 < t <= 0.6 + 1e-9]),
             ("late (τ > 0.6)", [k for k, t in enumerate(taus) if t > 0.6 + 1e-9])]
    return [(name, idx) for name, idx in bands if idx]


def _class_lines(doc: dict[str, Any], names: Sequence[str]) -> list[str]:
    """Per-class pooled F1 of every configuration (more than two classes)."""
    classes = doc.get("classes") or []
    names = [n for n in names if doc["configs"][n].get("pooled_f1_per_class")]
    if len(classes) <= 2 or not names:
        return []
    taus = doc["taus"]
    lines = [f"## Per-class F1{_tag(doc)}", "",
             f"{len(classes)} classes, label i is `classes[i]`: "
             + ", ".join(f"{i} `{c}`" for i, c in enumerate(classes))
             + f" (`{classes[0]}` the background). `f1` in results.json is the macro-F1. "
               "Each table: the F1 of every class over all leave-one-subject-out predictions "
               "of all folds together (– where a class is neither true nor predicted); the "
               "confusion matrices per τ band are the figures `confusion_<configuration>.png`.",
             ""]
    for n in names:
        per = doc["configs"][n]["pooled_f1_per_class"]
        lines += [f"**`{n}`**", "", "| class | " + " | ".join(f"τ={t:g}" for t in taus) + " |",
                  "|---|" + "---:|" * len(taus)]
        for c in classes:
            lines.append(f"| {c} | " + " | ".join("–" if v is None else f"{v:.3f}"
                                                  for v in per.get(c, [])) + " |")
        lines.append("")
    return lines


def _interval_lines(doc: dict[str, Any], names: Sequence[str]) -> list[str]:
    """The set-valued decision with abstention, with its own metric."""
    names = [n for n in names if doc["configs"][n].get("interval_decision")]
    if not names:
        return []
    taus = doc["taus"]
    lines = [f"**Set-valued decision with abstention{_tag(doc)}** — interval dominance "
             f"(`evidence.decide(method=\"interval\")`) on the same fused masses: a class is "
             f"chosen only where no other class's plausibility reaches its belief, else the "
             f"fusion abstains. Per τ, over all folds: coverage (fraction decided) / accuracy "
             f"on the decided segments.", "",
             "| configuration | " + " | ".join(f"τ={t:g}" for t in taus) + " |",
             "|---|" + "---:|" * len(taus)]
    for n in names:
        iv = doc["configs"][n]["interval_decision"]
        cells = [f"{100 * c:.0f} % / {'–' if a is None else f'{a:.3f}'}"
                 for c, a in zip(iv["coverage"], iv["accuracy_decided"], strict=True)]
        lines.append(f"| `{n}` | " + " | ".join(cells) + " |")
    return lines + [""]


def _dropout_compare_lines(doc: dict[str, Any]) -> list[str]:
    """Fused against single models under the same dropout: how much pooled F1 each loses."""
    drop = doc.get("dropout", {})
    names = [n for n in drop if all(e.get("pooled_f1") for e in drop[n].values())]
    if len(names) < 2:
        return []
    taus = doc["taus"]
    k3 = min(range(len(taus)), key=lambda k: abs(taus[k] - 0.3))
    scen = [sc for sc in drop[names[0]] if sc != "none" and all(sc in drop[n] for n in names)]
    lines = [f"**Dropout: fused against single models{_tag(doc)}** — pooled F1 averaged over τ "
             f"(and at τ = {taus[k3]:g}) with every sensor, and its drop under each scenario. "
             f"The single all-channel models are fed the lost sensor's channels as their "
             f"training means, and over random bursts the sensor's last delivered values "
             f"(`earlyturn.models._Imputer`); the fusion's per-sensor sources of the lost "
             f"sensor go vacuous, and its all-channel sources read the same imputed "
             f"channels.", "",
             "| scenario | " + " | ".join(f"`{n}` mean (τ={taus[k3]:g})" for n in names) + " |",
             "|---|" + "---:|" * len(names)]

    def mean(v: list[Any]) -> float:
        return float(np.mean([x if x is not None else 0.0 for x in v]))

    base = {n: drop[n]["none"]["pooled_f1"] for n in names}
    lines.append("| none | " + " | ".join(
        f"{mean(base[n]):.3f} ({(base[n][k3] or 0):.3f})" for n in names) + " |")
    for sc in scen:
        cells = []
        for n in names:
            v = drop[n][sc]["pooled_f1"]
            cells.append(f"−{mean(base[n]) - mean(v):.3f} (−{(base[n][k3] or 0) - (v[k3] or 0):.3f})")
        lines.append(f"| {sc} | " + " | ".join(cells) + " |")
    return lines + [""]


def _diagnostic_lines(doc: dict[str, Any]) -> list[str]:
    lines: list[str] = []
    for name, dg in doc.get("diagnostics", {}).items():
        taus = dg["taus"]
        head = "| | " + " | ".join(f"τ={t:g}" for t in taus) + " |"
        rule = "|---|" + "---:|" * len(taus)
        lines += [f"## What the evidence of `{name}` is worth{_tag(doc)}", "",
                  "Each source alone and each step of the fusion, pooled over the test "
                  "subjects of every fold: F1 of class 1 (arg-max of the pignistic "
                  "probability), negative log-likelihood of the true class (NLL) and expected "
                  "calibration error (ECE, 10 bins).", ""]
        for metric in ("f1", "nll", "ece"):
            lines += [f"**{metric.upper()}**", "", head, rule]
            for group in ("sources", "steps"):
                for src, m in dg[group].items():
                    label = f"`{src}`" if group == "sources" else f"fusion: {src}"
                    lines.append(f"| {label} | " + " | ".join(
                        "–" if v is None else f"{v:.3f}" for v in m[metric]) + " |")
            lines.append("")
        cov = dg.get("coverage", {})
        if cov:
            lines += [f"**Coverage of [bel, pl] of class 1**: in "
                      f"{100 * cov['covered_fraction']:.1f} % of the frames (binned by the fused "
                      f"BetP) the observed frequency of class 1 lies between the bin's mean "
                      f"belief and mean plausibility (in "
                      f"{100 * cov.get('consistent_fraction', float('nan')):.1f} % the interval "
                      f"meets the 95 % Wilson interval of that frequency); mean width pl − bel "
                      f"{cov['mean_width']:.3f}. Mean conflict K over all test frames "
                      f"{dg.get('conflict_mean', float('nan')):.3f}.", ""]
        fl = dg.get("faults")
        if fl:
            heads = {"conflict": "AUROC (K)", "disagreement": "AUROC (disagreement)",
                     "health": "AUROC (sensor-health alarm)"}
            cols = [w for w in heads if w in fl["pooled"]]
            lines += ["**Fault alarm** — AUROC of flagging the frames after a fault injected "
                      "into one sensor (against the same frames without it), by the fused "
                      "conflict K, by the largest per-source disagreement, and by the "
                      "sensor-health alarm (belief that some sensor is faulty, from "
                      "`predictors.health.SensorHealth`, trained on healthy training subjects "
                      "only).", "",
                      "| fault | " + " | ".join(heads[w] for w in cols) + " |",
                      "|---|" + "---:|" * len(cols)]
            rows = list(fl["by_kind"].items()) + [("**pooled**", fl["pooled"])]
            for kind, v in rows:
                lines.append(f"| {kind} | " + " | ".join(
                    "–" if v.get(w) is None else f"{v[w]:.3f}" for w in cols) + " |")
            lines.append("")
    return lines


def _task_lines(key: str, task: dict[str, Any]) -> list[str]:
    """The section of another task (``tasks.<key>`` of results.json)."""
    names = list(task.get("configs", {}))
    classes = task.get("classes") or []
    run = task.get("run") or {}
    lines = [f"## Task `{key}`: {task.get('title', key)}{_tag(task)}", "",
             f"Classes ({len(classes)}): " + ", ".join(f"`{c}`" for c in classes)
             + f"; segments per class: {task.get('dataset', {}).get('per_class')}; "
               f"`f1` is the {task.get('f1_kind', 'f1')}. In results.json under "
               f"`tasks.{key}` (the top level's layout)."]
    if run.get("note"):
        lines[-1] += " " + run["note"]
    lines.append("")
    lines += _pooled_table(task, names)
    lines += _f1_table(task, names, f"Task {key}")
    lines += _early_table(task, names, f"Task {key}")
    lines += _interval_lines(task, names)
    lines += _class_lines(task, names)
    if task.get("chance"):
        lines += ["### " + line[3:] if line.startswith("## ") else line
                  for line in _chance_lines(task)]
    return lines


def render_markdown(doc: dict[str, Any], figures: Sequence[str] = ()) -> str:
    """The Markdown report of a results document."""
    ds = doc["dataset"]
    lines = ["# earlyturn report" + _tag(doc), ""]
    if ds.get("simulated"):
        lines += ["> **Simulated data.** Every number below comes from the simulated operating "
                  "room of `earlyturn.data` (a model written from the paper's description), not "
                  "from the paper's recordings, which are not public. The numbers say how the "
                  "methods behave on that simulation; they are not a replication of the paper's "
                  "figures.", ""]
    lines += ["## Data", "",
              f"- dataset: {ds.get('name')} ({'simulated' if ds.get('simulated') else 'recorded'})"
              f"{', ' + str(ds['path']) if ds.get('path') else ''}",
              f"- segments: {ds.get('n_segments')} (per class: {ds.get('per_class')}), "
              f"subjects: {len(ds.get('subjects', []))}, sensors: {', '.join(ds.get('sensors', []))}, "
              f"{ds.get('n_channels')} channels at {ds.get('frame_rate')} frames/s",
              f"- evaluation: leave-one-subject-out, {len(doc['folds'])} folds; prediction at τ "
              f"from the first ceil(τL) frames", ""]
    exps = doc.get("experiments")
    if exps:
        for key, e in exps.items():
            names = [n for n in e["configs"] if n in doc["configs"]]
            lines += [f"## {e['title']}", "", f"Paper: {e['paper']}.", ""]
            if key == "dropout":
                lines += _dropout_lines(doc)
                continue
            lines += _f1_table(doc, names, e["title"])
            lines += _early_table(doc, names, e["title"])
            lines += _sig_lines(e.get("significance"))
    else:
        names = list(doc["configs"])
        lines += ["## Results", ""]
        lines += _pooled_table(doc, names)
        lines += _f1_table(doc, names, "Configurations")
        lines += _early_table(doc, names, "Configurations")
        lines += _interval_lines(doc, names)
        lines += _class_lines(doc, names)
        if doc.get("significance"):
            lines += _sig_lines(doc["significance"])
        lines += _dropout_lines(doc)
    lines += _dropout_compare_lines(doc)
    lines += _diagnostic_lines(doc)
    if doc.get("chance"):
        lines += _chance_lines(doc)
    for key, task in (doc.get("tasks") or {}).items():
        lines += _task_lines(key, task)
    lines += ["## Human baseline", "", HUMAN_BASELINE_NOTE, ""]
    if figures:
        lines += ["## Figures" + _tag(doc), ""]
        lines += [f"![{Path(f).stem}]({Path(f).name})" for f in figures]
        lines.append("")
    run = doc.get("run", {})
    lines += ["## How this was made", ""]
    if run.get("command"):
        lines.append(f"- command: `{run['command']}`")
    if run.get("wall_seconds") is not None:
        lines.append(f"- evaluation wall time: {run['wall_seconds']:.0f} s"
                     + (f" (total {run['total_seconds']:.0f} s)" if run.get("total_seconds")
                        else ""))
    for key in ("preset", "backend", "n_jobs", "version", "created"):
        if run.get(key) is not None:
            lines.append(f"- {key}: {run[key]}")
    lines.append("- configurations: see `results.json` (`configs.<name>.settings`)")
    return "\n".join(lines) + "\n"


# ---------------------------------------------------------------------------------------
# figures
# ---------------------------------------------------------------------------------------

def _plt() -> Any:
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def _save(fig: Any, path: Path) -> Path:
    try:
        return atomic_write(path, lambda f: fig.savefig(f, dpi=110, bbox_inches="tight",
                                                        format="png"), parents=True)
    finally:
        _plt().close(fig)


def plot_f1(doc: dict[str, Any], names: Sequence[str], path: Path, title: str,
            dashed: Sequence[str] = ()) -> Path:
    """F1 against τ with standard-error bars, one line per configuration."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    taus = np.asarray(doc["taus"]) * 100
    for n in names:
        c = doc["configs"][n]
        mean = np.asarray(c["f1"]["mean"], dtype=float)
        se = np.asarray(c["f1"]["se"], dtype=float)
        ax.errorbar(taus, mean, yerr=se, capsize=3, marker="o", ms=3,
                    ls="--" if n in dashed else "-", label=f"{n} ({c['label']})")
    ax.set_xlabel("τ: observed fraction of the segment (%)")
    ax.set_ylabel(("macro-F1" if _macro(doc) else "F1") + " (mean ± SE over folds)")
    ax.set_title(title + _tag(doc))
    ax.set_xticks(taus)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="lower right")
    return _save(fig, path)


def plot_pof_poc(doc: dict[str, Any], names: Sequence[str], path: Path, title: str) -> Path:
    """PoF and PoC bars (percent of the segment) with standard-error ticks."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(max(4.5, 0.9 * len(names) + 2), 4.0))
    x = np.arange(len(names))
    w = 0.38
    for k, (key, lab) in enumerate((("pof", "PoF"), ("poc", "PoC"))):
        mean = [100 * doc["configs"][n][key]["mean"] for n in names]
        se = [100 * doc["configs"][n][key]["se"] for n in names]
        ax.bar(x + (k - 0.5) * w, mean, w, yerr=se, capsize=3, label=lab)
    ax.set_xticks(x)
    ax.set_xticklabels(names, rotation=30, ha="right", fontsize=8)
    ax.set_ylabel("% of the segment (lower is better)")
    ax.set_title(title + _tag(doc))
    ax.legend()
    ax.grid(axis="y", alpha=0.3)
    return _save(fig, path)


def plot_dropout(doc: dict[str, Any], name: str, path: Path) -> Path:
    """Mean F1 over τ per dropout scenario (bars) and F1 against τ (lines)."""
    plt = _plt()
    scen = doc["dropout"][name]
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(11, 4.2))
    names = list(scen)
    means = [float(np.mean(scen[s]["f1"]["mean"])) for s in names]
    colors = ["tab:green" if s == "none" else "tab:grey" if s.startswith("only:")
              else "tab:red" if s.startswith("lost:") else "tab:orange" for s in names]
    a1.bar(range(len(names)), means, color=colors)
    a1.set_xticks(range(len(names)))
    a1.set_xticklabels(names, rotation=40, ha="right", fontsize=8)
    a1.set_ylabel("F1 averaged over τ")
    a1.set_title(f"Sensor dropout, {name}" + _tag(doc), fontsize=9)
    a1.grid(axis="y", alpha=0.3)
    taus = np.asarray(doc["taus"]) * 100
    for s in names:
        e = scen[s]
        a2.errorbar(taus, e["f1"]["mean"], yerr=e["f1"]["se"], capsize=2, marker=".",
                    ls=":" if s.startswith("only:") else "-", label=s)
    a2.set_xlabel("τ (%)")
    a2.set_ylabel("F1 (mean ± SE)")
    a2.set_title("F1 against τ per scenario" + _tag(doc), fontsize=9)
    a2.legend(fontsize=6, ncol=2)
    a2.grid(alpha=0.3)
    return _save(fig, path)


def plot_belief(times: np.ndarray, belief: np.ndarray, plausibility: np.ndarray,
                conflict: np.ndarray, path: str | Path, *, requests: Sequence[tuple[float, float]] = (),
                dropouts: dict[str, Sequence[tuple[float, float]]] | None = None,
                title: str = "Per-frame fused belief", simulated: bool = False,
                hypothesis: str = "requesting") -> Path:
    """Per-frame belief, plausibility and conflict, with request and dropout spans marked.

    Parameters
    ----------
    times : ndarray, shape (T,)
        Frame times in seconds.
    belief, plausibility : ndarray, shape (T,)
        bel and pl of ``hypothesis`` per frame.
    conflict : ndarray, shape (T,)
        Conflict K per frame.
    requests : sequence of (start, end)
        True request periods (seconds), shaded.
    dropouts : dict, optional
        ``sensor -> [(start, end), ...]``, drawn as bars under the plot.
    """
    plt = _plt()
    dropouts = dropouts or {}
    fig, (ax, ax2) = plt.subplots(2, 1, figsize=(11, 4.8), sharex=True,
                                  gridspec_kw={"height_ratios": [3, 1]})
    for k, (s, e) in enumerate(requests):
        ax.axvspan(s, e, color="tab:green", alpha=0.15, lw=0,
                   label="true request period" if k == 0 else None)
    ax.fill_between(times, belief, plausibility, color="tab:blue", alpha=0.25,
                    label=f"[bel, pl]({hypothesis})")
    ax.plot(times, belief, color="tab:blue", lw=0.8, label=f"bel({hypothesis})")
    ax.plot(times, plausibility, color="tab:blue", lw=0.5, ls="--", label=f"pl({hypothesis})")
    ax.plot(times, conflict, color="tab:red", lw=0.6, label="conflict K")
    ax.set_ylim(-0.02, 1.02)
    ax.set_ylabel("belief / conflict")
    ax.set_title(title + (f" ({SIMULATED})" if simulated else ""))
    ax.legend(fontsize=7, loc="upper right", ncol=3)
    names = list(dropouts)
    for i, n in enumerate(names):
        for s, e in dropouts[n]:
            ax2.broken_barh([(s, max(e - s, 1e-3))], (i - 0.4, 0.8), color="tab:orange")
    ax2.set_yticks(range(len(names)))
    ax2.set_yticklabels(names or [""], fontsize=8)
    ax2.set_ylim(-0.6, max(len(names), 1) - 0.4)
    ax2.set_xlabel("time (s)")
    ax2.set_ylabel("dropped", fontsize=8)
    return _save(fig, Path(path))


def draw_figures(doc: dict[str, Any], directory: str | Path) -> list[Path]:
    """Every figure the results support, written as PNGs into ``directory``."""
    d = Path(directory)
    out: list[Path] = []
    exps = doc.get("experiments")
    if exps:
        for key, e in exps.items():
            names = [n for n in e["configs"] if n in doc["configs"]]
            if key == "dropout":
                for n in names:
                    if n in doc.get("dropout", {}):
                        out.append(plot_dropout(doc, n, d / f"dropout_{n}.png"))
                continue
            dashed = [n for n in names if n.startswith(("dtw", "lstm_bte"))]
            out.append(plot_f1(doc, names, d / f"f1_{key}.png", e["title"], dashed=dashed))
            out.append(plot_pof_poc(doc, names, d / f"pof_poc_{key}.png", e["title"]))
    else:
        names = list(doc["configs"])
        dashed = [n for n in names if doc["configs"][n]["kind"] == "dtw"]
        out.append(plot_f1(doc, names, d / "f1_tau.png", "F1 against τ", dashed=dashed))
        out.append(plot_pof_poc(doc, names, d / "pof_poc.png", "PoF and PoC"))
        fusion = [n for n in names if doc["configs"][n]["kind"] == "fusion"]
        if len(fusion) > 1:
            out.append(plot_f1(doc, fusion, d / "f1_fusion.png", "Fusion configurations"))
        for n in doc.get("dropout", {}):
            out.append(plot_dropout(doc, n, d / f"dropout_{n}.png"))
    if len(doc.get("classes") or []) > 2:
        for n, c in doc["configs"].items():
            if c.get("confusion"):
                out.append(plot_confusion(doc, n, d / f"confusion_{n}.png"))
    for n, dg in doc.get("diagnostics", {}).items():
        if dg.get("reliability_diagram"):
            out.append(plot_reliability(doc, n, d / f"reliability_{n}.png"))
    for key, task in (doc.get("tasks") or {}).items():
        names = list(task.get("configs", {}))
        dashed = [n for n in names if task["configs"][n]["kind"] == "dtw"]
        out.append(plot_f1(task, names, d / f"{key}_f1_tau.png",
                           f"{task.get('title', key)}: {_f1_word(task)} against τ",
                           dashed=dashed))
        if len(task.get("classes") or []) > 2:
            for n, c in task["configs"].items():
                if c.get("confusion"):
                    out.append(plot_confusion(task, n, d / f"{key}_confusion_{n}.png"))
    return out


def plot_confusion(doc: dict[str, Any], name: str, path: Path) -> Path:
    """Confusion matrices of a configuration, one panel per τ band (counts summed over the
    band's τ, rows normalised to the true class); the last column is no decision."""
    plt = _plt()
    classes = list(doc["classes"])
    conf = np.asarray(doc["configs"][name]["confusion"], dtype=float)  # (n_taus, k, k+1)
    bands = _band_indices(doc["taus"])
    k = len(classes)
    fig, axes = plt.subplots(1, len(bands), figsize=(4.2 * len(bands) + 0.6, 0.45 * k + 2.4),
                             squeeze=False)
    for ax, (label, idx) in zip(axes[0], bands, strict=True):
        m = conf[idx].sum(axis=0)
        rows = m.sum(axis=1, keepdims=True)
        frac = np.divide(m, rows, out=np.zeros_like(m), where=rows > 0)
        ax.imshow(frac, vmin=0, vmax=1, cmap="Blues")
        for i in range(k):
            for j in range(k + 1):
                if m[i, j]:
                    ax.text(j, i, f"{frac[i, j]:.2f}", ha="center", va="center", fontsize=6,
                            color="white" if frac[i, j] > 0.6 else "black")
        ax.set_xticks(range(k + 1))
        ax.set_xticklabels(classes + ["none"], rotation=45, ha="right", fontsize=7)
        ax.set_yticks(range(k))
        ax.set_yticklabels(classes if ax is axes[0][0] else [], fontsize=7)
        ax.set_xlabel("predicted", fontsize=8)
        ax.set_title(label, fontsize=9)
    axes[0][0].set_ylabel("true class", fontsize=8)
    fig.suptitle(f"Confusion, {name}{_tag(doc)} (row fractions; all folds)", fontsize=10)
    return _save(fig, path)


def plot_reliability(doc: dict[str, Any], name: str, path: Path) -> Path:
    """Reliability diagram of every source and of the learned fusion (all τ pooled)."""
    plt = _plt()
    dg = doc["diagnostics"][name]
    fig, ax = plt.subplots(figsize=(6.0, 5.5))
    ax.plot([0, 1], [0, 1], color="0.6", lw=1, ls=":")
    for src, r in dg["reliability_diagram"].items():
        fused = src == "learned fusion"
        ax.plot(r["predicted"], r["observed"], marker="o", ms=3,
                lw=2.5 if fused else 1.0, color="black" if fused else None, label=src)
    ax.set_xlabel("predicted P(class 1)")
    ax.set_ylabel("observed frequency of class 1")
    ax.set_title(f"Reliability, {name}{_tag(doc)}")
    ax.legend(fontsize=7, ncol=2)
    return _save(fig, path)


def write_report(doc: dict[str, Any], directory: str | Path,
                 extra_figures: Sequence[str | Path] = ()) -> Path:
    """Write results.json, the figures and report.md into ``directory``; returns report.md."""
    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    write_results(doc, d)
    figs = [str(p) for p in draw_figures(doc, d)] + [str(p) for p in extra_figures]
    return atomic_write_text(d / "report.md", render_markdown(doc, figs))


def render(directory: str | Path) -> Path:
    """Rebuild report.md and the figures from the directory's results.json."""
    doc = read_results(directory)
    extra = sorted(str(p) for p in Path(directory).glob("belief*.png"))
    return write_report(doc, directory, extra_figures=extra)
