"""``report.md`` and ``report.json`` of ``vlascope evaluate``, in the paper's table forms.

Both are rendered from the evaluation's ``results`` dict alone, with no clock and no
environment in them, so the same results give the same bytes. Undefined metrics (a
class absent from the cohort) are ``null`` in JSON and "--" in Markdown, as in the
paper's tables.
"""

from __future__ import annotations

import json
from collections.abc import Mapping

from vlascope_gym.taxonomy import IN_DISTRIBUTION, SHIFT_TYPES

DASH = "--"


def to_json(results: dict) -> str:
    """``results`` as JSON text (sorted keys, no NaN)."""
    return json.dumps(results, indent=1, sort_keys=True, allow_nan=False) + "\n"


def auc(x) -> str:
    return DASH if x is None else f"{x:.4f}"


def pct(x) -> str:
    return DASH if x is None else f"{100 * x:.2f}"


def _table(header: list[str], rows: list[list[str]], align: str | None = None) -> str:
    align = align or "l" + "r" * (len(header) - 1)
    marks = {"l": ":---", "r": "---:", "c": ":---:"}
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join(marks[a] for a in align) + "|"]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines)


def _metrics(x: dict) -> list[str]:
    """ROC-AUC, TPR, FPR, F1 cells of a binary report."""
    return [auc(x["roc_auc"]), pct(x["tpr"]), pct(x["fpr"]), pct(x["f1"])]


def _frac(a: int, b: int) -> str:
    return f"{a}/{b}"


def gate_rule(r: dict) -> str:
    """The gate the report's settings describe: ``d(z0) > t``, or a type gate's probability."""
    model = r.get("settings", {}).get("model", {})
    rule = f"d(z0) > {model.get('ood_threshold', 0.5):g}"
    gates = model.get("type_gates") or {}
    parts = [rule, *(f"p({t}) > {v:g}" for t, v in gates.items())]
    if model.get("type_gate_fpr") is not None:
        parts.append(
            f"p(type) above that type's gate calibrated on the training in-distribution "
            f"rollouts (type_gate_fpr = {model['type_gate_fpr']:g})"
        )
    return " or ".join(parts)


def ood_table(r: dict) -> str:
    ood = r["ood"]
    top = _table(
        ["ROC-AUC", "TPR (%)", "FPR (%)", "Type accuracy (%)", "Macro-F1"],
        [
            [
                auc(ood["roc_auc"]),
                pct(ood["tpr"]),
                pct(ood["fpr"]),
                pct(ood["type_accuracy"]),
                auc(ood["type_macro_f1"]),
            ]
        ],
        "rrrrr",
    )
    rows = []
    for t in SHIFT_TYPES:
        p = ood["per_type"].get(t)
        if p is not None:
            rows.append(
                [t.capitalize(), str(p["n"]), pct(p["detection_tpr"]), pct(p["type_accuracy"])]
            )
    per_type = _table(["OOD type", "Rollouts", "Detection TPR (%)", "Type accuracy (%)"], rows)
    parts = [top, per_type]
    cos = ood.get("cosine_nn")  # present when the evaluation ran the cosine baseline
    if cos is not None:
        refs = sorted(set((cos.get("n_reference") or {}).values()))
        ref_text = ", ".join(map(str, refs)) or DASH
        parts.append(
            f"ID-only cosine 1-nearest-neighbour baseline (1 - max cosine similarity to the "
            f"training tasks' in-distribution z0, L2-normalised, no text weighting): ROC-AUC "
            f"**{auc(cos['roc_auc'])}** on the same {cos['n']} held-out initial inputs "
            f"(reference sets of {ref_text} in-distribution inputs per fold)."
        )
    counts = (
        f"Detection on all {ood['n_id'] + ood['n_ood']} initial inputs ({ood['n_id']} "
        f"in-distribution, {ood['n_ood']} shifted), gate {gate_rule(r)}; type "
        "classification on the shifted ones, independently of the gate."
    )
    return "\n\n".join([counts, *parts])


def risk_table(r: dict) -> str:
    rows = [
        [str(x["step"]), str(x["n_success"]), str(x["n_failure"]), *_metrics(x)] for x in r["risk"]
    ]
    note = (
        "S/F: eventual successes/failures still active (T > step), shifted rollouts only, "
        "independently of the gate; alarm at risk >= 0.5. Dashes denote undefined metrics."
    )
    header = ["Step", "S", "F", "ROC-AUC", "TPR (%)", "FPR (%)", "F1 (%)"]
    return _table(header, rows, "rrrrrrr") + "\n\n" + note


def progress_table(r: dict) -> str:
    rows = [
        [f"{100 * x['fraction']:g}%", str(x["n_success"] + x["n_failure"]), str(x["n_unscored"])]
        + _metrics(x)
        for x in r["progress"]
    ]
    note = (
        "Each shifted rollout at floor(fraction x (T - 1)) actions; 100% is the final scored "
        "prefix T - 1. Unscored: rollouts whose checkpoint falls before k_min."
    )
    header = ["Progress", "Rollouts", "Unscored", "ROC-AUC", "TPR (%)", "FPR (%)", "F1 (%)"]
    return _table(header, rows) + "\n\n" + note


def alarm_text(r: dict) -> str:
    a = r["alarms"]
    ever, cur, gated, ex, allr = a["ever"], a["current"], a["gated"], a["excluded"], a["all"]
    k = a["step"]
    lines = [
        f"- **Ever-alarm by step {k}** (risk >= 0.5 at any scored step up to {k}): "
        f"{_frac(ever['n_failure_alarmed'], ever['n_failure'])} failures and "
        f"{_frac(ever['n_success_alarmed'], ever['n_success'])} successes, i.e. recall "
        f"{pct(ever['recall'])} % and a false-alarm fraction of "
        f"{pct(ever['false_alarm_fraction'])} %.",
        f"- **Current step-{k} decision**: TPR {pct(cur['tpr'])} %, FPR {pct(cur['fpr'])} % "
        f"(on the {cur['n_success'] + cur['n_failure']} shifted rollouts active at step {k}).",
        f"- **Gated** (gate-admitted only): step-{k} ROC-AUC {auc(gated['roc_auc'])} on "
        f"{gated['n_success'] + gated['n_failure']} admitted rollouts, against "
        f"{auc(allr['roc_auc'])} on all {allr['n_success'] + allr['n_failure']}. The gate "
        f"excludes {ex['n']} active shifted rollouts, {ex['n_failure']} of them eventual "
        "failures that receive no risk score under gated operation.",
    ]
    return "\n".join(lines)


def _variant_rows(rows: list[dict]) -> list[list[str]]:
    return [[x["label"], *_metrics(x)] for x in rows]


def ablation_table(r: dict) -> str:
    out = []
    step = r["settings"]["ablation_step"]
    for group in dict.fromkeys(x["group"] for x in r["ablations"]):
        rows = [x for x in r["ablations"] if x["group"] == group]
        out.append(
            f"*{group}*\n\n"
            + _table(["Model", "ROC-AUC", "TPR (%)", "FPR (%)", "F1 (%)"], _variant_rows(rows))
        )
    note = (
        f"All variants retrained on the same leave-one-task-out folds and evaluated at step "
        f'{step}; Type denotes the predicted OOD category; C = 1 for all. "Actions + Type" is '
        'the same model as "w/o Cumulative representation".'
    )
    return "\n\n".join(out) + "\n\n" + note


def aggregation_table(r: dict) -> str:
    rows = []
    for x in r["aggregations"]:
        by = x["roc_auc_by_step"]
        change = x["mean_abs_risk_change"]
        rows.append(
            [
                x["label"],
                *(auc(by[k]) for k in sorted(by, key=int)),
                *_metrics(x)[1:],
                DASH if change is None else f"{100 * change:.2f}",
            ]
        )
    steps = sorted(r["aggregations"][0]["roc_auc_by_step"], key=int) if r["aggregations"] else []
    step = r["settings"]["ablation_step"]
    header = [
        "Representation aggregation",
        *(f"ROC-AUC @{k}" for k in steps),
        f"TPR @{step} (%)",
        f"FPR @{step} (%)",
        f"F1 @{step} (%)",
        "Mean abs. risk change (pp)",
    ]
    note = (
        "The aggregation applies to the execution-step representation; action features are "
        "always prefix statistics. Mean absolute change of the risk between adjacent scored "
        "steps, pooled over every shifted rollout, in percentage points; no output smoothing."
    )
    return _table(header, rows) + "\n\n" + note


def failure_table(r: dict) -> str:
    rates = r["failure_rates"]
    rows = []
    for c in (IN_DISTRIBUTION, *SHIFT_TYPES):
        if c in rates:
            x = rates[c]
            label = "In-distribution" if c == IN_DISTRIBUTION else c.capitalize()
            rows.append([label, str(x["n"]), str(x["n_failure"]), pct(x["failure_rate"])])
    return _table(["Category", "Rollouts", "Failures", "Failure rate (%)"], rows)


def conformal_text(r: dict) -> str:
    c = r["conformal"]
    h = c["held_out"]
    first, last = h["steps"]
    if c.get("threshold") is None:
        head = f"- No conformal threshold: {c['note']}"
    else:
        ins = c["in_sample"]
        head = (
            f"- **Threshold {c['threshold']:.4f}** (alpha = {c['alpha']}, calibrated on "
            f"n = {c['n']} successful held-out shifted rollouts; alarm when the risk exceeds "
            f"it at any step {first}-{last}). This is what `vlascope train` stores in the "
            "bundle.\n"
            f"- On its own calibration set: false-alarm rate {pct(ins['false_alarm_rate'])} % "
            f"({_frac(ins['n_success_alarmed'], ins['n_success'])}), recall "
            f"{pct(ins['recall'])} % ({_frac(ins['n_failure_alarmed'], ins['n_failure'])})."
        )
    held = (
        f"- **On held-out tasks** (each task's threshold calibrated on the other tasks' "
        f"successes): false-alarm rate {pct(h['false_alarm_rate'])} % "
        f"({_frac(h['n_success_alarmed'], h['n_success'])}), recall {pct(h['recall'])} % "
        f"({_frac(h['n_failure_alarmed'], h['n_failure'])}); target false-alarm rate at most "
        f"{100 * h['alpha']:g} %."
    )
    skipped = "".join(
        f"\n- Task {s['task_id']} left out of the held-out check: {s['reason']}"
        for s in h["skipped"]
    )
    return head + "\n" + held + skipped


def baseline_table(r: dict) -> str:
    steps = ("30", "60")
    rows = []
    for b in r["baselines"]:
        cells = [b["label"]]
        for k in steps:
            mean, std = b["roc_auc"].get(k), b["roc_auc_std"].get(k)
            cells.append(auc(mean) + (f" ± {std:.4f}" if mean is not None and std else ""))
            ms = b["latency_ms"].get(k)
            cells.append("n/a" if ms is None else f"{ms:.3f}")
        rows.append(cells)
    by_step = {x["step"]: x for x in r["risk"]}
    curve = r["curves"]["roc_auc_by_step"]
    method = dict(zip(curve["steps"], curve["roc_auc"], strict=True))
    cells = ["**VLA-Scope**"]
    method_ms = r.get("method_latency_ms") or {}
    for k in steps:
        ms = method_ms.get(k)
        cells += [
            auc(method.get(int(k), (by_step.get(int(k)) or {}).get("roc_auc"))),
            "n/a" if ms is None else f"{ms:.3f}",
        ]
    rows.append(cells)
    header = ["Method", "ROC-AUC @30", "Latency @30 (ms)", "ROC-AUC @60", "Latency @60 (ms)"]
    note = (
        "Baselines retrained on the same rollouts and outer task splits (mean ± std over "
        "seeds where they are seeded). Latency: median CPU time of the k-th streaming "
        "update of one rollout (warm, inputs and models in memory), the method's session "
        "and each baseline's session timed the same way on the same held-out cases "
        "(`vlascope_gym.baselines.latency`); `benchmarks/baseline_latency.py` also times "
        "recomputing from scratch."
    )
    settings = (r.get("baseline_protocol") or {}).get("settings")
    if settings:
        budget = ", ".join(f"{k} {v}" for k, v in (settings.get("epochs") or {}).items())
        note += (
            f" Seeds {', '.join(map(str, settings['seeds']))}; training epochs: "
            f"{budget or 'n/a'} (None: the full default, ActProbe 400, SAFE 1000)."
        )
    return _table(header, rows) + "\n\n" + note


def _ci(entry: dict | None) -> str:
    if not entry or entry.get("roc_auc") is None:
        return DASH
    lo_hi = entry.get("ci95")
    text = auc(entry["roc_auc"])
    return text if lo_hi is None else f"{text} [{lo_hi[0]:.3f}, {lo_hi[1]:.3f}]"


def headline_text(r: dict) -> str:
    """The headline: every scorer's held-out ROC-AUC at 10 / 30 / 60 with paired bootstrap
    intervals, then early abort, calibration and the gate."""
    h, iv = r["headline"], r["beyond"]["intervals"]
    steps = [str(k) for k in iv["steps"]]
    rows = []
    # The method and the selected predictor first, then the baselines, then the grid's
    # fixed candidates (for reference), whatever order the JSON kept.
    first = ["vla-scope", "selected", *(b["name"] for b in r.get("baselines", []))]
    order = [n for n in first if n in iv["scorers"]]
    order += sorted(n for n in iv["scorers"] if n not in order)
    for name in order:
        by_step = iv["scorers"][name]
        label = f"**{name}**" if name == h["best"] else name
        diff = [by_step[k].get("minus_reference_ci95") for k in steps]
        rows.append(
            [label]
            + [_ci(by_step[k]) for k in steps]
            + ["; ".join(DASH if d is None else f"[{d[0]:+.3f}, {d[1]:+.3f}]" for d in diff)]
        )
    table = _table(
        ["Scorer"] + [f"ROC-AUC @{k} [95 % CI]" for k in steps] + ["minus vla-scope @10; @30; @60"],
        rows,
    )
    abort = h["early_abort"]
    abort_rows = [
        [a, pct(v["failed_steps_saved"]), pct(v["false_alarm_rate"]), pct(v["recall"])]
        for a, v in abort.items()
    ]
    abort_table = _table(
        ["alpha", "Failed rollouts' steps saved (%)", "False alarms (%)", "Recall (%)"],
        abort_rows,
    )
    tpr = ", ".join(f"{t} {pct(v)} %" for t, v in h["ood_tpr_by_type"].items())
    fresh = h["id_fpr_fresh_seeds"]
    return (
        f"{h['rollouts']} rollouts of the `{h['agent']}` agent. Risk ROC-AUC on the held-out "
        f"tasks' shifted rollouts, paired bootstrap 95 % intervals over rollouts "
        f"({iv['n_boot']} resamples shared by every scorer; a baseline's from its first "
        f"seed); the last column is the interval of each scorer's AUC minus VLA-Scope's. "
        f"Best (mean over the steps, among the method, the selected predictor and the "
        f"baselines; the grid's fixed candidates are listed for reference): "
        f"**{h['best']}**.\n\n" + table + f'\n\nEarly abort (`on_alarm="truncate"`) with the '
        f"{iv['early_abort_scorer']} predictor, each held-out task's conformal threshold "
        "calibrated on the other tasks' successes:\n\n"
        + abort_table
        + f"\n\nCalibration (ECE, 10 bins): step 30 {auc(h['ece'].get('30'))}, step 60 "
        f"{auc(h['ece'].get('60'))}. OOD ROC-AUC {auc(h['ood_auc'])}, type accuracy "
        f"{pct(h['type_accuracy'])} %; gate ({gate_rule(r)}) TPR by type: {tpr}; "
        f"in-distribution FPR on fresh seeds of the training tasks: "
        f"{DASH if fresh is None else pct(fresh) + ' %'}, on the held-out tasks' "
        f"in-distribution rollouts: {pct(r['ood']['fpr'])} %."
    )


def selection_text(r: dict) -> str:
    """The selection grid's held-out AUCs, each task's choice, and calibration."""
    b = r["beyond"]
    steps = [str(k) for k in b["selection_steps"]]
    rows = [[n] + [auc(d.get(k)) for k in steps] for n, d in b["candidates"].items()]
    if "selected" in b:
        rows.append(["**selected (nested)**"] + [auc(b["selected"].get(k)) for k in steps])
    text = _table(["Candidate"] + [f"ROC-AUC @{k}" for k in steps], rows)
    if "note" in b:
        return text + "\n\n" + b["note"] + "."
    choices = ", ".join(f"task {t}: {c}" for t, c in b["choices"].items())
    cal = b["calibration"]
    text += (
        "\n\nCandidates: the PCA size of the representation (`pc8+16`: the risk logit "
        "averaged over 8 and 16 components), the type input (`onehot`: the paper's predicted "
        "type; `proba`: the type classifier's probabilities; `joint`: those times the OOD "
        "score) and the rollouts the risk predictor learns from (`-id`: the in-distribution "
        'ones too, `risk_rollouts="all"`; otherwise the shifted ones, as the paper), all '
        "else the method's. For each held-out task the candidate with the best mean inner "
        "leave-one-task-out ROC-AUC over the other tasks at these steps is chosen and its "
        f"outer predictions reported: {choices}.\n\n"
        "Platt recalibration, cross-fitted (each task's risks through the fit on the other "
        "tasks' held-out risks): ECE "
        + ", ".join(
            f"step {k} {auc(cal['before'][k]['ece'])} -> {auc(cal['after'][k]['ece'])}"
            for k in cal["before"]
        )
        + "; ROC-AUC after "
        + ", ".join(f"@{k} {auc(v)}" for k, v in cal["auc_after"].items())
        + (
            ": adopted (no step's ROC-AUC drops), the headline's selected risks are recalibrated."
            if b["recalibration"]["adopted"]
            else ": not adopted (pooling tasks recalibrated differently lowers a step's "
            "ROC-AUC), the headline's selected risks are the raw ones."
        )
    )
    return text


def to_markdown(r: dict, figures: Mapping[str, str], header: str = "") -> str:
    """The whole report: ``header`` (free text, e.g. how it was made), the seven table
    groups, baselines when present, and the figures (``figures``: key -> file name)."""
    parts = (
        ["# VLA-Scope evaluation report", header.strip()]
        if header.strip()
        else ["# VLA-Scope evaluation report"]
    )
    data = r["data"]
    parts.append(
        f"Data: `{data['path']}`: {data['n_rollouts']} rollouts of {len(data['tasks'])} tasks "
        f"({', '.join(map(str, data['tasks']))}), leave-one-task-out cross-validation with "
        "pooled held-out predictions. "
        + (
            f"Skipped {len(data['skipped'])} invalid file(s): "
            + "; ".join(data["skipped"][:5])
            + ("; ..." if len(data["skipped"]) > 5 else "")
            + "."
            if data["skipped"]
            else "No file was skipped."
        )
    )
    sections = [
        ("1. OOD characterizer", ood_table(r)),
        ("2. Failure risk at fixed steps", risk_table(r)),
        ("3. Progress-based evaluation", progress_table(r)),
        ("4. Ever-alarm and the gate", alarm_text(r)),
        ("5. Ablations", ablation_table(r)),
        ("6. Aggregation strategies", aggregation_table(r)),
        (
            "7. Per-type failure rates and the conformal alarm",
            failure_table(r) + "\n\n" + conformal_text(r),
        ),
    ]
    if r.get("baselines"):
        sections.append(("Failure-risk baselines", baseline_table(r)))
    if r.get("beyond"):
        sections.append(
            ("8. Beyond the paper: a selected, recalibrated predictor", selection_text(r))
        )
    if r.get("headline"):
        sections.insert(0, ("Headline", headline_text(r)))
    for title, body in sections:
        parts.append(f"## {title}\n\n{body}")
    figs = [
        ("roc", "ROC curves at steps 30 and 60"),
        ("roc_auc_by_step", "ROC-AUC against step"),
        ("failure_rates", "Failure rate per category"),
        ("risk_curves", "Risk curves of example rollouts per type (success and failure)"),
        ("reliability", "Reliability of the step-60 risk"),
    ]
    shown = [f"### {title}\n\n![{title}]({figures[k]})" for k, title in figs if k in figures]
    parts.append("## Figures\n\n" + "\n\n".join(shown))
    return "\n\n".join(parts) + "\n"
