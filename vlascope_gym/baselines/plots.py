"""The baselines' lines on the ROC-AUC-against-step plot of the evaluation report."""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from vlascope_gym.baselines.protocol import BaselineReport


def plot_roc_auc_against_step(
    report: BaselineReport,
    ax=None,
    *,
    steps: Sequence[int] | None = None,
    method: Mapping | None = None,
):
    """Draw one line per baseline: pooled held-out ROC-AUC at each step, mean over seeds,
    with the seeds' min-max band; steps where it is undefined are left as gaps.

    Args:
        report: the result of :func:`~vlascope_gym.baselines.protocol.evaluate_baselines`.
        ax: a matplotlib Axes to draw on (e.g. the method's own plot); None makes a figure.
        steps: the steps to plot (default: the report's).
        method: optionally the method's curve, ``{"label", "steps", "roc_auc"}``, drawn
            first and thicker.

    Returns:
        The Axes.
    """
    if ax is None:
        # A bare Figure needs no pyplot backend (headless machines, no global state).
        from matplotlib.figure import Figure

        ax = Figure(figsize=(6.4, 4.0), layout="constrained").subplots()
    if method is not None:
        y = [np.nan if v is None else v for v in method["roc_auc"]]
        ax.plot(method["steps"], y, "-o", lw=2.2, ms=4, color="black", label=method["label"])
    steps = list(steps or report.steps)
    for res in report.results.values():
        stats = [res.roc_auc_at(k) for k in steps]
        mean = np.array([np.nan if s["mean"] is None else s["mean"] for s in stats])
        lo = np.array([np.nan if s["min"] is None else s["min"] for s in stats])
        hi = np.array([np.nan if s["max"] is None else s["max"] for s in stats])
        (line,) = ax.plot(steps, mean, "--o", lw=1.4, ms=3, label=res.label)
        if len(res.seeds) > 1:
            ax.fill_between(steps, lo, hi, color=line.get_color(), alpha=0.15, lw=0)
    ax.axhline(0.5, color="grey", lw=0.8, ls=":")
    ax.set_xlabel("executed actions k")
    ax.set_ylabel("failure-risk ROC-AUC (active rollouts)")
    ax.legend(fontsize=8, loc="lower right")
    ax.grid(alpha=0.3)
    return ax
