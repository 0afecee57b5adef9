"""What ``vlascope train`` and ``vlascope evaluate`` share: options, input checks, output.

Both read a rollout store, check that the leave-one-task-out fitting can work on it, show
what it holds, and then fit; this module does all of that once, so that a bad input gets
the same clear message from both, and neither prints a traceback for it.
"""

from __future__ import annotations

import argparse
import os
import sys
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any


def add_arguments(parser: argparse.ArgumentParser, out_help: str, out_metavar: str) -> None:
    """DATA, --out and the options the two commands share."""
    parser.formatter_class = argparse.RawDescriptionHelpFormatter
    parser.add_argument("data", type=Path, metavar="DATA", help="rollout store directory")
    parser.add_argument("--out", type=Path, required=True, metavar=out_metavar, help=out_help)
    parser.add_argument(
        "--alpha",
        type=float,
        default=0.1,
        help="the conformal alarm's tolerated fraction of successful rollouts that ever "
        "alarm (default 0.1)",
    )
    parser.add_argument(
        "--alarm-steps",
        type=int,
        nargs=2,
        default=None,
        metavar=("FIRST", "LAST"),
        help="steps in which the alarm may fire (default: k_min to 60)",
    )
    parser.add_argument(
        "--n-components",
        type=int,
        default=32,
        help="PCA components of the representation (default 32, the paper's)",
    )
    parser.add_argument(
        "--risk-rollouts",
        choices=("ood", "all"),
        default="ood",
        help="the rollouts the risk predictor learns from: the shifted ones (ood, the "
        "paper's) or every one, in-distribution included (all); the selection grid tries both",
    )
    parser.add_argument(
        "--seed", type=int, default=0, help="random_state of the PCA and LIBLINEAR (default 0)"
    )
    parser.add_argument(
        "--type-gate",
        action="append",
        default=[],
        metavar="TYPE=P",
        help="also open the OOD gate when the predicted probability of shift TYPE exceeds "
        "P (repeatable; e.g. language=0.5, since the paper's detector does not see "
        "reworded instructions); default: the paper's gate alone",
    )
    parser.add_argument(
        "--type-gate-fpr",
        type=float,
        default=None,
        metavar="F",
        help="also calibrate a gate for every shift type on the training in-distribution "
        "rollouts, so that together they admit at most the share F of inputs like those "
        "(e.g. 0.1; --type-gate entries take precedence); default: none",
    )
    parser.add_argument(
        "--jobs",
        type=int,
        default=min(2, os.cpu_count() or 1),
        help="worker processes for the independent fits (default: 2, or 1 on one core); "
        "each needs a few hundred MB at the paper's scale",
    )
    parser.add_argument(
        "--strict", action="store_true", help="stop at the first invalid rollout file"
    )


def parse_type_gates(items: list[str]) -> dict[str, float]:
    """``["language=0.5", ...]`` as ``{"language": 0.5}``; an InputError names a bad item."""
    from vlascope_gym.commands.store_checks import InputError
    from vlascope_gym.scoring.characterizer import check_type_gates

    gates: dict[str, float] = {}
    for item in items:
        name, sep, value = item.partition("=")
        try:
            gates[name.strip()] = float(value)
        except ValueError:
            sep = ""
        if not sep:
            raise InputError(f"--type-gate {item!r}: pass TYPE=P, e.g. language=0.5")
    try:
        return check_type_gates(gates)
    except ValueError as e:
        raise InputError(f"--type-gate: {e}") from None


@dataclass
class Setup:
    """The validated options and the opened store."""

    command: str
    model: Any
    alpha: float
    alarm_steps: tuple[int, int]
    dataset: Any
    skipped: list

    def fail(self, message: str) -> int:
        return fail(self.command, message)

    def warn(self, message: str) -> None:
        print(f"warning: {message}", file=sys.stderr)


def fail(command: str, message: str) -> int:
    print(f"vlascope {command}: error: {message}", file=sys.stderr)
    return 2


def setup(command: str, args: argparse.Namespace) -> Setup:
    """Validate the shared options and open DATA.

    Raises:
        InputError: (or ValueError) naming the bad option or what is wrong with DATA.
    """
    from vlascope_gym.commands.store_checks import InputError, describe_skipped, open_store
    from vlascope_gym.scoring import VLAScope
    from vlascope_gym.scoring.conformal import check_alpha, check_steps
    from vlascope_gym.scoring.crossfit import check_n_jobs

    model = VLAScope(
        n_components=args.n_components,
        risk_rollouts=args.risk_rollouts,
        random_state=args.seed,
        type_gates=parse_type_gates(args.type_gate) or None,
        type_gate_fpr=args.type_gate_fpr,
    )
    check_n_jobs(args.jobs)
    alpha = check_alpha(args.alpha)
    steps = check_steps(args.alarm_steps or (model.k_min, 60), model.k_min)
    if args.out.exists() and not args.out.is_dir():
        raise InputError(f"--out {args.out} is a file; pass a directory")
    ds, skipped = open_store(args.data, strict=args.strict)
    s = Setup(command, model, alpha, steps, ds, skipped)
    if skipped:
        s.warn(describe_skipped(skipped))
    return s


def fit_on_store(s: Setup, work: Callable[[Any], Any]) -> Any:
    """Check the store, print its counts, run ``work(dataset)`` with convergence warnings
    gathered into one line each; a file found damaged on the way is dropped and the work
    restarts. Returns ``work``'s result; raises InputError/ValueError for bad input."""
    from sklearn.exceptions import ConvergenceWarning

    from vlascope_gym.commands.store_checks import (
        MIN_TASKS_CV,
        StoreSummary,
        check_fittable,
        skipping_damaged,
    )

    def attempt(ds):
        check_fittable(ds, k_min=s.model.k_min, min_tasks=MIN_TASKS_CV, skipped=s.skipped)
        summary = StoreSummary.of(ds)
        print(f"{ds.path}: {summary.n_rollouts} rollouts; rollouts (successes) per task:")
        print(summary.table())
        print(summary.success_rates())
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", ConvergenceWarning)
            result = work(ds)
        s.dataset = ds
        for note in sorted({_convergence_note(w.message) for w in caught}):
            s.warn(note)
        return result

    return skipping_damaged(s.dataset, attempt, s.warn, s.skipped)


def _convergence_note(message: Warning | str) -> str:
    """One line of a fit's convergence warning: its parts when the fit gathered them
    (:class:`~vlascope_gym.scoring.model.FitConvergenceWarning`), else its text."""
    notes = getattr(message, "notes", None)
    if notes is None:
        return str(message)
    return f"{message.where}: {'; '.join(notes)}"
