"""The figures of ``vlascope evaluate`` (matplotlib, Agg canvas, PNG).

Each function draws one figure from the evaluation's ``results`` (and, for the ROC
curves, the method's pooled predictions) and writes it to a path. Figures are built
without pyplot (``matplotlib.figure.Figure`` renders through Agg when saved), so the
caller's backend and pyplot state are left alone. The PNGs carry no timestamp or
version, so a rerun on the same data writes the same bytes.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.figure import Figure
from sklearn.metrics import roc_auc_score, roc_curve

from vlascope_gym.taxonomy import IN_DISTRIBUTION, SHIFT_TYPES

FIGURES = {
    "roc": "roc_steps_30_60.png",
    "roc_auc_by_step": "roc_auc_by_step.png",
    "failure_rates": "failure_rates.png",
    "risk_curves": "risk_curves.png",
    "reliability": "reliability_step60.png",
}
"""Figure key -> file name inside the report directory."""

_DPI = 120
_METADATA = {"Software": None}  # keep the matplotlib version out of the bytes


def _save(fig: Figure, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=_DPI, metadata=_METADATA)
    return path


def _subplots(*args, figsize, **kwargs):
    fig = Figure(figsize=figsize)
    return fig, fig.subplots(*args, **kwargs)


def roc_curves(predictions, steps: tuple[int, ...], path: Path) -> Path:
    """ROC curves of the risk at ``steps`` on the shifted rollouts still active there."""
    fig, ax = _subplots(figsize=(5, 4.5))
    for k in steps:
        active = [p for p in predictions if p.is_ood and p.T > k]
        y = np.array([p.label for p in active])
        if len(set(y.tolist())) < 2:
            continue
        s = np.array([p.risk_at(k) for p in active])
        fpr, tpr, _ = roc_curve(y, s)
        label = (
            f"step {k}: AUC {roc_auc_score(y, s):.3f} ({int((y == 0).sum())} S / {int(y.sum())} F)"
        )
        ax.plot(fpr, tpr, label=label)
    ax.plot([0, 1], [0, 1], color="0.6", lw=0.8, ls="--")
    ax.set(xlabel="false-positive rate", ylabel="true-positive rate", xlim=(0, 1), ylim=(0, 1))
    ax.set_title("Failure-risk ROC (held-out tasks)")
    ax.legend(loc="lower right", fontsize=8)
    return _save(fig, path)


def roc_auc_by_step(results: dict, path: Path) -> Path:
    """ROC-AUC of the risk at every step, with the active cohort's size below; baselines
    in ``results["baselines"]`` add a line each."""
    c = results["curves"]["roc_auc_by_step"]
    steps = np.array(c["steps"])
    auc = np.array([np.nan if v is None else v for v in c["roc_auc"]], dtype=float)
    fig, (ax, ax2) = _subplots(
        2, 1, figsize=(6.5, 5), sharex=True, gridspec_kw={"height_ratios": [3, 1]}
    )
    ax.plot(steps, auc, label="VLA-Scope", lw=2)
    for b in results.get("baselines", []):
        curve = np.array([np.nan if v is None else v for v in b["curve"]], dtype=float)
        ax.plot(steps, curve, label=b["label"], lw=1.2)
    ax.axhline(0.5, color="0.6", lw=0.8, ls="--")
    ax.set(ylabel="ROC-AUC", ylim=(0.4, 1.0))
    ax.set_title("Failure-risk ROC-AUC against executed actions")
    ax.legend(loc="lower right", fontsize=8)
    ax2.plot(steps, c["n_success"], label="successes active", color="tab:green")
    ax2.plot(steps, c["n_failure"], label="failures active", color="tab:red")
    ax2.set(xlabel="executed actions k", ylabel="rollouts")
    ax2.legend(loc="upper right", fontsize=7)
    return _save(fig, path)


def failure_rates(results: dict, path: Path) -> Path:
    """Failure rate per category, with counts on the bars."""
    rates = results["failure_rates"]
    cats = [c for c in (IN_DISTRIBUTION, *SHIFT_TYPES) if c in rates]
    values = [100 * rates[c]["failure_rate"] for c in cats]
    fig, ax = _subplots(figsize=(7, 3.8))
    colors = ["0.6" if c == IN_DISTRIBUTION else "tab:blue" for c in cats]
    bars = ax.bar(cats, values, color=colors)
    for bar, c in zip(bars, cats, strict=True):
        r = rates[c]
        ax.annotate(
            f"{r['n_failure']}/{r['n']}",
            (bar.get_x() + bar.get_width() / 2, bar.get_height()),
            ha="center",
            va="bottom",
            fontsize=8,
        )
    ax.set(ylabel="failure rate (%)", ylim=(0, 105))
    ax.set_title("Failures per category (failed / rollouts)")
    return _save(fig, path)


def risk_curves(results: dict, path: Path, k_min: int) -> Path:
    """One panel per shift type: the example success and failure risk curves."""
    examples = results["curves"]["examples"]
    fig, axes = _subplots(2, 4, figsize=(12, 5.5), sharey=True)
    for ax, t in zip(axes.flat, SHIFT_TYPES, strict=False):
        for e in (e for e in examples if e["category"] == t):
            r = np.array([np.nan if v is None else v for v in e["risks"]], dtype=float)
            k = np.arange(1, len(r) + 1)
            color, what = ("tab:green", "success") if e["success"] else ("tab:red", "failure")
            ax.plot(k[k_min - 1 :], r[k_min - 1 :], color=color, label=f"{what} (T = {e['T']})")
        ax.axhline(0.5, color="0.6", lw=0.8, ls="--")
        ax.set_title(t)
        ax.set_ylim(0, 1)
        ax.legend(fontsize=7, loc="upper left")
    axes.flat[-1].axis("off")
    for ax in axes[:, 0]:
        ax.set_ylabel("failure risk")
    for ax in axes[-1, :3]:
        ax.set_xlabel("executed actions k")
    fig.suptitle("Risk curves of example rollouts (one success, one failure per type)")
    return _save(fig, path)


def reliability(results: dict, path: Path) -> Path:
    """Reliability curve of the step-60 risk, with the risks' histogram below."""
    rel = results["curves"]["reliability"]
    fig, (ax, ax2) = _subplots(
        2, 1, figsize=(5, 5.5), sharex=True, gridspec_kw={"height_ratios": [3, 1]}
    )
    ax.plot([0, 1], [0, 1], color="0.6", lw=0.8, ls="--", label="perfectly calibrated")
    cal = (results.get("beyond") or {}).get("calibration", {}).get("reliability", {})
    for key, label in (
        ("selected", "selected"),
        ("recalibrated", "selected, Platt (cross-fitted)"),
    ):
        other = cal.get(key)
        if other is not None:
            ax.plot(other["mean_predicted"], other["fraction_failed"], marker=".", label=label)
    if rel is not None:
        ax.plot(rel["mean_predicted"], rel["fraction_failed"], marker="o", label="VLA-Scope")
        edges = np.array(rel["bin_edges"])
        ax2.bar(edges[:-1], rel["bin_counts"], width=np.diff(edges), align="edge", color="0.5")
        ax.set_title(
            f"Reliability at step {rel['step']} (VLA-Scope: Brier {rel['brier']:.3f}, "
            "its risks below)",
            fontsize=10,
        )
    else:
        ax.set_title("Reliability: undefined (one outcome at step 60)")
    ax.set(ylabel="fraction that failed", xlim=(0, 1), ylim=(0, 1))
    ax.legend(loc="upper left", fontsize=8)
    ax2.set(xlabel="predicted failure risk", ylabel="rollouts")
    return _save(fig, path)


def write_figures(results: dict, predictions, k_min: int, directory: Path) -> dict[str, str]:
    """Draw every figure into ``directory``; return figure key -> file name."""
    directory = Path(directory)
    roc_curves(predictions, (30, 60), directory / FIGURES["roc"])
    roc_auc_by_step(results, directory / FIGURES["roc_auc_by_step"])
    failure_rates(results, directory / FIGURES["failure_rates"])
    risk_curves(results, directory / FIGURES["risk_curves"], k_min)
    reliability(results, directory / FIGURES["reliability"])
    return dict(FIGURES)
